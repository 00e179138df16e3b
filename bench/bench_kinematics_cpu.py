"""CPU of the kinematics node's motor-only estimate, dynamic vs quasi-static, side by side
(README, kinematics): the sim driver (1 kHz motor/joint_states) and one kinematics process
per estimator, one after the other, each measured over the same window from /proc.

    .venv/bin/python bench/bench_kinematics_cpu.py [--seconds 10]
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from ros_helpers import ROOT, sim_driver_file, start_node, stop_nodes  # noqa: E402


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def measure(estimator: str, seconds: float, folder: Path) -> tuple[float, float]:
    """(kinematics, driver) CPU in cores over the window, after a 5 s start."""
    procs = [start_node('driver', ROOT / 'config/driver_sim.yaml', sim_driver_file(folder)),
             start_node('kinematics', ROOT / 'config/kinematics.yaml',
                        args=('-p', f'estimator:={estimator}'))]
    try:
        time.sleep(5.0)          # start-up: imports, the plant, the first samples
        start = [cpu_seconds(p.pid) for p in procs]
        wall = time.monotonic()
        time.sleep(seconds)
        used = [cpu_seconds(p.pid) - s for p, s in zip(procs, start)]
        wall = time.monotonic() - wall
    finally:
        stop_nodes(procs)
    return used[1] / wall, used[0] / wall


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--seconds', type=float, default=10.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for estimator in ('quasi_static', 'dynamic'):
            node, driver = measure(estimator, args.seconds, Path(folder))
            print(f'estimator {estimator:12s}: kinematics {node * 100:5.1f} % of a core '
                  f'(driver sim beside it {driver * 100:5.1f} %)')


if __name__ == '__main__':
    main()
