"""Tests of the sim's pure world: plant, altitude, targets, timing and the injected faults."""

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from qball_driver.sim_core import (
    faults_from_specs, FaultWindow, plant_for_scenario, SimConfig, SimError, SimWorld,
    TargetConfig)
from uav_tactics_control.model import PlantModel
from uav_tactics_control.scenario import scenario_from_dict
import yaml

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / 'config' / 'scenarios' / 'paper_sim.yaml'


def paper_dict() -> dict:
    return yaml.safe_load(PAPER.read_text(encoding='utf-8'))


def plant() -> PlantModel:
    return PlantModel.from_config('R1')


def world(faults: tuple[FaultWindow, ...] = (), **kwargs: object) -> SimWorld:
    values: dict[str, object] = {
        'uav_ids': (1, 2, 3), 'initial_m': ((0.0, 2.0, 1.0), (0.0, 0.0, 1.0), (0.0, -2.0, 1.0)),
        'faults': faults, 'seed': 7, 'duration_s': 60.0}
    values.update(kwargs)
    return SimWorld(SimConfig(**values), plant())  # type: ignore[arg-type]


def test_paper_scenario_configuration() -> None:
    scenario = scenario_from_dict(paper_dict(), 'paper_sim')
    config = SimConfig.from_scenario(scenario)
    w = SimWorld(config, plant_for_scenario(scenario))
    assert config.uav_ids == (1, 2, 3)
    assert config.initial_m == ((0.0, 2.0, 1.0), (0.0, 0.0, 1.0), (0.0, -2.0, 1.0))
    assert w.substeps == 2 and w.decision_every == 25 and w.last_tick == 12000
    assert w.target_ids() == (1,)
    positions, visible = w.targets()
    assert positions[0, :3].tolist() == [20.0, 2.0, 0.0] and visible.tolist() == [True]
    ground = SimConfig.from_scenario(scenario, start_airborne=False, duration_s=5.0)
    assert [p[2] for p in ground.initial_m] == [0.0, 0.0, 0.0] and ground.duration_s == 5.0


@pytest.mark.parametrize('change, message', [
    ({'sim_rate_hz': 120.0}, 'whole multiple'),
    ({'sim_rate_hz': 50.0}, '>= 100 Hz'),
    ({'decision_dt_s': 0.51}, 'whole number of inner-loop ticks'),
    ({'uav_ids': (2, 1)}, 'unique and ascending'),
    ({'initial_m': ((0.0, 0.0, 1.0),)}, 'one (x, y, z) per UAV'),
    ({'duration_s': 0.0}, 'duration_s must be > 0'),
    ({'faults': (FaultWindow('latency', 0.0, math.inf, uav_ids=(9,)),)}, 'unknown UAV ids'),
])
def test_invalid_configuration_is_rejected(change: dict, message: str) -> None:
    with pytest.raises(SimError, match=message.replace('(', r'\(').replace(')', r'\)')):
        world(**change)


def test_fault_specs_are_resolved_and_checked() -> None:
    faults = faults_from_specs([
        {'kind': 'mocap_dropout', 'start_s': 2.0, 'duration_s': 1.5, 'uav_ids': [2]},
        {'kind': 'pose_noise', 'start_s': 0.0, 'values': {'position_std_m': 0.1}},
        {'kind': 'kill_node', 'start_s': 3.0},  # not the sim's: skipped
        {'kind': 'mocap_dropout', 'start_s': 1.0, 'duration_s': 1.0,
         'values': {'target_ids': [1]}},
    ], (1, 2, 3))
    assert [f.kind for f in faults] == ['mocap_dropout', 'pose_noise', 'mocap_dropout']
    assert (faults[0].start_s, faults[0].end_s, faults[0].uav_ids) == (2.0, 3.5, (2,))
    assert faults[1].end_s == math.inf and faults[1].uav_ids == (1, 2, 3)
    assert faults[2].uav_ids == () and faults[2].target_ids == (1,)
    with pytest.raises(SimError, match="unknown value 'sigma'"):
        faults_from_specs([{'kind': 'pose_noise', 'start_s': 0.0, 'values': {'sigma': 1.0}}],
                          (1,))
    with pytest.raises(SimError, match="unknown key 'begin_s'"):
        faults_from_specs([{'kind': 'wind', 'begin_s': 0.0}], (1,))
    with pytest.raises(SimError, match='position_std_m must be finite and >= 0'):
        faults_from_specs([{'kind': 'pose_noise', 'start_s': 0.0,
                            'values': {'position_std_m': -1.0}}], (1,))


def test_scenario_faults_reach_the_world() -> None:
    data = paper_dict()
    data['faults'] = [{'kind': 'mocap_dropout', 'start_s': 1.0, 'duration_s': 0.5,
                       'uav_ids': [3]}]
    data['plant'] = {'measurement_noise': [0.01, 0.02], 'disturbance_rms_mps2': 0.1}
    scenario = scenario_from_dict(data, 'x')
    config = SimConfig.from_scenario(scenario)
    assert config.faults[0].uav_ids == (3,) and config.faults[0].end_s == 1.5
    assert config.measurement_noise == (0.01, 0.02) and config.disturbance_rms_mps2 == 0.1
    off = SimConfig.from_scenario(scenario, use_scenario_faults=False)
    assert off.faults == () and off.measurement_noise == (0.0, 0.0)
    assert off.disturbance_rms_mps2 == 0.0


def test_without_setpoint_every_uav_holds_its_initial_position() -> None:
    w = world()
    start = w.true_state().copy()
    for _ in range(500):
        w.advance()
    np.testing.assert_allclose(w.true_state(), start, atol=1e-12)


def test_integration_is_the_plant_model_with_zero_order_hold() -> None:
    w = world()
    model = plant()
    states = np.array([[0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, -2.0, 0.0, 0.0]])
    z = np.array([1.0, 1.0, 1.0])
    rng = np.random.default_rng(3)
    for _ in range(50):
        sp = rng.uniform(-3.0, 3.0, size=(3, 3))
        for i in range(3):
            w.set_setpoint(i, *sp[i])
        for _ in range(2):  # 100 Hz integration, 50 Hz ticks
            states = model.step(states, sp[:, :2], 0.01)
            z = model.step_altitude(z, sp[:, 2], 0.01)
        w.advance()
    true = w.true_state()
    np.testing.assert_allclose(true[:, 0:2], states[:, 0:2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(true[:, 3:5], states[:, 2:4], rtol=0, atol=1e-12)
    np.testing.assert_allclose(true[:, 2], z, rtol=0, atol=1e-12)


def test_altitude_is_first_order_and_setpoints_are_clamped_to_the_arena() -> None:
    w = world(arena=((-10.0, 10.0), (-10.0, 10.0), (0.0, 3.0)))
    assert w.set_setpoint(0, 0.0, 2.0, 2.0) is False
    for _ in range(50):  # 1 s
        w.advance()
    tau = plant().altitude_tau_s
    assert w.true_state()[0, 2] == pytest.approx(2.0 - math.exp(-1.0 / tau), abs=1e-12)
    assert w.true_state()[0, 5] == pytest.approx(math.exp(-1.0 / tau) / tau, abs=1e-12)
    assert w.set_setpoint(1, 50.0, -50.0, 9.0) is True
    assert w.held_setpoint(1) == (10.0, -10.0, 3.0)


def test_ticks_and_stamps_are_counted_in_integers() -> None:
    w = world()
    assert w.stamp_ns(12000) == 240 * 10**9 and w.stamp_ns(1) == 20_000_000
    assert w.is_decision_tick(0) and w.is_decision_tick(25) and not w.is_decision_tick(24)
    w30 = world(inner_rate_hz=30.0, sim_rate_hz=120.0, decision_dt_s=0.5)
    assert w30.stamp_ns(1) == 33_333_333 and w30.stamp_ns(3) == 10**8
    assert w30.stamp_ns(30 * 240) == 240 * 10**9 and w30.decision_every == 15
    w.k = w.last_tick - 1
    w.advance()
    assert w.finished


def test_targets_appear_and_move() -> None:
    targets = (TargetConfig(1, (20.0, 2.0)),
               TargetConfig(2, (20.0, 2.0), velocity_mps=(0.0, -0.05), appear_s=1.0))
    w = world(targets=targets)
    positions, visible = w.targets()
    assert visible.tolist() == [True, False]
    for _ in range(49):
        w.advance()
    assert w.targets()[1].tolist() == [True, False]
    w.advance()  # t = 1.0
    assert w.targets()[1].tolist() == [True, True]
    for _ in range(100):  # t = 3.0
        w.advance()
    positions, _ = w.targets()
    np.testing.assert_allclose(positions[1], [20.0, 2.0 - 0.1, 0.0, 0.0, -0.05, 0.0], atol=1e-12)
    np.testing.assert_allclose(positions[0], [20.0, 2.0, 0.0, 0.0, 0.0, 0.0])


def test_mocap_dropout_window_per_body() -> None:
    faults = faults_from_specs([
        {'kind': 'mocap_dropout', 'start_s': 1.0, 'duration_s': 0.5, 'uav_ids': [2]},
        {'kind': 'mocap_dropout', 'start_s': 0.2, 'duration_s': 0.2,
         'values': {'target_ids': [1]}}], (1, 2, 3))
    w = world(faults=faults, targets=(TargetConfig(1, (5.0, 0.0)),))
    seen = []
    target_seen = []
    for _ in range(100):
        seen.append(w.uav_visible().tolist())
        target_seen.append(bool(w.targets()[1][0]))
        w.advance()
    hidden = [k for k, v in enumerate(seen) if not v[1]]
    assert hidden == list(range(50, 75))  # [1.0 s, 1.5 s) at 50 Hz
    assert all(v[0] and v[2] for v in seen)
    assert [k for k, v in enumerate(target_seen) if not v] == list(range(10, 20))


def test_pose_noise_statistics_and_window() -> None:
    faults = faults_from_specs([{'kind': 'pose_noise', 'start_s': 1.0, 'duration_s': 40.0,
                                 'uav_ids': [1, 3],
                                 'values': {'position_std_m': 0.05,
                                            'velocity_std_mps': 0.02}}], (1, 2, 3))
    w = world(faults=faults)
    errors = []
    before = []
    for _ in range(2100):
        err = w.measured() - w.true_state()
        (errors if 1.0 <= w.time_s() < 41.0 else before).append(err.copy())
        w.advance()
    e = np.array(errors)
    assert np.all(np.array(before) == 0.0)
    assert np.all(e[:, 1] == 0.0)  # UAV2 is not in the fault
    for i in (0, 2):
        std = e[:, i].std(axis=0)
        np.testing.assert_allclose(std[:3], 0.05, rtol=0.08)
        np.testing.assert_allclose(std[3:], 0.02, rtol=0.08)
        assert np.all(np.abs(e[:, i].mean(axis=0)) < 0.1 * np.array([0.05] * 3 + [0.02] * 3))


def test_latency_delays_the_published_pose() -> None:
    faults = faults_from_specs([{'kind': 'latency', 'start_s': 0.0, 'uav_ids': [1],
                                 'values': {'latency_s': 0.1}}], (1, 2, 3))
    w = world(faults=faults)
    history = []
    for k in range(60):
        w.set_setpoint(0, 0.05 * k, 2.0, 1.0)
        history.append(w.true_state().copy())
        if k >= 5:
            np.testing.assert_array_equal(w.measured()[0], history[k - 5][0])
            np.testing.assert_array_equal(w.measured()[1], history[k][1])
        w.advance()
    assert history[-1][0, 0] > 0.5  # it did move


def test_wind_is_an_ornstein_uhlenbeck_acceleration() -> None:
    w = world(disturbance_rms_mps2=0.3, disturbance_tau_s=2.0)
    samples = []
    for _ in range(6000):
        w.advance()
        samples.append(w._ou[0].copy())  # the always-on process, (N, 2)
    a = np.array(samples)  # one sample per inner tick (every second integration step)
    assert a.std() == pytest.approx(0.3, rel=0.15)
    lag = 100  # 2 s = tau at 50 Hz
    x = a[:, :, :].reshape(len(a), -1)
    corr = np.mean([np.corrcoef(x[:-lag, j], x[lag:, j])[0, 1] for j in range(x.shape[1])])
    assert corr == pytest.approx(math.exp(-1.0), abs=0.12)
    assert np.abs(w.true_state()[:, 0:2] - np.array([[0, 2], [0, 0], [0, -2]])).max() > 0.01


def test_constant_wind_in_its_window_displaces_the_vehicle() -> None:
    faults = faults_from_specs([{'kind': 'wind', 'start_s': 1.0, 'duration_s': 30.0,
                                 'uav_ids': [2], 'values': {'mean_mps2': [0.17, 0.0]}}],
                               (1, 2, 3))
    w = world(faults=faults)
    for _ in range(50):
        w.advance()
    assert w.true_state()[1, 0] == 0.0  # before the window
    for _ in range(1000):  # 20 s: settled (poles at about -0.9 and -1.7 rad/s)
        w.advance()
    # Steady state of x'' = -a x - b x' + k u + w with the hold input u = 0: x = w / a.
    assert w.true_state()[1, 0] == pytest.approx(0.17 / plant().a_x, abs=1e-4)
    assert w.true_state()[0, 0] == 0.0 and w.true_state()[2, 0] == 0.0


def test_runs_are_reproducible_and_effects_use_separate_streams() -> None:
    def run(**kwargs: object) -> np.ndarray:
        w = world(**kwargs)
        out = []
        for k in range(300):
            w.set_setpoint(0, 0.01 * k, 2.0, 1.0)
            w.advance()
            out.append(w.measured().copy())
        return np.array(out)

    noisy = {'measurement_noise': (0.01, 0.01)}
    a = run(**noisy, disturbance_rms_mps2=0.2)
    b = run(**noisy, disturbance_rms_mps2=0.2)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != run(**noisy, disturbance_rms_mps2=0.2, seed=8).tobytes()
    # The noise drawn does not depend on whether the wind is on (separate generators).
    plain = world(**noisy)
    windy = world(**noisy, disturbance_rms_mps2=0.2)
    for _ in range(20):
        plain.advance()
        windy.advance()
    err_plain = plain.measured() - plain.true_state()
    err_windy = windy.measured() - windy.true_state()
    np.testing.assert_allclose(err_plain, err_windy, atol=1e-15)


def test_plant_perturbation_from_the_scenario() -> None:
    data = paper_dict()
    data['plant'] = {'scale_x': [1.2, 1.2, 1.2], 'scale_y': [0.8, 1.0, 0.8]}
    scenario = scenario_from_dict(copy.deepcopy(data), 'x')
    p = plant_for_scenario(scenario)
    base = plant()
    assert p.k_x / p.a_x == pytest.approx(base.k_x / base.a_x)
    assert p.k_y / p.a_y == pytest.approx(base.k_y / base.a_y)
    assert (p.a_x, p.b_x, p.a_y, p.b_y) == pytest.approx(
        (1.2 * base.a_x, 1.2 * base.b_x, 0.8 * base.a_y, base.b_y))
    data['plant'] = {'scale_x': [1.0, 1.0, 1.1]}
    p = plant_for_scenario(scenario_from_dict(data, 'x'))
    assert p.k_x == pytest.approx(1.1 * base.k_x) and p.a_x == base.a_x
    assert plant_for_scenario(scenario_from_dict(paper_dict(), 'x')) == base
