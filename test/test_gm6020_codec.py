"""GM6020 codec, ID planning, unwrapping and units (hypothesis property tests)."""
import math
import struct

import pytest
from hypothesis import given, settings, strategies as st

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.gm6020 import Calibration, Feedback, Mode

motor_ids = st.integers(1, 7)


@given(st.dictionaries(motor_ids, st.floats(-3.0, 3.0), min_size=1),
       st.sampled_from(list(Mode)))
def test_command_round_trip_within_one_count(amps, mode):
    raw = {m: gm6020.amps_to_raw(a) for m, a in amps.items()}
    frames = gm6020.encode_commands(mode, raw)
    decoded = {}
    for can_id, data in frames:
        assert len(data) == 8
        got_mode, values = gm6020.decode_command(can_id, data)
        assert got_mode is mode
        decoded.update(values)
    for m, a in amps.items():
        # 16384 counts = 3 A, independent of the codec's helpers
        assert abs(decoded[m] - a * 16384 / 3.0) <= 1.0
    assert all(v == 0 for m, v in decoded.items() if m not in amps)


def test_frame_layout_by_hand():
    frames = dict(gm6020.encode_commands(Mode.CURRENT, {1: 1000, 3: -2, 6: 16384}))
    assert frames[0x1FE] == struct.pack('>4h', 1000, 0, -2, 0)
    assert frames[0x2FE] == struct.pack('>4h', 0, 16384, 0, 0)
    volts = dict(gm6020.encode_commands(Mode.VOLTAGE, {5: -25000}))
    assert volts == {0x2FF: struct.pack('>4h', -25000, 0, 0, 0)}


@given(motor_ids, st.integers(0, 8191), st.integers(-32768, 32767),
       st.integers(-32768, 32767), st.integers(0, 255))
def test_feedback_round_trip(motor_id, angle, rpm, current, temperature):
    fb = Feedback(motor_id, angle, rpm, current, temperature)
    can_id, data = gm6020.encode_feedback(fb)
    assert can_id == 0x204 + motor_id and len(data) == 8
    assert gm6020.decode_feedback(can_id, data) == fb


@settings(max_examples=500)
@given(st.integers(0, 0x7FF), st.binary(max_size=12), st.booleans())
def test_random_frames_never_raise(can_id, data, extended):
    fb = gm6020.decode_feedback(can_id, data, extended)
    if fb is not None:
        assert 0x205 <= can_id <= 0x20B and len(data) == 8 and not extended
        assert 0 <= fb.angle < 8192
    gm6020.decode_command(can_id, data)


def test_malformed_feedback_is_rejected():
    good = gm6020.encode_feedback(Feedback(1, 100, 0, 0, 30))[1]
    assert gm6020.decode_feedback(0x205, good[:7]) is None          # wrong DLC
    assert gm6020.decode_feedback(0x20C, good) is None              # unknown ID
    assert gm6020.decode_feedback(0x205, b'\x20\x00' + good[2:]) is None   # angle 8192
    assert gm6020.decode_feedback(0x205, good, is_extended=True) is None
    assert gm6020.decode_feedback(0x205, None) is None


def test_id_plan_rejects_bad_duplicate_and_colliding_ids():
    gm6020.check_motor_ids([1, 4, 5, 7], Mode.CURRENT)
    for bad in ([0], [8], [1, 1], [True]):
        with pytest.raises(gm6020.ProtocolError):
            gm6020.check_motor_ids(bad, Mode.CURRENT)
    with pytest.raises(gm6020.ProtocolError, match='0x206'):
        gm6020.check_motor_ids([2], Mode.CURRENT, reserved_can_ids=[0x206])   # a C620 id 6
    with pytest.raises(gm6020.ProtocolError, match='0x1FF'):
        gm6020.check_motor_ids([3], Mode.VOLTAGE, reserved_can_ids=[0x1FF])
    assert gm6020.command_ids(Mode.CURRENT, [1, 2, 6]) == [0x1FE, 0x2FE]


# --- unwrapping -------------------------------------------------------------------
LIMIT = 0.5 / (320 / 60)     # half a turn at 320 rpm, s


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 8191), st.lists(
    st.tuples(st.floats(-320, 320), st.floats(1e-4, LIMIT * 0.999)), min_size=1, max_size=60))
def test_unwrap_exact_below_ambiguity_limit(start, steps):
    u = gm6020.Unwrapper()
    true = float(start)
    t = 0.0
    counts, flagged = u.update(start, 0, t)
    offset = counts - start          # the unwrapper's choice of starting turn
    for rpm, gap in steps:
        true += rpm / 60 * 8192 * gap
        t += gap
        counts, flagged = u.update(round(true) % 8192, round(rpm), t)
        assert not flagged
        assert abs(counts - offset - true) <= 1.0


@given(st.floats(LIMIT * 1.01, 2.0),
       st.floats(-320, 320).filter(lambda r: abs(r) > gm6020.REST_RPM + 0.5))
def test_unwrap_flags_larger_gaps(gap, rpm):
    u = gm6020.Unwrapper()
    u.update(0, round(rpm), 0.0)
    true = rpm / 60 * 8192 * gap
    counts, flagged = u.update(round(true) % 8192, round(rpm), gap)
    assert flagged
    # at a constant speed the rpm field still recovers the turn count
    assert abs(counts - true) <= 8192 * abs(rpm - round(rpm)) / 60 * gap + 1.0


def test_unwrap_starts_near_zero_offset():
    cal = Calibration(zero_offset=6.0)
    u = gm6020.Unwrapper(center=cal.zero_counts())
    counts, _ = u.update(100, 0, 0.0)            # just past encoder zero = 6.36 rad from 0
    assert abs(cal.position(counts) - (2 * math.pi * (8192 + 100) / 8192 - 6.0)) < 1e-9


@given(st.sampled_from([1, -1]), st.floats(-3, 3), st.integers(-20000, 20000),
       st.integers(-300, 300), st.integers(-16384, 16384), st.floats(0.5, 1.0))
def test_units_at_the_edge(direction, offset, counts, rpm, current, kt):
    cal = Calibration(direction, offset, kt)
    assert cal.position(counts) == pytest.approx(direction * (counts / 8192 * 2 * math.pi - offset))
    assert cal.velocity(rpm) == pytest.approx(direction * rpm * math.pi / 30)
    assert cal.effort(current) == pytest.approx(direction * current * 3 / 16384 * kt)
    effort = cal.effort(current)
    assert cal.current_for(effort) == pytest.approx(current * 3 / 16384, abs=1e-12)


@given(st.floats(0.0, 1.0), st.integers(-2047, 2047), st.integers(-10, 10))
def test_a_long_gap_at_rest_is_not_flagged(share, moved, rpm):
    """At rest or creeping (up to 10 rpm: the controller's start tightens a slack cable at
    2-3 rpm) on both sides of the gap, within a quarter turn, and a gap short enough that
    such a creep covers at most a quarter turn: nearest wrap, no flag."""
    longest = 0.25 / ((abs(rpm) + 1) / 60)
    gap = LIMIT * 1.01 + share * (longest - LIMIT * 1.01)
    u = gm6020.Unwrapper()
    u.update(3000, rpm, 0.0)
    counts, flagged = u.update((3000 + moved) % 8192, rpm, gap)
    assert not flagged and counts == 3000 + moved


def test_a_long_gap_of_steady_creep_that_can_hide_a_turn_is_flagged():
    # 10 rpm for 4.5 s is 0.75 turn, which reads as -0.25 turn by the nearest wrap
    u = gm6020.Unwrapper()
    u.update(0, 10, 0.0)
    true = round(10 / 60 * 8192 * 4.5)
    counts, flagged = u.update(true % 8192, 10, 4.5)
    assert flagged and counts == true          # the speed field gives the turn count


def test_a_long_gap_near_half_a_turn_at_rest_is_still_flagged():
    u = gm6020.Unwrapper()
    u.update(0, 0, 0.0)
    assert u.update(4000, 0, 0.2)[1]
