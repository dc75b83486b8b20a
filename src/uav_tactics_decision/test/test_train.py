"""Tests of the training environment, the train_fql CLI and the committed rule base."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from uav_tactics_decision.fql import RewardConfig
from uav_tactics_decision.fuzzy import N_RULES
from uav_tactics_decision.rulebase import LearningFactors, load_rulebase
from uav_tactics_decision.train_env import (MissionSpec, run_mission, sample_mission, train,
                                            TrainingConfig)
from uav_tactics_decision.train_fql import main as train_fql_main

ROOT = Path(__file__).resolve().parents[3]
COMMITTED = ROOT / 'config' / 'rulebase.yaml'

ALWAYS_WISH = np.column_stack([np.zeros(N_RULES), np.ones(N_RULES)])
NEVER_WISH = np.column_stack([np.ones(N_RULES), np.zeros(N_RULES)])


def _spec(threat: float = 0.2, importance: float = 0.9, capacity: int = 1) -> MissionSpec:
    # Heading +x from (0, 0); UAV1 heads straight at the target 8 m ahead.
    return MissionSpec(0.0, (0.0, 0.0), ((0.0, 0.0),) * 3, (8.0, 0.0), (0.0, 0.0), threat,
                       importance, capacity)


def test_sample_mission_respects_the_configuration():
    cfg = TrainingConfig()
    rng = np.random.default_rng(0)
    for _ in range(200):
        spec = sample_mission(rng, cfg)
        fwd = np.array([math.cos(spec.heading_rad), math.sin(spec.heading_rad)])
        right = np.array([math.sin(spec.heading_rad), -math.cos(spec.heading_rad)])
        rel = np.asarray(spec.target_position_m) - np.asarray(spec.leader_start_m)
        assert cfg.target_ahead_m[0] - 1e-9 <= rel @ fwd <= cfg.target_ahead_m[1] + 1e-9
        assert -3.0 - 1e-9 <= rel @ right <= 2 * 1.7 + 3.0 + 1e-9
        assert 1 <= spec.capacity <= 3 and 0.0 <= spec.threat <= 1.0
        assert math.hypot(*spec.target_velocity_mps) <= cfg.target_max_speed_mps + 1e-12
        assert np.all(np.abs(spec.initial_offsets_m) <= 2 * cfg.initial_offset_m + 1e-12)
    fixed = dataclasses.replace(cfg, capacity=2)
    assert sample_mission(rng, fixed).capacity == 2


def test_mission_with_an_always_wishing_table_switches_the_nearest_uav_only():
    cfg = TrainingConfig(mission_s=60.0)
    factors = LearningFactors(gamma_q=0.98)
    res = run_mission(_spec(threat=0.0, capacity=1), ALWAYS_WISH, 0.0, cfg, factors, seed=3)
    # Capacity 1: UAV1 (straight at the target) encircles, UAV2 and UAV3 keep the formation.
    assert res.encirclers == 1 and res.damaged == 0  # threat 0: no damage
    assert res.wish_fraction == pytest.approx(1.0)
    real = ~res.counterfactual
    # Real transitions in step then UAV order: 3 UAVs x 119 closed steps (120 decision ticks).
    assert real.sum() == 3 * 119
    assert np.all(np.diff(res.step) >= 0)
    # The wishing losers get 0 (SPEC §9: not encircling); the encircler earns eta * r_e late.
    uav1 = res.rewards[real & (res.uav == 1)]
    assert uav1[:10].max() == 0.0  # still outside the gate: a wish earns 0
    assert uav1[-10:].mean() > 0.7
    assert np.all(res.rewards[real & (res.uav != 1)] == 0.0)
    # A latched UAV's transitions are recorded with a_l = 1 for every rule, and bootstrap with
    # the encirclement value.
    latched = real & (res.uav == 1) & res.next_latched
    assert latched.sum() > 60
    assert np.all(res.actions[latched] == 1)
    # Counterfactual rows: only outside the gate, never for a latched UAV; the flipped vector
    # (all formation) earns the formation reward 0.1 = (1 - 0.9) x r_f, r_f <= 1.
    cf = res.counterfactual
    assert cf.sum() > 0 and not np.any(cf & res.next_latched)
    assert np.all(res.actions[cf] == 0)
    assert np.all((res.rewards[cf] > 0.0) & (res.rewards[cf] <= 0.1 + 1e-12))


def test_mission_with_a_never_wishing_table_keeps_the_formation():
    cfg = TrainingConfig(mission_s=40.0)
    res = run_mission(_spec(importance=0.3), NEVER_WISH, 0.0, cfg, LearningFactors(), seed=4)
    assert res.encirclers == 0 and res.wish_fraction == 0.0
    real = res.rewards[~res.counterfactual]
    # Formation reward weighted by 1 - eta: close to 0.7 per step once the formation settled.
    assert real[-30:].mean() == pytest.approx(0.7, abs=0.02)
    assert res.mission_return == pytest.approx(real.sum() / 3)
    # The counterfactual rows (all rules wish) earn 0 while the gate is closed.
    assert np.all(res.rewards[res.counterfactual] == 0.0)
    assert np.all(res.actions[res.counterfactual] == 1)


def test_paper_reward_mode_and_capacity_three_ring():
    cfg = TrainingConfig(mission_s=90.0, reward=RewardConfig(reward_mode='paper'))
    spec = MissionSpec(0.0, (0.0, 1.7), ((0.0, 0.0),) * 3, (6.0, 0.0), (0.0, 0.0), 0.0, 0.5, 3)
    res = run_mission(spec, ALWAYS_WISH, 0.0, cfg, LearningFactors(), seed=5)
    assert res.encirclers == 3 and res.damaged == 0  # threat 0: no damage
    # Three encirclers spread on the ring: the unweighted corrected (28) rises towards 1.
    assert res.rewards[~res.counterfactual][-9:].mean() > 0.5


def test_small_training_run_is_reproducible_and_learns():
    cfg = TrainingConfig(mission_s=20.0)
    factors = LearningFactors(gamma_q=0.98)
    a = train(cfg, factors, missions=3, seed=11, batch_size=2)
    b = train(cfg, factors, missions=3, seed=11, batch_size=2)
    np.testing.assert_array_equal(a.q_table, b.q_table)
    np.testing.assert_array_equal(a.returns, b.returns)
    assert np.any(a.q_table != 0.0) and np.all(np.isfinite(a.q_table))
    assert a.transitions > 3 * 3 * 30
    c = train(cfg, factors, missions=3, seed=12, batch_size=2)
    assert not np.array_equal(a.q_table, c.q_table)


def test_train_fql_cli_writes_a_loadable_rule_base_and_a_curve(tmp_path: Path):
    out = tmp_path / 'rb.yaml'
    curve = tmp_path / 'curve.png'
    status = train_fql_main(['--missions', '2', '--mission-s', '20', '--workers', '1',
                             '--batch-size', '2', '--seed', '3', '--gamma', '0.95',
                             '--out', str(out), '--curve', str(curve), '--no-progress',
                             '--ros-args', '-r', '__node:=train_fql'])
    assert status == 0
    rb = load_rulebase(out)
    q = rb.q_array()
    np.testing.assert_array_equal(rb.consequents, (q[:, 1] > q[:, 0]).astype(int))
    assert rb.learning_factors.gamma_q == 0.95 and rb.seed == 3
    assert rb.reward_mode == 'importance_weighted'
    assert rb.training_scenario['n_uavs'] == 3 and rb.training_scenario['mission_s'] == 20.0
    assert rb.training_summary['missions'] == 2 and rb.git_commit
    assert curve.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert train_fql_main(['--missions', '0', '--out', str(out), '--no-progress']) == 2


# ---- the committed rule base (what the demo uses) -------------------------------------------

@pytest.fixture(scope='module')
def committed():
    if not COMMITTED.exists():
        pytest.fail(f'{COMMITTED} is missing: run train_fql and commit it')
    return load_rulebase(COMMITTED)


def test_committed_rule_base_wishes_for_the_paper_target_and_never_for_high_threat(committed):
    ctl = committed.controller()
    near = np.linspace(0.0, 10.0, 401)
    assert ctl.evaluate(0.2, 0.9, near).wish.all()
    everywhere = np.linspace(0.0, 30.0, 1201)
    assert not ctl.evaluate(0.9, 0.5, everywhere).wish.any()


def test_committed_rule_base_prefers_the_right_corner_on_fresh_states(committed):
    ctl = committed.controller()
    rng = np.random.default_rng(2026)
    n = 20000
    good = ctl.evaluate(rng.uniform(0.0, 0.3, n), rng.uniform(0.7, 1.0, n),
                        rng.uniform(0.0, 10.0, n)).wish.mean()
    bad = ctl.evaluate(rng.uniform(0.7, 1.0, n), rng.uniform(0.0, 0.3, n),
                       rng.uniform(20.0, 30.0, n)).wish.mean()
    assert good > bad
    assert good > 0.9 and bad < 0.1


def test_committed_rule_base_training_improved_and_is_documented(committed):
    s = committed.training_summary
    assert s['missions'] >= 1000
    assert s['mean_return_last_100'] > s['mean_return_first_100']
    assert committed.reward_mode == 'importance_weighted'
    assert committed.training_scenario['n_uavs'] == 3
    assert committed.git_commit != 'unknown'
    assert (ROOT / 'config' / 'rulebase_learning_curve.png').exists()
