"""
Fuzzy Q-learning of the rule consequents (SPEC §6.2-6.5), pure numpy, vectorised over UAVs.

One Q-table ``q`` of shape (45, 2) is shared by all UAVs; every UAV's transition updates it. Per
decision step and UAV (a row of a batch):

* each rule l picks its action a_l epsilon-greedily (exploration per UAV and per rule; ties of the
  greedy choice broken at random): :meth:`FuzzyQLearner.select_actions`;
* s = sum_l phi_l a_l and U = s >= 0.5 (21); Q(x) = sum_l phi_l q(l, a_l) (23):
  :func:`fuzzy_output`, :func:`q_value`;
* after the step: Q*(x') = sum_l phi'_l max_a q(l, a) (24), E = r + gamma_q Q*(x') - Q(x) (25) and
  q(l, a_l) += alpha_q E phi_l for every rule (26): :meth:`FuzzyQLearner.update`.

Choices where SPEC leaves one (simplest sound ones):

* the transitions of one decision step (all UAVs of all missions of a batch) are applied one after
  the other, each with the table as left by the previous one (as if the UAVs updated in turn);
* a UAV latched in ENCIRCLEMENT (SPEC §9; not in the paper) can no longer choose formation, so
  a transition into a latched state bootstraps with sum_l phi'_l q(l, 1) instead of Q* (24);
* the step on which a UAV is damaged is terminal (Q*(x') = 0): a damaged UAV earns 0 for the rest
  of the epoch, so its value is 0, and it generates no further updates (SPEC §6.2). A time-limit
  truncation bootstraps with Q* as usual;
* rewards follow the wish U_t (Algorithm 1 line 10): a UAV that wishes gets (28) only while it
  executes ENCIRCLEMENT, else 0 (outside the switch gate, or it lost the capacity rule: SPEC §9); a
  UAV that does not wish gets (27) while in FORMATION, and 0 while latched in ENCIRCLEMENT (it is
  not in the chain; the trainer records a latched UAV's transitions with a_l = 1, see
  train_env). A formation UAV without formation neighbours (27) gets 1 (nothing to keep).
"""

from dataclasses import dataclass
import math

import numpy as np
import numpy.typing as npt

from uav_tactics_decision.fuzzy import N_RULES, WISH_THRESHOLD
from uav_tactics_decision.rulebase import LearningFactors, REWARD_MODES

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class RewardConfig:
    """
    Rewards (27)/(28) and the damage model of SPEC §6.4.

    ``reward_mode``: ``paper`` (rewards as (27) and corrected (28)) or ``importance_weighted`` (r^e
    <- eta r^e, r^f <- (1 - eta) r^f); ``d_sep_m``: formation separation [m]; ``radius_m``: the
    encirclement radius r_e = R_D [m]; ``danger_radius_m``: damage zone radius (2 R_D) [m];
    ``hazard_rate_per_s``: lambda of the damage hazard lambda eps_thr inside the zone [1/s].
    """

    reward_mode: str = 'importance_weighted'
    d_sep_m: float = 1.7
    radius_m: float = 1.0
    danger_radius_m: float = 2.0
    hazard_rate_per_s: float = 1.0 / 60.0

    def __post_init__(self) -> None:
        if self.reward_mode not in REWARD_MODES:
            raise ValueError(
                f'reward_mode must be one of {REWARD_MODES}; got {self.reward_mode!r}')
        for name in ('d_sep_m', 'radius_m'):
            if not getattr(self, name) > 0.0:
                raise ValueError(f'{name} must be > 0; got {getattr(self, name)!r}')
        if not (self.danger_radius_m >= 0.0 and self.hazard_rate_per_s >= 0.0):
            raise ValueError('danger_radius_m and hazard_rate_per_s must be >= 0')


def formation_reward(neighbour_distances_m: npt.ArrayLike, d_sep_m: float = 1.7,
                     desired_m: npt.ArrayLike | None = None) -> npt.NDArray[np.float64]:
    """
    Return the formation reward (27): max(1 - max_j |d_sep - d_ij| / d_sep, 0).

    Parameters
    ----------
    neighbour_distances_m
        Shape ``(..., k)``: distances to the (at most 2) formation neighbours [m], NaN for a
        missing neighbour. A UAV without any neighbour gets 1.
    d_sep_m
        Desired separation [m].
    desired_m
        Optional desired distance of each neighbour pair (default d_sep). After a UAV leaves the
        chain its neighbours keep their slots, so their desired distance is the slot distance
        (e.g. 2 d_sep): the error is then |desired - d_ij| / d_sep.

    Returns
    -------
    numpy.ndarray
        Shape ``(...)``, values in [0, 1].

    """
    d = np.asarray(neighbour_distances_m, dtype=np.float64)
    want = d_sep_m if desired_m is None else np.asarray(desired_m, dtype=np.float64)
    err = np.abs(want - d) / d_sep_m
    worst = np.max(np.where(np.isnan(err), 0.0, err), axis=-1)
    return np.maximum(1.0 - worst, 0.0)


def encirclement_reward(radius_m: npt.ArrayLike, lead_gap_rad: npt.ArrayLike,
                        lag_gap_rad: npt.ArrayLike, n_encircling: npt.ArrayLike,
                        r_e_m: float = 1.0) -> npt.NDArray[np.float64]:
    """
    Return the corrected encirclement reward (28) of SPEC §6.4.

    r^e = max(1 - |r_e - r_i| / r_e
              - (N_e / 2 pi) max(|gap_lead - 2 pi/N_e|, |gap_lag - 2 pi/N_e|), 0)
    with wrapped gaps in [0, 2 pi); the angular term is 0 when N_e = 1.

    Parameters
    ----------
    radius_m
        Distance r_i of the UAV to the target [m].
    lead_gap_rad, lag_gap_rad
        Angular gaps to the leading and lagging encircling neighbours [rad] (ignored if N_e = 1).
    n_encircling
        N_e, the number of UAVs encircling the target (>= 1).
    r_e_m
        Desired radius r_e = R_D [m].

    Returns
    -------
    numpy.ndarray
        Values in [0, 1], the broadcast shape of the inputs.

    """
    r = np.asarray(radius_m, dtype=np.float64)
    n_e = np.maximum(np.asarray(n_encircling, dtype=np.float64), 1.0)
    ideal = TWO_PI / n_e
    lead = np.mod(np.asarray(lead_gap_rad, dtype=np.float64), TWO_PI)
    lag = np.mod(np.asarray(lag_gap_rad, dtype=np.float64), TWO_PI)
    ang = n_e / TWO_PI * np.maximum(np.abs(lead - ideal), np.abs(lag - ideal))
    ang = np.where(n_e > 1.0, np.nan_to_num(ang, nan=1.0), 0.0)
    return np.maximum(1.0 - np.abs(r_e_m - r) / r_e_m - ang, 0.0)


def step_reward(wish: npt.ArrayLike, encircling: npt.ArrayLike, r_formation: npt.ArrayLike,
                r_encirclement: npt.ArrayLike, importance: npt.ArrayLike, damaged: npt.ArrayLike,
                reward_mode: str = 'importance_weighted') -> npt.NDArray[np.float64]:
    """
    Return r_{t+1} of Algorithm 1 line 10 for a batch of UAVs.

    Parameters
    ----------
    wish
        U_t (bool): the fuzzy decision of the step.
    encircling
        Whether the UAV executes ENCIRCLEMENT after the step (bool).
    r_formation, r_encirclement
        (27) and (28) evaluated on the UAV's state after the step.
    importance
        eta of the target.
    damaged
        Whether the UAV is damaged (then r = 0).
    reward_mode
        ``paper`` or ``importance_weighted``.

    Returns
    -------
    numpy.ndarray
        The rewards, the broadcast shape of the inputs.

    """
    if reward_mode not in REWARD_MODES:
        raise ValueError(f'reward_mode must be one of {REWARD_MODES}; got {reward_mode!r}')
    u = np.asarray(wish, dtype=bool)
    enc = np.asarray(encircling, dtype=bool)
    r_f = np.asarray(r_formation, dtype=np.float64)
    r_e = np.asarray(r_encirclement, dtype=np.float64)
    if reward_mode == 'importance_weighted':
        eta = np.asarray(importance, dtype=np.float64)
        r_f = (1.0 - eta) * r_f
        r_e = eta * r_e
    r = np.where(u, np.where(enc, r_e, 0.0), np.where(enc, 0.0, r_f))
    return np.where(np.asarray(damaged, dtype=bool), 0.0, r)


def damage_probability(threat: npt.ArrayLike, dt_s: float,
                       hazard_rate_per_s: float = 1.0 / 60.0) -> npt.NDArray[np.float64]:
    """Return the probability 1 - exp(-lambda eps_thr dt) of damage in one step inside the zone."""
    return -np.expm1(-hazard_rate_per_s * np.asarray(threat, dtype=np.float64) * dt_s)


def damage_step(rng: np.random.Generator, damaged: npt.ArrayLike, distance_m: npt.ArrayLike,
                threat: npt.ArrayLike, dt_s: float, config: RewardConfig = RewardConfig(),
                ) -> npt.NDArray[np.bool_]:
    """
    Draw the damage of one step (SPEC §6.4): inside d < danger_radius_m, w.p. the hazard.

    Returns the new damaged flags (damage is permanent).
    """
    dmg = np.asarray(damaged, dtype=bool)
    d = np.asarray(distance_m, dtype=np.float64)
    p = damage_probability(threat, dt_s, config.hazard_rate_per_s)
    hit = (d < config.danger_radius_m) & (rng.random(np.broadcast_shapes(dmg.shape, d.shape)) < p)
    return dmg | hit


def fuzzy_output(phi: npt.ArrayLike, actions: npt.ArrayLike
                 ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Return s = sum_l phi_l a_l and U = s >= 0.5 (21) for batches ``(..., 45)``."""
    s = np.einsum('...l,...l->...', np.asarray(phi, dtype=np.float64),
                  np.asarray(actions, dtype=np.float64))
    s = np.clip(s, 0.0, 1.0)
    return s, s >= WISH_THRESHOLD


def q_value(q_table: npt.NDArray[np.float64], phi: npt.ArrayLike,
            actions: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return Q(x) = sum_l phi_l q(l, a_l) (23) for batches ``(..., 45)``."""
    a = np.asarray(actions, dtype=np.int64)
    chosen = np.where(a == 1, q_table[:, 1], q_table[:, 0])
    return np.einsum('...l,...l->...', np.asarray(phi, dtype=np.float64), chosen)


def q_star(q_table: npt.NDArray[np.float64], phi: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return Q*(x) = sum_l phi_l max_a q(l, a) (24) for batches ``(..., 45)``."""
    return np.asarray(phi, dtype=np.float64) @ q_table.max(axis=1)


class FuzzyQLearner:
    """
    The shared Q-table with epsilon-greedy rule actions and the FQL update.

    Parameters
    ----------
    factors
        Learning factors (alpha_q, gamma_q, exploration schedule).
    rng
        Seeded generator used for exploration and tie breaking.
    q_table
        Initial table (45, 2); zeros by default (Algorithm 1 line 1).

    """

    def __init__(self, factors: LearningFactors, rng: np.random.Generator,
                 q_table: npt.ArrayLike | None = None) -> None:
        self.factors = factors
        self._rng = rng
        if q_table is None:
            self.q = np.zeros((N_RULES, 2))
        else:
            q = np.array(q_table, dtype=np.float64)
            if q.shape != (N_RULES, 2) or not np.all(np.isfinite(q)):
                raise ValueError(
                    f'q_table must be finite with shape ({N_RULES}, 2); got {q.shape}')
            self.q = q

    @staticmethod
    def _linear(start: float, end: float, mission: int, n_missions: int) -> float:
        if n_missions <= 1:
            return start
        frac = min(max(mission / (n_missions - 1), 0.0), 1.0)
        return start + (end - start) * frac

    def exploration(self, mission: int, n_missions: int) -> float:
        """Return eps_exp of a mission (0-based), decayed linearly from start to end."""
        f = self.factors
        return self._linear(f.eps_exp_start, f.eps_exp_end, mission, n_missions)

    def learning_rate(self, mission: int, n_missions: int) -> float:
        """Return alpha_q of a mission (0-based), decayed linearly to alpha_q_end."""
        f = self.factors
        return self._linear(f.alpha_q, f.alpha_q_end, mission, n_missions)  # type: ignore

    def select_actions(self, n: int, eps_exp: float) -> npt.NDArray[np.int8]:
        """
        Choose every rule's action for n UAVs (rows): random w.p. eps_exp, else greedy.

        Ties of the greedy choice are broken at random, independently per UAV and rule.
        Returns shape (n, 45), values 0/1.
        """
        q0 = self.q[:, 0]
        q1 = self.q[:, 1]
        rng = self._rng
        greedy = np.broadcast_to(q1 > q0, (n, N_RULES))
        tie = q1 == q0
        if tie.any():
            greedy = greedy | (tie & (rng.random((n, N_RULES)) < 0.5))
        if eps_exp > 0.0:
            explore = rng.random((n, N_RULES)) < eps_exp
            greedy = np.where(explore, rng.random((n, N_RULES)) < 0.5, greedy)
        return greedy.astype(np.int8)

    def greedy_actions(self) -> npt.NDArray[np.int64]:
        """Return the deployed consequents: argmax_a q(l, a), ties to formation (0)."""
        return (self.q[:, 1] > self.q[:, 0]).astype(np.int64)

    def update(self, phi: npt.ArrayLike, actions: npt.ArrayLike, reward: npt.ArrayLike,
               phi_next: npt.ArrayLike, terminal: npt.ArrayLike | None = None,
               alpha_q: float | None = None,
               next_latched: npt.ArrayLike | None = None) -> npt.NDArray[np.float64]:
        """
        Apply (23)-(26) to a batch of transitions, one after the other.

        Each transition sees the table as updated by the previous ones (as if the UAVs updated in
        turn), so a rule that fires in many rows of a batch is not over-stepped.

        Parameters
        ----------
        phi, actions
            Firing strengths and chosen actions at x_t, shape (n, 45) (or (45,)).
        reward
            r_{t+1}, shape (n,).
        phi_next
            Firing strengths at x_{t+1}, shape (n, 45).
        terminal
            Shape (n,) bool: no bootstrap (Q*(x_{t+1}) = 0), e.g. the step that damaged the UAV.
        alpha_q
            Learning rate of this update (default: ``factors.alpha_q``).
        next_latched
            Shape (n,) bool: the UAV is latched in ENCIRCLEMENT at x_{t+1}, so its continuation
            value is that of the only action left, sum_l phi'_l q(l, 1), instead of Q*(x_{t+1})
            (the max would credit a latched UAV with a formation value it cannot obtain).

        Returns
        -------
        numpy.ndarray
            The TD errors E_{t+1}, shape (n,).

        """
        phi = np.atleast_2d(np.asarray(phi, dtype=np.float64))
        a = np.atleast_2d(np.asarray(actions, dtype=np.int64))
        phi_n = np.atleast_2d(np.asarray(phi_next, dtype=np.float64))
        r = np.atleast_1d(np.asarray(reward, dtype=np.float64))
        n = phi.shape[0]
        if a.shape != (n, N_RULES) or phi.shape[1] != N_RULES or phi_n.shape != (n, N_RULES):
            raise ValueError(f'phi, actions and phi_next must have shape (n, {N_RULES})')
        if r.shape != (n,):
            raise ValueError(f'reward must have shape ({n},); got {r.shape}')
        term = (np.zeros(n, dtype=bool) if terminal is None
                else np.broadcast_to(np.asarray(terminal, dtype=bool), (n,)))
        forced = (np.zeros(n, dtype=bool) if next_latched is None
                  else np.broadcast_to(np.asarray(next_latched, dtype=bool), (n,)))
        alpha = self.factors.alpha_q if alpha_q is None else alpha_q
        gamma = self.factors.gamma_q
        q = self.q
        rules = np.arange(N_RULES)
        td = np.empty(n)
        for i in range(n):
            p = phi[i]
            act = a[i]
            q_x = p @ q[rules, act]  # (23)
            if term[i]:
                nxt = 0.0
            elif forced[i]:
                nxt = phi_n[i] @ q[:, 1]  # latched: ENCIRCLEMENT is the only action left
            else:
                nxt = phi_n[i] @ q.max(axis=1)  # (24)
            e = r[i] + gamma * nxt - q_x  # (25)
            q[rules, act] += alpha * e * p  # (26): only the chosen action of each rule
            td[i] = e
        return td
