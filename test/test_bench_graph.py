"""Pure parts of bench/graph.py: log parsing, /proc parsing, pooling and the targets."""

import argparse
import importlib.util
import math
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location('bench_graph', ROOT / 'bench' / 'graph.py')
graph = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(graph)


def test_parse_sim_end_lockstep_and_free_running() -> None:
    lock = ('[INFO] [1.2] [sim]: sim: mission ended at t = 240.000 s after 75.650 s of wall time '
            '(3.17x real time), sim CPU 9.524 s (0.794 ms per tick), 34 re-publications')
    assert graph.parse_sim_end('noise\n' + lock + '\n') == {
        'sim_s': 240.0, 'wall_s': 75.65, 'sim_cpu_s': 9.524, 'republications': 34}
    free = ('sim: mission ended at t = 30.000 s after 30.010 s of wall time (1.00x real time), '
            'sim CPU 1.5 s (0.1 ms per tick), 0 re-publications, 7 ticks skipped behind real '
            'time')
    assert graph.parse_sim_end(free)['skipped_ticks'] == 7
    assert graph.parse_sim_end('sim: every expected node matched') is None


def test_compose_modes_from_help() -> None:
    text = 'usage: launch_sim.py [--compose {none,uav,all}] ...\n  --compose {none,uav,all}\n'
    assert graph.compose_modes(text) == ['none', 'uav', 'all']
    assert graph.compose_modes('usage: launch_sim.py [--speed SPEED]') == []


def test_proc_stat_and_process_tree() -> None:
    line = '4242 (python3 (x)) S 17 4242 4242 0 -1 4194304 10 0 0 0 123 45 0 0 20 0 1 0 5 0 0'
    assert graph.parse_proc_stat(line) == (4242, 17, 168)
    parents = {1: 0, 10: 1, 11: 10, 12: 11, 20: 1, 21: 20}
    assert graph.descendants(parents, [10]) == {10, 11, 12}
    assert graph.descendants(parents, [10, 20]) == {10, 11, 12, 20, 21}
    assert graph.process_kind('/x/install/lib/qball_driver/sim --ros-args') == 'sim'
    assert graph.process_kind('python3 scripts/uav_tactics_tools/compose_host.py --node sim '
                              '--node mpc_controller') == 'composed'
    assert graph.process_kind('bash -c sleep') == 'other'


def _file(ticks: list[int], latency: list[int | None], mpc: list[int], **counters: int) -> dict:
    n = len(ticks)
    return {'inner_rate_hz': 50.0, 'rows': {
        'tick': ticks, 'latency_us': latency, 'latency_cb_us': latency,
        'lateness_us': [1000] * n, 'callback_us': [500 if m == 0 else 5000 for m in mpc],
        'mpc': mpc}, **counters}


def test_pool_timing_drops_the_warm_up_and_sums_counters() -> None:
    a = _file([0, 10, 50, 51], [90000, 90000, 2000, None], [1, 0, 0, 1], mpc_missed=1,
              inner_missed=2)
    b = _file([50, 52], [4000, 6000], [0, 0], mpc_missed=0, inner_missed=3)
    pooled = graph.pool_timing([a, b], warmup_s=1.0)  # 50 ticks at 50 Hz
    assert pooled['controllers'] == 2
    assert pooled['latency_ms']['count'] == 3
    assert pooled['latency_ms']['median'] == pytest.approx(4.0)
    assert pooled['latency_ms']['max'] == pytest.approx(6.0)
    assert pooled['callback_mpc_ms']['count'] == 1
    assert pooled['mpc_missed'] == 1 and pooled['inner_missed'] == 5
    assert pooled['latency_p99_worst_controller_ms'] == pytest.approx(5.98)
    assert graph.pool_timing([], 1.0) is None


def _case(name: str, uavs: int, speed_arg: float | None, **fields: object) -> dict:
    return {'name': name, 'label': name, 'kind': 'graph', 'uavs': uavs,
            'speed_arg': speed_arg, 'status': 'done', 'outcome': 'mission_end',
            'load_before': [1.0], 'load_after': [2.0],
            **fields}


def test_targets_pass_and_fail() -> None:
    good = [
        _case('paper3-lockstep', 3, None, speed=4.5,
              timing={'latency_ms': {'p99': 3.0}}),
        _case('n10-free', 10, 1.0, sim={'skipped_ticks': 0},
              timing={'mpc_missed': 0, 'lateness_ms': {'p99': 4.0}}),
    ]
    rows = graph.evaluate_targets(good)
    assert [r['id'] for r in rows] == ['T1', 'T2', 'T3a', 'T3b', 'T3c']
    assert all(r['pass'] for r in rows)
    assert rows[0]['value'] == pytest.approx(240.0 / 4.5)
    bad = [
        _case('paper3-lockstep', 3, None, speed=3.0, timing={'latency_ms': {'p99': 22.5}}),
        _case('n10-free', 10, 1.0, sim={'skipped_ticks': 3},
              timing={'mpc_missed': 2, 'lateness_ms': {'p99': 10.0}}),
        _case('paper3-free', 3, 1.0, timing=None),
    ]
    rows = graph.evaluate_targets(bad)
    assert [r['pass'] for r in rows] == [False] * 6
    assert rows[-1]['value'] is None  # no timing: judged failed, not skipped
    assert graph.evaluate_targets([{**bad[0], 'status': 'skipped'}]) == []
    not_up = _case('n10-free', 10, 1.0, outcome='startup_timeout', sim={'skipped_ticks': 0},
                   timing={'mpc_missed': 0, 'lateness_ms': {'p99': 1.0}})
    assert [r['pass'] for r in graph.evaluate_targets([not_up])] == [False] * 3


def test_markdown_table_and_nan_free_json() -> None:
    r = _case('n10-free', 10, 1.0, sim_s=30.0, speed=1.0, cpu={'mission_pct': 150.0},
              timing={'latency_ms': {'median': 1.0, 'p99': math.nan}, 'lateness_ms': {},
                      'inner_missed': 0, 'mpc_missed': 0})
    table = graph.markdown_table([r, {'label': 'n20-free', 'uavs': 20, 'status': 'skipped',
                                      'reason': 'budget'}])
    lines = table.splitlines()
    assert len(lines) == 4
    assert '| n10-free | 10 | free x1 | 30.0 | 1.00x | 150 | - | 1.0 / - |' in lines[2]
    assert 'skipped (budget)' in lines[3]
    assert graph._nan_to_none({'a': [math.nan, 1.0], 'b': math.inf}) == {'a': [None, 1.0],
                                                                         'b': None}


def test_cpu_cost_and_peer_ratios() -> None:
    proto = graph.add_derived({'name': 'proto3', 'label': 'proto3', 'status': 'done',
                               'speed': 8.0, 'sim_s': 60.0, 'cpu': {'mission': {'cpu_s': 6.0}}})
    assert proto['cpu_s_per_sim_s'] == pytest.approx(0.1)
    real = graph.add_derived({'name': 'paper3-lockstep', 'label': 'paper3-lockstep',
                              'status': 'done', 'speed': 2.0, 'sim_s': 240.0,
                              'cpu': {'mission': {'cpu_s': 96.0}}})
    failed = graph.add_derived({'name': 'paper3-lockstep', 'label': 'x', 'status': 'timeout',
                                'sim_s': None, 'cpu': {'mission': None}})
    assert failed['cpu_s_per_sim_s'] is None
    ratios = graph.peer_ratios([proto, real, failed])
    assert ratios == [{'graph': 'paper3-lockstep', 'prototype': 'proto3', 'speed_ratio': 0.25,
                       'cpu_cost_ratio': pytest.approx(4.0)}]


def test_plan_cases_durations_and_compose_modes() -> None:
    args = argparse.Namespace(cases='proto3,paper3-lockstep,n20-free', quick=False, scale=0.5,
                              paper_s=None)
    cases = graph.plan_cases(args, ['none', 'all'])
    assert [c.label for c in cases] == ['proto3', 'paper3-lockstep',
                                        'paper3-lockstep[compose=all]', 'n20-free',
                                        'n20-free[compose=all]']
    assert cases[0].duration_s == 30.0 and cases[1].duration_s == 120.0
    args.paper_s = 240.0
    assert graph.plan_cases(args, ['none'])[1].duration_s == 240.0
    args.cases = 'nope'
    with pytest.raises(SystemExit, match="unknown case 'nope'"):
        graph.plan_cases(args, ['none'])
