"""
Fast pure-Python multi-UAV closed-loop simulator around ``UavControlCore`` (no ROS).

Each UAV's core is stepped exactly as the node graph does: every MPC tick the decision callback
gives each UAV its executed tactic and target estimate; each core is told what it knows of the
others (positions and tactics from their TacticDecision, odometry only for the peers it asks for
through ``needed_peer_odometry``) and runs ``mpc_tick``; every inner-loop tick each core's
``inner_tick`` turns its measured state into a set-point, and the plant (the identified model,
optionally perturbed, with an Ornstein-Uhlenbeck acceleration disturbance) integrates all vehicles
at once by exact ZOH.
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from uav_tactics_control.core import (ControlConfig, ENCIRCLEMENT, FORMATION, MpcOutput, PeerInfo,
                                      TacticInput, UavControlCore)
from uav_tactics_control.mission import MissionGeometry
from uav_tactics_control.model import PlantModel

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TargetSpec:
    """
    A simulated target moving at constant velocity.

    Attributes
    ----------
    position_m : tuple
        Position at t = 0 [m].
    velocity_mps : tuple
        Velocity [m/s].
    appears_s : float
        Mission time from which it can be sensed [s].

    """

    position_m: tuple[float, float]
    velocity_mps: tuple[float, float] = (0.0, 0.0)
    appears_s: float = 0.0


@dataclass(frozen=True)
class SimConfig:
    """
    Simulator settings.

    Attributes
    ----------
    duration_s : float
        Mission length [s].
    plant_substeps : int
        Plant integration steps per inner-loop tick (2 at 50 Hz: 100 Hz).
    position_noise_m : float
        Standard deviation of the measured position noise [m].
    velocity_noise_mps : float
        Standard deviation of the measured velocity noise [m/s].
    disturbance_accel_mps2 : float
        RMS of the OU acceleration disturbance per axis [m/s^2].
    disturbance_tau_s : float
        Correlation time of the disturbance [s].
    seed : int
        Seed of ``numpy.random.default_rng``.
    log_inner : bool
        Log the inner-loop rate arrays at every inner tick (True) or only at the MPC ticks (False:
        faster, for training; ``Trajectory.t_s`` then equals ``t_mpc_s``).

    """

    duration_s: float = 240.0
    plant_substeps: int = 2
    position_noise_m: float = 0.0
    velocity_noise_mps: float = 0.0
    disturbance_accel_mps2: float = 0.0
    disturbance_tau_s: float = 2.0
    seed: int = 0
    log_inner: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f'duration_s must be > 0; got {self.duration_s}')
        if not isinstance(self.plant_substeps, int) or self.plant_substeps < 1:
            raise ValueError(f'plant_substeps must be an int >= 1; got {self.plant_substeps!r}')
        for name in ('position_noise_m', 'velocity_noise_mps', 'disturbance_accel_mps2'):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f'{name} must be >= 0; got {getattr(self, name)}')
        if not self.disturbance_tau_s > 0.0:
            raise ValueError(f'disturbance_tau_s must be > 0; got {self.disturbance_tau_s}')


@dataclass
class SimState:
    """
    What the decision callback sees at an MPC tick (true states, not measurements).

    Attributes
    ----------
    t_s : float
        Mission time [s].
    uav_ids : tuple
        UAV ids, in the row order of the arrays.
    positions_m, velocities_mps : ndarray
        (N, 2) true states.
    target_positions_m, target_velocities_mps : ndarray
        (T, 2) targets.
    target_visible : ndarray
        (T,) bool: the target has appeared.
    tactics : dict
        uav_id -> current TacticInput.
    outputs : dict
        uav_id -> last MpcOutput.

    """

    t_s: float
    uav_ids: tuple[int, ...]
    positions_m: FloatArray
    velocities_mps: FloatArray
    target_positions_m: FloatArray
    target_velocities_mps: FloatArray
    target_visible: npt.NDArray[np.bool_]
    tactics: dict[int, TacticInput]
    outputs: dict[int, MpcOutput]


Decider = Callable[[float, SimState], Mapping[int, TacticInput]]


@dataclass
class Trajectory:
    """
    Log of one run. Inner-loop rate arrays have K rows, MPC-rate arrays K_mpc rows; N UAVs.

    Attributes
    ----------
    uav_ids : tuple
        Column order.
    t_s : ndarray
        (K,) inner-loop tick times [s].
    positions_m, velocities_mps : ndarray
        (K, N, 2) true states at the tick (before the set-point of the tick acts).
    altitudes_m : ndarray
        (K, N).
    setpoints_m : ndarray
        (K, N, 3) set-points returned by ``inner_tick``.
    modes : ndarray
        (K, N) int8 mode of the inner loop at the tick (``UavControlCore.mode_at``).
    blend : ndarray
        (K, N) lambda.
    target_positions_m : ndarray
        (K, T, 2).
    t_mpc_s : ndarray
        (K_mpc,) MPC tick times [s].
    cost, radius_m, angular_speed_radps, lead_gap_rad, lag_gap_rad, separation_error_m : ndarray
        (K_mpc, N) from MpcOutput.
    solver_ok : ndarray
        (K_mpc, N) bool.
    solve_time_us : ndarray
        (K_mpc, N).
    mpc_modes : ndarray
        (K_mpc, N) int8.
    encircling_count : ndarray
        (K_mpc, N) int.
    tactics : ndarray
        (K_mpc, N) int8 executed tactic.
    switch_times_s : dict
        uav_id -> first time its tactic became ENCIRCLEMENT.

    """

    uav_ids: tuple[int, ...]
    t_s: FloatArray
    positions_m: FloatArray
    velocities_mps: FloatArray
    altitudes_m: FloatArray
    setpoints_m: FloatArray
    modes: npt.NDArray[np.int8]
    blend: FloatArray
    target_positions_m: FloatArray
    t_mpc_s: FloatArray
    cost: FloatArray
    radius_m: FloatArray
    angular_speed_radps: FloatArray
    lead_gap_rad: FloatArray
    lag_gap_rad: FloatArray
    separation_error_m: FloatArray
    solver_ok: npt.NDArray[np.bool_]
    solve_time_us: FloatArray
    mpc_modes: npt.NDArray[np.int8]
    encircling_count: npt.NDArray[np.int64]
    tactics: npt.NDArray[np.int8]
    switch_times_s: dict[int, float] = field(default_factory=dict)

    def column(self, uav_id: int) -> int:
        """Return the column of ``uav_id``."""
        return self.uav_ids.index(uav_id)

    def min_separation_m(self) -> float:
        """Return the smallest horizontal distance between any two UAVs over the run [m]."""
        p = self.positions_m
        n = p.shape[1]
        best = math.inf
        for i in range(n):
            for j in range(i + 1, n):
                best = min(best, float(np.min(np.hypot(*(p[:, i] - p[:, j]).T))))
        return best


class ScriptedSwitch:
    """
    Scripted decisions (SPEC §7): the listed UAVs switch to ENCIRCLEMENT once within the gate.

    Every other UAV keeps FORMATION. The switch is latched. The target estimate is the true target.

    Parameters
    ----------
    encirclers : sequence of int
        UAVs that encircle.
    switch_distance_m : float
        Gate d <= switch_distance_m (SPEC §4.3, §9).
    target_index : int
        Which target.
    release_s : dict | None
        uav_id -> time at which the latch is released (the UAV rejoins the formation).

    """

    def __init__(self, encirclers: Sequence[int], switch_distance_m: float = 5.0,
                 target_index: int = 0, release_s: Mapping[int, float] | None = None) -> None:
        self.encirclers = tuple(encirclers)
        self.switch_distance_m = switch_distance_m
        self.target_index = target_index
        self.release_s = dict(release_s or {})
        self.switch_times_s: dict[int, float] = {}
        self._released: dict[int, float] = {}

    def __call__(self, t_s: float, state: SimState) -> dict[int, TacticInput]:
        """Return every UAV's TacticInput at ``t_s``."""
        k = self.target_index
        visible = bool(state.target_visible[k])
        tp = tuple(float(v) for v in state.target_positions_m[k])
        tv = tuple(float(v) for v in state.target_velocities_mps[k])
        decisions = {}
        for row, uav in enumerate(state.uav_ids):
            if uav in self._released:
                decisions[uav] = TacticInput(FORMATION, self._released[uav],
                                             tp if visible else None, tv if visible else None)
                continue
            if uav in self.switch_times_s and uav in self.release_s \
                    and t_s >= self.release_s[uav]:
                self._released[uav] = t_s
                decisions[uav] = TacticInput(FORMATION, t_s, tp, tv)
                continue
            if uav in self.encirclers and visible and uav not in self.switch_times_s:
                d = math.hypot(state.positions_m[row, 0] - tp[0],
                               state.positions_m[row, 1] - tp[1])
                if d <= self.switch_distance_m:
                    self.switch_times_s[uav] = t_s
            if uav in self.switch_times_s:
                decisions[uav] = TacticInput(ENCIRCLEMENT, self.switch_times_s[uav], tp, tv)
            else:
                decisions[uav] = TacticInput(FORMATION, 0.0, tp if visible else None,
                                             tv if visible else None)
        return decisions


class ClosedLoop:
    """
    N UAVs with their cores, a vectorised plant and the decision callback.

    Parameters
    ----------
    model : PlantModel
        The controllers' model.
    config : ControlConfig
        Control configuration of every core.
    mission : MissionGeometry
        Mission geometry.
    initial_positions_m : mapping
        uav_id -> (x, y) at t = 0 (at rest).
    targets : sequence of TargetSpec
        The targets.
    decide : callable
        ``decide(t_s, sim_state) -> {uav_id: TacticInput}`` at every MPC tick (missing ids keep
        theirs).
    sim : SimConfig | None
        Simulator settings.
    plant : PlantModel | None
        The simulated plant (default: ``model``; e.g. ``model.perturbed(...)``).
    cores : mapping | None
        Pre-built cores (uav_id -> UavControlCore); built from ``model``/``config`` when None.
    restarts_s : mapping | None
        uav_id -> mission time at which its core is replaced by a fresh one (a restarted node: it
        knows only its tactic input, ``tactic_since`` included, and the peers); rounded up to an
        MPC tick.

    """

    def __init__(self, model: PlantModel, config: ControlConfig, mission: MissionGeometry,
                 initial_positions_m: Mapping[int, Sequence[float]],
                 targets: Sequence[TargetSpec], decide: Decider, sim: SimConfig | None = None,
                 plant: PlantModel | None = None,
                 cores: Mapping[int, UavControlCore] | None = None,
                 restarts_s: Mapping[int, float] | None = None) -> None:
        self.restarts_s = dict(restarts_s or {})
        self.model = model
        self.config = config
        self.mission = mission
        self.sim = sim or SimConfig()
        self.plant = plant or model
        self.decide = decide
        self.uav_ids = tuple(sorted(int(k) for k in initial_positions_m))
        self.targets = tuple(targets)
        self.cores = dict(cores) if cores is not None else {
            uav: UavControlCore(uav, model, config, mission) for uav in self.uav_ids}
        n = len(self.uav_ids)
        self.state = np.zeros((n, 4))
        for row, uav in enumerate(self.uav_ids):
            self.state[row, :2] = initial_positions_m[uav]
        self.altitude = np.full(n, mission.altitude_m)
        ratio = config.mpc_dt_s * config.inner_rate_hz
        self._mpc_every = int(round(ratio))
        if abs(ratio - self._mpc_every) > 1e-9 or self._mpc_every < 1:
            raise ValueError('mpc_dt_s must be an integer number of inner-loop periods')

    def run(self) -> Trajectory:
        """
        Simulate the whole mission.

        Returns
        -------
        Trajectory
            The log.

        """
        cfg = self.config
        sim = self.sim
        ids = self.uav_ids
        n = len(ids)
        n_t = len(self.targets)
        dt = cfg.inner_dt_s
        k_total = int(round(sim.duration_s / dt))
        k_mpc = (k_total + self._mpc_every - 1) // self._mpc_every
        rng = np.random.default_rng(sim.seed)
        # Pre-drawn noise (no per-step generator calls).
        meas_noise = None
        if sim.position_noise_m > 0.0 or sim.velocity_noise_mps > 0.0:
            meas_noise = rng.standard_normal((k_total, n, 4))
            meas_noise[:, :, :2] *= sim.position_noise_m
            meas_noise[:, :, 2:] *= sim.velocity_noise_mps
        dt_plant = dt / sim.plant_substeps
        dist = None
        accel = np.zeros((n, 2))
        if sim.disturbance_accel_mps2 > 0.0:
            decay = math.exp(-dt_plant / sim.disturbance_tau_s)
            kick = sim.disturbance_accel_mps2 * math.sqrt(1.0 - decay * decay)
            dist = rng.standard_normal((k_total, sim.plant_substeps, n, 2)) * kick
            accel = rng.standard_normal((n, 2)) * sim.disturbance_accel_mps2
        t0 = np.array([t.position_m for t in self.targets], dtype=float).reshape(n_t, 2)
        tv = np.array([t.velocity_mps for t in self.targets], dtype=float).reshape(n_t, 2)
        appears = np.array([t.appears_s for t in self.targets], dtype=float)
        # Logs.
        k_log = k_total if sim.log_inner else k_mpc
        every = 1 if sim.log_inner else self._mpc_every
        positions = np.zeros((k_log, n, 2))
        velocities = np.zeros((k_log, n, 2))
        altitudes = np.zeros((k_log, n))
        setpoints = np.zeros((k_log, n, 3))
        modes = np.zeros((k_log, n), dtype=np.int8)
        blend = np.zeros((k_log, n))
        target_log = np.zeros((k_log, n_t, 2))
        t_log = np.zeros(k_log)
        mpc_t = np.zeros(k_mpc)
        nan_block = np.full((k_mpc, n), np.nan)
        cost, radius, omega = nan_block.copy(), nan_block.copy(), nan_block.copy()
        lead, lag, sep = nan_block.copy(), nan_block.copy(), nan_block.copy()
        solve_us = nan_block.copy()
        ok_log = np.ones((k_mpc, n), dtype=bool)
        mpc_modes = np.zeros((k_mpc, n), dtype=np.int8)
        enc_count = np.zeros((k_mpc, n), dtype=np.int64)
        tactic_log = np.zeros((k_mpc, n), dtype=np.int8)
        tactics: dict[int, TacticInput] = {uav: TacticInput() for uav in ids}
        outputs: dict[int, MpcOutput] = {}
        switch_times: dict[int, float] = {}
        needed: dict[int, set[int]] = {uav: set() for uav in ids}
        cores = [self.cores[uav] for uav in ids]
        restarts = dict(self.restarts_s)
        inputs = np.zeros((n, 2))
        buf = np.zeros((n, 4))
        state = self.state
        plant = self.plant
        z_d = np.zeros(n)
        meas = state
        j = 0
        for k in range(k_total):
            t = k * dt
            meas = state + meas_noise[k] if meas_noise is not None else state
            if k % self._mpc_every == 0:
                for uav, t_restart in list(restarts.items()):
                    if t >= t_restart:
                        row = ids.index(uav)
                        cores[row] = UavControlCore(uav, self.model, self.config, self.mission)
                        self.cores[uav] = cores[row]
                        needed[uav] = set()
                        del restarts[uav]
                targets_now = t0 + tv * t
                sim_state = SimState(t, ids, state[:, :2].copy(), state[:, 2:].copy(),
                                     targets_now, tv.copy(), appears <= t, dict(tactics),
                                     dict(outputs))
                tactics.update(self.decide(t, sim_state))
                for row, uav in enumerate(ids):
                    if tactics[uav].tactic == ENCIRCLEMENT and uav not in switch_times:
                        switch_times[uav] = tactics[uav].tactic_since_s
                rows = [tuple(float(v) for v in meas[r]) for r in range(n)]
                for row, uav in enumerate(ids):
                    peers = {}
                    for other_row, other in enumerate(ids):
                        if other == uav:
                            continue
                        m_o = rows[other_row]
                        if other in needed[uav]:
                            peers[other] = PeerInfo(tactics[other].tactic, (m_o[0], m_o[1]),
                                                    (m_o[2], m_o[3]), True)
                        else:
                            peers[other] = PeerInfo(tactics[other].tactic, (m_o[0], m_o[1]))
                    core = cores[row]
                    needed[uav] = core.needed_peer_odometry(t, rows[row], tactics[uav], peers)
                    for other in needed[uav]:
                        m_o = rows[ids.index(other)]
                        peers[other] = PeerInfo(tactics[other].tactic, (m_o[0], m_o[1]),
                                                (m_o[2], m_o[3]), True)
                    out = core.mpc_tick(t, rows[row], tactics[uav], peers)
                    outputs[uav] = out
                    cost[j, row] = out.cost
                    radius[j, row] = out.radius_m
                    omega[j, row] = out.angular_speed_radps
                    lead[j, row] = out.lead_gap_rad
                    lag[j, row] = out.lag_gap_rad
                    sep[j, row] = out.separation_error_m
                    solve_us[j, row] = out.solve_time_us
                    ok_log[j, row] = out.solver_ok
                    mpc_modes[j, row] = out.mode
                    enc_count[j, row] = out.encircling_count
                    tactic_log[j, row] = tactics[uav].tactic
                mpc_t[j] = t
                j += 1
            logging = k % every == 0
            kl = k // every
            for row in range(n):
                core = cores[row]
                m_r = meas[row]
                sp = core.inner_tick(t, (m_r[0], m_r[1], m_r[2], m_r[3]))
                inputs[row, 0] = sp[0]
                inputs[row, 1] = sp[1]
                z_d[row] = sp[2]
                if logging:
                    setpoints[kl, row] = sp
                    mode = core.mode_at(t)
                    modes[kl, row] = -1 if mode is None else mode
                    blend[kl, row] = core.blend_at(t)
            if logging:
                t_log[kl] = t
                positions[kl] = state[:, :2]
                velocities[kl] = state[:, 2:]
                altitudes[kl] = self.altitude
                target_log[kl] = t0 + tv * t
            for sub in range(sim.plant_substeps):
                if dist is not None:
                    accel *= decay
                    accel += dist[k, sub]
                    plant.step(state, inputs, dt_plant, accel, out=buf)
                else:
                    plant.step(state, inputs, dt_plant, out=buf)
                state, buf = buf, state
            self.altitude = plant.step_altitude(self.altitude, z_d, dt)  # type: ignore[assignment]
        self.state = state
        return Trajectory(ids, t_log, positions, velocities, altitudes,
                          setpoints, modes, blend, target_log, mpc_t[:j], cost[:j], radius[:j],
                          omega[:j], lead[:j], lag[:j], sep[:j], ok_log[:j], solve_us[:j],
                          mpc_modes[:j], enc_count[:j], tactic_log[:j], switch_times)


def simulate(model: PlantModel, config: ControlConfig, mission: MissionGeometry,
             initial_positions_m: Mapping[int, Sequence[float]], targets: Sequence[TargetSpec],
             decide: Decider, sim: SimConfig | None = None,
             plant: PlantModel | None = None) -> Trajectory:
    """
    Build a ``ClosedLoop`` and run it (see ``ClosedLoop`` for the parameters).

    Returns
    -------
    Trajectory
        The log.

    """
    return ClosedLoop(model, config, mission, initial_positions_m, targets, decide, sim,
                      plant).run()
