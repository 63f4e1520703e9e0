"""MCAP recording of ROS 2 topics, in the layout `ros2 bag record -s mcap` writes.

What a reader sees (Foxglove, `ros2 bag info/play`, mcap-ros2-support, the `mcap` CLI):
  - header profile ``ros2``; one schema per message type, named ``pkg/msg/Name``, encoding
    ``ros2msg``, whose text is the type's .msg file followed by each dependency, depth first
    in sorted order, as ``\\n`` + 80 ``=`` + ``\\nMSG: pkg/Name\\n`` + its .msg file: rosbag2's
    LocalMessageDefinitionSource, byte for byte;
  - one channel per topic, message encoding ``cdr``, with rosbag2's channel metadata
    ``offered_qos_profiles`` (the publishers' QoS, YAML with string policies, as Jazzy writes
    it) and ``topic_type_hash`` (RIHS01, from the type's installed .json description);
  - messages as CDR bytes (rclpy.serialization), log_time = receive time and publish_time =
    the header stamp (the receive time for types without a header or with a zero stamp),
    nanoseconds; chunked, uncompressed by default (rosbag2's default), with a summary.
  No ``rosbag2`` metadata record is written (rosbag2 derives topics and counts from the
  summary without one).

Two parts:
  - ``McapRecorder``: the file, usable without a ROS graph (tests write messages directly);
  - ``Recorder``: an rclpy node that subscribes a list of topics raw (no deserialisation),
    with the publishers' reliability and durability and deep queues, and feeds the recorder.
``read_messages`` reads a recording back into rclpy messages.
"""
from __future__ import annotations

import functools
import importlib
import json
import os
import re
import struct
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Optional, Union

import mcap
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rclpy.node import Node

__all__ = ['DELIMITER', 'McapRecorder', 'Recorder', 'header_stamp_ns', 'message_class',
           'message_definition', 'mission_topics', 'qos_profiles_yaml', 'read_messages',
           'record_qos', 'type_hash', 'type_name']

DELIMITER = '=' * 80 + '\n'
LIBRARY = f'smog recorder (mcap-python {mcap.__version__})'

# rosbag2's parse_msg_dependencies: the type of every field line of a .msg file.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})
_TYPE_NAME = re.compile(r'^([a-zA-Z][a-zA-Z0-9_]*)/(?:([a-zA-Z][a-zA-Z0-9_]*)/)?'
                        r'([a-zA-Z][a-zA-Z0-9_]*)$')
_COMPRESSION = {'none': CompressionType.NONE, 'lz4': CompressionType.LZ4,
                'zstd': CompressionType.ZSTD}


# ------------------------------------------------------------------------------- types

def _split(name: str) -> tuple[str, str, str]:
    m = _TYPE_NAME.match(name)
    if not m:
        raise ValueError(f"message type {name!r} is not 'pkg/msg/Name' or 'pkg/Name'")
    return m.group(1), m.group(2) or 'msg', m.group(3)


def type_name(msg_type) -> str:
    """'pkg/msg/Name' of a message class, instance, or type name string."""
    if isinstance(msg_type, str):
        pkg, ns, name = _split(msg_type)
        return f'{pkg}/{ns}/{name}'
    cls = msg_type if isinstance(msg_type, type) else type(msg_type)
    parts = cls.__module__.split('.')
    if len(parts) < 2 or not hasattr(cls, 'get_fields_and_field_types'):
        raise TypeError(f'{cls.__qualname__} is not a generated ROS 2 message class')
    return f'{parts[0]}/{parts[1]}/{cls.__name__}'


def message_class(msg_type):
    """The rclpy message class of a type name ('pkg/msg/Name'), or the class itself."""
    if not isinstance(msg_type, str):
        return msg_type if isinstance(msg_type, type) else type(msg_type)
    pkg, ns, name = _split(msg_type)
    try:
        return getattr(importlib.import_module(f'{pkg}.{ns}'), name)
    except (ImportError, AttributeError):
        raise LookupError(f'no Python message class for {msg_type!r} (is its package built '
                          'and the workspace sourced?)') from None


def _share(pkg: str) -> str:
    from ament_index_python.packages import get_package_share_directory
    return get_package_share_directory(pkg)


@functools.cache
def _msg_file(pkg: str, ns: str, name: str) -> str:
    path = os.path.join(_share(pkg), ns, f'{name}.msg')
    try:
        with open(path, 'rb') as f:
            return f.read().decode('utf-8')
    except FileNotFoundError:
        raise LookupError(f'no .msg definition of {pkg}/{ns}/{name} at {path}') from None


def _dependencies(text: str, pkg: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if '/' in t else f'{pkg}/{t}')
    return sorted(deps)   # rosbag2 keeps them in a std::set


@functools.cache
def message_definition(msg_type) -> str:
    """The ``ros2msg`` schema text of a message type, exactly as rosbag2 writes it."""
    seen = set()

    def append(dep_name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f'message definition of {msg_type} nests too deep')
        pkg, ns, name = _split(dep_name)
        text = _msg_file(pkg, ns, name)
        out = text
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + DELIMITER + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(type_name(msg_type), 50)


@functools.cache
def type_hash(msg_type) -> str:
    """RIHS01 type hash of a message type from its installed type description, or ''."""
    pkg, ns, name = _split(type_name(msg_type))
    try:
        with open(os.path.join(_share(pkg), ns, f'{name}.json')) as f:
            hashes = json.load(f).get('type_hashes', [])
    except (OSError, ValueError, LookupError):
        return ''
    full = f'{pkg}/{ns}/{name}'
    return next((h['hash_string'] for h in hashes if h.get('type_name') == full), '')


def _has_header(msg_type) -> bool:
    fields = message_class(msg_type).get_fields_and_field_types()
    return next(iter(fields.items()), (None, None)) == ('header', 'std_msgs/Header')


def header_stamp_ns(data: bytes) -> Optional[int]:
    """Stamp (ns) of a CDR message whose first field is a std_msgs/Header, None if zero."""
    if len(data) < 12:
        return None
    endian = '<' if data[1] & 1 else '>'       # encapsulation 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    ns = sec * 1_000_000_000 + nanosec
    return ns if ns > 0 else None


# ------------------------------------------------------------------------------- QoS

def _duration(d) -> dict:
    ns = int(getattr(d, 'nanoseconds', d))
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profiles_yaml(profiles: Iterable) -> str:
    """rosbag2's ``offered_qos_profiles`` text for rclpy QoSProfiles (string policies)."""
    lines = []
    for p in profiles:
        entries = [('history', p.history.short_key), ('depth', int(p.depth)),
                   ('reliability', p.reliability.short_key),
                   ('durability', p.durability.short_key), ('deadline', _duration(p.deadline)),
                   ('lifespan', _duration(p.lifespan)), ('liveliness', p.liveliness.short_key),
                   ('liveliness_lease_duration', _duration(p.liveliness_lease_duration)),
                   ('avoid_ros_namespace_conventions',
                    'true' if p.avoid_ros_namespace_conventions else 'false')]
        for i, (key, value) in enumerate(entries):
            lead = '- ' if i == 0 else '  '
            if isinstance(value, dict):
                lines.append(f'{lead}{key}:')
                lines += [f'    {k}: {v}' for k, v in value.items()]
            else:
                lines.append(f'{lead}{key}: {value}')
    return '\n'.join(lines) if lines else '[]'


# ------------------------------------------------------------------------------- writing

class McapRecorder:
    """An MCAP file of ROS 2 messages. Thread-safe; ``close()`` (or ``with``) finishes it.

    add_topic(topic, type) registers a channel (done by write on first use); write(topic,
    msg_or_cdr_bytes, log_time_ns, publish_time_ns=None) appends one message: a message is
    serialised with rclpy.serialization, bytes are taken as CDR of the topic's type;
    add_metadata(name, {key: value}) a metadata record.
    """

    def __init__(self, path: Union[str, os.PathLike], *, compression: str = 'none',
                 chunk_size: int = 768 * 1024, library: str = LIBRARY):
        if compression not in _COMPRESSION:
            raise ValueError(f'compression must be one of {sorted(_COMPRESSION)}, '
                             f'got {compression!r}')
        self.path = os.fspath(path)
        self._file = open(self.path, 'wb')
        self._writer = Writer(self._file, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression])
        self._writer.start(profile='ros2', library=library)
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str, bool]] = {}  # topic -> (id, type, header)
        self.counts: dict[str, int] = {}
        self.closed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def topics(self) -> dict[str, str]:
        return {t: c[1] for t, c in self._channels.items()}

    def add_topic(self, topic: str, msg_type, offered_qos: Iterable = ()) -> int:
        """Channel id of topic (registering it and its schema on first call)."""
        name = type_name(msg_type)
        with self._lock:
            return self._add_topic(topic, name, list(offered_qos))

    def _add_topic(self, topic, name, offered_qos) -> int:
        if topic in self._channels:
            cid, known, _ = self._channels[topic]
            if known != name:
                raise ValueError(f'topic {topic} is recorded as {known}, not {name}')
            return cid
        if self.closed:
            raise ValueError(f'recording {self.path} is closed')
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding='ros2msg', data=message_definition(name).encode('utf-8'))
        metadata = {'offered_qos_profiles': qos_profiles_yaml(offered_qos) if offered_qos
                    else '', 'topic_type_hash': type_hash(name)}
        cid = self._writer.register_channel(topic=topic, message_encoding='cdr',
                                            schema_id=self._schemas[name], metadata=metadata)
        self._channels[topic] = (cid, name, _has_header(name))
        self.counts[topic] = 0
        return cid

    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: Optional[int] = None,
              msg_type=None, offered_qos: Iterable = ()) -> None:
        """Append one message: an rclpy message, or its CDR bytes (msg_type if topic is new)."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            data = bytes(msg)
        else:
            from rclpy.serialization import serialize_message
            data = serialize_message(msg)
            msg_type = msg_type or type(msg)
        with self._lock:
            if topic not in self._channels:
                if msg_type is None:
                    raise ValueError(f'first message on {topic} is bytes: give msg_type')
                self._add_topic(topic, type_name(msg_type), list(offered_qos))
            if self.closed:
                raise ValueError(f'recording {self.path} is closed')
            cid, _, header = self._channels[topic]
            if publish_time_ns is None:
                publish_time_ns = (header and header_stamp_ns(data)) or log_time_ns
            self.counts[topic] += 1
            self._writer.add_message(channel_id=cid, log_time=int(log_time_ns), data=data,
                                     publish_time=int(publish_time_ns),
                                     sequence=self.counts[topic])

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """Append an MCAP metadata record (a name and string pairs; readers list them with
        `mcap info`), where it falls among the messages: one written first survives a cut."""
        with self._lock:
            if self.closed:
                raise ValueError(f'recording {self.path} is closed')
            self._writer.add_metadata(name, dict(metadata))

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def close(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()


# ------------------------------------------------------------------------------- reading

def read_messages(path, topics: Optional[Iterable[str]] = None) -> Iterator[tuple]:
    """(topic, rclpy message, log_time_ns, publish_time_ns) of a recording, in log-time order."""
    from rclpy.serialization import deserialize_message
    classes = {}
    with open(path, 'rb') as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None, log_time_order=True):
            if channel.message_encoding != 'cdr':
                continue
            cls = classes.get(schema.name)
            if cls is None:
                cls = classes[schema.name] = message_class(schema.name)
            yield (channel.topic, deserialize_message(message.data, cls), message.log_time,
                   message.publish_time)


# ------------------------------------------------------------------------------- the node

def record_qos(publisher_qos, depth: int = 1000):
    """A subscription QoS that matches a publisher's and queues deeply (keep last depth)."""
    from rclpy.qos import HistoryPolicy, QoSProfile
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth, publisher_qos.depth),
                      reliability=publisher_qos.reliability,
                      durability=publisher_qos.durability)


def mission_topics(n_drones: int) -> list[tuple]:
    """(topic, type, publisher QoS) of every mission topic, for drones drone_0..n-1."""
    from diagnostic_msgs.msg import DiagnosticArray

    from smog_common import qos, topics
    from smog_msgs.msg import (
        DroneStatus,
        EpisodeStart,
        GlobalState,
        Observation,
        PollutionMap,
        RewardSplit,
        Waypoint,
    )
    found = [(topics.EPISODE_START, EpisodeStart, qos.LATEST),
              (topics.GLOBAL_STATE, GlobalState, qos.EVENTS),
              (topics.REWARDS, RewardSplit, qos.EVENTS),
              (topics.ANALYSIS, PollutionMap, qos.LATEST),
              (topics.VARIANCE, PollutionMap, qos.LATEST),
              (topics.BACKGROUND, PollutionMap, qos.LATEST),
              ('/diagnostics', DiagnosticArray, qos.STATUS)]
    for i in range(n_drones):
        ns = f'/drone_{i}'
        found += [(f'{ns}/{topics.WAYPOINT}', Waypoint, qos.EVENTS),
                   (f'{ns}/{topics.OBSERVATION}', Observation, qos.EVENTS),
                   (f'{ns}/{topics.DRONE_STATUS}', DroneStatus, qos.STATUS)]
    return found


def after_publishers(node, topics: Iterable[str], then: Callable[[], None], *,
                     timeout_s: float = 60.0, settle_s: float = 0.2,
                     on_timeout: Optional[Callable[[list], None]] = None) -> threading.Thread:
    """Call then() on a thread once every topic has a publisher seen by node (or after
    timeout_s, calling on_timeout(missing) first). The thread's `cancel()` ends it, at once,
    before the node goes (a mission refused at its launch ends before its publishers appear).

    The mission's first episode starts when the global state has its `viewers` subscribers,
    and at full speed lasts a tenth of a second: a watcher subscribes the global state last,
    through this, so that its other subscriptions have met their publishers. settle_s more
    lets the publishers' side of discovery catch up with ours."""
    cancelled = threading.Event()

    def wait():
        waiting = list(topics)
        deadline = time.monotonic() + timeout_s
        while waiting and time.monotonic() < deadline and not cancelled.is_set():
            waiting = [t for t in waiting if not node.count_publishers(t)]
            cancelled.wait(0.05)
        if cancelled.is_set():
            return
        if waiting and on_timeout is not None:
            on_timeout(waiting)
        if not cancelled.wait(settle_s):
            then()
    thread = threading.Thread(target=wait, daemon=True)

    def cancel():
        cancelled.set()
        thread.join()
    thread.cancel = cancel
    thread.start()
    return thread


class Recorder(Node):
    """rclpy node recording topics to an MCAP file (an McapRecorder or a path).

    topics: (topic, type, publisher QoS) triples; each is subscribed raw (CDR bytes, no
    deserialisation) with the publisher's reliability and durability and a queue of depth.
    log_time is the node clock at receipt, publish_time the header stamp. on_message, if
    given, is called as on_message(topic, cdr_bytes, log_time_ns) after each write.
    """

    def __init__(self, output, topics: Iterable[tuple], *, node_name: str = 'smog_recorder',
                 depth: int = 1000, compression: str = 'none',
                 on_message: Optional[Callable] = None, **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self.recording = output if isinstance(output, McapRecorder) else \
            McapRecorder(output, compression=compression)
        self.on_message = on_message
        self.depth = depth
        self._types = {}
        for topic, msg_type, qos in topics:
            self.record(topic, msg_type, qos)

    def record(self, topic: str, msg_type, qos):
        """Record one more topic (type and publisher QoS as in `topics`)."""
        cls = message_class(msg_type)
        self._types[topic] = cls
        self.create_subscription(cls, topic, functools.partial(self._on, topic),
                                 record_qos(qos, self.depth), raw=True)

    def _offered(self, topic):
        try:
            return [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
        except Exception:   # graph queries can fail during shutdown: QoS metadata is optional
            return []

    def _on(self, topic: str, data: bytes):
        now = self.get_clock().now().nanoseconds
        if self.recording.closed:
            return
        offered = () if topic in self.recording.topics else self._offered(topic)
        self.recording.write(topic, data, now, msg_type=self._types[topic], offered_qos=offered)
        if self.on_message is not None:
            self.on_message(topic, data, now)

    def close(self):
        """Finish the file (the node stays; destroy it separately)."""
        self.recording.close()
