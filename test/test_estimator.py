"""The dynamic (model-based) joint estimator, sim/estimator.py: against the plant's true
joints in free motion, restarts on bad timing, and what the identified parameters buy it
during a curl on a perturbed plant."""
import math

import numpy as np
import pytest

from logspiral_ros.control.curl_path import JointEstimator
from logspiral_ros.control.excitation import Excitation, ExcitationConfig
from logspiral_ros.model.design import derive, load_params
from logspiral_ros.model.kinematics import batch_tip
from logspiral_ros.sim.estimator import MAX_GAP, DynamicEstimator
from logspiral_ros.sim.excite import HeldOutCurl, run_excitation, tip_errors
from logspiral_ros.sim.identify import identify
from logspiral_ros.sim.plant import PlantOptions

NOMINAL = load_params()


@pytest.fixture(scope='module')
def nominal_run():
    design = derive(NOMINAL)
    held = HeldOutCurl(NOMINAL.pulley_radius)
    return design, held, run_excitation(design, held)


@pytest.mark.unit
def test_follows_the_plant_through_a_curl_where_the_quasi_static_estimate_lags(nominal_run):
    """Same design and options as the plant: the estimate is the plant's motion up to the
    GM6020's quantisation, during the 1 s curl too; the quasi-static one is mm off there."""
    design, held, run = nominal_run
    dynamic = tip_errors(run, held, design, DynamicEstimator(design))
    for phase in ('curl', 'rest', 'release', 'rest after release'):
        assert dynamic[phase]['max_m'] < 0.5e-3, (phase, dynamic[phase])
    # the quasi-static estimate at the true joints' samples of the curl (100 Hz)
    quasi, k = JointEstimator(design), np.flatnonzero((run.joint_time >= 0.5)
                                                      & (run.joint_time < 1.5))
    rows = np.searchsorted(run.time, run.joint_time[k])
    lag = np.linalg.norm(batch_tip(design, np.array([
        quasi.estimate(float(run.angle[i]), float(run.velocity[i])) for i in rows]))
        - batch_tip(design, run.joints[k]), axis=1)
    assert lag.max() > 2e-3                                # the lag it does not model
    assert dynamic['curl']['rms_m'] < 0.1 * float(np.sqrt(np.mean(lag ** 2)))


@pytest.mark.unit
def test_samples_further_apart_than_a_step_still_follow(nominal_run):
    """Fed every 20th sample (a 50 Hz publish rate): interpolated, close to every sample."""
    design, held, run = nominal_run
    every = DynamicEstimator(design)
    sparse = DynamicEstimator(design)
    worst = 0.0
    for k in range(0, run.time.size):
        sample = (float(run.time[k]), float(run.angle[k]), float(run.velocity[k]),
                  float(run.effort[k]))
        q = every.update(*sample)
        if k % 20 == 0:
            worst = max(worst, float(np.abs(sparse.update(*sample) - q).max()))
    assert sparse.restarts == every.restarts == 1        # the first sample only
    assert worst < 0.02                                   # rad, any joint, any time


@pytest.mark.unit
def test_samples_a_starved_node_passes_80_ms_apart_still_follow_the_curl(nominal_run):
    """Every 80th sample (the kinematics node starved of CPU): the drum's reference follows
    the curve through the samples' angles and velocities, the tip stays on the plant's
    (a straight line between the angles leads it by mm during the 1 s curl)."""
    design, _, run = nominal_run
    sparse, times, joints = DynamicEstimator(design), [], []
    for k in range(0, run.time.size, 80):
        times.append(float(run.time[k]))
        joints.append(sparse.update(times[-1], float(run.angle[k]), float(run.velocity[k]),
                                    float(run.effort[k])))
    times, tips = np.array(times), batch_tip(design, np.array(joints))
    true_tips = batch_tip(design, run.joints)
    keep = (times >= run.joint_time[0]) & (times <= run.joint_time[-1])
    truth = np.c_[np.interp(times[keep], run.joint_time, true_tips[:, 0]),
                  np.interp(times[keep], run.joint_time, true_tips[:, 1])]
    assert sparse.restarts == 1
    assert np.linalg.norm(tips[keep] - truth, axis=1).max() < 0.5e-3


@pytest.mark.unit
def test_a_gap_or_time_going_back_restarts_at_the_quasi_static_pose():
    design = derive(NOMINAL)
    estimator, reference = DynamicEstimator(design), JointEstimator(design)
    q = estimator.update(0.0, 1.0, 0.0, 0.1)
    assert np.allclose(q, reference.estimate(1.0, 0.0)) and estimator.restarts == 1
    estimator.update(0.001, 1.0, 0.0, 0.1)
    assert estimator.restarts == 1
    q = estimator.update(0.001 + 2 * MAX_GAP, 1.5, 0.0, 0.1)      # samples stopped
    assert estimator.restarts == 2 and np.allclose(q, reference.estimate(1.5, 0.0))
    estimator.update(0.0, 1.5, 0.0, 0.1)                           # clock went back
    assert estimator.restarts == 3


@pytest.mark.unit
def test_a_non_finite_sample_is_one_line_and_leaves_the_state():
    estimator = DynamicEstimator(derive(NOMINAL))
    q = estimator.update(0.0, 1.0, 0.0, 0.1)
    with pytest.raises(ValueError, match='must be finite') as err:
        estimator.update(0.001, math.nan, 0.0, 0.1)
    assert '\n' not in str(err.value)
    assert np.array_equal(estimator.update(0.0, 1.0, 0.0, 0.1), q)    # same time: unchanged


@pytest.mark.slow
def test_identified_parameters_cut_the_error_during_the_curl_and_at_rest():
    """Truth A of bench_identify: identified from its motor-only excitation record, the
    dynamic estimate of a held-out run is >= 3x closer than with the nominal model, max and
    RMS, during the 1 s curl and at rest after it."""
    truth = NOMINAL.replace(youngs_modulus=1.3 * NOMINAL.youngs_modulus, damping_ratio=0.25,
                            cable_friction=0.1, cable_stiffness=0.6 * NOMINAL.cable_stiffness)
    design, truth_options = derive(truth), {'motor_coulomb': 0.02}
    excitation = Excitation(ExcitationConfig(), NOMINAL.pulley_radius)
    record = run_excitation(design, excitation, truth_options)
    values = identify(record, excitation, NOMINAL, PlantOptions(), use_joints=False).values
    identified = derive(NOMINAL.replace(**{k: values[k] for k in (
        'youngs_modulus', 'damping_ratio', 'cable_friction', 'cable_stiffness')}))
    held = HeldOutCurl(NOMINAL.pulley_radius)
    run = run_excitation(design, held, truth_options)
    before = tip_errors(run, held, design, DynamicEstimator(derive(NOMINAL)))
    after = tip_errors(run, held, design, DynamicEstimator(
        identified, {'motor_coulomb': values['motor_coulomb']}))
    for phase in ('curl', 'rest'):
        for key in ('max_m', 'rms_m'):
            assert after[phase][key] * 3.0 <= before[phase][key], (phase, key, before, after)
