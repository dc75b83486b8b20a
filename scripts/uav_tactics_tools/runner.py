"""
The main loop shared by ``scripts/launch_sim.py`` and ``scripts/launch_lab.py``.

Validate and plan (:mod:`uav_tactics_tools.launcher`), start every node
(:mod:`uav_tactics_tools.supervisor`), wait for the graph (:mod:`uav_tactics_tools.graph`),
publish /mission/start in the lab, inject the scenario's ``kill_node`` faults, respawn what the
scenario's ``respawn`` list names, and stop everything at the end of the mission, on Ctrl-C or
when a node fails. The exit status is 0 only when the mission ended normally and every node
stopped without SIGKILL.
"""

import argparse
import datetime
import json
import os
from pathlib import Path
import signal
import sys
import time
from typing import Any

from uav_tactics_tools.launcher import (command_line, COMPOSE_MODES, default_root, LaunchError,
                                        LaunchOptions, network_environment, parse_only,
                                        prepare_run, respawn_enabled, RunPlan)

__all__ = ['build_parser', 'main']

MAX_RESTARTS = 5
EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG = 2
EXIT_INTERRUPTED = 130


def build_parser(lab: bool) -> argparse.ArgumentParser:
    """Return the argument parser of launch_sim.py (``lab=False``) or launch_lab.py."""
    what = 'the lab (one qball_driver per UAV)' if lab else 'the simulation (one sim node)'
    p = argparse.ArgumentParser(
        prog='launch_lab.py' if lab else 'launch_sim.py',
        description=f'Start every node of a scenario on {what}, each in its own process '
                    '(or, with --compose, several nodes per process).')
    p.add_argument('--scenario', default='paper_lab' if lab else 'paper_sim',
                   help='scenario name (config/scenarios/<name>.yaml) or path')
    p.add_argument('--uavs', type=int, default=None, help='scale the line abreast to N UAVs')
    p.add_argument('--duration', type=float, default=None,
                   help="mission duration [s] (default: the scenario's)")
    if not lab:
        p.add_argument('--speed', type=float, default=None,
                       help='free running at this factor of real time (default: lockstep)')
    else:
        p.add_argument('--lab-config', type=Path, default=None,
                       help='lab file (default config/lab.yaml, with --hil config/lab_hil.yaml)')
        p.add_argument('--hil', action='store_true',
                       help='run against fake_motive and one fake_gumstix per UAV on 127.0.0.1')
    p.add_argument('--authenticate', action=argparse.BooleanOptionalAction, default=None,
                   help='sign and require HMAC tags on target packets (docs/security.md; '
                        'default: on in the lab, off in the sim)')
    p.add_argument('--keys', type=Path, default=None, metavar='FILE',
                   help="key file of target packet authentication (default: the lab's "
                        'config/keys/lab_keys.yaml; with --hil or in the sim a new run key '
                        'file <run>/keys.yaml)')
    p.add_argument('--record', type=Path, default=None, metavar='DIR',
                   help='record every topic into the rosbag2 bag DIR (must not exist)')
    p.add_argument('--split-s', type=float, default=10.0,
                   help='close a bag file every SPLIT_S seconds of wall time [s]')
    p.add_argument('--compose', choices=COMPOSE_MODES, default='none',
                   help='processes: none (every node its own, the default), uav (per UAV one '
                        'process with its mpc_controller and tactic_decision), all (one '
                        'process with ' + ('every controller and decision node; each '
                                           'qball_driver keeps its own' if lab else
                                           'the sim and every controller and decision node')
                        + ', and the recorder unless --no-compose-recorder); one executor per '
                        'process')
    p.add_argument('--compose-recorder', action=argparse.BooleanOptionalAction, default=None,
                   help='the recorder joins the --compose all process (the default with '
                        '--compose all: a recorder of its own lost messages of a composed '
                        'graph on a loaded machine)')
    p.add_argument('--compose-executor', choices=('lean', 'single'), default='lean',
                   help="executor of a shared process: lean (the default; rclpy's "
                        'SingleThreadedExecutor off the hot path) or single (the plain one)')
    p.add_argument('--only', default=None,
                   help='start only these groups, e.g. uav2,uav3 (groups: uav<i>, recorder, '
                        + ('mission, fake_motive' if lab else 'sim') + ')')
    p.add_argument('--run-dir', type=Path, default=None,
                   help='run folder for params.yaml, scenario.yaml, logs/ (default '
                        'runs/<scenario>-<time>)')
    p.add_argument('--dry-run', action='store_true',
                   help='validate, write params.yaml and print the command lines; start nothing')
    p.add_argument('--startup-timeout', type=float, default=60.0,
                   help='fail when the graph is not up after this many seconds [s]')
    p.add_argument('--stall-timeout', type=float, default=60.0,
                   help='fail when sim time does not advance for this long once up [s]')
    p.add_argument('--grace', type=float, default=5.0,
                   help='grace period of each stop stage (SIGINT, SIGTERM) [s]')
    p.add_argument('--quiet', action='store_true',
                   help="do not echo the nodes' output (it still goes to logs/)")
    return p


def _options(args: argparse.Namespace, lab: bool, root: Path) -> LaunchOptions:
    run_dir = args.run_dir
    if run_dir is None:
        stamp = datetime.datetime.now().strftime('%Y%m%d-%H%M%S')
        run_dir = root / 'runs' / f'{Path(args.scenario).stem}-{stamp}'
    return LaunchOptions(
        scenario=args.scenario, run_dir=run_dir, uavs=args.uavs, duration_s=args.duration,
        speed=None if lab else args.speed, record_dir=args.record,
        only=parse_only(args.only), lab=lab, hil=bool(getattr(args, 'hil', False)),
        lab_config=getattr(args, 'lab_config', None), split_s=args.split_s,
        authenticate=args.authenticate, keys_file=args.keys, compose=args.compose,
        compose_recorder=args.compose_recorder, compose_executor=args.compose_executor)


def _kill_faults(plan: RunPlan) -> list[dict[str, Any]]:
    out = []
    for f in plan.scenario.faults:
        if f.kind != 'kill_node':
            continue
        node = str(f.value('node', 'mpc_controller'))
        ids = f.uav_ids or plan.scenario.uav_ids
        out.append({'start_s': f.start_s, 'keys': [f'uav{i}/{node}' for i in ids],
                    'done': False})
    return out


def _send_hil(payload: bytes) -> None:
    """Send a control datagram to fake_motive's pose port (127.0.0.1 only)."""
    import socket
    from uav_tactics_tools.launcher import HIL_POSE_PORT
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.sendto(payload, ('127.0.0.1', HIL_POSE_PORT))


def main(argv: list[str] | None = None, lab: bool = False) -> int:
    """Run a launcher; return its exit status."""
    args = build_parser(lab).parse_args(argv)
    root = default_root()
    try:
        plan = prepare_run(_options(args, lab, root), root)
    except LaunchError as exc:
        print(f'launch: error: {exc}', file=sys.stderr)
        return EXIT_CONFIG
    if args.dry_run:
        print(f'# run folder: {plan.run_dir}')
        print(f'# params: {plan.params_file}')
        if plan.compose != 'none':
            print(f'# compose: {plan.compose}: ' + '; '.join(
                f'{p.key} = {", ".join(m.fqn for m in p.members)}'
                for p in plan.processes if p.members))
        for n in plan.processes:
            print(' '.join(command_line(n, plan.params_file)))
        return EXIT_OK
    try:
        env = network_environment(root)
    except LaunchError as exc:
        print(f'launch: error: {exc}', file=sys.stderr)
        return EXIT_CONFIG
    for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION'):
        os.environ[k] = env[k]
    return _run(plan, env, args)


def _run(plan: RunPlan, env: dict[str, str], args: argparse.Namespace) -> int:
    from uav_tactics_tools.graph import graph_expectations, GraphProbe
    from uav_tactics_tools.supervisor import Supervisor

    stop_request: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop_request.append(signum)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    sup = Supervisor(env, plan.run_dir / 'logs', state_file=plan.run_dir / 'processes.json',
                     quiet=args.quiet)
    sup.say(f'run folder {plan.run_dir}; ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]} '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE={env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}; '
            + ('lockstep' if plan.lockstep else 'free running')
            + f'; {len(plan.processes)} processes (--compose {plan.compose})')
    sim_key = plan.sim_key
    t0 = time.monotonic()
    probe = None
    outcome = 'interrupted'
    failures: list[str] = []
    up_at: float | None = None
    mission_t0: float | None = None
    sim_end = 0.0
    events: list[dict[str, Any]] = []
    faults = _kill_faults(plan)
    hil_events = [{'start_s': t, 'payload': payload, 'done': False}
                  for t, payload in plan.hil_events]
    respawn = plan.scenario.respawn
    recording_stopped = ''
    try:
        probe = GraphProbe(graph_expectations(plan.nodes, plan.scenario.uav_ids),
                           publish_mission_start=plan.publish_mission_start)
        for n in plan.processes:
            sup.start(n.key, command_line(n, plan.params_file),
                      respawn=respawn_enabled(n, respawn))
        last_missing: list[str] = []
        last_report = time.monotonic()
        last_clock = (0.0, time.monotonic())
        while True:
            probe.spin_once(0.05)
            now = time.monotonic()
            if stop_request:
                sup.say(f'signal {signal.Signals(stop_request[0]).name}: stopping')
                outcome = 'interrupted'
                break
            ended = False
            for child, code in sup.poll():
                if sim_key and child.key == sim_key and code == 0:
                    sup.say(f'{"sim" if sim_key == "sim" else sim_key + " (with the sim)"} '
                            'exited 0: end of the mission')
                    outcome, ended = 'mission_end', True
                    continue
                if child.respawn and child.restarts < MAX_RESTARTS:
                    sup.say(f'{child.key} exited with {code}: respawning '
                            f'({child.restarts + 1}/{MAX_RESTARTS})')
                    sup.respawn(child)
                    events.append({'t_s': probe.sim_time_s if plan.use_sim_time else None,
                                   'wall_s': now - t0, 'event': 'respawn', 'node': child.key})
                    continue
                failures.append(f'{child.key} exited with {code}')
                sup.say(f'{child.key} exited with {code}: a failure, stopping the run')
                outcome, ended = 'node_failed', True
            if ended:
                break
            if up_at is None:
                missing = probe.missing()
                if not missing:
                    up_at = now - t0
                    sup.say(f'graph up after {up_at:.2f} s (every node seen, every expected '
                            'topic matched)')
                    if plan.publish_mission_start:
                        mission_t0 = probe.publish_mission_start()
                        sup.say('published /mission/start')
                    last_clock = (probe.sim_time_s, now)
                elif now - t0 > args.startup_timeout:
                    failures.append('graph not up: ' + '; '.join(missing))
                    sup.say(f'graph not up after {args.startup_timeout:g} s; missing: '
                            + '; '.join(missing))
                    outcome = 'startup_timeout'
                    break
                elif missing != last_missing and now - last_report > 5.0:
                    sup.say('waiting for: ' + '; '.join(missing[:6])
                            + (' ...' if len(missing) > 6 else ''))
                    last_missing, last_report = missing, now
            mission_s = (probe.sim_time_s if plan.use_sim_time
                         else (probe.node.get_clock().now().nanoseconds * 1e-9 - mission_t0
                               if mission_t0 is not None else 0.0))
            sim_end = max(sim_end, mission_s)
            started = probe.clock_seen if plan.use_sim_time else mission_t0 is not None
            for f in faults:
                if started and not f['done'] and mission_s >= f['start_s']:
                    f['done'] = True
                    for key in f['keys']:
                        if key in sup.children:
                            sup.say(f'fault kill_node at t = {mission_s:.2f} s: SIGKILL {key}')
                            sup.kill(key)
                            events.append({'t_s': mission_s, 'wall_s': now - t0,
                                           'event': 'kill', 'node': key})
            for ev in hil_events:
                if started and not ev['done'] and mission_s >= ev['start_s']:
                    ev['done'] = True
                    _send_hil(ev['payload'])
                    sup.say(f'HIL at t = {mission_s:.2f} s: fake_motive {ev["payload"].decode()}')
            if probe.recording_stopped and not recording_stopped:
                recording_stopped = probe.recording_stopped
                sup.say(f'the recorder stopped recording ({recording_stopped}): the mission goes '
                        'on, the bag keeps its closed files, and the run will end as FAILED')
            if plan.use_sim_time and up_at is not None:
                if probe.sim_time_s > last_clock[0]:
                    last_clock = (probe.sim_time_s, now)
                elif now - last_clock[1] > args.stall_timeout:
                    failures.append(f'sim time stalled at {probe.sim_time_s:.2f} s')
                    sup.say(f'sim time stalled at {probe.sim_time_s:.2f} s for '
                            f'{args.stall_timeout:g} s: stopping')
                    outcome = 'stalled'
                    break
            if (sim_key not in sup.children or not plan.use_sim_time) and up_at is not None \
                    and mission_s >= plan.duration_s:
                sup.say(f'mission time {mission_s:.2f} s reached the duration: end of the '
                        'mission')
                outcome = 'mission_end'
                break
    except LaunchError as exc:
        failures.append(str(exc))
        outcome = 'error'
    finally:
        killed = sup.stop_all(args.grace, last=('recorder',))
        for key in killed:
            failures.append(f'{key} needed SIGKILL')
        if probe is not None:
            recording_stopped = recording_stopped or probe.recording_stopped
            probe.close()
    if recording_stopped:
        failures.append(f'recording stopped: {recording_stopped} (the bag keeps its closed files)')
    wall = time.monotonic() - t0
    times = os.times()  # the children were waited for: their CPU time is in
    ok = outcome == 'mission_end' and not failures
    summary = {'outcome': outcome, 'ok': ok, 'failures': failures, 'graph_up_s': up_at,
               'compose': plan.compose, 'processes': len(plan.processes),
               'cpu_s': {'nodes': times.children_user + times.children_system,
                         'launcher': times.user + times.system},
               'wall_s': wall, 'mission_s': sim_end,
               'speed': (sim_end / (wall - (up_at or 0.0))) if wall > (up_at or 0.0) else None,
               'recording_stopped': recording_stopped or None,
               'restarts': {c.key: c.restarts for c in sup.children.values() if c.restarts},
               'events': events}
    (plan.run_dir / 'launch.json').write_text(json.dumps(summary, indent=1), encoding='utf-8')
    speed = summary['speed']
    sup.say(f'{outcome}: {"ok" if ok else "FAILED"}; mission {sim_end:.1f} s in {wall:.1f} s '
            f'of wall time' + (f' ({speed:.2f}x real time once up)' if speed else '')
            + ''.join(f'\n[launcher]   failure: {f}' for f in failures))
    if outcome == 'interrupted':
        return EXIT_INTERRUPTED
    return EXIT_OK if ok else EXIT_FAILED
