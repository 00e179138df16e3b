"""The driver's bus, its :class:`Driver` and the fast path's controller loop in a process of
their own, without ROS: the loop process.

Why: rclpy keeps the interpreter lock through a publish (its ``Publisher.publish`` calls
``rcl_publish`` without releasing it) and the executor takes it for every callback, so a
read -> update -> write thread in a ROS process waits behind them: about a third of the
updates came later than 0.5 ms after their frame's arrival with the controller in the
nodes' process, against a few percent with the same code in a process without ROS (README,
Benchmarks). Here the CAN receive thread is the only thread of its interpreter that
matters; the driver and controller nodes of the parent relay to it (ros2_control's
controller_manager runs controllers in the hardware's real-time thread the same way).

The child is ``python -m logspiral_ros.ros.loop_process``
(:mod:`~logspiral_ros.sim.child_process`, so it imports no rclpy): requests ``(name,
args)`` on its stdin, each answered ``('ok', value)`` or ``('error', exception)`` on its
stdout, interleaved with what the CAN thread posts: ``('feedback', motor, received,
sample)`` for every feedback frame the driver passes on (the parent publishes
``motor/joint_states`` from it), once a controller attached its telemetry at its rate,
``('telemetry', stamp, fields)``, and what its watchdog (every ``WATCHDOG_S``, on the
driver's refresh tick) found, ``('loop', events, status)`` (the status when it changed
and once a second), and ``('log', line)``. So the parent asks nothing at the loop's rates
(but the loop's mode while homing): its requests, each taking this interpreter's lock
from the CAN thread for a while, come a few times a second. The CAN thread never waits
for the parent: its posts go into a non-blocking pipe whole or not at all (counted in
``relay_dropped``). At the end of its input (the parent closed the pipe, or died) the
child zeroes the motor, releases the bus and ends.
"""
from __future__ import annotations

import collections
import dataclasses
import fcntl
import gc
import math
import os
import pickle
import queue
import select
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any, BinaryIO

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.control.grasp_loop import LoopSample
from logspiral_ros.control.loop_runner import LoopRunner
from logspiral_ros.control.smc import Gains
from logspiral_ros.control.supervisor import Event, Supervisor, parse_driver_state
from logspiral_ros.hardware.driver_core import ConfigError, Driver, DriverConfig, JointSample
from logspiral_ros.sim.child_process import Child, ChildGone, child_main

# bytes of the pipe to the parent (Linux F_SETPIPE_SZ; 1 MiB is an unprivileged user's
# limit by default): about a second of feedback posts while the parent is stalled
_PIPE_BYTES = 1 << 18
_F_SETPIPE_SZ = 1031
# s a request may take before the parent gives the child up (a stopped process); the
# first one (the bus opened) also waits for the child's imports, seconds on a slow machine
ANSWER_TIMEOUT_S = 5.0
OPEN_TIMEOUT_S = 60.0
# s between the attached loop's watchdog ticks (the controller node's own period)
WATCHDOG_S = 0.01


@dataclasses.dataclass(frozen=True)
class BusSpec:
    """Which bus the child opens: ``socketcan`` (``channel``, ``bitrate``) or ``rig`` (the
    simulated rig's socket at ``channel``, its path); the motors' IDs for the filters."""

    interface: str
    channel: str
    bitrate: int
    motor_ids: tuple[int, ...]


def open_driver_bus(spec: BusSpec):
    """The bus of ``spec``; ConfigError (one line) if SocketCAN cannot open it. The rig's
    socket never fails: without a rig it waits for one."""
    from logspiral_ros.hardware.bus import feedback_filters, open_bus
    if spec.interface == 'rig':
        from logspiral_ros.sim.socket_bus import SocketBus
        return SocketBus(spec.channel, can_filters=feedback_filters(spec.motor_ids))
    try:
        return open_bus(spec.interface, spec.channel, spec.bitrate, spec.motor_ids)
    except (OSError, Exception) as err:  # python-can raises several types here
        raise ConfigError(f'channel: cannot open {spec.interface} {spec.channel!r} '
                          f'({err})') from None


# --- the child ----------------------------------------------------------------------------
class Outbox:
    """The child's side of its stdout: pickles, each written whole. :meth:`post` (the CAN
    thread) never waits: a post that finds the pipe full is dropped; :meth:`answer` waits
    for room (a reply is never dropped). Posts that find an answer being written wait in
    a queue for the next write."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        os.set_blocking(fd, False)
        try:
            fcntl.fcntl(fd, _F_SETPIPE_SZ, _PIPE_BYTES)
        except OSError:          # not a pipe (a test's file) or over the limit: the default
            pass
        self.lock = threading.Lock()
        self.pending: collections.deque[bytes] = collections.deque()
        self.dropped = 0

    def post(self, message: Any) -> None:
        # a post is mostly a few hundred bytes, under PIPE_BUF (4096): a non-blocking write
        # of it is whole or refused; a longer one (a traceback) may go partly, and its rest
        # is written at once (_flush)
        self.pending.append(pickle.dumps(message, pickle.HIGHEST_PROTOCOL))
        if self.lock.acquire(blocking=False):
            try:
                self._flush()
            finally:
                self.lock.release()

    def answer(self, message: Any) -> None:
        data = pickle.dumps(message, pickle.HIGHEST_PROTOCOL)
        with self.lock:
            self._flush()
            self._write_all(data)
            self._flush()

    def _flush(self) -> None:
        while self.pending:
            data = self.pending.popleft()
            try:
                written = os.write(self.fd, data)
            except BlockingIOError:
                self.dropped += 1
                continue
            except OSError:          # the parent is gone: its end of the pipe closed
                self.dropped += 1
                continue
            if written < len(data):  # only a post over PIPE_BUF (a traceback): finish it
                self._write_all(data[written:])

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self.fd, view):]
            except BlockingIOError:
                select.select([], [self.fd], [])
            except OSError:          # the parent is gone
                return


class LoopHost:
    """What the child holds: the :class:`Driver` on its bus and, once a controller attached,
    its :class:`LoopRunner`, run in the CAN thread on each feedback frame of its motor."""

    LOOP_CALLS = ('command', 'status', 'report', 'counts', 'mode', 'homing_result',
                  'set_params')

    def __init__(self, out: Outbox) -> None:
        self.out = out
        self.driver: Driver | None = None
        self.runner: LoopRunner | None = None
        self.motor = ''
        self.started = False
        self.failed = False          # the update or the watchdog raised: no more steps
        self._telemetry_period = math.inf
        self._next_telemetry = self._next_watchdog = self._next_status = 0.0

    def open(self, config: DriverConfig, bus: BusSpec, output_rate: float,
             priority: int) -> list[int]:
        self.driver = Driver(config, open_driver_bus(bus), output_rate=output_rate,
                             on_feedback=self._on_feedback, priority=priority,
                             on_tick=self._on_tick)
        return self.driver.command_ids

    def start(self) -> str | None:
        """The bus check, then the CAN thread (ConfigError, no frame sent, if someone else
        is on our IDs)."""
        self.driver.start()
        self.started = True
        gc.freeze()                   # no full collection over the start-up heap in a step
        return self.driver.priority_error

    def _on_feedback(self, name: str, arrival: float) -> None:
        received = time.monotonic()
        runner, sample = self.runner, self.driver.sample()
        if runner is not None and name == self.motor and not self.failed:
            try:
                runner.feed(sample, name, received, arrival)
            except Exception:  # noqa: BLE001 - the samples must still go out (logged once)
                self._fail('update')
        self.out.post(('feedback', name, received, sample))
        if runner is not None and received >= self._next_telemetry:
            self._next_telemetry = max(self._next_telemetry + self._telemetry_period,
                                       received)
            self._post_telemetry(runner)

    def _post_telemetry(self, runner: LoopRunner) -> None:
        """The newest loop sample without its path: the sample refers to the controller's
        whole curl path (megabytes of tables), which the parent has."""
        newest = runner.take_telemetry()
        if newest is not None:
            stamp, sample = newest
            self.out.post(('telemetry', stamp, {f.name: getattr(sample, f.name)
                                                for f in dataclasses.fields(sample)
                                                if f.name != 'path'}))

    def _fail(self, what: str) -> None:
        """As in process: one error line, the loop detached (the runner still answers;
        without its commands the driver's command_timeout zeroes the output)."""
        self.failed = True
        self.out.post(('log', f'the fast-path {what} raised; detached:\n'
                       + traceback.format_exc()))

    def _on_tick(self, now: float) -> None:
        runner = self.runner
        if runner is None or self.failed or now < self._next_watchdog:
            return
        self._next_watchdog = max(self._next_watchdog + WATCHDOG_S, now)
        # the status also once a second unchanged: a post the full pipe refused heals
        refresh = now >= self._next_status
        try:
            events, status = runner.watchdog(), runner.status(changed_only=not refresh)
        except Exception:  # noqa: BLE001 - the bus's callback guard would hide it
            self._fail('watchdog')
            return
        if refresh:
            self._next_status = now + 1.0
        if events or status is not None:
            self.out.post(('loop', events, status))

    def attach(self, motor: str, sup: Supervisor, telemetry_rate: float) -> None:
        self._telemetry_period = 1.0 / telemetry_rate
        self.motor = motor
        self.runner = LoopRunner(
            sup, lambda torque: self.driver.command([motor], [torque]),
            driver_state=lambda: parse_driver_state(self.driver.state(), motor))
        gc.freeze()                   # the supervisor's tables too

    def detach(self) -> None:
        """No more steps (one in flight finishes on this copy, which nothing else uses)."""
        self.runner = None

    def loop(self, name: str, *args: Any) -> Any:
        if name not in self.LOOP_CALLS or self.runner is None:
            raise ValueError(f'loop {name!r}: no such call, or no controller attached')
        return getattr(self.runner, name)(*args)

    def diagnostics(self) -> tuple[list, dict[str, object], bool]:
        statuses, values, enabled = self.driver.diagnostics()
        return statuses, dict(values, relay_dropped=self.out.dropped), enabled

    def stop(self) -> None:
        """Zeros if the driver ever sent (and has not sent them already), then the bus
        released: a driver whose bus check failed sends nothing."""
        if self.driver is not None:
            self.runner = None
            if self.started and not self.driver.core.is_shutdown:
                self.driver.shutdown()
            self.driver.close()


def _driver_call(name: str) -> Callable[..., Any]:
    return lambda host, *args: getattr(host.driver, name)(*args)


_REQUESTS: dict[str, Callable[..., Any]] = {
    'open': LoopHost.open, 'start': LoopHost.start, 'attach': LoopHost.attach,
    'detach': LoopHost.detach, 'loop': LoopHost.loop, 'diagnostics': LoopHost.diagnostics,
    **{name: _driver_call(name) for name in
       ('command', 'set_enabled', 'set_zero', 'status', 'state', 'shutdown')}}


def serve(inp: BinaryIO, out: BinaryIO) -> None:
    """The child: answer requests until the end of the input, then stop (zeros, bus
    released)."""
    host = LoopHost(Outbox(out.fileno()))
    try:
        while True:
            try:
                name, args = pickle.load(inp)
            except (EOFError, OSError, ValueError, pickle.UnpicklingError):
                return               # the parent closed the pipe, died, or cut a request
            try:
                reply = ('ok', _REQUESTS[name](host, *args))
            except Exception as err:  # noqa: BLE001 - raised in the parent
                reply = ('error', err)
            host.out.answer(reply)  # the parent gone: its writes fail quietly, EOF next
    finally:
        host.stop()


# --- the parent -----------------------------------------------------------------------------
class LoopProcess:
    """:class:`Driver`'s members the driver node uses, for the driver in the loop process.
    ``on_feedback(motor, received, sample)`` and ``on_log(line)`` run in a reader thread of
    this process. ConfigError (the bus) as the driver raises it; ChildGone once the child
    ended (or did not answer for ``ANSWER_TIMEOUT_S``: it is killed)."""

    def __init__(self, config: DriverConfig, bus: BusSpec, output_rate: float, priority: int,
                 on_feedback: Callable[[str, float, JointSample], None],
                 on_log: Callable[[str], None]) -> None:
        self.on_feedback, self.on_log = on_feedback, on_log
        self.priority_error: str | None = None
        self._lock = threading.Lock()         # one request and its answer at a time
        self._answers: queue.SimpleQueue = queue.SimpleQueue()
        self._gone: ChildGone | None = None
        self._loop: RemoteLoop | None = None
        self._child = Child('logspiral_ros.ros.loop_process', "driver's loop")
        self._reader = threading.Thread(target=self._read, name='loop-process-reader',
                                        daemon=True)
        self._reader.start()
        try:
            self.command_ids: list[int] = self._call_within(
                OPEN_TIMEOUT_S, 'open', config, bus, output_rate, priority)
        except BaseException:
            self.close()
            raise

    def _read(self) -> None:
        stream = self._child.proc.stdout
        while True:
            try:
                message = pickle.load(stream)
            except Exception:  # noqa: BLE001 - EOF, or a stream no longer to be trusted
                break
            try:
                if message[0] == 'feedback':
                    self.on_feedback(*message[1:])
                elif message[0] in ('telemetry', 'loop'):
                    if self._loop is not None:
                        self._loop.posted(message)
                elif message[0] == 'log':
                    self.on_log(message[1])
                else:
                    self._answers.put(message)
            except Exception:  # noqa: BLE001 - answers must still reach their callers
                traceback.print_exc()
        # ended, or a stream that cannot be read on: its input closed, so a child still
        # running zeroes the motor and ends
        self._child.close(timeout=2.0)
        self._answers.put(('gone', None))

    def _call(self, name: str, *args: Any) -> Any:
        return self._call_within(ANSWER_TIMEOUT_S, name, *args)

    def _call_within(self, timeout: float, name: str, *args: Any) -> Any:
        with self._lock:
            if self._gone is not None:
                raise self._gone
            try:
                self._child.send((name, args))
                kind, value = self._answers.get(timeout=timeout)
            except queue.Empty:
                # its input closed first: a child that is only slow still zeroes the motor
                self._child.close(timeout=2.0)
                kind, value = 'gone', None
            except ChildGone:
                kind, value = 'gone', None
            if kind == 'gone':
                self._gone = self._child._gone()
                raise self._gone
        if kind == 'error':
            raise value
        return value

    def start(self) -> None:
        self.priority_error = self._call('start')

    def command(self, names: list[str], efforts: list[float]) -> str | None:
        return self._call('command', names, efforts)

    def set_enabled(self, enabled: bool) -> bool:
        return self._call('set_enabled', enabled)

    def set_zero(self) -> dict[str, float]:
        return self._call('set_zero')

    def status(self) -> list:
        return self._call('status')

    def state(self) -> dict:
        return self._call('state')

    def diagnostics(self) -> tuple[list, dict[str, object], bool]:
        return self._call('diagnostics')

    def shutdown(self) -> list[int]:
        return self._call('shutdown')

    def host_loop(self, motor: str, sup: Supervisor, telemetry_rate: float) -> RemoteLoop:
        """``sup`` runs in the child from now on (a copy: the parent's stays as it was),
        its telemetry posted every ``1 / telemetry_rate`` s."""
        self._loop = RemoteLoop(self, sup.path)
        self._call('attach', motor, sup, telemetry_rate)
        return self._loop

    def detach(self) -> None:
        """No more loop in the child (nothing to do if it is gone)."""
        self._loop = None
        try:
            self._call('detach')
        except ChildGone:
            pass

    def close(self) -> None:
        """Close its input: it zeroes the motor (unless shut down already), releases the
        bus and ends; killed if it has not within 2 s."""
        self._child.close(timeout=2.0)
        self._reader.join(timeout=2.0)


class RemoteLoop:
    """:class:`LoopRunner`'s calls the controller node makes, for the runner in the loop
    process: what the child posts (its watchdog's events and status, the newest
    telemetry) is kept here for the node's timers; the rest are requests."""

    def __init__(self, process: LoopProcess, path: CurlPath) -> None:
        self._process = process
        self._path = path
        self._lock = threading.Lock()
        self._events: collections.deque[Event] = collections.deque(maxlen=1000)
        self._status: dict | None = None
        self._last_status: dict | None = None     # the newest posted, changed or not
        self._telemetry: tuple[float, dict[str, Any]] | None = None

    def posted(self, message: tuple) -> None:
        """A post of the child (the process's reader thread)."""
        with self._lock:
            if message[0] == 'telemetry':
                self._telemetry = message[1], message[2]
            else:
                self._events.extend(message[1])
                if message[2] is not None and message[2] != self._last_status:
                    self._status = self._last_status = message[2]

    def _call(self, name: str, *args: Any) -> Any:
        return self._process._call('loop', name, *args)

    def command(self, name: str, *args: Any) -> tuple[Event, ...]:
        return self._call('command', name, *args)

    def watchdog(self) -> tuple[Event, ...]:
        """The events the child's watchdog posted since the last call (it polls its
        driver itself)."""
        with self._lock:
            events = tuple(self._events)
            self._events.clear()
        return events

    def take_telemetry(self) -> tuple[float, LoopSample] | None:
        with self._lock:
            newest, self._telemetry = self._telemetry, None
        if newest is None:
            return None
        return newest[0], LoopSample(**newest[1], path=self._path)

    def status(self, changed_only: bool = False) -> dict | None:
        """As :meth:`LoopRunner.status`: changed, the newest the child posted."""
        if not changed_only:
            status = self._call('status', False)
            with self._lock:
                self._status, self._last_status = None, status
            return status
        with self._lock:
            status, self._status = self._status, None
        return status

    def report(self) -> tuple[dict[str, Any], str | None]:
        return self._call('report')

    def counts(self) -> dict[str, int]:
        return self._call('counts')

    def mode(self) -> str | None:
        return self._call('mode')

    def homing_result(self):
        return self._call('homing_result')

    def set_params(self, gains: Gains, feedback_timeout: float) -> None:
        self._call('set_params', gains, feedback_timeout)


if __name__ == '__main__':
    child_main(serve)
