"""
Bad input, everywhere (issue 7 item 2): generated malformed messages on every subscribed topic.

Each test class builds one long-lived in-process graph with a private Context: the real node
under test (``mpc_controller``, ``tactic_decision``, ``sim`` or ``qball_driver``) and a harness
that plays the rest of the graph with valid data. Hypothesis (derandomized) generates batches of
bad messages per topic (each input one of the topic's bad kinds); each message is published on
the node's real topic and the test spins until the node has counted it, then checks the cause.
After every batch the node's outputs of that batch are checked (setpoints finite and inside the
scenario's setpoint box, TacticDecision and ControllerState fields finite where CONTRACT allows no
NaN, odometry finite); any exception out of a callback would surface from the executor and fail
the test. A last test per class reads the counters the node published on /diagnostics and finds
every cause the class provoked.

/clock is not fuzzed (rclpy's time source consumes it); a backwards jump of sim time is covered by
test_mpc_node.py (test_sim_time_jump_backwards_gives_bad_input_failsafe).
Inputs per topic kind: 1,000 (CI), 10,000 with ./scripts/test --full (bad_input_support).
"""

from collections.abc import Callable, Iterator
import dataclasses
import json
import math
import os
from pathlib import Path
import threading
import time
from typing import Any

from bad_input_support import (BATCH, batch_settings, future_stamp_ns, Graph, HUGE, in_box,
                               inputs_per_kind, INT32_MAX, junk_cdr, nan_or_finite, NON_FINITE,
                               non_finite_vector, now_ns, NS, old_stamp_ns, split_ns,
                               wrong_string)
from geometry_msgs.msg import PointStamped
from hypothesis import given, strategies as st
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from qball_driver.driver_node import QballDriverNode
from qball_driver.sim_node import SimNode
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Empty, Header
from std_srvs.srv import Trigger
from uav_tactics_control.mpc_node import MpcControllerNode
from uav_tactics_control.ros_common import (CONTROLLER_STATE_QOS, EMERGENCY_STOP_QOS,
                                            MISSION_START_QOS, ODOM_QOS, SETPOINT_QOS,
                                            TACTIC_QOS, TARGET_PACKETS_QOS)
from uav_tactics_control.scenario import load_scenario
from uav_tactics_decision.decision_node import TacticDecisionNode
from uav_tactics_decision.fuzzy import RULE_LABELS
from uav_tactics_decision.rulebase import RuleBase, save_rulebase
from uav_tactics_msgs.msg import ControllerState, TacticDecision, TargetPacket

# 10,000 inputs per topic (--full) take longer than pytest.ini's 600 s per test on a loaded host.
pytestmark = [pytest.mark.ros, pytest.mark.timeout(3600 if inputs_per_kind() > 1000 else 600)]

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'scenarios' / 'paper_sim.yaml'
_SCENARIO = load_scenario(PAPER)
_B = _SCENARIO.setpoint_box
BOX = (tuple(_B.x_m), tuple(_B.y_m), tuple(_B.z_m))
UAV = 2  # the UAV whose nodes are under test; UAV1 and UAV3 are played by the harness
# A deep reliable reader: keeps every output sample of a batch (compatible with the writers).
OUTPUT_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
SETTINGS = batch_settings()
LAST_OWN_STAMP_NS = [0]  # the stamp of the newest valid own odometry the harness published


# ------------------------------------------------------------------------------ messages
def odometry(stamp_ns: int, child: str, position: tuple[float, float, float],
             frame: str = 'world', orientation: tuple[float, float, float, float] = (
                 0.0, 0.0, 0.0, 1.0),
             linear: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Odometry:
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(stamp_ns)
    msg.header.frame_id = frame
    msg.child_frame_id = child
    p = msg.pose.pose.position
    p.x, p.y, p.z = position
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = orientation
    v = msg.twist.twist.linear
    v.x, v.y, v.z = linear
    return msg


def tactic(stamp_ns: int, uav_id: int, position: tuple[float, float], value: int = 0,
           frame: str = 'world', target: bool = False) -> TacticDecision:
    msg = TacticDecision()
    msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(stamp_ns)
    msg.header.frame_id = frame
    msg.uav_id = uav_id
    msg.tactic = value
    msg.tactic_since.sec = split_ns(stamp_ns)[0] - 10
    msg.position.x, msg.position.y, msg.position.z = position[0], position[1], 1.0
    nan = math.nan
    msg.fuzzy_output = msg.threat = msg.importance = msg.distance_m = nan
    msg.target_position.x = msg.target_position.y = msg.target_position.z = nan
    msg.target_velocity.x = msg.target_velocity.y = msg.target_velocity.z = nan
    if target:
        msg.target_known = True
        msg.target_id = 1
        msg.fuzzy_output, msg.threat, msg.importance, msg.distance_m = 0.4, 0.2, 0.9, 20.0
        msg.target_position.x, msg.target_position.y, msg.target_position.z = 20.0, 2.0, 0.0
        msg.target_velocity.x = msg.target_velocity.y = msg.target_velocity.z = 0.0
        msg.target_stamp = msg.header.stamp
    return msg


# A "mutation" turns a valid message (built at publish time, with fresh stamps) into a bad one.
Mutation = Callable[[object], object]


def set_stamp(field: str, stamp: int | Callable[[], int]) -> Mutation:
    """Set a stamp field; a callable stamp is evaluated when the message is built."""
    def apply(msg: object) -> object:
        target = msg
        for part in field.split('.'):
            target = getattr(target, part)
        target.sec, target.nanosec = split_ns(stamp() if callable(stamp) else stamp)
        return msg
    return apply


def set_fields(**values: object) -> Mutation:
    """Set dotted fields (``pose__pose__position__x=...``) of the message."""
    def apply(msg: object) -> object:
        for dotted, value in values.items():
            *path, last = dotted.split('__')
            target = msg
            for part in path:
                target = getattr(target, part)
            setattr(target, last, value)
        return msg
    return apply


def set_xyz(field: str, xyz: list[float]) -> Mutation:
    def apply(msg: object) -> object:
        target = msg
        for part in field.split('.'):
            target = getattr(target, part)
        for name, value in zip(('x', 'y', 'z', 'w'), xyz):
            setattr(target, name, value)
        return msg
    return apply


def chain(*mutations: Mutation) -> Mutation:
    def apply(msg: object) -> object:
        for m in mutations:
            msg = m(msg)
        return msg
    return apply


def raw(data: bytes) -> Mutation:
    return lambda msg: data


@dataclasses.dataclass(frozen=True)
class Kind:
    """A kind of bad input on one topic and what the node must do with it."""

    name: str
    mutations: st.SearchStrategy[Mutation]
    causes: tuple[str, ...] | None  # rejection causes accepted as correct; None: tolerated
    may_accept: bool = False  # True: the bytes may still parse as a message the node accepts


# ---- odometry kinds (own, peer, target odometry), for a given expected child frame.
_QUAT_OFF = st.lists(st.floats(-3.0, 3.0), min_size=4, max_size=4).filter(
    lambda q: abs(sum(v * v for v in q) - 1.0) > 0.1)
_VALID_ODOM_BYTES = serialize_message(odometry(0, 'uav2/base_link', (0.0, 0.0, 1.0)))


def odom_kinds(child: str, causes: dict[str, tuple[str, ...] | None],
               future_s: float = 0.5) -> list[Kind]:
    """Return the odometry kinds; ``causes`` maps a kind to the node's causes (None: tolerated)."""
    return [
        Kind('non_finite_position', non_finite_vector(3).map(
            lambda v: set_xyz('pose.pose.position', v)), causes['non_finite_position']),
        Kind('non_finite_orientation_or_twist', st.one_of(
            non_finite_vector(4).map(lambda v: set_xyz('pose.pose.orientation', v)),
            non_finite_vector(3).map(lambda v: set_xyz('twist.twist.linear', v))),
            causes['non_finite_orientation_or_twist']),
        Kind('frame_id', wrong_string('world').map(
            lambda s: set_fields(header__frame_id=s)), causes['frame_id']),
        Kind('child_frame_id', wrong_string(child).map(
            lambda s: set_fields(child_frame_id=s)), causes['child_frame_id']),
        Kind('bad_quaternion', _QUAT_OFF.map(lambda q: set_xyz('pose.pose.orientation', q)),
             causes['bad_quaternion']),
        Kind('stamp_future', future_stamp_ns(future_s).map(
            lambda t: set_stamp('header.stamp', t)), causes['stamp_future']),
        Kind('stamp_old', old_stamp_ns(3.0).map(lambda t: set_stamp('header.stamp', t)),
             causes['stamp_old']),
        Kind('huge_values', st.lists(HUGE, min_size=3, max_size=3).map(
            lambda v: set_xyz('pose.pose.position', v)), None),
        Kind('malformed_cdr', junk_cdr(_VALID_ODOM_BYTES).map(raw), causes['malformed_cdr'],
             may_accept=causes.get('malformed_cdr_may_accept') is not None),
    ]


# ------------------------------------------------------------------------------ validators
def check_setpoint(msg: PointStamped) -> str:
    p = msg.point
    if msg.header.frame_id != 'world':
        return f'setpoint frame {msg.header.frame_id!r}'
    if not in_box((p.x, p.y, p.z), BOX):
        return f'setpoint {(p.x, p.y, p.z)} outside the box {BOX} or not finite'
    return ''


def check_controller_state(msg: ControllerState) -> str:
    if msg.uav_id != UAV or msg.header.frame_id != 'world':
        return f'controller_state uav_id {msg.uav_id} frame {msg.header.frame_id!r}'
    if msg.mode > ControllerState.MODE_FAILSAFE or msg.reason > ControllerState.REASON_BAD_INPUT:
        return f'controller_state mode {msg.mode} reason {msg.reason}'
    if not (math.isnan(msg.blend) or 0.0 <= msg.blend <= 1.0):
        return f'controller_state blend {msg.blend}'
    for name in ('solve_time_us', 'cost', 'state_age_s'):
        value = getattr(msg, name)
        if not (math.isnan(value) or (math.isfinite(value) and value >= 0.0)):
            return f'controller_state {name} {value}'
    for name in ('radius_m', 'angular_speed_radps', 'lead_gap_rad', 'lag_gap_rad',
                 'separation_error_m'):
        if not nan_or_finite(getattr(msg, name)):
            return f'controller_state {name} {getattr(msg, name)}'
    return ''


def check_tactic(msg: TacticDecision) -> str:
    p = msg.position
    if msg.uav_id != UAV or msg.header.frame_id != 'world' or msg.tactic not in (0, 1):
        return f'tactic uav_id {msg.uav_id} frame {msg.header.frame_id!r} tactic {msg.tactic}'
    if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
        return f'tactic position {(p.x, p.y, p.z)}'
    if msg.target_known != (msg.target_id != 0):
        return f'tactic target_known {msg.target_known} target_id {msg.target_id}'
    values = {'fuzzy_output': msg.fuzzy_output, 'threat': msg.threat,
              'importance': msg.importance, 'distance_m': msg.distance_m}
    t, v = msg.target_position, msg.target_velocity
    vectors = (t.x, t.y, t.z, v.x, v.y, v.z)
    if msg.target_known:
        for name, value in values.items():
            hi = math.inf if name == 'distance_m' else 1.0
            if not (math.isfinite(value) and 0.0 <= value <= hi):
                return f'tactic {name} {value} with a known target'
        if not all(math.isfinite(x) for x in vectors):
            return f'tactic target position/velocity {vectors}'
    elif not all(nan_or_finite(x) for x in (*values.values(), *vectors)):
        return f'tactic fields {values} {vectors}'
    return ''


def check_packet(msg: TargetPacket) -> str:
    values = (msg.position.x, msg.position.y, msg.position.z, msg.velocity.x, msg.velocity.y,
              msg.velocity.z, msg.relay_position.x, msg.relay_position.y, msg.relay_position.z)
    if msg.header.frame_id != 'world' or not all(math.isfinite(v) for v in values):
        return f'packet frame {msg.header.frame_id!r} values {values}'
    if not (0.0 <= msg.threat <= 1.0 and 0.0 <= msg.importance <= 1.0):
        return f'packet threat {msg.threat} importance {msg.importance}'
    if msg.target_id != 1 or not (1 <= msg.sender_id <= 3 and 1 <= msg.relay_id <= 3):
        return f'packet ids target {msg.target_id} sender {msg.sender_id} relay {msg.relay_id}'
    return ''


def check_odometry(msg: Odometry) -> str:
    p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
    values = (p.x, p.y, p.z, q.x, q.y, q.z, q.w, v.x, v.y, v.z)
    if msg.header.frame_id != 'world' or not all(math.isfinite(x) for x in values):
        return f'odometry frame {msg.header.frame_id!r} values {values}'
    return ''


class Outputs:
    """Collect the problems found in a node's outputs (validated as they arrive)."""

    def __init__(self) -> None:
        self.count: dict[str, int] = {}
        self.problems: list[str] = []

    def checker(self, name: str, check: Callable[[object], str]) -> Callable[[object], None]:
        def on_message(msg: object) -> None:
            self.count[name] = self.count.get(name, 0) + 1
            problem = check(msg)
            if problem and len(self.problems) < 20:
                self.problems.append(problem)
        return on_message

    def spy(self, publisher: object, name: str, check: Callable[[object], str],
            msg_type: type | None = None) -> None:
        """Validate every message ``publisher`` sends (in-process, before it goes out)."""
        original = publisher.publish
        on_message = self.checker(name, check)

        def publish(msg: object) -> None:
            on_message(deserialize_message(msg, msg_type) if isinstance(msg, bytes) else msg)
            original(msg)
        publisher.publish = publish

    def assert_valid(self) -> None:
        assert not self.problems, f'invalid outputs: {self.problems}'


# ------------------------------------------------------------------------------ injector
class Injector:
    """Publish bad messages one by one and wait until the node under test has counted each."""

    def __init__(self, graph: Graph, counters: object, keepalive: Callable[[], None]) -> None:
        self.graph = graph
        self.counters = counters
        self.keepalive = keepalive
        self.expected: dict[str, int] = {}  # rejected/<key>/<cause> -> messages counted here
        self.undelivered: dict[str, int] = {}
        self.delivered: dict[str, int] = {}
        self.accepted_tolerated: dict[str, list[str]] = {}  # tolerated kinds the node accepted

    def _total(self, key: str) -> int:
        return sum(v for k, v in self.counters.items() if k == f'accepted/{key}'
                   or k == f'duplicate/{key}' or k == f'out_of_range/{key}'
                   or k.startswith(f'rejected/{key}/'))

    def _by_cause(self, key: str) -> dict[str, int]:
        return {k: v for k, v in self.counters.items() if k.startswith(f'rejected/{key}/')}

    def inject(self, key: str, publish: Callable[[object], None],
               make_valid: Callable[[], object], inputs: list[tuple[Kind, Mutation]],
               retries: int = 3) -> None:
        for kind, mutation in inputs:
            self.keepalive()
            before_total = self._total(key)
            before = self._by_cause(key)
            snapshot = dict(self.counters.items())
            accepted = self.counters.get(f'accepted/{key}')
            msg = mutation(make_valid())
            delivered = False
            # Best effort may lose a sample: publish it again. Reliable: once, wait longer (a
            # second copy would be counted during the next input).
            reliable = (publish.__self__.qos_profile.reliability
                        == ReliabilityPolicy.RELIABLE)
            for _ in range(1 if reliable else retries):
                publish(msg)
                if self.graph.spin_until(lambda: self._total(key) > before_total,
                                         3.0 if reliable else 0.5, 0.005):
                    delivered = True
                    break
            tag = f'{key}:{kind.name}'
            if not delivered:
                self.undelivered[tag] = self.undelivered.get(tag, 0) + 1
                continue
            self.delivered[tag] = self.delivered.get(tag, 0) + 1
            after = self._by_cause(key)
            grown = [k for k, v in after.items() if v > before.get(k, 0)]
            if kind.causes is None or (kind.may_accept and not grown):
                if self.counters.get(f'accepted/{key}') > accepted:
                    self.accepted_tolerated.setdefault(tag, []).append(repr(msg)[:400])
                continue
            assert self.counters.get(f'accepted/{key}') == accepted, (
                f'{tag}: a bad message was accepted: {msg!r:.300}')
            causes = [k.rsplit('/', 1)[1] for k in grown]
            changed = {k: v - snapshot.get(k, 0) for k, v in self.counters.items()
                       if v != snapshot.get(k, 0)}
            assert causes and all(c in kind.causes for c in causes), (
                f'{tag}: counted as {causes}, expected one of {kind.causes} (counter changes '
                f'{changed}): {msg!r:.300}')
            for k in grown:
                self.expected[k] = self.expected.get(k, 0) + after[k] - before.get(k, 0)

    def report(self, key: str, **extra: object) -> None:
        """Append this topic's counts to UAV_TACTICS_BAD_INPUT_REPORT (JSON lines), if set."""
        path = os.environ.get('UAV_TACTICS_BAD_INPUT_REPORT')
        if not path:
            return
        mine = f'{key}:'
        row = {'key': key, 'time': time.time(),
               'delivered': {k: v for k, v in self.delivered.items() if k.startswith(mine)},
               'undelivered': {k: v for k, v in self.undelivered.items() if k.startswith(mine)},
               'tolerated_accepted': {k: len(v) for k, v in self.accepted_tolerated.items()
                                      if k.startswith(mine)},
               'rejected_by_cause': {k: v for k, v in self.expected.items()
                                     if k.startswith(f'rejected/{key}/')}}
        row.update(extra)
        with open(path, 'a', encoding='utf-8') as out:
            out.write(json.dumps(row) + '\n')

    def assert_delivered(self, kinds: list[Kind], key: str) -> None:
        """Every kind reached the node; best effort may lose a few, junk bytes a few more."""
        self.report(key)
        for kind in kinds:
            tag = f'{key}:{kind.name}'
            lost = self.undelivered.get(tag, 0)
            got = self.delivered.get(tag, 0)
            assert got > 0, f'{tag}: no input of this kind was counted by the node'
            assert lost <= 0.1 * (lost + got) + 2, f'{tag}: {lost} never counted, {got} counted'

    def assert_on_diagnostics(self, published: dict[str, str]) -> None:
        assert self.expected, 'no rejection was provoked'
        missing = {k: v for k, v in self.expected.items() if int(published.get(k, '0')) < v}
        assert not missing, f'rejections not on /diagnostics (key: counted here): {missing}'


def spin_graph(graph: Graph, duration_s: float) -> None:
    graph.spin_for(duration_s)


@pytest.fixture(scope='class')
def ros_context() -> Iterator[Context]:
    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


# ============================================================================== mpc_controller
class ControllerGraph:
    """mpc_controller of UAV2 (free-running on the system clock) and a harness for the rest."""

    def __init__(self, context: Context) -> None:
        self.graph = Graph(context)
        h = self.graph.harness
        self.node = MpcControllerNode(
            namespace=f'/uav{UAV}', context=context, parameter_overrides=[
                Parameter('scenario_file', value=str(PAPER)), Parameter('uav_id', value=UAV),
                Parameter('use_sim_time', value=False), Parameter('start_wait_s', value=0.1)])
        self.graph.add(self.node)
        self.outputs = Outputs()
        h.create_subscription(PointStamped, f'/uav{UAV}/setpoint',
                              self.outputs.checker('setpoint', check_setpoint), OUTPUT_QOS)
        h.create_subscription(ControllerState, f'/uav{UAV}/controller_state',
                              self.outputs.checker('controller_state', check_controller_state),
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=CONTROLLER_STATE_QOS.durability))
        self.odom_pubs = {i: h.create_publisher(Odometry, f'/uav{i}/odom', ODOM_QOS)
                          for i in (1, 2, 3)}
        self.tactic_pubs = {i: h.create_publisher(TacticDecision, f'/uav{i}/tactic', TACTIC_QOS)
                            for i in (1, 2, 3)}
        self.start_pub = h.create_publisher(Header, '/mission/start', MISSION_START_QOS)
        self.estop_pub = h.create_publisher(Empty, '/emergency_stop', EMERGENCY_STOP_QOS)
        self.land = h.create_client(Trigger, f'/uav{UAV}/land')
        self.counters = self.node._counters
        self.injector = Injector(self.graph, self.counters, self.keepalive)
        self.start_ns = now_ns()
        self.last_odom_ns = 0
        self.last_tactic_ns = 0
        self.positions = {1: (0.0, 2.0, 1.0), 2: (0.0, 0.0, 1.0), 3: (0.0, -2.0, 1.0)}

    def valid_odom(self, uav: int, stamp_ns: int | None = None) -> Odometry:
        return odometry(now_ns() if stamp_ns is None else stamp_ns, f'uav{uav}/base_link',
                        self.positions[uav])

    def valid_tactic(self, uav: int) -> TacticDecision:
        return tactic(now_ns(), uav, self.positions[uav][:2], target=uav == 1)

    def keepalive(self, force: bool = False) -> None:
        """Keep the controller supplied with fresh valid odometry and tactics (and wait)."""
        t = time.monotonic_ns()
        total = self.injector._total
        if force or t - self.last_tactic_ns > 500_000_000:
            self.last_tactic_ns = t
            before = [total(k) for k in ('tactic', 'uav1/tactic', 'uav3/tactic')]
            for i in (1, 2, 3):
                self.tactic_pubs[i].publish(self.valid_tactic(i))
            self.graph.spin_until(lambda: all(total(k) > b for k, b in zip(
                ('tactic', 'uav1/tactic', 'uav3/tactic'), before)), 2.0, 0.002)
        if force or t - self.last_odom_ns > 40_000_000:
            self.last_odom_ns = t
            keys = ['odom'] + (['uav1/odom'] if self.odom_pubs[1].get_subscription_count() else [])
            before = [total(k) for k in keys]
            stamp = now_ns()
            for i in (1, 2, 3):
                self.odom_pubs[i].publish(self.valid_odom(i, stamp))
            if self.graph.spin_until(lambda: all(total(k) > b for k, b in zip(keys, before)),
                                     2.0, 0.002):
                LAST_OWN_STAMP_NS[0] = stamp

    def close(self) -> None:
        self.graph.close()


@pytest.fixture(scope='class')
def controller(ros_context: Context) -> Iterator[ControllerGraph]:
    g = ControllerGraph(ros_context)
    try:
        start = Header(frame_id='world')
        start.stamp.sec, start.stamp.nanosec = split_ns(g.start_ns)
        assert g.graph.spin_until(
            lambda: g.odom_pubs[UAV].get_subscription_count() > 0
            and g.start_pub.get_subscription_count() > 0, 10.0)
        g.start_pub.publish(start)
        # Running: the mission started, UAV1's odometry is subscribed (UAV2 follows UAV1).
        assert g.graph.spin_until(
            lambda: (g.keepalive(), g.odom_pubs[1].get_subscription_count() > 0)[1]
            and g.counters.get('accepted//mission/start') == 1
            and g.outputs.count.get('setpoint', 0) > 10, 20.0), 'the controller did not start'
        yield g
    finally:
        g.close()


def _odom_causes(stamp: bool) -> dict[str, tuple[str, ...] | None]:
    return {'non_finite_position': ('non_finite',),
            'non_finite_orientation_or_twist': ('non_finite',), 'frame_id': ('frame_id',),
            'child_frame_id': ('child_frame_id',), 'bad_quaternion': ('bad_quaternion',),
            'stamp_future': ('stamp_future',) if stamp else None,
            'stamp_old': ('stamp_too_old',) if stamp else None,
            'malformed_cdr': ('malformed', 'frame_id', 'child_frame_id', 'non_finite',
                              'bad_quaternion', 'stamp_future', 'stamp_too_old',
                              'stamp_backwards')}


CONTROLLER_ODOM_KINDS = odom_kinds('uav2/base_link', _odom_causes(True)) + [
    Kind('stamp_backwards', st.floats(0.001, 0.5).map(
        lambda d: lambda msg: set_stamp('header.stamp', LAST_OWN_STAMP_NS[0] - int(
            d * NS))(msg)), ('stamp_backwards',)),
]
PEER_ODOM_KINDS = odom_kinds('uav1/base_link', _odom_causes(True))

_tactic_any = st.sampled_from([0, 1])


def tactic_kinds(uav: int, frame_causes: tuple[str, ...], uav_causes: tuple[str, ...],
                 tactic_causes: tuple[str, ...], non_finite_causes: tuple[str, ...],
                 empty_frame_ok: bool) -> list[Kind]:
    """Return the TacticDecision kinds of a topic of UAV ``uav``."""
    valid_frames = ('world', '') if empty_frame_ok else ('world',)
    return [
        Kind('frame_id', wrong_string(*valid_frames).map(
            lambda s: set_fields(header__frame_id=s)), frame_causes),
        Kind('uav_id', st.sampled_from([0, 99, 65535] + [i for i in (1, 2, 3) if i != uav]).map(
            lambda i: set_fields(uav_id=i)), uav_causes),
        Kind('tactic_value', st.integers(2, 255).map(lambda v: set_fields(tactic=v)),
             tactic_causes),
        Kind('non_finite_position', non_finite_vector(2).map(
            lambda v: set_xyz('position', v)), non_finite_causes),
        Kind('threat_importance_out_of_range', st.tuples(
            st.one_of(st.floats(1.0001, 1e9), st.floats(-1e9, -0.0001), NON_FINITE),
            st.one_of(st.floats(1.0001, 1e9), st.floats(-1e9, -0.0001), NON_FINITE),
            st.one_of(st.floats(1.0001, 1e9), NON_FINITE)).map(
            lambda v: set_fields(threat=v[0], importance=v[1], fuzzy_output=v[2])), None),
        Kind('target_id_unknown', st.tuples(st.sampled_from([0, 2, 99, 65535]), st.booleans()).map(
            lambda v: set_fields(target_id=v[0], target_known=v[1])), None),
        Kind('stamps_future_or_old', st.tuples(
            st.sampled_from(['header.stamp', 'tactic_since', 'target_stamp']),
            st.one_of(future_stamp_ns(1.0), old_stamp_ns(10.0))).map(
            lambda v: set_stamp(*v)), None),
        Kind('huge_values', st.lists(HUGE, min_size=2, max_size=2).map(
            lambda v: set_xyz('position', v)), None),
    ]


def target_kinds(causes: tuple[str, ...]) -> list[Kind]:
    """Return the kinds of a TacticDecision with a known but broken target estimate."""
    return [
        Kind('non_finite_target', st.one_of(
            non_finite_vector(2).map(lambda v: set_xyz('target_position', v)),
            non_finite_vector(2).map(lambda v: set_xyz('target_velocity', v))).map(
            lambda m: chain(set_fields(target_known=True, target_id=1), m)), causes),
        Kind('huge_target', st.tuples(st.lists(HUGE, min_size=2, max_size=2),
                                      st.lists(HUGE, min_size=2, max_size=2)).map(
            lambda v: chain(set_fields(target_known=True, target_id=1),
                            set_xyz('target_position', v[0]),
                            set_xyz('target_velocity', v[1]))), None),
    ]


OWN_TACTIC_KINDS = tactic_kinds(UAV, ('frame_id',), ('uav_id',), ('tactic',), ('non_finite',),
                                True) + target_kinds(('non_finite',))
PEER_TACTIC_KINDS = tactic_kinds(1, ('frame_id',), ('uav_id',), ('tactic',), ('non_finite',),
                                 True) + target_kinds(('non_finite',))


def inputs(kinds: list[Kind]) -> st.SearchStrategy[list[tuple[Kind, Mutation]]]:
    """Return batches of (kind, mutation): every input draws one of the topic's bad kinds."""
    one = st.sampled_from(kinds).flatmap(lambda k: k.mutations.map(lambda m: (k, m)))
    return st.lists(one, min_size=BATCH, max_size=BATCH)


def mission_start_kinds(frame_cause: str) -> list[Kind]:
    """Return the /mission/start kinds (a wrong frame is rejected as ``frame_cause``)."""
    return [
        Kind('frame_id', wrong_string('world', '').map(lambda s: set_fields(frame_id=s)),
             (frame_cause,)),
        Kind('stamps_future_or_old', st.one_of(future_stamp_ns(1.0), old_stamp_ns(10.0)).map(
            lambda t: set_stamp('stamp', t)), None),
    ]


def fuzz_mission_start(g: Any, kinds: list[Kind], key: str, settle: Callable[[], None]
                       ) -> None:
    """Publish bad /mission/start messages of ``kinds``, each followed by the valid one."""
    def valid() -> Header:
        msg = Header(frame_id='world')
        msg.stamp.sec, msg.stamp.nanosec = split_ns(g.start_ns)
        return msg

    @SETTINGS
    @given(inputs(kinds))
    def run(batch: list[tuple[Kind, Mutation]]) -> None:
        g.injector.inject(key, g.start_pub.publish, valid, batch)
        g.start_pub.publish(valid())
        settle()
        g.outputs.assert_valid()
    run()
    g.injector.assert_delivered(kinds, key)


MISSION_START_KINDS = mission_start_kinds('frame_id')


@pytest.mark.usefixtures('controller')
class TestController:
    """Bad input on every subscribed topic of mpc_controller (UAV2)."""

    def test_own_odometry(self, controller: ControllerGraph) -> None:
        g = controller

        @SETTINGS
        @given(inputs(CONTROLLER_ODOM_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('odom', g.odom_pubs[UAV].publish, lambda: g.valid_odom(UAV),
                              batch)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(CONTROLLER_ODOM_KINDS, 'odom')

    def test_peer_odometry(self, controller: ControllerGraph) -> None:
        g = controller
        assert g.odom_pubs[1].get_subscription_count() > 0

        @SETTINGS
        @given(inputs(PEER_ODOM_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('uav1/odom', g.odom_pubs[1].publish, lambda: g.valid_odom(1),
                              batch)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(PEER_ODOM_KINDS, 'uav1/odom')

    def test_own_tactic(self, controller: ControllerGraph) -> None:
        self._tactic(controller, OWN_TACTIC_KINDS, UAV, 'tactic')

    def test_peer_tactic(self, controller: ControllerGraph) -> None:
        self._tactic(controller, PEER_TACTIC_KINDS, 1, 'uav1/tactic')

    def _tactic(self, g: ControllerGraph, kinds: list[Kind], uav: int, key: str) -> None:
        @SETTINGS
        @given(inputs(kinds))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject(key, g.tactic_pubs[uav].publish, lambda: g.valid_tactic(uav),
                              batch)
            g.keepalive(force=True)  # a valid decision again (latched topic)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(kinds, key)

    def test_mission_start(self, controller: ControllerGraph) -> None:
        fuzz_mission_start(controller, MISSION_START_KINDS, '/mission/start',
                           lambda: controller.graph.spin_for(0.05))

    def test_zz_land_and_emergency_stop_timing(self, controller: ControllerGraph) -> None:
        """Repeated land calls, then repeated /emergency_stop: valid outputs, latched failsafe."""
        g = controller
        assert g.land.wait_for_service(timeout_sec=5.0)
        for _ in range(5):
            future = g.land.call_async(Trigger.Request())
            assert g.graph.spin_until(future.done, 5.0)
            assert future.result().success
            g.keepalive()
        assert g.graph.spin_until(
            lambda: (g.keepalive(), g.node._reason in (ControllerState.REASON_LANDING,
                                                       ControllerState.REASON_LANDED))[1], 5.0)
        for _ in range(20):
            g.estop_pub.publish(Empty())
            g.keepalive()
        assert g.graph.spin_until(
            lambda: (g.keepalive(), g.counters.get('accepted//emergency_stop') >= 1)[1], 5.0)
        g.graph.spin_until(lambda: (g.keepalive(), False)[1], 0.5)
        assert g.node._mode == ControllerState.MODE_FAILSAFE
        assert g.node._reason == ControllerState.REASON_EMERGENCY_STOP
        future = g.land.call_async(Trigger.Request())
        assert g.graph.spin_until(future.done, 5.0)
        assert not future.result().success  # e-stop wins over a landing
        g.outputs.assert_valid()

    def test_zzz_diagnostics_show_every_rejection_by_cause(
            self, controller: ControllerGraph) -> None:
        g = controller
        published = g.graph.published_counters(g.node.get_fully_qualified_name())
        g.injector.report('/diagnostics', node=g.node.get_fully_qualified_name(),
                          published=published, outputs=g.outputs.count,
                          problems=g.outputs.problems)
        g.injector.assert_on_diagnostics(published)
        assert g.outputs.count.get('setpoint', 0) > 100
        assert g.outputs.count.get('controller_state', 0) > 5
        g.outputs.assert_valid()


# ============================================================================== tactic_decision
def rulebase_file(folder: Path) -> Path:
    """Return config/rulebase.yaml if committed, else a rule base written into ``folder``."""
    committed = ROOT / 'config' / 'rulebase.yaml'
    if committed.is_file():
        return committed
    q = np.zeros((len(RULE_LABELS), 2))
    for rule, (threat, importance, _distance) in enumerate(RULE_LABELS):
        if threat == 'SS' and importance == 'LL':
            q[rule, 1] = 1.0
    path = folder / 'rulebase.yaml'
    save_rulebase(RuleBase.from_q_table(q, seed=1, training_scenario={'test': True}), path)
    return path


S0 = 1_000_000  # the seq of the one valid packet of sender 1 the decision node accepts first
BOOT = 123_456_789


class DecisionGraph:
    """tactic_decision of UAV2 (decision timer on the system clock) and a harness for the rest."""

    def __init__(self, context: Context, rulebase: Path) -> None:
        self.graph = Graph(context)
        h = self.graph.harness
        self.node = TacticDecisionNode(
            namespace=f'/uav{UAV}', context=context, parameter_overrides=[
                Parameter('scenario_file', value=str(PAPER)), Parameter('uav_id', value=UAV),
                Parameter('rulebase_file', value=str(rulebase)),
                Parameter('use_sim_time', value=False), Parameter('relatch_wait_s', value=0.2)])
        self.outputs = Outputs()
        self.outputs.spy(self.node._tactic_pub, 'tactic', check_tactic)
        self.outputs.spy(self.node._packet_pub, 'packet', check_packet)
        self.graph.add(self.node)
        self.odom_pub = h.create_publisher(Odometry, f'/uav{UAV}/odom', ODOM_QOS)
        self.target_pub = h.create_publisher(Odometry, '/target1/odom', ODOM_QOS)
        self.tactic_pubs = {i: h.create_publisher(TacticDecision, f'/uav{i}/tactic', TACTIC_QOS)
                            for i in (1, 3)}
        self.state_pub = h.create_publisher(ControllerState, f'/uav{UAV}/controller_state',
                                            CONTROLLER_STATE_QOS)
        self.packet_pub = h.create_publisher(TargetPacket, '/target_packets',
                                             TARGET_PACKETS_QOS)
        self.start_pub = h.create_publisher(Header, '/mission/start', MISSION_START_QOS)
        self.start_ns = now_ns()
        self.counters = self.node.counters
        self.injector = Injector(self.graph, self.counters, self.keepalive)
        self.last_odom_ns = 0
        self.last_tactic_ns = 0
        self.positions = {1: (0.0, 2.0, 1.0), 2: (0.0, 0.0, 1.0), 3: (0.0, -2.0, 1.0)}

    def valid_odom(self, stamp_ns: int | None = None) -> Odometry:
        return odometry(now_ns() if stamp_ns is None else stamp_ns, f'uav{UAV}/base_link',
                        self.positions[UAV])

    def valid_target(self, stamp_ns: int | None = None) -> Odometry:
        return odometry(now_ns() if stamp_ns is None else stamp_ns, 'target1/base_link',
                        (20.0, 2.0, 0.0))

    def valid_tactic(self, uav: int) -> TacticDecision:
        return tactic(now_ns(), uav, self.positions[uav][:2], target=uav == 1)

    def valid_state(self) -> ControllerState:
        msg = ControllerState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(now_ns())
        msg.header.frame_id = 'world'
        msg.uav_id = UAV
        msg.mode = ControllerState.MODE_FORMATION
        return msg

    def valid_packet(self, seq: int = S0 + 1) -> TargetPacket:
        msg = TargetPacket()
        msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(now_ns() - 50_000_000)
        msg.header.frame_id = 'world'
        msg.sender_id = msg.relay_id = 1
        msg.boot_id = BOOT
        msg.seq = seq
        msg.hops = 0
        msg.target_id = 1
        msg.position.x, msg.position.y = 20.0, 2.0
        msg.relay_position.x, msg.relay_position.y, msg.relay_position.z = self.positions[1]
        msg.threat, msg.importance = 0.2, 0.9
        return msg

    def keepalive(self, force: bool = False) -> None:
        """Keep the node supplied with fresh valid odometry, target odometry and tactics."""
        t = time.monotonic_ns()
        total = self.injector._total
        if force or t - self.last_tactic_ns > 500_000_000:
            self.last_tactic_ns = t
            keys = ('uav1/tactic', 'uav3/tactic')
            before = [total(k) for k in keys]
            for i in (1, 3):
                self.tactic_pubs[i].publish(self.valid_tactic(i))
            self.graph.spin_until(lambda: all(total(k) > b for k, b in zip(keys, before)), 2.0,
                                  0.002)
        if force or t - self.last_odom_ns > 100_000_000:
            self.last_odom_ns = t
            keys = ('odom', 'target1/odom')
            before = [total(k) for k in keys]
            stamp = now_ns()
            self.odom_pub.publish(self.valid_odom(stamp))
            self.target_pub.publish(self.valid_target(stamp))
            self.graph.spin_until(lambda: all(total(k) > b for k, b in zip(keys, before)), 2.0,
                                  0.002)

    def close(self) -> None:
        self.graph.close()


@pytest.fixture(scope='class')
def decision(ros_context: Context, tmp_path_factory: pytest.TempPathFactory
             ) -> Iterator[DecisionGraph]:
    g = DecisionGraph(ros_context, rulebase_file(tmp_path_factory.mktemp('rulebase')))
    try:
        assert g.graph.spin_until(lambda: g.odom_pub.get_subscription_count() > 0
                                  and g.packet_pub.get_subscription_count() > 0, 10.0)
        g.state_pub.publish(g.valid_state())
        # Running: it decides, senses target 1 (sends packets) and accepted sender 1's packet.
        assert g.graph.spin_until(
            lambda: (g.keepalive(), g.outputs.count.get('tactic', 0) >= 2)[1], 20.0), (
            'no decision')
        g.packet_pub.publish(g.valid_packet(S0))
        assert g.graph.spin_until(
            lambda: (g.keepalive(), g.counters.get('accepted/target_packets') >= 1)[1], 10.0)
        assert g.outputs.count.get('packet', 0) >= 1
        yield g
    finally:
        g.close()


def _decision_odom_causes(own: bool) -> dict[str, tuple[str, ...] | None]:
    # Own odometry: ahead of the clock or older than the newest sample is rejected; a target's
    # stamps are not judged (a stale target sample only makes stale packets).
    return {'non_finite_position': ('non_finite',), 'non_finite_orientation_or_twist': None,
            'frame_id': ('wrong_frame',), 'child_frame_id': None, 'bad_quaternion': None,
            'stamp_future': ('stamp_future',) if own else None,
            'stamp_old': ('stamp_backwards',) if own else None,
            'malformed_cdr': ('malformed', 'wrong_frame', 'non_finite', 'implausible',
                              'stamp_future', 'stamp_backwards'),
            # Junk that still parses (stamp 0, any child frame) is a valid target sample.
            'malformed_cdr_may_accept': ()}


# tactic_decision's stamp_future_tolerance_s is 1 s.
DECISION_ODOM_KINDS = odom_kinds('uav2/base_link', _decision_odom_causes(True), future_s=1.5)
TARGET_ODOM_KINDS = odom_kinds('target1/base_link', _decision_odom_causes(False), future_s=1.5)
DECISION_PEER_TACTIC_KINDS = tactic_kinds(1, ('wrong_frame',), ('wrong_uav_id',),
                                          ('bad_tactic',), ('non_finite',), False) + [
    Kind('distance_infinite', st.sampled_from([math.inf, -math.inf]).map(
        lambda d: set_fields(distance_m=d)), ('non_finite',)),
    *target_kinds(None)]
_OUT01 = st.one_of(st.floats(1.0000001, 1e300), st.floats(-1e300, -1e-9))
PACKET_KINDS = [
    Kind('frame_id', wrong_string('world').map(lambda s: set_fields(header__frame_id=s)),
         ('wrong_frame',)),
    Kind('non_finite', st.one_of(
        non_finite_vector(3).map(lambda v: set_xyz('position', v)),
        non_finite_vector(3).map(lambda v: set_xyz('velocity', v)),
        non_finite_vector(3).map(lambda v: set_xyz('relay_position', v)),
        NON_FINITE.map(lambda v: set_fields(threat=v)),
        NON_FINITE.map(lambda v: set_fields(importance=v))), ('non_finite',)),
    Kind('threat_out_of_range', _OUT01.map(lambda v: set_fields(threat=v)),
         ('threat_out_of_range',)),
    Kind('importance_out_of_range', _OUT01.map(lambda v: set_fields(importance=v)),
         ('importance_out_of_range',)),
    Kind('unknown_sender', st.sampled_from([0, 4, 99, 65535]).map(
        lambda i: set_fields(sender_id=i)), ('unknown_sender',)),
    Kind('unknown_relay', st.sampled_from([0, 4, 99, 65535]).map(
        lambda i: set_fields(relay_id=i, hops=1)), ('unknown_relay',)),
    Kind('unknown_target', st.sampled_from([0, 2, 99, 65535]).map(
        lambda i: set_fields(target_id=i)), ('unknown_target',)),
    Kind('bad_hops', st.one_of(
        st.integers(4, 255).map(lambda n: set_fields(hops=n, relay_id=3)),
        st.integers(1, 3).map(lambda n: set_fields(hops=n)),
        st.just(set_fields(hops=0, relay_id=3))), ('bad_hops',)),
    Kind('stamp_future', future_stamp_ns(1.5).map(lambda t: set_stamp('header.stamp', t)),
         ('stamp_in_future',)),
    Kind('stamp_old', old_stamp_ns(6.0).map(lambda t: set_stamp('header.stamp', t)),
         ('stale',)),
    Kind('seq_not_increasing', st.integers(0, S0 - 1).map(lambda n: set_fields(seq=n)),
         ('seq_not_increasing',)),
    Kind('relay_out_of_range', st.floats(60.0, 1e6).map(
        lambda d: set_fields(relay_position__x=d, hops=1, relay_id=3)), None),
]
DECISION_MISSION_START_KINDS = mission_start_kinds('wrong_frame')
STATE_KINDS = [
    Kind('uav_id', st.sampled_from([0, 1, 3, 99, 65535]).map(lambda i: set_fields(uav_id=i)),
         ('wrong_uav_id',)),
    Kind('mode_reason_out_of_range', st.tuples(st.integers(5, 255), st.integers(7, 255)).map(
        lambda v: set_fields(mode=v[0], reason=v[1])), None),
    Kind('non_finite_fields', st.tuples(NON_FINITE, NON_FINITE, NON_FINITE).map(
        lambda v: set_fields(blend=v[0], cost=v[1], radius_m=v[2])), None),
    Kind('stamps_future_or_old', st.one_of(future_stamp_ns(1.0), old_stamp_ns(10.0)).map(
        lambda t: set_stamp('header.stamp', t)), None),
    Kind('strings', st.tuples(wrong_string(), wrong_string()).map(
        lambda v: set_fields(failsafe_reason=v[0], solver_status=v[1], header__frame_id=v[0])),
        None),
]


@pytest.mark.usefixtures('decision')
class TestDecision:
    """Bad input on every subscribed topic of tactic_decision (UAV2)."""

    @pytest.mark.parametrize('topic', ['odom', 'target1/odom'])
    def test_odometry(self, decision: DecisionGraph, topic: str) -> None:
        g = decision
        kinds = DECISION_ODOM_KINDS if topic == 'odom' else TARGET_ODOM_KINDS
        pub = g.odom_pub if topic == 'odom' else g.target_pub
        valid = g.valid_odom if topic == 'odom' else g.valid_target

        @SETTINGS
        @given(inputs(kinds))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject(topic, pub.publish, valid, batch)
            g.keepalive(force=True)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(kinds, topic)

    def test_peer_tactic(self, decision: DecisionGraph) -> None:
        g = decision

        @SETTINGS
        @given(inputs(DECISION_PEER_TACTIC_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('uav1/tactic', g.tactic_pubs[1].publish,
                              lambda: g.valid_tactic(1), batch)
            g.keepalive(force=True)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(DECISION_PEER_TACTIC_KINDS, 'uav1/tactic')

    def test_target_packets(self, decision: DecisionGraph) -> None:
        g = decision
        accepted = g.counters.get('accepted/target_packets')

        @SETTINGS
        @given(inputs(PACKET_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('target_packets', g.packet_pub.publish, g.valid_packet, batch)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(PACKET_KINDS, 'target_packets')
        assert g.counters.get('accepted/target_packets') == accepted, (
            g.injector.accepted_tolerated)

    def test_controller_state(self, decision: DecisionGraph) -> None:
        g = decision

        @SETTINGS
        @given(inputs(STATE_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('controller_state', g.state_pub.publish, g.valid_state, batch)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(STATE_KINDS, 'controller_state')

    def test_mission_start(self, decision: DecisionGraph) -> None:
        fuzz_mission_start(decision, DECISION_MISSION_START_KINDS, 'mission/start',
                           lambda: decision.keepalive(force=True))

    def test_zzz_diagnostics_show_every_rejection_by_cause(self, decision: DecisionGraph) -> None:
        g = decision
        published = g.graph.published_counters(g.node.get_fully_qualified_name())
        g.injector.report('/diagnostics', node=g.node.get_fully_qualified_name(),
                          published=published, outputs=g.outputs.count,
                          problems=g.outputs.problems)
        g.injector.assert_on_diagnostics(published)
        assert g.outputs.count.get('tactic', 0) > 5
        g.outputs.assert_valid()


# ============================================================================== sim
class SimGraph:
    """The sim (free running at 1x, in a thread of its own) and stand-in controllers of 3 UAVs."""

    def __init__(self, context: Context) -> None:
        self.graph = Graph(context)
        self.outputs = Outputs()
        self.newest_ns = 0  # newest odometry stamp seen (sim time)
        self.controllers = {}
        self.setpoint_pubs = {}
        self.tactic_pubs = {}
        for i in (1, 2, 3):
            node = Node('mpc_controller', namespace=f'/uav{i}', context=context)
            self.setpoint_pubs[i] = node.create_publisher(PointStamped, 'setpoint', SETPOINT_QOS)
            self.tactic_pubs[i] = node.create_publisher(TacticDecision, 'tactic', TACTIC_QOS)
            node.create_subscription(Odometry, 'odom', self._on_odom, OUTPUT_QOS_BE)
            self.controllers[i] = node
            self.graph.add(node)
        self.graph.harness.create_subscription(
            Odometry, '/target1/odom', self.outputs.checker('target_odom', check_odometry),
            OUTPUT_QOS_BE)
        self.sim = SimNode(context=context, parameter_overrides=[
            Parameter('scenario_file', value=str(PAPER)), Parameter('lockstep', value=False),
            Parameter('expect_decision_nodes', value=False), Parameter('duration_s', value=1e5),
            Parameter('use_scenario_faults', value=False)])
        self.sim_executor = SingleThreadedExecutor(context=context)
        self.sim_executor.add_node(self.sim)
        self.thread = threading.Thread(target=self.sim.run, args=(self.sim_executor,),
                                       daemon=True)
        self.thread.start()
        self.counters = self.sim.counters
        self.injector = Injector(self.graph, self.counters, self.keepalive)
        self.last_ns = 0
        self._check_odom = self.outputs.checker('odom', check_odometry)

    def _on_odom(self, msg: Odometry) -> None:
        self._check_odom(msg)
        self.newest_ns = max(self.newest_ns, msg.header.stamp.sec * NS + msg.header.stamp.nanosec)

    def setpoint(self, uav: int, stamp_ns: int | None = None) -> PointStamped:
        msg = PointStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(
            self.newest_ns if stamp_ns is None else stamp_ns)
        msg.header.frame_id = 'world'
        msg.point.x, msg.point.y, msg.point.z = 0.0, 2.0 - 2.0 * (uav - 1), 1.0
        return msg

    def keepalive(self, force: bool = False) -> None:
        """Publish valid setpoints of every UAV every 100 ms (wall) and wait for them."""
        t = time.monotonic_ns()
        if not (force or t - self.last_ns > 100_000_000):
            return
        self.last_ns = t
        keys = [f'/uav{i}/setpoint' for i in (1, 2, 3)]
        before = [self.injector._total(k) for k in keys]
        for i in (1, 2, 3):
            self.setpoint_pubs[i].publish(self.setpoint(i))
        self.graph.spin_until(lambda: all(self.injector._total(k) > b
                                          for k, b in zip(keys, before)), 3.0, 0.002)

    def close(self) -> None:
        try:
            self.sim.stop()
            self.thread.join(timeout=10.0)
            self.sim_executor.shutdown(timeout_sec=1.0)
            self.sim.destroy_node()
        finally:
            self.graph.close()


OUTPUT_QOS_BE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
SIM = {}  # the running SimGraph, for the stamp strategies (they read its newest stamp)
_VALID_SETPOINT_BYTES = serialize_message(PointStamped(header=Header(frame_id='world')))


@pytest.fixture(scope='class')
def sim(ros_context: Context) -> Iterator[SimGraph]:
    g = SimGraph(ros_context)
    SIM['graph'] = g
    try:
        assert g.graph.spin_until(lambda: g.sim.counters.get('accepted//uav1/setpoint') > 0
                                  or (g.keepalive(), False)[1], 30.0), 'the sim did not start'
        yield g
    finally:
        SIM.clear()
        g.close()


def _sim_now() -> int:
    return SIM['graph'].newest_ns if SIM else 0


SETPOINT_KINDS = [
    Kind('frame_id', wrong_string('world').map(lambda s: set_fields(header__frame_id=s)),
         ('wrong_frame',)),
    Kind('non_finite', non_finite_vector(3).map(lambda v: set_xyz('point', v)),
         ('non_finite',)),
    Kind('stamp_future', st.one_of(st.floats(0.5, 1e6), st.just(-1.0)).map(
        lambda d: lambda msg: set_stamp('header.stamp', INT32_MAX * NS if d < 0 else
                                        _sim_now() + int(d * NS))(msg)), ('future_stamp',)),
    Kind('stamp_old', st.floats(0.6, 1e9).map(
        lambda d: lambda msg: set_stamp('header.stamp', _sim_now() - int(d * NS))(msg)),
        ('stale_stamp',)),
    Kind('huge_values', st.lists(st.one_of(HUGE, st.floats(-1e6, 1e6)), min_size=3,
                                 max_size=3).map(lambda v: set_xyz('point', v)), None),
    Kind('malformed_cdr', junk_cdr(_VALID_SETPOINT_BYTES).map(raw),
         ('malformed', 'wrong_frame', 'non_finite', 'future_stamp', 'stale_stamp'),
         may_accept=True),
]


@pytest.mark.usefixtures('sim')
class TestSim:
    """Bad input on the sim's subscribed topics (/uav<i>/setpoint, /uav<i>/tactic)."""

    def test_setpoints(self, sim: SimGraph) -> None:
        g = sim

        @SETTINGS
        @given(inputs(SETPOINT_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('/uav1/setpoint', g.setpoint_pubs[1].publish,
                              lambda: g.setpoint(1), batch)
            g.keepalive(force=True)
            g.outputs.assert_valid()
        run()
        g.injector.assert_delivered(SETPOINT_KINDS, '/uav1/setpoint')
        assert g.thread.is_alive()
        held = g.sim.world.held_setpoint(0)
        arena = _SCENARIO.arena
        assert in_box(tuple(held), (tuple(arena.x_m), tuple(arena.y_m), tuple(arena.z_m)))

    def test_tactics(self, sim: SimGraph) -> None:
        """Check that junk tactics leave the sim running (it reads only their stamp)."""
        g = sim
        template = serialize_message(tactic(0, 1, (0.0, 0.0)))
        kinds = st.one_of(junk_cdr(template), st.binary(max_size=300))

        @SETTINGS
        @given(st.lists(kinds, min_size=BATCH, max_size=BATCH))
        def run(batch: list[bytes]) -> None:
            for data in batch:
                g.tactic_pubs[1].publish(data)
                g.keepalive()
            k = g.sim.world.k
            assert g.graph.spin_until(lambda: (g.keepalive(), g.sim.world.k > k)[1], 5.0)
            assert g.thread.is_alive()
            g.outputs.assert_valid()
        run()

    def test_zzz_diagnostics_show_every_rejection_by_cause(self, sim: SimGraph) -> None:
        g = sim
        published = g.graph.published_counters('/sim')
        g.injector.report('/diagnostics', node='/sim', published=published,
                          outputs=g.outputs.count, problems=g.outputs.problems)
        g.injector.assert_on_diagnostics(published)
        assert g.outputs.count.get('odom', 0) > 100
        assert g.outputs.count.get('target_odom', 0) > 10
        g.outputs.assert_valid()


# ============================================================================== qball_driver
class DriverGraph:
    """qball_driver of UAV1, constructed but not started (no sockets): its setpoint path only."""

    def __init__(self, context: Context) -> None:
        self.graph = Graph(context)
        self.node = QballDriverNode(namespace='/uav1', context=context, parameter_overrides=[
            Parameter('gumstix_uri', value='tcpip://127.0.0.1:9'), Parameter('uav_id', value=1),
            Parameter('scenario_file', value=str(PAPER))])
        self.graph.add(self.node)
        self.pub = self.graph.harness.create_publisher(PointStamped, '/uav1/setpoint',
                                                       SETPOINT_QOS)
        self.counters = self.node._counters
        self.injector = Injector(self.graph, self.counters, lambda: None)

    def setpoint(self) -> PointStamped:
        msg = PointStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(now_ns())
        msg.header.frame_id = 'world'
        msg.point.x, msg.point.y, msg.point.z = 1.0, 2.0, 1.0
        return msg

    def close(self) -> None:
        self.graph.close()


@pytest.fixture(scope='class')
def driver(ros_context: Context) -> Iterator[DriverGraph]:
    g = DriverGraph(ros_context)
    try:
        assert g.graph.spin_until(lambda: g.pub.get_subscription_count() > 0, 10.0)
        yield g
    finally:
        g.close()


DRIVER_SETPOINT_KINDS = [
    Kind('frame_id', wrong_string('world', '').map(lambda s: set_fields(header__frame_id=s)),
         ('frame_id',)),
    Kind('non_finite', non_finite_vector(3).map(lambda v: set_xyz('point', v)),
         ('non_finite',)),
    Kind('huge_values', st.lists(st.one_of(HUGE, st.floats(-1e6, 1e6)), min_size=3,
                                 max_size=3).map(lambda v: set_xyz('point', v)), None),
    Kind('stamps_future_or_old', st.one_of(future_stamp_ns(1.0), old_stamp_ns(10.0)).map(
        lambda t: set_stamp('header.stamp', t)), None),
]


@pytest.mark.usefixtures('driver')
class TestDriver:
    """Bad input on qball_driver's setpoint topic (NatNet bytes: test_natnet.py's fuzz test)."""

    def test_setpoints(self, driver: DriverGraph) -> None:
        g = driver

        @SETTINGS
        @given(inputs(DRIVER_SETPOINT_KINDS))
        def run(batch: list[tuple[Kind, Mutation]]) -> None:
            g.injector.inject('setpoint', g.pub.publish, g.setpoint, batch)
            held = g.node._governor._setpoint
            assert held is not None and in_box(tuple(held), BOX), held
        run()
        g.injector.assert_delivered(DRIVER_SETPOINT_KINDS, 'setpoint')

    def test_zzz_diagnostics_show_every_rejection_by_cause(self, driver: DriverGraph) -> None:
        g = driver
        published = g.graph.published_counters(g.node.get_fully_qualified_name())
        g.injector.report('/diagnostics', node=g.node.get_fully_qualified_name(),
                          published=published)
        g.injector.assert_on_diagnostics(published)
