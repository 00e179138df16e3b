"""Benchmark: dynamics terms, one quasi-static solve, the plant's real-time factor, its
step's cost after the CPU idled (as in real time), and MuJoCo's real-time factor on the
exported model (`model mjcf`, if mujoco is installed).

    .venv/bin/python bench/bench_dynamics.py [--seconds 5]

All rows are measured in the same run, so their ratios are meaningful on this machine.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from logspiral_ros.model.design import load_design  # noqa: E402
from logspiral_ros.model.dynamics import Dynamics  # noqa: E402
from logspiral_ros.model.statics import QuasiStatic  # noqa: E402
from logspiral_ros.sim.grasp import level_pitch, place_on_top  # noqa: E402
from logspiral_ros.sim.plant import Cylinder, GripperPlant  # noqa: E402


def per_call(func, repeat: int = 2000) -> float:
    """Best of 5 runs of `repeat` calls: seconds per call."""
    best = float('inf')
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(repeat):
            func()
        best = min(best, (time.perf_counter() - start) / repeat)
    return best


def solve_times(solver: QuasiStatic, warm: bool, count: int = 300
                ) -> tuple[float, float, float]:
    """Median and max wall seconds, and max CPU (thread) seconds, per solve_displacement
    along a curl/uncurl sweep (CPU time separates the solver from scheduling delays)."""
    xs = solver.max_displacement * (0.5 + 0.45 * np.sin(np.linspace(0, 6 * np.pi, count)))
    wall, cpu = [], []
    for x in xs:
        start, start_cpu = time.perf_counter(), time.thread_time()
        solver.solve_displacement(float(x), warm_start=warm)
        wall.append(time.perf_counter() - start)
        cpu.append(time.thread_time() - start_cpu)
    return float(np.median(wall)), float(np.max(wall)), float(np.max(cpu))


def paced_cost(plant: GripperPlant, steps: int, torque: float) -> tuple[float, float]:
    """Median wall seconds of one 1 ms plant step, back to back and each after a 1 ms
    sleep (as the plant's process steps in real time: the CPU idles between steps), run
    alternately in blocks of 100 so both see the same machine."""
    back, paced = [], []
    for block in range(2 * (steps // 100)):
        for _ in range(100):
            start = time.perf_counter()
            plant.step(1e-3, torque)
            (paced if block % 2 else back).append(time.perf_counter() - start)
            if block % 2:
                time.sleep(1e-3)
    return float(np.median(back)), float(np.median(paced))


def real_time_factor(plant: GripperPlant, seconds: float, torque: float
                     ) -> tuple[float, float, float]:
    """Simulated seconds per wall second and per CPU second at a 1 kHz step, and linear
    solves per step."""
    plant.reset()
    solves0, steps = plant.solves, round(seconds / 1e-3)
    start, start_cpu = time.perf_counter(), time.thread_time()
    for _ in range(steps):
        plant.step(1e-3, torque)
    wall, cpu = time.perf_counter() - start, time.thread_time() - start_cpu
    return seconds / wall, seconds / cpu, (plant.solves - solves0) / steps


def mujoco_real_time_factor(design, seconds: float, drum: bool, tension: float
                            ) -> tuple[float, float, float] | None:
    """Simulated per wall and per CPU second of MuJoCo on the exported model at its stable
    default step (discrete integrator), holding a tension (drum: the equivalent torque);
    and the step in ms. None without mujoco."""
    try:
        import mujoco
    except ImportError:
        return None
    from logspiral_ros.model.mjcf import generate_mjcf
    from logspiral_ros.tools.model_cli import plant_drum
    spec = plant_drum(design) if drum else None
    model = mujoco.MjModel.from_xml_string(generate_mjcf(design, drum=spec, meshes=False))
    data = mujoco.MjData(model)
    data.ctrl[0] = tension * spec.pulley_radius if drum else tension
    steps = round(seconds / model.opt.timestep)
    start, start_cpu = time.perf_counter(), time.thread_time()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    wall, cpu = time.perf_counter() - start, time.thread_time() - start_cpu
    return seconds / wall, seconds / cpu, model.opt.timestep * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=5.0, help='simulated time per case')
    args = parser.parse_args()
    design = load_design()
    dyn = Dynamics(design)
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 0.5, design.n)
    qd, qdd = rng.normal(size=design.n), rng.normal(size=design.n)
    rows = [
        ('D(q)  mass matrix (crba)', per_call(lambda: dyn.mass_matrix(q)), 'us'),
        ('C(q, qd) matrix', per_call(lambda: dyn.coriolis(q, qd)), 'us'),
        ('G(q)', per_call(lambda: dyn.gravity(q)), 'us'),
        ('C qd + G (nle)', per_call(lambda: dyn.nonlinear(q, qd)), 'us'),
        ('inverse dynamics incl. K, b', per_call(lambda: dyn.inverse(q, qd, qdd)), 'us'),
        ('forward dynamics (aba) incl. K, b', per_call(lambda: dyn.forward(q, qd, qdd)), 'us'),
    ]
    warm = solve_times(QuasiStatic(design), warm=True)
    cold = solve_times(QuasiStatic(design), warm=False)
    rows += [('quasi-static solve, warm (median)', warm[0], 'us'),
             ('quasi-static solve, warm (max wall)', warm[1], 'us'),
             ('quasi-static solve, warm (max CPU)', warm[2], 'us'),
             ('quasi-static solve, cold (median)', cold[0], 'us'),
             ('quasi-static solve, cold (max wall)', cold[1], 'us'),
             ('quasi-static solve, cold (max CPU)', cold[2], 'us')]
    plant = GripperPlant(design)
    cases = [('plant RTF, 1 kHz, partial curl (3 N)', plant, 3.0 * 0.025),
             ('plant RTF, 1 kHz, full curl (1.2 N*m)', plant, 1.2),
             ('plant RTF, 1 kHz, 40 mm cylinder', GripperPlant(
                 design, obstacle=Cylinder((0.17, 0.045), 0.04)), 0.4),
             ('plant RTF, 1 kHz, movable 40 mm scooped', GripperPlant(
                 design, obstacle=place_on_top(design, 0.04, mass=0.05),
                 pitch=level_pitch(design)), 0.4)]
    print(f'# {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}, '
          f'{args.seconds:g} s simulated per plant case')
    print(f"{'quantity':<42} {'value':>12}")
    for name, seconds, _ in rows:
        print(f'{name:<42} {seconds * 1e6:>9.1f} us')
    for name, sim, torque in cases:
        rtf, rtf_cpu, solves = real_time_factor(sim, args.seconds, torque)
        print(f'{name:<42} {rtf:>11.1f}x   (per CPU second {rtf_cpu:.1f}x, '
              f'{solves:.2f} solves/step)')
    back, paced = paced_cost(cases[-1][1], round(args.seconds / 1e-3), cases[-1][2])
    print(f"{'plant step held, back to back / after 1 ms idle':<42} {back * 1e6:>9.1f} us"
          f" / {paced * 1e6:.1f} us ({paced / back:.2f}x)")
    for name, drum in [('MuJoCo RTF, drum + cable spring (3 N)', True),
                       ('MuJoCo RTF, tension source (3 N)', False)]:
        result = mujoco_real_time_factor(design, args.seconds, drum, 3.0)
        if result is None:
            print(f'{name:<42} {"skipped":>12} (mujoco not installed)')
            continue
        rtf, rtf_cpu, step_ms = result
        print(f'{name:<42} {rtf:>11.1f}x   (per CPU second {rtf_cpu:.1f}x, '
              f'discrete, {step_ms:g} ms step)')


if __name__ == '__main__':
    main()
