# gm6020_driver (executable `driver`): DJI GM6020 motors over SocketCAN.
# Bring the bus up first:
#   sudo ip link set can0 up type can bitrate 1000000 restart-ms 100 && sudo ip link set can0 txqueuelen 100
# Every parameter has its default in the node's table (interface socketcan on can0, one
# motor with ID 1 named gm6020, current mode, output disabled until motor/enable):
# `ros2 run logspiral_ros driver --help` lists them. Set here only what differs, e.g.
#   channel: can1
#   motor:
#     ids: [1, 2]
#     names: [left, right]
#     directions: [1, -1]
#     zero_offsets_rad: [0.0, 0.0]
#   thread_priority: 0    # the CAN thread (the fast path) at normal scheduling; on
#                         # socketcan and rig the default 50 runs it under SCHED_FIFO where
#                         # an rtprio limit allows it (README, "Real-time priority"); with
#                         # interface sim the default is 0
# For the emulator use config/driver_sim.yaml.
/**/gm6020_driver:   # any namespace
  ros__parameters: {}
