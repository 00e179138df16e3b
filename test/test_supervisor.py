"""Supervisor (pure, injected time): stamps, decimation, faults, held objects, homing."""
import math

import numpy as np
import pytest

from logspiral_ros.control.grasp_loop import GraspLoop
from logspiral_ros.control.supervisor import (
    CONFIRM_WINDOW_S, PAYOUT_BRAKE_TIME_S, DriverStatus, Event, EventThrottle, Supervisor,
    SupervisorConfig, parse_driver_state)
from logspiral_ros.hardware.emulator import MAX_LAG
from logspiral_ros.sim.closed_loop import RPM, measure
from logspiral_ros.sim.grasp import evaluate_grasp, level_pitch, place_object, place_on_top
from logspiral_ros.sim.plant import GripperPlant

pytestmark = pytest.mark.unit
WALL, MONO = 1.7e9, 500.0        # the stamp clock (wall) and the receive clock differ
H = 1e-3
OK_STATE = {'enabled': True, 'active': False, 'level': 'WARN',
            'motors': {'gm6020': {'active': False, 'level': 'WARN',
                                  'reasons': ['command_timeout']}}}


def make(path, **config) -> Supervisor:
    return Supervisor(GraspLoop(path), SupervisorConfig(**config))


def feed(sup, k0, n, angle=1.0, stamp_shift=0.0, effort=0.0):
    """n samples at 1 kHz from sample k0; returns the decisions."""
    return [sup.sample(WALL + (k0 + k) * H + stamp_shift, MONO + (k0 + k) * H, angle, 0.0,
                       effort) for k in range(n)]


def actions(decisions):
    return [d.action for d in decisions]


# --- the driver contract -----------------------------------------------------------------
def test_parse_driver_state_by_levels():
    assert parse_driver_state(OK_STATE, 'gm6020') == DriverStatus(True, True, '')
    off = parse_driver_state(dict(OK_STATE, enabled=False), 'gm6020')
    assert not off.commandable and off.reason == 'driver disabled'
    hot = parse_driver_state(dict(OK_STATE, motors={'gm6020': {
        'level': 'ERROR', 'reasons': ['over_temperature', 'command_timeout']}}), 'gm6020')
    assert not hot.commandable and hot.reason == 'driver: over_temperature'
    lost = parse_driver_state(dict(OK_STATE, motors={'gm6020': {
        'level': 'WARN', 'reasons': ['command_timeout', 'position_uncertain']}}), 'gm6020')
    assert lost.commandable and not lost.position_valid and 'uncertain' in lost.reason
    guessed = dict(OK_STATE, motors={'gm6020': {'level': 'WARN', 'turn_gaps': 3,
                                                 'reasons': ['position_uncertain']}})
    assert parse_driver_state(guessed, 'gm6020').turn_gaps == 3
    assert parse_driver_state(dict(guessed, enabled=False), 'gm6020').turn_gaps == 3
    explicit = parse_driver_state(dict(OK_STATE, motors={'gm6020': {
        'level': 'WARN', 'reasons': [], 'commandable': False, 'position_valid': True}}),
        'gm6020')
    assert not explicit.commandable
    assert not parse_driver_state({'enabled': True, 'level': 'ERROR'}, 'gm6020').commandable


# --- time ----------------------------------------------------------------------------------
def test_a_far_future_stamp_is_skipped_and_the_loop_goes_on(path):
    sup = make(path)
    assert actions(feed(sup, 0, 50)) == ['step'] * 50
    wild = sup.sample(2147483647.0, MONO + 50 * H, 1.0, 0.0, 0.0)
    assert wild.action == 'skip' and sup.counts['stamp_jumps'] == 1
    assert any(e.kind == 'stamp' for e in wild.events)
    assert actions(feed(sup, 51, 100)) == ['step'] * 100       # was: frozen for good
    assert sup.t == pytest.approx(150 * H, abs=1e-5)           # the loop clock never jumped


@pytest.mark.parametrize('shift', [-10.0, -0.5, 0.5, 3600.0])
def test_a_stamp_clock_step_resynchronises(path, shift):
    sup = make(path)
    feed(sup, 0, 50)
    after = feed(sup, 50, 100, stamp_shift=shift)          # every later stamp moved by shift
    first = actions(after).index('step')
    assert first < sup.config.resync_samples                # a few samples, never a freeze
    assert actions(after)[first:] == ['step'] * (100 - first)
    assert sup.counts['resyncs'] == 1
    assert sup.t == pytest.approx((49 + 100 - first) * H, abs=1e-5)   # no jump in the loop's time


def test_repeated_and_old_samples_are_skipped(path):
    sup = make(path)
    feed(sup, 0, 10)
    again = sup.sample(WALL + 9 * H, MONO + 10 * H, 1.0, 0.0, 0.0)
    old = sup.sample(1.0, MONO + 10.5 * H, 1.0, 0.0, 0.0)
    assert again.action == old.action == 'skip' and sup.counts['repeated'] == 2
    assert actions(feed(sup, 11, 5)) == ['step'] * 5


def test_decimation_to_the_control_rate(path):
    sup = make(path, control_rate=250.0)
    decisions = feed(sup, 0, 40)
    assert actions(decisions) == ['step', 'skip', 'skip', 'skip'] * 10
    assert sup.t == pytest.approx(9 * 4 * H, abs=1e-5)                 # h = 4 ms per step
    assert sup.counts['decimated'] == 30


def test_at_the_feedback_rate_every_frame_is_a_step(path):
    """Frames that arrive bunched (late ones after a delay) are not decimated at 1 kHz."""
    sup = make(path)                                          # control_rate 1000 Hz
    feed(sup, 0, 5)
    bunched = [sup.sample(WALL + (5 + 0.2 * i) * H, MONO + (5 + 0.2 * i) * H, 0.0, 0.0, 0.0)
               for i in range(3)]
    assert [d.action for d in bunched] == ['step'] * 3 and sup.counts['decimated'] == 0


def test_h_is_the_stamp_difference_bounded(path):
    sup = make(path, feedback_timeout=0.5)
    feed(sup, 0, 10)
    t0 = sup.t
    feed(sup, 40, 1)                                          # 31 ms later
    assert sup.t - t0 == pytest.approx(0.031, abs=1e-5)
    feed(sup, 240, 1)                                         # 200 ms later: bounded
    assert sup.t - t0 == pytest.approx(0.031 + sup.config.max_step, abs=1e-5)


def test_feedback_stop_holds_and_restarts_from_the_measured_position(path):
    sup = make(path)
    feed(sup, 0, 10)
    sup.command_closure(0.5)
    feed(sup, 10, 10)
    quiet = sup.tick(MONO + 19 * H + 0.15)
    assert quiet.action == 'hold' and quiet.torque is None   # no object held: nothing sent
    assert sup.mode is None and 'feedback stopped' in sup.reason and sup.loop.smc.frozen
    back = feed(sup, 200, 3, angle=1.2)
    assert actions(back) == ['step'] * 3 and sup.mode == 'track'
    assert sup.path.x_of_p(sup.loop.reference.sample(sup.t)[0]) > 0.025   # from 1.2 rad


def test_per_message_warnings_are_throttled(path):
    sup, throttle = make(path), EventThrottle(1.0)
    lines = []
    for k in range(30000):                                     # 10 kHz of bad commands, 3 s
        for event in sup.command_closure(1.5):
            line = throttle.admit(event, k * 1e-4)
            if line:
                lines.append(line)
    assert len(lines) == 3 and 'more like it' in lines[1]
    assert throttle.admit(Event('other', 'x'), 2.9999) == 'x'    # per kind


# --- faults with an object, on the plant -----------------------------------------------------
class Rig:
    """A supervisor on the plant at 1 kHz; ``feeding`` False drops the feedback (and the
    driver zeroes its output, the conservative case); ``offset`` is added to the angle."""

    def __init__(self, sup, plant, offset=0.0) -> None:
        self.sup, self.plant, self.offset = sup, plant, offset
        self.k, self.torque = 0, 0.0

    def run(self, seconds, feeding=True, keep_torque=False):
        out = []
        for _ in range(round(seconds / H)):
            t = self.k * H
            if feeding:
                d = self.sup.sample(WALL + t, MONO + t, *measure(self.plant.state, self.offset))
            else:
                d = self.sup.tick(MONO + t)
            out.append(d)
            if d.torque is not None:
                self.torque = d.torque
            elif not keep_torque:
                self.torque = 0.0
            if not feeding and not keep_torque:
                self.torque = 0.0
            self.plant.step(H, self.torque)
            self.k += 1
        return out


def holding_rig(path, design, **config) -> Rig:
    """Closed on a fixed 40 mm object until contact is held."""
    plant = GripperPlant(design, obstacle=place_object(design, 0.04))
    rig = Rig(make(path, **config), plant)
    rig.run(0.01)
    rig.sup.command_diameter(0.04)
    for _ in range(40):
        rig.run(0.1)
        if rig.sup.held is not None:
            rig.run(0.5)
            return rig
    raise AssertionError('never held')


@pytest.mark.slow        # ~3 s of plant with an object
def test_a_feedback_gap_during_a_hold_keeps_the_same_tension(path, design):
    rig = holding_rig(path, design)
    held = rig.sup.held
    assert rig.plant.state.tension == pytest.approx(held, abs=0.2)
    quiet = rig.run(0.2, feeding=False)                       # 0.2 s gap, output zeroed
    assert all(d.torque == pytest.approx(held * rig.sup.loop.radius)
               for d in quiet[int(rig.sup.config.feedback_timeout / H) + 10:])   # kept sending
    back = rig.run(0.5)
    assert rig.sup.loop.in_contact and rig.sup.loop.hold_tension == held   # the same tension
    # the drum paid cable out while the output was zero (off the range: no position): the
    # held tension plus the brake on the payout, then the held tension alone
    r = rig.sup.loop.radius
    assert back[0].sample is None and back[0].torque > 1.5 * held * r
    assert back[100].sample is not None and back[100].torque == pytest.approx(held * r)
    assert rig.plant.state.tension == pytest.approx(held, abs=0.2)
    assert rig.plant.state.obstacle_forces.sum() > 0.05


@pytest.mark.slow        # ~3 s of plant with an object
def test_on_fault_release_opens_after_the_gap(path, design):
    rig = holding_rig(path, design, on_fault='release')
    quiet = rig.run(0.2, feeding=False)
    assert all(d.torque is None for d in quiet)
    # the plant's frictionless drum spun off the range while the output was zero: the least
    # tension (no position needed) with the brake on the payout stops it and winds it back
    # into the range, where the loop tracks closure 0 (unbraked it spins on, -15 rad in 0.6 s)
    angles = []
    for _ in range(60):
        rig.run(0.01)
        angles.append(rig.plant.state.motor_angle)
    assert not rig.sup.loop.in_contact and rig.sup.goal == 0.0 and rig.sup.held is None
    assert min(angles) > -1.5 and rig.sup.mode == 'track'
    assert rig.sup.loop.reference.goal == pytest.approx(rig.sup.loop.p_taut, abs=1e-9)


@pytest.mark.slow        # ~3 s of plant with an object
def test_driver_disable_and_enable_keeps_the_hold(path, design):
    rig = holding_rig(path, design)
    held = rig.sup.held
    rig.sup.driver_state(DriverStatus(False, True, 'driver disabled'))
    assert all(d.torque is None for d in rig.run(0.05))
    rig.sup.driver_state(DriverStatus())
    rig.run(0.3)
    assert rig.sup.loop.in_contact and rig.sup.held == held
    assert rig.plant.state.tension == pytest.approx(held, abs=0.2)


@pytest.mark.slow        # ~3 s of plant with an object
def test_position_uncertain_stops_position_commanding_but_keeps_the_tension(path, design):
    rig = holding_rig(path, design)
    held = rig.sup.held
    rig.sup.driver_state(DriverStatus(True, False, 'position uncertain'))
    rig.offset = 128.0                                       # the driver's angle is off by turns
    decisions = rig.run(0.3)
    assert all(d.sample is None and d.torque == pytest.approx(held * rig.sup.loop.radius)
               for d in decisions)
    assert rig.sup.mode == 'tension' and rig.plant.state.obstacle_forces.sum() > 0.05
    rig.sup.command_closure(0.3)                              # needs a position: waits
    assert rig.run(0.01)[-1].torque == pytest.approx(held * rig.sup.loop.radius)
    rig.sup.open()                                            # open needs none: least tension
    t_min_torque = rig.sup.loop.limits.t_min * rig.sup.loop.radius
    # the held tension dropped: the chain straightens and drives the drum; braked, the drum
    # stops at straight (unbraked: 7 turns past it at 25 rad/s, the cable slack)
    states = []
    for _ in range(300):
        torque = rig.run(0.01)[-1].torque
        states.append(rig.plant.state)
    assert min(s.motor_angle for s in states) > -0.05
    assert max(abs(s.motor_velocity) for s in states) < 10.0
    assert all(abs(s.motor_velocity) < 0.1 for s in states[-30:])
    assert torque == pytest.approx(t_min_torque, abs=0.05 * rig.sup.loop.radius)
    rig.offset = 0.0
    rig.sup.driver_state(DriverStatus())                      # re-established
    d = rig.run(0.01)[-1]
    assert rig.sup.mode == 'track' and d.sample is not None
    assert rig.sup.loop.reference.goal == pytest.approx(rig.sup.loop.p_taut, abs=1e-9)


def test_an_angle_outside_the_physical_range_is_not_a_position(path):
    sup = make(path)
    feed(sup, 0, 5)
    sup.command_closure(0.5)
    feed(sup, 5, 100)
    tension = sup.path.tension_of_p(sup.loop.reference.sample(sup.t)[0])
    d = feed(sup, 105, 5, angle=128.0)
    assert all(x.sample is None for x in d) and sup.mode == 'tension'
    assert d[-1].torque == pytest.approx(tension * sup.loop.radius, rel=0.2)


def _lose_position(path, effort, velocity=0.0, angle=1.0):
    sup = make(path)
    feed(sup, 0, 5)
    sup.command_closure(0.5)
    feed(sup, 5, 100, effort=effort)
    model = sup.path.tension_of_p(sup._valid_p)
    sup.driver_state(DriverStatus(True, False, 'position uncertain'))
    d = [sup.sample(WALL + (105 + k) * H, MONO + (105 + k) * H, angle, velocity, effort)
         for k in range(5)]
    assert sup.mode == 'tension' and sup.held is None
    return d[-1].torque, model * sup.loop.radius, sup


def test_position_lost_while_pressing_keeps_the_measured_tension(path):
    """Contact not yet detected (a grasp still closing) when the position is lost: the
    tension the motor pulls is kept, not the lower free-space one of the last position;
    but never the measured one of a moving rotor (an acceleration) or a runaway angle."""
    pressing = 9.0 * make(path).loop.radius                  # N*m the motor gives now
    torque, model, _ = _lose_position(path, pressing)
    assert model < 8.0 * make(path).loop.radius and torque == pytest.approx(pressing)
    torque, model, _ = _lose_position(path, pressing, velocity=3.0)      # accelerating
    assert torque == pytest.approx(model)
    torque, model, sup = _lose_position(path, pressing, angle=1e3)       # out of range
    assert torque == pytest.approx(model)
    torque, model, sup = _lose_position(path, 0.0)                       # free space
    assert torque == pytest.approx(sup.loop.limits.clamp(model / sup.loop.radius)
                                   * sup.loop.radius)


def test_blind_the_drum_is_braked_while_it_pays_cable_out(path):
    """Tension only: paying out at v m/s adds v J / (r^2 T); winding adds nothing (the
    cable can only pull); the brake stays inside the tension limits."""
    _, model, sup = _lose_position(path, 0.0)
    r, limits = sup.loop.radius, sup.loop.limits
    free = limits.clamp(model / r)
    brake = sup.path.rotor_inertia / (r * r * PAYOUT_BRAKE_TIME_S)     # N s/m
    cases = ((-5.0, free + brake * 5.0 * r), (5.0, free), (0.0, free), (-1e4, limits.t_max))
    for k, (velocity, tension) in enumerate(cases):
        d = sup.sample(WALL + (110 + k) * H, MONO + (110 + k) * H, 1.0, velocity, 0.0)
        assert sup.mode == 'tension' and d.torque == pytest.approx(tension * r), velocity


# --- a turn count the driver had to guess --------------------------------------------------
def _guessed(path, **config):
    """Closing towards 0.5 when the driver flags the turn count it guessed across a gap."""
    sup = make(path, **config)
    feed(sup, 0, 5)
    sup.command_closure(0.5)
    feed(sup, 5, 100)
    sup.driver_state(DriverStatus(True, False, 'position uncertain', turn_gaps=1))
    return sup


def _pulling(sup, k0, n, angle=1.0, velocity=lambda k: 0.0, pull=0.6, spacing=1):
    """n samples from k0 (``spacing`` periods apart) with the motor pulling ``pull`` N on
    the cable, the speeds quantised to the GM6020's 1 rpm."""
    r = sup.loop.radius
    return [sup.sample(WALL + (k0 + spacing * k) * H, MONO + (k0 + spacing * k) * H, angle,
                       round(velocity(k) * RPM) / RPM, pull * r) for k in range(n)]


def _bare(sup, pull=0.6):
    """rad/s^2 the pull gives the bare drum (no cable, no friction)."""
    return pull * sup.loop.radius / sup.path.rotor_inertia


def test_a_taut_cable_confirms_the_turn_count_the_driver_guessed(path):
    """The drum's whole travel (full curl and a margin each side) is under one turn, so with
    the cable taut (the motor pulling, the drum slowing from 2 rad/s where a slack one would
    speed up) the angle has one turn count: the loop tracks again though the driver still
    flags it, until the driver guesses across another gap or its position is valid again."""
    sup = _guessed(path)
    assert sup._travel < 2 * math.pi and sup.confirm_pull == pytest.approx(0.24)   # 2 x 3 mN m
    n = round(CONFIRM_WINDOW_S / H)                  # samples after the window's first
    slowing = lambda k: max(2.0 - 20.0 * k * H, 0.0)  # noqa: E731
    d = _pulling(sup, 105, n, velocity=slowing)
    assert sup.mode == 'tension' and not sup.turns_confirmed
    assert all(x.sample is None for x in d)
    d = _pulling(sup, 105 + n, 2, velocity=lambda k: slowing(k + n))
    assert sup.turns_confirmed and sup.mode == 'track' and d[-1].sample is not None
    assert any('turn count confirmed at 1.000 rad' in e.message for x in d for e in x.events)
    assert sup.status()['turn_guess_confirmed'] and not sup.status()['position_valid']
    assert sup.loop.reference.goal == pytest.approx(sup.path.closure_to_p(0.5))
    sup.driver_state(DriverStatus(True, False, 'position uncertain', turn_gaps=2))
    _pulling(sup, 110 + n, 5)
    assert not sup.turns_confirmed and sup.mode == 'tension'
    _pulling(sup, 115 + n, n + 1)
    assert sup.turns_confirmed
    sup.driver_state(DriverStatus(True, True, '', turn_gaps=2))   # homed: the count stays
    assert not sup.turns_confirmed and _pulling(sup, 120 + 2 * n, 1)[0].sample is not None


@pytest.mark.parametrize('fraction, confirmed', [(0.2, True), (0.3, False)])
def test_the_speed_rise_that_tells_taut_from_slack(path, fraction, confirmed):
    """Confirmed below a quarter of the bare drum's acceleration, not above (a slack drum
    whose friction takes half the pull still reaches half), through 1 rpm steps."""
    sup = _guessed(path)
    rise = fraction * _bare(sup)
    _pulling(sup, 105, round(CONFIRM_WINDOW_S / H) + 1, velocity=lambda k: -0.5 + rise * k * H)
    assert sup.turns_confirmed == confirmed


@pytest.mark.parametrize('case', ['a turn off', 'slack', 'held by friction',
                                  'travel over a turn', 'a gap'])
def test_the_turn_count_stays_uncertain_unless_the_cable_shows_taut(path, case):
    """Never confirmed: an angle a turn off (outside the travel), a slack drum (its friction
    half the pull: half the bare drum's acceleration), a still drum under a pull below twice
    its friction (friction alone may hold it, slack), a travel of a turn or more (a 1.5 rad
    margin each side: 3.7 + 3 rad), or samples 3 ms apart (no window without a gap)."""
    sup = _guessed(path, **({'position_margin': 1.5} if case == 'travel over a turn' else {}))
    friction_pull = 2 * sup.config.drum_friction / sup.loop.radius     # N, above homing's
    pull = 0.9 * friction_pull if case == 'held by friction' else 0.6
    accel = 0.5 * _bare(sup, pull) if case == 'slack' else 0.0
    angle = 1.0 + 2 * math.pi if case == 'a turn off' else 1.0
    d = _pulling(sup, 105, round(3 * CONFIRM_WINDOW_S / H), angle,
                 lambda k: -1.0 + accel * k * H, pull, spacing=3 if case == 'a gap' else 1)
    assert not sup.turns_confirmed and sup.mode == 'tension'
    assert all(x.sample is None for x in d)


@pytest.mark.slow        # ~9 s of plant with a movable object
def test_a_stall_of_the_world_while_scooping_no_longer_loses_the_object(path, design):
    """The simulated world stops 0.3 s, 0.4 s into the demo's grasp (the rig's process
    starved; the 40 mm object lying on the level mount): the driver's feedback timeout stops
    the loop, the frames resume with the stamps MAX_LAG short of the stall and the turn
    count guessed across the gap. Confirmed from the taut cable, the closure goes on and holds
    the object; left uncertain (the travel taken as a turn), the closure waits and the object
    is lost."""
    def grasp(confirm: bool) -> bool:
        cylinder = place_on_top(design, 0.04)
        plant = GripperPlant(design, obstacle=cylinder, pitch=level_pitch(design))
        sup = make(path) if confirm else make(path, position_margin=1.5)   # over a turn
        torque, stamp, now = 0.0, WALL, MONO
        for k in range(4500):
            if k == 500:
                sup.command_closure(1.0)
            if k == 900:
                sup.driver_state(DriverStatus(False, True, 'driver: feedback_timeout'))
                for _ in range(300):
                    now += H
                    assert sup.tick(now).torque is None       # not commandable: nothing sent
                torque, stamp = 0.0, stamp + 0.3 - MAX_LAG    # the driver zeroed the output
                sup.driver_state(DriverStatus(True, False, 'position uncertain', 1))
            d = sup.sample(stamp, now, *measure(plant.state))
            plant.step(H, torque)
            torque = d.torque if d.torque is not None else torque
            stamp, now = stamp + H, now + H
        assert sup.turns_confirmed == confirm
        return evaluate_grasp(design, cylinder, plant.state).held
    assert grasp(confirm=True)
    assert not grasp(confirm=False)


@pytest.mark.slow        # ~3 s of plant with an object
def test_a_new_controller_reacquires_the_hold(path, design):
    rig = holding_rig(path, design)
    held = rig.sup.held
    rig.sup = make(path)                                      # restart; the driver keeps the torque
    rig.run(0.5, keep_torque=True)
    assert rig.sup.loop.in_contact and rig.sup.held == pytest.approx(held, abs=0.3)
    assert rig.plant.state.tension == pytest.approx(held, abs=0.3)
    assert rig.plant.state.obstacle_forces.sum() > 0.05
    # in free space at rest there is nothing to re-acquire
    free = Rig(make(path), GripperPlant(design))
    free.run(0.05)
    assert not free.sup.loop.in_contact and free.sup.held is None


@pytest.mark.slow
@pytest.mark.parametrize('command', ['open', 'closure'])
def test_only_a_new_command_ends_the_hold(path, design, command):
    rig = holding_rig(path, design)
    rig.sup.open() if command == 'open' else rig.sup.command_closure(0.2)
    rig.run(0.01)
    assert not rig.sup.loop.in_contact and rig.sup.held is None
    goal = rig.sup.loop.p_taut if command == 'open' else 0.2 * path.p_max
    assert rig.sup.loop.reference.goal == pytest.approx(goal)


# --- homing ----------------------------------------------------------------------------------
@pytest.mark.parametrize('start_rad, offset', [
    (-1.0, 0.0), (-0.3, 1.234), (0.0, -3.0), (0.15, 2 * math.pi * 3 + 0.5),
    (-0.6, -2 * math.pi * 20)])
def test_homing_finds_the_zero_from_wrong_offsets(path, design, start_rad, offset):
    plant = GripperPlant(design)
    plant.reset(motor_angle=start_rad)          # slack (< 0), just taut, or curled a little
    rig = Rig(make(path), plant, offset)        # measured = true + offset (lost turns too)
    rig.run(0.01)
    rig.sup.start_homing()
    for _ in range(100):
        rig.run(0.1)
        if rig.sup.mode != 'homing':
            break
    result = rig.sup.homing_result
    assert result.success, result.message
    assert abs(result.zero_angle - offset) < 0.02              # 0.5 mm of cable
    assert abs(plant.state.motor_angle) < 0.02                  # and the motor is there
    rig.offset -= result.zero_angle                             # the driver sets its zero
    rig.sup.zero_set(True)
    d = rig.run(0.05)[-1]
    assert rig.sup.mode == 'track' and abs(d.sample.p) < 2e-3


def test_homing_without_effort_fails_cleanly(path):
    sup = make(path)
    feed(sup, 0, 2)
    sup.start_homing()
    d = sup.sample(WALL + 2 * H, MONO + 2 * H, 1.0, 0.0, math.nan)
    assert not sup.homing_result.success and 'effort' in sup.homing_result.message
    assert d.action == 'step' and sup.mode != 'homing'
    assert np.isnan(sup.homing_result.zero_angle)


def test_supervisor_from_builds_what_the_parameters_say():
    """The controller node's parameters -> its supervised loop, without ROS (what a loop
    run elsewhere builds): every supervision, homing and gain value reaches it."""
    from logspiral_ros.control.homing import HomingConfig
    from logspiral_ros.control.smc import Gains
    from logspiral_ros.control.trajectory import Limits
    from logspiral_ros.nodes.controller import SmcController, supervisor_from
    from logspiral_ros.ros.params import check_values
    given = {'control_rate_hz': 500.0, 'feedback_timeout_s': 0.2, 'hold.on_fault': 'release',
             'feedback.stamp_jump_s': 0.02, 'hold.reacquire_margin_n': 2.0,
             'position_margin_rad': 0.7, 'drum_friction_nm': 0.004, 'diameter_min_m': 0.025,
             'diameter_max_m': 0.05, 'homing.tension_n': 0.5, 'homing.speed_rad_s': 2.0,
             'homing.timeout_s': 30.0, 'smc.lambda_per_s': 11.0, 'smc.ki_per_s2': 3.0,
             'smc.ks_n': 7.0, 'smc.phi_m_s': 0.2, 'tension_max_n': 30.0,
             'contact.enabled': False, 'contact.grip_tension_n': 1.5,
             'trajectory.max_velocity_m_s': 0.25, 'trajectory.max_acceleration_m_s2': 2.5,
             'trajectory.min_duration_s': 0.3}
    sup = supervisor_from(check_values(SmcController.parameter_table(), given, 'test'))
    assert sup.config == SupervisorConfig(
        control_rate=500.0, feedback_timeout=0.2, on_fault='release', stamp_jump=0.02,
        reacquire_margin=2.0, position_margin=0.7, drum_friction=0.004, diameter_min=0.025,
        diameter_max=0.05)
    assert sup.homing_config == HomingConfig(tension=0.5, speed=2.0, timeout=30.0)
    assert sup.loop.smc.gains == Gains(lam=11.0, ki=3.0, ks=7.0, phi=0.2)
    assert sup.loop.limits.t_max == 30.0 and sup.loop.contact is None
    assert sup.loop.grip_tension == 1.5
    assert sup.loop.reference.limits == Limits(0.25, 2.5, 0.3)
