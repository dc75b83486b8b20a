"""
Target packets of the shared channel ``/target_packets``: acceptance, relaying and estimates.

Pure module (no rclpy, no message types): the ``tactic_decision`` node converts TargetPacket
messages to :class:`Packet` (``conversions.py``) and asks a :class:`PacketFilter` what to do with
every copy it receives. The rules (issue 4 items 6-7, SPEC §9):

* a copy is *received* only when its ``relay_position`` lies within this UAV's communication
  radius (horizontal distance); other copies are counted as out of range, not rejected;
* malformed copies are rejected with a cause (:data:`REJECT_CAUSES`) and never raise;
* a copy is accepted at most once per ``(sender_id, boot_id, seq)``; further copies are relay
  duplicates (counted, not rejected). Replay state is keyed on ``(sender_id, boot_id)``: within
  one boot the seq must increase, and a restarted sender (a new ``boot_id``) starts afresh;
* an accepted copy is relayed once, when ``hops + 1 <= hop_limit``, with ``hops + 1``, this UAV as
  ``relay_id`` and its own position as ``relay_position``;
* a copy older than ``target_timeout_s`` is rejected as stale.

Also here: the sender's sequence numbers and packet schedule (:class:`PacketSender`), the store of
accepted target estimates (:class:`TargetEstimates`), the velocity estimator of a sensed target
(:class:`VelocityEstimator`) and the receive-path fault injector (:class:`ReceiveFaultInjector`,
loss and delay, seeded: issue 7's packet fault).

Authentication (issue 7 item 3; :mod:`uav_tactics_decision.packet_auth`): :class:`Packet`
carries ``key_id``, ``tag`` and ``relay_tag`` (empty: unsigned); :class:`PacketFilter` takes an
optional ``verifier`` that returns a rejection cause (or None) for a structurally valid copy in
range, before any replay state is touched (a forged copy cannot fill the replay windows), and an
optional ``relay_signer`` that tags the copies it relays. With a verifier, the exact same copy
(replay key and ``relay_id``) received again is rejected as ``replayed`` (honest relays send each
copy once; without one it is a duplicate, as before).
"""

from collections import deque
from collections.abc import Callable, Iterable
import dataclasses
import math
from typing import Generic, NamedTuple, TypeVar

import numpy as np

__all__ = [
    'ACCEPTED',
    'DUPLICATE',
    'OUT_OF_RANGE',
    'OWN_COPY',
    'Packet',
    'PacketConfig',
    'PacketFilter',
    'PacketResult',
    'PacketSender',
    'REJECTED',
    'REJECT_CAUSES',
    'ReceiveFaultConfig',
    'ReceiveFaultInjector',
    'TargetEstimate',
    'TargetEstimates',
    'VelocityEstimator',
    'horizontal_distance_m',
]

# Verdicts of PacketFilter.receive.
ACCEPTED = 'accepted'
REJECTED = 'rejected'
DUPLICATE = 'duplicate'
OUT_OF_RANGE = 'out_of_range'
OWN_COPY = 'own_copy'

REJECT_CAUSES = (
    'wrong_frame',             # header.frame_id is not the world frame
    'non_finite',              # a NaN or infinite position, velocity, threat or importance
    'threat_out_of_range',     # threat outside [0, 1]
    'importance_out_of_range',  # importance outside [0, 1]
    'unknown_sender',          # sender_id is not a UAV of the scenario
    'unknown_relay',           # relay_id is not a UAV of the scenario
    'unknown_target',          # target_id is not a target of the scenario
    'bad_hops',                # hops above the hop limit, or relay_id inconsistent with hops
    'stamp_in_future',         # stamp later than now + future_tolerance_s
    'seq_not_increasing',      # an unseen seq not above the newest accepted one of its boot
    'stale',                   # older than target_timeout_s
    'replayed',                # this exact copy (key and relay_id) came before (with a verifier)
    'unsigned',                # no key id or tag, where authentication is required
    'unknown_key',             # key id not the sender's, or no key for the sender or relay
    'bad_tag',                 # the sender's tag does not match the sensed fields
    'bad_relay_tag',           # the relay's tag does not match relay_id, hops, relay_position
)

UINT16_MAX = 65535
UINT32_MAX = 2**32 - 1
UINT64_MAX = 2**64 - 1


def horizontal_distance_m(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    """Return the horizontal (x-y) distance between two points [m]."""
    return math.hypot(a[0] - b[0], a[1] - b[1])


@dataclasses.dataclass(frozen=True)
class Packet:
    """
    One copy of a target packet (the fields of uav_tactics_msgs/TargetPacket).

    ``stamp_ns``: when the target was sensed [ns, ROS time], kept exact so that a relayed copy
    carries the sender's stamp bit for bit; positions in [m, world], velocity in [m/s, world].
    ``key`` is the replay key ``(sender_id, boot_id, seq)``. ``key_id``, ``tag`` and
    ``relay_tag``: the HMAC authentication (empty: unsigned; :mod:`packet_auth`).
    """

    sender_id: int
    boot_id: int
    seq: int
    relay_id: int
    hops: int
    target_id: int
    stamp_ns: int
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    relay_position_m: tuple[float, float, float]
    threat: float
    importance: float
    frame_id: str = 'world'
    key_id: str = ''
    tag: bytes = b''
    relay_tag: bytes = b''

    @property
    def stamp_s(self) -> float:
        """Return the sensing stamp [s]."""
        return self.stamp_ns * 1e-9

    @property
    def key(self) -> tuple[int, int, int]:
        """Return the replay key ``(sender_id, boot_id, seq)``."""
        return (self.sender_id, self.boot_id, self.seq)

    def relayed(self, relay_id: int, relay_position_m: tuple[float, float, float],
                relay_signer: Callable[['Packet'], bytes] | None = None) -> 'Packet':
        """
        Return the copy this UAV relays: ``hops + 1``, itself as relay, its own position.

        The sender's ``key_id`` and ``tag`` are kept; the ``relay_tag`` is ``relay_signer`` of the
        new copy (without a signer: empty, since the received copy's relay tag cannot be valid
        for the new relay fields).
        """
        copy = dataclasses.replace(self, relay_id=int(relay_id), hops=self.hops + 1,
                                   relay_position_m=tuple(float(v) for v in relay_position_m),
                                   relay_tag=b'')
        if relay_signer is not None:
            copy = dataclasses.replace(copy, relay_tag=bytes(relay_signer(copy)))
        return copy


@dataclasses.dataclass(frozen=True)
class PacketConfig:
    """
    Settings of the packet acceptance of one UAV.

    ``self_id``: this UAV; ``uav_ids`` and ``target_ids``: the scenario's UAVs and targets (others
    are unknown); ``communication_radius_m`` [m]; ``hop_limit``: copies travel at most this many
    relays; ``target_timeout_s`` [s]: older copies are stale; ``future_tolerance_s`` [s]: how far a
    stamp may lie ahead of this UAV's clock; ``replay_window``: seqs remembered per boot for
    duplicate detection; ``boots_per_sender``: boots remembered per sender (oldest evicted).
    """

    self_id: int
    uav_ids: tuple[int, ...]
    target_ids: tuple[int, ...]
    communication_radius_m: float = 50.0
    hop_limit: int = 3
    target_timeout_s: float = 5.0
    future_tolerance_s: float = 1.0
    frame_id: str = 'world'
    replay_window: int = 4096
    boots_per_sender: int = 4

    def __post_init__(self) -> None:
        if not isinstance(self.self_id, int) or not 1 <= self.self_id <= UINT16_MAX:
            raise ValueError(f'self_id must be an integer in [1, {UINT16_MAX}]; '
                             f'got {self.self_id!r}')
        if self.self_id not in self.uav_ids:
            raise ValueError(f'self_id {self.self_id} is not in uav_ids {list(self.uav_ids)}')
        for name in ('communication_radius_m', 'target_timeout_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be finite and > 0; got {value!r}')
        if not (math.isfinite(self.future_tolerance_s) and self.future_tolerance_s >= 0.0):
            raise ValueError(
                f'future_tolerance_s must be finite and >= 0; got {self.future_tolerance_s!r}')
        if not isinstance(self.hop_limit, int) or not 0 <= self.hop_limit <= 255:
            raise ValueError(f'hop_limit must be an integer in [0, 255]; got {self.hop_limit!r}')
        if self.replay_window < 1 or self.boots_per_sender < 1:
            raise ValueError('replay_window and boots_per_sender must be >= 1; got '
                             f'{self.replay_window!r}, {self.boots_per_sender!r}')


class PacketResult(NamedTuple):
    """
    What to do with one received copy.

    ``verdict``: ACCEPTED, REJECTED, DUPLICATE, OUT_OF_RANGE or OWN_COPY; ``cause``: the rejection
    cause (empty unless REJECTED); ``relay``: the copy to publish (None: do not relay).
    """

    verdict: str
    cause: str = ''
    relay: Packet | None = None


class _BootWindow:
    """
    Replay state of one (sender_id, boot_id): newest accepted seq and recent seqs.

    ``seen`` maps each remembered seq to the relay ids of the copies received (or sent) of it.
    """

    __slots__ = ('newest', 'seen', 'order')

    def __init__(self) -> None:
        self.newest = -1
        self.seen: dict[int, set[int]] = {}
        self.order: deque[int] = deque()

    def add(self, seq: int, window: int, relay_id: int) -> None:
        self.newest = max(self.newest, seq)
        if seq in self.seen:
            self.seen[seq].add(relay_id)
            return
        self.seen[seq] = {relay_id}
        self.order.append(seq)
        while len(self.order) > window:
            self.seen.pop(self.order.popleft(), None)


def _finite(values: Iterable[float]) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


class PacketFilter:
    """
    Accept, reject, deduplicate and relay the target packet copies one UAV receives.

    Parameters
    ----------
    config
        The acceptance settings.
    verifier
        Optional extra check of a structurally valid copy in range (authentication, issue 7):
        returns a rejection cause, or None to go on.
    relay_signer
        Optional: returns the ``relay_tag`` of a copy this UAV relays.
    reject_repeats
        Reject a copy received again (same replay key and relay id) as ``replayed`` instead of
        counting it as a duplicate; None: when a ``verifier`` is given.

    """

    def __init__(self, config: PacketConfig,
                 verifier: Callable[[Packet], str | None] | None = None,
                 relay_signer: Callable[[Packet], bytes] | None = None,
                 reject_repeats: bool | None = None) -> None:
        self._config = config
        self._uav_ids = frozenset(config.uav_ids)
        self._target_ids = frozenset(config.target_ids)
        self._verifier = verifier
        self._relay_signer = relay_signer
        self._reject_repeats = verifier is not None if reject_repeats is None \
            else bool(reject_repeats)
        self._boots: dict[int, dict[int, _BootWindow]] = {}

    @property
    def config(self) -> PacketConfig:
        """Return the acceptance settings."""
        return self._config

    def validate(self, packet: Packet, now_s: float) -> str:
        """Return the rejection cause of a malformed copy, or '' when it is well formed."""
        cfg = self._config
        if packet.frame_id != cfg.frame_id:
            return 'wrong_frame'
        if not (_finite(packet.position_m) and _finite(packet.velocity_mps)
                and _finite(packet.relay_position_m)
                and _finite((packet.threat, packet.importance))):
            return 'non_finite'
        if not 0.0 <= packet.threat <= 1.0:
            return 'threat_out_of_range'
        if not 0.0 <= packet.importance <= 1.0:
            return 'importance_out_of_range'
        if packet.sender_id not in self._uav_ids:
            return 'unknown_sender'
        if packet.relay_id not in self._uav_ids:
            return 'unknown_relay'
        if packet.target_id not in self._target_ids:
            return 'unknown_target'
        if (packet.hops > cfg.hop_limit or packet.hops < 0
                or (packet.hops == 0) != (packet.relay_id == packet.sender_id)):
            return 'bad_hops'
        if packet.stamp_s > now_s + cfg.future_tolerance_s:
            return 'stamp_in_future'
        return ''

    def record_own(self, packet: Packet) -> None:
        """Record a packet this UAV sent, so that copies relayed back count as duplicates."""
        self._window(packet.sender_id, packet.boot_id).add(packet.seq, self._config.replay_window,
                                                           packet.relay_id)

    def receive(self, packet: Packet, own_position_m: tuple[float, float, float],
                now_s: float) -> PacketResult:
        """
        Decide what to do with one received copy.

        Parameters
        ----------
        packet
            The copy.
        own_position_m
            This UAV's position now [m, world] (x and y for the radius; all three for the relay).
        now_s
            This UAV's time now [s] (ROS or sim time).

        Returns
        -------
        PacketResult
            The verdict, the rejection cause and the copy to relay, if any.

        """
        cfg = self._config
        cause = self.validate(packet, now_s)
        if cause:
            return PacketResult(REJECTED, cause)
        if packet.relay_id == cfg.self_id:
            return PacketResult(OWN_COPY)
        if horizontal_distance_m(packet.relay_position_m,
                                 own_position_m) > cfg.communication_radius_m:
            return PacketResult(OUT_OF_RANGE)
        if self._verifier is not None:
            cause = self._verifier(packet) or ''
            if cause:
                return PacketResult(REJECTED, cause)
        window = self._boots.get(packet.sender_id, {}).get(packet.boot_id)
        relays = window.seen.get(packet.seq) if window is not None else None
        if relays is not None:
            if packet.relay_id in relays and self._reject_repeats:
                return PacketResult(REJECTED, 'replayed')
            relays.add(packet.relay_id)
            return PacketResult(DUPLICATE)
        if packet.sender_id == cfg.self_id:
            # A relayed copy of a packet of an earlier boot of this UAV: it knows its own sensing.
            return PacketResult(OWN_COPY)
        if window is not None and packet.seq <= window.newest:
            return PacketResult(REJECTED, 'seq_not_increasing')
        if now_s - packet.stamp_s > cfg.target_timeout_s:
            return PacketResult(REJECTED, 'stale')
        self._window(packet.sender_id, packet.boot_id).add(packet.seq, cfg.replay_window,
                                                           packet.relay_id)
        relay = None
        if packet.hops + 1 <= cfg.hop_limit:
            relay = packet.relayed(cfg.self_id, own_position_m, self._relay_signer)
        return PacketResult(ACCEPTED, '', relay)

    def _window(self, sender_id: int, boot_id: int) -> _BootWindow:
        boots = self._boots.setdefault(sender_id, {})
        window = boots.get(boot_id)
        if window is None:
            window = boots[boot_id] = _BootWindow()
            while len(boots) > self._config.boots_per_sender:
                del boots[next(iter(boots))]  # dicts keep insertion order: evict the oldest
        return window


class PacketSender:
    """
    The sending side of one UAV: boot id, strictly increasing seq and the packet schedule.

    A target is sent at once when it becomes sensed and again every ``packet_period_s`` while it
    stays sensed (times are the sensing stamps [s]; a tolerance of 1 us absorbs float rounding of
    tick stamps).
    """

    _TOLERANCE_S = 1e-6

    def __init__(self, uav_id: int, boot_id: int, packet_period_s: float) -> None:
        if not 0 <= boot_id <= UINT64_MAX:
            raise ValueError(f'boot_id must fit in uint64; got {boot_id!r}')
        if not (math.isfinite(packet_period_s) and packet_period_s > 0.0):
            raise ValueError(f'packet_period_s must be finite and > 0; got {packet_period_s!r}')
        self._uav_id = int(uav_id)
        self._boot_id = int(boot_id)
        self._period_s = float(packet_period_s)
        self._seq = 0
        self._last_sent_s: dict[int, float] = {}

    @property
    def boot_id(self) -> int:
        """Return this process's boot id [ns of system time at start]."""
        return self._boot_id

    @property
    def seq(self) -> int:
        """Return the seq of the last packet made (0: none yet)."""
        return self._seq

    def due(self, target_id: int, sensed: bool, stamp_s: float) -> bool:
        """Return whether a packet of ``target_id`` is due; forget a target that is not sensed."""
        if not sensed:
            self._last_sent_s.pop(target_id, None)
            return False
        last = self._last_sent_s.get(target_id)
        if last is None or stamp_s < last:  # a clock that jumped back resets the schedule
            return True
        return stamp_s - last >= self._period_s - self._TOLERANCE_S

    def make(self, target_id: int, stamp_ns: int, position_m: tuple[float, float, float],
             velocity_mps: tuple[float, float, float], own_position_m: tuple[float, float, float],
             threat: float, importance: float) -> Packet:
        """Return the next packet (hops 0, this UAV as sender and relay) and mark it sent."""
        if self._seq >= UINT32_MAX:
            raise ValueError('seq exhausted (uint32); restart the node for a new boot_id')
        self._seq += 1
        self._last_sent_s[target_id] = stamp_ns * 1e-9
        return Packet(sender_id=self._uav_id, boot_id=self._boot_id, seq=self._seq,
                      relay_id=self._uav_id, hops=0, target_id=int(target_id),
                      stamp_ns=int(stamp_ns),
                      position_m=tuple(float(v) for v in position_m),  # type: ignore[arg-type]
                      velocity_mps=tuple(float(v) for v in velocity_mps),  # type: ignore[arg-type]
                      relay_position_m=tuple(  # type: ignore[arg-type]
                          float(v) for v in own_position_m),
                      threat=float(threat), importance=float(importance))


class TargetEstimate(NamedTuple):
    """An accepted estimate of one target (from a packet or this UAV's own sensing)."""

    target_id: int
    stamp_s: float
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    threat: float
    importance: float
    sender_id: int
    stamp_ns: int


class TargetEstimates:
    """
    The recent accepted estimates of every target, dropped after ``target_timeout_s``.

    Per target the newest ``history`` estimates are kept (an older one than the newest is
    ignored), so that a lockstep tick t_k can use the newest estimate that other UAVs sent
    *before* t_k while this UAV's own sensing of t_k is already in (``own_id``; GRAPH.md
    determinism). Bounds are integer nanoseconds, like the stamps.
    """

    def __init__(self, target_timeout_s: float, own_id: int = 0, history: int = 4) -> None:
        if not (math.isfinite(target_timeout_s) and target_timeout_s > 0.0):
            raise ValueError(f'target_timeout_s must be finite and > 0; got {target_timeout_s!r}')
        if history < 1:
            raise ValueError(f'history must be >= 1; got {history!r}')
        self._timeout_s = float(target_timeout_s)
        self._own_id = int(own_id)
        self._history = int(history)
        self._by_id: dict[int, deque[TargetEstimate]] = {}

    def seed(self, estimate: TargetEstimate) -> None:
        """Store an estimate directly (a restarted node's previous estimate)."""
        self._by_id[estimate.target_id] = deque([estimate], maxlen=self._history)

    def update(self, packet: Packet) -> bool:
        """Store the estimate of an accepted packet; return False when it is older than stored."""
        history = self._by_id.setdefault(packet.target_id, deque(maxlen=self._history))
        if history and packet.stamp_ns < history[-1].stamp_ns:
            return False
        history.append(TargetEstimate(
            packet.target_id, packet.stamp_s, packet.position_m, packet.velocity_mps,
            packet.threat, packet.importance, packet.sender_id, packet.stamp_ns))
        return True

    def known(self, now_s: float, max_stamp_ns: int | None = None,
              others_before_ns: int | None = None) -> list[TargetEstimate]:
        """
        Return the newest usable estimate of each target that has not timed out at ``now_s``.

        Usable: stamped <= ``max_stamp_ns`` and, unless this UAV sensed it itself, stamped
        < ``others_before_ns`` (None: no bound).
        """
        out = []
        for tid in list(self._by_id):
            history = self._by_id[tid]
            if now_s - history[-1].stamp_s > self._timeout_s:
                del self._by_id[tid]
                continue
            for e in reversed(history):
                if max_stamp_ns is not None and e.stamp_ns > max_stamp_ns:
                    continue
                if (others_before_ns is not None and e.sender_id != self._own_id
                        and e.stamp_ns >= others_before_ns):
                    continue
                if now_s - e.stamp_s <= self._timeout_s:
                    out.append(e)
                break
        return out

    def get(self, target_id: int) -> TargetEstimate | None:
        """Return the newest stored estimate of ``target_id`` (None when there is none)."""
        history = self._by_id.get(target_id)
        return history[-1] if history else None

    def select(self, position_m: tuple[float, ...], now_s: float, prefer_id: int = 0, *,
               only_preferred: bool = False, max_stamp_ns: int | None = None,
               others_before_ns: int | None = None) -> TargetEstimate | None:
        """
        Return the estimate this UAV decides on (bounds as :meth:`known`).

        The preferred target (the latched one) when it is known, else (unless
        ``only_preferred``) the nearest known target (horizontal distance; ties to the lower
        id); None when there is none.
        """
        known = self.known(now_s, max_stamp_ns, others_before_ns)
        for e in known:
            if e.target_id == prefer_id:
                return e
        if not known or only_preferred:
            return None
        return min(known, key=lambda e: (horizontal_distance_m(e.position_m, position_m),
                                         e.target_id))


class VelocityEstimator:
    """
    Estimate a sensed target's velocity from its positions: a least-squares line over a window.

    Samples closer than ``min_spacing_s`` to the previous one are skipped; samples older than
    ``window_s`` before the newest are forgotten; a time that goes backwards resets the history.
    The velocity is zero until the history spans ``min_span_s``. Positions are taken relative to
    the oldest sample, so an exactly stationary target gives exactly zero.
    """

    def __init__(self, window_s: float = 1.0, min_span_s: float = 0.1,
                 min_spacing_s: float = 0.01) -> None:
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise ValueError(f'window_s must be finite and > 0; got {window_s!r}')
        if not (math.isfinite(min_span_s) and 0.0 < min_span_s <= window_s):
            raise ValueError(f'min_span_s must be in (0, window_s]; got {min_span_s!r}')
        self._window_s = float(window_s)
        self._min_span_s = float(min_span_s)
        self._min_spacing_s = float(min_spacing_s)
        self._samples: deque[tuple[float, float, float, float]] = deque()

    def reset(self) -> None:
        """Forget the history."""
        self._samples.clear()

    def add(self, t_s: float, position_m: tuple[float, float, float]) -> None:
        """Add a position sample [m] at time ``t_s`` [s]."""
        if self._samples:
            last = self._samples[-1][0]
            if t_s < last:
                self._samples.clear()
            elif t_s - last < self._min_spacing_s:
                return
        self._samples.append((float(t_s), float(position_m[0]), float(position_m[1]),
                              float(position_m[2])))
        while self._samples and t_s - self._samples[0][0] > self._window_s:
            self._samples.popleft()

    def velocity(self) -> tuple[float, float, float]:
        """Return the velocity estimate [m/s, world] (zero while the history is too short)."""
        if len(self._samples) < 2 or self._samples[-1][0] - self._samples[0][0] < self._min_span_s:
            return (0.0, 0.0, 0.0)
        data = np.array(self._samples)
        rel = data - data[0]
        t = rel[:, 0] - rel[:, 0].mean()
        denom = float(t @ t)
        slope = (t @ rel[:, 1:]) / denom
        return (float(slope[0]), float(slope[1]), float(slope[2]))


@dataclasses.dataclass(frozen=True)
class ReceiveFaultConfig:
    """
    A receive-path fault of target packets (issue 7): loss and delay, seeded.

    ``loss_probability`` in [0, 1]: each received copy is dropped with this probability;
    ``delay_s`` >= 0 [s]: the others are handed on this much later (ROS time); ``seed``: of the
    loss draws; ``start_s`` and ``duration_s`` [s, ROS time]: the fault is active on
    ``[start_s, start_s + duration_s)`` (``duration_s`` 0: until the end).
    """

    loss_probability: float = 0.0
    delay_s: float = 0.0
    seed: int = 0
    start_s: float = 0.0
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss_probability <= 1.0:
            raise ValueError(
                f'loss_probability must be in [0, 1]; got {self.loss_probability!r}')
        for name in ('delay_s', 'start_s', 'duration_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be finite and >= 0; got {value!r}')

    @property
    def enabled(self) -> bool:
        """Return whether the fault does anything at all."""
        return self.loss_probability > 0.0 or self.delay_s > 0.0


T = TypeVar('T')


class ReceiveFaultInjector(Generic[T]):
    """
    Drop and delay received items as a :class:`ReceiveFaultConfig` says.

    :meth:`push` offers an item at time ``now_s`` (False: dropped); :meth:`pop_due` returns, in
    arrival order, the items whose release time has come. Without an active fault an item is due
    at once. A random number is drawn only for an item offered while the loss is active, so a run
    with the same arrivals drops the same items.
    """

    def __init__(self, config: ReceiveFaultConfig) -> None:
        self._config = config
        self._rng = np.random.default_rng(config.seed)
        self._queue: deque[tuple[float, T]] = deque()
        self.dropped = 0
        self.delayed = 0

    @property
    def config(self) -> ReceiveFaultConfig:
        """Return the fault settings."""
        return self._config

    def active(self, now_s: float) -> bool:
        """Return whether the fault is active at ``now_s``."""
        cfg = self._config
        if not cfg.enabled or now_s < cfg.start_s:
            return False
        return cfg.duration_s == 0.0 or now_s < cfg.start_s + cfg.duration_s

    def push(self, item: T, now_s: float) -> bool:
        """Offer an item received at ``now_s``; return False when the fault drops it."""
        delay = 0.0
        if self.active(now_s):
            p = self._config.loss_probability
            if p > 0.0 and self._rng.random() < p:
                self.dropped += 1
                return False
            delay = self._config.delay_s
            if delay > 0.0:
                self.delayed += 1
        self._queue.append((now_s + delay, item))
        return True

    def pop_due(self, now_s: float) -> list[T]:
        """Return the items due at ``now_s``, in arrival order (a constant delay keeps order)."""
        out: list[T] = []
        while self._queue and self._queue[0][0] <= now_s:
            out.append(self._queue.popleft()[1])
        return out

    def __len__(self) -> int:
        return len(self._queue)
