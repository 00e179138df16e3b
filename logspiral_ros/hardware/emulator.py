"""An emulated GM6020 on a python-can ``virtual`` bus, with fault injection for tests.

The emulator owns the electrical side: the motor's current loop (a first-order lag with
``current_time_constant``), limited by the supply voltage through back-EMF (so the
no-load speed of 320 rpm at 24 V emerges), voltage mode i = (V - Ke w)/R, torque
Kt i, and a one-node thermal model. The mechanics are the load's: any object with
``step(dt, motor_torque) -> state`` where ``state.motor_angle`` (rad) and
``state.motor_velocity`` (rad/s) describe the rotor (the gripper plant, or
:class:`RotorLoad`). It answers every ``period`` with one feedback frame per motor.

:class:`FaultyBus` is the driver's end of the bus. It behaves like a SocketCAN socket:
kernel filters (error frames bypass them) and the kernel transmit queue (``txqueuelen``
frames): it fills while the bus is off or transmissions stall (no ACK: the controller
turns error-passive), is delivered, old frames first, when the bus recovers, and raises
ENOBUFS when full. What the motor received, in order, is in ``FaultyBus.delivered``.

Time. The emulated world has its own clock, ``epoch + time`` (wall-clock seconds; the
epoch is fixed when the real-time thread starts), and every frame is stamped with it, as a
CAN interface stamps a frame off the bus. On a loaded machine the thread can be starved
for tens of ms; a motor never is. So a late thread neither bursts (the plant would run tens
of ms on one stale command, sent in a heap) nor jumps its clock (the driver would see a
gap in which the rotor could have turned: ``position_uncertain``): it catches up by
steps of at most ``CATCH_UP`` periods while it has the time to (the world runs fast for a
while, every stamp step at most that long); an overloaded thread steps one period at a
time, and a lag beyond ``MAX_LAG`` s is lost: the world's clock jumps by it, so the
stamps never fall further behind the wall clock than that (ROS consumers compare them
with their own clock), and only a stall longer than ``MAX_LAG`` leaves a gap, that much
shorter (``slipped`` counts the seconds lost). The lag is taken when the thread wakes: a
wake-up one to two periods late lengthens the next step although the world was on time;
that step's frame goes out late (its tick is due already) and the world, now ahead of its
grid, ends the step after on the next tick again, so no frame goes out before its
stamp's time.

In real time a step runs between two ticks: at a tick the thread sends the frames of the
step that ends there (stamped with that time, sent at it), takes the commands received so
far and starts the next step with them; a load computed elsewhere (the plant's process:
``start_step`` / ``finish_step``) computes it while the thread waits for the next tick. So
a command answering the frame of tick k drives the motor from tick k + 1 (a real motor
takes it on arrival, within that period); ``advance()`` steps and sends at once.

When command frames stop, the emulated motor keeps its last command forever. No motor-side
command timeout is documented for the GM6020 and public drivers agree it keeps the last
command, so this is the conservative case: only the driver (and a power cut) can zero it.
``MotorState.command_time`` says since when a motor has held its command.
"""
from __future__ import annotations

import collections
import dataclasses
import errno
import math
import random
import threading
import time
from collections.abc import Mapping
from typing import Protocol

import can

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.realtime import exact_timers, fifo
from logspiral_ros.hardware.bus import (
    CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_RESTARTED,
    command_filters, kernel_match)
from logspiral_ros.model.motor import GM6020, MotorSpec


class Load(Protocol):
    def step(self, dt: float, motor_torque: float): ...


class PipelinedLoad(Protocol):
    """How the emulator steps every load: the step starts, and its state is collected when
    the next step is due. A load computed elsewhere (the plant's process) has it itself, so
    its computing overlaps the wait; one stepped in this thread gets it from _InThread."""

    def start_step(self, dt: float, motor_torque: float) -> None: ...

    def finish_step(self): ...


def _clocks() -> tuple[float, float]:
    """(monotonic, wall clock) of one instant: read again if the thread was held up between
    the two readings (a preemption there would skew every stamp against the schedule)."""
    while True:
        before, wall, after = time.monotonic(), time.time(), time.monotonic()
        if after - before < 50e-6:
            return 0.5 * (before + after), wall


class _InThread:
    """A load stepped in the emulator's thread behind the pipelined interface: the step is
    computed when it starts and handed out when it is collected."""

    def __init__(self, load: Load) -> None:
        self.load, self._next = load, None

    def start_step(self, dt: float, motor_torque: float) -> None:
        self._next = self.load.step(dt, motor_torque)

    def finish_step(self):
        return self._next


def _pipelined(load: Load) -> PipelinedLoad:
    return load if hasattr(load, 'start_step') else _InThread(load)


@dataclasses.dataclass(frozen=True)
class RotorState:
    time: float
    motor_angle: float
    motor_velocity: float


class RotorLoad:
    """The bare rotor: inertia, viscous and Coulomb friction (semi-implicit Euler, with
    sticking: at rest, a torque below the Coulomb friction does not move it).

    J dw/dt = tau - b w - tau_c sign(w). Unpowered from w0 it coasts to rest in
    t = (J / b) ln(1 + b w0 / tau_c). The defaults are estimates (no datasheet figure):
    a GM6020 spun by hand stops in well under a second, and with J = 2e-4 kg m^2,
    b = 2e-4 N m s/rad (iron losses) and tau_c = 6 mN m (bearings, cogging) a flick to
    2 rev/s stops in 0.35 s, 320 rpm in 0.75 s, while the no-load speed stays 320 rpm
    at 24 V (the friction takes 0.3 % of the stall torque). Measure on the real motor
    with a coast-down from a known speed and fit both terms.
    """

    def __init__(self, inertia: float = GM6020.rotor_inertia, damping: float = 2e-4,
                 coulomb: float = 6e-3) -> None:
        self.inertia, self.damping, self.coulomb = inertia, damping, coulomb
        self.state = RotorState(0.0, 0.0, 0.0)

    def step(self, dt: float, motor_torque: float) -> RotorState:
        s = self.state
        momentum = s.motor_velocity * self.inertia + dt * motor_torque   # without friction
        friction_impulse = dt * self.coulomb
        if abs(momentum) <= friction_impulse:
            velocity = 0.0          # Coulomb friction can stop the rotor, never reverse it
        else:
            velocity = (momentum - math.copysign(friction_impulse, momentum)) / \
                (self.inertia + dt * self.damping)
        self.state = RotorState(s.time + dt, s.motor_angle + dt * velocity, velocity)
        return self.state


@dataclasses.dataclass
class FaultInjector:
    """Test-only faults, switched at any time from any thread."""

    drop_feedback: bool = False          # the motors stop answering
    corrupt_feedback: bool = False       # answers are replaced by malformed frames
    enobufs: bool = False                # every driver send fails with ENOBUFS
    temperature: float | None = None     # reported temperature override, deg C
    bus_off: bool = False                # use set_bus_off(): it flushes the driver queue
    stall_tx: bool = False               # use set_stall_tx(): no ACK, frames stay queued

    def __post_init__(self) -> None:
        self._buses: list[FaultyBus] = []

    @property
    def tx_blocked(self) -> bool:
        return self.bus_off or self.stall_tx

    def set_bus_off(self, off: bool) -> None:
        self.bus_off = off
        self._flush_if_unblocked()

    def set_stall_tx(self, stalled: bool) -> None:
        self.stall_tx = stalled
        self._flush_if_unblocked()

    def _flush_if_unblocked(self) -> None:
        if not self.tx_blocked:
            for bus in self._buses:
                bus.flush_tx_queue()


class FaultyBus(can.BusABC):
    """A virtual-bus endpoint that behaves like a SocketCAN socket (see module doc)."""

    def __init__(self, channel: str, faults: FaultInjector, can_filters=None,
                 tx_queue_len: int = 10, **kwargs) -> None:
        self.inner = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
        self.faults = faults
        self.tx_queue: list[can.Message] = []
        self.tx_queue_len = tx_queue_len
        self.delivered: collections.deque[tuple[int, bytes]] = collections.deque(maxlen=1000)
        self._lock = threading.Lock()
        faults._buses.append(self)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.channel_info = f'faulty virtual {channel}'

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        with self._lock:
            if self.faults.enobufs or (self.faults.tx_blocked
                                       and len(self.tx_queue) >= self.tx_queue_len):
                raise can.CanOperationError('Failed to transmit: No buffer space available',
                                            errno.ENOBUFS)
            if self.faults.tx_blocked:
                self.tx_queue.append(msg)
                return
            self._deliver(msg)

    def flush_tx_queue(self) -> None:
        with self._lock:
            pending, self.tx_queue = self.tx_queue, []
            for msg in pending:
                self._deliver(msg)

    def _deliver(self, msg: can.Message) -> None:
        self.delivered.append((msg.arbitration_id, bytes(msg.data)))
        self.inner.send(msg)

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            msg = self.inner.recv(timeout=remaining)
            if msg is None:
                return None, True
            if msg.is_error_frame or kernel_match(self._filters, msg):
                return msg, True
            if deadline is not None and time.monotonic() >= deadline:
                return None, True

    def shutdown(self) -> None:
        if self in self.faults._buses:
            self.faults._buses.remove(self)
        self.inner.shutdown()
        super().shutdown()


@dataclasses.dataclass
class MotorState:
    """One emulated motor, rotor frame."""

    motor_id: int
    load: PipelinedLoad            # an in-thread one behind _InThread
    encoder_offset: int = 0        # counts added to the encoder reading
    angle: float = 0.0             # rad
    velocity: float = 0.0          # rad/s
    current: float = 0.0           # A
    temperature: float = GM6020.ambient_temperature
    mode: gm6020.Mode | None = None
    command_raw: int = 0
    commands: int = 0              # command frames applied
    command_time: float = 0.0      # emulator time of the last one: held since then
    last_load_state: object = None
    state_stamp: float = 0.0       # the emulator's clock (s) at last_load_state


CATCH_UP = 1.25      # longest step, in periods, while the world catches up with the wall
MAX_LAG = 0.05       # s the world may lag the wall clock before the rest is lost
_ON_TIME = 1e-9      # s: on its tick, but for the round-off of the summed steps


@dataclasses.dataclass(frozen=True)
class WorldClock:
    """The emulated world's time keeping at one instant (a snapshot under the lock)."""

    wall: float          # s, the wall clock (time.time()) at the snapshot
    time: float          # s of world time stepped so far
    clock: float         # s, the world's clock: what the frames are stamped with
    slipped: float       # s of lag lost so far (the stamps jumped)
    overruns: int        # steps begun more than a period late, so far


@dataclasses.dataclass(frozen=True)
class RealTime:
    """How the world kept time between two snapshots."""

    factor: float        # world time stepped per wall-clock second (1: real time)
    lag: float           # s the stamps are behind the wall clock at the later snapshot
    slipped: float       # s of lag lost in between
    overruns: int        # steps begun more than a period late, in between


def real_time(before: WorldClock, after: WorldClock) -> RealTime:
    """The window between two snapshots; a factor of 1 for an empty window."""
    span = after.wall - before.wall
    return RealTime(factor=(after.time - before.time) / span if span > 0.0 else 1.0,
                    lag=after.wall - after.clock, slipped=after.slipped - before.slipped,
                    overruns=after.overruns - before.overruns)


def catch_up(behind: float, period: float, headroom: bool = True,
             ahead: float = 0.0) -> tuple[float, float]:
    """(the next step, s; the lag to drop, s) for a world ``behind`` the wall clock (s,
    measured when a step is due, so one period on time): one period up to two periods
    behind (the schedule's own jitter); beyond, up to ``CATCH_UP`` periods, but only with
    ``headroom`` (the thread waited before this step: a longer step costs more plant
    substeps, which an overloaded thread cannot afford); what exceeds ``MAX_LAG`` dropped.
    A world ``ahead`` of the tick it was due at (s; a step lengthened for a wake-up that
    was late though the world was on time) ends its next step at the next tick: shorter,
    by at most ``CATCH_UP - 1`` periods."""
    if ahead > _ON_TIME:
        return max(period - ahead, (2.0 - CATCH_UP) * period), 0.0
    drop = max(0.0, behind - MAX_LAG)
    if not headroom:
        return period, drop
    late = behind - drop - 2.0 * period
    return period + min(max(late, 0.0), (CATCH_UP - 1.0) * period), drop


class GM6020Emulator:
    """Motors ``loads`` (motor id -> load) on ``bus``; ``advance(n)`` steps n periods
    deterministically, ``start()`` runs it in a thread paced to real time."""

    def __init__(self, bus: can.BusABC, loads: Mapping[int, Load], spec: MotorSpec = GM6020,
                 faults: FaultInjector | None = None, period: float = 1e-3,
                 voltage_full_scale_raw: int = gm6020.VOLTAGE_LIMIT_DEFAULT,
                 current_time_constant: float = 3e-4,
                 encoder_offsets: Mapping[int, int] | None = None, seed: int = 0,
                 priority: int = 0, priority_name: str = 'priority') -> None:
        gm6020.check_motor_ids(list(loads), gm6020.Mode.CURRENT)
        self.bus, self.spec, self.period = bus, spec, period
        self.faults = faults or FaultInjector()
        self.voltage_full_scale_raw = voltage_full_scale_raw
        self.alpha = 1.0 - math.exp(-period / current_time_constant)
        offsets = encoder_offsets or {}
        self.motors = {m: MotorState(m, _pipelined(load), offsets.get(m, 0))
                       for m, load in loads.items()}
        for m, load in loads.items():   # start where the load is (the plant may not be at 0)
            state = getattr(load, 'state', None)
            if state is not None:
                self.motors[m].angle, self.motors[m].velocity = \
                    state.motor_angle, state.motor_velocity
        self.time = 0.0
        self._pending: float | None = None   # the step (s) started and not yet collected
        self.epoch: float | None = None   # wall clock at time 0; None: stamps are time.time()
        self.feedback_sent = 0
        self.overruns = 0                 # steps begun more than a period late
        self.slipped = 0.0                # s of lag dropped: the world's clock behind the wall
        self._bus_off_reported = False
        self._stall_reported = False
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.native_id: int | None = None
        self.timer_slack_ns: int | None = None   # the real-time thread's (exact_timers)
        self.priority = priority    # SCHED_FIFO of the real-time thread: the motor keeps
        self.priority_error: str | None = None   # its 1 kHz on a busy machine, as hardware
        self.priority_name = priority_name       # the caller's name for it, in that line

    # --- stepping ------------------------------------------------------------------
    def advance(self, n: int = 1) -> None:
        for _ in range(n):
            with self._lock:
                self._step(self.period)

    def clock(self) -> float:
        """The world's time (s, wall-clock epoch): what the frames are stamped with."""
        return time.time() if self.epoch is None else self.epoch + self.time

    def world_clock(self) -> WorldClock:
        """Its time keeping now, consistent (the thread changes it under the lock)."""
        with self._lock:
            return WorldClock(wall=time.time(), time=self.time, clock=self.clock(),
                              slipped=self.slipped, overruns=self.overruns)

    def _step(self, dt: float) -> None:
        self._begin(dt)
        self._finish()

    def _begin(self, dt: float) -> None:
        """Take the commands received so far and start the step of ``dt`` (s) with them."""
        self._finish()                      # one step in flight at a time (a load's protocol)
        self._read_commands()
        for motor in self.motors.values():
            self._drive_motor(motor, dt)
        self._pending = dt

    def _finish(self) -> None:
        """Complete the started step (if any): the world at its end, every motor's frame."""
        if self._pending is None:
            return
        self._collect()
        self._report_bus_state()
        if not self.faults.bus_off and not self.faults.drop_feedback:
            for motor in self.motors.values():
                self._send(*self._feedback_frame(motor))

    def _collect(self) -> None:
        dt, self._pending = self._pending, None    # a load that raises ends the step too
        for m in self.motors.values():
            state = m.load.finish_step()
            m.last_load_state = state
            m.angle, m.velocity = float(state.motor_angle), float(state.motor_velocity)
        self.time += dt
        stamp = self.clock()
        for motor in self.motors.values():
            motor.state_stamp = stamp

    def _read_commands(self) -> None:
        while (msg := self.bus.recv(timeout=0)) is not None:
            if msg.is_error_frame or self.faults.bus_off:
                continue
            decoded = gm6020.decode_command(msg.arbitration_id, msg.data)
            if decoded is None:
                continue
            mode, values = decoded
            for motor_id, raw in values.items():
                if motor_id in self.motors:
                    motor = self.motors[motor_id]
                    motor.mode, motor.command_raw = mode, raw
                    motor.commands += 1
                    motor.command_time = self.time

    def _drive_motor(self, m: MotorState, dt: float) -> None:
        s = self.spec
        back_emf = s.back_emf_constant * m.velocity
        if m.mode is gm6020.Mode.VOLTAGE:
            volts = m.command_raw / self.voltage_full_scale_raw * s.rated_voltage
            target = (volts - back_emf) / s.winding_resistance
            target = max(-s.max_current, min(s.max_current, target))
        else:
            # the current loop can only drive what the supply allows past the back-EMF
            reference = gm6020.raw_to_amps(m.command_raw) if m.mode else 0.0
            high = (s.rated_voltage - back_emf) / s.winding_resistance
            low = (-s.rated_voltage - back_emf) / s.winding_resistance
            target = max(low, min(high, reference))
        m.current += (target - m.current) * self.alpha
        m.load.start_step(dt, s.torque_constant * m.current)
        heating = m.current ** 2 * s.winding_resistance
        cooling = (m.temperature - s.ambient_temperature) / s.thermal_resistance
        m.temperature += dt * (heating - cooling) / s.thermal_capacitance

    def _feedback_frame(self, m: MotorState) -> tuple[int, bytes]:
        temperature = self.faults.temperature if self.faults.temperature is not None \
            else m.temperature
        fb = gm6020.Feedback(
            motor_id=m.motor_id,
            angle=(round(m.angle * gm6020.COUNTS_PER_TURN / (2 * math.pi)) + m.encoder_offset)
            % gm6020.COUNTS_PER_TURN,
            rpm=round(m.velocity * 60 / (2 * math.pi)),
            current=round(gm6020.amps_to_raw(m.current)),
            temperature=round(temperature))
        can_id, data = gm6020.encode_feedback(fb)
        if self.faults.corrupt_feedback:
            return self._corrupt(can_id, data)
        return can_id, data

    def _corrupt(self, can_id: int, data: bytes) -> tuple[int, bytes]:
        kind = self._rng.randrange(3)
        if kind == 0:
            return can_id, data[:self._rng.randrange(8)]             # wrong DLC
        if kind == 1:
            return can_id, b'\xff\xff' + data[2:]                    # angle out of range
        return self._rng.randrange(0x800), bytes(self._rng.randrange(256) for _ in range(8))

    def _report_bus_state(self) -> None:
        """Error frames as the driver's controller would raise them: bus-off and restart;
        error-passive when its transmissions stall (about 16 failed attempts), active again."""
        if self.faults.bus_off != self._bus_off_reported:
            self._bus_off_reported = self.faults.bus_off
            classes = CAN_ERR_BUSOFF if self.faults.bus_off else CAN_ERR_RESTARTED
            self._error_frame(classes, 0)
        if self.faults.stall_tx != self._stall_reported:
            self._stall_reported = self.faults.stall_tx
            self._error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE if self.faults.stall_tx
                              else CAN_ERR_CRTL_ACTIVE)

    def _error_frame(self, classes: int, ctrl: int) -> None:
        self.bus.send(can.Message(timestamp=self.clock(), arbitration_id=classes,
                                  is_error_frame=True, is_extended_id=False,
                                  data=bytes([0, ctrl]) + bytes(6)))

    def _send(self, can_id: int, data: bytes) -> None:
        self.bus.send(can.Message(timestamp=self.clock(), arbitration_id=can_id, data=data,
                                  is_extended_id=False))
        self.feedback_sent += 1

    # --- real time -----------------------------------------------------------------
    def start(self) -> None:
        """Run in real time; returns once the thread runs (under its priority, or
        :attr:`priority_error` says why not)."""
        self._stop.clear()
        started = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(started,),
                                        name='gm6020-emulator', daemon=True)
        self._thread.start()
        started.wait(timeout=2.0)

    def _run(self, started: threading.Event) -> None:
        self.native_id = threading.get_native_id()
        self.priority_error = fifo(self.priority, self.priority_name)
        self.timer_slack_ns = exact_timers()   # its ticks on time (50 us late otherwise)
        now, wall = _clocks()
        start = now - self.time                     # the monotonic clock at the world's 0
        self.epoch = wall - self.time
        started.set()
        tick = now                  # the grid on the world's clock: a frame goes out at its stamp
        with self._lock:
            self._begin(self.period)        # the first step runs during the first wait
        while True:
            # on the wall clock's 1 ms grid; a thread more than two periods late starts a
            # new grid from now rather than bursting through the missed steps (the world
            # catches up through the steps' length instead)
            tick += self.period
            now = time.monotonic()
            if tick < now - 2.0 * self.period:
                tick = now
            headroom = tick > now
            if self._stop.wait(max(0.0, tick - now)):
                with self._lock:            # every step taken has its frames
                    self._finish()
                return
            with self._lock:                # the step started a period ago is due now
                self._finish()
            # the next step ends at the next tick: on time, that is one period ahead
            behind = time.monotonic() - start - self.time + self.period
            dt, drop = catch_up(behind, self.period, headroom, start + self.time - tick)
            start += drop
            with self._lock:
                if behind > 2 * self.period:
                    self.overruns += 1
                if drop:                    # lost: the world's clock (and stamps) jump
                    self.epoch += drop
                    self.slipped += drop
                self._begin(dt)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._thread = None

    def snapshot(self, motor_id: int) -> MotorState:
        with self._lock:
            return dataclasses.replace(self.motors[motor_id])


def sim_bus_pair(channel: str, motor_ids, faults: FaultInjector | None = None,
                 ) -> tuple[FaultyBus, can.BusABC, FaultInjector]:
    """(driver end with the driver's kernel filters, emulator end, the shared faults)."""
    from logspiral_ros.hardware.bus import feedback_filters
    faults = faults or FaultInjector()
    emulator_end = can.Bus(interface='virtual', channel=channel, receive_own_messages=False,
                           can_filters=command_filters(), preserve_timestamps=True)
    driver_end = FaultyBus(channel, faults, can_filters=feedback_filters(motor_ids))
    return driver_end, emulator_end, faults
