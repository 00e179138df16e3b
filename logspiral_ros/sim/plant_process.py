"""A :class:`~logspiral_ros.sim.plant.GripperPlant` stepped in a child process.

One Python process has one GIL: a plant stepping in the driver's process (0.1-0.4 ms of
CPU per 1 ms step, holding the GIL) delays the driver's CAN thread and the controller's
update that runs in it. Here the emulator's thread sends ``(dt, torque)`` down a pipe and
reads the new state when the next step is due (``start_step`` / ``finish_step``): the plant's
CPU time is spent in another process (on the other core) while the emulator waits for its
tick, not in series with it. It also has the plant's interface for the emulator and the
sim topics: ``step``, ``state``, ``design``, ``obstacle``.

The child is ``python -m logspiral_ros.sim.plant_process`` speaking pickle over its stdin
and stdout (not multiprocessing: its spawn re-runs the parent's main script, which breaks
any user script without a ``__main__`` guard).
"""
from __future__ import annotations

import gc
import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path

from logspiral_ros.hardware.realtime import fifo
from logspiral_ros.model.design import Design
from logspiral_ros.sim.plant import Cylinder, GripperPlant, PlantState

_PACKAGE_PARENT = str(Path(__file__).resolve().parents[2])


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
        path = os.pathsep.join(p for p in (_PACKAGE_PARENT, os.environ.get('PYTHONPATH'))
                               if p)
        self._proc = subprocess.Popen(
            [sys.executable, '-m', 'logspiral_ros.sim.plant_process'],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            env=dict(os.environ, PYTHONPATH=path),
            # its own session: a terminal's Ctrl-C is the parent's to handle; the child
            # ends when the parent closes the pipe (or dies: end of file)
            start_new_session=True)
        self.design, self.obstacle, self.pitch = design, obstacle, pitch
        self._send((design, obstacle, pitch, options, priority))
        self.state: PlantState = self._reply()

    def _send(self, message) -> None:
        pickle.dump(message, self._proc.stdin)
        self._proc.stdin.flush()

    def _reply(self) -> PlantState:
        try:
            reply = pickle.load(self._proc.stdout)
        except EOFError:
            self._proc.wait()
            raise RuntimeError('the plant process ended') from None
        if isinstance(reply, Exception):
            self.close()
            raise reply
        return reply

    def step(self, dt: float, motor_torque: float) -> PlantState:
        self.start_step(dt, motor_torque)
        return self.finish_step()

    def start_step(self, dt: float, motor_torque: float) -> None:
        """The child computes the step while the caller does something else."""
        self._send((dt, motor_torque))

    def finish_step(self) -> PlantState:
        """The state after the step started last (waits for it)."""
        self.state = self._reply()
        return self.state

    def close(self) -> None:
        if self._proc.stdin and not self._proc.stdin.closed:
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()


if __name__ == '__main__':
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent ends it by closing the pipe
    protocol = sys.stdout.buffer
    sys.stdout = sys.stderr          # nothing else may write into the protocol stream
    serve(sys.stdin.buffer, protocol)
