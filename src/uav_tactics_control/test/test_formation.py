"""Formation LMPC (SPEC §2, §9): full cost, constraints, DAQP vs OSQP, QP failure status."""

import math

import numpy as np
import pytest

from uav_tactics_control.formation import FormationMpc, prediction_matrices
from uav_tactics_control.model import PlantModel
from uav_tactics_control.qp import DenseQp

MODEL = PlantModel.from_config('R1')
BOX = ((-2.5, 2.5), (-1.5, 1.5))


def make(solver: str = 'daqp', box: tuple = ((-50.0, 100.0), (-50.0, 50.0))) -> FormationMpc:
    return FormationMpc(MODEL, 0.5, 8, (20.0, 20.0, 5.0, 5.0), (0.5, 0.5), 1e4, box, 0.5, 0.6, 3,
                        solver, None, 0.3)


def head_reference(t_s: float, start: tuple, velocity: tuple, m: int = 8) -> np.ndarray:
    steps = (np.arange(1, m + 1) * 0.5 + t_s)[:, None]
    ref = np.zeros((m, 4))
    ref[:, :2] = np.asarray(start) + steps * np.asarray(velocity)
    ref[:, 2:] = velocity
    return ref


def direct_cost(mpc: FormationMpc, own: np.ndarray, u_prev: np.ndarray, ref: np.ndarray,
                plan: np.ndarray, encirclers: list) -> float:
    """Recompute J of S-4 and the slack penalty by simulating the plan."""
    ad, bd = MODEL.discretize(0.5)
    x = own.copy()
    prev = u_prev.copy()
    q = np.array([20.0, 20.0, 5.0, 5.0])
    total = 0.0
    directions = np.array([[1, 0], [math.sqrt(.5), math.sqrt(.5)], [0, 1],
                           [-math.sqrt(.5), math.sqrt(.5)]])
    for step in range(mpc.horizon):
        du = plan[step] - prev
        total += 0.5 * du @ du
        prev = plan[step]
        x = ad @ x + bd @ plan[step]
        e = x - ref[step]
        total += e @ (q * e)
        violation = max(0.0, float(np.max(np.abs(directions @ x[2:]))) - 0.5)
        for pos, vel, normal in encirclers:
            peer = pos + (step + 1) * 0.5 * vel
            violation = max(violation, 0.6 - float(normal @ (x[:2] - peer)))
        total += 1e4 * violation ** 2
    return total


def test_prediction_matrices_match_simulation() -> None:
    ad, bd = MODEL.discretize(0.5)
    phi, gamma, gamma1 = prediction_matrices(ad, bd, 4)
    rng = np.random.default_rng(1)
    x0 = rng.standard_normal(4)
    u = rng.standard_normal((4, 2))
    x = x0.copy()
    stacked = phi @ x0 + gamma @ u.reshape(-1)
    for step in range(4):
        x = ad @ x + bd @ u[step]
        np.testing.assert_allclose(stacked[4 * step:4 * step + 4], x, atol=1e-12)
    np.testing.assert_allclose(gamma1, gamma @ np.tile(np.eye(2), (4, 1)))


@pytest.mark.parametrize('solver', ['daqp', 'osqp'])
def test_head_cost_and_constraints(solver: str) -> None:
    mpc = make(solver, BOX)
    own = np.array([2.0, 1.2, 0.3, 0.2])
    u_prev = MODEL.feedforward(own[:2], own[2:])
    ref = head_reference(0.0, (2.4, 1.4), (0.0, 0.2))  # drives toward the box corner
    sol = mpc.solve(own, u_prev, ref)
    assert sol.qp.ok
    plan = sol.plan_m
    assert np.all(plan[:, 0] <= 2.5 + 1e-6) and np.all(plan[:, 1] <= 1.5 + 1e-6)
    steps = np.diff(np.vstack([u_prev, plan]), axis=0)
    assert np.max(np.abs(steps)) <= 0.3 + 1e-6
    assert sol.cost == pytest.approx(direct_cost(mpc, own, u_prev, ref, plan, []), rel=1e-6)


def test_separation_half_plane_is_respected() -> None:
    mpc = make()
    own = np.array([10.0, 0.0, 0.2, 0.0])
    u_prev = MODEL.feedforward(own[:2], own[2:])
    ref = head_reference(0.0, (12.0, 0.0), (0.2, 0.0))  # the slot lies beyond the encircler
    encircler = (np.array([11.0, 0.05]), np.array([0.0, 0.0]))
    free = mpc.solve(own, u_prev, ref)
    sol = mpc.solve(own, u_prev, ref, [encircler])
    assert sol.qp.ok
    ad, bd = MODEL.discretize(0.5)

    def closest(plan: np.ndarray) -> float:
        x = own.copy()
        dists = []
        for u in plan:
            x = ad @ x + bd @ u
            dists.append(np.hypot(*(x[:2] - encircler[0])))
        return min(dists)

    normal = (own[:2] - encircler[0]) / np.hypot(*(own[:2] - encircler[0]))
    assert closest(free.plan_m) < 0.6
    assert closest(sol.plan_m) >= 0.6 - 1e-3
    assert sol.cost == pytest.approx(direct_cost(mpc, own, u_prev, ref, sol.plan_m,
                                                 [(*encircler, normal)]), rel=1e-6)
    # Rows are released again when the encircler goes away.
    again = mpc.solve(own, u_prev, ref, [])
    np.testing.assert_allclose(again.input_m, free.input_m, atol=1e-9)


@pytest.mark.parametrize('seed', range(6))
def test_daqp_and_osqp_agree_on_first_input(seed: int) -> None:
    rng = np.random.default_rng(seed)
    daqp_mpc, osqp_mpc = make('daqp', BOX), make('osqp', BOX)
    own = np.concatenate([rng.uniform(-2.0, 2.0, 2), rng.uniform(-0.4, 0.4, 2)])
    u_prev = MODEL.feedforward(own[:2], own[2:]) + rng.normal(0.0, 0.1, 2)
    u_prev = np.clip(u_prev, [-2.5, -1.5], [2.5, 1.5])
    ref = head_reference(0.0, tuple(rng.uniform(-2.0, 2.0, 2)), tuple(rng.uniform(-.3, .3, 2)))
    enc = [(own[:2] + rng.uniform(-0.8, 0.8, 2), rng.uniform(-0.2, 0.2, 2))] if seed % 2 else []
    a = daqp_mpc.solve(own, u_prev, ref, enc)
    b = osqp_mpc.solve(own, u_prev, ref, enc)
    assert a.qp.ok and b.qp.ok
    np.testing.assert_allclose(a.input_m, b.input_m, atol=1e-4)
    assert a.cost == pytest.approx(b.cost, rel=1e-4, abs=1e-6)


@pytest.mark.parametrize('solver', ['daqp', 'osqp'])
def test_infeasible_qp_is_a_status_not_an_exception(solver: str) -> None:
    qp = DenseQp(np.eye(2), np.array([[1.0, 1.0]]), solver)
    qp.lower[:] = [-1.0, -1.0, 5.0]  # x1 + x2 >= 5 with |x| <= 1
    qp.upper[:] = [1.0, 1.0, np.inf]
    result = qp.solve()
    assert not result.ok
    assert math.isnan(result.objective)
    assert result.status
