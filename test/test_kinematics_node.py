"""kinematics node: poses against Pinocchio's FK; the motor-only estimate against the
simulator's ground truth (sim_rig's sim/joint_states), at rest and during a 1 s curl."""
import math
import os
import threading

import numpy as np
import pinocchio as pin
import pytest
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.context import Context
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from logspiral_ros.model.design import load_design
from logspiral_ros.model.kinematics import PinocchioFK, batch_tip
from logspiral_ros.nodes.kinematics import KinematicsNode
from ros_helpers import ROOT, Recorder, spinning, start_node, stop_nodes

pytestmark = pytest.mark.ros

# Bounds of the motor-only (dynamic, the default) estimate's tip error (README, kinematics:
# 265 mm of tip travel in 1 s). The curl's are loose: on a loaded machine the kinematics node
# runs on samples far apart and the world may lose lag (measured with two CPU-bound
# processes beside it up to 6.7 / 2.6 mm, 0.2-1.1 / 0.07-0.16 mm otherwise; with the
# world's motors under FIFO as below, beside two: 1.6-6.0 / 0.7-2.3 mm).
REST_TIP_M = 0.3e-3
CURL_TIP_MAX_M, CURL_TIP_RMS_M = 12e-3, 4e-3


def stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def yaw(orientation) -> float:
    return 2.0 * math.atan2(orientation.z, orientation.w)


def test_poses_equal_pinocchio_fk_for_the_same_joints():
    design = load_design()
    rng = np.random.default_rng(7)
    q = rng.uniform(design.lower, design.upper) * 0.8
    names = design.joint_names()
    order = rng.permutation(design.n)                       # the node must map by name
    context = Context()
    rclpy.init(context=context)
    node = KinematicsNode(context=context, parameter_overrides=[
        Parameter('source', value='joint_states'), Parameter('publish_rate_hz', value=100.0)])
    probe = rclpy.create_node('kinematics_probe', context=context)
    got, cond = {}, threading.Condition()

    def keep(key):
        def callback(msg):
            with cond:
                got[key] = msg
                cond.notify_all()
        return callback
    probe.create_subscription(PoseArray, 'segment_poses', keep('poses'), 10)
    probe.create_subscription(PoseStamped, 'tip_pose', keep('tip'), 10)
    probe.create_subscription(JointState, 'joint_states', keep('joints'), 10)
    pub = probe.create_publisher(JointState, 'sim/joint_states', 10)
    probe.create_timer(0.01, lambda: pub.publish(JointState(
        name=[names[i] for i in order], position=[float(q[i]) for i in order])))
    def ready():
        j = got.get('joints')
        return j is not None and np.allclose(j.position, q) and 'poses' in got \
            and got['poses'].header.stamp == j.header.stamp and \
            got.get('tip') is not None and got['tip'].header.stamp == j.header.stamp
    try:
        with spinning(context, node, probe), cond:
            assert cond.wait_for(ready, 15.0)
            poses, tip, joints = got['poses'], got['tip'], got['joints']
    finally:
        node.destroy_node()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    assert list(joints.name) == names
    fk = PinocchioFK(design)
    fk(q)
    assert len(poses.poses) == design.n
    for pose, joint_id in zip(poses.poses, fk.joint_ids):
        placement = fk.data.oMi[joint_id]
        assert [pose.position.x, pose.position.y] == pytest.approx(
            placement.translation[:2].tolist(), abs=1e-9)
        angle = pin.log3(placement.rotation)[2]
        assert math.remainder(yaw(pose.orientation) - angle, 2 * math.pi) == \
            pytest.approx(0.0, abs=1e-9)
    tip_ref = fk.data.oMf[fk.tip_id].translation[:2]
    assert [tip.pose.position.x, tip.pose.position.y] == pytest.approx(tip_ref.tolist(),
                                                                       abs=1e-9)


# --- estimator against the simulator ------------------------------------------------------------
def tips_by_stamp(rows, design) -> tuple[np.ndarray, np.ndarray]:
    names = design.joint_names()
    times, q = [], []
    for _, msg in rows:
        index = {n: i for i, n in enumerate(msg.name)}
        times.append(stamp(msg))
        q.append([msg.position[index[n]] for n in names])
    return np.array(times), batch_tip(design, np.array(q))


def resting_since(rows, after: float, window: float = 0.3, speed: float = 0.01) -> float | None:
    """The first truth stamp after ``after`` from which every joint stayed below ``speed``
    rad/s for ``window`` s (None: not yet)."""
    msgs = [m for _, m in rows if stamp(m) > after]
    start = None
    for m in msgs:
        if max(abs(v) for v in m.velocity) >= speed:
            start = None
        elif start is None:
            start = stamp(m)
        if start is not None and stamp(m) - start >= window:
            return start
    return None


def tip_errors(rec, design, t0: float, t1: float) -> np.ndarray:
    """|estimated tip - true tip| at each estimate stamp in [t0, t1] (truth interpolated)."""
    t_est, est = tips_by_stamp(rec.snapshot('joint_states'), design)
    t_true, true = tips_by_stamp(rec.snapshot('sim/joint_states'), design)
    keep = (t_est >= t0) & (t_est <= t1) & (t_est >= t_true[0]) & (t_est <= t_true[-1])
    truth = np.c_[np.interp(t_est[keep], t_true, true[:, 0]),
                  np.interp(t_est[keep], t_true, true[:, 1])]
    return np.linalg.norm(est[keep] - truth, axis=1)


class TorqueSource:
    """motor/command at 100 Hz (the driver zeroes after 0.1 s of silence): torque(t)."""

    def __init__(self, node) -> None:
        self.torque = lambda now: 0.0
        self.clock = node.get_clock()
        self.pub = node.create_publisher(JointState, 'motor/command', 10)
        node.create_timer(0.01, self._send)

    def _send(self) -> None:
        now = self.clock.now().nanoseconds * 1e-9
        self.pub.publish(JointState(name=['gm6020'], effort=[float(self.torque(now))]))


def smooth_ramp(t0: float, duration: float, a: float, b: float):
    def torque(now: float) -> float:
        s = min(max((now - t0) / duration, 0.0), 1.0)
        return a + (b - a) * s * s * s * (10 - 15 * s + 6 * s * s)
    return torque


def test_motor_estimate_against_ground_truth():
    design = load_design()
    rec = Recorder('estimator_test')
    rec.record(JointState, 'joint_states')
    rec.record(JointState, 'sim/joint_states')
    source = TorqueSource(rec.node)
    # the world in its own process, as bringup runs it: the driver's process would also
    # carry it, and a world that falls behind the wall clock loses the lag (its stamps
    # jump while the plant stands), which the estimator integrates as time that passed
    # and its motors under SCHED_FIFO where allowed (sim_rig's default): a real motor
    # keeps its time whatever the host does, and the estimator is compared with one
    channel = f'estimator-{os.getpid()}'
    procs = [start_node('sim_rig', ROOT / 'config/gripper.yaml',
                        args=('-p', f'channel:={channel}')),
             start_node('driver', ROOT / 'config/gripper.yaml',
                        args=('-p', 'interface:=rig', '-p', f'channel:={channel}')),
             start_node('kinematics', ROOT / 'config/kinematics.yaml')]
    clock = rec.node.get_clock()
    now = lambda: clock.now().nanoseconds * 1e-9  # noqa: E731
    try:
        assert rec.wait(lambda: rec.rows['joint_states'] and rec.rows['sim/joint_states'],
                        40.0), 'no estimate or no ground truth'
        low, high = 0.05, 0.5        # N*m: 2 N and 20 N of cable tension
        t_start = now()
        # quasi-static: a smooth 1 s ramp (a step makes rotor + cable + chain ring for ~3 s),
        # then at rest by the plant's own joint velocities (the simulated time can lag the
        # wall clock on a loaded machine), then 1 s compared
        source.torque = smooth_ramp(t_start, 1.0, 0.0, low)
        assert rec.wait(lambda: resting_since(rec.rows['sim/joint_states'], t_start + 1.0),
                        20.0), 'the plant did not come to rest'
        t_quiet = resting_since(rec.snapshot('sim/joint_states'), t_start + 1.0)
        assert rec.wait(lambda: stamp(rec.rows['joint_states'][-1][1]) > t_quiet + 1.0, 15.0)
        quiet = tip_errors(rec, design, t_quiet, t_quiet + 1.0)
        t_curl = now() + 0.1
        source.torque = smooth_ramp(t_curl, 1.0, low, high)
        assert rec.wait(lambda: stamp(rec.rows['joint_states'][-1][1]) > t_curl + 1.2, 15.0)
        curl = tip_errors(rec, design, t_curl, t_curl + 1.0)
        _, true_tips = tips_by_stamp(rec.snapshot('sim/joint_states'), design)
    finally:
        rec.close()
        errs = stop_nodes(procs)
    assert [p.returncode for p in procs] == [0] * len(procs), errs   # SIGTERM: clean exit
    assert not any('Traceback' in e for e in errs), errs
    travel = np.linalg.norm(true_tips.max(axis=0) - true_tips.min(axis=0))
    print(f'estimate tip error: at rest max {quiet.max() * 1e3:.3f} mm (n={quiet.size}), '
          f'1 s curl max {curl.max() * 1e3:.3f} mm rms {np.sqrt(np.mean(curl ** 2)) * 1e3:.3f}'
          f' mm (n={curl.size}); tip travel {travel * 1e3:.0f} mm')
    assert travel > 0.05                                  # the curl did move the tip
    # a node starved of CPU publishes at a fraction of its 50 Hz (10-20 estimates a second
    # beside two CPU-bound processes; the estimate between its samples: test_estimator)
    assert quiet.size >= 8 and quiet.max() < REST_TIP_M
    assert curl.size >= 8 and curl.max() < CURL_TIP_MAX_M
    assert np.sqrt(np.mean(curl ** 2)) < CURL_TIP_RMS_M


def test_the_motor_velocity_picks_the_cable_friction_branch():
    """With cable friction the same motor angle means a tighter curl while reeling in than
    while letting out; the node hands the motor's velocity to the estimator."""
    from rclpy.serialization import serialize_message

    from logspiral_ros.control.curl_path import JointEstimator
    from logspiral_ros.model.design import derive, load_params
    design = derive(load_params().replace(cable_friction=0.2))
    context = Context()
    rclpy.init(context=context)
    node = KinematicsNode(context=context, parameter_overrides=[
        Parameter('gripper.cable_friction_coefficient', value=0.2),
        Parameter('estimator', value='quasi_static')])
    try:
        estimates = {}
        for velocity in (2.0, -2.0):              # rad/s: reeling in, then letting out
            node._on_motor(serialize_message(JointState(
                name=['gm6020'], position=[1.2], velocity=[velocity], effort=[0.0])))
            estimates[velocity] = node._current_q()
        reference = JointEstimator(design)
        curl, uncurl = reference.estimate(1.2, 2.0), reference.estimate(1.2, -2.0)
        assert np.allclose(estimates[2.0], curl) and np.allclose(estimates[-2.0], uncurl)
        assert not np.allclose(curl, uncurl, atol=1e-4)     # the branches differ
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_dynamic_estimator_runs_on_the_motor_samples_and_needs_their_effort():
    """Default estimator dynamic: the node's joints are DynamicEstimator's of the same
    stamped samples (angle, velocity, effort; plant.* shaft friction passed on); a sample
    without effort, or while grasp/status says contact, is estimated quasi-statically."""
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from logspiral_ros.control.curl_path import JointEstimator
    from logspiral_ros.sim.estimator import DynamicEstimator
    design = load_design()
    context = Context()
    rclpy.init(context=context)
    node = KinematicsNode(context=context, parameter_overrides=[
        Parameter('plant.motor_coulomb_nm', value=0.01)])
    reference = DynamicEstimator(design, {'motor_coulomb': 0.01})
    try:
        assert node.dynamic.plant.options.motor_coulomb == 0.01
        for k in range(30):
            t, angle, torque = 100.0 + 0.005 * k, 0.2 + 0.02 * k, 0.1
            msg = JointState(name=['gm6020'], position=[angle], velocity=[4.0], effort=[torque])
            msg.header.stamp = Time(sec=100, nanosec=round((t - 100.0) * 1e9))
            node._on_motor(serialize_message(msg))
            got, want = node._current_q(), reference.update(t, angle, 4.0, torque)
            assert np.allclose(got, want, atol=1e-9), k
        assert not np.allclose(got, JointEstimator(design).estimate(angle, 4.0), atol=1e-3)
        node._on_motor(serialize_message(JointState(name=['gm6020'], position=[1.2],
                                                    velocity=[0.0])))
        assert np.allclose(node._current_q(), JointEstimator(design).estimate(1.2, 0.0))
        # holding an object (grasp/status): the free-space pose of the cable, quasi-static
        node._on_status(String(data='{"estimate": "contact"}'))
        msg = JointState(name=['gm6020'], position=[0.8], velocity=[0.0], effort=[0.5])
        msg.header.stamp = Time(sec=100, nanosec=150_000_000)   # 5 ms on: no restart
        node._on_motor(serialize_message(msg))
        assert np.allclose(node._current_q(), JointEstimator(design).estimate(0.8, 0.0))
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
