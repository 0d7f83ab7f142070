"""Rosbag2 directories with MCAP storage, what writing (:mod:`arl_planner.bag.bag_write`) and
reading (:mod:`arl_planner.bag.bag_read`) share: bag names, the errors, the Jazzy typestore, the
QoS records, the format's constants, and :func:`decode` (the one part that needs rclpy)."""

from __future__ import annotations

import re
import time
from functools import cache
from typing import Any, Final

from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_typestore

from arl_planner.contract.topics import QosSpec

BAG_VERSION: Final = 9
RUN_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
"""What a bag (run) name may contain."""
UNSPECIFIED = QosTime(0, 0)  # rmw's "system default" for deadline, lifespan and lease
WRITE_ERROR_KEY: Final = "write_error"
"""The ``metadata.yaml`` custom data key that says why a bag's file ends early."""


class BagError(ValueError):
    """A bag that cannot be written or read as asked; the message says why."""


def default_run_name() -> str:
    """``run-<UTC date>-<time>``, the default bag name."""
    return time.strftime("run-%Y%m%d-%H%M%S", time.gmtime())


def check_run_name(run: str) -> str:
    """Return ``run`` if it is a valid bag name.

    Raises:
        BagError: If it is empty or has characters other than ``[A-Za-z0-9_.-]``.
    """
    if not RUN_NAME.match(run) or run in (".", ".."):
        raise BagError(f"bag name {run!r} is invalid, expected a name of [A-Za-z0-9_.-]")
    return run


@cache
def typestore() -> Any:
    return get_typestore(Stores.ROS2_JAZZY)


def rosbags_qos(spec: QosSpec) -> Qos:
    """The rosbags QoS record of a :class:`~arl_planner.contract.topics.QosSpec`."""
    names = spec.policy_names()
    return Qos(history=QosHistory[names["history"]], depth=spec.depth,
               reliability=QosReliability[names["reliability"]],
               durability=QosDurability[names["durability"]],
               deadline=UNSPECIFIED, lifespan=UNSPECIFIED, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=UNSPECIFIED, avoid_ros_namespace_conventions=False)


CHUNK_BYTES: Final = 2**20
"""A chunk ends once its messages reach this many bytes (as in rosbags' own MCAP writer), or at
:meth:`BagWriter.flush`."""
MAGIC: Final = b"\x89MCAP0\r\n"


def decode(msgtype: str, raw: bytes) -> Any | None:
    """The rclpy message of a raw CDR message; None when the type is unknown here (callers
    report such topics: :class:`arl_planner.bag.bag_eval.Recording` ``skipped``)."""
    from rclpy.serialization import deserialize_message

    from arl_planner.ros.ros_io import message_type

    try:
        cls = message_type(msgtype)
    except ValueError:
        return None
    return deserialize_message(raw, cls)
