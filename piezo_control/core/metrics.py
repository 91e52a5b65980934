"""Tracking and hysteresis-compensation metrics (pure numpy, no rclpy).

All take the desired trajectory ``ref`` (y_d, µm) and the measured displacement ``meas`` (y, µm),
sample by sample; the tracking error is e = y_d - y.

* RMSE = sqrt(mean e²), MAE = mean |e|: seed 000 Table 3 (and seed 004 Eq. 11 for RMSE).  ``rms(e)`` is
  the same root mean square of a residual or error sequence that is already formed (fits, diagnosis).
* MAXE = max |e|: seed 004 Eq. 11.
* RE = sqrt(Σ e² / Σ y_d²) × 100 %: seed 004 Eq. 11, the error relative to the root-mean-square of
  the *desired* trajectory (the paper's d(k) is the desired trajectory, y_a(k) the actual output).
* M_RE = max |e| / (max y_d - min y_d) × 100 %: seed 001 Eq. 15.  The paper writes Eq. 15 for model
  validation (v measured, v̂ model, divided by the range of v) and applies it to tracking in Table 3
  (as a fraction); for tracking we divide by the range of the desired trajectory (noise-free and the
  same for every controller) and report percent.
* Hysteresis width: seed 000 Table 4 / Fig. 12, see :func:`hysteresis_width`.
"""
from __future__ import annotations

import numpy as np

__all__ = ["tracking_metrics", "hysteresis_width", "hysteresis_width_profile",
           "rms", "rmse", "mae", "maxe", "relative_error", "max_relative_error"]

_SQRT2 = np.sqrt(2.0)


def _pair(ref, meas):
    ref = np.asarray(ref, dtype=float).ravel()
    meas = np.asarray(meas, dtype=float).ravel()
    if ref.shape != meas.shape or ref.size == 0:
        raise ValueError("reference and displacement must be non-empty and of equal length")
    return ref, meas


def rms(e) -> float:
    """Root mean square sqrt(Σ e²/N) of an error or residual sequence e: the RMSE when e = y_d - y.

    Unlike ``rmse`` it takes the error itself and does not check it: an empty e gives NaN (numpy's
    warning), as the fits and the diagnosis computed it inline before.
    """
    return float(np.sqrt(np.mean(np.asarray(e, dtype=float) ** 2)))


def rmse(ref, meas) -> float:
    """Root-mean-square error sqrt(Σ e²/N) (seed 000 Table 3; seed 004 Eq. 11)."""
    ref, meas = _pair(ref, meas)
    return rms(ref - meas)


def mae(ref, meas) -> float:
    """Mean absolute error Σ|e|/N (seed 000 Table 3)."""
    ref, meas = _pair(ref, meas)
    return float(np.mean(np.abs(ref - meas)))


def maxe(ref, meas) -> float:
    """Maximum error max_k |e(k)| (seed 004 Eq. 11)."""
    ref, meas = _pair(ref, meas)
    return float(np.max(np.abs(ref - meas)))


def relative_error(ref, meas) -> float:
    """RE = sqrt(Σ e(k)² / Σ y_d(k)²) × 100 % (seed 004 Eq. 11); NaN when y_d is all zero."""
    ref, meas = _pair(ref, meas)
    den = float(np.sum(ref**2))
    return float(100.0 * np.sqrt(np.sum((ref - meas) ** 2) / den)) if den > 0 else float("nan")


def max_relative_error(ref, meas) -> float:
    """M_RE = max|e| / (max y_d - min y_d) × 100 % (seed 001 Eq. 15); NaN for a constant y_d."""
    ref, meas = _pair(ref, meas)
    span = float(np.ptp(ref))
    return float(100.0 * np.max(np.abs(ref - meas)) / span) if span > 0 else float("nan")


def benchmark_rmse(y_true, y_pred, n_init: int = 100, time_axis: int = 0) -> tuple[float, np.ndarray]:
    """nonlinearbenchmark.org's figure for arrays of (samples, outputs, realisations, periods) (the CubeSpec
    fine steering mirror): each channel's RMSE over time after the first ``n_init`` samples (which a model
    may use to initialise its state), ``nonlinear_benchmarks.error_metrics.RMSE``, averaged over
    realisations and periods per output, then over the outputs.  Returns (the figure, per-output RMSE), in
    the arrays' unit."""
    a = np.moveaxis(np.asarray(y_true, dtype=float), time_axis, 0)
    b = np.moveaxis(np.asarray(y_pred, dtype=float), time_axis, 0)
    if a.shape != b.shape:
        raise ValueError(f"y_true and y_pred must have one shape, got {a.shape} and {b.shape}")
    if not 0 <= n_init < a.shape[0]:
        raise ValueError(f"n_init must be 0..{a.shape[0] - 1} (got {n_init})")
    per = np.sqrt(np.mean((b[n_init:] - a[n_init:]) ** 2, axis=0))        # (outputs, ...)
    per_out = per.reshape(per.shape[0], -1).mean(axis=1) if per.ndim > 1 else np.atleast_1d(per)
    return float(per_out.mean()), per_out


def tracking_metrics(ref, meas, *, hysteresis: bool = True) -> dict:
    """All metrics of one stretch of samples, as a JSON-ready dict (NaN where undefined).

    Keys: rmse_um, mae_um, maxe_um, re_percent, mre_percent, samples and, with ``hysteresis``,
    hysteresis_width_um and hysteresis_width_percent (of the desired trajectory's range).
    """
    ref, meas = _pair(ref, meas)
    out = {
        "rmse_um": rmse(ref, meas),
        "mae_um": mae(ref, meas),
        "maxe_um": maxe(ref, meas),
        "re_percent": relative_error(ref, meas),
        "mre_percent": max_relative_error(ref, meas),
        "samples": int(ref.size),
    }
    if hysteresis:
        w = hysteresis_width(ref, meas)
        span = float(np.ptp(ref))
        out["hysteresis_width_um"] = w
        out["hysteresis_width_percent"] = float(100.0 * w / span) if span > 0 else float("nan")
    return out


# ---------------------------------------------------------------------------------------------
# Hysteresis width (seed 000, Table 4 and Fig. 12)
# ---------------------------------------------------------------------------------------------

def _turning_points(x: np.ndarray, threshold: float) -> tuple[list[int], int]:
    """Indices of the alternating extremes of ``x`` (zig-zag with a reversal threshold).

    A reversal counts only once ``x`` has come back from its running extreme by more than
    ``threshold``, so sensor noise does not split a branch.  Returns (turns, direction after the
    last turn: +1 rising, -1 falling, 0 when x never moved by more than the threshold).
    """
    turns: list[int] = []
    hi = lo = 0
    direction = 0
    ext = 0
    for k in range(1, len(x)):
        v = x[k]
        if direction == 0:
            if v > x[hi]:
                hi = k
            if v < x[lo]:
                lo = k
            if x[hi] - x[lo] > threshold:
                direction = 1 if hi > lo else -1
                turns.append(lo if direction == 1 else hi)
                ext = hi if direction == 1 else lo
        elif direction == 1:
            if v > x[ext]:
                ext = k
            elif x[ext] - v > threshold:
                turns.append(ext)
                direction, ext = -1, k
        else:
            if v < x[ext]:
                ext = k
            elif v - x[ext] > threshold:
                turns.append(ext)
                direction, ext = 1, k
    return turns, direction


def _segment_directions(s: np.ndarray, threshold: float) -> np.ndarray:
    """+1/-1 for each segment (k, k+1): whether it belongs to a rising or a falling branch."""
    n = len(s) - 1
    turns, last = _turning_points(s, threshold)
    if not turns:
        return np.zeros(n, dtype=np.int8)
    d = np.empty(n, dtype=np.int8)
    m = len(turns)
    # after turns[i] the direction is last * (-1)**(m-1-i); before turns[0] it is the opposite
    first = last * (-1) ** (m - 1)
    d[:turns[0]] = -first
    bounds = turns + [n]
    for i in range(m):
        d[bounds[i]:bounds[i + 1]] = first * (-1) ** i
    return d


def hysteresis_width_profile(ref, meas, levels: int = 200, reversal_fraction: float = 0.02):
    """Width of the desired–actual curve perpendicular to the 45° line, level by level.

    Rotates (y_d, y) by 45°: s = (y_d + y)/√2 runs along the 45° line, n = (y - y_d)/√2 is the
    signed distance from it.  The curve is split into rising and falling branches by the direction
    of travel along the line (s; a reversal needs a return of ``reversal_fraction`` of s's range so
    noise cannot split a branch).  At each of ``levels`` equally spaced values of s (cell centres
    of s's range), every crossing of that level is found by linear interpolation between samples,
    the crossings' n are averaged per branch (over all cycles in the data) and the width there is
    mean n(falling) - mean n(rising), i.e. the distance between the branches perpendicular to the
    line.  Positive when the output lags (the rising branch lies below the 45° line).

    Returns (levels_s, widths) in µm; widths are NaN at levels crossed by one branch only.
    """
    ref, meas = _pair(ref, meas)
    s = (ref + meas) / _SQRT2
    n = (meas - ref) / _SQRT2
    nan = np.full(levels, np.nan)
    lo, hi = float(np.min(s)), float(np.max(s))
    if len(s) < 3 or not hi > lo or not np.all(np.isfinite(s)):
        return np.linspace(lo, hi, levels), nan
    grid = lo + (hi - lo) * (np.arange(levels) + 0.5) / levels
    direction = _segment_directions(s, reversal_fraction * (hi - lo))
    s0, s1 = s[:-1], s[1:]
    smin, smax = np.minimum(s0, s1), np.maximum(s0, s1)
    # levels L with smin <= L < smax are crossed by segment k (each crossing counted once)
    first = np.searchsorted(grid, smin, side="left")
    count = np.searchsorted(grid, smax, side="left") - first
    count[direction == 0] = 0
    seg = np.repeat(np.arange(len(s0)), count)
    lvl = np.repeat(first - np.cumsum(count) + count, count) + np.arange(seg.size)
    ds = s1[seg] - s0[seg]
    frac = (grid[lvl] - s0[seg]) / np.where(ds == 0, 1.0, ds)
    nx = n[seg] + frac * (n[seg + 1] - n[seg])
    rising = direction[seg] > 0
    sums, cnts = [], []
    for mask in (rising, ~rising):
        sums.append(np.bincount(lvl[mask], weights=nx[mask], minlength=levels))
        cnts.append(np.bincount(lvl[mask], minlength=levels))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_up = sums[0] / cnts[0]
        mean_down = sums[1] / cnts[1]
    widths = np.where((cnts[0] > 0) & (cnts[1] > 0), mean_down - mean_up, np.nan)
    return grid, widths


def hysteresis_width(ref, meas, levels: int = 200, reversal_fraction: float = 0.02) -> float:
    """Hysteresis width of the closed loop (seed 000 Table 4, µm).

    Seed 000 (Sec. 4, Fig. 12a3, Table 4): "the width of the input–output curve perpendicular to the
    45° line is defined as the hysteresis width", reported in µm; it goes to zero when the hysteresis
    is compensated.  Here: the largest distance, perpendicular to the 45° line, between the rising
    and falling branches of the desired–actual (y_d, y) curve, over the levels along the line (see
    :func:`hysteresis_width_profile`; the absolute value of the signed width).  A pure gain or offset
    error (a straight line through the data) has zero width.  For y_d = A sin θ,
    y = A sin(θ - φ) it is 2√2 A sin(φ/2).  NaN when the curve has no loop (no reversal).
    """
    _, w = hysteresis_width_profile(ref, meas, levels, reversal_fraction)
    if not np.any(np.isfinite(w)):
        return float("nan")
    return float(np.nanmax(np.abs(w)))
