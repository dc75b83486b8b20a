#!/usr/bin/env python3
"""
Live terminal view of a running uav_tactics graph (rich), updated in place.

Per UAV: executed tactic, wish, fuzzy output, controller mode, distance to the target, radius,
angular speed, separation error, solve time, message rates and data age. Usage:
scripts/monitor.py [--scenario paper_sim | --uavs 1,2,3] [--once] [--duration S]. With ``--once``
it waits (at most ``--duration``, default 30 s) until every UAV has sent its odometry, tactic and
controller state, prints one table and exits 0 (1 if some UAV stayed silent).
"""

import argparse
import math
import sys
import time

from rich.console import Console
from rich.live import Live
from uav_tactics_tools.monitor_view import render, UavView


def _uav_ids(args: argparse.Namespace) -> list[int]:
    if args.uavs:
        return [int(u) for u in args.uavs.split(',') if u.strip()]
    from uav_tactics_control.scenario import find_scenario, load_scenario
    return list(load_scenario(find_scenario(args.scenario)).uav_ids)


class Monitor:
    """Own an rclpy node (private context) subscribing to every UAV's topics."""

    def __init__(self, uav_ids: list[int], use_sim_time: bool) -> None:
        import os
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile
        from geometry_msgs.msg import PointStamped
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from uav_tactics_control import ros_common
        from uav_tactics_msgs.msg import ControllerState, TacticDecision

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(
            f'monitor_{os.getpid()}', context=self.context, start_parameter_services=False,
            parameter_overrides=[Parameter('use_sim_time', value=use_sim_time)])
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.views = {i: UavView(i) for i in uav_ids}
        self.sim_time_s: float | None = None
        deep = QoSProfile(depth=10, reliability=ros_common.ODOM_QOS.reliability)

        def stamp(msg: object) -> float:
            return ros_common.stamp_to_s(msg.header.stamp)

        for i, v in self.views.items():
            def on_odom(msg: Odometry, v: UavView = v) -> None:
                v.arrived('odom', time.monotonic(), stamp(msg))
                v.position = (msg.pose.pose.position.x, msg.pose.pose.position.y)

            def on_setpoint(msg: PointStamped, v: UavView = v) -> None:
                v.arrived('setpoint', time.monotonic(), stamp(msg))

            def on_tactic(msg: TacticDecision, v: UavView = v) -> None:
                v.arrived('tactic', time.monotonic(), stamp(msg))
                v.tactic, v.wish, v.fuzzy = int(msg.tactic), bool(msg.wish), msg.fuzzy_output
                v.distance_m = msg.distance_m

            def on_state(msg: ControllerState, v: UavView = v) -> None:
                v.arrived('state', time.monotonic(), stamp(msg))
                v.mode, v.radius_m = int(msg.mode), msg.radius_m
                v.angular_speed_radps = msg.angular_speed_radps
                v.separation_error_m = msg.separation_error_m
                v.solve_time_us = msg.solve_time_us
                v.reason = msg.failsafe_reason if msg.mode == 4 else ''

            ns = f'/uav{i}'
            self.node.create_subscription(Odometry, f'{ns}/odom', on_odom, deep)
            self.node.create_subscription(PointStamped, f'{ns}/setpoint', on_setpoint,
                                          ros_common.SETPOINT_QOS)
            self.node.create_subscription(TacticDecision, f'{ns}/tactic', on_tactic,
                                          ros_common.TACTIC_QOS)
            self.node.create_subscription(ControllerState, f'{ns}/controller_state', on_state,
                                          ros_common.CONTROLLER_STATE_QOS)

        def on_clock(msg: Clock) -> None:
            self.sim_time_s = ros_common.stamp_to_s(msg.clock)
        self.node.create_subscription(Clock, '/clock', on_clock, ros_common.CLOCK_QOS)

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for about ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=max(0.0, min(0.05, end - time.monotonic())))

    def complete(self) -> bool:
        """Return True when every UAV sent odometry, a tactic and a controller state."""
        return all(v.arrivals[s] for v in self.views.values()
                   for s in ('odom', 'tactic', 'state'))

    def table(self) -> object:
        """Return the current table."""
        return render(list(self.views.values()), time.monotonic(), self.sim_time_s)

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def main(argv: list[str] | None = None) -> int:
    """Run the monitor; return the exit status."""
    p = argparse.ArgumentParser(prog='monitor.py', description=__doc__.splitlines()[1])
    p.add_argument('--scenario', default='paper_sim', help='scenario name or path (UAV ids)')
    p.add_argument('--uavs', default=None, help='UAV ids, e.g. 1,2,3 (instead of --scenario)')
    p.add_argument('--once', action='store_true',
                   help='print one table once every UAV reported, then exit')
    p.add_argument('--duration', type=float, default=None,
                   help='exit after this many seconds (with --once: the wait limit, 30 s)')
    p.add_argument('--wall-time', action='store_true', help='do not follow /clock (lab)')
    p.add_argument('--rate-hz', type=float, default=4.0, help='screen refresh rate [Hz]')
    args = p.parse_args(argv)
    from uav_tactics_tools.launcher import default_root, network_environment
    import os
    env = network_environment(default_root())
    for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'RMW_IMPLEMENTATION'):
        os.environ[k] = env[k]
    mon = Monitor(_uav_ids(args), use_sim_time=not args.wall_time)
    console = Console()
    try:
        if args.once:
            limit = time.monotonic() + (args.duration if args.duration is not None else 30.0)
            while not mon.complete() and time.monotonic() < limit:
                mon.spin_for(0.1)
            mon.spin_for(2.1)  # one rate window
            console.print(mon.table())
            return 0 if mon.complete() else 1
        end = time.monotonic() + args.duration if args.duration is not None else math.inf
        with Live(mon.table(), console=console, refresh_per_second=args.rate_hz) as live:
            while time.monotonic() < end:
                mon.spin_for(1.0 / args.rate_hz)
                live.update(mon.table())
    except KeyboardInterrupt:
        pass
    finally:
        mon.close()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
