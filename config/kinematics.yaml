# kinematics (executable `kinematics`): joint estimate + visualisation topics.
# Every parameter has its default in the node's table: `ros2 run logspiral_ros kinematics
# --help` lists them. Set here only what differs, e.g. `source: joint_states` to show a
# tracker's (or the simulator's) joints instead of the motor-only estimate.
/**/kinematics:   # any namespace
  ros__parameters: {}
