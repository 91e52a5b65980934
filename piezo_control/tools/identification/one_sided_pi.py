"""Identification of seed 004's direct inverse: the one-sided MPI of Eqs. 1–4 from a quasi-static record.

The paper minimises Eq. 5 (the mean squared voltage error) with MATLAB's ``lsqnonlin`` over w_H and β.
The model is linear in all of them for fixed thresholds (V = sum β_i y^(n-i) + sum w_i H_ri[y]), so Eq. 5's
minimum is one linear least-squares solve (``numpy.linalg.lstsq``): the global minimum lsqnonlin would
converge to, without a start or iterations.

r_1 = 0 makes H_r1[y] = y, the polynomial's linear column (``core/models/one_sided_pi.py``): only
β_(n-1) + w_1 is determined.  The fit keeps w_1 = 0 and puts the sum in β_(n-1); ``linear_sum`` in the
report is the number to compare with Table I's β_5 + w_H1 = 2.6384 + 1.1291 = 3.7675.

Units: the record's displacement and voltage in the model's units (e.g. mm and kV); both are normalised
(y / y_scale, V / v_scale, the record's maxima by default) so the coefficients compare with Table I's.
"""
from __future__ import annotations

import math

import numpy as np

from piezo_control.core.models.one_sided_pi import OneSidedMPI, OneSidedMPIParams, default_thresholds, one_sided_play

TABLE_I_LINEAR_SUM = 2.6384 + 1.1291


def fit_one_sided_mpi(y, V, n_operators: int = 10, n_beta: int = 6, y_scale: float | None = None,
                      v_scale: float | None = None) -> tuple[OneSidedMPIParams, dict]:
    """The one-sided MPI inverse y -> V fitted to a record by linear least squares (Eq. 5).

    Parameters
    ----------
    y, V : array_like
        Displacement and voltage, same length, in the model's units.
    n_operators : int
        K, with r_i = (i - 1) / K on the normalised displacement (the paper: 10).
    n_beta : int
        The polynomial's coefficients (the paper: 6, a fifth-order polynomial).
    y_scale, v_scale : float, optional
        The normalisation (default: max y and max |V| of the record).

    Returns
    -------
    params : OneSidedMPIParams
    info : dict
        ``rmse`` (in V's units, Eq. 5's root), ``rmse_normalised``, ``linear_sum`` (β_(n-1) + w_1) and
        ``rank`` (of the regressor matrix; below its width, the record does not determine every weight).
    """
    y = np.asarray(y, dtype=float)
    V = np.asarray(V, dtype=float)
    if y.shape != V.shape or y.ndim != 1:
        raise ValueError("y and V must be 1-D arrays of the same length")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(V))):
        raise ValueError("the identification data must be finite")
    if isinstance(n_operators, bool) or not isinstance(n_operators, (int, np.integer)) or not 1 <= n_operators <= 100:
        raise ValueError(f"the number of operators must be 1..100 (got {n_operators!r})")
    if isinstance(n_beta, bool) or not isinstance(n_beta, (int, np.integer)) or not 2 <= n_beta <= 12:
        raise ValueError(f"the number of polynomial coefficients must be 2..12 (got {n_beta!r})")
    width = n_beta + n_operators - 1
    if y.size < 3 * width:
        raise ValueError(f"need at least {3 * width} samples for {width} coefficients (got {y.size})")
    ys = float(np.max(y)) if y_scale is None else float(y_scale)
    vs = float(np.max(np.abs(V))) if v_scale is None else float(v_scale)
    if not (math.isfinite(ys) and ys > 0):
        raise ValueError("the displacement must reach above 0 (y_scale = its maximum)")
    if not (math.isfinite(vs) and vs > 0):
        raise ValueError("the voltage must not be all zero (v_scale = its largest magnitude)")
    x, vn = y / ys, V / vs
    r = default_thresholds(n_operators)
    H = one_sided_play(x, r)
    A = np.column_stack([x ** (n_beta - 1 - i) for i in range(n_beta)] + [H[:, 1:]])
    coef, _, rank, _ = np.linalg.lstsq(A, vn, rcond=None)
    beta = [float(c) for c in coef[:n_beta]]
    weights = [0.0] + [float(c) for c in coef[n_beta:]]
    params = OneSidedMPIParams(weights=weights, beta=beta, thresholds=r, y_scale=ys, v_scale=vs).validate()
    e = V - OneSidedMPI(params).run(y)
    rm = float(np.sqrt(np.mean(e * e)))
    return params, {"rmse": rm, "rmse_normalised": rm / vs, "linear_sum": beta[-2], "rank": int(rank),
                    "width": int(A.shape[1])}


__all__ = ["TABLE_I_LINEAR_SUM", "fit_one_sided_mpi"]
