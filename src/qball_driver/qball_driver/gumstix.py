"""
Send position setpoints to a Qball-X4 Gumstix over a QUARC-stream-compatible link.

The wire format is what a QUARC Stream Client/Server block exchanges (``shared/NATNET.md`` §5):
no header and no framing, one message is ``n_doubles`` raw little-endian IEEE-754 float64 values.
:class:`GumstixLayout` says which index holds X_d, Y_d, Z_d, yaw, a heartbeat (sequence number),
the optional measured pose and an optional stop flag. :class:`GumstixLink` owns one background
thread and one socket; :meth:`GumstixLink.send_setpoint` only stores the newest command and wakes
the thread, so it never blocks the caller's timer. The link reconnects by itself with exponential
backoff, in either role (``client`` connects to the URI, ``server`` listens on it), over
``tcpip://host:port`` (TCP_NODELAY) or ``udp://host:port``. No rclpy here.
"""

from dataclasses import dataclass, field, replace
import errno
import math
import select
import socket
import struct
import threading
import time
from typing import Callable
from urllib.parse import urlsplit

GUMSTIX_ROLES = ('client', 'server')
STREAM_SCHEMES = ('tcpip', 'udp')
DEFAULT_GUMSTIX_PORT = 18000


@dataclass(frozen=True)
class StreamUri:
    """A QUARC stream URI: ``tcpip://host:port`` or ``udp://host:port`` (options kept, unused)."""

    scheme: str
    host: str
    port: int
    options: tuple[tuple[str, str], ...] = ()

    @classmethod
    def parse(cls, uri: str) -> 'StreamUri':
        """
        Parse a URI such as ``tcpip://127.0.0.1:18000?nagle=no``.

        Raises
        ------
        ValueError
            When the scheme is not tcpip or udp, the host is missing or the port is not 0..65535.

        """
        parts = urlsplit(uri.strip())
        if parts.scheme not in STREAM_SCHEMES:
            raise ValueError(f'gumstix URI scheme must be one of {STREAM_SCHEMES}; got {uri!r}')
        if not parts.hostname:
            raise ValueError(f'gumstix URI needs a host; got {uri!r}')
        try:
            port = parts.port
        except ValueError:
            raise ValueError(f'gumstix URI port must be 0..65535; got {uri!r}') from None
        if port is None:
            port = DEFAULT_GUMSTIX_PORT
        options = tuple(tuple(item.split('=', 1)) if '=' in item else (item, '')
                        for item in parts.query.replace(';', ',').split(',') if item)
        return cls(parts.scheme, parts.hostname, port, options)

    def __str__(self) -> str:
        return f'{self.scheme}://{self.host}:{self.port}'


@dataclass(frozen=True)
class GumstixCommand:
    """
    One setpoint message.

    ``x_m``, ``y_m``, ``z_m`` (m) and ``yaw_rad`` are in the frame the Gumstix expects
    (``gumstix_frame``). ``measured`` is the vehicle's measured (x, y, z, yaw) in the same frame,
    for a Gumstix that takes its pose from the ground station, or None. ``sequence`` is the
    heartbeat.
    ``stop`` marks the stop command.
    """

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float = 0.0
    sequence: int = 0
    measured: tuple[float, float, float, float] | None = None
    stop: bool = False


def _check_index(name: str, index: int | None, n_doubles: int) -> None:
    if index is None:
        return
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < n_doubles:
        raise ValueError(f'{name} must be an int in [0, {n_doubles}) or None; got {index!r}')


@dataclass(frozen=True)
class GumstixLayout:
    """
    Which element of the float64 vector holds what (indexes from 0; None: not sent).

    Unused elements carry ``fill_value``. The stop command sets ``stop_index`` to ``stop_value``
    (0.0 in normal messages) and, when ``stop_z_m`` is set, replaces Z_d with it.
    """

    n_doubles: int = 8
    x_index: int = 0
    y_index: int = 1
    z_index: int = 2
    yaw_index: int | None = 3
    heartbeat_index: int | None = 4
    measured_x_index: int | None = None
    measured_y_index: int | None = None
    measured_z_index: int | None = None
    measured_yaw_index: int | None = None
    stop_index: int | None = None
    stop_value: float = 1.0
    stop_z_m: float | None = None
    fill_value: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.n_doubles, bool) or not isinstance(self.n_doubles, int) \
                or not 3 <= self.n_doubles <= 1024:
            raise ValueError(f'n_doubles must be an int in [3, 1024]; got {self.n_doubles!r}')
        used = []
        for name in ('x_index', 'y_index', 'z_index', 'yaw_index', 'heartbeat_index',
                     'measured_x_index', 'measured_y_index', 'measured_z_index',
                     'measured_yaw_index', 'stop_index'):
            index = getattr(self, name)
            if name in ('x_index', 'y_index', 'z_index') and index is None:
                raise ValueError(f'{name} must be set')
            _check_index(name, index, self.n_doubles)
            if index is not None:
                used.append(index)
        if len(used) != len(set(used)):
            raise ValueError(f'layout indexes must be distinct; got {sorted(used)}')
        for name in ('stop_value', 'fill_value'):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f'{name} must be finite; got {getattr(self, name)!r}')
        if self.stop_z_m is not None and not math.isfinite(self.stop_z_m):
            raise ValueError(f'stop_z_m must be finite or None; got {self.stop_z_m!r}')

    @property
    def message_bytes(self) -> int:
        return 8 * self.n_doubles

    def pack(self, command: GumstixCommand) -> bytes:
        """Encode a command as ``n_doubles`` little-endian float64 values."""
        values = [self.fill_value] * self.n_doubles
        values[self.x_index] = command.x_m
        values[self.y_index] = command.y_m
        z_m = command.z_m
        if command.stop and self.stop_z_m is not None:
            z_m = self.stop_z_m
        values[self.z_index] = z_m
        if self.yaw_index is not None:
            values[self.yaw_index] = command.yaw_rad
        if self.heartbeat_index is not None:
            values[self.heartbeat_index] = float(command.sequence)
        if command.measured is not None:
            for index, value in zip((self.measured_x_index, self.measured_y_index,
                                     self.measured_z_index, self.measured_yaw_index),
                                    command.measured):
                if index is not None:
                    values[index] = value
        if self.stop_index is not None:
            values[self.stop_index] = self.stop_value if command.stop else 0.0
        return struct.pack(f'<{self.n_doubles}d', *values)

    def unpack(self, data: bytes) -> GumstixCommand:
        """
        Decode one message (the Gumstix side of :meth:`pack`).

        Raises
        ------
        ValueError
            When ``data`` is not exactly ``8 * n_doubles`` bytes.

        """
        if len(data) != self.message_bytes:
            raise ValueError(f'a message is {self.message_bytes} bytes; got {len(data)}')
        values = struct.unpack(f'<{self.n_doubles}d', data)

        def get(index: int | None, default: float = math.nan) -> float:
            return default if index is None else values[index]

        measured = None
        if self.measured_x_index is not None or self.measured_y_index is not None:
            measured = (get(self.measured_x_index), get(self.measured_y_index),
                        get(self.measured_z_index), get(self.measured_yaw_index))
        heartbeat = get(self.heartbeat_index, 0.0)
        sequence = int(heartbeat) if math.isfinite(heartbeat) else -1
        stop = self.stop_index is not None and values[self.stop_index] == self.stop_value
        return GumstixCommand(values[self.x_index], values[self.y_index], values[self.z_index],
                              get(self.yaw_index, 0.0), sequence, measured, stop)


@dataclass(frozen=True)
class GumstixLinkConfig:
    """
    Configuration of a :class:`GumstixLink`.

    ``uri`` is the QUARC stream URI; ``role`` is ``client`` (connect to it) or ``server`` (listen
    on it). Backoff doubles from ``backoff_initial_s`` up to ``backoff_max_s`` after each failed
    connect. ``send_timeout_s`` bounds one TCP send inside the link thread (a timed-out partial
    message closes the connection, since the stream has no framing). ``stop_repeats`` copies of
    the stop command are sent on shutdown (UDP has no delivery guarantee).
    """

    uri: str
    role: str = 'client'
    layout: GumstixLayout = field(default_factory=GumstixLayout)
    connect_timeout_s: float = 1.0
    backoff_initial_s: float = 0.1
    backoff_max_s: float = 2.0
    send_timeout_s: float = 0.2
    stop_repeats: int = 3

    def __post_init__(self) -> None:
        StreamUri.parse(self.uri)
        if self.role not in GUMSTIX_ROLES:
            raise ValueError(f'gumstix_role must be one of {GUMSTIX_ROLES}; got {self.role!r}')
        for name in ('connect_timeout_s', 'backoff_initial_s', 'backoff_max_s', 'send_timeout_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a positive finite number; got {value!r}')
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError('backoff_max_s must be >= backoff_initial_s; got '
                             f'{self.backoff_max_s} < {self.backoff_initial_s}')
        if not isinstance(self.stop_repeats, int) or not 1 <= self.stop_repeats <= 100:
            raise ValueError(f'stop_repeats must be an int in [1, 100]; got {self.stop_repeats!r}')

    @property
    def stream_uri(self) -> StreamUri:
        return StreamUri.parse(self.uri)


@dataclass(frozen=True)
class GumstixLinkStats:
    """
    A snapshot of the link counters.

    ``dropped`` = ``dropped_overwritten`` (a newer setpoint replaced one not yet sent) +
    ``dropped_disconnected`` (no peer when it was given); ``rejected_nonfinite`` counts setpoints
    refused because a value was NaN or infinite. ``connects`` counts established
    connections (UDP server: peers learnt), ``reconnects`` = connects after the first.
    """

    sent: int
    dropped: int
    dropped_overwritten: int
    dropped_disconnected: int
    rejected_nonfinite: int
    send_errors: int
    connects: int
    reconnects: int
    connect_failures: int
    disconnects: int
    bytes_received: int
    connected: bool
    peer: tuple[str, int] | None
    local_address: tuple[str, int] | None
    last_error: str


def _enable_keepalive(sock: socket.socket) -> None:
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for name, value in (('TCP_KEEPIDLE', 2), ('TCP_KEEPINTVL', 1), ('TCP_KEEPCNT', 3)):
        option = getattr(socket, name, None)
        if option is not None:
            sock.setsockopt(socket.IPPROTO_TCP, option, value)


class GumstixLink:
    """
    A self-reconnecting setpoint link to one Gumstix.

    Threading model: :meth:`start` spawns one daemon thread that owns every socket. The public
    methods are thread-safe and non-blocking except :meth:`stop`, which joins the thread (bounded
    by its timeout). Example::

        link = GumstixLink(GumstixLinkConfig('tcpip://127.0.0.1:18000', role='client'))
        link.start()
        link.send_setpoint(1.0, 2.0, 1.0, 0.0)   # from a ROS timer, 50 Hz
        link.stop()                               # sends the stop command if connected

    """

    def __init__(self, config: GumstixLinkConfig,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._config = config
        self._uri = config.stream_uri
        self._layout = config.layout
        self._clock = clock
        self._lock = threading.Lock()
        self._pending: GumstixCommand | None = None
        self._last_command: GumstixCommand | None = None
        self._sequence = 0
        self._stopping = threading.Event()
        self._send_stop = True
        self._stop_sent = False
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sock: socket.socket | None = None
        self._listener: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._local: tuple[str, int] | None = None
        self._connected = False
        self._connected_at = 0.0
        self._flap_backoff_s = config.backoff_initial_s
        self._reconnect_delay_s = 0.0
        self._bound = threading.Event()
        self._counts = dict.fromkeys((
            'sent', 'dropped_overwritten', 'dropped_disconnected', 'send_errors', 'connects',
            'connect_failures', 'disconnects', 'bytes_received', 'rejected_nonfinite'), 0)
        self._last_error = ''

    # ------------------------------------------------------------------ public API
    @property
    def config(self) -> GumstixLinkConfig:
        return self._config

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._connected

    def start(self) -> None:
        """Start the link thread (idempotent)."""
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name=f'gumstix {self._uri}',
                                        daemon=True)
        self._thread.start()

    def wait_bound(self, timeout_s: float) -> tuple[str, int] | None:
        """Wait until a server-role link listens; return its local address (port 0 resolved)."""
        self._bound.wait(timeout_s)
        with self._lock:
            return self._local

    def send_setpoint(self, x_m: float, y_m: float, z_m: float, yaw_rad: float = 0.0,
                      measured: tuple[float, float, float, float] | None = None) -> bool:
        """
        Queue the newest setpoint for sending; never blocks.

        Returns
        -------
        bool
            True when a peer is connected and the setpoint was queued; False when it was dropped
            (no peer, stopping, or a non-finite value).

        """
        values = (x_m, y_m, z_m, yaw_rad) + (tuple(measured) if measured is not None else ())
        if not all(math.isfinite(v) for v in values):
            with self._lock:
                self._counts['rejected_nonfinite'] += 1
                self._last_error = 'non-finite setpoint rejected'
            return False
        command = GumstixCommand(float(x_m), float(y_m), float(z_m), float(yaw_rad),
                                 measured=None if measured is None else tuple(
                                     float(v) for v in measured))
        with self._lock:
            self._last_command = command
            if self._stopping.is_set() or not self._connected:
                self._counts['dropped_disconnected'] += 1
                return False
            if self._pending is not None:
                self._counts['dropped_overwritten'] += 1
            self._pending = command
        self._wake()
        return True

    def stats(self) -> GumstixLinkStats:
        """Return a consistent snapshot of the counters."""
        with self._lock:
            c = dict(self._counts)
            return GumstixLinkStats(
                sent=c['sent'], dropped=c['dropped_overwritten'] + c['dropped_disconnected'],
                dropped_overwritten=c['dropped_overwritten'],
                dropped_disconnected=c['dropped_disconnected'],
                rejected_nonfinite=c['rejected_nonfinite'], send_errors=c['send_errors'],
                connects=c['connects'], reconnects=max(0, c['connects'] - 1),
                connect_failures=c['connect_failures'], disconnects=c['disconnects'],
                bytes_received=c['bytes_received'], connected=self._connected, peer=self._peer,
                local_address=self._local, last_error=self._last_error)

    def stop(self, send_stop: bool = True, timeout_s: float = 2.0) -> bool:
        """
        Send the stop command (if connected and asked), close the sockets and join the thread.

        The stop command repeats the last setpoint (or the origin if none was given) with the
        layout's stop flag and ``stop_z_m``.

        Returns
        -------
        bool
            Whether the stop command was written to a connected peer.

        """
        self._send_stop = send_stop
        self._stopping.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout_s)
        else:
            self._close_all()
        for sock in (self._wake_r, self._wake_w):
            try:
                sock.close()
            except OSError:
                pass
        return self._stop_sent

    def __enter__(self) -> 'GumstixLink':
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ thread internals
    def _wake(self) -> None:
        try:
            self._wake_w.send(b'\0')
        except OSError:  # buffer full (already woken) or closed
            pass

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except OSError:
            pass

    def _error(self, text: str) -> None:
        with self._lock:
            self._last_error = text

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] += n

    def _set_connected(self, sock: socket.socket | None, peer: tuple[str, int] | None) -> None:
        with self._lock:
            if sock is not None:
                self._counts['connects'] += 1
                self._connected_at = self._clock()
            self._sock = sock if sock is not None else self._sock
            self._peer = peer
            self._connected = peer is not None
            self._pending = None

    def _drop_connection(self, reason: str) -> None:
        sock = self._sock
        with self._lock:
            was = self._connected
            self._connected = False
            self._peer = None
            self._sock = None
            self._pending = None
            if was:
                self._counts['disconnects'] += 1
                # A connection that died within 1 s (a flapping peer) delays the next attempt
                # with the same exponential backoff as a failed connect.
                if self._clock() - self._connected_at < 1.0:
                    self._reconnect_delay_s = self._flap_backoff_s
                    self._flap_backoff_s = min(2.0 * self._flap_backoff_s,
                                               self._config.backoff_max_s)
                else:
                    self._flap_backoff_s = self._config.backoff_initial_s
            self._last_error = reason
        if sock is not None and sock is not self._listener:
            try:
                sock.close()
            except OSError:
                pass

    def _close_all(self) -> None:
        self._drop_connection(self._last_error)
        if self._listener is not None:
            try:
                self._listener.close()
            except OSError:
                pass
            self._listener = None

    def _run(self) -> None:
        backoff = self._config.backoff_initial_s
        try:
            while not self._stopping.is_set():
                if self._reconnect_delay_s > 0.0:
                    delay, self._reconnect_delay_s = self._reconnect_delay_s, 0.0
                    self._stopping.wait(delay)
                    continue
                try:
                    if not self._ensure_endpoint():
                        self._count('connect_failures')
                        self._stopping.wait(backoff)
                        backoff = min(2.0 * backoff, self._config.backoff_max_s)
                        continue
                    backoff = self._config.backoff_initial_s
                    self._service_once()
                except OSError as err:  # never let the thread die on a socket error
                    self._error(f'{type(err).__name__}: {err}')
                    self._drop_connection(str(err))
                    self._stopping.wait(backoff)
                    backoff = min(2.0 * backoff, self._config.backoff_max_s)
            if self._send_stop:
                self._send_stop_command()
        finally:
            self._close_all()

    def _ensure_endpoint(self) -> bool:
        """Make sure a socket exists; for TCP client also connect. Return False on failure."""
        uri = self._uri
        if uri.scheme == 'tcpip' and self._config.role == 'client':
            if self._sock is not None:
                return True
            try:
                sock = socket.create_connection((uri.host, uri.port),
                                                timeout=self._config.connect_timeout_s)
            except OSError as err:
                self._error(f'connect to {uri} failed: {err}')
                return False
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            _enable_keepalive(sock)
            sock.settimeout(self._config.send_timeout_s)
            with self._lock:
                self._local = sock.getsockname()[:2]
            self._set_connected(sock, sock.getpeername()[:2])
            return True
        if uri.scheme == 'tcpip':  # server
            if self._listener is None:
                try:
                    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    listener.bind((uri.host, uri.port))
                    listener.listen(1)
                    listener.setblocking(False)
                except OSError as err:
                    self._error(f'listen on {uri} failed: {err}')
                    listener.close()
                    return False
                self._listener = listener
                with self._lock:
                    self._local = listener.getsockname()[:2]
                self._bound.set()
            return True
        # UDP
        if self._sock is not None:
            return True
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self._config.role == 'client':
                sock.connect((uri.host, uri.port))  # sets the default peer; sends nothing
            else:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((uri.host, uri.port))
        except OSError as err:
            self._error(f'udp socket for {uri} failed: {err}')
            sock.close()
            return False
        sock.setblocking(False)
        with self._lock:
            self._local = sock.getsockname()[:2]
            self._sock = sock
        self._bound.set()
        if self._config.role == 'client':
            self._set_connected(sock, (uri.host, uri.port))
        return True

    def _service_once(self) -> None:
        """Wait up to 50 ms for work: a pending setpoint, incoming data or a new connection."""
        watch: list[socket.socket] = [self._wake_r]
        if self._sock is not None:
            watch.append(self._sock)
        if self._listener is not None:
            watch.append(self._listener)
        readable, _, _ = select.select(watch, [], [], 0.05)
        if self._wake_r in readable:
            self._drain_wake()
        if self._listener is not None and self._listener in readable:
            self._accept()
        if self._sock is not None and self._sock in readable:
            self._receive()
        with self._lock:
            command = self._pending
            self._pending = None
        if command is not None and not self._stopping.is_set():
            self._transmit(command)

    def _accept(self) -> None:
        if self._listener is None:
            return
        try:
            sock, peer = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self._sock is not None:  # a newer client replaces the old one (restarted peer)
            self._drop_connection('replaced by a new connection')
        sock.setblocking(True)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        _enable_keepalive(sock)
        sock.settimeout(self._config.send_timeout_s)
        self._set_connected(sock, peer[:2])

    def _receive(self) -> None:
        sock = self._sock
        if sock is None:
            return
        if self._uri.scheme == 'udp':
            while True:
                try:
                    data, addr = sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    return
                except ConnectionRefusedError:
                    self._count('send_errors')  # ICMP port unreachable from an earlier send
                    return
                self._count('bytes_received', len(data))
                if self._config.role == 'server' and addr[:2] != self._peer:
                    self._set_connected(sock, addr[:2])  # learn (or change) the peer
            return
        try:
            data = sock.recv(65536, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError, socket.timeout):
            return
        except OSError as err:
            self._drop_connection(f'receive failed: {err}')
            return
        if not data:
            self._drop_connection('peer closed the connection')
            return
        self._count('bytes_received', len(data))

    def _transmit(self, command: GumstixCommand) -> bool:
        sock = self._sock
        if sock is None or not self._connected:
            self._count('dropped_disconnected')
            return False
        with self._lock:
            self._sequence += 1
            sequence = self._sequence
        data = self._layout.pack(replace(command, sequence=sequence))
        try:
            if self._uri.scheme == 'udp':
                if self._config.role == 'client':
                    sock.send(data)
                else:
                    sock.sendto(data, self._peer)
            else:
                sock.sendall(data)
        except (BlockingIOError, ConnectionRefusedError) as err:
            self._count('send_errors')
            self._error(f'send failed: {err}')
            return False
        except OSError as err:
            self._count('send_errors')
            if self._uri.scheme == 'udp' and err.errno not in (errno.EBADF, errno.ENOTCONN):
                self._error(f'send failed: {err}')
                return False
            self._drop_connection(f'send failed: {err}')
            return False
        self._count('sent')
        return True

    def _send_stop_command(self) -> None:
        with self._lock:
            last = self._last_command
        if last is None:
            last = GumstixCommand(0.0, 0.0, 0.0)
        stop = replace(last, stop=True)
        repeats = self._config.stop_repeats if self._uri.scheme == 'udp' else 1
        sent = False
        for _ in range(repeats):
            sent = self._transmit(stop) or sent
        self._stop_sent = sent
