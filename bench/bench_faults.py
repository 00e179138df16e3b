"""A held grasp under faults, through the ROS processes (the README's fault table).

Per run: the simulated suite (as the demo starts it) with the movable 40 mm object, closure
1.0, wait until ``sim/grasp`` reports it held and the controller holds it (contact detected),
hold 1 s, inject the fault, then 3 s later
ask the simulator whether the object is still held. Faults:

- pause-gripper: the driver + controller process (fast path) stopped 0.2 s (SIGSTOP/SIGCONT);
  the simulated rig lives in that process, so the simulated world pauses with it;
- pause-controller: topics wiring, the controller process alone stopped 0.2 s (the driver's
  command timeout zeroes the motor after 0.1 s);
- restart-controller: topics wiring, the controller ended (SIGINT) and started again: the
  new one finds the motor holding a tension above the free model and re-acquires the hold,
  if the driver still applies it (its command_timeout_s, 0.1 s by default, zeroes first);
- restart-controller-5s: the same with the driver's command_timeout_s at 5 s.

    python bench/bench_faults.py [--runs 5] [--faults pause-gripper ...]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from logspiral_ros.model.design import load_design  # noqa: E402
from logspiral_ros.sim.grasp import level_pitch, place_on_top  # noqa: E402
from logspiral_ros.tools import demo  # noqa: E402

FAULTS = {'pause-gripper': 'local', 'pause-controller': 'topics',
          'restart-controller': 'topics', 'restart-controller-5s': 'topics'}
# the driver's command timeout (s): how long the motor keeps the last command without one
COMMAND_TIMEOUT = {'restart-controller-5s': 5.0}


class Probe:
    def __init__(self, node) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from std_msgs.msg import Float64, String
        self.grasp: dict = {}
        self.status: dict = {}
        node.create_subscription(String, f'/{demo.NAMESPACE}/sim/grasp',
                                 lambda m: setattr(self, 'grasp', json.loads(m.data)), 10)
        node.create_subscription(String, f'/{demo.NAMESPACE}/grasp/status',
                                 lambda m: setattr(self, 'status', json.loads(m.data)),
                                 QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.closure = node.create_publisher(Float64, f'/{demo.NAMESPACE}/grasp/closure', 10)
        self.Float64 = Float64


def _spin(executor, seconds: float, until=lambda: False) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
        if until():
            return True
    return until()


def _inject(fault: str, suite: list[subprocess.Popen]) -> None:
    target = suite[0] if fault == 'pause-gripper' else suite[1]
    if fault.startswith('pause'):
        target.send_signal(signal.SIGSTOP)
        time.sleep(0.2)                      # the fault's length
        target.send_signal(signal.SIGCONT)
        return
    demo._stop(target)
    suite[1] = demo._spawn('controller', *demo.ros_args('controller'))


def one_run(fault: str, executor, probe: Probe) -> tuple[bool, bool, int]:
    """(held before the fault, held 3 s after it, contacts then)."""
    design = load_design()
    cylinder = place_on_top(design, 0.04)
    timeout = COMMAND_TIMEOUT.get(fault, 0.1)
    suite = demo.spawn_suite(['-p', f'command_timeout_s:={timeout!r}',
                              '-p', 'sim.object_diameter_m:=0.04',
                              '-p', f'sim.object_mass_kg:={cylinder.mass!r}',
                              '-p', f'sim.mount_pitch_rad:={level_pitch(design)!r}'],
                             FAULTS[fault])
    try:
        probe.grasp, probe.status = {}, {}
        started = lambda: probe.grasp and probe.status.get('running') \
            and probe.closure.get_subscription_count() > 0  # noqa: E731
        if not _spin(executor, 60.0, started):
            raise RuntimeError('the suite did not start commanding')
        probe.closure.publish(probe.Float64(data=1.0))
        # a hold: the simulator says held and the controller has detected the contact
        before = _spin(executor, 10.0, lambda: probe.grasp.get('held', False)
                       and probe.status.get('holding_n') is not None)
        _spin(executor, 1.0)
        _inject(fault, suite)
        probe.grasp = {}                     # only what the simulator says after the fault
        _spin(executor, 3.0)
        return before, bool(probe.grasp.get('held')), int(probe.grasp.get('contacts', 0))
    finally:
        for proc in reversed(suite):
            demo._stop(proc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=5)
    ap.add_argument('--faults', nargs='+', choices=list(FAULTS), default=list(FAULTS))
    args = ap.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init()
    node = rclpy.create_node('bench_faults')
    probe = Probe(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    rows = {}
    try:
        for fault in args.faults:
            runs = [one_run(fault, executor, probe) for _ in range(args.runs)]
            rows[fault] = runs
            print(f'{fault}: {runs}', file=sys.stderr, flush=True)
    finally:
        rclpy.try_shutdown()
    print('\n| fault (40 mm object held) | wiring | held before | still held 3 s after |')
    print('|---|---|---|---|')
    for fault, runs in rows.items():
        before = [r for r in runs if r[0]]
        print(f'| {fault} | {FAULTS[fault]} | {len(before)}/{len(runs)} | '
              f'{sum(r[1] for r in before)}/{len(before)} |')


if __name__ == '__main__':
    main()
