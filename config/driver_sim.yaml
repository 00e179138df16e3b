# gm6020_driver on the emulated GM6020 (in-process python-can virtual bus + gripper plant).
# The sim.* and plant.* parameters (`driver --help`) set the simulated gripper and object,
# e.g. on the command line (a node-specific entry in this file would win over `-p`):
#   -p sim.object_diameter_m:=0.04 -p sim.object_mass_kg:=0.04 -p sim.mount_pitch_rad:=0.0859
/**/gm6020_driver:   # any namespace
  ros__parameters:
    interface: sim
    channel: gm6020_sim
