# Robustness variant of S1 (not a paper scenario): S1 with 10 blocks.
name: blocks-10
description: S1 with 10 blocks
map: {n_blocks: 10, lanes: random, lane_width: 3.5}
traffic: {density: 0.1, speed_kmh: 30.0}
spawn_lane: random
