#!/usr/bin/env python3
"""
Benchmark the fuzzy Q-learning trainer: missions per second and the time of 1000 missions.

Runs ``train`` (the core of ``train_fql``) on the default training scenario for a few missions,
with the default worker count and with one worker, and reports missions/s and the extrapolated
time of the paper's 1000 missions (target <= 5 min). It also reports the wall time recorded in
the committed rule base (the real 1000-mission run) and the load average, because the machine's
2 cores are shared: a loaded machine slows every number here. Writes bench/results/train.json.

Usage: ``.venv/bin/python bench/train.py [--missions 16] [--out bench/results/train.json]``
"""

import argparse
import datetime
import json
import os
from pathlib import Path
import platform
import subprocess
import sys
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / 'src' / 'uav_tactics_control'),
                str(ROOT / 'src' / 'uav_tactics_decision')]

from uav_tactics_decision.rulebase import LearningFactors, load_rulebase  # noqa: E402
from uav_tactics_decision.train_env import train, TrainingConfig  # noqa: E402
from uav_tactics_decision.train_fql import DEFAULT_ALPHA_END, DEFAULT_GAMMA_Q  # noqa: E402

TARGET_S = 300.0


def measure(missions: int, workers: int, inner_rate_hz: float, seed: int) -> dict:
    config = TrainingConfig(inner_rate_hz=inner_rate_hz)
    factors = LearningFactors(alpha_q=0.1, alpha_q_end=DEFAULT_ALPHA_END, gamma_q=DEFAULT_GAMMA_Q)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    result = train(config, factors, missions, seed, batch_size=4, workers=workers)
    wall = time.perf_counter() - t0
    rate = missions / wall
    return {'missions': missions, 'workers': workers, 'inner_rate_hz': inner_rate_hz,
            'wall_s': wall, 'missions_per_s': rate, 'extrapolated_1000_s': 1000.0 / rate,
            'transitions': result.transitions,
            'loadavg_1min_before': load0[0], 'loadavg_1min_after': os.getloadavg()[0]}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--missions', type=int, default=16)
    parser.add_argument('--seed', type=int, default=7)
    parser.add_argument('--flight-rate', action='store_true',
                        help='also measure with the flight inner-loop rate (50 Hz)')
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'train.json'))
    args = parser.parse_args(argv)
    workers = min(2, os.cpu_count() or 1)
    runs = [measure(args.missions, workers, TrainingConfig.inner_rate_hz, args.seed),
            measure(max(args.missions // 2, 1), 1, TrainingConfig.inner_rate_hz, args.seed)]
    if args.flight_rate:
        runs.append(measure(args.missions, workers, 50.0, args.seed))
    committed = None
    rb_path = ROOT / 'config' / 'rulebase.yaml'
    if rb_path.exists():
        summary = load_rulebase(rb_path).training_summary
        committed = {k: summary.get(k) for k in ('missions', 'wall_s', 'missions_per_s')}
    best = runs[0]
    try:
        commit = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = 'unknown'
    result = {
        'benchmark': 'train_fql missions per second (default scenario: 3 UAVs, 120 s missions)',
        'created': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ'),
        'git_commit': commit,
        'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                    'platform': platform.platform()},
        'runs': runs,
        'committed_rulebase_training': committed,
        'target_1000_missions_s': TARGET_S,
        'target_met': best['extrapolated_1000_s'] <= TARGET_S,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n')
    for r in runs:
        print(f"workers {r['workers']}, inner {r['inner_rate_hz']:.0f} Hz: "
              f"{r['missions_per_s']:.2f} missions/s -> 1000 missions in "
              f"{r['extrapolated_1000_s']:.0f} s (load {r['loadavg_1min_before']:.1f}"
              f"->{r['loadavg_1min_after']:.1f})")
    if committed:
        print(f'committed rule base: {committed}')
    print(f'wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
