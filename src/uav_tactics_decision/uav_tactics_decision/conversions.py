"""
Message <-> plain Python conversions of the tactic_decision node (message types, no rclpy).

Times stay exact: stamps are handled as integer nanoseconds, so a relayed packet and a decision
answering tick t_k carry the stamps they were given, bit for bit.
"""

import math
import struct

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Vector3
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message
from uav_tactics_decision.packets import Packet
from uav_tactics_msgs.msg import TacticDecision, TargetPacket

__all__ = [
    'NAN3',
    'ns_to_time',
    'odom_position',
    'OdomSample',
    'odom_sample',
    'packet_from_msg',
    'packet_to_msg',
    'point_tuple',
    's_to_ns',
    'tactic_decision_msg',
    'time_to_ns',
    'to_point',
    'to_vector3',
    'vector_tuple',
]

NAN3 = (math.nan, math.nan, math.nan)
_NS = 1_000_000_000


def time_to_ns(stamp: Time) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def ns_to_time(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time (nanosec in [0, 1e9))."""
    sec, nanosec = divmod(int(ns), _NS)
    return Time(sec=sec, nanosec=nanosec)


def s_to_ns(t_s: float) -> int:
    """Return seconds [s] as integer nanoseconds (rounded)."""
    return int(round(t_s * _NS))


def point_tuple(p: Point) -> tuple[float, float, float]:
    """Return a geometry_msgs/Point as (x, y, z)."""
    return (float(p.x), float(p.y), float(p.z))


def vector_tuple(v: Vector3) -> tuple[float, float, float]:
    """Return a geometry_msgs/Vector3 as (x, y, z)."""
    return (float(v.x), float(v.y), float(v.z))


def to_point(xyz: tuple[float, float, float]) -> Point:
    """Return (x, y, z) as a geometry_msgs/Point."""
    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def to_vector3(xyz: tuple[float, float, float]) -> Vector3:
    """Return (x, y, z) as a geometry_msgs/Vector3."""
    return Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def odom_position(msg: Odometry) -> tuple[float, float, float]:
    """Return the position of a nav_msgs/Odometry [m, header.frame_id]."""
    return point_tuple(msg.pose.pose.position)


OdomSample = tuple[int, str, tuple[float, float, float]]
"""(stamp [ns], header.frame_id, position (x, y, z) [m]) of one nav_msgs/Odometry."""


def _parse_odom_cdr(data: bytes) -> OdomSample | None:
    """
    Read stamp, frame and position from the CDR bytes of a nav_msgs/Odometry.

    XCDR1 and XCDR2 plain encodings in either byte order; None for anything else or malformed
    bytes. Reading three doubles is ~50x cheaper than rclpy's full deserialisation (~0.3 ms, the
    covariance arrays), which matters at 50 Hz times the lockstep speed-up.
    """
    if len(data) < 16 or data[0] != 0:
        return None
    kind = data[1]
    if kind in (0, 1):
        align = 8
    elif kind in (6, 7):
        align = 4
    else:
        return None
    e = '<' if kind & 1 else '>'
    sec, nanosec, length = struct.unpack_from(e + 'iII', data, 4)
    end = 16 + length
    if length < 1 or end + 4 > len(data):
        return None
    frame = data[16:end - 1].decode('utf-8', 'replace')
    rel = (end - 4 + 3) // 4 * 4  # child_frame_id: a uint32 length, 4-aligned
    (child_length,) = struct.unpack_from(e + 'I', data, rel + 4)
    rel = rel + 4 + child_length
    rel = (rel + align - 1) // align * align  # pose.pose.position: doubles
    off = rel + 4
    if child_length < 1 or off + 24 > len(data):
        return None
    x, y, z = struct.unpack_from(e + '3d', data, off)
    return (sec * _NS + nanosec, frame, (x, y, z))


def odom_sample(data: bytes | Odometry) -> OdomSample | None:
    """
    Return (stamp [ns], frame_id, position) of an Odometry, given as CDR bytes or a message.

    Bytes that the fast reader does not understand are deserialised fully by rclpy; None when
    that fails too (malformed bytes).
    """
    if isinstance(data, (bytes, bytearray, memoryview)):
        raw = bytes(data)
        fast = _parse_odom_cdr(raw)
        if fast is not None:
            return fast
        try:
            data = deserialize_message(raw, Odometry)
        except (RuntimeError, ValueError, TypeError):
            return None
    return (time_to_ns(data.header.stamp), str(data.header.frame_id), odom_position(data))


def packet_from_msg(msg: TargetPacket) -> Packet:
    """Return a uav_tactics_msgs/TargetPacket as a :class:`Packet`."""
    return Packet(sender_id=int(msg.sender_id), boot_id=int(msg.boot_id), seq=int(msg.seq),
                  relay_id=int(msg.relay_id), hops=int(msg.hops), target_id=int(msg.target_id),
                  stamp_ns=time_to_ns(msg.header.stamp), position_m=point_tuple(msg.position),
                  velocity_mps=vector_tuple(msg.velocity),
                  relay_position_m=point_tuple(msg.relay_position), threat=float(msg.threat),
                  importance=float(msg.importance), frame_id=str(msg.header.frame_id),
                  key_id=str(msg.key_id), tag=bytes(msg.tag), relay_tag=bytes(msg.relay_tag))


def packet_to_msg(packet: Packet) -> TargetPacket:
    """Return a :class:`Packet` as a uav_tactics_msgs/TargetPacket."""
    msg = TargetPacket()
    msg.header.stamp = ns_to_time(packet.stamp_ns)
    msg.header.frame_id = packet.frame_id
    msg.sender_id = packet.sender_id
    msg.boot_id = packet.boot_id
    msg.seq = packet.seq
    msg.relay_id = packet.relay_id
    msg.hops = packet.hops
    msg.target_id = packet.target_id
    msg.position = to_point(packet.position_m)
    msg.velocity = to_vector3(packet.velocity_mps)
    msg.relay_position = to_point(packet.relay_position_m)
    msg.threat = float(packet.threat)
    msg.importance = float(packet.importance)
    msg.key_id = packet.key_id
    if packet.tag:
        msg.tag = packet.tag
    if packet.relay_tag:
        msg.relay_tag = packet.relay_tag
    return msg


def tactic_decision_msg(*, stamp_ns: int, uav_id: int, tactic: int, tactic_since_ns: int,
                        wish: bool, position_m: tuple[float, float, float],
                        fuzzy_output: float = math.nan, target_id: int = 0,
                        threat: float = math.nan, importance: float = math.nan,
                        distance_m: float = math.nan,
                        target_position_m: tuple[float, float, float] = NAN3,
                        target_velocity_mps: tuple[float, float, float] = NAN3,
                        target_stamp_ns: int = 0, encircling_count: int = 0,
                        capacity: int = 0, frame_id: str = 'world') -> TacticDecision:
    """
    Build a uav_tactics_msgs/TacticDecision; the defaults are CONTRACT's "no target known".

    ``target_known`` is ``target_id != 0``; times are integer nanoseconds of ROS time.
    """
    msg = TacticDecision()
    msg.header.stamp = ns_to_time(stamp_ns)
    msg.header.frame_id = frame_id
    msg.uav_id = int(uav_id)
    msg.tactic = int(tactic)
    msg.tactic_since = ns_to_time(max(0, tactic_since_ns))
    msg.wish = bool(wish)
    msg.position = to_point(position_m)
    msg.fuzzy_output = float(fuzzy_output)
    msg.target_known = target_id != 0
    msg.target_id = int(target_id)
    msg.threat = float(threat)
    msg.importance = float(importance)
    msg.distance_m = float(distance_m)
    msg.target_position = to_point(target_position_m)
    msg.target_velocity = to_vector3(target_velocity_mps)
    msg.target_stamp = ns_to_time(max(0, target_stamp_ns))
    msg.encircling_count = int(encircling_count)
    msg.capacity = int(capacity)
    return msg
