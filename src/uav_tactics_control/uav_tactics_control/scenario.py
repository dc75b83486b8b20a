"""
Load and validate scenario files (config/scenarios/*.yaml).

A scenario is the data of one mission: the UAVs and their formation slots, the virtual
leader's path, the targets with their threat, importance and encirclement capacity, the arena
and setpoint boxes, the timing, the faults to inject and the pass criteria. Every node of a run
reads the same file (parameter ``scenario_file``) and takes what it needs, so the launcher, the
sim, the controllers, the decision nodes and the report never disagree. Pure module: no rclpy,
no message types.

Unknown keys, missing keys and values of the wrong type or range are rejected with a
:class:`ScenarioError` that names the file and the key, before anything starts.
"""

from collections.abc import Mapping
import dataclasses
import math
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    'Box',
    'Criterion',
    'DecisionSettings',
    'Fault',
    'PathLegSpec',
    'Scenario',
    'ScenarioError',
    'TargetSpec',
    'TimingSettings',
    'UavSpec',
    'find_scenario',
    'load_scenario',
    'scenario_from_dict',
]

FORMAT_VERSION = 1
FAULT_KINDS = ('mocap_dropout', 'pose_noise', 'latency', 'wind', 'kill_node', 'packet_loss',
               'solver_failure', 'gumstix_drop')


class ScenarioError(ValueError):
    """A scenario file is malformed; the message names the file and the key."""


@dataclasses.dataclass(frozen=True)
class Box:
    """An axis-aligned box in the world frame [m]."""

    x_m: tuple[float, float]
    y_m: tuple[float, float]
    z_m: tuple[float, float]

    def as_tuple(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """Return ((xmin, xmax), (ymin, ymax), (zmin, zmax)) [m]."""
        return (self.x_m, self.y_m, self.z_m)

    def contains(self, x_m: float, y_m: float, z_m: float, tol_m: float = 1e-9) -> bool:
        """Return True when the point lies inside the box (within ``tol_m``)."""
        return (self.x_m[0] - tol_m <= x_m <= self.x_m[1] + tol_m
                and self.y_m[0] - tol_m <= y_m <= self.y_m[1] + tol_m
                and self.z_m[0] - tol_m <= z_m <= self.z_m[1] + tol_m)


@dataclasses.dataclass(frozen=True)
class UavSpec:
    """One UAV: id (from 1), initial position and formation slot offset [m, world]."""

    uav_id: int
    initial_m: tuple[float, float]
    slot_m: tuple[float, float]
    clear_point_m: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class PathLegSpec:
    """A leg of the virtual leader's path: velocity [m/s] held for a duration [s] (0 = hold)."""

    duration_s: float
    velocity_mps: tuple[float, float]


@dataclasses.dataclass(frozen=True)
class TargetSpec:
    """A target: where it starts, how it moves, when it appears, its threat and importance."""

    target_id: int
    position_m: tuple[float, float]
    velocity_mps: tuple[float, float]
    appear_s: float
    threat: float
    importance: float
    max_encirclers: int


@dataclasses.dataclass(frozen=True)
class TimingSettings:
    """Sample times of the run (SPEC §9 "Sample times")."""

    mpc_dt_s: float = 0.5
    inner_rate_hz: float = 50.0
    sim_rate_hz: float = 100.0
    decision_dt_s: float = 0.5


@dataclasses.dataclass(frozen=True)
class DecisionSettings:
    """Radii and timeouts of the decision nodes (SPEC §9 "Who encircles")."""

    sensing_radius_m: float = 30.0
    communication_radius_m: float = 50.0
    switch_distance_m: float = 5.0
    target_timeout_s: float = 5.0
    packet_period_s: float = 0.5
    hop_limit: int = 3
    rulebase: str = 'config/rulebase.yaml'


@dataclasses.dataclass(frozen=True)
class Fault:
    """A fault to inject: kind, start [s] and duration [s], and kind-specific values."""

    kind: str
    start_s: float
    duration_s: float
    uav_ids: tuple[int, ...] = ()
    values: tuple[tuple[str, Any], ...] = ()

    def value(self, key: str, default: Any = None) -> Any:
        """Return the kind-specific value ``key`` (or ``default``)."""
        return dict(self.values).get(key, default)


@dataclasses.dataclass(frozen=True)
class Criterion:
    """A pass criterion of the report: an id (S1, L2, ...) and its parameters."""

    criterion_id: str
    description: str
    params: tuple[tuple[str, Any], ...] = ()

    def param(self, key: str, default: Any = None) -> Any:
        """Return the parameter ``key`` (or ``default``)."""
        return dict(self.params).get(key, default)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A whole mission, as loaded from one scenario file."""

    name: str
    description: str
    source: str
    duration_s: float
    model: str
    plant_model: str
    plant_scale: tuple[tuple[float, float, float], tuple[float, float, float]]
    altitude_m: float
    topology: str
    path_start_m: tuple[float, float]
    path_legs: tuple[PathLegSpec, ...]
    uavs: tuple[UavSpec, ...]
    targets: tuple[TargetSpec, ...]
    timing: TimingSettings
    decision: DecisionSettings
    arena: Box
    setpoint_box: Box
    max_speed_mps: float
    faults: tuple[Fault, ...]
    respawn: tuple[str, ...]
    criteria: tuple[Criterion, ...]
    measurement_noise: tuple[float, float]
    disturbance_rms_mps2: float
    disturbance_tau_s: float
    seed: int

    @property
    def uav_ids(self) -> tuple[int, ...]:
        """Return the ids of the UAVs, ascending."""
        return tuple(sorted(u.uav_id for u in self.uavs))

    def uav(self, uav_id: int) -> UavSpec:
        """Return the UAV with id ``uav_id``; raise KeyError if there is none."""
        for u in self.uavs:
            if u.uav_id == uav_id:
                return u
        raise KeyError(f'scenario {self.name!r} has no UAV {uav_id}')

    def target(self, target_id: int) -> TargetSpec:
        """Return the target with id ``target_id``; raise KeyError if there is none."""
        for t in self.targets:
            if t.target_id == target_id:
                return t
        raise KeyError(f'scenario {self.name!r} has no target {target_id}')

    def mission_geometry(self) -> Any:
        """Build the control core's MissionGeometry (uav_tactics_control.mission)."""
        from uav_tactics_control import mission  # local import: the control core's module

        path = mission.FormationPath(
            start_m=self.path_start_m,
            legs=tuple(mission.PathLeg(duration_s=leg.duration_s, velocity_mps=leg.velocity_mps)
                       for leg in self.path_legs))
        return mission.MissionGeometry(
            path=path,
            slots_m={u.uav_id: u.slot_m for u in self.uavs},
            topology=self.topology,
            clear_points_m={u.uav_id: u.clear_point_m for u in self.uavs
                            if u.clear_point_m is not None},
            altitude_m=self.altitude_m,
            setpoint_box=self.setpoint_box.as_tuple(),
            max_speed_mps=self.max_speed_mps)

    def with_uav_count(self, count: int) -> 'Scenario':
        """
        Return this scenario scaled to ``count`` UAVs in line abreast.

        New UAVs continue the line with the spacing of the last two slots (or 1.7 m to the
        right of the heading), starting at the same offsets from their slots as the last UAV.
        Used by ``--uavs N``.
        """
        if count < 1:
            raise ScenarioError(f'{self.source}: --uavs must be >= 1, got {count}')
        uavs = sorted(self.uavs, key=lambda u: u.uav_id)
        if count <= len(uavs):
            return dataclasses.replace(self, uavs=tuple(uavs[:count]))
        if len(uavs) >= 2:
            step = (uavs[-1].slot_m[0] - uavs[-2].slot_m[0],
                    uavs[-1].slot_m[1] - uavs[-2].slot_m[1])
        else:
            step = (0.0, -1.7)
        last = uavs[-1]
        offset = (last.initial_m[0] - last.slot_m[0] - self.path_start_m[0],
                  last.initial_m[1] - last.slot_m[1] - self.path_start_m[1])
        more = []
        for n in range(1, count - len(uavs) + 1):
            slot = (last.slot_m[0] + n * step[0], last.slot_m[1] + n * step[1])
            initial = (self.path_start_m[0] + slot[0] + offset[0],
                       self.path_start_m[1] + slot[1] + offset[1])
            more.append(UavSpec(uav_id=last.uav_id + n, initial_m=initial, slot_m=slot))
        return dataclasses.replace(self, uavs=tuple(uavs + more))


# ---- validation helpers ------------------------------------------------------------------------

class _Reader:
    """Read one mapping of a scenario file, naming the file and the key path in every error."""

    def __init__(self, source: str, data: Any, where: str) -> None:
        if not isinstance(data, Mapping):
            raise ScenarioError(f'{source}: {where or "top level"} must be a mapping, '
                                f'got {type(data).__name__}')
        self._source = source
        self._data = data
        self._where = where
        self._used: set[str] = set()

    def _key(self, key: str) -> str:
        return f'{self._where}.{key}' if self._where else key

    def error(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(f'{self._source}: key {self._key(key)!r}: {message}')

    def has(self, key: str) -> bool:
        return key in self._data

    def raw(self, key: str, default: Any = ...) -> Any:
        self._used.add(key)
        if key not in self._data:
            if default is ...:
                raise ScenarioError(f'{self._source}: missing key {self._key(key)!r}')
            return default
        return self._data[key]

    def number(self, key: str, default: Any = ..., lo: float = -math.inf, hi: float = math.inf,
               lo_open: bool = False) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f'must be a number, got {value!r}')
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f'must be finite, got {value!r}')
        if value < lo or value > hi or (lo_open and value == lo):
            bracket = '(' if lo_open else '['
            raise self.error(key, f'must be in {bracket}{lo}, {hi}], got {value!r}')
        return value

    def integer(self, key: str, default: Any = ..., lo: int = -2**31, hi: int = 2**31) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f'must be an integer, got {value!r}')
        if value < lo or value > hi:
            raise self.error(key, f'must be in [{lo}, {hi}], got {value!r}')
        return value

    def text(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f'must be a string, got {value!r}')
        if choices is not None and value not in choices:
            raise self.error(key, f'must be one of {list(choices)}, got {value!r}')
        return value

    def vector(self, key: str, size: int, default: Any = ...) -> tuple[float, ...]:
        value = self.raw(key, default)
        if (not isinstance(value, (list, tuple)) or len(value) != size
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            raise self.error(key, f'must be a list of {size} numbers, got {value!r}')
        if not all(math.isfinite(float(v)) for v in value):
            raise self.error(key, f'must be finite, got {value!r}')
        return tuple(float(v) for v in value)

    def interval(self, key: str, default: Any = ...) -> tuple[float, float]:
        lo, hi = self.vector(key, 2, default)
        if lo >= hi:
            raise self.error(key, f'must be [min, max] with min < max, got {[lo, hi]}')
        return (lo, hi)

    def child(self, key: str, default: Any = ...) -> '_Reader':
        return _Reader(self._source, self.raw(key, default), self._key(key))

    def items(self, key: str, default: Any = ...) -> list['_Reader']:
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(key, f'must be a list, got {type(value).__name__}')
        return [_Reader(self._source, v, f'{self._key(key)}[{i}]') for i, v in enumerate(value)]

    def finish(self) -> None:
        unknown = sorted(set(map(str, self._data)) - self._used)
        if unknown:
            raise ScenarioError(f'{self._source}: unknown key {self._key(unknown[0])!r}'
                                + (f' (and {len(unknown) - 1} more)' if len(unknown) > 1 else ''))


def _box(r: _Reader) -> Box:
    box = Box(x_m=r.interval('x_m'), y_m=r.interval('y_m'), z_m=r.interval('z_m'))
    r.finish()
    return box


def scenario_from_dict(data: Any, source: str = '<scenario>') -> Scenario:
    """
    Validate a parsed scenario document and build a :class:`Scenario`.

    Parameters
    ----------
    data
        The parsed YAML document.
    source
        Name of the file, used in every error message.

    Returns
    -------
    Scenario
        The validated scenario.

    """
    top = _Reader(source, data, '')
    version = top.integer('format_version')
    if version != FORMAT_VERSION:
        raise top.error('format_version', f'must be {FORMAT_VERSION}, got {version}')
    name = top.text('name')
    description = top.text('description', '')
    duration_s = top.number('duration_s', lo=0.0, lo_open=True, hi=1e6)
    model = top.text('model', 'R1', choices=('R1', 'literal', 'R2'))
    seed = top.integer('seed', 0, lo=0)

    plant = top.child('plant', {})
    plant_model = plant.text('model', model, choices=('R1', 'literal', 'R2'))
    scales = []
    for axis in ('x', 'y'):
        s = plant.vector(f'scale_{axis}', 3, [1.0, 1.0, 1.0])
        if any(v <= 0.0 for v in s):
            raise plant.error(f'scale_{axis}', f'scales of (a, b, k) must be > 0, got {list(s)}')
        scales.append(s)
    noise = plant.vector('measurement_noise', 2, [0.0, 0.0])
    if min(noise) < 0.0:
        raise plant.error('measurement_noise',
                          f'must be >= 0 (position m, velocity m/s), got {noise}')
    dist_rms = plant.number('disturbance_rms_mps2', 0.0, lo=0.0, hi=10.0)
    dist_tau = plant.number('disturbance_tau_s', 2.0, lo=0.0, lo_open=True, hi=1e3)
    plant.finish()

    timing_r = top.child('timing', {})
    timing = TimingSettings(
        mpc_dt_s=timing_r.number('mpc_dt_s', 0.5, lo=0.01, hi=5.0),
        inner_rate_hz=timing_r.number('inner_rate_hz', 50.0, lo=1.0, hi=1000.0),
        sim_rate_hz=timing_r.number('sim_rate_hz', 100.0, lo=1.0, hi=10000.0),
        decision_dt_s=timing_r.number('decision_dt_s', 0.5, lo=0.01, hi=5.0))
    timing_r.finish()
    inner_dt = 1.0 / timing.inner_rate_hz
    for key, value in (('mpc_dt_s', timing.mpc_dt_s), ('decision_dt_s', timing.decision_dt_s)):
        ratio = value / inner_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ScenarioError(f'{source}: key timing.{key}: must be a whole number of '
                                f'inner-loop periods ({inner_dt} s), got {value}')
    if timing.sim_rate_hz < 100.0:
        raise ScenarioError(f'{source}: key timing.sim_rate_hz: the sim integrates at >= 100 Hz, '
                            f'got {timing.sim_rate_hz}')

    formation = top.child('formation')
    topology = formation.text('topology', 'chain', choices=('chain', 'star'))
    altitude_m = formation.number('altitude_m', 1.0, lo=0.1, hi=100.0)
    max_speed = formation.number('max_speed_mps', 0.5, lo=0.01, lo_open=True, hi=20.0)
    path = formation.child('path')
    path_start = path.vector('start_m', 2)
    legs = []
    for leg in path.items('legs'):
        legs.append(PathLegSpec(duration_s=leg.number('duration_s', lo=0.0, lo_open=True, hi=1e6),
                                velocity_mps=leg.vector('velocity_mps', 2, [0.0, 0.0])))
        leg.finish()
    path.finish()
    formation.finish()

    uavs = []
    for u in top.items('uavs'):
        clear = u.vector('clear_point_m', 2) if u.has('clear_point_m') else None
        uavs.append(UavSpec(uav_id=u.integer('id', lo=1, hi=65535),
                            initial_m=u.vector('initial_m', 2),
                            slot_m=u.vector('slot_m', 2), clear_point_m=clear))
        u.finish()
    if not uavs:
        raise top.error('uavs', 'must list at least one UAV')
    ids = [u.uav_id for u in uavs]
    if len(set(ids)) != len(ids):
        raise top.error('uavs', f'ids must be unique, got {ids}')

    targets = []
    for t in top.items('targets', []):
        targets.append(TargetSpec(
            target_id=t.integer('id', lo=1, hi=65535), position_m=t.vector('position_m', 2),
            velocity_mps=t.vector('velocity_mps', 2, [0.0, 0.0]),
            appear_s=t.number('appear_s', 0.0, lo=0.0),
            threat=t.number('threat', lo=0.0, hi=1.0),
            importance=t.number('importance', lo=0.0, hi=1.0),
            max_encirclers=t.integer('max_encirclers', 1, lo=0, hi=1000)))
        t.finish()
    tids = [t.target_id for t in targets]
    if len(set(tids)) != len(tids):
        raise top.error('targets', f'ids must be unique, got {tids}')

    dec = top.child('decision', {})
    decision = DecisionSettings(
        sensing_radius_m=dec.number('sensing_radius_m', 30.0, lo=0.0, lo_open=True, hi=1e5),
        communication_radius_m=dec.number('communication_radius_m', 50.0, lo=0.0, lo_open=True,
                                          hi=1e5),
        switch_distance_m=dec.number('switch_distance_m', 5.0, lo=0.0, lo_open=True, hi=1e5),
        target_timeout_s=dec.number('target_timeout_s', 5.0, lo=0.0, lo_open=True, hi=1e5),
        packet_period_s=dec.number('packet_period_s', 0.5, lo=0.01, hi=60.0),
        hop_limit=dec.integer('hop_limit', 3, lo=0, hi=255),
        rulebase=dec.text('rulebase', 'config/rulebase.yaml'))
    dec.finish()

    arena = _box(top.child('arena'))
    setpoint_box = _box(top.child('setpoint_box'))
    for u in uavs:
        if not arena.contains(u.initial_m[0], u.initial_m[1], altitude_m):
            raise top.error('uavs',
                            f'UAV {u.uav_id} starts outside the arena: {list(u.initial_m)}')

    faults = []
    for f in top.items('faults', []):
        kind = f.text('kind', choices=FAULT_KINDS)
        start = f.number('start_s', lo=0.0)
        duration = f.number('duration_s', 0.0, lo=0.0)
        raw_ids = f.raw('uav_ids', [])
        if not isinstance(raw_ids, (list, tuple)) or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in raw_ids):
            raise f.error('uav_ids', f'must be a list of UAV ids (integers >= 1), got {raw_ids!r}')
        uav_ids = tuple(raw_ids)
        values = f.raw('values', {})
        if not isinstance(values, Mapping):
            raise f.error('values', 'must be a mapping')
        faults.append(Fault(kind=kind, start_s=start, duration_s=duration, uav_ids=uav_ids,
                            values=tuple(sorted(values.items()))))
        f.finish()

    respawn = top.raw('respawn', [])
    if not isinstance(respawn, list) or not all(isinstance(v, str) for v in respawn):
        raise top.error('respawn', f'must be a list of node names, got {respawn!r}')

    criteria = []
    for c in top.items('criteria', []):
        cid = c.text('id')
        desc = c.text('description', '')
        params = c.raw('params', {})
        if not isinstance(params, Mapping):
            raise c.error('params', 'must be a mapping')
        criteria.append(Criterion(criterion_id=cid, description=desc,
                                  params=tuple(sorted(params.items()))))
        c.finish()
    top.finish()

    return Scenario(
        name=name, description=description, source=source, duration_s=duration_s, model=model,
        plant_model=plant_model,
        plant_scale=(tuple(scales[0]), tuple(scales[1])),  # type: ignore[arg-type]
        altitude_m=altitude_m, topology=topology,
        path_start_m=path_start,  # type: ignore[arg-type]
        path_legs=tuple(legs), uavs=tuple(uavs), targets=tuple(targets), timing=timing,
        decision=decision, arena=arena, setpoint_box=setpoint_box, max_speed_mps=max_speed,
        faults=tuple(faults), respawn=tuple(respawn), criteria=tuple(criteria),
        measurement_noise=(noise[0], noise[1]), disturbance_rms_mps2=dist_rms,
        disturbance_tau_s=dist_tau, seed=seed)


def load_scenario(path: str | Path) -> Scenario:
    """
    Load and validate a scenario file.

    Parameters
    ----------
    path
        Path of the YAML file.

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        When the file cannot be read or parsed, or a key is unknown, missing or invalid.

    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding='utf-8')
    except OSError as exc:
        raise ScenarioError(f'{source}: cannot read the scenario file: {exc.strerror}') from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f'{source}: not a UTF-8 text file: {exc.reason} at byte '
                            f'{exc.start}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(f'{source}: not valid YAML: {exc}') from None
    return scenario_from_dict(data, source)


def find_scenario(name_or_path: str, root: str | Path | None = None) -> Path:
    """
    Resolve a scenario name (``paper_sim``) or path to the file.

    Names are looked up in ``<root>/config/scenarios/<name>.yaml``; ``root`` defaults to the
    environment variable UAV_TACTICS_ROOT or the repository that holds this file.
    """
    candidate = Path(name_or_path)
    if candidate.suffix in ('.yaml', '.yml') and candidate.exists():
        return candidate
    import os
    roots = [Path(root)] if root is not None else []
    if os.environ.get('UAV_TACTICS_ROOT'):
        roots.append(Path(os.environ['UAV_TACTICS_ROOT']))
    roots.extend(Path(__file__).resolve().parents)
    for r in roots:
        p = r / 'config' / 'scenarios' / f'{name_or_path}.yaml'
        if p.exists():
            return p
    raise ScenarioError(f'{name_or_path}: no such scenario (looked in config/scenarios/ of '
                        f'{", ".join(str(r) for r in roots[:2])})')
