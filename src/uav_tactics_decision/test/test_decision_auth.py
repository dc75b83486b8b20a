"""
Node tests of authenticated target packets (issue 7 item 3): real rclpy graphs, private Context.

A harness node stands in for the sim (lockstep odometry of decision ticks, re-published until
every decision node answered) and for an attacker on the lab's DDS domain: it publishes forged,
tampered, replayed and unsigned TargetPacket copies and reads /target_packets and /diagnostics.
"""

import dataclasses
import os
from pathlib import Path
import signal
import subprocess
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
from uav_tactics_control.ros_common import (
    DIAGNOSTICS_QOS, ODOM_QOS, TACTIC_QOS, TARGET_PACKETS_QOS)
from uav_tactics_decision import auth
from uav_tactics_decision.conversions import packet_from_msg, packet_to_msg
from uav_tactics_decision.decision_node import TacticDecisionNode
from uav_tactics_decision.fuzzy import N_RULES, RULE_LABELS
from uav_tactics_decision.packet_auth import PacketAuthenticator, relay_fields, sensed_fields
from uav_tactics_decision.packets import Packet
from uav_tactics_decision.rulebase import RuleBase, save_rulebase
from uav_tactics_msgs.msg import TacticDecision, TargetPacket
import yaml

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[3]
PAPER_SIM = REPO / 'config' / 'scenarios' / 'paper_sim.yaml'
NS = 1_000_000_000
TIMEOUT_S = 10.0
KEY = 'target_packets'


def _stamp(t_s: float) -> Time:
    ns = int(round(t_s * NS))
    return Time(sec=ns // NS, nanosec=ns % NS)


@pytest.fixture
def rulebase_file(tmp_path: Path) -> Path:
    q = np.zeros((N_RULES, 2))
    for rule, (threat, importance, _distance) in enumerate(RULE_LABELS):
        if threat == 'SS' and importance == 'LL':
            q[rule, 1] = 1.0
    path = tmp_path / 'rulebase.yaml'
    save_rulebase(RuleBase.from_q_table(q, seed=1, training_scenario={'test': True}), path)
    return path


@pytest.fixture
def keys(tmp_path: Path) -> Path:
    path = tmp_path / 'keys.yaml'
    auth.make_key_file(path, [1, 2, 3, 4])
    return path


def _scenario(tmp_path: Path, uavs: dict[int, tuple[float, float]],
              target_m: tuple[float, float]) -> Path:
    data = yaml.safe_load(PAPER_SIM.read_text())
    data['uavs'] = [{'id': i, 'initial_m': list(p), 'slot_m': [0.0, -1.7 * (i - 1)]}
                    for i, p in uavs.items()]
    data['targets'] = [{'id': 1, 'position_m': list(target_m), 'threat': 0.2,
                        'importance': 0.9, 'max_encirclers': 1}]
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
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.odom_pubs: dict[str, object] = {}
        self.packet_pub = self.harness.create_publisher(TargetPacket, '/target_packets',
                                                        TARGET_PACKETS_QOS)
        self.subs = [
            self.harness.create_subscription(TargetPacket, '/target_packets',
                                             self.packets.append, TARGET_PACKETS_QOS),
            self.harness.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                             DIAGNOSTICS_QOS)]

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

    def start(self, uav_id: int, scenario: Path, rulebase: Path,
              **params: object) -> TacticDecisionNode:
        overrides = [Parameter('use_sim_time', value=True), Parameter('uav_id', value=uav_id),
                     Parameter('scenario_file', value=str(scenario)),
                     Parameter('rulebase_file', value=str(rulebase)),
                     Parameter('relatch_wait_s', value=0.2),
                     Parameter('lockstep_wait_s', value=5.0)]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        node = TacticDecisionNode(context=self.context, namespace=f'/uav{uav_id}',
                                  parameter_overrides=overrides)
        self.nodes.append(node)
        self.executor.add_node(node)
        self.tactics[uav_id] = []
        self.subs.append(self.harness.create_subscription(
            TacticDecision, f'/uav{uav_id}/tactic', self.tactics[uav_id].append, TACTIC_QOS))
        return node

    def close(self) -> None:
        for node in reversed(self.nodes):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.remove_node(self.harness)
        self.harness.destroy_node()
        self.executor.shutdown()

    def spin_until(self, condition, timeout_s: float = TIMEOUT_S, every=None) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if every is not None:
                every()
            self.executor.spin_once(timeout_sec=0.02)
            if condition():
                return True
        return False

    def publish_odom(self, topic: str, t_s: float, xy: tuple[float, float]) -> None:
        if topic not in self.odom_pubs:
            self.odom_pubs[topic] = self.harness.create_publisher(Odometry, topic, ODOM_QOS)
        msg = Odometry()
        msg.header.stamp = _stamp(t_s)
        msg.header.frame_id = 'world'
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(xy[0]), float(xy[1])
        msg.pose.pose.position.z = 1.0
        self.odom_pubs[topic].publish(msg)

    def answer(self, uav_id: int, t_s: float) -> TacticDecision | None:
        for msg in reversed(self.tactics.get(uav_id, [])):
            if msg.header.stamp == _stamp(t_s):
                return msg
        return None

    def tick(self, t_s: float, uavs: dict[int, tuple[float, float]],
             targets: dict[int, tuple[float, float]] | None = None) -> dict:
        def publish() -> None:
            for tid, xy in (targets or {}).items():
                self.publish_odom(f'/target{tid}/odom', t_s, xy)
            for uid, xy in uavs.items():
                self.publish_odom(f'/uav{uid}/odom', t_s, xy)

        assert self.spin_until(lambda: all(self.answer(i, t_s) for i in uavs), every=publish), \
            f'no TacticDecision stamped {t_s} from {list(uavs)}'
        return {i: self.answer(i, t_s) for i in uavs}

    def counters(self, name: str, condition) -> dict[str, str]:
        ok = self.spin_until(lambda: condition(self.diagnostics.get(name, {})))
        values = self.diagnostics.get(name, {})
        assert ok, f'diagnostics of {name} never satisfied the condition: {values}'
        return values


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


def _own_packet(ring: auth.KeyRing, seq: int, t_s: float,
                relay_position: tuple[float, float] = (10.0, 0.0)) -> Packet:
    """Return UAV1's signed own copy (hops 0) of target 1 at (20, 2), boot 42."""
    packet = Packet(sender_id=1, boot_id=42, seq=seq, relay_id=1, hops=0, target_id=1,
                    stamp_ns=int(round(t_s * NS)), position_m=(20.0, 2.0, 0.0),
                    velocity_mps=(0.0, 0.0, 0.0),
                    relay_position_m=(relay_position[0], relay_position[1], 1.0),
                    threat=0.2, importance=0.9)
    return PacketAuthenticator(ring, 1).sign(packet)


def _relay(ring: auth.KeyRing, packet: Packet, relay_id: int,
           position: tuple[float, float]) -> Packet:
    """Return the honest relay of ``packet`` by ``relay_id`` at ``position``."""
    return packet.relayed(relay_id, (position[0], position[1], 1.0),
                          PacketAuthenticator(ring, relay_id).relay_tag)


def _authentic(ring: auth.KeyRing, msg: TargetPacket) -> bool:
    packet = packet_from_msg(msg)
    return (auth.verify_sender(ring, sensed_fields(packet), packet.key_id, packet.tag) is None
            and auth.verify_relay(ring, relay_fields(packet), packet.tag,
                                  packet.relay_tag) is None)


def test_signed_packet_relayed_through_two_hops_is_accepted(graph, tmp_path, rulebase_file,
                                                            keys):
    positions = {1: (0.0, 0.0), 2: (40.0, 0.0), 3: (80.0, 0.0)}  # UAV3: 80 m from UAV1
    scenario = _scenario(tmp_path, positions, (5.0, 0.0))
    for uid in positions:
        node = graph.start(uid, scenario, rulebase_file, require_authentication=True,
                           packet_keys_file=str(keys))
        assert node.authentication_mode == 'required'
    for k in range(1, 6):
        graph.tick(0.5 * k, positions, {1: (5.0, 0.0)})
    ring = auth.load_keys(keys)
    assert graph.spin_until(lambda: any(p.relay_id == 3 for p in graph.packets))
    hops = {(p.relay_id, p.hops) for p in graph.packets}
    assert hops == {(1, 0), (2, 1), (3, 2)}, hops
    # Every copy on the channel carries UAV1's key id and tag and its own relay's valid tag.
    assert all(p.key_id == 'uav1' and len(p.tag) == 32 for p in graph.packets)
    assert all(_authentic(ring, p) for p in graph.packets)
    assert len({bytes(p.relay_tag) for p in graph.packets if p.seq == 1}) == 3
    uav3 = graph.answer(3, 2.5)
    assert uav3.target_known and uav3.distance_m == pytest.approx(75.0)
    counters = graph.counters('/uav3/tactic_decision',
                              lambda c: int(c.get(f'accepted/{KEY}', 0)) >= 3)
    assert int(counters[f'out_of_range/{KEY}']) >= 3  # UAV1's own copies: out of UAV3's range
    assert counters['authentication'] == 'required'
    assert not any(k.startswith('rejected/') for k in counters), counters


def test_forged_relayed_replayed_unsigned_and_stale_packets_are_rejected(
        graph, tmp_path, rulebase_file, keys):
    scenario = _scenario(tmp_path, {i: (0.0, 0.0) for i in (1, 2, 3, 4)}, (20.0, 2.0))
    graph.start(2, scenario, rulebase_file, require_authentication=True,
                packet_keys_file=str(keys))
    graph.tick(6.0, {2: (0.0, 0.0)})
    assert graph.spin_until(lambda: graph.packet_pub.get_subscription_count() >= 2)
    ring = auth.load_keys(keys)
    attacker = auth.make_key_file(tmp_path / 'attacker.yaml', [1, 2, 3])
    good = _own_packet(ring, 1, 6.0)
    # A forged packet (the attacker's own keys), and a genuine one with a moved target.
    forged = _own_packet(attacker, 2, 6.0)
    tampered = dataclasses.replace(_own_packet(ring, 3, 6.0), position_m=(12.0, 2.0, 0.0))
    # Forged relay copies: UAV3's genuine copy is 100 m away (out of range); moving its
    # relay_position into range, or lowering the hops of a two-hop copy, breaks its relay tag.
    far = _relay(ring, _own_packet(ring, 4, 6.0, (150.0, 0.0)), 3, (100.0, 0.0))
    moved = dataclasses.replace(far, relay_position_m=(10.0, 0.0, 1.0))
    two_hops = _relay(ring, _relay(ring, _own_packet(ring, 5, 6.0), 3, (10.0, 0.0)), 4,
                      (10.0, 0.0))
    lowered = dataclasses.replace(two_hops, hops=1)
    unsigned = dataclasses.replace(_own_packet(ring, 6, 6.0), key_id='', tag=b'', relay_tag=b'')
    stale = _own_packet(ring, 7, 0.5)  # genuine, but 5.5 s old: outside the stamp window
    sent = [good, good, forged, tampered, far, moved, lowered, unsigned, stale]
    for packet in sent:
        graph.packet_pub.publish(packet_to_msg(packet))
    expected = {'replayed': 1, 'bad_tag': 2, 'bad_relay_tag': 2, 'unsigned': 1, 'stale': 1}
    counters = graph.counters(
        '/uav2/tactic_decision',
        lambda c: all(c.get(f'rejected/{KEY}/{k}') == str(n) for k, n in expected.items()))
    assert counters[f'accepted/{KEY}'] == '1' and counters[f'out_of_range/{KEY}'] == '1'
    assert {k for k in counters if k.startswith('rejected/')} == {
        f'rejected/{KEY}/{k}' for k in expected}
    assert graph.spin_until(lambda: any(p.relay_id == 2 for p in graph.packets))
    relays = [p for p in graph.packets if p.relay_id == 2]
    assert [(p.seq, p.hops) for p in relays] == [(1, 1)]  # only the good one is relayed
    assert _authentic(ring, relays[0])
    decision = graph.tick(6.5, {2: (0.0, 0.0)})[2]
    assert decision.target_known and decision.target_position.x == 20.0


def test_key_file_given_but_not_required_accepts_unsigned_and_checks_tags(
        graph, tmp_path, rulebase_file, keys):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0), 2: (0.0, 0.0)}, (20.0, 2.0))
    node = graph.start(2, scenario, rulebase_file, packet_keys_file=str(keys))
    assert node.authentication_mode == 'sign_and_check_tagged'
    graph.tick(6.0, {2: (0.0, 0.0)})
    assert graph.spin_until(lambda: graph.packet_pub.get_subscription_count() >= 2)
    ring = auth.load_keys(keys)
    unsigned = dataclasses.replace(_own_packet(ring, 1, 6.0), key_id='', tag=b'', relay_tag=b'')
    tampered = dataclasses.replace(_own_packet(ring, 2, 6.0), threat=0.5)
    graph.packet_pub.publish(packet_to_msg(unsigned))
    graph.packet_pub.publish(packet_to_msg(tampered))
    counters = graph.counters('/uav2/tactic_decision',
                              lambda c: c.get(f'rejected/{KEY}/bad_tag') == '1'
                              and c.get(f'unsigned_accepted/{KEY}') == '1')
    assert counters[f'accepted/{KEY}'] == '1'


def test_bad_key_configuration_refuses_to_start(graph, tmp_path, rulebase_file, keys):
    scenario = _scenario(tmp_path, {1: (0.0, 0.0), 2: (0.0, 0.0)}, (20.0, 2.0))
    with pytest.raises(auth.AuthError, match='packet_keys_file is empty'):
        graph.start(2, scenario, rulebase_file, require_authentication=True)
    with pytest.raises(auth.AuthError, match='cannot read the key file'):
        graph.start(2, scenario, rulebase_file, require_authentication=True,
                    packet_keys_file=str(tmp_path / 'missing.yaml'))
    os.chmod(keys, 0o644)
    with pytest.raises(auth.AuthError, match='owner only'):
        graph.start(2, scenario, rulebase_file, require_authentication=True,
                    packet_keys_file=str(keys))
    only1 = tmp_path / 'only1.yaml'
    auth.make_key_file(only1, [1])
    with pytest.raises(auth.AuthError, match='no key uav2'):
        graph.start(2, scenario, rulebase_file, packet_keys_file=str(only1))
    assert graph.nodes == []


def test_executable_refuses_to_start_with_one_line(tmp_path, rulebase_file):
    exe = REPO / 'install' / 'lib' / 'uav_tactics_decision' / 'tactic_decision'
    if not exe.exists():
        pytest.skip('workspace not built (scripts/setup)')
    scenario = _scenario(tmp_path, {1: (0.0, 0.0)}, (20.0, 2.0))
    proc = subprocess.Popen(
        [str(exe), '--ros-args', '-p', f'scenario_file:={scenario}',
         '-p', f'rulebase_file:={rulebase_file}', '-p', 'require_authentication:=true',
         '-p', f'packet_keys_file:={tmp_path / "nokeys.yaml"}'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == [f'tactic_decision: {tmp_path / "nokeys.yaml"}: cannot read the key file: '
                     'No such file or directory'], err
