"""
The paper's figures from a run (matplotlib, Agg backend, PNG files).

Pure module (matplotlib + numpy). Figure numbers follow the paper: Fig. 5 trajectories with the
target, Fig. 6 speeds, Fig. 7 radius and angular speed of each encircling UAV, Fig. 8 MPC cost,
Figs. 12-13 separations in x and y; plus the executed tactic, the wish and the controller mode
over time.
"""

import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
import numpy as np  # noqa: E402

from uav_tactics_tools.criteria import polar  # noqa: E402
from uav_tactics_tools.rundata import RunData  # noqa: E402

__all__ = ['write_figures']

MODE_NAMES = ('hover', 'formation', 'blending', 'encirclement', 'failsafe')


def _thin(n: int, most: int = 4000) -> slice:
    return slice(None, None, max(1, n // most))


def _mark_switch(ax: plt.Axes, run: RunData) -> None:
    for u in run.odom:
        ts = run.switch_time(u)
        if ts is not None:
            ax.axvline(ts, color='0.6', linestyle=':', linewidth=1.0)
            ax.annotate(f'$t_s$ UAV{u}', (ts, 1.0), xycoords=('data', 'axes fraction'),
                        xytext=(2, -10), textcoords='offset points', fontsize=7, color='0.4')


def _fig_trajectories(run: RunData, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for u, s in run.odom.items():
        k = _thin(len(s['t']))
        line, = ax.plot(s['x'][k], s['y'][k], label=f'UAV{u}', linewidth=1.2)
        if len(s['t']):
            ax.plot(s['x'][0], s['y'][0], 'o', color=line.get_color(), markersize=4)
            ts = run.switch_time(u)
            if ts is not None:
                i = int(np.searchsorted(s['t'], ts))
                i = min(i, len(s['t']) - 1)
                ax.plot(s['x'][i], s['y'][i], 'x', color=line.get_color(), markersize=7)
    for j, s in run.targets.items():
        if len(s['t']):
            ax.plot(s['x'], s['y'], 'k--', linewidth=0.8)
            ax.plot(s['x'][-1], s['y'][-1], 'k*', markersize=8, label=f'target {j}', zorder=1)
    if not run.targets:
        for tgt in run.scenario.targets:
            ax.plot(*tgt.position_m, 'k*', markersize=12, label=f'target {tgt.target_id}')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    xs = np.concatenate([s['x'] for s in run.odom.values()] or [np.zeros(1)])
    ys = np.concatenate([s['y'] for s in run.odom.values()] or [np.zeros(1)])
    if np.ptp(xs) < 4.0 * max(np.ptp(ys), 1e-9):  # equal scales unless the path is long and thin
        ax.set_aspect('equal', adjustable='datalim')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    ax.set_title(f'Fig. 5: trajectories ({run.scenario.name}); o start, x switch')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_speeds(run: RunData, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for u, s in run.odom.items():
        k = _thin(len(s['t']))
        ax.plot(s['t'][k], np.hypot(s['vx'], s['vy'])[k], label=f'UAV{u}', linewidth=1.0)
    ax.axhspan(0.18, 0.22, color='g', alpha=0.08, label='0.2 $\\pm$ 0.02 m/s')
    _mark_switch(ax, run)
    ax.set_xlabel('t [s]')
    ax.set_ylabel('speed [m/s]')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    ax.set_title('Fig. 6: ground speed of every UAV')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _encirclers(run: RunData) -> list[int]:
    return [u for u in run.odom if run.switch_time(u) is not None]


def _fig_encirclement(run: RunData, path: Path) -> None:
    fig, (ax_r, ax_w) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    enc = _encirclers(run)
    for u in enc:
        ts = run.switch_time(u) or 0.0
        p = polar(run, u, 1) if run.targets or run.scenario.targets else None
        if p is None:
            continue
        m = p['t'] >= ts
        ax_r.plot(p['t'][m], p['r'][m], label=f'UAV{u}')
        ax_w.plot(p['t'][m], p['phidot'][m], label=f'UAV{u}')
    ax_r.axhspan(0.95, 1.05, color='g', alpha=0.1, label='1 $\\pm$ 0.05 m')
    ax_w.axhspan(0.14, 0.16, color='g', alpha=0.1, label='0.15 $\\pm$ 0.01 rad/s')
    ax_r.set_ylabel('radius r [m]')
    ax_w.set_ylabel('angular speed [rad/s]')
    ax_w.set_xlabel('t [s]')
    for ax in (ax_r, ax_w):
        ax.grid(True, alpha=0.3)
        ax.legend(loc='best', fontsize=8)
    if not enc:
        ax_r.text(0.5, 0.5, 'no UAV executed ENCIRCLEMENT', transform=ax_r.transAxes,
                  ha='center')
    ax_r.set_title('Fig. 7: radius and angular speed about the target (from t_s)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_cost(run: RunData, path: Path) -> None:
    fig, (ax, ax_log) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for u, s in run.states.items():
        m = np.isfinite(s['cost'])
        ax.plot(s['t'][m], s['cost'][m], label=f'UAV{u}', linewidth=1.0)
        pos = m & (s['cost'] > 0)
        ax_log.semilogy(s['t'][pos], s['cost'][pos], label=f'UAV{u}', linewidth=1.0)
    for a in (ax, ax_log):
        _mark_switch(a, run)
        a.grid(True, alpha=0.3)
        a.legend(loc='best', fontsize=8)
    ax.set_ylabel('MPC cost J')
    ax_log.set_ylabel('J (log)')
    ax_log.set_xlabel('t [s]')
    ax.set_title('Fig. 8: MPC cost (the full objective) of every UAV')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_separation(run: RunData, path: Path, axis: str, number: int) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ids = sorted(run.odom)
    pairs = list(zip(ids[:-1], ids[1:]))
    for c in run.scenario.criteria:  # the formation criterion's pairs (the lab's star)
        if c.param('pairs'):
            pairs = [(int(a), int(b)) for a, b in c.param('pairs')]
            break
    for i, j in pairs:
        if i not in run.odom or j not in run.odom:
            continue
        si, sj = run.odom[i], run.odom[j]
        if not len(si['t']) or not len(sj['t']):
            continue
        d = np.interp(si['t'], sj['t'], sj[axis]) - si[axis]
        k = _thin(len(d))
        ax.plot(si['t'][k], d[k], label=f'{axis}$_{{{j}}}$ - {axis}$_{{{i}}}$')
        want = run.scenario.uav(j).slot_m[0 if axis == 'x' else 1] - \
            run.scenario.uav(i).slot_m[0 if axis == 'x' else 1]
        ax.axhline(want, color='0.5', linestyle='--', linewidth=0.8)
    _mark_switch(ax, run)
    ax.set_xlabel('t [s]')
    ax.set_ylabel(f'separation in {axis} [m]')
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize=8)
    ax.set_title(f'Fig. {number}: separations in {axis} (dashed: slot offsets)')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_tactics(run: RunData, path: Path) -> None:
    ids = sorted(set(run.tactics) | set(run.states)) or [1]
    fig, axes = plt.subplots(len(ids), 1, figsize=(8, 1.4 + 1.3 * len(ids)), sharex=True,
                             squeeze=False)
    for ax, u in zip(axes[:, 0], ids):
        tac = run.tactics.get(u)
        if tac is not None and len(tac['t']):
            ax.step(tac['t'], tac['tactic'], where='post', label='tactic (1 = encircle)')
            ax.step(tac['t'], tac['wish'] * 0.9 + 0.05, where='post', linestyle='--',
                    label='wish')
            fz = tac['fuzzy']
            ax.plot(tac['t'], np.where(np.isfinite(fz), fz, np.nan), linewidth=0.8,
                    label='fuzzy output')
        st = run.states.get(u)
        if st is not None and len(st['t']):
            ax.step(st['t'], st['mode'] / 4.0, where='post', color='k', linewidth=0.8,
                    label='mode / 4')
        ax.set_ylim(-0.1, 1.15)
        ax.set_ylabel(f'UAV{u}')
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc='upper left', fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel('t [s]')
    axes[0, 0].set_title('Executed tactic, wish, fuzzy output, controller mode / 4\n'
                         f'(modes: {", ".join(f"{k} {n}" for k, n in enumerate(MODE_NAMES))})',
                         fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(run: RunData, folder: Path) -> list[Path]:
    """Write every figure into ``folder``; return their paths in report order."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [
        ('fig05_trajectories.png', _fig_trajectories),
        ('fig06_speeds.png', _fig_speeds),
        ('fig07_encirclement.png', _fig_encirclement),
        ('fig08_cost.png', _fig_cost),
        ('fig12_separation_x.png', lambda r, p: _fig_separation(r, p, 'x', 12)),
        ('fig13_separation_y.png', lambda r, p: _fig_separation(r, p, 'y', 13)),
        ('tactics.png', _fig_tactics),
    ]
    out = []
    for name, fn in jobs:
        path = folder / name
        fn(run, path)
        out.append(path)
    return out


def finite_or_nan(value: float) -> float:
    """Return ``value`` if finite, else NaN."""
    return value if math.isfinite(value) else math.nan
