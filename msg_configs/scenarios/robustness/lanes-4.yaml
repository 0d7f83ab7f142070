# Robustness variant of S1 (not a paper scenario): S1 with four lanes everywhere (the training maps have 2 or 3).
name: lanes-4
description: S1 with four lanes everywhere (the training maps have 2 or 3)
map: {n_blocks: 6, lanes: 4, lane_width: 3.5}
traffic: {density: 0.1, speed_kmh: 30.0}
spawn_lane: random
