"""
Message <-> plain Python conversions of the tactic_decision node (message types, no rclpy).

Times stay exact: stamps are handled as integer nanoseconds, so a relayed packet and a decision
answering tick t_k carry the stamps they were given, bit for bit.
"""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Vector3
from nav_msgs.msg import Odometry
from uav_tactics_decision.packets import Packet
from uav_tactics_msgs.msg import TacticDecision, TargetPacket

__all__ = [
    'NAN3',
    'ns_to_time',
    'odom_position',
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


def packet_from_msg(msg: TargetPacket) -> Packet:
    """Return a uav_tactics_msgs/TargetPacket as a :class:`Packet`."""
    return Packet(sender_id=int(msg.sender_id), boot_id=int(msg.boot_id), seq=int(msg.seq),
                  relay_id=int(msg.relay_id), hops=int(msg.hops), target_id=int(msg.target_id),
                  stamp_ns=time_to_ns(msg.header.stamp), position_m=point_tuple(msg.position),
                  velocity_mps=vector_tuple(msg.velocity),
                  relay_position_m=point_tuple(msg.relay_position), threat=float(msg.threat),
                  importance=float(msg.importance), frame_id=str(msg.header.frame_id))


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
