"""
A NatNet client thread: unicast (the tested mode) or multicast, with stream-loss detection.

Unicast (``multicast_group`` empty): one ephemeral UDP socket sends NAT_CONNECT to the server's
command port, receives SERVERINFO, MODELDEF and the frames on that same socket, and sends
NAT_KEEPALIVE every ``keepalive_period_s``. Multicast: the same command socket for commands, plus
a data socket bound to ``('', data_port)`` (Linux delivers multicast only to sockets bound to
INADDR_ANY or the group) that joins the group on ``local_address``. See ``shared/NATNET.md`` §1.2.

The client re-requests MODELDEF when a frame's params say the tracked models changed, and
re-sends NAT_CONNECT while it has no server info or while the stream is stalled (no frame for
``stream_timeout_s``), so a restarted server is picked up without restarting the client. Every
malformed packet is caught, counted and dropped; the thread never dies of a bad packet or a
failing callback. No rclpy here.
"""

from dataclasses import dataclass
import math
import selectors
import socket
import threading
import time
from typing import Any, Callable

from qball_driver.natnet import (
    FrameOfData, ModelDefinitions, NAT_FRAMEOFDATA, NAT_MESSAGESTRING, NAT_MODELDEF,
    NAT_RESPONSE, NAT_SERVERINFO, NatNetProtocolError, parse_packet, RigidBody, ServerInfo,
    split_header, Version)
from qball_driver.natnet_encode import (
    encode_connect, encode_keepalive, encode_request_modeldef)

RECEIVE_BYTES = 65536


@dataclass(frozen=True)
class NatNetClientConfig:
    """
    Configuration of a :class:`NatNetClient`.

    ``server_address`` / ``command_port``: where commands go (Motive's command port, 1510).
    ``multicast_group``: empty for unicast; else the group (e.g. 239.255.42.99) joined on
    ``data_port`` (1511) via the interface ``local_address``. ``local_address`` is also the bind
    address of the command socket ('' = any). ``stream_timeout_s``: no frame for this long means
    the stream stopped. ``assumed_version``: parse frames that arrive before SERVERINFO with this
    NatNet version ('' = drop and count them until SERVERINFO arrives).
    """

    server_address: str = '127.0.0.1'
    command_port: int = 1510
    data_port: int = 1511
    multicast_group: str = ''
    local_address: str = ''
    keepalive_period_s: float = 2.0
    stream_timeout_s: float = 0.5
    connect_retry_s: float = 1.0
    modeldef_retry_s: float = 1.0
    assumed_version: str = ''
    skip_unneeded_sections: bool = True
    client_name: str = 'uav_tactics'
    receive_buffer_bytes: int = 1 << 20

    def __post_init__(self) -> None:
        if not self.server_address:
            raise ValueError('natnet_server_address must not be empty')
        if not 1 <= self.command_port <= 65535:
            raise ValueError(f'natnet_command_port must be in [1, 65535]; got {self.command_port}')
        if not 0 <= self.data_port <= 65535:
            raise ValueError(f'natnet_data_port must be in [0, 65535]; got {self.data_port}')
        if self.multicast_group:
            try:
                first = int(socket.inet_aton(self.multicast_group)[0])
            except OSError:
                raise ValueError('natnet_multicast_group must be an IPv4 address or empty; got '
                                 f'{self.multicast_group!r}') from None
            if not 224 <= first <= 239:
                raise ValueError('natnet_multicast_group must be in 224.0.0.0/4; got '
                                 f'{self.multicast_group!r}')
        for name in ('keepalive_period_s', 'stream_timeout_s', 'connect_retry_s',
                     'modeldef_retry_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be a positive finite number; got {value!r}')
        if self.assumed_version:
            Version.parse(self.assumed_version)

    @property
    def multicast(self) -> bool:
        return bool(self.multicast_group)


@dataclass(frozen=True)
class FrameSample:
    """
    A received frame with its receive time.

    ``receive_time_s`` is from the client's ``receive_clock`` (e.g. the ROS clock), and
    ``receive_monotonic_s`` from ``time.monotonic``. ``latency_s`` is Motive's estimate
    (transmit - camera mid-exposure, NatNet >= 3.0) or None; ``capture_time_s`` is
    ``receive_time_s - latency_s`` (or ``receive_time_s`` when the latency is unknown).
    """

    frame: FrameOfData
    receive_time_s: float
    receive_monotonic_s: float
    latency_s: float | None
    capture_time_s: float


@dataclass(frozen=True)
class RigidBodySample:
    """The newest appearance of one rigid body, with the frame's timing (see FrameSample)."""

    body: RigidBody
    name: str | None
    frame_number: int
    receive_time_s: float
    receive_monotonic_s: float
    latency_s: float | None
    capture_time_s: float


@dataclass(frozen=True)
class NatNetClientStats:
    """A snapshot of the client counters."""

    packets_received: int
    frames_received: int
    parse_errors: int
    frames_before_server_info: int
    foreign_packets: int
    unknown_messages: int
    server_infos_received: int
    model_defs_received: int
    connects_sent: int
    keepalives_sent: int
    modeldef_requests_sent: int
    send_errors: int
    stream_timeouts: int
    stream_recoveries: int
    frame_gaps: int
    frames_out_of_order: int
    callback_errors: int
    streaming: bool
    last_error: str


def build_membership_request(group: str, interface: str = '') -> bytes:
    """Return the ``ip_mreq`` bytes for IP_ADD_MEMBERSHIP: group, then interface (any if '')."""
    return socket.inet_aton(group) + socket.inet_aton(interface or '0.0.0.0')


def open_multicast_socket(group: str, port: int, interface: str = '', *, join: bool = True,
                          receive_buffer_bytes: int = 1 << 20,
                          socket_factory: Callable[..., Any] = socket.socket) -> Any:
    """
    Create the multicast data socket: SO_REUSEADDR, bound to ('', port), joined to the group.

    Binding to INADDR_ANY rather than the interface's unicast address is what makes Linux
    deliver the group's datagrams (NATNET.md §1.2). Nothing is sent by this function, but joining
    makes the kernel announce the membership (IGMP) on that interface; tests pass ``join=False``
    or a fake ``socket_factory``.
    """
    sock = socket_factory(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        sock.bind(('', port))
        if join:
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                            build_membership_request(group, interface))
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock


class NatNetClient:
    """
    Receive NatNet frames in a background thread.

    Threading model: :meth:`start` spawns one daemon thread that owns the sockets. Callbacks
    (``on_frame(FrameSample)``, ``on_model_def(ModelDefinitions)``,
    ``on_server_info(ServerInfo)``, ``on_stream_state(streaming: bool)``) run in that thread, so
    keep them short (store and return); their exceptions are caught and counted. Everything else
    is thread-safe: :meth:`latest` and :meth:`latest_frame` return the newest samples and
    :meth:`stats` a counter snapshot, for a ROS timer to poll.
    """

    def __init__(self, config: NatNetClientConfig, *,
                 on_frame: Callable[[FrameSample], None] | None = None,
                 on_model_def: Callable[[ModelDefinitions], None] | None = None,
                 on_server_info: Callable[[ServerInfo], None] | None = None,
                 on_stream_state: Callable[[bool], None] | None = None,
                 receive_clock: Callable[[], float] = time.time,
                 socket_factory: Callable[..., Any] = socket.socket) -> None:
        self._config = config
        self._on_frame = on_frame
        self._on_model_def = on_model_def
        self._on_server_info = on_server_info
        self._on_stream_state = on_stream_state
        self._receive_clock = receive_clock
        self._socket_factory = socket_factory
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._command_sock: Any = None
        self._data_sock: Any = None
        self._server = (config.server_address, config.command_port)
        self._server_host = config.server_address
        self._server_info: ServerInfo | None = None
        self._version: Version | None = (Version.parse(config.assumed_version)
                                         if config.assumed_version else None)
        self._model_def: ModelDefinitions | None = None
        self._names: dict[int, str] = {}
        self._latest: dict[int, RigidBodySample] = {}
        self._latest_frame: FrameSample | None = None
        self._last_frame_mono: float | None = None
        self._last_frame_number: int | None = None
        self._streaming = False
        self._need_modeldef = True
        self._info_stale = False  # after a stall: re-ask SERVERINFO (the server may have changed)
        self._last_connect = -math.inf
        self._last_keepalive = -math.inf
        self._last_modeldef_request = -math.inf
        self._counts = dict.fromkeys((
            'packets_received', 'frames_received', 'parse_errors', 'frames_before_server_info',
            'foreign_packets', 'unknown_messages', 'server_infos_received',
            'model_defs_received', 'connects_sent', 'keepalives_sent', 'modeldef_requests_sent',
            'send_errors', 'stream_timeouts', 'stream_recoveries', 'frame_gaps',
            'frames_out_of_order', 'callback_errors'), 0)
        self._last_error = ''
        self._local_address: tuple[str, int] | None = None
        self._start_error: OSError | None = None

    # ------------------------------------------------------------------ public API
    @property
    def config(self) -> NatNetClientConfig:
        return self._config

    @property
    def server_info(self) -> ServerInfo | None:
        with self._lock:
            return self._server_info

    @property
    def model_definitions(self) -> ModelDefinitions | None:
        with self._lock:
            return self._model_def

    @property
    def local_address(self) -> tuple[str, int] | None:
        """Return the command socket's bound address once the thread has opened it."""
        with self._lock:
            return self._local_address

    def rigid_body_names(self) -> dict[int, str]:
        """Return the rigid-body id -> name map from the newest MODELDEF."""
        with self._lock:
            return dict(self._names)

    def latest(self, rigid_body_id: int) -> RigidBodySample | None:
        """Return the newest sample of a rigid body (tracked or not), or None if never seen."""
        with self._lock:
            return self._latest.get(rigid_body_id)

    def latest_frame(self) -> FrameSample | None:
        """Return the newest frame, or None."""
        with self._lock:
            return self._latest_frame

    def is_streaming(self) -> bool:
        """Return whether a frame arrived within ``stream_timeout_s``."""
        with self._lock:
            last = self._last_frame_mono
        return last is not None and time.monotonic() - last <= self._config.stream_timeout_s

    def stats(self) -> NatNetClientStats:
        """Return a snapshot of the counters."""
        with self._lock:
            return NatNetClientStats(**self._counts, streaming=self._streaming,
                                     last_error=self._last_error)

    def start(self, timeout_s: float = 2.0) -> None:
        """
        Open the sockets in the client thread and return once they are open.

        Raises
        ------
        OSError
            When the sockets could not be opened (the error of the thread is re-raised).

        """
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name='natnet client', daemon=True)
        self._thread.start()
        self._ready.wait(timeout_s)
        if self._start_error is not None:
            self._thread.join(1.0)
            raise self._start_error

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread and close the sockets."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def request_model_def(self) -> None:
        """Ask the thread to re-request MODELDEF at its next iteration."""
        with self._lock:
            self._need_modeldef = True
            self._last_modeldef_request = -math.inf

    def __enter__(self) -> 'NatNetClient':
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ thread internals
    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._counts[name] += n

    def _error(self, text: str) -> None:
        with self._lock:
            self._last_error = text

    def _call(self, callback: Callable[..., None] | None, *args: object) -> None:
        if callback is None:
            return
        try:
            callback(*args)
        except Exception as err:  # noqa: B902 - a user callback must never kill the thread
            self._count('callback_errors')
            self._error(f'callback {getattr(callback, "__name__", callback)!s} raised '
                        f'{type(err).__name__}: {err}')

    def _open(self) -> None:
        config = self._config
        host = socket.gethostbyname(config.server_address)
        self._server = (host, config.command_port)
        self._server_host = host
        sock = self._socket_factory(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, config.receive_buffer_bytes)
            sock.bind((config.local_address if not config.multicast else '', 0))
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        self._command_sock = sock
        if config.multicast:
            self._data_sock = open_multicast_socket(
                config.multicast_group, config.data_port, config.local_address,
                receive_buffer_bytes=config.receive_buffer_bytes,
                socket_factory=self._socket_factory)
        with self._lock:
            self._local_address = tuple(sock.getsockname()[:2])

    def _run(self) -> None:
        try:
            self._open()
        except OSError as err:
            self._start_error = err
            self._error(f'cannot open sockets: {err}')
            self._ready.set()
            self._close()
            return
        self._ready.set()
        selector = selectors.DefaultSelector()
        try:
            selector.register(self._command_sock, selectors.EVENT_READ)
            if self._data_sock is not None:
                selector.register(self._data_sock, selectors.EVENT_READ)
            while not self._stopping.is_set():
                try:
                    self._housekeeping(time.monotonic())
                    for key, _ in selector.select(timeout=0.02):
                        self._drain(key.fileobj)
                except Exception as err:  # noqa: B902 - never let the receive thread die
                    self._count('parse_errors')
                    self._error(f'internal error {type(err).__name__}: {err}')
                    self._stopping.wait(0.01)
        finally:
            selector.close()
            self._close()

    def _close(self) -> None:
        for sock in (self._command_sock, self._data_sock):
            if sock is not None:
                try:
                    sock.close()
                except OSError:
                    pass
        self._command_sock = None
        self._data_sock = None

    def _send(self, data: bytes, counter: str) -> None:
        try:
            self._command_sock.sendto(data, self._server)
        except OSError as err:
            self._count('send_errors')
            self._error(f'send to {self._server} failed: {err}')
            return
        self._count(counter)

    def _housekeeping(self, now: float) -> None:
        config = self._config
        with self._lock:
            have_info = self._server_info is not None
            info_stale = self._info_stale
            last_frame = self._last_frame_mono
            was_streaming = self._streaming
        stalled = last_frame is None or now - last_frame > config.stream_timeout_s
        if was_streaming and stalled:
            with self._lock:
                self._streaming = False
                self._info_stale = True
                self._counts['stream_timeouts'] += 1
                self._last_error = f'no frame for {config.stream_timeout_s} s'
            self._call(self._on_stream_state, False)
        if (not have_info or stalled or info_stale) and \
                now - self._last_connect >= config.connect_retry_s:
            self._last_connect = now
            self._send(encode_connect(config.client_name, Version(4, 1)), 'connects_sent')
        with self._lock:
            need_modeldef = self._need_modeldef
        if have_info and need_modeldef and \
                now - self._last_modeldef_request >= config.modeldef_retry_s:
            self._last_modeldef_request = now
            self._send(encode_request_modeldef(), 'modeldef_requests_sent')
        if not config.multicast and have_info and \
                now - self._last_keepalive >= config.keepalive_period_s:
            self._last_keepalive = now
            self._send(encode_keepalive(), 'keepalives_sent')

    def _drain(self, sock: Any) -> None:
        for _ in range(256):  # bounded: let housekeeping run even under a flood
            try:
                data, addr = sock.recvfrom(RECEIVE_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # ICMP port unreachable from a previous send
                self._count('send_errors')
                self._error(f'server {self._server} refused (port unreachable)')
                continue
            self._handle(data, addr, sock is self._data_sock)

    def _handle(self, data: bytes, addr: tuple, from_data_socket: bool) -> None:
        receive_mono = time.monotonic()
        receive_time = self._receive_clock()
        self._count('packets_received')
        if not from_data_socket and addr[0] != self._server_host:
            self._count('foreign_packets')
            return
        try:
            message_id, _ = split_header(data)
            with self._lock:
                version = self._version
            if message_id in (NAT_FRAMEOFDATA, NAT_MODELDEF) and version is None:
                self._count('frames_before_server_info')
                return
            packet = parse_packet(data, version,
                                  skip_unneeded=self._config.skip_unneeded_sections)
        except NatNetProtocolError as err:
            self._count('parse_errors')
            self._error(f'bad packet from {addr[0]}: {err}')
            return
        message = packet.message
        if packet.message_id == NAT_FRAMEOFDATA:
            self._handle_frame(message, receive_time, receive_mono)
        elif packet.message_id == NAT_SERVERINFO:
            with self._lock:
                self._server_info = message
                self._info_stale = False
                self._version = message.natnet_version
                self._counts['server_infos_received'] += 1
                self._need_modeldef = True
                self._last_modeldef_request = -math.inf
            self._call(self._on_server_info, message)
        elif packet.message_id == NAT_MODELDEF:
            with self._lock:
                self._model_def = message
                self._names = message.rigid_body_names()
                self._counts['model_defs_received'] += 1
                self._need_modeldef = False
                names = dict(self._names)
                self._latest = {k: _rename(v, names.get(k)) for k, v in self._latest.items()}
            self._call(self._on_model_def, message)
        elif packet.message_id in (NAT_RESPONSE, NAT_MESSAGESTRING):
            pass
        else:
            self._count('unknown_messages')

    def _handle_frame(self, frame: FrameOfData, receive_time: float, receive_mono: float) -> None:
        with self._lock:
            clock_hz = self._server_info.hires_clock_hz if self._server_info else None
        latency = frame.system_latency_s(clock_hz)
        capture = receive_time - latency if latency is not None else receive_time
        sample = FrameSample(frame, receive_time, receive_mono, latency, capture)
        became_streaming = False
        with self._lock:
            self._counts['frames_received'] += 1
            last = self._last_frame_number
            if last is not None:
                if frame.frame_number <= last:
                    self._counts['frames_out_of_order'] += 1
                elif frame.frame_number != last + 1:
                    self._counts['frame_gaps'] += 1
            self._last_frame_number = frame.frame_number
            self._last_frame_mono = receive_mono
            if not self._streaming:
                self._streaming = True
                became_streaming = True
                if self._counts['stream_timeouts'] > 0:
                    self._counts['stream_recoveries'] += 1
            self._latest_frame = sample
            for body in frame.rigid_bodies:
                self._latest[body.body_id] = RigidBodySample(
                    body, self._names.get(body.body_id), frame.frame_number, receive_time,
                    receive_mono, latency, capture)
            if frame.tracked_models_changed and not self._need_modeldef:
                self._need_modeldef = True
            if frame.bitstream_changed:
                self._last_connect = -math.inf  # ask for SERVERINFO again
        if became_streaming:
            self._call(self._on_stream_state, True)
        self._call(self._on_frame, sample)


def _rename(sample: RigidBodySample, name: str | None) -> RigidBodySample:
    if sample.name == name:
        return sample
    return RigidBodySample(sample.body, name, sample.frame_number, sample.receive_time_s,
                           sample.receive_monotonic_s, sample.latency_s, sample.capture_time_s)
