"""grasp/home through the nodes: the controller on the driver's fast path homes the
simulated gripper from a wrong zero and the driver's motor/set_zero puts the zero there."""
import pytest
import rclpy
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from logspiral_ros.nodes.controller import SmcController
from logspiral_ros.nodes.driver import DriverNode
from ros_helpers import spinning, until

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.mark.parametrize('offset', [2.5, -7.0])        # rad: slack by 2.5, 1.1 turns off
def test_grasp_home_finds_the_zero_from_a_wrong_offset(offset):
    context = rclpy.context.Context()
    rclpy.init(context=context)
    driver = DriverNode(context=context, parameter_overrides=[
        Parameter('interface', value='sim'), Parameter('channel', value=f'home-{offset}'),
        Parameter('sim.plant_process', value=False),
        Parameter('motor.zero_offsets_rad', value=[offset])])
    ctl = SmcController(context=context)
    client_node = rclpy.create_node('home_client', context=context)
    home = client_node.create_client(Trigger, 'grasp/home')
    try:
        with spinning(context, driver, ctl, client_node):
            assert home.wait_for_service(timeout_sec=10.0)
            until(lambda: ctl.sup.mode is not None, 10.0)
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
            true = driver.rig.truth()[0].motor_angle      # 0 = straight, just taut
            assert abs(reported - true) < 0.02, reply.message        # 0.5 mm of cable
            assert 'position_uncertain' not in driver.driver.status()[0].reasons
    finally:
        ctl.destroy_node()
        client_node.destroy_node()
        driver.stop_output()
        driver.destroy_node()
        rclpy.try_shutdown(context=context)
