"""
The soak test of issue 7 item 5 (scripts/soak.py, uav_tactics_tools.soak).

The soak itself (30 min of paper_lab sim time with a random transient fault every 20-40 s) is
marked ``slow``: it runs only with UAV_TACTICS_SLOW=1 (see the README). The schedule generator,
the scenario it builds and the memory and window arithmetic are pure and run in CI.
"""

import json
import math
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
from tools_support import ROOT, SCRIPTS

from uav_tactics_control.scenario import FAULT_KINDS, scenario_from_dict  # noqa: I100
from uav_tactics_tools import soak
import yaml

PAPER_LAB = ROOT / 'config' / 'scenarios' / 'paper_lab.yaml'


def _schedule(seed: int = 1, duration_s: float = 1800.0) -> list[dict]:
    return soak.make_schedule(seed, duration_s, (1, 2, 3))


def test_schedule_is_seeded() -> None:
    assert _schedule(7) == _schedule(7)
    assert _schedule(7) != _schedule(8)


@pytest.mark.parametrize('seed', [1, 2, 3, 4, 5])
def test_schedule_spacing_and_kinds(seed: int) -> None:
    faults = _schedule(seed)
    starts = np.array([f['start_s'] for f in faults])
    assert soak.MIN_GAP_S - 0.6 <= starts[0] <= soak.MAX_GAP_S + 0.6
    gaps = np.diff(starts)
    # starts are rounded to 0.1 s (a solver failure to its MPC tick, 0.5 s)
    assert np.all(gaps >= soak.MIN_GAP_S - 0.6) and np.all(gaps <= soak.MAX_GAP_S + 0.6), gaps
    assert starts[-1] <= 1800.0 - soak.END_MARGIN_S
    # 1770 s of faults every 20-40 s: about 59
    assert 44 <= len(faults) <= 89
    for f, nxt in zip(faults, faults[1:] + [None]):
        assert f['kind'] in FAULT_KINDS
        assert soak.label(f) in soak.KINDS
        assert soak.KINDS[soak.label(f)][0] == f['kind']
        end = soak.fault_end_s(f)
        assert nxt is None or end < nxt['start_s']
        if f['kind'] == 'mocap_dropout':
            assert soak.DROPOUT_S[0] <= f['duration_s'] <= soak.DROPOUT_S[1]
            assert len(f['uav_ids']) in (0, 1)
        elif f['kind'] == 'packet_loss':
            assert f['start_s'] >= soak.PACKET_FIRST_S
            assert soak.PACKET_WINDOW_S[0] <= f['duration_s'] <= soak.PACKET_WINDOW_S[1]
            assert f['values']['loss_probability'] == 0.3 and f['values']['delay_s'] == 0.2
        elif f['kind'] == 'solver_failure':
            assert f['values']['ticks'] in soak.SOLVER_TICKS
            assert f['start_s'] % 0.5 == 0.0
        else:
            assert f['kind'] == 'kill_node' and f['values']['node'] in soak.KILL_NODES
            assert len(f['uav_ids']) == 1 and f['duration_s'] == 0.0


@pytest.mark.parametrize('seed', range(1, 21))
def test_schedule_respects_the_node_hooks(seed: int) -> None:
    faults = _schedule(seed)
    per: dict[tuple[str, int], int] = {}
    for f in faults:
        for u in f['uav_ids']:
            per[(soak.label(f), u)] = per.get((soak.label(f), u), 0) + 1
    for (kind, _u), n in per.items():
        assert n <= soak.LIMITS.get(kind, 10**9)
    killed = {u for (k, u) in per if k == 'kill_mpc_controller'}
    forced = {u for (k, u) in per if k == 'solver_failure'}
    assert not killed & forced
    assert all(n < 5 for (k, _u), n in per.items() if k.startswith('kill_'))  # MAX_RESTARTS
    assert {soak.label(f) for f in faults} >= {'mocap_dropout_one', 'mocap_dropout_all'}


def test_soak_scenario_loads_and_covers_the_run() -> None:
    base = yaml.safe_load(PAPER_LAB.read_text(encoding='utf-8'))
    faults = _schedule(3)
    doc = soak.soak_scenario(base, 1800.0, faults)
    sc = scenario_from_dict(doc, 'soak')
    assert sc.duration_s == 1800.0
    assert len(sc.faults) == len(faults)
    assert [f.start_s for f in sc.faults] == [f['start_s'] for f in faults]
    assert set(sc.respawn) == {'mpc_controller', 'tactic_decision'}
    assert sum(leg.duration_s for leg in sc.path_legs) >= 1800.0
    assert [c.criterion_id for c in sc.criteria] == [
        c['id'] for c in base['criteria']]
    assert base['duration_s'] == 180.0  # the base document is not modified


def test_memory_growth_from_one_minute_and_respawns() -> None:
    samples = []
    for k in range(0, 400, 5):
        t = float(k)
        rss = {'sim': {'pid': 10, 'kb': 1000 + (100 if t >= 60 else 0) + (t >= 300) * 50}}
        if t < 100:
            rss['uav1/mpc_controller'] = {'pid': 11, 'kb': 2000}
        elif t >= 105:
            rss['uav1/mpc_controller'] = {'pid': 12, 'kb': 2200 if t < 165 else 2300}
        samples.append({'wall_s': t, 'mission_s': t, 'rss_kb': rss})
    g = soak.memory_growth(samples, from_s=60.0, min_life_s=120.0)
    assert g['sim']['base_kb'] == 1100 and g['sim']['end_kb'] == 1150
    assert math.isclose(g['sim']['growth'], 50 / 1100)
    m = g['uav1/mpc_controller']
    assert m['pids'] == [11, 12]
    assert m['pid'] == 12 and m['base_kb'] == 2300 and m['growth'] == 0.0  # baseline 165 s
    assert m['judged']


def test_fault_windows_do_not_overlap_and_use_respawns() -> None:
    faults = [{'kind': 'mocap_dropout', 'start_s': 30.0, 'duration_s': 2.0, 'uav_ids': [1],
               'values': {}},
              {'kind': 'kill_node', 'start_s': 52.0, 'duration_s': 0.0, 'uav_ids': [2],
               'values': {'node': 'tactic_decision'}},
              {'kind': 'solver_failure', 'start_s': 80.0, 'duration_s': 0.0, 'uav_ids': [3],
               'values': {'ticks': 10}}]
    events = [{'t_s': 52.0, 'event': 'kill', 'node': 'uav2/tactic_decision'},
              {'t_s': 52.5, 'event': 'respawn', 'node': 'uav2/tactic_decision'}]
    w = soak.fault_windows(faults, events, 120.0)
    assert w[0] == (25.0, 32.0, 47.0)
    assert w[1][0] == 47.0 and w[1][1] == 52.5 and w[1][2] == 67.5
    assert w[2][1] == 85.0 and w[2][2] == 100.0


def test_solver_failure_tick_skips_the_ticks_lost_in_earlier_dropouts() -> None:
    # The first soak: UAV3's failure at 349 s came 18 MPC ticks (9 s) late after these dropouts.
    drops = [(65.2, 2.6, []), (124.2, 2.5, []), (150.3, 0.8, []), (178.3, 2.4, [2]),
             (203.9, 3.0, [])]
    faults = [{'kind': 'mocap_dropout', 'start_s': t, 'duration_s': d, 'uav_ids': u,
               'values': {}} for t, d, u in drops]
    fault = {'kind': 'solver_failure', 'start_s': 349.0, 'duration_s': 0.0, 'uav_ids': [3],
             'values': {'ticks': 10}}
    faults.append(fault)
    assert soak.solver_failure_tick(faults, fault) == 698 - 18
    assert soak.solver_failure_tick([fault], fault) == 698


@pytest.mark.slow
@pytest.mark.timeout(7200)
def test_soak_30_min_paper_lab(tmp_path: Path) -> None:
    out = tmp_path / 'soak'
    env = dict(os.environ)
    proc = subprocess.run([sys.executable, str(SCRIPTS / 'soak.py'), '--out', str(out)],
                          env=env, capture_output=True, text=True, timeout=7000)
    print(proc.stdout[-20000:])
    doc = json.loads((out / 'soak.json').read_text(encoding='utf-8'))
    failed = [c for c in doc['checks'] if not c['passed']]
    assert proc.returncode == 0 and doc['passed'], failed
    assert doc['duration_s'] == 1800.0
    assert len(doc['faults']) >= 44 and all(f['recovered'] for f in doc['faults'])
    assert all(m['growth'] <= 0.10 for m in doc['memory'].values() if m['judged'])
