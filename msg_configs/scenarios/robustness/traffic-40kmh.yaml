# Robustness variant of S1 (not a paper scenario): S1 with traffic at 40 km/h (the ego's limit).
name: traffic-40kmh
description: S1 with traffic at 40 km/h (the ego's limit)
map: {n_blocks: 6, lanes: random, lane_width: 3.5}
traffic: {density: 0.1, speed_kmh: 40.0}
spawn_lane: random
