"""
Bags of uav_tactics: the typestore, the split writer, and the reader used by the report.

Pure module (rosbags + numpy; no rclpy). The typestore is ROS 2 Jazzy's plus our message types
registered from ``src/uav_tactics_msgs/msg/*.msg``. :class:`SplitBagWriter` writes a rosbag2 bag
(MCAP storage, message definitions embedded) as a sequence of closed MCAP files: rosbags 0.11.9's
``Writer`` writes exactly one storage file per bag, so every split is written in a scratch folder
by rosbags' MCAP storage writer (``McapWriter``, what ``Writer`` uses inside), its ``.mcap`` file
moved into the bag folder once closed, and the bag's ``metadata.yaml`` (listing only closed
files) rewritten atomically. The storage writer is used directly because ``Writer`` costs ~200 us
per message (it scans its connection list on every write) and seconds per split on a loaded
machine (ruamel.yaml dumps of every topic's QoS at each open and of the metadata at each close);
the recorder takes no message meanwhile, and a stalled recorder loses samples (issue 6). For the
same reason the per-topic block of metadata.yaml is rendered once and filled in with the counts.
A recorder killed with SIGKILL thus leaves a bag that ``AnyReader`` opens, up to the last closed
file. After a write error (a full disk: ENOSPC) :meth:`SplitBagWriter.abort` discards the open
part and leaves a metadata.yaml that lists exactly the closed, readable files.
"""

import dataclasses
from io import StringIO
import json
import os
from pathlib import Path
import shutil
from typing import Any, Iterable

from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition
from rosbags.interfaces import MessageDefinitionFormat, Qos, QosDurability, QosHistory
from rosbags.interfaces import QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
from ruamel.yaml import YAML
import yaml

__all__ = [
    'QOS_PROFILES',
    'SplitBagWriter',
    'bag_custom_data',
    'make_typestore',
    'read_messages',
]

BAG_VERSION = 9
_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)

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


def _qos_text(qos: Qos) -> str:
    """Return the offered QoS as an MCAP channel stores it (what rosbags' Writer writes)."""
    stream = StringIO()
    dumper = YAML(typ='safe')
    dumper.default_flow_style = False
    dumper.dump(dump_qos_v9([qos]), stream)
    return stream.getvalue().strip()


@dataclasses.dataclass
class _Part:
    index: int
    writer: Any  # rosbags' McapWriter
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
        self._listed: list[dict[str, Any]] = []  # the closed files of metadata.yaml on disk
        self._totals: dict[str, int] = {t: 0 for t, _, _ in self._topics}
        self._next = 0
        self.failed = False
        self._types = {t: m for t, m, _ in self._topics}
        self._qos = {t: q for t, _, q in self._topics}
        for t, m, q in self._topics:
            if q not in QOS_PROFILES:
                raise ValueError(f'topic {t}: unknown QoS profile {q!r}')
            if m not in typestore.fielddefs:
                raise ValueError(f'topic {t}: type {m} is not in the typestore')
        # the connections of every part, built once (message definitions, hashes, QoS text)
        self._qos_texts = {q: _qos_text(QOS_PROFILES[q]) for _, _, q in self._topics}
        self._connections: dict[str, Connection] = {}
        for cid, (t, m, q) in enumerate(self._topics, start=1):
            msgdef, _ = typestore.generate_msgdef(m, ros_version=2)
            fmt = (MessageDefinitionFormat.IDL if msgdef.startswith('=' * 80 + '\nIDL: ')
                   else MessageDefinitionFormat.MSG)
            self._connections[t] = Connection(
                id=cid, topic=t, msgtype=m, msgdef=MessageDefinition(fmt, msgdef),
                digest=typestore.hash_rihs01(m), msgcount=0,
                ext=ConnectionExtRosbag2(serialization_format='cdr',
                                         offered_qos_profiles=[QOS_PROFILES[q]]),
                owner=self)
        self._topic_yaml = [self._topic_template(t, m, q) for t, m, q in self._topics]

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
        scratch.mkdir()
        writer = McapWriter(scratch, CompressionMode.NONE)
        types: set[str] = set()
        for t, m, q in self._topics:
            conn = self._connections[t]
            if m not in types:
                writer.add_msgtype(conn)
                types.add(m)
            writer.add_connection(conn, self._qos_texts[q])
        conns = self._connections
        self._part = _Part(index=index, writer=writer, scratch=scratch, connections=conns,
                           counts={t: 0 for t, _, _ in self._topics})

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialized (CDR) message of ``topic`` received at ``timestamp_ns``."""
        part = self._part
        if part is None:
            raise RuntimeError('the bag is not open' if not self.failed
                               else 'the bag was aborted after a write error')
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
        name = f'{self.bag_dir.name}_{part.index}.mcap'
        part.writer.close(BAG_VERSION, self._part_metadata(part, name))
        os.replace(part.scratch / f'{part.scratch.name}.mcap', self.bag_dir / name)
        shutil.rmtree(part.scratch, ignore_errors=True)
        count = sum(part.counts.values())
        if count:
            self._closed.append({'path': name, 'start_ns': part.start_ns,
                                 'duration_ns': max(0, part.end_ns - part.start_ns),
                                 'count': count, 'counts': dict(part.counts)})
        else:
            (self.bag_dir / name).unlink()
        self._part = None
        self._write_metadata()
        if reopen:
            self._open_part()

    def close(self) -> None:
        """Close the last part and write the final metadata.yaml."""
        self.split(reopen=False)

    def abort(self) -> None:
        """
        Give up after a write error (e.g. ENOSPC): keep only what is closed and listed.

        The open part is discarded (its file descriptor closed, so that its space is freed even
        on a tmpfs, and its scratch folder removed); then metadata.yaml is rewritten with every
        closed file. When even that fails, the metadata.yaml on disk (the one of the previous
        split) stays, and the closed files it does not list are removed, so the bag always lists
        exactly its readable files. Never raises; further writes are refused.
        """
        self.failed = True
        part, self._part = self._part, None
        if part is not None:
            try:
                part.writer.abort()
            except Exception:  # noqa: BLE001 (a flush of a full disk; the descriptor is closed)
                pass
        for scratch in self.bag_dir.glob('.part_*'):
            shutil.rmtree(scratch, ignore_errors=True)
        (self.bag_dir / 'metadata.yaml.tmp').unlink(missing_ok=True)
        try:
            self._write_metadata()
        except OSError:
            (self.bag_dir / 'metadata.yaml.tmp').unlink(missing_ok=True)
            listed = {f['path'] for f in self._listed}
            for f in self._closed:
                if f['path'] not in listed:
                    (self.bag_dir / f['path']).unlink(missing_ok=True)
            self._closed = list(self._listed)
            self._recount()

    def _recount(self) -> None:
        self._totals = {t: 0 for t, _, _ in self._topics}
        for f in self._closed:
            for t, c in f['counts'].items():
                self._totals[t] += c

    def _topic_template(self, topic: str, msgtype: str, qos: str) -> tuple[str, str]:
        """Return the metadata.yaml lines of one topic, split where its message count goes."""
        mark = -918273645
        entry = [{'topic_metadata': {
            'name': topic, 'type': msgtype, 'serialization_format': 'cdr',
            'offered_qos_profiles': dump_qos_v9([QOS_PROFILES[qos]]),
            'type_description_hash': self._connections[topic].digest},
            'message_count': mark}]
        text = yaml.dump(entry, Dumper=_DUMPER, sort_keys=False, default_flow_style=False)
        text = ''.join('  ' + line for line in text.splitlines(keepends=True))
        pre, post = text.split(str(mark))
        return pre, post

    def _render(self, info: dict[str, Any], totals: dict[str, int], indent: str) -> str:
        """Return ``info`` as YAML, with the per-topic block filled in from the templates."""
        head = yaml.dump(info, Dumper=_DUMPER, sort_keys=False, default_flow_style=False)
        topics = ''.join(pre + str(totals[t]) + post
                         for (pre, post), (t, _, _) in zip(self._topic_yaml, self._topics))
        return (head + 'topics_with_message_count:\n' + topics).replace('\n', '\n' + indent) \
            .rstrip() + '\n'

    def _part_metadata(self, part: _Part, name: str) -> str:
        """Return the rosbag2 metadata of one part alone (stored inside its MCAP file)."""
        count = sum(part.counts.values())
        entry = {'path': name, 'start_ns': part.start_ns if count else 0,
                 'duration_ns': max(0, part.end_ns - part.start_ns), 'count': count,
                 'counts': part.counts}
        return self._render(self._info([entry]), part.counts, '').strip()

    def _write_metadata(self) -> None:
        self._recount()
        # libyaml's dumper when there is one, and the topics from their templates: the
        # pure-Python dump of a swarm's 45 topics takes seconds on a loaded machine, and the
        # recorder takes no messages meanwhile
        text = 'rosbag2_bagfile_information:\n  ' + self._render(
            self._info(self._closed), self._totals, '  ')
        tmp = self.bag_dir / 'metadata.yaml.tmp'
        tmp.write_text(text, encoding='utf-8')
        os.replace(tmp, self.bag_dir / 'metadata.yaml')
        self._listed = list(self._closed)

    def _info(self, closed: list[dict[str, Any]]) -> dict[str, Any]:
        start = min((f['start_ns'] for f in closed), default=0)
        end = max((f['start_ns'] + f['duration_ns'] for f in closed), default=0)
        total = sum(f['count'] for f in closed)
        return {
            'version': BAG_VERSION,
            'storage_identifier': 'mcap',
            'relative_file_paths': [f['path'] for f in closed],
            'duration': {'nanoseconds': max(0, end - start)},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': total,
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': f['path'],
                       'starting_time': {'nanoseconds_since_epoch': f['start_ns']},
                       'duration': {'nanoseconds': f['duration_ns']},
                       'message_count': f['count']} for f in closed],
            'custom_data': self.custom_data or None,
            'ros_distro': 'jazzy',
        }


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
