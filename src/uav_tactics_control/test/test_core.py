"""UavControlCore facade: roles, needed odometry, hover, hold, failures, validation."""

import math

import numpy as np
import pytest

from uav_tactics_control.core import (ControlConfig, ENCIRCLEMENT, FORMATION, MODE_FAILSAFE,
                                      MODE_FORMATION, MODE_HOVER, PeerInfo, REASON_BAD_INPUT,
                                      REASON_SOLVER_FAILED, TacticInput, UavControlCore)
from uav_tactics_control.mission import FormationPath, MissionGeometry, PathLeg
from uav_tactics_control.model import PlantModel

MODEL = PlantModel.from_config('R1')
TARGET = (20.0, 2.0)


def mission(topology: str = 'chain', clear: dict | None = None,
            hover_s: float = 0.0) -> MissionGeometry:
    legs = ((PathLeg(hover_s),) if hover_s else ()) + (PathLeg(1000.0, (0.2, 0.0)),)
    path = FormationPath((0.0, 2.0), legs)
    return MissionGeometry(path, {1: (0.0, 0.0), 2: (0.0, -1.7), 3: (0.0, -3.4), 4: (0.0, -5.1)},
                           topology, clear or {}, 1.0, ((-50, 100), (-50, 50), (0, 2.8)))


def peer(tactic: int, pos: tuple, fresh: bool = True) -> PeerInfo:
    return PeerInfo(tactic, pos, (0.2, 0.0) if fresh else None, fresh)


def test_chain_star_and_rechaining() -> None:
    f, e = FORMATION, ENCIRCLEMENT
    peers = {1: peer(f, (0.0, 2.0)), 2: peer(f, (0.0, 0.3)), 4: peer(f, (0.0, -3.1))}
    own = (0.0, -1.4, 0.2, 0.0)
    chain = UavControlCore(3, MODEL, ControlConfig(), mission('chain'))
    assert chain.mpc_tick(10.0, own, TacticInput(), peers).reference_uav_id == 2
    star = UavControlCore(3, MODEL, ControlConfig(), mission('star'))
    assert star.mpc_tick(10.0, own, TacticInput(), peers).reference_uav_id == 1
    # UAV2 leaves: UAV3 references UAV1 (chain); UAV1 leaves too: UAV3 is the head.
    peers[2] = peer(e, (0.0, 0.3))
    assert chain.mpc_tick(10.5, own, TacticInput(), peers).reference_uav_id == 1
    peers[1] = peer(e, (0.0, 2.0))
    out = chain.mpc_tick(11.0, own, TacticInput(), peers)
    assert out.reference_uav_id == 0 and not out.reference_stale
    head = UavControlCore(4, MODEL, ControlConfig(), mission('chain'))
    assert head.mpc_tick(11.0, (0.0, -3.1, 0.2, 0.0), TacticInput(),
                         {**peers, 3: peer(f, own[:2])}).reference_uav_id == 3


def test_needed_odometry_and_stale_reference() -> None:
    f, e = FORMATION, ENCIRCLEMENT
    core = UavControlCore(3, MODEL, ControlConfig(), mission())
    own = (18.0, -1.4, 0.2, 0.0)
    peers = {1: PeerInfo(e, (19.5, -0.5)), 2: PeerInfo(f, (18.0, 0.3)),
             4: PeerInfo(e, (40.0, 0.0))}
    assert core.needed_peer_odometry(90.0, own, TacticInput(), peers) == {1, 2}
    out = core.mpc_tick(90.0, own, TacticInput(), peers)  # UAV2's odometry is not fresh
    assert out.reference_uav_id == 2 and out.reference_stale
    assert out.needed_peers == frozenset({1, 2})
    peers[2] = peer(f, (18.0, 0.3))
    assert not core.mpc_tick(90.5, own, TacticInput(), peers).reference_stale
    # An encircling UAV needs its lead and lag, not the formation.
    enc = UavControlCore(2, MODEL, ControlConfig(), mission())
    ti = TacticInput(ENCIRCLEMENT, 80.0, TARGET)
    peers = {1: PeerInfo(e, (21.0, 2.0)), 3: PeerInfo(f, (18.0, -1.4)),
             4: PeerInfo(e, (19.0, 2.0))}
    assert enc.needed_peer_odometry(90.0, (20.0, 3.0, 0.0, 0.0), ti, peers) == {1, 4}


def test_rejoin_enters_chain_near_slot() -> None:
    f, e = FORMATION, ENCIRCLEMENT
    core = UavControlCore(3, MODEL, ControlConfig(), mission())
    own = (20.0, -1.4, 0.2, 0.0)
    t = 100.0  # virtual leader at (20, 2): UAV2's slot is (20, 0.3)
    peers = {1: peer(f, (20.0, 2.0)), 2: peer(e, (25.0, 0.0))}
    assert core.mpc_tick(t, own, TacticInput(), peers).reference_uav_id == 1
    peers[2] = peer(f, (22.0, 0.3))  # released, far from its slot: not in the chain yet
    assert core.mpc_tick(t + 0.5, own, TacticInput(), peers).reference_uav_id == 1
    peers[2] = peer(f, (20.15, 0.35))  # within 0.2 m of its slot at t + 1: joins
    assert core.mpc_tick(t + 1.0, own, TacticInput(), peers).reference_uav_id == 2


def test_clear_points_after_first_switch() -> None:
    f, e = FORMATION, ENCIRCLEMENT
    core = UavControlCore(2, MODEL, ControlConfig(), mission('star', {2: (2.1, 1.2)}))
    own = (1.7, 1.0, 0.0, 0.0)
    out = core.mpc_tick(30.0, own, TacticInput(), {1: peer(f, (0.0, 1.0))})
    assert out.reference_uav_id == 1
    out = core.mpc_tick(30.5, own, TacticInput(), {1: peer(e, (0.0, 1.0))})
    assert out.reference_uav_id == 0
    assert out.separation_error_m == pytest.approx(math.hypot(0.4, 0.2))


def test_hover_phase_and_hold() -> None:
    core = UavControlCore(1, MODEL, ControlConfig(), mission(hover_s=20.0))
    state = np.array([0.5, 2.0, 0.0, 0.0])
    out = core.mpc_tick(0.0, state, TacticInput())
    assert out.mode == MODE_HOVER
    for k in range(500):
        sp = core.inner_tick(0.02 * k, state)
        state = MODEL.step(state[None], np.array([sp[:2]]), 0.02)[0]
    np.testing.assert_allclose(state, [0.5, 2.0, 0.0, 0.0], atol=1e-12)
    assert core.mpc_tick(20.0, state, TacticInput()).mode == MODE_FORMATION
    core.hold((3.0, 2.0, 0.5))
    assert core.mode_at(20.1) == MODE_FAILSAFE
    sp = core.inner_tick(20.1, state)
    assert sp[2] == 0.5
    assert MODEL.acceleration(np.array([3.0, 2.0, 0.0, 0.0]), np.array(sp[:2])) \
        == pytest.approx([0.0, 0.0])
    core.release_hold()
    assert core.inner_tick(20.12, state)[:2] == pytest.approx(sp[:2])


def test_restart_skips_hover_and_bad_input_is_a_status() -> None:
    core = UavControlCore(1, MODEL, ControlConfig(), mission(hover_s=20.0))
    assert core.mpc_tick(30.0, (2.0, 2.0, 0.2, 0.0), TacticInput()).mode == MODE_FORMATION
    out = core.mpc_tick(30.5, (math.nan, 2.0, 0.2, 0.0), TacticInput())
    assert not out.solver_ok and out.reason == REASON_BAD_INPUT
    sp = core.inner_tick(30.5, (math.nan, 2.0, 0.2, 0.0))
    assert all(math.isfinite(v) for v in sp)


def test_forced_failure_gives_fallback_and_status() -> None:
    core = UavControlCore(1, MODEL, ControlConfig(force_solver_failure_ticks=(1, 2)), mission())
    state = (0.0, 2.0, 0.2, 0.0)
    first = core.mpc_tick(0.0, state, TacticInput())
    assert first.solver_ok
    out = core.mpc_tick(0.5, state, TacticInput())
    assert not out.solver_ok and out.reason == REASON_SOLVER_FAILED
    assert 'forced_failure' in out.solver_status and math.isnan(out.cost)
    assert out.formation_input_m is not None and all(map(math.isfinite, out.formation_input_m))
    assert not core.mpc_tick(1.0, state, TacticInput()).solver_ok  # tick 2
    assert core.mpc_tick(1.5, state, TacticInput()).solver_ok


def test_config_validation() -> None:
    with pytest.raises(ValueError, match='horizon_steps must be an int >= 1'):
        ControlConfig(horizon_steps=0)
    with pytest.raises(ValueError, match="solver must be 'daqp' or 'osqp'"):
        ControlConfig(solver='cvxpy')
    with pytest.raises(ValueError, match='mpc_dt_s must be a finite number > 0'):
        ControlConfig(mpc_dt_s=-1.0)
    with pytest.raises(ValueError, match='q_formation must be 4 finite numbers'):
        ControlConfig(q_formation=(1.0, 2.0))
    with pytest.raises(ValueError, match='unknown control config keys'):
        ControlConfig.from_dict({'horizon': 8})
    cfg = ControlConfig.from_dict({'q_formation': [1.0, 1.0, 1.0, 1.0], 'solver': 'osqp'})
    assert cfg.q_formation == (1.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match='uav_id must be an int >= 1'):
        UavControlCore(0, MODEL, ControlConfig(), mission())


def test_predict_state_follows_the_model_under_the_last_setpoint() -> None:
    core = UavControlCore(1, MODEL, ControlConfig(), mission())
    own = (1.0, 2.0, 0.3, -0.1, 1.0)
    # before any setpoint: constant velocity; z is carried through
    assert core.predict_state(own, 0.02) == pytest.approx((1.006, 1.998, 0.3, -0.1, 1.0))
    # no age, an age below 0.5 ms, a non-finite age or state: unchanged (lockstep: bit-identical)
    for age in (0.0, 0.0004, -0.01, math.nan):
        assert core.predict_state(own, age) == own
    assert core.predict_state((math.nan, 2.0, 0.3, -0.1), 0.02)[1:] == (2.0, 0.3, -0.1)
    sp = core.inner_tick(0.0, own)
    expected = MODEL.step(np.array([own[:4]]), np.array([sp[:2]]), 0.021)[0]
    # the age is rounded to 1 ms (the ZOH matrices are cached per step)
    assert core.predict_state(own, 0.0213)[:4] == pytest.approx(tuple(expected), abs=1e-12)


def _encircle_with_latency(pose_latency_s: float, setpoint_latency_s: float,
                           predict_s: float | None) -> float:
    """
    Return UAV1's mean phi_dot error [rad/s] circling a fixed target in a delayed loop.

    The controller sees a pose ``pose_latency_s`` old, the vehicle applies each setpoint
    ``setpoint_latency_s`` late, and with ``predict_s`` the pose is predicted that far.
    """
    core = UavControlCore(1, MODEL, ControlConfig(), mission())
    target = (0.0, 0.0)
    dt = 0.02
    d_in = int(round(pose_latency_s / dt))
    d_out = int(round(setpoint_latency_s / dt))
    state = np.array([[0.0, 1.0, -0.15, 0.0]])  # on the circle, at the desired speed
    history = [state[0].copy()] * (d_in + 1)
    ti = TacticInput(ENCIRCLEMENT, 0.0, target)
    setpoints: list[tuple[float, ...]] = []
    errors = []
    for k in range(int(120.0 / dt)):
        t = k * dt
        measured = tuple(history[-1 - d_in])
        if predict_s is not None:
            measured = core.predict_state(measured, predict_s)
        if k % 25 == 0:
            core.mpc_tick(t, measured, ti, {})
        setpoints.append(core.inner_tick(t, measured))
        applied = setpoints[max(0, len(setpoints) - 1 - d_out)]
        state = MODEL.step(state, np.array([applied[:2]]), dt)
        history.append(state[0].copy())
        if t >= 60.0:
            x, y, vx, vy = state[0]
            errors.append((x * vy - y * vx) / (x * x + y * y) - 0.15)
    return float(np.mean(errors))


def test_predicting_a_delayed_pose_removes_the_angular_speed_bias() -> None:
    # A 40 ms old pose (mocap, transport and tick phase): the feedback linearisation's a x term
    # acts on a position that lags by v * 40 ms, and the circle is flown slower than 0.15 rad/s
    # (on the HIL emulators: -0.0077 rad/s at about 25 ms, L2's bound is 0.01).
    # (The loop without latency has its own small bias, -0.0014 rad/s: ZOH of the inner loop.)
    baseline = _encircle_with_latency(0.0, 0.0, None)
    assert abs(baseline) < 0.002
    assert _encircle_with_latency(0.04, 0.0, None) - baseline < -0.004
    assert abs(_encircle_with_latency(0.04, 0.0, 0.04) - baseline) < 2e-4
    # A setpoint applied 20 ms late biases the same way; predicting the pose only to the tick
    # leaves that part, predicting it to when the setpoint is applied removes it.
    assert _encircle_with_latency(0.02, 0.02, None) - baseline < -0.004
    assert _encircle_with_latency(0.02, 0.02, 0.02) - baseline < -0.002
    assert abs(_encircle_with_latency(0.02, 0.02, 0.04) - baseline) < 2e-4
