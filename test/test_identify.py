"""Identification: the excitation profile and its guard, excitation bags, `model identify`
on simulated grippers with known (perturbed) truths."""
import json
import math
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from logspiral_ros.control.excitation import (
    DYNAMIC, RAMP_DOWN, RAMP_UP, Excitation, ExcitationConfig, ExcitationError, ExcitationGuard,
    GuardLimits)
from logspiral_ros.model.design import derive, load_params
from logspiral_ros.sim.excite import run_excitation
from logspiral_ros.sim.identify import identify
from logspiral_ros.sim.plant import PlantOptions
from logspiral_ros.tools import model_cli
from logspiral_ros.tools.excite import load_truth, read_record, write_bag

PARAMS = load_params()
R = PARAMS.pulley_radius
CONFIG = ExcitationConfig()


@pytest.mark.unit
def test_profile_stays_within_the_limits_and_has_every_part():
    ex = Excitation(CONFIG, R)
    t = np.arange(0.0, ex.duration + 0.5, 1e-3)
    tension = np.array([ex.tension(x) for x in t])
    inside = t < ex.duration
    assert np.all(tension[inside] >= CONFIG.tension_min)
    assert np.all(tension[inside] <= CONFIG.peak_tension + 1e-12)
    assert np.all(tension[~inside] == 0.0)                 # after the profile: nothing
    assert ex.torque(3.0) == pytest.approx(R * ex.tension(3.0))
    purposes = [s.purpose for s in ex.segments]
    assert purposes.index(RAMP_UP) < purposes.index(RAMP_DOWN) < purposes.index(DYNAMIC)
    steps = [s.tension_start for s in ex.segments if s.purpose == DYNAMIC]
    assert steps == sorted(steps, reverse=True)            # only decreasing: no reversal
    again = Excitation.from_json(ex.to_json())
    assert again.segments == ex.segments and again.radius == R


@pytest.mark.unit
@pytest.mark.parametrize('change, match', [
    ({'peak_tension': 45.0}, 'outside the limits'),
    ({'peak_tension': 39.0, 'effort_limit': 0.5}, 'effort limit'),
    ({'step_tensions': (2.0, 4.0)}, 'decreasing'),
    ({'ramp_time': 0.0}, 'length'),
])
def test_an_unsafe_profile_is_refused_when_built(change, match):
    with pytest.raises(ExcitationError, match=match):
        Excitation(ExcitationConfig(**change), R)


@pytest.mark.unit
def test_guard_stops_on_faults_stale_feedback_and_runaway_and_stays_stopped():
    limits = GuardLimits(max_angle=4.0, max_speed=20.0, feedback_timeout=0.1)
    cases = [({'fault': 'overtemperature'}, 'driver fault: overtemperature'),
             ({'feedback_time': 0.0, 'now': 0.2}, 'feedback older'),
             ({'angle': 4.5}, 'motor angle'), ({'angle': math.nan}, 'motor angle'),
             ({'velocity': -25.0}, 'motor speed')]
    for change, reason in cases:
        guard = ExcitationGuard(limits)
        args = {'now': 1.0, 'feedback_time': 1.0, 'angle': 1.0, 'velocity': 0.0, 'fault': ''}
        assert guard.check(**args) is None
        assert reason in guard.check(**{**args, **change})
        assert reason in guard.check(**args)               # latched


@pytest.mark.unit
def test_runner_stops_and_zeroes_the_command_when_the_guard_trips():
    design = derive(PARAMS)
    ex = Excitation(CONFIG, R)
    record = run_excitation(design, ex, limits=GuardLimits(max_angle=1.0, max_speed=20.0))
    assert 'motor angle' in record.stop_reason
    assert record.time[-1] < ex.duration - 5.0
    assert record.command[-1] == 0.0 and abs(record.angle[-1]) > 1.0
    assert np.all(np.abs(record.angle[:-1]) <= 1.0)


def test_a_truth_file_names_only_what_differs_from_the_design(tmp_path):
    """As the sim driver's sim.gripper_params_file: its gripper: values over the design's."""
    import dataclasses
    partial = tmp_path / 'truth.yaml'
    partial.write_text(yaml.safe_dump({
        '/**': {'ros__parameters': {'gripper': {'damping_ratio': 0.25}}},
        '/**/sim_rig': {'ros__parameters': {'plant': {'motor_coulomb_nm': 0.02}}}}))
    design, options = load_truth(partial)
    assert design.params == dataclasses.replace(load_params(), damping_ratio=0.25)
    assert options['motor_coulomb'] == 0.02


@pytest.fixture(scope='module')
def perturbed_bag(tmp_path_factory):
    """A simulated printed gripper: E x1.3, zeta 0.25, mu 0.1, k_c x0.6, tau_c 0.02 N m."""
    folder = tmp_path_factory.mktemp('excite')
    truth = folder / 'truth.yaml'
    values = dict(yaml.safe_load((__import__('pathlib').Path(model_cli.__file__).parents[2]
                                  / 'config' / 'gripper.yaml').read_text())['/**'][
        'ros__parameters']['gripper'])
    values.update(youngs_modulus_pa=1.3 * values['youngs_modulus_pa'], damping_ratio=0.25,
                  cable_friction_coefficient=0.1, cable_stiffness_n_per_m=1.2e4)
    truth.write_text(yaml.safe_dump({
        '/**': {'ros__parameters': {'gripper': values}},
        '/**/gm6020_driver': {'ros__parameters': {'plant': {'motor_coulomb_nm': 0.02}}}}))
    bag = folder / 'bag'
    assert model_cli.main(['excite', '--plant-params', str(truth), '-o', str(bag)]) == 0
    return truth, bag


def _check(values: dict, uncertainty: dict, truth: dict) -> None:
    for key, true in truth.items():
        error = abs(values[key] - true)
        if key == 'gripper.cable_friction_coefficient':
            assert error <= 0.02, (key, values[key], true)
        else:
            assert error <= 0.05 * true, (key, values[key], true)
        assert error <= uncertainty[key], (key, error, uncertainty[key])   # k = 2 covers


@pytest.mark.slow
def test_bag_round_trip_and_identify_cli_recovers_the_truth(perturbed_bag, tmp_path, capsys):
    truth_file, bag = perturbed_bag
    design, options = load_truth(truth_file)
    record, ex = read_record(bag)
    assert record.joints.shape[1] == design.n and ex.duration == Excitation(CONFIG, R).duration
    out = tmp_path / 'identified.yaml'
    capsys.readouterr()
    assert model_cli.main(['identify', str(bag), '--motor-only', '--json', '-o', str(out),
                           '--plots', str(tmp_path / 'plots')]) == 0
    result = json.loads(capsys.readouterr().out)
    truth = {'gripper.youngs_modulus_pa': design.params.youngs_modulus,
             'gripper.damping_ratio': 0.25, 'gripper.cable_friction_coefficient': 0.1,
             'gripper.cable_stiffness_n_per_m': 1.2e4}
    _check(result['parameters'], result['uncertainty'], truth)
    assert set(result['residual']) == {'quasi_static_rms', 'dynamic_rms'}
    # the file is a complete design for every node and carries the plant's options
    again = load_params(out)
    assert again.youngs_modulus == pytest.approx(result['parameters']['gripper.youngs_modulus_pa'])
    assert again.cable_stiffness == pytest.approx(
        result['parameters']['gripper.cable_stiffness_n_per_m'])
    document = yaml.safe_load(out.read_text())      # the simulated rig's plant options
    assert document['/**/sim_rig']['ros__parameters']['plant']['motor_coulomb_nm'] \
        == pytest.approx(result['parameters']['plant.motor_coulomb_nm'])
    # the same shaft friction for the kinematics node's dynamic estimator, names it declares
    from logspiral_ros.nodes.kinematics import KinematicsNode
    shaft = document['/**/kinematics']['ros__parameters']['plant']
    assert shaft == document['/**/sim_rig']['ros__parameters']['plant']
    # every node takes the file (the driver on the rig has no plant.*: not in its section)
    assert set(document) == {'/**', '/**/sim_rig', '/**/kinematics'}
    assert {f'plant.{k}' for k in shaft} <= {p.name for p in KinematicsNode.parameter_table()}
    assert sorted(p.name for p in (tmp_path / 'plots').iterdir()) == [
        'identify_hysteresis.png', 'identify_time.png']


@pytest.mark.slow
@pytest.mark.parametrize('youngs, zeta, stiffness, mu, joints', [
    (0.6, 0.05, 2.0, 0.0, False),
    (1.5, 0.15, 0.5, 0.3, False),
    (0.8, 0.1, 1.5, 0.2, True),
])
def test_identification_recovers_perturbed_truths(youngs, zeta, stiffness, mu, joints):
    truth = PARAMS.replace(youngs_modulus=youngs * PARAMS.youngs_modulus, damping_ratio=zeta,
                           cable_friction=mu, cable_stiffness=stiffness * PARAMS.cable_stiffness)
    options = {}
    truth_options = {'motor_coulomb': 0.01}
    ex = Excitation(CONFIG, R)
    record = run_excitation(derive(truth), ex, truth_options)
    assert record.stop_reason is None
    estimate = identify(record, ex, PARAMS, PlantOptions(**options), use_joints=joints)
    _check(estimate.yaml_values(), estimate.yaml_uncertainty(), {
        'gripper.youngs_modulus_pa': truth.youngs_modulus, 'gripper.damping_ratio': zeta,
        'gripper.cable_friction_coefficient': mu,
        'gripper.cable_stiffness_n_per_m': truth.cable_stiffness})


@pytest.mark.unit
def test_identify_rejects_a_bag_that_is_not_an_excitation_in_one_line(tmp_path, capsys):
    assert model_cli.main(['identify', str(tmp_path / 'missing')]) == 2
    err = capsys.readouterr().err
    assert err.startswith('model: error: identify:') and err.count('\n') == 1
    record = run_excitation(derive(PARAMS), Excitation(CONFIG, R),
                            limits=GuardLimits(max_angle=0.5, max_speed=20.0))
    bag = write_bag(record, Excitation(CONFIG, R), derive(PARAMS), tmp_path / 'short')
    assert model_cli.main(['identify', str(bag), '-o', str(tmp_path / 'x.yaml')]) == 2
    err = capsys.readouterr().err
    assert 'ramps' in err and err.count('\n') == 1 and not (tmp_path / 'x.yaml').exists()
    assert model_cli.main(['excite', '-o', str(bag)]) == 2       # never overwrites a bag
    assert 'exists' in capsys.readouterr().err


@pytest.mark.unit
def test_a_bag_of_the_record_node_with_absolute_topic_names_reads(tmp_path):
    """`record` stores /motor/joint_states, /excitation/profile (the graph's names); the
    reader takes those as `model excite`'s relative ones (it found nothing before)."""
    from logspiral_ros.tools.bag import BagWriter, jazzy_typestore
    from logspiral_ros.tools.excite import JOINT_STATE, STRING, _joint_state
    store, ex = jazzy_typestore(), Excitation(CONFIG, R)
    angles = np.linspace(0.0, 0.3, 150)
    with BagWriter(tmp_path / 'bag') as bag:
        profile = bag.add_topic('/excitation/profile', STRING)
        motor = bag.add_topic('/motor/joint_states', JOINT_STATE)
        bag.write(profile, 2_000_000_000, store.serialize_cdr(
            store.types[STRING](data=ex.to_json()), STRING))
        for k, angle in enumerate(angles):
            t = 2.0 + 1e-3 * k
            bag.write(motor, round(t * 1e9), _joint_state(store, t, ['gm6020'], [angle],
                                                          [0.5], [0.01 * k]))
    record, read = read_record(tmp_path / 'bag')
    assert read.duration == ex.duration
    assert np.allclose(record.angle, angles) and np.allclose(record.effort, 0.01 * np.arange(150))
    assert np.allclose(record.time, 1e-3 * np.arange(150))      # from the profile's start


@pytest.mark.unit
@pytest.mark.parametrize('during', ['simulation', 'bag'])
def test_ctrl_c_in_model_excite_is_one_line_and_leaves_no_half_bag(tmp_path, monkeypatch,
                                                                   capsys, during):
    import logspiral_ros.sim.excite as sim_excite
    import logspiral_ros.tools.excite as tools_excite

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    def half_written(record, excitation, design, path, *args):
        (Path(path) / 'partial_0.mcap').parent.mkdir(parents=True)
        (Path(path) / 'partial_0.mcap').write_bytes(b'\x89MCAP0\r\n')
        raise KeyboardInterrupt
    if during == 'simulation':
        monkeypatch.setattr(sim_excite, 'run_excitation', interrupted)
    else:
        monkeypatch.setattr(sim_excite, 'run_excitation',
                            lambda *a: types.SimpleNamespace(stop_reason=''))
        monkeypatch.setattr(tools_excite, 'write_bag', half_written)
    bag = tmp_path / 'bag'
    assert model_cli.main(['excite', '-o', str(bag)]) == 130
    assert capsys.readouterr().err.strip().splitlines()[-1] == 'model: interrupted'
    assert not bag.exists()
