"""The simulated world served in a child process without ROS: ``sim_rig``'s rig.

The rig node's ROS side publishes the world's ground truth, and rclpy's ``publish`` keeps
the GIL while DDS delivers: on a loaded machine a publish blocked 60 ms and more, and an
emulator thread in the same process waited for the GIL all that time, sending no frames
(the driver's ``feedback_timeout``, a grasp lost). Here the emulated motors, the plant (in
their thread: nothing else in this process wants the GIL, and no pipe per step) and the
bus socket run in a process of their own; the node asks it for the truth (at
``sim.joint_states_rate_hz``), the grasp report (10 Hz) and the world's clock (1 Hz), and
sets its faults.

The child is ``python -m logspiral_ros.sim.world_process``
(:mod:`~logspiral_ros.sim.child_process`): first the :class:`RigConfig` (answered with
None, or the exception that refused it, a :class:`~logspiral_ros.sim.rig.RigError` with
its part), then one request per message, each answered. It stops the rig and ends at the
end of its input: the node closed the pipe, or died.
"""
from __future__ import annotations

import dataclasses
import gc
import pickle
import threading
from typing import Any, BinaryIO

from logspiral_ros.hardware.emulator import WorldClock
from logspiral_ros.sim.child_process import Child, child_main
from logspiral_ros.sim.grasp import GraspReport
from logspiral_ros.sim.plant import PlantState
from logspiral_ros.sim.rig import RigConfig, RigFacts, SimRig


def _start(rig: SimRig) -> str | None:
    rig.start()
    return rig.priority_error


_REQUESTS = {'start': _start, 'truth': SimRig.truth, 'grasp': SimRig.grasp_report,
             'clock': SimRig.world_clock, 'fault': SimRig.set_fault}


def _answer(out: BinaryIO, reply: Any) -> None:
    pickle.dump(reply, out)
    out.flush()


def serve(inp: BinaryIO, out: BinaryIO) -> None:
    """The child: build the rig from the first message, answer requests until the end of
    the input (the parent closed the pipe or is gone), then stop the rig (the frames
    sent so far consumed: the driver's zeros last)."""
    config = pickle.load(inp)
    try:
        rig = SimRig(dataclasses.replace(config, plant_process=False, serve=True))
    except Exception as err:  # noqa: BLE001 - RigError and the like, raised in the parent
        _answer(out, err)
        return
    gc.freeze()                       # no full collection over the model in a 1 ms step
    _answer(out, None)
    try:
        while True:
            try:
                name, *args = pickle.load(inp)
            except EOFError:
                return
            try:
                reply = _REQUESTS[name](rig, *args)
            except Exception as err:  # noqa: BLE001 - raised in the parent, which closes us
                reply = err
            _answer(out, reply)
    finally:
        rig.stop()


class WorldProcess(RigFacts):
    """:class:`SimRig`'s interface (what the rig node uses) for the rig served in a child
    process. RigError (a bad object, plant option or channel) before anything starts;
    :class:`~logspiral_ros.sim.child_process.ChildGone` once its process ended."""

    driver_bus = None                 # drivers connect to the served socket

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.priority_error: str | None = None
        # a request and its answer stay together whichever thread asks (the node's
        # executor, its exit)
        self._lock = threading.Lock()
        self._child = Child('logspiral_ros.sim.world_process', 'simulated world')
        self._child.call(config)

    def _call(self, *request: Any) -> Any:
        with self._lock:
            return self._child.call(request)

    def start(self) -> None:
        self.priority_error = self._call('start')

    def stop(self) -> None:
        """Close its pipe: the world stops (the frames sent so far consumed, the driver's
        zeros last) and its process ends; killed if it has not within 5 s (a stopped
        process). Again: nothing."""
        self._child.close(timeout=5.0)

    def truth(self) -> tuple[PlantState, float] | None:
        return self._call('truth')

    def grasp_report(self) -> GraspReport | None:
        return self._call('grasp')

    def world_clock(self) -> WorldClock:
        return self._call('clock')

    def set_fault(self, key: str, value: bool | float) -> None:
        self._call('fault', key, value)


if __name__ == '__main__':
    child_main(serve)
