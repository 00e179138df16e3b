"""Grasp benchmark: a slow cable-tension ramp (0 -> T over 1.5 s, then hold) against a
fixed cylinder placed by sim.grasp.place_object, for the paper's 20-60 mm range.

Prints one Markdown table: final tension, contact count, enclosed, held, time to grasp
(first time held), largest penetration, and the plant's real-time factor.
Run: .venv/bin/python bench/bench_grasp.py [final tension N, default 6]
"""
from __future__ import annotations

import sys
import time

import numpy as np

from logspiral_ros.model.design import load_design
from logspiral_ros.sim.grasp import evaluate_grasp, place_object
from logspiral_ros.sim.plant import GripperPlant, load_plant_options, segment_contacts

DIAMETERS = (0.02, 0.03, 0.04, 0.05, 0.06)
DT, RAMP_S, HOLD_S = 1e-3, 1.5, 1.0


def grasp_run(design, diameter: float, tension: float) -> dict:
    cylinder = place_object(design, diameter)
    plant = GripperPlant(design, obstacle=cylinder, **load_plant_options())
    radius_torque = tension * design.params.pulley_radius   # motor at rest: tau = r T
    first, depth, start = None, -np.inf, time.perf_counter()
    steps = round((RAMP_S + HOLD_S) / DT)
    for k in range(1, steps + 1):
        state = plant.step(DT, radius_torque * min(1.0, k * DT / RAMP_S))
        depth = max(depth, segment_contacts(design, cylinder, state.q)[0].max())
        if first is None and evaluate_grasp(design, cylinder, state).held:
            first = state.time
    wall = time.perf_counter() - start
    report = evaluate_grasp(design, cylinder, state)
    return dict(d=diameter, report=report, first=first, depth=depth,
                rtf=steps * DT / wall)


def main() -> None:
    tension = float(sys.argv[1]) if len(sys.argv) > 1 else 6.0
    design = load_design()
    print(f'tension ramp 0 -> {tension} N over {RAMP_S} s, hold {HOLD_S} s, dt {DT} s\n')
    print('| object (mm) | final tension (N) | contacts | enclosed | held | '
          'time to grasp (s) | max penetration (mm) | sim+evaluation speed (x real time) |')
    print('|---|---|---|---|---|---|---|---|')
    for diameter in DIAMETERS:
        r = grasp_run(design, diameter, tension)
        rep = r['report']
        first = f"{r['first']:.3f}" if r['first'] is not None else 'never'
        print(f"| {diameter * 1e3:.0f} | {rep.tension:.2f} | {rep.contacts} | {rep.enclosed} "
              f"| {rep.held} | {first} | {max(r['depth'], 0.0) * 1e3:.3f} | {r['rtf']:.1f}x |")


if __name__ == '__main__':
    main()
