"""``record``: record the suite's topics to a rosbag2 bag (MCAP, or SQLite3 on request).

    record [-o BAG] [--storage mcap|sqlite3] [--topics PATTERN ...] [--all] [--rosout]
           [--namespace NS] [--flush-period S] [--rescan-period S] [--queue-depth N]
           [--ros-args ...]

Default set: every topic under the namespace (``/`` when none) except ``/rosout`` and
``/parameter_events``, plus ``/diagnostics``; the graph is re-scanned so late publishers are
picked up. Subscriptions are raw (bytes stored as received), QoS matched to the publishers'
offers (transient-local captures ``robot_description``), offers stored in the bag.
Ctrl-C / SIGTERM closes the bag; see tools/bag.py for what a kill -9 keeps.
"""
from __future__ import annotations

import argparse
import fnmatch
import os
import sys
import time
from collections.abc import Sequence

from rclpy.node import Node
from rclpy.parameter import Parameter

from rosbags.rosbag2 import WriterError

from logspiral_ros.ros.runtime import run_nodes, split_args
from logspiral_ros.ros.params import Param, ParamError, check, declare
from logspiral_ros.tools.cli import OneLineParser
from logspiral_ros.tools.bag import BagWriter, reconcile_qos
from logspiral_ros.tools.bag_ros import bag_qos, message_class, rclpy_qos

INFRASTRUCTURE = ('/rosout', '/parameter_events')
PARAMS = (
    Param('output', '', 'bag directory to create (must not exist); empty: rosbag2_<time>'),
    Param('storage', 'mcap', 'bag storage', choices=('mcap', 'sqlite3')),
    Param('topics', [], 'fnmatch patterns; empty = the namespace default set',
          kind='str_list'),
    Param('all', False, 'record every topic'),
    Param('rosout', False, 'also record /rosout'),
    Param('namespace', '', 'the suite namespace the default set covers'),
    Param('flush_period_s', 0.5, 'bag flush period, bounds kill -9 loss', range=(0.01, 60.0)),
    Param('rescan_period_s', 1.0, 'graph re-scan period', range=(0.05, 60.0)),
    Param('queue_depth', 1000, 'subscription history depth', range=(1, 100000)),
)


def default_patterns(namespace: str, rosout: bool) -> list[str]:
    ns = '/' + namespace.strip('/')
    patterns = [ns.rstrip('/') + '/*', '/diagnostics']
    return patterns + (['/rosout'] if rosout else [])


def wanted(topic: str, patterns: Sequence[str], record_all: bool, rosout: bool) -> bool:
    if record_all:
        return True
    if topic in INFRASTRUCTURE and not (rosout and topic == '/rosout'):
        return topic in patterns  # only when named exactly
    if any(part.startswith('_') for part in topic.split('/')):
        return False  # hidden topics (actions, ros2cli daemons)
    return any(fnmatch.fnmatchcase(topic, p) for p in patterns)


class BagRecorder(Node):
    """Records topics to a bag; usable in-process (``close()`` when done) or via main()."""

    def __init__(self, output: str | None = None, **params) -> None:
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        if output is not None:
            overrides.append(Parameter('output', value=output))
        super().__init__('bag_recorder', parameter_overrides=overrides,
                         automatically_declare_parameters_from_overrides=True)
        p = declare(self, PARAMS)
        ns = p['namespace']
        topics = list(p['topics'])
        self._record_all = p['all']
        self._rosout = p['rosout']
        self._patterns = ([self._absolute(t, ns) for t in topics] if topics
                          else default_patterns(ns, self._rosout))
        self._depth = p['queue_depth']
        self._writer = BagWriter(p['output'] or time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S'),
                                 p['storage'])
        try:
            self.bag_path = self._writer.path
            self._subs = {}
            self._clock = self.get_clock()
            self._scan()
            self.create_timer(p['rescan_period_s'], self._scan)
            self.create_timer(p['flush_period_s'], self._writer.flush)
        except BaseException:
            # A signal (KeyboardInterrupt, or rclpy calls on the context it ended) before
            # the node is handed to run_nodes, whose clean-up would close the bag.
            self._writer.close()
            raise
        print(f'record: ready, writing {self.bag_path} ({p["storage"]}), '
              f'{len(self._subs)} topic(s)', flush=True)

    @staticmethod
    def _absolute(topic: str, ns: str) -> str:
        if topic.startswith('/'):
            return topic
        return '/' + '/'.join(x for x in (ns.strip('/'), topic) if x)

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return self._writer.counts()

    def _scan(self) -> None:
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or not wanted(topic, self._patterns, self._record_all,
                                                 self._rosout):
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if pubs:  # the offers decide the QoS: wait for a publisher
                self._subscribe(topic, types[0], pubs)

    def _subscribe(self, topic: str, msgtype: str, pubs) -> None:
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self._subs[topic] = None
            self.get_logger().warning(f'{topic}: type {msgtype} not importable, not recorded')
            return
        offers = [bag_qos(p.qos_profile) for p in pubs]
        conn = self._writer.add_topic(topic, msgtype, offers, str(pubs[0].topic_type_hash))
        choice = reconcile_qos(offers, self._depth)
        write, now = self._writer.write, self._clock.now

        def on_message(data: bytes) -> None:
            write(conn, now().nanoseconds, data)

        self._subs[topic] = self.create_subscription(cls, topic, on_message,
                                                     rclpy_qos(choice), raw=True)
        print(f'record: + {topic} [{msgtype}] reliable={choice.reliable} '
              f'transient_local={choice.transient_local}', flush=True)

    def close(self) -> None:
        """Stop recording and close the bag cleanly (idempotent)."""
        for sub in self._subs.values():
            if sub is not None:
                self.destroy_subscription(sub)
        self._subs = {k: None for k in self._subs}
        self._writer.close()


def _parse(argv: list[str]) -> argparse.Namespace:
    ap = OneLineParser(prog='record', description=__doc__.split('\n')[0])
    ap.add_argument('-o', '--output', default=None, help='bag directory (must not exist)')
    ap.add_argument('-s', '--storage', choices=('mcap', 'sqlite3'), default='mcap')
    ap.add_argument('--topics', nargs='+', default=None, help='topic names or patterns')
    ap.add_argument('-a', '--all', action='store_true', help='record every topic')
    ap.add_argument('--rosout', action='store_true', help='also record /rosout')
    ap.add_argument('--namespace', default='', help='suite namespace for the default set')
    ap.add_argument('--flush-period', type=float, default=0.5, help='s, default 0.5')
    ap.add_argument('--rescan-period', type=float, default=1.0, help='s, default 1.0')
    ap.add_argument('--queue-depth', type=int, default=1000)
    opts = ap.parse_args(argv)
    by_name = {p.name: p for p in PARAMS}
    for flag, name, value in (('--flush-period', 'flush_period_s', opts.flush_period),
                              ('--rescan-period', 'rescan_period_s', opts.rescan_period),
                              ('--queue-depth', 'queue_depth', opts.queue_depth)):
        try:
            check(by_name[name], value)
        except ParamError as err:
            ap.error(f'{flag}: {str(err).split(": ", 1)[1]}')
    if opts.output is not None and os.path.lexists(opts.output):
        ap.error(f'-o/--output: {opts.output!r} exists; give a directory to create')
    ap.check_namespace(opts.namespace)
    return opts


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    opts = _parse(split_args('record', argv)[0])
    chosen = {'topics': opts.topics} if opts.topics else {}

    def create():
        yield BagRecorder(
            output=opts.output, storage=opts.storage, **chosen, all=opts.all, rosout=opts.rosout,
            namespace=opts.namespace, flush_period_s=opts.flush_period,
            rescan_period_s=opts.rescan_period, queue_depth=opts.queue_depth)

    def close(recorder: BagRecorder) -> None:
        recorder.close()
        print(f'record: closed {recorder.bag_path}: {sum(recorder.counts.values())} '
              'messages', flush=True)

    # run_nodes: a signal that ends the context while the executor builds its wait set is
    # a clean exit too (rclpy raises RCLError there, not ExternalShutdownException)
    return run_nodes(create, 'record', ['record'] + argv, close,
                     config_errors=(ValueError, OSError, WriterError))


if __name__ == '__main__':
    sys.exit(main())
