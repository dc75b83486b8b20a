#!/usr/bin/env python3
"""
Run the fault-injection campaign (config/scenarios/fault_*.yaml) and write its table.

Usage: scripts/fault_campaign.py [NAME ...] [--short] [--out DIR] [--table FILE]
[--hil | --hil-only].
Each scenario runs through the launcher (one at a time, in its own process), records a bag, is
judged from the bag (uav_tactics_tools.faults.analyse) into ``<out>/<name>/fault.json``, and the
table of every judged run is written to ``--table`` (default docs/fault_campaign.md). ``--short``
runs the CI window of each scenario (SHORT_S below) and skips its ``full_only`` criteria. HIL
scenarios (a ``gumstix_drop`` fault) run on launch_lab.py --hil; ``--hil`` runs the sim-tier
scenarios on the HIL emulators too, ``--hil-only`` on the HIL emulators only (HIL_TIER lists the
HIL-tier scenarios, all in the lab geometry). Exits 0 only when every run passes.
"""

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import time

from uav_tactics_control.scenario import load_scenario
from uav_tactics_tools.fault_hil import start_gumstix_faults
from uav_tactics_tools.faults import (analyse, fallback_rulebase, is_hil, load_outcome,
                                      prepare_fault_run, scenario_names, write_table)
from uav_tactics_tools.launcher import (default_root, LaunchError, LaunchOptions,
                                        network_environment)
import yaml

# The CI window of each scenario [s of sim time]: long enough for the fault, its recovery and
# the checks; the scenario's own duration_s is the full run.
SHORT_S = {
    'fault_mocap_formation_0p5s': 30.0,
    'fault_mocap_formation_3s': 30.0,
    'fault_mocap_encirclement_0p5s': 30.0,
    'fault_mocap_encirclement_3s': 30.0,
    'fault_mocap_all_2s': 30.0,
    'fault_packets_loss_delay': 30.0,
    'fault_kill_decision': 30.0,
    'fault_kill_controller': 30.0,
    'fault_solver_failure': 30.0,
    'fault_fleeing_target': 45.0,
}

# The HIL tier (full runs only, launch_lab.py --hil, real time): the Gumstix link drop and the
# fault_hil_* scenarios, faults in the lab geometry of paper_lab (the lab drivers clamp every
# setpoint to the 5 m x 3 m lab arena, so the sim-tier scenarios, tens of metres long, cannot
# fly there). A mocap dropout becomes fake_motive ``CTL untrack`` / ``CTL track`` of the UAVs'
# rigid bodies (uav_tactics_tools.faults), a kill is the launcher's SIGKILL and respawn.
HIL_TIER = (
    'fault_gumstix_drop',
    'fault_hil_kill_controller',
    'fault_hil_mocap_all_2s',
    'fault_hil_mocap_encirclement_0p5s',
)

HEADER = (
    'Every fault of issue 7 item 1 as a scenario file (`config/scenarios/fault_*.yaml`, each '
    'starting in the phase it tests), run through the launcher and judged from its bag by '
    '`scripts/uav_tactics_tools/faults.py`: every setpoint finite and inside the setpoint box, '
    'no two UAVs closer than 0.6 m, the failsafe engaging within one inner-loop tick of the '
    '0.1 s odometry timeout and ending by itself when data returns (ControllerState), the '
    "fault's own expected outcome, and the scenario's criteria outside the window from the "
    "fault's start to 30 s after its recovery. Tiers: `sim-short` is the CI window "
    '(`./scripts/test`, `test/test_faults.py`), `sim-full` and `hil-full` the full runs '
    '(`./scripts/test --full`): every sim-tier fault runs in full on the sim (lockstep, '
    'deterministic) and on the HIL emulators (`launch_lab.py --hil`: fake_motive, qball_driver '
    'and fake_gumstix per UAV on 127.0.0.1, real time, so load sensitive; a mocap dropout is '
    "fake_motive's `CTL untrack` / `CTL track`, judged on the odometry gap it makes, and the "
    "failsafe's end is bounded from the returning pose's arrival; composed, `--compose all`, "
    'except where a node is killed: a process per node saturates the 2 cores), the '
    'Gumstix link drop on the HIL emulators only. In lockstep the sim waits for a dropped-out '
    "controller's answers from the first tick past its 0.1 s odometry timeout on, so the "
    'failsafe tick is fixed by the stamps even when every mocap is lost. Regenerate: '
    '`scripts/fault_campaign.py [--short] [--hil | --hil-only]` (runs and writes this file), '
    'or `scripts/fault_campaign.py --collect RUN_DIR...`.')


def _scenario_copy(root: Path, name: str, folder: Path) -> Path:
    """Copy the scenario, with a stand-in rule base while config/rulebase.yaml is missing."""
    src = root / 'config' / 'scenarios' / f'{name}.yaml'
    if not src.exists():
        src = Path(name)
    data = yaml.safe_load(src.read_text(encoding='utf-8'))
    rulebase = data.get('decision', {}).get('rulebase', 'config/rulebase.yaml')
    if not (root / rulebase).exists() and not Path(rulebase).is_absolute():
        data.setdefault('decision', {})['rulebase'] = str(fallback_rulebase(folder))
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / f'{data["name"]}.yaml'
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding='utf-8')
    return out


def _shifted_lab_config(root: Path, offset: int, folder: Path) -> Path:
    """
    Write config/lab_hil.yaml with every loopback port shifted by ``offset`` and return it.

    Also shifts, in this process, fake_motive's pose port and the Gumstix proxies' base port,
    so that two HIL runs can share one host (--hil-port-offset).
    """
    from uav_tactics_tools import fault_hil, launcher
    data = yaml.safe_load((root / 'config' / 'lab_hil.yaml').read_text(encoding='utf-8'))
    shared = data['qball_driver']
    for key in ('natnet_command_port', 'natnet_data_port'):
        shared[key] = int(shared[key]) + offset
    for uav in data['uavs']:
        base, port = str(uav['gumstix_uri']).rsplit(':', 1)
        uav['gumstix_uri'] = f'{base}:{int(port) + offset}'
    launcher.HIL_POSE_PORT += offset
    fault_hil.PROXY_BASE_PORT += offset
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / 'lab_hil.yaml'
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding='utf-8')
    return path


def hil_compose(scenario_file: Path) -> str:
    """
    Return the ``--compose`` of a HIL run: ``all``, or ``none`` if the scenario kills a node.

    On this 2-core host the HIL emulators share the cores with the lab graph: with a process
    per node a paper_lab HIL run used 1.86 of the 2 cores (127 CPU-s in 68 s), and the
    real-time timing it is judged on suffered (timer ticks 30 ms late, 0.1 s gaps in a
    controller's odometry); composed (mpc_controller, tactic_decision and the recorder in one
    process, qball_driver and the emulators apart) it used 1.08 (70 CPU-s in 65 s). A kill
    fault needs the killed node in a process of its own (the launcher refuses it composed).
    """
    sc = load_scenario(scenario_file)
    return 'none' if any(f.kind == 'kill_node' for f in sc.faults) else 'all'


def run_one(name: str, out: Path, short: bool, hil: bool, port_offset: int = 0) -> int:
    """Run and judge one scenario in this process; return 0 when it passes."""
    from uav_tactics_tools import runner
    root = default_root()
    run_dir = out / Path(name).stem
    if run_dir.exists():
        raise SystemExit(f'fault_campaign: {run_dir} exists (runs are never overwritten)')
    scen = _scenario_copy(root, name, out / '_scenarios' / Path(name).stem)
    duration = SHORT_S.get(name) if short else None
    lab_config = (_shifted_lab_config(root, port_offset, out / '_scenarios' / Path(name).stem)
                  if hil and port_offset else None)
    options = LaunchOptions(scenario=str(scen), run_dir=run_dir, duration_s=duration,
                            record_dir=run_dir / 'bag', lab=hil, hil=hil,
                            lab_config=lab_config, compose=hil_compose(scen) if hil else 'none')
    try:
        plan = prepare_fault_run(options, root)
        env = network_environment(root)
    except LaunchError as exc:
        print(f'fault_campaign: error: {exc}', file=sys.stderr)
        return 2
    for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION'):
        os.environ[k] = env[k]
    args = argparse.Namespace(startup_timeout=60.0, stall_timeout=60.0, grace=5.0, quiet=True)
    t0 = time.monotonic()
    drops_file = run_dir / 'gumstix_drops.json'
    drops = json.loads(drops_file.read_text(encoding='utf-8')) if drops_file.exists() else []
    stop = start_gumstix_faults(drops, run_dir) if drops else None
    try:
        runner._run(plan, env, args)
    finally:
        if stop is not None:
            stop.set()
            time.sleep(0.5)
    summary = json.loads((run_dir / 'launch.json').read_text(encoding='utf-8'))
    try:
        outcome = analyse(run_dir / 'bag', summary, root, short=short, lab=hil)
    except Exception as exc:  # noqa: B902 (an unreadable bag is a failed run, reported)
        print(f'fault_campaign: {name}: the bag cannot be judged: {exc!r}', file=sys.stderr)
        doc = {'scenario': Path(name).stem, 'description': str(exc), 'passed': False,
               'mission_s': summary.get('mission_s', 0.0), 'window_s': None,
               'time_to_failsafe_s': None, 'time_to_recover_s': None,
               'min_separation_m': None, 'criteria': [], 'skipped_criteria': [],
               'checks': [{'name': 'bag_readable', 'passed': False, 'detail': repr(exc)}]}
        doc['tier'] = ('hil' if hil else 'sim') + ('-short' if short else '-full')
        (run_dir / 'fault.json').write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
        return 1
    doc = outcome.as_json()
    doc['tier'] = ('hil' if hil else 'sim') + ('-short' if short else '-full')
    doc['wall_s'] = time.monotonic() - t0
    (run_dir / 'fault.json').write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    print(f'{name}: {"pass" if outcome.passed else "FAIL"} in {doc["wall_s"]:.1f} s')
    for c in outcome.checks:
        print(f'  {"ok  " if c.passed else "FAIL"} {c.name}: {c.detail}')
    for c in outcome.criteria:
        print(f'  {"ok  " if c.passed else "FAIL"} {c.criterion_id}: {c.value:.4g} {c.op} '
              f'{c.bound:g} {c.unit} {c.note}')
    return 0 if outcome.passed else 1


def main(argv: list[str]) -> int:
    """Run the campaign; return its exit status."""
    root = default_root()
    p = argparse.ArgumentParser(prog='fault_campaign.py', description=__doc__.splitlines()[1])
    p.add_argument('names', nargs='*', help='fault scenarios (default: every fault_*.yaml)')
    p.add_argument('--short', action='store_true', help='the CI windows (SHORT_S)')
    tier = p.add_mutually_exclusive_group()
    tier.add_argument('--hil', action='store_true',
                      help='run the sim-tier scenarios on the HIL emulators as well')
    tier.add_argument('--hil-only', action='store_true',
                      help='run every scenario on the HIL emulators only')
    p.add_argument('--out', type=Path, default=None,
                   help='campaign folder (default runs/faults-<time>)')
    p.add_argument('--table', type=Path, default=root / 'docs' / 'fault_campaign.md',
                   help='where to write the table (markdown)')
    p.add_argument('--collect', type=Path, nargs='+', default=None, metavar='DIR',
                   help='run nothing: write the table from the fault.json files under DIR...')
    p.add_argument('--notes', type=Path, default=None, metavar='FILE',
                   help='with --collect: markdown appended to the table (how and under what load '
                   'the runs were measured)')
    p.add_argument('--hil-port-offset', type=int, default=0, metavar='N',
                   help='shift every loopback port of the HIL emulators by N (two HIL runs on '
                   'one host)')
    p.add_argument('--one', action='store_true', help=argparse.SUPPRESS)
    p.add_argument('--one-hil', action='store_true', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    out = (args.out or root / 'runs' / time.strftime('faults-%Y%m%d-%H%M%S')).resolve()
    if args.collect:
        found = sorted(f for d in args.collect for f in Path(d).glob('**/fault.json'))
        docs = [load_outcome(f) for f in found]
        docs.sort(key=lambda d: (d['scenario'], d['tier']))
        text = write_table(docs, args.table, header=HEADER)
        if args.notes is not None:
            notes = args.notes.read_text(encoding='utf-8').strip()
            args.table.write_text(f'{text}\n## Measurements\n\n{notes}\n', encoding='utf-8')
        print(f'fault_campaign: wrote {args.table} from {len(docs)} runs')
        return 0 if docs and all(d['passed'] for d in docs) else 1
    if args.one:
        return run_one(args.names[0], out, args.short, args.one_hil, args.hil_port_offset)
    names = args.names or scenario_names(root)
    jobs = []
    for name in names:
        path = root / 'config' / 'scenarios' / f'{name}.yaml'
        hil_only = path.exists() and is_hil(path)
        if not hil_only and not args.hil_only:
            jobs.append((name, False))
        if (hil_only and not args.short) or args.hil or args.hil_only:
            jobs.append((name, True))  # the CI windows (--short alone) are on the sim only
    status = 0
    docs = []
    for name, hil in jobs:
        sub = out / ('hil' if hil else 'sim')
        cmd = [sys.executable, str(Path(__file__).resolve()), '--one', name, '--out', str(sub)]
        cmd += ['--short'] if args.short else []
        cmd += ['--one-hil', '--hil-port-offset', str(args.hil_port_offset)] if hil else []
        rc = subprocess.call(cmd)
        status = status or rc
        fj = sub / Path(name).stem / 'fault.json'
        if fj.exists():
            docs.append(load_outcome(fj))
        else:
            status = status or 1
            print(f'fault_campaign: {name}: no fault.json (the run failed to start)')
    if docs:
        write_table(docs, args.table, header=HEADER)
        print(f'fault_campaign: wrote {args.table}')
    return status


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
