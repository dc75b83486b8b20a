"""
The ``qball_driver`` node: one Qball-X4, NatNet in, Gumstix setpoints out.

Data flow (``shared/CONTRACT.md``, ``docs/helpers/GRAPH.md``):

* The NatNet client thread hands every frame to :meth:`QballDriverNode._on_natnet_frame`, which
  only queues it and triggers a guard condition; the executor thread then converts the frame
  (Motive -> ENU by ``up_axis``), runs the per-body tracking state machines and publishes
  ``odom`` (and ``/target<k>/odom``) stamped with the capture time, in ``world`` with the twist in
  ``uav<i>/base_link``. An untracked, absent or invalid body, or no frame for
  ``mocap_timeout_s``, stops that body's odometry (the controller's failsafe engages), logs why
  and makes the link hold the last valid position; good frames bring it back by themselves.
* ``setpoint`` (PointStamped, ``world``) is validated, clamped to the arena box (counted) and
  cached; a timer at ``setpoint_rate_hz`` hands the current command to the Gumstix link, whose
  own thread sends it (never blocking the executor). On shutdown the link sends its stop command.
* ``/diagnostics`` at 1 Hz on the steady clock: NatNet frames and parse errors, tracking
  events, clamped setpoints, Gumstix connects and reconnects.

Lab runs use wall time: the node refuses ``use_sim_time``.
"""

from collections import deque
import math
import sys
import threading
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from qball_driver.driver_core import (
    ArenaBox, body_sample_from_motive, BodySample, BodyTracker, capture_time_s, CommandMode,
    config_from_parameters, DriverConfig, PARAMETERS, ParamSpec, setpoint_to_gumstix_frame,
    SetpointGovernor, TrackEvent, VelocityEstimator, yaw_from_quaternion)
from qball_driver.gumstix import GumstixLink, GumstixLinkConfig
from qball_driver.natnet_client import FrameSample, NatNetClient, NatNetClientConfig
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import (
    InvalidParameterTypeException, InvalidParameterValueException, ParameterException,
    ParameterUninitializedException)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from uav_tactics_control.ros_common import (
    DiagnosticCounters, ODOM_QOS, SETPOINT_QOS, target_odom_topic)

# Frames waiting for the executor; at 120 Hz this is 2 s of backlog before the oldest drop.
FRAME_QUEUE_DEPTH = 256
SETPOINT_TOPIC = 'setpoint'
ODOM_TOPIC = 'odom'


class DriverStartError(ValueError):
    """The node's configuration is invalid; the message says which parameter and why."""


# YAML 1.1 (rcl's parameter-file and -p parser) reads a bare `y` as boolean true, and PyYAML
# writes the string 'y' without quotes: accept true for up_axis as 'y' (the only choice that
# is a YAML 1.1 bool word), with a warning.
_BOOL_TOLERANT = frozenset({'up_axis'})


def _descriptor(spec: ParamSpec) -> ParameterDescriptor:
    extra = f'one of {list(spec.choices)}' if spec.choices else ''
    desc = ParameterDescriptor(description=spec.description, read_only=True,
                               additional_constraints=extra,
                               dynamic_typing=spec.name in _BOOL_TOLERANT)
    if spec.low is not None and spec.high is not None:
        if isinstance(spec.default, float):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
        elif isinstance(spec.default, int) and not isinstance(spec.default, bool):
            desc.integer_range = [IntegerRange(
                from_value=int(spec.low), to_value=int(spec.high), step=1)]
    return desc


class _Body:
    """Per-rigid-body state of the node: tracker, twist estimator, publisher."""

    def __init__(self, label: str, rigid_body_id: int, child_frame_id: str, publisher: Any,
                 tracker: BodyTracker, velocity: VelocityEstimator) -> None:
        self.label = label
        self.rigid_body_id = rigid_body_id
        self.child_frame_id = child_frame_id
        self.publisher = publisher
        self.tracker = tracker
        self.velocity = velocity


class QballDriverNode(Node):
    """
    Bridge one Qball-X4: Motive rigid bodies to odometry, controller setpoints to its Gumstix.

    The constructor declares the parameters, validates them (raising :class:`DriverStartError`
    with a clear message) and creates the ROS entities and the (not yet started) NatNet client
    and Gumstix link; :meth:`start` starts their threads, :meth:`destroy_node` stops them and
    sends the stop command.
    """

    def __init__(self, node_name: str = 'qball_driver', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        values = self._declare_parameters()
        if self.get_parameter('use_sim_time').value:
            raise DriverStartError('use_sim_time is true: qball_driver drives hardware and runs '
                                   'on wall time only (set use_sim_time: false)')
        self._config = self._build_config(values)
        cfg = self._config
        self._counters = DiagnosticCounters(self, hardware_id=f'qball{cfg.uav_id}')
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._governor = SetpointGovernor(cfg.box, cfg.setpoint_timeout_s)
        self._own = self._make_body('uav', cfg.rigid_body_id, cfg.child_frame_id,
                                    self.create_publisher(Odometry, ODOM_TOPIC, ODOM_QOS))
        self._targets = [
            self._make_body(f'target{k}', body_id, f'target{k}/base_link',
                            self.create_publisher(Odometry, target_odom_topic(k), ODOM_QOS))
            for k, body_id in enumerate(cfg.target_rigid_body_ids, start=1)]
        self._bodies = [self._own, *self._targets]
        self._setpoint_sub = self.create_subscription(
            PointStamped, SETPOINT_TOPIC, self._on_setpoint, SETPOINT_QOS)
        self._frame_lock = threading.Lock()
        self._frames: deque[FrameSample] = deque(maxlen=FRAME_QUEUE_DEPTH)
        self._frames_dropped = 0
        self._frame_gc = self.create_guard_condition(self._on_frames)
        self._last_frame_number: int | None = None
        self._latency_unknown = 0
        self._last_mode = CommandMode.NONE
        self._started = False
        self._shut_down = False
        try:
            natnet_config = NatNetClientConfig(
                server_address=cfg.natnet_server_address,
                command_port=cfg.natnet_command_port, data_port=cfg.natnet_data_port,
                multicast_group=cfg.natnet_multicast_group,
                local_address=cfg.natnet_local_address,
                keepalive_period_s=cfg.natnet_keepalive_period_s,
                stream_timeout_s=cfg.mocap_timeout_s,
                connect_retry_s=cfg.natnet_connect_retry_s,
                client_name=f'uav_tactics qball_driver uav{cfg.uav_id}')
        except ValueError as err:
            raise DriverStartError(f'natnet client: {err}') from None
        self._natnet = NatNetClient(natnet_config, on_frame=self._on_natnet_frame,
                                    receive_clock=time.time)
        try:
            link_config = GumstixLinkConfig(
                uri=cfg.gumstix_uri, role=cfg.gumstix_role, layout=cfg.layout,
                connect_timeout_s=cfg.gumstix_connect_timeout_s,
                backoff_initial_s=cfg.gumstix_backoff_initial_s,
                backoff_max_s=max(cfg.gumstix_backoff_max_s, cfg.gumstix_backoff_initial_s))
        except ValueError as err:
            raise DriverStartError(f'gumstix link: {err}') from None
        self._link = GumstixLink(link_config)
        self._link_connected = False
        # Steady clock: a wall-clock step (NTP) must not stall or burst the setpoint stream.
        self._link_timer = self.create_timer(1.0 / cfg.setpoint_rate_hz, self._on_link_tick,
                                             clock=self._steady)
        self._diag_timer = self.create_timer(1.0, self._on_diagnostics, clock=self._steady)
        mode = (f'multicast {cfg.natnet_multicast_group}' if cfg.natnet_multicast_group
                else 'unicast')
        self.get_logger().info(
            f'uav{cfg.uav_id}: rigid body {cfg.rigid_body_id}, NatNet '
            f'{cfg.natnet_server_address}:{cfg.natnet_command_port} ({mode}), '
            f'up_axis {cfg.up_axis}, Gumstix {cfg.gumstix_uri} as {cfg.gumstix_role} in '
            f'{cfg.gumstix_frame} frame at {cfg.setpoint_rate_hz:g} Hz, box x{list(cfg.box.x_m)} '
            f'y{list(cfg.box.y_m)} z{list(cfg.box.z_m)}, mocap timeout {cfg.mocap_timeout_s:g} s, '
            f'targets {list(cfg.target_rigid_body_ids)}')

    # ------------------------------------------------------------------ set-up
    def _declare_parameters(self) -> dict[str, Any]:
        values: dict[str, Any] = {}
        for spec in PARAMETERS:
            descriptor = _descriptor(spec)
            try:
                if spec.default is None:
                    param = self.declare_parameter(spec.name, Parameter.Type.INTEGER_ARRAY,
                                                   descriptor)
                else:
                    param = self.declare_parameter(spec.name, spec.default, descriptor)
            except (InvalidParameterValueException, InvalidParameterTypeException,
                    ParameterException) as err:
                hint = ''
                if spec.choices and isinstance(err, InvalidParameterTypeException):
                    hint = (' (quote it: in YAML and in -p a bare y, n, on or off reads as '
                            "a bool; write up_axis: 'y')")
                raise DriverStartError(f'parameter {spec.name}: {err}{hint}') from None
            try:
                value = param.value
            except ParameterUninitializedException:
                value = None
            if spec.default is None and value is not None:
                value = [int(v) for v in value]
            if spec.name in _BOOL_TOLERANT and value is True:
                self.get_logger().warning(
                    f'parameter {spec.name} was read as boolean true (an unquoted y in YAML or '
                    f'-p): taken as y; quote the value in YAML')
                value = 'y'
            if spec.choices and value not in spec.choices:
                raise DriverStartError(f'parameter {spec.name} must be one of '
                                       f'{list(spec.choices)}; got {value!r}')
            values[spec.name] = value
        return values

    def _build_config(self, values: dict[str, Any]) -> DriverConfig:
        setpoint_box = None
        scenario_file = values['scenario_file']
        if scenario_file:
            from uav_tactics_control.scenario import load_scenario
            try:
                scenario = load_scenario(scenario_file)
            except (OSError, ValueError) as err:
                raise DriverStartError(f'scenario_file {scenario_file!r}: {err}') from None
            b = scenario.setpoint_box
            setpoint_box = ArenaBox(tuple(b.x_m), tuple(b.y_m), tuple(b.z_m))
        try:
            return config_from_parameters(values, setpoint_box)
        except ValueError as err:
            raise DriverStartError(str(err)) from None

    def _make_body(self, label: str, rigid_body_id: int, child_frame_id: str,
                   publisher: Any) -> _Body:
        cfg = self._config
        return _Body(label, rigid_body_id, child_frame_id, publisher,
                     BodyTracker(cfg.mocap_timeout_s, cfg.recovery_frames),
                     VelocityEstimator(cfg.velocity_time_constant_s, cfg.velocity_max_gap_s))

    @property
    def config(self) -> DriverConfig:
        """Return the validated configuration."""
        return self._config

    def start(self) -> None:
        """Start the NatNet client and the Gumstix link threads (idempotent)."""
        if self._started:
            return
        self._started = True
        self._link.start()
        try:
            self._natnet.start()
        except OSError as err:
            raise DriverStartError(f'cannot open the NatNet sockets: {err}') from None

    def gumstix_local_address(self, timeout_s: float = 2.0) -> tuple[str, int] | None:
        """Return the Gumstix link's bound address (server role; port 0 resolved)."""
        return self._link.wait_bound(timeout_s)

    # ------------------------------------------------------------------ NatNet side
    def _on_natnet_frame(self, sample: FrameSample) -> None:
        # NatNet client thread: store and wake the executor; nothing else.
        with self._frame_lock:
            if len(self._frames) == self._frames.maxlen:
                self._frames_dropped += 1
            self._frames.append(sample)
        try:
            self._frame_gc.trigger()
        except Exception:  # noqa: B902 - the node is being destroyed
            pass

    def _on_frames(self) -> None:
        with self._frame_lock:
            frames = list(self._frames)
            self._frames.clear()
        for sample in frames:
            self._process_frame(sample)

    def _process_frame(self, fs: FrameSample) -> None:
        cfg = self._config
        frame = fs.frame
        if frame.frame_number == self._last_frame_number:
            self._counters.duplicate('natnet')
            return
        self._last_frame_number = frame.frame_number
        self._counters.accept('natnet')
        stamp_s, used = capture_time_s(fs.receive_time_s, fs.latency_s, cfg.max_latency_s)
        if not used:
            self._latency_unknown += 1
        for body in self._bodies:
            rb = frame.rigid_body(body.rigid_body_id)
            sample: BodySample | None = None
            if rb is not None and rb.tracking_valid:
                sample = body_sample_from_motive(
                    rb.position, rb.quaternion_xyzw, cfg.up_axis, stamp_s,
                    mean_error_m=rb.mean_error, motive_time_s=frame.timestamp_s,
                    frame_number=frame.frame_number)
            event = body.tracker.on_frame(fs.receive_monotonic_s, sample, rb is not None,
                                          rb.tracking_valid if rb is not None else False)
            if event is not None:
                self._on_track_event(body, event)
            if sample is None:
                continue
            linear, angular = body.velocity.update(sample)
            if body.tracker.publishable:
                body.publisher.publish(self._odometry(body, sample, linear, angular))

    def _odometry(self, body: _Body, sample: BodySample, linear: Any, angular: Any) -> Odometry:
        msg = Odometry()
        msg.header.stamp = Time(nanoseconds=int(round(sample.capture_time_s * 1e9))).to_msg()
        msg.header.frame_id = 'world'
        msg.child_frame_id = body.child_frame_id
        p = msg.pose.pose.position
        p.x, p.y, p.z = sample.position_m
        q = msg.pose.pose.orientation
        q.x, q.y, q.z, q.w = sample.quaternion_xyzw
        if math.isfinite(sample.mean_error_m) and sample.mean_error_m > 0.0:
            var = sample.mean_error_m ** 2
            msg.pose.covariance[0] = msg.pose.covariance[7] = msg.pose.covariance[14] = var
        t = msg.twist.twist
        t.linear.x, t.linear.y, t.linear.z = (float(v) for v in linear)
        t.angular.x, t.angular.y, t.angular.z = (float(v) for v in angular)
        return msg

    def _on_track_event(self, body: _Body, event: TrackEvent) -> None:
        cfg = self._config
        prefix = 'mocap' if body is self._own else body.label
        if event.kind == 'lost':
            body.velocity.reset()
            self._counters.count(f'{prefix}/{event.reason.value}_events')
            last = body.tracker.last_valid
            where = '' if last is None else ' at ({:.3f}, {:.3f}, {:.3f})'.format(
                *last.position_m)
            action = ('; the Gumstix holds the last valid position' if body is self._own
                      else '')
            why = event.reason.value
            if why == 'timeout':
                why = f'no valid frame for {cfg.mocap_timeout_s:g} s'
            self.get_logger().warning(
                f'{body.label} rigid body {body.rigid_body_id} lost ({why}): odometry '
                f'stopped{where}{action}', throttle_duration_sec=1.0)
        elif event.kind == 'recovered':
            self._counters.count(f'{prefix}/recoveries')
            self.get_logger().info(
                f'{body.label} rigid body {body.rigid_body_id} tracked again after '
                f'{event.lost_for_s:.2f} s: odometry resumed', throttle_duration_sec=1.0)
        elif event.kind == 'acquired':
            self.get_logger().info(
                f'{body.label} rigid body {body.rigid_body_id} acquired', once=True)

    # ------------------------------------------------------------------ setpoint side
    def _on_setpoint(self, msg: PointStamped) -> None:
        if msg.header.frame_id not in ('world', ''):
            self._counters.reject(SETPOINT_TOPIC, 'frame_id')
            self.get_logger().warning(
                f'setpoint in frame {msg.header.frame_id!r} rejected (expected world)',
                throttle_duration_sec=1.0)
            return
        point = (msg.point.x, msg.point.y, msg.point.z)
        accepted, clamped = self._governor.set_setpoint(point, time.monotonic())
        if not accepted:
            self._counters.reject(SETPOINT_TOPIC, 'non_finite')
            self.get_logger().warning('non-finite setpoint rejected', throttle_duration_sec=1.0)
            return
        self._counters.accept(SETPOINT_TOPIC)
        if clamped:
            self._counters.out_of_range(SETPOINT_TOPIC)
            self.get_logger().warning(
                'setpoint ({:.3f}, {:.3f}, {:.3f}) outside the arena box: clamped'.format(*point),
                throttle_duration_sec=1.0)

    def _on_link_tick(self) -> None:
        # Frames that arrived but wait for the executor are not missing: process them before
        # judging the timeout (a busy executor must not declare a false mocap loss).
        self._on_frames()
        now = time.monotonic()
        connected = self._link.connected
        if connected != self._link_connected:
            self._link_connected = connected
            stats = self._link.stats()
            if connected:
                self.get_logger().info(f'Gumstix link up: peer {stats.peer}, '
                                       f'{stats.connects} connect(s)')
            else:
                self.get_logger().warning(f'Gumstix link down ({stats.last_error}): '
                                          'reconnecting with backoff')
        for body in self._bodies:
            event = body.tracker.on_tick(now)
            if event is not None:
                self._on_track_event(body, event)
        command = self._governor.command(self._own.tracker, now)
        if command.mode is not self._last_mode:
            self._on_mode_change(self._last_mode, command.mode)
            self._last_mode = command.mode
        if command.mode is CommandMode.HOLD_MOCAP:
            self.get_logger().warning(
                f'rigid body {self._own.rigid_body_id} not tracked '
                f'({self._own.tracker.reason.value}) for '
                f'{self._own.tracker.age_s(now):.1f} s: odometry stopped, holding',
                throttle_duration_sec=2.0)
        if command.mode is CommandMode.NONE or command.position_m is None:
            self.get_logger().info(
                f'waiting for the first valid pose of rigid body {self._own.rigid_body_id}',
                throttle_duration_sec=5.0)
            return
        self._send(command.position_m)

    def _send(self, position_world: tuple[float, float, float]) -> bool:
        cfg = self._config
        x, y, z = setpoint_to_gumstix_frame(position_world, cfg.gumstix_frame, cfg.up_axis)
        measured = None
        last = self._own.tracker.last_valid
        layout = cfg.layout
        if last is not None and any(i is not None for i in (
                layout.measured_x_index, layout.measured_y_index, layout.measured_z_index,
                layout.measured_yaw_index)):
            mx, my, mz = setpoint_to_gumstix_frame(last.position_m, cfg.gumstix_frame,
                                                   cfg.up_axis)
            measured = (mx, my, mz, yaw_from_quaternion(last.quaternion_xyzw))
        return self._link.send_setpoint(x, y, z, cfg.yaw_setpoint_rad, measured)

    def _on_mode_change(self, old: CommandMode, new: CommandMode) -> None:
        self._counters.count(f'mode/{new.value}')
        text = {CommandMode.TRACK: 'forwarding the controller setpoints',
                CommandMode.HOLD_MOCAP: 'mocap lost: holding the last valid position',
                CommandMode.HOLD_SETPOINT: 'no fresh setpoint: holding the current position',
                CommandMode.NONE: 'no valid pose: sending nothing'}[new]
        if new is CommandMode.HOLD_MOCAP:
            self.get_logger().warning(f'mode {old.value} -> {new.value}: {text}')
        else:
            self.get_logger().info(f'mode {old.value} -> {new.value}: {text}')

    # ------------------------------------------------------------------ diagnostics
    def _on_diagnostics(self) -> None:
        c = self._counters
        n = self._natnet.stats()
        for key in ('frames_received', 'parse_errors', 'stream_timeouts', 'stream_recoveries',
                    'frame_gaps', 'frames_out_of_order', 'connects_sent',
                    'frames_before_server_info', 'foreign_packets', 'callback_errors'):
            c.set_value(f'natnet/{key}', getattr(n, key))
        c.set_value('natnet/streaming', n.streaming)
        c.set_value('natnet/frames_dropped_queue', self._frames_dropped)
        c.set_value('natnet/latency_unknown', self._latency_unknown)
        g = self._link.stats()
        for key in ('sent', 'dropped', 'send_errors', 'connects', 'reconnects',
                    'connect_failures', 'disconnects'):
            c.set_value(f'gumstix/{key}', getattr(g, key))
        c.set_value('gumstix/connected', g.connected)
        if not g.connected:
            self.get_logger().warning(
                f'Gumstix link {self._config.gumstix_uri} ({self._config.gumstix_role}) not '
                f'connected: {g.last_error or "waiting for the peer"}', throttle_duration_sec=5.0)
        if not n.streaming:
            self.get_logger().warning(
                f'no NatNet frames from {self._config.natnet_server_address}:'
                f'{self._config.natnet_command_port}: {n.last_error or "waiting"}',
                throttle_duration_sec=5.0)
        c.set_value('setpoint/clamped', self._governor.clamped_count)
        c.set_value('mode', self._governor.mode.value)
        for body in self._bodies:
            prefix = 'mocap' if body is self._own else body.label
            c.set_value(f'{prefix}/state', body.tracker.state.value)
            c.set_value(f'{prefix}/reason', body.tracker.reason.value)
        ok = self._own.tracker.publishable and g.connected
        level = DiagnosticStatus.OK if ok else DiagnosticStatus.WARN
        message = 'ok' if ok else ', '.join(
            t for t, bad in (('mocap ' + self._own.tracker.state.value,
                              not self._own.tracker.publishable),
                             ('gumstix disconnected', not g.connected)) if bad)
        c.publish(level, message)

    # ------------------------------------------------------------------ shutdown
    def shutdown_hardware(self) -> None:
        """Send the stop command (after a final hold command) and stop both threads."""
        if self._shut_down:
            return
        self._shut_down = True
        last = self._own.tracker.last_valid
        if last is not None:
            hold, _ = self._config.box.clamp(last.position_m)
            self._send(hold)  # the stop command repeats this last command with the stop flag
        sent = self._link.stop(send_stop=True)
        self._natnet.stop()
        # Not the node's logger: after Ctrl-C the context (and /rosout) is already gone.
        rclpy.logging.get_logger(self.get_name()).info(
            f'Gumstix stop command {"sent" if sent else "not sent (no peer)"}')

    def destroy_node(self) -> None:
        """Stop the hardware threads (stop command to the Gumstix), then destroy the node."""
        try:
            self.shutdown_hardware()
        finally:
            super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run one qball_driver until Ctrl-C; exit 2 with a clear message on a bad configuration."""
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:  # rcl refused the arguments (e.g. a broken --params-file)
        print(f'qball_driver: invalid arguments: {exc}', file=sys.stderr)
        return 2
    node = None
    status = 0
    try:
        node = QballDriverNode()
        node.start()
        rclpy.spin(node)
    except DriverStartError as err:
        rclpy.logging.get_logger('qball_driver').fatal(f'qball_driver cannot start: {err}')
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
