"""Tests of the 45-rule fuzzy controller (SPEC §6.1-6.2)."""

import numpy as np
import pytest

from uav_tactics_decision.fuzzy import (
    DISTANCE_LABELS, firing_strengths, FuzzyController, FuzzyInputError, IMPORTANCE_LABELS,
    memberships, N_RULES, rule_index, RULE_LABELS, THREAT_LABELS)

# Independent reference: the printed trapezoids as np.interp breakpoints (SPEC §6.1).
_LEVEL_XP = {
    'SS': ([0.0, 0.25, 0.45, 1.0], [1.0, 1.0, 0.0, 0.0]),
    'MM': ([0.0, 0.25, 0.45, 0.60, 0.80, 1.0], [0.0, 0.0, 1.0, 1.0, 0.0, 0.0]),
    'LL': ([0.0, 0.60, 0.80, 1.0], [0.0, 0.0, 1.0, 1.0]),
}
_DIST_XP = {
    'SS': ([0.0, 7.5, 12.5, 30.0], [1.0, 1.0, 0.0, 0.0]),
    'MS': ([0.0, 7.5, 12.5, 17.5, 30.0], [0.0, 0.0, 1.0, 0.0, 0.0]),
    'MM': ([0.0, 12.5, 17.5, 22.5, 30.0], [0.0, 0.0, 1.0, 0.0, 0.0]),
    'ML': ([0.0, 17.5, 22.5, 27.5, 30.0], [0.0, 0.0, 1.0, 0.0, 0.0]),
    'LL': ([0.0, 22.5, 27.5, 30.0], [0.0, 0.0, 1.0, 1.0]),
}


def _reference_firing(t: float, m: float, d: float) -> np.ndarray:
    d = min(max(d, 0.0), 30.0)
    phi = np.array([np.interp(t, *_LEVEL_XP[a]) * np.interp(m, *_LEVEL_XP[b])
                    * np.interp(d, *_DIST_XP[c]) for a, b, c in RULE_LABELS])
    return phi / phi.sum()


def test_rule_order_is_c_order_over_threat_importance_distance():
    assert len(RULE_LABELS) == N_RULES == 45
    for i, a in enumerate(THREAT_LABELS):
        for j, b in enumerate(IMPORTANCE_LABELS):
            for k, c in enumerate(DISTANCE_LABELS):
                assert RULE_LABELS[rule_index(i, j, k)] == (a, b, c)
    assert rule_index(0, 0, 0) == 0 and rule_index(2, 2, 4) == 44 and rule_index(1, 0, 0) == 15
    with pytest.raises(ValueError):
        rule_index(3, 0, 0)


def test_memberships_are_a_partition_of_unity():
    levels = np.linspace(0.0, 1.0, 2001)
    dist = np.linspace(-5.0, 40.0, 4501)
    mt, mm, _ = memberships(levels, levels, 0.0)
    _, _, md = memberships(0.0, 0.0, dist)
    np.testing.assert_allclose(mt.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(mm.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(md.sum(axis=-1), 1.0, atol=1e-12)
    assert mt.min() >= 0.0 and mt.max() <= 1.0 and md.min() >= 0.0 and md.max() <= 1.0
    # At most two sets of one input are non-zero anywhere.
    assert (mt > 0).sum(axis=-1).max() == 2 and (md > 0).sum(axis=-1).max() == 2


def test_crossovers_sit_at_the_printed_boundaries():
    mt, _, _ = memberships(np.array([0.35, 0.7]), 0.0, 0.0)
    np.testing.assert_allclose(mt, [[0.5, 0.5, 0.0], [0.0, 0.5, 0.5]], atol=1e-12)
    _, _, md = memberships(0.0, 0.0, np.array([10.0, 15.0, 20.0, 25.0]))
    expected = np.array([[0.5, 0.5, 0, 0, 0], [0, 0.5, 0.5, 0, 0], [0, 0, 0.5, 0.5, 0],
                         [0, 0, 0, 0.5, 0.5]])
    np.testing.assert_allclose(md, expected, atol=1e-12)


def test_plateaus_and_peaks():
    mt, _, _ = memberships(np.array([0.0, 0.25, 0.45, 0.60, 0.80, 1.0]), 0.0, 0.0)
    np.testing.assert_allclose(
        mt, [[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]])
    _, _, md = memberships(0.0, 0.0, np.array([0.0, 7.5, 12.5, 17.5, 22.5, 27.5, 30.0]))
    eye = np.eye(5)
    np.testing.assert_allclose(md, np.vstack([eye[0], eye[0], eye[1:], eye[4]]))


def test_distance_is_clipped_to_0_30():
    at_30 = firing_strengths(0.5, 0.5, 30.0)
    np.testing.assert_array_equal(firing_strengths(0.5, 0.5, 55.0), at_30)
    at_0 = firing_strengths(0.5, 0.5, 0.0)
    np.testing.assert_array_equal(firing_strengths(0.5, 0.5, -3.0), at_0)
    batch = firing_strengths(np.array([0.5, 0.5]), 0.5, np.array([55.0, -3.0]))
    np.testing.assert_array_equal(batch[0], firing_strengths(0.5, 0.5, 30.0))


def test_at_most_eight_rules_fire_and_strengths_are_normalised():
    rng = np.random.default_rng(1)
    n = 20000
    phi = firing_strengths(rng.random(n), rng.random(n), rng.uniform(-2.0, 32.0, n))
    assert phi.shape == (n, 45)
    assert (phi > 0).sum(axis=1).max() == 8
    np.testing.assert_allclose(phi.sum(axis=1), 1.0, atol=1e-12)
    assert phi.min() >= 0.0


def test_matches_an_independent_reference_implementation():
    rng = np.random.default_rng(2)
    states = np.column_stack([rng.random(300), rng.random(300), rng.uniform(-2.0, 32.0, 300)])
    batch = firing_strengths(states[:, 0], states[:, 1], states[:, 2])
    for row, (t, m, d) in zip(batch, states):
        ref = _reference_firing(t, m, d)
        np.testing.assert_allclose(row, ref, atol=1e-12)
        np.testing.assert_allclose(firing_strengths(t, m, d), ref, atol=1e-12)


def test_output_equals_a_hand_computation():
    # threat 0.3: SS 0.75, MM 0.25; importance 0.5: MM 1; d = 11 m: SS 0.3, MS 0.7. Rules
    # (SS,MM,SS) = 5: 0.225, (SS,MM,MS) = 6: 0.525, (MM,MM,SS) = 20: 0.075, (MM,MM,MS) = 21: 0.175.
    a = np.zeros(45, dtype=int)
    a[[6, 21]] = 1
    ev = FuzzyController(a).evaluate(0.3, 0.5, 11.0)
    expected = np.zeros(45)
    expected[[5, 6, 20, 21]] = [0.225, 0.525, 0.075, 0.175]
    np.testing.assert_allclose(ev.firing, expected, atol=1e-15)
    assert ev.output == pytest.approx(0.7, abs=1e-15)
    assert ev.wish is True
    a2 = np.zeros(45, dtype=int)
    a2[[5, 20]] = 1
    ev2 = FuzzyController(a2).evaluate(0.3, 0.5, 11.0)
    assert ev2.output == pytest.approx(0.3, abs=1e-15) and ev2.wish is False
    assert FuzzyController(a2).output(0.3, 0.5, 11.0) == pytest.approx(0.3, abs=1e-15)


def test_wish_threshold_is_explicit_at_one_half():
    # threat and importance 0.1 are SS; d = 10 m is half SS, half MS: rules 0 and 1 fire with 0.5
    # each.
    a = np.zeros(45, dtype=int)
    a[0] = 1
    ev = FuzzyController(a).evaluate(0.1, 0.1, 10.0)
    assert ev.output == 0.5 and ev.wish is True  # round(0.5) would say 0
    batch = FuzzyController(a).evaluate(np.array([0.1]), np.array([0.1]), np.array([10.0]))
    assert batch.output[0] == 0.5 and bool(batch.wish[0]) is True


def test_batch_and_single_evaluation_agree_and_broadcast():
    rng = np.random.default_rng(3)
    ctl = FuzzyController(rng.integers(0, 2, 45))
    t = rng.random((4, 50))
    m = rng.random((4, 50))
    d = rng.uniform(0.0, 35.0, (4, 50))
    ev = ctl.evaluate(t, m, d)
    assert ev.firing.shape == (4, 50, 45) and ev.output.shape == (4, 50) and ev.wish.dtype == bool
    for idx in [(0, 0), (1, 7), (3, 49), (2, 25)]:
        single = ctl.evaluate(float(t[idx]), float(m[idx]), float(d[idx]))
        np.testing.assert_allclose(single.firing, ev.firing[idx], atol=1e-14)
        assert single.output == pytest.approx(float(ev.output[idx]), abs=1e-14)
        assert single.wish == bool(ev.wish[idx])
    np.testing.assert_allclose(ev.output, np.clip(ev.firing @ ctl.consequents, 0, 1), atol=1e-14)
    # A scalar importance broadcasts over a distance array.
    row = ctl.evaluate(0.2, 0.9, np.array([1.0, 5.0, 9.0]))
    assert row.output.shape == (3,)
    # numpy scalars and 0-d arrays take the scalar path.
    z = ctl.evaluate(np.float64(0.3), np.array(0.5), 11)
    assert isinstance(z.output, float) and z.firing.shape == (45,)


def test_all_ones_and_all_zeros():
    ones = FuzzyController(np.ones(45, dtype=int)).evaluate(np.array([0.0, 0.5, 1.0]), 0.4, 14.0)
    np.testing.assert_allclose(ones.output, 1.0)
    assert ones.wish.all()
    zeros = FuzzyController(np.zeros(45, dtype=int)).evaluate(0.1, 0.9, 3.0)
    assert zeros.output == 0.0 and zeros.wish is False


@pytest.mark.parametrize('args', [(float('nan'), 0.5, 1.0), (1.2, 0.5, 1.0), (0.5, -0.1, 1.0),
                                  (0.5, 0.5, float('inf')), (0.5, float('nan'), 1.0)])
def test_bad_inputs_raise(args):
    ctl = FuzzyController(np.zeros(45, dtype=int))
    with pytest.raises(FuzzyInputError):
        ctl.evaluate(*args)
    with pytest.raises(FuzzyInputError):
        ctl.evaluate(*(np.array([0.5, v]) for v in args))


def test_bad_consequents_raise():
    with pytest.raises(ValueError, match='shape'):
        FuzzyController(np.zeros(44))
    with pytest.raises(ValueError, match='0 \\(formation\\) or 1'):
        FuzzyController(np.full(45, 0.5))
    ctl = FuzzyController(np.zeros(45))
    with pytest.raises(ValueError):
        ctl.consequents[0] = 1.0
