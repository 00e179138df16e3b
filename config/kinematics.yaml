# kinematics (executable `kinematics`): joint estimate + visualisation topics.
/**/kinematics:   # any namespace
  ros__parameters:
    source: motor                 # motor (quasi-static estimate from motor/joint_states) | joint_states
    source_topic: sim/joint_states  # used when source = joint_states (ground truth, tracker)
    motor_name: gm6020            # the driver's motor.names entry
    frame_id: base_link
    publish_rate_hz: 50.0         # joint_states, segment_poses, tip_pose, markers
    cable_stiffness_n_per_m: 20000.0  # cable stretch under tension (matches the sim plant)
    gripper_params_file: ''       # empty = config/gripper.yaml
