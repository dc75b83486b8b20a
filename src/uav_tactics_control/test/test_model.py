"""Unit tests of the identified model (SPEC §1) and the mission geometry."""

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from uav_tactics_control.mission import FormationPath, MissionGeometry, PathLeg
from uav_tactics_control.model import default_models_path, PlantModel
import yaml

MODELS_YAML = Path(__file__).resolve().parents[3] / 'config' / 'models.yaml'


@pytest.mark.parametrize('name, expected', [
    ('R1', (1.70, 2.60, 1.75, 0.50, 1.40, 0.50)),
    ('literal', (2.60, 1.70, 1.75, 1.40, 0.50, 0.50)),
    ('R2', (2.60, 1.70, 2.60, 1.40, 0.50, 1.40)),
])
def test_config_entries_match_spec(name: str, expected: tuple) -> None:
    model = PlantModel.from_config(name, MODELS_YAML)
    assert (model.a_x, model.b_x, model.k_x, model.a_y, model.b_y, model.k_y) == expected
    assert PlantModel.from_config(name) == model  # default path: the repository's file
    assert default_models_path() == MODELS_YAML


def test_from_dict_and_validation() -> None:
    data = yaml.safe_load(MODELS_YAML.read_text())['models']['R1']
    assert PlantModel.from_dict(data) == PlantModel.from_config('R1')
    with pytest.raises(ValueError, match='unknown model keys'):
        PlantModel.from_dict({**data, 'c_x': 1.0})
    with pytest.raises(ValueError, match='missing model keys'):
        PlantModel.from_dict({'a_x': 1.0})
    with pytest.raises(ValueError, match='k_x must be > 0'):
        PlantModel.from_dict({**data, 'k_x': 0.0})
    with pytest.raises(ValueError, match="model 'R9' not in"):
        PlantModel.from_config('R9')


def test_dc_gains_of_r1() -> None:
    model = PlantModel.from_config('R1')
    assert model.k_x / model.a_x == pytest.approx(1.029, abs=1e-3)
    assert model.k_y / model.a_y == pytest.approx(1.0)


@pytest.mark.parametrize('name', ['R1', 'literal', 'R2'])
@pytest.mark.parametrize('dt_s', [0.01, 0.1, 0.5])
def test_zoh_matches_scipy(name: str, dt_s: float) -> None:
    model = PlantModel.from_config(name)
    a, b = model.continuous()
    ad, bd = model.discretize(dt_s)
    ref = scipy.signal.cont2discrete((a, b, np.eye(4), np.zeros((4, 2))), dt_s, method='zoh')
    np.testing.assert_allclose(ad, ref[0], atol=1e-12)
    np.testing.assert_allclose(bd, ref[1], atol=1e-12)


def test_vectorised_step_and_disturbance() -> None:
    model = PlantModel.from_config('R1')
    rng = np.random.default_rng(0)
    states = rng.standard_normal((5, 4))
    inputs = rng.standard_normal((5, 2))
    accel = rng.standard_normal((5, 2))
    ad, bd = model.discretize(0.02)
    out = np.empty((5, 4))
    model.step(states, inputs, 0.02, out=out)
    np.testing.assert_allclose(out, states @ ad.T + inputs @ bd.T, atol=1e-14)
    # A constant acceleration w acts like an extra set-point w / k.
    with_acc = model.step(states, inputs, 0.02, accel)
    equiv = inputs + accel / np.array([model.k_x, model.k_y])
    np.testing.assert_allclose(with_acc, model.step(states, equiv, 0.02), atol=1e-14)


def test_feedforward_gives_zero_acceleration_and_altitude() -> None:
    model = PlantModel.from_config('R1')
    p = np.array([[3.0, -2.0], [20.0, 2.0]])
    v = np.array([[0.2, 0.0], [0.0, -0.1]])
    u = model.feedforward(p, v)
    acc = model.acceleration(np.hstack([p, v]), u)
    np.testing.assert_allclose(acc, 0.0, atol=1e-14)
    z = model.step_altitude(0.0, 1.0, model.altitude_tau_s)
    assert z == pytest.approx(1.0 - math.exp(-1.0))


def test_perturbed_keeps_dc_gain() -> None:
    model = PlantModel.from_config('R1')
    pert = model.perturbed((1.2, 0.8), (0.9, 1.1))
    assert pert.k_x / pert.a_x == pytest.approx(model.k_x / model.a_x)
    assert pert.k_y / pert.a_y == pytest.approx(model.k_y / model.a_y)
    assert pert.a_x == pytest.approx(1.2 * model.a_x)
    assert pert.b_y == pytest.approx(0.8 * 1.1 * model.b_y)
    with pytest.raises(ValueError):
        model.perturbed((0.0, 1.0))


def test_path_position_velocity_vectorised() -> None:
    path = FormationPath((0.0, 1.0), (PathLeg(20.0), PathLeg(10.0, (0.0, -0.2)),
                                      PathLeg(10.0, (0.0, 0.2))))
    assert path.hover_s == 20.0
    assert path.end_s == 40.0
    t = np.array([-1.0, 0.0, 10.0, 25.0, 30.0, 35.0, 40.0, 100.0])
    pos = path.position(t)
    vel = path.velocity(t)
    np.testing.assert_allclose(pos[:, 1], [1.0, 1.0, 1.0, 0.0, -1.0, 0.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(vel[:, 1], [0.0, 0.0, 0.0, -0.2, 0.2, 0.2, 0.0, 0.0])
    assert path.position(25.0).shape == (2,)
    buf = np.zeros((3, 4))
    path.position_velocity_into(np.array([25.0, 35.0, 50.0]), buf)
    np.testing.assert_allclose(buf[:, 1], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(buf[:, 3], [-0.2, 0.2, 0.0])


def test_mission_validation() -> None:
    path = FormationPath((0.0, 0.0), (PathLeg(10.0, (0.2, 0.0)),))
    mission = MissionGeometry(path, {1: [0, 0], 2: [0, -1.7]})
    assert mission.slots_m[2] == (0.0, -1.7)
    np.testing.assert_allclose(mission.slot_position(2, 5.0), [1.0, -1.7])
    with pytest.raises(ValueError, match='topology must be one of'):
        MissionGeometry(path, {1: (0, 0)}, topology='ring')
    with pytest.raises(ValueError, match='setpoint_box'):
        MissionGeometry(path, {1: (0, 0)}, setpoint_box=((1, 0), (0, 1), (0, 1)))
    with pytest.raises(ValueError, match='UAV 3 has no slot'):
        mission.slot(3)
    with pytest.raises(ValueError, match='duration_s must be > 0'):
        PathLeg(0.0)


def test_path_fast_paths_match_vectorised() -> None:
    path = FormationPath((0.0, 1.0), (PathLeg(20.0), PathLeg(10.0, (0.0, -0.2)),
                                      PathLeg(10.0, (0.1, 0.2))))
    buf = np.zeros((8, 4))
    for t in np.linspace(-1.0, 50.0, 103):
        times = np.maximum(t, 0.0) + 0.5 * np.arange(1, 9)
        path.position_velocity_into(times, buf)
        np.testing.assert_allclose(buf[:, :2], path.position(times), atol=1e-12)
        np.testing.assert_allclose(buf[:, 2:], path.velocity(times), atol=1e-12)
        x, y, vx, vy = path.state(t)
        np.testing.assert_allclose([x, y], path.position(t), atol=1e-12)
        np.testing.assert_allclose([vx, vy], path.velocity(t), atol=1e-12)
