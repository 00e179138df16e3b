"""Identification of the printed gripper's physical parameters from an excitation record.

Two least-squares fits (scipy.optimize.least_squares, trust-region reflective, bounded):

1. Quasi-static, on the slow ramps (``control.excitation``): the effective Young's modulus
   (scaling every hinge stiffness; geometry fixed), the cable stiffness k_c, the capstan
   coefficient mu, the shaft's dry friction tau_c and a first damping ratio. The motor
   angle's zero must be the taut-straight angle, as for the estimator (the driver's
   ``motor.zero_offsets_rad``): a free offset trades off against the cable's stretch. The drum
   tension is what the measured torque leaves after the shaft's friction,
   T = (tau - J w' - b w - tau_c s) / r, with w, w' from a Savitzky-Golay fit of the
   measured angle and s = +1 on the ramp up, -1 down; the model angle is (x(T) + T / k_c) / r with x(T) from
   ``model.statics`` on the curl (ramp up) or uncurl (ramp down) branch; measured joints,
   when the record has them, are compared with that equilibrium's q.
2. Dynamic, on the tension steps: the damping ratio and the shaft's viscous friction, by
   running the plant itself (``sim.plant``) over the steps with the profile's torque (one
   period of command delay, as the runner and the driver) and every other parameter from
   fit 1, from rest on the uncurl branch at the measured angle.

Each value's standard uncertainty is from the fit's Jacobian, sigma^2 diag((J^T J)^-1) with
the residual variance sigma^2 = |r|^2 / (m - p) (the usual least-squares estimate).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from logspiral_ros.control.excitation import DYNAMIC, RAMP_DOWN, RAMP_UP, Excitation
from logspiral_ros.model.design import DesignParams, derive
from logspiral_ros.model.motor import GM6020
from logspiral_ros.model.statics import QuasiStatic, StaticsError
from logspiral_ros.sim.excite import Record
from logspiral_ros.sim.plant import GripperPlant, PlantOptions

ANGLE_SCALE = 2e-3      # rad: residual unit of the motor angle (~50 um of cable)
JOINT_SCALE = 2e-3      # rad: residual unit of a measured joint
RAMP_RATE = 25.0        # Hz: samples of the ramps used by fit 1
SKIP_AFTER_TURN = 0.3   # s: the start of each ramp (the friction reverses) is left out

# fitted quantity -> (YAML key, SI unit factor for printing)
KEYS = {
    'youngs_modulus': 'gripper.youngs_modulus_pa',
    'damping_ratio': 'gripper.damping_ratio',
    'cable_friction': 'gripper.cable_friction_coefficient',
    'cable_stiffness': 'plant.cable_stiffness_n_per_m',
    'motor_coulomb': 'plant.motor_coulomb_nm',
    'motor_viscous': 'plant.motor_viscous_nm_s_per_rad',
}


class IdentifyError(ValueError):
    """The record cannot be fitted (the message says why)."""


@dataclasses.dataclass
class Estimate:
    values: dict[str, float]          # KEYS' names, SI
    uncertainty: dict[str, float]     # one standard deviation, SI
    residual: dict[str, float]        # RMS residual per fit (rad)
    evaluations: int

    def yaml_values(self) -> dict[str, float]:
        return {KEYS[k]: v for k, v in self.values.items()}

    def yaml_uncertainty(self) -> dict[str, float]:
        return {KEYS[k]: v for k, v in self.uncertainty.items()}


@dataclasses.dataclass
class Model:
    """What the fits vary, starting from the nominal design and plant options."""

    params: DesignParams
    options: PlantOptions

    def design(self, youngs_ratio: float, mu: float, damping: float | None = None):
        changes = {'youngs_modulus': self.params.youngs_modulus * youngs_ratio,
                   'cable_friction': mu}
        if damping is not None:
            changes['damping_ratio'] = damping
        return derive(self.params.replace(**changes))


def _sigma(result) -> np.ndarray:
    m, p = result.fun.size, result.x.size
    variance = 2.0 * result.cost / max(m - p, 1)
    jtj = result.jac.T @ result.jac
    return np.sqrt(np.diag(np.linalg.pinv(jtj)) * variance)


def _rates(record: Record) -> tuple[np.ndarray, np.ndarray]:
    """Shaft speed and acceleration from the quantised angle (0.25 s quadratic fits)."""
    h = float(np.median(np.diff(record.time)))
    window = max(5, int(round(0.25 / h)) | 1)
    return (savgol_filter(record.angle, window, 2, deriv=1, delta=h),
            savgol_filter(record.angle, window, 2, deriv=2, delta=h))


def _ramp_samples(record: Record, excitation: Excitation
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices into the record on the ramps, their branch (+1 curl, -1 uncurl) and whether
    each is a ramp's first sample."""
    index, slide, first = [], [], []
    for segment in excitation.segments:
        if segment.purpose not in (RAMP_UP, RAMP_DOWN):
            continue
        times = np.arange(segment.start + SKIP_AFTER_TURN, segment.end, 1.0 / RAMP_RATE)
        k = np.searchsorted(record.time, times)
        k = k[k < record.time.size]
        index.append(k)
        slide.append(np.full(k.size, 1.0 if segment.purpose == RAMP_UP else -1.0))
        first.append(np.arange(k.size) == 0)
    if not index or sum(map(len, index)) < 20:
        raise IdentifyError('record: the ramps of the excitation are missing or cut short')
    return np.concatenate(index), np.concatenate(slide), np.concatenate(first)


def _joints_at(record: Record, times: np.ndarray) -> np.ndarray | None:
    if record.joints.size == 0:
        return None
    k = np.clip(np.searchsorted(record.joint_time, times), 0, record.joint_time.size - 1)
    return record.joints[k]


class _QuasiStaticFit:
    """Fit 1: z = (E ratio, k_c ratio, mu, tau_c, damping ratio).

    The ramps are slow, not infinitely slow: each equilibrium carries the damping torque
    B qd with qd from the two previous equilibria of the same ramp (the lag of the curl
    behind a quasi-static one, a millimetre of cable at the nominal ramp)."""

    def __init__(self, model: Model, record: Record, excitation: Excitation,
                 motor_viscous: float) -> None:
        self.model, self.record = model, record
        self.k, self.slide, self.first = _ramp_samples(record, excitation)
        speed, accel = _rates(record)
        self.speed, self.accel = speed[self.k], accel[self.k]
        self.effort, self.angle = record.effort[self.k], record.angle[self.k]
        self.joints = _joints_at(record, record.time[self.k])
        self.r = model.params.pulley_radius
        self.viscous = motor_viscous
        self.evaluations = 0

    def tension(self, coulomb: float) -> np.ndarray:
        """Drum tension: the shaft's dry friction opposes the ramp's known direction of
        motion (a speed from the quantised angle is too coarse for its sign at ~1 count/s)."""
        torque = self.effort - GM6020.rotor_inertia * self.accel - self.viscous * self.speed \
            - coulomb * self.slide
        return np.maximum(torque / self.r, 0.0)

    def residual(self, z: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        youngs, stiffness, mu, coulomb, damping = z
        solver = QuasiStatic(self.model.design(youngs, mu, damping))
        k_c = self.model.options.cable_stiffness * stiffness
        tensions = self.tension(coulomb)
        times = self.record.time[self.k]
        angles, qs = np.empty(tensions.size), []
        rate = np.zeros(self.model.params.n_segments)
        for i, (t, s) in enumerate(zip(tensions, self.slide)):
            if self.first[i]:
                rate[:] = 0.0
            elif i >= 2 and not self.first[i - 1]:
                rate = (qs[-1] - qs[-2]) / (times[i - 1] - times[i - 2])
            load = solver.dynamics.damping_matrix @ rate
            try:
                eq = solver.solve_tension(float(t), slide=float(s), load=load)
            except StaticsError:
                eq = solver.solve_tension(float(t), warm_start=False, slide=float(s), load=load)
            angles[i] = (eq.displacement + t / k_c) / self.r
            qs.append(eq.q)
        parts = [(angles - self.angle) / ANGLE_SCALE]
        if self.joints is not None:
            parts.append(((np.array(qs) - self.joints) / JOINT_SCALE).ravel())
        return np.concatenate(parts)


class _DynamicFit:
    """Fit 2: z = (damping ratio, shaft viscous friction) by running the plant."""

    def __init__(self, model: Model, record: Record, excitation: Excitation,
                 fixed: dict[str, float]) -> None:
        self.model, self.record, self.excitation = model, record, excitation
        self.fixed = fixed
        dynamic = [s for s in excitation.segments if s.purpose == DYNAMIC]
        if not dynamic:
            raise IdentifyError('record: the excitation has no dynamic (step) segments')
        self.h = round(float(np.median(np.diff(record.time))), 6)
        self.first = int(np.searchsorted(record.time, dynamic[0].start))
        self.last = int(np.searchsorted(record.time, dynamic[-1].end))
        if self.last >= record.time.size or self.last - self.first < 100:
            raise IdentifyError('record: ends before the dynamic segments do')
        self.times = record.time[self.first:self.last]
        self.angle = record.angle[self.first:self.last:2]   # 500 Hz is plenty
        self.joint_rows = None
        if record.joints.size:
            rows = np.searchsorted(self.times, record.joint_time)
            keep = (record.joint_time >= self.times[0]) & (rows < self.times.size)
            self.joint_rows = (rows[keep], record.joints[keep])
        self.evaluations = 0

    def _start(self, plant: GripperPlant, design) -> None:
        """At rest on the uncurl branch (the ramp down came before) at the measured angle:
        x = r (theta - zero) - T(x) / k_c by fixed-point iteration."""
        solver, k_c = QuasiStatic(design), plant.options.cable_stiffness
        drum = design.params.pulley_radius * self.record.angle[self.first]
        x, eq = drum, None
        for _ in range(20):
            eq = solver.solve_displacement(x, clamp=True, slide=-1.0)
            x = drum - eq.tension / k_c
        plant.reset(q=eq.q, motor_angle=(eq.displacement + eq.tension / k_c) / plant.r,
                    time=float(self.times[0]))

    def residual(self, z: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        damping, viscous = z[0], 1e-3 * z[1]
        design = self.model.design(self.fixed['youngs_ratio'], self.fixed['cable_friction'],
                                   damping)
        options = dataclasses.replace(self.model.options,
                                      cable_stiffness=self.fixed['cable_stiffness'],
                                      motor_coulomb=self.fixed['motor_coulomb'],
                                      motor_viscous=viscous)
        plant = GripperPlant(design, **dataclasses.asdict(options))
        self._start(plant, design)
        n = self.times.size
        angles, joints = np.empty(n), np.empty((n, design.n))
        state = plant.state
        torque = self.excitation.torque(float(self.times[0]) - self.h)
        for k, t in enumerate(self.times):
            angles[k], joints[k] = state.motor_angle, state.q
            state = plant.step(self.h, torque)
            torque = self.excitation.torque(float(t))
        parts = [(angles[::2] - self.angle) / ANGLE_SCALE]
        if self.joint_rows is not None:
            rows, measured = self.joint_rows
            parts.append(((joints[rows] - measured) / JOINT_SCALE).ravel())
        return np.concatenate(parts)


def identify(record: Record, excitation: Excitation, params: DesignParams,
             options: PlantOptions, progress: Callable[[str], None] = lambda text: None,
             use_joints: bool = True) -> Estimate:
    """Fit the record; ``params`` and ``options`` are the nominal model and the start."""
    if not use_joints:
        record = dataclasses.replace(record, joints=np.zeros((0, params.n_segments)),
                                     joint_time=np.zeros(0))
    model = Model(params, options)
    progress('fit 1/2: quasi-static ramps (modulus, cable stiffness, friction)')
    fit1 = _QuasiStaticFit(model, record, excitation, options.motor_viscous)
    start1 = np.array([1.0, 1.0, max(params.cable_friction, 0.05), options.motor_coulomb,
                       params.damping_ratio])
    low1, high1 = [0.2, 0.1, 0.0, 0.0, 0.005], [5.0, 10.0, 1.0, 0.2, 2.0]
    result1 = least_squares(fit1.residual, np.clip(start1, low1, high1), bounds=(low1, high1),
                            x_scale=[0.1, 0.1, 0.05, 0.005, 0.05], diff_step=1e-4,
                            xtol=1e-6, ftol=1e-6, max_nfev=15)
    sigma1 = _sigma(result1)
    youngs, stiffness, mu, coulomb, damping1 = result1.x
    progress(f'  E x{youngs:.3f}, k_c x{stiffness:.3f}, mu {mu:.3f}, tau_c {coulomb:.4f} N m, '
             f'zeta {damping1:.3f} ({fit1.evaluations} evaluations)')
    progress('fit 2/2: dynamic steps on the plant (damping, shaft viscous friction)')
    fixed = {'youngs_ratio': youngs, 'cable_friction': mu, 'motor_coulomb': coulomb,
             'cable_stiffness': options.cable_stiffness * stiffness}
    fit2 = _DynamicFit(model, record, excitation, fixed)
    # b in mN m s/rad; steps of 3 %: the shaft and the holes stick and slip, so the
    # residual is smooth only on that scale (a finer difference sees the stick events)
    low2, high2 = [0.005, 0.0], [2.0, 50.0]
    start2 = np.clip([damping1, 1e3 * options.motor_viscous], low2, high2)
    result2 = least_squares(fit2.residual, start2, bounds=(low2, high2), x_scale=[0.02, 0.1],
                            diff_step=0.03, xtol=1e-4, ftol=1e-4, max_nfev=8)
    sigma2 = _sigma(result2) * [1.0, 1e-3]
    result2.x[1] *= 1e-3
    progress(f'  zeta {result2.x[0]:.4f}, b {result2.x[1]:.2e} N m s/rad '
             f'({fit2.evaluations} evaluations)')
    values = {'youngs_modulus': params.youngs_modulus * youngs,
              'damping_ratio': float(result2.x[0]),
              'cable_friction': float(mu),
              'cable_stiffness': options.cable_stiffness * stiffness,
              'motor_coulomb': float(coulomb),
              'motor_viscous': float(result2.x[1])}
    uncertainty = {'youngs_modulus': params.youngs_modulus * sigma1[0],
                   'damping_ratio': float(sigma2[0]),
                   'cable_friction': float(sigma1[2]),
                   'cable_stiffness': options.cable_stiffness * sigma1[1],
                   'motor_coulomb': float(sigma1[3]),
                   'motor_viscous': float(sigma2[1])}
    residual = {'quasi_static_rms_rad': float(ANGLE_SCALE * np.sqrt(np.mean(result1.fun ** 2))),
                'dynamic_rms_rad': float(ANGLE_SCALE * np.sqrt(np.mean(result2.fun ** 2)))}
    return Estimate(values, uncertainty, residual, fit1.evaluations + fit2.evaluations)
