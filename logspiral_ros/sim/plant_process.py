"""A :class:`~logspiral_ros.sim.plant.GripperPlant` stepped in a child process.

One Python process has one GIL: a plant stepping in the driver's process (0.1-0.4 ms of
CPU per 1 ms step, holding the GIL) delays the driver's CAN thread and the controller's
update that runs in it (the driver's in-process rig, ``interface: sim``). Here the
emulator's thread sends ``(dt, torque)`` down a pipe and reads the new state when the next
step is due (``start_step`` / ``finish_step``): the plant's CPU time is spent in another
process (on the other core) while the emulator waits for its tick, not in series with it.
It also has the plant's interface for the emulator and the sim topics: ``step``,
``state``, ``design``, ``obstacle``. The child is ``python -m
logspiral_ros.sim.plant_process`` (:mod:`~logspiral_ros.sim.child_process`).
"""
from __future__ import annotations

import gc
import pickle

from logspiral_ros.hardware.realtime import fifo
from logspiral_ros.model.design import Design
from logspiral_ros.sim.child_process import Child, child_main
from logspiral_ros.sim.plant import Cylinder, GripperPlant, PlantState


def serve(inp, out) -> None:
    """The child: build the plant from the first message, then answer every step."""
    try:
        design, obstacle, pitch, options, priority = pickle.load(inp)
        fifo(priority)             # best effort: the parent's emulator says if it may
        plant = GripperPlant(design, obstacle=obstacle, pitch=pitch, **options)
        gc.freeze()                # no full collection over the model in a 1 ms step
        reply = plant.state
    except Exception as err:  # noqa: BLE001 - handed to the parent, which raises it
        plant, reply = None, err
    while True:
        pickle.dump(reply, out)
        out.flush()
        if plant is None:
            return
        try:
            dt, torque = pickle.load(inp)
        except EOFError:
            return
        try:
            reply = plant.step(dt, torque)
        except Exception as err:  # noqa: BLE001 - PlantError and the like, raised there
            plant, reply = None, err


class PlantProcess:
    """``step(dt, motor_torque) -> PlantState``, computed by a GripperPlant in a child."""

    def __init__(self, design: Design, obstacle: Cylinder | None = None, pitch: float = 0.0,
                 priority: int = 0, **options: float) -> None:
        """``priority``: SCHED_FIFO of the child (0: normal), as the emulator's thread."""
        self._child = Child('logspiral_ros.sim.plant_process', 'plant')
        self.design, self.obstacle, self.pitch = design, obstacle, pitch
        self.state: PlantState = self._child.call((design, obstacle, pitch, options, priority))

    def step(self, dt: float, motor_torque: float) -> PlantState:
        self.start_step(dt, motor_torque)
        return self.finish_step()

    def start_step(self, dt: float, motor_torque: float) -> None:
        """The child computes the step while the caller does something else."""
        self._child.send((dt, motor_torque))

    def finish_step(self) -> PlantState:
        """The state after the step started last (waits for it)."""
        self.state = self._child.reply()
        return self.state

    def close(self) -> None:
        self._child.close()


if __name__ == '__main__':
    child_main(serve)
