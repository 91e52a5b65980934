"""What every node shares: parameters from piezo_control.params (descriptors + validation), the
Float64 fast path, QoS, and main() with one-line start-up errors.

Performance note: messages are std_msgs/Float64 on the wire, but the nodes publish pre-serialised CDR
bytes and subscribe with ``raw=True`` (both standard rclpy API).  That skips the Python message
objects and roughly halves the per-message cost, which is what limits the lock-step rate.
"""
from __future__ import annotations

import struct
import sys
import time

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from ..modelfile import ModelFileError
from ..params import NODE_PARAMS, ParamSpec

_F64 = struct.Struct("<d")
_CDR_LE = b"\x00\x01\x00\x00"

# Lock-step needs every sample delivered: reliable, deep enough that a slow reader never drops one.
# Publishers offer transient-local durability: a reader that matches a little late (a recorder on a
# loaded machine) still gets the first samples from the writer's history.  Loop subscriptions stay
# volatile, so they match any publisher (a hardware driver's default QoS included).
LOOP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# Depth 10 000: Fast DDS can only repair a sample a slow reader missed while it is still in the
# writer's history (a reader in another process that lagged 1 000 samples lost some; a reader's own
# queue holds at most 5 000, Fast DDS's default resource limit).
PUB_QOS = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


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
    callbacks, i.e. while the node (and so the handle) is alive."""

    __slots__ = ("publisher", "send")

    def __init__(self, publisher):
        self.publisher = publisher
        publish_raw, pack = publisher.handle.publish_raw, _F64.pack
        self.send = lambda x: publish_raw(_CDR_LE + pack(x))

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()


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
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    return d


class PiezoNode(Node):
    """A node whose parameters come from a spec table; subclasses implement ``apply_params``."""

    NODE = ""   # key in piezo_control.params.NODE_PARAMS

    def __init__(self, name: str | None = None, **kw):
        super().__init__(name or self.NODE, **kw)
        self.specs = {s.name: s for s in NODE_PARAMS[self.NODE]}
        self._started = False
        # Register validation first, then declare (ros2/demos set_parameters_callback.py): the
        # initial values from a params file go through the same checks as run-time changes.
        self.add_on_set_parameters_callback(self._on_set)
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

    # --- parameters ----------------------------------------------------------------------
    def _on_set(self, params) -> SetParametersResult:
        changes = {}
        for prm in params:
            spec = self.specs.get(prm.name)
            if spec is None:
                return SetParametersResult(successful=False, reason=f"unknown parameter '{prm.name}'")
            try:
                changes[prm.name] = spec.check(prm.value)
            except ValueError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if not self._started:
            return SetParametersResult(successful=True)
        try:
            self.apply_params(changes)        # must raise ValueError without changing anything
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.p.update(changes)
        return SetParametersResult(successful=True)

    def default_for(self, spec: ParamSpec, declared: dict):
        """Default of a parameter, possibly derived from those declared before it (e.g. a model file)."""
        return spec.default

    def apply_params(self, changes: dict) -> None:
        """Apply validated run-time changes to the core (between samples)."""

    # --- topics ---------------------------------------------------------------------------
    def pub(self, topic: str) -> "Float64Out":
        return Float64Out(self.create_publisher(Float64, topic, PUB_QOS))

    def sub(self, topic: str, cb):
        return self.create_subscription(Float64, topic, cb, LOOP_QOS, raw=True)

    # --- clock: wall ----------------------------------------------------------------------
    def start_wall_timer(self, callback):
        """A fixed-rate wall timer whose skipped periods are counted (and reported at shutdown)."""
        self.missed = MissedPeriodCounter(1.0 / self.fs)

        def tick():
            if self.missed.tick():
                self.warn_throttled("missed", f"{self.missed.missed} timer periods missed so far")
            callback()

        self.create_timer(1.0 / self.fs, tick)

    def shutdown(self):
        """Called once before the node is destroyed; subclasses extend it."""
        missed = getattr(self, "missed", None)
        if missed is not None and missed.ticks:
            text = period_report(self.fs, missed.summary())
            (self.get_logger().warning if missed.missed else self.get_logger().info)(text)

    def warn_throttled(self, key: str, text: str, period_s: float = 1.0):
        now = time.monotonic()
        last = getattr(self, "_warned", {})
        if now - last.get(key, -1e9) >= period_s:
            last[key] = now
            self._warned = last
            self.get_logger().warning(text)


class MissedPeriodCounter:
    """clock: wall — counts timer periods that were skipped (the executor fell behind) and keeps the
    period error |dt - T| / T of every tick for the summary."""

    SETTLE_S = 1.0   # the summary leaves out the first second: DDS discovery and start-up run then

    def __init__(self, period_s: float):
        self.period = period_s
        self.first = None
        self.last = None
        self.missed = 0
        self.ticks = 0
        self.periods = []     # (time since the first tick, actual / nominal period) of each tick

    def tick(self) -> int:
        now = time.perf_counter()
        missed = 0
        if self.last is not None:
            dt = now - self.last
            self.periods.append((now - self.first, dt / self.period))
            if len(self.periods) > 200000:
                del self.periods[:100000]
            missed = max(0, int(round(dt / self.period)) - 1)
            # an executor that fell behind may also run queued ticks back to back (dt ~ 0), so the
            # total is counted against the clock: periods elapsed minus callbacks run
            self.missed = max(0, int(round((now - self.first) / self.period)) - self.ticks)
        else:
            self.first = now
        self.last = now
        self.ticks += 1
        return missed

    def summary(self, settle_s: float | None = None) -> dict:
        """Period error (percent) at p50, p99 and max, and missed periods, after ``settle_s``."""
        import numpy as np
        settle = self.SETTLE_S if settle_s is None else settle_s
        p = np.asarray(self.periods, dtype=float).reshape(-1, 2)
        window = p[p[:, 0] >= settle]
        steady = window[:, 1]
        err = np.abs(steady - 1.0) * 100.0 if steady.size else np.zeros(1)
        # periods of the clock in the window minus callbacks run in it (see tick())
        missed = max(0, int(round(steady.sum())) - steady.size) if steady.size else 0
        return {"ticks": self.ticks, "missed_total": self.missed, "settle_s": settle, "periods": int(steady.size),
                "missed": missed, "p50_percent": float(np.percentile(err, 50)),
                "p99_percent": float(np.percentile(err, 99)), "max_percent": float(err.max())}


def period_report(rate_hz: float, st: dict) -> str:
    return (f"wall timer {rate_hz:g} Hz: {st['ticks']} periods ({st['missed_total']} missed); after the first "
            f"{st['settle_s']:g} s: {st['periods']} periods, {st['missed']} missed, period error p50 "
            f"{st['p50_percent']:.1f} %, p99 {st['p99_percent']:.1f} %, max {st['max_percent']:.1f} %")


def spin(nodes, stop=None):
    """Spin on the EventsExecutor (falls back to SingleThreadedExecutor) until ``stop`` or Ctrl-C.

    The EventsExecutor's spin() without a timeout busy-waits and ignores SIGINT (rclpy 7.1), so we
    spin in 0.1 s slices.
    """
    from rclpy.task import Future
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
    finish its work (the recorder drains and closes its bag) before rclpy shuts down."""
    import signal
    from rclpy.task import Future
    stop = Future()

    def handler(signum, frame):
        if not stop.done():
            stop.set_result(signum)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def run_node(cls, args=None):
    """main(): init, construct (one clear line and exit 1 on a bad config), spin, clean shutdown."""
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    node = None
    code = 0
    try:
        node = cls()
        spin([node], stop)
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
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code
