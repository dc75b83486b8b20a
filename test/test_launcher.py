"""
Tests of scripts/launch_sim.py and scripts/launch_lab.py (command lines, supervision, stop).

The dry-run tests use the real workspace; the process tests run the launcher against the stand-in
nodes of tools_support (a fake root whose executables play the sim, controllers and decision
nodes), so they test the launcher and not the nodes.
"""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest
from tools_support import (domain_id, make_fake_root, ROOT, scenario, SCRIPTS,
                           sigkill_launcher_and_check_children, stop_group, tool_env)
import yaml

from uav_tactics_tools import launcher  # noqa: I100 (on sys.path through tools_support)
from uav_tactics_tools.supervisor import pid_alive


def run_launcher(args: list[str], env: dict[str, str] | None = None, timeout_s: float = 120.0,
                 script: str = 'launch_sim.py') -> subprocess.CompletedProcess:
    """Run a launcher to completion (the process group is killed on timeout)."""
    proc = subprocess.Popen([sys.executable, str(SCRIPTS / script), *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        stop_group(proc)
        out, _ = proc.communicate()
        raise AssertionError(f'launcher did not finish in {timeout_s} s:\n{out}') from None
    finally:
        stop_group(proc)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, '')


# ---- dry run: the command lines ----------------------------------------------------------------

def test_dry_run_builds_the_command_lines_of_graph_md(tmp_path: Path) -> None:
    run = tmp_path / 'run'
    res = run_launcher(['--scenario', 'paper_sim', '--dry-run', '--run-dir', str(run),
                        '--record', str(run / 'bag')])
    assert res.returncode == 0, res.stdout
    lines = [ln for ln in res.stdout.splitlines() if not ln.startswith('#')]
    params = run / 'params.yaml'
    cfg = ROOT / 'config'

    def files(*names: str) -> str:
        return ''.join(f' --params-file {cfg / n}' for n in names if (cfg / n).exists())
    exe = ROOT / 'install' / 'lib'
    want = [f'{exe}/qball_driver/sim --ros-args -r __node:=sim{files("sim.yaml")} '
            f'--params-file {params}']
    for i in (1, 2, 3):
        want.append(f'{exe}/uav_tactics_control/mpc_controller --ros-args -r __ns:=/uav{i} '
                    f'-r __node:=mpc_controller{files("mpc_controller.yaml")} '
                    f'--params-file {params}')
        want.append(f'{exe}/uav_tactics_decision/tactic_decision --ros-args -r __ns:=/uav{i} '
                    f'-r __node:=tactic_decision{files("tactic_decision.yaml")} '
                    f'--params-file {params}')
    want.append(f'{sys.executable} {SCRIPTS / "record.py"} --ros-args -r __node:=recorder '
                f'--params-file {params}')
    assert lines == want
    doc = yaml.safe_load(params.read_text())
    scen = str(run / 'scenario.yaml')
    assert doc['/uav2/mpc_controller']['ros__parameters'] == {
        'uav_id': 2, 'scenario_file': scen, 'use_sim_time': True, 'lockstep': True}
    assert doc['/uav3/tactic_decision']['ros__parameters']['uav_id'] == 3
    sim = doc['/sim']['ros__parameters']
    assert sim['lockstep'] is True and sim['expect_recorder'] is True
    assert sim['scenario_file'] == scen
    assert doc['/recorder']['ros__parameters']['bag_dir'] == str(run / 'bag')
    assert not (run / 'bag').exists(), 'a dry run must not record'


def test_options_scale_select_and_free_run(tmp_path: Path) -> None:
    opts = launcher.LaunchOptions(scenario='paper_sim', run_dir=tmp_path / 'r', uavs=5,
                                  duration_s=30.0, speed=2.0, only=('uav2', 'uav5'))
    plan = launcher.prepare_run(opts, ROOT)
    assert [n.fqn for n in plan.nodes] == ['/uav2/mpc_controller', '/uav2/tactic_decision',
                                           '/uav5/mpc_controller', '/uav5/tactic_decision']
    assert plan.lockstep is False
    assert all(n.param('lockstep') is False for n in plan.nodes)
    scen = yaml.safe_load(plan.scenario_file.read_text())
    assert scen['duration_s'] == 30.0
    assert [u['id'] for u in scen['uavs']] == [1, 2, 3, 4, 5]
    assert scen['uavs'][4]['slot_m'] == pytest.approx([0.0, -6.8])
    full = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_sim', run_dir=tmp_path / 'f', speed=3.0), ROOT)
    assert full.nodes[0].name == 'sim' and full.nodes[0].param('speed') == 3.0
    assert full.nodes[0].param('expect_recorder') is False


def test_bad_option_and_bad_scenario_are_rejected_before_anything_starts(tmp_path: Path) -> None:
    res = run_launcher(['--scenario', 'paper_sim', '--only', 'uav9', '--run-dir',
                        str(tmp_path / 'a')])
    assert res.returncode == 2 and "unknown group 'uav9'" in res.stdout
    bad = tmp_path / 'bad.yaml'
    text = (ROOT / 'config' / 'scenarios' / 'paper_sim.yaml').read_text()
    bad.write_text(text.replace('sim_rate_hz: 100.0', 'sim_rate_hz: 100.0\n  sim_rat_hz: 1.0'))
    res = run_launcher(['--scenario', str(bad), '--run-dir', str(tmp_path / 'b')])
    assert res.returncode == 2
    assert str(bad) in res.stdout and "'timing.sim_rat_hz'" in res.stdout
    assert not (tmp_path / 'b' / 'logs').exists()


def test_respawn_list_matches_names() -> None:
    spec = launcher.NodeSpec(name='mpc_controller', namespace='/uav1', package='p',
                             executable=Path('/x'))
    assert launcher.respawn_enabled(spec, ['mpc_controller'])
    assert launcher.respawn_enabled(spec, ['/uav1/mpc_controller'])
    assert launcher.respawn_enabled(spec, ['uav1/mpc_controller'])
    assert not launcher.respawn_enabled(spec, ['uav2/mpc_controller', 'sim'])


def test_network_defaults_come_from_ros_defaults_sh() -> None:
    env = {k: v for k, v in os.environ.items()
           if k not in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    out = launcher.network_environment(ROOT, env)
    assert out['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 1 <= int(out['ROS_DOMAIN_ID']) <= 101
    env['ROS_DOMAIN_ID'] = '57'
    assert launcher.network_environment(ROOT, env)['ROS_DOMAIN_ID'] == '57'


def test_lab_dry_run_builds_drivers_and_hil_emulators(tmp_path: Path) -> None:
    lab = tmp_path / 'lab.yaml'
    lab.write_text(yaml.safe_dump({
        'format_version': 1, 'qball_driver': {'natnet_server_address': '127.0.0.1'},
        'uavs': [{'id': i, 'rigid_body_id': i, 'gumstix_uri': f'tcpip://127.0.0.1:1800{i}',
                  'gumstix_role': 'client'} for i in (1, 2, 3)],
        'target_rigid_body_ids': [10]}))
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_lab', run_dir=tmp_path / 'r', lab=True, hil=True, lab_config=lab),
        ROOT)
    names = [n.fqn for n in plan.nodes]
    assert names[0] == '/fake_motive' and '/sim' not in names
    assert names.count('/uav2/qball_driver') == 1 and '/uav3/fake_gumstix' in names
    drv = {n.fqn: n for n in plan.nodes}['/uav2/qball_driver']
    assert drv.param('rigid_body_id') == 2 and drv.param('use_sim_time') is False
    assert drv.param('gumstix_uri') == 'tcpip://127.0.0.1:18002'
    assert {n.fqn: n for n in plan.nodes}['/uav1/qball_driver'].param(
        'target_rigid_body_ids') == [10]
    gum = {n.fqn: n for n in plan.nodes}['/uav3/fake_gumstix']
    cmd = launcher.command_line(gum, plan.params_file)
    assert '--ros-args' not in cmd  # an emulator, not a ROS node
    args = ' '.join(cmd[1:])
    assert '--uri tcpip://127.0.0.1:18003 --role server --rigid-body-id 3' in args
    assert '--initial=-1.7,1.0,1.0' in args
    motive = ' '.join(launcher.command_line(plan.nodes[0], plan.params_file)[1:])
    assert '--body 1:uav1 --body 2:uav2 --body 3:uav3' in motive
    assert '--target=10:0.0,0.0,0.0:0.0,0.0,0.0 --untracked 10' in motive
    assert plan.hil_events == ((50.0, b'CTL track 10'),)
    assert '/uav1/fake_gumstix' not in yaml.safe_load(plan.params_file.read_text())
    assert plan.publish_mission_start
    bad = tmp_path / 'badlab.yaml'
    bad.write_text(yaml.safe_dump({'format_version': 1, 'uavs': [{'id': 1, 'rigid_body_id': 1}]}))
    with pytest.raises(launcher.LaunchError, match=r"badlab.yaml: missing key 'uavs\[0\]"):
        launcher.prepare_run(launcher.LaunchOptions(
            scenario='paper_lab', run_dir=tmp_path / 's', lab=True, lab_config=bad), ROOT)


# ---- processes: stand-in graphs ----------------------------------------------------------------

@pytest.mark.ros
def test_launcher_runs_and_stops_a_graph_cleanly_at_the_end_of_the_mission(
        tmp_path: Path) -> None:
    root = make_fake_root(tmp_path, {'standin': scenario('standin', duration=40.0)})
    run = tmp_path / 'run'
    res = run_launcher(['--scenario', 'standin', '--run-dir', str(run), '--grace', '5'],
                       env=tool_env(root, domain_id(0)))
    assert res.returncode == 0, res.stdout
    out = res.stdout
    assert 'graph up after' in out
    assert '[uav2/mpc_controller] ' in out and '[sim] ' in out  # prefixed child lines
    assert 'sim exited 0: end of the mission' in out
    summary = json.loads((run / 'launch.json').read_text())
    assert summary['outcome'] == 'mission_end' and summary['ok'] is True
    assert summary['mission_s'] >= 40.0 - 1e-6
    procs = json.loads((run / 'processes.json').read_text())
    assert set(procs) == {'sim', 'uav1/mpc_controller', 'uav1/tactic_decision',
                          'uav2/mpc_controller', 'uav2/tactic_decision'}
    assert all(not p['running'] for p in procs.values())
    assert (run / 'logs' / 'uav1_mpc_controller.log').read_text().count('stand-in') >= 1
    for p in procs.values():
        assert not pid_alive(p['pid'])


@pytest.mark.ros
def test_launcher_respawns_a_killed_node_when_the_scenario_asks(tmp_path: Path) -> None:
    extra = ('respawn: [mpc_controller]\nfaults:\n'
             '  - {kind: kill_node, start_s: 15.0, uav_ids: [1], values: {node: mpc_controller}}')
    root = make_fake_root(tmp_path, {'respawn': scenario('respawn', 40.0, extra)})
    run = tmp_path / 'run'
    res = run_launcher(['--scenario', 'respawn', '--run-dir', str(run)],
                       env=tool_env(root, domain_id(0)))
    assert res.returncode == 0, res.stdout
    assert 'SIGKILL uav1/mpc_controller' in res.stdout
    assert 'uav1/mpc_controller exited with -9: respawning' in res.stdout
    summary = json.loads((run / 'launch.json').read_text())
    assert summary['restarts'] == {'uav1/mpc_controller': 1}
    procs = json.loads((run / 'processes.json').read_text())
    assert len(procs['uav1/mpc_controller']['pids']) == 2


@pytest.mark.ros
def test_a_failed_node_without_respawn_stops_the_run_with_failure(tmp_path: Path) -> None:
    extra = ('faults:\n  - {kind: kill_node, start_s: 10.0, uav_ids: [2], '
             'values: {node: tactic_decision}}')
    root = make_fake_root(tmp_path, {'fail': scenario('fail', 60.0, extra)})
    run = tmp_path / 'run'
    res = run_launcher(['--scenario', 'fail', '--run-dir', str(run)],
                       env=tool_env(root, domain_id(0)))
    assert res.returncode == 1, res.stdout
    assert 'uav2/tactic_decision exited with -9: a failure' in res.stdout
    summary = json.loads((run / 'launch.json').read_text())
    assert summary['outcome'] == 'node_failed'
    procs = json.loads((run / 'processes.json').read_text())
    assert all(not pid_alive(p['pid']) for p in procs.values())


@pytest.mark.ros
def test_stop_escalates_sigint_sigterm_sigkill_and_sigkill_is_a_failure(tmp_path: Path) -> None:
    root = make_fake_root(tmp_path, {'stubborn': scenario('stubborn', duration=20.0)})
    run = tmp_path / 'run'
    env = tool_env(root, domain_id(0), STANDIN_IGNORE_SIGINT='tactic_decision')
    res = run_launcher(['--scenario', 'stubborn', '--run-dir', str(run), '--grace', '1'],
                       env=env)
    assert res.returncode == 0, res.stdout  # SIGTERM was enough: a clean stop
    assert 'uav1/tactic_decision, uav2/tactic_decision: SIGTERM' in res.stdout
    env['STANDIN_IGNORE_SIGTERM'] = 'tactic_decision'
    run2 = tmp_path / 'run2'
    res = run_launcher(['--scenario', 'stubborn', '--run-dir', str(run2), '--grace', '1'],
                       env=env)
    assert res.returncode == 1, res.stdout
    assert 'SIGKILL (a failure)' in res.stdout
    summary = json.loads((run2 / 'launch.json').read_text())
    assert summary['outcome'] == 'mission_end' and summary['ok'] is False
    assert 'uav2/tactic_decision needed SIGKILL' in summary['failures']


@pytest.mark.ros
def test_children_die_with_a_sigkilled_launcher(tmp_path: Path) -> None:
    root = make_fake_root(tmp_path, {'long': scenario('long', duration=10000.0)})
    run = tmp_path / 'run'
    proc = subprocess.Popen([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--scenario',
                             'long', '--run-dir', str(run), '--quiet'],
                            env=tool_env(root, domain_id(0)), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    sigkill_launcher_and_check_children(proc, run, 5, 60.0, 10.0)


@pytest.mark.ros
def test_monitor_once_shows_every_uav_of_a_running_graph(tmp_path: Path) -> None:
    root = make_fake_root(tmp_path, {'mon': scenario('mon', duration=10000.0)})
    env = tool_env(root, domain_id(0))
    proc = subprocess.Popen([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--scenario', 'mon',
                             '--run-dir', str(tmp_path / 'run'), '--quiet'], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        res = subprocess.run([sys.executable, str(SCRIPTS / 'monitor.py'), '--uavs', '1,2',
                              '--once', '--duration', '60'], env=env | {'COLUMNS': '200'},
                             capture_output=True, text=True, timeout=120)
    finally:
        stop_group(proc)
    assert res.returncode == 0, res.stdout + res.stderr
    rows = [ln for ln in res.stdout.splitlines() if 'uav1' in ln or 'uav2' in ln]
    assert len(rows) == 2, res.stdout
    assert all('FORMATION' in r and '123' in r for r in rows), res.stdout
    assert 'sim time' in res.stdout
