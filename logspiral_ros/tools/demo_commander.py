"""The ``demo`` tool's ROS client (nav2_simple_commander style: a node in its own context, driven
by blocking calls): the grasp sequence the ``demo`` sends, and what it watches."""
from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

# grasp/status changes quickly after a fault (stopped, then tension only): keep them all
_STATUS = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
SETTLE_BAND = 1e-3       # m
OPEN_BAND = 5e-3         # m: open, the drum rings on the nearly slack cable by ~3 mm
SETTLE_TIME = 0.3        # s inside the band
PHASE_TIMEOUT = 20.0     # s: longest close or open phase (a loaded machine restarts the loop)


WORLD = 'the simulated world'   # the progress label of world_summary's line


def world_window(status: DiagnosticStatus) -> tuple[float, float] | None:
    """(real-time factor, ms of lag lost) of a simulated rig's ``/diagnostics`` status that
    warns about its last second: the host starved the simulator (a real motor keeps its
    rate); None for any other status."""
    if not status.name.endswith(': simulated world') or status.level < DiagnosticStatus.WARN:
        return None
    values = {kv.key: kv.value for kv in status.values}
    try:
        return float(values['real_time_factor']), float(values['lag_lost_ms'])
    except (KeyError, ValueError):
        return None


def world_summary(windows: list[tuple[float, float, float]]) -> str | None:
    """One line for the (s after the close, factor, ms lost) of the warning windows."""
    if not windows:
        return None
    at, slowest, _ = min(windows, key=lambda w: w[1])
    lost = sum(w[2] for w in windows)
    return (f'behind real time in {len(windows)} one-second windows after the close: '
            f'{lost:.0f} ms of lag lost in all, the slowest {slowest:.2f}x real time '
            f'(in the second ending {at:.2f} s after the close)')


def fault_line(before: dict, after: dict) -> str | None:
    """What a ``grasp/status`` change says went wrong: the controller stopped commanding
    (and why), or it commands a tension only (no valid position), or it confirmed a turn
    count the driver had guessed (the way out of the last); None otherwise."""
    mode, reason = after.get('mode'), after.get('reason') or ''
    if mode not in ('stopped', 'tension') or \
            (mode, reason) == (before.get('mode'), before.get('reason') or ''):
        if after.get('turn_guess_confirmed') and not before.get('turn_guess_confirmed'):
            return "position valid again: the taut cable confirmed the driver's turn count"
        return None
    if mode == 'stopped':
        return f'stopped commanding ({reason or "no reason given"})'
    why = 'position not valid' if after.get('position_valid') is False else \
        'angle out of range'
    return f'tension only ({why})'


class DemoCommander:
    """A node in its own context and executor thread; ``run_sequence`` blocks."""

    def __init__(self, namespace: str) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('demo_commander', namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.changed = threading.Condition()
        self.status: dict = {}
        self.error = float('nan')
        self.inside_since: float | None = None
        self.band = SETTLE_BAND
        self.tip = self.reference = None
        self.reference_moved = False             # since the last command
        self.last_grasp: dict | None = None      # latest sim/grasp report
        self.hold_grasp: dict | None = None      # ... at the end of the hold
        self.contact = False                     # the controller felt the object closing
        self.estimated = False                   # the kinematics node published its joints
        self.faults: list[str] = []              # the controller's stops after the close
        self.world: list[tuple[float, float, float]] = []   # world_window's, the same
        self._closed_at: float | None = None     # monotonic time of the close command
        n = self.node
        n.create_subscription(String, 'grasp/status', self._on_status, _STATUS)
        n.create_subscription(Float64, 'grasp/error', self._on_error, 10)
        n.create_subscription(PointStamped, 'grasp/tip', self._on_tip, 10)
        n.create_subscription(PointStamped, 'grasp/reference_tip', self._on_reference, 10)
        n.create_subscription(String, 'sim/grasp', self._on_grasp, 10)
        n.create_subscription(JointState, 'joint_states', self._on_estimate, 10)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)
        self.closure_pub = n.create_publisher(Float64, 'grasp/closure', 10)
        self.open_client = n.create_client(Trigger, 'grasp/open')
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def __enter__(self) -> 'DemoCommander':
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        # out of spin before the executor and the node go (a callback still running
        # would trigger a destroyed guard condition: a traceback at the end of the demo)
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    # --- callbacks ----------------------------------------------------------------------
    def _notify(self) -> None:
        with self.changed:
            self.changed.notify_all()

    def _on_status(self, msg: String) -> None:
        before, self.status = self.status, json.loads(msg.data)
        line = fault_line(before, self.status)
        with self.changed:
            if self._closed_at is not None and line:
                self.faults.append(f'{time.monotonic() - self._closed_at:.2f} s after the '
                                   'close: ' + line)
            self.changed.notify_all()

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        if self._closed_at is None:
            return
        windows = [w for w in map(world_window, msg.status) if w is not None]
        if windows:
            with self.changed:
                self.world += [(time.monotonic() - self._closed_at, *w) for w in windows]
                self.changed.notify_all()

    def _on_error(self, msg: Float64) -> None:
        now = time.monotonic()
        self.error = msg.data
        if abs(msg.data) > self.band:
            self.inside_since = None
        elif self.inside_since is None:
            self.inside_since = now
        self._notify()

    def _on_tip(self, msg: PointStamped) -> None:
        self.tip = np.array([msg.point.x, msg.point.y])

    def _on_reference(self, msg: PointStamped) -> None:
        reference = np.array([msg.point.x, msg.point.y])
        if self.reference is not None and np.linalg.norm(reference - self.reference) > 1e-6:
            # a moving reference restarts the settle clock; late messages from before a
            # command (a loaded machine) cannot count as settled on the new goal
            self.reference_moved, self.inside_since = True, None
        self.reference = reference

    def _on_estimate(self, msg: JointState) -> None:
        if not self.estimated:
            self.estimated = True
            self._notify()

    def _on_grasp(self, msg: String) -> None:
        self.last_grasp = json.loads(msg.data)

    # --- waiting ------------------------------------------------------------------------
    def _wait(self, condition: Callable[[], bool], timeout: float, what: str,
              alive: Callable[[], bool], tick: Callable[[], None] = lambda: None,
              required: bool = True) -> bool:
        """Block until condition() holds. Past the timeout: TimeoutError if required,
        else False (a phase that ends by time, e.g. a tip the object keeps from settling)."""
        deadline = time.monotonic() + timeout
        with self.changed:
            while not condition():
                if not alive():
                    raise RuntimeError(f'the simulated suite stopped while {what}')
                left = deadline - time.monotonic()
                if left <= 0:
                    if required:
                        raise TimeoutError(f'timed out after {timeout:.0f} s {what}')
                    return False
                tick()
                self.changed.wait(min(left, 0.1))
        return True

    def _settled(self) -> bool:
        return self.reference_moved and self.inside_since is not None and \
            time.monotonic() - self.inside_since >= SETTLE_TIME

    def _recorded(self, topic: str) -> bool:
        return any(info.node_name == 'bag_recorder'
                   for info in self.node.get_subscriptions_info_by_topic(topic))

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def run_sequence(self, hold: float, progress, alive,
                     recorded: bool = True) -> dict[str, float]:
        """Close (closure 1.0: scoop the object), hold, open; returns the phase start times
        (ROS clock, s). ``recorded``: first wait until a recorder subscribes."""
        # what the summary is computed from must be recorded from the command on, and the
        # kinematics (started niced, it can come up seconds after the loop) be in the bag
        topics = [self.node.resolve_topic_name(t) for t in
                  ('grasp/tip', 'grasp/error', 'grasp/tension', 'sim/grasp', 'joint_states')]
        self._wait(lambda: self.status.get('running') and self.tip is not None
                   and self.estimated, 60.0, 'waiting for the controller and the kinematics',
                   alive, lambda: progress('waiting for the suite'))
        self._wait(lambda: not recorded or all(self._recorded(t) for t in topics), 30.0,
                   'waiting for the recorder', alive, lambda: progress('waiting for the recorder'))
        self.initial_tip = self.tip.copy()
        phases = {'close': self.now()}
        self.inside_since, self.reference_moved = None, False
        self._closed_at = time.monotonic()
        try:
            return self._close_hold_open(hold, progress, alive, phases)
        finally:            # also when the suite died: that is when the faults matter
            with self.changed:
                faults, world = list(self.faults), world_summary(self.world)
            for line in faults:
                progress('the controller', line, True)
            if world:
                progress(WORLD, world, True)

    def _close_hold_open(self, hold: float, progress, alive, phases: dict) -> dict[str, float]:
        self.closure_pub.publish(Float64(data=1.0))
        # closed: the controller felt the object (and holds a tension) or the tip arrived
        self._wait(lambda: self.reference is not None and
                   (self.status.get('contact') or self._settled()), PHASE_TIMEOUT,
                   'closing on the object', alive,
                   lambda: progress('closing on the object', f'error {self.error * 1e3:+7.2f} mm'),
                   required=False)
        self.final_reference = self.reference.copy()
        self.contact = bool(self.status.get('contact'))
        phases['closed'] = self.now()
        progress('closed', 'contact detected from the motor current' if
                 self.status.get('contact') else f'error {self.error * 1e3:+.2f} mm', True)
        phases['hold'] = self.now()
        deadline = time.monotonic() + hold
        self._wait(lambda: time.monotonic() >= deadline, hold + 5.0, 'holding', alive,
                   lambda: progress('holding', self._grasp_text()))
        progress('held', self._grasp_text(), True)
        self.hold_grasp = self.last_grasp
        phases['open'] = self.now()
        if not self.open_client.wait_for_service(timeout_sec=5.0):
            raise TimeoutError('grasp/open service not available')
        self.open_client.call_async(Trigger.Request())
        self.inside_since, self.band, self.reference_moved = None, OPEN_BAND, False
        self._wait(self._settled, PHASE_TIMEOUT, 'opening', alive,
                   lambda: progress('opening', f'error {self.error * 1e3:+7.2f} mm'),
                   required=False)
        progress('open', '', True)
        phases['end'] = self.now()
        return phases

    def _grasp_text(self) -> str:
        g = self.last_grasp
        if not g:
            return 'no contact report yet'
        return (f"{g['contacts']} segments on the object, tension {g['tension']:.2f} N, "
                f"{'held' if g['held'] else 'not held'}")
