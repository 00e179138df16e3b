"""Cable geometry against finite differences and an explicit hole-to-hole polyline."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from logspiral_ros.model.cable import (Cable, displacement_from_motor_angle, full_curl,
                                       max_displacement, motor_angle_from_displacement)
from logspiral_ros.model.design import load_design

DESIGN = load_design()
CABLE = Cable(DESIGN)


def _random_q(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(DESIGN.lower, DESIGN.upper)


def _hole_polyline_length(q: np.ndarray) -> float:
    """Independent: place every hole in the base frame by chaining 2-D rotations."""
    d, a, lengths = DESIGN.cable_offset, DESIGN.cable_half_gap, DESIGN.length
    points = [np.array([-a[0], d[0]])]          # base hole, in the base frame
    origin, angle = np.zeros(2), 0.0
    for i in range(DESIGN.n):
        angle += q[i]
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        points.append(origin + rot @ [a[i], d[i]])                  # after joint i
        if i + 1 < DESIGN.n:
            points.append(origin + rot @ [lengths[i] - a[i + 1], d[i + 1]])  # before joint i+1
        else:
            points.append(origin + rot @ [lengths[i], d[i]])         # tip anchor
        origin = origin + rot @ [lengths[i], 0.0]
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_length_matches_explicit_hole_polyline(seed):
    q = _random_q(seed)
    assert CABLE.length(q) == pytest.approx(_hole_polyline_length(q), rel=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_moment_arms_are_minus_dl_dq(seed):
    q, h = _random_q(seed), 1e-6
    numeric = np.array([-(CABLE.length(q + h * e) - CABLE.length(q - h * e)) / (2 * h)
                        for e in np.eye(DESIGN.n)])
    np.testing.assert_allclose(CABLE.moment_arms(q), numeric, rtol=1e-7, atol=1e-12)
    slopes = (CABLE.moment_arms(q + h) - CABLE.moment_arms(q - h)) / (2 * h)
    np.testing.assert_allclose(CABLE.moment_arm_slopes(q), slopes, rtol=1e-6)


def test_rest_length_displacement_and_fast_path():
    assert CABLE.rest_length == pytest.approx(CABLE.length(np.zeros(DESIGN.n)))
    assert CABLE.displacement(np.zeros(DESIGN.n)) == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(CABLE.moment_arms(np.zeros(DESIGN.n)), DESIGN.cable_offset)
    q = _random_q(7)
    length, arms, slopes = CABLE.geometry(q)
    assert length == pytest.approx(CABLE.length(q))
    np.testing.assert_allclose(arms, CABLE.moment_arms(q))
    np.testing.assert_allclose(slopes, CABLE.moment_arm_slopes(q))
    # curling any joint pulls cable in
    for i in range(DESIGN.n):
        assert CABLE.displacement(np.eye(DESIGN.n)[i] * DESIGN.upper[i]) > 0.0
    assert max_displacement(DESIGN) == pytest.approx(CABLE.displacement(full_curl(DESIGN)))


def test_torques_from_virtual_work_and_push_rejected():
    q, tension, h = _random_q(3), 4.0, 1e-7
    tau = CABLE.joint_torques(q, tension)
    dq = _random_q(4) - q
    work = tension * -(CABLE.length(q + h * dq) - CABLE.length(q)) / h
    assert tau @ dq == pytest.approx(work, rel=1e-5)
    with pytest.raises(ValueError, match='tension'):
        CABLE.joint_torques(q, -1.0)


def test_motor_angle_and_reflected_inertia():
    r = DESIGN.params.pulley_radius
    assert r == pytest.approx(0.025)
    assert motor_angle_from_displacement(0.025, DESIGN) == pytest.approx(1.0)
    assert displacement_from_motor_angle(motor_angle_from_displacement(0.0123, DESIGN),
                                         DESIGN) == pytest.approx(0.0123)
    # kinetic energy of the rotor, with omega = (cable speed) / r
    q, qd, inertia = _random_q(5), np.random.default_rng(6).normal(size=DESIGN.n), 2e-4
    omega = CABLE.moment_arms(q) @ qd / r
    assert 0.5 * qd @ CABLE.reflected_inertia(q, inertia) @ qd == \
        pytest.approx(0.5 * inertia * omega ** 2)
