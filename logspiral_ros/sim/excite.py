"""The identification excitation on the simulated plant, in one process (no ROS, no CAN).

The plant takes its design and options from a "truth" (a perturbed printed gripper) while
whoever analyses the record keeps the nominal model. The feedback is quantised like the
GM6020 (sim.closed_loop) with one period of command delay, the guard checks every sample.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from logspiral_ros.control.excitation import (Excitation, ExcitationConfig, ExcitationGuard,
                                              GuardLimits, guard_limits)
from logspiral_ros.model.cable import max_displacement
from logspiral_ros.model.design import Design
from logspiral_ros.sim.closed_loop import COUNTS, CURRENT, RPM
from logspiral_ros.sim.estimator import DynamicEstimator
from logspiral_ros.sim.plant import GripperPlant


@dataclasses.dataclass
class Record:
    """Motor signals at the control rate and the true joints at joint_rate."""

    time: np.ndarray              # s
    angle: np.ndarray             # rad (quantised)
    velocity: np.ndarray          # rad/s (quantised)
    effort: np.ndarray            # N m from the measured current (quantised)
    command: np.ndarray           # N m commanded
    joint_time: np.ndarray        # s
    joints: np.ndarray            # (M, N) rad, the plant's truth
    stop_reason: str | None = None


def run_excitation(design: Design, excitation: Excitation, plant_options: dict | None = None,
                   h: float = 1e-3, joint_rate: float = 100.0,
                   limits: GuardLimits | None = None) -> Record:
    """Run the whole profile on a plant of ``design`` with ``plant_options``; the guard's
    limits default to guard_limits() of the design. A tripped guard ends the record (the
    command that follows is zero)."""
    plant = GripperPlant(design, **(plant_options or {}))
    guard = ExcitationGuard(limits or guard_limits(
        excitation.config, design.params.pulley_radius, max_displacement(design)))
    steps = round(excitation.duration / h)
    every = max(1, round(1.0 / (joint_rate * h)))
    rows, joint_rows, joint_times = np.zeros((steps, 4)), [], []
    state, torque = plant.state, 0.0
    for k in range(steps):
        t = k * h
        angle = round(state.motor_angle * COUNTS) / COUNTS
        velocity = round(state.motor_velocity * RPM) / RPM
        effort = round(state.motor_torque * CURRENT) / CURRENT
        rows[k] = angle, velocity, effort, torque
        if k % every == 0:
            joint_times.append(t)
            joint_rows.append(state.q.copy())
        reason = guard.check(t, t, angle, velocity)
        if reason:
            rows[k, 3] = 0.0           # the stop: zero from here on
            rows = rows[:k + 1]
            break
        state = plant.step(h, torque)
        torque = excitation.torque(t)
    return Record(time=np.arange(rows.shape[0]) * h, angle=rows[:, 0], velocity=rows[:, 1],
                  effort=rows[:, 2], command=rows[:, 3], joint_time=np.array(joint_times),
                  joints=np.array(joint_rows), stop_reason=guard.reason)


class HeldOutCurl:
    """A run the identification never saw: straight, a 1 s curl (a smooth tension rise),
    1.5 s at rest, a 1 s partial release, 1 s at rest. Same interface as Excitation."""

    config = ExcitationConfig()
    phases = ((0.5, 'straight'), (1.5, 'curl'), (3.0, 'rest'), (4.0, 'release'),
              (5.0, 'rest after release'))

    def __init__(self, pulley_radius: float, hold: float = 0.3, curled: float = 6.0,
                 released: float = 2.5) -> None:
        self.radius, self.hold, self.curled, self.released = pulley_radius, hold, curled, \
            released
        self.duration = self.phases[-1][0]

    def phase(self, t: float) -> str:
        return next((name for end, name in self.phases if t < end), 'after')

    def tension(self, t: float) -> float:
        def smooth(u: float) -> float:
            return 0.5 - 0.5 * math.cos(math.pi * min(max(u, 0.0), 1.0))
        if t < 3.0:
            return self.hold + (self.curled - self.hold) * smooth(t - 0.5)
        return self.curled + (self.released - self.curled) * smooth(t - 3.0)

    def torque(self, t: float) -> float:
        return self.radius * self.tension(t) if t < self.duration else 0.0


def tip_errors(record: Record, profile: HeldOutCurl, truth: Design, estimator,
               damped: bool = False) -> dict:
    """Tip-estimate error (m) of a motor-only estimator against the plant's true tip,
    max and RMS per phase of the held-out run (at the record's joint samples). estimator:
    a quasi-static JointEstimator (damped: with the step dt) or a DynamicEstimator (fed
    every sample's angle, velocity and torque)."""
    from logspiral_ros.model.kinematics import batch_tip
    h = float(np.median(np.diff(record.time)))
    every = round(np.median(np.diff(record.joint_time)) / h)
    true_tips = batch_tip(truth, record.joints)
    errors, phases = [], []
    for k in range(record.time.size):
        if isinstance(estimator, DynamicEstimator):
            q = estimator.update(float(record.time[k]), float(record.angle[k]),
                                 float(record.velocity[k]), float(record.effort[k]))
        else:
            q = estimator.estimate(float(record.angle[k]), float(record.velocity[k]),
                                   h if damped else None)
        if k % every == 0 and k // every < true_tips.shape[0]:
            tip = batch_tip(estimator.design, q[None, :])[0]
            errors.append(float(np.linalg.norm(tip - true_tips[k // every])))
            phases.append(profile.phase(float(record.time[k])))
    errors, phases = np.array(errors), np.array(phases)
    return {name: {'max_m': float(errors[phases == name].max()),
                   'rms_m': float(np.sqrt(np.mean(errors[phases == name] ** 2)))}
            for _, name in profile.phases}
