"""A CAN bus between processes of one machine: the simulated rig's wire.

python-can's ``virtual`` bus joins the buses of one process only, and this machine has no
``vcan``. Here every frame is one datagram on a Unix-domain ``SOCK_SEQPACKET`` socket, in
the layout of Linux's ``struct can_frame`` (32-bit ID with the EFF/RTR/ERR flags, DLC,
8 data bytes) followed by the frame's bus time (a double, wall-clock s: the rig's world
clock, which a loaded machine cannot make jump; what SocketCAN's kernel stamp is on a real
bus), so a frame is delivered whole or not at all, as with SocketCAN. The address
is in Linux's abstract namespace (no file to leave behind; it vanishes with the process;
nothing leaves the machine).

- :class:`RigSocket`: the rig's end (the emulated motors). It listens, accepts drivers at
  any time, and is the bus: what it sends reaches every driver, what a driver sends
  reaches the rig and every other driver (so a second controller is seen, as on a real
  bus). A driver that does not read loses frames (its receive buffer is full), as a
  SocketCAN reader does.
- :class:`SocketBus`: a driver's end, a :class:`can.BusABC` like SocketCAN's: kernel-like
  receive filters (error frames bypass them), a send that never blocks (a full buffer is
  ENOBUFS), every frame with its bus time (frames that waited in the socket while the
  reader was paused keep their 1 ms spacing) and, as ``arrival``, the kernel's stamp of
  when it was queued to this socket (SocketCAN's receive stamp: where a latency starts).
  It connects when the rig is there and reconnects when it returns; while there is no rig
  nothing is received and every send raises :class:`can.CanOperationError` (the driver
  sees a bus failure: no feedback, failed sends) and one line says so on the ``logging``
  logger of this module.
"""
from __future__ import annotations

import errno
import logging
import os
import select
import socket
import struct
import time

import can
from can.interfaces.socketcan.constants import SO_TIMESTAMPNS

from logspiral_ros.hardware.bus import ArrivedMessage, kernel_match

LOG = logging.getLogger(__name__)

_FRAME = struct.Struct('=IB3x8sd')       # linux/can.h struct can_frame (16 bytes), bus time
_CREDS = struct.Struct('3i')             # struct ucred: pid, uid, gid (SO_PEERCRED)
_EFF_FLAG, _RTR_FLAG, _ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
_STAMP = struct.Struct('@ll')            # struct timespec (s, ns) of SO_TIMESTAMPNS
RECONNECT_PERIOD = 0.05                  # s between two connection attempts without a rig


def address(channel: str) -> bytes:
    """The abstract-namespace address of ``channel`` (a leading NUL: no file)."""
    return b'\0logspiral_ros.can/' + channel.encode()


def encode(msg: can.Message) -> bytes:
    can_id = msg.arbitration_id
    can_id |= (_EFF_FLAG if msg.is_extended_id else 0) | (_RTR_FLAG if msg.is_remote_frame
                                                          else 0)
    can_id |= _ERR_FLAG if msg.is_error_frame else 0
    return _FRAME.pack(can_id, msg.dlc, bytes(msg.data), msg.timestamp or time.time())


def decode(datagram: bytes, channel: str, arrival: float | None = None) -> can.Message:
    """The frame; with ``arrival`` (its kernel receive stamp) an ArrivedMessage."""
    can_id, dlc, data, timestamp = _FRAME.unpack(datagram)
    is_error = bool(can_id & _ERR_FLAG)
    extended = bool(can_id & _EFF_FLAG)
    fields = dict(timestamp=timestamp, channel=channel, is_error_frame=is_error,
                  arbitration_id=can_id & (0x1FFFFFFF if extended or is_error else 0x7FF),
                  is_extended_id=extended, is_remote_frame=bool(can_id & _RTR_FLAG),
                  dlc=dlc, data=data[:min(dlc, 8)])
    return can.Message(**fields) if arrival is None else ArrivedMessage(arrival, **fields)


_STAMP_SPACE = socket.CMSG_SPACE(_STAMP.size)


def _kernel_stamp(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """The wall-clock time of SO_TIMESTAMPNS's control message, if there is one."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _STAMP.size:
            seconds, nanoseconds = _STAMP.unpack_from(data)
            return seconds + nanoseconds * 1e-9
    return None


def _send_now(sock: socket.socket, datagram: bytes) -> None:
    sock.send(datagram, socket.MSG_DONTWAIT)


class SocketBus(can.BusABC):
    """A driver's end of the rig's bus on ``channel`` (see the module doc)."""

    def __init__(self, channel: str, can_filters=None, **kwargs) -> None:
        self._name = channel
        self._sock: socket.socket | None = None
        self._next_attempt = 0.0
        self._waiting_said = False
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.channel_info = f'simulated rig socket {channel}'
        self._connect()

    def _connect(self) -> bool:
        now = time.monotonic()
        if now < self._next_attempt:
            return False
        self._next_attempt = now + RECONNECT_PERIOD
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:   # the kernel stamps each datagram as it is queued to us: the frame's arrival
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError:                     # no stamps: the latency starts at the read
            pass
        try:
            sock.connect(address(self._name))
        except OSError:
            sock.close()
            if not self._waiting_said:
                self._waiting_said = True
                LOG.error('no simulated rig on channel %r yet: waiting for it (start '
                          'sim_rig with the same channel and namespace)', self._name)
            return False
        self._sock, self._waiting_said = sock, False
        LOG.warning('connected to the simulated rig on channel %r', self._name)
        return True

    def _lost(self, why: str) -> can.CanOperationError:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            self._waiting_said = True
            LOG.error('the simulated rig on channel %r is gone (%s): no feedback, no '
                      'commands until it is back', self._name, why)
        return can.CanOperationError(f'the simulated rig on channel {self._name!r} is not '
                                     'connected', errno.ENOTCONN)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        sock = self._sock
        if sock is None:
            raise self._lost('not connected')
        try:
            _send_now(sock, encode(msg))
        except BlockingIOError:
            raise can.CanOperationError('Failed to transmit: No buffer space available',
                                        errno.ENOBUFS) from None
        except OSError as err:
            raise self._lost(err.strerror or str(err)) from None

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            if self._sock is None and not self._connect():
                wait = RECONNECT_PERIOD if remaining is None else min(remaining,
                                                                      RECONNECT_PERIOD)
                time.sleep(wait)            # the retry period: there is nothing to wait on
                if deadline is not None and time.monotonic() >= deadline:
                    return None, True
                continue
            sock = self._sock
            ready, _, _ = select.select([sock], [], [], remaining)
            if not ready:
                return None, True
            try:
                datagram, ancillary, _, _ = sock.recvmsg(_FRAME.size, _STAMP_SPACE)
            except OSError as err:
                datagram, why = b'', err.strerror or str(err)
            else:
                why = 'connection closed'
            if not datagram:
                # no exception: the driver's receive thread goes on, its feedback timeout
                # flags the loss and every send fails until the rig is back
                self._lost(why)
                continue
            msg = decode(datagram, self._name, _kernel_stamp(ancillary))
            if msg.is_error_frame or kernel_match(self._filters, msg):
                return msg, True
            if deadline is not None and time.monotonic() >= deadline:
                return None, True

    def fileno(self) -> int:
        return -1 if self._sock is None else self._sock.fileno()

    # s the driver's end waits at its shutdown for the rig to have read what it sent
    CLOSE_WAIT = 0.5

    def shutdown(self) -> None:
        """Our end closed once the rig has read what we sent (the zeros last): a unix
        socket closed with frames still unread in its own receive queue resets the
        connection, and the rig's next read then fails before it reads our last frames
        (the world kept the last torque). So: no more sends (the rig reads that end after
        our frames), then read until the rig closes its end, at most ``CLOSE_WAIT``."""
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_WR)
                deadline = time.monotonic() + self.CLOSE_WAIT
                while (left := deadline - time.monotonic()) > 0 \
                        and select.select([sock], [], [], left)[0] and sock.recv(_FRAME.size):
                    pass
            except OSError:               # the rig is gone already
                pass
            sock.close()
        super().shutdown()


class RigSocket(can.BusABC):
    """The rig's end of the bus on ``channel``: OSError (EADDRINUSE) if another rig has
    it. Receives what any driver sends (filtered like a kernel socket), sends to all."""

    def __init__(self, channel: str, can_filters=None, **kwargs) -> None:
        self._name = channel
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._listener.bind(address(channel))
        except OSError:
            self._listener.close()
            raise
        self._listener.listen(4)
        self._clients: list[socket.socket] = []
        self.dropped = 0                   # frames a driver's full receive buffer refused
        self.refused = 0                   # connections refused (another user, accept error)
        self.malformed = 0                 # datagrams that were not a frame
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.channel_info = f'simulated rig socket {channel} (serving)'

    @property
    def clients(self) -> int:
        return len(self._clients)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._broadcast(encode(msg), None)

    def _broadcast(self, datagram: bytes, source: socket.socket | None) -> None:
        for client in list(self._clients):
            if client is source:
                continue
            try:
                _send_now(client, datagram)
            except BlockingIOError:
                self.dropped += 1
            except OSError:
                self._drop(client)

    def _drop(self, client: socket.socket) -> None:
        if client in self._clients:
            self._clients.remove(client)
        client.close()

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready, _, _ = select.select([self._listener, *self._clients], [], [], remaining)
            for sock in ready:
                if sock is self._listener:
                    self._accept()
                    continue
                msg = self._read(sock)
                if msg is not None and (msg.is_error_frame
                                        or kernel_match(self._filters, msg)):
                    return msg, True
            if not ready or (deadline is not None and time.monotonic() >= deadline):
                return None, True

    def _accept(self) -> None:
        """A driver of this user only (the abstract namespace has no file permissions):
        another user's process is refused; an accept that fails leaves the rig running."""
        try:
            client, _ = self._listener.accept()
        except OSError:
            self.refused += 1
            return
        creds = client.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _CREDS.size)
        if _CREDS.unpack(creds)[1] != os.getuid():
            self.refused += 1
            client.close()
            return
        self._clients.append(client)

    def _read(self, client: socket.socket) -> can.Message | None:
        try:
            datagram = client.recv(_FRAME.size)
        except OSError:
            datagram = b''
        if not datagram:                   # the driver went away: the rig goes on
            self._drop(client)
            return None
        if len(datagram) != _FRAME.size:   # not a frame: dropped, the motors go on
            self.malformed += 1
            return None
        self._broadcast(datagram, client)  # the other drivers hear it, as on a real bus
        return decode(datagram, self._name)

    def fileno(self) -> int:
        return self._listener.fileno()

    def shutdown(self) -> None:
        for client in list(self._clients):
            self._drop(client)
        self._listener.close()
        super().shutdown()
