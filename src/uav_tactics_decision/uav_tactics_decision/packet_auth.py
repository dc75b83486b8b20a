"""
Sign and verify :class:`~uav_tactics_decision.packets.Packet` copies with a lab's key ring.

The glue between the HMAC module :mod:`uav_tactics_decision.auth` and the packet rules of
:mod:`uav_tactics_decision.packets` (pure: no rclpy, no message types):

* :meth:`PacketAuthenticator.sign` gives this UAV's own packet (hops 0) its ``key_id``, its
  sender ``tag`` over the sensed fields and its ``relay_tag`` over the relay fields;
* :meth:`PacketAuthenticator.relay_tag` is the ``relay_signer`` of
  :class:`~uav_tactics_decision.packets.PacketFilter`: the tag of a copy this UAV relays;
* :meth:`PacketAuthenticator.verify` is its ``verifier``: None for a valid copy, else the
  rejection cause (``unsigned``, ``unknown_key``, ``bad_tag``, ``bad_relay_tag``).

``require`` false (the sim's default) accepts an unsigned copy (no key id, no tags at all), but
a copy that carries any tag is still checked: a wrong tag is a forgery, never a legacy sender.
"""

import dataclasses
import struct

from uav_tactics_decision.auth import (
    KeyRing, relay_tag, RelayFields, sender_tag, SensedFields, verify_relay, verify_sender)
from uav_tactics_decision.packets import Packet

__all__ = ['PacketAuthenticator', 'relay_fields', 'sensed_fields']

_NS = 1_000_000_000


def sensed_fields(packet: Packet) -> SensedFields:
    """Return the fields of ``packet`` that its sender's tag covers."""
    sec, nanosec = divmod(int(packet.stamp_ns), _NS)
    return SensedFields(
        sender_id=packet.sender_id, boot_id=packet.boot_id, seq=packet.seq,
        target_id=packet.target_id, stamp_sec=sec, stamp_nanosec=nanosec,
        frame_id=packet.frame_id, position_m=packet.position_m,
        velocity_mps=packet.velocity_mps, threat=packet.threat, importance=packet.importance)


def relay_fields(packet: Packet) -> RelayFields:
    """Return the fields of ``packet`` that its relay's tag covers (with the sender's tag)."""
    return RelayFields(relay_id=packet.relay_id, hops=packet.hops,
                       relay_position_m=packet.relay_position_m)


class PacketAuthenticator:
    """
    Sign this UAV's packets and relays, verify received copies.

    Parameters
    ----------
    ring
        The lab's keys (:func:`uav_tactics_decision.auth.load_keys`).
    self_id
        This UAV; the ring must hold its key.
    require
        Reject unsigned copies (cause ``unsigned``); false accepts them (see the module text).

    Raises
    ------
    ValueError
        When the ring has no key for ``self_id``.

    """

    def __init__(self, ring: KeyRing, self_id: int, require: bool = True) -> None:
        if ring.key(self_id) is None:
            raise ValueError(f'{ring.source}: no key {KeyRing.key_id(self_id)} for this UAV '
                             '(make the key file for every UAV of the lab: scripts/make_keys.py)')
        self._ring = ring
        self._self_id = int(self_id)
        self._key_id = KeyRing.key_id(self_id)
        self.require = bool(require)
        self.unsigned_accepted = 0

    @property
    def ring(self) -> KeyRing:
        """Return the key ring."""
        return self._ring

    def sign(self, packet: Packet) -> Packet:
        """
        Return this UAV's own ``packet`` with its key id, sender tag and relay tag.

        Raises
        ------
        ValueError
            When the packet is not this UAV's own first copy or a field is not finite.

        """
        if packet.sender_id != self._self_id or packet.relay_id != self._self_id \
                or packet.hops != 0:
            raise ValueError("only this UAV's own copy (hops 0) is signed as sender")
        tag = sender_tag(self._ring, sensed_fields(packet))
        rtag = relay_tag(self._ring, relay_fields(packet), tag)
        return dataclasses.replace(packet, key_id=self._key_id, tag=tag, relay_tag=rtag)

    def relay_tag(self, packet: Packet) -> bytes:
        """Return the relay tag of a copy this UAV relays (``relay_id`` is this UAV)."""
        if packet.relay_id != self._self_id:
            raise ValueError(f'relay_id {packet.relay_id} is not this UAV ({self._self_id})')
        if not packet.tag:
            return b''  # relaying an unsigned copy (require false): it stays unsigned
        return relay_tag(self._ring, relay_fields(packet), packet.tag)

    def verify(self, packet: Packet) -> str | None:
        """Return None when ``packet`` is authentic (or unsigned and allowed), else the cause."""
        if not packet.key_id and not packet.tag and not packet.relay_tag:
            if self.require:
                return 'unsigned'
            self.unsigned_accepted += 1
            return None
        try:
            cause = verify_sender(self._ring, sensed_fields(packet), packet.key_id, packet.tag)
            if cause is None:
                cause = verify_relay(self._ring, relay_fields(packet), packet.tag,
                                     packet.relay_tag)
        except (struct.error, OverflowError, TypeError):
            # A field outside its wire type (only a hand-made Packet can hold one).
            return 'bad_tag'
        return cause
