"""
ROS glue shared by every node of uav_tactics: QoS profiles, topic names and counters.

The QoS of every topic of CONTRACT.md is chosen here once, with its reason, so that publishers and
subscribers in all packages stay compatible. This module imports rclpy: it is glue, not core.
"""

from collections import Counter
from collections.abc import Iterable
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = [
    'CLOCK_QOS',
    'CONTROLLER_STATE_QOS',
    'DIAGNOSTICS_QOS',
    'DiagnosticCounters',
    'EMERGENCY_STOP_QOS',
    'MISSION_START_QOS',
    'ODOM_QOS',
    'SETPOINT_PUB_QOS',
    'SETPOINT_QOS',
    'SETPOINT_WRITER_DEPTH',
    'TACTIC_QOS',
    'TARGET_PACKETS_QOS',
    'odom_topic',
    'stamp_to_s',
    'target_odom_topic',
    'uav_namespace',
]

# Newest state only: a queued, older pose is useless to a controller, and best effort never blocks
# the mocap/sim publisher (CONTRACT: best effort, depth 1).
ODOM_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
# Every setpoint counts (the lockstep sim waits for it), only the newest matters (reliable, depth
# 1). The readers (sim, qball_driver) use this profile.
SETPOINT_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
# The controller's setpoint WRITER: the same profile with a deeper history (issue 6). A reliable
# KEEP_LAST(1) writer replaces a sample that a reader has not acknowledged yet, so a reader that
# is descheduled for a moment (the recorder on a loaded machine) never gets it: a swarm10 run kept
# 56% of its setpoints in the bag; with the recorder stopped (SIGSTOP) for 2 s, a depth-1 writer
# lost 58 of 262 setpoints, a depth-100 writer none. History depth is not part of QoS matching,
# so every reader stays compatible and keeps its own depth 1 (it still gets only the newest); a
# lagging reader can now repair the last SETPOINT_WRITER_DEPTH samples (2 s at 50 Hz). Volatile,
# so a late joiner still gets nothing old. The latched topics (tactic, controller_state) keep
# depth 1: a deeper transient-local writer would replay old samples to every late joiner.
SETPOINT_WRITER_DEPTH = 100
SETPOINT_PUB_QOS = QoSProfile(depth=SETPOINT_WRITER_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE,
                              history=HistoryPolicy.KEEP_LAST)
# A late joiner (restarted controller or decision node, recorder) must get the last decision at
# once.
TACTIC_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL,
                        history=HistoryPolicy.KEEP_LAST)
# Same reason: a restarted decision node re-latches from the controller's last state.
CONTROLLER_STATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                  history=HistoryPolicy.KEEP_LAST)
# A shared channel with several senders and relays: keep a burst of packets (depth 50).
TARGET_PACKETS_QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.VOLATILE,
                                history=HistoryPolicy.KEEP_LAST)
# Counters at 1 Hz from every node.
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
# Latched one-shot events: a node started later still sees them.
MISSION_START_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL,
                               history=HistoryPolicy.KEEP_LAST)
EMERGENCY_STOP_QOS = MISSION_START_QOS
# rclpy's own /clock subscription uses this profile (rclpy.qos.QoSProfile of TimeSource: depth 1,
# best effort); the sim publishes with it.
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


def uav_namespace(uav_id: int) -> str:
    """Return the namespace of UAV ``uav_id`` (``/uav1``)."""
    return f'/uav{int(uav_id)}'


def odom_topic(uav_id: int) -> str:
    """Return the absolute odometry topic of UAV ``uav_id``."""
    return f'{uav_namespace(uav_id)}/odom'


def target_odom_topic(target_id: int) -> str:
    """Return the absolute ground-truth odometry topic of target ``target_id``."""
    return f'/target{int(target_id)}/odom'


def stamp_to_s(stamp: object) -> float:
    """Convert a builtin_interfaces/Time to seconds [s]."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)  # type: ignore[attr-defined]


class DiagnosticCounters:
    """
    Count accepted, rejected (by cause), duplicate and out-of-range messages of one node.

    The node calls :meth:`accept`, :meth:`reject`, :meth:`duplicate` and :meth:`out_of_range`
    from its callbacks, and :meth:`publish` from a 1 Hz timer, which sends one DiagnosticStatus
    on /diagnostics (CONTRACT "Counters"). Keys: ``accepted/<topic>``,
    ``rejected/<topic>/<cause>``,
    ``duplicate/<topic>``, ``out_of_range/<topic>``, plus any extra values the node adds.
    """

    def __init__(self, node: Node, hardware_id: str = '') -> None:
        self._node = node
        self._name = node.get_fully_qualified_name()
        self._hardware_id = hardware_id
        self._counts: Counter[str] = Counter()
        self._values: dict[str, str] = {}
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)

    def accept(self, topic: str) -> None:
        """Count an accepted message on ``topic``."""
        self._counts[f'accepted/{topic}'] += 1

    def reject(self, topic: str, cause: str) -> None:
        """Count a rejected message on ``topic`` with a short ``cause`` (e.g. ``non_finite``)."""
        self._counts[f'rejected/{topic}/{cause}'] += 1

    def duplicate(self, topic: str) -> None:
        """Count a duplicate on ``topic`` (normal on a relayed channel, not a rejection)."""
        self._counts[f'duplicate/{topic}'] += 1

    def out_of_range(self, topic: str) -> None:
        """Count an out-of-range message on ``topic`` (normal, not a rejection)."""
        self._counts[f'out_of_range/{topic}'] += 1

    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to an arbitrary counter ``key``."""
        self._counts[key] += n

    def set_value(self, key: str, value: object) -> None:
        """Report an extra value (e.g. ``mode``) with the counters."""
        self._values[key] = str(value)

    def get(self, key: str) -> int:
        """Return the counter ``key`` (0 when never counted)."""
        return self._counts[key]

    def rejected_total(self) -> int:
        """Return the number of rejected messages over every topic and cause."""
        return sum(v for k, v in self._counts.items() if k.startswith('rejected/'))

    def items(self) -> Iterable[tuple[str, int]]:
        """Return the counters, sorted by key."""
        return sorted(self._counts.items())

    def publish(self, level: bytes = DiagnosticStatus.OK, message: str = '') -> None:
        """Publish the counters as one DiagnosticStatus on /diagnostics."""
        status = DiagnosticStatus()
        status.level = level
        status.name = self._name
        status.message = message or ('ok' if self.rejected_total() == 0 else 'rejections')
        status.hardware_id = self._hardware_id
        status.values = [KeyValue(key=k, value=str(v)) for k, v in self.items()]
        status.values += [KeyValue(key=k, value=v) for k, v in sorted(self._values.items())]
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [status]
        self._pub.publish(msg)


def finite(*values: float) -> bool:
    """Return True when every value is a finite number."""
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)
