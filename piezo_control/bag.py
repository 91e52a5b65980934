"""rosbag2-compatible MCAP bags (ROS 2 Jazzy, metadata version 9), written and read without rosbag2.

A bag is a directory ``BAGDIR/`` holding ``metadata.yaml`` and one ``BAGDIR_0.mcap``; ``ros2 bag``
and ``rosbags`` open it like a bag recorded by ``ros2 bag record -s mcap``.  No rclpy import: the
offline tools use this module too.
"""

from __future__ import annotations

import operator
import os
import shutil
import struct
import threading
import zlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable

import numpy as np
import yaml
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import MessageIndex
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

__all__ = [
    "FLOAT64", "PARAMETER_EVENT", "CLOCK", "STRING", "MESSAGE_DEFINITIONS", "BagError", "BagWriter",
    "Series", "encode_float64", "decode_float64", "qos_yaml", "parameter_event_cdr", "read_bag",
    "read_bag_rosbags", "read_parameter_events", "bag_info",
]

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
                               "running); remove it or pass overwrite=True")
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
            self._mcap.start(profile="ros2", library=f"piezo_control.bag; {LIBRARY_IDENTIFIER}")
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
        final = self.path
        if final.exists():
            if any(final.iterdir()):
                if not self.overwrite:
                    raise OSError(f"{final} was filled by someone else while writing")
                old = final.with_name(f"{final.name}.old-{os.getpid()}")
                os.rename(final, old)
                os.rename(self._partial, final)
                _remove(old)
            else:
                os.rmdir(final)
                os.rename(self._partial, final)
        else:
            os.rename(self._partial, final)
        try:  # make the rename durable
            fd = os.open(final.parent, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass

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
        hint = f" (but {partial.name} exists: the writer did not finish)" if partial.exists() else ""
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
                # silently return the part that happens to be readable.
                raise BagError(f"{path}: truncated or corrupt MCAP (no footer at end of file)")
            self.f.seek(0)  # SeekingReader starts by reading the magic at the current position
            self.reader = SeekingReader(self.f, validate_crcs=True)
            self.summary = self.reader.get_summary()
        except BagError:
            self.f.close()
            raise
        except Exception as exc:  # mcap raises McapError, struct.error, ValueError, ... on garbage
            self.f.close()
            raise BagError(f"{path}: truncated or corrupt MCAP ({_one_line(exc)})") from None
        if self.summary is not None:
            self.channels = dict(self.summary.channels)
            self.schemas = dict(self.summary.schemas)
        else:
            self.channels, self.schemas = self._scan_channels()

    def _scan_channels(self):
        # No summary section: channels only appear in the data section.
        channels, schemas = {}, {}
        try:
            for schema, channel, _ in self.reader.iter_messages():
                channels.setdefault(channel.id, channel)
                if schema is not None:
                    schemas.setdefault(schema.id, schema)
        except Exception as exc:
            raise BagError(f"{self.path}: truncated or corrupt MCAP ({_one_line(exc)})") from None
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
            for ci in sorted(s.chunk_indexes, key=lambda c: c.chunk_start_offset):
                if ci.message_index_offsets:
                    wanted = [c for c in cids if c in ci.message_index_offsets]
                else:
                    wanted = list(cids)
                if not wanted:
                    continue
                buf = self._chunk_records(ci)
                offsets = self._offsets(ci, wanted, buf)
                for cid in wanted:
                    if len(offsets.get(cid, ())):
                        parts[cid].append(_float64_at(buf, offsets[cid], cid))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{self.path}: truncated or corrupt MCAP ({_one_line(exc)})") from None
        out = {}
        for cid, topic in cids.items():
            t = np.concatenate([p[0] for p in parts[cid]]) if parts[cid] else np.empty(0, np.int64)
            v = np.concatenate([p[1] for p in parts[cid]]) if parts[cid] else np.empty(0, np.float64)
            expected = s.statistics.channel_message_counts.get(cid) if s.statistics else None
            if expected is not None and expected != len(t):
                raise BagError(f"{self.path}: truncated or corrupt MCAP ({topic}: {len(t)} messages "
                               f"found, statistics say {expected})")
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

    def _chunk_records(self, ci) -> np.ndarray:
        self.f.seek(ci.chunk_start_offset)
        raw = self.f.read(ci.chunk_length)
        if len(raw) != ci.chunk_length or raw[0] != Opcode.CHUNK:
            raise BagError(f"{self.path}: truncated or corrupt MCAP (chunk at {ci.chunk_start_offset})")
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
            raise BagError(f"{self.path}: truncated or corrupt MCAP (chunk at "
                           f"{ci.chunk_start_offset} fails its size/CRC check)")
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
    """Summary of a bag: path, files, message_count, start/end/duration (ns), topics."""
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
    }


def _qos_list(qos) -> list:
    """QoS profiles as a list, whether stored as a sequence (v9) or a YAML string (v4-v8, MCAP)."""
    if isinstance(qos, list):
        return qos
    try:
        q = yaml.safe_load(qos) if isinstance(qos, str) and qos else []
    except yaml.YAMLError:
        return []
    return q if isinstance(q, list) else []
