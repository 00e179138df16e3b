"""``sim_rig``: node ``sim_rig``, the simulated rig (emulated GM6020s, gripper plant, object,
``sim/*`` ground truth) in a process of its own; the driver connects with ``interface: rig``.

The rig serves its CAN bus on a local socket (``sim/socket_bus.py``). Its parameters and
ground-truth topics are ``ros/rig.py``, which the driver's in-process rig (``interface:
sim``) uses too. The world itself (motors, plant, socket) runs in a child process without
ROS (``sim/world_process.py``): this node's publishing keeps no GIL its 1 kHz thread needs.

Apart, the simulated world outlives a driver (a restart, a crash) and its 1 kHz emulator
thread and the plant hold no GIL the driver's fast path needs. The driver runs exactly as
on hardware either way; everything simulated lives here, in ``ros/rig.py`` and in ``sim/``.
"""
from __future__ import annotations

import sys

from rclpy.node import Node

from logspiral_ros.hardware.driver_core import ConfigError
from logspiral_ros.ros.params import Param, declare, gripper_table
from logspiral_ros.ros.rig import (
    RIG_FAULT_PARAMS, SERVED_RIG_PARAMS, SHARED_DRIVER_PARAMS, open_rig, rig_channel,
    rig_config)
from logspiral_ros.ros.runtime import node_args, run_nodes
from logspiral_ros.sim.child_process import ChildGone


class SimRigNode(Node):
    """The rig served on ``rig_channel(namespace, channel)`` until the process ends."""

    @staticmethod
    def parameter_table() -> tuple[Param, ...]:
        return SHARED_DRIVER_PARAMS + SERVED_RIG_PARAMS + RIG_FAULT_PARAMS + tuple(gripper_table())

    def __init__(self, **kwargs) -> None:
        super().__init__('sim_rig', automatically_declare_parameters_from_overrides=True,
                         **kwargs)
        self.p = declare(self, self.parameter_table())
        channel = rig_channel(self.get_namespace(), self.p['channel'])
        self.rig = open_rig(self, self.p, rig_config(
            self.p, channel, tuple(self.p['motor.ids']), self.p['voltage_full_scale_raw'],
            serve=True))
        try:
            self.rig.start()
        except BaseException:
            self.stop()                     # the world's process (and its socket) go with us
            raise
        if self.rig.priority_error:
            self.get_logger().warning(self.rig.priority_error)
        obj = self.rig.config.object_diameter
        self.get_logger().info(
            f"serving {self.p['channel']!r}: motors {list(self.p['motor.ids'])}, load "
            f"{self.p['sim.load']}" + (f', object {obj * 1e3:.0f} mm' if obj else ''))

    def stop(self) -> None:
        """The world stops, its process ends, the socket closes."""
        if self.rig is not None:
            self.rig.stop()
            self.rig = None


def main(args: list[str] | None = None) -> int:
    args = node_args('sim_rig', __doc__.split('\n\n')[0], (SimRigNode.parameter_table(),),
                     args)
    # the world's process gone (killed): one line, exit 1
    return run_nodes(lambda: [SimRigNode()], 'sim_rig', args, on_exit=SimRigNode.stop,
                     config_errors=(ConfigError, ChildGone))


if __name__ == '__main__':
    sys.exit(main())
