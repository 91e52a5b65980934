"""recorder: every /piezo/* topic and /parameter_events into a rosbag2-compatible MCAP bag.

The subscriptions live on a hidden helper node (``_recorder_sink``) that is *not* on the executor:
messages wait in deep reliable reader queues, a 20 ms timer of /recorder takes them in batches, and
they are written with the bag's batch path in blocks of FLUSH_SAMPLES per topic (clock: wall: drained
every 1 ms and written in 1 s blocks, one block per drain).  Per-message callbacks would cost more than the rest of
the lock-step loop together.

Stamps: clock sim — message j of a topic is sample j, stamped j / sample_rate_hz (simulated time, so
the same run gives the same bag); parameter events get the sample at which they were published (from
the displacement messages' source timestamps).  clock wall — the receive time.

On SIGINT/SIGTERM the queues are drained and the bag is finished: nothing received is lost.
"""
from __future__ import annotations

import bisect
import time
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from ..params import TOPICS
from ..bag import FLOAT64, PARAMETER_EVENT, BagWriter, qos_yaml
from .base import PiezoNode, f64_value, run_node

# Samples are written in blocks of this many per topic: each write makes at least one MCAP chunk, and a
# chunk per 20 ms drain cost more than the loop itself.  Everything buffered is written on SIGINT/SIGTERM.
FLUSH_SAMPLES = 25000
# Transient-local readers get a late match's first samples from our publishers' history (PUB_QOS);
# a publisher that offers only volatile durability (a foreign driver) gets a volatile reader (scan()).
SINK_QOS = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
SINK_QOS_VOLATILE = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
FIXED_TOPICS = TOPICS


class RecorderNode(PiezoNode):
    NODE = "recorder"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.writer = BagWriter(Path(self.p["bag_dir"]), overwrite=self.p["overwrite"])
        # not affected by the process-wide __node remap, and no rosout of its own
        self.sink = Node("_recorder_sink", context=self.context, use_global_arguments=False, enable_rosout=False,
                         start_parameter_services=False)
        self.subs = {}
        self.durable = {}
        self.counts = {}
        self.pending = {}         # topic -> (values, stamps) taken but not yet written
        self.d_src_ts = []              # source timestamps of /piezo/displacement, for event stamps
        self.t_start_wall = time.time_ns()
        for t in FIXED_TOPICS:
            self._add(t)
        self.ev_sub = self.sink.create_subscription(ParameterEvent, "/parameter_events", lambda m: None,
                                                    SINK_QOS_VOLATILE, raw=True)
        self.writer.add_topic("/parameter_events", PARAMETER_EVENT, qos_yaml(depth=1000))
        self.events = 0
        # clock: wall shares the executor with 1 kHz timers (composed layout): drain and write in small
        # bites so that no callback holds the executor for more than a fraction of a period
        wall = self.clock_mode == "wall"
        self.flush_samples = max(1000, int(self.fs)) if wall else FLUSH_SAMPLES
        self.create_timer(0.001 if wall else 0.02, self.drain)
        self.create_timer(0.5, self.scan)
        self.finished = False
        self._started = True

    def _add(self, topic, durable=True):
        self.subs[topic] = self.sink.create_subscription(Float64, topic, lambda m: None,
                                                         SINK_QOS if durable else SINK_QOS_VOLATILE, raw=True)
        self.durable[topic] = durable
        if topic not in self.counts:
            self.counts[topic] = 0
            self.pending[topic] = ([], [])
            self.writer.add_topic(topic, FLOAT64, qos_yaml(depth=1000))

    def _volatile_publishers(self, topic) -> bool:
        return any(i.qos_profile.durability == DurabilityPolicy.VOLATILE
                   for i in self.get_publishers_info_by_topic(topic))

    def scan(self):
        """Record /piezo/* Float64 topics that appear later (e.g. a hardware driver's extras), and give a
        topic whose publisher offers only volatile durability a reader it can match."""
        for name, types in self.get_topic_names_and_types():
            if name.startswith("/piezo/") and name not in self.subs and FLOAT64 in types:
                self._add(name, durable=not self._volatile_publishers(name))
        for name in [t for t, d in self.durable.items() if d]:
            if self._volatile_publishers(name):
                self.drain()
                self.sink.destroy_subscription(self.subs[name])
                self._add(name, durable=False)
                self.get_logger().warning(f"{name}: a publisher offers volatile durability only; recording it "
                                          "with a volatile reader (samples before the match are not recorded)")

    def _take_all(self, sub):
        h = sub.handle
        out = []
        while True:
            r = h.take_message(Float64, True)
            if r is None:
                return out
            out.append(r)

    def drain(self):
        if self.finished:
            return
        sim = self.clock_mode == "sim"
        dt_ns = 1e9 / self.fs
        # displacement first: its source timestamps place the parameter events
        order = ["/piezo/displacement"] + [t for t in self.subs if t != "/piezo/displacement"]
        for topic in order:
            msgs = self._take_all(self.subs[topic])
            if not msgs:
                continue
            # plain lists per message: a drain of a few messages (clock: wall) must stay cheap; numpy
            # happens once per block, in _flush
            vals, stamps = self.pending[topic]
            vals.extend([f64_value(m[0]) for m in msgs])
            if sim:
                k0 = self.counts[topic]
                stamps.extend([int(round(k * dt_ns)) for k in range(k0, k0 + len(msgs))])
            else:
                stamps.extend([m[1]["received_timestamp"] for m in msgs])
            if topic == "/piezo/displacement":
                self.d_src_ts.extend(m[1]["source_timestamp"] for m in msgs)
            self.counts[topic] += len(msgs)
        full = [t for t, (v, _) in self.pending.items() if len(v) >= self.flush_samples]
        if full:     # one block per drain: the cost of writing is spread over drains
            self._flush(max(full, key=lambda t: len(self.pending[t][0])))
        for data, info in self._take_all(self.ev_sub):
            if sim:
                k = bisect.bisect_right(self.d_src_ts, info["source_timestamp"])
                t = int(round(max(k - 1, 0) * dt_ns))
            else:
                t = int(info["received_timestamp"])
            self.writer.write("/parameter_events", data, t)
            self.events += 1

    def _flush(self, topic):
        vals, stamps = self.pending[topic]
        if vals:
            self.writer.write_many_float64(topic, np.asarray(vals, dtype=np.float64),
                                           np.asarray(stamps, dtype=np.int64))
            self.pending[topic] = ([], [])

    def finish(self):
        """Drain what is queued, write what is buffered and close the bag (idempotent)."""
        if self.finished:
            return
        self.drain()
        for topic in self.subs:
            self._flush(topic)
        self.finished = True
        self.writer.close()
        n = sum(self.counts.values())
        self.get_logger().info(f"bag complete: {self.p['bag_dir']} ({n} samples on {len(self.counts)} topics, "
                               f"{self.events} parameter events)")

    def shutdown(self):
        super().shutdown()
        try:
            self.finish()
        finally:
            self.sink.destroy_node()


def main(args=None):
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
