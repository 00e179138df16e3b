"""Identification on a simulated printed gripper with a known truth, and what it buys the
motor-only tip estimate on a held-out run (README, "Calibrating to a printed gripper"):
the quasi-static JointEstimator and the dynamic one (sim.estimator), each with the nominal
and the identified parameters; and the CPU each costs per simulated second of samples.

    .venv/bin/python bench/bench_identify.py [--json]
"""
import argparse
import json
import time

from logspiral_ros.control.curl_path import JointEstimator
from logspiral_ros.control.excitation import Excitation, ExcitationConfig
from logspiral_ros.model.design import derive, load_params
from logspiral_ros.sim.estimator import DynamicEstimator
from logspiral_ros.sim.excite import HeldOutCurl, run_excitation, tip_errors
from logspiral_ros.sim.identify import identify
from logspiral_ros.sim.plant import PlantOptions

TRUTHS = {   # (E ratio, damping ratio, k_c ratio, mu, tau_c N m)
    'A': (1.3, 0.25, 0.6, 0.1, 0.02),
    'B': (0.7, 0.08, 1.8, 0.25, 0.01),
    'C': (1.1, 0.12, 0.8, 0.05, 0.005),
}


def cpu_per_second(run, estimator, rate: float) -> float:
    """CPU seconds per second of the record, estimating at ``rate`` (Hz, a divisor of the
    record's 1 kHz): the dynamic estimator still integrates every 1 ms in between."""
    every = round(1.0 / (rate * float(run.time[1] - run.time[0])))
    start = time.process_time()
    for k in range(0, run.time.size, every):
        if isinstance(estimator, DynamicEstimator):
            estimator.update(float(run.time[k]), float(run.angle[k]), float(run.velocity[k]),
                             float(run.effort[k]))
        else:
            estimator.estimate(float(run.angle[k]), float(run.velocity[k]))
    return (time.process_time() - start) / float(run.time[-1] - run.time[0])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--json', action='store_true')
    parser.add_argument('--truth', choices=sorted(TRUTHS), nargs='+', default=sorted(TRUTHS))
    args = parser.parse_args()
    nominal, options = load_params(), {}
    rows = {}
    for name in args.truth:
        youngs, zeta, stiffness, mu, coulomb = TRUTHS[name]
        truth = nominal.replace(youngs_modulus=youngs * nominal.youngs_modulus,
                                damping_ratio=zeta, cable_friction=mu,
                                cable_stiffness=stiffness * nominal.cable_stiffness)
        truth_options = {'motor_coulomb': coulomb}
        design = derive(truth)
        ex = Excitation(ExcitationConfig(), nominal.pulley_radius)
        record = run_excitation(design, ex, truth_options)
        start = time.process_time()
        est = identify(record, ex, nominal, PlantOptions(**options), use_joints=False)
        seconds = time.process_time() - start
        v = est.values
        identified = derive(nominal.replace(youngs_modulus=v['youngs_modulus'],
                                            damping_ratio=v['damping_ratio'],
                                            cable_friction=v['cable_friction'],
                                            cable_stiffness=v['cable_stiffness']))
        held = HeldOutCurl(nominal.pulley_radius)
        run = run_excitation(design, held, truth_options)
        before = tip_errors(run, held, design, JointEstimator(derive(nominal)))
        after = tip_errors(run, held, design, JointEstimator(identified))
        damped = tip_errors(run, held, design, JointEstimator(identified), damped=True)
        dyn_before = tip_errors(run, held, design, DynamicEstimator(derive(nominal)))
        shaft = {'motor_coulomb': v['motor_coulomb']}
        dyn_after = tip_errors(run, held, design, DynamicEstimator(identified, shaft))
        cpu = {rate: (cpu_per_second(run, DynamicEstimator(identified, shaft), rate),
                      cpu_per_second(run, JointEstimator(identified), rate))
               for rate in (1000, 50)}
        rows[name] = {'truth': TRUTHS[name], 'identified': est.yaml_values(),
                      'uncertainty': est.yaml_uncertainty(), 'cpu_s': seconds,
                      'tip_error_nominal': before, 'tip_error_identified': after,
                      'tip_error_identified_damped': damped,
                      'tip_error_dynamic_nominal': dyn_before,
                      'tip_error_dynamic_identified': dyn_after,
                      'cpu_s_per_s': {f'{r}_hz': {'dynamic': c[0], 'quasi_static': c[1]}
                                      for r, c in cpu.items()}}
        if not args.json:
            print(f'truth {name}: E x{youngs}, zeta {zeta}, k_c x{stiffness}, mu {mu}, '
                  f'tau_c {coulomb} N m; identify {seconds:.1f} s CPU')
            for key, value in est.yaml_values().items():
                print(f'  {key:36s} {value:11.5g} +- {est.yaml_uncertainty()[key]:.3g}')
            for phase in before:
                b, a, d = before[phase], after[phase], damped[phase]
                print(f'  tip error {phase:20s} nominal max {b["max_m"] * 1e3:6.2f} rms '
                      f'{b["rms_m"] * 1e3:6.2f} mm | identified max {a["max_m"] * 1e3:6.2f} '
                      f'rms {a["rms_m"] * 1e3:6.2f} | damped max {d["max_m"] * 1e3:6.2f} '
                      f'rms {d["rms_m"] * 1e3:6.2f}')
                b, a = dyn_before[phase], dyn_after[phase]
                print(f'  {"":30s} dynamic: nominal max {b["max_m"] * 1e3:6.2f} rms '
                      f'{b["rms_m"] * 1e3:6.2f} mm | identified max {a["max_m"] * 1e3:6.2f} '
                      f'rms {a["rms_m"] * 1e3:6.2f} ({b["rms_m"] / a["rms_m"]:.1f}x rms)')
            for rate, (d, q) in cpu.items():
                print(f'  CPU s per s of samples, estimated at {rate} Hz: dynamic {d:.3f} '
                      f'(1 ms steps), quasi-static {q:.3f} (ratio {d / q:.2f})')
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == '__main__':
    main()
