"""Smooth scalar references: quintic segments with velocity/acceleration limits.

A segment joins the state (p0, v0, a0) at t0 to rest at p1 (v = a = 0) with a quintic
polynomial. From rest to rest it is the minimum-jerk profile; starting from a moving
state lets a new command take over mid-motion without a jump in p, v or a.
Pure module (no ROS).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

# Rest-to-rest minimum-jerk peaks: |v| = 15/8 D/T, |a| = 10/sqrt(3) D/T^2.
_PEAK_V = 15.0 / 8.0
_PEAK_A = 10.0 / math.sqrt(3.0)


@dataclasses.dataclass(frozen=True)
class Limits:
    """Bounds used to choose a segment's duration (SI units of the scalar, e.g. m)."""

    max_velocity: float
    max_acceleration: float
    min_duration: float = 0.0
    max_duration: float = 60.0

    def __post_init__(self) -> None:
        for name in ('max_velocity', 'max_acceleration', 'max_duration'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name}: must be a finite number > 0, got {value!r}')
        if not (math.isfinite(self.min_duration) and 0.0 <= self.min_duration
                <= self.max_duration):
            raise ValueError(f'min_duration: must be in [0, max_duration], '
                             f'got {self.min_duration!r}')


@dataclasses.dataclass(frozen=True)
class Quintic:
    """p(t) = sum c_k tau^k, tau = t - t0, for t in [t0, t0 + duration]; constant after."""

    t0: float
    duration: float
    coeffs: tuple[float, float, float, float, float, float]

    @property
    def end_time(self) -> float:
        return self.t0 + self.duration

    @property
    def goal(self) -> float:
        return self.sample(self.end_time)[0]

    def sample(self, t: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) at time t (held before t0 and after the end)."""
        tau = min(max(t - self.t0, 0.0), self.duration)
        c0, c1, c2, c3, c4, c5 = self.coeffs
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        a = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        if t - self.t0 >= self.duration:
            v, a = 0.0, 0.0          # exactly at rest once the segment has ended
        return float(p), float(v), float(a)

    def peaks(self, samples: int = 201) -> tuple[float, float]:
        """Largest |v| and |a| over the segment (dense sampling)."""
        taus = np.linspace(0.0, self.duration, samples)
        c = np.asarray(self.coeffs)
        v = np.polyval(np.polyder(c[::-1]), taus)
        a = np.polyval(np.polyder(c[::-1], 2), taus)
        return float(np.abs(v).max()), float(np.abs(a).max())


def quintic(t0: float, duration: float, p0: float, v0: float, a0: float,
            p1: float) -> Quintic:
    """The quintic from (p0, v0, a0) at t0 to (p1, 0, 0) at t0 + duration."""
    if duration <= 0.0:
        return Quintic(t0, 0.0, (p1, 0.0, 0.0, 0.0, 0.0, 0.0))
    T = duration
    d = p1 - p0 - v0 * T - 0.5 * a0 * T * T
    dv = -v0 - a0 * T
    da = -a0
    # Solve the end conditions for c3..c5 (closed form of the 3x3 system).
    c3 = (10 * d - 4 * dv * T + 0.5 * da * T * T) / T ** 3
    c4 = (-15 * d + 7 * dv * T - da * T * T) / T ** 4
    c5 = (6 * d - 3 * dv * T + 0.5 * da * T * T) / T ** 5
    return Quintic(t0, T, (p0, v0, 0.5 * a0, c3, c4, c5))


def plan(t0: float, p0: float, v0: float, a0: float, p1: float, limits: Limits) -> Quintic:
    """The shortest quintic (within ~2 %) that respects the velocity and acceleration limits."""
    distance = abs(p1 - p0)
    duration = max(limits.min_duration, _PEAK_V * distance / limits.max_velocity,
                   math.sqrt(_PEAK_A * distance / limits.max_acceleration))
    if distance == 0.0 and v0 == 0.0 and a0 == 0.0:
        return quintic(t0, limits.min_duration, p0, 0.0, 0.0, p1)
    duration = max(duration, 1e-3)
    # From a moving start the rest-to-rest formula can be too short: stretch until it fits.
    while duration < limits.max_duration:
        segment = quintic(t0, duration, p0, v0, a0, p1)
        v_peak, a_peak = segment.peaks()
        if v_peak <= limits.max_velocity * 1.0001 and a_peak <= limits.max_acceleration * 1.0001:
            return segment
        duration *= 1.02
    return quintic(t0, limits.max_duration, p0, v0, a0, p1)


class Reference:
    """The running reference: a chain of quintics, replanned from the current reference state."""

    def __init__(self, limits: Limits, t: float = 0.0, p: float = 0.0) -> None:
        self.limits = limits
        self.segment = quintic(t, 0.0, p, 0.0, 0.0, p)

    def command(self, t: float, goal: float, limits: Limits | None = None) -> Quintic:
        """Start moving towards goal from wherever the reference is at time t, within
        ``limits`` (default: the reference's own)."""
        p, v, a = self.segment.sample(t)
        self.segment = plan(t, p, v, a, goal, limits or self.limits)
        return self.segment

    def hold(self, t: float, p: float) -> None:
        """Jump the reference to p at rest (used when (re)starting on the measured state)."""
        self.segment = quintic(t, 0.0, p, 0.0, 0.0, p)

    def sample(self, t: float) -> tuple[float, float, float]:
        return self.segment.sample(t)

    def done(self, t: float) -> bool:
        return t >= self.segment.end_time

    @property
    def goal(self) -> float:
        return self.segment.goal
