"""A :class:`~logspiral_ros.sim.plant.GripperPlant` stepped in a child process.

One Python process has one GIL: a plant stepping in the driver's process (0.1-0.4 ms of
CPU per 1 ms step, holding the GIL) delays the driver's CAN thread and the controller's
update that runs in it. Here the emulator's thread sends ``(dt, torque)`` down a pipe and
waits for the new state with the GIL released, so the plant's CPU time is spent in another
process (on the other core). Same interface as the plant for the emulator and the sim
topics: ``step``, ``state``, ``design``, ``obstacle``.
"""
from __future__ import annotations

import multiprocessing
import signal

from logspiral_ros.model.design import Design
from logspiral_ros.sim.plant import Cylinder, GripperPlant, PlantState


def _serve(conn, design: Design, obstacle: Cylinder | None, pitch: float,
           options: dict) -> None:
    # Ctrl-C reaches the whole process group: the parent ends this one by closing the pipe
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        plant = GripperPlant(design, obstacle=obstacle, pitch=pitch, **options)
    except Exception as err:  # noqa: BLE001 - handed to the parent, which raises it
        conn.send(err)
        return
    conn.send(plant.state)
    while True:
        try:
            dt, torque = conn.recv()
        except (EOFError, OSError):
            return
        try:
            conn.send(plant.step(dt, torque))
        except Exception as err:  # noqa: BLE001 - PlantError and the like, raised there
            conn.send(err)
            return


class PlantProcess:
    """``step(dt, motor_torque) -> PlantState``, computed by a GripperPlant in a child."""

    def __init__(self, design: Design, obstacle: Cylinder | None = None, pitch: float = 0.0,
                 **options: float) -> None:
        context = multiprocessing.get_context('spawn')   # no fork of a threaded process
        self._conn, child = context.Pipe()
        self._proc = context.Process(target=_serve, args=(child, design, obstacle, pitch,
                                                          options), daemon=True)
        self._proc.start()
        child.close()
        self.design, self.obstacle, self.pitch = design, obstacle, pitch
        self.state: PlantState = self._reply()

    def _reply(self) -> PlantState:
        try:
            reply = self._conn.recv()
        except EOFError:
            raise RuntimeError('the plant process ended') from None
        if isinstance(reply, Exception):
            self.close()
            raise reply
        return reply

    def step(self, dt: float, motor_torque: float) -> PlantState:
        self._conn.send((dt, motor_torque))
        self.state = self._reply()
        return self.state

    def close(self) -> None:
        self._conn.close()
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
