"""The initial hysteresis state of a recording, estimated by a documented pre-history (issue 11).

A recording rarely starts from the virgin state: the stage was driven before it.  The state of a
rate-independent hysteresis (the play operators of Eqs. 3-5) at the first sample is a function of the
input's past extrema only, so it can be written as a short input *before* the record.  This module
proposes such pre-histories and picks the one whose simulation fits the first samples best; the
diagnosis (``tools.diagnose.engine``), ``piezo-sim predict`` and ``piezo-identify``'s own check all use it.

Candidates (each but the first ``3 L`` samples, ``L`` = ``ramp_s`` x fs), from the rest input ``u_rest``
to the record's first input ``u0``:

* ``rest``: nothing prepended (the model starts at rest and the record's first input is applied at once:
  what a simulation from rest does);
* ``virgin``: a ramp u_rest -> u0 (the hysteresis state of a run from rest, the dynamics settled);
* ``down from a``: u_rest -> a, hold, a -> u0, for a on an 8-point grid of the input range above u0
  (the input came down to u0 from a maximum a: operators with r < (a - u0)/2 sit on a falling branch);
* ``up from b after a full excursion``: u_rest -> u_top -> b -> u0, for b on the grid below u0.

The model is simulated after each candidate over the record's rows (at most ``max_rows`` of them, and at
least until the input has been near both ends of its range), and the candidate with the lowest residual
sum of squares (a constant offset removed) is chosen.  Not only the first rows: an operator whose
threshold exceeds half the record's excursion never forgets its start, so the initial state shows in
every later sample (choosing on the first 0.1 s of a 10 Hz sine from 5 V picked a wrong maximum and
raised the prediction error by half).  The first
candidate is always ``rest`` (it wins ties), so a record simulated from rest keeps exactly what it had
unless another candidate fits better.  numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class Prehistory:
    """The chosen pre-history: its label, the input samples to prepend, and the evidence."""

    label: str
    prefix: np.ndarray
    rss: float
    rss_rest: float
    rows: int
    candidates: int
    table: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"estimated": True, "prehistory": self.label, "samples": int(len(self.prefix)), "evaluated_rows": self.rows,
                "rss_um2": self.rss, "rss_rest_um2": self.rss_rest, "candidates": self.candidates}


def candidates(u0: float, u_rest: float, u_top: float, fs: float, ramp_s: float = 0.05, grid: int = 8) -> list:
    """The candidate pre-histories ``[(label, prefix)]`` (see the module docstring)."""
    L = max(10, int(round(ramp_s * fs)))

    def ramp(x, y):
        return np.linspace(x, y, L + 1)[1:]

    out = [("rest", np.zeros(0))]
    if u0 != u_rest:
        out.append(("virgin", np.linspace(u_rest, u0, 3 * L + 1)[1:]))
    span = float(u_top - u_rest)
    if not (np.isfinite(span) and span > 0):
        return out
    for a in np.linspace(u_rest, u_top, grid + 2)[1:-1]:
        if a > u0 + 0.02 * span:
            out.append((f"down from {a:.3g} V", np.concatenate([ramp(u_rest, a), np.full(L, a), ramp(a, u0)])))
    for b in np.linspace(u_rest, u_top, grid + 2)[1:-1]:
        if b < u0 - 0.02 * span:
            out.append((f"up from {b:.3g} V after a full excursion",
                        np.concatenate([ramp(u_rest, u_top), ramp(u_top, b), ramp(b, u0)])))
    return out


def evaluation_rows(u: np.ndarray, fs: float, start: int = 0, stop: int | None = None, max_rows: int = 100000) -> int:
    """The rows the choice is made on end here: ``stop`` (default the record's end), but at most
    ``max_rows`` after ``start`` unless the input reaches both ends of its range (within 10 %) only later."""
    u = np.asarray(u, dtype=float)
    stop = len(u) if stop is None else int(stop)
    span = float(np.ptp(u))
    hi = np.nonzero(u >= u.max() - 0.1 * span)[0]
    lo = np.nonzero(u <= u.min() + 0.1 * span)[0]
    k_w = int(max(hi[0], lo[0])) + int(0.02 * fs) if hi.size and lo.size else stop
    return int(min(stop, max(start + int(max_rows), k_w)))


def estimate(simulate: Callable[[np.ndarray, int], np.ndarray], u: np.ndarray, d: np.ndarray, fs: float,
             u_rest: float, u_top: float, start: int = 0, stop: int | None = None, ramp_s: float = 0.05,
             max_rows: int = 100000) -> Prehistory:
    """Choose the pre-history whose simulation fits the record's first rows best.

    Parameters
    ----------
    simulate : callable
        ``simulate(u_ext, n)`` -> the model's output (recording convention, offset not added) for the
        input ``u_ext`` (prefix + record), its first ``n`` samples.
    u, d : ndarray
        The record's input and output.
    fs : float
        Sample rate [Hz].
    u_rest, u_top : float
        The model's rest input and the top of its input range.
    start, stop : int
        Rows of the record the fit may use (default all); the evaluation ends at ``evaluation_rows``.
    max_rows : int
        See ``evaluation_rows``.
    ramp_s : float
        Length of a candidate's ramps.

    Returns
    -------
    Prehistory
    """
    u = np.asarray(u, dtype=float)
    d = np.asarray(d, dtype=float)
    u0 = float(np.clip(u[0], u_rest, u_top))
    cands = candidates(u0, u_rest, u_top, fs, ramp_s)
    n_eval = evaluation_rows(u, fs, start, stop, max_rows)
    rss = []
    for _, pre in cands:
        y = np.asarray(simulate(np.concatenate([pre, u]), len(pre) + n_eval))[len(pre):]
        e = d[start:n_eval] - y[start:n_eval]
        rss.append(float(np.sum((e - e.mean()) ** 2)) if np.all(np.isfinite(e)) else np.inf)
    i = int(np.argmin(rss))
    return Prehistory(cands[i][0], cands[i][1], rss[i], rss[0], n_eval - start, len(cands),
                      {lab: r for (lab, _), r in zip(cands, rss)})


__all__ = ["Prehistory", "candidates", "evaluation_rows", "estimate"]
