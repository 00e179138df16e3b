"""The whole grasp control loop, pure: motor feedback -> path estimate -> SMC -> motor torque.

Feedback is the motor only (angle and velocity of the GM6020, ~1 kHz): the cable
displacement is x = r*theta - T/k_c (drum angle less the cable stretch under the
commanded tension), the tip's path position is p(x) on the quasi-static curl path. A
small observer smooths the quantised velocity (1 rpm = 2.6 mm/s of cable): it predicts
with the model (m_x x'' = T - T_s(x)) plus an estimated unmodelled force, and corrects
with the measured angle and speed.

What the estimates mean: p, the tip and pdot are the free-space quasi-static pose of the
measured cable displacement. Free of contact that is the gripper's pose (to the body's own
dynamics). Pressing on an object it is not: the object stops part of the body, so the
same cable displacement gives another shape. Each sample says which case it is in
(``LoopSample.estimate``: ``FREE_SPACE``, or ``CONTACT`` once the loop has detected the
contact and holds a tension; until the next command).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.optimize import brentq

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.control.contact import ContactDetector, ContactThresholds
from logspiral_ros.control.smc import Gains, IntegralSmc, Output, TensionLimits
from logspiral_ros.control.trajectory import Limits, Reference


FREE_SPACE = 'free_space'   # the estimate is the gripper's pose (no contact detected)
CONTACT = 'contact'         # holding against an object: the free-space pose of the cable


@dataclasses.dataclass(frozen=True)
class LoopSample:
    """Everything the paper plots (Figs. 14-16), one control period. The tip positions are
    computed when first read (at the telemetry's rate, not in every period's update)."""

    time: float
    p_ref: float
    v_ref: float
    p: float
    v: float
    smc: Output
    torque: float          # N*m on the motor shaft
    estimate: str = FREE_SPACE   # what p, v and tip mean (FREE_SPACE or CONTACT)
    path: CurlPath = dataclasses.field(kw_only=True, repr=False, compare=False)

    @functools.cached_property
    def tip_ref(self) -> np.ndarray:
        """m, the reference tip position in the base frame (x, y)."""
        return self.path.tip_of_p(self.p_ref)

    @functools.cached_property
    def tip(self) -> np.ndarray:
        """m, the tip position at the estimate p."""
        return self.path.tip_of_p(self.p)

    @functools.cached_property
    def tip_error(self) -> float:
        """m, signed distance between actual and reference tip (+ = ahead)."""
        return math.copysign(float(np.linalg.norm(self.tip - self.tip_ref)),
                             self.p - self.p_ref)


class PathObserver:
    """Observer of the cable's (x, xdot) and, with ``disturbance``, an unmodelled
    acceleration b.

    Model per period h: x'' = a + b, with a = (T - T_s(x)) / m_x the free-space model's
    acceleration (input) and b constant (an extended state) or absent. b takes up what
    the model leaves out: the object's reaction in contact, friction, the lumped mass.
    Without it a constant model error a_e biases the velocity by ~7 h a_e (where the
    corrections settle: see the README), e.g. 0.23 m/s of cable for the ~10 N an object
    takes at 1 kHz; with it the only rest state is b = -a_e, v = 0.

    Corrections: the position innovation with the gains of the critically damped
    alpha-beta(-gamma) filter (the two or three error poles at exp(-bandwidth h) for
    position measurements alone), then the measured velocity with ``velocity_weight``
    into v and ``disturbance_weight`` / h into b (the velocity blend alone would leave
    the b mode nearly undamped, a pole at 0.994 per step at 1 kHz).
    """

    def __init__(self, bandwidth: float, velocity_weight: float = 0.1,
                 disturbance: bool = True, disturbance_weight: float = 0.01) -> None:
        self.bandwidth = bandwidth            # rad/s
        self.velocity_weight = velocity_weight
        self.disturbance = disturbance
        self.disturbance_weight = disturbance_weight if disturbance else 0.0
        self.x = self.v = self.b = 0.0        # m, m/s, m/s^2
        self.started = False

    def reset(self, x: float, v: float) -> None:
        self.x, self.v, self.b, self.started = x, v, 0.0, True

    def gains(self, h: float) -> tuple[float, float, float]:
        """Position-innovation gains (x, v, b) for a step h (dimensionless, 1/s, 1/s^2)."""
        lam = math.exp(-self.bandwidth * h)
        keep = 1.0 - self.velocity_weight     # the velocity blend acts after the correction
        if not self.disturbance:
            return 1.0 - lam * lam, keep * (1.0 - lam) ** 2 / h, 0.0
        return (1.0 - lam ** 3, keep * 1.5 * (1.0 - lam) ** 2 * (1.0 + lam) / h,
                (1.0 - lam) ** 3 / (h * h))

    def update(self, h: float, x_meas: float, v_meas: float, accel: float) -> tuple[float, float]:
        if not self.started:
            self.reset(x_meas, v_meas)
            return self.x, self.v
        a = accel + self.b
        x_pred = self.x + h * self.v + 0.5 * h * h * a
        v_pred = self.v + h * a
        r_x, r_v = x_meas - x_pred, v_meas - v_pred
        k_x, k_v, k_b = self.gains(h)
        self.x = x_pred + k_x * r_x
        self.v = v_pred + k_v * r_x + self.velocity_weight * r_v
        self.b += k_b * r_x + self.disturbance_weight / h * r_v
        return self.x, self.v


# The loop's defaults (the controller node's parameter table refers to these).
DEFAULT_TRAJECTORY = Limits(max_velocity=0.3, max_acceleration=2.0, min_duration=0.5)
# Tip speed limit towards straight (opening, any goal nearer straight than the reference).
# Letting out, the cable can only hold the body back: it springs open on its joints, which
# land one by one on their straight stops; at the closing's speed those landings shake the
# body off the shape its cable length gives, which no motor-side estimate can see (README,
# "What the motor-only estimates mean").
DEFAULT_OPENING_VELOCITY = 0.2      # m/s
DEFAULT_OBSERVER_BANDWIDTH = 50.0   # rad/s
DEFAULT_GRIP_TENSION = 2.0          # N above the tension at contact


def taut_straight(path: CurlPath, t_min: float) -> float:
    """The straightest path position the cable holds at ``t_min`` (N): the first p whose
    quasi-static tension reaches it (0 for t_min <= 0, p_max if even full curl needs less)."""
    if t_min <= 0.0:
        return 0.0
    ps = np.linspace(0.0, path.p_max, 2001)
    above = np.flatnonzero(np.array([path.tension_of_p(p) for p in ps]) >= t_min)
    if not above.size:
        return path.p_max
    k = above[0]
    if k == 0:
        return 0.0
    return float(brentq(lambda p: path.tension_of_p(p) - t_min, ps[k - 1], ps[k]))


class GraspLoop:
    """Reference, estimate and control law for the tip on the curl path."""

    def __init__(self, path: CurlPath, gains: Gains = Gains(),
                 tension_limits: TensionLimits = TensionLimits(),
                 trajectory: Limits = DEFAULT_TRAJECTORY,
                 observer_bandwidth: float = DEFAULT_OBSERVER_BANDWIDTH,
                 implicit: bool = True, delay_steps: float = 1.0,
                 contact: ContactThresholds | None = ContactThresholds(),
                 grip_tension: float = DEFAULT_GRIP_TENSION,
                 opening_velocity: float = DEFAULT_OPENING_VELOCITY) -> None:
        self.path = path
        self.radius = path.cable.pulley_radius
        self.cable_stiffness = path.design.params.cable_stiffness
        self.smc = IntegralSmc(path.model_terms, gains, tension_limits, implicit, delay_steps)
        self.reference = Reference(trajectory)
        self.opening_velocity = opening_velocity
        # Two observers of the same measurements. ``observer`` feeds the control law and
        # the contact detector: without the disturbance state, as the gains and the grasp
        # behaviour were tuned (the model-error bias it carries while pressing on an object
        # softens the law; fed the unbiased velocity, the law flings 60 mm objects off,
        # measured). ``estimator`` (with it) is the published estimate: p, v, tip.
        self.observer = PathObserver(observer_bandwidth, disturbance=False)
        self.estimator = PathObserver(observer_bandwidth)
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
        # Goals start here: below it the cable cannot stay taut (T_min) and hold the pose,
        # so the law would sit on T_min, open loop, and the drum rock on the soft straight body.
        self.p_taut = taut_straight(path, tension_limits.t_min)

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
        """A new goal, from the reference's current state. After a contact hold that is
        where the object stopped the tip (the reference went back there, see _holding)."""
        if self.in_contact:
            # The reference already holds where the object stopped the tip (_holding):
            # the new segment starts there, without a jump.
            self.contact.reset()
            self.smc.reset()
            self.smc.frozen = not self.running
        goal = max(self.path.clip_p(p_goal), self.p_taut)
        self.reference.command(t, goal, self._limits_towards(t, goal))

    def _limits_towards(self, t: float, goal: float) -> Limits:
        """The trajectory limits, with the speed capped at ``opening_velocity`` towards
        straight; never below the reference's own speed (no quintic from there would fit)."""
        p, v, _ = self.reference.sample(t)
        limits = self.reference.limits
        if goal >= p:
            return limits
        speed = min(limits.max_velocity, max(self.opening_velocity, abs(v)))
        return dataclasses.replace(limits, max_velocity=speed)

    def command_closure(self, t: float, closure: float) -> None:
        self.command_p(t, self.path.closure_to_p(closure))

    def stop(self) -> None:
        """Stop commanding: freeze the integral; the next ``start`` re-initialises it."""
        self.running = False
        self.smc.frozen = True

    def start(self, t: float) -> None:
        """(Re)start holding the measured position (e = 0, integral 0, s = de/dt), or,
        below ``p_taut``, from there to it along the trajectory: a hold straighter than that
        sits on T_min, open loop, and the slack body rocks for seconds (at start-up, the
        cable not yet taut, before any command)."""
        if self._meas is None:
            raise RuntimeError('start: no motor feedback yet')
        x, v = self._measured_x()
        self.observer.reset(x, v)
        self.estimator.reset(x, v)
        p = self.path.p_of_x(x)
        self.reference.hold(t, p)
        if p < self.p_taut:
            self.reference.command(t, self.p_taut)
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

    def estimate(self, h: float) -> tuple[float, float, float, float]:
        """(p, pdot) of the control law's observer and of the published estimate, from
        the latest feedback."""
        x_meas, v_meas = self._measured_x()
        terms = self.path.model_terms(self.path.p_of_x(self.observer.x))
        accel = (self.tension - terms.tension) / terms.mass
        control = self.observer.update(h, x_meas, v_meas, accel)
        published = self.estimator.update(h, x_meas, v_meas, accel)
        return (*self._on_path(*control), *self._on_path(*published))

    def _on_path(self, x: float, v: float) -> tuple[float, float]:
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
        now = self.contact.update(h, self._measured_tension, self.path.tension_of_p(p),
                                  p - p_ref, not self.reference.done(t))
        if now:
            self.smc.frozen = True          # anti-windup: no integral while pressing
            # the tension the cable really carries (motor current), plus the grip
            self.hold_tension = min(self._measured_tension + self.grip_tension,
                                    self.limits.t_max)
            # The ramp to it starts at least from that tension: after a host stall the
            # law's first updates can fall to T_min while the motor still holds its old
            # torque, and a ramp from there let the object go (bench_stalls).
            self.tension = self.limits.clamp(max(self.tension, self._measured_tension))
            # The reference ran on to the unreachable goal: bring it back to where the
            # tip stopped, within the trajectory limits (no jump at the next command).
            self.reference.command(t, p)
        return now

    def _hold_output(self, p: float, v: float, p_ref: float, v_ref: float) -> Output:
        # Ramp to the holding tension (about 40 ms per N) rather than jump on the object.
        tension = self.tension + max(min(self.hold_tension - self.tension, 0.025), -0.025)
        return Output(tension, tension, tension, p - p_ref, v - v_ref, 0.0, 0.0, False)

    def step(self, t: float, h: float) -> LoopSample:
        p_c, v_c, p, v = self.estimate(h)
        holding = self._holding(t, h, p_c, self.reference.sample(t)[0])
        p_ref, v_ref, a_ref = self.reference.sample(t)
        if holding:
            out = self._hold_output(p_c, v_c, p_ref, v_ref)
        else:
            out = self.smc.update(h, p_ref, v_ref, a_ref, p_c, v_c)
        self.tension = out.tension
        return LoopSample(t, p_ref, v_ref, p, v, out, out.tension * self.radius,
                          CONTACT if holding else FREE_SPACE, path=self.path)
