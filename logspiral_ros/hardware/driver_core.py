"""GM6020 driver logic without ROS: configuration, command validation, the safety state
machine, and :class:`Driver`, which runs it on a :class:`~logspiral_ros.hardware.bus.CanBus`.

:class:`DriverCore` is pure: every method takes the time ``now`` (s, monotonic), so the
safety rules are tested deterministically. A motor's output is zero unless ALL hold:
enabled, a command younger than ``command_timeout`` (WARN otherwise), feedback younger
than ``feedback_timeout`` (ERROR), temperature not latched high (ERROR, until it drops
below ``max_temperature - temperature_hysteresis``), no bus fault (ERROR), not shut down.
The ages count only the time the driver itself ran (:meth:`DriverCore.awake`): a driver
process that was paused or starved has seen neither the motor nor the controller, so its
own stall is not taken as their silence.
A bus fault, (re-)enabling and shutdown discard stored commands, so output restarts
from zero and a command from before the fault can never be sent after it.
"""
from __future__ import annotations

import bisect
import collections
import dataclasses
import math
import threading
import time
from collections.abc import Callable, Sequence

import can

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.bus import CanBus, ErrorFrame, SendResult
from logspiral_ros.hardware.gm6020 import Calibration, Mode
from logspiral_ros.hardware.realtime import scheduling
from logspiral_ros.model.motor import GM6020

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = ('OK', 'WARN', 'ERROR')
# reason -> level; the motor's level is the worst of its active reasons
REASONS = {
    'disabled': OK, 'command_timeout': WARN, 'position_uncertain': WARN,
    'no_feedback': ERROR, 'feedback_timeout': ERROR, 'over_temperature': ERROR,
    'bus_fault': ERROR, 'shutdown': OK,
}
# Voltage mode: the steady current is (V - Ke w) / R, bounded to the continuous rating
CONTINUOUS_CURRENT = GM6020.continuous_torque / GM6020.torque_constant   # A, about 1.62
_ZEROING = {'disabled', 'command_timeout', 'no_feedback', 'feedback_timeout',
            'over_temperature', 'bus_fault', 'shutdown'}


NAME_ECHO_LIMIT = 64   # characters of an unknown name echoed into a rejection reason


def short_repr(value: object, limit: int = NAME_ECHO_LIMIT) -> str:
    """repr() cut to ``limit`` characters (a 100,000-character name stays one short line)."""
    text = repr(value)
    return text if len(text) <= limit else f'{text[:limit]}... ({len(text)} chars)'


class ConfigError(ValueError):
    """A bad driver setting; the message starts with the parameter name."""


@dataclasses.dataclass(frozen=True)
class MotorConfig:
    name: str
    motor_id: int
    calibration: Calibration = Calibration()


@dataclasses.dataclass(frozen=True)
class DriverConfig:
    motors: tuple[MotorConfig, ...]
    mode: Mode = Mode.CURRENT
    effort_limit: float = 1.2                 # N*m, per motor (datasheet continuous torque)
    clamp_commands: bool = False              # True: saturate out-of-limit commands, else reject
    voltage_limit_raw: int = gm6020.VOLTAGE_LIMIT_DEFAULT
    voltage_full_scale_raw: int = gm6020.VOLTAGE_LIMIT_DEFAULT   # raw value = supply_voltage
    supply_voltage: float = GM6020.rated_voltage
    winding_resistance: float = GM6020.winding_resistance        # voltage mode feed-forward
    back_emf_constant: float = GM6020.back_emf_constant
    command_timeout: float = 0.1              # s
    feedback_timeout: float = 0.1             # s
    max_temperature: float = 70.0             # deg C
    temperature_hysteresis: float = 10.0      # K
    start_enabled: bool = False
    reserved_can_ids: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        _validate(self)


def _validate(c: DriverConfig) -> None:
    names = [m.name for m in c.motors]
    if not c.motors:
        raise ConfigError('motor.ids: at least one motor id in 1..7')
    if len(set(names)) != len(names) or not all(names):
        raise ConfigError(f'motor.names: need unique non-empty names, got {names}')
    try:
        gm6020.check_motor_ids([m.motor_id for m in c.motors], c.mode, c.reserved_can_ids)
    except gm6020.ProtocolError as err:
        raise ConfigError(f'motor.ids: {err}') from None
    for m in c.motors:
        if m.calibration.direction not in (1, -1):
            raise ConfigError(f'motor.directions: allowed 1 or -1, got {m.calibration.direction}')
        peak = _mode_peak(c.mode, m.calibration)
        if c.effort_limit > peak + 1e-9:
            raise ConfigError(f'effort_limit_nm: allowed [0, {peak:.4g}] in {c.mode.value} '
                              f'mode ({_PEAK_RULE[c.mode]}), got {c.effort_limit}')
    if c.voltage_limit_raw > c.voltage_full_scale_raw * 1.2:
        raise ConfigError(f'voltage_limit_raw: allowed up to 1.2 x voltage_full_scale_raw, '
                          f'got {c.voltage_limit_raw}')


_PEAK_RULE = {Mode.CURRENT: '3 A x torque constant',
              Mode.VOLTAGE: f'continuous {CONTINUOUS_CURRENT:.3g} A x torque constant'}


def _mode_peak(mode: Mode, cal: Calibration) -> float:
    """The largest effort (N*m) the motor gives in ``mode``: the current command's full
    scale, or in voltage mode the continuous rating the voltage bound holds it to."""
    amps = gm6020.CURRENT_FULL_SCALE_A if mode is Mode.CURRENT else CONTINUOUS_CURRENT
    return amps * cal.torque_constant


@dataclasses.dataclass
class MotorStatus:
    name: str
    motor_id: int
    level: int
    reasons: tuple[str, ...]
    output_raw: int
    command: float | None           # N*m, the stored command (None: none)
    command_age: float              # s, inf if none
    feedback_age: float             # s, inf if none
    feedback_rate: float            # Hz over the last second
    temperature: float | None       # deg C
    position: float
    velocity: float
    effort: float
    turn_gaps: int                  # feedback gaps across which the turn count was guessed
    invalid_frames: int

    @property
    def active(self) -> bool:
        return not _ZEROING.intersection(self.reasons)

    @property
    def message(self) -> str:
        return ', '.join(self.reasons) if self.reasons else 'output active'


class _Motor:
    def __init__(self, cfg: MotorConfig) -> None:
        self.cfg = cfg
        self.unwrapper = gm6020.Unwrapper(center=cfg.calibration.zero_counts())
        self.feedback: gm6020.Feedback | None = None
        self.feedback_time = -math.inf
        self.stamps: collections.deque[float] = collections.deque()
        self.position = self.velocity = self.effort = 0.0
        self.command: float | None = None
        self.command_time = -math.inf
        self.over_temperature = False
        self.uncertain = False
        self.turn_gaps = 0
        self.invalid = 0


class DriverCore:
    """The driver state machine. Not thread-safe: :class:`Driver` holds a lock around it."""

    def __init__(self, config: DriverConfig) -> None:
        self.config = config
        self.motors = {m.name: _Motor(m) for m in config.motors}
        self._by_feedback_id = {gm6020.feedback_id(m.motor_id): self.motors[m.name]
                                for m in config.motors}
        self.enabled = config.start_enabled
        self.bus_faults: set[str] = set()
        self.is_shutdown = False
        self.invalid_frames = 0       # frames on our IDs that did not decode
        self.rejections: collections.Counter[str] = collections.Counter()   # kind -> count
        self.command_ids = gm6020.command_ids(config.mode, [m.motor_id for m in config.motors])
        self._awake = -math.inf

    def awake(self, now: float, stall_after: float) -> float:
        """The driver's thread runs at ``now``. After a gap longer than ``stall_after`` (it
        was paused or starved; the motor kept its last frame meanwhile) the command and
        feedback ages resume where they stopped instead of expiring at once: on resume the
        controller gets its fresh feedback and answers before a timeout zeroes a hold. A
        silent motor or controller still times out, one timeout after the resume.
        Returns the stall that was forgiven (0 if none)."""
        last = self._awake
        gap = now - last
        self._awake = max(last, now)
        if not math.isfinite(gap) or gap <= stall_after:
            return 0.0
        for motor in self.motors.values():
            # only what was already there when the thread stopped: a command another
            # thread stored during the stall is fresh, and nothing may end up in the future
            if motor.feedback_time <= last:
                motor.feedback_time = min(motor.feedback_time + gap, now)
            if motor.command_time <= last:
                motor.command_time = min(motor.command_time + gap, now)
        return gap

    # --- inputs --------------------------------------------------------------------
    def feedback(self, can_id: int, data: bytes, is_extended: bool, now: float,
                 stamp: float | None = None) -> str | None:
        """Apply one received frame (``now``: when we read it; ``stamp``: when it was on
        the bus, by the bus's clock, e.g. SocketCAN's kernel receive time; None: ``now``).
        Returns the motor name, None if it was not valid.

        The encoder's turn count is judged on the bus times: after a stall of our own
        thread the frames the socket queued meanwhile are 1 ms apart however late we read
        them, so only frames the motor did not send (or the queue lost) leave a gap that
        can hide a turn."""
        fb = gm6020.decode_feedback(can_id, data, is_extended)
        motor = self._by_feedback_id.get(can_id) if fb is not None else None
        if motor is None:
            self.invalid_frames += 1
            if can_id in self._by_feedback_id:
                self._by_feedback_id[can_id].invalid += 1
            return None
        counts, flagged = motor.unwrapper.update(fb.angle, fb.rpm,
                                                 now if stamp is None else stamp)
        if flagged:
            motor.turn_gaps += 1
            motor.uncertain = True
        cal = motor.cfg.calibration
        motor.position = cal.position(counts)
        motor.velocity = cal.velocity(fb.rpm)
        motor.effort = cal.effort(fb.current)
        motor.feedback, motor.feedback_time = fb, now
        motor.stamps.append(now)
        while motor.stamps and motor.stamps[0] < now - 1.0:
            motor.stamps.popleft()
        self._update_temperature(motor, fb.temperature)
        return motor.cfg.name

    def _update_temperature(self, motor: _Motor, temperature: float) -> None:
        c = self.config
        if temperature > c.max_temperature:
            motor.over_temperature = True
        elif temperature < c.max_temperature - c.temperature_hysteresis:
            motor.over_temperature = False

    def command(self, names: Sequence[str], efforts: Sequence[float], now: float) -> str | None:
        """Store a command (N*m per name); all entries are applied or none.

        Returns None if accepted, else the reason for the rejection (for a warning: at
        most a few hundred characters whatever the message held); counted per kind in
        :attr:`rejections`."""
        rejected = self._check_command(names, efforts)
        if rejected is not None:
            kind, reason = rejected
            self.rejections[kind] += 1
            return reason
        limit = self.config.effort_limit
        for name, effort in zip(names, efforts):
            motor = self.motors[name]
            motor.command = max(-limit, min(limit, float(effort)))
            motor.command_time = now
        return None

    def _check_command(self, names: Sequence[str],
                       efforts: Sequence[float]) -> tuple[str, str] | None:
        """(kind, reason) of the first problem, or None."""
        if len(names) != len(efforts) or not names:
            return 'shape', (f'need one effort per name, got {len(names)} names, '
                             f'{len(efforts)} efforts')
        if len(set(names)) != len(names):
            seen: set[str] = set()
            duplicate = next(n for n in names if n in seen or seen.add(n))
            return 'duplicate', f'duplicate name {short_repr(duplicate)}'
        if self.bus_faults:
            return 'bus_fault', 'bus fault: commands are discarded until the bus has recovered'
        if self.is_shutdown:
            return 'shutdown', 'driver is shutting down'
        limit = self.config.effort_limit
        for name, effort in zip(names, efforts):
            if name not in self.motors:
                return 'unknown_name', (f'unknown motor name {short_repr(name)}; '
                                        f'known: {sorted(self.motors)}')
            if not math.isfinite(effort):
                return 'not_finite', f'{name}: effort {effort} is not finite'
            if abs(effort) > limit and not self.config.clamp_commands:
                return 'beyond_limit', (f'{name}: effort {effort:.4g} N*m beyond '
                                        f'effort_limit_nm = {limit:g}')
        return None

    def set_enabled(self, enabled: bool) -> None:
        """Disable zeroes at once; enable starts from zero (old commands are discarded)."""
        for motor in self.motors.values():
            motor.command, motor.command_time = None, -math.inf
            if enabled:
                motor.uncertain = False   # the operator has acknowledged
        self.enabled = enabled and not self.is_shutdown

    def set_zero(self, *names: str) -> dict[str, float]:
        """Make each named motor's (default: every motor's) present rotor angle its joint
        zero and clear ``position_uncertain`` (homing: the position is re-established).
        All or none: ValueError (nothing changed) if a name is unknown or a motor has had
        no feedback. Returns name -> new zero offset (rad of multi-turn rotor angle)."""
        names = names or tuple(self.motors)
        for name in names:
            if name not in self.motors:
                raise ValueError(f'unknown motor name {short_repr(name)}; '
                                 f'known: {sorted(self.motors)}')
            if self.motors[name].unwrapper.counts is None:
                raise ValueError(f'{name}: no feedback yet, the rotor angle is unknown')
        return {name: self._set_zero(self.motors[name]) for name in names}

    @staticmethod
    def _set_zero(motor: _Motor) -> float:
        counts = motor.unwrapper.counts
        offset = counts * 2 * math.pi / gm6020.COUNTS_PER_TURN
        cal = dataclasses.replace(motor.cfg.calibration, zero_offset=offset)
        motor.cfg = dataclasses.replace(motor.cfg, calibration=cal)
        motor.unwrapper.center = counts      # a restarted unwrap starts near the new zero
        motor.position = cal.position(counts)
        motor.uncertain = False
        return offset

    def bus_fault(self, reason: str) -> None:
        if not self.bus_faults:
            for motor in self.motors.values():
                motor.command, motor.command_time = None, -math.inf
        self.bus_faults.add(reason)

    def bus_recovered(self, reason: str) -> None:
        self.bus_faults.discard(reason)

    def shutdown(self) -> None:
        """From now on every output is zero."""
        self.is_shutdown = True
        self.enabled = False
        for motor in self.motors.values():
            motor.command = None

    # --- outputs -------------------------------------------------------------------
    def reasons(self, motor: _Motor, now: float) -> tuple[str, ...]:
        c = self.config
        reasons = []
        if self.is_shutdown:
            reasons.append('shutdown')
        elif not self.enabled:
            reasons.append('disabled')
        if motor.feedback is None:
            reasons.append('no_feedback')
        elif now - motor.feedback_time > c.feedback_timeout:
            reasons.append('feedback_timeout')
        if motor.over_temperature:
            reasons.append('over_temperature')
        if self.bus_faults:
            reasons.append('bus_fault')
        if self.enabled and (motor.command is None or now - motor.command_time > c.command_timeout):
            reasons.append('command_timeout')
        if motor.uncertain:
            reasons.append('position_uncertain')
        return tuple(reasons)

    def output_raw(self, motor: _Motor, now: float) -> int:
        if _ZEROING.intersection(self.reasons(motor, now)) or motor.command is None:
            return 0
        c = self.config
        amps = motor.cfg.calibration.current_for(motor.command)
        if c.mode is Mode.CURRENT:
            return gm6020.clamp_raw(gm6020.amps_to_raw(amps), gm6020.CURRENT_FULL_SCALE)
        # Voltage mode: V = R i + Ke omega gives the commanded torque at the present speed.
        # Bounding i to the continuous rating bounds |V - Ke omega| <= R I_cont: the steady
        # (at stall: V / R) current cannot exceed the rating whatever the command.
        amps = max(-CONTINUOUS_CURRENT, min(CONTINUOUS_CURRENT, amps))
        omega = gm6020.Calibration().velocity(motor.feedback.rpm)   # rotor frame, rad/s
        volts = c.winding_resistance * amps + c.back_emf_constant * omega
        return gm6020.clamp_raw(volts / c.supply_voltage * c.voltage_full_scale_raw,
                                c.voltage_limit_raw)

    def frames(self, now: float) -> list[tuple[int, bytes]]:
        """Command frames for every used command ID, computed from the state at ``now``."""
        raw = {m.cfg.motor_id: self.output_raw(m, now) for m in self.motors.values()}
        return gm6020.encode_commands(self.config.mode, raw)

    def zero_frames(self) -> list[tuple[int, bytes]]:
        return gm6020.encode_commands(self.config.mode,
                                      {m.cfg.motor_id: 0 for m in self.motors.values()})

    def status(self, now: float) -> list[MotorStatus]:
        out = []
        for motor in self.motors.values():
            reasons = self.reasons(motor, now)
            fb = motor.feedback
            out.append(MotorStatus(
                name=motor.cfg.name, motor_id=motor.cfg.motor_id,
                level=max((REASONS[r] for r in reasons), default=OK), reasons=reasons,
                output_raw=self.output_raw(motor, now), command=motor.command,
                command_age=now - motor.command_time, feedback_age=now - motor.feedback_time,
                # bisection, not a pass over the ~1000 stamps: status() runs under the
                # lock the CAN thread's every frame needs (the controller's watchdog, 100 Hz)
                feedback_rate=float(len(motor.stamps)
                                    - bisect.bisect_right(motor.stamps, now - 1.0)),
                temperature=None if fb is None else float(fb.temperature),
                position=motor.position, velocity=motor.velocity, effort=motor.effort,
                turn_gaps=motor.turn_gaps, invalid_frames=motor.invalid))
        return out


class BusCheck:
    """Judges what was heard on the bus before the driver takes it (pure: frames in, one
    line out). A problem: another controller sending a GM6020 command frame (0x1FE/0x1FF/
    0x2FE/0x2FF; one listed in ``reserved_can_ids`` is accepted unless it carries a slot
    of one of our motors, in either mode), or a motor answering on a feedback ID
    (0x205-0x20B) that is neither configured nor reserved."""

    COMMAND_IDS = (0x1FE, 0x1FF, 0x2FE, 0x2FF)

    def __init__(self, config: DriverConfig) -> None:
        ids = [m.motor_id for m in config.motors]
        self.motor_ids = ids
        self.ours = {gm6020.feedback_id(m) for m in ids}
        self.reserved = set(config.reserved_can_ids)
        self.our_slots = {gm6020.command_id(mode, m) for mode in Mode for m in ids}
        self.commands: collections.Counter[int] = collections.Counter()
        self.motors: collections.Counter[int] = collections.Counter()

    def feed(self, can_id: int, is_extended: bool = False) -> None:
        if is_extended:
            return
        if can_id in self.COMMAND_IDS and (can_id in self.our_slots
                                           or can_id not in self.reserved):
            self.commands[can_id] += 1
        elif gm6020.feedback_id(1) <= can_id <= gm6020.feedback_id(7) and \
                can_id not in self.ours and can_id not in self.reserved:
            self.motors[can_id] += 1

    def problem(self, window: float) -> str | None:
        """One line for the first problem heard in ``window`` seconds, or None."""
        if self.commands:
            heard = ', '.join(f'0x{i:03X} ({n} frames)' for i, n in sorted(self.commands.items()))
            return (f'channel: another controller is sending GM6020 commands here: {heard} '
                    f'in {window:g} s; stop it (two controllers fight over the motors)')
        if self.motors:
            heard = ', '.join(f'0x{i:03X} (motor id {i - gm6020.FEEDBACK_BASE})'
                              for i in sorted(self.motors))
            return (f'motor.ids: a motor answers on {heard} but motor.ids = {self.motor_ids}; '
                    f'add it to motor.ids, or its CAN ids to reserved_can_ids if it is '
                    f'another device')
        return None


@dataclasses.dataclass(frozen=True)
class JointSample:
    stamp: float                  # wall-clock time (s) the latest frame arrived
    names: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class Driver:
    """:class:`DriverCore` on a CAN bus: the receive thread applies feedback, ticks the
    safety rules at ``output_rate`` and refreshes the command frames; commands are sent
    at once. One lock covers computing AND sending a frame, so a frame computed earlier
    can never be sent after one computed later.

    ``on_feedback(name, arrival)`` runs after each feedback frame is applied (arrival: when
    the frame entered the receive queue, monotonic s: :meth:`CanBus.arrival`), except for frames
    that queued more than ``LOOP_WINDOW`` behind the newest one read (:class:`CanBus`
    batches): those count for the turn count and the timeouts only, so after a stall the
    loop resumes on the present instead of replaying the past frame by frame.
    ``on_tick(now)`` runs in the same thread after each refresh of the command frames
    (every ``1 / output_rate`` s, also when no frame comes: a loop's watchdog).

    Bus faults (the order matters because the kernel queue cannot be recalled, and on
    recovery it delivers what it holds, oldest first): on bus-off or TX error-passive
    (our frames stall; the queue is filling) zero frames are submitted at once, so they
    queue right behind whatever was queued before the driver knew; a failed send stops
    the batch (no frame computed before the failure is submitted after it) and zeros are
    tried instead; on recovery zeros are submitted at once, behind the delivered old
    frames; new commands are accepted only once zeros on every command ID were queued."""

    RECOVERY_HOLD = 0.02   # s of feedback after an error frame that prove recovery
    # s of queued frames the loop still runs on, one by one, behind the newest: a few
    # GM6020 periods, which an update (a fraction of a ms) catches up at once.
    LOOP_WINDOW = 0.004
    BUS_CHECK_WINDOW = 0.1   # s of listening before the driver takes the bus
    ERROR_FAULTS = {'bus_off', 'tx_passive'}   # set by error frames

    def __init__(self, config: DriverConfig, bus: can.BusABC, output_rate: float = 500.0,
                 on_feedback: Callable[[str, float], None] | None = None,
                 priority: int = 0, on_tick: Callable[[float], None] | None = None) -> None:
        self.core = DriverCore(config)
        self.lock = threading.Lock()
        self.on_feedback = on_feedback
        self.on_tick = on_tick
        self._last_error_time = -math.inf
        self._stamp = 0.0
        self.zero_frames_sent: list[int] = []
        # A gap in our own thread longer than half the shortest timeout (and than a few
        # ticks) is a stall of the driver, not silence of the motor or of the controller.
        self._stall_after = max(0.5 * min(config.command_timeout, config.feedback_timeout),
                                5.0 / output_rate)
        self.stalls = 0
        self.history_frames = 0   # applied, but queued too far behind to run the loop on
        self.canbus = CanBus(bus, on_frame=self._on_frame, on_error=self._on_error,
                             on_tick=self._tick, tick_period=1.0 / output_rate,
                             priority=priority)

    def start(self, check_window: float = BUS_CHECK_WINDOW) -> None:
        """Check the bus (:class:`BusCheck`, ``check_window`` s, 0 = skip), then start.
        ConfigError (one line, no frame sent) if someone else is on our IDs."""
        if check_window > 0:
            check = BusCheck(self.core.config)
            self.canbus.listen(check_window,
                               lambda msg: check.feed(msg.arbitration_id, msg.is_extended_id))
            problem = check.problem(check_window)
            if problem is not None:
                raise ConfigError(problem)
        self.canbus.start()

    def _on_frame(self, msg: can.Message, now: float) -> None:
        with self.lock:
            self._awake_locked(now)
            name = self.core.feedback(msg.arbitration_id, msg.data, msg.is_extended_id, now,
                                      msg.timestamp or None)
            if name is None:
                return
            self._stamp = msg.timestamp or time.time()
            held = self.ERROR_FAULTS & self.core.bus_faults
            if held and now - self._last_error_time > self.RECOVERY_HOLD:
                self._recovered_locked(*held)
        if self._history(msg):
            self.history_frames += 1
        elif self.on_feedback is not None:
            self.on_feedback(name, self.canbus.arrival(msg, now))

    def _history(self, msg: can.Message) -> bool:
        """Queued more than LOOP_WINDOW (bus time) behind a frame already read."""
        return bool(msg.timestamp) and \
            self.canbus.newest_stamp - msg.timestamp > self.LOOP_WINDOW

    def _on_error(self, err: ErrorFrame, now: float) -> None:
        with self.lock:
            self._last_error_time = now
            if err.bus_off or err.tx_passive:
                self.core.bus_fault('bus_off' if err.bus_off else 'tx_passive')
                self._send_zeros_locked()
            elif err.restarted or err.active:
                self._recovered_locked(*self.ERROR_FAULTS)

    def _recovered_locked(self, *reasons: str) -> None:
        for reason in reasons:
            self.core.bus_recovered(reason)
        # Old frames the kernel held are being delivered now: zeros go right behind them.
        self._send_locked(self.core.frames(time.monotonic()))

    def _tick(self, now: float) -> None:
        with self.lock:
            self._awake_locked(now)
            self._send_locked(self.core.frames(now))
        if self.on_tick is not None:
            self.on_tick(now)

    def _awake_locked(self, now: float) -> None:
        if self.core.awake(now, self._stall_after) > 0:
            self.stalls += 1

    def _send_locked(self, frames: list[tuple[int, bytes]]) -> None:
        for can_id, data in frames:
            if self.canbus.send(can_id, data) is not SendResult.OK:
                # Dropped, never retried: the rest of this batch was computed before the
                # failure, so it is replaced by zeros (the next tick computes fresh frames).
                self.core.bus_fault('tx_failed')
                self._send_zeros_locked()
                return
        if frames:
            # every command ID took a frame computed after any earlier failure
            self.core.bus_recovered('tx_failed')

    def _send_zeros_locked(self) -> None:
        for can_id, data in self.core.zero_frames():
            self.canbus.send(can_id, data)

    def command(self, names: Sequence[str], efforts: Sequence[float]) -> str | None:
        """Store and send at once; returns the rejection reason or None."""
        with self.lock:
            now = time.monotonic()
            reason = self.core.command(names, efforts, now)
            if reason is None:
                self._send_locked(self.core.frames(now))
            return reason

    def set_enabled(self, enabled: bool) -> bool:
        """Enable or disable the output; False (nothing changed) once shut down."""
        with self.lock:
            if self.core.is_shutdown:
                return False
            self.core.set_enabled(enabled)
            self._send_locked(self.core.frames(time.monotonic()))
        return True

    def set_zero(self, *names: str) -> dict[str, float]:
        """:meth:`DriverCore.set_zero` under the lock."""
        with self.lock:
            return self.core.set_zero(*names)

    def status(self) -> list[MotorStatus]:
        with self.lock:
            return self.core.status(time.monotonic())

    def state(self) -> dict:
        """What motor/state says: enabled, level, per motor the reasons and, typed for
        the controller, whether it is ``commandable``, its ``position_valid`` and
        ``turn_gaps`` (the gaps so far across which the turn count was guessed)."""
        statuses = self.status()
        enabled = self.core.enabled
        return {
            'enabled': enabled,
            'active': all(s.active for s in statuses),
            'level': LEVEL_NAMES[max(s.level for s in statuses)],
            'motors': {s.name: {
                'level': LEVEL_NAMES[s.level], 'active': s.active, 'reasons': list(s.reasons),
                'commandable': enabled and s.level != ERROR,
                'position_valid': 'position_uncertain' not in s.reasons,
                'turn_gaps': s.turn_gaps}
                for s in statuses}}

    def diagnostics(self) -> tuple[list[MotorStatus], dict[str, object], bool]:
        """For ``/diagnostics``: each motor's status, the bus's values (its counters,
        rejections by kind and in all, invalid frames, faults, stalls, how the CAN thread
        runs) and whether the output is enabled."""
        statuses = self.status()
        faults = sorted(self.core.bus_faults)
        rejections = dict(self.core.rejections)
        values = dict(vars(self.canbus.stats), rejected_commands=sum(rejections.values()),
                      **{f'rejected_{k}': n for k, n in rejections.items()},
                      invalid_frames=self.core.invalid_frames, bus_faults=','.join(faults),
                      driver_stalls=self.stalls,
                      can_thread=scheduling(self.canbus.priority, self.canbus.priority_error),
                      history_frames=self.history_frames)
        return statuses, values, self.core.enabled

    @property
    def priority_error(self) -> str | None:
        """Why the CAN thread runs at normal priority although asked otherwise, or None."""
        return self.canbus.priority_error

    @property
    def command_ids(self) -> list[int]:
        return list(self.core.command_ids)

    def close(self) -> None:
        """Stop the receive thread and release the bus (after :meth:`shutdown`)."""
        self.canbus.close()

    def sample(self) -> JointSample:
        with self.lock:
            motors = list(self.core.motors.values())
            return JointSample(self._stamp, tuple(m.cfg.name for m in motors),
                               tuple(m.position for m in motors),
                               tuple(m.velocity for m in motors),
                               tuple(m.effort for m in motors))

    def shutdown(self, attempts: int = 20) -> list[int]:
        """Zero output for good: stop the thread, then zero frames on every used command
        ID (retried on a full queue: a zero can never be stale). Returns the IDs sent."""
        with self.lock:
            self.core.shutdown()
        self.canbus.stop()
        sent = []
        for can_id, data in self.core.zero_frames():
            for _ in range(attempts):
                if self.canbus.send(can_id, data) is SendResult.OK:
                    sent.append(can_id)
                    break
                time.sleep(0.005)
        self.zero_frames_sent = sent
        return sent
