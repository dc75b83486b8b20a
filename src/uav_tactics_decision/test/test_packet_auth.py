"""Pure tests of authenticated target packets through PacketFilter (packet_auth + packets)."""

import dataclasses
from pathlib import Path

import pytest
from uav_tactics_decision import auth
from uav_tactics_decision.packet_auth import PacketAuthenticator
from uav_tactics_decision.packets import (
    ACCEPTED, DUPLICATE, OUT_OF_RANGE, Packet, PacketConfig, PacketFilter, PacketSender,
    REJECT_CAUSES, REJECTED)

NS = 1_000_000_000
UAVS = (1, 2, 3)


@pytest.fixture
def ring(tmp_path: Path) -> auth.KeyRing:
    return auth.make_key_file(tmp_path / 'keys.yaml', list(UAVS))


def _filter(ring: auth.KeyRing, self_id: int, require: bool = True,
            hop_limit: int = 3) -> PacketFilter:
    a = PacketAuthenticator(ring, self_id, require=require)
    cfg = PacketConfig(self_id=self_id, uav_ids=UAVS, target_ids=(1,),
                       communication_radius_m=50.0, hop_limit=hop_limit)
    return PacketFilter(cfg, verifier=a.verify, relay_signer=a.relay_tag)


def _signed(ring: auth.KeyRing, seq: int = 1, t_s: float = 10.0) -> Packet:
    sender = PacketSender(1, boot_id=77, packet_period_s=0.5)
    for _ in range(seq - 1):
        sender.make(1, int(t_s * NS), (5.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.2, 0.9)
    packet = sender.make(1, int(t_s * NS), (5.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.0, 1.0),
                         0.2, 0.9)
    return PacketAuthenticator(ring, 1).sign(packet)


def test_new_causes_are_documented() -> None:
    for cause in ('unsigned', 'unknown_key', 'bad_tag', 'bad_relay_tag', 'replayed'):
        assert cause in REJECT_CAUSES


def test_signed_packet_relayed_through_two_hops_is_accepted(ring: auth.KeyRing) -> None:
    packet = _signed(ring)
    assert packet.key_id == 'uav1' and len(packet.tag) == len(packet.relay_tag) == 32
    uav2, uav3 = _filter(ring, 2), _filter(ring, 3)
    first = uav2.receive(packet, (40.0, 0.0, 1.0), 10.1)
    assert first.verdict == ACCEPTED and first.relay is not None
    relay = first.relay
    assert (relay.relay_id, relay.hops, relay.tag, relay.key_id) == (2, 1, packet.tag, 'uav1')
    assert relay.relay_tag and relay.relay_tag != packet.relay_tag
    # UAV3 at 80 m: the sender's own copy is out of range, UAV2's relay is in range.
    assert uav3.receive(packet, (80.0, 0.0, 1.0), 10.1).verdict == OUT_OF_RANGE
    second = uav3.receive(relay, (80.0, 0.0, 1.0), 10.1)
    assert second.verdict == ACCEPTED and second.relay is not None
    assert second.relay.hops == 2 and second.relay.relay_id == 3
    # UAV2 then hears UAV3's relay: a duplicate, not a replay (another relay's copy).
    assert uav2.receive(second.relay, (40.0, 0.0, 1.0), 10.2).verdict == DUPLICATE


def test_forged_relay_copies_are_rejected_before_replay_state(ring: auth.KeyRing) -> None:
    packet = _signed(ring)
    relay = _filter(ring, 2).receive(packet, (40.0, 0.0, 1.0), 10.1).relay
    assert relay is not None
    uav3 = _filter(ring, 3)
    moved = dataclasses.replace(relay, relay_position_m=(70.0, 0.0, 1.0))
    lowered = dataclasses.replace(_filter(ring, 3, hop_limit=3).receive(
        relay, (80.0, 0.0, 1.0), 10.1).relay, hops=1)
    stripped = dataclasses.replace(relay, relay_tag=b'')
    assert uav3.receive(moved, (80.0, 0.0, 1.0), 10.1) == (REJECTED, 'bad_relay_tag', None)
    uav1 = _filter(ring, 1)
    assert uav1.receive(lowered, (40.0, 0.0, 1.0), 10.1) == (REJECTED, 'bad_relay_tag', None)
    assert uav3.receive(stripped, (80.0, 0.0, 1.0), 10.1) == (REJECTED, 'unsigned', None)
    # The forgeries left no replay state: the genuine copy is still accepted afterwards.
    assert uav3.receive(relay, (80.0, 0.0, 1.0), 10.1).verdict == ACCEPTED


def test_forged_unsigned_replayed_and_stale_packets_are_rejected(ring: auth.KeyRing,
                                                                 tmp_path: Path) -> None:
    uav2 = _filter(ring, 2)
    own = (1.0, 0.0, 1.0)
    packet = _signed(ring, seq=1)
    attacker = auth.make_key_file(tmp_path / 'attacker.yaml', list(UAVS))
    forged = PacketAuthenticator(attacker, 1).sign(dataclasses.replace(
        packet, key_id='', tag=b'', relay_tag=b''))
    moved = dataclasses.replace(packet, position_m=(9.0, 0.0, 0.0))
    unsigned = dataclasses.replace(packet, key_id='', tag=b'', relay_tag=b'')
    wrong_key = dataclasses.replace(packet, key_id='uav2')
    assert uav2.receive(forged, own, 10.1) == (REJECTED, 'bad_tag', None)
    assert uav2.receive(moved, own, 10.1) == (REJECTED, 'bad_tag', None)
    assert uav2.receive(unsigned, own, 10.1) == (REJECTED, 'unsigned', None)
    assert uav2.receive(wrong_key, own, 10.1) == (REJECTED, 'unknown_key', None)
    assert uav2.receive(packet, own, 10.1).verdict == ACCEPTED
    assert uav2.receive(packet, own, 10.2) == (REJECTED, 'replayed', None)
    # A genuine packet replayed after its stamp window.
    late = _signed(ring, seq=2, t_s=10.0)
    assert uav2.receive(late, own, 16.0) == (REJECTED, 'stale', None)


def test_without_require_unsigned_is_accepted_but_tags_are_checked(ring: auth.KeyRing) -> None:
    uav2 = _filter(ring, 2, require=False)
    packet = _signed(ring)
    unsigned = dataclasses.replace(packet, key_id='', tag=b'', relay_tag=b'', seq=5)
    result = uav2.receive(unsigned, (1.0, 0.0, 1.0), 10.1)
    assert result.verdict == ACCEPTED and result.relay is not None
    assert result.relay.relay_tag == b'' and result.relay.tag == b''  # stays unsigned
    assert uav2.receive(dataclasses.replace(packet, threat=0.3), (1.0, 0.0, 1.0),
                        10.1) == (REJECTED, 'bad_tag', None)


def test_relay_without_signer_clears_the_relay_tag(ring: auth.KeyRing) -> None:
    packet = _signed(ring)
    copy = packet.relayed(2, (40.0, 0.0, 1.0))
    assert copy.relay_tag == b'' and copy.tag == packet.tag


def test_authenticator_needs_its_own_key_and_signs_only_own_copies(ring: auth.KeyRing) -> None:
    with pytest.raises(ValueError, match='no key uav9'):
        PacketAuthenticator(ring, 9)
    packet = _signed(ring)
    with pytest.raises(ValueError, match='own copy'):
        PacketAuthenticator(ring, 2).sign(packet)
    with pytest.raises(ValueError, match='finite'):
        PacketAuthenticator(ring, 1).sign(dataclasses.replace(packet, threat=float('nan')))
    # A hand-made packet outside the wire types is a bad tag, never an exception.
    huge = dataclasses.replace(packet, stamp_ns=2**40 * NS)
    assert PacketAuthenticator(ring, 2).verify(huge) == 'bad_tag'
