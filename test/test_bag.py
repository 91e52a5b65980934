"""Tests for piezo_control.tools.bag: rosbag2 MCAP bags written and read without rosbag2."""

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

from piezo_control.tools import bag
from piezo_control.tools.bag import (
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


# ---------------------------------------------------------------------------------------------
# Crash safety: flush(), custom_data, and recovering what a killed writer left behind
# ---------------------------------------------------------------------------------------------

import json  # noqa: E402
import random  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from mcap.records import Chunk  # noqa: E402
from mcap.stream_reader import StreamReader, breakup_chunk  # noqa: E402

from piezo_control.tools import recover as recover_cli  # noqa: E402
from piezo_control.tools.bag import default_recovery_dir, qos_yaml, recover_bag  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _mcap_messages(path):
    """(topic, log_time, publish_time, sequence, data) of every message, through mcap's reader."""
    with open(path, 'rb') as f:
        return [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def _chunk_messages(raw):
    """Per chunk, the (topic, log_time, publish_time, sequence, data) of its messages, for every
    chunk mcap's StreamReader reads whole and CRC-valid from the start of a (possibly cut) file;
    stops at the first record it cannot read.  Independent of piezo_control.tools.bag's own scan."""
    import io
    channels, out = {}, []
    try:
        for rec in StreamReader(io.BytesIO(raw), skip_magic=False, emit_chunks=True).records:
            if not isinstance(rec, Chunk):
                continue
            msgs = []
            for r in breakup_chunk(rec, validate_crc=True):
                if hasattr(r, 'topic'):
                    channels[r.id] = r.topic
                elif hasattr(r, 'channel_id'):
                    msgs.append((channels[r.channel_id], r.log_time, r.publish_time, r.sequence,
                                 bytes(r.data)))
            out.append(msgs)
    except Exception:  # the cut: EndOfFile, bad opcode, decompression or CRC error ...
        pass
    return out


def _messages_of_complete_chunks_bytes(raw):
    return [m for chunk in _chunk_messages(raw) for m in chunk]


def _messages_of_complete_chunks(path):
    return _messages_of_complete_chunks_bytes(Path(path).read_bytes())


def _recovered_messages(bagdir):
    return _mcap_messages(next(Path(bagdir).glob('*.mcap')))


def test_flush_puts_the_open_chunk_on_disk_and_custom_data_lands_in_metadata(tmp_path):
    path = tmp_path / 'run'
    w = BagWriter(path)
    w.add_topic('/e', FLOAT64)
    w.add_topic('/parameter_events', PARAMETER_EVENT)
    for i in range(100):  # the per-message path: stays in the open chunk until flushed
        w.write_float64('/e', float(i), T0 + i)
    w.write('/parameter_events', parameter_event_cdr('/n', {'kp': 0.8}, T0), T0)
    partial = tmp_path / 'run.partial'
    with pytest.raises(BagError, match='nothing to recover'):
        recover_bag(partial, tmp_path / 'early')  # nothing is on disk yet but the header
    assert not (tmp_path / 'early').exists()
    w.flush()
    # the writer is still open: its file now holds a complete chunk (no fsync needed for that)
    report = recover_bag(partial, tmp_path / 'snap')
    assert report['topics']['/e']['count'] == 100 and report['topics']['/parameter_events']['count'] == 1
    assert report['damage']['reason'].startswith('the file ends there')  # no footer yet
    np.testing.assert_array_equal(read_bag(tmp_path / 'snap')['/e'].values, np.arange(100.0))
    assert read_parameter_events(tmp_path / 'snap') == [(T0, '/n', {'kp': 0.8})]
    w.flush()  # nothing new: writes no empty chunk
    w.write_float64('/e', 100.0, T0 + 100)
    with pytest.raises(BagError, match='custom_data'):
        w.set_custom_data('piezo.recording', {'complete': True})
    with pytest.raises(BagError, match='custom_data key'):
        w.set_custom_data('', 'x')
    w.set_custom_data('piezo.recording', 'draft')
    w.set_custom_data('piezo.recording', json.dumps({'complete': True, 'dropped': 0}))
    assert w.custom_data == {'piezo.recording': '{"complete": true, "dropped": 0}'}
    w.close()
    w.flush()  # a no-op once closed (a timer may fire after a signal handler closed the bag)
    with pytest.raises(BagError, match='closed'):
        w.set_custom_data('k', 'v')
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['custom_data'] == {'piezo.recording': '{"complete": true, "dropped": 0}'}
    assert json.loads(meta['custom_data']['piezo.recording']) == {'complete': True, 'dropped': 0}
    assert bag_info(path)['custom_data'] == meta['custom_data']
    # recovering a finished file (as if its footer had died) keeps its custom_data
    recover_bag(path, tmp_path / 'again')
    again = bag_info(tmp_path / 'again')['custom_data']
    assert again['piezo.recording'] == meta['custom_data']['piezo.recording']
    assert json.loads(again['piezo.recovery'])['damage'] is None
    with Reader(path) as r:
        assert r.storage.metadata.custom == meta["custom_data"]  # rosbags parses it too
    assert read_bag(path)['/e'].values.tolist() == [float(i) for i in range(101)]
    with open(path / 'run_0.mcap', 'rb') as f:
        embedded = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert 'piezo.recording' in yaml.safe_load(embedded['rosbag2']['serialized_metadata'])['custom_data']


_KILLED_WRITER = r'''
import sys, time
import numpy as np
from piezo_control.tools.bag import BagWriter, FLOAT64, qos_yaml
T0, BLOCK = int(sys.argv[2]), 150
w = BagWriter(sys.argv[1], chunk_size=4096)  # small chunks: a kill lands among many chunk writes
w.add_topic('/u', FLOAT64, qos_yaml(depth=1000))
w.add_topic('/y', FLOAT64)
w.add_topic('/e', FLOAT64)
n = ne = 0
deadline = time.monotonic() + 30
while time.monotonic() < deadline:
    k = np.arange(n, n + BLOCK)
    w.write_many_float64('/u', k * 0.5, T0 + k * 1000)
    w.write_many_float64('/y', -k * 0.25, T0 + k * 1000)
    for j in range(5):  # the per-message path, pushed out by flush()
        w.write_float64('/e', float(ne), T0 + ne * 100_000)
        ne += 1
    n += BLOCK
    w.flush()
    print(n, ne, flush=True)  # everything up to here is in the OS's hands
    time.sleep(0.002)  # ~100 000 messages/s: enough chunks, and the test's checks stay fast
w.close()
'''


def test_sigkilled_writer_loses_only_the_chunk_being_built(tmp_path):
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    path = tmp_path / 'rec'
    proc = subprocess.Popen([sys.executable, '-c', _KILLED_WRITER, str(path), str(T0)],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()  # some chunks exist
        assert first, 'the writer died on its own'
        time.sleep(rng.uniform(0.0, 0.4))
        proc.send_signal(signal.SIGKILL)
        lines = [first] + proc.stdout.readlines()
    finally:
        proc.kill()
        proc.wait()
    flushed_u, flushed_e = map(int, lines[-1].split())
    partial = tmp_path / 'rec.partial'
    assert not path.exists() and (partial / 'rec_0.mcap').exists()
    report = recover_bag(partial, default_recovery_dir(partial))
    assert report['output'] == str(path) and not report['complete'] and report['damage']
    # every message of every complete chunk is back, byte for byte (seq and publish time too)
    expected = _messages_of_complete_chunks(partial / 'rec_0.mcap')
    got = _recovered_messages(path)
    assert got == expected, f'seed {seed}'
    counts = {t: report['topics'][t]['count'] for t in ('/u', '/y', '/e')}
    assert counts['/u'] >= flushed_u and counts['/y'] >= flushed_u and counts['/e'] >= flushed_e, \
        f'seed {seed}: lost flushed data ({counts} vs {flushed_u}, {flushed_e})'
    for reader in (read_bag, read_bag_rosbags):
        s = reader(path)
        k = np.arange(counts['/u'])
        np.testing.assert_array_equal(s['/u'].t_ns, T0 + k * 1000)
        np.testing.assert_array_equal(s['/u'].values, k * 0.5)
        np.testing.assert_array_equal(s['/y'].values, -np.arange(counts['/y']) * 0.25)
        np.testing.assert_array_equal(s['/e'].values, np.arange(counts['/e'], dtype=float))
        np.testing.assert_array_equal(s['/e'].t_ns, T0 + np.arange(counts['/e']) * 100_000)
    info = bag_info(path)
    assert info['topics']['/u']['qos'][0]['depth'] == 1000
    assert json.loads(yaml.safe_load((path / 'metadata.yaml').read_text())
                      ['rosbag2_bagfile_information']['custom_data']['piezo.recovery'])['damage']


def _chunked_bag(path):
    """A finished bag of ~25 small chunks: two bulk Float64 topics, one per-message Float64
    topic and parameter events (variable-size records: the chunk walker's slow path)."""
    n = 1500
    k = np.arange(n)
    with BagWriter(path, chunk_size=4096) as w:
        w.add_topic('/u', FLOAT64, qos_yaml(depth=7))
        w.add_topic('/y', FLOAT64)
        w.add_topic('/e', FLOAT64)
        w.add_topic('/parameter_events', PARAMETER_EVENT)
        for b in range(0, n, 300):
            w.write_many_float64('/u', k[b:b + 300] * 1.5, T0 + k[b:b + 300])
            w.write_many_float64('/y', -k[b:b + 300] * 1.0, T0 + k[b:b + 300])
            for j in range(b, b + 300, 10):
                w.write_float64('/e', float(j), T0 + j)
            w.write('/parameter_events', parameter_event_cdr('/n', {'b': b}, T0 + b), T0 + b)
    return next(path.glob('*.mcap'))


@pytest.fixture(scope='module')
def chunked_bag(tmp_path_factory):
    mcap = _chunked_bag(tmp_path_factory.mktemp('chunked') / 'full')
    raw = mcap.read_bytes()
    with open(mcap, 'rb') as f:
        summary = make_reader(f).get_summary()
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 15
    # per_chunk[k]: how many messages chunks 0..k hold, through mcap's own chunk decoding
    per_chunk = np.cumsum([len(c) for c in _chunk_messages(raw)]).tolist()
    assert len(per_chunk) == len(chunks)
    everything = _mcap_messages(mcap)
    return raw, chunks, per_chunk, everything


def test_truncation_anywhere_recovers_exactly_the_chunks_before_the_cut(tmp_path, chunked_bag):
    raw, chunks, per_chunk, everything = chunked_bag
    rng = np.random.default_rng(5)
    file_order = _messages_of_complete_chunks_bytes(raw)
    assert sorted(file_order) == sorted(everything)
    src = tmp_path / 'cut.partial'
    src.mkdir()
    n_cases = 0
    for k in list(range(0, len(chunks), 3)) + [len(chunks) - 1]:
        ci = chunks[k]
        a, length = ci.chunk_start_offset, ci.chunk_length
        expected = file_order[:per_chunk[k - 1]] if k else []
        for cut in sorted({a, a + 9, a + int(rng.integers(10, length - 1)), a + length - 1}):
            for tail in (b'', bytes(4096), rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()):
                data = raw[:cut] + tail
                if data[a:a + length] == raw[a:a + length]:
                    continue  # the tail happens to restore the chunk's last bytes (often a zero)
                (src / 'cut_0.mcap').write_bytes(data)
                out = tmp_path / f'out{n_cases}'
                n_cases += 1
                if not expected:
                    with pytest.raises(BagError, match='nothing to recover'):
                        recover_bag(src, out)
                    assert not out.exists()
                    continue
                report = recover_bag(src, out)
                if tail:  # the fast check: every Float64 stamp and value
                    got = read_bag(out)
                    for topic in ('/u', '/y', '/e'):
                        want = [(m[1], decode_float64(m[4])) for m in expected if m[0] == topic]
                        assert list(zip(got[topic].t_ns.tolist(), got[topic].values.tolist())) \
                            == sorted(want), (k, cut - a, len(tail))
                    assert report['messages'] == len(expected)
                else:  # the whole check through mcap's reader: bytes, seq, publish times
                    assert _recovered_messages(out) == expected, (k, cut - a)
                d = report['damage']
                assert d['chunk'] == k and d['offset'] == a and report['chunks'] == k, d
                assert report['recovered_bytes'] == a
    # a cut in chunk k's message indexes keeps chunk k; a cut in the summary loses nothing
    k = len(chunks) // 2
    end_k = chunks[k].chunk_start_offset + chunks[k].chunk_length
    (src / 'cut_0.mcap').write_bytes(raw[:end_k + 20])
    report = recover_bag(src, tmp_path / 'idx')
    assert _recovered_messages(tmp_path / 'idx') == file_order[:per_chunk[k]]
    assert report['damage']['record'] == 'message index' and report['damage']['chunk'] == k + 1
    last = chunks[-1]
    summary_start = struct.unpack_from('<Q', raw, len(raw) - 8 - 20)[0]
    (src / 'cut_0.mcap').write_bytes(raw[:summary_start + 30])
    report = recover_bag(src, tmp_path / 'summ')
    assert report['damage'] is None and report['complete'] and report['chunks'] == len(chunks)
    assert last.chunk_start_offset < summary_start
    got = tmp_path / 'summ'
    assert _recovered_messages(got) == everything  # the same file order as the original
    full = read_bag(chunked_bag_path(raw, tmp_path))
    for reader in (read_bag, read_bag_rosbags):
        s = reader(got)
        for topic in ('/u', '/y', '/e'):
            np.testing.assert_array_equal(s[topic].t_ns, full[topic].t_ns)
            np.testing.assert_array_equal(s[topic].values, full[topic].values)
    assert len(read_parameter_events(got)) == 5
    info = bag_info(got)
    assert {t: e['count'] for t, e in info['topics'].items()} == \
        {'/u': 1500, '/y': 1500, '/e': 150, '/parameter_events': 5}
    assert info['topics']['/u']['qos'][0]['depth'] == 7
    assert n_cases > 50


def chunked_bag_path(raw, tmp_path):
    """The original file as a standalone .mcap (read_bag accepts one)."""
    p = tmp_path / 'original.mcap'
    p.write_bytes(raw)
    return p


def test_recover_checks_chunk_crc_and_decompression(tmp_path, chunked_bag):
    raw, chunks, per_chunk, _ = chunked_bag
    file_order = _messages_of_complete_chunks_bytes(raw)
    src = tmp_path / 'flip.partial'
    src.mkdir()
    k = 6
    ci = chunks[k]
    for where, reason in ((ci.chunk_start_offset + ci.chunk_length - 3, 'decompress|CRC'),
                          (ci.chunk_start_offset + 9 + 16, 'header says|decompress|CRC')):
        bad = bytearray(raw)
        bad[where] ^= 0x5A
        (src / 'flip_0.mcap').write_bytes(bytes(bad))
        out = tmp_path / f'flip{where}'
        report = recover_bag(src, out)
        assert report['damage']['chunk'] == k and report['damage']['offset'] == ci.chunk_start_offset
        assert re.search(reason, report['damage']['reason']), report['damage']
        assert _recovered_messages(out) == file_order[:per_chunk[k - 1]]


def test_read_bag_on_a_killed_writers_output_is_one_line(tmp_path, chunked_bag, capsys):
    raw, chunks, _, _ = chunked_bag
    partial = tmp_path / 'run.partial'
    partial.mkdir()
    k = 4
    cut = chunks[k].chunk_start_offset + 100
    mcap = partial / 'run_0.mcap'
    mcap.write_bytes(raw[:cut] + bytes(5000))
    for fn in (read_bag, bag_info, read_parameter_events):
        with pytest.raises(BagError) as err:
            fn(partial)
        msg = str(err.value)
        assert '\n' not in msg and str(mcap) in msg, msg
        assert f'byte {chunks[k].chunk_start_offset}' in msg and f'in chunk {k}' in msg, msg
        assert f'piezo-recover {partial}' in msg, msg
    with pytest.raises(BagError, match=r'run\.partial exists.*piezo-recover'):
        read_bag(tmp_path / 'run')
    # a finished bag whose chunk is damaged names the chunk too
    with pytest.raises(BagError, match=r'truncated or corrupt.*chunk 3.*piezo-recover'):
        bad = bytearray(raw)
        bad[chunks[3].chunk_start_offset + chunks[3].chunk_length - 2] ^= 0xFF
        (tmp_path / 'bad.mcap').write_bytes(bytes(bad))
        read_bag(tmp_path / 'bad.mcap')
    from piezo_control.tools.analysis import cli as analyze_cli
    assert analyze_cli.main([str(partial), '--out', str(tmp_path / 'an')]) == 1
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('piezo-analyze: error: ') and 'piezo-recover' in err
    assert not (tmp_path / 'an').exists()


def test_piezo_recover_cli(tmp_path, chunked_bag, capsys):
    raw, chunks, per_chunk, _ = chunked_bag
    partial = tmp_path / 'run.partial'
    partial.mkdir()
    k = 9
    (partial / 'run_0.mcap').write_bytes(raw[:chunks[k].chunk_start_offset + 77])
    assert recover_cli.main([str(partial)]) == 0
    out, err = capsys.readouterr()
    assert err == ''
    lines = out.splitlines()
    topics = {line.split()[0]: int(line.split()[1]) for line in lines[:4]}
    assert set(topics) == {'/u', '/y', '/e', '/parameter_events'}
    assert sum(topics.values()) == per_chunk[k - 1]
    assert lines[4].startswith(f'damage begins at byte {chunks[k].chunk_start_offset} of ')
    assert f'in chunk {k} (chunks 0-{k - 1} are complete)' in lines[4]
    assert (tmp_path / 'run' / 'metadata.yaml').exists() and (tmp_path / 'run' / 'run_0.mcap').exists()
    assert len(_recovered_messages(tmp_path / 'run')) == per_chunk[k - 1]
    assert partial.exists()  # the input is left alone

    def error(argv):
        before = sorted(p.name for p in tmp_path.iterdir())
        assert recover_cli.main(argv) == 1
        out, err = capsys.readouterr()
        assert out == '' and err.count('\n') == 1 and err.startswith('piezo-recover: error: '), err
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written
        return err

    assert 'not empty' in error([str(partial)])  # run/ exists now
    assert 'no such file' in error([str(tmp_path / 'absent.partial')])
    (tmp_path / 'junk.mcap').write_bytes(b'not an mcap at all')
    assert 'not an MCAP' in error([str(tmp_path / 'junk.mcap'), '--out', str(tmp_path / 'j')])
    (tmp_path / 'empty.partial').mkdir()
    assert 'no .mcap' in error([str(tmp_path / 'empty.partial')])
    early = tmp_path / 'early.partial'
    early.mkdir()
    (early / 'early_0.mcap').write_bytes(raw[:chunks[0].chunk_start_offset + 50])
    assert 'nothing to recover' in error([str(early)])
    assert 'input itself' in error([str(partial), '--out', str(partial), '--overwrite'])
    assert 'unrecognized arguments' in error([str(partial), '--bogus'])
    # --overwrite replaces the earlier output; the console script is installed
    (partial / 'run_0.mcap').write_bytes(raw)
    script = Path(sys.executable).with_name('piezo-recover')
    res = subprocess.run([str(script), str(partial), '--overwrite'], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert 'no damage' in res.stdout
    assert bag_info(tmp_path / 'run')['message_count'] == len(_messages_of_complete_chunks_bytes(raw))
    assert not list(tmp_path.glob('*.recovering-*'))
