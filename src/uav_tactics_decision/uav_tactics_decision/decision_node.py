"""
The ``tactic_decision`` node: one UAV's fuzzy decision, target sensing and relaying, capacity rule.

Runs as ``/uav<i>/tactic_decision`` (CONTRACT.md). Every decision tick it publishes a
TacticDecision on its ``tactic`` topic; it senses targets from ``/target<j>/odom``, sends and
relays TargetPacket copies on ``/target_packets`` and reads the other UAVs' ``tactic`` topics for
the capacity rule (SPEC §9). The decision itself (fuzzy controller, capacity rule, switch gate,
latch) is the pure core of :mod:`uav_tactics_decision.fuzzy` and :mod:`uav_tactics_decision.logic`;
the packet rules are :mod:`uav_tactics_decision.packets`. This module is ROS glue only.

Parameter precedence (documented in ``config/tactic_decision.yaml`` too): the radii, timeouts,
packet period, hop limit and rule base come from the scenario file's ``decision`` section (or
the loader's defaults when the scenario omits a key), unless the ROS parameter of the same name is
*set*, i.e. given a value > 0 (``hop_limit``: >= 0; ``rulebase_file``: non-empty), which then
wins. The receive-path packet fault comes from the ``fault_packet_*`` parameters when either is
> 0, else from the scenario's first ``packet_loss`` fault that applies to this UAV (values
``loss_probability``, ``delay_s``, ``seed``; its ``start_s`` and ``duration_s``). The target table
(threat, importance, max_encirclers) and the timing (inner-loop rate, decision period) always come
from the scenario.

Lockstep (GRAPH.md): a decision tick t_k is answered when this UAV's own odometry stamped t_k
arrives (t_k a multiple of ``timing.decision_dt_s``), exactly once, stamped t_k; the capacity rule
uses the other UAVs' newest TacticDecision stamped before t_k. Free-running (``lockstep`` false or
``use_sim_time`` false): a ROS-time timer of period ``decision_dt_s`` uses the newest data.

Authentication (issue 7; docs/security.md): with ``packet_keys_file`` set, the node signs its own
packets and its relays (HMAC-SHA256, :mod:`uav_tactics_decision.packet_auth`) and checks every
tagged copy it receives; with ``require_authentication`` it also rejects unsigned copies, and it
refuses to start when the key file is missing, malformed, readable by others or lacks this UAV's
key. Received copies must lie in the stamp window [now - target_timeout_s, now +
stamp_future_tolerance_s] (ROS time: sim time in simulation, so lab computers need synchronised
clocks) and are replay-checked on (sender_id, boot_id, seq) and relay_id (packets.py).

Restart: before its first decision the node waits (at most ``relatch_wait_s`` of wall time) for
its controller's last ControllerState and, if a previous incarnation's TacticDecision is still
available on its own ``tactic`` topic (both transient local), for that too; MODE_BLENDING or
MODE_ENCIRCLEMENT, or a previous ENCIRCLEMENT decision, re-latch ENCIRCLEMENT, so a restart
never un-latches an encircling UAV. A node whose first decision comes more than two decision
periods after /mission/start (lockstep: after sim time 0; a respawn, since every peer has
decided by then) also waits for a TacticDecision of every other UAV of the scenario (latched by
the live peers): a respawned node that decided before discovering its peers saw a free target
and switched beside a latched encircler (the soak). A peer that is not running costs the wait
once.
"""

from collections import deque
import dataclasses
import math
import os
from pathlib import Path
import sys
import time
from typing import Any, NamedTuple

from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import Header
from uav_tactics_control.ros_common import (
    CONTROLLER_STATE_QOS, DiagnosticCounters, MISSION_START_QOS, ODOM_QOS, TACTIC_QOS,
    TARGET_PACKETS_QOS)
from uav_tactics_control.scenario import load_scenario, Scenario, ScenarioError, TargetSpec
from uav_tactics_decision.auth import AuthError, load_keys
from uav_tactics_decision.conversions import (
    odom_sample, packet_from_msg, packet_to_msg, point_tuple, s_to_ns,
    tactic_decision_msg, time_to_ns, vector_tuple)
from uav_tactics_decision.fuzzy import FuzzyController
from uav_tactics_decision.logic import (
    capacity_rule, DecisionConfig, DecisionCore, ENCIRCLEMENT, FORMATION, PeerTactic, wish)
from uav_tactics_decision.packet_auth import PacketAuthenticator
from uav_tactics_decision.packets import (
    ACCEPTED, DUPLICATE, horizontal_distance_m, OUT_OF_RANGE, Packet, PacketConfig, PacketFilter,
    PacketSender, ReceiveFaultConfig, ReceiveFaultInjector, REJECTED, TargetEstimate,
    TargetEstimates, VelocityEstimator)
from uav_tactics_decision.rulebase import load_controller
from uav_tactics_msgs.msg import ControllerState, TacticDecision, TargetPacket

__all__ = ['DecisionNodeSettings', 'TacticDecisionNode', 'main', 'make_authenticator',
           'resolve_settings']

PACKETS_TOPIC = '/target_packets'
PACKETS_KEY = 'target_packets'
_NS = 1_000_000_000
_TICK_TOLERANCE_NS = 500_000  # 0.5 ms: a stamp this close to a multiple of the period is a tick
_MAX_ABS_POSITION_M = 1e6  # odometry farther out than this on any axis is not a real pose [m]


@dataclasses.dataclass(frozen=True)
class DecisionNodeSettings:
    """The resolved configuration of one decision node (parameters + scenario)."""

    uav_id: int
    uav_ids: tuple[int, ...]
    targets: tuple[TargetSpec, ...]
    sensing_radius_m: float
    communication_radius_m: float
    switch_distance_m: float
    target_timeout_s: float
    packet_period_s: float
    hop_limit: int
    rulebase_path: str
    inner_rate_hz: float
    decision_dt_s: float
    lockstep: bool
    stamp_future_tolerance_s: float
    relatch_wait_s: float
    lockstep_wait_s: float
    blend_time_s: float
    velocity_window_s: float
    fault: ReceiveFaultConfig
    sources: tuple[tuple[str, str], ...] = ()
    """Where each scenario-overridable value came from: ``(name, 'parameter' | 'scenario')``."""

    def target(self, target_id: int) -> TargetSpec | None:
        """Return the scenario's target ``target_id`` (None when unknown)."""
        for t in self.targets:
            if t.target_id == target_id:
                return t
        return None


def _resolve_rulebase(name: str, scenario_file: str) -> str:
    """Resolve a rule base path: absolute, or relative to cwd, $UAV_TACTICS_ROOT or the repo."""
    candidate = Path(name)
    if candidate.is_absolute():
        return str(candidate)
    roots = [Path.cwd()]
    if os.environ.get('UAV_TACTICS_ROOT'):
        roots.append(Path(os.environ['UAV_TACTICS_ROOT']))
    roots.extend(Path(scenario_file).resolve().parents)
    roots.extend(Path(__file__).resolve().parents)
    for root in roots:
        if (root / candidate).is_file():
            return str(root / candidate)
    return str(candidate)  # let the loader name the missing file


def _scenario_packet_fault(scenario: Scenario, uav_id: int, seed: int) -> ReceiveFaultConfig:
    """
    Return the receive fault of the scenario's first ``packet_loss`` fault for this UAV.

    Keys of the fault's ``values``: ``loss_probability`` [-] and ``delay_s`` [s] (both optional,
    default 0) and ``seed`` (default: the ``fault_seed`` parameter plus the UAV id); ``uav_ids``
    empty means every UAV. No such fault: no fault.
    """
    for f in scenario.faults:
        if f.kind == 'packet_loss' and (not f.uav_ids or uav_id in f.uav_ids):
            try:
                return ReceiveFaultConfig(
                    loss_probability=float(f.value('loss_probability', 0.0)),
                    delay_s=float(f.value('delay_s', 0.0)),
                    seed=int(f.value('seed', seed + uav_id)), start_s=f.start_s,
                    duration_s=f.duration_s)
            except (TypeError, ValueError) as exc:
                raise ScenarioError(f'{scenario.source}: fault packet_loss: {exc}') from None
    return ReceiveFaultConfig(seed=seed)


def resolve_settings(params: dict[str, Any], scenario: Scenario) -> DecisionNodeSettings:
    """
    Combine the node's parameters with the scenario (parameters win when set).

    Parameters
    ----------
    params
        The declared parameter values by name.
    scenario
        The loaded scenario.

    Returns
    -------
    DecisionNodeSettings
        The resolved settings.

    Raises
    ------
    ValueError
        When ``uav_id`` is not a UAV of the scenario.

    """
    uav_id = int(params['uav_id'])
    if uav_id not in scenario.uav_ids:
        raise ValueError(f'uav_id {uav_id} is not a UAV of scenario {scenario.name!r} '
                         f'({scenario.source}: ids {list(scenario.uav_ids)})')
    dec = scenario.decision
    sources = []
    values: dict[str, Any] = {}
    for name in ('sensing_radius_m', 'communication_radius_m', 'switch_distance_m',
                 'target_timeout_s', 'packet_period_s'):
        given = float(params[name])
        values[name] = given if given > 0.0 else float(getattr(dec, name))
        sources.append((name, 'parameter' if given > 0.0 else 'scenario'))
    hop = int(params['hop_limit'])
    values['hop_limit'] = hop if hop >= 0 else int(dec.hop_limit)
    sources.append(('hop_limit', 'parameter' if hop >= 0 else 'scenario'))
    rulebase = str(params['rulebase_file']) or dec.rulebase
    sources.append(('rulebase', 'parameter' if params['rulebase_file'] else 'scenario'))
    fault = ReceiveFaultConfig(
        loss_probability=float(params['fault_packet_loss_probability']),
        delay_s=float(params['fault_packet_delay_s']), seed=int(params['fault_seed']),
        start_s=float(params['fault_start_s']), duration_s=float(params['fault_duration_s']))
    if not fault.enabled:
        fault = _scenario_packet_fault(scenario, uav_id, fault.seed)
    sources.append(('fault', 'parameter' if params['fault_packet_loss_probability']
                    or params['fault_packet_delay_s'] else 'scenario'))
    return DecisionNodeSettings(
        uav_id=uav_id, uav_ids=scenario.uav_ids, targets=scenario.targets,
        rulebase_path=_resolve_rulebase(rulebase, scenario.source),
        inner_rate_hz=scenario.timing.inner_rate_hz,
        decision_dt_s=scenario.timing.decision_dt_s, lockstep=bool(params['lockstep']),
        stamp_future_tolerance_s=float(params['stamp_future_tolerance_s']),
        relatch_wait_s=float(params['relatch_wait_s']),
        lockstep_wait_s=float(params['lockstep_wait_s']),
        blend_time_s=float(params['blend_time_s']),
        velocity_window_s=float(params['velocity_window_s']), fault=fault,
        sources=tuple(sources), **values)


class PeerRecord(NamedTuple):
    """One TacticDecision heard from another UAV."""

    stamp_ns: int
    uav_id: int
    wish: bool
    distance_m: float
    tactic: int
    target_id: int
    position_m: tuple[float, float, float]


class _TargetSample(NamedTuple):
    stamp_ns: int
    position_m: tuple[float, float, float]


def _float_range(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]


def _int_range(lo: int, hi: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=lo, to_value=hi, step=1)]


# name: (default, description with unit, range or None). Ranges are checked by rclpy.
PARAMETERS: dict[str, tuple[Any, str, Any]] = {
    'uav_id': (1, 'Id of this UAV (1-based) [-]; must be a UAV of the scenario',
               _int_range(1, 65535)),
    'scenario_file': ('', 'Path of the scenario YAML (targets table, radii, timing) [-]', None),
    'rulebase_file': ('', 'Path of the rule base YAML; empty: decision.rulebase of the scenario '
                      '[-]', None),
    'lockstep': (True, 'Answer each decision tick of own odometry exactly once, stamped with it '
                 '(only with use_sim_time) [-]', None),
    'sensing_radius_m': (0.0, 'Sensing radius (horizontal); 0: the scenario value [m]',
                         _float_range(0.0, 1e5)),
    'communication_radius_m': (0.0, 'Communication radius (horizontal); 0: the scenario value [m]',
                               _float_range(0.0, 1e5)),
    'switch_distance_m': (0.0, 'Switch gate distance; 0: the scenario value [m]',
                          _float_range(0.0, 1e5)),
    'target_timeout_s': (0.0, 'A target without an accepted packet this long is lost; 0: the '
                         'scenario value [s]', _float_range(0.0, 1e5)),
    'packet_period_s': (0.0, 'Period of the packets of a sensed target; 0: the scenario value '
                        '[s]', _float_range(0.0, 60.0)),
    'hop_limit': (-1, 'Maximum relays of a packet; -1: the scenario value [-]',
                  _int_range(-1, 255)),
    'stamp_future_tolerance_s': (1.0, 'A packet stamped later than now + this is rejected [s]',
                                 _float_range(0.0, 60.0)),
    'relatch_wait_s': (2.0, 'Wall time to wait at start for the last state of the controller '
                       'and, after a respawn, for a TacticDecision of every peer before the '
                       'first decision [s]', _float_range(0.0, 60.0)),
    'lockstep_wait_s': (1.0, 'Lockstep: longest wall time a tick waits for the previous-tick '
                        'decision of an active peer and the sample of t_k of an active target '
                        '[s]', _float_range(0.0, 60.0)),
    'blend_time_s': (5.0, 'Blend time t_sm of the controller, to rebuild tactic_since when '
                     're-latching from a ControllerState [s]', _float_range(0.0, 60.0)),
    'velocity_window_s': (1.0, 'Window of the least-squares velocity estimate of a sensed target '
                          '[s]', _float_range(0.05, 10.0)),
    'fault_packet_loss_probability': (0.0, 'Receive-path fault: probability that a received '
                                      'packet copy is dropped [-]', _float_range(0.0, 1.0)),
    'fault_packet_delay_s': (0.0, 'Receive-path fault: delay of every received packet copy '
                             '(ROS time) [s]', _float_range(0.0, 10.0)),
    'fault_seed': (0, 'Seed of the receive-path loss draws [-]', _int_range(0, 2**31 - 1)),
    'fault_start_s': (0.0, 'Receive-path fault active from this mission time [s]',
                      _float_range(0.0, 1e6)),
    'fault_duration_s': (0.0, 'Receive-path fault duration; 0: until the end [s]',
                         _float_range(0.0, 1e6)),
    'require_authentication': (False, 'Reject target packets without a valid HMAC-SHA256 tag of '
                               'the lab key file; needs packet_keys_file (on in the lab launcher) '
                               '[-]', None),
    'packet_keys_file': ('', 'Key file of the lab (YAML, owner-only mode; scripts/make_keys.py). '
                         'Set: sign own packets and relays, check every tagged packet; empty: '
                         'send unsigned [-]', None),
}


def make_authenticator(params: dict[str, Any], uav_id: int) -> PacketAuthenticator | None:
    """
    Return the packet authenticator the parameters ask for (None: no key file, not required).

    Raises
    ------
    AuthError
        When authentication is required without a key file, or the key file is missing,
        malformed, readable by others or lacks this UAV's key (one line naming the file).

    """
    keys_file = str(params['packet_keys_file'])
    require = bool(params['require_authentication'])
    if not keys_file:
        if require:
            raise AuthError('require_authentication is true but packet_keys_file is empty: give '
                            'the lab key file (make one with scripts/make_keys.py; '
                            'docs/security.md)')
        return None
    ring = load_keys(keys_file)
    try:
        return PacketAuthenticator(ring, uav_id, require=require)
    except ValueError as exc:
        raise AuthError(str(exc)) from None


class TacticDecisionNode(Node):
    """
    One UAV's tactic decision node (``/uav<i>/tactic_decision``).

    Parameters
    ----------
    node_name
        The node name (``tactic_decision``).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``namespace``, ``parameter_overrides``).

    Raises
    ------
    ValueError
        When the scenario or the rule base is invalid (ScenarioError, RuleBaseError) or the
        uav_id is not in the scenario: the node refuses to start.

    """

    def __init__(self, node_name: str = 'tactic_decision', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._boot_id = time.time_ns()
        params = {name: self._declare(name, *spec) for name, spec in PARAMETERS.items()}
        if not params['scenario_file']:
            raise ScenarioError('parameter scenario_file is empty: give the scenario YAML')
        scenario = load_scenario(params['scenario_file'])
        cfg = resolve_settings(params, scenario)
        self._cfg = cfg
        self._fuzzy: FuzzyController = load_controller(cfg.rulebase_path)
        self._uav_id = cfg.uav_id
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._lockstep = cfg.lockstep and use_sim_time
        self._decision_period_ns = s_to_ns(cfg.decision_dt_s)
        self._auth = make_authenticator(params, cfg.uav_id)

        self._filter = PacketFilter(PacketConfig(
            self_id=cfg.uav_id, uav_ids=cfg.uav_ids,
            target_ids=tuple(t.target_id for t in cfg.targets),
            communication_radius_m=cfg.communication_radius_m, hop_limit=cfg.hop_limit,
            target_timeout_s=cfg.target_timeout_s,
            future_tolerance_s=cfg.stamp_future_tolerance_s),
            verifier=self._auth.verify if self._auth is not None else None,
            relay_signer=self._auth.relay_tag if self._auth is not None else None)
        self._sender = PacketSender(cfg.uav_id, self._boot_id, cfg.packet_period_s)
        self._estimates = TargetEstimates(cfg.target_timeout_s, own_id=cfg.uav_id)
        self._faults: ReceiveFaultInjector[Packet] = ReceiveFaultInjector(cfg.fault)
        self._velocity = {t.target_id: VelocityEstimator(window_s=cfg.velocity_window_s,
                                                         min_span_s=min(0.1,
                                                                        cfg.velocity_window_s))
                          for t in cfg.targets}
        self._decision_cfg = DecisionConfig(max_encirclers=1,
                                            switch_distance_m=cfg.switch_distance_m,
                                            target_timeout_s=cfg.target_timeout_s)
        self._core: DecisionCore | None = None  # built at the first decision (re-latch)
        self._latched_target_id = 0

        # Cached inputs.
        self._own_stamp_ns: int | None = None
        self._own_position: tuple[float, float, float] | None = None
        self._targets: dict[int, _TargetSample] = {}
        self._peers: dict[int, deque[PeerRecord]] = {
            i: deque(maxlen=4) for i in cfg.uav_ids if i != cfg.uav_id}
        self._controller_state: ControllerState | None = None
        self._previous_own: TacticDecision | None = None
        self._last_decision: PeerRecord | None = None
        self._mission_start_ns = 0
        self._mission_started = False
        self._pending_tick_ns: int | None = None
        self._pending_since = 0.0
        self._answered_tick_ns: int | None = None
        self._published = 0
        self._start_steady = time.monotonic()

        self._counters = DiagnosticCounters(self, hardware_id=f'uav{cfg.uav_id}')
        self._tactic_pub = self._advertise(TacticDecision, 'tactic', TACTIC_QOS)
        self._packet_pub = self._advertise(TargetPacket, PACKETS_TOPIC, TARGET_PACKETS_QOS)
        # Odometry arrives as CDR bytes: the node reads stamp, frame and position only (rclpy's
        # full deserialisation of an Odometry costs ~0.3 ms; conversions.odom_sample).
        self._odom_sub = self._subscribe(Odometry, 'odom', self._on_odom, ODOM_QOS, raw=True)
        self._state_sub = self._subscribe(
            ControllerState, 'controller_state', self._on_controller_state, CONTROLLER_STATE_QOS)
        self._own_tactic_sub = self._subscribe(
            TacticDecision, 'tactic', self._on_own_tactic, TACTIC_QOS)
        self._packet_sub = self._subscribe(
            TargetPacket, PACKETS_TOPIC, self._on_packet, TARGET_PACKETS_QOS)
        self._mission_sub = self._subscribe(
            Header, '/mission/start', self._on_mission_start, MISSION_START_QOS)
        self._target_subs = [
            self._subscribe(
                Odometry, f'/target{t.target_id}/odom',
                lambda data, tid=t.target_id: self._on_target_odom(tid, data), ODOM_QOS,
                raw=True)
            for t in cfg.targets]
        self._peer_subs = [
            self._subscribe(
                TacticDecision, f'/uav{i}/tactic',
                lambda msg, uid=i: self._on_peer_tactic(uid, msg), TACTIC_QOS)
            for i in self._peers]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self._decision_timer = None
        # While the first decision waits for the re-latch sources, retry it every 50 ms.
        self._relatch_timer = self.create_timer(0.05, self._on_relatch_timer, clock=steady)
        if not self._lockstep:
            self._decision_timer = self.create_timer(cfg.decision_dt_s, self._on_decision_timer)
        if cfg.lockstep and not use_sim_time:
            self.get_logger().info('lockstep needs use_sim_time; deciding on a ROS-time timer')
        self._counters.set_value('boot_id', self._boot_id)
        self._counters.set_value('authentication', self.authentication_mode)
        if self._auth is not None:
            missing = [i for i in cfg.uav_ids if self._auth.ring.key(i) is None]
            if missing:
                self.get_logger().warning(
                    f'{self._auth.ring.source} has no key for UAVs {missing}: their packets '
                    'will be rejected (unknown_key)')
        self.get_logger().info(
            f'tactic_decision uav{cfg.uav_id}: scenario {scenario.name!r}, rule base '
            f'{cfg.rulebase_path}, sensing {cfg.sensing_radius_m} m, communication '
            f'{cfg.communication_radius_m} m, switch {cfg.switch_distance_m} m, target timeout '
            f'{cfg.target_timeout_s} s, packet period {cfg.packet_period_s} s, hop limit '
            f'{cfg.hop_limit}, decision period {cfg.decision_dt_s} s, '
            f'{"lockstep" if self._lockstep else "timer"}; from parameters: '
            f'{[n for n, s in cfg.sources if s == "parameter"]}; boot_id {self._boot_id}; '
            f'packet authentication {self.authentication_mode}'
            + (f'; packet fault {cfg.fault}' if cfg.fault.enabled else ''))

    # Without the default QoS event handlers (incompatible QoS / type warnings: two waitables per
    # entity) rclpy's executor rebuilds a wait set of ~14 instead of ~40 entities per callback,
    # which was most of this node's CPU time. The QoS profiles are shared constants
    # (ros_common), so an incompatible peer is a programming error caught by the tests.

    def _subscribe(self, msg_type: Any, topic: str, callback: Any, qos: Any,
                   raw: bool = False) -> Any:
        return self.create_subscription(
            msg_type, topic, callback, qos, raw=raw,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))

    def _advertise(self, msg_type: Any, topic: str, qos: Any) -> Any:
        return self.create_publisher(
            msg_type, topic, qos,
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))

    def _declare(self, name: str, default: Any, description: str, value_range: Any) -> Any:
        """Declare a read-only parameter with its description and range; return its value."""
        descriptor = ParameterDescriptor(description=description, read_only=True)
        if isinstance(default, float) and value_range is not None:
            descriptor.floating_point_range = value_range
        elif value_range is not None:
            descriptor.integer_range = value_range
        return self.declare_parameter(name, default, descriptor).value

    # ---- properties for tests and tools ---------------------------------------------------

    @property
    def boot_id(self) -> int:
        """Return this process's boot id (system time at start [ns])."""
        return self._boot_id

    @property
    def authentication_mode(self) -> str:
        """Return ``required``, ``sign_and_check_tagged`` (key file, not required) or ``off``."""
        if self._auth is None:
            return 'off'
        return 'required' if self._auth.require else 'sign_and_check_tagged'

    @property
    def counters(self) -> DiagnosticCounters:
        """Return the diagnostic counters."""
        return self._counters

    @property
    def settings(self) -> DecisionNodeSettings:
        """Return the resolved settings."""
        return self._cfg

    # ---- time --------------------------------------------------------------------------------

    def _now_ns(self) -> int:
        """Return now [ns]: the ROS clock, or the newest own odometry stamp if that is later."""
        now = self.get_clock().now().nanoseconds
        if self._own_stamp_ns is not None and self._own_stamp_ns > now:
            return self._own_stamp_ns
        return now

    def _mission_s(self, t_ns: int) -> float:
        return (t_ns - self._mission_start_ns) * 1e-9

    def _is_decision_tick(self, stamp_ns: int) -> bool:
        r = stamp_ns % self._decision_period_ns
        return r <= _TICK_TOLERANCE_NS or self._decision_period_ns - r <= _TICK_TOLERANCE_NS

    # ---- subscriptions (validate, cache, trigger) -------------------------------------------

    def _on_odom(self, data: bytes) -> None:
        sample = odom_sample(data)
        if sample is None:
            self._reject('odom', 'malformed')
            return
        stamp_ns, frame, pos = sample
        if frame != 'world':
            self._reject('odom', 'wrong_frame')
            return
        if not all(math.isfinite(v) for v in pos):
            self._reject('odom', 'non_finite')
            return
        if not all(abs(v) <= _MAX_ABS_POSITION_M for v in pos):
            self._reject('odom', 'implausible')
            return
        clock_ns = self.get_clock().now().nanoseconds
        if clock_ns > 0 and stamp_ns > clock_ns + s_to_ns(self._cfg.stamp_future_tolerance_s):
            # Ahead of the clock (0: no /clock yet): accepted, it would make every later sample
            # look out of order and freeze the own position.
            self._reject('odom', 'stamp_future')
            return
        if self._own_stamp_ns is not None and stamp_ns < self._own_stamp_ns:
            # Older than the newest (a late re-publication): never answer a tick twice or go
            # back in time. A sim that restarts its clock needs restarted nodes (the launcher).
            self._counters.reject('odom', 'stamp_backwards')
            return
        self._counters.accept('odom')
        new = self._own_stamp_ns is None or stamp_ns != self._own_stamp_ns
        self._own_stamp_ns = stamp_ns
        self._own_position = pos
        if new:
            self._drain_packets(stamp_ns)
            self._sense(stamp_ns, pos)
            if self._lockstep and self._is_decision_tick(stamp_ns):
                self._pending_tick_ns = stamp_ns
                self._pending_since = time.monotonic()
        if self._lockstep and self._pending_tick_ns is not None \
                and self._pending_tick_ns != self._answered_tick_ns:
            # The tick is answered here, right after its odometry (GRAPH.md suggests a guard
            # condition: one more executor round trip for no gain, the work is small; rclpy's
            # experimental EventsExecutor, ~4x cheaper per callback, has no guard conditions but
            # lost reliable depth-1 samples in our tests, so main() keeps rclpy.spin).
            self._on_tick()

    def _on_target_odom(self, target_id: int, data: bytes) -> None:
        key = f'target{target_id}/odom'
        sample = odom_sample(data)
        if sample is None:
            self._reject(key, 'malformed')
            return
        stamp_ns, frame, pos = sample
        if frame != 'world':
            self._reject(key, 'wrong_frame')
            return
        if not all(math.isfinite(v) for v in pos):
            self._reject(key, 'non_finite')
            return
        if not all(abs(v) <= _MAX_ABS_POSITION_M for v in pos):
            # Finite but absurd (1e300 m): its velocity estimate would overflow to inf.
            self._reject(key, 'implausible')
            return
        old = self._targets.get(target_id)
        if old is not None and old.stamp_ns == stamp_ns:
            self._counters.duplicate(key)
            return  # a re-publication of the same tick
        self._counters.accept(key)
        self._targets[target_id] = _TargetSample(stamp_ns, pos)
        self._velocity[target_id].add(stamp_ns * 1e-9, pos)
        if self._lockstep and stamp_ns == self._own_stamp_ns and self._own_position is not None:
            spec = self._cfg.target(target_id)
            if spec is not None:
                self._sense_target(spec, stamp_ns, self._own_position)
            if self._pending_tick_ns is not None \
                    and self._pending_tick_ns != self._answered_tick_ns:
                self._on_tick()  # the tick may have been waiting for this sample

    @staticmethod
    def _tactic_problem(uav_id: int, msg: TacticDecision) -> str | None:
        """Return why a TacticDecision of UAV ``uav_id`` is unusable (a cause), or None."""
        if msg.uav_id != uav_id:
            return 'wrong_uav_id'
        if msg.header.frame_id != 'world':
            return 'wrong_frame'
        if not all(math.isfinite(v) for v in point_tuple(msg.position)) \
                or math.isinf(msg.distance_m):
            return 'non_finite'
        if msg.tactic not in (FORMATION, ENCIRCLEMENT):
            return 'bad_tactic'
        return None

    def _on_peer_tactic(self, uav_id: int, msg: TacticDecision) -> None:
        key = f'uav{uav_id}/tactic'
        cause = self._tactic_problem(uav_id, msg)
        if cause is not None:
            self._reject(key, cause)
            return
        pos = point_tuple(msg.position)
        self._counters.accept(key)
        self._peers[uav_id].append(PeerRecord(
            time_to_ns(msg.header.stamp), uav_id, bool(msg.wish), float(msg.distance_m),
            int(msg.tactic), int(msg.target_id) if msg.target_known else 0, pos))
        if self._lockstep and self._pending_tick_ns is not None \
                and self._pending_tick_ns != self._answered_tick_ns:
            self._on_tick()  # the tick may have been waiting for this decision

    def _on_controller_state(self, msg: ControllerState) -> None:
        if msg.uav_id != self._uav_id:
            self._reject('controller_state', 'wrong_uav_id')
            return
        self._counters.accept('controller_state')
        self._controller_state = msg

    def _on_own_tactic(self, msg: TacticDecision) -> None:
        if self._published:
            return  # read only before the first decision (this node's own decisions follow)
        cause = self._tactic_problem(self._uav_id, msg)
        if cause is not None:
            self._reject('tactic', cause)
            return
        self._counters.accept('tactic')
        self._previous_own = msg  # a previous incarnation's last decision

    def _on_mission_start(self, msg: Header) -> None:
        # As mpc_controller: frame 'world' or empty; the stamp is mission time 0 (any value).
        if msg.frame_id not in ('world', ''):
            self._reject('mission/start', 'wrong_frame')
            return
        self._counters.accept('mission/start')
        self._mission_start_ns = time_to_ns(msg.stamp)
        self._mission_started = True

    def _on_packet(self, msg: TargetPacket) -> None:
        try:
            packet = packet_from_msg(msg)
        except (TypeError, ValueError):
            self._reject(PACKETS_KEY, 'malformed')
            return
        now_ns = self._now_ns()
        if not self._faults.push(packet, self._mission_s(now_ns)):
            self._counters.count(f'fault_dropped/{PACKETS_KEY}')
        self._drain_packets(now_ns)

    # ---- packets ---------------------------------------------------------------------------

    def _drain_packets(self, now_ns: int) -> None:
        for packet in self._faults.pop_due(self._mission_s(now_ns)):
            self._handle_packet(packet, now_ns)

    def _handle_packet(self, packet: Packet, now_ns: int) -> None:
        if self._own_position is None:
            self._counters.count(f'ignored/{PACKETS_KEY}/no_own_odom')
            return
        result = self._filter.receive(packet, self._own_position, now_ns * 1e-9)
        if result.verdict == ACCEPTED:
            self._counters.accept(PACKETS_KEY)
            self._estimates.update(packet)
            if result.relay is not None:
                self._packet_pub.publish(packet_to_msg(result.relay))
                self._counters.count(f'relayed/{PACKETS_KEY}')
        elif result.verdict == REJECTED:
            self._reject(PACKETS_KEY, result.cause, f' (sender {packet.sender_id}, relay '
                         f'{packet.relay_id}, seq {packet.seq})')
        elif result.verdict == DUPLICATE:
            self._counters.duplicate(PACKETS_KEY)
        elif result.verdict == OUT_OF_RANGE:
            self._counters.out_of_range(PACKETS_KEY)
        else:
            self._counters.count(f'own_copy/{PACKETS_KEY}')

    def _sense(self, stamp_ns: int, own: tuple[float, float, float]) -> None:
        """Sense the targets within the sensing radius; send the packets that are due."""
        for spec in self._cfg.targets:
            self._sense_target(spec, stamp_ns, own)

    def _sense_target(self, spec: TargetSpec, stamp_ns: int,
                      own: tuple[float, float, float]) -> None:
        """
        Sense one target at this UAV's odometry stamp ``stamp_ns``.

        In lockstep only the target's sample of the same tick is used (the one that arrives
        later is sensed on arrival); free-running, the newest sample.
        """
        sample = self._targets.get(spec.target_id)
        if sample is None or (self._lockstep and sample.stamp_ns != stamp_ns):
            return
        sensed = (self._mission_s(sample.stamp_ns) >= spec.appear_s
                  and horizontal_distance_m(sample.position_m, own)
                  < self._cfg.sensing_radius_m)
        if self._sender.due(spec.target_id, sensed, sample.stamp_ns * 1e-9):
            packet = self._sender.make(
                spec.target_id, sample.stamp_ns, sample.position_m,
                self._velocity[spec.target_id].velocity(), own, spec.threat, spec.importance)
            self._filter.record_own(packet)
            self._estimates.update(packet)
            if self._auth is not None:
                try:
                    packet = self._auth.sign(packet)
                except ValueError as exc:  # a non-finite field: never send it unsigned
                    self._counters.count(f'sign_failed/{PACKETS_KEY}')
                    self.get_logger().warning(f'packet not sent: {exc}',
                                              throttle_duration_sec=1.0)
                    return
            self._packet_pub.publish(packet_to_msg(packet))
            self._counters.count(f'sent/{PACKETS_KEY}')

    # ---- decisions -------------------------------------------------------------------------

    def _on_tick(self) -> None:
        tick = self._pending_tick_ns
        if tick is None or tick == self._answered_tick_ns:
            return
        if not (self._peers_ready(tick) and self._targets_ready(tick)) \
                and time.monotonic() - self._pending_since < self._cfg.lockstep_wait_s:
            return  # retried on arrival of the input or the sim's re-publication
        if self._decide(tick):
            self._answered_tick_ns = tick

    def _targets_ready(self, tick_ns: int) -> bool:
        """
        Return whether every target that should have a t_k sample has it.

        That is every target seen since the previous decision tick, and every target of the
        scenario that has appeared by t_k: the sim publishes a target only once it has
        appeared, so without the second rule a node whose own odometry of the appearance tick
        arrived before the target's would decide without it while its peers decide with it,
        and the capacity rule would rank on different data (paper_lab: UAV2 won the race
        against the nearer UAV1). A target in a mocap dropout sends nothing: the tick then
        waits ``lockstep_wait_s`` and is answered without it.
        """
        period = self._decision_period_ns
        for sample in self._targets.values():
            if tick_ns - period - _TICK_TOLERANCE_NS <= sample.stamp_ns \
                    < tick_ns - _TICK_TOLERANCE_NS:
                return False
        mission_s = self._mission_s(tick_ns)
        for spec in self._cfg.targets:
            sample = self._targets.get(spec.target_id)
            if mission_s >= spec.appear_s and (sample is None or sample.stamp_ns < tick_ns
                                               - _TICK_TOLERANCE_NS):
                return False
        return True

    def _peers_ready(self, tick_ns: int) -> bool:
        """
        Return whether every recently active peer's decision of the previous tick is in.

        The sim publishes t_k only after every decision node answered t_(k-1), so a peer whose
        newest decision is that of t_(k-2) has its t_(k-1) decision in flight: the capacity rule
        waits for it, so that every node ranks on the same tick's data (lockstep determinism).
        """
        period = self._decision_period_ns
        previous = tick_ns - period
        for records in self._peers.values():
            newest = max((r.stamp_ns for r in records), default=None)
            if newest is not None and previous - period - _TICK_TOLERANCE_NS <= newest \
                    < previous - _TICK_TOLERANCE_NS:
                return False
        return True

    def _on_relatch_timer(self) -> None:
        if self._core is not None:
            self._relatch_timer.cancel()
            return
        if self._lockstep and self._pending_tick_ns is not None:
            self._on_tick()

    def _on_decision_timer(self) -> None:
        if self._own_position is None:
            return
        self._drain_packets(self._now_ns())
        self._decide(self.get_clock().now().nanoseconds)

    def _relatch(self, now_ns: int) -> bool:
        """Build the decision core, re-latching from the controller's state; False: wait."""
        waited = time.monotonic() - self._start_steady
        state = self._controller_state
        others_on_own_topic = self.count_publishers(self._tactic_pub.topic_name) > 1
        ready = state is not None and (self._previous_own is not None
                                       or not others_on_own_topic)
        # A respawn (the mission has run for more than two decision periods, so every live peer
        # has decided and its last TacticDecision is latched): wait for every peer of the
        # scenario, whether its publisher is discovered yet or not. Simplest sound rule: peer
        # discovery has no end event, and the capacity rule must not see a free target only
        # because a latched encircler was not discovered yet. A fresh start decides at once
        # (its peers have not decided yet either). In lockstep sim time is mission time (the
        # sim's /mission/start is stamped 0), so the rule does not wait for /mission/start,
        # whose publisher may not be discovered yet either (the soak: a respawned node decided
        # before it); free-running (ROS time) it needs /mission/start: a controller past
        # MODE_HOVER has had it, so the node waits for it too (bounded like the rest).
        if not self._lockstep and not self._mission_started and state is not None \
                and state.mode != ControllerState.MODE_HOVER:
            ready = False
        respawn = (self._lockstep or self._mission_started) \
            and now_ns - self._mission_start_ns > 2 * self._decision_period_ns
        unheard = [uid for uid, records in self._peers.items() if not records] \
            if respawn else []
        if (not ready or unheard) and waited < self._cfg.relatch_wait_s:
            return False
        if unheard:
            self.get_logger().warning(
                f'first decision at {now_ns * 1e-9:.3f} s without a TacticDecision of UAVs '
                f'{unheard} after {waited:.1f} s (relatch_wait_s): they count as absent')
        elif respawn:
            self.get_logger().info(
                f'first decision at {now_ns * 1e-9:.3f} s after {waited:.2f} s; peers heard: '
                + ', '.join(f'uav{uid} {"ENCIRCLEMENT" if records[-1].tactic else "FORMATION"}'
                            f' @ {records[-1].stamp_ns * 1e-9:.3f} s'
                            for uid, records in self._peers.items()))
        prev = self._previous_own
        encircling_modes = (ControllerState.MODE_BLENDING, ControllerState.MODE_ENCIRCLEMENT)
        latched = ((state is not None and state.mode in encircling_modes)
                   or (prev is not None and prev.tactic == ENCIRCLEMENT))
        target_id = 0
        if latched:
            if prev is not None and prev.tactic == ENCIRCLEMENT:
                since_ns = time_to_ns(prev.tactic_since)
                target_id = int(prev.target_id)
                source = 'previous decision'
            elif state is not None:
                blend = state.blend if state.mode == ControllerState.MODE_BLENDING else 1.0
                blend = min(max(blend if math.isfinite(blend) else 1.0, 0.0), 1.0)
                since_ns = max(0, time_to_ns(state.header.stamp)
                               - s_to_ns(blend * self._cfg.blend_time_s))
                source = f'controller state (mode {state.mode}, blend {blend:.3f})'
            else:  # unreachable: latched needs a state or a previous decision
                since_ns, source = now_ns, 'start'
            self.get_logger().info(
                f're-latched ENCIRCLEMENT from the {source}: tactic_since '
                f'{since_ns * 1e-9:.3f} s, target {target_id or "(first known)"}')
        elif prev is not None:
            since_ns = time_to_ns(prev.tactic_since)
        else:
            since_ns = now_ns
        if prev is not None and prev.target_known and math.isfinite(prev.target_position.x):
            self._estimates.seed(TargetEstimate(
                int(prev.target_id), time_to_ns(prev.target_stamp) * 1e-9,
                point_tuple(prev.target_position), vector_tuple(prev.target_velocity),
                float(prev.threat), float(prev.importance), 0, time_to_ns(prev.target_stamp)))
        self._latched_target_id = target_id
        self._core = DecisionCore(
            self._uav_id, self._decision_cfg, tactic=ENCIRCLEMENT if latched else FORMATION,
            tactic_since_s=since_ns * 1e-9, latched_target_id=target_id, now_s=now_ns * 1e-9)
        return True

    def _peer_inputs(self, tick_ns: int, own: tuple[float, float, float]) -> list[PeerRecord]:
        """Return the newest usable record of each peer within the communication radius."""
        out = []
        timeout_ns = s_to_ns(self._cfg.target_timeout_s)
        previous = tick_ns - self._decision_period_ns - _TICK_TOLERANCE_NS
        for records in self._peers.values():
            chosen = None
            for rec in reversed(records):
                if not self._lockstep or rec.stamp_ns < tick_ns:
                    chosen = rec
                    break
            if self._lockstep and records and records[-1].stamp_ns >= tick_ns and (
                    chosen is None or chosen.stamp_ns < previous):
                # Its previous-tick decision was superseded in the depth-1 queue by its decision
                # of this tick, which is final: using it keeps the capacity (a peer that
                # switched at t_k counts as latched), at the price of mixing ticks.
                chosen = records[-1]
            if chosen is not None and tick_ns - chosen.stamp_ns <= timeout_ns and \
                    horizontal_distance_m(chosen.position_m, own) \
                    <= self._cfg.communication_radius_m:
                out.append(chosen)
        return out

    def _decide(self, tick_ns: int) -> bool:
        """Decide and publish the TacticDecision of tick ``tick_ns``; False: not yet."""
        own = self._own_position
        if own is None:
            return False
        if self._core is None and not self._relatch(tick_ns):
            return False
        core = self._core
        if core is None:
            return False
        now_s = tick_ns * 1e-9
        # Lockstep determinism (GRAPH.md): other UAVs' packets count only when sensed before
        # t_k, this UAV's own sensing also at t_k. An encircler decides on its latched target
        # only.
        est = self._estimates.select(
            own, now_s, self._latched_target_id,
            only_preferred=core.tactic == ENCIRCLEMENT and self._latched_target_id != 0,
            max_stamp_ns=tick_ns, others_before_ns=tick_ns if self._lockstep else None)
        spec = self._cfg.target(est.target_id) if est is not None else None
        capacity = spec.max_encirclers if spec is not None else 0
        if core.tactic == FORMATION and est is not None \
                and capacity != core.config.max_encirclers:
            core = self._core = DecisionCore(
                self._uav_id, dataclasses.replace(self._decision_cfg, max_encirclers=capacity),
                tactic=FORMATION, tactic_since_s=core.tactic_since_s)
        peers = self._peer_inputs(tick_ns, own)
        if est is not None:
            distance = horizontal_distance_m(est.position_m, own)
            output = self._fuzzy.output(est.threat, est.importance, distance)
            self_wish = wish(output)
            # Peers deciding on the same target; an encircling peer that knows no target (e.g.
            # re-latched after a restart, before its first packet) still holds its place.
            same = [p for p in peers if p.target_id == est.target_id
                    or (p.tactic == ENCIRCLEMENT and p.target_id == 0)]
            # Rank like with like: the peers' decisions are those of the previous tick, so this
            # UAV ranks itself with its own previous (published) wish and distance too. Every
            # node then ranks on the same data and at most `capacity` UAVs switch at one tick.
            # The gate below uses the current distance. No previous decision on this target yet:
            # no claim this tick.
            last = self._last_decision
            if last is not None and last.target_id == est.target_id and (
                    not self._lockstep
                    or abs(tick_ns - self._decision_period_ns - last.stamp_ns)
                    <= _TICK_TOLERANCE_NS):
                rank_wish, rank_distance = last.wish, last.distance_m
            else:
                rank_wish, rank_distance = False, math.nan
            # A peer known only by its (final) decision of this tick is compared with this
            # UAV's current distance: its distance is shifted by (d_now - d_previous) so that
            # capacity_rule, which takes one own distance, compares d_peer(t_k) with d(t_k).
            others = [PeerTactic(
                p.uav_id, p.wish,
                p.distance_m + rank_distance - distance
                if self._lockstep and p.stamp_ns >= tick_ns else p.distance_m,
                p.tactic) for p in same]
            wins = core.tactic == ENCIRCLEMENT or capacity_rule(
                self._uav_id, rank_wish, rank_distance, FORMATION, others, capacity)
            # The capacity verdict is already in `wins`; the core adds the gate and the latch.
            decision = core.step(now_s, est.target_id, est.stamp_s, distance,
                                 self_wish and wins, [])
        else:
            distance = output = math.nan
            self_wish = False
            others = []
            decision = core.step(now_s, 0, None, math.nan, False, [])
        if decision.changed:
            self.get_logger().info(
                f'tactic {"ENCIRCLEMENT" if decision.tactic == ENCIRCLEMENT else "FORMATION"} '
                f'at {now_s:.3f} s (target {est.target_id if est else 0}, d {distance:.2f} m)')
        self._latched_target_id = decision.latched_target_id
        encircling = sum(1 for p in others if p.tactic == ENCIRCLEMENT) + (
            1 if decision.tactic == ENCIRCLEMENT else 0)
        if est is None:
            msg = tactic_decision_msg(
                stamp_ns=tick_ns, uav_id=self._uav_id, tactic=decision.tactic,
                tactic_since_ns=s_to_ns(decision.tactic_since_s), wish=False, position_m=own,
                encircling_count=encircling)
        else:
            msg = tactic_decision_msg(
                stamp_ns=tick_ns, uav_id=self._uav_id, tactic=decision.tactic,
                tactic_since_ns=s_to_ns(decision.tactic_since_s), wish=self_wish,
                position_m=own, fuzzy_output=output, target_id=est.target_id,
                threat=est.threat, importance=est.importance, distance_m=distance,
                target_position_m=est.position_m, target_velocity_mps=est.velocity_mps,
                target_stamp_ns=est.stamp_ns, encircling_count=encircling, capacity=capacity)
        self._tactic_pub.publish(msg)
        self._published += 1
        self._last_decision = PeerRecord(tick_ns, self._uav_id, self_wish, distance,
                                         decision.tactic, est.target_id if est else 0, own)
        self._counters.set_value('tactic', 'ENCIRCLEMENT' if decision.tactic else 'FORMATION')
        return True

    # ---- diagnostics -----------------------------------------------------------------------

    def _reject(self, topic: str, cause: str, detail: str = '') -> None:
        self._counters.reject(topic, cause)
        self.get_logger().warning(f'rejected a message on {topic}: {cause}{detail}',
                                  throttle_duration_sec=1.0)

    def _publish_diagnostics(self) -> None:
        self._counters.set_value('fault_delayed_queue', len(self._faults))
        if self._auth is not None and not self._auth.require:
            self._counters.set_value(f'unsigned_accepted/{PACKETS_KEY}',
                                     self._auth.unsigned_accepted)
        level = DiagnosticStatus.OK if self._counters.rejected_total() == 0 \
            else DiagnosticStatus.WARN
        self._counters.publish(level=level)


# Exit status on a configuration error, as qball_driver, the sim and argparse use it.
EXIT_CONFIG = 2


def main(args: list[str] | None = None) -> int:
    """Run the tactic_decision node; return 2 (EXIT_CONFIG) when its configuration is invalid."""
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:  # rcl refused the arguments (e.g. a broken --params-file)
        print(f'tactic_decision: invalid arguments: {exc}', file=sys.stderr)
        return EXIT_CONFIG
    node = None
    status = 0
    try:
        node = TacticDecisionNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:  # ScenarioError, RuleBaseError, AuthError,
        print(f'tactic_decision: {exc}', file=sys.stderr)  # a bad uav_id or parameter: refuse
        status = EXIT_CONFIG
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
