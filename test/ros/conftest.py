"""Fixtures of the ROS integration tests: an isolated domain, a probe node in this process and
real nodes in child processes that are always stopped at teardown."""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import time
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml

from arl_planner.contract.observation import default_layout
from arl_planner.rl.checkpoint import save_agent
from arl_planner.rl.td3 import TD3, TD3Config

REPO = Path(__file__).resolve().parents[2]


def _domain_for(module: str) -> int:
    # 10..99 from the pid and the module name: modules and parallel runs get their own domain.
    return 10 + (os.getpid() + zlib.crc32(module.encode())) % 90


class Probe:
    """A node in the test process that subscribes, publishes and waits on conditions."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("arl_test_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def collect(self, key: str, msg_type: type, namespace: str = "") -> list:
        """Subscribe to topic ``key`` of topics.yaml (with a deep history: a burst is not
        dropped), under ``namespace``; received messages append to the list."""
        from arl_planner.contract.topics import default_topics, namespaced
        from arl_planner.ros.ros_io import BURST_DEPTH, qos_profile

        spec = default_topics().topics[key]
        received: list = []
        self.node.create_subscription(msg_type, namespaced(spec.name, namespace),
                                      received.append,
                                      qos_profile(spec.qos, min_depth=BURST_DEPTH))
        return received

    def publisher(self, key: str, msg_type: type) -> Any:
        """A publisher on topic ``key`` with its topics.yaml QoS."""
        from arl_planner.contract.topics import default_topics
        from arl_planner.ros.ros_io import qos_profile

        spec = default_topics().topics[key]
        return self.node.create_publisher(msg_type, spec.name, qos_profile(spec.qos))

    def wait_for(self, condition: Callable[[], bool], what: str | Callable[[], str],
                 timeout: float = 30.0) -> None:
        """Spin until ``condition()`` holds; fail naming ``what`` (or what it returns then)
        after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                text = what() if callable(what) else what
                raise AssertionError(f"timed out after {timeout} s waiting for {text}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


class InProcess:
    """rclpy initialised in this process on a domain of its own with discovery off, with the
    given parameter overrides (node name -> parameters) on top of each node's own file."""

    def __init__(self, tmp: Path, overrides: dict[str, dict[str, Any]], domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.saved = {"ROS_AUTOMATIC_DISCOVERY_RANGE":
                      os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")}
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"  # nothing outside this process
        file = tmp / "params.yaml"
        file.write_text(yaml.safe_dump({name: {"ros__parameters": values}
                                        for name, values in overrides.items()}))
        rclpy.init(args=["--ros-args", "--params-file", str(file)], domain_id=domain)
        self.executor = SingleThreadedExecutor()
        self.nodes: list[Any] = []

    def add(self, node: Any) -> Any:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, module: str, name: str) -> Any:
        """A node of class ``module.name``, built as its ``main()`` builds it."""
        return self.add(getattr(importlib.import_module(module), name)())

    def spin_until(self, condition: Callable[[], bool], what: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        for node in self.nodes:
            node.destroy_node()
        self.rclpy.try_shutdown()
        for key, value in self.saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture
def in_process(tmp_path: Path,
               request: pytest.FixtureRequest) -> Iterator[Callable[..., InProcess]]:
    """Start rclpy in this process (``in_process(overrides)``); shut down at teardown."""
    started: list[InProcess] = []

    def start(overrides: dict[str, dict[str, Any]] | None = None) -> InProcess:
        started.append(InProcess(tmp_path, overrides or {}, _domain_for(request.module.__name__)))
        return started[-1]

    try:
        yield start
    finally:
        for env in started:
            env.close()


@pytest.fixture(scope="module")
def ros_domain(request: pytest.FixtureRequest) -> Iterator[int]:
    """This module's ROS domain, exported for child processes; restored afterwards."""
    domain = _domain_for(request.module.__name__)
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    yield domain
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def probe(ros_domain: int) -> Iterator[Probe]:
    """A fresh probe node per test (no subscriptions left over from the previous test)."""
    p = Probe(ros_domain)
    yield p
    p.close()


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny untrained TD3 checkpoint with the current layout hash."""
    path = tmp_path_factory.mktemp("policy") / "tiny"
    torch.manual_seed(0)  # the same untrained driver in every run
    save_agent(TD3(59, 2, 1.0, TD3Config(hidden=(16, 16), batch_size=32)), path, metadata={
        "observation_layout_hash": default_layout().layout_hash, "train_avg_reward": 10.0,
        "steps_trained": 0})
    return path


class Children:
    """Nodes started as ``python -m <module> --ros-args ...``; logs go to files."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, module: str, *, namespace: str = "",
              params_file: Path | None = None, **params: Any) -> subprocess.Popen:
        """Start a node with ``-p key:=value`` for each parameter (``retrain__updates`` ->
        ``retrain.updates``), in ``namespace`` when one is given (``-r __ns:=/<namespace>``),
        with ``params_file`` first when one is given."""
        from arl_planner.contract.topics import check_namespace

        ns = check_namespace(namespace)
        argv = [sys.executable, "-m", module, "--ros-args",
                *(["--params-file", str(params_file)] if params_file else []),
                *(["-r", f"__ns:={ns}"] if ns else [])]
        for key, value in params.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            argv += ["-p", f"{key.replace('__', '.')}:={text}"]
        log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(argv, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        """What node ``name`` has printed so far."""
        return (self.log_dir / f"{name}.log").read_text()

    def stop(self) -> None:
        """SIGINT, then kill whatever has not exited within 5 s."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def children(tmp_path: Path, ros_domain: int) -> Iterator[Children]:
    """Start nodes in child processes; all are stopped at teardown, pass or fail."""
    kids = Children(tmp_path)
    try:
        yield kids
    finally:
        kids.stop()
