# Paper scenario 2: as S1 with heavy traffic (density 0.4).
name: s2
description: 6 blocks, density 0.4, random lanes, random spawn lane
map: {n_blocks: 6, lanes: random}
traffic: {density: 0.4}
spawn_lane: random
