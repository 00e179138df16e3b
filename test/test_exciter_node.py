"""exciter node: plays the profile on motor/command, stops with a zero command on a fault."""
import json
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from logspiral_ros.control.excitation import Excitation
from logspiral_ros.nodes.exciter import ExciterNode
from ros_helpers import LATCHED, Recorder, spinning, until


@pytest.mark.ros
@pytest.mark.parametrize('fault', ['state', 'silence'])
def test_exciter_commands_the_profile_and_stops_on_a_driver_fault(fault):
    context = Context()
    rclpy.init(context=context)
    # a loaded CI machine can pause the feeding thread for 0.1 s: a wider feedback window
    node = ExciterNode(context=context,
                       parameter_overrides=[Parameter('feedback_timeout_s', value=0.5)])
    probe = Recorder('exciter_probe')
    try:
        with spinning(context, node):
            probe.record(JointState, 'motor/command', lambda m: float(m.effort[0]))
            probe.record(String, 'excitation/profile', lambda m: m.data, qos=LATCHED)
            motor = probe.node.create_publisher(JointState, 'motor/joint_states', 10)
            state = probe.node.create_publisher(String, 'motor/state', LATCHED)
            assert probe.wait(lambda: probe.node.count_subscribers('motor/joint_states') > 0, 10)
            for _ in range(60):      # 0.3 s of feedback, straight and still
                motor.publish(JointState(name=['gm6020'], position=[0.0], velocity=[0.0],
                                         effort=[0.0]))
                time.sleep(0.005)
            assert probe.wait(lambda: len(probe.rows['motor/command']) > 10
                              and probe.rows['excitation/profile'], 10)
            profile = Excitation.from_json(probe.rows['excitation/profile'][0][1])
            hold = profile.torque(0.1)
            assert all(abs(c - hold) < 1e-12 for _, c in probe.rows['motor/command'])
            if fault == 'state':
                state.publish(String(data=json.dumps({'active': False, 'level': 'ERROR'})))
                assert until(lambda: node.fault, 5.0)   # the state arrived (another executor)
                motor.publish(JointState(name=['gm6020'], position=[0.0], velocity=[0.0],
                                         effort=[0.0]))
            assert probe.wait(lambda: probe.rows['motor/command'][-1][1] == 0.0, 5)
            assert 'driver fault' in node.result if fault == 'state' \
                else 'feedback older' in node.result
            count = len(probe.rows['motor/command'])
            motor.publish(JointState(name=['gm6020'], position=[0.0], velocity=[0.0],
                                     effort=[0.0]))
            time.sleep(0.2)
            assert len(probe.rows['motor/command']) == count      # stopped stays stopped
    finally:
        probe.close()
        node.destroy_node()
        rclpy.shutdown(context=context)
