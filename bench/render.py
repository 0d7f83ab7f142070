"""Benchmark ``arl bag render``: frames/s of drawing alone and of whole renders to MP4 and GIF;
prints JSON.

Without a bag it records one offline first (``record_offline``: the bridge's stepping, no DDS;
such a bag has no traffic markers or planner status, so pass a bag of ``arl stack`` for the
full drawing).

    python bench/render.py [BAG] [--episode K] [--size 800x480] [--frames 200]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from arl_planner.apps.cli import _size
from arl_planner.bag.episode_frames import load_episode
from arl_planner.bag.render import Renderer, ffmpeg_available, render_episode


def main() -> None:
    """Parse arguments, measure, print one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, nargs="?", help="bag (default: record one offline)")
    parser.add_argument("--episode", type=int)
    parser.add_argument("--size", type=_size, default=(800, 480))
    parser.add_argument("--frames", type=int, default=200, help="frames drawn for the draw rate")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag
        if bag is None:
            from arl_planner.apps.offline_recording import record_offline

            bag = Path(tmp) / "bag"
            record_offline(bag, 1, scenario="s1", seed=0)
        start = time.perf_counter()
        ep = load_episode(bag, args.episode)
        read_s = time.perf_counter() - start
        renderer = Renderer(ep, args.size)
        n = min(args.frames, len(ep.stamps))
        renderer.frame(0)  # fonts and first layout outside the timing
        start = time.perf_counter()
        for i in range(n):
            renderer.frame(i)
        draw = n / (time.perf_counter() - start)
        runs = {}
        for suffix in ([".mp4"] if ffmpeg_available() else []) + [".gif"]:
            out = Path(tmp) / f"episode{suffix}"
            summary = render_episode(bag, out, episode=ep.episode, size=args.size,
                                     progress=False)
            runs[suffix[1:]] = {k: summary[k] for k in ("frames", "frames_per_s", "draw_s",
                                                        "read_s", "bytes")}
    print(json.dumps({"bag": str(args.bag or "offline s1 seed 0"), "episode": ep.episode,
                      "steps": len(ep.stamps) - 1, "size": list(args.size),
                      "traffic_arrays": len(ep.traffic), "read_s": round(read_s, 3),
                      "draw_frames_per_s": round(draw, 1), "renders": runs,
                      "cpu": platform.processor() or platform.machine(),
                      "cpus": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
