#!/usr/bin/env python3
"""
Benchmark one MPC step (vector update, solve, extraction) of the formation and encirclement LMPC.

The QP inputs of every formation and encirclement step are recorded from closed-loop runs of the
pure simulator (paper sim, ring, lab, moving target; DAQP in the loop), then replayed, in the same
order, through every method:

- ``daqp``: the project's default (condensed dense QP, DAQP, set up once, vectors updated);
- ``osqp``: the project's OSQP path (the same condensed QP, set up once, ``update``, warm start,
  eps_abs = eps_rel = 1e-7, no polishing), and OSQP's own ``info.solve_time`` there ("own");
- ``cvxpy``: the same problem written the way a Python user does, with cvxpy Parameters and the
  OSQP backend (states as variables with dynamics constraints, careful DPP spelling
  ``cp.sum_squares(cp.multiply(w, x - r))``, the same tolerances, warm start);
- ``closed_form``: one matrix-vector product of the problem's size (the Python-call floor, not a
  solution; excluded from the agreement check).

Every method's first input must agree with DAQP's within 1e-4 at every step, or the script exits 1.
Timing: rounds of interleaved chunks (every method runs every chunk, in a shuffled order), medians
and p99 over all steps, per-round medians, ratios from the same run. Then the per-tick time of N =
3, 10, 30 controllers in one process (closed loop, all cores of a tick). Writes
bench/results/mpc_step.json.

Usage: ``.venv/bin/python bench/mpc_step.py [--rounds 3] [--out bench/results/mpc_step.json]``
"""

import argparse
import datetime
import json
import math
import os
from pathlib import Path
import platform
import subprocess
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'src' / 'uav_tactics_control'))

from uav_tactics_control.closed_loop import (  # noqa: E402
    ClosedLoop, ScriptedSwitch, SimConfig, TargetSpec)
from uav_tactics_control.core import ControlConfig  # noqa: E402
from uav_tactics_control.encirclement import EncirclementMpc  # noqa: E402
from uav_tactics_control.formation import FormationMpc  # noqa: E402
from uav_tactics_control.mission import FormationPath, MissionGeometry, PathLeg  # noqa: E402
from uav_tactics_control.model import PlantModel  # noqa: E402

MODEL = PlantModel.from_config('R1')
CONFIG = ControlConfig()
SIM_BOX = ((-50.0, 100.0), (-50.0, 50.0), (0.0, 2.8))
LAB_BOX = ((-2.5, 2.5), (-1.5, 1.5), (0.0, 2.8))
AGREE_TOL = 1e-4
# Equal accuracy for both OSQP users (ControlConfig's defaults): eps 1e-7 without polishing agrees
# with DAQP to ~2e-6 here; with cvxpy's default max_iter (4000 in its call) its sparse form
# stopped inaccurate on a few soft-constrained steps (1e-3 off), hence the larger limit.
CVXPY_OSQP = {'eps_abs': 1e-7, 'eps_rel': 1e-7, 'polishing': False, 'max_iter': 20000}
SPEED_DIRECTIONS = np.array([[1.0, 0.0], [math.sqrt(0.5), math.sqrt(0.5)], [0.0, 1.0],
                             [-math.sqrt(0.5), math.sqrt(0.5)]])


# ------------------------------------------------------------------------------ scenarios
def sim_mission(n: int = 3) -> MissionGeometry:
    path = FormationPath((0.0, 2.0), (PathLeg(1000.0, (0.2, 0.0)),))
    return MissionGeometry(path, {i: (0.0, -1.7 * (i - 1)) for i in range(1, n + 1)},
                           setpoint_box=SIM_BOX)


def lab_mission() -> MissionGeometry:
    path = FormationPath((0.0, 1.0), (PathLeg(20.0), PathLeg(10.0, (0.0, -0.2)),
                                      PathLeg(10.0, (0.0, 0.2)), PathLeg(1000.0)))
    return MissionGeometry(path, {1: (0.0, 0.0), 2: (1.7, 0.0), 3: (-1.7, 0.0)}, 'star',
                           {2: (2.1, 1.2), 3: (-2.1, 1.2)}, 1.0, LAB_BOX)


SIM_INIT = {1: (0.0, 2.0), 2: (0.0, 0.0), 3: (0.0, -2.0)}
SCENARIOS = [
    ('paper_sim', sim_mission, SIM_INIT, [TargetSpec((20.0, 2.0))], [1], 240.0),
    ('ring', sim_mission, SIM_INIT, [TargetSpec((20.0, 2.0))], [1, 2, 3], 240.0),
    ('moving_single', sim_mission, SIM_INIT, [TargetSpec((20.0, 2.0), (0.0, 0.05))], [1], 240.0),
    ('moving_ring', sim_mission, SIM_INIT, [TargetSpec((20.0, 2.0), (0.0, -0.05))], [1, 2, 3],
     240.0),
    ('lab', lab_mission, {1: (0.0, 1.0), 2: (1.7, 1.0), 3: (-1.7, 1.0)},
     [TargetSpec((0.0, 0.0), appears_s=50.0)], [1], 140.0),
]


def record_steps() -> tuple[list, list]:
    """Run the scenarios with DAQP in the loop and record every QP's inputs, in order."""
    formation_steps, encirclement_steps = [], []
    for name, mission_fn, init, targets, enc, duration in SCENARIOS:
        mission = mission_fn()
        loop = ClosedLoop(MODEL, CONFIG, mission, init, targets, ScriptedSwitch(enc),
                          SimConfig(duration))
        for uav, core in loop.cores.items():
            _wrap(core.formation_mpc, formation_steps, f'{name}/uav{uav}')
            _wrap(core.encirclement_mpc, encirclement_steps, f'{name}/uav{uav}')
        loop.run()
    return formation_steps, encirclement_steps


def _wrap(mpc: object, sink: list, scenario: str) -> None:
    original = mpc.solve

    def recording(*args, **kwargs):  # noqa: ANN002, ANN003
        copied = tuple(np.array(a, copy=True) if isinstance(a, np.ndarray) else a for a in args)
        result = original(*args, **kwargs)
        if isinstance(mpc, FormationMpc):  # (own, u_prev, reference, encirclers)
            enc = args[3] if len(args) > 3 else kwargs.get('encirclers')
            enc = [(np.array(p, copy=True), np.array(v, copy=True)) for p, v in (enc or [])]
            # The separation normals the controller used (they are re-linearised with a
            # hysteresis), so that cvxpy solves the very same QP.
            sink.append((scenario, copied[:3] + (enc,), {}, list(mpc._normals)))
        else:
            sink.append((scenario, copied, dict(kwargs), None))
        return result

    mpc.solve = recording


# ------------------------------------------------------------------------------ methods
def make_formation_project(solver: str) -> FormationMpc:
    box = (SIM_BOX[0], SIM_BOX[1])
    return FormationMpc(MODEL, CONFIG.mpc_dt_s, CONFIG.horizon_steps, CONFIG.q_formation,
                        CONFIG.r_formation, CONFIG.slack_weight, box, 0.5, CONFIG.separation_m,
                        CONFIG.max_separation_peers, solver, CONFIG.osqp_settings(),
                        CONFIG.formation_max_step_m)


def make_encirclement_project(solver: str) -> EncirclementMpc:
    c = CONFIG
    return EncirclementMpc(c.mpc_dt_s, c.horizon_steps, c.alpha_r, c.beta, c.rho, c.zeta, c.r_u,
                           c.r_delta, (c.u1_max_mps2, c.u2_max_radps2), c.r_min_eff_m, c.r_max_m,
                           c.r_dot_max_mps, c.slack_weight, solver, c.osqp_settings())


class FormationCvxpy:
    """The formation QP of FormationMpc written with cvxpy Parameters (states as variables)."""

    def __init__(self, box: tuple) -> None:
        import cvxpy as cp
        self.cp = cp
        m = CONFIG.horizon_steps
        ad, bd = MODEL.discretize(CONFIG.mpc_dt_s)
        k = CONFIG.max_separation_peers
        self.x0 = cp.Parameter(4)
        self.u_prev = cp.Parameter(2)
        self.ref = cp.Parameter((m, 4))
        self.normals = cp.Parameter((k * m, 2))
        self.sep_rhs = cp.Parameter(k * m)
        x = cp.Variable((m + 1, 4))
        du = cp.Variable((m, 2))
        s = cp.Variable(m, nonneg=True)
        u = [self.u_prev + cp.sum(du[:j + 1], axis=0) for j in range(m)]
        q = np.sqrt(np.tile(CONFIG.q_formation, (m, 1)))
        r = np.sqrt(np.tile(CONFIG.r_formation, (m, 1)))
        cost = (cp.sum_squares(cp.multiply(q, x[1:] - self.ref))
                + cp.sum_squares(cp.multiply(r, du)) + CONFIG.slack_weight * cp.sum_squares(s))
        cons = [x[0] == self.x0, cp.abs(du) <= CONFIG.formation_max_step_m]
        vmax = 0.5
        for j in range(m):
            cons += [x[j + 1] == ad @ x[j] + bd @ u[j],
                     u[j] >= np.array([box[0][0], box[1][0]]),
                     u[j] <= np.array([box[0][1], box[1][1]]),
                     SPEED_DIRECTIONS @ x[j + 1, 2:] <= vmax + s[j],
                     SPEED_DIRECTIONS @ x[j + 1, 2:] >= -vmax - s[j]]
        for peer in range(k):
            for j in range(m):
                row = peer * m + j
                cons.append(self.normals[row] @ x[j + 1, :2] + s[j] >= self.sep_rhs[row])
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.problem.is_dpp():
            raise RuntimeError('the cvxpy formation problem is not DPP')
        self.du = du
        self.m = m
        self.k = k

    def step(self, args: tuple, used_normals: list) -> np.ndarray:
        own, u_prev, ref, enc = args
        self.x0.value = own
        self.u_prev.value = u_prev
        self.ref.value = ref
        normals = np.zeros((self.k * self.m, 2))
        rhs = np.full(self.k * self.m, -1e6)
        for peer, (pos, vel) in enumerate((enc or [])[:self.k]):
            normal = np.asarray(used_normals[peer])
            for j in range(self.m):
                normals[peer * self.m + j] = normal
                rhs[peer * self.m + j] = (CONFIG.separation_m
                                          + normal @ (pos + (j + 1) * CONFIG.mpc_dt_s * vel))
        self.normals.value = normals
        self.sep_rhs.value = rhs
        self.problem.solve(solver=self.cp.OSQP, warm_start=True, **CVXPY_OSQP)
        return u_prev + self.du.value[0]


class EncirclementCvxpy:
    """The encirclement QP of EncirclementMpc with cvxpy Parameters (one problem per N_e case)."""

    def __init__(self) -> None:
        import cvxpy as cp
        self.cp = cp
        self.problems = {team: self._build(team) for team in (False, True)}

    def _build(self, team: bool) -> dict:
        cp = self.cp
        c = CONFIG
        m = c.horizon_steps
        d = c.mpc_dt_s
        ad = np.array([[1, 0, d, 0], [0, 1, 0, d], [0, 0, 1, 0], [0, 0, 0, 1.0]])
        bd = np.array([[d * d / 2, 0], [0, d * d / 2], [d, 0], [0, d]])
        par = {'x0': cp.Parameter(4), 'u_prev': cp.Parameter(2), 'w_di': cp.Parameter(),
               'lag_err': cp.Parameter(), 'lead_err': cp.Parameter(),
               'w_max': cp.Parameter(nonneg=True), 'du_max': cp.Parameter(2, nonneg=True)}
        phase = np.arange(1, m + 1) * d * c.phi_dot_desired_radps
        x = cp.Variable((m + 1, 4))
        u = cp.Variable((m, 2))
        s = cp.Variable(m, nonneg=True)
        du = cp.vstack([u[0] - par['u_prev']] + [u[j] - u[j - 1] for j in range(1, m)])
        r, psi, rd, w = x[1:, 0], x[1:, 1], x[1:, 2], x[1:, 3]
        cost = (c.alpha_r * cp.sum_squares(r - c.radius_desired_m)
                + c.beta * cp.sum_squares(w - par['w_di'])
                + cp.sum_squares(cp.multiply(np.sqrt(np.tile(c.r_u, (m, 1))), u))
                + cp.sum_squares(cp.multiply(np.sqrt(np.tile(c.r_delta, (m, 1))), du))
                + c.slack_weight * cp.sum_squares(s))
        if team:
            cost = (cost + c.rho * cp.sum_squares(par['lag_err'] + psi - phase)
                    + c.zeta * cp.sum_squares(par['lead_err'] + phase - psi))
        cons = [x[0] == par['x0'], cp.abs(u[:, 0]) <= c.u1_max_mps2,
                cp.abs(u[:, 1]) <= c.u2_max_radps2,
                r <= c.r_max_m + s, r >= c.r_min_eff_m - s,
                rd <= c.r_dot_max_mps + s, rd >= -c.r_dot_max_mps - s,
                w <= par['w_max'] + s, w >= -par['w_max'] - s,
                du[:, 0] <= par['du_max'][0], du[:, 0] >= -par['du_max'][0],
                du[:, 1] <= par['du_max'][1], du[:, 1] >= -par['du_max'][1]]
        for j in range(m):
            cons.append(x[j + 1] == ad @ x[j] + bd @ u[j])
        problem = cp.Problem(cp.Minimize(cost), cons)
        if not problem.is_dpp():
            raise RuntimeError('the cvxpy encirclement problem is not DPP')
        return {'problem': problem, 'u': u, 'par': par}

    def step(self, args: tuple, kwargs: dict) -> np.ndarray:
        (r0, rd0, w0, w_di, _w_d, _rd_m, lag_err, lead_err, u_prev, w_max, team) = args[:11]
        du_max = args[11] if len(args) > 11 else kwargs.get('du_max', (1e6, 1e6))
        entry = self.problems[bool(team)]
        par = entry['par']
        par['x0'].value = np.array([r0, 0.0, rd0, w0])
        par['u_prev'].value = u_prev
        par['w_di'].value = w_di
        par['lag_err'].value = lag_err
        par['lead_err'].value = lead_err
        par['w_max'].value = w_max
        par['du_max'].value = np.minimum(np.asarray(du_max, dtype=float), 1e6)
        entry['problem'].solve(solver=self.cp.OSQP, warm_start=True, **CVXPY_OSQP)
        return entry['u'].value[0].copy()


# ------------------------------------------------------------------------------ timing
def run_methods(steps: list, methods: dict, rounds: int, chunk: int, rng: np.random.Generator
                ) -> tuple[dict, dict, dict, dict]:
    """Time every method on every step: wall and thread CPU [us], own solver time, first inputs."""
    n = len(steps)
    wall = {name: np.zeros((rounds, n)) for name in methods}
    cpu = {name: np.zeros((rounds, n)) for name in methods}
    own = {name: np.full((rounds, n), np.nan) for name in methods}
    first = {name: np.zeros((n, 2)) for name in methods}
    perf = time.perf_counter
    thread = time.thread_time
    for rnd in range(rounds):
        for start in range(0, n, chunk):
            order = list(methods)
            rng.shuffle(order)
            for name in order:
                fn = methods[name]
                w_row, c_row, o_row = wall[name][rnd], cpu[name][rnd], own[name][rnd]
                for i in range(start, min(start + chunk, n)):
                    c0 = thread()
                    t0 = perf()
                    u, own_us = fn(steps[i])
                    t1 = perf()
                    c1 = thread()
                    w_row[i] = (t1 - t0) * 1e6
                    c_row[i] = (c1 - c0) * 1e6
                    o_row[i] = own_us
                    if rnd == 0:
                        first[name][i] = u
    return wall, cpu, own, first


class QuietStdout:
    """Redirect the C-level stdout (OSQP prints) to /dev/null inside the block."""

    def __enter__(self) -> 'QuietStdout':
        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)
        return self

    def __exit__(self, *exc: object) -> None:
        sys.stdout.flush()
        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)


def formation_methods(box: tuple, tags: set) -> dict:
    """
    Return the timed callables, one instance of every method per recorded controller.

    Each controller's steps keep their own warm start and separation rows, as in the node graph
    (a cvxpy user, too, would build one problem per controller).
    """
    daqp_mpc = {tag: make_formation_project('daqp') for tag in tags}
    osqp_mpc = {tag: make_formation_project('osqp') for tag in tags}
    cvx = {tag: FormationCvxpy(box) for tag in tags}
    floor = np.random.default_rng(0).standard_normal((16, 39))
    theta = np.zeros(39)

    def daqp_fn(step):
        sol = daqp_mpc[step[0]].solve(*step[1])
        return sol.input_m, sol.qp.solver_time_us

    def osqp_fn(step):
        sol = osqp_mpc[step[0]].solve(*step[1])
        return sol.input_m, sol.qp.solver_time_us

    def cvx_fn(step):
        return cvx[step[0]].step(step[1], step[3]), math.nan

    def floor_fn(step):
        return (floor @ theta)[:2], math.nan

    return {'daqp': daqp_fn, 'osqp': osqp_fn, 'cvxpy': cvx_fn, 'closed_form': floor_fn}


def encirclement_methods(tags: set) -> dict:
    """Return the timed callables (one instance of every method per recorded controller)."""
    daqp_mpc = {tag: make_encirclement_project('daqp') for tag in tags}
    osqp_mpc = {tag: make_encirclement_project('osqp') for tag in tags}
    cvx = {tag: EncirclementCvxpy() for tag in tags}
    floor = np.random.default_rng(0).standard_normal((16, 13))
    theta = np.zeros(13)

    def daqp_fn(step):
        sol = daqp_mpc[step[0]].solve(*step[1], **step[2])
        return sol.input_u, sol.qp.solver_time_us

    def osqp_fn(step):
        sol = osqp_mpc[step[0]].solve(*step[1], **step[2])
        return sol.input_u, sol.qp.solver_time_us

    def cvx_fn(step):
        return cvx[step[0]].step(step[1], step[2]), math.nan

    def floor_fn(step):
        return (floor @ theta)[:2], math.nan

    return {'daqp': daqp_fn, 'osqp': osqp_fn, 'cvxpy': cvx_fn, 'closed_form': floor_fn}


def summarize(wall: dict, cpu: dict, own: dict, first: dict, ref: str = 'daqp') -> dict:
    out = {}
    for name in wall:
        entry = {'median_us': float(np.median(wall[name])),
                 'p99_us': float(np.percentile(wall[name], 99)),
                 'round_medians_us': [float(np.median(r)) for r in wall[name]],
                 'cpu_median_us': float(np.median(cpu[name])),
                 'cpu_p99_us': float(np.percentile(cpu[name], 99)),
                 'cpu_round_medians_us': [float(np.median(r)) for r in cpu[name]]}
        if name != 'closed_form':
            entry['max_first_input_diff_vs_daqp'] = float(np.max(np.abs(first[name]
                                                                        - first[ref])))
        if np.isfinite(own[name]).any():
            entry['solver_own_median_us'] = float(np.nanmedian(own[name]))
            entry['solver_own_p99_us'] = float(np.nanpercentile(own[name], 99))
        out[name] = entry
    return out


def per_tick_scaling(n_values: tuple, solver: str, duration_s: float) -> dict:
    """Run a closed loop of N controllers (the first three encircle) and time each MPC tick."""
    results = {}
    for n in n_values:
        mission = sim_mission(n)
        init = {i: (0.0, 2.0 - 1.7 * (i - 1) + 0.2 * ((-1) ** i)) for i in range(1, n + 1)}
        config = ControlConfig(solver=solver)
        loop = ClosedLoop(MODEL, config, mission, init, [TargetSpec((20.0, 2.0))],
                          ScriptedSwitch([1, 2, 3]), SimConfig(duration_s))
        tick_us: list[float] = []
        cores = loop.cores
        originals = {uid: (c.mpc_tick, c.needed_peer_odometry) for uid, c in cores.items()}
        tick_cpu_us: list[float] = []
        acc = {'t': None, 'sum': 0.0, 'cpu': 0.0}

        def make(uid, fn):
            def timed(*args, **kwargs):  # noqa: ANN002, ANN003
                c0 = time.thread_time()
                t0 = time.perf_counter()
                res = fn(*args, **kwargs)
                dt = time.perf_counter() - t0
                dc = time.thread_time() - c0
                if acc['t'] != args[0]:
                    if acc['t'] is not None:
                        tick_us.append(acc['sum'] * 1e6)
                        tick_cpu_us.append(acc['cpu'] * 1e6)
                    acc['t'] = args[0]
                    acc['sum'] = 0.0
                    acc['cpu'] = 0.0
                acc['sum'] += dt
                acc['cpu'] += dc
                return res
            return timed

        for uid, core in cores.items():
            core.mpc_tick = make(uid, originals[uid][0])
            core.needed_peer_odometry = make(uid, originals[uid][1])
        loop.run()
        if acc['t'] is not None:
            tick_us.append(acc['sum'] * 1e6)
            tick_cpu_us.append(acc['cpu'] * 1e6)
        t = np.asarray(tick_us[4:])  # skip warm-up ticks
        c = np.asarray(tick_cpu_us[4:])
        results[str(n)] = {'ticks': int(t.size), 'median_ms': float(np.median(t) / 1e3),
                           'p99_ms': float(np.percentile(t, 99) / 1e3),
                           'per_uav_median_us': float(np.median(t) / n),
                           'cpu_median_ms': float(np.median(c) / 1e3),
                           'cpu_p99_ms': float(np.percentile(c, 99) / 1e3),
                           'cpu_per_uav_median_us': float(np.median(c) / n)}
    return results


def git_commit() -> str:
    try:
        return subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return 'unknown'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rounds', type=int, default=2)
    parser.add_argument('--steps', type=int, default=2000,
                        help='closed-loop steps replayed per problem (>= 2000)')
    parser.add_argument('--chunk', type=int, default=250)
    parser.add_argument('--scaling-duration-s', type=float, default=100.0)
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'mpc_step.json'))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(2026)
    t_start = time.perf_counter()
    formation_steps, encirclement_steps = record_steps()
    print(f'recorded {len(formation_steps)} formation and {len(encirclement_steps)} '
          f'encirclement closed-loop steps')
    if len(formation_steps) < 2000 or len(encirclement_steps) < 2000:
        print('fewer than 2000 steps recorded', file=sys.stderr)
        return 1
    # The lab steps use the lab box; cvxpy is built per box, so time the sim-box steps only for
    # the formation (the box enters the constraint vectors, not the structure).
    formation_steps = [s for s in formation_steps
                       if not s[0].startswith('lab/')][:max(args.steps, 2000)]
    encirclement_steps = encirclement_steps[:max(args.steps, 2000)]
    load_start = os.getloadavg()
    # Warm-up (not timed): 200 steps of every method; the timed rounds start again at step 0.
    problems = {
        'formation': (formation_steps, formation_methods(
            (SIM_BOX[0], SIM_BOX[1]), {s[0] for s in formation_steps})),
        'encirclement': (encirclement_steps, encirclement_methods(
            {s[0] for s in encirclement_steps}))}
    results = {}
    ok = True
    for problem, (steps, methods) in problems.items():
        with QuietStdout():
            # Every instance compiles / sets up on its controller's first step, untimed.
            first_steps = list({s[0]: s for s in reversed(steps)}.values())
            run_methods(first_steps, methods, 1, len(first_steps), rng)
            run_methods(steps[:200], methods, 1, 200, rng)
            wall, cpu, own, first = run_methods(steps, methods, args.rounds, args.chunk, rng)
        summary = summarize(wall, cpu, own, first)
        summary['steps'] = len(steps)
        worst = max(summary[m]['max_first_input_diff_vs_daqp'] for m in ('osqp', 'cvxpy'))
        summary['agree'] = bool(worst <= AGREE_TOL)
        summary['speedup_cvxpy_over_daqp'] = (summary['cvxpy']['median_us']
                                              / summary['daqp']['median_us'])
        summary['speedup_cvxpy_over_osqp'] = (summary['cvxpy']['median_us']
                                              / summary['osqp']['median_us'])
        ok &= summary['agree']
        results[problem] = summary
    with QuietStdout():
        scaling = {'daqp': per_tick_scaling((3, 10, 30), 'daqp', args.scaling_duration_s),
                   'osqp': per_tick_scaling((3, 10, 30), 'osqp', args.scaling_duration_s)}
    load_end = os.getloadavg()
    targets = {}
    for clock, prefix in (('wall', ''), ('cpu', 'cpu_')):
        f, e = results['formation'], results['encirclement']
        targets[clock] = {
            'formation_median_le_25us': f['daqp'][prefix + 'median_us'] <= 25.0,
            'formation_p99_le_100us': f['daqp'][prefix + 'p99_us'] <= 100.0,
            'encirclement_median_le_60us': e['daqp'][prefix + 'median_us'] <= 60.0,
            'ge_50x_faster_than_cvxpy': min(
                f['cvxpy'][prefix + 'median_us'] / f['daqp'][prefix + 'median_us'],
                e['cvxpy'][prefix + 'median_us'] / e['daqp'][prefix + 'median_us']) >= 50.0}
    # ------------------------------------------------------------------ table
    print(f'\nload average at start {load_start[0]:.1f}, at end {load_end[0]:.1f} (2 cores)')
    print(f'\n{"problem":<13}{"method":<12}{"wall med":>9}{"wall p99":>10}{"cpu med":>9}'
          f'{"cpu p99":>9}{"own med":>9}{"max|du0|":>10}  wall round medians [us]')
    for problem in ('formation', 'encirclement'):
        for name in ('daqp', 'osqp', 'cvxpy', 'closed_form'):
            e = results[problem][name]
            own_med = e.get('solver_own_median_us', float('nan'))
            diff = e.get('max_first_input_diff_vs_daqp', float('nan'))
            rounds = ', '.join(f'{v:.1f}' for v in e['round_medians_us'])
            print(f'{problem:<13}{name:<12}{e["median_us"]:>9.1f}{e["p99_us"]:>10.1f}'
                  f'{e["cpu_median_us"]:>9.1f}{e["cpu_p99_us"]:>9.1f}{own_med:>9.1f}'
                  f'{diff:>10.1e}  {rounds}')
        r = results[problem]
        print(f'{problem:<13}steps {r["steps"]}, agree within {AGREE_TOL:g}: {r["agree"]}, '
              f'cvxpy/daqp {r["speedup_cvxpy_over_daqp"]:.0f}x, '
              f'cvxpy/osqp {r["speedup_cvxpy_over_osqp"]:.0f}x (wall medians)')
    print('\nper MPC tick, all controllers of one process (closed loop, roles + QPs):')
    for solver, res in scaling.items():
        for n, e in res.items():
            print(f'  {solver:<5} N={n:>3}: wall median {e["median_ms"]:.3f} ms (p99 '
                  f'{e["p99_ms"]:.3f}), cpu median {e["cpu_median_ms"]:.3f} ms (p99 '
                  f'{e["cpu_p99_ms"]:.3f}), {e["cpu_per_uav_median_us"]:.1f} us cpu per UAV')
    for clock, res in targets.items():
        print(f'targets ({clock}):', ', '.join(f'{k}={v}' for k, v in res.items()))
    payload = {
        'benchmark': 'mpc_step',
        'date_utc': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'git_commit': git_commit(),
        'machine': {'cpu_count': os.cpu_count(), 'platform': platform.platform(),
                    'python': platform.python_version()},
        'versions': _versions(),
        'settings': {'rounds': args.rounds, 'chunk': args.chunk, 'horizon': CONFIG.horizon_steps,
                     'mpc_dt_s': CONFIG.mpc_dt_s, 'project_osqp': CONFIG.osqp_settings(),
                     'cvxpy_osqp': CVXPY_OSQP, 'load_average_start': load_start,
                     'load_average_end': load_end,
                     'clocks': 'wall = perf_counter; cpu = thread_time (CLOCK_THREAD_CPUTIME_ID), '
                               'the compute of the step when other processes share the cores',
                     'agreement_tol': AGREE_TOL,
                     'note': 'QP inputs recorded from closed-loop runs (DAQP in the loop), '
                             'replayed in order through every method (one instance of every '
                             'method per recorded controller); formation steps of the lab '
                             'scenario excluded (different box)'},
        'results': results,
        'per_tick_scaling': scaling,
        'targets': targets,
        'all_targets_met_wall': all(targets['wall'].values()),
        'all_targets_met_cpu': all(targets['cpu'].values()),
        'wall_time_s': time.perf_counter() - t_start,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(payload, indent=2) + '\n')
    print(f'wrote {args.out} ({payload["wall_time_s"]:.0f} s)')
    if not ok:
        print('first inputs disagree by more than 1e-4', file=sys.stderr)
        return 1
    return 0


def _versions() -> dict:
    import cvxpy
    import daqp  # noqa: F401
    import osqp
    import scipy
    from importlib.metadata import version
    return {'numpy': np.__version__, 'scipy': scipy.__version__, 'osqp': osqp.__version__,
            'daqp': version('daqp'), 'cvxpy': cvxpy.__version__}


if __name__ == '__main__':
    sys.exit(main())
