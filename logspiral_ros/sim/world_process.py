"""The simulated world served in a child process without ROS: ``sim_rig``'s rig.

The rig node's ROS side publishes the world's ground truth, and rclpy's ``publish`` keeps
the GIL while DDS delivers: on a loaded machine a publish blocked 60 ms and more, and an
emulator thread in the same process waited for the GIL all that time, sending no frames
(the driver's ``feedback_timeout``, a grasp lost). Here the emulated motors, the plant (in
their thread: nothing else in this process wants the GIL, and no pipe per step) and the
bus socket run in a process of their own; the node asks it for the truth, the grasp
report, the world's clock, and sets its faults, a few times per 10 ms at most.

The child is ``python -m logspiral_ros.sim.world_process``
(:mod:`~logspiral_ros.sim.child_process`): first the :class:`RigConfig` (answered with
None, or the :class:`~logspiral_ros.sim.rig.RigError` that refused it), then one request per message.
"""
from __future__ import annotations

import dataclasses
import gc
import pickle
import threading

from logspiral_ros.hardware.emulator import WorldClock
from logspiral_ros.hardware.realtime import scheduling
from logspiral_ros.sim.child_process import Child, child_main
from logspiral_ros.sim.grasp import GraspReport
from logspiral_ros.sim.plant import PlantState
from logspiral_ros.sim.rig import RigConfig, SimRig

_REQUESTS = {
    'start': lambda rig: (rig.start(), rig.priority_error)[1],
    'truth': SimRig.truth,
    'grasp': SimRig.grasp_report,
    'clock': SimRig.world_clock,
    'fault': SimRig.set_fault,
}


def _answer(out, reply) -> None:
    pickle.dump(reply, out)
    out.flush()


def serve(inp, out) -> None:
    """The child: build the rig from the first message, answer requests until ``stop`` or
    the end of the file (the parent is gone); the rig stopped either way."""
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
            if name == 'stop':
                break
            _answer(out, _REQUESTS[name](rig, *args))
    finally:
        rig.stop()
    _answer(out, None)                # stopped: the driver's last frames consumed


class WorldProcess:
    """:class:`SimRig`'s interface (what the rig node uses) for the rig served in a child
    process. RigError (a bad object, plant option or channel) before anything starts."""

    driver_bus = None                 # drivers connect to the served socket

    def __init__(self, config: RigConfig) -> None:
        self.config = config
        self.design = config.design if config.load == 'gripper' else None
        self.priority_error: str | None = None
        self._lock = threading.Lock()   # one request at a time from the node's threads
        self._child = Child('logspiral_ros.sim.world_process', 'simulated world')
        self._child.call(config)

    def _call(self, *request):
        with self._lock:
            return self._child.call(request)

    def start(self) -> None:
        self.priority_error = self._call('start')

    def stop(self) -> None:
        """The world consumes the frames sent so far (the driver's zeros last), stops, and
        its process ends."""
        try:
            self._call('stop')
        except (RuntimeError, OSError):     # already gone
            pass
        self._child.close()

    def truth(self) -> tuple[PlantState, float] | None:
        return self._call('truth')

    def grasp_report(self) -> GraspReport | None:
        return self._call('grasp')

    def world_clock(self) -> WorldClock:
        return self._call('clock')

    def motors_scheduling(self) -> str:
        return scheduling(self.config.thread_priority, self.priority_error)

    def set_fault(self, key: str, value) -> None:
        self._call('fault', key, value)


if __name__ == '__main__':
    child_main(serve)
