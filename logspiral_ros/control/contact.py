"""Contact with a grasped object, detected from the motor side, as real hardware must.

Free of contact the cable tension that holds the tip at path position p is the
quasi-static T_qs(p). Once the body presses on an object the tip stops short of the
reference, the sliding-mode law raises the tension to push on, and the motor's torque
current (tension = effort / r) rises above T_qs(p). Contact is declared when, for
``dwell_s``, the measured tension exceeds the free model by ``tension_margin_n`` *and*
the tip lags the reference by more than ``lag_m``. Either alone is normal (a fast
reference makes the tip lag; accelerating needs extra tension).
"""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class ContactThresholds:
    tension_margin_n: float = 1.0
    lag_m: float = 2.0e-3
    dwell_s: float = 0.03

    def __post_init__(self) -> None:
        for name in ('tension_margin_n', 'lag_m', 'dwell_s'):
            value = getattr(self, name)
            if not value > 0.0:
                raise ValueError(f'contact.{name}: must be > 0, got {value!r}')


class ContactDetector:
    """Debounced contact flag from measured tension, model tension and tracking error."""

    def __init__(self, thresholds: ContactThresholds = ContactThresholds()) -> None:
        self.thresholds = thresholds
        self.elapsed = 0.0
        self.in_contact = False

    def reset(self) -> None:
        self.elapsed, self.in_contact = 0.0, False

    def update(self, h: float, measured_tension: float, model_tension: float,
               error: float) -> bool:
        """``error`` = p - p_ref (m, negative = lagging). Returns the latched flag."""
        t = self.thresholds
        pressing = measured_tension - model_tension > t.tension_margin_n and error < -t.lag_m
        self.elapsed = self.elapsed + h if pressing else 0.0
        if self.elapsed >= t.dwell_s:
            self.in_contact = True
        return self.in_contact
