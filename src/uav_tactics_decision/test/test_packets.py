"""Tests of the pure target packet logic: acceptance, relaying, estimates, velocity, faults."""

import dataclasses
import math

import pytest

from uav_tactics_decision.packets import (
    ACCEPTED, DUPLICATE, OUT_OF_RANGE, OWN_COPY, Packet, PacketConfig, PacketFilter,
    PacketSender, ReceiveFaultConfig, ReceiveFaultInjector, REJECT_CAUSES, REJECTED,
    TargetEstimates, VelocityEstimator)

NAN = math.nan
NS = 1_000_000_000
ORIGIN = (0.0, 0.0, 1.0)


def _config(self_id: int = 2, **kwargs) -> PacketConfig:
    values = {'uav_ids': (1, 2, 3), 'target_ids': (1,), 'communication_radius_m': 50.0,
              'hop_limit': 3, 'target_timeout_s': 5.0, 'future_tolerance_s': 1.0}
    values.update(kwargs)
    return PacketConfig(self_id=self_id, **values)


def _packet(stamp_s: float = 10.0, **kwargs) -> Packet:
    values = {'stamp_ns': round(stamp_s * 1e9),
              'sender_id': 1, 'boot_id': 1000, 'seq': 1, 'relay_id': 1, 'hops': 0,
              'target_id': 1, 'position_m': (20.0, 2.0, 0.0),
              'velocity_mps': (0.0, 0.0, 0.0), 'relay_position_m': (0.0, 0.0, 1.0),
              'threat': 0.2, 'importance': 0.9}
    values.update(kwargs)
    return Packet(**values)


def test_radius_40_m_accepted_60_m_out_of_range():
    f = PacketFilter(_config())
    near = f.receive(_packet(relay_position_m=(40.0, 0.0, 1.0)), ORIGIN, 10.0)
    assert near.verdict == ACCEPTED and near.cause == ''
    far = f.receive(_packet(seq=2, relay_position_m=(60.0, 0.0, 1.0)), ORIGIN, 10.0)
    assert far.verdict == OUT_OF_RANGE and far.relay is None
    # The radius is horizontal: 40 m away in x-y and 100 m up is still within 50 m.
    high = f.receive(_packet(seq=3, relay_position_m=(30.0, 26.0, 100.0)), ORIGIN, 10.0)
    assert high.verdict == ACCEPTED


def test_accepted_copy_is_relayed_once_with_own_position_and_one_more_hop():
    f = PacketFilter(_config())
    first = f.receive(_packet(), (5.0, 6.0, 1.5), 10.0)
    assert first.verdict == ACCEPTED
    relay = first.relay
    assert relay is not None
    assert (relay.relay_id, relay.hops, relay.relay_position_m) == (2, 1, (5.0, 6.0, 1.5))
    assert relay.key == (1, 1000, 1) and relay.position_m == (20.0, 2.0, 0.0)
    again = f.receive(_packet(), (5.0, 6.0, 1.5), 10.1)
    assert again.verdict == DUPLICATE and again.relay is None
    # A copy relayed by UAV3 of the same packet is a duplicate too.
    via3 = f.receive(_packet(relay_id=3, hops=1), (5.0, 6.0, 1.5), 10.1)
    assert via3.verdict == DUPLICATE


def test_hop_limit():
    f = PacketFilter(_config(hop_limit=2))
    at_limit = f.receive(_packet(relay_id=3, hops=2), ORIGIN, 10.0)
    assert at_limit.verdict == ACCEPTED and at_limit.relay is None
    below = f.receive(_packet(seq=2, relay_id=3, hops=1), ORIGIN, 10.0)
    assert below.verdict == ACCEPTED and below.relay is not None and below.relay.hops == 2
    over = f.receive(_packet(seq=3, relay_id=3, hops=3), ORIGIN, 10.0)
    assert (over.verdict, over.cause) == (REJECTED, 'bad_hops')
    zero = PacketFilter(_config(hop_limit=0)).receive(_packet(), ORIGIN, 10.0)
    assert zero.verdict == ACCEPTED and zero.relay is None


@pytest.mark.parametrize(('fields', 'cause'), [
    ({'frame_id': 'map'}, 'wrong_frame'),
    ({'position_m': (NAN, 2.0, 0.0)}, 'non_finite'),
    ({'velocity_mps': (0.0, math.inf, 0.0)}, 'non_finite'),
    ({'relay_position_m': (0.0, 0.0, NAN)}, 'non_finite'),
    ({'threat': NAN}, 'non_finite'),
    ({'importance': -math.inf}, 'non_finite'),
    ({'threat': 1.2}, 'threat_out_of_range'),
    ({'threat': -0.01}, 'threat_out_of_range'),
    ({'importance': 1.0001}, 'importance_out_of_range'),
    ({'sender_id': 9, 'relay_id': 9}, 'unknown_sender'),
    ({'relay_id': 9, 'hops': 1}, 'unknown_relay'),
    ({'target_id': 0}, 'unknown_target'),
    ({'target_id': 7}, 'unknown_target'),
    ({'relay_id': 3, 'hops': 0}, 'bad_hops'),
    ({'relay_id': 1, 'hops': 1}, 'bad_hops'),
    ({'stamp_s': 11.5}, 'stamp_in_future'),
    ({'stamp_s': 4.9}, 'stale'),
])
def test_bad_packets_are_rejected_with_their_cause(fields, cause):
    assert cause in REJECT_CAUSES
    f = PacketFilter(_config())
    result = f.receive(_packet(**fields), ORIGIN, 10.0)
    assert (result.verdict, result.cause, result.relay) == (REJECTED, cause, None)
    # A rejected copy leaves no replay state: the well-formed packet with the same key is
    # accepted afterwards.
    assert f.receive(_packet(), ORIGIN, 10.0).verdict == ACCEPTED


def test_stamp_tolerance_edges():
    f = PacketFilter(_config())
    assert f.receive(_packet(stamp_s=11.0), ORIGIN, 10.0).verdict == ACCEPTED
    assert f.receive(_packet(seq=2, stamp_s=5.0), ORIGIN, 10.0).verdict == ACCEPTED


def test_seq_must_increase_within_a_boot_and_a_new_boot_starts_afresh():
    f = PacketFilter(_config())
    assert f.receive(_packet(seq=5), ORIGIN, 10.0).verdict == ACCEPTED
    assert f.receive(_packet(seq=5), ORIGIN, 10.0).verdict == DUPLICATE
    back = f.receive(_packet(seq=3), ORIGIN, 10.0)
    assert (back.verdict, back.cause) == (REJECTED, 'seq_not_increasing')
    assert f.receive(_packet(seq=6), ORIGIN, 10.0).verdict == ACCEPTED
    # The sender restarted: a new boot_id with seq 1 is accepted.
    assert f.receive(_packet(boot_id=2000, seq=1), ORIGIN, 10.0).verdict == ACCEPTED
    # The old boot's state is kept: an old-boot seq below its newest is still rejected.
    assert f.receive(_packet(seq=4), ORIGIN, 10.0).cause == 'seq_not_increasing'
    # Replay state is per sender: UAV3's seq 1 is new.
    assert f.receive(_packet(sender_id=3, relay_id=3, seq=1), ORIGIN, 10.0).verdict == ACCEPTED


def test_boots_per_sender_are_bounded():
    f = PacketFilter(_config(boots_per_sender=2))
    for boot in (1, 2, 3):
        assert f.receive(_packet(boot_id=boot, seq=9), ORIGIN, 10.0).verdict == ACCEPTED
    # Boot 1 was evicted: its seq 9 looks new again (memory stays bounded).
    assert f.receive(_packet(boot_id=1, seq=9), ORIGIN, 10.0).verdict == ACCEPTED
    assert f.receive(_packet(boot_id=3, seq=9), ORIGIN, 10.0).verdict == DUPLICATE


def test_own_copies_are_not_accepted_and_relayed_back_copies_are_duplicates():
    sender = PacketSender(2, boot_id=77, packet_period_s=0.5)
    f = PacketFilter(_config(self_id=2))
    own = sender.make(1, 10_000_000_000, (20.0, 2.0, 0.0), (0.0, 0.0, 0.0), ORIGIN, 0.2, 0.9)
    f.record_own(own)
    assert f.receive(own, ORIGIN, 10.0).verdict == OWN_COPY
    back = own.relayed(3, (1.0, 1.0, 1.0))
    assert f.receive(back, ORIGIN, 10.0).verdict == DUPLICATE
    # A copy of this UAV's earlier boot is not taken as news about itself.
    old = dataclasses.replace(back, boot_id=1, seq=1)
    assert f.receive(old, ORIGIN, 10.0).verdict == OWN_COPY


def test_verifier_hook_rejects_before_replay_state():
    f = PacketFilter(_config(), verifier=lambda p: 'bad_tag' if p.seq == 1 else None)
    assert f.receive(_packet(), ORIGIN, 10.0).cause == 'bad_tag'
    assert f.receive(_packet(seq=2), ORIGIN, 10.0).verdict == ACCEPTED


def test_three_uav_chain_delivers_once():
    # UAV1 at 0 m, UAV2 at 40 m, UAV3 at 80 m, radius 50 m: UAV3 hears only UAV2.
    positions = {1: (0.0, 0.0, 1.0), 2: (40.0, 0.0, 1.0), 3: (80.0, 0.0, 1.0)}
    filters = {i: PacketFilter(_config(self_id=i)) for i in positions}
    sender = PacketSender(1, boot_id=5, packet_period_s=0.5)
    first = sender.make(1, 10_000_000_000, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0), positions[1],
                        0.2, 0.9)
    filters[1].record_own(first)
    accepted = dict.fromkeys(positions, 0)
    queue = [first]
    delivered = 0
    while queue:
        copy = queue.pop(0)
        for i, f in filters.items():
            delivered += 1
            result = f.receive(copy, positions[i], 10.0)
            if result.verdict == ACCEPTED:
                accepted[i] += 1
            if result.relay is not None:
                queue.append(result.relay)
    assert accepted == {1: 0, 2: 1, 3: 1}
    assert delivered == 3 * 3  # UAV1's copy, UAV2's relay, UAV3's relay; nothing more


def test_config_validation():
    with pytest.raises(ValueError, match='self_id 4 is not in uav_ids'):
        PacketConfig(self_id=4, uav_ids=(1, 2), target_ids=(1,))
    with pytest.raises(ValueError, match='communication_radius_m must be finite and > 0'):
        _config(communication_radius_m=0.0)
    with pytest.raises(ValueError, match='hop_limit must be an integer in'):
        _config(hop_limit=300)


def test_sender_schedule_and_seq():
    s = PacketSender(1, boot_id=123, packet_period_s=0.5)
    assert s.due(1, True, 0.0)
    p1 = s.make(1, 0, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0), ORIGIN, 0.2, 0.9)
    assert not s.due(1, True, 0.48)
    # Tick stamps from integer ticks: 25 * 0.02 is 0.5 up to rounding.
    assert s.due(1, True, 25 * 0.02)
    p2 = s.make(1, 500_000_000, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0), ORIGIN, 0.2, 0.9)
    assert (p1.seq, p2.seq) == (1, 2) and p1.boot_id == 123 and p1.hops == 0
    assert p1.relay_id == p1.sender_id == 1
    # Leaving the sensing radius resets the schedule: re-entering sends at once.
    assert not s.due(1, False, 0.6)
    assert s.due(1, True, 0.62)
    # Each target has its own schedule.
    assert s.due(2, True, 0.62)


def test_target_estimates_newest_wins_and_timeout():
    est = TargetEstimates(target_timeout_s=5.0)
    assert est.update(_packet(stamp_s=10.0, position_m=(1.0, 0.0, 0.0)))
    assert not est.update(_packet(stamp_s=9.0, position_m=(2.0, 0.0, 0.0)))
    assert est.get(1).position_m == (1.0, 0.0, 0.0)
    assert est.update(_packet(stamp_s=11.0, position_m=(3.0, 0.0, 0.0)))
    assert [e.position_m for e in est.known(16.0)] == [(3.0, 0.0, 0.0)]
    assert est.known(16.01) == []
    assert est.get(1) is None


def test_target_selection_prefers_latched_then_nearest():
    est = TargetEstimates(target_timeout_s=5.0)
    est.update(_packet(target_id=1, position_m=(10.0, 0.0, 0.0)))
    est.update(_packet(target_id=2, position_m=(3.0, 0.0, 0.0)))
    assert est.select(ORIGIN, 10.0).target_id == 2
    assert est.select(ORIGIN, 10.0, prefer_id=1).target_id == 1
    assert est.select(ORIGIN, 10.0, prefer_id=3).target_id == 2
    assert est.select(ORIGIN, 10.0, prefer_id=3, only_preferred=True) is None
    assert est.select(ORIGIN, 10.0, max_stamp_ns=9 * NS) is None
    assert TargetEstimates(1.0).select(ORIGIN, 0.0) is None


def test_lockstep_bounds_use_older_estimates_of_others_but_own_sensing_of_the_tick():
    est = TargetEstimates(target_timeout_s=5.0, own_id=2)
    est.update(_packet(stamp_s=9.5, position_m=(1.0, 0.0, 0.0)))           # from UAV1
    est.update(_packet(stamp_s=10.0, position_m=(2.0, 0.0, 0.0)))          # from UAV1, tick
    tick = 10 * NS
    assert est.select(ORIGIN, 10.0, others_before_ns=tick).position_m == (1.0, 0.0, 0.0)
    assert est.select(ORIGIN, 10.0).position_m == (2.0, 0.0, 0.0)
    est.update(_packet(stamp_s=10.0, sender_id=2, relay_id=2, position_m=(3.0, 0.0, 0.0)))
    assert est.select(ORIGIN, 10.0, others_before_ns=tick).position_m == (3.0, 0.0, 0.0)
    # The usable estimate times out on its own stamp.
    only_new = TargetEstimates(target_timeout_s=0.4, own_id=2)
    only_new.update(_packet(stamp_s=9.5))
    only_new.update(_packet(stamp_s=10.0))
    assert only_new.known(10.0, others_before_ns=tick) == []
    assert len(only_new.known(10.0)) == 1


def test_velocity_estimator():
    v = VelocityEstimator(window_s=1.0, min_span_s=0.1)
    assert v.velocity() == (0.0, 0.0, 0.0)
    for k in range(100):
        t = k * 0.02
        v.add(t, (20.0, 2.0 - 0.05 * t, 0.3))
    vx, vy, vz = v.velocity()
    assert vx == 0.0 and vz == 0.0
    assert vy == pytest.approx(-0.05, abs=1e-9)
    # Exactly stationary gives exactly zero.
    s = VelocityEstimator()
    for k in range(60):
        s.add(k * 0.02, (0.1 * 3, 20.0 / 3.0, 0.7))
    assert s.velocity() == (0.0, 0.0, 0.0)
    # Time going backwards resets the history.
    v.add(0.0, (0.0, 0.0, 0.0))
    assert v.velocity() == (0.0, 0.0, 0.0)


def test_fault_injector_loss_is_seeded_and_close_to_its_probability():
    def run(seed: int) -> list[int]:
        inj = ReceiveFaultInjector(ReceiveFaultConfig(loss_probability=0.3, seed=seed))
        kept = []
        for i in range(2000):
            inj.push(i, 0.0)
            kept += inj.pop_due(0.0)
        return kept

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    assert 0.25 < 1.0 - len(a) / 2000 < 0.35


def test_fault_injector_delay_and_window():
    inj = ReceiveFaultInjector(ReceiveFaultConfig(delay_s=0.2, start_s=1.0, duration_s=2.0))
    assert inj.push('before', 0.5) and inj.pop_due(0.5) == ['before']
    assert inj.push('a', 1.0) and inj.push('b', 1.1)
    assert inj.pop_due(1.19) == []
    assert inj.pop_due(1.2) == ['a']
    assert inj.pop_due(1.3) == ['b']
    assert inj.push('after', 3.0) and inj.pop_due(3.0) == ['after']
    assert inj.delayed == 2 and inj.dropped == 0
    off = ReceiveFaultInjector(ReceiveFaultConfig())
    assert not off.active(5.0)
    with pytest.raises(ValueError, match='loss_probability must be in'):
        ReceiveFaultConfig(loss_probability=1.5)
