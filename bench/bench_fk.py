"""Forward kinematics timing: per-call time of each method and vectorised throughput.

    .venv/bin/python bench/bench_fk.py   (after ./dev has created .venv)
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from logspiral_ros.model.design import load_design  # noqa: E402
from logspiral_ros.model.kinematics import (  # noqa: E402
    PinocchioFK, batch_fk, batch_tip, dh_fk, geometric_fk)


def per_call(func, q: np.ndarray, repeats: int = 2000) -> float:
    """Best of 5 rounds, seconds per call."""
    best = float('inf')
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeats):
            func(q)
        best = min(best, (time.perf_counter() - start) / repeats)
    return best


def throughput(func, qs: np.ndarray) -> float:
    best = float('inf')
    for _ in range(3):
        start = time.perf_counter()
        func(qs)
        best = min(best, time.perf_counter() - start)
    return len(qs) / best


def main() -> None:
    design = load_design()
    rng = np.random.default_rng(0)
    q = rng.uniform(design.lower, design.upper)
    pin_fk = PinocchioFK(design)
    rows = [
        ('geometric (numpy)', per_call(lambda x: geometric_fk(design, x), q)),
        ('Denavit-Hartenberg', per_call(lambda x: dh_fk(design, x), q, 500)),
        ('pinocchio', per_call(pin_fk, q)),
    ]
    base = rows[0][1]
    print('| FK method, one configuration | us/call | vs geometric |')
    print('|---|---:|---:|')
    for name, seconds in rows:
        print(f'| {name} | {seconds * 1e6:.1f} | {seconds / base:.2f}x |')
    qs = rng.uniform(design.lower, design.upper, size=(200_000, design.n))
    print()
    print('| vectorised FK, 200k configurations | configurations/s |')
    print('|---|---:|')
    print(f'| batch_fk (all joints) | {throughput(lambda x: batch_fk(design, x), qs):,.0f} |')
    print(f'| batch_tip (tip only) | {throughput(lambda x: batch_tip(design, x), qs):,.0f} |')


if __name__ == '__main__':
    main()
