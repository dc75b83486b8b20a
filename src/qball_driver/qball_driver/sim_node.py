"""
The ``sim`` node: every simulated vehicle and target of a scenario, and the sim clock.

Publishes ``/uav<i>/odom`` and ``/target<j>/odom`` (nav_msgs/Odometry: pose in ``world``,
twist in the child frame ``uav<i>/base_link`` per REP 105; the simulated vehicles never yaw,
so the child frame stays aligned with ``world`` and the twist equals the world velocity),
``/clock`` and the latched ``/mission/start``; subscribes ``/uav<i>/setpoint`` and, to know
that the decision ticks were answered, ``/uav<i>/tactic``. The world itself is
:mod:`qball_driver.sim_core` (pure).

Lockstep (``lockstep: true``, the default; docs/helpers/GRAPH.md): sim time holds at 0 (only
``/clock`` = 0 is published, every ``republish_period_s`` of wall time) until every expected
node is matched; then ``/mission/start`` is published (stamp 0) and acknowledged, and tick 0
starts. For each tick t_k the sim publishes the odometry stamped t_k (targets first, then the
UAVs), then ``/clock`` = t_k,
and waits for a setpoint stamped exactly t_k from every controller and, on decision ticks, a
TacticDecision stamped exactly t_k from every decision node; then it integrates to t_{k+1}
with those setpoints held. While it waits it re-publishes the clock and the odometry of the
UAVs whose answers are missing (the targets too when a decision is missing; from the second
re-publication of the same tick on, everything, since a node may be waiting for a peer's lost
sample), after
``republish_period_s`` (10 ms) of wall time, or, on a graph whose ticks take longer, after 1.5
times the slowest of the last 50 ticks (at most ``republish_max_s``): re-publishing a tick that
is merely slow only loads every subscriber with duplicates.

Dropout rule: a UAV whose mocap is dropped out at t_k gets no odometry at t_k. Its decision
node cannot answer t_k and is not waited for. Its controller answers a tick on the clock once
its own odometry is older than its ``odom_timeout_s`` (GRAPH.md): so while the newest odometry
published for that UAV is at most ``dropout_answer_after_s`` (the controllers' odom_timeout_s)
older than t_k, the sim does not wait for it and applies its newest valid setpoint with any
stamp <= t_k (none comes: the one it held before); from the first tick beyond that on, it waits
for the controller's setpoint stamped exactly t_k, answered from the clock of t_k (the failsafe
hold), like any other answer. So the failsafe engages on a tick fixed by the stamps, even when
every UAV is dropped out (the sim then still publishes /clock and waits for those answers),
however loaded the machine. A dropped-out controller whose answer has not come after
``dropout_answer_wait_s`` of wall time is no longer waited for during that dropout (a
warning, counter ``dropout_answers_missed``: a controller with another timeout or none).
When a UAV's odometry returns after such a stale dropout, the sim publishes that tick's
odometry but holds back its ``/clock`` until every returning controller has answered (at most
``dropout_answer_wait_s``): a controller that saw /clock = t_k before its odometry of t_k would
answer t_k stale from the clock instead of fresh from the odometry. Only the ticks of a dropout
before the timeout, with every UAV dropped out, have nothing to wait for: the sim advances them
one tick per tick period of wall time. Free-running (``lockstep: false``): ``speed`` x real
time on the steady clock, never waiting, with the newest valid setpoint of every UAV.

A UAV with no setpoint yet holds its initial position. At the last tick of the mission
(``duration_s``) the sim publishes that tick's odometry and clock and its counters, re-sends the
last tick once within ``end_linger_s``, and exits 0.
Hot path: messages are serialized once into templates and only their changing fields are
packed per tick; setpoints and tactics are read from their CDR bytes (falling back to full
deserialization for anything unexpected).
"""

import collections
from collections.abc import Callable
import math
import struct
import sys
import time

from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from qball_driver.sim_core import plant_for_scenario, SimConfig, SimError, SimWorld
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header
from uav_tactics_control.ros_common import (
    CLOCK_QOS, DiagnosticCounters, MISSION_START_QOS, ODOM_QOS, odom_topic, SETPOINT_QOS,
    TACTIC_QOS, target_odom_topic)
from uav_tactics_control.scenario import load_scenario, ScenarioError
from uav_tactics_msgs.msg import TacticDecision
import yaml

__all__ = ['SimNode', 'main', 'parse_point_stamped', 'parse_stamp_ns']

_NS = 1_000_000_000


def parse_stamp_ns(data: bytes) -> int | None:
    """Return the header stamp [ns] of a CDR message whose first field is a std_msgs/Header."""
    if len(data) < 12:
        return None
    fmt = '<iI' if data[1] & 1 else '>iI'
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * _NS + nanosec


def parse_point_stamped(data: bytes) -> tuple[int, str, float, float, float] | None:
    """
    Read (stamp [ns], frame_id, x, y, z) from the CDR bytes of a geometry_msgs/PointStamped.

    Handles XCDR1 and XCDR2 plain encodings in either byte order; returns None for anything
    else or for malformed bytes (the caller then deserializes the message fully).
    """
    if len(data) < 16 or data[0] != 0:
        return None
    kind = data[1]
    if kind in (0, 1):
        align = 8
    elif kind in (6, 7):
        align = 4
    else:
        return None
    little = kind & 1
    sec, nanosec, length = struct.unpack_from('<iII' if little else '>iII', data, 4)
    end = 16 + length
    if length < 1 or end > len(data):
        return None
    frame = data[16:end - 1].decode('utf-8', 'replace')
    rel = end - 4
    rel = (rel + align - 1) // align * align
    off = rel + 4
    if off + 24 > len(data):
        return None
    x, y, z = struct.unpack_from('<3d' if little else '>3d', data, off)
    return sec * _NS + nanosec, frame, x, y, z


class _OdomTemplate:
    """
    A serialized nav_msgs/Odometry whose stamp, position and linear twist are packed in place.

    The bytes are written here (little-endian XCDR1, zero padding, so that two runs publish
    identical bytes: rclpy's serializer leaves padding bytes uninitialised) and checked once
    against rclpy's deserializer.
    """

    def __init__(self, frame_id: str, child_frame_id: str,
                 pos_var_m2: float, vel_var_m2ps2: float) -> None:
        buf = bytearray(b'\x00\x01\x00\x00')

        def align(n: int) -> None:
            buf.extend(bytes(-(len(buf) - 4) % n))

        def string(text: str) -> None:
            raw = text.encode('utf-8') + b'\x00'
            align(4)
            buf.extend(struct.pack('<I', len(raw)))
            buf.extend(raw)

        def covariance(var: float) -> None:
            buf.extend(struct.pack('<36d', *[var if i % 7 == 0 else 0.0 for i in range(36)]))

        buf.extend(struct.pack('<iI', 0, 0))
        string(frame_id)
        string(child_frame_id)
        align(8)
        self._pos_at = len(buf)
        buf.extend(struct.pack('<7d', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
        covariance(pos_var_m2)
        self._vel_at = len(buf)
        buf.extend(struct.pack('<6d', 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        covariance(vel_var_m2ps2)
        self.data = buf
        probe = self.fill(1_234_567_891, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
        msg = deserialize_message(probe, Odometry)
        p, v = msg.pose.pose.position, msg.twist.twist.linear
        if ((msg.header.stamp.sec, msg.header.stamp.nanosec) != (1, 234_567_891)
                or (msg.header.frame_id, msg.child_frame_id) != (frame_id, child_frame_id)
                or (p.x, p.y, p.z, v.x, v.y, v.z) != (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
                or msg.pose.pose.orientation.w != 1.0
                or msg.pose.covariance[7] != pos_var_m2
                or msg.twist.covariance[35] != vel_var_m2ps2):
            raise RuntimeError('the hand-written Odometry CDR does not round-trip')
        self.fill(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def fill(self, stamp_ns: int, x: float, y: float, z: float,
             vx: float, vy: float, vz: float) -> bytes:
        """Pack one sample and return the serialized message."""
        data = self.data
        struct.pack_into('<iI', data, 4, stamp_ns // _NS, stamp_ns % _NS)
        struct.pack_into('<3d', data, self._pos_at, x, y, z)
        struct.pack_into('<3d', data, self._vel_at, vx, vy, vz)
        return bytes(data)


def _float_range(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi)]


class SimNode(Node):
    """
    Simulate every vehicle and target of a scenario and own the sim clock (see the module doc).

    Parameters
    ----------
    node_name : str
        The node name (``sim``).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).

    """

    def __init__(self, node_name: str = 'sim', **kwargs: object) -> None:
        super().__init__(node_name, **kwargs)
        self._declare_parameters()
        if self.get_parameter('use_sim_time').value:
            # The sim is the clock: following its own /clock would only cost a subscription.
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])
            self.get_logger().info('use_sim_time ignored: the sim publishes /clock itself')
        p = self._params
        scenario_file = p('scenario_file')
        if not scenario_file:
            raise SimError('parameter scenario_file is required (path of a scenario YAML)')
        scenario = load_scenario(scenario_file)
        try:
            extra = yaml.safe_load(p('faults') or '[]') or []
        except yaml.YAMLError as exc:
            raise SimError(f'parameter faults is not valid YAML: {exc}') from None
        if not isinstance(extra, list):
            raise SimError(f'parameter faults must be a YAML list of faults; got {extra!r}')
        duration = p('duration_s')
        self._config = SimConfig.from_scenario(
            scenario, extra_faults=extra, use_scenario_faults=p('use_scenario_faults'),
            start_airborne=p('start_airborne'), duration_s=duration if duration > 0.0 else None)
        self._world = SimWorld(self._config, plant_for_scenario(scenario, p('models_file')))
        self._scenario = scenario
        self._lockstep = bool(p('lockstep'))
        self._speed = float(p('speed'))
        self._expect_decision = bool(p('expect_decision_nodes'))
        self._expect_recorder = bool(p('expect_recorder'))
        self._recorder_name = p('recorder_node_name')
        self._republish_ns = int(p('republish_period_s') * _NS)
        self._republish_max_ns = max(int(p('republish_max_s') * _NS), self._republish_ns)
        self._republish_after_ns = self._republish_ns
        self._tick_republished = 0
        self._tick_walls: collections.deque[int] = collections.deque(maxlen=50)
        self._tick_wall_ns = int(_NS / self._config.inner_rate_hz)
        self._warn_ns = int(p('absent_warning_s') * _NS)
        self._stale_ns = int(p('stale_setpoint_s') * _NS)
        self._ack_timeout_s = float(p('start_ack_timeout_s'))
        self._dropout_after_ns = int(round(p('dropout_answer_after_s') * _NS))
        self._dropout_wait_ns = int(round(p('dropout_answer_wait_s') * _NS))
        self._linger_s = float(p('end_linger_s'))

        world = self._world
        self._uav_ids = self._config.uav_ids
        n = len(self._uav_ids)
        self._counters = DiagnosticCounters(self, hardware_id='sim')
        pos_var = self._config.measurement_noise[0] ** 2
        vel_var = self._config.measurement_noise[1] ** 2
        self._odom_pubs = []
        self._odom_templates = []
        self._setpoint_topics = []
        self._tactic_topics = []
        self._setpoint_subs = []
        self._tactic_subs = []
        for i, uid in enumerate(self._uav_ids):
            topic = odom_topic(uid)
            self._odom_pubs.append(self.create_publisher(Odometry, topic, ODOM_QOS))
            self._odom_templates.append(
                _OdomTemplate('world', f'uav{uid}/base_link', pos_var, vel_var))
            sp_topic = f'/uav{uid}/setpoint'
            self._setpoint_topics.append(sp_topic)
            self._setpoint_subs.append(self.create_subscription(
                PointStamped, sp_topic, self._make_setpoint_cb(i), SETPOINT_QOS, raw=True))
            tac_topic = f'/uav{uid}/tactic'
            self._tactic_topics.append(tac_topic)
            self._tactic_subs.append(self.create_subscription(
                TacticDecision, tac_topic, self._make_tactic_cb(i), TACTIC_QOS, raw=True))
        self._target_ids = world.target_ids()
        self._target_pubs = [self.create_publisher(Odometry, target_odom_topic(tid), ODOM_QOS)
                             for tid in self._target_ids]
        self._target_templates = [_OdomTemplate('world', f'target{tid}/base_link', 0.0, 0.0)
                                  for tid in self._target_ids]
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self._clock_data = bytearray(b'\x00\x01\x00\x00' + bytes(8))  # XCDR1 LE, Clock
        self._clock_fmt = '<iI'
        self._publish_clock_check()
        self._start_pub = self.create_publisher(Header, '/mission/start', MISSION_START_QOS)

        # Lockstep bookkeeping for the tick being waited for.
        self._phase = 'matching'
        self._wait_ns = 0
        self._answered = [False] * n
        self._decided = [False] * n
        self._outstanding = 0
        self._expect_sp = [True] * n
        self._expect_tac = [False] * n
        # Dropout bookkeeping: the newest odometry stamp published per UAV, the UAVs whose
        # answers are not waited for any more in this dropout, the returning UAVs that the
        # held-back /clock of the current tick waits for.
        self._last_odom_ns: list[int | None] = [None] * n
        self._dropout_given_up = [False] * n
        self._hold_clock_for = [False] * n
        self._clock_held = False
        self._last_pub_wall = 0
        self._wait_since_wall = time.monotonic_ns()
        self._last_graph_check = 0
        self._done = False
        self._fast = False
        self._start_wall = time.monotonic_ns()
        self._start_cpu = time.process_time()
        self._wall0 = 0
        self._k0 = 0
        self._rate_wall = time.monotonic_ns()
        self._rate_k = 0
        self._rtf = 0.0

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._advance_gc = self.create_guard_condition(self._on_advance)
        self._tick_timer = self.create_timer(p('republish_period_s'), self._on_wall_timer,
                                             clock=steady)
        self._free_timer = None
        # Free running catches up at most 0.5 s of wall time in one burst, then rebases.
        self._max_burst = max(20, int(0.5 * self._config.inner_rate_hz * self._speed))
        if not self._lockstep:
            period = max(1.0 / (self._config.inner_rate_hz * self._speed), 0.0005)
            self._free_timer = self.create_timer(period, self._on_free_timer, clock=steady)
            self._free_timer.cancel()
        self._diag_timer = self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f'sim: scenario {scenario.name!r} ({scenario_file}), {n} UAVs, '
            f'{len(self._target_ids)} targets, {"lockstep" if self._lockstep else "free running"}'
            f'{"" if self._lockstep else f" at {self._speed}x"}, {self._config.duration_s} s, '
            f'inner {self._config.inner_rate_hz} Hz, integration {self._config.sim_rate_hz} Hz, '
            f'{len(self._config.faults)} faults; waiting for: {", ".join(self._missing())}')

    # ------------------------------------------------------------------ main loop
    def run(self, executor: Executor, service_period_s: float = 0.05) -> None:
        """
        Run the node until the mission ends or the context shuts down.

        While the mission runs, the answers (setpoints, tactics) are waited for on a wait set
        of their own subscriptions and taken at once, and ``executor`` is spun without
        waiting only every ``service_period_s`` of wall time (timers, parameter services):
        the executor's wait-set rebuild per message would otherwise cost more than the
        whole tick. Before the start the executor alone runs the node. Without the
        low-level wait set (another rclpy), the executor runs everything, which is correct
        but slower.

        Parameters
        ----------
        executor : Executor
            An executor this node has been added to.
        service_period_s : float
            Wall time between executor passes while the mission runs [s].

        """
        context = self.context
        subs = self._setpoint_subs + (self._tactic_subs if self._expect_decision else [])
        try:
            wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, context.handle)
        except (AttributeError, TypeError):  # pragma: no cover - another rclpy
            wait_set = None
        service_ns = int(service_period_s * _NS)
        last_service = 0
        self._fast = wait_set is not None
        while context.ok() and not self._done:
            if self._phase != 'running' or wait_set is None:
                executor.spin_once(timeout_sec=0.01)
                continue
            now = time.monotonic_ns()
            if self._lockstep:
                if self._outstanding == 0:
                    # Nothing to wait for (every UAV in a dropout): one tick per tick period.
                    deadline = self._last_pub_wall + self._tick_wall_ns
                else:
                    deadline = self._last_pub_wall + self._republish_after_ns
            else:
                deadline = self._wall0 + int((self._world.k + 1 - self._k0) * _NS / (
                    self._config.inner_rate_hz * self._speed))
            wait_set.clear_entities()
            for sub in subs:
                wait_set.add_subscription(sub.handle)
            wait_set.wait(max(0, min(deadline - now, service_ns)))
            ready = wait_set.get_ready_entities('subscription')
            if ready:
                for sub in subs:
                    if sub.handle.pointer in ready:
                        with sub.handle:
                            taken = sub.handle.take_message(sub.msg_type, sub.raw)
                        if taken is not None:
                            sub.callback(taken[0])
                        if self._done:
                            break
            if self._done:
                break
            now = time.monotonic_ns()
            if not self._lockstep:
                self._on_free_timer()
            elif now >= deadline:
                if self._outstanding == 0:
                    self._advance()
                else:
                    self._on_wall_timer()
            if now - last_service >= service_ns:
                last_service = now
                executor.spin_once(timeout_sec=0.0)

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        def d(name: str, default: object, description: str,
              fr: list[FloatingPointRange] | None = None) -> None:
            desc = ParameterDescriptor(description=description)
            if fr is not None:
                desc.floating_point_range = fr
            self.declare_parameter(name, default, desc)

        d('scenario_file', '', 'Path of the scenario YAML (required)')
        d('lockstep', True, 'Lockstep with the controllers and decision nodes (GRAPH.md); '
          'false: free running at speed x real time')
        d('speed', 1.0, 'Free-running speed factor [sim s per wall s]', _float_range(0.01, 1000.0))
        d('duration_s', 0.0, 'Mission length [s]; 0 takes the scenario duration_s',
          _float_range(0.0, 1.0e6))
        d('expect_decision_nodes', True,
          'Wait for a decision node per UAV (a publisher on /uav<i>/tactic) and its answers')
        d('expect_recorder', False, 'Hold sim time at 0 until the recorder subscribes to every '
          "UAV's odometry and setpoint topics")
        d('recorder_node_name', 'recorder', 'Name of the recorder node (any namespace)')
        d('start_airborne', True, 'UAVs start at the formation altitude (false: on the ground)')
        d('models_file', '', 'models.yaml of the plant; empty: the repository config/models.yaml')
        d('use_scenario_faults', True,
          "Apply the scenario's faults, measurement noise and disturbance")
        d('faults', '', 'Extra faults, a YAML list in the scenario schema: kind (mocap_dropout, '
          'pose_noise, latency, wind), start_s [s], duration_s [s] (0: to the end), uav_ids, '
          'values')
        d('republish_period_s', 0.01,
          'Wall time between re-publications while waiting, and before start [s]',
          _float_range(0.001, 1.0))
        d('republish_max_s', 0.25,
          'Longest wall time between re-publications while waiting [s]; the period adapts to '
          '1.5 x the slowest of the last 50 ticks, within [republish_period_s, this]',
          _float_range(0.001, 10.0))
        d('absent_warning_s', 2.0, 'Wall time waiting before a warning names absent nodes [s]',
          _float_range(0.1, 3600.0))
        d('stale_setpoint_s', 0.5,
          'Free running: setpoints older than this (sim time) are rejected as stale [s]',
          _float_range(0.0, 60.0))
        d('end_linger_s', 0.2,
          'Wall time the executable stays up after the mission, re-sending the last tick [s]',
          _float_range(0.0, 10.0))
        d('dropout_answer_after_s', 0.1,
          "Lockstep: the controllers' odom_timeout_s [s]; a UAV in a mocap dropout whose newest "
          'odometry is older than this is waited for (its controller answers from the clock); '
          '0: never waited for', _float_range(0.0, 60.0))
        d('dropout_answer_wait_s', 5.0,
          'Lockstep: longest wall time to wait for a dropped-out controller, or with /clock held '
          'back for the controllers whose odometry returned [s]', _float_range(0.01, 3600.0))
        d('start_ack_timeout_s', 1.0,
          'Wall time to wait for /mission/start to be acknowledged by its subscribers [s]',
          _float_range(0.0, 30.0))

    def _params(self, name: str) -> object:
        return self.get_parameter(name).value

    # ------------------------------------------------------------------ properties
    @property
    def world(self) -> SimWorld:
        """Return the simulated world."""
        return self._world

    @property
    def done(self) -> bool:
        """Return True once the mission has ended (the node should then be destroyed)."""
        return self._done

    @property
    def phase(self) -> str:
        """Return ``matching``, ``running`` or ``done``."""
        return self._phase

    @property
    def counters(self) -> DiagnosticCounters:
        """Return the diagnostic counters."""
        return self._counters

    def linger(self, executor: Executor) -> None:
        """
        Spin ``end_linger_s`` after the end of the mission, sending the last tick once more.

        Best-effort samples published just before a process exits may never be delivered: this
        gives the recorder and the controllers the last odometry and clock.
        """
        if self._phase != 'done' or not self.context.ok():
            return
        deadline = time.monotonic() + self._linger_s
        resent = False
        while self.context.ok() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
            if not resent and time.monotonic() >= deadline - self._linger_s / 2:
                self._publish_tick()
                resent = True

    def stop(self) -> None:
        """Make :meth:`run` return at its next iteration (the mission does not end cleanly)."""
        self._done = True

    # ------------------------------------------------------------------ matching
    def _missing(self) -> list[str]:
        """Return the expected nodes that are not matched yet (names for the log)."""
        missing = []
        for i, uid in enumerate(self._uav_ids):
            odom_subs = {(e.node_namespace, e.node_name)
                         for e in self.get_subscriptions_info_by_topic(odom_topic(uid))}
            sp_pubs = {(e.node_namespace, e.node_name)
                       for e in self.get_publishers_info_by_topic(self._setpoint_topics[i])}
            if (not (sp_pubs & odom_subs) or self._odom_pubs[i].get_subscription_count() == 0
                    or self._setpoint_subs[i].get_publisher_count() == 0):
                missing.append(f'/uav{uid}/mpc_controller')
            if self._expect_decision:
                tac_pubs = {(e.node_namespace, e.node_name)
                            for e in self.get_publishers_info_by_topic(self._tactic_topics[i])}
                if not (tac_pubs & odom_subs) or self._tactic_subs[i].get_publisher_count() == 0:
                    missing.append(f'/uav{uid}/tactic_decision')
        if self._expect_recorder and not self._recorder_subscribed():
            missing.append(self._recorder_name)
        return missing

    def _recorder_subscribed(self) -> bool:
        """
        Return True once the recorder subscribes to every UAV's odometry and setpoint.

        The node's name alone is not enough: it appears in the graph before its subscriptions
        do, and a mission started then loses the first half second of its bag.
        """
        for i, uid in enumerate(self._uav_ids):
            for topic in (odom_topic(uid), self._setpoint_topics[i]):
                names = {e.node_name for e in self.get_subscriptions_info_by_topic(topic)}
                if self._recorder_name not in names:
                    return False
        return True

    def _absent(self) -> list[str]:
        """Return the nodes whose answer for the current tick is missing (for the warning)."""
        out = []
        for i, uid in enumerate(self._uav_ids):
            if self._expect_sp[i] and not self._answered[i]:
                names = [f'{e.node_namespace.rstrip("/")}/{e.node_name}' for e in
                         self.get_publishers_info_by_topic(self._setpoint_topics[i])]
                out.append(f'setpoint of UAV {uid} from '
                           f'{", ".join(names) if names else "nobody (no publisher)"}')
            if self._expect_tac[i] and not self._decided[i]:
                names = [f'{e.node_namespace.rstrip("/")}/{e.node_name}' for e in
                         self.get_publishers_info_by_topic(self._tactic_topics[i])]
                out.append(f'tactic of UAV {uid} from '
                           f'{", ".join(names) if names else "nobody (no publisher)"}')
        return out

    def _start(self) -> None:
        """Publish /mission/start, wait for its acknowledgement, and begin tick 0."""
        msg = Header()
        msg.stamp = TimeMsg(sec=0, nanosec=0)
        msg.frame_id = 'world'
        self._start_pub.publish(msg)
        if self._ack_timeout_s > 0.0:
            # So that no node sees odometry of tick 0 before it could see the start.
            self._start_pub.wait_for_all_acked(Duration(seconds=self._ack_timeout_s))
        self._phase = 'running'
        if self._fast:
            # run() does the re-publication and the free-running ticks itself.
            self._tick_timer.cancel()
        self.get_logger().info('sim: every expected node matched; mission started')
        now = time.monotonic_ns()
        self._wall0 = now
        self._rate_wall = now
        self._start_wall = now
        self._start_cpu = time.process_time()
        self._begin_tick()
        if self._free_timer is not None and not self._fast:
            self._free_timer.reset()

    # ------------------------------------------------------------------ publishing
    def _publish_clock_check(self) -> None:
        struct.pack_into(self._clock_fmt, self._clock_data, 4, 3, 5)
        clock = deserialize_message(bytes(self._clock_data), ClockMsg).clock
        if (clock.sec, clock.nanosec) != (3, 5):
            raise RuntimeError('the hand-written Clock CDR does not round-trip')

    def _publish_clock(self, stamp_ns: int) -> None:
        struct.pack_into(self._clock_fmt, self._clock_data, 4, stamp_ns // _NS, stamp_ns % _NS)
        self._clock_pub.publish(bytes(self._clock_data))

    def _publish_tick(self, again: bool = False) -> None:
        """
        Publish the targets' and the UAVs' odometry of the current tick, then the clock.

        Targets go first: a decision node that senses them on its own odometry of t_k then
        most likely already holds the targets' sample of t_k (DDS does not order topics).
        A re-publication (``again``) sends only the odometry of the UAVs whose controller or
        decision node has not answered yet, the targets only when a decision is missing, and
        the clock.
        """
        world = self._world
        stamp = world.stamp_ns()
        if self._target_ids and (not again or any(
                e and not d for e, d in zip(self._expect_tac, self._decided))):
            trows, tvis = world.targets()
            for j, row in enumerate(trows.tolist()):
                if tvis[j]:
                    self._target_pubs[j].publish(self._target_templates[j].fill(stamp, *row))
        rows = world.measured().tolist()
        visible = world.uav_visible().tolist()
        for i, row in enumerate(rows):
            if again and not ((self._expect_sp[i] and not self._answered[i])
                              or (self._expect_tac[i] and not self._decided[i])):
                continue
            if visible[i]:
                self._odom_pubs[i].publish(self._odom_templates[i].fill(stamp, *row))
        if not self._clock_held:
            self._publish_clock(stamp)
        self._last_pub_wall = time.monotonic_ns()

    def _begin_tick(self) -> None:
        """Publish the current tick and set up the answers it waits for."""
        world = self._world
        if not self._lockstep:
            self._publish_tick()
            return
        stamp = world.stamp_ns()
        visible = world.uav_visible().tolist()
        # A UAV whose newest odometry is older than the controllers' timeout at t_k: in a
        # dropout its controller answers t_k from the clock; returning, its answer must come
        # from the odometry, so the clock of t_k is held back until it has answered.
        stale = [last is not None and self._dropout_after_ns > 0
                 and stamp - last > self._dropout_after_ns for last in self._last_odom_ns]
        for i, vis in enumerate(visible):
            self._hold_clock_for[i] = vis and stale[i]
            if vis:
                self._last_odom_ns[i] = stamp
                self._dropout_given_up[i] = False
        self._clock_held = any(self._hold_clock_for)
        self._publish_tick()
        self._wait_ns = stamp
        self._wait_since_wall = self._last_pub_wall
        self._tick_republished = 0
        if self._tick_walls:
            # Re-publish only once this tick is late for this graph: 1.5 x the slowest of the
            # last 50 ticks, at least republish_period_s, at most republish_max_s.
            self._republish_after_ns = min(max(self._republish_ns, 3 * max(self._tick_walls) // 2),
                                           self._republish_max_ns)
        decision = self._expect_decision and world.is_decision_tick()
        outstanding = 0
        for i in range(len(visible)):
            self._answered[i] = False
            self._decided[i] = False
            self._expect_sp[i] = visible[i] or (stale[i] and not self._dropout_given_up[i])
            self._expect_tac[i] = decision and visible[i]
            outstanding += self._expect_sp[i] + self._expect_tac[i]
        self._outstanding = outstanding
        if outstanding == 0 and not self._fast:
            # Nothing to wait for (every UAV in a dropout, before the timeout): advance from
            # the executor (run() paces this itself, one tick per tick period).
            self._advance_gc.trigger()

    def _release_clock(self) -> None:
        """Publish the held-back /clock of the current tick."""
        self._clock_held = False
        for i in range(len(self._hold_clock_for)):
            self._hold_clock_for[i] = False
        self._publish_clock(self._wait_ns)

    def _check_dropout_waits(self, now: int) -> bool:
        """Stop waiting for a dropped-out UAV's answer not given in time; True: given up."""
        if now - self._wait_since_wall < self._dropout_wait_ns:
            return False
        given_up = False
        visible = self._world.uav_visible().tolist()
        for i, uid in enumerate(self._uav_ids):
            if self._expect_sp[i] and not self._answered[i] and not visible[i]:
                self._expect_sp[i] = False
                self._dropout_given_up[i] = True
                self._outstanding -= 1
                given_up = True
                self._counters.count('dropout_answers_missed')
                self.get_logger().warning(
                    f'UAV {uid} in a mocap dropout: no setpoint for t = '
                    f'{self._world.time_s():.3f} s from its controller after '
                    f'{self._dropout_wait_ns / _NS:g} s of wall time (is its odom_timeout_s '
                    f'dropout_answer_after_s = {self._dropout_after_ns / _NS:g} s?); not '
                    'waited for during the rest of this dropout')
        if self._clock_held:
            self._counters.count('clock_hold_timeouts')
            self.get_logger().warning(
                f'/clock of t = {self._world.time_s():.3f} s held back for '
                f'{self._dropout_wait_ns / _NS:g} s of wall time waiting for the controllers '
                'whose odometry returned; published')
            self._release_clock()
        return given_up

    def _finish(self) -> None:
        if self._clock_held:
            self._release_clock()  # the last tick's clock, even if its answers never come
        self._phase = 'done'
        self._done = True
        self._tick_timer.cancel()
        if self._free_timer is not None:
            self._free_timer.cancel()
        self._publish_diagnostics()
        wall_s = (time.monotonic_ns() - self._start_wall) / _NS
        cpu_s = time.process_time() - self._start_cpu
        self.get_logger().info(
            f'sim: mission ended at t = {self._world.time_s():.3f} s after {wall_s:.3f} s of wall '
            f'time ({self._world.time_s() / max(wall_s, 1e-9):.2f}x real time), sim CPU '
            f'{cpu_s:.3f} s ({1e3 * cpu_s / max(self._world.k, 1):.3f} ms per tick), '
            f'{self._counters.get("republications")} re-publications'
            + ('' if self._lockstep else
               f', {self._counters.get("overrun_ticks")} ticks skipped behind real time'))

    def _advance(self) -> None:
        """Integrate to the next tick, then publish it (or end the mission)."""
        world = self._world
        if self._lockstep:
            self._tick_walls.append(time.monotonic_ns() - self._wait_since_wall)
        world.advance()
        self._begin_tick()
        if world.finished:
            self._finish()

    def _on_advance(self) -> None:
        if self._phase == 'running' and self._lockstep and self._outstanding == 0:
            self._advance()

    # ------------------------------------------------------------------ callbacks
    def _make_setpoint_cb(self, index: int) -> Callable[[bytes], None]:
        def cb(data: bytes) -> None:
            self._on_setpoint(index, data)
        return cb

    def _make_tactic_cb(self, index: int) -> Callable[[bytes], None]:
        def cb(data: bytes) -> None:
            self._on_tactic(index, data)
        return cb

    def _on_setpoint(self, index: int, data: bytes) -> None:
        topic = self._setpoint_topics[index]
        parsed = parse_point_stamped(data)
        if parsed is None:
            try:
                msg = deserialize_message(data, PointStamped)
            except Exception:  # noqa: BLE001 - a malformed message must never stop the sim
                self._counters.reject(topic, 'malformed')
                return
            parsed = (msg.header.stamp.sec * _NS + msg.header.stamp.nanosec,
                      msg.header.frame_id, msg.point.x, msg.point.y, msg.point.z)
        stamp, frame, x, y, z = parsed
        if frame != 'world':
            self._counters.reject(topic, 'wrong_frame')
            self.get_logger().warning(f'{topic}: frame_id {frame!r} is not world; rejected',
                                      throttle_duration_sec=1.0)
            return
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self._counters.reject(topic, 'non_finite')
            self.get_logger().warning(f'{topic}: non-finite setpoint; rejected',
                                      throttle_duration_sec=1.0)
            return
        if self._phase != 'running':
            self._counters.reject(topic, 'before_start')
            return
        now = self._world.stamp_ns()
        if self._lockstep:
            if stamp == self._wait_ns and self._expect_sp[index]:
                if self._answered[index]:
                    self._counters.duplicate(topic)
                    return
                self._answered[index] = True
                self._outstanding -= 1
                if self._hold_clock_for[index]:
                    self._hold_clock_for[index] = False
                    if self._clock_held and not any(self._hold_clock_for):
                        self._release_clock()
            elif stamp > now:
                self._counters.reject(topic, 'future_stamp')
                return
            elif self._expect_sp[index]:
                self._counters.reject(topic, 'stale_stamp')
                return
            # else: this UAV is in a dropout at t_k: its newest setpoint (any stamp) is applied.
        else:
            if stamp > now + self._world.stamp_ns(1):
                self._counters.reject(topic, 'future_stamp')
                return
            if stamp < now - self._stale_ns:
                self._counters.reject(topic, 'stale_stamp')
                return
        self._counters.accept(topic)
        if self._world.set_setpoint(index, x, y, z):
            self._counters.out_of_range(topic)
            self.get_logger().warning(f'{topic}: setpoint outside the arena; clamped',
                                      throttle_duration_sec=1.0)
        if self._lockstep and self._outstanding == 0:
            self._advance()

    def _on_tactic(self, index: int, data: bytes) -> None:
        if not (self._lockstep and self._phase == 'running' and self._expect_tac[index]):
            return
        stamp = parse_stamp_ns(data)
        if stamp != self._wait_ns or self._decided[index]:
            return
        self._decided[index] = True
        self._outstanding -= 1
        if self._outstanding == 0:
            self._advance()

    def _on_wall_timer(self) -> None:
        now = time.monotonic_ns()
        if self._phase == 'matching':
            self._publish_clock(0)
            if now - self._last_graph_check >= 5 * self._republish_ns:
                self._last_graph_check = now
                missing = self._missing()
                if not missing:
                    self._start()
                elif now - self._wait_since_wall >= self._warn_ns:
                    self.get_logger().warning(
                        f'sim time holds at 0: waiting for {", ".join(missing)}',
                        throttle_duration_sec=self._warn_ns / _NS)
            return
        if self._phase != 'running' or not self._lockstep:
            return
        if self._check_dropout_waits(now) and self._outstanding == 0:
            self._advance()
            return
        if now - self._last_pub_wall >= self._republish_after_ns * 0.9:
            # The first re-publication of a tick sends only what is still waited for; if the
            # tick stays stuck, everything (a peer's lost sample may be what a node waits for).
            self._publish_tick(again=self._tick_republished == 0)
            self._tick_republished += 1
            self._counters.count('republications')
            if now - self._wait_since_wall >= self._warn_ns:
                self.get_logger().warning(
                    f'sim time frozen at {self._world.time_s():.3f} s: waiting for '
                    f'{"; ".join(self._absent())}', throttle_duration_sec=self._warn_ns / _NS)

    def _on_free_timer(self) -> None:
        if self._phase != 'running':
            return
        world = self._world
        now = time.monotonic_ns()
        rate = self._config.inner_rate_hz * self._speed
        due = self._k0 + int((now - self._wall0) * rate / _NS)
        burst = 0
        while world.k < due and not self._done:
            self._advance()
            burst += 1
            if burst >= self._max_burst and world.k < due:
                # Too far behind: do not burst further; rebase the wall origin and go on.
                self._counters.count('overrun_ticks', due - world.k)
                self._k0 = world.k
                self._wall0 = now
                break

    def _publish_diagnostics(self) -> None:
        now = time.monotonic_ns()
        world = self._world
        if now > self._rate_wall:
            self._rtf = ((world.k - self._rate_k) / self._config.inner_rate_hz) / (
                (now - self._rate_wall) / _NS)
        self._rate_wall = now
        self._rate_k = world.k
        c = self._counters
        c.set_value('phase', self._phase)
        c.set_value('mode', 'lockstep' if self._lockstep else f'free_running x{self._speed}')
        c.set_value('tick', world.k)
        c.set_value('sim_time_s', f'{world.time_s():.3f}')
        c.set_value('real_time_factor', f'{self._rtf:.2f}')
        level = DiagnosticStatus.OK
        message = ''
        if self._phase == 'running' and self._lockstep and self._outstanding > 0 and (
                now - self._wait_since_wall >= self._warn_ns):
            level = DiagnosticStatus.WARN
            message = 'waiting for answers'
        c.publish(level=level, message=message)


def main(args: list[str] | None = None) -> int:
    """Run the sim until the end of the mission (exit 0), Ctrl-C, or a configuration error."""
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:  # rcl refused the arguments (e.g. a broken --params-file)
        print(f'sim: invalid arguments: {exc}', file=sys.stderr)
        return 2
    node = None
    status = 0
    try:
        try:
            node = SimNode()
        except (ScenarioError, SimError, ValueError, FileNotFoundError,
                ParameterException) as exc:
            print(f'sim: invalid configuration: {exc}', file=sys.stderr)
            status = 2
            return status
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.run(executor)
        node.linger(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
