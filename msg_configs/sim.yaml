# Defaults of every scenario field. A scenario file (scenarios/*.yaml) overrides any subset.
# Units are SI unless a name says otherwise. Sources: docs/paper_notes.md (MetaDrive's
# PG maps and the paper authors' code).
name: default
description: MetaDrive-style procedural map with IDM traffic
map:
  n_blocks: 6                 # blocks after the straight spawn block (the paper's S1; MetaDrive's
                              # default "map" is 3)
  # MetaDrive's PG block types (metadrive/component/pgblock: curve.py, straight.py, ramp.py,
  # intersection.py, t_intersection.py, roundabout.py)
  block_types: [Curve, Straight, InRamp, OutRamp, Intersection, TInterSection, Roundabout]
  # draw probabilities, renormalised over block_types (MetaDrive's
  # PGBlockDistConfig.BLOCK_TYPE_DISTRIBUTION_V2, component/algorithm/blocks_prob_dist.py)
  block_probabilities: {Curve: 0.3, Straight: 0.1, InRamp: 0.1, OutRamp: 0.1,
                        Intersection: 0.15, TInterSection: 0.15, Roundabout: 0.1}
  lanes: random               # 2, 3 or random (uniform in 2..3: BaseMap.MIN/MAX_LANE_NUM)
  lane_width: 3.5             # metres, or random (uniform in 3.0..4.5: BaseMap.MIN/MAX_LANE_WIDTH;
                              # 3.5 is MetaDrive's default lane_width)
  first_block_length: 50.0    # the straight spawn block (MetaDrive's exit_length, 50)
  max_block_retries: 20       # per block, before backtracking (MetaDrive's search; its
                              # BIG.MAX_TRIAL is 5)
traffic:
  density: 0.1                # fraction of a block's 10 m spawn slots filled (not the spawn block)
  slot_spacing: 10.0
  speed_kmh: 30.0             # IDM desired speed, mean (MetaDrive IDMPolicy.NORMAL_SPEED)
  speed_spread: 0.15          # per vehicle, uniform in speed_kmh * (1 +- spread), seeded by the map
  time_headway: 1.5           # IDM desired time gap [s], mean (highway-env IDMVehicle.TIME_WANTED)
  headway_spread: 0.3         # per vehicle, uniform in time_headway * (1 +- spread)
  min_gap: 10.0               # IDM jam distance, centre to centre as in highway-env [m]
  trigger_distance: 50.0      # a block's vehicles start once the ego is this close to the block
  ramp_density: 0.1           # fraction of the 10 m slots on ramp lanes filled
  lane_change: true           # MOBIL lane changes (highway-env IDMVehicle, MetaDrive IDMPolicy)
  politeness: 0.0             # MOBIL politeness (highway-env IDMVehicle.POLITENESS)
  lane_change_min_gain: 0.2   # MOBIL acceleration threshold [m/s^2] (LANE_CHANGE_MIN_ACC_GAIN)
  lane_change_max_braking: 2.0  # safe braking limit on the new follower [m/s^2] (..._MAX_BRAKING_IMPOSED)
  lane_change_interval: 1.0   # seconds between a vehicle's MOBIL decisions (LANE_CHANGE_DELAY)
  lane_change_duration: 2.0   # seconds to move across one lane (highway-env's lateral controller
                              # takes about 2 s at 30 km/h)
  mobil_radius: 100.0         # MOBIL runs only for vehicles this close to the ego [m]
objects:
  broken_down_per_block: 0.0  # probability that a block holds a broken-down car
  cones_per_block: 0.0        # probability that a block holds a group of cones
spawn_lane: random            # random, middle, or a lane index (0 = leftmost)
ego:
  max_speed_kmh: 40.0        # the paper's conclusion: its model ran under a 40 km/h limit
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
  steering_rate: 0.0          # not the paper's: minus this times |steering - previous steering|
  success: 10.0
  out_of_road: -50.0
  crash_vehicle: -50.0
  crash_object: -50.0
  success_distance: 5.0       # success within this distance of the final lane's end
episode:
  max_steps: 10000            # MetaDrive's horizon is None; a safety horizon so that a parked
                              # policy still ends (1000 s at 10 Hz), reported as a timeout
  max_stall_steps: 0          # > 0: also time out after this many steps below 0.5 m/s (0 = off)
  policy_hz: 10.0
