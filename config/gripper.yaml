# The gripper design: the one source of truth for the model, the URDF and every node.
# ROS parameter file format; `/**` applies it to every node of the suite.
# Angles in degrees (the unit is in the name); everything else SI.
/**:
  ros__parameters:
    gripper:
      n_segments: 18              # rigid TPU segments, base to tip
      scale: 0.9125               # size ratio of segment i+1 to segment i (uniform 3-D scaling)
      dtheta_deg: 30.0            # angular step of the log spiral = gap-closing joint angle
      back_gap_deg: 0.0           # opening of the back-side gap; 0 = straight is the backward stop
      base_width_m: 0.053          # width of the base segment at its proximal (base) face
      half_depth_m: 0.007         # base segment extruded symmetrically, this far to each side
      draft_deg: 15.0             # draft angle of the extruded side walls
      middle_layer_ratio: 0.075   # middle (elastic) layer thickness / local segment width
      hinge_length_ratio: 0.10    # free (bending) length of the middle layer / local width
      cable_offset_ratio: 0.35    # cable hole lateral offset from the joint / local width
      cable_half_gap_ratio: 0.12  # cable hole axial distance from the joint / local width
      density_kg_m3: 1210.0       # TPU 95A
      youngs_modulus_pa: 26.0e+6  # TPU 95A
      damping_ratio: 0.15         # modal damping ratio of every linearised joint mode
      gravity_m_s2: 9.81          # along -y in the base frame
      pulley_radius_m: 0.025      # cable drum on the GM6020
      joint_velocity_limit_rad_s: 20.0
      cable_stiffness_n_per_m: 2.0e+4  # braided line, about 0.3 m free length (estimate)
      cable_friction_coefficient: 0.0  # capstan mu in the routing holes (0.05-0.3 published; measure: model identify)
