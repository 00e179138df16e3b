"""Grasping in simulation: object placement, the held criterion, motor-side contact."""
import dataclasses
import math

import numpy as np
import pytest

from logspiral_ros.control.contact import ContactDetector, ContactThresholds
from logspiral_ros.model.kinematics import wrap_configuration
from logspiral_ros.sim.grasp import (
    evaluate_grasp, largest_gap, level_pitch, place_object, place_on_top, scoop_fraction)
from logspiral_ros.sim.plant import GripperPlant, segment_contacts

DIAMETERS = [0.02, 0.03, 0.04, 0.05, 0.06]

pytestmark = pytest.mark.slow


@pytest.mark.parametrize('diameter', DIAMETERS)
def test_object_clear_when_straight_and_touching_when_wrapped(design, diameter):
    cylinder = place_object(design, diameter)
    straight = segment_contacts(design, cylinder, np.zeros(design.n))[0]
    assert straight.max() < 0.0
    wrapped = segment_contacts(design, cylinder, wrap_configuration(design, diameter))[0]
    touching = np.abs(wrapped) < 1.5e-3       # within 1.5 mm of the surface
    assert touching.sum() >= 4
    assert wrapped.max() < 0.5e-3             # at most a sliver of overlap


def test_largest_gap():
    assert largest_gap(np.radians([0.0, 120.0, 240.0])) == pytest.approx(math.radians(120))
    assert largest_gap(np.radians([10.0, 20.0])) == pytest.approx(math.radians(350))
    assert largest_gap(np.array([1.0])) == pytest.approx(2 * math.pi)


def _run(plant, torque, seconds, dt=1e-3):
    state = plant.state
    for _ in range(int(seconds / dt)):
        state = plant.step(dt, torque)
    return state


@pytest.mark.xfail(strict=True, reason=(
    'known limitation: the tip joints reach their stops below 0.5 N, '
    'so the distal body rolls into a rigid ~29 mm ball that jams against a fixed '
    'cylinder instead of enclosing it; a movable object is scooped (tests below)'))
@pytest.mark.parametrize('diameter', DIAMETERS)
def test_closing_from_straight_holds_the_object(design, diameter):
    cylinder = place_object(design, diameter)
    plant = GripperPlant(design, obstacle=cylinder)
    state = _run(plant, 6.0 * design.params.pulley_radius, 2.5)
    report = evaluate_grasp(design, cylinder, state)
    assert report.held and report.contacts >= 3 and report.tension > 5.0
    depth = segment_contacts(design, cylinder, state.q)[0]
    assert depth.max() < 1e-3                 # the object stays outside the segments


def test_slack_cable_does_not_hold(design):
    cylinder = place_object(design, 0.04)
    plant = GripperPlant(design, obstacle=cylinder)
    report = evaluate_grasp(design, cylinder, _run(plant, 0.0, 0.3))
    assert not report.held and report.contacts == 0


def test_contact_detector_needs_all_three_signs_for_the_dwell():
    detector = ContactDetector(ContactThresholds(tension_margin_n=0.3, lag_m=1.5e-3,
                                                 dwell_s=0.03))
    h = 1e-3
    for args in [(5.0, 2.0, -5e-3, True),     # reference still moving: a fast command
                 (2.2, 2.0, -5e-3, False),    # lagging without extra tension
                 (5.0, 2.0, -1e-3, False)]:   # extra tension but close to the reference
        assert not any(detector.update(h, *args) for _ in range(100))
    for _ in range(25):                       # all three, but shorter than the dwell
        assert not detector.update(h, 5.0, 2.0, -5e-3, False)
    detector.update(h, 2.0, 2.0, 0.0, False)  # interrupted: the dwell starts again
    flags = [detector.update(h, 5.0, 2.0, -5e-3, False) for _ in range(40)]
    assert flags.index(True) == pytest.approx(29, abs=1)
    assert detector.update(h, 0.0, 2.0, 0.0, True)   # latched until reset
    detector.reset()
    assert not detector.in_contact


def test_contact_thresholds_validated():
    with pytest.raises(ValueError, match='contact.dwell_s'):
        ContactThresholds(dwell_s=0.0)


@pytest.mark.parametrize('diameter', [0.02, 0.03])
def test_wrapped_grasp_holds_with_friction_and_lets_go_on_release(design, diameter):
    """Started in the conformal wrap (cable taut), a held tension keeps the grasp; releasing
    the cable lets the elastic hinges open it (no segment presses on the object any more)."""
    cylinder = place_object(design, diameter)
    plant = GripperPlant(design, obstacle=cylinder)
    plant.reset(q=wrap_configuration(design, diameter))
    held = evaluate_grasp(design, cylinder, _run(plant, 3.0 * design.params.pulley_radius, 1.0))
    assert held.held and held.contacts >= 3
    released = evaluate_grasp(design, cylinder, _run(plant, -0.02, 1.0))
    assert released.contacts == 0 and not released.held


def _closed_loop(path, obstacle, closure, seconds):
    """sim.closed_loop.grasp from straight (command at t = 0): the loop, the final plant
    state and when contact was first felt."""
    from logspiral_ros.sim.closed_loop import grasp
    loop, run = grasp(path, GripperPlant(path.design, obstacle=obstacle), seconds, closure)
    contact_time = None
    for t, _, state in run:
        if loop.in_contact and contact_time is None:
            contact_time = t
    return loop, state, contact_time


def test_controller_detects_contact_from_the_motor_and_holds_tension(design, path):
    """The object stops the tip: the loop sees it only through the motor (angle, effort),
    then holds the tension at contact plus the grip tension against the object."""
    loop, state, contact_time = _closed_loop(path, place_object(design, 0.04),
                                             path.wrap_closure(0.04), 3.0)
    assert contact_time is not None and loop.smc.frozen
    assert state.obstacle_forces.sum() > 0.05                # really pressing on it
    assert state.tension == pytest.approx(loop.hold_tension, abs=0.1)
    assert loop.hold_tension > path.tension_of_p(path.p_of_x(loop.observer.x)) + 1.0
    loop.command_closure(3.0, 0.0)                            # open: tracking again
    assert not loop.in_contact and not loop.smc.frozen


def test_no_false_contact_in_free_space(design, path):
    loop, state, contact_time = _closed_loop(path, None, 1.0, 3.0)
    assert contact_time is None
    assert path.p_to_closure(path.p_of_x(loop.observer.x)) > 0.99


def _grasp(path, diameter, wait=0.5, seconds=4.0, **placement):
    """The suite's grasp in one process: the mount pitched level, an object laid on the
    straight gripper, held straight for `wait` s, then one closure 1.0 command with contact
    felt from the motor. Returns the object, the loop, the object's drift while waiting
    and the final plant state."""
    from logspiral_ros.sim.closed_loop import grasp
    cylinder = place_on_top(path.design, diameter, **placement)
    plant = GripperPlant(path.design, obstacle=cylinder, pitch=level_pitch(path.design))
    loop, run = grasp(path, plant, seconds, wait=wait)
    contact_time, drift = None, 0.0
    for t, _, state in run:
        if t <= wait:
            drift = max(drift, float(np.linalg.norm(state.obstacle_center - cylinder.center)))
        if contact_time is None and loop.in_contact:
            contact_time = t
    return cylinder, loop, drift, state, contact_time


@pytest.mark.parametrize('diameter', DIAMETERS)
def test_the_controller_scoops_and_holds_a_movable_object(design, path, diameter):
    cylinder, loop, drift, state, contact_time = _grasp(path, diameter)
    assert drift < 1e-3                                              # it lay still
    report = evaluate_grasp(design, cylinder, state)
    assert report.held and report.contacts >= 3
    assert contact_time is not None                                  # felt from the motor
    assert state.tension == pytest.approx(loop.hold_tension, abs=0.2)  # and holding it
    assert report.center_m[0] < cylinder.center[0] - 0.03            # carried towards the base
    assert np.linalg.norm(state.obstacle_velocity[:2]) < 1e-2        # at rest there
    current = dataclasses.replace(cylinder, center=report.center_m)
    assert segment_contacts(design, current, state.q)[0].max() < 1e-3
    # judged at its initial place instead, the same state would not be a grasp
    assert not evaluate_grasp(design, cylinder, dataclasses.replace(
        state, obstacle_center=None)).held


# Grasps in which a contact opened and closed inside one step until the plant's active-set
# passes ran out (its normal force flipped sign with its state), found with the stick/slip
# rule alone (test_plant).
@pytest.mark.parametrize('diameter, offset, grams_per_mm',
                         [(0.04, 0.025, 0.5), (0.04, 0.025, 1.0), (0.05, -0.01, 0.5),
                          (0.06, 0.025, 2.0)])
def test_the_scoop_settles_every_step_of_the_plant(design, path, diameter, offset,
                                                   grams_per_mm):
    from logspiral_ros.sim.closed_loop import grasp
    cylinder = place_on_top(design, diameter, scoop_fraction(diameter) + offset,
                            grams_per_mm * diameter)
    plant = GripperPlant(design, obstacle=cylinder, pitch=level_pitch(design))
    passes, before = [], plant.solves
    for _ in grasp(path, plant, 1.6, wait=0.5)[1]:
        passes.append(plant.solves - before)
        before = plant.solves
    assert max(passes[1:]) <= plant.max_active_set_iterations // 3, max(passes[1:])


def test_an_object_outside_its_window_is_pushed_off(design, path):
    """40 mm laid where a 20 mm one is scooped: the rolling-up spiral pushes it off."""
    cylinder, _, _, state, _ = _grasp(path, 0.04, fraction=scoop_fraction(0.02))
    assert not evaluate_grasp(design, cylinder, state).held
    assert state.obstacle_center[1] < 0.0                            # it fell


@pytest.mark.parametrize('level', [False, True])
def test_on_a_horizontal_mount_a_cylinder_rolls_off_the_tapered_face(design, level):
    cylinder = place_on_top(design, 0.04)
    plant = GripperPlant(design, obstacle=cylinder, pitch=level_pitch(design) if level else 0.0)
    state = _run(plant, 0.0, 1.0)
    moved = state.obstacle_center[0] - cylinder.center[0]
    assert abs(moved) < 1e-3 if level else moved > 0.05


def test_place_on_top_touches_the_curl_side_face(design):
    cylinder = place_on_top(design, 0.04, 0.5, 0.04)
    depth = segment_contacts(design, cylinder, np.zeros(design.n))[0]
    assert -0.5e-3 < depth.max() < 0.0           # just clear of the face
    assert cylinder.center[1] > 0.02 and cylinder.movable
    with pytest.raises(ValueError, match='fraction'):
        place_on_top(design, 0.04, 1.5, 0.04)
