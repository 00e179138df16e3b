"""Benchmark of gm6020_driver in sim mode (1 and 7 motors, 1 kHz feedback).

    .venv/bin/python bench/bench_driver.py [--seconds 5]

This process hosts the driver node with its emulator (interface sim, bare-rotor loads) and a
sniffer on the same virtual bus; a peer PROCESS subscribes motor/joint_states and publishes
motor/command at 200 Hz. Measured, side by side:
- feedback -> JointState: peer receive time minus header.stamp (= the frame's bus timestamp);
- command -> CAN frame: frame timestamp minus the command's header.stamp, matched by value;
- lost feedback: frames the emulator sent vs frames the driver received, JointStates received;
- CPU: per thread from /proc (emulator separate from the driver's threads).
Times are wall clock on one machine (time.time()), so cross-process differences are valid.
"""
from __future__ import annotations

import argparse
import bisect
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
KT = 0.741
RATE = 200.0


def effort_of(k: int) -> float:
    return 0.001 * (k % 200 + 1)     # unique raw counts (7.4 counts per step)


# --- peer process ---------------------------------------------------------------------
def peer(namespace: str, seconds: float, names: list[str]) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('bench_peer', namespace=namespace)
    latencies, sent, measuring = [], [], [False]

    def on_joint(m):
        if measuring[0]:
            latencies.append(time.time() - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))
    node.create_subscription(JointState, 'motor/joint_states', on_joint, 100)
    pub = node.create_publisher(JointState, 'motor/command', 10)
    count = [0]

    def send():
        if not measuring[0]:
            return
        msg = JointState(name=names, effort=[effort_of(count[0])] * len(names))
        now = time.time()
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int(now % 1 * 1e9)
        pub.publish(msg)
        sent.append((now, effort_of(count[0])))
        count[0] += 1
    node.create_timer(1.0 / RATE, send)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # discovery first: time only once the driver subscribes and publishes
    deadline = time.monotonic() + 20.0
    while (pub.get_subscription_count() == 0 or node.count_publishers('motor/joint_states') == 0) \
            and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for _ in range(20):
        executor.spin_once(timeout_sec=0.01)
    measuring[0] = True
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    print(json.dumps({'latencies': latencies, 'sent': sent, 'seconds': seconds}))
    node.destroy_node()
    rclpy.try_shutdown()


# --- host ---------------------------------------------------------------------------
def thread_cpu(tid: int | None) -> float:
    if tid is None:
        return 0.0
    fields = Path(f'/proc/self/task/{tid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def process_cpu() -> float:
    t = os.times()
    return t.user + t.system


def run(n_motors: int, seconds: float) -> dict:
    import can
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from logspiral_ros.hardware import gm6020
    from logspiral_ros.nodes.driver import DriverNode
    ids = list(range(1, n_motors + 1))
    names = [f'm{i}' for i in ids]
    channel, namespace = f'bench-{n_motors}', f'/bench{n_motors}'
    context = rclpy.context.Context()
    rclpy.init(context=context)
    sniffer = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    node = DriverNode(context=context, namespace=namespace, parameter_overrides=[
        Parameter('interface', value='sim'), Parameter('channel', value=channel),
        Parameter('sim.load', value='inertia'), Parameter('motor.ids', value=ids),
        Parameter('motor.names', value=names), Parameter('motor.directions', value=[1] * n_motors),
        Parameter('motor.zero_offsets_rad', value=[0.0] * n_motors),
        Parameter('publish_rate_hz', value=1000.0), Parameter('command_timeout_s', value=0.5)])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    frames: dict[int, list[float]] = {}
    stop = threading.Event()
    sniff_tid = []

    def sniff():
        sniff_tid.append(threading.get_native_id())
        while not stop.is_set():
            msg = sniffer.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == 0x1FE:
                raw = gm6020.decode_command(0x1FE, msg.data)[1][1]
                frames.setdefault(raw, []).append(msg.timestamp)
    sniff_thread = threading.Thread(target=sniff, daemon=True)
    sniff_thread.start()
    time.sleep(1.0)   # warm-up: discovery, emulator running
    emu, drv = node.rig.emulator, node.driver
    cpu0 = (process_cpu(), thread_cpu(emu.native_id), thread_cpu(drv.canbus.native_id),
            thread_cpu(sniff_tid[0]))
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, __file__, '--peer', namespace, str(seconds),
                          ','.join(names)], capture_output=True, text=True, env=os.environ,
                         check=True)
    wall = time.monotonic() - t0
    cpu1 = (process_cpu(), thread_cpu(emu.native_id), thread_cpu(drv.canbus.native_id),
            thread_cpu(sniff_tid[0]))
    result = json.loads(out.stdout)
    stop.set()
    sniff_thread.join()
    emu.stop()            # then every frame sent must have been received
    time.sleep(0.1)
    fb, rx = emu.feedback_sent, drv.canbus.stats.rx_frames
    executor.shutdown()
    node.stop_output()
    node.destroy_node()
    rclpy.try_shutdown(context=context)
    sniffer.shutdown()
    cmd_lat = []
    for stamp, effort in result['sent']:
        raw = round(effort / KT / 3 * 16384)
        times = sorted(frames.get(raw, []))
        i = bisect.bisect_left(times, stamp)
        if i < len(times) and times[i] - stamp < 0.5:   # the value repeats after 1 s
            cmd_lat.append(times[i] - stamp)
    fb_lat = np.array(result['latencies']) * 1e3
    cmd_lat = np.array(cmd_lat) * 1e3
    d = [a - b for a, b in zip(cpu1, cpu0)]
    return {
        'motors': n_motors, 'wall_s': wall, 'feedback_hz': fb / emu.time / n_motors,
        'lost_frames': fb - rx, 'joint_states_hz': len(fb_lat) / result['seconds'],
        'fb_median_ms': float(np.median(fb_lat)), 'fb_p99_ms': float(np.percentile(fb_lat, 99)),
        'cmd_n': len(cmd_lat), 'cmd_sent': len(result['sent']),
        'cmd_median_ms': float(np.median(cmd_lat)), 'cmd_p99_ms': float(np.percentile(cmd_lat, 99)),
        'cpu_process_pct': 100 * d[0] / wall, 'cpu_emulator_pct': 100 * d[1] / wall,
        'cpu_rx_thread_pct': 100 * d[2] / wall,
        'cpu_driver_pct': 100 * (d[0] - d[1] - d[3]) / wall,
    }


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == '--peer':
        peer(sys.argv[2], float(sys.argv[3]), sys.argv[4].split(','))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=5.0)
    args = parser.parse_args()
    rows = [run(n, args.seconds) for n in (1, 7)]
    print(f"{'motors':>6} {'fb Hz/motor':>11} {'lost':>5} {'JS/s':>8} "
          f"{'fb->JS med/p99 ms':>18} {'cmd->CAN med/p99 ms':>20} "
          f"{'CPU driver %':>12} {'CPU emu %':>9} {'CPU proc %':>10}")
    for r in rows:
        print(f"{r['motors']:>6} {r['feedback_hz']:>11.1f} {r['lost_frames']:>5} "
              f"{r['joint_states_hz']:>8.1f} {r['fb_median_ms']:>8.3f} /{r['fb_p99_ms']:>7.3f} "
              f"{r['cmd_median_ms']:>10.3f} /{r['cmd_p99_ms']:>7.3f} "
              f"{r['cpu_driver_pct']:>12.1f} {r['cpu_emulator_pct']:>9.1f} "
              f"{r['cpu_process_pct']:>10.1f}")
    print(f"(commands matched: {rows[0]['cmd_n']}/{rows[0]['cmd_sent']}, "
          f"{rows[1]['cmd_n']}/{rows[1]['cmd_sent']}; JS/s: JointStates/s at the peer, goal 1000; "
          "'CPU driver' = process minus emulator and sniffer threads, incl. the rclpy executor)")


if __name__ == '__main__':
    main()
