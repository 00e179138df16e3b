"""The controller's read -> update -> write around one :class:`Supervisor`, without ROS.

What runs on each motor sample (in the driver's CAN receive thread on the fast path, in a
subscription callback over topics) and on the watchdog's tick; the decided torque goes to
``write`` (the driver's command on the fast path, a ``motor/command`` message over topics).
Log events and the newest telemetry sample wait here for the node's timers, so nothing on
the sample's path publishes. One lock around the supervisor: the sample's thread and the
node's callbacks share it. The clocks are injected (``LoopStats``' rows: receive time and
latency on ``clock``, the sample's age on ``wall``, the feedback stamps' clock).
"""
from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from logspiral_ros.control.grasp_loop import CONTACT, FREE_SPACE, LoopSample
from logspiral_ros.control.homing import HomingResult
from logspiral_ros.control.smc import Gains
from logspiral_ros.control.supervisor import Decision, DriverStatus, Event, Supervisor


# s: half the GM6020's 1 ms feedback period, the loop's latency budget
LATE_S = 5e-4


class LoopStats:
    """The last ``size`` control steps: when each sample arrived (the rate is per second
    of this clock), period (feedback stamps: the data's own time), feedback age at the
    update (now - stamp), latency from the sample's arrival (on the fast path the frame's
    entry into the receive queue, over topics the message's receipt) to the command
    written. In s.
    And since the start, ``late``: the steps whose latency exceeded ``LATE_S`` (with the
    step count, a run's share over the budget, which no window's percentile gives).

    The rows live in a preallocated array: ``add`` (each step, in the update's thread)
    writes one row, ``summary`` (the diagnostics, in another thread) copies the array and
    computes on the copy. A window kept as Python tuples cost ``summary`` milliseconds in
    one C call converting them (the interpreter's lock held throughout: the update waited
    that long, once a second); their own lock is held for a row or a copy only."""

    def __init__(self, size: int = 4000) -> None:
        self.size = size
        self._rows = np.zeros((size, 4))
        self._added = 0
        self._lock = threading.Lock()
        self.late = 0

    def add(self, received: float, period: float, age: float, latency: float) -> None:
        with self._lock:
            self._rows[self._added % self.size] = (received, period, age, latency)
            self._added += 1
            if latency > LATE_S:
                self.late += 1

    @property
    def rows(self) -> np.ndarray:
        """The window's rows, oldest first (a copy)."""
        with self._lock:
            rows, added = self._rows.copy(), self._added
        if added < self.size:
            return rows[:added]
        return np.roll(rows, -(added % self.size), axis=0)

    def summary(self) -> dict[str, float]:
        """The window's figures (ms, Hz; ``late_updates`` since the start)."""
        out: dict[str, float] = {'late_updates': self.late}
        a = self.rows
        if len(a) < 3:
            return out
        span = a[-1, 0] - a[0, 0]
        out['rate_hz'] = (len(a) - 1) / span if span > 0 else 0.0
        out['period_max_ms'] = 1e3 * float(a[1:, 1].max())
        for i, name in ((1, 'period'), (2, 'feedback_age'), (3, 'latency')):
            p50, p99 = np.percentile(a[1:, i], (50, 99))
            out[f'{name}_p50_ms'], out[f'{name}_p99_ms'] = 1e3 * p50, 1e3 * p99
        return out


class LoopRunner:
    """``sup`` stepped on samples, ticked by a watchdog; its torques to ``write(torque)``,
    which returns the driver's refusal (a 'rejected' event) or None. ``driver_state``: the
    driver's status where it is at hand (the fast path: polled by each watchdog tick);
    over topics the node hands on ``motor/state`` instead.

    The node reads and commands the supervisor only through these methods (each takes the
    lock), so the same calls can reach a runner in another process
    (:class:`~logspiral_ros.ros.loop_process.RemoteLoop`)."""

    def __init__(self, sup: Supervisor, write: Callable[[float], str | None],
                 clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time,
                 driver_state: Callable[[], DriverStatus] | None = None) -> None:
        self.sup = sup
        self.write = write
        self.driver_state = driver_state
        self.clock, self.wall = clock, wall
        self.lock = threading.Lock()
        self.stats = LoopStats()
        self.events: collections.deque[Event] = collections.deque(maxlen=1000)
        self._telemetry: tuple[float, LoopSample] | None = None   # (feedback stamp, sample)
        self._driver: DriverStatus | None = None

    def sample(self, stamp: float, received: float, angle: float, velocity: float,
               effort: float, arrival: float | None = None) -> None:
        """One motor sample (stamp: the frame's time; received: when this side got it, the
        supervision's clock; arrival: when the frame entered the receive queue, where the
        latency starts, default ``received``; all on ``clock``): a step and its command
        written, or a skip or hold as the supervisor decides."""
        with self.lock:
            decision = self.sup.sample(stamp, received, angle, velocity, effort)
            self._apply(decision)
            if decision.sample is not None:
                self._telemetry = (stamp, decision.sample)
        if decision.action == 'step' and math.isfinite(decision.gap):
            start = received if arrival is None else arrival
            self.stats.add(received, decision.gap, self.wall() - stamp, self.clock() - start)

    def feed(self, sample: Any, motor: str, received: float, arrival: float) -> None:
        """:meth:`sample` with ``motor``'s row of a driver's ``JointSample`` (the fast path:
        the driver's CAN thread)."""
        i = sample.names.index(motor)
        self.sample(sample.stamp, received, sample.position[i], sample.velocity[i],
                    sample.effort[i], arrival)

    def watchdog(self, driver: DriverStatus | None = None) -> tuple[Event, ...]:
        """The periodic tick (every few ms; now: ``clock`` once the lock is held, so no
        sample is newer), with the driver's status when this side polls it (a changed one
        is handed on; without it, ``driver_state``'s, if given, polled before the lock is
        taken: it takes the driver's); the events since the last call."""
        if driver is None and self.driver_state is not None:
            driver = self.driver_state()
        with self.lock:
            if driver is not None and driver != self._driver:
                self._driver = driver
                self.events.extend(self.sup.driver_state(driver))
            self._apply(self.sup.tick(self.clock()))
            events = tuple(self.events)
            self.events.clear()
        return events

    # supervisor methods that command it and return events
    COMMANDS = ('command_closure', 'command_diameter', 'open', 'start_homing', 'zero_set',
                'driver_state')

    def command(self, name: str, *args: Any) -> tuple[Event, ...]:
        """The supervisor's method ``name`` of :data:`COMMANDS` (a command, a driver state),
        locked; its events (queued for the node's timers too)."""
        if name not in self.COMMANDS:
            raise ValueError(f'{name!r}: not a supervisor command; allowed: '
                             + ', '.join(self.COMMANDS))
        with self.lock:
            events = getattr(self.sup, name)(*args)
            self.events.extend(events)
        return events

    def status(self, changed_only: bool = False) -> dict | None:
        """``grasp/status``'s content (the supervisor's status and the estimate's kind); with
        ``changed_only`` None unless it changed since the last call."""
        with self.lock:
            if changed_only and not self.sup.status_changed:
                return None
            self.sup.status_changed = False
            return dict(self.sup.status(),
                        estimate=CONTACT if self.sup.loop.in_contact else FREE_SPACE)

    def report(self) -> tuple[dict[str, Any], str | None]:
        """The loop's diagnostics values (:meth:`LoopStats.summary`, the supervisor's counts,
        ``running``) and its reason (None while commanding). The summary runs outside the
        lock: a sample need not wait for it."""
        with self.lock:
            values = dict(**self.sup.counts, running=self.sup.mode is not None,
                          repeated_samples=self.sup.counts['repeated'])
            reason = self.sup.reason
        return dict(self.stats.summary(), **values), reason

    def counts(self) -> dict[str, int]:
        with self.lock:
            return dict(self.sup.counts)

    def mode(self) -> str | None:
        return self.sup.mode

    def homing_result(self) -> HomingResult | None:
        return self.sup.homing_result

    def set_params(self, gains: Gains, feedback_timeout: float) -> None:
        """Gains and the feedback timeout changed at run time."""
        with self.lock:
            self.sup.set_feedback_timeout(feedback_timeout)
            self.sup.loop.smc.set_gains(gains)

    def take_telemetry(self) -> tuple[float, LoopSample] | None:
        """The newest (feedback stamp, loop sample) since the last call, if any."""
        with self.lock:
            newest, self._telemetry = self._telemetry, None
        return newest

    def _apply(self, decision: Decision) -> None:
        if decision.torque is not None:
            reason = self.write(decision.torque)
            if reason is not None:
                self.events.append(Event('rejected', f'the driver refused the command: '
                                                     f'{reason}', True))
        self.events.extend(decision.events)
