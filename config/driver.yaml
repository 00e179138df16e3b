# gm6020_driver (executable `driver`): one DJI GM6020 on SocketCAN can0.
# Bring the bus up first:
#   sudo ip link set can0 up type can bitrate 1000000 restart-ms 100 && sudo ip link set can0 txqueuelen 100
# For the emulator use `interface: sim` (or config/driver_sim.yaml).
/**/gm6020_driver:   # any namespace
  ros__parameters:
    interface: socketcan          # socketcan | sim
    channel: can0
    bitrate: 1000000              # must match `ip link`
    motor:
      ids: [1]                    # DIP-switch IDs 1..7; several motors share the frames
      names: [gm6020]             # joint names in motor/joint_states and motor/command
      directions: [1]             # +1/-1: +1 = positive rotor angle pulls the cable in
      zero_offsets_rad: [0.0]     # rotor angle that is joint zero
    control_mode: current         # current (0x1FE/0x2FE, +-3 A) | voltage (0x1FF/0x2FF)
    torque_constant_nm_per_a: 0.741
    effort_limit_nm: 1.2          # |effort| beyond this is rejected ...
    clamp_commands: false         # ... or, if true, saturated to the limit
    voltage_limit_raw: 25000      # voltage mode only
    voltage_full_scale_raw: 25000 # raw value that equals supply_voltage_v
    supply_voltage_v: 24.0
    command_timeout_s: 0.1        # no command for longer -> zero output, WARN
    feedback_timeout_s: 0.1       # no feedback for longer -> zero output, ERROR
    max_temperature_c: 70.0       # zero output above ...
    temperature_hysteresis_c: 10.0  # ... until below max - hysteresis
    publish_rate_hz: 1000.0       # motor/joint_states, up to the feedback rate
    output_rate_hz: 500.0         # command frames are refreshed at this rate
    start_enabled: false          # hardware starts with zero output until motor/enable
