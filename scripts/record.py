#!/usr/bin/env python3
"""
Record every topic of CONTRACT.md into a rosbag2 bag (MCAP), split every split_s seconds.

A ROS node named ``recorder``: scripts/record.py --ros-args -r __node:=recorder
-p scenario_file:=config/scenarios/paper_sim.yaml -p bag_dir:=runs/x/bag [-p split_s:=10.0]
[-p use_sim_time:=true]. The launchers start it with ``--record DIR``.

SIGINT and SIGTERM stop it between two callbacks (never inside a write): it takes what is still
queued, closes the open file and writes the final metadata.yaml. A launcher starts its children
with a parent-death signal (SIGKILL, uav_tactics_tools.supervisor); the recorder turns its own
into SIGTERM, so a launcher killed with SIGKILL still leaves a bag closed up to its last message.
SIGALRM (default action: terminate) bounds that close to CLOSE_TIMEOUT_S seconds.
"""

import ctypes
import signal
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from uav_tactics_tools.recorder_node import RecorderNode

PR_SET_PDEATHSIG = 1
PR_GET_PDEATHSIG = 2
CLOSE_TIMEOUT_S = 15
DRAIN_IDLE_S = 0.3
DRAIN_MAX_S = 2.0


def soften_parent_death_signal() -> int:
    """
    Replace a parent-death signal set by the launcher with SIGTERM; return the one found.

    A process started without one (by hand, by a test) is left as it is (returns 0).
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        current = ctypes.c_int(0)
        if libc.prctl(PR_GET_PDEATHSIG, ctypes.byref(current), 0, 0, 0) != 0:
            return 0
        if current.value:
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        return current.value
    except (OSError, AttributeError):
        return 0


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM; close the bag on the way out."""
    soften_parent_death_signal()
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        if not stop:
            signal.alarm(CLOSE_TIMEOUT_S)
        stop.append(signum)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    try:
        node = RecorderNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.2)
        # what the others sent before they stopped (the launcher stops the recorder last)
        node.stop_splitting()
        deadline = time.monotonic() + DRAIN_MAX_S
        idle_since = time.monotonic()
        while rclpy.ok() and time.monotonic() < deadline \
                and time.monotonic() - idle_since < DRAIN_IDLE_S:
            before = node.received()
            executor.spin_once(timeout_sec=0.05)
            if node.received() != before:
                idle_since = time.monotonic()
    except ValueError as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.close()
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
