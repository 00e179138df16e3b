"""Grasping in simulation: where to put the object, and whether the grasp holds."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import least_squares

from logspiral_ros.model.design import Design
from logspiral_ros.model.kinematics import segment_outlines, wrap_configuration
from logspiral_ros.sim.plant import Cylinder, PlantState, segment_contacts


def place_object(design: Design, diameter: float) -> Cylinder:
    """The cylinder the wrap configuration closes around, clear of the straight gripper.

    Its center is the circle of radius D/2 best tangent to the curl-side edges of the
    wrapped (not stop-limited) segments.
    """
    q = wrap_configuration(design, diameter)
    wrapped = np.flatnonzero(q < design.upper)
    if wrapped.size < 3:
        raise ValueError(f'diameter: {diameter} m is too small to wrap (the spiral is tighter)')
    polys = segment_outlines(design, q)
    edges = np.array([0.5 * (polys[i][3] + polys[i][4]) for i in wrapped])
    radius = 0.5 * diameter

    def residual(center: np.ndarray) -> np.ndarray:
        return np.linalg.norm(edges - center, axis=1) - radius

    center = least_squares(residual, edges.mean(axis=0)).x
    cylinder = Cylinder((float(center[0]), float(center[1])), diameter)
    if np.any(segment_contacts(design, cylinder, np.zeros(design.n))[0] > 0.0):
        raise ValueError(f'diameter: {diameter} m does not fit beside the straight gripper')
    return cylinder


# Closing from straight (closure 1.0 through the controller) scoops a movable object lying on
# the curl-side face, the mount pitched so that face is level, into the spiral when it lies in
# a window of positions along the body (fraction of the length; bench/bench_grasp.py maps
# it): for 20 mm, smaller than the ~29 mm pocket of the curled tip, 0.2-0.45 at 1 g per mm
# and 0.275-0.325 for all of 0.5-2 g per mm; for 30-60 mm 0.575-0.775. Objects of about the
# pocket's size (22-27 mm) hold only at scattered places. Elsewhere the rolling-up spiral
# pushes the object ahead of it off the base. The defaults are the middles of the windows.
SMALL_OBJECT_M = 0.025
SCOOP_FRACTION_SMALL, SCOOP_FRACTION = 0.3, 0.675
MASS_PER_DIAMETER = 1.0   # kg/m: the default object weighs 1 g per mm of diameter


def level_pitch(design: Design) -> float:
    """Mount pitch (rad, tip up) that makes the curl-side face level: half the taper. On
    the tilted face of a horizontal gripper a cylinder rolls off the tip within a second."""
    return 0.5 * design.taper


def scoop_fraction(diameter: float) -> float:
    """Where along the body (fraction of its length) to lay an object to be scooped."""
    return SCOOP_FRACTION_SMALL if diameter < SMALL_OBJECT_M else SCOOP_FRACTION


def place_on_top(design: Design, diameter: float, fraction: float | None = None,
                 mass: float | None = None, clearance: float = 0.2e-3,
                 rotates: bool = True) -> Cylinder:
    """A movable cylinder lying on the curl-side (+y) face of the straight gripper, its
    center above x = fraction * body length (default: scoop_fraction), `clearance` above
    the first touch; mass (kg) default MASS_PER_DIAMETER * diameter."""
    fraction = scoop_fraction(diameter) if fraction is None else fraction
    mass = MASS_PER_DIAMETER * diameter if mass is None else mass
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f'fraction: must be in [0, 1], got {fraction!r}')
    x, straight = fraction * design.total_length, np.zeros(design.n)
    low, high = 0.0, float(np.max(design.width)) + diameter   # touching at low, clear at high

    def depth(y: float) -> float:
        return float(segment_contacts(design, Cylinder((x, y), diameter), straight)[0].max())

    for _ in range(50):   # bisection on the height of first touch
        mid = 0.5 * (low + high)
        low, high = (mid, high) if depth(mid) > 0.0 else (low, mid)
    return Cylinder((x, high + clearance), diameter, mass, rotates)


@dataclasses.dataclass(frozen=True)
class GraspReport:
    contacts: int            # segments pressing on the object
    enclosed: bool           # contacts surround the object (no free half-plane)
    tension: float           # N
    held: bool
    center_m: tuple[float, float]   # where the object is (a movable one moves)
    diameter_m: float


def largest_gap(angles: np.ndarray) -> float:
    """Largest angular gap (rad) between directions; 2 pi for fewer than two."""
    if angles.size < 2:
        return 2 * math.pi
    ordered = np.sort(np.mod(angles, 2 * math.pi))
    gaps = np.diff(np.concatenate([ordered, [ordered[0] + 2 * math.pi]]))
    return float(gaps.max())


def evaluate_grasp(design: Design, cylinder: Cylinder, state: PlantState,
                   min_contacts: int = 3, min_force: float = 1e-3) -> GraspReport:
    """Held: several segments press on the object from all sides, with a taut cable.

    Enclosed means the contact points leave no gap of 180 deg or more around the center,
    so the object cannot leave in any direction in the plane. A movable object is judged
    where the plant has moved it.
    """
    if state.obstacle_center is not None:   # a movable object is where the plant moved it
        cylinder = dataclasses.replace(cylinder, center=tuple(map(float, state.obstacle_center)))
    touching = np.flatnonzero(state.obstacle_forces > min_force)
    _, _, points = segment_contacts(design, cylinder, state.q)
    rel = points[touching] - np.asarray(cylinder.center)
    enclosed = largest_gap(np.arctan2(rel[:, 1], rel[:, 0])) < math.pi
    held = enclosed and touching.size >= min_contacts and state.tension > 0.0
    return GraspReport(int(touching.size), bool(enclosed), float(state.tension), bool(held),
                       cylinder.center, cylinder.diameter)
