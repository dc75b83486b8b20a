"""
Tests of ``--compose`` (issue 6): several nodes in one process, one executor.

Pure tests: the composed command lines (dry run), what a composed run refuses, the host's own
command line. ROS tests: hosted nodes resolve their own namespace, name and parameter files
(global arguments ignored) and answer parameter services through the lean executor; a bad
configuration gives the node's own message and status; short paper_sim runs with
``--compose uav`` and ``--compose all`` pass the criteria that apply to 30 s; the hosts die with
a SIGKILLed launcher.
"""

import json
import os
from pathlib import Path
import subprocess
import sys
from typing import Any

import pytest
from tools_support import (domain_id, ROOT, run_in_session as _run, SCRIPTS,
                           sigkill_launcher_and_check_children, wait_for)
import yaml

from uav_tactics_tools import compose_host, launcher  # noqa: I100 (sys.path via conftest.py)
from uav_tactics_tools.supervisor import pid_alive

HOST = SCRIPTS / 'uav_tactics_tools' / 'compose_host.py'
SHORT_CRITERIA = ('S6', 'SEP', 'BOX')  # the paper_sim criteria that a 30 s mission can judge


def _env(offset: int) -> dict[str, str]:
    return {**os.environ, 'ROS_DOMAIN_ID': str(domain_id(offset)),
            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'}


# ---- pure: plans and command lines -------------------------------------------------------------

def test_dry_run_prints_the_composed_command_lines(tmp_path: Path) -> None:
    run = tmp_path / 'run'
    params = run / 'params.yaml'
    res = _run([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--compose', 'uav', '--dry-run',
                '--run-dir', str(run), '--record', str(run / 'bag')], 120.0)
    assert res.returncode == 0, res.stdout
    lines = [ln for ln in res.stdout.splitlines() if not ln.startswith('#')]
    assert len(lines) == 5, res.stdout  # sim, three UAV hosts, recorder
    assert lines[0].startswith(f'{ROOT}/install/lib/qball_driver/sim --ros-args -r __node:=sim')
    cfg = ROOT / 'config'
    for i, line in zip((1, 2, 3), lines[1:4]):
        want = (f'{sys.executable} {HOST} --node mpc_controller --ros-args -r __ns:=/uav{i} '
                f'-r __node:=mpc_controller --params-file {cfg / "mpc_controller.yaml"} '
                f'--params-file {params} --node tactic_decision --ros-args -r __ns:=/uav{i} '
                f'-r __node:=tactic_decision --params-file {cfg / "tactic_decision.yaml"} '
                f'--params-file {params}')
        assert line == want
    assert lines[4] == (f'{sys.executable} {SCRIPTS / "record.py"} --ros-args -r '
                        f'__node:=recorder --params-file {params}')
    assert '# compose: uav: uav1 = /uav1/mpc_controller, /uav1/tactic_decision;' in res.stdout
    # params.yaml is the same as without --compose: every node keeps its own section
    doc = yaml.safe_load(params.read_text())
    assert set(doc) == {'/sim', '/recorder'} | {f'/uav{i}/{n}' for i in (1, 2, 3)
                                                for n in ('mpc_controller', 'tactic_decision')}

    run2 = tmp_path / 'run2'
    res = _run([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--compose', 'all', '--dry-run',
                '--run-dir', str(run2), '--record', str(run2 / 'bag'),
                '--compose-executor', 'single'], 120.0)
    assert res.returncode == 0, res.stdout
    lines = [ln for ln in res.stdout.splitlines() if not ln.startswith('#')]
    assert len(lines) == 1, res.stdout  # the graph, the recorder in it (the default)
    host = lines[0].split()
    assert host[:4] == [sys.executable, str(HOST), '--executor', 'single']
    graph = ['sim', 'mpc_controller', 'tactic_decision', 'mpc_controller', 'tactic_decision',
             'mpc_controller', 'tactic_decision']
    assert [host[i + 1] for i, a in enumerate(host) if a == '--node'] == [*graph, 'recorder']
    assert '__node:=recorder' in lines[0]
    res = _run([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--compose', 'all', '--dry-run',
                '--run-dir', str(tmp_path / 'run3'), '--record', str(tmp_path / 'run3' / 'bag'),
                '--no-compose-recorder'], 120.0)
    assert res.returncode == 0, res.stdout
    lines = [ln for ln in res.stdout.splitlines() if not ln.startswith('#')]
    assert len(lines) == 2, res.stdout  # the graph, the recorder on its own
    host = lines[0].split()
    assert [host[i + 1] for i, a in enumerate(host) if a == '--node'] == graph
    assert 'record.py' in lines[1]


def test_lab_compose_keeps_each_qball_driver_in_its_own_process(tmp_path: Path) -> None:
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario='paper_lab', run_dir=tmp_path / 'lab', lab=True, hil=True, compose='all'), ROOT)
    hosts = [p for p in plan.processes if p.members]
    assert [h.key for h in hosts] == ['graph']
    assert {m.name for m in hosts[0].members} == {'mpc_controller', 'tactic_decision'}
    alone = [p.key for p in plan.processes if not p.members]
    assert {'uav1/qball_driver', 'uav2/qball_driver', 'uav3/qball_driver',
            'fake_motive'} <= set(alone)
    assert plan.sim_key == ''


def _scenario_with(tmp: Path, name: str, **extra: Any) -> Path:
    data = yaml.safe_load((ROOT / 'config' / 'scenarios' / 'paper_sim.yaml').read_text())
    data.update(extra)
    data['name'] = name
    path = tmp / f'{name}.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_compose_refuses_kill_faults_and_a_respawn_of_the_sims_process(tmp_path: Path) -> None:
    kill = _scenario_with(tmp_path, 'kill', respawn=['mpc_controller'], faults=[
        {'kind': 'kill_node', 'start_s': 15.0, 'uav_ids': [1],
         'values': {'node': 'mpc_controller'}}])
    for mode in ('uav', 'all'):
        with pytest.raises(launcher.LaunchError,
                           match=rf"--compose {mode}: the scenario 'kill' kills "
                                 r'/uav1/mpc_controller .*run it with --compose none'):
            launcher.prepare_run(launcher.LaunchOptions(
                scenario=str(kill), run_dir=tmp_path / f'k{mode}', compose=mode), ROOT,
                write=False)
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario=str(kill), run_dir=tmp_path / 'knone'), ROOT, write=False)
    assert plan.processes == plan.nodes  # --compose none: as before

    respawn = _scenario_with(tmp_path, 'respawn', respawn=['tactic_decision'])
    with pytest.raises(launcher.LaunchError, match=r'--compose all: .*respawns '
                       r'/uav1/tactic_decision, /uav2/tactic_decision, /uav3/tactic_decision, '
                       r"but a respawn of the process 'graph' would restart the sim"):
        launcher.prepare_run(launcher.LaunchOptions(
            scenario=str(respawn), run_dir=tmp_path / 'r', compose='all'), ROOT, write=False)
    plan = launcher.prepare_run(launcher.LaunchOptions(
        scenario=str(respawn), run_dir=tmp_path / 'r2', compose='uav'), ROOT, write=False)
    hosts = {p.key: p for p in plan.processes}
    assert launcher.respawn_enabled(hosts['uav2'], ['tactic_decision'])  # the whole host
    assert not launcher.respawn_enabled(hosts['sim'], ['tactic_decision'])
    with pytest.raises(launcher.LaunchError, match='--compose-recorder needs --compose all'):
        launcher.prepare_run(launcher.LaunchOptions(
            scenario='paper_sim', run_dir=tmp_path / 'x', compose='uav', compose_recorder=True),
            ROOT, write=False)


def test_host_command_line_is_parsed_into_node_segments() -> None:
    opts, nodes = compose_host.parse_host_args(
        ['--node', 'mpc_controller', '--ros-args', '-r', '__ns:=/uav1', '--node', 'sim',
         '--ros-args', '-p', 'speed:=2.0'])
    assert opts == {'executor': 'lean'}
    assert nodes == [
        compose_host.HostedNode('mpc_controller', ('--ros-args', '-r', '__ns:=/uav1')),
        compose_host.HostedNode('sim', ('--ros-args', '-p', 'speed:=2.0'))]
    for bad, msg in ((['--node', 'planner', '--ros-args'], 'needs a kind'),
                     (['--node', 'sim', '-r', 'x'], 'must start with --ros-args'),
                     (['--executor', 'multi', '--node', 'sim', '--ros-args'], '--executor'),
                     ([], 'no --node'), (['--verbose'], 'unknown argument')):
        with pytest.raises(compose_host.HostArgsError, match=msg):
            compose_host.parse_host_args(bad)


# ---- ROS: hosted nodes -------------------------------------------------------------------------

def _dry_plan(tmp: Path) -> Path:
    """Write a paper_sim run folder (scenario.yaml, params.yaml); return params.yaml."""
    plan = launcher.prepare_run(launcher.LaunchOptions(scenario='paper_sim',
                                                       run_dir=tmp / 'run'), ROOT)
    return plan.params_file


@pytest.mark.ros
def test_hosted_nodes_resolve_their_own_names_remaps_and_parameter_files(tmp_path: Path) -> None:
    from rcl_interfaces.srv import GetParameters
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    params = _dry_plan(tmp_path)
    cfg = ROOT / 'config'
    extra = tmp_path / 'uav2_only.yaml'  # one more file, for /uav2/mpc_controller alone
    extra.write_text(yaml.safe_dump({'/uav2/mpc_controller': {'ros__parameters': {
        'odom_timeout_s': 0.37}}}))
    specs = [compose_host.HostedNode('mpc_controller', (
        '--ros-args', '-r', f'__ns:=/uav{i}', '-r', '__node:=mpc_controller',
        '--params-file', str(cfg / 'mpc_controller.yaml'), '--params-file', str(params),
        *(('--params-file', str(extra)) if i == 2 else ()))) for i in (1, 2)]
    specs.append(compose_host.HostedNode('tactic_decision', (
        '--ros-args', '-r', '__ns:=/uav2', '-r', '__node:=tactic_decision',
        '-r', 'tactic:=tactic_remapped', '--params-file', str(cfg / 'tactic_decision.yaml'),
        '--params-file', str(params))))
    ctx = Context()
    # Global arguments that would break every node if a hosted node used them.
    rclpy.init(context=ctx, args=['test', '--ros-args', '-r', '__ns:=/wrong', '-p',
                                  'uav_id:=3', '-r', '__node:=wrong'],
               domain_id=domain_id(7), signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    executor = None
    try:
        nodes = [compose_host.build_node(s, context=ctx) for s in specs]
        assert [n.get_fully_qualified_name() for n in nodes] == [
            '/uav1/mpc_controller', '/uav2/mpc_controller', '/uav2/tactic_decision']
        assert [n.get_parameter('uav_id').value for n in nodes] == [1, 2, 2]
        own = yaml.safe_load((cfg / 'mpc_controller.yaml').read_text())['/**']['ros__parameters']
        assert nodes[0].get_parameter('odom_timeout_s').value == own['odom_timeout_s']
        assert nodes[1].get_parameter('odom_timeout_s').value == 0.37
        assert nodes[0].get_parameter('scenario_file').value == str(params.parent /
                                                                    'scenario.yaml')

        def published() -> set[str]:
            return {name for name, _ in nodes[2].get_publisher_names_and_types_by_node(
                'tactic_decision', '/uav2')}
        wait_for(lambda: '/uav2/tactic_remapped' in published(), 30.0, 'the remapped topic')
        assert '/uav2/tactic' not in published()
        # A parameter service of a hosted node answers through the lean executor.
        client_node = rclpy.create_node('probe', context=ctx)
        nodes.append(client_node)
        executor = compose_host.LeanExecutor(context=ctx)
        for n in nodes:
            executor.add_node(n)
        client = client_node.create_client(GetParameters, '/uav2/mpc_controller/get_parameters')
        assert client.wait_for_service(timeout_sec=30.0)
        future = client.call_async(GetParameters.Request(names=['uav_id', 'odom_timeout_s']))
        deadline = 600
        while not future.done() and deadline > 0:
            executor.spin_once(timeout_sec=0.05)
            deadline -= 1
        assert future.done(), 'no answer from /uav2/mpc_controller/get_parameters'
        values = future.result().values
        assert (values[0].integer_value, values[1].double_value) == (2, 0.37)
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.ros
def test_a_bad_node_configuration_gives_its_own_message_and_status(tmp_path: Path) -> None:
    params = _dry_plan(tmp_path)
    bad = tmp_path / 'bad.yaml'
    bad.write_text(yaml.safe_dump({'/uav1/tactic_decision': {'ros__parameters': {
        'scenario_file': str(tmp_path / 'missing.yaml')}}}))
    good = ['--node', 'mpc_controller', '--ros-args', '-r', '__ns:=/uav1', '-r',
            '__node:=mpc_controller', '--params-file', str(params)]
    decision = ['--ros-args', '-r', '__ns:=/uav1', '-r', '__node:=tactic_decision',
                '--params-file', str(params), '--params-file', str(bad)]
    lib = ROOT / 'install' / 'lib'
    for args, exe, status in (
            (decision, lib / 'uav_tactics_decision' / 'tactic_decision', 2),
            (['--ros-args', '-r', '__node:=sim', '--params-file', str(params), '-p',
              'speed:=0.0'], lib / 'qball_driver' / 'sim', 2)):
        kind = exe.name
        res = _run([sys.executable, str(HOST), *good, '--node', kind, *args], 120.0, _env(8))
        own = _run([str(exe), *args], 120.0, _env(8))
        assert (res.returncode, own.returncode) == (status, status), res.stdout + own.stdout
        message = [ln for ln in own.stdout.splitlines() if ln.startswith(f'{kind}: ')]
        assert message, own.stdout
        assert message[0] in res.stdout.splitlines(), res.stdout  # the same message
        assert 'Traceback' not in res.stdout
    assert 'speed out of range' in res.stdout  # the last one: the sim's
    res = _run([sys.executable, str(HOST), '--node', 'mpc_controller', '--ros-args',
                '--params-file', str(tmp_path / 'nowhere.yaml')], 120.0, _env(8))
    assert res.returncode == 2, res.stdout
    assert 'mpc_controller: invalid arguments: ' in res.stdout
    res = _run([sys.executable, str(HOST), '--node', 'planner'], 60.0, _env(8))
    assert res.returncode == 2 and 'compose_host: --node needs a kind' in res.stdout


# ---- ROS: composed graphs through the launcher -------------------------------------------------

def _short_mission(tmp: Path, mode: str, *extra: str, offset: int) -> dict[str, Any]:
    run = tmp / f'run-{mode}'
    res = _run([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--scenario', 'paper_sim',
                '--duration', '30', '--compose', mode, '--run-dir', str(run), '--record',
                str(run / 'bag'), '--quiet', *extra], 900.0, _env(offset))
    summary = json.loads((run / 'launch.json').read_text()) if (run / 'launch.json').exists() \
        else {}
    return {'rc': res.returncode, 'out': res.stdout, 'summary': summary, 'run': run}


def _criteria(run: Path, env: dict[str, str]) -> dict[str, dict[str, Any]]:
    _run([sys.executable, str(SCRIPTS / 'report.py'), str(run / 'bag'), '--out', str(run)],
         600.0, env)
    doc = json.loads((run / 'criteria.json').read_text())
    return {c['id']: c for c in doc['criteria']}


@pytest.mark.ros
@pytest.mark.parametrize('mode,extra,hosts', [
    ('uav', (), {'sim', 'uav1', 'uav2', 'uav3', 'recorder'}),
    ('all', (), {'graph'}),  # the recorder in the graph's process: the default
])
def test_a_composed_paper_sim_run_passes_its_short_criteria(
        tmp_path: Path, mode: str, extra: tuple[str, ...], hosts: set[str]) -> None:
    from uav_tactics_tools.bagio import read_messages

    m = _short_mission(tmp_path, mode, *extra, offset=9 if mode == 'uav' else 10)
    assert m['rc'] == 0, m['out'][-4000:]
    assert m['summary']['outcome'] == 'mission_end' and m['summary']['ok'] is True
    assert m['summary']['compose'] == mode and m['summary']['mission_s'] >= 30.0 - 1e-6
    procs = json.loads((m['run'] / 'processes.json').read_text())
    assert set(procs) == hosts
    assert all(not pid_alive(p['pid']) for p in procs.values())
    assert all(p['exit_codes'] == [0] for p in procs.values()), procs
    crit = _criteria(m['run'], _env(9))
    for cid in SHORT_CRITERIA:
        assert crit[cid]['pass'], crit[cid]
    # every UAV answered every tick of the 30 s (lockstep) and the bag holds the whole mission
    stamps: dict[str, set[int]] = {}
    for topic, _t, msg in read_messages(m['run'] / 'bag',
                                        [f'/uav{i}/setpoint' for i in (1, 2, 3)]):
        stamps.setdefault(topic, set()).add(msg.header.stamp.sec * 10**9
                                            + msg.header.stamp.nanosec)
    assert set(stamps) == {f'/uav{i}/setpoint' for i in (1, 2, 3)}
    for topic, got in stamps.items():
        assert max(got) == 30 * 10**9, topic
        if mode == 'all':  # the recorder shares the one executor: it takes every setpoint
            assert len(got) == 1501, (topic, len(got))


@pytest.mark.ros
def test_compose_hosts_die_with_a_sigkilled_launcher(tmp_path: Path) -> None:
    run = tmp_path / 'run'
    proc = subprocess.Popen([sys.executable, str(SCRIPTS / 'launch_sim.py'), '--compose', 'uav',
                             '--duration', '10000', '--run-dir', str(run), '--quiet'],
                            env=_env(11), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    sigkill_launcher_and_check_children(proc, run, 4, 120.0, 20.0)
