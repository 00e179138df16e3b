"""``bringup``: the driver, kinematics and controller nodes in one process.

    bringup [--sim | --rig | --hardware] [--namespace NS] [--can-channel CH] [--ros-args ...]

Same nodes, parameter files and arguments as ``launch/bringup.launch.py`` (which runs them
as separate processes), for machines without ``ros2 launch``. Everything after
``--ros-args`` is passed to rclpy; each ``-p NAME:=VALUE`` goes to the nodes that have
that parameter (``gripper.*`` to all three), and one no node has is refused.
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Iterator

import yaml
from rclpy.node import Node
from rclpy.parameter import Parameter

from logspiral_ros.executables import BRINGUP
from logspiral_ros.hardware.driver_core import ConfigError
from logspiral_ros.model.design import default_params_path
from logspiral_ros.ros.params import ParamError, check_values, resolvable_topic, unknown_error
from logspiral_ros.ros.runtime import run_nodes, split_args
from logspiral_ros.sim.child_process import ChildGone
from logspiral_ros.tools.cli import OneLineParser


def parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    split_args('bringup', argv)          # a malformed --ros-args part: one line, exit 2
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    own = argv[:len(argv) - len(ros_args)]
    parser = OneLineParser(prog='bringup', description=__doc__.split('\n\n')[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument('--sim', dest='bus', action='store_const', const='sim', default='sim',
                      help='emulated GM6020 + simulated gripper in this process (default)')
    mode.add_argument('--rig', dest='bus', action='store_const', const='rig',
                      help='the simulated rig of a sim_rig process (namespace and '
                      '--can-channel as its own)')
    mode.add_argument('--hardware', dest='bus', action='store_const', const='socketcan',
                      help='the real motor on SocketCAN')
    parser.add_argument('--namespace', default='', help='namespace for every topic')
    parser.add_argument('--can-channel', default='can0',
                        help="SocketCAN channel (hardware), or the sim_rig's channel (rig)")
    parser.add_argument('--nodes', nargs='+', choices=[exe for exe, *_ in BRINGUP],
                        default=[exe for exe, *_ in BRINGUP],
                        help='which nodes this process runs (default all three); the '
                        'controller next to the driver runs on the fast path')
    args = parser.parse_args(own)
    parser.check_namespace(args.namespace)
    return args, ros_args


_FLOAT = re.compile(r'^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$')


def rcl_value(text: str) -> object:
    """A ``-p`` value as rcl reads it: YAML, and ``1e-3``-style numbers are doubles (YAML
    1.1 would leave them strings)."""
    value = yaml.safe_load(text)
    return float(value) if isinstance(value, str) and _FLOAT.match(value) else value


def split_overrides(ros_args: list[str]) -> tuple[list[str], dict[str, object]]:
    """The user's ``-p [NODE:]NAME:=VALUE`` rules apart from the rest of the ROS arguments;
    keys are NAME, or ``NODE:NAME`` for one node."""
    rest, overrides = [], {}
    i = 0
    while i < len(ros_args):
        arg = ros_args[i]
        if arg in ('-p', '--param') and i + 1 < len(ros_args) and ':=' in ros_args[i + 1]:
            name, value = ros_args[i + 1].split(':=', 1)
            overrides[name] = rcl_value(value)
            i += 2
            continue
        rest.append(arg)
        i += 1
    return rest, overrides


def route_overrides(overrides: dict[str, object], nodes: list[str]
                    ) -> dict[str, list[Parameter]]:
    """executable -> the user's overrides its node has (``NODE:NAME``: that node only, as
    rcl reads it); ParamError for a name no node of ``nodes`` has."""
    tables = {exe: {p.name for p in node_class(target).parameter_table()}
              for exe, _, target, _ in BRINGUP if exe in nodes}
    node_names = {name: exe for exe, name, _, _ in BRINGUP if exe in nodes}
    routed: dict[str, list[Parameter]] = {exe: [] for exe in tables}
    for key, value in overrides.items():
        node, _, name = key.rpartition(':')
        if node and node not in node_names:
            raise ParamError(f'{key}: no node {node!r} in this process; allowed: '
                             + ', '.join(node_names))
        candidates = [node_names[node]] if node else list(tables)
        owners = [exe for exe in candidates if name in tables[exe]]
        if not owners:
            raise unknown_error(name, sorted(set().union(*tables.values())), 'any node',
                                ', '.join(f'{exe} --help' for exe in tables))
        for exe in owners:
            routed[exe].append(Parameter(name, value=value))
    return routed


def rclpy_args(args: argparse.Namespace, ros_args: list[str]) -> list[str]:
    """Every node's parameter file, the namespace remap, then the user's other --ros-args."""
    config = default_params_path().parent
    files = dict.fromkeys(f for *_, node_files in BRINGUP for f in node_files)
    out = ['bringup', '--ros-args']
    for name in files:
        out += ['--params-file', str(config / name)]
    if args.namespace:
        out += ['-r', f"__ns:=/{args.namespace.strip('/')}"]
    return out + ros_args[1:]


def driver_overrides(args: argparse.Namespace) -> list[Parameter]:
    if args.bus == 'sim':
        return [Parameter('interface', value='sim')]
    return [Parameter('interface', value=args.bus),
            Parameter('channel', value=args.can_channel)]


def node_class(target: str) -> type[Node]:
    """'package.module:Class' of the BRINGUP table -> the class."""
    module_name, class_name = target.split(':')
    return getattr(importlib.import_module(module_name), class_name)


def node_overrides(args: argparse.Namespace, routed: dict[str, list[Parameter]]
                   ) -> list[tuple[str, type[Node], list[Parameter]]]:
    """(node name, class, the user's overrides it has) of BRINGUP, in order; the driver's
    interface follows --sim/--rig/--hardware unless the user set it."""
    out = []
    for executable, name, target, _ in BRINGUP:
        if executable not in args.nodes:
            continue
        overrides = list(routed.get(executable, []))
        if executable == 'driver':
            given = {p.name for p in overrides}
            overrides = [p for p in driver_overrides(args) if p.name not in given] + overrides
        out.append((name, node_class(target), overrides))
    return out


def check_overrides(nodes: list[tuple[str, type[Node], list[Parameter]]]) -> None:
    """Each ``-p`` value on its own rules (type, range, the design's range of a gripper.*
    value) in every node before the first is built: the driver, built first, opens the
    bus. What depends on other values, possibly from a params file (the design as a
    whole, diameter_min_m <= diameter_max_m, ...), each node checks when it is built."""
    for name, cls, overrides in nodes:
        given = {p.name: p.value for p in overrides}
        table = cls.parameter_table(given['interface']) if 'interface' in given \
            else cls.parameter_table()
        check_values(table, given, name, resolvable_topic)


def create_nodes(args: argparse.Namespace, routed: dict[str, list[Parameter]]
                 ) -> Iterator[Node]:
    """The nodes, built in run_nodes (a signal while checking is a clean exit too)."""
    nodes = node_overrides(args, routed)
    check_overrides(nodes)
    for _, cls, overrides in nodes:
        yield cls(parameter_overrides=overrides)


def stop_output(node: Node) -> None:
    """The driver zeroes the motor on the way out (it is built first, so stopped last)."""
    if hasattr(node, 'stop_output'):
        node.stop_output()


def main(argv: list[str] | None = None) -> int:
    args, ros_args = parse(sys.argv[1:] if argv is None else argv)
    ros_args, overrides = split_overrides(ros_args)
    try:
        routed = route_overrides(overrides, args.nodes)
    except ParamError as err:
        print(f'bringup: {err}', file=sys.stderr)
        return 1
    return run_nodes(lambda: create_nodes(args, routed), 'bringup',
                     rclpy_args(args, ros_args), on_exit=stop_output,
                     config_errors=(ConfigError, ChildGone))


if __name__ == '__main__':
    sys.exit(main())
