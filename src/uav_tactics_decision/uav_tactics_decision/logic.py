"""
Decision logic of SPEC §9: wish, capacity rule, switch gate and latch (pure, no rclpy).

The flight node and the trainer use exactly these functions, so training sees the decisions of a
flight:

* :func:`wish`: the fuzzy output s >= 0.5 (NaN, i.e. no target known, is no wish);
* :func:`capacity_rule`: latched encirclers keep their place; the nearest wishing UAVs win the
  remaining capacity of the target (ties to the lower UAV id);
* :func:`switch_gate`: a winner executes the switch only when d <= ``switch_distance_m``;
* :class:`DecisionCore`: the per-UAV state machine that combines them with the latch (ENCIRCLEMENT
  stays until the target is lost, i.e. no accepted packet for ``target_timeout_s``) and supports
  re-latching after a restart.
"""

from dataclasses import dataclass
import math
from typing import Iterable, NamedTuple

FORMATION = 0
ENCIRCLEMENT = 1
TACTICS = (FORMATION, ENCIRCLEMENT)
WISH_THRESHOLD = 0.5


class PeerTactic(NamedTuple):
    """What this UAV heard from another UAV's tactic topic (within its communication radius)."""

    uav_id: int
    wish: bool
    distance_m: float
    """Horizontal distance from that UAV to the target [m]; NaN when it knows no target."""
    tactic: int
    """FORMATION or ENCIRCLEMENT, as executed by that UAV."""


def wish(fuzzy_output: float) -> bool:
    """Return whether the fuzzy controller wants to encircle: s >= 0.5 (NaN gives False)."""
    return bool(fuzzy_output >= WISH_THRESHOLD)


def switch_gate(distance_m: float, switch_distance_m: float = 5.0) -> bool:
    """Return whether the switch may be executed: d <= switch_distance_m (NaN gives False)."""
    return bool(distance_m <= switch_distance_m)


def _distance_key(distance_m: float) -> float:
    return distance_m if math.isfinite(distance_m) else math.inf


def capacity_rule(self_id: int, self_wish: bool, self_distance_m: float, self_tactic: int,
                  others: Iterable[PeerTactic | tuple[int, bool, float, int]],
                  max_encirclers: int = 1) -> bool:
    """
    Return whether this UAV wins a place among the encirclers of its target.

    Parameters
    ----------
    self_id, self_wish, self_distance_m, self_tactic
        This UAV's id, wish, horizontal distance to the target [m] and executed tactic.
    others
        ``(uav_id, wish, distance_m, tactic)`` of the other UAVs heard (about the same target).
    max_encirclers
        Encirclement capacity of the target (>= 0).

    Returns
    -------
    bool
        True if this UAV already encircles (a latched claim keeps its place), or if it wishes and
        is among the ``max_encirclers - (number of others encircling)`` nearest wishing UAVs that
        are not encircling (ties: lower id). False otherwise. Winning does not execute the switch:
        see :func:`switch_gate`.

    """
    if max_encirclers < 0:
        raise ValueError(f'max_encirclers must be >= 0; got {max_encirclers}')
    if self_tactic == ENCIRCLEMENT:
        return True
    if not self_wish or not math.isfinite(self_distance_m):
        return False
    latched = 0
    my_key = (self_distance_m, self_id)
    ahead = 0
    for other in others:
        uav_id, other_wish, distance_m, tactic = other
        if uav_id == self_id:
            continue
        if tactic == ENCIRCLEMENT:
            latched += 1
        elif other_wish and (_distance_key(distance_m), uav_id) < my_key:
            ahead += 1
    return ahead < max_encirclers - latched


@dataclass(frozen=True)
class DecisionConfig:
    """
    Parameters of the decision logic.

    ``max_encirclers``: encirclement capacity of a target; ``switch_distance_m``: the gate (r_max
    of §4.3) [m]; ``target_timeout_s``: a target without an accepted packet for this long is lost
    [s].
    """

    max_encirclers: int = 1
    switch_distance_m: float = 5.0
    target_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not isinstance(self.max_encirclers, int) or self.max_encirclers < 0:
            raise ValueError(
                f'max_encirclers must be an integer >= 0; got {self.max_encirclers!r}')
        if not (math.isfinite(self.switch_distance_m) and self.switch_distance_m >= 0.0):
            raise ValueError(
                f'switch_distance_m must be finite and >= 0; got {self.switch_distance_m!r}')
        if not (math.isfinite(self.target_timeout_s) and self.target_timeout_s > 0.0):
            raise ValueError(
                f'target_timeout_s must be finite and > 0; got {self.target_timeout_s!r}')


class Decision(NamedTuple):
    """The result of one decision tick."""

    tactic: int
    """Executed tactic (FORMATION or ENCIRCLEMENT) after capacity rule, gate and latch."""
    tactic_since_s: float
    """When this UAV started executing ``tactic`` [s] (the switch time t_s for ENCIRCLEMENT)."""
    target_known: bool
    wins: bool
    """The capacity rule's verdict this tick (True while latched)."""
    gate_open: bool
    changed: bool
    """The executed tactic changed at this tick."""
    latched_target_id: int
    """The target this UAV encircles (0 in FORMATION)."""


class DecisionCore:
    """
    One UAV's decision state machine: capacity rule, switch gate and latch.

    Parameters
    ----------
    uav_id
        This UAV's id (>= 1).
    config
        The decision parameters.
    tactic, tactic_since_s
        The initial executed tactic and its start time [s]. A restarted node passes the
        controller's last state here (re-latch): ENCIRCLEMENT then holds until the target is lost.
    latched_target_id
        The target being encircled when re-latching (0: adopt the first target that becomes known).
    now_s
        Construction time [s]; when re-latching, the target counts as seen at this time, so that a
        restart before the first packet arrives does not release the latch.

    """

    def __init__(self, uav_id: int, config: DecisionConfig = DecisionConfig(), *,
                 tactic: int = FORMATION, tactic_since_s: float = 0.0, latched_target_id: int = 0,
                 now_s: float | None = None) -> None:
        if tactic not in TACTICS:
            raise ValueError(f'tactic must be FORMATION (0) or ENCIRCLEMENT (1); got {tactic!r}')
        self._uav_id = int(uav_id)
        self._config = config
        self._tactic = int(tactic)
        self._since_s = float(tactic_since_s)
        self._latched_id = int(latched_target_id) if tactic == ENCIRCLEMENT else 0
        self._last_seen_s = float(tactic_since_s if now_s is None else now_s)

    @property
    def config(self) -> DecisionConfig:
        """Return the decision parameters."""
        return self._config

    @property
    def tactic(self) -> int:
        """Return the executed tactic."""
        return self._tactic

    @property
    def tactic_since_s(self) -> float:
        """Return when the executed tactic started [s]."""
        return self._since_s

    def step(self, now_s: float, target_id: int, target_stamp_s: float | None, distance_m: float,
             self_wish: bool,
             others: Iterable[PeerTactic | tuple[int, bool, float, int]]) -> Decision:
        """
        Decide the executed tactic of one decision tick.

        Parameters
        ----------
        now_s
            Current time [s] (ROS or sim clock).
        target_id
            The target this UAV knows (0: none).
        target_stamp_s
            When the newest accepted estimate of that target was sensed [s]; None: now.
        distance_m
            Horizontal distance to the target [m] (NaN when unknown).
        self_wish
            This UAV's wish (:func:`wish` of its fuzzy output).
        others
            ``(uav_id, wish, distance_m, tactic)`` of the other UAVs heard this tick.

        Returns
        -------
        Decision
            The executed tactic, its start time and the intermediate verdicts.

        """
        cfg = self._config
        stamp = now_s if target_stamp_s is None else target_stamp_s
        known = (target_id != 0 and math.isfinite(distance_m)
                 and now_s - stamp <= cfg.target_timeout_s)
        changed = False
        if self._tactic == ENCIRCLEMENT:
            if known and self._latched_id in (0, target_id):
                self._latched_id = target_id
                self._last_seen_s = max(self._last_seen_s, stamp)
            if now_s - self._last_seen_s > cfg.target_timeout_s:
                # The latched target is lost: rejoin the formation (SPEC §9 "Latch").
                self._tactic = FORMATION
                self._since_s = now_s
                self._latched_id = 0
                changed = True
        others = list(others)
        if self._tactic == ENCIRCLEMENT:
            return Decision(ENCIRCLEMENT, self._since_s, known, True,
                            known and switch_gate(distance_m, cfg.switch_distance_m), changed,
                            self._latched_id)
        if not known:
            return Decision(FORMATION, self._since_s, False, False, False, changed, 0)
        wins = capacity_rule(self._uav_id, self_wish, distance_m, FORMATION, others,
                             cfg.max_encirclers)
        gate = switch_gate(distance_m, cfg.switch_distance_m)
        if wins and gate:
            self._tactic = ENCIRCLEMENT
            self._since_s = now_s
            self._latched_id = target_id
            self._last_seen_s = stamp
            changed = True
        return Decision(self._tactic, self._since_s, True, wins, gate, changed, self._latched_id)
