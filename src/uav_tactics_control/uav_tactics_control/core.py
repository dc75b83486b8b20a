"""
Per-UAV controller facade: roles, formation LMPC, encirclement FL + LMPC, blend and inner loop.

The same ``UavControlCore`` is used by the ROS node (``mpc_node``), the closed-loop simulator
(``closed_loop``) and the fuzzy Q-learning trainer. Call ``mpc_tick`` every MPC tick (``mpc_dt_s``)
and ``inner_tick`` every inner-loop tick (``inner_rate_hz``); the latter always returns a finite
set-point inside the mission's set-point box.

Choices where SPEC leaves one open (all documented at their place):
- the reference UAV is predicted in steady formation: its measured state carried along the virtual
  leader's path (on a straight leg, the motion its feed-forward u_j = (a p_j + b v_j) / k gives,
  SPEC §9);
- hard bounds on the set-point increments (formation, per axis) and on the polar input rates
  (encirclement, scaled by 1 / r) keep every MPC tick's set-point step small (S6);
- lead/lag are found by sorting the encircling UAVs by their polar angle each MPC tick (SPEC §4.1,
  robust alternative); N_e = 1 sets rho = zeta = 0;
- the speed limit is a soft octagon constraint in the formation LMPC, a soft |phi'| <= v_max / r
  bound in the encirclement LMPC and a continuous speed governor on every set-point of the inner
  loop;
- on a solver failure the formation uses the rest of its last plan (then holds u(k-1)); the
  encirclement uses the rest of its last plan, then a saturated PD law on (r, phi') (always
  bounded, never raises);
- a UAV that leaves the encirclement blends back with the roles of S-21 swapped and tracks its own
  slot until it is within ``rejoin_distance_m`` of it.
"""

from dataclasses import dataclass, field, fields
import math
from typing import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from uav_tactics_control.encirclement import (EncirclementMpc, fl_setpoint, polar_acceleration,
                                              polar_state, TWO_PI)
from uav_tactics_control.formation import FormationMpc
from uav_tactics_control.mission import MissionGeometry
from uav_tactics_control.model import PlantModel
from uav_tactics_control.switching import blend_factor, clip, limit_speed

FloatArray = npt.NDArray[np.float64]

FORMATION = 0
ENCIRCLEMENT = 1

MODE_HOVER = 0
MODE_FORMATION = 1
MODE_BLENDING = 2
MODE_ENCIRCLEMENT = 3
MODE_FAILSAFE = 4
MODE_NAMES = {MODE_HOVER: 'HOVER', MODE_FORMATION: 'FORMATION', MODE_BLENDING: 'BLENDING',
              MODE_ENCIRCLEMENT: 'ENCIRCLEMENT', MODE_FAILSAFE: 'FAILSAFE'}

REASON_NONE = 0
REASON_SOLVER_FAILED = 5
REASON_BAD_INPUT = 6

NAN = float('nan')


@dataclass(frozen=True)
class ControlConfig:
    """
    Every weight, horizon, sample time and limit of the controllers (SPEC §2.2, §4.1-4.4, §5, §9).

    Attributes
    ----------
    horizon_steps : int
        M, both LMPCs.
    mpc_dt_s : float
        MPC sample time delta [s].
    inner_rate_hz : float
        Inner loop (FL, blend, set-points) rate [Hz].
    q_formation : tuple
        Q of S-4 on [Ex, Ey, dEx, dEy].
    r_formation : tuple
        R of S-4 on the set-point increments.
    alpha_r, beta, rho, zeta : float
        Weights of (14a)-(14c).
    r_u, r_delta : tuple
        R_u and R_Delta (diagonals) of J^u.
    u1_max_mps2, u2_max_radps2 : float
        Hard bounds of the polar inputs.
    radius_desired_m : float
        R_D [m].
    phi_dot_desired_radps : float
        phi'_D [rad/s] (positive: counter-clockwise).
    gamma_phi : float
        Gain of S-20.
    r_min_eff_m, r_max_m : float
        Soft radius bounds [m].
    phi_dot_max_radps : float
        Soft |phi'| bound [rad/s].
    r_dot_max_mps : float
        Soft |r'| bound [m/s].
    fl_min_radius_m : float
        r_eff guard of the feedback linearisation [m].
    blend_time_s : float
        t_sm of S-21 [s].
    formation_max_step_m : float
        Hard bound on each formation set-point increment per axis per MPC tick [m].
    max_setpoint_step_m : float
        Bound on the FL set-point step one MPC tick's change of (u1, u2) can make [m] (hard rate
        bounds |du1| <= s k_min / sqrt(2), |du2| <= s k_min / (sqrt(2) r)).
    slack_weight : float
        Quadratic weight of each step's slack.
    separation_m : float
        Minimum distance of a formation UAV to encircling UAVs [m].
    separation_range_m : float
        Encircling UAVs closer than this get a separation constraint [m].
    max_separation_peers : int
        Rows reserved for separation constraints.
    rejoin_distance_m : float
        A rejoining UAV enters the chain within this distance of its slot [m].
    speed_governor_gain_1ps : float
        Gain of the inner-loop speed governor [1/s].
    solver : str
        'daqp' (default) or 'osqp'.
    osqp_eps_abs, osqp_eps_rel : float
        OSQP tolerances.
    osqp_polish : bool
        OSQP polishing (off by default: osqp 1.1.3 prints to stdout on every polished solve
        without an active set; eps 1e-7 unpolished agrees with DAQP to ~2e-6).
    osqp_max_iter : int
        OSQP iteration limit.
    force_solver_failure_ticks : tuple[int, ...]
        Test hook: MPC tick indices (0 = first call of ``mpc_tick``) whose solves are treated as
        failed.

    """

    horizon_steps: int = 8
    mpc_dt_s: float = 0.5
    inner_rate_hz: float = 50.0
    q_formation: tuple[float, float, float, float] = (20.0, 20.0, 5.0, 5.0)
    r_formation: tuple[float, float] = (0.5, 0.5)
    alpha_r: float = 1.0
    beta: float = 20.0
    rho: float = 2.0
    zeta: float = 2.0
    r_u: tuple[float, float] = (0.5, 2.0)
    r_delta: tuple[float, float] = (1.0, 4.0)
    u1_max_mps2: float = 0.5
    u2_max_radps2: float = 0.25
    radius_desired_m: float = 1.0
    phi_dot_desired_radps: float = 0.15
    gamma_phi: float = 0.5
    r_min_eff_m: float = 0.2
    r_max_m: float = 5.0
    phi_dot_max_radps: float = 0.5
    r_dot_max_mps: float = 0.5
    fl_min_radius_m: float = 0.05
    blend_time_s: float = 5.0
    max_setpoint_step_m: float = 0.2
    formation_max_step_m: float = 0.3
    slack_weight: float = 1e4
    separation_m: float = 0.6
    separation_range_m: float = 3.0
    max_separation_peers: int = 3
    rejoin_distance_m: float = 0.2
    speed_governor_gain_1ps: float = 4.0
    solver: str = 'daqp'
    osqp_eps_abs: float = 1e-7
    osqp_eps_rel: float = 1e-7
    osqp_polish: bool = False
    osqp_max_iter: int = 10000
    force_solver_failure_ticks: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.horizon_steps, int) or self.horizon_steps < 1:
            raise ValueError(f'horizon_steps must be an int >= 1; got {self.horizon_steps!r}')
        if not isinstance(self.max_separation_peers, int) or self.max_separation_peers < 0:
            raise ValueError('max_separation_peers must be an int >= 0; got '
                             f'{self.max_separation_peers!r}')
        if not isinstance(self.osqp_max_iter, int) or self.osqp_max_iter < 1:
            raise ValueError(f'osqp_max_iter must be an int >= 1; got {self.osqp_max_iter!r}')
        if self.solver not in ('daqp', 'osqp'):
            raise ValueError(f"solver must be 'daqp' or 'osqp'; got {self.solver!r}")
        positive = ('mpc_dt_s', 'inner_rate_hz', 'u1_max_mps2', 'u2_max_radps2',
                    'radius_desired_m', 'r_max_m', 'phi_dot_max_radps', 'r_dot_max_mps',
                    'fl_min_radius_m',
                    'slack_weight', 'speed_governor_gain_1ps', 'osqp_eps_abs', 'osqp_eps_rel',
                    'rejoin_distance_m', 'max_setpoint_step_m',
                    'formation_max_step_m')
        non_negative = ('alpha_r', 'beta', 'rho', 'zeta', 'gamma_phi', 'r_min_eff_m',
                        'blend_time_s', 'separation_m', 'separation_range_m')
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a finite number > 0; got {value!r}')
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be a finite number >= 0; got {value!r}')
        for name, size in (('q_formation', 4), ('r_formation', 2), ('r_u', 2), ('r_delta', 2)):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != size or not all(math.isfinite(v) and v >= 0.0 for v in value):
                raise ValueError(f'{name} must be {size} finite numbers >= 0; got '
                                 f'{getattr(self, name)!r}')
            object.__setattr__(self, name, value)
        if min(self.r_formation) <= 0.0:
            raise ValueError(f'r_formation must be > 0; got {self.r_formation!r}')
        if self.r_min_eff_m >= self.r_max_m:
            raise ValueError('r_min_eff_m must be < r_max_m')
        if abs(self.phi_dot_desired_radps) > self.phi_dot_max_radps:
            raise ValueError('|phi_dot_desired_radps| must be <= phi_dot_max_radps')
        object.__setattr__(self, 'force_solver_failure_ticks',
                           tuple(int(v) for v in self.force_solver_failure_ticks))

    @classmethod
    def from_dict(cls, values: Mapping[str, object]) -> 'ControlConfig':
        """Build a config from a mapping of field names (lists become tuples)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f'unknown control config keys: {unknown}')
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        return cls(**kwargs)  # type: ignore[arg-type]

    @property
    def inner_dt_s(self) -> float:
        """Return the inner-loop period [s]."""
        return 1.0 / self.inner_rate_hz

    def osqp_settings(self) -> dict:
        """Return the OSQP settings dict."""
        return {'eps_abs': self.osqp_eps_abs, 'eps_rel': self.osqp_eps_rel,
                'polishing': self.osqp_polish, 'max_iter': self.osqp_max_iter}


@dataclass(frozen=True)
class TacticInput:
    """
    The executed tactic of this UAV and its target estimate (from its decision node).

    Attributes
    ----------
    tactic : int
        FORMATION (0) or ENCIRCLEMENT (1).
    tactic_since_s : float
        Mission time when this tactic started [s] (the switch time t_s for ENCIRCLEMENT).
    target_position_m : tuple | None
        Target (x, y) [m], None when unknown.
    target_velocity_mps : tuple | None
        Target velocity [m/s] (None = zero).
    target_stamp_s : float | None
        Mission time of the estimate [s] (None = now); the core extrapolates at constant velocity.

    """

    tactic: int = FORMATION
    tactic_since_s: float = 0.0
    target_position_m: tuple[float, float] | None = None
    target_velocity_mps: tuple[float, float] | None = None
    target_stamp_s: float | None = None


@dataclass(frozen=True)
class PeerInfo:
    """
    What this UAV knows of another one.

    Attributes
    ----------
    tactic : int
        The peer's executed tactic (from its TacticDecision).
    position_m : tuple
        (x, y) [m]: from its odometry when fresh, else from its TacticDecision.
    velocity_mps : tuple | None
        (vx, vy) [m/s] from its odometry, None when unknown.
    odom_fresh : bool
        True when ``position_m``/``velocity_mps`` come from fresh odometry.

    """

    tactic: int
    position_m: tuple[float, float]
    velocity_mps: tuple[float, float] | None = None
    odom_fresh: bool = False


@dataclass
class MpcOutput:
    """
    Status of one MPC tick (the fields of ControllerState; NaN where not applicable).

    Attributes
    ----------
    t_s : float
        Tick time [s].
    mode : int
        MODE_HOVER, MODE_FORMATION, MODE_BLENDING or MODE_ENCIRCLEMENT (MODE_FAILSAFE while
        holding).
    reason : int
        REASON_NONE, or REASON_SOLVER_FAILED / REASON_BAD_INPUT for a transient failure.
    blend : float
        lambda of S-21 at the tick.
    solver_ok : bool
        All QPs of this tick solved.
    solver_status : str
        Status text ('formation:solved encirclement:solved').
    solve_time_us : float
        QP update + solve time of this tick [us].
    cost : float
        Full objective J of the MPC producing the command (encirclement J while blending).
    radius_m, angular_speed_radps : float
        Polar state (NaN outside encirclement/blending).
    lead_gap_rad, lag_gap_rad : float
        Gaps (NaN unless N_e >= 2).
    separation_error_m : float
        Distance to the desired formation position (NaN outside formation).
    encircling_count : int
        N_e including this UAV when it encircles (0 when nobody encircles).
    reference_uav_id : int
        Formation reference UAV (0: virtual leader / clear point / none).
    reference_stale : bool
        The reference's odometry is stale: tracking the own slot on the virtual leader.
    formation_input_m : tuple | None
        Held formation set-point (X_d, Y_d) [m].
    encirclement_input : tuple | None
        Held polar input (u1 [m/s^2], u2 [rad/s^2]).
    needed_peers : frozenset
        Peers whose odometry the core needs now.

    """

    t_s: float
    mode: int
    reason: int = REASON_NONE
    blend: float = 0.0
    solver_ok: bool = True
    solver_status: str = ''
    solve_time_us: float = 0.0
    cost: float = NAN
    radius_m: float = NAN
    angular_speed_radps: float = NAN
    lead_gap_rad: float = NAN
    lag_gap_rad: float = NAN
    separation_error_m: float = NAN
    encircling_count: int = 0
    reference_uav_id: int = 0
    reference_stale: bool = False
    formation_input_m: tuple[float, float] | None = None
    encirclement_input: tuple[float, float] | None = None
    needed_peers: frozenset = field(default_factory=frozenset)


@dataclass
class _Roles:
    kind: str  # 'slot' (own slot on the virtual leader), 'clear' (clear point), 'peer'
    reference_id: int = 0
    stale: bool = False
    encirclers: tuple[int, ...] = ()  # encircling UAVs within separation range (formation only)
    lead_id: int = 0
    lag_id: int = 0


class UavControlCore:
    """
    The per-UAV controller (formation LMPC, FL + encirclement LMPC, blend, inner loop).

    Parameters
    ----------
    uav_id : int
        This UAV (>= 1, must have a slot in ``mission``).
    model : PlantModel
        The controller's model.
    config : ControlConfig
        Weights, horizons, sample times and limits.
    mission : MissionGeometry
        Path, slots, topology, clear points, altitude, set-point box, speed limit.

    """

    def __init__(self, uav_id: int, model: PlantModel, config: ControlConfig,
                 mission: MissionGeometry) -> None:
        if not isinstance(uav_id, int) or uav_id < 1:
            raise ValueError(f'uav_id must be an int >= 1; got {uav_id!r}')
        self.uav_id = uav_id
        self.model = model
        self.config = config
        self.mission = mission
        self._slot = np.asarray(mission.slot(uav_id), dtype=float)
        self._slot_xy = mission.slot(uav_id)
        box = mission.setpoint_box
        self._box = box
        osqp_settings = config.osqp_settings()
        self._formation = FormationMpc(
            model, config.mpc_dt_s, config.horizon_steps, config.q_formation, config.r_formation,
            config.slack_weight, (box[0], box[1]), mission.max_speed_mps, config.separation_m,
            config.max_separation_peers, config.solver, osqp_settings,
            config.formation_max_step_m)
        self._encirclement = EncirclementMpc(
            config.mpc_dt_s, config.horizon_steps, config.alpha_r, config.beta, config.rho,
            config.zeta, config.r_u, config.r_delta, (config.u1_max_mps2, config.u2_max_radps2),
            config.r_min_eff_m, config.r_max_m, config.r_dot_max_mps, config.slack_weight,
            config.solver, osqp_settings)
        m = config.horizon_steps
        self._steps_s = np.arange(1, m + 1) * config.mpc_dt_s
        self._ref_buf = np.zeros((m, 4))
        self._tick = 0
        self._force = frozenset(config.force_solver_failure_ticks)
        self._started = False
        self._hover_setpoint: tuple[float, float] | None = None
        self._mode: int | None = None
        self._u_form: FloatArray | None = None
        self._form_plan = None  # the last successful FormationSolution (its plan is lazy)
        self._form_plan_age = 0
        self._u_enc: FloatArray | None = None
        self._enc_plan: FloatArray | None = None
        self._enc_plan_age = 0
        self._encircling = False
        self._blend_dir = 0  # +1 formation -> encirclement, -1 back, 0 none
        self._blend_since_s = 0.0
        self._target: tuple[float, float, float, float, float] | None = None  # x, y, vx, vy, t
        self._any_switch = False
        self._rejoining = False
        self._peer_encircled: set[int] = set()
        self._peer_rejoining: set[int] = set()
        self._last_setpoint: tuple[float, float] | None = None
        self._hold: tuple[float, float, float] | None = None
        self._last_output: MpcOutput | None = None
        self._enc_params = (NAN, NAN, NAN, NAN)

    # ------------------------------------------------------------------ public helpers
    @property
    def last_output(self) -> MpcOutput | None:
        """Return the output of the last MPC tick (None before the first)."""
        return self._last_output

    @property
    def last_setpoint(self) -> tuple[float, float] | None:
        """Return the last (X_d, Y_d) returned by ``inner_tick``."""
        return self._last_setpoint

    def predict_state(self, own_state: Sequence[float], age_s: float) -> tuple[float, ...]:
        """
        Return the own state predicted ``age_s`` past its measurement (latency compensation).

        The odometry that a tick uses was measured ``age_s`` earlier (mocap exposure, transport,
        the phase of the tick against the frames: about 10-30 ms in the lab, 0 in lockstep). A
        position that lags by ``v age_s`` biases the feedback linearisation, ``a_x x`` and
        ``a_y y`` of S-11: on the HIL emulators UAV1 circled 5 % slower than 0.15 rad/s, with
        a ripple at twice the revolution rate from ``a_x != a_y``. Choice (SPEC leaves it
        open): predict with the plant model (S-1) under the last set-point, which the vehicle
        has held since; before any set-point, at constant velocity. ``age_s`` is rounded to
        1 ms (the model's ZOH matrices are cached per step) and below 0.5 ms nothing changes,
        so lockstep runs stay bit-identical.

        Parameters
        ----------
        own_state : sequence of float
            [x, y, vx, vy(, z)] [m, m/s] at the measurement.
        age_s : float
            Time from the measurement to the tick [s]; not finite or < 0.5 ms: no prediction.

        Returns
        -------
        tuple of float
            The state in the same layout (z unchanged).

        """
        step_s = round(float(age_s), 3)
        state = tuple(float(v) for v in own_state)
        if not (step_s > 0.0 and math.isfinite(step_s)) or not all(map(math.isfinite, state[:4])):
            return state
        x, y, vx, vy = state[:4]
        sp = self._last_setpoint
        if sp is None:
            return (x + vx * step_s, y + vy * step_s, vx, vy) + state[4:]
        nxt = self.model.step(np.array([[x, y, vx, vy]]), np.array([[sp[0], sp[1]]]), step_s)[0]
        return (float(nxt[0]), float(nxt[1]), float(nxt[2]), float(nxt[3])) + state[4:]

    @property
    def formation_mpc(self) -> FormationMpc:
        """Return the formation LMPC (benchmarks, tests)."""
        return self._formation

    @property
    def encirclement_mpc(self) -> EncirclementMpc:
        """Return the encirclement LMPC (benchmarks, tests)."""
        return self._encirclement

    def hold_setpoint(self, position_m: Sequence[float]) -> tuple[float, float, float]:
        """
        Return the boxed set-point that holds the vehicle at ``position_m`` in the model.

        Parameters
        ----------
        position_m : sequence of float
            (x, y) or (x, y, z) [m]; z defaults to the mission altitude.

        Returns
        -------
        tuple of float
            (X_d, Y_d, Z_d) [m] inside the set-point box.

        """
        x = float(position_m[0])
        y = float(position_m[1])
        z = float(position_m[2]) if len(position_m) > 2 else self.mission.altitude_m
        md = self.model
        return self._boxed(md.a_x * x / md.k_x, md.a_y * y / md.k_y, z)

    def hold(self, position_m: Sequence[float]) -> None:
        """
        Hold ``position_m`` (failsafe) until ``release_hold``.

        Parameters
        ----------
        position_m : sequence of float
            (x, y) or (x, y, z) [m].

        """
        self._hold = self.hold_setpoint(position_m)

    def release_hold(self) -> None:
        """End a hold; the controllers continue bumplessly from the hold set-point."""
        if self._hold is not None:
            self._last_setpoint = (self._hold[0], self._hold[1])
            self._u_form = np.array(self._last_setpoint)
            self._form_plan = None
        self._hold = None

    @property
    def holding(self) -> bool:
        """Return True while a hold is active."""
        return self._hold is not None

    def blend_at(self, t_s: float) -> float:
        """Return lambda of S-21 at ``t_s`` (0 = formation only, 1 = encirclement only)."""
        if self._blend_dir > 0:
            return blend_factor(t_s, self._blend_since_s, self.config.blend_time_s)
        if self._blend_dir < 0:
            return 1.0 - blend_factor(t_s, self._blend_since_s, self.config.blend_time_s)
        return 1.0 if self._encircling else 0.0

    def mode_at(self, t_s: float) -> int | None:
        """Return the mode the inner loop is in at ``t_s`` (None before the first MPC tick)."""
        if self._hold is not None:
            return MODE_FAILSAFE
        if self._mode is None or self._mode == MODE_HOVER:
            return self._mode
        return self._mode_for(self.blend_at(t_s))

    def _mode_for(self, lam: float) -> int:
        # A blend in progress is BLENDING from its first instant (lambda = 0 at t_s) to its end.
        if self._blend_dir > 0:
            return MODE_BLENDING if lam < 1.0 else MODE_ENCIRCLEMENT
        if self._blend_dir < 0:
            return MODE_BLENDING if lam > 0.0 else MODE_FORMATION
        return MODE_ENCIRCLEMENT if self._encircling else MODE_FORMATION

    # ------------------------------------------------------------------ roles
    def _update_latches(self, tactic: int, peers: Mapping[int, PeerInfo], t_s: float) -> None:
        if tactic == ENCIRCLEMENT:
            self._any_switch = True
        for pid, peer in peers.items():
            if peer.tactic == ENCIRCLEMENT:
                self._any_switch = True
                self._peer_encircled.add(pid)
                self._peer_rejoining.discard(pid)
            elif pid in self._peer_encircled:
                self._peer_encircled.discard(pid)
                self._peer_rejoining.add(pid)
            if pid in self._peer_rejoining and pid in self.mission.slots_m:
                slot = self.mission.slot_position(pid, t_s)
                pos = peer.position_m
                if math.hypot(pos[0] - slot[0], pos[1] - slot[1]) <= self.config.rejoin_distance_m:
                    self._peer_rejoining.discard(pid)

    def _roles(self, t_s: float, own: FloatArray, tactic: int,
               peers: Mapping[int, PeerInfo], target: tuple[float, float] | None) -> _Roles:
        clear = self.mission.clear_points_m
        encirclers = tuple(sorted(
            pid for pid, p in peers.items()
            if p.tactic == ENCIRCLEMENT and _finite2(p.position_m)
            and math.hypot(p.position_m[0] - own[0], p.position_m[1] - own[1])
            <= self.config.separation_range_m))
        if tactic == ENCIRCLEMENT:
            roles = _Roles('slot')
            if target is not None:
                roles.lead_id, roles.lag_id = self._lead_lag(own, peers, target)[:2]
            return roles
        if self._any_switch and self.uav_id in clear:
            return _Roles('clear', encirclers=encirclers)
        if self._rejoining:
            return _Roles('slot', encirclers=encirclers)
        chain = sorted([self.uav_id] + [
            pid for pid, p in peers.items()
            if p.tactic == FORMATION and pid in self.mission.slots_m
            and pid not in self._peer_rejoining and not (self._any_switch and pid in clear)])
        index = chain.index(self.uav_id)
        if index == 0:
            return _Roles('slot', encirclers=encirclers)
        ref = chain[index - 1] if self.mission.topology == 'chain' else chain[0]
        peer = peers[ref]
        fresh = (peer.odom_fresh and peer.velocity_mps is not None
                 and _finite2(peer.position_m) and _finite2(peer.velocity_mps))
        return _Roles('peer' if fresh else 'slot', ref, not fresh, encirclers)

    def _lead_lag(self, own: FloatArray, peers: Mapping[int, PeerInfo],
                  target: tuple[float, float]) -> tuple[int, int, int, float, float, float]:
        """Return (lead_id, lag_id, N_e, own phi, lead gap, lag gap) by sorting angles."""
        xo, yo = target
        phi_own = math.atan2(own[1] - yo, own[0] - xo) % TWO_PI
        others = []
        for pid, p in peers.items():
            if p.tactic == ENCIRCLEMENT and _finite2(p.position_m):
                phi = math.atan2(p.position_m[1] - yo, p.position_m[0] - xo) % TWO_PI
                others.append((pid, phi))
        if not others:
            return 0, 0, 1, phi_own, NAN, NAN
        # Lead: smallest positive CCW gap ahead; lag: smallest gap behind (ties by id).
        lead = min(others, key=lambda e: (((e[1] - phi_own) % TWO_PI) or TWO_PI, e[0]))
        lag = min(others, key=lambda e: (((phi_own - e[1]) % TWO_PI) or TWO_PI, e[0]))
        gap_lead = ((lead[1] - phi_own) % TWO_PI) or TWO_PI
        gap_lag = ((phi_own - lag[1]) % TWO_PI) or TWO_PI
        return lead[0], lag[0], len(others) + 1, phi_own, gap_lead, gap_lag

    def needed_peer_odometry(self, t_s: float, own_state: Sequence[float],
                             tactic_input: TacticInput | None,
                             peers: Mapping[int, PeerInfo]) -> set[int]:
        """
        Return the peers whose odometry the core needs now.

        The reference UAV (formation follower), the lead and lag peers (encircling) and encircling
        UAVs within ``separation_range_m`` (formation).

        Parameters
        ----------
        t_s : float
            Mission time [s].
        own_state : sequence of float
            [x, y, vx, vy(, z)].
        tactic_input : TacticInput | None
            This UAV's executed tactic and target.
        peers : mapping
            uav_id -> PeerInfo.

        Returns
        -------
        set of int
            Peer ids.

        """
        own = np.asarray(own_state[:4], dtype=float)
        if not np.all(np.isfinite(own)):
            return set()
        tactic = tactic_input.tactic if tactic_input is not None else FORMATION
        target = None
        if tactic_input is not None and tactic_input.target_position_m is not None:
            target = self._target_at(t_s, tactic_input)[:2]
        elif self._target is not None:
            target = self._target_pos(t_s)[:2]
        if tactic == ENCIRCLEMENT and target is None:
            tactic = FORMATION
        roles = self._roles(t_s, own, tactic, peers, target)
        needed = set(roles.encirclers)
        if roles.reference_id:
            needed.add(roles.reference_id)
        if roles.lead_id:
            needed.add(roles.lead_id)
        if roles.lag_id:
            needed.add(roles.lag_id)
        needed.discard(self.uav_id)
        return needed

    # ------------------------------------------------------------------ target
    @staticmethod
    def _target_at(t_s: float, ti: TacticInput) -> tuple[float, float, float, float, float]:
        px, py = ti.target_position_m  # type: ignore[misc]
        vx, vy = ti.target_velocity_mps if ti.target_velocity_mps is not None else (0.0, 0.0)
        stamp = t_s if ti.target_stamp_s is None else ti.target_stamp_s
        return (float(px), float(py), float(vx), float(vy), float(stamp))

    def _target_pos(self, t_s: float) -> tuple[float, float, float, float]:
        x, y, vx, vy, stamp = self._target  # type: ignore[misc]
        dt = t_s - stamp
        return x + vx * dt, y + vy * dt, vx, vy

    # ------------------------------------------------------------------ MPC tick
    def mpc_tick(self, t_s: float, own_state: Sequence[float], tactic_input: TacticInput | None,
                 peers: Mapping[int, PeerInfo] | None = None) -> MpcOutput:
        """
        Run one MPC tick: roles, the LMPC(s) needed now, held inputs for the inner loop.

        Parameters
        ----------
        t_s : float
            Mission time [s] (t = 0 at the mission start).
        own_state : sequence of float
            [x, y, vx, vy(, z)] [m, m/s] in ``world``.
        tactic_input : TacticInput | None
            Executed tactic and target estimate (None: formation, no target).
        peers : mapping | None
            uav_id -> PeerInfo of the other UAVs.

        Returns
        -------
        MpcOutput
            The status of this tick (never raises on an expected solver failure).

        """
        peers = {} if peers is None else {k: v for k, v in peers.items() if k != self.uav_id}
        tick = self._tick
        self._tick += 1
        own = np.asarray(own_state[:4], dtype=float)
        cfg = self.config
        if own.shape != (4,) or not np.all(np.isfinite(own)) or not math.isfinite(t_s):
            out = MpcOutput(t_s, self._mode if self._mode is not None else MODE_HOVER,
                            REASON_BAD_INPUT, self.blend_at(t_s), False, 'bad_state')
            self._last_output = out
            return out
        forced = tick in self._force
        # Hover phase: the path's initial hold, at the position of the first tick.
        if not self._started:
            self._started = True
            if t_s < self.mission.path.hover_s:
                sp = self.hold_setpoint((own[0], own[1]))
                self._hover_setpoint = (sp[0], sp[1])
        if self._hover_setpoint is not None and t_s < self.mission.path.hover_s:
            self._mode = MODE_HOVER
            out = MpcOutput(t_s, MODE_HOVER, solver_status='hover', cost=0.0)
            self._last_output = out
            return out
        if self._hover_setpoint is not None:
            self._hover_setpoint = None
        # Tactic and target.
        tactic = FORMATION if tactic_input is None else int(tactic_input.tactic)
        since = 0.0 if tactic_input is None else float(tactic_input.tactic_since_s)
        if tactic_input is not None and tactic_input.target_position_m is not None \
                and _finite2(tactic_input.target_position_m):
            self._target = self._target_at(t_s, tactic_input)
        if tactic == ENCIRCLEMENT and self._target is None:
            tactic = FORMATION  # cannot encircle without a target estimate
        self._update_latches(tactic, peers, t_s)
        target = self._target_pos(t_s) if self._target is not None else None
        # Blend bookkeeping (S-21): forward on entering encirclement, reversed on leaving it.
        if tactic == ENCIRCLEMENT:
            if not self._encircling:
                self._encircling = True
                self._blend_dir = 1
                self._blend_since_s = since
                self._init_encirclement_input(own, target)  # type: ignore[arg-type]
            elif self._blend_dir < 0:
                self._blend_dir = 1
                self._blend_since_s = since
            self._rejoining = False
        elif self._encircling:
            self._encircling = False
            self._blend_dir = -1
            self._blend_since_s = since
            self._rejoining = True
        lam = self.blend_at(t_s)
        if self._blend_dir < 0 and lam <= 0.0:
            self._blend_dir = 0
        if self._blend_dir > 0 and lam >= 1.0:
            self._blend_dir = 0
        mode = self._mode_for(lam)
        if self._rejoining:
            dist = float(np.hypot(*(own[:2] - self.mission.slot_position(self.uav_id, t_s))))
            if dist <= cfg.rejoin_distance_m and lam <= 0.0:
                self._rejoining = False
        roles = self._roles(t_s, own, tactic, peers,
                            None if target is None else (target[0], target[1]))
        out = MpcOutput(t_s, mode, blend=lam, reference_uav_id=roles.reference_id,
                        reference_stale=roles.stale)
        statuses = []
        ok = True
        solve_us = 0.0
        # Both controllers run while a blend is in progress (from t_s on, SPEC §5).
        run_formation = lam < 1.0 or self._blend_dir < 0
        run_encirclement = (lam > 0.0 or self._blend_dir > 0) and target is not None
        if run_formation:
            f_ok, f_status, f_us, f_cost, sep_err = self._formation_step(
                t_s, own, roles, peers, forced)
            ok &= f_ok
            statuses.append('formation:' + f_status)
            solve_us += f_us
            out.cost = f_cost
            if mode == MODE_FORMATION:
                out.separation_error_m = sep_err
            out.formation_input_m = (float(self._u_form[0]), float(self._u_form[1]))
        else:
            self._u_form = None
            self._form_plan = None
        if run_encirclement:
            e_ok, e_status, e_us, e_cost = self._encirclement_step(own, target, peers, forced, out)
            ok &= e_ok
            statuses.append('encirclement:' + e_status)
            solve_us += e_us
            out.cost = e_cost
            out.encirclement_input = (float(self._u_enc[0]), float(self._u_enc[1]))
        else:
            out.encircling_count = sum(1 for p in peers.values() if p.tactic == ENCIRCLEMENT)
        out.solver_ok = bool(ok)
        out.reason = REASON_NONE if ok else REASON_SOLVER_FAILED
        out.solver_status = ' '.join(statuses)
        out.solve_time_us = solve_us
        needed = set(roles.encirclers)
        for pid in (roles.reference_id, roles.lead_id, roles.lag_id):
            if pid:
                needed.add(pid)
        out.needed_peers = frozenset(needed)
        if self._hold is not None:
            out.mode = MODE_FAILSAFE
        self._mode = mode
        self._last_output = out
        return out

    def _formation_step(self, t_s: float, own: FloatArray, roles: _Roles,
                        peers: Mapping[int, PeerInfo], forced: bool
                        ) -> tuple[bool, str, float, float, float]:
        u_prev = self._u_form
        if u_prev is None:
            u_prev = (np.array(self._last_setpoint) if self._last_setpoint is not None
                      else self.model.feedforward(own[:2], own[2:]))
            # Inside the box, so that the hard box and step bounds are always feasible.
            (xlo, xhi), (ylo, yhi) = self._box[0], self._box[1]
            u_prev = np.array([clip(float(u_prev[0]), xlo, xhi), clip(float(u_prev[1]), ylo, yhi)])
        ref = self._ref_buf
        path = self.mission.path
        sx, sy = self._slot_xy
        if roles.kind == 'peer':
            # The reference UAV is predicted in steady formation: its measured state moved with the
            # virtual leader's path over the horizon (position p_j + p_v(t_l) - p_v(t), velocity
            # v_j + v_v(t_l) - v_v(t)). On a straight leg this is the constant-velocity motion the
            # steady-state feed-forward u_j = (a p_j + b v_j) / k produces (SPEC §9); holding u_j
            # constant instead predicts the anchored model decelerating (-a v t) and leaves the
            # follower ~3 cm behind at 0.2 m/s, and ignoring the path makes it lag at a reversal.
            peer = peers[roles.reference_id]
            ox, oy = self.mission.slots_m[roles.reference_id]
            pvx, pvy, vvx, vvy = path.state(t_s)
            px = peer.position_m[0] + sx - ox
            py = peer.position_m[1] + sy - oy
            path.position_velocity_into(t_s + self._steps_s, ref)
            ref[:, 0] += px - pvx
            ref[:, 1] += py - pvy
            ref[:, 2] += peer.velocity_mps[0] - vvx  # type: ignore[index]
            ref[:, 3] += peer.velocity_mps[1] - vvy  # type: ignore[index]
            sep_err = math.hypot(own[0] - px, own[1] - py)
        elif roles.kind == 'clear':
            cx, cy = self.mission.clear_points_m[self.uav_id]
            ref[:, 0] = cx
            ref[:, 1] = cy
            ref[:, 2:4] = 0.0
            sep_err = math.hypot(own[0] - cx, own[1] - cy)
        else:
            path.position_velocity_into(t_s + self._steps_s, ref)
            ref[:, 0] += sx
            ref[:, 1] += sy
            pvx, pvy, _, _ = path.state(t_s)
            sep_err = math.hypot(own[0] - pvx - sx, own[1] - pvy - sy)
        encirclers = []
        for pid in roles.encirclers:
            p = peers[pid]
            vel = p.velocity_mps if (p.velocity_mps is not None
                                     and _finite2(p.velocity_mps)) else (0.0, 0.0)
            encirclers.append((np.asarray(p.position_m, dtype=float),
                               np.asarray(vel, dtype=float)))
        sol = self._formation.solve(own, u_prev, ref, encirclers)
        ok = sol.qp.ok and not forced
        if ok:
            self._u_form = sol.input_m
            self._form_plan = sol
            self._form_plan_age = 0
            return True, sol.qp.status, sol.qp.solve_time_us, sol.cost, sep_err
        status = 'forced_failure' if forced else sol.qp.status
        self._form_plan_age += 1
        if self._form_plan is not None and self._form_plan_age < self.config.horizon_steps:
            self._u_form = self._form_plan.plan_m[self._form_plan_age].copy()
        else:
            self._u_form = np.array(u_prev, dtype=float)
        return False, status, sol.qp.solve_time_us, NAN, sep_err

    def _init_encirclement_input(self, own: FloatArray,
                                 target: tuple[float, float, float, float]) -> None:
        """Bumpless start (SPEC §5): u(k-1) = the polar acceleration of the last command."""
        cfg = self.config
        sp = self._last_setpoint
        if sp is None:
            ff = self.model.feedforward(own[:2], own[2:])
            sp = (float(ff[0]), float(ff[1]))
        r_dd, phi_dd = polar_acceleration(self.model, own[0], own[1], own[2], own[3], target[0],
                                          target[1], target[2], target[3], sp[0], sp[1],
                                          cfg.fl_min_radius_m)
        self._u_enc = np.array([clip(r_dd, -cfg.u1_max_mps2, cfg.u1_max_mps2),
                                clip(phi_dd, -cfg.u2_max_radps2, cfg.u2_max_radps2)])
        self._enc_plan = None

    def _encirclement_step(self, own: FloatArray, target: tuple[float, float, float, float],
                           peers: Mapping[int, PeerInfo], forced: bool, out: MpcOutput
                           ) -> tuple[bool, str, float, float]:
        cfg = self.config
        xo, yo, vxo, vyo = target
        r, _, r_dot, phi_dot = polar_state(own[0], own[1], own[2], own[3], xo, yo, vxo, vyo,
                                           cfg.fl_min_radius_m)
        _, _, n_e, _, gap_lead, gap_lag = self._lead_lag(own, peers, (xo, yo))
        team = n_e >= 2
        w_d = cfg.phi_dot_desired_radps
        if team:
            w_di = w_d + cfg.gamma_phi / 3.0 * (gap_lead - gap_lag)  # S-20
            w_di = clip(w_di, -cfg.phi_dot_max_radps, cfg.phi_dot_max_radps)
            spacing = TWO_PI / n_e
            lag_err = gap_lag - spacing
            lead_err = gap_lead - spacing
            out.lead_gap_rad = gap_lead
            out.lag_gap_rad = gap_lag
        else:
            w_di = w_d
            lag_err = lead_err = 0.0
        # Speed limit as an angular speed bound at the current radius (relative to the target).
        v_rel_max = max(self.mission.max_speed_mps - math.hypot(vxo, vyo), 0.05)
        w_max = min(cfg.phi_dot_max_radps, v_rel_max / max(r, cfg.r_min_eff_m))
        u_prev = self._u_enc if self._u_enc is not None else np.zeros(2)
        du1 = cfg.max_setpoint_step_m * min(self.model.k_x, self.model.k_y) / math.sqrt(2.0)
        du2 = du1 / max(r, cfg.r_min_eff_m)
        sol = self._encirclement.solve(r, r_dot, phi_dot, w_di, w_d, cfg.radius_desired_m,
                                       lag_err, lead_err, u_prev, w_max, team, (du1, du2))
        out.radius_m = r
        out.angular_speed_radps = phi_dot
        out.encircling_count = n_e
        self._enc_params = (r, r_dot, phi_dot, w_di)
        ok = sol.qp.ok and not forced
        if ok:
            self._u_enc = sol.input_u
            self._enc_plan = sol.plan
            self._enc_plan_age = 0
            return True, sol.qp.status, sol.qp.solve_time_us, sol.cost
        status = 'forced_failure' if forced else sol.qp.status
        self._enc_plan_age += 1
        if self._enc_plan is not None and self._enc_plan_age < len(self._enc_plan):
            self._u_enc = self._enc_plan[self._enc_plan_age].copy()
        else:
            # Saturated PD on the linearised polar model: bounded, stable around (R_D, w_Di).
            # Rate-limited like the QP's input, so the set-point does not jump either.
            u1 = -0.5 * (r - cfg.radius_desired_m) - 1.2 * r_dot
            u2 = -1.0 * (phi_dot - w_di)
            u1 = clip(u1, float(u_prev[0]) - du1, float(u_prev[0]) + du1)
            u2 = clip(u2, float(u_prev[1]) - du2, float(u_prev[1]) + du2)
            self._u_enc = np.array([clip(u1, -cfg.u1_max_mps2, cfg.u1_max_mps2),
                                    clip(u2, -cfg.u2_max_radps2, cfg.u2_max_radps2)])
        return False, status, sol.qp.solve_time_us, NAN

    # ------------------------------------------------------------------ inner loop
    def _boxed(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        (xlo, xhi), (ylo, yhi), (zlo, zhi) = self._box
        return clip(x, xlo, xhi), clip(y, ylo, yhi), clip(z, zlo, zhi)

    def inner_tick(self, t_s: float, own_state: Sequence[float]) -> tuple[float, float, float]:
        """
        Return the set-point (X_d, Y_d, Z_d) [m] for this inner-loop tick.

        Evaluates the FL (S-11/S-12) with the held (u1, u2), the blend (S-21), the speed governor
        and the set-point box. Always finite and inside the box.

        Parameters
        ----------
        t_s : float
            Mission time [s].
        own_state : sequence of float
            [x, y, vx, vy(, z)] [m, m/s].

        Returns
        -------
        tuple of float
            (X_d, Y_d, Z_d) [m].

        """
        if self._hold is not None:
            return self._hold
        z_d = self.mission.altitude_m
        x, y, vx, vy = (float(v) for v in own_state[:4])
        state_ok = (math.isfinite(x) and math.isfinite(y) and math.isfinite(vx)
                    and math.isfinite(vy) and math.isfinite(t_s))
        md = self.model
        if not state_ok:
            sp = self._last_setpoint
            if sp is None:
                sp = self.hold_setpoint(self.mission.path.position(0.0) + self._slot)[:2]
            return self._boxed(sp[0], sp[1], z_d)
        if self._hover_setpoint is not None:
            x_d, y_d = self._hover_setpoint
        elif self._mode is None:
            x_d = (md.a_x * x + md.b_x * vx) / md.k_x
            y_d = (md.a_y * y + md.b_y * vy) / md.k_y
        else:
            lam = self.blend_at(t_s)
            if self._target is None or self._u_enc is None:
                lam = 0.0
            if lam < 1.0 and self._u_form is not None:
                x_f, y_f = float(self._u_form[0]), float(self._u_form[1])
            else:
                x_f = (md.a_x * x + md.b_x * vx) / md.k_x
                y_f = (md.a_y * y + md.b_y * vy) / md.k_y
                if lam < 1.0:
                    self._u_form = np.array([x_f, y_f])
            if lam > 0.0:
                xo, yo, vxo, vyo = self._target_pos(t_s)
                cfg = self.config
                x_e, y_e = fl_setpoint(md, x, y, vx, vy, xo, yo, vxo, vyo,
                                       float(self._u_enc[0]), float(self._u_enc[1]),
                                       cfg.fl_min_radius_m)
                x_d = (1.0 - lam) * x_f + lam * x_e
                y_d = (1.0 - lam) * y_f + lam * y_e
            else:
                x_d, y_d = x_f, y_f
            x_d, y_d = limit_speed(md, x, y, vx, vy, x_d, y_d, self.mission.max_speed_mps,
                                   self.config.speed_governor_gain_1ps)
        if not (math.isfinite(x_d) and math.isfinite(y_d)):
            if self._last_setpoint is not None:
                x_d, y_d = self._last_setpoint
            else:
                x_d, y_d = md.a_x * x / md.k_x, md.a_y * y / md.k_y
        result = self._boxed(x_d, y_d, z_d)
        self._last_setpoint = (result[0], result[1])
        return result


def _finite2(pair: Sequence[float] | None) -> bool:
    return (pair is not None and len(pair) >= 2 and math.isfinite(pair[0])
            and math.isfinite(pair[1]))
