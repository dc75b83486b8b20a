"""
Authenticate target packets with HMAC-SHA256 (the DDS of these builds has no DDS-Security).

Threat model: anyone who can publish on the lab's DDS domain (a laptop on the lab WiFi, a
misconfigured
node) could forge a TargetPacket and pull UAVs out of formation. Every UAV holds a secret key; the
key file
(owner-only permissions) lists the keys of every UAV of the lab, so each node can check the others.

* The sender tags the sensed fields (sender, boot id, seq, target id, stamp, frame, position,
velocity,
  threat, importance) with its own key: the ``tag``.
* Every copy, the sender's own (hops 0) and each relay's, carries a ``relay_tag`` by the key of
  ``relay_id`` over the relay fields (relay id, hops, relay position) and the sender's tag. A
  forged relay
  copy therefore cannot move ``relay_position`` (to stretch the communication radius) or lower
  ``hops``
  (to stretch the hop limit) without the relay's key.
* Replay protection is outside this module: the receiver keys its state on (sender_id, boot_id,
seq) and
  rejects stamps outside a window (packets.py).

What this does not give, and SROS2 on a full ROS install would: encryption, access control per
topic, and
protection against a holder of the key file (an insider). Pure module: no rclpy, no message types.
"""

from collections.abc import Mapping
import dataclasses
import hashlib
import hmac
import math
import os
from pathlib import Path
import secrets
import stat
import struct

import yaml

__all__ = [
    'AuthError',
    'KeyRing',
    'RelayFields',
    'SensedFields',
    'TAG_BYTES',
    'load_keys',
    'make_key_file',
    'relay_tag',
    'sender_tag',
    'verify_relay',
    'verify_sender',
]

TAG_BYTES = 32
KEY_FORMAT_VERSION = 1
_SENSED = struct.Struct('<HQIHiI6d2d')
_RELAY = struct.Struct('<HB3d')


class AuthError(ValueError):
    """A key file is missing, malformed or readable by others (the message names file and key)."""


@dataclasses.dataclass(frozen=True)
class SensedFields:
    """The fields of a TargetPacket that its sender vouches for."""

    sender_id: int
    boot_id: int
    seq: int
    target_id: int
    stamp_sec: int
    stamp_nanosec: int
    frame_id: str
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    threat: float
    importance: float

    def encode(self) -> bytes:
        """Return the canonical bytes that the sender's tag covers."""
        values = (*self.position_m, *self.velocity_mps, self.threat, self.importance)
        if not all(math.isfinite(v) for v in values):
            # NaN has many bit patterns: refuse to sign or check what cannot be compared.
            raise ValueError('sensed fields must be finite to be signed')
        return _SENSED.pack(self.sender_id, self.boot_id, self.seq, self.target_id, self.stamp_sec,
                            self.stamp_nanosec, *values) + self.frame_id.encode('utf-8')


@dataclasses.dataclass(frozen=True)
class RelayFields:
    """The fields of one copy of a TargetPacket that its relay vouches for."""

    relay_id: int
    hops: int
    relay_position_m: tuple[float, float, float]

    def encode(self, tag: bytes) -> bytes:
        """Return the canonical bytes that the relay's tag covers (with the sender's tag)."""
        if not all(math.isfinite(v) for v in self.relay_position_m):
            raise ValueError('relay fields must be finite to be signed')
        return _RELAY.pack(self.relay_id, self.hops, *self.relay_position_m) + bytes(tag)


@dataclasses.dataclass(frozen=True)
class KeyRing:
    """The keys of a lab: key id (``uav<i>``) -> secret bytes."""

    keys: Mapping[str, bytes]
    source: str = '<keys>'

    @staticmethod
    def key_id(uav_id: int) -> str:
        """Return the key id of UAV ``uav_id``."""
        return f'uav{int(uav_id)}'

    def key(self, uav_id: int) -> bytes | None:
        """Return the key of UAV ``uav_id`` (None when the ring has none)."""
        return self.keys.get(self.key_id(uav_id))


def _mac(key: bytes, data: bytes) -> bytes:
    return hmac.new(key, data, hashlib.sha256).digest()


def sender_tag(ring: KeyRing, fields: SensedFields) -> bytes:
    """Tag the sensed fields with the sender's key; raise KeyError when the ring lacks it."""
    key = ring.key(fields.sender_id)
    if key is None:
        raise KeyError(f'no key for UAV {fields.sender_id} in {ring.source}')
    return _mac(key, fields.encode())


def relay_tag(ring: KeyRing, fields: RelayFields, tag: bytes) -> bytes:
    """Tag one copy's relay fields and the sender's ``tag`` with the relay's key."""
    key = ring.key(fields.relay_id)
    if key is None:
        raise KeyError(f'no key for UAV {fields.relay_id} in {ring.source}')
    return _mac(key, fields.encode(tag))


def verify_sender(ring: KeyRing, fields: SensedFields, key_id: str, tag: bytes) -> str | None:
    """
    Check the sender's tag.

    Returns
    -------
    str | None
        None when the tag is valid, else the rejection cause: ``unsigned``, ``unknown_key`` or
        ``bad_tag``.

    """
    if not key_id or len(tag) == 0:
        return 'unsigned'
    if key_id != ring.key_id(fields.sender_id) or ring.key(fields.sender_id) is None:
        return 'unknown_key'
    try:
        expected = _mac(ring.keys[key_id], fields.encode())
    except ValueError:
        return 'bad_tag'
    return None if hmac.compare_digest(expected, bytes(tag)) else 'bad_tag'


def verify_relay(ring: KeyRing, fields: RelayFields, tag: bytes, rtag: bytes) -> str | None:
    """Check a copy's relay tag: None if valid, else unsigned, unknown_key or bad_relay_tag."""
    if len(rtag) == 0:
        return 'unsigned'
    key = ring.key(fields.relay_id)
    if key is None:
        return 'unknown_key'
    try:
        expected = _mac(key, fields.encode(tag))
    except ValueError:
        return 'bad_relay_tag'
    return None if hmac.compare_digest(expected, bytes(rtag)) else 'bad_relay_tag'


def load_keys(path: str | Path) -> KeyRing:
    """
    Load a key file, refusing one that others can read.

    The file is YAML: ``format_version: 1`` and ``keys: {uav1: <64 hex digits>, ...}``. Its mode
    must
    be owner-only (e.g. 0600), as for an SSH key.
    """
    source = str(path)
    try:
        st = os.stat(path)
    except OSError as exc:
        raise AuthError(f'{source}: cannot read the key file: {exc.strerror}') from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AuthError(f'{source}: the key file must be readable by its owner only '
                        f'(mode {stat.S_IMODE(st.st_mode):04o}; run chmod 600 {source})')
    try:
        data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise AuthError(f'{source}: not a readable YAML key file: {exc}') from None
    if not isinstance(data, Mapping):
        raise AuthError(f'{source}: top level must be a mapping')
    unknown = sorted(set(map(str, data)) - {'format_version', 'keys'})
    if unknown:
        raise AuthError(f'{source}: unknown key {unknown[0]!r}')
    if data.get('format_version') != KEY_FORMAT_VERSION:
        raise AuthError(f'{source}: key format_version must be {KEY_FORMAT_VERSION}, '
                        f'got {data.get("format_version")!r}')
    keys = data.get('keys')
    if not isinstance(keys, Mapping) or not keys:
        raise AuthError(f'{source}: key keys must be a non-empty mapping of uav<i>: hex')
    ring: dict[str, bytes] = {}
    for key_id, value in keys.items():
        if not isinstance(key_id, str) or not key_id.startswith('uav') or not key_id[3:].isdigit():
            raise AuthError(f'{source}: key keys.{key_id}: ids are uav<i>')
        try:
            secret = bytes.fromhex(str(value))
        except ValueError:
            raise AuthError(f'{source}: key keys.{key_id}: not hexadecimal') from None
        if len(secret) < 16:
            raise AuthError(f'{source}: key keys.{key_id}: at least 16 bytes (32 hex digits)')
        ring[key_id] = secret
    return KeyRing(keys=ring, source=source)


def make_key_file(path: str | Path, uav_ids: list[int], key_bytes: int = 32) -> KeyRing:
    """Write a new key file with random keys for ``uav_ids``, mode 0600, and return its ring."""
    keys = {KeyRing.key_id(i): secrets.token_hex(key_bytes) for i in uav_ids}
    text = yaml.safe_dump({'format_version': KEY_FORMAT_VERSION, 'keys': keys}, sort_keys=True)
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, 'w', encoding='utf-8') as f:
        f.write(text)
    os.chmod(path, 0o600)
    return load_keys(path)
