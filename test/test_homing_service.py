"""grasp/home through the nodes: the controller on the driver's fast path homes the
simulated gripper from a wrong zero and the driver's motor/set_zero puts the zero there;
with the rig in the driver's process (interface sim) and behind a socket (rig: the fast
path in the driver's loop process)."""
import contextlib
import os

import pytest
import rclpy
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from logspiral_ros.nodes.controller import SmcController
from logspiral_ros.nodes.driver import DriverNode
from ros_helpers import spinning, until

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@contextlib.contextmanager
def _world(interface: str, channel: str):
    """rig: a simulated world serving ``channel`` from this process; its truth (sim: the
    driver's own rig's, None here)."""
    if interface == 'sim':
        yield None
        return
    from logspiral_ros.model.design import load_design
    from logspiral_ros.ros.rig import rig_channel
    from logspiral_ros.sim.rig import RigConfig, SimRig
    world = SimRig(RigConfig(channel=rig_channel('/', channel), motor_ids=(1,),
                             design=load_design(), plant_process=False, serve=True))
    world.start()
    try:
        yield world
    finally:
        world.stop()


# rad: slack by 2.5, 1.1 turns off
@pytest.mark.parametrize('offset,interface', [(2.5, 'sim'), (-7.0, 'sim'), (2.5, 'rig')])
def test_grasp_home_finds_the_zero_from_a_wrong_offset(offset, interface):
    channel = f'home-{offset}-{os.getpid()}'
    with _world(interface, channel) as world:
        _home(offset, interface, channel, world)


def _home(offset, interface, channel, world) -> None:
    context = rclpy.context.Context()
    rclpy.init(context=context)
    driver = DriverNode(context=context, parameter_overrides=[
        Parameter('interface', value=interface), Parameter('channel', value=channel),
        Parameter('motor.zero_offsets_rad', value=[offset])]
        + ([Parameter('sim.plant_process', value=False)] if interface == 'sim' else []))
    ctl = SmcController(context=context)
    client_node = rclpy.create_node('home_client', context=context)
    home = client_node.create_client(Trigger, 'grasp/home')
    try:
        with spinning(context, driver, ctl, client_node):
            assert home.wait_for_service(timeout_sec=10.0)
            until(lambda: ctl.runner.mode() is not None, 10.0)
            # a host stall over feedback_timeout_s aborts the homing, as it must (this
            # process also runs the rig): asked again then, up to twice
            for _ in range(3):
                future = home.call_async(Trigger.Request())
                assert until(future.done, 60.0), 'grasp/home did not answer'
                reply = future.result()
                if reply.success or 'feedback gap' not in reply.message:
                    break
            assert reply is not None and reply.success, reply
            # the joint position the driver now reports is the plant's true one (the offset
            # itself may differ by whole turns: the encoder's turn count is the driver's own)
            reported = driver.driver.status()[0].position
            true = (world or driver.rig).truth()[0].motor_angle   # 0 = straight, just taut
            assert abs(reported - true) < 0.02, reply.message        # 0.5 mm of cable
            assert 'position_uncertain' not in driver.driver.status()[0].reasons
    finally:
        ctl.destroy_node()
        client_node.destroy_node()
        driver.stop_output()
        driver.destroy_node()
        rclpy.try_shutdown(context=context)
