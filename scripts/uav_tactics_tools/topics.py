"""
The topics of CONTRACT.md for one scenario: name, message type, QoS profile name.

Pure module: the QoS is named by the constant of ``uav_tactics_control.ros_common`` that its
publishers use (e.g. ``ODOM_QOS``), so the recorder can subscribe with the same profile and
store it as the offered QoS of the bag. No rclpy here.
"""

import dataclasses
from typing import Iterable

__all__ = ['TopicSpec', 'contract_topics', 'CUSTOM_TYPES']

# Message types of uav_tactics_msgs (registered in the rosbags typestore from the .msg files).
CUSTOM_TYPES = ('uav_tactics_msgs/msg/TacticDecision', 'uav_tactics_msgs/msg/ControllerState',
                'uav_tactics_msgs/msg/TargetPacket')


@dataclasses.dataclass(frozen=True)
class TopicSpec:
    """One topic: absolute name, ROS 2 type name (``pkg/msg/Type``) and QoS constant name."""

    name: str
    msgtype: str
    qos: str


def contract_topics(uav_ids: Iterable[int], target_ids: Iterable[int]) -> tuple[TopicSpec, ...]:
    """
    Return every topic of CONTRACT.md for the given UAVs and targets.

    Parameters
    ----------
    uav_ids
        Ids of the UAVs (from 1).
    target_ids
        Ids of the targets (from 1).

    Returns
    -------
    tuple of TopicSpec
        Per UAV odom, setpoint, tactic, controller_state; per target odom; then the shared
        topics (/target_packets, /diagnostics, /clock, /mission/start, /emergency_stop).

    """
    out: list[TopicSpec] = []
    for i in sorted({int(u) for u in uav_ids}):
        out += [TopicSpec(f'/uav{i}/odom', 'nav_msgs/msg/Odometry', 'ODOM_QOS'),
                TopicSpec(f'/uav{i}/setpoint', 'geometry_msgs/msg/PointStamped', 'SETPOINT_QOS'),
                TopicSpec(f'/uav{i}/tactic', 'uav_tactics_msgs/msg/TacticDecision', 'TACTIC_QOS'),
                TopicSpec(f'/uav{i}/controller_state', 'uav_tactics_msgs/msg/ControllerState',
                          'CONTROLLER_STATE_QOS')]
    for j in sorted({int(t) for t in target_ids}):
        out.append(TopicSpec(f'/target{j}/odom', 'nav_msgs/msg/Odometry', 'ODOM_QOS'))
    out += [TopicSpec('/target_packets', 'uav_tactics_msgs/msg/TargetPacket',
                      'TARGET_PACKETS_QOS'),
            TopicSpec('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'DIAGNOSTICS_QOS'),
            TopicSpec('/clock', 'rosgraph_msgs/msg/Clock', 'CLOCK_QOS'),
            TopicSpec('/mission/start', 'std_msgs/msg/Header', 'MISSION_START_QOS'),
            TopicSpec('/emergency_stop', 'std_msgs/msg/Empty', 'EMERGENCY_STOP_QOS')]
    return tuple(out)
