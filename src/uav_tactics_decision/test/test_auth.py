"""Tests of the HMAC authentication of target packets (pure)."""

import dataclasses
import os
from pathlib import Path

import pytest
from uav_tactics_decision import auth


@pytest.fixture
def ring(tmp_path: Path) -> auth.KeyRing:
    return auth.make_key_file(tmp_path / 'keys.yaml', [1, 2, 3])


def _sensed(**kw: object) -> auth.SensedFields:
    base: dict[str, object] = {
        'sender_id': 1, 'boot_id': 1_700_000_000_000_000_000, 'seq': 7, 'target_id': 1,
        'stamp_sec': 12, 'stamp_nanosec': 500_000_000, 'frame_id': 'world',
        'position_m': (20.0, 2.0, 0.0), 'velocity_mps': (0.0, 0.05, 0.0), 'threat': 0.2,
        'importance': 0.9}
    base.update(kw)
    return auth.SensedFields(**base)  # type: ignore[arg-type]


def test_a_signed_packet_relayed_through_two_hops_verifies(ring: auth.KeyRing) -> None:
    fields = _sensed()
    tag = auth.sender_tag(ring, fields)
    assert len(tag) == auth.TAG_BYTES
    # hop 0 (sender), hop 1 (UAV2), hop 2 (UAV3): each copy carries its relay's tag.
    for relay_id, hops, pos in ((1, 0, (0.0, 2.0, 1.0)), (2, 1, (0.0, 0.0, 1.0)),
                                (3, 2, (0.0, -2.0, 1.0))):
        relay = auth.RelayFields(relay_id=relay_id, hops=hops, relay_position_m=pos)
        rtag = auth.relay_tag(ring, relay, tag)
        assert auth.verify_sender(ring, fields, 'uav1', tag) is None
        assert auth.verify_relay(ring, relay, tag, rtag) is None


def test_a_forged_sensed_field_is_rejected(ring: auth.KeyRing) -> None:
    tag = auth.sender_tag(ring, _sensed())
    for change in ({'position_m': (21.0, 2.0, 0.0)}, {'threat': 0.1}, {'seq': 8},
                   {'boot_id': 1}, {'stamp_sec': 13}, {'frame_id': 'map'}, {'target_id': 2}):
        assert auth.verify_sender(ring, _sensed(**change), 'uav1', tag) == 'bad_tag', change


def test_a_forged_relay_copy_cannot_stretch_radius_or_hop_limit(ring: auth.KeyRing) -> None:
    tag = auth.sender_tag(ring, _sensed())
    honest = auth.RelayFields(relay_id=2, hops=1, relay_position_m=(0.0, 0.0, 1.0))
    rtag = auth.relay_tag(ring, honest, tag)
    moved = dataclasses.replace(honest, relay_position_m=(30.0, 0.0, 1.0))
    fewer_hops = dataclasses.replace(honest, hops=0)
    other_relay = dataclasses.replace(honest, relay_id=3)
    assert auth.verify_relay(ring, moved, tag, rtag) == 'bad_relay_tag'
    assert auth.verify_relay(ring, fewer_hops, tag, rtag) == 'bad_relay_tag'
    assert auth.verify_relay(ring, other_relay, tag, rtag) == 'bad_relay_tag'
    # A relay tag bound to another packet's sender tag does not transfer.
    other_tag = auth.sender_tag(ring, _sensed(seq=99))
    assert auth.verify_relay(ring, honest, other_tag, rtag) == 'bad_relay_tag'


def test_unsigned_and_unknown_key_packets_are_rejected(ring: auth.KeyRing,
                                                       tmp_path: Path) -> None:
    fields = _sensed()
    assert auth.verify_sender(ring, fields, '', b'') == 'unsigned'
    assert auth.verify_sender(ring, _sensed(sender_id=9), 'uav9', b'x' * 32) == 'unknown_key'
    # The key id must be the sender's own: UAV2's key cannot vouch for UAV1's sensing.
    tag2 = auth.sender_tag(ring, _sensed(sender_id=2))
    assert auth.verify_sender(ring, fields, 'uav2', tag2) == 'unknown_key'
    relay = auth.RelayFields(relay_id=1, hops=0, relay_position_m=(0.0, 2.0, 1.0))
    assert auth.verify_relay(ring, relay, b'', b'') == 'unsigned'
    # A forger with another key ring fails.
    other = auth.make_key_file(tmp_path / 'other.yaml', [1, 2, 3])
    forged = auth.sender_tag(other, fields)
    assert auth.verify_sender(ring, fields, 'uav1', forged) == 'bad_tag'


def test_non_finite_fields_are_never_signed_or_accepted(ring: auth.KeyRing) -> None:
    with pytest.raises(ValueError):
        auth.sender_tag(ring, _sensed(threat=float('nan')))
    tag = auth.sender_tag(ring, _sensed())
    assert auth.verify_sender(ring, _sensed(position_m=(float('inf'), 0.0, 0.0)), 'uav1',
                              tag) == 'bad_tag'


def test_key_file_must_be_owner_only(tmp_path: Path) -> None:
    path = tmp_path / 'keys.yaml'
    auth.make_key_file(path, [1])
    assert (os.stat(path).st_mode & 0o777) == 0o600
    os.chmod(path, 0o644)
    with pytest.raises(auth.AuthError, match='owner only'):
        auth.load_keys(path)


@pytest.mark.parametrize('text,needle', [
    ('format_version: 2\nkeys: {uav1: ' + '00' * 32 + '}\n', 'format_version'),
    ('format_version: 1\nkeys: {}\n', 'keys'),
    ('format_version: 1\nkeys: {robot1: ' + '00' * 32 + '}\n', 'keys.robot1'),
    ('format_version: 1\nkeys: {uav1: zz}\n', 'keys.uav1'),
    ('format_version: 1\nkeys: {uav1: abcd}\n', 'keys.uav1'),
    ('format_version: 1\nkeys: {uav1: ' + '00' * 32 + '}\nextra: 1\n', 'extra'),
    ('[1, 2', 'YAML'),
])
def test_bad_key_files_name_the_file_and_key(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / 'keys.yaml'
    path.write_text(text, encoding='utf-8')
    os.chmod(path, 0o600)
    with pytest.raises(auth.AuthError) as info:
        auth.load_keys(path)
    assert str(path) in str(info.value) and needle in str(info.value)
