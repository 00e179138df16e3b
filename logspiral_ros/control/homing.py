"""Homing the real gripper: find the motor angle at which the cable is just taut with the
gripper straight (joint zero), from the motor alone, whatever the driver's zero is.

1. ``reel``: a speed loop reels the cable in at ``speed`` with the torque capped at
   ``tension`` x r. A slack cable lets the drum turn freely; once taut the gripper curls
   until its quasi-static tension equals the cap and the drum stops. Taut = measured
   tension (torque current / r) above ``taut_fraction`` of the cap while the drum is still
   (|w| < ``still``), for ``dwell``.
2. The model places that pose: the cable displacement x_t whose quasi-static tension is
   the measured one, plus the stretch T/k_c, so the straight just-taut pose is at
   theta_0 = theta - x_t / r (only relative angles are used: any offset, also whole
   turns lost, drops out).
3. ``return``: a PD loop on the drum angle (with the model's tension as feed-forward)
   moves the motor to theta_0 and waits until it is still there, so the driver's
   ``motor/set_zero`` (zero = the current angle) can be called.
"""
from __future__ import annotations

import dataclasses
import math

from scipy.optimize import brentq

from logspiral_ros.control.curl_path import CurlPath


@dataclasses.dataclass(frozen=True)
class HomingConfig:
    tension: float = 0.15          # N, torque cap while reeling in (x r)
    speed: float = 1.0             # rad/s reel-in speed (25 mm/s of cable at r = 25 mm)
    taut_fraction: float = 0.8     # of the cap: taut
    still: float = 0.05            # rad/s: the drum has stopped
    dwell: float = 0.1             # s
    settle: float = 0.004          # rad (0.1 mm of cable): at the zero
    bandwidth: float = 40.0        # rad/s, PD of the return move (critically damped)
    speed_bandwidth: float = 20.0  # rad/s, speed loop while reeling
    max_torque: float = 0.05       # N*m, bound on the return move's torque
    timeout: float = 20.0          # s

    def __post_init__(self) -> None:
        for name in ('tension', 'speed', 'timeout'):
            if not getattr(self, name) > 0.0:
                raise ValueError(f'homing.{name}: must be > 0, got {getattr(self, name)!r}')


@dataclasses.dataclass(frozen=True)
class HomingResult:
    success: bool
    zero_angle: float       # rad, in the driver's angle frame: the straight just-taut pose
    taut_tension: float     # N measured when the cable was taut
    message: str


class Homing:
    """``update(h, angle, velocity, effort) -> torque``; None once finished (``result``)."""

    def __init__(self, path: CurlPath, config: HomingConfig = HomingConfig(),
                 cable_stiffness: float = 2.0e4) -> None:
        self.path, self.config = path, config
        self.radius = path.cable.pulley_radius
        self.cable_stiffness = cable_stiffness
        # slack or just taut, the drum is nearly all the inertia the motor sees
        self.inertia = path.model_terms(0.0).mass * self.radius ** 2
        self.phase = 'reel'
        self.elapsed = self._dwell = 0.0
        self._start: float | None = None
        self.zero = self.taut_tension = self._taut_angle = math.nan
        self.result: HomingResult | None = None

    def update(self, h: float, angle: float, velocity: float, effort: float) -> float | None:
        if self.result is not None:
            return None
        if not math.isfinite(effort):
            return self._finish(False, 'no effort (torque current) in the motor feedback: '
                                'homing needs it to feel the taut cable')
        self.elapsed += h
        self._start = angle if self._start is None else self._start
        if self.elapsed > self.config.timeout:
            return self._finish(False, f'{self.phase}: not done after {self.config.timeout:g} s '
                                f'(reeled {angle - self._start:+.3f} rad)')
        if self.phase == 'reel':
            return self._reel(h, angle, velocity, effort / self.radius)
        return self._return(h, angle, velocity)

    def _reel(self, h: float, angle: float, velocity: float, tension: float) -> float:
        c = self.config
        cap = c.tension * self.radius
        still = abs(velocity) < c.still and tension > c.taut_fraction * c.tension
        self._dwell = self._dwell + h if still else 0.0
        if self._dwell >= c.dwell:
            self.taut_tension = tension
            self.zero = angle - self.displacement(tension) / self.radius
            self._taut_angle = angle
            self.phase, self._dwell = 'return', 0.0
            return self._return(h, angle, velocity)
        gain = self.inertia * c.speed_bandwidth
        return min(max(gain * (c.speed - velocity), 0.0), cap)

    def displacement(self, tension: float) -> float:
        """Cable pulled in (m) beyond just taut at this quasi-static tension, with stretch."""
        path = self.path
        top = path.tension_of_p(path.p_max)
        if tension <= 0.0:
            return 0.0
        if tension >= top:
            return path.x_max + tension / self.cable_stiffness
        p = brentq(lambda p: path.tension_of_p(p) - tension, 0.0, path.p_max, xtol=1e-9)
        return path.x_of_p(p) + tension / self.cable_stiffness

    def _return(self, h: float, angle: float, velocity: float) -> float:
        c = self.config
        error = self.zero - angle
        x = self.radius * (angle - self.zero)
        feed = self.path.tension_of_p(self.path.p_of_x(x)) if x > 0.0 else 0.0
        kp = self.inertia * c.bandwidth ** 2
        kd = 2.0 * self.inertia * c.bandwidth
        torque = feed * self.radius + kp * error - kd * velocity
        at_zero = abs(error) < c.settle and abs(velocity) < c.still
        self._dwell = self._dwell + h if at_zero else 0.0
        if self._dwell >= c.dwell:
            return self._finish(True, f'cable taut at {self.taut_tension:.3f} N after '
                                f'{self._taut_angle - self._start:+.3f} rad of reel-in; the '
                                f'straight just-taut pose is at {self.zero:+.4f} rad of the '
                                'old zero and the motor is there')
        return min(max(torque, -c.max_torque), c.max_torque)

    def _finish(self, success: bool, message: str) -> None:
        self.result = HomingResult(success, self.zero if success else math.nan,
                                   self.taut_tension, message)
        return None
