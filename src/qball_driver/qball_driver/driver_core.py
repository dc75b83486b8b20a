"""
Pure core of the ``qball_driver`` node: frames, velocity, stamps, tracking state, setpoints.

Nothing here imports rclpy or message types, and nothing reads a clock: every function takes
its times as arguments, so the node and the tests drive it the same way.

* Motive's frame to ENU (``shared/NATNET.md`` section 1.8): with ``up_axis='y'`` (Motive's
  default) a +90 degree rotation about x, ``(x, y, z) -> (x, -z, y)`` and
  ``(qx, qy, qz, qw) -> (qx, -qz, qy, qw)``; with ``up_axis='z'`` the values pass through.
  Setpoints go back the inverse way when the Gumstix expects them in Motive's frame.
* :class:`VelocityEstimator`: a finite difference of consecutive poses through a first-order
  low-pass filter; the twist is expressed in the body (child) frame, as nav_msgs/Odometry and
  REP 105 want it.
* :func:`frame_latency_s` and :func:`capture_time_s`: the capture time of a frame is its receive
  time minus the latency Motive reports (camera mid-exposure to transmit, NatNet >= 3.0).
* :class:`BodyTracker`: the per-body state machine. A body is publishable while it is tracked;
  an untracked flag, a missing or invalid body, or no frame for ``timeout_s`` makes it LOST,
  with the last valid sample kept; it recovers by itself after ``recovery_frames`` good frames.
* :class:`ArenaBox` and :class:`SetpointGovernor`: what goes to the Gumstix on each link tick:
  the controller's setpoint clamped to the box, or a latched hold of the last valid position
  when the mocap is lost or the setpoints stopped.
* :data:`PARAMETERS` (every ROS parameter with its default, unit and range) and
  :class:`DriverConfig`, the node's validated parameters (:func:`config_from_parameters`).
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
import enum
import math
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    'ArenaBox',
    'BodySample',
    'BodyTracker',
    'Command',
    'CommandMode',
    'DriverConfig',
    'GUMSTIX_FRAMES',
    'GUMSTIX_ROLES',
    'LossReason',
    'SetpointGovernor',
    'TrackEvent',
    'TrackState',
    'UP_AXES',
    'VelocityEstimator',
    'body_sample_from_motive',
    'capture_time_s',
    'enu_to_motive_position',
    'frame_latency_s',
    'motive_to_enu_position',
    'motive_to_enu_quaternion',
    'PARAMETERS',
    'PARAMETER_NAMES',
    'ParamSpec',
    'config_from_parameters',
    'placeholder_in',
    'quaternion_to_matrix',
    'setpoint_to_gumstix_frame',
    'yaw_from_quaternion',
]

UP_AXES = ('y', 'z')
GUMSTIX_ROLES = ('client', 'server')
GUMSTIX_FRAMES = ('world', 'motive')

# Marks a value of config/lab.yaml that a lab must replace; the node refuses to start with it.
PLACEHOLDER_MARKERS = ('PLACEHOLDER', '<', '>')

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------

def _check_up_axis(up_axis: str) -> None:
    if up_axis not in UP_AXES:
        raise ValueError(f'up_axis must be one of {list(UP_AXES)}; got {up_axis!r}')


def motive_to_enu_position(position: Sequence[float], up_axis: str) -> Vec3:
    """
    Convert a position from Motive's streamed frame to ENU (``world``).

    Parameters
    ----------
    position
        (x, y, z) [m] in Motive's world frame as streamed.
    up_axis
        ``'y'``: Motive streams Y-up, converted by ``(x, y, z) -> (x, -z, y)``;
        ``'z'``: Motive streams Z-up, passed through.

    Returns
    -------
    tuple[float, float, float]
        (x, y, z) [m] in ENU.

    """
    _check_up_axis(up_axis)
    x, y, z = (float(v) for v in position)
    if up_axis == 'y':
        return (x, -z, y)
    return (x, y, z)


def motive_to_enu_quaternion(quaternion_xyzw: Sequence[float], up_axis: str) -> Quat:
    """
    Convert an orientation from Motive's frame to ENU by conjugation with the axis rotation.

    Parameters
    ----------
    quaternion_xyzw
        (qx, qy, qz, qw) in Motive's frame as streamed.
    up_axis
        ``'y'``: ``(qx, qy, qz, qw) -> (qx, -qz, qy, qw)``; ``'z'``: passed through.

    Returns
    -------
    tuple[float, float, float, float]
        (qx, qy, qz, qw) in ENU, normalised, with qw >= 0 (the same rotation).

    """
    _check_up_axis(up_axis)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    if up_axis == 'y':
        qx, qy, qz = qx, -qz, qy
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not math.isfinite(norm) or norm == 0.0:
        raise ValueError(f'quaternion must be finite and non-zero; got {tuple(quaternion_xyzw)}')
    sign = -1.0 if qw < 0.0 else 1.0
    s = sign / norm
    return (qx * s, qy * s, qz * s, qw * s)


def enu_to_motive_position(position: Sequence[float], up_axis: str) -> Vec3:
    """
    Convert an ENU position [m] to Motive's streamed frame (inverse of the up-axis mapping).

    With ``up_axis='y'``: ``(X, Y, Z) -> (X, Z, -Y)``; with ``'z'``: passed through.
    """
    _check_up_axis(up_axis)
    x, y, z = (float(v) for v in position)
    if up_axis == 'y':
        return (x, z, -y)
    return (x, y, z)


def setpoint_to_gumstix_frame(position_world: Sequence[float], gumstix_frame: str,
                              up_axis: str) -> Vec3:
    """
    Express a ``world`` (ENU) point [m] in the frame the Gumstix expects.

    Parameters
    ----------
    position_world
        (x, y, z) [m] in ``world``.
    gumstix_frame
        ``'world'``: unchanged; ``'motive'``: Motive's streamed frame (depends on ``up_axis``).
    up_axis
        Motive's streaming up axis, ``'y'`` or ``'z'``.

    Returns
    -------
    tuple[float, float, float]
        The point [m] in ``gumstix_frame``.

    """
    if gumstix_frame not in GUMSTIX_FRAMES:
        raise ValueError(f'gumstix_frame must be one of {list(GUMSTIX_FRAMES)}; '
                         f'got {gumstix_frame!r}')
    if gumstix_frame == 'motive':
        return enu_to_motive_position(position_world, up_axis)
    _check_up_axis(up_axis)
    x, y, z = (float(v) for v in position_world)
    return (x, y, z)


def quaternion_to_matrix(quaternion_xyzw: Sequence[float]) -> npt.NDArray[np.float64]:
    """
    Return the 3x3 rotation matrix (body to world) of a unit quaternion (x, y, z, w).

    The quaternion is normalised first; the result has shape (3, 3), dtype float64.
    """
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ], dtype=np.float64)


def yaw_from_quaternion(quaternion_xyzw: Sequence[float]) -> float:
    """Return the yaw [rad] (rotation about +z, ENU) of a quaternion (x, y, z, w), in [-pi, pi]."""
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


# ---------------------------------------------------------------------------------------------
# Samples, latency and capture time
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BodySample:
    """
    One valid pose of a rigid body, already in ENU.

    ``capture_time_s`` is on the node's stamping clock [s] (receive time minus latency);
    ``motive_time_s`` is Motive's own frame timestamp [s] (None before NatNet 2.6), used for
    the finite-difference intervals because it does not carry the network jitter.
    """

    capture_time_s: float
    position_m: Vec3
    quaternion_xyzw: Quat
    mean_error_m: float = math.nan
    motive_time_s: float | None = None
    frame_number: int | None = None


def body_sample_from_motive(position: Sequence[float], quaternion_xyzw: Sequence[float],
                            up_axis: str, capture_time_s: float, *,
                            mean_error_m: float = math.nan,
                            motive_time_s: float | None = None,
                            frame_number: int | None = None) -> BodySample | None:
    """
    Build a :class:`BodySample` in ENU from a streamed pose, or None when the pose is invalid.

    A pose is invalid when a coordinate is not finite or the quaternion norm is not within
    0.9 and 1.1 (Motive streams unit quaternions; anything else is a corrupted body).
    """
    values = [float(v) for v in position] + [float(v) for v in quaternion_xyzw]
    if len(values) != 7 or not all(math.isfinite(v) for v in values):
        return None
    norm = math.sqrt(sum(v * v for v in values[3:]))
    if not 0.9 <= norm <= 1.1:
        return None
    if not math.isfinite(capture_time_s):
        return None
    if motive_time_s is not None and not math.isfinite(motive_time_s):
        motive_time_s = None
    return BodySample(capture_time_s=float(capture_time_s),
                      position_m=motive_to_enu_position(values[:3], up_axis),
                      quaternion_xyzw=motive_to_enu_quaternion(values[3:], up_axis),
                      mean_error_m=float(mean_error_m), motive_time_s=motive_time_s,
                      frame_number=frame_number)


def frame_latency_s(frame: Any, hires_clock_hz: int | None) -> float | None:
    """
    Return the latency Motive reports for a frame [s]: camera mid-exposure to transmit.

    Parameters
    ----------
    frame
        A :class:`qball_driver.natnet.FrameOfData` (anything with ``system_latency_s``).
    hires_clock_hz
        The high-resolution clock frequency of SERVERINFO (NatNet >= 3.0), or None.

    Returns
    -------
    float | None
        The latency [s], or None when the stream does not report it. The 2.x ``latency``
        float is not used: the captures show it holding a timestamp on several Motive versions.

    """
    getter = getattr(frame, 'system_latency_s', None)
    if getter is None:
        return None
    latency = getter(hires_clock_hz)
    if latency is None or not math.isfinite(latency) or latency < 0.0:
        return None
    return float(latency)


def capture_time_s(receive_time_s: float, latency_s: float | None,
                   max_latency_s: float) -> tuple[float, bool]:
    """
    Return the capture time [s] of a frame and whether the reported latency was used.

    The capture time is ``receive_time_s - latency_s`` when the latency is known, finite and
    within ``[0, max_latency_s]``; otherwise the receive time itself (the latency is then
    implausible or absent, and the caller may count it).
    """
    if latency_s is None or not math.isfinite(latency_s) or not 0.0 <= latency_s <= max_latency_s:
        return float(receive_time_s), False
    return float(receive_time_s) - float(latency_s), True


# ---------------------------------------------------------------------------------------------
# Velocity
# ---------------------------------------------------------------------------------------------

class VelocityEstimator:
    """
    Estimate the twist of a body by a low-pass-filtered finite difference of its poses.

    Each new sample gives a raw difference ``(p_k - p_{k-1}) / dt`` (world frame) and a raw
    body rate ``2 log(q_{k-1}^* q_k) / dt``; both pass through a first-order filter
    ``v += a (v_raw - v)`` with ``a = dt / (time_constant_s + dt)``. The interval ``dt`` comes
    from Motive's frame timestamps when both samples carry one, else from the capture times.
    After a reset (first sample, a gap longer than ``max_gap_s``, or a non-increasing time) the
    twist is zero until the next sample, which seeds the filter with its raw value.

    Parameters
    ----------
    time_constant_s
        Filter time constant [s], >= 0 (0: no filtering).
    max_gap_s
        Longest interval [s] between samples that is differenced; a longer gap resets.

    """

    def __init__(self, time_constant_s: float = 0.05, max_gap_s: float = 0.25) -> None:
        if not math.isfinite(time_constant_s) or time_constant_s < 0.0:
            raise ValueError(f'time_constant_s must be finite and >= 0; got {time_constant_s}')
        if not math.isfinite(max_gap_s) or max_gap_s <= 0.0:
            raise ValueError(f'max_gap_s must be finite and > 0; got {max_gap_s}')
        self._tau_s = float(time_constant_s)
        self._max_gap_s = float(max_gap_s)
        self._last: BodySample | None = None
        self._v_world = np.zeros(3)
        self._w_body = np.zeros(3)
        self._seeded = False

    def reset(self) -> None:
        """Forget the history (call it when the body was lost)."""
        self._last = None
        self._v_world = np.zeros(3)
        self._w_body = np.zeros(3)
        self._seeded = False

    def _interval_s(self, prev: BodySample, cur: BodySample) -> float:
        if prev.motive_time_s is not None and cur.motive_time_s is not None:
            dt = cur.motive_time_s - prev.motive_time_s
            if 0.0 < dt <= self._max_gap_s:
                return dt
        return cur.capture_time_s - prev.capture_time_s

    def update(self, sample: BodySample) -> tuple[npt.NDArray[np.float64],
                                                  npt.NDArray[np.float64]]:
        """
        Add a sample and return the twist in the body frame.

        Returns
        -------
        tuple[numpy.ndarray, numpy.ndarray]
            (linear [m/s], angular [rad/s]), each of shape (3,), in the body (child) frame.

        """
        prev = self._last
        self._last = sample
        dt = None if prev is None else self._interval_s(prev, sample)
        if prev is None or dt is None or not (0.0 < dt <= self._max_gap_s):
            self._v_world = np.zeros(3)
            self._w_body = np.zeros(3)
            self._seeded = False
            return self._body_twist(sample)
        v_raw = (np.asarray(sample.position_m) - np.asarray(prev.position_m)) / dt
        q_prev_conj = (-prev.quaternion_xyzw[0], -prev.quaternion_xyzw[1],
                       -prev.quaternion_xyzw[2], prev.quaternion_xyzw[3])
        dq = _quat_mul(q_prev_conj, sample.quaternion_xyzw)
        if dq[3] < 0.0:
            dq = (-dq[0], -dq[1], -dq[2], -dq[3])
        vec = np.asarray(dq[:3])
        s = float(np.linalg.norm(vec))
        if s < 1e-12:
            w_raw = 2.0 * vec / dt
        else:
            w_raw = (2.0 * math.atan2(s, dq[3]) / dt) * vec / s
        if not self._seeded:
            self._v_world = v_raw
            self._w_body = w_raw
            self._seeded = True
        else:
            a = dt / (self._tau_s + dt)
            self._v_world = self._v_world + a * (v_raw - self._v_world)
            self._w_body = self._w_body + a * (w_raw - self._w_body)
        return self._body_twist(sample)

    def _body_twist(self, sample: BodySample) -> tuple[npt.NDArray[np.float64],
                                                       npt.NDArray[np.float64]]:
        rot = quaternion_to_matrix(sample.quaternion_xyzw)
        return rot.T @ self._v_world, self._w_body.copy()

    @property
    def velocity_world_mps(self) -> npt.NDArray[np.float64]:
        """Return the filtered velocity in the world frame [m/s], shape (3,)."""
        return self._v_world.copy()


# ---------------------------------------------------------------------------------------------
# Tracking state machine
# ---------------------------------------------------------------------------------------------

class TrackState(enum.Enum):
    """Tracking state of one rigid body."""

    WAITING = 'waiting'   # never had a valid pose yet
    TRACKED = 'tracked'
    LOST = 'lost'


class LossReason(enum.Enum):
    """Why a body is not (or no longer) publishable."""

    NONE = 'none'
    UNTRACKED = 'untracked'   # Motive's tracking-valid flag is 0
    ABSENT = 'absent'         # the frame does not carry the body
    INVALID = 'invalid'       # non-finite position or a non-unit quaternion
    TIMEOUT = 'timeout'       # no valid frame for timeout_s


@dataclass(frozen=True)
class TrackEvent:
    """A state change of a :class:`BodyTracker` (for logging and counters)."""

    kind: str                 # 'acquired', 'lost' or 'recovered'
    reason: LossReason = LossReason.NONE
    lost_for_s: float = 0.0   # time spent LOST, for 'recovered'


class BodyTracker:
    """
    Decide frame by frame whether one rigid body's odometry may be published.

    Times passed to :meth:`on_frame` and :meth:`on_tick` are on a monotonic clock [s] (the
    receive time of the frame, the node's steady clock), never the stamping clock.

    Parameters
    ----------
    timeout_s
        A body with no valid frame for longer than this [s] is LOST (reason TIMEOUT).
    recovery_frames
        Consecutive valid frames needed to leave LOST (and WAITING), >= 1.

    """

    def __init__(self, timeout_s: float, recovery_frames: int = 1) -> None:
        if not math.isfinite(timeout_s) or timeout_s <= 0.0:
            raise ValueError(f'timeout_s must be finite and > 0; got {timeout_s}')
        if int(recovery_frames) < 1:
            raise ValueError(f'recovery_frames must be >= 1; got {recovery_frames}')
        self._timeout_s = float(timeout_s)
        self._recovery_frames = int(recovery_frames)
        self.state = TrackState.WAITING
        self.reason = LossReason.NONE
        self.last_valid: BodySample | None = None
        self._last_valid_mono_s: float | None = None
        self._lost_since_mono_s: float | None = None
        self._good_streak = 0
        self.counts: dict[str, int] = {'untracked': 0, 'absent': 0, 'invalid': 0, 'timeout': 0,
                                       'recovered': 0, 'frames_valid': 0,
                                       'frames_not_valid': 0}

    @property
    def publishable(self) -> bool:
        """Return True while the body is tracked (its odometry may be published)."""
        return self.state is TrackState.TRACKED

    def age_s(self, now_mono_s: float) -> float:
        """Return the time since the last valid frame [s] (inf before the first one)."""
        if self._last_valid_mono_s is None:
            return math.inf
        return now_mono_s - self._last_valid_mono_s

    def _lose(self, now_mono_s: float, reason: LossReason) -> TrackEvent | None:
        self._good_streak = 0
        if self.state is TrackState.LOST:
            return None
        if self.state is TrackState.WAITING:
            # Never had a fix: nothing to stop; remember why for the log.
            self.reason = reason
            return None
        self.state = TrackState.LOST
        self.reason = reason
        self._lost_since_mono_s = now_mono_s
        self.counts[reason.value] += 1
        return TrackEvent('lost', reason)

    def on_frame(self, now_mono_s: float, sample: BodySample | None, present: bool,
                 tracking_valid: bool) -> TrackEvent | None:
        """
        Feed one frame of data; return the state change it caused, if any.

        Parameters
        ----------
        now_mono_s
            Receive time of the frame on a monotonic clock [s].
        sample
            The body's pose in ENU, or None when it is absent or invalid.
        present
            Whether the frame carried the body at all.
        tracking_valid
            Motive's tracking-valid flag of the body (True before NatNet 2.6).

        """
        if not present:
            self.counts['frames_not_valid'] += 1
            return self._lose(now_mono_s, LossReason.ABSENT)
        if not tracking_valid:
            self.counts['frames_not_valid'] += 1
            return self._lose(now_mono_s, LossReason.UNTRACKED)
        if sample is None:
            self.counts['frames_not_valid'] += 1
            return self._lose(now_mono_s, LossReason.INVALID)
        self.counts['frames_valid'] += 1
        self.last_valid = sample
        self._last_valid_mono_s = now_mono_s
        if self.state is TrackState.TRACKED:
            return None
        self._good_streak += 1
        if self._good_streak < self._recovery_frames:
            return None
        self._good_streak = 0
        if self.state is TrackState.WAITING:
            self.state = TrackState.TRACKED
            self.reason = LossReason.NONE
            return TrackEvent('acquired')
        lost_for = max(0.0, now_mono_s - (self._lost_since_mono_s or now_mono_s))
        self.state = TrackState.TRACKED
        self.reason = LossReason.NONE
        self._lost_since_mono_s = None
        self.counts['recovered'] += 1
        return TrackEvent('recovered', lost_for_s=lost_for)

    def on_tick(self, now_mono_s: float) -> TrackEvent | None:
        """Check the timeout at ``now_mono_s`` [s, monotonic]; return the state change, if any."""
        if self.state is TrackState.TRACKED and self.age_s(now_mono_s) > self._timeout_s:
            return self._lose(now_mono_s, LossReason.TIMEOUT)
        return None


# ---------------------------------------------------------------------------------------------
# Setpoints
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ArenaBox:
    """An axis-aligned box in ``world`` [m] that every setpoint sent to a Gumstix stays inside."""

    x_m: tuple[float, float]
    y_m: tuple[float, float]
    z_m: tuple[float, float]

    def __post_init__(self) -> None:
        for name, (lo, hi) in (('x_m', self.x_m), ('y_m', self.y_m), ('z_m', self.z_m)):
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
                raise ValueError(f'arena {name} must be finite with min < max; got {[lo, hi]}')

    def clamp(self, point: Sequence[float]) -> tuple[Vec3, bool]:
        """Return the point [m] clamped into the box and whether it had to be clamped."""
        out = []
        for v, (lo, hi) in zip(point, (self.x_m, self.y_m, self.z_m)):
            out.append(min(max(float(v), lo), hi))
        clamped = any(o != float(v) for o, v in zip(out, point))
        return (out[0], out[1], out[2]), clamped

    def intersect(self, other: 'ArenaBox') -> 'ArenaBox':
        """Return the intersection of two boxes (ValueError when it is empty)."""
        def _cut(a: tuple[float, float], b: tuple[float, float]) -> tuple[float, float]:
            return (max(a[0], b[0]), min(a[1], b[1]))
        return ArenaBox(_cut(self.x_m, other.x_m), _cut(self.y_m, other.y_m),
                        _cut(self.z_m, other.z_m))


class CommandMode(enum.Enum):
    """What a Gumstix link tick sends."""

    NONE = 'none'               # nothing yet: no valid pose of the vehicle ever
    TRACK = 'track'             # the controller's setpoint (clamped)
    HOLD_MOCAP = 'hold_mocap'   # hold the last valid position: the body is lost
    HOLD_SETPOINT = 'hold_setpoint'  # hold: no (fresh) setpoint from the controller


@dataclass(frozen=True)
class Command:
    """One link tick's command: the mode and the point [m, world] (None for NONE)."""

    mode: CommandMode
    position_m: Vec3 | None
    clamped: bool = False


class SetpointGovernor:
    """
    Turn the newest setpoint and the body's tracking state into the Gumstix command.

    * body LOST: hold the last valid position (latched when the hold starts);
    * body TRACKED and a setpoint newer than ``setpoint_timeout_s``: the setpoint, clamped
      into ``box`` (:meth:`set_setpoint` counts the clamped ones);
    * body TRACKED, no fresh setpoint: hold, latched at the body's position at that moment;
    * never tracked: nothing.

    Times are on a monotonic clock [s].
    """

    def __init__(self, box: ArenaBox, setpoint_timeout_s: float) -> None:
        if not math.isfinite(setpoint_timeout_s) or setpoint_timeout_s <= 0.0:
            raise ValueError(f'setpoint_timeout_s must be finite and > 0; '
                             f'got {setpoint_timeout_s}')
        self.box = box
        self.setpoint_timeout_s = float(setpoint_timeout_s)
        self.clamped_count = 0
        self.rejected_count = 0
        self._setpoint: Vec3 | None = None
        self._setpoint_mono_s = -math.inf
        self._hold: Vec3 | None = None
        self._mode = CommandMode.NONE

    def set_setpoint(self, point: Sequence[float], now_mono_s: float) -> tuple[bool, bool]:
        """
        Store a controller setpoint [m, world]; return (accepted, clamped).

        A non-finite point is rejected (counted in ``rejected_count``); a point outside the box
        is clamped into it (counted in ``clamped_count``).
        """
        values = [float(v) for v in point]
        if len(values) != 3 or not all(math.isfinite(v) for v in values):
            self.rejected_count += 1
            return False, False
        clamped_point, clamped = self.box.clamp(values)
        if clamped:
            self.clamped_count += 1
        self._setpoint = clamped_point
        self._setpoint_mono_s = float(now_mono_s)
        return True, clamped

    @property
    def mode(self) -> CommandMode:
        """Return the mode of the last :meth:`command`."""
        return self._mode

    def command(self, tracker: BodyTracker, now_mono_s: float) -> Command:
        """Return what to send now to the Gumstix."""
        last = tracker.last_valid
        if tracker.state is TrackState.WAITING or last is None:
            self._mode, self._hold = CommandMode.NONE, None
            return Command(CommandMode.NONE, None)
        if tracker.state is TrackState.LOST:
            mode = CommandMode.HOLD_MOCAP
        elif (self._setpoint is None
              or now_mono_s - self._setpoint_mono_s > self.setpoint_timeout_s):
            mode = CommandMode.HOLD_SETPOINT
        else:
            self._mode, self._hold = CommandMode.TRACK, None
            return Command(CommandMode.TRACK, self._setpoint)
        if mode is not self._mode or self._hold is None:
            self._hold, clamped = self.box.clamp(last.position_m)
            if clamped:
                self.clamped_count += 1
        self._mode = mode
        return Command(mode, self._hold)


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------

def placeholder_in(value: str) -> bool:
    """Return True when a configured string still holds a placeholder of config/lab.yaml."""
    return any(marker in value for marker in PLACEHOLDER_MARKERS)


@dataclass(frozen=True)
class ParamSpec:
    """
    One ROS parameter of the node: name, default, description (with the unit) and range.

    ``default`` None declares a typed parameter without a value (an integer array that is empty
    by default). ``low``/``high`` bound numbers; ``choices`` lists the allowed strings. The node
    turns these into ParameterDescriptors; the YAML test checks config files against them.
    """

    name: str
    default: bool | int | float | str | None
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()


_PORT = (1.0, 65535.0)
_INDEX = (-1.0, 1023.0)

PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('uav_id', 1, 'UAV number i (from 1): topics uav<i>/odom, uav<i>/setpoint [-]',
              1, 255),
    ParamSpec('scenario_file', '', 'Scenario YAML; when set, setpoints are also clamped to its '
              'setpoint_box [path, empty: arena box only]'),
    ParamSpec('lockstep', True, 'Common node parameter; unused by the driver, which runs on '
              'wall time only [bool]'),
    ParamSpec('natnet_server_address', '127.0.0.1', 'Address of the Motive PC (NatNet '
              'server) [IPv4]'),
    ParamSpec('natnet_command_port', 1510, 'Motive command port [UDP port]', *_PORT),
    ParamSpec('natnet_data_port', 1511, 'Motive data port (multicast only) [UDP port]', *_PORT),
    ParamSpec('natnet_multicast_group', '', 'Multicast group of the data stream; empty: '
              'unicast on the command socket [IPv4 or empty]'),
    ParamSpec('natnet_local_address', '', 'Local interface address for NatNet (multicast join '
              'and command socket bind); empty: any [IPv4 or empty]'),
    ParamSpec('natnet_keepalive_period_s', 2.0, 'Unicast keep-alive period [s]', 0.1, 60.0),
    ParamSpec('natnet_connect_retry_s', 0.5, 'Period of NAT_CONNECT retries while the stream '
              'is down [s]', 0.05, 60.0),
    ParamSpec('rigid_body_id', -1, 'Motive rigid body id of this UAV; -1: same as uav_id [-]',
              -1, 2147483647),
    ParamSpec('up_axis', 'y', "Motive's streaming up axis: y (Motive default, converted to "
              'ENU by (x, -z, y)) or z (passed through) [-]', choices=UP_AXES),
    ParamSpec('mocap_timeout_s', 0.2, 'No valid frame of the body for this long: stop odom '
              'and hold [s]', 0.01, 10.0),
    ParamSpec('recovery_frames', 3, 'Consecutive valid frames needed to publish again after a '
              'loss [frames]', 1, 1000),
    ParamSpec('max_latency_s', 0.1, 'Largest Motive-reported latency trusted for capture-time '
              'stamps; larger or unknown: stamp with the receive time [s]', 0.0001, 1.0),
    ParamSpec('velocity_time_constant_s', 0.03, 'Time constant of the low-pass filter of the '
              'finite-difference twist [s]', 0.0, 2.0),
    ParamSpec('velocity_max_gap_s', 0.1, 'Frames further apart than this are not differenced '
              '(the filter restarts) [s]', 0.001, 5.0),
    ParamSpec('target_rigid_body_ids', None, 'Rigid body ids published as targets: the k-th '
              'id becomes /target<k>/odom [-, empty by default]', 0, 2147483647),
    ParamSpec('gumstix_uri', '', 'QUARC stream URI of the Gumstix link, tcpip://host:port or '
              'udp://host:port; no default: the driver refuses to start without it [URI]'),
    ParamSpec('gumstix_role', 'client', 'client: connect to gumstix_uri; server: listen '
              'on it [-]', choices=GUMSTIX_ROLES),
    ParamSpec('gumstix_frame', 'world', 'Frame of the setpoints sent to the Gumstix: world '
              "(ENU) or motive (Motive's streamed frame, by up_axis) [-]",
              choices=GUMSTIX_FRAMES),
    ParamSpec('setpoint_rate_hz', 50.0, 'Rate of the setpoint messages sent to the Gumstix '
              '[Hz]', 1.0, 500.0),
    ParamSpec('setpoint_timeout_s', 0.5, 'No setpoint from the controller for this long: hold '
              'the current position [s]', 0.01, 60.0),
    ParamSpec('yaw_setpoint_rad', 0.0, 'Heading setpoint sent to the Gumstix (about the up '
              'axis) [rad]', -math.pi, math.pi),
    ParamSpec('arena_x_min_m', -2.5, 'Arena box: smallest setpoint x [m, world]', -1000.0,
              1000.0),
    ParamSpec('arena_x_max_m', 2.5, 'Arena box: largest setpoint x [m, world]', -1000.0,
              1000.0),
    ParamSpec('arena_y_min_m', -1.5, 'Arena box: smallest setpoint y [m, world]', -1000.0,
              1000.0),
    ParamSpec('arena_y_max_m', 1.5, 'Arena box: largest setpoint y [m, world]', -1000.0,
              1000.0),
    ParamSpec('arena_z_min_m', 0.0, 'Arena box: smallest setpoint z [m, world]', -100.0,
              100.0),
    ParamSpec('arena_z_max_m', 2.8, 'Arena box: largest setpoint z [m, world]', -100.0,
              100.0),
    ParamSpec('gumstix_n_doubles', 8, 'Length of one setpoint message [float64 values]', 3,
              1024),
    ParamSpec('gumstix_x_index', 0, 'Index of X_d in the message [-]', 0, 1023),
    ParamSpec('gumstix_y_index', 1, 'Index of Y_d in the message [-]', 0, 1023),
    ParamSpec('gumstix_z_index', 2, 'Index of Z_d in the message [-]', 0, 1023),
    ParamSpec('gumstix_yaw_index', 3, 'Index of the yaw setpoint; -1: not sent [-]', *_INDEX),
    ParamSpec('gumstix_heartbeat_index', 4, 'Index of the sequence number (heartbeat); -1: not '
              'sent [-]', *_INDEX),
    ParamSpec('gumstix_measured_x_index', -1, 'Index of the measured x (a Gumstix that takes '
              'its pose from the ground station); -1: not sent [-]', *_INDEX),
    ParamSpec('gumstix_measured_y_index', -1, 'Index of the measured y; -1: not sent [-]',
              *_INDEX),
    ParamSpec('gumstix_measured_z_index', -1, 'Index of the measured z; -1: not sent [-]',
              *_INDEX),
    ParamSpec('gumstix_measured_yaw_index', -1, 'Index of the measured yaw; -1: not sent [-]',
              *_INDEX),
    ParamSpec('gumstix_stop_index', -1, 'Index of the stop flag; -1: no flag [-]', *_INDEX),
    ParamSpec('gumstix_stop_value', 1.0, 'Value of the stop flag in the stop command [-]',
              -1e6, 1e6),
    ParamSpec('gumstix_stop_z_m', -1.0, 'Z_d of the stop command (e.g. 0.0 to land); -1.0: '
              'keep the last Z_d [m]', -1.0, 100.0),
    ParamSpec('gumstix_fill_value', 0.0, 'Value of the unused message elements [-]', -1e6,
              1e6),
    ParamSpec('gumstix_connect_timeout_s', 1.0, 'Timeout of one TCP connect [s]', 0.01, 60.0),
    ParamSpec('gumstix_backoff_initial_s', 0.1, 'First reconnect delay; doubles on each '
              'failure [s]', 0.01, 60.0),
    ParamSpec('gumstix_backoff_max_s', 1.0, 'Longest reconnect delay [s]', 0.01, 600.0),
)

PARAMETER_NAMES = frozenset(p.name for p in PARAMETERS)


@dataclass(frozen=True)
class DriverConfig:
    """
    Validated parameters of one ``qball_driver`` (built from its ROS parameters).

    Units are in the names; :data:`PARAMETERS` holds each meaning. ``layout`` is a
    :class:`qball_driver.gumstix.GumstixLayout` (validated there).
    """

    uav_id: int
    natnet_server_address: str
    natnet_command_port: int
    natnet_data_port: int
    natnet_multicast_group: str
    natnet_local_address: str
    natnet_keepalive_period_s: float
    natnet_connect_retry_s: float
    rigid_body_id: int
    up_axis: str
    mocap_timeout_s: float
    recovery_frames: int
    max_latency_s: float
    velocity_time_constant_s: float
    velocity_max_gap_s: float
    gumstix_uri: str
    gumstix_role: str
    gumstix_frame: str
    setpoint_rate_hz: float
    setpoint_timeout_s: float
    yaw_setpoint_rad: float
    box: ArenaBox
    layout: Any
    gumstix_connect_timeout_s: float
    gumstix_backoff_initial_s: float
    gumstix_backoff_max_s: float
    target_rigid_body_ids: tuple[int, ...] = ()
    scenario_file: str = ''

    def __post_init__(self) -> None:
        if self.uav_id < 1:
            raise ValueError(f'uav_id must be >= 1; got {self.uav_id}')
        if not self.natnet_server_address:
            raise ValueError('natnet_server_address must be set (the address of the Motive PC)')
        if placeholder_in(self.natnet_server_address):
            raise ValueError(f'natnet_server_address holds a placeholder '
                             f'({self.natnet_server_address!r}): set the address of the Motive PC')
        for name in ('natnet_command_port', 'natnet_data_port'):
            port = getattr(self, name)
            if not 1 <= port <= 65535:
                raise ValueError(f'{name} must be in [1, 65535]; got {port}')
        if self.rigid_body_id < 0:
            raise ValueError(f'rigid_body_id must be >= 0; got {self.rigid_body_id}')
        _check_up_axis(self.up_axis)
        if not self.gumstix_uri:
            raise ValueError('gumstix_uri is not set: give the Gumstix link URI, e.g. '
                             'tcpip://<gumstix-address>:18000 (no default on purpose)')
        if placeholder_in(self.gumstix_uri):
            raise ValueError(f'gumstix_uri holds a placeholder ({self.gumstix_uri!r}): '
                             'set the address of the Gumstix')
        if self.gumstix_role not in GUMSTIX_ROLES:
            raise ValueError(f'gumstix_role must be one of {list(GUMSTIX_ROLES)}; '
                             f'got {self.gumstix_role!r}')
        if self.gumstix_frame not in GUMSTIX_FRAMES:
            raise ValueError(f'gumstix_frame must be one of {list(GUMSTIX_FRAMES)}; '
                             f'got {self.gumstix_frame!r}')
        for name in ('mocap_timeout_s', 'max_latency_s', 'setpoint_rate_hz',
                     'setpoint_timeout_s', 'velocity_max_gap_s', 'natnet_keepalive_period_s',
                     'natnet_connect_retry_s'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f'{name} must be finite and > 0; got {value}')
        if not math.isfinite(self.velocity_time_constant_s) or self.velocity_time_constant_s < 0:
            raise ValueError(f'velocity_time_constant_s must be finite and >= 0; '
                             f'got {self.velocity_time_constant_s}')
        if self.recovery_frames < 1:
            raise ValueError(f'recovery_frames must be >= 1; got {self.recovery_frames}')
        if any(t < 0 for t in self.target_rigid_body_ids):
            raise ValueError(f'target_rigid_body_ids must be >= 0; '
                             f'got {list(self.target_rigid_body_ids)}')
        if len(set(self.target_rigid_body_ids)) != len(self.target_rigid_body_ids):
            raise ValueError(f'target_rigid_body_ids must be distinct; '
                             f'got {list(self.target_rigid_body_ids)}')
        if self.rigid_body_id in self.target_rigid_body_ids:
            raise ValueError(f'rigid_body_id {self.rigid_body_id} is also in '
                             f'target_rigid_body_ids {list(self.target_rigid_body_ids)}')
        if not math.isfinite(self.yaw_setpoint_rad):
            raise ValueError(f'yaw_setpoint_rad must be finite; got {self.yaw_setpoint_rad}')

    @property
    def child_frame_id(self) -> str:
        """Return the odometry child frame of this UAV (``uav<i>/base_link``)."""
        return f'uav{self.uav_id}/base_link'


def _index(value: int) -> int | None:
    return None if int(value) < 0 else int(value)


def config_from_parameters(values: Mapping[str, Any],
                           setpoint_box: ArenaBox | None = None) -> DriverConfig:
    """
    Build and validate a :class:`DriverConfig` from parameter values keyed by name.

    Parameters
    ----------
    values
        Every name of :data:`PARAMETERS` with its value (``target_rigid_body_ids`` may be None).
    setpoint_box
        The scenario's setpoint box [m, world], intersected with the arena box when given.

    Raises
    ------
    ValueError
        With a message naming the parameter, on any invalid value.

    """
    from qball_driver.gumstix import GumstixLayout  # pure: sockets only, no rclpy

    missing = sorted(PARAMETER_NAMES - set(values))
    if missing:
        raise ValueError(f'missing parameters: {missing}')
    box = ArenaBox((float(values['arena_x_min_m']), float(values['arena_x_max_m'])),
                   (float(values['arena_y_min_m']), float(values['arena_y_max_m'])),
                   (float(values['arena_z_min_m']), float(values['arena_z_max_m'])))
    if setpoint_box is not None:
        try:
            box = box.intersect(setpoint_box)
        except ValueError:
            raise ValueError(f'the arena box {box} and the scenario setpoint box '
                             f'{setpoint_box} do not overlap') from None
    stop_z = float(values['gumstix_stop_z_m'])
    layout = GumstixLayout(
        n_doubles=int(values['gumstix_n_doubles']), x_index=int(values['gumstix_x_index']),
        y_index=int(values['gumstix_y_index']), z_index=int(values['gumstix_z_index']),
        yaw_index=_index(values['gumstix_yaw_index']),
        heartbeat_index=_index(values['gumstix_heartbeat_index']),
        measured_x_index=_index(values['gumstix_measured_x_index']),
        measured_y_index=_index(values['gumstix_measured_y_index']),
        measured_z_index=_index(values['gumstix_measured_z_index']),
        measured_yaw_index=_index(values['gumstix_measured_yaw_index']),
        stop_index=_index(values['gumstix_stop_index']),
        stop_value=float(values['gumstix_stop_value']),
        stop_z_m=None if stop_z < 0.0 else stop_z,
        fill_value=float(values['gumstix_fill_value']))
    uav_id = int(values['uav_id'])
    rigid_body_id = int(values['rigid_body_id'])
    targets = values['target_rigid_body_ids']
    return DriverConfig(
        uav_id=uav_id,
        natnet_server_address=str(values['natnet_server_address']).strip(),
        natnet_command_port=int(values['natnet_command_port']),
        natnet_data_port=int(values['natnet_data_port']),
        natnet_multicast_group=str(values['natnet_multicast_group']).strip(),
        natnet_local_address=str(values['natnet_local_address']).strip(),
        natnet_keepalive_period_s=float(values['natnet_keepalive_period_s']),
        natnet_connect_retry_s=float(values['natnet_connect_retry_s']),
        rigid_body_id=uav_id if rigid_body_id < 0 else rigid_body_id,
        up_axis=str(values['up_axis']),
        mocap_timeout_s=float(values['mocap_timeout_s']),
        recovery_frames=int(values['recovery_frames']),
        max_latency_s=float(values['max_latency_s']),
        velocity_time_constant_s=float(values['velocity_time_constant_s']),
        velocity_max_gap_s=float(values['velocity_max_gap_s']),
        gumstix_uri=str(values['gumstix_uri']).strip(),
        gumstix_role=str(values['gumstix_role']),
        gumstix_frame=str(values['gumstix_frame']),
        setpoint_rate_hz=float(values['setpoint_rate_hz']),
        setpoint_timeout_s=float(values['setpoint_timeout_s']),
        yaw_setpoint_rad=float(values['yaw_setpoint_rad']),
        box=box, layout=layout,
        gumstix_connect_timeout_s=float(values['gumstix_connect_timeout_s']),
        gumstix_backoff_initial_s=float(values['gumstix_backoff_initial_s']),
        gumstix_backoff_max_s=float(values['gumstix_backoff_max_s']),
        target_rigid_body_ids=tuple(int(t) for t in (targets or ())),
        scenario_file=str(values['scenario_file']))
