"""`model plot-bag` on a bag written here: the run plots, and clear errors."""
import subprocess
import sys

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from logspiral_ros.model.design import load_design
from logspiral_ros.tools.bag import BagWriter
from logspiral_ros.tools.plots import series_from_bag
from bag_helpers import damaged_copy, storage_path
from ros_helpers import ROOT, one_line_error, run_exe

pytestmark = pytest.mark.slow


def write_run(path, steps=50):
    design = load_design()
    with BagWriter(path) as bag:
        conns = {name: bag.add_topic(f'/g/grasp/{name}', 'std_msgs/msg/Float64')
                 for name in ('error', 'tip_velocity', 'sliding', 'tension')}
        tip = bag.add_topic('/g/grasp/tip', 'geometry_msgs/msg/PointStamped')
        joints = bag.add_topic('/g/joint_states', 'sensor_msgs/msg/JointState')
        motor = bag.add_topic('/g/motor/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(steps):
            t = 1_000_000_000 + k * 10_000_000
            for name, conn in conns.items():
                bag.write(conn, t, serialize_message(Float64(data=k * 1e-3)))
            point = PointStamped()
            point.point.x, point.point.y = 0.2 - k * 1e-3, k * 1e-3
            bag.write(tip, t, serialize_message(point))
            q = np.full(design.n, design.params.dtheta * k / steps)
            bag.write(joints, t, serialize_message(JointState(position=q.tolist())))
            bag.write(motor, t, serialize_message(JointState(position=[99.0])))


def test_series_from_bag_decodes_what_was_written(tmp_path):
    write_run(tmp_path / 'bag')
    series = series_from_bag(tmp_path / 'bag')
    np.testing.assert_allclose(series['error'].values, np.arange(50) * 1e-3)
    np.testing.assert_allclose(series['error'].t - series['error'].t[0], np.arange(50) * 0.01)
    assert series['tip'].values.shape == (50, 2) and series['q'].values.shape == (50, 18)
    assert 'reference' not in series     # absent topics make no series
    assert series['q'].values.max() < 1.0   # the motor's joint state is not the gripper's


def test_plot_bag_writes_the_figures(tmp_path):
    write_run(tmp_path / 'bag')
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'model', 'plot-bag',
                           str(tmp_path / 'bag'), '-o', str(tmp_path / 'plots')],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    names = sorted(p.name for p in (tmp_path / 'plots').iterdir())
    assert names == ['configurations.png', 'position_error.png', 'sliding_variable.png',
                     'tension.png', 'tip_velocity.png']


def test_plot_bag_missing_bag_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'logspiral_ros', 'model', 'plot-bag',
                           str(tmp_path / 'nope')], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1 and 'plot-bag' in proc.stderr


def test_plot_bag_truncated_bag_plots_what_survived(tmp_path):
    write_run(tmp_path / 'bag', steps=400)
    data = storage_path(tmp_path / 'bag').read_bytes()
    damaged = damaged_copy(tmp_path / 'bag', tmp_path / 'cut', data[:len(data) * 2 // 3])
    proc = run_exe('model', 'plot-bag', str(damaged), '-o', str(tmp_path / 'plots'))
    assert proc.returncode == 0
    line = one_line_error(proc)
    assert 'damaged at byte' in line and 'of 2800 messages (metadata count)' in line
    survived = len(series_from_bag(damaged)['error'].t)
    assert 0 < survived < 400
    assert (tmp_path / 'plots' / 'position_error.png').stat().st_size > 0


def test_plot_bag_unreadable_bag_makes_no_folder(tmp_path):
    write_run(tmp_path / 'bag', steps=5)
    (tmp_path / 'bag' / 'metadata.yaml').write_text('rosbag2_bagfile_information:\n  version: 99\n')
    proc = run_exe('model', 'plot-bag', str(tmp_path / 'bag'), '-o', str(tmp_path / 'plots'))
    assert proc.returncode == 2 and 'version 99 is not supported' in one_line_error(proc)
    assert not (tmp_path / 'plots').exists()
