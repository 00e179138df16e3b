"""DJI GM6020 datasheet figures (and stated estimates), shared by the plant and the emulator."""
from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class MotorSpec:
    torque_constant: float = 0.741        # N*m/A (datasheet)
    rated_voltage: float = 24.0           # V
    no_load_speed: float = 320.0 * 2 * math.pi / 60   # rad/s at rated voltage (datasheet)
    continuous_torque: float = 1.2        # N*m (datasheet, about 1.62 A)
    max_current: float = 3.0              # A, the +-16384 current-command full scale
    # Estimates (not in the datasheet): outer-rotor gimbal motor of 468 g with a 25 mm drum.
    rotor_inertia: float = 2.0e-4         # kg*m^2, rotor + cable drum
    winding_resistance: float = 1.8       # ohm
    thermal_resistance: float = 3.0       # K/W, winding to ambient
    thermal_capacitance: float = 60.0     # J/K
    ambient_temperature: float = 25.0     # deg C

    @property
    def back_emf_constant(self) -> float:
        """V*s/rad; from the no-load speed, consistent with the torque constant within 4 %."""
        return self.rated_voltage / self.no_load_speed


GM6020 = MotorSpec()
