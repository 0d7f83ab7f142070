"""Bags under faults, without DDS: real CRCs in what is written, damaged chunks skipped and
reported with their offset while the rest is read, a full disk (a file size limit in a child
process, ENOSPC in this one), and readers that stream instead of holding the bag's frames."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import weakref
import zlib
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, DataEnd, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.rosbag2 import StoragePlugin, Writer

from arl_planner.apps import cli
from arl_planner.apps.offline_recording import record_offline
from arl_planner.bag import bag as bag_module
from arl_planner.bag import bag_eval, bag_write
from arl_planner.bag.bag_eval import bag_transitions, evaluate_bag
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.bag_report import format_bag_report
from arl_planner.bag.bag_write import BagWriteError, BagWriter
from arl_planner.contract.topics import default_topics
from arl_planner.rl.policy import resolve_policy
from arl_planner.ros import ros_io

TOPICS = default_topics()
REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("faults") / "run"
    record_offline(path, 2, scenario="straight", seed=3)
    return path


def _chunks(mcap: Path) -> list[tuple[int, int, list[tuple[str, int, bytes]]]]:
    """(offset, length, messages) of each chunk, as the mcap library reads the intact file."""
    with mcap.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    spans = sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)
    topics = {c.id: c.topic for c in summary.channels.values()}
    chunks = [r for r in StreamReader(str(mcap), emit_chunks=True).records
              if isinstance(r, Chunk)]
    assert len(chunks) == len(spans) >= 6
    return [(offset, length, [(topics[m.channel_id], m.log_time, m.data)
                              for m in breakup_chunk(chunk) if isinstance(m, Message)])
            for (offset, length), chunk in zip(spans, chunks, strict=True)]


def test_written_bags_carry_real_crcs(recorded: Path) -> None:
    mcap = recorded / "run.mcap"
    records = list(StreamReader(str(mcap), emit_chunks=True).records)
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc == zlib.crc32(c.data) != 0 for c in chunks)
    (data_end,) = [r for r in records if isinstance(r, DataEnd)]
    (footer,) = [r for r in records if isinstance(r, Footer)]
    assert data_end.data_section_crc != 0 and footer.summary_crc != 0
    # The mcap library checks the chunk and data section CRCs; its indexed reader the summary.
    scan = open_bag(recorded)
    n = sum(1 for _ in iter_messages(scan))
    assert scan.stopped is None and scan.damaged == []
    assert sum(isinstance(r, Message) for r in StreamReader(str(mcap),
                                                            validate_crcs=True).records) == n
    with mcap.open("rb") as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) == n


def test_bags_without_crcs_are_still_read(recorded: Path, tmp_path: Path) -> None:
    """Bags recorded before CRCs were written (rosbags' own MCAP writer leaves them 0)."""
    scan = open_bag(recorded)
    source = list(iter_messages(scan))
    writer = Writer(tmp_path / "old", version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    types = scan.types
    conns: dict = {}
    for topic, t, raw in source:
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, types[topic],
                                                 typestore=bag_module.typestore())
        writer.write(conns[topic], t, raw)
    writer.close()
    assert {r.uncompressed_crc for r in StreamReader(str(tmp_path / "old" / "old.mcap"),
                                                     emit_chunks=True).records
            if isinstance(r, Chunk)} == {0}
    scan = open_bag(tmp_path / "old")
    assert list(iter_messages(scan)) == source and scan.damaged == [] and scan.stopped is None


def _flip(mcap: Path, at: int, n: int = 64) -> None:
    data = bytearray(mcap.read_bytes())
    data[at:at + n] = bytes(b ^ 0xFF for b in data[at:at + n])
    mcap.write_bytes(bytes(data))


# 12 trials: the first chunk (it holds the channel definitions), the second, a middle one and
# the last, each hit in its record header, in its chunk header (sizes, CRC, compression), and
# in its messages (middle, end).
@pytest.mark.parametrize("chunk, where", [
    (0, "header"), (0, "middle"), (1, "header"), (1, "fields"), (1, "middle"), (1, "end"),
    ("mid", "fields"), ("mid", "middle"), ("mid", "end"), (-1, "header"), (-1, "middle"),
    (-1, "end")])
def test_a_damaged_chunk_is_reported_at_its_offset_and_the_rest_is_read(
        recorded: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], chunk, where
) -> None:
    chunks = _chunks(recorded / "run.mcap")
    index = (len(chunks) // 2 if chunk == "mid" else chunk) % len(chunks)
    offset, length, lost = chunks[index]
    at = offset + {"header": 0, "fields": 20, "middle": length // 2, "end": length - 200}[where]
    bag = tmp_path / "bag"
    shutil.copytree(recorded, bag)
    _flip(bag / "run.mcap", at)

    scan = open_bag(bag)
    read = list(iter_messages(scan))
    assert [(d.offset, d.messages) for d in scan.damaged] == [(offset, len(lost))], scan.damaged
    assert read == [m for i, (_, _, msgs) in enumerate(chunks) if i != index for m in msgs]
    assert scan.stopped is None

    report, _ = evaluate_bag(bag)  # the rest is evaluated; episodes that lost steps are named
    assert report["damaged"][0]["offset"] == offset
    assert f"at byte {offset}" in format_bag_report(report)
    assert cli.main(["bag", "eval", str(bag), "--no-plots"]) == 0
    out = capsys.readouterr().out
    assert f"damaged, skipped: run.mcap at byte {offset}" in out and "episodes" in out


def test_damage_in_a_bag_cut_short_is_stepped_over(recorded: Path, tmp_path: Path) -> None:
    chunks = _chunks(recorded / "run.mcap")
    bag = tmp_path / "killed"
    bag.mkdir()
    data = (recorded / "run.mcap").read_bytes()
    (bag / "killed.mcap").write_bytes(data[:chunks[-2][0] + 100])  # no summary, no footer
    _flip(bag / "killed.mcap", chunks[2][0] + 500)
    scan = open_bag(bag)
    read = list(iter_messages(scan))
    assert [d.offset for d in scan.damaged] == [chunks[2][0]]
    assert read == [m for i, (_, _, msgs) in enumerate(chunks[:-2]) if i != 2 for m in msgs]
    assert "cut short" in scan.stopped


def test_the_policy_and_transitions_read_past_damage(recorded: Path, tmp_path: Path) -> None:
    chunks = _chunks(recorded / "run.mcap")
    bag = tmp_path / "bag"
    shutil.copytree(recorded, bag)
    _flip(bag / "run.mcap", chunks[3][0] + 1000)
    report, _ = evaluate_bag(bag, policy=resolve_policy("default"))
    assert report["policy"]["agreement"] == 1.0 and report["damaged_episodes"] == [0]
    full, _ = evaluate_bag(recorded, policy=resolve_policy("default"))
    assert 0 < report["policy"]["frames"] < full["policy"]["frames"]
    assert report["episodes"] == full["episodes"][1:]
    assert 0 < len(list(bag_transitions(bag))) < len(list(bag_transitions(recorded)))


# --- a full disk ------------------------------------------------------------------------------

_COPY_UNDER_LIMIT = """
import json, resource, signal, sys
from pathlib import Path
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
limit = int(sys.argv[3])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.bag_write import BagWriteError, BagWriter
from arl_planner.contract.topics import default_topics
from arl_planner.ros.transforms import TF_QOS
qos = {s.name: s.qos for s in default_topics().topics.values()} | TF_QOS
bag, error, n = BagWriter(Path(sys.argv[2])), None, 0
try:
    scan = open_bag(Path(sys.argv[1]))
    for n, (topic, t, raw) in enumerate(iter_messages(scan), 1):
        bag.add_topic(topic, scan.types[topic], [qos[topic]])
        bag.write(topic, t, raw)
        if n % 50 == 0:
            bag.flush()
except BagWriteError as exc:
    error = str(exc)
try:
    bag.close()
    closed = None
except BagWriteError as exc:
    closed = str(exc)
print(json.dumps({"error": error, "closed": closed, "taken": n,
                  "written": bag.written().total()}))
"""


def test_a_full_disk_leaves_a_valid_bag_up_to_the_failure(recorded: Path,
                                                          tmp_path: Path) -> None:
    limit = (recorded / "run.mcap").stat().st_size * 2 // 3
    out = subprocess.run([sys.executable, "-c", _COPY_UNDER_LIMIT, str(recorded),
                          str(tmp_path / "full"), str(limit)], capture_output=True, text=True,
                         cwd=REPO, timeout=60, check=True).stdout
    result = json.loads(out.splitlines()[-1])
    assert "File too large" in result["error"] and "disk is full" in result["error"]
    assert result["closed"].endswith("metadata.yaml lists what the file holds")
    source = list(iter_messages(open_bag(recorded)))
    assert 0 < result["written"] < result["taken"] < len(source)

    mcap = tmp_path / "full" / "full.mcap"
    assert mcap.stat().st_size <= limit
    scan = open_bag(tmp_path / "full")
    assert scan.finalised and scan.write_error == result["error"]
    assert list(iter_messages(scan)) == source[:result["written"]]  # all up to the failure
    assert scan.stopped is None and scan.damaged == []
    assert sum(1 for _ in StreamReader(str(mcap), validate_crcs=True).records) > 0  # valid MCAP
    meta = (tmp_path / "full" / "metadata.yaml").read_text()
    assert f"message_count: {result['written']}" in meta
    report, _ = evaluate_bag(tmp_path / "full")
    assert report["write_error"] == result["error"] and report["incomplete_episodes"]
    assert "the recording ended on a write error" in format_bag_report(report)


def test_no_room_for_metadata_is_said_and_the_file_still_reads(
        recorded: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source = list(iter_messages(open_bag(recorded)))
    bag = BagWriter(tmp_path / "enospc")
    for key in ("episode_step", "odom"):
        bag.add_topic(TOPICS.topics[key].name, TOPICS.topics[key].type, [TOPICS.topics[key].qos])
    wanted = [m for m in source if m[0] in (TOPICS.episode_step.name, TOPICS.odom.name)]
    real_write, room = os.write, 100_000

    def full_disk(fd: int, data) -> int:  # the bag's disk holds 100 KB: a write fills it up
        if not os.readlink(f"/proc/self/fd/{fd}").endswith(".mcap"):
            return real_write(fd, data)
        free = room - os.fstat(fd).st_size
        if free <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, memoryview(data)[:free])

    monkeypatch.setattr(bag_write.os, "write", full_disk)
    with pytest.raises(BagWriteError, match="No space left on device"):
        for i, (topic, t, raw) in enumerate(wanted):
            bag.write(topic, t, raw)
            if i % 20 == 19:
                bag.flush()
    with pytest.raises(BagWriteError, match="messages after them are lost"):
        bag.write(*wanted[-1])  # and it stays failed

    def no_room(self: Path, *args, **kwargs) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", no_room)
    with pytest.raises(BagWriteError, match=r"metadata\.yaml could not be written either"):
        bag.close()
    monkeypatch.undo()
    scan = open_bag(tmp_path / "enospc")
    assert not scan.finalised
    assert list(iter_messages(scan)) == wanted[:bag.written().total()]
    assert scan.stopped is None and scan.damaged == []


def test_no_room_for_metadata_alone_leaves_a_complete_file(
        recorded: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    source = [m for m in iter_messages(open_bag(recorded)) if m[0] == TOPICS.odom.name]
    bag = BagWriter(tmp_path / "nometa")
    bag.add_topic(TOPICS.odom.name, TOPICS.odom.type, [TOPICS.odom.qos])
    for message in source:
        bag.write(*message)

    def no_room(self: Path, *args, **kwargs) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(Path, "write_text", no_room)
    with pytest.raises(BagWriteError, match=r"nometa\.mcap is complete and reads without it"):
        bag.close()
    monkeypatch.undo()
    scan = open_bag(tmp_path / "nometa")
    assert list(iter_messages(scan)) == source and not scan.finalised
    assert scan.stopped is None and scan.damaged == []
    assert sorted(p.name for p in (tmp_path / "nometa").iterdir()) == ["nometa.mcap"]


# --- streaming readers ------------------------------------------------------------------------

def test_readers_hold_a_bounded_number_of_frames(recorded: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    live: set[int] = set()
    made = [0, 0]  # frames built, the most alive at once

    class Counted(ros_io.FrameMessages):
        def __init__(self, **parts) -> None:
            super().__init__(**parts)
            made[0] += 1
            live.add(id(self))
            made[1] = max(made[1], len(live))
            weakref.finalize(self, live.discard, id(self))

    monkeypatch.setattr(ros_io, "FrameMessages", Counted)
    report, _ = evaluate_bag(recorded, policy=resolve_policy("default"))
    assert report["policy"]["frames"] > 100 and made[0] > 100
    assert made[1] <= 2, made
    made[:] = [0, 0]
    assert len(list(bag_transitions(recorded))) > 100 and made[1] <= 2, made


def test_transitions_come_before_the_bag_is_read(recorded: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    read = [0]
    real = bag_eval.iter_messages

    def counted(scan):
        for message in real(scan):
            read[0] += 1
            yield message

    monkeypatch.setattr(bag_eval, "iter_messages", counted)
    total = sum(1 for _ in iter_messages(open_bag(recorded)))
    transitions = bag_transitions(recorded)
    next(transitions)
    assert read[0] < total / 10  # the first transition, after a few frames
    rest = sum(1 for _ in transitions)
    assert read[0] == total and rest > 100
