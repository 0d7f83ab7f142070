# Robustness variant of S1 (not a paper scenario): S1 with 3 blocks (MetaDrive's default map).
name: blocks-3
description: S1 with 3 blocks (MetaDrive's default map)
map: {n_blocks: 3, lanes: random, lane_width: 3.5}
traffic: {density: 0.1, speed_kmh: 30.0}
spawn_lane: random
