"""The paper's run plots (Figs. 13-16) from a recorded bag, with matplotlib (Agg).

With the simulator's joints in the bag (sim/joint_states), Figs. 14-16 draw its ground
truth beside the controller's motor-only estimate: the true tip = FK of the true joints;
its path position = the nearest point of the curl path (CurlPath.project); the true tip
velocity = the time derivative of that path position (header stamps, 10 ms differences),
the true error =
the true path position less the reference's. Intervals where the controller flagged its
estimate as a free-space pose while holding an object (grasp/estimate_valid false) are
shaded.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from logspiral_ros.model.design import Design
from logspiral_ros.model.kinematics import batch_tip, segment_outlines
from logspiral_ros.tools.bag import read_messages
from logspiral_ros.model.files import write_atomic

# topic suffix -> series name; the suite's topics under any namespace
_SCALARS = {'grasp/error': 'error', 'grasp/tip_velocity': 'tip_velocity',
            'grasp/sliding': 'sliding', 'grasp/tension': 'tension'}
_POINTS = {'grasp/tip': 'tip', 'grasp/reference_tip': 'reference'}
_TRUTH = {'error': 'error_true', 'tip_velocity': 'tip_velocity_true'}


@dataclasses.dataclass
class Series:
    t: np.ndarray        # s, receive time (ROS clock) as recorded in the bag
    values: np.ndarray

    def since(self, t0: float) -> 'Series':
        return Series(self.t - t0, self.values)


def _suffix(topic: str, table: dict) -> str | None:
    return next((name for key, name in table.items() if topic.endswith('/' + key)
                 or topic == key), None)


def _samples(topic: str, msg) -> list[tuple[str, object]]:
    """The (series name, value) pairs one recorded message contributes."""
    if (name := _suffix(topic, _SCALARS)) is not None:
        return [(name, msg.data)]
    if (name := _suffix(topic, _POINTS)) is not None:
        return [(name, (msg.point.x, msg.point.y))]
    if topic.endswith('sim/grasp'):
        report = json.loads(msg.data)
        return [('object', (*report['center_m'], report['diameter_m'])),
                ('held', report['held'])]
    if topic.endswith('grasp/estimate_valid'):
        return [('estimate_valid', msg.data)]
    if topic.endswith('sim/joint_states'):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        return [('q_true', tuple(msg.position)), ('q_true_stamp', stamp)]
    if topic.endswith('/joint_states') and not topic.endswith('motor/joint_states'):
        return [('q', tuple(msg.position))]
    return []


def series_from_bag(bag: str | Path) -> dict[str, Series]:
    """Time series of the controller's telemetry, the estimated and (simulation) true
    joints, and the simulated object (x, y, diameter in m; held) from sim/grasp, by name."""
    raw: dict[str, tuple[list, list]] = {}
    for message in read_messages(bag):
        for name, value in _samples(message.topic, message.msg):
            times, values = raw.setdefault(name, ([], []))
            times.append(message.t_ns * 1e-9)
            values.append(value)
    return {name: Series(np.array(t), np.array(v)) for name, (t, v) in raw.items()}


def _save(fig, path: Path) -> Path:
    return write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches='tight'))


def plot_configurations(design: Design, q: Series, path: Path, title: str,
                        obstacle: Series | None = None, snapshots: int = 6) -> Path:
    """Fig. 13: the gripper's outline at evenly spaced times of the run, with the object
    where it was at that time."""
    import matplotlib.pyplot as plt
    picks = np.linspace(0, len(q.t) - 1, snapshots).astype(int)
    fig, axes = plt.subplots(1, snapshots, figsize=(3.0 * snapshots, 3.4), squeeze=False)
    for ax, k in zip(axes[0], picks):
        for poly in segment_outlines(design, q.values[k]):
            ax.fill(poly[:, 0] * 1e3, poly[:, 1] * 1e3, facecolor='tab:blue', alpha=0.5,
                    edgecolor='navy', lw=0.5)
        if obstacle is not None and len(obstacle.t):
            x, y, d = obstacle.values[np.argmin(np.abs(obstacle.t - q.t[k]))]
            ax.add_patch(plt.Circle((x * 1e3, y * 1e3), d * 5e2, color='tab:red', alpha=0.5))
        ax.set(aspect='equal', title=f't = {q.t[k]:.2f} s', xlabel='x (mm)')
        ax.set_xlim(-60, 260)
        ax.set_ylim(-40, 180)
    axes[0][0].set_ylabel('y (mm)')
    fig.suptitle(title)
    return _save(fig, path)


def ground_truth(design: Design, series: dict[str, Series]) -> dict[str, Series]:
    """'tip_true', 'error_true' and 'tip_velocity_true' from the simulator's joints (see
    the module docstring); {} without them."""
    q = series.get('q_true')
    if q is None or len(q.t) < 3:
        return {}
    from logspiral_ros.control.curl_path import CurlPath
    path = CurlPath(design)
    tips = batch_tip(design, q.values)
    p = path.project(tips)
    stamps = series['q_true_stamp'].values
    clock = stamps if np.all(np.diff(stamps) > 0.0) else q.t
    # differenced on a 10 ms grid: stamps a fraction of a ms apart would amplify jitter
    grid = np.arange(clock[0], clock[-1], 0.01)
    velocity = np.interp(clock, grid, np.gradient(np.interp(grid, clock, p), grid)) \
        if grid.size >= 3 else np.zeros_like(p)
    out = {'tip_true': Series(q.t, tips), 'tip_velocity_true': Series(q.t, velocity)}
    ref = series.get('reference')
    if ref is not None and len(ref.t) >= 2:
        p_ref = np.interp(q.t, ref.t, path.project(ref.values))
        out['error_true'] = Series(q.t, p - p_ref)
    return out


def _shade_contact(ax, series: dict[str, Series]) -> None:
    valid = series.get('estimate_valid')
    if valid is None or not len(valid.t):
        return
    flagged = ~valid.values.astype(bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[False], flagged, [False]]).astype(int)))
    for k, (start, stop) in enumerate(zip(edges[::2], edges[1::2])):
        ax.axvspan(valid.t[start], valid.t[stop - 1], color='tab:orange', alpha=0.15,
                   label='holding: free-space estimate' if k == 0 else None)


def plot_tracking(series: dict[str, Series], out_dir: Path) -> list[Path]:
    """Figs. 14-16: tip position vs reference, position error, tip velocity; plus the
    sliding variable and the commanded tension."""
    import matplotlib.pyplot as plt
    paths = []
    if 'tip' in series and 'reference' in series:
        fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
        for k, label in enumerate(('x', 'y')):
            axes[k].plot(series['reference'].t, series['reference'].values[:, k] * 1e3,
                         '--', label='reference')
            axes[k].plot(series['tip'].t, series['tip'].values[:, k] * 1e3,
                         label='estimate (motor only)')
            if 'tip_true' in series:
                axes[k].plot(series['tip_true'].t, series['tip_true'].values[:, k] * 1e3,
                             ':', label='true (simulator)')
            _shade_contact(axes[k], series)
            axes[k].set_ylabel(f'tip {label} (mm)')
            axes[k].grid(alpha=0.3)
        axes[0].legend()
        axes[1].set_xlabel('time (s)')
        fig.suptitle('Tip position vs reference')
        paths.append(_save(fig, out_dir / 'tip_position.png'))
    for name, label, scale, file in [
            ('error', 'tip position error (mm)', 1e3, 'position_error.png'),
            ('tip_velocity', 'tip velocity (mm/s)', 1e3, 'tip_velocity.png'),
            ('sliding', 'sliding variable s (m/s)', 1.0, 'sliding_variable.png'),
            ('tension', 'commanded cable tension (N)', 1.0, 'tension.png')]:
        if name not in series:
            continue
        fig, ax = plt.subplots(figsize=(8, 3))
        truth = series.get(_TRUTH.get(name, ''))
        ax.plot(series[name].t, series[name].values * scale,
                label='estimate (motor only)' if truth is not None else None)
        if truth is not None:
            ax.plot(truth.t, truth.values * scale, ':', label='true (simulator)')
        _shade_contact(ax, series)
        ax.set(xlabel='time (s)', ylabel=label)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        paths.append(_save(fig, out_dir / file))
    return paths


def plot_bag(design: Design, bag: str | Path, out_dir: str | Path) -> list[Path]:
    """Every plot the bag has data for, written into out_dir. The configurations are the
    simulator's true joints when the bag has them, else the kinematics node's estimate;
    a simulated object (sim/grasp) is drawn where it was."""
    import matplotlib
    matplotlib.use('Agg')
    series = series_from_bag(bag)
    if not series:
        raise ValueError(f'bag {bag}: no grasp/* or joint_states messages to plot')
    out_dir = Path(out_dir)   # made only once the bag has something to plot
    out_dir.mkdir(parents=True, exist_ok=True)
    start = min(s.t[0] for s in series.values() if len(s.t))
    series = {name: s.since(start) for name, s in series.items()}
    series.update(ground_truth(design, series))
    paths = plot_tracking(series, out_dir)
    for name, title in (('q_true', 'Gripper configurations over time (simulator)'),
                        ('q', 'Gripper configurations over time (estimated joints)')):
        if name in series and len(series[name].t):
            paths.append(plot_configurations(design, series[name], out_dir /
                                             'configurations.png', title,
                                             series.get('object')))
            break
    return paths
