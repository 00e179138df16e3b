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
the residual variance sigma^2 = |r|^2 / (m - p), widened for the residuals' correlation in
time (their integrated autocorrelation time): the misfit is model error, smooth, not white.
The reported uncertainty is the expanded one, k = 2 (about 95 % coverage), combined with a
Type B part for the model error seen on simulated truths (MODEL_ERROR).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares, minimize_scalar
from scipy.signal import savgol_filter

from logspiral_ros.control.excitation import DYNAMIC, RAMP_DOWN, RAMP_UP, Excitation
from logspiral_ros.model.design import DesignParams, derive
from logspiral_ros.model.motor import GM6020
from logspiral_ros.model.statics import QuasiStatic, StaticsError
from logspiral_ros.sim.excite import Record
from logspiral_ros.sim.plant import GripperPlant, PlantOptions

ANGLE_SCALE = 2e-3      # rad: residual unit of the motor angle (~50 um of cable)
ANGLE_QUANTUM = 2 * math.pi / 8192 / math.sqrt(12)   # rad: the encoder's rounding (std)
SPEED_NOISE = 0.5       # rad per m/s of cable speed: stick-slip scatter while the chain moves
JOINT_SCALE = 2e-3      # rad: residual unit of a measured joint
RAMP_RATE = 25.0        # Hz: samples of the ramps used by fit 1
SKIP_AFTER_TURN = 0.3   # s: the start of each ramp (the friction reverses) is left out
COVERAGE = 2.0          # the reported uncertainty: expanded, k = 2 (about 95 %)
STILL_SPEED = 0.02      # rad/s: slower ramp samples are left out (the shaft may stick)
# Type B part of the expanded uncertainty (GUM): the fits' own model error, seen on simulated
# truths (bench/bench_identify.py, test/test_identify.py) where the statistical part alone
# was up to 5x too small (the ramps' model is overdamped, mu and tau_c trade off).
# Relative, except mu (absolute). Combined in quadrature with the statistical part.
MODEL_ERROR = {'youngs_modulus': 0.01, 'damping_ratio': 0.03, 'cable_friction': 0.01,
               'cable_stiffness': 0.02, 'motor_coulomb': 0.05}

# fitted quantity -> its key in the parameter files
KEYS = {
    'youngs_modulus': 'gripper.youngs_modulus_pa',
    'damping_ratio': 'gripper.damping_ratio',
    'cable_friction': 'gripper.cable_friction_coefficient',
    'cable_stiffness': 'gripper.cable_stiffness_n_per_m',
    'motor_coulomb': 'plant.motor_coulomb_nm',
}


class IdentifyError(ValueError):
    """The record cannot be fitted (the message says why)."""


@dataclasses.dataclass
class Estimate:
    values: dict[str, float]          # KEYS' names, SI
    uncertainty: dict[str, float]     # expanded, k = 2 (about 95 %), SI
    residual: dict[str, float]        # RMS of each fit's weighted residual (1 = the noise)
    evaluations: int
    curves: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)   # for plots

    def yaml_values(self) -> dict[str, float]:
        return {KEYS[k]: v for k, v in self.values.items()}

    def yaml_uncertainty(self) -> dict[str, float]:
        return {KEYS[k]: v for k, v in self.uncertainty.items()}


@dataclasses.dataclass
class Model:
    """What the fits vary, starting from the nominal design and plant options."""

    params: DesignParams
    options: PlantOptions

    def design(self, youngs_ratio: float, mu: float, damping: float | None = None,
               cable_stiffness: float | None = None):
        changes = {'youngs_modulus': self.params.youngs_modulus * youngs_ratio,
                   'cable_friction': mu}
        if cable_stiffness is not None:
            changes['cable_stiffness'] = cable_stiffness
        if damping is not None:
            changes['damping_ratio'] = damping
        return derive(self.params.replace(**changes))


def _correlation_factor(series: np.ndarray) -> float:
    """sqrt(tau), tau = 1 + 2 sum_k rho_k the integrated autocorrelation time of a residual
    series (summed until rho_k falls below 0.05): the model error is smooth in time, not
    white, so m samples carry only about m / tau independent ones."""
    r = series - series.mean()
    power = float(r @ r)
    if power <= 0.0:
        return 1.0
    tau = 1.0
    for lag in range(1, r.size // 2):
        rho = float(r[lag:] @ r[:-lag]) / power
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return math.sqrt(tau)


def _sigma(result, series: np.ndarray) -> np.ndarray:
    m, p = result.fun.size, result.x.size
    variance = 2.0 * result.cost / max(m - p, 1)
    jtj = result.jac.T @ result.jac
    return np.sqrt(np.diag(np.linalg.pinv(jtj)) * variance) * _correlation_factor(series)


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
    """Fit 1: z = (E ratio, k_c ratio, mu, tau_c, damping ratio); the shaft's viscous
    friction b is held (the ramps are too slow to separate it from tau_c).

    The ramps are slow, not infinitely slow: each sample is one backward-Euler step of the
    overdamped chain from the previous one, damping B (q - q_prev) / dt (the lag of the curl
    behind the quasi-static one, a millimetre of cable at the nominal ramp; implicit, so it
    stays stable where the tension softens the chain near full curl)."""

    def __init__(self, model: Model, record: Record, excitation: Excitation) -> None:
        self.model, self.record = model, record
        self.viscous = model.options.motor_viscous
        k, slide, _ = _ramp_samples(record, excitation)
        speed, accel = _rates(record)
        # a still shaft sticks: its friction is anywhere in [-tau_c, tau_c], not -s tau_c
        moving = np.abs(speed[k]) >= STILL_SPEED
        if moving.sum() < 20:
            raise IdentifyError('record: the motor hardly moves on the ramps')
        self.k, self.slide = k[moving], slide[moving]
        self.first = np.append(True, self.slide[1:] != self.slide[:-1])
        self.speed, self.accel = speed[self.k], accel[self.k]
        self.effort, self.angle = record.effort[self.k], record.angle[self.k]
        self.joints = _joints_at(record, record.time[self.k])
        # per-sample angle noise: the encoder's rounding at rest, the chain's stick-slip
        # while the cable moves (the locked-joint samples weigh most: they carry k_c)
        cable_speed = np.abs(self.speed) * model.params.pulley_radius
        self.angle_noise = np.hypot(ANGLE_QUANTUM, SPEED_NOISE * cable_speed)
        self.joint_noise = np.hypot(JOINT_SCALE, SPEED_NOISE * cable_speed)[:, None]
        self.r = model.params.pulley_radius
        self.evaluations = 0

    def tension(self, coulomb: float, viscous: float) -> np.ndarray:
        """Drum tension: the shaft's dry friction opposes the ramp's known direction of
        motion (a speed from the quantised angle is too coarse for its sign at ~1 count/s)."""
        torque = self.effort - GM6020.rotor_inertia * self.accel - viscous * self.speed \
            - coulomb * self.slide
        return np.maximum(torque / self.r, 0.0)

    def residual(self, z: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        youngs, stiffness, mu, coulomb, damping = z
        solver = QuasiStatic(self.model.design(youngs, mu, damping))
        k_c = self.model.params.cable_stiffness * stiffness
        tensions = self.tension(coulomb, self.viscous)
        times = self.record.time[self.k]
        angles, qs = np.empty(tensions.size), []
        damping = solver.dynamics.damping_matrix
        for i, (t, s) in enumerate(zip(tensions, self.slide)):
            # one backward-Euler step from the last sample (each ramp starts at rest)
            lag = None if self.first[i] else (damping / (times[i] - times[i - 1]), qs[-1])
            try:
                eq = solver.solve_tension(float(t), slide=float(s), lag=lag)
            except StaticsError:
                eq = solver.solve_tension(float(t), warm_start=False, slide=float(s), lag=lag)
            angles[i] = (eq.displacement + t / k_c) / self.r
            qs.append(eq.q)
        self.fitted = (tensions, angles)
        parts = [(angles - self.angle) / self.angle_noise]
        if self.joints is not None:
            parts.append(((np.array(qs) - self.joints) / self.joint_noise).ravel())
        return np.concatenate(parts)


class _DynamicFit:
    """Fit 2: the damping ratio, by running the plant over the steps' transients."""

    window = 0.25       # s after each step: the transient (later the chain sticks)

    def __init__(self, model: Model, record: Record, excitation: Excitation,
                 fixed: dict[str, float]) -> None:
        self.model, self.record, self.excitation = model, record, excitation
        self.fixed = fixed
        dynamic = [s for s in excitation.segments if s.purpose == DYNAMIC]
        if not dynamic:
            raise IdentifyError('record: the excitation has no dynamic (step) segments')
        self.h = round(float(np.median(np.diff(record.time))), 6)
        # from the settle before the steps (its second half: the sim's own creep settles)
        before = excitation.segments[excitation.segments.index(dynamic[0]) - 1]
        self.first = int(np.searchsorted(record.time, 0.5 * (before.start + before.end)))
        self.last = int(np.searchsorted(record.time, dynamic[-1].end))
        if self.last >= record.time.size or self.last - self.first < 100:
            raise IdentifyError('record: ends before the dynamic segments do')
        self.times = record.time[self.first:self.last]
        self.mask = np.zeros(self.times.size, dtype=bool)
        for s in dynamic:
            self.mask |= (self.times >= s.start) & (self.times < s.start + self.window)
        self.angle = record.angle[self.first:self.last][self.mask]
        self.joint_rows = None
        if record.joints.size:
            rows = np.searchsorted(self.times, record.joint_time)
            keep = (record.joint_time >= self.times[0]) & (rows < self.times.size)
            keep[keep] &= self.mask[rows[keep]]
            self.joint_rows = (rows[keep], record.joints[keep])
        self.evaluations = 0

    def _start(self, plant: GripperPlant, design) -> None:
        """At rest on the uncurl branch (the ramp down came before) at the measured angle:
        x = r theta - T(x) / k_c by fixed-point iteration."""
        solver, k_c = QuasiStatic(design), plant.cable_stiffness
        drum = design.params.pulley_radius * self.record.angle[self.first]
        x, eq = drum, None
        for _ in range(20):
            eq = solver.solve_displacement(x, clamp=True, slide=-1.0)
            x = drum - eq.tension / k_c
        plant.reset(q=eq.q, motor_angle=(eq.displacement + eq.tension / k_c) / plant.r,
                    time=float(self.times[0]))

    def residual(self, damping: float, **changes: float) -> np.ndarray:
        """changes: fit 1's values varied (the keys of ``fixed``), for the propagation."""
        self.evaluations += 1
        fixed = {**self.fixed, **changes}
        design = self.model.design(fixed['youngs_ratio'], fixed['cable_friction'], damping,
                                   fixed['cable_stiffness'])
        options = dataclasses.replace(self.model.options, **{
            k: fixed[k] for k in ('motor_coulomb', 'motor_viscous')})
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
        self.last_angles = angles
        parts = [(angles[self.mask] - self.angle) / ANGLE_SCALE]
        if self.joint_rows is not None:
            rows, measured = self.joint_rows
            parts.append(((joints[rows] - measured) / JOINT_SCALE).ravel())
        return np.concatenate(parts)

    def fit(self, upstream: dict[str, float]) -> tuple[float, float, float]:
        """(zeta, its standard uncertainty, RMS residual). The cost is kinked (stick-slip
        inside the transients): a coarse grid, a bounded 1-D search in the best bracket,
        then the uncertainty from the Jacobian over a 3 % step, plus what fit 1's
        uncertainties ``upstream`` (standard, per key of ``fixed``) carry into zeta: the
        transients depend on mu and tau_c too (linearised: dzeta/dp = -J_z.J_p / J_z.J_z)."""
        def cost(z: float) -> float:
            r = self.residual(z)
            return float(r @ r)
        grid = np.geomspace(0.02, 0.8, 9)            # covers 0.05 .. 0.3 with room
        costs = [cost(z) for z in grid]
        k = int(np.argmin(costs))
        low, high = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        best = minimize_scalar(cost, bounds=(low, high), method='bounded',
                               options={'xatol': 1e-3 * grid[k], 'maxiter': 12})
        zeta = float(best.x)
        r0 = self.residual(zeta)
        step = 0.03 * zeta
        jac = (self.residual(zeta + step) - self.residual(zeta - step)) / (2 * step)
        variance = float(r0 @ r0) / max(r0.size - 1, 1)
        sigma = math.sqrt(variance / float(jac @ jac)) \
            * _correlation_factor(r0[:self.angle.size])
        propagated = 0.0
        for key, spread in upstream.items():
            dp = 0.5 * spread
            low = max(self.fixed[key] - dp, 0.0)      # friction values stay >= 0
            j_p = (self.residual(zeta, **{key: low + 2 * dp})
                   - self.residual(zeta, **{key: low})) / (2 * dp)
            propagated += (float(jac @ j_p) / float(jac @ jac) * spread) ** 2
        return zeta, math.hypot(sigma, math.sqrt(propagated)), float(np.sqrt(np.mean(r0 ** 2)))


def identify(record: Record, excitation: Excitation, params: DesignParams,
             options: PlantOptions, progress: Callable[[str], None] = lambda text: None,
             use_joints: bool = True) -> Estimate:
    """Fit the record; ``params`` and ``options`` are the nominal model and the start."""
    if not use_joints:
        record = dataclasses.replace(record, joints=np.zeros((0, params.n_segments)),
                                     joint_time=np.zeros(0))
    model = Model(params, options)
    fit1 = _QuasiStaticFit(model, record, excitation)
    fit2 = _DynamicFit(model, record, excitation, {})     # checks the record up front
    progress('fit 1/2: quasi-static ramps (modulus, cable stiffness, friction)')
    start1 = np.array([1.0, 1.0, max(params.cable_friction, 0.05), options.motor_coulomb,
                       params.damping_ratio])
    low1, high1 = [0.2, 0.1, 0.0, 0.0, 0.005], [5.0, 10.0, 1.0, 0.2, 2.0]
    result1 = least_squares(fit1.residual, np.clip(start1, low1, high1), bounds=(low1, high1),
                            x_scale=[0.1, 0.1, 0.05, 0.005, 0.05], diff_step=1e-4,
                            xtol=1e-6, ftol=1e-6, max_nfev=15)
    sigma1 = _sigma(result1, result1.fun[:fit1.k.size])
    youngs, stiffness, mu, coulomb, damping1 = result1.x
    progress(f'  E x{youngs:.3f}, k_c x{stiffness:.3f}, mu {mu:.3f}, tau_c {coulomb:.4f} N m, '
             f'zeta {damping1:.3f} ({fit1.evaluations} evaluations)')
    progress('fit 2/2: step transients on the plant (damping ratio)')
    fixed = {'youngs_ratio': youngs, 'cable_friction': mu, 'motor_coulomb': coulomb,
             'cable_stiffness': params.cable_stiffness * stiffness,
             'motor_viscous': options.motor_viscous}
    fit2.fixed = fixed
    zeta, zeta_sigma, rms2 = fit2.fit({'cable_friction': float(sigma1[2]),
                                       'motor_coulomb': float(sigma1[3])})
    progress(f'  zeta {zeta:.4f} ({fit2.evaluations} evaluations)')
    values = {'youngs_modulus': params.youngs_modulus * youngs,
              'damping_ratio': zeta,
              'cable_friction': float(mu),
              'cable_stiffness': params.cable_stiffness * stiffness,
              'motor_coulomb': float(coulomb)}
    sigma1, zeta_sigma = COVERAGE * sigma1, COVERAGE * zeta_sigma
    uncertainty = {'youngs_modulus': params.youngs_modulus * sigma1[0],
                   'damping_ratio': zeta_sigma,
                   'cable_friction': float(sigma1[2]),
                   'cable_stiffness': params.cable_stiffness * sigma1[1],
                   'motor_coulomb': float(sigma1[3])}
    uncertainty = {k: math.hypot(u, MODEL_ERROR[k] * (1.0 if k == 'cable_friction'
                                                      else abs(values[k])))
                   for k, u in uncertainty.items()}
    residual = {'quasi_static_rms': float(np.sqrt(np.mean(result1.fun ** 2))),
                'dynamic_rms': rms2}
    fit1.residual(result1.x)
    fit2.residual(zeta)
    curves = {'ramp_time': record.time[fit1.k], 'ramp_angle': fit1.angle,
              'ramp_tension': fit1.fitted[0], 'ramp_fitted': fit1.fitted[1],
              'ramp_slide': fit1.slide, 'step_time': fit2.times,
              'step_angle': record.angle[fit2.first:fit2.last],
              'step_fitted': fit2.last_angles}
    return Estimate(values, uncertainty, residual, fit1.evaluations + fit2.evaluations,
                    curves)
