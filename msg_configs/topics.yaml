# Every topic and service of the ARL stack: name, type and QoS. The one source of truth: the
# nodes, `arl stack`, the tests and the bench read names and QoS from here
# (arl_planner/contract/topics.py). Types are "<package>/msg/<Name>" / "<package>/srv/<Name>".
# QoS: reliability reliable|best_effort, durability volatile|transient_local,
# history keep_last|keep_all, depth >= 1 (used with keep_last).
topics:
  clock:                {name: /clock, type: rosgraph_msgs/msg/Clock,
                         qos: {reliability: best_effort, durability: volatile, history: keep_last, depth: 1}}
  odom:                 {name: /arl/ego/odom, type: nav_msgs/msg/Odometry,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  pose:                 {name: /arl/ego/pose, type: geometry_msgs/msg/PoseStamped,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  lidar:                {name: /arl/lidar/scan, type: sensor_msgs/msg/LaserScan,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  side:                 {name: /arl/side_detector/scan, type: sensor_msgs/msg/LaserScan,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  centerline:           {name: /arl/route/centerline, type: nav_msgs/msg/Path,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  checkpoints:          {name: /arl/route/checkpoints, type: nav_msgs/msg/Path,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  cmd:                  {name: /arl/cmd, type: sensor_msgs/msg/Joy,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  cmd_applied:          {name: /arl/ego/cmd_applied, type: sensor_msgs/msg/Joy,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 10}}
  episode_step:         {name: /arl/episode/step, type: diagnostic_msgs/msg/DiagnosticArray,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 50}}
  episode_outcome:      {name: /arl/episode/outcome, type: diagnostic_msgs/msg/DiagnosticArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 20}}
  crash:                {name: /arl/events/crash, type: diagnostic_msgs/msg/DiagnosticArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 20}}
  planner_status:       {name: /arl/planner/status, type: diagnostic_msgs/msg/DiagnosticArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}}
  markers:              {name: /arl/viz/markers, type: visualization_msgs/msg/MarkerArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}}
  # Extensions of the shared contract (docs/architecture.md, "ROS nodes"):
  # The static road of the current episode, latched, so that a late viewer or recorder has it.
  road_markers:         {name: /arl/viz/road, type: visualization_msgs/msg/MarkerArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 1}}
  bridge_status:        {name: /arl/bridge/status, type: diagnostic_msgs/msg/DiagnosticArray,
                         qos: {reliability: reliable, durability: volatile, history: keep_last, depth: 20}}
  adapter_decisions:    {name: /arl/adapter/decisions, type: diagnostic_msgs/msg/DiagnosticArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 20}}
  # Debug only (planner parameter publish_observation): the float32 observation of each frame,
  # its stamp in layout.dim[0].label as "stamp_ns=<ns>" (the parity test compares it).
  # transient_local with a deep history, so that a late subscriber still gets a whole episode.
  planner_observation:  {name: /arl/planner/observation, type: std_msgs/msg/Float32MultiArray,
                         qos: {reliability: reliable, durability: transient_local, history: keep_last, depth: 2000}}
services:
  reset:                {name: /sim_bridge/reset, type: std_srvs/srv/Trigger}
  retrain:              {name: /arl_planner/retrain, type: std_srvs/srv/Trigger}
  planner_set_parameters: {name: /arl_planner/set_parameters, type: rcl_interfaces/srv/SetParameters}
# The coordinate frames the messages name (REP 105), and the sensors' mounting on the car: the
# base_link -> sensor transforms of /tf_static; the scans are stamped in their sensor's frame.
# The simulator casts both sensors from the car's centre along its heading (arl_sim_bridge/
# world.py), so a sensor's mounting is its height above base_link, nothing else.
frames:
  map: map                # the fixed frame: odometry, poses, paths, markers
  base: base_link         # the car (the odometry's child frame); /tf is map -> base_link
  sensors:                # by the key of the sensor's topic above
    lidar:              {frame_id: lidar, height: 1.6}
    side:               {frame_id: side_detector, height: 0.5}
