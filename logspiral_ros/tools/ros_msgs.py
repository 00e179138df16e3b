"""Small helpers shared by the nodes: ranged parameters, messages, the executables' main()."""
from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterable

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import InvalidParameterValueException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node


class ParamError(ValueError):
    """One line naming the parameter and its allowed range (the node exits with code 1)."""


def declare_float(node: Node, name: str, default: float, low: float, high: float,
                  description: str, read_only: bool = False) -> float:
    desc = ParameterDescriptor(
        description=f'{description} [{low:g}, {high:g}]', read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=float(low), to_value=float(high))])
    return float(_declare(node, name, float(default), desc, f'a number in [{low:g}, {high:g}]'))


def declare_int(node: Node, name: str, default: int, low: int, high: int,
                description: str, read_only: bool = True) -> int:
    desc = ParameterDescriptor(description=f'{description} [{low}, {high}]', read_only=read_only,
                               integer_range=[IntegerRange(from_value=low, to_value=high, step=1)])
    return int(_declare(node, name, int(default), desc, f'an integer in [{low}, {high}]'))


def declare_value(node: Node, name: str, default, description: str, allowed: str,
                  read_only: bool = True):
    desc = ParameterDescriptor(description=description, read_only=read_only)
    return _declare(node, name, default, desc, allowed)


def _declare(node: Node, name: str, default, desc: ParameterDescriptor, allowed: str):
    try:
        value = node.declare_parameter(name, default, desc).value
    except (InvalidParameterValueException, ParameterException, TypeError) as err:
        raise ParamError(f'{name}: must be {allowed} ({type(err).__name__})') from None
    if isinstance(default, float) and not math.isfinite(value):
        raise ParamError(f'{name}: must be {allowed}, got {value!r}')
    return value


def stamp_from_seconds(seconds: float) -> Time:
    """builtin_interfaces/Time from float seconds (e.g. a CAN frame's timestamp)."""
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def point(xy: np.ndarray) -> Point:
    return Point(x=float(xy[0]), y=float(xy[1]), z=0.0)


def planar_pose(xy: np.ndarray, angle: float) -> Pose:
    """Pose in the x-y plane, rotated by angle about +z."""
    return Pose(position=point(xy),
                orientation=Quaternion(z=math.sin(0.5 * angle), w=math.cos(0.5 * angle)))


def run_nodes(create: Callable[[], Iterable[Node]], name: str,
              config_errors: tuple[type[Exception], ...], args: list[str] | None = None,
              on_exit: Callable[[Node], object] = lambda node: None) -> int:
    """An executable's main(): the nodes ``create`` yields, on one single-threaded executor
    (a multi-threaded one starves the 1 kHz loops: GIL). A bad parameter (``config_errors``)
    is one line on stderr and exit code 1. SIGINT/SIGTERM end it with 0, also while the
    nodes are being built or a callback publishes; ``on_exit`` runs for every node built,
    last first."""
    rclpy.init(args=args)
    executor = SingleThreadedExecutor()   # before the nodes: a signal may end the context
    nodes: list[Node] = []
    code = 0
    try:
        for node in create():
            nodes.append(node)
            executor.add_node(node)
        executor.spin()
    except config_errors as err:
        print(f'{name}: {err}', file=sys.stderr)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        if rclpy.ok():                    # not the context a signal ended: a real fault
            raise
    finally:
        for node in reversed(nodes):
            on_exit(node)
            node.destroy_node()
        executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown()
    return code
