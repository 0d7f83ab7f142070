"""``arl bag render``: an episode drawn from a bag alone, to MP4 and GIF."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from arl_planner.apps import cli
from arl_planner.apps.offline_recording import record_offline
from arl_planner.bag import episode_frames, render
from arl_planner.bag.bag import BagError, decode
from arl_planner.bag.bag_read import iter_messages, open_bag
from arl_planner.ros import ros_io


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("render") / "run"
    records = record_offline(path, 2, scenario="straight", seed=0)
    return path, records


def test_an_episode_holds_its_frames_rewards_and_outcome(bag: tuple[Path, list]) -> None:
    path, records = bag
    ep = episode_frames.load_episode(path, 1)
    assert ep.episode == 1 and len(ep.stamps) == records[1].steps + 1
    assert set(ep.odom) == set(ep.stamps) == set(ep.lidar) == set(ep.command)
    assert ep.outcome is not None and ep.outcome["outcome"] == records[1].outcome
    assert math.isclose(ep.reward[ep.stamps[-1]], records[1].reward, rel_tol=1e-9)
    assert ep.road, "the road markers of the episode"
    # Default: the first finished episode.
    assert episode_frames.load_episode(path).episode == 0
    with pytest.raises(BagError, match=r"no episode 7; it has episodes \[0, 1\]"):
        episode_frames.load_episode(path, 7)


def test_raw_stamps_are_the_decoded_ones(bag: tuple[Path, list]) -> None:
    path, _ = bag
    scan = open_bag(path)
    seen = 0
    for topic, _, raw in iter_messages(scan):
        msg = decode(scan.types[topic], raw)
        stamp = episode_frames.raw_stamp(topic, raw)
        if hasattr(msg, "header"):
            assert stamp == ros_io.from_time(msg.header.stamp), topic
            seen += 1
        elif hasattr(msg, "markers") and msg.markers:
            assert stamp == ros_io.from_time(msg.markers[0].header.stamp), topic
    assert seen > 100


def test_traffic_is_interpolated_between_arrays_and_versions_follow_the_status() -> None:
    ep = episode_frames.Episode(0, [0, 5, 10])
    box = episode_frames.Box(0.0, 0.0, 0.0, 4.0, 2.0, (0, 0, 1, 1))
    later = episode_frames.Box(10.0, 2.0, 0.2, 4.0, 2.0, (0, 0, 1, 1))
    ep.traffic = [(0, {("vehicles", 1): box}), (10, {("vehicles", 1): later})]
    (mid,) = ep.traffic_at(5)
    assert (mid.x, mid.y, mid.yaw) == pytest.approx((5.0, 1.0, 0.1))
    assert ep.traffic_at(20)[0].x == 10.0
    ep.versions = [(3, 0), (8, 1)]
    assert [ep.version_at(s) for s in (0, 3, 7, 8, 100)] == [0, 0, 0, 1, 1]


def test_frames_show_the_ego_at_the_centre() -> None:
    ep = episode_frames.Episode(0, [0, 1])
    ep.odom = {0: (100.0, 50.0, 0.0, 5.0), 1: (101.0, 50.0, 0.0, 5.0)}
    ep.road = [(np.array([[0.0, 48.0], [300.0, 48.0]]), (1.0, 1.0, 1.0, 1.0), 0.15)]
    image = render.Renderer(ep, (320, 192)).frame(1)
    assert image.shape == (192, 320, 3) and image.dtype == np.uint8
    centre = image[92:100, 156:164].reshape(-1, 3)
    assert (np.abs(centre.astype(int) - (0xFF, 0x47, 0x57)).sum(axis=1) < 40).any(), \
        "the ego's red box at the centre"


@pytest.mark.skipif(not render.ffmpeg_available(), reason="imageio-ffmpeg is not installed")
def test_cli_renders_an_mp4_with_every_frame(bag: tuple[Path, list], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    import imageio.v2 as imageio

    path, records = bag
    out = tmp_path / "ep0.mp4"
    assert cli.main(["bag", "render", str(path), "--episode", "0", "--out", str(out),
                     "--size", "320x192", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    hold = round(render.HOLD_LAST_S * 10)
    assert summary["frames"] == records[0].steps + 1 + hold
    assert summary["outcome"] == records[0].outcome and summary["frames_per_s"] > 0
    reader = imageio.get_reader(out)
    frames = list(reader.iter_data())  # list(reader) would take its len(): inf for a video
    reader.close()
    assert len(frames) == summary["frames"] and frames[0].shape == (192, 320, 3)


def test_gif_with_a_stride(bag: tuple[Path, list], tmp_path: Path) -> None:
    path, records = bag
    out = tmp_path / "ep1.gif"
    summary = render.render_episode(path, out, episode=1, stride=4, fps=5, size=(240, 160),
                                    progress=False)
    n = records[1].steps + 1
    assert summary["frames_drawn"] == len(range(0, n, 4)) + ((n - 1) % 4 != 0)
    with Image.open(out) as gif:
        assert gif.size == (240, 160) and gif.n_frames >= summary["frames_drawn"] - 1


def test_bad_output_names_are_refused(bag: tuple[Path, list], tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"expected a \.mp4 or \.gif file"):
        render.render_episode(bag[0], tmp_path / "x.avi", progress=False)
