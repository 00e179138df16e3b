"""The driver's safety state machine, driven with explicit times (no threads, no ROS)."""
import math

import pytest

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.driver_core import (
    ERROR, OK, WARN, ConfigError, DriverConfig, DriverCore, MotorConfig)
from logspiral_ros.hardware.gm6020 import Calibration, Feedback, Mode


def make(mode=Mode.CURRENT, **kw):
    motors = kw.pop('motors', (MotorConfig('a', 1), MotorConfig('b', 6, Calibration(-1))))
    return DriverCore(DriverConfig(motors=motors, mode=mode, start_enabled=True, **kw))


def feed(core, motor_id, t, angle=0, rpm=0, current=0, temperature=30, stamp=None):
    can_id, data = gm6020.encode_feedback(Feedback(motor_id, angle, rpm, current, temperature))
    return core.feedback(can_id, data, False, t, stamp)


def slots(core, t):
    """Decoded raw output per motor id, from the frames the core would send at t."""
    out = {}
    for can_id, data in core.frames(t):
        out.update(gm6020.decode_command(can_id, data)[1])
    return out


def test_command_reaches_the_right_slot_with_direction_and_kt():
    core = make()
    feed(core, 1, 0.0), feed(core, 6, 0.0)
    assert core.command(['a', 'b'], [0.5, 0.25], 0.0) is None
    raw = slots(core, 0.01)
    assert raw[1] == round(0.5 / 0.741 / 3 * 16384)
    assert raw[6] == round(-0.25 / 0.741 / 3 * 16384)       # direction -1
    assert {i for i, _ in core.frames(0.01)} == {0x1FE, 0x2FE}


def test_command_timeout_zeroes_and_warns():
    core = make(command_timeout=0.1)
    for t in (0.0, 0.05, 0.1):
        feed(core, 1, t), feed(core, 6, t)
    core.command(['a'], [0.5], 0.0)
    assert slots(core, 0.099)[1] != 0
    assert slots(core, 0.101)[1] == 0
    status = {s.name: s for s in core.status(0.101)}
    assert status['a'].level == WARN and 'command_timeout' in status['a'].reasons


def test_feedback_timeout_is_error_until_feedback_returns():
    core = make(feedback_timeout=0.1, command_timeout=10.0)
    feed(core, 1, 0.0), feed(core, 6, 0.0)
    core.command(['a', 'b'], [0.5, 0.5], 0.0)
    assert slots(core, 0.1)[1] != 0
    assert slots(core, 0.11)[1] == 0
    assert core.status(0.11)[0].level == ERROR
    feed(core, 1, 0.2)
    assert slots(core, 0.2)[1] != 0 and slots(core, 0.2)[6] == 0   # b still silent


def test_no_feedback_yet_means_zero():
    core = make()
    core.command(['a'], [0.5], 0.0)
    assert slots(core, 0.0)[1] == 0
    assert 'no_feedback' in core.status(0.0)[0].reasons


def test_temperature_hysteresis():
    core = make(max_temperature=70.0, temperature_hysteresis=10.0, command_timeout=10.0)
    core.command(['a'], [0.5], 0.0)
    sequence = [(65, True), (71, False), (65, False), (61, False), (59, True), (70, True)]
    for i, (temperature, active) in enumerate(sequence):
        t = 0.01 * i
        feed(core, 1, t, temperature=temperature)
        assert (slots(core, t)[1] != 0) is active, temperature
    feed(core, 1, 0.1, temperature=71)
    assert core.status(0.1)[0].level == ERROR


def test_disable_zeroes_and_enable_needs_a_new_command():
    core = make(command_timeout=10.0)
    feed(core, 1, 0.0)
    core.command(['a'], [0.5], 0.0)
    core.set_enabled(False)
    assert slots(core, 0.0)[1] == 0 and core.status(0.0)[0].level == OK
    assert core.command(['a'], [0.5], 0.01) is None    # accepted but not output
    assert slots(core, 0.01)[1] == 0
    core.set_enabled(True)
    assert slots(core, 0.02)[1] == 0                   # the old command is gone
    core.command(['a'], [0.5], 0.02)
    assert slots(core, 0.02)[1] != 0


@pytest.mark.parametrize('names, efforts, match', [
    (['x'], [0.1], 'unknown'), (['a'], [math.nan], 'finite'), (['a'], [math.inf], 'finite'),
    (['a'], [1.3], 'effort_limit'), (['a', 'b'], [0.1], 'one effort per name'),
    (['a', 'a'], [0.1, 0.1], 'duplicate')])
def test_invalid_commands_rejected_whole(names, efforts, match):
    core = make(command_timeout=10.0)
    feed(core, 1, 0.0)
    core.command(['a'], [0.2], 0.0)
    reason = core.command(names + ['b'] if len(names) == 1 else names,
                          efforts + [0.1] if len(names) == 1 else efforts, 0.0)
    assert reason is not None and match in reason
    assert core.motors['a'].command == 0.2 and core.motors['b'].command is None


def test_clamping_is_explicit():
    core = make(clamp_commands=True, effort_limit=1.0)
    feed(core, 1, 0.0)
    assert core.command(['a'], [5.0], 0.0) is None
    assert slots(core, 0.0)[1] == round(1.0 / 0.741 / 3 * 16384)


def test_bus_fault_discards_commands_and_restarts_from_zero():
    core = make(command_timeout=10.0)
    feed(core, 1, 0.0)
    core.command(['a'], [0.5], 0.0)
    core.bus_fault('bus_off')
    assert slots(core, 0.0)[1] == 0 and core.status(0.0)[0].level == ERROR
    assert core.command(['a'], [0.5], 0.01) is not None   # rejected during the fault
    core.bus_recovered('bus_off')
    assert slots(core, 0.02)[1] == 0                      # no stale command after recovery
    core.command(['a'], [0.4], 0.02)
    assert slots(core, 0.02)[1] == round(0.4 / 0.741 / 3 * 16384)


def test_shutdown_is_final():
    core = make(command_timeout=10.0)
    feed(core, 1, 0.0)
    core.command(['a'], [0.5], 0.0)
    core.shutdown()
    core.set_enabled(True)
    assert core.command(['a'], [0.5], 0.0) is not None
    assert slots(core, 0.0) == {i: 0 for i in range(1, 8)}
    assert [i for i, _ in core.zero_frames()] == [0x1FE, 0x2FE]


def test_voltage_mode_adds_back_emf_at_measured_speed():
    cfg = dict(motors=(MotorConfig('a', 2),), command_timeout=10.0)
    core = make(mode=Mode.VOLTAGE, **cfg)
    feed(core, 2, 0.0, rpm=100)
    core.command(['a'], [0.3], 0.0)
    omega = 100 * 2 * math.pi / 60
    volts = 1.8 * 0.3 / 0.741 + 24.0 / (320 * 2 * math.pi / 60) * omega
    assert slots(core, 0.0)[2] == round(volts / 24.0 * 25000)
    assert [i for i, _ in core.frames(0.0)] == [0x1FF]


@pytest.mark.parametrize('mode, limit, ok', [
    (Mode.VOLTAGE, 10.0, False), (Mode.VOLTAGE, 1.25, False), (Mode.VOLTAGE, 1.2, True),
    (Mode.CURRENT, 10.0, False), (Mode.CURRENT, 1.25, True)])
def test_effort_limit_is_what_the_motor_gives_in_that_mode(mode, limit, ok):
    """Current mode: 3 A x Kt (2.22 N*m). Voltage mode: the continuous rating 1.2 N*m
    (1.2 / 0.741 A x Kt), which the voltage bound holds the steady current to."""
    motors = (MotorConfig('a', 1),)
    if ok:
        DriverConfig(motors=motors, mode=mode, effort_limit=limit)
    else:
        with pytest.raises(ConfigError, match=r'effort_limit_nm: allowed \[0, (1\.2|2\.223)\]'):
            DriverConfig(motors=motors, mode=mode, effort_limit=limit)


@pytest.mark.parametrize('rpm', [0, 150, -300])
def test_voltage_bound_keeps_the_steady_current_within_the_rating(rpm):
    """|V - Ke w| <= R I_cont at the measured speed, whatever R, Kt or the command."""
    ke = 24.0 / (320 * 2 * math.pi / 60)
    for kt, r in ((0.741, 1.8), (0.3, 4.0)):
        core = make(mode=Mode.VOLTAGE, motors=(MotorConfig('a', 2, Calibration(1, 0.0, kt)),),
                    command_timeout=10.0, clamp_commands=True, winding_resistance=r,
                    effort_limit=1.2 / 0.741 * kt)
        feed(core, 2, 0.0, rpm=rpm)
        omega = rpm * 2 * math.pi / 60
        for effort in (5.0, -5.0):
            core.command(['a'], [effort], 0.0)
            volts = slots(core, 0.0)[2] * 24.0 / 25000
            steady_amps = (volts - ke * omega) / r
            assert abs(steady_amps) <= 1.2 / 0.741 + 0.001
            if abs(volts) < 23.9:                       # not at the supply limit: exactly
                assert abs(steady_amps) == pytest.approx(1.2 / 0.741, abs=0.001)


def test_unwrap_gap_is_reported():
    core = make(command_timeout=10.0)
    feed(core, 1, 0.0, angle=0)
    feed(core, 1, 0.2, angle=4000)
    status = core.status(0.2)[0]
    assert status.turn_gaps == 1 and 'position_uncertain' in status.reasons


def _turning(core, reads, stamps, rpm=300):
    """Frames of motor 1 turning at ``rpm`` (counts from the bus times ``stamps``), read by
    the driver at ``reads``."""
    for now, stamp in zip(reads, stamps):
        angle = round(rpm / 60 * 8192 * stamp) % 8192
        feed(core, 1, now, angle=angle, rpm=rpm, stamp=stamp)
    return core.motors['a']


def test_frames_queued_while_the_driver_stalled_keep_the_turn_count():
    # 300 rpm: a turn every 0.2 s. Our thread stops for 0.3 s; the socket keeps the
    # frames, 1 ms apart on the bus, all read at once after the stall.
    core = make(command_timeout=10.0)
    stamps = [1000.0 + k * 1e-3 for k in range(400)]
    reads = [s - 1000.0 if k < 50 else 0.35 + k * 1e-6 for k, s in enumerate(stamps)]
    motor = _turning(core, reads, stamps)
    assert motor.turn_gaps == 0 and 'position_uncertain' not in core.status(0.4)[0].reasons
    turns = (stamps[-1] - stamps[0]) * 300 / 60            # 2.0: the counts know both turns
    assert motor.unwrapper.counts == pytest.approx(round(turns * 8192), abs=1)


def test_frames_missing_on_the_bus_still_flag_the_turn_count():
    # the same 0.3 s, but the frames never came (the motor or the queue lost them): the
    # bus times show the gap, read promptly or not
    core = make(command_timeout=10.0)
    stamps = [1000.0 + k * 1e-3 for k in range(50)] + [1000.35 + k * 1e-3 for k in range(5)]
    motor = _turning(core, [s - 1000.0 for s in stamps], stamps)
    assert motor.turn_gaps == 1 and 'position_uncertain' in core.status(0.36)[0].reasons


def test_malformed_feedback_counted_not_applied():
    core = make()
    assert core.feedback(0x205, b'\x00' * 5, False, 0.0) is None
    assert core.feedback(0x207, bytes(8), False, 0.0) is None        # not one of ours
    assert core.invalid_frames == 2 and core.motors['a'].feedback is None


@pytest.mark.parametrize('kw, name', [
    (dict(motors=()), 'motor.ids'),
    (dict(motors=(MotorConfig('a', 1), MotorConfig('a', 2))), 'motor.names'),
    (dict(motors=(MotorConfig('a', 1), MotorConfig('b', 1))), 'motor.ids'),
    (dict(motors=(MotorConfig('a', 1, Calibration(2)),)), 'motor.directions'),
    (dict(motors=(MotorConfig('a', 1),), effort_limit=2.5), 'effort_limit_nm'),
])
def test_bad_config_names_the_parameter(kw, name):
    with pytest.raises(ConfigError, match=name):
        DriverConfig(**kw)


def test_rejection_reasons_are_bounded_and_counted():
    """The issue: a 100,000-character unknown motor name was echoed whole into the log."""
    core = make()
    huge = 'x' * 100_000
    for names, efforts in (([huge], [0.1]), ([huge, huge], [0.1, 0.1]),
                           ([huge], [0.1, 0.2])):
        reason = core.command(names, efforts, 0.0)
        assert reason is not None and len(reason) < 200
    assert 'unknown motor name' in core.command([huge], [0.1], 0.0)
    assert "known: ['a', 'b']" in core.command([huge], [0.1], 0.0)
    assert '(100002 chars)' in core.command([huge], [0.1], 0.0)
    core.command(['a'], [math.nan], 0.0)
    assert core.rejections == {'unknown_name': 4, 'duplicate': 1, 'shape': 1, 'not_finite': 1}
    assert core.command(['a'], [0.1], 0.0) is None and sum(core.rejections.values()) == 7


def test_set_zero_at_the_present_rotor_angle_clears_position_uncertain():
    core = make(command_timeout=10.0)
    with pytest.raises(ValueError, match='no feedback'):
        core.set_zero('a')
    for i in range(5):                              # 0 .. 12000 counts: past one wrap
        feed(core, 1, 0.001 * i, angle=3000 * i % 8192)
    feed(core, 1, 0.3, angle=3900, rpm=100)         # a gap while turning: uncertain
    assert 'position_uncertain' in core.status(0.3)[0].reasons
    with pytest.raises(ValueError, match='b: no feedback'):
        core.set_zero()                             # all or none: a unchanged
    assert core.motors['a'].cfg.calibration.zero_offset == 0.0
    offset = core.set_zero('a')['a']
    assert offset == pytest.approx(12092 * 2 * math.pi / 8192)   # nearest wrap: +92
    assert core.status(0.3)[0].position == 0.0
    assert 'position_uncertain' not in core.status(0.3)[0].reasons
    feed(core, 1, 0.301, angle=3900 + 2048)         # a quarter turn on
    assert core.status(0.301)[0].position == pytest.approx(math.pi / 2)
    feed(core, 6, 0.0, angle=1000)                  # direction -1: joint = -(rotor - zero)
    assert core.set_zero('b') == {'b': pytest.approx(1000 * 2 * math.pi / 8192)}
    assert core.set_zero()['b'] == pytest.approx(1000 * 2 * math.pi / 8192)
    feed(core, 6, 0.001, angle=1000 + 2048)
    assert core.status(0.001)[1].position == pytest.approx(-math.pi / 2)
    with pytest.raises(ValueError, match="unknown motor name 'xx"):
        core.set_zero('x' * 1000)


def _run(core, t0, t1, period=0.002, stall_after=0.05, feedback=True):
    """The driver's thread awake every ``period`` from t0 to t1 (feedback with each tick)."""
    t = t0
    while t <= t1 + 1e-12:
        core.awake(t, stall_after)
        if feedback:
            feed(core, 1, t), feed(core, 6, t)
        t += period


def test_a_stall_of_the_driver_itself_does_not_expire_the_command():
    core = make(command_timeout=0.1, feedback_timeout=0.1)
    _run(core, 0.0, 0.01)
    core.command(['a'], [0.5], 0.01)
    assert core.awake(0.21, 0.05) == pytest.approx(0.2)     # paused 0.2 s
    assert slots(core, 0.21)[1] != 0                         # the hold is not zeroed on resume
    # ... but a controller that stays silent after the resume still times out
    _run(core, 0.212, 0.30, feedback=True)
    assert slots(core, 0.30)[1] != 0
    _run(core, 0.302, 0.32, feedback=True)
    assert slots(core, 0.32)[1] == 0
    assert 'command_timeout' in core.status(0.32)[0].reasons


def test_a_silent_motor_times_out_while_the_driver_runs_and_after_a_stall():
    core = make(command_timeout=10.0, feedback_timeout=0.1)
    _run(core, 0.0, 0.01)
    core.command(['a'], [0.5], 0.01)
    _run(core, 0.012, 0.12, feedback=False)       # awake, no feedback: the motor is silent
    assert slots(core, 0.12)[1] == 0
    assert 'feedback_timeout' in core.status(0.12)[0].reasons
    core = make(command_timeout=10.0, feedback_timeout=0.1)
    _run(core, 0.0, 0.01)
    core.command(['a'], [0.5], 0.01)
    core.awake(0.5, 0.05)                          # a stall, then still no feedback
    assert slots(core, 0.5)[1] != 0
    _run(core, 0.502, 0.62, feedback=False)
    assert slots(core, 0.62)[1] == 0


def test_gaps_shorter_than_the_stall_bound_are_not_forgiven():
    core = make(command_timeout=0.1, feedback_timeout=0.1)
    _run(core, 0.0, 0.01)
    core.command(['a'], [0.5], 0.01)
    for t in (0.05, 0.09, 0.12):                   # 40 ms and 30 ms gaps: the driver ran
        assert core.awake(t, 0.05) == 0.0
    assert slots(core, 0.12)[1] == 0


def test_a_command_stored_during_the_stall_is_not_pushed_into_the_future():
    core = make(command_timeout=0.1, feedback_timeout=0.1)
    _run(core, 0.0, 0.01)
    core.command(['a'], [0.5], 0.15)          # the ROS thread, while the CAN thread stalls
    core.awake(0.21, 0.05)
    status = {s.name: s for s in core.status(0.21)}
    assert status['a'].command_age == pytest.approx(0.06)   # 0.21 - 0.15, not negative
    _run(core, 0.212, 0.26, feedback=True)
    assert slots(core, 0.26)[1] == 0                        # it expires on time


def test_feedback_rate_counts_the_frames_of_the_last_second():
    """At 1 kHz, then silent: the rate is the number of frames newer than now - 1 s (a
    count made here frame by frame), also once the feedback has stopped."""
    core = make(feedback_timeout=10.0)
    times = [k * 1e-3 for k in range(2500)]
    for t in times:
        feed(core, 1, t)
    for now in (2.499, 2.8, 3.2, 3.4990, 3.6):
        expected = sum(1 for t in times if t > now - 1.0)
        assert core.status(now)[0].feedback_rate == expected, now
    assert core.status(2.499)[0].feedback_rate == 1000
