"""
The launcher's own ROS node: is the graph up, what is sim time, publish /mission/start.

ROS glue (rclpy). The expectations come from :func:`graph_expectations`, which is pure: every
node of the plan must be seen by name, and on every UAV topic the nodes that must publish and
subscribe it must be matched (GRAPH.md "Start").
"""

import dataclasses
from typing import Iterable

from uav_tactics_tools.launcher import NodeSpec

__all__ = ['Expectations', 'GraphProbe', 'graph_expectations']


@dataclasses.dataclass(frozen=True)
class Expectations:
    """Nodes that must be seen, and (topic, node fqn) pairs that must publish / subscribe."""

    nodes: tuple[str, ...]
    publishers: tuple[tuple[str, str], ...]
    subscribers: tuple[tuple[str, str], ...]


def graph_expectations(nodes: Iterable[NodeSpec], uav_ids: Iterable[int]) -> Expectations:
    """
    Return what must be up before the mission starts.

    Per started node: ``mpc_controller`` subscribes its odometry and publishes its setpoint,
    ``tactic_decision`` publishes its tactic, ``sim`` publishes every UAV's odometry and
    ``qball_driver`` its own, ``recorder`` subscribes every odometry. Processes that are not
    ROS nodes (fake_motive, fake_gumstix) are not expected in the graph.
    """
    nodes = [n for n in nodes if n.ros]
    uav_ids = list(uav_ids)
    pubs: list[tuple[str, str]] = []
    subs: list[tuple[str, str]] = []
    for n in nodes:
        ns = n.namespace
        if n.name == 'mpc_controller':
            subs.append((f'{ns}/odom', n.fqn))
            pubs.append((f'{ns}/setpoint', n.fqn))
        elif n.name == 'tactic_decision':
            pubs.append((f'{ns}/tactic', n.fqn))
        elif n.name == 'qball_driver':
            pubs.append((f'{ns}/odom', n.fqn))
        elif n.name == 'sim':
            pubs += [(f'/uav{i}/odom', n.fqn) for i in uav_ids]
        elif n.name == 'recorder':
            subs += [(f'/uav{i}/odom', n.fqn) for i in uav_ids]
    return Expectations(nodes=tuple(n.fqn for n in nodes), publishers=tuple(pubs),
                        subscribers=tuple(subs))


def _fqn(namespace: str, name: str) -> str:
    return f'{namespace.rstrip("/")}/{name}' if namespace not in ('', '/') else f'/{name}'


class GraphProbe:
    """
    Own one rclpy node (``launcher``) in a private context and answer graph questions.

    Parameters
    ----------
    expectations
        What must be up (:func:`graph_expectations`).
    publish_mission_start
        Create the latched /mission/start publisher (lab runs).

    """

    def __init__(self, expectations: Expectations, publish_mission_start: bool = False,
                 node_name: str = 'launcher') -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Header
        from uav_tactics_control.ros_common import CLOCK_QOS, MISSION_START_QOS

        self._rclpy = rclpy
        self._exp = expectations
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(node_name, context=self._context,
                                      start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self.sim_time_s = 0.0
        self.clock_seen = False
        self._clock_sub = self.node.create_subscription(Clock, '/clock', self._on_clock,
                                                        CLOCK_QOS)
        self._header = Header
        # The recorder's ERROR status after a write error (a full disk): the run goes on, but
        # its bag is incomplete, so the launcher reports it as a failure of the run.
        self.recording_stopped = ''
        from diagnostic_msgs.msg import DiagnosticArray
        from uav_tactics_control.ros_common import DIAGNOSTICS_QOS
        self._diag_sub = self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                                       self._on_diagnostics, DIAGNOSTICS_QOS)
        self._start_pub = (self.node.create_publisher(Header, '/mission/start',
                                                      MISSION_START_QOS)
                           if publish_mission_start else None)

    def _on_clock(self, msg: object) -> None:
        self.clock_seen = True
        self.sim_time_s = float(msg.clock.sec) + 1e-9 * float(msg.clock.nanosec)

    def _on_diagnostics(self, msg: object) -> None:
        for status in msg.status:
            if status.name.rsplit('/', 1)[-1] != 'recorder' or self.recording_stopped:
                continue
            cause = next((kv.value for kv in status.values if kv.key == 'stopped'), '')
            if cause:
                self.recording_stopped = cause

    def spin_once(self, timeout_s: float) -> None:
        """Process callbacks for at most ``timeout_s``."""
        self._executor.spin_once(timeout_sec=timeout_s)

    def missing(self) -> list[str]:
        """Return what is not up yet (empty: the graph is up)."""
        seen = {_fqn(ns, name) for name, ns in self.node.get_node_names_and_namespaces()}
        out = [f'node {n}' for n in self._exp.nodes if n not in seen]
        cache: dict[tuple[str, str], set[str]] = {}

        def ends(topic: str, kind: str) -> set[str]:
            if (topic, kind) not in cache:
                infos = (self.node.get_publishers_info_by_topic(topic) if kind == 'pub'
                         else self.node.get_subscriptions_info_by_topic(topic))
                cache[(topic, kind)] = {_fqn(i.node_namespace, i.node_name) for i in infos}
            return cache[(topic, kind)]
        out += [f'publisher {n} on {t}' for t, n in self._exp.publishers
                if n in seen and n not in ends(t, 'pub')]
        out += [f'subscriber {n} on {t}' for t, n in self._exp.subscribers
                if n in seen and n not in ends(t, 'sub')]
        return out

    def publish_mission_start(self) -> float:
        """Publish /mission/start (stamp = now, frame world); return the stamp [s]."""
        if self._start_pub is None:
            raise RuntimeError('GraphProbe was created without publish_mission_start')
        msg = self._header()
        now = self.node.get_clock().now()
        msg.stamp = now.to_msg()
        msg.frame_id = 'world'
        self._start_pub.publish(msg)
        return now.nanoseconds * 1e-9

    def close(self) -> None:
        """Destroy the node and shut the private context down."""
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self._context)
