# Paper scenario 5: 7 blocks, density 0.7, random lanes, random spawn lane.
name: s5
description: 7 blocks, density 0.7, random lanes, random spawn lane
map: {n_blocks: 7, lanes: random}
traffic: {density: 0.7}
spawn_lane: random
