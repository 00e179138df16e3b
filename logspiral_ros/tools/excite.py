"""Excitation bags: a simulated run with a known truth written as the nodes would record it,
and the reader that turns any such bag (simulated or from hardware) into a Record.

Topics (the real nodes' names and types): ``motor/joint_states`` (JointState: position rad,
velocity rad/s, effort N m from the measured current), ``motor/command`` (JointState effort
N m), ``sim/joint_states`` (the plant's joints; a tracker publishes ``joint_states``) and
``excitation/profile`` (std_msgs/String: the profile as JSON, once at the start).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from logspiral_ros.control.excitation import Excitation
from logspiral_ros.model.design import (
    Design, DesignError, derive, load_params, load_values, params_from_dict)
from logspiral_ros.model.files import write_atomic
from logspiral_ros.sim.excite import Record
from logspiral_ros.sim.plant import plant_options_from_dict
from logspiral_ros.tools.bag import BagWriter, jazzy_typestore, read_messages

MOTOR_TOPIC, COMMAND_TOPIC, PROFILE_TOPIC = 'motor/joint_states', 'motor/command', \
    'excitation/profile'
JOINT_TOPICS = ('sim/joint_states', 'joint_states')
JOINT_STATE, STRING = 'sensor_msgs/msg/JointState', 'std_msgs/msg/String'


def load_truth(path: str | Path | None) -> tuple[Design, dict]:
    """Design (the file's ``gripper:`` values over config/gripper.yaml's, as the sim
    driver's ``sim.gripper_params_file``) and plant options (the ``plant:`` mapping of a
    section, e.g. the sim driver's, over the plant's defaults) of a parameter file such as
    the one ``model identify`` writes; None: the nominal ones."""
    if path is None:
        return derive(load_params()), {}
    design = derive(params_from_dict({**load_values(), **load_values(path)}))
    document = yaml.safe_load(Path(path).read_text()) or {}
    for section in document.values():
        plant = ((section or {}).get('ros__parameters') or {}).get('plant')
        if isinstance(plant, dict):
            try:
                return design, plant_options_from_dict(plant)
            except ValueError as err:
                raise DesignError(str(err)) from None
    return design, {}


def _stamp(store, t: float):
    sec = int(t // 1)
    return store.types['std_msgs/msg/Header'](
        stamp=store.types['builtin_interfaces/msg/Time'](sec=sec, nanosec=int(round(
            (t - sec) * 1e9)) % 1_000_000_000), frame_id='')


def _joint_state(store, t: float, names: list[str], position=(), velocity=(), effort=()):
    msg = store.types[JOINT_STATE](header=_stamp(store, t), name=names,
                                   position=np.asarray(position, dtype=float),
                                   velocity=np.asarray(velocity, dtype=float),
                                   effort=np.asarray(effort, dtype=float))
    return store.serialize_cdr(msg, JOINT_STATE)


def write_bag(record: Record, excitation: Excitation, design: Design, path: str | Path,
              motor_name: str = 'gm6020') -> Path:
    """The record as a rosbag2 bag (MCAP) at ``path`` (a new folder)."""
    store = jazzy_typestore()
    ns = 1_000_000_000
    with BagWriter(path) as bag:
        profile = bag.add_topic(PROFILE_TOPIC, STRING)
        motor = bag.add_topic(MOTOR_TOPIC, JOINT_STATE)
        command = bag.add_topic(COMMAND_TOPIC, JOINT_STATE)
        joints = bag.add_topic(JOINT_TOPICS[0], JOINT_STATE)
        bag.write(profile, 0, store.serialize_cdr(store.types[STRING](data=excitation.to_json()),
                                                  STRING))
        names = design.joint_names()
        j = 0
        for k, t in enumerate(record.time):
            t_ns = int(round(t * ns))
            while j < record.joint_time.size and record.joint_time[j] <= t + 1e-9:
                bag.write(joints, t_ns, _joint_state(store, t, names, record.joints[j]))
                j += 1
            bag.write(motor, t_ns, _joint_state(
                store, t, [motor_name], [record.angle[k]], [record.velocity[k]],
                [record.effort[k]]))
            bag.write(command, t_ns, _joint_state(store, t, [motor_name],
                                                  effort=[record.command[k]]))
    return Path(path)


def read_record(path: str | Path, motor_name: str = 'gm6020') -> tuple[Record, Excitation]:
    """A Record (times from the profile message: the excitation's t = 0) and the excitation.

    Raises ValueError naming what is missing."""
    profile, start, motor, joints, joint_times = None, 0.0, [], {}, {}
    # `record` stores absolute names (/motor/joint_states), `model excite` relative ones
    names = [MOTOR_TOPIC, PROFILE_TOPIC, *JOINT_TOPICS]
    for m in read_messages(path, names + ['/' + name for name in names]):
        t = 1e-9 * m.t_ns        # the recorder's clock: one clock for every topic
        topic = m.topic.lstrip('/')
        if topic == PROFILE_TOPIC:
            profile, start = m.msg.data, t
        elif topic == MOTOR_TOPIC:
            names = list(m.msg.name)
            if motor_name in names:
                i = names.index(motor_name)
                motor.append((t, m.msg.position[i], m.msg.velocity[i],
                              m.msg.effort[i]))
        else:
            joints.setdefault(topic, []).append(np.asarray(m.msg.position, dtype=float))
            joint_times.setdefault(topic, []).append(t)
    if profile is None:
        raise ValueError(f'{path}: no {PROFILE_TOPIC} message (not an excitation bag)')
    if len(motor) < 100:
        raise ValueError(f'{path}: {len(motor)} {MOTOR_TOPIC} samples of {motor_name!r}, '
                         'need >= 100')
    data = np.array(motor)
    topic = next((name for name in JOINT_TOPICS if name in joints), None)
    record = Record(time=data[:, 0] - start, angle=data[:, 1], velocity=data[:, 2],
                    effort=data[:, 3], command=np.full(data.shape[0], np.nan),
                    joint_time=np.array(joint_times.get(topic, [])) - start,
                    joints=np.array(joints.get(topic, [])))
    return record, Excitation.from_json(profile)


# --- the identified parameter file ----------------------------------------------------

PLANT_SECTION = '/**/sim_rig'   # the simulated rig's plant.* (its simulated gripper)
ESTIMATOR_SECTION = '/**/kinematics'  # the dynamic estimator's shaft friction (plant.*)


def identified_document(params, estimate, source: str) -> tuple[str, dict]:
    """(header comment, document) of the parameter file ``model identify`` writes: the whole
    ``gripper:`` table with the identified values (every node takes it as a --params-file
    over config/gripper.yaml: the design, the cable stiffness and friction are ``gripper.*``)
    and the plant options of the simulated rig (sim_rig) for simulating this gripper; the same shaft
    friction for the kinematics node's dynamic estimator."""
    from logspiral_ros.model.design import params_to_yaml_dict
    values = estimate.yaml_values()
    gripper = params_to_yaml_dict(params.replace(
        youngs_modulus=values['gripper.youngs_modulus_pa'],
        damping_ratio=values['gripper.damping_ratio'],
        cable_friction=values['gripper.cable_friction_coefficient'],
        cable_stiffness=values['gripper.cable_stiffness_n_per_m']))
    plant = {key.split('.', 1)[1]: float(v) for key, v in values.items()
             if key.startswith('plant.')}
    gripper = {k: v if k == 'n_segments' else float(f'{v:.12g}') for k, v in gripper.items()}
    document = {'/**': {'ros__parameters': {'gripper': gripper}},
                PLANT_SECTION: {'ros__parameters': {'plant': plant}},
                ESTIMATOR_SECTION: {'ros__parameters': {'plant': dict(plant)}}}
    header = (f'# Identified by `model identify {source}`: the printed gripper\'s physical\n'
              '# parameters (gripper.*, for every node) and the simulated plant\'s options\n'
              '# (plant.*, for the sim_rig node and the kinematics node\'s dynamic estimator).\n'
              '# Expanded uncertainties (k = 2):\n'
              + ''.join(f'#   {k}: +- {u:.4g}\n' for k, u in estimate.yaml_uncertainty().items()))
    return header, document


def write_identified(path: str | Path, params, estimate, source: str) -> Path:
    """Write atomically (a half-written file never replaces a good one)."""
    header, document = identified_document(params, estimate, source)
    text = header + yaml.safe_dump(document, sort_keys=False)
    return write_atomic(path, lambda tmp: tmp.write_text(text))


def plot_identification(estimate, record: Record, out_dir: str | Path) -> list[Path]:
    """Measured vs fitted: motor angle and current over the run, the hysteresis loop."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    c, out = estimate.curves, Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    axes[0].plot(record.time, record.angle, color='0.6', lw=1, label='measured')
    axes[0].plot(c['ramp_time'], c['ramp_fitted'], '.', ms=2, label='fitted: quasi-static')
    axes[0].plot(c['step_time'], c['step_fitted'], lw=1, label='fitted: plant, steps')
    axes[0].set(ylabel='motor angle (rad)')
    axes[0].legend(loc='upper right')
    axes[1].plot(record.time, record.effort, lw=1)
    axes[1].set(xlabel='time (s)', ylabel='torque from current (N m)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
    paths.append(write_atomic(out / 'identify_time.png',
                              lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches='tight')))
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for slide, name in ((1.0, 'curl (ramp up)'), (-1.0, 'uncurl (ramp down)')):
        m = c['ramp_slide'] == slide
        ax.plot(c['ramp_tension'][m], c['ramp_angle'][m], '.', ms=3, label=f'measured, {name}')
        ax.plot(c['ramp_tension'][m], c['ramp_fitted'][m], '-', lw=1, label=f'fitted, {name}')
    ax.set(xlabel='drum tension (N)', ylabel='motor angle (rad)', title='hysteresis loop')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    paths.append(write_atomic(out / 'identify_hysteresis.png',
                              lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches='tight')))
    plt.close(fig)
    return paths
