# smc_controller (executable `controller`): integral sliding-mode grasp control.
# Every parameter has its default in the node's table: `ros2 run logspiral_ros controller
# --help` lists them with their ranges. Set here only what differs for your gripper, e.g.
#   smc:
#     ks_n: 15.0
# Gains (smc.*) can also be changed at run time: ros2 param set /smc_controller smc.ks_n 15.0
# (A node-specific entry here wins over `-p` on the command line.)
/**/smc_controller:   # any namespace
  ros__parameters: {}
