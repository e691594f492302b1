"""rosbag2 directories (sqlite3 or MCAP storage) and bare .mcap files, without ROS.

Reading goes through ``rosbags`` first; the count of messages read per topic is compared
with the counts the bag's metadata.yaml declares, and on a shortfall (seen with rosbags
0.11.9 on bags that rosbag2 itself wrote) the storage files are read directly (sqlite3
or the ``mcap`` library).  A shortfall that remains is an error: silently returning
fewer messages would be data loss.  Messages are decoded with a rosbags typestore of
ROS 2 Kilted plus the product's own types, registered from the ``.msg`` files in
``msg_defs/`` (or from the schemas embedded in an MCAP file).
"""

from __future__ import annotations

import math
import os
import sqlite3
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from ..core.alignment import record_from_samples
from ..core.errors import DataError
from ..core.record import Record
from . import conversions
from .errors import ReaderError, WriterError
from .files import check_readable_file
from .yaml_file import short

__all__ = ['BagContents', 'open_log', 'iter_messages', 'read_bag_record', 'read_bag_samples', 'write_bag', 'product_typestore', 'message_definitions']

MSG_PACKAGE = 'vehicle_sysid_msgs'


def _msg_dirs() -> list[Path]:
    dirs = []
    if os.environ.get('VEHICLE_SYSID_MSG_DIR'):
        dirs.append(Path(os.environ['VEHICLE_SYSID_MSG_DIR']))
    dirs.append(Path(__file__).resolve().parents[2] / 'msg_defs' / MSG_PACKAGE / 'msg')  # source checkout
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share' / MSG_PACKAGE / 'msg')  # installed interface package
    return dirs


def message_definitions() -> dict[str, str]:
    """{'vehicle_sysid_msgs/msg/Name': text} from the first msg directory found."""
    for d in _msg_dirs():
        files = sorted(d.glob('*.msg')) if d.is_dir() else []
        if files:
            return {f'{MSG_PACKAGE}/msg/{f.stem}': f.read_text(encoding='utf-8') for f in files}
    msg = f'cannot find the {MSG_PACKAGE} .msg files (looked in {", ".join(str(d) for d in _msg_dirs())})'
    raise ReaderError(msg)


_TYPESTORE = None


def product_typestore():
    """ROS 2 Kilted types plus vehicle_sysid_msgs (built once)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_KILTED)
        types: dict = {}
        for name, text in message_definitions().items():
            types.update(get_types_from_msg(text, name))
        store.register(types)
        _TYPESTORE = store
    return _TYPESTORE


def _register_schema(store: Any, name: str, text: str) -> None:
    """Register a ros2msg schema (main definition + '====' separated dependencies)."""
    from rosbags.typesys import get_types_from_msg

    parts = text.split('\n' + '=' * 80 + '\n')
    types: dict = {}
    types.update(get_types_from_msg(parts[0], name))
    for part in parts[1:]:
        head, _, body = part.partition('\n')
        if head.startswith('MSG: '):
            dep = head[5:].strip()
            if '/msg/' not in dep:
                dep = dep.replace('/', '/msg/', 1)
            types.update(get_types_from_msg(body, dep))
    missing = {k: v for k, v in types.items() if k not in store.fielddefs}
    if missing:
        store.register(missing)


@dataclass
class BagContents:
    """What a log holds: topics with their types and declared counts, and how to read it."""

    path: Path
    kind: str  # 'rosbag2' or 'mcap'
    topics: dict[str, str]
    declared: dict[str, int] | None
    files: list[Path]
    storage: str  # 'sqlite3' or 'mcap'
    formats: dict[str, str] = field(default_factory=dict)
    #: MCAP files cut short (no footer, a torn chunk): what the streaming scan of each found
    streamed: dict[Path, '_Scan'] = field(default_factory=dict)
    #: what the user should know about how the log was read (a file cut short, messages recovered)
    notes: list[str] = field(default_factory=list)

    def describe_topics(self) -> str:
        return ', '.join(f'{t} ({m})' for t, m in sorted(self.topics.items())) or 'none'


def _read_metadata(path: Path) -> dict:
    from .yaml_file import load_yaml_text

    meta = path / 'metadata.yaml'
    try:
        data = load_yaml_text(meta.read_text(encoding='utf-8'), str(meta))
        info = data['rosbag2_bagfile_information']
        return info
    except FileNotFoundError:
        raise
    except ReaderError as err:
        raise ReaderError(f'{meta}: not a rosbag2 metadata file ({err})') from err
    except (KeyError, TypeError, UnicodeDecodeError) as err:
        msg = f'{meta}: not a rosbag2 metadata file ({type(err).__name__})'
        raise ReaderError(msg) from err


def open_log(path: str | Path) -> BagContents:
    """Inspect a rosbag2 directory, a directory of .mcap files, or a .mcap/.db3 file."""
    path = Path(path)
    check_readable_file(path, directory_ok=True)
    if path.is_dir():
        if (path / 'metadata.yaml').exists():
            info = _read_metadata(path)
            try:
                storage = str(info.get('storage_identifier', 'sqlite3'))
                files = [path / str(f) for f in info.get('relative_file_paths', [])]
                topics, declared, formats = {}, {}, {}
                for entry in info.get('topics_with_message_count', []) or []:
                    meta = entry['topic_metadata']
                    topics[str(meta['name'])] = str(meta['type'])
                    declared[str(meta['name'])] = int(entry['message_count'])
                    formats[str(meta['name'])] = str(meta.get('serialization_format', 'cdr'))
            except (KeyError, TypeError, ValueError, AttributeError) as err:
                msg = f'{path / "metadata.yaml"}: malformed topic list ({type(err).__name__}: {err})'
                raise ReaderError(msg) from err
            if storage not in ('sqlite3', 'mcap'):
                msg = f'{path}: storage {storage!r} is not supported (sqlite3 or mcap)'
                raise ReaderError(msg)
            for f in files:
                try:
                    present = f.is_file()
                except (OSError, ValueError) as err:  # e.g. a name too long for the file system
                    msg = f'{path}: metadata.yaml lists a file name that cannot be looked up ({err})'
                    raise ReaderError(msg[:300]) from err
                if not present:
                    msg = f'{path}: metadata.yaml lists {f.name}, which is missing'
                    raise ReaderError(msg)
            return BagContents(path, 'rosbag2', topics, declared, files, storage, formats)
        files = sorted(path.glob('*.mcap'))
        if not files:
            msg = f'{path}: neither a rosbag2 directory (no metadata.yaml) nor a directory of .mcap files'
            raise ReaderError(msg)
        return _inspect_mcap(path, files)
    if path.suffix == '.mcap':
        return _inspect_mcap(path, [path])
    if path.suffix == '.db3':
        return _inspect_sqlite(path)
    msg = f'{path}: not a bag (expected a rosbag2 directory, .mcap or .db3)'
    raise ReaderError(msg)


def _inspect_mcap(path: Path, files: list[Path]) -> BagContents:
    from mcap.reader import make_reader

    topics, formats, streamed, notes = {}, {}, {}, []
    for f in files:
        try:
            with f.open('rb') as handle:
                reader = make_reader(handle)
                summary = reader.get_summary()
                channels = summary.channels.values() if summary is not None else []
                schemas = summary.schemas if summary is not None else {}
                if summary is None:
                    # no summary section (truncated writer): scan the records
                    for schema, channel, _ in reader.iter_messages():
                        topics[channel.topic] = schema.name if schema else ''
                        formats[channel.topic] = channel.message_encoding
                for ch in channels:
                    schema = schemas.get(ch.schema_id)
                    topics[ch.topic] = schema.name if schema else ''
                    formats[ch.topic] = ch.message_encoding
        except ReaderError:
            raise
        except Exception as err:  # mcap raises many types on corrupt input
            scan = _stream_mcap(f)
            if not scan.messages:
                msg = f'{f}: cannot read MCAP ({type(err).__name__}: {err})'
                raise ReaderError(msg) from err
            streamed[f] = scan
            for topic, name, encoding, _ in scan.channels.values():
                topics[topic], formats[topic] = name, encoding
            last = max(m[2] for m in scan.messages) * 1e-9
            notes.append(f'{f.name} is cut short (it ends inside a record, or its summary is missing): {len(scan.messages)} '
                         f'intact messages recovered, the last logged at {last:.3f} s')
    return BagContents(path, 'mcap', topics, None, files, 'mcap', formats, streamed, notes)


@dataclass
class _Scan:
    """What a streaming read of an MCAP file found before it ended or broke off."""

    channels: dict[int, tuple[str, str, str, int]]  # id -> (topic, schema name, message encoding, schema id)
    schemas: dict[int, tuple[str, str, bytes]]  # id -> (name, encoding, data)
    messages: list[tuple[str, str, int, bytes, int]]  # (topic, schema name, log time ns, data, channel id)
    stop: str  # '' when the file ended cleanly, else why the scan stopped


def _stream_mcap(f: Path) -> _Scan:
    """Every intact record of an MCAP file from its start, up to where it is cut or torn."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    scan = _Scan({}, {}, [], '')
    try:
        with f.open('rb') as handle:
            for record in StreamReader(handle, skip_magic=False).records:
                if isinstance(record, Schema):
                    scan.schemas[record.id] = (record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    name = scan.schemas.get(record.schema_id, ('', '', b''))[0]
                    scan.channels[record.id] = (record.topic, name, record.message_encoding, record.schema_id)
                elif isinstance(record, Message) and record.channel_id in scan.channels:
                    topic, name, _, _ = scan.channels[record.channel_id]
                    scan.messages.append((topic, name, int(record.log_time), bytes(record.data), record.channel_id))
    except Exception as err:  # the cut: a torn record, a truncated chunk, a missing footer
        scan.stop = f'{type(err).__name__}{": " + str(err) if str(err) else ""}'
    return scan


def _inspect_sqlite(path: Path) -> BagContents:
    try:
        con = sqlite3.connect(f'file:{path}?mode=ro', uri=True)
        try:
            rows = con.execute('select name, type, serialization_format from topics').fetchall()
        finally:
            con.close()
    except sqlite3.Error as err:
        msg = f'{path}: not a rosbag2 sqlite3 file ({err})'
        raise ReaderError(msg) from err
    return BagContents(path, 'rosbag2', {r[0]: r[1] for r in rows}, None, [path], 'sqlite3', {r[0]: r[2] for r in rows})


def _iter_rosbags(contents: BagContents, topics: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([contents.path], default_typestore=product_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, timestamp, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, int(timestamp), bytes(raw)


def _iter_direct(contents: BagContents, topics: set[str]) -> Iterator[tuple[str, str, int, bytes]]:
    if contents.storage == 'sqlite3':
        for f in contents.files:
            con = sqlite3.connect(f'file:{f}?mode=ro', uri=True)
            try:
                query = ('select t.name, t.type, m.timestamp, m.data from messages m join topics t on m.topic_id = t.id '
                         'order by m.timestamp')
                for name, msgtype, ts, data in con.execute(query):
                    if name in topics:
                        yield name, msgtype, int(ts), bytes(data)
            finally:
                con.close()
        return
    from mcap.reader import make_reader

    store = product_typestore()
    for f in contents.files:
        checked: set[tuple] = set()
        if f in contents.streamed:
            scan = contents.streamed[f]  # scanned once, when the file was inspected
            for topic, name, log_time, data, channel_id in scan.messages:
                if topic in topics:
                    _, _, message_encoding, schema_id = scan.channels[channel_id]
                    schema = scan.schemas.get(schema_id)
                    if (channel_id, schema_id) not in checked:
                        _check_schema(store, f, topic, message_encoding, *(schema or ('', '', b'')))
                        checked.add((channel_id, schema_id))
                    yield topic, name, log_time, data
            continue
        with f.open('rb') as handle:
            for schema, channel, message in make_reader(handle).iter_messages(topics=sorted(topics)):
                name = schema.name if schema else ''
                if (channel.id, channel.schema_id) not in checked:
                    _check_schema(store, f, channel.topic, channel.message_encoding,
                                  *((schema.name, schema.encoding, schema.data) if schema else ('', '', b'')))
                    checked.add((channel.id, channel.schema_id))
                yield channel.topic, name, int(message.log_time), bytes(message.data)


def _check_schema(store: Any, path: Path, topic: str, message_encoding: str, name: str, encoding: str, data: bytes) -> None:
    """Decode only what the file says it holds: CDR, and a ros2msg schema that matches ours.

    A type this package knows is decoded with its own definition; an embedded schema of
    the same name with other fields (reordered, renamed, retyped) would be decoded wrongly
    without a word, so it is refused.  An unknown type is registered from its schema.
    """
    if message_encoding != 'cdr':
        raise ReaderError(f'{path}: topic {topic} is encoded as {short(message_encoding)}; only cdr can be read')
    if encoding == 'ros2idl' and name in store.fielddefs:
        return  # the IDL form of a known type: nothing to parse it with; decoded with ours
    if encoding != 'ros2msg':
        raise ReaderError(f'{path}: topic {topic} has a schema encoded as {short(encoding)}; only ros2msg can be read')
    from rosbags.typesys import get_types_from_msg

    text = data.decode('utf-8', errors='replace')
    main = text.split('\n====')[0]
    try:
        embedded = get_types_from_msg(main, name)[name][1]
    except Exception as err:  # rosbags raises its own parse errors
        raise ReaderError(f'{path}: the schema of {name[:200]} on {topic} cannot be parsed ({type(err).__name__})') from err
    if name not in store.fielddefs:
        _register_schema(store, name, text)
        return
    ours = store.fielddefs[name][1]
    if [(f, repr(t)) for f, t in embedded] != [(f, repr(t)) for f, t in ours]:
        msg = (f'{path}: the schema of {name} on {topic} differs from the definition this package decodes it with '
               f'(fields {", ".join(f for f, _ in embedded)}; ours {", ".join(f for f, _ in ours)}): refusing to decode it')
        raise ReaderError(msg)


def iter_messages(contents: BagContents, topics: Sequence[str]) -> list[tuple[str, str, int, Any]]:
    """Decoded (topic, msgtype, log_time_ns, message) for ``topics``, checked against declared counts."""
    wanted = set(topics)
    for t in wanted:
        fmt = contents.formats.get(t, 'cdr')
        if fmt != 'cdr':
            msg = f'{contents.path}: topic {t} has serialization format {fmt!r}; only cdr can be read'
            raise ReaderError(msg)
    store = product_typestore()
    sources = []
    if contents.kind == 'rosbag2' and contents.declared is not None:
        sources.append(_iter_rosbags)
    sources.append(_iter_direct)
    counts: dict[str, int] = {}
    last_error: Exception | None = None
    raw: list[tuple[str, str, int, bytes]] = []
    for source in sources:
        try:
            raw = list(source(contents, wanted))
        except ReaderError:
            raise
        except Exception as err:  # corrupt or truncated storage: try the next way, else report
            last_error = err
            raw = []
            continue
        counts = {t: 0 for t in wanted}
        for topic, *_ in raw:
            counts[topic] += 1
        if contents.declared is None or all(counts[t] >= contents.declared.get(t, 0) for t in wanted):
            last_error = None
            break
    if last_error is not None:
        msg = f'{contents.path}: cannot read messages ({type(last_error).__name__}: {last_error})'
        raise ReaderError(msg) from last_error
    if contents.declared is not None:
        short = [f'{t}: {counts[t]} of {contents.declared[t]}' for t in sorted(wanted) if counts[t] < contents.declared.get(t, 0)]
        if short:
            msg = f'{contents.path}: read fewer messages than the bag declares ({"; ".join(short)})'
            raise ReaderError(msg)
    decoded = []
    for topic, msgtype, ts, data in raw:
        try:
            decoded.append((topic, msgtype, ts, store.deserialize_cdr(data, msgtype)))
        except KeyError as err:
            msg = f'{contents.path}: message type {msgtype} of {topic} is unknown'
            raise ReaderError(msg) from err
        except Exception as err:
            msg = f'{contents.path}: a {msgtype} message on {topic} at {ts} ns is corrupt ({type(err).__name__})'
            raise ReaderError(msg) from err
    return decoded


def _pick_topic(contents: BagContents, kind: str, given: str | None) -> str:
    if given and not given.startswith('/'):
        given = '/' + given  # ROS resolves relative names in the root namespace; bags store them absolute
    if given:
        if given not in contents.topics:
            msg = f'{contents.path}: no topic {given}; topics are {contents.describe_topics()}'
            raise ReaderError(msg)
        msgtype = contents.topics[given]
        if kind not in conversions.MESSAGE_KINDS.get(msgtype, ()):
            msg = f'{contents.path}: topic {given} has type {msgtype}, which carries no {kind}'
            raise ReaderError(msg)
        return given
    candidates = [t for t, m in sorted(contents.topics.items()) if kind in conversions.MESSAGE_KINDS.get(m, ())]
    if kind == 'elevator':
        # a bare Float64 is only taken when its topic says what it is
        candidates = [t for t in candidates if contents.topics[t] != 'std_msgs/msg/Float64' or 'elevator' in t]
    if not candidates:
        msg = f'{contents.path}: no {kind} topic in this bag; topics are {contents.describe_topics()}'
        raise ReaderError(msg)
    if len(candidates) > 1:
        preferred = [t for t in candidates if kind in t or (kind in ('pitch', 'depth') and 'pitch_depth' in t)]
        if len(preferred) == 1:
            return preferred[0]
        msg = f'{contents.path}: several topics could be the {kind} ({", ".join(candidates)}); name one with --{kind}-topic'
        raise ReaderError(msg)
    return candidates[0]


@dataclass
class Samples:
    """Time-stamped samples (s) of each quantity, and the topics they came from."""

    elevator: tuple[np.ndarray, np.ndarray]
    pitch: tuple[np.ndarray, np.ndarray]
    depth: tuple[np.ndarray, np.ndarray]
    topics: dict[str, str]
    dropped: dict[str, int]
    notes: tuple[str, ...] = ()  # what the reader recovered or could not (a file cut short)


def read_bag_samples(path: str | Path, elevator_topic: str | None = None, pitch_topic: str | None = None,
                     depth_topic: str | None = None, surface_pressure: float = conversions.STANDARD_ATMOSPHERE_PA,
                     water_density: float = conversions.STANDARD_SEA_WATER_DENSITY) -> Samples:
    """Elevator, pitch and depth samples of a log; stamps from headers, else the log time."""
    contents = open_log(path)
    chosen = {
        'elevator': _pick_topic(contents, 'elevator', elevator_topic),
        'pitch': _pick_topic(contents, 'pitch', pitch_topic),
        'depth': _pick_topic(contents, 'depth', depth_topic),
    }
    messages = iter_messages(contents, sorted(set(chosen.values())))
    series: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in chosen}
    dropped = {k: 0 for k in chosen}
    for topic, msgtype, ts, msg in messages:
        stamp = conversions.stamp_seconds(msg.header.stamp) if conversions.has_header(msgtype) else ts * 1e-9
        for kind, t in chosen.items():
            if t != topic:
                continue
            value = conversions.extract(msgtype, msg, kind, surface_pressure, water_density)
            if math.isfinite(value) and math.isfinite(stamp):
                series[kind][0].append(stamp)
                series[kind][1].append(value)
            else:
                dropped[kind] += 1
    arrays = {k: (np.array(v[0]), np.array(v[1])) for k, v in series.items()}
    return Samples(arrays['elevator'], arrays['pitch'], arrays['depth'], chosen, dropped, tuple(contents.notes))


def read_bag_record(path: str | Path, **options: Any) -> Record:
    """A :class:`Record` aligned from a log's elevator, pitch and depth topics."""
    s = read_bag_samples(path, **options)
    if s.elevator[0].size == 0:
        msg = f'{path}: the elevator topic {s.topics["elevator"]} has no usable messages'
        raise ReaderError(msg)
    try:
        record = record_from_samples(*s.elevator, *s.pitch, *s.depth, name=str(path))
    except DataError as err:
        raise ReaderError(str(err)) from err
    return replace(record, notes=(*s.notes, *record.notes))


def write_bag(path: str | Path, messages: Sequence[tuple[str, str, int, Any]], storage: str = 'mcap') -> Path:
    """Write (topic, msgtype, log_time_ns, message-or-CDR-bytes) as a rosbag2 directory.

    Messages may be rosbags message objects (serialised here) or raw CDR bytes (as an
    rclpy raw subscription delivers them).  Our custom types' definitions are embedded.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = Path(path)
    if path.exists():
        msg = f'{path}: already exists; a bag is never overwritten'
        raise WriterError(msg)
    store = product_typestore()
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    try:
        with Writer(path, version=9, storage_plugin=plugin) as writer:
            conns: dict[str, Any] = {}
            for topic, msgtype, ts, msg in messages:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
                data = msg if isinstance(msg, (bytes, bytearray, memoryview)) else store.serialize_cdr(msg, msgtype)
                writer.write(conns[topic], int(ts), bytes(data))
    except OSError as err:
        msg = f'{path}: cannot write bag ({err.strerror or err})'
        raise WriterError(msg) from err
    return path
