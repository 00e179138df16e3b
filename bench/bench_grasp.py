"""Grasp benchmark: the controller closes on a movable cylinder, 20-60 mm (the paper's range).

The mount is pitched so the curl-side face is level (sim.grasp.level_pitch); each object
(1 g per mm of diameter) lies on that face at sim.grasp.scoop_fraction of the length, the
gripper holds straight for 0.5 s, then one closure 1.0 command; contact is felt from the
motor and the controller holds a tension (sim.closed_loop.grasp: GraspLoop with the paper's
gains + GripperPlant, GM6020 quantisation, 1 kHz). Prints two Markdown tables:

1. per diameter: held, segment contacts, final tension, contact detected at, held since
   (first time the grasp held for good, 10 ms resolution), largest penetration, wall time;
2. robustness: per placement scoop_fraction + (-0.05 .. +0.05), grasps held of the masses
   0.5 / 1 / 2 g per mm, with 25 mm (about the curled tip's pocket) added;
3. the plant's cost over all the grasps of 2, in active-set passes (linear solves) per 1 ms
   step, which a simulated rig must fit into real time: steps that spent every pass
   (GripperPlant.max_active_set_iterations), the worst step, the worst 20 consecutive.

Run: PYTHONPATH=. .venv/bin/python bench/bench_grasp.py [--no-map]
"""
from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from logspiral_ros.control.curl_path import CurlPath
from logspiral_ros.model.design import load_design
from logspiral_ros.sim.closed_loop import grasp
from logspiral_ros.sim.grasp import evaluate_grasp, level_pitch, place_on_top, scoop_fraction
from logspiral_ros.sim.plant import GripperPlant, segment_contacts

DIAMETERS = (0.02, 0.03, 0.04, 0.05, 0.06)
WAIT, SECONDS = 0.5, 4.0
OFFSETS = (-0.05, -0.025, -0.01, 0.0, 0.01, 0.025, 0.05)
MASS_PER_MM = (0.5, 1.0, 2.0)     # g per mm of diameter


def grasp_run(path: CurlPath, diameter: float, fraction: float | None = None,
              mass: float | None = None, detail: bool = True) -> dict:
    design = path.design
    cylinder = place_on_top(design, diameter, fraction, mass)
    plant = GripperPlant(design, obstacle=cylinder, pitch=level_pitch(design))
    loop, run = grasp(path, plant, SECONDS, wait=WAIT)
    contact = since = None
    depth, start, passes, before = 0.0, time.perf_counter(), [], plant.solves
    for k, (t, _, state) in enumerate(run):
        passes.append(plant.solves - before)
        before = plant.solves
        if contact is None and loop.in_contact:
            contact = t
        if detail and k % 10 == 0:
            held = evaluate_grasp(design, cylinder, state)
            since = (since if since is not None else t) if held.held else None
            here = dataclasses.replace(cylinder, center=held.center_m)
            depth = max(depth, segment_contacts(design, here, state.q)[0].max())
    report = evaluate_grasp(design, cylinder, state)
    contact, since = (None if v is None else v - WAIT for v in (contact, since))
    return dict(report=report, contact=contact, since=since if report.held else None,
                depth=depth, wall=time.perf_counter() - start, passes=np.array(passes[1:]))


def _s(value: float | None) -> str:
    return 'never' if value is None else f'{value:.2f}'


def main(argv: list[str]) -> None:
    path = CurlPath(load_design())
    print(f'level mount, closure 1.0 at t = {WAIT} s on a movable cylinder, {SECONDS} s at '
          '1 kHz, paper gains; times from the command\n')
    print('| object (mm) | laid at (of length) | held | contacts | final tension (N) | '
          'contact felt at (s) | held since (s) | max penetration (mm) | wall (s) |')
    print('|---|---|---|---|---|---|---|---|---|')
    for d in DIAMETERS:
        r = grasp_run(path, d)
        rep = r['report']
        print(f"| {d * 1e3:.0f} | {scoop_fraction(d):.3f} | {rep.held} | {rep.contacts} | "
              f"{rep.tension:.2f} | {_s(r['contact'])} | {_s(r['since'])} | "
              f"{r['depth'] * 1e3:.2f} | {r['wall']:.1f} |")
    if '--no-map' in argv:
        return
    print(f'\nHeld of {len(MASS_PER_MM)} masses ({", ".join(f"{m:g}" for m in MASS_PER_MM)} g '
          'per mm) per placement, scoop_fraction + offset:\n')
    print('| object (mm) | ' + ' | '.join(f'{o:+.3f}' for o in OFFSETS) + ' |')
    print('|---|' + '---|' * len(OFFSETS))
    passes = []
    for d in sorted((*DIAMETERS, 0.025)):
        runs = [[grasp_run(path, d, scoop_fraction(d) + off, m * d, detail=False)
                 for m in MASS_PER_MM] for off in OFFSETS]
        passes += [r['passes'] for cell in runs for r in cell]
        print(f"| {d * 1e3:.0f} | " + ' | '.join(
            f"{sum(r['report'].held for r in cell)}/{len(MASS_PER_MM)}" for cell in runs) + ' |')
    print_passes(passes)


def print_passes(passes: list[np.ndarray]) -> None:
    """Table 3 (the first step, which lays the body on its stops, left out)."""
    cap = GripperPlant.max_active_set_iterations
    capped = [int((p >= cap).sum()) for p in passes]
    window = max(np.convolve(p, np.ones(20, dtype=int), 'valid').max() for p in passes)
    print(f'\nThe plant over these {len(passes)} grasps, active-set passes per 1 ms step:\n')
    print('| grasps with a step at the cap | steps at the cap | mean per step | worst step | '
          'worst 20 steps |\n|---|---|---|---|---|')
    print(f'| {sum(c > 0 for c in capped)} | {sum(capped)} | '
          f'{np.concatenate(passes).mean():.3f} | {max(p.max() for p in passes)} | {window} |')


if __name__ == '__main__':
    main(sys.argv[1:])
