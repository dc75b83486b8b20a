"""
train_fql: offline fuzzy Q-learning of the rule base (SPEC §6.3, §9), written as a YAML file.

Runs the training missions of :mod:`uav_tactics_decision.train_env` (real controllers in the
loop), shows a progress bar (missions/s and the running mean return), and writes the versioned
rule base (consequents, Q-table, learning factors, reward mode, seed, training scenario, git
commit) and a learning-curve PNG. ``ros2 run uav_tactics_decision train_fql --missions 1000``;
ROS arguments are stripped when rclpy is available (it is not needed).
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys

import numpy as np

from uav_tactics_decision.fql import RewardConfig
from uav_tactics_decision.rulebase import LearningFactors, REWARD_MODES, RuleBase, save_rulebase
from uav_tactics_decision.train_env import train, TrainingConfig, TrainingResult

DEFAULT_GAMMA_Q = 0.98  # SPEC §9: tuned from 0.9 so that a wish pays off over the approach
# Decaying alpha_q (0.1 -> 0.02) reduces the noise of the final table: near the gate "formation"
# only defers the switch, so q(l, 0) ~ r + gamma q(l, 1) and the margin is about one step's reward.
DEFAULT_ALPHA_END = 0.02
RUNNING_WINDOW = 50


def _strip_ros_args(argv: list[str]) -> list[str]:
    try:
        from rclpy.utilities import remove_ros_args
    except ImportError:
        return argv
    return list(remove_ros_args(args=argv))


def git_commit(cwd: str | Path | None = None) -> str:
    """Return ``git rev-parse HEAD`` of the working directory, or 'unknown'."""
    try:
        out = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=cwd, capture_output=True,
                             text=True, check=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return out.stdout.strip() or 'unknown'


def _source_commit() -> str:
    """Return the commit of the trainer's source tree, else of the working directory."""
    commit = git_commit(Path(__file__).resolve().parent)
    return commit if commit != 'unknown' else git_commit()


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of train_fql."""
    p = argparse.ArgumentParser(
        prog='train_fql',
        description='Train the fuzzy rule base by fuzzy Q-learning and write it as YAML.')
    p.add_argument('--missions', type=int, default=1000, help='training missions (epochs)')
    p.add_argument('--uavs', type=int, default=3, help='UAVs per mission')
    p.add_argument('--seed', type=int, default=1, help='master seed')
    p.add_argument('--reward-mode', choices=REWARD_MODES, default='importance_weighted')
    p.add_argument('--alpha', type=float, default=0.1, help='initial learning rate alpha_q')
    p.add_argument('--alpha-end', type=float, default=DEFAULT_ALPHA_END,
                   help='final learning rate (linear decay over the missions)')
    p.add_argument('--gamma', type=float, default=DEFAULT_GAMMA_Q,
                   help='discount gamma_q per decision period')
    p.add_argument('--eps-start', type=float, default=0.2, help='initial exploration eps_exp')
    p.add_argument('--eps-end', type=float, default=0.02, help='final exploration eps_exp')
    p.add_argument('--decision-period-s', type=float, default=0.5, help='decision period [s]')
    p.add_argument('--mission-s', type=float, default=120.0, help='mission length [s]')
    p.add_argument('--capacity', type=int, default=0,
                   help='encirclement capacity of the target (0: random 1..uavs per mission)')
    p.add_argument('--inner-rate-hz', type=float, default=TrainingConfig.inner_rate_hz,
                   help='controllers inner-loop rate in training [Hz] (flight: 50)')
    p.add_argument('--batch-size', type=int, default=4,
                   help='missions simulated with one frozen Q-table snapshot')
    p.add_argument('--workers', type=int, default=min(2, os.cpu_count() or 1),
                   help='processes simulating a batch')
    p.add_argument('--out', default='config/rulebase.yaml', help='rule base YAML to write')
    p.add_argument('--curve', default='config/rulebase_learning_curve.png',
                   help="learning-curve PNG to write ('' to skip)")
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    return p


def summarize(result: TrainingResult) -> dict[str, float | int]:
    """Return the training summary stored in the rule base file."""
    r = result.returns
    n = r.size
    head = min(100, n)
    return {
        'missions': int(n),
        'transitions': int(result.transitions),
        'mean_return_first_100': float(r[:head].mean()),
        'mean_return_last_100': float(r[-head:].mean()),
        'mean_return_all': float(r.mean()),
        'mean_encirclers_last_100': float(result.encirclers[-head:].mean()),
        'mean_damaged_last_100': float(result.damaged[-head:].mean()),
        'wall_s': float(result.wall_s),
        'missions_per_s': float(n / result.wall_s) if result.wall_s > 0 else 0.0,
    }


def plot_curve(result: TrainingResult, path: str | Path, title: str) -> None:
    """Write the learning curve: per-mission return, running mean, first/last 100 means."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    r = result.returns
    x = np.arange(1, r.size + 1)
    w = min(RUNNING_WINDOW, r.size)
    running = np.convolve(r, np.ones(w) / w, mode='valid')
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    ax.plot(x, r, '.', ms=2.5, color='0.65', label='mission return')
    ax.plot(x[w - 1:], running, color='C0', lw=2, label=f'running mean ({w} missions)')
    head = min(100, r.size)
    ax.hlines(r[:head].mean(), 1, head, colors='C3', lw=2, label='mean of first 100')
    ax.hlines(r[-head:].mean(), r.size - head + 1, r.size, colors='C2', lw=2,
              label='mean of last 100')
    ax.set_xlabel('mission')
    ax.set_ylabel('return per UAV (sum of rewards)')
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(args: list[str] | None = None) -> int:
    """Run the trainer; return the process exit status."""
    argv = list(sys.argv[1:] if args is None else args)
    ns = build_parser().parse_args(_strip_ros_args(argv))
    try:
        factors = LearningFactors(alpha_q=ns.alpha, alpha_q_end=ns.alpha_end, gamma_q=ns.gamma,
                                  eps_exp_start=ns.eps_start,
                                  eps_exp_end=ns.eps_end, decision_period_s=ns.decision_period_s)
        config = TrainingConfig(n_uavs=ns.uavs, mission_s=ns.mission_s,
                                decision_period_s=ns.decision_period_s,
                                inner_rate_hz=ns.inner_rate_hz, capacity=ns.capacity,
                                reward=RewardConfig(reward_mode=ns.reward_mode))
        if ns.missions < 1 or ns.batch_size < 1 or ns.workers < 1:
            raise ValueError('--missions, --batch-size and --workers must be >= 1')
    except ValueError as exc:
        print(f'train_fql: {exc}', file=sys.stderr)
        return 2

    bar = None
    running: list[float] = []
    if not ns.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=ns.missions, unit='mission', dynamic_ncols=True, desc='train_fql')

    def progress(m: int, res: object) -> None:
        running.append(res.mission_return)  # type: ignore[attr-defined]
        if bar is not None:
            window = running[-RUNNING_WINDOW:]
            bar.set_postfix(mean_return=f'{sum(window) / len(window):.2f}', refresh=False)
            bar.update(1)

    try:
        result = train(config, factors, ns.missions, ns.seed, batch_size=ns.batch_size,
                       workers=ns.workers, progress=progress)
    finally:
        if bar is not None:
            bar.close()
    summary = summarize(result)
    scenario = config.as_dict()
    scenario['batch_size'] = ns.batch_size
    rulebase = RuleBase.from_q_table(
        result.q_table, learning_factors=factors, reward_mode=ns.reward_mode, seed=ns.seed,
        training_scenario=scenario, training_summary=summary,
        git_commit=_source_commit())
    out = Path(ns.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_rulebase(rulebase, out)
    if ns.curve:
        curve = Path(ns.curve)
        curve.parent.mkdir(parents=True, exist_ok=True)
        plot_curve(result, curve, f'FQL, {ns.missions} missions, {ns.uavs} UAVs, '
                   f'{ns.reward_mode}, gamma_q {ns.gamma}, alpha_q {ns.alpha} -> {ns.alpha_end}, '
                   f'seed {ns.seed}')
    print(f"train_fql: {summary['missions']} missions in {summary['wall_s']:.1f} s "
          f"({summary['missions_per_s']:.2f} missions/s); mean return first 100 "
          f"{summary['mean_return_first_100']:.3f}, last 100 "
          f"{summary['mean_return_last_100']:.3f};"
          f' {sum(rulebase.consequents)} of 45 rules encircle; wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
