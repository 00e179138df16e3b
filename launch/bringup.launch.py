"""The suite, parameters from share/config:

    ros2 launch logspiral_ros bringup.launch.py sim:=true namespace:=gripper can_channel:=can0

wiring:=local (default): the driver and the controller run in one process (``bringup
--nodes driver controller``) so the controller's update runs in the driver's CAN thread on
each feedback frame (the fast path); kinematics runs in its own process. wiring:=topics:
three processes joined by motor/joint_states and motor/command (as with a controller on
another machine). sim:=true adds the simulated rig (``sim_rig``: emulated GM6020, gripper
plant, ``sim/*``) as a process of its own, which the driver reaches over a local socket
(``interface: rig``): the simulated world keeps running when the driver restarts. The
`bringup` executable starts all three in one process, for machines without launch.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from logspiral_ros.executables import BRINGUP, nice_prefix

CONFIG = os.path.join(get_package_share_directory('logspiral_ros'), 'config')
_FILES = {exe: files for exe, _, _, files in BRINGUP} | {'sim_rig': ['gripper.yaml']}


def _on_exit(what: str) -> Shutdown:
    # A process that exits (the driver refusing its parameters or finding no CAN device, a
    # crash, Ctrl-C) ends the whole launch: the others must not wait forever without it.
    return Shutdown(reason=f'{what} exited')


def _node(executable, name, namespace, overrides=None, condition=None):
    files = [os.path.join(CONFIG, f) for f in _FILES[executable]]
    prefix = ' '.join(nice_prefix(executable)) or None   # observers yield the CPU to the loop
    return Node(package='logspiral_ros', executable=executable, name=name,
                namespace=namespace, output='screen', condition=condition,
                parameters=files + ([overrides] if overrides else []),
                on_exit=_on_exit(name), prefix=prefix)


def generate_launch_description():
    sim = LaunchConfiguration('sim')
    namespace = LaunchConfiguration('namespace')
    channel = LaunchConfiguration('can_channel')
    wiring = LaunchConfiguration('wiring')
    local = IfCondition(PythonExpression(["'", wiring, "' == 'local'"]))
    topics = IfCondition(PythonExpression(["'", wiring, "' == 'topics'"]))
    simulated = IfCondition(PythonExpression(["'", sim, "' == 'true'"]))
    mode = PythonExpression(["'--rig' if '", sim, "' == 'true' else '--hardware'"])
    driver = {'interface': PythonExpression(["'rig' if '", sim, "' == 'true' else 'socketcan'"]),
              'channel': channel}
    return LaunchDescription([
        # exactly true or false: anything else (True, 1) would silently mean hardware
        DeclareLaunchArgument('sim', default_value='true', choices=['true', 'false'],
                              description='true: emulated GM6020 + simulated gripper'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace for every topic, e.g. gripper1'),
        DeclareLaunchArgument('can_channel', default_value='can0',
                              description='SocketCAN channel of the real motor'),
        DeclareLaunchArgument('wiring', default_value='local', choices=['local', 'topics'],
                              description='local: driver + controller in one process (the '
                              'fast path); topics: three processes'),
        # no node name here: one remap would rename both nodes of the process
        Node(package='logspiral_ros', executable='bringup', namespace=namespace,
             output='screen', condition=local, on_exit=_on_exit('driver + controller'),
             arguments=['--nodes', 'driver', 'controller', mode, '--can-channel', channel]),
        _node('driver', 'gm6020_driver', namespace, driver, topics),
        _node('controller', 'smc_controller', namespace, None, topics),
        _node('kinematics', 'kinematics', namespace),
        # the simulated world, on the channel the driver connects to
        _node('sim_rig', 'sim_rig', namespace, {'channel': channel}, simulated),
    ])
