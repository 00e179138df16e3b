"""launch/ cannot be installed here: check the launch file against recording stand-ins."""
import importlib.util
import sys
import types
from pathlib import Path

import pytest

from logspiral_ros.executables import EXECUTABLES
from logspiral_ros.nodes.bringup import parse

REPO = Path(__file__).resolve().parents[1]


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _kind(name: str) -> type:
    return type(name, (_Recorder,), {})


@pytest.fixture
def launch_description(monkeypatch):
    fakes = {
        'launch': {'LaunchDescription': _Recorder},
        'launch.actions': {'DeclareLaunchArgument': _kind('DeclareLaunchArgument'),
                           'Shutdown': _kind('Shutdown')},
        'launch.conditions': {'IfCondition': _kind('IfCondition')},
        'launch.substitutions': {'LaunchConfiguration': _kind('LaunchConfiguration'),
                                 'PythonExpression': _kind('PythonExpression')},
        'launch_ros': {}, 'launch_ros.actions': {'Node': _kind('Node')},
        'ament_index_python.packages': {
            'get_package_share_directory': lambda name: str(REPO)},
    }
    for name, attrs in fakes.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('bringup_launch',
                                                  REPO / 'launch/bringup.launch.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


def _nodes(description):
    return [a for a in description.args[0] if type(a).__name__ == 'Node']


def _wiring(node) -> str | None:
    condition = node.kwargs.get('condition')
    return None if condition is None else condition.args[0].args[0][2]


def test_launch_starts_the_suite_with_installed_config(launch_description):
    actions = launch_description.args[0]
    arguments = {a.args[0]: a.kwargs['default_value'] for a in actions
                 if type(a).__name__ == 'DeclareLaunchArgument'}
    assert arguments == {'sim': 'true', 'namespace': '', 'can_channel': 'can0',
                         'wiring': 'local'}
    choices = {a.args[0]: a.kwargs.get('choices') for a in actions
               if type(a).__name__ == 'DeclareLaunchArgument'}
    assert choices['sim'] == ['true', 'false'] and choices['wiring'] == ['local', 'topics']
    nodes = _nodes(launch_description)
    for node in nodes:
        assert node.kwargs['executable'] in EXECUTABLES
        assert node.kwargs['package'] == 'logspiral_ros'
        for path in node.kwargs.get('parameters', [])[:-1]:
            assert Path(path).is_file(), path
    by_wiring = {}
    for node in nodes:
        by_wiring.setdefault(_wiring(node), []).append(node.kwargs['executable'])
    # local (the default): driver + controller in one bringup process, kinematics apart
    assert by_wiring == {"' == 'local'": ['bringup'], "' == 'topics'": ['driver', 'controller'],
                         None: ['kinematics'], "' == 'true'": ['sim_rig']}


def test_sim_starts_the_rig_process_and_the_driver_connects_to_it(launch_description):
    nodes = {n.kwargs['executable']: n for n in _nodes(launch_description)}
    rig, driver, gripper = nodes['sim_rig'], nodes['driver'], nodes['bringup']
    assert rig.kwargs['condition'].args[0].args[0][1].args[0] == 'sim'   # only with sim:=true
    # the rig serves the channel the driver is given (same LaunchConfiguration)
    assert rig.kwargs['parameters'][-1]['channel'].args[0] == 'can_channel'
    assert driver.kwargs['parameters'][-1]['channel'].args[0] == 'can_channel'
    interface = driver.kwargs['parameters'][-1]['interface'].args[0]
    assert interface[0] == "'rig' if '" and interface[2] == "' == 'true' else 'socketcan'"
    arguments = gripper.kwargs['arguments']
    mode = arguments[arguments.index('--can-channel') - 1].args[0]
    assert mode[0] == "'--rig' if '"

    def evaluate(parts, sim):          # what PythonExpression gives for sim:=<sim>
        return eval(''.join(p if isinstance(p, str) else sim for p in parts))  # noqa: S307
    assert (evaluate(mode, 'true'), evaluate(mode, 'false')) == ('--rig', '--hardware')
    assert (evaluate(interface, 'true'), evaluate(interface, 'false')) == ('rig', 'socketcan')
    assert parse(['--rig', '--can-channel', 'x'])[0].bus == 'rig'


def test_the_local_process_runs_driver_and_controller(launch_description):
    (gripper,) = [n for n in _nodes(launch_description) if n.kwargs['executable'] == 'bringup']
    assert 'name' not in gripper.kwargs       # one remap would rename both nodes
    stand_in = {'PythonExpression': '--rig', 'LaunchConfiguration': 'can0'}
    arguments = [a if isinstance(a, str) else stand_in[type(a).__name__]
                 for a in gripper.kwargs['arguments']]
    args, _ = parse(arguments)
    assert args.nodes == ['driver', 'controller'] and args.bus == 'rig'


def test_a_node_that_exits_ends_the_launch(launch_description):
    """A driver that cannot start (no CAN device, a bad parameter) must not leave the
    kinematics and controller waiting forever: every process's exit shuts the launch down."""
    for node in _nodes(launch_description):
        action = node.kwargs['on_exit']
        assert type(action).__name__ == 'Shutdown' and 'exited' in action.kwargs['reason']


def test_only_the_observing_kinematics_process_is_niced(launch_description):
    """The 1 kHz loop's processes keep their priority; kinematics yields the CPU to them."""
    prefixes = {n.kwargs['executable']: n.kwargs.get('prefix') for n in _nodes(launch_description)}
    assert prefixes.pop('kinematics') == 'nice -n 10'
    assert set(prefixes.values()) == {None}
