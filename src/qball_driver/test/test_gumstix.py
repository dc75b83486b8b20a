"""Tests of the Gumstix setpoint link (pure sockets on 127.0.0.1, no rclpy)."""

import math
import socket
import struct
import threading
import time
from typing import Callable

import pytest
from qball_driver.gumstix import (
    GumstixCommand, GumstixLayout, GumstixLink, GumstixLinkConfig, StreamUri)

LAYOUT = GumstixLayout(n_doubles=10, x_index=2, y_index=0, z_index=5, yaw_index=1,
                       heartbeat_index=9, measured_x_index=6, measured_y_index=7,
                       measured_z_index=8, stop_index=3, stop_value=1.0, stop_z_m=0.0)


def wait_for(condition: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """Poll a condition every 10 ms until it holds or the timeout passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def free_port(kind: int) -> int:
    """Return a port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


class TcpPeer:
    """A minimal in-test Gumstix: a TCP server or client that collects whole messages."""

    def __init__(self, role: str, port: int, message_bytes: int) -> None:
        self.messages: list[bytes] = []
        self._role = role
        self._port = port
        self._n = message_bytes
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        if role == 'server':
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind(('127.0.0.1', port))
            self._listener.listen(1)
            self._listener.settimeout(0.05)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _connection(self) -> socket.socket | None:
        while not self._stop.is_set():
            try:
                if self._listener is not None:
                    sock, _ = self._listener.accept()
                    return sock
                return socket.create_connection(('127.0.0.1', self._port), timeout=0.2)
            except OSError:
                time.sleep(0.02)
        return None

    def _run(self) -> None:
        sock = self._connection()
        if sock is None:
            return
        sock.settimeout(0.05)
        buf = b''
        with sock:
            while not self._stop.is_set():
                try:
                    data = sock.recv(4096)
                except socket.timeout:
                    continue
                except OSError:
                    return
                if not data:
                    return
                buf += data
                while len(buf) >= self._n:
                    self.messages.append(buf[:self._n])
                    buf = buf[self._n:]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self._listener is not None:
            self._listener.close()


def test_uri_parsing_and_errors() -> None:
    uri = StreamUri.parse('tcpip://127.0.0.1:18005?nagle=no')
    assert (uri.scheme, uri.host, uri.port, uri.options) == ('tcpip', '127.0.0.1', 18005,
                                                             (('nagle', 'no'),))
    assert StreamUri.parse('udp://localhost').port == 18000
    assert str(StreamUri.parse('udp://127.0.0.1:5')) == 'udp://127.0.0.1:5'
    with pytest.raises(ValueError, match='scheme'):
        StreamUri.parse('serial://ttyS0')
    with pytest.raises(ValueError, match='needs a host'):
        StreamUri.parse('tcpip://:18000')
    with pytest.raises(ValueError, match='port'):
        StreamUri.parse('tcpip://127.0.0.1:99999')
    with pytest.raises(ValueError, match='gumstix_role'):
        GumstixLinkConfig('tcpip://127.0.0.1:1', role='master')


def test_layout_pack_places_every_field() -> None:
    data = LAYOUT.pack(GumstixCommand(1.5, -2.25, 0.75, 0.5, sequence=42,
                                      measured=(1.0, -2.0, 0.7, 0.4)))
    values = struct.unpack('<10d', data)
    assert values == (-2.25, 0.5, 1.5, 0.0, 0.0, 0.75, 1.0, -2.0, 0.7, 42.0)
    stop = struct.unpack('<10d', LAYOUT.pack(GumstixCommand(1.5, -2.25, 0.75, stop=True)))
    assert stop[3] == 1.0 and stop[5] == 0.0 and stop[2] == 1.5  # flag set, Z_d = stop_z_m
    back = LAYOUT.unpack(data)
    assert (back.x_m, back.y_m, back.z_m, back.yaw_rad, back.sequence) == (1.5, -2.25, 0.75,
                                                                           0.5, 42)
    assert back.measured[:3] == (1.0, -2.0, 0.7) and math.isnan(back.measured[3])
    assert not back.stop and LAYOUT.unpack(LAYOUT.pack(GumstixCommand(0, 0, 0, stop=True))).stop
    with pytest.raises(ValueError, match='80 bytes'):
        LAYOUT.unpack(data[:-1])


def test_layout_validation_messages() -> None:
    with pytest.raises(ValueError, match='distinct'):
        GumstixLayout(x_index=0, y_index=0)
    with pytest.raises(ValueError, match=r'z_index must be an int in \[0, 4\)'):
        GumstixLayout(n_doubles=4, z_index=4, yaw_index=None, heartbeat_index=None)
    with pytest.raises(ValueError, match='n_doubles'):
        GumstixLayout(n_doubles=2)
    with pytest.raises(ValueError, match='stop_z_m'):
        GumstixLayout(stop_z_m=math.nan)


@pytest.mark.parametrize('link_role', ['client', 'server'])
def test_tcp_link_delivers_layout_and_reconnects_after_peer_restart(link_role: str) -> None:
    port = free_port(socket.SOCK_STREAM)
    peer_role = 'server' if link_role == 'client' else 'client'
    peer = TcpPeer(peer_role, port, LAYOUT.message_bytes)
    link = GumstixLink(GumstixLinkConfig(f'tcpip://127.0.0.1:{port}', role=link_role,
                                         layout=LAYOUT, backoff_initial_s=0.02,
                                         backoff_max_s=0.1))
    try:
        link.start()
        assert wait_for(lambda: link.connected)
        for i in range(5):
            assert link.send_setpoint(0.1 * i, 1.0, 1.2, 0.3)
            assert wait_for(lambda: len(peer.messages) > i)
        decoded = [LAYOUT.unpack(m) for m in peer.messages]
        assert [d.x_m for d in decoded] == [0.1 * i for i in range(5)]
        assert [d.sequence for d in decoded] == [1, 2, 3, 4, 5]
        assert all((d.y_m, d.z_m, d.yaw_rad, d.stop) == (1.0, 1.2, 0.3, False) for d in decoded)
        # Kill the peer, then start a new one on the same port.
        peer.close()
        assert wait_for(lambda: not link.connected)
        peer = TcpPeer(peer_role, port, LAYOUT.message_bytes)

        def delivered() -> bool:
            link.send_setpoint(9.0, 8.0, 1.0)
            return any(LAYOUT.unpack(m).x_m == 9.0 for m in peer.messages)

        assert wait_for(delivered, 10.0)
        stats = link.stats()
        assert stats.reconnects >= 1 and stats.connects >= 2 and stats.disconnects >= 1
        assert stats.sent >= 6
        assert link.stop()
        assert wait_for(lambda: LAYOUT.unpack(peer.messages[-1]).stop)
        last = LAYOUT.unpack(peer.messages[-1])
        assert last.x_m == 9.0 and last.z_m == 0.0 and last.y_m == 8.0
    finally:
        link.stop()
        peer.close()


def test_tcp_client_backs_off_while_no_server() -> None:
    port = free_port(socket.SOCK_STREAM)
    link = GumstixLink(GumstixLinkConfig(f'tcpip://127.0.0.1:{port}', role='client',
                                         backoff_initial_s=0.01, backoff_max_s=0.04))
    try:
        link.start()
        assert wait_for(lambda: link.stats().connect_failures >= 4)
        assert not link.send_setpoint(1.0, 2.0, 3.0)
        stats = link.stats()
        assert stats.dropped_disconnected == 1 and stats.sent == 0 and not stats.connected
        assert 'connect' in stats.last_error
    finally:
        assert link.stop() is False  # no peer: no stop command could be delivered


def test_send_setpoint_never_blocks_when_peer_does_not_read() -> None:
    port = free_port(socket.SOCK_STREAM)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(('127.0.0.1', port))
    listener.listen(1)
    link = GumstixLink(GumstixLinkConfig(f'tcpip://127.0.0.1:{port}', send_timeout_s=0.05,
                                         backoff_initial_s=0.01, backoff_max_s=0.02))
    done = threading.Event()
    try:
        link.start()
        conn, _ = listener.accept()  # accepted but never read: the send buffer fills up
        assert wait_for(lambda: link.connected)

        def hammer() -> None:
            for _ in range(20000):
                link.send_setpoint(1.0, 1.0, 1.0)
            done.set()

        worker = threading.Thread(target=hammer, daemon=True)
        worker.start()
        worker.join(30.0)
        assert done.is_set()
        stats = link.stats()
        assert stats.dropped_overwritten + stats.dropped_disconnected > 0
        conn.close()
    finally:
        link.stop(send_stop=False)
        listener.close()


def test_nonfinite_setpoints_are_rejected_and_counted() -> None:
    link = GumstixLink(GumstixLinkConfig('udp://127.0.0.1:9'))
    assert not link.send_setpoint(math.nan, 0.0, 1.0)
    assert link.stats().rejected_nonfinite == 1
    link.stop()


def test_udp_client_link_sends_datagrams() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(('127.0.0.1', 0))
        peer.settimeout(5.0)
        port = peer.getsockname()[1]
        link = GumstixLink(GumstixLinkConfig(f'udp://127.0.0.1:{port}', layout=LAYOUT))
        try:
            link.start()
            assert wait_for(lambda: link.connected)
            link.send_setpoint(3.0, 4.0, 1.0, 0.1, measured=(2.9, 4.1, 0.9, 0.0))
            data, _ = peer.recvfrom(4096)
            cmd = LAYOUT.unpack(data)
            assert (cmd.x_m, cmd.y_m, cmd.z_m, cmd.yaw_rad) == (3.0, 4.0, 1.0, 0.1)
            assert cmd.sequence == 1
            assert cmd.measured[:3] == (2.9, 4.1, 0.9)
        finally:
            assert link.stop()
        stops = []
        while True:
            try:
                peer.settimeout(0.5)
                stops.append(LAYOUT.unpack(peer.recvfrom(4096)[0]))
            except socket.timeout:
                break
        assert len(stops) == 3 and all(s.stop for s in stops)


def test_udp_server_link_learns_peer_then_follows_a_restarted_peer() -> None:
    link = GumstixLink(GumstixLinkConfig('udp://127.0.0.1:0', role='server', layout=LAYOUT))
    try:
        link.start()
        local = link.wait_bound(5.0)
        assert local is not None and local[1] != 0
        assert not link.send_setpoint(1.0, 1.0, 1.0)  # no peer yet (QUARC peer=one)
        for generation in range(2):
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
                peer.bind(('127.0.0.1', 0))
                peer.settimeout(0.2)
                got: list[GumstixCommand] = []

                def exchange() -> bool:
                    peer.sendto(b'\0' * 8, local)  # the Gumstix (stream client) sends first
                    link.send_setpoint(float(generation), 2.0, 1.0)
                    try:
                        got.append(LAYOUT.unpack(peer.recvfrom(4096)[0]))
                    except socket.timeout:
                        return False
                    return True

                assert wait_for(exchange, 5.0)
                assert got[-1].x_m == float(generation)
        stats = link.stats()
        assert stats.connects == 2 and stats.reconnects == 1
        assert stats.bytes_received >= 16
    finally:
        link.stop()


def test_flapping_server_is_retried_with_backoff_not_in_a_tight_loop() -> None:
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.bind(('127.0.0.1', 0))
    listener.listen(8)
    listener.settimeout(0.05)
    port = listener.getsockname()[1]
    stop = threading.Event()
    accepted = []

    def accept_and_close() -> None:
        while not stop.is_set():
            try:
                conn, _ = listener.accept()
            except socket.timeout:
                continue
            accepted.append(conn)
            conn.close()

    worker = threading.Thread(target=accept_and_close, daemon=True)
    worker.start()
    link = GumstixLink(GumstixLinkConfig(f'tcpip://127.0.0.1:{port}', backoff_initial_s=0.1,
                                         backoff_max_s=0.4))
    try:
        link.start()
        assert wait_for(lambda: link.stats().disconnects >= 3)
        # Delays 0.1, 0.2, 0.4, 0.4, ...: within ~1.5 s at most a handful of connections.
        time.sleep(1.5)
        assert link.stats().connects <= 8
    finally:
        link.stop(send_stop=False)
        stop.set()
        worker.join(2.0)
        listener.close()
