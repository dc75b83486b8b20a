"""
Node tests of mpc_controller: a real rclpy graph in-process with a private Context (issue 3).

A stand-in node plays the lockstep sim (GRAPH.md) and the decision nodes: it publishes /clock,
the odometry of a tiny plant (the identified model, exact ZOH at the inner-loop rate) driven by
the controller's setpoints, scripted TacticDecisions and /mission/start, and waits for the
controller's setpoint of every tick (bounded spin loops, never a blind sleep).
"""

from collections.abc import Iterator
import math
from pathlib import Path
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Empty, Header
from std_srvs.srv import Trigger
from uav_tactics_control import conversions
from uav_tactics_control.model import PlantModel
from uav_tactics_control.mpc_node import MpcControllerNode
from uav_tactics_control.ros_common import (CLOCK_QOS, CONTROLLER_STATE_QOS, DIAGNOSTICS_QOS,
                                            EMERGENCY_STOP_QOS, MISSION_START_QOS, ODOM_QOS,
                                            SETPOINT_QOS, TACTIC_QOS)
from uav_tactics_msgs.msg import ControllerState, TacticDecision
import yaml

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[3]
RATE_HZ = 50.0
TICK_NS = 20_000_000
MPC_EVERY = 25
UAV = 2  # the controller under test; UAV 1 (the chain head) is scripted
TARGET = (1.6, 0.3)
SWITCH_S = 2.0
WAIT_S = 5.0  # bound of every wait for the controller (wall time)

SCENARIO = {
    'format_version': 1,
    'name': 'node_test',
    'description': 'mpc_controller node test: 2 UAVs, 0.5 s hover, target near UAV2',
    'duration_s': 60.0,
    'model': 'R1',
    'timing': {'mpc_dt_s': 0.5, 'inner_rate_hz': RATE_HZ, 'sim_rate_hz': 100.0,
               'decision_dt_s': 0.5},
    'formation': {'topology': 'chain', 'altitude_m': 1.0, 'max_speed_mps': 0.5,
                  'path': {'start_m': [0.0, 2.0],
                           'legs': [{'duration_s': 0.5, 'velocity_mps': [0.0, 0.0]},
                                    {'duration_s': 1000.0, 'velocity_mps': [0.2, 0.0]}]}},
    'uavs': [{'id': 1, 'initial_m': [0.0, 2.0], 'slot_m': [0.0, 0.0]},
             {'id': 2, 'initial_m': [0.0, 0.3], 'slot_m': [0.0, -1.7]}],
    'targets': [{'id': 1, 'position_m': list(TARGET), 'threat': 0.2, 'importance': 0.9}],
    'decision': {'target_timeout_s': 5.0},
    'arena': {'x_m': [-20.0, 50.0], 'y_m': [-20.0, 20.0], 'z_m': [0.0, 3.0]},
    'setpoint_box': {'x_m': [-20.0, 50.0], 'y_m': [-20.0, 20.0], 'z_m': [0.0, 2.8]},
}
BOX = ((-20.0, 50.0), (-20.0, 20.0), (0.0, 2.8))


def _time(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class StandIn(Node):
    """The lockstep sim and the decision nodes of UAV1 and UAV2, scripted."""

    def __init__(self, context: Context, switch_s: float | None = SWITCH_S) -> None:
        super().__init__('stand_in', context=context)
        self.model = PlantModel.from_config('R1', ROOT / 'config' / 'models.yaml')
        self.switch_s = switch_s
        self.k = 0
        self.state = np.array([[0.0, 0.3, 0.0, 0.0]])  # UAV2: x, y, vx, vy
        self.z = 1.0
        self.setpoint = np.array([0.0, 0.3, 1.0])
        self.setpoints: dict[int, list[tuple[float, float, float]]] = {}
        self.states: list[ControllerState] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.publish_own_odom = True
        self.publish_own_tactic = True
        self.clock_pub = self.create_publisher(Clock, '/clock', CLOCK_QOS)
        self.odom_pubs = {i: self.create_publisher(Odometry, f'/uav{i}/odom', ODOM_QOS)
                          for i in (1, 2)}
        self.tactic_pubs = {i: self.create_publisher(TacticDecision, f'/uav{i}/tactic',
                                                     TACTIC_QOS) for i in (1, 2)}
        self.start_pub = self.create_publisher(Header, '/mission/start', MISSION_START_QOS)
        self.estop_pub = self.create_publisher(Empty, '/emergency_stop', EMERGENCY_STOP_QOS)
        self.create_subscription(PointStamped, f'/uav{UAV}/setpoint', self._on_setpoint,
                                 SETPOINT_QOS)
        self.create_subscription(ControllerState, f'/uav{UAV}/controller_state',
                                 self.states.append, CONTROLLER_STATE_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                 DIAGNOSTICS_QOS)
        self.land_client = self.create_client(Trigger, f'/uav{UAV}/land')

    def _on_setpoint(self, msg: PointStamped) -> None:
        p = msg.point
        self.setpoints.setdefault(_ns(msg.header.stamp), []).append((p.x, p.y, p.z))

    @property
    def t_ns(self) -> int:
        return self.k * TICK_NS

    def odometry(self, uav: int) -> Odometry:
        msg = Odometry()
        msg.header.stamp = _time(self.t_ns)
        msg.header.frame_id = 'world'
        msg.child_frame_id = f'uav{uav}/base_link'
        msg.pose.pose.orientation.w = 1.0
        if uav == 1:  # the chain head flies its slot exactly
            t = self.k / RATE_HZ
            msg.pose.pose.position.x = 0.2 * max(t - 0.5, 0.0)
            msg.pose.pose.position.y = 2.0
            msg.twist.twist.linear.x = 0.2 if t >= 0.5 else 0.0
        else:
            x, y, vx, vy = self.state[0]
            msg.pose.pose.position.x = float(x)
            msg.pose.pose.position.y = float(y)
            msg.twist.twist.linear.x = float(vx)
            msg.twist.twist.linear.y = float(vy)
        msg.pose.pose.position.z = self.z if uav == UAV else 1.0
        return msg

    def tactic(self, uav: int) -> TacticDecision:
        t_s = self.k / RATE_HZ
        msg = TacticDecision()
        msg.header.stamp = _time(self.t_ns)
        msg.header.frame_id = 'world'
        msg.uav_id = uav
        encircle = uav == UAV and self.switch_s is not None and t_s >= self.switch_s
        msg.tactic = TacticDecision.ENCIRCLEMENT if encircle else TacticDecision.FORMATION
        msg.tactic_since = _time(int(round(self.switch_s * 1e9)) if encircle else 0)
        odom = self.odometry(uav).pose.pose.position
        msg.position.x, msg.position.y = odom.x, odom.y
        msg.target_known = True
        msg.target_id = 1
        msg.target_position.x, msg.target_position.y = TARGET
        msg.target_stamp = msg.header.stamp
        msg.threat, msg.importance = 0.2, 0.9
        msg.distance_m = math.hypot(odom.x - TARGET[0], odom.y - TARGET[1])
        msg.fuzzy_output = 0.9
        msg.wish = True
        return msg

    def publish_tick(self) -> None:
        """Publish the odometry (and on decision ticks the tactics) of tick k, then /clock."""
        for uav in (1, 2):
            if uav != UAV or self.publish_own_odom:
                self.odom_pubs[uav].publish(self.odometry(uav))
        if self.k % MPC_EVERY == 0:
            for uav in (1, 2):
                if uav != UAV or self.publish_own_tactic:
                    self.tactic_pubs[uav].publish(self.tactic(uav))
        self.clock_pub.publish(Clock(clock=_time(self.t_ns)))

    def integrate(self) -> None:
        """Advance the plant from t_k to t_(k+1) holding the setpoint answered for t_k."""
        answer = self.setpoints.get(self.t_ns)
        if answer:
            self.setpoint = np.array(answer[-1])
        dt = 1.0 / RATE_HZ
        self.state = self.model.step(self.state, self.setpoint[None, :2], dt)
        self.z = float(self.model.step_altitude(self.z, self.setpoint[2], dt))
        self.k += 1


class Graph:
    """The executor, the stand-in and the controller under test; stops everything on close."""

    def __init__(self, context: Context, scenario_file: Path, **overrides: object) -> None:
        self.context = context
        self.scenario_file = scenario_file
        self.overrides = overrides
        self.executor = SingleThreadedExecutor(context=context)
        self.stand_in = StandIn(context, overrides.pop('switch_s', SWITCH_S))
        self.executor.add_node(self.stand_in)
        self.controller: MpcControllerNode | None = None
        self.start_controller()

    def start_controller(self) -> None:
        params = [Parameter('uav_id', value=UAV),
                  Parameter('scenario_file', value=str(self.scenario_file)),
                  Parameter('use_sim_time', value=True), Parameter('lockstep', value=True),
                  Parameter('blend_time_s', value=1.0)]
        params += [Parameter(k, value=v) for k, v in self.overrides.items()]
        self.controller = MpcControllerNode(context=self.context, namespace=f'/uav{UAV}',
                                            parameter_overrides=params)
        self.executor.add_node(self.controller)

    def kill_controller(self) -> None:
        if self.controller is not None:
            self.executor.remove_node(self.controller)
            self.controller.destroy_node()
            self.controller = None

    def close(self) -> None:
        self.kill_controller()
        self.executor.remove_node(self.stand_in)
        self.stand_in.destroy_node()
        self.executor.shutdown()

    def spin_until(self, condition, timeout_s: float = WAIT_S, republish: bool = True) -> bool:
        """Spin until ``condition()``; re-publish the tick every ~10 ms as the sim does."""
        wall = rclpy.clock.Clock()
        deadline = wall.now().nanoseconds + int(timeout_s * 1e9)
        last = wall.now().nanoseconds
        while not condition():
            now = wall.now().nanoseconds
            if now > deadline:
                return False
            if republish and now - last > 10_000_000:
                self.stand_in.publish_tick()
                last = now
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def wait_matched(self) -> None:
        s = self.stand_in
        ok = self.spin_until(lambda: s.odom_pubs[UAV].get_subscription_count() >= 1
                             and s.count_publishers(f'/uav{UAV}/setpoint') >= 1, republish=False)
        assert ok, 'the controller did not match /uav2/odom and /uav2/setpoint'

    def start(self) -> None:
        """Wait for the matches, publish the mission start stamped 0, answer tick 0."""
        self.wait_matched()
        self.stand_in.start_pub.publish(Header(stamp=_time(0), frame_id='world'))
        self.stand_in.publish_tick()
        assert self.spin_until(lambda: 0 in self.stand_in.setpoints), 'tick 0 not answered'

    def step(self, expect_answer: bool = True) -> None:
        """Integrate, publish tick k+1 and wait for its setpoint (when one is expected)."""
        s = self.stand_in
        s.integrate()
        s.publish_tick()
        if expect_answer:
            t_ns = s.t_ns
            assert self.spin_until(lambda: t_ns in s.setpoints), f'tick {s.k} not answered'
        else:
            for _ in range(3):
                self.executor.spin_once(timeout_sec=0.0)

    def run_until(self, t_s: float) -> None:
        while self.stand_in.k < int(round(t_s * RATE_HZ)):
            self.step()


@pytest.fixture
def context() -> Iterator[Context]:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.shutdown(context=ctx)


@pytest.fixture
def scenario_file(tmp_path: Path) -> Path:
    path = tmp_path / 'node_test.yaml'
    path.write_text(yaml.safe_dump(SCENARIO), encoding='utf-8')
    return path


@pytest.fixture
def graph(context: Context, scenario_file: Path, request: pytest.FixtureRequest
          ) -> Iterator[Graph]:
    overrides = getattr(request, 'param', {})
    g = Graph(context, scenario_file, **dict(overrides))
    try:
        yield g
    finally:
        g.close()


def _modes(states: list[ControllerState]) -> list[int]:
    out: list[int] = []
    for s in states:
        if not out or out[-1] != s.mode:
            out.append(s.mode)
    return out


def _max_step_per_window(setpoints: dict[int, list[tuple[float, float, float]]],
                         window_ns: int = 100_000_000) -> float:
    """Return the largest setpoint displacement between two stamps at most ``window_ns`` apart."""
    items = sorted((t, sp[-1]) for t, sp in setpoints.items())
    worst = 0.0
    for i, (t_i, p_i) in enumerate(items):
        for t_j, p_j in items[i + 1:]:
            if t_j - t_i > window_ns:
                break
            worst = max(worst, math.dist(p_i, p_j))
    return worst


def _assert_valid_setpoints(setpoints: dict[int, list[tuple[float, float, float]]]) -> None:
    for stamp, answers in setpoints.items():
        for p in answers:
            assert all(math.isfinite(v) for v in p), f'non-finite setpoint at {stamp}: {p}'
            for v, (lo, hi) in zip(p, BOX):
                assert lo - 1e-9 <= v <= hi + 1e-9, f'setpoint outside the box at {stamp}: {p}'


@pytest.mark.parametrize('graph', [{'force_solver_failure': 2,
                                    'force_solver_failure_from': 3}], indirect=True)
def test_mission_modes_peers_restart_and_stale_odometry(graph: Graph) -> None:
    s = graph.stand_in
    graph.start()
    # Formation: UAV2 follows UAV1 (its chain predecessor) and subscribes to its odometry only.
    graph.run_until(1.5)
    assert s.odom_pubs[1].get_subscription_count() == 1, 'no /uav1/odom subscription in formation'
    topics = {sub.topic_name for sub in graph.controller.subscriptions}
    assert {t for t in topics if t.endswith('/odom')} == {'/uav1/odom', '/uav2/odom'}
    assert {'/uav1/tactic', '/uav2/tactic'} <= topics and '/target_packets' not in topics
    # Through the switch at 2 s and the 1 s blend into the encirclement.
    graph.run_until(4.0)
    modes = _modes(s.states)
    assert modes[:4] == [ControllerState.MODE_HOVER, ControllerState.MODE_FORMATION,
                         ControllerState.MODE_BLENDING, ControllerState.MODE_ENCIRCLEMENT], modes
    assert s.odom_pubs[1].get_subscription_count() == 0, 'still subscribed to /uav1/odom'
    topics = {sub.topic_name for sub in graph.controller.subscriptions}
    assert {t for t in topics if t.endswith('/odom')} == {'/uav2/odom'}
    # The forced solver failures (the 4th and 5th MPC ticks, t = 1.5 s and 2.0 s) are transient.
    failed = [m for m in s.states if m.reason == ControllerState.REASON_SOLVER_FAILED]
    assert failed and all(m.mode == ControllerState.MODE_FORMATION and not m.solver_ok
                          for m in failed)
    enc = [m for m in s.states if m.mode == ControllerState.MODE_ENCIRCLEMENT]
    assert all(math.isfinite(m.radius_m) and math.isfinite(m.cost) and m.cost >= 0.0
               and math.isnan(m.separation_error_m) for m in enc)
    form = [m for m in s.states if m.mode == ControllerState.MODE_FORMATION and m.solver_ok]
    assert form and all(math.isnan(m.radius_m) and m.reference_uav_id == 1 for m in form)
    # A ControllerState at every MPC tick (and more on mode changes).
    mpc_ticks = {k * MPC_EVERY * TICK_NS for k in range(s.k // MPC_EVERY + 1)}
    assert graph.spin_until(lambda: mpc_ticks <= {_ns(m.header.stamp) for m in s.states},
                            republish=False), \
        f'no ControllerState at {sorted(mpc_ticks - {_ns(m.header.stamp) for m in s.states})}'
    # Every tick answered exactly once, so far.
    assert sorted(s.setpoints) == [k * TICK_NS for k in range(s.k + 1)]
    assert all(len(v) == 1 for v in s.setpoints.values())

    # Kill the controller mid-encirclement and start a new one: it resumes without a jump.
    # Its decision node's latched TacticDecision reaches it late (slow discovery, as between
    # processes): it must wait for it rather than start in FORMATION.
    graph.kill_controller()
    n_states = len(s.states)
    s.destroy_publisher(s.tactic_pubs[UAV])
    graph.overrides = {}
    graph.start_controller()
    s.integrate()
    s.publish_tick()
    t_ns = s.t_ns
    assert graph.spin_until(lambda: s.odom_pubs[UAV].get_subscription_count() >= 1)
    assert not graph.spin_until(lambda: t_ns in s.setpoints, timeout_s=0.3), \
        'answered before the tactic of its decision node arrived'
    s.tactic_pubs[UAV] = s.create_publisher(TacticDecision, f'/uav{UAV}/tactic', TACTIC_QOS)
    last_decision = s.k - s.k % MPC_EVERY
    s.k, k = last_decision, s.k  # the latched decision of the last decision tick
    s.tactic_pubs[UAV].publish(s.tactic(UAV))
    s.k = k
    assert graph.spin_until(lambda: t_ns in s.setpoints), 'the new controller did not answer'
    graph.run_until(5.0)
    assert graph.spin_until(lambda: len(s.states) > n_states + 2, republish=False)
    resumed = [m.mode for m in s.states[n_states:]]
    assert resumed and all(m == ControllerState.MODE_ENCIRCLEMENT for m in resumed), resumed

    # Stale own odometry: FAILSAFE within one inner-loop tick of the timeout (0.1 s) ...
    last_odom_ns = s.t_ns
    s.publish_own_odom = False
    for _ in range(int(0.1 * RATE_HZ)):
        graph.step(expect_answer=False)
    graph.step()  # t_last + 0.12 s: one tick after the timeout, answered from the clock
    assert graph.spin_until(lambda: any(m.mode == ControllerState.MODE_FAILSAFE
                                        for m in s.states), republish=False), \
        'no FAILSAFE after the odometry timeout'
    stale = [m for m in s.states if m.mode == ControllerState.MODE_FAILSAFE]
    assert stale[0].reason == ControllerState.REASON_ODOM_STALE
    assert _ns(stale[0].header.stamp) - last_odom_ns <= 100_000_000 + TICK_NS
    hold = s.setpoints[s.t_ns][-1]
    for _ in range(5):
        graph.step()
        assert math.dist(s.setpoints[s.t_ns][-1], hold) < 0.2  # holding (rate limited)
    # ... and fresh odometry ends it: at its first tick, or at the next one when the clock of
    # that tick was taken before its odometry (DDS does not order the two topics).
    n_states = len(s.states)
    s.publish_own_odom = True
    fresh_ns = s.t_ns + TICK_NS
    graph.step()
    graph.step()
    assert graph.spin_until(lambda: s.states[-1].mode != ControllerState.MODE_FAILSAFE,
                            republish=False), s.states[n_states:]
    assert s.states[-1].mode == ControllerState.MODE_ENCIRCLEMENT
    assert _ns(s.states[-1].header.stamp) <= fresh_ns + TICK_NS
    graph.run_until(6.0)
    _assert_valid_setpoints(s.setpoints)
    assert _max_step_per_window(s.setpoints) <= 0.5


@pytest.mark.parametrize('graph', [{'emergency_descent_mps': 1.0}], indirect=True)
def test_emergency_stop_descends_in_place_and_stays(graph: Graph) -> None:
    s = graph.stand_in
    graph.start()
    graph.run_until(1.5)
    s.estop_pub.publish(Empty())
    assert graph.spin_until(lambda: graph.controller.count_publishers('/emergency_stop') >= 1,
                            republish=False)
    stop_ns = s.t_ns
    for _ in range(3):  # taken at the next tick (the stop may reach the node after its odometry)
        graph.step()
        if graph.spin_until(lambda: s.states[-1].mode == ControllerState.MODE_FAILSAFE,
                            timeout_s=0.2, republish=False):
            break
    assert s.states[-1].reason == ControllerState.REASON_EMERGENCY_STOP
    graph.run_until(1.5 + 1.5)  # 1 m at 1 m/s, and some more
    after = [m for m in s.states if _ns(m.header.stamp) > stop_ns]
    assert after and all(m.mode == ControllerState.MODE_FAILSAFE
                         and m.reason == ControllerState.REASON_EMERGENCY_STOP for m in after)
    stop_ns = min(_ns(m.header.stamp) for m in after)
    path = [s.setpoints[t][-1] for t in sorted(s.setpoints) if t >= stop_ns]
    # In place: the hold setpoint of the position at the stop (reached within the rate limit).
    assert all(math.dist(p[:2], path[-1][:2]) < 0.5 for p in path), 'not in place'
    assert all(math.dist(p[:2], path[-1][:2]) < 1e-9 for p in path[25:]), 'moved horizontally'
    z = [p[2] for p in path]
    assert all(b <= a + 1e-12 for a, b in zip(z, z[1:])) and z[-1] == pytest.approx(0.0)
    # land is refused while the emergency stop holds.
    assert s.land_client.wait_for_service(timeout_sec=WAIT_S)
    future = s.land_client.call_async(Trigger.Request())
    assert graph.spin_until(future.done, republish=False)
    assert not future.result().success
    _assert_valid_setpoints(s.setpoints)


@pytest.mark.parametrize('graph', [{'land_descent_mps': 1.0}], indirect=True)
def test_land_service_lands_in_place(graph: Graph) -> None:
    s = graph.stand_in
    graph.start()
    graph.run_until(1.5)
    assert s.land_client.wait_for_service(timeout_sec=WAIT_S)
    future = s.land_client.call_async(Trigger.Request())
    assert graph.spin_until(future.done, republish=False)
    assert future.result().success
    land_ns = s.t_ns
    reasons = []
    for _ in range(int(8.0 * RATE_HZ)):
        graph.step()
        reasons = [m.reason for m in s.states if _ns(m.header.stamp) > land_ns]
        if reasons and reasons[-1] == ControllerState.REASON_LANDED:
            break
    assert ControllerState.REASON_LANDING in reasons
    assert reasons[-1] == ControllerState.REASON_LANDED, 'not landed after 8 s'
    assert s.states[-1].mode == ControllerState.MODE_FAILSAFE
    assert s.z <= 0.1
    path = [s.setpoints[t][-1] for t in sorted(s.setpoints) if t > land_ns]
    assert max(math.dist(p[:2], path[-1][:2]) for p in path) < 0.5, 'not in place'
    assert max(math.dist(p[:2], path[-1][:2]) for p in path[25:]) < 1e-9, 'moved horizontally'
    z = [p[2] for p in path]
    assert all(b <= a + 1e-12 for a, b in zip(z, z[1:])) and z[-1] == pytest.approx(0.0)
    for _ in range(10):  # it stays landed
        graph.step()
    assert s.states[-1].reason == ControllerState.REASON_LANDED
    _assert_valid_setpoints(s.setpoints)


def test_bad_odometry_rejected_and_counted(graph: Graph) -> None:
    s = graph.stand_in
    graph.start()
    graph.run_until(1.5)
    bad = {'non_finite': lambda m: setattr(m.pose.pose.position, 'x', float('nan')),
           'frame_id': lambda m: setattr(m.header, 'frame_id', 'map'),
           'child_frame_id': lambda m: setattr(m, 'child_frame_id', 'uav9/base_link'),
           'stamp_future': lambda m: setattr(m.header, 'stamp', _time(s.t_ns + 5 * 10**9)),
           'stamp_too_old': lambda m: setattr(m.header, 'stamp', _time(s.t_ns - 14 * 10**8)),
           'bad_quaternion': lambda m: setattr(m.pose.pose.orientation, 'w', 0.5),
           'implausible': lambda m: setattr(m.pose.pose.position, 'y', 1e6)}
    node = graph.controller
    name = node.get_fully_qualified_name()
    for cause, spoil in bad.items():
        for _ in range(3):  # best effort: publish a few, let each one be taken
            msg = s.odometry(UAV)
            spoil(msg)
            s.odom_pubs[UAV].publish(msg)
            for _ in range(5):
                graph.executor.spin_once(timeout_sec=0.002)
        graph.step()
    counts: dict[str, int] = {}

    def counted() -> bool:
        for array in s.diagnostics:
            for status in array.status:
                if status.name == name:
                    counts.update({kv.key: int(kv.value) for kv in status.values
                                   if kv.key.startswith('rejected/')})
        return all(counts.get(f'rejected/odom/{cause}', 0) >= 1 for cause in bad)

    assert graph.spin_until(counted, timeout_s=WAIT_S, republish=False), counts
    graph.run_until(2.5)
    assert all(m.mode != ControllerState.MODE_FAILSAFE for m in s.states), 'bad data used'
    _assert_valid_setpoints(s.setpoints)


def test_sim_time_jump_backwards_gives_bad_input_failsafe(graph: Graph) -> None:
    s = graph.stand_in
    graph.start()
    graph.run_until(1.5)
    s.k = 10  # the sim restarted: sim time and odometry stamps jump back to 0.2 s
    s.setpoints.clear()
    for _ in range(10):
        s.publish_tick()
        t_ns = s.t_ns
        assert graph.spin_until(lambda: t_ns in s.setpoints), 'ticks after the jump unanswered'
        s.integrate()
    assert graph.spin_until(lambda: s.states[-1].reason == ControllerState.REASON_BAD_INPUT,
                            republish=False)
    assert s.states[-1].mode == ControllerState.MODE_FAILSAFE
    assert graph.controller._counters.get('time_jumps_backwards') >= 1
    _assert_valid_setpoints(s.setpoints)


@pytest.mark.parametrize('graph', [{'target_timeout_s': 1.0}], indirect=True)
def test_silent_decision_node_tactic_kept_for_target_timeout(graph: Graph) -> None:
    s = graph.stand_in
    graph.start()
    graph.run_until(3.6)  # encircling since 3.0 s; the last decision is stamped 3.5 s
    assert graph.spin_until(lambda: s.states[-1].mode == ControllerState.MODE_ENCIRCLEMENT,
                            republish=False)
    s.publish_own_tactic = False
    graph.run_until(4.9)
    kept = [m.mode for m in s.states if 3.6e9 <= _ns(m.header.stamp) <= 4.9e9]
    assert kept and all(m == ControllerState.MODE_ENCIRCLEMENT for m in kept), kept
    graph.run_until(5.6)  # expired at 4.5 s, seen at the 5.0 s MPC tick: blending back
    assert graph.spin_until(lambda: _ns(s.states[-1].header.stamp) >= 5.0e9, republish=False)
    left = [m.mode for m in s.states if _ns(m.header.stamp) >= 5.0e9]
    assert left[0] == ControllerState.MODE_BLENDING, left
    assert graph.controller._counters.get('tactic_expired') == 1
    _assert_valid_setpoints(s.setpoints)
    assert _max_step_per_window(s.setpoints) <= 0.5


@pytest.mark.parametrize('graph', [{'lockstep': False}], indirect=True)
def test_free_running_ticks_on_the_ros_clock(graph: Graph) -> None:
    s = graph.stand_in
    graph.wait_matched()
    s.start_pub.publish(Header(stamp=_time(0), frame_id='world'))
    for _ in range(int(2.0 * RATE_HZ)):
        # A free-running sim never waits; here each clock tick is given time to be answered.
        s.publish_tick()
        t_ns = s.t_ns
        graph.spin_until(lambda: t_ns in s.setpoints, timeout_s=0.5, republish=False)
        s.integrate()
    answered = [k for k in range(s.k) if k * TICK_NS in s.setpoints]
    assert len(answered) >= 0.9 * s.k, f'{len(answered)} of {s.k} ticks answered'
    modes = _modes(s.states)
    assert ControllerState.MODE_FORMATION in modes, modes
    _assert_valid_setpoints(s.setpoints)


def test_lab_system_clock_hovers_then_follows_the_mission(
        context: Context, scenario_file: Path) -> None:
    params = [Parameter('uav_id', value=UAV),
              Parameter('scenario_file', value=str(scenario_file)),
              Parameter('lockstep', value=False), Parameter('start_wait_s', value=0.2)]
    node = MpcControllerNode(context=context, namespace=f'/uav{UAV}', parameter_overrides=params)
    peer = Node('lab_stand_in', context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        executor.add_node(node)
        executor.add_node(peer)
        odom_pub = peer.create_publisher(Odometry, f'/uav{UAV}/odom', ODOM_QOS)
        start_pub = peer.create_publisher(Header, '/mission/start', MISSION_START_QOS)
        setpoints: list[PointStamped] = []
        states: list[ControllerState] = []
        peer.create_subscription(PointStamped, f'/uav{UAV}/setpoint', setpoints.append,
                                 SETPOINT_QOS)
        peer.create_subscription(ControllerState, f'/uav{UAV}/controller_state', states.append,
                                 CONTROLLER_STATE_QOS)
        clock = peer.get_clock()

        def mocap_pose(now: int) -> Odometry:
            msg = Odometry()
            msg.header.stamp = _time(now)
            msg.header.frame_id = 'world'
            msg.child_frame_id = f'uav{UAV}/base_link'
            msg.pose.pose.position.y = 0.3
            msg.pose.pose.position.z = 1.0
            msg.pose.pose.orientation.w = 1.0
            return msg

        def spin_for(condition, timeout_s: float = WAIT_S) -> bool:
            end = clock.now().nanoseconds + int(timeout_s * 1e9)
            next_odom = 0
            while not condition() and clock.now().nanoseconds < end:
                now = clock.now().nanoseconds
                if now >= next_odom:  # mocap at 100 Hz, stamped with the system clock
                    odom_pub.publish(mocap_pose(now))
                    next_odom = now + 10_000_000
                executor.spin_once(timeout_sec=0.005)
            return condition()

        assert spin_for(lambda: len(setpoints) >= 10), 'no setpoints on the system clock'
        assert states and states[0].mode == ControllerState.MODE_HOVER
        assert states[0].failsafe_reason == 'waiting for /mission/start'
        start_pub.publish(Header(stamp=clock.now().to_msg(), frame_id='world'))
        assert spin_for(lambda: any(m.mode == ControllerState.MODE_FORMATION for m in states)
                        and len(setpoints) >= 80)
        # Setpoint stamps follow the system clock at the inner-loop rate.
        stamps = [_ns(m.header.stamp) for m in setpoints]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
        assert np.median(np.diff(stamps)) == pytest.approx(TICK_NS, rel=0.25)
        # A descheduled process: for 0.2 s the executor does not run while mocap keeps arriving;
        # then the timer runs first. The tick must use the odometry that has arrived (taken
        # from the subscription), not declare it stale.
        n_states = len(states)
        for _ in range(20):
            last_ns = clock.now().nanoseconds
            odom_pub.publish(mocap_pose(last_ns))
            time.sleep(0.01)
        time.sleep(0.02)
        node._on_timer()
        assert node._own is not None and node._own.stamp_ns == last_ns
        spin_for(lambda: len(states) > n_states, 1.0)
        assert all(m.mode != ControllerState.MODE_FAILSAFE for m in states[n_states:]), \
            [(m.mode, m.failsafe_reason) for m in states[n_states:]]
    finally:
        executor.shutdown()
        node.destroy_node()
        peer.destroy_node()


# ---- conversions (pure; no graph)

def _odometry(rng: np.random.Generator, frame: str, child: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp = _time(int(rng.integers(0, 10**12)))
    msg.header.frame_id = frame
    msg.child_frame_id = child
    p, v, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = p
    (msg.pose.pose.orientation.x, msg.pose.pose.orientation.y, msg.pose.pose.orientation.z,
     msg.pose.pose.orientation.w) = q
    msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = v
    msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z = w
    msg.pose.covariance = rng.normal(size=36)
    msg.twist.covariance = rng.normal(size=36)
    return msg


def test_odometry_cdr_parser_matches_the_message_path() -> None:
    rng = np.random.default_rng(3)
    for i in range(50):
        frame = ('world', '', 'w' * (i % 9))[i % 3]
        child = f'uav{i}/base_link'[: i % 17]
        msg = _odometry(rng, frame, child)
        fields = conversions.parse_odometry_cdr(serialize_message(msg))
        assert fields is not None
        assert (fields.frame_id, fields.child_frame_id) == (frame, child)
        assert (conversions.odometry_fields_fault(fields, child)
                == conversions.odometry_fault(msg, child))
        a = conversions.odometry_fields_to_sample(fields)
        b = conversions.odometry_to_sample(msg)
        assert (a.stamp_ns, a.x, a.y, a.z, a.vx, a.vy) == (b.stamp_ns, b.x, b.y, b.z, b.vx, b.vy)
    # The twist is rotated out of the child frame: yaw +90 deg turns body x into world y.
    msg = _odometry(rng, 'world', 'uav1/base_link')
    q = msg.pose.pose.orientation
    q.x, q.y, q.z, q.w = 0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)
    msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = 0.3, 0.0, 0.0
    sample = conversions.odometry_fields_to_sample(
        conversions.parse_odometry_cdr(serialize_message(msg)))
    assert (sample.vx, sample.vy) == pytest.approx((0.0, 0.3))
    data = serialize_message(msg)
    for bad in (b'', b'\x00\x01\x00\x00', data[:60], data[:-8], b'\x07\x07' + data[2:]):
        assert conversions.parse_odometry_cdr(bad) is None


def test_setpoint_encoder_round_trip() -> None:
    encoder = conversions.SetpointEncoder('world')
    for stamp_ns, point in ((0, (0.0, 0.0, 0.0)), (123_456_789_012, (1.5, -2.25, 2.8))):
        msg = deserialize_message(encoder.encode(stamp_ns, *point), PointStamped)
        assert _ns(msg.header.stamp) == stamp_ns and msg.header.frame_id == 'world'
        assert (msg.point.x, msg.point.y, msg.point.z) == point
