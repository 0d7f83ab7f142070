# Defaults of every scenario field. A scenario file (scenarios/*.yaml) overrides any subset.
# Units are SI unless a name says otherwise. Sources: ../shared/PAPER_NOTES.md (MetaDrive's
# PG maps and the paper authors' code).
name: default
description: MetaDrive-style procedural map with IDM traffic
map:
  n_blocks: 6                 # blocks after the straight spawn block
  block_types: [Curve, Straight, InRamp, OutRamp]
  # MetaDrive's draw probabilities; renormalised over block_types
  block_probabilities: {Curve: 0.3, Straight: 0.1, InRamp: 0.1, OutRamp: 0.1}
  lanes: random               # 2, 3 or random (uniform in 2..3)
  lane_width: 3.5             # metres, or random (uniform in 3.0..4.5)
  first_block_length: 50.0    # the straight spawn block
  max_block_retries: 20       # per block, before backtracking (MetaDrive's search)
traffic:
  density: 0.1                # fraction of a block's 10 m spawn slots filled (not the spawn block)
  slot_spacing: 10.0
  speed_kmh: 30.0             # IDM desired speed
  time_headway: 1.5           # IDM desired time gap [s]
  min_gap: 10.0               # IDM jam distance, centre to centre as in highway-env [m]
  trigger_distance: 50.0      # a block's vehicles start once the ego is this close to the block
objects:
  broken_down_per_block: 0.0  # probability that a block holds a broken-down car
  cones_per_block: 0.0        # probability that a block holds a group of cones
spawn_lane: random            # random, middle, or a lane index (0 = leftmost)
ego:
  max_speed_kmh: 80.0
  max_steering_deg: 40.0
  max_acceleration: 4.0       # m/s^2 at throttle +1
  max_braking: 8.0            # m/s^2 at throttle -1
  length: 4.5
  width: 1.8
  physics_substeps: 2         # integration steps per 0.1 s control step
sensors:
  lidar_beams: 40
  lidar_range: 50.0
  side_range: 50.0
  centerline_length: 50.0     # length of the published reference-lane centerline
  centerline_spacing: 2.0
reward:
  driving: 1.0                # c1: per metre of progress along the reference lane
  speed: 0.1                  # c2: times v / v_max
  lateral: false              # multiply the driving term by clip(1 - 2|lat|/lane_width, 0, 1)
  success: 10.0
  out_of_road: -50.0
  crash_vehicle: -50.0
  crash_object: -50.0
  success_distance: 5.0       # success within this distance of the final lane's end
episode:
  max_steps: 1000             # 100 s at 10 Hz, then timeout
  max_stall_steps: 0          # > 0: also time out after this many steps below 0.5 m/s (0 = off)
  policy_hz: 10.0
