"""
Dense condensed QP set up once and updated in place each step (DAQP default, OSQP selectable).

The problem is ``min 0.5 z'Hz + f'z`` subject to ``lower[:n] <= z <= upper[:n]`` (simple bounds)
and ``lower[n:] <= A z <= upper[n:]``. The caller writes ``f``, ``lower`` and ``upper`` in place
(the same layout serves both solvers: OSQP gets the constraint matrix ``[I; A]``) and calls
``solve()``. An expected solver failure is returned as a status, never raised.
"""

import math
import time

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

FloatArray = npt.NDArray[np.float64]

SOLVERS = ('daqp', 'osqp')

_DAQP_STATUS = {1: 'solved', 2: 'solved_soft', -1: 'infeasible', -2: 'cycling', -3: 'unbounded',
                -4: 'iteration_limit', -5: 'nonconvex', -6: 'initial_overdetermined'}


class QpResult:
    """
    Outcome of one solve.

    Attributes
    ----------
    ok : bool
        True when the solver reports an optimal, finite solution.
    status : str
        Solver status text.
    z : ndarray
        (n,) solution (valid only when ok).
    objective : float
        0.5 z'Hz + f'z at the solution (NaN when not ok).
    solve_time_us : float
        Wall time of the solver call (update and solve) [us].
    solver_time_us : float
        The solver's own reported solve time [us] (NaN if it reports none).

    """

    __slots__ = ('ok', 'status', 'z', 'objective', 'solve_time_us', 'solver_time_us')

    def __init__(self, ok: bool, status: str, z: FloatArray, objective: float,
                 solve_time_us: float, solver_time_us: float) -> None:
        self.ok = ok
        self.status = status
        self.z = z
        self.objective = objective
        self.solve_time_us = solve_time_us
        self.solver_time_us = solver_time_us

    def __repr__(self) -> str:
        return f'QpResult(ok={self.ok}, status={self.status!r}, objective={self.objective})'


class DenseQp:
    """
    A QP of fixed structure with in-place vectors ``f``, ``lower`` and ``upper``.

    Parameters
    ----------
    hessian : ndarray
        (n, n) positive definite H.
    constraints : ndarray
        (m, n) A of the general constraints.
    solver : str
        'daqp' or 'osqp'.
    osqp_settings : dict | None
        Settings passed to ``osqp.OSQP.setup`` (eps_abs, eps_rel, polish, ...).
    matrix_mask : ndarray | None
        (m, n) bool: entries of A that ``update_constraints`` may change (structural nonzeros for
        OSQP); None means the nonzeros of ``constraints``.

    """

    def __init__(self, hessian: FloatArray, constraints: FloatArray, solver: str = 'daqp',
                 osqp_settings: dict | None = None,
                 matrix_mask: npt.NDArray[np.bool_] | None = None) -> None:
        if solver not in SOLVERS:
            raise ValueError(f'solver must be one of {SOLVERS}; got {solver!r}')
        h = np.ascontiguousarray(hessian, dtype=float)
        a = np.ascontiguousarray(constraints, dtype=float)
        n = h.shape[0]
        if h.shape != (n, n):
            raise ValueError(f'hessian must be square; got {h.shape}')
        if a.ndim != 2 or a.shape[1] != n:
            raise ValueError(f'constraints must have shape (m, {n}); got {a.shape}')
        self.n = n
        self.m = a.shape[0]
        self.solver = solver
        self.hessian = h
        self.constraints = a
        self.f = np.zeros(n)
        self.lower = np.full(n + self.m, -np.inf)
        self.upper = np.full(n + self.m, np.inf)
        self._last_z = np.zeros(n)
        if solver == 'daqp':
            import daqp
            self._daqp = daqp.Model()
            self._sense = np.zeros(n + self.m, dtype=np.int32)
            flag, _ = self._daqp.setup(h, self.f, a, self.upper, self.lower, self._sense)
            if flag < 0:
                raise ValueError(f'DAQP setup failed with exit flag {flag}')
        else:
            import osqp
            self._osqp_solved = osqp.SolverStatus.OSQP_SOLVED
            mask = (a != 0.0) if matrix_mask is None else np.asarray(matrix_mask, dtype=bool)
            full_mask = np.vstack([np.eye(n, dtype=bool), mask])
            pattern = sp.csc_matrix(full_mask.astype(float))
            pattern.sort_indices()
            self._rows = pattern.indices.copy()
            self._cols = np.repeat(np.arange(n), np.diff(pattern.indptr))
            a_full = np.vstack([np.eye(n), a])
            pattern.data = a_full[self._rows, self._cols].copy()
            self._a_pattern = pattern
            p_upper = sp.triu(sp.csc_matrix(h), format='csc')
            settings = {'verbose': False, 'eps_abs': 1e-7, 'eps_rel': 1e-7, 'polishing': False,
                        'warm_starting': True, 'max_iter': 10000}
            settings.update(osqp_settings or {})
            self._osqp = osqp.OSQP()
            self._osqp.setup(p_upper, self.f, pattern, self.lower, self.upper, **settings)

    def update_constraints(self, constraints: FloatArray) -> None:
        """
        Replace the general constraint matrix (same shape, entries inside the structural mask).

        Parameters
        ----------
        constraints : ndarray
            (m, n) new A.

        """
        if constraints is not self.constraints:
            self.constraints[...] = constraints
        if self.solver == 'daqp':
            # A new matrix invalidates the warm-start active set (DAQP 0.11 can return a wrong,
            # NaN-valued solution when the rows of an active constraint change): start cold.
            self._sense[:] = 0
            self._daqp.update(A=self.constraints, sense=self._sense)
        else:
            a_full_vals = np.empty(len(self._rows))
            eye_part = self._rows < self.n
            a_full_vals[eye_part] = 1.0
            rows = self._rows[~eye_part] - self.n
            a_full_vals[~eye_part] = self.constraints[rows, self._cols[~eye_part]]
            self._osqp.update(Ax=a_full_vals)

    def solve(self) -> QpResult:
        """
        Solve with the current ``f``, ``lower`` and ``upper`` (warm started from the last solve).

        Returns
        -------
        QpResult
            The outcome; ``ok`` is False on any solver failure.

        """
        t0 = time.perf_counter()
        if self.solver == 'daqp':
            self._daqp.update(f=self.f, bupper=self.upper, blower=self.lower)
            z, fval, flag, info = self._daqp.solve()
            elapsed = time.perf_counter() - t0
            # fval is computed from z: a NaN/inf anywhere in z makes it non-finite too.
            ok = flag > 0 and math.isfinite(fval)
            status = _DAQP_STATUS.get(flag) or f'exitflag_{int(flag)}'
            return QpResult(ok, status, z, fval if ok else math.nan, elapsed * 1e6,
                            info['solve_time'] * 1e6)
        self._osqp.update(q=self.f, l=self.lower, u=self.upper)
        res = self._osqp.solve(raise_error=False)
        elapsed = time.perf_counter() - t0
        info = res.info
        ok = (info.status_val == self._osqp_solved and math.isfinite(res.x.sum()))
        return QpResult(ok, str(info.status), res.x,
                        float(info.obj_val) if ok else float('nan'),
                        elapsed * 1e6, float(info.solve_time) * 1e6)
