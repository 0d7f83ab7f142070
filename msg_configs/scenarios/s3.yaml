# Paper scenario 3: 6 blocks, density 0.1, 3 lanes, random spawn lane.
name: s3
description: 6 blocks, density 0.1, 3 lanes, random spawn lane
map: {n_blocks: 6, lanes: 3}
traffic: {density: 0.1}
spawn_lane: random
