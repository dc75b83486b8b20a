"""
Training missions of fuzzy Q-learning with the real controllers in the loop (pure, no rclpy).

A mission (SPEC §6.3 Algorithm 1, §9 "Rewards and training"): N UAVs in line abreast (d_sep
apart) at a random position and heading fly at v_f along the heading for ``mission_s`` (120 s); a
random target (position in the formation's path, optionally slowly moving, threat and importance
uniform in [0, 1]) has a random encirclement capacity. The physics and the controllers are the
control package's closed-loop simulator (``uav_tactics_control.closed_loop.ClosedLoop`` with
``UavControlCore``: formation LMPC, FL + encirclement LMPC, the S-21 blend, the inner loop). Every
decision tick (= MPC tick, 0.5 s) each UAV that knows the target evaluates its fuzzy controller
with per-rule epsilon-greedy actions, and its executed tactic comes from the same
:class:`~uav_tactics_decision.logic.DecisionCore` as in flight (capacity rule with the other
UAVs' wishes, distances and tactics of the previous decision tick, the switch gate, the latch).

Choices where SPEC leaves one (simplest sound ones, stated here once):

* target knowledge: a UAV knows the target while some UAV within the communication radius of it
  (itself included) is within the sensing radius; the estimate is the true target state
  (noise-free sensing, no packet loss);
* targets are placed in the formation's path (along-track 0..28 m ahead, cross-track within the
  formation's width plus a margin), so that the approach, the gate and the encirclement occur;
  a fraction of targets moves slowly (<= 0.05 m/s, as the ``moving_target`` scenario);
* damage (SPEC §6.4) is drawn each step while d < 2 R_D; it ends the UAV's rewards and updates
  but the vehicle stays in the simulated physics (the closed-loop simulator cannot remove a
  vehicle), so the others' geometry is the one flown. This is a simplification, flagged here;
* speed (SIMPLIFICATION, flagged): the trainer runs the controllers' inner loop (FL set-points,
  blend, speed governor) at ``inner_rate_hz`` = 10 Hz instead of the flight's 50 Hz, which halves
  the cost of a mission; the MPCs (0.5 s), the decision period, the blend time, the gate and the
  latch are unchanged, and the plant is integrated exactly (ZOH) over each inner tick. Measured
  on one encirclement: final radius 1.0011 m at 10 Hz vs 0.9994 m at 50 Hz. ``--inner-rate-hz 50``
  trains with the flight rate;
* a latched encircler (SPEC §9 "Latch"; the paper has no latch) executes ENCIRCLEMENT whatever its
  wish, so its transitions are recorded with the action it executes, a_l = 1 for every rule, and
  the reward (28): the wish only matters, and is only credited, while the UAV is in FORMATION
  (the Q-values of encircling are learned from what encircling yields, those of formation from
  what formation yields; without this, a latched UAV's "formation" actions would earn 0 and
  inflate every near rule's encirclement preference);
* transitions into a latched state bootstrap with the value of ENCIRCLEMENT, the only action
  left (``next_latched``, see fql);
* counterfactual transitions (an addition to Algorithm 1): outside the switch gate a UAV in
  FORMATION keeps FORMATION whatever it wishes, so its own next state does not depend on the
  action vector; the transition of the flipped vector (1 - a_l) is then known exactly (same x',
  reward 0 if that vector wishes, else the formation reward) and is learned too. This removes
  the lock-in of rules that are visited only outside the gate (far distances, early in the
  mission), whose rarely explored action otherwise keeps a stale value;
* the formation reward (27) uses as desired distance of two chain neighbours their slot distance
  (d_sep for adjacent slots, as printed; 2 d_sep once a UAV between them left the chain);
* missions run in batches: the Q-table is frozen during a batch (one snapshot for all missions of
  the batch, which may run in parallel processes) and the batch's transitions are then applied in
  mission, step and UAV order by the sequential update of :class:`FuzzyQLearner`. With a batch of
  4 the policy lags the table by at most 3 missions of 1000.
"""

from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
import math
import multiprocessing
import time
from typing import Callable, Mapping, Sequence

import numpy as np
import numpy.typing as npt

from uav_tactics_decision.fql import damage_step, fuzzy_output, FuzzyQLearner, RewardConfig
from uav_tactics_decision.fuzzy import firing_strengths, N_RULES, WISH_THRESHOLD
from uav_tactics_decision.logic import (DecisionConfig, DecisionCore, ENCIRCLEMENT, FORMATION,
                                        PeerTactic)
from uav_tactics_decision.rulebase import LearningFactors, REWARD_MODES

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class TrainingConfig:
    """
    The training scenario (recorded in the rule base file).

    Attributes
    ----------
    n_uavs : int
        UAVs per mission.
    mission_s : float
        Mission length [s] (sim time).
    decision_period_s : float
        Decision period delta = MPC tick [s].
    inner_rate_hz : float
        Inner-loop rate of the controllers [Hz] (flight: 50; training default 10, see above).
    d_sep_m : float
        Line-abreast spacing [m].
    speed_mps : float
        Formation speed v_f [m/s].
    initial_offset_m : float
        Standard deviation of each UAV's initial offset from its slot [m] (clipped at 2 sigma).
    sensing_radius_m, communication_radius_m : float
        r_s and r_c [m].
    switch_distance_m : float
        Switch gate [m].
    target_timeout_s : float
        A target unknown for this long releases the latch [s].
    target_ahead_m : tuple
        Range of the target's initial along-track distance from the formation's line [m].
    target_cross_margin_m : float
        Cross-track range beyond the formation's outer UAVs [m].
    moving_fraction : float
        Fraction of missions with a moving target.
    target_max_speed_mps : float
        Speed bound of a moving target [m/s].
    capacity : int
        Encirclement capacity of the target; 0: uniform in 1..n_uavs per mission.
    model : str
        Plant and controller model name (config/models.yaml).
    reward : RewardConfig
        Rewards and damage model.

    """

    n_uavs: int = 3
    mission_s: float = 120.0
    decision_period_s: float = 0.5
    inner_rate_hz: float = 10.0
    d_sep_m: float = 1.7
    speed_mps: float = 0.2
    initial_offset_m: float = 0.2
    sensing_radius_m: float = 30.0
    communication_radius_m: float = 50.0
    switch_distance_m: float = 5.0
    target_timeout_s: float = 5.0
    target_ahead_m: tuple[float, float] = (0.0, 28.0)
    target_cross_margin_m: float = 3.0
    moving_fraction: float = 0.3
    target_max_speed_mps: float = 0.05
    capacity: int = 0
    model: str = 'R1'
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.n_uavs, int) or self.n_uavs < 1:
            raise ValueError(f'n_uavs must be an integer >= 1; got {self.n_uavs!r}')
        if not isinstance(self.capacity, int) or not 0 <= self.capacity:
            raise ValueError(f'capacity must be an integer >= 0; got {self.capacity!r}')
        for name in ('mission_s', 'decision_period_s', 'inner_rate_hz', 'd_sep_m', 'speed_mps',
                     'sensing_radius_m', 'communication_radius_m', 'target_timeout_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be finite and > 0; got {value!r}')
        lo, hi = self.target_ahead_m
        if not lo <= hi:
            raise ValueError(f'target_ahead_m must be (min, max); got {self.target_ahead_m!r}')
        if not 0.0 <= self.moving_fraction <= 1.0:
            raise ValueError(f'moving_fraction must be in [0, 1]; got {self.moving_fraction!r}')

    def as_dict(self) -> dict[str, object]:
        """Return the scenario as plain values (the rule base's ``training_scenario``)."""
        d = asdict(self)
        d['simulator'] = 'uav_tactics_control.closed_loop.ClosedLoop + UavControlCore'
        return d


@dataclass(frozen=True)
class MissionSpec:
    """One random training mission (all positions in ``world`` [m])."""

    heading_rad: float
    leader_start_m: tuple[float, float]
    initial_offsets_m: tuple[tuple[float, float], ...]
    target_position_m: tuple[float, float]
    target_velocity_mps: tuple[float, float]
    threat: float
    importance: float
    capacity: int


def sample_mission(rng: np.random.Generator, config: TrainingConfig) -> MissionSpec:
    """Draw a random mission: formation pose, initial offsets, target and capacity."""
    n = config.n_uavs
    heading = float(rng.uniform(-math.pi, math.pi))
    start = tuple(float(v) for v in rng.uniform(-10.0, 10.0, 2))
    sigma = config.initial_offset_m
    offsets = tuple((float(a), float(b)) for a, b in np.clip(
        rng.normal(0.0, sigma, (n, 2)), -2.0 * sigma, 2.0 * sigma))
    fwd = np.array([math.cos(heading), math.sin(heading)])
    right = np.array([math.sin(heading), -math.cos(heading)])
    width = (n - 1) * config.d_sep_m
    ahead = rng.uniform(*config.target_ahead_m)
    cross = rng.uniform(-config.target_cross_margin_m, width + config.target_cross_margin_m)
    target = np.asarray(start) + ahead * fwd + cross * right
    velocity = (0.0, 0.0)
    if rng.random() < config.moving_fraction:
        speed = rng.uniform(0.0, config.target_max_speed_mps)
        angle = rng.uniform(-math.pi, math.pi)
        velocity = (float(speed * math.cos(angle)), float(speed * math.sin(angle)))
    capacity = config.capacity if config.capacity > 0 else int(rng.integers(1, n + 1))
    return MissionSpec(heading, start, offsets, (float(target[0]), float(target[1])), velocity,
                       float(rng.random()), float(rng.random()), capacity)


@dataclass
class MissionResult:
    """
    The transitions and summary of one mission.

    ``phi``, ``actions``, ``phi_next``: (T, 45); ``rewards``, ``terminal``, ``next_latched``,
    ``counterfactual``, ``uav``, ``step``: (T,), in step then UAV order (a counterfactual row
    follows its real one). ``mission_return``: undiscounted sum of the real rewards per UAV,
    averaged over the UAVs.
    """

    phi: npt.NDArray[np.float64]
    actions: npt.NDArray[np.int8]
    rewards: npt.NDArray[np.float64]
    phi_next: npt.NDArray[np.float64]
    terminal: npt.NDArray[np.bool_]
    next_latched: npt.NDArray[np.bool_]
    counterfactual: npt.NDArray[np.bool_]
    uav: npt.NDArray[np.int64]
    step: npt.NDArray[np.int64]
    mission_return: float
    encirclers: int
    damaged: int
    wish_fraction: float
    wall_s: float


class _MissionDecider:
    """The decide callback of one mission: fuzzy wishes with exploration, DecisionCore, rewards."""

    def __init__(self, spec: MissionSpec, config: TrainingConfig, slots: Mapping[int, np.ndarray],
                 learner: FuzzyQLearner, eps_exp: float, rng: np.random.Generator) -> None:
        from uav_tactics_control.core import TacticInput  # the control core's input type
        self._tactic_input = TacticInput
        self.spec = spec
        self.config = config
        self.learner = learner
        self.eps = eps_exp
        self.rng = rng
        self.ids = tuple(sorted(slots))
        self.slots = slots
        dcfg = DecisionConfig(max_encirclers=spec.capacity,
                              switch_distance_m=config.switch_distance_m,
                              target_timeout_s=config.target_timeout_s)
        self.cores = {uav: DecisionCore(uav, dcfg) for uav in self.ids}
        n = len(self.ids)
        self.damaged = np.zeros(n, dtype=bool)
        self.prev = [PeerTactic(uav, False, math.nan, FORMATION) for uav in self.ids]
        self.pending: list[tuple[int, np.ndarray, np.ndarray, bool] | None] = [None] * n
        self.tactic = np.zeros(n, dtype=np.int64)
        self._all_ones = np.ones(N_RULES, dtype=np.int8)
        self.slot_dist = [[float(np.hypot(*(slots[a] - slots[b]))) for b in self.ids]
                          for a in self.ids]
        self.returns = np.zeros(n)
        self.rows: dict[str, list] = {
            k: [] for k in ('phi', 'a', 'r', 'phin', 'term', 'latched', 'cf', 'uav', 'k')}
        self.k = 0
        self.wishes = 0
        self.decisions = 0

    def _rewards(self, pos: np.ndarray, target: np.ndarray) -> tuple[list[float], list[float]]:
        """Return (27) and corrected (28) of every UAV on the current geometry (plain floats)."""
        cfg = self.config
        n = len(self.ids)
        d_sep = cfg.d_sep_m
        r_e_m = cfg.reward.radius_m
        p = pos.tolist()
        r_f = [0.0] * n
        r_e = [0.0] * n
        chain = [row for row in range(n) if self.tactic[row] == FORMATION]
        for c, row in enumerate(chain):
            worst = -1.0
            for nb in (c - 1, c + 1):
                if 0 <= nb < len(chain):
                    other = chain[nb]
                    dist = math.hypot(p[row][0] - p[other][0], p[row][1] - p[other][1])
                    want = self.slot_dist[row][other]
                    worst = max(worst, abs(want - dist) / d_sep)
            # (27); a UAV without formation neighbours has nothing to keep: 1.
            r_f[row] = 1.0 if worst < 0.0 else max(1.0 - worst, 0.0)
        ring = [row for row in range(n) if self.tactic[row] == ENCIRCLEMENT]
        n_e = len(ring)
        if n_e:
            tx, ty = float(target[0]), float(target[1])
            polar = sorted((math.atan2(p[row][1] - ty, p[row][0] - tx), row) for row in ring)
            ideal = TWO_PI / n_e
            for idx, (ang, row) in enumerate(polar):
                radius = math.hypot(p[row][0] - tx, p[row][1] - ty)
                value = 1.0 - abs(r_e_m - radius) / r_e_m
                if n_e > 1:
                    lead = (polar[(idx + 1) % n_e][0] - ang) % TWO_PI
                    lag = (ang - polar[idx - 1][0]) % TWO_PI
                    value -= n_e / TWO_PI * max(abs(lead - ideal), abs(lag - ideal))
                r_e[row] = max(value, 0.0)  # corrected (28), SPEC §6.4
        return r_f, r_e

    def __call__(self, t_s: float, state: object) -> dict[int, object]:
        cfg = self.config
        spec = self.spec
        pos = state.positions_m  # type: ignore[attr-defined]
        target = state.target_positions_m[0]  # type: ignore[attr-defined]
        tvel = state.target_velocities_mps[0]  # type: ignore[attr-defined]
        n = len(self.ids)
        d = np.hypot(pos[:, 0] - target[0], pos[:, 1] - target[1])
        # Knowledge: sensed by a UAV within r_c (itself included).
        sensing = d <= cfg.sensing_radius_m
        pair = np.hypot(pos[:, None, 0] - pos[None, :, 0], pos[:, None, 1] - pos[None, :, 1])
        heard = np.any((pair <= cfg.communication_radius_m) & sensing[None, :], axis=1)
        known = heard.tolist()
        dl = d.tolist()
        phi_all = [firing_strengths(spec.threat, spec.importance, dl[row]) if known[row] else None
                   for row in range(n)]
        # Close the transitions of the previous tick: reward on the state after the step.
        if self.k > 0:
            r_f, r_e = self._rewards(pos, target)
            was_damaged = self.damaged.copy()
            self.damaged = damage_step(self.rng, self.damaged, d, spec.threat,
                                       cfg.decision_period_s, cfg.reward)
            weighted = cfg.reward.reward_mode == 'importance_weighted'
            eta = spec.importance
            for row in range(n):
                pend = self.pending[row]
                if pend is None:
                    continue
                k_prev, phi, act, wished, closed = pend
                encircling = bool(self.tactic[row] == ENCIRCLEMENT)
                formation_r = (1.0 - eta) * r_f[row] if weighted else r_f[row]
                # Algorithm 1 line 10 (see fql.step_reward, the same rule on arrays).
                if self.damaged[row]:
                    r = 0.0
                elif wished:
                    r = (eta * r_e[row] if weighted else r_e[row]) if encircling else 0.0
                else:
                    r = 0.0 if encircling else formation_r
                newly = bool(self.damaged[row] and not was_damaged[row])
                phin = phi_all[row]
                term = newly or phin is None
                phin = phi if phin is None else phin
                self._record(phi, act, r, phin, term, encircling, row, k_prev, False)
                self.returns[row] += r
                self.pending[row] = None
                if closed and not encircling and not self.damaged[row]:
                    # Outside the gate the wish cannot change this UAV's own next state (it
                    # keeps FORMATION either way), so the flipped action vector's transition is
                    # known exactly: same x', reward 0 if it wishes, else the formation reward.
                    flipped = (1 - act).astype(np.int8)
                    wish_f = float(phi @ flipped) >= WISH_THRESHOLD
                    self._record(phi, flipped, 0.0 if wish_f else formation_r, phin, term,
                                 False, row, k_prev, True)
        # Decide: wishes with exploration, then the flight logic.
        idx = [row for row in range(n) if known[row] and not self.damaged[row]]
        wish = [False] * n
        if idx:
            acts = self.learner.select_actions(len(idx), self.eps)
            _, u = fuzzy_output(np.array([phi_all[row] for row in idx]), acts)
            for j, row in enumerate(idx):
                wish[row] = bool(u[j])
                if self.tactic[row] == ENCIRCLEMENT:
                    # Latched: the executed tactic is ENCIRCLEMENT whatever the wish, so the
                    # transition is recorded with the action executed (a_l = 1 for every rule).
                    self.pending[row] = (self.k, phi_all[row], self._all_ones, True, False)
                else:
                    closed = dl[row] > cfg.switch_distance_m
                    self.pending[row] = (self.k, phi_all[row], acts[j], bool(u[j]), closed)
            self.wishes += int(u.sum())
            self.decisions += len(idx)
        out = {}
        tp = (float(target[0]), float(target[1]))
        tv = (float(tvel[0]), float(tvel[1]))
        p = pos.tolist()
        r_c = cfg.communication_radius_m
        for row, uav in enumerate(self.ids):
            others = [peer for other, peer in enumerate(self.prev) if other != row
                      and math.hypot(p[row][0] - p[other][0], p[row][1] - p[other][1]) <= r_c]
            dec = self.cores[uav].step(t_s, 1 if known[row] else 0, t_s if known[row] else None,
                                       dl[row] if known[row] else math.nan, wish[row], others)
            self.tactic[row] = dec.tactic
            lost = not known[row] and dec.tactic == FORMATION
            out[uav] = self._tactic_input(dec.tactic, dec.tactic_since_s,
                                          None if lost else tp, None if lost else tv,
                                          None if lost else t_s)
        self.prev = [PeerTactic(uav, wish[row], dl[row] if known[row] else math.nan,
                                int(self.tactic[row])) for row, uav in enumerate(self.ids)]
        self.k += 1
        return out

    def _record(self, phi: np.ndarray, act: np.ndarray, r: float, phin: np.ndarray, term: bool,
                latched: bool, row: int, k: int, counterfactual: bool) -> None:
        rows = self.rows
        rows['cf'].append(counterfactual)
        rows['phi'].append(phi)
        rows['a'].append(act)
        rows['r'].append(r)
        rows['phin'].append(phin)
        rows['term'].append(term)
        rows['latched'].append(latched)
        rows['uav'].append(self.ids[row])
        rows['k'].append(k)


_MODEL_CACHE: dict[str, object] = {}


def _model_and_control(config: TrainingConfig) -> tuple[object, object]:
    from uav_tactics_control.core import ControlConfig
    from uav_tactics_control.model import PlantModel
    if config.model not in _MODEL_CACHE:
        _MODEL_CACHE[config.model] = PlantModel.from_config(config.model)
    control = ControlConfig(mpc_dt_s=config.decision_period_s, inner_rate_hz=config.inner_rate_hz)
    return _MODEL_CACHE[config.model], control


def run_mission(spec: MissionSpec, q_table: npt.NDArray[np.float64], eps_exp: float,
                config: TrainingConfig, factors: LearningFactors, seed: int) -> MissionResult:
    """
    Simulate one mission with a frozen Q-table snapshot and return its transitions.

    Parameters
    ----------
    spec
        The mission.
    q_table
        Q-table (45, 2) used for the actions (not modified).
    eps_exp
        Exploration probability of this mission.
    config
        Training scenario.
    factors
        Learning factors (only for the learner's construction; no update happens here).
    seed
        Seed of the mission's exploration and damage draws.

    Returns
    -------
    MissionResult
        Transitions in step and UAV order, and the mission's summary.

    """
    from uav_tactics_control.closed_loop import ClosedLoop, SimConfig, TargetSpec
    from uav_tactics_control.mission import FormationPath, MissionGeometry, PathLeg

    wall0 = time.perf_counter()
    model, control = _model_and_control(config)
    n = config.n_uavs
    ids = tuple(range(1, n + 1))
    fwd = np.array([math.cos(spec.heading_rad), math.sin(spec.heading_rad)])
    right = np.array([math.sin(spec.heading_rad), -math.cos(spec.heading_rad)])
    slots = {uav: (uav - 1) * config.d_sep_m * right for uav in ids}
    start = np.asarray(spec.leader_start_m)
    path = FormationPath(start_m=tuple(start),
                         legs=(PathLeg(config.mission_s + 1000.0,
                                       tuple(config.speed_mps * fwd)),))
    mission = MissionGeometry(path=path, slots_m={u: tuple(s) for u, s in slots.items()},
                              setpoint_box=((-1000.0, 1000.0), (-1000.0, 1000.0), (0.0, 3.0)))
    initial = {u: tuple(start + slots[u] + np.asarray(spec.initial_offsets_m[u - 1]))
               for u in ids}
    rng = np.random.default_rng(seed)
    learner = FuzzyQLearner(factors, rng, q_table=q_table)
    decider = _MissionDecider(spec, config, slots, learner, eps_exp, rng)
    target = TargetSpec(spec.target_position_m, spec.target_velocity_mps)
    loop = ClosedLoop(model, control, mission, initial, [target],
                      decider,  # type: ignore[arg-type]
                      SimConfig(duration_s=config.mission_s, plant_substeps=1, seed=seed))
    loop.run()
    rows = decider.rows
    count = len(rows['r'])
    return MissionResult(
        phi=np.array(rows['phi']).reshape(count, N_RULES),
        actions=np.array(rows['a'], dtype=np.int8).reshape(count, N_RULES),
        rewards=np.array(rows['r'], dtype=np.float64),
        phi_next=np.array(rows['phin']).reshape(count, N_RULES),
        terminal=np.array(rows['term'], dtype=bool),
        next_latched=np.array(rows['latched'], dtype=bool),
        counterfactual=np.array(rows['cf'], dtype=bool),
        uav=np.array(rows['uav'], dtype=np.int64),
        step=np.array(rows['k'], dtype=np.int64),
        mission_return=float(decider.returns.mean()),
        encirclers=int(np.sum(decider.tactic == ENCIRCLEMENT)),
        damaged=int(decider.damaged.sum()),
        wish_fraction=decider.wishes / max(decider.decisions, 1),
        wall_s=time.perf_counter() - wall0)


def _run_job(job: tuple) -> MissionResult:
    return run_mission(*job)


@dataclass
class TrainingResult:
    """Outcome of :func:`train`: the table, per-mission summaries and timing."""

    q_table: npt.NDArray[np.float64]
    returns: npt.NDArray[np.float64]
    encirclers: npt.NDArray[np.int64]
    damaged: npt.NDArray[np.int64]
    wish_fraction: npt.NDArray[np.float64]
    specs: list[MissionSpec]
    wall_s: float
    transitions: int


ProgressCallback = Callable[[int, MissionResult], None]


def train(config: TrainingConfig, factors: LearningFactors, missions: int, seed: int,
          batch_size: int = 4, workers: int = 1,
          progress: ProgressCallback | None = None) -> TrainingResult:
    """
    Run fuzzy Q-learning over ``missions`` random missions (Algorithm 1, batched).

    Parameters
    ----------
    config
        Training scenario.
    factors
        Learning factors (alpha_q, gamma_q, exploration schedule, decision period).
    missions
        Number of missions (epochs).
    seed
        Master seed: missions, exploration and damage draws are derived from it, so a run is
        reproducible for a given batch size, independently of ``workers``.
    batch_size
        Missions simulated with one frozen table snapshot.
    workers
        Processes simulating the missions of a batch (1: in this process).
    progress
        Called after every mission with (mission index, result).

    Returns
    -------
    TrainingResult
        The learned Q-table and per-mission summaries.

    """
    if missions < 1 or batch_size < 1 or workers < 1:
        raise ValueError('missions, batch_size and workers must be >= 1')
    if config.reward.reward_mode not in REWARD_MODES:
        raise ValueError(f'unknown reward_mode {config.reward.reward_mode!r}')
    if abs(factors.decision_period_s - config.decision_period_s) > 1e-12:
        raise ValueError('the learning factors and the scenario disagree on decision_period_s')
    wall0 = time.perf_counter()
    root = np.random.SeedSequence(seed)
    mission_seq, run_seq = root.spawn(2)
    spec_rng = np.random.default_rng(mission_seq)
    specs = [sample_mission(spec_rng, config) for _ in range(missions)]
    run_seeds = [int(s.generate_state(1)[0]) for s in run_seq.spawn(missions)]
    learner = FuzzyQLearner(factors, np.random.default_rng(root.spawn(1)[0]))
    returns = np.zeros(missions)
    enc = np.zeros(missions, dtype=np.int64)
    dmg = np.zeros(missions, dtype=np.int64)
    wish = np.zeros(missions)
    transitions = 0
    pool = None
    if workers > 1:
        ctx = multiprocessing.get_context('fork')
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        for first in range(0, missions, batch_size):
            chunk = range(first, min(first + batch_size, missions))
            snapshot = learner.q.copy()
            jobs = [(specs[m], snapshot, learner.exploration(m, missions), config, factors,
                     run_seeds[m]) for m in chunk]
            results: Sequence[MissionResult]
            if pool is not None:
                results = list(pool.map(_run_job, jobs))
            else:
                results = [_run_job(job) for job in jobs]
            for m, res in zip(chunk, results):
                if res.rewards.size:
                    learner.update(res.phi, res.actions, res.rewards, res.phi_next, res.terminal,
                                   alpha_q=learner.learning_rate(m, missions),
                                   next_latched=res.next_latched)
                transitions += int(res.rewards.size)
                returns[m] = res.mission_return
                enc[m] = res.encirclers
                dmg[m] = res.damaged
                wish[m] = res.wish_fraction
                if progress is not None:
                    progress(m, res)
    finally:
        if pool is not None:
            pool.shutdown()
    return TrainingResult(learner.q.copy(), returns, enc, dmg, wish, specs,
                          time.perf_counter() - wall0, transitions)
