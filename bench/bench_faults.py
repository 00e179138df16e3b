"""A held grasp under faults, through the ROS processes (the README's fault table).

Per run: the simulated suite (as the demo starts it: the rig in a process of its own) with
the movable 40 mm object, closure 1.0, wait until ``sim/grasp`` reports it held and the
controller holds it (contact detected), hold 1 s, inject the fault, then 3 s after it
(after the restarted process is running again, for a restart) ask the simulator whether
the object is still held. Faults:

- pause-gripper: the driver + controller process (fast path) stopped 0.2 s (SIGSTOP/SIGCONT)
  while the simulated world goes on (no frames: the motor keeps its last command);
- pause-controller: topics wiring, the controller process alone stopped 0.2 s (the driver's
  command timeout zeroes the motor after 0.1 s);
- restart-controller: topics wiring, the controller ended (SIGINT) and started again: the
  new one finds the motor holding a tension above the free model and re-acquires the hold,
  if the driver still applies it (its command_timeout_s, 0.1 s by default, zeroes first);
- restart-controller-5s: the same with the driver's command_timeout_s at 5 s;
- restart-driver: the driver + controller process (fast path) ended (SIGINT: it zeroes the
  motor on the way out) and started again;
- kill-driver: the same process killed (SIGKILL: no zeros, the motor keeps the last command
  until the new driver's first frames) and started again;
- pause-world-closing: not on a hold but 0.5 s into the closing (the object being scooped,
  no contact yet), the world's process (the rig node's child) stopped 0.3 s (the simulated
  world stands still: no
  frames, the driver's feedback timeout, then the turn count guessed across the gap); held
  = held 3 s after the controller detected the contact (or 10 s after the fault).

    python bench/bench_faults.py [--runs 5] [--faults pause-gripper ...] [--closing-at 0.5]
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
from logspiral_ros.tools import demo  # noqa: E402

FAULTS = {'pause-gripper': 'local', 'pause-controller': 'topics',
          'restart-controller': 'topics', 'restart-controller-5s': 'topics',
          'restart-driver': 'local', 'kill-driver': 'local', 'pause-world-closing': 'local'}
WORLD_PAUSE = 0.3      # s the world's process is stopped by pause-world-closing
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


def _world_pid(rig: subprocess.Popen) -> int:
    """The rig node's child: the world's process (motors, plant, socket)."""
    kids = []
    for task in os.listdir(f'/proc/{rig.pid}/task'):
        with open(f'/proc/{rig.pid}/task/{task}/children') as f:
            kids += [int(k) for k in f.read().split()]
    if len(kids) != 1:
        raise RuntimeError(f'the rig has {len(kids)} child processes, not its world alone')
    return kids[0]


def _inject(fault: str, suite: list[subprocess.Popen], driver_args: list[str]) -> None:
    # suite: rig, then the driver + controller process (local) or driver, controller
    closing = fault == 'pause-world-closing'
    index = 0 if closing else 1 if FAULTS[fault] == 'local' else 2
    target = suite[index]
    if fault.startswith('pause'):
        pid = _world_pid(target) if closing else target.pid
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(WORLD_PAUSE if closing else 0.2)   # the fault's length
        finally:                                          # also on Ctrl-C: never left stopped
            os.kill(pid, signal.SIGCONT)
        return
    if fault == 'kill-driver':
        target.kill()
        target.wait()
    else:
        demo._stop(target)
    suite[index] = demo.spawn_gripper(driver_args, 'local')[0] if index == 1 else \
        demo._spawn('controller', *demo.ros_args('controller'))


def one_run(fault: str, executor, probe: Probe,
            closing_at: float = 0.5) -> tuple[bool, bool, int]:
    """(held before the fault, held 3 s after it, contacts then); pause-world-closing:
    (held after it, still held 3 s on, contacts then), the pause ``closing_at`` s into
    the closing."""
    timeout = COMMAND_TIMEOUT.get(fault, 0.1)
    driver_args = ['-p', f'command_timeout_s:={timeout!r}']
    suite = demo.spawn_suite(demo.object_args(load_design(), 0.04), driver_args, FAULTS[fault])
    try:
        probe.grasp, probe.status = {}, {}
        started = lambda: probe.grasp and probe.status.get('running') \
            and probe.closure.get_subscription_count() > 0  # noqa: E731
        if not _spin(executor, 60.0, started):
            raise RuntimeError('the suite did not start commanding')
        probe.closure.publish(probe.Float64(data=1.0))
        # a hold: the simulator says held and the controller has detected the contact
        holding = lambda: probe.grasp.get('held', False) \
            and probe.status.get('holding_n') is not None  # noqa: E731
        if fault == 'pause-world-closing':
            _spin(executor, closing_at)
            _inject(fault, suite, driver_args)
            before = _spin(executor, 10.0, holding)
            probe.grasp = {}
            _spin(executor, 3.0)
            return before, bool(probe.grasp.get('held')), int(probe.grasp.get('contacts', 0))
        before = _spin(executor, 10.0, holding)
        _spin(executor, 1.0)
        _inject(fault, suite, driver_args)
        probe.grasp, probe.status = {}, {}   # only what is said after the fault
        if 'restart' in fault or 'kill' in fault:   # from when the new process commands
            _spin(executor, 60.0, lambda: probe.status.get('running'))
        _spin(executor, 3.0)
        return before, bool(probe.grasp.get('held')), int(probe.grasp.get('contacts', 0))
    finally:
        for proc in reversed(suite):
            demo._stop(proc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=5)
    ap.add_argument('--faults', nargs='+', choices=list(FAULTS), default=list(FAULTS))
    ap.add_argument('--closing-at', type=float, default=0.5,
                    help='s into the closing that pause-world-closing stops the world')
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
            runs = [one_run(fault, executor, probe, args.closing_at) for _ in range(args.runs)]
            rows[fault] = runs
            print(f'{fault}: {runs}', file=sys.stderr, flush=True)
    finally:
        rclpy.try_shutdown()
    print('\n| fault (40 mm object held) | wiring | held before | still held 3 s after |')
    print('|---|---|---|---|')
    for fault, runs in rows.items():
        if fault == 'pause-world-closing':   # held after the fault, then 3 s on
            print(f'| {fault} | {FAULTS[fault]} | (closing) | '
                  f'{sum(r[0] and r[1] for r in runs)}/{len(runs)} |')
            continue
        before = [r for r in runs if r[0]]
        print(f'| {fault} | {FAULTS[fault]} | {len(before)}/{len(runs)} | '
              f'{sum(r[1] for r in before)}/{len(before)} |')


if __name__ == '__main__':
    main()
