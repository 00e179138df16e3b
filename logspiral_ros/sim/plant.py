"""Time-stepping simulator of the gripper: 18-DOF chain + cable + GM6020 shaft.

Generalised coordinates z = (q_1..q_N, theta): joint angles and the motor shaft angle
(positive = winding cable in, cable displacement r*theta). Forces:

- chain: -C qd - G - K q - B qd (model.dynamics), joint-limit contacts, obstacle contact;
- cable: a stiff unilateral spring between the drum and the chain. Stretch
  e = r theta - (L0 - L(q)); T = max(0, k_c e + c_c de/dt) while e > 0, else 0 (slack: no
  push). Generalised force (G_c T, -r T);
- motor: the commanded torque clamped to +-continuous torque and to the back-EMF envelope
  Kt (+-V - Ke w)/R, which makes the no-load speed (320 rpm) a hard ceiling.

Integration: linearly implicit Euler on every substep,
(M + h D + h^2 K) v+ = M v + h f(z, v) + h D v, z+ = z + h v+, with D and K the damping and
stiffness Jacobians of all the stiff forces (cable, contacts, hinges, EMF braking). The
unilateral elements (joint stops, cable, obstacle) and the motor's torque-speed branch are
decided at the END of the step (active-set iteration of the piecewise-linear step), so a
contact that closes inside a step gets its impulse in that step instead of chattering.
Unconditionally stable for the stiff linear parts; its fixed points are the exact
equilibria of the force model (the statics test relies on that). One substep per 1 ms.
Joint stops are frictionless. The obstacle contact has Coulomb friction, regularised as a
stick spring with a Coulomb cap (an elasto-plastic bristle per contact): while sticking the
contact point's tangential displacement s from its anchor pulls back with
k_t s + c_t ds/dt (the normal stiffness and damping, so it goes into the implicit matrix
like the normal row); when that exceeds mu N the contact slips with mu N (N implicit in the
step too) and the anchor follows. Stick/slip is part of the end-of-step active set. The drum
has no friction unless motor_viscous or motor_coulomb is set. Cable friction in the routing holes
(capstan, model.cable; the design's cable_friction_coefficient) scales the joint torques by
f_i = exp(-s mu Theta_i), s = tanh(G_c.qd / v_e) the regularised sliding direction; the
shaft's dry friction is tau_c tanh(w r / v_e). Both are linearised into the implicit step (a
damping v_e^-1 large while crawling), so the regularised Coulomb is stable at 1 ms; below
v_e a held load creeps at a fraction of v_e instead of sticking.

A Cylinder with a mass is a free body: z grows by its (x, y[, phi]), its mass block joins M,
gravity (-y, or rotated by the mount's pitch) joins f, and the same contact rows (normal and
bristle) get its columns, so the contact pushes it equally and oppositely in the same
implicit solve. Nothing else holds it: no palm or table, so a grasp is held by the segments
alone.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv as _gesv

from logspiral_ros.model.cable import Cable
from logspiral_ros.model.design import Design, DesignParams, derive
from logspiral_ros.model.dynamics import Dynamics
from logspiral_ros.model.motor import GM6020, MotorSpec
from logspiral_ros.model.segment import outline


class PlantError(RuntimeError):
    """The integration produced a non-finite state (the message names the step); the
    plant must be reset before it is stepped again."""


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """A cylindrical object, axis along z: center (x, y) in the base frame (m).

    mass None: fixed in place. A mass (kg) makes it a free body in the plane (x, y and,
    if rotates, the rotation about its axis with a solid disc's inertia m D^2 / 8) under
    gravity, pushed by the same contact forces that push the segments. rotates False:
    the friction acts on the translation only (a block that slides, never rolls).
    """

    center: tuple[float, float]
    diameter: float
    mass: float | None = None
    rotates: bool = True

    def __post_init__(self) -> None:
        if not (len(self.center) == 2 and all(math.isfinite(c) for c in self.center)):
            raise ValueError(f'center: must be two finite numbers (m), got {self.center!r}')
        if not (math.isfinite(self.diameter) and 0.0 < self.diameter <= 1.0):
            raise ValueError(f'diameter: must be in (0, 1] m, got {self.diameter!r}')
        if self.mass is not None and not (math.isfinite(self.mass) and 0.0 < self.mass <= 100.0):
            raise ValueError(f'mass: must be in (0, 100] kg or None (fixed), got {self.mass!r}')

    @property
    def movable(self) -> bool:
        return self.mass is not None


@dataclasses.dataclass(frozen=True)
class PlantState:
    time: float                  # s
    motor_angle: float           # rad, positive = cable pulled in
    motor_velocity: float        # rad/s
    motor_torque: float          # N m actually applied (after the GM6020 clamp)
    q: np.ndarray                # joint angles (rad)
    qd: np.ndarray               # joint velocities (rad/s)
    tension: float               # cable tension (N)
    cable_stretch: float         # m; <= 0 means slack
    contact_forces: np.ndarray   # joint-limit contact torque per joint (N m; + back, - curl)
    obstacle_forces: np.ndarray  # normal force of the obstacle on each segment (N)
    obstacle_friction: np.ndarray | None = None   # tangential force on each segment (N)
    obstacle_center: np.ndarray | None = None     # current object center (m), None: no object
    obstacle_velocity: np.ndarray | None = None   # (vx, vy[, omega]) of a movable object


@dataclasses.dataclass(frozen=True)
class PlantOptions:
    cable_damping_ratio: float = 0.5      # of the drum-on-cable mode (J_m/r^2 on k_c)
    face_stiffness: float = 1.0e9         # N/m: numerical stiffness of touching faces
    contact_damping_ratio: float = 1.0
    obstacle_stiffness: float = 2.0e4     # N/m per segment contact
    obstacle_damping: float = 5.0         # N s/m
    obstacle_friction: float = 0.7        # Coulomb mu, TPU on a typical object (stated)
    max_substep: float = 1.0e-3           # s
    motor_viscous: float = 0.0            # N m s/rad bearing friction (none stated)
    motor_coulomb: float = 0.0            # N m dry friction of the shaft (none stated)
    friction_velocity: float = 1.0e-4     # m/s of cable: Coulomb terms regularised by tanh(v/this)
    supply_voltage: float | None = None   # V; None = the motor's rated voltage


# ROS parameter name under plant.* (unit in the name) -> PlantOptions field
PLANT_OPTION_KEYS = {
    'cable_damping_ratio': 'cable_damping_ratio',
    'face_stiffness_n_per_m': 'face_stiffness',
    'contact_damping_ratio': 'contact_damping_ratio',
    'obstacle_stiffness_n_per_m': 'obstacle_stiffness',
    'obstacle_damping_n_s_per_m': 'obstacle_damping',
    'obstacle_friction': 'obstacle_friction',
    'max_substep_s': 'max_substep',
    'motor_viscous_nm_s_per_rad': 'motor_viscous',
    'motor_coulomb_nm': 'motor_coulomb',
    'friction_velocity_m_s': 'friction_velocity',
}


def plant_options_from_dict(values: dict) -> dict:
    """GripperPlant keyword options from a ``plant:`` mapping (ROS parameter names)."""
    out = {}
    for key, value in values.items():
        if key not in PLANT_OPTION_KEYS:
            raise ValueError(f'plant.{key}: unknown option; allowed: '
                             + ', '.join(sorted(PLANT_OPTION_KEYS)))
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or value < 0:
            raise ValueError(f'plant.{key}: must be a finite number >= 0, got {value!r}')
        out[PLANT_OPTION_KEYS[key]] = float(value)
    return out


@dataclasses.dataclass(frozen=True)
class _Elements:
    """Penalty elements of one substep: joint stops (one per joint, the nearer side),
    the cable (J = d stretch / dz) and the obstacle rows."""

    limit_p0: np.ndarray
    limit_side: np.ndarray      # +1: curl stop (upper), -1: back stop (lower)
    cable_p0: float
    cable_jac: np.ndarray
    cable_force: np.ndarray     # J with the capstan factors: the force is -cable_force T
    obstacle: '_Rows | None'


@dataclasses.dataclass(frozen=True)
class _Rows:
    """The obstacle's penalty rows: penetration p0 (> 0 = touching), J = dp/dz, the
    stiffness k and damping c of every row; tjac = d(tangential displacement)/dz of the
    contact points (friction)."""

    p0: np.ndarray
    jac: np.ndarray
    k: float
    c: float
    tjac: np.ndarray


class GripperPlant:
    """``step(dt, motor_torque) -> PlantState``; the GM6020 emulator drives this."""

    max_active_set_iterations = 60   # contacts can propagate one joint per pass

    def __init__(self, design: Design, motor: MotorSpec = GM6020,
                 obstacle: Cylinder | None = None, pitch: float = 0.0, **opts: float) -> None:
        """pitch: the mount tilted tip-up by this angle (rad), gravity rotated into the base
        frame; half the taper angle makes the curl-side face level (sim.grasp.level_pitch)."""
        if not (math.isfinite(pitch) and abs(pitch) <= 0.5 * math.pi):
            raise ValueError(f'pitch: must be in [-pi/2, pi/2] rad, got {pitch!r}')
        self.design = design
        self.motor = motor
        self.obstacle = obstacle
        self.pitch = pitch
        self.options = PlantOptions(**opts)
        if not self.options.max_substep > 0.0:
            raise ValueError(f'max_substep: must be > 0 s, got {self.options.max_substep!r}')
        if not self.options.friction_velocity > 0.0:
            raise ValueError('friction_velocity: must be > 0 m/s, got '
                             f'{self.options.friction_velocity!r}')
        g = design.params.gravity
        self.dynamics = Dynamics(design, gravity=(-g * math.sin(pitch), -g * math.cos(pitch)))
        self.model, self.data = self.dynamics.model, self.dynamics.data
        self.cable = Cable(design)
        self.n = design.n
        self.r = design.params.pulley_radius
        self.lower, self.upper = np.asarray(design.lower), np.asarray(design.upper)
        self._setup_constants()
        self.reset()

    def _setup_constants(self) -> None:
        o, n = self.options, self.n
        self.cable_stiffness = self.design.params.cable_stiffness
        mass0 = self.dynamics.mass_matrix(np.zeros(n))
        self.limit_stiffness = o.face_stiffness * (0.5 * self.design.width) ** 2
        self.limit_damping = 2 * o.contact_damping_ratio * np.sqrt(
            self.limit_stiffness * np.diag(mass0))
        drum_mass = self.motor.rotor_inertia / self.r ** 2
        self.cable_damping = 2 * o.cable_damping_ratio * math.sqrt(self.cable_stiffness * drum_mass)
        voltage = o.supply_voltage if o.supply_voltage is not None else self.motor.rated_voltage
        self.emf_gain = self.motor.torque_constant / self.motor.winding_resistance
        self.emf_torque = self.emf_gain * voltage                       # N m at w = 0
        self.emf_slope = self.emf_gain * self.motor.back_emf_constant   # N m s/rad
        # z = (q, theta[, object x, y, phi]): the object's DOF extend the implicit system
        self._object_dof = 0 if self.obstacle is None or not self.obstacle.movable \
            else 3 if self.obstacle.rotates else 2
        size = n + 1 + self._object_dof
        self._mass = np.zeros((size, size))
        self._mass[n, n] = self.motor.rotor_inertia
        self._object_force = np.zeros(self._object_dof)
        if self._object_dof:
            m, radius = self.obstacle.mass, 0.5 * self.obstacle.diameter
            self._mass[n + 1:, n + 1:] = np.diag([m, m, 0.5 * m * radius ** 2][:self._object_dof])
            self._object_force[:2] = m * self.model.gravity.linear[:2]
        self._base_damping = np.zeros((size, size))
        self._base_damping[:n, :n] = self.dynamics.damping_matrix
        self._base_damping[n, n] = o.motor_viscous
        self._diag = np.diag_indices(n)
        self._base_stiffness = np.zeros((size, size))
        self._base_stiffness[:n, :n] = np.diag(self.dynamics.stiffness)

    # --- state -------------------------------------------------------------------------------
    def reset(self, q: np.ndarray | None = None, qd: np.ndarray | None = None,
              motor_angle: float | None = None, motor_velocity: float = 0.0,
              time: float = 0.0) -> PlantState:
        """Start at rest (by default straight). motor_angle None = cable just taut at q."""
        self.q = np.zeros(self.n) if q is None else np.array(q, dtype=float)
        self.qd = np.zeros(self.n) if qd is None else np.array(qd, dtype=float)
        if self.q.shape != (self.n,) or self.qd.shape != (self.n,):
            raise ValueError(f'q, qd: must have {self.n} entries')
        self.theta = self.cable.displacement(self.q) / self.r if motor_angle is None \
            else float(motor_angle)
        self.omega = float(motor_velocity)
        self.time = float(time)
        if self.obstacle is not None:
            self.obstacle_center = np.array(self.obstacle.center, dtype=float)
        self.object_velocity = np.zeros(self._object_dof)
        self._applied = 0.0
        self._limit_forces = np.zeros(self.n)
        self._obstacle_forces = np.zeros(self.n)
        self._friction_forces = np.zeros(self.n)
        self._bristle = np.zeros(self.n)       # tangential stick-spring displacement (m)
        self._slip = np.zeros(self.n)          # 0 stick, +-1 slipping with that force sign
        self._active_limits = np.zeros(self.n, dtype=bool)
        self._active_side = np.ones(self.n)
        self._active_cable = False
        self.solves = 0          # linear solves so far (diagnostics, benchmark)
        return self.state

    @property
    def state(self) -> PlantState:
        tension, stretch, _ = self._cable_tension(self.q, self.qd, self.theta, self.omega)
        return PlantState(time=self.time, motor_angle=self.theta, motor_velocity=self.omega,
                          motor_torque=self._applied, q=self.q.copy(), qd=self.qd.copy(),
                          tension=tension, cable_stretch=stretch,
                          contact_forces=self._limit_forces.copy(),
                          obstacle_forces=self._obstacle_forces.copy(),
                          obstacle_friction=self._friction_forces.copy(),
                          obstacle_center=None if self.obstacle is None
                          else self.obstacle_center.copy(),
                          obstacle_velocity=self.object_velocity.copy()
                          if self._object_dof else None)

    # --- forces ------------------------------------------------------------------------------
    def _cable_tension(self, q, qd, theta, omega) -> tuple[float, float, bool]:
        length, arms, _ = self.cable.geometry(q)
        stretch = self.r * theta - (self.cable.rest_length - length)
        if stretch <= 0.0:
            return 0.0, stretch, False
        rate = self.r * omega - arms @ qd
        tension = self.cable_stiffness * stretch + self.cable_damping * rate
        return max(tension, 0.0), stretch, tension > 0.0

    def motor_torque_limits(self, omega: float) -> tuple[float, float]:
        """Torque the GM6020 can deliver at speed omega: continuous clamp and EMF envelope."""
        cont = self.motor.continuous_torque
        high = min(cont, self.emf_torque - self.emf_slope * omega)
        low = max(-cont, -self.emf_torque - self.emf_slope * omega)
        return low, high

    def _motor_torque(self, command: float, omega: float, branch_omega: float
                      ) -> tuple[float, float]:
        """Applied torque at omega and its d/domega, on the torque-speed branch (command,
        continuous clamp or EMF line) that holds at branch_omega: piecewise linear."""
        low, high = self.motor_torque_limits(branch_omega)
        cont = self.motor.continuous_torque
        if command >= high:
            return (self.emf_torque - self.emf_slope * omega, -self.emf_slope) \
                if high < cont else (cont, 0.0)
        if command <= low:
            return (-self.emf_torque - self.emf_slope * omega, -self.emf_slope) \
                if low > -cont else (-cont, 0.0)
        return command, 0.0

    # --- integration -------------------------------------------------------------------------
    def step(self, dt: float, motor_torque: float) -> PlantState:
        """Advance dt seconds with a constant commanded motor torque (N m)."""
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f'dt: must be a finite number > 0 s, got {dt!r}')
        if not math.isfinite(motor_torque):
            raise ValueError(f'motor_torque: must be finite (N m), got {motor_torque!r}')
        substeps = max(1, math.ceil(dt / self.options.max_substep - 1e-9))
        h = dt / substeps
        for k in range(substeps):
            self._substep(h, float(motor_torque))
            if not (math.isfinite(self.theta + self.omega) and np.isfinite(self.qd).all()
                    and np.isfinite(self.q).all()):
                raise PlantError(
                    f'plant step at t = {self.time:.6f} s (dt {dt:g} s, substep {k + 1} of '
                    f'{substeps}): the state became non-finite; the step is too large for '
                    f'these options (e.g. rotor inertia {self.motor.rotor_inertia:g} kg*m^2, '
                    f'cable stiffness {self.cable_stiffness:g} N/m); reset the plant')
        self.time += dt
        return self.state

    def _substep(self, h: float, command: float) -> None:
        n, q, qd = self.n, self.q, self.qd
        mass = self._mass
        mass[:n, :n] = self.dynamics.mass_matrix(q)
        velocity = np.concatenate([qd, [self.omega], self.object_velocity])
        force = np.empty(velocity.size)
        force[n + 1:] = self._object_force
        force[:n] = -pin.nonLinearEffects(self.model, self.data, q, qd) \
            - self.dynamics.stiffness * q - self.dynamics.damping_matrix @ qd
        stiffness = self._base_stiffness.copy()
        base_damping = self._base_damping.copy()
        elements = self._elements(q, qd, stiffness, base_damping)
        shaft, shaft_slope = self._shaft_friction(self.omega)
        base_damping[n, n] += shaft_slope
        branch_omega = self.omega
        for _ in range(3):   # the torque-speed branch must hold at the end of the step
            torque, slope = self._motor_torque(command, self.omega, branch_omega)
            force[n] = torque - self.options.motor_viscous * self.omega - shaft
            damping = base_damping.copy()
            damping[n, n] -= slope
            system = mass + h * damping + h * h * stiffness
            rhs = mass @ velocity + h * force + h * (damping @ velocity)
            new_velocity = self._solve_unilateral(system, rhs, elements, h)
            omega = float(new_velocity[n])
            if self._motor_torque(command, omega, omega)[1] == slope:
                break
            branch_omega = omega
        self._applied = torque + slope * (omega - self.omega)   # torque at the new speed
        self.qd = new_velocity[:n]
        self.omega = omega
        if self._object_dof:
            self.object_velocity = new_velocity[n + 1:]
            self.obstacle_center = self.obstacle_center + h * self.object_velocity[:2]
        self.q = q + h * self.qd
        self.theta += h * self.omega

    def _shaft_friction(self, omega: float) -> tuple[float, float]:
        """Dry friction torque of the shaft, tau_c tanh(w / w_e), and its d/dw (N m s/rad);
        w_e = friction_velocity / r, the drum speed of the cable regularisation."""
        coulomb = self.options.motor_coulomb
        if coulomb == 0.0:
            return 0.0, 0.0
        w_e = self.options.friction_velocity / self.r
        u = math.tanh(omega / w_e)
        return coulomb * u, coulomb * (1.0 - u * u) / w_e

    def _elements(self, q, qd, stiffness, damping) -> _Elements:
        """The penalty elements at the start of the step (penetration p0 > 0 = touching);
        adds the cable's geometric stiffness and its friction's damping to the matrices."""
        over, under = q - self.upper, self.lower - q
        side = np.where(over > under, 1.0, -1.0)   # the nearer stop of each joint
        length, arms, slopes = self.cable.geometry(q)
        stretch = self.r * self.theta - (self.cable.rest_length - length)
        tension = 0.0
        if stretch > 0.0:
            # the moment arm grows with q: geometric stiffness -T dG_c/dq (destabilising)
            tension = max(self.cable_stiffness * stretch + self.cable_damping
                          * (self.r * self.omega - arms @ qd), 0.0)
        jac = np.concatenate([-arms, [self.r], np.zeros(self._object_dof)])
        force_jac = jac
        if self.cable.friction == 0.0:
            # the moment arm grows with q: geometric stiffness -T dG_c/dq (destabilising)
            stiffness[self._diag] -= tension * slopes
        else:
            force_jac = self._capstan(q, qd, arms, slopes, tension, jac, stiffness, damping)
        obstacle = None
        if self.obstacle is not None:
            obstacle = _obstacle_rows(self.design, self.obstacle_center,
                                      0.5 * self.obstacle.diameter, q, self.options,
                                      self._object_dof)
        return _Elements(limit_p0=np.maximum(over, under), limit_side=side,
                         cable_p0=stretch, cable_jac=jac, cable_force=force_jac,
                         obstacle=obstacle)

    def _capstan(self, q, qd, arms, slopes, tension, jac, stiffness, damping) -> np.ndarray:
        """Cable friction in the holes: the joints get G_c f T, f = exp(-s mu Theta(q)) with
        s = tanh(G_c.qd / v_e) (Coulomb, regularised); linearised into the implicit step:
        stiffness -T d(G_c f)/dq, damping -T G_c df/ds ds/dqd."""
        n, v_e = self.n, self.options.friction_velocity
        slide = math.tanh(float(arms @ qd) / v_e)
        f, df_dq, df_ds = self.cable.tension_factors(q, slide)
        force_jac = jac.copy()
        force_jac[:n] = -arms * f
        if tension > 0.0:
            stiffness[self._diag] -= tension * slopes * f
            stiffness[:n, :n] -= tension * arms[:, None] * df_dq
            damping[:n, :n] -= tension * np.outer(arms * df_ds * (1.0 - slide * slide) / v_e,
                                                  arms)
        return force_jac

    def _solve_unilateral(self, system, rhs, el: _Elements, h: float) -> np.ndarray:
        """Implicit Euler with the active set decided at the end of the step.

        A penalty element pushes with lambda = k (p0 + h J v+) + c J v+ when that is
        positive; the active set is iterated until it is consistent with v+ (the step is a
        piecewise-linear system), so contacts that open or close inside the step get the
        right impulse instead of chattering between steps.
        """
        n, o = self.n, self.options
        k_l, c_l = self.limit_stiffness, self.limit_damping
        k_c, c_c = self.cable_stiffness, self.cable_damping
        # warm start: last step's active set (a contact is mostly still closed)
        on_l = (el.limit_p0 > 0.0) | (self._active_limits & (el.limit_side == self._active_side))
        on_c = el.cable_p0 > 0.0 or self._active_cable
        on_o = el.obstacle.p0 > 0.0 if el.obstacle is not None else None
        slip = self._slip.copy()
        # An object contact can cycle inside a step: flipped back and forth, the active set
        # never settles (every pass spent, the last guess kept). Each cycle is settled at
        # one end: a contact that began to slip in this step and then wants to stick (its
        # point moves back under the capped force, though its spring could not hold it) is
        # on the cone's edge and keeps slipping, at mu N; one that closed and opened (or
        # opened and closed) and then changes again stays open.
        escaped = np.zeros(slip.shape, dtype=bool)
        changes = np.zeros(slip.shape, dtype=int)
        for _ in range(self.max_active_set_iterations):
            self.solves += 1
            lhs, right = system.copy(), rhs.copy()
            idx = np.flatnonzero(on_l)
            lhs[idx, idx] += h * (h * k_l[idx] + c_l[idx])
            right[idx] -= h * k_l[idx] * el.limit_p0[idx] * el.limit_side[idx]
            if on_c:
                lhs += (h * (h * k_c + c_c)) * np.outer(el.cable_force, el.cable_jac)
                right -= (h * k_c * el.cable_p0) * el.cable_force
            if on_o is not None and on_o.any():
                _add_rows(lhs, right, el.obstacle, on_o, h)
                _add_friction(lhs, right, el.obstacle, on_o, slip, self._bristle,
                              o.obstacle_friction, h)
            velocity = _solve(lhs, right)
            rate_l = el.limit_side * velocity[:n]
            force_l = k_l * (el.limit_p0 + h * rate_l) + c_l * rate_l
            rate_c = el.cable_jac @ velocity
            force_c = k_c * (el.cable_p0 + h * rate_c) + c_c * rate_c
            new_l, new_c = force_l > 0.0, bool(force_c > 0.0)
            new_o, force_o, new_slip = on_o, None, slip
            if on_o is not None:
                rate_o = el.obstacle.jac @ velocity
                force_o = el.obstacle.k * (el.obstacle.p0 + h * rate_o) + el.obstacle.c * rate_o
                changes += (force_o > 0.0) != on_o
                new_o = (force_o > 0.0) & (changes < 3)
                friction, bristle, new_slip = _friction_update(
                    el.obstacle, velocity, self._bristle, slip, force_o,
                    o.obstacle_friction, h, escaped)
                new_slip = np.where(new_o, new_slip, 0.0)
                escaped |= (slip == 0.0) & (new_slip != 0.0)
            same = new_c == on_c and np.array_equal(new_l, on_l) \
                and (on_o is None or (np.array_equal(new_o, on_o)
                                      and np.array_equal(new_slip, slip)))
            on_l, on_c, on_o, slip = new_l, new_c, new_o, new_slip
            if same:
                break
        self._limit_forces = -el.limit_side * np.where(on_l, force_l, 0.0)
        self._active_limits, self._active_side, self._active_cable = on_l, el.limit_side, on_c
        if force_o is not None:
            self._obstacle_forces = np.where(on_o, force_o, 0.0)
            self._friction_forces = np.where(on_o, friction, 0.0)
            self._bristle = np.where(on_o, bristle, 0.0)
            self._slip = slip
        return velocity

    # --- diagnostics -------------------------------------------------------------------------
    def energy(self) -> float:
        """Mechanical energy incl. motor rotor, cable spring and contact springs (J)."""
        dyn, q = self.dynamics, self.q
        total = dyn.energy(q, self.qd) + 0.5 * self.motor.rotor_inertia * self.omega ** 2
        stretch = self.r * self.theta - self.cable.displacement(q)
        total += 0.5 * self.cable_stiffness * max(stretch, 0.0) ** 2
        over = np.maximum(q - self.upper, 0.0) + np.maximum(self.lower - q, 0.0)
        if self._object_dof:
            v = self.object_velocity
            total += 0.5 * v @ self._mass[self.n + 1:, self.n + 1:] @ v \
                - self._object_force[:2] @ self.obstacle_center
        return float(total + 0.5 * np.dot(self.limit_stiffness * over, over))


@functools.lru_cache(maxsize=8)
def _local_edges(params: DesignParams) -> tuple[np.ndarray, ...]:
    """Each segment outline in its own frame as complex numbers x + iy: (5, N, V) of the
    vertices a, edges e = b - a, conj(e), 1/|e|^2 and unit outward edge normals (one array:
    one index per step); the outline's reach from its origin (broad phase); and the (N, N)
    mask k <= j of the joints that move segment j. Constant: the narrow phase brings the
    circle into each segment's frame instead of placing every outline in the base frame."""
    design = derive(params)
    vertices = np.array([outline(design, i) for i in range(design.n)]) @ np.array([1.0, 1j])
    edges = np.roll(vertices, -1, axis=1) - vertices
    table = np.stack([vertices, edges, edges.conj(), 1.0 / np.abs(edges) ** 2,
                      -1j * edges / np.abs(edges)])
    return table, np.abs(vertices).max(axis=1), np.tril(np.ones((design.n, design.n)))


def _segment_frames(design: Design, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Origin and orientation e^(i angle) of every segment frame, complex (N,)
    (kinematics.segment_frames in the complex plane: a rotation is a product)."""
    turn = np.exp(1j * np.cumsum(q))
    origins = np.zeros(design.n, dtype=complex)
    np.cumsum(design.length[:-1] * turn[:-1], out=origins[1:])
    return origins, turn


def _xy(z: np.ndarray) -> np.ndarray:
    """Complex (M,) as (M, 2) real x, y."""
    return np.ascontiguousarray(z).view(np.float64).reshape(-1, 2)


def _circle_contacts(table: np.ndarray, segments: np.ndarray, origins: np.ndarray,
                     turn: np.ndarray, center: complex, radius: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth (> 0 = overlapping), unit normal (from the segment's closest boundary point
    towards the circle's center, base frame) and that point, complex, for the listed
    segments (their origins and orientations; ``table``: _local_edges' first). With complex
    points a.b = Re(conj(a) b) and a x b = Im(conj(a) b)."""
    vertices, edges, conj, inverse, outward = table[:, segments]
    local = (center - origins) * turn.conj()
    to_center = local[:, None] - vertices                             # (M, V)
    product = conj * to_center                                        # e.(c - a), e x (c - a)
    along = np.minimum(np.maximum(product.real * inverse.real, 0.0), 1.0)
    offset = to_center - along * edges                                # closest point -> center
    dist = np.abs(offset)
    inside = (product.imag > 0.0).all(axis=1)
    rows = np.arange(segments.size)
    k = dist.argmin(axis=1)
    d, offset = dist[rows, k], offset[rows, k]
    normal = np.where(inside, outward[rows, k], offset / np.maximum(d, 1e-15))
    return radius - np.where(inside, -d, d), normal * turn, origins + (local - offset) * turn


def segment_contacts(design: Design, obstacle: Cylinder, q: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Penetration depth (m, > 0 = overlapping), unit normal n (towards the cylinder's
    center from the segment's closest boundary point; the segment is pushed along -n) and
    contact point of the cylinder against every segment outline."""
    origins, turn = _segment_frames(design, np.asarray(q, dtype=float))
    depth, normal, point = _circle_contacts(_local_edges(design.params)[0],
                                            np.arange(design.n), origins, turn,
                                            complex(*obstacle.center), 0.5 * obstacle.diameter)
    return depth, _xy(normal), _xy(point)


def _obstacle_rows(design: Design, center: np.ndarray, radius: float, q: np.ndarray,
                   options: PlantOptions, object_dof: int = 0, margin: float = 5e-3) -> _Rows:
    """Penalty rows of the obstacle (a circle of this radius at center); the narrow phase
    only for segments within reach.

    A point p on segment j moves with d p / d q_k = e_z x (p - o_k) for k <= j, so the rows
    are J_jk = (p_j - o_k) x n_j and, tangentially, T_jk = n_j . (p_j - o_k).
    With object_dof = 2 or 3 the rows also get the object's columns (x, y[, phi]): moving the
    center along n opens the contact (-n); the object's surface point c - r n moves
    tangentially with t.v_c - r omega (t = n turned +90 deg), so the relative slip rate
    gets -t and +r. The same rows transposed push the object equally and oppositely.
    """
    n = design.n
    jac = np.zeros((n, n + 1 + object_dof))
    tjac = np.zeros_like(jac)
    table, reach, moves = _local_edges(design.params)
    origins, turn = _segment_frames(design, q)
    center = complex(center[0], center[1])
    depth = radius + reach - np.abs(origins - center)
    near = np.flatnonzero(depth > -margin)
    if near.size:
        depth[near], normal, point = _circle_contacts(
            table, near, origins[near], turn[near], center, radius)
        arms = (point[:, None] - origins).conj() * normal[:, None] * moves[near]   # (M, N)
        jac[near, :n], tjac[near, :n] = arms.imag, arms.real
        if object_dof:
            # tangent = normal turned +90 deg: one sign convention for the bristle scalar
            jac[near, n + 1], jac[near, n + 2] = -normal.real, -normal.imag
            tjac[near, n + 1], tjac[near, n + 2] = normal.imag, -normal.real
            if object_dof == 3:
                tjac[near, n + 3] = radius
    return _Rows(depth, jac, options.obstacle_stiffness, options.obstacle_damping, tjac)


def _solve(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """LAPACK gesv without numpy's per-call checks (a third of the step time otherwise)."""
    _, _, x, info = _gesv(lhs, rhs, overwrite_a=True, overwrite_b=False)
    if info != 0:
        raise np.linalg.LinAlgError(f'plant step: singular implicit system (info {info})')
    return x


def _add_rows(lhs: np.ndarray, right: np.ndarray, rows: _Rows, on: np.ndarray,
              h: float) -> None:
    """Add the active penalty rows to the implicit system."""
    jac = rows.jac[on]
    lhs += (h * (h * rows.k + rows.c)) * (jac.T @ jac)
    right -= (h * rows.k) * (rows.p0[on] @ jac)


def _add_friction(lhs: np.ndarray, right: np.ndarray, rows: _Rows, on: np.ndarray,
                  slip: np.ndarray, bristle: np.ndarray, mu: float, h: float) -> None:
    """Friction of the active rows: a stick spring on the tangential displacement
    (k_t = k, c_t = c, bristle = its value at the step start), or, slipping, the Coulomb
    force sign * mu * N with N the normal row's force at the end of the step (implicit)."""
    if mu <= 0.0:
        return
    stick, sliding = on & (slip == 0.0), on & (slip != 0.0)
    gain = h * (h * rows.k + rows.c)
    if stick.any():
        jt = rows.tjac[stick]
        lhs += gain * (jt.T @ jt)
        right -= (h * rows.k) * (bristle[stick] @ jt)
    if sliding.any():
        scale = mu * slip[sliding]
        jt = rows.tjac[sliding] * scale[:, None]
        lhs += gain * (jt.T @ rows.jac[sliding])
        right -= (h * rows.k) * (rows.p0[sliding] @ jt)


def _friction_update(rows: _Rows, velocity: np.ndarray, bristle: np.ndarray,
                     slip: np.ndarray, normal: np.ndarray, mu: float, h: float,
                     keep_slipping: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangential force, bristle displacement and stick/slip state at the end of the step.

    A sticking contact whose spring force exceeds mu N starts to slip (with that sign); a
    slipping one sticks again once its point stops moving in the slip direction, unless
    ``keep_slipping`` (it began to slip in this step: on the cone's edge).
    """
    if mu <= 0.0:
        zero = np.zeros_like(bristle)
        return zero, zero, zero
    rate = rows.tjac @ velocity
    stuck = bristle + h * rate
    trial = rows.k * stuck + rows.c * rate
    cap = mu * np.maximum(normal, 0.0)
    new_slip = np.where(slip == 0.0, np.where(np.abs(trial) > cap, np.sign(trial), 0.0),
                        np.where((slip * rate > 0.0) | keep_slipping, slip, 0.0))
    force = np.where(new_slip == 0.0, trial, new_slip * cap)
    # slipping: the anchor follows, the spring stays at the cap
    new_bristle = np.where(new_slip == 0.0, stuck, new_slip * cap / rows.k)
    return force, new_bristle, new_slip
