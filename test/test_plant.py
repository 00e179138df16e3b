"""Simulated plant: statics, release, damping, slack cable, motor limits, obstacle."""
import dataclasses
import math

import numpy as np
import pytest

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import load_design
from logspiral_ros.model.motor import GM6020
from logspiral_ros.model.statics import QuasiStatic
from logspiral_ros.sim.plant import (Cylinder, GripperPlant, PlantOptions, PlantState,
                                     plant_options_from_dict,
                                     segment_contacts)

DESIGN = load_design()
R = DESIGN.params.pulley_radius
DT = 1e-3          # the control rate the emulator drives the plant at


def _run(plant, seconds, torque, observe=None):
    state = plant.state
    for _ in range(round(seconds / DT)):
        state = plant.step(DT, torque)
        if observe is not None:
            observe(state)
    return state


@pytest.mark.parametrize('tension', [3.0, 10.0])
def test_constant_tension_settles_on_the_quasi_static_equilibrium(tension):
    plant = GripperPlant(DESIGN)
    state = _run(plant, 5.0, tension * R)      # motor at rest: r T = motor torque
    expected = QuasiStatic(DESIGN).solve_tension(tension, warm_start=False)
    assert isinstance(state, PlantState)
    assert state.tension == pytest.approx(tension, rel=1e-4)
    np.testing.assert_allclose(state.q, expected.q, atol=1e-4)
    stretch = tension / plant.cable_stiffness          # the cable spring
    assert state.motor_angle * R == pytest.approx(expected.displacement + stretch, abs=1e-6)


def test_releasing_the_cable_uncurls_to_straight_and_energy_only_decreases():
    expected = QuasiStatic(DESIGN).solve_tension(6.0)
    plant = GripperPlant(DESIGN)
    plant.reset(q=expected.q, motor_angle=expected.displacement / R)
    energies, tensions = [plant.energy()], []

    def observe(state):
        energies.append(plant.energy())
        tensions.append(state.tension)
    state = _run(plant, 3.0, 0.0, observe)
    assert np.max(np.abs(state.q)) < 1e-3
    assert np.all(np.diff(energies) <= 1e-12 * energies[0])
    assert energies[-1] < energies[0]
    assert min(tensions) >= 0.0


def test_unforced_chain_with_slack_cable_loses_energy_monotonically():
    plant = GripperPlant(DESIGN)
    plant.reset(q=np.full(DESIGN.n, 0.3), motor_angle=-1.0)   # cable far from taut
    energies = [plant.energy()]
    state = _run(plant, 2.0, 0.0, lambda s: energies.append(plant.energy()))
    assert np.all(np.diff(energies) <= 1e-12 * energies[0])
    assert state.tension == 0.0 and state.motor_angle == pytest.approx(-1.0)
    assert np.max(np.abs(state.q)) < 1e-3


def test_slack_cable_never_pushes():
    plant = GripperPlant(DESIGN)
    plant.reset(motor_angle=-0.5)            # unwound: slack
    state = _run(plant, 0.3, -0.5)           # drive it further out
    assert state.tension == 0.0 and state.cable_stretch < 0.0
    assert np.max(np.abs(state.q)) < 1e-4    # the chain did not move
    assert state.motor_velocity < 0.0


def test_motor_torque_and_speed_limits():
    plant = GripperPlant(DESIGN)
    plant.reset(motor_angle=-200.0)          # lots of slack: free spin under full command
    peak = []
    state = _run(plant, 1.0, 10.0, lambda s: peak.append((s.motor_torque, s.motor_velocity)))
    torques, speeds = np.array(peak).T
    assert np.max(np.abs(torques)) <= GM6020.continuous_torque + 1e-12
    assert torques[0] == pytest.approx(GM6020.continuous_torque)
    assert np.max(speeds) <= GM6020.no_load_speed * (1 + 1e-9)
    assert state.motor_velocity == pytest.approx(320 * 2 * math.pi / 60, rel=1e-3)


def test_full_curl_and_release_cycle_is_stable_at_1_khz():
    plant = GripperPlant(DESIGN)
    lo, hi, worst = DESIGN.lower, DESIGN.upper, [0.0]

    def observe(state):
        assert np.all(np.isfinite(state.q)) and np.isfinite(state.motor_velocity)
        worst[0] = max(worst[0], np.max(state.q - hi), np.max(lo - state.q))
    state = _run(plant, 1.5, GM6020.continuous_torque, observe)
    np.testing.assert_allclose(state.q, hi, atol=1e-4)       # fully curled
    _run(plant, 1.5, -0.05, observe)
    assert worst[0] < 5e-3                                   # stiff stops: < 0.3 deg overlap
    assert np.max(np.abs(plant.state.q)) < 1e-3


def test_step_rejects_bad_arguments():
    plant = GripperPlant(DESIGN)
    with pytest.raises(ValueError, match='dt'):
        plant.step(0.0, 0.1)
    with pytest.raises(ValueError, match='motor_torque'):
        plant.step(1e-3, float('nan'))
    with pytest.raises(ValueError, match='diameter'):
        Cylinder((0.1, 0.05), -1.0)


def test_cylinder_stays_outside_the_segments():
    # a 40 mm object on the curl side, where the curling tip reaches it
    cylinder = Cylinder(center=(0.17, 0.045), diameter=0.04)
    plant = GripperPlant(DESIGN, obstacle=cylinder)
    depths, touched = [], np.zeros(DESIGN.n, dtype=bool)

    def observe(state):
        depths.append(segment_contacts(DESIGN, cylinder, state.q)[0].max())
        touched[:] |= state.obstacle_forces > 0.0
    state = _run(plant, 2.0, 0.4, observe)
    assert touched.any()                                     # it did grasp
    assert max(depths) < 1e-3                                # penetration below 1 mm
    free = QuasiStatic(DESIGN).solve_tension(state.tension)
    assert Cable(DESIGN).displacement(state.q) < free.displacement   # the object blocks


def test_plant_options_by_parameter_name_and_bad_keys_are_named():
    options = plant_options_from_dict({'obstacle_friction': 0.5, 'max_substep_s': 5e-4})
    assert PlantOptions(**options) == PlantOptions(obstacle_friction=0.5, max_substep=5e-4)
    assert GripperPlant(DESIGN).cable_stiffness == DESIGN.params.cable_stiffness
    with pytest.raises(ValueError, match='plant.cable_stiffness_nm'):
        plant_options_from_dict({'cable_stiffness_nm': 1.0})
    with pytest.raises(ValueError, match='plant.max_substep_s'):
        plant_options_from_dict({'max_substep_s': -1.0})


def test_bang_bang_torque_every_millisecond_stays_stable():
    """A switching controller's worst case: the torque sign flips at random each step."""
    plant = GripperPlant(DESIGN)
    rng = np.random.default_rng(2)
    worst = 0.0
    for torque in rng.choice([-1.2, 0.0, 0.6, 1.2], size=1500):
        state = plant.step(DT, float(torque))
        assert np.all(np.isfinite(state.q)) and state.tension >= 0.0
        worst = max(worst, np.max(state.q - DESIGN.upper), np.max(DESIGN.lower - state.q))
        assert abs(state.motor_velocity) <= GM6020.no_load_speed * (1 + 1e-9)
    assert worst < 5e-3


def _tip_pressed_on_cylinder(friction):
    """A 40 mm object resting on the curl-side face near the tip; tension ramped to 6 N."""
    cylinder = Cylinder(center=(0.22, 0.0296), diameter=0.04)
    plant = GripperPlant(DESIGN, obstacle=cylinder, obstacle_friction=friction)
    ratios = [0.0]

    def observe(state):
        on = state.obstacle_forces > 0.0
        if on.any() and friction > 0.0:
            ratios.append(np.max(np.abs(state.obstacle_friction[on])
                                 / (friction * state.obstacle_forces[on])))
    state = plant.state
    for k in range(1, 1201):
        state = plant.step(DT, 6.0 * R * min(1.0, k / 1000))
        observe(state)
    return state, max(ratios)


@pytest.mark.parametrize('friction', [0.1, 0.7])
def test_obstacle_friction_obeys_the_coulomb_cap(friction):
    state, ratio = _tip_pressed_on_cylinder(friction)
    assert state.obstacle_forces.max() > 0.5          # the tip presses on the object
    assert ratio <= 1.0 + 1e-9                        # |F_t| <= mu N at every step
    assert np.abs(state.obstacle_friction).max() > 0.0


def test_frictionless_obstacle_has_no_tangential_force():
    state, _ = _tip_pressed_on_cylinder(0.0)
    assert state.obstacle_forces.max() > 0.5
    assert np.all(state.obstacle_friction == 0.0)


def test_movable_object_falls_freely_out_of_reach():
    plant = GripperPlant(DESIGN, obstacle=Cylinder((0.1, 0.3), 0.04, mass=0.04))
    state = _run(plant, 0.2, 0.0)
    # implicit Euler on constant gravity: y drops g h^2 n (n + 1) / 2 after n steps
    n = round(0.2 / DT)
    assert state.obstacle_center[0] == pytest.approx(0.1)
    assert state.obstacle_center[1] == pytest.approx(0.3 - 9.81 * DT ** 2 * n * (n + 1) / 2)
    assert state.obstacle_velocity[1] == pytest.approx(-9.81 * 0.2)
    assert np.all(state.obstacle_forces == 0.0)


def test_movable_object_rests_on_the_straight_gripper_with_equal_and_opposite_forces():
    from logspiral_ros.sim.grasp import place_on_top
    mass = 0.05
    cylinder = place_on_top(DESIGN, 0.05, 0.5, mass, rotates=False)
    plant = GripperPlant(DESIGN, obstacle=cylinder)
    state = _run(plant, 0.5, 0.0)
    assert np.linalg.norm(state.obstacle_velocity) < 1e-3          # came to rest
    assert np.all(state.q <= 1e-3)                                  # on the back stops
    # the force the segments exert on the object balances its weight
    where = dataclasses.replace(cylinder, center=tuple(map(float, state.obstacle_center)))
    _, normal, _ = segment_contacts(DESIGN, where, state.q)
    tangent = np.stack([-normal[:, 1], normal[:, 0]], axis=-1)
    push = state.obstacle_forces @ normal + state.obstacle_friction @ tangent
    assert push == pytest.approx([0.0, mass * 9.81], abs=2e-3)
    assert segment_contacts(DESIGN, where, state.q)[0].max() < 1e-3


def test_movable_object_mass_validated():
    with pytest.raises(ValueError, match='mass'):
        Cylinder((0.1, 0.05), 0.04, mass=0.0)


def test_a_contact_between_stick_and_slip_settles_within_the_step():
    """A 20 mm object laid on the level straight gripper: in its tenth step one contact's
    spring cannot hold it (stick -> slip) and under the capped force its point moves back
    (slip -> stick). Flipped back and forth, the active set never settled (all 60 passes);
    kept slipping for that step it settles, within the cone."""
    from logspiral_ros.sim.grasp import level_pitch, place_on_top
    plant = GripperPlant(DESIGN, obstacle=place_on_top(DESIGN, 0.02), pitch=level_pitch(DESIGN))
    passes, ratios = [], []
    for _ in range(30):
        before = plant.solves
        state = plant.step(DT, 0.0)
        passes.append(plant.solves - before)
        on = state.obstacle_forces > 0.0
        ratios.extend(np.abs(state.obstacle_friction[on]) / (
            plant.options.obstacle_friction * state.obstacle_forces[on]))
    assert max(passes[1:]) <= 10, passes    # the first step lays the body on its stops
    assert max(ratios) <= 1.0 + 1e-9
    assert np.linalg.norm(state.obstacle_velocity[:2]) < 0.05


def test_nothing_but_the_segments_holds_a_free_object():
    """No palm or table: thrown towards the mount, the object flies on past x = 0."""
    plant = GripperPlant(DESIGN, obstacle=Cylinder((0.03, 0.3), 0.04, mass=0.04))
    plant.object_velocity = np.array([-1.0, 0.0, 0.0])
    state = _run(plant, 0.1, 0.0)
    assert state.obstacle_center[0] == pytest.approx(0.03 - 0.1)


def _brute_contacts(design, cylinder, q):
    """Depth, normal and closest point of every segment outline against the circle, edge
    by edge in plain Python on kinematics.segment_outlines (the plant works in each
    segment's frame instead)."""
    from logspiral_ros.model.kinematics import segment_outlines
    center, radius = np.asarray(cylinder.center), 0.5 * cylinder.diameter
    out = []
    for poly in segment_outlines(design, q):
        best = None
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            t = min(1.0, max(0.0, float((center - a) @ (b - a) / ((b - a) @ (b - a)))))
            point = a + t * (b - a)
            if best is None or np.linalg.norm(center - point) < np.linalg.norm(center - best):
                best = point
        edges = np.roll(poly, -1, axis=0) - poly
        inside = all(e[0] * (center[1] - a[1]) - e[1] * (center[0] - a[0]) > 0
                     for e, a in zip(edges, poly))
        dist = np.linalg.norm(center - best)
        normal = (best - center) / dist if inside else (center - best) / dist
        out.append((radius + dist if inside else radius - dist, normal, best))
    return [np.array(x) for x in zip(*out)]


@pytest.mark.parametrize('center', [(0.17, 0.045), (0.05, 0.0), (0.12, 0.03)])
def test_segment_contacts_match_an_edge_by_edge_computation(center):
    # beside the curled tip; the centre inside segment 1 (straight); over the middle
    cylinder = Cylinder(center=center, diameter=0.04)
    for q in (np.zeros(DESIGN.n), 0.6 * np.asarray(DESIGN.upper)):
        depth, normal, point = segment_contacts(DESIGN, cylinder, q)
        want_depth, want_normal, want_point = _brute_contacts(DESIGN, cylinder, q)
        assert depth == pytest.approx(want_depth, abs=1e-12)
        assert point == pytest.approx(want_point, abs=1e-12)
        away = np.abs(depth - 0.02) > 1e-9         # (a centre on the outline has no normal)
        assert normal[away] == pytest.approx(want_normal[away], abs=1e-9)


@pytest.mark.parametrize('object_dof', [0, 3])
def test_obstacle_rows_are_the_derivatives_of_depth_and_slip(object_dof):
    # J = d depth / dz and T = d(tangential displacement)/dz by central differences: joints
    # (the contact point is fixed on the segment) and, for a free object, its x, y, phi
    from logspiral_ros.sim.plant import _obstacle_rows
    from logspiral_ros.sim.grasp import level_pitch, place_on_top
    cylinder, eps = place_on_top(DESIGN, 0.04), 1e-7
    state = _run(GripperPlant(DESIGN, obstacle=dataclasses.replace(cylinder, mass=0.05),
                              pitch=level_pitch(DESIGN)), 1.5, 0.4)   # scooped and held
    q, center, radius = state.q, state.obstacle_center, 0.02
    cylinder = Cylinder(tuple(center), 2 * radius)
    rows = _obstacle_rows(DESIGN, center, radius, q, PlantOptions(), object_dof)
    assert np.count_nonzero(rows.p0 > 0.0) >= 5
    touching = np.flatnonzero(rows.p0 > -5e-3)      # every row the narrow phase computed
    depth, normal, point = segment_contacts(DESIGN, cylinder, q)
    assert rows.p0[touching] == pytest.approx(depth[touching], abs=1e-12)
    tangent = np.stack([-normal[:, 1], normal[:, 0]], axis=-1)
    frames = np.cumsum(q)

    def body_point(z):   # each contact point carried with its segment / the object's surface
        from logspiral_ros.model.kinematics import geometric_fk
        origins, angles = geometric_fk(DESIGN, z[:DESIGN.n])[:-1], np.cumsum(z[:DESIGN.n])
        turn = angles - frames
        rel = point - geometric_fk(DESIGN, q)[:-1]
        c, s = np.cos(turn)[:, None], np.sin(turn)[:, None]
        on_segment = origins + np.concatenate([c * rel[:, :1] - s * rel[:, 1:],
                                               s * rel[:, :1] + c * rel[:, 1:]], axis=1)
        shift = z[DESIGN.n + 1:DESIGN.n + 3] if object_dof else np.zeros(2)
        phi = z[DESIGN.n + 3] if object_dof == 3 else 0.0
        surface = center + shift - radius * normal @ np.array(
            [[math.cos(phi), math.sin(phi)], [-math.sin(phi), math.cos(phi)]])
        depth = radius - np.einsum('ji,ji->j', center + shift - on_segment, normal)
        return depth, np.einsum('ji,ji->j', on_segment - surface, tangent)

    z = np.concatenate([q, [0.0], np.zeros(object_dof)])
    for col in range(z.size):
        dz = np.zeros(z.size)
        dz[col] = eps
        (dp, dt), (mp, mt) = body_point(z + dz), body_point(z - dz)
        assert rows.jac[touching, col] == pytest.approx(((dp - mp) / (2 * eps))[touching],
                                                        abs=1e-7)
        assert rows.tjac[touching, col] == pytest.approx(((dt - mt) / (2 * eps))[touching],
                                                         abs=1e-7)
