"""
Plan a run of the uav_tactics graph: which nodes, their command lines and parameters.

Pure module (no rclpy, no processes): ``scripts/launch_sim.py`` and ``scripts/launch_lab.py``
call :func:`prepare_run`, which validates every configuration (scenario, parameter files, lab
file, executables) before anything starts, writes ``<run>/scenario.yaml`` (the scenario as
resolved by ``--uavs`` and ``--duration``) and ``<run>/params.yaml`` (every resolved per-node
parameter), and returns the :class:`NodeSpec` list whose :func:`command_line` is exactly what
launch_ros would build (docs/helpers/GRAPH.md "Command lines"). With ``--compose uav`` or
``--compose all`` (:func:`compose_processes`) several nodes share one process
(``compose_host.py``, one executor); ``RunPlan.processes`` is what the supervisor starts, and
every node keeps its own section of params.yaml and its own ``--ros-args``.
"""

import dataclasses
import math
import os
from pathlib import Path
import re
import subprocess
import sys
from typing import Any, Iterable

from uav_tactics_control.scenario import (load_scenario, Scenario, scenario_from_dict,
                                          ScenarioError)
from uav_tactics_decision.auth import AuthError, load_keys, make_key_file
import yaml

__all__ = [
    'COMPOSE_MODES',
    'LaunchError',
    'LaunchOptions',
    'NodeSpec',
    'RunPlan',
    'command_line',
    'compose_processes',
    'default_root',
    'network_environment',
    'params_document',
    'parse_only',
    'prepare_run',
    'respawn_enabled',
]

DEFAULT_SPLIT_S = 10.0
COMPOSE_MODES = ('none', 'uav', 'all')
COMPOSE_EXECUTORS = ('lean', 'single')
LAB_FILE_VERSION = 1
# fake_motive's pose port (fake_gumstix -> fake_motive), 127.0.0.1 only.
HIL_POSE_PORT = 11520


class LaunchError(ValueError):
    """A run cannot be started; the message names the file, option or key at fault."""


def default_root() -> Path:
    """Return the workspace root (UAV_TACTICS_ROOT, else the checkout that holds this file)."""
    env = os.environ.get('UAV_TACTICS_ROOT')
    if env:
        return Path(env).resolve()
    return Path(__file__).resolve().parents[2]


@dataclasses.dataclass(frozen=True)
class LaunchOptions:
    """The command-line options of a launcher, after parsing."""

    scenario: str
    run_dir: Path
    uavs: int | None = None
    duration_s: float | None = None
    speed: float | None = None
    record_dir: Path | None = None
    only: tuple[str, ...] = ()
    lab: bool = False
    hil: bool = False
    lab_config: Path | None = None
    split_s: float = DEFAULT_SPLIT_S
    authenticate: bool | None = None
    """Target packet authentication; None: on in the lab (and HIL), off in the sim."""
    keys_file: Path | None = None
    """Key file; None: ``config/keys/lab_keys.yaml`` in the lab, a new run key file otherwise."""
    compose: str = 'none'
    """Processes: ``none`` (one per node), ``uav`` (one per UAV), ``all`` (one for the graph)."""
    compose_recorder: bool | None = None
    """The recorder joins the graph's process; None: yes with ``compose='all'`` (the bag is
    complete: a recorder of its own lost 4-10% of the messages of a composed graph on a loaded
    machine), never otherwise."""
    compose_executor: str = 'lean'
    """The executor of a compose host (``lean`` or ``single``, see compose_host.py)."""


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """
    One process of the graph.

    ``executable`` is an absolute path; ``prefix`` is what runs it (empty for a console script,
    ``[python]`` for a script of ``scripts/``); ``config_files`` are the node owner's parameter
    files (``--params-file`` before the run's own ``params.yaml``); ``params`` the resolved
    values written into ``params.yaml`` under :attr:`fqn`.
    """

    name: str
    namespace: str
    package: str
    executable: Path
    config_files: tuple[Path, ...] = ()
    params: tuple[tuple[str, Any], ...] = ()
    prefix: tuple[str, ...] = ()
    extra_args: tuple[str, ...] = ()
    group: str = ''
    ros: bool = True
    members: tuple['NodeSpec', ...] = ()
    """A compose host (``--compose``): the nodes it hosts; empty for a node's own process."""

    @property
    def fqn(self) -> str:
        """Return the fully qualified node name (``/uav1/mpc_controller``, ``/sim``)."""
        return f'{self.namespace}/{self.name}' if self.namespace else f'/{self.name}'

    @property
    def key(self) -> str:
        """Return the short name used in log prefixes and log files (``uav1/mpc_controller``)."""
        return self.fqn.lstrip('/')

    def param(self, name: str, default: Any = None) -> Any:
        """Return the resolved parameter ``name`` (or ``default``)."""
        return dict(self.params).get(name, default)


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """What a launcher starts: the nodes, the files it wrote, and the run's settings."""

    scenario: Scenario
    scenario_file: Path
    params_file: Path
    run_dir: Path
    nodes: tuple[NodeSpec, ...]
    lockstep: bool
    use_sim_time: bool
    publish_mission_start: bool
    duration_s: float
    record_dir: Path | None
    hil_events: tuple[tuple[float, bytes], ...] = ()
    processes: tuple[NodeSpec, ...] = ()
    """What the supervisor starts: the nodes, or the compose hosts and the nodes left alone."""
    compose: str = 'none'

    @property
    def sim_key(self) -> str:
        """Return the key of the process that runs the sim (``''`` without a sim)."""
        for p in self.processes or self.nodes:
            if (p.name == 'sim' and not p.members) or any(m.name == 'sim' for m in p.members):
                return p.key
        return ''


def command_line(spec: NodeSpec, params_file: Path) -> list[str]:
    """
    Return the command line of one node, as launch_ros would build it.

    ``<exe> [args] --ros-args -r __ns:=<ns> -r __node:=<name> --params-file <config>...
    --params-file <run>/params.yaml`` (no ``__ns`` remap for a node in the root namespace).
    A compose host is ``<python> compose_host.py`` then, per hosted node, ``--node <name>`` and
    that node's own ``--ros-args ...`` part.
    """
    if spec.members:
        cmd = [*spec.prefix, str(spec.executable), *spec.extra_args]
        for m in spec.members:
            own = command_line(m, params_file)
            cmd += ['--node', m.name, *own[own.index('--ros-args'):]]
        return cmd
    if not spec.ros:
        return [*spec.prefix, str(spec.executable), *spec.extra_args]
    cmd = [*spec.prefix, str(spec.executable), *spec.extra_args, '--ros-args']
    if spec.namespace:
        cmd += ['-r', f'__ns:={spec.namespace}']
    cmd += ['-r', f'__node:={spec.name}']
    for f in spec.config_files:
        cmd += ['--params-file', str(f)]
    cmd += ['--params-file', str(params_file)]
    return cmd


def params_document(nodes: Iterable[NodeSpec]) -> dict[str, Any]:
    """Return the content of ``<run>/params.yaml``: ``{fqn: {ros__parameters: {...}}}``."""
    return {n.fqn: {'ros__parameters': dict(n.params)} for n in nodes if n.ros}


def parse_only(text: str | None) -> tuple[str, ...]:
    """Split ``--only uav2,uav3`` into ``('uav2', 'uav3')`` (empty: everything)."""
    if not text:
        return ()
    items = tuple(t.strip() for t in text.split(',') if t.strip())
    if not items:
        raise LaunchError(f'--only: no group named in {text!r}')
    return items


def respawn_enabled(spec: NodeSpec, respawn: Iterable[str]) -> bool:
    """
    Return True when the scenario's ``respawn`` list names this node.

    An entry is a fully qualified name (``/uav1/mpc_controller``), the same without the
    leading slash, or a bare node name (``mpc_controller``: every UAV's), or ``*`` (every node).
    A compose host is respawned (as a whole) when the list names any node it hosts.
    """
    respawn = list(respawn)
    if spec.members:
        return any(respawn_enabled(m, respawn) for m in spec.members)
    for entry in respawn:
        e = entry.strip()
        if e in ('*', spec.name, spec.fqn, spec.key):
            return True
    return False


def network_environment(root: Path, env: dict[str, str] | None = None) -> dict[str, str]:
    """
    Return ``env`` with the network defaults of ``scripts/ros_defaults.sh`` applied.

    The shell file is the single source of truth: it is sourced by bash and the values of
    ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_DOMAIN_ID and RMW_IMPLEMENTATION are read back. A value
    already exported in ``env`` wins (the file itself keeps exported values).
    """
    base = dict(os.environ if env is None else env)
    names = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION')
    script = root / 'scripts' / 'ros_defaults.sh'
    probe = f'. "{script}" && ' + ' && '.join(f'echo "${{{n}}}"' for n in names)
    try:
        out = subprocess.run(['bash', '-c', probe], env=base, capture_output=True, text=True,
                             check=True, timeout=10).stdout.splitlines()
    except (OSError, subprocess.SubprocessError) as exc:
        raise LaunchError(f'{script}: cannot read the network defaults: {exc}') from None
    if len(out) != len(names):
        raise LaunchError(f'{script}: expected {len(names)} values, got {out!r}')
    base.update(dict(zip(names, out)))
    return base


# ---- compose hosts (issue 6) ------------------------------------------------------------------

COMPOSABLE = ('sim', 'mpc_controller', 'tactic_decision', 'recorder')


def compose_processes(nodes: Iterable[NodeSpec], mode: str, root: Path,
                      recorder: bool = False, executor: str = 'lean') -> tuple[NodeSpec, ...]:
    """
    Group the nodes of a plan into the processes the supervisor starts.

    Parameters
    ----------
    nodes
        The plan's nodes, in start order.
    mode
        ``none``: every node its own process (as before). ``uav``: per UAV one host with that
        UAV's mpc_controller and tactic_decision. ``all``: one host ``graph`` with the sim and
        every mpc_controller and tactic_decision (and the recorder, with ``recorder``). A
        qball_driver, the HIL emulators and (unless ``recorder``) the recorder keep a process of
        their own.
    root
        Workspace root (the host is ``scripts/uav_tactics_tools/compose_host.py``).
    recorder
        With ``all``: the recorder joins the host.
    executor
        The hosts' executor (``--executor`` of compose_host.py).

    Returns
    -------
    tuple of NodeSpec
        The processes; a host has ``members`` and the key ``uav<i>`` or ``graph``, and starts
        where its first member would have started.

    """
    nodes = list(nodes)
    if mode not in COMPOSE_MODES:
        raise LaunchError(f'--compose must be one of {", ".join(COMPOSE_MODES)}, got {mode!r}')
    if executor not in COMPOSE_EXECUTORS:
        raise LaunchError(f'--compose-executor must be one of {", ".join(COMPOSE_EXECUTORS)}, '
                          f'got {executor!r}')
    if mode == 'none':
        return tuple(nodes)

    def host_of(n: NodeSpec) -> str:
        if not n.ros or n.name not in COMPOSABLE:
            return ''
        if n.name == 'recorder':
            return 'graph' if mode == 'all' and recorder else ''
        if n.name == 'sim':
            return 'graph' if mode == 'all' else ''
        return n.group if mode == 'uav' else 'graph'

    members: dict[str, list[NodeSpec]] = {}
    order: list[Any] = []
    for n in nodes:
        h = host_of(n)
        if not h:
            order.append(n)
            continue
        if h not in members:
            members[h] = []
            order.append(h)
        members[h].append(n)
    out = []
    exe = root / 'scripts' / 'uav_tactics_tools' / 'compose_host.py'
    for item in order:
        if isinstance(item, NodeSpec):
            out.append(item)
        elif len(members[item]) == 1:  # nothing to share (e.g. --only sim with --compose all)
            out.append(members[item][0])
        else:
            out.append(NodeSpec(name=item, namespace='', package='scripts', executable=exe,
                                prefix=(sys.executable,), group=item,
                                extra_args=() if executor == 'lean' else ('--executor', executor),
                                members=tuple(members[item])))
    return tuple(out)


def _check_compose(processes: Iterable[NodeSpec], scenario: Scenario, mode: str) -> None:
    """Refuse what a shared process cannot do: kill one of its nodes, respawn the sim's host."""
    hosted = {m.key: p for p in processes for m in p.members}
    for f in scenario.faults:
        if f.kind != 'kill_node':
            continue
        node = str(f.value('node', 'mpc_controller'))
        for i in f.uav_ids or scenario.uav_ids:
            if f'uav{i}/{node}' in hosted:
                raise LaunchError(
                    f'--compose {mode}: the scenario {scenario.name!r} kills /uav{i}/{node} '
                    f'(fault kill_node at {f.start_s:g} s), but that node shares the process '
                    f'{hosted[f"uav{i}/{node}"].key!r} with others; run it with --compose none')
    for p in processes:
        if any(m.name == 'sim' for m in p.members):
            named = [m.fqn for m in p.members if respawn_enabled(m, scenario.respawn)]
            if named:
                raise LaunchError(
                    f'--compose {mode}: the scenario {scenario.name!r} respawns '
                    f'{", ".join(named)}, but a respawn of the process {p.key!r} would restart '
                    'the sim and the mission; run it with --compose uav or none')


# ---- validation --------------------------------------------------------------------------------

def _check_params_file(path: Path) -> None:
    """Check that ``path`` is a ROS-parameter-shaped YAML file (``<node>: ros__parameters``)."""
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as exc:
        raise LaunchError(f'{path}: cannot read the parameter file: {exc.strerror}') from None
    except yaml.YAMLError as exc:
        raise LaunchError(f'{path}: not valid YAML: {exc}') from None
    if not isinstance(data, dict) or not data:
        raise LaunchError(f'{path}: a parameter file must map node names to ros__parameters')
    for node, body in data.items():
        if not isinstance(body, dict) or set(body) != {'ros__parameters'}:
            raise LaunchError(f'{path}: key {node!r}: must hold exactly "ros__parameters"')
        if not isinstance(body['ros__parameters'], dict):
            raise LaunchError(f'{path}: key {node}.ros__parameters: must be a mapping')
        for key, value in body['ros__parameters'].items():
            if isinstance(value, float) and not math.isfinite(value):
                raise LaunchError(f'{path}: key {node}.ros__parameters.{key}: not finite')


def _check_executable(spec: NodeSpec) -> None:
    if not spec.executable.is_file():
        raise LaunchError(f'{spec.fqn}: executable {spec.executable} does not exist '
                          '(run scripts/setup)')
    if not spec.prefix and not os.access(spec.executable, os.X_OK):
        raise LaunchError(f'{spec.fqn}: {spec.executable} is not executable')


def _resolve_scenario(options: LaunchOptions, root: Path) -> tuple[Scenario, dict[str, Any]]:
    """Load the scenario, apply ``--uavs`` and ``--duration``; return it and its document."""
    from uav_tactics_control.scenario import find_scenario
    try:
        path = find_scenario(options.scenario, root)
        scenario = load_scenario(path)
        document = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except ScenarioError as exc:
        raise LaunchError(str(exc)) from None
    if options.uavs is not None:
        try:
            scaled = scenario.with_uav_count(options.uavs)
        except ScenarioError as exc:
            raise LaunchError(str(exc)) from None
        old = {int(u['id']): u for u in document['uavs']}
        uavs = []
        for u in scaled.uavs:
            entry = dict(old.get(u.uav_id, {}))
            entry.update({'id': u.uav_id, 'initial_m': list(u.initial_m),
                          'slot_m': list(u.slot_m)})
            uavs.append(entry)
        document['uavs'] = uavs
    if options.duration_s is not None:
        if not (options.duration_s > 0.0 and math.isfinite(options.duration_s)):
            raise LaunchError(f'--duration must be > 0 s, got {options.duration_s}')
        document['duration_s'] = float(options.duration_s)
    rulebase = document.get('decision', {}).get('rulebase', 'config/rulebase.yaml')
    if not Path(rulebase).is_absolute():
        document.setdefault('decision', {})['rulebase'] = str(root / rulebase)
    try:
        scenario = scenario_from_dict(document, str(path))
    except ScenarioError as exc:
        raise LaunchError(str(exc)) from None
    return scenario, document


def _check_only(only: tuple[str, ...], allowed: set[str]) -> None:
    for token in only:
        if token not in allowed:
            raise LaunchError(f'--only: unknown group {token!r} (known: '
                              f'{", ".join(sorted(allowed))})')


# ---- lab configuration -------------------------------------------------------------------------

def load_lab_config(path: Path, uav_ids: Iterable[int]) -> dict[str, Any]:
    """
    Read a lab file (``config/lab.yaml``, ``config/lab_hil.yaml``) into per-UAV driver values.

    Shape (every key of ``qball_driver`` and of a UAV entry becomes a qball_driver parameter of
    that UAV; ``target_rigid_body_ids`` goes to the driver of ``target_driver_uav``)::

        format_version: 1
        qball_driver: {natnet_server_address: 127.0.0.1, natnet_command_port: 11510, ...}
        uavs:
          - {id: 1, rigid_body_id: 1, gumstix_uri: 'tcpip://127.0.0.1:18101',
             gumstix_role: client}
        target_rigid_body_ids: [4]
        target_driver_uav: 1

    Returns ``{'driver': {uav_id: params}, 'targets': [rigid body ids]}``; a missing UAV, an
    unknown top-level key or a bad value raises LaunchError naming the file and the key.
    """
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except OSError as exc:
        raise LaunchError(f'{path}: cannot read the lab file: {exc.strerror}') from None
    except UnicodeDecodeError as exc:
        raise LaunchError(f'{path}: not a UTF-8 text file: {exc.reason} at byte '
                          f'{exc.start}') from None
    except yaml.YAMLError as exc:
        raise LaunchError(f'{path}: not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise LaunchError(f'{path}: top level must be a mapping')
    known = {'format_version', 'description', 'qball_driver', 'uavs', 'target_rigid_body_ids',
             'target_driver_uav'}
    for key in data:
        if key not in known:
            raise LaunchError(f'{path}: unknown key {key!r}')
    if data.get('format_version') != LAB_FILE_VERSION:
        raise LaunchError(f"{path}: key 'format_version': must be {LAB_FILE_VERSION}, "
                          f'got {data.get("format_version")!r}')
    shared = data.get('qball_driver', {}) or {}
    if not isinstance(shared, dict):
        raise LaunchError(f"{path}: key 'qball_driver': must be a mapping")
    entries = data.get('uavs')
    if not isinstance(entries, list):
        raise LaunchError(f"{path}: key 'uavs': must be a list of UAV entries")
    per_uav: dict[int, dict[str, Any]] = {}
    for n, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get('id'), int):
            raise LaunchError(f"{path}: key 'uavs[{n}].id': must be an integer")
        body = {k: v for k, v in entry.items() if k != 'id'}
        for req in ('rigid_body_id', 'gumstix_uri'):
            if req not in body and req not in shared:
                raise LaunchError(f"{path}: missing key 'uavs[{n}].{req}'")
        per_uav[int(entry['id'])] = body
    drivers: dict[int, dict[str, Any]] = {}
    for uid in uav_ids:
        if uid not in per_uav:
            raise LaunchError(f"{path}: key 'uavs': no entry for UAV {uid}")
        drivers[uid] = {**shared, **per_uav[uid]}
    targets = data.get('target_rigid_body_ids') or []
    if not isinstance(targets, list) or not all(isinstance(t, int) for t in targets):
        raise LaunchError(f"{path}: key 'target_rigid_body_ids': must be a list of integers")
    if targets:
        owner = data.get('target_driver_uav', min(drivers))
        if owner not in drivers:
            raise LaunchError(f"{path}: key 'target_driver_uav': UAV {owner} is not started")
        drivers[owner]['target_rigid_body_ids'] = [int(t) for t in targets]
    return {'driver': drivers, 'targets': [int(t) for t in targets]}


def _hil_commands(root: Path, scenario: Scenario, lab: dict[str, Any],
                  selected: set[str]) -> tuple[list[NodeSpec], list[tuple[float, bytes]]]:
    """Return the fake_motive and fake_gumstix processes of --hil, and fake_motive's events."""
    drivers = lab['driver']
    any_driver = next(iter(drivers.values()))
    up_axis = str(any_driver.get('up_axis', 'y'))
    frame = str(any_driver.get('gumstix_frame', 'world'))
    command_port = int(any_driver.get('natnet_command_port', 1510))
    events: list[tuple[float, bytes]] = []
    args = ['--command-port', str(command_port), '--pose-port', str(HIL_POSE_PORT),
            '--up-axis', up_axis, '--natnet-version', '3.0']
    for uid in sorted(drivers):
        args += ['--body', f'{int(drivers[uid]["rigid_body_id"])}:uav{uid}']
    for k, rb in enumerate(lab['targets'], start=1):
        if k > len(scenario.targets):
            break
        tgt = scenario.target(k)
        args += [f'--target={rb}:{tgt.position_m[0]},{tgt.position_m[1]},0.0:'
                 f'{tgt.velocity_mps[0]},{tgt.velocity_mps[1]},0.0']
        if tgt.appear_s > 0.0:
            args += ['--untracked', str(rb)]
            events.append((tgt.appear_s, f'CTL track {rb}'.encode()))
    out = []
    if 'fake_motive' in selected:
        out.append(NodeSpec(name='fake_motive', namespace='', package='qball_driver',
                            executable=_exe(root, 'qball_driver', 'fake_motive'),
                            extra_args=tuple(args), ros=False, group='fake_motive'))
    for uid in sorted(drivers):
        if f'uav{uid}' not in selected:
            continue
        p = drivers[uid]
        role = 'server' if p.get('gumstix_role', 'client') == 'client' else 'client'
        start = scenario.uav(uid).initial_m
        out.append(NodeSpec(
            name='fake_gumstix', namespace=f'/uav{uid}', package='qball_driver',
            executable=_exe(root, 'qball_driver', 'fake_gumstix'),
            extra_args=('--uri', str(p['gumstix_uri']), '--role', role, '--rigid-body-id',
                        str(int(p['rigid_body_id'])), '--motive-pose-port', str(HIL_POSE_PORT),
                        '--up-axis', up_axis, '--setpoint-frame', frame,
                        # '=': a negative first coordinate is not an option
                        f'--initial={start[0]},{start[1]},{scenario.altitude_m}'),
            ros=False, group=f'uav{uid}'))
    return out, events


# ---- the plan ----------------------------------------------------------------------------------

def _exe(root: Path, package: str, executable: str) -> Path:
    return root / 'install' / 'lib' / package / executable


def _config(root: Path, name: str) -> tuple[Path, ...]:
    path = root / 'config' / name
    return (path,) if path.exists() else ()


def _git_commit(root: Path) -> str:
    try:
        out = subprocess.run(['git', '-C', str(root), 'rev-parse', 'HEAD'], capture_output=True,
                             text=True, timeout=10)
        commit = out.stdout.strip()
        dirty = subprocess.run(['git', '-C', str(root), 'status', '--porcelain',
                                '--untracked-files=no'], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return (commit or 'unknown') + ('-dirty' if dirty else '')


def _packet_keys(options: LaunchOptions, root: Path, run_dir: Path, uav_ids: Iterable[int],
                 write: bool) -> tuple[bool, str]:
    """
    Return ``(require_authentication, packet_keys_file)`` of the decision nodes (issue 7).

    On in the lab unless ``--no-authenticate``, off in the sim unless ``--authenticate``. A real
    lab uses its shared key file (``--keys``, default ``config/keys/lab_keys.yaml``, made once
    with ``scripts/make_keys.py``); HIL and sim runs get a new key file ``<run>/keys.yaml``
    (mode 0600) unless ``--keys`` names one.
    """
    on = options.lab if options.authenticate is None else bool(options.authenticate)
    if not on:
        return False, ''
    path = options.keys_file
    if path is None and options.lab and not options.hil:
        path = root / 'config' / 'keys' / 'lab_keys.yaml'
    if path is not None:
        path = path.resolve()
        try:
            load_keys(path)
        except AuthError as exc:
            raise LaunchError(f'{exc} (make the lab key file with scripts/make_keys.py --uavs N '
                              f'--out {path}, or pass --no-authenticate; docs/security.md)'
                              ) from None
        return True, str(path)
    path = run_dir / 'keys.yaml'
    if write:
        run_dir.mkdir(parents=True, exist_ok=True)
        make_key_file(path, list(uav_ids))
    return True, str(path)


def prepare_run(options: LaunchOptions, root: Path | None = None,
                write: bool = True) -> RunPlan:
    """
    Validate everything and build the run's plan; write scenario.yaml and params.yaml.

    Parameters
    ----------
    options
        The launcher's options.
    root
        Workspace root (default :func:`default_root`).
    write
        Write ``<run>/scenario.yaml`` and ``<run>/params.yaml`` (also on ``--dry-run``, so the
        printed command lines point at real files).

    Returns
    -------
    RunPlan
        The validated plan.

    Raises
    ------
    LaunchError
        When a file, option or key is invalid; nothing has been started.

    """
    root = (root or default_root()).resolve()
    run_dir = options.run_dir.resolve()
    scenario, document = _resolve_scenario(options, root)
    if options.speed is not None and not (options.speed > 0.0 and math.isfinite(options.speed)):
        raise LaunchError(f'--speed must be > 0, got {options.speed}')
    if options.split_s <= 0.0:
        raise LaunchError(f'--split-s must be > 0 s, got {options.split_s}')
    uav_ids = scenario.uav_ids
    groups = {f'uav{i}' for i in uav_ids} | {'recorder'}
    groups |= {'mission'} if options.lab else {'sim'}
    if options.hil:
        groups.add('fake_motive')
    _check_only(options.only, groups)
    selected = set(options.only) if options.only else groups
    scenario_file = run_dir / 'scenario.yaml'
    params_file = run_dir / 'params.yaml'
    sim_time = not options.lab
    lockstep = sim_time and options.speed is None
    python = (sys.executable,)
    common = (('scenario_file', str(scenario_file)), ('use_sim_time', sim_time),
              ('lockstep', lockstep))
    nodes: list[NodeSpec] = []
    lab: dict[str, Any] = {}
    hil_events: list[tuple[float, bytes]] = []
    if options.lab:
        lab_path = options.lab_config or root / 'config' / ('lab_hil.yaml' if options.hil
                                                            else 'lab.yaml')
        lab = load_lab_config(lab_path, uav_ids)
        if options.hil:
            emulators, hil_events = _hil_commands(root, scenario, lab, selected)
            nodes += emulators
    elif 'sim' in selected:
        sim_params = (*common, ('speed', float(options.speed or 1.0)),
                      ('expect_recorder', options.record_dir is not None
                       and 'recorder' in selected),
                      ('expect_decision_nodes', True))
        sim_params = tuple((k, False if k == 'use_sim_time' else v) for k, v in sim_params)
        nodes.append(NodeSpec(name='sim', namespace='', package='qball_driver',
                              executable=_exe(root, 'qball_driver', 'sim'),
                              config_files=_config(root, 'sim.yaml'), params=sim_params,
                              group='sim'))
    require_auth, keys_file = _packet_keys(options, root, run_dir, uav_ids, write)
    for i in uav_ids:
        if f'uav{i}' not in selected:
            continue
        ns = f'/uav{i}'
        per = (('uav_id', int(i)), *common)
        if options.lab:
            nodes.append(NodeSpec(
                name='qball_driver', namespace=ns, package='qball_driver',
                executable=_exe(root, 'qball_driver', 'qball_driver'),
                config_files=_config(root, 'qball_driver_lab.yaml'),
                params=(*per, *sorted(lab['driver'][i].items())), group=f'uav{i}'))
        nodes.append(NodeSpec(
            name='mpc_controller', namespace=ns, package='uav_tactics_control',
            executable=_exe(root, 'uav_tactics_control', 'mpc_controller'),
            config_files=_config(root, 'mpc_controller_lab.yaml' if options.lab
                                 else 'mpc_controller.yaml'),
            params=per, group=f'uav{i}'))
        nodes.append(NodeSpec(
            name='tactic_decision', namespace=ns, package='uav_tactics_decision',
            executable=_exe(root, 'uav_tactics_decision', 'tactic_decision'),
            config_files=_config(root, 'tactic_decision.yaml'),
            params=(*per, ('require_authentication', require_auth),
                    ('packet_keys_file', keys_file)), group=f'uav{i}'))
    record_dir = options.record_dir.resolve() if options.record_dir is not None else None
    if record_dir is not None and 'recorder' in selected:
        if record_dir.exists():
            raise LaunchError(f'--record: {record_dir} exists already (a bag is never '
                              'overwritten)')
        nodes.append(NodeSpec(
            name='recorder', namespace='', package='scripts',
            executable=root / 'scripts' / 'record.py', prefix=python,
            params=(('scenario_file', str(scenario_file)), ('use_sim_time', sim_time),
                    ('bag_dir', str(record_dir)), ('split_s', float(options.split_s)),
                    ('run_params_file', str(params_file)),
                    ('git_commit', _git_commit(root))), group='recorder'))
    for n in nodes:
        _check_executable(n)
        for f in n.config_files:
            _check_params_file(f)
    if not nodes:
        raise LaunchError('nothing to start (check --only)')
    if options.compose_recorder and options.compose != 'all':
        raise LaunchError('--compose-recorder needs --compose all')
    hosted_recorder = (options.compose == 'all' if options.compose_recorder is None
                       else options.compose_recorder)
    processes = compose_processes(nodes, options.compose, root, hosted_recorder,
                                  options.compose_executor)
    _check_compose(processes, scenario, options.compose)
    for p in processes:
        if p.members:
            _check_executable(p)
    if write:
        run_dir.mkdir(parents=True, exist_ok=True)
        _atomic_write(scenario_file, yaml.safe_dump(document, sort_keys=False))
        _atomic_write(params_file, yaml.safe_dump(params_document(nodes), sort_keys=True))
        load_scenario(scenario_file)  # what the nodes will read must load
    return RunPlan(scenario=scenario, scenario_file=scenario_file, params_file=params_file,
                   run_dir=run_dir, nodes=tuple(nodes), lockstep=lockstep,
                   use_sim_time=sim_time,
                   publish_mission_start=options.lab and 'mission' in selected,
                   duration_s=scenario.duration_s, record_dir=record_dir,
                   hil_events=tuple(hil_events), processes=processes, compose=options.compose)


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(text, encoding='utf-8')
    os.replace(tmp, path)


def safe_name(text: str) -> str:
    """Return ``text`` usable as a file name (``uav1/mpc_controller``: ``uav1_mpc_controller``)."""
    return re.sub(r'[^A-Za-z0-9_.-]+', '_', text.strip('/'))
