"""Contact with a grasped object, detected from the motor side, as real hardware must.

Free of contact the gripper reaches a reference that has stopped moving within a fraction
of a millimetre, holding the quasi-static tension T_qs(p) (p estimated from the motor
angle). Pressing on an object, the tip stays short of the stopped reference and the
sliding-mode law raises the tension above the free model (the motor's torque current,
tension = effort / r, shows it). Contact is declared when, with the reference at rest,
the tip lags by more than ``lag_m`` while the measured tension exceeds T_qs(p) by more
than ``tension_margin_n``, for ``dwell_s``. Measured in simulation on a 40 mm object: lag
2.5 mm with 0.57 N excess; free gripper after the reference ends: < 0.6 mm, < 0.1 N.
"""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ContactThresholds:
    tension_margin_n: float = 0.3
    lag_m: float = 1.5e-3
    dwell_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ('tension_margin_n', 'lag_m', 'dwell_s'):
            value = getattr(self, name)
            if not value > 0.0:
                raise ValueError(f'contact.{name}: must be > 0, got {value!r}')


class ContactDetector:
    """Debounced, latched contact flag."""

    def __init__(self, thresholds: ContactThresholds = ContactThresholds()) -> None:
        self.thresholds = thresholds
        self.elapsed = 0.0
        self.in_contact = False

    def reset(self) -> None:
        self.elapsed, self.in_contact = 0.0, False

    def update(self, h: float, measured_tension: float, model_tension: float,
               error: float, reference_moving: bool) -> bool:
        """``error`` = p - p_ref (m, negative = lagging). Returns the latched flag."""
        t = self.thresholds
        pressing = not reference_moving and error < -t.lag_m \
            and measured_tension - model_tension > t.tension_margin_n
        self.elapsed = self.elapsed + h if pressing else 0.0
        if self.elapsed >= t.dwell_s:
            self.in_contact = True
        return self.in_contact
