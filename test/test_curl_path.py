"""Curl path: closure/diameter mapping, monotonic path, FK consistency, fast splines."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.interpolate import CubicSpline

from logspiral_ros.control.curl_path import CurlPathError, JointEstimator
from logspiral_ros.control.spline import FastSpline
from logspiral_ros.model.kinematics import batch_tip, geometric_fk, wrap_configuration
from logspiral_ros.model.statics import QuasiStatic


# --- FastSpline against scipy ------------------------------------------------------------------
_X = np.sort(np.random.default_rng(3).uniform(0.0, 2.0, 30))
_SCALAR = CubicSpline(_X, np.sin(3 * _X))
_VECTOR = CubicSpline(_X, np.c_[np.cos(_X), _X ** 2])


@settings(max_examples=200, deadline=None)
@given(st.floats(-0.5, 2.5), st.sampled_from([0, 1, 2]))
def test_fast_spline_equals_scipy(x, nu):
    assert FastSpline(_SCALAR)(x, nu) == pytest.approx(float(_SCALAR(x, nu)), rel=1e-9,
                                                       abs=1e-9)
    np.testing.assert_allclose(FastSpline(_VECTOR)(x, nu), _VECTOR(x, nu), rtol=1e-9,
                               atol=1e-9)


def test_fast_spline_rejects_third_derivative():
    with pytest.raises(ValueError, match='nu'):
        FastSpline(_SCALAR)(1.0, 3)


# --- the path ------------------------------------------------------------------------------------
def test_path_is_monotonic_and_invertible(path):
    xs = np.linspace(0.0, path.x_max, 2001)
    ps = np.array([path.p_of_x(x) for x in xs])
    assert ps[0] == pytest.approx(0.0, abs=1e-9)
    assert ps[-1] == pytest.approx(path.p_max, rel=1e-9)
    assert np.all(np.diff(ps) > 0.0)
    assert all(path.dp_dx(x) > 0.0 for x in xs[::50])
    back = np.array([path.x_of_p(p) for p in ps])
    # two separate spline fits: within 5 um of cable (0.2 encoder count on the drum)
    np.testing.assert_allclose(back, xs, atol=5e-6)
    assert path.p_of_x(-0.01) == pytest.approx(0.0, abs=1e-9)       # slack cable: straight
    assert path.p_of_x(path.x_max + 0.01) == pytest.approx(path.p_max)


def test_tip_matches_fk_of_an_independent_statics_solve(path):
    design = path.design
    assert np.allclose(path.tip_of_p(0.0), geometric_fk(design, np.zeros(design.n))[-1],
                       atol=1e-9)
    statics = QuasiStatic(design)
    for closure in (0.1, 0.37, 0.66, 0.93):
        p = closure * path.p_max
        eq = statics.solve_displacement(path.x_of_p(p), warm_start=False)
        tip = batch_tip(design, eq.q[None])[0]
        assert np.linalg.norm(tip - path.tip_of_p(p)) < 1e-4           # 0.1 mm
        assert path.tension_of_p(p) == pytest.approx(eq.tension, rel=1e-3, abs=1e-4)


def test_p_is_the_arc_length_of_the_tip(path):
    ps = np.linspace(0.0, path.p_max, 3001)
    tips = np.array([path.tip_of_p(p) for p in ps])
    arc = np.linalg.norm(np.diff(tips, axis=0), axis=1).sum()
    assert arc == pytest.approx(path.p_max, rel=2e-3)
    assert np.linalg.norm(tips[-1] - tips[0]) < path.p_max


def test_closure_mapping(path):
    for c in (0.0, 0.25, 0.5, 1.0):
        assert path.closure_to_p(c) == pytest.approx(c * path.p_max)
        assert path.p_to_closure(path.closure_to_p(c)) == pytest.approx(c)
    for bad in (-0.01, 1.01, float('nan')):
        with pytest.raises(CurlPathError, match='closure'):
            path.closure_to_p(bad)
    assert path.p_to_closure(2 * path.p_max) == 1.0


def test_model_terms_are_consistent(path):
    for closure in (0.1, 0.5, 0.9):
        p = closure * path.p_max
        terms = path.model_terms(p)
        assert terms.dx_dp * path.dp_dx(path.x_of_p(p)) == pytest.approx(1.0, rel=1e-3)
        drum = path.rotor_inertia / path.cable.pulley_radius ** 2
        assert terms.mass > drum
        assert terms.tension == pytest.approx(path.tension_of_p(p))


# --- diameter -> closure ------------------------------------------------------------
def test_wrap_closure_decreases_with_diameter(path):
    diameters = [0.02, 0.03, 0.04, 0.05, 0.06]
    closures = [path.wrap_closure(d) for d in diameters]
    assert all(0.0 < c <= 1.0 for c in closures)
    assert all(a > b for a, b in zip(closures, closures[1:]))


def test_wrap_configuration_is_conformal(path):
    design = path.design
    for diameter in (0.02, 0.04, 0.06):
        q = wrap_configuration(path.design, diameter)
        free = q < design.upper - 1e-12
        # joint i turns by l_i / (R + w_i / 2): the segment axis on a circle around the object
        arc = q[free] * (0.5 * diameter + 0.5 * design.width[free])
        np.testing.assert_allclose(arc, design.length[free], rtol=1e-12)
        assert np.all(q <= design.upper)
        closure = path.wrap_closure(diameter)
        assert path.x_of_p(closure * path.p_max) == pytest.approx(
            path.cable.displacement(q), rel=1e-6, abs=1e-9)


def test_wrap_rejects_bad_diameters(path):
    for bad in (0.0, -0.04, float('inf'), float('nan')):
        with pytest.raises(CurlPathError, match='diameter'):
            path.wrap_closure(bad)


# --- motor angle -> joints -----------------------------------------------------------
def test_joint_estimator_inverts_the_cable_stretch(path):
    design = path.design
    k_c = design.params.cable_stiffness
    est = JointEstimator(design)
    statics = QuasiStatic(design)
    for closure in (0.0, 0.3, 0.8):
        x = path.x_of_p(closure * path.p_max)
        eq = statics.solve_displacement(x, warm_start=False)
        angle = (x + eq.tension / k_c) / design.params.pulley_radius   # drum = x + stretch
        np.testing.assert_allclose(est.estimate(angle), eq.q, atol=1e-6)
    assert np.allclose(est.estimate(-1.0), 0.0)                          # slack: straight
