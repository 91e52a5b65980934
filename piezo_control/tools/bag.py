"""rosbag2-compatible MCAP bags (ROS 2 Jazzy, metadata version 9), written and read without rosbag2.

A bag is a directory ``BAGDIR/`` holding ``metadata.yaml`` and one ``BAGDIR_0.mcap``; ``ros2 bag``
and ``rosbags`` open it like a bag recorded by ``ros2 bag record -s mcap``.  No rclpy import: the
offline tools use this module too.  recover_bag() (``piezo-recover``) turns what a killed writer
left in ``BAGDIR.partial/`` into a bag (docs/recording.md).
"""

from __future__ import annotations

import operator
import os
import shutil
import struct
import threading
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable

import numpy as np
import yaml
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import MessageIndex
from mcap.data_stream import RecordBuilder
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from piezo_control.core.modelfile import DEFAULT_UNITS
from piezo_control.core.params import SIGNAL_UNIT, SIGNALS

__all__ = [
    "CUSTOM_DATA_KEY", "FLOAT64", "PARAMETER_EVENT", "CLOCK", "STRING", "MESSAGE_DEFINITIONS", "BagError", "BagWriter",
    "Series", "encode_float64", "decode_float64", "qos_yaml", "parameter_event_cdr", "read_bag",
    "read_bag_rosbags", "read_parameter_events", "bag_info", "recover_bag", "default_recovery_dir",
    "describe_damage",
]

CUSTOM_DATA_KEY = "piezo.recording"   # metadata.yaml custom_data: the recorder's completeness report
UNITS_KEY = "piezo.units"             # metadata.yaml custom_data: the topics' units (units_custom_data)
FLOAT64 = "std_msgs/msg/Float64"
PARAMETER_EVENT = "rcl_interfaces/msg/ParameterEvent"
CLOCK = "rosgraph_msgs/msg/Clock"
STRING = "std_msgs/msg/String"

# Message definitions as rosbag2 stores them in the MCAP schema records: the type's own fields,
# then every dependency after an 80 '=' separator line and "MSG: pkg/Type".  Comments are left out.
_SEP = "=" * 80 + "\n"
_MSGDEF_TIME = "int32 sec\nuint32 nanosec\n"
MSGDEF_FLOAT64 = "float64 data\n"
MSGDEF_STRING = "string data\n"
MSGDEF_CLOCK = "builtin_interfaces/Time clock\n" + _SEP + "MSG: builtin_interfaces/Time\n" + _MSGDEF_TIME
MSGDEF_PARAMETER_EVENT = (
    "builtin_interfaces/Time stamp\n"
    "string node\n"
    "rcl_interfaces/Parameter[] new_parameters\n"
    "rcl_interfaces/Parameter[] changed_parameters\n"
    "rcl_interfaces/Parameter[] deleted_parameters\n"
    + _SEP + "MSG: builtin_interfaces/Time\n" + _MSGDEF_TIME
    + _SEP + "MSG: rcl_interfaces/Parameter\n"
    "string name\n"
    "rcl_interfaces/ParameterValue value\n"
    + _SEP + "MSG: rcl_interfaces/ParameterValue\n"
    "uint8 type\n"
    "bool bool_value\n"
    "int64 integer_value\n"
    "float64 double_value\n"
    "string string_value\n"
    "byte[] byte_array_value\n"
    "bool[] bool_array_value\n"
    "int64[] integer_array_value\n"
    "float64[] double_array_value\n"
    "string[] string_array_value\n"
)
MESSAGE_DEFINITIONS = {
    FLOAT64: MSGDEF_FLOAT64,
    PARAMETER_EVENT: MSGDEF_PARAMETER_EVENT,
    CLOCK: MSGDEF_CLOCK,
    STRING: MSGDEF_STRING,
}

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 20  # opcode, record length, summary_start, summary_offset_start, crc
_CDR_LE = b"\x00\x01\x00\x00"
# One Float64 message record as it sits in a chunk: opcode, length, channel, sequence, log time,
# publish time, then the 12 CDR bytes (encapsulation header + value).  Packed, 43 bytes.
_F64_RECORD = np.dtype([
    ("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log", "<u8"),
    ("pub", "<u8"), ("cdr", "<u4"), ("value", "<f8"),
])
_QOS_KEYS = ("history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
             "liveliness_lease_duration", "avoid_ros_namespace_conventions")


class BagError(Exception):
    """A bag could not be written or read; the message is one line naming the file and the problem."""


# ---------------------------------------------------------------------------------------------
# CDR helpers
# ---------------------------------------------------------------------------------------------

def encode_float64(x: float) -> bytes:
    """CDR (little endian) bytes of a std_msgs/msg/Float64."""
    try:
        return _CDR_LE + struct.pack("<d", x)
    except struct.error:
        raise BagError(f"Float64 value must be a real number, got {type(x).__name__}") from None


def decode_float64(b: bytes) -> float:
    """Value of a CDR std_msgs/msg/Float64, either endianness."""
    if len(b) < 12 or b[0] != 0 or b[1] not in (0, 1):
        raise BagError(f"not a CDR std_msgs/msg/Float64: {bytes(b[:12])!r}")
    return struct.unpack_from("<d" if b[1] == 1 else ">d", b, 4)[0]


@lru_cache(maxsize=1)
def _typestore():
    # Imported lazily: building the Jazzy typestore costs ~0.2 s and most callers never need it.
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def parameter_event_cdr(node_name: str, changed: dict, stamp_ns: int) -> bytes:
    """CDR bytes of an rcl_interfaces/msg/ParameterEvent reporting ``changed`` parameters.

    Values may be bool, int, float or str (numpy scalars too).
    """
    ts = _typestore()
    t = ts.types
    stamp_ns = _as_int(stamp_ns, "stamp_ns")
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    if not -2**31 <= sec < 2**31:
        raise BagError(f"parameter event stamp {stamp_ns} ns does not fit builtin_interfaces/Time")
    params = []
    for name, value in changed.items():
        if not isinstance(name, str) or not name:
            raise BagError(f"parameter name must be a non-empty string, got {name!r}")
        params.append(t["rcl_interfaces/msg/Parameter"](name=name, value=_parameter_value(name, value)))
    msg = t[PARAMETER_EVENT](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
        node=str(node_name), new_parameters=[], changed_parameters=params, deleted_parameters=[])
    return bytes(ts.serialize_cdr(msg, PARAMETER_EVENT, little_endian=True))


def _parameter_value(name, value):
    # rcl_interfaces/msg/ParameterType: 1 bool, 2 integer, 3 double, 4 string.
    fields = dict(type=0, bool_value=False, integer_value=0, double_value=0.0, string_value="")
    if isinstance(value, (bool, np.bool_)):  # before int: bool is an int subclass
        fields.update(type=1, bool_value=bool(value))
    elif isinstance(value, (int, np.integer)):
        if not -2**63 <= int(value) < 2**63:
            raise BagError(f"parameter {name!r}: integer {value} does not fit int64")
        fields.update(type=2, integer_value=int(value))
    elif isinstance(value, (float, np.floating)):
        fields.update(type=3, double_value=float(value))
    elif isinstance(value, str):
        fields.update(type=4, string_value=value)
    else:
        raise BagError(f"parameter {name!r}: unsupported value type {type(value).__name__} "
                       "(bool, int, float or str)")
    return _typestore().types["rcl_interfaces/msg/ParameterValue"](
        **fields,
        byte_array_value=np.empty(0, np.uint8), bool_array_value=np.empty(0, np.bool_),
        integer_array_value=np.empty(0, np.int64), double_array_value=np.empty(0, np.float64),
        string_array_value=[])


def _parameter_value_py(v):
    """Python value of a decoded ParameterValue (mcap_ros2 or rosbags object)."""
    kind = int(v.type)
    if kind == 1:
        return bool(v.bool_value)
    if kind == 2:
        return int(v.integer_value)
    if kind == 3:
        return float(v.double_value)
    if kind == 4:
        return str(v.string_value)
    arrays = {5: "byte_array_value", 6: "bool_array_value", 7: "integer_array_value",
              8: "double_array_value", 9: "string_array_value"}
    if kind in arrays:
        return [x.item() if hasattr(x, "item") else x for x in getattr(v, arrays[kind])]
    return None  # PARAMETER_NOT_SET


def qos_yaml(*, reliability="reliable", durability="volatile", history="keep_last", depth=10) -> str:
    """An ``offered_qos_profiles`` YAML string (one profile, rosbag2 v9 spelling) for add_topic."""
    zero = {"sec": 0, "nsec": 0}
    profile = {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": dict(zero), "lifespan": dict(zero),
        "liveliness": "automatic", "liveliness_lease_duration": dict(zero),
        "avoid_ros_namespace_conventions": False,
    }
    return yaml.safe_dump([profile], sort_keys=False, default_flow_style=False).strip()


def _parse_qos(topic, qos) -> list:
    if qos is None or (isinstance(qos, str) and not qos.strip()):
        return []
    if isinstance(qos, str):
        try:
            qos = yaml.safe_load(qos)
        except yaml.YAMLError as exc:
            raise BagError(f"topic {topic}: qos_yaml is not valid YAML ({_one_line(exc)})") from None
    if not isinstance(qos, list) or not all(isinstance(p, dict) for p in qos):
        raise BagError(f"topic {topic}: qos_yaml must be a YAML list of QoS profiles")
    for p in qos:
        # rosbag2 reads every one of these keys; a missing one makes `ros2 bag play` fail later.
        missing = [k for k in _QOS_KEYS if k not in p]
        if missing:
            raise BagError(f"topic {topic}: QoS profile lacks {', '.join(missing)}")
    return qos


def _as_int(x, what) -> int:
    try:
        return operator.index(x)
    except TypeError:
        raise BagError(f"{what} must be an integer (nanoseconds), got {type(x).__name__}") from None


def _one_line(exc) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------

class _ArrayMessageIndex(MessageIndex):
    """A MessageIndex whose (log_time, offset) pairs live in one numpy array (bulk path)."""

    def __init__(self, channel_id: int, pairs: np.ndarray):
        super().__init__(channel_id=channel_id, records=[])
        self.pairs = np.ascontiguousarray(pairs, dtype="<u8")

    def write(self, stream):
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(self.pairs.nbytes)
        stream.write(self.pairs.tobytes())
        stream.finish_record()


class _ToOs:
    """The output stream handed to mcap's Writer: every write goes straight to the OS.

    The Writer buffers a chunk in memory and writes it with its message indexes when it is
    finished (and every other record whole), so with no Python-level file buffer in between the
    file always ends at the last chunk written: a SIGKILL loses only the chunk being built (a
    write the kernel was in the middle of at most leaves one truncated record, which
    recover_bag drops).  No fsync here -- only at close.
    """

    __slots__ = ("raw",)

    def __init__(self, raw):
        self.raw = raw  # an unbuffered FileIO

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        total = len(view)
        while len(view):
            n = self.raw.write(view)  # a regular file takes it all; loop on a short write anyway
            view = view[n:]
        return total

    def tell(self) -> int:
        return self.raw.tell()

    def flush(self):
        pass


class _McapWriter(Writer):
    """mcap's Writer plus a bulk path for fixed-size records.

    Writer.add_message costs ~10 us per message (1e6 messages = 10 s), so the bulk path hands whole
    prebuilt chunks to Writer's own chunk builder, statistics and chunk finaliser (private names of
    mcap 1.6).  If those names are gone in another mcap version, bulk_ok is False and callers fall
    back to add_message: slower, never wrong.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.chunk_size = kwargs.get("chunk_size", 1024 * 1024)
        cb = getattr(self, "_Writer__chunk_builder", None)
        self.bulk_ok = (
            cb is not None and hasattr(self, "_Writer__statistics")
            and callable(getattr(self, "_Writer__finalize_chunk", None))
            and all(hasattr(cb, n) for n in ("record_writer", "num_messages", "message_indices",
                                             "message_start_time", "message_end_time"))
        )

    def add_records_bulk(self, channel_id: int, records: np.ndarray, log_times: np.ndarray):
        """Append packed message records (structured array, all of ``channel_id``) as whole chunks."""
        cb = self._Writer__chunk_builder
        stats = self._Writer__statistics
        finalize = self._Writer__finalize_chunk
        # Start from a chunk without messages so that the index of each bulk chunk is one array.
        finalize()
        size = records.dtype.itemsize
        per_chunk = max(1, self.chunk_size // size)
        for start in range(0, len(records), per_chunk):
            block = records[start:start + per_chunk]
            times = log_times[start:start + per_chunk]
            tmin, tmax = int(times.min()), int(times.max())
            base = cb.count  # schema/channel records registered since the last chunk come first
            cb.record_writer.write(block.tobytes())
            cb.num_messages = len(block)
            cb.message_start_time, cb.message_end_time = tmin, tmax
            pairs = np.empty((len(block), 2), dtype="<u8")
            pairs[:, 0] = times
            pairs[:, 1] = base + np.arange(len(block), dtype=np.uint64) * size
            cb.message_indices[channel_id] = _ArrayMessageIndex(channel_id, pairs)
            if stats.message_count == 0:
                stats.message_start_time = tmin
            else:
                stats.message_start_time = min(stats.message_start_time, tmin)
            stats.message_end_time = max(stats.message_end_time, tmax)
            stats.message_count += len(block)
            stats.channel_message_counts[channel_id] += len(block)
            finalize()

    def flush_chunk(self):
        """Finish the chunk being built (if it holds a message) and write it out."""
        flush = getattr(Writer, "flush", None)  # mcap >= 1.2
        if flush is not None:
            flush(self)
        else:
            self._Writer__finalize_chunk()


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel_id: int
    qos: list
    qos_str: str
    count: int = 0
    seq: int = 0


class BagWriter:
    """Writes one rosbag2 MCAP bag directory.

    Files go to ``BAGDIR.partial/`` and are renamed to ``BAGDIR`` by close(), so BAGDIR only ever
    exists complete.  Used as a context manager, an exception escaping the block removes the
    partial directory (nothing half-written is left behind).  close() may be called from a signal
    handler: it finishes a complete bag from everything written so far.  If the handler
    interrupted a write of this writer, the close completes as soon as that write returns.
    With ``overwrite=True`` an existing BAGDIR is replaced at close(), not before.

    Every finished chunk is handed to the OS as it is written (no fsync until close), and flush()
    finishes the chunk being built, so a writer killed outright (SIGKILL, power kept) leaves a
    ``BAGDIR.partial/`` that recover_bag() / ``piezo-recover`` turn into a bag holding everything
    up to the last chunk written.
    """

    def __init__(self, bagdir, *, overwrite: bool = False, chunk_size: int = 1024 * 1024):
        final = Path(bagdir).expanduser().absolute()
        if not final.name:
            raise BagError(f"{bagdir}: not a usable bag directory name")
        partial = final.with_name(final.name + ".partial")
        if final.exists() and not final.is_dir():
            raise BagError(f"{final}: exists and is not a directory")
        if final.is_dir() and any(final.iterdir()) and not overwrite:
            raise BagError(f"{final}: directory exists and is not empty (pass overwrite=True to replace it)")
        if partial.exists():
            if not overwrite:
                raise BagError(f"{partial}: a partial bag is in the way (a writer crashed or is still "
                               "running); piezo-recover saves what it holds; remove it or pass "
                               "overwrite=True")
            _remove(partial)
        self.path = final
        self.overwrite = overwrite
        self._partial = partial
        self._mcap_name = f"{final.name}_0.mcap"
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._custom: dict[str, str] = {}
        self._count = 0
        self._t_min: int | None = None
        self._t_max: int | None = None
        # RLock: close() from a signal handler runs on the thread it interrupted; _busy tells it so.
        self._lock = threading.RLock()
        self._busy = False
        self._close_pending = False
        self._closed = False
        self._file = None
        try:
            partial.mkdir(parents=True)
            # Unbuffered: see _ToOs.
            self._file = open(partial / self._mcap_name, "wb", buffering=0)
            self._mcap = _McapWriter(_ToOs(self._file), chunk_size=chunk_size,
                                     compression=CompressionType.ZSTD, index_types=IndexType.ALL)
            self._mcap.start(profile="ros2", library=f"piezo_control.tools.bag; {LIBRARY_IDENTIFIER}")
        except OSError as exc:
            self._discard()
            raise BagError(f"{final}: cannot create bag: {_one_line(exc)}") from None

    # -- context manager ------------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        elif not self._closed:
            self.abort()
        return False

    @property
    def closed(self) -> bool:
        return self._closed

    # -- topics and messages --------------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, qos_yaml: str = "") -> int:
        """Declare a topic; returns its MCAP channel id."""
        if not isinstance(name, str) or not name.startswith("/") or len(name) < 2:
            raise BagError(f"{self.path}: topic name must be absolute like '/x', got {name!r}")
        if msgtype not in MESSAGE_DEFINITIONS:
            raise BagError(f"{self.path}: topic {name}: unknown message type {msgtype!r} "
                           f"(known: {', '.join(MESSAGE_DEFINITIONS)})")
        qos = _parse_qos(name, qos_yaml)
        qos_str = yaml.safe_dump(qos, sort_keys=False, default_flow_style=False).strip() if qos else ""
        with self._op():
            if name in self._topics:
                raise BagError(f"{self.path}: topic {name} added twice")
            schema_id = self._schemas.get(msgtype)
            if schema_id is None:
                schema_id = self._mcap.register_schema(
                    msgtype, "ros2msg", MESSAGE_DEFINITIONS[msgtype].encode())
                self._schemas[msgtype] = schema_id
            # The same channel metadata keys as rosbag2's mcap storage plugin writes.
            cid = self._mcap.register_channel(
                name, "cdr", schema_id, {"offered_qos_profiles": qos_str, "topic_type_hash": ""})
            self._topics[name] = _Topic(name, msgtype, cid, qos, qos_str)
            return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None):
        """Write one message (CDR bytes) at log time ``log_time_ns``."""
        log_time_ns = _as_int(log_time_ns, "log_time_ns")
        publish_time_ns = log_time_ns if publish_time_ns is None else _as_int(publish_time_ns,
                                                                               "publish_time_ns")
        # rosbag2 keeps times as int64 nanoseconds; MCAP's uint64 could hold more than it reads.
        if not 0 <= log_time_ns < 2**63 or not 0 <= publish_time_ns < 2**63:
            raise BagError(f"{self.path}: topic {topic}: times must be in [0, 2**63) ns")
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise BagError(f"{self.path}: topic {topic}: data must be bytes, got {type(data).__name__}")
        data = bytes(data)
        with self._op():
            t = self._topic(topic)
            if t.msgtype == FLOAT64 and (len(data) < 12 or data[0] != 0 or data[1] > 1):
                # Caught here, not at read time where it would make the whole bag unreadable.
                raise BagError(f"{self.path}: topic {topic}: data is not a CDR {FLOAT64}")
            self._mcap.add_message(t.channel_id, log_time_ns, data, publish_time_ns,
                                   t.seq & 0xFFFFFFFF)
            t.seq += 1
            t.count += 1
            self._note_times(1, log_time_ns, log_time_ns)

    def write_float64(self, topic: str, value: float, log_time_ns: int):
        """Write one std_msgs/msg/Float64."""
        self._check_float64_topic(topic)
        self.write(topic, encode_float64(value), log_time_ns)

    def write_many_float64(self, topic: str, values, times_ns):
        """Write many Float64 messages at once (vectorised; ~1e6 messages per second or better)."""
        try:
            values = np.asarray(values, dtype=np.float64).ravel()
        except (TypeError, ValueError) as exc:
            raise BagError(f"{self.path}: topic {topic}: values: {_one_line(exc)}") from None
        times = np.asarray(times_ns).ravel()
        if values.shape != times.shape:
            raise BagError(f"{self.path}: topic {topic}: {values.size} values but {times.size} times")
        if times.size and not np.issubdtype(times.dtype, np.integer):
            raise BagError(f"{self.path}: topic {topic}: times_ns must be integers, got {times.dtype}")
        if times.size and (times.min() < 0 or times.max() >= 2**63):
            raise BagError(f"{self.path}: topic {topic}: times must be in [0, 2**63) ns")
        self._check_float64_topic(topic)
        if values.size == 0:
            return
        times = times.astype(np.uint64)
        with self._op():
            t = self._topic(topic)
            n = values.size
            if self._mcap.bulk_ok:
                block = 1 << 20  # records are built per block: 43 MB at most, whatever n is
                for s in range(0, n, block):
                    e = min(n, s + block)
                    rec = np.empty(e - s, dtype=_F64_RECORD)
                    rec["op"] = int(Opcode.MESSAGE)
                    rec["len"] = _F64_RECORD.itemsize - 9
                    rec["channel"] = t.channel_id
                    rec["seq"] = (t.seq + np.arange(s, e, dtype=np.uint64)) & 0xFFFFFFFF
                    rec["log"] = times[s:e]
                    rec["pub"] = times[s:e]
                    rec["cdr"] = struct.unpack("<I", _CDR_LE)[0]
                    rec["value"] = values[s:e]
                    self._mcap.add_records_bulk(t.channel_id, rec, times[s:e])
            else:
                for i, (v, ts_) in enumerate(zip(values.tolist(), times.tolist())):
                    self._mcap.add_message(t.channel_id, ts_, encode_float64(v), ts_,
                                           (t.seq + i) & 0xFFFFFFFF)
            t.seq += n
            t.count += n
            self._note_times(n, int(times.min()), int(times.max()))

    def flush(self):
        """Write the chunk being built (if it holds a message) to the file, without fsync.

        Afterwards a SIGKILL loses nothing written before the call.  Each call ends a chunk, so
        call it about once a second, not per message (a chunk costs ~100 bytes of index and
        compresses worse when small).  A no-op on a closed writer, and when it interrupts one of
        this writer's own writes (a signal handler): the chunk is half built then.
        """
        with self._lock:
            if self._closed or self._busy:
                return
            with self._op():
                try:
                    self._mcap.flush_chunk()
                except OSError as exc:
                    raise BagError(f"{self.path}: cannot write bag: {_one_line(exc)}") from None

    def set_custom_data(self, key: str, value: str):
        """Set ``key: value`` in metadata.yaml's ``custom_data`` (rosbag2's str -> str map).

        Written at close(); may be called any time before, including from a signal handler just
        before close().  Setting a key again replaces its value.
        """
        if not isinstance(key, str) or not key:
            raise BagError(f"{self.path}: custom_data key must be a non-empty string, got {key!r}")
        if not isinstance(value, str):
            raise BagError(f"{self.path}: custom_data[{key!r}] must be a string, got "
                           f"{type(value).__name__} (serialise it, e.g. with json.dumps)")
        with self._lock:
            if self._closed:
                raise BagError(f"{self.path}: bag writer is closed")
            self._custom[key] = value

    @property
    def custom_data(self) -> dict[str, str]:
        """A copy of the custom_data set so far."""
        with self._lock:
            return dict(self._custom)

    # -- finishing ------------------------------------------------------------------------------
    def close(self):
        """Finish the MCAP, write metadata.yaml and move the bag into place.  Idempotent."""
        with self._lock:
            if self._closed:
                return
            if self._busy:
                # Called from a signal handler in the middle of one of our writes: finishing now
                # would corrupt the chunk being built, so the write finishes the bag on its way out.
                self._close_pending = True
                return
            self._finish()

    def abort(self):
        """Drop everything: remove the partial directory; BAGDIR is left as it was."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._discard()

    # -- internals ------------------------------------------------------------------------------
    def _op(self):
        return _Operation(self)

    def _topic(self, name) -> _Topic:
        try:
            return self._topics[name]
        except KeyError:
            raise BagError(f"{self.path}: topic {name} was not added (call add_topic first)") from None

    def _check_float64_topic(self, name):
        t = self._topic(name)
        if t.msgtype != FLOAT64:
            raise BagError(f"{self.path}: topic {name} has type {t.msgtype}, not {FLOAT64}")

    def _note_times(self, n, tmin, tmax):
        self._count += n
        self._t_min = tmin if self._t_min is None else min(self._t_min, tmin)
        self._t_max = tmax if self._t_max is None else max(self._t_max, tmax)

    def _metadata(self) -> dict:
        start = self._t_min if self._t_min is not None else 0
        duration = (self._t_max - self._t_min) if self._t_min is not None else 0
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.msgtype,
                        "serialization_format": "cdr",
                        # Version 9 stores the profiles as a YAML sequence (rosbag2 rejects a
                        # string there); the MCAP channel keeps the string form.
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": "",
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self._mcap_name],
            "files": [{
                "path": self._mcap_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": self._count,
            }],
            "custom_data": dict(self._custom),
            "ros_distro": ROS_DISTRO,
        }

    def _finish(self):
        if self._closed:  # a signal handler may already have finished it
            return
        self._closed = True
        info = self._metadata()
        try:
            # rosbag2's mcap plugin embeds the same metadata; `ros2 bag reindex` reads it back.
            self._mcap.add_metadata("rosbag2", {
                "ROS_DISTRO": ROS_DISTRO,
                "serialized_metadata": yaml.safe_dump(info, sort_keys=False, default_flow_style=False),
            })
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            tmp = self._partial / "metadata.yaml.tmp"
            with open(tmp, "w", encoding="utf-8") as fh:
                yaml.safe_dump({"rosbag2_bagfile_information": info}, fh,
                               sort_keys=False, default_flow_style=False)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self._partial / "metadata.yaml")
            self._move_into_place()
        except Exception as exc:  # disk full, I/O error, ...: never leave a half bag behind
            self._discard()
            raise BagError(f"{self.path}: cannot finish bag: {_one_line(exc)}") from None

    def _move_into_place(self):
        _move_dir_into_place(self._partial, self.path, self.overwrite)

    def _discard(self):
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass
        _remove(self._partial)


class _Operation:
    """Guards one mutation of a BagWriter against other threads and against signal handlers."""

    __slots__ = ("w",)

    def __init__(self, w: BagWriter):
        self.w = w

    def __enter__(self):
        w = self.w
        w._lock.acquire()
        # _busy first, then the check: a handler's close() landing in between finishes the bag
        # and this write is refused; landing after, it is deferred to __exit__.
        w._busy = True
        if w._closed:
            w._busy = False
            w._lock.release()
            raise BagError(f"{w.path}: bag writer is closed")

    def __exit__(self, exc_type, exc, tb):
        w = self.w
        w._busy = False
        try:
            if w._close_pending:
                w._close_pending = False
                w._finish()
        finally:
            w._lock.release()
        return False


def _move_dir_into_place(src: Path, final: Path, overwrite: bool):
    """Rename the finished directory ``src`` to ``final`` (replacing a non-empty one only with
    ``overwrite``) and make the rename durable."""
    if final.exists():
        if any(final.iterdir()):
            if not overwrite:
                raise OSError(f"{final} was filled by someone else while writing")
            old = final.with_name(f"{final.name}.old-{os.getpid()}")
            os.rename(final, old)
            os.rename(src, final)
            _remove(old)
        else:
            os.rmdir(final)
            os.rename(src, final)
    else:
        os.rename(src, final)
    try:  # make the rename durable
        fd = os.open(final.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def _remove(path: Path):
    shutil.rmtree(path, ignore_errors=True)
    if path.exists() and not path.is_dir():
        path.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Series:
    """One topic: log times (int64 ns) and values (float64 for Float64, else decoded messages)."""

    t_ns: np.ndarray
    values: np.ndarray

    def __len__(self):
        return len(self.t_ns)


@dataclass
class _Bag:
    label: Path                 # what the user named, for messages
    files: list[Path]           # .mcap files
    meta: dict | None           # rosbag2_bagfile_information, if there is a metadata.yaml


def _locate(path) -> _Bag:
    p = Path(path).expanduser()
    if not p.exists():
        partial = p.with_name(p.name + ".partial")
        hint = (f" (but {partial.name} exists: the writer did not finish; piezo-recover {partial} "
                "writes a bag of its complete part)") if partial.exists() else ""
        raise BagError(f"{p}: no such bag{hint}")
    if p.is_file():
        return _Bag(p, [p], None)
    meta_path = p / "metadata.yaml"
    if not meta_path.exists():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise BagError(f"{p}: not a bag (no metadata.yaml and no .mcap file)")
        return _Bag(p, files, None)
    meta = _load_metadata(meta_path)
    files = [p / Path(x).name for x in meta["relative_file_paths"]]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise BagError(f"{meta_path}: lists missing file(s) {', '.join(missing)}")
    return _Bag(p, files, meta)


def _load_metadata(meta_path: Path) -> dict:
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        storage = info["storage_identifier"]
        info["relative_file_paths"] = list(info["relative_file_paths"])
        info["topics_with_message_count"] = list(info["topics_with_message_count"])
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta_path}: cannot read: {_one_line(exc)}") from None
    except yaml.YAMLError as exc:
        raise BagError(f"{meta_path}: not valid YAML: {_one_line(exc)}") from None
    except (KeyError, TypeError) as exc:
        raise BagError(f"{meta_path}: not rosbag2 metadata (bad or missing {_one_line(exc)})") from None
    if storage != "mcap":
        raise BagError(f"{meta_path}: storage {storage!r} is not supported (only mcap)")
    if info.get("compression_mode") not in (None, "", "none", "NONE"):
        raise BagError(f"{meta_path}: file-compressed bags ({info.get('compression_format')}) "
                       "are not supported")
    return info


class _Mcap:
    """An open, footer-checked MCAP file and its summary."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.f = open(path, "rb")
        except OSError as exc:
            raise BagError(f"{path}: cannot open: {_one_line(exc)}") from None
        try:
            size = os.fstat(self.f.fileno()).st_size
            head = self.f.read(8)
            if head != _MAGIC:
                raise BagError(f"{path}: not an MCAP file (bad magic)")
            footer_op = b""
            if size >= 2 * len(_MAGIC) + _FOOTER_LEN:
                self.f.seek(size - len(_MAGIC) - _FOOTER_LEN)
                tail = self.f.read(_FOOTER_LEN + len(_MAGIC))
                footer_op, end_magic = tail[:1], tail[-len(_MAGIC):]
            if footer_op != bytes([Opcode.FOOTER]) or end_magic != _MAGIC:
                # A writer that died (or a copy cut short) leaves no footer; refuse rather than
                # silently return the part that happens to be readable, and say where it ends.
                raise BagError(self._damaged("no footer at end of file"))
            self.f.seek(0)  # SeekingReader starts by reading the magic at the current position
            self.reader = SeekingReader(self.f, validate_crcs=True)
            self.summary = self.reader.get_summary()
        except BagError:
            self.f.close()
            raise
        except Exception as exc:  # mcap raises McapError, struct.error, ValueError, ... on garbage
            msg = self._damaged(_one_line(exc))
            self.f.close()
            raise BagError(msg) from None
        if self.summary is not None:
            self.channels = dict(self.summary.channels)
            self.schemas = dict(self.summary.schemas)
        else:
            self.channels, self.schemas = self._scan_channels()

    def _damaged(self, what: str) -> str:
        """The one-line error for a damaged file: ``what`` failed, where the data section is first
        damaged (found by scanning it) and what piezo-recover would keep."""
        where = _locate_damage(self.path)
        return f"{self.path}: truncated or corrupt MCAP ({what}{'; ' + where if where else ''})"

    def _scan_channels(self):
        # No summary section: channels only appear in the data section.
        channels, schemas = {}, {}
        try:
            for schema, channel, _ in self.reader.iter_messages():
                channels.setdefault(channel.id, channel)
                if schema is not None:
                    schemas.setdefault(schema.id, schema)
        except Exception as exc:
            raise BagError(self._damaged(_one_line(exc))) from None
        return channels, schemas

    def topic_types(self) -> dict[str, str]:
        out = {}
        for ch in self.channels.values():
            schema = self.schemas.get(ch.schema_id)
            out[ch.topic] = schema.name if schema is not None else ""
        return out

    def close(self):
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- fast Float64 path ------------------------------------------------------------------------
    def read_float64(self, topics: set[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """(t_ns, values) of the given Float64 topics, from chunks and message indexes directly."""
        cids = {cid: ch.topic for cid, ch in self.channels.items() if ch.topic in topics}
        parts: dict[int, list] = {cid: [] for cid in cids}
        s = self.summary
        try:
            if s is None or not s.chunk_indexes:
                return self._read_float64_slow(cids)
            chunks = sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset)
            for k, ci in enumerate(chunks):
                if ci.message_index_offsets:
                    wanted = [c for c in cids if c in ci.message_index_offsets]
                else:
                    wanted = list(cids)
                if not wanted:
                    continue
                buf = self._chunk_records(ci, k, len(chunks))
                offsets = self._offsets(ci, wanted, buf)
                for cid in wanted:
                    if len(offsets.get(cid, ())):
                        parts[cid].append(_float64_at(buf, offsets[cid], cid))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(self._damaged(_one_line(exc))) from None
        out = {}
        for cid, topic in cids.items():
            t = np.concatenate([p[0] for p in parts[cid]]) if parts[cid] else np.empty(0, np.int64)
            v = np.concatenate([p[1] for p in parts[cid]]) if parts[cid] else np.empty(0, np.float64)
            expected = s.statistics.channel_message_counts.get(cid) if s.statistics else None
            if expected is not None and expected != len(t):
                raise BagError(self._damaged(f"{topic}: {len(t)} messages found, statistics say "
                                             f"{expected}"))
            out.setdefault(topic, []).append((t, v))
        return {k: _merge(v) for k, v in out.items()}

    def _read_float64_slow(self, cids):
        acc = {cid: ([], []) for cid in cids}
        for _, channel, msg in self.reader.iter_messages(topics=list(set(cids.values()))):
            if channel.id in acc:
                acc[channel.id][0].append(msg.log_time)
                try:
                    acc[channel.id][1].append(decode_float64(msg.data))
                except BagError as exc:
                    raise BagError(f"{self.path}: {channel.topic}: {exc}") from None
        out = {}
        for cid, (t, v) in acc.items():
            out.setdefault(cids[cid], []).append((np.array(t, np.int64), np.array(v, np.float64)))
        return {k: _merge(v) for k, v in out.items()}

    def _chunk_records(self, ci, k: int = 0, n: int = 0) -> np.ndarray:
        where = f"chunk {k} of {n} at byte {ci.chunk_start_offset}"
        self.f.seek(ci.chunk_start_offset)
        raw = self.f.read(ci.chunk_length)
        if len(raw) != ci.chunk_length or raw[0] != Opcode.CHUNK:
            raise BagError(self._damaged(f"{where} is not a chunk record"))
        pos = 9 + 8 + 8  # opcode, length, message start/end time
        usize, crc = struct.unpack_from("<QI", raw, pos)
        pos += 12
        (clen,) = struct.unpack_from("<I", raw, pos)
        compression = raw[pos + 4:pos + 4 + clen].decode()
        pos += 4 + clen
        (rlen,) = struct.unpack_from("<Q", raw, pos)
        data = memoryview(raw)[pos + 8:pos + 8 + rlen]
        if compression == "zstd":
            import zstandard
            plain = zstandard.decompress(data, max_output_size=usize)
        elif compression == "lz4":
            import lz4.frame
            plain = lz4.frame.decompress(data)
        elif compression == "":
            plain = bytes(data)
        else:
            raise BagError(f"{self.path}: unsupported chunk compression {compression!r}")
        if len(plain) != usize or (crc and zlib.crc32(plain) != crc):
            raise BagError(self._damaged(f"{where} fails its size/CRC check"))
        return np.frombuffer(plain, dtype=np.uint8)

    def _offsets(self, ci, cids, buf) -> dict[int, np.ndarray]:
        out = {}
        if ci.message_index_offsets:
            for cid in cids:
                self.f.seek(ci.message_index_offsets[cid])
                head = self.f.read(15)
                op, _, ch, rlen = struct.unpack("<BQHI", head)
                if op != Opcode.MESSAGE_INDEX or ch != cid:
                    raise BagError(f"{self.path}: truncated or corrupt MCAP (bad message index)")
                pairs = np.frombuffer(self.f.read(rlen), dtype="<u8")
                out[cid] = pairs[1::2].astype(np.int64)
            return out
        # No message indexes: walk the chunk's records.
        raw = buf.tobytes()
        found: dict[int, list] = {cid: [] for cid in cids}
        pos, end = 0, len(raw)
        unpack = struct.unpack_from
        while pos < end:
            op, length = unpack("<BQ", raw, pos)
            if op == Opcode.MESSAGE:
                (ch,) = unpack("<H", raw, pos + 9)
                if ch in found:
                    found[ch].append(pos)
            pos += 9 + length
        return {cid: np.array(v, dtype=np.int64) for cid, v in found.items()}


def _gather(buf: np.ndarray, offsets: np.ndarray, width: int) -> np.ndarray:
    return buf[offsets[:, None] + np.arange(width)]


def _float64_at(buf: np.ndarray, offs: np.ndarray, cid: int):
    """Vectorised decode of the Float64 message records starting at ``offs`` in chunk ``buf``."""
    # ValueError, not BagError: the caller wraps it with the file name.
    if offs.min() < 0 or offs.max() + 43 > len(buf):
        raise ValueError("message offset outside its chunk")
    if np.any(buf[offs] != Opcode.MESSAGE):
        raise ValueError("message index points at a non-message record")
    rec_len = _gather(buf, offs + 1, 8).view("<u8").ravel()
    channel = _gather(buf, offs + 9, 2).view("<u2").ravel()
    if np.any(channel != cid) or np.any(rec_len < 22 + 12) or np.any(offs + 9 + rec_len > len(buf)):
        raise ValueError("malformed Float64 message record")
    log = _gather(buf, offs + 15, 8).view("<u8").ravel().astype(np.int64)
    enc = buf[offs + 32]  # second CDR header byte: 1 little endian, 0 big endian
    if np.any(buf[offs + 31] != 0) or np.any(enc > 1):
        raise ValueError("Float64 message is not plain CDR")
    raw = _gather(buf, offs + 35, 8)
    big = enc == 0
    if big.any():
        raw[big] = raw[big, ::-1]
    return log, raw.view("<f8").ravel()


def _merge(parts):
    t = np.concatenate([p[0] for p in parts])
    v = np.concatenate([p[1] for p in parts])
    if len(t) > 1 and np.any(t[1:] < t[:-1]):
        order = np.argsort(t, kind="stable")  # stable: equal stamps keep their write order
        t, v = t[order], v[order]
    return t, v


def _as_topic_list(topics) -> list[str] | None:
    if topics is None:
        return None
    if isinstance(topics, str):
        return [topics]
    return list(topics)


def _topic_types(bag: _Bag, mcaps: list[_Mcap]) -> dict[str, str]:
    if bag.meta is not None:
        return {t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
                for t in bag.meta["topics_with_message_count"]}
    out = {}
    for m in mcaps:
        out.update(m.topic_types())
    return out


def _check_topics(label, wanted, available):
    missing = [t for t in wanted if t not in available]
    if missing:
        raise BagError(f"{label}: topic{'s' if len(missing) > 1 else ''} not in bag: "
                       f"{', '.join(missing)} (bag has: {', '.join(sorted(available)) or 'none'})")


def read_bag(bagdir_or_mcap, topics: Iterable[str] | str | None = None) -> dict[str, Series]:
    """Read a bag (directory or .mcap) into {topic: Series}.

    Without ``topics``: every Float64 topic.  Named topics of other types come back with
    ``values`` an object array of decoded messages (mcap_ros2).
    """
    bag = _locate(bagdir_or_mcap)
    wanted = _as_topic_list(topics)
    mcaps = []
    try:
        for f in bag.files:
            mcaps.append(_Mcap(f))
        types = _topic_types(bag, mcaps)
        if wanted is None:
            wanted = [t for t, ty in types.items() if ty == FLOAT64]
        _check_topics(bag.label, wanted, types)
        f64 = {t for t in wanted if types[t] == FLOAT64}
        other = [t for t in wanted if t not in f64]
        parts: dict[str, list] = {t: [] for t in wanted}
        for m in mcaps:
            if f64:
                for topic, tv in m.read_float64(f64).items():
                    parts[topic].append(tv)
            if other:
                for topic, tv in _read_decoded(m, other).items():
                    parts[topic].append(tv)
    finally:
        for m in mcaps:
            m.close()
    out = {}
    for topic in wanted:
        if parts[topic]:
            t, v = _merge(parts[topic])
        else:
            t = np.empty(0, np.int64)
            v = np.empty(0, np.float64 if topic in f64 else object)
        out[topic] = Series(t, v)
    return out


def _read_decoded(m: _Mcap, topics) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from mcap_ros2.decoder import DecoderFactory
    acc: dict[str, tuple[list, list]] = {}
    try:
        m.f.seek(0)
        reader = SeekingReader(m.f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, channel, msg, decoded in reader.iter_decoded_messages(topics=list(topics)):
            t, v = acc.setdefault(channel.topic, ([], []))
            t.append(msg.log_time)
            v.append(decoded)
    except Exception as exc:
        raise BagError(f"{m.path}: cannot decode messages ({_one_line(exc)})") from None
    out = {}
    for topic, (t, v) in acc.items():
        arr = np.empty(len(v), dtype=object)
        arr[:] = v
        out[topic] = (np.array(t, dtype=np.int64), arr)
    return out


def read_bag_rosbags(bagdir, topics: Iterable[str] | str | None = None) -> dict[str, Series]:
    """read_bag through the rosbags library (its rosbag2 Reader and Jazzy typestore)."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    p = Path(bagdir).expanduser()
    if not p.is_dir():
        raise BagError(f"{p}: no such bag directory")
    wanted = _as_topic_list(topics)
    ts = _typestore()
    acc: dict[str, tuple[list, list]] = {}
    try:
        with Reader(p) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
            if wanted is None:
                wanted = [t for t, ty in types.items() if ty == FLOAT64]
            _check_topics(p, wanted, types)
            conns = [c for c in reader.connections if c.topic in wanted]
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg = ts.deserialize_cdr(raw, conn.msgtype)
                t, v = acc.setdefault(conn.topic, ([], []))
                t.append(t_ns)
                v.append(msg.data if conn.msgtype == FLOAT64 else msg)
    except BagError:
        raise
    except (ReaderError, FileNotFoundError, OSError, KeyError, ValueError) as exc:
        raise BagError(f"{p}: rosbags cannot read the bag ({_one_line(exc)})") from None
    out = {}
    for topic in wanted:
        t, v = acc.get(topic, ([], []))
        if types[topic] == FLOAT64:
            values = np.array(v, dtype=np.float64)
        else:
            values = np.empty(len(v), dtype=object)
            values[:] = v
        out[topic] = Series(np.array(t, dtype=np.int64), values)
    return out


def read_parameter_events(bagdir) -> list[tuple[int, str, dict]]:
    """All rcl_interfaces/msg/ParameterEvent messages as (t_ns, node, {name: value}), by time.

    The dict holds new and changed parameters; deleted ones are not reported.
    """
    bag = _locate(bagdir)
    events = []
    mcaps = []
    try:
        for f in bag.files:
            mcaps.append(_Mcap(f))
        for m in mcaps:
            topics = [t for t, ty in m.topic_types().items() if ty == PARAMETER_EVENT]
            if not topics:
                continue
            for t, msgs in _read_decoded(m, topics).values():
                for t_ns, msg in zip(t.tolist(), msgs):
                    params = {p.name: _parameter_value_py(p.value)
                              for p in list(msg.new_parameters) + list(msg.changed_parameters)}
                    events.append((t_ns, msg.node, params))
    finally:
        for m in mcaps:
            m.close()
    events.sort(key=lambda e: e[0])
    return events


def bag_info(bagdir) -> dict:
    """Summary of a bag: path, files, message_count, start/end/duration (ns), topics, custom_data
    (metadata.yaml's, {} without one)."""
    bag = _locate(bagdir)
    mcaps = []
    try:
        for f in bag.files:
            mcaps.append(_Mcap(f))  # checks each file is complete, not just the YAML
        if bag.meta is not None:
            m = bag.meta
            count = int(m["message_count"])
            start = int(m["starting_time"]["nanoseconds_since_epoch"])
            duration = int(m["duration"]["nanoseconds"])
            topics = {
                t["topic_metadata"]["name"]: {
                    "type": t["topic_metadata"]["type"],
                    "count": int(t["message_count"]),
                    "qos": _qos_list(t["topic_metadata"].get("offered_qos_profiles")),
                }
                for t in m["topics_with_message_count"]
            }
        else:
            count, start, end, topics = 0, None, None, {}
            for mc in mcaps:
                st = mc.summary.statistics if mc.summary is not None else None
                if st is None:
                    raise BagError(f"{mc.path}: MCAP has no statistics; cannot summarise")
                for cid, ch in mc.channels.items():
                    schema = mc.schemas.get(ch.schema_id)
                    entry = topics.setdefault(ch.topic, {
                        "type": schema.name if schema else "", "count": 0,
                        "qos": _qos_list(ch.metadata.get("offered_qos_profiles", ""))})
                    entry["count"] += st.channel_message_counts.get(cid, 0)
                if st.message_count:
                    count += st.message_count
                    start = st.message_start_time if start is None else min(start, st.message_start_time)
                    end = st.message_end_time if end is None else max(end, st.message_end_time)
            duration = (end - start) if start is not None else 0
            start = start or 0
    finally:
        for mc in mcaps:
            mc.close()
    return {
        "path": str(bag.label),
        "files": [str(f) for f in bag.files],
        "storage": "mcap",
        "message_count": count,
        "start_ns": start if count else None,
        "end_ns": start + duration if count else None,
        "duration_ns": duration if count else 0,
        "topics": topics,
        "custom_data": dict((bag.meta or {}).get("custom_data") or {}),
    }


def _qos_list(qos, loader=yaml.SafeLoader) -> list:
    """QoS profiles as a list, whether stored as a sequence (v9) or a YAML string (v4-v8, MCAP)."""
    if isinstance(qos, list):
        return qos
    try:
        q = yaml.load(qos, Loader=loader) if isinstance(qos, str) and qos else []
    except yaml.YAMLError:
        return []
    return q if isinstance(q, list) else []


# ---------------------------------------------------------------------------------------------
# Recovery: the complete part of an MCAP file whose writer died
# ---------------------------------------------------------------------------------------------
#
# A killed BagWriter leaves BAGDIR.partial/BAGDIR_0.mcap: magic, header, then chunks (each with
# the schema and channel records registered since the previous chunk in front of its messages)
# and their message index records, ending wherever the process stopped -- no data end record,
# summary or footer, perhaps a cut record, perhaps zero bytes or garbage after it.  The scan
# below walks the records from the start by their opcode/length framing, checks every chunk
# (length inside the file, decompresses to its stated size, CRC) and every record inside it,
# and stops at the first record that fails.  recover_bag() copies the good chunks byte for byte
# into a new file, with fresh message indexes, summary and footer, and rebuilds metadata.yaml.

_OP_NAMES = {int(op): op.name.lower().replace("_", " ") for op in Opcode}
_MAX_CHUNK_BYTES = 1 << 32  # a chunk header claiming more than 4 GiB uncompressed is garbage
_RECOVERY_KEY = "piezo.recovery"
# libyaml when present: the pure-Python emitter costs ~10 ms per metadata.yaml
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _dump_yaml(data, stream=None):
    return yaml.dump(data, stream, Dumper=_YAML_DUMPER, sort_keys=False, default_flow_style=False,
                     allow_unicode=True)


class _Damage(Exception):
    """A record fails its checks; the message says how."""


@dataclass
class _ScannedChunk:
    offset: int             # of the chunk record in the source file
    length: int             # the whole record: opcode, length and body
    start_time: int
    end_time: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    index: dict             # channel id -> (n, 2) uint64 array of (log time, offset in the chunk)


@dataclass
class _Scan:
    path: Path
    size: int
    profile: str = ""
    library: str = ""
    schemas: dict = field(default_factory=dict)   # id -> mcap.records.Schema
    channels: dict = field(default_factory=dict)  # id -> mcap.records.Channel
    chunks: int = 0
    counts: dict = field(default_factory=dict)    # channel id -> messages in the good chunks
    t_min: int | None = None
    t_max: int | None = None
    metadata: list = field(default_factory=list)  # mcap.records.Metadata in the data section
    attachments: int = 0    # attachment records seen (not carried over)
    good_end: int = 8       # every byte before this offset is sound
    complete: bool = False  # the data section ends with its data end record
    damage: dict | None = None  # {"offset", "chunk", "record", "reason"}

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _get_str(buf, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Damage("a string field runs past its record")
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    if pos + n > end:
        raise _Damage("a string field runs past its record")
    try:
        return bytes(buf[pos:pos + n]).decode(), pos + n
    except UnicodeDecodeError:
        raise _Damage("a string field is not UTF-8") from None


def _get_map(buf, pos: int, end: int) -> tuple[dict, int]:
    if pos + 4 > end:
        raise _Damage("a map field runs past its record")
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Damage("a map field runs past its record")
    out = {}
    while pos < stop:
        k, pos = _get_str(buf, pos, stop)
        v, pos = _get_str(buf, pos, stop)
        out[k] = v
    return out, pos


def _parse_schema(buf, pos: int, end: int):
    from mcap.records import Schema
    if pos + 2 > end:
        raise _Damage("schema record too short")
    (sid,) = struct.unpack_from("<H", buf, pos)
    name, p = _get_str(buf, pos + 2, end)
    encoding, p = _get_str(buf, p, end)
    if p + 4 > end:
        raise _Damage("schema record too short")
    (n,) = struct.unpack_from("<I", buf, p)
    if p + 4 + n > end:
        raise _Damage("schema data runs past its record")
    if sid == 0:
        raise _Damage("schema with the reserved id 0")
    return Schema(id=sid, name=name, encoding=encoding, data=bytes(buf[p + 4:p + 4 + n]))


def _parse_channel(buf, pos: int, end: int):
    from mcap.records import Channel
    if pos + 4 > end:
        raise _Damage("channel record too short")
    cid, sid = struct.unpack_from("<HH", buf, pos)
    topic, p = _get_str(buf, pos + 4, end)
    encoding, p = _get_str(buf, p, end)
    meta, p = _get_map(buf, p, end)
    return Channel(id=cid, topic=topic, message_encoding=encoding, metadata=meta, schema_id=sid)


def _register(scan: _Scan, rec, kind: str):
    if kind == "channel" and rec.schema_id and rec.schema_id not in scan.schemas:
        raise _Damage(f"channel {rec.id} ({rec.topic}) refers to unknown schema {rec.schema_id}")
    table = scan.schemas if kind == "schema" else scan.channels
    old = table.get(rec.id)
    if old is None:
        table[rec.id] = rec
    elif old != rec:
        raise _Damage(f"{kind} {rec.id} is defined twice, differently")


def _decompress(compression: str, data, usize: int) -> bytes:
    try:
        if compression == "zstd":
            import zstandard
            return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        if compression == "lz4":
            import lz4.frame
            return lz4.frame.decompress(data)
        if compression == "":
            return bytes(data)
    except Exception as exc:  # zstd/lz4 raise their own error types on garbage
        raise _Damage(f"its {compression} data does not decompress ({_one_line(exc)})") from None
    raise _Damage(f"unsupported chunk compression {compression!r}")


def _index_chunk(scan: _Scan, plain: bytes) -> dict:
    """Check every record inside a chunk; (log time, offset) pairs of its messages by channel."""
    lists: dict[int, list] = {}
    arrays: dict[int, np.ndarray] = {}
    n = len(plain)
    pos = 0
    unpack = struct.unpack_from
    rec_size = _F64_RECORD.itemsize
    while pos < n:
        if pos + 9 > n:
            raise _Damage(f"a record inside it is cut short at chunk byte {pos}")
        op, ln = unpack("<BQ", plain, pos)
        end = pos + 9 + ln
        if end > n:
            raise _Damage(f"a record inside it runs past the chunk's end (chunk byte {pos})")
        if op == Opcode.MESSAGE:
            if ln == rec_size - 9 and (n - pos) % rec_size == 0 and not lists and not arrays:
                # The bulk writer's layout: only fixed-size Float64 message records from here on.
                recs = np.frombuffer(plain, dtype=_F64_RECORD, offset=pos)
                if np.all(recs["op"] == Opcode.MESSAGE) and np.all(recs["len"] == ln):
                    channel = recs["channel"]
                    offsets = pos + np.arange(len(recs), dtype=np.uint64) * np.uint64(rec_size)
                    ids, first = np.unique(channel, return_index=True)
                    for cid in ids[np.argsort(first)].tolist():
                        if cid not in scan.channels:
                            raise _Damage(f"a message inside it is on unknown channel {cid}")
                        sel = channel == cid
                        pairs = np.empty((int(sel.sum()), 2), dtype="<u8")
                        pairs[:, 0] = recs["log"][sel]
                        pairs[:, 1] = offsets[sel]
                        arrays[cid] = pairs
                    break
            if ln < 22:
                raise _Damage(f"a message record inside it is too short ({ln} bytes)")
            (cid,) = unpack("<H", plain, pos + 9)
            if cid not in scan.channels:
                raise _Damage(f"a message inside it is on unknown channel {cid}")
            (log,) = unpack("<Q", plain, pos + 15)
            lists.setdefault(cid, []).append((log, pos))
        elif op == Opcode.SCHEMA:
            _register(scan, _parse_schema(plain, pos + 9, end), "schema")
        elif op == Opcode.CHANNEL:
            _register(scan, _parse_channel(plain, pos + 9, end), "channel")
        else:
            raise _Damage(f"it holds a {_OP_NAMES.get(op, f'opcode {op:#04x}')} record")
        pos = end
    for cid, pairs in lists.items():
        arrays[cid] = np.array(pairs, dtype="<u8").reshape(-1, 2)
    return arrays


def _scan_chunk(scan: _Scan, body, offset: int) -> _ScannedChunk:
    end = len(body)
    if end < 8 + 8 + 8 + 4 + 4 + 8:
        raise _Damage("the chunk record is too short")
    t0, t1, usize, crc = struct.unpack_from("<QQQI", body, 0)
    compression, pos = _get_str(body, 28, end)
    if pos + 8 > end:
        raise _Damage("the chunk record is too short")
    (clen,) = struct.unpack_from("<Q", body, pos)
    pos += 8
    if pos + clen != end:
        # Strict: MCAP v0 chunks have no fields after the data; a mismatch means garbage.
        raise _Damage("its compressed data runs past the record" if pos + clen > end else
                      f"its fields leave {end - pos - clen} bytes of the record unused")
    if usize == 0:
        raise _Damage("it is empty (writers never write an empty chunk: zeroed bytes?)")
    if usize > _MAX_CHUNK_BYTES:
        raise _Damage(f"its header claims {usize} bytes uncompressed")
    plain = _decompress(compression, memoryview(body)[pos:pos + clen], usize)
    if len(plain) != usize:
        raise _Damage(f"it decompresses to {len(plain)} bytes, its header says {usize}")
    if crc and zlib.crc32(plain) != crc:
        raise _Damage("its data fails the CRC check")
    index = _index_chunk(scan, plain)
    return _ScannedChunk(offset, 9 + end, t0, t1, compression, clen, usize, index)


def _scan_mcap(f, path: Path, sink=None) -> _Scan:
    """Walk the MCAP file open as ``f`` (binary, seekable) from the start to its first damage.

    ``sink`` (a _RecoveredMcap or None) receives the header, the schema/channel records outside
    chunks and every good chunk, in file order, as they are found.
    """
    size = os.fstat(f.fileno()).st_size
    scan = _Scan(Path(path), size)
    f.seek(0)
    if f.read(len(_MAGIC)) != _MAGIC:
        raise BagError(f"{path}: not an MCAP file (bad magic)")
    pos = len(_MAGIC)

    def damaged(record, reason):
        scan.damage = {"offset": pos, "chunk": scan.chunks, "record": record, "reason": reason}

    while True:
        if pos >= size:
            damaged(None, "the file ends there, without the data end record, summary and footer "
                          "a finished file has (the writer did not finish)")
            break
        f.seek(pos)
        head = f.read(9)
        if len(head) < 9:
            damaged(None, f"a record header is cut short ({len(head)} of its 9 bytes)")
            break
        op, ln = struct.unpack("<BQ", head)
        name = _OP_NAMES.get(op)
        if name is None:
            tail = head + f.read(4096 - 9)
            what = "zero bytes" if not tail.strip(b"\0") else "bytes that are not a record"
            damaged(None, f"{what} (opcode {op:#04x}) where a record should start")
            break
        end = pos + 9 + ln
        if end > size:
            damaged(name, f"the {name} record is cut short (it claims {ln} bytes, "
                          f"{size - pos - 9} are left in the file)")
            break
        try:
            if pos == len(_MAGIC) and op != Opcode.HEADER:
                raise _Damage("the file does not start with a header record")
            if op == Opcode.MESSAGE_INDEX:  # rebuilt by the recovery: only its framing matters
                if ln < 6 or (ln - 6) % 16:
                    raise _Damage(f"a message index record of {ln} bytes")
            elif op in (Opcode.ATTACHMENT, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
                        Opcode.STATISTICS, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET):
                # not carried over (the summary is rebuilt; our writer makes no attachments)
                scan.attachments += op == Opcode.ATTACHMENT
            else:
                body = f.read(ln)
                if len(body) != ln:
                    raise _Damage("it could not be read in full")
                if op == Opcode.HEADER:
                    if pos != len(_MAGIC):
                        raise _Damage("a second header record")
                    scan.profile, p = _get_str(body, 0, ln)
                    scan.library, _ = _get_str(body, p, ln)
                    if sink is not None:
                        sink.start(scan.profile, scan.library)
                elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
                    parse = _parse_schema if op == Opcode.SCHEMA else _parse_channel
                    _register(scan, parse(body, 0, ln), name)
                    if sink is not None:
                        sink.write_raw(head, body)
                elif op == Opcode.CHUNK:
                    ch = _scan_chunk(scan, body, pos)
                    for cid, pairs in ch.index.items():
                        scan.counts[cid] = scan.counts.get(cid, 0) + len(pairs)
                        lo, hi = int(pairs[:, 0].min()), int(pairs[:, 0].max())
                        scan.t_min = lo if scan.t_min is None else min(scan.t_min, lo)
                        scan.t_max = hi if scan.t_max is None else max(scan.t_max, hi)
                    if sink is not None:
                        sink.add_chunk(head, body, ch)
                    scan.chunks += 1
                elif op == Opcode.METADATA:
                    from mcap.records import Metadata
                    mname, p = _get_str(body, 0, ln)
                    mdata, _ = _get_map(body, p, ln)
                    scan.metadata.append(Metadata(name=mname, metadata=mdata))
                elif op == Opcode.MESSAGE:
                    raise _Damage("a message outside any chunk (unchunked MCAP files are not "
                                  "supported)")
                elif op == Opcode.DATA_END:
                    scan.complete = True
                    scan.good_end = end
                    break
                elif op == Opcode.FOOTER:
                    raise _Damage("a footer before the data end record")
        except _Damage as exc:
            damaged(name, f"the {name} record is damaged: {exc}")
            break
        pos = end
        scan.good_end = end
    return scan


def describe_damage(damage: dict | None, file_size: int) -> str:
    """One line on where a file's data section is first damaged (``damage`` as recover_bag
    reports it), e.g. "damage begins at byte 123 of 456, in chunk 7 (chunks 0-6 are complete):
    the chunk record is cut short (...)"."""
    if damage is None:
        return "no damage: the data section is complete"
    k = damage["chunk"]
    done = f"chunks 0-{k - 1} are complete" if k > 1 else ("chunk 0 is complete" if k == 1 else
                                                          "no chunk is complete")
    if damage["record"] == "chunk":
        where = f"in chunk {k}"
    elif k:
        where = f"after chunk {k - 1}"
    else:
        where = "before the first chunk"
    return (f"damage begins at byte {damage['offset']} of {file_size}, {where} ({done}): "
            f"{damage['reason']}")


def _damage_phrase(scan: _Scan) -> str:
    return describe_damage(scan.damage, scan.size)


def _recover_hint(path: Path) -> str:
    parent = path.parent
    target = parent if parent.name.endswith(".partial") or (parent / "metadata.yaml").exists() else path
    return f"piezo-recover {target} writes a bag of the complete part"


def _locate_damage(path: Path) -> str | None:
    """One phrase on where MCAP ``path`` is damaged and what piezo-recover would keep, or None."""
    try:
        with open(path, "rb") as f:
            scan = _scan_mcap(f, path)
    except (BagError, OSError, ValueError):
        return None
    if scan.damage is None:
        return (f"the summary or footer is damaged, the data section is intact ({scan.chunks} "
                f"chunks, {scan.messages} messages); {_recover_hint(path)}")
    return f"{_damage_phrase(scan)}, {scan.messages} messages; {_recover_hint(path)}"


class _RecoveredMcap:
    """Writes the recovered MCAP: the source's good records verbatim, then a fresh summary."""

    def __init__(self, f):
        self.f = f
        self.b = RecordBuilder()
        self.chunk_indexes = []
        self.metadata_indexes = []
        self.started = False

    def _emit(self):
        self.f.write(self.b.end())

    def start(self, profile: str, library: str):
        from mcap.records import Header
        self.f.write(_MAGIC)
        lib = f"{library} (recovered by piezo_control.tools.bag; {LIBRARY_IDENTIFIER})" if library else \
            f"piezo_control.tools.bag recover; {LIBRARY_IDENTIFIER}"
        Header(profile=profile, library=lib).write(self.b)
        self._emit()
        self.started = True

    def write_raw(self, head: bytes, body: bytes):
        self.f.write(head)
        self.f.write(body)

    def add_chunk(self, head: bytes, body: bytes, ch: _ScannedChunk):
        from mcap.records import ChunkIndex
        start = self.f.tell()
        self.f.write(head)
        self.f.write(body)
        index_start = start + ch.length
        offsets = {}
        for cid, pairs in ch.index.items():
            offsets[cid] = index_start + self.b.count
            _ArrayMessageIndex(cid, pairs).write(self.b)
        index_length = self.b.count
        self._emit()
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=ch.start_time, message_end_time=ch.end_time,
            chunk_start_offset=start, chunk_length=ch.length, message_index_offsets=offsets,
            message_index_length=index_length, compression=ch.compression,
            compressed_size=ch.compressed_size, uncompressed_size=ch.uncompressed_size))

    def add_metadata(self, name: str, data: dict):
        from mcap.records import Metadata, MetadataIndex
        offset = self.f.tell()
        Metadata(name=name, metadata=data).write(self.b)
        self.metadata_indexes.append(MetadataIndex(offset=offset, length=self.b.count, name=name))
        self._emit()

    def finish(self, scan: _Scan):
        """Data end, summary (schemas, channels, statistics, chunk and metadata indexes, offsets)
        and footer, laid out as mcap's Writer.finish lays them out."""
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
        DataEnd(data_section_crc=0).write(self.b)
        self._emit()
        summary_start = self.f.tell()
        sb = RecordBuilder()
        offsets = []

        def group(opcode, records):
            g0 = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + g0,
                                         group_length=sb.count - g0))

        n = scan.messages
        stats = Statistics(
            message_count=n, schema_count=len(scan.schemas), channel_count=len(scan.channels),
            attachment_count=0, metadata_count=len(self.metadata_indexes),
            chunk_count=len(self.chunk_indexes),
            message_start_time=scan.t_min if n else 0, message_end_time=scan.t_max if n else 0,
            channel_message_counts={cid: c for cid, c in scan.counts.items() if c})
        group(Opcode.SCHEMA, scan.schemas.values())
        group(Opcode.CHANNEL, scan.channels.values())
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, self.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, self.metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                     summary_offset_start), crc)
        self.f.write(summary)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(self.b)
        self._emit()
        self.f.write(_MAGIC)


def _recovery_source(path: Path) -> tuple[Path, Path | None]:
    """(the MCAP file to recover, the bag directory it is in or None)."""
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_dir():
        meta = path / "metadata.yaml"
        files = sorted(path.glob("*.mcap"))
        if meta.exists() and not files:
            raise BagError(f"{path}: has a metadata.yaml but no .mcap file")
        if not files:
            raise BagError(f"{path}: not a bag (no .mcap file in it)")
        if len(files) > 1:
            raise BagError(f"{path}: holds {len(files)} .mcap files; name the one to recover")
        return files[0], path
    parent = path.parent
    is_bag = parent.name.endswith(".partial") or (parent / "metadata.yaml").exists()
    return path, (parent if is_bag else None)


def default_recovery_dir(partial_dir_or_mcap) -> Path:
    """Where piezo-recover writes by default: ``X.partial`` -> ``X``, any other bag directory or
    file ``Y`` -> ``Y.recovered`` (a .mcap file's suffix dropped)."""
    src = Path(partial_dir_or_mcap).expanduser().absolute()
    _, bagdir = _recovery_source(src)
    base = bagdir if bagdir is not None else src.with_suffix("")
    if base.name.endswith(".partial") and len(base.name) > len(".partial"):
        return base.with_name(base.name[:-len(".partial")])
    return base.with_name(base.name + ".recovered")


def recover_bag(partial_dir_or_mcap, out_bagdir, *, overwrite: bool = False) -> dict:
    """Write a complete bag at ``out_bagdir`` from what a dead writer left behind.

    ``partial_dir_or_mcap`` is a ``BAGDIR.partial`` directory (or any bag directory holding one
    .mcap file) or an .mcap file.  Every chunk up to the first damaged record is kept, byte for
    byte, if it is complete and valid (inside the file, decompresses to its size, CRC, sound
    records); metadata.yaml is rebuilt from the channels (topic, type from the schema name, QoS
    from the channel metadata), with custom_data from the source's embedded rosbag2 metadata if
    it has one, plus ``piezo.recovery`` (this report as JSON).  The bag appears complete or not
    at all; the source is left alone.  An existing non-empty ``out_bagdir`` is refused unless
    ``overwrite``.

    Returns {"source", "output", "file_size", "recovered_bytes", "chunks", "messages",
    "start_ns", "end_ns", "complete", "damage": None or {"offset", "chunk", "record", "reason"},
    "topics": {topic: {"type", "count"}}}.  Raises BagError (one line) on bad input, when
    nothing is recoverable, or if the bag cannot be written.
    """
    import json

    src_path = Path(partial_dir_or_mcap).expanduser().absolute()
    src, src_dir = _recovery_source(src_path)
    out = Path(out_bagdir).expanduser().absolute()
    if not out.name:
        raise BagError(f"{out_bagdir}: not a usable bag directory name")
    if out.exists() and not out.is_dir():
        raise BagError(f"{out}: exists and is not a directory")
    for inside in (src, src_dir):
        if inside is not None and (inside == out or out in inside.parents):
            raise BagError(f"{out}: is the input itself; name another output directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise BagError(f"{out}: directory exists and is not empty (pass --overwrite to replace it)")
    tmp = out.with_name(f"{out.name}.recovering-{os.getpid()}")
    mcap_name = f"{out.name}_0.mcap"
    try:
        with open(src, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < len(_MAGIC) or f.read(len(_MAGIC)) != _MAGIC:
                raise BagError(f"{src}: not an MCAP file (bad magic)")
            _remove(tmp)
            tmp.mkdir(parents=True)
            with open(tmp / mcap_name, "wb") as of:
                sink = _RecoveredMcap(of)
                scan = _scan_mcap(f, src, sink)
                if not scan.messages:
                    where = _damage_phrase(scan) if scan.damage else "it holds no messages"
                    raise BagError(f"{src}: nothing to recover: no complete chunk with messages "
                                   f"before the damage ({where})")
                topics = _recovered_topics(scan)
                report = _recovery_report(scan, src, out, topics)
                info = _recovered_metadata(scan, mcap_name, topics)
                info["custom_data"][_RECOVERY_KEY] = json.dumps(
                    {k: report[k] for k in ("source", "chunks", "messages", "complete", "damage",
                                            "file_size", "recovered_bytes")}, sort_keys=True)
                sink.add_metadata("rosbag2", {
                    "ROS_DISTRO": info["ros_distro"],
                    "serialized_metadata": _dump_yaml(info)})
                for md in scan.metadata:
                    if md.name != "rosbag2":
                        sink.add_metadata(md.name, md.metadata)
                sink.finish(scan)
                of.flush()
                os.fsync(of.fileno())
            with open(tmp / "metadata.yaml", "w", encoding="utf-8") as fh:
                _dump_yaml({"rosbag2_bagfile_information": info}, fh)
                fh.flush()
                os.fsync(fh.fileno())
            _move_dir_into_place(tmp, out, overwrite)
    except (OSError, ValueError) as exc:
        _remove(tmp)
        raise BagError(f"{out}: cannot recover {src}: {_one_line(exc)}") from None
    except BaseException:  # BagError, KeyboardInterrupt, ...: nothing half-written is left
        _remove(tmp)
        raise
    return report


def _recovered_topics(scan: _Scan) -> dict[str, dict]:
    topics: dict[str, dict] = {}
    for cid, ch in scan.channels.items():
        schema = scan.schemas.get(ch.schema_id)
        entry = topics.setdefault(ch.topic, {
            "type": schema.name if schema is not None else "", "count": 0,
            "serialization_format": ch.message_encoding,
            "qos": _qos_list(ch.metadata.get("offered_qos_profiles", ""), _YAML_LOADER),
            "hash": ch.metadata.get("topic_type_hash", "")})
        entry["count"] += scan.counts.get(cid, 0)
    return topics


def _recovery_report(scan: _Scan, src: Path, out: Path, topics: dict) -> dict:
    return {
        "source": str(src),
        "output": str(out),
        "file_size": scan.size,
        "recovered_bytes": scan.good_end if scan.damage is None else scan.damage["offset"],
        "chunks": scan.chunks,
        "messages": scan.messages,
        "start_ns": scan.t_min,
        "end_ns": scan.t_max,
        "complete": scan.complete,
        "damage": dict(scan.damage) if scan.damage else None,
        "topics": {t: {"type": e["type"], "count": e["count"]} for t, e in topics.items()},
    }


def _recovered_metadata(scan: _Scan, mcap_name: str, topics: dict) -> dict:
    """rosbag2_bagfile_information (version 9) of the recovered bag, from the channels."""
    old = {}
    for md in scan.metadata:  # only a file that was finished once has this (its footer died)
        if md.name == "rosbag2":
            try:
                old = yaml.load(md.metadata.get("serialized_metadata", ""), Loader=_YAML_LOADER) or {}
            except yaml.YAMLError:
                old = {}
            old.setdefault("ros_distro", md.metadata.get("ROS_DISTRO"))
    custom = old.get("custom_data") if isinstance(old, dict) else None
    custom = {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}
    distro = old.get("ros_distro") if isinstance(old, dict) and old.get("ros_distro") else ROS_DISTRO
    start = scan.t_min or 0
    duration = (scan.t_max - scan.t_min) if scan.t_min is not None else 0
    n = scan.messages
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": n,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": topic,
                    "type": e["type"],
                    "serialization_format": e["serialization_format"],
                    "offered_qos_profiles": e["qos"],
                    "type_description_hash": e["hash"],
                },
                "message_count": e["count"],
            }
            for topic, e in topics.items()
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{
            "path": mcap_name,
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
            "message_count": n,
        }],
        "custom_data": custom,
        "ros_distro": distro,
    }


def units_custom_data(units: dict | None = None, model: str = "") -> str:
    """The ``piezo.units`` custom_data value: the model file's units (``input``, ``output``; the default
    V and µm without one), the model they come from and each /piezo/ topic's unit."""
    u = dict(DEFAULT_UNITS, **(units or {}))
    doc = {"input": u["input"], "output": u["output"], "model": str(model) if model else "(none: the default units)",
           "topics": {f"/piezo/{name}": (u[role] if role else "") for name, role in SIGNAL_UNIT.items()}}
    return yaml.safe_dump(doc, sort_keys=False)


def bag_units(custom_data: dict | None) -> dict:
    """(input, output, source) units of a bag from its custom_data: the recorder's ``piezo.units``, or V and
    µm (the default) for a bag that names none, with ``source`` saying which."""
    text = (custom_data or {}).get(UNITS_KEY)
    if text:
        try:
            doc = yaml.safe_load(text)
            if isinstance(doc, dict) and isinstance(doc.get("input"), str) and isinstance(doc.get("output"), str):
                return {"input": doc["input"], "output": doc["output"], "source": f"bag metadata ({UNITS_KEY})"}
        except yaml.YAMLError:
            pass
        return {**DEFAULT_UNITS, "source": f"default (the bag's {UNITS_KEY} is unreadable)"}
    return {**DEFAULT_UNITS, "source": "default (the bag names no units)"}


def write_recording(rec, bagdir, overwrite: bool = False, units: dict | None = None, model: str = ""):
    """An offline-engine Recording as a bag: the same topics as the recorder writes, stamped k / fs
    (simulated time), and their units (``units_custom_data``)."""
    t_ns = (np.arange(rec.n) * (1e9 / rec.fs)).round().astype(np.int64)
    with BagWriter(bagdir, overwrite=overwrite) as w:
        w.set_custom_data(UNITS_KEY, units_custom_data(units, model))
        for name in SIGNALS:
            w.add_topic(f"/piezo/{name}", FLOAT64)
        for name in SIGNALS:
            w.write_many_float64(f"/piezo/{name}", rec.signals[name], t_ns)
