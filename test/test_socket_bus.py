"""The simulated rig's bus between processes (sim/socket_bus.py): frames both ways, the
kernel-like filters, error frames, a second driver heard, the rig gone and back."""
import errno
import logging
import os
import socket
import struct
import threading
import time

import can
import pytest

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.bus import CAN_ERR_BUSOFF, classify_error_frame, feedback_filters
from logspiral_ros.hardware.bus import command_filters
from logspiral_ros.hardware.driver_core import Driver, DriverConfig, MotorConfig
from logspiral_ros.sim.socket_bus import RigSocket, SocketBus, decode, encode

pytestmark = pytest.mark.unit


@pytest.fixture
def channel(request):
    return f'socket-bus-test-{os.getpid()}-{request.node.name}'


def _frame(can_id: int, data: bytes = bytes(8), **kw) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kw)


@pytest.fixture
def pair(channel):
    """(the rig's end with the motors' filters, a driver's end with motor 1's), connected."""
    rig = RigSocket(channel, can_filters=command_filters())
    driver = SocketBus(channel, can_filters=feedback_filters([1]))
    _until_connected(rig)
    yield rig, driver
    driver.shutdown()
    rig.shutdown()


def _until_connected(rig: RigSocket, n: int = 1) -> None:
    for _ in range(100):                   # the rig accepts inside recv
        rig.recv(timeout=0.01)
        if rig.clients == n:
            return
    raise AssertionError('no driver connected')


def test_layout_is_linux_can_frame_then_the_bus_time_and_round_trips():
    msg = _frame(0x205, bytes(range(8)), timestamp=1765800000.123456)
    datagram = encode(msg)
    assert len(datagram) == 24 and datagram[:4] == (0x205).to_bytes(4, 'little')
    assert datagram[4] == 8 and datagram[8:16] == bytes(range(8))
    assert struct.unpack('=d', datagram[16:]) == (1765800000.123456,)
    back = decode(datagram, 'x')
    assert (back.arbitration_id, bytes(back.data), back.is_extended_id) == (0x205, bytes(range(8)),
                                                                            False)
    assert back.timestamp == 1765800000.123456
    ext = decode(encode(can.Message(arbitration_id=0x1ABCDE, data=b'\1', is_extended_id=True)),
                 'x')
    assert ext.is_extended_id and ext.arbitration_id == 0x1ABCDE and bytes(ext.data) == b'\1'


def test_frames_both_ways_with_the_kernel_filters(pair):
    rig, driver = pair
    driver.send(_frame(0x123))                         # no motor listens to 0x123
    (can_id, data), = gm6020.encode_commands(gm6020.Mode.CURRENT, {1: 1000})
    driver.send(_frame(can_id, data))
    got = rig.recv(timeout=1.0)
    assert got.arbitration_id == 0x1FE and bytes(got.data)[:2] == (1000).to_bytes(2, 'big')
    rig.send(_frame(0x206))                            # motor 2: not ours
    rig.send(_frame(0x205, bytes(range(8))))
    got = driver.recv(timeout=1.0)
    assert got.arbitration_id == 0x205 and bytes(got.data) == bytes(range(8))
    assert driver.recv(timeout=0.05) is None


def test_frames_carry_their_bus_time_not_the_time_they_were_read(pair):
    # as SocketCAN's kernel stamps: a reader that was paused gets each frame's own time;
    # a frame without one is stamped when it was sent
    rig, driver = pair
    rig.send(_frame(0x205, timestamp=42.5))
    assert driver.recv(timeout=1.0).timestamp == 42.5
    sent = []
    for _ in range(3):
        before = time.time()
        rig.send(_frame(0x205))
        sent.append((before, time.time()))
    time.sleep(0.1)                        # the reader paused (the fault under test)
    read_at = time.time()
    stamps = [driver.recv(timeout=1.0).timestamp for _ in sent]
    for (before, after), stamp in zip(sent, stamps):
        assert before <= stamp <= after < read_at - 0.05


def test_frames_carry_the_kernels_arrival_stamp_beside_their_bus_time(pair):
    # the rig's frames carry the world's clock; when each was queued to this socket is the
    # kernel's stamp (what SocketCAN's timestamp is): where a latency starts
    rig, driver = pair
    before = time.time()
    rig.send(_frame(0x205, timestamp=42.5))
    after = time.time()
    time.sleep(0.05)                       # the reader paused (the fault under test)
    read_at = time.time()
    msg = driver.recv(timeout=1.0)
    assert msg.timestamp == 42.5
    assert before <= msg.arrival <= after < read_at - 0.04


def test_the_loop_is_told_when_its_frame_arrived_not_when_it_was_read(channel):
    rig = RigSocket(channel, can_filters=command_filters())
    bus = SocketBus(channel, can_filters=feedback_filters([1]))
    _until_connected(rig)
    calls, called = [], threading.Event()

    def on_feedback(name: str, arrival: float) -> None:
        calls.append((name, arrival, time.monotonic()))
        called.set()
    driver = Driver(DriverConfig(motors=(MotorConfig('m', 1),), start_enabled=True), bus,
                    on_feedback=on_feedback)
    try:
        can_id, data = gm6020.encode_feedback(gm6020.Feedback(1, 100, 0, 0, 30))
        before = time.monotonic()
        rig.send(_frame(can_id, data, timestamp=42.5))
        after = time.monotonic()
        time.sleep(0.05)                   # the frame waits: the driver's thread not running
        driver.start(check_window=0)
        assert called.wait(2.0)
        name, arrival, at = calls[0]
        # on the monotonic clock (converted from the kernel's wall-clock stamp: 1 ms slack)
        assert name == 'm' and before - 1e-3 <= arrival <= after + 1e-3
        assert at - arrival >= 0.05
    finally:
        driver.shutdown()
        rig.shutdown()


def test_error_frames_pass_the_filters(pair):
    rig, driver = pair
    rig.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                         is_extended_id=False, data=bytes(8)))
    got = driver.recv(timeout=1.0)
    assert got.is_error_frame and classify_error_frame(got).bus_off


def test_a_second_driver_hears_the_first_ones_commands(channel):
    """As on a real bus: the driver's bus check sees another controller."""
    rig = RigSocket(channel, can_filters=command_filters())
    first = SocketBus(channel, can_filters=feedback_filters([1]))
    second = SocketBus(channel)
    try:
        _until_connected(rig, 2)
        first.send(_frame(0x1FE))
        assert rig.recv(timeout=1.0).arbitration_id == 0x1FE
        assert second.recv(timeout=1.0).arbitration_id == 0x1FE
    finally:
        first.shutdown()
        second.shutdown()
        rig.shutdown()


def test_one_rig_per_channel(channel):
    rig = RigSocket(channel)
    try:
        with pytest.raises(OSError) as err:
            RigSocket(channel)
        assert err.value.errno == errno.EADDRINUSE
    finally:
        rig.shutdown()


def test_rig_gone_is_a_bus_failure_with_one_line_then_back(channel, caplog):
    caplog.set_level(logging.WARNING, logger='logspiral_ros.sim.socket_bus')
    rig = RigSocket(channel, can_filters=command_filters())
    driver = SocketBus(channel, can_filters=feedback_filters([1]))
    try:
        _until_connected(rig)
        rig.shutdown()
        assert driver.recv(timeout=0.2) is None            # nothing, no exception
        with pytest.raises(can.CanOperationError) as err:
            driver.send(_frame(0x1FE))
        assert err.value.error_code == errno.ENOTCONN
        with pytest.raises(can.CanOperationError):
            driver.send(_frame(0x1FE))
        gone = [r.getMessage() for r in caplog.records if 'is gone' in r.getMessage()]
        assert gone == [f"the simulated rig on channel {channel!r} is gone (connection "
                        "closed): no feedback, no commands until it is back"]
        rig = RigSocket(channel, can_filters=command_filters())    # a new rig
        for _ in range(100):
            driver.recv(timeout=0.01)                      # reconnects while receiving
            rig.recv(timeout=0.01)
            if rig.clients:
                break
        driver.send(_frame(0x1FE))
        assert rig.recv(timeout=1.0).arbitration_id == 0x1FE
        before = time.time()
        rig.send(_frame(0x205, timestamp=42.5))
        assert before <= driver.recv(timeout=1.0).arrival <= time.time()   # stamped again
    finally:
        driver.shutdown()
        rig.shutdown()


def test_a_full_receive_buffer_is_enobufs_not_a_block(channel):
    rig = RigSocket(channel)
    driver = SocketBus(channel)
    try:
        _until_connected(rig)
        driver._sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1)   # tiny
        with pytest.raises(can.CanOperationError) as err:
            for _ in range(100000):                        # the rig does not read
                driver.send(_frame(0x1FE))
        assert err.value.error_code == errno.ENOBUFS
    finally:
        driver.shutdown()
        rig.shutdown()


def test_a_datagram_that_is_not_a_frame_is_dropped_and_the_rig_goes_on(pair):
    rig, driver = pair
    driver._sock.send(b'\x01\x02\x03')                     # short: not a can_frame
    driver.send(_frame(0x1FE, bytes(8)))
    got = [rig.recv(timeout=0.5) for _ in range(2)]
    frames = [m for m in got if m is not None]
    assert rig.malformed == 1 and len(frames) == 1 and frames[0].arbitration_id == 0x1FE


def test_another_users_driver_is_refused(channel, monkeypatch):
    rig = RigSocket(channel, can_filters=command_filters())
    try:
        other = os.getuid() + 1
        monkeypatch.setattr('logspiral_ros.sim.socket_bus.os.getuid', lambda: other)
        driver = SocketBus(channel, can_filters=feedback_filters([1]))
        for _ in range(20):
            rig.recv(timeout=0.01)
        assert rig.clients == 0 and rig.refused == 1
        driver.shutdown()
    finally:
        rig.shutdown()
