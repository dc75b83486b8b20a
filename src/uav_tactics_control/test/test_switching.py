"""Blend (S-21), speed governor and set-point limits of the inner loop."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from uav_tactics_control.core import (ControlConfig, ENCIRCLEMENT, FORMATION, MODE_BLENDING,
                                      MODE_ENCIRCLEMENT, MODE_FORMATION, PeerInfo, TacticInput,
                                      UavControlCore)
from uav_tactics_control.mission import FormationPath, MissionGeometry, PathLeg
from uav_tactics_control.model import PlantModel
from uav_tactics_control.switching import blend_factor, limit_speed

MODEL = PlantModel.from_config('R1')
BOX = ((-2.5, 2.5), (-1.5, 1.5), (0.0, 2.8))


def test_blend_factor() -> None:
    assert blend_factor(74.0, 75.0, 5.0) == 0.0
    assert blend_factor(77.5, 75.0, 5.0) == pytest.approx(0.5)
    assert blend_factor(90.0, 75.0, 5.0) == 1.0
    assert blend_factor(75.0, 75.0, 0.0) == 1.0


def test_speed_governor() -> None:
    # Below the limit with a gentle command: unchanged.
    assert limit_speed(MODEL, 0.0, 0.0, 0.2, 0.0, 0.4, 0.0, 0.5, 4.0) == (0.4, 0.0)
    # Above the limit, accelerating: the along-track acceleration becomes a braking one.
    x_d, y_d = limit_speed(MODEL, 0.0, 0.0, 0.6, 0.0, 3.0, 0.7, 0.5, 4.0)
    acc = MODEL.acceleration(np.array([0.0, 0.0, 0.6, 0.0]), np.array([x_d, y_d]))
    assert acc[0] == pytest.approx(4.0 * (0.5 - 0.6))
    assert acc[1] == pytest.approx(MODEL.k_y * 0.7)  # the perpendicular part is kept


def _mission() -> MissionGeometry:
    path = FormationPath((0.0, 1.0), (PathLeg(5.0), PathLeg(100.0, (0.0, -0.2))))
    return MissionGeometry(path, {1: (0.0, 0.0), 2: (1.7, 0.0)}, 'star', {2: (2.1, 1.2)}, 1.0, BOX)


finite = st.floats(-1e6, 1e6, allow_nan=False)
anything = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf))


@settings(max_examples=150, deadline=None)
@given(state=st.tuples(anything, anything, anything, anything), t=st.floats(0.0, 200.0),
       tactic=st.sampled_from([FORMATION, ENCIRCLEMENT]))
def test_inner_tick_always_finite_and_boxed(state: tuple, t: float, tactic: int) -> None:
    core = UavControlCore(1, MODEL, ControlConfig(), _mission())
    core.mpc_tick(t, (0.5, 0.8, 0.1, -0.1), TacticInput(tactic, max(t - 1.0, 0.0), (0.0, 0.0)))
    core.mpc_tick(t + 0.5, state, TacticInput(tactic, max(t - 1.0, 0.0), (0.0, 0.0)))
    for dt in (0.0, 0.02, 3.0):
        sp = core.inner_tick(t + 0.5 + dt, state)
        assert all(math.isfinite(v) for v in sp)
        for axis in range(3):
            assert BOX[axis][0] <= sp[axis] <= BOX[axis][1]


def test_blend_modes_and_bumpless_start() -> None:
    mission = _mission()
    core = UavControlCore(1, MODEL, ControlConfig(), mission)
    state = np.array([0.0, 1.0, 0.0, 0.0])
    peers = {2: PeerInfo(FORMATION, (1.7, 1.0), (0.0, 0.0), True)}
    sp = None
    for k in range(20):  # formation from t = 5 s to 15 s, then switch at t = 15 s
        t = 5.0 + 0.5 * k
        out = core.mpc_tick(t, state, TacticInput(FORMATION, 0.0, (0.0, 0.0)), peers)
        assert out.mode == MODE_FORMATION
        for i in range(25):
            sp = core.inner_tick(t + 0.02 * i, state)
            state = MODEL.step(state[None], np.array([sp[:2]]), 0.02)[0]
    before = np.array(sp[:2])
    out = core.mpc_tick(15.0, state, TacticInput(ENCIRCLEMENT, 15.0, (0.0, 0.0)), peers)
    assert out.mode == MODE_BLENDING and out.blend == 0.0  # the blend starts at t_s
    assert np.isfinite(out.cost) and out.encirclement_input is not None
    first = np.array(core.inner_tick(15.0, state)[:2])
    assert np.hypot(*(first - before)) <= 0.05  # bumpless
    out = core.mpc_tick(17.5, state, TacticInput(ENCIRCLEMENT, 15.0, (0.0, 0.0)), peers)
    assert out.mode == MODE_BLENDING and out.blend == pytest.approx(0.5)
    assert math.isnan(out.separation_error_m) and math.isfinite(out.radius_m)
    out = core.mpc_tick(20.0, state, TacticInput(ENCIRCLEMENT, 15.0, (0.0, 0.0)), peers)
    assert out.mode == MODE_ENCIRCLEMENT and out.formation_input_m is None
    assert core.mode_at(20.0) == MODE_ENCIRCLEMENT
