"""
Missions through the real node graph: launcher, recorder and report, end to end.

CI tier: one full paper_sim run (what ./scripts/demo does), the respawn test (UAV1's controller
killed during the encirclement, respawned, criteria passing outside the window from the kill to
30 s after the respawn) and a short paper_lab --hil run through the real qball_driver. The full
tier (./scripts/test --full) runs every scenario in full, paper_lab --hil included.
"""

import json
from pathlib import Path
import sys
from typing import Any

import pytest
from tools_support import ROOT, run_in_session as _run, SCRIPTS
import yaml

from uav_tactics_control.scenario import Criterion  # noqa: I100 (sys.path via conftest.py)
from uav_tactics_tools.criteria import evaluate_one
from uav_tactics_tools.rundata import load_run

pytestmark = pytest.mark.ros
RULEBASE = ROOT / 'config' / 'rulebase.yaml'
needs_rulebase = pytest.mark.skipif(not RULEBASE.exists(),
                                    reason='config/rulebase.yaml (the committed rule base) '
                                    'is not in the checkout yet')


def mission(tmp: Path, scenario: str, *extra: str, lab: bool = False,
            timeout_s: float = 900.0) -> dict[str, Any]:
    """Launch a scenario with --record, and return the launch summary and the bag path."""
    run = tmp / 'run'
    script = 'launch_lab.py' if lab else 'launch_sim.py'
    res = _run([sys.executable, str(SCRIPTS / script), '--scenario', scenario, '--run-dir',
                str(run), '--record', str(run / 'bag'), '--quiet', *extra], timeout_s)
    summary = json.loads((run / 'launch.json').read_text()) if (run / 'launch.json').exists() \
        else {}
    return {'rc': res.returncode, 'out': res.stdout, 'summary': summary, 'run': run,
            'bag': run / 'bag'}


def report(bag: Path, *extra: str) -> tuple[int, dict[str, Any], str]:
    res = _run([sys.executable, str(SCRIPTS / 'report.py'), str(bag), *extra], 600.0)
    doc = json.loads((bag.parent / 'criteria.json').read_text())
    return res.returncode, doc, res.stdout


def failed(doc: dict[str, Any]) -> list[str]:
    return [f'{c["id"]}={c["value"]} ({c["op"]} {c["bound"]})' for c in doc['criteria']
            if not c['pass']]


@needs_rulebase
def test_paper_sim_passes_every_criterion_through_the_real_graph(tmp_path: Path) -> None:
    m = mission(tmp_path, 'paper_sim')
    assert m['rc'] == 0, m['out'][-4000:]
    assert m['summary']['outcome'] == 'mission_end'
    rc, doc, out = report(m['bag'])
    assert rc == 0 and doc['all_pass'], failed(doc)
    assert doc['run']['switch_times_s']['uav1'] is not None


@needs_rulebase
def test_a_killed_controller_is_respawned_and_the_run_passes_outside_the_window(
        tmp_path: Path) -> None:
    data = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'paper_sim.yaml').read_text())
    data['respawn'] = ['mpc_controller']
    data['faults'] = [{'kind': 'kill_node', 'start_s': 120.0, 'uav_ids': [1],
                       'values': {'node': 'mpc_controller'}}]
    scen = tmp_path / 'paper_sim_respawn.yaml'
    scen.write_text(yaml.safe_dump(data, sort_keys=False))
    m = mission(tmp_path, str(scen))
    assert m['rc'] == 0, m['out'][-4000:]
    events = m['summary']['events']
    kill = [e for e in events if e['event'] == 'kill']
    resp = [e for e in events if e['event'] == 'respawn']
    assert [e['node'] for e in kill] == ['uav1/mpc_controller'] and len(resp) == 1
    assert m['summary']['restarts'] == {'uav1/mpc_controller': 1}
    start, end = kill[0]['t_s'], resp[0]['t_s'] + 30.0
    rc, doc, out = report(m['bag'], '--exclude', str(start), str(end))
    assert rc == 0 and doc['all_pass'], failed(doc)
    # it resumed: UAV1's controller published states again after the window
    run = load_run(m['bag'])
    assert (run.states[1]['t'] > end).sum() > 10


@needs_rulebase
def test_paper_lab_hil_short_run_through_the_real_qball_driver(tmp_path: Path) -> None:
    m = mission(tmp_path, 'paper_lab', '--hil', '--duration', '25', lab=True, timeout_s=300)
    assert m['rc'] == 0, m['out'][-4000:]
    assert 'published /mission/start' in m['out']
    run = load_run(m['bag'])
    for u in (1, 2, 3):
        assert len(run.odom[u]['t']) > 250, f'UAV{u}: too little odometry from its driver'
        assert len(run.setpoints[u]['t']) > 250
    assert run.topic_counts.get('/mission/start', 0) == 1
    box = evaluate_one(Criterion('BOX', 'every setpoint in the box'), run)[0]
    assert box.passed, box
    sep = evaluate_one(Criterion('L3', 'arena and separation', (('min_separation_m', 0.6),)),
                       run)
    assert all(r.passed for r in sep), sep


FULL = ['paper_sim', 'paper_lab', 'ring', 'high_threat', 'moving_target', 'swarm10']


@pytest.mark.full
@needs_rulebase
@pytest.mark.parametrize('name', FULL)
def test_every_scenario_passes_its_criteria_in_full(tmp_path: Path, name: str) -> None:
    m = mission(tmp_path, name, timeout_s=1800.0)
    assert m['rc'] == 0, m['out'][-4000:]
    rc, doc, _ = report(m['bag'])
    assert rc == 0 and doc['all_pass'], failed(doc)


@pytest.mark.full
@needs_rulebase
def test_paper_lab_hil_passes_its_criteria_in_full(tmp_path: Path) -> None:
    # Composed, as the README advises on a small ground station: with a process per node the
    # HIL graph takes 1.9 of this machine's 2 cores: L2's angular speed (bound 0.01 rad/s)
    # failed in 3 of 5 attempts (0.0119-0.0128 rad/s, descheduled controllers) and a 4th
    # ended with a driver that needed SIGKILL at shutdown. The default
    # deployment (a process per node) is exercised on HIL by the short run above and by the
    # kill scenario of the HIL fault tier.
    m = mission(tmp_path, 'paper_lab', '--hil', '--compose', 'all', lab=True, timeout_s=900.0)
    assert m['rc'] == 0, m['out'][-4000:]
    rc, doc, _ = report(m['bag'])
    assert rc == 0 and doc['all_pass'], failed(doc)
