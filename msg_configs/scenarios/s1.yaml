# Paper scenario 1: 6 blocks, traffic density 0.1, random lane count, random spawn lane.
name: s1
description: 6 blocks, density 0.1, random lanes, random spawn lane
map: {n_blocks: 6, lanes: random}
traffic: {density: 0.1}
spawn_lane: random
