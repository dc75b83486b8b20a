"""
Convert poses between Motive's streamed world frame and the ENU ``world`` frame.

``up_axis`` is Motive's streaming "Up Axis" setting (``shared/NATNET.md`` §1.8):

* ``'y'`` (Motive's default, right-handed Y-up): a +90° rotation about X maps Motive to ENU,
  ``(x, y, z) -> (x, -z, y)`` and ``(qx, qy, qz, qw) -> (qx, -qz, qy, qw)``;
* ``'z'``: Motive already streams Z-up; positions and quaternions pass through.

Quaternions are (x, y, z, w). Pure functions, no rclpy.
"""

import math

UP_AXES = ('y', 'z')

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]


def _check(up_axis: str) -> None:
    if up_axis not in UP_AXES:
        raise ValueError(f'up_axis must be one of {UP_AXES}; got {up_axis!r}')


def motive_to_enu_position(position: Vector3, up_axis: str) -> Vector3:
    """Map a Motive position (m) to ENU ``world`` (m)."""
    _check(up_axis)
    x, y, z = position
    return (x, -z, y) if up_axis == 'y' else (x, y, z)


def enu_to_motive_position(position: Vector3, up_axis: str) -> Vector3:
    """Map an ENU ``world`` position (m) to Motive's frame (m); inverse of the above."""
    _check(up_axis)
    x, y, z = position
    return (x, z, -y) if up_axis == 'y' else (x, y, z)


def motive_to_enu_quaternion(q_xyzw: Quaternion, up_axis: str) -> Quaternion:
    """Map a Motive orientation (x, y, z, w) to ENU ``world`` by conjugation."""
    _check(up_axis)
    qx, qy, qz, qw = q_xyzw
    return (qx, -qz, qy, qw) if up_axis == 'y' else (qx, qy, qz, qw)


def enu_to_motive_quaternion(q_xyzw: Quaternion, up_axis: str) -> Quaternion:
    """Map an ENU orientation (x, y, z, w) to Motive's frame; inverse of the above."""
    _check(up_axis)
    qx, qy, qz, qw = q_xyzw
    return (qx, qz, -qy, qw) if up_axis == 'y' else (qx, qy, qz, qw)


def yaw_from_quaternion(q_xyzw: Quaternion) -> float:
    """Return the heading (rad, about +Z) of an ENU quaternion; safe at ±90° and unnormalised q."""
    qx, qy, qz, qw = q_xyzw
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quaternion_from_yaw(yaw_rad: float) -> Quaternion:
    """Return the ENU quaternion (x, y, z, w) of a pure heading ``yaw_rad`` about +Z."""
    return (0.0, 0.0, math.sin(0.5 * yaw_rad), math.cos(0.5 * yaw_rad))
