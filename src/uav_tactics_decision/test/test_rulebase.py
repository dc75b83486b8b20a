"""Tests of the rule base file: round trip and loader validation."""

from pathlib import Path

import numpy as np
import pytest
from uav_tactics_decision.rulebase import (
    greedy_consequents, LearningFactors, load_rulebase, RuleBase, RuleBaseError, save_rulebase)
import yaml


def _example() -> RuleBase:
    rng = np.random.default_rng(4)
    q = rng.normal(size=(45, 2))
    q[0] = (1.0, 1.0)  # a tie goes to formation
    return RuleBase.from_q_table(
        q, learning_factors=LearningFactors(gamma_q=0.98), reward_mode='paper', seed=7,
        training_scenario={'missions': 10, 'uavs': 3, 'mission_s': 120.0},
        training_summary={'mean_return_first_100': 1.5}, git_commit='abc123')


def test_round_trip(tmp_path: Path):
    rb = _example()
    path = tmp_path / 'rb.yaml'
    save_rulebase(rb, path)
    back = load_rulebase(path)
    assert back == rb
    np.testing.assert_array_equal(back.q_array(), rb.q_array())
    assert back.consequents[0] == 0
    assert back.learning_factors.gamma_q == 0.98
    ctl = back.controller()
    np.testing.assert_array_equal(ctl.consequents, np.array(rb.consequents, dtype=float))
    text = path.read_text()
    assert text.startswith('#') and 'format_version: 1' in text


def test_greedy_consequents_ties_to_formation():
    q = np.zeros((45, 2))
    q[3] = (0.0, 0.1)
    q[4] = (0.2, 0.1)
    a = greedy_consequents(q)
    assert a[3] == 1 and a[4] == 0 and a[0] == 0 and a.sum() == 1
    with pytest.raises(ValueError):
        greedy_consequents(np.zeros((44, 2)))


def _write(tmp_path: Path, mutate) -> Path:
    data = _example().as_dict()
    mutate(data)
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize('key, mutate', [
    ('consequents', lambda d: d.pop('consequents')),
    ('consequents', lambda d: d.__setitem__('consequents', [0] * 44)),
    ('consequents', lambda d: d.__setitem__('consequents', [2] + [0] * 44)),
    ('q_table', lambda d: d.__setitem__('q_table', [[0.0, float('nan')]] * 45)),
    ('q_table', lambda d: d.__setitem__('q_table', [[0.0]] * 45)),
    ('format_version', lambda d: d.__setitem__('format_version', 2)),
    ('reward_mode', lambda d: d.__setitem__('reward_mode', 'greedy')),
    ('seed', lambda d: d.__setitem__('seed', 'x')),
    ('learning_factors.gama_q', lambda d: d['learning_factors'].__setitem__('gama_q', 0.9)),
    ('learning_factors', lambda d: d['learning_factors'].__setitem__('gamma_q', 1.5)),
    ('git_commit', lambda d: d.pop('git_commit')),
    ('training_scenario', lambda d: d.__setitem__('training_scenario', [1, 2])),
])
def test_bad_files_name_the_file_and_the_key(tmp_path: Path, key: str, mutate):
    path = _write(tmp_path, mutate)
    with pytest.raises(RuleBaseError) as info:
        load_rulebase(path)
    assert str(path) in str(info.value)
    assert f"key '{key}'" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_missing_and_malformed_files(tmp_path: Path):
    with pytest.raises(RuleBaseError, match='cannot read'):
        load_rulebase(tmp_path / 'nope.yaml')
    bad = tmp_path / 'list.yaml'
    bad.write_text('- 1\n- 2\n')
    with pytest.raises(RuleBaseError, match='mapping'):
        load_rulebase(bad)
    broken = tmp_path / 'broken.yaml'
    broken.write_text('a: [1, 2\n')
    with pytest.raises(RuleBaseError, match='not valid YAML'):
        load_rulebase(broken)


def test_learning_factor_validation():
    with pytest.raises(ValueError, match='gamma_q'):
        LearningFactors(gamma_q=1.0)
    with pytest.raises(ValueError, match='alpha_q'):
        LearningFactors(alpha_q=0.0)
    with pytest.raises(ValueError, match='decision_period_s'):
        LearningFactors(decision_period_s=-1.0)
