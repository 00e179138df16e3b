"""LoopRunner (pure, injected clocks): each sample's torque written, refusals and driver
states as events, telemetry handed over once, the loop's statistics on the given clocks."""
import threading

import pytest

from logspiral_ros.control.grasp_loop import GraspLoop
from logspiral_ros.control.loop_runner import LATE_S, LoopRunner, LoopStats
from logspiral_ros.control.supervisor import DriverStatus, Supervisor, SupervisorConfig

pytestmark = pytest.mark.unit
WALL, MONO, H = 1.7e9, 500.0, 1e-3


class Clocks:
    """The receive clock and the wall clock, moved by the test: each write takes 0.2 ms."""

    def __init__(self) -> None:
        self.mono, self.wall = MONO, WALL

    def advance(self, dt: float) -> None:
        self.mono += dt
        self.wall += dt


def rig(path, refuse: str | None = None):
    clocks, written = Clocks(), []

    def write(torque: float) -> str | None:
        written.append(torque)
        clocks.advance(2e-4)
        return refuse
    sup = Supervisor(GraspLoop(path), SupervisorConfig(control_rate=1000.0))
    runner = LoopRunner(sup, write, clock=lambda: clocks.mono, wall=lambda: clocks.wall)
    return runner, clocks, written


def feed(runner, clocks, n, angle=0.2):
    for _ in range(n):
        clocks.advance(H - 2e-4 if runner.sup.counts['steps'] else H)
        runner.sample(clocks.wall - 3e-4, clocks.mono, angle, 0.0, 0.0)   # stamped 0.3 ms ago


def test_every_step_writes_its_torque_and_is_timed_on_the_given_clocks(path):
    runner, clocks, written = rig(path)
    runner.command('command_closure', 0.5)
    feed(runner, clocks, 50)
    assert runner.sup.counts['steps'] == 50 and len(written) == 50
    stamp, sample = runner.take_telemetry()
    assert sample.torque == written[-1]
    assert stamp == pytest.approx(clocks.wall - 2e-4 - 3e-4, abs=1e-6)
    assert runner.take_telemetry() is None                   # handed over once
    summary = runner.stats.summary()                         # the first step has no gap
    # (ms; the wall clock's doubles near 1.7e9 s resolve 0.24 us)
    assert summary['latency_p99_ms'] == pytest.approx(0.2, abs=1e-6)
    assert summary['feedback_age_p50_ms'] == pytest.approx(0.5, abs=1e-3)   # when written
    assert summary['period_p50_ms'] == pytest.approx(1.0, abs=1e-3)
    assert len(runner.stats.rows) == 49 and summary['late_updates'] == 0


def test_the_latency_starts_at_the_frames_arrival_the_supervision_at_its_read(path):
    runner, clocks, _ = rig(path)
    for _ in range(20):               # each frame 0.4 ms in the receive queue before its read
        clocks.advance(H - 2e-4 if runner.sup.counts['steps'] else H)
        read, stamp = clocks.mono, clocks.wall - 3e-4
        runner.sample(stamp, read, 0.2, 0.0, 0.0, arrival=read - 4e-4)
    assert runner.stats.summary()['latency_p50_ms'] == pytest.approx(0.6, abs=1e-6)
    # the stamps are judged against the read (d = read - stamp), as without an arrival
    assert runner.sup.clock.lag == pytest.approx(read - stamp, abs=1e-6)


def test_late_updates_count_the_steps_over_half_a_period_since_the_start():
    stats = LoopStats(size=2)                       # the window forgets, the count does not
    for latency in (4e-4, 6e-4, 5e-4, 5.1e-4, 1e-4):
        stats.add(0.0, 1e-3, 0.0, latency)
    assert LATE_S == 5e-4 and stats.late == 2 and stats.summary()['late_updates'] == 2


def test_the_window_keeps_the_newest_rows_oldest_first():
    stats = LoopStats(size=3)
    for i in range(2):
        stats.add(float(i), 1e-3, 0.0, 0.0)
    assert stats.rows[:, 0].tolist() == [0.0, 1.0]          # not yet full
    for i in range(2, 7):
        stats.add(float(i), 1e-3 * i, 0.0, 0.0)
    assert stats.rows[:, 0].tolist() == [4.0, 5.0, 6.0]     # wrapped twice over
    # the rate over the window's span (its oldest row's receipt to its newest)
    summary = stats.summary()
    assert summary['rate_hz'] == pytest.approx(1.0)
    assert summary['period_max_ms'] == pytest.approx(6.0)


def test_the_diagnostics_summary_does_not_hold_up_a_sample(path, monkeypatch):
    """The report's summary (numpy over the window) runs outside the runner's lock: a sample arriving meanwhile is stepped and written at once (under the
    lock, the frames of that time queued behind it: once a second, with the diagnostics)."""
    runner, clocks, written = rig(path)
    feed(runner, clocks, 5)
    inside, release = threading.Event(), threading.Event()
    summary = runner.stats.summary

    def slow_summary():
        inside.set()
        release.wait(10.0)
        return summary()
    monkeypatch.setattr(runner.stats, 'summary', slow_summary)
    reporter = threading.Thread(target=runner.report)
    reporter.start()
    try:
        assert inside.wait(10.0)
        sampler = threading.Thread(target=feed, args=(runner, clocks, 1))
        sampler.start()
        sampler.join(5.0)
        assert not sampler.is_alive() and len(written) == 6
    finally:
        release.set()
        reporter.join(10.0)


def test_a_refused_command_is_an_event_of_the_next_watchdog(path):
    runner, clocks, written = rig(path, refuse='effort 9 N*m beyond the limit 1.2')
    feed(runner, clocks, 3)
    events = runner.watchdog()
    refused = [e for e in events if e.kind == 'rejected']
    assert len(refused) == 3 and 'beyond the limit' in refused[0].message
    assert refused[0].warning
    assert runner.watchdog() == ()                # taken


def test_a_driver_that_cannot_be_commanded_stops_the_writes_until_it_can(path):
    runner, clocks, written = rig(path)
    handed = []
    state = runner.sup.driver_state
    runner.sup.driver_state = lambda status: handed.append(status) or state(status)
    feed(runner, clocks, 5)
    off = DriverStatus(False, True, 'driver disabled')
    events = runner.watchdog(off)
    assert any('driver disabled' in e.message for e in events)
    assert runner.watchdog(off) == () and handed == [off]    # the same state: not again
    count = len(written)
    feed(runner, clocks, 20)
    assert len(written) == count                             # held: nothing written
    runner.watchdog(DriverStatus())
    assert handed == [off, DriverStatus()]
    feed(runner, clocks, 5)
    assert len(written) == count + 5


def test_commands_events_reach_the_watchdog_and_skipped_samples_are_not_steps(path):
    runner, clocks, written = rig(path)
    runner.command('command_closure', 2.0)           # out of [0, 1]: refused
    assert any(e.warning and '2.0' in e.message for e in runner.watchdog())
    feed(runner, clocks, 5)
    rows, steps = len(runner.stats.rows), len(written)
    runner.take_telemetry()
    for _ in range(3):                                       # the same stamp again: skipped
        runner.sample(clocks.wall - 3e-4 - 2e-4, clocks.mono, 0.2, 0.0, 0.0)
    assert (len(runner.stats.rows), len(written)) == (rows, steps)
    assert runner.take_telemetry() is None
    assert runner.sup.counts['repeated'] == 3


def test_feedback_that_stops_faults_on_the_watchdog(path):
    runner, clocks, written = rig(path)
    runner.command('command_closure', 0.5)
    feed(runner, clocks, 10)
    clocks.advance(0.2)                                      # beyond feedback_timeout 0.1 s
    events = runner.watchdog()
    assert any('feedback stopped' in e.message for e in events)
    assert runner.sup.mode is None
