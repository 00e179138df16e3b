"""Grasp control benchmark: step responses in-process, and the same steps through the nodes.

Part 1 (in-process, deterministic): GraspLoop + GripperPlant at 1 kHz, GM6020 encoder and
speed quantisation on the feedback, one period of command delay, the paper's gains.
Per closure step 0 -> c and per object diameter (wrap closure): reference duration,
settling time (true tip within 1 mm of the goal for good, from the command), overshoot
along the path, RMS tracking error during the reference, steady-state error (mean over
1.0-1.5 s after the reference ends). "True" = FK of the plant's joints. Then the closure
0.50 step with the samples reaching the loop 0-200 ms late (stamped when taken): what a
queue between the motor and the loop does to it.

Part 2 (cross-process, this machine): the closure steps through the real nodes on the fast
path (sim_rig, driver + controller in one process, kinematics; a fresh suite per step; the
defaults: the world under SCHED_FIFO 49 and the loop at 50 where allowed, as a real motor
keeps its rate; commanded once the world reports real time):
true tip = FK of sim/joint_states at 200 Hz (stamped when the plant state was computed),
reference = grasp/reference_tip at 200 Hz (stamped with its motor sample), interpolated at
the truth's stamps; the same metrics beside the in-process ones, the controller's longest
update period, and the world's lag the rig lost during the step (its /diagnostics: a rig
behind real time by more than MAX_LAG jumps its clock, the plant does not move meanwhile,
so the reference runs ahead of it). (The loop's rate beside the bare-rclpy floor is
bench_loop.py.)

    python bench/bench_control.py [--skip-steps] [--skip-nodes]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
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


def step_response(path: CurlPath, closure: float, delay: int = 0) -> dict[str, float]:
    """Part 1's metrics (and the motor's angle range), the feedback ``delay`` periods late."""
    design = path.design
    end, run = closed_loop.step_response(path, closure, h=H,      # paper gains (defaults)
                                         feedback_delay=delay)
    rows, ref = [], None
    for t, sample, state in run:
        ref = ref if sample is None else sample.tip_ref    # None: the loop held (no step)
        rows.append((t, *batch_tip(design, state.q[None])[0], *ref, state.motor_angle))
    r = np.array(rows)
    return dict(metrics(path, closure, end, r[:, 0], r[:, 1:3], r[:, 3:5]),
                motor_min=r[:, 5].min(), motor_max=r[:, 5].max())


def metrics(path: CurlPath, closure: float, end: float, t: np.ndarray, tips: np.ndarray,
            refs: np.ndarray) -> dict[str, float]:
    """From the true tips and the reference at times t (s from the step's first period)."""
    goal_p = closure * path.p_max
    goal = path.tip_of_p(goal_p)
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


def _cases(path: CurlPath) -> list[tuple[str, float]]:
    cases = [(f'closure {c:.2f}', c) for c in (0.25, 0.5, 0.75, 1.0)]
    return cases + [(f'wrap {d * 1e3:.0f} mm (c={path.wrap_closure(d):.3f})',
                     path.wrap_closure(d)) for d in (0.02, 0.03, 0.04, 0.05, 0.06)]


def step_table() -> None:
    path = CurlPath(load_design())
    cases = _cases(path)
    print('## Step responses (in-process GraspLoop + GripperPlant, 1 kHz, paper gains)\n')
    print('| step | reference (s) | settling <1 mm (s) | overshoot (%) | RMS tracking (mm) '
          '| steady-state (mm) |')
    print('|---|---|---|---|---|---|')
    for name, closure in cases:
        m = step_response(path, closure)
        print(f"| {name} | {m['reference_s']:.2f} | {m['settle_s']:.2f} | "
              f"{m['overshoot_pct']:.2f} | {m['rms_mm']:.2f} | {m['steady_mm']:.3f} |")


DELAYS_MS = (0, 5, 10, 20, 50, 100, 200)


def delay_table() -> None:
    path = CurlPath(load_design())
    print('\n## Closure 0.50 on late feedback (in-process as above, the samples D ms old)\n')
    print('| feedback delay (ms) | RMS tracking (mm) | settling <1 mm (s) | steady-state (mm) '
          '| motor angle min / max (rad) |')
    print('|---|---|---|---|---|')
    for delay in DELAYS_MS:
        m = step_response(path, 0.5, round(delay * 1e-3 / H))
        settle = f"{m['settle_s']:.2f}" if m['steady_mm'] < 1.0 else '-'
        print(f"| {delay} | {m['rms_mm']:.2f} | {settle} | {m['steady_mm']:.3f} | "
              f"{m['motor_min']:.2f} / {m['motor_max']:.2f} |")


# --- part 2: the same steps through the real nodes on the fast path ------------------------
# Everything at its defaults: the simulated world (emulated motor + plant) under SCHED_FIFO
# 49 and the loop's CAN thread at 50 where allowed. Without the rtprio to allow it both
# warn and run at normal priority: the table's "world lag lost" column says what that cost.


def _truth_and_reference(node, executor, design, closure: float, settle: float,
                         seconds: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Command ``closure`` from rest at straight and record ``seconds`` of the world's time
    (its clock lags the wall's when the rig is late); (truth rows t, x, y from
    sim/joint_states FK, reference rows t, x, y from grasp/reference_tip, the world's lag
    lost meanwhile (s), from the rig's /diagnostics: its stamps jumped, the plant did not;
    the 1 s windows that end after the command, so up to 1 s before it counts too; and the
    controller's longest update period (ms) over its last 4000 updates after the step)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PointStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, String
    from logspiral_ros.ros.msgs import stamp_seconds
    truth, refs, status, lost = [], [], {}, []

    def on_diagnostics(msg) -> None:
        for world in (s for s in msg.status if s.name.endswith(': simulated world')
                      and '/demo/' in s.hardware_id):     # this suite's rig only
            lost.append(float(next(v.value for v in world.values if v.key == 'lag_lost_ms'))
                        * 1e-3)
            status['real_time'] = world.level == DiagnosticStatus.OK
        for loop in (s for s in msg.status if s.name == 'smc_controller: loop'):
            values = {v.key: v.value for v in loop.values}
            status['period_max_ms'] = float(values.get('period_max_ms', 'nan'))
    subs = [node.create_subscription(JointState, '/demo/sim/joint_states', lambda m: truth.append(
                (stamp_seconds(m.header.stamp), *m.position)), 2000),   # FK after the run: a cheap
                                                            # callback keeps up at 200 Hz
            node.create_subscription(PointStamped, '/demo/grasp/reference_tip', lambda m: refs.append(
                (stamp_seconds(m.header.stamp), m.point.x, m.point.y)), 2000),
            node.create_subscription(String, '/demo/grasp/status',
                                     lambda m: status.update(running='"running": true' in m.data),
                                     10),
            # the kinematics process starts last (niced) and its start-up takes a core for
            # seconds: a step measured during it lost its truth samples (a rig starved)
            node.create_subscription(JointState, '/demo/joint_states',
                                     lambda m: status.update(estimating=True), 10),
            node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)]
    pub = node.create_publisher(Float64, '/demo/grasp/closure', 10)
    try:
        # and the world in real time: a suite starting on 2 cores holds the rig below it
        # for a while (lag lost: the reference would run ahead of a plant that did not move)
        _spin(executor, 60.0, lambda: status.get('running') and status.get('estimating')
              and status.get('real_time') and pub.get_subscription_count())
        _spin(executor, settle)                  # at rest at straight
        truth.clear(), refs.clear(), lost.clear()
        pub.publish(Float64(data=closure))
        _spin(executor, 4 * seconds, lambda: truth and truth[-1][0] - truth[0][0] >= seconds)
        during = len(lost)          # the 1 s windows so far, and the one that ends the step
        status.pop('period_max_ms', None)
        _spin(executor, 1.5, lambda: len(lost) > during and 'period_max_ms' in status)
    finally:
        for sub in subs:
            node.destroy_subscription(sub)
        node.destroy_publisher(pub)
    if not truth or truth[-1][0] - truth[0][0] < seconds:
        raise RuntimeError(f'sim/joint_states covered less than {seconds:.1f} s of the world')
    q = np.array(truth)
    return np.column_stack([q[:, 0], batch_tip(design, q[:, 1:])]), np.array(refs), \
        {'lost_ms': sum(lost) * 1e3, 'period_max_ms': status.get('period_max_ms', math.nan)}


def _spin(executor, seconds: float, until=lambda: False) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end and not until():
        executor.spin_once(timeout_sec=0.02)


def node_step(node, executor, path: CurlPath, closure: float) -> dict[str, float]:
    """The step through rig + driver/controller (fast path) + kinematics processes, from
    a fresh suite (the in-process step starts from the plant's initial rest too)."""
    from logspiral_ros.tools import demo
    end, _ = closed_loop.step_response(path, closure, h=H)
    suite = demo.spawn_suite(['-p', 'sim.joint_states_rate_hz:=200.0'],
                             ['-p', 'telemetry_rate_hz:=200.0'], 'local')
    try:
        # 0.5 s to spare: the reference may start a few tenths after the first truth sample
        truth, refs, extra = _truth_and_reference(node, executor, path.design, closure, 1.0,
                                                  end + 2.0)
    finally:
        for proc in reversed(suite):
            demo._stop(proc)
    t0 = _reference_start(path, closure, refs)
    t = truth[:, 0] - t0
    if t[-1] < end + 1.5:
        raise RuntimeError(f'sim/joint_states ended {end + 1.5 - t[-1]:.2f} s before the step did')
    inside = (t >= 0) & (t <= end + 1.5)
    t, tips = t[inside], truth[inside, 1:]
    ref = np.column_stack([np.interp(t, refs[:, 0] - t0, refs[:, k]) for k in (1, 2)])
    m = metrics(path, closure, end, t, tips, ref)
    m['start_mm'] = float(np.linalg.norm(tips[0] - ref[0])) * 1e3   # true tip off at rest
    m.update(extra)
    return m


def _reference_start(path: CurlPath, closure: float, refs: np.ndarray) -> float:
    """When the node's reference started: where it first passes 1 mm of path, less the
    time the in-process reference (the same quintic) takes to get there."""
    _, run = closed_loop.step_response(path, closure, h=H)
    rows = ((t, sample.p_ref) for t, sample, _ in run)
    _, p0 = next(rows)
    t_in = next(t for t, p_ref in rows if p_ref > p0 + 1e-3)
    p = path.project(refs[:, 1:])
    k = int(np.argmax(p > p[0] + 1e-3))
    if k == 0:
        raise RuntimeError('the reference did not move: the command was not taken')
    return float(np.interp(p[0] + 1e-3, p[k - 1:k + 1], refs[k - 1:k + 1, 0])) - t_in


def node_table() -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(50 + os.getpid() % 50))
    path = CurlPath(load_design())
    rclpy.init()
    node = rclpy.create_node('bench_control')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print('\n## The same steps through the nodes (sim_rig + driver/controller fast path + '
          'kinematics; truth = FK of sim/joint_states)\n')
    print('| step | RMS tracking, nodes (mm) | in-process (mm) | difference (mm) | settling '
          'nodes / in-process (s) | steady-state nodes (mm) | true tip off the reference at '
          'the command (mm) | world lag lost (ms) | longest update period (ms) |')
    print('|---|---|---|---|---|---|---|---|---|')
    try:
        for name, closure in _cases(path)[:4]:
            n = node_step(node, executor, path, closure)
            m = step_response(path, closure)
            print(f"| {name} | {n['rms_mm']:.2f} | {m['rms_mm']:.2f} | "
                  f"{n['rms_mm'] - m['rms_mm']:+.2f} | {n['settle_s']:.2f} / {m['settle_s']:.2f} "
                  f"| {n['steady_mm']:.3f} | {n['start_mm']:.2f} | {n['lost_ms']:.0f} "
                  f"| {n['period_max_ms']:.1f} |",
                  flush=True)
    finally:
        rclpy.try_shutdown()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--skip-steps', action='store_true')
    ap.add_argument('--skip-nodes', action='store_true')
    args = ap.parse_args()
    if not args.skip_steps:
        step_table()
        delay_table()
    if not args.skip_nodes:
        node_table()


if __name__ == '__main__':
    main()
