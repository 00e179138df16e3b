"""The identification excitation: a prescribed cable-tension profile and its safety guard.

The profile (a pure function of time) is what ``model identify`` fits:

1. ``settle``: a small holding tension, the cable taut, the gripper straight;
2. ``ramp_up`` / ``ramp_down``: slow (cubic) ramps to a peak beyond full curl and back to
   the first step tension: the quasi-static curl and uncurl branches (stiffness, cable
   friction hysteresis, and, with the joints on their stops, the cable's stretch alone).
   From straight the ramp up starts on the curl branch;
3. ``dynamic``: decreasing tension steps held 0.6 s each after a short settle: the uncurl
   transients (damping ratio). Only decreasing: the cable keeps sliding one way, so the
   capstan does not reverse (a reversal holds the chain in a stick band whose exit is too
   sensitive to fit);
4. ``settle`` at the holding tension.

The motor command is the tension times the drum radius (current mode: the GM6020's current
loop makes the torque). Safe by construction: every tension of the profile is checked
against [tension_min, tension_max] and the torque against the effort limit when it is
built, so it cannot command more; :class:`ExcitationGuard` stops the run (zero command) on
any driver fault, stale feedback, a runaway speed or a motor angle beyond the full-curl
wind plus the cable stretch at the peak.
"""
from __future__ import annotations

import dataclasses
import json
import math

DYNAMIC, SETTLE, RAMP_UP, RAMP_DOWN = 'dynamic', 'settle', 'ramp_up', 'ramp_down'


class ExcitationError(ValueError):
    """A profile outside the safe range (the message names the value and the limit)."""


@dataclasses.dataclass(frozen=True)
class Segment:
    purpose: str          # dynamic | settle | ramp_up | ramp_down
    start: float          # s
    end: float            # s
    tension_start: float  # N, linear from here ...
    tension_end: float    # N, ... to here (equal: a hold; a step is a new segment)

    def tension(self, t: float) -> float:
        """Holds and steps are constant; a ramp is cubic in time, flat at its low end, so the
        cable moves at a more even speed (x(T) is steep at low tension) and stays slow
        enough for the quasi-static branches."""
        u = (t - self.start) / (self.end - self.start)
        low, high = sorted((self.tension_start, self.tension_end))
        v = u if self.tension_end >= self.tension_start else 1.0 - u
        return low + (high - low) * v ** 3


@dataclasses.dataclass(frozen=True)
class ExcitationConfig:
    hold_tension: float = 0.3        # N: taut, straight
    step_tensions: tuple[float, ...] = (4.0, 2.0, 0.8)   # N: ramp down to the first, then
    # step down to the others (decreasing: the cable keeps sliding one way)
    step_hold: float = 0.6           # s per step
    peak_tension: float = 24.0       # N: beyond full curl for E up to 1.5x, mu up to 0.3
    ramp_time: float = 8.0           # s per ramp
    settle_time: float = 0.5         # s
    tension_min: float = 0.05        # N: the controller's limits (config/controller.yaml)
    tension_max: float = 40.0        # N
    effort_limit: float = 1.2        # N m: the driver's


class Excitation:
    """The tension profile as segments; tension(t), torque(t), JSON for the bag."""

    def __init__(self, config: ExcitationConfig, pulley_radius: float) -> None:
        self.config, self.radius = config, pulley_radius
        c = config
        first, steps = c.step_tensions[0], c.step_tensions[1:]
        plan = [(SETTLE, c.settle_time, c.hold_tension, c.hold_tension),
                (RAMP_UP, c.ramp_time, c.hold_tension, c.peak_tension),
                (SETTLE, c.settle_time, c.peak_tension, c.peak_tension),
                (RAMP_DOWN, c.ramp_time, c.peak_tension, first),
                (SETTLE, c.settle_time, first, first)]
        plan += [(DYNAMIC, c.step_hold, level, level) for level in steps]
        plan += [(SETTLE, c.settle_time, c.hold_tension, c.hold_tension)]
        self.segments, t = [], 0.0
        for purpose, length, start, end in plan:
            self.segments.append(Segment(purpose, t, t + length, start, end))
            t += length
        self.duration = t
        self._check()

    def _check(self) -> None:
        c = self.config
        steps = list(c.step_tensions)
        if len(steps) < 2 or any(b >= a for a, b in zip(steps, steps[1:])) \
                or not c.hold_tension < steps[-1] < steps[0] < c.peak_tension:
            raise ExcitationError(
                'step_tensions: must be two or more decreasing tensions between peak_tension '
                f'{c.peak_tension:g} N and hold_tension {c.hold_tension:g} N, got {steps}')
        for s in self.segments:
            if not s.end > s.start:
                raise ExcitationError(f'{s.purpose}: segment length must be > 0 s')
            for value in (s.tension_start, s.tension_end):
                if not (math.isfinite(value) and c.tension_min <= value <= c.tension_max):
                    raise ExcitationError(
                        f'{s.purpose}: tension {value!r} N outside the limits '
                        f'[{c.tension_min:g}, {c.tension_max:g}] N')
                if value * self.radius > c.effort_limit:
                    raise ExcitationError(
                        f'{s.purpose}: torque {value * self.radius:.3f} N m above the effort '
                        f'limit {c.effort_limit:g} N m')

    def segment_at(self, t: float) -> Segment | None:
        for s in self.segments:
            if s.start <= t < s.end:
                return s
        return None

    def tension(self, t: float) -> float:
        """Commanded tension (N); 0 outside the profile (the run is over)."""
        s = self.segment_at(t)
        return 0.0 if s is None else s.tension(t)

    def torque(self, t: float) -> float:
        return self.radius * self.tension(t)

    def to_json(self) -> str:
        return json.dumps({'pulley_radius_m': self.radius,
                           'config': dataclasses.asdict(self.config)})

    @classmethod
    def from_json(cls, text: str) -> 'Excitation':
        data = json.loads(text)
        config = dict(data['config'])
        config['step_tensions'] = tuple(config['step_tensions'])
        return cls(ExcitationConfig(**config), float(data['pulley_radius_m']))


@dataclasses.dataclass(frozen=True)
class GuardLimits:
    max_angle: float        # rad: full-curl wind + the peak's stretch, with a margin
    max_speed: float        # rad/s: a slack cable lets the drum spin up
    feedback_timeout: float = 0.1   # s


def guard_limits(config: ExcitationConfig, pulley_radius: float, full_curl_displacement: float,
                 min_cable_stiffness: float = 5.0e3, max_speed: float = 20.0) -> GuardLimits:
    """The stop limits of a profile on a design: the wind that curls fully plus the cable's
    stretch at the peak for a cable as soft as min_cable_stiffness, plus 20 %."""
    stretch = config.peak_tension / min_cable_stiffness
    return GuardLimits(1.2 * (full_curl_displacement + stretch) / pulley_radius, max_speed)


class ExcitationGuard:
    """Decides, per feedback sample, whether the run must stop (and why)."""

    def __init__(self, limits: GuardLimits) -> None:
        self.limits = limits
        self.reason: str | None = None

    def check(self, now: float, feedback_time: float, angle: float, velocity: float,
              fault: str = '') -> str | None:
        """None to go on, else the reason (latched: a stopped run stays stopped)."""
        if self.reason is None:
            if fault:
                self.reason = f'driver fault: {fault}'
            elif now - feedback_time > self.limits.feedback_timeout:
                self.reason = f'feedback older than {self.limits.feedback_timeout:g} s'
            elif not (math.isfinite(angle) and abs(angle) <= self.limits.max_angle):
                self.reason = f'motor angle {angle:.3f} rad beyond {self.limits.max_angle:.3f}'
            elif not (math.isfinite(velocity) and abs(velocity) <= self.limits.max_speed):
                self.reason = f'motor speed {velocity:.2f} rad/s beyond {self.limits.max_speed:g}'
        return self.reason
