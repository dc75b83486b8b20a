"""
Bags of uav_tactics: the typestore, the split writer, and the reader used by the report.

Pure module (rosbags + numpy; no rclpy). The typestore is ROS 2 Jazzy's plus our message types
registered from ``src/uav_tactics_msgs/msg/*.msg``. :class:`SplitBagWriter` writes a rosbag2 bag
(MCAP storage, message definitions embedded) as a sequence of closed MCAP files: rosbags 0.11.9's
``Writer`` writes exactly one storage file per bag, so every split is written by its own
``Writer`` in a scratch folder, its ``.mcap`` file moved into the bag folder once closed, and the
bag's ``metadata.yaml`` (listing only closed files) rewritten atomically. A recorder killed with
SIGKILL thus leaves a bag that ``AnyReader`` opens, up to the last closed file.
"""

import dataclasses
import json
import os
from pathlib import Path
import shutil
from typing import Any, Iterable

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml

__all__ = [
    'QOS_PROFILES',
    'SplitBagWriter',
    'bag_custom_data',
    'make_typestore',
    'read_messages',
]

BAG_VERSION = 9

_INF = QosTime(sec=9223372036, nsec=854775807)


def _qos(depth: int, reliable: bool, transient: bool) -> Qos:
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=(QosDurability.TRANSIENT_LOCAL if transient
                           else QosDurability.VOLATILE),
               deadline=_INF, lifespan=_INF, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INF, avoid_ros_namespace_conventions=False)


# The offered QoS of each profile of uav_tactics_control.ros_common, as stored in the bag (so that
# `ros2 bag play` offers what the publishers offered).
QOS_PROFILES: dict[str, Qos] = {
    'ODOM_QOS': _qos(1, False, False),
    'SETPOINT_QOS': _qos(1, True, False),
    'TACTIC_QOS': _qos(1, True, True),
    'CONTROLLER_STATE_QOS': _qos(1, True, True),
    'TARGET_PACKETS_QOS': _qos(50, True, False),
    'DIAGNOSTICS_QOS': _qos(10, True, False),
    'MISSION_START_QOS': _qos(1, True, True),
    'EMERGENCY_STOP_QOS': _qos(1, True, True),
    'CLOCK_QOS': _qos(1, False, False),
}


def _msg_dir(root: Path | None) -> Path:
    if root is None:
        root = Path(os.environ.get('UAV_TACTICS_ROOT') or Path(__file__).resolve().parents[2])
    return Path(root) / 'src' / 'uav_tactics_msgs' / 'msg'


def make_typestore(root: Path | None = None) -> Any:
    """
    Return the ROS 2 Jazzy typestore with every ``uav_tactics_msgs`` message registered.

    The definitions are read from ``<root>/src/uav_tactics_msgs/msg/*.msg``.
    """
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    folder = _msg_dir(root)
    files = sorted(folder.glob('*.msg'))
    if not files:
        raise FileNotFoundError(f'{folder}: no .msg files')
    for f in files:
        types.update(get_types_from_msg(f.read_text(encoding='utf-8'),
                                        f'uav_tactics_msgs/msg/{f.stem}'))
    store.register(types)
    return store


def check_built_types(store: Any, prefixes: Iterable[str] | None = None) -> None:
    """
    Check that the typestore's uav_tactics_msgs types are the ones the workspace was built with.

    The built type hashes are read from ``<prefix>/share/uav_tactics_msgs/msg/<Type>.json``
    (rosidl's type descriptions) of the first prefix of AMENT_PREFIX_PATH that has them. A
    ``.msg`` file edited since the last build would make the bag's embedded definitions disagree
    with the bytes on the wire; this raises ValueError naming the type instead.
    """
    if prefixes is None:
        prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(':') if p]
    for prefix in prefixes:
        folder = Path(prefix) / 'share' / 'uav_tactics_msgs' / 'msg'
        files = sorted(folder.glob('*.json'))
        if not files:
            continue
        for f in files:
            name = f'uav_tactics_msgs/msg/{f.stem}'
            built = {h['type_name']: h['hash_string']
                     for h in json.loads(f.read_text(encoding='utf-8'))['type_hashes']}
            if name in store.fielddefs and built.get(name) != store.hash_rihs01(name):
                raise ValueError(f'{name}: src/uav_tactics_msgs/msg/{f.stem}.msg differs from '
                                 f'the built type ({folder}); run scripts/setup')
        return


@dataclasses.dataclass
class _Part:
    index: int
    writer: Any
    scratch: Path
    connections: dict[str, Any]
    counts: dict[str, int]
    start_ns: int = 2**63 - 1
    end_ns: int = 0


class SplitBagWriter:
    """
    Write a rosbag2 bag (MCAP) as a sequence of closed files, metadata rewritten at each split.

    Parameters
    ----------
    bag_dir
        The bag folder (must not exist).
    topics
        ``(name, msgtype, qos_name)`` of every topic (``qos_name`` a key of
        :data:`QOS_PROFILES`); every part declares every topic.
    typestore
        From :func:`make_typestore`.
    custom_data
        String values stored in metadata.yaml's ``custom_data``.

    """

    def __init__(self, bag_dir: Path, topics: Iterable[tuple[str, str, str]], typestore: Any,
                 custom_data: dict[str, str] | None = None) -> None:
        self.bag_dir = Path(bag_dir)
        self._topics = [(t, m, q) for t, m, q in topics]
        self._store = typestore
        self.custom_data = dict(custom_data or {})
        self._part: _Part | None = None
        self._closed: list[dict[str, Any]] = []
        self._totals: dict[str, int] = {t: 0 for t, _, _ in self._topics}
        self._next = 0
        self._types = {t: m for t, m, _ in self._topics}
        self._qos = {t: q for t, _, q in self._topics}
        for t, m, q in self._topics:
            if q not in QOS_PROFILES:
                raise ValueError(f'topic {t}: unknown QoS profile {q!r}')
            if m not in typestore.fielddefs:
                raise ValueError(f'topic {t}: type {m} is not in the typestore')

    @property
    def closed_files(self) -> list[str]:
        """Return the names of the closed storage files, in order."""
        return [f['path'] for f in self._closed]

    def open(self) -> None:  # noqa: A003 (the rosbags Writer's name)
        """Create the bag folder, write an empty metadata.yaml, open the first part."""
        self.bag_dir.mkdir(parents=True, exist_ok=False)
        self._write_metadata()
        self._open_part()

    def _open_part(self) -> None:
        index = self._next
        self._next += 1
        scratch = self.bag_dir / f'.part_{index}'
        writer = Writer(scratch, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        conns = {}
        for t, m, q in self._topics:
            conns[t] = writer.add_connection(t, m, typestore=self._store,
                                             offered_qos_profiles=[QOS_PROFILES[q]])
        self._part = _Part(index=index, writer=writer, scratch=scratch, connections=conns,
                           counts={t: 0 for t, _, _ in self._topics})

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message of ``topic`` received at ``timestamp_ns``."""
        part = self._part
        if part is None:
            raise RuntimeError('the bag is not open')
        part.writer.write(part.connections[topic], int(timestamp_ns), data)
        part.counts[topic] += 1
        part.start_ns = min(part.start_ns, int(timestamp_ns))
        part.end_ns = max(part.end_ns, int(timestamp_ns))

    def totals(self) -> dict[str, int]:
        """Return the message count per topic over the closed files."""
        return dict(self._totals)

    def pending(self) -> int:
        """Return the number of messages of the open part (not yet readable)."""
        return sum(self._part.counts.values()) if self._part is not None else 0

    def split(self, reopen: bool = True) -> None:
        """Close the current part (if it holds messages), list it, start a new one."""
        part = self._part
        if part is None:
            return
        if sum(part.counts.values()) == 0 and reopen:
            return
        part.writer.close()
        name = f'{self.bag_dir.name}_{part.index}.mcap'
        os.replace(part.scratch / f'{part.scratch.name}.mcap', self.bag_dir / name)
        shutil.rmtree(part.scratch, ignore_errors=True)
        count = sum(part.counts.values())
        if count:
            self._closed.append({'path': name, 'start_ns': part.start_ns,
                                 'duration_ns': max(0, part.end_ns - part.start_ns),
                                 'count': count})
            for t, c in part.counts.items():
                self._totals[t] += c
        else:
            (self.bag_dir / name).unlink()
        self._part = None
        self._write_metadata()
        if reopen:
            self._open_part()

    def close(self) -> None:
        """Close the last part and write the final metadata.yaml."""
        self.split(reopen=False)

    def _write_metadata(self) -> None:
        start = min((f['start_ns'] for f in self._closed), default=0)
        end = max((f['start_ns'] + f['duration_ns'] for f in self._closed), default=0)
        total = sum(f['count'] for f in self._closed)
        info = {
            'version': BAG_VERSION,
            'storage_identifier': 'mcap',
            'relative_file_paths': [f['path'] for f in self._closed],
            'duration': {'nanoseconds': max(0, end - start)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': total,
            'topics_with_message_count': [
                {'topic_metadata': {
                    'name': t, 'type': m, 'serialization_format': 'cdr',
                    'offered_qos_profiles': dump_qos_v9([QOS_PROFILES[q]]),
                    'type_description_hash': self._store.hash_rihs01(m)},
                 'message_count': self._totals[t]}
                for t, m, q in self._topics],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': f['path'],
                       'starting_time': {'nanoseconds_since_epoch': f['start_ns']},
                       'duration': {'nanoseconds': f['duration_ns']},
                       'message_count': f['count']} for f in self._closed],
            'custom_data': self.custom_data or None,
            'ros_distro': 'jazzy',
        }
        text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
        tmp = self.bag_dir / 'metadata.yaml.tmp'
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, self.bag_dir / 'metadata.yaml')


def bag_custom_data(bag_dir: Path) -> dict[str, str]:
    """Return the ``custom_data`` of a bag's metadata.yaml (empty when there is none)."""
    data = yaml.safe_load((Path(bag_dir) / 'metadata.yaml').read_text(encoding='utf-8'))
    return dict(data['rosbag2_bagfile_information'].get('custom_data') or {})


def read_messages(bag_dir: Path, topics: Iterable[str] | None = None,
                  typestore: Any = None) -> Iterable[tuple[str, int, Any]]:
    """
    Yield ``(topic, log_time_ns, message)`` of a bag, every message deserialized.

    Parameters
    ----------
    bag_dir
        The bag folder.
    topics
        Only these topics (default: every topic).
    typestore
        Default :func:`make_typestore`.

    """
    from rosbags.highlevel import AnyReader
    store = typestore if typestore is not None else make_typestore()
    with AnyReader([Path(bag_dir)], default_typestore=store) as reader:
        wanted = set(topics) if topics is not None else None
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        for conn, ts, raw in reader.messages(connections=conns):
            yield conn.topic, ts, reader.deserialize(raw, conn.msgtype)


def dumps_params(params: dict[str, Any]) -> str:
    """Return ``params`` as JSON text (custom_data values must be strings)."""
    return json.dumps(params, sort_keys=True)
