"""Grasps over ROS per object size: the demo's sequence (the simulated suite as the demo
starts it, fast path; no recorder), N runs per size, optionally with a CPU-bound process
on the other core. Held = the simulator's ``sim/grasp`` at the end of the hold; a miss
prints the simulator's report and the controller's faults (stops, tension only) after the
close. Per size also the runs in which the simulated world fell behind real time after the
close (its ``/diagnostics`` warned: lag lost, or under 0.9x in a one-second window), each
such run with the demo's line on it.

    python bench/bench_sizes.py [--runs 10] [--sizes-mm 20 30 40 50 60] [--load]
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from logspiral_ros.tools import demo  # noqa: E402
from logspiral_ros.tools.demo_commander import WORLD  # noqa: E402


def _burn() -> None:
    while True:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=10)
    ap.add_argument('--sizes-mm', type=float, nargs='+', default=[20, 30, 40, 50, 60])
    ap.add_argument('--hold', type=float, default=1.0, help='s held before the verdict')
    ap.add_argument('--load', action='store_true', help='a CPU-bound process beside it')
    args = ap.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    burner = multiprocessing.Process(target=_burn, daemon=True) if args.load else None
    if burner:
        burner.start()
    rows = {}
    try:
        for size in args.sizes_mm:
            held, late = [], []
            for _ in range(args.runs):
                lines = []
                _, grasp, contact, _ = demo.grasp_sequence(
                    size * 1e-3, args.hold, 'local', None,
                    lambda phase, detail='', final=False: lines.append((phase, detail)))
                held.append(bool(grasp and grasp['held']))
                faults = [d for p, d in lines if p == 'the controller'] or ['none']
                world = [d for p, d in lines if p == WORLD] or ['real time']
                late.append(world != ['real time'])
                why = '' if held[-1] else (f", the sim's report: {grasp}, the controller's "
                                           f"faults: {'; '.join(faults)}")
                if late[-1] or not held[-1]:
                    why += f"; the simulated world: {'; '.join(world)}"
                print(f'{size:g} mm: held {held[-1]}, contact felt {contact}{why}',
                      file=sys.stderr, flush=True)
            rows[size] = held, late
    finally:
        if burner:
            burner.terminate()
    load = 'with a CPU-bound process' if args.load else 'quiet'
    print(f'\n| object ({load}) | held | the world behind real time |\n|---|---|---|')
    for size, (held, late) in rows.items():
        print(f'| {size:g} mm | {sum(held)}/{len(held)} | {sum(late)}/{len(late)} |')


if __name__ == '__main__':
    main()
