"""End-to-end tests of the emulators: link -> fake_gumstix -> fake_motive -> NatNet client."""

import math
import os
import signal
import socket
import time
from typing import Callable

import pytest
from qball_driver.emulator_process import EmulatorProcess
from qball_driver.fake_motive import encode_pose
from qball_driver.gumstix import GumstixLayout, GumstixLink, GumstixLinkConfig
from qball_driver.motive_frame import (
    enu_to_motive_position, enu_to_motive_quaternion, motive_to_enu_position,
    motive_to_enu_quaternion, quaternion_from_yaw, yaw_from_quaternion)
from qball_driver.natnet_client import NatNetClient, NatNetClientConfig

LOOPBACK = '127.0.0.1'
# A deliberately unusual layout: X_d at 1, Y_d at 0, heartbeat last, a stop flag at 4.
LAYOUT = GumstixLayout(n_doubles=6, x_index=1, y_index=0, z_index=2, yaw_index=3,
                       heartbeat_index=5, stop_index=4)
LAYOUT_ARGS = ['--n-doubles', '6', '--x-index', '1', '--y-index', '0', '--z-index', '2',
               '--yaw-index', '3', '--heartbeat-index', '5', '--stop-index', '4']


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind((LOOPBACK, 0))
        return sock.getsockname()[1]


def pump(link: GumstixLink, setpoint: tuple[float, float, float, float],
         condition: Callable[[], bool], timeout_s: float) -> bool:
    """Send the setpoint at ~50 Hz until the condition holds or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.send_setpoint(*setpoint)
        if condition():
            return True
        time.sleep(0.02)
    return condition()


def wait_for(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def test_frame_helpers_are_inverse_rotations() -> None:
    p = (0.1744, 1.4471, -0.7343)  # NATNET.md worked example (Y-up)
    assert motive_to_enu_position(p, 'y') == (0.1744, 0.7343, 1.4471)
    assert enu_to_motive_position(motive_to_enu_position(p, 'y'), 'y') == p
    assert motive_to_enu_position(p, 'z') == p
    q = quaternion_from_yaw(0.7)
    assert yaw_from_quaternion(motive_to_enu_quaternion(enu_to_motive_quaternion(q, 'y'),
                                                        'y')) == pytest.approx(0.7)
    # A 90 degree yaw about Motive's +Y (its vertical) is a 90 degree yaw about ENU +Z.
    assert yaw_from_quaternion(motive_to_enu_quaternion((0.0, 0.70710683, 0.0, 0.70710683),
                                                        'y')) == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match='up_axis'):
        motive_to_enu_position(p, 'x')


def _setpoint_events(gumstix: EmulatorProcess) -> list[dict]:
    return [e for e in gumstix.events if e.get('event') == 'setpoint']


@pytest.mark.parametrize('scheme', ['tcpip', 'udp'])
@pytest.mark.parametrize('link_role', ['client', 'server'])
def test_link_and_fake_gumstix_both_roles_layout_and_restart(
        scheme: str, link_role: str) -> None:
    gumstix_role = 'server' if link_role == 'client' else 'client'
    kind = socket.SOCK_STREAM if scheme == 'tcpip' else socket.SOCK_DGRAM
    if link_role == 'client':
        port = free_port(kind)
        link_uri = gumstix_uri = f'{scheme}://{LOOPBACK}:{port}'
    else:
        link_uri = f'{scheme}://{LOOPBACK}:0'
    link = GumstixLink(GumstixLinkConfig(link_uri, role=link_role, layout=LAYOUT,
                                         backoff_initial_s=0.02, backoff_max_s=0.2))
    gumstix = None
    try:
        link.start()
        if link_role == 'server':
            bound = link.wait_bound(5.0)
            assert bound is not None
            gumstix_uri = f'{scheme}://{LOOPBACK}:{bound[1]}'
        args = ['--uri', gumstix_uri, '--role', gumstix_role, '--log-setpoints',
                '--telemetry-rate-hz', '20', *LAYOUT_ARGS]
        gumstix = EmulatorProcess('fake_gumstix', args).start()
        assert pump(link, (1.5, -0.5, 1.0, 0.25), lambda: len(_setpoint_events(gumstix)) >= 3,
                    10.0)
        event = _setpoint_events(gumstix)[-1]
        values = event['values']
        assert values[1] == 1.5 and values[0] == -0.5 and values[2] == 1.0  # layout honoured
        assert values[3] == 0.25 and values[4] == 0.0 and values[5] == event['sequence'] >= 1
        sent_before = link.stats().sent
        # Kill the Gumstix and start it again on the same URI.
        gumstix.kill()
        gumstix = EmulatorProcess('fake_gumstix', args).start()
        assert pump(link, (2.0, 0.5, 1.2, 0.0),
                    lambda: any(e['values'][1] == 2.0 for e in _setpoint_events(gumstix)), 15.0)
        stats = link.stats()
        assert stats.sent > sent_before
        if scheme == 'tcpip' or link_role == 'server':
            assert stats.reconnects >= 1  # a new TCP connection, or a new UDP peer learnt
        assert link.stop()
        assert gumstix.wait_event(lambda e: e.get('event') == 'stop', 5.0) is not None
    finally:
        link.stop()
        if gumstix is not None:
            gumstix.stop()


@pytest.mark.parametrize('up_axis', ['y', 'z'])
def test_setpoint_step_moves_vehicle_and_comes_back_through_natnet(up_axis: str) -> None:
    natnet_port = free_port(socket.SOCK_DGRAM)
    motive = EmulatorProcess('fake_motive', ['--command-port', str(natnet_port),
                                             '--natnet-version', '4.1', '--body', '3:uav3',
                                             '--up-axis', up_axis]).start()
    gumstix = None
    link = None
    client = NatNetClient(NatNetClientConfig(server_address=LOOPBACK, command_port=natnet_port,
                                             local_address=LOOPBACK, stream_timeout_s=0.3,
                                             connect_retry_s=0.2))
    try:
        client.start()
        gumstix_port = free_port(socket.SOCK_STREAM)
        gumstix = EmulatorProcess('fake_gumstix', [
            '--uri', f'tcpip://{LOOPBACK}:{gumstix_port}', '--role', 'server',
            '--rigid-body-id', '3', '--motive-pose-port', str(motive.ready['pose_port']),
            '--up-axis', up_axis, '--initial', '0.5,0.5,0.0', '--initial-yaw-rad', '0.0']).start()
        link = GumstixLink(GumstixLinkConfig(f'tcpip://{LOOPBACK}:{gumstix_port}'))
        link.start()

        def enu() -> tuple[float, float, float] | None:
            sample = client.latest(3)
            if sample is None or not sample.body.tracking_valid:
                return None
            return motive_to_enu_position(sample.body.position, up_axis)

        assert wait_for(lambda: enu() is not None, 10.0)
        start = enu()
        assert start[2] == pytest.approx(0.0, abs=0.05)
        raw = client.latest(3).body.position
        # The altitude is on Motive's up axis: y for Y-up, z for Z-up.
        assert raw[1 if up_axis == 'y' else 2] == pytest.approx(start[2])
        # Step: R1 steady state is x = k_x/a_x * X_d = 1.75/1.7 * 1.0, y = Y_d, z = Z_d.
        target = (1.75 / 1.7 * 1.0, -0.5, 1.0)
        assert pump(link, (1.0, -0.5, 1.0, 0.5),
                    lambda: enu() is not None and all(
                        abs(a - b) < 0.1 for a, b in zip(enu(), target)), 20.0)
        enu_q = motive_to_enu_quaternion(client.latest(3).body.quaternion_xyzw, up_axis)
        assert pump(link, (1.0, -0.5, 1.0, 0.5),
                    lambda: abs(yaw_from_quaternion(motive_to_enu_quaternion(
                        client.latest(3).body.quaternion_xyzw, up_axis)) - 0.5) < 0.05, 10.0)
        assert enu_q[3] > 0.0
        assert client.rigid_body_names().get(3) == 'uav3'
    finally:
        if link is not None:
            link.stop()
        client.stop()
        if gumstix is not None:
            gumstix.stop()
        motive.stop()


def test_setpoints_in_motive_frame_are_converted_by_fake_gumstix() -> None:
    gumstix_port = free_port(socket.SOCK_STREAM)
    with EmulatorProcess('fake_gumstix', [
            '--uri', f'tcpip://{LOOPBACK}:{gumstix_port}', '--setpoint-frame', 'motive',
            '--up-axis', 'y', '--log-setpoints']) as gumstix:
        link = GumstixLink(GumstixLinkConfig(f'tcpip://{LOOPBACK}:{gumstix_port}'))
        try:
            link.start()
            # Motive Y-up (x, y=up, z) = (0.2, 1.5, -0.7) is ENU (0.2, 0.7, 1.5).
            assert pump(link, (0.2, 1.5, -0.7, 0.0),
                        lambda: gumstix.wait_event(lambda e: e['event'] == 'first_setpoint',
                                                   0.0) is not None, 10.0)
        finally:
            link.stop()
        first = gumstix.wait_event(lambda e: e['event'] == 'first_setpoint', 1.0)
        assert first['setpoint'] == [0.2, 0.7, 1.5]


def test_fake_motive_untracked_flag_and_sigusr1_toggle() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with EmulatorProcess('fake_motive', ['--command-port', str(port), '--body', '1:uav1',
                                         '--target', '2:1,1,0', '--untracked', '2']) as motive:
        client = NatNetClient(NatNetClientConfig(server_address=LOOPBACK, command_port=port,
                                                 local_address=LOOPBACK, stream_timeout_s=0.3,
                                                 connect_retry_s=0.2))
        try:
            client.start()
            assert wait_for(lambda: client.latest(2) is not None, 10.0)
            body = client.latest(2).body
            assert not body.tracking_valid and body.params == 0
            # A vehicle's body is untracked (no pose at the origin) until its first pose.
            assert wait_for(lambda: client.latest(1) is not None, 10.0)
            assert not client.latest(1).body.tracking_valid
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                sock.sendto(encode_pose(1, (0.5, 1.0, -0.5), (0.0, 0.0, 0.0, 1.0)),
                            (LOOPBACK, motive.ready['pose_port']))
            assert wait_for(lambda: client.latest(1).body.tracking_valid, 10.0)
            assert client.latest(1).body.position == (0.5, 1.0, -0.5)
            timeouts = client.stats().stream_timeouts
            os.kill(motive.pid, signal.SIGUSR1)
            assert motive.wait_event(lambda e: e.get('on') is False, 5.0) is not None
            assert wait_for(lambda: not client.is_streaming()
                            and client.stats().stream_timeouts > timeouts)
            recoveries = client.stats().stream_recoveries
            os.kill(motive.pid, signal.SIGUSR1)  # after the first was applied: no coalescing
            assert motive.wait_event(lambda e: e.get('on') is True, 5.0) is not None
            assert wait_for(lambda: client.is_streaming()
                            and client.stats().stream_recoveries > recoveries)
        finally:
            client.stop()


def test_emulators_refuse_non_loopback_and_bad_arguments() -> None:
    with pytest.raises(RuntimeError, match='127.0.0.1 only'):
        EmulatorProcess('fake_gumstix', ['--uri', 'tcpip://10.1.2.3:18000'],
                        ready_timeout_s=10.0).start()
    with pytest.raises(RuntimeError, match='rate-hz'):
        EmulatorProcess('fake_motive', ['--rate-hz', '0'], ready_timeout_s=10.0).start()


def test_fake_motive_moves_a_timed_pose_to_the_frames_exposure_instant() -> None:
    from qball_driver.fake_motive import build_parser, FakeMotive
    from qball_driver.natnet import parse_packet, Version
    args = build_parser().parse_args(['--command-port', '0', '--pose-port', '0',
                                      '--up-axis', 'z', '--latency-ms', '5'])
    server = FakeMotive(args)
    try:
        sampled = time.monotonic() - 0.1
        server._on_pose(encode_pose(7, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0),
                                    velocity=(0.5, -1.0, 0.0), sample_s=sampled),
                        ('127.0.0.1', 1))
        time.sleep(0.02)  # past the 5 ms latency after the start: a positive frame timestamp
        now = time.monotonic()
        frame = parse_packet(server._frame(now), Version.parse('3.0')).message
        body = {b.body_id: b for b in frame.rigid_bodies}[7]
        exposure = now - 0.005
        assert body.position[0] == pytest.approx(1.0 + 0.5 * (exposure - sampled), abs=1e-5)
        assert body.position[1] == pytest.approx(2.0 - 1.0 * (exposure - sampled), abs=1e-5)
        assert frame.timestamp_s == pytest.approx(exposure - server._t0, abs=1e-6)
        # the untimed datagram keeps the pose as sent
        server._on_pose(encode_pose(8, (4.0, 5.0, 6.0), (0.0, 0.0, 0.0, 1.0)), ('127.0.0.1', 1))
        frame = parse_packet(server._frame(time.monotonic()), Version.parse('3.0')).message
        assert {b.body_id: b for b in frame.rigid_bodies}[8].position == pytest.approx(
            (4.0, 5.0, 6.0), abs=1e-6)
    finally:
        server._command.close()
        server._pose.close()
