# S2 with the default policy's 10 s stall timeout, to compare students with it on its own rules.
# Paper scenario 2: as S1 with heavy traffic (density 0.4).
name: s2-stall10s
description: 6 blocks, density 0.4, random lanes, random spawn lane
map: {n_blocks: 6, lanes: random}
traffic: {density: 0.4}
spawn_lane: random
episode: {max_stall_steps: 100}
