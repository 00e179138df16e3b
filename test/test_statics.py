"""Quasi-static solver: equilibrium conditions, an independent energy minimisation,
coverage of the whole displacement range, curl order and errors (its speed is a benchmark,
bench/bench_dynamics.py, not a timed test)."""

import numpy as np
import pytest
from scipy.optimize import minimize

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import load_design
from logspiral_ros.model.statics import QuasiStatic, StaticsError

DESIGN = load_design()
CABLE = Cable(DESIGN)
SOLVER = QuasiStatic(DESIGN)
G = DESIGN.params.gravity


def _potential(q: np.ndarray) -> float:
    """Independent of Pinocchio: hinge energy + m g y of every COM from 2-D chaining."""
    angles = np.cumsum(q)
    steps = DESIGN.length[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    origins = np.vstack([np.zeros(2), np.cumsum(steps, axis=0)[:-1]])
    com_y = origins[:, 1] + np.sin(angles) * DESIGN.com[:, 0] + np.cos(angles) * DESIGN.com[:, 1]
    return 0.5 * np.sum(DESIGN.stiffness * q * q) + G * np.sum(DESIGN.mass * com_y)


def _check_equilibrium(eq, x):
    lo, hi = DESIGN.lower, DESIGN.upper
    assert np.all(eq.q >= lo - 1e-12) and np.all(eq.q <= hi + 1e-12)
    assert CABLE.displacement(eq.q) == pytest.approx(x, abs=1e-10)
    assert eq.tension >= 0.0
    lam = eq.contact
    scale = DESIGN.stiffness                  # torque per rad: residuals in rad
    free = (eq.q > lo + 1e-9) & (eq.q < hi - 1e-9)
    assert np.all(np.abs(lam[free]) / scale[free] < 1e-8)
    assert np.all(lam[eq.q <= lo + 1e-9] / scale[eq.q <= lo + 1e-9] > -1e-8)   # back stop pushes
    assert np.all(lam[eq.q >= hi - 1e-9] / scale[eq.q >= hi - 1e-9] < 1e-8)    # curl stop pushes


@pytest.mark.parametrize('fraction', [0.05, 0.3, 0.6, 0.9])
def test_matches_independent_energy_minimisation(fraction):
    x = fraction * SOLVER.max_displacement
    eq = SOLVER.solve_displacement(x, warm_start=False)
    _check_equilibrium(eq, x)
    result = minimize(   # objective in 10 mJ, constraint in mm: both of order one
        lambda q: 100.0 * _potential(q), np.full(DESIGN.n, 0.5 * DESIGN.upper[0] * fraction),
        method='SLSQP', bounds=list(zip(DESIGN.lower, DESIGN.upper)),
        constraints=[{'type': 'eq', 'fun': lambda q: (CABLE.displacement(q) - x) * 1e3}],
        options={'ftol': 1e-12, 'maxiter': 1000})
    assert result.status in (0, 8)            # 8: converged to rounding ("precision loss")
    assert CABLE.displacement(result.x) == pytest.approx(x, abs=1e-9)
    np.testing.assert_allclose(eq.q, result.x, atol=1e-5)
    assert _potential(eq.q) <= result.fun / 100.0 + 1e-10


def test_whole_range_converges_warm_and_cold_and_curls_from_the_tip():
    solver = QuasiStatic(DESIGN)
    xs = np.linspace(0.0, solver.max_displacement, 121)
    previous = None
    for x in xs:
        for warm in (True, False):
            eq = solver.solve_displacement(float(x), warm_start=warm)
            _check_equilibrium(eq, x)
        closed = eq.q >= DESIGN.upper - 1e-9
        # the joints on their curl stop are always a tip-side block
        if closed.any():
            assert np.all(closed[np.argmax(closed):])
        moving = eq.q > 1e-9
        if moving.any():                      # the bent part is a tip-side block too
            assert np.all(moving[np.argmax(moving):])
        if previous is not None:              # more cable in -> more tension
            assert eq.tension >= previous.tension - 1e-9
        previous = eq
    first = solver.solve_displacement(0.02 * solver.max_displacement)
    assert first.q[-1] > 0.0 and first.q[0] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(previous.q, DESIGN.upper)
    assert previous.tension == pytest.approx(solver.full_curl_tension)


def test_tension_inverse_round_trip():
    solver = QuasiStatic(DESIGN)
    for tension in (0.3, 1.0, 4.0, 9.0):
        eq = solver.solve_tension(tension, warm_start=False)
        back = solver.solve_displacement(eq.displacement, warm_start=False)
        np.testing.assert_allclose(back.q, eq.q, atol=1e-8)
        assert back.tension == pytest.approx(tension, rel=1e-6)
    assert np.allclose(solver.solve_tension(0.0).q, 0.0)
    assert np.allclose(solver.solve_tension(2 * solver.full_curl_tension).q, DESIGN.upper)


@pytest.mark.parametrize('bad', [-1e-3, 1.0, float('nan'), float('inf')])
def test_out_of_range_displacement_is_an_error_naming_the_argument(bad):
    with pytest.raises(StaticsError, match=r'displacement: must be in \[0, '):
        SOLVER.solve_displacement(bad)


def test_clamp_option_clips_finite_input_only():
    solver = QuasiStatic(DESIGN)
    assert np.allclose(solver.solve_displacement(1.0, clamp=True).q, DESIGN.upper)
    assert np.allclose(solver.solve_displacement(-0.01, clamp=True).q, 0.0)
    with pytest.raises(StaticsError, match='displacement'):
        solver.solve_displacement(float('nan'), clamp=True)


@pytest.mark.parametrize('bad', [-0.1, float('nan')])
def test_bad_tension_is_an_error(bad):
    with pytest.raises(StaticsError, match='tension'):
        SOLVER.solve_tension(bad)


def test_non_convergence_raises_instead_of_answering():
    # an unreachable tolerance: every stage (Newton, continuation, minimisation) fails
    crippled = QuasiStatic(DESIGN, tolerance=1e-30, max_iterations=3, continuation_steps=2)
    with pytest.raises(StaticsError, match='no equilibrium'):
        crippled.solve_displacement(0.5 * crippled.max_displacement, warm_start=False)
    with pytest.raises(StaticsError, match='no equilibrium'):
        crippled.solve_tension(2.0, warm_start=False)
    assert isinstance(StaticsError('x'), RuntimeError)
