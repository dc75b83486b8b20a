"""
Formation LMPC (SPEC §2, S-2..S-4, §9 "Formation roles", "Separation") as a condensed QP.

Decision variables: ``z = [du(0), ..., du(M-1), s_1, ..., s_M]``: the UAV's own input increments
(the set-point moves) and one slack per step for the soft state constraints (speed, separation).
The error to minimise is ``x_i(l) - x_ref(l)`` over the horizon, where ``x_ref`` is the reference
UAV's predicted state plus the slot offset (follower) or the virtual leader's slot trajectory
(chain head, clear point); the core builds ``x_ref`` (``UavControlCore._formation_step``).
"""

import math

import numpy as np
import numpy.typing as npt

from uav_tactics_control.model import PlantModel
from uav_tactics_control.qp import DenseQp, QpResult

FloatArray = npt.NDArray[np.float64]

# Speed limit: |d_k . v| <= v_max for four directions 0, 45, 90, 135 deg (an octagon whose apothem
# is v_max; its corners are 8 % outside the circle, the inner-loop governor takes care of those).
_SPEED_DIRECTIONS = np.array([[1.0, 0.0], [math.sqrt(0.5), math.sqrt(0.5)], [0.0, 1.0],
                              [-math.sqrt(0.5), math.sqrt(0.5)]])


def prediction_matrices(ad: FloatArray, bd: FloatArray, horizon: int
                        ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """
    Return (Phi, Gamma, Gamma1) with X = Phi x0 + Gamma U + Gamma1 u_hold over l = 1..M.

    Parameters
    ----------
    ad, bd : ndarray
        (nx, nx) and (nx, nu) discrete model.
    horizon : int
        M.

    Returns
    -------
    tuple of ndarray
        Phi (M nx, nx), Gamma (M nx, M nu) and Gamma1 (M nx, nu), Gamma1 = Gamma @ tile(I).

    """
    nx, nu = bd.shape
    phi = np.zeros((horizon * nx, nx))
    gamma = np.zeros((horizon * nx, horizon * nu))
    power = np.eye(nx)
    powers = []
    for _ in range(horizon):
        powers.append(power)
        power = ad @ power
    for step in range(1, horizon + 1):
        phi[(step - 1) * nx:step * nx] = powers[step] if step < horizon else powers[-1] @ ad
        for m in range(step):
            gamma[(step - 1) * nx:step * nx, m * nu:(m + 1) * nu] = powers[step - 1 - m] @ bd
    gamma1 = gamma @ np.tile(np.eye(nu), (horizon, 1))
    return phi, gamma, gamma1


class FormationSolution:
    """
    Result of one formation LMPC step.

    Attributes
    ----------
    qp : QpResult
        Solver outcome.
    input_m : ndarray
        (2,) first set-point u(k) [m] (u_prev when the solve failed).
    plan_m : ndarray
        (M, 2) planned set-points (computed on first access; u_prev repeated when the solve
        failed).
    cost : float
        The full objective J of S-4 with the slack penalty (NaN when the solve failed).

    """

    __slots__ = ('qp', 'input_m', 'cost', '_du', '_u_prev', '_plan')

    def __init__(self, qp: QpResult, du: FloatArray | None, u_prev_m: FloatArray,
                 cost: float) -> None:
        # ``du`` is the solver's fresh solution array (DAQP and OSQP return a new one per solve)
        # and ``u_prev_m`` is never mutated by the core: no copies on the hot path.
        self.qp = qp
        self.cost = cost
        self._u_prev = u_prev_m
        self._du = du
        self._plan: FloatArray | None = None
        self.input_m = u_prev_m + du[0:2] if du is not None else np.array(u_prev_m, dtype=float)

    @property
    def plan_m(self) -> FloatArray:
        """Return the (M, 2) planned set-points [m]."""
        if self._plan is None:
            if self._du is None:
                self._plan = np.tile(self._u_prev, (1, 1))
            else:
                n_u = 2 * (len(self._du) // 3)
                self._plan = np.cumsum(self._du[:n_u].reshape(-1, 2), axis=0) + self._u_prev
        return self._plan


class FormationMpc:
    """
    Condensed formation LMPC for one UAV, set up once; ``solve`` updates the vectors only.

    Parameters
    ----------
    model : PlantModel
        The controller's plant model.
    dt_s : float
        MPC sample time delta [s].
    horizon : int
        M.
    q_diag : tuple
        Q = diag (4) on the error [Ex, Ey, dEx, dEy].
    r_diag : tuple
        R = diag (2) on the input increments.
    slack_weight : float
        Quadratic weight of each step's slack.
    setpoint_box_xy : tuple
        ((xmin, xmax), (ymin, ymax)) hard bounds on the set-points [m].
    max_speed_mps : float
        Soft bound on the predicted speed (octagon) [m/s].
    separation_m : float
        Soft minimum distance to nearby encircling UAVs (half-plane) [m].
    max_separation_peers : int
        Number of encircling UAVs the QP has rows for.
    solver : str
        'daqp' or 'osqp'.
    osqp_settings : dict | None
        OSQP settings.
    max_step_m : float
        Hard bound on each set-point increment per axis |du(j)| [m] (smoothness, S6).

    """

    def __init__(self, model: PlantModel, dt_s: float, horizon: int,
                 q_diag: tuple[float, ...], r_diag: tuple[float, ...], slack_weight: float,
                 setpoint_box_xy: tuple[tuple[float, float], tuple[float, float]],
                 max_speed_mps: float, separation_m: float, max_separation_peers: int,
                 solver: str = 'daqp', osqp_settings: dict | None = None,
                 max_step_m: float = math.inf) -> None:
        m = horizon
        self.horizon = m
        self.dt_s = dt_s
        self.max_speed_mps = max_speed_mps
        self.separation_m = separation_m
        self.max_peers = max_separation_peers
        ad, bd = model.discretize(dt_s)
        phi, gamma, gamma1 = prediction_matrices(ad, bd, m)
        lower_tri = np.kron(np.tril(np.ones((m, m))), np.eye(2))
        s_mat = gamma @ lower_tri
        q_bar = np.tile(np.asarray(q_diag, dtype=float), m)
        r_bar = np.tile(np.asarray(r_diag, dtype=float), m)
        n_u = 2 * m
        n = n_u + m
        hessian = np.zeros((n, n))
        hessian[:n_u, :n_u] = 2.0 * (s_mat.T @ (q_bar[:, None] * s_mat) + np.diag(r_bar))
        hessian[n_u:, n_u:] = 2.0 * slack_weight * np.eye(m)
        hessian = 0.5 * (hessian + hessian.T)
        self._q_bar = q_bar
        # Parameter vector theta = [x (4), u_prev (2), reference (4M), 1].
        nt = 4 + 2 + 4 * m + 1
        self._n_theta = nt
        e_map = np.hstack([phi, gamma1, -np.eye(4 * m)])  # free tracking error trajectory
        free_abs = np.hstack([phi, gamma1])  # own free trajectory from [x, u_prev]
        vel_rows = np.zeros((4 * m, 4 * m))
        pos_rows = np.zeros((2 * m, 4 * m))
        for step in range(m):
            vel_rows[4 * step:4 * step + 4, 4 * step + 2:4 * step + 4] = _SPEED_DIRECTIONS
            pos_rows[2 * step:2 * step + 2, 4 * step:4 * step + 2] = np.eye(2)
        speed_s = vel_rows @ s_mat  # (4M, 2M) projections of the forced velocities
        pos_s = pos_rows @ s_mat  # (2M, 2M) forced positions
        (xlo, xhi), (ylo, yhi) = setpoint_box_xy
        c1 = nt - 1
        # Affine maps of theta (constants in the last column), evaluated straight into the QP's
        # vectors: f_u, sqrt(Q) e (for the constant of J), the bounds of the box and speed rows.
        self._f_map = np.zeros((n_u, nt))
        self._f_map[:, :c1] = 2.0 * s_mat.T @ (q_bar[:, None] * e_map)
        self._e_map = np.zeros((4 * m, nt))
        self._e_map[:, :c1] = np.sqrt(q_bar)[:, None] * e_map
        g_up = np.zeros((10 * m, nt))
        g_lo = np.zeros((10 * m, nt))
        g_up[0:n_u, 4:6] = -np.tile(np.eye(2), (m, 1))
        g_lo[0:n_u, 4:6] = -np.tile(np.eye(2), (m, 1))
        g_up[0:n_u, c1] = np.tile([xhi, yhi], m)
        g_lo[0:n_u, c1] = np.tile([xlo, ylo], m)
        g_up[n_u:6 * m, 0:6] = -vel_rows @ free_abs
        g_up[n_u:6 * m, c1] = max_speed_mps
        g_lo[n_u:6 * m, c1] = -np.inf
        g_up[6 * m:10 * m, c1] = np.inf
        g_lo[6 * m:10 * m, 0:6] = -vel_rows @ free_abs
        g_lo[6 * m:10 * m, c1] = -max_speed_mps
        self._g_up = g_up
        self._g_lo = g_lo
        self._pos_map = np.zeros((2 * m, nt))
        self._pos_map[:, 0:6] = pos_rows @ free_abs
        self._e_buf = np.zeros(4 * m)
        self._theta = np.zeros(nt)
        self._theta[c1] = 1.0
        # General constraints: box (2M), speed upper (4M), speed lower (4M), separation (K M).
        k_rows = max_separation_peers * m
        n_rows = 2 * m + 8 * m + k_rows
        a = np.zeros((n_rows, n))
        a[0:n_u, :n_u] = lower_tri
        slack_of_speed = np.kron(np.eye(m), np.ones((4, 1)))
        a[n_u:6 * m, :n_u] = speed_s
        a[n_u:6 * m, n_u:] = -slack_of_speed
        a[6 * m:10 * m, :n_u] = speed_s
        a[6 * m:10 * m, n_u:] = slack_of_speed
        mask = a != 0.0
        self._sep_row0 = 10 * m
        self._pos_sx = pos_s[0::2].copy()  # (M, 2M) forced x positions
        self._pos_sy = pos_s[1::2].copy()
        self._steps = np.arange(1, m + 1) * dt_s
        self._normals: list[tuple[float, float] | None] = [None] * max_separation_peers
        for peer in range(max_separation_peers):
            rows = slice(10 * m + peer * m, 10 * m + (peer + 1) * m)
            a[rows, n_u:] = np.eye(m)
            for step in range(m):
                mask[10 * m + peer * m + step, :2 * (step + 1)] = True
            mask[rows, n_u:] = np.eye(m, dtype=bool)
        self._a = a
        self._qp = DenseQp(hessian, a, solver, osqp_settings, matrix_mask=mask)
        self._lower_tri = lower_tri
        self._sep_active = 0
        qp = self._qp
        qp.lower[:n_u] = -max_step_m
        qp.upper[:n_u] = max_step_m
        qp.lower[n_u:n] = 0.0
        qp.upper[n_u:n] = np.inf
        qp.lower[n + n_u:n + 6 * m] = -np.inf
        qp.upper[n + 6 * m:n + 10 * m] = np.inf
        qp.lower[n + 10 * m:] = -np.inf
        qp.upper[n + 10 * m:] = np.inf
        self._n = n
        self._n_u = n_u

    @property
    def qp(self) -> DenseQp:
        """Return the underlying QP (for benchmarks and tests)."""
        return self._qp

    def solve(self, own_state: FloatArray, u_prev_m: FloatArray, reference: FloatArray,
              encirclers: list[tuple[FloatArray, FloatArray]] | None = None
              ) -> FormationSolution:
        """
        Solve one step: track ``reference`` with the own predicted state.

        For a follower ``reference`` is the reference UAV's predicted state plus the slot offset
        [D, 0]; then ``x_i(l) - reference(l)`` is the neighbour error Z - D-bar of S-2/S-4. For
        the chain head it is the virtual leader's slot trajectory [p_v + o_i, v_v].

        Parameters
        ----------
        own_state : ndarray
            (4,) own state [x, y, vx, vy] [m, m/s].
        u_prev_m : ndarray
            (2,) own previous set-point u(k-1) [m].
        reference : ndarray
            (M, 4) desired own state over l = 1..M.
        encirclers : list | None
            (position (2,), velocity (2,)) of encircling UAVs to keep ``separation_m`` from.

        Returns
        -------
        FormationSolution
            The first input, the plan and the full cost.

        """
        m = self.horizon
        n = self._n
        n_u = self._n_u
        theta = self._theta
        theta[0:4] = own_state
        theta[4:6] = u_prev_m
        theta[6:6 + 4 * m] = reference.reshape(-1)
        qp = self._qp
        np.dot(self._f_map, theta, out=qp.f[:n_u])
        e_w = np.dot(self._e_map, theta, out=self._e_buf)
        constant = float(np.dot(e_w, e_w))
        np.dot(self._g_up, theta, out=qp.upper[n:n + 10 * m])
        np.dot(self._g_lo, theta, out=qp.lower[n:n + 10 * m])
        if encirclers or self._sep_active:
            count = min(len(encirclers), self.max_peers) if encirclers else 0
            self._set_separation(encirclers[:count] if count else [],
                                 self._pos_map @ theta, own_state)
        result = qp.solve()
        if result.ok:
            cost = result.objective + constant
            return FormationSolution(result, result.z, u_prev_m,
                                     cost if cost > 0.0 else 0.0)
        return FormationSolution(result, None, u_prev_m, float('nan'))

    def _set_separation(self, encirclers: list[tuple[FloatArray, FloatArray]],
                        pos_free: FloatArray, own_state: FloatArray) -> None:
        # Half-plane n . (p_i(l) - p_e(l)) >= d with n the unit vector from the encircler to us.
        # Any unit n makes it a sufficient condition for |p_i - p_e| >= d, so the rows (the QP
        # matrix) are re-linearised only when n has turned by more than ~11 deg (or a peer
        # appears/leaves); the bounds follow every tick.
        m = self.horizon
        n = self._n
        n_u = self._n_u
        qp = self._qp
        a = self._a
        changed = False
        free = pos_free.reshape(m, 2)
        for peer in range(self.max_peers):
            row0 = self._sep_row0 + peer * m
            lower = qp.lower[n + row0:n + row0 + m]
            if peer < len(encirclers):
                pos, vel = encirclers[peer]
                px, py = float(pos[0]), float(pos[1])
                vx, vy = (0.0, 0.0) if vel is None else (float(vel[0]), float(vel[1]))
                dx = float(own_state[0]) - px
                dy = float(own_state[1]) - py
                dist = math.hypot(dx, dy)
                nx, ny = (dx / dist, dy / dist) if dist > 1e-6 else (1.0, 0.0)
                old = self._normals[peer]
                if old is None or nx * old[0] + ny * old[1] < 0.98:
                    self._normals[peer] = (nx, ny)
                    a[row0:row0 + m, :n_u] = nx * self._pos_sx + ny * self._pos_sy
                    changed = True
                else:
                    nx, ny = old
                # bound: d + n . (p_e(l) - p_free(l)), p_e(l) = p_e + l dt v_e
                np.multiply(self._steps, nx * vx + ny * vy, out=lower)
                lower += self.separation_m + nx * px + ny * py
                lower -= free[:, 0] * nx
                lower -= free[:, 1] * ny
            elif self._normals[peer] is not None:
                self._normals[peer] = None
                a[row0:row0 + m, :n_u] = 0.0
                lower[:] = -np.inf
                changed = True
        if changed:
            qp.update_constraints(a)
        self._sep_active = len(encirclers)
