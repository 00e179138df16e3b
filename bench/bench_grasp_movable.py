"""Closing from straight on a movable cylinder lying on the gripper: held per diameter.

The object (mass 1 g per mm of diameter) is laid on the curl-side face at x = fraction *
length, rolls/settles for 0.3 s, then the cable tension is ramped 0 -> T in 1.5 s (motor
torque T r) and held 1 s. Prints held (segments only / palm counted), contacts, tension,
the first time the grasp held for good, and the wall time.

    PYTHONPATH=. .venv/bin/python bench/bench_grasp_movable.py [fraction] [tension_n] [palm 0|1]
"""
from __future__ import annotations

import sys
import time

from logspiral_ros.model.design import load_design
from logspiral_ros.sim.grasp import evaluate_grasp, place_on_top
from logspiral_ros.sim.plant import GripperPlant, segment_contacts

DIAMETERS = [0.02, 0.03, 0.04, 0.05, 0.06]


def close_on(design, diameter: float, fraction: float, tension: float, palm: bool = True,
             settle: float = 0.3, ramp: float = 1.5, hold: float = 1.0, h: float = 1e-3):
    """Run one closing; returns (final report, palm-counted report, state, held-since s,
    max penetration m)."""
    cylinder = place_on_top(design, diameter, fraction, mass=diameter * 1.0)
    plant = GripperPlant(design, obstacle=cylinder, palm=palm)
    r, since, state = design.params.pulley_radius, None, plant.state
    for k in range(round((settle + ramp + hold) / h)):
        t = (k + 1) * h - settle
        state = plant.step(h, r * tension * min(max(t / ramp, 0.0), 1.0))
        held = evaluate_grasp(design, cylinder, state).held
        since = (since if since is not None else (k + 1) * h) if held else None
    depth = segment_contacts(design, plant.current_obstacle, state.q)[0].max()
    return (evaluate_grasp(design, cylinder, state),
            evaluate_grasp(design, cylinder, state, count_palm=True), state, since, depth)


def main(argv: list[str]) -> None:
    fraction = float(argv[0]) if argv else 0.55
    tension = float(argv[1]) if len(argv) > 1 else 10.0
    palm = bool(int(argv[2])) if len(argv) > 2 else True
    design = load_design()
    print(f'fraction {fraction}  T {tension} N  palm {palm}')
    print('D mm | held | held+palm | contacts | tension N | held since s | center mm | '
          'depth mm | wall s')
    for diameter in DIAMETERS:
        start = time.perf_counter()
        report, palm_report, state, since, depth = close_on(design, diameter, fraction,
                                                             tension, palm)
        c = state.obstacle_center * 1e3
        print(f'{diameter * 1e3:4.0f} | {report.held!s:5} | {palm_report.held!s:5} | '
              f'{report.contacts:8d} | {state.tension:9.2f} | '
              f'{"-" if since is None else f"{since:.2f}":>12} | ({c[0]:.0f}, {c[1]:.0f}) | '
              f'{depth * 1e3:8.2f} | {time.perf_counter() - start:.1f}')


if __name__ == '__main__':
    main(sys.argv[1:])
