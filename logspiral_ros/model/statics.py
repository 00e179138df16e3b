"""Quasi-static equilibrium of the chain and the cable: the joint estimator's model.

Unknowns q (N) and, for a given cable displacement x, the tension T:

    r(q, T) = K(q) + G(q) - G_c(q) f(q) T = lambda      (lambda: joint-limit contact torque)
    L(q) = L0 - x

T is the tension at the drum; f(q) = exp(-s mu Theta(q)) the capstan loss along the routing
(``model.cable``) for a sliding direction s in [-1, 1]: +1 while curling (the cable slides
towards the drum, the joints see less than T), -1 while uncurling (more), 0 no friction. The
two branches bound the hysteresis of a real tendon drive; mu = 0 is the frictionless model.

with the joint limits as unilateral contacts: lambda >= 0 at q = lower, lambda <= 0 at
q = upper, lambda = 0 in between. The complementarity is written as the box-NCP equation
q_i = clip(q_i - r_i / k_i, lower_i, upper_i) and solved by a semismooth Newton method with
a backtracking line search (the active set of touching faces switches inside the iteration).
A solve starts from the previous solution (warm start, the estimator's case), falls back to
a cold guess and then to continuation from straight; it raises StaticsError rather than
return anything that does not satisfy the equations to the tolerance.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import Design
from logspiral_ros.model.dynamics import Dynamics


Lag = tuple[np.ndarray, np.ndarray]     # (C, q_prev): a joint torque C (q - q_prev)


class StaticsError(RuntimeError):
    """No equilibrium found (or the input is out of range); the message says which."""


@dataclasses.dataclass(frozen=True)
class Equilibrium:
    q: np.ndarray                  # joint angles (rad)
    tension: float                 # cable tension (N)
    displacement: float            # cable pulled in from straight (m)
    iterations: int                # Newton iterations of the successful attempt
    contact: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    # ^ joint-limit contact torque lambda per joint (N m): > 0 back stop, < 0 curl stop


def _check_slide(slide: float) -> float:
    if not (isinstance(slide, (int, float, np.floating)) and -1.0 <= slide <= 1.0):
        raise StaticsError(f'slide: must be a number in [-1, 1] (sliding direction), '
                           f'got {slide!r}')
    return float(slide)


class QuasiStatic:
    """Equilibrium solver; keeps the last solution as the next warm start."""

    def __init__(self, design: Design, tolerance: float = 1e-10, max_iterations: int = 40,
                 continuation_steps: int = 20, gravity: np.ndarray | None = None) -> None:
        self.design = design
        self.dynamics = Dynamics(design, gravity=gravity)
        self.cable = Cable(design)
        self.lower = np.asarray(design.lower, dtype=float)
        self.upper = np.asarray(design.upper, dtype=float)
        self.k = self.dynamics.stiffness
        self.tolerance = tolerance            # rad (residuals are scaled to angles by 1/k)
        self.max_iterations = max_iterations
        self.continuation_steps = continuation_steps
        self.max_displacement = self.cable.displacement(self.upper)
        self.full_curl_tension = self._full_curl_tension()
        self._warm: tuple[np.ndarray, float] | None = None

    # --- residuals ---------------------------------------------------------------------------
    def _arms(self, q: np.ndarray, slide: float) -> np.ndarray:
        """Joint torque per newton at the drum: G_c f (G_c without friction)."""
        arms = self.cable.moment_arms(q)
        if self.cable.friction == 0.0 or slide == 0.0:
            return arms
        return arms * self.cable.tension_factors(q, slide)[0]

    def joint_residual(self, q: np.ndarray, tension: float, slide: float = 0.0,
                       lag: Lag | None = None) -> np.ndarray:
        """r(q, T) = K(q) + G(q) - G_c(q) f(q) T [+ C (q - q_prev)] (equals the contact
        torque at equilibrium); lag = (C, q_prev), e.g. C = B / dt: the damping of a slow
        motion from q_prev, one backward-Euler step of the overdamped chain."""
        residual = self.dynamics.elastic(q) + self.dynamics.gravity(q) \
            - self._arms(q, slide) * tension
        return residual if lag is None else residual + lag[0] @ (q - lag[1])

    def _box(self, q: np.ndarray, tension: float, slide: float,
             lag: Lag | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Box-NCP residual phi(q) in rad and the mask of joints that are free."""
        trial = q - self.joint_residual(q, tension, slide, lag) / self.k
        clipped = np.clip(trial, self.lower, self.upper)
        return q - clipped, (trial > self.lower) & (trial < self.upper)

    def _joint_jacobian(self, q: np.ndarray, tension: float, slide: float) -> np.ndarray:
        """d r / d q."""
        jac = self.dynamics.gravity_jacobian(q)
        if self.cable.friction == 0.0 or slide == 0.0:
            jac[np.diag_indices_from(jac)] += self.k - tension * self.cable.moment_arm_slopes(q)
            return jac
        f, df_dq, _ = self.cable.tension_factors(q, slide)
        jac[np.diag_indices_from(jac)] += self.k - tension * self.cable.moment_arm_slopes(q) * f
        return jac - tension * self.cable.moment_arms(q)[:, None] * df_dq

    def _displacement_system(self, z: np.ndarray, target: float, slide: float = 0.0,
                             lag: Lag | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Residual and generalized Jacobian of (box-NCP rows, cable row) in z = (q, T)."""
        q, tension = z[:-1], z[-1]
        n = q.size
        phi, free = self._box(q, tension, slide, lag)
        jac = np.zeros((n + 1, n + 1))
        jac[:n, :n][~free] = np.eye(n)[~free]
        joint = self._joint_jacobian(q, tension, slide)
        if lag is not None:
            joint = joint + lag[0]
        jac[:n, :n][free] = joint[free] / self.k[free, None]
        jac[:n, n][free] = -self._arms(q, slide)[free] / self.k[free]
        scale = self.cable.offset[0]          # cable row in rad-like units
        cable_row = (self.cable.displacement(q) - target) / scale
        jac[n, :n] = self.cable.moment_arms(q) / scale
        return np.append(phi, cable_row), jac

    def _tension_system(self, q: np.ndarray, tension: float, slide: float = 0.0,
                        lag: Lag | None = None) -> tuple[np.ndarray, np.ndarray]:
        phi, free = self._box(q, tension, slide, lag)
        jac = np.eye(q.size)
        joint = self._joint_jacobian(q, tension, slide)
        if lag is not None:
            joint = joint + lag[0]
        jac[free] = joint[free] / self.k[free, None]
        return phi, jac

    # --- Newton ------------------------------------------------------------------------------
    def _newton(self, z: np.ndarray, system) -> tuple[np.ndarray, int] | None:
        """Semismooth Newton with backtracking on 0.5 |phi|^2; None if it fails."""
        residual, jac = system(z)
        merit = 0.5 * residual @ residual
        for iteration in range(1, self.max_iterations + 1):
            if np.max(np.abs(residual)) < self.tolerance:
                return z, iteration - 1
            try:
                step = np.linalg.solve(jac, -residual)
            except np.linalg.LinAlgError:
                return None
            for _ in range(30):
                trial = z + step
                trial_residual, trial_jac = system(trial)
                trial_merit = 0.5 * trial_residual @ trial_residual
                if trial_merit <= (1 - 1e-4) * merit or trial_merit < 0.5 * self.tolerance ** 2:
                    break
                step *= 0.5
            else:
                return None
            z, residual, jac, merit = trial, trial_residual, trial_jac, trial_merit
        return (z, self.max_iterations) if np.max(np.abs(residual)) < self.tolerance else None

    # --- initial guesses ---------------------------------------------------------------------
    def _linear_guess(self, target: float) -> np.ndarray:
        """Gravity-free guess: q = clip(G_c(0) T / k), T from the cable length by bisection."""
        arms = self.cable.offset
        low, high = 0.0, 1.0
        while self.cable.displacement(np.clip(arms * high / self.k, self.lower,
                                              self.upper)) < target and high < 1e6:
            high *= 2
        for _ in range(60):
            mid = 0.5 * (low + high)
            q = np.clip(arms * mid / self.k, self.lower, self.upper)
            low, high = (mid, high) if self.cable.displacement(q) < target else (low, mid)
        q = np.clip(arms * high / self.k, self.lower, self.upper)
        return np.append(q, high)

    def _full_curl_tension(self, slide: float = 0.0) -> float:
        """Least drum tension that holds every joint on its curl stop."""
        q = self.upper
        need = (self.dynamics.elastic(q) + self.dynamics.gravity(q)) / self._arms(q, slide)
        return float(max(need.max(), 0.0))

    # --- public solves -----------------------------------------------------------------------
    def solve_displacement(self, x: float, warm_start: bool = True, clamp: bool = False,
                           slide: float = 0.0, lag: Lag | None = None) -> Equilibrium:
        """Configuration and drum tension for a cable displacement x in [0, max_displacement],
        on the friction branch of sliding direction ``slide`` (module doc); with ``lag``
        (joint_residual) the next step of a slow, damped motion (fallbacks: without it).

        clamp=True clips a finite x into the range first (an estimator fed by the motor
        angle sees the cable stretch and encoder noise beyond both ends)."""
        if clamp and isinstance(x, (int, float, np.floating)) and math.isfinite(x):
            x = min(max(float(x), 0.0), self.max_displacement)
        if not (isinstance(x, (int, float, np.floating)) and math.isfinite(x)
                and -1e-12 <= x <= self.max_displacement + 1e-12):
            raise StaticsError(f'displacement: must be in [0, {self.max_displacement:.6f}] m '
                               f'(straight to fully curled), got {x!r}')
        x = float(min(max(x, 0.0), self.max_displacement))
        slide = _check_slide(slide)
        if x <= 1e-12:   # straight: the back stops carry gravity, the cable is just taut
            return self._finish(np.zeros(self.design.n), 0.0, x, 0, slide)
        if x >= self.max_displacement - 1e-12:
            return self._finish(self.upper.copy(), self._full_curl_tension(slide), x, 0, slide)

        def system(z: np.ndarray):
            return self._displacement_system(z, x, slide, lag)

        starts = ([np.append(*self._warm)] if warm_start and self._warm is not None else [])
        starts.append(self._linear_guess(x))
        for start in starts:
            found = self._newton(start, system)
            if found is not None and found[0][-1] >= 0.0:
                z, iterations = found
                return self._finish(z[:-1], float(z[-1]), x, iterations, slide, lag)
        found = self._continuation(x, slide)
        if found is None:
            found = self._minimise(x, slide)
        if found is None:
            raise StaticsError(f'displacement: no equilibrium found for x = {x!r} m '
                               '(Newton and continuation from straight failed)')
        return found

    def _continuation(self, x: float, slide: float) -> Equilibrium | None:
        z = self._linear_guess(x / self.continuation_steps)
        iterations = 0
        for step in range(1, self.continuation_steps + 1):
            target = x * step / self.continuation_steps
            found = self._newton(z, lambda zz: self._displacement_system(zz, target, slide))
            if found is None or found[0][-1] < 0.0:
                return None
            z, used = found
            iterations += used
        return self._finish(z[:-1], float(z[-1]), x, iterations, slide)

    def _minimise(self, x: float, slide: float) -> Equilibrium | None:
        """Last resort (soft, gravity-dominated designs): the equilibrium is a minimum of
        hinge + gravity energy on L(q) = L0 - x within the limits; SLSQP finds one, the
        Newton iteration then polishes it (and the tolerance check still applies)."""
        from scipy.optimize import minimize
        dyn, scale = self.dynamics, 1.0 / float(self.k.max())

        def energy(q):
            return scale * (dyn.elastic_energy(q) + dyn.gravity_energy(q)), \
                scale * (dyn.elastic(q) + dyn.gravity(q))
        start = self._linear_guess(x)[:-1]
        result = minimize(energy, start, jac=True, method='SLSQP',
                          bounds=list(zip(self.lower, self.upper)),
                          constraints=[{'type': 'eq',
                                        'fun': lambda q: (self.cable.displacement(q) - x) * 1e3,
                                        'jac': lambda q: self.cable.moment_arms(q) * 1e3}],
                          options={'ftol': 1e-14, 'maxiter': 500})
        q = np.clip(result.x, self.lower, self.upper)
        free = (q > self.lower + 1e-6) & (q < self.upper - 1e-6)
        arms, rest = self.cable.moment_arms(q)[free], (dyn.elastic(q) + dyn.gravity(q))[free]
        tension = float(arms @ rest / (arms @ arms)) if free.any() else 0.0
        found = self._newton(np.append(q, tension),
                             lambda z: self._displacement_system(z, x, slide))
        if found is None or found[0][-1] < 0.0:
            return None
        return self._finish(found[0][:-1], float(found[0][-1]), x, found[1], slide)

    def solve_tension(self, tension: float, warm_start: bool = True, slide: float = 0.0,
                      lag: Lag | None = None) -> Equilibrium:
        """Configuration held by a drum tension T >= 0 (N), friction branch ``slide``;
        with ``lag`` (joint_residual) the next step of a slow, damped motion."""
        if not (isinstance(tension, (int, float, np.floating)) and math.isfinite(tension)
                and tension >= 0.0):
            raise StaticsError(f'tension: must be a finite number in [0, inf) N, got {tension!r}')
        tension, slide = float(tension), _check_slide(slide)

        def system(q: np.ndarray):
            return self._tension_system(q, tension, slide, lag)

        starts = [self._warm[0]] if warm_start and self._warm is not None else []
        starts += [np.zeros(self.design.n), np.clip(self.cable.offset * tension / self.k,
                                                    self.lower, self.upper)]
        for start in starts:
            found = self._newton(start.copy(), system)
            if found is not None:
                q, iterations = found
                return self._finish(q, tension, self.cable.displacement(q), iterations, slide,
                                    lag)
        found = self._continuation_tension(tension, slide, lag) \
            or self._minimise_tension(tension, slide, lag)
        if found is None:
            raise StaticsError(f'tension: no equilibrium found for T = {tension!r} N')
        return found

    def _continuation_tension(self, tension: float, slide: float,
                              lag: Lag | None = None) -> Equilibrium | None:
        q, iterations = np.zeros(self.design.n), 0
        for step in range(1, self.continuation_steps + 1):
            level = tension * step / self.continuation_steps
            found = self._newton(q, lambda qq: self._tension_system(qq, level, slide, lag))
            if found is None:
                return None
            q, used = found
            iterations += used
        return self._finish(q, tension, self.cable.displacement(q), iterations, slide, lag)

    def _minimise_tension(self, tension: float, slide: float,
                          lag: Lag | None = None) -> Equilibrium | None:
        """Last resort: a bounded minimum of hinge + gravity energy - T * displacement."""
        from scipy.optimize import minimize
        dyn, cable, scale = self.dynamics, self.cable, 1.0 / float(self.k.max())

        def energy(q):
            value = dyn.elastic_energy(q) + dyn.gravity_energy(q) - tension * cable.displacement(q)
            grad = dyn.elastic(q) + dyn.gravity(q) - tension * cable.moment_arms(q)
            return scale * value, scale * grad
        result = minimize(energy, np.zeros(self.design.n), jac=True, method='L-BFGS-B',
                          bounds=list(zip(self.lower, self.upper)),
                          options={'ftol': 1e-15, 'gtol': 1e-12, 'maxiter': 2000})
        found = self._newton(np.clip(result.x, self.lower, self.upper),
                             lambda q: self._tension_system(q, tension, slide, lag))
        if found is None:
            return None
        return self._finish(found[0], tension, self.cable.displacement(found[0]), found[1],
                            slide, lag)

    def _finish(self, q: np.ndarray, tension: float, x: float, iterations: int,
                slide: float = 0.0, lag: Lag | None = None) -> Equilibrium:
        q = np.clip(q, self.lower, self.upper)
        self._warm = (q.copy(), tension)
        return Equilibrium(q=q, tension=tension, displacement=x, iterations=iterations,
                           contact=self.joint_residual(q, tension, slide, lag))

    def reset_warm_start(self) -> None:
        self._warm = None
