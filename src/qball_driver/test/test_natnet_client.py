"""Tests of the NatNet client: loopback against fake_motive, an in-test server, multicast setup."""

import csv
import json
import os
from pathlib import Path
import socket
import struct
import time
from typing import Any, Callable

import pytest
from qball_driver.emulator_process import EmulatorProcess
from qball_driver.natnet import (
    NAT_CONNECT, NAT_KEEPALIVE, NAT_REQUEST_MODELDEF, RigidBody, RigidBodyDescription,
    split_header, Version)
from qball_driver.natnet_client import (
    build_membership_request, NatNetClient, NatNetClientConfig, open_multicast_socket)
from qball_driver.natnet_encode import (
    encode_frame, encode_model_def, encode_server_info, FrameSuffix)

LOOPBACK = '127.0.0.1'


def wait_for(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Poll a condition every 10 ms until it holds or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def natnet_fixtures() -> Path:
    """Return shared/fixtures/natnet ($UAV_TACTICS_SHARED or ../shared beside the checkout)."""
    env = os.environ.get('UAV_TACTICS_SHARED')
    candidates = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parents[3] / '..' / 'shared')
    for candidate in candidates:
        root = candidate / 'fixtures' / 'natnet'
        if (root / 'EXPECTED.json').is_file():
            return root.resolve()
    pytest.skip('shared NatNet fixtures not found: set UAV_TACTICS_SHARED or place shared/ '
                'beside the checkout')


def control(port: int, command: str) -> str:
    """Send a control command to fake_motive's pose port and return its reply."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(2.0)
        for _ in range(5):
            sock.sendto(f'CTL {command}'.encode(), (LOOPBACK, port))
            try:
                return sock.recv(256).decode()
            except socket.timeout:
                continue
    raise AssertionError(f'fake_motive did not answer {command!r}')


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOOPBACK, 0))
        return sock.getsockname()[1]


def client_config(port: int, **kwargs: Any) -> NatNetClientConfig:
    values: dict[str, Any] = {'server_address': LOOPBACK, 'command_port': port,
                              'local_address': LOOPBACK, 'stream_timeout_s': 0.3,
                              'connect_retry_s': 0.2, 'modeldef_retry_s': 0.2,
                              'keepalive_period_s': 0.5}
    values.update(kwargs)
    return NatNetClientConfig(**values)


@pytest.mark.parametrize('natnet_version', ['3.0', '4.1'])
def test_loopback_with_fake_motive_connect_stream_stop_restart(natnet_version: str) -> None:
    port = free_udp_port()
    args = ['--command-port', str(port), '--natnet-version', natnet_version, '--rate-hz', '100',
            '--body', '1:uav1', '--target', '11:1.0,2.0,0.5']
    motive = EmulatorProcess('fake_motive', args).start()
    states: list[bool] = []
    client = NatNetClient(client_config(port), on_stream_state=states.append)
    try:
        client.start()
        assert wait_for(lambda: client.latest(11) is not None and client.rigid_body_names())
        assert client.server_info.natnet_version == Version.parse(natnet_version)
        assert client.rigid_body_names() == {1: 'uav1', 11: 'target11'}
        target = client.latest(11)
        assert target.name == 'target11' and target.body.tracking_valid
        # ENU (1, 2, 0.5) in Motive's default Y-up frame is (1, 0.5, -2).
        assert target.body.position == (1.0, 0.5, -2.0)
        assert target.latency_s == pytest.approx(0.005, abs=1e-6)
        assert target.capture_time_s == pytest.approx(target.receive_time_s - 0.005, abs=1e-6)
        assert wait_for(lambda: client.stats().keepalives_sent >= 2)
        # An untracked body keeps arriving, flagged.
        assert control(motive.ready['pose_port'], 'untrack 11') == 'OK untrack 11'
        assert wait_for(lambda: not client.latest(11).body.tracking_valid)
        control(motive.ready['pose_port'], 'track 11')
        assert wait_for(lambda: client.latest(11).body.tracking_valid)
        # The server stops streaming: detected within the timeout, then it resumes.
        # (Counts are compared with their values before each step: a loaded CI machine may
        # add a spurious stall of its own.)
        before = client.stats()
        control(motive.ready['pose_port'], 'stop')
        assert wait_for(lambda: not client.is_streaming()
                        and client.stats().stream_timeouts > before.stream_timeouts)
        assert not client.stats().streaming
        control(motive.ready['pose_port'], 'start')
        assert wait_for(lambda: client.is_streaming()
                        and client.stats().stream_recoveries > before.stream_recoveries)
        # The server process dies and a new one starts on the same port: no client restart.
        before = client.stats()
        motive.kill()
        assert wait_for(lambda: not client.is_streaming()
                        and client.stats().stream_timeouts > before.stream_timeouts)
        motive = EmulatorProcess('fake_motive', args).start()
        assert wait_for(lambda: client.is_streaming()
                        and client.stats().server_infos_received > before.server_infos_received
                        and client.stats().stream_recoveries > before.stream_recoveries,
                        10.0), (before, client.stats())
        assert wait_for(lambda: client.stats().model_defs_received
                        > before.model_defs_received)
        stats = client.stats()
        assert stats.stream_timeouts >= 2 and stats.stream_recoveries >= 2
        assert stats.parse_errors == 0 and stats.callback_errors == 0
        assert states[:3] == [True, False, True] and states[-1] is True
    finally:
        client.stop()
        motive.stop()


def test_replayed_capture_arrives_with_expected_values() -> None:
    derived = natnet_fixtures() / 'mje-nz_python_natnet' / 'derived'
    with (derived / 'traffic_rigid_bodies_expected.csv').open(newline='') as f:
        expected = {int(r['frame_number']): r for r in csv.DictReader(f)}
    frames = []
    port = free_udp_port()
    with EmulatorProcess('fake_motive', ['--command-port', str(port), '--rate-hz', '240',
                                         '--replay',
                                         str(derived / 'traffic_udp_packets.jsonl')]) as motive:
        assert motive.ready['natnet_version'] == '3.0'
        client = NatNetClient(client_config(port), on_frame=frames.append)
        try:
            client.start()
            assert wait_for(lambda: len(frames) >= 100, 10.0)
        finally:
            client.stop()
    assert client.rigid_body_names() == {2: 'RaceQuad'}
    assert client.server_info.hires_clock_hz == 3312787
    for sample in frames[:100]:
        row = expected[sample.frame.frame_number]
        body = sample.frame.rigid_bodies[0]
        assert body.position == (float(row['x']), float(row['y']), float(row['z']))
        assert body.quaternion_xyzw[3] == float(row['qw'])
    assert frames[0].latency_s == pytest.approx(5.495e-3, abs=5e-5)


class InTestServer:
    """A scripted NatNet server socket on 127.0.0.1 (the test drives it)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.received: list[tuple[int, tuple[str, int]]] = []
        self.client: tuple[str, int] | None = None

    def pump(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except socket.timeout:
                return
            self.received.append((split_header(data)[0], addr))
            self.client = addr

    def count(self, message_id: int) -> int:
        self.pump()
        return sum(1 for m, _ in self.received if m == message_id)

    def send(self, data: bytes) -> None:
        assert self.client is not None
        self.sock.sendto(data, self.client)

    def close(self) -> None:
        self.sock.close()


def test_client_counts_bad_packets_and_survives_callback_errors() -> None:
    server = InTestServer()
    version = Version(4, 1)
    calls: list[int] = []

    def failing_callback(sample: Any) -> None:
        calls.append(sample.frame.frame_number)
        raise RuntimeError('callback bug')

    client = NatNetClient(client_config(server.port), on_frame=failing_callback)
    body = RigidBody(1, (0.5, 1.0, -0.5), (0.0, 0.0, 0.0, 1.0), 0.0, 1, True)
    try:
        client.start()
        assert wait_for(lambda: server.count(NAT_CONNECT) >= 1)
        # A frame before SERVERINFO cannot be parsed: counted, not fatal.
        server.send(encode_frame(1, [body], version))
        assert wait_for(lambda: client.stats().frames_before_server_info == 1)
        server.send(encode_server_info(version))
        assert wait_for(lambda: server.count(NAT_REQUEST_MODELDEF) >= 1)
        server.send(encode_model_def([RigidBodyDescription('uav1', 1, -1, (0.0, 0.0, 0.0), None,
                                                           (), (), ())], version))
        assert wait_for(lambda: client.rigid_body_names() == {1: 'uav1'})
        garbage = [b'', b'\x07', struct.pack('<HH', 7, 100) + b'\0' * 10,
                   struct.pack('<HH', 7, 8) + struct.pack('<ii', 5, 10_000_000),
                   encode_frame(2, [body], Version(3, 0))]  # a 3.0 frame on a 4.1 stream
        for data in garbage:
            server.send(data)
        assert wait_for(lambda: client.stats().parse_errors == len(garbage))
        server.send(encode_frame(3, [body], version))
        assert wait_for(lambda: client.latest(1) is not None)
        assert client.latest(1).name == 'uav1' and client.latest(1).frame_number == 3
        assert client.stats().callback_errors == 1 and calls == [3]
        assert 'callback bug' in client.stats().last_error
        # The tracked-model list changed: MODELDEF is requested again.
        requests = server.count(NAT_REQUEST_MODELDEF)
        server.send(encode_frame(4, [body], version, FrameSuffix(params=0x02)))
        assert wait_for(lambda: server.count(NAT_REQUEST_MODELDEF) > requests)
        server.send(encode_frame(6, [body], version))
        assert wait_for(lambda: client.stats().frame_gaps == 1)
        server.send(encode_frame(5, [body], version))
        assert wait_for(lambda: client.stats().frames_out_of_order == 1)
        assert wait_for(lambda: server.count(NAT_KEEPALIVE) >= 1)
        assert all(addr == server.client for _, addr in server.received)  # one socket
    finally:
        client.stop()
        server.close()


def test_config_validation() -> None:
    with pytest.raises(ValueError, match='224.0.0.0/4'):
        NatNetClientConfig(multicast_group='10.0.0.1')
    with pytest.raises(ValueError, match='IPv4'):
        NatNetClientConfig(multicast_group='not-an-address')
    with pytest.raises(ValueError, match='natnet_command_port'):
        NatNetClientConfig(command_port=0)
    with pytest.raises(ValueError, match='stream_timeout_s'):
        NatNetClientConfig(stream_timeout_s=0.0)
    assert NatNetClientConfig(multicast_group='239.255.42.99').multicast


# ---------------------------------------------------------------------------------------------
# Multicast: socket options only. Nothing is ever sent to a multicast group.

class RecordingSocket:
    """A socket stand-in that records calls and never touches the network."""

    instances: list['RecordingSocket'] = []

    def __init__(self, family: int, kind: int, proto: int = 0) -> None:
        self.calls: list[tuple] = []
        self.sent: list[tuple[bytes, tuple]] = []
        self._pair = socket.socketpair()  # a real, never-readable fd for the selector
        RecordingSocket.instances.append(self)

    def setsockopt(self, *args: Any) -> None:
        self.calls.append(('setsockopt', *args))

    def bind(self, address: tuple) -> None:
        self.calls.append(('bind', address))

    def setblocking(self, flag: bool) -> None:
        self.calls.append(('setblocking', flag))

    def getsockname(self) -> tuple[str, int]:
        return ('0.0.0.0', 50000)

    def sendto(self, data: bytes, address: tuple) -> int:
        self.sent.append((data, address))
        return len(data)

    def recvfrom(self, n: int) -> tuple[bytes, tuple]:
        raise BlockingIOError

    def fileno(self) -> int:
        return self._pair[0].fileno()

    def close(self) -> None:
        for sock in self._pair:
            sock.close()


def test_membership_request_bytes() -> None:
    assert build_membership_request('239.255.42.99', '192.168.0.100') == bytes(
        [239, 255, 42, 99, 192, 168, 0, 100])
    assert build_membership_request('239.255.42.99') == bytes([239, 255, 42, 99, 0, 0, 0, 0])


def test_multicast_data_socket_binds_any_and_joins_on_the_interface() -> None:
    RecordingSocket.instances.clear()
    sock = open_multicast_socket('239.255.42.99', 1511, '192.168.0.100',
                                 socket_factory=RecordingSocket)
    assert ('bind', ('', 1511)) in sock.calls  # INADDR_ANY, not the interface IP (Linux)
    assert ('setsockopt', socket.SOL_SOCKET, socket.SO_REUSEADDR, 1) in sock.calls
    assert ('setsockopt', socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
            bytes([239, 255, 42, 99, 192, 168, 0, 100])) in sock.calls
    assert sock.sent == []
    sock.close()


def test_real_multicast_socket_options_without_joining() -> None:
    sock = open_multicast_socket('239.255.42.99', 0, join=False)
    try:
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR) == 1
        assert sock.getsockname()[0] == '0.0.0.0'
        assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_TYPE) == socket.SOCK_DGRAM
    finally:
        sock.close()


def test_multicast_client_sends_commands_only_to_the_server() -> None:
    RecordingSocket.instances.clear()
    config = NatNetClientConfig(server_address=LOOPBACK, command_port=1510, data_port=1511,
                                multicast_group='239.255.42.99', local_address='192.168.0.100',
                                connect_retry_s=0.05)
    client = NatNetClient(config, socket_factory=RecordingSocket)
    try:
        client.start()
        assert wait_for(lambda: len(RecordingSocket.instances) == 2
                        and RecordingSocket.instances[0].sent)
    finally:
        client.stop()
    command, data = RecordingSocket.instances
    assert ('bind', ('', 1511)) in data.calls
    assert ('setsockopt', socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
            build_membership_request('239.255.42.99', '192.168.0.100')) in data.calls
    assert data.sent == []
    assert command.sent and all(addr == (LOOPBACK, 1510) for _, addr in command.sent)
    assert {split_header(d)[0] for d, _ in command.sent} == {NAT_CONNECT}  # no keep-alive


def test_packets_of_json_capture_are_consistent() -> None:
    # Guards the replay test's assumptions: the capture holds one SERVERINFO before the frames.
    derived = natnet_fixtures() / 'mje-nz_python_natnet' / 'derived'
    ids = [json.loads(line)['message_id']
           for line in (derived / 'traffic_udp_packets.jsonl').read_text().splitlines()]
    assert ids.index(1) < ids.index(7) and ids.count(7) == 518 and 5 in ids
