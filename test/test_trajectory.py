"""Quintic references: boundary conditions, limits, smooth replanning."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from logspiral_ros.control.trajectory import Limits, Reference, plan, quintic

finite = st.floats(-1.0, 1.0, allow_nan=False)


def _numeric_derivative(segment, t, dt=1e-6):
    return (segment.sample(t + dt)[0] - segment.sample(t - dt)[0]) / (2 * dt)


@settings(max_examples=60, deadline=None)
@given(p0=finite, v0=finite, a0=finite, p1=finite, duration=st.floats(0.05, 5.0))
def test_quintic_meets_both_ends(p0, v0, a0, p1, duration):
    seg = quintic(1.0, duration, p0, v0, a0, p1)
    c = np.array(seg.coeffs)[::-1]
    tau = duration
    assert np.polyval(c, 0.0) == pytest.approx(p0, abs=1e-12)
    assert np.polyval(np.polyder(c), 0.0) == pytest.approx(v0, abs=1e-12)
    assert np.polyval(np.polyder(c, 2), 0.0) == pytest.approx(a0, abs=1e-12)
    scale = 1 + abs(p0) + abs(v0) * tau + abs(a0) * tau * tau
    assert np.polyval(c, tau) == pytest.approx(p1, abs=1e-9 * scale)
    assert abs(np.polyval(np.polyder(c), tau)) < 1e-8 * scale / tau
    assert abs(np.polyval(np.polyder(c, 2), tau)) < 1e-7 * scale / tau ** 2


def test_rest_to_rest_is_minimum_jerk():
    # Independent closed form: p = p0 + D (10 u^3 - 15 u^4 + 6 u^5), u = t/T.
    seg = quintic(0.0, 2.0, 0.1, 0.0, 0.0, 0.4)
    for t in np.linspace(0.0, 2.0, 17):
        u = t / 2.0
        expected = 0.1 + 0.3 * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
        assert seg.sample(t)[0] == pytest.approx(expected, abs=1e-12)
        if 0.0 < t < 2.0:
            assert seg.sample(t)[1] == pytest.approx(_numeric_derivative(seg, t), abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(p0=finite, p1=finite, v0=st.floats(-0.3, 0.3), vmax=st.floats(0.05, 2.0),
       amax=st.floats(0.1, 10.0))
def test_plan_respects_limits(p0, p1, v0, vmax, amax):
    limits = Limits(max_velocity=vmax, max_acceleration=amax, min_duration=0.1,
                    max_duration=1000.0)
    v0 = max(min(v0, 0.9 * vmax), -0.9 * vmax)
    seg = plan(0.0, p0, v0, 0.0, p1, limits)
    ts = np.linspace(0.0, seg.duration, 2001)
    samples = np.array([seg.sample(t) for t in ts])
    assert np.abs(samples[:, 1]).max() <= vmax * 1.01
    assert np.abs(samples[:, 2]).max() <= amax * 1.01 or seg.duration >= limits.max_duration
    assert seg.duration >= 0.1
    assert seg.sample(seg.end_time + 1.0) == (pytest.approx(p1), 0.0, 0.0)


def test_rest_to_rest_duration_is_the_tightest_limit():
    limits = Limits(max_velocity=0.2, max_acceleration=100.0)
    seg = plan(0.0, 0.0, 0.0, 0.0, 0.3, limits)
    # velocity-limited: the peak velocity 15/8 D/T equals the limit (within the 2 % search step)
    assert 15 / 8 * 0.3 / seg.duration == pytest.approx(0.2, rel=0.03)
    limits = Limits(max_velocity=100.0, max_acceleration=0.5)
    seg = plan(0.0, 0.0, 0.0, 0.0, 0.3, limits)
    assert 10 / math.sqrt(3) * 0.3 / seg.duration ** 2 == pytest.approx(0.5, rel=0.05)


def test_replanning_mid_motion_is_continuous():
    ref = Reference(Limits(max_velocity=0.3, max_acceleration=2.0, min_duration=0.5))
    ref.command(0.0, 0.2)
    t_switch = 0.4
    before = ref.sample(t_switch)
    ref.command(t_switch, -0.1)
    after = ref.sample(t_switch)
    assert after == pytest.approx(before, abs=1e-12)
    assert ref.goal == pytest.approx(-0.1)
    assert not ref.done(t_switch + 0.01)
    assert ref.done(ref.segment.end_time)


def test_hold_jumps_to_rest():
    ref = Reference(Limits(0.1, 1.0))
    ref.command(0.0, 1.0)
    ref.hold(0.5, 0.25)
    assert ref.sample(0.6) == (0.25, 0.0, 0.0)


@pytest.mark.parametrize('field, value', [('max_velocity', 0.0), ('max_acceleration', math.nan),
                                          ('min_duration', -1.0)])
def test_bad_limits_are_rejected(field, value):
    kwargs = dict(max_velocity=1.0, max_acceleration=1.0, min_duration=0.0)
    kwargs[field] = value
    with pytest.raises(ValueError, match=field):
        Limits(**kwargs)
