"""Bag readers against real rosbag2 bags and round trips through bags the product writes."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from vehicle_sysid.core.coefficients import SEED_INITIAL
from vehicle_sysid.core.estimation import OutputErrorEstimator
from vehicle_sysid.io.bag import iter_messages, open_log, product_typestore, read_bag_record, write_bag
from vehicle_sysid.io.errors import ReaderError

#: real bags written by rosbag2 itself (its test resources, Apache-2.0; see the README there)
SAMPLES = Path(__file__).resolve().parents[1] / 'data' / 'rosbag2-samples'


@pytest.mark.parametrize('bag', ['sqlite3-talker', 'mcap-talker'])
def test_talker_bags_yield_every_declared_message(bag):
    # rosbags 0.11.9 alone returns 0 of these 20; the reader must notice and read them another way
    contents = open_log(SAMPLES / bag)
    messages = iter_messages(contents, ['/topic', '/rosout'])
    assert len(messages) == 20
    texts = [m.data for t, _, _, m in messages if t == '/topic']
    assert texts[0] == 'Hello, world! 0' and len(texts) == 10


def test_split_mcap_directory_without_metadata_is_read():
    contents = open_log(SAMPLES / 'mcap-reindex_test_bags-multiple_files')
    assert contents.kind == 'mcap' and len(contents.files) == 3
    assert len(iter_messages(contents, ['/chatter'])) > 0


@pytest.mark.parametrize(('bag', 'message'), [
    ('empty_bag', r'no elevator topic in this bag; topics are /parameter_events'),
    ('sqlite3-talker', r'no elevator topic in this bag; topics are .*/topic \(std_msgs/msg/String\)'),
    ('mcap-cdr_test', r'no elevator topic in this bag'),
])
def test_bags_without_vehicle_data_say_which_topics_they_have(bag, message):
    with pytest.raises(ReaderError, match=message):
        read_bag_record(SAMPLES / bag)


def test_unexpected_serialisation_is_named():
    with pytest.raises(ReaderError, match="serialization format 'wrong_format'; only cdr"):
        iter_messages(open_log(SAMPLES / 'mcap-wrong_rmw_test'), ['/test_topic'])


def _vehicle_messages(record):
    store = product_typestore()
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    Elevator = store.types['vehicle_sysid_msgs/msg/ElevatorCommand']
    PitchDepth = store.types['vehicle_sysid_msgs/msg/PitchDepth']
    out = []
    for t, u, p, d in zip(record.time, record.elevator, record.pitch, record.depth):
        sec = int(np.floor(t))
        stamp = Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))
        ns = int(round(t * 1e9))
        out.append(('/elevator_applied', 'vehicle_sysid_msgs/msg/ElevatorCommand', ns,
                    Elevator(header=Header(stamp=stamp, frame_id=''), angle=float(u))))
        if np.isfinite(p):
            out.append(('/pitch_depth', 'vehicle_sysid_msgs/msg/PitchDepth', ns,
                        PitchDepth(header=Header(stamp=stamp, frame_id=''), pitch=float(p), depth=float(d), pitch_rate=float('nan'))))
    return out


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_gives_the_same_record_and_the_same_fit(tmp_path, table1_rounded, storage):
    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded), storage=storage)
    back = read_bag_record(bag)
    np.testing.assert_allclose(back.time, table1_rounded.time, atol=1e-9)
    np.testing.assert_array_equal(back.elevator, table1_rounded.elevator)
    np.testing.assert_array_equal(np.isnan(back.pitch), np.isnan(table1_rounded.pitch))
    # the bag stores integer nanoseconds, so times come back to within 1e-9 s; with the same
    # (known) initial state the Table 1 fit must then agree to well inside its standard errors
    back.initial_state = table1_rounded.initial_state
    est = OutputErrorEstimator()
    a, b = est.fit(table1_rounded, SEED_INITIAL), est.fit(back, SEED_INITIAL)
    assert b.converged
    assert np.all(np.abs(b.values - a.values) <= 1e-3 * a.std)
    assert b.cost == pytest.approx(a.cost, rel=1e-6)


def test_bare_mcap_file_from_a_bag_is_read(tmp_path, table1_rounded):
    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded))
    mcap_file = next(bag.glob('*.mcap'))
    record = read_bag_record(mcap_file)
    assert len(record) == len(table1_rounded)


def test_truncated_mcap_is_one_clear_error(tmp_path, table1_rounded):
    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded))
    mcap_file = next(bag.glob('*.mcap'))
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(ReaderError, match=r'bag|mcap|MCAP'):
        read_bag_record(bag)


def test_a_listed_file_name_the_file_system_cannot_look_up_is_one_clear_error(tmp_path):
    # found by tests/io/test_fuzzing.py: a 300-character name made is_file() raise OSError
    name = 'a.mcap' + '9' * 300
    bag = tmp_path / 'bag'
    bag.mkdir()
    (bag / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': {
        'storage_identifier': 'mcap', 'relative_file_paths': [name], 'topics_with_message_count': []}}))
    with pytest.raises(ReaderError, match='metadata.yaml lists a file name that cannot be looked up'):
        open_log(bag)


def test_missing_storage_file_is_named(tmp_path, table1_rounded):
    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded))
    next(bag.glob('*.mcap')).unlink()
    with pytest.raises(ReaderError, match=r'metadata.yaml lists .*\.mcap, which is missing'):
        read_bag_record(bag)


def test_unknown_topic_and_type_mismatch(tmp_path, table1_rounded):
    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded))
    with pytest.raises(ReaderError, match='no topic /fins; topics are'):
        read_bag_record(bag, elevator_topic='/fins')
    with pytest.raises(ReaderError, match='topic /pitch_depth has type vehicle_sysid_msgs/msg/PitchDepth, which carries no elevator'):
        read_bag_record(bag, elevator_topic='/pitch_depth')


def test_a_bag_is_never_overwritten(tmp_path):
    (tmp_path / 'bag').mkdir()
    with pytest.raises(Exception, match='already exists'):
        write_bag(tmp_path / 'bag', [])


def test_an_mcap_cut_in_its_footer_gives_every_message_and_says_so(tmp_path, table1_rounded):
    from vehicle_sysid.io.bag import open_log

    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded), storage='mcap')
    whole = read_bag_record(bag)
    [mcap_file] = sorted(bag.glob('*.mcap'))
    data = mcap_file.read_bytes()
    broken = tmp_path / 'broken.mcap'
    broken.write_bytes(data[:-40])  # a writer killed while closing the file
    contents = open_log(broken)
    n_messages = 2 * len(whole) - int(np.isnan(whole.pitch).sum())
    assert contents.notes == [f'broken.mcap is cut short (it ends inside a record, or its summary is missing): {n_messages} '
                              f'intact messages recovered, the last logged at {whole.time[-1]:.3f} s']
    record = read_bag_record(broken)
    np.testing.assert_array_equal(record.time, whole.time)
    np.testing.assert_array_equal(record.pitch, whole.pitch)


def test_an_mcap_torn_inside_its_only_chunk_is_refused_by_name(tmp_path, table1_rounded):
    bag = write_bag(tmp_path / 'bag', _vehicle_messages(table1_rounded), storage='mcap')
    [mcap_file] = sorted(bag.glob('*.mcap'))
    data = mcap_file.read_bytes()
    broken = tmp_path / 'torn.mcap'
    broken.write_bytes(data[: len(data) // 2])  # the one chunk cannot be decompressed: nothing intact to recover
    with pytest.raises(ReaderError, match=r'torn.mcap: cannot read MCAP \('):
        read_bag_record(broken)


def _mcap_with_schema(path: Path, record, pitch_schema: str, schema_encoding: str = 'ros2msg',
                      message_encoding: str = 'cdr') -> Path:
    """An MCAP whose PitchDepth channel carries the given embedded schema (other channels ours)."""
    from mcap.writer import Writer

    from vehicle_sysid.io.bag import message_definitions

    store = product_typestore()
    ours = message_definitions()
    with path.open('wb') as handle:
        writer = Writer(handle)
        writer.start(profile='ros2')
        ids = {}
        for name, text, enc in (('vehicle_sysid_msgs/msg/ElevatorCommand', ours['vehicle_sysid_msgs/msg/ElevatorCommand'], 'ros2msg'),
                                ('vehicle_sysid_msgs/msg/PitchDepth', pitch_schema, schema_encoding)):
            schema = writer.register_schema(name=name, encoding=enc, data=text.encode())
            ids[name] = writer.register_channel(topic='/elevator_applied' if 'Elevator' in name else '/pitch_depth',
                                                message_encoding='cdr' if 'Elevator' in name else message_encoding,
                                                schema_id=schema)
        for topic, msgtype, ns, msg in _vehicle_messages(record):
            data = store.serialize_cdr(msg, msgtype)
            writer.add_message(channel_id=ids[msgtype], log_time=ns, publish_time=ns, data=data)
        writer.finish()
    return path


@pytest.mark.parametrize(('schema', 'schema_encoding', 'message_encoding', 'message'), [
    ('std_msgs/Header header\nfloat64 depth\nfloat64 pitch\nfloat64 pitch_rate\n', 'ros2msg', 'cdr',
     r'the schema of vehicle_sysid_msgs/msg/PitchDepth on /pitch_depth differs from the definition this package decodes '
     r'it with \(fields header, depth, pitch, pitch_rate; ours header, pitch, depth, pitch_rate\): refusing to decode it'),
    ('std_msgs/Header header\nfloat64 pitch\nfloat64 depth\nfloat64 pitch_rate\n', 'ros2msg', 'protobuf',
     r"topic /pitch_depth has serialization format 'protobuf'; only cdr can be read"),
    ('{"type": "object"}', 'jsonschema', 'cdr', r"topic /pitch_depth has a schema encoded as 'jsonschema'; only ros2msg"),
    ('%%% not a message definition %%%', 'ros2msg', 'cdr', r'the schema of vehicle_sysid_msgs/msg/PitchDepth on /pitch_depth cannot be parsed'),
])
def test_an_embedded_schema_that_is_not_ours_is_refused_not_misread(tmp_path, table1_rounded, schema, schema_encoding,
                                                                  message_encoding, message):
    path = _mcap_with_schema(tmp_path / 'log.mcap', table1_rounded, schema, schema_encoding, message_encoding)
    with pytest.raises(ReaderError, match=message):
        read_bag_record(path)


def test_an_embedded_schema_equal_to_ours_reads(tmp_path, table1_rounded):
    from vehicle_sysid.io.bag import message_definitions

    path = _mcap_with_schema(tmp_path / 'log.mcap', table1_rounded, message_definitions()['vehicle_sysid_msgs/msg/PitchDepth'])
    record = read_bag_record(path)
    np.testing.assert_allclose(record.pitch[np.isfinite(record.pitch)], table1_rounded.pitch[np.isfinite(table1_rounded.pitch)])
