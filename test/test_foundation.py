"""
Test the foundation: installed executables, message fields, DDS between processes, network.

These prove what every later capability stands on (issue 2): the colcon build installed every
executable of CONTRACT.md where ``ros2 run`` looks, the message package has every field of
CONTRACT.md with its type, two separate processes exchange our custom messages over real DDS,
and the network defaults apply.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import time

import pytest

ROOT = Path(__file__).resolve().parents[1]

EXECUTABLES = {
    'uav_tactics_control': ['mpc_controller'],
    'uav_tactics_decision': ['tactic_decision', 'train_fql'],
    'qball_driver': ['qball_driver', 'sim', 'fake_motive', 'fake_gumstix'],
}

# CONTRACT.md "Messages (uav_tactics_msgs), at least these fields", as rosidl reports them.
CONTRACT_FIELDS = {
    'TacticDecision': {
        'header': 'std_msgs/Header', 'uav_id': 'uint16', 'tactic': 'uint8',
        'tactic_since': 'builtin_interfaces/Time', 'wish': 'boolean',
        'position': 'geometry_msgs/Point', 'fuzzy_output': 'double', 'target_known': 'boolean',
        'target_id': 'uint16', 'threat': 'double', 'importance': 'double', 'distance_m': 'double',
        'target_position': 'geometry_msgs/Point', 'target_velocity': 'geometry_msgs/Vector3',
        'target_stamp': 'builtin_interfaces/Time',
    },
    'ControllerState': {
        'header': 'std_msgs/Header', 'uav_id': 'uint16', 'mode': 'uint8', 'reason': 'uint8',
        'failsafe_reason': 'string', 'blend': 'double', 'solver_ok': 'boolean',
        'solver_status': 'string', 'solve_time_us': 'double', 'cost': 'double',
        'state_age_s': 'double', 'radius_m': 'double', 'angular_speed_radps': 'double',
        'lead_gap_rad': 'double', 'lag_gap_rad': 'double', 'separation_error_m': 'double',
    },
    'TargetPacket': {
        'header': 'std_msgs/Header', 'sender_id': 'uint16', 'boot_id': 'uint64', 'seq': 'uint32',
        'relay_id': 'uint16', 'hops': 'uint8', 'target_id': 'uint16',
        'position': 'geometry_msgs/Point', 'velocity': 'geometry_msgs/Vector3',
        'relay_position': 'geometry_msgs/Point', 'threat': 'double', 'importance': 'double',
    },
}

CONTRACT_CONSTANTS = {
    'TacticDecision': {'FORMATION': 0, 'ENCIRCLEMENT': 1},
    'ControllerState': {
        'MODE_HOVER': 0, 'MODE_FORMATION': 1, 'MODE_BLENDING': 2, 'MODE_ENCIRCLEMENT': 3,
        'MODE_FAILSAFE': 4, 'REASON_NONE': 0, 'REASON_ODOM_STALE': 1, 'REASON_EMERGENCY_STOP': 2,
        'REASON_LANDING': 3, 'REASON_LANDED': 4, 'REASON_SOLVER_FAILED': 5, 'REASON_BAD_INPUT': 6,
    },
}


@pytest.mark.parametrize('package,executable',
                         [(p, e) for p, exes in EXECUTABLES.items() for e in exes])
def test_every_contract_executable_is_installed_where_ros2_run_looks(package: str,
                                                                     executable: str) -> None:
    path = ROOT / 'install' / 'lib' / package / executable
    assert path.is_file(), f'{path} is missing: colcon did not install it'
    assert os.access(path, os.X_OK), f'{path} is not executable'
    marker = ROOT / 'install' / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
    assert marker.is_file(), f'the ament resource marker of {package} is missing'


@pytest.mark.parametrize('name', sorted(CONTRACT_FIELDS))
def test_every_contract_field_exists_with_its_type(name: str) -> None:
    from uav_tactics_msgs import msg
    cls = getattr(msg, name)
    fields = cls.get_fields_and_field_types()
    for field, type_name in CONTRACT_FIELDS[name].items():
        assert field in fields, f'{name}.{field} is missing'
        assert fields[field] == type_name, f'{name}.{field} is {fields[field]}, not {type_name}'
    for const, value in CONTRACT_CONSTANTS.get(name, {}).items():
        assert getattr(cls, const) == value, f'{name}.{const} != {value}'


def test_contract_file_lists_the_same_fields(shared_dir: Path) -> None:
    """The embedded field table above is CONTRACT.md's: check it against the file itself."""
    text = (shared_dir / 'CONTRACT.md').read_text(encoding='utf-8')
    for name, fields in CONTRACT_FIELDS.items():
        start = text.index(f'`{name}.msg`')
        block = text[start:text.index('```', text.index('```', start) + 3)]
        names = [line.split()[1] for line in block.splitlines()[2:]
                 if line.strip() and not line.lstrip().startswith('#')
                 and '=' not in line.split()[1]]
        assert sorted(names) == sorted(fields), f'{name}: CONTRACT lists {names}'


_TALKER = textwrap.dedent("""
    import math, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, DurabilityPolicy
    from uav_tactics_msgs.msg import TacticDecision, TargetPacket
    rclpy.init()
    node = rclpy.create_node('foundation_talker')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pub_p = node.create_publisher(TargetPacket, '/target_packets', qos)
    pub_t = node.create_publisher(TacticDecision, '/uav3/tactic', qos)
    deadline = time.monotonic() + 20.0
    while (pub_p.get_subscription_count() == 0 or pub_t.get_subscription_count() == 0) and \\
            time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    for seq in range(1, 6):
        p = TargetPacket(sender_id=2, boot_id=123456789012345, seq=seq, relay_id=2, hops=0,
                         target_id=1, threat=0.2, importance=0.9)
        p.header.frame_id = 'world'
        p.position.x, p.position.y = 20.0, 2.0
        pub_p.publish(p)
        t = TacticDecision(uav_id=3, tactic=TacticDecision.ENCIRCLEMENT, wish=True,
                           fuzzy_output=0.75, distance_m=float('nan'), target_id=1)
        t.header.frame_id = 'world'
        pub_t.publish(t)
        rclpy.spin_once(node, timeout_sec=0.05)
    # Stay until the listener has everything (it ends us with SIGINT).
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
""")


@pytest.mark.ros
def test_two_processes_exchange_target_packets_and_tactic_decisions_over_dds() -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from uav_tactics_msgs.msg import TacticDecision, TargetPacket

    context = Context()
    rclpy.init(context=context)
    talker = subprocess.Popen([sys.executable, '-c', _TALKER], start_new_session=True)
    try:
        node = rclpy.create_node('foundation_listener', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        packets: list[TargetPacket] = []
        decisions: list[TacticDecision] = []
        node.create_subscription(TargetPacket, '/target_packets', packets.append, qos)
        node.create_subscription(TacticDecision, '/uav3/tactic', decisions.append, qos)
        deadline = time.monotonic() + 30.0
        while (len(packets) < 5 or len(decisions) < 5) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
            assert talker.poll() is None or len(packets) >= 5, 'the talker process died'
        assert [p.seq for p in packets] == [1, 2, 3, 4, 5]
        assert packets[0].boot_id == 123456789012345
        assert (packets[0].position.x, packets[0].position.y) == (20.0, 2.0)
        assert packets[0].header.frame_id == 'world'
        assert len(decisions) == 5
        assert decisions[-1].tactic == TacticDecision.ENCIRCLEMENT and decisions[-1].wish
        assert decisions[-1].distance_m != decisions[-1].distance_m  # NaN travels as NaN
        executor.remove_node(node)
        node.destroy_node()
    finally:
        if talker.poll() is None:
            os.killpg(talker.pid, signal.SIGINT)
            try:
                talker.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(talker.pid, signal.SIGKILL)
                talker.wait()
        rclpy.shutdown(context=context)


def _defaults(env: dict[str, str]) -> tuple[str, str]:
    out = subprocess.run(
        ['bash', '-c',
         '. scripts/ros_defaults.sh; echo "$ROS_AUTOMATIC_DISCOVERY_RANGE $ROS_DOMAIN_ID"'],
        cwd=ROOT, env=env, capture_output=True, text=True, check=True).stdout.split()
    return out[0], out[1]


def test_network_defaults_apply_and_exported_values_win() -> None:
    base = {k: v for k, v in os.environ.items()
            if k not in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')}
    rng, domain = _defaults(base)
    assert rng == 'LOCALHOST'
    assert 1 <= int(domain) <= 101
    rng, domain = _defaults({**base, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                             'ROS_DOMAIN_ID': '77'})
    assert (rng, domain) == ('SUBNET', '77')


def test_this_test_session_runs_with_localhost_discovery() -> None:
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 0 < int(os.environ['ROS_DOMAIN_ID']) <= 232


def test_network_namespace_has_only_loopback_when_the_test_command_says_so() -> None:
    mode = os.environ.get('UAV_TACTICS_NETWORK_MODE')
    if mode != 'netns':
        pytest.skip(f'network mode is {mode!r}: only the netns mode has a namespace to check')
    # /proc/net/dev is per network namespace (sysfs would still show the host's interfaces).
    lines = Path('/proc/net/dev').read_text(encoding='utf-8').splitlines()[2:]
    interfaces = sorted(line.split(':')[0].strip() for line in lines)
    assert interfaces == ['lo'], f'the test namespace has interfaces {interfaces}'
