"""Model-based (dynamic) joint estimator: the plant itself, run on the motor's measurements.

The quasi-static estimator (``control.curl_path.JointEstimator``) maps the motor angle to
an equilibrium; while the gripper moves the chain lags and rings behind it, so its error
during a curl is dynamic. This estimator integrates the same equations as the simulated
gripper (``sim.plant.GripperPlant``: Pinocchio chain, hinge stiffness and modal damping, the
cable's stretch between the drum and the chain's cable path, capstan and shaft friction,
joint stops) driven by the measured motor torque, and pulls the model's drum onto the
measured angle and velocity with a PD correction (a Luenberger-type observer):

    tau_model = tau_measured + K (theta_measured - theta) + D (omega_measured - omega)

K = J w_o^2, D = 2 zeta_o J w_o on the rotor inertia J: the correction alone would make the
drum follow the measurement with bandwidth w_o. With the gripper's identified parameters the
feed-forward torque does the work and the correction is small, so the chain's lag and
ringing are the truth's; with wrong parameters the drum still tracks the measured angle,
and the shape is off by what the parameters are off. The correction is explicit per
1 ms substep (w_o h well below 2). Between two samples further apart than a substep the
reference angle and velocity follow the cubic Hermite curve through both samples' angles and
velocities (a node starved of CPU passes samples tens of ms apart during a curl: a straight
line between the angles would lead the drum off the curve the motor took), the torque held.

The estimate starts (and restarts after a gap in the samples, a jump of the angle or a
non-finite state) from the quasi-static estimate at rest.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicHermiteSpline

from logspiral_ros.control.curl_path import JointEstimator
from logspiral_ros.model.design import Design
from logspiral_ros.sim.plant import GripperPlant, PlantError

OBSERVER_BANDWIDTH = 30.0    # Hz: w_o / 2 pi of the drum's correction (bench_identify)
OBSERVER_DAMPING = 0.7       # zeta_o of the correction
MAX_GAP = 0.1                # s between samples beyond which the estimate restarts
MAX_MISMATCH = 0.5           # rad of drum angle beyond which the estimate restarts


class DynamicEstimator:
    """``update(time, angle, velocity, torque) -> q``: the joints of the observed plant."""

    def __init__(self, design: Design, plant_options: dict | None = None,
                 bandwidth: float = OBSERVER_BANDWIDTH,
                 damping: float = OBSERVER_DAMPING) -> None:
        """plant_options: GripperPlant keywords (the identified motor friction)."""
        if not (math.isfinite(bandwidth) and bandwidth > 0.0):
            raise ValueError(f'bandwidth: must be > 0 Hz, got {bandwidth!r}')
        self.design = design
        self.plant = GripperPlant(design, **(plant_options or {}))
        w = 2.0 * math.pi * bandwidth
        inertia = self.plant.motor.rotor_inertia
        self.gain, self.damping = inertia * w * w, 2.0 * damping * inertia * w
        self.substep = self.plant.options.max_substep
        self.quasi_static = JointEstimator(design)
        self._last: tuple[float, float, float] | None = None   # time, angle, velocity
        self.restarts = 0
        self.restart_reason = ''

    def restart(self, time: float, motor_angle: float, motor_velocity: float,
                reason: str = 'first sample') -> np.ndarray:
        """At rest in the quasi-static pose of the measured angle."""
        self.restart_reason = reason
        q = self.quasi_static.estimate(motor_angle, motor_velocity)
        self.plant.reset(q=q, motor_angle=motor_angle, time=time)
        self._last = (time, motor_angle, motor_velocity)
        self.restarts += 1
        return self.plant.q.copy()

    def update(self, time: float, motor_angle: float, motor_velocity: float,
               motor_torque: float) -> np.ndarray:
        """Advance to the sample at ``time`` (s): the torque (N m) is what the motor applied
        since the last sample; angle (rad, zero at taut-straight) and velocity (rad/s) are
        measured at ``time``. Returns the joint angles (rad)."""
        values = (time, motor_angle, motor_velocity, motor_torque)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f'sample: time, angle, velocity and torque must be finite, '
                             f'got {values!r}')
        last = self._last
        if last is None:
            return self.restart(time, motor_angle, motor_velocity)
        if not 0.0 <= time - last[0] <= MAX_GAP:
            return self.restart(time, motor_angle, motor_velocity,
                                f'{time - last[0]:+.3f} s since the last sample')
        if time == last[0]:
            return self.plant.q.copy()
        steps = max(1, math.ceil((time - last[0]) / self.substep - 1e-9))
        h = (time - last[0]) / steps
        plant = self.plant
        try:
            for angle, velocity in self._reference(last, time, motor_angle, motor_velocity,
                                                   steps):
                plant.step(h, motor_torque + self.gain * (angle - plant.theta)
                           + self.damping * (velocity - plant.omega))
        except PlantError:
            return self.restart(time, motor_angle, motor_velocity, 'the model diverged')
        if abs(plant.theta - motor_angle) > MAX_MISMATCH:
            return self.restart(time, motor_angle, motor_velocity,
                                f'model drum {plant.theta - motor_angle:+.3f} rad off')
        self._last = (time, motor_angle, motor_velocity)
        return plant.q.copy()

    @staticmethod
    def _reference(last: tuple[float, float, float], time: float, angle: float,
                   velocity: float, steps: int) -> list[tuple[float, float]]:
        """(angle, velocity) at the start of each substep (the correction is explicit)."""
        if steps == 1:
            return [last[1:]]
        curve = CubicHermiteSpline([last[0], time], [last[1], angle], [last[2], velocity])
        starts = np.linspace(last[0], time, steps, endpoint=False)
        return list(zip(curve(starts).tolist(), curve(starts, 1).tolist()))
