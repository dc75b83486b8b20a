"""
The recorder node: every topic of CONTRACT.md, as it came off the wire, into a split MCAP bag.

ROS glue (rclpy). Subscriptions are raw (``raw=True``: the callback gets the CDR bytes) with the
reliability and durability of the publishers' profile (uav_tactics_control.ros_common) and a
deeper history, so nothing is reinterpreted and a slow write does not drop a burst. The log time
of a message is the recorder's ROS clock (sim time in simulation). The bag is closed and listed
every ``split_s`` seconds of wall time (:class:`uav_tactics_tools.bagio.SplitBagWriter`).
"""

import importlib
from pathlib import Path
import struct
import time
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile
from uav_tactics_control import ros_common
from uav_tactics_control.scenario import load_scenario
from uav_tactics_tools.bagio import check_built_types, make_typestore, SplitBagWriter
from uav_tactics_tools.topics import contract_topics

__all__ = ['RecorderNode']

RECORDER_DEPTH = 200


def _message_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _recorder_qos(name: str) -> QoSProfile:
    base: QoSProfile = getattr(ros_common, name)
    return QoSProfile(depth=max(base.depth, RECORDER_DEPTH), reliability=base.reliability,
                      durability=base.durability, history=base.history)


class RecorderNode(Node):
    """Record every CONTRACT topic of the scenario into ``bag_dir``."""

    def __init__(self, node_name: str = 'recorder', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        scenario_file = self.declare_parameter(
            'scenario_file', '', ParameterDescriptor(
                description='path of the scenario YAML (which UAVs and targets)')).value
        bag_dir = self.declare_parameter(
            'bag_dir', '', ParameterDescriptor(description='bag folder (must not exist)')).value
        split_s = self.declare_parameter(
            'split_s', 10.0, ParameterDescriptor(
                description='close and list a bag file every split_s of wall time [s]')).value
        params_file = self.declare_parameter(
            'run_params_file', '', ParameterDescriptor(
                description="the run's params.yaml, stored in the bag")).value
        commit = self.declare_parameter(
            'git_commit', '', ParameterDescriptor(
                description='git commit of the workspace, stored in the bag')).value
        if not scenario_file or not bag_dir:
            raise ValueError('recorder: parameters scenario_file and bag_dir are required')
        if not split_s > 0.0:
            raise ValueError(f'recorder: split_s must be > 0, got {split_s}')
        scenario = load_scenario(scenario_file)
        topics = contract_topics(scenario.uav_ids, [t.target_id for t in scenario.targets])
        custom = {'scenario_name': scenario.name,
                  'scenario': Path(scenario_file).read_text(encoding='utf-8'),
                  'git_commit': commit or 'unknown'}
        if params_file and Path(params_file).exists():
            custom['params'] = Path(params_file).read_text(encoding='utf-8')
        specs = [(t.name, t.msgtype, t.qos) for t in topics]
        store = make_typestore()
        check_built_types(store)
        self._writer = SplitBagWriter(Path(bag_dir), specs, store, custom)
        self._writer.open()
        self._count = 0
        # The log time is the recorder's ROS clock: with sim time, the newest /clock (parsed from
        # its CDR bytes, cheaper than rclpy's Time objects at thousands of messages per second);
        # otherwise the system clock.
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._clock_ns = 0
        self._subs = []
        for t in topics:
            self._subs.append(self.create_subscription(
                _message_class(t.msgtype), t.name, self._callback(t.name),
                _recorder_qos(t.qos), raw=True))
        self._split_timer = self.create_timer(
            float(split_s), self._on_split, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'recording {len(topics)} topics into {bag_dir} '
                               f'(split every {split_s:g} s)')

    def _callback(self, topic: str) -> Any:
        write = self._writer.write
        if topic == '/clock' and self._sim_time:
            def on_clock(raw: bytes) -> None:
                sec, nsec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
                self._clock_ns = max(self._clock_ns, sec * 1_000_000_000 + nsec)
                write(topic, self._clock_ns, raw)
                self._count += 1
            return on_clock

        def on_message(raw: bytes) -> None:
            write(topic, self._clock_ns if self._sim_time else time.time_ns(), raw)
            self._count += 1
        return on_message

    def _on_split(self) -> None:
        self._writer.split()

    def close(self) -> None:
        """Close the last bag file and write the final metadata.yaml."""
        self._writer.close()
        self.get_logger().info(f'bag closed: {self._count} messages in '
                               f'{len(self._writer.closed_files)} files')
