"""The controller's supervision, pure (no ROS): which motor samples step the grasp loop, when
to stop commanding, and how a hold on an object survives faults.

Every input carries the time it was received (``now``, s, monotonic) so the rules are
tested deterministically, like :class:`~logspiral_ros.hardware.driver_core.DriverCore`.
Per motor sample the :class:`Supervisor` decides one of

- ``skip``: not new (repeated or out-of-line stamp) or decimated to ``control_rate``;
- ``hold``: not commanding, integral frozen (driver not commandable, feedback gap);
- ``step``: the loop ran; ``torque`` is the command (N*m).

Time. The grasp loop runs on its own clock, advanced by h = the stamp difference (bounded
to [period/4, ``max_step``]), so a stamp that jumps can never jump the reference. Stamps
are checked against the receive clock: with d = now - stamp (transport delay plus the
clocks' offset) and d_min its running minimum, a sample with d < d_min - ``stamp_jump``
(stamp too new) or d > d_min + ``feedback_timeout`` (too old) is out of line and skipped;
``resync_samples`` consecutive out-of-line samples that agree with each other mean the
stamp clock itself moved (a wall-clock step) and the supervisor resynchronises to them.
One wild stamp (another publisher, sec = 2**31 - 1) is skipped and changes nothing.

Faults (the table is in the README): a hold on an object (contact detected, or
re-acquired) is remembered while the loop is stopped and re-applied with the same tension
when commanding resumes; only a new grasp command, ``open`` or homing end it
(``on_fault='release'``: a fault ends it and the gripper opens when it can). While the
position is not valid (driver ``position_uncertain``, or a reading outside the physical
range) the supervisor commands a tension only: the held one, else the quasi-static one of
the last valid position (the measured one while the motor presses on an undetected object,
:meth:`Supervisor._blind_tension`; closing, at least a pull that can confirm the turn
count); an ``open`` then commands the minimum tension. A turn count the driver had to guess
across a gap is confirmed from the gripper itself when the cable shows taut
(:meth:`Supervisor._confirm_turns`). Blind,
the drum is braked whenever it pays cable out (:meth:`Supervisor._blind_torque`): the
speed is still measured, and without the brake a hold's tension dropped to the minimum
lets the straightening chain fling the drum on, many turns past straight, the cable slack.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

from logspiral_ros.control.grasp_loop import GraspLoop, LoopSample
from logspiral_ros.control.homing import Homing, HomingConfig, HomingResult

ON_FAULT = ('keep', 'release')
# The GM6020's feedback rate: a control rate of this (or more) means every frame is a step
# (frames that arrive bunched after a delay are not "early", they are late).
FEEDBACK_RATE_HZ = 1000.0
# Stamps sit on the GM6020's 1 kHz frame grid (+- jitter): a sample up to this much early
# still counts as due.
STAMP_TOLERANCE_S = 0.6e-3
# d_min may rise this fast (s per s): the stamp clock and the receive clock drift apart
# by far less (NTP slews at most 0.5 ms/s).
_DRIFT = 1e-3
_MESSAGE_CHARS = 200
# Rotor speed below which a tension above the free model is pressing, not accelerating
# (the closing's reference moves the drum at up to about 4 rad/s).
PRESSING_SPEED_RAD_S = 1.0
# Blind, cable paid out at v m/s adds v J / (r^2 T) N, T this time: the drum's own effective
# mass on the cable (J / r^2) would stop in T, far above the loop's 1 ms delay.
PAYOUT_BRAKE_TIME_S = 0.02
# Samples over which the drum's acceleration is fitted to tell a taut cable from a slack
# one (a least-squares line through the speeds: the 1 rpm steps average out).
CONFIRM_WINDOW_S = 0.05
# A closing without a position pulls this much above the least pull that can confirm a
# turn count, so the measured pull (current steps, ripple) stays above it.
CONFIRM_PULL_MARGIN = 1.25


@dataclasses.dataclass(frozen=True)
class DriverStatus:
    """What the controller needs from the driver's ``motor/state``, typed."""

    commandable: bool = True       # the driver applies commands (at most waiting for ours)
    position_valid: bool = True    # the multi-turn position can be trusted
    reason: str = ''               # why not, '' if both hold
    turn_gaps: int = 0             # gaps so far across which the driver guessed the turn count


def parse_driver_state(state: Mapping, motor: str) -> DriverStatus:
    """``motor/state`` (the driver's JSON as a dict) -> :class:`DriverStatus` of ``motor``.

    By the driver core's levels, not by reason names: ERROR zeroes the output, WARN
    (``command_timeout``: waiting for our command; ``position_uncertain``) keeps it
    usable, OK with ``enabled`` false is disabled. Explicit ``commandable`` /
    ``position_valid`` keys of the motor entry, if the driver sends them, win."""
    entry = state.get('motors', {}).get(motor)
    gaps = entry.get('turn_gaps', 0) if entry is not None else 0
    gaps = gaps if isinstance(gaps, int) else 0      # (a JSON number that is not a count)
    if not state.get('enabled', False):
        return DriverStatus(False, _position_valid(entry), 'driver disabled', gaps)
    if entry is None:
        ok = state.get('level') != 'ERROR'
        return DriverStatus(ok, True, '' if ok else f"driver level {state.get('level')}")
    reasons = [str(r) for r in entry.get('reasons', ())]
    commandable = bool(entry.get('commandable', entry.get('level') != 'ERROR'))
    valid = _position_valid(entry)
    why = [] if commandable else ['driver: ' + ', '.join(r for r in reasons
                                                          if r != 'command_timeout')]
    if not valid:
        why.append('position uncertain')
    return DriverStatus(commandable, valid, '; '.join(why), gaps)


def _position_valid(entry: Mapping | None) -> bool:
    if entry is None:
        return True
    return bool(entry.get('position_valid', 'position_uncertain' not in entry.get('reasons', ())))


@dataclasses.dataclass(frozen=True)
class SupervisorConfig:
    control_rate: float = 1000.0       # Hz, at most the driver's publish rate
    feedback_timeout: float = 0.1      # s without a sample: stop commanding
    on_fault: str = 'keep'             # a held object on a fault: keep holding or release
    stamp_jump: float = 0.01           # s a stamp may run ahead of the receive clock
    resync_samples: int = 3            # agreeing out-of-line samples: the stamp clock moved
    max_step: float = 0.05             # s, longest h
    reacquire_margin: float = 1.0      # N above the free model at start: an object is held
    drum_friction: float = 0.003       # N*m dry friction of motor + drum (an upper estimate)
    position_margin: float = 0.5       # rad beyond [0, full curl] the angle cannot be
    diameter_min: float = 0.02         # m
    diameter_max: float = 0.06         # m

    def __post_init__(self) -> None:
        if self.on_fault not in ON_FAULT:
            raise ValueError(f'hold.on_fault: allowed {" or ".join(ON_FAULT)}, '
                             f'got {self.on_fault!r}')
        if not self.diameter_min <= self.diameter_max:
            raise ValueError('diameter_min_m: must be <= diameter_max_m')


@dataclasses.dataclass(frozen=True)
class Event:
    kind: str          # for throttling: one kind, one rate limit
    message: str
    warning: bool = False


@dataclasses.dataclass(frozen=True)
class Decision:
    action: str                          # 'skip' | 'hold' | 'step'
    torque: float | None = None          # N*m to command (step; or a hold kept open-loop)
    sample: LoopSample | None = None     # the loop's sample, when it ran
    gap: float = math.nan                # s, stamp difference to the previous step
    events: tuple[Event, ...] = ()


class StampClock:
    """Classifies feedback stamps: 'new', 'repeated', 'jump' (out of line) or 'resync'."""

    def __init__(self, jump: float, stale: float, confirm: int) -> None:
        self.jump, self.stale, self.confirm = jump, stale, confirm
        self.last: float | None = None     # newest accepted stamp
        self.lag = 0.0                     # running minimum of now - stamp
        self._rx = 0.0
        self._candidate: tuple[float, float, int] | None = None   # stamp, d, count

    def classify(self, stamp: float, now: float) -> str:
        d = now - stamp
        if self.last is None:
            self._rebase(stamp, d, now)
            return 'new'
        lag = min(d, self.lag + _DRIFT * max(now - self._rx, 0.0))
        if -self.jump <= d - self.lag <= self.stale:
            self._candidate = None
            if stamp <= self.last:
                return 'repeated'
            self.last, self.lag, self._rx = stamp, lag, now
            return 'new'
        c = self._candidate
        if c is not None and stamp > c[0] and abs(d - c[1]) <= self.jump:
            if c[2] + 1 >= self.confirm:
                self._rebase(stamp, min(d, c[1]), now)
                return 'resync'
            self._candidate = (stamp, min(d, c[1]), c[2] + 1)
        elif c is None or stamp != c[0]:
            self._candidate = (stamp, d, 1)
        return 'jump'

    def _rebase(self, stamp: float, d: float, now: float) -> None:
        self.last, self.lag, self._rx, self._candidate = stamp, d, now, None


class _SpeedFit:
    """A least-squares line through (t, speed) samples, and the least pull among them."""

    def __init__(self) -> None:
        self.t, self.n, self.low = 0.0, 0, math.inf
        self._sums = [0.0, 0.0, 0.0, 0.0]          # t, v, t^2, t v

    def add(self, dt: float, velocity: float, pull: float) -> None:
        self.t += dt
        self.n += 1
        self.low = min(self.low, pull)
        for i, x in enumerate((self.t, velocity, self.t * self.t, self.t * velocity)):
            self._sums[i] += x

    def slope(self) -> float:
        st, sv, stt, stv = self._sums
        return (self.n * stv - st * sv) / (self.n * stt - st * st)


class Supervisor:
    """Supervision around one :class:`GraspLoop`; every method returns what happened."""

    def __init__(self, loop: GraspLoop, config: SupervisorConfig = SupervisorConfig(),
                 homing: HomingConfig = HomingConfig()) -> None:
        self.loop = loop
        self.path = loop.path
        self.config = config
        self.homing_config = homing
        self.period = 1.0 / config.control_rate
        self.clock = StampClock(config.stamp_jump, config.feedback_timeout,
                                config.resync_samples)
        self.driver = DriverStatus()
        self.t = -self.period                 # the loop's own clock: 0 at the first step
        self.mode: str | None = None          # None (not commanding), 'track', 'tension', 'homing'
        self.reason = 'waiting for motor feedback'
        self.goal: float | None = None        # last accepted closure
        self._goal_new = False
        self.held: float | None = None        # N on an object, kept across faults
        self.tension_hold = math.nan          # N commanded in 'tension' mode
        self.homing: Homing | None = None
        self.homing_result: HomingResult | None = None
        self._last_step: float | None = None  # stamp of the last step
        self._last_rx: float | None = None    # receive time of the newest sample
        self._meas: tuple[float, float, float] | None = None
        self._valid_p: float | None = None    # path position at the last valid estimate
        # The drum's whole travel: the curl, widened by the margin on both sides (rad).
        self._travel = self.path.x_max / loop.radius + 2.0 * config.position_margin
        self.turns_confirmed = False          # the driver's guessed turn count confirmed
        self._window: _SpeedFit | None = None # the drum's speed since the window began
        self.confirm_pull = max(homing.taut_fraction * homing.tension,
                                2.0 * config.drum_friction / loop.radius)   # N
        self._first_start = True
        self._was_in_contact = False
        self._events: list[Event] = []
        self.status_changed = True
        self.counts = dict.fromkeys(('steps', 'repeated', 'stamp_jumps', 'resyncs',
                                     'decimated', 'gaps'), 0)

    # --- commands -------------------------------------------------------------------------
    def command_closure(self, value: float) -> tuple[Event, ...]:
        if not _in(value, 0.0, 1.0):
            return self._reject('grasp/closure', value, 0.0, 1.0,
                                ' (0 = open straight, 1 = fully curled)')
        return self._set_goal(float(value), 'grasp/closure')

    def command_diameter(self, value: float) -> tuple[Event, ...]:
        c = self.config
        if not _in(value, c.diameter_min, c.diameter_max):
            return self._reject('grasp/diameter', value, c.diameter_min, c.diameter_max,
                                ' m (object diameter)')
        return self._set_goal(self.path.wrap_closure(float(value)),
                              f'grasp/diameter {value * 1e3:.1f} mm')

    def open(self) -> tuple[Event, ...]:
        return self._set_goal(0.0, 'grasp/open')

    def start_homing(self) -> tuple[Event, ...]:
        """Start homing on the next sample (ends any hold and goal)."""
        self.homing = Homing(self.path, self.homing_config, self.loop.cable_stiffness)
        self.homing_result = None
        self.held, self.goal, self._goal_new = None, None, False
        self._stop_loop()
        self._window = None
        self.mode, self.reason, self.status_changed = 'homing', 'homing', True
        self._event('homing', 'homing: reeling the cable in until it is taut, straight')
        return self._take()

    def zero_set(self, success: bool) -> tuple[Event, ...]:
        """The driver moved its zero (or refused): restart from the measured position."""
        self.mode, self._window = None, None
        self._first_start = False
        self.reason = 'zero set: restarting' if success else 'zero not set'
        self._event('homing', f'homing: {self.reason}', warning=not success)
        self.status_changed = True
        return self._take()

    def driver_state(self, status: DriverStatus) -> tuple[Event, ...]:
        if status != self.driver:
            if status.position_valid or status.turn_gaps != self.driver.turn_gaps:
                self.turns_confirmed = False    # valid again, or a new guess: confirm anew
            self.driver, self._window = status, None
            if status.reason:
                self._event('driver', f'driver state: {status.reason}', warning=True)
        if not status.commandable and self.mode is not None:
            self._fault(status.reason)
        return self._take()

    def set_feedback_timeout(self, seconds: float) -> None:
        self.config = dataclasses.replace(self.config, feedback_timeout=seconds)
        self.clock.stale = seconds

    # --- time -----------------------------------------------------------------------------
    def tick(self, now: float) -> Decision:
        """The watchdog (call every few ms): feedback that stopped stops commanding. With
        ``on_fault='keep'`` a held object keeps its tension, open-loop (a tension needs no
        position; the driver still zeroes on its own rules)."""
        if self._last_rx is None:
            return Decision('skip', events=self._take())
        age = now - self._last_rx
        if age <= self.config.feedback_timeout:
            return Decision('skip', events=self._take())
        if self.mode is not None:
            self._fault(f'motor feedback stopped ({age:.3f} s old)')
        if self.held is not None and self.driver.commandable and self.mode is None:
            return Decision('hold', self.held * self.loop.radius, events=self._take())
        return Decision('hold', events=self._take())

    def sample(self, stamp: float, now: float, angle: float, velocity: float,
               effort: float = math.nan) -> Decision:
        """One motor sample: stamp (s, CAN frame time), receive time ``now``, the motor's
        angle (rad), velocity (rad/s), effort (N*m, nan if unknown)."""
        if not (math.isfinite(angle) and math.isfinite(velocity) and math.isfinite(stamp)):
            self._event('invalid', f'motor sample ignored: angle {angle!r}, velocity '
                        f'{velocity!r}, stamp {stamp!r} must be finite', warning=True)
            return Decision('skip', events=self._take())
        kind = self.clock.classify(stamp, now)
        if kind in ('repeated', 'jump'):
            return self._skip_stamp(kind, stamp)
        if kind == 'resync':
            self.counts['resyncs'] += 1
            self._last_step = None
            self._event('stamp', f'feedback stamps resynchronised at {stamp:.6f} s '
                        '(the stamp clock moved)', warning=True)
        self._last_rx = now
        self._meas = (angle, velocity, effort)
        self.loop.feedback(angle, velocity, effort)
        gap = math.inf if self._last_step is None else stamp - self._last_step
        if self.config.control_rate < FEEDBACK_RATE_HZ and \
                gap < self.period - STAMP_TOLERANCE_S:
            self.counts['decimated'] += 1
            return Decision('skip', gap=gap, events=self._take())
        self._last_step = stamp
        h = min(max(gap, 0.25 * self.period), self.config.max_step) \
            if math.isfinite(gap) else self.period
        if math.isfinite(gap) and gap > self.config.feedback_timeout:
            self.counts['gaps'] += 1
            if self.mode is not None:
                self._fault(f'motor feedback gap {gap:.3f} s')
        self.t += h
        return self._decide(h, gap)

    # --- the decision ---------------------------------------------------------------------
    def _decide(self, h: float, gap: float) -> Decision:
        if not self.driver.commandable:
            self._fault(self.driver.reason)
            return Decision('hold', gap=gap, events=self._take())
        if self.mode == 'homing':
            return self._homing_step(h, gap)
        if self.mode == 'zeroing':      # the motor is at the zero, waiting for the driver
            return Decision('step', 0.0, gap=gap, events=self._take())
        self._confirm_turns(gap)
        want = 'track' if self._position_ok() else 'tension'
        if self.mode != want:
            self._enter(want)
        if want == 'tension':
            self.counts['steps'] += 1
            return Decision('step', self._blind_torque(), gap=gap, events=self._take())
        if self._goal_new:
            self.loop.command_closure(self.t, self.goal)
            self._goal_new, self.held = False, None
            self.status_changed = True
        sample = self.loop.step(self.t, h)
        self._valid_p = sample.p
        self._contact_change()
        self.counts['steps'] += 1
        return Decision('step', sample.torque, sample, gap, self._take())

    def _position_ok(self) -> bool:
        return (self.driver.position_valid or self.turns_confirmed) and \
            self._angle_in_range(self.config.position_margin)

    def _confirm_turns(self, gap: float) -> None:
        """Confirm the turn count the driver flags uncertain (it guessed it across a gap in
        the frames) from the gripper itself. The drum's whole travel is less than one turn,
        and a taut cable keeps the drum inside it: an angle inside it then has the only
        turn count that fits (a wrong guess puts it a turn or more outside). Taut: over
        ``CONFIRM_WINDOW_S`` of samples without a gap the motor pulls at least
        :attr:`confirm_pull` (homing's taut tension, and twice the drum's friction) and the
        drum's speed (a least-squares line) rises by less than a quarter of what the pull
        gives the bare drum (pull * r / J per second): a slack drum, its friction at most
        half the pull, gains at least half. The driver's flag stays (it knows its bus, not
        the gripper); a new guess, a stop or a valid position ends the confirmation."""
        if self.driver.position_valid or self.turns_confirmed or \
                self._travel >= 2.0 * math.pi:
            self._window = None
            return
        angle, velocity, effort = self._meas
        r = self.loop.radius
        pull = _finite(effort) / r
        if not (pull >= self.confirm_pull
                and self._angle_in_range(self.config.position_margin)):
            self._window = None
            return
        if self._window is None or not gap <= 2.0 * self.period:
            self._window = _SpeedFit()                           # a window starts here
        fit = self._window
        fit.add(gap if fit.n else 0.0, velocity, pull)
        if fit.t < CONFIRM_WINDOW_S - 0.5 * self.period:     # (summed round-off)
            return
        bare = fit.low * r / self.path.rotor_inertia             # rad/s^2, the bare drum
        self._window = None                                      # the next window
        if fit.slope() < 0.25 * bare:
            self.turns_confirmed = True
            self._event('position', f'turn count confirmed at {angle:.3f} rad: the cable '
                        f'taut (pulled {fit.low:.2f} N, the drum accelerating '
                        f'{fit.slope():+.1f} rad/s^2 where a slack one would reach '
                        f'{0.5 * bare:.1f}), inside the drum\'s travel of {self._travel:.2f} '
                        'rad, under one turn')

    def _angle_in_range(self, margin: float) -> bool:
        """The measured motor angle within [0, full curl] widened by ``margin`` (rad)."""
        full = self.path.x_max / self.loop.radius
        return -margin <= self._meas[0] <= full + margin

    def _enter(self, mode: str) -> None:
        if mode == 'tension':
            self._stop_loop()
            if self.goal == 0.0 and self._goal_new:
                self._open_by_tension()
            elif self.held is not None:
                self.tension_hold = self.held
            else:
                self.tension_hold = self._blind_tension()
                if self.goal:   # closing: pull enough to confirm a guessed turn count
                    self.tension_hold = self.loop.limits.clamp(max(
                        self.tension_hold, CONFIRM_PULL_MARGIN * self.confirm_pull))
            self._event('mode', f'position not valid: holding {self.tension_hold:.2f} N '
                        'without position commanding', warning=True)
        else:
            self.loop.start(self.t)
            self._reacquire()
        self.mode, self.reason = mode, ''
        self.status_changed = True

    def _blind_tension(self) -> float:
        """The tension to hold without a position and without a detected hold: the free
        model's at the last valid position; the measured one instead when the motor is
        pressing on something not yet detected (the driver lost the turn count with the
        angle still plausible, the rotor nearly still, the measured tension above the
        model by ``reacquire_margin``), which the model's alone would let slip. Never the
        measured one of a moving rotor (an acceleration) or of an angle out of range."""
        _, velocity, effort = self._meas
        measured = _finite(effort) / self.loop.radius
        if self._valid_p is None:
            return self.loop.limits.clamp(measured)
        model = self.path.tension_of_p(self._valid_p)
        pressing = (not self.driver.position_valid and abs(velocity) < PRESSING_SPEED_RAD_S
                    and self._angle_in_range(0.0)
                    and measured > model + self.config.reacquire_margin)
        return self.loop.limits.clamp(measured if pressing else model)

    def _reacquire(self) -> None:
        """Just (re)started from the measured position: put a held object back, or pick up
        one a previous controller left held, else resume towards the last goal."""
        first, self._first_start = self._first_start, False
        if self.held is not None and self.loop.contact is not None and not self._goal_new:
            self.loop.hold(self.held)
            self._event('mode', f'holding the object again: {self.held:.2f} N')
            return
        if first and self.loop.contact is not None and self.goal is None:
            measured = _finite(self._meas[2]) / self.loop.radius
            model = self.path.tension_of_p(self.path.p_of_x(self.loop.observer.x))
            if measured - model > self.config.reacquire_margin:
                self.loop.hold(measured)
                self.held = self.loop.hold_tension
                self._was_in_contact = True
                self._event('mode', f'found a tension of {measured:.2f} N, {model:.2f} N '
                            f'free: holding {self.held:.2f} N on an object')
                return
        self._goal_new = self.goal is not None
        self._event('mode', 'commanding: from the measured position'
                    + (f' to closure {self.goal:.4f}' if self._goal_new else ''))

    def _contact_change(self) -> None:
        if self.loop.in_contact != self._was_in_contact:
            self._was_in_contact = self.loop.in_contact
            if self.loop.in_contact:
                self.held = self.loop.hold_tension
                self._event('contact', f'contact detected: holding {self.held:.2f} N')
            self.status_changed = True

    def _homing_step(self, h: float, gap: float) -> Decision:
        angle, velocity, effort = self._meas
        torque = self.homing.update(h, angle, velocity, effort)
        if torque is not None:
            self.counts['steps'] += 1
            return Decision('step', torque, gap=gap, events=self._take())
        self.homing_result = result = self.homing.result
        self.homing = None
        self.mode = 'zeroing' if result.success else None
        self.reason = result.message
        self._event('homing', f'homing: {result.message}', warning=not result.success)
        self.status_changed = True
        return self._decide(h, gap)

    def _blind_torque(self) -> float:
        """The tension-mode command (N*m): the tension to hold plus a brake on payout
        (one-sided: the cable can only pull, and winding is what the tension asks for)."""
        r = self.loop.radius
        damping = self.path.rotor_inertia / (r * r * PAYOUT_BRAKE_TIME_S)   # N s/m
        payout = max(-_finite(self._meas[1]) * r, 0.0)                     # m/s
        return self.loop.limits.clamp(self.tension_hold + damping * payout) * r

    def _open_by_tension(self) -> None:
        """Open without a position: the least tension lets the hinges straighten it (the
        drum braked on payout, :meth:`_blind_torque`)."""
        self.held, self.tension_hold = None, self.loop.limits.t_min
        if self.loop.contact is not None:
            self.loop.contact.reset()

    # --- stopping -------------------------------------------------------------------------
    def _fault(self, reason: str) -> None:
        self._stop_loop()                   # a hold in progress is remembered first
        if self.mode == 'homing':
            self.homing = None
            self.homing_result = HomingResult(False, math.nan, math.nan,
                                              f'homing aborted: {reason}')
        elif self.config.on_fault == 'release' and self.held is not None:
            self.held = None
            self.goal, self._goal_new = 0.0, True
            self._event('mode', 'hold.on_fault release: the hold ends, opening when the '
                        'motor can be commanded again', warning=True)
        self._stop(reason)

    def _stop(self, reason: str) -> None:
        self._stop_loop()
        self.turns_confirmed, self._window = False, None
        if self.mode is not None or reason != self.reason:
            self.status_changed = True
        self.mode = None
        if reason != self.reason:
            self.reason = reason
            self._event('stop', f'not commanding, integral frozen: {reason}', warning=True)

    def _stop_loop(self) -> None:
        if self.loop.running:
            if self.loop.in_contact:
                self.held = self.loop.hold_tension
            self.loop.stop()

    # --- helpers --------------------------------------------------------------------------
    def _set_goal(self, closure: float, source: str) -> tuple[Event, ...]:
        if self.mode == 'homing':
            return self._reject_text('goal', f'{source}: ignored while homing')
        self.goal, self._goal_new = closure, True
        if self.mode == 'tension':
            if closure == 0.0:
                self._open_by_tension()
            # other goals wait for a valid position (tracking needs one)
        else:
            self.held = None                 # a new command ends the hold
        self._event('goal', f'{source}: closure {closure:.4f} '
                    f'(tip path {closure * self.path.p_max * 1e3:.1f} mm)')
        self.status_changed = True
        return self._take()

    def _reject(self, name: str, value: float, low: float, high: float,
                unit: str) -> tuple[Event, ...]:
        return self._reject_text('rejected', f'{name}: rejected {value!r}: must be a finite '
                                 f'number in [{low:g}, {high:g}]{unit}')

    def _reject_text(self, kind: str, text: str) -> tuple[Event, ...]:
        self._event(kind, text, warning=True)
        return self._take()

    def _skip_stamp(self, kind: str, stamp: float) -> Decision:
        if kind == 'repeated' or (self.clock.last is not None and stamp <= self.clock.last):
            self.counts['repeated'] += 1
        else:
            self.counts['stamp_jumps'] += 1
            self._event('stamp', f'motor sample skipped: stamp {stamp:.6f} s out of line '
                        'with the receive clock', warning=True)
        return Decision('skip', events=self._take())

    def _event(self, kind: str, message: str, warning: bool = False) -> None:
        self._events.append(Event(kind, message[:_MESSAGE_CHARS], warning))

    def _take(self) -> tuple[Event, ...]:
        events, self._events = tuple(self._events), []
        return events

    def status(self) -> dict:
        goal = self.goal if self.goal is not None else \
            self.path.p_to_closure(self.loop.reference.goal)
        return {'running': self.mode is not None, 'mode': self.mode or 'stopped',
                'reason': self.reason, 'goal_closure': goal,
                'integral_frozen': self.loop.smc.frozen, 'contact': self.loop.in_contact,
                'holding_n': self.held, 'position_valid': self.driver.position_valid,
                'turn_guess_confirmed': self.turns_confirmed}


class EventThrottle:
    """At most one log line per event kind per ``period`` s; says how many it held back."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def admit(self, event: Event, now: float) -> str | None:
        """The line to log now, or None (suppressed)."""
        if now - self._last.get(event.kind, -math.inf) < self.period:
            self._held[event.kind] = self._held.get(event.kind, 0) + 1
            return None
        self._last[event.kind] = now
        held = self._held.pop(event.kind, 0)
        return event.message + (f' (+{held} more like it in the last {self.period:g} s)'
                                if held else '')


def _in(value: float, low: float, high: float) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high


def _finite(value: float) -> float:
    return value if math.isfinite(value) else 0.0
