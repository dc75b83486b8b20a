#!/usr/bin/env python3
"""
Benchmark the real node graph: speed, CPU use, odometry-to-setpoint latency, tick lateness.

Issue 6. For the paper scenario (3 UAVs) and for N = 10 and 20 UAVs, lockstep and free running,
every case runs ``scripts/launch_sim.py`` (the real graph: the sim, N mpc_controller and N
tactic_decision processes) and measures

- the speed: sim seconds per wall second from the sim's own end-of-mission line (mission start
  to end, without start-up and shutdown); free running also the ticks the sim skipped behind
  real time;
- the CPU use: ``getrusage(RUSAGE_CHILDREN)`` around the launcher (every descendant, start-up
  and shutdown included) and, for the mission window only (graph up to the end of the mission),
  ``/proc`` samples of the launcher's process tree every 0.25 s, by process kind, beside the
  machine's total busy time from ``/proc/stat`` (the others' share on a shared machine); in
  percent of one core (2 cores: at most 200 %);
- from the controllers' timing hook (``UAV_TACTICS_TIMING_DIR``, see
  ``uav_tactics_control/timing.py`` for the definitions): the latency from the DDS reception of
  an own odometry sample to the publish of the first setpoint computed from it, the tick
  lateness, missed inner-loop and MPC ticks; pooled over every controller, after a warm-up of
  ``--warmup-s`` seconds of sim time (median, p99, max).

A bare prototype is measured in the same run as the peer (BENCH.md): one sim process and N
controller processes that answer a 50 Hz sim-time timer with a setpoint and do nothing else, in
lockstep (``proto3``, ``proto10``). With ``--compose`` modes offered by the launcher (detected from
its ``--help``), every graph case runs once per mode. Cases are interleaved, each with a wall
time limit, the whole run with a budget; the results go to bench/results/graph.json with the
machine's load (uptime before and after every case).

Usage: ``.venv/bin/python bench/graph.py`` (default set, about 12-20 min on an idle 2-core
machine); ``--quick`` (about 4 min), ``--cases paper3-lockstep,proto3``, ``--compose none``,
``--scale 0.5`` (shorter missions), ``--budget-s 900``. Internal subcommands ``proto-sim`` and
``proto-ctl`` are the prototype's processes.
"""

import argparse
import dataclasses
import datetime
import glob
import json
import math
import os
from pathlib import Path
import platform
import re
import resource
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Iterable

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / 'src' / 'uav_tactics_control')]

from uav_tactics_control.timing import percentile  # noqa: E402

INNER_RATE_HZ = 50.0
PAPER_MISSION_S = 240.0
TARGET_PAPER_WALL_S = 60.0
_NS = 1_000_000_000
_CLK_TCK = os.sysconf('SC_CLK_TCK')


@dataclasses.dataclass(frozen=True)
class Case:
    """One measurement: the real graph (``kind='graph'``) or the bare prototype."""

    name: str
    kind: str
    uavs: int
    duration_s: float
    speed: float | None = None  # None: lockstep; else free running at this factor
    compose: str = 'none'

    @property
    def label(self) -> str:
        """Return the case name with its compose mode when not the default."""
        return self.name if self.compose == 'none' else f'{self.name}[compose={self.compose}]'


# name: (kind, uavs, default duration [s], --quick duration [s], speed)
CASES: dict[str, tuple[str, int, float, float, float | None]] = {
    'proto3': ('proto', 3, 60.0, 20.0, None),
    'paper3-lockstep': ('graph', 3, PAPER_MISSION_S, 60.0, None),
    'proto10': ('proto', 10, 30.0, 10.0, None),
    'n10-lockstep': ('graph', 10, 30.0, 10.0, None),
    'paper3-free': ('graph', 3, 30.0, 15.0, 1.0),
    'n10-free': ('graph', 10, 30.0, 15.0, 1.0),
    'n20-lockstep': ('graph', 20, 20.0, 8.0, None),
    'n20-free': ('graph', 20, 20.0, 10.0, 1.0),
}


# ---- pure helpers (tested in test/test_bench_graph.py) ------------------------------------------

_SIM_END = re.compile(
    r'mission ended at t = (?P<sim>[0-9.]+) s after (?P<wall>[0-9.]+) s of wall time'
    r'.*?sim CPU (?P<cpu>[0-9.]+) s'
    r'(?:.*?(?P<repub>\d+) re-publications)?'
    r'(?:.*?(?P<skipped>\d+) ticks skipped behind real time)?')


def parse_sim_end(text: str) -> dict[str, float] | None:
    """Return the sim's end-of-mission numbers from its log text (None when absent)."""
    found = None
    for m in _SIM_END.finditer(text):
        found = m
    if found is None:
        return None
    out = {'sim_s': float(found['sim']), 'wall_s': float(found['wall']),
           'sim_cpu_s': float(found['cpu'])}
    if found['repub'] is not None:
        out['republications'] = int(found['repub'])
    if found['skipped'] is not None:
        out['skipped_ticks'] = int(found['skipped'])
    return out


def compose_modes(help_text: str) -> list[str]:
    """Return the ``--compose`` choices named in a launcher's ``--help`` (empty: no option)."""
    m = re.search(r'--compose\s+\{([a-z_,]+)\}', help_text)
    return m.group(1).split(',') if m else []


def parse_proc_stat(text: str) -> tuple[int, int, int]:
    """Return ``(pid, ppid, utime + stime [clock ticks])`` of a ``/proc/<pid>/stat`` line."""
    head, rest = text.rsplit(')', 1)
    pid = int(head.split('(', 1)[0])
    f = rest.split()
    return pid, int(f[1]), int(f[11]) + int(f[12])


def descendants(parents: dict[int, int], roots: Iterable[int]) -> set[int]:
    """Return ``roots`` and every process below them, from a pid -> ppid map."""
    children: dict[int, list[int]] = {}
    for pid, ppid in parents.items():
        children.setdefault(ppid, []).append(pid)
    out: set[int] = set()
    todo = list(roots)
    while todo:
        pid = todo.pop()
        if pid in out:
            continue
        out.add(pid)
        todo.extend(children.get(pid, ()))
    return out


def process_kind(cmdline: str) -> str:
    """Classify a process of a run by its command line."""
    for needle, kind in (('compose_host', 'composed'), ('proto-sim', 'sim'),
                         ('proto-ctl', 'controller'),
                         ('qball_driver/sim', 'sim'), ('mpc_controller', 'controller'),
                         ('tactic_decision', 'decision'), ('launch_sim.py', 'launcher'),
                         ('record.py', 'recorder')):
        if needle in cmdline:
            return kind
    return 'other'


def stats_ms(values_us: list[float]) -> dict[str, float | int]:
    """Return count, median, p99 and max [ms] of values in microseconds."""
    vals = [v / 1000.0 for v in values_us]
    return {'count': len(vals), 'median': percentile(vals, 50.0), 'p99': percentile(vals, 99.0),
            'max': max(vals) if vals else math.nan}


def pool_timing(files: list[dict[str, Any]], warmup_s: float) -> dict[str, Any] | None:
    """
    Pool the controllers' timing files of one run (rows after the warm-up).

    Parameters
    ----------
    files
        The parsed JSON files (uav_tactics_control/timing.py ``to_dict`` plus ``node``).
    warmup_s
        Rows of ticks before this sim time are left out of the statistics (the counters of
        missed ticks cover the whole run).

    Returns
    -------
    dict or None
        Pooled statistics [ms] and summed counters; None without files.

    """
    if not files:
        return None
    pooled: dict[str, list[float]] = {k: [] for k in ('latency_us', 'latency_cb_us',
                                                      'lateness_us', 'cb_inner', 'cb_mpc')}
    per_node_p99 = []
    counters = dict.fromkeys(('ticks', 'inner_missed', 'mpc_ticks', 'mpc_missed', 'mpc_late',
                              'mpc_skipped', 'odom_unused'), 0)
    for data in files:
        rate = float(data.get('inner_rate_hz', INNER_RATE_HZ))
        first = int(math.ceil(warmup_s * rate))
        rows = data['rows']
        node_lat = []
        for i, tick in enumerate(rows['tick']):
            if tick < first:
                continue
            for name in ('latency_us', 'latency_cb_us', 'lateness_us'):
                v = rows[name][i]
                if v is not None:
                    pooled[name].append(v)
            if rows['latency_us'][i] is not None:
                node_lat.append(rows['latency_us'][i])
            cb = rows['callback_us'][i]
            if cb is not None:
                pooled['cb_mpc' if rows['mpc'][i] else 'cb_inner'].append(cb)
        for k in counters:
            counters[k] += int(data.get(k, 0))
        per_node_p99.append(percentile(node_lat, 99.0) / 1000.0 if node_lat else math.nan)
    return {'controllers': len(files), 'warmup_s': warmup_s,
            'latency_ms': stats_ms(pooled['latency_us']),
            'latency_from_callback_ms': stats_ms(pooled['latency_cb_us']),
            'lateness_ms': stats_ms(pooled['lateness_us']),
            'callback_inner_ms': stats_ms(pooled['cb_inner']),
            'callback_mpc_ms': stats_ms(pooled['cb_mpc']),
            'latency_p99_worst_controller_ms': max(per_node_p99) if per_node_p99 else math.nan,
            **counters}


def _get(result: dict[str, Any], *path: str) -> Any:
    for key in path:
        if not isinstance(result, dict):
            return None
        result = result.get(key)
    return result


def evaluate_targets(results: list[dict[str, Any]],
                     inner_rate_hz: float = INNER_RATE_HZ) -> list[dict[str, Any]]:
    """
    Judge the issue's targets on every case they apply to (one row per case and target).

    T1 paper lockstep: 240 s of mission in <= 60 s of wall time (speed >= 4; a shorter mission
    is judged by its speed). T2 N = 3: latency p99 <= one inner-loop period + 2 ms. T3 N = 10
    free running: no tick skipped behind real time, zero missed MPC ticks, inner-loop lateness
    p99 below half a period. A case without the numbers, or whose mission did not end normally
    within its time limit, is judged failed (value None).
    """
    period_ms = 1000.0 / inner_rate_hz
    rows = []

    def add(tid: str, r: dict[str, Any], what: str, value: Any, op: str, bound: float) -> None:
        if r.get('status') != 'done' or r.get('outcome') != 'mission_end':
            value = None  # a failed or stopped run proves nothing (its counters stay 0)
        ok = value is not None and not (isinstance(value, float) and math.isnan(value))
        if ok:
            ok = {'<=': value <= bound, '>=': value >= bound, '<': value < bound,
                  '==': value == bound}[op]
        rows.append({'id': tid, 'case': r['label'], 'description': what, 'value': value,
                     'op': op, 'bound': bound, 'pass': bool(ok)})

    for r in results:
        if r.get('kind') != 'graph' or r.get('status') == 'skipped':
            continue
        name = r['name']
        if name == 'paper3-lockstep':
            speed = r.get('speed')
            add('T1', r, f'paper mission ({PAPER_MISSION_S:g} s) wall time in lockstep [s]',
                None if not speed else PAPER_MISSION_S / speed, '<=', TARGET_PAPER_WALL_S)
        if r.get('uavs') == 3:
            add('T2', r, 'odometry-to-setpoint latency p99 at N = 3 [ms]',
                _get(r, 'timing', 'latency_ms', 'p99'), '<=', period_ms + 2.0)
        if r.get('uavs') == 10 and r.get('speed_arg') is not None:
            add('T3a', r, 'N = 10 free running: ticks the sim skipped behind real time',
                _get(r, 'sim', 'skipped_ticks'), '==', 0)
            add('T3b', r, 'N = 10 free running: missed MPC ticks (skipped + late)',
                _get(r, 'timing', 'mpc_missed'), '==', 0)
            add('T3c', r, 'N = 10 free running: inner-loop lateness p99 [ms]',
                _get(r, 'timing', 'lateness_ms', 'p99'), '<', period_ms / 2.0)
    return rows


def add_derived(r: dict[str, Any]) -> dict[str, Any]:
    """
    Add ``cpu_s_per_sim_s`` to a case: mission-window CPU seconds per second of sim time.

    Less sensitive to a loaded machine than the speed (it is what the graph costs, not what it
    got), and the peers' ratio of it is the cost ratio.
    """
    cpu = _get(r, 'cpu', 'mission', 'cpu_s')
    sim_s = r.get('sim_s')
    r['cpu_s_per_sim_s'] = cpu / sim_s if cpu is not None and sim_s else None
    return r


def peer_ratios(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Return graph / prototype ratios of speed and CPU cost for N = 3 and 10 (same run)."""
    by_label = {r['label']: r for r in results if r.get('status') == 'done'}
    out = []
    for proto, peers in (('proto3', 'paper3-lockstep'), ('proto10', 'n10-lockstep')):
        p = by_label.get(proto)
        if p is None:
            continue
        for r in results:
            if r.get('name') != peers or r.get('status') != 'done':
                continue
            speed = (r['speed'] / p['speed'] if r.get('speed') and p.get('speed') else None)
            cost = (r['cpu_s_per_sim_s'] / p['cpu_s_per_sim_s']
                    if r.get('cpu_s_per_sim_s') and p.get('cpu_s_per_sim_s') else None)
            out.append({'graph': r['label'], 'prototype': proto, 'speed_ratio': speed,
                        'cpu_cost_ratio': cost})
    return out


def _fmt(v: Any, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return '-'
    if isinstance(v, float):
        return f'{v:.{digits}f}'
    return str(v)


def markdown_table(results: list[dict[str, Any]]) -> str:
    """Return the README table of the cases (one row per case)."""
    head = ('| case | N | mode | sim s | speed | CPU % (mission) | CPU s / sim s | '
            'latency med / p99 [ms] | lateness med / p99 [ms] | MPC cb p99 [ms] | '
            'missed inner / MPC | load |')
    lines = [head, '|' + '---|' * 12]
    for r in results:
        if r.get('status') == 'skipped':
            lines.append(f"| {r['label']} | {r['uavs']} | skipped ({r.get('reason', '')}) "
                         '| | | | | | | | | |')
            continue
        t = r.get('timing') or {}
        mode = 'lockstep' if r.get('speed_arg') is None else f"free x{r['speed_arg']:g}"
        lat = t.get('latency_ms', {})
        late = t.get('lateness_ms', {})
        missed = (f"{t.get('inner_missed', '-')} / {t.get('mpc_missed', '-')}" if t else '-')
        lines.append(
            f"| {r['label']} | {r['uavs']} | {mode} | {_fmt(r.get('sim_s'))} | "
            f"{_fmt(r.get('speed'), 2)}x | {_fmt(_get(r, 'cpu', 'mission_pct'), 0)} | "
            f"{_fmt(r.get('cpu_s_per_sim_s'), 3)} | "
            f"{_fmt(lat.get('median'))} / {_fmt(lat.get('p99'))} | "
            f"{_fmt(late.get('median'))} / {_fmt(late.get('p99'))} | "
            f"{_fmt(_get(t, 'callback_mpc_ms', 'p99'))} | {missed} | "
            f"{_fmt(r['load_before'][0])}-{_fmt(r['load_after'][0])} |")
    return '\n'.join(lines)


# ---- process tree sampling ---------------------------------------------------------------------

def _read_tree() -> tuple[dict[int, int], dict[int, int]]:
    """Return ``(pid -> ppid, pid -> cpu ticks)`` of every process readable in /proc."""
    parents, cpu = {}, {}
    for path in glob.glob('/proc/[0-9]*/stat'):
        try:
            with open(path, encoding='utf-8', errors='replace') as f:
                pid, ppid, ticks = parse_proc_stat(f.read())
        except (OSError, ValueError, IndexError):
            continue
        parents[pid] = ppid
        cpu[pid] = ticks
    return parents, cpu


def _machine_busy() -> tuple[int, int]:
    """Return ``(busy, total)`` jiffies of all CPUs from /proc/stat."""
    with open('/proc/stat', encoding='utf-8') as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return sum(fields[:8]) - idle, sum(fields[:8])


class TreeSampler:
    """Sample the CPU time of a set of process trees every ``period_s`` (a thread)."""

    def __init__(self, roots: list[int], period_s: float = 0.25) -> None:
        self.roots = list(roots)
        self.period_s = period_s
        self.last: dict[int, int] = {}
        self.kinds: dict[int, str] = {}
        self.marks: dict[str, tuple[float, dict[int, int], tuple[int, int]]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def start(self) -> None:
        """Start sampling."""
        self._thread.start()

    def stop(self) -> None:
        """Stop sampling."""
        self._stop.set()
        self._thread.join(timeout=5.0)

    def sample(self) -> None:
        """Take one sample of the trees (a dead process keeps its last value)."""
        parents, cpu = _read_tree()
        tree = descendants(parents, self.roots)
        with self._lock:
            for pid in tree:
                if pid in cpu:
                    self.last[pid] = cpu[pid]
                    if pid not in self.kinds:
                        try:
                            raw = Path(f'/proc/{pid}/cmdline').read_bytes()
                            self.kinds[pid] = process_kind(raw.replace(b'\0', b' ').decode(
                                'utf-8', 'replace'))
                        except OSError:
                            self.kinds[pid] = 'other'

    def mark(self, name: str) -> None:
        """Remember the current values under ``name`` (first mark of a name wins)."""
        self.sample()
        with self._lock:
            if name not in self.marks:
                self.marks[name] = (time.monotonic(), dict(self.last), _machine_busy())

    def window(self, start: str, end: str) -> dict[str, Any] | None:
        """Return the CPU use between two marks [% of one core], by process kind."""
        if start not in self.marks or end not in self.marks:
            return None
        t0, c0, m0 = self.marks[start]
        t1, c1, m1 = self.marks[end]
        wall = t1 - t0
        if wall <= 0.0:
            return None
        by_kind: dict[str, float] = {}
        for pid, v in c1.items():
            d = (v - c0.get(pid, 0)) / _CLK_TCK
            kind = self.kinds.get(pid, 'other')
            by_kind[kind] = by_kind.get(kind, 0.0) + d
        ours = sum(by_kind.values())
        cpus = os.cpu_count() or 1
        machine = (m1[0] - m0[0]) / max(m1[1] - m0[1], 1) * 100.0 * cpus
        pct = 100.0 * ours / wall
        return {'wall_s': wall, 'cpu_s': ours, 'pct': pct,
                'by_kind_pct': {k: 100.0 * v / wall for k, v in sorted(by_kind.items())},
                'machine_busy_pct': machine, 'others_pct': max(machine - pct, 0.0)}

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()


# ---- running one case -------------------------------------------------------------------------

def _uptime() -> str:
    try:
        return subprocess.run(['uptime'], capture_output=True, text=True,
                              timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


def _env_cmd(cmd: list[str]) -> list[str]:
    """Return ``cmd`` run in a shell with scripts/env.sh sourced."""
    return ['bash', '-c', f'. "{ROOT}/scripts/env.sh" >/dev/null && exec "$@"', 'bash', *cmd]


def _stop_group(proc: subprocess.Popen, first: int = signal.SIGINT, grace_s: float = 15.0
                ) -> None:
    """Stop a child started with start_new_session: ``first``, SIGTERM, SIGKILL to its group."""
    for sig in (first, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            continue


def _timeout_s(case: Case, min_speed: float) -> float:
    """Return the wall-time limit of a case: start-up allowance + mission at ``min_speed``."""
    speed = min_speed if case.speed is None else min(case.speed, min_speed)
    return 60.0 + 3.0 * case.uavs + case.duration_s / max(speed, 1e-3)


def run_graph(case: Case, work: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Run one case of the real graph through scripts/launch_sim.py and measure it."""
    run_dir = work / case.label.replace('[', '_').replace(']', '').replace('=', '-')
    timing_dir = run_dir / 'timing'
    cmd = [str(ROOT / 'scripts' / 'launch_sim.py'), '--scenario', 'paper_sim', '--duration',
           f'{case.duration_s:g}', '--run-dir', str(run_dir), '--quiet', '--startup-timeout',
           f'{args.startup_timeout:g}']
    if case.uavs != 3:
        cmd += ['--uavs', str(case.uavs)]
    if case.speed is not None:
        cmd += ['--speed', f'{case.speed:g}']
    if case.compose != 'none':
        cmd += ['--compose', case.compose]
    env = dict(os.environ, UAV_TACTICS_TIMING_DIR=str(timing_dir), PYTHONUNBUFFERED='1')
    run_dir.mkdir(parents=True, exist_ok=True)
    limit = _timeout_s(case, args.min_speed) + max(args.startup_timeout - 60.0, 0.0)
    out = _measure(_env_cmd(cmd), env, run_dir / 'launcher.out', limit,
                   up=('graph up after',),
                   end=('sim exited 0', 'reached the duration', ': end of the mission'))
    logs = ''.join(Path(p).read_text(encoding='utf-8', errors='replace')
                   for p in sorted(glob.glob(str(run_dir / 'logs' / '*.log'))))
    sim = parse_sim_end(logs)
    launch = {}
    try:
        launch = json.loads((run_dir / 'launch.json').read_text(encoding='utf-8'))
    except (OSError, ValueError):
        pass
    files = []
    for p in sorted(timing_dir.glob('*.json')):
        try:
            files.append(json.loads(p.read_text(encoding='utf-8')))
        except (OSError, ValueError):
            continue
    out.update({'outcome': launch.get('outcome'), 'ok': launch.get('ok'),
                'failures': launch.get('failures'), 'graph_up_s': launch.get('graph_up_s'),
                'sim': sim, 'timing': pool_timing(files, args.warmup_s)})
    if sim is not None:
        out['sim_s'] = sim['sim_s']
        out['mission_wall_s'] = sim['wall_s']
        out['speed'] = sim['sim_s'] / sim['wall_s'] if sim['wall_s'] > 0 else None
    else:  # no end line (a failure or a timeout): the launcher's figure, shutdown included
        out['sim_s'] = launch.get('mission_s')
        out['speed'] = launch.get('speed')
    return out


def run_proto(case: Case, work: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Run the bare prototype (one sim, N timer-driven controllers) in lockstep."""
    run_dir = work / case.label
    run_dir.mkdir(parents=True, exist_ok=True)
    me = str(Path(__file__).resolve())
    result_file = run_dir / 'proto_sim.json'
    ctl = [[sys.executable, me, 'proto-ctl', '--uav', str(i)] for i in range(1, case.uavs + 1)]
    sim = [sys.executable, me, 'proto-sim', '--uavs', str(case.uavs), '--duration',
           f'{case.duration_s:g}', '--out', str(result_file)]
    out = _measure([_env_cmd(c) for c in ctl] + [_env_cmd(sim)], dict(os.environ),
                   run_dir / 'proto.out', _timeout_s(case, args.min_speed),
                   up=('proto-sim: started',), end=('proto-sim: ended',), wait_last=True)
    try:
        data = json.loads(result_file.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        data = {}
    out.update({'outcome': 'mission_end' if data else 'failed', 'ok': bool(data),
                'sim_s': data.get('sim_s'), 'mission_wall_s': data.get('wall_s'),
                'speed': data.get('speed'), 'sim': data or None, 'timing': None})
    return out


def _measure(cmds: list[str] | list[list[str]], env: dict[str, str], out_file: Path,
             timeout_s: float, up: tuple[str, ...], end: tuple[str, ...],
             wait_last: bool = False) -> dict[str, Any]:
    """
    Run one process (or several: the last one decides the end) and measure its CPU use.

    Output lines are timestamped into ``out_file``; a line containing an ``up`` (``end``) text
    marks the start (end) of the mission window. Past ``timeout_s`` the processes get SIGINT
    (then SIGTERM, SIGKILL).
    """
    many = isinstance(cmds[0], list)
    cmd_list: list[list[str]] = cmds if many else [cmds]  # type: ignore[assignment]
    load_before = os.getloadavg()
    uptime_before = _uptime()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    procs = [subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, start_new_session=True, bufsize=1) for c in cmd_list]
    sampler = TreeSampler([p.pid for p in procs])
    sampler.start()
    timed_out = False
    lock = threading.Lock()

    with open(out_file, 'w', encoding='utf-8') as log:
        def pump(proc: subprocess.Popen) -> None:
            for line in proc.stdout:
                now = time.monotonic() - t0
                if any(u in line for u in up):
                    sampler.mark('up')
                if any(e in line for e in end):
                    sampler.mark('end')
                with lock:
                    log.write(f'{now:8.2f} {line}')
        pumps = [threading.Thread(target=pump, args=(p,), daemon=True) for p in procs]
        for t in pumps:
            t.start()
        main_proc = procs[-1]
        try:
            main_proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
            sampler.mark('end')
            _stop_group(main_proc)
        finally:
            sampler.mark('end')
            for p in procs[:-1] if wait_last else []:
                _stop_group(p)
            for p in procs:
                _stop_group(p)
            for t in pumps:
                t.join(timeout=10.0)
            sampler.stop()
    wall = time.monotonic() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_total = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    return {'status': 'timeout' if timed_out else 'done',
            'returncode': main_proc.returncode, 'wall_total_s': wall,
            'cpu': {'total_s': cpu_total, 'total_pct': 100.0 * cpu_total / wall,
                    'mission': sampler.window('up', 'end'),
                    'mission_pct': _get(sampler.window('up', 'end') or {}, 'pct')},
            'load_before': list(load_before), 'load_after': list(os.getloadavg()),
            'uptime_before': uptime_before, 'uptime_after': _uptime()}


# ---- the bare prototype ---------------------------------------------------------------------

def proto_sim(uavs: int, duration_s: float, out: Path) -> int:
    """Lockstep sim of the prototype: odometry and /clock per tick, wait for N setpoints."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from nav_msgs.msg import Odometry
    from geometry_msgs.msg import PointStamped
    from rosgraph_msgs.msg import Clock as ClockMsg
    from uav_tactics_control.ros_common import CLOCK_QOS, ODOM_QOS, SETPOINT_QOS

    rclpy.init()
    node = rclpy.create_node('proto_sim')
    dt_ns = int(round(_NS / INNER_RATE_HZ))
    last_k = int(round(duration_s * INNER_RATE_HZ))
    templates, odom_pubs = [], []
    for i in range(1, uavs + 1):
        msg = Odometry()
        msg.header.frame_id = 'world'
        msg.child_frame_id = f'uav{i}/base_link'
        msg.pose.pose.position.x = float(i)
        msg.pose.pose.position.z = 1.0
        templates.append(bytearray(serialize_message(msg)))
        odom_pubs.append(node.create_publisher(Odometry, f'/uav{i}/odom', ODOM_QOS))
    clock = bytearray(serialize_message(ClockMsg()))
    clock_pub = node.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
    state = {'k': 0, 'count': 0, 'running': False, 'done': False, 'pub_wall': 0,
             't0': 0, 'cpu0': 0.0}
    answered = [False] * uavs

    def publish() -> None:
        stamp = state['k'] * dt_ns
        for tpl, pub in zip(templates, odom_pubs):
            struct.pack_into('<iI', tpl, 4, stamp // _NS, stamp % _NS)
            pub.publish(bytes(tpl))
        struct.pack_into('<iI', clock, 4, stamp // _NS, stamp % _NS)
        clock_pub.publish(bytes(clock))
        state['pub_wall'] = time.monotonic_ns()

    def on_setpoint(i: int, data: bytes) -> None:
        if not state['running'] or answered[i] or len(data) < 12:
            return
        sec, nsec = struct.unpack_from('<iI', data, 4)
        if sec * _NS + nsec != state['k'] * dt_ns:
            return
        answered[i] = True
        state['count'] += 1
        if state['count'] == uavs:
            if state['k'] >= last_k:
                state['done'] = True
                return
            state['k'] += 1
            state['count'] = 0
            for j in range(uavs):
                answered[j] = False
            publish()

    subs = [node.create_subscription(PointStamped, f'/uav{i + 1}/setpoint',
                                     lambda d, i=i: on_setpoint(i, d), SETPOINT_QOS, raw=True)
            for i in range(uavs)]

    def on_wall() -> None:
        now = time.monotonic_ns()
        if not state['running']:
            publish()
            ready = all(node.count_publishers(f'/uav{i}/setpoint') >= 1
                        and node.count_subscribers(f'/uav{i}/odom') >= 1
                        for i in range(1, uavs + 1))
            if ready and node.count_subscribers('/clock') >= uavs:
                state['running'] = True
                state['k'] = 1
                print('proto-sim: started', flush=True)
                state['t0'] = now
                state['cpu0'] = time.process_time()
                publish()
        elif now - state['pub_wall'] > 10_000_000:
            publish()  # a lost /clock or odometry (best effort): send the tick again

    timer = node.create_timer(0.01, on_wall, clock=Clock(clock_type=ClockType.STEADY_TIME))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not state['done']:
            executor.spin_once(timeout_sec=0.1)
    except KeyboardInterrupt:
        return 130
    finally:
        wall = (time.monotonic_ns() - state['t0']) / _NS if state['t0'] else 0.0
        cpu = time.process_time() - state['cpu0']
        node.destroy_timer(timer)
        del subs
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    sim_s = (state['k'] - 1) * dt_ns / _NS
    result = {'uavs': uavs, 'ticks': state['k'], 'sim_s': sim_s, 'wall_s': wall,
              'speed': sim_s / wall if wall > 0 else None, 'sim_cpu_s': cpu}
    out.write_text(json.dumps(result), encoding='utf-8')
    print(f'proto-sim: ended {json.dumps(result)}', flush=True)
    return 0


def proto_ctl(uav: int) -> int:
    """Run a prototype controller: a 50 Hz sim-time timer publishing a setpoint, nothing else."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.parameter import Parameter
    from rclpy.serialization import serialize_message
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Odometry
    from uav_tactics_control.ros_common import ODOM_QOS, SETPOINT_QOS

    rclpy.init()
    node = rclpy.create_node('proto_ctl', namespace=f'/uav{uav}',
                             parameter_overrides=[Parameter('use_sim_time', value=True)])
    msg = PointStamped()
    msg.header.frame_id = 'world'
    tpl = bytearray(serialize_message(msg))
    pub = node.create_publisher(PointStamped, 'setpoint', SETPOINT_QOS)
    dt_ns = int(round(_NS / INNER_RATE_HZ))
    cache: list[bytes] = []

    def on_odom(data: bytes) -> None:
        cache[:] = [data]

    def on_timer() -> None:
        stamp = int(round(node.get_clock().now().nanoseconds / dt_ns)) * dt_ns
        struct.pack_into('<iI', tpl, 4, stamp // _NS, stamp % _NS)
        pub.publish(bytes(tpl))

    node.create_subscription(Odometry, 'odom', on_odom, ODOM_QOS, raw=True)
    node.create_timer(1.0 / INNER_RATE_HZ, on_timer)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ---- main -----------------------------------------------------------------------------------

def _launcher_compose_modes() -> list[str]:
    try:
        text = subprocess.run(_env_cmd([str(ROOT / 'scripts' / 'launch_sim.py'), '--help']),
                              capture_output=True, text=True, timeout=60).stdout
    except (OSError, subprocess.SubprocessError):
        return []
    return compose_modes(text)


def plan_cases(args: argparse.Namespace, modes: list[str]) -> list[Case]:
    """Return the cases to run, in order (each graph case once per compose mode)."""
    names = list(CASES) if not args.cases else [c.strip() for c in args.cases.split(',')]
    out = []
    for name in names:
        if name not in CASES:
            raise SystemExit(f'graph.py: unknown case {name!r} (known: {", ".join(CASES)})')
        kind, uavs, full, quick, speed = CASES[name]
        if name == 'paper3-lockstep' and args.paper_s is not None:
            duration = args.paper_s
        else:
            duration = max(2.0, (quick if args.quick else full) * args.scale)
        for mode in (modes if kind == 'graph' else ['none']):
            out.append(Case(name, kind, uavs, duration, speed, mode))
    return out


def _git_commit() -> str:
    try:
        commit = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', 'HEAD'],
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', '-C', str(ROOT), 'status', '--porcelain',
                                '--untracked-files=no'], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return (commit or 'unknown') + ('-dirty' if dirty else '')


def _summary_line(r: dict[str, Any]) -> str:
    t = r.get('timing') or {}
    return (f"{r['label']:36s} {r.get('status')}/{r.get('outcome')}: sim "
            f"{_fmt(r.get('sim_s'))} s, speed {_fmt(r.get('speed'), 2)}x, CPU mission "
            f"{_fmt(_get(r, 'cpu', 'mission_pct'), 0)} % (total "
            f"{_fmt(_get(r, 'cpu', 'total_pct'), 0)} %), latency p99 "
            f"{_fmt(_get(t, 'latency_ms', 'p99'))} ms, lateness p99 "
            f"{_fmt(_get(t, 'lateness_ms', 'p99'))} ms, missed inner/MPC "
            f"{t.get('inner_missed', '-')}/{t.get('mpc_missed', '-')}; load "
            f"{_fmt(r['load_before'][0])}->{_fmt(r['load_after'][0])}")


def bench(args: argparse.Namespace) -> int:
    """Run the benchmark cases and write the results file."""
    available = _launcher_compose_modes()
    if args.compose == 'auto':
        modes = ['none'] + [m for m in ('all', 'uav') if m in available][:1]
    else:
        modes = [m.strip() for m in args.compose.split(',') if m.strip()]
        for m in modes:
            if m != 'none' and m not in available:
                raise SystemExit(f'graph.py: the launcher has no --compose {m} '
                                 f'(offers: {available or "no --compose option"})')
    cases = plan_cases(args, modes)
    work = Path(tempfile.mkdtemp(prefix='uav_tactics_bench_graph-')) if args.work_dir is None \
        else args.work_dir
    work.mkdir(parents=True, exist_ok=True)
    print(f'graph.py: {len(cases)} cases, compose modes {modes} (launcher offers '
          f'{available or "none"}); work folder {work}', flush=True)
    started = time.monotonic()
    results = []
    created = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')
    uptime0 = _uptime()
    for case in cases:
        base = {'name': case.name, 'label': case.label, 'kind': case.kind, 'uavs': case.uavs,
                'duration_s': case.duration_s, 'speed_arg': case.speed, 'compose': case.compose,
                'started_utc': datetime.datetime.now(datetime.timezone.utc).strftime(
                    '%Y-%m-%dT%H:%M:%SZ')}
        if time.monotonic() - started > args.budget_s:
            results.append({**base, 'status': 'skipped', 'reason': 'budget'})
            print(f'{case.label}: skipped (budget of {args.budget_s:g} s used)', flush=True)
            continue
        runner = run_graph if case.kind == 'graph' else run_proto
        r = add_derived({**base, **runner(case, work, args)})
        results.append(r)
        print(_summary_line(r), flush=True)
    targets = evaluate_targets(results)
    doc = {
        'benchmark': 'node graph speed, CPU, odometry-to-setpoint latency, tick lateness '
                     '(issue 6)',
        'created': created, 'git_commit': _git_commit(),
        'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                    'platform': platform.platform()},
        'uptime_start': uptime0, 'uptime_end': _uptime(),
        'options': {'quick': args.quick, 'scale': args.scale, 'compose_modes': modes,
                    'launcher_compose_modes': available, 'warmup_s': args.warmup_s,
                    'budget_s': args.budget_s, 'min_speed': args.min_speed,
                    'startup_timeout_s': args.startup_timeout,
                    'cases': [c.label for c in cases]},
        'definitions': {
            'speed': "sim s / wall s from the sim's end-of-mission line (mission start to end)",
            'cpu_pct': 'percent of one core (2 cores: at most 200); mission: /proc samples of '
                       'the process tree from graph up to the end; total: getrusage of every '
                       'descendant over the whole run (start-up and shutdown included)',
            'latency': 'DDS reception of an own odometry sample to the publish of the first '
                       'setpoint computed from it (uav_tactics_control/timing.py)',
            'lateness': 'free running: timer callback start after the reception of the /clock '
                        'that made the tick due; lockstep: tick callback start after the '
                        'reception of its odometry',
            'mpc_missed': 'MPC periods without a solve plus solves after the first inner tick '
                          'of their period',
            'cpu_s_per_sim_s': 'mission-window CPU seconds (all processes of the case) per sim '
                               'second'},
        'wall_s': time.monotonic() - started,
        'cases': results, 'peer_ratios': peer_ratios(results), 'targets': targets,
        'all_targets_pass': bool(targets) and all(t['pass'] for t in targets),
        'table_md': markdown_table(results),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.tmp')
    tmp.write_text(json.dumps(_nan_to_none(doc), indent=1, allow_nan=False) + '\n',
                   encoding='utf-8')
    os.replace(tmp, out)
    print(doc['table_md'])
    for t in targets:
        print(f"{t['id']} {t['case']}: {t['description']}: {_fmt(t['value'], 2)} {t['op']} "
              f"{t['bound']:g}: {'pass' if t['pass'] else 'FAIL'}")
    for pr in doc['peer_ratios']:
        print(f"{pr['graph']} / {pr['prototype']}: speed x{_fmt(pr['speed_ratio'], 3)}, CPU per "
              f"sim s x{_fmt(pr['cpu_cost_ratio'], 2)}")
    print(f'wrote {out} ({doc["wall_s"]:.0f} s)')
    if args.work_dir is None and not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def recompute(path: Path) -> int:
    """Recompute the derived numbers, targets and table of a results file (nothing is run)."""
    doc = json.loads(path.read_text(encoding='utf-8'))
    results = [add_derived(r) if r.get('status') != 'skipped' else r for r in doc['cases']]
    doc['peer_ratios'] = peer_ratios(results)
    doc['targets'] = evaluate_targets(results)
    doc['all_targets_pass'] = bool(doc['targets']) and all(t['pass'] for t in doc['targets'])
    doc['table_md'] = markdown_table(results)
    doc.setdefault('definitions', {})['cpu_s_per_sim_s'] = (
        'mission-window CPU seconds (all processes of the case) per sim second')
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(_nan_to_none(doc), indent=1, allow_nan=False) + '\n',
                   encoding='utf-8')
    os.replace(tmp, path)
    print(doc['table_md'])
    return 0


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nan_to_none(v) for v in value]
    return value


def main(argv: list[str] | None = None) -> int:
    """Parse the command line and run the benchmark or one prototype process."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ['proto-sim']:
        p = argparse.ArgumentParser(prog='graph.py proto-sim')
        p.add_argument('--uavs', type=int, required=True)
        p.add_argument('--duration', type=float, required=True)
        p.add_argument('--out', type=Path, required=True)
        a = p.parse_args(argv[1:])
        return proto_sim(a.uavs, a.duration, a.out)
    if argv[:1] == ['proto-ctl']:
        p = argparse.ArgumentParser(prog='graph.py proto-ctl')
        p.add_argument('--uav', type=int, required=True)
        return proto_ctl(p.parse_args(argv[1:]).uav)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    p.add_argument('--cases', default='', help=f'comma-separated subset of {", ".join(CASES)}')
    p.add_argument('--compose', default='auto',
                   help="compose modes of the graph cases, e.g. 'none,all' (auto: none, and "
                        'all when the launcher offers it)')
    p.add_argument('--quick', action='store_true', help='short missions (about 4 min in all)')
    p.add_argument('--scale', type=float, default=1.0,
                   help='scale the mission durations (the paper mission too unless --paper-s)')
    p.add_argument('--paper-s', type=float, default=None,
                   help=f'mission duration of paper3-lockstep [s] (default {PAPER_MISSION_S:g}, '
                        'with --quick 60)')
    p.add_argument('--warmup-s', type=float, default=1.0,
                   help='leave the first WARMUP_S of sim time out of the timing statistics')
    p.add_argument('--budget-s', type=float, default=1500.0,
                   help='skip the remaining cases once this much wall time is used [s]')
    p.add_argument('--min-speed', type=float, default=0.2,
                   help='a case is stopped when slower than this (wall-time limit) [x]')
    p.add_argument('--startup-timeout', type=float, default=120.0,
                   help="the launcher's --startup-timeout (a loaded machine starts 41 "
                        'processes slowly) [s]')
    p.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'graph.json'))
    p.add_argument('--work-dir', type=Path, default=None,
                   help='keep the run folders here (default: a temporary folder, removed)')
    p.add_argument('--keep', action='store_true', help='keep the temporary run folders')
    p.add_argument('--recompute', type=Path, default=None, metavar='FILE',
                   help='run nothing: recompute the derived numbers, targets and table of a '
                        'results file in place')
    args = p.parse_args(argv)
    if args.recompute is not None:
        return recompute(args.recompute)
    return bench(args)


if __name__ == '__main__':
    sys.exit(main())
