"""The emulated GM6020, stepped deterministically with advance(); physics checked against
closed-form motor equations, faults against what a SocketCAN socket would do."""
import dataclasses
import math
import threading
import time

import can
import numpy as np
import pytest

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.emulator import (
    CATCH_UP, MAX_LAG, FaultInjector, GM6020Emulator, RotorLoad, catch_up, real_time,
    sim_bus_pair)
from logspiral_ros.hardware.gm6020 import Mode
from logspiral_ros.model.motor import GM6020

_counter = iter(range(10**6))


@pytest.fixture
def rig():
    """(emulator factory, commander/sniffer bus): the sniffer sees everything on the channel."""
    channel = f'emu-test-{next(_counter)}'
    made = []

    def build(loads, **kw):
        driver_end, emulator_end, faults = sim_bus_pair(channel, list(loads), kw.pop('faults', None))
        emu = GM6020Emulator(emulator_end, loads, faults=faults, **kw)
        made.extend([driver_end, emulator_end])
        return emu, driver_end

    sniffer = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    made.append(sniffer)
    yield build, sniffer
    for bus in made:
        bus.shutdown()


def command(bus, mode, raw):
    for can_id, data in gm6020.encode_commands(mode, raw):
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))


def drain(bus):
    out = []
    while (msg := bus.recv(timeout=0)) is not None:
        out.append(msg)
    return out


def last_feedback(bus, motor_id=1):
    frames = [gm6020.decode_feedback(m.arbitration_id, m.data) for m in drain(bus)
              if not m.is_error_frame]
    return [f for f in frames if f is not None and f.motor_id == motor_id][-1]


def test_one_feedback_frame_per_motor_per_period(rig):
    build, sniffer = rig
    emu, _ = build({1: RotorLoad(), 7: RotorLoad()}, encoder_offsets={7: 1234})
    emu.advance(10)
    frames = drain(sniffer)
    assert len(frames) == 20
    assert sorted({m.arbitration_id for m in frames}) == [0x205, 0x20B]
    fb7 = gm6020.decode_feedback(frames[-1].arbitration_id, frames[-1].data)
    assert fb7.angle == 1234 and fb7.temperature == round(GM6020.ambient_temperature)


def test_torque_constant_and_rotor_inertia(rig):
    build, sniffer = rig
    load = RotorLoad(damping=0.0, coulomb=0.0)
    emu, _ = build({1: load})
    command(sniffer, Mode.CURRENT, {1: gm6020.amps_to_raw(0.2)})
    emu.advance(20)
    fb = last_feedback(sniffer)
    # omega = Kt i t / J (the 0.3 ms current lag and 1 rpm resolution inside the margin)
    expected_rpm = 0.741 * 0.2 * 0.020 / GM6020.rotor_inertia * 30 / math.pi
    assert fb.rpm == pytest.approx(expected_rpm, rel=0.03)
    assert gm6020.raw_to_amps(fb.current) == pytest.approx(0.2, abs=0.002)


def test_speed_limit_emerges_from_the_supply(rig):
    build, sniffer = rig
    emu, _ = build({1: RotorLoad(damping=1e-5)})
    command(sniffer, Mode.CURRENT, {1: 16384})
    speeds = []
    for _ in range(30):
        emu.advance(100)
        speeds.append(last_feedback(sniffer).rpm)
    assert 310 <= speeds[-1] <= 321 and max(speeds) <= 321   # 320 rpm at 24 V


def test_voltage_mode_steady_speed_with_back_emf(rig):
    build, sniffer = rig
    b, tau_c = 2e-4, 6e-3
    emu, _ = build({1: RotorLoad(damping=b, coulomb=tau_c)})
    command(sniffer, Mode.VOLTAGE, {1: 12500})      # 12 V
    emu.advance(3000)
    ke, kt, r = GM6020.back_emf_constant, GM6020.torque_constant, GM6020.winding_resistance
    omega = (12.0 * kt - r * tau_c) / (r * b + kt * ke)   # Kt (V - Ke w)/R = b w + tau_c
    assert last_feedback(sniffer).rpm == pytest.approx(omega * 30 / math.pi, abs=1.5)


def test_unpowered_rotor_coasts_to_rest_like_a_hand_spun_gm6020():
    """Closed form J dw/dt = -b w - tau_c: rest after (J/b) ln(1 + b w0/tau_c), well under
    a second from a 2 rev/s flick; then it stays at rest."""
    load = RotorLoad()
    w0 = 4 * math.pi                                     # 2 rev/s
    load.state = dataclasses.replace(load.state, motor_velocity=w0)
    dt, t = 1e-4, 0.0
    while load.step(dt, 0.0).motor_velocity > 0.0 and t < 5.0:
        t += dt
    j, b, tau_c = GM6020.rotor_inertia, load.damping, load.coulomb
    assert t == pytest.approx(j / b * math.log(1 + b * w0 / tau_c), abs=2 * dt)
    assert t < 0.5
    angle = load.state.motor_angle
    for _ in range(100):
        assert load.step(dt, 0.0).motor_velocity == 0.0
    assert load.state.motor_angle == angle


def test_coulomb_friction_holds_below_breakaway_and_slips_above():
    load = RotorLoad()
    for _ in range(1000):
        load.step(1e-3, 0.9 * load.coulomb)
    assert load.state.motor_velocity == 0.0 and load.state.motor_angle == 0.0
    load.step(1e-3, 1.1 * load.coulomb)
    # one step: w = dt (tau - tau_c) / (J + dt b)
    expected = 1e-3 * 0.1 * load.coulomb / (load.inertia + 1e-3 * load.damping)
    assert load.state.motor_velocity == pytest.approx(expected)


def test_emulated_motor_at_zero_command_stops_instead_of_free_spinning(rig):
    """The issue: at zero current the rotor kept -26.2 rad/s forever."""
    build, sniffer = rig
    load = RotorLoad()
    load.state = dataclasses.replace(load.state, motor_velocity=-26.2)
    emu, _ = build({1: load})
    emu.advance(1000)
    assert last_feedback(sniffer).rpm == 0
    assert abs(emu.snapshot(1).velocity) == 0.0


def test_temperature_rises_with_i2r(rig):
    build, sniffer = rig
    emu, _ = build({1: RotorLoad(inertia=1e6)})     # held: stays at stall current
    command(sniffer, Mode.CURRENT, {1: gm6020.amps_to_raw(3.0)})
    emu.advance(20000)
    s = GM6020
    tau = s.thermal_resistance * s.thermal_capacitance
    rise = 9.0 * s.winding_resistance * s.thermal_resistance * (1 - math.exp(-20.0 / tau))
    assert emu.snapshot(1).temperature - s.ambient_temperature == pytest.approx(rise, rel=0.02)


def test_motor_keeps_its_last_command_when_frames_stop(rig):
    """No GM6020 command timeout is documented: the conservative model holds it forever."""
    build, sniffer = rig
    emu, _ = build({1: RotorLoad(inertia=1e6)})     # held still: no back-EMF
    command(sniffer, Mode.CURRENT, {1: gm6020.amps_to_raw(0.2)})
    emu.advance(1)
    emu.advance(2000)                                # 2 s without a command frame
    motor = emu.snapshot(1)
    assert motor.commands == 1 and motor.current == pytest.approx(0.2, abs=1e-3)
    assert emu.time - motor.command_time == pytest.approx(2.0, abs=1.5e-3)


def test_tx_stall_queues_and_reports_error_passive_then_active(rig):
    build, sniffer = rig
    emu, driver_end = build({1: RotorLoad()})
    emu.faults.set_stall_tx(True)
    emu.advance(1)
    errors = [(m.arbitration_id, m.data[1]) for m in drain(sniffer) if m.is_error_frame]
    assert errors == [(0x04, 0x20)]                  # CAN_ERR_CRTL, TX error-passive
    for value in (1, 2):
        driver_end.send(can.Message(arbitration_id=0x1FE, is_extended_id=False,
                                    data=value.to_bytes(2, 'big') + bytes(6)))
    emu.advance(1)
    assert emu.snapshot(1).command_raw == 0 and list(driver_end.delivered) == []
    emu.faults.set_stall_tx(False)
    emu.advance(1)
    assert emu.snapshot(1).command_raw == 2
    assert [d[:2] for _, d in driver_end.delivered] == [b'\x00\x01', b'\x00\x02']
    errors = [(m.arbitration_id, m.data[1]) for m in drain(sniffer) if m.is_error_frame]
    assert errors == [(0x04, 0x40)]                  # back to error-active


def test_dropped_and_corrupted_feedback(rig):
    build, sniffer = rig
    emu, _ = build({1: RotorLoad()})
    emu.faults.drop_feedback = True
    emu.advance(5)
    assert drain(sniffer) == []
    emu.faults.drop_feedback, emu.faults.corrupt_feedback = False, True
    emu.advance(50)
    frames = drain(sniffer)
    assert len(frames) == 50
    assert all(gm6020.decode_feedback(m.arbitration_id, m.data) is None
               or m.arbitration_id != 0x205 for m in frames)


def test_bus_off_queues_then_flushes_old_frames_first(rig):
    build, sniffer = rig
    emu, driver_end = build({1: RotorLoad()})
    emu.faults.set_bus_off(True)
    emu.advance(1)
    assert [m.arbitration_id for m in drain(sniffer) if m.is_error_frame] == [0x40]
    for value in range(1, 11):                       # the kernel queue: 10 frames
        driver_end.send(can.Message(arbitration_id=0x1FE, is_extended_id=False,
                                    data=value.to_bytes(2, 'big') + bytes(6)))
    with pytest.raises(can.CanOperationError) as err:
        driver_end.send(can.Message(arbitration_id=0x1FE, is_extended_id=False, data=bytes(8)))
    assert err.value.error_code == 105               # ENOBUFS
    emu.advance(3)
    assert emu.snapshot(1).command_raw == 0 and drain(sniffer) == []
    emu.faults.set_bus_off(False)
    emu.advance(1)
    assert emu.snapshot(1).command_raw == 10         # all flushed, in order
    assert [m.arbitration_id for m in drain(sniffer) if m.is_error_frame] == [0x100]


def test_enobufs_and_kernel_filters(rig):
    build, sniffer = rig
    emu, driver_end = build({1: RotorLoad()})
    emu.faults.enobufs = True
    with pytest.raises(can.CanOperationError):
        driver_end.send(can.Message(arbitration_id=0x1FE, is_extended_id=False, data=bytes(8)))
    sniffer.send(can.Message(arbitration_id=0x201, is_extended_id=False, data=bytes(8)))       # a C620: filtered
    sniffer.send(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False,
                             data=bytes(8)))
    emu.advance(1)
    got = [driver_end.recv(timeout=0) for _ in range(3)]
    assert [(m.arbitration_id, m.is_error_frame) for m in got if m] == [(0x40, True), (0x205, False)]


def test_reported_temperature_override(rig):
    build, sniffer = rig
    emu, _ = build({1: RotorLoad()}, faults=FaultInjector(temperature=95.0))
    emu.advance(1)
    assert last_feedback(sniffer).temperature == 95


class _StallingLoad(RotorLoad):
    """A rotor whose 20th step takes ``stall`` s (a plant stuck on a hard contact)."""

    def __init__(self, stall: float = 0.04) -> None:
        super().__init__()
        self.stall = stall
        self.walls: list[float] = []
        self.dts: list[float] = []

    def step(self, dt, motor_torque):
        self.walls.append(time.monotonic())
        self.dts.append(dt)
        if len(self.walls) == 20:
            time.sleep(self.stall)   # the stall under test, not synchronisation
        return super().step(dt, motor_torque)


def _run_until(emu, load, steps: int) -> None:
    emu.start()
    try:
        deadline = time.monotonic() + 10.0
        while len(load.walls) < steps and time.monotonic() < deadline:
            emu._stop.wait(0.01)
    finally:
        emu.stop()


def _stamps(sniffer) -> list[float]:
    return [msg.timestamp for msg in drain(sniffer)]


def test_a_late_thread_catches_up_without_a_burst_or_a_gap(rig):
    """After a 40 ms stall the emulator neither runs the missed steps back to back (the
    plant would advance 40 ms on one stale command) nor jumps its clock (a 40 ms gap in
    the stamps, in which the rotor could have turned): its steps are at most CATCH_UP
    periods long until the world is back with the wall clock, and the frames' stamps step
    as the world did."""
    build, sniffer = rig
    load = _StallingLoad()
    emu, _ = build({1: load})
    _run_until(emu, load, 400)
    after = load.walls[20:]
    burst = max(sum(1 for t in after if t0 <= t < t0 + 0.005) for t0 in after)
    assert burst <= 8                                   # about 5 steps per 5 ms
    assert max(load.dts) <= CATCH_UP * emu.period + 1e-12
    assert sum(1 for dt in load.dts if dt > 1.1e-3) >= 100    # 40 ms made up 0.25 ms a step
    assert emu.overruns >= 1 and emu.slipped == 0.0
    stamps = _stamps(sniffer)
    assert len(stamps) == len(load.dts)
    assert max(np.diff(stamps)) <= CATCH_UP * emu.period + 1e-6
    assert stamps[-1] - emu.epoch == pytest.approx(emu.time, abs=1e-6)


def test_a_lag_beyond_max_lag_is_lost_in_one_shorter_gap(rig):
    """A 150 ms stall: 50 ms are made up, the other 100 ms are lost in one stamp gap, and
    the stamps stay within MAX_LAG of the wall clock (ROS consumers compare them)."""
    build, sniffer = rig
    load = _StallingLoad(stall=0.15)
    emu, _ = build({1: load})
    before = emu.world_clock()
    _run_until(emu, load, 400)
    window = real_time(before, emu.world_clock())
    steps = np.diff(_stamps(sniffer))
    jumps = steps[steps > CATCH_UP * emu.period + 1e-6] - emu.period
    assert emu.slipped == pytest.approx(0.15 - MAX_LAG, abs=0.02)
    assert jumps.sum() == pytest.approx(emu.slipped, abs=1e-3)   # lost only in the gaps
    assert jumps.max() >= 0.15 - MAX_LAG - 0.01                  # one for the stall itself
    assert time.time() - emu.clock() < MAX_LAG
    # what the rig's diagnostics report: the lost lag, a world slower than the wall
    assert window.slipped == pytest.approx(jumps.sum(), abs=1e-3)
    assert window.factor < 1.0 - 0.5 * window.slipped / (load.walls[-1] - load.walls[0])
    assert -emu.period <= window.lag < MAX_LAG   # (the step in flight may end ahead)


class _PipelinedLoad(RotorLoad):
    """A rotor computed 'elsewhere': when each step was started and collected (monotonic)."""

    def __init__(self) -> None:
        super().__init__()
        self.started: list[float] = []
        self.collected: list[tuple[float, float]] = []    # (monotonic, wall clock)
        self._next = None

    def start_step(self, dt, motor_torque):
        self.started.append(time.monotonic())
        self._next = (dt, motor_torque)

    def finish_step(self):
        self.collected.append((time.monotonic(), time.time()))
        return self.step(*self._next)


def test_a_computed_elsewhere_step_overlaps_the_wait_and_its_frame_goes_out_on_time(rig):
    """In real time a pipelined load (the plant's process) is collected at the next tick,
    not waited for when started, and the frames of a step go out when the world reaches
    its end, not a period ahead of their stamps."""
    build, sniffer = rig
    load = _PipelinedLoad()
    emu, _ = build({1: load})
    emu.start()
    try:
        deadline = time.monotonic() + 10.0
        while len(load.collected) < 300 and time.monotonic() < deadline:
            emu._stop.wait(0.01)
    finally:
        emu.stop()
    n = len(load.collected)
    overlap = [load.collected[k][0] - load.started[k] for k in range(n)]
    assert np.median(overlap) > 0.5 * emu.period          # a period to compute in
    stamps = _stamps(sniffer)
    assert len(stamps) == n                                # every step has its frame
    # a frame is not sent before its stamp's time (it was a period early when the thread
    # stepped at the tick and sent at once); late it is by the thread's wake-up, on a
    # loaded machine most of a period
    ahead = [stamp - wall for stamp, (_, wall) in zip(stamps, load.collected)]
    # (no frame goes out early even after a late wake-up: the injected-time test below;
    # a sent-at-once bug's median is a whole period)
    assert np.median(ahead) < 0.1 * emu.period


class _FakeClock:
    """The emulator thread's clocks and its stop event's wait, under the test's control:
    each wait lasts its timeout plus the lateness ``late`` gives for that wake-up (an
    injected scheduler); after ``wakes`` wake-ups the thread is told to stop."""

    WALL = 5000.0                   # the wall clock less the monotonic one

    def __init__(self, late: dict[int, float], wakes: int) -> None:
        self.t, self.late, self.wakes, self.n = 1000.0, late, wakes, 0

    def monotonic(self) -> float:
        return self.t

    def time(self) -> float:
        return self.t + self.WALL

    def wait(self, timeout: float) -> bool:
        self.n += 1
        self.t += timeout + self.late.get(self.n, 0.0)
        return self.n > self.wakes


class _SentAt(RotorLoad):
    """A rotor that notes the (fake) wall clock at which each of its steps is collected:
    the moment the step's frame goes out."""

    def __init__(self, clock: _FakeClock) -> None:
        super().__init__()
        self.clock, self.sent, self._next = clock, [], None

    def start_step(self, dt, motor_torque):
        self._next = (dt, motor_torque)

    def finish_step(self):
        self.sent.append(self.clock.time())
        return self.step(*self._next)


def test_late_wake_ups_neither_burst_nor_jump_and_stay_within_a_period(rig, monkeypatch):
    """Injected time (the thread's clocks and waits). A wake-up 1.5 or 2.1 periods late is
    taken as lag: the next step is longer though the world was on time, and the one after
    ends on the next tick again, so no frame goes out before its stamp's time. A wake-up 5
    periods late starts a new grid: no burst of the missed frames, no jump in the stamps,
    steps of at most CATCH_UP periods until the world is back within a period."""
    from logspiral_ros.hardware import emulator as module
    build, sniffer = rig
    clock = _FakeClock({100: 1.5e-3, 101: 0.2e-3, 200: 2.1e-3, 300: 5e-3}, wakes=600)
    load = _SentAt(clock)
    emu, _ = build({1: load})
    monkeypatch.setattr(module, 'time', clock)
    emu._stop = clock
    emu._run(threading.Event())
    stamps = np.array(_stamps(sniffer))
    sent = np.array(load.sent)
    assert len(stamps) == len(sent) == 601                  # one frame per step, no burst
    steps = np.diff(stamps)
    assert np.allclose(steps[:99], emu.period, atol=1e-9)   # on time: even steps
    assert np.all(steps >= (2.0 - CATCH_UP) * emu.period - 1e-9)  # no step back, no jump
    assert np.all(steps <= CATCH_UP * emu.period + 1e-9)
    assert np.all(sent >= stamps - 1e-9)                    # never before its stamp
    assert np.sum(steps < emu.period - 1e-9) == 2           # back on the grid after each
    # a late wake-up sends its frame and, the next tick being due already, the next one
    # right after (two such pairs after each of the 1.5- and 2.1-period ones, one after the
    # 5-period one); the four frames the 5-period wake-up missed are not sent in a burst
    assert np.sum(np.diff(sent) < 0.5 * emu.period) == 5
    assert abs(clock.time() - stamps[-1]) <= emu.period + 1e-9


def test_the_state_a_snapshot_shows_is_the_one_its_stamp_says(rig):
    """In real time, between two ticks, a motor's load state and its stamp describe the
    same instant (sim/joint_states publishes the pair), also for a load stepped in the
    emulator's own thread, whose next state is known a period early."""
    build, _ = rig
    emu, _ = build({1: RotorLoad()})
    emu.start()
    try:
        seen = []
        while len(seen) < 40:
            motor = emu.snapshot(1)
            if motor.last_load_state is not None:
                seen.append(motor.last_load_state.time - (motor.state_stamp - emu.epoch))
            emu._stop.wait(0.0013)      # sample at times out of step with the ticks
    finally:
        emu.stop()
    assert max(abs(x) for x in seen) < 1e-5       # the wall-clock epoch rounds; a step is 1e-3


@pytest.mark.parametrize('behind, dt, drop', [
    (1e-3, 1e-3, 0.0), (1.9e-3, 1e-3, 0.0),              # on time, up to a period of jitter
    (2.1e-3, 1.1e-3, 0.0), (5e-3, 1.25e-3, 0.0),         # late: longer steps, at most 1.25
    (0.08, 1.25e-3, 0.03)])                              # beyond MAX_LAG: the excess dropped
def test_catch_up_steps(behind, dt, drop):
    assert catch_up(behind, 1e-3) == pytest.approx((dt, drop))
    # an overloaded thread (it did not wait for this step) does not lengthen its steps
    assert catch_up(behind, 1e-3, headroom=False) == pytest.approx((1e-3, drop))


@pytest.mark.parametrize('ahead, dt', [(0.1e-3, 0.9e-3), (0.25e-3, 0.75e-3), (0.6e-3, 0.75e-3)])
@pytest.mark.parametrize('behind', [1e-3, 2.5e-3])
@pytest.mark.parametrize('headroom', [True, False])
def test_a_world_ahead_of_its_tick_ends_the_next_step_on_the_next_tick(ahead, dt, behind,
                                                                        headroom):
    """Ahead of the tick it was due at (a step lengthened for a late wake-up), however late
    this wake-up: the next step ends on the next tick, at most 0.25 periods shorter."""
    assert catch_up(behind, 1e-3, headroom, ahead) == pytest.approx((dt, 0.0))
    assert catch_up(behind, 1e-3, headroom, ahead=1e-12) == catch_up(behind, 1e-3, headroom)


def test_the_worlds_status_says_when_it_is_not_real_time():
    """What the rig's node publishes (ros/rig.py) from a window of the world's clock."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from logspiral_ros.hardware.emulator import RealTime
    from logspiral_ros.ros.rig import clock_status
    ok = clock_status('sim_rig', 'ch', RealTime(factor=0.998, lag=0.002, slipped=0.0,
                                                overruns=0), 'normal')
    slow = clock_status('sim_rig', 'ch', RealTime(factor=0.85, lag=0.05, slipped=0.0,
                                                  overruns=40), 'normal')
    lost = clock_status('sim_rig', 'ch', RealTime(factor=0.95, lag=0.05, slipped=0.012,
                                                  overruns=3), 'SCHED_FIFO 49')
    assert (ok.level, ok.message) == (DiagnosticStatus.OK, 'real time')
    assert (slow.level, slow.message) == (DiagnosticStatus.WARN,
                                          '0.85x real time, 0 ms of lag lost')
    assert (lost.level, lost.message) == (DiagnosticStatus.WARN,
                                          '0.95x real time, 12 ms of lag lost')
    assert {v.key: v.value for v in lost.values} == {
        'real_time_factor': '0.9500', 'lag_ms': '50.00', 'lag_lost_ms': '12.00',
        'overruns': '3', 'motors_thread': 'SCHED_FIFO 49'}
    assert ok.name == 'sim_rig: simulated world' and ok.hardware_id == 'ch'
