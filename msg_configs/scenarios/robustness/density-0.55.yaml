# Robustness variant of S1 (not a paper scenario): S1 at traffic density 0.55 (between S2 and S5).
name: density-0.55
description: S1 at traffic density 0.55 (between S2 and S5)
map: {n_blocks: 6, lanes: random, lane_width: 3.5}
traffic: {density: 0.55, speed_kmh: 30.0}
spawn_lane: random
