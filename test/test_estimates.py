"""Honest estimates: the observer against the simulator's ground truth, the reference's
continuity over a close-hold-open cycle, and the flag that says what an estimate means.

Truth: the simulator's joints -> FK tip (model.kinematics) -> projected on the curl path
(CurlPath.project) -> its time derivative: the true tip's velocity along the path."""
import math

import numpy as np
import pytest

from logspiral_ros.control.grasp_loop import CONTACT, GraspLoop, PathObserver, taut_straight
from logspiral_ros.control.smc import TensionLimits
from logspiral_ros.control.trajectory import Limits
from logspiral_ros.model.kinematics import batch_tip, geometric_fk
from logspiral_ros.sim.closed_loop import grasp, run, supervised
from logspiral_ros.sim.grasp import level_pitch, place_on_top
from logspiral_ros.sim.plant import GripperPlant

H = 1e-3
CLOSE_AT, OPEN_AT, END = 0.5, 4.5, 8.5
V_MAX = 0.3   # m/s: GraspLoop's default trajectory limit
V_OPEN = 0.2  # m/s: and towards straight


def _cycle(path, obstacle):
    """Hold straight, close (closure 1.0) at CLOSE_AT, open at OPEN_AT, until END: per
    period (t, p_ref, v estimate, tip_ref x y, in-contact flag, tip estimate x y, v_ref)
    and the true joints."""
    plant = GripperPlant(path.design, obstacle=obstacle, pitch=level_pitch(path.design))
    loop, run = grasp(path, plant, END, wait=CLOSE_AT)
    rows, q = [], []
    for t, sample, state in run:
        if abs(t - OPEN_AT) < 0.5 * H:
            loop.command_closure(t, 0.0)
        rows.append((t, sample.p_ref, sample.v, *sample.tip_ref, sample.estimate == CONTACT,
                     *sample.tip, sample.v_ref))
        q.append(state.q)
    a = np.array(rows)
    return a, np.array(q)


@pytest.fixture(scope='module')
def free_cycle(path):
    return _cycle(path, None)


@pytest.fixture(scope='module')
def held_cycle(path):
    return _cycle(path, place_on_top(path.design, 0.04))


def _true_velocity(path, t, q):
    return np.gradient(path.project(batch_tip(path.design, q)), t)


@pytest.mark.unit
def test_project_finds_path_points_and_the_foot_of_a_perpendicular(path):
    ps = np.linspace(0.0, path.p_max, 37)
    tips = np.array([path.tip_of_p(p) for p in ps])
    np.testing.assert_allclose(path.project(tips), ps, atol=2e-6)
    # a point off the path, beside p = 100 mm along the normal, reads as 100 mm
    p, dp = 0.1, 1e-6
    tangent = (path.tip_of_p(p + dp) - path.tip_of_p(p - dp)) / (2 * dp)
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    assert path.project(path.tip_of_p(p) + 2e-3 * normal)[0] == pytest.approx(p, abs=2e-5)


@pytest.mark.unit
@pytest.mark.parametrize('h', [2.5e-4, 1e-3, 1e-2, 5e-2])
@pytest.mark.parametrize('bandwidth', [10.0, 50.0, 500.0])
def test_observer_error_dynamics_are_stable_and_the_position_poles_placed(h, bandwidth):
    """Error e+ = (I - K C) A e with both measurements: stable for every step the node
    allows; the position-only part has its poles exactly at exp(-bandwidth h)."""
    obs = PathObserver(bandwidth)
    A = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    k_x, k_v, k_b = obs.gains(h)
    K = np.array([[k_x, 0.0], [k_v, obs.velocity_weight], [k_b, obs.disturbance_weight / h]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert np.abs(np.linalg.eigvals((np.eye(3) - K @ C) @ A)).max() < 1.0
    lam = math.exp(-bandwidth * h)
    position_only = PathObserver(bandwidth, velocity_weight=0.0)
    K1 = np.array(position_only.gains(h))[:, None]
    M = (np.eye(3) - K1 @ C[:1]) @ A
    np.testing.assert_allclose(np.poly(M), np.poly([lam] * 3), atol=1e-9)


@pytest.mark.unit
def test_an_unmodelled_force_biases_the_old_observer_not_the_new_one():
    """At rest (measured x and v constant) with a constant model acceleration a_e that
    does not happen (an object's reaction): the disturbance-free observer settles on a
    velocity of ~7.3 h a_e (the fixed point of its corrections, README), the observer
    with the disturbance state on v = 0 and b = -a_e."""
    h, a_e = 1e-3, 30.0
    old, new = PathObserver(50.0, disturbance=False), PathObserver(50.0)
    for obs in (old, new):
        obs.reset(0.05, 0.0)
        for _ in range(3000):
            obs.update(h, 0.05, 0.0, a_e)
    lam = math.exp(-50.0 * h)
    alpha, beta, w = 1 - lam * lam, (1 - lam) ** 2, 0.1
    fixed_point = (1 - w) * h * a_e * (1 - beta / (2 * alpha)) / (w + (1 - w) * beta / alpha)
    assert old.v == pytest.approx(fixed_point, rel=1e-6)
    assert old.v > 0.2
    assert abs(new.v) < 1e-9 and new.b == pytest.approx(-a_e, rel=1e-9)
    assert new.x == pytest.approx(0.05, abs=1e-12)


def _moving(t, v_ref, start, stop, settle=0.3):
    """From a command at ``start`` until ``settle`` s after its reference came to rest
    (before ``stop``)."""
    moving = np.flatnonzero((t >= start) & (t < stop) & (v_ref != 0.0))
    return (t >= start) & (t < t[moving[-1]] + settle)


@pytest.mark.slow
def test_free_space_velocity_estimate_against_the_simulators_truth(path, free_cycle):
    a, q = free_cycle
    t, v = a[:, 0], a[:, 2]
    truth = _true_velocity(path, t, q)
    # the truth differenced over 10 ms: the distal joints land on their stops with
    # ~1 ms impacts that the motor side cannot see (README, Honest estimates)
    smooth = np.convolve(truth, np.ones(11) / 11, mode='same')
    for start, stop in ((CLOSE_AT, OPEN_AT), (OPEN_AT, END)):       # closing, opening
        window = _moving(t, a[:, 8], start, stop)
        assert np.sqrt(np.mean((v - smooth)[window] ** 2)) < 0.020
    # at rest curled, and straight again after the opening (it used to rock there at
    # ~20 mm/s, the law on T_min with the unreachable goal p = 0: README)
    for rest in ((t >= 3.5) & (t < OPEN_AT), (t >= OPEN_AT) & ~window):
        assert rest.sum() > 900
        assert np.abs(truth[rest]).max() < 5e-3
        assert np.abs(v[rest]).max() < 5e-3
    assert not a[:, 5].any()                                # never flagged as contact
    k = np.flatnonzero((t >= 3.5) & (t < OPEN_AT))[-1]     # and the pose is the gripper's
    assert np.linalg.norm(geometric_fk(path.design, q[k])[-1] - a[k, 6:8]) < 1e-3


@pytest.mark.slow
def test_held_grasp_velocity_reads_zero_and_the_estimate_is_flagged(path, held_cycle):
    a, q = held_cycle
    t, v, contact = a[:, 0], a[:, 2], a[:, 5].astype(bool)
    assert contact.any()
    since = t[np.argmax(contact)]
    hold = (t >= since + 0.3) & (t < OPEN_AT)
    assert hold.sum() > 1000
    assert np.abs(_true_velocity(path, t, q)[hold]).max() < 5e-3    # the tip is at rest
    assert np.abs(v[hold]).max() < 5e-3
    assert contact[(t >= since) & (t <= OPEN_AT)].all() and not contact[t > OPEN_AT].any()
    # the free-space pose of the cable is not the held gripper's shape (hence the flag)
    k = np.flatnonzero(hold)[-1]
    assert np.linalg.norm(geometric_fk(path.design, q[k])[-1] - a[k, 6:8]) > 0.01


@pytest.mark.slow
@pytest.mark.parametrize('case', ['free_cycle', 'held_cycle'])
def test_reference_never_exceeds_the_velocity_limit_over_a_cycle(path, case, request):
    """The reference tip over close-hold-open, the contact hold included (the reference
    goes back to where the object stopped the tip and follows it there): no re-plan jumps
    (start() at t = 0 is the only re-plan, before the scan)."""
    a, _ = request.getfixturevalue(case)
    speed = np.linalg.norm(np.diff(a[:, 3:5], axis=0), axis=1) / H
    assert speed.max() <= V_MAX * 1.01
    assert speed.max() > 0.9 * V_MAX                       # it did move at the limit
    assert speed[a[1:, 0] > OPEN_AT].max() <= V_OPEN * 1.01  # and opened at its own
    p_ref = a[:, 1]                                        # and opened fully
    assert p_ref[-1] == pytest.approx(taut_straight(path, TensionLimits().t_min), abs=1e-9)


@pytest.mark.unit
def test_opening_moves_at_the_opening_limit_and_closing_at_the_full_one(path):
    loop = GraspLoop(path)
    loop.reference.hold(0.0, path.p_max)
    loop.command_p(0.0, 0.0)                                 # open from rest
    assert loop.reference.segment.peaks()[0] == pytest.approx(V_OPEN, rel=0.01)
    end = loop.reference.segment.end_time
    loop.command_p(end, 0.5 * path.p_max)                     # close again
    assert loop.reference.segment.peaks()[0] == pytest.approx(V_MAX, rel=0.01)
    # opened while closing at full speed: a feasible segment, never beyond the full limit
    t = end + 0.5 * loop.reference.segment.duration
    assert loop.reference.sample(t)[1] > V_OPEN
    loop.command_p(t, 0.0)
    segment = loop.reference.segment
    assert segment.duration < 5.0 and segment.peaks()[0] <= V_MAX * 1.0001
    assert segment.goal == pytest.approx(loop.p_taut, abs=1e-12)
    # a full limit below the opening one caps both
    slow = GraspLoop(path, trajectory=Limits(0.1, 2.0))
    slow.reference.hold(0.0, path.p_max)
    slow.command_p(0.0, 0.0)
    assert slow.reference.segment.peaks()[0] == pytest.approx(0.1, rel=0.01)


@pytest.mark.unit
def test_goals_start_at_the_straightest_pose_the_cable_holds_taut(path):
    """Opening to p = 0 is out of reach with T >= T_min: the goal is where the
    quasi-static tension is T_min (the law then regulates instead of sitting on T_min)."""
    loop = GraspLoop(path, tension_limits=TensionLimits(t_min=0.05))
    assert path.tension_of_p(loop.p_taut) == pytest.approx(0.05, rel=1e-6)
    assert 0.0 < loop.p_taut < 0.01 and path.tension_of_p(0.5 * loop.p_taut) < 0.05
    loop.reference.hold(0.0, 0.1)
    loop.command_closure(0.0, 0.0)
    assert loop.reference.goal == pytest.approx(loop.p_taut, abs=1e-12)
    assert taut_straight(path, 0.0) == 0.0
    assert taut_straight(path, 1e3) == path.p_max               # more than full curl needs


@pytest.mark.unit
def test_a_start_below_the_taut_pose_goes_there_and_one_above_holds(path):
    loop = GraspLoop(path)
    loop.feedback(0.0, 0.0)                           # slack cable: p of the angle is 0
    loop.start(0.0)
    assert loop.reference.sample(0.0)[0] == 0.0       # no jump: from where it is
    assert loop.reference.goal == pytest.approx(loop.p_taut, abs=1e-12)
    curled = path.x_of_p(0.3 * path.p_max) / loop.radius
    loop.feedback(curled, 0.0)
    loop.start(1.0)
    p, v, _ = loop.reference.sample(2.0)
    assert loop.reference.goal == pytest.approx(p) == pytest.approx(0.3 * path.p_max) and v == 0.0


@pytest.mark.unit
def test_started_without_a_command_the_gripper_rests_still_at_taut_straight(path):
    """The suite's start: the controller runs before any grasp command, the cable slack.
    Holding the measured (straighter) pose sat on T_min, open loop: the tip swung for
    seconds (bench_control's node rows started their steps in that swing)."""
    plant = GripperPlant(path.design)
    loop = GraspLoop(path)
    rows = list(run(supervised(loop, 1e-3), plant, 2000, 1e-3))
    late = batch_tip(path.design, np.array([state.q for _, _, state in rows[1500:]]))
    assert late[:, 1].std() < 0.1e-3
    assert np.linalg.norm(late.mean(axis=0) - path.tip_of_p(loop.p_taut)) < 0.2e-3


def test_the_in_process_loop_gets_the_samples_as_late_as_the_feedback_delay(path):
    # bench_control's late-feedback table: each sample reaches the supervisor 3 periods
    # after it was taken, stamped when taken
    sup = supervised(GraspLoop(path), H)
    rows = list(run(sup, GripperPlant(path.design), 10, H, feedback_delay=3))
    assert [sample is None for _, sample, _ in rows] == [True] * 3 + [False] * 7
    assert sup.clock.last == pytest.approx(6 * H) and sup.clock.lag == pytest.approx(3 * H)


def _pressing_loop(path, excess: float) -> tuple[GraspLoop, float]:
    """A loop at half curl whose motor current says the cable carries ``excess`` N above
    the free model, the reference at rest 5 mm ahead of the tip, the contact dwell over:
    its next step detects the contact. And that tension (N)."""
    loop = GraspLoop(path)
    p = 0.5 * path.p_max
    pressing = path.tension_of_p(p) + excess
    loop.feedback(path.x_of_p(p) / loop.radius, 0.0, pressing * loop.radius)
    loop.start(0.0)
    loop.reference.hold(0.0, p + 0.005)
    loop.contact.elapsed = loop.contact.thresholds.dwell_s
    return loop, pressing


@pytest.mark.unit
def test_the_hold_ramps_from_the_tension_the_cable_carries_not_the_last_command(path):
    """After a host stall the law's first updates can fall to T_min while the motor still
    holds the torque it had (the contact detector fires on that torque): the hold's ramp
    starts from the measured tension. From the last command it took ~0.6 s to climb back,
    and the object slipped out (bench_stalls, 40 mm, stalls up to 80 ms)."""
    loop, pressing = _pressing_loop(path, 5.0)
    loop.tension = loop.limits.t_min                         # the law's last command
    sample = loop.step(H, H)
    assert sample.estimate == CONTACT
    assert loop.hold_tension == pytest.approx(pressing + loop.grip_tension)
    assert sample.smc.tension == pytest.approx(pressing + 0.025, abs=1e-9)   # one ramp step


@pytest.mark.unit
def test_a_command_above_the_measured_tension_is_not_dropped_at_contact(path):
    """The usual case (no stall): the motor's current lags the command by a period, so the
    last command can be above what it measures; the hold ramps on from the command."""
    loop, pressing = _pressing_loop(path, 5.0)
    last = pressing + 1.0
    loop.tension = last
    sample = loop.step(H, H)
    assert sample.estimate == CONTACT and sample.smc.tension == pytest.approx(last + 0.025)
