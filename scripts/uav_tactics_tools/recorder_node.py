"""
The recorder node: every topic of CONTRACT.md, as it came off the wire, into a split MCAP bag.

ROS glue (rclpy). Subscriptions are raw (``raw=True``: the callback gets the CDR bytes) with the
reliability and durability of the publishers' profile (uav_tactics_control.ros_common) and a
deeper history, so nothing is reinterpreted and a slow write does not drop a burst. Each callback
drains its subscription's queue with direct takes (no executor round per message: under load the
executor's per-message overhead made the recorder fall behind and its queues overflow). The log
time of a message is the recorder's ROS clock (sim time in simulation). The bag is closed and
listed every ``split_s`` seconds of wall time (:class:`uav_tactics_tools.bagio.SplitBagWriter`).

A write error (a full disk: ENOSPC, or any OSError) stops the recording, never the node: one
error names the bag and the cause, the open part is discarded, metadata.yaml lists the closed
files, the subscriptions are dropped and the node stays up (the launcher treats an exiting node
as a failure of the run), reporting the stop on /diagnostics (level ERROR) every second.
"""

import errno
import importlib
import os
from pathlib import Path
import struct
import time
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticStatus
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
# At most this many queued messages are taken per callback (the split and diagnostics timers
# still get their turn).
DRAIN_MAX = 500
SLOW_SPLIT_S = 1.0


def _message_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def describe_os_error(exc: OSError) -> str:
    """Return ``No space left on device (ENOSPC)`` for an OSError, or its text."""
    if exc.errno is not None:
        return f'{os.strerror(exc.errno)} ({errno.errorcode.get(exc.errno, exc.errno)})'
    return str(exc) or type(exc).__name__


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
        self._bag_dir = str(bag_dir)
        self._writer = SplitBagWriter(Path(bag_dir), specs, store, custom)
        self._writer.open()
        self._received = {t.name: 0 for t in topics}
        self.stop_cause = ''  # set once, when a write error stopped the recording
        # The log time is the recorder's ROS clock: with sim time, the newest /clock (parsed from
        # its CDR bytes, cheaper than rclpy's Time objects at thousands of messages per second);
        # otherwise the system clock.
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._clock_ns = 0
        self._subs: dict[str, Any] = {}
        for t in topics:
            msg_type = _message_class(t.msgtype)
            self._subs[t.name] = self.create_subscription(
                msg_type, t.name, self._callback(t.name, msg_type), _recorder_qos(t.qos),
                raw=True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._split_timer = self.create_timer(float(split_s), self._on_split, clock=steady)
        self._diag = ros_common.DiagnosticCounters(self)
        self._diag_timer = self.create_timer(1.0, self._on_diagnostics, clock=steady)
        self.get_logger().info(f'recording {len(topics)} topics into {bag_dir} '
                               f'(split every {split_s:g} s)')

    def _callback(self, topic: str, msg_type: Any) -> Callable[[bytes], None]:
        write = self._writer.write
        received = self._received
        sim_clock = topic == '/clock' and self._sim_time

        def record(raw: bytes) -> None:
            if sim_clock:
                sec, nsec = struct.unpack_from('<iI' if raw[1] == 1 else '>iI', raw, 4)
                self._clock_ns = max(self._clock_ns, sec * 1_000_000_000 + nsec)
            write(topic, self._clock_ns if self._sim_time else time.time_ns(), raw)
            received[topic] += 1

        def on_message(raw: bytes) -> None:
            if self.stop_cause:
                return
            try:
                record(raw)
                handle = self._subs[topic].handle
                for _ in range(DRAIN_MAX):
                    with handle:
                        taken = handle.take_message(msg_type, True)
                    if taken is None:
                        break
                    record(taken[0])
            except OSError as exc:
                self._stop(exc)
        return on_message

    def _on_split(self) -> None:
        if self.stop_cause:
            return
        t0 = time.monotonic()
        try:
            self._writer.split()
        except OSError as exc:
            self._stop(exc)
            return
        took_s = time.monotonic() - t0
        self._diag.set_value('last_split_s', f'{took_s:.3f}')
        if took_s > SLOW_SPLIT_S:
            self.get_logger().warning(f'closing a bag file took {took_s:.2f} s (no message '
                                      'taken meanwhile)', throttle_duration_sec=30.0)

    def stop_splitting(self) -> None:
        """Stop the split timer (on the way out: the last file is closed by :meth:`close`)."""
        self._split_timer.cancel()

    def _stop(self, exc: OSError) -> None:
        """Stop recording after a write error; keep the closed files; keep the node up."""
        self._writer.abort()
        self.stop_cause = describe_os_error(exc)
        self._diag.count('write_errors')
        files = self._writer.closed_files
        self.get_logger().error(
            f'recording stopped: bag {self._bag_dir}: {self.stop_cause} ({exc}); the bag keeps '
            f'{len(files)} closed files ({sum(self._writer.totals().values())} messages), listed '
            'in its metadata.yaml; the rest of the run is not recorded')
        self._on_diagnostics()

    def _on_diagnostics(self) -> None:
        if self.stop_cause and self._subs:
            # outside a subscription's own callback: drop every subscription (no more acks owed)
            for sub in self._subs.values():
                self.destroy_subscription(sub)
            self._subs.clear()
        self._diag.set_value('bag_dir', self._bag_dir)
        self._diag.set_value('closed_files', len(self._writer.closed_files))
        self._diag.set_value('recorded_closed', sum(self._writer.totals().values()))
        for topic, n in self._received.items():
            self._diag.set_value(f'received/{topic}', n)
        if self.stop_cause:
            self._diag.set_value('stopped', self.stop_cause)
            self._diag.publish(DiagnosticStatus.ERROR, f'recording stopped: {self.stop_cause}')
        else:
            self._diag.publish(DiagnosticStatus.OK, 'recording')

    def received(self) -> int:
        """Return how many messages arrived so far (each one written, unless stopped)."""
        return sum(self._received.values())

    def close(self) -> None:
        """Close the last bag file and write the final metadata.yaml."""
        if not self.stop_cause:
            try:
                self._writer.close()
            except OSError as exc:
                self._stop(exc)
        self.get_logger().info(f'bag closed: {sum(self._writer.totals().values())} messages in '
                               f'{len(self._writer.closed_files)} files'
                               + (f' (recording stopped: {self.stop_cause})'
                                  if self.stop_cause else ''))
