"""Least-squares identification of a modified PI model (seed 000 §2.4 (2), Tables 1 and 2).

The same routine identifies the forward model (U or W -> d, Table 1) and the direct inverse
(d -> W, Table 2): the inverse "is also of PI type" and is fitted from the same slow-sine record with
input and output exchanged.

Method: thresholds fixed at ``r_i = (i / n) max|x|`` for i = 0..n-1 (the usual uniform choice); with the
polynomial fixed the output is linear in the weights, so the weights start from a linear least-squares
solution (scipy.optimize.lsq_linear, bounded) and then weights and the higher odd coefficients are
refined together with scipy.optimize.least_squares.  c1 is fixed to 1 because (w, c1) only appear as the
product c1 w in the linear term (a scale ambiguity).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from ..models.prandtl_ishlinskii import MPIParams, ModifiedPI, PlayOperatorBank, run_play_operators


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
        return params, {"rmse": float(np.sqrt(np.mean(resid**2))), "nfev": 0}
    xs = float(np.max(np.abs(Hm @ w0))) or 1.0   # scale for the polynomial coefficients

    def model(p):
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
    rmse = float(np.sqrt(np.mean((pred - y) ** 2)))
    return params, {"rmse": rmse, "nfev": int(res.nfev), "cost": float(res.cost)}
