"""
Closed-loop acceptance of the control core (issue 3 "Acceptance", SPEC §7), decisions scripted.

Each scenario is simulated once per module (fixtures) with the pure simulator and checked against
the SPEC criteria. Noise-free unless stated.
"""

import math

import numpy as np
import pytest

from uav_tactics_control.closed_loop import (ClosedLoop, ScriptedSwitch, SimConfig, simulate,
                                             TargetSpec, Trajectory)
from uav_tactics_control.core import (ControlConfig, MODE_BLENDING, MODE_ENCIRCLEMENT,
                                      MODE_FORMATION, MODE_HOVER)
from uav_tactics_control.mission import FormationPath, MissionGeometry, PathLeg
from uav_tactics_control.model import PlantModel

MODEL = PlantModel.from_config('R1')
CONFIG = ControlConfig()
SIM_INIT = {1: (0.0, 2.0), 2: (0.0, 0.0), 3: (0.0, -2.0)}
SIM_BOX = ((-50.0, 100.0), (-50.0, 50.0), (0.0, 2.8))
LAB_BOX = ((-2.5, 2.5), (-1.5, 1.5), (0.0, 2.8))
LAB_INIT = {1: (0.0, 1.0), 2: (1.7, 1.0), 3: (-1.7, 1.0)}
SPACING = 2.0 * math.pi / 3.0


def sim_mission() -> MissionGeometry:
    """Return the paper simulation geometry (SPEC §7.1)."""
    path = FormationPath((0.0, 2.0), (PathLeg(1000.0, (0.2, 0.0)),))
    return MissionGeometry(path, {1: (0.0, 0.0), 2: (0.0, -1.7), 3: (0.0, -3.4)},
                           setpoint_box=SIM_BOX)


def lab_mission() -> MissionGeometry:
    """Return the lab geometry (SPEC §7.2): hover 20 s, -Y leg, +Y leg, star, clear points."""
    path = FormationPath((0.0, 1.0), (PathLeg(20.0), PathLeg(10.0, (0.0, -0.2)),
                                      PathLeg(10.0, (0.0, 0.2)), PathLeg(1000.0)))
    return MissionGeometry(path, {1: (0.0, 0.0), 2: (1.7, 0.0), 3: (-1.7, 0.0)}, 'star',
                           {2: (2.1, 1.2), 3: (-2.1, 1.2)}, 1.0, LAB_BOX)


def polar(traj: Trajectory, uav: int) -> tuple[np.ndarray, np.ndarray]:
    """Return r [m] and phi_dot [rad/s] of ``uav`` w.r.t. target 0 at every inner tick."""
    c = traj.column(uav)
    rel = traj.positions_m[:, c] - traj.target_positions_m[:, 0]
    dt = traj.t_s[1] - traj.t_s[0]
    target_vel = np.gradient(traj.target_positions_m[:, 0], dt, axis=0)
    vel = traj.velocities_mps[:, c] - target_vel
    r = np.hypot(rel[:, 0], rel[:, 1])
    phi_dot = (rel[:, 0] * vel[:, 1] - rel[:, 1] * vel[:, 0]) / r ** 2
    return r, phi_dot


def angles(traj: Trajectory, uav: int) -> np.ndarray:
    """Return the polar angle of ``uav`` around target 0 [rad, 0..2pi)."""
    c = traj.column(uav)
    rel = traj.positions_m[:, c] - traj.target_positions_m[:, 0]
    return np.mod(np.arctan2(rel[:, 1], rel[:, 0]), 2.0 * math.pi)


def sorted_gaps(traj: Trajectory, uavs: tuple[int, ...]) -> np.ndarray:
    """Return (K, N) the CCW gaps between angularly consecutive UAVs."""
    phis = np.sort(np.stack([angles(traj, u) for u in uavs], axis=1), axis=1)
    gaps = np.diff(np.concatenate([phis, phis[:, :1] + 2.0 * math.pi], axis=1), axis=1)
    return gaps


def speed(traj: Trajectory, uav: int) -> np.ndarray:
    """Return the ground speed of ``uav`` [m/s]."""
    v = traj.velocities_mps[:, traj.column(uav)]
    return np.hypot(v[:, 0], v[:, 1])


def pair_distance(traj: Trajectory, a: int, b: int) -> np.ndarray:
    """Return the horizontal distance between two UAVs [m]."""
    d = traj.positions_m[:, traj.column(a)] - traj.positions_m[:, traj.column(b)]
    return np.hypot(d[:, 0], d[:, 1])


def max_setpoint_move(traj: Trajectory, uav: int, t0: float = -math.inf,
                      t1: float = math.inf) -> float:
    """Return the largest set-point move over 0.1 s (5 inner ticks) with its end in [t0, t1]."""
    sp = traj.setpoints_m[:, traj.column(uav), :2]
    moves = np.hypot(*(sp[5:] - sp[:-5]).T)
    t_end = traj.t_s[5:]
    sel = (t_end >= t0) & (t_end <= t1)
    return float(moves[sel].max())


def assert_safe(traj: Trajectory, box: tuple) -> None:
    """Never NaN, always inside the set-point box, never closer than 0.6 m."""
    sp = traj.setpoints_m
    assert np.all(np.isfinite(sp))
    for axis in range(3):
        assert np.all(sp[..., axis] >= box[axis][0] - 1e-12)
        assert np.all(sp[..., axis] <= box[axis][1] + 1e-12)
    assert np.all(np.isfinite(traj.positions_m))
    assert traj.min_separation_m() >= 0.6


# ----------------------------------------------------------------------------------- paper sim
@pytest.fixture(scope='module')
def paper() -> Trajectory:
    return simulate(MODEL, CONFIG, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                    ScriptedSwitch([1]), SimConfig(240.0))


def test_paper_switch_at_gate(paper: Trajectory) -> None:
    t_s = paper.switch_times_s[1]
    assert set(paper.switch_times_s) == {1}
    assert 70.0 <= t_s <= 80.0  # reference run: 75 s
    r, _ = polar(paper, 1)
    k = int(round(t_s / (paper.t_s[1] - paper.t_s[0])))
    assert r[k] <= 5.0 + 1e-9
    assert r[k - 25] > 5.0  # one MPC tick earlier it was outside the gate


def test_paper_s1_s2_formation_before_switch(paper: Trajectory) -> None:
    t = paper.t_s
    sel = (t >= 40.0) & (t <= paper.switch_times_s[1])
    for a, b in ((1, 2), (2, 3)):
        assert np.max(np.abs(pair_distance(paper, a, b)[sel] - 1.7)) <= 0.05
        x = paper.positions_m[sel, :, 0]
        assert np.max(np.abs(x[:, paper.column(a)] - x[:, paper.column(b)])) <= 0.05  # abreast
    for uav in (1, 2, 3):
        assert np.max(np.abs(speed(paper, uav)[sel] - 0.2)) <= 0.02


def test_paper_s3_remaining_formation(paper: Trajectory) -> None:
    t = paper.t_s
    sel = t >= paper.switch_times_s[1] + 40.0
    assert np.max(np.abs(pair_distance(paper, 2, 3)[sel] - 1.7)) <= 0.05
    for uav in (2, 3):
        assert np.max(np.abs(speed(paper, uav)[sel] - 0.2)) <= 0.02


def test_paper_s4_s5_encirclement(paper: Trajectory) -> None:
    t = paper.t_s
    t_s = paper.switch_times_s[1]
    r, phi_dot = polar(paper, 1)
    late = t >= t_s + 60.0
    assert np.max(np.abs(r[late] - 1.0)) <= 0.05
    assert np.max(np.abs(phi_dot[late] - 0.15)) <= 0.01
    inside = t >= t_s
    assert np.max(r[inside]) <= 5.0 + 1e-6
    assert np.max(np.abs(phi_dot[inside])) <= 0.5


def test_paper_s6_smooth_switch(paper: Trajectory) -> None:
    t_s = paper.switch_times_s[1]
    assert max_setpoint_move(paper, 1, t_s, t_s + CONFIG.blend_time_s + 0.5) <= 0.5
    for uav in (1, 2, 3):
        assert max_setpoint_move(paper, uav) <= 0.5  # the whole run, not only the blend


def test_paper_s7_modes(paper: Trajectory) -> None:
    t_s = paper.switch_times_s[1]
    c1 = paper.column(1)
    modes = paper.modes[:, c1]
    t = paper.t_s
    assert np.all(modes[t < t_s] == MODE_FORMATION)
    assert np.all(modes[(t > t_s) & (t < t_s + CONFIG.blend_time_s)] == MODE_BLENDING)
    assert np.all(modes[t >= t_s + CONFIG.blend_time_s] == MODE_ENCIRCLEMENT)
    for uav in (2, 3):
        assert np.all(paper.modes[:, paper.column(uav)] == MODE_FORMATION)


def test_paper_s8_cost_decays(paper: Trajectory) -> None:
    t_s = paper.switch_times_s[1]
    c1 = paper.column(1)
    sel = paper.t_mpc_s >= t_s + CONFIG.blend_time_s
    cost = paper.cost[sel, c1]
    assert np.all(np.isfinite(cost)) and np.all(cost >= 0.0)
    peak = cost.max()
    running_min = np.minimum.accumulate(cost)
    assert np.max(cost - running_min) <= 0.10 * peak
    assert cost[-1] <= 0.01 * peak


def test_paper_safety(paper: Trajectory) -> None:
    assert_safe(paper, SIM_BOX)
    assert paper.solver_ok.all()
    assert np.max(np.hypot(paper.velocities_mps[..., 0], paper.velocities_mps[..., 1])) <= 0.52


# ----------------------------------------------------------------------------------- ring
@pytest.fixture(scope='module')
def ring() -> Trajectory:
    return simulate(MODEL, CONFIG, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                    ScriptedSwitch([1, 2, 3]), SimConfig(210.0))


def test_ring_gaps_radius_speed(ring: Trajectory) -> None:
    assert set(ring.switch_times_s) == {1, 2, 3}
    t = ring.t_s
    sel = (t >= 150.0) & (t <= 200.0)
    gaps = sorted_gaps(ring, (1, 2, 3))[sel]
    assert np.max(np.abs(gaps - SPACING)) <= 0.05
    for uav in (1, 2, 3):
        r, phi_dot = polar(ring, uav)
        assert np.max(np.abs(r[sel] - 1.0)) <= 0.05
        assert np.max(np.abs(phi_dot[sel] - 0.15)) <= 0.01
        assert np.max(r[t >= ring.switch_times_s[uav]]) <= 5.0 + 1e-6
    # The controllers' own view agrees: N_e = 3 and their gaps.
    sel_m = (ring.t_mpc_s >= 150.0) & (ring.t_mpc_s <= 200.0)
    assert np.all(ring.encircling_count[sel_m] == 3)
    assert np.nanmax(np.abs(ring.lead_gap_rad[sel_m] - SPACING)) <= 0.05


def test_ring_safety(ring: Trajectory) -> None:
    assert_safe(ring, SIM_BOX)
    for uav in (1, 2, 3):
        t_s = ring.switch_times_s[uav]
        assert max_setpoint_move(ring, uav, t_s, t_s + CONFIG.blend_time_s + 0.5) <= 0.5


# ----------------------------------------------------------------------------------- lab
@pytest.fixture(scope='module')
def lab() -> Trajectory:
    return simulate(MODEL, CONFIG, lab_mission(), LAB_INIT,
                    [TargetSpec((0.0, 0.0), appears_s=50.0)], ScriptedSwitch([1]),
                    SimConfig(140.0))


def test_lab_hover_then_formation(lab: Trajectory) -> None:
    t = lab.t_s
    hover = t < 20.0
    for uav in (1, 2, 3):
        c = lab.column(uav)
        assert np.all(lab.modes[hover, c] == MODE_HOVER)
        drift = lab.positions_m[hover, c] - np.asarray(LAB_INIT[uav])
        assert np.max(np.abs(drift)) <= 1e-6
    # L1: X-separations 1.7 and Y-separation 0 over [hover end + 10 s, t_s].
    t_s = lab.switch_times_s[1]
    assert 50.0 <= t_s <= 51.0
    sel = (t >= 30.0) & (t <= t_s)
    p = lab.positions_m
    c1, c2, c3 = lab.column(1), lab.column(2), lab.column(3)
    assert np.max(np.abs(p[sel, c2, 0] - p[sel, c1, 0] - 1.7)) <= 0.05
    assert np.max(np.abs(p[sel, c1, 0] - p[sel, c3, 0] - 1.7)) <= 0.05
    assert np.max(np.abs(p[sel, c2, 1] - p[sel, c1, 1])) <= 0.05
    assert np.max(np.abs(p[sel, c3, 1] - p[sel, c1, 1])) <= 0.05


def test_lab_encirclement_and_clear_points(lab: Trajectory) -> None:
    t = lab.t_s
    t_s = lab.switch_times_s[1]
    r, phi_dot = polar(lab, 1)
    late = t >= t_s + 60.0
    assert np.max(np.abs(r[late] - 1.0)) <= 0.05
    assert np.max(np.abs(phi_dot[late] - 0.15)) <= 0.01
    for uav, point in ((2, (2.1, 1.2)), (3, (-2.1, 1.2))):
        final = lab.positions_m[late, lab.column(uav)]
        assert np.max(np.hypot(*(final - np.asarray(point)).T)) <= 0.05


def test_lab_arena_and_separation(lab: Trajectory) -> None:
    assert_safe(lab, LAB_BOX)
    p = lab.positions_m
    assert np.max(np.abs(p[..., 0])) <= 2.5
    assert np.max(np.abs(p[..., 1])) <= 1.5


# ----------------------------------------------------------------------------------- moving
@pytest.fixture(scope='module')
def moving_single() -> Trajectory:
    # Issue 3: the target leaves (20, 2) at 0.05 m/s along +y; capacity 1 (UAV1).
    return simulate(MODEL, CONFIG, sim_mission(), SIM_INIT,
                    [TargetSpec((20.0, 2.0), (0.0, 0.05))], ScriptedSwitch([1]),
                    SimConfig(240.0))


@pytest.fixture(scope='module')
def moving_ring() -> Trajectory:
    # SPEC §9 `moving_target`: along -y, so that all three UAVs pass the 5 m gate (along +y UAV2
    # and UAV3 never come within 5 m of the target).
    return simulate(MODEL, CONFIG, sim_mission(), SIM_INIT,
                    [TargetSpec((20.0, 2.0), (0.0, -0.05))], ScriptedSwitch([1, 2, 3]),
                    SimConfig(240.0))


def test_moving_target_single(moving_single: Trajectory) -> None:
    t_s = moving_single.switch_times_s[1]
    r, phi_dot = polar(moving_single, 1)
    late = moving_single.t_s >= t_s + 60.0
    assert np.max(np.abs(r[late] - 1.0)) <= 0.10
    assert np.max(np.abs(phi_dot[late] - 0.15)) <= 0.02
    assert_safe(moving_single, SIM_BOX)


def test_moving_target_ring(moving_ring: Trajectory) -> None:
    assert set(moving_ring.switch_times_s) == {1, 2, 3}
    last = max(moving_ring.switch_times_s.values())
    late = moving_ring.t_s >= last + 60.0
    assert np.count_nonzero(late) > 50 * 40  # at least 40 s of evaluation
    gaps = sorted_gaps(moving_ring, (1, 2, 3))[late]
    assert np.max(np.abs(gaps - SPACING)) <= 0.10
    for uav in (1, 2, 3):
        r, phi_dot = polar(moving_ring, uav)
        assert np.max(np.abs(r[late] - 1.0)) <= 0.10
        assert np.max(np.abs(phi_dot[late] - 0.15)) <= 0.02
    assert_safe(moving_ring, SIM_BOX)


# ----------------------------------------------------------------------------------- robustness
@pytest.fixture(scope='module', params=[(1.2, 0.8), (0.8, 1.2)], ids=['x+20y-20', 'x-20y+20'])
def robust(request: pytest.FixtureRequest) -> Trajectory:
    plant = MODEL.perturbed(request.param)
    sim = SimConfig(240.0, position_noise_m=0.002, velocity_noise_mps=0.02, seed=7)
    return simulate(MODEL, CONFIG, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                    ScriptedSwitch([1]), sim, plant)


def test_robustness(robust: Trajectory) -> None:
    t = robust.t_s
    t_s = robust.switch_times_s[1]
    r, _ = polar(robust, 1)
    late = t >= t_s + 60.0
    assert abs(np.mean(r[late]) - 1.0) <= 0.05
    assert math.sqrt(np.mean((r[late] - 1.0) ** 2)) <= 0.10
    p = robust.positions_m
    offset = np.array([0.0, 1.7])
    e12 = p[:, 0] - p[:, 1] - offset
    e23 = p[:, 1] - p[:, 2] - offset
    before = (t >= 40.0) & (t <= t_s)
    after = t >= t_s + 40.0
    errors = np.concatenate([np.hypot(*e12[before].T), np.hypot(*e23[before].T),
                             np.hypot(*e23[after].T)])
    assert math.sqrt(np.mean(errors ** 2)) <= 0.10
    assert_safe(robust, SIM_BOX)


# ----------------------------------------------------------------------------------- failures
@pytest.fixture(scope='module')
def failing() -> Trajectory:
    # Ticks count per core (tick k at t = 0.5 k): formation (50-55 s), blend (77-81 s) and a long
    # encirclement outage (110-120 s, longer than the plan) that ends in the PD fallback.
    ticks = tuple(range(100, 110)) + tuple(range(154, 162)) + tuple(range(220, 240))
    config = ControlConfig(force_solver_failure_ticks=ticks)
    return simulate(MODEL, config, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                    ScriptedSwitch([1]), SimConfig(200.0))


def test_solver_failure_fallback(failing: Trajectory) -> None:
    failed = ~failing.solver_ok
    ticks = np.rint(failing.t_mpc_s / CONFIG.mpc_dt_s).astype(int)
    expected = np.isin(ticks, list(range(100, 110)) + list(range(154, 162))
                       + list(range(220, 240)))
    for c in range(3):
        assert np.array_equal(failed[:, c], expected)
    assert_safe(failing, SIM_BOX)
    for uav in (1, 2, 3):
        assert max_setpoint_move(failing, uav) <= 0.5
    # After the outage the encirclement recovers.
    r, phi_dot = polar(failing, 1)
    late = failing.t_s >= 150.0
    assert np.max(np.abs(r[late] - 1.0)) <= 0.05
    assert np.max(np.abs(phi_dot[late] - 0.15)) <= 0.01


# ----------------------------------------------------------------------------------- restart
def test_restart_mid_encirclement_no_jump() -> None:
    loop = ClosedLoop(MODEL, CONFIG, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                      ScriptedSwitch([1]), SimConfig(180.0), restarts_s={1: 77.0, 2: 120.0})
    traj = loop.run()
    # UAV1 restarts while blending (t_s = 75 s), UAV2 (then the chain head) in formation.
    assert max_setpoint_move(traj, 1, 76.0, 80.0) <= 0.5
    assert max_setpoint_move(traj, 2, 119.0, 123.0) <= 0.5
    c1 = traj.column(1)
    t = traj.t_s
    assert np.all(traj.modes[(t >= 77.0) & (t < 80.0), c1] == MODE_BLENDING)  # blend rebuilt
    r, _ = polar(traj, 1)
    assert np.max(np.abs(r[t >= 140.0] - 1.0)) <= 0.05
    assert np.max(np.abs(pair_distance(traj, 2, 3)[t >= 140.0] - 1.7)) <= 0.05
    assert_safe(traj, SIM_BOX)


def test_mpc_rate_logging_gives_the_same_run() -> None:
    full = simulate(MODEL, CONFIG, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                    ScriptedSwitch([1]), SimConfig(90.0))
    lean = simulate(MODEL, CONFIG, sim_mission(), SIM_INIT, [TargetSpec((20.0, 2.0))],
                    ScriptedSwitch([1]), SimConfig(90.0, log_inner=False))
    np.testing.assert_array_equal(lean.t_s, lean.t_mpc_s)
    np.testing.assert_allclose(lean.positions_m, full.positions_m[::25], atol=1e-12)
    np.testing.assert_allclose(lean.cost, full.cost, atol=1e-12, equal_nan=True)
    assert lean.switch_times_s == full.switch_times_s
