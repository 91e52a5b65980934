"""Find the slow sine and the swept sine in a recording, and the samples past the hysteresis warm-up.

Local frequency: the input's crossings of its mid level ((min + max) / 2) are half a period apart, so
the interval between crossings j and j+1 has f_j = 1 / (2 (t_{j+1} - t_j)).  Samples whose local
frequency is at most ``slow_max_hz`` (default 5 Hz) are the slow sine (the rate-independent MPI is
fitted there, seed 000 §2.4 (2): a 1 Hz sine), the others the sweep (seed 000: 1-1000 Hz).  Of each
kind the longest contiguous run is used.  ``split_at_s`` overrides the detection: before it the slow
sine, from it on the sweep.

Warm-up: the hysteresis state at the start of a segment is not known (a real record does not start at
rest), but once the input has been to both ends of its range every operator with a threshold below
half the span has forgotten it.  Samples before that are not fitted.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Segment:
    start: int
    stop: int          # exclusive

    @property
    def n(self) -> int:
        return self.stop - self.start

    def mask(self, n: int) -> np.ndarray:
        m = np.zeros(n, dtype=bool)
        m[self.start:self.stop] = True
        return m


@dataclass
class Split:
    slow: Segment | None
    sweep: Segment | None
    slow_hz: float | None          # the slow sine's frequency (median local frequency)
    band_hz: tuple | None          # (lowest, highest) local frequency of the sweep
    local_hz: np.ndarray           # per-sample local frequency


def local_frequency(u: np.ndarray, fs: float) -> np.ndarray:
    u = np.asarray(u, dtype=float)
    mid = 0.5 * (float(u.min()) + float(u.max()))
    s = np.sign(u - mid)
    # carry the last non-zero sign over exact hits of the mid level
    nz = np.nonzero(s)[0]
    if nz.size == 0:
        return np.full(u.size, np.nan)
    idx = np.maximum.accumulate(np.where(s != 0, np.arange(u.size), nz[0]))
    s = s[idx]
    c = np.nonzero(np.diff(s) != 0)[0] + 1          # first sample after each crossing
    f = np.full(u.size, np.nan)
    if c.size < 2:
        return f
    fj = fs / (2.0 * np.diff(c))
    for j in range(c.size - 1):
        f[c[j]:c[j + 1]] = fj[j]
    f[:c[0]] = fj[0]
    f[c[-1]:] = fj[-1]
    return f


def _longest_run(m: np.ndarray) -> Segment | None:
    if not m.any():
        return None
    d = np.diff(np.concatenate([[0], m.astype(np.int8), [0]]))
    starts = np.nonzero(d == 1)[0]
    stops = np.nonzero(d == -1)[0]
    i = int(np.argmax(stops - starts))
    return Segment(int(starts[i]), int(stops[i]))


def split_record(u: np.ndarray, fs: float, slow_max_hz: float = 5.0, split_at_s: float | None = None) -> Split:
    f = local_frequency(u, fs)
    n = len(u)
    if split_at_s is not None:
        k = int(round(split_at_s * fs))
        slow = Segment(0, min(max(k, 0), n)) if k > 0 else None
        sweep = Segment(max(k, 0), n) if k < n else None
    else:
        if np.all(np.isnan(f)):
            return Split(None, None, None, None, f)
        slow = _longest_run(f <= slow_max_hz)
        sweep = _longest_run(f > slow_max_hz)
    slow_hz = None
    if slow is not None and slow.n > 0:
        fs_seg = f[slow.start:slow.stop]
        fs_seg = fs_seg[np.isfinite(fs_seg)]
        slow_hz = float(np.median(fs_seg)) if fs_seg.size else None
    band = None
    if sweep is not None and sweep.n > 0:
        fw = f[sweep.start:sweep.stop]
        fw = fw[np.isfinite(fw)]
        band = (float(fw.min()), float(fw.max())) if fw.size else None
    return Split(slow if slow and slow.n else None, sweep if sweep and sweep.n else None, slow_hz, band, f)


def settled_start(x: np.ndarray, tol: float = 0.02) -> int | None:
    """First index at which x has been within ``tol`` of the span of both its max and its min."""
    x = np.asarray(x, dtype=float)
    span = float(np.ptp(x))
    if span <= 0:
        return None
    hi = np.nonzero(x >= x.max() - tol * span)[0]
    lo = np.nonzero(x <= x.min() + tol * span)[0]
    return int(max(hi[0], lo[0]))
