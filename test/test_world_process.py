"""The simulated world in a child process without ROS (``sim_rig``'s rig): its clock does
not stop while the node's process holds the GIL (rclpy's publish does, for as long as DDS
takes), it answers the node's requests, it hands its errors back, and it ends with its
pipe."""
import ctypes
import os
import signal
import time

import pytest

from logspiral_ros.hardware.emulator import MAX_LAG
from logspiral_ros.sim.child_process import ChildGone
from logspiral_ros.sim.grasp import place_on_top
from logspiral_ros.sim.rig import RigConfig, RigError, SimRig
from logspiral_ros.sim.socket_bus import SocketBus
from logspiral_ros.sim.world_process import WorldProcess

pytestmark = pytest.mark.slow

HOLD = 0.15          # s this process holds the GIL: the frames queue in the socket meanwhile
# a world that waits for the GIL loses what it lags beyond MAX_LAG: its stamps jump by this
JUMP = HOLD - MAX_LAG


def _config(design, channel: str, **kw) -> RigConfig:
    return RigConfig(channel=f'{channel}-{id(design)}', motor_ids=(1,), design=design,
                     serve=True, **kw)


def _stamps(bus: SocketBus, seconds: float) -> list[float]:
    """The bus times of the feedback frames received over ``seconds``."""
    stamps, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.05)
        if msg is not None and not msg.is_error_frame:
            stamps.append(msg.timestamp)
    return stamps


def _largest_gap_across_a_gil_hold(rig) -> float:
    """Start ``rig``, then hold this process's GIL for HOLD s in one C call (as a publish
    blocked in DDS does); the largest step between the frames' bus times around it."""
    rig.start()
    bus = SocketBus(rig.config.channel)
    try:
        before = _stamps(bus, 0.1)
        for _ in range(100):                            # connected, frames flowing
            if len(before) >= 100:
                break
            before += _stamps(bus, 0.1)
        assert len(before) >= 100, 'no frames before the hold'
        ctypes.PyDLL(None).usleep(int(HOLD * 1e6))      # PyDLL: the GIL stays held
        after = _stamps(bus, 0.3)
    finally:
        bus.shutdown()
        rig.stop()
    assert len(after) > 100, 'no frames after the hold'
    stamps = before[-1:] + after
    return max(b - a for a, b in zip(stamps, stamps[1:]))


def test_the_world_keeps_its_time_while_the_node_holds_the_gil(design):
    here = _largest_gap_across_a_gil_hold(SimRig(_config(design, 'gil-here')))
    apart = _largest_gap_across_a_gil_hold(WorldProcess(_config(design, 'gil-apart')))
    # in this process the emulator waited for the GIL and the world's clock jumped
    assert here > 0.5 * JUMP
    assert apart < 0.5 * JUMP, f'the world stopped for {apart * 1e3:.0f} ms'


def test_it_answers_the_nodes_requests(design):
    cylinder = place_on_top(design, 0.04)
    world = WorldProcess(_config(design, 'answers', object_diameter=0.04,
                                 object_mass=cylinder.mass))
    world.start()
    bus = SocketBus(world.config.channel)
    try:
        assert world.priority_error is None and world.motors_scheduling() == 'normal'
        frames = _stamps(bus, 0.2)
        state, stamp = world.truth()
        assert frames and frames[0] < stamp and len(state.q) == design.params.n_segments
        report = world.grasp_report()
        assert report.diameter_m == 0.04 and not report.held
        clock = world.world_clock()
        assert 0.1 < clock.time and abs(clock.wall - time.time()) < 1.0
        world.set_fault('drop_feedback', True)
        _stamps(bus, 0.05)                              # what was sent before
        assert _stamps(bus, 0.2) == []
    finally:
        bus.shutdown()
        world.stop()
    assert world._child.proc.returncode == 0
    world.stop()                                        # again: nothing
    with pytest.raises(ChildGone, match='simulated world process ended'):
        world.truth()


def test_a_killed_world_is_one_error_type(design):
    """The node's requests raise ChildGone (sim_rig's one line), not a pickle error."""
    world = WorldProcess(_config(design, 'killed', load='inertia'))
    world.start()
    os.kill(world._child.proc.pid, signal.SIGKILL)
    with pytest.raises(ChildGone, match=r'exit code -9'):
        world.world_clock()
    world.stop()


def test_its_errors_are_raised_here_with_their_part(design):
    first = WorldProcess(_config(design, 'twice', load='inertia'))
    try:
        with pytest.raises(RigError, match='cannot serve .*Address already in use') as err:
            WorldProcess(_config(design, 'twice', load='inertia'))
        assert err.value.part == 'channel'
    finally:
        first.stop()
    with pytest.raises(RigError) as err:
        WorldProcess(_config(design, 'object', object_diameter=0.04, object_center=(1.0,)))
    assert err.value.part == 'object'
    with pytest.raises(RigError, match='pitch') as err:
        WorldProcess(_config(design, 'plant', pitch=3.0))
    assert err.value.part == 'plant'


def test_it_ends_at_the_end_of_its_input(design):
    """Its pipe closed without a word (what the node's death does; test_sim_rig_process
    kills the node): the world stops and the channel is free again."""
    world = WorldProcess(_config(design, 'orphan', load='inertia'))
    world.start()
    world._child.proc.stdin.close()
    assert world._child.proc.wait(timeout=10.0) == 0
    WorldProcess(_config(design, 'orphan', load='inertia')).stop()
