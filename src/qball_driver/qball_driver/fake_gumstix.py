"""
fake_gumstix: a loopback emulator of one Qball-X4 Gumstix.

It takes the setpoint stream of ``qball_driver`` in the opposite role of the driver (``--role
server`` listens on ``--uri``, ``--role client`` connects to it and reconnects), decodes each
vector with the configured layout, flies a simulated vehicle with the identified model
(``uav_tactics_control.model.PlantModel``: second-order x/y, first-order altitude, heading
follows yaw_d) and sends its pose, in Motive's frame, over UDP to ``fake_motive``'s pose port.
It binds and sends on 127.0.0.1 only. Events are JSON lines on stdout; the first is
``{"event": "ready", ...}`` with the bound port. ``--log-setpoints`` prints every vector.
"""

import argparse
import json
import math
from pathlib import Path
import selectors
import signal
import socket
import struct
import sys
import time
from typing import Any

import numpy as np
from qball_driver.fake_motive import encode_pose
from qball_driver.gumstix import GumstixCommand, GumstixLayout, StreamUri
from qball_driver.motive_frame import (
    enu_to_motive_position, enu_to_motive_quaternion, motive_to_enu_position,
    quaternion_from_yaw, UP_AXES)

LOOPBACK = '127.0.0.1'


def _optional_index(text: str) -> int | None:
    value = int(text)
    return None if value < 0 else value


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser of fake_gumstix."""
    parser = argparse.ArgumentParser(prog='fake_gumstix', description=__doc__.split('\n')[1])
    parser.add_argument('--uri', required=True,
                        help='QUARC stream URI on 127.0.0.1, e.g. tcpip://127.0.0.1:18000 '
                        '(port 0 with --role server: ephemeral)')
    parser.add_argument('--role', choices=('server', 'client'), default='server',
                        help="this emulator's role (the driver has the other one)")
    parser.add_argument('--rigid-body-id', type=int, default=1)
    parser.add_argument('--motive-pose-port', type=int, default=0,
                        help="fake_motive's pose port on 127.0.0.1 (0: do not send poses)")
    parser.add_argument('--up-axis', choices=UP_AXES, default='y',
                        help="Motive's up axis for the poses sent to fake_motive")
    parser.add_argument('--setpoint-frame', choices=('world', 'motive'), default='world',
                        help='frame of the received setpoints (gumstix_frame of the driver)')
    parser.add_argument('--model', default='R1', help='model name in config/models.yaml')
    parser.add_argument('--models-file', type=Path, default=None,
                        help='models YAML (default: the repository config/models.yaml)')
    parser.add_argument('--initial', default='0,0,0', help='initial ENU position x,y,z [m]')
    parser.add_argument('--initial-yaw-rad', type=float, default=0.0)
    parser.add_argument('--rate-hz', type=float, default=200.0, help='integration rate [Hz]')
    parser.add_argument('--pose-rate-hz', type=float, default=120.0,
                        help='rate of the poses sent to fake_motive [Hz]')
    parser.add_argument('--telemetry-rate-hz', type=float, default=10.0,
                        help='rate of the state vectors sent back to the driver [Hz] (0: never; '
                        'a UDP client must send to be learnt by a UDP server)')
    parser.add_argument('--n-doubles', type=int, default=8)
    parser.add_argument('--x-index', type=int, default=0)
    parser.add_argument('--y-index', type=int, default=1)
    parser.add_argument('--z-index', type=int, default=2)
    parser.add_argument('--yaw-index', type=_optional_index, default=3, help='-1: none')
    parser.add_argument('--heartbeat-index', type=_optional_index, default=4, help='-1: none')
    parser.add_argument('--stop-index', type=_optional_index, default=None, help='-1: none')
    parser.add_argument('--stop-value', type=float, default=1.0)
    parser.add_argument('--log-setpoints', action='store_true',
                        help='print every received vector as a JSON line')
    return parser


def emit(event: str, **fields: object) -> None:
    """Print one JSON event line on stdout (flushed)."""
    print(json.dumps({'event': event, **fields}), flush=True)


def _load_model(name: str, path: Path | None) -> Any:
    """Load ``uav_tactics_control.model.PlantModel`` ``name`` (imported here, at run time)."""
    from uav_tactics_control.model import PlantModel
    if path is None:
        local = Path.cwd() / 'config' / 'models.yaml'
        try:
            return PlantModel.from_config(name)
        except FileNotFoundError:
            if not local.is_file():
                raise
            path = local
    return PlantModel.from_config(name, path)


class FakeGumstix:
    """Setpoint receiver, vehicle simulation and pose sender in one event loop."""

    def __init__(self, args: argparse.Namespace) -> None:
        self._args = args
        self._uri = StreamUri.parse(args.uri)
        if self._uri.host not in (LOOPBACK, 'localhost'):
            raise ValueError(f'fake_gumstix uses 127.0.0.1 only; got {args.uri!r}')
        self._layout = GumstixLayout(
            n_doubles=args.n_doubles, x_index=args.x_index, y_index=args.y_index,
            z_index=args.z_index, yaw_index=args.yaw_index,
            heartbeat_index=args.heartbeat_index, stop_index=args.stop_index,
            stop_value=args.stop_value)
        self._model = _load_model(args.model, args.models_file)
        x, y, z = (float(v) for v in args.initial.split(','))
        self._state = np.array([[x, y, 0.0, 0.0]])
        self._state_s = time.monotonic()  # time.monotonic() instant of self._state
        self._z = z
        self._yaw = args.initial_yaw_rad
        self._setpoint = np.array([[x, y]])
        self._z_d = z
        self._yaw_d = self._yaw
        self._quit = False
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self._buffer = b''
        self._n_received = 0
        self._n_bad = 0
        self._last_sequence: int | None = None
        self._next_connect = 0.0
        self._backoff_s = 0.05
        self._pose_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._pose_sock.bind((LOOPBACK, 0))
        self._udp_peer: tuple[str, int] | None = None
        if self._uri.scheme == 'tcpip' and args.role == 'server':
            self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._listener.bind((LOOPBACK, self._uri.port))
            self._listener.listen(1)
            self._listener.setblocking(False)
        elif self._uri.scheme == 'udp':
            self._conn = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            if args.role == 'server':
                self._conn.bind((LOOPBACK, self._uri.port))
            else:
                self._conn.bind((LOOPBACK, 0))
                self._udp_peer = (LOOPBACK, self._uri.port)
            self._conn.setblocking(False)

    @property
    def port(self) -> int:
        if self._listener is not None:
            return self._listener.getsockname()[1]
        if self._conn is not None and self._args.role == 'server':
            return self._conn.getsockname()[1]
        return self._uri.port

    def request_quit(self, *_: object) -> None:
        self._quit = True

    # ------------------------------------------------------------------ link
    def _try_connect(self, now: float) -> None:
        if now < self._next_connect:
            return
        try:
            sock = socket.create_connection((LOOPBACK, self._uri.port), timeout=0.2)
        except OSError:
            self._next_connect = now + self._backoff_s
            self._backoff_s = min(2.0 * self._backoff_s, 1.0)
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._conn = sock
        self._buffer = b''
        self._backoff_s = 0.05
        emit('connected', peer=list(sock.getpeername()[:2]))

    def _drop(self, reason: str) -> None:
        if self._conn is not None and self._uri.scheme == 'tcpip':
            self._conn.close()
            self._conn = None
            self._buffer = b''
            emit('disconnected', reason=reason)

    def _accept(self) -> None:
        try:
            sock, peer = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self._conn is not None:
            self._drop('replaced by a new connection')
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._conn = sock
        self._buffer = b''
        emit('connected', peer=list(peer[:2]))

    def _read(self) -> None:
        if self._conn is None:
            return
        if self._uri.scheme == 'udp':
            for _ in range(256):
                try:
                    data, addr = self._conn.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    return
                except ConnectionRefusedError:
                    continue
                if self._args.role == 'server' and addr != self._udp_peer:
                    self._udp_peer = addr
                    emit('connected', peer=list(addr[:2]))
                self._on_message(data)
            return
        try:
            data = self._conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as err:
            self._drop(f'receive failed: {err}')
            return
        if not data:
            self._drop('peer closed the connection')
            return
        self._buffer += data
        n = self._layout.message_bytes
        while len(self._buffer) >= n:
            message, self._buffer = self._buffer[:n], self._buffer[n:]
            self._on_message(message)

    def _on_message(self, data: bytes) -> None:
        try:
            command = self._layout.unpack(data)
        except ValueError:
            self._n_bad += 1
            emit('bad_message', n_bytes=len(data))
            return
        values = (command.x_m, command.y_m, command.z_m, command.yaw_rad)
        if not all(math.isfinite(v) for v in values):
            self._n_bad += 1
            emit('bad_message', reason='non-finite')
            return
        self._n_received += 1
        position = (command.x_m, command.y_m, command.z_m)
        if self._args.setpoint_frame == 'motive':
            position = motive_to_enu_position(position, self._args.up_axis)
        self._setpoint[0, 0], self._setpoint[0, 1] = position[0], position[1]
        self._z_d = position[2]
        self._yaw_d = command.yaw_rad
        if self._args.log_setpoints:
            emit('setpoint', values=list(struct.unpack(f'<{self._layout.n_doubles}d', data)),
                 sequence=command.sequence, stop=command.stop)
        if command.stop:
            emit('stop', setpoint=list(position))
        if self._n_received == 1:
            emit('first_setpoint', setpoint=list(position), sequence=command.sequence)
        self._last_sequence = command.sequence

    def _send_telemetry(self) -> None:
        if self._conn is None:
            return
        x, y = self._state[0, 0], self._state[0, 1]
        data = self._layout.pack(GumstixCommand(float(x), float(y), float(self._z),
                                                float(self._yaw), self._n_received))
        try:
            if self._uri.scheme == 'udp':
                if self._udp_peer is not None:
                    self._conn.sendto(data, self._udp_peer)
            else:
                self._conn.send(data)
        except (BlockingIOError, ConnectionRefusedError):
            pass
        except OSError as err:
            self._drop(f'send failed: {err}')

    # ------------------------------------------------------------------ vehicle
    def _integrate(self, dt_s: float) -> None:
        self._state = self._model.step(self._state, self._setpoint, dt_s)
        self._z = float(self._model.step_altitude(self._z, self._z_d, dt_s))
        alpha = 1.0 - math.exp(-dt_s / 0.5)  # heading follows yaw_d with a 0.5 s lag
        error = math.atan2(math.sin(self._yaw_d - self._yaw), math.cos(self._yaw_d - self._yaw))
        self._yaw += alpha * error

    def _send_pose(self) -> None:
        if self._args.motive_pose_port <= 0:
            return
        enu = (float(self._state[0, 0]), float(self._state[0, 1]), self._z)
        enu_velocity = (float(self._state[0, 2]), float(self._state[0, 3]), 0.0)
        up = self._args.up_axis
        # A timed pose (state, velocity and the instant of the last integration step), so that
        # fake_motive can place it at each frame's exposure instant.
        data = encode_pose(self._args.rigid_body_id, enu_to_motive_position(enu, up),
                           enu_to_motive_quaternion(quaternion_from_yaw(self._yaw), up),
                           velocity=enu_to_motive_position(enu_velocity, up),
                           sample_s=self._state_s)
        try:
            self._pose_sock.sendto(data, (LOOPBACK, self._args.motive_pose_port))
        except OSError:
            pass

    def state(self) -> dict:
        return {'x': float(self._state[0, 0]), 'y': float(self._state[0, 1]), 'z': self._z,
                'yaw': self._yaw, 'received': self._n_received, 'bad': self._n_bad}

    def run(self) -> int:
        args = self._args
        dt_s = 1.0 / args.rate_hz
        pose_period = 1.0 / args.pose_rate_hz
        telemetry_period = 1.0 / args.telemetry_rate_hz if args.telemetry_rate_hz > 0 else None
        now = time.monotonic()
        next_step, next_pose, next_telemetry, next_status = now, now, now, now + 1.0
        try:
            while not self._quit:
                now = time.monotonic()
                if self._uri.scheme == 'tcpip' and args.role == 'client' and self._conn is None:
                    self._try_connect(now)
                watch = [s for s in (self._listener, self._conn) if s is not None]
                timeout = max(0.0, min(next_step, next_pose) - now)
                if watch:
                    selector = selectors.DefaultSelector()
                    for sock in watch:
                        selector.register(sock, selectors.EVENT_READ)
                    ready = [key.fileobj for key, _ in selector.select(timeout=timeout)]
                    selector.close()
                else:
                    time.sleep(min(timeout, 0.02))
                    ready = []
                if self._listener is not None and self._listener in ready:
                    self._accept()
                if self._conn is not None and self._conn in ready:
                    self._read()
                now = time.monotonic()
                if now - next_step > 1.0:  # stalled (suspended process): do not catch up
                    next_step = now
                while next_step <= now:
                    self._integrate(dt_s)
                    next_step += dt_s
                self._state_s = next_step  # each step advances the state to its scheduled end
                if next_pose <= now:
                    self._send_pose()
                    next_pose = max(next_pose + pose_period, now)
                if telemetry_period is not None and next_telemetry <= now:
                    self._send_telemetry()
                    next_telemetry = max(next_telemetry + telemetry_period, now)
                if next_status <= now:
                    emit('status', **self.state())
                    next_status = now + 1.0
        finally:
            for sock in (self._listener, self._conn, self._pose_sock):
                if sock is not None:
                    sock.close()
        emit('exit', **self.state())
        return 0


def main(args: list[str] | None = None) -> int:
    """Run fake_gumstix until SIGINT or SIGTERM."""
    parsed = build_parser().parse_args(args)
    for name in ('rate_hz', 'pose_rate_hz'):
        if not getattr(parsed, name) > 0.0:
            print(f'fake_gumstix: --{name.replace("_", "-")} must be > 0', file=sys.stderr)
            return 2
    try:
        emulator = FakeGumstix(parsed)
    except (OSError, ValueError) as err:
        print(f'fake_gumstix: {err}', file=sys.stderr)
        return 1
    signal.signal(signal.SIGTERM, emulator.request_quit)
    signal.signal(signal.SIGINT, emulator.request_quit)
    emit('ready', port=emulator.port, role=parsed.role, uri=parsed.uri,
         rigid_body_id=parsed.rigid_body_id)
    return emulator.run()


if __name__ == '__main__':
    sys.exit(main())
