"""
Encode NatNet packets: the client's commands and what the ``fake_motive`` emulator sends.

Supported: the command packets (CONNECT, KEEPALIVE, REQUEST_MODELDEF, REQUEST, ...),
SERVERINFO (3.0+ layout), MODELDEF with marker sets and rigid bodies (3.0 to 4.2: 4.1+ byte
counts, 4.2 orientation), and FRAMEOFDATA for NatNet 3.0 to 4.2 (4.1+ section byte counts and
precision timestamps) with marker sets, rigid bodies, skeletons and labeled markers. The layouts
follow ``shared/NATNET.md``; :mod:`qball_driver.natnet` parses everything written here.
"""

from dataclasses import dataclass
import socket
import struct
from typing import Sequence

from qball_driver.natnet import (
    LabeledMarker, MarkerSet, MarkerSetDescription, NAME_FIELD_BYTES, NAT_CONNECT,
    NAT_ECHORESPONSE, NAT_FRAMEOFDATA, NAT_KEEPALIVE, NAT_MESSAGESTRING, NAT_MODELDEF,
    NAT_REQUEST, NAT_REQUEST_MODELDEF, NAT_RESPONSE, NAT_SERVERINFO, RigidBody,
    RigidBodyDescription, Skeleton, Version)

MAX_PAYLOAD_BYTES = 0xFFFF


def encode_packet(message_id: int, payload: bytes = b'') -> bytes:
    """Prefix the 4-byte header (uint16 id, uint16 payload length)."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f'payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}')
    return struct.pack('<HH', message_id, len(payload)) + payload


def _cstr(text: str) -> bytes:
    data = text.encode('utf-8')
    if b'\0' in data:
        raise ValueError(f'string must not contain NUL; got {text!r}')
    return data + b'\0'


def _name_field(text: str) -> bytes:
    data = text.encode('utf-8')[:NAME_FIELD_BYTES - 1]
    return data.ljust(NAME_FIELD_BYTES, b'\0')


def _version_bytes(version: Version) -> bytes:
    return struct.pack('<4B', version.major, version.minor, version.build, version.revision)


def encode_connect(client_name: str = 'NatNetLib', version: Version = Version(4, 1)) -> bytes:
    """Build NAT_CONNECT in the NatNetLib layout (256-byte name, two version fields)."""
    payload = _name_field(client_name) + _version_bytes(version) + _version_bytes(version)
    return encode_packet(NAT_CONNECT, payload)


def encode_keepalive() -> bytes:
    """Build NAT_KEEPALIVE (empty payload)."""
    return encode_packet(NAT_KEEPALIVE)


def encode_request_modeldef() -> bytes:
    """Build NAT_REQUEST_MODELDEF (empty payload)."""
    return encode_packet(NAT_REQUEST_MODELDEF)


def encode_request(command: str) -> bytes:
    """Build NAT_REQUEST with a command string such as ``'FrameRate'``."""
    return encode_packet(NAT_REQUEST, _cstr(command))


def encode_response(value: str | bytes) -> bytes:
    """Build NAT_RESPONSE: a NUL-terminated string, or raw bytes (e.g. a 4-byte float)."""
    return encode_packet(NAT_RESPONSE, _cstr(value) if isinstance(value, str) else value)


def encode_message_string(text: str) -> bytes:
    """Build NAT_MESSAGESTRING."""
    return encode_packet(NAT_MESSAGESTRING, _cstr(text))


def encode_echo_response(client_time: int, server_time: int) -> bytes:
    """Build NAT_ECHORESPONSE (u64 echoed client time, u64 server time)."""
    return encode_packet(NAT_ECHORESPONSE, struct.pack('<QQ', client_time, server_time))


def encode_server_info(natnet_version: Version, *, app_name: str = 'Motive',
                       app_version: Version = Version(3, 0, 1, 0),
                       hires_clock_hz: int = 10_000_000, data_port: int = 1511,
                       is_multicast: bool = False,
                       multicast_address: str = '239.255.42.99') -> bytes:
    """Build NAT_SERVERINFO with the 3.0+ connection fields (279-byte payload)."""
    payload = (_name_field(app_name) + _version_bytes(app_version)
               + _version_bytes(natnet_version)
               + struct.pack('<QHB', hires_clock_hz, data_port, 1 if is_multicast else 0)
               + socket.inet_aton(multicast_address))
    return encode_packet(NAT_SERVERINFO, payload)


def _check_version(version: Version) -> None:
    if not version.at_least(3, 0):
        raise ValueError(f'the encoder writes NatNet 3.0 and later; got {version}')


def _rigid_body_description(desc: RigidBodyDescription, version: Version) -> bytes:
    out = _cstr(desc.name) + struct.pack('<ii3f', desc.body_id, desc.parent_id, *desc.offset)
    if version.at_least(4, 2):
        out += struct.pack('<4f', *(desc.quaternion_xyzw or (0.0, 0.0, 0.0, 1.0)))
    n = len(desc.marker_offsets)
    labels = desc.marker_active_labels or tuple(range(1, n + 1))
    if len(labels) != n:
        raise ValueError(f'rigid body {desc.body_id}: {n} marker offsets but {len(labels)} labels')
    out += struct.pack('<i', n)
    out += b''.join(struct.pack('<3f', *m) for m in desc.marker_offsets)
    out += struct.pack(f'<{n}i', *labels)
    if version.at_least(4, 0):
        names = desc.marker_names or tuple(f'Marker{i + 1}' for i in range(n))
        if len(names) != n:
            raise ValueError(f'rigid body {desc.body_id}: {n} markers but {len(names)} names')
        out += b''.join(_cstr(name) for name in names)
    return out


def encode_model_def(descriptions: Sequence[MarkerSetDescription | RigidBodyDescription],
                     version: Version) -> bytes:
    """
    Build NAT_MODELDEF from marker-set and rigid-body descriptions.

    Parameters
    ----------
    descriptions
        The descriptions in the order to send.
    version
        The stream version (3.0 to 4.2): adds per-description byte counts from 4.1 and the
        rigid-body orientation from 4.2.

    Returns
    -------
    bytes
        The whole datagram, header included.

    """
    _check_version(version)
    out = struct.pack('<i', len(descriptions))
    for desc in descriptions:
        if isinstance(desc, MarkerSetDescription):
            desc_type = 0
            body = (_cstr(desc.name) + struct.pack('<i', len(desc.marker_names))
                    + b''.join(_cstr(n) for n in desc.marker_names))
        elif isinstance(desc, RigidBodyDescription):
            desc_type = 1
            body = _rigid_body_description(desc, version)
        else:
            raise ValueError(f'cannot encode a {type(desc).__name__}')
        out += struct.pack('<i', desc_type)
        if version.at_least(4, 1):
            out += struct.pack('<i', len(body))
        out += body
    return encode_packet(NAT_MODELDEF, out)


@dataclass(frozen=True)
class FrameSuffix:
    """The timing fields of a frame (hi-res stamps in ticks of the SERVERINFO clock)."""

    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float = 0.0
    stamp_camera_mid_exposure: int = 0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp_secs: int = 0
    precision_timestamp_frac_secs: int = 0
    params: int = 0


def _rigid_body_record(body: RigidBody) -> bytes:
    params = body.params if body.params is not None else (1 if body.tracking_valid else 0)
    return struct.pack('<i3f4ffh', body.body_id, *body.position, *body.quaternion_xyzw,
                       body.mean_error, params if params < 0x8000 else params - 0x10000)


def _section(count: int, body: bytes, version: Version) -> bytes:
    head = struct.pack('<i', count)
    if version.at_least(4, 1):
        head += struct.pack('<i', len(body))
    return head + body


def encode_frame(frame_number: int, rigid_bodies: Sequence[RigidBody], version: Version,
                 suffix: FrameSuffix = FrameSuffix(), *,
                 markersets: Sequence[MarkerSet] = (), n_other_markers: int = 0,
                 skeletons: Sequence[Skeleton] = (),
                 labeled_markers: Sequence[LabeledMarker] = (),
                 end_tag: bool = True) -> bytes:
    """
    Build NAT_FRAMEOFDATA for NatNet 3.0 to 4.2.

    Parameters
    ----------
    frame_number
        The frame counter.
    rigid_bodies
        Rigid bodies; ``params`` None is written as the tracking flag alone.
    version
        Stream version: 4.1+ adds section byte counts, the asset section and precision stamps.
    suffix
        Timing fields and frame params.
    markersets, n_other_markers, skeletons, labeled_markers
        Optional content (other markers are written at the origin). Force plates, devices and
        assets are always empty.
    end_tag
        Append the 4-byte end-of-data tag (0), as Motive does.

    Returns
    -------
    bytes
        The whole datagram, header included.

    """
    _check_version(version)
    out = struct.pack('<i', frame_number)
    body = b''.join(_cstr(m.name) + struct.pack('<i', len(m.markers))
                    + b''.join(struct.pack('<3f', *p) for p in m.markers) for m in markersets)
    out += _section(len(markersets), body, version)
    out += _section(n_other_markers, b'\0' * (12 * n_other_markers), version)
    out += _section(len(rigid_bodies), b''.join(_rigid_body_record(b) for b in rigid_bodies),
                    version)
    body = b''.join(struct.pack('<ii', s.skeleton_id, len(s.bones))
                    + b''.join(_rigid_body_record(b) for b in s.bones) for s in skeletons)
    out += _section(len(skeletons), body, version)
    if version.at_least(4, 1):
        out += _section(0, b'', version)  # assets
    body = b''.join(struct.pack('<i3ffhf', m.label_id, *m.position, m.size, m.params or 0,
                                m.residual or 0.0) for m in labeled_markers)
    out += _section(len(labeled_markers), body, version)
    out += _section(0, b'', version)  # force plates
    out += _section(0, b'', version)  # devices
    out += struct.pack('<IIdQQQ', suffix.timecode, suffix.timecode_sub, suffix.timestamp_s,
                       suffix.stamp_camera_mid_exposure, suffix.stamp_data_received,
                       suffix.stamp_transmit)
    if version.at_least(4, 1):
        out += struct.pack('<II', suffix.precision_timestamp_secs,
                           suffix.precision_timestamp_frac_secs)
    out += struct.pack('<H', suffix.params & 0xFFFF)
    if end_tag:
        out += struct.pack('<i', 0)
    return encode_packet(NAT_FRAMEOFDATA, out)
