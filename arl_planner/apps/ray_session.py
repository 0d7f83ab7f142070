"""Connecting to Ray for the stack's sweeps and training runs: a local Ray of N CPUs started
and stopped by the command, or an existing cluster (docs/cluster.md). Nothing here imports Ray
until a session starts."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass

MAX_RETRIES = 3
"""Ray retries of a task whose worker died (system failures; the task's own errors are not
retried)."""
LOCAL_OBJECT_STORE = 256 * 2 ** 20
"""Object store of a local Ray (bytes): it holds policies and episode records, a few MB."""


def check_backend(workers: int, address: str | None) -> None:
    """Refuse a worker count below 1, or ``workers`` together with an address (a cluster's
    CPUs decide how many tasks run at once)."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if address is not None and workers != 1:
        raise ValueError(f"--workers {workers} starts a local Ray; with --ray-address "
                         f"{address} the cluster's CPUs decide how many tasks run at once: "
                         "give one or the other")
    if address is not None and not address.strip():
        raise ValueError("the Ray address is empty; give HOST:PORT, ray://HOST:PORT or auto")


def is_serial(workers: int, address: str | None) -> bool:
    """Whether the work runs in this process, without Ray."""
    check_backend(workers, address)
    return workers == 1 and address is None


@dataclass(frozen=True)
class Session:
    """The Ray this process is connected to.

    Attributes:
        address: The cluster's address (GCS), or None.
        cpus: CPUs of the whole cluster when connected.
        start_s: Seconds that connecting (or starting a local Ray) took; 0 if already connected.
        started: Whether this session connected and so disconnects (and stops a local Ray).
    """

    address: str | None
    cpus: int
    start_s: float
    started: bool


@contextlib.contextmanager
def _without_ray_address(keep: bool) -> Iterator[None]:
    # Ray prefers RAY_ADDRESS to every address it is given; only "auto" should honour it.
    saved = None if keep else os.environ.pop("RAY_ADDRESS", None)
    try:
        yield
    finally:
        if saved is not None:
            os.environ["RAY_ADDRESS"] = saved


@contextlib.contextmanager
def ray_session(workers: int = 1, address: str | None = None) -> Iterator[Session]:
    """Connect to Ray for the duration of the ``with``: a local Ray of ``workers`` CPUs started
    (and stopped after) here, or the cluster at ``address`` (``"auto"``: ``RAY_ADDRESS``, else
    a Ray started on this machine with ``ray start``). An existing connection of this process
    is used as it is, and left open.

    Ray's token authentication stays as Ray sets it (on by default for a local Ray; a cluster's
    nodes and drivers share its token, see docs/cluster.md).
    """
    check_backend(workers, address)
    import ray

    if ray.is_initialized():
        yield Session(_gcs_address(), int(ray.cluster_resources().get("CPU", 0)), 0.0, False)
        return
    start = time.perf_counter()
    with _without_ray_address(keep=address == "auto"):
        if address is None:
            # "local": a Ray of its own, even where `ray start` left one running here.
            ray.init(address="local", num_cpus=workers, include_dashboard=False,
                     logging_level=logging.WARNING, object_store_memory=LOCAL_OBJECT_STORE)
        else:
            try:
                ray.init(address=address, logging_level=logging.WARNING)
            except ConnectionError as exc:
                raise ConnectionError(
                    f"{exc}. If the cluster is up and uses token authentication (Ray's "
                    "default), this process needs its token: RAY_AUTH_MODE=token, and the "
                    "head's token in ~/.ray/auth_token or RAY_AUTH_TOKEN (docs/cluster.md)"
                ) from exc
    try:
        session = Session(_gcs_address(), int(ray.cluster_resources().get("CPU", 0)),
                          time.perf_counter() - start, True)
        yield session
    finally:
        ray.shutdown()


def _gcs_address() -> str | None:
    import ray

    context = ray.get_runtime_context()
    return getattr(context, "gcs_address", None)
