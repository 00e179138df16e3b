"""The bus owner and the driver runtime on the emulator's virtual bus: receive thread,
filters, error frames, ENOBUFS and bus-off without crashes or stale commands."""
import contextlib
import math
import re
import time
import unittest.mock

import can
import pytest

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.bus import (
    ArrivedMessage, CanBus, SendResult, _kernel_stamped, classify_error_frame)
from logspiral_ros.hardware.driver_core import (
    BusCheck, ConfigError, Driver, DriverConfig, MotorConfig)
from logspiral_ros.hardware.emulator import GM6020Emulator, RotorLoad, sim_bus_pair
from logspiral_ros.hardware.gm6020 import Mode
from logspiral_ros.model.motor import GM6020
from ros_helpers import until

_counter = iter(range(10**6))
RAW_05 = round(0.5 / 0.741 / 3 * 16384)


@contextlib.contextmanager
def driver_on_emulator(output_rate=1000.0, load=None, timeout=5.0, **config):
    """(driver, emulator, driver's bus end): motor 'm' (id 1) on an emulated GM6020."""
    channel = f'bus-test-{next(_counter)}'
    driver_end, emulator_end, faults = sim_bus_pair(channel, [1])
    emu = GM6020Emulator(emulator_end, {1: load or RotorLoad()}, faults=faults)
    config = DriverConfig(motors=(MotorConfig('m', 1),), start_enabled=True,
                          command_timeout=timeout, feedback_timeout=timeout, **config)
    driver = Driver(config, driver_end, output_rate=output_rate)
    driver.start()
    try:
        yield driver, emu, driver_end
    finally:
        driver.shutdown()
        driver_end.shutdown()
        emulator_end.shutdown()


@pytest.fixture
def rig():
    with driver_on_emulator() as (driver, emu, _):
        yield driver, emu


def step(emu):
    return lambda: (emu.advance(1), time.sleep(0.0005))


def command_reaches_motor(driver, emu, effort=0.5) -> float:
    """The monotonic time just before the command was given."""
    assert until(lambda: driver.status()[0].feedback_age < 1.0, timeout=2.0, step=step(emu))
    sent = time.monotonic()
    assert driver.command(['m'], [effort]) is None
    raw = round(effort / 0.741 / 3 * 16384)
    assert until(lambda: emu.snapshot(1).command_raw == raw, timeout=2.0, step=step(emu))
    return sent


def test_feedback_and_commands_flow(rig):
    driver, emu = rig
    command_reaches_motor(driver, emu)
    assert until(lambda: driver.status()[0].velocity > 0.1, timeout=2.0, step=step(emu))
    assert driver.canbus.stats.rx_frames > 0 and driver.canbus.stats.tx_frames > 0


def test_enobufs_never_raises_and_restarts_from_zero(rig):
    driver, emu = rig
    command_reaches_motor(driver, emu)
    emu.faults.enobufs = True
    assert until(lambda: driver.canbus.stats.tx_full > 0, timeout=2.0, step=step(emu))
    assert 'tx_failed' in driver.core.bus_faults
    assert driver.command(['m'], [0.5]) is not None        # discarded during the fault
    emu.faults.enobufs = False
    assert until(lambda: not driver.core.bus_faults, timeout=2.0, step=step(emu))
    assert until(lambda: emu.snapshot(1).command_raw == 0, timeout=2.0, step=step(emu))
    command_reaches_motor(driver, emu, 0.3)


def test_bus_off_detected_and_last_frame_after_recovery_is_zero(rig):
    driver, emu = rig
    command_reaches_motor(driver, emu)
    emu.faults.set_bus_off(True)
    assert until(lambda: 'bus_off' in driver.core.bus_faults, timeout=2.0, step=step(emu))
    assert until(lambda: driver.canbus.stats.tx_full > 0, timeout=2.0)    # the queue filled with zeros
    assert driver.canbus.stats.bus_off_events == 1
    emu.faults.set_bus_off(False)                                 # old frames flushed first
    assert until(lambda: not driver.core.bus_faults, timeout=2.0, step=step(emu))
    emu.advance(5)
    assert emu.snapshot(1).command_raw == 0
    assert driver.canbus.stats.restarted_events == 1
    t_end = time.monotonic() + 0.05
    while time.monotonic() < t_end:                                # stays zero
        emu.advance(1)
        assert emu.snapshot(1).command_raw == 0
    command_reaches_motor(driver, emu, 0.2)


@pytest.fixture
def quiet_rig():
    """The rig without periodic refresh (a tick every 10 s): every frame the driver sends
    in the test is one it chose to send on an event, none comes from a tick."""
    with driver_on_emulator(output_rate=0.1, timeout=60.0) as rig:
        yield rig


def delivered_slot1(bus, since):
    """Motor 1's raw values on 0x1FE as the motor received them, from index ``since``."""
    return [gm6020.decode_command(i, d)[1][1] for i, d in list(bus.delivered)[since:]
            if i == 0x1FE]


def test_tx_stall_zeros_queue_right_behind_the_old_frames(quiet_rig):
    """Frames queued before the driver knew of the stall are delivered when it clears; the
    zeros the driver queued on the error-passive report come right after them."""
    driver, emu, bus = quiet_rig
    command_reaches_motor(driver, emu)
    emu.faults.set_stall_tx(True)
    since = len(bus.delivered)
    for _ in range(3):
        assert driver.command(['m'], [0.5]) is None           # queued: not known yet
    emu.advance(1)                                            # the controller: TX passive
    assert until(lambda: 'tx_passive' in driver.core.bus_faults, timeout=2.0)
    assert driver.command(['m'], [0.5]) is not None           # rejected during the fault
    emu.faults.set_stall_tx(False)                            # the queue drains, in order
    emu.advance(1)
    assert emu.snapshot(1).command_raw == 0                   # the stale frames held 0 steps
    assert delivered_slot1(bus, since)[:4] == [RAW_05] * 3 + [0]
    assert until(lambda: not driver.core.bus_faults, timeout=2.0, step=step(emu))
    command_reaches_motor(driver, emu, 0.2)
    values = delivered_slot1(bus, since)
    assert set(values[3:-1]) == {0}                           # zeros until the new command
    assert values[-1] == round(0.2 / 0.741 / 3 * 16384)


def test_bus_off_with_a_queue_full_of_old_frames_zeros_at_once_on_restart(quiet_rig):
    """The kernel queue filled with commands before the bus-off was reported: no zero fits.
    On the restart the old frames go out first; the driver's zeros follow on the restart
    event itself, not on a later refresh (none comes here)."""
    driver, emu, bus = quiet_rig
    command_reaches_motor(driver, emu)
    emu.faults.set_bus_off(True)                              # not reported yet
    since = len(bus.delivered)
    for _ in range(bus.tx_queue_len + 1):                     # the last one: ENOBUFS
        driver.command(['m'], [0.5])
    assert 'tx_failed' in driver.core.bus_faults and len(bus.tx_queue) == bus.tx_queue_len
    emu.advance(1)                                            # bus-off error frame
    assert until(lambda: 'bus_off' in driver.core.bus_faults, timeout=2.0)
    emu.faults.set_bus_off(False)                             # the old frames go out
    emu.advance(1)                                            # ... and the restart frame
    assert emu.snapshot(1).command_raw == RAW_05
    assert until(lambda: emu.snapshot(1).command_raw == 0, timeout=2.0, step=step(emu))
    assert until(lambda: not driver.core.bus_faults, timeout=2.0, step=step(emu))
    command_reaches_motor(driver, emu, 0.2)
    values = delivered_slot1(bus, since)
    n = bus.tx_queue_len
    assert values[:n] == [RAW_05] * n and values[n] == 0 and set(values[n:-1]) == {0}


class _FullOnce(can.BusABC):
    """Records what it sends; the first send on each ID in ``fail`` raises ENOBUFS."""

    def __init__(self, fail):
        super().__init__(channel='full-once')
        self.fail, self.sent = set(fail), []

    def send(self, msg, timeout=None):
        if msg.arbitration_id in self.fail:
            self.fail.discard(msg.arbitration_id)
            raise can.CanOperationError('Failed to transmit: No buffer space available', 105)
        self.sent.append((msg.arbitration_id, bytes(msg.data)))

    def _recv_internal(self, timeout):
        return None, True


def test_a_send_failure_stops_the_batch_and_zeros_follow():
    """Two command IDs: 0x1FE fails; the 0x2FE frame computed with it is not sent after
    the failure, zeros on both IDs are."""
    bus = _FullOnce({0x1FE})
    cfg = DriverConfig(motors=(MotorConfig('a', 1), MotorConfig('b', 5)), start_enabled=True)
    driver = Driver(cfg, bus)
    for motor_id in (1, 5):
        can_id, data = gm6020.encode_feedback(gm6020.Feedback(motor_id, 0, 0, 0, 30))
        driver.core.feedback(can_id, data, False, time.monotonic())
    assert driver.command(['a', 'b'], [0.5, 0.5]) is None
    assert bus.sent == [(0x1FE, bytes(8)), (0x2FE, bytes(8))]
    assert 'tx_failed' in driver.core.bus_faults
    bus.shutdown()


@pytest.mark.parametrize('heard, reserved, match', [
    ([0x205, 0x205], (), None),                             # our own motor
    ([0x1FE], (), r'channel: another controller .* 0x1FE \(1 frames\)'),
    ([0x2FF] * 3, (), r'0x2FF \(3 frames\) in 0.1 s'),
    ([0x2FF], (0x2FF,), None),                              # reserved, not our slot
    ([0x1FF], (0x1FF,), r'0x1FF'),                          # reserved, but drives motor 1
    ([0x206, 0x201, 0x200, 0x20C], (), r'motor.ids: a motor answers on 0x206 \(motor id 2\)'),
    ([0x206], (0x206,), None),
])
def test_bus_check_judges_what_it_heard(heard, reserved, match):
    check = BusCheck(DriverConfig(motors=(MotorConfig('m', 1),), reserved_can_ids=reserved))
    for can_id in heard:
        check.feed(can_id)
    check.feed(0x1FE, is_extended=True)                     # not a GM6020 frame
    problem = check.problem(0.1)
    if match is None:
        assert problem is None
    else:
        assert re.search(match, problem) and '\n' not in problem


def test_listen_window_by_injected_clock_restores_the_filters():
    times = iter([10.0, 10.0, 10.05, 10.1])                 # deadline, then each poll
    bus = can.Bus(interface='virtual', channel=f'bus-test-{next(_counter)}',
                  can_filters=[{'can_id': 0x205, 'can_mask': 0x7FF, 'extended': False}])
    canbus = CanBus(bus, on_frame=None, on_error=None)
    heard = []
    try:
        canbus.listen(0.1, heard.append, clock=lambda: next(times))
        assert heard == [] and bus.filters == [{'can_id': 0x205, 'can_mask': 0x7FF,
                                                'extended': False}]
        assert next(times, None) is None                    # stopped at the deadline
    finally:
        bus.shutdown()


@pytest.mark.parametrize('foreign_id, match', [(0x1FE, 'another controller'),
                                               (0x206, 'motor id 2')])
def test_driver_refuses_a_bus_with_a_foreign_sender_and_sends_nothing(foreign_id, match):
    channel = f'bus-test-{next(_counter)}'
    driver_end, emulator_end, _ = sim_bus_pair(channel, [1])
    foreign = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    msg = can.Message(arbitration_id=foreign_id, data=bytes(8), is_extended_id=False)
    foreign.send(msg)
    task = foreign.send_periodic(msg, 0.01)                 # and keeps sending
    driver = Driver(DriverConfig(motors=(MotorConfig('m', 1),), start_enabled=True),
                    driver_end)
    try:
        with pytest.raises(ConfigError, match=match):
            driver.start()
        assert driver.canbus.stats.tx_frames == 0 and list(driver_end.delivered) == []
    finally:
        task.stop()
        for bus in (driver_end, emulator_end, foreign):
            bus.shutdown()


def test_driver_starts_when_only_its_motor_answers():
    channel = f'bus-test-{next(_counter)}'
    driver_end, emulator_end, faults = sim_bus_pair(channel, [1])
    emu = GM6020Emulator(emulator_end, {1: RotorLoad()}, faults=faults)
    emu.advance(5)                                          # our motor's feedback, queued
    driver = Driver(DriverConfig(motors=(MotorConfig('m', 1),), start_enabled=True), driver_end)
    try:
        driver.start()
        command_reaches_motor(driver, emu)
    finally:
        driver.shutdown()
        driver_end.shutdown()
        emulator_end.shutdown()


def test_frames_that_queued_count_for_the_turns_and_the_loop_resumes_on_the_newest():
    # 300 frames, 1 ms apart on the bus, wait in the socket (the receive thread was away)
    # from a rotor at 300 rpm turning 1.5 turns: each counts for the turn count, the loop
    # runs only on those within LOOP_WINDOW of the newest
    channel = f'bus-test-{next(_counter)}'
    driver_end = can.Bus(interface='virtual', channel=channel)
    sender = can.Bus(interface='virtual', channel=channel, preserve_timestamps=True)
    angles = [round(k * 300 / 60 * 8192 * 1e-3) for k in range(300)]
    for k, angle in enumerate(angles):
        can_id, data = gm6020.encode_feedback(gm6020.Feedback(1, angle, 300, 0, 30))
        sender.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False,
                                timestamp=1000.0 + k * 1e-3))
    seen = []
    driver = Driver(DriverConfig(motors=(MotorConfig('m', 1),), start_enabled=True),
                    driver_end,
                    on_feedback=lambda name, _: seen.append(driver.sample().position[0]))
    try:
        driver.start(check_window=0)
        assert until(lambda: driver.canbus.stats.rx_frames == 300, timeout=2.0)
        window = int(Driver.LOOP_WINDOW / 1e-3)
        to_rad = 2 * math.pi / 8192
        assert 1 <= len(seen) <= window + 1
        assert seen[-1] == pytest.approx(angles[-1] * to_rad)
        assert min(seen) >= (angles[-2 - window] - 1) * to_rad
        assert driver.canbus.stats.queued_frames == 299
        assert driver.history_frames == 300 - len(seen)
        assert driver.status()[0].turn_gaps == 0
    finally:
        driver.shutdown()
        driver_end.shutdown()
        sender.shutdown()


def test_a_frames_arrival_is_its_kernel_stamp_where_the_bus_has_one():
    from can.interfaces.socketcan import SocketcanBus
    bus = can.Bus(interface='virtual', channel=f'bus-test-{next(_counter)}')
    # the two clocks read together, 1 ms after the frame's read at monotonic 100.000
    canbus = CanBus(bus, on_frame=lambda msg, now: None, on_error=lambda err, now: None,
                    clocks=lambda: (100.001, 5000.0))
    try:
        # python-can's virtual bus stamps nothing: the read is the arrival
        assert not _kernel_stamped(bus)
        assert canbus.arrival(can.Message(timestamp=5.0), 100.0) == 100.0
        # the rig's socket: its kernel stamp, 20 ms old, on the monotonic clock
        waited = ArrivedMessage(5000.0 - 0.02, timestamp=5.0)
        assert canbus.arrival(waited, 100.0) == pytest.approx(99.981, abs=1e-9)
        # a stamp ahead of the wall clock (it stepped back): no later than the read
        assert canbus.arrival(ArrivedMessage(5010.0), 100.0) == 100.0
        # SocketCAN's timestamp is the kernel's receive stamp
        assert _kernel_stamped(unittest.mock.Mock(spec=SocketcanBus))
        canbus._kernel_stamped = True
        kernel = can.Message(timestamp=5000.0 - 0.01)
        assert canbus.arrival(kernel, 100.0) == pytest.approx(99.991, abs=1e-9)
    finally:
        bus.shutdown()


def test_a_loop_slower_than_the_frames_runs_on_fresh_samples_not_on_a_growing_queue():
    # An update that takes 1.5 ms against 1 kHz frames (a starved process): run on every
    # queued frame in turn, the samples it sees fall 0.5 ms further behind every ms
    with driver_on_emulator() as (driver, emu, _):
        ages = []

        def slow_loop(name, arrival):
            ages.append((emu.time, emu.clock() - driver.sample().stamp))
            time.sleep(0.0015)             # the slow update (not a synchronisation)
        driver.on_feedback = slow_loop
        emu.start()
        try:
            assert until(lambda: emu.time > 1.0, timeout=30.0)
        finally:
            emu.stop()
        late = sorted(age for t, age in ages if t > 0.5)
        assert late and late[len(late) // 2] < 0.02, late[len(late) // 2]
        assert driver.canbus.stats.queued_frames > 0


def test_timeouts_act_in_real_time():

    channel = f'bus-test-{next(_counter)}'
    d_end, e_end, faults = sim_bus_pair(channel, [1])
    emu2 = GM6020Emulator(e_end, {1: RotorLoad()}, faults=faults)
    cfg = DriverConfig(motors=(MotorConfig('m', 1),), start_enabled=True,
                       command_timeout=0.05, feedback_timeout=0.05)
    drv = Driver(cfg, d_end, output_rate=1000.0)
    drv.start()
    try:
        emu2.start()
        # The command's timeout counts from after t0, the feedback's from the last frame
        # read (t0 then: a frame still on its way only moves it later): neither can act
        # sooner. The upper bound only says "in real time, not never" (a shared machine
        # stalls a thread for tens of ms; the timing itself is DriverCore's, tested with
        # injected time).
        t0 = command_reaches_motor(drv, emu2)
        assert until(lambda: emu2.snapshot(1).command_raw == 0, timeout=1.0)
        assert 0.05 <= time.monotonic() - t0 < 0.5                 # command timeout
        command_reaches_motor(drv, emu2)
        emu2.faults.drop_feedback = True
        t0 = time.monotonic() - drv.status()[0].feedback_age
        assert until(lambda: 'feedback_timeout' in drv.status()[0].reasons, timeout=1.0)
        assert 0.049 < time.monotonic() - t0 < 0.5
        assert drv.status()[0].output_raw == 0
    finally:
        emu2.stop()
        drv.shutdown()
        d_end.shutdown()
        e_end.shutdown()


@pytest.mark.parametrize('effort_limit', [10.0, 1.2])
def test_voltage_mode_at_stall_cannot_exceed_the_continuous_rating(effort_limit):
    """The issue: 25000 counts (24 V) at stall gave 2.22 N*m, 185 % of 1.2 N*m. Whatever
    configuration is accepted, the steady stall torque stays within the rating."""
    try:
        DriverConfig(motors=(MotorConfig('m', 1),), mode=Mode.VOLTAGE, effort_limit=effort_limit)
    except ConfigError as err:
        assert 'effort_limit_nm' in str(err)
        return
    with driver_on_emulator(load=RotorLoad(inertia=1e6), mode=Mode.VOLTAGE,   # held: stall
                            effort_limit=effort_limit, clamp_commands=True) as (driver, emu, _):
        assert until(lambda: driver.status()[0].feedback_age < 1.0, timeout=2.0, step=step(emu))
        assert driver.command(['m'], [25.0]) is None                  # clamped to the limit
        assert until(lambda: emu.snapshot(1).command_raw != 0, timeout=2.0, step=step(emu))
        emu.advance(50)                                               # 0.3 ms current lag
        torque = emu.snapshot(1).current * GM6020.torque_constant
        assert 1.15 < torque <= GM6020.continuous_torque * 1.002


def test_error_frame_classes():
    def frame(classes, data=bytes(8)):
        return can.Message(arbitration_id=classes, is_error_frame=True, data=data)
    assert classify_error_frame(frame(0x40)).bus_off
    assert classify_error_frame(frame(0x100)).restarted
    assert classify_error_frame(frame(0x04, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))).passive
    assert not classify_error_frame(frame(0x80)).bus_off


def test_error_counters_count_bus_errors_transitions_and_overflows():
    def frame(classes, ctrl=0):
        return can.Message(arbitration_id=classes, is_error_frame=True,
                           data=bytes([0, ctrl, 0, 0, 0, 0, 0, 0]))
    bus = CanBus(_BrokenBus(), on_frame=lambda m, t: None, on_error=lambda e, t: None)
    sequence = [frame(0x80), frame(0x08), frame(0x20),            # bus, protocol, ACK errors
                frame(0x04, 0x08), frame(0x04, 0x20), frame(0x04, 0x20),   # warning, passive x2
                frame(0x04, 0x01),                                # controller rx overflow
                frame(0x40), frame(0x40),                         # bus-off (reported twice)
                frame(0x100),                                     # restarted: active again
                frame(0x04, 0x10), frame(0x04, 0x40)]             # passive again, then active
    states = []
    for i, msg in enumerate(sequence):
        bus._dispatch(msg, float(i))
        states.append(bus.stats.error_state)
    st = bus.stats
    assert (st.error_frames, st.bus_errors, st.rx_overflows) == (12, 3, 1)
    assert (st.error_passive_events, st.bus_off_events, st.restarted_events) == (2, 1, 1)
    assert states == ['active'] * 3 + ['warning', 'passive', 'passive', 'passive', 'bus_off',
                                       'bus_off', 'active', 'passive', 'active']


class _BrokenBus(can.BusABC):
    """send always fails (not ENOBUFS); recv returns nothing."""

    def __init__(self):
        super().__init__(channel='broken')

    def send(self, msg, timeout=None):
        raise can.CanOperationError('Failed to transmit: Network is down', 100)

    def _recv_internal(self, timeout):
        time.sleep(timeout or 0)
        return None, True


def test_send_error_and_callback_error_do_not_stop_the_thread():
    ticks = []

    def tick(now):
        ticks.append(now)
        raise RuntimeError('boom')
    bus = CanBus(_BrokenBus(), on_frame=lambda m, t: None, on_error=lambda e, t: None,
                 on_tick=tick, tick_period=0.002)
    assert bus.send(0x1FE, bytes(8)) is SendResult.ERROR and bus.stats.tx_errors == 1
    bus.start()
    try:
        assert until(lambda: len(ticks) >= 5, timeout=2.0)
        assert bus.stats.callback_errors >= 5
    finally:
        bus.close()


def test_a_callback_failing_on_every_frame_logs_one_line_per_second(caplog):
    def fail(msg, now):
        raise RuntimeError('x' * 10_000)
    bus = CanBus(_BrokenBus(), on_frame=fail, on_error=lambda e, t: None)
    frame = can.Message(arbitration_id=0x205, data=bytes(8), is_extended_id=False)
    with caplog.at_level('ERROR', logger='logspiral_ros.hardware.bus'):
        for i in range(2000):                       # 2 s of frames at 1 kHz, time injected
            bus._dispatch(frame, 100.0 + i * 1e-3)
    assert bus.stats.callback_errors == 2000
    assert len(caplog.records) == 2                 # t = 100 s and 101 s
    assert caplog.records[0].exc_info and not caplog.records[1].exc_info   # traceback once
    assert '(1001 so far)' in caplog.records[1].getMessage()
    assert all(len(r.getMessage()) < 300 for r in caplog.records)


def test_shutdown_sends_zero_on_every_command_id():
    channel = f'bus-test-{next(_counter)}'
    d_end, e_end, _ = sim_bus_pair(channel, [1, 6])
    sniffer = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    cfg = DriverConfig(motors=(MotorConfig('a', 1), MotorConfig('b', 6)), start_enabled=True)
    drv = Driver(cfg, d_end)
    drv.start()
    try:
        sent = drv.shutdown()
        frames = []
        while (msg := sniffer.recv(timeout=0.1)) is not None:
            frames.append(msg)
        assert sent == [0x1FE, 0x2FE]
        last = {m.arbitration_id: bytes(m.data) for m in frames}
        assert last == {0x1FE: bytes(8), 0x2FE: bytes(8)}
        assert gm6020.command_ids(Mode.CURRENT, [1, 6]) == sent
    finally:
        for b in (d_end, e_end, sniffer):
            b.shutdown()
