"""Seed 004's one-sided modified Prandtl–Ishlinskii model, used as the direct inverse (Eqs. 1–4).

Equations (seed 004, Zhao & Wen, "Adaptive Tracking Control of Dielectric Elastomer Soft Actuators with
Viscoelastic Hysteresis Compensation"; ``../shared/seeds/004_*.txt``):

* Eq. 3  the one-sided play operator ``h_r(U, W) = max(U - r, min(U, W))``; Eq. 2 its memory from
  ``h_r(y(0), 0)`` at t = 0.  Unlike seed 000's play (``max(U - r, min(U + r, W))``, Eq. 4 there) its
  output never exceeds its input: a loop of width r below the input.
* Eq. 1/4  ``V = g[y] + w_H^T H_r[y]`` with ``g[y] = sum_{i=1}^{6} β_i y^(6-i)``, a full fifth-order
  polynomial (even orders and a constant too: the asymmetry of the DEA's loop), K = 10 operators with
  ``r_i = (i - 1) / K`` on the normalised displacement.  The model maps the displacement y to the
  voltage V: it is identified directly as the inverse (§III).

How the one-sided operator is computed: it is seed 000's symmetric play of half the threshold, shifted
down by that half: with ``h_s = max(U - r/2, min(U + r/2, h_s'))`` and ``h = h_s - r/2``,
``h = max(U - r, min(U, h'))`` (Eq. 3).  So Eq. 3 runs through ``prandtl_ishlinskii.play_step`` /
``play_operators`` (one implementation of the play recursion), and Eq. 2's initial memory W = 0 is
h_s' = r/2.  ``test_seed004_models`` checks it against Eq. 3 written out sample by sample.

Where the print is wrong or silent:

* Eq. 4 writes the thresholds ``r_i = (r - 1)/K``; Table I lists r_i = 0, 0.1, ..., 0.9: read
  ``r_i = (i - 1)/K``.
* With r_1 = 0 the first operator is the input itself (max(U, min(U, W)) = U), the same column as the
  polynomial's β_5 y: only β_5 + w_H1 is determined by data (Table I's split, 2.6384 and 1.1291, is one
  of infinitely many).  The identification (``tools/identification/one_sided_pi.py``) reports their sum.
* The normalisation is not printed: here y_n = y / ``y_scale`` and V = ``v_scale`` V_n, both in the
  model's section (Table I is in normalised units: ``y_scale = v_scale = 1``); over y_n in [0, 1] it
  spans V_n from -0.02 to 1.00 (a test), which fixes the reading.

Every object is small and stateful: ``reset()``, ``step(y)`` (a scalar, or a (B,) array of independent
rows), ``run(ys)`` over a whole fresh sequence (the same numbers as the steps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piezo_control.core.models.prandtl_ishlinskii import play_operators, play_step, polynomial
from piezo_control.core.numeric import is_scalar

#: seed 004 Table I (normalised units): r_i, w_Hi (K = 10) and β_1..β_6 (g = sum β_i y^(6-i))
TABLE_I = {"thresholds": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9],
           "weights": [1.1291, -0.7529, 0.0414, -0.0018, -0.0113, 0.0025, -0.0238, -0.0127, -0.0720, -0.0541],
           "beta": [0.6796, -3.9245, 7.0000, -5.8130, 2.6384, -0.0219]}


def default_thresholds(k: int) -> list:
    """r_i = (i - 1) / K, i = 1..K (Eq. 4 as Table I reads it), on the normalised displacement."""
    return [(i - 1) / k for i in range(1, k + 1)]


def one_sided_play_step(u, r, h):
    """Eq. 3 for one sample of B rows: ``max(U - r, min(U, h))`` with U (B,), r (n,), h (B, n) or a scalar
    (0: Eq. 2's initial memory).  Returns the new states (B, n)."""
    r = np.asarray(r, dtype=float)
    return play_step(u, 0.5 * r, np.asarray(h, dtype=float) + 0.5 * r) - 0.5 * r


def one_sided_play(us, thresholds, h0=None) -> np.ndarray:
    """Outputs (T, n) of n one-sided play operators (Eqs. 2–3) on one sequence, from the memory ``h0``
    before the first sample (default 0, Eq. 2's h_r(y(0), 0))."""
    r = np.asarray(thresholds, dtype=float)
    if r.ndim != 1 or r.size == 0 or not np.all(np.isfinite(r)) or np.any(r < 0):
        raise ValueError("thresholds must be a non-empty list of finite values >= 0")
    hs0 = 0.5 * r + (0.0 if h0 is None else np.asarray(h0, dtype=float))
    return play_operators(np.asarray(us, dtype=float), 0.5 * r, hs0) - 0.5 * r


def _finite_list(name, v, n=None):
    try:
        a = [float(x) for x in v]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a list of numbers") from None
    if not a or not all(math.isfinite(x) for x in a):
        raise ValueError(f"{name} must be a non-empty list of finite numbers")
    if n is not None and len(a) != n:
        raise ValueError(f"{name} must have {n} values (got {len(a)})")
    return a


@dataclass
class OneSidedMPIParams:
    """The model-file section ``inverse: {type: mpi_one_sided, ...}``.

    ``weights``: w_H (K values); ``beta``: β_1..β_n, highest order first (g = sum β_i y^(n-i); the paper's
    n = 6, a fifth-order polynomial); ``thresholds``: r_i on the normalised displacement (default
    (i - 1)/K); ``y_scale``: the displacement of one normalised unit (e.g. mm); ``v_scale``: the command
    of one normalised unit (e.g. kV)."""

    weights: list
    beta: list
    thresholds: list | None = None
    y_scale: float = 1.0
    v_scale: float = 1.0

    def validate(self) -> "OneSidedMPIParams":
        self.weights = _finite_list("weights", self.weights)
        k = len(self.weights)
        self.thresholds = default_thresholds(k) if self.thresholds is None else _finite_list(
            "thresholds", self.thresholds, k)
        if any(r < 0 for r in self.thresholds):
            raise ValueError("thresholds must be >= 0")
        self.beta = _finite_list("beta", self.beta)
        if len(self.beta) > 12:
            raise ValueError(f"beta: at most 12 coefficients (an 11th-order polynomial; got {len(self.beta)})")
        for name in ("y_scale", "v_scale"):
            try:
                v = float(getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number") from None
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0 (got {v})")
            setattr(self, name, v)
        return self

    def poly(self) -> dict:
        """g as ``polynomial``'s {order: coefficient}."""
        n = len(self.beta)
        return {n - 1 - i: b for i, b in enumerate(self.beta)}

    def to_dict(self) -> dict:
        return {"weights": list(self.weights), "beta": list(self.beta), "thresholds": list(self.thresholds),
                "y_scale": self.y_scale, "v_scale": self.v_scale}


def table_i() -> OneSidedMPIParams:
    """Seed 004's Table I as a preset (normalised units)."""
    return OneSidedMPIParams(**TABLE_I).validate()


class OneSidedMPI:
    """V = v_scale (g[y_n] + w_H^T H_r[y_n]), y_n = y / y_scale (Eqs. 1–4): displacement -> command."""

    def __init__(self, params: OneSidedMPIParams):
        self.p = params.validate()
        self._r = np.asarray(self.p.thresholds, dtype=float)
        self._w = np.asarray(self.p.weights, dtype=float)
        self._poly = self.p.poly()
        self.reset()

    def reset(self):
        """Eq. 2: the memory W = 0 before the first sample."""
        self.h = np.zeros((1, self._r.size))
        self._rows = None

    def _out(self, x, h):
        return self.p.v_scale * (polynomial(self._poly, x) + h @ self._w)

    def step(self, y):
        """One sample: a scalar y -> V, or a (B,) array of independent rows -> (B,)."""
        if is_scalar(y):
            x = float(y) / self.p.y_scale
            self.h = one_sided_play_step(np.array([x]), self._r, self.h)
            return float(self._out(x, self.h[0]))
        x = np.asarray(y, dtype=float) / self.p.y_scale
        if self._rows is None or self._rows.shape[0] != x.shape[0]:
            self._rows = np.repeat(self.h, x.shape[0], axis=0)
        self._rows = one_sided_play_step(x, self._r, self._rows)
        return self._out(x, self._rows)

    def operator_outputs(self, ys) -> np.ndarray:
        """H_r[y_n] (T, K) over a fresh sequence (the identification's regressors)."""
        return one_sided_play(np.asarray(ys, dtype=float) / self.p.y_scale, self._r)

    def run(self, ys) -> np.ndarray:
        """V over a whole fresh sequence (resets first; leaves the model at the end state)."""
        self.reset()
        ys = np.asarray(ys, dtype=float)
        if ys.size == 0:
            return np.empty(0)
        H = self.operator_outputs(ys)
        self.h = H[-1:].copy()
        return self._out(ys / self.p.y_scale, H)


__all__ = ["OneSidedMPI", "OneSidedMPIParams", "TABLE_I", "default_thresholds", "one_sided_play",
           "one_sided_play_step", "table_i"]
