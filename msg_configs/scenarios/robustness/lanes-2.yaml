# Robustness variant of S1 (not a paper scenario): S1 with two lanes everywhere.
name: lanes-2
description: S1 with two lanes everywhere
map: {n_blocks: 6, lanes: 2, lane_width: 3.5}
traffic: {density: 0.1, speed_kmh: 30.0}
spawn_lane: random
