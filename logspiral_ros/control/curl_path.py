"""The tip's curl path: closure <-> cable displacement <-> quasi-static q <-> tip position.

Free of contact, one cable displacement x in [0, x_max] has one quasi-static configuration
q(x) (``model.statics``) and so one tip position. The tip positions for x = 0 .. x_max
form the curl path; p is the arc length along it (m), from straight (p = 0) to fully
curled (p = p_max). Definitions used by the controller and its commands:

- closure c = p / p_max: the fraction of the tip's path (0 = straight, 1 = fully curled);
- wrap closure of an object of diameter D: the closure with the cable displacement of
  the body wrapped *conformally* around the object: every segment's inner face touches a
  circle of diameter D, i.e. segment i's axis follows an arc of radius D/2 + w_i/2, so
  joint i turns by l_i / (D/2 + w_i/2), capped at its curl stop. (Free of contact the tip
  path is tip-first and tight, so the largest circle inside the free-space curl is only
  ~29 mm for the default design: the conformal wrap is what the cable has to reach once
  the object stops the body.) Smaller objects need more cable: 20 mm -> 0.96,
  60 mm -> 0.66 for the default design.

Everything is tabulated once on a grid in x and interpolated with cubic splines.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.interpolate import CubicSpline

from logspiral_ros.control.smc import ModelTerms
from logspiral_ros.control.spline import FastSpline
from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import Design
from logspiral_ros.model.kinematics import batch_tip, wrap_configuration
from logspiral_ros.model.motor import GM6020
from logspiral_ros.model.statics import QuasiStatic


class CurlPathError(ValueError):
    """An argument outside the path (the message names it and the allowed range)."""


@dataclasses.dataclass(frozen=True)
class PathPoint:
    p: float             # m, arc length along the tip path
    x: float             # m, cable displacement
    q: np.ndarray        # rad, quasi-static joint angles
    tip: np.ndarray      # (2,) m, tip position in the base frame
    tension: float       # N, quasi-static tension


class CurlPath:
    """Tabulated quasi-static curl path of a design."""

    def __init__(self, design: Design, samples: int = 401,
                 rotor_inertia: float = GM6020.rotor_inertia,
                 statics: QuasiStatic | None = None) -> None:
        self.design = design
        self.statics = statics or QuasiStatic(design)
        self.cable = Cable(design)
        self.rotor_inertia = rotor_inertia
        self.x_max = float(self.statics.max_displacement)
        xs = np.linspace(0.0, self.x_max, samples)
        solutions = [self.statics.solve_displacement(float(x)) for x in xs]
        self.statics.reset_warm_start()
        self._xs = xs
        self._qs = np.array([s.q for s in solutions])
        tensions = np.array([s.tension for s in solutions])
        tips = batch_tip(design, self._qs)
        ps = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tips, axis=0), axis=1))])
        if np.any(np.diff(ps) <= 0.0):
            raise CurlPathError('design: the tip path is not monotonic in the cable displacement')
        self.p_max = float(ps[-1])
        self._ps, self._tips = ps, tips
        splines = {'x_of_p': (ps, xs), 'p_of_x': (xs, ps), 'tip_of_p': (ps, tips),
                   'q_of_p': (ps, self._qs), 'tension_of_p': (ps, tensions),
                   'mass_of_p': (ps, np.array([self._cable_mass(q) for q in self._qs]))}
        # scipy's splines, evaluated through FastSpline (same coefficients, ~10x faster)
        self.splines = {name: CubicSpline(*data) for name, data in splines.items()}
        fast = {name: FastSpline(spline) for name, spline in self.splines.items()}
        self._x_of_p, self._p_of_x = fast['x_of_p'], fast['p_of_x']
        self._tip_of_p, self._q_of_p = fast['tip_of_p'], fast['q_of_p']
        self._tension_of_p, self._mass_of_p = fast['tension_of_p'], fast['mass_of_p']

    # --- maps along the path ----------------------------------------------------------------
    def clip_p(self, p: float) -> float:
        return float(min(max(p, 0.0), self.p_max))

    def closure_to_p(self, closure: float) -> float:
        if not 0.0 <= closure <= 1.0:
            raise CurlPathError(f'closure: must be in [0, 1], got {closure!r}')
        return closure * self.p_max

    def p_to_closure(self, p: float) -> float:
        return self.clip_p(p) / self.p_max

    def x_of_p(self, p: float) -> float:
        return float(self._x_of_p(self.clip_p(p)))

    def p_of_x(self, x: float) -> float:
        """Path position of a cable displacement; a slack cable (x < 0) is straight."""
        return float(self._p_of_x(min(max(x, 0.0), self.x_max)))

    def dp_dx(self, x: float) -> float:
        return float(self._p_of_x(min(max(x, 0.0), self.x_max), 1))

    def tip_of_p(self, p: float) -> np.ndarray:
        return np.asarray(self._tip_of_p(self.clip_p(p)), dtype=float)

    def q_of_p(self, p: float) -> np.ndarray:
        """Interpolated quasi-static joints (within ~1e-5 rad of a solve at 401 samples)."""
        return np.clip(self._q_of_p(self.clip_p(p)), self.design.lower, self.design.upper)

    def tension_of_p(self, p: float) -> float:
        return float(self._tension_of_p(self.clip_p(p)))

    def project(self, tips: np.ndarray) -> np.ndarray:
        """Path position p (m) of the path point nearest each tip position ((M, 2) -> (M,)).

        How a tip that is not on the path (measured, simulated, pressed by an object) reads
        along it: the tabulated polyline's nearest segment, then the foot of the
        perpendicular on it (exact for the polyline; within ~1 um of the spline)."""
        tips = np.atleast_2d(np.asarray(tips, dtype=float))
        start, end = self._tips[:-1], self._tips[1:]
        chord = end - start
        rel = tips[:, None, :] - start[None, :, :]
        u = np.clip(np.einsum('mkd,kd->mk', rel, chord) / np.einsum('kd,kd->k', chord, chord),
                    0.0, 1.0)
        gap = rel - u[..., None] * chord[None, :, :]
        k = np.argmin(np.einsum('mkd,mkd->mk', gap, gap), axis=1)
        rows = np.arange(len(tips))
        return self._ps[k] + u[rows, k] * (self._ps[k + 1] - self._ps[k])

    def point(self, p: float) -> PathPoint:
        p = self.clip_p(p)
        return PathPoint(p, self.x_of_p(p), self.q_of_p(p), self.tip_of_p(p),
                         self.tension_of_p(p))

    # --- the controller's model terms -------------------------------------------------------
    def _cable_mass(self, q: np.ndarray) -> float:
        """Mass seen by the cable: J_m/r^2 + (G_c^T D^-1 G_c)^-1 (motor drum + gripper)."""
        arms = self.cable.moment_arms(q)
        mass = self.statics.dynamics.mass_matrix(q)
        gripper = 1.0 / float(arms @ np.linalg.solve(mass, arms))
        return self.rotor_inertia / self.cable.pulley_radius ** 2 + gripper

    def model_terms(self, p: float) -> ModelTerms:
        p = self.clip_p(p)
        return ModelTerms(tension=float(self._tension_of_p(p)),
                          mass=float(self._mass_of_p(p)),
                          dx_dp=float(self._x_of_p(p, 1)),
                          d2x_dp2=float(self._x_of_p(p, 2)))

    # --- grasp sizes --------------------------------------------------------------------------
    def wrap_closure(self, diameter: float) -> float:
        """Closure whose cable displacement wraps an object of this diameter (m)."""
        try:
            q = wrap_configuration(self.design, diameter)
        except ValueError as err:
            raise CurlPathError(str(err)) from None
        x = self.cable.displacement(q)
        return self.p_to_closure(self.p_of_x(x))


class JointEstimator:
    """Motor angle -> the 18 joint angles, through the quasi-static model.

    x = r*theta - T(x)/k_c: the drum angle less the cable's stretch under the quasi-static
    tension it holds, solved by fixed-point iteration (a contraction: dT/dx << k_c), then
    q = the exact equilibrium for x (warm-started Newton solve of ``model.statics``).
    A slack cable (x <= 0) leaves the gripper straight; beyond full curl it stays curled.
    With cable friction (the design's cable_friction_coefficient) the equilibrium is the
    curl branch while the drum last turned to pull in, the uncurl branch while it last
    turned to let out (the sign of the motor velocity, remembered while it reads 0).
    """

    moving_speed = 0.05     # rad/s: below this the drum counts as still (GM6020: 1 rpm steps)

    def __init__(self, design: Design, statics: QuasiStatic | None = None) -> None:
        self.design = design
        self.statics = statics or QuasiStatic(design)
        self.radius = design.params.pulley_radius
        self.cable_stiffness = design.params.cable_stiffness
        self._tension = 0.0
        self.slide = 0.0      # friction branch: +1 curl, -1 uncurl, 0 not moved yet
        self._q: np.ndarray | None = None

    def displacement(self, motor_angle: float) -> float:
        drum = self.radius * motor_angle
        x = drum - self._tension / self.cable_stiffness
        for _ in range(4):
            x = min(max(x, 0.0), self.statics.max_displacement)
            tension = self.statics.solve_displacement(x, slide=self.slide).tension
            x_new = drum - tension / self.cable_stiffness
            if abs(x_new - x) < 1e-9:
                break
            x = x_new
        return min(max(x, 0.0), self.statics.max_displacement)

    def estimate(self, motor_angle: float, motor_velocity: float | None = None,
                 dt: float | None = None) -> np.ndarray:
        """Joint angles for a motor angle; with the velocity, on its friction branch; with
        dt (s since the last estimate), damped: one backward-Euler step of the overdamped
        chain from the last estimate (the curl lags its quasi-static shape while it moves)."""
        if motor_velocity is not None and abs(motor_velocity) >= self.moving_speed:
            self.slide = math.copysign(1.0, motor_velocity)
        x = self.displacement(motor_angle)
        lag = None
        if dt is not None and dt > 0.0 and self._q is not None:
            lag = (self.statics.dynamics.damping_matrix / dt, self._q)
        eq = self.statics.solve_displacement(x, slide=self.slide, lag=lag)
        self._q = eq.q
        self._tension = eq.tension
        return eq.q
