"""Tests for piezo_control.bag: rosbag2 MCAP bags written and read without rosbag2."""

import os
import signal
import struct
import time

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import IndexType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import QosReliability
from rosbags.rosbag2 import Reader, StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from piezo_control import bag
from piezo_control.bag import (
    FLOAT64, PARAMETER_EVENT, BagError, BagWriter, bag_info, decode_float64, encode_float64,
    parameter_event_cdr, read_bag, read_bag_rosbags, read_parameter_events,
)

T0 = 1_700_000_000_000_000_000  # a realistic wall-clock epoch in ns
N = 10_000


def _three_topic_bag(path):
    """3 Float64 topics of N messages, written through all three write paths, interleaved."""
    rng = np.random.default_rng(1)
    t = T0 + np.arange(N, dtype=np.int64) * 1_000_000  # 1 kHz
    data = {'/u': rng.standard_normal(N), '/y': rng.standard_normal(N), '/e': rng.standard_normal(N)}
    with BagWriter(path) as w:
        for name in data:
            w.add_topic(name, FLOAT64, bag.qos_yaml(depth=100) if name == '/u' else '')
        w.write_many_float64('/u', data['/u'], t)
        for i in range(N):
            w.write_float64('/y', data['/y'][i], int(t[i]))
            w.write('/e', encode_float64(data['/e'][i]), int(t[i]), publish_time_ns=int(t[i]) + 5)
    return t, data


@pytest.fixture(scope='module')
def three_topic_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('bags') / 'run1'
    t, data = _three_topic_bag(path)
    return path, t, data


def test_round_trip_both_readers(three_topic_bag):
    path, t, data = three_topic_bag
    for reader in (read_bag, read_bag_rosbags):
        got = reader(path)
        assert set(got) == set(data), reader.__name__
        for name, values in data.items():
            assert got[name].t_ns.dtype == np.int64
            assert got[name].values.dtype == np.float64
            np.testing.assert_array_equal(got[name].t_ns, t)
            np.testing.assert_array_equal(got[name].values, values)  # bit-exact
    # read_bag also takes the .mcap file itself, and a topic subset
    got = read_bag(path / 'run1_0.mcap', topics=['/y'])
    assert list(got) == ['/y'] and len(got['/y']) == N


def test_metadata_yaml(three_topic_bag):
    path, t, _ = three_topic_bag
    assert sorted(os.listdir(path)) == ['metadata.yaml', 'run1_0.mcap']
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['message_count'] == 3 * N
    assert info['starting_time']['nanoseconds_since_epoch'] == T0
    assert info['duration']['nanoseconds'] == int(t[-1] - t[0])
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['files'] == [{
        'path': 'run1_0.mcap', 'starting_time': {'nanoseconds_since_epoch': T0},
        'duration': {'nanoseconds': int(t[-1] - t[0])}, 'message_count': 3 * N}]
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['custom_data'] == {} and info['ros_distro'] == 'jazzy'
    topics = {x['topic_metadata']['name']: x for x in info['topics_with_message_count']}
    assert set(topics) == {'/u', '/y', '/e'}
    for x in topics.values():
        assert x['message_count'] == N
        md = x['topic_metadata']
        assert md['type'] == FLOAT64 and md['serialization_format'] == 'cdr'
        assert md['type_description_hash'] == ''
    # v9 rosbag2 parses offered_qos_profiles as a YAML sequence
    assert topics['/y']['topic_metadata']['offered_qos_profiles'] == []
    (qos,) = topics['/u']['topic_metadata']['offered_qos_profiles']
    assert qos['reliability'] == 'reliable' and qos['depth'] == 100


def test_rosbags_reader_opens_bag(three_topic_bag):
    path, t, _ = three_topic_bag
    with Reader(path) as r:
        assert r.message_count == 3 * N
        assert r.start_time == T0 and r.end_time == int(t[-1]) + 1
        conns = {c.topic: c for c in r.connections}
        assert {c.msgtype for c in conns.values()} == {FLOAT64}
        assert conns['/u'].msgdef.data == 'float64 data\n'
        assert conns['/u'].msgcount == N
        assert conns['/u'].ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE
        assert conns['/y'].ext.offered_qos_profiles == []
    info = bag_info(path)
    assert info['message_count'] == 3 * N and info['start_ns'] == T0 and info['end_ns'] == int(t[-1])
    assert info['topics']['/e'] == {'type': FLOAT64, 'count': N, 'qos': []}


def test_mcap_is_chunked_compressed_indexed(three_topic_bag):
    path, _, _ = three_topic_bag
    with open(path / 'run1_0.mcap', 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.chunk_indexes
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        assert all(c.message_index_offsets for c in summary.chunk_indexes)
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
        assert summary.statistics.message_count == 3 * N
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert yaml.safe_load(meta['rosbag2']['serialized_metadata'])['message_count'] == 3 * N


def test_message_definitions_match_jazzy_typestore():
    ts = get_typestore(Stores.ROS2_JAZZY)
    for msgtype, text in bag.MESSAGE_DEFINITIONS.items():
        assert text == ts.generate_msgdef(msgtype, ros_version=2)[0], msgtype


def test_parameter_events_round_trip(tmp_path):
    path = tmp_path / 'params'
    events = [
        (T0 + 10, '/piezo_controller', {'kp': 0.25, 'mode': 'pid'}),
        (T0 + 20, '/piezo_controller', {'enabled': True, 'n_taps': 7}),
        (T0 + 30, '/piezo_sim', {'gain': -1.5e-3}),
    ]
    with BagWriter(path) as w:
        w.add_topic('/parameter_events', PARAMETER_EVENT)
        w.add_topic('/u', FLOAT64)
        for t_ns, node, changed in events:
            w.write('/parameter_events', parameter_event_cdr(node, changed, t_ns), t_ns)
            w.write_float64('/u', 1.0, t_ns)
    assert read_parameter_events(path) == events
    assert type(read_parameter_events(path)[1][2]['n_taps']) is int
    # read_bag skips non-Float64 topics unless asked; asked, it decodes them
    assert list(read_bag(path)) == ['/u']
    for reader in (read_bag, read_bag_rosbags):
        s = reader(path, topics='/parameter_events')['/parameter_events']
        assert s.t_ns.tolist() == [e[0] for e in events]
        for msg, (t_ns, node, changed) in zip(s.values, events):
            assert msg.node == node
            assert (msg.stamp.sec, msg.stamp.nanosec) == divmod(t_ns, 10**9)
            assert msg.new_parameters == [] and len(msg.deleted_parameters) == 0
            assert {p.name: bag._parameter_value_py(p.value) for p in msg.changed_parameters} == changed
    with pytest.raises(BagError, match='unsupported value type'):
        parameter_event_cdr('/n', {'x': [1, 2]}, T0)


def test_exception_inside_with_leaves_nothing(tmp_path):
    path = tmp_path / 'aborted'
    with pytest.raises(RuntimeError, match='boom'):
        with BagWriter(path) as w:
            w.add_topic('/u', FLOAT64)
            w.write_many_float64('/u', np.zeros(100), np.arange(100))
            assert (tmp_path / 'aborted.partial').is_dir() and not path.exists()
            raise RuntimeError('boom')
    assert os.listdir(tmp_path) == []


def test_existing_dir_refused_then_overwritten(tmp_path):
    path = tmp_path / 'old'
    path.mkdir()
    (path / 'keep.txt').write_text('precious')
    with pytest.raises(BagError, match='not empty'):
        BagWriter(path)
    assert (path / 'keep.txt').read_text() == 'precious'
    assert sorted(os.listdir(tmp_path)) == ['old']
    # overwrite replaces the old content only once the new bag is complete
    with BagWriter(path, overwrite=True) as w:
        w.add_topic('/u', FLOAT64)
        w.write_float64('/u', 2.5, T0)
        assert (path / 'keep.txt').exists()
    assert sorted(os.listdir(path)) == ['metadata.yaml', 'old_0.mcap']
    assert read_bag(path)['/u'].values.tolist() == [2.5]
    # an existing empty directory is fine
    empty = tmp_path / 'empty'
    empty.mkdir()
    with BagWriter(empty) as w:
        w.add_topic('/u', FLOAT64)
    assert read_bag(empty)['/u'].values.size == 0
    assert bag_info(empty)['start_ns'] is None


def test_close_is_idempotent_and_final(tmp_path):
    w = BagWriter(tmp_path / 'b')
    w.add_topic('/u', FLOAT64)
    w.write_float64('/u', 1.0, 5)
    w.close()
    w.close()
    assert w.closed
    with pytest.raises(BagError, match='closed'):
        w.write_float64('/u', 1.0, 6)
    # a bag closed explicitly survives a later exception in its with block
    with pytest.raises(KeyboardInterrupt):
        with BagWriter(tmp_path / 'c') as w2:
            w2.add_topic('/u', FLOAT64)
            w2.write_float64('/u', 3.0, 7)
            w2.close()
            raise KeyboardInterrupt
    assert read_bag(tmp_path / 'c')['/u'].values.tolist() == [3.0]


def test_close_from_sigint_handler_gives_complete_bag(tmp_path):
    path = tmp_path / 'rec'
    w = BagWriter(path)
    w.add_topic('/u', FLOAT64)
    previous = signal.signal(signal.SIGINT, lambda signum, frame: w.close())
    written = 0
    try:
        for i in range(100_000):
            if i == 1000:
                os.kill(os.getpid(), signal.SIGINT)
            try:
                w.write_float64('/u', float(i), T0 + i)
            except BagError:
                break
            written += 1
    finally:
        signal.signal(signal.SIGINT, previous)
    assert w.closed and 1000 <= written < 100_000
    s = read_bag(path)['/u']
    np.testing.assert_array_equal(s.values, np.arange(written, dtype=float))
    assert bag_info(path)['message_count'] == written


def test_close_reentering_a_write_is_deferred(tmp_path):
    # What a signal handler calling close() in the middle of write() looks like, made deterministic.
    path = tmp_path / 'reenter'
    w = BagWriter(path)
    w.add_topic('/u', FLOAT64)
    w.write_float64('/u', 1.0, 1)
    real_add = w._mcap.add_message

    def add_then_interrupted(*args, **kwargs):
        w.close()  # re-entrant: must not finish the MCAP while this message is half added
        assert not w.closed
        real_add(*args, **kwargs)

    w._mcap.add_message = add_then_interrupted
    w.write_float64('/u', 2.0, 2)
    assert w.closed
    assert read_bag(path)['/u'].values.tolist() == [1.0, 2.0]
    assert read_bag_rosbags(path)['/u'].values.tolist() == [1.0, 2.0]


def test_truncated_mcap_is_an_error(tmp_path):
    path = tmp_path / 'cut'
    with BagWriter(path) as w:
        w.add_topic('/u', FLOAT64)
        w.write_many_float64('/u', np.arange(50_000.0), np.arange(50_000))
    mcap = path / 'cut_0.mcap'
    mcap.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    for fn in (read_bag, bag_info, read_parameter_events):
        with pytest.raises(BagError, match='truncated or corrupt') as err:
            fn(path)
        assert str(mcap) in str(err.value) and '\n' not in str(err.value)
    with pytest.raises(BagError, match='rosbags cannot read'):
        read_bag_rosbags(path)


def test_corrupt_chunk_is_an_error(tmp_path):
    path = tmp_path / 'flip'
    with BagWriter(path) as w:
        w.add_topic('/u', FLOAT64)
        w.write_many_float64('/u', np.arange(50_000.0), np.arange(50_000))
    mcap = path / 'flip_0.mcap'
    raw = bytearray(mcap.read_bytes())
    with open(mcap, 'rb') as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    raw[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # inside compressed data
    mcap.write_bytes(bytes(raw))
    with pytest.raises(BagError, match='truncated or corrupt'):
        read_bag(path)


def test_missing_things_are_errors(tmp_path, three_topic_bag):
    path = three_topic_bag[0]
    for reader in (read_bag, read_bag_rosbags):
        with pytest.raises(BagError, match='/nope') as err:
            reader(path, topics=['/u', '/nope'])
        assert 'not in bag' in str(err.value)
    with pytest.raises(BagError, match='no such bag'):
        read_bag(tmp_path / 'absent')
    (tmp_path / 'plain').mkdir()
    with pytest.raises(BagError, match='no metadata.yaml and no .mcap'):
        read_bag(tmp_path / 'plain')
    (tmp_path / 'junk.mcap').write_bytes(b'hello world')
    with pytest.raises(BagError, match='not an MCAP file'):
        read_bag(tmp_path / 'junk.mcap')
    # a directory with just the .mcap (metadata.yaml lost) still reads
    lone = tmp_path / 'lone'
    lone.mkdir()
    (lone / 'x.mcap').write_bytes((path / 'run1_0.mcap').read_bytes())
    assert len(read_bag(lone)['/e']) == N
    assert bag_info(lone)['topics']['/u']['count'] == N


def test_writer_input_errors(tmp_path):
    with BagWriter(tmp_path / 'w') as w:
        with pytest.raises(BagError, match='unknown message type'):
            w.add_topic('/x', 'sensor_msgs/msg/Image')
        w.add_topic('/s', 'std_msgs/msg/String')
        with pytest.raises(BagError, match='added twice'):
            w.add_topic('/s', 'std_msgs/msg/String')
        with pytest.raises(BagError, match='not std_msgs/msg/Float64'):
            w.write_float64('/s', 1.0, 0)
        with pytest.raises(BagError, match='was not added'):
            w.write('/nope', b'', 0)
        with pytest.raises(BagError, match='lacks'):
            w.add_topic('/q', FLOAT64, '- reliability: reliable')
        w.add_topic('/u', FLOAT64)
        with pytest.raises(BagError, match='3 values but 2 times'):
            w.write_many_float64('/u', [1.0, 2.0, 3.0], [1, 2])
        with pytest.raises(BagError, match='integers'):
            w.write_many_float64('/u', [1.0], [0.5])
        w.write('/s', b'\x00\x01\x00\x00\x03\x00\x00\x00hi\x00', 3)  # std_msgs/String "hi"
    assert read_bag(tmp_path / 'w', topics='/s')['/s'].values[0].data == 'hi'


def test_decode_float64_endianness():
    assert encode_float64(1.5) == b'\x00\x01\x00\x00' + struct.pack('<d', 1.5)
    assert decode_float64(encode_float64(-2.25)) == -2.25
    assert decode_float64(b'\x00\x00\x00\x00' + struct.pack('>d', 3.75)) == 3.75
    with pytest.raises(BagError):
        decode_float64(b'\x00\x07\x00\x00' + struct.pack('<d', 1.0))
    with pytest.raises(BagError):
        decode_float64(b'\x00\x01')


def test_big_endian_and_unordered_messages_read_back(tmp_path):
    path = tmp_path / 'mixed'
    with BagWriter(path) as w:
        w.add_topic('/u', FLOAT64)
        w.write('/u', b'\x00\x00\x00\x00' + struct.pack('>d', 7.0), 30)  # big-endian CDR
        w.write_float64('/u', 8.0, 10)
        w.write_many_float64('/u', [9.0, 10.0], [20, 10])
    for reader in (read_bag, read_bag_rosbags):
        s = reader(path)['/u']
        assert s.t_ns.tolist() == [10, 10, 20, 30]
        assert s.values.tolist() == [8.0, 10.0, 9.0, 7.0]  # log-time order, ties in write order


def test_reads_bags_written_by_other_tools(tmp_path):
    ts = get_typestore(Stores.ROS2_JAZZY)
    msg = ts.types[FLOAT64]
    n = 2000
    # a rosbag2 bag written by rosbags, one topic big-endian
    with RosbagsWriter(tmp_path / 'rb', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        a = w.add_connection('/a', FLOAT64, typestore=ts)
        b = w.add_connection('/b', FLOAT64, typestore=ts)
        for i in range(n):
            w.write(a, T0 + i, ts.serialize_cdr(msg(data=i / 3), FLOAT64))
            w.write(b, T0 + i, ts.serialize_cdr(msg(data=-i / 7), FLOAT64, little_endian=False))
    got = read_bag(tmp_path / 'rb')
    np.testing.assert_array_equal(got['/a'].values, np.arange(n) / 3)
    np.testing.assert_array_equal(got['/b'].values, -np.arange(n) / 7)
    np.testing.assert_array_equal(got['/b'].t_ns, T0 + np.arange(n))
    # bare MCAP files: chunks without message indexes, and no chunks at all
    for name, kwargs in [('noindex', {'index_types': IndexType.CHUNK}),
                         ('unchunked', {'use_chunking': False})]:
        path = tmp_path / f'{name}.mcap'
        with open(path, 'wb') as f:
            w = McapWriter(f, chunk_size=4096, **kwargs)
            w.start('ros2', 'test')
            cid = w.register_channel('/z', 'cdr', w.register_schema(FLOAT64, 'ros2msg', b'float64 data'))
            for i in range(n):
                w.add_message(cid, T0 + i, encode_float64(2.0 * i), T0 + i)
            w.finish()
        s = read_bag(path)['/z']
        np.testing.assert_array_equal(s.values, 2.0 * np.arange(n))
        np.testing.assert_array_equal(s.t_ns, T0 + np.arange(n))


def test_million_messages_is_fast(tmp_path):
    path = tmp_path / 'big'
    n = 1_000_000
    values = np.random.default_rng(2).standard_normal(n)
    times = T0 + np.arange(n, dtype=np.int64) * 10_000
    start = time.perf_counter()
    with BagWriter(path) as w:
        w.add_topic('/u', FLOAT64)
        assert w._mcap.bulk_ok  # the vectorised path, not 10 us per message
        w.write_many_float64('/u', values, times)
    written = time.perf_counter()
    s = read_bag(path)['/u']
    done = time.perf_counter()
    np.testing.assert_array_equal(s.values, values)
    np.testing.assert_array_equal(s.t_ns, times)
    # ~0.7 s and ~0.3 s on the development machine; generous bounds against slow CI
    assert written - start < 4.0 and done - written < 3.0
