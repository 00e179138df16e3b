"""Real-time scheduling for the threads that close the loop.

ros2_control's controller_manager runs its read -> update -> write thread under SCHED_FIFO
at ``thread_priority`` 50 when the user may (an ``rtprio`` limit), else at normal priority
with a warning; the driver's CAN receive thread (the fast path) does the same here, by
default where it runs in the driver's loop process (a real motor, the rig of a sim_rig
process); with the rig in the driver's own process normal scheduling (its world would
wait behind it; the README has what each setting measured). On a
busy 2-core machine a normal-priority loop waits behind whatever else runs (tens of ms);
a FIFO thread runs as soon as its frame arrives, and it blocks in ``recv`` between frames,
so it cannot starve the machine (by default the kernel also keeps 5 % for others:
``sched_rt_runtime_us``; a kernel set to 1000000 keeps none).
"""
from __future__ import annotations

import ctypes
import os

PRIORITY_RANGE = (0, 99)      # 0: normal scheduling (SCHED_OTHER)
DEFAULT_PRIORITY = 50         # controller_manager's thread_priority default
# A thread woken by a CAN frame or its tick waits for the GIL until the running thread
# yields it: every 5 ms by default, far beyond a 1 ms period. Every process with a 1 kHz
# thread sets this (sys.setswitchinterval).
SWITCH_INTERVAL_S = 2e-4


def fifo(priority: int, name: str = 'thread_priority') -> str | None:
    """Put the calling thread under SCHED_FIFO at ``priority`` (0: leave it as it is).
    None when done (or 0), else one line saying why not and how to allow it (``name``:
    the parameter that asked for it)."""
    if priority <= 0:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        return (f'{name} {priority}: SCHED_FIFO not allowed ({err.strerror}), '
                'running at normal priority; allow it with an rtprio limit (e.g. '
                '"@realtime - rtprio 99" in /etc/security/limits.conf and the user in group '
                f'realtime) or set {name} 0')
    return None


def scheduling(priority: int, error: str | None) -> str:
    """How a thread asked to run at ``priority`` runs, for diagnostics: ``SCHED_FIFO 50``,
    ``normal`` (asked for 0) or ``normal (SCHED_FIFO 50 refused)``."""
    if priority <= 0:
        return 'normal'
    return f'normal (SCHED_FIFO {priority} refused)' if error else f'SCHED_FIFO {priority}'


PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30     # linux/prctl.h


def exact_timers() -> int | None:
    """Let the calling thread's timed waits end on time: Linux lets a normal-priority
    thread oversleep each by its timer slack (50 us by default; a SCHED_FIFO thread has
    none, and recent kernels report 0 for it) to batch wake-ups; a thread that keeps a 1 ms
    grid by sleeping (the emulated motors) wants 1 ns (0 would mean the default). The
    thread's slack after the call (ns), None where prctl is not available (not Linux) or
    refused."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int] + [ctypes.c_ulong] * 4
    prctl.restype = ctypes.c_int
    if prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
        return None
    slack = prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return slack if slack >= 0 else None
