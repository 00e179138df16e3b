# smc_controller (executable `controller`): integral sliding-mode grasp control.
# Gains (smc.*) can be changed at run time: ros2 param set /smc_controller smc.ks_n 15.0
/**/smc_controller:   # any namespace
  ros__parameters:
    motor_name: gm6020
    control_rate_hz: 1000.0       # steps run on each new motor sample, decimated to this rate
    telemetry_rate_hz: 200.0      # grasp/* plots (reference/actual tip, error, s, tension)
    feedback_timeout_s: 0.1       # older motor feedback -> stop commanding, freeze integral
    smc:
      lambda_per_s: 20.0          # s = de/dt + lambda e + Ki int(e)  (ours)
      ki_per_s2: 2.0              # paper
      ks_n: 20.0                  # paper
      phi_m_s: 0.1                # paper
      implicit_discretization: true
      delay_steps: 1.0
    contact:                      # contact from the motor current -> hold a tension
      enabled: true
      tension_margin_n: 0.3       # tension above the free quasi-static model ...
      lag_m: 0.0015               # ... while the tip is this far short of the stopped reference
      dwell_s: 0.1                # ... for this long
      grip_tension_n: 2.0         # then hold the tension at contact plus this
    tension_min_n: 0.05           # cable stays taut
    tension_max_n: 40.0           # 1.0 N*m on the 25 mm drum
    trajectory:
      max_velocity_m_s: 0.3       # tip speed along the curl path
      max_acceleration_m_s2: 2.0
      min_duration_s: 0.5
    diameter_min_m: 0.02
    diameter_max_m: 0.06
    cable_stiffness_n_per_m: 20000.0
    observer_bandwidth_rad_s: 50.0
    gripper_params_file: ''
    # --- supervision (faults, stamps, homing) ---
    hold:
      on_fault: keep              # keep: a held object keeps its tension through faults; release: open
      reacquire_margin_n: 1.0     # at start, measured tension this far above the free model = holding
    feedback:
      stamp_jump_s: 0.01          # stamps out of line with the receive clock by more are skipped
    position_margin_rad: 0.5      # motor angle beyond [0, full curl] by more: position not valid
    homing:                       # service grasp/home
      tension_n: 0.15             # torque cap / r while reeling the cable in
      speed_rad_s: 1.0            # reel-in speed
      timeout_s: 20.0
