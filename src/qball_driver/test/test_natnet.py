"""Tests of the pure NatNet parser against real captures, hand-made 4.x fixtures and fuzzing."""

import csv
import json
import math
import os
from pathlib import Path
import struct

from hypothesis import given, HealthCheck, settings, strategies as st
import pytest
from qball_driver import natnet
from qball_driver.natnet import (
    AssetDescription, CameraDescription, DeviceDescription, ForcePlateDescription, FrameOfData,
    MarkerSetDescription, ModelDefinitions, NatNetProtocolError, parse_frame, parse_model_def,
    parse_packet, parse_server_info, RigidBodyDescription, ServerInfo, SkeletonDescription,
    UnknownDescription, Version)

LOCAL_FIXTURES = Path(__file__).resolve().parent / 'fixtures'
# Examples per fuzz test: 300 by default, 10,000 in the full tier, or UAV_TACTICS_FUZZ_EXAMPLES.
FUZZ_EXAMPLES = int(os.environ.get(
    'UAV_TACTICS_FUZZ_EXAMPLES', '10000' if os.environ.get('UAV_TACTICS_FULL') == '1' else '300'))


def natnet_fixtures() -> Path:
    """Return shared/fixtures/natnet ($UAV_TACTICS_SHARED or ../shared beside the checkout)."""
    env = os.environ.get('UAV_TACTICS_SHARED')
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[3] / '..' / 'shared')
    for candidate in candidates:
        root = candidate / 'fixtures' / 'natnet'
        if (root / 'EXPECTED.json').is_file():
            return root.resolve()
    pytest.skip('shared NatNet fixtures not found: set UAV_TACTICS_SHARED or place shared/ '
                'beside the checkout')


def _shared_expected() -> dict:
    return json.loads((natnet_fixtures() / 'EXPECTED.json').read_text())


def _local_expected() -> dict:
    return json.loads((LOCAL_FIXTURES / 'natnet4_expected.json').read_text())


def _check_rigid_body(body: natnet.RigidBody, exp: dict) -> None:
    assert body.body_id == exp['id']
    # Exact equality: float32 on the wire, widened to double on both sides.
    assert list(body.position) == exp['pos']
    assert list(body.quaternion_xyzw) == exp['quat_xyzw']
    assert body.mean_error == exp['mean_error']
    if 'params' in exp:
        assert body.params == exp['params']
        assert body.tracking_valid is exp['tracking_valid']
    else:
        assert body.params is None  # NatNet 2.5: no params field on the wire
        assert body.tracking_valid is True
    assert body.n_markers_inline == exp.get('n_markers_inline', 0)


def _check_frame(frame: FrameOfData, exp: dict) -> None:
    assert frame.frame_number == exp['frame_number']
    assert [(m.name, len(m.markers)) for m in frame.markersets] == [
        (m['name'], m['n_markers']) for m in exp['markersets']]
    assert frame.n_markersets == len(exp['markersets'])
    assert frame.n_other_markers == exp['n_other_markers']
    assert len(frame.rigid_bodies) == len(exp['rigid_bodies'])
    for body, body_exp in zip(frame.rigid_bodies, exp['rigid_bodies']):
        _check_rigid_body(body, body_exp)
    assert [(s.skeleton_id, len(s.bones), s.bones[0].body_id) for s in frame.skeletons] == [
        (s['id'], s['n_bones'], s['first_bone_id']) for s in exp['skeletons']]
    assert [(m.model_id, m.marker_id, m.params) for m in frame.labeled_markers] == [
        (m['model_id'], m['marker_id'], m['params']) for m in exp['labeled_markers']]
    for marker, marker_exp in zip(frame.labeled_markers, exp['labeled_markers']):
        if 'residual' in marker_exp:
            assert marker.residual == marker_exp['residual']
    assert frame.n_force_plates == exp['n_force_plates']
    assert frame.n_devices == exp['n_devices']
    assert frame.latency == exp.get('latency')
    assert frame.timecode == exp['timecode']
    assert frame.timecode_sub == exp['timecode_sub']
    assert frame.timestamp_s == exp.get('timestamp')
    assert frame.stamp_camera_mid_exposure == exp.get('stamp_mid_exposure')
    assert frame.stamp_data_received == exp.get('stamp_data_received')
    assert frame.stamp_transmit == exp.get('stamp_transmit')
    assert frame.params == exp.get('params')
    assert frame.is_recording is exp.get('is_recording', False)
    assert frame.tracked_models_changed is exp.get('tracked_models_changed', False)
    assert frame.trailing.hex() == exp['trailing_after_params_hex']


def _check_modeldef(defs: ModelDefinitions, exp: list[dict]) -> None:
    assert len(defs.descriptions) == len(exp)
    for desc, desc_exp in zip(defs.descriptions, exp):
        kind = desc_exp['type']
        if kind == 'markerset':
            assert isinstance(desc, MarkerSetDescription)
            assert (desc.name, len(desc.marker_names)) == (desc_exp['name'],
                                                           desc_exp['n_markers'])
        elif kind == 'rigidbody':
            assert isinstance(desc, RigidBodyDescription)
            assert (desc.name, desc.body_id, desc.parent_id) == (
                desc_exp['name'], desc_exp['id'], desc_exp['parent_id'])
            assert len(desc.marker_offsets) == desc_exp.get('n_marker_offsets', 0)
            assert len(desc.marker_active_labels) == desc_exp.get('n_marker_offsets', 0)
            if 'marker_names' in desc_exp:
                assert list(desc.marker_names) == desc_exp['marker_names']
            if 'quat_xyzw' in desc_exp:
                expected_quat = desc_exp['quat_xyzw']
                assert (None if desc.quaternion_xyzw is None
                        else list(desc.quaternion_xyzw)) == expected_quat
        elif kind == 'skeleton':
            assert isinstance(desc, SkeletonDescription)
            assert (desc.name, desc.skeleton_id, len(desc.bones)) == (
                desc_exp['name'], desc_exp['id'], desc_exp['n_bones'])
        elif kind == 'camera':
            assert isinstance(desc, CameraDescription)
            assert desc.name == desc_exp['name']
            assert math.isclose(sum(q * q for q in desc.quaternion_xyzw), 1.0, rel_tol=1e-5)
        elif kind == 'forceplate':
            assert isinstance(desc, ForcePlateDescription)
            assert (desc.plate_id, desc.serial, list(desc.channel_names)) == (
                desc_exp['id'], desc_exp['serial'], desc_exp['channels'])
        elif kind == 'device':
            assert isinstance(desc, DeviceDescription)
            assert (desc.device_id, desc.name, desc.serial, list(desc.channel_names)) == (
                desc_exp['id'], desc_exp['name'], desc_exp['serial'], desc_exp['channels'])
        elif kind == 'asset':
            assert isinstance(desc, AssetDescription)
            assert (desc.name, desc.asset_id, len(desc.rigid_bodies), list(desc.marker_names)) \
                == (desc_exp['name'], desc_exp['id'], desc_exp['n_rigid_bodies'],
                    desc_exp['marker_names'])
        elif kind == 'unknown':
            assert desc == UnknownDescription(desc_exp['desc_type'], desc_exp['n_bytes'])
        else:  # pragma: no cover - a new kind in the expected file
            pytest.fail(f'unexpected description type {kind}')


def _shared_cases() -> list[str]:
    try:
        return sorted(_shared_expected())
    except pytest.skip.Exception:
        return []


@pytest.mark.parametrize('name', _shared_cases() or ['<shared fixtures absent>'])
def test_shared_fixture_decodes_to_expected(name: str) -> None:
    root = natnet_fixtures()
    exp = _shared_expected()[name]
    data = (root / name).read_bytes()
    assert len(data) == exp['file_bytes']
    version = Version.parse(exp['natnet_version_for_decoding'])
    packet = parse_packet(data, version)
    assert packet.message_id == exp['message_id']
    assert len(packet.payload) == exp['declared_payload_bytes']
    if 'frame' in exp:
        _check_frame(packet.message, exp['frame'])
    elif 'modeldef' in exp:
        _check_modeldef(packet.message, exp['modeldef'])
    elif 'server_info' in exp:
        info = packet.message
        exp_info = exp['server_info']
        assert isinstance(info, ServerInfo)
        assert info.app_name == exp_info['app_name']
        assert list(info.app_version.__dict__.values()) == exp_info['app_version']
        assert list(info.natnet_version.__dict__.values()) == exp_info['natnet_version']
        assert info.hires_clock_hz == exp_info.get('hires_clock_hz')
        assert info.data_port == exp_info.get('data_port')
        assert info.is_multicast == exp_info.get('multicast')
        assert info.multicast_address == exp_info.get('multicast_addr')
    elif 'connect' in exp:
        assert packet.message.name == exp['connect']['name']
        assert packet.message.version_a == Version(*exp['connect']['version_a'])
        assert packet.message.version_b == Version(*exp['connect']['version_b'])
    elif 'echo_request' in exp:
        assert packet.message == (exp['echo_request']['client_timestamp'],)
    elif 'echo_response' in exp:
        assert packet.message == (exp['echo_response']['request_timestamp'],
                                  exp['echo_response']['server_timestamp'])
    else:
        assert packet.message is None


def test_real_v3_frame_latency_matches_sample_client() -> None:
    root = natnet_fixtures() / 'mje-nz_python_natnet'
    info = parse_packet((root / 'serverinfo_packet_v3.bin').read_bytes()).message
    frame = parse_packet((root / 'mocapframe_packet_v3.bin').read_bytes(),
                         info.natnet_version).message
    # SampleClient printed "System latency : 5.50 ms" and "Software latency : 0.88 ms".
    assert frame.system_latency_s(info.hires_clock_hz) == pytest.approx(5.495e-3, abs=1e-6)
    assert frame.software_latency_s(info.hires_clock_hz) == pytest.approx(0.880e-3, abs=1e-6)
    assert frame.system_latency_s(None) is None


def test_occluded_and_untracked_cases() -> None:
    root = natnet_fixtures() / 'mje-nz_python_natnet'
    occluded = parse_packet((root / 'mocapframe_packet_occluded_v3.bin').read_bytes(),
                            Version(3, 0)).message
    body = occluded.rigid_body(7)
    assert body is not None and body.tracking_valid  # the solver still tracks the body
    assert occluded.labeled_markers[0].params & 0x01  # marker 2 occluded
    assert occluded.rigid_body(2) is None
    untracked = parse_packet((root / 'mocapframe_packet_v2.bin').read_bytes(),
                             Version(2, 10)).message
    assert untracked.rigid_body(1).tracking_valid is False
    assert untracked.rigid_body(1).params == 0


def _traffic_rows() -> tuple[list[dict], list[dict]]:
    root = natnet_fixtures() / 'mje-nz_python_natnet' / 'derived'
    packets = [json.loads(line) for line in
               (root / 'traffic_udp_packets.jsonl').read_text().splitlines() if line.strip()]
    with (root / 'traffic_rigid_bodies_expected.csv').open(newline='') as f:
        rows = list(csv.DictReader(f))
    return packets, rows


def test_all_518_captured_frames_match_expected_csv() -> None:
    packets, rows = _traffic_rows()
    by_index = {p['index']: p for p in packets}
    version = None
    for p in packets:  # the version comes from the server info of the session
        if p['message_id'] == natnet.NAT_SERVERINFO:
            version = parse_packet(bytes.fromhex(p['packet_hex'])).message.natnet_version
            break
    assert version == Version(3, 0, 0, 0)
    assert len(rows) == 518
    n_frames = sum(1 for p in packets if p['message_id'] == natnet.NAT_FRAMEOFDATA)
    assert n_frames == 518
    for row in rows:
        frame = parse_packet(bytes.fromhex(by_index[int(row['pcap_index'])]['packet_hex']),
                             version).message
        assert frame.frame_number == int(row['frame_number'])
        assert frame.timestamp_s == float(row['motive_timestamp_s'])
        assert len(frame.rigid_bodies) == 1
        body = frame.rigid_bodies[0]
        assert body.body_id == int(row['rb_id'])
        assert body.position == (float(row['x']), float(row['y']), float(row['z']))
        assert body.quaternion_xyzw == (float(row['qx']), float(row['qy']), float(row['qz']),
                                        float(row['qw']))
        assert body.mean_error == float(row['mean_error'])
        assert body.params == int(row['params'])
        assert body.tracking_valid is (row['tracking_valid'] == '1')


def test_every_captured_packet_parses_or_is_skipped_cleanly() -> None:
    packets, _ = _traffic_rows()
    ids = set()
    for p in packets:
        packet = parse_packet(bytes.fromhex(p['packet_hex']), Version(3, 0))
        ids.add(packet.message_id)
    assert {0, 1, 2, 3, 4, 5, 7, 12, 13, 14, 100} <= ids


@pytest.mark.parametrize('name', sorted(_local_expected()))
@pytest.mark.parametrize('skip', [False, True])
def test_hand_made_4x_fixture(name: str, skip: bool) -> None:
    exp = _local_expected()[name]
    data = (LOCAL_FIXTURES / name).read_bytes()
    assert len(data) == exp['file_bytes']
    version = Version.parse(exp['natnet_version'])
    packet = parse_packet(data, version, skip_unneeded=skip)
    assert packet.message_id == exp['message_id']
    if 'frame' in exp:
        frame = packet.message
        fexp = dict(exp['frame'])
        assert frame.precision_timestamp_secs == fexp['precision_timestamp_secs']
        assert frame.precision_timestamp_frac_secs == fexp['precision_timestamp_frac_secs']
        assert frame.n_assets == fexp['n_assets']
        assert frame.system_latency_s(10_000_000) == pytest.approx(
            fexp['system_latency_s_at_10MHz'], abs=1e-12)
        assert frame.software_latency_s(10_000_000) == pytest.approx(
            fexp['software_latency_s_at_10MHz'], abs=1e-12)
        if skip and version.at_least(4, 1):
            assert frame.sections_skipped
            assert frame.markersets == () and frame.labeled_markers == ()
            assert frame.n_markersets == 2 and frame.n_labeled_markers == 2
            assert len(frame.rigid_bodies) == 3
            for body, body_exp in zip(frame.rigid_bodies, fexp['rigid_bodies']):
                _check_rigid_body(body, body_exp)
            assert frame.params == fexp['params']
            assert frame.trailing.hex() == fexp['trailing_after_params_hex']
        else:
            assert not frame.sections_skipped
            _check_frame(frame, fexp)
        untracked = frame.rigid_body(11)
        assert untracked is not None and not untracked.tracking_valid
    elif 'modeldef' in exp:
        _check_modeldef(packet.message, exp['modeldef'])
        assert {str(k): v for k, v in packet.message.rigid_body_names().items()} == \
            exp['rigid_body_names']
    else:
        info = packet.message
        assert info.natnet_version == Version.parse(exp['natnet_version'])
        assert info.hires_clock_hz == exp['server_info']['hires_clock_hz']
        assert info.is_multicast is False


def test_40_frame_is_not_read_with_precision_timestamps() -> None:
    # The SDK 4.1 Python sample reads precision timestamps for any major >= 4 (NATNET.md 1.6).
    data = (LOCAL_FIXTURES / 'natnet40_frame.bin').read_bytes()
    frame = parse_packet(data, Version(4, 0)).message
    assert frame.precision_timestamp_secs is None
    assert frame.params == 0x02
    with pytest.raises(NatNetProtocolError):
        parse_packet(data, Version(4, 1))


def test_41_frame_with_wrong_section_size_is_rejected() -> None:
    data = bytearray((LOCAL_FIXTURES / 'natnet41_frame.bin').read_bytes())
    # Byte count of the marker-set section sits after frame number and count (payload 8..12).
    struct.pack_into('<i', data, 4 + 8, struct.unpack_from('<i', data, 4 + 8)[0] + 1)
    with pytest.raises(NatNetProtocolError) as err:
        parse_packet(bytes(data), Version(4, 1))
    assert err.value.offset >= 0
    struct.pack_into('<i', data, 4 + 8, 10_000)
    with pytest.raises(NatNetProtocolError, match='does not fit'):
        parse_packet(bytes(data), Version(4, 1), skip_unneeded=True)


def test_42_modeldef_misparsed_as_41_raises() -> None:
    data = (LOCAL_FIXTURES / 'natnet42_modeldef.bin').read_bytes()
    with pytest.raises(NatNetProtocolError):
        parse_packet(data, Version(4, 1))


def test_version_semantics() -> None:
    assert Version(4, 1, 0, 1) > Version(4, 1)
    assert Version.parse('4.1') == Version(4, 1, 0, 0)
    assert Version(0, 0).at_least(4, 2)  # 0.0 = latest
    assert not Version(4, 0).at_least(4, 1)
    assert Version(3, 1).at_least(3, 0)
    assert str(Version(3, 0)) == '3.0.0.0'
    with pytest.raises(ValueError, match='major.minor'):
        Version.parse('four')


def test_trailing_bytes_other_than_0_or_4_are_rejected() -> None:
    root = natnet_fixtures() / 'mje-nz_python_natnet'
    payload = (root / 'mocapframe_packet_v3.bin').read_bytes()[4:]
    parse_frame(payload[:-4], Version(3, 0))  # no end tag: accepted
    with pytest.raises(NatNetProtocolError, match='unexpected bytes') as err:
        parse_frame(payload + b'\0\0', Version(3, 0))
    assert err.value.offset == len(payload) - 4
    with pytest.raises(NatNetProtocolError, match='truncated'):
        parse_frame(payload[:-6], Version(3, 0))


def test_header_errors_carry_offsets() -> None:
    with pytest.raises(NatNetProtocolError) as err:
        parse_packet(b'\x07')
    assert err.value.offset == 0
    with pytest.raises(NatNetProtocolError) as err:
        parse_packet(struct.pack('<HH', 7, 10) + b'\0' * 4)
    assert err.value.offset == 2
    with pytest.raises(NatNetProtocolError, match='version'):
        parse_packet(struct.pack('<HH', 7, 4) + b'\0' * 4, None)
    with pytest.raises(NatNetProtocolError, match='count'):
        parse_frame(struct.pack('<ii', 1, 1_000_000), Version(3, 0))
    with pytest.raises(NatNetProtocolError, match='negative'):
        parse_frame(struct.pack('<ii', 1, -1), Version(3, 0))
    assert isinstance(NatNetProtocolError('x', 3), ValueError)


def test_server_info_too_short() -> None:
    with pytest.raises(NatNetProtocolError):
        parse_server_info(b'Motive\0' + b'\0' * 100)


def test_unknown_description_before_41_raises() -> None:
    with pytest.raises(NatNetProtocolError, match='unknown description type 42'):
        parse_model_def(struct.pack('<ii', 1, 42) + b'\0' * 8, Version(3, 0))


# ---------------------------------------------------------------------------------------------
# Fuzzing: nothing but NatNetProtocolError, and always a bounded amount of work.

VERSIONS = [Version(2, 5), Version(2, 6), Version(2, 7), Version(2, 9), Version(2, 10),
            Version(2, 11), Version(3, 0), Version(3, 1), Version(4, 0), Version(4, 1),
            Version(4, 2), Version(0, 0)]


def _seed_packets() -> list[bytes]:
    seeds = [p.read_bytes() for p in sorted(LOCAL_FIXTURES.glob('*.bin'))]
    try:
        root = natnet_fixtures()
    except pytest.skip.Exception:
        return seeds
    return seeds + [p.read_bytes() for p in sorted(root.rglob('*.bin'))]


SEEDS = _seed_packets()
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=2000, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _parse_all_ways(data: bytes, version: Version) -> None:
    for skip in (False, True):
        try:
            parse_packet(data, version, skip_unneeded=skip)
        except NatNetProtocolError as err:
            assert 0 <= err.offset <= max(len(data), 4)


@FUZZ
@given(message_id=st.sampled_from([1, 5, 7, 0, 3, 12, 13]), body=st.binary(max_size=600),
       version=st.sampled_from(VERSIONS))
def test_fuzz_random_payloads(message_id: int, body: bytes, version: Version) -> None:
    _parse_all_ways(struct.pack('<HH', message_id, len(body)) + body, version)


@FUZZ
@given(seed=st.sampled_from(SEEDS), cut=st.integers(min_value=0, max_value=4000),
       fix_header=st.booleans(), version=st.sampled_from(VERSIONS))
def test_fuzz_truncated_packets(seed: bytes, cut: int, fix_header: bool,
                                version: Version) -> None:
    data = bytearray(seed[:cut % (len(seed) + 1)])
    if fix_header and len(data) >= 4:
        struct.pack_into('<H', data, 2, len(data) - 4)
    _parse_all_ways(bytes(data), version)


@FUZZ
@given(seed=st.sampled_from(SEEDS), flips=st.lists(st.integers(min_value=0, max_value=1 << 20),
                                                   min_size=1, max_size=8),
       version=st.sampled_from(VERSIONS))
def test_fuzz_bit_flipped_packets(seed: bytes, flips: list[int], version: Version) -> None:
    data = bytearray(seed)
    for flip in flips:
        bit = flip % (8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)
    _parse_all_ways(bytes(data), version)


# ---------------------------------------------------------------------------------------------
# Encoder round trip (the encoder feeds fake_motive; the parser must read back every field).

F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
ENCODER_VERSIONS = [Version(3, 0), Version(3, 1), Version(4, 0), Version(4, 1), Version(4, 2)]


@st.composite
def rigid_bodies(draw: st.DrawFn, body_id: int | None = None) -> natnet.RigidBody:
    params = draw(st.integers(min_value=0, max_value=0xFFFF))
    return natnet.RigidBody(
        draw(st.integers(min_value=-2**31, max_value=2**31 - 1)) if body_id is None else body_id,
        tuple(draw(F32) for _ in range(3)), tuple(draw(F32) for _ in range(4)), draw(F32),
        params, bool(params & 1))


@settings(FUZZ, max_examples=max(20, FUZZ_EXAMPLES // 3))
@given(bodies=st.lists(rigid_bodies(), max_size=6), version=st.sampled_from(ENCODER_VERSIONS),
       frame_number=st.integers(min_value=-2**31, max_value=2**31 - 1),
       stamps=st.tuples(*[st.integers(min_value=0, max_value=2**64 - 1)] * 3),
       params=st.integers(min_value=0, max_value=0xFFFF), timestamp=st.floats(allow_nan=False),
       n_other=st.integers(min_value=0, max_value=5), end_tag=st.booleans(),
       marker_names=st.lists(st.text(max_size=8).filter(lambda t: '\0' not in t), max_size=3))
def test_encoder_round_trip(bodies: list, version: Version, frame_number: int,
                            stamps: tuple, params: int, timestamp: float, n_other: int,
                            end_tag: bool, marker_names: list[str]) -> None:
    from qball_driver.natnet_encode import encode_frame, FrameSuffix
    markersets = [natnet.MarkerSet(name, ((1.0, 2.0, 3.0),)) for name in marker_names]
    skeletons = [natnet.Skeleton(4, tuple(bodies[:2]))]
    labeled = [natnet.LabeledMarker((2 << 16) | 3, (0.5, 0.25, -1.0), 0.125, 0x0A, 0.5)]
    suffix = FrameSuffix(timecode=5, timecode_sub=6, timestamp_s=timestamp,
                         stamp_camera_mid_exposure=stamps[0], stamp_data_received=stamps[1],
                         stamp_transmit=stamps[2], precision_timestamp_secs=7,
                         precision_timestamp_frac_secs=8, params=params)
    data = encode_frame(frame_number, bodies, version, suffix, markersets=markersets,
                        n_other_markers=n_other, skeletons=skeletons, labeled_markers=labeled,
                        end_tag=end_tag)
    for skip in (False, True):
        frame = parse_packet(data, version, skip_unneeded=skip).message
        assert frame.frame_number == frame_number
        assert list(frame.rigid_bodies) == bodies
        assert frame.params == params and frame.timestamp_s == timestamp
        assert (frame.stamp_camera_mid_exposure, frame.stamp_data_received,
                frame.stamp_transmit) == stamps
        assert frame.trailing == (b'\0' * 4 if end_tag else b'')
        assert frame.n_other_markers == n_other
        expect_precision = (7, 8) if version.at_least(4, 1) else (None, None)
        assert (frame.precision_timestamp_secs,
                frame.precision_timestamp_frac_secs) == expect_precision
        if not (skip and version.at_least(4, 1)):
            assert [m.name for m in frame.markersets] == marker_names
            assert frame.skeletons == tuple(skeletons)
            assert frame.labeled_markers == tuple(labeled)


@pytest.mark.parametrize('version', ENCODER_VERSIONS)
def test_model_def_and_server_info_round_trip(version: Version) -> None:
    from qball_driver.natnet_encode import encode_model_def, encode_server_info
    descriptions = (
        MarkerSetDescription('uav1', ('a', 'b')),
        RigidBodyDescription('uav1', 1, -1, (0.0, 0.5, 0.0),
                             (0.0, 0.0, 0.0, 1.0) if version.at_least(4, 2) else None,
                             ((0.25, 0.0, 0.0), (0.0, 0.0, 0.25)), (1, 2),
                             ('a', 'b') if version.at_least(4, 0) else ()),
        RigidBodyDescription('target1', 11, -1, (0.0, 0.0, 0.0),
                             (0.0, 0.0, 0.0, 1.0) if version.at_least(4, 2) else None,
                             (), (), ()))
    defs = parse_packet(encode_model_def(descriptions, version), version).message
    assert defs.descriptions == descriptions
    assert defs.rigid_body_names() == {1: 'uav1', 11: 'target1'}
    info = parse_packet(encode_server_info(version, hires_clock_hz=123456, data_port=4242)).message
    assert (info.natnet_version, info.hires_clock_hz, info.data_port, info.is_multicast) == (
        version, 123456, 4242, False)


def test_encoder_rejects_2x_and_oversized_payloads() -> None:
    from qball_driver.natnet_encode import encode_frame, encode_packet
    with pytest.raises(ValueError, match='3.0 and later'):
        encode_frame(1, [], Version(2, 10))
    with pytest.raises(ValueError, match='exceeds'):
        encode_packet(7, b'\0' * 70000)
