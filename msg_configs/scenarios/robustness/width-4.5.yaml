# Robustness variant of S1 (not a paper scenario): S1 with 4.5 m lanes.
name: width-4.5
description: S1 with 4.5 m lanes
map: {n_blocks: 6, lanes: random, lane_width: 4.5}
traffic: {density: 0.1, speed_kmh: 30.0}
spawn_lane: random
