"""
The fault-injection campaign (issue 7 item 1): fault scenarios through the real node graph.

CI tier: a short window (SHORT_S of scripts/fault_campaign.py, 30-60 s of sim time) of every
sim-tier fault scenario, one after the other, each judged from its bag by
uav_tactics_tools.faults.analyse (valid setpoints, 0.6 m separation, failsafe timing from
ControllerState, the fault's own expected outcome, criteria outside the fault window). The full
tier (./scripts/test --full) runs every scenario in full: the sim-tier ones on the sim, the HIL
tier (fault_campaign.HIL_TIER: the Gumstix link drop and the fault_hil_* scenarios, faults in the
lab geometry: mocap dropouts as fake_motive untrack/track, a controller kill) on the HIL
emulators in real time (launch_lab.py --hil).
Pure tests of the judgement and the run glue come first (no DDS).
"""

import json
import math
from pathlib import Path
import sys

import numpy as np
import pytest
from tools_support import ROOT, run_in_session, SCRIPTS

from uav_tactics_control.scenario import load_scenario  # noqa: I100 (sys.path via conftest.py)
from uav_tactics_tools import faults
from uav_tactics_tools.launcher import LaunchOptions
from uav_tactics_tools.rundata import RunData
import yaml

SCENARIOS = ROOT / 'config' / 'scenarios'
sys.path.insert(0, str(SCRIPTS))
import fault_campaign  # noqa: E402,I100 (scripts/ on the path)

SIM_TIER = [n for n in faults.scenario_names(ROOT) if not faults.is_hil(SCENARIOS / f'{n}.yaml')]


# ---- pure: the scenario files and the judgement ------------------------------------------------

def test_every_fault_of_issue_7_has_a_scenario() -> None:
    kinds = {}
    for name in faults.scenario_names(ROOT):
        sc = load_scenario(SCENARIOS / f'{name}.yaml')
        for f in sc.faults:
            kinds.setdefault(f.kind, []).append((name, f))
        assert any(c.criterion_id == 'BOX' for c in sc.criteria), name
        assert any(c.criterion_id == 'SEP' for c in sc.criteria), name
        assert name in fault_campaign.SHORT_S or faults.is_hil(SCENARIOS / f'{name}.yaml'), name
        assert 30.0 <= fault_campaign.SHORT_S.get(name, 30.0) <= 60.0
    hil = [n for n in faults.scenario_names(ROOT) if faults.is_hil(SCENARIOS / f'{n}.yaml')]
    assert sorted(fault_campaign.HIL_TIER) == hil
    for name in hil:  # the lab arena: the lab drivers clamp every setpoint to it
        sc = load_scenario(SCENARIOS / f'{name}.yaml')
        assert sc.arena.x_m == (-2.5, 2.5) and sc.arena.y_m == (-1.5, 1.5), name
        # composed on the HIL emulators (2 cores), but a kill needs its node's own process
        kills = any(f.kind == 'kill_node' for f in sc.faults)
        expected = 'none' if kills else 'all'
        assert fault_campaign.hil_compose(SCENARIOS / f'{name}.yaml') == expected, name
    assert fault_campaign.hil_compose(SCENARIOS / 'fault_hil_kill_controller.yaml') == 'none'
    durations = sorted({f.duration_s for _, f in kinds['mocap_dropout'] if len(f.uav_ids) == 1})
    assert durations == [0.5, 3.0]
    assert any(not f.uav_ids and f.duration_s == 2.0 for _, f in kinds['mocap_dropout'])
    loss = kinds['packet_loss'][0][1]
    assert loss.value('loss_probability') == 0.3 and loss.value('delay_s') == 0.2
    nodes = {f.value('node') for _, f in kinds['kill_node']}
    assert nodes == {'tactic_decision', 'mpc_controller'}
    assert kinds['solver_failure']
    fleeing = load_scenario(SCENARIOS / 'fault_fleeing_target.yaml')
    assert math.hypot(*fleeing.targets[0].velocity_mps) == 1.0 > fleeing.max_speed_mps


def test_encirclement_faults_start_near_the_target() -> None:
    for name in faults.scenario_names(ROOT):
        sc = load_scenario(SCENARIOS / f'{name}.yaml')
        if any(c.criterion_id == 'S7' and c.param('encirclers') for c in sc.criteria):
            d = math.dist(sc.uav(1).initial_m, sc.targets[0].position_m)
            assert d <= sc.decision.switch_distance_m, (name, d)


def _run_with_dropout(t_failsafe: float, t_leave: float) -> RunData:
    sc = load_scenario(SCENARIOS / 'fault_mocap_formation_0p5s.yaml')
    t = np.round(np.arange(0.0, 30.0 + 1e-9, 0.02), 6)
    odom, states = {}, {}
    for u in sc.uav_ids:
        keep = np.ones(len(t), bool) if u != 2 else ~((t >= 15.0 - 1e-9) & (t < 15.5 - 1e-9))
        tt = t[keep]
        y = 2.0 - 1.7 * (u - 1)
        odom[u] = {'t': tt, 'x': 0.2 * tt, 'y': np.full(len(tt), y), 'z': np.ones(len(tt)),
                   'vx': np.full(len(tt), 0.2), 'vy': np.zeros(len(tt))}
        ts = np.arange(0.0, 30.0 + 1e-9, 0.5)
        mode = np.ones(len(ts))
        reason = np.zeros(len(ts))
        if u == 2:
            ts = np.sort(np.concatenate([ts, [t_failsafe, t_leave]]))
            mode = np.where((ts >= t_failsafe) & (ts < t_leave), 4.0, 1.0)
            reason = np.where(mode == 4.0, 1.0, 0.0)
        states[u] = {'t': ts, 'mode': mode, 'reason': reason}
    return RunData(scenario=sc, mission_start_s=0.0, odom=odom, targets={}, setpoints={},
                   tactics={}, states=states, topic_counts={}, custom_data={})


def test_failsafe_timing_is_judged_against_the_odometry_timeout() -> None:
    good = _run_with_dropout(15.10, 15.50)
    checks, ttf, ttr = faults._timeout_checks(good, [2], 15.0, 15.5, 0.1, 0.02)
    assert all(c.passed for c in checks), checks
    assert ttf == pytest.approx(0.10) and ttr == pytest.approx(0.0)
    late = _run_with_dropout(15.14, 15.50)  # two ticks after the timeout at 15.08 s
    checks, _, _ = faults._timeout_checks(late, [2], 15.0, 15.5, 0.1, 0.02)
    assert not next(c for c in checks if c.name == 'uav2.failsafe_engages').passed
    sticky = _run_with_dropout(15.10, 16.50)  # stays in failsafe 1 s after odometry returns
    checks, _, _ = faults._timeout_checks(sticky, [2], 15.0, 15.5, 0.1, 0.02)
    assert not next(c for c in checks if c.name == 'uav2.failsafe_ends').passed


def test_on_hil_the_failsafe_end_is_judged_from_the_odometry_arrival() -> None:
    # Real time: the returning pose (stamped at its exposure, 15.50 s) arrives 12 ms later and
    # the controller leaves failsafe at its next tick, 25 ms after the stamp.
    run = _run_with_dropout(15.10, 15.525)
    o = run.odom[2]
    o['recv'] = o['t'] + 0.012
    checks, _, ttr = faults._timeout_checks(run, [2], 15.0, 15.5, 0.1, 0.02)
    assert not next(c for c in checks if c.name == 'uav2.failsafe_ends').passed
    checks, _, ttr = faults._timeout_checks(run, [2], 15.0, 15.5, 0.1, 0.02, arrival=True)
    end = next(c for c in checks if c.name == 'uav2.failsafe_ends')
    assert end.passed and 'received at 15.5120 s' in end.detail, end
    assert ttr == pytest.approx(0.025)
    run2 = _run_with_dropout(15.10, 15.56)  # 60 ms after the stamp, 15 ms after the arrival
    run2.odom[2]['recv'] = run2.odom[2]['t'] + 0.045
    checks, _, _ = faults._timeout_checks(run2, [2], 15.0, 15.5, 0.1, 0.02, arrival=True)
    assert next(c for c in checks if c.name == 'uav2.failsafe_ends').passed
    run2.odom[2]['recv'] = run2.odom[2]['t'] + 0.010  # 50 ms after the arrival: too late
    checks, _, _ = faults._timeout_checks(run2, [2], 15.0, 15.5, 0.1, 0.02, arrival=True)
    assert not next(c for c in checks if c.name == 'uav2.failsafe_ends').passed


def test_fault_window_of_a_kill_runs_from_the_kill_to_the_respawn() -> None:
    sc = load_scenario(SCENARIOS / 'fault_kill_controller.yaml')
    summary = {'events': [{'event': 'kill', 't_s': 15.02}, {'event': 'respawn', 't_s': 15.06}]}
    assert faults.fault_window(sc, summary) == (15.02, 15.06)
    sc = load_scenario(SCENARIOS / 'fault_solver_failure.yaml')
    assert faults.fault_window(sc, {}) == (10.0, 20.0)
    sc = load_scenario(SCENARIOS / 'fault_packets_loss_delay.yaml')
    assert faults.fault_window(sc, {}) is None  # flight-long: judged throughout


def test_hil_dropout_window_and_respawn_time_come_from_the_run() -> None:
    # HIL: fake_motive untracks when the launcher's mission clock reaches the start, late.
    run = _run_with_dropout(15.10, 15.50)
    o = run.odom[3]
    keep = ((o['t'] < 15.04 - 1e-9) | (o['t'] >= 15.56 - 1e-9)) & (  # and a load hiccup:
        (o['t'] < 14.80 - 1e-9) | (o['t'] >= 14.94 - 1e-9))
    run.odom[3] = {k: v[keep] for k, v in o.items()}
    lo, hi, note = faults._observed_dropout(run, 3, 15.0, 15.5, 0.1)
    assert (lo, hi) == (pytest.approx(15.04), pytest.approx(15.56)) and 'gap' in note
    assert faults._observed_dropout(run, 1, 15.0, 15.5, 0.1)[:2] == (15.0, 15.5)  # no gap
    summary = {'events': [{'event': 'kill', 't_s': 15.03, 'wall_s': 40.0},
                          {'event': 'respawn', 't_s': None, 'wall_s': 40.25}]}
    kills, resp = faults._event_times(summary)
    assert resp[0]['t_s'] == pytest.approx(15.28) and kills[0]['t_s'] == 15.03
    sc = load_scenario(SCENARIOS / 'fault_kill_controller.yaml')
    assert faults.fault_window(sc, summary) == (15.03, pytest.approx(15.28))


def test_solver_failure_becomes_the_controller_test_parameters(tmp_path: Path) -> None:
    if not (ROOT / 'install' / 'lib' / 'qball_driver' / 'sim').exists():
        pytest.skip('needs the colcon build (scripts/setup)')
    rb = faults.fallback_rulebase(tmp_path)
    data = yaml.safe_load((SCENARIOS / 'fault_solver_failure.yaml').read_text())
    data['decision']['rulebase'] = str(rb)
    scen = tmp_path / 'fault_solver_failure.yaml'
    scen.write_text(yaml.safe_dump(data))
    plan = faults.prepare_fault_run(LaunchOptions(scenario=str(scen), run_dir=tmp_path / 'run'),
                                    ROOT)
    params = yaml.safe_load(plan.params_file.read_text())
    p1 = params['/uav1/mpc_controller']['ros__parameters']
    p2 = params['/uav2/mpc_controller']['ros__parameters']
    assert (p1['force_solver_failure'], p1['force_solver_failure_from']) == (10, 30)
    assert (p2['force_solver_failure'], p2['force_solver_failure_from']) == (3, 20)
    assert 'force_solver_failure' not in params['/uav3/mpc_controller']['ros__parameters']


# ---- through the graph -------------------------------------------------------------------------

def _campaign(tmp: Path, name: str, *extra: str, timeout_s: float) -> dict:
    out = tmp / 'campaign'
    cmd = [sys.executable, str(SCRIPTS / 'fault_campaign.py'), name, '--out', str(out),
           '--table', str(tmp / 'table.md'), *extra]
    res = run_in_session(cmd, timeout_s)
    log = res.stdout
    docs = [json.loads(p.read_text()) for p in sorted(out.glob('*/*/fault.json'))]
    assert docs, log[-4000:]
    lines = [f'{c["name"]}: {c["detail"]}' for d in docs for c in d['checks'] if not c['passed']]
    lines += [f'{c["id"]}={c["value"]} ({c["op"]} {c["bound"]})' for d in docs
              for c in d['criteria'] if not c['pass']]
    assert res.returncode == 0 and all(d['passed'] for d in docs), '\n'.join(lines) or log[-3000:]
    assert (tmp / 'table.md').read_text().count(f'`{name}`') >= 1
    return docs[0]


@pytest.mark.ros
@pytest.mark.parametrize('name', SIM_TIER)
def test_fault_short_window_on_the_sim(tmp_path: Path, name: str) -> None:
    doc = _campaign(tmp_path, name, '--short', timeout_s=240.0)
    assert doc['min_separation_m'] >= 0.6
    names = {c['name'] for c in doc['checks']}
    if 'mocap' in name or 'solver' in name:
        assert any(n.endswith('failsafe_engages') for n in names), names
        assert doc['time_to_failsafe_s'] is not None and doc['time_to_recover_s'] is not None


@pytest.mark.full
@pytest.mark.ros
@pytest.mark.parametrize('name', faults.scenario_names(ROOT))
def test_fault_full_run(tmp_path: Path, name: str) -> None:
    # sim-tier scenarios on the sim, the HIL tier (fault_campaign.HIL_TIER) on the HIL emulators
    # (launch_lab.py --hil, real time: fake_motive, qball_driver and fake_gumstix per UAV)
    doc = _campaign(tmp_path, name, timeout_s=1800.0)
    if name in fault_campaign.HIL_TIER:
        assert doc['tier'] == 'hil-full'
        if 'mocap' in name:
            assert any(c['name'] == 'hil_dropout_window' for c in doc['checks'])
            assert doc['time_to_failsafe_s'] is not None
