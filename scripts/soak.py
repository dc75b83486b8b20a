#!/usr/bin/env python3
"""
Soak test (issue 7 item 5): paper_lab for 30 min of sim time with random transient faults.

Usage: scripts/soak.py [--duration 1800] [--seed 1] [--out DIR] [--sample-s 5] [--judge DIR].
Builds the paper_lab scenario over ``--duration`` s of sim time with a seeded random schedule of
transient faults every 20-40 s (uav_tactics_tools.soak.make_schedule), runs it through the
launcher in lockstep with a recorded bag (the fault campaign's run glue:
faults.prepare_fault_run and runner._run, in a child process), samples the resident memory
(VmRSS) of every process of the run every ``--sample-s`` s of wall time with the sim time from
/clock, and judges: the launcher ended the mission normally and every node is alive at the end
(respawned only where the schedule killed it); no setpoint invalid or outside the setpoint box
in the bag; no process grew by more than 10% from its RSS at 1 min of mission time (a respawned
process: 1 min after its start) to the end; every fault recovered, as
uav_tactics_tools.faults judges that fault on its own window; the scenario's criteria outside
the fault windows. Writes ``<out>/soak.json``, prints a table, exits 0 only if all pass.
``--judge DIR`` judges an existing soak folder again without running it.
"""

import argparse
import dataclasses
import functools
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any

from uav_tactics_tools import faults as faults_mod
from uav_tactics_tools import soak
from uav_tactics_tools.launcher import default_root, LaunchError, LaunchOptions
from uav_tactics_tools.launcher import network_environment
import yaml

DEFAULT_DURATION_S = 1800.0
MAX_GROWTH = 0.10
RSS_FROM_S = 60.0


# ---- the run -----------------------------------------------------------------------------------

def _read_rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _children(state_file: Path) -> dict[str, int]:
    """Return the running processes of the run (key -> pid) from the launcher's state file."""
    try:
        state = json.loads(state_file.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return {}
    return {k: int(v['pid']) for k, v in state.items() if v.get('running') and v.get('pid')}


def launch(out: Path) -> int:
    """Run the soak scenario through the launcher (the child process of :func:`run`)."""
    from uav_tactics_tools import runner
    root = default_root()
    options = LaunchOptions(scenario=str(out / 'soak_paper_lab.yaml'), run_dir=out / 'run',
                            record_dir=out / 'run' / 'bag')
    try:
        plan = faults_mod.prepare_fault_run(options, root)
        env = network_environment(root)
    except LaunchError as exc:
        print(f'soak: error: {exc}', file=sys.stderr)
        return 2
    plan = _shift_solver_failures(plan, json.loads((out / 'schedule.json').read_text())['faults'])
    for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION'):
        os.environ[k] = env[k]
    args = argparse.Namespace(startup_timeout=180.0, stall_timeout=180.0, grace=10.0,
                              quiet=True)
    return runner._run(plan, env, args)


def _shift_solver_failures(plan: Any, schedule: list[dict[str, Any]]) -> Any:
    """Move each forced solver failure back by the MPC ticks its controller misses before it."""
    from uav_tactics_tools.launcher import params_document
    dt = plan.scenario.timing.mpc_dt_s
    index = {f'/uav{f["uav_ids"][0]}/mpc_controller': soak.solver_failure_tick(schedule, f, dt)
             for f in schedule if f['kind'] == 'solver_failure'}
    nodes = []
    for n in plan.nodes:
        if n.fqn in index:
            params = dict(n.params)
            params['force_solver_failure_from'] = index[n.fqn]
            n = dataclasses.replace(n, params=tuple(params.items()))
        nodes.append(n)
    plan = dataclasses.replace(plan, nodes=tuple(nodes))
    tmp = plan.params_file.with_name(plan.params_file.name + '.tmp')
    tmp.write_text(yaml.safe_dump(params_document(plan.nodes), sort_keys=True), encoding='utf-8')
    tmp.replace(plan.params_file)
    return plan


class _ClockMonitor:
    """The newest sim time on /clock, from a private rclpy context (no effect on the graph)."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from uav_tactics_control.ros_common import CLOCK_QOS
        self._rclpy = rclpy
        self._ctx = Context()
        rclpy.init(context=self._ctx)
        self._node = rclpy.create_node('soak_monitor', context=self._ctx)
        self.sim_s: float | None = None
        self._node.create_subscription(Clock, '/clock', self._on_clock, CLOCK_QOS)
        self._executor = SingleThreadedExecutor(context=self._ctx)
        self._executor.add_node(self._node)

    def _on_clock(self, msg: Any) -> None:
        t = msg.clock.sec + 1e-9 * msg.clock.nanosec
        self.sim_s = t if self.sim_s is None else max(self.sim_s, t)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self._executor.spin_once(timeout_sec=min(0.2, max(0.0, deadline - time.monotonic())))

    def close(self) -> None:
        self._executor.shutdown()
        self._node.destroy_node()
        self._rclpy.shutdown(context=self._ctx)


def run(out: Path, duration_s: float, seed: int, sample_s: float) -> None:
    """Write the schedule and scenario, run the launcher, sample RSS into ``rss.json``."""
    root = default_root()
    base = yaml.safe_load((root / 'config' / 'scenarios' / 'paper_lab.yaml').read_text())
    timing = base.get('timing', {})
    uav_ids = tuple(int(u['id']) for u in base['uavs'])
    schedule = soak.make_schedule(seed, duration_s, uav_ids,
                                  mpc_dt_s=float(timing.get('mpc_dt_s', 0.5)))
    doc = soak.soak_scenario(base, duration_s, schedule)
    rulebase = doc['decision'].get('rulebase', 'config/rulebase.yaml')
    if not Path(rulebase).is_absolute():
        doc['decision']['rulebase'] = str(root / rulebase)
    out.mkdir(parents=True)
    (out / 'soak_paper_lab.yaml').write_text(yaml.safe_dump(doc, sort_keys=False),
                                             encoding='utf-8')
    (out / 'schedule.json').write_text(json.dumps(
        {'seed': seed, 'duration_s': duration_s, 'faults': schedule}, indent=1) + '\n',
        encoding='utf-8')
    counts: dict[str, int] = {}
    for f in schedule:
        counts[soak.label(f)] = counts.get(soak.label(f), 0) + 1
    print(f'soak: {len(schedule)} faults over {duration_s:g} s (seed {seed}): {counts}')
    env = network_environment(root)
    for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION'):
        os.environ[k] = env[k]
    print(f'soak: ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}; run folder {out / "run"}')
    monitor = _ClockMonitor()
    log = (out / 'launcher.log').open('wb')
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), '--launch', str(out)],
                            env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    samples: list[dict[str, Any]] = []
    t0 = time.monotonic()
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    state_file = out / 'run' / 'processes.json'
    last_print = 0.0
    try:
        while proc.poll() is None:
            if stop:
                os.killpg(proc.pid, signal.SIGINT)
                stop.clear()
            monitor.spin_for(sample_s)
            kids = _children(state_file)
            if 'sim' not in kids:
                continue  # not started yet, or the mission ended (the sim exits at its end)
            rss = {}
            for key, pid in list(kids.items()) + [('launcher', proc.pid)]:
                kb = _read_rss_kb(pid)
                if kb is not None:
                    rss[key] = {'pid': pid, 'kb': kb}
            samples.append({'wall_s': round(time.monotonic() - t0, 2),
                            'mission_s': monitor.sim_s, 'rss_kb': rss})
            if time.monotonic() - last_print > 60.0:
                last_print = time.monotonic()
                total = sum(v['kb'] for v in rss.values()) / 1024.0
                print(f'soak: wall {time.monotonic() - t0:7.0f} s, mission '
                      f'{monitor.sim_s or 0.0:7.1f} s, {len(rss)} processes, RSS {total:.0f} MiB',
                      flush=True)
                _write_json(out / 'rss.json', {'samples': samples})
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        log.close()
        monitor.close()
        _write_json(out / 'rss.json', {'samples': samples, 'launcher_rc': proc.returncode,
                                       'wall_s': time.monotonic() - t0})


def _write_json(path: Path, doc: Any) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    tmp.replace(path)


# ---- the judgement -----------------------------------------------------------------------------

def _check(name: str, passed: bool, detail: str) -> dict[str, Any]:
    return {'name': name, 'passed': bool(passed), 'detail': detail}


def judge(out: Path, margin_s: float) -> dict[str, Any]:
    """Judge a soak folder; return (and write) the ``soak.json`` document."""
    from uav_tactics_control.scenario import Criterion
    from uav_tactics_tools.criteria import evaluate_one
    from uav_tactics_tools.rundata import load_run
    root = default_root()
    # The per-fault judgement reads the whole bag for packet and diagnostics checks: read once.
    faults_mod._read_packets = functools.lru_cache(maxsize=None)(faults_mod._read_packets)
    faults_mod._diag_counts = functools.lru_cache(maxsize=None)(faults_mod._diag_counts)
    sched = json.loads((out / 'schedule.json').read_text(encoding='utf-8'))
    rss_doc = json.loads((out / 'rss.json').read_text(encoding='utf-8'))
    run_dir = out / 'run'
    summary = json.loads((run_dir / 'launch.json').read_text(encoding='utf-8'))
    state = json.loads((run_dir / 'processes.json').read_text(encoding='utf-8'))
    schedule = sched['faults']
    duration_s = float(sched['duration_s'])
    t_judge = time.monotonic()
    checks: list[dict[str, Any]] = []

    # 1. the launcher and the nodes
    checks.append(_check('launcher', summary.get('ok') and summary.get('outcome') == 'mission_end'
                         and summary.get('mission_s', 0.0) >= duration_s - 1.0,
                         f'outcome {summary.get("outcome")}, mission {summary.get("mission_s")} '
                         f's, failures {summary.get("failures")}'))
    kills: dict[str, int] = {}
    for f in schedule:
        if f['kind'] == 'kill_node':
            key = f'uav{f["uav_ids"][0]}/{f["values"]["node"]}'
            kills[key] = kills.get(key, 0) + 1
    restarts = {k: int(v['restarts']) for k, v in state.items()}
    bad = {k: (restarts[k], kills.get(k, 0)) for k in restarts if restarts[k] != kills.get(k, 0)}
    checks.append(_check('respawns_as_scheduled', not bad and set(kills) <= set(restarts),
                         f'restarts {restarts}; scheduled kills {kills}; mismatched '
                         f'(restarts, kills) {bad}'))
    samples = rss_doc['samples']
    last = samples[-1]['rss_kb'] if samples else {}
    missing = sorted(set(state) - set(last))
    checks.append(_check('alive_at_end', bool(samples) and not missing,
                         f'{len(last) - 1 if last else 0} nodes alive in the last sample (mission '
                         f'{samples[-1]["mission_s"] if samples else None} s); missing {missing}'))

    # 2. outputs
    run = load_run(run_dir / 'bag')
    sc = run.scenario
    for crit in (Criterion('BOX', 'every setpoint finite and inside the setpoint box'),
                 Criterion('SEP', 'no two UAVs closer than 0.6 m',
                           (('min_separation_m', 0.6),))):
        r = evaluate_one(crit, run)[0]
        checks.append(_check(f'whole_run.{crit.criterion_id}', r.passed,
                             f'{r.value:g} {r.op} {r.bound:g} {r.unit} {r.note}'.strip()))
    # Coverage of the bag (informational: the recorder may miss samples of depth-1 topics on a
    # loaded host; what it recorded is what BOX judged).
    coverage = {u: round(len(s['t']) / (duration_s * sc.timing.inner_rate_hz + 1), 4)
                for u, s in run.setpoints.items()}

    # 3. memory
    growth = soak.memory_growth(samples, from_s=RSS_FROM_S)
    worst = {k: v['growth'] for k, v in growth.items() if v['judged']}
    over = {k: round(g, 4) for k, g in worst.items() if not g <= MAX_GROWTH}
    unjudged = sorted(k for k, v in growth.items() if not v['judged'])
    checks.append(_check('memory_growth', bool(worst) and not over,
                         f'max growth {max(worst.values(), default=math.nan):.4f} '
                         f'(bound {MAX_GROWTH:g}); over the bound {over}; not judged (too short '
                         f'lived) {unjudged}'))

    # 4. every fault on its own window, as faults.py judges it
    inner_dt = 1.0 / sc.timing.inner_rate_hz
    timeout_s = faults_mod.mpc_param(root, 'odom_timeout_s', 0.1)
    max_fail = int(_mpc_int(root, 'max_solver_failures', 8))
    events = summary.get('events', [])
    windows = soak.fault_windows(schedule, events, run.end_s, sc.timing.mpc_dt_s)
    rows = []
    for i, (f, spec, (lo, recovery, hi)) in enumerate(zip(sc.faults, schedule, windows)):
        sub = soak.window_run(run, lo, hi, dataclasses.replace(sc, faults=(f,)))
        key = (f'uav{spec["uav_ids"][0]}/{spec["values"]["node"]}'
               if spec['kind'] == 'kill_node' else None)
        sub_events = [e for e in events if e.get('node') == key and e.get('t_s') is not None
                      and lo - 1e-6 <= e['t_s'] <= hi + 1e-6]
        try:
            fc, ttf, ttr = faults_mod.fault_checks(sub, run_dir / 'bag', {'events': sub_events},
                                                   timeout_s, inner_dt, max_fail)
            fchecks = [dataclasses.asdict(c) for c in fc]
        except Exception as exc:  # noqa: B902 (a fault that cannot be judged fails, reported)
            fchecks = [{'name': 'judged', 'passed': False, 'detail': repr(exc)}]
            ttf = ttr = None
        if not fchecks:
            fchecks = [{'name': 'judged', 'passed': False, 'detail': 'no check for this kind'}]
        rows.append({'index': i, 'label': soak.label(spec), 'start_s': spec['start_s'],
                     'duration_s': spec['duration_s'], 'uav_ids': spec['uav_ids'],
                     'values': spec['values'], 'window_s': [lo, hi],
                     'recovery_s': recovery if math.isfinite(recovery) else None,
                     'time_to_failsafe_s': ttf, 'time_to_recover_s': ttr,
                     'recovered': all(c['passed'] for c in fchecks), 'checks': fchecks})
    n_rec = sum(r['recovered'] for r in rows)
    checks.append(_check('faults_recovered', n_rec == len(rows) == len(schedule) > 0,
                         f'{n_rec}/{len(rows)} faults recovered'))

    # 5. the scenario's criteria outside [start, recovery + margin] of every fault
    judged = run
    for f, (_lo, recovery, _hi) in zip(schedule, windows):
        end = recovery if math.isfinite(recovery) else f['start_s']
        judged = judged.excluding(f['start_s'], end + margin_s)
    crit = []
    for c in sc.criteria:
        for r in evaluate_one(c, judged):
            crit.append(r.as_json())
    checks.append(_check('criteria_outside_faults', all(c['pass'] for c in crit),
                         f'{sum(c["pass"] for c in crit)}/{len(crit)} criteria pass outside the '
                         f'fault windows (+{margin_s:g} s)'))
    doc = {'scenario': sc.name, 'seed': sched['seed'], 'duration_s': duration_s,
           'passed': all(c['passed'] for c in checks), 'checks': checks,
           'launcher': {k: summary.get(k) for k in ('outcome', 'ok', 'failures', 'graph_up_s',
                                                    'wall_s', 'mission_s', 'speed',
                                                    'restarts')},
           'wall_s': rss_doc.get('wall_s'), 'judge_wall_s': time.monotonic() - t_judge,
           'rss_samples': len(samples), 'setpoint_coverage': coverage,
           'memory': growth, 'faults': rows, 'criteria': crit,
           'margin_s': margin_s}
    _write_json(out / 'soak.json', doc)
    return doc


def _mpc_int(root: Path, name: str, default: int) -> float:
    return faults_mod.mpc_param(root, name, float(default))


def print_table(doc: dict[str, Any]) -> None:
    """Print the faults, the memory and the checks of a judged soak."""
    print(f'\nsoak {doc["scenario"]}: {doc["duration_s"]:g} s of sim time, seed {doc["seed"]}, '
          f'wall {doc["wall_s"] or math.nan:.0f} s')
    print(f'{"#":>3} {"t [s]":>7} {"fault":<21} {"uavs":<6} {"dur":>5} {"to fs":>6} '
          f'{"to rec":>6}  result')
    for r in doc['faults']:
        extra = r['values'].get('ticks', r['values'].get('node', ''))
        fails = [c['name'] for c in r['checks'] if not c['passed']]
        print(f'{r["index"]:>3} {r["start_s"]:7.1f} {r["label"]:<21} '
              f'{",".join(map(str, r["uav_ids"])) or "all":<6} '
              f'{r["duration_s"] if r["duration_s"] else extra!s:>5} '
              f'{_fmt(r["time_to_failsafe_s"])} {_fmt(r["time_to_recover_s"])}  '
              + ('recovered' if r['recovered'] else 'FAILED ' + ', '.join(fails)))
    print(f'\n{"process":<24} {"pids":>4} {"at 1 min":>10} {"end":>10} {"max":>10} '
          f'{"growth":>8}')
    for key, m in doc['memory'].items():
        g = f'{100 * m["growth"]:+7.2f}%' if m['judged'] else '    -   '
        print(f'{key:<24} {len(m["pids"]):>4} {m["base_kb"] / 1024:8.1f}MB '
              f'{m["end_kb"] / 1024:8.1f}MB {m["max_kb"] / 1024:8.1f}MB {g:>8}')
    print(f'\nsetpoints in the bag per UAV (fraction of the inner-loop ticks): '
          f'{doc["setpoint_coverage"]}')
    for c in doc['checks']:
        print(f'{"ok  " if c["passed"] else "FAIL"} {c["name"]}: {c["detail"]}')
    print(f'\nsoak: {"PASS" if doc["passed"] else "FAIL"}')


def _fmt(value: float | None) -> str:
    return f'{value:6.2f}' if value is not None and math.isfinite(value) else '     -'


def main(argv: list[str]) -> int:
    """Run (or judge) the soak; return 0 only when every check passes."""
    root = default_root()
    p = argparse.ArgumentParser(prog='soak.py', description=__doc__.splitlines()[1])
    p.add_argument('--duration', type=float, default=DEFAULT_DURATION_S,
                   help='mission duration [s of sim time] (default 1800)')
    p.add_argument('--seed', type=int, default=1, help='seed of the fault schedule')
    p.add_argument('--out', type=Path, default=None,
                   help='soak folder (must not exist; default runs/soak-<time>)')
    p.add_argument('--sample-s', type=float, default=5.0,
                   help='RSS sampling period [s of wall time]')
    p.add_argument('--margin-s', type=float, default=15.0,
                   help='criteria are judged outside [fault start, recovery + this] [s]')
    p.add_argument('--judge', type=Path, default=None, metavar='DIR',
                   help='run nothing: judge the soak folder DIR again')
    p.add_argument('--launch', type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.launch is not None:
        return launch(args.launch.resolve())
    if args.judge is not None:
        out = args.judge.resolve()
    else:
        out = (args.out or root / 'runs' / time.strftime('soak-%Y%m%d-%H%M%S')).resolve()
        if out.exists():
            print(f'soak: {out} exists (runs are never overwritten)', file=sys.stderr)
            return 2
        run(out, args.duration, args.seed, args.sample_s)
    doc = judge(out, args.margin_s)
    print_table(doc)
    print(f'soak: wrote {out / "soak.json"}')
    return 0 if doc['passed'] else 1


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
