"""
fake_motive: a loopback emulator of OptiTrack Motive's NatNet unicast server.

It answers NAT_CONNECT with SERVERINFO and NAT_REQUEST_MODELDEF with MODELDEF (NatNet 3.0 or
4.1), and streams FRAMEOFDATA at ``--rate-hz`` to every client that connected, unicast, from its
command socket. The rigid bodies are: poses received on the pose port from ``fake_gumstix``
instances (already in Motive's frame), static or moving targets given on the command line (ENU,
converted by ``--up-axis``), or, with ``--replay``, the captured packets of a jsonl file.
It binds and sends on 127.0.0.1 only.

Control (UDP text datagrams to the pose port, each answered with ``OK ...``):
``CTL stop`` / ``CTL start`` (stop or resume streaming), ``CTL untrack <id>`` / ``CTL track <id>``,
``CTL quit``. SIGUSR1 toggles streaming. Events are printed as JSON lines on stdout; the first
is ``{"event": "ready", "command_port": ..., "pose_port": ...}``.
"""

import argparse
from dataclasses import dataclass
import json
import math
from pathlib import Path
import selectors
import signal
import socket
import struct
import sys
import time

from qball_driver.motive_frame import enu_to_motive_position, UP_AXES
from qball_driver.natnet import (
    MarkerSetDescription, NAT_CONNECT, NAT_DISCONNECT, NAT_DISCOVERY, NAT_ECHOREQUEST,
    NAT_FRAMEOFDATA, NAT_KEEPALIVE, NAT_MODELDEF, NAT_REQUEST, NAT_REQUEST_MODELDEF,
    NAT_SERVERINFO, NatNetProtocolError, parse_packet, RigidBody, RigidBodyDescription,
    split_header, Version)
from qball_driver.natnet_encode import (
    encode_echo_response, encode_frame, encode_model_def, encode_response, encode_server_info,
    FrameSuffix)

LOOPBACK = '127.0.0.1'
# Pose datagram from fake_gumstix: magic, rigid body id, flags (bit 0 tracked),
# x, y, z [m] and qx, qy, qz, qw, all in Motive's frame.
POSE_MAGIC = b'QBP1'
POSE_STRUCT = struct.Struct('<4sii7d')
# Timed pose datagram: the same, then vx, vy, vz [m/s, Motive's frame] and the sample time [s,
# time.monotonic() of this host]. fake_motive extrapolates the pose to each frame's exposure
# instant, as a camera would see the body then. Without it the frames carried the newest pose
# received from an unsynchronised 120 Hz sender, stamped with the frame's own time: consecutive
# frames differed by 0, 1 or 2 pose steps, and the drivers' finite-difference velocity had a
# noise of tens of percent (paper_lab --hil: phi_dot errors up to 0.07 rad/s).
POSE_TIMED_MAGIC = b'QBP2'
POSE_TIMED_STRUCT = struct.Struct('<4sii11d')
CONTROL_PREFIX = b'CTL '
HIRES_CLOCK_HZ = 10_000_000
SUPPORTED_VERSIONS = ('3.0', '4.1')


def encode_pose(body_id: int, position: tuple[float, float, float],
                quaternion_xyzw: tuple[float, float, float, float], tracked: bool = True,
                velocity: tuple[float, float, float] | None = None,
                sample_s: float | None = None) -> bytes:
    """
    Build the pose datagram that fake_gumstix sends to fake_motive (Motive frame).

    With ``velocity`` [m/s] and ``sample_s`` (the time.monotonic() instant of the pose) it is
    the timed datagram, which fake_motive extrapolates to each frame's exposure instant.
    """
    flags = 1 if tracked else 0
    if velocity is None or sample_s is None:
        return POSE_STRUCT.pack(POSE_MAGIC, body_id, flags, *position, *quaternion_xyzw)
    return POSE_TIMED_STRUCT.pack(POSE_TIMED_MAGIC, body_id, flags, *position,
                                  *quaternion_xyzw, *velocity, sample_s)


@dataclass
class Body:
    """One emulated rigid body (Motive frame)."""

    body_id: int
    name: str
    position: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tracked: bool = True
    sample_s: float | None = None
    """time.monotonic() instant of ``position`` (timed poses); None: a scripted body."""


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    parts = text.split(',')
    if len(parts) != n:
        raise argparse.ArgumentTypeError(f'{what} needs {n} comma-separated numbers; got {text!r}')
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{what} must be numbers; got {text!r}') from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f'{what} must be finite; got {text!r}')
    return values


def _body_spec(text: str) -> tuple[int, str]:
    body_id, _, name = text.partition(':')
    try:
        return int(body_id), name or f'body{int(body_id)}'
    except ValueError:
        raise argparse.ArgumentTypeError(f'--body must be ID[:NAME]; got {text!r}') from None


def _target_spec(text: str) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    parts = text.split(':')
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f'--target must be ID:x,y,z[:vx,vy,vz]; got {text!r}')
    try:
        body_id = int(parts[0])
    except ValueError:
        raise argparse.ArgumentTypeError(f'--target id must be an int; got {text!r}') from None
    position = _floats(parts[1], 3, '--target position')
    velocity = _floats(parts[2], 3, '--target velocity') if len(parts) == 3 else (0.0, 0.0, 0.0)
    return body_id, position, velocity


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of fake_motive."""
    parser = argparse.ArgumentParser(prog='fake_motive', description=__doc__.split('\n')[1])
    parser.add_argument('--command-port', type=int, default=1510,
                        help='NatNet command port on 127.0.0.1 (0: ephemeral) [default 1510]')
    parser.add_argument('--pose-port', type=int, default=0,
                        help='UDP port for fake_gumstix poses and control commands (0: ephemeral)')
    parser.add_argument('--natnet-version', choices=SUPPORTED_VERSIONS, default='3.0')
    parser.add_argument('--rate-hz', type=float, default=120.0, help='frame rate [Hz]')
    parser.add_argument('--latency-ms', type=float, default=5.0,
                        help='camera-to-transmit latency written into the frames [ms]')
    parser.add_argument('--up-axis', choices=UP_AXES, default='y',
                        help="Motive's streaming up axis, used to convert --target (ENU)")
    parser.add_argument('--body', type=_body_spec, action='append', default=[],
                        help='ID[:NAME]: a rigid body to announce in MODELDEF (poses come from '
                        'fake_gumstix); repeatable')
    parser.add_argument('--target', type=_target_spec, action='append', default=[],
                        help='ID:x,y,z[:vx,vy,vz]: a target at an ENU position [m] moving at a '
                        'constant ENU velocity [m/s]; repeatable')
    parser.add_argument('--untracked', type=int, action='append', default=[],
                        help='rigid body id to report as untracked from the start; repeatable')
    parser.add_argument('--replay', type=Path, default=None,
                        help='stream the captured packets of a traffic_udp_packets.jsonl file')
    parser.add_argument('--client-timeout-s', type=float, default=10.0,
                        help='forget a client that sent nothing for this long [s]')
    parser.add_argument('--stopped', action='store_true', help='start with streaming stopped')
    return parser


class FakeMotive:
    """The emulator's state and single-threaded event loop."""

    def __init__(self, args: argparse.Namespace) -> None:
        self._args = args
        self._version = Version.parse(args.natnet_version)
        self._period_s = 1.0 / args.rate_hz
        self._streaming = not args.stopped
        self._toggles = 0
        self._quit = False
        self._clients: dict[tuple[str, int], float] = {}
        self._bodies: dict[int, Body] = {}
        self._models_changed_frames = 0
        self._frame_number = 0
        self._replay_frames: list[bytes] = []
        self._replay_info: bytes | None = None
        self._replay_modeldef: bytes | None = None
        self._t0 = time.monotonic()
        for body_id, name in args.body:
            # Untracked until its fake_gumstix sends the first pose: Motive never reports a body
            # it has not seen, and a body reported tracked at the origin made a driver latch
            # its start-up hold there and fly the vehicle to (0, 0) (a composed HIL run, whose
            # drivers were up before the emulated vehicles' first poses).
            self._bodies[body_id] = Body(body_id, name, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                                         tracked=False)
        for body_id, position, velocity in args.target:
            self._bodies[body_id] = Body(
                body_id, f'target{body_id}', enu_to_motive_position(position, args.up_axis),
                (0.0, 0.0, 0.0, 1.0), enu_to_motive_position(velocity, args.up_axis))
        # Untracked through the set only: ``CTL track <id>`` must bring the body back (a target
        # has no pose datagrams that would set its own flag again).
        self._untracked = set(args.untracked)
        if args.replay is not None:
            self._load_replay(args.replay)
        self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._command.bind((LOOPBACK, args.command_port))
        self._command.setblocking(False)
        self._pose = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._pose.bind((LOOPBACK, args.pose_port))
        self._pose.setblocking(False)

    def _load_replay(self, path: Path) -> None:
        for line in path.read_text().splitlines():
            if not line.strip():
                continue
            record = json.loads(line)
            data = bytes.fromhex(record['packet_hex'])
            message_id = record['message_id']
            if message_id == NAT_FRAMEOFDATA:
                self._replay_frames.append(data)
            elif message_id == NAT_SERVERINFO and self._replay_info is None:
                self._replay_info = data
            elif message_id == NAT_MODELDEF and self._replay_modeldef is None:
                self._replay_modeldef = data
        if not self._replay_frames or self._replay_info is None:
            raise ValueError(f'{path} has no server info or no frames to replay')
        info = parse_packet(self._replay_info).message
        self._version = info.natnet_version

    @property
    def ports(self) -> tuple[int, int]:
        return self._command.getsockname()[1], self._pose.getsockname()[1]

    def toggle_streaming(self, *_: object) -> None:
        """Toggle streaming (SIGUSR1 handler: only counts; the loop applies and reports it)."""
        self._toggles += 1

    def request_quit(self, *_: object) -> None:
        self._quit = True

    # ------------------------------------------------------------------ packets
    def _server_info(self) -> bytes:
        if self._replay_info is not None:
            return self._replay_info
        return encode_server_info(self._version, hires_clock_hz=HIRES_CLOCK_HZ,
                                  data_port=self._command.getsockname()[1], is_multicast=False)

    def _model_def(self) -> bytes:
        if self._replay_modeldef is not None:
            return self._replay_modeldef
        descriptions: list[MarkerSetDescription | RigidBodyDescription] = []
        for body in sorted(self._bodies.values(), key=lambda b: b.body_id):
            descriptions.append(MarkerSetDescription(body.name, ('Marker1', 'Marker2',
                                                                 'Marker3')))
            descriptions.append(RigidBodyDescription(
                body.name, body.body_id, -1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                ((0.1, 0.0, 0.0), (0.0, 0.0, 0.1), (-0.1, 0.0, 0.0)), (1, 2, 3),
                ('Marker1', 'Marker2', 'Marker3')))
        return encode_model_def(descriptions, self._version)

    def _frame(self, now: float) -> bytes:
        if self._replay_frames:
            data = self._replay_frames[self._frame_number % len(self._replay_frames)]
            self._frame_number += 1
            return data
        self._frame_number += 1
        elapsed = now - self._t0
        exposure_s = now - self._args.latency_ms * 1e-3
        bodies = []
        for body in sorted(self._bodies.values(), key=lambda b: b.body_id):
            tracked = body.tracked and body.body_id not in self._untracked
            # A timed pose is moved to this frame's exposure instant; a scripted body moves at
            # its constant velocity from the start.
            dt = elapsed if body.sample_s is None else exposure_s - body.sample_s
            position = tuple(p + v * dt for p, v in zip(body.position, body.velocity))
            if tracked:
                bodies.append(RigidBody(body.body_id, position, body.quaternion_xyzw, 0.0002, 1,
                                        True))
            else:  # Motive reports an untracked body with no valid pose
                bodies.append(RigidBody(body.body_id, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0),
                                        0.0, 0, False))
        transmit = int(now * HIRES_CLOCK_HZ)
        latency_ticks = int(self._args.latency_ms * 1e-3 * HIRES_CLOCK_HZ)
        params = 0
        if self._models_changed_frames > 0:
            self._models_changed_frames -= 1
            params |= 0x02
        # Motive's frame timestamp is the camera time since the start: the exposure instant, not
        # frame_number * period (this loop skips frames when it falls behind, and the drivers
        # difference poses over these timestamps).
        suffix = FrameSuffix(timestamp_s=max(0.0, exposure_s - self._t0),
                             stamp_camera_mid_exposure=max(0, transmit - latency_ticks),
                             stamp_data_received=max(0, transmit - HIRES_CLOCK_HZ // 10_000),
                             stamp_transmit=transmit, params=params)
        return encode_frame(self._frame_number, bodies, self._version, suffix)

    # ------------------------------------------------------------------ event handling
    def _reply(self, sock: socket.socket, data: bytes, addr: tuple[str, int]) -> None:
        if not addr[0].startswith('127.'):
            return  # loopback only
        try:
            sock.sendto(data, addr)
        except OSError as err:
            emit('send_error', address=list(addr), error=str(err))

    def _on_command(self, data: bytes, addr: tuple[str, int], now: float) -> None:
        if not addr[0].startswith('127.'):
            return
        try:
            message_id, payload = split_header(data)
        except NatNetProtocolError:
            emit('bad_command', address=list(addr))
            return
        if message_id != NAT_DISCONNECT:
            known = addr in self._clients
            self._clients[addr] = now
            if not known:
                emit('client', address=list(addr), message_id=message_id)
        if message_id in (NAT_CONNECT, NAT_DISCOVERY):
            self._reply(self._command, self._server_info(), addr)
        elif message_id == NAT_REQUEST_MODELDEF:
            self._reply(self._command, self._model_def(), addr)
            emit('modeldef_sent', address=list(addr))
        elif message_id == NAT_KEEPALIVE:
            pass
        elif message_id == NAT_DISCONNECT:
            self._clients.pop(addr, None)
        elif message_id == NAT_REQUEST:
            text = payload.split(b'\0', 1)[0].decode('utf-8', errors='replace')
            if text == 'FrameRate':
                self._reply(self._command, encode_response(struct.pack('<f',
                                                                       self._args.rate_hz)),
                            addr)
            elif text.startswith('Bitstream'):
                self._reply(self._command, encode_response(
                    f'Bitstream,{self._version.major}.{self._version.minor}'), addr)
            else:
                self._reply(self._command, encode_response('OK'), addr)
        elif message_id == NAT_ECHOREQUEST and len(payload) >= 8:
            client_time = struct.unpack_from('<Q', payload)[0]
            self._reply(self._command, encode_echo_response(
                client_time, int(now * HIRES_CLOCK_HZ)), addr)

    def _on_pose(self, data: bytes, addr: tuple[str, int]) -> None:
        if data.startswith(CONTROL_PREFIX):
            self._on_control(data[len(CONTROL_PREFIX):].decode('utf-8', errors='replace'), addr)
            return
        if len(data) == POSE_STRUCT.size and data.startswith(POSE_MAGIC):
            _, body_id, flags, *values = POSE_STRUCT.unpack(data)
        elif len(data) == POSE_TIMED_STRUCT.size and data.startswith(POSE_TIMED_MAGIC):
            _, body_id, flags, *values = POSE_TIMED_STRUCT.unpack(data)
        else:
            emit('bad_pose', address=list(addr), n_bytes=len(data))
            return
        if not all(math.isfinite(v) for v in values):
            emit('bad_pose', address=list(addr), body_id=body_id)
            return
        body = self._bodies.get(body_id)
        if body is None:
            body = Body(body_id, f'body{body_id}', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
            self._bodies[body_id] = body
            self._models_changed_frames = 3
            emit('new_body', body_id=body_id)
        body.position = tuple(values[0:3])
        body.quaternion_xyzw = tuple(values[3:7])
        body.tracked = bool(flags & 1)
        if len(values) == 11:
            body.velocity = tuple(values[7:10])
            body.sample_s = values[10]

    def _on_control(self, text: str, addr: tuple[str, int]) -> None:
        words = text.split()
        reply = 'OK ' + text
        if words == ['stop']:
            self._streaming = False
            emit('streaming', on=False, cause='control')
        elif words == ['start']:
            self._streaming = True
            emit('streaming', on=True, cause='control')
        elif len(words) == 2 and words[0] in ('untrack', 'track') and words[1].lstrip(
                '-').isdigit():
            if words[0] == 'untrack':
                self._untracked.add(int(words[1]))
            else:
                self._untracked.discard(int(words[1]))
        elif words == ['quit']:
            self._quit = True
        else:
            reply = 'ERR unknown command ' + text
        emit('control', command=text, reply=reply)
        self._reply(self._pose, reply.encode('utf-8'), addr)

    def run(self) -> int:
        selector = selectors.DefaultSelector()
        selector.register(self._command, selectors.EVENT_READ, 'command')
        selector.register(self._pose, selectors.EVENT_READ, 'pose')
        next_frame = time.monotonic()
        try:
            while not self._quit:
                while self._toggles > 0:
                    self._toggles -= 1
                    self._streaming = not self._streaming
                    emit('streaming', on=self._streaming, cause='SIGUSR1')
                timeout = max(0.0, next_frame - time.monotonic())
                for key, _ in selector.select(timeout=min(timeout, 0.1)):
                    for _ in range(256):
                        try:
                            data, addr = key.fileobj.recvfrom(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except ConnectionRefusedError:
                            continue
                        if key.data == 'command':
                            self._on_command(data, addr, time.monotonic())
                        else:
                            self._on_pose(data, addr)
                now = time.monotonic()
                if now < next_frame:
                    continue
                next_frame += self._period_s
                if next_frame < now:  # fell behind (CPU load): do not burst
                    next_frame = now + self._period_s
                for addr, seen in list(self._clients.items()):
                    if now - seen > self._args.client_timeout_s:
                        del self._clients[addr]
                        emit('client_timeout', address=list(addr))
                if self._streaming and self._clients:
                    frame = self._frame(now)
                    for addr in list(self._clients):
                        self._reply(self._command, frame, addr)
        finally:
            selector.close()
            self._command.close()
            self._pose.close()
        return 0


def emit(event: str, **fields: object) -> None:
    """Print one JSON event line on stdout (flushed, for tests and logs)."""
    print(json.dumps({'event': event, **fields}), flush=True)


def main(args: list[str] | None = None) -> int:
    """Run fake_motive until SIGINT/SIGTERM or ``CTL quit``."""
    parsed = build_parser().parse_args(args)
    if not parsed.rate_hz > 0.0 or not math.isfinite(parsed.rate_hz):
        print('fake_motive: --rate-hz must be > 0', file=sys.stderr)
        return 2
    try:
        server = FakeMotive(parsed)
    except (OSError, ValueError) as err:
        print(f'fake_motive: {err}', file=sys.stderr)
        return 1
    signal.signal(signal.SIGUSR1, server.toggle_streaming)
    signal.signal(signal.SIGTERM, server.request_quit)
    signal.signal(signal.SIGINT, server.request_quit)
    command_port, pose_port = server.ports
    emit('ready', command_port=command_port, pose_port=pose_port,
         natnet_version=f'{server._version.major}.{server._version.minor}')
    return server.run()


if __name__ == '__main__':
    sys.exit(main())
