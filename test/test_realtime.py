"""SCHED_FIFO for the loop's threads: applied where the OS allows it, one line where not."""
import os

import can
import pytest

from logspiral_ros.hardware import realtime
from logspiral_ros.hardware.bus import CanBus
from logspiral_ros.hardware.emulator import GM6020Emulator, RotorLoad
from ros_helpers import fifo_allowed

pytestmark = pytest.mark.unit


def test_zero_leaves_the_thread_as_it_is():
    before = os.sched_getscheduler(0)
    assert realtime.fifo(0) is None and os.sched_getscheduler(0) == before


def test_refused_is_one_line_naming_the_parameter_and_the_fix(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', refuse)
    reason = realtime.fifo(50)
    assert reason.count('\n') == 0
    assert 'thread_priority 50' in reason and 'rtprio' in reason and 'not permitted' in reason
    rig = realtime.fifo(50, 'sim.thread_priority')         # the rig's own parameter, named
    assert rig.startswith('sim.thread_priority 50:') and rig.endswith('set sim.thread_priority 0')


def test_diagnostics_say_how_the_thread_runs():
    assert realtime.scheduling(0, None) == 'normal'
    assert realtime.scheduling(50, None) == 'SCHED_FIFO 50'
    assert realtime.scheduling(49, 'refused') == 'normal (SCHED_FIFO 49 refused)'


def test_the_can_thread_is_fifo_by_default_in_the_loop_process_only():
    """controller_manager's 50 where the CAN thread is in the driver's loop process (a real
    motor, the rig of a sim_rig process); normal with the rig in the driver's own process,
    whose world would wait behind it."""
    from logspiral_ros.nodes.driver import DriverNode

    def default(interface: str) -> int:
        (param,) = [p for p in DriverNode.parameter_table(interface)
                    if p.name == 'thread_priority']
        return param.default
    assert (default('socketcan'), default('rig'), default('sim')) == (50, 50, 0)


def test_the_served_world_is_fifo_one_below_the_loop_by_default():
    """sim_rig's world under FIFO one below the loop's 50 (a motor keeps its rate whatever
    the host runs); the driver's in-process rig at normal priority, as its CAN thread."""
    from logspiral_ros.nodes.driver import DriverNode
    from logspiral_ros.nodes.sim_rig import SimRigNode

    def default(table) -> int:
        (param,) = [p for p in table if p.name == 'sim.thread_priority']
        return param.default
    assert default(SimRigNode.parameter_table()) == realtime.DEFAULT_PRIORITY - 1 == 49
    assert default(DriverNode.parameter_table('sim')) == 0


def test_a_refused_rig_names_its_own_parameter(monkeypatch):
    """The simulated rig's line names sim.thread_priority (what a user sets for it), which
    the rig's ROS side hands down; the emulator itself knows no ROS parameter."""
    from logspiral_ros.sim.rig import RigConfig, SimRig

    def refuse(*_):
        raise PermissionError(1, 'Operation not permitted')
    monkeypatch.setattr(realtime.os, 'sched_setscheduler', refuse)
    rig = SimRig(RigConfig(channel='rt-refused', motor_ids=(1,), load='inertia',
                           thread_priority=50, priority_name='sim.thread_priority'))
    rig.start()
    try:
        assert rig.emulator.priority_error.startswith('sim.thread_priority 50:')
    finally:
        rig.stop()
    # the emulator alone (no ROS) names its own argument, not a ROS parameter
    emu = GM6020Emulator(can.Bus(interface='virtual', channel='rt-refused'), {1: RotorLoad()},
                         priority=50)
    emu.start()
    try:
        assert emu.priority_error.startswith('priority 50:')
    finally:
        emu.stop(), emu.bus.shutdown()


def test_the_can_thread_and_the_emulator_run_fifo_at_their_priority():
    if not fifo_allowed():
        pytest.skip('SCHED_FIFO not allowed here (the warning path is tested above)')
    bus = can.Bus(interface='virtual', channel='rt-test', receive_own_messages=False)
    canbus = CanBus(bus, on_frame=lambda *a: None, on_error=lambda *a: None, priority=7)
    emu = GM6020Emulator(can.Bus(interface='virtual', channel='rt-test'), {1: RotorLoad()},
                         priority=9)
    canbus.start(), emu.start()
    try:
        assert canbus.priority_error is None and emu.priority_error is None
        assert os.sched_getscheduler(canbus.native_id) == os.SCHED_FIFO
        assert os.sched_getparam(canbus.native_id).sched_priority == 7
        assert os.sched_getparam(emu.native_id).sched_priority == 9
        assert os.sched_getscheduler(0) != os.SCHED_FIFO          # only those threads
    finally:
        canbus.close(), emu.stop(), emu.bus.shutdown()


def test_the_emulated_motors_wake_on_their_tick_not_a_timer_slack_later():
    """Its thread's timed waits keep the 1 ms grid: slack 1 ns (the default, 50 us, lets
    a normal-priority thread oversleep each wait that much); the caller's is untouched."""
    import ctypes
    if not hasattr(ctypes.CDLL(None), 'prctl'):
        pytest.skip('no prctl (not Linux)')
    own = ctypes.CDLL(None).prctl(realtime.PR_GET_TIMERSLACK, 0, 0, 0, 0)
    emu = GM6020Emulator(can.Bus(interface='virtual', channel='rt-slack'), {1: RotorLoad()})
    emu.start()
    try:
        assert emu.timer_slack_ns == 1
    finally:
        emu.stop(), emu.bus.shutdown()
    assert ctypes.CDLL(None).prctl(realtime.PR_GET_TIMERSLACK, 0, 0, 0, 0) == own
