"""A recorded closed-loop run: every message the suite published is in the bag, equal.

The suite's nodes (sim driver on the gripper plant, kinematics, controller: the bringup
table) run in this process with every publisher counted, ``record`` runs in its own; the
controller curls the simulated gripper. Publishing is gated: nothing goes out before the
recorder has matched every publisher, nothing after the run ends, so the published
sequence per topic is known exactly and the bag must equal it.
"""
from __future__ import annotations

import collections
import json
import signal
import threading

import pytest
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from std_msgs.msg import Float64, String

from logspiral_ros.executables import BRINGUP
from logspiral_ros.nodes.bringup import node_class
from logspiral_ros.nodes.recorder import message_class
from ros_helpers import ROOT, sim_driver_file, snapshot_count, spinning
from test_record_replay import start, wait_for_count, wait_line, wait_until

pytestmark = pytest.mark.ros

NS = 'bagrun'


class Gate:
    """Wraps publishers: while open, a publish is serialized, kept and sent; while closed
    it is dropped (not sent). The lock makes closing atomic with respect to publishing."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.open = False
        self.sent: dict[str, list[bytes]] = collections.defaultdict(list)
        self.publishers = []

    def wrap(self, pub) -> None:
        inner, topic = pub.publish, pub.topic_name
        if topic in ('/rosout', '/parameter_events'):   # not recorded
            return

        def publish(msg) -> None:
            with self.lock:
                if self.open:
                    self.sent[topic].append(serialize_message(msg))
                    inner(msg)
        pub.publish = publish
        self.publishers.append(pub)

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.sent[topic])

    def last_status(self, topic: str) -> dict:
        with self.lock:
            data = self.sent[topic][-1] if self.sent[topic] else None
        return json.loads(deserialize_message(data, String).data) if data else {}


def _suite(context, tmp_path) -> list:
    config = ROOT / 'config'
    nodes = []
    for executable, _, target, files in BRINGUP:
        paths = [config / f for f in files]
        if executable == 'driver':
            paths += [config / 'driver_sim.yaml', sim_driver_file(tmp_path)]
        args = [a for p in paths for a in ('--params-file', str(p))]
        # topics wiring: every hop of the loop (motor/joint_states -> motor/command) is a
        # message the bag must hold, and the gate holds the loop until the recorder listens
        overrides = [Parameter('wiring', value='topics')] if executable == 'controller' else []
        nodes.append(node_class(target)(context=context, parameter_overrides=overrides,
                                        cli_args=['--ros-args', '-r', f'__ns:=/{NS}', *args]))
    return nodes


def _recorder_matched(node, gate: Gate) -> bool:
    for pub in gate.publishers:
        subs = node.get_subscriptions_info_by_topic(pub.topic_name)
        if not any(s.node_name == 'bag_recorder' for s in subs) \
                or pub.get_subscription_count() < len(subs):
            return False
    return True


def _bag_bytes(bag) -> tuple[dict[str, list[bytes]], dict[str, type]]:
    """Raw messages per topic, read with plain rosbags, and each topic's rclpy class."""
    out: dict[str, list[bytes]] = collections.defaultdict(list)
    with Reader(bag) as reader:
        types = {c.topic: message_class(c.msgtype) for c in reader.connections}
        for conn, _, data in reader.messages():
            out[conn.topic].append(bytes(data))
    return out, types


def test_every_message_of_a_closed_loop_run_is_in_the_bag(tmp_path, monkeypatch):
    gate = Gate()
    create = Node.create_publisher

    def gated(self, *args, **kwargs):    # every publisher, also those of the constructors
        pub = create(self, *args, **kwargs)
        gate.wrap(pub)
        return pub
    monkeypatch.setattr(Node, 'create_publisher', gated)
    context = rclpy.Context()
    rclpy.init(context=context)
    nodes = _suite(context, tmp_path)
    driver = nodes[0]
    commander = rclpy.create_node('commander', namespace=NS, context=context)
    closure = commander.create_publisher(Float64, 'grasp/closure', 10)
    bag = tmp_path / 'run'
    recorder = start('record', '-o', str(bag), '--namespace', NS, '--rescan-period', '0.1',
                     '--flush-period', '0.1')
    try:
        with spinning(context, *nodes, commander):
            wait_line(recorder, 'record: ready')
            wait_until(lambda: _recorder_matched(commander, gate), 30, 'recorder on every topic')
            with gate.lock:
                gate.open = True
            status = f'/{NS}/grasp/status'
            wait_until(lambda: gate.count(f'/{NS}/motor/joint_states') > 200, 20, 'feedback')
            wait_until(lambda: gate.last_status(status).get('running'), 20, 'controller running')
            closure.publish(Float64(data=1.0))
            wait_until(lambda: gate.count(f'/{NS}/grasp/tip') > 300, 30, 'the curl')
            with gate.lock:
                gate.open = False
                sent = {t: list(v) for t, v in gate.sent.items() if v}
            total = sum(map(len, sent.values()))
            wait_for_count(lambda: snapshot_count(bag), total, 'messages flushed')
    finally:
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(20) == 0
        driver.stop_output()
        for node in [commander, *reversed(nodes)]:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
    # decoded with rclpy on both sides: the wire's CDR (in the bag) aligns differently from
    # rclpy's serialize_message, so equal messages need not be equal bytes
    recorded, types = _bag_bytes(bag)
    assert {t: len(v) for t, v in recorded.items() if v} == {t: len(v) for t, v in sent.items()}
    for topic, messages in sent.items():
        cls = types[topic]
        assert [deserialize_message(m, cls) for m in recorded[topic]] == [
            deserialize_message(m, cls) for m in messages], topic    # equal, in order
    # a closed loop really ran: feedback at ~1 kHz, commands, telemetry, the command itself
    assert len(sent[f'/{NS}/motor/joint_states']) > 500
    assert len(sent[f'/{NS}/motor/command']) > 300
    assert len(sent[f'/{NS}/grasp/closure']) == 1
    assert '/diagnostics' in sent and f'/{NS}/sim/joint_states' in sent
