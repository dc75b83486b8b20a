"""
Support of the tools tests: stand-in nodes, a fake workspace root, process helpers.

The stand-in nodes play the sim, the controllers and the decision nodes with the topics and
parameters of GRAPH.md, just enough for the launcher and the recorder to be tested before (and
independently of) the real nodes: the stand-in sim holds time at 0 until every expected node is
matched, then advances sim time at ``STANDIN_SPEED`` x real time and exits 0 at the end.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / 'scripts'

STANDIN = r"""
import os
import signal
import sys

import rclpy
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from uav_tactics_control import ros_common
from uav_tactics_control.scenario import load_scenario
from uav_tactics_msgs.msg import ControllerState, TacticDecision

ROLE = os.environ.get('STANDIN_ROLE_OVERRIDE') or sys.argv[1]
SPEED = float(os.environ.get('STANDIN_SPEED', '10.0'))


class StandIn(Node):
    def __init__(self):
        super().__init__(ROLE)
        self.scenario = load_scenario(self.declare_parameter('scenario_file', '').value)
        self.uav_id = self.declare_parameter('uav_id', 0).value
        self.declare_parameter('lockstep', True)
        self.declare_parameter('speed', 1.0)
        self.expect_recorder = self.declare_parameter('expect_recorder', False).value
        self.declare_parameter('expect_decision_nodes', True)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        if ROLE == 'sim':
            self.t_ns = 0
            self.started = False
            self.clock_pub = self.create_publisher(ClockMsg, '/clock', ros_common.CLOCK_QOS)
            self.odom_pubs = {i: self.create_publisher(Odometry, f'/uav{i}/odom',
                                                       ros_common.ODOM_QOS)
                              for i in self.scenario.uav_ids}
            self.create_timer(0.02, self.tick, clock=steady)
        elif ROLE == 'mpc_controller':
            self.pub = self.create_publisher(PointStamped, 'setpoint', ros_common.SETPOINT_QOS)
            self.state_pub = self.create_publisher(ControllerState, 'controller_state',
                                                   ros_common.CONTROLLER_STATE_QOS)
            self.create_subscription(Odometry, 'odom', self.on_odom, ros_common.ODOM_QOS)
        elif ROLE == 'tactic_decision':
            self.pub = self.create_publisher(TacticDecision, 'tactic', ros_common.TACTIC_QOS)
            self.create_subscription(Odometry, 'odom', self.on_odom, ros_common.ODOM_QOS)
        self.get_logger().info(f'stand-in {ROLE} up')

    def ready(self):
        for i, pub in self.odom_pubs.items():
            if pub.get_subscription_count() < 1:
                return False
        if self.expect_recorder:
            names = [n for n, _ in self.get_node_names_and_namespaces()]
            return 'recorder' in names
        return True

    def tick(self):
        if not self.started:
            self.started = self.ready()
            if self.started:
                self.get_logger().info('every node matched: mission start')
        elif self.t_ns < int(self.scenario.duration_s * 1e9):
            self.t_ns += int(0.02 * SPEED * 1e9)
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(self.t_ns, 1_000_000_000)
        for i, pub in self.odom_pubs.items():
            o = Odometry()
            o.header.stamp = msg.clock
            o.header.frame_id = 'world'
            o.child_frame_id = f'uav{i}/base_link'
            o.pose.pose.position.x = 0.2 * self.t_ns * 1e-9
            o.pose.pose.position.y = -1.7 * (i - 1)
            o.pose.pose.orientation.w = 1.0
            o.twist.twist.linear.x = 0.2
            pub.publish(o)
        self.clock_pub.publish(msg)
        if self.t_ns >= int(self.scenario.duration_s * 1e9):
            self.get_logger().info('end of the mission')
            raise SystemExit(0)

    def on_odom(self, odom):
        if ROLE == 'mpc_controller':
            msg = PointStamped()
            msg.header = odom.header
            msg.point.x = odom.pose.pose.position.x + 0.1
            msg.point.y = odom.pose.pose.position.y
            msg.point.z = 1.0
            state = ControllerState()
            state.header = odom.header
            state.uav_id = self.uav_id
            state.mode = 1
            state.solve_time_us = 123.0
            state.radius_m = float('nan')
            self.state_pub.publish(state)
        else:
            msg = TacticDecision()
            msg.header = odom.header
            msg.uav_id = self.uav_id
            msg.fuzzy_output = float('nan')
        self.pub.publish(msg)


def main():
    rclpy.init(args=sys.argv)
    if os.environ.get('STANDIN_IGNORE_SIGINT') == ROLE:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.environ.get('STANDIN_IGNORE_SIGTERM') == ROLE:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    node = None
    code = 0
    try:
        node = StandIn()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exc:
        code = int(exc.code or 0)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)


main()
"""

SCENARIO = """format_version: 1
name: {name}
description: stand-in graph for the tools tests
duration_s: {duration}
formation:
  path:
    start_m: [0.0, 0.0]
    legs:
      - {{duration_s: 1000.0, velocity_mps: [0.2, 0.0]}}
uavs:
  - {{id: 1, initial_m: [0.0, 0.0], slot_m: [0.0, 0.0]}}
  - {{id: 2, initial_m: [0.0, -1.7], slot_m: [0.0, -1.7]}}
targets:
  - {{id: 1, position_m: [20.0, 2.0], threat: 0.2, importance: 0.9}}
arena: {{x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 3.0]}}
setpoint_box: {{x_m: [-50.0, 100.0], y_m: [-50.0, 50.0], z_m: [0.0, 2.8]}}
{extra}
"""


def make_fake_root(tmp: Path, scenarios: dict[str, str]) -> Path:
    """
    Build a workspace root whose executables are the stand-in nodes.

    ``scenarios`` maps a name to extra YAML appended to the stand-in scenario (``respawn``,
    ``faults``, ``duration_s`` via the ``duration`` placeholder is fixed by :func:`scenario`).
    """
    root = tmp / 'root'
    for pkg, exe in (('qball_driver', 'sim'), ('uav_tactics_control', 'mpc_controller'),
                     ('uav_tactics_decision', 'tactic_decision')):
        d = root / 'install' / 'lib' / pkg
        d.mkdir(parents=True, exist_ok=True)
        f = d / exe
        f.write_text(f'#!{sys.executable}\n'
                     f'import sys\nsys.argv.insert(1, {exe!r})\n' + STANDIN, encoding='utf-8')
        f.chmod(0o755)
    (root / 'config' / 'scenarios').mkdir(parents=True, exist_ok=True)
    for name, text in scenarios.items():
        (root / 'config' / 'scenarios' / f'{name}.yaml').write_text(text, encoding='utf-8')
    (root / 'scripts').symlink_to(SCRIPTS)
    (root / 'src').mkdir()
    (root / 'src' / 'uav_tactics_msgs').symlink_to(ROOT / 'src' / 'uav_tactics_msgs')
    return root


def scenario(name: str, duration: float = 20.0, extra: str = '') -> str:
    """Return the text of a two-UAV stand-in scenario."""
    return SCENARIO.format(name=name, duration=duration, extra=extra)


def tool_env(root: Path, domain: int, **extra: str) -> dict[str, str]:
    """Return the environment of a launcher or recorder started by a test."""
    env = dict(os.environ)
    env.update({'UAV_TACTICS_ROOT': str(root), 'ROS_DOMAIN_ID': str(domain),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'PYTHONUNBUFFERED': '1'})
    env.update(extra)
    return env


def stop_group(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """Stop a process started with start_new_session: SIGINT, SIGTERM, SIGKILL."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=grace_s)
            return
        except subprocess.TimeoutExpired:
            continue


def run_in_session(cmd: list[str], timeout_s: float, env: dict[str, str] | None = None
                   ) -> subprocess.CompletedProcess:
    """Run ``cmd`` in its own session; its process group is stopped even on failure."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=env)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        stop_group(proc)
        out, _ = proc.communicate()
        raise AssertionError(f'{cmd[1]} did not finish in {timeout_s:g} s:\n{out[-4000:]}') \
            from None
    finally:
        stop_group(proc)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, '')


def sigkill_launcher_and_check_children(proc: subprocess.Popen, run: Path, children: int,
                                        start_timeout_s: float, die_timeout_s: float) -> None:
    """
    SIGKILL a launcher once its ``children`` processes run; assert that they die with it.

    The children are read from ``<run>/processes.json``. Whatever survives is killed by its
    process group, and the launcher's group is stopped, even on failure.
    """
    from uav_tactics_tools.supervisor import pid_alive  # scripts/ is on the path (conftest.py)

    pids: list[int] = []
    try:
        def all_started() -> bool:
            try:
                procs = json.loads((run / 'processes.json').read_text())
            except (OSError, ValueError):
                return False
            pids[:] = [p['pid'] for p in procs.values()]
            return len(procs) == children
        wait_for(all_started, start_timeout_s, f'{children} child processes started')
        assert all(pid_alive(p) for p in pids)
        os.kill(proc.pid, signal.SIGKILL)  # the launcher only, not its children's groups
        proc.wait(timeout=10)
        wait_for(lambda: not any(pid_alive(p) for p in pids), die_timeout_s,
                 'the children to die with the launcher')
    finally:
        stop_group(proc)
        for p in pids:
            if pid_alive(p):
                os.killpg(p, signal.SIGKILL)
    assert not any(pid_alive(p) for p in pids)


def wait_for(cond: Callable[[], bool], timeout_s: float, what: str,
             period_s: float = 0.05) -> None:
    """Poll ``cond`` until it holds; fail with ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(period_s)
    raise AssertionError(f'timed out after {timeout_s:g} s waiting for {what}')


def domain_id(offset: int) -> int:
    """Return a ROS domain id for a test: the session's, plus an offset (stays in 1..101)."""
    base = int(os.environ.get('ROS_DOMAIN_ID', '51'))
    return (base + offset - 1) % 101 + 1
