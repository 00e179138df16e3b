"""Friction: the capstan loss of the cable in its holes (model.cable, model.statics,
sim.plant) and the shaft's dry friction; hysteresis loops and the frictionless limit."""
import math

import numpy as np
import pytest

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import DesignError, derive, load_params, params_from_dict, \
    params_to_yaml_dict
from logspiral_ros.model.kinematics import geometric_fk
from logspiral_ros.model.statics import QuasiStatic, StaticsError
from logspiral_ros.sim.plant import GripperPlant, plant_options_from_dict

PARAMS = load_params()
R = PARAMS.pulley_radius


def _design(mu: float):
    return derive(PARAMS.replace(cable_friction=mu))


def _polyline_wraps(design, q: np.ndarray) -> np.ndarray:
    """Independent of Cable.wraps: the holes placed in the base frame by the FK, the
    unsigned turning angle at every hole summed from the base up to the first hole of
    each span (the cable enters the base hole along +x)."""
    origins, angles = geometric_fk(design, q), np.cumsum(q)
    a, d, n = design.cable_half_gap, design.cable_offset, design.n

    def place(i, local):
        c, s = math.cos(angles[i]), math.sin(angles[i])
        return origins[i] + np.array([c * local[0] - s * local[1], s * local[0] + c * local[1]])
    points = [np.array([-a[0], d[0]])]   # base hole, in the mount (base frame)
    for i in range(n):
        points.append(place(i, (a[i], d[i])))
        far = (design.length[i] - a[i + 1], d[i + 1]) if i + 1 < n \
            else (design.length[i], d[i])
        points.append(place(i, far))
    points = np.array(points)
    directions = np.vstack([[1.0, 0.0], np.diff(points, axis=0)])
    heading = np.arctan2(directions[:, 1], directions[:, 0])
    turns = np.abs(np.angle(np.exp(1j * np.diff(heading))))[:-1]   # all holes, not the anchor
    cumulative = np.cumsum(turns)
    return cumulative[0::2]                        # span i starts at point 2i


@pytest.mark.unit
@pytest.mark.parametrize('seed', [0, 1])
def test_wrap_angles_match_the_cable_polyline_and_their_jacobian(seed):
    design = _design(0.2)
    cable = Cable(design)
    q = np.random.default_rng(seed).uniform(0.0, design.params.dtheta, design.n)
    theta, jac = cable.wraps(q)
    np.testing.assert_allclose(theta, _polyline_wraps(design, q), atol=1e-12)
    eps = 1e-7
    numeric = np.array([(cable.wraps(q + eps * e)[0] - cable.wraps(q - eps * e)[0]) / (2 * eps)
                        for e in np.eye(design.n)]).T
    np.testing.assert_allclose(jac, numeric, atol=1e-6)
    f, df_dq, df_ds = cable.tension_factors(q, 0.7)
    np.testing.assert_allclose(f, np.exp(-0.7 * 0.2 * theta), rtol=1e-14)
    assert np.all(np.diff(f) < 0.0)                # tension falls along the routing
    numeric_s = (cable.tension_factors(q, 0.7 + eps)[0]
                 - cable.tension_factors(q, 0.7 - eps)[0]) / (2 * eps)
    np.testing.assert_allclose(df_ds, numeric_s, rtol=1e-6)


@pytest.mark.unit
def test_friction_coefficient_is_a_validated_design_parameter():
    values = params_to_yaml_dict(PARAMS)
    assert params_from_dict({**values, 'cable_friction_coefficient': 0.25}).cable_friction == 0.25
    for bad in (-0.1, 2.5, float('nan')):
        with pytest.raises(DesignError, match='gripper.cable_friction_coefficient'):
            params_from_dict({**values, 'cable_friction_coefficient': bad})
    options = plant_options_from_dict({'motor_coulomb_nm': 0.02, 'friction_velocity_m_s': 2e-4})
    assert options == {'motor_coulomb': 0.02, 'friction_velocity': 2e-4}
    with pytest.raises(ValueError, match='friction_velocity'):
        GripperPlant(derive(PARAMS), friction_velocity=0.0)


@pytest.mark.unit
def test_zero_friction_branches_are_exactly_the_frictionless_model():
    solver = QuasiStatic(_design(0.0))
    for tension in (0.5, 3.0, 9.0):
        plain = solver.solve_tension(tension, warm_start=False)
        for slide in (-1.0, 1.0):
            branch = solver.solve_tension(tension, warm_start=False, slide=slide)
            np.testing.assert_array_equal(branch.q, plain.q)
    with pytest.raises(StaticsError, match='slide'):
        solver.solve_tension(1.0, slide=1.5)


@pytest.mark.unit
def test_a_vanishing_coefficient_on_the_friction_path_converges_to_frictionless():
    plain, tiny = QuasiStatic(_design(0.0)), QuasiStatic(_design(1e-12))
    for x in (0.01, 0.05, 0.085):
        a, b = plain.solve_displacement(x), tiny.solve_displacement(x, slide=1.0)
        np.testing.assert_allclose(b.q, a.q, atol=1e-9)
        assert b.tension == pytest.approx(a.tension, rel=1e-9)
    plants = [GripperPlant(_design(mu)) for mu in (0.0, 1e-12)]
    states = [[p.step(1e-3, 0.2 * min(1.0, k / 300)) for k in range(600)][-1] for p in plants]
    np.testing.assert_allclose(states[1].q, states[0].q, atol=1e-9)


def _static_loop(mu: float, tensions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    solver = QuasiStatic(_design(mu))
    up = np.array([solver.solve_tension(t, slide=1.0).displacement for t in tensions])
    down = np.array([solver.solve_tension(t, slide=-1.0).displacement for t in tensions])
    return up, down


@pytest.mark.unit
def test_static_hysteresis_branches_bracket_frictionless_and_the_loop_grows_with_mu():
    tensions = np.linspace(0.2, 9.5, 40)
    plain, _ = _static_loop(0.0, tensions)
    areas = []
    for mu in (0.05, 0.1, 0.2):
        up, down = _static_loop(mu, tensions)
        assert np.all(up < plain) and np.all(down > plain)     # curl lags, uncurl leads
        areas.append(np.trapezoid(down - up, tensions))
    assert areas[0] > 0.0 and np.all(np.diff(areas) > 0.0)
    # equilibrium with friction: every free joint balances K q + G = G_c f T
    design = _design(0.2)
    solver = QuasiStatic(design)
    eq = solver.solve_tension(4.0, slide=1.0)
    f = Cable(design).tension_factors(eq.q, 1.0)[0]
    free = (eq.q > design.lower + 1e-9) & (eq.q < design.upper - 1e-9)
    residual = solver.dynamics.elastic(eq.q) + solver.dynamics.gravity(eq.q) \
        - Cable(design).moment_arms(eq.q) * f * 4.0
    assert free.sum() > 3 and np.max(np.abs(residual[free] / design.stiffness[free])) < 1e-9


def _plant_ramp(mu: float, peak: float = 8.0, seconds: float = 8.0):
    """Tension ramp 0.2 N -> peak -> 0.2 N through the motor torque; (T, x) per ms."""
    plant = GripperPlant(_design(mu))
    cable = Cable(plant.design)
    half = seconds / 2
    samples = []
    for k in range(round(seconds / 1e-3)):
        t = k * 1e-3
        tension = 0.2 + (peak - 0.2) * (t / half if t < half else (seconds - t) / half)
        state = plant.step(1e-3, R * tension)
        samples.append((state.tension, cable.displacement(state.q), t < half))
    return np.array(samples)


@pytest.mark.slow
def test_plant_ramps_follow_the_static_branches_and_the_loop_grows_with_mu():
    areas = []
    for mu in (0.0, 0.1, 0.2):
        data = _plant_ramp(mu)
        solver = QuasiStatic(_design(mu))
        rising = data[:, 2] == 1.0
        # away from the turning points (where the sliding direction reverses)
        for mask, slide in ((rising, 1.0), (~rising, -1.0)):
            rows = data[mask][500:-1500:250]
            expected = [solver.solve_tension(t, slide=slide).displacement for t in rows[:, 0]]
            # within 3 mm: the joints snap onto their stops one by one (dynamics)
            np.testing.assert_allclose(rows[:, 1], expected, atol=3e-3)
        grid = np.linspace(1.0, 7.0, 30)
        up = np.interp(grid, data[rising, 0], data[rising, 1])
        falling = data[~rising][::-1]
        down = np.interp(grid, falling[:, 0], falling[:, 1])
        static_up, static_down = _static_loop(mu, grid)
        areas.append((np.trapezoid(down - up, grid),
                      np.trapezoid(static_down - static_up, grid)))
    # the ramp's own (damping) loop plus the friction loop of the static branches
    dynamic = areas[0][0]
    for plant_area, static_area in areas[1:]:
        assert plant_area - dynamic == pytest.approx(static_area, rel=0.1)
    assert 0.0 < dynamic < areas[1][0] < areas[2][0]


@pytest.mark.unit
def test_shaft_coulomb_friction_holds_below_and_slips_above_its_torque():
    design = derive(PARAMS)
    coulomb = 0.02
    for command, expected in ((0.5 * coulomb, 0.0), (2.0 * coulomb, coulomb)):
        plant = GripperPlant(design, motor_coulomb=coulomb)
        plant.reset(motor_angle=-5.0)       # cable slack: the bare rotor
        state = [plant.step(1e-3, command) for _ in range(200)][-1]
        if expected == 0.0:
            assert abs(state.motor_velocity) < plant.options.friction_velocity / R   # creeps
        else:
            accel = (command - coulomb) / plant.motor.rotor_inertia
            # (the regularised breakaway costs a few steps)
            assert state.motor_velocity == pytest.approx(accel * 0.2, rel=0.02)
