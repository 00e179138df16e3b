"""Closed loop on the simulated gripper: in-process (plant ground truth) and as 3 processes."""
import json

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from logspiral_ros.model.kinematics import batch_tip
from logspiral_ros.sim.closed_loop import step_response

from ros_helpers import LATCHED, ROOT, Recorder, sim_driver_file, start_node, stop_nodes

pytestmark = pytest.mark.ros



def chatter(tension: np.ndarray, window: int) -> float:
    """RMS of the tension about its moving average (N): the fast switching part."""
    smooth = np.convolve(tension, np.ones(window) / window, mode='valid')
    half = window // 2
    return float(np.sqrt(np.mean((tension[half:half + smooth.size] - smooth) ** 2)))


def run_in_process(path, closure, h=1e-3, seconds=None):
    """GripperPlant stepped directly; GM6020 quantisation of the feedback; 1-period delay."""
    design = path.design
    end, run = step_response(path, closure, seconds, h)
    rows = [(t, float(np.linalg.norm(batch_tip(design, state.q[None])[0] - sample.tip_ref)),
             sample.p, sample.smc.tension) for t, sample, state in run]
    return np.array(rows), end


@pytest.mark.parametrize('closure', [0.25, 1.0])
def test_in_process_step_converges_on_ground_truth(path, closure):
    rows, end = run_in_process(path, closure)
    after = rows[rows[:, 0] >= end + 1.0]
    assert after[:, 1].max() < 1e-3                     # true tip within 1 mm, 1 s after
    step = closure * path.p_max
    assert rows[:, 2].max() - step < 0.05 * step         # overshoot < 5 %
    assert chatter(rows[rows[:, 0] >= end + 0.5, 3], 25) < 0.05


# --- three processes -------------------------------------------------------------------------
PAPER_GAINS = ('smc_controller:\n  ros__parameters:\n    smc:\n      ki_per_s2: 2.0\n'
               '      ks_n: 20.0\n      phi_m_s: 0.1\n')


def true_tip_recorder(rec: Recorder, design) -> None:
    """sim/joint_states (the driver's plant, URDF names) -> the true tip through FK."""
    names = design.joint_names()

    def tip(msg):
        index = {n: i for i, n in enumerate(msg.name)}
        q = np.array([msg.position[index[n]] for n in names])
        return batch_tip(design, q[None])[0]
    rec.record(JointState, 'sim/joint_states', tip, key='tip')


def path_position(path, tips: np.ndarray) -> np.ndarray:
    """Arc position of the nearest point of the curl path (0.1 mm grid) for each tip."""
    grid = np.linspace(0.0, path.p_max, int(path.p_max / 1e-4) + 1)
    table = np.array([path.tip_of_p(p) for p in grid])
    d = np.linalg.norm(tips[:, None, :] - table[None, :, :], axis=2)
    return grid[np.argmin(d, axis=1)]


def command_until_accepted(rec: Recorder, pub, value: float, closure: float) -> bool:
    """Publish until grasp/status reports the goal (the first may precede discovery)."""
    def accepted():
        rows = rec.rows['grasp/status']
        return bool(rows) and abs(rows[-1][1]['goal_closure'] - closure) < 1e-9
    for _ in range(40):
        pub.publish(Float64(data=value))
        if rec.wait(accepted, 0.5):
            return True
    return False


def acknowledge_position(rec: Recorder) -> None:
    """The sim driver flags position_uncertain after any feedback gap beyond the unwrap
    limit (~94 ms, seen at start-up on a loaded machine) and the controller then commands
    no position. ``motor/enable true`` is the operator's acknowledgement that clears it."""
    from std_srvs.srv import SetBool
    client = rec.node.create_client(SetBool, 'motor/enable')
    assert client.wait_for_service(timeout_sec=20.0), 'no motor/enable'
    future = client.call_async(SetBool.Request(data=True))
    assert rec.wait(future.done, 10.0) and future.result().success
    valid = lambda: rec.rows['grasp/status'][-1][1].get('position_valid')  # noqa: E731
    assert rec.wait(valid, 10.0), rec.rows['grasp/status'][-1]


def test_through_the_nodes_wrap_40mm(path, tmp_path):
    """Driver (sim gripper) + controller on the fast path, kinematics apart, the paper's
    gains: 0 -> wrap of a 40 mm object. Checked on the plant's ground truth."""
    gains = tmp_path / 'paper_gains.yaml'
    gains.write_text(PAPER_GAINS)
    rec = Recorder('closed_loop_test')
    rec.record(String, 'grasp/status', lambda m: json.loads(m.data), LATCHED)
    rec.record(Float64, 'grasp/tension', lambda m: m.data)
    rec.record(PointStamped, 'grasp/reference_tip', lambda m: (m.point.x, m.point.y))
    true_tip_recorder(rec, path.design)
    # as the launch file starts the suite: driver + controller in one process (the fast
    # path), kinematics in its own
    procs = [start_node('bringup', ROOT / 'config/driver_sim.yaml', sim_driver_file(tmp_path),
                        gains, flags=('--nodes', 'driver', 'controller')),
             start_node('kinematics', ROOT / 'config/kinematics.yaml')]
    try:
        running = lambda: any(r[1]['running'] for r in rec.rows['grasp/status'])  # noqa: E731
        assert rec.wait(running, 40.0), 'controller never started commanding'
        assert rec.wait(lambda: rec.rows['tip'], 20.0), 'no ground truth (sim/joint_states)'
        acknowledge_position(rec)
        closure = path.wrap_closure(0.04)
        goal = path.tip_of_p(closure * path.p_max)
        pub = rec.node.create_publisher(Float64, 'grasp/diameter', 10)
        assert command_until_accepted(rec, pub, 0.04, closure)
        at_goal = lambda: any(np.hypot(*np.subtract(xy, goal)) < 1e-6  # noqa: E731
                              for _, xy in rec.rows['grasp/reference_tip'][-50:])
        assert rec.wait(at_goal, 15.0), 'the reference never reached the 40 mm wrap'
        t_end = next(t for t, xy in rec.snapshot('grasp/reference_tip')
                     if np.hypot(*np.subtract(xy, goal)) < 1e-6)
        assert rec.wait(lambda: rec.rows['tip'][-1][0] > t_end + 1.5, 10.0)
        tips = rec.snapshot('tip')
        tensions = np.array([(t, v) for t, v in rec.snapshot('grasp/tension')])
        status = rec.snapshot('grasp/status')
    finally:
        rec.close()
        errs = stop_nodes(procs)
    assert [p.returncode for p in procs] == [0] * len(procs), errs   # SIGTERM: clean exit
    assert not any('Traceback' in e for e in errs), errs
    times = np.array([t for t, _ in tips])
    xy = np.array([v for _, v in tips])
    settled = (times > t_end + 1.0) & (times < t_end + 1.5)
    error = np.linalg.norm(xy[settled] - goal, axis=1)
    assert settled.sum() >= 10 and error.max() < 1e-3, f'true tip error {error.max():.2e} m'
    step = closure * path.p_max
    overshoot = path_position(path, xy[times > t_end - 2.0]).max() - step
    assert overshoot < 0.05 * step, f'overshoot {overshoot / step:.1%}'
    steady = tensions[(tensions[:, 0] > t_end + 0.5) & (tensions[:, 0] < t_end + 1.5), 1]
    # chattering = switching between the tension limits; here it must stay within a few %
    assert steady.size >= 20 and steady.std() < 0.02 * steady.mean() + 0.05, \
        f'tension chatter: std {steady.std():.3f} N about {steady.mean():.2f} N'
    print(f'true tip error {error.max() * 1e3:.3f} mm, overshoot {overshoot / step:.2%}, '
          f'tension {steady.mean():.2f} +- {steady.std():.3f} N, '
          f'holds {sum(not s["running"] for _, s in status[1:])}')
