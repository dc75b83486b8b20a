"""
Hardware-in-the-loop on loopback: fake_motive + the real qball_driver + fake_gumstix.

Every process is a subprocess in its own process group on 127.0.0.1 with ephemeral ports; the
test itself is an rclpy node in a private context that publishes ``/uav1/setpoint`` and reads
``/uav1/odom``, ``/target1/odom`` and ``/diagnostics``. One run per (up_axis, driver's
gumstix_role, gumstix_frame, NatNet version): a setpoint step moves the simulated vehicle and
comes back on odom with the right axes; an untracked body and a stopped fake_motive each stop
odom within mocap_timeout_s while the Gumstix gets the last valid position; both recover without
a restart; fake_gumstix is killed and started again and the link reconnects; Ctrl-C on the
driver sends the stop command. The only fixed waits are the windows in which the test asserts
that nothing arrives (no odometry while the body is lost); every other wait is a bounded spin
until an event.
"""

import math
import os
from pathlib import Path
import signal
import socket
import subprocess
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
import pytest
from qball_driver.driver_core import PARAMETER_NAMES, PARAMETERS
from qball_driver.driver_node import DriverStartError, QballDriverNode
from qball_driver.emulator_process import EmulatorProcess
from qball_driver.natnet import parse_packet, Version
from qball_driver.natnet_client import FrameSample
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from uav_tactics_control.ros_common import DIAGNOSTICS_QOS, ODOM_QOS, SETPOINT_QOS

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[3]
DRIVER = ROOT / 'install' / 'lib' / 'qball_driver' / 'qball_driver'
LOOPBACK = '127.0.0.1'
# Long enough that a loaded 2-core CI machine does not starve the stream into a real timeout.
MOCAP_TIMEOUT_S = 0.35
STOP_INDEX = 5
INITIAL = (0.3, -0.4, 1.0)
STEP = (0.7, -0.7, 1.25)        # dx +0.4, dy -0.3, dz +0.25: distinct signs and sizes
TARGET_ID = 4
TARGET = (1.0, 0.5, 0.2)        # ENU [m], moving at TARGET_V [m/s]
TARGET_V = (0.1, 0.0, 0.0)
TARGET_ARG = f'{TARGET_ID}:{",".join(map(str, TARGET))}:{",".join(map(str, TARGET_V))}'


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((LOOPBACK, 0))
        return sock.getsockname()[1]


def control(pose_port: int, command: str) -> str:
    """Send a control datagram to fake_motive and return its reply."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(2.0)
        sock.sendto(f'CTL {command}'.encode(), (LOOPBACK, pose_port))
        return sock.recvfrom(1024)[0].decode()


class DriverProcess:
    """The qball_driver executable in its own process group; stderr/stdout kept in a file."""

    def __init__(self, args: list[str], log_path: Path) -> None:
        self._log = open(log_path, 'w+', encoding='utf-8')  # noqa: SIM115 - closed in stop()
        env = dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM='0', PYTHONUNBUFFERED='1')
        self.process = subprocess.Popen([str(DRIVER), *args], stdout=self._log,
                                        stderr=subprocess.STDOUT, env=env,
                                        start_new_session=True)
        self.returncode: int | None = None

    def interrupt(self, timeout_s: float = 10.0) -> int:
        """Stop like ros2 launch: SIGINT, then SIGTERM, then SIGKILL; return the exit code."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.process.poll() is not None:
                break
            try:
                os.killpg(self.process.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                continue
        self.returncode = self.process.wait()
        return self.returncode

    def log(self) -> str:
        self._log.flush()
        self._log.seek(0)
        return self._log.read()

    def stop(self) -> None:
        self.interrupt(5.0)
        self._log.close()


class Probe(Node):
    """The test's own node: publishes setpoints at 20 Hz, records odom and diagnostics."""

    def __init__(self, context: Context) -> None:
        super().__init__('hil_probe', context=context)
        self.setpoint: tuple[float, float, float] = INITIAL
        self.odom: list[tuple[float, Odometry]] = []
        self.target_odom: list[Odometry] = []
        self.diagnostics: dict[str, str] = {}
        self._pub = self.create_publisher(PointStamped, '/uav1/setpoint', SETPOINT_QOS)
        self.create_subscription(Odometry, '/uav1/odom', self._on_odom, ODOM_QOS)
        self.create_subscription(Odometry, '/target1/odom', self.target_odom.append, ODOM_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                 DIAGNOSTICS_QOS)
        self.create_timer(0.05, self._publish)

    def _publish(self) -> None:
        msg = PointStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'world'
        msg.point.x, msg.point.y, msg.point.z = self.setpoint
        self._pub.publish(msg)

    def _on_odom(self, msg: Odometry) -> None:
        self.odom.append((time.time(), msg))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == '/uav1/qball_driver':
                self.diagnostics = {kv.key: kv.value for kv in status.values}

    def odom_after(self, t_wall: float) -> list[Odometry]:
        """Return the odometry stamped after ``t_wall`` [s, wall clock]."""
        return [m for _, m in self.odom if stamp_s(m) > t_wall]


def stamp_s(msg: Odometry) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def position(msg: Odometry) -> tuple[float, float, float]:
    p = msg.pose.pose.position
    return (p.x, p.y, p.z)


class Hil:
    """The three processes of one run, the probe, and bounded waits that keep ROS spinning."""

    def __init__(self, tmp_path: Path, up_axis: str, driver_role: str, frame: str,
                 natnet_version: str) -> None:
        self.tmp_path = tmp_path
        self.natnet_version = natnet_version
        self.up_axis = up_axis
        self.driver_role = driver_role
        self.frame = frame
        self.context = Context()
        rclpy.init(context=self.context)
        self.probe = Probe(self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.probe)
        self.motive: EmulatorProcess | None = None
        self.gumstix: EmulatorProcess | None = None
        self.driver: DriverProcess | None = None
        self.command_port = 0
        self.pose_port = 0
        self.gumstix_uri = ''
        self._procs: list[Any] = []

    # --------------------------------------------------------------- processes
    def start_motive(self) -> None:
        self.motive = EmulatorProcess('fake_motive', [
            '--command-port', str(self.command_port), '--pose-port', str(self.pose_port),
            '--up-axis', self.up_axis, '--body', '1:uav1', '--natnet-version', self.natnet_version,
            '--target', TARGET_ARG],
            cwd=ROOT).start()
        self._procs.append(self.motive)
        self.command_port = int(self.motive.ready['command_port'])
        self.pose_port = int(self.motive.ready['pose_port'])

    def start_gumstix(self) -> None:
        role = 'server' if self.driver_role == 'client' else 'client'
        if not self.gumstix_uri:
            port = 0 if role == 'server' else free_tcp_port()
            self.gumstix_uri = f'tcpip://{LOOPBACK}:{port}'
        self.gumstix = EmulatorProcess('fake_gumstix', [
            '--uri', self.gumstix_uri, '--role', role, '--rigid-body-id', '1',
            '--motive-pose-port', str(self.pose_port), '--up-axis', self.up_axis,
            '--setpoint-frame', self.frame, '--initial', ','.join(map(str, INITIAL)),
            '--stop-index', str(STOP_INDEX), '--log-setpoints'], cwd=ROOT).start()
        self._procs.append(self.gumstix)
        if role == 'server':
            self.gumstix_uri = f'tcpip://{LOOPBACK}:{int(self.gumstix.ready["port"])}'

    def start_driver(self) -> None:
        params = {
            'uav_id': 1, 'natnet_server_address': LOOPBACK,
            'natnet_command_port': self.command_port, 'up_axis': self.up_axis,
            'mocap_timeout_s': MOCAP_TIMEOUT_S, 'gumstix_uri': self.gumstix_uri,
            'gumstix_role': self.driver_role, 'gumstix_frame': self.frame,
            'gumstix_stop_index': STOP_INDEX, 'gumstix_backoff_max_s': 0.2,
            'setpoint_timeout_s': 1.5,  # the probe's 20 Hz stream may stall on a loaded host
            'natnet_connect_retry_s': 0.2, 'target_rigid_body_ids': [TARGET_ID]}
        args = ['--ros-args', '-r', '__ns:=/uav1', '-r', '__node:=qball_driver',
                '--params-file', str(ROOT / 'config' / 'qball_driver_lab.yaml')]
        for key, value in params.items():
            text = f"'{value}'" if isinstance(value, str) else str(value)  # 'y' is not true
            args += ['-p', f'{key}:={text}']
        self.driver = DriverProcess(args, self.tmp_path / f'driver_{self.up_axis}.log')
        self._procs.append(self.driver)

    def stop_emulator(self, proc: EmulatorProcess, crash: bool = False) -> None:
        """Stop (or, with ``crash``, SIGKILL) one emulator; close() will not stop it again."""
        self._procs.remove(proc)
        if crash:
            proc.kill()
        else:
            proc.stop()

    def close(self) -> None:
        errors = []
        for proc in reversed(self._procs):
            try:
                proc.stop()
            except Exception as err:  # noqa: B902 - stop everything, report afterwards
                errors.append(err)
        self.executor.shutdown()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.context)
        if errors:
            raise errors[0]

    # --------------------------------------------------------------- waiting
    def wait(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Spin until ``condition`` holds; fail with ``what`` and the driver log at the timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)
            if condition():
                return
            if self.driver is not None and self.driver.process.poll() is not None \
                    and self.driver.returncode is None:
                pytest.fail(f'the driver exited ({self.driver.process.returncode}) while '
                            f'waiting for {what}\n--- driver log ---\n{self.driver.log()}')
        pytest.fail(f'timed out after {timeout_s} s waiting for {what}\n{self.report()}')

    def report(self) -> str:
        """Return the end of the driver log and the first emulator events (failure messages)."""
        log = self.driver.log()[-3000:] if self.driver is not None else ''
        events = self.gumstix.events[:8] if self.gumstix is not None else []
        return f'--- driver log ---\n{log}\n--- fake_gumstix events ---\n{events}'

    def spin_for(self, duration_s: float) -> None:
        """Keep the probe running (publishing, recording) for ``duration_s``."""
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.02)

    def setpoints_received(self, start: int = 0) -> list[tuple[float, float, float]]:
        """Return the ENU setpoints fake_gumstix received (events from index ``start``)."""
        out = []
        for event in self.gumstix.events[start:]:
            if event.get('event') == 'setpoint':
                v = event['values']
                p = (v[0], v[1], v[2])
                if self.frame == 'motive' and self.up_axis == 'y':
                    p = (p[0], -p[2], p[1])  # Motive Y-up -> ENU
                out.append(p)
        return out

    def expect_hold(self, last_valid: tuple[float, float, float]) -> None:
        """Check that fake_gumstix gets (and keeps getting) the last valid position [m, ENU]."""
        self.wait(lambda: any(close_to(p, last_valid, 0.02)
                              for p in self.setpoints_received()[-1:]), 5.0,
                  f'the hold at the last valid position {last_valid}')
        mark = len(self.gumstix.events)
        self.wait(lambda: len(self.setpoints_received(mark)) >= 5, 5.0, 'more hold messages')
        held = self.setpoints_received(mark)
        assert all(close_to(p, last_valid, 0.02) for p in held), (held[:3], last_valid)

    def diag(self, key: str, default: str = '') -> str:
        return self.probe.diagnostics.get(key, default)


def close_to(a: tuple[float, ...], b: tuple[float, ...], tol: float) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b))


@pytest.fixture
def hil_factory(tmp_path: Path):
    runs: list[Hil] = []

    def make(up_axis: str, driver_role: str, frame: str, natnet_version: str) -> Hil:
        run = Hil(tmp_path, up_axis, driver_role, frame, natnet_version)
        runs.append(run)
        return run

    try:
        yield make
    finally:
        for run in runs:
            run.close()


@pytest.mark.skipif(not DRIVER.is_file(), reason='workspace not built: run scripts/setup')
@pytest.mark.parametrize(('up_axis', 'driver_role', 'frame', 'natnet_version'),
                         [('y', 'client', 'motive', '3.0'), ('z', 'server', 'world', '4.1')])
def test_hil_loop(hil_factory: Callable[..., Hil], up_axis: str, driver_role: str,
                  frame: str, natnet_version: str) -> None:
    hil = hil_factory(up_axis, driver_role, frame, natnet_version)
    probe = hil.probe
    hil.start_motive()
    # The vehicle first: fake_motive streams an announced body at the origin until the first
    # pose of fake_gumstix arrives. A client-role fake_gumstix retries until the driver listens.
    hil.start_gumstix()
    hil.start_driver()

    # 1. Odometry comes back in ENU where the vehicle starts (the axis conversion of poses).
    hil.wait(lambda: len(probe.odom) >= 10, 20.0, 'odometry from the driver')
    first = probe.odom[-1][1]
    assert first.header.frame_id == 'world'
    assert first.child_frame_id == 'uav1/base_link'
    assert close_to(position(first), INITIAL, 0.02), (position(first), hil.report())
    q = first.pose.pose.orientation
    assert close_to((q.x, q.y, q.z, abs(q.w)), (0.0, 0.0, 0.0, 1.0), 1e-3)

    # The target rigid body comes out on /target1/odom, in ENU, with its velocity.
    hil.wait(lambda: len(probe.target_odom) >= 30, 5.0, '/target1/odom')
    target = probe.target_odom[-1]
    assert target.child_frame_id == 'target1/base_link'
    assert close_to(position(target)[1:], TARGET[1:], 0.01), position(target)
    recent = probe.target_odom[-20:]
    mean_v = [sum(getattr(m.twist.twist.linear, a) for m in recent) / len(recent)
              for a in 'xyz']
    assert close_to(tuple(mean_v), TARGET_V, 0.03), mean_v

    # 2. A setpoint step moves the vehicle the right way on every axis.
    probe.setpoint = STEP
    hil.wait(lambda: any(close_to(p, STEP, 1e-6) for p in hil.setpoints_received()), 10.0,
             'the step setpoint at fake_gumstix (in the Gumstix frame)')

    def moved_enough() -> bool:
        p = position(probe.odom[-1][1])
        return all((pi - p0) / (s - p0) >= 0.3 for pi, p0, s in zip(p, INITIAL, STEP))

    hil.wait(moved_enough, 12.0, 'the vehicle to move 30 % of the step on every axis')
    mid = probe.odom[-1][1]
    for pi, p0, s in zip(position(mid), INITIAL, STEP):
        assert (pi - p0) * (s - p0) > 0.0  # each axis moved toward its own setpoint
    v = mid.twist.twist.linear  # heading 0: the child frame is aligned with world
    assert v.x > 0.02 and v.y < -0.01 and v.z > 0.01, (v.x, v.y, v.z)

    # 3. Untracked body: odom stops within mocap_timeout_s and the Gumstix holds.
    assert control(hil.pose_port, 'untrack 1').startswith('OK')
    t_untrack = time.time()
    away = (-0.5, 0.5, 1.5)
    probe.setpoint = away  # must NOT be forwarded while the body is lost
    hil.spin_for(MOCAP_TIMEOUT_S + 0.15)  # odometry already in flight lands
    hil.expect_hold(position(probe.odom[-1][1]))
    hil.spin_for(MOCAP_TIMEOUT_S)
    late = probe.odom_after(t_untrack + MOCAP_TIMEOUT_S)
    assert late == [], f'{len(late)} odometry messages after the body became untracked'
    hil.wait(lambda: hil.diag('mode') == 'hold_mocap'
             and int(hil.diag('mocap/untracked_events', '0')) >= 1, 5.0,
             'diagnostics to report the hold on an untracked body')

    # 4. Recovery without a restart: odom resumes and the setpoints flow again.
    mark = len(hil.gumstix.events)
    assert control(hil.pose_port, 'track 1').startswith('OK')
    t_track = time.time()
    hil.wait(lambda: len(probe.odom_after(t_track)) >= 5, 8.0, 'odometry after re-tracking')
    hil.wait(lambda: any(close_to(p, away, 1e-6) for p in hil.setpoints_received(mark)), 8.0,
             'the controller setpoint forwarded again after recovery')

    # A setpoint outside the arena box is clamped and counted; a non-finite one is rejected.
    # (Published continuously: a depth-1 reader may overwrite a single sample under load.)
    mark = len(hil.gumstix.events)
    probe.setpoint = (math.nan, 0.0, 1.0)
    hil.wait(lambda: int(hil.diag('rejected/setpoint/non_finite', '0')) >= 1, 8.0,
             'diagnostics to count the non-finite setpoint as rejected')
    assert all(math.isfinite(c) for p in hil.setpoints_received(mark) for c in p)
    probe.setpoint = (5.0, -0.2, 1.0)
    hil.wait(lambda: any(close_to(p, (2.5, -0.2, 1.0), 1e-6)
                         for p in hil.setpoints_received(mark)), 8.0,
             'the clamped setpoint (x 5.0 -> 2.5) at fake_gumstix')
    assert all(p[0] <= 2.5 for p in hil.setpoints_received(mark))
    hil.wait(lambda: int(hil.diag('out_of_range/setpoint', '0')) >= 1, 5.0,
             'diagnostics to count the clamped setpoint')

    # 5. fake_motive stops: odom stops, the driver holds; a new fake_motive is picked up.
    hil.stop_emulator(hil.motive)
    t_stop = time.time()
    probe.setpoint = STEP
    hil.spin_for(MOCAP_TIMEOUT_S + 0.15)
    assert probe.odom_after(t_stop) == []
    hil.expect_hold(position(probe.odom[-1][1]))
    hil.wait(lambda: int(hil.diag('mocap/timeout_events', '0')) >= 1, 5.0,
             'diagnostics to count the mocap timeout')
    hil.start_motive()  # same command and pose ports
    t_restart = time.time()
    hil.wait(lambda: len(probe.odom_after(t_restart)) >= 5, 10.0,
             'odometry from the restarted fake_motive')
    mark = len(hil.gumstix.events)
    hil.wait(lambda: any(close_to(p, STEP, 1e-6) for p in hil.setpoints_received(mark)), 8.0,
             'setpoints forwarded after the stream came back')

    # 6. fake_gumstix crashes and comes back: the link reconnects (either role).
    reconnects = int(hil.diag('gumstix/reconnects', '0'))
    hil.stop_emulator(hil.gumstix, crash=True)
    hil.start_gumstix()  # same URI
    hil.wait(lambda: hil.gumstix.wait_event(lambda e: e.get('event') == 'first_setpoint', 0.0)
             is not None, 10.0, 'setpoints at the restarted fake_gumstix')
    hil.wait(lambda: int(hil.diag('gumstix/reconnects', '0')) > reconnects, 5.0,
             'the driver to count the Gumstix reconnect')
    hil.wait(lambda: len(probe.odom_after(time.time() - 0.1)) >= 3, 5.0,
             'odometry after the Gumstix restart')

    # 7. Ctrl-C: the driver sends the stop command and exits cleanly.
    code = hil.driver.interrupt()
    assert code == 0, hil.driver.log()[-3000:]
    stop = hil.gumstix.wait_event(lambda e: e.get('event') == 'stop', 5.0)
    assert stop is not None, 'no stop command at fake_gumstix'
    assert 'Gumstix stop command sent' in hil.driver.log()


@pytest.mark.skipif(not DRIVER.is_file(), reason='workspace not built: run scripts/setup')
def test_driver_refuses_to_start_without_gumstix_uri(tmp_path: Path) -> None:
    driver = DriverProcess(['--ros-args', '-r', '__ns:=/uav1', '--params-file',
                            str(ROOT / 'config' / 'qball_driver_lab.yaml')],
                           tmp_path / 'refuse.log')
    try:
        code = driver.process.wait(30.0)
        assert code == 2
        assert 'gumstix_uri is not set' in driver.log()
    finally:
        driver.stop()


def test_node_declares_exactly_the_parameter_table() -> None:
    context = Context()
    rclpy.init(context=context)
    node = None
    try:
        overrides = [Parameter('gumstix_uri', value='tcpip://127.0.0.1:9')]
        node = QballDriverNode(context=context, parameter_overrides=overrides)  # not started
        names = set(node.list_parameters([], 0).names)
        assert names == set(PARAMETER_NAMES) | {'use_sim_time', 'start_type_description_service'}
        for spec, desc in zip(PARAMETERS, node.describe_parameters([p.name for p in PARAMETERS])):
            assert desc.description == spec.description and desc.read_only
            if spec.low is not None and isinstance(spec.default, float):
                assert desc.floating_point_range[0].from_value == spec.low
            elif spec.low is not None and isinstance(spec.default, int):
                assert desc.integer_range[0].to_value == int(spec.high)
        assert node.config.gumstix_uri == 'tcpip://127.0.0.1:9'
        with pytest.raises(DriverStartError, match='use_sim_time is true'):
            QballDriverNode(node_name='sim_time_driver', context=context, parameter_overrides=[
                *overrides, Parameter('use_sim_time', value=True)])
        # An unquoted y in a parameter file (YAML 1.1 reads it as true) still means 'y'.
        tolerant = QballDriverNode(node_name='bool_axis_driver', context=context,
                                   parameter_overrides=[*overrides,
                                                        Parameter('up_axis', value=True)])
        try:
            assert tolerant.config.up_axis == 'y'
        finally:
            tolerant.destroy_node()
        with pytest.raises(DriverStartError, match='up_axis must be one of'):
            QballDriverNode(node_name='false_axis_driver', context=context, parameter_overrides=[
                *overrides, Parameter('up_axis', value=False)])
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=context)


def _shared_fixture(name: str) -> Path:
    shared = Path(os.environ.get('UAV_TACTICS_SHARED') or ROOT.parent / 'shared')
    path = shared / 'fixtures' / 'natnet' / 'mje-nz_python_natnet' / name
    if not path.is_file():
        pytest.skip(f'shared NatNet fixture not found: {path}')
    return path


def test_real_capture_frame_becomes_capture_stamped_enu_odometry() -> None:
    # The captured NatNet 3.0 frame (RB 2, Y-up), handed to the node as its client would.
    packet = parse_packet(_shared_fixture('mocapframe_packet_v3.bin').read_bytes(), Version(3, 0))
    frame = packet.message
    latency = frame.system_latency_s(3312787)
    context = Context()
    rclpy.init(context=context)
    node = listener = None
    executor = SingleThreadedExecutor(context=context)
    try:
        node = QballDriverNode(context=context, namespace='/uav1', parameter_overrides=[
            Parameter('gumstix_uri', value='tcpip://127.0.0.1:9'),
            Parameter('rigid_body_id', value=2), Parameter('recovery_frames', value=1),
            Parameter('mocap_timeout_s', value=10.0)])  # no timeout during the test
        listener = Node('listener', context=context)
        got: list[Odometry] = []
        listener.create_subscription(Odometry, '/uav1/odom', got.append, ODOM_QOS)
        executor.add_node(node)
        executor.add_node(listener)

        def spin_until(condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
            deadline = time.monotonic() + timeout_s
            while not condition() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            return condition()

        assert spin_until(lambda: node.count_subscribers('/uav1/odom') >= 1)
        receive = 1_800_000_000.25
        mono = time.monotonic()
        sample = FrameSample(frame, receive, mono, latency, receive - latency)
        node._on_natnet_frame(sample)
        node._on_natnet_frame(sample)  # the same frame again: a duplicate, not published
        assert spin_until(lambda: len(got) >= 1)
        spin_until(lambda: False, 0.2)
        assert len(got) == 1
        odom = got[0]
        assert stamp_s(odom) == pytest.approx(receive - 5.495e-3, abs=2e-6)
        assert position(odom) == pytest.approx((0.1744466, 0.7343040, 1.4471314), abs=1e-6)
        q = odom.pose.pose.orientation
        assert math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y),
                                       1 - 2 * (q.y * q.y + q.z * q.z))) == pytest.approx(
            -61.3, abs=0.1)
        # The occluded capture (RB 7, tracked) does not carry RB 2: the body is lost at once.
        occluded = parse_packet(_shared_fixture('mocapframe_packet_occluded_v3.bin')
                                .read_bytes(), Version(3, 0)).message
        node._on_natnet_frame(FrameSample(occluded, receive + 0.01, mono + 0.01, None,
                                          receive + 0.01))
        assert spin_until(lambda: node._own.tracker.reason.value == 'absent', 2.0)
        spin_until(lambda: False, 0.2)
        assert len(got) == 1
    finally:
        executor.shutdown()
        for n in (node, listener):
            if n is not None:
                n.destroy_node()
        rclpy.shutdown(context=context)
