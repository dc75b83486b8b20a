"""
Message <-> core-type conversions of the mpc_controller node (no rclpy: message types only).

Each function either validates a message and returns a short rejection cause ('' when the message
is valid), or converts between a message and the plain values of the control core
(:mod:`uav_tactics_control.core`). Frames follow CONTRACT.md: positions in ``world`` (ENU, m);
odometry twists in the message's ``child_frame_id`` (REP 105), rotated into ``world`` here.
"""

import math
import struct

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Header
from uav_tactics_control.core import ENCIRCLEMENT, FORMATION, MpcOutput, PeerInfo, TacticInput
from uav_tactics_msgs.msg import ControllerState, TacticDecision

__all__ = [
    'OdomFields',
    'OdomSample',
    'SetpointEncoder',
    'TacticSample',
    'fill_controller_state',
    'fill_setpoint',
    'ns_to_time',
    'odometry_fault',
    'odometry_fields_fault',
    'odometry_fields_to_sample',
    'odometry_to_sample',
    'parse_odometry_cdr',
    'peer_info',
    'tactic_fault',
    'tactic_input',
    'tactic_to_sample',
    'time_to_ns',
]

NAN = float('nan')
WORLD_FRAME = 'world'
_QUATERNION_TOLERANCE = 0.01


def time_to_ns(stamp: Time) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_time(ns: int, out: Time) -> Time:
    """Write integer nanoseconds ``ns`` (>= 0) into the Time ``out`` and return it."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    out.sec = sec
    out.nanosec = nanosec
    return out


class OdomSample:
    """
    One accepted odometry message as plain floats.

    Attributes
    ----------
    stamp_ns : int
        ``header.stamp`` [ns].
    x, y, z : float
        Position in ``world`` [m].
    vx, vy : float
        Horizontal velocity in ``world`` [m/s] (the twist rotated out of ``child_frame_id``).

    """

    __slots__ = ('stamp_ns', 'x', 'y', 'z', 'vx', 'vy')

    def __init__(self, stamp_ns: int, x: float, y: float, z: float, vx: float,
                 vy: float) -> None:
        self.stamp_ns = stamp_ns
        self.x = x
        self.y = y
        self.z = z
        self.vx = vx
        self.vy = vy

    def state(self) -> tuple[float, float, float, float, float]:
        """Return (x, y, vx, vy, z) [m, m/s], the core's state layout."""
        return (self.x, self.y, self.vx, self.vy, self.z)


def odometry_fault(msg: Odometry, child_frame_id: str) -> str:
    """
    Return why an odometry message is invalid ('' when it is valid).

    Parameters
    ----------
    msg
        The message.
    child_frame_id
        The expected ``child_frame_id`` (``uav<i>/base_link``).

    Returns
    -------
    str
        '' or one of ``frame_id``, ``child_frame_id``, ``non_finite``, ``bad_quaternion``.

    """
    if msg.header.frame_id != WORLD_FRAME:
        return 'frame_id'
    if msg.child_frame_id != child_frame_id:
        return 'child_frame_id'
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    v = msg.twist.twist.linear
    if not (math.isfinite(p.x) and math.isfinite(p.y) and math.isfinite(p.z)
            and math.isfinite(v.x) and math.isfinite(v.y) and math.isfinite(v.z)
            and math.isfinite(q.x) and math.isfinite(q.y) and math.isfinite(q.z)
            and math.isfinite(q.w)):
        return 'non_finite'
    norm = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
    if abs(norm - 1.0) > 2.0 * _QUATERNION_TOLERANCE:
        return 'bad_quaternion'
    return ''


def odometry_to_sample(msg: Odometry) -> OdomSample:
    """
    Convert a valid odometry message (see :func:`odometry_fault`) to an :class:`OdomSample`.

    The twist is expressed in ``child_frame_id`` (REP 105) and is rotated into ``world`` with the
    pose's orientation.
    """
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    v = msg.twist.twist.linear
    qx, qy, qz, qw = q.x, q.y, q.z, q.w
    if qx == 0.0 and qy == 0.0 and qz == 0.0:
        vx, vy = v.x, v.y  # identity (the common case): skip the rotation
    else:
        # First two rows of the rotation matrix of the unit quaternion (x, y, z, w).
        vx = ((1.0 - 2.0 * (qy * qy + qz * qz)) * v.x + 2.0 * (qx * qy - qz * qw) * v.y
              + 2.0 * (qx * qz + qy * qw) * v.z)
        vy = (2.0 * (qx * qy + qz * qw) * v.x + (1.0 - 2.0 * (qx * qx + qz * qz)) * v.y
              + 2.0 * (qy * qz - qx * qw) * v.z)
    return OdomSample(time_to_ns(msg.header.stamp), p.x, p.y, p.z, vx, vy)


class TacticSample:
    """
    One accepted TacticDecision as plain values (times in ROS-clock nanoseconds).

    Attributes
    ----------
    stamp_ns : int
        ``header.stamp`` [ns].
    tactic : int
        FORMATION or ENCIRCLEMENT.
    tactic_since_ns : int
        When the UAV started executing ``tactic`` [ns].
    position_m : tuple
        (x, y) of the publishing UAV at ``stamp_ns`` [m, world].
    target : tuple | None
        (x, y, vx, vy, stamp_ns) of the target estimate, None when no target is known.

    """

    __slots__ = ('stamp_ns', 'tactic', 'tactic_since_ns', 'position_m', 'target')

    def __init__(self, stamp_ns: int, tactic: int, tactic_since_ns: int,
                 position_m: tuple[float, float],
                 target: tuple[float, float, float, float, int] | None) -> None:
        self.stamp_ns = stamp_ns
        self.tactic = tactic
        self.tactic_since_ns = tactic_since_ns
        self.position_m = position_m
        self.target = target


def tactic_fault(msg: TacticDecision, uav_id: int) -> str:
    """
    Return why a TacticDecision from UAV ``uav_id``'s topic is invalid ('' when it is valid).

    ``header.frame_id`` must be ``world`` (an empty frame is tolerated: the positions of the
    message are world positions by CONTRACT), ``uav_id`` must match the topic, ``tactic`` must be
    FORMATION or ENCIRCLEMENT, the UAV's position finite and, when a target is known, its position
    and velocity finite.

    Returns
    -------
    str
        '' or one of ``frame_id``, ``uav_id``, ``tactic``, ``non_finite``.

    """
    if msg.header.frame_id not in (WORLD_FRAME, ''):
        return 'frame_id'
    if msg.uav_id != uav_id:
        return 'uav_id'
    if msg.tactic not in (FORMATION, ENCIRCLEMENT):
        return 'tactic'
    p = msg.position
    if not (math.isfinite(p.x) and math.isfinite(p.y)):
        return 'non_finite'
    if msg.target_known:
        t = msg.target_position
        v = msg.target_velocity
        if not (math.isfinite(t.x) and math.isfinite(t.y) and math.isfinite(v.x)
                and math.isfinite(v.y)):
            return 'non_finite'
    return ''


def tactic_to_sample(msg: TacticDecision) -> TacticSample:
    """Convert a valid TacticDecision (see :func:`tactic_fault`) to a :class:`TacticSample`."""
    target = None
    if msg.target_known:
        t = msg.target_position
        v = msg.target_velocity
        target = (t.x, t.y, v.x, v.y, time_to_ns(msg.target_stamp))
    return TacticSample(time_to_ns(msg.header.stamp), int(msg.tactic),
                        time_to_ns(msg.tactic_since), (msg.position.x, msg.position.y), target)


def tactic_input(sample: TacticSample, mission_start_ns: int) -> TacticInput:
    """
    Build the core's TacticInput (mission times [s]) from a :class:`TacticSample`.

    Parameters
    ----------
    sample
        The own decision node's newest usable TacticDecision.
    mission_start_ns
        The stamp of /mission/start [ns] (mission time 0).

    Returns
    -------
    TacticInput
        Tactic, switch time and target estimate in mission time.

    """
    since_s = 1e-9 * (sample.tactic_since_ns - mission_start_ns)
    if sample.target is None:
        return TacticInput(sample.tactic, since_s)
    x, y, vx, vy, stamp_ns = sample.target
    return TacticInput(sample.tactic, since_s, (x, y), (vx, vy),
                       1e-9 * (stamp_ns - mission_start_ns))


def peer_info(tactic: TacticSample, odom: OdomSample | None, fresh: bool) -> PeerInfo:
    """
    Build the core's PeerInfo of another UAV.

    Parameters
    ----------
    tactic
        The peer's newest usable TacticDecision.
    odom
        The peer's newest odometry (None when not subscribed or none yet).
    fresh
        True when ``odom`` is recent enough to be used.

    Returns
    -------
    PeerInfo
        Position and velocity from fresh odometry, else the position of the TacticDecision.

    """
    if odom is not None and fresh:
        return PeerInfo(tactic.tactic, (odom.x, odom.y), (odom.vx, odom.vy), True)
    return PeerInfo(tactic.tactic, tactic.position_m)


def fill_setpoint(msg: PointStamped, stamp_ns: int, x_m: float, y_m: float, z_m: float,
                  frame_id: str | None = WORLD_FRAME) -> PointStamped:
    """
    Write a setpoint (X_d, Y_d, Z_d) [m, world] stamped ``stamp_ns`` into ``msg``.

    ``frame_id`` None leaves the frame as it is (a reused message whose frame is set once).
    """
    ns_to_time(stamp_ns, msg.header.stamp)
    if frame_id is not None:
        msg.header.frame_id = frame_id
    point = msg.point
    point.x = x_m
    point.y = y_m
    point.z = z_m
    return msg


def fill_controller_state(msg: ControllerState, header: Header, uav_id: int, mode: int,
                          reason: int, failsafe_reason: str, state_age_s: float,
                          out: MpcOutput | None) -> ControllerState:
    """
    Fill a ControllerState from the node's mode and reason and the core's MpcOutput.

    Parameters
    ----------
    msg
        The message to fill (reused by the node).
    header
        Stamp and frame of the tick.
    uav_id
        This UAV.
    mode, reason
        ControllerState.MODE_* and REASON_* of this tick.
    failsafe_reason
        Human-readable detail ('' when none).
    state_age_s
        Age of the newest own odometry used [s] (NaN when there is none).
    out
        The MpcOutput of this tick, or None when the core did not run (every MPC field NaN).

    Returns
    -------
    ControllerState
        ``msg``.

    """
    msg.header = header
    msg.uav_id = uav_id
    msg.mode = mode
    msg.reason = reason
    msg.failsafe_reason = failsafe_reason
    msg.state_age_s = state_age_s
    if out is None:
        msg.blend = NAN
        msg.solver_ok = False
        msg.solver_status = 'not_run'
        msg.solve_time_us = NAN
        msg.cost = NAN
        msg.radius_m = NAN
        msg.angular_speed_radps = NAN
        msg.lead_gap_rad = NAN
        msg.lag_gap_rad = NAN
        msg.separation_error_m = NAN
        msg.encircling_count = 0
        msg.reference_uav_id = 0
        return msg
    msg.blend = float(out.blend)
    msg.solver_ok = bool(out.solver_ok)
    msg.solver_status = out.solver_status
    msg.solve_time_us = float(out.solve_time_us)
    msg.cost = _nan_unless_non_negative(out.cost)
    msg.radius_m = _nan_unless_finite(out.radius_m)
    msg.angular_speed_radps = _nan_unless_finite(out.angular_speed_radps)
    msg.lead_gap_rad = _nan_unless_finite(out.lead_gap_rad)
    msg.lag_gap_rad = _nan_unless_finite(out.lag_gap_rad)
    msg.separation_error_m = _nan_unless_finite(out.separation_error_m)
    msg.encircling_count = max(0, min(int(out.encircling_count), 65535))
    msg.reference_uav_id = max(0, min(int(out.reference_uav_id), 65535))
    return msg


def _nan_unless_finite(value: float) -> float:
    value = float(value)
    return value if math.isfinite(value) else NAN


def _nan_unless_non_negative(value: float) -> float:
    value = float(value)
    return value if math.isfinite(value) and value >= 0.0 else NAN


# ---- CDR fast paths (the hot path of the lockstep graph: one odometry in, one setpoint out per
# tick). Plain XCDR1 as rmw_fastrtps writes it: a 4-byte encapsulation header (0x0001 little
# endian, 0x0000 big endian), then the fields, each aligned to its size relative to the end of the
# header. Parsing Odometry by hand skips the two 36-double covariances that a full
# deserialization converts to arrays.

_ENCAPSULATION_LE = b'\x00\x01\x00\x00'
_ENCAPSULATION_BE = b'\x00\x00\x00\x00'


class OdomFields:
    """
    The fields of a nav_msgs/Odometry that the controller uses (see :func:`parse_odometry_cdr`).

    Attributes
    ----------
    stamp_ns : int
        ``header.stamp`` [ns].
    frame_id, child_frame_id : str
        Frames of the pose and of the twist.
    position : tuple
        (x, y, z) [m].
    orientation : tuple
        (x, y, z, w) unit quaternion.
    linear : tuple
        (vx, vy, vz) twist in ``child_frame_id`` [m/s].

    """

    __slots__ = ('stamp_ns', 'frame_id', 'child_frame_id', 'position', 'orientation', 'linear')

    def __init__(self, stamp_ns: int, frame_id: str, child_frame_id: str,
                 position: tuple[float, float, float],
                 orientation: tuple[float, float, float, float],
                 linear: tuple[float, float, float]) -> None:
        self.stamp_ns = stamp_ns
        self.frame_id = frame_id
        self.child_frame_id = child_frame_id
        self.position = position
        self.orientation = orientation
        self.linear = linear


def _cdr_string(data: bytes, offset: int, endian: str) -> tuple[str, int]:
    offset = (offset + 3) & ~3
    (length,) = struct.unpack_from(endian + 'I', data, 4 + offset)
    start = 4 + offset + 4
    if length < 1 or start + length > len(data):
        raise ValueError('bad string length')
    return data[start:start + length - 1].decode('utf-8'), offset + 4 + length


def parse_odometry_cdr(data: bytes) -> OdomFields | None:
    """
    Parse the CDR bytes of a nav_msgs/Odometry; None when they are not a well-formed message.

    Parameters
    ----------
    data
        The serialized message (a ``raw=True`` subscription's callback argument).

    Returns
    -------
    OdomFields | None
        Stamp, frames, position, orientation and the linear twist.

    """
    try:
        head = bytes(data[:4])
        if head == _ENCAPSULATION_LE:
            endian = '<'
        elif head == _ENCAPSULATION_BE:
            endian = '>'
        else:
            return None
        sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
        frame_id, offset = _cdr_string(data, 8, endian)
        child_frame_id, offset = _cdr_string(data, offset, endian)
        offset = (offset + 7) & ~7
        pose = struct.unpack_from(endian + '7d', data, 4 + offset)
        offset += 7 * 8 + 36 * 8  # the pose, then its covariance
        linear = struct.unpack_from(endian + '3d', data, 4 + offset)
        if 4 + offset + 6 * 8 + 36 * 8 > len(data):
            return None
    except (struct.error, ValueError, UnicodeDecodeError):
        return None
    return OdomFields(sec * 1_000_000_000 + nanosec, frame_id, child_frame_id, pose[0:3],
                      pose[3:7], linear)


def odometry_fields_fault(f: OdomFields, child_frame_id: str) -> str:
    """Return why parsed odometry is invalid ('' when valid); the causes of odometry_fault."""
    if f.frame_id != WORLD_FRAME:
        return 'frame_id'
    if f.child_frame_id != child_frame_id:
        return 'child_frame_id'
    values = f.position + f.orientation + f.linear
    if not all(math.isfinite(v) for v in values):
        return 'non_finite'
    qx, qy, qz, qw = f.orientation
    if abs(qx * qx + qy * qy + qz * qz + qw * qw - 1.0) > 2.0 * _QUATERNION_TOLERANCE:
        return 'bad_quaternion'
    return ''


def odometry_fields_to_sample(f: OdomFields) -> OdomSample:
    """Convert valid parsed odometry to an :class:`OdomSample` (twist rotated into world)."""
    x, y, z = f.position
    qx, qy, qz, qw = f.orientation
    lx, ly, lz = f.linear
    if qx == 0.0 and qy == 0.0 and qz == 0.0:
        return OdomSample(f.stamp_ns, x, y, z, lx, ly)
    vx = ((1.0 - 2.0 * (qy * qy + qz * qz)) * lx + 2.0 * (qx * qy - qz * qw) * ly
          + 2.0 * (qx * qz + qy * qw) * lz)
    vy = (2.0 * (qx * qy + qz * qw) * lx + (1.0 - 2.0 * (qx * qx + qz * qz)) * ly
          + 2.0 * (qy * qz - qx * qw) * lz)
    return OdomSample(f.stamp_ns, x, y, z, vx, vy)


class SetpointEncoder:
    """
    Serialize a geometry_msgs/PointStamped (fixed frame) into CDR bytes for ``publish(bytes)``.

    The bytes are laid out once; each call packs only the stamp and the point.
    """

    def __init__(self, frame_id: str = WORLD_FRAME) -> None:
        frame = frame_id.encode('utf-8') + b'\x00'
        body = struct.pack('<iI', 0, 0) + struct.pack('<I', len(frame)) + frame
        body += b'\x00' * ((-len(body)) % 8)
        self._point_offset = 4 + len(body)
        self._buffer = bytearray(_ENCAPSULATION_LE + body + b'\x00' * 24)

    def encode(self, stamp_ns: int, x_m: float, y_m: float, z_m: float) -> bytes:
        """Return the CDR bytes of the setpoint (X_d, Y_d, Z_d) [m] stamped ``stamp_ns``."""
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        struct.pack_into('<iI', self._buffer, 4, sec, nanosec)
        struct.pack_into('<3d', self._buffer, self._point_offset, x_m, y_m, z_m)
        return bytes(self._buffer)
