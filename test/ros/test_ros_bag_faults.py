"""The recorder node on a full disk, over real DDS: a file size limit (``RLIMIT_FSIZE``) in the
recorder's own process makes its bag writes fail with EFBIG, as a full disk fails them with
ENOSPC (no root, no tmpfs needed)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sensor_msgs.msg import LaserScan

from arl_planner.bag.bag import decode
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.contract.topics import default_topics
from arl_planner.ros import ros_io

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[2]
TOPICS = default_topics()
RANGES = 20_000  # 80 KB a scan: the limit is reached after a few dozen
LIMITED = """
import resource, runpy, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
limit = int(sys.argv.pop(1))
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
runpy.run_module("arl_planner.bag.recorder_node", run_name="__main__", alter_sys=True)
"""


def test_a_full_disk_stops_the_recorder_with_a_clear_error_and_a_readable_bag(
        probe, tmp_path: Path) -> None:
    limit = 3_000_000
    with (tmp_path / "recorder.log").open("w") as log:
        recorder = subprocess.Popen(
            [sys.executable, "-c", LIMITED, str(limit), "--ros-args", "-p",
             f"bag_dir:={tmp_path}", "-p", "run:=full", "-p", "flush_period:=0.1"],
            cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        pub = probe.node.create_publisher(LaserScan, TOPICS.lidar.name,
                                          ros_io.writer_profile(TOPICS.lidar.qos))
        probe.wait_for(lambda: pub.get_subscription_count() > 0, "the recorder's subscription",
                       30)
        sent, deadline = 0, time.monotonic() + 30
        while recorder.poll() is None and time.monotonic() < deadline:
            msg = LaserScan(ranges=[float(sent)] * RANGES)
            msg.header.stamp.sec = sent
            pub.publish(msg)
            sent += 1
            probe.executor.spin_once(timeout_sec=0.02)
        code = recorder.wait(10)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    output = (tmp_path / "recorder.log").read_text()
    assert code == 1, output
    assert "recording stopped: writing" in output and "File too large" in output, output
    assert "the disk is full or the file size limit was reached" in output, output

    bag = tmp_path / "full"
    assert (bag / "full.mcap").stat().st_size <= limit
    scan = open_bag(bag)
    assert scan.finalised and "File too large" in scan.write_error  # metadata.yaml made it
    scans = [decode(scan.types[t], raw) for t, _, raw in iter_messages(scan)
             if t == TOPICS.lidar.name]
    assert scan.stopped is None and scan.damaged == []
    assert 10 < len(scans) < sent, (len(scans), sent)
    # The scans up to the failure, in order, each whole.
    stamps = [m.header.stamp.sec for m in scans]
    assert stamps == sorted(set(stamps)) and stamps[0] == 0
    assert all(len(m.ranges) == RANGES and m.ranges[0] == m.header.stamp.sec for m in scans)
    assert f"message_count: {len(scans)}" in (bag / "metadata.yaml").read_text()
