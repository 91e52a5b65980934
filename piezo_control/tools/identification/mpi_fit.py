"""Least-squares identification of a modified PI model (seed 000 §2.4 (2), Tables 1 and 2).

The same routine identifies the forward model (U or W -> d, Table 1) and the direct inverse
(d -> W, Table 2): the inverse "is also of PI type" and is fitted from the same slow-sine record with
input and output exchanged.

Method: thresholds fixed at ``r_i = (i / n) max|x|`` for i = 0..n-1 (the usual uniform choice); with the
polynomial fixed the output is linear in the weights, so the weights start from a linear least-squares
solution (scipy.optimize.lsq_linear, bounded) and then weights and the higher odd coefficients are
refined together with scipy.optimize.least_squares.  c1 is fixed to 1 because (w, c1) only appear as the
product c1 w in the linear term (a scale ambiguity).

``fit_mpi_rows`` is the same fit on a given operator matrix (rows chosen by the caller: warm-up left out,
decimated) with an optional output offset; piezo-identify uses it with ``uniform_loop_thresholds``.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from piezo_control.core.metrics import rms, rmse
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI, PlayOperatorBank, polynomial, run_play_operators


def uniform_thresholds(x: np.ndarray, n: int) -> list:
    top = float(np.max(np.abs(x)))
    if top <= 0:
        raise ValueError("input does not move: cannot place thresholds")
    return [top * i / n for i in range(n)]


def inverse_thresholds(fwd: MPIParams) -> list:
    """Where the direct inverse's thresholds belong, from a forward model: the images of the forward
    thresholds, r'_j = c_1 sum_{i<=j} w_i (r_j - r_i) (the exact inverse of the PI part; Kuhnen 2003)."""
    r = np.asarray(fwd.thresholds, dtype=float)
    w = np.asarray(fwd.weights, dtype=float)
    c1 = float(fwd.poly.get(1, 1.0))
    return [float(c1 * np.sum(w[: j + 1] * (r[j] - r[: j + 1]))) for j in range(len(r))]


def operator_matrix(x: np.ndarray, thresholds) -> np.ndarray:
    bank = PlayOperatorBank(thresholds)
    bank.reset(0.0)
    return run_play_operators(bank, np.asarray(x, dtype=float))


def fit_mpi(x: np.ndarray, y: np.ndarray, n_operators: int = 10, poly_orders=(1, 3, 5),
            thresholds=None, nonnegative: bool = True, max_nfev: int = 200) -> tuple[MPIParams, dict]:
    """Fit y = sum_j c_j (sum_i w_i h_i(x))^j, j odd (Eqs. 3–6). Returns (params, report)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError("input and output must be 1-D and of equal length")
    r = list(thresholds) if thresholds is not None else uniform_thresholds(x, n_operators)
    Hm = operator_matrix(x, r)
    lb = 0.0 if nonnegative else -np.inf
    lin = lsq_linear(Hm, y, bounds=(lb, np.inf))
    w0 = lin.x
    higher = [o for o in poly_orders if o != 1]
    if not higher:
        params = MPIParams(r, w0.tolist(), {1: 1.0})
        resid = Hm @ w0 - y
        return params, {"rmse": rms(resid), "nfev": 0}
    xs = float(np.max(np.abs(Hm @ w0))) or 1.0   # scale for the polynomial coefficients

    def model(p):
        # Eq. 6 on H w, c1 = 1, higher coefficients c_j xs^(j-1); kept inline, not polynomial(scale=xs) as
        # in fit_mpi_rows: that rounds differently and moves least_squares' result (the presets' inverse)
        w = p[: len(r)]
        xp = Hm @ w
        out = xp.copy()
        for o, c in zip(higher, p[len(r):]):
            out += c * xp**o / xs ** (o - 1)
        return out

    p0 = np.concatenate([w0, np.zeros(len(higher))])
    lo = np.concatenate([np.full(len(r), lb), np.full(len(higher), -np.inf)])
    res = least_squares(lambda p: model(p) - y, p0, bounds=(lo, np.full(len(p0), np.inf)),
                        x_scale="jac", max_nfev=max_nfev)
    w = res.x[: len(r)]
    poly = {1: 1.0}
    for o, c in zip(higher, res.x[len(r):]):
        poly[o] = float(c / xs ** (o - 1))
    params = MPIParams(r, w.tolist(), poly).validate()
    pred = ModifiedPI(params).run(x)
    return params, {"rmse": rmse(pred, y), "nfev": int(res.nfev), "cost": float(res.cost)}


def fit_mpi_rows(H: np.ndarray, y: np.ndarray, thresholds, poly_orders=(1, 3, 5), nonnegative: bool = True,
                 offset: bool = False, max_nfev: int = 200) -> tuple[MPIParams, float, dict]:
    """The fit of ``fit_mpi`` on given operator outputs: ``y = sat(H w) + c0`` (c0 only with ``offset``).

    ``H`` holds the rows of the operator matrix to fit (computed over a whole record from rest, then
    selected: warm-up left out, decimated), so the hysteresis state is the record's, not a restart's.
    Weights start from a bounded linear least-squares solution (``lsq_linear``; c1 = 1 fixed, the
    polynomial linear), then weights, the higher odd coefficients and c0 are refined together with
    ``least_squares`` (bounds: w >= 0 for a forward model).  Returns (params, c0, report).
    """
    H = np.asarray(H, dtype=float)
    y = np.asarray(y, dtype=float)
    r = list(thresholds)
    n = len(r)
    if H.ndim != 2 or H.shape[1] != n or H.shape[0] != y.size:
        raise ValueError("operator matrix and targets do not match")
    lb = 0.0 if nonnegative else -np.inf
    A = np.column_stack([H, np.ones(len(y))]) if offset else H
    lo_lin = np.concatenate([np.full(n, lb), [-np.inf]]) if offset else np.full(n, lb)
    lin = lsq_linear(A, y, bounds=(lo_lin, np.full(A.shape[1], np.inf)))
    w0 = lin.x[:n]
    c00 = float(lin.x[n]) if offset else 0.0
    higher = [o for o in poly_orders if o != 1]
    xs = float(np.max(np.abs(H @ w0))) or 1.0   # scale for the polynomial coefficients
    nh = len(higher)

    def model(p):
        # Eq. 6 on H w with c1 = 1 and the higher coefficients those of x / xs (O(1) for least_squares)
        out = polynomial([(1, 1.0)] + list(zip(higher, p[n:n + nh])), H @ p[:n], scale=xs)
        if offset:
            out += p[-1]
        return out

    p0 = np.concatenate([w0, np.zeros(nh), [c00] if offset else []])
    lo = np.concatenate([np.full(n, lb), np.full(nh, -np.inf), [-np.inf] if offset else []])
    if nh or offset:
        res = least_squares(lambda p: model(p) - y, p0, bounds=(lo, np.full(len(p0), np.inf)),
                            x_scale="jac", max_nfev=max_nfev)
        p, nfev = res.x, int(res.nfev)
    else:
        p, nfev = p0, 0
    poly = {1: 1.0}
    for o, c in zip(higher, p[n:n + nh]):
        poly[o] = float(c / xs ** (o - 1))
    c0 = float(p[-1]) if offset else 0.0
    params = MPIParams(r, [float(v) for v in p[:n]], poly).validate()
    return params, c0, {"rmse": rms(model(p) - y), "nfev": nfev}


def uniform_loop_thresholds(x: np.ndarray, n: int) -> list:
    """r_i = (i / n) (max x - min x) / 2, i = 0..n-1: over the half-span, where a periodic input makes
    every operator move (an operator with r above half the span only shifts once, like an offset)."""
    half = float(np.ptp(x)) / 2.0
    if half <= 0:
        raise ValueError("input does not move: cannot place thresholds")
    return [half * i / n for i in range(n)]
