#!/usr/bin/env python3
"""
Benchmark the 45-rule fuzzy decision controller against scikit-fuzzy and simpful (BENCH.md).

The same system in all three: SPEC §6.1 Ruspini trapezoids, product AND, 45 rules with the same
random consequents. Ours and simpful (Sugeno, crisp outputs 0 and 1) compute the centre-average
output s of (21); scikit-fuzzy's control API only defuzzifies by centroid, so its output sets
are two triangles symmetric about 0.5 (formation at 0, encirclement at 1) with sum accumulation,
and its decision is centroid >= 0.5. Firing strengths and decisions are compared, not crisp values.

Timing: interleaved rounds of single decisions (every method in every round), medians and p99 of
per-call times, per-round medians, and ratios from the same run; a batch of 10,000 states for
ours and for scikit-fuzzy's array API; simpful has no batch API, so its batch time is measured on
a slice and scaled per state (stated in the JSON). Writes bench/results/fuzzy.json.

Usage: ``.venv/bin/python bench/fuzzy.py [--rounds 7] [--out bench/results/fuzzy.json]``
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
import warnings

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'src' / 'uav_tactics_decision'))

from uav_tactics_decision.fuzzy import (  # noqa: E402
    DISTANCE_LABELS, FuzzyController, IMPORTANCE_LABELS, RULE_LABELS, THREAT_LABELS)

# SPEC §6.1 trapezoids as (a, b, c, d): 0 before a, 1 on [b, c], 0 after d (shoulders padded).
LEVEL_SETS = {'SS': (-1.0, -0.5, 0.25, 0.45), 'MM': (0.25, 0.45, 0.60, 0.80),
              'LL': (0.60, 0.80, 1.5, 2.0)}
DIST_SETS = {'SS': (-2.0, -1.0, 7.5, 12.5), 'MS': (7.5, 12.5, 12.5, 17.5),
             'MM': (12.5, 17.5, 17.5, 22.5), 'ML': (17.5, 22.5, 22.5, 27.5),
             'LL': (22.5, 27.5, 31.0, 32.0)}


def build_skfuzzy(consequents):
    import skfuzzy as fuzz
    import skfuzzy.control as ctrl
    lev_u = np.unique(np.concatenate([np.linspace(0.0, 1.0, 101), [0.25, 0.45, 0.6, 0.8]]))
    dist_u = np.unique(np.concatenate([np.linspace(0.0, 30.0, 301),
                                       [7.5, 12.5, 17.5, 22.5, 27.5]]))
    thr = ctrl.Antecedent(lev_u, 'threat')
    imp = ctrl.Antecedent(lev_u, 'importance')
    dist = ctrl.Antecedent(dist_u, 'distance')
    for lab in THREAT_LABELS:
        thr[lab] = fuzz.trapmf(lev_u, LEVEL_SETS[lab])
    for lab in IMPORTANCE_LABELS:
        imp[lab] = fuzz.trapmf(lev_u, LEVEL_SETS[lab])
    for lab in DISTANCE_LABELS:
        dist[lab] = fuzz.trapmf(dist_u, DIST_SETS[lab])
    out = ctrl.Consequent(np.linspace(-1.0, 2.0, 301), 'u')
    out['formation'] = fuzz.trimf(out.universe, [-1.0, 0.0, 1.0])
    out['encirclement'] = fuzz.trimf(out.universe, [0.0, 1.0, 2.0])
    out.accumulation_method = np.add  # sum of the rule firings per output term
    rules = []
    for (a, b, c), cons in zip(RULE_LABELS, consequents):
        term = out['encirclement'] if cons else out['formation']
        rules.append(ctrl.Rule(thr[a] & imp[b] & dist[c], term, and_func=np.multiply))
    system = ctrl.ControlSystem(rules)
    return system, rules


def build_simpful(consequents):
    import simpful as sf
    fs = sf.FuzzySystem(operators=['AND_PRODUCT'], show_banner=False, verbose=False)

    def var(sets, labels, lo, hi):
        return sf.LinguisticVariable(
            [sf.FuzzySet(function=sf.Trapezoidal_MF(*sets[lab]), term=lab) for lab in labels],
            universe_of_discourse=[lo, hi])
    fs.add_linguistic_variable('threat', var(LEVEL_SETS, THREAT_LABELS, 0.0, 1.0))
    fs.add_linguistic_variable('importance', var(LEVEL_SETS, IMPORTANCE_LABELS, 0.0, 1.0))
    fs.add_linguistic_variable('distance', var(DIST_SETS, DISTANCE_LABELS, 0.0, 30.0))
    fs.set_crisp_output_value('formation', 0.0)
    fs.set_crisp_output_value('encirclement', 1.0)
    fs.add_rules([
        f'IF (threat IS {a}) AND (importance IS {b}) AND (distance IS {c}) '
        f'THEN (u IS {"encirclement" if cons else "formation"})'
        for (a, b, c), cons in zip(RULE_LABELS, consequents)])
    return fs


def simpful_decide(fs, t, m, d):
    fs.set_variable('threat', t)
    fs.set_variable('importance', m)
    fs.set_variable('distance', d)
    return fs.Sugeno_inference(['u'])['u']


def skfuzzy_decide(sim, t, m, d):
    sim.input['threat'] = t
    sim.input['importance'] = m
    sim.input['distance'] = d
    sim.compute()
    return sim.output['u']


def stats_us(samples_ns):
    a = np.asarray(samples_ns, dtype=np.float64) / 1e3
    return {'median_us': float(np.median(a)), 'p99_us': float(np.percentile(a, 99)),
            'mean_us': float(a.mean()), 'n': int(a.size)}


def git_commit():
    try:
        return subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--rounds', type=int, default=7)
    parser.add_argument('--ours-per-round', type=int, default=3000)
    parser.add_argument('--simpful-per-round', type=int, default=150)
    parser.add_argument('--skfuzzy-per-round', type=int, default=25)
    parser.add_argument('--batch', type=int, default=10000)
    parser.add_argument('--seed', type=int, default=2017)
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'fuzzy.json'))
    args = parser.parse_args(argv)
    warnings.filterwarnings('ignore')
    import skfuzzy
    import skfuzzy.control as ctrl
    import simpful

    rng = np.random.default_rng(args.seed)
    consequents = rng.integers(0, 2, 45)
    ours = FuzzyController(consequents)
    system, sk_rules = build_skfuzzy(consequents)
    fs = build_simpful(consequents)
    n = args.batch
    t = rng.random(n)
    m = rng.random(n)
    d = rng.uniform(0.0, 30.0, n)
    tl, ml, dl = t.tolist(), m.tolist(), d.tolist()

    # ---- agreement: firing strengths and decisions on the same states ----
    ev = ours.evaluate(t, m, d)
    n_sf = 2000
    sf_fire = np.array(fs.get_firing_strengths(
        {'threat': tl[:n_sf], 'importance': ml[:n_sf], 'distance': dl[:n_sf]}))
    sf_fire /= sf_fire.sum(axis=1, keepdims=True)
    sf_out = np.array([simpful_decide(fs, tl[i], ml[i], dl[i]) for i in range(n_sf)])
    n_sk = 300
    sim_check = ctrl.ControlSystemSimulation(system, cache=True)
    sk_fire = np.empty((n_sk, 45))
    sk_dec = np.empty(n_sk, dtype=bool)
    for i in range(n_sk):
        sk_dec[i] = skfuzzy_decide(sim_check, tl[i], ml[i], dl[i]) >= 0.5
        sk_fire[i] = [r.aggregate_firing[sim_check] for r in sk_rules]
    sk_fire /= sk_fire.sum(axis=1, keepdims=True)
    s_ours = np.asarray(ev.output)
    clear = np.abs(s_ours - 0.5) > 1e-9  # exact ties at s = 0.5 excluded from decision checks
    agreement = {
        'simpful': {
            'states': n_sf,
            'max_abs_firing_diff': float(np.abs(sf_fire - ev.firing[:n_sf]).max()),
            'max_abs_output_diff': float(np.abs(sf_out - s_ours[:n_sf]).max()),
            'decision_agreement': float(np.mean((sf_out >= 0.5)[clear[:n_sf]]
                                                == ev.wish[:n_sf][clear[:n_sf]])),
        },
        'skfuzzy': {
            'states': n_sk,
            'max_abs_firing_diff': float(np.abs(sk_fire - ev.firing[:n_sk]).max()),
            'decision_agreement': float(np.mean(sk_dec[clear[:n_sk]]
                                                == ev.wish[:n_sk][clear[:n_sk]])),
            'note': 'centroid of symmetric output triangles, sum accumulation: decision only',
        },
    }
    print('agreement:', json.dumps(agreement, indent=1))

    # ---- single decisions, interleaved rounds ----
    sim = ctrl.ControlSystemSimulation(system, cache=False)
    for i in range(200):  # warm-up
        ours.evaluate(tl[i], ml[i], dl[i])
        simpful_decide(fs, tl[i], ml[i], dl[i])
    for i in range(5):
        skfuzzy_decide(sim, tl[i], ml[i], dl[i])
    per = {'ours': [], 'simpful': [], 'skfuzzy': []}
    rounds = {'ours': [], 'simpful': [], 'skfuzzy': []}
    clock = time.perf_counter_ns
    k = 0
    for _ in range(args.rounds):
        for name, count in (('ours', args.ours_per_round), ('simpful', args.simpful_per_round),
                            ('skfuzzy', args.skfuzzy_per_round)):
            samples = []
            for _ in range(count):
                i = k % n
                k += 1
                if name == 'ours':
                    t0 = clock()
                    ours.evaluate(tl[i], ml[i], dl[i])
                    samples.append(clock() - t0)
                elif name == 'simpful':
                    t0 = clock()
                    simpful_decide(fs, tl[i], ml[i], dl[i])
                    samples.append(clock() - t0)
                else:
                    t0 = clock()
                    skfuzzy_decide(sim, tl[i], ml[i], dl[i])
                    samples.append(clock() - t0)
            per[name].extend(samples)
            rounds[name].append(float(np.median(samples)) / 1e3)
    single = {name: {**stats_us(per[name]), 'round_medians_us': rounds[name]} for name in per}
    ratio_rounds = {peer: [p / o for p, o in zip(rounds[peer], rounds['ours'])]
                    for peer in ('simpful', 'skfuzzy')}
    single_ratios = {
        peer: {'median_ratio': single[peer]['median_us'] / single['ours']['median_us'],
               'min_round_ratio': float(min(ratio_rounds[peer]))}
        for peer in ('simpful', 'skfuzzy')}

    # ---- batch of 10,000 states, interleaved ----
    batch_ours = []
    batch_sk = []
    batch_sf_per_state = []
    sim_vec = ctrl.ControlSystemSimulation(system, cache=False)
    skfuzzy_decide(sim_vec, t[:10], m[:10], d[:10])
    n_sf_batch = 300
    for _ in range(args.rounds):
        for _ in range(20):
            t0 = clock()
            ours.evaluate(t, m, d)
            batch_ours.append(clock() - t0)
        t0 = clock()
        skfuzzy_decide(sim_vec, t, m, d)
        batch_sk.append(clock() - t0)
        j0 = (len(batch_sf_per_state) * n_sf_batch) % (n - n_sf_batch)
        t0 = clock()
        for i in range(j0, j0 + n_sf_batch):
            simpful_decide(fs, tl[i], ml[i], dl[i])
        batch_sf_per_state.append((clock() - t0) / n_sf_batch)
    ours_batch_ms = float(np.median(batch_ours)) / 1e6
    sk_batch_ms = float(np.median(batch_sk)) / 1e6
    sf_batch_ms = float(np.median(batch_sf_per_state)) * n / 1e6
    vec_out = np.asarray(sim_vec.output['u'])
    batch = {
        'states': n,
        'ours': {'median_ms': ours_batch_ms, 'p99_ms': float(np.percentile(batch_ours, 99)) / 1e6,
                 'per_state_ns': ours_batch_ms * 1e6 / n, 'n': len(batch_ours)},
        'skfuzzy_array_api': {'median_ms': sk_batch_ms, 'n': len(batch_sk),
                              'decision_agreement': float(np.mean(
                                  (vec_out >= 0.5)[clear] == np.asarray(ev.wish)[clear]))},
        'simpful_loop': {'median_ms_scaled': sf_batch_ms, 'states_timed_per_round': n_sf_batch,
                         'note': 'no batch API: per-state loop time x 10,000'},
        'ratios': {'skfuzzy': sk_batch_ms / ours_batch_ms, 'simpful': sf_batch_ms / ours_batch_ms},
    }
    targets = {
        'single_le_10us': single['ours']['median_us'] <= 10.0,
        'batch_le_2ms': ours_batch_ms <= 2.0,
        'skfuzzy_ge_500x': single_ratios['skfuzzy']['median_ratio'] >= 500.0,
        'simpful_ge_50x': single_ratios['simpful']['median_ratio'] >= 50.0,
    }
    result = {
        'benchmark': 'fuzzy decision controller, 45 rules (SPEC §6.1-6.2)',
        'created': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ'),
        'git_commit': git_commit(),
        'machine': {'python': platform.python_version(), 'numpy': np.__version__,
                    'skfuzzy': skfuzzy.__version__,
                    'simpful': getattr(simpful, '__version__', 'unknown'),
                    'cpus': os.cpu_count(), 'platform': platform.platform()},
        'rounds': args.rounds,
        'agreement': agreement,
        'single_decision': single,
        'single_decision_ratios': single_ratios,
        'batch': batch,
        'targets': targets,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n')
    print(f"single: ours {single['ours']['median_us']:.2f} us "
          f"(p99 {single['ours']['p99_us']:.2f}),"
          f" simpful {single['simpful']['median_us']:.0f} us, skfuzzy "
          f"{single['skfuzzy']['median_us']:.0f} us; ratios simpful "
          f"{single_ratios['simpful']['median_ratio']:.0f}x, skfuzzy "
          f"{single_ratios['skfuzzy']['median_ratio']:.0f}x")
    print(f'batch {n}: ours {ours_batch_ms:.3f} ms, skfuzzy array API {sk_batch_ms:.1f} ms, '
          f'simpful (scaled) {sf_batch_ms:.0f} ms')
    print('targets:', targets)
    print(f'wrote {out}')
    return 0 if all(targets.values()) else 1


if __name__ == '__main__':
    sys.exit(main())
