"""Writing rosbag2 directories with MCAP storage: raw CDR bytes through ``rosbags``
(``metadata.yaml`` version 9, the offered QoS profiles and the RIHS01 type hashes of the Jazzy
typestore per topic), the MCAP file itself by the ``mcap`` library, which computes the CRCs
rosbags leaves 0. A write that fails (a full disk) leaves a valid file that ends at the last
complete chunk; ``metadata.yaml`` says why (:data:`arl_planner.bag.bag.WRITE_ERROR_KEY`)."""

from __future__ import annotations

import os
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Mapping
from functools import partial
from importlib.metadata import version
from pathlib import Path
from types import MappingProxyType
from typing import IO, Any, Final, cast

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import DataEnd, Footer
from mcap.writer import CompressionType
from mcap.writer import Writer as McapFileWriter
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinitionFormat,
)
from rosbags.rosbag2 import CompressionMode, StoragePlugin, Writer

from arl_planner.bag.bag import (
    BAG_VERSION,
    CHUNK_BYTES,
    MAGIC,
    WRITE_ERROR_KEY,
    BagError,
    rosbags_qos,
    typestore,
)
from arl_planner.contract.topics import QosSpec

_LIBRARY: Final = f"arl_planner (mcap {version('mcap')}, rosbags {version('rosbags')})"


class BagWriteError(BagError):
    """The bag's file could not be written (a full disk, a file size limit). The file was cut
    back to its last complete chunk and ends there; the message says what it holds."""


class _AppendFile:
    """The MCAP file, unbuffered: each write goes to the OS at once, so that after a failed write
    the file can be cut back to a known length. Keeps the CRC of every byte written (the MCAP
    data section CRC)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        self.position = 0
        self.crc = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data).cast("B")
        self.crc = zlib.crc32(view, self.crc)
        while view:
            n = os.write(self._fd, view)
            self.position += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        """Nothing to do: nothing is buffered here."""

    def cut(self, position: int, crc: int) -> None:
        """Truncate the file to ``position`` bytes, whose CRC is ``crc``."""
        os.ftruncate(self._fd, position)
        os.lseek(self._fd, position, os.SEEK_SET)
        self.position, self.crc = position, crc

    def close(self) -> None:
        os.close(self._fd)


def _unindexed_ending(data_crc: int) -> bytes:
    """DataEnd, a Footer without a summary, the closing magic: what turns a file cut after a
    complete chunk into a valid MCAP file again."""
    builder = RecordBuilder()
    DataEnd(data_crc).write(builder)
    Footer(0, 0, zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, 0, 0))).write(builder)
    return bytes(builder.end()) + MAGIC


class _McapStorage:
    """rosbags' storage plugin for MCAP files, with the file written by the ``mcap`` library.

    rosbags' own MCAP writer writes every CRC as 0 and has no option to compute them; the
    ``mcap`` library's writer fills in the chunk CRCs, the data section CRC and the summary CRC.
    rosbags still does the rosbag2 side (connections, QoS, type hashes, ``metadata.yaml``).
    Chunks end here (at :data:`CHUNK_BYTES` or :meth:`flush`), so that which messages are in
    complete chunks on disk is known: a failed write cuts the file back to the last of them.
    """

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        if compression != CompressionMode.NONE:
            raise BagError(f"compression {compression.name} is not written here")
        self.path = path / f"{path.name}.mcap"
        self.file = _AppendFile(self.path)
        self._mcap = McapFileWriter(cast(IO[Any], self.file), chunk_size=2**62,
                                    compression=CompressionType.NONE, enable_crcs=True,
                                    enable_data_crcs=True)
        self._schemas: dict[str, int] = {}
        self._channels: dict[int, int] = {}
        self._pending: Counter[int] = Counter()
        self._pending_bytes = 0
        self._pending_times = (2**63 - 1, 0)
        self.written: Counter[int] = Counter()
        """Messages per rosbags connection id that are in complete chunks on disk."""
        self.times = (2**63 - 1, 0)
        """The first and last log time [ns] of those messages."""
        self.failure: str | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        """MCAP metadata records written at close, before rosbag2's own (name -> map)."""
        self._good = (0, 0)
        self._guard(lambda: self._mcap.start(profile="ros2", library=_LIBRARY))

    def add_msgtype(self, connection: Connection) -> None:
        encoding = ("ros2msg" if connection.msgdef.format == MessageDefinitionFormat.MSG
                    else "ros2idl")
        self._schemas[connection.msgtype] = self._mcap.register_schema(
            connection.msgtype, encoding, connection.msgdef.data.encode())

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        ext = cast(ConnectionExtRosbag2, connection.ext)
        self._channels[connection.id] = self._mcap.register_channel(
            connection.topic, ext.serialization_format, self._schemas[connection.msgtype],
            {"offered_qos_profiles": offered_qos_profiles})

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        if self.failure is not None:
            raise BagWriteError(self.failure)
        self._mcap.add_message(self._channels[connection.id], timestamp, bytes(data), timestamp)
        self._pending[connection.id] += 1
        self._pending_bytes += len(data) + 31  # the record's opcode, length and fields
        first, last = self._pending_times
        self._pending_times = (min(first, timestamp), max(last, timestamp))
        if self._pending_bytes >= CHUNK_BYTES:
            self.flush()

    def flush(self) -> None:
        """End the chunk in progress (its messages are then on disk, in the OS's cache)."""
        if self.failure is None:
            self._guard(self._mcap.flush)

    def close(self, version: int, metadata: str) -> None:
        _ = version
        if self.failure is None:
            self.flush()
            for name, values in self.metadata.items():
                self._guard(partial(self._mcap.add_metadata, name, dict(values)))
            self._guard(lambda: self._mcap.add_metadata(
                "rosbag2", {"serialized_metadata": metadata}))
            self._guard(self._mcap.finish)
        self.file.close()

    def abort(self) -> None:
        self.file.close()

    def _guard(self, action: Callable[[], object]) -> None:
        try:
            action()
        except OSError as exc:
            self._fail(exc)
            raise BagWriteError(self.failure) from exc
        self.written += self._pending
        self.times = (min(self.times[0], self._pending_times[0]),
                      max(self.times[1], self._pending_times[1]))
        self._pending, self._pending_bytes = Counter(), 0
        self._pending_times = (2**63 - 1, 0)
        self._good = (self.file.position, self.file.crc)

    def _fail(self, exc: OSError) -> None:
        lost = self._pending.total()
        position, crc = self._good
        try:  # cut the half-written record off, and end the file as a valid MCAP file
            self.file.cut(position, crc)
            self.file.write(_unindexed_ending(crc))
            ending = "ends there (no summary)"
        except OSError:
            try:
                self.file.cut(position, crc)
                ending = "ends there without a footer (no room even for that)"
            except OSError as again:
                ending = f"could not be cut back to it ({again.strerror or again})"
        self.failure = (f"writing {self.path} failed ({exc.strerror or exc}): the disk is full "
                        f"or the file size limit was reached. The file holds the "
                        f"{self.written.total()} messages written up to its last complete "
                        f"chunk (byte {position}, the last logged at {self.times[1]} ns) and "
                        f"{ending}; {lost} messages after them are lost")


class _Rosbag2Writer(Writer):
    """rosbags' rosbag2 writer with :class:`_McapStorage` for MCAP."""

    STORAGE_PLUGINS: Mapping[StoragePlugin, Any] = MappingProxyType(
        {StoragePlugin.MCAP: _McapStorage})


class BagWriter:
    """A new rosbag2 directory with MCAP storage, fed raw CDR messages.

    The MCAP file carries real CRCs (each chunk, the data section, the summary). A write that
    fails (a full disk, a file size limit) raises :class:`BagWriteError`; the file then ends
    at its last complete chunk and :meth:`close` still writes ``metadata.yaml`` for what it
    holds, if there is room.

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
        self._writer = _Rosbag2Writer(path, version=BAG_VERSION,
                                      storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._storage = cast(_McapStorage, self._writer.storage)
        self._connections: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        """Messages taken per topic (also those lost to a failed write)."""

    @property
    def failure(self) -> str | None:
        """Why writing failed (None while it has not)."""
        return self._storage.failure

    def written(self) -> Counter[str]:
        """Messages per topic in complete chunks on disk."""
        return Counter({topic: self._storage.written[conn.id]
                        for topic, conn in self._connections.items()})

    def set_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """An MCAP metadata record (``name`` -> a map of strings), written when the bag
        closes (again for the same name: the last values)."""
        self._storage.metadata[name] = {str(k): str(v) for k, v in values.items()}

    def add_topic(self, topic: str, msgtype: str, qos: list[QosSpec]) -> None:
        """Declare a topic with its ``pkg/msg/Type`` and the QoS its publishers offer.

        Raises:
            BagError: If the type is not a ROS 2 Jazzy message type.
        """
        if topic in self._connections:
            return
        if msgtype not in typestore().fielddefs:
            raise BagError(f"topic {topic}: type {msgtype!r} is not a ROS 2 Jazzy message type")
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=typestore(),
            offered_qos_profiles=[rosbags_qos(q) for q in qos])

    def write(self, topic: str, stamp_ns: int, raw: bytes) -> None:
        """Append one serialised message of a declared topic, logged at ``stamp_ns``.

        Raises:
            BagWriteError: If the file could not be written (now or before).
        """
        self.counts[topic] += 1
        self._writer.write(self._connections[topic], stamp_ns, raw)

    def flush(self) -> None:
        """End the current MCAP chunk: after a crash (``kill -9``) the bag is readable up to
        here. rosbags itself ends a chunk only at 1 MiB.

        Raises:
            BagWriteError: If the file could not be written (now or before).
        """
        self._storage.flush()
        if self.failure is not None:
            raise BagWriteError(self.failure)

    def close(self) -> None:
        """Write the summary, the index and ``metadata.yaml``.

        Raises:
            BagWriteError: If the file could not be written (now or before): the bag holds
                the messages up to the failure, and ``metadata.yaml`` lists them unless even
                that could not be written (the message says which).
        """
        if self.failure is None:
            try:
                self._writer.close()
                return
            except BagWriteError:
                pass  # the file failed: metadata.yaml of what it holds, below
            except OSError as exc:  # the file is complete, only metadata.yaml failed
                (self.path / "metadata.yaml.tmp").unlink(missing_ok=True)
                raise BagWriteError(f"{self.path / 'metadata.yaml'} could not be written "
                                    f"({exc.strerror or exc}); {self._storage.path.name} is "
                                    "complete and reads without it") from exc
        failure = cast(str, self.failure)
        writer = self._writer  # metadata.yaml of what is on disk, with the failure in it
        writer.counts = {conn.id: self._storage.written[conn.id]
                         for conn in self._connections.values()}
        writer.min_timestamp, writer.max_timestamp = self._storage.times
        writer.set_custom_data(WRITE_ERROR_KEY, failure)
        try:
            writer.close()
        except OSError as exc:
            (self.path / "metadata.yaml.tmp").unlink(missing_ok=True)
            raise BagWriteError(f"{failure}; metadata.yaml could not be written either "
                                f"({exc.strerror or exc})") from exc
        raise BagWriteError(f"{failure}; metadata.yaml lists what the file holds")
