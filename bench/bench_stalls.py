"""How long a stall of the host the grasp survives: the demo's grasp in one process (the
movable object on the level mount, closure 1.0; sim.closed_loop's quantised feedback and
supervisor) with the controller's host stalling at random, as the fast path does on a
loaded machine: for a stall of L s no sample reaches the controller and the motor keeps
the last command (the driver and the controller stall together); then the queued samples
arrive at once and the loop runs only on those within the driver's ``LOOP_WINDOW`` of the
newest (``hardware.driver_core.Driver``). Stalls start at ``--rate`` per second, L
uniform in [10 ms, max]. Held = sim.grasp.evaluate_grasp at the end. Seeds are fixed and
the same in every cell (a column differs from its neighbour by the stalls' lengths only);
without stalls every run is the same run. The controller's 10 ms watchdog is not
modelled: for a stall over its feedback timeout (0.1 s) the first sample after it faults
and restarts the loop instead.

    python bench/bench_stalls.py [--runs 30] [--sizes-mm 20 40 60] [--max-ms 0 20 40 80 160]
"""
from __future__ import annotations

import argparse
import collections
import itertools
import multiprocessing
import random
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from logspiral_ros.control.curl_path import CurlPath  # noqa: E402
from logspiral_ros.control.grasp_loop import GraspLoop  # noqa: E402
from logspiral_ros.hardware.driver_core import Driver  # noqa: E402
from logspiral_ros.model.design import load_design  # noqa: E402
from logspiral_ros.sim.closed_loop import measure, supervised  # noqa: E402
from logspiral_ros.sim.grasp import evaluate_grasp, level_pitch, place_on_top  # noqa: E402
from logspiral_ros.sim.plant import GripperPlant  # noqa: E402

H = 1e-3                  # s, the GM6020's feedback period
WAIT, SECONDS = 0.5, 4.0  # s straight before the close; s in all
SHORTEST = 0.01           # s, the shortest stall drawn


def stalled_grasp(job: tuple[float, float, float, int]) -> bool:
    """One grasp of a ``diameter`` m object with stalls of up to ``longest`` s starting at
    ``rate`` per second (seeded by ``seed``): held?"""
    diameter, longest, rate, seed = job
    rnd = random.Random(seed)
    design = load_design()
    path = CurlPath(design)
    cylinder = place_on_top(design, diameter)
    plant = GripperPlant(design, obstacle=cylinder, pitch=level_pitch(design))
    sup = supervised(GraspLoop(path), H)
    queue, torque, resume, state = collections.deque(), 0.0, -1.0, plant.state
    for k in range(round(SECONDS / H)):
        t = k * H
        if k == round(WAIT / H):
            sup.command_closure(1.0)
        queue.append((t, measure(state)))
        if longest > 0.0 and t >= resume and rnd.random() < rate * H:
            resume = t + rnd.uniform(SHORTEST, longest)
        pending = None
        if t >= resume:
            newest = queue[-1][0]
            for stamp, sample in queue:
                if stamp >= newest - Driver.LOOP_WINDOW:
                    decision = sup.sample(stamp, t, *sample)
                    if decision.torque is not None:
                        pending = decision.torque
            queue.clear()
        state = plant.step(H, torque)     # one period of command delay, as closed_loop.run
        if pending is not None:
            torque = pending
    return evaluate_grasp(design, cylinder, state).held


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=30)
    ap.add_argument('--sizes-mm', type=float, nargs='+', default=[20, 40, 60])
    ap.add_argument('--max-ms', type=float, nargs='+', default=[0, 20, 40, 80, 160],
                    help='longest stall per column, ms (0: no stalls)')
    ap.add_argument('--rate', type=float, default=2.0, help='stalls per second')
    args = ap.parse_args()
    cells = list(itertools.product(args.sizes_mm, args.max_ms))
    jobs = [(size * 1e-3, longest * 1e-3, args.rate, seed)
            for size, longest in cells for seed in range(args.runs)]
    with multiprocessing.Pool() as pool:
        held = pool.map(stalled_grasp, jobs)
    print(f'\n{args.runs} runs per cell, {args.rate:g} stalls per second, each 10 ms to '
          'the longest:\n')
    print('| object | ' + ' | '.join(f'stalls up to {m:g} ms' if m else 'no stalls'
                                     for m in args.max_ms)
          + ' |\n|---|' + '---|' * len(args.max_ms))
    for i, size in enumerate(args.sizes_mm):
        row = [sum(held[(i * len(args.max_ms) + j) * args.runs:][:args.runs])
               for j in range(len(args.max_ms))]
        print(f'| {size:g} mm | ' + ' | '.join(f'{n}/{args.runs}' for n in row) + ' |')


if __name__ == '__main__':
    main()
