"""What every node shares: parameters from piezo_control.core.params (descriptors + validation), the
Float64 fast path, QoS, and main() with one-line start-up errors.

Performance note: messages are std_msgs/Float64 on the wire, but the nodes publish pre-serialised CDR
bytes and subscribe with ``raw=True`` (both standard rclpy API).  That skips the Python message
objects and roughly halves the per-message cost, which is what limits the lock-step rate.
"""
from __future__ import annotations

import bisect
import os
import struct
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Float64, String

from piezo_control.ros import graph
from piezo_control.core.cores import apply_runtime
from piezo_control.core.modelfile import ModelFileError
from piezo_control.core.params import NODE_PARAMS, ParamSpec

_F64 = struct.Struct("<d")
_CDR_LE = b"\x00\x01\x00\x00"

# Lock-step needs every sample delivered: reliable, deep enough that a slow reader never drops one.
# Everything is volatile: a late `ros2 topic echo` sees live data, not a burst of the past; no sample of
# a run is published before every reader is matched (the start barrier of piezo_control.ros.graph).
LOOP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Depth 10 000: Fast DDS can only repair a sample a slow reader missed while it is still in the
# writer's history (a reader in another process that lagged 1 000 samples lost some).  A loss beyond
# that is reported by the recorder (message-lost events, sequence gaps, the writers' final counts).
PUB_QOS = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# /piezo/status: each node's latest status is durable (late joiners see who is there), nothing more.
STATUS_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# ... read deep: a keyless topic's reader history is shared by every writer, so a depth-1 reader kept only
# the last of the statuses that arrived together (the loop's final counts at shutdown overwrote each other)
STATUS_READER_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
STATUS_ACK_S = 5.0      # at shutdown: how long the final status waits for every status reader's ack
ACK_TIMEOUT_S = 5.0      # at shutdown, how long the writers wait for their readers' acknowledgements
HELD_MAX = 100000        # loop messages held before the node's plant starts (another graph's are dropped)


def f64_bytes(x: float) -> bytes:
    return _CDR_LE + _F64.pack(x)


def f64_value(raw: bytes) -> float:
    if raw[1] == 1:
        return _F64.unpack_from(raw, 4)[0]
    return struct.unpack_from(">d", raw, 4)[0]


class Float64Out:
    """A std_msgs/Float64 publisher with a one-call fast path: ``send(x)`` hands the serialised CDR bytes
    straight to rcl.  Publisher.publish() does the same after a type check and a handle lock (~5 µs);
    at ten messages a lock-step sample that is worth skipping.  Only called from the node's own
    callbacks, i.e. while the node (and so the handle) is alive.  ``n`` counts what was sent (the
    recorder checks its bag against these counts)."""

    def __init__(self, publisher):
        self.publisher = publisher
        self._raw = publisher.handle.publish_raw
        self.n = 0

    def send(self, x):
        self._raw(_CDR_LE + _F64.pack(x))
        self.n += 1

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


class _GraphView:
    """piezo_control.ros.graph's view of the graph, answered by rclpy for one node."""

    def __init__(self, link: "GraphLink"):
        self.link = link

    @staticmethod
    def _fqn(info) -> str:
        ns = info.node_namespace.rstrip("/")
        return f"{ns}/{info.node_name}"

    def subscriptions(self, topic):
        pub_qos = self.link.pubs[topic][1]
        return [graph.Endpoint(self._fqn(i), _compatible(pub_qos, i.qos_profile))
                for i in self.link.node.get_subscriptions_info_by_topic(topic)]

    def publishers(self, topic):
        sub_qos = self.link.subs[topic][1] if topic in self.link.subs else LOOP_QOS
        return [graph.Endpoint(self._fqn(i), _compatible(i.qos_profile, sub_qos))
                for i in self.link.node.get_publishers_info_by_topic(topic)]

    def matched_readers(self, topic):
        return self.link.pubs[topic][0].get_subscription_count()

    def matched_writers(self, topic):
        return self.link.subs[topic][0].get_publisher_count()

    def count_publishers(self, topic):
        return self.link.node.count_publishers(topic)


def _compatible(pub_qos, sub_qos) -> bool:
    """DDS request-offered matching on the two policies our endpoints set (rclpy's qos_check_compatible
    also flags the graph's 'infinite' deadline/lease against a profile's 'default')."""
    if sub_qos.reliability == ReliabilityPolicy.RELIABLE and pub_qos.reliability == ReliabilityPolicy.BEST_EFFORT:
        return False
    if sub_qos.durability == DurabilityPolicy.TRANSIENT_LOCAL and pub_qos.durability == DurabilityPolicy.VOLATILE:
        return False
    return True


class GraphLink:
    """A node's part in the start/stop protocol of piezo_control.ros.graph (status, barrier, conflicts).

    ``roles``: what the node is in the graph; ``endpoints``: the node that holds its topic endpoints (the
    recorder's live on a helper node).  Register the node's loop publishers and subscriptions with
    ``add_pub`` / ``add_sub``.  ``failure`` completes (with the reason) on a conflict; ``plant_running``
    when the plant this node belongs to has started the loop (a plant whose agreed peer set holds this
    node: another graph's plant does not count).  Until then ``bound`` is False and the node's loop
    callbacks hold what arrives (PiezoNode.sub), so a node never answers another graph's samples.  Timers run on the steady clock.
    """

    def __init__(self, node: Node, roles, endpoints: Node | None = None):
        self.graph = graph
        self.node = node
        self.roles = tuple(roles)
        self.name = node.get_fully_qualified_name()
        self.endpoints = (endpoints or node).get_fully_qualified_name()
        self.nonce = graph.new_nonce()
        self.pubs: dict[str, tuple] = {}    # topic -> (publisher, qos, Float64Out | None)
        self.subs: dict[str, tuple] = {}    # topic -> (subscription, qos)
        self.peers = graph.PeerTable()
        self.state = "waiting"
        self.waiting_for = "starting"
        self.progress = lambda: 0          # the plant reports its sample count in its status
        self.error = ""
        self.failure = Future()
        self.plant_running = Future()
        self.bound = False
        self.members = None         # the plant's: who it started with
        self.on_bound = []          # called once, when the plant this node belongs to starts
        self.view = _GraphView(self)
        self._last_sent = None
        self._last_beat = -1e9
        self._last_check = -1e9
        self.strict = True          # stop on a conflict (the recorder only reports it)
        self._extra_writers = 0
        self._warned_newcomer = False
        self.status_pub = node.create_publisher(String, graph.STATUS_TOPIC, STATUS_QOS)
        self.status_sub = node.create_subscription(String, graph.STATUS_TOPIC, self._on_status, STATUS_READER_QOS)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timer = node.create_timer(0.1, self.tick, clock=self._steady)

    # --- endpoints -------------------------------------------------------------------------
    def add_pub(self, topic, publisher, qos, out=None):
        self.pubs[topic] = (publisher, qos, out)

    def add_sub(self, topic, subscription, qos):
        self.subs[topic] = (subscription, qos)

    def sent(self) -> dict:
        return {t: o.n for t, (_, _, o) in self.pubs.items() if o is not None}

    # --- status ----------------------------------------------------------------------------
    def _on_status(self, msg):
        p = self.graph.parse_status(msg.data, time.monotonic())
        if p is None or p.nonce == self.nonce:
            return
        self.peers.update(p)
        if self.strict and any(r in self.graph.UNIQUE_ROLES for r in p.roles):
            if self._conflict():
                return
        if "plant" in p.roles and p.state in ("running", "done") and self.nonce in p.peers:
            self._running(p.nonce)

    def _conflict(self) -> bool:
        """Fail on a second holder of our loop role (see graph.conflicts: once running, only a running
        one counts; a newcomer is told by its own nodes).  True if this node failed."""
        bad = self.graph.conflicts(self.alive() + [self.me()], running_only=self.bound)
        if bad:
            self.fail(bad[0])
            return True
        if self.bound and not self._warned_newcomer:
            newcomer = self.graph.conflicts(self.alive() + [self.me()])
            if newcomer:
                self._warned_newcomer = True
                self.node.get_logger().warning(newcomer[0] + " — the newcomer has not started and will not join "
                                               "this running graph")
        return False

    def _running(self, plant_nonce):
        if self.bound:
            return
        self.bound = True
        if self.state in ("waiting", "ready"):
            self.state, self.waiting_for = "running", ""
        self.plant_running.set_result(plant_nonce)
        for cb in self.on_bound:
            cb()

    def alive(self):
        return self.peers.alive(time.monotonic())

    def peer_nonces(self) -> tuple:
        """The peers this node reports: every live one it has heard while the graph forms; once this
        plant has started, the members it started with (frozen: a node that appears later is never
        taken for a member and never answers this graph's samples)."""
        if self.members is not None:
            return self.members
        return tuple(sorted(p.nonce for p in self.alive()))

    def poll(self):
        """Take the statuses waiting in the reader without an executor (the node is shutting down)."""
        while True:
            r = self.status_sub.handle.take_message(String, False)
            if r is None:
                return
            self._on_status(r[0])

    def me(self):
        """This node's status as a Peer (what the barrier sees of it before it is published)."""
        g = self.graph
        return g.Peer(nonce=self.nonce, roles=self.roles, node=self.name, endpoints=self.endpoints,
                      pid=os.getpid(), state=self.state, seen_s=time.monotonic(),
                      peers=self.peer_nonces(), waiting_for=self.waiting_for,
                      sent=self.sent(), k=self.progress(), reads=tuple(self.subs), writes=tuple(self.pubs))

    def publish(self, force=False):
        now = time.monotonic()
        peers = self.peer_nonces()
        key = (self.state, self.waiting_for, peers)
        if force or key != self._last_sent or now - self._last_beat >= self.graph.BEAT_S:
            text = self.graph.status_text(self.nonce, self.roles, self.name, self.endpoints, self.state,
                                          peers=list(peers), waiting_for=self.waiting_for,
                                          sent=self.sent(), k=self.progress(), error=self.error,
                                          reads=list(self.subs), writes=list(self.pubs))
            self.status_pub.publish(String(data=text))
            self._last_sent, self._last_beat = key, now

    def set_state(self, state, waiting_for=""):
        if state == "running" and "plant" in self.roles and self.members is None:
            self.members = tuple(sorted({p.nonce for p in self.alive()} | {self.nonce}))
        self.state, self.waiting_for = state, waiting_for
        if state == "running" and "plant" in self.roles:
            self._running(self.nonce)
        self.publish(force=True)

    def fail(self, reason: str):
        if self.failure.done():
            return
        self.error = reason
        self.state = "error"
        self.node.get_logger().error(reason)
        self.publish(force=True)
        self.failure.set_result(reason)

    def tick(self):
        """Every 0.1 s: readiness while waiting, conflicts every half second, the heartbeat."""
        if self.failure.done() or self.state == "stopped":
            return
        now = time.monotonic()
        if self.state in ("waiting", "ready"):
            problems = self.graph.endpoint_problems(self.nonce, list(self.pubs), list(self.subs), self.alive(),
                                                    self.view)
            if problems:
                self.state, self.waiting_for = "waiting", "; ".join(problems)
            else:
                self.state, self.waiting_for = "ready", ""
        # the graph queries cost ~ms: twice a second while starting, every CHECK_RUNNING_S once running
        # (a second graph's nodes are caught at once from their statuses, see _on_status)
        every = self.graph.BEAT_S if self.state in ("waiting", "ready") else self.graph.CHECK_RUNNING_S
        if self.strict and now - self._last_check >= every:
            self._last_check = now
            if self._conflict():
                return
            # once running, writers that nodes which have not started announced are a newcomer's (it refuses
            # itself and publishes nothing meanwhile): they do not stop this graph
            explained = (self.graph.newcomer_writers(list(self.peers.by_nonce.values()), now) if self.bound else None)
            extra = self.graph.second_writers(list(self.subs), self.view, explained)
            self._extra_writers = self._extra_writers + 1 if extra else 0
            if extra and (not self.bound or self._extra_writers >= self.graph.SECOND_WRITER_CHECKS):
                self.fail(extra[0])
                return
        self.publish()

    def finish(self, timeout_s: float = ACK_TIMEOUT_S):
        """At shutdown: wait until every reader acknowledged what we sent, then publish the final counts."""
        deadline = time.monotonic() + timeout_s
        unacked = []
        for t, (pub, _, _) in self.pubs.items():
            left = max(0.0, deadline - time.monotonic())
            try:
                if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                    unacked.append(t)
            except Exception:     # the context is going away: nothing more to wait for
                unacked.append(t)
        if self.state != "error":
            self.state = "stopped"
        self.waiting_for = ("not acknowledged: " + ", ".join(unacked)) if unacked else ""
        try:
            self.publish(force=True)
            # the final counts are what tells the recorder its bag is complete: give a starved reader time
            # (two test suites on two cores: 2 s was not always enough)
            self.status_pub.wait_for_all_acked(Duration(seconds=STATUS_ACK_S))
        except Exception:
            pass
        return unacked


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.kind is float and (spec.lo is not None or spec.hi is not None):
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo if spec.lo is not None else -1e308),
                                                     to_value=float(spec.hi if spec.hi is not None else 1e308),
                                                     step=0.0)]
    elif spec.kind is int and (spec.lo is not None or spec.hi is not None):
        d.integer_range = [IntegerRange(from_value=int(spec.lo if spec.lo is not None else -2**63),
                                        to_value=int(spec.hi if spec.hi is not None else 2**63 - 1), step=1)]
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(c for c in spec.choices if c)
    return d


class PiezoNode(Node):
    """A node whose parameters come from a spec table; run-time changes reach ``self.core`` through the
    setters the table names (core.cores.apply_runtime)."""

    NODE = ""   # key in piezo_control.core.params.NODE_PARAMS

    def __init__(self, name: str | None = None, **kw):
        super().__init__(name or self.NODE, **kw)
        self.specs = {s.name: s for s in NODE_PARAMS[self.NODE]}
        self._started = False
        # Register validation first, then declare (ros2/demos set_parameters_callback.py): the
        # initial values from a params file go through the same checks as run-time changes.
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        declared = {}
        for s in self.specs.values():
            # FloatingPointRange is inclusive; open lower bounds (frequency > 0) are checked by the spec
            default = self.default_for(s, declared)
            declared[s.name] = self.declare_parameter(s.name, default, descriptor(s)).value
        self.p = {n: self.get_parameter(n).value for n in self.specs}
        for n, s in self.specs.items():
            self.p[n] = s.check(self.p[n])
        self.clock_mode = self.p["clock"]
        self.fs = self.p["sample_rate_hz"] if self.clock_mode == "sim" else self.p["wall_rate_hz"]
        self.core_params = dict(self.p, sample_rate_hz=self.fs)
        self.link = GraphLink(self, (self.NODE,), self.endpoint_node())
        self._held = []
        self.link.on_bound.append(self._release_held)
        self.exit_code = 0

    def endpoint_node(self) -> Node | None:
        """The node that holds this node's topic endpoints (None: itself)."""
        return None

    # --- parameters ----------------------------------------------------------------------
    def _changes(self, params) -> dict:
        """The parameters checked against the spec table (ValueError with the reason), without those
        whose value does not change."""
        changes = {}
        for prm in params:
            spec = self.specs.get(prm.name)
            if spec is None:
                raise ValueError(f"unknown parameter '{prm.name}'")
            changes[prm.name] = spec.check(prm.value)
        return {k: v for k, v in changes.items() if v != self.p.get(k)} if self._started else changes

    def _on_set(self, params) -> SetParametersResult:
        """Validate only (ros2/demos set_parameters_callback.py): the type and range from the spec table,
        then the core's own check through the same setter that will apply it (cores.apply_runtime)."""
        try:
            changes = self._changes(params)
            if self._started and changes:
                apply_runtime(self.NODE, getattr(self, "core", None), self.p, changes, dry_run=True)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        """Apply what _on_set accepted (between samples), then mirror the parameters it implies (setting
        ``mode`` sets ``controller`` and ``combine``)."""
        if not self._started:
            return
        changes = self._changes(params)
        if not changes:
            return
        implied = apply_runtime(self.NODE, getattr(self, "core", None), self.p, changes)
        self.p.update(implied)
        mirror = [Parameter(k, value=v) for k, v in implied.items()
                  if k not in changes and self.get_parameter(k).value != v]
        if mirror:
            self.set_parameters(mirror)

    def default_for(self, spec: ParamSpec, declared: dict):
        """Default of a parameter, possibly derived from those declared before it (e.g. a model file)."""
        return spec.default

    # --- topics ---------------------------------------------------------------------------
    def pub(self, topic: str) -> "Float64Out":
        out = Float64Out(self.create_publisher(Float64, topic, PUB_QOS))
        self.link.add_pub(topic, out.publisher, PUB_QOS, out)
        return out

    def sub(self, topic: str, cb):
        """A loop subscription whose messages wait until the node's own plant started (GraphLink.bound):
        a reading can arrive before the plant's 'running' status does, and another graph's must not be
        answered at all."""
        link, held = self.link, self._held

        def gated(raw):
            if link.bound:
                cb(raw)
            elif len(held) < HELD_MAX:
                held.append((cb, raw))
        s = self.create_subscription(Float64, topic, gated, LOOP_QOS, raw=True)
        self.link.add_sub(topic, s, LOOP_QOS)
        return s

    def _release_held(self):
        held, self._held[:] = list(self._held), []
        for cb, raw in held:
            cb(raw)

    # --- clock: wall ----------------------------------------------------------------------
    def start_wall_timer(self, callback, gate=None):
        """A fixed-rate wall timer whose skipped periods are counted (and reported at shutdown).

        Nothing is published before the graph runs: the timer calls ``callback`` only once ``gate``
        (default: the plant has announced that it started) is done, so the recorder sees every sample."""
        self.missed = MissedPeriodCounter(1.0 / self.fs)
        gate = self.link.plant_running if gate is None else gate

        def tick():
            if not gate.done():
                return
            if self.missed.tick():
                self.warn_throttled("missed", f"{self.missed.missed} timer periods missed so far")
            callback()

        self.create_timer(1.0 / self.fs, tick)

    def shutdown(self):
        """Called once before the node is destroyed; subclasses extend it (and call this first)."""
        missed = getattr(self, "missed", None)
        if missed is not None and missed.ticks:
            missed.stop()           # the launcher may have stopped it already, when its spin ended
            text = period_report(self.fs, missed.summary())
            (self.get_logger().warning if missed.missed else self.get_logger().info)(text)
        unacked = self.link.finish()
        if unacked:
            self.get_logger().warning(f"not acknowledged by every reader within {ACK_TIMEOUT_S:g} s: "
                                      + ", ".join(unacked))

    def warn_throttled(self, key: str, text: str, period_s: float = 1.0):
        now = time.monotonic()
        last = getattr(self, "_warned", {})
        if now - last.get(key, -1e9) >= period_s:
            last[key] = now
            self._warned = last
            self.get_logger().warning(text)


class MissedPeriodCounter:
    """clock: wall — counts timer periods that were skipped (the executor fell behind) and histograms the
    period error |dt - T| / T of every tick after the first SETTLE_S, so a run of any length keeps a
    fixed few kB (a list of every period grew by ~100 MB in ten minutes at 1 kHz)."""

    SETTLE_S = 1.0   # the summary leaves out the first second: DDS discovery and start-up run then
    # bins of the period error in percent: 0.05 % up to 100 %, then 1 % up to 10 000 %, then one overflow bin
    EDGES = [i * 0.05 for i in range(2000)] + [100.0 + i for i in range(9901)]

    def __init__(self, period_s: float):
        self.period = period_s
        self.first = None
        self.last = None
        self.missed = 0
        self.ticks = 0
        self.hist = [0] * len(self.EDGES)
        self.window = 0              # periods after SETTLE_S
        self.window_ratio = 0.0      # their sum of actual / nominal period
        self.max_err = 0.0
        self.trailing = 0            # periods due after the last tick, before stop()
        self.stopped = False

    def tick(self) -> int:
        now = time.perf_counter()
        missed = 0
        if self.last is not None:
            dt = now - self.last
            ratio = dt / self.period
            if now - self.first >= self.SETTLE_S:
                err = abs(ratio - 1.0) * 100.0
                self.hist[bisect.bisect_right(self.EDGES, err) - 1] += 1
                self.window += 1
                self.window_ratio += ratio
                if err > self.max_err:
                    self.max_err = err
            missed = max(0, int(round(ratio)) - 1)
            # an executor that fell behind may also run queued ticks back to back (dt ~ 0), so the
            # total is counted against the clock: periods elapsed minus callbacks run
            self.missed = max(0, int(round((now - self.first) / self.period)) - self.ticks)
        else:
            self.first = now
        self.last = now
        self.ticks += 1
        return missed

    def stop(self) -> None:
        """The timer stops now (idempotent: the first call counts): the periods that fell due after the
        last tick and never ran are missed too.  Without this a starved executor that ran no tick in a
        run's last second left that second out of the report (measured: 1120 ticks + 1054 missed of a 3 s
        run under four CPU-bound jobs on two cores)."""
        if self.stopped or self.last is None:
            return
        self.stopped = True
        now = time.perf_counter()
        self.trailing = max(0, int((now - self.last) / self.period))
        self.missed = max(self.missed, int((now - self.first) / self.period) + 1 - self.ticks)

    def _quantile(self, q: float) -> float:
        """Upper edge of the bin holding the q-quantile of the period error (percent)."""
        need = q * self.window
        acc = 0
        for i, c in enumerate(self.hist):
            acc += c
            if acc >= need and c:
                return min(self.EDGES[i + 1] if i + 1 < len(self.EDGES) else self.max_err, self.max_err)
        return self.max_err

    def summary(self) -> dict:
        """Period error (percent) at p50, p99 and max, and missed periods, after SETTLE_S."""
        # periods of the clock in the window minus callbacks run in it (see tick())
        missed = max(0, int(round(self.window_ratio)) - self.window) + self.trailing if self.window else 0
        return {"ticks": self.ticks, "missed_total": self.missed, "settle_s": self.SETTLE_S,
                "periods": self.window, "missed": missed,
                "p50_percent": self._quantile(0.50) if self.window else 0.0,
                "p99_percent": self._quantile(0.99) if self.window else 0.0, "max_percent": float(self.max_err)}


def period_report(rate_hz: float, st: dict) -> str:
    return (f"wall timer {rate_hz:g} Hz: {st['ticks']} periods ({st['missed_total']} missed); after the first "
            f"{st['settle_s']:g} s: {st['periods']} periods, {st['missed']} missed, period error p50 "
            f"{st['p50_percent']:.1f} %, p99 {st['p99_percent']:.1f} %, max {st['max_percent']:.1f} %")


def first_of(*futures) -> Future:
    """A future that completes as soon as any of ``futures`` does (its result: that future).

    An executor's spin_until_future_complete only returns when *its* future completes: under a
    continuous stream of callbacks the EventsExecutor (rclpy 7.1) does not honour its timeout, so a
    stop request has to complete the very future being spun on."""
    out = Future()

    def done(f):
        if not out.done():
            out.set_result(f)
    for f in futures:
        f.add_done_callback(done)
    return out


class Waker:
    """Brings an executor's spin back: every ``period_s`` and as soon as any of ``futures`` completes.

    Under a continuous stream of callbacks the EventsExecutor (rclpy 7.1) does not honour the timeout of
    spin_until_future_complete, and a timer of its own is queued behind the backlog of late 1 kHz timer
    callbacks (a 10-minute wall-clock run went on minutes past its duration; SIGINT was not seen until
    the run ended).  What it does honour at once is the completion of the future being spun on, so
    ``wait()`` spins on a future that a thread of this object (not the executor) and the watched
    futures complete.
    """

    def __init__(self, period_s: float, *futures):
        self._lock = threading.Lock()
        self.future = Future()
        for f in futures:
            self.watch(f)
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(period_s,), name="waker", daemon=True)
        self._thread.start()

    def _run(self, period_s):
        while not self._done.wait(period_s):
            self.poke()

    def watch(self, future):
        future.add_done_callback(lambda _: self.poke())

    def poke(self):
        with self._lock:
            f = self.future
        if not f.done():
            f.set_result(True)

    def wait(self, ex, timeout_s: float):
        with self._lock:
            if self.future.done():
                self.future = Future()
            f = self.future
        ex.spin_until_future_complete(f, timeout_sec=timeout_s)

    def destroy(self):
        self._done.set()
        self._thread.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.destroy()
        return False


def spin(nodes, stop=None):
    """Spin on the EventsExecutor (falls back to SingleThreadedExecutor) until ``stop`` or Ctrl-C.

    The EventsExecutor's spin() without a timeout busy-waits and ignores SIGINT (rclpy 7.1), so we
    spin in 0.1 s slices on ``stop`` itself (see first_of).
    """
    try:
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
    except ImportError:   # pragma: no cover
        ex = rclpy.executors.SingleThreadedExecutor()
    for n in nodes:
        ex.add_node(n)
    stop = stop or Future()
    try:
        while rclpy.ok() and not stop.done():
            ex.spin_until_future_complete(stop, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    except rclpy.executors.ExternalShutdownException:
        pass
    return ex


def install_stop_handlers():
    """SIGINT/SIGTERM end the spin loop instead of tearing the context down under us, so a node can
    finish its work (the recorder drains and closes its bag) before rclpy shuts down.  A second signal
    while shutting down is the user insisting: exit now (130)."""
    import signal
    stop = Future()

    def handler(signum, frame):
        if not stop.done():
            stop.set_result(signum)
        else:
            os._exit(130)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def run_node(cls, args=None):
    """main(): init, construct (one clear line and exit 1 on a bad config), spin, clean shutdown.

    Exit codes: 0 after a clean stop; 1 for a bad configuration or a conflict on the graph (a second
    graph on the domain); the node's own ``exit_code`` otherwise (the recorder's 3: bag incomplete)."""
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    node = None
    code = 0
    try:
        node = cls()
        spin([node], first_of(stop, node.link.failure))
        if node.link.failure.done():
            print(f"[{cls.NODE}] error: {node.link.failure.result()}", file=sys.stderr)
            code = 1
    except (ModelFileError, ValueError) as exc:
        print(f"[{cls.NODE}] error: {exc}", file=sys.stderr)
        code = 1
    except rclpy.exceptions.InvalidParameterValueException as exc:
        msg = str(exc).splitlines()[-1] if str(exc) else repr(exc)
        print(f"[{cls.NODE}] error: invalid parameter: {msg}", file=sys.stderr)
        code = 1
    except rclpy.exceptions.ParameterException as exc:
        print(f"[{cls.NODE}] error: {exc}", file=sys.stderr)
        code = 1
    finally:
        if node is not None:
            try:
                node.shutdown()
            except Exception as exc:   # report, but keep shutting down
                print(f"[{cls.NODE}] error during shutdown: {exc}", file=sys.stderr)
                code = code or 1
            code = code or node.exit_code
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
