"""``demo``: the simulated gripper grasps a cylinder; bag, plots and a summary.

    demo [--diameter 0.04] [--out out/demo] [--hold 2.0]

Starts ``bringup --sim`` (driver with the emulated GM6020 and the gripper plant holding
a cylinder, kinematics, controller) and ``record`` as processes, sends close-on-object,
hold, open, then writes the bag, the Figs. 13-16 plots and ``summary.json`` into --out.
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
from pathlib import Path

import numpy as np

from logspiral_ros.model.design import DesignError, load_design
from logspiral_ros.sim.grasp import place_object
from logspiral_ros.tools.cli import OneLineParser
from logspiral_ros.tools.plots import plot_bag, series_from_bag

NAMESPACE = 'demo'
SETTLE_BAND = 1e-3        # m: |tip error| inside this band counts as settled


def parse(argv: list[str]) -> argparse.Namespace:
    parser = OneLineParser(prog='demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--diameter', type=float, default=0.04,
                        help='object diameter in m (0.02-0.06)')
    parser.add_argument('--out', default='out/demo', help='output folder (replaced)')
    parser.add_argument('--hold', type=float, default=2.0, help='hold time in s (0.5-20)')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.diameter) and 0.02 <= args.diameter <= 0.06):
        parser.error(f'--diameter: must be in [0.02, 0.06] m, got {args.diameter}')
    if not (math.isfinite(args.hold) and 0.5 <= args.hold <= 20.0):
        parser.error(f'--hold: must be in [0.5, 20] s, got {args.hold}')
    return args


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'logspiral_ros', *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=os.environ.copy(), text=True)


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


def summarize(bag: Path, phases: dict[str, float], grasp: dict | None, contact: bool,
              step_length: float) -> dict:
    """Settling time, overshoot, RMS and steady-state error of the close-and-hold phase
    (times from the close command), and the grasp at the end of the hold."""
    series = series_from_bag(bag)
    error, tension = series['error'], series['tension']
    window = (error.t >= phases['close']) & (error.t < phases['open'])
    t, e = error.t[window] - phases['close'], error.values[window]
    outside = np.flatnonzero(np.abs(e) > SETTLE_BAND)
    if not outside.size:
        settled = 0.0
    elif outside[-1] + 1 < len(t):
        settled = float(t[outside[-1] + 1])
    else:
        settled = None                       # still outside the band when the hold ended
    tail = t > t[-1] - 0.5
    held_tension = tension.values[tension.t < phases['open']]
    return {
        'diameter_m': phases['diameter'],
        'closed_after_s': phases['closed'] - phases['close'],
        'contact_detected': contact,
        'settling_time_s': settled,
        'overshoot_pct': float(max(0.0, e.max()) / step_length * 100.0),
        'rms_error_m': float(np.sqrt(np.mean(e ** 2))),
        'steady_state_error_m': float(np.mean(np.abs(e[tail]))),
        'hold_tension_n': float(held_tension[-1]) if held_tension.size else None,
        'grasp': grasp,
        'grasp_held': bool(grasp and grasp.get('held')),
    }


def run(args: argparse.Namespace) -> dict:
    from logspiral_ros.nodes.demo_commander import DemoCommander
    design = load_design()
    cylinder = place_object(design, args.diameter)
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    bag = out / 'bag'
    progress = Progress()
    progress('starting the simulated suite', f'object {args.diameter * 1e3:.0f} mm at '
             f'({cylinder.center[0] * 1e3:.1f}, {cylinder.center[1] * 1e3:.1f}) mm', True)
    center = f'[{cylinder.center[0]!r}, {cylinder.center[1]!r}]'
    suite = _spawn('bringup', '--sim', '--namespace', NAMESPACE, '--ros-args',
                   '-p', f'sim.object_diameter_m:={args.diameter!r}',
                   '-p', f'sim.object_center_m:={center}')
    recorder = _spawn('record', '-o', str(bag), '--namespace', NAMESPACE)
    try:
        with DemoCommander(NAMESPACE) as commander:
            phases = commander.run_sequence(args.diameter, args.hold, progress,
                                            lambda: suite.poll() is None)
            grasp, contact = commander.hold_grasp, commander.contact
            step = float(np.linalg.norm(commander.final_reference - commander.initial_tip))
    finally:
        _stop(recorder)
        _stop(suite)
    progress('writing plots and summary', str(out), True)
    plots = plot_bag(design, bag, out, cylinder)
    summary = summarize(bag, {**phases, 'diameter': args.diameter}, grasp, contact, step)
    summary['plots'] = [p.name for p in plots]
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    try:
        summary = run(args)
    except (DesignError, ValueError, TimeoutError, RuntimeError) as err:
        print(f'demo: error: {err}', file=sys.stderr)
        return 1
    settle = summary['settling_time_s']
    print(f"closed in {summary['closed_after_s']:.2f} s"
          f"{' (contact felt from the motor current)' if summary['contact_detected'] else ''}"
          f", settling time {'-' if settle is None else f'{settle:.2f} s'}, overshoot "
          f"{summary['overshoot_pct']:.2f} %, RMS error {summary['rms_error_m'] * 1e3:.2f} mm,"
          f" steady-state {summary['steady_state_error_m'] * 1e3:.3f} mm")
    grasp = summary['grasp'] or {}
    print(f"grasp held: {'yes' if summary['grasp_held'] else 'no'} "
          f"({grasp.get('contacts', 0)} segments on the object, hold tension "
          f"{summary['hold_tension_n'] or 0.0:.2f} N)")
    print(f'wrote {args.out}/summary.json, {len(summary["plots"])} plots and the bag')
    return 0


if __name__ == '__main__':
    sys.exit(main())
