"""The grasp control loop on the simulated plant in one process, without ROS or CAN.

What the step-response and grasp benchmarks and the in-process tests share: the paper's
gains (GraspLoop defaults), feedback quantised like the GM6020 (8192 counts per turn, 1 rpm,
torque current 3 A / 16384) and one period of command delay (a step's torque drives the
plant's next step).
"""
from __future__ import annotations

import math
from collections.abc import Iterator

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.control.grasp_loop import GraspLoop, LoopSample
from logspiral_ros.hardware.gm6020 import CURRENT_FULL_SCALE, CURRENT_FULL_SCALE_A
from logspiral_ros.model.motor import GM6020
from logspiral_ros.sim.plant import Cylinder, GripperPlant, PlantState

COUNTS = 8192 / (2 * math.pi)     # per rad
RPM = 60 / (2 * math.pi)          # per rad/s
CURRENT = CURRENT_FULL_SCALE / (CURRENT_FULL_SCALE_A * GM6020.torque_constant)   # per N*m


def _run(loop: GraspLoop, plant: GripperPlant, steps: int,
         h: float) -> Iterator[tuple[float, LoopSample, PlantState]]:
    state, torque = plant.state, 0.0
    for k in range(steps):
        loop.feedback(round(state.motor_angle * COUNTS) / COUNTS,
                      round(state.motor_velocity * RPM) / RPM,
                      round(state.motor_torque * CURRENT) / CURRENT)
        sample = loop.step(k * h, h)
        state = plant.step(h, torque)
        torque = sample.torque
        yield k * h, sample, state


def step_response(path: CurlPath, closure: float, seconds: float | None = None,
                  h: float = 1e-3) -> tuple[float, Iterator[tuple[float, LoopSample, PlantState]]]:
    """A closure step from straight: the reference's end time and the run's
    (t, loop sample, plant state) per period, for ``seconds`` (default: end + 1.5 s)."""
    plant = GripperPlant(path.design)
    loop = GraspLoop(path)
    loop.feedback(plant.state.motor_angle, plant.state.motor_velocity)
    loop.start(0.0)
    loop.command_closure(0.0, closure)
    end = loop.reference.segment.end_time
    return end, _run(loop, plant, int((seconds or end + 1.5) / h), h)


def grasp(path: CurlPath, obstacle: Cylinder | None, seconds: float = 4.0, closure: float = 1.0,
          wait: float = 0.0, pitch: float = 0.0, h: float = 1e-3
          ) -> tuple[GraspLoop, Iterator[tuple[float, LoopSample, PlantState]]]:
    """Hold straight for ``wait`` s, then close on the object (None: free space; one closure
    command, contact detection on); the mount pitched by ``pitch`` rad. The loop (contact state, hold
    tension) and the run per period."""
    plant = GripperPlant(path.design, obstacle=obstacle, pitch=pitch)
    loop = GraspLoop(path)
    loop.feedback(plant.state.motor_angle, plant.state.motor_velocity, 0.0)
    loop.start(0.0)

    def run() -> Iterator[tuple[float, LoopSample, PlantState]]:
        for t, sample, state in _run(loop, plant, round(seconds / h), h):
            if abs(t - wait) < 0.5 * h:
                loop.command_closure(t, closure)
            yield t, sample, state
    return loop, run()
