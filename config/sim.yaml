# Simulated plant (logspiral_ros/sim/plant.py): numerical and unstated physical constants.
# ROS parameter file format; `/**` applies it to every node. SI units, unit in the name.
/**:
  ros__parameters:
    plant:
      cable_stiffness_n_per_m: 2.0e+4     # braided line, about 0.3 m free length (estimate)
      cable_damping_ratio: 0.5            # of the drum-on-cable mode (J_m / r^2 on k_c)
      face_stiffness_n_per_m: 1.0e+9      # touching segment faces (numerical: < 1e-4 rad overlap)
      contact_damping_ratio: 1.0
      obstacle_stiffness_n_per_m: 2.0e+4  # grasped cylinder against a segment outline
      obstacle_damping_n_s_per_m: 5.0
      obstacle_friction: 0.7              # Coulomb mu, TPU 95A on a typical object (0.6-0.8)
      max_substep_s: 1.0e-3               # implicit substep; stable at the 1 kHz control rate
      motor_viscous_nm_s_per_rad: 0.0     # bearing friction (not in the datasheet)
      motor_coulomb_nm: 0.0               # dry shaft friction (not in the datasheet; model identify)
      friction_velocity_m_s: 1.0e-4       # cable speed below which Coulomb terms are regularised
      supply_voltage_v: 24.0
