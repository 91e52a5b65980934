"""recorder: every /piezo/* topic and /parameter_events into a rosbag2-compatible MCAP bag.

The subscriptions live on a hidden helper node (``_recorder_sink``) that is *not* on the executor:
messages wait in deep reliable reader queues, a 20 ms timer of /recorder takes them in batches, and
they are written with the bag's batch path in blocks of FLUSH_SAMPLES per topic, and at least once a
second (each block is a closed MCAP chunk handed to the OS: a killed recorder loses at most the last
second, and ``piezo-recover`` gets the rest back).  Per-message callbacks would cost more than the
rest of the lock-step loop together.

Stamps: clock sim — a sample's stamp is its sample number over sample_rate_hz (the writer's publication
sequence number; the count of messages where the RMW has none), so the same run gives the same bag;
parameter events get the sample at which they were published (from the displacement messages' source
timestamps).  clock wall — the receive time.

Completeness: for every topic the recorder counts what it took, the samples the RMW reports lost
(message-lost events: a writer overwrote them before this reader had them) and the gaps in the
writers' sequence numbers; the graph's nodes announce on /piezo/status how many messages they sent
(piezo_control.ros.graph).  On SIGINT/SIGTERM the queues are drained until every announced message is in
(or FINISH_WAIT_S passes), the comparison goes into the bag's metadata (``custom_data``,
``piezo.recording``) and is printed; an incomplete bag exits with code 3 and says what is missing.

Units: the topics are std_msgs/Float64 in the units of the ``model`` parameter's model file (V and µm
when unset); the bag's metadata names them (``custom_data`` ``piezo.units``: input, output, the model,
each topic's unit), and ``piezo-analyze`` prints them.
"""
from __future__ import annotations

import bisect
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from rcl_interfaces.msg import ParameterEvent
from rclpy.event_handler import QoSMessageLostInfo, SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from piezo_control.ros import graph
from piezo_control.core.modelfile import load_spec
from piezo_control.tools.bag import (CUSTOM_DATA_KEY, FLOAT64, PARAMETER_EVENT, UNITS_KEY, BagWriter,  # noqa: F401
                                     qos_yaml, units_custom_data)
from piezo_control.core.params import TOPICS
from piezo_control.ros.nodes.base import PiezoNode, f64_value, run_node

# Samples are written in blocks of up to this many per topic (a chunk per 20 ms drain would cost more
# than the loop itself), and whatever is pending at least every FLUSH_S seconds.
FLUSH_SAMPLES = 25000
FLUSH_S = 1.0
SRC_TS_KEEP = 100000      # displacement source timestamps kept for placing parameter events (bounded memory)
FINISH_WAIT_S = 5.0       # at the end: how long to wait for announced messages still in flight
# Volatile readers (our writers are volatile: nothing of a run is published before the recorder is
# matched, see piezo_control.ros.graph); a writer that offers best-effort only gets a best-effort reader.
SINK_QOS = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
SINK_QOS_BEST_EFFORT = QoSProfile(depth=100000, reliability=ReliabilityPolicy.BEST_EFFORT,
                                  history=HistoryPolicy.KEEP_LAST)
FIXED_TOPICS = TOPICS


@dataclass
class TopicCount:
    """What one topic's reader saw: messages taken, sequence numbers, and the RMW's lost count."""
    recorded: int = 0
    first_seq: int = 0
    last_seq: int = 0
    gaps: int = 0                 # sequence numbers skipped between first_seq and last_seq
    interleaved: bool = False     # sequence numbers went backwards: more than one writer
    rmw_lost: int = 0             # message-lost events (total_count)

    def take(self, seqs: list[int]) -> None:
        """Account for a batch of publication sequence numbers (0: the RMW gives none)."""
        if not seqs:
            return
        a = np.asarray(seqs, dtype=np.int64)
        if self.recorded == 0:
            self.first_seq = int(a[0])
            prev = None
        else:
            prev = self.last_seq
        d = np.diff(a) if prev is None else np.diff(np.concatenate(([prev], a)))
        if np.any(d <= 0):
            self.interleaved = True
        else:
            self.gaps += int(np.sum(d - 1))
        self.last_seq = int(a[-1])
        self.recorded += len(seqs)

    @property
    def lost(self) -> int:
        return max(self.rmw_lost, 0 if self.interleaved else self.gaps)


def completeness(counts: dict[str, TopicCount], sent: dict, conflicts: list[str]) -> dict:
    """The recording's report: per topic recorded / sent / lost, and every problem in one line each.

    ``sent``: topic -> list of (announced count, final?) from the writers' statuses."""
    topics, problems, notes = {}, list(conflicts), []
    for t, c in counts.items():
        e = {"recorded": c.recorded, "lost": c.lost, "first_seq": c.first_seq}
        if c.interleaved:
            problems.append(f"{t}: more than one writer (sequence numbers interleave): samples of several "
                            "graphs or publishers are mixed")
        if c.lost:
            problems.append(f"{t}: {c.lost} samples lost in transport (message-lost events {c.rmw_lost}, "
                            f"sequence gaps {c.gaps})")
        if t in sent:
            n = sum(k for k, _ in sent[t])
            final = all(f for _, f in sent[t])
            e["sent"], e["sent_final"] = n, final
            if final and c.recorded != n:
                problems.append(f"{t}: {c.recorded} of {n} samples recorded")
            elif not final and c.recorded < n:
                problems.append(f"{t}: {c.recorded} recorded, at least {n} sent (a writer stopped without "
                                "its final count)")
            elif not final:
                notes.append(f"{t}: a writer is still running or was killed: its count is not final")
        elif c.first_seq > 1 and not c.interleaved:
            notes.append(f"{t}: recording starts at the writer's message {c.first_seq} (matched late)")
        topics[t] = e
    return {"complete": not problems, "problems": problems, "notes": notes, "topics": topics}


class RecorderNode(PiezoNode):
    NODE = "recorder"

    def endpoint_node(self):
        # the readers live here: not affected by the process-wide __node remap, no rosout, never spun
        self.sink = Node("_recorder_sink", context=self.context, use_global_arguments=False, enable_rosout=False,
                         start_parameter_services=False)
        return self.sink

    def __init__(self, **kw):
        super().__init__(**kw)
        self.link.strict = False      # a conflict is recorded and reported, not a reason to stop recording
        # the topics' units, from the model file (checked before the bag exists: a model that does not load
        # stops the recorder with its reason, like every node that names one)
        units = load_spec(self.p["model"]).units if self.p["model"] else None
        self.writer = BagWriter(Path(self.p["bag_dir"]), overwrite=self.p["overwrite"])
        self.writer.set_custom_data(UNITS_KEY, units_custom_data(units, self.p["model"]))
        self.subs = {}
        self.best_effort = {}
        self.counts: dict[str, TopicCount] = {}
        self.pending = {}         # topic -> (values, stamps) taken but not yet written
        self.d_src_ts = []              # source timestamps of the latest /piezo/displacement samples (clock sim),
        self.d_src_base = 0             # ... the first of which is this sample: parameter events' stamps
        self.conflicts_seen: list[str] = []
        for t in FIXED_TOPICS:
            self._add(t)
        self.ev_sub = self.sink.create_subscription(ParameterEvent, "/parameter_events", lambda m: None,
                                                    SINK_QOS, raw=True)
        self.writer.add_topic("/parameter_events", PARAMETER_EVENT, qos_yaml(depth=1000))
        self.events = 0
        self._last_flush = time.monotonic()
        self.create_timer(0.02, self.drain)
        self.create_timer(0.5, self.scan)
        self.finished = False
        self.report = None
        self._started = True

    # --- topics ---------------------------------------------------------------------------
    def _add(self, topic, best_effort=False):
        qos = SINK_QOS_BEST_EFFORT if best_effort else SINK_QOS
        sub = self.sink.create_subscription(
            Float64, topic, lambda m: None, qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(message_lost=lambda s: None, use_default_callbacks=False))
        self.subs[topic] = sub
        self.best_effort[topic] = best_effort
        self.link.add_sub(topic, sub, qos)
        if topic not in self.counts:
            self.counts[topic] = TopicCount()
            self.pending[topic] = ([], [])
            self.writer.add_topic(topic, FLOAT64, qos_yaml(depth=1000))

    def _best_effort_only(self, topic) -> bool:
        infos = self.get_publishers_info_by_topic(topic)
        return bool(infos) and all(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)

    def scan(self):
        """Record /piezo/* Float64 topics that appear later (e.g. a hardware driver's extras), give a topic
        whose writers offer best-effort only a reader that matches them, poll the message-lost events and
        note conflicts (a second graph on the domain) for the report."""
        for name, types in self.get_topic_names_and_types():
            if name.startswith("/piezo/") and name not in self.subs and FLOAT64 in types:
                self._add(name, best_effort=self._best_effort_only(name))
        for name in [t for t, b in self.best_effort.items() if not b]:
            if self._best_effort_only(name):
                self.drain()
                self.sink.destroy_subscription(self.subs[name])
                self._add(name, best_effort=True)
                self.get_logger().warning(f"{name}: the writer offers best-effort reliability only; recording it "
                                          "with a best-effort reader (losses are counted where they show)")
        self.poll_lost()
        self.note_conflicts(log=True)

    def _duplicates(self) -> list[str]:
        """Two running nodes with one loop role: two graphs share the domain (a second writer that only
        exists, e.g. a refused newcomer's, mixes nothing in; one that publishes shows as interleaved
        sequence numbers)."""
        return graph.conflicts(self.link.alive(), running_only=True)

    def poll_lost(self):
        """Message-lost status of every reader.  The sink is never spun, so its event handlers are polled
        here: EventHandler.take_data() only takes after a wait set marked it ready (rclpy 7.1), so the
        flag is set first (rclpy's own attribute; the burst test in test_graph catches a change)."""
        for topic, sub in self.subs.items():
            for h in sub.event_handlers:
                h._ready_to_take_data = True
                st = h.take_data()
                if isinstance(st, QoSMessageLostInfo):
                    self.counts[topic].rmw_lost = max(self.counts[topic].rmw_lost, int(st.total_count))

    # --- taking and writing ---------------------------------------------------------------------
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
            # plain lists per message: a drain of a few messages must stay cheap; numpy happens once per
            # block, in _flush
            vals, stamps = self.pending[topic]
            c = self.counts[topic]
            seqs = [m[1].get("publication_sequence_number", 0) for m in msgs]
            k0 = c.recorded
            c.take(seqs)
            vals.extend([f64_value(m[0]) for m in msgs])
            if not sim:
                stamps.extend([m[1]["received_timestamp"] for m in msgs])
            elif seqs[0] > 0 and not c.interleaved:
                stamps.extend([int(round((s - 1) * dt_ns)) for s in seqs])
            else:
                stamps.extend([int(round(k * dt_ns)) for k in range(k0, k0 + len(msgs))])
            if topic == "/piezo/displacement" and sim:
                self.d_src_ts.extend(m[1]["source_timestamp"] for m in msgs)
                if len(self.d_src_ts) > 2 * SRC_TS_KEEP:     # a parameter event is taken within a drain or two
                    del self.d_src_ts[:SRC_TS_KEEP]
                    self.d_src_base += SRC_TS_KEEP
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_S:
            for t in self.pending:
                self._flush(t)
            self.writer.flush()
            self._last_flush = now
        else:
            full = [t for t, (v, _) in self.pending.items() if len(v) >= FLUSH_SAMPLES]
            for t in full:
                self._flush(t)
        for data, info in self._take_all(self.ev_sub):
            if sim:
                k = self.d_src_base + bisect.bisect_right(self.d_src_ts, info["source_timestamp"])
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

    def _announced(self) -> dict:
        return {t: [(p.sent[t], final) for p, final in lst] for t, lst in self.link.peers.final_sent().items()}

    def _outstanding(self) -> bool:
        """Some writer announced a final count that is not in yet, or a live writer has not announced its
        final count yet (its 'stopped' status is on its way: the launcher stops the loop first)."""
        alive = {p.nonce for p in self.link.alive()}
        for t, lst in self.link.peers.final_sent().items():
            c = self.counts.get(t)
            if c is None:
                continue
            if any(not final and p.nonce in alive for p, final in lst):
                return True
            if all(f for _, f in lst) and c.recorded + c.lost < sum(p.sent[t] for p, _ in lst):
                return True
        return False

    def finish(self):
        """Drain until every announced message is in (at most FINISH_WAIT_S), write what is buffered, put
        the completeness report into the bag and close it (idempotent).  Returns the report."""
        if self.finished:
            return self.report
        deadline = time.monotonic() + FINISH_WAIT_S
        while True:
            self.link.poll()
            self.drain()
            self.poll_lost()
            if not self._outstanding() or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        self.note_conflicts()
        for topic in self.subs:
            self._flush(topic)
        self.report = completeness(self.counts, self._announced(), self.conflicts_seen)
        self.report["parameter_events"] = self.events
        self.writer.set_custom_data(CUSTOM_DATA_KEY, yaml.safe_dump(self.report, sort_keys=False))
        self.finished = True
        self.writer.close()
        n = sum(c.recorded for c in self.counts.values())
        log = self.get_logger()
        if self.report["complete"]:
            log.info(f"bag complete: {self.p['bag_dir']} ({n} samples on {len(self.counts)} topics, "
                     f"{self.events} parameter events)")
        else:
            log.error(f"bag INCOMPLETE: {self.p['bag_dir']} ({n} samples on {len(self.counts)} topics): "
                      + "; ".join(self.report["problems"]))
            self.exit_code = 3
        for text in self.report["notes"]:
            log.warning(text)
        return self.report

    def note_conflicts(self, log=False):
        for text in self._duplicates():
            if text not in self.conflicts_seen:
                self.conflicts_seen.append(text)
                if log:
                    self.get_logger().error(text)

    def shutdown(self):
        try:
            self.finish()
        finally:
            super().shutdown()
            self.sink.destroy_node()


def main(args=None):
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
