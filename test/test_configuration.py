"""One configuration path: a changed design given to the three node processes reaches the
simulated plant, the kinematics node and the controller alike; every node answers what
``ros2 param dump`` asks (list, then get every name)."""
import re

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, PoseArray
from rcl_interfaces.srv import GetParameters, ListParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.model.design import derive, load_params
from ros_helpers import LATCHED, ROOT, Recorder, sim_driver_file, start_node, stop_nodes

pytestmark = [pytest.mark.ros, pytest.mark.slow]

CHANGED = {'gripper.n_segments': 12, 'gripper.scale': 0.88}


def call(rec: Recorder, srv_type, name: str, request, timeout: float = 10.0):
    client = rec.node.create_client(srv_type, name)
    assert client.wait_for_service(timeout_sec=timeout), name
    future = client.call_async(request)
    assert rec.wait(lambda: future.done(), timeout), name
    return future.result()


def dump(rec: Recorder, node: str) -> dict:
    """What ``ros2 param dump /node`` does: list every name, then get them all at once."""
    names = call(rec, ListParameters, f'/{node}/list_parameters',
                 ListParameters.Request()).result.names
    values = call(rec, GetParameters, f'/{node}/get_parameters',
                  GetParameters.Request(names=names)).values
    return dict(zip(names, values))


def test_a_changed_design_reaches_every_node_and_param_dump_works(tmp_path):
    design = derive(load_params().replace(n_segments=12, scale=0.88))
    nominal = CurlPath(derive(load_params()))
    path = CurlPath(design)
    overrides = [a for name, value in CHANGED.items() for a in ('-p', f'{name}:={value}')]
    rec = Recorder('configuration_test')
    rec.record(String, 'robot_description', qos=LATCHED)
    rec.record(PoseArray, 'segment_poses')
    rec.record(JointState, 'sim/joint_states')
    rec.record(PointStamped, 'grasp/reference_tip')
    closure = rec.node.create_publisher(Float64, 'grasp/closure', 10)
    procs = [start_node('driver', ROOT / 'config/driver_sim.yaml', sim_driver_file(tmp_path),
                        args=tuple(overrides)),
             start_node('kinematics', args=tuple(overrides)),
             start_node('controller', args=tuple(overrides))]
    try:
        assert rec.wait(lambda: all(rec.rows[k] for k in (
            'robot_description', 'segment_poses', 'sim/joint_states')), 40.0)
        dumps = {n: dump(rec, n) for n in ('gm6020_driver', 'kinematics', 'smc_controller')}
        assert rec.wait(lambda: closure.get_subscription_count() > 0, 20.0)
        closure.publish(Float64(data=1.0))
        end = path.tip_of_p(path.p_max)

        def at_full_curl() -> bool:
            rows = rec.rows['grasp/reference_tip']
            return bool(rows) and np.hypot(rows[-1][1].point.x - end[0],
                                           rows[-1][1].point.y - end[1]) < 1e-4
        reached = rec.wait(at_full_curl, 30.0)
        urdf = rec.snapshot('robot_description')[-1][1].data
        poses = rec.snapshot('segment_poses')[-1][1]
        truth = rec.snapshot('sim/joint_states')[-1][1]
    finally:
        rec.close()
        errs = stop_nodes(procs)
    assert [p.returncode for p in procs] == [0, 0, 0], errs
    # the plant, the kinematics node and the controller all use the changed design
    assert len(re.findall(r'<joint name="joint_\d+" type="revolute"', urdf)) == 12
    assert len(poses.poses) == 12
    assert list(truth.name) == design.joint_names()
    assert reached, 'the reference did not end at the changed design\'s full curl'
    assert np.linalg.norm(nominal.tip_of_p(nominal.p_max) - end) > 0.01
    # every node answers the whole dump, each value set, the changed design visible in all
    for node, values in dumps.items():
        assert values and all(v.type != 0 for v in values.values()), node   # 0: NOT_SET
        assert values['gripper.n_segments'].integer_value == 12, node
        assert values['gripper.scale'].double_value == 0.88, node
    assert dumps['gm6020_driver']['reserved_can_ids'].type != 0
