"""config/*.yaml against the nodes' parameter tables: every name known, every value
allowed, and no default restated (a node-specific entry would silently beat `-p`)."""
from pathlib import Path

import pytest
import yaml

from logspiral_ros.nodes.controller import SmcController
from logspiral_ros.nodes.driver import DriverNode
from logspiral_ros.nodes.kinematics import KinematicsNode
from logspiral_ros.ros.params import ParamError, check, gripper_table

CONFIG = Path(__file__).resolve().parents[1] / 'config'
TABLES = {'gm6020_driver': DriverNode.parameter_table('sim'),
          'kinematics': KinematicsNode.parameter_table(),
          'smc_controller': SmcController.parameter_table()}


def flatten(values: dict, prefix: str = '') -> dict:
    out = {}
    for key, value in values.items():
        if isinstance(value, dict):
            out.update(flatten(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def sections():
    for path in sorted(CONFIG.glob('*.yaml')):
        for section, body in yaml.safe_load(path.read_text()).items():
            yield path.name, section, flatten(body['ros__parameters'])


@pytest.mark.parametrize('name, section, values', list(sections()),
                         ids=lambda v: v if isinstance(v, str) else '')
def test_every_entry_is_a_known_allowed_non_default_value(name, section, values):
    if section == '/**':                          # the design: its one definition
        table = {p.name: p for p in gripper_table()}
        assert set(values) == set(table), name
        return
    node = section.rsplit('/', 1)[-1]
    # the driver's defaults depend on its interface (thread_priority): the file's, else
    # the node's default one
    table = {p.name: p for p in (DriverNode.parameter_table(values.get('interface', 'socketcan'))
                                 if node == 'gm6020_driver' else TABLES[node])}
    for key, value in values.items():
        assert key in table, f'{name}: {key} is not a parameter of {section}'
        assert check(table[key], value) == value, f'{name}: {key}'
        assert value != table[key].default, f'{name}: {key} restates the default'


def test_the_check_refuses_what_a_file_could_hold_wrongly():
    table = {p.name: p for p in TABLES['smc_controller']}
    for key, bad in (('smc.ks_n', 500.0), ('smc.ks_n', 15), ('wiring', 'fast'),
                     ('contact.enabled', 'yes')):
        with pytest.raises(ParamError, match=key):
            check(table[key], bad)


def test_bringup_hands_each_override_to_the_nodes_that_have_it():
    from logspiral_ros.nodes.bringup import route_overrides
    everyone = ['driver', 'kinematics', 'controller']
    routed = route_overrides({'smc.ks_n': 15.0, 'gripper.scale': 0.9, 'interface': 'sim'},
                             everyone)
    names = {exe: {p.name for p in params} for exe, params in routed.items()}
    assert names == {'driver': {'gripper.scale', 'interface'},
                     'kinematics': {'gripper.scale'},
                     'controller': {'smc.ks_n', 'gripper.scale'}}
    with pytest.raises(ParamError, match='smc.ks_n'):     # no node of the process has it
        route_overrides({'smc.ks_n': 15.0}, ['driver', 'kinematics'])


def test_bringup_reads_values_and_node_prefixes_as_rcl_does():
    from logspiral_ros.nodes.bringup import rcl_value, route_overrides
    assert rcl_value('1e-3') == 1e-3 and rcl_value('5e2') == 500.0 and rcl_value('2') == 2
    assert rcl_value('[1, 2]') == [1, 2] and rcl_value('can1') == 'can1'
    routed = route_overrides({'smc_controller:feedback_timeout_s': 0.2,
                              'publish_rate_hz': 100.0}, ['driver', 'kinematics', 'controller'])
    names = {exe: {p.name for p in params} for exe, params in routed.items()}
    assert names == {'driver': {'publish_rate_hz'}, 'kinematics': {'publish_rate_hz'},
                     'controller': {'feedback_timeout_s'}}
    with pytest.raises(ParamError, match='no node'):
        route_overrides({'gm6020:channel': 'x'}, ['driver'])
