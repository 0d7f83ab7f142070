# A short straight road with no traffic: a CI-sized learning task (drive to the end).
name: straight
description: 1 straight block, no traffic, 2 lanes, middle spawn
map: {n_blocks: 1, block_types: [Straight], lanes: 2, first_block_length: 30.0}
traffic: {density: 0.0}
spawn_lane: 0
episode: {max_steps: 300}
