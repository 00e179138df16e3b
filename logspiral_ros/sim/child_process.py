"""A Python child process spoken to in pickles over its stdin and stdout.

The simulator's children (the plant, the whole simulated world) run ``python -m MODULE``
(not multiprocessing: its spawn re-runs the parent's main script, which breaks any user
script without a ``__main__`` guard). Each message is one pickle; the child answers every
message it is sent with one; an exception it answers with is raised in the parent, a child
that ended is :class:`ChildGone`.
"""
from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any, BinaryIO, Callable

from logspiral_ros.hardware.realtime import SWITCH_INTERVAL_S

_PACKAGE_PARENT = str(Path(__file__).resolve().parents[2])


class ChildGone(RuntimeError):
    """The child process ended (or its pipe was closed here)."""


class Child:
    """``python -m module`` with the package importable; ``what`` names it in errors."""

    def __init__(self, module: str, what: str) -> None:
        path = os.pathsep.join(p for p in (_PACKAGE_PARENT, os.environ.get('PYTHONPATH'))
                               if p)
        self.what = what
        self.proc = subprocess.Popen(
            [sys.executable, '-m', module], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            env=dict(os.environ, PYTHONPATH=path),
            # its own session: a terminal's Ctrl-C is the parent's to handle; the child
            # ends when the parent closes the pipe (or dies: end of file)
            start_new_session=True)

    def _gone(self) -> ChildGone:
        try:      # not poll(): it answers None while another thread waits for the child
            code = self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            code = None
        return ChildGone(f'the {self.what} process ended' +
                         (f' (exit code {code})' if code is not None else ''))

    def send(self, message: Any) -> None:
        try:
            pickle.dump(message, self.proc.stdin)
            self.proc.stdin.flush()
        except (BrokenPipeError, ValueError):   # ValueError: closed here already
            raise self._gone() from None

    def reply(self) -> Any:
        """The child's next answer; an exception it answered with is raised here (and the
        child closed); ChildGone if it ended."""
        try:
            reply = pickle.load(self.proc.stdout)
        except (EOFError, ValueError, pickle.UnpicklingError):
            self.proc.wait()
            raise self._gone() from None
        if isinstance(reply, Exception):
            self.close()
            raise reply
        return reply

    def call(self, message: Any) -> Any:
        self.send(message)
        return self.reply()

    def close(self, timeout: float = 2.0) -> None:
        """Close its stdin (it ends at the end of file), wait ``timeout`` s, else kill it."""
        if self.proc.stdin and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:         # it is gone already
                pass
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()


def child_main(serve: Callable[[BinaryIO, BinaryIO], None]) -> None:
    """The child's ``__main__``: ``serve(requests, replies)`` on its stdin and stdout."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent ends it by closing the pipe
    sys.setswitchinterval(SWITCH_INTERVAL_S)       # the emulator's 1 kHz thread, if any
    protocol = sys.stdout.buffer
    sys.stdout = sys.stderr          # nothing else may write into the protocol stream
    serve(sys.stdin.buffer, protocol)
