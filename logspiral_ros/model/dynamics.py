"""Lagrange-Euler dynamics of the chain (the paper's eq. 7-12), over Pinocchio.

    tau = D(q) qdd + C(q, qd) qd + G(q) + K(q) + b(qd)

D, C, G come from the Pinocchio model of the generated URDF (gravity along -y). The elastic
torque of the middle layers is linear about straight, K(q) = diag(k) q. Damping convention
(the design's damping_ratio zeta = 0.15): *modal* damping about the straight pose,
B = D0 Phi diag(2 zeta w_n) Phi^T D0 with K Phi = D0 Phi diag(w_n^2), Phi^T D0 Phi = I,
so every linearised mode has exactly the ratio zeta. Rayleigh alpha D + beta K can match
only two modes; the equivalent alpha, beta through the first and last mode are reported by
:meth:`Dynamics.rayleigh_equivalent` for comparison. b(qd) = B qd.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import scipy.linalg

from logspiral_ros.model.design import Design
from logspiral_ros.model.kinematics import pinocchio_model


class Dynamics:
    """Small functions over one Pinocchio model/data pair (not thread-safe: one per thread)."""

    def __init__(self, design: Design, gravity: np.ndarray | None = None) -> None:
        """gravity: optional (x, y) acceleration in the base frame (m/s^2) replacing the
        default (0, -g) -- e.g. for a gripper mounted in another orientation."""
        self.design = design
        self.model = pinocchio_model(design).copy()
        if gravity is not None:
            self.model.gravity.linear = np.array([float(gravity[0]), float(gravity[1]), 0.0])
        self.data = self.model.createData()
        self.n = self.model.nv
        self._lower = np.tril_indices(self.n, -1)
        self.stiffness = np.asarray(design.stiffness, dtype=float).copy()
        self.damping_ratio = design.params.damping_ratio
        self.natural_frequencies, self.modes = self._modes()
        self.damping_matrix = self._modal_damping()

    # --- the terms of eq. 7-12 -------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """D(q), symmetric positive definite (kg m^2)."""
        mass = pin.crba(self.model, self.data, np.asarray(q, dtype=float)).copy()
        mass[self._lower] = mass.T[self._lower]     # crba computes the upper triangle only
        return mass

    def coriolis(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd) with Ddot - 2C skew-symmetric (Pinocchio's factorisation)."""
        return pin.computeCoriolisMatrix(self.model, self.data, np.asarray(q, dtype=float),
                                         np.asarray(qd, dtype=float)).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q) = dV_g/dq, gravity along -y (N m)."""
        return pin.computeGeneralizedGravity(self.model, self.data,
                                             np.asarray(q, dtype=float)).copy()

    def gravity_jacobian(self, q: np.ndarray) -> np.ndarray:
        """dG/dq (N m/rad)."""
        return pin.computeGeneralizedGravityDerivatives(
            self.model, self.data, np.asarray(q, dtype=float)).copy()

    def elastic(self, q: np.ndarray) -> np.ndarray:
        """K(q) = diag(k) q: the middle layers only (joint-limit contacts are not in it)."""
        return self.stiffness * np.asarray(q, dtype=float)

    def damping(self, qd: np.ndarray) -> np.ndarray:
        """b(qd) = B qd (N m)."""
        return self.damping_matrix @ np.asarray(qd, dtype=float)

    def nonlinear(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd) qd + G(q) in one pass."""
        return pin.nonLinearEffects(self.model, self.data, np.asarray(q, dtype=float),
                                    np.asarray(qd, dtype=float)).copy()

    def inverse(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = D qdd + C qd + G + K(q) + b(qd)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        rigid = pin.rnea(self.model, self.data, q, qd, np.asarray(qdd, dtype=float))
        return rigid + self.elastic(q) + self.damping(qd)

    def forward(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
                elastic: bool = True, damped: bool = True) -> np.ndarray:
        """qdd from tau (aba ignores stiffness/damping, so they are subtracted here)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        tau = np.asarray(tau, dtype=float)
        if elastic:
            tau = tau - self.elastic(q)
        if damped:
            tau = tau - self.damping(qd)
        return pin.aba(self.model, self.data, q, qd, tau).copy()

    # --- energy ------------------------------------------------------------------------------
    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        return float(pin.computeKineticEnergy(self.model, self.data, np.asarray(q, dtype=float),
                                              np.asarray(qd, dtype=float)))

    def gravity_energy(self, q: np.ndarray) -> float:
        return float(pin.computePotentialEnergy(self.model, self.data,
                                                np.asarray(q, dtype=float)))

    def elastic_energy(self, q: np.ndarray) -> float:
        q = np.asarray(q, dtype=float)
        return float(0.5 * np.dot(self.stiffness * q, q))

    def energy(self, q: np.ndarray, qd: np.ndarray, elastic: bool = True) -> float:
        """Kinetic + gravity (+ elastic) energy (J)."""
        total = self.kinetic_energy(q, qd) + self.gravity_energy(q)
        return total + (self.elastic_energy(q) if elastic else 0.0)

    # --- damping model -----------------------------------------------------------------------
    def _modes(self) -> tuple[np.ndarray, np.ndarray]:
        """Undamped modes about straight: K phi = w^2 D0 phi, mass-normalised."""
        mass = self.mass_matrix(np.zeros(self.n))
        omega2, modes = scipy.linalg.eigh(np.diag(self.stiffness), mass)
        return np.sqrt(omega2), modes

    def _modal_damping(self) -> np.ndarray:
        mass = self.mass_matrix(np.zeros(self.n))
        left = mass @ self.modes
        b = left @ np.diag(2.0 * self.damping_ratio * self.natural_frequencies) @ left.T
        return 0.5 * (b + b.T)

    def rayleigh_equivalent(self) -> tuple[float, float]:
        """(alpha, beta) of alpha D0 + beta K giving zeta at the first and last mode."""
        w1, w2 = self.natural_frequencies[0], self.natural_frequencies[-1]
        zeta = self.damping_ratio
        beta = 2 * zeta / (w1 + w2)
        return beta * w1 * w2, beta
