# Robustness variant of S1 (not a paper scenario): S1 with 3.0 m lanes.
name: width-3.0
description: S1 with 3.0 m lanes
map: {n_blocks: 6, lanes: random, lane_width: 3.0}
traffic: {density: 0.1, speed_kmh: 30.0}
spawn_lane: random
