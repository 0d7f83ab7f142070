# S1 with broken-down cars and cones, so that "crash with an object" can happen.
name: objects
description: 6 blocks, density 0.1, random lanes, static objects on the road
map: {n_blocks: 6, lanes: random}
traffic: {density: 0.1}
objects: {broken_down_per_block: 0.5, cones_per_block: 0.5}
spawn_lane: random
