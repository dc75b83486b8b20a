"""Feedback linearisation (SPEC §3) and the encirclement LMPC (§4): exactness, cost, solvers."""

import math

import numpy as np
import pytest
import scipy.integrate

from uav_tactics_control.encirclement import (EncirclementMpc, fl_setpoint, polar_acceleration,
                                              polar_state)
from uav_tactics_control.model import PlantModel

CFG = {'dt_s': 0.5, 'horizon': 8, 'alpha_r': 1.0, 'beta': 20.0, 'rho': 2.0, 'zeta': 2.0,
       'r_u_diag': (0.5, 2.0), 'r_delta_diag': (1.0, 4.0), 'u_max': (0.5, 0.25), 'r_min_m': 0.2,
       'r_max_m': 5.0, 'r_dot_max_mps': 0.5, 'slack_weight': 1e4}


@pytest.mark.parametrize('name', ['R1', 'literal', 'R2'])
@pytest.mark.parametrize('target_velocity', [(0.0, 0.0), (0.05, -0.03)])
def test_fl_polar_states_follow_double_integrator(name: str, target_velocity: tuple) -> None:
    model = PlantModel.from_config(name)
    u1, u2 = 0.02, -0.01
    xo0, yo0 = 20.0, 2.0
    vxo, vyo = target_velocity

    def rhs(t: float, s: np.ndarray) -> list[float]:
        xo, yo = xo0 + vxo * t, yo0 + vyo * t
        x_d, y_d = fl_setpoint(model, s[0], s[1], s[2], s[3], xo, yo, vxo, vyo, u1, u2)
        return [s[2], s[3], -model.a_x * s[0] - model.b_x * s[2] + model.k_x * x_d,
                -model.a_y * s[1] - model.b_y * s[3] + model.k_y * y_d]

    s0 = [18.0, 3.5, 0.1, -0.05]
    r0, phi0, rd0, wd0 = polar_state(*s0, xo0, yo0, vxo, vyo)
    t_eval = np.linspace(0.0, 8.0, 41)
    sol = scipy.integrate.solve_ivp(rhs, (0.0, 8.0), s0, t_eval=t_eval, rtol=1e-11, atol=1e-12,
                                    method='DOP853')
    for k, t in enumerate(t_eval):
        r, phi, _, _ = polar_state(*sol.y[:, k], xo0 + vxo * t, yo0 + vyo * t, vxo, vyo)
        assert r == pytest.approx(r0 + rd0 * t + 0.5 * u1 * t * t, abs=1e-7)
        expected_phi = phi0 + wd0 * t + 0.5 * u2 * t * t
        assert math.remainder(phi - expected_phi, 2.0 * math.pi) == pytest.approx(0.0, abs=1e-7)


def test_polar_acceleration_inverts_fl() -> None:
    model = PlantModel.from_config('R1')
    state = (19.2, 2.7, -0.1, 0.15)
    target = (20.0, 2.0, 0.0, 0.05)
    x_d, y_d = fl_setpoint(model, *state, *target, 0.3, -0.12)
    r_dd, phi_dd = polar_acceleration(model, *state, *target, x_d, y_d)
    assert r_dd == pytest.approx(0.3, abs=1e-12)
    assert phi_dd == pytest.approx(-0.12, abs=1e-12)
    # Guard: the FL is finite at the target itself.
    guarded = fl_setpoint(model, 20.0, 2.0, 0.0, 0.0, *target, 0.1, 0.1)
    assert all(math.isfinite(v) for v in guarded)


CASES = [
    # r0, rd0, w0, w_di, lag_err, lead_err, u_prev, w_max, team
    (4.9, 0.0, 0.0, 0.15, 0.0, 0.0, (0.0, 0.0), 0.1, False),   # approach, speed bound binds
    (1.0, 0.0, 0.15, 0.15, 0.0, 0.0, (0.0, 0.0), 0.5, False),  # on the circle
    (4.95, 0.45, 0.3, 0.2, 0.4, -0.4, (0.3, -0.1), 0.1, True),  # leaving: soft r_max, rd bounds
    (0.3, -0.45, 0.45, 0.2, -1.0, 1.0, (-0.5, 0.2), 0.5, True),  # near r_min, team spacing
    (2.0, 0.1, -0.2, 0.15, 0.2, 0.1, (0.1, 0.05), 0.25, True),
]


def _direct_cost(mpc: EncirclementMpc, case: tuple, plan: np.ndarray) -> float:
    """Recompute J of S-14 plus the slack penalty from a plan by forward simulation."""
    r0, rd0, w0, w_di, lag_err, lead_err, u_prev, w_max, team = case
    dt = mpc.dt_s
    r, rd, psi, w = r0, rd0, 0.0, w0
    total = 0.0
    prev = np.asarray(u_prev)
    rho, zeta = (2.0, 2.0) if team else (0.0, 0.0)
    for j in range(mpc.horizon):
        u = plan[j]
        total += 0.5 * u[0] ** 2 + 2.0 * u[1] ** 2 + (u[0] - prev[0]) ** 2 \
            + 4.0 * (u[1] - prev[1]) ** 2
        prev = u
        r += rd * dt + 0.5 * u[0] * dt * dt
        rd += u[0] * dt
        psi += w * dt + 0.5 * u[1] * dt * dt
        w += u[1] * dt
        jd = (j + 1) * dt
        total += (r - 1.0) ** 2 + 20.0 * (w - w_di) ** 2
        total += rho * (lag_err + psi - jd * 0.15) ** 2 + zeta * (lead_err + jd * 0.15 - psi) ** 2
        violation = max(0.0, r - 5.0, 0.2 - r, abs(rd) - 0.5, abs(w) - w_max)
        total += 1e4 * violation ** 2
    return total


@pytest.mark.parametrize('case', CASES)
def test_daqp_osqp_agree_and_cost_is_full_objective(case: tuple) -> None:
    results = {}
    for solver in ('daqp', 'osqp'):
        mpc = EncirclementMpc(**CFG, solver=solver)
        r0, rd0, w0, w_di, lag_err, lead_err, u_prev, w_max, team = case
        sol = mpc.solve(r0, rd0, w0, w_di, 0.15, 1.0, lag_err, lead_err, np.array(u_prev),
                        w_max, team)
        assert sol.qp.ok, sol.qp.status
        assert np.all(np.abs(sol.plan[:, 0]) <= 0.5 + 1e-6)
        assert np.all(np.abs(sol.plan[:, 1]) <= 0.25 + 1e-6)
        assert sol.cost >= 0.0
        assert sol.cost == pytest.approx(_direct_cost(mpc, case, sol.plan), rel=1e-6, abs=1e-6)
        results[solver] = sol
    np.testing.assert_allclose(results['daqp'].input_u, results['osqp'].input_u, atol=1e-4)


def test_rate_bounds_limit_the_first_input() -> None:
    mpc = EncirclementMpc(**CFG)
    free = mpc.solve(4.9, 0.0, 0.0, 0.15, 0.15, 1.0, 0.0, 0.0, np.zeros(2), 0.5, False)
    bounded = mpc.solve(4.9, 0.0, 0.0, 0.15, 0.15, 1.0, 0.0, 0.0, np.zeros(2), 0.5, False,
                        (0.02, 0.01))
    assert np.max(np.abs(free.input_u)) > 0.05
    assert np.all(np.abs(np.diff(np.vstack([np.zeros(2), bounded.plan]), axis=0))
                  <= np.array([0.02, 0.01]) + 1e-9)
