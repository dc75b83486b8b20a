"""
Tests of the recorder (scripts/record.py) and of the split bag writer.

A real recorder process records what an in-process publisher sends; the bag must open with the
rosbags reader, every message must deserialize, the counts must match metadata.yaml and what was
sent, and a recorder killed with SIGKILL must leave a bag readable up to its last closed file.
"""

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys

import pytest
from tools_support import ROOT, scenario, SCRIPTS, stop_group, tool_env, wait_for
import yaml

from uav_tactics_tools import bagio  # noqa: I100 (on sys.path through test/conftest.py)
from uav_tactics_tools.topics import contract_topics

N_MESSAGES = 120


def start_recorder(tmp_path: Path, bag: Path, split_s: float) -> subprocess.Popen:
    scen = tmp_path / 'scenario.yaml'
    scen.write_text(scenario('rec', 100.0))
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'/recorder': {'ros__parameters': {
        'scenario_file': str(scen), 'bag_dir': str(bag), 'split_s': split_s,
        'run_params_file': str(params), 'git_commit': 'test-commit'}}}))
    log = (tmp_path / 'recorder.log').open('w')
    return subprocess.Popen([sys.executable, str(SCRIPTS / 'record.py'), '--ros-args', '-r',
                             '__node:=recorder', '--params-file', str(params)],
                            env=tool_env(ROOT, int(os.environ['ROS_DOMAIN_ID'])),
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


class Publisher:
    """An in-process node with publishers on four CONTRACT topics (one of each QoS family)."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped
        from uav_tactics_control import ros_common
        from uav_tactics_msgs.msg import TacticDecision, TargetPacket
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('rec_test_pub', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.types = {'/uav1/setpoint': PointStamped, '/uav2/tactic': TacticDecision,
                      '/target_packets': TargetPacket, '/diagnostics': DiagnosticArray}
        qos = {'/uav1/setpoint': ros_common.SETPOINT_QOS, '/uav2/tactic': ros_common.TACTIC_QOS,
               '/target_packets': ros_common.TARGET_PACKETS_QOS,
               '/diagnostics': ros_common.DIAGNOSTICS_QOS}
        # The profiles of ros_common with a deep history: a reliable KEEP_LAST 1 writer may
        # overwrite a sample that a busy reader has not acknowledged yet; this tests the recorder.
        from rclpy.qos import QoSProfile
        deep = {t: QoSProfile(depth=500, reliability=q.reliability, durability=q.durability,
                              history=q.history) for t, q in qos.items()}
        self.pubs = {t: self.node.create_publisher(m, t, deep[t]) for t, m in self.types.items()}

    def matched(self) -> bool:
        self.executor.spin_once(timeout_sec=0.02)
        return all(p.get_subscription_count() >= 1 for p in self.pubs.values())

    def publish(self, k: int) -> None:
        for topic, pub in self.pubs.items():
            msg = self.types[topic]()
            if topic == '/uav1/setpoint':
                msg.point.x = float(k)
            elif topic == '/uav2/tactic':
                msg.uav_id = 2
                msg.fuzzy_output = math.nan
                msg.distance_m = float(k)
            elif topic == '/target_packets':
                msg.seq = max(k, 0)
            elif topic == '/diagnostics':
                # the recorder's own diagnostics (one status named /recorder) share the topic
                msg.header.frame_id = f'test{k}'
            pub.publish(msg)
        self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def read_back(bag: Path) -> tuple[dict[str, int], dict[str, int], dict[str, list]]:
    """Return (counts in metadata, counts read, messages) of a bag, deserializing every one."""
    from rosbags.highlevel import AnyReader
    store = bagio.make_typestore()
    read: dict[str, int] = {}
    msgs: dict[str, list] = {}
    with AnyReader([bag], default_typestore=store) as reader:
        meta = {c.topic: c.msgcount for c in reader.connections}
        for conn, _ts, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            read[conn.topic] = read.get(conn.topic, 0) + 1
            msgs.setdefault(conn.topic, []).append(msg)
        assert reader.message_count == sum(meta.values())
    return meta, read, msgs


@pytest.mark.ros
def test_recorder_writes_a_bag_that_reads_back_completely(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    rec = start_recorder(tmp_path, bag, split_s=0.5)
    pub = Publisher()
    try:
        wait_for(pub.matched, 30.0, 'the recorder to subscribe')

        def closed_counts() -> dict[str, int]:
            pub.executor.spin_once(timeout_sec=0.01)
            info = yaml.safe_load((bag / 'metadata.yaml').read_text())
            return {t['topic_metadata']['name']: t['message_count'] for t in
                    info['rosbag2_bagfile_information']['topics_with_message_count']}

        # Warm-up: seq -1 until the recorder has one of every topic in a closed file, so every
        # writer is matched on the recorder's side too (discovery is not symmetric).
        def warm() -> bool:
            pub.publish(-1)
            return all(closed_counts().get(t, 0) >= 1 for t in pub.types)
        wait_for(warm, 120.0, 'the recorder to record every topic', period_s=0.05)
        # No warm-up message left in flight: the closed counts stay put for three splits.
        last: list[dict[str, int]] = [{}]

        def settled() -> bool:
            now = closed_counts()
            now.pop('/diagnostics')  # the recorder's own diagnostics arrive every second
            same, last[0] = now == last[0], now
            return same
        wait_for(settled, 60.0, 'the warm-up to settle', period_s=1.5)
        before = closed_counts()
        for k in range(N_MESSAGES):
            pub.publish(k)
        try:
            wait_for(lambda: all(closed_counts()[t] >= before[t] + N_MESSAGES
                                 for t in pub.types), 120.0, 'the burst in closed files',
                     period_s=0.2)
        except AssertionError as exc:
            raise AssertionError(f'{exc}: before {before}, now {closed_counts()}') from None
        os.killpg(rec.pid, signal.SIGINT)
        assert rec.wait(timeout=20) == 0, (tmp_path / 'recorder.log').read_text()
    finally:
        pub.close()
        stop_group(rec)
    meta, read, msgs = read_back(bag)
    assert meta == read | {t: 0 for t in meta if t not in read}
    for topic in pub.types:
        if topic != '/diagnostics':
            assert read[topic] == before[topic] + N_MESSAGES, (topic, read)
    ours = [m.header.frame_id for m in msgs['/diagnostics'] if not m.status]
    assert ours[-N_MESSAGES:] == [f'test{k}' for k in range(N_MESSAGES)]
    assert ours[:-N_MESSAGES] == ['test-1'] * (len(ours) - N_MESSAGES)
    # the recorder reports itself on /diagnostics: per-topic counts, level OK while recording
    own = [m.status[0] for m in msgs['/diagnostics'] if m.status]
    assert own and all(st.name == '/recorder' and st.level == 0 for st in own)
    last_values = {kv.key: kv.value for kv in own[-1].values}
    assert int(last_values['received//uav1/setpoint']) >= N_MESSAGES
    # every message of the burst, once, in order (the warm-up ones carry -1)
    xs = [m.point.x for m in msgs['/uav1/setpoint'] if m.point.x >= 0.0]
    assert xs == [float(k) for k in range(N_MESSAGES)]
    ds = [m.distance_m for m in msgs['/uav2/tactic'] if m.distance_m >= 0.0]
    assert ds == [float(k) for k in range(N_MESSAGES)]
    assert len(msgs['/target_packets']) == read['/target_packets']
    assert math.isnan(msgs['/uav2/tactic'][0].fuzzy_output)
    names = {t.name for t in contract_topics((1, 2), (1,))}
    assert set(meta) == names
    custom = bagio.bag_custom_data(bag)
    assert custom['git_commit'] == 'test-commit' and 'name: rec' in custom['scenario']
    assert '/recorder' in custom['params']
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap' and len(info['relative_file_paths']) >= 2
    assert not list(bag.glob('.part_*')), 'scratch folders left after a clean stop'


@pytest.mark.ros
def test_a_sigkilled_recorder_leaves_a_bag_readable_up_to_its_last_split(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    rec = start_recorder(tmp_path, bag, split_s=0.3)
    pub = Publisher()
    try:
        wait_for(pub.matched, 30.0, 'the recorder to subscribe')
        k = 0

        def two_closed() -> bool:
            nonlocal k
            pub.publish(k)
            k += 1
            info = yaml.safe_load((bag / 'metadata.yaml').read_text())
            return len(info['rosbag2_bagfile_information']['relative_file_paths']) >= 2
        wait_for(two_closed, 30.0, 'two closed bag files', period_s=0.01)
        for _ in range(20):  # messages that only the open file holds
            pub.publish(k)
            k += 1
        os.killpg(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        pub.close()
        stop_group(rec)
    meta, read, _ = read_back(bag)
    total = sum(read.values())
    assert total == sum(meta.values()) > 0
    assert read['/uav1/setpoint'] < k  # the open file's messages are lost, the rest is readable


def test_split_writer_lists_only_closed_files_and_rejects_unknown_types(tmp_path: Path) -> None:
    store = bagio.make_typestore()
    topics = [('/uav1/setpoint', 'geometry_msgs/msg/PointStamped', 'SETPOINT_QOS')]
    with pytest.raises(ValueError, match='not in the typestore'):
        bagio.SplitBagWriter(tmp_path / 'x', [('/a', 'nope_msgs/msg/X', 'ODOM_QOS')], store)
    with pytest.raises(ValueError, match='unknown QoS profile'):
        bagio.SplitBagWriter(tmp_path / 'y', [('/a', 'std_msgs/msg/Empty', 'FAST_QOS')], store)
    custom = {'k': 'v', 'text': 'name: x\n  nested: "q"\n\ttab: [1, 2]\n'}
    w = bagio.SplitBagWriter(tmp_path / 'bag', topics, store, custom)
    w.open()
    msg = store.types['geometry_msgs/msg/PointStamped']
    hdr = store.types['std_msgs/msg/Header']
    t = store.types['builtin_interfaces/msg/Time']
    pt = store.types['geometry_msgs/msg/Point']
    for k in range(10):
        raw = store.serialize_cdr(msg(header=hdr(stamp=t(sec=k, nanosec=0), frame_id='world'),
                                      point=pt(x=float(k), y=0.0, z=1.0)), msg.__msgtype__)
        w.write('/uav1/setpoint', k * 10**9, raw)
        if k == 4:
            w.split()
    assert w.closed_files == ['bag_0.mcap'] and w.pending() == 5
    meta, read, _ = read_back(tmp_path / 'bag')
    assert read == {'/uav1/setpoint': 5} and meta['/uav1/setpoint'] == 5
    w.close()
    meta, read, msgs = read_back(tmp_path / 'bag')
    assert read == {'/uav1/setpoint': 10}
    assert [m.point.x for m in msgs['/uav1/setpoint']] == [float(k) for k in range(10)]
    info = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['bag_0.mcap', 'bag_1.mcap']
    assert info['duration']['nanoseconds'] == 9 * 10**9
    assert [f['message_count'] for f in info['files']] == [5, 5]
    assert info['custom_data'] == custom


def test_a_msg_file_edited_since_the_build_is_refused(tmp_path: Path) -> None:
    store = bagio.make_typestore()
    folder = tmp_path / 'share' / 'uav_tactics_msgs' / 'msg'
    folder.mkdir(parents=True)
    name = 'uav_tactics_msgs/msg/TacticDecision'
    good = {'type_hashes': [{'type_name': name, 'hash_string': store.hash_rihs01(name)}]}
    (folder / 'TacticDecision.json').write_text(json.dumps(good))
    bagio.check_built_types(store, [str(tmp_path)])
    bad = {'type_hashes': [{'type_name': name, 'hash_string': 'RIHS01_' + '0' * 64}]}
    (folder / 'TacticDecision.json').write_text(json.dumps(bad))
    with pytest.raises(ValueError, match='TacticDecision.msg differs from the built type'):
        bagio.check_built_types(store, [str(tmp_path)])


@pytest.mark.ros
def test_a_stalled_recorder_loses_no_setpoint_of_the_deep_writer(tmp_path: Path) -> None:
    """
    Issue 6: a reliable KEEP_LAST(1) writer replaces what a stalled reader has not acknowledged.

    The recorder is stopped (SIGSTOP: every thread, DDS's too, as a descheduled process on a
    loaded machine) for 1 s while setpoints go out at 50 Hz with the controller's writer profile
    (ros_common.SETPOINT_PUB_QOS): once it runs again, every setpoint must reach the bag, in order.
    """
    from geometry_msgs.msg import PointStamped
    from uav_tactics_control import ros_common
    bag = tmp_path / 'bag'
    rec = start_recorder(tmp_path, bag, split_s=1.0)
    pub = Publisher()
    sp = pub.node.create_publisher(PointStamped, '/uav1/setpoint', ros_common.SETPOINT_PUB_QOS)
    try:
        assert ros_common.SETPOINT_PUB_QOS.depth >= 60 and ros_common.SETPOINT_QOS.depth == 1

        def send(x: float) -> None:
            msg = PointStamped()
            msg.header.frame_id = 'world'
            msg.point.x = x
            sp.publish(msg)
            pub.executor.spin_once(timeout_sec=0.02)
        wait_for(lambda: sp.get_subscription_count() >= 1, 30.0, 'the recorder to subscribe')

        def warm() -> bool:
            send(-1.0)
            info = yaml.safe_load((bag / 'metadata.yaml').read_text())
            return any(t['topic_metadata']['name'] == '/uav1/setpoint' and t['message_count']
                       for t in info['rosbag2_bagfile_information']['topics_with_message_count'])
        wait_for(warm, 120.0, 'a first setpoint in a closed file', period_s=0.05)
        n = 0
        for phase in ('before', 'stopped', 'after'):
            if phase == 'stopped':
                os.killpg(rec.pid, signal.SIGSTOP)
            for _ in range(50):
                send(float(n))
                n += 1
            if phase == 'stopped':
                os.killpg(rec.pid, signal.SIGCONT)
        for _ in range(100):  # time to repair, then a clean stop that drains what is queued
            pub.executor.spin_once(timeout_sec=0.02)
        os.killpg(rec.pid, signal.SIGINT)
        assert rec.wait(timeout=30) == 0, (tmp_path / 'recorder.log').read_text()
    finally:
        pub.close()
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGCONT)
        stop_group(rec)
    _meta, _read, msgs = read_back(bag)
    xs = [m.point.x for m in msgs['/uav1/setpoint'] if m.point.x >= 0.0]
    assert xs == [float(k) for k in range(n)], f'{len(xs)} of {n} setpoints recorded'


def test_an_aborted_bag_lists_exactly_its_closed_files(tmp_path: Path) -> None:
    store = bagio.make_typestore()
    topics = [('/uav1/setpoint', 'geometry_msgs/msg/PointStamped', 'SETPOINT_QOS')]
    msg = store.types['geometry_msgs/msg/PointStamped']
    hdr = store.types['std_msgs/msg/Header']
    t = store.types['builtin_interfaces/msg/Time']
    pt = store.types['geometry_msgs/msg/Point']

    def raw(k: int) -> bytes:
        return store.serialize_cdr(msg(header=hdr(stamp=t(sec=k, nanosec=0), frame_id='world'),
                                       point=pt(x=float(k), y=0.0, z=1.0)), msg.__msgtype__)
    # a write error in the open part: the part is discarded, the closed one stays listed
    w = bagio.SplitBagWriter(tmp_path / 'a', topics, store)
    w.open()
    for k in range(6):
        w.write('/uav1/setpoint', k * 10**9, raw(k))
        if k == 2:
            w.split()
    w.abort()
    assert w.failed and w.closed_files == ['a_0.mcap'] and w.totals() == {'/uav1/setpoint': 3}
    with pytest.raises(RuntimeError, match='aborted after a write error'):
        w.write('/uav1/setpoint', 0, raw(0))
    meta, read, _ = read_back(tmp_path / 'a')
    assert read == meta == {'/uav1/setpoint': 3}
    assert sorted(p.name for p in (tmp_path / 'a').iterdir()) == ['a_0.mcap', 'metadata.yaml']
    # metadata.yaml cannot be rewritten either (a full disk): the previous one stays and the
    # closed file it does not list is removed
    w = bagio.SplitBagWriter(tmp_path / 'b', topics, store)
    w.open()
    w.write('/uav1/setpoint', 0, raw(0))
    w.split()
    w.write('/uav1/setpoint', 10**9, raw(1))
    real = w._write_metadata

    def full_disk() -> None:
        raise OSError(28, 'No space left on device')
    w._write_metadata = full_disk  # type: ignore[method-assign]
    with pytest.raises(OSError):
        w.split()
    assert (tmp_path / 'b' / 'b_1.mcap').exists()
    w.abort()
    w._write_metadata = real  # type: ignore[method-assign]
    assert w.closed_files == ['b_0.mcap'] and not (tmp_path / 'b' / 'b_1.mcap').exists()
    meta, read, _ = read_back(tmp_path / 'b')
    assert read == meta == {'/uav1/setpoint': 1}
