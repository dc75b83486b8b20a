"""
Node tests of tactic_decision: real rclpy graphs in one process with a private Context.

A harness node stands in for the sim and the controllers: it publishes the UAVs' and targets'
odometry stamped with decision ticks (sim time, lockstep: it re-publishes until every expected
decision node has answered the tick, as the sim does), crafted target packets and controller
states, and records the tactic topics, the packet channel and /diagnostics.
"""

import copy
import math
from pathlib import Path
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from std_msgs.msg import Header
from uav_tactics_control.ros_common import (
    CONTROLLER_STATE_QOS, DIAGNOSTICS_QOS, MISSION_START_QOS, ODOM_QOS, TACTIC_QOS,
    TARGET_PACKETS_QOS)
from uav_tactics_decision.conversions import odom_sample, tactic_decision_msg
from uav_tactics_decision.decision_node import PARAMETERS, TacticDecisionNode
from uav_tactics_decision.fuzzy import N_RULES, RULE_LABELS
from uav_tactics_decision.rulebase import RuleBase, save_rulebase
from uav_tactics_msgs.msg import ControllerState, TacticDecision, TargetPacket
import yaml

REPO = Path(__file__).resolve().parents[3]
PAPER_SIM = REPO / 'config' / 'scenarios' / 'paper_sim.yaml'
NS = 1_000_000_000
TIMEOUT_S = 10.0


def _stamp(t_s: float) -> Time:
    ns = int(round(t_s * NS))
    return Time(sec=ns // NS, nanosec=ns % NS)


def _stamp_s(stamp: Time) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


@pytest.fixture
def rulebase_file(tmp_path: Path) -> Path:
    """Write a tiny rule base: encircle when the threat is low and the importance high."""
    q = np.zeros((N_RULES, 2))
    for rule, (threat, importance, _distance) in enumerate(RULE_LABELS):
        if threat == 'SS' and importance == 'LL':
            q[rule, 1] = 1.0
    path = tmp_path / 'rulebase.yaml'
    save_rulebase(RuleBase.from_q_table(q, seed=1, training_scenario={'test': True}), path)
    return path


def _scenario(tmp_path: Path, uavs: dict[int, tuple[float, float]],
              target_m: tuple[float, float], max_encirclers: int = 1,
              faults: list | None = None) -> Path:
    data = yaml.safe_load(PAPER_SIM.read_text())
    if faults:
        data['faults'] = faults
    data['uavs'] = [{'id': i, 'initial_m': list(p), 'slot_m': [0.0, -1.7 * (i - 1)]}
                    for i, p in uavs.items()]
    data['targets'] = [{'id': 1, 'position_m': list(target_m), 'threat': 0.2,
                        'importance': 0.9, 'max_encirclers': max_encirclers}]
    data['decision'] = {'sensing_radius_m': 30.0, 'communication_radius_m': 50.0,
                        'switch_distance_m': 5.0, 'target_timeout_s': 5.0,
                        'packet_period_s': 0.5, 'hop_limit': 3}
    path = tmp_path / 'scenario.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


class Graph:
    """Decision nodes under test plus a harness node, spun by one executor."""

    def __init__(self, context: Context) -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes: list[TacticDecisionNode] = []
        self.harness = rclpy.create_node('harness', context=context)
        self.executor.add_node(self.harness)
        self.tactics: dict[int, list[TacticDecision]] = {}
        self.packets: list[TargetPacket] = []
        self.diagnostics: dict[str, tuple[int, dict[str, str]]] = {}
        self._diag_seq = 0
        self._odom_pubs: dict[str, object] = {}
        self._tactic_subs = []
        self.packet_pub = self.harness.create_publisher(
            TargetPacket, '/target_packets', TARGET_PACKETS_QOS)
        self.state_pubs: dict[int, object] = {}
        self._subs = [
            self.harness.create_subscription(TargetPacket, '/target_packets',
                                             self.packets.append, TARGET_PACKETS_QOS),
            self.harness.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                             DIAGNOSTICS_QOS)]

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self._diag_seq += 1
            self.diagnostics[status.name] = (self._diag_seq,
                                             {kv.key: kv.value for kv in status.values})

    def start(self, uav_id: int, scenario: Path, rulebase: Path,
              cli_args: list[str] | None = None, **params: object) -> TacticDecisionNode:
        use_sim_time = bool(params.pop('use_sim_time', True))
        overrides = [Parameter('use_sim_time', value=use_sim_time),
                     Parameter('uav_id', value=uav_id),
                     Parameter('scenario_file', value=str(scenario)),
                     Parameter('rulebase_file', value=str(rulebase)),
                     Parameter('relatch_wait_s', value=0.2),
                     # Generous on a loaded machine; every node of a test graph answers.
                     Parameter('lockstep_wait_s', value=5.0)]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        node = TacticDecisionNode(context=self.context, namespace=f'/uav{uav_id}',
                                  parameter_overrides=overrides, cli_args=cli_args)
        self.nodes.append(node)
        self.executor.add_node(node)
        if uav_id not in self.tactics:
            self.tactics[uav_id] = []
            self._tactic_subs.append(self.harness.create_subscription(
                TacticDecision, f'/uav{uav_id}/tactic', self.tactics[uav_id].append,
                TACTIC_QOS))
        return node

    def stop(self, node: TacticDecisionNode) -> None:
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def close(self) -> None:
        for node in reversed(list(self.nodes)):
            self.stop(node)
        self.executor.remove_node(self.harness)
        self.harness.destroy_node()
        self.executor.shutdown()

    def spin_until(self, condition, timeout_s: float = TIMEOUT_S, every=None) -> bool:
        """Spin until ``condition()``; call ``every()`` about every 20 ms meanwhile."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if every is not None:
                every()
            self.executor.spin_once(timeout_sec=0.02)
            if condition():
                return True
        return False

    def _odom_pub(self, topic: str):
        if topic not in self._odom_pubs:
            self._odom_pubs[topic] = self.harness.create_publisher(Odometry, topic, ODOM_QOS)
        return self._odom_pubs[topic]

    def publish_odom(self, topic: str, t_s: float, xy: tuple[float, float],
                     frame_id: str = 'world') -> None:
        msg = Odometry()
        msg.header.stamp = _stamp(t_s)
        msg.header.frame_id = frame_id
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(xy[0]), float(xy[1])
        msg.pose.pose.position.z = 1.0
        self._odom_pub(topic).publish(msg)

    def answer(self, uav_id: int, t_s: float) -> TacticDecision | None:
        for msg in reversed(self.tactics.get(uav_id, [])):
            if abs(_stamp_s(msg.header.stamp) - t_s) < 1e-9:
                return msg
        return None

    def tick(self, t_s: float, uavs: dict[int, tuple[float, float]],
             targets: dict[int, tuple[float, float]] | None = None,
             answer_from: tuple[int, ...] | None = None) -> dict[int, TacticDecision]:
        """Publish the odometry of tick t_s until every node in ``answer_from`` answered it."""
        expect = tuple(uavs) if answer_from is None else answer_from

        def publish() -> None:
            for tid, xy in (targets or {}).items():
                self.publish_odom(f'/target{tid}/odom', t_s, xy)
            for uid, xy in uavs.items():
                self.publish_odom(f'/uav{uid}/odom', t_s, xy)

        ok = self.spin_until(lambda: all(self.answer(i, t_s) for i in expect), every=publish)
        assert ok, f'no TacticDecision stamped {t_s} from {expect}'
        return {i: self.answer(i, t_s) for i in expect}

    def wait_packet_subscribers(self, count: int) -> None:
        assert self.spin_until(lambda: self.packet_pub.get_subscription_count() >= count)

    def counters(self, name: str) -> dict[str, str]:
        return self.diagnostics.get(name, (0, {}))[1]

    def fresh_counters(self, name: str, condition) -> dict[str, str]:
        """Wait for a /diagnostics status of ``name`` that satisfies ``condition``."""
        ok = self.spin_until(lambda: condition(self.counters(name)))
        values = self.counters(name)
        assert ok, f'diagnostics of {name} never satisfied the condition: {values}'
        return values

    def next_diagnostics(self, name: str) -> dict[str, str]:
        """Wait for the next /diagnostics status of ``name`` published from now on."""
        seq = self.diagnostics.get(name, (0, {}))[0]
        assert self.spin_until(lambda: self.diagnostics.get(name, (0, {}))[0] > seq)
        return self.counters(name)


@pytest.fixture
def graph():
    context = Context()
    rclpy.init(context=context)
    g = None
    try:
        g = Graph(context)
        yield g
    finally:
        if g is not None:
            g.close()
        rclpy.shutdown(context=context)


def _packet(t_s: float, seq: int, relay_position: tuple[float, float], sender: int = 1,
            relay: int = 3, hops: int = 1, **fields: object) -> TargetPacket:
    msg = TargetPacket()
    msg.header.stamp = _stamp(t_s)
    msg.header.frame_id = 'world'
    msg.sender_id, msg.boot_id, msg.seq = sender, 42, seq
    msg.relay_id, msg.hops, msg.target_id = relay, hops, 1
    msg.position.x, msg.position.y = 20.0, 2.0
    msg.relay_position.x, msg.relay_position.y, msg.relay_position.z = (
        relay_position[0], relay_position[1], 1.0)
    msg.threat, msg.importance = 0.2, 0.9
    for key, value in fields.items():
        target = msg
        parts = key.split('__')
        for part in parts[:-1]:
            target = getattr(target, part)
        setattr(target, parts[-1], value)
    return msg


def test_yaml_keys_are_declared_parameters():
    data = yaml.safe_load((REPO / 'config' / 'tactic_decision.yaml').read_text())
    keys = set(data['/**']['ros__parameters'])
    assert keys <= set(PARAMETERS), sorted(keys - set(PARAMETERS))
    for key in keys:
        assert type(data['/**']['ros__parameters'][key]) is type(PARAMETERS[key][0]), key


@pytest.mark.parametrize('frame', ['', 'w', 'world', 'worl', 'x' * 13])
@pytest.mark.parametrize('child', ['', 'a', 'abc', 'uav1/base_link', 'target12/base_link'])
def test_fast_odometry_reader_agrees_with_rclpy(frame, child):
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = frame, child
    msg.header.stamp = Time(sec=1234, nanosec=999_999_999)
    p = msg.pose.pose.position
    p.x, p.y, p.z = 1.5, -2.25, math.pi
    msg.twist.twist.linear.x = 7.0
    expected = (1234 * NS + 999_999_999, frame, (1.5, -2.25, math.pi))
    data = serialize_message(msg)
    assert odom_sample(data) == expected
    assert odom_sample(msg) == expected
    # Bytes neither the fast reader nor rclpy can read give None (the node rejects them).
    assert odom_sample(data[:20]) is None
    assert odom_sample(b'') is None


def test_bad_configuration_refuses_to_start(graph, tmp_path, rulebase_file):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0)}, (20.0, 2.0))
    with pytest.raises(ValueError, match='uav_id 5 is not a UAV of scenario'):
        graph.start(5, scenario, rulebase_file)
    with pytest.raises(ValueError, match='cannot read the rule base file'):
        graph.start(1, scenario, tmp_path / 'missing.yaml')


def test_relay_radius_40_m_accepted_60_m_not(graph, tmp_path, rulebase_file):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0), 2: (0.0, 0.0), 3: (0.0, 0.0)}, (20.0, 2.0))
    params_file = REPO / 'config' / 'tactic_decision.yaml'
    graph.start(2, scenario, rulebase_file,
                cli_args=['--ros-args', '--params-file', str(params_file)])
    first = graph.tick(0.5, {2: (0.0, 0.0)})[2]
    assert not first.target_known and math.isnan(first.fuzzy_output)
    assert math.isnan(first.target_position.x) and first.target_id == 0
    graph.wait_packet_subscribers(2)
    graph.packet_pub.publish(_packet(0.5, 1, (60.0, 0.0)))
    graph.packet_pub.publish(_packet(0.5, 2, (40.0, 0.0)))
    assert graph.spin_until(lambda: any(p.relay_id == 2 for p in graph.packets))
    relays = [p for p in graph.packets if p.relay_id == 2]
    assert [(p.seq, p.hops, p.relay_position.x, p.relay_position.y) for p in relays] == [
        (2, 2, 0.0, 0.0)]
    assert relays[0].boot_id == 42 and relays[0].header.stamp == _stamp(0.5)
    decision = graph.tick(1.0, {2: (0.0, 0.0)})[2]
    assert decision.target_known and decision.target_id == 1
    assert (decision.target_position.x, decision.target_position.y) == (20.0, 2.0)
    assert decision.target_stamp == _stamp(0.5)
    assert decision.distance_m == pytest.approx(math.hypot(20.0, 2.0))
    assert decision.capacity == 1 and decision.threat == 0.2 and decision.importance == 0.9
    counters = graph.fresh_counters('/uav2/tactic_decision',
                                    lambda c: c.get('accepted/target_packets') == '1')
    assert counters.get('out_of_range/target_packets') == '1'
    assert not any(k.startswith('rejected/') for k in counters)


def test_three_uav_chain_delivers_through_uav2_exactly_once(graph, tmp_path, rulebase_file):
    positions = {1: (0.0, 0.0), 2: (40.0, 0.0), 3: (80.0, 0.0)}
    scenario = _scenario(tmp_path, positions, (5.0, 0.0))
    for uid in positions:
        graph.start(uid, scenario, rulebase_file)
    for k in range(1, 6):
        graph.tick(0.5 * k, positions, {1: (5.0, 0.0)})
    # No tick, no sensing: UAV1's next counters give the final number of packets it sent.
    sent = int(graph.next_diagnostics('/uav1/tactic_decision')['sent/target_packets'])
    assert sent >= 3

    def copies(relay: int) -> set:
        return {(p.sender_id, p.boot_id, p.seq) for p in graph.packets if p.relay_id == relay}

    assert graph.spin_until(lambda: len(copies(1)) == sent and copies(2) == copies(3) == copies(1))
    originals = copies(1)
    assert {key[0] for key in originals} == {1}
    assert {p.hops for p in graph.packets if p.relay_id == 1} == {0}
    counters = graph.next_diagnostics('/uav3/tactic_decision')
    # Every copy on the channel exists exactly once per (key, relay).
    per_copy = {}
    for p in graph.packets:
        per_copy[(p.seq, p.relay_id)] = per_copy.get((p.seq, p.relay_id), 0) + 1
    assert set(per_copy.values()) == {1}
    assert {p.hops for p in graph.packets if p.relay_id == 3} == {2}
    assert int(counters['accepted/target_packets']) == len(originals)
    assert int(counters['out_of_range/target_packets']) >= len(originals)
    uav3 = graph.answer(3, 2.5)
    assert uav3.target_known and uav3.distance_m == pytest.approx(75.0)
    # UAV1 hears UAV2's relays of its own packets: duplicates, never accepted.
    uav1 = graph.fresh_counters('/uav1/tactic_decision',
                                lambda c: int(c.get('duplicate/target_packets', 0)) >= 1)
    assert 'accepted/target_packets' not in uav1


BAD_PACKETS = {
    'wrong_frame': {'header__frame_id': 'map'},
    'non_finite': {'position__x': math.nan},
    'threat_out_of_range': {'threat': 1.5},
    'importance_out_of_range': {'importance': -0.5},
    'unknown_sender': {'sender_id': 9},
    'unknown_relay': {'relay_id': 8},
    'unknown_target': {'target_id': 4},
    'bad_hops': {'hops': 7},
    'stamp_in_future': {'header__stamp': _stamp(30.0)},
    'stale': {'header__stamp': _stamp(0.0)},
}


def test_each_bad_packet_is_rejected_and_counted(graph, tmp_path, rulebase_file):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0), 2: (0.0, 0.0), 3: (0.0, 0.0)}, (20.0, 2.0))
    graph.start(2, scenario, rulebase_file)
    graph.tick(6.0, {2: (0.0, 0.0)})
    graph.wait_packet_subscribers(2)
    for seq, fields in enumerate(BAD_PACKETS.values(), start=1):
        graph.packet_pub.publish(_packet(6.0, seq, (1.0, 0.0), **fields))
    graph.packet_pub.publish(_packet(6.0, 50, (1.0, 0.0)))   # good
    graph.packet_pub.publish(_packet(6.0, 49, (1.0, 0.0)))   # seq does not increase
    causes = list(BAD_PACKETS) + ['seq_not_increasing']
    counters = graph.fresh_counters(
        '/uav2/tactic_decision',
        lambda c: all(c.get(f'rejected/target_packets/{k}') == '1' for k in causes))
    assert counters['accepted/target_packets'] == '1'
    # The node keeps running and decides on the one good packet.
    decision = graph.tick(6.5, {2: (0.0, 0.0)})[2]
    assert decision.target_known and math.isfinite(decision.fuzzy_output)


def _publish_state(graph: Graph, uav_id: int, mode: int, stamp: Time,
                   blend: float = 0.0) -> None:
    """Publish a latched ControllerState of UAV ``uav_id`` (the harness keeps the publisher)."""
    state = ControllerState(uav_id=uav_id, mode=mode, blend=blend)
    state.header.stamp = stamp
    state.header.frame_id = 'world'
    pub = graph.harness.create_publisher(ControllerState, f'/uav{uav_id}/controller_state',
                                         CONTROLLER_STATE_QOS)
    pub.publish(state)


def _encircler(t_s: float, position: tuple[float, float],
               target: tuple[float, float]) -> TacticDecision:
    """Return UAV1's TacticDecision of t_s: encircling target 1 (capacity 1) since 1 s."""
    return tactic_decision_msg(
        stamp_ns=int(round(t_s * NS)), uav_id=1, tactic=TacticDecision.ENCIRCLEMENT,
        tactic_since_ns=NS, wish=True, position_m=(*position, 1.0), fuzzy_output=0.9,
        target_id=1, threat=0.2, importance=0.9, distance_m=1.0,
        target_position_m=(*target, 0.0), target_velocity_mps=(0.0, 0.0, 0.0),
        target_stamp_ns=int(round(t_s * NS)), encircling_count=1, capacity=1)


def test_capacity_one_gate_latch_and_restart(graph, tmp_path, rulebase_file):
    target = (20.0, 2.0)
    start = {1: (12.0, 2.0), 2: (10.0, 2.0), 3: (8.0, 2.0)}  # d = 8, 10, 12 m
    scenario = _scenario(tmp_path, start, target, max_encirclers=1)
    nodes = {uid: graph.start(uid, scenario, rulebase_file) for uid in start}
    tgt = {1: target}
    graph.tick(0.5, start, tgt)
    out = graph.tick(1.0, start, tgt)
    assert all(m.wish and m.tactic == TacticDecision.FORMATION for m in out.values())
    # The nearest wishing UAV is 5.5 m away: outside the switch distance nobody switches.
    near = {1: (14.5, 2.0), 2: (13.0, 2.0), 3: (8.0, 2.0)}  # d = 5.5, 7, 12 m
    out = graph.tick(1.5, near, tgt)
    assert all(m.tactic == TacticDecision.FORMATION for m in out.values())
    # UAV1 (4 m) and UAV2 (4.5 m) are both inside the gate: only the nearest executes.
    inside = {1: (16.0, 2.0), 2: (15.5, 2.0), 3: (8.0, 2.0)}
    out = graph.tick(2.0, inside, tgt)
    assert out[1].tactic == TacticDecision.ENCIRCLEMENT and out[1].tactic_since == _stamp(2.0)
    assert out[2].tactic == TacticDecision.FORMATION and out[2].wish
    assert out[2].distance_m == pytest.approx(4.5)
    assert out[3].tactic == TacticDecision.FORMATION
    # A nearer newcomer (UAV2 at 1 m) does not displace the latched UAV1.
    closer = {1: (16.0, 2.0), 2: (19.0, 2.0), 3: (8.0, 2.0)}
    for t in (2.5, 3.0):
        out = graph.tick(t, closer, tgt)
        assert out[1].tactic == TacticDecision.ENCIRCLEMENT and out[2].wish
        assert out[2].tactic == TacticDecision.FORMATION and out[3].tactic == 0
        assert out[2].encircling_count == 1 and out[1].encircling_count == 1
    # The controller reports the blend (t_s = 2.0 s, t_sm = 5 s: 0.2 at 3.0 s); UAV1's decision
    # node restarts and must re-latch before its first decision.
    _publish_state(graph, 1, ControllerState.MODE_BLENDING, _stamp(3.0), 0.2)
    graph.stop(nodes[1])
    # The restarted node waits (up to 10 s of wall time) for the controller's latched state.
    graph.start(1, scenario, rulebase_file, relatch_wait_s=10.0)
    for t in (3.5, 4.0):
        out = graph.tick(t, closer, tgt)
        assert out[1].tactic == TacticDecision.ENCIRCLEMENT
        assert out[1].tactic_since == _stamp(2.0)
        assert out[2].tactic == TacticDecision.FORMATION
    restarted = [m for m in graph.tactics[1] if _stamp_s(m.header.stamp) > 3.0]
    assert restarted and all(m.tactic == TacticDecision.ENCIRCLEMENT for m in restarted)


def test_restart_in_formation_then_switch_then_respawn_overlapping(
        graph, tmp_path, rulebase_file):
    # The control case of the re-latch: a controller in formation does not latch anything.
    scenario = _scenario(tmp_path, {1: (17.0, 2.0)}, (20.0, 2.0))
    _publish_state(graph, 1, ControllerState.MODE_FORMATION, _stamp(3.0))
    graph.start(1, scenario, rulebase_file, relatch_wait_s=5.0)
    t = 3.5
    first = graph.tick(t, {1: (17.0, 2.0)}, {1: (20.0, 2.0)})[1]
    assert first.tactic == TacticDecision.FORMATION
    while not first.target_known:  # the target odometry of the first tick may come late
        t += 0.5
        first = graph.tick(t, {1: (17.0, 2.0)}, {1: (20.0, 2.0)})[1]
        assert first.tactic == TacticDecision.FORMATION and t < 5.0
    # Alone, inside the gate and wishing, it switches at the next tick (its previous decision
    # ranks it first).
    t += 0.5
    second = graph.tick(t, {1: (17.0, 2.0)}, {1: (20.0, 2.0)})[1]
    assert second.wish and second.tactic == TacticDecision.ENCIRCLEMENT
    assert second.tactic_since == _stamp(t)
    # A respawned node that starts while the old one still publishes re-latches from the old
    # one's last TacticDecision (transient local), here against a controller state that says
    # FORMATION (its switch is one MPC tick behind).
    old = graph.nodes[-1]
    new = graph.start(1, scenario, rulebase_file, relatch_wait_s=10.0)
    assert graph.spin_until(lambda: new._previous_own is not None)
    graph.stop(old)
    third = graph.tick(t + 0.5, {1: (17.0, 2.0)}, {1: (20.0, 2.0)})[1]
    assert third.tactic == TacticDecision.ENCIRCLEMENT and third.tactic_since == _stamp(t)


@pytest.mark.parametrize('mission_start', [True, False], ids=['mission_start', 'no_start_yet'])
def test_respawn_beside_a_latched_encircler_waits_for_the_peers(
        graph, tmp_path, rulebase_file, mission_start):
    # The soak: UAV1 encircles (capacity 1); UAV2's decision node is respawned 2.4 m from the
    # target, wishing, inside the gate, with its controller in formation. Discovery of UAV1's
    # publisher takes a while: here UAV1's decision appears only after two ticks of odometry.
    # A respawned node (the mission has run for more than two decision periods) must wait for
    # every peer's TacticDecision before its first decision, and then stay in formation; before
    # this rule it decided at once, saw a free target and switched at its second tick. In
    # lockstep sim time is mission time: the rule holds before /mission/start is discovered too
    # (the soak's second run: a respawned node decided before it).
    target = (20.0, 2.0)
    uavs = {1: (19.0, 2.0), 2: (17.6, 2.0)}
    scenario = _scenario(tmp_path, uavs, target, max_encirclers=1)
    if mission_start:
        start = Header(frame_id='world', stamp=_stamp(1.0))
        start_pub = graph.harness.create_publisher(Header, '/mission/start', MISSION_START_QOS)
        start_pub.publish(start)
    _publish_state(graph, 2, ControllerState.MODE_FORMATION, _stamp(2.5))
    node = graph.start(2, scenario, rulebase_file, relatch_wait_s=10.0)
    assert graph.spin_until(lambda: node._controller_state is not None and (
        node._mission_start_ns == NS or not mission_start))
    own = {2: uavs[2]}
    tgt = {1: target}
    early = []
    for t in (3.0, 3.5):  # UAV1 not discovered yet (1 s of wall time per tick)
        early.append(graph.spin_until(
            lambda t=t: graph.answer(2, t) is not None, timeout_s=1.0,
            every=lambda t=t: [graph.publish_odom('/target1/odom', t, target),
                               graph.publish_odom('/uav2/odom', t, own[2])]))
    peer_pub = graph.harness.create_publisher(TacticDecision, '/uav1/tactic', TACTIC_QOS)
    peer_pub.publish(_encircler(3.0, uavs[1], target))
    out = []
    for t in (3.5, 4.0, 4.5, 5.0):
        out.append(graph.tick(t, own, tgt)[2])
        peer_pub.publish(_encircler(t, uavs[1], target))
    assert all(m.target_known and m.wish for m in out[1:]), out
    decided = [(_stamp_s(m.header.stamp), m.tactic) for m in graph.tactics[2]]
    assert all(tactic == TacticDecision.FORMATION for _, tactic in decided), decided
    assert early == [False, False], 'decided before hearing UAV1'
    assert all(m.encircling_count == 1 for m in out[1:]), out


def test_free_running_respawn_waits_for_the_mission_start_and_the_peers(
        graph, tmp_path, rulebase_file):
    # The lab case of the test above (ROS time, decision timer): the respawned node's controller
    # is in formation, so the mission has started; neither /mission/start nor UAV1's decision
    # is discovered for 1.5 s. The node must wait for both (it cannot tell a respawn from a
    # fresh start without the start's stamp), then see UAV1 encircling and stay in formation.
    target = (20.0, 2.0)
    uavs = {1: (19.0, 2.0), 2: (17.6, 2.0)}
    scenario = _scenario(tmp_path, uavs, target, max_encirclers=1)
    clock = graph.harness.get_clock()
    _publish_state(graph, 2, ControllerState.MODE_FORMATION, clock.now().to_msg())
    node = graph.start(2, scenario, rulebase_file, relatch_wait_s=10.0, use_sim_time=False)
    assert graph.spin_until(lambda: node._controller_state is not None)
    peer_pub = None

    def feed() -> None:
        now_s = clock.now().nanoseconds * 1e-9
        graph.publish_odom('/target1/odom', now_s, target)
        graph.publish_odom('/uav2/odom', now_s, uavs[2])
        if peer_pub is not None:
            peer_pub.publish(_encircler(now_s, uavs[1], target))

    graph.spin_until(lambda: False, timeout_s=1.5, every=feed)  # nothing discovered yet
    early = list(graph.tactics[2])
    start = Header(frame_id='world', stamp=_stamp(clock.now().nanoseconds * 1e-9 - 60.0))
    start_pub = graph.harness.create_publisher(Header, '/mission/start', MISSION_START_QOS)
    start_pub.publish(start)
    peer_pub = graph.harness.create_publisher(TacticDecision, '/uav1/tactic', TACTIC_QOS)
    assert graph.spin_until(lambda: len(graph.tactics[2]) >= 5, timeout_s=10.0, every=feed)
    decided = [(m.tactic, m.wish, m.target_known) for m in graph.tactics[2]]
    assert all(tactic == TacticDecision.FORMATION for tactic, _, _ in decided), decided
    assert any(wish and known for _, wish, known in decided), decided
    assert early == [], 'decided before /mission/start and UAV1 were heard'


def test_receive_fault_drops_every_packet_with_probability_one(graph, tmp_path, rulebase_file):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0), 2: (0.0, 0.0), 3: (0.0, 0.0)}, (20.0, 2.0))
    graph.start(2, scenario, rulebase_file, fault_packet_loss_probability=1.0)
    graph.tick(0.5, {2: (0.0, 0.0)})
    graph.wait_packet_subscribers(2)
    for seq in (1, 2, 3):
        graph.packet_pub.publish(_packet(0.5, seq, (1.0, 0.0)))
    counters = graph.fresh_counters('/uav2/tactic_decision',
                                    lambda c: c.get('fault_dropped/target_packets') == '3')
    assert 'accepted/target_packets' not in counters
    assert not graph.tick(1.0, {2: (0.0, 0.0)})[2].target_known


def test_scenario_values_and_parameter_precedence(graph, tmp_path, rulebase_file):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0)}, (20.0, 2.0))
    node = graph.start(1, scenario, rulebase_file, communication_radius_m=12.0, hop_limit=0)
    cfg = node.settings
    assert (cfg.communication_radius_m, cfg.hop_limit) == (12.0, 0)
    assert (cfg.sensing_radius_m, cfg.switch_distance_m, cfg.target_timeout_s) == (
        30.0, 5.0, 5.0)
    assert dict(cfg.sources)['communication_radius_m'] == 'parameter'
    assert dict(cfg.sources)['sensing_radius_m'] == 'scenario'
    assert copy.copy(node.boot_id) > 1_600_000_000 * NS  # system time [ns], not the ROS clock
    assert not cfg.fault.enabled


def test_packet_fault_from_the_scenario_unless_the_parameters_set_one(
        graph, tmp_path, rulebase_file):
    fault = {'kind': 'packet_loss', 'start_s': 30.0, 'duration_s': 20.0, 'uav_ids': [2],
             'values': {'loss_probability': 0.3, 'delay_s': 0.2}}
    scenario = _scenario(tmp_path, {1: (0.0, 0.0), 2: (0.0, 0.0)}, (20.0, 2.0), faults=[fault])
    uav2 = graph.start(2, scenario, rulebase_file, fault_seed=5).settings.fault
    assert (uav2.loss_probability, uav2.delay_s, uav2.start_s, uav2.duration_s, uav2.seed) == (
        0.3, 0.2, 30.0, 20.0, 7)
    assert not graph.start(1, scenario, rulebase_file).settings.fault.enabled  # not UAV1's
    stop(graph)
    own = graph.start(2, scenario, rulebase_file, fault_packet_delay_s=0.5).settings.fault
    assert (own.loss_probability, own.delay_s, own.start_s) == (0.0, 0.5, 0.0)


def stop(graph: Graph) -> None:
    """Stop every decision node of the graph."""
    for node in list(graph.nodes):
        graph.stop(node)


def test_free_running_timer_and_bad_odometry(graph, tmp_path, rulebase_file):
    scenario = _scenario(tmp_path, {1: (17.0, 2.0)}, (20.0, 2.0))
    node = graph.start(1, scenario, rulebase_file, use_sim_time=False)
    clock = node.get_clock()

    calls = [0]

    def publish() -> None:
        # Odometry is depth 1: publish one own sample per spin, every third one bad.
        now = clock.now().nanoseconds * 1e-9
        graph.publish_odom('/target1/odom', now, (20.0, 2.0))
        calls[0] += 1
        if calls[0] % 6 == 2:
            graph.publish_odom('/uav1/odom', now, (math.nan, 2.0))
        elif calls[0] % 6 == 4:
            graph.publish_odom('/uav1/odom', now, (17.0, 2.0), frame_id='map')
        else:
            graph.publish_odom('/uav1/odom', now, (17.0, 2.0))

    # On a ROS-time timer the node decides with the newest data, stamped with its clock.
    assert graph.spin_until(lambda: any(m.target_known for m in graph.tactics[1]), every=publish)
    msg = next(m for m in graph.tactics[1] if m.target_known)
    assert abs(_stamp_s(msg.header.stamp) - clock.now().nanoseconds * 1e-9) < 5.0
    assert msg.distance_m == pytest.approx(3.0) and msg.wish
    counters = graph.fresh_counters(
        '/uav1/tactic_decision',
        lambda c: 'rejected/odom/non_finite' in c and 'rejected/odom/wrong_frame' in c)
    assert int(counters['accepted/odom']) >= 1
    assert all(math.isfinite(m.position.x) for m in graph.tactics[1])


def test_capacity_is_never_exceeded_when_uavs_arrive_together(graph, tmp_path, rulebase_file):
    # Three UAVs close in on the target at 0.25 m per tick, 0.1 m apart: the nearest at the
    # previous tick wins, and never more than one executes.
    target = (20.0, 2.0)

    def at(t_index: int) -> dict[int, tuple[float, float]]:
        return {i: (20.0 - (7.0 + 0.1 * i - 0.25 * t_index), 2.0) for i in (1, 2, 3)}

    scenario = _scenario(tmp_path, at(0), target, max_encirclers=1)
    for uid in (1, 2, 3):
        graph.start(uid, scenario, rulebase_file)
    switched = {}
    for k in range(1, 13):
        out = graph.tick(0.5 * k, at(k), {1: target})
        executing = [i for i, m in out.items() if m.tactic == TacticDecision.ENCIRCLEMENT]
        assert len(executing) <= 1, (k, executing)
        for i in executing:
            switched.setdefault(i, k)
    assert list(switched) == [1]
    assert graph.answer(1, 0.5 * switched[1]).distance_m <= 5.0


def test_lockstep_tick_waits_for_a_target_that_has_just_appeared(graph, tmp_path, rulebase_file):
    # The sim publishes a target only once it has appeared. A node whose own odometry of the
    # appearance tick comes first must wait for the target's sample of that tick (paper_lab:
    # otherwise the UAVs rank on different data and the farther one can win the capacity rule).
    target = (20.0, 2.0)
    uavs = {1: (15.0, 2.0)}
    scenario = _scenario(tmp_path, uavs, target)
    data = yaml.safe_load(scenario.read_text())
    data['targets'][0]['appear_s'] = 1.0
    scenario.write_text(yaml.safe_dump(data))
    graph.start(1, scenario, rulebase_file)
    before = graph.tick(0.5, uavs)[1]
    assert not before.target_known
    assert not graph.spin_until(lambda: graph.answer(1, 1.0) is not None, timeout_s=1.0,
                                every=lambda: graph.publish_odom('/uav1/odom', 1.0, uavs[1]))
    after = graph.tick(1.0, uavs, {1: target})[1]
    assert after.target_known and after.target_id == 1
    assert abs(after.distance_m - 5.0) < 1e-9
