"""
Parse NatNet (OptiTrack Motive) packets, NatNet 2.5 to 4.2, without sockets.

The byte layouts follow ``shared/NATNET.md`` sections 1.3 to 1.7. Everything is little-endian.
Every count is checked against the bytes left before anything is read, so a malformed or
truncated packet raises :class:`NatNetProtocolError` (a ``ValueError`` carrying the byte offset
into the payload) and nothing else. Quaternions are kept as ``(x, y, z, w)`` exactly as streamed;
no Euler angles are computed here. Positions are in metres in Motive's world frame.
"""

from dataclasses import dataclass
import math
import struct

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100

# Rigid-body params bit 0: tracked in this frame (NatNet >= 2.6).
RB_TRACKING_VALID = 0x01
# Frame params bits.
FRAME_RECORDING = 0x01
FRAME_MODELS_CHANGED = 0x02
FRAME_BITSTREAM_CHANGED = 0x04

# Description types in MODELDEF.
DESC_MARKERSET = 0
DESC_RIGIDBODY = 1
DESC_SKELETON = 2
DESC_FORCEPLATE = 3
DESC_DEVICE = 4
DESC_CAMERA = 5
DESC_ASSET = 6

NAME_FIELD_BYTES = 256

_I16 = struct.Struct('<h')
_U16 = struct.Struct('<H')
_I32 = struct.Struct('<i')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_F32 = struct.Struct('<f')
_F64 = struct.Struct('<d')
_HEADER = struct.Struct('<HH')
_POSE = struct.Struct('<i7f')  # id, x, y, z, qx, qy, qz, qw


class NatNetProtocolError(ValueError):
    """A malformed, truncated or unsupported NatNet packet."""

    def __init__(self, message: str, offset: int) -> None:
        super().__init__(f'{message} (at byte {offset})')
        self.offset = offset
        self.reason = message


@dataclass(frozen=True, order=True)
class Version:
    """
    A NatNet or application version, compared as the tuple (major, minor, build, revision).

    Version 0.0 means "latest" (the SDK convention): :meth:`at_least` is then always true.
    """

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    @classmethod
    def parse(cls, text: str) -> 'Version':
        """Build a version from a string such as ``'4.1'`` or ``'3.0.0.0'``."""
        parts = text.strip().split('.')
        if not 1 <= len(parts) <= 4 or not all(p.isdigit() for p in parts):
            raise ValueError(f'version must look like "major.minor"; got {text!r}')
        numbers = [int(p) for p in parts] + [0] * (4 - len(parts))
        return cls(*numbers)

    def at_least(self, major: int, minor: int) -> bool:
        """Return whether this stream version is >= major.minor (0.0 counts as latest)."""
        if self.major == 0 and self.minor == 0:
            return True
        return (self.major, self.minor) >= (major, minor)

    def __str__(self) -> str:
        return f'{self.major}.{self.minor}.{self.build}.{self.revision}'


@dataclass(frozen=True)
class RigidBody:
    """
    One rigid body of a frame.

    ``position`` is (x, y, z) in metres and ``quaternion_xyzw`` is (x, y, z, w), both in Motive's
    world frame as streamed, float32 values widened to float. ``params`` is None before NatNet 2.6
    (no tracking flag on the wire; ``tracking_valid`` is then True). ``mean_error`` is in metres,
    NaN before NatNet 2.0. ``n_markers_inline`` counts the per-body markers of the 2.x layout.
    """

    body_id: int
    position: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]
    mean_error: float
    params: int | None
    tracking_valid: bool
    n_markers_inline: int = 0


@dataclass(frozen=True)
class MarkerSet:
    """A named marker set of a frame with its marker positions (m, Motive frame)."""

    name: str
    markers: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class Skeleton:
    """A skeleton of a frame; each bone is a rigid body with id ``skeleton_id << 16 | bone``."""

    skeleton_id: int
    bones: tuple[RigidBody, ...]


@dataclass(frozen=True)
class LabeledMarker:
    """
    A labeled marker of a frame.

    ``params`` is None before 2.6 and ``residual`` is None before 3.0.
    """

    label_id: int
    position: tuple[float, float, float]
    size: float
    params: int | None
    residual: float | None

    @property
    def model_id(self) -> int:
        return (self.label_id >> 16) & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.label_id & 0xFFFF


@dataclass(frozen=True)
class FrameOfData:
    """
    One NAT_FRAMEOFDATA packet.

    Fields that a version does not carry are None (``latency`` exists only before 3.0,
    ``timestamp_s`` from 2.6, the hi-res stamps from 3.0, precision timestamps from 4.1,
    ``params`` from 2.6).
    When the frame was parsed with ``skip_unneeded=True`` on a 4.1+ stream, the marker sets,
    skeletons and labeled markers are empty and only their counts are kept.
    ``trailing`` holds the bytes after the frame params (the end-of-data tag): empty or 4 bytes.
    """

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...]
    markersets: tuple[MarkerSet, ...]
    n_markersets: int
    n_other_markers: int
    skeletons: tuple[Skeleton, ...]
    n_skeletons: int
    n_assets: int | None
    labeled_markers: tuple[LabeledMarker, ...]
    n_labeled_markers: int
    n_force_plates: int | None
    n_devices: int | None
    latency: float | None
    timecode: int
    timecode_sub: int
    timestamp_s: float | None
    stamp_camera_mid_exposure: int | None
    stamp_data_received: int | None
    stamp_transmit: int | None
    precision_timestamp_secs: int | None
    precision_timestamp_frac_secs: int | None
    params: int | None
    trailing: bytes
    sections_skipped: bool = False

    @property
    def is_recording(self) -> bool:
        return bool((self.params or 0) & FRAME_RECORDING)

    @property
    def tracked_models_changed(self) -> bool:
        return bool((self.params or 0) & FRAME_MODELS_CHANGED)

    @property
    def bitstream_changed(self) -> bool:
        return bool((self.params or 0) & FRAME_BITSTREAM_CHANGED)

    def rigid_body(self, rigid_body_id: int) -> RigidBody | None:
        """Return the rigid body with this id, or None when the frame does not carry it."""
        for body in self.rigid_bodies:
            if body.body_id == rigid_body_id:
                return body
        return None

    def system_latency_s(self, clock_hz: int | None) -> float | None:
        """
        Return the latency from camera mid-exposure to transmit, in seconds.

        Parameters
        ----------
        clock_hz
            The hi-res clock frequency from SERVERINFO (NatNet >= 3.0).

        Returns
        -------
        float | None
            ``(stamp_transmit - stamp_camera_mid_exposure) / clock_hz``, or None when unknown
            (no stamps, no clock, or a negative or non-finite result).

        """
        return _stamp_delta_s(self.stamp_transmit, self.stamp_camera_mid_exposure, clock_hz)

    def software_latency_s(self, clock_hz: int | None) -> float | None:
        """Return the latency from data received to transmit, in seconds, or None when unknown."""
        return _stamp_delta_s(self.stamp_transmit, self.stamp_data_received, clock_hz)


def _stamp_delta_s(later: int | None, earlier: int | None, clock_hz: int | None) -> float | None:
    if later is None or earlier is None or not clock_hz or clock_hz <= 0:
        return None
    delta = (later - earlier) / clock_hz
    if not math.isfinite(delta) or delta < 0.0:
        return None
    return delta


@dataclass(frozen=True)
class ServerInfo:
    """
    NAT_SERVERINFO: the application and the NatNet version of the stream.

    The connection fields (clock, data port, multicast) exist from NatNet 3.0 on; they are None
    for a 264-byte 2.x payload.
    """

    app_name: str
    app_version: Version
    natnet_version: Version
    hires_clock_hz: int | None = None
    data_port: int | None = None
    is_multicast: bool | None = None
    multicast_address: str | None = None


@dataclass(frozen=True)
class ConnectRequest:
    """NAT_CONNECT or NAT_DISCOVERY payload: client name and two version fields."""

    name: str
    version_a: Version | None
    version_b: Version | None


@dataclass(frozen=True)
class MarkerSetDescription:
    """MODELDEF type 0."""

    name: str
    marker_names: tuple[str, ...]


@dataclass(frozen=True)
class RigidBodyDescription:
    """
    MODELDEF type 1.

    ``quaternion_xyzw`` exists from 4.2 on (None before); the marker lists from 3.0 on and the
    marker names from 4.0 on (empty before).
    """

    name: str
    body_id: int
    parent_id: int
    offset: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float] | None
    marker_offsets: tuple[tuple[float, float, float], ...]
    marker_active_labels: tuple[int, ...]
    marker_names: tuple[str, ...]


@dataclass(frozen=True)
class SkeletonDescription:
    """MODELDEF type 2."""

    name: str
    skeleton_id: int
    bones: tuple[RigidBodyDescription, ...]


@dataclass(frozen=True)
class ForcePlateDescription:
    """MODELDEF type 3 (NatNet >= 3.0), summarised."""

    plate_id: int
    serial: str
    channel_names: tuple[str, ...]


@dataclass(frozen=True)
class DeviceDescription:
    """MODELDEF type 4 (NatNet >= 3.0), summarised."""

    device_id: int
    name: str
    serial: str
    channel_names: tuple[str, ...]


@dataclass(frozen=True)
class CameraDescription:
    """MODELDEF type 5: camera name, position (m) and orientation (x, y, z, w)."""

    name: str
    position: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]


@dataclass(frozen=True)
class AssetDescription:
    """MODELDEF type 6 (NatNet >= 4.1), summarised."""

    name: str
    asset_type: int
    asset_id: int
    rigid_bodies: tuple[RigidBodyDescription, ...]
    marker_names: tuple[str, ...]


@dataclass(frozen=True)
class UnknownDescription:
    """A 4.1+ description of an unknown type, skipped by its byte count."""

    desc_type: int
    n_bytes: int


Description = (MarkerSetDescription | RigidBodyDescription | SkeletonDescription
               | ForcePlateDescription | DeviceDescription | CameraDescription
               | AssetDescription | UnknownDescription)


@dataclass(frozen=True)
class ModelDefinitions:
    """NAT_MODELDEF: the data descriptions in the order sent."""

    descriptions: tuple[Description, ...]

    def rigid_body_names(self) -> dict[int, str]:
        """Map rigid-body id to name (top-level rigid bodies only)."""
        return {d.body_id: d.name for d in self.descriptions
                if isinstance(d, RigidBodyDescription)}


@dataclass(frozen=True)
class Packet:
    """
    One parsed NatNet UDP datagram.

    ``message`` is a :class:`ServerInfo`, :class:`ModelDefinitions`, :class:`FrameOfData`,
    :class:`ConnectRequest`, ``str`` (request, message string, string response), ``bytes``
    (4-byte or other raw response, unknown ids), ``int`` tuples for echo packets, or None for
    empty-payload commands.
    """

    message_id: int
    payload: bytes
    message: object


class _Reader:
    """Bounds-checked little-endian reader over a payload."""

    __slots__ = ('_data', '_end', 'pos')

    def __init__(self, data: bytes | memoryview, start: int = 0, end: int | None = None) -> None:
        self._data = data
        self.pos = start
        self._end = len(data) if end is None else end

    @property
    def remaining(self) -> int:
        return self._end - self.pos

    def need(self, n_bytes: int, what: str) -> None:
        if n_bytes < 0 or n_bytes > self._end - self.pos:
            raise NatNetProtocolError(
                f'truncated {what}: need {n_bytes} bytes, {self._end - self.pos} left', self.pos)

    def _unpack(self, fmt: struct.Struct, what: str) -> tuple:
        self.need(fmt.size, what)
        values = fmt.unpack_from(self._data, self.pos)
        self.pos += fmt.size
        return values

    def i16(self, what: str) -> int:
        return self._unpack(_I16, what)[0]

    def u16(self, what: str) -> int:
        return self._unpack(_U16, what)[0]

    def i32(self, what: str) -> int:
        return self._unpack(_I32, what)[0]

    def u32(self, what: str) -> int:
        return self._unpack(_U32, what)[0]

    def u64(self, what: str) -> int:
        return self._unpack(_U64, what)[0]

    def f32(self, what: str) -> float:
        return self._unpack(_F32, what)[0]

    def f64(self, what: str) -> float:
        return self._unpack(_F64, what)[0]

    def floats(self, n: int, what: str) -> tuple[float, ...]:
        fmt = struct.Struct(f'<{n}f')
        return self._unpack(fmt, what)

    def raw(self, n_bytes: int, what: str) -> bytes:
        self.need(n_bytes, what)
        out = bytes(self._data[self.pos:self.pos + n_bytes])
        self.pos += n_bytes
        return out

    def skip(self, n_bytes: int, what: str) -> None:
        self.need(n_bytes, what)
        self.pos += n_bytes

    def count(self, what: str, min_record_bytes: int) -> int:
        """Read an int32 count and check that count records of min_record_bytes fit."""
        at = self.pos
        n = self.i32(f'{what} count')
        if n < 0:
            raise NatNetProtocolError(f'negative {what} count {n}', at)
        if n * min_record_bytes > self.remaining:
            raise NatNetProtocolError(
                f'{what} count {n} needs at least {n * min_record_bytes} bytes, '
                f'{self.remaining} left', at)
        return n

    def cstr(self, what: str) -> str:
        data = self._data
        start = self.pos
        i = bytes(data).find(0, start, self._end) if isinstance(data, memoryview) else \
            data.find(0, start, self._end)
        if i < 0:
            raise NatNetProtocolError(f'unterminated string in {what}', start)
        self.pos = i + 1
        return bytes(data[start:i]).decode('utf-8', errors='replace')

    def fixed_name(self, what: str) -> str:
        raw = self.raw(NAME_FIELD_BYTES, what)
        return raw.split(b'\0', 1)[0].decode('utf-8', errors='replace')


def _version4(reader: _Reader, what: str) -> Version:
    raw = reader.raw(4, what)
    return Version(raw[0], raw[1], raw[2], raw[3])


def split_header(data: bytes) -> tuple[int, bytes]:
    """
    Split a datagram into (message_id, payload).

    Raises
    ------
    NatNetProtocolError
        When the datagram is shorter than its header or than the declared payload length.
        Bytes after the declared payload are ignored.

    """
    if len(data) < _HEADER.size:
        raise NatNetProtocolError(f'packet of {len(data)} bytes is shorter than the header', 0)
    message_id, n_bytes = _HEADER.unpack_from(data, 0)
    if n_bytes > len(data) - _HEADER.size:
        raise NatNetProtocolError(
            f'declared payload of {n_bytes} bytes but only {len(data) - _HEADER.size} present', 2)
    return message_id, bytes(data[_HEADER.size:_HEADER.size + n_bytes])


def parse_packet(data: bytes, version: Version | None = None, *,
                 skip_unneeded: bool = False) -> Packet:
    """
    Parse one NatNet datagram (header and payload).

    Parameters
    ----------
    data
        The whole UDP payload: uint16 message id, uint16 payload length, payload.
    version
        The stream's NatNet version (from SERVERINFO). Needed for FRAMEOFDATA and MODELDEF.
    skip_unneeded
        On 4.1+ streams, skip marker sets, skeletons, assets, labeled markers, force plates and
        devices by their section byte counts instead of decoding them.

    Returns
    -------
    Packet
        The message id, raw payload and decoded message.

    Raises
    ------
    NatNetProtocolError
        On any malformed or truncated packet, or a frame or model definition without a version.
        Offsets are relative to the payload start.

    """
    message_id, payload = split_header(data)
    message: object = None
    if message_id == NAT_SERVERINFO:
        message = parse_server_info(payload)
    elif message_id in (NAT_CONNECT, NAT_DISCOVERY):
        message = parse_connect(payload)
    elif message_id == NAT_FRAMEOFDATA:
        if version is None:
            raise NatNetProtocolError('frame of data before the NatNet version is known', 0)
        message = parse_frame(payload, version, skip_unneeded=skip_unneeded)
    elif message_id == NAT_MODELDEF:
        if version is None:
            raise NatNetProtocolError('model definitions before the NatNet version is known', 0)
        message = parse_model_def(payload, version)
    elif message_id in (NAT_REQUEST, NAT_MESSAGESTRING):
        message = _Reader(payload).cstr('string message') if payload else ''
    elif message_id == NAT_RESPONSE:
        message = _parse_response(payload)
    elif message_id == NAT_ECHOREQUEST:
        message = (_Reader(payload).u64('echo client time'),)
    elif message_id == NAT_ECHORESPONSE:
        reader = _Reader(payload)
        message = (reader.u64('echoed client time'), reader.u64('server time'))
    elif message_id in (NAT_REQUEST_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_DISCONNECT,
                        NAT_KEEPALIVE, NAT_DISCONNECTBYTIMEOUT):
        message = None
    else:
        message = payload
    return Packet(message_id=message_id, payload=payload, message=message)


def _parse_response(payload: bytes) -> str | bytes:
    if len(payload) != 4 and b'\0' in payload:
        return _Reader(payload).cstr('response string')
    return payload


def parse_server_info(payload: bytes) -> ServerInfo:
    """
    Parse a NAT_SERVERINFO payload.

    The name field is 256 bytes; only the text before its first NUL is kept (the rest is
    uninitialised on the wire). The 3.0+ connection fields are read when the payload carries them.

    Raises
    ------
    NatNetProtocolError
        When the payload is shorter than 264 bytes.

    """
    reader = _Reader(payload)
    name = reader.fixed_name('server name')
    app_version = _version4(reader, 'application version')
    natnet_version = _version4(reader, 'NatNet version')
    if reader.remaining < 15 or not natnet_version.at_least(3, 0):
        return ServerInfo(name, app_version, natnet_version)
    clock_hz = reader.u64('hi-res clock frequency')
    data_port = reader.u16('data port')
    is_multicast = reader.raw(1, 'multicast flag')[0] != 0
    group = reader.raw(4, 'multicast address')
    return ServerInfo(name, app_version, natnet_version, clock_hz, data_port, is_multicast,
                      '.'.join(str(b) for b in group))


def parse_connect(payload: bytes) -> ConnectRequest:
    """Parse a NAT_CONNECT or NAT_DISCOVERY payload (NatNetLib layout; shorter ones tolerated)."""
    if len(payload) < NAME_FIELD_BYTES:
        name = payload.split(b'\0', 1)[0].decode('utf-8', errors='replace')
        return ConnectRequest(name, None, None)
    reader = _Reader(payload)
    name = reader.fixed_name('client name')
    version_a = _version4(reader, 'version') if reader.remaining >= 4 else None
    version_b = _version4(reader, 'version') if reader.remaining >= 4 else None
    return ConnectRequest(name, version_a, version_b)


def _read_rigid_body(reader: _Reader, version: Version) -> RigidBody:
    body_id, x, y, z, qx, qy, qz, qw = reader._unpack(_POSE, 'rigid body')
    n_inline = 0
    if not version.at_least(3, 0):
        per_marker = 12 + (8 if version.at_least(2, 0) else 0)
        n_inline = reader.count('rigid body marker', per_marker)
        reader.skip(n_inline * per_marker, 'rigid body markers')
    mean_error = reader.f32('rigid body mean error') if version.at_least(2, 0) else math.nan
    params: int | None = None
    if version.at_least(2, 6):
        params = reader.i16('rigid body params') & 0xFFFF
    tracking = True if params is None else bool(params & RB_TRACKING_VALID)
    return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), mean_error, params, tracking,
                     n_inline)


def _rigid_body_min_bytes(version: Version) -> int:
    if version.at_least(3, 0):
        return 38
    return 32 + 4 + (4 if version.at_least(2, 0) else 0) + (2 if version.at_least(2, 6) else 0)


def _section_size(reader: _Reader, version: Version, what: str) -> tuple[int, int] | None:
    """Read the 4.1+ section byte count; return (start, n_bytes) or None before 4.1."""
    if not version.at_least(4, 1):
        return None
    at = reader.pos
    n_bytes = reader.i32(f'{what} byte count')
    if n_bytes < 0 or n_bytes > reader.remaining:
        raise NatNetProtocolError(
            f'{what} byte count {n_bytes} does not fit in the {reader.remaining} bytes left', at)
    return reader.pos, n_bytes


def _end_section(reader: _Reader, size: tuple[int, int] | None, what: str) -> None:
    if size is None:
        return
    start, n_bytes = size
    if reader.pos - start != n_bytes:
        raise NatNetProtocolError(
            f'{what} section is {reader.pos - start} bytes but its byte count says {n_bytes}',
            start - 4)


def _skip_section(reader: _Reader, size: tuple[int, int] | None, n: int,
                  min_record_bytes: int, what: str) -> bool:
    """Skip a 4.1+ section by its byte count; return whether it was skipped."""
    if size is None:
        return False
    start, n_bytes = size
    if n * min_record_bytes > n_bytes:
        raise NatNetProtocolError(
            f'{what} count {n} does not fit in its byte count {n_bytes}', start - 8)
    reader.pos = start + n_bytes
    return True


def _read_channels(reader: _Reader, what: str) -> None:
    n_channels = reader.count(f'{what} channel', 4)
    for _ in range(n_channels):
        n_frames = reader.count(f'{what} channel frame', 4)
        reader.skip(4 * n_frames, f'{what} channel data')


def parse_frame(payload: bytes, version: Version, *, skip_unneeded: bool = False) -> FrameOfData:
    """
    Parse a NAT_FRAMEOFDATA payload for the given stream version.

    Parameters
    ----------
    payload
        The payload after the 4-byte header.
    version
        The stream's NatNet version (2.5 to 4.2; 0.0 means latest).
    skip_unneeded
        On 4.1+ streams, skip every section but the rigid bodies by its byte count (checked to
        fit in the packet). Without it, each section is decoded and its length must equal its
        byte count.

    Returns
    -------
    FrameOfData
        The decoded frame.

    Raises
    ------
    NatNetProtocolError
        On a truncated or malformed payload, or when more than 4 bytes follow the frame params.

    """
    reader = _Reader(payload)
    frame_number = reader.i32('frame number')
    skipped = False

    # Marker sets.
    n_markersets = reader.count('marker set', 5)
    size = _section_size(reader, version, 'marker set')
    markersets: list[MarkerSet] = []
    if skip_unneeded and _skip_section(reader, size, n_markersets, 5, 'marker set'):
        skipped = True
    else:
        for _ in range(n_markersets):
            name = reader.cstr('marker set name')
            n_markers = reader.count('marker set marker', 12)
            flat = reader.floats(3 * n_markers, 'marker set markers')
            markersets.append(MarkerSet(name, tuple(
                (flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]) for i in range(n_markers))))
        _end_section(reader, size, 'marker set')

    # Legacy other (unlabeled) markers.
    n_other = reader.count('other marker', 12)
    size = _section_size(reader, version, 'other marker')
    if not (skip_unneeded and _skip_section(reader, size, n_other, 12, 'other marker')):
        reader.skip(12 * n_other, 'other markers')
        _end_section(reader, size, 'other marker')

    # Rigid bodies: always decoded.
    rb_bytes = _rigid_body_min_bytes(version)
    n_bodies = reader.count('rigid body', rb_bytes)
    size = _section_size(reader, version, 'rigid body')
    bodies = tuple(_read_rigid_body(reader, version) for _ in range(n_bodies))
    _end_section(reader, size, 'rigid body')

    # Skeletons (>= 2.1).
    skeletons: list[Skeleton] = []
    n_skeletons = 0
    if version.at_least(2, 1):
        n_skeletons = reader.count('skeleton', 8)
        size = _section_size(reader, version, 'skeleton')
        if skip_unneeded and _skip_section(reader, size, n_skeletons, 8, 'skeleton'):
            skipped = True
        else:
            for _ in range(n_skeletons):
                skeleton_id = reader.i32('skeleton id')
                n_bones = reader.count('skeleton bone', rb_bytes)
                bones = tuple(_read_rigid_body(reader, version) for _ in range(n_bones))
                skeletons.append(Skeleton(skeleton_id, bones))
            _end_section(reader, size, 'skeleton')

    # Assets (>= 4.1).
    n_assets: int | None = None
    if version.at_least(4, 1):
        n_assets = reader.count('asset', 12)
        size = _section_size(reader, version, 'asset')
        if skip_unneeded and _skip_section(reader, size, n_assets, 12, 'asset'):
            skipped = True
        else:
            for _ in range(n_assets):
                reader.i32('asset id')
                n_rb = reader.count('asset rigid body', 38)
                reader.skip(38 * n_rb, 'asset rigid bodies')
                n_mk = reader.count('asset marker', 26)
                reader.skip(26 * n_mk, 'asset markers')
            _end_section(reader, size, 'asset')

    # Labeled markers (>= 2.3).
    labeled: list[LabeledMarker] = []
    n_labeled = 0
    if version.at_least(2, 3):
        has_params = version.at_least(2, 6)
        has_residual = version.at_least(3, 0)
        lm_bytes = 20 + (2 if has_params else 0) + (4 if has_residual else 0)
        n_labeled = reader.count('labeled marker', lm_bytes)
        size = _section_size(reader, version, 'labeled marker')
        if skip_unneeded and _skip_section(reader, size, n_labeled, lm_bytes, 'labeled marker'):
            skipped = True
        else:
            for _ in range(n_labeled):
                marker_id = reader.i32('labeled marker id')
                x, y, z, marker_size = reader.floats(4, 'labeled marker')
                params = reader.i16('labeled marker params') & 0xFFFF if has_params else None
                residual = reader.f32('labeled marker residual') if has_residual else None
                labeled.append(LabeledMarker(marker_id, (x, y, z), marker_size, params,
                                             residual))
            _end_section(reader, size, 'labeled marker')

    # Force plates (>= 2.9) and devices (>= 2.11).
    n_plates: int | None = None
    if version.at_least(2, 9):
        n_plates = reader.count('force plate', 8)
        size = _section_size(reader, version, 'force plate')
        if skip_unneeded and _skip_section(reader, size, n_plates, 8, 'force plate'):
            skipped = True
        else:
            for _ in range(n_plates):
                reader.i32('force plate id')
                _read_channels(reader, 'force plate')
            _end_section(reader, size, 'force plate')
    n_devices: int | None = None
    if version.at_least(2, 11):
        n_devices = reader.count('device', 8)
        size = _section_size(reader, version, 'device')
        if skip_unneeded and _skip_section(reader, size, n_devices, 8, 'device'):
            skipped = True
        else:
            for _ in range(n_devices):
                reader.i32('device id')
                _read_channels(reader, 'device')
            _end_section(reader, size, 'device')

    # Suffix.
    latency = None if version.at_least(3, 0) else reader.f32('latency')
    timecode = reader.u32('timecode')
    timecode_sub = reader.u32('timecode subframe')
    timestamp: float | None = None
    if version.at_least(2, 7):
        timestamp = reader.f64('timestamp')
    elif version.at_least(2, 6):
        timestamp = reader.f32('timestamp')
    stamps: tuple[int | None, int | None, int | None] = (None, None, None)
    if version.at_least(3, 0):
        stamps = (reader.u64('mid-exposure stamp'), reader.u64('data-received stamp'),
                  reader.u64('transmit stamp'))
    precision: tuple[int | None, int | None] = (None, None)
    if version.at_least(4, 1):
        precision = (reader.u32('precision timestamp'), reader.u32('precision timestamp frac'))
    frame_params = reader.i16('frame params') & 0xFFFF if version.at_least(2, 6) else None
    if reader.remaining not in (0, 4):
        raise NatNetProtocolError(
            f'{reader.remaining} unexpected bytes after the frame suffix', reader.pos)
    trailing = reader.raw(reader.remaining, 'end-of-data tag')
    return FrameOfData(
        frame_number=frame_number, rigid_bodies=bodies, markersets=tuple(markersets),
        n_markersets=n_markersets, n_other_markers=n_other, skeletons=tuple(skeletons),
        n_skeletons=n_skeletons, n_assets=n_assets, labeled_markers=tuple(labeled),
        n_labeled_markers=n_labeled, n_force_plates=n_plates, n_devices=n_devices,
        latency=latency, timecode=timecode, timecode_sub=timecode_sub, timestamp_s=timestamp,
        stamp_camera_mid_exposure=stamps[0], stamp_data_received=stamps[1],
        stamp_transmit=stamps[2], precision_timestamp_secs=precision[0],
        precision_timestamp_frac_secs=precision[1], params=frame_params, trailing=trailing,
        sections_skipped=skipped)


def _read_rigid_body_description(reader: _Reader, version: Version) -> RigidBodyDescription:
    name = reader.cstr('rigid body name') if version.at_least(2, 0) else ''
    body_id = reader.i32('rigid body id')
    parent_id = reader.i32('rigid body parent id')
    offset = reader.floats(3, 'rigid body offset')
    quaternion = reader.floats(4, 'rigid body orientation') if version.at_least(4, 2) else None
    offsets: tuple[tuple[float, float, float], ...] = ()
    labels: tuple[int, ...] = ()
    names: tuple[str, ...] = ()
    if version.at_least(3, 0):
        per_marker = 16 + (1 if version.at_least(4, 0) else 0)
        n_markers = reader.count('rigid body description marker', per_marker)
        flat = reader.floats(3 * n_markers, 'rigid body marker offsets')
        offsets = tuple((flat[3 * i], flat[3 * i + 1], flat[3 * i + 2])
                        for i in range(n_markers))
        labels = struct.unpack(f'<{n_markers}i', reader.raw(4 * n_markers, 'marker labels'))
        if version.at_least(4, 0):
            names = tuple(reader.cstr('rigid body marker name') for _ in range(n_markers))
    return RigidBodyDescription(name, body_id, parent_id, (offset[0], offset[1], offset[2]),
                                quaternion, offsets, labels, names)


def _read_description(reader: _Reader, desc_type: int, version: Version,
                      type_at: int) -> Description:
    if desc_type == DESC_MARKERSET:
        name = reader.cstr('marker set name')
        n_markers = reader.count('marker set description marker', 1)
        return MarkerSetDescription(name, tuple(reader.cstr('marker name')
                                                for _ in range(n_markers)))
    if desc_type == DESC_RIGIDBODY:
        return _read_rigid_body_description(reader, version)
    if desc_type == DESC_SKELETON:
        name = reader.cstr('skeleton name')
        skeleton_id = reader.i32('skeleton id')
        n_bones = reader.count('skeleton bone description', 20)
        bones = tuple(_read_rigid_body_description(reader, version) for _ in range(n_bones))
        return SkeletonDescription(name, skeleton_id, bones)
    if desc_type in (DESC_FORCEPLATE, DESC_DEVICE) and not version.at_least(3, 0):
        raise NatNetProtocolError(
            f'description type {desc_type} is not supported before NatNet 3.0', type_at)
    if desc_type == DESC_FORCEPLATE:
        plate_id = reader.i32('force plate id')
        serial = reader.cstr('force plate serial')
        reader.skip(4 * (2 + 3 + 144 + 12) + 8, 'force plate geometry')
        n_channels = reader.count('force plate channel', 1)
        channels = tuple(reader.cstr('force plate channel name') for _ in range(n_channels))
        return ForcePlateDescription(plate_id, serial, channels)
    if desc_type == DESC_DEVICE:
        device_id = reader.i32('device id')
        name = reader.cstr('device name')
        serial = reader.cstr('device serial')
        reader.skip(8, 'device type')
        n_channels = reader.count('device channel', 1)
        channels = tuple(reader.cstr('device channel name') for _ in range(n_channels))
        return DeviceDescription(device_id, name, serial, channels)
    if desc_type == DESC_CAMERA:
        name = reader.cstr('camera name')
        values = reader.floats(7, 'camera pose')
        return CameraDescription(name, values[0:3], values[3:7])
    if desc_type == DESC_ASSET and version.at_least(4, 1):
        name = reader.cstr('asset name')
        asset_type = reader.i32('asset type')
        asset_id = reader.i32('asset id')
        n_rb = reader.count('asset rigid body description', 20)
        bodies = tuple(_read_rigid_body_description(reader, version) for _ in range(n_rb))
        n_markers = reader.count('asset marker description', 23)
        names = []
        for _ in range(n_markers):
            names.append(reader.cstr('asset marker name'))
            reader.skip(22, 'asset marker')
        return AssetDescription(name, asset_type, asset_id, bodies, tuple(names))
    raise NatNetProtocolError(f'unknown description type {desc_type}', type_at)


def parse_model_def(payload: bytes, version: Version) -> ModelDefinitions:
    """
    Parse a NAT_MODELDEF payload (data descriptions) for the given stream version.

    On 4.1+ streams each description's byte count must match its decoded length; descriptions of
    unknown type are skipped by it. Before 4.1 an unknown type raises.

    Raises
    ------
    NatNetProtocolError
        On a truncated or malformed payload, or bytes left after the last description.

    """
    reader = _Reader(payload)
    n_descriptions = reader.count('description', 4)
    sized = version.at_least(4, 1)
    descriptions: list[Description] = []
    for _ in range(n_descriptions):
        type_at = reader.pos
        desc_type = reader.i32('description type')
        if not sized:
            descriptions.append(_read_description(reader, desc_type, version, type_at))
            continue
        size_at = reader.pos
        n_bytes = reader.i32('description byte count')
        if n_bytes < 0 or n_bytes > reader.remaining:
            raise NatNetProtocolError(
                f'description byte count {n_bytes} does not fit in the {reader.remaining} '
                'bytes left', size_at)
        start = reader.pos
        if desc_type not in (DESC_MARKERSET, DESC_RIGIDBODY, DESC_SKELETON, DESC_FORCEPLATE,
                             DESC_DEVICE, DESC_CAMERA, DESC_ASSET):
            reader.skip(n_bytes, 'unknown description')
            descriptions.append(UnknownDescription(desc_type, n_bytes))
            continue
        sub = _Reader(payload, start, start + n_bytes)
        descriptions.append(_read_description(sub, desc_type, version, type_at))
        if sub.pos != start + n_bytes:
            raise NatNetProtocolError(
                f'description is {sub.pos - start} bytes but its byte count says {n_bytes}',
                size_at)
        reader.pos = start + n_bytes
    if reader.remaining:
        raise NatNetProtocolError(
            f'{reader.remaining} unexpected bytes after the last description', reader.pos)
    return ModelDefinitions(tuple(descriptions))
