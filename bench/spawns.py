"""Are a scenario's spawns drivable? For each held-out map: the ego's starting gap to the
nearest vehicle (centre to centre) and to the nearest one ahead within 30 degrees of its
heading, and the time that one would take to close it at the speeds of the spawn; prints JSON
with the distribution and the maps below a threshold. A crash within a second of a spawn
would be the scenario's fault, not the driver's; the expert's own evaluation
(docs/results/ours-quarter/expert.json) says whether any spawn defeats a driver that sees all.

    python bench/spawns.py [--scenario s5] [--episodes 200]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from arl_sim_bridge.env import EVAL_SEED_START, ArlDrivingEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="s5")
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    env = ArlDrivingEnv(args.scenario)
    nearest, ahead, closing = [], [], []
    for i in range(args.episodes):
        env.reset(seed=i, options={"map_seed": EVAL_SEED_START + i})  # as arl eval resets
        world = env.world
        assert world is not None
        xy, _, speed = world.others()
        ego, heading = world.ego.position, world.ego.heading
        offsets = xy - ego
        distance = np.hypot(offsets[:, 0], offsets[:, 1])
        nearest.append(float(distance.min()) if len(distance) else np.inf)
        bearing = np.arctan2(offsets[:, 1], offsets[:, 0]) - heading
        front = np.abs((bearing + np.pi) % (2 * np.pi) - np.pi) < np.radians(30)
        if front.any():
            k = np.flatnonzero(front)[np.argmin(distance[front])]
            ahead.append(float(distance[k]))
            rate = world.ego.speed - float(speed[k])
            closing.append(float(distance[k] / rate) if rate > 0 else np.inf)
        else:
            ahead.append(np.inf)
            closing.append(np.inf)
    nearest_a, ahead_a, ttc = np.array(nearest), np.array(ahead), np.array(closing)
    print(json.dumps({
        "scenario": args.scenario, "maps": args.episodes,
        "nearest_gap_m": {"min": round(float(nearest_a.min()), 2),
                          "p5": round(float(np.percentile(nearest_a, 5)), 2),
                          "median": round(float(np.median(nearest_a)), 2)},
        "gap_ahead_m": {"min": round(float(ahead_a.min()), 2),
                        "p5": round(float(np.percentile(ahead_a, 5)), 2)},
        "maps_with_a_vehicle_ahead_closer_than_6m": int((ahead_a < 6.0).sum()),
        "maps_closing_within_1s": [EVAL_SEED_START + i for i in np.flatnonzero(ttc < 1.0)],
    }))


if __name__ == "__main__":
    main()
