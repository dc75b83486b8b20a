"""
Durability of a recorded run beyond the recorder's own (issue 7 item 4).

Through the launcher and the real lockstep graph: a launcher killed with SIGKILL leaves a bag
that the rosbags reader opens completely, its last split closed by the recorder on its
parent-death signal (SIGTERM, scripts/record.py); a full disk (a tmpfs of 300 KB mounted at the
record folder in a private mount namespace) stops the recording with one clear error, the
recorder reports the stop on /diagnostics and stays up, and the mission runs to its end.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest
from tools_support import ROOT, SCRIPTS, stop_group, tool_env, wait_for
import yaml

from uav_tactics_tools import bagio  # noqa: I100 (on sys.path through test/conftest.py)
from uav_tactics_tools.supervisor import pid_alive

pytestmark = pytest.mark.ros
TMPFS_SIZE = '300k'


def read_back(bag: Path) -> tuple[dict[str, int], dict[str, int], list[str]]:
    """Return (counts of metadata.yaml, counts read, listed files), deserializing every message."""
    from rosbags.highlevel import AnyReader
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    files = list(info['relative_file_paths'])
    for f in files:
        assert (bag / f).is_file(), f'{f} listed but missing'
    meta = {t['topic_metadata']['name']: t['message_count']
            for t in info['topics_with_message_count']}
    read: dict[str, int] = {}
    with AnyReader([bag], default_typestore=bagio.make_typestore()) as reader:
        for conn, _ts, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            read[conn.topic] = read.get(conn.topic, 0) + 1
    assert sum(meta.values()) == info['message_count'] == sum(read.values())
    assert {t: n for t, n in meta.items() if n} == read
    assert sum(f['message_count'] for f in info['files']) == info['message_count']
    return meta, read, files


def listed(bag: Path) -> tuple[int, int]:
    """Return (closed files, messages) of a bag's current metadata.yaml; (0, 0) if unreadable."""
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    except (OSError, yaml.YAMLError, TypeError, KeyError):
        return 0, 0
    return len(info['relative_file_paths']), int(info['message_count'])


def listed_count(bag: Path, topic: str) -> int:
    """Return the messages of ``topic`` in the closed files of a bag (0 if unreadable)."""
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        return sum(int(t['message_count']) for t in info['topics_with_message_count']
                   if t['topic_metadata']['name'] == topic)
    except (OSError, yaml.YAMLError, TypeError, KeyError, ValueError):
        return 0


def test_a_sigkilled_launcher_leaves_a_complete_bag(tmp_path: Path) -> None:
    run = tmp_path / 'run'
    bag = run / 'bag'
    log = (tmp_path / 'launcher.log').open('w')
    proc = subprocess.Popen(
        [sys.executable, str(SCRIPTS / 'launch_sim.py'), '--scenario', 'paper_sim',
         '--run-dir', str(run), '--record', str(bag), '--split-s', '1.0', '--quiet'],
        env=tool_env(ROOT, int(os.environ['ROS_DOMAIN_ID'])), stdout=log,
        stderr=subprocess.STDOUT, start_new_session=True)
    pids: dict[str, int] = {}
    try:
        def running() -> bool:
            try:
                procs = json.loads((run / 'processes.json').read_text())
            except (OSError, ValueError):
                return False
            pids.update({k: p['pid'] for k, p in procs.items()})
            # a split closed after the mission started: the start barrier's odometry of t = 0
            # fills splits too, so wait for setpoints of every UAV in the closed files
            return 'recorder' in pids and listed(bag)[0] >= 2 and all(
                listed_count(bag, f'/uav{i}/setpoint') > 0 for i in (1, 2, 3))
        wait_for(running, 240.0, 'a running, recorded mission (setpoints in closed splits)',
                 period_s=0.2)
        assert len(pids) == 1 + 3 * 2 + 1 and all(pid_alive(p) for p in pids.values())
        before_files, before_msgs = listed(bag)
        os.kill(proc.pid, signal.SIGKILL)  # the launcher only: its children die by PDEATHSIG
        proc.wait(timeout=10)
        wait_for(lambda: not any(pid_alive(p) for p in pids.values()), 30.0,
                 'every child of the launcher to be gone')
    finally:
        stop_group(proc)
        for p in pids.values():
            if pid_alive(p):
                os.killpg(p, signal.SIGKILL)
        log.close()
    meta, read, files = read_back(bag)
    # the recorder closed its open split on its parent-death signal (its log lines went to the
    # dead launcher's pipe): no scratch part left (a SIGKILLed recorder leaves its open part in
    # .part_<n>), and more than the splits closed before the kill
    assert not list(bag.glob('.part_*')), sorted(p.name for p in bag.iterdir())
    assert len(files) > before_files and sum(read.values()) > before_msgs, (files, before_msgs)
    for i in (1, 2, 3):
        assert read[f'/uav{i}/setpoint'] > 0 and read[f'/uav{i}/odom'] > 0


def _mount_refused(folder: Path) -> str:
    """Return why a tmpfs cannot be mounted in a private mount namespace ('' when it can)."""
    try:
        res = subprocess.run(
            ['unshare', '--mount', '--propagation', 'private', 'sh', '-c',
             f'mount -t tmpfs -o size={TMPFS_SIZE} tmpfs "$1" && umount "$1"', 'sh',
             str(folder)], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f'unshare --mount failed: {exc}'
    if res.returncode != 0:
        return f'mounting a tmpfs in a private mount namespace is refused: {res.stderr.strip()}'
    return ''


class DiagnosticsListener:
    """An in-process node that keeps the recorder's statuses from /diagnostics."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from diagnostic_msgs.msg import DiagnosticArray
        from uav_tactics_control import ros_common
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('durability_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.statuses: list = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_msg,
                                      ros_common.DIAGNOSTICS_QOS)

    def _on_msg(self, msg: object) -> None:
        self.statuses += [s for s in msg.status if s.name == '/recorder']

    def spin(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def test_a_full_disk_stops_the_recording_not_the_mission(tmp_path: Path) -> None:
    small = tmp_path / 'small'
    small.mkdir()
    why = _mount_refused(small)
    if why:
        pytest.skip(why)
    run = tmp_path / 'run'
    copy = tmp_path / 'bag_copy'
    duration_s = 20.0
    # The tmpfs exists only in the launcher's mount namespace: the bag is copied out before the
    # namespace goes away.
    script = (f'mount -t tmpfs -o size={TMPFS_SIZE} tmpfs "$1" || exit 97; small="$1"; '
              'copy="$2"; shift 2; "$@"; rc=$?; cp -a "$small/bag" "$copy"; exit $rc')
    cmd = ['unshare', '--mount', '--propagation', 'private', 'sh', '-c', script, 'sh',
           str(small), str(copy), sys.executable, str(SCRIPTS / 'launch_sim.py'), '--scenario',
           'paper_sim', '--duration', str(duration_s), '--run-dir', str(run), '--record',
           str(small / 'bag'), '--split-s', '0.5', '--quiet']
    log_path = tmp_path / 'launcher.log'
    log = log_path.open('w')
    listener = DiagnosticsListener()
    proc = subprocess.Popen(cmd, env=tool_env(ROOT, int(os.environ['ROS_DOMAIN_ID'])),
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 480.0
        while proc.poll() is None and time.monotonic() < deadline:
            listener.spin(0.5)
        assert proc.poll() is not None, 'the launcher did not finish in 480 s'
    finally:
        listener.close()
        stop_group(proc)
        log.close()
    out = log_path.read_text()
    # The mission ran to its end, but its bag is incomplete: the run is reported as failed
    # (exit 1), with the recorder's cause.
    assert proc.returncode == 1, out[-3000:]
    summary = json.loads((run / 'launch.json').read_text())
    assert summary['outcome'] == 'mission_end' and not summary['ok'], summary
    assert summary['mission_s'] >= duration_s, summary
    assert summary['recording_stopped'] == 'No space left on device (ENOSPC)', summary
    assert summary['failures'] == ['recording stopped: No space left on device (ENOSPC) (the bag '
                                   'keeps its closed files)'], summary
    assert 'the recorder stopped recording (No space left on device (ENOSPC))' in out, out[-3000:]
    rec_log = (run / 'logs' / 'recorder.log').read_text()
    stops = [ln for ln in rec_log.splitlines() if 'recording stopped: bag' in ln]
    assert len(stops) == 1, rec_log
    assert f'{small}/bag' in stops[0] and 'No space left on device (ENOSPC)' in stops[0], stops
    # the recorder stayed up to the end: the launcher stopped it with the others, it closed
    assert 'bag closed' in rec_log and 'recording stopped: No space left' in rec_log, rec_log
    # the bag lists exactly its readable files
    meta, read, files = read_back(copy)
    assert not list(copy.glob('.part_*')) and not (copy / 'metadata.yaml.tmp').exists()
    assert sorted(p.name for p in copy.glob('*.mcap')) == sorted(files)
    # the stop on /diagnostics: level ERROR with the cause, after OK while recording
    levels = [int.from_bytes(s.level, 'little') for s in listener.statuses]
    errors = [s for s in listener.statuses if s.level == b'\x02']
    assert errors, f'no ERROR status of /recorder on /diagnostics; levels seen {levels}'
    values = {kv.key: kv.value for kv in errors[-1].values}
    assert values['stopped'] == 'No space left on device (ENOSPC)'
    assert int(values['write_errors']) == 1
    assert int(values['recorded_closed']) == sum(read.values())
    assert 'recording stopped' in errors[-1].message
