"""Misspecification before physics: the lead dynamics of the nominal, refitted (issue 11).

The diagnosis frees the nominal's own parameters in every model it compares: the mpi's weights and
polynomial enter almost linearly and are profiled out by a projection in ``engine.State`` (a chain
``Shape``).  The natural frequency and damping of the lead linear blocks (``amplifier``,
``pea_dynamics`` written as k wn^2 / (s^2 + 2 zeta wn s + wn^2)) do not, so they are refitted here, once,
before any effect is tried: ``scipy.optimize.least_squares`` over log factors of wn and zeta, with the
weights and the higher polynomial coefficients solved inside by Gauss-Newton (``_Weights``: the blocks
after the mpi applied to dx/dw_i = P'(p) H_i and dx/dc_j = p^j, Eqs. 3-6, plus an offset column), on a
window of the fitted rows.  The engine adopts the result only when the held-out test accepts it.
"""
from __future__ import annotations

import copy
import math

import numpy as np
from scipy.optimize import least_squares

from piezo_control.tools.diagnose.chain import Chain


def _second_order(b: dict):
    """(k, wn, zeta) of a block k wn^2 / (s^2 + 2 zeta wn s + wn^2) given as num/den, or None."""
    num, den = b.get("num"), b.get("den")
    if not (isinstance(num, list) and isinstance(den, list) and len(den) == 3 and len(num) == 1):
        return None
    a0, a1, a2 = (float(v) for v in den)
    if not (a0 > 0 and a2 > 0 and a1 > 0):
        return None
    wn = math.sqrt(a2 / a0)
    return float(num[0]) / a2, wn, a1 / a0 / (2 * wn)


def _with_dynamics(model: dict, idx: list, factors) -> dict:
    m = copy.deepcopy(model)
    for (i, k, wn, z), (fw, fz) in zip(idx, zip(factors[0::2], factors[1::2])):
        w, zz = wn * fw, z * fz
        m["blocks"][i]["num"] = [k * w * w]
        m["blocks"][i]["den"] = [1.0, 2 * zz * w, w * w]
    return m


class _Weights:
    """Gauss-Newton on the weights and the higher polynomial coefficients for fixed operator outputs."""

    def __init__(self, chain: Chain, H: np.ndarray, d: np.ndarray, rows: slice, steps: int = 4):
        self.c, self.H, self.d, self.rows, self.steps = chain, H, d, rows, steps
        self.orders = sorted(chain.mpi.poly)

    def _post(self, x):
        c = self.c
        return c.sign * c._run_specs(c.post + c.sensor, x, c.fs)

    def output(self, w, poly):
        p = self.H @ w
        return self._post(sum(poly[o] * p ** o for o in self.orders))

    def fit(self, w0, poly0):
        w, poly = np.asarray(w0, dtype=float).copy(), dict(poly0)
        r = self.rows
        y = self.output(w, poly)
        e = self.d - y
        rss = float(np.sum((e[r] - e[r].mean()) ** 2))
        for _ in range(self.steps):
            p = self.H @ w
            dp = sum(o * poly[o] * p ** (o - 1) for o in self.orders)
            cols = [np.ones(len(self.d))] + [self._post(dp * self.H[:, i]) for i in range(len(w))] + \
                   [self._post(p ** o) for o in self.orders if o != 1]
            J = np.column_stack(cols)[r]
            s = np.linalg.norm(J, axis=0)
            s[s == 0] = 1.0
            coef = np.linalg.lstsq(J / s, e[r], rcond=None)[0] / s
            w2 = w + coef[1:1 + len(w)]
            poly2 = dict(poly)
            k = 1 + len(w)
            for o in self.orders:
                if o != 1:
                    poly2[o] = poly[o] + coef[k]
                    k += 1
            y2 = self.output(w2, poly2)
            e2 = self.d - y2
            rss2 = float(np.sum((e2[r] - e2[r].mean()) ** 2))
            if not rss2 < rss * (1 - 1e-9):
                break
            gain = (rss - rss2) / rss
            w, poly, y, e, rss = w2, poly2, y2, e2, rss2
            if gain < 1e-4:
                break
        return w, poly, y, rss


def refit_dynamics(model: dict, fs: float, u: np.ndarray, d: np.ndarray, rows: slice, window: int = 20000,
                   max_nfev: int = 10):
    """The lead linear blocks' natural frequencies and dampings refitted, the weights solved inside.

    Parameters
    ----------
    model : dict
        The nominal model.
    fs : float
        Sample rate.
    u, d : ndarray
        The record's input and output (the fitted rows lie within them).
    rows : slice
        The fitted rows; the search uses the first ``window`` of them.
    window : int
        Rows used by the search.
    max_nfev : int
        ``least_squares`` evaluations.

    Returns
    -------
    (dict, list) or None
        The model with the refitted dynamics and, per block, f_n and zeta before and after; None when no
        lead block is a second order (or the model has no mpi) or the search moves nothing.
    """
    chain0 = Chain(model, fs)
    if chain0.mpi is None:
        return None
    lead = []
    for i, b in enumerate(model["blocks"][:len(chain0.plant.lead_blocks)]):
        so = _second_order(b)
        if so is not None:
            lead.append((i, *so))
    if not lead:
        return None
    w0 = np.asarray(chain0.mpi.weights, dtype=float)
    poly0 = {int(k): float(v) for k, v in chain0.mpi.poly.items()}
    a = rows.start
    b = min(rows.stop, a + window)
    win = slice(a, b)
    ub, db = np.asarray(u[:b], dtype=float), np.asarray(d[:b], dtype=float)

    def resid(z):
        ch = Chain(_with_dynamics(model, lead, np.exp(z)), fs)
        H = ch.base_operators(ub)
        _, _, y, _ = _Weights(ch, H, db, win, steps=2).fit(w0, poly0)
        e = db[win] - y[win]
        return e - e.mean()

    z0 = np.zeros(2 * len(lead))
    lo = np.tile([math.log(0.5), math.log(0.3)], len(lead))
    hi = np.tile([math.log(2.0), math.log(3.0)], len(lead))
    try:
        r0 = resid(z0)
        res = least_squares(resid, z0, bounds=(lo, hi), method="trf", diff_step=1e-3, max_nfev=max_nfev)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError):
        return None
    if not (np.all(np.isfinite(res.x)) and 2 * res.cost < float(r0 @ r0) * (1 - 1e-6)):
        return None
    f = np.exp(res.x)
    dyn = [{"block": model["blocks"][i]["type"], "natural_freq_hz_before": wn / (2 * math.pi),
            "natural_freq_hz_after": float(wn * fw / (2 * math.pi)), "damping_before": z, "damping_after": float(z * fz)}
           for (i, k, wn, z), fw, fz in zip(lead, f[0::2], f[1::2])]
    return _with_dynamics(model, lead, f), dyn
