"""Identification of seed 003's Hammerstein model: Bouc–Wen (Eq. 1) by differential evolution, then the
linear part (Eq. 3) from a sweep by least squares.

Bouc–Wen (§2.1, Algorithm 1).  The paper minimises ``F = 1/2 sum [y(t) - y_b(t)]`` over Θ = [d, a, b, c]
with a two-population differential evolution.  As printed F has no square (it would be minimised by
making y_b large, not close): we minimise the sum of squares.  The two-population exchange is an
option the paper argues for against local minima; here d enters y_b = d V - H linearly, so it is solved
in closed form for every (a, b, c) (variable projection) and ``scipy.optimize.differential_evolution``
(seeded, ``vectorized``: the whole population is integrated at once by ``bouc_wen.advance``) searches
the three others; on the records tested it finds the same minimum from every seed (a test), so the
exchange has not earned its place.

Units: the fit is in the record's units (V in, µm out).  Scaling Eq. 1's input by k leaves its loop as
it is with the parameters scaled too: with V_bw = k V, d_V = k d and (a, b, c)_V = k (a, b, c);
``in_paper_units`` gives the parameters for a declared k (seed 003's stage: 0.3 µm-equivalent per volt).

Linear part (§2.2): with the identified Bouc–Wen's output w for the sweep's input, a second order
``k / (1 + b1 s + b2 s^2)`` from w to the measured y (``linear_fit.fit_second_order``, output error, the
gain free): a 1–100 Hz sweep below a 633 Hz mode determines the gain and b1 = 2 zeta / wn (its report
says so), which is what the response up to 100 Hz depends on.
"""
from __future__ import annotations

import time

import numpy as np
from scipy import signal
from scipy.optimize import differential_evolution

from piezo_control.core.models.bouc_wen import BoucWen, BoucWenParams, advance
from piezo_control.tools.identification.linear_fit import fit_second_order

MAX_ROWS = 4000              # quasi-static rows kept for the Bouc-Wen fit (exact steps: decimation is free)

#: search ranges of (a, b, c) in numbers that do not depend on the record's units: a over the record's
#: gain ptp(y) / ptp(v) (dH/dV at H = 0 is a), b and c times the input's span ptp(v) (how many times
#: over the span H approaches its saturation |a| / (b -+ c)).  Seed 003's printed model: a -0.47,
#: b 36.7, c -7.5 in these numbers.
DEFAULT_BOUNDS = {"a": (-3.0, 3.0), "b": (0.01, 200.0), "c": (-200.0, 200.0)}


def _h_rows(v: np.ndarray, a, b, c) -> np.ndarray:
    """H of Eq. 1 for S parameter rows (a, b, c each (S,)) over one input record v (T,): (T, S)."""
    H = np.zeros_like(a)
    out = np.empty((v.size, a.size))
    prev = 0.0
    for k, x in enumerate(v):
        H = advance(H, np.full_like(a, x - prev), a, b, c)
        out[k] = H
        prev = x
    return out


def _d_of(v, y, H):
    """The least-squares d for y = d v - H, per row: d = v.(y + H) / v.v."""
    return (v @ (y[:, None] + H)) / float(v @ v)


def _through(dynamics, x: np.ndarray) -> np.ndarray:
    """x (T,) or (T, S) through the known dynamics (a (b, a) discrete filter, along axis 0), or x."""
    if dynamics is None:
        return x
    return signal.lfilter(dynamics[0], dynamics[1], x, axis=0)


def fit_bouc_wen(v, y, seed: int = 0, bounds: dict | None = None, maxiter: int = 200, popsize: int = 20,
                 tol: float = 1e-8, dynamics=None) -> tuple[BoucWenParams, dict]:
    """Eq. 1 fitted to a quasi-static record from rest (input ``v``, output ``y``, one sample each).

    ``dynamics``: known linear dynamics after the Bouc–Wen, a discrete (b, a) filter at the record's rate
    (the Hammerstein model's second pass, ``fit_hammerstein``): the fit is then of y = G[d v - H], and d
    is still in closed form (G is linear: y = d G[v] - G[H]).

    Returns the parameters (in the record's units) and a report: ``rmse`` (output units), ``cost``
    (1/2 the sum of squares), ``nfev``, ``nit``, ``fit_s``, ``seed``.
    """
    v = np.asarray(v, dtype=float)
    y = np.asarray(y, dtype=float)
    if v.shape != y.shape or v.ndim != 1 or v.size < 20:
        raise ValueError("the Bouc-Wen record needs input and output of one length (at least 20 samples)")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(y))):
        raise ValueError("the identification data must be finite")
    if not np.ptp(v) > 0:
        raise ValueError("the input must move (a constant input determines no hysteresis)")
    bnd = dict(DEFAULT_BOUNDS, **(bounds or {}))
    span = float(np.ptp(v))
    gain = float(np.ptp(y)) / span
    lim = [(bnd["a"][0] * gain, bnd["a"][1] * gain), (bnd["b"][0] / span, bnd["b"][1] / span),
           (bnd["c"][0] / span, bnd["c"][1] / span)]
    t0 = time.perf_counter()
    gv = _through(dynamics, v)

    def cost(x):                     # x: (3, S) with vectorized=True
        a, b, c = x.reshape(3, -1)
        ok = b > np.abs(c)
        bb = np.where(ok, b, np.abs(c) + 1.0)          # unstable rows: evaluated on a stable stand-in, then penalised
        H = _through(dynamics, _h_rows(v, a, bb, c))
        d = _d_of(gv, y, H)
        r = d[None, :] * gv[:, None] - H - y[:, None]
        f = 0.5 * np.sum(r * r, axis=0)
        return np.where(ok, f, 1e30)

    res = differential_evolution(cost, lim, seed=seed, maxiter=maxiter, popsize=popsize, tol=tol, polish=False,
                                 vectorized=True, updating="deferred", init="sobol")
    a, b, c = (float(q) for q in res.x)
    H = _through(dynamics, _h_rows(v, np.array([a]), np.array([b]), np.array([c])))[:, 0]
    d = float(_d_of(gv, y, H[:, None])[0])
    prm = BoucWenParams(d=d, a=a, b=b, c=c).validate()
    e = d * gv - H - y
    return prm, {"rmse": float(np.sqrt(np.mean(e * e))), "cost": float(0.5 * np.sum(e * e)), "nfev": int(res.nfev),
                 "nit": int(res.nit), "fit_s": time.perf_counter() - t0, "seed": int(seed)}


def settle_samples(n: int, fs: float) -> int:
    """Samples left out at the start of a record when judging the linear part (its start-up transient)."""
    return min(n // 20, int(0.5 * fs))


def fit_hammerstein(u_qs, d_qs, u_sw, d_sw, fs: float, seed: int = 0, names=("quasi-static record", "sweep")):
    """Seed 003's Hammerstein model from two records on ``identification.data``'s convention (the tick-k
    reading responds to u[0..k-1]): Bouc-Wen from the quasi-static one (``fit_bouc_wen``, at most
    ``MAX_ROWS`` rows, the reading one tick after its command), then the second order after it from the
    sweep (``fit_second_order`` on the identified Bouc-Wen's output, the start-up transient left out),
    with unit DC gain as Eq. 3's G_m has: the static gain is the Bouc-Wen's d (how a Hammerstein model's
    gain is split between its two parts is not identifiable; a fitted gain only soaks up the residual of
    the hysteresis fit, 0.1 % here, as an error of the model at every frequency).

    Two passes: the Bouc-Wen fitted alone takes the dynamics' lag on the quasi-static record into its loop
    (a loop wider by the lag, ~2e-4 s at 633 Hz), which the linear part then adds a second time; so the
    Bouc-Wen is fitted again through the identified dynamics (``fit_bouc_wen(dynamics=...)``, on the
    quasi-static record at its own rate) and the second order again after it.  The reports are the
    second pass's (``passes``: 2).

    Returns (Bouc-Wen parameters, its report with ``rows``, the SecondOrder, its report); a ValueError
    names the record (``names``) it is about.
    """
    u_qs, d_qs, u_sw, d_sw = (np.asarray(x, dtype=float) for x in (u_qs, d_qs, u_sw, d_sw))
    step = max(1, -(-(u_qs.size - 1) // MAX_ROWS))
    mask = np.arange(u_sw.size) >= settle_samples(u_sw.size, fs)
    dyn = None
    for _ in range(2):
        try:
            if dyn is None:          # pass 1: the reading one tick after its command
                prm, bw_rep = fit_bouc_wen(u_qs[:-1:step], d_qs[1::step], seed=seed)
            else:                    # pass 2: through the dynamics (held input, reading at each tick)
                prm, bw_rep = fit_bouc_wen(u_qs[::step], d_qs[::step], seed=seed, dynamics=dyn)
        except ValueError as exc:
            raise ValueError(f"{names[0]}: {exc}") from None
        w = BoucWen(prm).run(u_sw)
        try:
            blk, lin = fit_second_order([(w, d_sw, mask)], fs, (1.0, min(fs / 10.0, 1000.0)), gain=1.0)
        except ValueError as exc:
            raise ValueError(f"{names[1]}: {exc}") from None
        dyn = _discrete(blk, fs / step)
    bw_rep["rows"] = int(u_qs[::step].size)
    bw_rep["passes"] = 2
    return prm, bw_rep, blk, lin


def _discrete(blk, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of a linear block, ZOH at fs, with the tick convention of ``linear_fit.simulate`` (the
    reading at tick k responds to the commands before it: strictly proper)."""
    num, den = np.asarray(blk.num, dtype=float), np.asarray(blk.den, dtype=float)
    b, a, _ = signal.cont2discrete((num, den), 1.0 / fs, method="zoh")
    return np.atleast_1d(np.squeeze(b)), np.asarray(a, dtype=float)


def in_paper_units(p: BoucWenParams, k: float) -> dict:
    """(d, a, b, c) for the Bouc–Wen input V_bw = k V (module docstring): each divided by k."""
    return {"d": p.d / k, "a": p.a / k, "b": p.b / k, "c": p.c / k}


__all__ = ["DEFAULT_BOUNDS", "MAX_ROWS", "fit_bouc_wen", "fit_hammerstein", "in_paper_units", "settle_samples"]
