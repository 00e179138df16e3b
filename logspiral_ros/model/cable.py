"""The actuation cable: length, moment arms and the pulley, from the hole geometry.

At joint i the cable passes through one hole in each neighbouring segment, at lateral
offset d_i (curl side) and axial distance a_i from the joint. The hole-to-hole span is
L_i(q) = 2 (a_i cos(q/2) - d_i sin(q/2)); inside the segments the cable runs straight
between the two holes of a segment, which does not depend on q. The moment arms are
G_c = -dL/dq (joint torque per newton of tension; tau = G_c T by virtual work).

Friction in the holes (capstan): a cable sliding over a curved guide keeps
T_out = T_in exp(-mu wrap) in the sliding direction (Euler-Eytelwein belt friction). The
cable turns at every hole: from segment i-1's inside run (angle beta_{i-1} to its axis) onto
the span of joint i (angle q_i/2, by the holes' symmetry about the joint), then onto segment
i's run (beta_i). Seen from the drum, span i has passed the holes of joints 1..i-1 and the
first hole of joint i: its tension is T exp(-s mu Theta_i) with Theta_i the wrap summed over
them and s in [-1, 1] the sliding direction (+1 cable drawn towards the drum, curling). The
joint torques become G_c,i T exp(-s mu Theta_i).
"""
from __future__ import annotations

import numpy as np

from logspiral_ros.model.design import Design


class Cable:
    """Cable routing of a design; every method is vectorised over the joints."""

    def __init__(self, design: Design) -> None:
        self.design = design
        self.offset = np.asarray(design.cable_offset, dtype=float)      # d_i
        self.half_gap = np.asarray(design.cable_half_gap, dtype=float)  # a_i
        self.pulley_radius = design.params.pulley_radius
        self.inside_length = self._inside_length(design)
        self.rest_length = self.length(np.zeros(design.n))
        self.friction = design.params.cable_friction
        self.run_angles = self._run_angles(design)
        self._before_runs = np.append(0.0, self.run_angles[:-1])
        self._strict_lower = np.tri(design.n, k=-1)

    def _inside_length(self, design: Design) -> float:
        """Straight runs inside the segments: hole (a_i, d_i) to hole (l_i - a_{i+1}, d_{i+1});
        the last segment's run ends at the tip anchor (l_N, d_N)."""
        a_next = np.append(self.half_gap[1:], 0.0)
        d_next = np.append(self.offset[1:], self.offset[-1])
        runs = np.hypot(design.length - self.half_gap - a_next, d_next - self.offset)
        return float(runs.sum())

    def _run_angles(self, design: Design) -> np.ndarray:
        """beta_i: direction of the straight run inside segment i relative to its axis (rad)."""
        a_next = np.append(self.half_gap[1:], 0.0)
        d_next = np.append(self.offset[1:], self.offset[-1])
        return np.arctan2(d_next - self.offset, design.length - self.half_gap - a_next)

    def wraps(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Theta_i (rad): wrap from the drum to span i; and dTheta_i/dq_j (lower triangular).

        The cable enters the base hole along the axis (beta_0 = 0)."""
        half = 0.5 * np.asarray(q, dtype=float)
        before = half - self._before_runs       # turn onto span i
        after = half + self.run_angles          # turn off span i
        hole_in, hole_out = np.abs(before), np.abs(after)
        theta = np.cumsum(hole_in) + np.cumsum(hole_out) - hole_out
        slope_in, slope_out = 0.5 * np.sign(before), 0.5 * np.sign(after)
        jac = self._strict_lower * (slope_in + slope_out)
        jac.flat[::theta.size + 1] = slope_in
        return theta, jac

    def tension_factors(self, q: np.ndarray, slide: float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """f_i = exp(-slide mu Theta_i): tension of span i per newton at the drum; df/dq
        (N x N) and df/dslide. slide in [-1, 1]: +1 the cable slides towards the drum."""
        theta, jac = self.wraps(q)
        f = np.exp(-slide * self.friction * theta)
        return f, (-slide * self.friction * f)[:, None] * jac, -self.friction * theta * f

    def spans(self, q: np.ndarray) -> np.ndarray:
        """Hole-to-hole span L_i(q) at every joint (m)."""
        half = 0.5 * np.asarray(q, dtype=float)
        return 2.0 * (self.half_gap * np.cos(half) - self.offset * np.sin(half))

    def length(self, q: np.ndarray) -> float:
        """Total cable length from the base hole to the tip anchor (m)."""
        return self.inside_length + float(self.spans(q).sum())

    def moment_arms(self, q: np.ndarray) -> np.ndarray:
        """G_c(q) = -dL/dq (m): joint torque per newton of cable tension."""
        half = 0.5 * np.asarray(q, dtype=float)
        return self.half_gap * np.sin(half) + self.offset * np.cos(half)

    def moment_arm_slopes(self, q: np.ndarray) -> np.ndarray:
        """dG_c,i/dq_i = L_i(q)/4 (the Jacobian of G_c is diagonal)."""
        return 0.25 * self.spans(q)

    def geometry(self, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(length, G_c, dG_c/dq) from one evaluation of the half-angle sines (fast path)."""
        half = 0.5 * np.asarray(q, dtype=float)
        c, s = np.cos(half), np.sin(half)
        spans = 2.0 * (self.half_gap * c - self.offset * s)
        return self.inside_length + float(spans.sum()), \
            self.half_gap * s + self.offset * c, 0.25 * spans

    def displacement(self, q: np.ndarray) -> float:
        """Cable pulled in to reach q from straight: rest_length - length(q) (m)."""
        return self.rest_length - self.length(q)

    def joint_torques(self, q: np.ndarray, tension: float) -> np.ndarray:
        """tau = G_c(q) T for a tension T >= 0 (a cable cannot push)."""
        if not tension >= 0.0:
            raise ValueError(f'tension: must be >= 0 N (a cable only pulls), got {tension!r}')
        return self.moment_arms(q) * tension

    def reflected_inertia(self, q: np.ndarray, rotor_inertia: float) -> np.ndarray:
        """(J_m / r^2) G_c G_c^T: the motor inertia seen by the joints while the cable is taut."""
        arms = self.moment_arms(q)
        return (rotor_inertia / self.pulley_radius ** 2) * np.outer(arms, arms)


def motor_angle_from_displacement(x: float, design: Design) -> float:
    """Motor shaft angle (rad) that winds x metres of cable onto the drum."""
    return x / design.params.pulley_radius


def displacement_from_motor_angle(theta: float, design: Design) -> float:
    """Cable wound onto the drum (m) for a shaft angle theta (rad), positive = pulling in."""
    return theta * design.params.pulley_radius


def full_curl(design: Design) -> np.ndarray:
    """Every joint at its curl-side contact: the log spiral."""
    return np.asarray(design.upper, dtype=float).copy()


def max_displacement(design: Design) -> float:
    """Cable displacement that curls the gripper fully."""
    return Cable(design).displacement(full_curl(design))
