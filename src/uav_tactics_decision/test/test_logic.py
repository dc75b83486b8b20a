"""Tests of the decision logic of SPEC §9: wish, capacity rule, switch gate, latch."""

import math

import pytest

from uav_tactics_decision.logic import (
    capacity_rule, DecisionConfig, DecisionCore, ENCIRCLEMENT, FORMATION, PeerTactic, switch_gate,
    wish)

NAN = math.nan


def test_wish_threshold():
    assert wish(0.5) is True
    assert wish(0.4999999) is False
    assert wish(1.0) is True
    assert wish(NAN) is False


def test_switch_gate():
    assert switch_gate(5.0) is True
    assert switch_gate(5.0001) is False
    assert switch_gate(7.0, switch_distance_m=8.0) is True
    assert switch_gate(NAN) is False


def test_capacity_one_nearest_wishing_wins():
    others = [PeerTactic(2, True, 3.0, FORMATION), PeerTactic(3, True, 6.0, FORMATION)]
    assert capacity_rule(1, True, 2.0, FORMATION, others, 1) is True
    assert capacity_rule(1, True, 4.0, FORMATION, others, 1) is False
    # A non-wishing nearer UAV does not take the place.
    quiet = [PeerTactic(2, False, 0.5, FORMATION)]
    assert capacity_rule(1, True, 4.0, FORMATION, quiet, 1) is True
    # Not wishing never wins.
    assert capacity_rule(1, False, 0.1, FORMATION, [], 1) is False


def test_ties_go_to_the_lower_id():
    assert capacity_rule(1, True, 3.0, FORMATION, [(2, True, 3.0, FORMATION)], 1) is True
    assert capacity_rule(2, True, 3.0, FORMATION, [(1, True, 3.0, FORMATION)], 1) is False


def test_latched_encircler_keeps_its_place_against_a_nearer_newcomer():
    # UAV1 encircles at 1 m; UAV2 at 0.5 m wishes: with capacity 1 UAV2 loses, UAV1 keeps.
    assert capacity_rule(2, True, 0.5, FORMATION, [(1, True, 1.0, ENCIRCLEMENT)], 1) is False
    assert capacity_rule(1, True, 1.0, ENCIRCLEMENT, [(2, True, 0.5, FORMATION)], 1) is True
    # Even a latched UAV that no longer wishes keeps the place.
    assert capacity_rule(1, False, 1.0, ENCIRCLEMENT, [(2, True, 0.5, FORMATION)], 1) is True


def test_capacity_three_and_zero():
    others = [(2, True, 3.0, FORMATION), (3, True, 6.0, FORMATION)]
    assert capacity_rule(1, True, 9.0, FORMATION, others, 3) is True
    assert capacity_rule(1, True, 9.0, FORMATION, others, 2) is False
    assert capacity_rule(1, True, 0.1, FORMATION, [], 0) is False
    # Two of three places already taken: only the nearest of the rest wins.
    taken = [(2, True, 1.0, ENCIRCLEMENT), (3, True, 1.0, ENCIRCLEMENT), (4, True, 2.0, FORMATION)]
    assert capacity_rule(1, True, 2.5, FORMATION, taken, 3) is False
    assert capacity_rule(1, True, 1.5, FORMATION, taken, 3) is True
    with pytest.raises(ValueError):
        capacity_rule(1, True, 1.0, FORMATION, [], -1)


def test_peers_without_a_distance_rank_last_and_self_is_ignored():
    assert capacity_rule(1, True, 20.0, FORMATION, [(2, True, NAN, FORMATION)], 1) is True
    assert capacity_rule(1, True, NAN, FORMATION, [], 1) is False
    # A copy of this UAV's own message among the peers is ignored.
    assert capacity_rule(1, True, 2.0, FORMATION, [(1, True, 2.0, FORMATION)], 1) is True


def test_decision_core_switches_only_inside_the_gate_and_latches():
    cfg = DecisionConfig(max_encirclers=1, switch_distance_m=5.0, target_timeout_s=2.0)
    core = DecisionCore(1, cfg)
    d1 = core.step(10.0, 1, 10.0, 8.0, True, [])
    assert d1.tactic == FORMATION and d1.wins and not d1.gate_open and d1.tactic_since_s == 0.0
    d2 = core.step(10.5, 1, 10.5, 4.9, True, [])
    assert d2.tactic == ENCIRCLEMENT and d2.changed and d2.tactic_since_s == 10.5
    assert d2.latched_target_id == 1
    # The wish may drop and a nearer newcomer may appear: the latch holds.
    d3 = core.step(11.0, 1, 11.0, 1.0, False, [(2, True, 0.2, FORMATION)])
    assert d3.tactic == ENCIRCLEMENT and not d3.changed and d3.tactic_since_s == 10.5
    # Packets stop: the latch holds within the timeout, then releases.
    d4 = core.step(12.9, 0, None, NAN, False, [])
    assert d4.tactic == ENCIRCLEMENT
    d5 = core.step(13.5, 0, None, NAN, False, [])
    assert d5.tactic == FORMATION and d5.changed and d5.tactic_since_s == 13.5


def test_decision_core_releases_on_a_stale_estimate():
    core = DecisionCore(1, DecisionConfig(target_timeout_s=2.0))
    core.step(1.0, 1, 1.0, 2.0, True, [])
    assert core.tactic == ENCIRCLEMENT
    assert core.step(2.5, 1, 1.0, 2.0, True, []).tactic == ENCIRCLEMENT
    out = core.step(3.5, 1, 1.0, 2.0, True, [])  # the newest estimate is 2.5 s old
    assert out.tactic == FORMATION and not out.target_known


def test_decision_core_loses_to_a_latched_peer_and_to_a_nearer_wishing_peer():
    core = DecisionCore(2, DecisionConfig(max_encirclers=1))
    assert core.step(1.0, 1, 1.0, 0.5, True, [(1, True, 1.0, ENCIRCLEMENT)]).tactic == FORMATION
    assert core.step(1.5, 1, 1.5, 4.0, True, [(1, True, 3.0, FORMATION)]).tactic == FORMATION
    assert core.step(2.0, 1, 2.0, 4.0, True, [(1, False, 3.0, FORMATION)]).tactic == ENCIRCLEMENT


def test_decision_core_relatches_after_a_restart_before_any_packet():
    cfg = DecisionConfig(target_timeout_s=2.0)
    core = DecisionCore(1, cfg, tactic=ENCIRCLEMENT, tactic_since_s=75.0, now_s=100.0)
    # No packet yet: the restart must not un-latch.
    out = core.step(100.5, 0, None, NAN, False, [(2, True, 0.5, FORMATION)])
    assert out.tactic == ENCIRCLEMENT and out.tactic_since_s == 75.0
    # The target becomes known: it is adopted and the latch is kept.
    out = core.step(101.0, 3, 101.0, 1.0, False, [])
    assert out.tactic == ENCIRCLEMENT and out.latched_target_id == 3
    # Without any packet for longer than the timeout the latch releases.
    lone = DecisionCore(1, cfg, tactic=ENCIRCLEMENT, tactic_since_s=75.0, now_s=100.0)
    assert lone.step(102.5, 0, None, NAN, False, []).tactic == FORMATION


def test_decision_core_does_not_switch_without_a_target_or_a_wish():
    core = DecisionCore(1)
    assert core.step(1.0, 0, None, NAN, True, []).tactic == FORMATION
    assert core.step(1.5, 1, 1.5, 1.0, False, []).tactic == FORMATION
    assert core.tactic == FORMATION


def test_config_validation():
    with pytest.raises(ValueError, match='max_encirclers'):
        DecisionConfig(max_encirclers=-1)
    with pytest.raises(ValueError, match='target_timeout_s'):
        DecisionConfig(target_timeout_s=0.0)
    with pytest.raises(ValueError, match='tactic'):
        DecisionCore(1, tactic=7)
