"""Driver, kinematics and controller as separate processes, parameters from share/config.

    ros2 launch logspiral_ros bringup.launch.py sim:=true namespace:=gripper can_channel:=can0

The `bringup` executable starts the same nodes with the same files in one process,
for machines without launch.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from logspiral_ros.executables import BRINGUP

CONFIG = os.path.join(get_package_share_directory('logspiral_ros'), 'config')


def _node(executable, name, files, namespace, overrides, condition=None):
    # A node that exits (the driver refusing its parameters or finding no CAN device, a
    # crash, Ctrl-C) ends the whole launch: the others must not wait forever without it.
    return Node(package='logspiral_ros', executable=executable, name=name,
                namespace=namespace, output='screen', condition=condition,
                parameters=[os.path.join(CONFIG, f) for f in files] + [overrides],
                on_exit=Shutdown(reason=f'{name} exited'))


def generate_launch_description():
    sim = LaunchConfiguration('sim')
    namespace = LaunchConfiguration('namespace')
    channel = LaunchConfiguration('can_channel')
    driver_exe, driver_name, _, driver_files = BRINGUP[0]
    actions = [
        DeclareLaunchArgument('sim', default_value='true',
                              description='true: emulated GM6020 + simulated gripper'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace for every topic, e.g. gripper1'),
        DeclareLaunchArgument('can_channel', default_value='can0',
                              description='SocketCAN channel of the real motor'),
        # The driver's interface follows `sim`; the channel matters only on hardware.
        _node(driver_exe, driver_name, driver_files, namespace,
              {'interface': 'sim'}, IfCondition(sim)),
        _node(driver_exe, driver_name, driver_files, namespace,
              {'interface': 'socketcan', 'channel': channel}, UnlessCondition(sim)),
    ]
    actions += [_node(exe, name, files, namespace, {}) for exe, name, _, files in BRINGUP[1:]]
    return LaunchDescription(actions)
