"""The grasp control loop on the simulated plant in one process, without ROS or CAN.

What the step-response and grasp benchmarks and the in-process tests share: the paper's
gains (GraspLoop defaults), the node's supervision (:class:`Supervisor`, fed the plant
time as stamp and receive time), feedback quantised like the GM6020 (8192 counts per
turn, 1 rpm, torque current 3 A / 16384) and one period of command delay (a step's
torque drives the plant's next step). No command (the supervisor holds) = zero torque,
as the driver's command timeout gives. ``feedback_delay``: the samples reach the loop that
many periods late, stamped when they were taken (a queue between motor and loop).
"""
from __future__ import annotations

import collections
import itertools
import math
from collections.abc import Iterator

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.control.grasp_loop import GraspLoop, LoopSample
from logspiral_ros.control.supervisor import Supervisor, SupervisorConfig
from logspiral_ros.hardware.gm6020 import CURRENT_FULL_SCALE, CURRENT_FULL_SCALE_A
from logspiral_ros.model.motor import GM6020
from logspiral_ros.sim.plant import GripperPlant, PlantState

COUNTS = 8192 / (2 * math.pi)     # per rad
RPM = 60 / (2 * math.pi)          # per rad/s
CURRENT = CURRENT_FULL_SCALE / (CURRENT_FULL_SCALE_A * GM6020.torque_constant)   # per N*m

Row = tuple[float, LoopSample | None, PlantState]


def measure(state: PlantState, offset: float = 0.0) -> tuple[float, float, float]:
    """(angle, velocity, effort) as the GM6020 reports them; ``offset`` (rad) is added to
    the angle (a wrong zero, a lost turn)."""
    return (round((state.motor_angle + offset) * COUNTS) / COUNTS,
            round(state.motor_velocity * RPM) / RPM,
            round(state.motor_torque * CURRENT) / CURRENT)


def supervised(loop: GraspLoop, h: float, **config) -> Supervisor:
    return Supervisor(loop, SupervisorConfig(control_rate=1.0 / h, **config))


def run(sup: Supervisor, plant: GripperPlant, steps: int, h: float,
        feedback_delay: int = 0) -> Iterator[Row]:
    """(t, the loop's sample at t or None, the plant's state at t) per period: the state
    and the reference of one row belong to the same instant (the state after the step
    is the next row's)."""
    torque, queue, state = 0.0, collections.deque(), plant.state
    for k in range(steps):
        t = k * h
        queue.append((t, measure(state)))
        decision = None
        if len(queue) > feedback_delay:
            stamp, sample = queue.popleft()
            decision = sup.sample(stamp, t, *sample)
        after = plant.step(sup.period, torque)
        torque = decision.torque if decision is not None and decision.torque is not None \
            else 0.0
        yield t, None if decision is None else decision.sample, state
        state = after


def step_response(path: CurlPath, closure: float, seconds: float | None = None,
                  h: float = 1e-3, feedback_delay: int = 0) -> tuple[float, Iterator[Row]]:
    """A closure step from straight: the reference's end time and the run's
    (t, loop sample, plant state) per period, for ``seconds`` (default: end + 1.5 s)."""
    plant = GripperPlant(path.design)
    loop = GraspLoop(path)
    sup = supervised(loop, h)
    sup.command_closure(closure)
    rows = itertools.dropwhile(lambda row: row[1] is None,   # the delay's first periods
                               run(sup, plant, 2 ** 62, h, feedback_delay))
    t0, sample, state = next(rows)      # the first sample starts the loop and the reference
    end = loop.reference.segment.end_time
    rest = ((t - t0, sample, state) for t, sample, state in rows)
    steps = int((seconds or end + 1.5) / h) - 1
    return end, itertools.chain([(0.0, sample, state)], itertools.islice(rest, steps))


def grasp(path: CurlPath, plant: GripperPlant, seconds: float = 4.0, closure: float = 1.0,
          wait: float = 0.0, h: float = 1e-3) -> tuple[GraspLoop, Iterator[Row]]:
    """Hold straight for ``wait`` s, then close on the plant's object, if any (one closure
    command, contact detection on). The loop (contact state, hold tension) and the run per
    period; the caller keeps the plant (its counters)."""
    loop = GraspLoop(path)
    sup = supervised(loop, h)

    def rows() -> Iterator[Row]:
        for t, sample, state in run(sup, plant, round(seconds / h), h):
            if abs(t - wait) < 0.5 * h:
                sup.command_closure(closure)
            yield t, sample, state
    return loop, rows()
