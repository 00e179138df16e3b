"""``replay``: publish a bag's messages with their recorded timing.

    replay BAG [--rate F] [--topics PATTERN ...] [--loop] [--start-offset S]
               [--namespace NS] [--wait-for-subscribers] [--wait-timeout S] [--info]
               [--ros-args ...]

Serialized bytes are published as stored, on a monotonic-clock schedule with one origin
(no cumulative sleeps). QoS from the bag's offered profiles: reliable / transient-local when
every recorded publisher offered it (``robot_description`` is latched again). A bag that was
not closed (kill -9) is recovered first (tools/bag.py: recover_bag); a damaged file plays
what could be recovered, after one line on stderr saying how much was lost.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.rosbag2 import ReaderError

from logspiral_ros.ros.runtime import (
    ends_on_signal, ignore_late_signals, init_unless_signalled, quiet_repeat_signals,
    spin_quietly, split_args)
from logspiral_ros.tools.bag import (
    BagSummary, bag_summary, play_schedule, read_raw, reconcile_qos, select)
from logspiral_ros.tools.bag_ros import message_class, rclpy_qos
from logspiral_ros.tools.cli import OneLineParser

REPLAY_DEPTH = 1000  # reliable queue that absorbs a slow subscriber at 1 kHz
RATE_RANGE = (1e-3, 1e3)         # time factor: 1000x slower .. 1000x faster
START_OFFSET_MAX_S = 1e9         # ~31 years: anything finite a bag can span
WAIT_TIMEOUT_MAX_S = 3600.0


class BagPlayer(Node):
    """Publishers for the chosen topics of one bag; ``play()`` runs the schedule."""

    def __init__(self, bag: str | Path, topics: list[str] | None = None,
                 namespace: str = '') -> None:
        super().__init__('bag_player')
        self.bag = Path(bag)
        self.summary: BagSummary = bag_summary(self.bag)
        self._patterns = topics
        prefix = '/' + namespace.strip('/') if namespace.strip('/') else ''
        self._pubs = {}
        for topic in select(self.summary.topics, topics):
            info = self.summary.topics[topic]
            try:
                cls = message_class(info.msgtype)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f'{topic}: type {info.msgtype} not importable')
                continue
            choice = reconcile_qos(info.offered_qos, REPLAY_DEPTH)
            if choice.transient_local:
                choice = choice._replace(depth=1)  # latched: the last value only
            self._pubs[topic] = self.create_publisher(cls, prefix + topic, rclpy_qos(choice))
        self.published = 0
        self.stopped = threading.Event()    # set when the executor ends (a signal)

    @property
    def topics(self) -> list[str]:
        return sorted(self._pubs)

    def wait_for_subscribers(self, timeout_s: float) -> bool:
        """Until every publisher is matched by at least one subscription."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and rclpy.ok(context=self.context):
            if all(p.get_subscription_count() > 0 for p in self._pubs.values()):
                return True
            time.sleep(0.01)  # polling the graph; the condition is what we wait for
        return False

    def play(self, rate: float = 1.0, start_offset_s: float = 0.0, loop: bool = False) -> int:
        """Publish on schedule; returns the number of messages published."""
        origin = None
        while rclpy.ok(context=self.context):
            last = 0.0
            schedule = play_schedule(read_raw(self.bag, list(self._pubs)), rate, start_offset_s)
            for offset, msg in schedule:
                if origin is None:  # after the bag is open: opening takes ~0.1 s
                    origin = time.monotonic() - offset
                if self.stopped.wait(origin + offset - time.monotonic()):
                    break
                with ends_on_signal(self.context):   # a signal may end it mid-publish
                    self._pubs[msg.topic].publish(msg.data)
                    self.published += 1
                if not rclpy.ok(context=self.context):
                    break
                last = offset
            if not loop or origin is None:
                break
            origin += last
        return self.published

    def wait_acked(self, timeout_s: float = 2.0) -> None:
        """Give reliable subscribers the last messages before the process ends."""
        for pub in self._pubs.values():
            pub.wait_for_all_acked(Duration(seconds=timeout_s))


def _parse(argv: list[str]) -> argparse.Namespace:
    ap = OneLineParser(prog='replay', description=__doc__.split('\n')[0])
    ap.add_argument('bag')
    ap.add_argument('-r', '--rate', type=float, default=1.0,
                    help='time factor, > 0 (default %(default)s)')
    ap.add_argument('--topics', nargs='+', default=None, help='topic names or patterns')
    ap.add_argument('-l', '--loop', action='store_true')
    ap.add_argument('--start-offset', type=float, default=0.0,
                    help='s into the bag, >= 0 (default %(default)s)')
    ap.add_argument('--namespace', default='', help='prefix every topic with /NS')
    ap.add_argument('--wait-for-subscribers', action='store_true',
                    help='start once every topic has a subscriber')
    ap.add_argument('--wait-timeout', type=float, default=10.0, help='s, default 10')
    ap.add_argument('--info', action='store_true', help='print the bag summary and exit')
    opts = ap.parse_args(argv)
    low, high = RATE_RANGE
    if not low <= opts.rate <= high:
        ap.error(f'--rate must be in [{low:g}, {high:g}], got {opts.rate:g}')
    if not 0 <= opts.start_offset <= START_OFFSET_MAX_S:
        ap.error(f'--start-offset must be in [0, {START_OFFSET_MAX_S:g}] s, '
                 f'got {opts.start_offset:g}')
    if not 0 <= opts.wait_timeout <= WAIT_TIMEOUT_MAX_S:
        ap.error(f'--wait-timeout must be in [0, {WAIT_TIMEOUT_MAX_S:g}] s, '
                 f'got {opts.wait_timeout:g}')
    ap.check_namespace(opts.namespace)
    return opts


def print_info(summary: BagSummary) -> None:
    span = max(summary.end_ns - summary.start_ns, 0) / 1e9
    print(f'storage: {summary.storage}, duration: {span:.3f} s, '
          f'messages: {sum(t.count for t in summary.topics.values())}')
    for topic, t in sorted(summary.topics.items()):
        print(f'  {topic} [{t.msgtype}] {t.count}')


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    opts = _parse(split_args('replay', argv)[0])
    try:   # before rclpy: a bag that cannot be read is one line, nothing opened
        summary = bag_summary(opts.bag)
    except (OSError, ReaderError) as err:
        print(f'replay: {_one_line(err)}', file=sys.stderr)
        return 1
    if summary.damage:
        print(f'replay: warning: {summary.damage}', file=sys.stderr, flush=True)
    if opts.info:
        print_info(summary)
        return 0
    quiet_repeat_signals()          # Ctrl-C and launch's second SIGINT end the play
    if not init_unless_signalled(['replay'] + argv):
        print('replay: interrupted after 0 messages', flush=True)
        return 0
    player = executor = spinner = None
    try:
        with ends_on_signal():
            executor = SingleThreadedExecutor()
            player = BagPlayer(opts.bag, opts.topics, opts.namespace)
            executor.add_node(player)
            spinner = threading.Thread(
                target=lambda: (spin_quietly(executor), player.stopped.set()), daemon=True)
            spinner.start()
            _play(player, opts)
    except (OSError, ReaderError) as err:
        print(f'replay: {_one_line(err)}', file=sys.stderr)
        return 1
    finally:
        if executor is not None:
            executor.shutdown()  # stop the spinner before the node goes away
        if spinner is not None and spinner.is_alive():
            spinner.join(5)
        if player is not None:
            player.destroy_node()
        rclpy.try_shutdown()
        ignore_late_signals()
    return 0


def _play(player: BagPlayer, opts: argparse.Namespace) -> None:
    """Wait for subscribers if asked, play, say how it ended."""
    def running() -> bool:       # not ended by a signal (the spinner ends with it)
        return rclpy.ok(context=player.context) and not player.stopped.is_set()
    if opts.wait_for_subscribers and not player.wait_for_subscribers(opts.wait_timeout) \
            and running():
        print('replay: not every topic has a subscriber, playing anyway', file=sys.stderr)
    if running():
        print(f'replay: playing {len(player.topics)} topic(s) from {opts.bag}', flush=True)
        player.play(opts.rate, opts.start_offset, opts.loop)
    if not running():
        print(f'replay: interrupted after {player.published} messages', flush=True)
        return
    player.wait_acked()
    print(f'replay: done, {player.published} messages', flush=True)


def _one_line(err: Exception) -> str:
    return ' '.join(str(err).split())


if __name__ == '__main__':
    sys.exit(main())
