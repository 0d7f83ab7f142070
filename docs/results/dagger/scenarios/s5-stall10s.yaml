# S5 with the default policy's 10 s stall timeout, to compare students with it on its own rules.
# Paper scenario 5: 7 blocks, density 0.7, random lanes, random spawn lane.
name: s5-stall10s
description: 7 blocks, density 0.7, random lanes, random spawn lane
map: {n_blocks: 7, lanes: random}
traffic: {density: 0.7}
spawn_lane: random
episode: {max_stall_steps: 100}
