"""The whole grasp control loop, pure: motor feedback -> path estimate -> SMC -> motor torque.

Feedback is the motor only (angle and velocity of the GM6020, ~1 kHz): the cable
displacement is x = r*theta - T/k_c (drum angle less the cable stretch under the
commanded tension), the tip's path position is p(x) on the quasi-static curl path. A
small observer smooths the quantised velocity (1 rpm = 2.6 mm/s of cable): it predicts
with the model (m_x x'' = T - T_s(x)) and corrects with the measured angle and speed.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.control.contact import ContactDetector, ContactThresholds
from logspiral_ros.control.smc import Gains, IntegralSmc, Output, TensionLimits
from logspiral_ros.control.trajectory import Limits, Reference


@dataclasses.dataclass(frozen=True)
class LoopSample:
    """Everything the paper plots (Figs. 14-16), one control period."""

    time: float
    p_ref: float
    v_ref: float
    p: float
    v: float
    tip_ref: np.ndarray
    tip: np.ndarray
    tip_error: float       # m, signed distance between actual and reference tip (+ = ahead)
    smc: Output
    torque: float          # N*m on the motor shaft


class PathObserver:
    """Alpha-beta observer of (x, xdot) with the model's acceleration as input."""

    def __init__(self, bandwidth: float, velocity_weight: float = 0.1) -> None:
        self.bandwidth = bandwidth            # rad/s
        self.velocity_weight = velocity_weight
        self.x = self.v = 0.0
        self.started = False

    def reset(self, x: float, v: float) -> None:
        self.x, self.v, self.started = x, v, True

    def update(self, h: float, x_meas: float, v_meas: float, accel: float) -> tuple[float, float]:
        if not self.started:
            self.reset(x_meas, v_meas)
            return self.x, self.v
        lam = math.exp(-self.bandwidth * h)
        alpha, beta = 1.0 - lam * lam, (1.0 - lam) ** 2
        x_pred = self.x + h * self.v + 0.5 * h * h * accel
        v_pred = self.v + h * accel
        innovation = x_meas - x_pred
        self.x = x_pred + alpha * innovation
        self.v = v_pred + beta / h * innovation
        self.v += self.velocity_weight * (v_meas - self.v)
        return self.x, self.v


class GraspLoop:
    """Reference, estimate and control law for the tip on the curl path."""

    def __init__(self, path: CurlPath, gains: Gains = Gains(),
                 tension_limits: TensionLimits = TensionLimits(),
                 trajectory: Limits = Limits(max_velocity=0.3, max_acceleration=2.0,
                                             min_duration=0.5),
                 cable_stiffness: float = 2.0e4, observer_bandwidth: float = 50.0,
                 implicit: bool = True, delay_steps: float = 1.0,
                 contact: ContactThresholds | None = ContactThresholds(),
                 grip_tension: float = 2.0) -> None:
        self.path = path
        self.radius = path.cable.pulley_radius
        self.cable_stiffness = cable_stiffness
        self.smc = IntegralSmc(path.model_terms, gains, tension_limits, implicit, delay_steps)
        self.reference = Reference(trajectory)
        self.observer = PathObserver(observer_bandwidth)
        self.tension = tension_limits.t_min
        self._meas: tuple[float, float] | None = None
        self._measured_tension = math.nan
        self.running = False
        # None: position tracking only. Otherwise contact (from the motor side) switches
        # to holding the tension at contact plus grip_tension, until the next command.
        self.contact = None if contact is None else ContactDetector(contact)
        self.grip_tension = grip_tension
        self.limits = tension_limits
        self.hold_tension = math.nan

    # --- inputs ---------------------------------------------------------------------------
    def feedback(self, motor_angle: float, motor_velocity: float,
                 motor_effort: float = math.nan) -> None:
        """Motor angle (rad), velocity (rad/s) and effort (N*m, from the torque current)."""
        self._meas = (motor_angle, motor_velocity)
        self._measured_tension = motor_effort / self.radius

    @property
    def in_contact(self) -> bool:
        return self.contact is not None and self.contact.in_contact

    def command_p(self, t: float, p_goal: float) -> None:
        """A new goal. After a contact hold, tracking restarts from where the object
        stopped the tip (the reference ran on to the unreachable goal meanwhile)."""
        if self.in_contact:
            self.contact.reset()
            self.reference.hold(t, self.path.p_of_x(self.observer.x))
            self.smc.reset()
            self.smc.frozen = not self.running
        self.reference.command(t, self.path.clip_p(p_goal))

    def command_closure(self, t: float, closure: float) -> None:
        self.command_p(t, self.path.closure_to_p(closure))

    def stop(self) -> None:
        """Stop commanding: freeze the integral; the next ``start`` re-initialises it."""
        self.running = False
        self.smc.frozen = True

    def start(self, t: float) -> None:
        """(Re)start holding the measured position (e = 0, integral 0, s = de/dt)."""
        if self._meas is None:
            raise RuntimeError('start: no motor feedback yet')
        x, v = self._measured_x()
        self.observer.reset(x, v)
        self.reference.hold(t, self.path.p_of_x(x))
        self.smc.reset()
        self.smc.frozen = False
        self.running = True

    # --- one period -----------------------------------------------------------------------
    def _measured_x(self) -> tuple[float, float]:
        # Stretch from the model's tension at the estimate, not the command: the command
        # jumps with the switching term, and feeding it back here closes an algebraic loop
        # of gain ~K/k_c (unstable once the loop gain approaches the cable stiffness).
        angle, velocity = self._meas
        stretch = self.path.tension_of_p(self.path.p_of_x(self.observer.x)) / self.cable_stiffness
        return self.radius * angle - stretch, self.radius * velocity

    def estimate(self, h: float) -> tuple[float, float]:
        """(p, pdot) from the latest feedback through the observer."""
        x_meas, v_meas = self._measured_x()
        terms = self.path.model_terms(self.path.p_of_x(self.observer.x))
        accel = (self.tension - terms.tension) / terms.mass
        x, v = self.observer.update(h, x_meas, v_meas, accel)
        return self.path.p_of_x(x), self.path.dp_dx(x) * v if x > 0.0 else v

    def hold(self, tension: float) -> None:
        """Hold ``tension`` (N) on an object as if contact had just been detected (latched
        until the next command): a hold re-acquired after a fault or a controller restart."""
        if self.contact is None:
            raise RuntimeError('hold: contact detection is off (contact.enabled false)')
        self.contact.in_contact = True
        self.hold_tension = self.limits.clamp(tension)
        self.tension = self.hold_tension      # re-applied at once: it was just there
        self.smc.frozen = True

    def _holding(self, t: float, h: float, p: float, p_ref: float) -> bool:
        if self.contact is None:
            return False
        if self.contact.in_contact:
            return True                     # latched: needs no tension reading
        if not math.isfinite(self._measured_tension):
            return False
        was = self.contact.in_contact
        now = self.contact.update(h, self._measured_tension, self.path.tension_of_p(p),
                                  p - p_ref, not self.reference.done(t))
        if now and not was:
            self.smc.frozen = True          # anti-windup: no integral while pressing
            # the tension the cable really carries (motor current), plus the grip
            self.hold_tension = min(self._measured_tension + self.grip_tension,
                                    self.limits.t_max)
        return now

    def _hold_output(self, p: float, v: float, p_ref: float, v_ref: float) -> Output:
        # Ramp to the holding tension (about 40 ms per N) rather than jump on the object.
        tension = self.tension + max(min(self.hold_tension - self.tension, 0.025), -0.025)
        return Output(tension, tension, tension, p - p_ref, v - v_ref, 0.0, 0.0, False)

    def step(self, t: float, h: float) -> LoopSample:
        p, v = self.estimate(h)
        p_ref, v_ref, a_ref = self.reference.sample(t)
        if self._holding(t, h, p, p_ref):
            out = self._hold_output(p, v, p_ref, v_ref)
        else:
            out = self.smc.update(h, p_ref, v_ref, a_ref, p, v)
        self.tension = out.tension
        tip_ref, tip = self.path.tip_of_p(p_ref), self.path.tip_of_p(p)
        distance = float(np.linalg.norm(tip - tip_ref))
        return LoopSample(t, p_ref, v_ref, p, v, tip_ref, tip,
                          math.copysign(distance, p - p_ref), out, out.tension * self.radius)
