# gm6020_driver on the emulated GM6020 (in-process python-can virtual bus + gripper plant).
/**/gm6020_driver:   # any namespace
  ros__parameters:
    interface: sim
    channel: gm6020_sim
    motor:
      ids: [1]
      names: [gm6020]
      directions: [1]
      zero_offsets_rad: [0.0]
    control_mode: current
    effort_limit_nm: 1.2
    command_timeout_s: 0.1
    feedback_timeout_s: 0.1
    publish_rate_hz: 1000.0
    sim:
      start_enabled: true
      load: gripper               # gripper (the plant of config/gripper.yaml) | inertia (bare rotor)
      joint_states_rate_hz: 100.0 # load gripper: sim/joint_states = the plant's true joints
      # A simulated object (not set here, so `-p` on the command line can give them; a
      # node-specific file entry would win over `-p`):
      #   object_diameter_m: 0.04       # > 0: a cylinder in the plant (m)
      #   object_mass_kg: 0.04          # 0: fixed in place; > 0: a free body under gravity
      #   object_center_m: [x, y]       # unset: placed where the gripper closes on it
      #   mount_pitch_rad: 0.0859       # half the taper angle levels the curl-side face
