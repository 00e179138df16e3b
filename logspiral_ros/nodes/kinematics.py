"""``kinematics``: node ``kinematics``, the gripper's joint estimate and its visualisation.

Source ``motor`` (default): ``motor/joint_states`` -> the 18 joint angles. Estimator
``dynamic`` (default): the plant's equations run on the motor's angle, velocity and torque
(:class:`DynamicEstimator`: follows the chain's lag and ringing while it moves; needs the
effort field, else that sample falls back to quasi-static, as while the controller holds an
object); ``quasi_static``: motor angle ->
cable displacement -> the equilibrium (:class:`JointEstimator`). Source ``joint_states``:
the gripper's joints from ``source_topic`` (the simulator's ground truth, a tracker).
Publishes at ``publish_rate_hz``: ``joint_states`` (URDF joint names), ``segment_poses``
(PoseArray, segment frames in ``frame_id``), ``tip_pose`` (PoseStamped), ``markers``
(MarkerArray, segment outlines) and, latched, ``robot_description`` (the URDF).
Stamps are the source sample's (the motor sample's CAN frame time), so consumers can
align the estimate with other measurements. With source ``motor`` it follows the
controller's latched ``grasp/status``: while that says ``estimate: contact`` (holding an
object) the joints are the free-space pose of the cable, not the gripper's shape, and the
outline markers turn orange.
"""
from __future__ import annotations

import json
import math
import sys
import threading

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker, MarkerArray

from rclpy.validate_full_topic_name import validate_full_topic_name

from logspiral_ros.control.curl_path import JointEstimator
from logspiral_ros.control.grasp_loop import CONTACT
from logspiral_ros.model.design import Design
from logspiral_ros.model.kinematics import geometric_fk, segment_frames, segment_outlines
from logspiral_ros.model.statics import StaticsError
from logspiral_ros.model.urdf import generate_urdf
from logspiral_ros.ros.msgs import planar_pose, point, stamp_seconds
from logspiral_ros.ros.params import Param, declare, design_from, gripper_table
from logspiral_ros.ros.runtime import node_args, run_nodes
from logspiral_ros.sim.estimator import DynamicEstimator
from logspiral_ros.sim.plant import PLANT_OPTION_KEYS, PlantOptions

PARAMS = (
    Param('source', 'motor', 'motor: the estimate (see estimator) from motor/joint_states; '
          'joint_states: the joints of source_topic', choices=('motor', 'joint_states')),
    Param('source_topic', 'sim/joint_states', 'joint-state topic for source joint_states '
          '(the simulator\'s ground truth, a tracker)', kind='topic'),
    Param('estimator', 'dynamic', 'source motor: dynamic (the plant run on the motor angle, '
          'velocity and torque) or quasi_static (the equilibrium of the motor angle)',
          choices=('dynamic', 'quasi_static')),
    Param('motor_name', 'gm6020', "the driver's motor.names entry"),
    Param('frame_id', 'base_link', 'base frame of every published pose'),
    Param('publish_rate_hz', 50.0, 'joint_states, segment_poses, tip_pose, markers',
          range=(1.0, 1000.0)),
) + tuple(   # the dynamic estimator's shaft friction (``model identify`` writes these)
    Param(f'plant.{key}', getattr(PlantOptions, PLANT_OPTION_KEYS[key]),
          f'estimator dynamic: the motor shaft\'s {PLANT_OPTION_KEYS[key]} friction',
          range=(0.0, 10.0)) for key in ('motor_coulomb_nm', 'motor_viscous_nm_s_per_rad'))
_LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
FREE_SPACE_COLOR = ColorRGBA(r=0.15, g=0.55, b=0.85, a=1.0)
# the motor-only estimate while the controller holds an object: not the gripper's shape
IN_CONTACT_COLOR = ColorRGBA(r=1.0, g=0.55, b=0.0, a=1.0)


def pose_messages(design: Design, q: np.ndarray, frame_id: str, stamp: Time
                  ) -> tuple[PoseArray, PoseStamped]:
    """Segment frames and the tip from FK, in the base frame."""
    origins, angles = segment_frames(design, q)
    poses = PoseArray(poses=[planar_pose(o, a) for o, a in zip(origins, angles)])
    tip = PoseStamped(pose=planar_pose(geometric_fk(design, q)[-1], float(angles[-1])))
    for msg in (poses, tip):
        msg.header.frame_id, msg.header.stamp = frame_id, stamp
    return poses, tip


def outline_markers(design: Design, q: np.ndarray, frame_id: str, stamp: Time,
                    color: ColorRGBA = FREE_SPACE_COLOR) -> MarkerArray:
    """One closed LINE_STRIP per segment outline (mid-plane), id = segment index."""
    markers = []
    for i, poly in enumerate(segment_outlines(design, q)):
        m = Marker(type=Marker.LINE_STRIP, action=Marker.ADD, id=i, ns='segments')
        m.header.frame_id, m.header.stamp = frame_id, stamp
        m.pose.orientation.w = 1.0
        m.scale.x = 0.0005
        m.color = color
        m.points = [point(v) for v in np.vstack([poly, poly[:1]])]
        markers.append(m)
    return MarkerArray(markers=markers)


class KinematicsNode(Node):
    @staticmethod
    def parameter_table() -> tuple[Param, ...]:
        return PARAMS + tuple(gripper_table())

    def __init__(self, **kwargs) -> None:
        super().__init__('kinematics', automatically_declare_parameters_from_overrides=True,
                         **kwargs)
        p = self.p = declare(self, self.parameter_table(),
                             lambda topic: validate_full_topic_name(
                                 self.resolve_topic_name(topic)))
        self.design = design_from(p)
        self.joint_names = self.design.joint_names()
        self.estimator = JointEstimator(self.design)
        self.dynamic = DynamicEstimator(self.design, {
            PLANT_OPTION_KEYS[k[len('plant.'):]]: v for k, v in p.items()
            if k.startswith('plant.')}) \
            if p['source'] == 'motor' and p['estimator'] == 'dynamic' else None
        self._motor_effort: float | None = None     # N m, the dynamic estimator's input
        self._fresh = False                         # a motor sample not yet estimated
        self.lock = threading.Lock()
        self.q: np.ndarray | None = None
        self._motor_angle: float | None = None
        self._motor_velocity: float | None = None   # picks the cable friction's branch
        self._motor_raw: bytes | None = None
        self._stamp: Time | None = None         # of the sample the joints come from
        self.joint_pub = self.create_publisher(JointState, 'joint_states', 10)
        self.poses_pub = self.create_publisher(PoseArray, 'segment_poses', 10)
        self.tip_pub = self.create_publisher(PoseStamped, 'tip_pose', 10)
        self.marker_pub = self.create_publisher(MarkerArray, 'markers', 10)
        self.urdf_pub = self.create_publisher(String, 'robot_description', _LATCHED)
        self.urdf_pub.publish(String(data=generate_urdf(self.design)))
        if p['source'] == 'motor':
            # raw: the 1 kHz samples are kept as CDR bytes and decoded at the publish rate
            # only (decoding every sample in Python cost ~20 % of a core).
            self.create_subscription(JointState, 'motor/joint_states', self._on_motor,
                                     QoSProfile(depth=1), raw=True)
        else:
            self.create_subscription(JointState, p['source_topic'], self._on_joints, 10)
        self._in_contact = False   # the controller's grasp/status says estimate: contact
        self.create_subscription(String, 'grasp/status', self._on_status, _LATCHED)
        self.create_timer(1.0 / p['publish_rate_hz'], self._publish)
        estimator = f", estimator {p['estimator']}" if p['source'] == 'motor' else ''
        self.get_logger().info(f"source {p['source']}{estimator}, publishing at "
                               f"{p['publish_rate_hz']:g} Hz")

    def _on_status(self, msg: String) -> None:
        try:
            self._in_contact = json.loads(msg.data).get('estimate') == CONTACT
        except (ValueError, AttributeError):
            self._in_contact = False

    def _on_motor(self, raw: bytes) -> None:
        with self.lock:
            self._motor_raw = raw              # decoded and solved at the publish rate

    def _decode_motor(self) -> float | None:
        with self.lock:
            raw, self._motor_raw = self._motor_raw, None
        if raw is None:
            return self._motor_angle
        msg = deserialize_message(raw, JointState)
        try:
            i = list(msg.name).index(self.p['motor_name'])
            angle = float(msg.position[i])
        except (ValueError, IndexError):
            return self._motor_angle
        if math.isfinite(angle):
            self._motor_angle, self._stamp, self._fresh = angle, msg.header.stamp, True
            velocity = float(msg.velocity[i]) if len(msg.velocity) > i else math.nan
            self._motor_velocity = velocity if math.isfinite(velocity) else None
            effort = float(msg.effort[i]) if len(msg.effort) > i else math.nan
            self._motor_effort = effort if math.isfinite(effort) else None
        return self._motor_angle

    def _on_joints(self, msg: JointState) -> None:
        index = {name: i for i, name in enumerate(msg.name)}
        if not all(n in index for n in self.joint_names) or len(msg.position) < len(msg.name):
            self.get_logger().warning(f"{self.p['source_topic']}: needs every joint of "
                                      f'{self.joint_names[0]}..{self.joint_names[-1]}',
                                      throttle_duration_sec=5.0)
            return
        q = np.array([msg.position[index[n]] for n in self.joint_names])
        if np.all(np.isfinite(q)):
            with self.lock:
                self.q = q
                self._stamp = msg.header.stamp if msg.header.stamp.sec else None

    def _current_q(self) -> np.ndarray | None:
        angle = self._decode_motor() if self.p['source'] == 'motor' else None
        with self.lock:
            q = self.q
        if angle is not None and (self._fresh or q is None):
            self._fresh = False
            try:
                q = self._estimate(angle)
            except StaticsError as err:
                self.get_logger().warning(f'estimate failed: {err}', throttle_duration_sec=5.0)
                return None
            with self.lock:
                self.q = q
        return q

    def _estimate(self, angle: float) -> np.ndarray:
        velocity, effort = self._motor_velocity, self._motor_effort
        if self.dynamic is None or self._in_contact:
            # holding an object: the free-space pose of the cable (the model has no object;
            # driven by the holding torque it would curl past the measured angle)
            return self.estimator.estimate(angle, velocity)
        if effort is None:
            self.get_logger().warning('motor/joint_states: no effort (N m) for the dynamic '
                                      'estimator; this sample is quasi-static',
                                      throttle_duration_sec=5.0)
            return self.estimator.estimate(angle, velocity)
        stamp = self._stamp if self._stamp is not None and self._stamp.sec \
            else self.get_clock().now().to_msg()
        restarts = self.dynamic.restarts
        q = self.dynamic.update(stamp_seconds(stamp), angle, velocity or 0.0, effort)
        if self.dynamic.restarts > restarts > 0:
            self.get_logger().warning('dynamic estimate restarted from the quasi-static pose: '
                                      f'{self.dynamic.restart_reason}',
                                      throttle_duration_sec=5.0)
        return q

    def _publish(self) -> None:
        q = self._current_q()
        if q is None:
            return
        # the measurement's time (the motor sample's CAN frame time), not the publish time
        stamp = self._stamp if self._stamp is not None else self.get_clock().now().to_msg()
        js = JointState(name=self.joint_names, position=[float(v) for v in q])
        js.header.stamp = stamp
        self.joint_pub.publish(js)
        poses, tip = pose_messages(self.design, q, self.p['frame_id'], stamp)
        self.poses_pub.publish(poses)
        self.tip_pub.publish(tip)
        flagged = self._in_contact and self.p['source'] == 'motor'
        self.marker_pub.publish(outline_markers(self.design, q, self.p['frame_id'], stamp,
                                                IN_CONTACT_COLOR if flagged else
                                                FREE_SPACE_COLOR))


def main(args: list[str] | None = None) -> int:
    args = node_args('kinematics', __doc__.split('\n\n')[0],
                     (KinematicsNode.parameter_table(),), args)
    return run_nodes(lambda: [KinematicsNode()], 'kinematics', args)


if __name__ == '__main__':
    sys.exit(main())
