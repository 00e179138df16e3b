"""The control loop at the motor's rate, side by side with the bare-rclpy floor (one run).

Rows, each for ``--seconds`` on this machine, while the gripper closes and opens (closure
0.6 / 0.1 every 3 s):

- floor: two bare rclpy processes, a 1 kHz JointState timer and an echo that publishes a
  command per sample (what any loop that crosses processes is bounded by);
- fast path: ``sim_rig`` + ``bringup --rig --nodes driver controller`` (simulated gripper,
  no object; as the launch file and the demo start it, with their defaults): the
  controller's update runs on each feedback frame in the CAN thread of the driver's loop
  process (a child without ROS that owns the bus; SCHED_FIFO 50 where allowed, the
  default; the world's motors at 49, sim_rig's default);
- normal: the same with the CAN thread at normal priority (``thread_priority`` 0);
- object: the same with the movable 40 mm object laid on the level-mounted gripper;
- worldnormal: the fast path with the world at normal priority (``sim.thread_priority`` 0);
- inproc: the fast path with the rig inside the driver's process (``bringup --sim``);
- topics: driver and controller as two processes (motor/joint_states -> motor/command);
- timer: one thread of the bench under SCHED_FIFO 49 keeping a 1 ms grid by sleeping, as
  the emulated motors do, and nothing else (its periods: this machine's floor for the
  world's stamps; only the period columns).

Every row also reports ``host took``: the steal time the kernel counted on all CPUs during
it, its start-up and end included (the hypervisor running something else; 10 ms
resolution, 0 on bare metal), and the
suite's rows the world's steps begun more than a period late (its ``overruns``, summed over
its reports: the world's own lateness, a frame sent late and the steps after it up to
1.25 periods long while it catches up) and the frames the driver read more than its
``LOOP_WINDOW`` (4 ms) behind a newer one (its ``history_frames``: no update on them, so
each run of them is one update gap over a period; the loop's thread was held that long).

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

    python bench/bench_loop.py [--seconds 60] [--rows floor fast normal object worldnormal
                                                  inproc topics timer]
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


# --- this machine's own floor for a 1 kHz thread ----------------------------------------------
def measure_timer(seconds: float, priority: int = 49) -> dict:
    """A lone thread of this process under SCHED_FIFO ``priority`` (the world's default)
    keeping a 1 ms grid by sleeping, as the emulated motors do, with nothing else to do and
    no GIL to wait for: the periods between its wake-ups are the least a simulated world's
    stamps can jitter on this machine (a longest period here bounds the fast rows' from
    below). Its p99 is over the whole run, not the worst window."""
    from logspiral_ros.hardware.realtime import exact_timers, fifo, scheduling
    woke: list[float] = []
    error: list[str | None] = []

    def tick() -> None:
        error.append(fifo(priority, 'bench'))
        exact_timers()
        t = time.monotonic()
        end = t + seconds
        while t < end:
            t += 1e-3
            if t < time.monotonic() - 2e-3:   # as the emulator: a new grid, no burst
                t = time.monotonic()
            time.sleep(max(0.0, t - time.monotonic()))
            woke.append(time.monotonic())
    thread = threading.Thread(target=tick)
    thread.start()
    thread.join()
    period = 1e3 * np.diff(woke)
    return dict(NO_FIGURES, rate=len(period) / (woke[-1] - woke[0]),
                p50=float(np.median(period)), p99=float(np.percentile(period, 99)),
                max=float(period.max()), threads=scheduling(priority, error[0]))


def host_ms() -> float:
    """ms the hypervisor has run something else on this machine's CPUs so far (steal time,
    all CPUs; /proc/stat counts it in USER_HZ ticks, 100 per second); 0 on bare metal,
    NaN where /proc/stat is not to be had."""
    try:
        with open('/proc/stat') as f:
            return 10.0 * float(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return math.nan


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
                  *(['-p', 'sim.thread_priority:=0'] if row == 'worldnormal' else []))]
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
    # (received, values); the world's under WORLD whatever its node's name
    snaps: dict[str, list[tuple[float, dict]]] = {LOOP: [], BUS: [], WORLD: []}

    def on_diag(msg) -> None:
        for s in msg.status:
            diags[s.name] = {kv.key: kv.value for kv in s.values}
            name = WORLD if s.name.endswith(WORLD) else s.name
            if name in snaps:
                snaps[name].append((time.monotonic(), diags[s.name]))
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
        world = snaps[WORLD][-1][1] if snaps[WORLD] else {}
        threads = (f"{diags.get('gm6020_driver: bus', {}).get('can_thread', '?')} / "
                   f"{world.get('motors_thread', '?')}")
    finally:
        node.destroy_subscription(sub)
        node.destroy_publisher(closure)
        for p in procs:
            p.terminate()
            p.wait(timeout=20)
    # each world report counts the steps begun late since the one before
    late = sum(int(v.get('overruns', 0)) for _, v in snaps[WORLD][1:])
    return dict(run_figures(snaps[LOOP], snaps[BUS]), threads=threads,
                world_late=late if len(snaps[WORLD]) > 1 else math.nan)


LOOP, BUS, WORLD = 'smc_controller: loop', 'gm6020_driver: bus', ': simulated world'


NO_FIGURES = dict(dict.fromkeys(('rate', 'frames', 'late', 'p50', 'p99', 'max', 'lat50',
                                 'lat99', 'lat99_median_window', 'age50', 'age99'), math.nan),
                  windows=0, world_late=math.nan, history=math.nan)


def _rate(snaps: list[tuple[float, dict]], key: str) -> float:
    """A counter's increase per second between its first and last report."""
    (t0, first), (t1, last) = snaps[0], snaps[-1]
    return (float(last[key]) - float(first[key])) / (t1 - t0) if t1 > t0 else math.nan


def _window_s() -> float:
    """s: the controller's summary window (its LoopStats) at 1 kHz."""
    from logspiral_ros.control.loop_runner import LoopStats
    return LoopStats().size / 1000.0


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
    history = float(bus[-1][1].get('history_frames', 'nan')) - \
        float(bus[0][1].get('history_frames', 'nan'))
    return {'rate': rate, 'frames': _rate(bus, 'rx_frames'), 'history': history,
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
         'worldnormal': 'fast path, the world at normal priority (sim.thread_priority 0)',
         'inproc': "fast path, the rig and the loop inside the nodes' process (interface sim)",
         'topics': 'topics: driver and controller as 2 processes',
         'timer': 'a lone SCHED_FIFO 49 thread keeping a 1 ms grid (no ROS, no GIL shared)'}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rows', nargs='+', choices=list(NAMES), default=list(NAMES))
    ap.add_argument('--role', choices=('pub', 'echo'), help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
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
            host = host_ms()
            results[row] = measure_floor(node, executor, args.seconds) if row == 'floor' \
                else measure_timer(args.seconds) if row == 'timer' \
                else measure_suite(node, executor, row, args.seconds)
            results[row]['host'] = host_ms() - host
            print(f'{row}: {results[row]}', file=sys.stderr, flush=True)
    finally:
        rclpy.try_shutdown()
    print_table(results, args.seconds)


def print_table(results: dict[str, dict], seconds: float) -> None:
    """The rows measured (row -> figures), as the README's markdown table."""
    floor = results.get('floor', {}).get('rate', float('nan'))
    print(f'\n## Control loop, {seconds:g} s each, one run\n')
    print('| wiring | updates/s | vs floor | feedback frames/s | frames updated | period p50 / '
          'p99 / max (ms) | latency p50 / p99 median window / p99 worst window (ms) | updates '
          'later than 0.5 ms | sample age p50 / p99 (ms) | CAN thread / motors thread | '
          'host took (ms) / world steps begun late / frames read too late to update |')
    print('|---|---|---|---|---|---|---|---|---|---|---|')
    for row, m in results.items():
        share = m['rate'] / m['frames'] if m['frames'] > 0 else float('nan')
        print(f"| {NAMES[row]} | {m['rate']:.0f} | {m['rate'] / floor:.2f}x | {m['frames']:.0f} "
              f"| {100 * share:.1f} % | {m['p50']:.2f} / {m['p99']:.2f} / {m['max']:.1f} | "
              f"{m['lat50']:.3f} / {m['lat99_median_window']:.3f} / {m['lat99']:.3f} | "
              f"{100 * m['late']:.2f} % | "
              f"{m['age50']:.1f} / {m['age99']:.1f} | {m['threads']} | {m['host']:.0f} / "
              f"{m.get('world_late', math.nan):.0f} / {m.get('history', math.nan):.0f} |")


if __name__ == '__main__':
    main()
