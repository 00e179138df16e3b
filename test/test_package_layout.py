"""Build with colcon into a temporary workspace and check what `ros2 run` relies on."""
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from logspiral_ros.executables import EXECUTABLES

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).with_name('colcon')


def ros2_run_resolve(package: str, executable: str, env: dict) -> Path:
    """What `ros2 run` does: find the prefix holding the package's ament index marker."""
    for prefix in env['AMENT_PREFIX_PATH'].split(os.pathsep):
        marker = Path(prefix, 'share/ament_index/resource_index/packages', package)
        if marker.is_file():
            return Path(prefix, 'lib', package, executable)
    raise LookupError(package)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp('ws')
    proc = subprocess.run(
        [str(COLCON), '--log-base', str(ws / 'log'), 'build', '--base-paths', str(REPO),
         '--build-base', str(ws / 'build'), '--install-base', str(ws / 'install')],
        cwd=ws, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return ws


def test_colcon_identifies_ament_python(workspace):
    log = next((workspace / 'log').glob('build_*/logger_all.log')).read_text()
    assert re.search(r"with type 'ros\.ament_python' and name 'logspiral_ros'", log)


def test_install_layout(workspace):
    share = workspace / 'install/logspiral_ros/share'
    assert (share / 'ament_index/resource_index/packages/logspiral_ros').is_file()
    assert (share / 'logspiral_ros/package.xml').read_text() == (REPO / 'package.xml').read_text()
    for folder, pattern in [('config', '*.yaml'), ('urdf', '*'), ('launch', '*.launch.py')]:
        expected = sorted(p.name for p in (REPO / folder).glob(pattern))
        assert sorted(p.name for p in (share / 'logspiral_ros' / folder).iterdir()) == expected
    lib = workspace / 'install/logspiral_ros/lib/logspiral_ros'
    assert sorted(p.name for p in lib.iterdir()) == sorted(EXECUTABLES)
    assert all(os.access(lib / name, os.X_OK) for name in EXECUTABLES)


def test_model_runs_through_ament_prefix_path(workspace, tmp_path):
    prefix = workspace / 'install/logspiral_ros'
    env = {**os.environ, 'AMENT_PREFIX_PATH': str(prefix),
           'PYTHONPATH': str(prefix / 'lib/python3.11/site-packages')}
    exe = ros2_run_resolve('logspiral_ros', 'model', env)
    # run from an unrelated folder: config must come from the installed share directory
    proc = subprocess.run([str(exe), 'design', '--json'], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert '"taper_deg"' in proc.stdout
    imported = subprocess.run(
        [sys.executable, '-c', 'import logspiral_ros, sys; print(logspiral_ros.__file__)'],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert str(prefix) in imported.stdout


def test_no_colcon_outputs_in_repo():
    for name in ('build', 'install', 'log'):
        assert not (REPO / name).exists() or shutil.which('git') is None or \
            subprocess.run(['git', 'check-ignore', '-q', name], cwd=REPO).returncode == 0


def test_installed_driver_runs_like_ros2_run(workspace, tmp_path):
    """`ros2 run logspiral_ros driver --ros-args --params-file <share>/config/driver_sim.yaml`:
    the installed node finds its package data and publishes across processes."""
    import signal

    from sensor_msgs.msg import JointState

    from ros_helpers import Recorder
    prefix = workspace / 'install/logspiral_ros'
    env = {**os.environ, 'AMENT_PREFIX_PATH': str(prefix),
           'PYTHONPATH': str(prefix / 'lib/python3.11/site-packages')}
    exe = ros2_run_resolve('logspiral_ros', 'driver', env)
    config = prefix / 'share/logspiral_ros/config/driver_sim.yaml'
    proc = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(config),
                             '-r', '__ns:=/installed', '-p', 'sim.load:=gripper'],
                            cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    probe = Recorder('installed_probe')
    try:
        probe.record(JointState, '/installed/motor/joint_states', lambda m: m.name[0])
        assert probe.wait(lambda: len(probe.rows['/installed/motor/joint_states']) > 50, 60), \
            proc.stderr.read() if proc.poll() is not None else 'no joint states'
        assert probe.rows['/installed/motor/joint_states'][-1][1] == 'gm6020'
    finally:
        probe.close()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert 'zero frames sent' in err
