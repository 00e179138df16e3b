"""The python-can bus owner: one receive thread, kernel filters, error-frame accounting,
and a send that never raises and never queues anything of its own.

The receive thread also runs the driver's periodic tick, so the safety rules keep
acting when no frame arrives and do not depend on the ROS executor.
"""
from __future__ import annotations

import dataclasses
import enum
import errno
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable

import can

from logspiral_ros.hardware import gm6020
from logspiral_ros.hardware.realtime import fifo

LOG = logging.getLogger(__name__)

# linux/can/error.h: error class bits in the CAN ID of an error frame
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CRTL_RX_OVERFLOW = 0x01   # data[1] bits of CAN_ERR_CRTL
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40        # back to error-active
_BUS_ERROR_CLASSES = CAN_ERR_TX_TIMEOUT | CAN_ERR_PROT | CAN_ERR_ACK | CAN_ERR_BUSERROR
CALLBACK_LOG_PERIOD = 1.0         # s between two log lines about failing callbacks
# Most frames read in one go before the tick gets its turn: a socket buffer holds a few
# hundred frames (about 280 small datagrams at Linux's default rmem_default of 212992
# bytes, counted on a Unix datagram socket; SocketCAN's is of the same order), so one
# batch empties it.
MAX_BATCH = 512


class SendResult(enum.Enum):
    OK = 'ok'
    FULL = 'full'        # ENOBUFS / "Transmit buffer full": the frame was dropped
    ERROR = 'error'      # any other send failure: the frame was dropped


@dataclasses.dataclass(frozen=True)
class ErrorFrame:
    bus_off: bool
    restarted: bool
    passive: bool
    classes: int
    tx_passive: bool = False    # our transmissions fail (no ACK, stalled): the queue fills
    bus_error: bool = False     # protocol, ACK, bus or tx-timeout error
    rx_overflow: bool = False   # the controller lost received frames
    warning: bool = False       # an error counter reached 96
    active: bool = False        # back to error-active


def classify_error_frame(msg: can.Message) -> ErrorFrame:
    classes = msg.arbitration_id
    ctrl = msg.data[1] if (classes & CAN_ERR_CRTL) and len(msg.data) > 1 else 0
    return ErrorFrame(
        bus_off=bool(classes & CAN_ERR_BUSOFF), restarted=bool(classes & CAN_ERR_RESTARTED),
        passive=bool(ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)),
        classes=classes, tx_passive=bool(ctrl & CAN_ERR_CRTL_TX_PASSIVE),
        bus_error=bool(classes & _BUS_ERROR_CLASSES),
        rx_overflow=bool(ctrl & CAN_ERR_CRTL_RX_OVERFLOW),
        warning=bool(ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)),
        active=bool(ctrl & CAN_ERR_CRTL_ACTIVE))


def next_error_state(state: str, err: ErrorFrame) -> str:
    """The controller's error state after ``err``: active, warning, passive or bus_off."""
    if err.bus_off:
        return 'bus_off'
    if err.restarted or err.active:
        return 'active'
    if err.passive:
        return 'passive'
    if err.warning:
        return 'warning'
    return state


@dataclasses.dataclass
class BusStats:
    rx_frames: int = 0
    tx_frames: int = 0
    tx_full: int = 0
    tx_errors: int = 0
    rx_errors: int = 0
    error_frames: int = 0
    bus_errors: int = 0               # error frames of the protocol/ACK/bus error classes
    bus_off_events: int = 0           # transitions into bus-off
    restarted_events: int = 0
    error_passive_events: int = 0     # transitions into error-passive
    rx_overflows: int = 0             # controller receive overflows (frames lost)
    error_state: str = 'active'       # active | warning | passive | bus_off
    callback_errors: int = 0
    queued_frames: int = 0            # read without waiting, behind another (they queued)
    last_error: str = ''

    def count(self, err: ErrorFrame) -> None:
        """Account one error frame."""
        state = next_error_state(self.error_state, err)
        self.error_frames += 1
        self.bus_errors += err.bus_error
        self.rx_overflows += err.rx_overflow
        self.restarted_events += err.restarted
        entered = state != self.error_state
        self.bus_off_events += entered and state == 'bus_off'
        self.error_passive_events += entered and state == 'passive'
        self.error_state = state


def feedback_filters(motor_ids: Iterable[int]) -> list[dict]:
    """Exact-match kernel filters for the motors' feedback IDs (error frames bypass them)."""
    return [{'can_id': gm6020.feedback_id(m), 'can_mask': 0x7FF, 'extended': False}
            for m in motor_ids]


def kernel_match(filters, msg: can.Message) -> bool:
    """Whether a data frame passes SocketCAN-style receive filters (None: all pass)."""
    return filters is None or any(
        (msg.arbitration_id & f['can_mask']) == (f['can_id'] & f['can_mask'])
        and f.get('extended', msg.is_extended_id) == msg.is_extended_id for f in filters)


def command_filters() -> list[dict]:
    """What an emulated GM6020 listens to: the four command IDs."""
    return [{'can_id': i, 'can_mask': 0x7FF, 'extended': False}
            for i in (0x1FE, 0x1FF, 0x2FE, 0x2FF)]


def check_filters() -> list[dict]:
    """What the bus check listens to: every GM6020 command ID (0x1FE/0x1FF, 0x2FE/0x2FF)
    and the feedback range 0x200-0x20F."""
    return [{'can_id': base, 'can_mask': mask, 'extended': False}
            for base, mask in ((0x1FE, 0x7FE), (0x2FE, 0x7FE), (0x200, 0x7F0))]


def open_bus(interface: str, channel: str, bitrate: int, motor_ids: Iterable[int]) -> can.BusABC:
    """``can.Bus`` with the feedback filters; raises can.CanError/OSError if it cannot open."""
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate,
                   can_filters=feedback_filters(motor_ids), receive_own_messages=False)


class ArrivedMessage(can.Message):
    """A frame whose ``timestamp`` is its bus time on another clock (the simulated rig's
    world), with ``arrival``: the wall-clock time the kernel put it into this socket's
    receive queue (what SocketCAN's own timestamp is)."""

    __slots__ = ('arrival',)

    def __init__(self, arrival: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.arrival = arrival


def _kernel_stamped(bus: can.BusABC) -> bool:
    """python-can's SocketCAN bus stamps every frame with the kernel's receive time
    (SO_TIMESTAMPNS)."""
    try:
        from can.interfaces.socketcan import SocketcanBus
    except ImportError:               # not Linux
        return False
    return isinstance(bus, SocketcanBus)


def is_buffer_full(err: can.CanError) -> bool:
    return getattr(err, 'error_code', None) == errno.ENOBUFS or 'buffer full' in str(err).lower()


class CanBus:
    """Owns ``bus``: the receive thread calls ``on_frame(msg, now)`` for data frames,
    ``on_error(ErrorFrame, now)`` for error frames and ``on_tick(now)`` every
    ``tick_period``; ``now`` is ``time.monotonic()``. Callbacks must not block.

    Batches: after a frame the thread reads, without waiting, what else the socket holds
    (frames that queued while it was away: a stall of the process, a slow callback), then
    dispatches them in order (the tick still runs on time between them).
    :meth:`arrival` is when a frame entered the receive queue, for the latency of what
    answers it. :attr:`newest_stamp` is the newest bus time in the batch, so ``on_frame``
    can tell a frame that is already history (a loop run on each queued frame in turn acts on the
    past, and one slower than the frames never catches up)."""

    def __init__(self, bus: can.BusABC, on_frame: Callable[[can.Message, float], None],
                 on_error: Callable[[ErrorFrame, float], None],
                 on_tick: Callable[[float], None] | None = None,
                 tick_period: float = 0.002, priority: int = 0,
                 clocks: Callable[[], tuple[float, float]] = lambda: (time.monotonic(),
                                                                      time.time())) -> None:
        self.bus = bus
        self.clocks = clocks                 # (monotonic, wall clock) read together
        self.priority = priority             # SCHED_FIFO of the receive thread; 0 = normal
        self.priority_error: str | None = None
        self._started = threading.Event()
        self.on_frame, self.on_error, self.on_tick = on_frame, on_error, on_tick
        self.newest_stamp = 0.0               # bus time (s) of the newest frame read
        self.tick_period = tick_period
        self.stats = BusStats()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next_tick = 0.0
        self.native_id: int | None = None   # of the receive thread, for CPU accounting
        self._last_callback_log = -math.inf
        self._kernel_stamped = _kernel_stamped(bus)

    def arrival(self, msg: can.Message, now: float) -> float:
        """When ``msg`` entered the receive queue, on the monotonic clock, at most ``now``
        (its read): the kernel's receive stamp where the bus gives one (SocketCAN's
        timestamp, the rig socket's ``arrival``), else ``now`` (python-can's virtual bus:
        the in-process rig, whose queue wait is then not counted)."""
        stamp = getattr(msg, 'arrival', None)
        if stamp is None and self._kernel_stamped:
            stamp = msg.timestamp
        if not stamp:
            return now
        mono, wall = self.clocks()          # the stamp's age on the wall clock, now
        return min(now, mono - (wall - stamp))  # a wall-clock step: at most the read

    def start(self) -> None:
        """Start the receive thread; returns once it runs (under its priority, or
        :attr:`priority_error` says why not)."""
        self._stop.clear()
        self._started.clear()
        self._thread = threading.Thread(target=self._run, name='can-rx', daemon=True)
        self._thread.start()
        self._started.wait(timeout=2.0)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None

    def close(self) -> None:
        self.stop()
        self.bus.shutdown()

    def listen(self, duration: float, on_frame: Callable[[can.Message], None],
               clock: Callable[[], float] = time.monotonic) -> None:
        """Before :meth:`start`: receive for ``duration`` s (by ``clock``) with
        :func:`check_filters`, pass every data frame to ``on_frame``, then restore the
        bus's own filters. Sends nothing."""
        own = self.bus.filters
        self.bus.set_filters(check_filters())
        try:
            deadline = clock() + duration
            while (remaining := deadline - clock()) > 0:
                msg = self.bus.recv(timeout=remaining)
                if msg is not None and not msg.is_error_frame:
                    on_frame(msg)
        finally:
            self.bus.set_filters(own)

    def send(self, can_id: int, data: bytes) -> SendResult:
        """Send now or drop the frame: never raises, never retries later."""
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False)
        with self._send_lock:
            try:
                self.bus.send(msg, timeout=0)
            except can.CanError as err:
                full = is_buffer_full(err)
                if full:
                    self.stats.tx_full += 1
                else:
                    self.stats.tx_errors += 1
                self.stats.last_error = f'send: {err}'
                return SendResult.FULL if full else SendResult.ERROR
            self.stats.tx_frames += 1
            return SendResult.OK

    def _run(self) -> None:
        self.native_id = threading.get_native_id()
        self.priority_error = fifo(self.priority)
        self._started.set()
        self._next_tick = time.monotonic() + self.tick_period
        while not self._stop.is_set():
            msg = self._recv(max(0.0, self._next_tick - time.monotonic()))
            if msg is not None:
                self._dispatch_batch([msg, *self._waiting()])
            self._tick_if_due(time.monotonic())

    def _tick_if_due(self, now: float) -> None:
        if now >= self._next_tick:
            self._next_tick = max(self._next_tick + self.tick_period, now)
            self._call(self.on_tick, now)

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout=timeout)
        except (can.CanError, OSError, ValueError) as err:
            self.stats.rx_errors += 1
            self.stats.last_error = f'recv: {err}'
            self._stop.wait(self.tick_period)   # no busy loop on a dead bus
            return None

    def _waiting(self) -> list[can.Message]:
        """The frames already in the socket, read without waiting (at most MAX_BATCH - 1)."""
        batch = []
        while len(batch) < MAX_BATCH - 1 and (msg := self._recv(0.0)) is not None:
            batch.append(msg)
        self.stats.queued_frames += len(batch)
        return batch

    def _dispatch_batch(self, batch: list[can.Message]) -> None:
        self.newest_stamp = max(msg.timestamp for msg in batch)
        for msg in batch:
            now = time.monotonic()
            self._tick_if_due(now)
            self._dispatch(msg, now)

    def _dispatch(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            err = classify_error_frame(msg)
            self.stats.count(err)
            self._call(self.on_error, err, now)
        else:
            self.stats.rx_frames += 1
            self._call(self.on_frame, msg, now)

    def _call(self, callback: Callable | None, *args: object) -> None:
        # A failing callback must not stop the thread that enforces the timeouts.
        # The last argument of every callback is ``now``.
        if callback is None:
            return
        try:
            callback(*args)
        except Exception as err:  # noqa: BLE001 -- counted and logged, the loop goes on
            self.stats.callback_errors += 1
            self.stats.last_error = f'callback: {err!r}'[:200]
            now = args[-1]
            if now - self._last_callback_log >= CALLBACK_LOG_PERIOD:
                # at most one line per period, even when every frame fails (1 kHz)
                self._last_callback_log = now
                LOG.error('CAN callback failed (%d so far): %s', self.stats.callback_errors,
                          self.stats.last_error, exc_info=self.stats.callback_errors == 1)
