"""
The fault-injection campaign (issue 7 item 1): run fault scenarios and judge them from the bag.

Two halves, both without rclpy:

- **Run glue** (:func:`prepare_fault_run`, :func:`run_fault_scenario`): the launcher's plan
  (:func:`uav_tactics_tools.launcher.prepare_run`) plus what the launcher does not derive from a
  scenario's ``faults`` by itself, added to ``<run>/params.yaml`` before anything starts:
  ``solver_failure`` becomes the ``force_solver_failure`` / ``force_solver_failure_from`` test
  parameters of the named UAVs' ``mpc_controller`` (values ``ticks``; the first forced MPC tick
  is ``start_s / mpc_dt_s``), and on the HIL tier a ``mocap_dropout`` becomes ``CTL untrack N`` /
  ``CTL track N`` datagrams to ``fake_motive`` at its start and end. The launcher's own hooks do
  the rest: ``kill_node`` (SIGKILL at ``start_s``, respawn from the scenario's ``respawn`` list),
  the sim's ``mocap_dropout`` / ``latency`` / ``pose_noise`` / ``wind`` and the decision node's
  ``packet_loss`` (receive-path loss and delay) are read from the scenario by the nodes.
- **Judgement** (:func:`analyse`): from the bag (and the launcher's ``launch.json`` for kill and
  respawn times) the outcome every fault must have: every setpoint finite and inside the setpoint
  box, no two UAVs closer than 0.6 m (the report's BOX and SEP code, over the whole run, fault
  window included), the failsafe engaging within one inner-loop tick of the odometry timeout and
  ending by itself when data returns (ControllerState), the kind's own expected outcome, and the
  scenario's criteria outside the window from the fault's start to 30 s after its recovery
  (criteria whose params say ``full_only: true`` are skipped in a short CI window).

Measured per scenario: time to failsafe (from the fault's start), time to recover (from the
fault's end, or the respawn, to normal operation) and the minimum separation.
"""

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np
from uav_tactics_control.scenario import Criterion, load_scenario, Scenario
from uav_tactics_tools.criteria import CriterionResult, evaluate_one
from uav_tactics_tools.launcher import LaunchOptions, params_document, prepare_run, RunPlan
from uav_tactics_tools.rundata import FORMATION, load_run, RunData
import yaml

__all__ = [
    'Check',
    'FaultOutcome',
    'RECOVERY_MARGIN_S',
    'analyse',
    'fallback_rulebase',
    'fault_checks',
    'fault_window',
    'mpc_param',
    'prepare_fault_run',
    'solver_failure_tick',
    'write_table',
]

RECOVERY_MARGIN_S = 30.0  # criteria are judged outside [fault start, recovery + this]
MODE_FAILSAFE = 4
MODE_HOVER = 0
REASON_ODOM_STALE = 1
REASON_SOLVER_FAILED = 5
EPS = 1e-6


@dataclasses.dataclass(frozen=True)
class Check:
    """One checked expectation of a fault scenario."""

    name: str
    passed: bool
    detail: str


@dataclasses.dataclass
class FaultOutcome:
    """The judged outcome of one fault run."""

    scenario: str
    description: str
    tier: str
    mission_s: float
    window_s: tuple[float, float] | None
    time_to_failsafe_s: float | None
    time_to_recover_s: float | None
    min_separation_m: float
    checks: list[Check]
    criteria: list[CriterionResult]
    skipped_criteria: list[str]

    @property
    def passed(self) -> bool:
        """Return True when every check and every judged criterion passes."""
        return all(c.passed for c in self.checks) and all(c.passed for c in self.criteria)

    def as_json(self) -> dict[str, Any]:
        """Return the outcome as a JSON-ready mapping (``fault.json`` of the run)."""
        return {'scenario': self.scenario, 'description': self.description, 'tier': self.tier,
                'passed': self.passed, 'mission_s': self.mission_s,
                'window_s': list(self.window_s) if self.window_s else None,
                'time_to_failsafe_s': self.time_to_failsafe_s,
                'time_to_recover_s': self.time_to_recover_s,
                'min_separation_m': self.min_separation_m,
                'checks': [dataclasses.asdict(c) for c in self.checks],
                'criteria': [c.as_json() for c in self.criteria],
                'skipped_criteria': self.skipped_criteria}


# ---- run glue ----------------------------------------------------------------------------------

def fallback_rulebase(folder: Path) -> Path:
    """
    Write a stand-in rule base into ``folder`` (until config/rulebase.yaml is committed).

    Encircle when the threat is small (SS) and the importance large (LL), at any distance: the
    paper's target (0.2, 0.9) is wished for, a high-threat one never.
    """
    from uav_tactics_decision.fuzzy import N_RULES, RULE_LABELS
    from uav_tactics_decision.rulebase import RuleBase, save_rulebase
    q = np.zeros((N_RULES, 2))
    for rule, (threat, importance, _distance) in enumerate(RULE_LABELS):
        if threat == 'SS' and importance == 'LL':
            q[rule, 1] = 1.0
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / 'rulebase.yaml'
    save_rulebase(RuleBase.from_q_table(q, seed=1, training_scenario={'stand_in': True}), path)
    return path


def solver_failure_tick(faults: Iterable[Any], fault: Any, uid: int, mpc_dt_s: float) -> int:
    """
    Return the ``force_solver_failure_from`` index that makes ``fault`` start at its start_s.

    ``faults`` are every fault of the run (objects or namespaces with ``kind``, ``start_s``,
    ``duration_s`` and ``uav_ids``; empty ``uav_ids``: every UAV). The controller counts the
    forced failures in its own MPC ticks, and it answers no MPC tick while its odometry is
    missing: every MPC tick inside an earlier mocap dropout of UAV ``uid`` is one it never
    counts (measured in the first soak, before this rule: a failsafe 9 s late).
    """
    first = int(round(fault.start_s / mpc_dt_s))
    missed = 0
    for f in faults:
        if f.kind != 'mocap_dropout' or f.start_s >= fault.start_s:
            continue
        if f.uav_ids and uid not in f.uav_ids:
            continue
        lo = math.ceil(f.start_s / mpc_dt_s - 1e-9)
        hi = math.ceil((f.start_s + f.duration_s) / mpc_dt_s - 1e-9)
        missed += max(0, hi - lo)
    return first - missed


def _node_extra_params(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """Return per-node parameters that the scenario's faults need (``{fqn: {name: value}}``)."""
    extra: dict[str, dict[str, Any]] = {}
    for f in scenario.faults:
        if f.kind != 'solver_failure':
            continue
        ticks = int(f.value('ticks', 3))
        for uid in f.uav_ids or scenario.uav_ids:
            first = solver_failure_tick(scenario.faults, f, uid, scenario.timing.mpc_dt_s)
            extra.setdefault(f'/uav{uid}/mpc_controller', {}).update(
                {'force_solver_failure': ticks, 'force_solver_failure_from': first})
    return extra


def _hil_fault_events(scenario: Scenario, plan: RunPlan) -> list[tuple[float, bytes]]:
    """Return fake_motive datagrams for the scenario's mocap dropouts (HIL tier)."""
    rigid = {}
    for n in plan.nodes:
        if n.name == 'qball_driver':
            rigid[int(n.param('uav_id'))] = int(n.param('rigid_body_id'))
    events = []
    for f in scenario.faults:
        if f.kind != 'mocap_dropout':
            continue
        for uid in f.uav_ids or scenario.uav_ids:
            if uid in rigid:
                events.append((f.start_s, f'CTL untrack {rigid[uid]}'.encode()))
                if f.duration_s > 0.0:
                    events.append((f.start_s + f.duration_s, f'CTL track {rigid[uid]}'.encode()))
    return events


def _gumstix_proxies(scenario: Scenario, nodes: list[Any]) -> tuple[list[Any],
                                                                    list[dict[str, Any]]]:
    """
    Route each ``gumstix_drop`` UAV's Gumstix link through a cuttable proxy (HIL tier).

    The side that connects (the driver in the client role, else the fake_gumstix) is pointed at
    the proxy's port (:func:`uav_tactics_tools.fault_hil.proxy_port`); the proxy connects to
    the original port. Returns the nodes and the drops for
    :func:`uav_tactics_tools.fault_hil.start_gumstix_faults`.
    """
    from uav_tactics_tools.fault_hil import proxy_port
    drops: list[dict[str, Any]] = []
    out = list(nodes)
    for f in scenario.faults:
        if f.kind != 'gumstix_drop':
            continue
        for uid in f.uav_ids or scenario.uav_ids:
            ns = f'/uav{uid}'
            drivers = [n for n in out if n.namespace == ns and n.name == 'qball_driver']
            if not drivers:
                continue
            driver = drivers[0]
            connects = driver.param('gumstix_role', 'client') == 'client'
            port = int(str(driver.param('gumstix_uri')).rsplit(':', 1)[1])
            drops.append({'uav_id': uid, 'target_port': port, 'start_s': f.start_s,
                          'duration_s': f.duration_s, 'driver_connects': connects})
            proxy = f'tcpip://127.0.0.1:{proxy_port(uid)}'
            for k, n in enumerate(out):
                if n.namespace != ns:
                    continue
                if n.name == 'qball_driver' and connects:
                    params = dict(n.params)
                    params['gumstix_uri'] = proxy
                    out[k] = dataclasses.replace(n, params=tuple(params.items()))
                elif n.name == 'fake_gumstix' and not connects:
                    args = list(n.extra_args)
                    args[args.index('--uri') + 1] = proxy
                    out[k] = dataclasses.replace(n, extra_args=tuple(args))
    return out, drops


def prepare_fault_run(options: LaunchOptions, root: Path | None = None) -> RunPlan:
    """
    Plan a fault run: the launcher's plan, with the fault parameters and HIL events added.

    Rewrites ``<run>/params.yaml`` (the resolved parameters, fault hooks included) before any
    node starts; raises LaunchError like :func:`prepare_run`.
    """
    plan = prepare_run(options, root)
    extra = _node_extra_params(plan.scenario)
    nodes = []
    for n in plan.nodes:
        add = extra.get(n.fqn)
        if add:
            params = dict(n.params)
            params.update(add)
            n = dataclasses.replace(n, params=tuple(params.items()))
        nodes.append(n)
    hil = list(plan.hil_events)
    if options.hil:
        hil += _hil_fault_events(plan.scenario, plan)
        nodes, drops = _gumstix_proxies(plan.scenario, nodes)
        (plan.run_dir / 'gumstix_drops.json').write_text(json.dumps(drops, indent=1),
                                                         encoding='utf-8')
    plan = dataclasses.replace(plan, nodes=tuple(nodes), hil_events=tuple(sorted(hil)))
    tmp = plan.params_file.with_name(plan.params_file.name + '.tmp')
    tmp.write_text(yaml.safe_dump(params_document(plan.nodes), sort_keys=True), encoding='utf-8')
    tmp.replace(plan.params_file)
    return plan


# ---- judgement ---------------------------------------------------------------------------------

def _first(t: np.ndarray, mask: np.ndarray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if len(idx) else None


def _events(summary: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    return [e for e in summary.get('events', []) if e.get('event') == kind]


def fault_window(scenario: Scenario, summary: dict[str, Any]) -> tuple[float, float] | None:
    """
    Return the mission-time window [fault start, recovery] of the run's transient faults.

    A fault's recovery is its end (``start_s + duration_s``); a killed node's is its respawn
    (from ``launch.json``); a flight-long fault (``duration_s`` 0 and not a kill) has none.
    """
    lo, hi = math.inf, -math.inf
    kill_events, resp_events = _event_times(summary)
    for f in scenario.faults:
        if f.kind == 'kill_node':
            kills = [e['t_s'] for e in kill_events if e.get('t_s') is not None]
            resp = [e['t_s'] for e in resp_events if e.get('t_s') is not None]
            lo = min(lo, min(kills, default=f.start_s))
            hi = max(hi, max(resp, default=f.start_s))
        elif f.kind == 'solver_failure':
            lo = min(lo, f.start_s)
            hi = max(hi, f.start_s + int(f.value('ticks', 3)) * scenario.timing.mpc_dt_s)
        elif f.duration_s > 0.0:
            lo = min(lo, f.start_s)
            hi = max(hi, f.start_s + f.duration_s)
    return (lo, hi) if math.isfinite(lo) else None


def _timeout_checks(run: RunData, uids: list[int], start: float, end: float,
                    timeout_s: float, inner_dt: float,
                    arrival: bool = False) -> tuple[list[Check], float | None, float | None]:
    """
    Failsafe within one inner tick of the odometry timeout; ends when odometry returns.

    The end is bounded by one inner tick after the returning odometry's stamp, or with
    ``arrival`` (HIL, real time) after its arrival: the recorder's reception of it, which a
    controller on the same host sees at the same time. On HIL a pose reaches the controller
    about 11 ms after its exposure instant (median; up to 50 ms at p99 on the saturated
    2-core machine), so a controller that leaves failsafe at its very next tick can be more
    than one tick after the stamp.
    """
    checks: list[Check] = []
    t_fs_all: list[float] = []
    t_rec_all: list[float] = []
    for u in uids:
        odom, st = run.odom[u], run.states.get(u)
        before = odom['t'][odom['t'] < start - EPS]
        after = odom['t'][odom['t'] >= end - EPS]
        gap = odom['t'][(odom['t'] >= start - EPS) & (odom['t'] < end - EPS)]
        checks.append(Check(f'uav{u}.dropout', len(gap) == 0 and len(before) > 0,
                            f'{len(gap)} odometry samples inside [{start:g}, {end:g}) s'))
        if st is None or not len(before):
            checks.append(Check(f'uav{u}.failsafe', False, 'no ControllerState or odometry'))
            continue
        t_last = float(before[-1])
        expiry = t_last + timeout_s
        t_fs = _first(st['t'], (st['t'] > t_last + EPS) & (st['mode'] == MODE_FAILSAFE)
                      & (st['reason'] == REASON_ODOM_STALE))
        ok = t_fs is not None and expiry - EPS < t_fs <= expiry + inner_dt + EPS
        checks.append(Check(
            f'uav{u}.failsafe_engages', ok,
            f'last odometry {t_last:.3f} s, timeout at {expiry:.3f} s, MODE_FAILSAFE '
            f'(ODOM_STALE) at {t_fs if t_fs is None else round(t_fs, 3)} s (bound: within '
            f'{inner_dt:g} s after the timeout)'))
        if t_fs is None:
            continue
        t_fs_all.append(t_fs)
        t_back = float(after[0]) if len(after) else None
        t_ref = t_back
        if arrival and t_back is not None and 'recv' in odom:
            t_ref = max(t_back, float(odom['recv'][odom['t'] >= end - EPS][0]))
        t_rec = _first(st['t'], (st['t'] > t_fs + EPS) & (st['mode'] != MODE_FAILSAFE))
        ok = (t_back is not None and t_rec is not None and t_ref is not None
              and t_back - EPS <= t_rec <= t_ref + inner_dt + EPS)
        where = (f', received at {t_ref:.4f} s' if arrival and t_ref is not None else '')
        checks.append(Check(
            f'uav{u}.failsafe_ends', ok,
            f'odometry back at {t_back} s{where}, MODE_FAILSAFE left at {t_rec} s (bound: '
            f'within {inner_dt:g} s after its {"arrival" if arrival else "stamp"})'))
        if t_rec is not None:
            t_rec_all.append(t_rec)
    ttf = (max(t_fs_all) - start) if t_fs_all and len(t_fs_all) == len(uids) else None
    ttr = (max(t_rec_all) - end) if t_rec_all and len(t_rec_all) == len(uids) else None
    return checks, ttf, ttr


def _observed_dropout(run: RunData, uid: int, start: float, end: float,
                      timeout_s: float) -> tuple[float, float, str]:
    """
    Return the dropout window as the odometry shows it (HIL: fake_motive untracks in real time).

    On the HIL tier the launcher sends ``CTL untrack`` / ``CTL track`` when its mission clock
    reaches the fault's start and end, a few tens of ms late on a loaded machine, so the window is
    taken from the odometry: the gap longer than the odometry timeout that overlaps the commanded
    window most (a loaded machine makes short gaps of its own), from one odometry period after
    its last sample to its first sample after it. Returns ``(start, end, note)`` of UAV ``uid``;
    the nominal window if no such gap is seen.
    """
    t = run.odom[uid]['t']
    dt = np.diff(t)
    overlap = np.minimum(t[1:], end) - np.maximum(t[:-1], start)
    gaps = np.flatnonzero((dt > timeout_s) & (overlap > 0.0))
    if len(t) < 3 or not len(gaps):
        return start, end, f'UAV{uid}: no odometry gap found: the nominal window'
    g = int(gaps[np.argmax(overlap[gaps])])
    lo, hi = float(t[g]) + float(np.median(dt)), float(t[g + 1])
    return lo, hi, (f'UAV{uid}: odometry gap [{lo:.3f}, {hi:.3f}) s for the commanded '
                    f'[{start:g}, {end:g}) s')


def _leader(scenario: Scenario, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the virtual leader's position p_v(t) (SPEC §9: start_m plus the legs)."""
    x = np.full(len(t), scenario.path_start_m[0])
    y = np.full(len(t), scenario.path_start_m[1])
    t0 = 0.0
    for leg in scenario.path_legs:
        dt = np.clip(t - t0, 0.0, leg.duration_s)
        x = x + leg.velocity_mps[0] * dt
        y = y + leg.velocity_mps[1] * dt
        t0 += leg.duration_s
    return x, y


def slot_error(run: RunData, uid: int, lo: float, hi: float) -> float:
    """Return the largest distance of UAV ``uid`` from its own slot on the leader over [lo, hi]."""
    o = run.odom[uid]
    m = (o['t'] >= lo) & (o['t'] <= hi)
    if not m.any():
        return math.nan
    lx, ly = _leader(run.scenario, o['t'][m])
    slot = run.scenario.uav(uid).slot_m
    return float(np.max(np.hypot(o['x'][m] - lx - slot[0], o['y'][m] - ly - slot[1])))


def _follower_checks(run: RunData, dropped: list[int], start: float, end: float) -> list[Check]:
    """SPEC §9: while a UAV's odometry is stale, its chain follower tracks its own slot."""
    checks = []
    if end - start < 1.0 or run.scenario.topology != 'chain':
        return checks
    chain = [u for u in run.scenario.uav_ids
             if run.switch_time(u) is None or run.switch_time(u) > end]
    for u in dropped:
        if u not in chain or chain.index(u) + 1 >= len(chain):
            continue
        f = chain[chain.index(u) + 1]
        if f in dropped:
            continue
        err_f = slot_error(run, f, start + 0.5, end)
        err_u = slot_error(run, u, end - 0.1, end + 0.5)
        checks.append(Check(
            f'uav{f}.tracks_own_slot', err_f <= 0.05,
            f'UAV{f} (follower of UAV{u}) within {err_f:.3f} m of its own slot during the '
            f'dropout (bound 0.05 m) while UAV{u}, holding, was {err_u:.3f} m from its slot'))
    return checks


def _read_packets(bag: Path) -> dict[int, set[int]]:
    from uav_tactics_tools.bagio import read_messages
    boots: dict[int, set[int]] = {}
    for _topic, _ts, msg in read_messages(bag, ['/target_packets']):
        if msg.hops == 0:
            boots.setdefault(int(msg.sender_id), set()).add(int(msg.boot_id))
    return boots


def _diag_counts(bag: Path, key: str) -> dict[str, float]:
    """Return the last value of diagnostics ``key`` per status name."""
    from uav_tactics_tools.bagio import read_messages
    out: dict[str, float] = {}
    for _topic, _ts, msg in read_messages(bag, ['/diagnostics']):
        for status in msg.status:
            for kv in status.values:
                if kv.key == key:
                    try:
                        out[status.name] = float(kv.value)
                    except ValueError:
                        pass
    return out


def _gumstix_checks(bag: Path, uids: list[int]) -> list[Check]:
    """HIL: the proxy cut the link, the driver reconnected, and the link is up at the end."""
    checks = []
    path = Path(bag).parent / 'hil_faults.json'
    doc = json.loads(path.read_text(encoding='utf-8')) if path.exists() else {'events': []}
    connects = _diag_counts(bag, 'gumstix/connects')
    for u in uids:
        cuts = [e for e in doc['events'] if e.get('uav_id') == u]
        checks.append(Check(f'uav{u}.gumstix_cut', len(cuts) >= 1,
                            f'{len(cuts)} cuts of the Gumstix link ({path.name})'))
        mine = [v for k, v in connects.items() if f'uav{u}' in k]
        n = max(mine) if mine else 0.0
        checks.append(Check(f'uav{u}.gumstix_reconnected', n >= 1 + len(cuts),
                            f'driver diagnostics gumstix/connects = {n:g} at the end'))
    return checks


Events = list[dict[str, Any]]


def _event_times(summary: dict[str, Any]) -> tuple[Events, Events]:
    """
    Return the launcher's kill and respawn events with a mission time ``t_s`` each.

    Lab and HIL runs log a respawn without a mission time: it is the kill's mission time plus
    the wall time between the two events.
    """
    kills = [dict(e) for e in _events(summary, 'kill')]
    resp = [dict(e) for e in _events(summary, 'respawn')]
    for e in resp:
        if e.get('t_s') is None and kills and kills[0].get('t_s') is not None \
                and e.get('wall_s') is not None and kills[0].get('wall_s') is not None:
            e['t_s'] = kills[0]['t_s'] + (e['wall_s'] - kills[0]['wall_s'])
    return kills, resp


def fault_checks(run: RunData, bag: Path, summary: dict[str, Any], timeout_s: float,
                 inner_dt: float, max_solver_failures: int,
                 lab: bool = False) -> tuple[list[Check], float | None, float | None]:
    """
    Judge each fault of ``run.scenario`` on its own expected outcome.

    ``summary`` is the launcher's (its ``events``: kills and respawns); ``timeout_s`` the
    controllers' odometry timeout, ``inner_dt`` their inner-loop period [s]; ``lab``: a HIL run
    (a mocap dropout is judged on the odometry gap it made). Return the checks, the time to
    failsafe and the time to recover [s] (None where they do not apply). The soak judges each
    of its faults with this, on a window of its run.
    """
    sc = run.scenario
    checks: list[Check] = []
    ttf: float | None = None
    ttr: float | None = None
    for f in sc.faults:
        uids = list(f.uav_ids or sc.uav_ids)
        if f.kind == 'mocap_dropout':
            start, end = f.start_s, f.start_s + f.duration_s
            if not lab:
                c, ttf, ttr = _timeout_checks(run, uids, start, end, timeout_s, inner_dt)
                checks += c + _follower_checks(run, uids, start, end)
                continue
            # HIL: each UAV judged on its own odometry gap; times from the commanded start
            ttfs, ttrs, notes, los, his = [], [], [], [], []
            for u in uids:
                lo, hi, note = _observed_dropout(run, u, start, end, timeout_s)
                notes.append(note)
                los.append(lo)
                his.append(hi)
                c, a, b = _timeout_checks(run, [u], lo, hi, timeout_s, inner_dt, arrival=True)
                checks += c
                ttfs.append(None if a is None else a + lo - start)
                ttrs.append(b)
            checks += _follower_checks(run, uids, min(los), max(his))
            checks.append(Check('hil_dropout_window', True, '; '.join(notes)))
            ttf = max(ttfs) if None not in ttfs else None  # type: ignore[type-var]
            ttr = max(ttrs) if None not in ttrs else None  # type: ignore[type-var]
        elif f.kind == 'packet_loss':
            for u in sc.uav_ids:
                tac = run.tactics[u]
                known = tac['known'] > 0.5
                first = np.flatnonzero(known)
                lost = int(np.count_nonzero(~known[first[0]:])) if len(first) else -1
                checks.append(Check(f'uav{u}.target_kept', lost == 0,
                                    f'{lost} decision ticks without the target after it was '
                                    'first known (30% loss must not lose it)'))
            dropped = _diag_counts(bag, 'fault_dropped/target_packets')
            total = sum(dropped.values())
            checks.append(Check('packets_dropped', total > 0,
                                f'receive-path fault dropped {total:g} packet copies '
                                f'({dropped})'))
        elif f.kind == 'kill_node':
            node = str(f.value('node', 'mpc_controller'))
            kills, resp = _event_times(summary)
            checks.append(Check('killed_and_respawned', len(kills) == len(uids) == len(resp),
                                f'{len(kills)} kills, {len(resp)} respawns of {node}'))
            if not kills or not resp:
                continue
            t_kill, t_resp = kills[0]['t_s'], resp[-1]['t_s']
            for u in uids:
                if node == 'tactic_decision':
                    tac = run.tactics[u]
                    before = tac['tactic'][tac['t'] < t_kill]
                    after_m = tac['t'] > t_resp
                    want = int(before[-1]) if len(before) else FORMATION
                    got = tac['tactic'][after_m]
                    ok = len(got) > 0 and bool(np.all(got == want))
                    checks.append(Check(f'uav{u}.tactic_resumed', ok,
                                        f'tactic {want} before the kill, after the respawn '
                                        f'{sorted(set(got.astype(int).tolist()))}'))
                    t_back = _first(tac['t'], after_m)
                    boots = _read_packets(bag).get(u, set())
                    checks.append(Check(f'uav{u}.new_boot_id', len(boots) >= 2,
                                        f'{len(boots)} boot_ids of sender {u} on '
                                        '/target_packets'))
                else:
                    st = run.states[u]
                    before = st['mode'][st['t'] < t_kill]
                    want = int(before[-1]) if len(before) else MODE_HOVER
                    m = (st['t'] >= t_resp - EPS) & (st['mode'] != MODE_FAILSAFE) & (
                        st['mode'] != MODE_HOVER)
                    t_back = _first(st['t'], m)
                    mode_after = int(st['mode'][np.flatnonzero(m)[0]]) if t_back else -1
                    ok = t_back is not None and (mode_after == want or {
                        mode_after, want} <= {2, 3})
                    checks.append(Check(f'uav{u}.controller_resumed', ok,
                                        f'mode {want} before the kill, {mode_after} at '
                                        f'{t_back} s after the respawn at {t_resp:.2f} s'))
                if t_back is not None:
                    ttr = max(ttr or 0.0, t_back - t_kill)
        elif f.kind == 'gumstix_drop':
            checks += _gumstix_checks(bag, uids)
        elif f.kind == 'solver_failure':
            ticks = int(f.value('ticks', 3))
            for u in uids:
                st = run.states[u]
                # Failed solves: solver_ok false outside a stale-odometry failsafe (no solve is
                # attempted there: a loaded HIL run has some), once per MPC tick (the extra
                # states published at once on a change of mode share their MPC tick).
                bad = (st['solver_ok'] < 0.5) & ~((st['mode'] == MODE_FAILSAFE)
                                                  & (st['reason'] == REASON_ODOM_STALE))
                n_bad = len(np.unique(np.round(st['t'][bad] / sc.timing.mpc_dt_s)))
                checks.append(Check(f'uav{u}.forced_failures', n_bad == ticks,
                                    f'{n_bad} MPC ticks with solver_ok false (forced: {ticks})'))
                t_first = _first(st['t'], bad)
                t_fs = _first(st['t'], (st['mode'] == MODE_FAILSAFE)
                              & (st['reason'] == REASON_SOLVER_FAILED))
                if ticks >= max_solver_failures:
                    want = (t_first + (max_solver_failures - 1) * sc.timing.mpc_dt_s
                            if t_first is not None else math.nan)
                    ok = t_fs is not None and abs(t_fs - want) <= inner_dt + EPS
                    checks.append(Check(f'uav{u}.failsafe_engages', ok,
                                        f'MODE_FAILSAFE (SOLVER_FAILED) at {t_fs} s, expected '
                                        f'at the {max_solver_failures}th failure, {want:.2f} s'))
                    if t_fs is not None:
                        t_rec = _first(st['t'], (st['t'] > t_fs) & (st['mode'] != MODE_FAILSAFE))
                        t_end = t_first + ticks * sc.timing.mpc_dt_s
                        ok = t_rec is not None and abs(t_rec - t_end) <= inner_dt + EPS
                        checks.append(Check(f'uav{u}.failsafe_ends', ok,
                                            f'MODE_FAILSAFE left at {t_rec} s, first good '
                                            f'solve due at {t_end:.2f} s'))
                        ttf = t_fs - f.start_s
                        if t_rec is not None:
                            ttr = t_rec - t_end
                else:
                    checks.append(Check(f'uav{u}.no_failsafe', t_fs is None,
                                        f'{ticks} failures < max_solver_failures '
                                        f'{max_solver_failures}: no failsafe (got {t_fs})'))
    return checks, ttf, ttr


def _flee_checks(run: RunData, sc: Scenario) -> tuple[list[Check], float | None]:
    """Check a target faster than max_speed_mps: followed at the limit, lost, released."""
    checks: list[Check] = []
    fast = [t for t in sc.targets if math.hypot(*t.velocity_mps) > sc.max_speed_mps]
    if not fast:
        return checks, None
    tgt = fast[0]
    enc = [u for u in sc.uav_ids if run.switch_time(u) is not None]
    checks.append(Check('switched', len(enc) >= 1, f'UAVs that encircled: {enc}'))
    if not enc:
        return checks, None
    u = enc[0]
    ts = run.switch_time(u)
    tac = run.tactics[u]
    rel = _first(tac['t'], (tac['t'] > ts) & (tac['tactic'] == FORMATION))
    o = run.odom[u]
    m = (o['t'] >= ts) & (o['t'] <= (rel if rel is not None else run.end_s))
    vmax = float(np.max(np.hypot(o['vx'][m], o['vy'][m]))) if m.any() else math.nan
    v_all = float(np.max(np.hypot(o['vx'], o['vy'])))
    sp = run.setpoints[u]
    dt = np.diff(sp['t'])
    step = np.hypot(np.diff(sp['x']), np.diff(sp['y']))
    ok_dt = dt > 0
    sp_speed = float(np.max(step[ok_dt] / dt[ok_dt])) if ok_dt.any() else math.nan
    # The limit is on the vehicle's ground speed (SPEC §9); the position setpoint itself moves
    # at MPC ticks within the controller's last-resort rate limit (max_setpoint_speed_mps).
    checks.append(Check(f'uav{u}.speed_limit', v_all <= sc.max_speed_mps * 1.02,
                        f'ground speed max {v_all:.3f} m/s over the run (limit '
                        f'{sc.max_speed_mps} m/s); setpoint rate max {sp_speed:.2f} m/s'))
    checks.append(Check(f'uav{u}.follows_at_limit', vmax >= 0.8 * sc.max_speed_mps,
                        f'ground speed reached {vmax:.3f} m/s (>= 80% of the limit)'))
    # Last time any UAV had the target within its sensing radius (ground truth).
    tt = run.targets[tgt.target_id]
    last_in = -math.inf
    for v in sc.uav_ids:
        ov = run.odom[v]
        d = np.hypot(np.interp(tt['t'], ov['t'], ov['x']) - tt['x'],
                     np.interp(tt['t'], ov['t'], ov['y']) - tt['y'])
        inside = np.flatnonzero(d <= sc.decision.sensing_radius_m)
        if len(inside):
            last_in = max(last_in, float(tt['t'][inside[-1]]))
    expect = last_in + sc.decision.target_timeout_s
    dec = sc.timing.decision_dt_s
    ok = rel is not None and expect - dec - EPS <= rel <= expect + 2 * dec + EPS
    checks.append(Check(f'uav{u}.latch_released', ok,
                        f'target last inside a sensing radius at {last_in:.2f} s; latch released '
                        f'(FORMATION) at {rel} s, expected target_timeout_s '
                        f'{sc.decision.target_timeout_s} s later'))
    if rel is None:
        return checks, None
    # Rejoin: the UAV approaches its slot; it rejoins once within 0.2 m (SPEC §9).
    err_rel = slot_error(run, u, rel, rel + 0.1)
    m = o['t'] >= rel
    lx, ly = _leader(sc, o['t'][m])
    slot = sc.uav(u).slot_m
    err = np.hypot(o['x'][m] - lx - slot[0], o['y'][m] - ly - slot[1])
    t_join = _first(o['t'][m], err <= 0.2)
    checks.append(Check(f'uav{u}.rejoins_slot', t_join is not None,
                        f'{err_rel:.2f} m from its slot at the release, within 0.2 m at {t_join} '
                        f's (end: {err[-1]:.3f} m)'))
    return checks, (t_join - rel) if t_join is not None else None


def mpc_param(root: Path, name: str, default: float, lab: bool = False) -> float:
    """Return an mpc_controller parameter from its config file (``default`` if absent)."""
    config = 'mpc_controller_lab.yaml' if lab else 'mpc_controller.yaml'
    try:
        data = yaml.safe_load((root / 'config' / config).read_text())
        return float(data['/**']['ros__parameters'].get(name, default))
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
        return default


def analyse(bag: Path, summary: dict[str, Any], root: Path, short: bool = False,
            scenario: Scenario | None = None, lab: bool = False) -> FaultOutcome:
    """
    Judge one fault run from its bag and its launch summary.

    Parameters
    ----------
    bag
        The run's bag.
    summary
        The launcher's ``launch.json`` (kill and respawn events, outcome).
    root
        Workspace root (config/mpc_controller.yaml: odometry timeout, solver-failure limit).
    short
        A CI window: skip the criteria whose params say ``full_only: true``.
    scenario
        Default: the one stored in the bag.
    lab
        A lab or HIL run: the controller settings of config/mpc_controller_lab.yaml.

    """
    run = load_run(bag, scenario)
    sc = run.scenario
    inner_dt = 1.0 / sc.timing.inner_rate_hz
    timeout_s = mpc_param(root, 'odom_timeout_s', 0.1, lab)
    max_fail = int(mpc_param(root, 'max_solver_failures', 8, lab))
    checks = [Check('launcher', bool(summary.get('ok')),
                    f'launcher outcome {summary.get("outcome")}, failures '
                    f'{summary.get("failures")}')]
    box = evaluate_one(Criterion('BOX', 'every setpoint finite and inside the setpoint box'),
                       run)[0]
    sep = evaluate_one(Criterion('SEP', 'no two UAVs closer than 0.6 m',
                                 (('min_separation_m', 0.6),)), run)[0]
    checks.append(Check('setpoints_valid', box.passed, f'{box.value:g} invalid ({box.note}), '
                        'whole run'))
    checks.append(Check('separation', sep.passed, f'min {sep.value:.3f} m ({sep.note}), whole '
                        'run'))
    kind_checks, ttf, ttr = fault_checks(run, bag, summary, timeout_s, inner_dt, max_fail, lab)
    checks += kind_checks
    flee, t_join = _flee_checks(run, sc)
    checks += flee
    if t_join is not None:
        ttr = t_join
    window = fault_window(sc, summary)
    judged = run
    if window is not None:
        judged = run.excluding(window[0], window[1] + RECOVERY_MARGIN_S)
    results: list[CriterionResult] = []
    skipped = []
    for c in sc.criteria:
        if short and c.param('full_only', False):
            skipped.append(c.criterion_id)
            continue
        results += evaluate_one(c, judged)
    return FaultOutcome(scenario=sc.name, description=sc.description,
                        tier='short' if short else 'full', mission_s=run.end_s,
                        window_s=window, time_to_failsafe_s=ttf, time_to_recover_s=ttr,
                        min_separation_m=sep.value, checks=checks, criteria=results,
                        skipped_criteria=skipped)


# ---- the table ---------------------------------------------------------------------------------

def _num(value: float | None, unit: str) -> str:
    if value is None or not math.isfinite(value):
        return '-'
    return f'{value:.2f} {unit}'


def write_table(outcomes: list[dict[str, Any]], path: Path, header: str = '') -> str:
    """Write the campaign table (markdown) from ``fault.json`` documents; return the text."""
    lines = ['# Fault-injection campaign', '',
             '<!-- generated by scripts/fault_campaign.py from the runs; never edit by hand -->',
             '']
    if header:
        lines += [header, '']
    lines += ['| scenario | fault | tier | sim time | time to failsafe | time to recover | '
              'min separation | checks | criteria | result |',
              '|---|---|---|---|---|---|---|---|---|---|']
    for o in outcomes:
        n_ok = sum(1 for c in o['checks'] if c['passed'])
        c_ok = sum(1 for c in o['criteria'] if c['pass'])
        lines.append(
            f'| `{o["scenario"]}` | {o["description"].removeprefix("Fault: ")} | {o["tier"]} | '
            f'{o["mission_s"]:.0f} s | {_num(o["time_to_failsafe_s"], "s")} | '
            f'{_num(o["time_to_recover_s"], "s")} | {_num(o["min_separation_m"], "m")} | '
            f'{n_ok}/{len(o["checks"])} | {c_ok}/{len(o["criteria"])}'
            + (f' (skipped {", ".join(o["skipped_criteria"])})' if o['skipped_criteria'] else '')
            + f' | {"pass" if o["passed"] else "FAIL"} |')
    lines += ['', "Time to failsafe: from the fault's start to MODE_FAILSAFE in ControllerState. "
              "Time to recover: from the fault's end (a killed node: its kill) to normal "
              'operation (failsafe left, the respawned node back in its mode, or the latch '
              'released UAV within 0.2 m of its slot). Criteria are judged outside the window '
              f"from the fault's start to {RECOVERY_MARGIN_S:g} s after its recovery; BOX and "
              'SEP over the whole run.', '']
    for o in outcomes:
        bad = [c for c in o['checks'] if not c['passed']] + [
            {'name': c['id'], 'detail': f'{c["value"]} {c["op"]} {c["bound"]}'}
            for c in o['criteria'] if not c['pass']]
        lines.append(f'- `{o["scenario"]}`: ' + ('; '.join(
            f'{c["name"]}: {c["detail"]}' for c in o['checks'] if c['name'] not in (
                'launcher', 'setpoints_valid', 'separation')) or 'safety checks only'))
        for c in bad:
            lines.append(f'  - FAILED {c["name"]}: {c["detail"]}')
    text = '\n'.join(lines) + '\n'
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(text, encoding='utf-8')
    return text


def load_outcome(path: Path) -> dict[str, Any]:
    """Read one ``fault.json``."""
    return json.loads(Path(path).read_text(encoding='utf-8'))


def scenario_names(root: Path) -> list[str]:
    """Return the fault scenarios of ``config/scenarios/fault_*.yaml``, sorted."""
    return sorted(p.stem for p in (root / 'config' / 'scenarios').glob('fault_*.yaml'))


def is_hil(path: Path) -> bool:
    """
    Return True for a HIL-tier scenario, run on the HIL emulators only.

    A ``gumstix_drop`` fault (the sim has no Gumstix), or a ``fault_hil_*`` scenario: a fault in
    the lab geometry, since the lab drivers clamp every setpoint to the lab arena.
    """
    return Path(path).stem.startswith('fault_hil_') or any(
        f.kind == 'gumstix_drop' for f in load_scenario(path).faults)
