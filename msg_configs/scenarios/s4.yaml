# Paper scenario 4: as S3 with the spawn in the middle lane.
name: s4
description: 6 blocks, density 0.1, 3 lanes, spawn in the middle lane
map: {n_blocks: 6, lanes: 3}
traffic: {density: 0.1}
spawn_lane: middle
