# Robustness variant of S1 (not a paper scenario): S1 with traffic at 20 km/h.
name: traffic-20kmh
description: S1 with traffic at 20 km/h
map: {n_blocks: 6, lanes: random, lane_width: 3.5}
traffic: {density: 0.1, speed_kmh: 20.0}
spawn_lane: random
