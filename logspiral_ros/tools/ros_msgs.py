"""Small helpers shared by the nodes: ranged parameters, messages, the executables' main()."""
from __future__ import annotations

import contextlib
import math
import sys
from collections.abc import Callable, Iterator

import numpy as np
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


def point(xy: np.ndarray) -> Point:
    return Point(x=float(xy[0]), y=float(xy[1]), z=0.0)


def planar_pose(xy: np.ndarray, angle: float) -> Pose:
    """Pose in the x-y plane, rotated by angle about +z."""
    return Pose(position=point(xy),
                orientation=Quaternion(z=math.sin(0.5 * angle), w=math.cos(0.5 * angle)))


@contextlib.contextmanager
def quiet_at_shutdown(node: Node) -> Iterator[None]:
    """A callback that publishes races a signal's shutdown of the context: an RCLError
    once the context is gone is that shutdown (the process exits 0), not a fault."""
    try:
        yield
    except _rclpy.RCLError:
        if node.context.ok():
            raise


def run_node(factory: Callable[[], Node], name: str,
             config_errors: tuple[type[Exception], ...], args: list[str] | None = None,
             on_exit: Callable[[Node], object] = lambda node: None) -> int:
    """An executable's main(): one node on a single-threaded executor (no threads, no GIL
    contention with the node's own loops). A bad parameter (``config_errors``) is one line
    on stderr and exit code 1; SIGINT/SIGTERM end it with 0 after ``on_exit(node)``."""
    rclpy.init(args=args)
    executor = SingleThreadedExecutor()   # before the node: a signal may end the context
    try:
        node = factory()
    except config_errors as err:
        print(f'{name}: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    try:
        executor.add_node(node)
        with quiet_at_shutdown(node):     # a callback publishing as a signal ends the context
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        on_exit(node)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
