"""Bags without DDS: writing raw CDR, reading back (also after a crash), bad bags, offline
metrics, the candidate policy open-loop, transitions for offline learning."""

from __future__ import annotations

import hashlib
import itertools
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from arl_planner.apps.offline_recording import record_offline
from arl_planner.bag import metadata
from arl_planner.bag.bag import BagError
from arl_planner.bag.bag_eval import (
    Recording,
    bag_transitions,
    episode_versions,
    evaluate_bag,
    load_recording,
    success_trend,
    version_runs,
)
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.bag_report import format_bag_report, plot_bag
from arl_planner.bag.bag_write import BagWriter
from arl_planner.bag.metadata import RUN_RECORD, VERSIONS_RECORD, RunMetadata, git_revision
from arl_planner.contract.topics import default_topics
from arl_planner.rl.metrics import summarise
from arl_planner.rl.policy import resolve_policy
from arl_planner.ros import ros_io
from arl_planner.ros.transforms import TF, TF_QOS, TF_TYPE

TOPICS = default_topics()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("bags") / "run"
    return path, record_offline(path, 2, scenario="straight", seed=3)


def test_bag_is_rosbag2_mcap_v9_with_qos_and_type_hashes(recorded) -> None:
    path, _ = recorded
    with Reader(path) as reader:  # rosbags reads it back as a rosbag2 bag
        assert reader.message_count > 0
        conns = {c.topic: c for c in reader.connections}
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    step = conns[TOPICS.episode_step.name]
    assert step.digest.startswith("RIHS01_")
    assert step.ext.offered_qos_profiles[0].depth == TOPICS.episode_step.qos.depth
    with (path / "run.mcap").open("rb") as f:  # and so does the mcap library
        summary = make_reader(f).get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_a_bag_is_never_overwritten(recorded) -> None:
    path, _ = recorded
    with pytest.raises(BagError, match="exists already; a bag is never overwritten"):
        BagWriter(path)


def test_offline_metrics_equal_those_of_the_run(recorded, tmp_path: Path) -> None:
    path, records = recorded
    report, rec = evaluate_bag(path)
    assert report["summary"] == summarise(records, dt=0.1)
    assert report["finalised"] and report["stopped"] is None
    assert [e["outcome"] for e in report["episodes"]] == [r.outcome for r in records]
    assert [p.name for p in plot_bag(report, rec, tmp_path)] == ["episodes.png",
                                                                 "trajectories.png"]
    # Two episodes: two blocks of the trend; no planner ran, so no policy version.
    assert [b["episodes"] for b in report["trend"]] == [[0, 1], [1, 2]]
    assert report["versions"] == [{"version": None, "first_episode": 0, "episodes": 2,
                                   "live_from_ns": None,
                                   "success": report["summary"]["outcomes"]["success"]["rate"]}]


def test_an_offline_bag_holds_the_transforms_and_the_metadata(recorded,
                                                              check_transforms) -> None:
    path, records = recorded
    assert check_transforms(path) == sum(r.steps + 1 for r in records)
    with (path / "run.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        records_read = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert schemas[TF].name == TF_TYPE and schemas[TF].encoding == "ros2msg"
    assert b"geometry_msgs/TransformStamped[] transforms" in schemas[TF].data
    run = records_read[RUN_RECORD]
    actor = resolve_policy("default") / "actor.safetensors"
    assert run == {"scenario": "straight", "seed": "3",
                   "map_seeds": json.dumps({str(i): r.map_seed for i, r in enumerate(records)}),
                   "policy": "default", "policy_path": str(resolve_policy("default").resolve()),
                   "policy_sha256": hashlib.sha256(actor.read_bytes()).hexdigest(),
                   "git_revision": git_revision(), "recorded_by": "offline"}
    assert records_read[VERSIONS_RECORD] == {}  # no planner ran
    # Read back by the bag layer and shown by arl bag eval.
    report, rec = evaluate_bag(path)
    assert rec.scan.metadata[RUN_RECORD] == run and "rosbag2" in rec.scan.metadata
    assert report["recording"] == RunMetadata.from_records(records_read).as_dict()
    assert report["recording"]["map_seeds"] == {str(i): r.map_seed
                                                for i, r in enumerate(records)}
    assert report["skipped_unknown_types"] == {}  # /tf is read without tf2_msgs
    text = format_bag_report(report)
    assert "recorded (offline, git " in text and "scenario straight seed 3" in text
    assert f"sha256 {run['policy_sha256'][:12]}" in text


def test_the_metadata_gathers_what_the_topics_say() -> None:
    meta = RunMetadata("arl_recorder", git_revision="abc1234")
    meta.planner_status({"policy": "nope-not-a-policy", "policy_version": "-1"}, 5)
    assert (meta.policy, meta.policy_path, meta.policy_sha256) == ("nope-not-a-policy", "", "")
    for stamp, version in ((10, "0"), (20, "0"), (35, "1"), (50, ""), (60, "2")):
        meta.planner_status({"policy": "default", "policy_version": version}, stamp)
    meta.outcome({"scenario": "s1", "seed": "4", "episode": "0", "map_seed": "77"})
    meta.outcome({"scenario": "s1", "seed": "4", "episode": "1", "map_seed": "78"})
    assert meta.versions == {-1: 5, 0: 10, 1: 35, 2: 60}  # when each first went live
    records = meta.records()
    assert records[VERSIONS_RECORD] == {"-1": "5", "0": "10", "1": "35", "2": "60"}
    assert records[RUN_RECORD]["map_seeds"] == '{"0": 77, "1": 78}'
    back = RunMetadata.from_records(records)
    assert back == meta
    assert RunMetadata.from_records({"rosbag2": {}}) is None
    runs = version_runs([{"outcome": "success", "policy_version": v} for v in (0, 0, 2)],
                        meta.versions)
    assert [(r["version"], r["live_from_ns"]) for r in runs] == [(0, 10), (2, 60)]


def test_each_episode_gets_the_policy_version_live_at_its_last_frame() -> None:
    rec = Recording(scan=None)  # type: ignore[arg-type]
    for episode, stamps in ((0, (100, 200)), (1, (300, 400)), (2, (500,))):
        previous = stamps[0] - 100
        for step, stamp in enumerate(stamps, 1):
            values = {"episode": str(episode), "step": str(step), "steering": "0",
                      "speed": "1", "previous_stamp_ns": str(previous)}
            rec.steps.append((stamp, values))
            rec.episodes.step(values, stamp)
            previous = stamp
        rec.episodes.outcome({"episode": str(episode), "outcome": "success", "reward": "1",
                              "steps": str(len(stamps)), "route_completion": "1",
                              "map_seed": "0"})
    rec.versions += [(350, 2), (50, 0), (200, 1)]  # in any order
    assert episode_versions(rec) == {0: 1, 1: 2, 2: 2}
    rec.versions.clear()
    assert episode_versions(rec) == {0: None, 1: None, 2: None}


def test_the_report_shows_the_trend_and_the_versions() -> None:
    episodes = [{"outcome": "success" if i > 5 else "out_of_road", "policy_version": i // 4}
                for i in range(10)]
    runs = version_runs(episodes)
    assert [(r["version"], r["first_episode"], r["episodes"], r["success"]) for r in runs] == [
        (0, 0, 4, 0.0), (1, 4, 4, 0.5), (2, 8, 2, 1.0)]
    trend = success_trend([e["outcome"] for e in episodes])
    assert [b["success"] for b in trend] == [0, 0, 0, 1, 1]


def test_the_driving_policy_agrees_with_itself_open_loop(recorded) -> None:
    path, _ = recorded
    report, _ = evaluate_bag(path, policy=resolve_policy("default"))
    assert report["policy"]["agreement"] == 1.0
    assert report["policy"]["mean_abs_diff"]["steering"] < 1e-5
    assert report["policy"]["q_candidate_mean"] == pytest.approx(
        report["policy"]["q_recorded_mean"], abs=1e-3)


def test_transitions_from_a_bag_chain_observations(recorded) -> None:
    path, records = recorded
    transitions = list(bag_transitions(path))
    assert len(transitions) == sum(r.steps for r in records)
    assert sum(t.done for t in transitions) == sum(r.outcome != "timeout" for r in records)
    for a, b in itertools.pairwise(transitions):
        if not a.done:
            np.testing.assert_array_equal(a.next_state, b.state)


def test_a_truncated_bag_is_read_up_to_the_damage(recorded, tmp_path: Path) -> None:
    path, _ = recorded
    cut = tmp_path / "cut"
    cut.mkdir()
    data = (path / "run.mcap").read_bytes()
    # A kill -9: no summary, no footer, the last chunk half-written.
    (cut / "cut.mcap").write_bytes(data[: int(len(data) * 0.8)])
    scan = open_bag(cut)
    n = sum(1 for _ in iter_messages(scan))
    assert not scan.finalised and n > 0
    assert "damaged or cut short" in scan.stopped and f"read {n} messages" in scan.stopped
    report, _ = evaluate_bag(cut)
    assert report["stopped"] == scan.stopped
    full, _ = evaluate_bag(path)
    assert report["summary"]["episodes"] >= 1 and report["incomplete_episodes"] == [1]
    assert report["episodes"] == full["episodes"][:len(report["episodes"])]


def _copy_bag(source: Path, bag: BagWriter, change=lambda _topic, raw: raw) -> BagWriter:
    """Write every message of ``source`` into ``bag``, through ``change(topic, raw)``."""
    qos = {s.name: s.qos for s in TOPICS.topics.values()} | TF_QOS
    scan = open_bag(source)
    for topic, t, raw in iter_messages(scan):
        bag.add_topic(topic, scan.types[topic], [qos[topic]])
        bag.write(topic, t, change(topic, raw))
    return bag


def test_a_bag_missing_topics_is_refused_naming_them(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / "odom_only")
    bag.add_topic(TOPICS.odom.name, TOPICS.odom.type, [TOPICS.odom.qos])
    bag.close()
    with pytest.raises(BagError, match=r"lacks the topics \['/arl/episode/outcome', "
                                       r"'/arl/episode/step'\]"):
        evaluate_bag(tmp_path / "odom_only")


def test_unknown_types_are_skipped_with_a_warning(recorded, tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    path, records = recorded
    bag = BagWriter(tmp_path / "extra")
    bag.add_topic("/extra", "tf2_msgs/msg/TF2Error", [TOPICS.odom.qos])
    _copy_bag(path, bag).write("/extra", 1, b"\x00\x01\x00\x00" + b"\x00" * 12)
    bag.close()
    original = ros_io.message_type

    def not_installed(name: str) -> type:  # a machine without tf2_msgs
        if name.startswith("tf2_msgs/"):
            raise ValueError(f"message type {name!r} is not installed here")
        return original(name)

    monkeypatch.setattr(ros_io, "message_type", not_installed)
    # /tf and /tf_static are read without tf2_msgs: no warning for them.
    with pytest.warns(UserWarning, match="topic /extra: message type 'tf2_msgs/msg/TF2Error' "
                                         "is unknown here; its 1 messages are skipped"):
        report, _ = evaluate_bag(tmp_path / "extra")
    assert report["skipped_unknown_types"] == {"/extra": "tf2_msgs/msg/TF2Error"}
    assert report["summary"] == summarise(records, dt=0.1)


def test_a_malformed_path_is_refused_naming_its_topic(recorded, tmp_path: Path) -> None:
    path, _ = recorded
    centerline = TOPICS.centerline.name
    _copy_bag(path, BagWriter(tmp_path / "bad_path"),
              lambda topic, raw: b"\x00\x00\x00\x00" if topic == centerline else raw).close()
    evaluate_bag(tmp_path / "bad_path")  # the metrics do not read the Paths
    with pytest.raises(BagError, match=f"the {centerline} message logged at .* is malformed"):
        load_recording(tmp_path / "bad_path", frames=True)


@pytest.mark.parametrize("metadata, expected", [
    ("rosbag2_bagfile_information: {version: 9, storage_identifier: sqlite3, "
     "relative_file_paths: [x.db3], topics_with_message_count: []}", "expected 'mcap'"),
    ("rosbag2_bagfile_information: {version: 99, storage_identifier: mcap, "
     "relative_file_paths: [], topics_with_message_count: []}", "expected <= 9"),
    ("[not, a, mapping", "is not a rosbag2 metadata file"),
    ("rosbag2_bagfile_information: {version: 9, storage_identifier: mcap, "
     "relative_file_paths: [gone.mcap], topics_with_message_count: []}", "do not exist"),
])
def test_bad_metadata_is_refused(tmp_path: Path, metadata: str, expected: str) -> None:
    (tmp_path / "metadata.yaml").write_text(metadata)
    with pytest.raises(BagError, match=expected):
        open_bag(tmp_path)


def test_not_a_bag_is_refused(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "nothing")
    with pytest.raises(BagError, match=r"neither metadata\.yaml nor any \.mcap"):
        open_bag(tmp_path)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    scan = open_bag(tmp_path)
    assert list(iter_messages(scan)) == [] and "damaged or cut short" in scan.stopped
    shutil.rmtree(tmp_path)


def test_a_git_archive_snapshot_knows_its_revision(tmp_path, monkeypatch) -> None:
    # The long runs train from `git archive HEAD` snapshots, outside any git checkout.
    root = Path(__file__).resolve().parents[3]
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, check=True,
                          capture_output=True, text=True).stdout.strip()
    archive = subprocess.run(["git", "archive", "HEAD", "arl_planner/REVISION"], cwd=root,
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp_path)], input=archive, check=True)
    assert git_revision() == head

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(metadata.subprocess, "run", no_git)
    monkeypatch.setattr(metadata, "REVISION_FILE", tmp_path / "arl_planner" / "REVISION")
    assert git_revision() == head
    monkeypatch.setattr(metadata, "REVISION_FILE", root / "arl_planner" / "REVISION")
    assert git_revision() == "unknown"  # a checkout's file is the unfilled placeholder
