"""
mpc_controller: one UAV's MPC node (formation, encirclement, blend, failsafe, land, e-stop).

ROS glue around :class:`uav_tactics_control.core.UavControlCore`. Callbacks only validate and
cache; the control work runs in one tick function, driven

- in lockstep (``lockstep`` and ``use_sim_time``): by the own odometry (a guard condition triggered
  by the odometry callback answers tick t_k exactly once, stamped t_k, GRAPH.md), and by the sim
  clock (a jump callback of the ROS clock, called inside the /clock callback) that answers a tick
  only when the own odometry is stale;
- otherwise (free-running sim, lab): by the ROS-time timer at the inner-loop rate.

Node-level modes on top of the core's (CONTRACT ControllerState): MODE_HOVER before /mission/start
(hold at the first position), MODE_FAILSAFE with REASON_ODOM_STALE (hold the last valid position
until fresh odometry returns), REASON_BAD_INPUT (sim time jumped backwards: latched hold),
REASON_SOLVER_FAILED (after ``max_solver_failures`` failed MPC ticks: hold until a solve
succeeds), REASON_EMERGENCY_STOP (descend in place, latched), REASON_LANDING / REASON_LANDED
(service ``land``).
"""

import math
import os
from pathlib import Path
import struct
import sys
import time

from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Empty, Header
from std_srvs.srv import Trigger
from uav_tactics_control import conversions
from uav_tactics_control.core import (ControlConfig, FORMATION, MODE_NAMES, TacticInput,
                                      UavControlCore)
from uav_tactics_control.model import default_models_path, PlantModel
from uav_tactics_control.ros_common import (CLOCK_QOS, CONTROLLER_STATE_QOS, DiagnosticCounters,
                                            EMERGENCY_STOP_QOS, MISSION_START_QOS, ODOM_QOS,
                                            odom_topic, SETPOINT_PUB_QOS, TACTIC_QOS)
from uav_tactics_control.scenario import load_scenario, Scenario, ScenarioError
from uav_tactics_control.timing import TickTiming
from uav_tactics_msgs.msg import ControllerState, TacticDecision

__all__ = ['MpcControllerNode', 'main']

NAN = float('nan')
_NS = 1_000_000_000
_ODOM_TAKE_MAX = 64  # at most this many waiting odometry messages are taken before a free tick
MODE_HOVER = ControllerState.MODE_HOVER
MODE_FAILSAFE = ControllerState.MODE_FAILSAFE
REASON_NONE = ControllerState.REASON_NONE
REASON_ODOM_STALE = ControllerState.REASON_ODOM_STALE
REASON_EMERGENCY_STOP = ControllerState.REASON_EMERGENCY_STOP
REASON_LANDING = ControllerState.REASON_LANDING
REASON_LANDED = ControllerState.REASON_LANDED
REASON_SOLVER_FAILED = ControllerState.REASON_SOLVER_FAILED
REASON_BAD_INPUT = ControllerState.REASON_BAD_INPUT
TIMING_DIR_ENV = 'UAV_TACTICS_TIMING_DIR'  # fallback of the parameter timing_output_dir
_TACTIC_HISTORY = 3  # newest TacticDecisions kept per UAV (the tick uses the newest before t_k)

# ControlConfig fields as ROS parameters: (description with unit, low, high). Sample times are
# separate parameters (0 = the scenario's timing), force_solver_failure_ticks is replaced by the
# node's force_solver_failure hook.
_CONFIG_PARAMETERS: dict[str, tuple[str, float | None, float | None]] = {
    'horizon_steps': ('Prediction horizon M of both LMPCs [MPC ticks]', 1, 100),
    'q_formation': ('Formation LMPC state weight Q on [Ex, Ey, dEx, dEy] (S-4) '
                    '[1/m^2, 1/m^2, s^2/m^2, s^2/m^2], 4 values >= 0', None, None),
    'r_formation': ('Formation LMPC weight R on the set-point increments (S-4) [1/m^2], '
                    '2 values > 0', None, None),
    'alpha_r': ('Encirclement radius weight alpha_r of (14a) [1/m^2]', 0.0, 1e6),
    'beta': ('Encirclement angular-speed weight beta of (14a) [s^2/rad^2]', 0.0, 1e6),
    'rho': ('Encirclement lag spacing weight rho of (14b) [1/rad^2]', 0.0, 1e6),
    'zeta': ('Encirclement lead spacing weight zeta of (14c) [1/rad^2]', 0.0, 1e6),
    'r_u': ('Encirclement input weight R_u of J^u on (u1, u2) [s^4/m^2, s^4/rad^2], 2 values',
            None, None),
    'r_delta': ('Encirclement input-rate weight R_Delta of J^u [s^4/m^2, s^4/rad^2], 2 values',
                None, None),
    'u1_max_mps2': ('Hard bound |u1| = |r_ddot| of the encirclement LMPC [m/s^2]', 1e-3, 100.0),
    'u2_max_radps2': ('Hard bound |u2| = |phi_ddot| of the encirclement LMPC [rad/s^2]', 1e-3,
                      100.0),
    'radius_desired_m': ('Desired encirclement radius R_D [m]', 0.05, 100.0),
    'phi_dot_desired_radps': ('Desired angular speed phi_dot_D, positive counter-clockwise '
                              '[rad/s]', -10.0, 10.0),
    'gamma_phi': ('Gain gamma of the adaptive angular speed (S-20) [1/s]', 0.0, 100.0),
    'r_min_eff_m': ('Soft lower radius bound r_min_eff [m]', 0.0, 100.0),
    'r_max_m': ('Soft upper radius bound r_max [m]', 0.05, 1000.0),
    'phi_dot_max_radps': ('Soft bound |phi_dot| [rad/s]', 1e-3, 10.0),
    'r_dot_max_mps': ('Soft bound |r_dot| [m/s]', 1e-3, 10.0),
    'fl_min_radius_m': ('Radius guard r_eff = max(r, this) of the feedback linearisation [m]',
                        1e-3, 10.0),
    'blend_time_s': ('Blend time t_sm of S-21 (0: a step) [s]', 0.0, 600.0),
    'slack_weight': ('Quadratic weight of each per-step slack of the soft constraints [-]', 1e-6,
                     1e12),
    'separation_m': ('Minimum distance of a formation UAV to encircling UAVs [m]', 0.0, 100.0),
    'separation_range_m': ('Encircling UAVs closer than this get a separation constraint [m]',
                           0.0, 1000.0),
    'max_separation_peers': ('Separation constraint rows reserved in the formation QP [UAVs]', 0,
                             100),
    'rejoin_distance_m': ('A rejoining UAV enters the chain within this distance of its slot '
                          '[m]', 1e-3, 100.0),
    'speed_governor_gain_1ps': ('Gain of the inner-loop speed governor [1/s]', 1e-3, 1000.0),
    'solver': ('QP solver: daqp (dense, default) or osqp', None, None),
    'osqp_eps_abs': ('OSQP absolute tolerance [-]', 1e-12, 1.0),
    'osqp_eps_rel': ('OSQP relative tolerance [-]', 1e-12, 1.0),
    'osqp_polish': ('OSQP solution polishing [-]', None, None),
    'osqp_max_iter': ('OSQP iteration limit [iterations]', 1, 1000000),
}


def _descriptor(description: str, value: object, low: float | None, high: float | None,
                constraints: str = '') -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=description, read_only=True,
                                     additional_constraints=constraints)
    if low is not None and high is not None and not isinstance(value, bool):
        if isinstance(value, int):
            descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                     step=1)]
        elif isinstance(value, float):
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                                  to_value=float(high))]
    return descriptor


class MpcControllerNode(Node):
    """
    One UAV's controller node: caches its inputs and answers every inner-loop tick with a setpoint.

    Parameters
    ----------
    node_name
        The node name (``mpc_controller``; the namespace ``/uav<i>`` comes from the caller).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``, ``parameter_overrides``).

    Raises
    ------
    ScenarioError
        When ``scenario_file`` is missing or invalid.
    ValueError
        When a parameter is invalid (for example an unknown ``model`` or an inconsistent control
        configuration).

    """

    def __init__(self, node_name: str = 'mpc_controller', **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)  # type: ignore[arg-type]
        p = self._declare_parameters()
        self._uav_id: int = p['uav_id']
        scenario_file = p['scenario_file']
        if not scenario_file:
            raise ScenarioError('parameter scenario_file is empty: give the scenario YAML path')
        scenario = load_scenario(scenario_file)
        self._scenario: Scenario = scenario
        if self._uav_id not in scenario.uav_ids:
            raise ValueError(f'uav_id {self._uav_id} is not a UAV of scenario {scenario.name!r} '
                             f'(UAVs {list(scenario.uav_ids)})')
        model_name = p['model'] or scenario.model
        if model_name not in ('R1', 'literal', 'R2'):
            raise ValueError(f"model must be 'R1', 'literal', 'R2' or '' (the scenario's); "
                             f'got {model_name!r}')
        models_file = p['models_file'] or _default_models_file()
        self._model = PlantModel.from_config(model_name, models_file)
        inner_rate_hz = p['inner_rate_hz'] or scenario.timing.inner_rate_hz
        mpc_dt_s = p['mpc_dt_s'] or scenario.timing.mpc_dt_s
        self._mpc_every = int(round(mpc_dt_s * inner_rate_hz))
        if self._mpc_every < 1 or abs(self._mpc_every - mpc_dt_s * inner_rate_hz) > 1e-6:
            raise ValueError(f'mpc_dt_s ({mpc_dt_s} s) must be a whole number of inner-loop '
                             f'periods (1 / {inner_rate_hz} Hz)')
        values = {name: p[name] for name in _CONFIG_PARAMETERS}
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        forced = range(p['force_solver_failure_from'],
                       p['force_solver_failure_from'] + p['force_solver_failure'])
        self._config = ControlConfig.from_dict(dict(
            values, mpc_dt_s=mpc_dt_s, inner_rate_hz=inner_rate_hz,
            force_solver_failure_ticks=tuple(forced)))
        self._geometry = scenario.mission_geometry()
        self._core = UavControlCore(self._uav_id, self._model, self._config, self._geometry)
        self._inner_rate_hz = inner_rate_hz
        self._inner_dt_ns = int(round(_NS / inner_rate_hz))
        self._odom_timeout_ns = int(round(p['odom_timeout_s'] * _NS))
        self._predict_odometry = bool(p['predict_odometry'])
        self._setpoint_latency_s = float(p['setpoint_latency_s'])
        self._target_timeout_ns = int(round(
            (p['target_timeout_s'] or scenario.decision.target_timeout_s) * _NS))
        self._land_descent_mps = p['land_descent_mps']
        self._emergency_descent_mps = p['emergency_descent_mps']
        self._landed_altitude_m = p['landed_altitude_m']
        self._max_future_ns = int(round(p['max_future_stamp_s'] * _NS))
        self._max_age_ns = int(round(p['max_stamp_age_s'] * _NS))
        self._max_step_per_s = p['max_setpoint_speed_mps']
        self._max_solver_failures = p['max_solver_failures']
        self._start_wait_s = p['start_wait_s']
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._lockstep = bool(p['lockstep']) and use_sim_time
        self._use_sim_time = use_sim_time
        box = scenario.setpoint_box
        self._box = (box.x_m, box.y_m, box.z_m)
        margin = p['arena_margin_m']
        arena = scenario.arena
        self._plausible_box = tuple((lo - margin, hi + margin)
                                    for lo, hi in (arena.x_m, arena.y_m, arena.z_m))
        self._max_odom_speed_sq = p['max_odom_speed_mps'] ** 2
        self._floor_z_m = box.z_m[0]
        self._child_frame = f'uav{self._uav_id}/base_link'
        self._peer_ids = tuple(i for i in scenario.uav_ids if i != self._uav_id)

        # ---- cached inputs (written by callbacks only)
        self._own: conversions.OdomSample | None = None
        self._tactics: dict[int, list[conversions.TacticSample]] = {}
        self._peer_odom: dict[int, conversions.OdomSample] = {}
        self._mission_start_ns: int | None = None
        self._estop = False
        self._land_requested = False
        # ---- tick state
        self._answered_ns = -1
        self._clock_tick_ns = -1
        self._last_mpc_index = -1
        self._mode = -1
        self._reason = -1
        self._prestart_sp: tuple[float, float, float] | None = None
        self._last_sp: tuple[float, float, float] | None = None
        self._last_sp_ns = 0
        self._descent: tuple[float, float, float] | None = None  # x, y, z of the descent
        self._descent_is_estop = False
        self._mpc_origin_ns: int | None = None
        self._tactic_expired_ns = -1
        self._landing = False
        self._landed = False
        self._bad_input = False
        self._stale = False
        self._solver_failures = 0
        self._solver_hold = False
        self._out = None
        self._start_waited = False
        self._peer_subs: dict[int, object] = {}
        self._peer_unneeded: dict[int, int] = {}
        # Benchmark hook (bench/graph.py): per-tick timing, off unless a folder is given.
        self._timing_dir = p['timing_output_dir'] or os.environ.get(TIMING_DIR_ENV, '')
        self._timing = (TickTiming(inner_rate_hz, self._mpc_every, self._lockstep)
                        if self._timing_dir else None)
        timed = self._timing is not None

        # ---- entities
        self._counters = DiagnosticCounters(self, hardware_id=f'uav{self._uav_id}')
        self._setpoint_encoder = conversions.SetpointEncoder(conversions.WORLD_FRAME)
        self._state_msg = ControllerState()
        self._state_header = Header()
        self._state_header.frame_id = conversions.WORLD_FRAME
        # rclpy's default QoS-event handlers (incompatible QoS / type warnings) add two
        # waitables per entity to every executor round; they are opt-in here (qos_event_warnings).
        events = p['qos_event_warnings']
        pub_events = PublisherEventCallbacks(use_default_callbacks=events)
        sub_events = SubscriptionEventCallbacks(use_default_callbacks=events)
        self._sub_events = sub_events
        # A deep writer history (ros_common.SETPOINT_PUB_QOS): a descheduled recorder still gets
        # every setpoint; the readers keep depth 1.
        self._setpoint_pub = self.create_publisher(PointStamped, 'setpoint', SETPOINT_PUB_QOS,
                                                   event_callbacks=pub_events)
        self._state_pub = self.create_publisher(ControllerState, 'controller_state',
                                                CONTROLLER_STATE_QOS, event_callbacks=pub_events)
        # Odometry is parsed from its CDR bytes (raw): a full deserialization converts two
        # 36-double covariances per message, ~15x the cost of the fields the controller reads.
        self._odom_sub = self.create_subscription(
            Odometry, 'odom', self._on_odom_timed if timed else self._on_odom, ODOM_QOS,
            raw=True, event_callbacks=sub_events)
        self._tactic_subs = [self.create_subscription(
            TacticDecision, 'tactic', lambda m: self._on_tactic(m, self._uav_id), TACTIC_QOS,
            event_callbacks=sub_events)]
        for peer in self._peer_ids:
            self._tactic_subs.append(self.create_subscription(
                TacticDecision, f'/uav{peer}/tactic',
                lambda m, peer=peer: self._on_tactic(m, peer), TACTIC_QOS,
                event_callbacks=sub_events))
        self._start_sub = self.create_subscription(Header, '/mission/start',
                                                   self._on_mission_start, MISSION_START_QOS,
                                                   event_callbacks=sub_events)
        self._estop_sub = self.create_subscription(Empty, '/emergency_stop',
                                                   self._on_emergency_stop, EMERGENCY_STOP_QOS,
                                                   event_callbacks=sub_events)
        self._land_srv = self.create_service(Trigger, 'land', self._on_land)
        self._guard = self.create_guard_condition(self._on_guard_timed if timed
                                                  else self._on_guard)
        # Lockstep: the clock's jump callback (run inside the /clock callback, no executor round
        # of its own) answers a tick whose own odometry is stale. Otherwise: a ROS-time timer.
        self._tick_timer = (None if self._lockstep else self.create_timer(
            1.0 / inner_rate_hz, self._on_timer_timed if timed else self._on_timer))
        if timed and use_sim_time and not self._lockstep:
            self._timing_clock_sub = self.create_subscription(
                ClockMsg, '/clock', self._on_timing_clock, CLOCK_QOS, raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(1.0, self._on_diagnostics, clock=steady)
        self._start_timer = self.create_timer(self._start_wait_s, self._on_start_wait,
                                              clock=steady)
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=Duration(nanoseconds=1) if self._lockstep else None,
                          min_backward=Duration(nanoseconds=-1), on_clock_change=False),
            post_callback=self._on_time_jump)
        if self.get_namespace() != f'/uav{self._uav_id}':
            self.get_logger().warning(
                f'namespace {self.get_namespace()!r} is not /uav{self._uav_id} (uav_id '
                f'{self._uav_id}): its relative topics are not those of UAV {self._uav_id}')
        self.get_logger().info(
            f'uav {self._uav_id}: scenario {scenario.name!r} ({scenario_file}), model '
            f'{model_name}, inner {inner_rate_hz} Hz, MPC {mpc_dt_s} s, '
            f'{"lockstep" if self._lockstep else "timer"} ticks, '
            f'{"sim" if use_sim_time else "system"} time, odom timeout '
            f'{p["odom_timeout_s"]} s, solver {self._config.solver}, horizon '
            f'{self._config.horizon_steps}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> dict[str, object]:
        defaults = ControlConfig()
        specs: list[tuple[str, object, str, float | None, float | None, str]] = [
            ('uav_id', 1, 'Id of this UAV, from 1 [-]', 1, 65535, ''),
            ('scenario_file', '', 'Path of the scenario YAML (config/scenarios/*.yaml)', None,
             None, 'required'),
            ('lockstep', True, 'Answer every sim tick exactly once, driven by the own odometry '
             '(only with use_sim_time) [-]', None, None, ''),
            ('model', '', "Controller model: R1, literal or R2 ('' = the scenario's model)",
             None, None, "'', 'R1', 'literal' or 'R2'"),
            ('models_file', '', "Path of models.yaml ('' = the repository's config/models.yaml)",
             None, None, ''),
            ('mpc_dt_s', 0.0, 'MPC sample time delta (0 = the scenario timing.mpc_dt_s) [s]',
             0.0, 5.0, 'a whole number of inner-loop periods'),
            ('inner_rate_hz', 0.0, 'Inner-loop (setpoint) rate (0 = the scenario '
             'timing.inner_rate_hz) [Hz]', 0.0, 1000.0, ''),
            ('odom_timeout_s', 0.1, 'Own odometry older than this puts the controller in '
             'MODE_FAILSAFE (REASON_ODOM_STALE) within one inner-loop tick; peer odometry '
             'older than this is not used [s]', 0.005, 10.0, ''),
            ('predict_odometry', True, 'Predict the own odometry from its stamp to the tick '
             'time with the plant model under the last setpoint (latency compensation: mocap, '
             'transport, tick phase; the age is 0 in lockstep, so lockstep runs do not change) '
             '[-]', None, None, ''),
            ('setpoint_latency_s', 0.0, 'With predict_odometry: predict this much further, to '
             "when the vehicle applies the setpoint (the lab: the driver's link period and "
             'the Gumstix loop; 0 in the sim, which applies it at the tick) [s]', 0.0, 0.5, ''),
            ('target_timeout_s', 0.0, 'Keep the last TacticDecision (tactic, target estimate) of '
             'a silent decision node this long (0 = the scenario decision.target_timeout_s) '
             '[s]', 0.0, 1000.0, ''),
            ('land_descent_mps', 0.2, 'Descent rate of the setpoint during a landing (service '
             'land) [m/s]', 0.01, 5.0, ''),
            ('emergency_descent_mps', 0.3, 'Descent rate of the setpoint after /emergency_stop '
             '[m/s]', 0.01, 5.0, ''),
            ('landed_altitude_m', 0.1, 'Landed once the setpoint is on the floor of the setpoint '
             'box and the measured altitude is at most this above that floor [m]', 0.0, 10.0,
             ''),
            ('max_future_stamp_s', 0.05, 'Reject messages stamped more than this ahead of the '
             'own clock [s]', 0.0, 100.0, ''),
            ('max_stamp_age_s', 1.0, 'Reject messages stamped more than this behind the own '
             'clock [s]', 0.01, 1000.0, ''),
            ('arena_margin_m', 10.0, 'Reject odometry (cause implausible) farther than this '
             'outside the scenario arena [m]', 0.0, 1e6, ''),
            ('max_odom_speed_mps', 20.0, 'Reject odometry (cause implausible) faster than this '
             '[m/s]', 0.1, 1e6, ''),
            ('max_setpoint_speed_mps', 4.0, 'Last-resort rate limit of the published setpoint '
             '(S6 allows 0.5 m per 0.1 s) [m/s]', 0.01, 100.0, ''),
            ('max_solver_failures', 8, 'Consecutive failed MPC ticks before MODE_FAILSAFE '
             '(REASON_SOLVER_FAILED, hold); fewer are a transient failure [MPC ticks]', 1,
             100000, ''),
            ('start_wait_s', 2.0, 'Wait at most this long (wall time) for the latched '
             '/mission/start and, when started after the mission start (a restart), for the '
             'latched TacticDecision of the own decision node before answering ticks, so that a '
             'restarted controller resumes its mode [s]', 0.0, 60.0, ''),
            ('qos_event_warnings', False, 'Warn about publishers and subscribers with '
             'incompatible QoS or types (rclpy event handlers: two more waitables per entity in '
             'every executor round) [-]', None, None, ''),
            ('timing_output_dir', '', 'Benchmark hook (bench/graph.py): write per-tick timing '
             '(odometry reception to setpoint latency, tick lateness, missed MPC ticks; '
             "uav_tactics_control/timing.py) as JSON into this folder at shutdown ('' = off, "
             f'unless the environment variable {TIMING_DIR_ENV} names a folder)', None, None,
             ''),
            ('force_solver_failure', 0, 'Test hook: treat this many MPC ticks as failed solves '
             '[MPC ticks]', 0, 1000000, ''),
            ('force_solver_failure_from', 0, 'Test hook: index of the first forced failure among '
             'the MPC ticks of this node (0 = the first) [MPC ticks]', 0, 100000000, ''),
        ]
        for name, (description, low, high) in _CONFIG_PARAMETERS.items():
            value = getattr(defaults, name)
            if isinstance(value, tuple):
                value = [float(v) for v in value]
            constraints = "'daqp' or 'osqp'" if name == 'solver' else ''
            specs.append((name, value, description, low, high, constraints))
        values: dict[str, object] = {}
        for name, value, description, low, high, constraints in specs:
            descriptor = _descriptor(description, value, low, high, constraints)
            values[name] = self.declare_parameter(name, value, descriptor).value
        return values

    # ------------------------------------------------------------------ callbacks (cache only)
    def _plausibility_fault(self, fields: conversions.OdomFields) -> str:
        """Return 'implausible' for a position far outside the arena or an absurd speed."""
        x, y, z = fields.position
        vx, vy, vz = fields.linear
        (xlo, xhi), (ylo, yhi), (zlo, zhi) = self._plausible_box
        if not (xlo <= x <= xhi and ylo <= y <= yhi and zlo <= z <= zhi):
            return 'implausible'
        if vx * vx + vy * vy + vz * vz > self._max_odom_speed_sq:
            return 'implausible'
        return ''

    def _stamp_fault(self, stamp_ns: int) -> str:
        now_ns = self.get_clock().now().nanoseconds
        if self._use_sim_time and now_ns == 0:
            return ''  # no /clock yet: the stamp cannot be judged
        if stamp_ns > now_ns + self._max_future_ns:
            return 'stamp_future'
        if stamp_ns < now_ns - self._max_age_ns:
            return 'stamp_too_old'
        return ''

    def _on_odom(self, data: bytes) -> None:
        fields = conversions.parse_odometry_cdr(data)
        if fields is None:
            self._counters.reject('odom', 'malformed')
            self.get_logger().warning('rejected own odometry: malformed',
                                      throttle_duration_sec=1.0)
            return
        stamp_ns = fields.stamp_ns
        fault = conversions.odometry_fields_fault(fields, self._child_frame)
        if not fault:
            fault = self._plausibility_fault(fields) or self._stamp_fault(stamp_ns)
        own = self._own
        if not fault and own is not None and stamp_ns <= own.stamp_ns:
            if stamp_ns == own.stamp_ns:
                self._counters.duplicate('odom')
                if self._lockstep and stamp_ns > self._answered_ns:
                    self._guard.trigger()  # a re-publication of a tick not answered yet
                return
            fault = 'stamp_backwards'
        if fault:
            self._counters.reject('odom', fault)
            self.get_logger().warning(f'rejected own odometry: {fault}',
                                      throttle_duration_sec=1.0)
            return
        self._counters.accept('odom')
        self._own = conversions.odometry_fields_to_sample(fields)
        if self._lockstep:
            self._guard.trigger()

    def _on_peer_odom(self, data: bytes, peer: int) -> None:
        key = f'uav{peer}/odom'
        fields = conversions.parse_odometry_cdr(data)
        if fields is None:
            self._counters.reject(key, 'malformed')
            return
        stamp_ns = fields.stamp_ns
        fault = conversions.odometry_fields_fault(fields, f'uav{peer}/base_link')
        if not fault:
            fault = self._plausibility_fault(fields) or self._stamp_fault(stamp_ns)
        last = self._peer_odom.get(peer)
        if not fault and last is not None and stamp_ns <= last.stamp_ns:
            if stamp_ns == last.stamp_ns:
                self._counters.duplicate(key)
                return
            fault = 'stamp_backwards'
        if fault:
            self._counters.reject(key, fault)
            self.get_logger().warning(f'rejected odometry of UAV {peer}: {fault}',
                                      throttle_duration_sec=1.0)
            return
        self._counters.accept(key)
        self._peer_odom[peer] = conversions.odometry_fields_to_sample(fields)

    def _on_tactic(self, msg: TacticDecision, uav: int) -> None:
        key = 'tactic' if uav == self._uav_id else f'uav{uav}/tactic'
        fault = conversions.tactic_fault(msg, uav)
        if fault:
            self._counters.reject(key, fault)
            self.get_logger().warning(f'rejected TacticDecision of UAV {uav}: {fault}',
                                      throttle_duration_sec=1.0)
            return
        sample = conversions.tactic_to_sample(msg)
        history = self._tactics.setdefault(uav, [])
        if history and sample.stamp_ns <= history[-1].stamp_ns:
            if sample.stamp_ns == history[-1].stamp_ns:
                self._counters.duplicate(key)
                history[-1] = sample
                return
            history.clear()  # an older stamp: the decision node restarted its clock
        self._counters.accept(key)
        history.append(sample)
        if len(history) > _TACTIC_HISTORY:
            del history[0]
        if uav == self._uav_id and len(history) == 1:
            self._guard.trigger()  # a tick may be waiting for the first decision

    def _on_mission_start(self, msg: Header) -> None:
        if msg.frame_id not in (conversions.WORLD_FRAME, ''):
            self._counters.reject('/mission/start', 'frame_id')
            self.get_logger().warning('rejected /mission/start: frame_id',
                                      throttle_duration_sec=1.0)
            return
        self._counters.accept('/mission/start')
        self._mission_start_ns = conversions.time_to_ns(msg.stamp)
        self._guard.trigger()

    def _on_emergency_stop(self, msg: Empty) -> None:
        self._counters.accept('/emergency_stop')
        self._estop = True
        self._guard.trigger()

    def _on_land(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        if self._estop:
            response.success = False
            response.message = 'emergency stop active: descending already'
        elif self._landed:
            response.success = True
            response.message = 'landed already'
        else:
            response.success = True
            response.message = 'landing in place'
            self._land_requested = True
        return response

    def _on_time_jump(self, jump: TimeJump) -> None:
        if jump.delta.nanoseconds < 0:
            self._reset_after_time_jump()
            self._guard.trigger()
        elif self._lockstep:
            self._on_clock_tick(self.get_clock().now().nanoseconds)

    def _on_start_wait(self) -> None:
        self._start_waited = True
        self.destroy_timer(self._start_timer)  # one-shot: out of the wait set
        self._guard.trigger()

    def _on_diagnostics(self) -> None:
        self._counters.set_value('mode', MODE_NAMES.get(self._mode, 'NONE'))
        self._counters.set_value('reason', self._reason)
        self._counters.publish()

    # ------------------------------------------------------------------ tick drivers
    def _on_guard(self) -> None:
        own = self._own
        if not self._lockstep:
            return
        if own is not None and own.stamp_ns > self._answered_ns:
            self._tick(own.stamp_ns)
        elif self._clock_tick_ns > self._answered_ns:
            # A tick of the clock while the own odometry is stale (deferred to this executor
            # round, so that odometry of that tick already received is used instead).
            if own is None or self._clock_tick_ns - own.stamp_ns > self._odom_timeout_ns:
                self._tick(self._clock_tick_ns)

    def _on_timer(self) -> None:
        self._take_waiting_odometry()
        self._tick(self.get_clock().now().nanoseconds)

    def _take_waiting_odometry(self) -> None:
        """
        Take the own odometry that arrived but waits for the executor, before a free tick.

        After the process was descheduled (a loaded host), the executor can run the timer
        before the subscription that is ready in the same round: the tick then judged odometry
        that had arrived as stale (measured on the HIL emulators: a false ODOM_STALE failsafe
        with a 0.171 s old state while the recorder saw no gap). Messages taken here go through
        the subscription's own callback; the executor then finds none.
        """
        handle = self._odom_sub.handle
        for _ in range(_ODOM_TAKE_MAX):
            with handle:
                taken = handle.take_message(Odometry, True)
            if taken is None:
                return
            if self._timing is not None:
                self._on_odom_timed(taken[0], taken[1] or {})
            else:
                self._on_odom(taken[0])

    def _on_clock_tick(self, now_ns: int) -> None:
        """Answer the clock's tick in lockstep only when the own odometry is stale."""
        k = (now_ns * self._inner_rate_hz) / _NS
        tick_ns = int(round(round(k) * _NS / self._inner_rate_hz))
        own = self._own
        if tick_ns <= self._answered_ns:
            return
        if own is None or tick_ns - own.stamp_ns > self._odom_timeout_ns:
            self._clock_tick_ns = tick_ns
            self._guard.trigger()

    # ------------------------------------------------------------------ the tick
    def _usable_tactic(self, uav: int, tick_ns: int) -> conversions.TacticSample | None:
        """Return the newest TacticDecision of ``uav`` stamped before the tick (GRAPH.md)."""
        history = self._tactics.get(uav)
        if not history:
            return None
        chosen = None
        for sample in reversed(history):
            if sample.stamp_ns < tick_ns or not self._lockstep:
                chosen = sample
                break
        if chosen is None:
            chosen = history[0]  # only newer-or-equal ones (a restarted node): use the oldest
            if chosen.stamp_ns > tick_ns:
                return None
        return chosen

    def _reset_after_time_jump(self) -> None:
        if not self._bad_input:
            self.get_logger().error('time jumped backwards: MODE_FAILSAFE (REASON_BAD_INPUT), '
                                    'holding the last valid position; restart the controller')
        self._bad_input = True
        self._counters.count('time_jumps_backwards')
        self._own = None if self._own is None else conversions.OdomSample(
            -1, self._own.x, self._own.y, self._own.z, self._own.vx, self._own.vy)
        self._answered_ns = -1
        self._clock_tick_ns = -1
        self._mpc_origin_ns = None
        self._tactics.clear()
        self._peer_odom.clear()

    def _tick(self, tick_ns: int) -> None:
        if tick_ns <= self._answered_ns:
            return
        own = self._own
        start_ns = self._mission_start_ns
        if own is None:
            # No odometry ever: say so (once) after the start wait, not at start-up, so that a
            # restarted controller does not overwrite its predecessor's latched state early.
            if self._start_waited and (self._mode != MODE_FAILSAFE
                                       or self._reason != REASON_ODOM_STALE):
                self._set_mode(tick_ns, MODE_FAILSAFE, REASON_ODOM_STALE, 'no odometry yet',
                               NAN, None)
            return
        if not self._start_waited and not self._estop and self._core.last_output is None:
            if start_ns is None:
                return  # wait for the latched /mission/start (a restarted controller resumes)
            if tick_ns > start_ns and self._uav_id not in self._tactics:
                # Started after the mission start (a restart): wait for the decision node's
                # latched tactic, so that the controller resumes its mode (discovery of that
                # publisher takes a fraction of a second; at most start_wait_s).
                return
        self._answered_ns = tick_ns
        age_ns = tick_ns - own.stamp_ns
        age_s = 1e-9 * max(age_ns, 0)
        stale = age_ns > self._odom_timeout_ns
        state = own.state()
        core = self._core
        publish_state = False
        blend = NAN
        if self._land_requested and not self._landing and not self._estop:
            self._land_requested = False
            self._landing = True
            self._descent = self._descent_start(state)
        if self._estop and (self._descent is None or not self._descent_is_estop):
            self._descent = self._descent_start(state)
            self._descent_is_estop = True
        if self._estop or self._landing:
            rate = self._emergency_descent_mps if self._estop else self._land_descent_mps
            x, y, z = self._descent
            z = max(self._floor_z_m, z - rate * self._inner_dt_ns * 1e-9)
            self._descent = (x, y, z)
            sp = (x, y, z)
            if self._estop:
                mode, reason, detail = MODE_FAILSAFE, REASON_EMERGENCY_STOP, 'emergency stop'
            else:
                if (not self._landed and z <= self._floor_z_m and not stale
                        and own.z <= self._floor_z_m + self._landed_altitude_m):
                    self._landed = True
                if self._landed:
                    mode, reason, detail = MODE_FAILSAFE, REASON_LANDED, 'landed'
                else:
                    mode, reason, detail = MODE_FAILSAFE, REASON_LANDING, 'landing in place'
            publish_state = self._mpc_due(tick_ns, start_ns)
        elif self._bad_input or stale:
            if not core.holding:
                core.hold((own.x, own.y))
            self._stale = stale
            sp = core.inner_tick(0.0, state)
            if self._bad_input:
                mode, reason, detail = (MODE_FAILSAFE, REASON_BAD_INPUT,
                                        'time jumped backwards: holding the last valid position')
            else:
                mode, reason, detail = (MODE_FAILSAFE, REASON_ODOM_STALE,
                                        f'own odometry {age_s:.3f} s old: holding the last '
                                        'valid position')
            publish_state = self._mpc_due(tick_ns, start_ns)
        elif start_ns is None:
            if self._prestart_sp is None:
                self._prestart_sp = core.hold_setpoint((own.x, own.y))
            sp = self._prestart_sp
            mode, reason, detail = MODE_HOVER, REASON_NONE, 'waiting for /mission/start'
            blend = 0.0
            publish_state = self._mpc_due(tick_ns, start_ns)
        else:
            if self._stale:
                self._stale = False
                if not self._solver_hold:
                    core.release_hold()
            t_s = 1e-9 * (tick_ns - start_ns)
            if self._predict_odometry:
                state = core.predict_state(state, age_s + self._setpoint_latency_s)
            if self._mpc_due(tick_ns, start_ns) or core.last_output is None:
                self._out = self._mpc_tick(t_s, tick_ns, state)
                publish_state = True
            sp = core.inner_tick(t_s, state)
            blend = core.blend_at(t_s)
            last = self._out
            mode = core.mode_at(t_s)
            if mode is None:
                mode = MODE_HOVER
            reason = REASON_NONE
            detail = ''
            if self._solver_hold:
                mode, reason = MODE_FAILSAFE, REASON_SOLVER_FAILED
                detail = f'{self._solver_failures} failed MPC ticks: holding'
            elif last is not None and last.reason != REASON_NONE:
                reason = last.reason
                detail = last.solver_status
        sp = self._safe_setpoint(tick_ns, sp)
        self._setpoint_pub.publish(self._setpoint_encoder.encode(tick_ns, sp[0], sp[1], sp[2]))
        if self._timing is not None:
            self._timing.setpoint_published(own, tick_ns, time.time_ns())
        if publish_state or mode != self._mode or reason != self._reason:
            with_out = start_ns is not None and (mode != MODE_FAILSAFE
                                                 or reason == REASON_SOLVER_FAILED)
            self._set_mode(tick_ns, mode, reason, detail, age_s,
                           self._out if with_out else None, blend)

    def _descent_start(self, state: tuple[float, ...]) -> tuple[float, float, float]:
        self._descent_is_estop = False
        xy = self._core.hold_setpoint((state[0], state[1]))
        z = self._last_sp[2] if self._last_sp is not None else self._geometry.altitude_m
        return (xy[0], xy[1], z)

    def _mpc_due(self, tick_ns: int, start_ns: int | None) -> bool:
        """Return True on the first tick of every MPC period (ticks counted from the start)."""
        origin = start_ns if start_ns is not None else 0
        if origin != self._mpc_origin_ns:
            self._mpc_origin_ns = origin
            self._last_mpc_index = -(1 << 62)
        k = int(round((tick_ns - origin) * self._inner_rate_hz / _NS))
        index = k // self._mpc_every
        if index > self._last_mpc_index:
            self._last_mpc_index = index
            return True
        return False

    def _mpc_tick(self, t_s: float, tick_ns: int, state: tuple[float, ...]) -> object:
        core = self._core
        own_tactic = self._usable_tactic(self._uav_id, tick_ns)
        start_ns = self._mission_start_ns or 0
        if own_tactic is None:
            tactic_in = None
        elif tick_ns - own_tactic.stamp_ns > self._target_timeout_ns:
            # The decision node is silent: its last tactic and target estimate have expired.
            # Leave like a released latch (formation, blending back from the expiry time).
            expiry_ns = own_tactic.stamp_ns + self._target_timeout_ns
            tactic_in = TacticInput(FORMATION, 1e-9 * (expiry_ns - start_ns))
            if self._tactic_expired_ns != own_tactic.stamp_ns:
                self._tactic_expired_ns = own_tactic.stamp_ns
                self._counters.count('tactic_expired')
                self.get_logger().warning(
                    f'no TacticDecision for {1e-9 * (tick_ns - own_tactic.stamp_ns):.1f} s '
                    '(> target_timeout_s): FORMATION without a target')
        else:
            tactic_in = conversions.tactic_input(own_tactic, start_ns)
        peers = {}
        for peer in self._peer_ids:
            sample = self._usable_tactic(peer, tick_ns)
            if sample is None or tick_ns - sample.stamp_ns > self._target_timeout_ns:
                continue  # unknown, or its decision node is silent: not a member any more
            odom = self._peer_odom.get(peer)
            # Fresh: at most odom_timeout_s old; in lockstep only odometry stamped <= t_k counts
            # (GRAPH.md), free-running the clock may lag the sim's stamps a little.
            fresh = (odom is not None and peer in self._peer_subs
                     and abs(tick_ns - odom.stamp_ns) <= self._odom_timeout_ns
                     and not (self._lockstep and odom.stamp_ns > tick_ns))
            peers[peer] = conversions.peer_info(sample, odom, fresh)
        needed = core.needed_peer_odometry(t_s, state, tactic_in, peers)
        self._update_peer_subscriptions(needed)
        out = core.mpc_tick(t_s, state, tactic_in, peers)
        if out.solver_ok:
            self._solver_failures = 0
            if self._solver_hold:
                self._solver_hold = False
                core.release_hold()
        else:
            self._solver_failures += 1
            if self._solver_failures >= self._max_solver_failures and not self._solver_hold:
                self._solver_hold = True
                core.hold((state[0], state[1]))
                self.get_logger().error(f'{self._solver_failures} failed MPC ticks: '
                                        'MODE_FAILSAFE, holding', throttle_duration_sec=5.0)
            self._counters.count('solver_failures')
        return out

    def _update_peer_subscriptions(self, needed: set[int]) -> None:
        for peer in needed:
            self._peer_unneeded.pop(peer, None)
            if peer not in self._peer_subs and peer in self._peer_ids:
                self._peer_subs[peer] = self.create_subscription(
                    Odometry, odom_topic(peer), lambda m, peer=peer: self._on_peer_odom(m, peer),
                    ODOM_QOS, raw=True, event_callbacks=self._sub_events)
        for peer in list(self._peer_subs):
            if peer in needed:
                continue
            # Keep a subscription one more MPC tick (no churn when a role flickers).
            count = self._peer_unneeded.get(peer, 0) + 1
            if count >= 2:
                self.destroy_subscription(self._peer_subs.pop(peer))
                self._peer_odom.pop(peer, None)
                self._peer_unneeded.pop(peer, None)
            else:
                self._peer_unneeded[peer] = count

    def _safe_setpoint(self, tick_ns: int, sp: tuple[float, float, float]
                       ) -> tuple[float, float, float]:
        """Return the setpoint finite, inside the box and rate limited (last-resort guards)."""
        x, y, z = sp
        last = self._last_sp
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self._counters.count('non_finite_setpoints')
            if last is None:
                x, y, z = self._core.hold_setpoint((self._own.x, self._own.y))
            else:
                x, y, z = last
        (xlo, xhi), (ylo, yhi), (zlo, zhi) = self._box
        x = min(max(x, xlo), xhi)
        y = min(max(y, ylo), yhi)
        z = min(max(z, zlo), zhi)
        if last is not None:
            dt_ns = max(tick_ns - self._last_sp_ns, self._inner_dt_ns)
            step = self._max_step_per_s * dt_ns * 1e-9
            dx = x - last[0]
            dy = y - last[1]
            dz = z - last[2]
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dist > step:
                self._counters.count('rate_limited_setpoints')
                scale = step / dist
                x = last[0] + dx * scale
                y = last[1] + dy * scale
                z = last[2] + dz * scale
        result = (x, y, z)
        self._last_sp = result
        self._last_sp_ns = tick_ns
        return result

    def _set_mode(self, tick_ns: int, mode: int, reason: int, detail: str, age_s: float,
                  out: object, blend: float = NAN) -> None:
        changed = mode != self._mode or reason != self._reason
        self._mode = mode
        self._reason = reason
        if changed:
            self.get_logger().info(f'mode {MODE_NAMES.get(mode, mode)}, reason {reason}'
                                   + (f' ({detail})' if detail else ''))
        conversions.ns_to_time(tick_ns, self._state_header.stamp)
        conversions.fill_controller_state(self._state_msg, self._state_header, self._uav_id,
                                          mode, reason, detail, age_s, out)
        if math.isfinite(blend):
            self._state_msg.blend = blend
        self._state_pub.publish(self._state_msg)

    # ------------------------------------------------------------------ timing (benchmark hook)
    def _on_odom_timed(self, data: bytes, info: dict) -> None:
        callback_ns = time.time_ns()
        own = self._own
        self._on_odom(data)
        if self._own is not own and self._own is not None:
            self._timing.odom_received(self._own, info.get('received_timestamp') or 0,
                                       callback_ns)

    def _on_timing_clock(self, data: bytes, info: dict) -> None:
        if len(data) >= 12:
            sec, nsec = struct.unpack_from('<iI', data, 4)
            self._timing.clock_received(sec * _NS + nsec,
                                        info.get('received_timestamp') or time.time_ns())

    def _on_guard_timed(self) -> None:
        self._timing.callback_started(time.time_ns())
        self._on_guard()
        self._timing.callback_ended(time.time_ns(), self._answered_ns, self._last_mpc_index,
                                    self._mpc_origin_ns)

    def _on_timer_timed(self) -> None:
        self._timing.callback_started(time.time_ns(), self.get_clock().now().nanoseconds)
        self._on_timer()
        self._timing.callback_ended(time.time_ns(), self._answered_ns, self._last_mpc_index,
                                    self._mpc_origin_ns)

    def destroy_node(self) -> None:
        """Write the timing file (when ``timing_output_dir`` is set), then destroy the node."""
        timing, self._timing = getattr(self, '_timing', None), None
        if timing is not None:
            name = f'{self.get_namespace().strip("/").replace("/", "_")}_{self.get_name()}'
            try:
                timing.write(self._timing_dir, f'{name}_{os.getpid()}',
                             {'node': self.get_fully_qualified_name(), 'pid': os.getpid()})
            except OSError as exc:
                print(f'mpc_controller: cannot write the timing file: {exc}', file=sys.stderr)
        super().destroy_node()


def _default_models_file() -> str | None:
    """Return config/models.yaml of UAV_TACTICS_ROOT, else the one above this module."""
    root = os.environ.get('UAV_TACTICS_ROOT')
    if root:
        candidate = Path(root) / 'config' / 'models.yaml'
        if candidate.is_file():
            return str(candidate)
    found = default_models_path()
    return None if found is None else str(found)


# Exit status on a configuration error, as qball_driver, the sim and argparse use it.
EXIT_CONFIG = 2


def main(args: list[str] | None = None) -> int:
    """Run one mpc_controller node until shutdown; return 2 (EXIT_CONFIG) on a bad config."""
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:  # rcl refused the arguments (e.g. a broken --params-file)
        print(f'mpc_controller: invalid arguments: {exc}', file=sys.stderr)
        return EXIT_CONFIG
    node = None
    status = 0
    try:
        node = MpcControllerNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ScenarioError, ValueError, FileNotFoundError, InvalidParameterTypeException,
            InvalidParameterValueException) as exc:
        print(f'mpc_controller: {exc}', file=sys.stderr)
        status = EXIT_CONFIG
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
