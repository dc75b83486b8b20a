"""Tests of the fuzzy Q-learning mechanics, rewards and damage model (SPEC §6.2-6.5)."""

import math

import numpy as np
import pytest

from uav_tactics_decision.fql import (
    damage_probability, damage_step, encirclement_reward, formation_reward, fuzzy_output,
    FuzzyQLearner, q_star, q_value, RewardConfig, step_reward)
from uav_tactics_decision.fuzzy import firing_strengths, N_RULES
from uav_tactics_decision.rulebase import LearningFactors


def _bandit_policy(t, m, d):
    """Encircle iff threat is SS, importance LL and the target is nearer than 15 m."""
    return (t < 0.35) & (m > 0.7) & (d < 15.0)


def test_contextual_bandit_greedy_policy_reproduces_the_best_action():
    rng = np.random.default_rng(10)
    learner = FuzzyQLearner(LearningFactors(alpha_q=0.1, gamma_q=0.0), rng)
    for _ in range(600):
        n = 40
        t, m, d = rng.random(n), rng.random(n), rng.uniform(0.0, 30.0, n)
        phi = firing_strengths(t, m, d)
        a = learner.select_actions(n, eps_exp=0.3)
        _, u = fuzzy_output(phi, a)
        r = (u == _bandit_policy(t, m, d)).astype(float)
        learner.update(phi, a, r, phi, terminal=np.ones(n, dtype=bool))
    # Fresh states away from the policy's boundaries (more than a transition half-width from them).
    n = 20000
    t, m, d = rng.random(n), rng.random(n), rng.uniform(0.0, 30.0, n)
    away = (np.abs(t - 0.35) > 0.1) & (np.abs(m - 0.7) > 0.1) & (np.abs(d - 15.0) > 2.5)
    _, u = fuzzy_output(firing_strengths(t, m, d), learner.greedy_actions()[None, :])
    agree = np.mean(u[away] == _bandit_policy(t, m, d)[away])
    assert agree >= 0.9
    # Both actions are actually learned (the policy is not trivially constant).
    assert 0 < learner.greedy_actions().sum() < N_RULES


def test_single_always_firing_rule_td_fixed_point():
    # State (0.1, 0.1, 3 m) fires only rule 0; reward 1 for action 1, 0 for action 0; gamma 0.9.
    phi = firing_strengths(0.1, 0.1, 3.0)
    assert phi[0] == 1.0
    rng = np.random.default_rng(11)
    learner = FuzzyQLearner(LearningFactors(alpha_q=0.1, gamma_q=0.9), rng)
    for _ in range(4000):
        a = learner.select_actions(1, eps_exp=0.5)
        _, u = fuzzy_output(phi, a[0])
        learner.update(phi, a, np.array([1.0 if u else 0.0]), phi)
    assert learner.q[0, 1] == pytest.approx(10.0, abs=0.05)
    assert learner.q[0, 0] == pytest.approx(9.0, abs=0.05)
    # Rules that never fired are untouched.
    assert np.all(learner.q[1:] == 0.0)
    assert learner.greedy_actions()[0] == 1


def test_update_changes_only_the_chosen_action_of_firing_rules():
    learner = FuzzyQLearner(LearningFactors(alpha_q=0.5, gamma_q=0.9), np.random.default_rng(0))
    phi = firing_strengths(0.3, 0.5, 11.0)  # rules 5, 6, 20, 21
    a = np.zeros(N_RULES, dtype=int)
    a[6] = 1
    td = learner.update(phi, a, np.array([2.0]), phi)
    assert td[0] == pytest.approx(2.0)  # zero table: E = r
    expected = np.zeros((N_RULES, 2))
    expected[[5, 20, 21], 0] = 0.5 * 2.0 * phi[[5, 20, 21]]
    expected[6, 1] = 0.5 * 2.0 * phi[6]
    np.testing.assert_allclose(learner.q, expected)
    # (23) and (24) on that table.
    assert q_value(learner.q, phi, a) == pytest.approx(float(phi @ expected[np.arange(45), a]))
    assert q_star(learner.q, phi) == pytest.approx(float(phi @ expected.max(axis=1)))


def test_batch_update_is_sequential():
    factors = LearningFactors(alpha_q=0.5, gamma_q=0.0)
    phi = firing_strengths(0.1, 0.1, 3.0)[None, :].repeat(2, axis=0)
    a = np.ones((2, N_RULES), dtype=int)
    learner = FuzzyQLearner(factors, np.random.default_rng(0))
    td = learner.update(phi, a, np.array([1.0, 1.0]), phi, terminal=np.array([True, True]))
    # Second transition sees q = 0.5: E = 1 - 0.5. A summed update would give q = 1.0.
    np.testing.assert_allclose(td, [1.0, 0.5])
    assert learner.q[0, 1] == pytest.approx(0.75)


def test_terminal_transition_does_not_bootstrap():
    learner = FuzzyQLearner(LearningFactors(alpha_q=1.0, gamma_q=0.9), np.random.default_rng(0),
                            q_table=np.full((N_RULES, 2), 5.0))
    phi = firing_strengths(0.1, 0.1, 3.0)
    a = np.zeros(N_RULES, dtype=int)
    td = learner.update(phi, a, np.array([0.0]), phi, terminal=np.array([True]))
    assert td[0] == pytest.approx(-5.0) and learner.q[0, 0] == pytest.approx(0.0)
    td = learner.update(phi, a, np.array([0.0]), phi)
    assert td[0] == pytest.approx(0.9 * 5.0 - 0.0)


def test_latched_next_state_bootstraps_with_the_encirclement_value():
    q = np.zeros((N_RULES, 2))
    q[0] = (10.0, 4.0)  # formation looks better at x', but a latched UAV cannot take it
    learner = FuzzyQLearner(LearningFactors(alpha_q=1.0, gamma_q=0.5), np.random.default_rng(0),
                            q_table=q)
    phi = firing_strengths(0.1, 0.1, 3.0)  # rule 0 only
    ones = np.ones(N_RULES, dtype=int)
    td = learner.update(phi, ones, np.array([1.0]), phi, next_latched=np.array([True]))
    assert td[0] == pytest.approx(1.0 + 0.5 * 4.0 - 4.0)
    assert learner.q[0, 1] == pytest.approx(3.0)
    # Not latched: Q* uses the max, formation's 10.
    td = learner.update(phi, ones, np.array([1.0]), phi)
    assert td[0] == pytest.approx(1.0 + 0.5 * 10.0 - 3.0)


def test_epsilon_greedy_selection():
    q = np.zeros((N_RULES, 2))
    q[:20, 1] = 1.0  # rules 0..19 prefer 1, 20..24 prefer 0, 25..44 tie
    q[20:25, 0] = 1.0
    learner = FuzzyQLearner(LearningFactors(), np.random.default_rng(3), q_table=q)
    greedy = learner.select_actions(4000, eps_exp=0.0)
    assert np.all(greedy[:, :20] == 1) and np.all(greedy[:, 20:25] == 0)
    assert abs(greedy[:, 25:].mean() - 0.5) < 0.02  # ties broken at random
    explored = learner.select_actions(4000, eps_exp=0.2)
    # A random action is the non-greedy one half of the time: 10 % flips.
    assert abs((explored[:, :20] == 0).mean() - 0.1) < 0.01
    np.testing.assert_array_equal(learner.greedy_actions()[[0, 20, 30]], [1, 0, 0])


def test_exploration_schedule():
    learner = FuzzyQLearner(LearningFactors(eps_exp_start=0.2, eps_exp_end=0.02),
                            np.random.default_rng(0))
    assert learner.exploration(0, 1000) == pytest.approx(0.2)
    assert learner.exploration(999, 1000) == pytest.approx(0.02)
    assert learner.exploration(500, 1001) == pytest.approx(0.11)


def test_seeded_learning_is_reproducible():
    def run(seed):
        rng = np.random.default_rng(seed)
        learner = FuzzyQLearner(LearningFactors(), rng)
        for _ in range(20):
            phi = firing_strengths(rng.random(5), rng.random(5), rng.uniform(0, 30, 5))
            a = learner.select_actions(5, 0.5)
            learner.update(phi, a, rng.random(5), phi)
        return learner.q
    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_formation_reward():
    assert formation_reward([1.7, 1.7]) == pytest.approx(1.0)
    assert formation_reward([1.7, 2.55]) == pytest.approx(0.5)
    assert formation_reward([1.7, 5.0]) == 0.0
    assert formation_reward([1.7, math.nan]) == pytest.approx(1.0)
    assert formation_reward([math.nan, math.nan]) == pytest.approx(1.0)
    np.testing.assert_allclose(formation_reward([[1.7, 0.85], [1.7, 1.7]]), [0.5, 1.0])
    # Neighbours two slots apart (a UAV left the chain between them): desired 3.4 m.
    assert formation_reward([3.4, 1.7], desired_m=[3.4, 1.7]) == pytest.approx(1.0)
    assert formation_reward([3.4, 1.7]) == 0.0


def test_encirclement_reward_corrected_28():
    third = 2.0 * math.pi / 3.0
    # A perfect ring scores 1 (the printed (28) would give 0).
    assert encirclement_reward(1.0, third, third, 3) == pytest.approx(1.0)
    assert encirclement_reward(1.5, third, third, 3) == pytest.approx(0.5)
    # Gap deviation of 2 pi / 12 with N_e = 3 costs 3/(2 pi) * pi/6 = 0.25.
    assert encirclement_reward(1.0, third + math.pi / 6, third - math.pi / 6, 3) == pytest.approx(
        0.75)
    # N_e = 1: no angular term.
    assert encirclement_reward(1.0, math.nan, math.nan, 1) == pytest.approx(1.0)
    assert encirclement_reward(3.0, 0.0, 0.0, 1) == 0.0
    # Gaps are wrapped to [0, 2 pi).
    assert encirclement_reward(1.0, math.pi - 2 * math.pi, math.pi, 2) == pytest.approx(1.0)


def test_step_reward_modes():
    args = {'r_formation': 0.8, 'r_encirclement': 0.6, 'importance': 0.9, 'damaged': False}
    assert step_reward(True, True, reward_mode='paper', **args) == pytest.approx(0.6)
    assert step_reward(True, False, reward_mode='paper', **args) == 0.0  # wished, not yet at gate
    assert step_reward(False, False, reward_mode='paper', **args) == pytest.approx(0.8)
    assert step_reward(False, True, reward_mode='paper', **args) == 0.0  # latched, not in chain
    assert step_reward(True, True, **args) == pytest.approx(0.54)
    assert step_reward(False, False, **args) == pytest.approx(0.08)
    dmg = {**args, 'damaged': True}
    assert step_reward(True, True, **dmg) == 0.0 and step_reward(False, False, **dmg) == 0.0
    with pytest.raises(ValueError):
        step_reward(True, True, reward_mode='nope', **args)


def test_damage_model():
    assert damage_probability(0.9, 0.5) == pytest.approx(1.0 - math.exp(-0.9 * 0.5 / 60.0))
    assert damage_probability(0.0, 0.5) == 0.0
    rng = np.random.default_rng(7)
    n = 200000
    cfg = RewardConfig(hazard_rate_per_s=1.0)  # strong hazard to measure the rate
    hit = damage_step(rng, np.zeros(n, dtype=bool), np.full(n, 1.0), np.full(n, 0.5), 0.5, cfg)
    assert abs(hit.mean() - (1.0 - math.exp(-0.25))) < 0.005
    outside = damage_step(rng, np.zeros(n, dtype=bool), np.full(n, 2.5), np.full(n, 1.0), 0.5, cfg)
    assert not outside.any()
    # Damage is permanent.
    assert damage_step(rng, np.array([True]), np.array([10.0]), np.array([0.0]), 0.5, cfg)[0]


def test_config_validation():
    with pytest.raises(ValueError, match='reward_mode'):
        RewardConfig(reward_mode='x')
    with pytest.raises(ValueError, match='q_table'):
        FuzzyQLearner(LearningFactors(), np.random.default_rng(0), q_table=np.zeros((3, 2)))
    learner = FuzzyQLearner(LearningFactors(), np.random.default_rng(0))
    with pytest.raises(ValueError, match='shape'):
        learner.update(np.zeros((2, 45)), np.zeros((2, 45)), np.zeros(3), np.zeros((2, 45)))
