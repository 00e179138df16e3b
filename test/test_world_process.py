"""The simulated world in a child process without ROS (``sim_rig``'s rig): its clock does
not stop while the node's process holds the GIL (rclpy's publish does, for as long as DDS
takes), it answers as the rig in this process does, and it hands its errors back."""
import ctypes
import time

import pytest

from logspiral_ros.sim.grasp import place_on_top
from logspiral_ros.sim.rig import RigConfig, RigError, SimRig
from logspiral_ros.sim.socket_bus import SocketBus
from logspiral_ros.sim.world_process import WorldProcess

pytestmark = pytest.mark.slow

HOLD = 0.15          # s this process holds the GIL: the frames queue in the socket meanwhile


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
    assert here > 0.5 * HOLD
    assert apart < 0.25 * HOLD, f'the world stopped for {apart * 1e3:.0f} ms'


def test_it_answers_as_the_rig_here_does(design):
    cylinder = place_on_top(design, 0.04)
    world = WorldProcess(_config(design, 'answers', object_diameter=0.04,
                                 object_mass=cylinder.mass))
    world.start()
    bus = SocketBus(world.config.channel)
    try:
        assert world.priority_error is None and world.motors_scheduling() == 'normal'
        assert world.design is design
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


def test_its_errors_are_raised_here_and_end_it(design):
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


def test_it_ends_with_its_parent(design):
    """The node killed (its end of the pipe closed, nothing said): the world stops and the
    channel is free again."""
    world = WorldProcess(_config(design, 'orphan', load='inertia'))
    world.start()
    world._child.proc.stdin.close()
    assert world._child.proc.wait(timeout=10.0) == 0
    WorldProcess(_config(design, 'orphan', load='inertia')).stop()
