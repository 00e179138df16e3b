"""Grasp control benchmark: step responses, and the real controller node's loop rate.

Part 1 (in-process, deterministic): GraspLoop + GripperPlant at 1 kHz, GM6020 encoder and
speed quantisation on the feedback, one period of command delay, the paper's gains.
Per closure step 0 -> c and per object diameter (wrap closure): reference duration,
settling time (true tip within 1 mm of the goal for good, from the command), overshoot
along the path, RMS tracking error during the reference, steady-state error (mean over
1.0-1.5 s after the reference ends). "True" = FK of the plant's joints.

Part 2 (cross-process, this machine): driver (sim gripper) + kinematics + controller as
processes, driver publish rate = control rate = 500 Hz and 1 kHz; a probe records the
controller's motor/command header stamps (set when each command is published) for
``--seconds`` while a closure step runs: achieved rate and period p50/p99; plus the
controller's own /diagnostics (feedback age at the callback, compute time).

    python bench/bench_control.py [--seconds 5] [--skip-steps] [--skip-rate]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from logspiral_ros.control.curl_path import CurlPath  # noqa: E402
from logspiral_ros.model.design import load_design  # noqa: E402
from logspiral_ros.model.kinematics import batch_tip  # noqa: E402
from logspiral_ros.sim import closed_loop  # noqa: E402

H = 1e-3


def step_response(path: CurlPath, closure: float) -> dict[str, float]:
    design = path.design
    end, run = closed_loop.step_response(path, closure, h=H)   # paper gains (defaults)
    goal_p = closure * path.p_max
    goal = path.tip_of_p(goal_p)
    rows = [(t, *batch_tip(design, state.q[None])[0], *sample.tip_ref)
            for t, sample, state in run]
    r = np.array(rows)
    t, tips, refs = r[:, 0], r[:, 1:3], r[:, 3:5]
    to_goal = np.linalg.norm(tips - goal, axis=1)
    outside = np.nonzero(to_goal >= 1e-3)[0]
    settle = t[outside[-1] + 1] if outside.size and outside[-1] + 1 < t.size else 0.0
    grid = np.linspace(0.0, path.p_max, int(path.p_max / 2e-4) + 1)
    table = np.array([path.tip_of_p(p) for p in grid])
    late = tips[t > 0.5 * end]
    nearest = grid[np.argmin(np.linalg.norm(late[:, None] - table[None], axis=2), axis=1)]
    moving = t <= end
    steady = (t >= end + 1.0) & (t <= end + 1.5)
    return {'reference_s': end, 'settle_s': settle,
            'overshoot_pct': max(0.0, nearest.max() - goal_p) / goal_p * 100,
            'rms_mm': float(np.sqrt(np.mean(np.sum((tips[moving] - refs[moving]) ** 2, 1))))
            * 1e3,
            'steady_mm': float(to_goal[steady].mean()) * 1e3}


def step_table() -> None:
    path = CurlPath(load_design())
    cases = [(f'closure {c:.2f}', c) for c in (0.25, 0.5, 0.75, 1.0)]
    cases += [(f'wrap {d * 1e3:.0f} mm (c={path.wrap_closure(d):.3f})', path.wrap_closure(d))
              for d in (0.02, 0.03, 0.04, 0.05, 0.06)]
    print('## Step responses (in-process GraspLoop + GripperPlant, 1 kHz, paper gains)\n')
    print('| step | reference (s) | settling <1 mm (s) | overshoot (%) | RMS tracking (mm) '
          '| steady-state (mm) |')
    print('|---|---|---|---|---|---|')
    for name, closure in cases:
        m = step_response(path, closure)
        print(f"| {name} | {m['reference_s']:.2f} | {m['settle_s']:.2f} | "
              f"{m['overshoot_pct']:.2f} | {m['rms_mm']:.2f} | {m['steady_mm']:.3f} |")


# --- part 2: the node's loop rate ------------------------------------------------------------
def _start(exe: str, *files: Path, params: tuple[str, ...] = ()) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'logspiral_ros', exe, '--ros-args']
    for f in files:
        cmd += ['--params-file', str(f)]
    for p in params:
        cmd += ['-p', p]
    return subprocess.Popen(cmd, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def measure_rate(rate: float, seconds: float, workdir: Path) -> dict[str, float]:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    override = workdir / f'driver_{rate:.0f}.yaml'
    override.write_text('/**/gm6020_driver:\n  ros__parameters:\n'
                        f'    channel: bench-{os.getpid()}-{rate:.0f}\n'
                        f'    publish_rate_hz: {rate}\n    sim:\n      load: gripper\n')
    procs = [_start('driver', ROOT / 'config/driver_sim.yaml', override),
             _start('kinematics', ROOT / 'config/kinematics.yaml'),
             _start('controller', ROOT / 'config/controller.yaml',
                    params=(f'control_rate_hz:={rate}',))]
    stamps, diags, lock = [], [], threading.Lock()
    node = rclpy.create_node(f'bench_control_{rate:.0f}')

    def on_cmd(msg):
        with lock:
            stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def on_diag(msg):
        for s in msg.status:
            if s.name.startswith('smc_controller'):
                diags.append({kv.key: kv.value for kv in s.values})
    node.create_subscription(JointState, 'motor/command', on_cmd, 1000)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    pub = node.create_publisher(Float64, 'grasp/closure', 10)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 60.0
        while len(stamps) < 200 and time.monotonic() < deadline:   # started commanding
            executor.spin_once(timeout_sec=0.05)
        with lock:
            stamps.clear()
        pub.publish(Float64(data=0.6))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)
    s = np.sort(np.array(stamps))
    periods = np.diff(s) * 1e3
    last = diags[-1] if diags else {}
    return {'rate': rate, 'achieved_hz': (s.size - 1) / (s[-1] - s[0]),
            'p50': np.percentile(periods, 50), 'p99': np.percentile(periods, 99),
            'age50': float(last.get('feedback_age_p50_ms', 'nan')),
            'age99': float(last.get('feedback_age_p99_ms', 'nan')),
            'cpu50': float(last.get('latency_p50_ms', 'nan')),
            'cpu99': float(last.get('latency_p99_ms', 'nan'))}


def rate_table(seconds: float) -> None:
    import rclpy
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(50 + os.getpid() % 50))
    rclpy.init()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rows = [measure_rate(r, seconds, Path(tmp)) for r in (500.0, 1000.0)]
    finally:
        rclpy.try_shutdown()
    print(f'\n## Controller node loop (3 processes, {seconds:g} s during a closure step)\n')
    print('| target (Hz) | achieved (Hz) | period p50 (ms) | period p99 (ms) | feedback age '
          'p50/p99 (ms) | callback p50/p99 (ms) |')
    print('|---|---|---|---|---|---|')
    for m in rows:
        print(f"| {m['rate']:.0f} | {m['achieved_hz']:.0f} | {m['p50']:.2f} | {m['p99']:.2f} | "
              f"{m['age50']:.2f} / {m['age99']:.2f} | {m['cpu50']:.2f} / {m['cpu99']:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--skip-steps', action='store_true')
    ap.add_argument('--skip-rate', action='store_true')
    args = ap.parse_args()
    if not args.skip_steps:
        step_table()
    if not args.skip_rate:
        rate_table(args.seconds)


if __name__ == '__main__':
    main()
