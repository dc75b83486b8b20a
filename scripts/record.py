#!/usr/bin/env python3
"""
Record every topic of CONTRACT.md into a rosbag2 bag (MCAP), split every split_s seconds.

A ROS node named ``recorder``: scripts/record.py --ros-args -r __node:=recorder
-p scenario_file:=config/scenarios/paper_sim.yaml -p bag_dir:=runs/x/bag [-p split_s:=10.0]
[-p use_sim_time:=true]. The launchers start it with ``--record DIR``.
"""

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from uav_tactics_tools.recorder_node import RecorderNode


def _terminate(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main(args: list[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM; close the bag on the way out."""
    rclpy.init(args=args)
    signal.signal(signal.SIGTERM, _terminate)
    node = None
    try:
        node = RecorderNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
