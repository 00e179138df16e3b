"""Test-side helpers: node processes, and a recording node to wait on conditions."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import Callable, TypeVar

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from logspiral_ros.tools.bag import read_metadata

ROOT = Path(__file__).resolve().parents[1]
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def fifo_allowed() -> bool:
    """Whether this user may put a thread under SCHED_FIFO (probed in a thread of its own,
    which ends with it)."""
    from logspiral_ros.hardware.realtime import fifo
    result = []
    probe = threading.Thread(target=lambda: result.append(fifo(1) is None))
    probe.start(), probe.join()
    return result[0]


def children(pid: int) -> list[int]:
    """The processes ``pid`` started (the rig's world, the driver's loop process)."""
    kids = []
    for task in os.listdir(f'/proc/{pid}/task'):
        with open(f'/proc/{pid}/task/{task}/children') as f:
            kids += [int(k) for k in f.read().split()]
    return kids


def ended(pid: int) -> bool:
    """The process ``pid`` no longer runs (gone, or ended and not yet reaped)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(') ', 1)[-1][0] == 'Z'
    except FileNotFoundError:
        return True


def until(done: Callable[[], bool], timeout: float, poll: float = 0.005,
          step: Callable[[], object] | None = None) -> bool:
    """Poll ``done`` until it holds or ``timeout`` s pass; whether it held. Between polls
    ``step()`` (e.g. an emulator advanced by hand), else a sleep of ``poll`` s that only
    paces the polls (nothing waits on it)."""
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            return done()
        if step is not None:
            step()
        else:
            time.sleep(poll)
    return True


@contextmanager
def kill_after(seconds: float, procs: Iterable[subprocess.Popen]) -> Iterator[None]:
    """Kill ``procs`` (read when the time is up: a list may grow) if the block is still
    running after ``seconds``: a node that never gets ready fails the test, never hangs it."""
    timer = threading.Timer(seconds, lambda: [p.kill() for p in procs])
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


@contextmanager
def spinning(context: Context, *nodes) -> Iterator[SingleThreadedExecutor]:
    """``nodes`` spun by one executor in a daemon thread for the block (shut down after)."""
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    try:
        yield executor
    finally:
        executor.shutdown(timeout_sec=2.0)
        # out of the wait set before a node is destroyed (see Recorder.close)
        thread.join(timeout=10.0)


T = TypeVar('T')


def grasp_attempts(run: Callable[[], T], held: Callable[[T], bool], attempts: int = 3) -> T:
    """``run()`` until ``held`` of its result, at most ``attempts`` times; the last result.

    Over the ROS processes a grasp's outcome follows this machine's timing (README,
    bench_sizes: 73 of 80 held without load, 19 of 20 beside a CPU-bound process): up to two
    more runs, and a broken grasp fails all three."""
    for _ in range(attempts):
        result = run()
        if held(result):
            break
    return result


def start_node(exe: str, *param_files: Path, args: tuple[str, ...] = (),
               flags: tuple[str, ...] = ()) -> subprocess.Popen:
    """``python -m logspiral_ros exe [flags]`` with parameter files and ROS ``args``; stderr
    kept for failures."""
    cmd = [sys.executable, '-m', 'logspiral_ros', exe, *flags, '--ros-args']
    for path in param_files:
        cmd += ['--params-file', str(path)]
    # PYTHONFAULTHANDLER: SIGABRT (stop_nodes on a hang) prints every thread's stack
    return subprocess.Popen(cmd + list(args), cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONFAULTHANDLER='1'),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop_nodes(procs: list[subprocess.Popen]) -> list[str]:
    """Terminate; returns each one's stderr (also printed: pytest shows it on failure)."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    errs = []
    for p in procs:
        try:
            _, err = p.communicate(timeout=15)
        except subprocess.TimeoutExpired:       # hung: its stacks (faulthandler), then kill
            p.send_signal(signal.SIGABRT)
            try:
                _, err = p.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                _, err = p.communicate()
        errs.append(err or '')
        print(f'--- {" ".join(p.args[2:4])} exit {p.returncode}:\n{err}')
    return errs


def sim_driver_file(tmp_path: Path, name: str = 'driver_gripper.yaml', **extra) -> Path:
    """Override for config/driver_sim.yaml: the gripper plant, a channel of this test run."""
    lines = ['/**/gm6020_driver:', '  ros__parameters:', f'    channel: test-{os.getpid()}',
             '    sim:', '      load: gripper']
    lines += [f'    {k}: {v}' for k, v in extra.items()]
    path = tmp_path / name
    path.write_text('\n'.join(lines) + '\n')
    return path


class Recorder:
    """A node in its own context and thread; ``record`` keeps (receive time, value) rows,
    ``wait`` blocks until a predicate over the rows holds (or the timeout passes)."""

    def __init__(self, name: str) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.cond = threading.Condition()
        self.rows: dict[str, list] = {}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def record(self, msg_type, topic: str, convert: Callable = lambda m: m,
               qos=100, key: str | None = None) -> None:
        key = key or topic
        self.rows.setdefault(key, [])

        def callback(msg) -> None:
            value = convert(msg)
            with self.cond:
                self.rows[key].append((time.monotonic(), value))
                self.cond.notify_all()
        self.node.create_subscription(msg_type, topic, callback, qos)

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """predicate is called with the lock held (read self.rows freely)."""
        with self.cond:
            return self.cond.wait_for(predicate, timeout)

    def snapshot(self, key: str) -> list:
        with self.cond:
            return list(self.rows[key])

    def close(self) -> None:
        self.executor.shutdown()
        # the spin thread may be inside a wait set still: destroying the node under it
        # raised InvalidHandle there ("destruction was requested") in a full run
        self.thread.join(timeout=10.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run_exe(exe: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """``python -m logspiral_ros exe args`` to completion, output captured."""
    return subprocess.run([sys.executable, '-m', 'logspiral_ros', exe, *args], cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True,
                          text=True, timeout=timeout)


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    """The stderr of a process that must have failed with exactly one line."""
    assert 'Traceback' not in proc.stderr, proc.stderr
    assert proc.stderr.count('\n') == 1, proc.stderr
    return proc.stderr


def snapshot_count(bag: Path) -> int:
    """The messages a bag's metadata counts (0 before its first snapshot)."""
    meta = read_metadata(bag) or {}
    return meta.get('rosbag2_bagfile_information', {}).get('message_count', 0)


def decoded(bag: Path, topic: str, cls) -> list:
    """Messages of one topic with rclpy's deserializer, read with plain rosbags."""
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [deserialize_message(data, cls) for _, _, data in reader.messages(conns)]
