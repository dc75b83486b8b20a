"""
The simulated world of the ``sim`` node: every vehicle and target of a scenario (pure module).

Vehicles are integrated with the identified model of the control core
(:class:`uav_tactics_control.model.PlantModel`, SPEC S-1, exact ZOH, the first-order altitude
response) at ``sim_rate_hz``, a whole multiple of the inner-loop rate; the set-point of every
vehicle is held over an inner-loop tick (zero-order hold). Targets move at constant velocity
from their position once they appear (``p(t) = p0 + v (t - appear_s)`` for ``t >= appear_s``,
at z = 0). Faults are injected as configured and every random draw comes from one seeded
generator per effect, so that a run is reproducible bit for bit and enabling one effect never
changes the random sequence of another:

- ``mocap_dropout``: the body's odometry is not published during the window;
- ``pose_noise`` (and the scenario's ``plant.measurement_noise``): zero-mean Gaussian noise on
  the published position [m] and velocity [m/s] (the true state is not affected);
- ``latency``: the odometry published for tick t_k holds the state of t_k - L (rounded to whole
  inner-loop ticks); the stamp stays t_k (an uncompensated transport delay), so that the
  lockstep protocol is unaffected;
- ``wind`` (and the scenario's ``plant.disturbance_rms_mps2``/``disturbance_tau_s``): an
  Ornstein-Uhlenbeck horizontal acceleration per vehicle and axis with stationary RMS
  ``rms_mps2`` and correlation time ``tau_s``, plus a constant ``mean_mps2``, held over each
  integration step.

A fault window is ``[start_s, start_s + duration_s)``; ``duration_s == 0`` means "until the
end of the mission". An empty ``uav_ids`` means every UAV. Time is counted in whole inner-loop
ticks k (t_k = k / inner_rate_hz, stamps in integer nanoseconds computed from k), never by
accumulating floats. No rclpy, no message types.
"""

from collections.abc import Mapping, Sequence
import dataclasses
from fractions import Fraction
import math
from typing import Any

import numpy as np
import numpy.typing as npt
from uav_tactics_control.model import PlantModel

__all__ = [
    'FaultWindow',
    'SIM_FAULT_KINDS',
    'SimConfig',
    'SimError',
    'SimWorld',
    'TargetConfig',
    'faults_from_specs',
    'plant_for_scenario',
]

FloatArray = npt.NDArray[np.float64]

# The fault kinds the sim injects; the other kinds of a scenario (kill_node, packet_loss, ...)
# belong to the launcher or to other nodes and are ignored here.
SIM_FAULT_KINDS = ('mocap_dropout', 'pose_noise', 'latency', 'wind')
_VALUE_KEYS = {
    'mocap_dropout': ('target_ids',),
    'pose_noise': ('position_std_m', 'velocity_std_mps'),
    'latency': ('latency_s',),
    'wind': ('rms_mps2', 'tau_s', 'mean_mps2'),
}


class SimError(ValueError):
    """The sim configuration is invalid; the message says which value and why."""


@dataclasses.dataclass(frozen=True)
class FaultWindow:
    """
    One injected fault, resolved for the sim.

    Attributes
    ----------
    kind : str
        One of :data:`SIM_FAULT_KINDS`.
    start_s, end_s : float
        The window ``[start_s, end_s)`` in sim time [s]; ``end_s`` may be ``inf``.
    uav_ids : tuple[int, ...]
        UAVs affected (never empty once resolved).
    target_ids : tuple[int, ...]
        Targets affected (``mocap_dropout`` only).
    position_std_m, velocity_std_mps : float
        ``pose_noise``: standard deviations [m], [m/s].
    latency_s : float
        ``latency``: delay of the published pose [s].
    rms_mps2, tau_s : float
        ``wind``: stationary RMS [m/s^2] and correlation time [s] of the OU acceleration.
    mean_mps2 : tuple[float, float]
        ``wind``: constant acceleration (x, y) [m/s^2, world].

    """

    kind: str
    start_s: float
    end_s: float
    uav_ids: tuple[int, ...] = ()
    target_ids: tuple[int, ...] = ()
    position_std_m: float = 0.0
    velocity_std_mps: float = 0.0
    latency_s: float = 0.0
    rms_mps2: float = 0.0
    tau_s: float = 2.0
    mean_mps2: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.kind not in SIM_FAULT_KINDS:
            raise SimError(f'fault kind must be one of {list(SIM_FAULT_KINDS)}; '
                           f'got {self.kind!r}')
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise SimError(f'{self.kind}: start_s must be finite and >= 0; got {self.start_s}')
        if math.isnan(self.end_s) or self.end_s <= self.start_s:
            raise SimError(f'{self.kind}: the window must end after it starts; '
                           f'got [{self.start_s}, {self.end_s})')
        for name in ('position_std_m', 'velocity_std_mps', 'latency_s', 'rms_mps2'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise SimError(f'{self.kind}: {name} must be finite and >= 0; got {value}')
        if not (math.isfinite(self.tau_s) and self.tau_s > 0.0):
            raise SimError(f'{self.kind}: tau_s must be finite and > 0; got {self.tau_s}')
        if len(self.mean_mps2) != 2 or not all(math.isfinite(v) for v in self.mean_mps2):
            raise SimError(f'{self.kind}: mean_mps2 must be two finite numbers; '
                           f'got {self.mean_mps2}')

    def active(self, t_s: float) -> bool:
        """Return True when the window holds ``t_s`` [s]."""
        return self.start_s <= t_s < self.end_s


@dataclasses.dataclass(frozen=True)
class TargetConfig:
    """A target: id, position at appearance [m, world], velocity [m/s], appearance time [s]."""

    target_id: int
    position_m: tuple[float, float]
    velocity_mps: tuple[float, float] = (0.0, 0.0)
    appear_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """
    Everything the world needs, as plain values (built by :meth:`from_scenario`).

    Attributes
    ----------
    uav_ids : tuple[int, ...]
        UAV ids, ascending; row i of every array is ``uav_ids[i]``.
    initial_m : tuple[tuple[float, float, float], ...]
        Initial position (x, y, z) of every UAV [m, world].
    targets : tuple[TargetConfig, ...]
        The targets.
    inner_rate_hz, sim_rate_hz : float
        Tick rate of the lockstep/odometry [Hz] and integration rate [Hz] (a whole multiple).
    decision_dt_s : float
        Decision period [s] (a whole number of ticks).
    duration_s : float
        Mission length [s]; the last tick is ``round(duration_s * inner_rate_hz)``.
    arena : tuple of three (min, max) pairs
        Set-points are clamped into this box [m].
    measurement_noise : tuple[float, float]
        Always-on noise std of the published position [m] and velocity [m/s].
    disturbance_rms_mps2, disturbance_tau_s : float
        Always-on OU acceleration: stationary RMS [m/s^2] and correlation time [s].
    faults : tuple[FaultWindow, ...]
        Injected faults.
    seed : int
        Seed of every random draw.

    """

    uav_ids: tuple[int, ...]
    initial_m: tuple[tuple[float, float, float], ...]
    targets: tuple[TargetConfig, ...] = ()
    inner_rate_hz: float = 50.0
    sim_rate_hz: float = 100.0
    decision_dt_s: float = 0.5
    duration_s: float = 240.0
    arena: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (-1e6, 1e6), (-1e6, 1e6), (-1e6, 1e6))
    measurement_noise: tuple[float, float] = (0.0, 0.0)
    disturbance_rms_mps2: float = 0.0
    disturbance_tau_s: float = 2.0
    faults: tuple[FaultWindow, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.uav_ids:
            raise SimError('uav_ids must not be empty')
        if len(set(self.uav_ids)) != len(self.uav_ids) or list(self.uav_ids) != sorted(
                self.uav_ids):
            raise SimError(f'uav_ids must be unique and ascending; got {list(self.uav_ids)}')
        if len(self.initial_m) != len(self.uav_ids):
            raise SimError(f'initial_m must have one (x, y, z) per UAV ({len(self.uav_ids)}); '
                           f'got {len(self.initial_m)}')
        for p in self.initial_m:
            if len(p) != 3 or not all(math.isfinite(v) for v in p):
                raise SimError(f'initial_m entries must be three finite numbers; got {p}')
        if not (math.isfinite(self.inner_rate_hz) and self.inner_rate_hz > 0.0):
            raise SimError(f'inner_rate_hz must be > 0; got {self.inner_rate_hz}')
        if not (math.isfinite(self.sim_rate_hz) and self.sim_rate_hz >= 100.0):
            raise SimError(f'sim_rate_hz must be >= 100 Hz; got {self.sim_rate_hz}')
        ratio = self.sim_rate_hz / self.inner_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise SimError(f'sim_rate_hz ({self.sim_rate_hz}) must be a whole multiple of '
                           f'inner_rate_hz ({self.inner_rate_hz})')
        ratio = self.decision_dt_s * self.inner_rate_hz
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise SimError(f'decision_dt_s ({self.decision_dt_s}) must be a whole number of '
                           f'inner-loop ticks (1/{self.inner_rate_hz} s)')
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise SimError(f'duration_s must be > 0; got {self.duration_s}')
        if min(self.measurement_noise) < 0.0 or not all(
                math.isfinite(v) for v in self.measurement_noise):
            raise SimError(f'measurement_noise must be finite and >= 0; '
                           f'got {self.measurement_noise}')
        if not (math.isfinite(self.disturbance_rms_mps2) and self.disturbance_rms_mps2 >= 0.0):
            raise SimError(f'disturbance_rms_mps2 must be >= 0; got {self.disturbance_rms_mps2}')
        if not (math.isfinite(self.disturbance_tau_s) and self.disturbance_tau_s > 0.0):
            raise SimError(f'disturbance_tau_s must be > 0; got {self.disturbance_tau_s}')
        tids = [t.target_id for t in self.targets]
        if len(set(tids)) != len(tids):
            raise SimError(f'target ids must be unique; got {tids}')
        for f in self.faults:
            unknown = sorted(set(f.uav_ids) - set(self.uav_ids))
            if unknown:
                raise SimError(f'{f.kind}: unknown UAV ids {unknown}')
            unknown = sorted(set(f.target_ids) - set(tids))
            if unknown:
                raise SimError(f'{f.kind}: unknown target ids {unknown}')

    @classmethod
    def from_scenario(cls, scenario: Any, extra_faults: Sequence[Any] = (),
                      use_scenario_faults: bool = True, start_airborne: bool = True,
                      duration_s: float | None = None) -> 'SimConfig':
        """
        Build the sim configuration of a :class:`uav_tactics_control.scenario.Scenario`.

        Parameters
        ----------
        scenario : Scenario
            The loaded scenario.
        extra_faults : sequence of Fault or mapping
            Faults added to the scenario's (e.g. from the node's ``faults`` parameter).
        use_scenario_faults : bool
            Apply the scenario's faults, measurement noise and disturbance.
        start_airborne : bool
            Start the UAVs at the formation altitude (else on the ground, z = 0).
        duration_s : float | None
            Mission length [s]; None takes the scenario's.

        Returns
        -------
        SimConfig
            The configuration.

        """
        uavs = sorted(scenario.uavs, key=lambda u: u.uav_id)
        z0 = float(scenario.altitude_m) if start_airborne else 0.0
        specs: list[Any] = list(scenario.faults) if use_scenario_faults else []
        specs += list(extra_faults)
        uav_ids = tuple(u.uav_id for u in uavs)
        return cls(
            uav_ids=uav_ids,
            initial_m=tuple((float(u.initial_m[0]), float(u.initial_m[1]), z0) for u in uavs),
            targets=tuple(TargetConfig(target_id=t.target_id, position_m=tuple(t.position_m),
                                       velocity_mps=tuple(t.velocity_mps),
                                       appear_s=float(t.appear_s))
                          for t in sorted(scenario.targets, key=lambda t: t.target_id)),
            inner_rate_hz=float(scenario.timing.inner_rate_hz),
            sim_rate_hz=float(scenario.timing.sim_rate_hz),
            decision_dt_s=float(scenario.timing.decision_dt_s),
            duration_s=float(scenario.duration_s if duration_s is None else duration_s),
            arena=scenario.arena.as_tuple(),
            measurement_noise=(tuple(scenario.measurement_noise) if use_scenario_faults
                               else (0.0, 0.0)),
            disturbance_rms_mps2=(float(scenario.disturbance_rms_mps2) if use_scenario_faults
                                  else 0.0),
            disturbance_tau_s=float(scenario.disturbance_tau_s),
            faults=faults_from_specs(specs, uav_ids),
            seed=int(scenario.seed))


def _spec_field(spec: Any, key: str, default: Any) -> Any:
    if isinstance(spec, Mapping):
        return spec.get(key, default)
    return getattr(spec, key, default)


def faults_from_specs(specs: Sequence[Any], uav_ids: Sequence[int]) -> tuple[FaultWindow, ...]:
    """
    Resolve scenario faults (``Fault`` objects or mappings of the same keys) into windows.

    Kinds that the sim does not inject are skipped. Unknown value keys are rejected.

    Parameters
    ----------
    specs : sequence of Fault or mapping
        Each with ``kind``, ``start_s``, ``duration_s`` (0: to the end), ``uav_ids`` (empty:
        every UAV) and ``values`` (a mapping, or the Fault's tuple of pairs).
    uav_ids : sequence of int
        The scenario's UAV ids.

    Returns
    -------
    tuple[FaultWindow, ...]
        The sim's faults, in the given order.

    """
    out = []
    for i, spec in enumerate(specs):
        kind = _spec_field(spec, 'kind', None)
        if not isinstance(kind, str):
            raise SimError(f'fault {i}: kind must be a string; got {kind!r}')
        if kind not in SIM_FAULT_KINDS:
            continue
        unknown = sorted(set(spec) - {'kind', 'start_s', 'duration_s', 'uav_ids', 'values'}
                         ) if isinstance(spec, Mapping) else []
        if unknown:
            raise SimError(f'fault {i} ({kind}): unknown key {unknown[0]!r}')
        values = _spec_field(spec, 'values', {}) or {}
        values = dict(values)
        unknown = sorted(set(values) - set(_VALUE_KEYS[kind]))
        if unknown:
            raise SimError(f'fault {i} ({kind}): unknown value {unknown[0]!r}; '
                           f'known: {list(_VALUE_KEYS[kind])}')
        try:
            start = float(_spec_field(spec, 'start_s', 0.0))
            duration = float(_spec_field(spec, 'duration_s', 0.0))
            ids = tuple(int(v) for v in (_spec_field(spec, 'uav_ids', ()) or ()))
            target_ids = tuple(int(v) for v in values.get('target_ids', ()))
            mean = tuple(float(v) for v in values.get('mean_mps2', (0.0, 0.0)))
            window = FaultWindow(
                kind=kind, start_s=start,
                end_s=math.inf if duration == 0.0 else start + duration,
                uav_ids=ids if ids else (tuple(uav_ids) if not target_ids else ()),
                target_ids=target_ids,
                position_std_m=float(values.get('position_std_m', 0.0)),
                velocity_std_mps=float(values.get('velocity_std_mps', 0.0)),
                latency_s=float(values.get('latency_s', 0.0)),
                rms_mps2=float(values.get('rms_mps2', 0.0)),
                tau_s=float(values.get('tau_s', 2.0)),
                mean_mps2=mean)  # type: ignore[arg-type]
        except (TypeError, ValueError) as exc:
            if isinstance(exc, SimError):
                raise
            raise SimError(f'fault {i} ({kind}): {exc}') from None
        if duration < 0.0:
            raise SimError(f'fault {i} ({kind}): duration_s must be >= 0; got {duration}')
        out.append(window)
    return tuple(out)


def plant_for_scenario(scenario: Any, models_file: str | None = None) -> PlantModel:
    """
    Return the sim's plant: the scenario's ``plant.model`` with its (a, b, k) scales per axis.

    A scale that keeps k/a (the same factor on a and k, SPEC §9) goes through
    :meth:`PlantModel.perturbed`; any other scale is applied as given.

    Parameters
    ----------
    scenario : Scenario
        The loaded scenario (``plant_model``, ``plant_scale``).
    models_file : str | None
        ``config/models.yaml`` to read; None or empty: the repository's.

    Returns
    -------
    PlantModel
        The plant the sim integrates.

    """
    base = PlantModel.from_config(scenario.plant_model, path=models_file or None)
    (sax, sbx, skx), (say, sby, sky) = scenario.plant_scale
    if sax == skx and say == sky:
        if (sax, sbx, say, sby) == (1.0, 1.0, 1.0, 1.0):
            return base
        return base.perturbed((sax, say), (sbx / sax, sby / say))
    return PlantModel.from_dict({
        'a_x': base.a_x * sax, 'b_x': base.b_x * sbx, 'k_x': base.k_x * skx,
        'a_y': base.a_y * say, 'b_y': base.b_y * sby, 'k_y': base.k_y * sky,
        'altitude_tau_s': base.altitude_tau_s})


class SimWorld:
    """
    Every vehicle and target of a scenario, advanced one inner-loop tick at a time.

    Row i of every array belongs to ``config.uav_ids[i]``. After construction the world is at
    tick 0; :meth:`advance` integrates to the next tick with the held set-points. The published
    view of tick k (noise, latency, dropouts applied) is :meth:`measured` / :meth:`uav_visible`
    / :meth:`targets`.

    Parameters
    ----------
    config : SimConfig
        The world.
    plant : PlantModel
        The model the vehicles follow (possibly perturbed).

    """

    def __init__(self, config: SimConfig, plant: PlantModel) -> None:
        self.config = config
        self.plant = plant
        n = len(config.uav_ids)
        self._n = n
        self._index = {uid: i for i, uid in enumerate(config.uav_ids)}
        self.substeps = int(round(config.sim_rate_hz / config.inner_rate_hz))
        self.sim_dt_s = 1.0 / config.sim_rate_hz
        self.inner_dt_s = 1.0 / config.inner_rate_hz
        self.decision_every = int(round(config.decision_dt_s * config.inner_rate_hz))
        period = Fraction(10**9) / Fraction(config.inner_rate_hz).limit_denominator(10**6)
        self._period_ns = period
        self._period_ns_int = int(period) if period.denominator == 1 else None
        self.last_tick = int(round(config.duration_s * config.inner_rate_hz))
        self.k = 0

        init = np.asarray(config.initial_m, dtype=float).reshape(n, 3)
        self._state = np.zeros((n, 4))
        self._state[:, 0:2] = init[:, 0:2]
        self._next = np.zeros((n, 4))
        self._z = init[:, 2].copy()
        # No set-point yet: hold the initial position (the model's feed-forward at rest).
        self._inputs = plant.feedforward(init[:, 0:2], np.zeros((n, 2)))
        self._z_d = init[:, 2].copy()
        self._accel = np.zeros((n, 2))

        seeds = np.random.SeedSequence(config.seed).spawn(3)
        self._noise_rng = np.random.default_rng(seeds[0])
        self._wind_rng = np.random.default_rng(seeds[1])
        # OU processes: index 0 the always-on disturbance, then one per wind fault.
        winds = [f for f in config.faults if f.kind == 'wind']
        self._winds = winds
        self._ou_rms = np.array([config.disturbance_rms_mps2] + [f.rms_mps2 for f in winds])
        self._ou_tau = np.array([config.disturbance_tau_s] + [f.tau_s for f in winds])
        phi = np.exp(-self.sim_dt_s / self._ou_tau)
        self._ou_phi = phi.reshape(-1, 1, 1)
        self._ou_gain = (self._ou_rms * np.sqrt(1.0 - phi * phi)).reshape(-1, 1, 1)
        self._ou_any = bool(np.any(self._ou_rms > 0.0)) or any(
            f.mean_mps2 != (0.0, 0.0) for f in winds)
        self._ou = self._wind_rng.standard_normal((len(phi), n, 2)) * self._ou_rms.reshape(
            -1, 1, 1)
        self._ou_draw = np.zeros((len(phi), n, 2))
        self._wind_masks = [np.array([uid in f.uav_ids for uid in config.uav_ids])
                            for f in winds]
        self._wind_means = [np.array(f.mean_mps2) for f in winds]

        self._noises = [f for f in config.faults if f.kind == 'pose_noise']
        self._noise_masks = [np.array([uid in f.uav_ids for uid in config.uav_ids])
                             for f in self._noises]
        self._noise_any = max(config.measurement_noise) > 0.0 or any(
            max(f.position_std_m, f.velocity_std_mps) > 0.0 for f in self._noises)
        self._noise_draw = np.zeros((n, 6))
        self._std = np.zeros((n, 6))

        self._latencies = [f for f in config.faults if f.kind == 'latency']
        self._latency_masks = [np.array([uid in f.uav_ids for uid in config.uav_ids])
                               for f in self._latencies]
        self._latency_ticks = [int(round(f.latency_s * config.inner_rate_hz))
                               for f in self._latencies]
        depth = 1 + max([0] + self._latency_ticks)
        self._history = np.zeros((depth, n, 6))
        self._delay = np.zeros(n, dtype=np.int64)

        self._dropouts = [f for f in config.faults if f.kind == 'mocap_dropout']
        self._drop_masks = [np.array([uid in f.uav_ids for uid in config.uav_ids])
                            for f in self._dropouts]
        self._visible = np.ones(n, dtype=bool)

        self._targets = config.targets
        m = len(config.targets)
        self._target_p0 = np.array([t.position_m for t in config.targets], dtype=float).reshape(
            m, 2)
        self._target_v = np.array([t.velocity_mps for t in config.targets],
                                  dtype=float).reshape(m, 2)
        self._target_appear = np.array([t.appear_s for t in config.targets], dtype=float)
        self._target_drop = [np.array([t.target_id in f.target_ids for t in config.targets])
                             for f in self._dropouts]
        self._target_out = np.zeros((m, 6))
        self._target_visible = np.zeros(m, dtype=bool)
        # Static targets need no update once every one has appeared.
        self._targets_moving = bool(np.any(self._target_v != 0.0))
        self._targets_settled_s = float(self._target_appear.max()) if m else 0.0
        self._target_dropouts = any(f.target_ids for f in self._dropouts)

        self._true = np.zeros((n, 6))
        self._measured = np.zeros((n, 6))
        self._observe()

    # ------------------------------------------------------------------ time
    @property
    def uav_count(self) -> int:
        """Return the number of UAVs."""
        return self._n

    def index_of(self, uav_id: int) -> int:
        """Return the row of UAV ``uav_id``."""
        return self._index[uav_id]

    def stamp_ns(self, k: int | None = None) -> int:
        """Return t_k in integer nanoseconds (the current tick when ``k`` is None)."""
        k = self.k if k is None else k
        if self._period_ns_int is not None:
            return k * self._period_ns_int
        return round(k * self._period_ns)

    def time_s(self, k: int | None = None) -> float:
        """Return t_k [s] (the current tick when ``k`` is None)."""
        return (self.k if k is None else k) / self.config.inner_rate_hz

    def is_decision_tick(self, k: int | None = None) -> bool:
        """Return True when t_k is a multiple of the decision period."""
        return (self.k if k is None else k) % self.decision_every == 0

    @property
    def finished(self) -> bool:
        """Return True once the world has reached the last tick of the mission."""
        return self.k >= self.last_tick

    # ------------------------------------------------------------------ inputs
    def set_setpoint(self, index: int, x_m: float, y_m: float, z_m: float) -> bool:
        """
        Hold a set-point (X_d, Y_d, Z_d) [m, world] for UAV row ``index`` from now on.

        The set-point is clamped into the arena box.

        Returns
        -------
        bool
            True when it had to be clamped.

        """
        (x0, x1), (y0, y1), (z0, z1) = self.config.arena
        cx = min(max(x_m, x0), x1)
        cy = min(max(y_m, y0), y1)
        cz = min(max(z_m, z0), z1)
        self._inputs[index, 0] = cx
        self._inputs[index, 1] = cy
        self._z_d[index] = cz
        return cx != x_m or cy != y_m or cz != z_m

    def held_setpoint(self, index: int) -> tuple[float, float, float]:
        """Return the set-point held for UAV row ``index`` [m, world]."""
        return (float(self._inputs[index, 0]), float(self._inputs[index, 1]),
                float(self._z_d[index]))

    # ------------------------------------------------------------------ stepping
    def advance(self) -> None:
        """Integrate every vehicle from t_k to t_{k+1} with the held set-points; k += 1."""
        plant = self.plant
        dt = self.sim_dt_s
        for s in range(self.substeps):
            accel = None
            if self._ou_any:
                # The window is judged at the start of each integration step.
                accel = self._wind_accel((self.k * self.substeps + s) / self.config.sim_rate_hz)
            plant.step(self._state, self._inputs, dt, accel_mps2=accel, out=self._next)
            self._state, self._next = self._next, self._state
            self._z = plant.step_altitude(self._z, self._z_d, dt)  # type: ignore[assignment]
            if self._ou_any:
                self._ou_step()
        self.k += 1
        self._observe()

    def _wind_accel(self, t_s: float) -> FloatArray:
        accel = self._accel
        accel[:] = self._ou[0]
        for j, f in enumerate(self._winds):
            if f.active(t_s):
                mask = self._wind_masks[j]
                accel[mask] += self._ou[j + 1][mask] + self._wind_means[j]
        return accel

    def _ou_step(self) -> None:
        draw = self._wind_rng.standard_normal(self._ou_draw.shape, out=self._ou_draw)
        self._ou *= self._ou_phi
        draw *= self._ou_gain
        self._ou += draw

    def _observe(self) -> None:
        """Compute the published view of tick k."""
        t_s = self.time_s()
        true = self._true
        true[:, 0:2] = self._state[:, 0:2]
        true[:, 2] = self._z
        true[:, 3:5] = self._state[:, 2:4]
        true[:, 5] = (self._z_d - self._z) / self.plant.altitude_tau_s
        measured = self._measured
        if self._latencies:
            depth = self._history.shape[0]
            self._history[self.k % depth] = true
            delay = self._delay
            delay[:] = 0
            for j, f in enumerate(self._latencies):
                if f.active(t_s):
                    np.maximum(delay, np.where(self._latency_masks[j], self._latency_ticks[j], 0),
                               out=delay)
            for i in range(self._n):
                kd = max(self.k - int(delay[i]), 0)
                measured[i] = self._history[kd % depth, i]
        else:
            measured[:] = true
        if self._noise_any:
            std = self._std
            std[:, 0:3] = self.config.measurement_noise[0]
            std[:, 3:6] = self.config.measurement_noise[1]
            for j, f in enumerate(self._noises):
                if f.active(t_s):
                    mask = self._noise_masks[j]
                    std[mask, 0:3] = np.hypot(std[mask, 0:3], f.position_std_m)
                    std[mask, 3:6] = np.hypot(std[mask, 3:6], f.velocity_std_mps)
            draw = self._noise_rng.standard_normal(self._noise_draw.shape, out=self._noise_draw)
            draw *= std
            measured += draw
        if self._dropouts:
            visible = self._visible
            visible[:] = True
            for j, f in enumerate(self._dropouts):
                if f.active(t_s):
                    visible &= ~self._drop_masks[j]
        if self._targets and (self._targets_moving or t_s <= self._targets_settled_s):
            since = t_s - self._target_appear
            self._target_visible[:] = since >= 0.0
            elapsed = np.maximum(since, 0.0).reshape(-1, 1)
            self._target_out[:, 0:2] = self._target_p0 + self._target_v * elapsed
            self._target_out[:, 3:5] = self._target_v
        if self._targets and self._target_dropouts:
            self._target_visible[:] = self._target_appear <= t_s
            for j, f in enumerate(self._dropouts):
                if f.active(t_s):
                    self._target_visible &= ~self._target_drop[j]

    # ------------------------------------------------------------------ outputs
    def true_state(self) -> FloatArray:
        """Return the true (N, 6) rows [x, y, z, vx, vy, vz] of tick k [m, m/s, world] (a view)."""
        return self._true

    def measured(self) -> FloatArray:
        """Return the published (N, 6) rows [x, y, z, vx, vy, vz] of tick k (a view)."""
        return self._measured

    def uav_visible(self) -> npt.NDArray[np.bool_]:
        """Return, per UAV row, whether its odometry is published at tick k (a view)."""
        return self._visible

    def targets(self) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """
        Return the targets' (M, 6) rows [x, y, z, vx, vy, vz] at tick k and their visibility.

        A target is visible once it has appeared and while it is not in a dropout.
        """
        return self._target_out, self._target_visible

    def target_ids(self) -> tuple[int, ...]:
        """Return the target ids, in row order."""
        return tuple(t.target_id for t in self._targets)
