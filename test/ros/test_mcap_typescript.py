"""An independent check of the bags: a recorded run read by the official MCAP TypeScript reader
(``@mcap/core`` under node, what Foxglove reads files with; test/mcap_ts/read_mcap.mjs), which
must find every channel with its schema (/tf and /tf_static among them), the message counts
and the metadata records that the Python side wrote. ``make node-deps`` (part of ``make
test``) installs it with ``npm ci``."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from arl_planner.apps.stack import StackOptions, run_stack
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.bag.metadata import RUN_RECORD, VERSIONS_RECORD
from arl_planner.contract.topics import default_topics
from arl_planner.ros.transforms import TF_TYPE

pytestmark = pytest.mark.ros

HERE = Path(__file__).resolve().parent
READER = HERE.parent / "mcap_ts"
NODE = shutil.which("node")
if NODE is None:
    pytest.skip("node is not installed: the MCAP TypeScript check needs it",
                allow_module_level=True)
if not (READER / "node_modules" / "@mcap" / "core").is_dir():
    pytest.skip("@mcap/core is not installed: run `make node-deps` (npm ci in test/mcap_ts; "
                "skipped there when npm is missing)", allow_module_level=True)


def _python_metadata(path: Path) -> list[dict[str, object]]:
    with path.open("rb") as stream:
        return [{"name": m.name, "metadata": dict(m.metadata)}
                for m in make_reader(stream).iter_metadata()]


def test_the_typescript_reader_reads_a_recorded_bag(ros_domain: int, tmp_path: Path,
                                                    checkpoint: Path) -> None:
    options = StackOptions(scenario="s1", policy=str(checkpoint), episodes=1, seed=2,
                           domain_id=ros_domain, with_adapter=True, record=True,
                           bag_dir=tmp_path, run="run")
    summary = run_stack(options, echo=lambda _: None, log_dir=tmp_path)
    assert summary["episodes"] == 1 and summary["exit_codes"]["arl_recorder"] == 0, summary
    scan = open_bag(tmp_path / "run")
    counts = {}
    for topic, _, _ in iter_messages(scan):
        counts[topic] = counts.get(topic, 0) + 1
    (mcap_file,) = scan.files
    done = subprocess.run([NODE, str(READER / "read_mcap.mjs"), str(mcap_file)], cwd=READER,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    ts = json.loads(done.stdout)

    assert ts["header"]["profile"] == "ros2"
    # Every channel: CDR messages, its ros2msg schema by name and by text.
    known = {spec.name: spec.type for spec in default_topics().topics.values()}
    store = get_typestore(Stores.ROS2_JAZZY)
    topics = {c["topic"]: c for c in ts["channels"]}
    assert set(topics) == set(scan.types) and len(topics) == len(ts["channels"])
    for topic, channel in topics.items():
        assert (channel["messageEncoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg")
        assert channel["schemaName"] == scan.types[topic] == known.get(topic, scan.types[topic])
        assert channel["schema"] == store.generate_msgdef(channel["schemaName"],
                                                          ros_version=2)[0], topic
        assert "offered_qos_profiles" in channel["metadata"], topic
    # The counts: through the indexes, record by record, in the statistics, and as Python read.
    present = {t: n for t, n in counts.items() if n}
    assert ts["messages"] == ts["stream"]["messages"] == present
    assert {t: n for t, n in ts["statistics"]["channelMessageCounts"].items() if n} == present
    assert ts["statistics"]["messageCount"] == sum(counts.values())
    for key in (default_topics().odom.name, default_topics().episode_outcome.name,
                default_topics().planner_status.name):
        assert present.get(key), f"no {key} in the bag"
    # The transforms the recorder writes: tf2_msgs/TFMessage, one /tf per odometry message.
    assert topics["/tf"]["schemaName"] == topics["/tf_static"]["schemaName"] == TF_TYPE
    assert present["/tf"] == present[default_topics().odom.name] and present["/tf_static"] == 1
    # The CRCs the reader did not check itself, recomputed in node.
    for part in ("dataSection", "summary"):
        crc = ts["crc"][part]
        assert crc["stored"] and crc["stored"] == crc["computed"], (part, crc)
    # The metadata records: the same through the index, in the stream and from Python.
    python = _python_metadata(mcap_file)
    assert ts["metadata"] == ts["stream"]["metadata"] == python and python
    assert ts["metadataIndexes"] == [m["name"] for m in python]
    assert ts["statistics"]["metadataCount"] == len(python)
    # What was recorded (Foxglove lists these records).
    records = {m["name"]: m["metadata"] for m in ts["metadata"]}
    assert set(records) == {RUN_RECORD, VERSIONS_RECORD, "rosbag2"}
    assert (records[RUN_RECORD]["scenario"], records[RUN_RECORD]["seed"]) == ("s1", "2")
    assert records[RUN_RECORD]["policy_sha256"] and records[VERSIONS_RECORD]
    (rosbag2,) = [m for m in ts["metadata"] if m["name"] == "rosbag2"]
    info = yaml.safe_load(rosbag2["metadata"]["serialized_metadata"])  # rosbag2's own record
    assert info["message_count"] == sum(counts.values())
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in info["topics_with_message_count"]} == {t: counts.get(t, 0) for t in topics}
