"""The identification excitation on the simulated plant, in one process (no ROS, no CAN).

The plant takes its design and options from a "truth" (a perturbed printed gripper) while
whoever analyses the record keeps the nominal model. The feedback is quantised like the
GM6020 (sim.closed_loop) with one period of command delay, the guard checks every sample.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from logspiral_ros.control.excitation import (Excitation, ExcitationGuard, GuardLimits,
                                              guard_limits)
from logspiral_ros.model.cable import max_displacement
from logspiral_ros.model.design import Design
from logspiral_ros.sim.closed_loop import COUNTS, CURRENT, RPM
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
