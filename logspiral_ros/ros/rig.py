"""The simulated rig's ROS side, shared by the ``sim_rig`` node and the driver's in-process
rig (``interface: sim``): the rig's parameters, the bus parameters it shares with the
driver, the plant's ground truth on ``sim/joint_states`` and, with an object,
``sim/grasp``, how the world keeps time on ``/diagnostics``, the TEST-ONLY faults routed
to it. The rig itself is
:class:`~logspiral_ros.sim.rig.SimRig` (no rclpy), in the node's process for the driver,
in a child process (:class:`~logspiral_ros.sim.world_process.WorldProcess`) for ``sim_rig``.
"""
from __future__ import annotations

import dataclasses
import json
import os

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from logspiral_ros.hardware.driver_core import ConfigError
from logspiral_ros.hardware.emulator import RealTime, real_time
from logspiral_ros.hardware.realtime import DEFAULT_PRIORITY, PRIORITY_RANGE
from logspiral_ros.ros.msgs import stamp_from_seconds
from logspiral_ros.ros.params import Param, ParamError, design_from
from logspiral_ros.sim.plant import PLANT_OPTION_KEYS, PlantOptions, plant_options_from_dict
from logspiral_ros.sim.rig import RigConfig, RigError, SimRig
from logspiral_ros.sim.world_process import WorldProcess

# The bus and the motors on it: the driver's parameters the rig shares (defined here once,
# in the driver's table and the rig node's).
CHANNEL = Param('channel', 'can0', 'CAN channel (rig, sim: the simulated bus\'s name)')
MOTOR_IDS = Param('motor.ids', [1], 'GM6020 IDs, one per motor', range=(1, 7))
VOLTAGE_FULL_SCALE = Param('voltage_full_scale_raw', 25000, 'raw value equal to '
                           'supply_voltage_v (25000 current firmware, 30000 old)',
                           range=(25000, 30000))
SUPPLY_VOLTAGE = Param('supply_voltage_v', 24.0, 'V', range=(6.0, 30.0))
SHARED_DRIVER_PARAMS = (CHANNEL, MOTOR_IDS, SUPPLY_VOLTAGE, VOLTAGE_FULL_SCALE)
# The driver's, with a simulated rig (interface sim or rig).
SIM_START_ENABLED = Param('sim.start_enabled', True, 'sim: start with output enabled')
# The driver's in-process rig only: sim_rig serves its world from a process of its own.
PLANT_PROCESS = Param('sim.plant_process', True, "sim, load gripper: step the plant in a "
                      "process of its own (its CPU time then does not hold this process's "
                      "GIL, which the CAN thread and the controller's fast path need); false: "
                      "in the emulator's thread")
# The simulated world: the rig node's, and the driver's with interface sim (declared on
# hardware too, so one parameter file serves both).
RIG_PARAMS = (
    Param('sim.load', 'gripper', 'sim: first motor drives the gripper plant, or a bare rotor',
          choices=('gripper', 'inertia')),
    Param('sim.gripper_params_file', '', "sim: a parameter file whose gripper.* overlay the "
          "simulated plant's design only (a printed part differs from its model); empty: "
          'the plant is the design every node uses'),
    Param('sim.object_diameter_m', 0.0, 'sim, load gripper: diameter of a cylinder in the '
          'plant (m); 0 = no object', range=(0.0, 0.2)),
    Param('sim.object_center_m', [], 'sim: the cylinder center (x, y) in the base frame (m); '
          'empty: a fixed one where the wrap closes on it, a movable one laid on the '
          'curl-side face to be scooped', kind='float_list', range=(-1.0, 1.0)),
    Param('sim.object_mass_kg', 0.0, 'sim: 0 = the cylinder is fixed in place; > 0 = a free '
          'body of this mass under gravity', range=(0.0, 100.0)),
    Param('sim.mount_pitch_rad', 0.0, 'sim: mount tilted tip-up by this angle (gravity '
          'rotated); half the taper angle levels the curl-side face', range=(-1.5708, 1.5708)),
    Param('sim.thread_priority', 0, "sim: SCHED_FIFO priority of the emulated motors' thread "
          "(and of the driver's plant process); 0 = normal scheduling (the default of the "
          "driver's in-process rig; sim_rig's is 49, one below the driver's thread_priority: "
          'the loop first, README); refused by the OS: one warning, normal priority',
          range=PRIORITY_RANGE),
    Param('sim.joint_states_rate_hz', 100.0, "sim, load gripper: rate of sim/joint_states "
          "(the plant's true joints, URDF names); 0 = off", range=(0.0, 1000.0)),
) + tuple(
    Param(f'plant.{key}', getattr(PlantOptions, field), f'sim: plant option {field}',
          range=(0.0, 1e12)) for key, field in PLANT_OPTION_KEYS.items())
SIM_PARAMS = (SIM_START_ENABLED, PLANT_PROCESS, *RIG_PARAMS)
# sim_rig's world in its process of its own under SCHED_FIFO, as a motor keeps its 1 kHz
# whatever the host runs (at normal priority the loop's FIFO thread and the nodes took the
# cores from it: it fell behind real time; README, "Real-time priority"); the driver's
# in-process rig keeps 0, its world would share the nodes' process with the loop.
SERVED_RIG_PARAMS = tuple(dataclasses.replace(p, default=DEFAULT_PRIORITY - 1)
                          if p.name == 'sim.thread_priority' else p for p in RIG_PARAMS)
# TEST-ONLY fault injection, declared only with interface sim (settable at run time).
SIM_FAULT_PARAMS = (
    Param('sim_fault.drop_feedback', False, 'TEST ONLY: the emulated motors stop answering',
          dynamic=True),
    Param('sim_fault.corrupt_feedback', False, 'TEST ONLY: malformed feedback frames',
          dynamic=True),
    Param('sim_fault.bus_off', False, 'TEST ONLY: bus-off (error frame, tx queue fills)',
          dynamic=True),
    Param('sim_fault.enobufs', False, 'TEST ONLY: every send fails with ENOBUFS', dynamic=True),
    Param('sim_fault.temperature_c', -1.0, 'TEST ONLY: reported temperature, -1 = model',
          range=(-1.0, 200.0), dynamic=True),
)
# A rig in its own process has the motors' faults only: bus-off, a stalled queue and
# ENOBUFS are the driver's kernel queue, modelled by the in-process driver end (FaultyBus).
RIG_FAULT_PARAMS = tuple(p for p in SIM_FAULT_PARAMS if p.name in (
    'sim_fault.drop_feedback', 'sim_fault.corrupt_feedback', 'sim_fault.temperature_c'))


def rig_channel(namespace: str, channel: str) -> str:
    """The rig's socket name: one rig per ROS domain, namespace and channel on a machine
    (two grippers side by side, other users' graphs beside ours)."""
    return f"{os.environ.get('ROS_DOMAIN_ID', '0')}:{namespace.rstrip('/')}/{channel}"


def plant_design(p: dict):
    """The simulated plant's design: every node's gripper.*, overlaid by the gripper: values
    of sim.gripper_params_file if one is given."""
    from logspiral_ros.model.design import DesignError, load_values
    values = dict(p)
    if p['sim.gripper_params_file']:
        try:
            overlay = load_values(p['sim.gripper_params_file'])
        except DesignError as err:
            raise ParamError(f'sim.gripper_params_file: {err}') from None
        values.update({f'gripper.{k}': v for k, v in overlay.items()})
    return design_from(values)


def rig_config(p: dict, channel: str, motor_ids: tuple[int, ...],
               voltage_full_scale_raw: int, serve: bool = False) -> RigConfig:
    """The rig of the driver's declared parameters ``p``."""
    options = plant_options_from_dict(
        {k[len('plant.'):]: v for k, v in p.items() if k.startswith('plant.')})
    return RigConfig(
        channel=channel, motor_ids=motor_ids, load=p['sim.load'],
        design=plant_design(p) if p['sim.load'] == 'gripper' else None,
        object_diameter=p['sim.object_diameter_m'], object_mass=p['sim.object_mass_kg'],
        object_center=tuple(p['sim.object_center_m']), pitch=p['sim.mount_pitch_rad'],
        plant_options=tuple(options.items()), supply_voltage=p['supply_voltage_v'],
        voltage_full_scale_raw=voltage_full_scale_raw,
        plant_process=not serve and p[PLANT_PROCESS.name],
        serve=serve, thread_priority=p['sim.thread_priority'],
        priority_name='sim.thread_priority')


# below this real-time factor (or with any lag lost) the world's status is a WARN
REAL_TIME_WARN = 0.9


def clock_status(name: str, channel: str, window: RealTime,
                 motors_thread: str) -> DiagnosticStatus:
    """The world's time keeping over the last window: slower than real time or with lag
    lost (its stamps jumped, MAX_LAG) it warns: on this machine the simulation is not the
    motor a real one would be. ``motors_thread``: how its thread is scheduled
    (``realtime.scheduling``), the first thing to check when it warns."""
    late = window.factor < REAL_TIME_WARN or window.slipped > 0.0
    message = (f'{window.factor:.2f}x real time, {window.slipped * 1e3:.0f} ms of lag lost'
               if late else 'real time')
    values = {'real_time_factor': f'{window.factor:.4f}', 'lag_ms': f'{window.lag * 1e3:.2f}',
              'lag_lost_ms': f'{window.slipped * 1e3:.2f}', 'overruns': str(window.overruns),
              'motors_thread': motors_thread}
    return DiagnosticStatus(level=DiagnosticStatus.WARN if late else DiagnosticStatus.OK,
                            name=f'{name}: simulated world', message=message,
                            hardware_id=channel,
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


def _publish_clock(node: Node, rig: SimRig | WorldProcess) -> None:
    """Every second on /diagnostics: the window since the last one (the first from the
    timer's first tick: the rig starts after it is opened)."""
    pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    last = []

    def publish() -> None:
        now = rig.world_clock()
        if last and node.context.ok():
            array = DiagnosticArray(status=[clock_status(
                node.get_name(), rig.config.channel, real_time(last[0], now),
                rig.motors_scheduling())])
            array.header.stamp = node.get_clock().now().to_msg()
            pub.publish(array)
        last[:] = [now]
    node.create_timer(1.0, publish)


def open_rig(node: Node, p: dict, config: RigConfig) -> SimRig | WorldProcess:
    """Build the rig (ConfigError on a bad object or plant option): served (``sim_rig``)
    in a process of its own (:class:`WorldProcess`), else in this one; publish its ground
    truth from ``node`` and route the sim_fault.* parameters to it."""
    try:
        rig = WorldProcess(config) if config.serve else SimRig(config)
    except RigError as err:
        name = 'plant' if err.part == 'plant' else \
            'sim.object_center_m' if config.object_center else 'sim.object_diameter_m'
        if err.part == 'channel':
            name = 'channel'
        raise ConfigError(f'{name}: {err}') from None
    _publish_clock(node, rig)
    if rig.design is not None and p['sim.joint_states_rate_hz'] > 0.0:
        names = rig.design.joint_names()
        truth = node.create_publisher(JointState, 'sim/joint_states', 10)

        def publish_truth() -> None:
            state, stamp = rig.truth()
            msg = JointState(name=names, position=state.q.tolist(), velocity=state.qd.tolist())
            msg.header.stamp = stamp_from_seconds(stamp)   # when the state was, not now
            if node.context.ok():   # a signal may end the context mid-callback
                truth.publish(msg)
        node.create_timer(1.0 / p['sim.joint_states_rate_hz'], publish_truth)
    if rig.design is not None and config.object_diameter > 0.0:   # a grasp to report
        grasp = node.create_publisher(String, 'sim/grasp', 10)

        def publish_grasp() -> None:
            report = rig.grasp_report()
            if node.context.ok():
                grasp.publish(String(data=json.dumps(dataclasses.asdict(report))))
        node.create_timer(0.1, publish_grasp)

    def on_set(params) -> None:
        for param in params:
            if param.name.startswith('sim_fault.'):
                rig.set_fault(param.name.split('.', 1)[1], param.value)
    node.add_post_set_parameters_callback(on_set)   # after the table's checks
    return rig
