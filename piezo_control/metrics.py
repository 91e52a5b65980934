"""Tracking metrics (pure numpy).

RMSE, MAE, MAXE as in seed 000 Table 3; RE, the relative error of seed 004 Eq. 11
(||e||_2 / ||y_d||_2 in %); M_RE, the maximum relative error of seed 001 Eq. 15
(max|e| / (max y_d - min y_d) in %).
"""
from __future__ import annotations

import numpy as np


def tracking_metrics(ref, meas) -> dict:
    ref = np.asarray(ref, dtype=float)
    meas = np.asarray(meas, dtype=float)
    if ref.shape != meas.shape or ref.size == 0:
        raise ValueError("reference and displacement must be non-empty and of equal length")
    e = ref - meas
    span = float(np.ptp(ref))
    return {
        "rmse_um": float(np.sqrt(np.mean(e**2))),
        "mae_um": float(np.mean(np.abs(e))),
        "maxe_um": float(np.max(np.abs(e))),
        "re_percent": float(100 * np.linalg.norm(e) / np.linalg.norm(ref)) if np.any(ref) else float("nan"),
        "mre_percent": float(100 * np.max(np.abs(e)) / span) if span > 0 else float("nan"),
        "samples": int(e.size),
    }
