# The planner's observation: MetaDrive's LidarStateObservation as the paper's code used it
# (docs/paper_notes.md), 9 ego + 10 navigation + 40 lidar = 59 values, each clipped to [0, 1].
# arl_planner/contract/observation.py builds it from the standard topics; its layout hash (over this
# file's `layout` and `normalisation`) is stored with every checkpoint.
layout:
  ego:
    - left_border        # side detector, left road border distance / border_distance
    - right_border       # side detector, right road border distance / border_distance
    - heading_error      # sin(yaw - lane yaw) / 2 + 0.5   (0.5 when aligned)
    - speed              # (v_kmh + 1) / (max_speed_kmh + 1)
    - steering           # (steering + 1) / 2, steering as applied, in [-1, 1]
    - last_steering      # (applied steering + 1) / 2
    - last_throttle      # (applied throttle + 1) / 2
    - yaw_rate           # |yaw rate| / yaw_rate
    - lateral_offset     # (lateral * 2 / lateral_width + 1) / 2, lateral > 0 left of centre
  checkpoint:            # per checkpoint (the ends of the current and the next route segment)
    - ahead              # (x_ego / navi_distance + 1) / 2, vector clipped to navi_distance
    - right              # (-y_ego / navi_distance + 1) / 2
    - bend_radius        # radius / bend_radius (0 on straights)
    - turn_direction     # (direction + 1) / 2, direction +1 left, -1 right, 0 straight
    - curve_angle        # (|angle| in degrees / curve_angle_deg + 1) / 2 (0.5 on straights)
  checkpoints: 2
  lidar_beams: 40        # range / lidar_range per beam, 1 = nothing within range
normalisation:
  border_distance: 18.0  # (3 lanes + 1) * 4.5 m, MetaDrive's (MAX_LANE_NUM + 1) * MAX_LANE_WIDTH
  max_speed_kmh: 40.0    # the vehicle's top speed, as MetaDrive normalises (S1-S5: 40 km/h)
  yaw_rate: 1.0          # rad/s
  lateral_width: 4.5     # MetaDrive's MAX_LANE_WIDTH
  navi_distance: 50.0
  bend_radius: 73.5      # 60 m max radius + 3 lanes * 4.5 m
  curve_angle_deg: 135.0
  lidar_range: 50.0
# Message size caps (outside the layout hash: they bound what is received, not what a policy
# sees). A received message above a cap is refused before it is converted (arl_planner/ros/
# ros_io.py), with a reason naming the topic, the field, its size and the cap. The parts whose
# size the layout fixes are capped at exactly that size, in code: lidar ranges at lidar_beams,
# side ranges at 2, checkpoint poses at 2 * checkpoints, command axes at 2, the observation
# array at the observation's size. These are the sizes the layout leaves open:
limits:
  centerline_poses: 4096      # the simulator publishes centerline_length / spacing + 1 (26)
  joy_buttons: 32             # the stack sends none
  name_chars: 256             # frame ids, diagnostic names, hardware ids and keys, labels
  text_chars: 16384           # diagnostic messages and values
  diagnostic_statuses: 64     # statuses of one DiagnosticArray
  diagnostic_values: 1024     # key/value pairs of one DiagnosticArray, all statuses together
  array_dims: 8               # layout.dim of a Float32MultiArray
