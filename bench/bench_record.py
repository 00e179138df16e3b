"""Recorder throughput: N topics of 18-joint JointState at 1 kHz each, `record` in a subprocess.

    .venv/bin/python bench/bench_record.py [--seconds 3] [--topics 1 2 4 8]

Prints, per storage and topic count: messages sent, recorded, lost, and the recorder's CPU
(user+sys of the recorder from the first message to the end of draining, start-up excluded,
divided by the publishing time; 100 % = one core).
"""
from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from logspiral_ros.tools.bag import bag_summary, read_metadata  # noqa: E402


def _cpu_s(pid: int) -> float:
    """user + system CPU seconds of a running process."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run(node, storage: str, n_topics: int, seconds: float, tmp: Path) -> tuple:
    bag = tmp / f'{storage}_{n_topics}'
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED='1')
    ns = f'b{storage[0]}{n_topics}'
    pubs = [node.create_publisher(JointState, f'/{ns}/motor{i}/joint_states',
                                  QoSProfile(depth=5000)) for i in range(n_topics)]
    proc = subprocess.Popen([sys.executable, '-m', 'logspiral_ros', 'record', '-o', str(bag),
                             '--namespace', ns, '--rescan-period', '0.1',
                             '--storage', storage], env=env, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while any(p.get_subscription_count() == 0 for p in pubs):
        if time.monotonic() > deadline:
            raise RuntimeError('recorder did not subscribe')
        time.sleep(0.01)
    msg = JointState(name=[f'joint_{k}' for k in range(18)], position=[0.1] * 18,
                     velocity=[0.2] * 18, effort=[0.3] * 18)
    ticks = int(seconds * 1000)
    cpu0 = _cpu_s(proc.pid)  # start-up (imports, typestore) excluded
    t0 = time.monotonic()
    for k in range(ticks):
        delay = t0 + k * 1e-3 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for p in pubs:
            p.publish(msg)
    publish_s = time.monotonic() - t0
    sent = ticks * n_topics
    # Let it drain (the snapshot counts stop growing), then stop it cleanly.
    last, still = -1, 0
    while still < 4:
        time.sleep(0.5)
        count = (read_metadata(bag) or {}).get('rosbag2_bagfile_information', {}).get(
            'message_count', 0)
        still = still + 1 if count == last else 0
        last = count
    cpu = _cpu_s(proc.pid) - cpu0
    proc.send_signal(signal.SIGINT)
    proc.wait(30)
    recorded = sum(t.count for t in bag_summary(bag).topics.values())
    for p in pubs:
        node.destroy_publisher(p)
    return storage, n_topics, sent, recorded, sent - recorded, publish_s, cpu


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=3.0)
    ap.add_argument('--topics', type=int, nargs='+', default=[1, 2, 4, 8])
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(1, 101)))
    rclpy.init()
    node = rclpy.create_node('bench_record_publisher')
    print(f'{"storage":>8} {"topics":>6} {"sent":>7} {"recorded":>8} {"lost":>5} '
          f'{"sent/s":>7} {"rec. CPU s":>10} {"CPU %":>6} {"us/msg":>7}')
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.topics:
            for storage in ('mcap', 'sqlite3'):
                ex, n_t, sent, rec, lost, pub_s, cpu = run(node, storage, n, args.seconds,
                                                           Path(tmp))
                print(f'{ex:>8} {n_t:>6} {sent:>7} {rec:>8} {lost:>5} {sent / pub_s:>7.0f} '
                      f'{cpu:>10.2f} {100 * cpu / pub_s:>6.0f} {1e6 * cpu / sent:>7.1f}',
                      flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
