"""Rosbag2 directories with MCAP storage: writing raw CDR bytes, and reading them back, also from a
recording cut short by a crash.

Writing goes through ``rosbags`` (``metadata.yaml`` version 9, the offered QoS profiles and the
RIHS01 type hashes of the Jazzy typestore per topic). Reading scans the MCAP records in file order
with the ``mcap`` library, so a file without its summary (the recorder was killed) is read up to
its last complete chunk, and the reader says where and why it stopped. Nothing here needs rclpy
except :func:`decode`.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Final, cast

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from arl_planner.contract.topics import QosSpec

BAG_VERSION: Final = 9
RUN_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")
"""What a bag (run) name may contain."""
UNSPECIFIED = QosTime(0, 0)  # rmw's "system default" for deadline, lifespan and lease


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
def _typestore() -> Any:
    return get_typestore(Stores.ROS2_JAZZY)


def rosbags_qos(spec: QosSpec) -> Qos:
    """The rosbags QoS record of a :class:`~arl_planner.contract.topics.QosSpec`."""
    names = spec.policy_names()
    return Qos(history=QosHistory[names["history"]], depth=spec.depth,
               reliability=QosReliability[names["reliability"]],
               durability=QosDurability[names["durability"]],
               deadline=UNSPECIFIED, lifespan=UNSPECIFIED, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=UNSPECIFIED, avoid_ros_namespace_conventions=False)


class BagWriter:
    """A new rosbag2 directory with MCAP storage, fed raw CDR messages.

    Args:
        path: The bag directory; it must not exist (a bag is never overwritten).

    Raises:
        BagError: If ``path`` exists.
    """

    def __init__(self, path: Path) -> None:
        if path.exists():
            raise BagError(f"bag {path} exists already; a bag is never overwritten, choose "
                           "another run name")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()

    def add_topic(self, topic: str, msgtype: str, qos: list[QosSpec]) -> None:
        """Declare a topic with its ``pkg/msg/Type`` and the QoS its publishers offer.

        Raises:
            BagError: If the type is not a ROS 2 Jazzy message type.
        """
        if topic in self._connections:
            return
        if msgtype not in _typestore().fielddefs:
            raise BagError(f"topic {topic}: type {msgtype!r} is not a ROS 2 Jazzy message type")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=_typestore(),
            offered_qos_profiles=[rosbags_qos(q) for q in qos])

    def write(self, topic: str, stamp_ns: int, raw: bytes) -> None:
        """Append one serialised message of a declared topic, logged at ``stamp_ns``."""
        self._writer.write(self._connections[topic], stamp_ns, raw)
        self.counts[topic] += 1

    def flush(self) -> None:
        """End the current MCAP chunk and hand the file's buffer to the OS: after a crash
        (``kill -9``) the bag is readable up to here. rosbags itself ends a chunk only at 1 MiB.
        """
        storage = cast(McapWriter, self._writer.storage)  # opened with StoragePlugin.MCAP
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()

    def close(self) -> None:
        """Write the summary, the index and ``metadata.yaml``."""
        self._writer.close()


@dataclass
class BagScan:
    """What a scan of a bag found, filled while its messages are read.

    Attributes:
        path: The bag (directory or file).
        files: The MCAP files read, in order.
        finalised: Whether ``metadata.yaml`` exists (the recorder closed the bag).
        listed: ``pkg/msg/Type`` per topic as ``metadata.yaml`` lists them (empty if none).
        types: ``pkg/msg/Type`` per topic, as the scan met them.
        counts: Messages read per topic.
        stopped: Where and why reading stopped early (None when each file was read to its end).
    """

    path: Path
    files: list[Path]
    finalised: bool
    listed: dict[str, str] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    counts: Counter[str] = field(default_factory=Counter)
    stopped: str | None = None


def _mcap_files(path: Path) -> tuple[list[Path], dict[str, str] | None]:
    if path.is_file():
        return [path], None
    if not path.is_dir():
        raise BagError(f"bag {path} does not exist, expected a rosbag2 directory or .mcap file")
    meta = path / "metadata.yaml"
    if not meta.exists():  # not finalised: read whatever the recorder wrote
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagError(f"bag {path} has neither metadata.yaml nor any .mcap file")
        return files, None
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        version, storage = int(info["version"]), info["storage_identifier"]
        files = [path / name for name in info["relative_file_paths"]]
        listed = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
                  for t in info["topics_with_message_count"]}
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{meta} is not a rosbag2 metadata file: {exc!r}") from exc
    if storage != "mcap":
        raise BagError(f"bag {path} uses storage {storage!r}, expected 'mcap'")
    if version > BAG_VERSION:
        raise BagError(f"bag {path} has metadata version {version}, expected <= {BAG_VERSION}")
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise BagError(f"bag {path} lists files that do not exist: {missing}")
    return files, listed


def open_bag(path: Path) -> BagScan:
    """Locate a bag's MCAP files (a rosbag2 directory, finalised or not, or one .mcap file).

    Raises:
        BagError: If there is no bag at ``path`` or its metadata is not rosbag2 MCAP.
    """
    files, listed = _mcap_files(Path(path))
    return BagScan(Path(path), files, listed is not None, listed or {})


def iter_messages(scan: BagScan) -> Iterator[tuple[str, int, bytes]]:
    """Yield ``(topic, log_time_ns, raw CDR)`` of every message, in file order.

    A damaged or truncated file ends the scan of that file at its last complete record (for a
    chunked file: its last complete chunk); ``scan.stopped`` then says where and why.
    """
    for path in scan.files:
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        read, last = 0, None
        with path.open("rb") as stream:
            reader = StreamReader(stream, record_size_limit=2**31)
            try:
                for record in reader.records:
                    if isinstance(record, Message):
                        topic, _ = channels[record.channel_id]
                        scan.counts[topic] += 1
                        read, last = read + 1, record.log_time
                        yield topic, record.log_time, record.data
                    elif isinstance(record, Schema):
                        schemas[record.id] = record.name
                    elif isinstance(record, Channel):
                        channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                        scan.types[record.topic] = schemas.get(record.schema_id, "")
            except (McapError, KeyError, ValueError, EOFError) as exc:
                scan.stopped = (f"{path.name} ({path.stat().st_size} bytes) is damaged or cut "
                                f"short ({type(exc).__name__} {exc}".rstrip() + "); read "
                                f"{read} messages, the last logged at {last} ns")
                return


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
