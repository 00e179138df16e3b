"""Every executable: a malformed --ros-args part, a missing or broken params file, a bad
flag are one line and exit 2; --help is usage and exit 0 without opening anything."""
import pytest

from ros_helpers import one_line_error, run_exe

pytestmark = pytest.mark.slow

NODES = ('driver', 'kinematics', 'controller', 'bringup', 'record')


@pytest.fixture(scope='module')
def bad_yaml(tmp_path_factory):
    path = tmp_path_factory.mktemp('yaml') / 'bad.yaml'
    path.write_text('a: [\n')
    return str(path)


@pytest.mark.parametrize('ros_args, says', [
    (['-p'], 'trailing -p'),
    (['-p', 'foo'], "cannot parse '-p foo': expected -p NAME:=VALUE"),
    (['-r', 'foo'], "cannot parse '-r foo': expected -r FROM:=TO"),
    (['-p', 'channel:='], 'channel:='),
    (['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml'), (['-r'], 'trailing -r'),
])
def test_malformed_ros_arguments_are_one_line(ros_args, says):
    proc = run_exe('driver', '--ros-args', *ros_args)
    assert proc.returncode == 2 and says in one_line_error(proc)


@pytest.mark.parametrize('exe', NODES + ('replay',))
def test_every_executable_parses_ros_arguments_first(exe):
    pre = ['bag'] if exe == 'replay' else []
    proc = run_exe(exe, *pre, '--ros-args', '-p', 'foo')
    assert proc.returncode == 2 and "'-p foo'" in one_line_error(proc)


@pytest.mark.parametrize('exe', ('kinematics', 'bringup'))
def test_a_params_file_that_is_not_yaml_is_one_line(exe, bad_yaml):
    proc = run_exe(exe, '--ros-args', '--params-file', bad_yaml)
    assert proc.returncode == 2 and 'bad.yaml' in one_line_error(proc)


@pytest.mark.parametrize('exe', ('driver', 'kinematics', 'controller'))
def test_help_is_usage_and_the_parameters_exit_0(exe):
    proc = run_exe(exe, '--help', '--ros-args', '-p', 'interface:=socketcan')
    assert proc.returncode == 0 and proc.stderr == ''
    assert proc.stdout.startswith(f'usage: {exe}') and 'parameters (give with' in proc.stdout


@pytest.mark.parametrize('exe, args, says', [
    ('controller', ['-p', 'smc.kss_n:=15.0'], 'did you mean smc.ks_n?'),
    ('kinematics', ['-p', 'publish_rate:=10.0'], 'did you mean publish_rate_hz?'),
    ('kinematics', ['-p', 'source_topic:=bad topic!'], 'source_topic: allowed a valid ROS'),
    ('driver', ['-p', 'motor.zero_offsets_rad:=[.nan]'], 'motor.zero_offsets_rad: allowed'),
    ('driver', ['-p', 'motor.zero_offsets_rad:=[0]'],
     'motor.zero_offsets_rad: [0] holds integers, the parameter floats: write [0.0]'),
    ('controller', ['-p', 'smc.ks_n:=15'],
     'smc.ks_n: 15 is an integer, the parameter a float: write 15.0 (allowed a finite'),
    # out of range: the range alone (15.0 would not help)
    ('controller', ['-p', 'smc.ks_n:=999'], 'smc.ks_n: allowed a finite number in [0, 200], '
     'got 999'),
    ('bringup', ['-p', 'smc.kss_n:=15.0'], 'unknown parameter of any node'),
    ('driver', ['-p', 'interface:=sim', '-p', 'plant.max_substep_s:=0.0'], 'plant: '),
    # a minimum tension the straight body cannot hold: 'open' would be a curl
    ('controller', ['-p', 'tension_min_n:=9.0'], 'tension_min_n: 9.0 N curls this design'),
])
def test_bad_parameters_are_one_line_exit_1(exe, args, says):
    proc = run_exe(exe, '--ros-args', *args)
    assert proc.returncode == 1 and says in one_line_error(proc)


@pytest.mark.parametrize('args, says', [
    (['-p', 'smc.ks_n:=500.0'], 'smc.ks_n: allowed'),
    (['-p', 'kinematics:source_topic:=1bad'], 'source_topic: allowed a valid ROS'),
    (['-p', 'gripper.scale:=1.5'], 'gripper.scale: must be in (0, 1)'),
])
def test_bringup_refuses_a_bad_value_before_the_driver_opens_the_bus(args, says):
    """The driver is built first and opens its bus: on a channel that does not exist it
    would fail first ('channel: cannot open'), so the value's line shows nothing was."""
    proc = run_exe('bringup', '--hardware', '--can-channel', 'nosuch0', '--ros-args', *args)
    assert proc.returncode == 1 and says in one_line_error(proc)


@pytest.mark.unit
def test_bringup_checks_each_value_alone_so_a_params_file_can_complete_it():
    """What depends on other values is left to the nodes, which also read the user's params
    files: a minimum above the default maximum (the file raises it) passes the check, and
    so does a gripper.* value the default design would not fit with."""
    from logspiral_ros.nodes import bringup
    args, _ = bringup.parse(['--sim'])
    routed = bringup.route_overrides(
        {'diameter_min_m': 0.1, 'gripper.cable_half_gap_ratio': 0.01}, args.nodes)
    bringup.check_overrides(bringup.node_overrides(args, routed))
    with pytest.raises(bringup.ParamError, match='diameter_min_m: allowed'):
        routed = bringup.route_overrides({'diameter_min_m': 5.0}, args.nodes)
        bringup.check_overrides(bringup.node_overrides(args, routed))


@pytest.mark.parametrize('exe, args, says', [
    ('record', ['--queue-depth', '0'], '--queue-depth: allowed an integer in [1, 100000]'),
    ('record', ['--namespace', '1bad'], 'a token that starts with a number'),
    ('replay', ['bag', '--namespace', '1bad'], 'a token that starts with a number'),
    ('bringup', ['--namespace', '1bad'], 'a token that starts with a number'),
])
def test_a_bad_flag_value_is_one_line_exit_2_and_creates_nothing(tmp_path, exe, args, says):
    out = ['-o', str(tmp_path / 'bag')] if exe == 'record' else []
    proc = run_exe(exe, *out, *args)
    line = one_line_error(proc)
    assert proc.returncode == 2 and says in line and not line.endswith(':')
    assert not (tmp_path / 'bag').exists()


def test_record_refuses_an_output_that_exists(tmp_path):
    proc = run_exe('record', '-o', str(tmp_path))
    assert proc.returncode == 2 and 'exists' in one_line_error(proc)


@pytest.mark.unit
def test_the_entry_point_answers_help_and_names_an_unknown_executable(capsys):
    from logspiral_ros.__main__ import main
    assert main(['--help']) == 0 and 'executables: bringup' in capsys.readouterr().out
    assert main(['nosuch']) == 2
    assert "unknown executable 'nosuch'; allowed: bringup" in capsys.readouterr().err
