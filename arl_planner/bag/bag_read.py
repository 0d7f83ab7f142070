"""Reading rosbag2 directories (or bare .mcap files) back, also from a recording cut short by a
crash, a full disk or damage: the MCAP records are walked in file order (the summary is not
needed), a file without its summary (the recorder was killed) is read up to its last complete
chunk, every CRC is checked, and a damaged chunk is skipped and reported with its byte offset
(:class:`Damage`) while the rest is read."""

from __future__ import annotations

import contextlib
import mmap
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, Final, cast

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Footer, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from arl_planner.bag.bag import BAG_VERSION, MAGIC, WRITE_ERROR_KEY, BagError


@dataclass(frozen=True)
class Damage:
    """A damaged part of an MCAP file, skipped by the reader.

    Attributes:
        file: The MCAP file's name.
        offset: Byte offset in the file where the damaged part starts.
        length: Bytes skipped from there.
        what: What is wrong (a CRC mismatch, a record that does not parse, ...).
        messages: Messages lost with it, as the chunk's message index counts them (None when
            unknown).
        log_times: The first and last log time [ns] of those messages, from the chunk's header
            (None when unknown).
    """

    file: str
    offset: int
    length: int
    what: str
    messages: int | None = None
    log_times: tuple[int, int] | None = None

    def __str__(self) -> str:
        lost = ("" if self.messages is None else f", {self.messages} messages lost") + (
            "" if self.log_times is None else
            f" (logged {self.log_times[0]} to {self.log_times[1]} ns)")
        return f"{self.file} at byte {self.offset} ({self.length} bytes skipped): {self.what}{lost}"

    def as_dict(self) -> dict[str, Any]:
        """The fields, for a JSON report."""
        return {"file": self.file, "offset": self.offset, "length": self.length,
                "what": self.what, "messages": self.messages,
                "log_times": list(self.log_times) if self.log_times else None}


@dataclass
class BagScan:
    """What a scan of a bag found, filled while its messages are read.

    Attributes:
        path: The bag (directory or file).
        files: The MCAP files read, in order.
        finalised: Whether ``metadata.yaml`` exists (the recorder closed the bag).
        listed: ``pkg/msg/Type`` per topic as ``metadata.yaml`` lists them (empty if none).
        write_error: Why the recorder could not write the bag to its end (from
            ``metadata.yaml``; None if it could).
        types: ``pkg/msg/Type`` per topic, as the scan met them.
        counts: Messages read per topic.
        stopped: Where and why reading stopped early (None when each file was read to its end).
        damaged: The damaged parts that were skipped (a chunk whose CRC does not match, ...);
            reading went on after each.
        metadata: The MCAP metadata records read (name -> map of strings; rosbag2's own
            among them), complete once every message was read (they follow the messages).
    """

    path: Path
    files: list[Path]
    finalised: bool
    listed: dict[str, str] = field(default_factory=dict)
    write_error: str | None = None
    types: dict[str, str] = field(default_factory=dict)
    counts: Counter[str] = field(default_factory=Counter)
    stopped: str | None = None
    damaged: list[Damage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _mcap_files(path: Path) -> tuple[list[Path], dict[str, Any] | None]:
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
        custom = dict(info.get("custom_data") or {})
    except (yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise BagError(f"{meta} is not a rosbag2 metadata file: {exc!r}") from exc
    if storage != "mcap":
        raise BagError(f"bag {path} uses storage {storage!r}, expected 'mcap'")
    if version > BAG_VERSION:
        raise BagError(f"bag {path} has metadata version {version}, expected <= {BAG_VERSION}")
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise BagError(f"bag {path} lists files that do not exist: {missing}")
    return files, {"listed": listed, "write_error": custom.get(WRITE_ERROR_KEY)}


def open_bag(path: Path) -> BagScan:
    """Locate a bag's MCAP files (a rosbag2 directory, finalised or not, or one .mcap file).

    Raises:
        BagError: If there is no bag at ``path`` or its metadata is not rosbag2 MCAP.
    """
    files, meta = _mcap_files(Path(path))
    if meta is None:
        return BagScan(Path(path), files, False)
    return BagScan(Path(path), files, True, meta["listed"], meta["write_error"])


def iter_messages(scan: BagScan) -> Iterator[tuple[str, int, bytes]]:
    """Yield ``(topic, log_time_ns, raw CDR)`` of every message, in file order, one chunk at a
    time (a file is mapped, not read into memory).

    Each chunk's CRC is checked. A damaged chunk (or other record) is skipped and listed in
    ``scan.damaged`` with its byte offset; reading goes on with the next intact chunk. A file
    cut short (no footer: the recorder was killed) is read up to its last complete chunk, and
    ``scan.stopped`` then says where and why.
    """
    for path in scan.files:
        yield from _FileReader(path, scan).messages()


_RECORD = struct.Struct("<BQ")  # opcode, length
_CHUNK = struct.Struct("<QQQII")  # start, end time, uncompressed size, CRC, compression length
_MESSAGE = struct.Struct("<HIQQ")  # channel, sequence, log time, publish time
_INDEX = struct.Struct("<HI")  # a message index's channel and entries' length
_FOOTER_BYTES: Final = 9 + 20
_DATA_END_BYTES: Final = 9 + 4
_OPCODES: Final = frozenset(int(op) for op in Opcode)
_SUMMARY_READERS: Final[dict[int, Callable[[ReadDataStream], Any]]] = {
    Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read, Opcode.CHUNK_INDEX: ChunkIndex.read}


class _Damaged(Exception):
    """A record that fails its checks; the message says how."""


@dataclass
class _Chunk:
    records: list[tuple[int, int, bytes] | Schema | Channel]
    """Messages as ``(channel id, log time, data)``, and the schemas and channels, in order."""


class _FileReader:
    """One MCAP file, read record by record in file order (the summary is not needed), with
    every CRC the file carries checked and damaged records stepped over."""

    def __init__(self, path: Path, scan: BagScan) -> None:
        self.path, self.scan = path, scan
        self.size = path.stat().st_size
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, str] = {}
        self.read, self.last = 0, cast(int | None, None)
        self.orphans: Counter[int] = Counter()  # messages of channels never defined
        self.data_end: int | None = None  # where DataEnd is, from a valid footer
        self.footer: Footer | None = None
        self.chunked = False
        self._summary: list[Any] | None = None
        self._mm: mmap.mmap

    def messages(self) -> Iterator[tuple[str, int, bytes]]:
        with self.path.open("rb") as stream:
            if stream.read(len(MAGIC)) != MAGIC:
                self._stop("not an MCAP file: no MCAP magic at its start")
                return
            with mmap.mmap(stream.fileno(), self.size, access=mmap.ACCESS_READ) as mm:
                self._mm = mm
                self._find_footer()
                yield from self._data_section()
                if self.orphans:
                    self._damage(0, 0, f"{self.orphans.total()} messages of channels "
                                 f"{sorted(self.orphans)} whose definition was in a damaged "
                                 "part", self.orphans.total())

    def _data_section(self) -> Iterator[tuple[str, int, bytes]]:
        mm, pos, crc, clean = self._mm, len(MAGIC), zlib.crc32(MAGIC), True
        previous = Opcode.HEADER
        while True:
            if pos == self.data_end or (pos + 9 <= self.size and mm[pos] == Opcode.DATA_END):
                self._finish(pos, crc if clean else None)
                return
            if pos + 9 > self.size:
                self._stop(f"it ends at byte {self.size}" + (
                    " after a complete record, without a footer" if pos == self.size else
                    " inside a record's header"))
                return
            opcode, length = _RECORD.unpack_from(mm, pos)
            end = pos + 9 + length
            try:
                if opcode not in _OPCODES:
                    raise _Damaged(f"a record's header is damaged (opcode {opcode:#x}, length "
                                   f"{length})")
                if end > self.size:
                    raise _Damaged(f"a record of {length} bytes (opcode {opcode:#x}) runs past "
                                   f"the end of the file at byte {self.size}")
                record = mm[pos:end]
                chunk = self._record(opcode, record, previous)
            except _Damaged as exc:  # skip to the next chunk that checks
                resume = self._resync(pos + 1)
                if resume is None:
                    self._stop(f"at byte {pos}, {exc}; no intact chunk follows")
                    return
                self._damage(pos, resume - pos, str(exc), *self._lost(pos, end))
                pos, clean, previous = resume, False, Opcode.HEADER
                continue
            if clean:
                crc = zlib.crc32(record, crc)
            if chunk is not None:
                yield from self._yield(chunk)
            pos, previous = end, opcode

    def _record(self, opcode: int, record: bytes, previous: int) -> _Chunk | None:
        """The content of a data section record (None for one the reader does not use).

        Raises:
            _Damaged: If it fails its checks, or is out of place (a message index that follows
                no chunk, a message outside the chunks of a chunked file).
        """
        if opcode == Opcode.CHUNK:
            self.chunked = True
            return self._chunk(record)
        if opcode == Opcode.MESSAGE_INDEX:
            if previous not in (Opcode.CHUNK, Opcode.MESSAGE_INDEX) or _index_count(
                    record, 0) is None:
                raise _Damaged("a damaged or misplaced message index record")
        elif opcode in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            if self.chunked:
                raise _Damaged(f"a {Opcode(opcode).name.lower()} record outside the chunks of "
                               "a chunked file")
            return _Chunk(_records(record, 0, len(record)))
        elif opcode in (Opcode.HEADER, Opcode.FOOTER) and previous != Opcode.HEADER:
            raise _Damaged(f"a misplaced {Opcode(opcode).name.lower()} record")
        elif opcode == Opcode.METADATA:
            try:
                meta = Metadata.read(ReadDataStream(BytesIO(record[9:])))
            except (EndOfFile, UnicodeDecodeError, struct.error) as exc:
                raise _Damaged(f"a metadata record does not parse: {type(exc).__name__}"
                               ) from exc
            self.scan.metadata[meta.name] = dict(meta.metadata)
        return None

    def _yield(self, chunk: _Chunk) -> Iterator[tuple[str, int, bytes]]:
        for item in chunk.records:
            if isinstance(item, tuple):
                channel, log_time, data = item
                topic = self.channels.get(channel)
                if topic is None and self.footer is not None and not self.orphans:
                    self._summary_channels()
                    topic = self.channels.get(channel)
                if topic is None:
                    self.orphans[channel] += 1
                    continue
                self.scan.counts[topic] += 1
                self.read, self.last = self.read + 1, log_time
                yield topic, log_time, data
            elif isinstance(item, Schema):
                self.schemas[item.id] = item.name
            else:
                self.channels[item.id] = item.topic
                self.scan.types[item.topic] = self.schemas.get(item.schema_id, "")

    def _chunk(self, record: bytes) -> _Chunk:
        """The records of a chunk record (its bytes), checked against the chunk's CRC."""
        start, end, size, crc, compression, at = _chunk_header(record, 0, len(record))
        stored = len(record) - at
        if compression == "":
            if size != stored:
                raise _Damaged(f"a chunk's header is damaged (uncompressed size {size}, "
                               f"{stored} bytes stored)")
            computed = zlib.crc32(memoryview(record)[at:]) if crc else 0
            if computed != crc:
                raise _Damaged(f"chunk CRC mismatch (stored {crc:#010x}, computed "
                               f"{computed:#010x})")
            return _Chunk(_records(record, at, len(record)))
        try:  # a compressed chunk (not written here): the mcap library decompresses and checks
            parsed = breakup_chunk(Chunk(compression, record[at:], end, start, crc, size),
                                   validate_crc=True)
        except Exception as exc:  # any failure of a damaged chunk is damage
            raise _Damaged(f"a {compression} chunk does not decompress or check: "
                           f"{type(exc).__name__} {exc}") from exc
        return _Chunk([(r.channel_id, r.log_time, r.data) if isinstance(r, Message) else r
                       for r in parsed if isinstance(r, (Message, Schema, Channel))])

    def _finish(self, pos: int, crc: int | None) -> None:
        """At DataEnd: check the data section CRC and the footer's summary CRC."""
        mm = self._mm
        if pos + _DATA_END_BYTES > self.size or mm[pos] != Opcode.DATA_END:
            self._stop(f"DataEnd at byte {pos} is damaged")
            return
        (stored,) = struct.unpack_from("<I", mm, pos + 9)
        if stored and crc is not None and crc != stored:
            self._damage(0, pos, f"the data section CRC does not match (stored {stored:#010x}, "
                         f"computed {crc:#010x}): damage outside the chunks")
        if self.footer is None:
            self._damage(pos + _DATA_END_BYTES, self.size - pos - _DATA_END_BYTES,
                         "the summary or the footer is damaged")
            return
        footer_at = self.size - len(MAGIC) - _FOOTER_BYTES
        start = self.footer.summary_start or footer_at
        if self.footer.summary_crc:
            computed = _crc_of(mm, start, footer_at + 25)
            if computed != self.footer.summary_crc:
                self._damage(start, footer_at - start, f"the summary CRC does not match "
                             f"(stored {self.footer.summary_crc:#010x}, computed "
                             f"{computed:#010x})")

    def _find_footer(self) -> None:
        """Where the data section ends, from the footer (None without a valid one)."""
        mm, at = self._mm, self.size - len(MAGIC) - _FOOTER_BYTES
        if at < len(MAGIC) + _DATA_END_BYTES or mm[self.size - len(MAGIC):] != MAGIC:
            return
        opcode, length, summary, offsets, crc = struct.unpack_from("<BQQQI", mm, at)
        data_end = (summary or at) - _DATA_END_BYTES
        if (opcode != Opcode.FOOTER or length != 20 or not len(MAGIC) <= data_end <= at - 13
                or mm[data_end] != Opcode.DATA_END):
            return
        self.footer = Footer(summary, offsets, crc)
        self.data_end = data_end

    def _summary_records(self) -> list[Any]:
        """The schemas, channels and chunk indexes of the summary (empty without one, or when
        it does not parse)."""
        if self._summary is None:
            self._summary = []
            if self.footer is not None and self.footer.summary_start:
                start, end = self.footer.summary_start, self.size - len(MAGIC) - _FOOTER_BYTES
                stream = ReadDataStream(BytesIO(self._mm[start:end]))
                try:
                    while stream.count < end - start:
                        opcode, length = stream.read1(), stream.read8()
                        reader = _SUMMARY_READERS.get(opcode)
                        if reader is None:
                            stream.read(length)
                        else:
                            self._summary.append(reader(stream))
                except (EndOfFile, UnicodeDecodeError, struct.error):
                    pass
        return self._summary

    def _summary_channels(self) -> None:
        """Schemas and channels from the summary (when a damaged chunk held their records)."""
        records = self._summary_records()
        for item in records:
            if isinstance(item, Schema):
                self.schemas.setdefault(item.id, item.name)
        for item in records:
            if isinstance(item, Channel) and item.id not in self.channels:
                self.channels[item.id] = item.topic
                self.scan.types.setdefault(item.topic, self.schemas.get(item.schema_id, ""))

    def _resync(self, start: int) -> int | None:
        """The offset of the next intact chunk after ``start`` (or of DataEnd, from the
        footer); None if there is neither."""
        mm = self._mm
        limit = self.data_end if self.data_end is not None else self.size
        at = mm.find(b"\x06", start, limit)
        while at != -1:
            if at + 9 <= limit:
                _, length = _RECORD.unpack_from(mm, at)
                if at + 9 + length <= limit:
                    with contextlib.suppress(_Damaged):
                        _chunk_header(mm, at, at + 9 + length)  # cheap, before any copy
                        self._chunk(mm[at:at + 9 + length])
                        return at
            at = mm.find(b"\x06", at + 1, limit)
        return self.data_end

    def _lost(self, pos: int, end: int) -> tuple[int | None, tuple[int, int] | None]:
        """The number and log times of the messages of the damaged chunk at ``pos``: from the
        summary's chunk index, else from the message index records after it (at ``end``) and
        its header, when those look intact."""
        mm = self._mm
        for index in self._summary_records():
            if isinstance(index, ChunkIndex) and index.chunk_start_offset == pos:
                counts = [_index_count(mm, at) for at in index.message_index_offsets.values()]
                return (None if None in counts else sum(cast(list[int], counts)),
                        (index.message_start_time, index.message_end_time))
        times = None
        if pos + 9 + _CHUNK.size <= self.size and mm[pos] == Opcode.CHUNK:
            start, stop = struct.unpack_from("<QQ", mm, pos + 9)
            times = (start, stop) if start <= stop else None
        total, at = 0, end
        while at + 9 <= self.size and mm[at] == Opcode.MESSAGE_INDEX:
            count = _index_count(mm, at)
            if count is None:
                return None, times
            total, at = total + count, at + 9 + 6 + 16 * count
        return (total if at > end else None), times

    def _damage(self, offset: int, length: int, what: str, messages: int | None = None,
                log_times: tuple[int, int] | None = None) -> None:
        self.scan.damaged.append(Damage(self.path.name, offset, length, what, messages,
                                        log_times))

    def _stop(self, why: str) -> None:
        self.scan.stopped = (f"{self.path.name} ({self.size} bytes) is damaged or cut short "
                             f"({why}); read {self.read} messages, the last logged at "
                             f"{self.last} ns")


def _chunk_header(data: bytes | mmap.mmap, pos: int, end: int
                  ) -> tuple[int, int, int, int, str, int]:
    """The fields of the chunk record in ``data[pos:end]``: message start and end time,
    uncompressed size, CRC, compression, and where its records start.

    Raises:
        _Damaged: If they do not fit the record.
    """
    at = pos + 9 + _CHUNK.size
    if at + 8 > end:
        raise _Damaged("a chunk too short for its header")
    start, stop, size, crc, n = _CHUNK.unpack_from(data, pos + 9)
    if n > 16 or at + n + 8 > end:
        raise _Damaged(f"a chunk's header is damaged (compression name of {n} bytes)")
    compression = bytes(data[at:at + n]).decode("utf-8", "replace")
    (stored,) = struct.unpack_from("<Q", data, at + n)
    at += n + 8
    if at + stored != end:
        raise _Damaged(f"a chunk's header is damaged ({stored} bytes of records in a record "
                       f"of {end - at})")
    return start, stop, size, crc, compression, at - pos


def _index_count(data: bytes | mmap.mmap, at: int) -> int | None:
    """The entries of the message index record at ``data[at]`` (None if it is not one)."""
    if at + 9 + _INDEX.size > len(data) or data[at] != Opcode.MESSAGE_INDEX:
        return None
    (length,) = struct.unpack_from("<Q", data, at + 1)
    _, entries = _INDEX.unpack_from(data, at + 9)
    if entries % 16 or entries + _INDEX.size != length or at + 9 + length > len(data):
        return None
    return entries // 16


def _crc_of(mm: mmap.mmap, start: int, end: int, block: int = 2**24) -> int:
    crc = 0
    for at in range(start, end, block):
        crc = zlib.crc32(mm[at:min(end, at + block)], crc)
    return crc


def _records(data: bytes, at: int, end: int) -> list[tuple[int, int, bytes] | Schema | Channel]:
    """The messages, schemas and channels among the records in ``data[at:end]``.

    Raises:
        _Damaged: If a record runs past ``end`` or does not parse.
    """
    out: list[tuple[int, int, bytes] | Schema | Channel] = []
    while at < end:
        if at + 9 > end:
            raise _Damaged(f"a record header cut off at byte {at} of {end}")
        opcode, length = _RECORD.unpack_from(data, at)
        body, at = at + 9, at + 9 + length
        if at > end:
            raise _Damaged(f"a record ({length} bytes) runs past its container")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE.size:
                raise _Damaged(f"a message record of {length} bytes")
            channel, _, log_time, _ = _MESSAGE.unpack_from(data, body)
            out.append((channel, log_time, data[body + _MESSAGE.size:at]))
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                stream = ReadDataStream(BytesIO(data[body:at]))
                out.append(Schema.read(stream) if opcode == Opcode.SCHEMA
                           else Channel.read(stream))
            except (EndOfFile, UnicodeDecodeError, struct.error) as exc:
                raise _Damaged(f"a {Opcode(opcode).name.lower()} record does not parse: "
                               f"{type(exc).__name__}") from exc
    return out
