"""
Measure a run's pass criteria (SPEC §7 and §9, the scenario's ``criteria`` list).

Pure module (numpy). Each criterion of the scenario becomes one or more
:class:`CriterionResult` (a criterion with two bounds, e.g. S4's radius and angular speed, gives
``S4.radius`` and ``S4.angular_speed``), each with a measured value, an operator, a bound and a
unit, as CONTRACT.md's ``criteria.json`` lists them. The kind of a criterion is its id (``S1`` ...
``S8``, ``SEP``, ``BOX``, ``L1`` ... ``L3``, ``RING``, ``MOVING``) unless its params name
another with ``kind``. Measurements use ground truth: UAV and target odometry, the setpoints,
the executed tactics (t_s = ``tactic_since`` of the first ENCIRCLEMENT) and the controllers'
``cost``. No data in a window is a failure (value NaN), never a pass.
"""

import dataclasses
import itertools
import math
from typing import Any, Callable, Iterable

import numpy as np
import numpy.typing as npt
from uav_tactics_control.scenario import Criterion

from uav_tactics_tools.rundata import ENCIRCLEMENT, FORMATION, RunData, Series

__all__ = ['CriterionResult', 'evaluate', 'evaluate_one', 'KINDS', 'polar']

Array = npt.NDArray[np.float64]
EPS = 1e-9


@dataclasses.dataclass(frozen=True)
class CriterionResult:
    """One measured criterion (one row of criteria.json)."""

    criterion_id: str
    description: str
    value: float
    op: str
    bound: float
    unit: str
    passed: bool
    note: str = ''

    def as_json(self) -> dict[str, Any]:
        """Return the CONTRACT.md form (``value`` null when it could not be measured)."""
        value = self.value if math.isfinite(self.value) else None
        out = {'id': self.criterion_id, 'description': self.description, 'value': value,
               'op': self.op, 'bound': self.bound, 'unit': self.unit, 'pass': self.passed}
        if self.note:
            out['note'] = self.note
        return out


def _result(cid: str, desc: str, value: float, op: str, bound: float, unit: str,
            note: str = '') -> CriterionResult:
    value = float(value)
    if not math.isfinite(value):
        return CriterionResult(cid, desc, value, op, bound, unit, False,
                               note or 'not measurable: no data in the window')
    if op == '<=':
        ok = value <= bound + EPS
    elif op == '>=':
        ok = value >= bound - EPS
    elif op == '==':
        ok = abs(value - bound) <= EPS
    else:
        raise ValueError(f'unknown operator {op!r}')
    return CriterionResult(cid, desc, value, op, float(bound), unit, ok, note)


# ---- measurement helpers -----------------------------------------------------------------------

def _mask(t: Array, lo: float, hi: float) -> npt.NDArray[np.bool_]:
    return (t >= lo - EPS) & (t <= hi + EPS)


def _before(t: Array, lo: float, hi: float) -> npt.NDArray[np.bool_]:
    """Return the half-open window [lo, hi): a window that ends at the switch excludes it."""
    return (t >= lo - EPS) & (t < hi - EPS)


def _max(values: Iterable[float]) -> float:
    vals = [v for v in values if math.isfinite(v)]
    return max(vals) if vals else math.nan


def _interp(series: Series, key: str, t: Array) -> Array:
    if not len(series['t']):
        return np.full(len(t), np.nan)
    return np.interp(t, series['t'], series[key])


def _speed(s: Series) -> Array:
    return np.hypot(s['vx'], s['vy'])


def _switch_or_end(run: RunData) -> float:
    ts = run.first_switch_time()
    return ts if ts is not None else run.end_s


def polar(run: RunData, uav_id: int, target_id: int = 1) -> Series:
    """
    Return UAV ``uav_id``'s polar coordinates about target ``target_id`` on its odometry times.

    Keys ``t``, ``r`` [m], ``phi`` [rad, unwrapped], ``phidot`` [rad/s, from the relative
    velocity: (dx dvy - dy dvx) / r^2].
    """
    s = run.odom.get(uav_id)
    tgt = run.targets.get(target_id)
    if s is None or not len(s['t']):
        return {k: np.zeros(0) for k in ('t', 'r', 'phi', 'phidot')}
    t = s['t']
    if tgt is not None and len(tgt['t']):
        tx, ty = _interp(tgt, 'x', t), _interp(tgt, 'y', t)
        tvx, tvy = _interp(tgt, 'vx', t), _interp(tgt, 'vy', t)
    else:
        spec = run.scenario.target(target_id)
        tx = spec.position_m[0] + spec.velocity_mps[0] * t
        ty = spec.position_m[1] + spec.velocity_mps[1] * t
        tvx = np.full(len(t), spec.velocity_mps[0])
        tvy = np.full(len(t), spec.velocity_mps[1])
    dx, dy = s['x'] - tx, s['y'] - ty
    r = np.hypot(dx, dy)
    with np.errstate(divide='ignore', invalid='ignore'):
        phidot = (dx * (s['vy'] - tvy) - dy * (s['vx'] - tvx)) / (r * r)
    return {'t': t, 'r': r, 'phi': np.unwrap(np.arctan2(dy, dx)), 'phidot': phidot}


def _formation_error(run: RunData, pairs: Iterable[tuple[int, int]], lo: float,
                     hi: float) -> float:
    """Return the max component error of (p_j - p_i) against (slot_j - slot_i) [m]."""
    worst = []
    for i, j in pairs:
        si, sj = run.odom.get(i), run.odom.get(j)
        if si is None or sj is None:
            return math.nan
        m = _before(si['t'], lo, hi) if hi < run.end_s else _mask(si['t'], lo, hi)
        if not m.any():
            return math.nan
        t = si['t'][m]
        off = np.subtract(run.scenario.uav(j).slot_m, run.scenario.uav(i).slot_m)
        ex = _interp(sj, 'x', t) - si['x'][m] - off[0]
        ey = _interp(sj, 'y', t) - si['y'][m] - off[1]
        worst.append(float(max(np.max(np.abs(ex)), np.max(np.abs(ey)))))
    return _max(worst)


def _speed_error(run: RunData, uavs: Iterable[int], lo: float, hi: float,
                 speed: float) -> float:
    worst = []
    for u in uavs:
        s = run.odom.get(u)
        if s is None:
            return math.nan
        m = _before(s['t'], lo, hi) if hi < run.end_s else _mask(s['t'], lo, hi)
        if not m.any():
            return math.nan
        worst.append(float(np.max(np.abs(_speed(s)[m] - speed))))
    return _max(worst)


def _adjacent(ids: Iterable[int]) -> list[tuple[int, int]]:
    ids = sorted(ids)
    return list(zip(ids[:-1], ids[1:]))


def _uavs(c: Criterion, run: RunData, key: str = 'uavs') -> list[int]:
    ids = c.param(key)
    return [int(u) for u in ids] if ids is not None else list(run.scenario.uav_ids)


def _encircler(c: Criterion, run: RunData) -> int:
    if c.param('uav') is not None:
        return int(c.param('uav'))
    for cr in run.scenario.criteria:
        if cr.criterion_id == 'S7' and cr.param('encirclers'):
            return int(cr.param('encirclers')[0])
    return 1


def _formation_uavs(run: RunData) -> list[int]:
    for cr in run.scenario.criteria:
        if cr.criterion_id == 'S7' and cr.param('formation') is not None:
            return [int(u) for u in cr.param('formation')]
    return [u for u in run.scenario.uav_ids if run.switch_time(u) is None]


# ---- the criteria ------------------------------------------------------------------------------

def _c_formation(c: Criterion, run: RunData) -> list[CriterionResult]:
    """
    S1 / L1: formation component errors against the slot offsets over [from_s, t_s).

    The pairs are ``params.pairs`` (e.g. the lab's star: [[1, 2], [1, 3]]) or the neighbours in
    ascending id of ``params.uavs`` (default every UAV).
    """
    lo = float(c.param('from_s', 40.0))
    hi = _switch_or_end(run)
    tol = float(c.param('tol_m', 0.05))
    pairs = ([(int(a), int(b)) for a, b in c.param('pairs')] if c.param('pairs') is not None
             else _adjacent(_uavs(c, run)))
    value = _formation_error(run, pairs, lo, hi)
    return [_result(c.criterion_id, c.description, value, '<=', tol, 'm',
                    f'window [{lo:g}, {hi:.2f}] s')]


def _c_s2(c: Criterion, run: RunData) -> list[CriterionResult]:
    lo = float(c.param('from_s', 40.0))
    hi = _switch_or_end(run)
    value = _speed_error(run, _uavs(c, run), lo, hi, float(c.param('speed_mps', 0.2)))
    return [_result(c.criterion_id, c.description, value, '<=', float(c.param('tol_mps', 0.02)),
                    'm/s', f'|speed - {c.param("speed_mps", 0.2)}|, window [{lo:g}, {hi:.2f}] s')]


def _c_s3(c: Criterion, run: RunData) -> list[CriterionResult]:
    ts = run.first_switch_time()
    uavs = _uavs(c, run) if c.param('uavs') is not None else _formation_uavs(run)
    if ts is None:
        nan = math.nan
        return [_result(f'{c.criterion_id}.separation', c.description, nan, '<=',
                        float(c.param('tol_m', 0.05)), 'm', 'no switch: t_s undefined'),
                _result(f'{c.criterion_id}.speed', c.description, nan, '<=',
                        float(c.param('tol_mps', 0.02)), 'm/s', 'no switch: t_s undefined')]
    lo, hi = ts + float(c.param('after_switch_s', 40.0)), run.end_s
    sep = _formation_error(run, _adjacent(uavs), lo, hi)
    spd = _speed_error(run, uavs, lo, hi, float(c.param('speed_mps', 0.2)))
    note = f'UAVs {uavs}, window [{lo:.2f}, {hi:.2f}] s'
    return [_result(f'{c.criterion_id}.separation', c.description, sep, '<=',
                    float(c.param('tol_m', 0.05)), 'm', note),
            _result(f'{c.criterion_id}.speed', c.description, spd, '<=',
                    float(c.param('tol_mps', 0.02)), 'm/s', note)]


def _c_encircle(c: Criterion, run: RunData) -> list[CriterionResult]:
    """S4 / L2: the encircler's radius and angular speed from t_s + after_switch_s."""
    u = _encircler(c, run)
    ts = run.switch_time(u)
    tol_r = float(c.param('tol_m', 0.05))
    tol_w = float(c.param('tol_radps', 0.01))
    if ts is None:
        note = f'UAV{u} never executed ENCIRCLEMENT'
        return [_result(f'{c.criterion_id}.radius', c.description, math.nan, '<=', tol_r, 'm',
                        note),
                _result(f'{c.criterion_id}.angular_speed', c.description, math.nan, '<=',
                        tol_w, 'rad/s', note)]
    p = polar(run, u, int(c.param('target', 1)))
    m = _mask(p['t'], ts + float(c.param('after_switch_s', 60.0)), run.end_s)
    r_err = float(np.max(np.abs(p['r'][m] - float(c.param('radius_m', 1.0))))) if m.any() \
        else math.nan
    w_err = float(np.max(np.abs(p['phidot'][m] - float(c.param('angular_speed_radps', 0.15))))) \
        if m.any() else math.nan
    note = f'UAV{u}, t_s = {ts:.2f} s'
    return [_result(f'{c.criterion_id}.radius', c.description, r_err, '<=', tol_r, 'm', note),
            _result(f'{c.criterion_id}.angular_speed', c.description, w_err, '<=', tol_w,
                    'rad/s', note)]


def _c_s5(c: Criterion, run: RunData) -> list[CriterionResult]:
    u = _encircler(c, run)
    ts = run.switch_time(u)
    r_max = float(c.param('r_max_m', 5.0))
    w_max = float(c.param('phi_dot_max_radps', 0.5))
    if ts is None:
        note = f'UAV{u} never executed ENCIRCLEMENT'
        return [_result(f'{c.criterion_id}.radius', c.description, math.nan, '<=', r_max, 'm',
                        note),
                _result(f'{c.criterion_id}.angular_speed', c.description, math.nan, '<=',
                        w_max, 'rad/s', note)]
    p = polar(run, u, int(c.param('target', 1)))
    after = p['t'] >= ts - EPS
    inside = np.flatnonzero(after & (p['r'] <= r_max))
    r_val = float(np.max(p['r'][inside[0]:])) if len(inside) else math.nan
    w_val = float(np.max(np.abs(p['phidot'][after]))) if after.any() else math.nan
    note = f'UAV{u}, from t_s = {ts:.2f} s'
    return [_result(f'{c.criterion_id}.radius', c.description, r_val, '<=', r_max, 'm', note),
            _result(f'{c.criterion_id}.angular_speed', c.description, w_val, '<=', w_max,
                    'rad/s', note)]


def _c_s6(c: Criterion, run: RunData) -> list[CriterionResult]:
    window = float(c.param('window_s', 0.1))
    worst = []
    for s in run.setpoints.values():
        t = s['t']
        if len(t) < 2:
            continue
        k = np.searchsorted(t, t + window - EPS)
        ok = k < len(t)
        a, b = np.flatnonzero(ok), k[ok]
        # only pairs about one window apart: no comparison across a gap (an excluded window)
        near = t[b] - t[a] <= 1.5 * window + EPS
        a, b = a[near], b[near]
        if len(a):
            worst.append(float(np.max(np.hypot(s['x'][b] - s['x'][a], s['y'][b] - s['y'][a]))))
    return [_result(c.criterion_id, c.description, _max(worst), '<=',
                    float(c.param('max_step_m', 0.5)), 'm', f'per {window:g} s, every UAV')]


def _c_s7(c: Criterion, run: RunData) -> list[CriterionResult]:
    enc = [int(u) for u in c.param('encirclers', [])]
    form = [int(u) for u in c.param('formation', [])]
    wrong = []
    for u in enc:
        tac = run.tactics.get(u)
        ts = run.switch_time(u)
        if tac is None or ts is None:
            wrong.append(f'UAV{u} never encircled')
            continue
        later = tac['t'] >= ts - EPS
        if np.any(tac['tactic'][later] != ENCIRCLEMENT):
            wrong.append(f'UAV{u} left ENCIRCLEMENT')
    for u in form:
        tac = run.tactics.get(u)
        if tac is None or not len(tac['t']):
            wrong.append(f'UAV{u} published no tactic')
        elif np.any(tac['tactic'] != FORMATION):
            wrong.append(f'UAV{u} executed ENCIRCLEMENT')
    return [_result(c.criterion_id, c.description, float(len(wrong)), '==', 0.0, 'UAVs',
                    '; '.join(wrong) or f'encirclers {enc}, formation {form}')]


def _c_s8(c: Criterion, run: RunData) -> list[CriterionResult]:
    u = _encircler(c, run)
    ts = run.switch_time(u)
    st = run.states.get(u)
    rise_b = float(c.param('max_rise_fraction', 0.10))
    end_b = float(c.param('end_fraction', 0.01))
    rise = end = math.nan
    note = f'UAV{u} never executed ENCIRCLEMENT' if ts is None else ''
    if ts is not None and st is not None:
        m = _mask(st['t'], ts + float(c.param('t_sm_s', 5.0)), math.inf) & np.isfinite(
            st['cost'])
        cost = st['cost'][m]
        if len(cost) and np.max(cost) > 0.0:
            peak = float(np.max(cost))
            rise = float(np.max(cost - np.minimum.accumulate(cost))) / peak
            end = float(cost[-1]) / peak
            start = ts + float(c.param('t_sm_s', 5.0))
            note = f'UAV{u}, peak cost {peak:.4g} from t_s + t_sm = {start:.2f} s'
    return [_result(f'{c.criterion_id}.rise', c.description, rise, '<=', rise_b,
                    'fraction of peak', note),
            _result(f'{c.criterion_id}.end', c.description, end, '<=', end_b,
                    'fraction of peak', note)]


def _min_separation(run: RunData) -> tuple[float, str]:
    best, where = math.inf, ''
    ids = sorted(run.odom)
    for i, j in itertools.combinations(ids, 2):
        si, sj = run.odom[i], run.odom[j]
        if not len(si['t']) or not len(sj['t']):
            continue
        d = np.hypot(_interp(sj, 'x', si['t']) - si['x'], _interp(sj, 'y', si['t']) - si['y'])
        k = int(np.argmin(d))
        if d[k] < best:
            best, where = float(d[k]), f'UAV{i}-UAV{j} at t = {si["t"][k]:.2f} s'
    return (best if math.isfinite(best) else math.nan), where


def _c_sep(c: Criterion, run: RunData) -> list[CriterionResult]:
    value, where = _min_separation(run)
    return [_result(c.criterion_id, c.description, value, '>=',
                    float(c.param('min_separation_m', 0.6)), 'm', where)]


def _c_box(c: Criterion, run: RunData) -> list[CriterionResult]:
    box = run.scenario.setpoint_box
    bad = total = 0
    for s in run.setpoints.values():
        x, y, z = s['x'], s['y'], s['z']
        total += len(x)
        finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        inside = finite & _mask(x, *box.x_m) & _mask(y, *box.y_m) & _mask(z, *box.z_m)
        bad += int(np.count_nonzero(~inside))
    if total == 0:
        return [_result(c.criterion_id, c.description, math.nan, '==', 0.0, 'setpoints',
                        'no setpoint recorded')]
    return [_result(c.criterion_id, c.description, float(bad), '==', 0.0, 'setpoints',
                    f'{total} setpoints checked')]


def _c_l3(c: Criterion, run: RunData) -> list[CriterionResult]:
    arena = run.scenario.arena
    worst = []
    for s in run.odom.values():
        if not len(s['t']):
            continue
        out = np.maximum.reduce([arena.x_m[0] - s['x'], s['x'] - arena.x_m[1],
                                 arena.y_m[0] - s['y'], s['y'] - arena.y_m[1],
                                 arena.z_m[0] - s['z'], s['z'] - arena.z_m[1],
                                 np.zeros(len(s['t']))])
        worst.append(float(np.max(out)))
    sep, where = _min_separation(run)
    return [_result(f'{c.criterion_id}.arena', c.description, _max(worst), '<=', 0.0, 'm',
                    'largest excursion outside the arena'),
            _result(f'{c.criterion_id}.separation', c.description, sep, '>=',
                    float(c.param('min_separation_m', 0.6)), 'm', where)]


def _c_ring(c: Criterion, run: RunData) -> list[CriterionResult]:
    """RING / MOVING: every encircler's gaps 2 pi / N_e, radius and angular speed."""
    enc = _uavs(c, run, 'encirclers')
    tol_g = float(c.param('gap_tol_rad', 0.05))
    tol_r = float(c.param('tol_m', 0.05))
    tol_w = float(c.param('tol_radps', 0.01))
    switches = [run.switch_time(u) for u in enc]
    cid = c.criterion_id
    out: list[CriterionResult] = []
    if any(t is None for t in switches) or not enc:
        note = 'not every encircler switched: ' + str(
            [u for u, t in zip(enc, switches) if t is None])
        out += [_result(f'{cid}.gap', c.description, math.nan, '<=', tol_g, 'rad', note),
                _result(f'{cid}.radius', c.description, math.nan, '<=', tol_r, 'm', note)]
        if c.param('angular_speed_radps') is not None:
            out.append(_result(f'{cid}.angular_speed', c.description, math.nan, '<=', tol_w,
                               'rad/s', note))
        return out
    lo = max(t for t in switches if t is not None) + float(c.param('after_last_switch_s', 60.0))
    target = int(c.param('target', 1))
    ps = {u: polar(run, u, target) for u in enc}
    t = ps[enc[0]]['t']
    m = _mask(t, lo, run.end_s)
    if not m.any():
        nan_note = f'no data after {lo:.2f} s'
        out += [_result(f'{cid}.gap', c.description, math.nan, '<=', tol_g, 'rad', nan_note),
                _result(f'{cid}.radius', c.description, math.nan, '<=', tol_r, 'm', nan_note)]
        return out
    tt = t[m]
    phis = np.array([np.mod(np.interp(tt, ps[u]['t'], ps[u]['phi']), 2 * math.pi) for u in enc])
    rs = np.array([np.interp(tt, ps[u]['t'], ps[u]['r']) for u in enc])
    ws = np.array([np.interp(tt, ps[u]['t'], ps[u]['phidot']) for u in enc])
    n = len(enc)
    if n >= 2:
        srt = np.sort(phis, axis=0)
        gaps = np.diff(np.vstack([srt, srt[:1] + 2 * math.pi]), axis=0)
        gap_err = float(np.max(np.abs(gaps - 2 * math.pi / n)))
    else:
        gap_err = 0.0
    note = f'encirclers {enc}, window [{lo:.2f}, {run.end_s:.2f}] s'
    out += [_result(f'{cid}.gap', c.description, gap_err, '<=', tol_g, 'rad', note),
            _result(f'{cid}.radius', c.description,
                    float(np.max(np.abs(rs - float(c.param('radius_m', 1.0))))), '<=', tol_r,
                    'm', note)]
    if c.param('angular_speed_radps') is not None:
        out.append(_result(f'{cid}.angular_speed', c.description,
                           float(np.max(np.abs(ws - float(c.param('angular_speed_radps'))))),
                           '<=', tol_w, 'rad/s', note))
    return out


KINDS: dict[str, Callable[[Criterion, RunData], list[CriterionResult]]] = {
    'S1': _c_formation, 'S2': _c_s2, 'S3': _c_s3, 'S4': _c_encircle, 'S5': _c_s5,
    'S6': _c_s6, 'S7': _c_s7, 'S8': _c_s8, 'SEP': _c_sep, 'BOX': _c_box,
    'L1': _c_formation, 'L2': _c_encircle, 'L3': _c_l3, 'RING': _c_ring, 'MOVING': _c_ring,
    'FORMATION': _c_formation, 'SPEED': _c_s2,
}


def evaluate_one(c: Criterion, run: RunData) -> list[CriterionResult]:
    """Measure one criterion of the scenario."""
    kind = str(c.param('kind', c.criterion_id))
    fn = KINDS.get(kind)
    if fn is None:
        return [CriterionResult(c.criterion_id, c.description, math.nan, '==', 0.0, '', False,
                                f'unknown criterion kind {kind!r}')]
    return fn(c, run)


def evaluate(run: RunData) -> list[CriterionResult]:
    """Measure every criterion of the run's scenario, in the scenario's order."""
    out: list[CriterionResult] = []
    for c in run.scenario.criteria:
        out += evaluate_one(c, run)
    return out
