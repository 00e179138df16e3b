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


def place_on_top(design: Design, diameter: float, fraction: float, mass: float,
                 clearance: float = 0.2e-3, rotates: bool = True) -> Cylinder:
    """A movable cylinder lying on the curl-side (+y) face of the straight gripper, its
    center above x = fraction * body length, `clearance` above the first touch."""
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


def largest_gap(angles: np.ndarray) -> float:
    """Largest angular gap (rad) between directions; 2 pi for fewer than two."""
    if angles.size < 2:
        return 2 * math.pi
    ordered = np.sort(np.mod(angles, 2 * math.pi))
    gaps = np.diff(np.concatenate([ordered, [ordered[0] + 2 * math.pi]]))
    return float(gaps.max())


def evaluate_grasp(design: Design, cylinder: Cylinder, state: PlantState,
                   min_contacts: int = 3, min_force: float = 1e-3,
                   count_palm: bool = False) -> GraspReport:
    """Held: several segments press on the object from all sides, with a taut cable.

    Enclosed means the contact points leave no gap of 180 deg or more around the center,
    so the object cannot leave in any direction in the plane. count_palm: the palm wall's
    push (a movable object against the mount face) closes a gap too; `contacts` still
    counts segments only.
    """
    if state.obstacle_center is not None:   # a movable object is where the plant moved it
        cylinder = dataclasses.replace(cylinder, center=tuple(map(float, state.obstacle_center)))
    touching = np.flatnonzero(state.obstacle_forces > min_force)
    _, _, points = segment_contacts(design, cylinder, state.q)
    rel = points[touching] - np.asarray(cylinder.center)
    if count_palm and state.palm_force > min_force:   # the mount face pushes along +x
        rel = np.vstack([rel, [[-1.0, 0.0]]])
    enclosed = largest_gap(np.arctan2(rel[:, 1], rel[:, 0])) < math.pi
    held = enclosed and touching.size >= min_contacts and state.tension > 0.0
    return GraspReport(int(touching.size), bool(enclosed), float(state.tension), bool(held))
