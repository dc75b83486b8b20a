"""
The 45-rule fuzzy decision controller of SPEC §6.1-6.2 (pure numpy, no rclpy).

Inputs: threat ``eps_thr`` in [0, 1], importance ``eta`` in [0, 1] and the horizontal UAV-target
distance ``d`` [m], clipped to [0, 30]. Fuzzy sets (Ruspini trapezoids, a partition of unity whose
0.5 crossovers sit exactly at the printed boundaries):

* threat and importance (half-width 0.1): SS, MM, LL with crossovers at 0.35 and 0.7;
* distance (half-width 2.5 m): SS, MS, MM, ML, LL with crossovers at 10, 15, 20 and 25 m.

Rule order: rule ``l = 15 * i + 5 * j + k`` for threat set ``i``, importance set ``j`` and distance
set ``k`` (each counted from 0 in the order above), i.e. C order over ``(i, j, k)``; see
:func:`rule_index` and :data:`RULE_LABELS`. Inference: product t-norm, singleton fuzzifier,
normalised firing strengths (22) and centre-average output ``s = sum_l phi_l a_l`` (21) with the
explicit threshold ``wish = s >= 0.5``.
"""

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

N_THREAT_SETS = 3
N_IMPORTANCE_SETS = 3
N_DISTANCE_SETS = 5
N_RULES = N_THREAT_SETS * N_IMPORTANCE_SETS * N_DISTANCE_SETS

THREAT_LABELS = ('SS', 'MM', 'LL')
IMPORTANCE_LABELS = ('SS', 'MM', 'LL')
DISTANCE_LABELS = ('SS', 'MS', 'MM', 'ML', 'LL')

DISTANCE_MAX_M = 30.0
WISH_THRESHOLD = 0.5

# Trapezoid parameters per set (column vectors, sets first so that batch rows stay contiguous):
# plateau [b, c], rise slope ku and fall slope kd; mu = clip(min(1 + (x - b) ku, 1 + (c - x) kd),
# 0, 1). A slope of 0 is a shoulder. Level sets (threat, importance): crossovers 0.35 and 0.7,
# half-width 0.1. Distance sets: crossovers 10, 15, 20, 25 m, half-width 2.5 m (MS, MM, ML are
# triangles with feet +-5 m).
_LEVEL_B = np.array([[0.0], [0.45], [0.80]])
_LEVEL_C = np.array([[0.25], [0.60], [1.0]])
_LEVEL_KU = np.array([[0.0], [5.0], [5.0]])
_LEVEL_KD = np.array([[5.0], [5.0], [0.0]])
_DIST_B = np.array([[0.0], [12.5], [17.5], [22.5], [27.5]])
_DIST_C = np.array([[7.5], [12.5], [17.5], [22.5], [30.0]])
_DIST_KU = np.array([[0.0], [0.2], [0.2], [0.2], [0.2]])
_DIST_KD = np.array([[0.2], [0.2], [0.2], [0.2], [0.0]])

RULE_LABELS: tuple[tuple[str, str, str], ...] = tuple(
    (t, m, d) for t in THREAT_LABELS for m in IMPORTANCE_LABELS for d in DISTANCE_LABELS)
"""(threat, importance, distance) set labels of rule l, in rule order."""


class FuzzyInputError(ValueError):
    """An input of the fuzzy controller is not finite or outside its range."""


class FuzzyEvaluation(NamedTuple):
    """
    Result of :meth:`FuzzyController.evaluate`.

    ``firing``: normalised firing strengths, shape ``(..., 45)``; ``output``: s in [0, 1] (float or
    array of the batch shape); ``wish``: ``output >= 0.5`` (bool or bool array).
    """

    firing: npt.NDArray[np.float64]
    output: float | npt.NDArray[np.float64]
    wish: bool | npt.NDArray[np.bool_]


def rule_index(i_threat: int, j_importance: int, k_distance: int) -> int:
    """Return the rule index l of (threat set i, importance set j, distance set k), each from 0."""
    if not (0 <= i_threat < N_THREAT_SETS and 0 <= j_importance < N_IMPORTANCE_SETS
            and 0 <= k_distance < N_DISTANCE_SETS):
        raise ValueError(
            f'rule sets out of range: ({i_threat}, {j_importance}, {k_distance}); '
            f'expected 0 <= i, j < 3 and 0 <= k < 5')
    return (i_threat * N_IMPORTANCE_SETS + j_importance) * N_DISTANCE_SETS + k_distance


def _level_segment(x: float) -> tuple[int, float]:
    """
    Locate a threat or importance value on its partition SS | MM | LL.

    Returns ``(m, t)``: set m has membership 1 - t and set m + 1 has membership t (t = 0 on a
    plateau).
    """
    if x <= 0.25:
        return 0, 0.0
    if x < 0.45:
        return 0, (x - 0.25) * 5.0
    if x <= 0.60:
        return 1, 0.0
    if x < 0.80:
        return 1, (x - 0.60) * 5.0
    return 2, 0.0


def _distance_segment(d: float) -> tuple[int, float]:
    """Locate a clipped distance [m] on SS | MS | MM | ML | LL (as :func:`_level_segment`)."""
    if d <= 7.5:
        return 0, 0.0
    if d < 12.5:
        return 0, (d - 7.5) * 0.2
    if d < 27.5:
        u = (d - 12.5) * 0.2
        k = int(u)
        return 1 + k, u - k
    return 4, 0.0


def _check_scalar(threat: float, importance: float, distance_m: float) -> float:
    """Validate one state; return the distance clipped to [0, 30] m."""
    if not 0.0 <= threat <= 1.0:  # also rejects NaN
        raise FuzzyInputError(f'threat must be finite and in [0, 1]; got {threat}')
    if not 0.0 <= importance <= 1.0:
        raise FuzzyInputError(f'importance must be finite and in [0, 1]; got {importance}')
    if not math.isfinite(distance_m):
        raise FuzzyInputError(f'distance_m must be finite; got {distance_m}')
    return DISTANCE_MAX_M if distance_m > DISTANCE_MAX_M else (
        0.0 if distance_m < 0.0 else distance_m)


def _active_rules_scalar(
        threat: float, importance: float, distance_m: float) -> tuple[list[int], list[float]]:
    """
    Return the (at most 8) active rule indices and their firing strengths for one state.

    With Ruspini partitions the memberships of each input sum to exactly 1 - t + t, so the
    unnormalised products already sum to 1 (22); zero weights (plateaus) are skipped.
    """
    d = _check_scalar(threat, importance, distance_m)
    i0, ti = _level_segment(threat)
    j0, tj = _level_segment(importance)
    k0, tk = _distance_segment(d)
    idx: list[int] = []
    val: list[float] = []
    wis = ((i0, 1.0 - ti), (i0 + 1, ti)) if ti > 0.0 else ((i0, 1.0),)
    wjs = ((j0, 1.0 - tj), (j0 + 1, tj)) if tj > 0.0 else ((j0, 1.0),)
    wks = ((k0, 1.0 - tk), (k0 + 1, tk)) if tk > 0.0 else ((k0, 1.0),)
    for i, wi in wis:
        for j, wj in wjs:
            wij = wi * wj
            base = (i * N_IMPORTANCE_SETS + j) * N_DISTANCE_SETS
            for k, wk in wks:
                idx.append(base + k)
                val.append(wij * wk)
    return idx, val


_SCALAR_TYPES = (float, int, np.number)


def _all_scalars(*values: object) -> bool:
    """Return whether every value is a scalar (a number or a 0-d array)."""
    for v in values:
        if not isinstance(v, _SCALAR_TYPES) and np.ndim(v) != 0:  # type: ignore[arg-type]
            return False
    return True


def memberships(
        threat: npt.ArrayLike, importance: npt.ArrayLike, distance_m: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """
    Return the membership degrees of the three inputs.

    Parameters
    ----------
    threat, importance
        Values in [0, 1], scalars or arrays (broadcast together).
    distance_m
        Horizontal UAV-target distance [m]; clipped to [0, 30].

    Returns
    -------
    tuple
        ``(mu_threat, mu_importance, mu_distance)`` of shapes ``(..., 3)``, ``(..., 3)``, ``(...,
        5)``.

    """
    t, m, d = _as_flat_batch(threat, importance, distance_m)
    shape = np.broadcast_shapes(np.shape(threat), np.shape(importance), np.shape(distance_m))
    mt, mm, md = _membership_columns(t, m, d)
    return (mt.T.reshape(shape + (3,)), mm.T.reshape(shape + (3,)), md.T.reshape(shape + (5,)))


def _as_flat_batch(
        threat: npt.ArrayLike, importance: npt.ArrayLike, distance_m: npt.ArrayLike,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Broadcast, flatten and validate a batch; clip the distance to [0, 30] m."""
    t, m, d = np.broadcast_arrays(np.asarray(threat, dtype=np.float64),
                                  np.asarray(importance, dtype=np.float64),
                                  np.asarray(distance_m, dtype=np.float64))
    t = t.ravel()
    m = m.ravel()
    d = d.ravel()
    # min/max comparisons reject NaN too (NaN propagates through min and max).
    if t.size and not (t.min() >= 0.0 and t.max() <= 1.0):
        raise FuzzyInputError('threat must be finite and in [0, 1]')
    if m.size and not (m.min() >= 0.0 and m.max() <= 1.0):
        raise FuzzyInputError('importance must be finite and in [0, 1]')
    if d.size and not np.isfinite(d.min() + d.max()):
        raise FuzzyInputError('distance_m must be finite')
    return t, m, np.clip(d, 0.0, DISTANCE_MAX_M)


def _trapezoids(x: npt.NDArray[np.float64], b: npt.NDArray[np.float64], c: npt.NDArray[np.float64],
                ku: npt.NDArray[np.float64],
                kd: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Return the memberships of the flat batch x in the sets (b, c, ku, kd), shape (n_sets, n)."""
    mu = np.minimum(1.0 + (x - b) * ku, 1.0 + (c - x) * kd)
    return np.clip(mu, 0.0, 1.0, out=mu)


def _membership_columns(
        t: npt.NDArray[np.float64], m: npt.NDArray[np.float64], d: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Return the memberships of flat batches, shapes (3, n), (3, n), (5, n)."""
    return (_trapezoids(t, _LEVEL_B, _LEVEL_C, _LEVEL_KU, _LEVEL_KD),
            _trapezoids(m, _LEVEL_B, _LEVEL_C, _LEVEL_KU, _LEVEL_KD),
            _trapezoids(d, _DIST_B, _DIST_C, _DIST_KU, _DIST_KD))


def _firing_columns(threat: npt.ArrayLike, importance: npt.ArrayLike,
                    distance_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return the normalised firing strengths of a batch, rules first: shape (45, n)."""
    t, m, d = _as_flat_batch(threat, importance, distance_m)
    mt, mm, md = _membership_columns(t, m, d)
    # (22): the sum over rules of the products is the product of the per-input sums, so normalising
    # each input's memberships normalises the firing strengths (the Ruspini sums are 1 up to
    # rounding anyway).
    mt /= mt.sum(axis=0)
    mm /= mm.sum(axis=0)
    md /= md.sum(axis=0)
    tm = (mt[:, None, :] * mm[None, :, :]).reshape(N_THREAT_SETS * N_IMPORTANCE_SETS, 1, -1)
    return (tm * md[None, :, :]).reshape(N_RULES, -1)


def firing_strengths(threat: npt.ArrayLike, importance: npt.ArrayLike,
                     distance_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """
    Return the normalised firing strengths phi_l of (22).

    Parameters
    ----------
    threat, importance
        Values in [0, 1], scalars or arrays (broadcast together).
    distance_m
        Horizontal UAV-target distance [m]; clipped to [0, 30].

    Returns
    -------
    numpy.ndarray
        Shape ``(..., 45)`` (``(45,)`` for scalars), summing to 1 over the last axis; rule order as
        the module docstring says. For a batch this is a transposed (rules-first in memory) view.

    """
    if _all_scalars(threat, importance, distance_m):
        idx, val = _active_rules_scalar(float(threat), float(importance),  # type: ignore[arg-type]
                                        float(distance_m))  # type: ignore[arg-type]
        phi = np.zeros(N_RULES)
        for i, v in zip(idx, val):
            phi[i] = v
        return phi
    shape = np.broadcast_shapes(np.shape(threat), np.shape(importance), np.shape(distance_m))
    return _firing_columns(threat, importance, distance_m).T.reshape(shape + (N_RULES,))


def validate_consequents(consequents: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return the consequents as a float array (45,); ValueError unless 45 values in {0, 1}."""
    a = np.asarray(consequents)
    if a.shape != (N_RULES,):
        raise ValueError(f'consequents must have shape ({N_RULES},); got {a.shape}')
    if not np.all((a == 0) | (a == 1)):
        raise ValueError('consequents must all be 0 (formation) or 1 (encirclement)')
    return a.astype(np.float64)


class FuzzyController:
    """
    The fuzzy decision controller with fixed rule consequents a_l in {0, 1}.

    Parameters
    ----------
    consequents
        Shape ``(45,)``, 0 = formation, 1 = encirclement, in rule order (module docstring).

    """

    def __init__(self, consequents: npt.ArrayLike) -> None:
        self._a = validate_consequents(consequents)
        self._a.setflags(write=False)
        self._a_list = [float(v) for v in self._a]

    @property
    def consequents(self) -> npt.NDArray[np.float64]:
        """Return the rule consequents, shape (45,), read-only."""
        return self._a

    def output(self, threat: float, importance: float, distance_m: float) -> float:
        """Return the fuzzy output s of one state (the fastest path; no firing strengths array)."""
        idx, val = _active_rules_scalar(threat, importance, distance_m)
        a = self._a_list
        s = 0.0
        for i, v in zip(idx, val):
            s += v * a[i]
        return 1.0 if s > 1.0 else s

    def evaluate(self, threat: npt.ArrayLike, importance: npt.ArrayLike,
                 distance_m: npt.ArrayLike) -> FuzzyEvaluation:
        """
        Evaluate one state or a batch.

        Parameters
        ----------
        threat, importance
            Values in [0, 1], scalars or arrays (broadcast together).
        distance_m
            Horizontal UAV-target distance [m]; clipped to [0, 30].

        Returns
        -------
        FuzzyEvaluation
            Firing strengths ``(..., 45)``, output s and wish ``s >= 0.5`` (floats and bools for
            scalar inputs, arrays of the broadcast shape otherwise).

        """
        if _all_scalars(threat, importance, distance_m):
            idx, val = _active_rules_scalar(
                float(threat), float(importance), float(distance_m))  # type: ignore[arg-type]
            phi = np.zeros(N_RULES)
            a = self._a_list
            s = 0.0
            for i, v in zip(idx, val):
                phi[i] = v
                s += v * a[i]
            s = 1.0 if s > 1.0 else s  # rounding only: the firing strengths sum to 1
            return FuzzyEvaluation(phi, s, s >= WISH_THRESHOLD)
        shape = np.broadcast_shapes(np.shape(threat), np.shape(importance), np.shape(distance_m))
        cols = _firing_columns(threat, importance, distance_m)
        out = np.clip(self._a @ cols, 0.0, 1.0).reshape(shape)
        return FuzzyEvaluation(cols.T.reshape(shape + (N_RULES,)), out, out >= WISH_THRESHOLD)
