"""The ROS side of ``piezo-replay``: the /replay node (paced republishing) and the live plant driver.

ReplayNode publishes a merged, time-ordered stream of Float64 messages (and /clock) on a wall timer:
every message whose (bag time - t0) / rate <= wall time elapsed since the start goes out, in stamp order
across topics.  rate 0 means as fast as possible (chunks of CHUNK_S wall seconds per timer callback, so
SIGINT and the executor stay responsive).  Messages go out as raw CDR (Float64Out) on LOOP_QOS
(reliable, volatile) with a history as deep as the replay of a topic (replay_qos), so a reliable reader
that falls behind gets every message repaired; at the end the node waits for the readers'
acknowledgements before it reports done.  It takes part in the graph's status protocol (role
``replay``): with ``--wait-for-subscribers`` it starts only once every recorder on the domain says its
readers have matched this node's writers, and at the end it announces how many messages it sent on
each topic, which the recorder checks its bag against (a short bag is reported, never called complete).

LiveDriveNode is the controller side of the lock-step handshake with a real ``plant`` process
(clock: sim): the plant publishes d_k, the node answers with u_k, the plant steps and publishes d_k+1.
"""
from __future__ import annotations

import struct
import time

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from piezo_control.ros.nodes.base import LOOP_QOS, PUB_QOS, Float64Out, GraphLink, f64_value

SLICE = 256            # messages between two deadline checks
CHUNK_S = 0.02          # rate max: wall time published per timer callback
TICK_S = 0.001          # timer period
MAX_DEPTH = 100000      # publisher history cap (the recorder's reader queue is as deep)
_CDR_LE = b"\x00\x01\x00\x00"
_TIME = struct.Struct("<iI")


def replay_qos(per_topic: int) -> QoSProfile:
    """PUB_QOS (reliable, volatile, keep last) with a history deep enough to hold the whole replay of a
    topic (1000 .. MAX_DEPTH): at --rate max a reader may lag the publisher by thousands of messages, and
    Fast DDS can only repair a lost sample that is still in the writer's history (depth 1000 lost ~1 %
    of 50 000 messages into a recorder; a deep history lost none).  Compatible with every reader that
    PUB_QOS is compatible with (history depth is not part of QoS matching)."""
    return QoSProfile(depth=max(PUB_QOS.depth, min(MAX_DEPTH, per_topic)), reliability=PUB_QOS.reliability,
                      history=PUB_QOS.history, durability=PUB_QOS.durability)


def clock_bytes(t_ns: int) -> bytes:
    """CDR bytes of a rosgraph_msgs/msg/Clock at ``t_ns``."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return _CDR_LE + _TIME.pack(sec, nsec)


#: how long every replayed topic must have kept its readers before the first message
MATCH_SETTLE_S = 1.0


class ReplayNode(Node):
    """Publishes ``stream`` (piezo_control.ros.replay.Stream) at ``rate`` x the recorded pace."""

    def __init__(self, stream, rate: float = 1.0, loop: bool = False, wait_for_subscribers: int = 0,
                 name: str = "replay", log=print):
        super().__init__(name)
        self.stream = stream
        self.rate = float(rate)
        self.loop = loop
        self.wait_n = int(wait_for_subscribers)
        self.log = log
        per_topic = np.bincount(stream.index, minlength=len(stream.topics) + 1)[:len(stream.topics)]
        qos = replay_qos(int(per_topic.max()) if len(per_topic) else 0)
        self.pubs = [Float64Out(self.create_publisher(Float64, t, qos)) for t in stream.topics]
        # the graph's status protocol (piezo_control.ros.graph): this node announces the topics it writes,
        # so a recorder can say when its readers have matched them (the start below waits for that) and
        # checks its bag against the counts announced at the end
        self.link = GraphLink(self, ("replay",))
        self.link.strict = False              # it takes no loop role: nothing to conflict with
        for t, out in zip(stream.topics, self.pubs):
            self.link.add_pub(t, out.publisher, qos, out)
        sends = [p.send for p in self.pubs]
        self.clock_pub = None
        if stream.has_clock:
            self.clock_pub = self.create_publisher(ClockMsg, "/clock", QoSProfile(depth=10))
            raw = self.clock_pub.handle.publish_raw
            sends.append(lambda t: raw(clock_bytes(t)))
        self.sends = sends
        self.idx = stream.index.tolist()
        self.vals = stream.payload()
        self.due_s = (stream.times - stream.t0) / 1e9     # bag seconds after t0
        self.is_f64 = stream.index < len(stream.topics)
        self.n = len(self.idx)
        self.pass_s = stream.pass_s                      # bag seconds per pass (loop period)
        self.i = 0
        self.passes = 0
        self.published = 0
        self.ack_timeouts = 0
        self.late = []                                    # lateness (s) of each batch's first message
        self.t_start = None
        self.t_last = None
        self.done = Future()
        self.started = False
        self._matched_at = None
        self._timer = self.create_timer(TICK_S, self.tick)

    # --- start: optionally wait until every replayed topic has readers ---------------------------
    def _ready(self) -> bool:
        if self.wait_n <= 0:
            return True
        if not all(p.get_subscription_count() >= self.wait_n for p in self.pubs):
            self._matched_at = None
            return False
        # a recorder says from its side when its readers have matched this node's writers (its status is
        # "ready" and lists this node): the writer side alone can see a reader the reader has not matched yet
        recorders = [p for p in self.link.alive() if "recorder" in p.roles]
        if any(p.state != "ready" or self.link.nonce not in p.peers for p in recorders):
            self._matched_at = None
            return False
        if self._matched_at is None:           # give the DDS endpoints a moment to finish matching
            self._matched_at = time.monotonic()
        # the writer sees the reader before the reader has matched the writer: a reliable sample sent in
        # between is dropped by the reader (a volatile reader gets no history).  0.3 s was too short with
        # two test suites on two cores (a recorder got messages 41.. of 500 on one topic), so 1 s
        return time.monotonic() - self._matched_at >= MATCH_SETTLE_S

    def tick(self):
        if self.done.done():
            return
        now = time.perf_counter()
        if not self.started:
            if not self._ready():
                return
            self.started = True
            self.t_start = now
            self.link.set_state("running")      # publishing now: a running graph does not take these writers
                                                # for a newcomer's (graph.newcomer_writers)
            if self.wait_n:
                self.log(f"[piezo-replay] {self.wait_n} subscriber(s) on every topic: starting", flush=True)
        if self.rate <= 0:
            self._publish_max(now)
        else:
            self._publish_paced(now)

    def _publish_paced(self, now):
        elapsed = (now - self.t_start) * self.rate               # in bag seconds
        base = self.passes * self.pass_s
        end = int(np.searchsorted(self.due_s, elapsed - base, side="right"))
        if end > self.i:
            self.late.append((elapsed - base - self.due_s[self.i]) / self.rate)
            self._send(end, now + CHUNK_S)      # a replay that falls behind catches up in chunks
        if self.i >= self.n:
            self._pass_done()

    def _publish_max(self, now):
        deadline = now + CHUNK_S
        while not self.done.done():
            self._send(self.n, deadline)
            if self.i >= self.n:
                self._pass_done()
            if time.perf_counter() >= deadline:
                return

    def _send(self, end, deadline):
        """Publish messages i..end-1 in order, in slices, stopping early once the deadline passes."""
        sends, idx, vals = self.sends, self.idx, self.vals
        i0 = i = self.i
        while i < end:
            j = min(end, i + SLICE)
            for m in range(i, j):
                sends[idx[m]](vals[m])
            i = j
            if time.perf_counter() >= deadline:
                break
        self.published += i - i0
        self.i = i
        self.t_last = time.perf_counter()

    def wait_acked(self, timeout_s: float = 5.0) -> bool:
        """Block until every reliable reader acknowledged everything published so far.

        Fast DDS learns of acknowledgements from the readers' answers to its periodic heartbeat, so this
        takes up to a heartbeat period (~3 s measured): used once at the end, never for pacing."""
        ok = True
        for p in self.pubs:
            if p.get_subscription_count() and not p.publisher.wait_for_all_acked(
                    Duration(nanoseconds=int(timeout_s * 1e9))):
                ok = False
        if not ok:
            self.ack_timeouts += 1
        return ok

    def _pass_done(self):
        self.passes += 1
        if self.loop:
            self.i = 0
            return
        self.wait_acked(5.0)
        self.t_last = self.t_last or time.perf_counter()
        if not self.done.done():
            self.done.set_result(self.published)

    def destroy_node(self):
        # the final per-topic counts, after every reader acknowledged: a recorder checks its bag against them
        self.link.finish(timeout_s=2.0)
        return super().destroy_node()

    # --- summary ---------------------------------------------------------------------------------
    def summary(self) -> dict:
        s = self.stream
        wall = (self.t_last - self.t_start) if self.t_start is not None and self.t_last is not None else 0.0
        full, part = divmod(self.published, self.n) if self.n else (0, 0)
        n_f64 = int(self.is_f64.sum())
        f64 = full * n_f64 + int(self.is_f64[:part].sum())
        if part:
            covered = full * self.pass_s + self.due_s[part - 1]
        else:     # the last pass ends at its last message
            covered = max(full - 1, 0) * self.pass_s + (self.due_s[-1] if full else 0.0)
        late = np.asarray(self.late) if self.late else np.zeros(1)
        return {
            "messages": f64, "clock_messages": self.published - f64, "topics": len(s.topics),
            "passes": self.passes, "wall_s": wall, "bag_s": float(covered),
            "rate": self.rate, "pace": covered / wall if wall > 0 else None,
            "messages_per_s": self.published / wall if wall > 0 else None,
            "late_p50_ms": float(np.percentile(late, 50) * 1e3), "late_p99_ms": float(np.percentile(late, 99) * 1e3),
            "late_max_ms": float(late.max() * 1e3), "ack_timeouts": self.ack_timeouts,
        }


class LiveDriveNode(Node):
    """Lock-step controller for a ``plant`` process: answers each reading d_k with the command u_k.

    The plant (clock: sim) starts when the loop's roles are present and ready (the barrier of
    piezo_control.ros.graph): this node stands in for trajectory, feed-forward and feedback, and announces
    the topics it really reads and writes.
    """

    def __init__(self, u, name: str = "replay"):
        super().__init__(name)
        self.u = [float(x) for x in u]
        self.n = len(self.u)
        self.d, self.U = [], []
        self.done = Future()
        self.link = GraphLink(self, ("trajectory", "feedforward", "feedback"))
        self.pub_u = Float64Out(self.create_publisher(Float64, "/piezo/u", PUB_QOS))
        self.link.add_pub("/piezo/u", self.pub_u.publisher, PUB_QOS, self.pub_u)
        for topic, cb in (("/piezo/displacement", self.on_reading), ("/piezo/amplified_voltage", self.on_voltage)):
            self.link.add_sub(topic, self.create_subscription(Float64, topic, cb, LOOP_QOS, raw=True), LOOP_QOS)
        self.t_first = None
        self.t_last = None

    def on_reading(self, raw):
        k = len(self.d)
        if k >= self.n:
            return
        if self.t_first is None:
            self.t_first = time.perf_counter()
        self.d.append(f64_value(raw))
        self.pub_u.send(self.u[k])
        self.t_last = time.perf_counter()
        self._check_done()

    def on_voltage(self, raw):
        if len(self.U) < self.n:
            self.U.append(f64_value(raw))
            self._check_done()

    def _check_done(self):
        if len(self.d) >= self.n and len(self.U) >= self.n and not self.done.done():
            self.done.set_result(self.n)

    def destroy_node(self):
        self.link.finish(timeout_s=2.0)
        return super().destroy_node()
