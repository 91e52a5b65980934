"""Loading, aligning and segmenting a run for piezo-analyze (no rclpy, no matplotlib).

``load_run`` reads the reference, measured, command and mode topics from a bag (ours or any
rosbag2 MCAP with std_msgs/msg/Float64 topics) and puts them on one time base: the measured
topic's timestamps.  When a topic has exactly the measured topic's timestamps (our bags: every
topic stamped k/fs) its samples are taken one for one; otherwise each measured sample gets the
topic's latest sample at or before its timestamp (zero-order hold, the value in effect when the
measurement was taken), and measured samples before the first reference sample are dropped.
``compute`` gives the metrics of the whole run and of each controller-mode segment.

Units: the bag's metadata names them (``piezo.units``, written by the recorder and ``piezo-sim run``
from the model file); a bag that names none is read as V and µm, and ``units.source`` says so.  The
``*_um`` metrics are in µm whatever the bag's length unit (a bag in mm gives 1000x its numbers); for an
output that is not a length (an angle) they are in the bag's own unit and ``units.metrics_in`` says so.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from piezo_control.core.modelfile import LENGTH_UM, metrics_unit
from piezo_control.tools.bag import FLOAT64, BagError, bag_info, bag_units, read_bag
from piezo_control.core.feedback import describe_mode_code
from piezo_control.core.metrics import tracking_metrics

DEFAULT_TOPICS = {
    "reference": "/piezo/reference",
    "measured": "/piezo/displacement",
    "command": "/piezo/u",
    "mode": "/piezo/mode",
}
OPTION_OF = {"reference": "--reference", "measured": "--measured", "command": "--command",
             "mode": "--mode-topic"}


class AnalysisError(Exception):
    """The run cannot be analysed; the message is one line."""


@dataclass
class Run:
    bag: str
    topics: dict                     # role -> topic name (None for absent optional topics)
    t: np.ndarray                    # s, from the first analysed sample
    t0_ns: int                       # timestamp of the first analysed sample
    ref: np.ndarray                  # the bag's output unit (units["output"])
    meas: np.ndarray                 # the bag's output unit
    u: np.ndarray | None             # the bag's input unit (None without a command topic)
    mode: np.ndarray | None          # mode codes (NaN before the first mode message)
    sample_rate_hz: float | None     # estimated from the measured topic's timestamps
    alignment: dict = field(default_factory=dict)   # role -> "index" | "previous-sample"
    notes: list = field(default_factory=list)
    units: dict = field(default_factory=lambda: bag_units(None))   # input, output, source (bag_units)

    @property
    def um_per_unit(self) -> float:
        """µm per unit of the output (1 where the output is not a length: metrics stay in its unit)."""
        return LENGTH_UM.get(self.units["output"], 1.0)

    def __len__(self):
        return len(self.ref)


@dataclass(frozen=True)
class Segment:
    start: int          # first sample of the segment
    end: int            # one past its last sample
    eval_start: int     # first sample that enters the metrics (after the settling skip)
    mode: str
    mode_code: int | None


def _align(base_t: np.ndarray, t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, str]:
    if len(t) == len(base_t) and np.array_equal(t, base_t):
        return v, "index"
    idx = np.searchsorted(t, base_t, side="right") - 1
    out = v[np.clip(idx, 0, None)].astype(float)
    out[idx < 0] = np.nan
    return out, "previous-sample"


def load_run(bag, reference=DEFAULT_TOPICS["reference"], measured=DEFAULT_TOPICS["measured"],
             command: str | None = DEFAULT_TOPICS["command"],
             mode: str | None = DEFAULT_TOPICS["mode"]) -> Run:
    """Read and align one run; BagError for unreadable bags, AnalysisError for unusable contents."""
    data = read_bag(bag)  # every Float64 topic; raises BagError for missing/truncated/corrupt bags
    names = {"reference": reference, "measured": measured, "command": command, "mode": mode}
    for role in ("reference", "measured"):
        topic = names[role]
        if topic not in data:
            _missing(bag, topic, role, data)
        if len(data[topic]) == 0:
            raise AnalysisError(f"{bag}: topic {topic} has no messages")
    notes = []
    for role in ("command", "mode"):
        topic = names[role]
        if topic is not None and (topic not in data or len(data[topic]) == 0):
            notes.append(f"no {role} topic {topic} in the bag")
            names[role] = None
    m = data[measured]
    base_t = m.t_ns
    ref, how_ref = _align(base_t, data[reference].t_ns, data[reference].values)
    ok = np.ones(len(base_t), dtype=bool)  # drop only the samples before the first reference
    if how_ref != "index":
        ok = np.searchsorted(data[reference].t_ns, base_t, side="right") > 0
        if not ok.any():
            raise AnalysisError(f"{bag}: every {measured} sample is older than the first "
                                f"{reference} sample; nothing to compare")
    alignment = {"reference": how_ref, "measured": "index"}
    series = {}
    for role in ("command", "mode"):
        topic = names[role]
        if topic is not None:
            series[role], alignment[role] = _align(base_t, data[topic].t_ns, data[topic].values)
            series[role] = series[role][ok]
    base_t = base_t[ok]
    fs = None
    if len(base_t) > 1:
        dt = np.diff(base_t)
        dt = dt[dt > 0]
        if dt.size:
            fs = 1e9 / float(np.median(dt))
    if fs is None:
        notes.append("timestamps do not advance: times are sample numbers, spectrum per sample")
    t = (base_t - base_t[0]) * 1e-9 if fs is not None else np.arange(len(base_t), dtype=float)
    try:
        units = bag_units(bag_info(bag).get("custom_data"))
    except BagError:            # a bag without metadata.yaml (bare .mcap, a recovered one): the defaults
        units = bag_units(None)
    return Run(bag=str(bag), topics=names, t=t, t0_ns=int(base_t[0]), ref=ref[ok].astype(float),
               meas=m.values[ok].astype(float), u=series.get("command"), mode=series.get("mode"),
               sample_rate_hz=fs, alignment=alignment, notes=notes, units=units)


def _missing(bag, topic, role, data):
    f64 = ", ".join(sorted(data)) or "none"
    try:
        read_bag(bag, [topic])
    except BagError:
        raise AnalysisError(f"{bag}: no topic {topic} (the {role} topic; choose another with "
                            f"{OPTION_OF[role]}; Float64 topics in the bag: {f64})") from None
    raise AnalysisError(f"{bag}: topic {topic} is not {FLOAT64} (the {role} topic; choose another "
                        f"with {OPTION_OF[role]}; Float64 topics in the bag: {f64})")


def mode_name(code) -> tuple[str, int | None]:
    if code is None or not math.isfinite(code):
        return "unknown", None
    c = int(round(code))
    return describe_mode_code(c), c


def segments(mode: np.ndarray | None, n: int | None = None,
             skip_fraction: float = 0.1) -> list[Segment]:
    """Runs of equal mode code (NaN counts as one 'unknown' code); one 'run' segment without modes.

    The first ``skip_fraction`` of each segment (the switching transient) is left out of its
    metrics: ``eval_start = start + floor(skip_fraction * length)``.
    """
    if mode is None or len(mode) == 0:
        if not n:
            return []
        return [Segment(0, n, int(skip_fraction * n), "run", None)]
    codes = np.where(np.isfinite(mode), np.round(mode), -1e9)
    edges = [0] + list(np.nonzero(np.diff(codes))[0] + 1) + [len(codes)]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        name, code = mode_name(mode[a])
        out.append(Segment(a, b, a + int(skip_fraction * (b - a)), name, code))
    return out


def _clean(x):
    """NaN/inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def compute(run: Run, skip_fraction: float = 0.1) -> tuple[dict, list[Segment]]:
    """The metrics.json document (without the figure list) and the segments."""
    if not 0 <= skip_fraction < 1:
        raise AnalysisError(f"skip fraction must be in [0, 1), got {skip_fraction}")
    segs = segments(run.mode, len(run), skip_fraction)
    t = run.t
    k = run.um_per_unit
    ref, meas = run.ref * k, run.meas * k          # the *_um metrics in µm (module docstring)
    metrics_in = metrics_unit(run.units["output"])
    doc = {
        "bag": run.bag,
        "topics": run.topics,
        "alignment": run.alignment,
        "sample_rate_hz": run.sample_rate_hz,
        "samples": len(run),
        "start_time_ns": run.t0_ns,
        "duration_s": float(t[-1] - t[0]) if run.sample_rate_hz else None,
        "skip_fraction": skip_fraction,
        "units": dict(run.units, metrics_in=metrics_in),
        "error_definition": f"e = reference - measured ({metrics_in})",
        "overall": tracking_metrics(ref, meas),
        "segments": [],
        "notes": list(run.notes),
    }
    for s in segs:
        m = {"mode": s.mode, "mode_code": s.mode_code,
             "start_sample": s.start, "end_sample": s.end, "evaluated_from_sample": s.eval_start,
             "start_s": float(t[s.start]), "end_s": float(t[s.end - 1]),
             "evaluated_from_s": float(t[s.eval_start])}
        m.update(tracking_metrics(ref[s.eval_start:s.end], meas[s.eval_start:s.end]))
        doc["segments"].append(m)
    return _clean(doc), segs


def welch(x, fs: float = 1.0, nperseg: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density (scipy.signal.welch: Hann window, 50 % overlap, segment mean
    removed, density scaling), with nperseg shortened for short records."""
    from scipy.signal import welch as scipy_welch     # lazy: scipy (~1 s to import), only the spectrum figure needs it
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        raise ValueError("welch needs at least 2 samples")
    return scipy_welch(x, fs, nperseg=int(min(nperseg, len(x))))
