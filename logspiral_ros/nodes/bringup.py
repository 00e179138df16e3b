"""``bringup``: the driver, kinematics and controller nodes in one process.

    bringup [--sim | --hardware] [--namespace NS] [--can-channel CH] [--ros-args ...]

Same nodes, parameter files and arguments as ``launch/bringup.launch.py`` (which runs them
as separate processes), for machines without ``ros2 launch``. Everything after
``--ros-args`` is passed to rclpy (e.g. ``-p sim.load:=inertia``).
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Iterator

from rclpy.node import Node
from rclpy.parameter import Parameter

from logspiral_ros.executables import BRINGUP
from logspiral_ros.hardware.driver_core import ConfigError
from logspiral_ros.model.design import default_params_path
from logspiral_ros.tools.cli import OneLineParser
from logspiral_ros.tools.ros_msgs import ParamError, run_nodes

_NAMESPACE = re.compile(r'^(/?[A-Za-z][A-Za-z0-9_]*)*/?$')


def parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    own = argv[:len(argv) - len(ros_args)]
    parser = OneLineParser(prog='bringup', description=__doc__.split('\n\n')[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument('--sim', dest='sim', action='store_true', default=True,
                      help='emulated GM6020 + simulated gripper (default)')
    mode.add_argument('--hardware', dest='sim', action='store_false',
                      help='the real motor on SocketCAN')
    parser.add_argument('--namespace', default='', help='namespace for every topic')
    parser.add_argument('--can-channel', default='can0', help='SocketCAN channel (hardware)')
    args = parser.parse_args(own)
    if not _NAMESPACE.match(args.namespace):
        parser.error(f'--namespace: not a valid ROS namespace: {args.namespace!r}')
    return args, ros_args


def rclpy_args(args: argparse.Namespace, ros_args: list[str]) -> list[str]:
    """Every node's parameter file, the namespace remap, then the user's own --ros-args."""
    config = default_params_path().parent
    files = dict.fromkeys(f for *_, node_files in BRINGUP for f in node_files)
    out = ['bringup', '--ros-args']
    for name in files:
        out += ['--params-file', str(config / name)]
    if args.namespace:
        out += ['-r', f"__ns:=/{args.namespace.strip('/')}"]
    return out + ros_args[1:]


def driver_overrides(args: argparse.Namespace) -> list[Parameter]:
    if args.sim:
        return [Parameter('interface', value='sim')]
    return [Parameter('interface', value='socketcan'),
            Parameter('channel', value=args.can_channel)]


def node_class(target: str) -> type[Node]:
    """'package.module:Class' of the BRINGUP table -> the class."""
    module_name, class_name = target.split(':')
    return getattr(importlib.import_module(module_name), class_name)


def create_nodes(args: argparse.Namespace) -> Iterator[Node]:
    """Instantiate the nodes of BRINGUP in order; the driver gets the interface override."""
    for executable, _, target, _ in BRINGUP:
        overrides = driver_overrides(args) if executable == 'driver' else []
        yield node_class(target)(parameter_overrides=overrides)


def stop_output(node: Node) -> None:
    """The driver zeroes the motor on the way out (it is built first, so stopped last)."""
    if hasattr(node, 'stop_output'):
        node.stop_output()


def main(argv: list[str] | None = None) -> int:
    args, ros_args = parse(sys.argv[1:] if argv is None else argv)
    return run_nodes(lambda: create_nodes(args), 'bringup', (ConfigError, ParamError),
                     rclpy_args(args, ros_args), on_exit=stop_output)


if __name__ == '__main__':
    sys.exit(main())
