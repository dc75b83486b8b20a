"""
The soak test of issue 7 item 5: a long paper_lab run with random transient faults.

Pure module (numpy + yaml, no rclpy). Three parts:

- **Schedule** (:func:`make_schedule`): a seeded random list of transient faults, one every
  20-40 s of mission time (uniform), in the scenario schema (``kind``, ``start_s``,
  ``duration_s``, ``uav_ids``, ``values``) of the kinds the fault machinery already injects:
  one UAV's mocap dropout of 0.5-3 s and every UAV's, a window of 30% target-packet loss with
  200 ms delay on one UAV's receive path, forced MPC solver failures (3 ticks: below the
  failsafe limit; 10 ticks: above it) and SIGKILL + respawn of one UAV's ``mpc_controller`` or
  ``tactic_decision``. The node hooks limit what can repeat (see :data:`LIMITS`): the decision
  node applies only its first ``packet_loss`` fault and the controller only one
  ``force_solver_failure`` window (counted in the ticks of the process, so one UAV drawn per
  schedule has its controller killed and the others get the solver failures); the launcher
  respawns a node at most ``runner.MAX_RESTARTS`` (5) times.
- **Scenario** (:func:`soak_scenario`): the paper_lab scenario stretched to the soak's duration,
  with the schedule as its ``faults`` and both node kinds in ``respawn``.
- **Judgement helpers**: per-process memory growth from RSS samples (:func:`memory_growth`),
  the judging window of each fault (:func:`fault_windows`) and the per-fault sub-run that
  :mod:`uav_tactics_tools.faults` judges (:func:`window_run`).
"""

import copy
import dataclasses
import math
import types
from typing import Any

import numpy as np
from uav_tactics_tools import faults as faults_mod
from uav_tactics_tools.rundata import RunData

__all__ = [
    'KINDS',
    'LIMITS',
    'MIN_GAP_S',
    'MAX_GAP_S',
    'fault_windows',
    'label',
    'make_schedule',
    'memory_growth',
    'soak_scenario',
    'solver_failure_tick',
    'window_run',
]

MIN_GAP_S = 20.0
MAX_GAP_S = 40.0
DROPOUT_S = (0.5, 3.0)
PACKET_WINDOW_S = (5.0, 15.0)
PACKET_FIRST_S = 70.0       # the paper_lab target appears at 50 s: judge loss once it is known
SOLVER_TICKS = (3, 10)      # below and above max_solver_failures (8)
END_MARGIN_S = 30.0         # no fault starts in the last END_MARGIN_S of the run
KILL_NODES = ('mpc_controller', 'tactic_decision')

# Soak kinds: (scenario kind, weight). The weight is the relative chance of being drawn.
KINDS: dict[str, tuple[str, float]] = {
    'mocap_dropout_one': ('mocap_dropout', 3.0),
    'mocap_dropout_all': ('mocap_dropout', 2.0),
    'packet_loss': ('packet_loss', 1.0),
    'solver_failure': ('solver_failure', 1.0),
    'kill_mpc_controller': ('kill_node', 1.5),
    'kill_tactic_decision': ('kill_node', 1.5),
}

# How often a kind can hit one UAV (see the module docstring for why).
LIMITS = {'packet_loss': 1, 'solver_failure': 1, 'kill_mpc_controller': 4,
          'kill_tactic_decision': 3}


def _tick(value: float, step: float) -> float:
    """Round ``value`` to a multiple of ``step`` (fault edges on the sim's tick grid)."""
    return round(round(value / step) * step, 6)


def label(fault: dict[str, Any]) -> str:
    """Return the soak kind of a scheduled fault (``mocap_dropout_all``, ``kill_...``)."""
    kind = fault['kind']
    if kind == 'mocap_dropout':
        return 'mocap_dropout_all' if not fault.get('uav_ids') else 'mocap_dropout_one'
    if kind == 'kill_node':
        return f'kill_{fault["values"]["node"]}'
    return kind


def make_schedule(seed: int, duration_s: float, uav_ids: tuple[int, ...] = (1, 2, 3),
                  first_s: float | None = None, mpc_dt_s: float = 0.5) -> list[dict[str, Any]]:
    """
    Draw the soak's fault schedule.

    Parameters
    ----------
    seed
        Seed of ``numpy.random.default_rng``: the same seed gives the same schedule.
    duration_s
        Mission duration [s]; no fault starts in its last END_MARGIN_S.
    uav_ids
        The scenario's UAVs.
    first_s
        Start of the first fault [s] (default: drawn in [MIN_GAP_S, MAX_GAP_S]).
    mpc_dt_s
        MPC sample time [s]: solver failures start on an MPC tick.

    Returns
    -------
    list of dict
        Faults in the scenario schema, sorted by ``start_s``; consecutive starts are 20-40 s
        apart and every fault ends before the next one starts.

    """
    if duration_s <= 0.0 or not math.isfinite(duration_s):
        raise ValueError(f'duration_s must be finite and > 0, got {duration_s}')
    if not uav_ids:
        raise ValueError('uav_ids must not be empty')
    rng = np.random.default_rng(seed)
    # One UAV's controller may be killed, the others' solvers forced to fail (never both: the
    # forced ticks count in the process's own MPC ticks, so a respawn would move them).
    kill_uav = int(uav_ids[int(rng.integers(len(uav_ids)))])
    used: dict[tuple[str, int], int] = {}
    for u in uav_ids:
        blocked = 'solver_failure' if u == kill_uav else 'kill_mpc_controller'
        used[(blocked, u)] = LIMITS[blocked]
    faults: list[dict[str, Any]] = []
    t = float(rng.uniform(MIN_GAP_S, MAX_GAP_S)) if first_s is None else float(first_s)
    while t <= duration_s - END_MARGIN_S:
        start = _tick(t, 0.1)
        fault = _draw(rng, start, uav_ids, used, mpc_dt_s)
        faults.append(fault)
        t += float(rng.uniform(MIN_GAP_S, MAX_GAP_S))
    return faults


def _allowed(kind: str, uid: int, start: float, used: dict[tuple[str, int], int]) -> bool:
    if used.get((kind, uid), 0) >= LIMITS.get(kind, 10**9):
        return False
    return kind != 'packet_loss' or start >= PACKET_FIRST_S


def _draw(rng: np.random.Generator, start: float, uav_ids: tuple[int, ...],
          used: dict[tuple[str, int], int], mpc_dt_s: float) -> dict[str, Any]:
    """Draw one fault starting at ``start``: a kind (by weight) among those still allowed."""
    options = []
    for kind, (_scenario_kind, weight) in KINDS.items():
        uids = [u for u in uav_ids if _allowed(kind, u, start, used)]
        if kind == 'mocap_dropout_all':
            uids = [0]
        if uids:
            options.append((kind, weight, uids))
    weights = np.array([w for _k, w, _u in options])
    kind, _w, uids = options[int(rng.choice(len(options), p=weights / weights.sum()))]
    uid = int(uids[int(rng.integers(len(uids)))])
    used[(kind, uid)] = used.get((kind, uid), 0) + 1
    if kind in ('mocap_dropout_one', 'mocap_dropout_all'):
        return {'kind': 'mocap_dropout', 'start_s': start,
                'duration_s': _tick(float(rng.uniform(*DROPOUT_S)), 0.1),
                'uav_ids': [] if kind == 'mocap_dropout_all' else [uid], 'values': {}}
    if kind == 'packet_loss':
        return {'kind': 'packet_loss', 'start_s': start,
                'duration_s': _tick(float(rng.uniform(*PACKET_WINDOW_S)), 0.1),
                'uav_ids': [uid],
                'values': {'loss_probability': 0.3, 'delay_s': 0.2,
                           'seed': int(rng.integers(1, 2**31 - 1))}}
    if kind == 'solver_failure':
        return {'kind': 'solver_failure', 'start_s': _tick(start, mpc_dt_s), 'duration_s': 0.0,
                'uav_ids': [uid], 'values': {'ticks': int(rng.choice(SOLVER_TICKS))}}
    node = kind.removeprefix('kill_')
    return {'kind': 'kill_node', 'start_s': start, 'duration_s': 0.0, 'uav_ids': [uid],
            'values': {'node': node}}


def fault_end_s(fault: dict[str, Any], mpc_dt_s: float = 0.5) -> float:
    """Return when a scheduled fault ends (a kill: its start; the respawn is judged)."""
    if fault['kind'] == 'solver_failure':
        return fault['start_s'] + int(fault['values']['ticks']) * mpc_dt_s
    return fault['start_s'] + fault['duration_s']


def solver_failure_tick(faults: list[dict[str, Any]], fault: dict[str, Any],
                        mpc_dt_s: float = 0.5) -> int:
    """Return faults.solver_failure_tick for schedule entries (dicts) of UAV uav_ids[0]."""
    def ns(f: dict[str, Any]) -> types.SimpleNamespace:
        return types.SimpleNamespace(kind=f['kind'], start_s=float(f['start_s']),
                                     duration_s=float(f.get('duration_s', 0.0)),
                                     uav_ids=tuple(f.get('uav_ids') or ()))
    return faults_mod.solver_failure_tick([ns(f) for f in faults], ns(fault),
                                          int(fault['uav_ids'][0]), mpc_dt_s)


def soak_scenario(base: dict[str, Any], duration_s: float, faults: list[dict[str, Any]],
                  name: str = 'soak_paper_lab') -> dict[str, Any]:
    """
    Return the soak scenario document: ``base`` (paper_lab) over ``duration_s`` with ``faults``.

    The last path leg is stretched so that the virtual leader's path covers the run, and both
    node kinds that the schedule may kill are respawned.
    """
    doc = copy.deepcopy(base)
    doc['name'] = name
    doc['description'] = (f'Soak: {base.get("name", "scenario")} for {duration_s:g} s with '
                          f'{len(faults)} random transient faults')
    doc['duration_s'] = float(duration_s)
    legs = doc['formation']['path']['legs']
    covered = sum(float(leg['duration_s']) for leg in legs[:-1])
    legs[-1]['duration_s'] = max(float(legs[-1]['duration_s']), duration_s - covered + 100.0)
    doc['faults'] = [copy.deepcopy(f) for f in faults]
    doc['respawn'] = list(KILL_NODES)
    return doc


def fault_windows(faults: list[dict[str, Any]], events: list[dict[str, Any]],
                  end_s: float, mpc_dt_s: float = 0.5, pre_s: float = 5.0,
                  post_s: float = 15.0) -> list[tuple[float, float, float]]:
    """
    Return, per fault, (judge_from, recovery, judge_to) in mission time [s].

    ``recovery`` is the fault's end (a kill: the first respawn of that node after it, from the
    launcher's events). The judging window reaches ``pre_s`` before the start and ``post_s``
    after the recovery, clipped so that it never overlaps the neighbouring faults.
    """
    out = []
    for i, f in enumerate(faults):
        recovery = fault_end_s(f, mpc_dt_s)
        if f['kind'] == 'kill_node':
            key = f'uav{f["uav_ids"][0]}/{f["values"]["node"]}'
            resp = [e['t_s'] for e in events if e.get('event') == 'respawn'
                    and e.get('node') == key and e.get('t_s') is not None
                    and e['t_s'] >= f['start_s'] - 1e-6]
            recovery = min(resp) if resp else math.nan
        prev_end = fault_end_s(faults[i - 1], mpc_dt_s) if i else 0.0
        nxt = faults[i + 1]['start_s'] if i + 1 < len(faults) else end_s
        lo = max(prev_end, f['start_s'] - pre_s)
        hi = min(nxt - 1e-3, (recovery if math.isfinite(recovery) else f['start_s']) + post_s)
        out.append((lo, recovery, max(hi, lo)))
    return out


def window_run(run: RunData, lo: float, hi: float, scenario: Any) -> RunData:
    """Return ``run`` cut to the samples stamped in [lo, hi], with ``scenario`` in it."""
    def cut(groups: dict[int, dict[str, np.ndarray]]) -> dict[int, dict[str, np.ndarray]]:
        out = {}
        for key, series in groups.items():
            keep = (series['t'] >= lo) & (series['t'] <= hi)
            out[key] = {k: v[keep] for k, v in series.items()}
        return out
    return dataclasses.replace(run, scenario=scenario, odom=cut(run.odom),
                               targets=cut(run.targets), setpoints=cut(run.setpoints),
                               tactics=cut(run.tactics), states=cut(run.states))


def memory_growth(samples: list[dict[str, Any]], from_s: float = 60.0,
                  min_life_s: float = 120.0) -> dict[str, dict[str, Any]]:
    """
    Return the RSS growth of every process from ``from_s`` of its life to its last sample.

    Parameters
    ----------
    samples
        Rows ``{'wall_s', 'mission_s', 'rss_kb': {key: {'pid': int, 'kb': int}}}``.
    from_s
        The baseline: the first sample at or after this mission time (a respawned process:
        this long after its first sample).
    min_life_s
        Processes sampled over less mission time than this (after the baseline) are listed but
        not judged.

    Returns
    -------
    dict
        Per key: ``pid`` (the longest-lived of the key's processes), ``base_kb``, ``end_kb``,
        ``max_kb``, ``growth`` (fraction; NaN when not judged), ``judged``, ``pids``.

    """
    by_pid: dict[tuple[str, int], list[tuple[float, int]]] = {}
    for row in samples:
        t = row.get('mission_s')
        if t is None:
            continue
        for key, v in row['rss_kb'].items():
            by_pid.setdefault((key, int(v['pid'])), []).append((float(t), int(v['kb'])))
    per_key: dict[str, list[dict[str, Any]]] = {}
    for (key, pid), rows in by_pid.items():
        rows.sort()
        t0 = rows[0][0]
        base_t = from_s if t0 <= 1.0 else t0 + from_s
        after = [r for r in rows if r[0] >= base_t]
        judged = bool(after) and after[-1][0] - after[0][0] >= min_life_s
        base = after[0][1] if after else rows[0][1]
        end = rows[-1][1]
        per_key.setdefault(key, []).append({
            'pid': pid, 'base_kb': base, 'end_kb': end, 'max_kb': max(r[1] for r in rows),
            'first_mission_s': t0, 'base_mission_s': after[0][0] if after else None,
            'end_mission_s': rows[-1][0], 'samples': len(rows), 'judged': judged,
            'growth': (end - base) / base if judged and base > 0 else math.nan})
    out: dict[str, dict[str, Any]] = {}
    for key, entries in sorted(per_key.items()):
        entries.sort(key=lambda e: e['first_mission_s'])
        judged = [e for e in entries if e['judged']]
        # The worst judged process of the key, else its longest-lived one.
        pick = (max(judged, key=lambda e: e['growth']) if judged else
                max(entries, key=lambda e: e['end_mission_s'] - e['first_mission_s']))
        out[key] = dict(pick, pids=[e['pid'] for e in entries])
    return out
