"""``demo``: the simulated gripper grasps a cylinder; bag, plots and a summary.

    demo [--diameter 0.04] [--out out/demo] [--hold 2.0]

Starts the simulated rig (``sim_rig``: the emulated GM6020 and the gripper plant, mounted
with its curl-side face level and a movable cylinder lying on it where the curl scoops it),
the bringup nodes (driver on the rig's bus, kinematics, controller) and ``record`` as the
launch file does (``--wiring local``: driver
and controller in one process, the controller on the driver's fast path; ``topics``: each
node a process), sends close (closure 1.0), hold, open, then writes the bag, the Figs.
13-16 plots and ``summary.json`` into --out.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReaderError
from rosbags.rosbag2.errors import ReaderError

from logspiral_ros.executables import BRINGUP, nice_prefix
from logspiral_ros.model.design import DesignError, default_params_path, load_design
from logspiral_ros.sim.grasp import level_pitch, place_on_top
from logspiral_ros.tools.cli import OneLineParser
from logspiral_ros.tools.plots import plot_bag, series_from_bag

NAMESPACE = 'demo'


def parse(argv: list[str]) -> argparse.Namespace:
    parser = OneLineParser(prog='demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--diameter', type=float, default=0.04,
                        help='object diameter in m (0.02-0.06, default %(default)s)')
    parser.add_argument('--out', default='out/demo',
                        help='output folder, replaced (default %(default)s)')
    parser.add_argument('--hold', type=float, default=2.0,
                        help='hold time in s (0.5-20, default %(default)s)')
    parser.add_argument('--wiring', choices=('local', 'topics'), default='local',
                        help='local: driver + controller in one process (the fast path, '
                        'default); topics: every node a process')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.diameter) and 0.02 <= args.diameter <= 0.06):
        parser.error(f'--diameter: must be in [0.02, 0.06] m, got {args.diameter}')
    if not (math.isfinite(args.hold) and 0.5 <= args.hold <= 20.0):
        parser.error(f'--hold: must be in [0.5, 20] s, got {args.hold}')
    return args


def command(*args: str) -> list[str]:
    """The command line of ``python -m logspiral_ros ARGS``, niced as launch does it."""
    return [*nice_prefix(args[0]), sys.executable, '-m', 'logspiral_ros', *args]


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(command(*args),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=os.environ.copy(), text=True)


CHANNEL = 'gm6020_sim'       # the rig's bus (one per ROS domain and namespace)


def ros_args(*exes: str) -> list[str]:
    """--ros-args for a process running the nodes of ``exes``: the demo namespace and their
    parameter files; the driver on the rig's bus."""
    config = default_params_path().parent
    files = {exe: files for exe, _, _, files in BRINGUP} | {'sim_rig': ['gripper.yaml']}
    names = dict.fromkeys(f for exe in exes for f in files[exe])
    driver = ['-p', 'interface:=rig'] if 'driver' in exes else []
    channel = ['-p', f'channel:={CHANNEL}'] if {'driver', 'sim_rig'} & set(exes) else []
    return ['--ros-args', '-r', f'__ns:=/{NAMESPACE}',
            *[a for f in names for a in ('--params-file', str(config / f))], *driver,
            *channel]


def spawn_gripper(driver_args: list[str], wiring: str) -> list[subprocess.Popen]:
    """Driver and controller: one process (local wiring, the fast path) or two."""
    if wiring == 'local':
        return [_spawn('bringup', '--nodes', 'driver', 'controller',
                       *ros_args('driver', 'controller'), *driver_args)]
    return [_spawn('driver', *ros_args('driver'), *driver_args),
            _spawn('controller', *ros_args('controller'))]


def spawn_suite(rig_args: list[str], driver_args: list[str], wiring: str
                ) -> list[subprocess.Popen]:
    """As launch/bringup.launch.py starts it: the simulated rig (first, stopped last: the
    driver's zeros reach it), driver and controller (:func:`spawn_gripper`), kinematics."""
    started = []
    try:       # a Ctrl-C between two: the ones started are stopped, not left behind
        started.append(_spawn('sim_rig', *ros_args('sim_rig'), *rig_args))
        started += spawn_gripper(driver_args, wiring)
        started.append(_spawn('kinematics', *ros_args('kinematics')))
    except BaseException:
        stop_all(started)
        raise
    return started


def stop_all(procs: list[subprocess.Popen]) -> None:
    """Stop ``procs`` in order, each waited for; a Ctrl-C meanwhile (the first one: the
    demo ignores the rest) is raised after the last."""
    interrupted = False
    for proc in procs:
        try:
            _stop(proc)
        except KeyboardInterrupt:
            interrupted = True
            _stop(proc)
    if interrupted:
        raise KeyboardInterrupt


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Progress:
    """One status line, rewritten in place on a terminal, printed per phase otherwise."""

    def __init__(self) -> None:
        self.start = time.monotonic()
        self.tty = sys.stdout.isatty()

    def __call__(self, phase: str, detail: str = '', final: bool = False) -> None:
        line = f'[demo {time.monotonic() - self.start:5.1f} s] {phase:<28} {detail}'
        if self.tty:
            print('\r' + line.ljust(78), end='\n' if final else '', flush=True)
        elif final:
            print(line, flush=True)


def _since(t: np.ndarray, inside: np.ndarray) -> float | None:
    """First time after which ``inside`` stays true; None if it is false at the end (or
    there are no samples)."""
    outside = np.flatnonzero(~inside)
    if not t.size:
        return None
    if not outside.size:
        return 0.0
    return float(t[outside[-1] + 1]) if outside[-1] + 1 < len(t) else None


def summarize(bag: Path, phases: dict[str, float], grasp: dict | None, contact: bool,
              step_length: float) -> dict:
    """From the bag: the closing (command to contact: RMS tracking error, overshoot), the
    grasp (time from the command until sim/grasp held for good, hold tension) and the
    release, a free-space step back to straight (settling time into the open band,
    steady-state error). Times are from each phase's command."""
    from logspiral_ros.tools.demo_commander import OPEN_BAND
    series = series_from_bag(bag)
    error, tension, held = series['error'], series['tension'], series.get('held')

    def phase(s, start: str, end: str):
        window = (s.t >= phases[start]) & (s.t < phases[end])
        return s.t[window] - phases[start], s.values[window]

    _, closing = phase(error, 'close', 'closed')
    t_open, release = phase(error, 'open', 'end')
    time_to_grasp = None
    if held is not None:
        t_held, flags = phase(held, 'close', 'open')
        time_to_grasp = _since(t_held, flags.astype(bool)) if flags.size else None
    hold_tension = tension.values[tension.t < phases['open']]
    return {
        'diameter_m': phases['diameter'],
        'closed_after_s': phases['closed'] - phases['close'],
        'contact_detected': contact,
        'closing_rms_error_m': float(np.sqrt(np.mean(closing ** 2))) if closing.size else None,
        'closing_overshoot_pct': float(max(0.0, closing.max()) / step_length * 100.0)
        if closing.size else None,
        'time_to_grasp_s': time_to_grasp,
        'hold_tension_n': float(hold_tension[-1]) if hold_tension.size else None,
        'release_settling_time_s': _since(t_open, np.abs(release) <= OPEN_BAND),
        'release_band_m': OPEN_BAND,
        'release_steady_state_error_m': float(np.mean(np.abs(release[t_open > t_open[-1]
                                                                      - 0.3])))
        if release.size else None,
        'grasp': grasp,
        'grasp_held': bool(grasp and grasp.get('held')),
    }


def object_args(design, diameter: float) -> list[str]:
    """The rig's -p for the movable cylinder of ``diameter`` on the level-mounted gripper."""
    cylinder = place_on_top(design, diameter)
    return ['-p', f'sim.object_diameter_m:={diameter!r}',
            '-p', f'sim.object_mass_kg:={cylinder.mass!r}',
            '-p', f'sim.mount_pitch_rad:={level_pitch(design)!r}']


def grasp_sequence(diameter: float, hold: float, wiring: str, bag: Path | None,
                   progress: Callable[..., None]) -> tuple[dict, dict | None, bool, float]:
    """The simulated suite with the movable object of ``diameter`` (m) on the level mount,
    the close-hold-open sequence, recorded to ``bag`` if given: (phase times, the sim's
    grasp report at the end of the hold, contact felt, the closing step length (m))."""
    from logspiral_ros.tools.demo_commander import DemoCommander
    design = load_design()
    cylinder = place_on_top(design, diameter)
    progress('starting the simulated suite', f'object {diameter * 1e3:.0f} mm, '
             f'{cylinder.mass * 1e3:.0f} g, lying at ({cylinder.center[0] * 1e3:.1f}, '
             f'{cylinder.center[1] * 1e3:.1f}) mm', True)
    # motor/joint_states at 500 Hz: the recorder and the topic wiring share two cores (on
    # the fast path the controller sees every 1 kHz frame whatever this rate)
    suite, recorder = [], []
    try:
        suite = spawn_suite(object_args(design, diameter), ['-p', 'publish_rate_hz:=500.0'],
                            wiring)
        if bag is not None:
            recorder = [_spawn('record', '-o', str(bag), '--namespace', NAMESPACE)]
        with DemoCommander(NAMESPACE) as commander:
            phases = commander.run_sequence(
                hold, progress, lambda: all(p.poll() is None for p in suite),
                recorded=bag is not None)
            step = float(np.linalg.norm(commander.final_reference - commander.initial_tip))
            return phases, commander.hold_grasp, commander.contact, step
    finally:
        stop_all([*recorder, *reversed(suite)])   # the rig last: the driver zeroes the motor


def run(args: argparse.Namespace) -> dict:
    design = load_design()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    bag = out / 'bag'
    progress = Progress()
    phases, grasp, contact, step = grasp_sequence(args.diameter, args.hold, args.wiring, bag,
                                                  progress)
    progress('writing plots and summary', str(out), True)
    plots = plot_bag(design, bag, out)
    summary = summarize(bag, {**phases, 'diameter': args.diameter}, grasp, contact, step)
    summary['plots'] = [p.name for p in plots]
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    return summary


def _fmt(value: float | None, scale: float, unit: str, digits: int) -> str:
    return '-' if value is None else f'{value * scale:.{digits}f} {unit}'


def _interrupt_once(signum, frame) -> None:
    # The first Ctrl-C ends the sequence; the suite's clean-up (every process stopped, the
    # rig last, the bag closed) then runs to its end whatever follows: a terminal sends the
    # signal to the whole group, launch forwards another, an impatient user presses again.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _report(summary: dict, out: str) -> None:
    f = _fmt
    print(f"closed in {summary['closed_after_s']:.2f} s"
          f"{' (contact felt from the motor current)' if summary['contact_detected'] else ''}"
          f": RMS tracking error {f(summary['closing_rms_error_m'], 1e3, 'mm', 1)}, overshoot "
          f"{f(summary['closing_overshoot_pct'], 1, '%', 2)}; grasped after "
          f"{f(summary['time_to_grasp_s'], 1, 's', 2)}; released, settled within "
          f"{summary['release_band_m'] * 1e3:.0f} mm after "
          f"{f(summary['release_settling_time_s'], 1, 's', 2)} (steady-state "
          f"{f(summary['release_steady_state_error_m'], 1e3, 'mm', 2)})")
    grasp = summary['grasp'] or {}
    print(f"grasp held: {'yes' if summary['grasp_held'] else 'no'} "
          f"({grasp.get('contacts', 0)} segments on the object, hold tension "
          f"{_fmt(summary['hold_tension_n'], 1, 'N', 2)})")
    print(f'wrote {out}/summary.json, {len(summary["plots"])} plots and the bag')


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGINT, _interrupt_once)
    try:
        _report(run(args), args.out)
    except (DesignError, ValueError, TimeoutError, RuntimeError, OSError, ReaderError,
            AnyReaderError) as err:   # RuntimeError: a suite process stopped
        print(f'demo: error: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if sys.stdout.isatty():
            print()                   # below the progress line
        print(f'demo: interrupted; the suite is stopped, the bag so far in {args.out}/bag, '
              'no plots or summary', file=sys.stderr)
        return 130
    return 0


if __name__ == '__main__':
    sys.exit(main())
