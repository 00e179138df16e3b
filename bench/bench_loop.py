"""The control loop at the motor's rate, side by side with the bare-rclpy floor (one run).

Rows, each for ``--seconds`` on this machine, while the gripper closes and opens (closure
0.6 / 0.1 every 3 s):

- floor: two bare rclpy processes, a 1 kHz JointState timer and an echo that publishes a
  command per sample (what any loop that crosses processes is bounded by);
- fast path: ``sim_rig`` + ``bringup --rig --nodes driver controller`` (simulated gripper,
  no object; as the launch file and the demo start it, with their defaults): the
  controller's update runs on each feedback frame in the CAN thread of the driver's loop
  process (a child without ROS that owns the bus; SCHED_FIFO 50 where allowed, the
  default, the world at normal priority);
- normal: the same with the CAN thread at normal priority (``thread_priority`` 0);
- object: the same with the movable 40 mm object laid on the level-mounted gripper;
- fifo: the fast path with the rig's motors at SCHED_FIFO 49 too (``sim.thread_priority``),
  where the OS allows it;
- inproc: the fast path with the rig inside the driver's process (``bringup --sim``);
- topics: driver and controller as two processes (motor/joint_states -> motor/command);
- noros: the fast path's code (the driver's ``Driver`` and the controller's
  ``LoopRunner``, their defaults) in a process that starts no ROS, against the fast row's
  rig: the loop process without the parent that relays to it (its reports, the same
  values, come as JSON lines on its stdout);
- norosfifo: the same with its CAN thread under SCHED_FIFO 50 and the rig's motors at 49.

Figures over the whole run, from the controller's and the driver's /diagnostics (1 Hz, each
a summary of the controller's last 4000 steps): updates and feedback frames per second of the
wall clock from their counters (``steps``, ``rx_frames``), the share of frames that got an
update (frames that queued more than the driver's ``LOOP_WINDOW`` behind a newer one get
none), the share of the run's updates later than 0.5 ms (counter ``late_updates``: under
1 % is a run's latency p99 under 0.5 ms; the floor's from its own samples), and over the
reports whose 4 s window lies wholly after the run's first report: the
longest period, p50s the median and p99s the worst of those windows (so the run's p99 is at
most that; the latency's p99 also the median window's); the floor's own rows are cut into
windows of the same length, one starting every second. The period comes from the
feedback stamps (the emulated world's clock, which lags the wall clock by up to 50 ms when
the rig cannot keep real time), the latency from the frame's arrival (the kernel's stamp of
its entry into the driver's socket; inproc: the read, python-can's virtual bus stamps
nothing; topics: the message's receipt) to the command written, the sample's age at the
update from the wall clock less its stamp (the world's lag plus the time the frame waited
in the socket).

    python bench/bench_loop.py [--seconds 60] [--rows floor fast normal object fifo inproc
                                                  topics noros norosfifo]
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


# --- the floor: two bare rclpy processes ------------------------------------------------------
def floor_role(role: str, seconds: float) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node(f'floor_{role}')
    if role == 'pub':
        pub = node.create_publisher(JointState, 'floor/state', 10)

        def tick() -> None:
            msg = JointState(name=['m'], position=[0.0], velocity=[0.0], effort=[0.0])
            msg.header.stamp = node.get_clock().now().to_msg()
            pub.publish(msg)
        node.create_timer(1e-3, tick)
    else:
        out = node.create_publisher(JointState, 'floor/command', 10)
        node.create_subscription(JointState, 'floor/state',
                                 lambda m: out.publish(JointState(header=m.header,
                                                                  name=m.name, effort=[0.0])),
                                 1)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.1)
    rclpy.try_shutdown()


def measure_floor(node, executor, seconds: float) -> dict:
    from logspiral_ros.control.loop_runner import LATE_S
    from sensor_msgs.msg import JointState
    rows, lock = [], threading.Lock()

    def on_command(msg) -> None:
        now = time.time()
        with lock:
            rows.append((now, now - (msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)))
    sub = node.create_subscription(JointState, 'floor/command', on_command, 1000)
    procs = [_spawn(__file__, '--role', r, '--seconds', str(seconds + 8)) for r in ('pub', 'echo')]
    try:
        _spin_until(executor, lambda: len(rows) > 200, 30.0)
        with lock:
            rows.clear()
        _spin_for(executor, seconds)
    finally:
        node.destroy_subscription(sub)
        for p in procs:
            p.terminate()
            p.wait(timeout=10)
    a = np.array(rows)
    a = np.column_stack([a, np.r_[np.nan, np.diff(a[:, 0])]]) * 1e3  # ms: t, latency, period
    # like the suite's reports: full windows of the same length, one starting every second
    width = 1e3 * _window_s()
    wins = [a[(a[:, 0] >= t) & (a[:, 0] < t + width)]
            for t in np.arange(a[0, 0], a[-1, 0] - width, 1e3)]
    pct = lambda i, q: np.array([np.nanpercentile(w[:, i], q) for w in wins])  # noqa: E731
    if not wins:
        return dict(NO_FIGURES, frames=1000.0, threads='normal')
    return {'rate': 1e3 * (len(a) - 1) / (a[-1, 0] - a[0, 0]), 'frames': 1000.0,
            'late': float(np.mean(a[:, 1] > 1e3 * LATE_S)),
            'p50': float(np.median(pct(2, 50))), 'p99': float(pct(2, 99).max()),
            'max': float(np.nanmax(a[:, 2])), 'lat50': float(np.median(pct(1, 50))),
            'lat99': float(pct(1, 99).max()),
            'lat99_median_window': float(np.median(pct(1, 99))),
            'age50': math.nan, 'age99': math.nan, 'threads': 'normal', 'windows': len(wins)}


# --- the fast path's code in a process that runs no ROS ---------------------------------------
def noros_role(channel: str, seconds: float, priority: int = 0) -> None:
    """The fast path without ROS in its process: the driver node's ``Driver`` (its defaults)
    on the rig's socket bus, the controller's ``LoopRunner`` around its supervisor
    (``supervisor_from``, its defaults) on each feedback frame in the CAN thread, its
    watchdog every 10 ms with the driver's state, as the node runs them; the closure 0.6 /
    0.1 every 3 s, the switch interval and the frozen start-up heap of ``run_nodes``; rclpy
    is imported (the tables) but never started, so nothing publishes. ``priority``: the CAN
    thread's SCHED_FIFO (0: normal). Every second one JSON line: the controller's and the
    driver's report values (``LoopStats.summary``, ``steps``, ``rx_frames``) and how the CAN
    thread ran."""
    import gc
    import json
    from logspiral_ros.control.loop_runner import LoopRunner
    from logspiral_ros.control.supervisor import parse_driver_state
    from logspiral_ros.hardware.bus import feedback_filters
    from logspiral_ros.hardware.driver_core import Driver
    from logspiral_ros.hardware.realtime import SWITCH_INTERVAL_S, scheduling
    from logspiral_ros.nodes.controller import SmcController, supervisor_from
    from logspiral_ros.nodes.driver import DriverNode, driver_config
    from logspiral_ros.ros.params import check_values
    from logspiral_ros.ros.rig import rig_channel
    from logspiral_ros.sim.socket_bus import SocketBus
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    dp = check_values(DriverNode.parameter_table('rig'), {'interface': 'rig'}, 'bench')
    config = driver_config(dp)
    name = config.motors[0].name
    runner = LoopRunner(supervisor_from(check_values(SmcController.parameter_table(), {},
                                                     'bench')),
                        lambda torque: driver.command([name], [torque]))

    def update(_motor: str, arrival: float) -> None:   # the nodes' _on_feedback + update
        received = time.monotonic()
        s = driver.sample()
        i = s.names.index(name)
        runner.sample(s.stamp, received, s.position[i], s.velocity[i], s.effort[i], arrival)
    bus = SocketBus(rig_channel('/', channel), can_filters=feedback_filters(
        [m.motor_id for m in config.motors]))
    driver = Driver(config, bus, output_rate=dp['output_rate_hz'], on_feedback=update,
                    priority=priority)
    gc.freeze()
    driver.start()
    start = time.monotonic()
    next_report, next_closure, k = start + 1.0, math.inf, 0
    try:
        while (now := time.monotonic()) < start + seconds:
            if next_closure == math.inf and runner.sup.counts['steps'] > 200:
                next_closure = now            # the parent measures from here, as the suite's
            if now >= next_closure:
                runner.command('command_closure', (0.6, 0.1)[k % 2])
                next_closure, k = next_closure + 3.0, k + 1
            runner.watchdog(parse_driver_state(driver.state(), name))
            if now >= next_report:
                report = dict(runner.stats.summary(), steps=runner.sup.counts['steps'], t=now)
                thread = scheduling(priority, driver.canbus.priority_error)
                print(json.dumps([report, {'rx_frames': driver.canbus.stats.rx_frames},
                                  thread]), flush=True)
                next_report += 1.0
            time.sleep(0.01)
    finally:
        driver.shutdown()


def measure_noros(seconds: float, priority: int = 0) -> dict:
    """``noros_role`` against a ``sim_rig`` as the fast row's (with ``priority``, the CAN
    thread's SCHED_FIFO, the rig's motors one below, as the fifo row), its reports from its
    200th step on for ``seconds``, figured as the suite's (``run_figures``)."""
    import json
    channel = f'bench-loop-{os.getpid()}-noros'
    rig = _spawn('-m', 'logspiral_ros', 'sim_rig', '--ros-args', '-p', f'channel:={channel}',
                 *(['-p', f'sim.thread_priority:={priority - 1}'] if priority else []))
    role = subprocess.Popen(   # its stderr is the bench's: why it failed, if it does
        [sys.executable, __file__, '--role', 'noros', '--channel', channel,
         '--seconds', str(seconds + 60), '--priority', str(priority)],
        cwd=ROOT, env=_env(), text=True, stdout=subprocess.PIPE)
    loop: list[tuple[float, dict]] = []
    bus: list[tuple[float, dict]] = []
    first, thread = time.monotonic(), '?'
    try:
        for line in role.stdout:          # one a second while the role lives
            report, counters, thread = json.loads(line)
            if loop or report['steps'] > 200:
                loop.append((report['t'], report))
                bus.append((report['t'], counters))
            elif time.monotonic() - first > 60.0:
                raise RuntimeError('the measured processes did not start')
            if loop and report['t'] - loop[0][0] >= seconds:
                break
    finally:
        role.stdout.close()
        for p in (role, rig):
            p.terminate()
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    rig_thread = f'SCHED_FIFO {priority - 1} asked' if priority else 'normal'
    return dict(run_figures(loop, bus), threads=f'{thread} / {rig_thread}')


# --- the suite ------------------------------------------------------------------------------
def _object_args() -> list[str]:
    from logspiral_ros.model.design import load_design
    from logspiral_ros.tools.demo import object_args
    return object_args(load_design(), 0.04)     # the demo's: laid on the level mount


def _suite(row: str, channel: str) -> list[subprocess.Popen]:
    """The processes of ``row`` (the rig first: the driver waits for it anyway)."""
    mod = ['-m', 'logspiral_ros']
    if row == 'inproc':
        return [_spawn(*mod, 'bringup', '--nodes', 'driver', 'controller', '--ros-args',
                       '-p', f'channel:={channel}', '-p', 'sim.load:=gripper')]
    rig = [_spawn(*mod, 'sim_rig', '--ros-args', '-p', f'channel:={channel}',
                  *(_object_args() if row == 'object' else []),
                  *(['-p', 'sim.thread_priority:=49'] if row == 'fifo' else []))]
    if row == 'topics':
        return rig + [_spawn(*mod, 'driver', '--ros-args', '-p', 'interface:=rig',
                             '-p', f'channel:={channel}'),
                      _spawn(*mod, 'controller')]
    normal = ['-p', 'thread_priority:=0'] if row == 'normal' else []
    return rig + [_spawn(*mod, 'bringup', '--nodes', 'driver', 'controller', '--rig',
                         '--can-channel', channel, '--ros-args', *normal)]


def measure_suite(node, executor, row: str, seconds: float) -> dict:
    """The controller's and the driver's figures over the whole run: their /diagnostics
    (1 Hz) summarise the last ``LoopStats`` window (4000 steps, 4 s at 1 kHz), so every
    snapshot is kept; the counters give the run's rates, the windows its worst tail."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    diags: dict[str, dict] = {}
    snaps: dict[str, list[tuple[float, dict]]] = {LOOP: [], BUS: []}   # (received, values)

    def on_diag(msg) -> None:
        for s in msg.status:
            diags[s.name] = {kv.key: kv.value for kv in s.values}
            if s.name in snaps:
                snaps[s.name].append((time.monotonic(), diags[s.name]))
    sub = node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    closure = node.create_publisher(Float64, 'grasp/closure', 10)
    procs = _suite(row, f'bench-loop-{os.getpid()}-{row}')
    try:
        ready = lambda: float(diags.get(LOOP, {}).get('steps', 0)) > 200  # noqa: E731
        _spin_until(executor, ready, 60.0)
        start = time.monotonic()
        for kept in snaps.values():
            kept.clear()
        if row == 'object':
            closure.publish(Float64(data=1.0))      # scoop and hold the object
            _spin_for(executor, seconds)
        else:
            end = start + seconds
            for i in range(int(seconds // 3) + 1):
                closure.publish(Float64(data=(0.6, 0.1)[i % 2]))
                _spin_for(executor, min(3.0, max(0.0, end - time.monotonic())))
        world = next((v for k, v in diags.items() if k.endswith(': simulated world')), {})
        threads = (f"{diags.get('gm6020_driver: bus', {}).get('can_thread', '?')} / "
                   f"{world.get('motors_thread', '?')}")
    finally:
        node.destroy_subscription(sub)
        node.destroy_publisher(closure)
        for p in procs:
            p.terminate()
            p.wait(timeout=20)
    return dict(run_figures(snaps[LOOP], snaps[BUS]), threads=threads)


LOOP, BUS = 'smc_controller: loop', 'gm6020_driver: bus'


NO_FIGURES = dict(dict.fromkeys(('rate', 'frames', 'late', 'p50', 'p99', 'max', 'lat50',
                                 'lat99', 'lat99_median_window', 'age50', 'age99'), math.nan),
                  windows=0)


def _rate(snaps: list[tuple[float, dict]], key: str) -> float:
    """A counter's increase per second between its first and last report."""
    (t0, first), (t1, last) = snaps[0], snaps[-1]
    return (float(last[key]) - float(first[key])) / (t1 - t0) if t1 > t0 else math.nan


def _window_s() -> float:
    """s: the controller's summary window (its LoopStats) at 1 kHz."""
    from logspiral_ros.control.loop_runner import LoopStats
    return LoopStats().rows.maxlen / 1000.0


def run_figures(loop: list[tuple[float, dict]], bus: list[tuple[float, dict]]) -> dict:
    """From the first report of the run on: rates from the counters to the last report;
    the windows (each report's last 4000 steps) that lie wholly after the first report, the
    longest period over them, p50s their median, p99s their worst and median (every
    window's p99 under a bound puts the run's p99 under it). NaN without such windows."""
    if len(loop) < 2 or len(bus) < 2:
        return dict(NO_FIGURES)
    first = float(loop[0][1]['steps'])
    steps = 1000.0 * _window_s()
    inside = [v for _, v in loop if float(v['steps']) - first >= steps]
    if not inside:
        return dict(NO_FIGURES)
    col = lambda k: np.array([float(v.get(k, 'nan')) for v in inside])  # noqa: E731
    rate = _rate(loop, 'steps')                 # > 0: a whole window's steps came since
    return {'rate': rate, 'frames': _rate(bus, 'rx_frames'),
            'late': _rate(loop, 'late_updates') / rate,
            'p50': float(np.nanmedian(col('period_p50_ms'))),
            'p99': float(np.nanmax(col('period_p99_ms'))),
            'max': float(np.nanmax(col('period_max_ms'))),
            'lat50': float(np.nanmedian(col('latency_p50_ms'))),
            'lat99': float(np.nanmax(col('latency_p99_ms'))),
            'lat99_median_window': float(np.nanmedian(col('latency_p99_ms'))),
            'age50': float(np.nanmedian(col('feedback_age_p50_ms'))),
            'age99': float(np.nanmax(col('feedback_age_p99_ms'))), 'windows': len(inside)}


def _spin_for(executor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)


def _spin_until(executor, done, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            raise RuntimeError('the measured processes did not start')
        executor.spin_once(timeout_sec=0.05)


NAMES = {'floor': 'floor: 2 bare rclpy processes (1 kHz timer + echo)',
         'fast': 'fast path: driver + controller nodes in one process, the loop in the '
                 "driver's loop process, the rig in its own (defaults)",
         'normal': 'fast path, CAN thread at normal priority (thread_priority 0)',
         'object': 'fast path, movable 40 mm object held',
         'fifo': 'fast path, rig SCHED_FIFO 49 too (sim.thread_priority)',
         'inproc': "fast path, the rig and the loop inside the nodes' process (interface sim)",
         'topics': 'topics: driver and controller as 2 processes',
         'noros': "the fast path's code in a process without ROS, the rig in its own",
         'norosfifo': 'the same, CAN thread SCHED_FIFO 50, rig 49'}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rows', nargs='+', choices=list(NAMES), default=list(NAMES))
    ap.add_argument('--role', choices=('pub', 'echo', 'noros'), help=argparse.SUPPRESS)
    ap.add_argument('--channel', help=argparse.SUPPRESS)
    ap.add_argument('--priority', type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    if args.role == 'noros':
        noros_role(args.channel, args.seconds, args.priority)
        return
    if args.role:
        floor_role(args.role, args.seconds)
        return
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init()
    node = rclpy.create_node('bench_loop')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    results = {}
    try:
        for row in args.rows:
            results[row] = measure_floor(node, executor, args.seconds) if row == 'floor' \
                else measure_noros(args.seconds) if row == 'noros' \
                else measure_noros(args.seconds, 50) if row == 'norosfifo' \
                else measure_suite(node, executor, row, args.seconds)
            print(f'{row}: {results[row]}', file=sys.stderr, flush=True)
    finally:
        rclpy.try_shutdown()
    floor = results.get('floor', {}).get('rate', float('nan'))
    print(f'\n## Control loop, {args.seconds:g} s each, one run\n')
    print('| wiring | updates/s | vs floor | feedback frames/s | frames updated | period p50 / '
          'p99 / max (ms) | latency p50 / p99 median window / p99 worst window (ms) | updates '
          'later than 0.5 ms | sample age p50 / p99 (ms) | CAN thread / motors thread |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for row, m in results.items():
        share = m['rate'] / m['frames'] if m['frames'] > 0 else float('nan')
        print(f"| {NAMES[row]} | {m['rate']:.0f} | {m['rate'] / floor:.2f}x | {m['frames']:.0f} "
              f"| {100 * share:.1f} % | {m['p50']:.2f} / {m['p99']:.2f} / {m['max']:.1f} | "
              f"{m['lat50']:.3f} / {m['lat99_median_window']:.3f} / {m['lat99']:.3f} | "
              f"{100 * m['late']:.2f} % | "
              f"{m['age50']:.1f} / {m['age99']:.1f} | {m['threads']} |")


if __name__ == '__main__':
    main()
