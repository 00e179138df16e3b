"""launch/ cannot be installed here: check the launch file against recording stand-ins."""
import importlib.util
import sys
import types
from pathlib import Path

import pytest

from logspiral_ros.executables import EXECUTABLES

REPO = Path(__file__).resolve().parents[1]


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


@pytest.fixture
def launch_description(monkeypatch):
    fakes = {
        'launch': {'LaunchDescription': _Recorder},
        'launch.actions': {'DeclareLaunchArgument': _Recorder, 'Shutdown': type('Shutdown', (_Recorder,), {})},
        'launch.conditions': {'IfCondition': _Recorder, 'UnlessCondition': _Recorder},
        'launch.substitutions': {'LaunchConfiguration': _Recorder},
        'launch_ros': {}, 'launch_ros.actions': {'Node': _Recorder},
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


def test_launch_starts_the_suite_with_installed_config(launch_description):
    actions = launch_description.args[0]
    arguments = {a.args[0] for a in actions if 'default_value' in a.kwargs}
    assert arguments == {'sim', 'namespace', 'can_channel'}
    nodes = [a for a in actions if 'executable' in a.kwargs]
    assert sorted(n.kwargs['executable'] for n in nodes) == \
        ['controller', 'driver', 'driver', 'kinematics']
    for node in nodes:
        assert node.kwargs['executable'] in EXECUTABLES
        assert node.kwargs['package'] == 'logspiral_ros'
        for path in node.kwargs['parameters'][:-1]:
            assert Path(path).is_file(), path
    drivers = [n for n in nodes if n.kwargs['executable'] == 'driver']
    assert {d.kwargs['parameters'][-1]['interface'] for d in drivers} == {'sim', 'socketcan'}


def test_a_node_that_exits_ends_the_launch(launch_description):
    """A driver that cannot start (no CAN device, a bad parameter) must not leave the
    kinematics and controller waiting forever: every node's exit shuts the launch down."""
    nodes = [a for a in launch_description.args[0] if 'executable' in a.kwargs]
    for node in nodes:
        action = node.kwargs['on_exit']
        assert type(action).__name__ == 'Shutdown' and 'exited' in action.kwargs['reason']
