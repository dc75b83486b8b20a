"""
Encirclement: polar state, feedback linearisation (SPEC §3) and the LMPC (§4, S-14).

The LMPC acts on the feedback-linearised polar model (S-13, a double integrator per channel) with
``u = [u1, u2] = [r'', phi'']``. Decision variables: ``z = [u(0), ..., u(M-1), s_1, ..., s_M]``
with hard input bounds and one slack per step for the soft constraints on r, r' and phi'.
"""

import math

import numpy as np
import numpy.typing as npt

from uav_tactics_control.model import PlantModel
from uav_tactics_control.qp import DenseQp, QpResult

FloatArray = npt.NDArray[np.float64]

TWO_PI = 2.0 * math.pi


def polar_state(x: float, y: float, vx: float, vy: float, xo: float, yo: float, vxo: float,
                vyo: float, r_min_m: float = 0.05) -> tuple[float, float, float, float]:
    """
    Return (r, phi, r_dot, phi_dot) of a UAV relative to a target (SPEC §3.1).

    ``phi`` is in [0, 2 pi); ``phi_dot`` uses ``max(r, r_min_m)``.

    Parameters
    ----------
    x, y, vx, vy : float
        UAV position [m] and velocity [m/s].
    xo, yo, vxo, vyo : float
        Target position [m] and velocity [m/s].
    r_min_m : float
        Guard radius [m].

    Returns
    -------
    tuple of float
        r [m], phi [rad], r_dot [m/s], phi_dot [rad/s].

    """
    dx = x - xo
    dy = y - yo
    r = math.hypot(dx, dy)
    if r > 1e-9:
        c = dx / r
        s = dy / r
    else:
        c, s = 1.0, 0.0
    dvx = vx - vxo
    dvy = vy - vyo
    r_dot = c * dvx + s * dvy
    phi_dot = (-s * dvx + c * dvy) / max(r, r_min_m)
    phi = math.atan2(s, c) % TWO_PI
    return r, phi, r_dot, phi_dot


def fl_setpoint(model: PlantModel, x: float, y: float, vx: float, vy: float, xo: float,
                yo: float, vxo: float, vyo: float, u1: float, u2: float,
                r_min_m: float = 0.05) -> tuple[float, float]:
    """
    Evaluate the feedback linearisation S-12 (matrix form S-11) for a constant-velocity target.

    Parameters
    ----------
    model : PlantModel
        The identified model (a, b, k per axis).
    x, y, vx, vy : float
        UAV state [m, m/s].
    xo, yo, vxo, vyo : float
        Target state [m, m/s] (its acceleration is taken as zero).
    u1, u2 : float
        Desired r'' [m/s^2] and phi'' [rad/s^2].
    r_min_m : float
        r_eff = max(r, r_min_m) guard [m].

    Returns
    -------
    tuple of float
        (X_d, Y_d) [m].

    """
    dx = x - xo
    dy = y - yo
    r = math.hypot(dx, dy)
    if r > 1e-9:
        c = dx / r
        s = dy / r
    else:
        c, s = 1.0, 0.0
    r = max(r, r_min_m)
    dvx = vx - vxo
    dvy = vy - vyo
    r_dot = c * dvx + s * dvy
    phi_dot = (-s * dvx + c * dvy) / r
    radial = u1 - r * phi_dot * phi_dot
    tangential = r * u2 + 2.0 * r_dot * phi_dot
    x_d = (model.a_x * x + model.b_x * vx + c * radial - s * tangential) / model.k_x
    y_d = (model.a_y * y + model.b_y * vy + s * radial + c * tangential) / model.k_y
    return x_d, y_d


def polar_acceleration(model: PlantModel, x: float, y: float, vx: float, vy: float, xo: float,
                       yo: float, vxo: float, vyo: float, x_d: float, y_d: float,
                       r_min_m: float = 0.05) -> tuple[float, float]:
    """
    Return (r'', phi'') = G [X_d, Y_d] + F produced by a set-point (bumpless init).

    Parameters
    ----------
    model : PlantModel
        The model.
    x, y, vx, vy, xo, yo, vxo, vyo : float
        UAV and target states [m, m/s].
    x_d, y_d : float
        Set-point [m].
    r_min_m : float
        Guard radius [m].

    Returns
    -------
    tuple of float
        r'' [m/s^2], phi'' [rad/s^2].

    """
    dx = x - xo
    dy = y - yo
    r = math.hypot(dx, dy)
    if r > 1e-9:
        c = dx / r
        s = dy / r
    else:
        c, s = 1.0, 0.0
    r = max(r, r_min_m)
    dvx = vx - vxo
    dvy = vy - vyo
    r_dot = c * dvx + s * dvy
    phi_dot = (-s * dvx + c * dvy) / r
    ax = -model.a_x * x - model.b_x * vx + model.k_x * x_d
    ay = -model.a_y * y - model.b_y * vy + model.k_y * y_d
    r_dd = r * phi_dot * phi_dot + c * ax + s * ay
    phi_dd = -2.0 * r_dot * phi_dot / r + (-s * ax + c * ay) / r
    return r_dd, phi_dd


class EncirclementSolution:
    """
    Result of one encirclement LMPC step.

    Attributes
    ----------
    qp : QpResult
        Solver outcome.
    input_u : ndarray
        (2,) first input (u1 [m/s^2], u2 [rad/s^2]) (u_prev when the solve failed).
    plan : ndarray
        (M, 2) planned inputs (u_prev repeated when the solve failed).
    cost : float
        Full objective J of S-14 incl. constants and slack penalties (NaN on failure).

    """

    __slots__ = ('qp', 'input_u', 'plan', 'cost')

    def __init__(self, qp: QpResult, plan: FloatArray, cost: float) -> None:
        self.qp = qp
        self.plan = plan
        self.input_u = plan[0]
        self.cost = cost


class EncirclementMpc:
    """
    Condensed encirclement LMPC (S-14) for one UAV, set up once (QPs without / with neighbours).

    Parameters
    ----------
    dt_s : float
        MPC sample time delta [s].
    horizon : int
        M.
    alpha_r, beta, rho, zeta : float
        Weights of (14a)-(14c).
    r_u_diag, r_delta_diag : tuple
        R_u and R_Delta diagonals (2 each).
    u_max : tuple
        (|u1| max [m/s^2], |u2| max [rad/s^2]), hard.
    r_min_m, r_max_m : float
        Soft radius bounds [m].
    r_dot_max_mps : float
        Soft |r'| bound [m/s].
    slack_weight : float
        Quadratic slack weight.
    solver : str
        'daqp' or 'osqp'.
    osqp_settings : dict | None
        OSQP settings.

    """

    def __init__(self, dt_s: float, horizon: int, alpha_r: float, beta: float, rho: float,
                 zeta: float, r_u_diag: tuple[float, float], r_delta_diag: tuple[float, float],
                 u_max: tuple[float, float], r_min_m: float, r_max_m: float,
                 r_dot_max_mps: float, slack_weight: float, solver: str = 'daqp',
                 osqp_settings: dict | None = None) -> None:
        m = horizon
        d = dt_s
        self.horizon = m
        self.dt_s = d
        self.r_min_m = r_min_m
        self.r_max_m = r_max_m
        self.r_dot_max_mps = r_dot_max_mps
        n_u = 2 * m
        n = n_u + m
        # Forced responses: pos(j) = sum_{m<j} (j - m - 1/2) d^2 u(m), vel(j) = d sum_{m<j} u(m).
        pos = np.zeros((m, m))
        vel = np.zeros((m, m))
        for j in range(1, m + 1):
            for k in range(j):
                pos[j - 1, k] = (j - k - 0.5) * d * d
                vel[j - 1, k] = d
        c_r = np.zeros((m, n_u))
        c_rd = np.zeros((m, n_u))
        c_psi = np.zeros((m, n_u))
        c_w = np.zeros((m, n_u))
        c_r[:, 0::2] = pos
        c_rd[:, 0::2] = vel
        c_psi[:, 1::2] = pos
        c_w[:, 1::2] = vel
        # theta = [r0 - R_D, rd0, w0, w_Di, lag_err, lead_err, w_D, up1, up2, r0, w_max, du1, du2]
        nt = 13
        self._n_theta = nt
        jd = np.arange(1, m + 1) * d
        cy = np.zeros((4 * m, n_u))
        dy = np.zeros((4 * m, nt))
        cy[0::4] = c_r
        cy[1::4] = c_w
        cy[2::4] = c_psi
        cy[3::4] = -c_psi
        dy[0::4, 0] = 1.0
        dy[0::4, 1] = jd
        dy[1::4, 2] = 1.0
        dy[1::4, 3] = -1.0
        dy[2::4, 4] = 1.0
        dy[2::4, 2] = jd
        dy[2::4, 6] = -jd
        dy[3::4, 5] = 1.0
        dy[3::4, 6] = jd
        dy[3::4, 2] = -jd
        diff = np.eye(n_u) - np.eye(n_u, k=-2)
        e0 = np.zeros((n_u, nt))
        e0[0, 7] = 1.0
        e0[1, 8] = 1.0
        r_u = np.tile(np.asarray(r_u_diag, dtype=float), m)
        r_d = np.tile(np.asarray(r_delta_diag, dtype=float), m)
        # General rows: r upper, r lower, rd upper, rd lower, w upper, w lower (M each, with the
        # step's slack), then the hard rate rows |u(j) - u(j-1)| <= du_max (u(-1) = u_prev): they
        # bound the set-point step the FL makes at each MPC tick (S6), e.g. when N_e changes.
        a = np.zeros((6 * m + n_u, n))
        eye_m = np.eye(m)
        for block, (rows, sign) in enumerate(((c_r, -1.0), (c_r, 1.0), (c_rd, -1.0),
                                              (c_rd, 1.0), (c_w, -1.0), (c_w, 1.0))):
            a[block * m:(block + 1) * m, :n_u] = rows
            a[block * m:(block + 1) * m, n_u:] = sign * eye_m
        a[6 * m:, :n_u] = diff
        n_rows = 6 * m + n_u
        # Bounds of the general rows: const + G theta (free responses subtracted).
        up_c = np.full(n_rows, np.inf)
        lo_c = np.full(n_rows, -np.inf)
        g_up = np.zeros((n_rows, nt))
        g_lo = np.zeros((n_rows, nt))
        up_c[0:m] = r_max_m
        g_up[0:m, 9] = -1.0
        g_up[0:m, 1] = -jd
        lo_c[m:2 * m] = r_min_m
        g_lo[m:2 * m, 9] = -1.0
        g_lo[m:2 * m, 1] = -jd
        up_c[2 * m:3 * m] = r_dot_max_mps
        g_up[2 * m:3 * m, 1] = -1.0
        lo_c[3 * m:4 * m] = -r_dot_max_mps
        g_lo[3 * m:4 * m, 1] = -1.0
        up_c[4 * m:5 * m] = 0.0
        g_up[4 * m:5 * m, 10] = 1.0
        g_up[4 * m:5 * m, 2] = -1.0
        lo_c[5 * m:6 * m] = 0.0
        g_lo[5 * m:6 * m, 10] = -1.0
        g_lo[5 * m:6 * m, 2] = -1.0
        up_c[6 * m:] = 0.0
        lo_c[6 * m:] = 0.0
        g_up[6 * m::2, 11] = 1.0
        g_up[6 * m + 1::2, 12] = 1.0
        g_lo[6 * m::2, 11] = -1.0
        g_lo[6 * m + 1::2, 12] = -1.0
        g_up[6 * m, 7] = g_lo[6 * m, 7] = 1.0
        g_up[6 * m + 1, 8] = g_lo[6 * m + 1, 8] = 1.0
        self._up_c = up_c
        self._lo_c = lo_c
        self._qps: dict[bool, DenseQp] = {}
        self._maps: dict[bool, FloatArray] = {}
        self._r_delta0 = np.asarray(r_delta_diag, dtype=float)
        for team in (False, True):
            w = np.tile([alpha_r, beta, rho if team else 0.0, zeta if team else 0.0], m)
            hessian = np.zeros((n, n))
            hessian[:n_u, :n_u] = 2.0 * (cy.T @ (w[:, None] * cy) + np.diag(r_u)
                                         + diff.T @ (r_d[:, None] * diff))
            hessian[n_u:, n_u:] = 2.0 * slack_weight * eye_m
            hessian = 0.5 * (hessian + hessian.T)
            f_map = 2.0 * (cy.T @ (w[:, None] * dy) - diff.T @ (r_d[:, None] * e0))
            qp = DenseQp(hessian, a, solver, osqp_settings)
            qp.lower[0:n_u:2] = -u_max[0]
            qp.upper[0:n_u:2] = u_max[0]
            qp.lower[1:n_u:2] = -u_max[1]
            qp.upper[1:n_u:2] = u_max[1]
            qp.lower[n_u:n] = 0.0
            qp.upper[n_u:n] = np.inf
            self._qps[team] = qp
            # One stacked map from theta: [f_u (2M), sqrt(W) y0 (4M), upper offsets, lower
            # offsets (6M + 2M each)].
            self._maps[team] = np.vstack([f_map, np.sqrt(w)[:, None] * dy, g_up, g_lo])
        self._out = np.zeros(2 * m + 4 * m + 2 * n_rows)
        self._theta = np.zeros(nt)
        self._n = n
        self._n_u = n_u
        self._n_rows = n_rows

    def qp(self, team: bool) -> DenseQp:
        """Return the QP used without (False) or with (True) neighbours."""
        return self._qps[team]

    def solve(self, r0: float, r_dot0: float, phi_dot0: float, phi_dot_di: float,
              phi_dot_d: float, radius_d_m: float, gap_lag_err: float, gap_lead_err: float,
              u_prev: FloatArray, phi_dot_max: float, team: bool,
              du_max: tuple[float, float] = (math.inf, math.inf)) -> EncirclementSolution:
        """
        Solve one step of S-14.

        Parameters
        ----------
        r0, r_dot0, phi_dot0 : float
            Current polar state [m, m/s, rad/s] (phi is set to 0 in the prediction, SPEC §4.1).
        phi_dot_di : float
            Adaptive desired angular speed S-20 [rad/s].
        phi_dot_d : float
            Common desired angular speed (lead/lag prediction) [rad/s].
        radius_d_m : float
            R_D [m].
        gap_lag_err, gap_lead_err : float
            Delta phi_lag - 2 pi / N_e and Delta phi_lead - 2 pi / N_e [rad] (ignored without
            team).
        u_prev : ndarray
            (2,) u(k-1).
        phi_dot_max : float
            Soft |phi'| bound [rad/s] (the smaller of the paper's 0.5 and the speed limit over r).
        team : bool
            True when N_e >= 2 (J2, J3 active).
        du_max : tuple
            Hard bounds on |u(j) - u(j-1)| per channel (u(-1) = u_prev).

        Returns
        -------
        EncirclementSolution
            First input, plan and the full cost.

        """
        n = self._n
        n_u = self._n_u
        n_rows = self._n_rows
        m4 = 4 * self.horizon
        theta = self._theta
        up1 = float(u_prev[0])
        up2 = float(u_prev[1])
        theta[:] = (r0 - radius_d_m, r_dot0, phi_dot0, phi_dot_di,
                    gap_lag_err if team else 0.0, gap_lead_err if team else 0.0, phi_dot_d,
                    up1, up2, r0, phi_dot_max, min(du_max[0], 1e6), min(du_max[1], 1e6))
        out = np.dot(self._maps[team], theta, out=self._out)
        qp = self._qps[team]
        qp.f[:n_u] = out[0:n_u]
        y0w = out[n_u:n_u + m4]
        constant = (float(np.dot(y0w, y0w)) + self._r_delta0[0] * up1 * up1
                    + self._r_delta0[1] * up2 * up2)
        row = n_u + m4
        np.add(self._up_c, out[row:row + n_rows], out=qp.upper[n:])
        np.add(self._lo_c, out[row + n_rows:], out=qp.lower[n:])
        result = qp.solve()
        if result.ok:
            cost = result.objective + constant
            return EncirclementSolution(result, result.z[:n_u].reshape(-1, 2),
                                        cost if cost > 0.0 else 0.0)
        return EncirclementSolution(result, np.tile(np.asarray(u_prev, dtype=float),
                                                    (self.horizon, 1)), math.nan)
