"""Tests of the pure core of qball_driver: frames, twist, stamps, tracking, setpoints, config."""

import ipaddress
import math
import os
from pathlib import Path
import re

import numpy as np
import pytest
from qball_driver import driver_core as core
from qball_driver.driver_core import (
    ArenaBox, body_sample_from_motive, BodySample, BodyTracker, capture_time_s, CommandMode,
    config_from_parameters, enu_to_motive_position, frame_latency_s, LossReason,
    motive_to_enu_position, motive_to_enu_quaternion, PARAMETER_NAMES, PARAMETERS,
    quaternion_to_matrix, setpoint_to_gumstix_frame, SetpointGovernor, TrackState,
    VelocityEstimator, yaw_from_quaternion)
from qball_driver.natnet import parse_packet, Version
import yaml

ROOT = Path(__file__).resolve().parents[3]
RNG = np.random.default_rng(20261212)


def natnet_fixtures() -> Path:
    """Return shared/fixtures/natnet (beside the checkout or $UAV_TACTICS_SHARED), or skip."""
    shared = Path(os.environ.get('UAV_TACTICS_SHARED') or ROOT.parent / 'shared')
    path = shared / 'fixtures' / 'natnet'
    if not (path / 'EXPECTED.json').is_file():
        pytest.skip(f'shared NatNet fixtures not found in {path}')
    return path


def random_quaternion() -> tuple[float, float, float, float]:
    q = RNG.normal(size=4)
    q /= np.linalg.norm(q)
    return tuple(float(v) for v in q)


def default_values(**overrides: object) -> dict[str, object]:
    values = {p.name: p.default for p in PARAMETERS}
    values['gumstix_uri'] = 'tcpip://127.0.0.1:18000'
    values.update(overrides)
    return values


# ---------------------------------------------------------------------------- frames

def test_worked_example_of_natnet_md() -> None:
    # NATNET.md 1.8: RB 2 at Y-up (0.1744, 1.4471, -0.7343) -> ENU (0.1744, 0.7343, 1.4471),
    # yaw -61.3 deg.
    p = motive_to_enu_position((0.1744466, 1.4471314, -0.7343040), 'y')
    assert p == pytest.approx((0.1744466, 0.7343040, 1.4471314))
    q = motive_to_enu_quaternion((-0.05459423, 0.5099482, 0.04370357, -0.8573577), 'y')
    assert math.degrees(yaw_from_quaternion(q)) == pytest.approx(-61.3, abs=0.1)
    assert q[3] >= 0.0


def test_z_up_passes_through() -> None:
    assert motive_to_enu_position((1.0, 2.0, 3.0), 'z') == (1.0, 2.0, 3.0)
    q = (0.1, 0.2, 0.3, math.sqrt(1.0 - 0.14))
    assert motive_to_enu_quaternion(q, 'z') == pytest.approx(q)


def test_bad_up_axis_is_rejected() -> None:
    with pytest.raises(ValueError, match='up_axis must be one of'):
        motive_to_enu_position((0.0, 0.0, 0.0), 'x')


def test_quaternion_conversion_is_the_frame_rotation() -> None:
    # R_enu = M R_motive M^T for the +90 deg rotation M about x.
    m = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    for _ in range(50):
        q = random_quaternion()
        r_motive = quaternion_to_matrix(q)
        r_enu = quaternion_to_matrix(motive_to_enu_quaternion(q, 'y'))
        np.testing.assert_allclose(r_enu, m @ r_motive @ m.T, atol=1e-12)
        v = RNG.normal(size=3)
        np.testing.assert_allclose(motive_to_enu_position(v, 'y'), m @ v, atol=1e-12)


def test_motive_up_becomes_enu_up() -> None:
    assert motive_to_enu_position((0.0, 1.0, 0.0), 'y') == (0.0, -0.0, 1.0)


@pytest.mark.parametrize('up_axis', ['y', 'z'])
def test_setpoint_frame_round_trip(up_axis: str) -> None:
    for _ in range(20):
        p = tuple(float(v) for v in RNG.normal(size=3))
        motive = setpoint_to_gumstix_frame(p, 'motive', up_axis)
        assert motive == pytest.approx(enu_to_motive_position(p, up_axis))
        assert motive_to_enu_position(motive, up_axis) == pytest.approx(p)
        assert setpoint_to_gumstix_frame(p, 'world', up_axis) == pytest.approx(p)


def test_setpoint_in_motive_frame_y_up() -> None:
    assert setpoint_to_gumstix_frame((1.0, 2.0, 0.5), 'motive', 'y') == (1.0, 0.5, -2.0)
    with pytest.raises(ValueError, match='gumstix_frame must be one of'):
        setpoint_to_gumstix_frame((1.0, 2.0, 0.5), 'map', 'y')


def test_invalid_poses_give_no_sample() -> None:
    good = (0.0, 0.0, 0.0, 1.0)
    assert body_sample_from_motive((math.nan, 0.0, 0.0), good, 'y', 0.0) is None
    assert body_sample_from_motive((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), 'y', 0.0) is None
    assert body_sample_from_motive((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 2.0), 'y', 0.0) is None
    sample = body_sample_from_motive((1.0, 2.0, 3.0), good, 'y', 5.0, motive_time_s=math.inf)
    assert sample is not None and sample.position_m == (1.0, -3.0, 2.0)
    assert sample.motive_time_s is None


# ---------------------------------------------------------------------------- latency

def test_latency_of_the_real_v3_frame() -> None:
    fixtures = natnet_fixtures()
    packet = parse_packet((fixtures / 'mje-nz_python_natnet' / 'mocapframe_packet_v3.bin')
                          .read_bytes(), Version(3, 0))
    latency = frame_latency_s(packet.message, 3312787)
    assert latency == pytest.approx(5.495e-3, abs=1e-6)
    assert frame_latency_s(packet.message, None) is None
    t, used = capture_time_s(100.0, latency, 0.1)
    assert used and t == pytest.approx(100.0 - 5.495e-3, abs=1e-6)


def test_2x_latency_field_is_not_trusted() -> None:
    fixtures = natnet_fixtures()
    packet = parse_packet((fixtures / 'mje-nz_python_natnet' / 'mocapframe_packet_v2.bin')
                          .read_bytes(), Version(2, 10))
    assert frame_latency_s(packet.message, None) is None


def test_implausible_latency_falls_back_to_receive_time() -> None:
    assert capture_time_s(10.0, None, 0.1) == (10.0, False)
    assert capture_time_s(10.0, 0.5, 0.1) == (10.0, False)
    assert capture_time_s(10.0, -0.001, 0.1) == (10.0, False)
    assert capture_time_s(10.0, math.nan, 0.1) == (10.0, False)
    assert capture_time_s(10.0, 0.004, 0.1) == (pytest.approx(9.996), True)


# ---------------------------------------------------------------------------- velocity

def sample_at(t: float, p: tuple[float, float, float], yaw: float = 0.0,
              motive_t: float | None = None) -> BodySample:
    q = (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))
    return BodySample(capture_time_s=t, position_m=p, quaternion_xyzw=q, motive_time_s=motive_t)


def test_constant_velocity_in_the_child_frame() -> None:
    est = VelocityEstimator(time_constant_s=0.05, max_gap_s=0.1)
    v_world = np.array([0.3, -0.2, 0.1])
    yaw = math.pi / 2.0  # body x points north
    lin = ang = None
    for k in range(120):
        t = k / 120.0
        lin, ang = est.update(sample_at(t, tuple(v_world * t), yaw))
    # world (0.3, -0.2, 0.1) seen from a body yawed +90 deg: (-0.2, -0.3, 0.1).
    np.testing.assert_allclose(lin, [-0.2, -0.3, 0.1], atol=1e-9)
    np.testing.assert_allclose(ang, [0.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(est.velocity_world_mps, v_world, atol=1e-9)


def test_yaw_rate_is_estimated() -> None:
    est = VelocityEstimator(time_constant_s=0.02, max_gap_s=0.1)
    rate = 0.8
    ang = None
    for k in range(240):
        t = k / 120.0
        _, ang = est.update(sample_at(t, (0.0, 0.0, 1.0), yaw=rate * t - 3.0))
    np.testing.assert_allclose(ang, [0.0, 0.0, rate], atol=1e-6)


def test_filter_smooths_jittered_capture_times_using_motive_time() -> None:
    est = VelocityEstimator(time_constant_s=0.05, max_gap_s=0.1)
    lin = None
    for k in range(240):
        motive_t = k / 120.0
        jitter = float(RNG.uniform(-0.004, 0.004))
        lin, _ = est.update(sample_at(motive_t + jitter, (0.5 * motive_t, 0.0, 0.0),
                                      motive_t=motive_t))
    assert lin[0] == pytest.approx(0.5, abs=1e-9)


def test_first_sample_and_gap_reset_to_zero_then_seed() -> None:
    est = VelocityEstimator(time_constant_s=1.0, max_gap_s=0.1)
    lin, _ = est.update(sample_at(0.0, (0.0, 0.0, 0.0)))
    assert np.all(lin == 0.0)
    lin, _ = est.update(sample_at(0.01, (0.01, 0.0, 0.0)))
    assert lin[0] == pytest.approx(1.0)  # seeded with the raw difference despite tau = 1 s
    lin, _ = est.update(sample_at(0.5, (5.0, 0.0, 0.0)))  # gap 0.49 s > 0.1 s
    assert np.all(lin == 0.0)
    lin, _ = est.update(sample_at(0.5, (5.1, 0.0, 0.0)))  # dt = 0: reset again
    assert np.all(lin == 0.0)
    with pytest.raises(ValueError, match='time_constant_s'):
        VelocityEstimator(time_constant_s=-1.0)


# ---------------------------------------------------------------------------- tracking

def good(t: float, x: float = 0.0) -> BodySample:
    return sample_at(t, (x, 0.0, 1.0))


def test_tracker_untracked_then_recovery_after_n_frames() -> None:
    tr = BodyTracker(timeout_s=0.2, recovery_frames=3)
    assert tr.state is TrackState.WAITING and not tr.publishable
    events = [tr.on_frame(0.01 * k, good(0.01 * k), True, True) for k in range(3)]
    assert events[:2] == [None, None] and events[2].kind == 'acquired'
    assert tr.publishable
    ev = tr.on_frame(0.05, good(0.05, x=9.0), True, False)
    assert ev.kind == 'lost' and ev.reason is LossReason.UNTRACKED
    assert not tr.publishable and tr.counts['untracked'] == 1
    assert tr.last_valid.position_m == (0.0, 0.0, 1.0)  # the untracked pose is not kept
    assert tr.on_frame(0.06, None, True, False) is None  # still lost: no new event
    assert tr.on_frame(0.07, good(0.07, 1.0), True, True) is None
    assert tr.on_frame(0.08, None, True, False) is None  # streak broken
    assert tr.on_frame(0.09, good(0.09, 1.0), True, True) is None
    assert tr.on_frame(0.10, good(0.10, 1.0), True, True) is None
    ev = tr.on_frame(0.11, good(0.11, 1.0), True, True)
    assert ev.kind == 'recovered' and ev.lost_for_s == pytest.approx(0.06)
    assert tr.publishable and tr.counts['recovered'] == 1


def test_tracker_timeout_and_absent_body() -> None:
    tr = BodyTracker(timeout_s=0.2, recovery_frames=1)
    assert tr.on_tick(10.0) is None  # waiting: nothing to time out
    assert tr.on_frame(1.0, good(1.0), True, True).kind == 'acquired'
    assert tr.on_tick(1.19) is None
    ev = tr.on_tick(1.21)
    assert ev.kind == 'lost' and ev.reason is LossReason.TIMEOUT
    assert tr.on_tick(5.0) is None and tr.counts['timeout'] == 1
    assert tr.on_frame(5.0, good(5.0), True, True).kind == 'recovered'
    ev = tr.on_frame(5.01, None, False, False)
    assert ev.reason is LossReason.ABSENT and tr.counts['absent'] == 1
    tr.on_frame(5.02, good(5.02), True, True)
    ev = tr.on_frame(5.03, None, True, True)
    assert ev.reason is LossReason.INVALID
    with pytest.raises(ValueError, match='recovery_frames'):
        BodyTracker(0.2, 0)


# ---------------------------------------------------------------------------- setpoints

BOX = ArenaBox((-2.5, 2.5), (-1.5, 1.5), (0.0, 2.8))


def test_box_clamps_and_intersects() -> None:
    assert BOX.clamp((0.0, 0.0, 1.0)) == ((0.0, 0.0, 1.0), False)
    assert BOX.clamp((3.0, -2.0, 5.0)) == ((2.5, -1.5, 2.8), True)
    inner = BOX.intersect(ArenaBox((-1.0, 10.0), (-10.0, 1.0), (0.5, 2.0)))
    assert (inner.x_m, inner.y_m, inner.z_m) == ((-1.0, 2.5), (-1.5, 1.0), (0.5, 2.0))
    with pytest.raises(ValueError, match='min < max'):
        BOX.intersect(ArenaBox((5.0, 6.0), (-1.0, 1.0), (0.0, 1.0)))


def test_governor_modes() -> None:
    tr = BodyTracker(timeout_s=0.2, recovery_frames=1)
    gov = SetpointGovernor(BOX, setpoint_timeout_s=0.5)
    assert gov.command(tr, 0.0).mode is CommandMode.NONE  # never tracked: send nothing
    tr.on_frame(0.0, sample_at(0.0, (1.0, 1.0, 0.2)), True, True)
    cmd = gov.command(tr, 0.0)  # tracked but no setpoint yet: hold where it is
    assert cmd.mode is CommandMode.HOLD_SETPOINT and cmd.position_m == (1.0, 1.0, 0.2)
    assert gov.set_setpoint((0.5, 0.5, 1.0), 0.1) == (True, False)
    assert gov.command(tr, 0.2) == core.Command(CommandMode.TRACK, (0.5, 0.5, 1.0))
    assert gov.set_setpoint((9.0, 0.0, 1.0), 0.3) == (True, True)
    assert gov.command(tr, 0.3).position_m == (2.5, 0.0, 1.0)
    assert gov.clamped_count == 1
    assert gov.set_setpoint((math.nan, 0.0, 1.0), 0.35) == (False, False)
    assert gov.rejected_count == 1
    # The body moves on, then is lost: hold the last valid position, latched.
    tr.on_frame(0.4, sample_at(0.4, (2.0, 0.3, 1.1)), True, True)
    tr.on_frame(0.41, None, True, False)
    cmd = gov.command(tr, 0.42)
    assert cmd.mode is CommandMode.HOLD_MOCAP and cmd.position_m == (2.0, 0.3, 1.1)
    gov.set_setpoint((0.0, 0.0, 1.0), 0.43)  # the controller keeps sending: still hold
    assert gov.command(tr, 0.44).position_m == (2.0, 0.3, 1.1)
    tr.on_frame(0.5, sample_at(0.5, (2.05, 0.3, 1.1)), True, True)  # recovery
    assert gov.command(tr, 0.5) == core.Command(CommandMode.TRACK, (0.0, 0.0, 1.0))
    # Setpoints stop: hold at the position of that moment.
    cmd = gov.command(tr, 1.0)
    assert cmd.mode is CommandMode.HOLD_SETPOINT and cmd.position_m == (2.05, 0.3, 1.1)


def test_hold_outside_the_box_is_clamped() -> None:
    tr = BodyTracker(timeout_s=0.2, recovery_frames=1)
    gov = SetpointGovernor(BOX, setpoint_timeout_s=0.5)
    tr.on_frame(0.0, sample_at(0.0, (3.0, 0.0, -0.1)), True, True)
    assert gov.command(tr, 0.0).position_m == (2.5, 0.0, 0.0)


# ---------------------------------------------------------------------------- config

def test_defaults_build_a_config() -> None:
    cfg = config_from_parameters(default_values(uav_id=2))
    assert cfg.rigid_body_id == 2  # -1: same as uav_id
    assert cfg.child_frame_id == 'uav2/base_link'
    assert cfg.layout.n_doubles == 8 and cfg.layout.measured_x_index is None
    assert cfg.layout.stop_z_m is None
    assert cfg.target_rigid_body_ids == ()


def test_config_refuses_a_missing_gumstix_uri() -> None:
    with pytest.raises(ValueError, match='gumstix_uri is not set'):
        config_from_parameters(default_values(gumstix_uri=''))
    with pytest.raises(ValueError, match='gumstix_uri holds a placeholder'):
        config_from_parameters(default_values(gumstix_uri='tcpip://GUMSTIX1_PLACEHOLDER:18000'))
    with pytest.raises(ValueError, match='natnet_server_address holds a placeholder'):
        config_from_parameters(default_values(natnet_server_address='<MOTIVE_PC>'))


def test_config_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match='gumstix_role must be one of'):
        config_from_parameters(default_values(gumstix_role='peer'))
    with pytest.raises(ValueError, match='also in target_rigid_body_ids'):
        config_from_parameters(default_values(rigid_body_id=4, target_rigid_body_ids=[4]))
    with pytest.raises(ValueError, match='layout indexes must be distinct'):
        config_from_parameters(default_values(gumstix_heartbeat_index=0))
    with pytest.raises(ValueError, match='do not overlap'):
        config_from_parameters(default_values(),
                               setpoint_box=ArenaBox((10.0, 20.0), (0.0, 1.0), (0.0, 1.0)))
    with pytest.raises(ValueError, match='missing parameters'):
        config_from_parameters({'uav_id': 1})


def test_every_parameter_has_a_unit_and_a_consistent_default() -> None:
    for spec in PARAMETERS:
        assert re.search(r'\[[^\]]+\]', spec.description), spec.name
        if spec.choices:
            assert spec.default in spec.choices, spec.name
        if spec.low is not None and spec.default is not None:
            assert spec.low <= spec.default <= spec.high, spec.name


# ---------------------------------------------------------------------------- config files

def _ros_parameters(path: Path) -> dict[str, object]:
    data = yaml.safe_load(path.read_text(encoding='utf-8'))
    params: dict[str, object] = {}
    for node, body in data.items():
        assert node.endswith('qball_driver') or node == '/**', node
        params.update(body['ros__parameters'])
    return params


def test_driver_lab_yaml_keys_are_declared_parameters() -> None:
    params = _ros_parameters(ROOT / 'config' / 'qball_driver_lab.yaml')
    assert params, 'config/qball_driver_lab.yaml has no parameters'
    unknown = sorted(set(params) - PARAMETER_NAMES - {'use_sim_time'})
    assert unknown == []
    assert params.get('use_sim_time') is False
    specs = {p.name: p for p in PARAMETERS}
    for key, value in params.items():
        if key in specs and isinstance(specs[key].default, float):
            assert isinstance(value, float), f'{key} must be written with a decimal point'
    config_from_parameters(default_values(**params))


def _lab_file(name: str) -> dict:
    return yaml.safe_load((ROOT / 'config' / name).read_text(encoding='utf-8'))


def _lab_driver_params(lab: dict) -> list[dict[str, object]]:
    shared = lab.get('qball_driver') or {}
    return [{**shared, **{k: v for k, v in e.items() if k != 'id'}} for e in lab['uavs']]


@pytest.mark.parametrize('name', ['lab.yaml', 'lab_hil.yaml'])
def test_lab_files_name_only_declared_parameters(name: str) -> None:
    lab = _lab_file(name)
    assert lab['format_version'] == 1
    assert [e['id'] for e in lab['uavs']] == [1, 2, 3]
    bodies = [e['rigid_body_id'] for e in lab['uavs']] + list(lab['target_rigid_body_ids'])
    assert len(set(bodies)) == len(bodies)
    for params in _lab_driver_params(lab):
        assert sorted(set(params) - PARAMETER_NAMES) == []
        assert params['gumstix_role'] in ('client', 'server')


def _addresses(text: str) -> list[str]:
    return re.findall(r'(?<![\d.])(\d{1,3}(?:\.\d{1,3}){3})(?![\d.])', text)


def test_hil_lab_file_is_loopback_only_and_valid() -> None:
    text = (ROOT / 'config' / 'lab_hil.yaml').read_text(encoding='utf-8')
    addresses = _addresses(text)
    assert addresses and set(addresses) == {'127.0.0.1'}
    lab = _lab_file('lab_hil.yaml')
    roles = {p['gumstix_role'] for p in _lab_driver_params(lab)}
    assert roles == {'client', 'server'}  # the HIL run exercises both roles
    for params in _lab_driver_params(lab):
        config_from_parameters(default_values(**params))  # no placeholder left


def test_real_lab_file_holds_placeholders_and_no_real_address() -> None:
    text = (ROOT / 'config' / 'lab.yaml').read_text(encoding='utf-8')
    for address in _addresses(text):
        assert ipaddress.ip_address(address).is_loopback, address
    lab = _lab_file('lab.yaml')
    for params in _lab_driver_params(lab):
        with pytest.raises(ValueError, match='placeholder'):
            config_from_parameters(default_values(**params))


def test_core_imports_no_ros() -> None:
    source = Path(core.__file__).read_text(encoding='utf-8')
    assert not re.search(r'^\s*(import|from)\s+(rclpy|\w+_msgs)', source, re.MULTILINE)


@pytest.mark.parametrize('up_axis', ['y', 'z'])
def test_agrees_with_the_emulators_frame_helpers(up_axis: str) -> None:
    # fake_motive / fake_gumstix convert with qball_driver.motive_frame (another implementation);
    # the HIL loop is only meaningful if both agree.
    motive_frame = pytest.importorskip('qball_driver.motive_frame')
    for _ in range(20):
        p = tuple(float(v) for v in RNG.normal(size=3))
        q = random_quaternion()
        assert motive_to_enu_position(p, up_axis) == pytest.approx(
            motive_frame.motive_to_enu_position(p, up_axis))
        assert enu_to_motive_position(p, up_axis) == pytest.approx(
            motive_frame.enu_to_motive_position(p, up_axis))
        ours = motive_to_enu_quaternion(q, up_axis)
        theirs = motive_frame.motive_to_enu_quaternion(q, up_axis)
        sign = 1.0 if theirs[3] >= 0.0 else -1.0  # ours is normalised to qw >= 0
        assert ours == pytest.approx(tuple(sign * v for v in theirs))
