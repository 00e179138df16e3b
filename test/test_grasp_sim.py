"""Grasping in simulation: object placement, the held criterion, motor-side contact."""
import math

import numpy as np
import pytest

from logspiral_ros.control.contact import ContactDetector, ContactThresholds
from logspiral_ros.model.design import load_design
from logspiral_ros.sim.grasp import (
    evaluate_grasp, largest_gap, place_object, wrap_configuration)
from logspiral_ros.sim.plant import GripperPlant, segment_contacts

DIAMETERS = [0.02, 0.03, 0.04, 0.05, 0.06]


@pytest.fixture(scope='module')
def design():
    return load_design()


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
    'known limitation (issue 6 left open): the tip joints reach their stops below 0.5 N, '
    'so the distal body rolls into a rigid ~29 mm ball that jams against a fixed '
    'cylinder instead of enclosing it; needs a movable object or an approach motion'))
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


def test_contact_detector_needs_both_signs_for_the_dwell():
    detector = ContactDetector(ContactThresholds(tension_margin_n=1.0, lag_m=2e-3,
                                                 dwell_s=0.03))
    h = 1e-3
    for _ in range(100):                     # lagging but no extra tension: a fast reference
        assert not detector.update(h, 2.0, 2.0, -5e-3)
    for _ in range(100):                     # extra tension but on track: accelerating
        assert not detector.update(h, 5.0, 2.0, 0.0)
    for _ in range(25):                      # both, but shorter than the dwell
        assert not detector.update(h, 5.0, 2.0, -5e-3)
    detector.update(h, 2.0, 2.0, 0.0)        # interrupted: the dwell starts again
    flags = [detector.update(h, 5.0, 2.0, -5e-3) for _ in range(40)]
    assert flags.index(True) == pytest.approx(29, abs=1)
    assert detector.update(h, 0.0, 2.0, 0.0)   # latched until reset
    detector.reset()
    assert not detector.in_contact


def test_contact_thresholds_validated():
    with pytest.raises(ValueError, match='contact.lag_m'):
        ContactThresholds(lag_m=0.0)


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
