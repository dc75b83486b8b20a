"""
Tests of the ``sim`` node: topics and rates, the lockstep start, determinism, faults, free running.

The sim runs in-process in a thread of its own (``SimNode.run``, the production loop) with a
private rclpy Context; scripted controllers and decision nodes (answering each tick on their
own odometry, as GRAPH.md asks) and a recorder run on an executor in the test thread. One test
starts the installed executable as a subprocess. Every wait is a bounded spin.
"""

from collections.abc import Callable, Iterator
import contextlib
import math
import os
from pathlib import Path
import signal
import subprocess
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from qball_driver.sim_node import main, parse_point_stamped, parse_stamp_ns, SimNode
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header
from uav_tactics_control.ros_common import (
    CLOCK_QOS, DIAGNOSTICS_QOS, MISSION_START_QOS, ODOM_QOS, SETPOINT_QOS, TACTIC_QOS)
from uav_tactics_msgs.msg import TacticDecision
import yaml

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / 'config' / 'scenarios' / 'paper_sim.yaml'
SIM_YAML = ROOT / 'config' / 'sim.yaml'
NS = 1_000_000_000
TICK_NS = 20_000_000
ODOM_TIMEOUT_NS = 100_000_000  # the controllers' odom_timeout_s (sim dropout_answer_after_s)
# Keep every sample the sim sends (best effort, so compatible with its depth-1 publishers).
RECORD_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT)


def stamp_ns(stamp: object) -> int:
    return stamp.sec * NS + stamp.nanosec  # type: ignore[attr-defined]


def write_scenario(tmp_path: Path, **changes: object) -> Path:
    """Write paper_sim with a second, late and moving target, plus ``changes``."""
    data = yaml.safe_load(PAPER.read_text(encoding='utf-8'))
    data['targets'].append({'id': 2, 'position_m': [10.0, -3.0], 'velocity_mps': [0.0, -0.5],
                            'appear_s': 1.0, 'threat': 0.5, 'importance': 0.5})
    data['decision']['rulebase'] = 'config/rulebase.yaml'
    data.update(changes)
    path = tmp_path / 'scenario.yaml'
    path.write_text(yaml.safe_dump(data), encoding='utf-8')
    return path


def policy_pursuit(uid: int, t_ns: int, odom: Odometry) -> tuple[float, float, float]:
    """Answer with a set-point that depends on the odometry (closed loop) and on time."""
    p = odom.pose.pose.position
    t = t_ns / NS
    return (p.x + 0.4 + 0.1 * uid, p.y + 0.3 * math.sin(t + uid), 1.0 + 0.1 * math.cos(t))


class ScriptedUav:
    """
    A scripted controller and decision node of one UAV that answer on their own odometry.

    Like mpc_controller (GRAPH.md), the controller also answers a tick of /clock once its own
    odometry is more than ODOM_TIMEOUT_NS older than the tick (a dropout), holding its last
    setpoint; ``clock_answered`` lists those ticks.
    """

    def __init__(self, context: Context, uid: int,
                 policy: Callable[[int, int, Odometry], tuple[float, float, float] | None] | None,
                 decision: bool = True, decision_every_ns: int = 500_000_000,
                 controller: bool = True, clock: bool = True) -> None:
        self.uid = uid
        self.policy = policy
        self.decision_every_ns = decision_every_ns
        self.controller = None
        if controller:
            self.controller = Node('mpc_controller', namespace=f'/uav{uid}', context=context)
            self.setpoint_pub = self.controller.create_publisher(
                PointStamped, 'setpoint', SETPOINT_QOS)
            self.controller.create_subscription(Odometry, 'odom', self._on_odom, ODOM_QOS)
            if clock:
                self.controller.create_subscription(Clock, '/clock', self._on_clock, CLOCK_QOS)
        self.answered: list[int] = []
        self.clock_answered: list[int] = []
        self._last_odom_ns: int | None = None
        self._last_answer: tuple[float, float, float] | None = None
        self.decided: list[int] = []
        self.decider = None
        if decision:
            self.decider = Node('tactic_decision', namespace=f'/uav{uid}', context=context)
            self.tactic_pub = self.decider.create_publisher(TacticDecision, 'tactic', TACTIC_QOS)
            self.decider.create_subscription(Odometry, 'odom', self._on_decision_odom, ODOM_QOS)
        self._msg = PointStamped()
        self._msg.header.frame_id = 'world'
        self._tactic = TacticDecision()
        self._tactic.uav_id = uid

    @property
    def nodes(self) -> list[Node]:
        return [n for n in (self.controller, self.decider) if n is not None]

    def _on_odom(self, odom: Odometry) -> None:
        t = stamp_ns(odom.header.stamp)
        if self.answered and self.answered[-1] == t:
            return  # a re-publication of a tick already answered
        self.answered.append(t)
        self._last_odom_ns = t
        if self.clock_answered and self.clock_answered[-1] == t:
            return  # answered stale from the clock already (its odometry came too late)
        answer = None if self.policy is None else self.policy(self.uid, t, odom)
        self._publish(t, answer)

    def _on_clock(self, msg: Clock) -> None:
        t = stamp_ns(msg.clock)
        last = self._last_odom_ns
        if last is None or t - last <= ODOM_TIMEOUT_NS or t <= last or (
                self.clock_answered and self.clock_answered[-1] >= t):
            return
        self.clock_answered.append(t)
        self._publish(t, self._last_answer)  # the failsafe hold

    def _publish(self, t_ns: int, answer: tuple[float, float, float] | None) -> None:
        if answer is None:
            return
        self._last_answer = answer
        self._msg.header.stamp.sec, self._msg.header.stamp.nanosec = divmod(t_ns, NS)
        self._msg.point.x, self._msg.point.y, self._msg.point.z = answer
        self.setpoint_pub.publish(self._msg)

    def _on_decision_odom(self, odom: Odometry) -> None:
        t = stamp_ns(odom.header.stamp)
        if t % self.decision_every_ns or (self.decided and self.decided[-1] == t):
            return
        self.decided.append(t)
        self._tactic.header.stamp = odom.header.stamp
        self.tactic_pub.publish(self._tactic)


class Recorder:
    """A node named ``recorder`` that keeps the raw bytes of what the sim publishes."""

    def __init__(self, context: Context, uav_ids: tuple[int, ...],
                 target_ids: tuple[int, ...], setpoints: bool = True) -> None:
        self.node = Node('recorder', context=context)
        self.raw: dict[str, list[bytes]] = {}
        topics = [f'/uav{u}/odom' for u in uav_ids] + [f'/target{j}/odom' for j in target_ids]
        for topic in topics:
            self._subscribe(Odometry, topic, RECORD_QOS)
        self._subscribe(Clock, '/clock', RECORD_QOS)
        self._subscribe(Header, '/mission/start', MISSION_START_QOS)
        self._uav_ids = uav_ids
        if setpoints:
            self.subscribe_setpoints()
        self.diagnostics: list[DiagnosticArray] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                      DIAGNOSTICS_QOS)

    def subscribe_setpoints(self) -> None:
        """Subscribe to every UAV's setpoint (the last subscriptions the sim waits for)."""
        for u in self._uav_ids:
            self._subscribe(PointStamped, f'/uav{u}/setpoint', RECORD_QOS)

    def _subscribe(self, msg_type: type, topic: str, qos: QoSProfile) -> None:
        store = self.raw.setdefault(topic, [])
        self.node.create_subscription(msg_type, topic, store.append, qos, raw=True)

    def stamps(self, topic: str) -> list[int]:
        return [parse_stamp_ns(b) or 0 for b in self.raw.get(topic, [])]

    def clock_ns(self) -> list[int]:
        return [parse_stamp_ns(b) or 0 for b in self.raw.get('/clock', [])]

    def by_stamp(self, topic: str) -> dict[int, bytes]:
        out: dict[int, bytes] = {}
        for b in self.raw.get(topic, []):
            stamp = parse_stamp_ns(b) or 0
            assert out.setdefault(stamp, b) == b  # re-publications are identical
        return out

    def has_all(self, t_ns: int) -> bool:
        """Return True when every recorded topic has a sample stamped ``t_ns`` (or later)."""
        return all(
            (max(self.stamps(topic)) if self.raw[topic] else -1) >= t_ns
            for topic in self.raw if topic.endswith('/odom') or topic == '/clock')

    def sim_counters(self) -> dict[str, str]:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.hardware_id == 'sim':
                    return {kv.key: kv.value for kv in status.values}
        return {}


@pytest.fixture
def ros_context() -> Iterator[Context]:
    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.shutdown(context=context)


class Harness:
    """The executor of the test thread, the nodes to destroy, and the sim thread."""

    def __init__(self, context: Context) -> None:
        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes: list[Node] = []
        self.sims: list[tuple[SimNode, SingleThreadedExecutor, threading.Thread]] = []

    def add(self, *nodes: Node) -> None:
        for node in nodes:
            self.nodes.append(node)
            self.executor.add_node(node)

    def start_sim(self, scenario: Path, **params: object) -> SimNode:
        overrides = [Parameter('scenario_file', value=str(scenario))]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        sim = SimNode(context=self.context, parameter_overrides=overrides)
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(sim)
        thread = threading.Thread(target=sim.run, args=(executor,), daemon=True)
        self.sims.append((sim, executor, thread))
        thread.start()
        return sim

    def add_sim(self, scenario: Path, **params: object) -> SimNode:
        """Create a sim that the test thread's executor runs (no run(): the composable path)."""
        overrides = [Parameter('scenario_file', value=str(scenario))]
        overrides += [Parameter(k, value=v) for k, v in params.items()]
        sim = SimNode(context=self.context, parameter_overrides=overrides)
        self.add(sim)
        return sim

    def spin_until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return condition()

    def spin_for(self, duration_s: float) -> None:
        """Spin for a bounded time while asserting that something does NOT happen."""
        self.spin_until(lambda: False, duration_s)

    def close(self) -> None:
        for sim, executor, thread in self.sims:
            sim.stop()
            thread.join(timeout=10.0)
            executor.shutdown(timeout_sec=1.0)
            sim.destroy_node()
        self.sims.clear()
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()


@pytest.fixture
def harness(ros_context: Context) -> Iterator[Harness]:
    h = Harness(ros_context)
    try:
        yield h
    finally:
        h.close()
        h.executor.shutdown(timeout_sec=1.0)


def scripted(h: Harness, uav_ids: tuple[int, ...] = (1, 2, 3), decision: bool = True,
             policy: Callable[[int, int, Odometry], tuple[float, float, float]] | None = (
                 policy_pursuit)) -> list[ScriptedUav]:
    uavs = [ScriptedUav(h.context, uid, policy, decision=decision) for uid in uav_ids]
    for u in uavs:
        h.add(*u.nodes)
    return uavs


# ---------------------------------------------------------------------------------------------
def test_raw_point_stamped_parser_matches_the_serializer() -> None:
    for frame in ('world', '', 'w', 'motive_frame_long_name', 'uav1/base'):
        msg = PointStamped()
        msg.header.frame_id = frame
        msg.header.stamp.sec = 123
        msg.header.stamp.nanosec = 456_789
        msg.point.x, msg.point.y, msg.point.z = 1.5, -2.25, float('nan')
        stamp, got_frame, x, y, z = parse_point_stamped(serialize_message(msg))  # type: ignore
        assert (stamp, got_frame, x, y) == (123 * NS + 456_789, frame, 1.5, -2.25)
        assert math.isnan(z)
    assert parse_point_stamped(b'\x00\x01\x00\x00\x01') is None
    assert parse_point_stamped(serialize_message(msg)[:30]) is None


def test_every_sim_yaml_key_is_a_declared_parameter_of_the_right_type(
        ros_context: Context) -> None:
    values = yaml.safe_load(SIM_YAML.read_text(encoding='utf-8'))['/**']['ros__parameters']
    sim = SimNode(context=ros_context,
                  parameter_overrides=[Parameter('scenario_file', value=str(PAPER))])
    try:
        for key, value in values.items():
            assert sim.has_parameter(key), key
            declared = sim.get_parameter(key).value
            assert type(declared) is type(value), (key, declared, value)
    finally:
        sim.destroy_node()


def test_holds_at_zero_until_matched_then_publishes_every_topic_at_its_rate(
        harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path)
    h = harness
    watcher = Node('watcher', context=h.context)
    h.add(watcher)
    clock: list[int] = []
    odom_seen: list[int] = []
    starts: list[Header] = []
    watcher.create_subscription(Clock, '/clock', lambda m: clock.append(stamp_ns(m.clock)),
                                RECORD_QOS)
    watcher.create_subscription(Odometry, '/uav1/odom', lambda m: odom_seen.append(1),
                                RECORD_QOS)
    watcher.create_subscription(Header, '/mission/start', starts.append, MISSION_START_QOS)
    uavs = [ScriptedUav(h.context, uid, policy_pursuit, decision=False) for uid in (1, 2, 3)]
    for u in uavs:
        h.add(*u.nodes)
    sim = h.start_sim(scenario, duration_s=2.0, expect_recorder=True)
    h.spin_for(0.6)  # controllers only: the decision nodes and the recorder are missing
    assert sim.phase == 'matching' and not starts and not odom_seen
    assert len(clock) >= 10 and set(clock) == {0}
    deciders = []
    for u in uavs:
        decider = ScriptedUav(h.context, u.uid, None, decision=True, controller=False)
        h.add(*decider.nodes)
        deciders.append(decider)
    h.spin_for(0.4)  # still no recorder
    assert sim.phase == 'matching' and not starts and not odom_seen
    recorder = Recorder(h.context, (1, 2, 3), (1, 2), setpoints=False)
    h.add(recorder.node)
    # The recorder node exists and records odometry, but not the setpoints yet: a mission
    # started now would lose the first setpoints from the bag.
    h.spin_for(0.4)
    assert sim.phase == 'matching' and not starts and not odom_seen
    recorder.subscribe_setpoints()
    assert h.spin_until(lambda: sim.done, 60.0)
    assert h.spin_until(lambda: recorder.sim_counters().get('tick') == '100', 5.0)
    assert h.spin_until(lambda: recorder.has_all(2 * NS), 5.0)
    assert h.spin_until(lambda: all(u.answered[-1] == 2 * NS for u in uavs + deciders
                                    if u.controller is not None), 5.0)
    assert h.spin_until(lambda: all(d.decided[-1] == 2 * NS for d in deciders), 5.0)

    assert len(starts) == 1 and stamp_ns(starts[0].stamp) == 0
    assert starts[0].frame_id == 'world'
    ticks = [k * TICK_NS for k in range(101)]  # 2 s at 50 Hz, t_0 .. t_100
    for uid in (1, 2, 3):
        topic = f'/uav{uid}/odom'
        stamps = recorder.stamps(topic)
        assert sorted(set(stamps)) == ticks, topic
        assert stamps == sorted(stamps), topic  # in order, re-publications adjacent
        msg = deserialize_message(recorder.raw[topic][-1], Odometry)
        assert (msg.header.frame_id, msg.child_frame_id) == ('world', f'uav{uid}/base_link')
        assert msg.pose.pose.orientation.w == 1.0
        assert msg.twist.twist.linear.x > 0.0  # it follows the scripted setpoints
        # Every tick was answered once by its controller, stamped like the odometry.
        assert uavs[uid - 1].answered[:101] == ticks
        assert deciders[uid - 1].decided[:5] == [0, 500_000_000, 1_000_000_000,
                                                 1_500_000_000, 2_000_000_000]
    assert sorted(set(recorder.stamps('/target1/odom'))) == ticks
    assert sorted(set(recorder.stamps('/target2/odom'))) == ticks[50:]  # appears at 1.0 s
    late = deserialize_message(recorder.by_stamp('/target2/odom')[2 * NS], Odometry)
    assert (late.pose.pose.position.x, late.pose.pose.position.y) == (10.0, -3.5)
    assert late.twist.twist.linear.y == -0.5 and late.child_frame_id == 'target2/base_link'
    clocks = recorder.clock_ns()
    assert clocks == sorted(clocks) and sorted(set(clocks)) == ticks
    counters = recorder.sim_counters()
    for uid in (1, 2, 3):
        assert counters[f'accepted//uav{uid}/setpoint'] == '100'
    assert not [k for k in counters if k.startswith('rejected/')]
    assert counters['sim_time_s'] == '2.000' and counters['phase'] == 'done'


def run_recorded(h: Harness, scenario: Path, uavs: list[ScriptedUav] | None = None,
                 **params: object) -> Recorder:
    uavs = scripted(h) if uavs is None else uavs
    recorder = Recorder(h.context, (1, 2, 3), (1,))
    h.add(recorder.node)
    sim = h.start_sim(scenario, expect_recorder=True, **params)
    assert h.spin_until(lambda: sim.done, 60.0)
    assert h.spin_until(lambda: len(recorder.sim_counters()) > 0, 5.0)
    assert h.spin_until(lambda: recorder.has_all(sim.world.stamp_ns()), 5.0)
    assert all(len(u.answered) > 0 for u in uavs)
    return recorder


def test_lockstep_runs_are_identical_bit_for_bit(harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(
        tmp_path, plant={'measurement_noise': [0.02, 0.05], 'disturbance_rms_mps2': 0.2},
        faults=[{'kind': 'latency', 'start_s': 0.5, 'duration_s': 0.5, 'uav_ids': [3],
                 'values': {'latency_s': 0.06}}])
    runs = []
    for _ in range(2):
        recorder = run_recorded(harness, scenario, duration_s=2.0)
        runs.append({u: recorder.by_stamp(f'/uav{u}/odom') for u in (1, 2, 3)})
        harness.close()
    first, second = runs
    for uid in (1, 2, 3):
        assert len(first[uid]) == 101
        assert first[uid] == second[uid], f'UAV {uid} differs'
    start = deserialize_message(first[1][0], Odometry).pose.pose.position
    end = deserialize_message(first[1][2 * NS], Odometry).pose.pose.position
    assert end.x - start.x > 0.2  # the trajectory is not trivial


def test_a_plain_executor_runs_the_same_lockstep_mission(harness: Harness,
                                                         tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path, plant={'measurement_noise': [0.02, 0.05]})
    h = harness
    fast = run_recorded(h, scenario, duration_s=1.0)
    reference = {u: fast.by_stamp(f'/uav{u}/odom') for u in (1, 2, 3)}
    h.close()
    scripted(h)
    recorder = Recorder(h.context, (1, 2, 3), (1,))
    h.add(recorder.node)
    sim = h.add_sim(scenario, duration_s=1.0, expect_recorder=True)
    assert h.spin_until(lambda: sim.done, 60.0)
    assert h.spin_until(lambda: recorder.has_all(NS), 5.0)
    for uid in (1, 2, 3):
        assert recorder.by_stamp(f'/uav{uid}/odom') == reference[uid]
    h.close()
    scripted(h, policy=None)
    recorder = Recorder(h.context, (1, 2, 3), (1,))
    h.add(recorder.node)
    sim = h.add_sim(scenario, duration_s=0.5, lockstep=False, speed=2.0)
    assert h.spin_until(lambda: sim.done, 60.0)
    assert h.spin_until(lambda: recorder.has_all(NS // 2), 5.0)
    running = [c for c in recorder.clock_ns() if c > 0]
    assert running == sorted(set(running)) and running[-1] == NS // 2


def test_mocap_dropout_withholds_odometry_and_never_stalls_lockstep(
        harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path, faults=[
        {'kind': 'mocap_dropout', 'start_s': 0.5, 'duration_s': 0.5, 'uav_ids': [2]}])
    uavs = scripted(harness)
    recorder = run_recorded(harness, scenario, uavs, duration_s=2.0)
    ticks = [k * TICK_NS for k in range(101)]
    assert sorted(set(recorder.stamps('/uav1/odom'))) == ticks
    assert sorted(set(recorder.stamps('/uav3/odom'))) == ticks
    assert sorted(set(recorder.stamps('/uav2/odom'))) == ticks[:25] + ticks[50:]
    # Last odometry at t_24: from t_30 on (0.12 s > 0.1 s) every tick of the dropout was
    # waited for and answered from the clock; t_50 (back) from the odometry.
    assert uavs[1].clock_answered == ticks[30:50]
    assert uavs[0].clock_answered == uavs[2].clock_answered == []
    assert harness.sims[-1][0].counters.get('dropout_answers_missed') == 0


def test_all_mocap_lost_paces_the_failsafe_ticks_by_their_answers(
        harness: Harness, tmp_path: Path) -> None:
    # Every UAV dropped out: the sim still publishes /clock and waits for the stale answers
    # from t_30 on, so the failsafe tick is fixed by the stamps. When the odometry returns
    # (t_50) /clock = t_50 is held back until every controller answered it from its odometry:
    # none answers t_50 stale from a clock that overtook its odometry. Twice, the same.
    scenario = write_scenario(tmp_path, faults=[
        {'kind': 'mocap_dropout', 'start_s': 0.5, 'duration_s': 0.5, 'uav_ids': []}])
    ticks = [k * TICK_NS for k in range(76)]
    runs = []
    for _ in range(2):
        uavs = scripted(harness)
        recorder = run_recorded(harness, scenario, uavs, duration_s=1.5)
        assert harness.spin_until(lambda: all(u.answered[-1] == ticks[-1] for u in uavs), 5.0)
        for u in uavs:
            assert u.clock_answered == ticks[30:50], u.uid
            assert u.answered[:25] == ticks[:25] and u.answered[25:51] == ticks[50:], u.uid
        counters = harness.sims[-1][0].counters
        assert counters.get('dropout_answers_missed') == counters.get('clock_hold_timeouts') == 0
        assert sorted(set(recorder.clock_ns())) == ticks  # every tick's clock, held or not
        runs.append({u: recorder.by_stamp(f'/uav{u}/odom') for u in (1, 2, 3)})
        harness.close()
    assert runs[0] == runs[1]


def test_a_dropped_out_controller_that_never_answers_is_given_up(
        harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path, faults=[
        {'kind': 'mocap_dropout', 'start_s': 0.2, 'duration_s': 0.3, 'uav_ids': [3]}])
    h = harness
    uavs = scripted(h, uav_ids=(1, 2))
    silent = ScriptedUav(h.context, 3, policy_pursuit, clock=False)  # never answers a dropout
    h.add(*silent.nodes)
    run_recorded(h, scenario, uavs + [silent], duration_s=1.0,
                 dropout_answer_wait_s=0.3)
    assert silent.clock_answered == []
    # Waited for once at t_15 (0.30 s - 0.18 s > 0.1 s), then not during the rest of it.
    assert h.sims[-1][0].counters.get('dropout_answers_missed') == 1
    assert h.spin_until(lambda: silent.answered[-1] == NS, 5.0)


def test_pose_noise_and_wind_appear_on_the_odometry(harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path, faults=[
        {'kind': 'pose_noise', 'start_s': 0.0, 'uav_ids': [1],
         'values': {'position_std_m': 0.05}}])
    h = harness
    scripted(h, policy=None)  # nobody commands: every UAV holds its initial position
    recorder = Recorder(h.context, (1, 2, 3), ())
    h.add(recorder.node)
    wind = '[{kind: wind, start_s: 0.0, uav_ids: [3], values: {mean_mps2: [0.0, 0.5]}}]'
    sim = h.start_sim(scenario, duration_s=2.0, lockstep=False, speed=4.0, expect_recorder=True,
                      faults=wind)  # a fault given by parameter, on top of the scenario's
    assert h.spin_until(lambda: sim.done, 60.0)
    assert h.spin_until(lambda: recorder.has_all(2 * NS), 5.0)

    def positions(uid: int) -> np.ndarray:
        msgs = [deserialize_message(b, Odometry) for b in
                recorder.by_stamp(f'/uav{uid}/odom').values()]
        return np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for m in msgs])

    noisy, quiet, windy = positions(1), positions(2), positions(3)
    assert len(noisy) >= 80
    assert np.std(noisy[:, 0] - 0.0) == pytest.approx(0.05, rel=0.3)
    assert np.all(quiet == [0.0, 0.0])
    # y'' = -a y - b y' + k u + w from rest: it moves along +y only.
    assert windy[-1, 1] > -2.0 + 0.2 and np.all(windy[:, 0] == 0.0)


def test_free_running_never_waits(harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path)
    h = harness
    uavs = scripted(h, policy=None)  # controllers and decision nodes that never answer
    recorder = Recorder(h.context, (1, 2, 3), (1,))
    h.add(recorder.node)
    sim = h.start_sim(scenario, duration_s=1.0, lockstep=False, speed=5.0)
    assert h.spin_until(lambda: sim.done, 60.0)
    assert h.spin_until(lambda: len(recorder.sim_counters()) > 0, 5.0)
    assert h.spin_until(lambda: recorder.has_all(NS), 5.0)
    clocks = recorder.clock_ns()
    running = [c for c in clocks if c > 0]
    # Free running never re-publishes: each tick once, in order, on the tick grid.
    assert running == sorted(set(running)) and all(c % TICK_NS == 0 for c in clocks)
    assert running[-1] == NS and len(running) >= 40  # best effort: allow a few losses
    assert all(u.answered for u in uavs)  # they saw odometry, and never answered
    counters = recorder.sim_counters()
    assert 'accepted//uav1/setpoint' not in counters and counters['tick'] == '50'


def test_an_absent_controller_freezes_time_and_a_new_one_resumes_it(
        harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path)
    h = harness
    scripted(h, uav_ids=(1, 2))

    def until_tick_10(uid: int, t_ns: int, odom: Odometry) -> tuple[float, float, float] | None:
        return policy_pursuit(uid, t_ns, odom) if t_ns < 10 * TICK_NS else None

    failing = ScriptedUav(h.context, 3, until_tick_10)
    h.add(*failing.nodes)
    recorder = Recorder(h.context, (1, 2, 3), (1,))
    h.add(recorder.node)
    sim = h.start_sim(scenario, duration_s=1.0, absent_warning_s=0.2)
    assert h.spin_until(lambda: sim.world.k == 10, 30.0)
    republished = sim.counters.get('republications')
    h.spin_for(0.8)  # the controller of UAV3 never answers t_10: sim time is frozen
    assert sim.world.k == 10 and not sim.done
    assert sim.counters.get('republications') >= republished + 3  # every 10-250 ms
    assert sim._absent() == ['setpoint of UAV 3 from /uav3/mpc_controller']
    assert failing.answered.count(10 * TICK_NS) == 1  # it saw the tick once; then duplicates
    h.executor.remove_node(failing.controller)
    h.nodes.remove(failing.controller)
    failing.controller.destroy_node()  # type: ignore[union-attr]
    # A "respawned" controller joins at once: it gets the re-published t_10 and answers it.
    respawned = ScriptedUav(h.context, 3, policy_pursuit, decision=False)
    h.add(*respawned.nodes)
    assert h.spin_until(lambda: sim.done, 30.0)
    assert h.spin_until(lambda: respawned.answered[-1] == NS, 5.0)
    assert respawned.answered[0] == 10 * TICK_NS
    # t_10 was re-published R times: the first time only what was still waited for (UAV3's
    # odometry and the clock), then everything.
    assert h.spin_until(lambda: recorder.has_all(NS), 5.0)
    t10 = 10 * TICK_NS
    sent = recorder.stamps('/uav3/odom').count(t10)
    assert sent >= 4 and recorder.clock_ns().count(t10) == sent
    assert recorder.stamps('/uav1/odom').count(t10) == sent - 1
    assert recorder.stamps('/target1/odom').count(t10) == sent - 1


def test_bad_setpoints_are_rejected_and_counted(harness: Harness, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path)
    h = harness
    scripted(h, uav_ids=(2, 3))
    manual = ScriptedUav(h.context, 1, None)
    h.add(*manual.nodes)
    sim = h.start_sim(scenario, duration_s=1.0)
    pub = manual.setpoint_pub
    rejected = '/uav1/setpoint'

    def send(t_ns: int, frame: str = 'world', x: float = 0.0) -> None:
        msg = PointStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, NS)
        msg.header.frame_id = frame
        msg.point.x, msg.point.y, msg.point.z = x, 2.0, 1.0
        pub.publish(msg)

    def answer(k: int, bad: dict | None, counter: str) -> None:
        assert h.spin_until(lambda: k * TICK_NS in manual.answered, 10.0)
        if bad is not None:
            send(**bad)
            assert h.spin_until(lambda: sim.counters.get(counter) == 1, 10.0), counter
        send(k * TICK_NS)

    answer(0, {'t_ns': 0, 'frame': 'motive'}, f'rejected/{rejected}/wrong_frame')
    answer(1, {'t_ns': TICK_NS, 'x': float('nan')}, f'rejected/{rejected}/non_finite')
    answer(2, {'t_ns': TICK_NS}, f'rejected/{rejected}/stale_stamp')
    answer(3, {'t_ns': 9 * TICK_NS}, f'rejected/{rejected}/future_stamp')
    assert h.spin_until(lambda: 4 * TICK_NS in manual.answered, 10.0)
    send(4 * TICK_NS, x=1000.0)  # outside the arena: applied clamped
    assert h.spin_until(lambda: sim.world.k == 5, 10.0)
    assert sim.counters.get(f'out_of_range/{rejected}') == 1
    assert sim.world.held_setpoint(0)[0] == 100.0
    assert sim.counters.get(f'accepted/{rejected}') == 5


def test_dropped_out_uav_gets_its_newest_setpoint_with_any_stamp(
        ros_context: Context, tmp_path: Path) -> None:
    scenario = write_scenario(tmp_path, faults=[
        {'kind': 'mocap_dropout', 'start_s': 0.0, 'duration_s': 1.0, 'uav_ids': [2]}])
    sim = SimNode(context=ros_context, parameter_overrides=[
        Parameter('scenario_file', value=str(scenario))])
    try:
        sim._start()  # white box: the mission starts without peers; tick 0 is being waited for
        assert sim.world.uav_visible().tolist() == [True, False, True]
        late = PointStamped()
        late.header.frame_id = 'world'
        late.point.x, late.point.y, late.point.z = 3.0, 0.5, 1.5
        sim._on_setpoint(1, serialize_message(late))  # stamp 0 == t_0: accepted, not awaited
        assert sim.world.held_setpoint(1) == (3.0, 0.5, 1.5)
        assert sim.counters.get('accepted//uav2/setpoint') == 1 and sim.world.k == 0
        for uid in (1, 3):  # the visible UAVs' answers (and decisions) complete tick 0
            msg = PointStamped()
            msg.header.frame_id = 'world'
            msg.point.y = 2.0 if uid == 1 else -2.0
            sim._on_setpoint(uid - 1, serialize_message(msg))
            tactic = TacticDecision()
            sim._on_tactic(uid - 1, serialize_message(tactic))
        assert sim.world.k == 1
    finally:
        sim.destroy_node()


@contextlib.contextmanager
def process(cmd: list[str]) -> Iterator[subprocess.Popen]:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=dict(os.environ))
    try:
        yield proc
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5.0)
        if proc.stdout is not None:
            proc.stdout.close()


def sim_executable() -> str:
    exe = ROOT / 'install' / 'lib' / 'qball_driver' / 'sim'
    if not exe.exists():
        pytest.skip('the workspace is not built (scripts/setup)')
    return str(exe)


def test_executable_runs_the_mission_and_exits_zero(harness: Harness) -> None:
    h = harness
    uavs = scripted(h, decision=False)
    recorder = Recorder(h.context, (1, 2, 3), (1,))
    h.add(recorder.node)
    cmd = [sim_executable(), '--ros-args', '-r', '__node:=sim', '--params-file', str(SIM_YAML),
           '-p', f'scenario_file:={PAPER}', '-p', 'duration_s:=1.0',
           '-p', 'expect_decision_nodes:=false']
    with process(cmd) as proc:
        assert h.spin_until(lambda: proc.poll() is not None, 60.0), 'the sim did not end'
        output = proc.stdout.read() if proc.stdout else ''
        assert proc.returncode == 0, output
    assert 'mission ended at t = 1.000 s' in output
    assert h.spin_until(lambda: NS in recorder.clock_ns(), 5.0)
    assert h.spin_until(lambda: all(u.answered[-1] == NS for u in uavs), 5.0)
    assert all(u.answered[:51] == [k * TICK_NS for k in range(51)] for u in uavs)


def test_main_refuses_an_invalid_scenario(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / 'bad.yaml'
    bad.write_text('format_version: 1\nname: bad\n', encoding='utf-8')
    assert main(['sim', '--ros-args', '-p', f'scenario_file:={bad}']) == 2
    err = capsys.readouterr().err
    assert 'invalid configuration' in err and "missing key 'duration_s'" in err
    assert main(['sim', '--ros-args', '-p', f'scenario_file:={PAPER}',
                 '-p', "faults:='[{kind: wind, values: {gust: 1.0}}]'"]) == 2  # a YAML string
    assert "unknown value 'gust'" in capsys.readouterr().err
