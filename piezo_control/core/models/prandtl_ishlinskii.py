"""Backlash (play) operators and the modified Prandtl–Ishlinskii model of seed 000.

Equations (seed 000, Yuan et al., Micromachines 2023, 14, 2009):

* Eq. 4  ``h_i(W_t) = max{W_t - r_i, min[W_t + r_i, h_i(W_{t-T})]}`` — elementary backlash operator.
* Eq. 5  ``h_i(W_0) = max{W_0 - r_i, min[W_0 + r_i, 0]}`` — initial state.
* Eq. 3  ``x = H_PI(W) = sum_i w_hi * h_i(W)`` — classical PI model.
* Eq. 6  ``d = sat(x) = c_{2m-1} x^{2m-1} + ... + c_3 x^3 + c_1 x`` — odd polynomial (saturation / asymmetry).

The direct inverse of seed 000 (Table 2) has exactly the same structure with the roles of input and
output exchanged (d -> W), so the same class serves both directions; only the parameters differ.

Every object is a small stateful model: ``reset()``, ``step(x) -> y`` for one sample and
``run(xs) -> ys`` for a whole sequence.  ``step`` also accepts an array of shape ``(B,)`` — B
independent scenarios advanced together (the batch path of the offline engine).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from operator import mul

import numpy as np

from piezo_control.core.numeric import is_scalar


class PlayOperatorBank:
    """n backlash operators with thresholds ``r`` sharing one input (Eqs. 4–5)."""

    def __init__(self, thresholds):
        r = np.asarray(thresholds, dtype=float).ravel()
        if r.size == 0 or not np.all(np.isfinite(r)) or np.any(r < 0):
            raise ValueError("thresholds must be a non-empty list of finite values >= 0")
        self.r = r
        self._rl = r.tolist()
        self.h = np.zeros_like(r)
        self._hl = [0.0] * r.size
        self._batch = None

    def reset(self, w0=0.0):
        """Eq. 5: h_i(W_0) = max(W_0 - r_i, min(W_0 + r_i, 0))."""
        w0a = np.asarray(w0, dtype=float)
        if w0a.ndim == 0:
            self._batch = None
            self._hl = [max(float(w0a) - ri, min(float(w0a) + ri, 0.0)) for ri in self._rl]
        else:
            self._batch = np.maximum(w0a[:, None] - self.r, np.minimum(w0a[:, None] + self.r, 0.0))

    def _advance(self, w: float) -> list:
        # Eq. 4, h = max(w - r, min(w + r, h_prev)), written with comparisons (cheaper than max/min)
        return [w - r if h < w - r else (w + r if h > w + r else h) for r, h in zip(self._rl, self._hl)]

    @property
    def state(self) -> np.ndarray:
        return np.array(self._hl) if self._batch is None else self._batch.copy()

    def step(self, w):
        """Eq. 4 for one sample; scalar input -> list of n outputs, (B,) input -> (B, n) array."""
        if is_scalar(w):
            self._hl = h = self._advance(float(w))
            return list(h)           # a copy: callers may keep outputs of several samples
        w = np.asarray(w, dtype=float)
        if self._batch is None or self._batch.shape[0] != w.shape[0]:
            self._batch = np.tile(np.asarray(self._hl), (w.shape[0], 1))
        self._batch = np.maximum(w[:, None] - self.r, np.minimum(w[:, None] + self.r, self._batch))
        return self._batch


def odd_poly(coeffs: dict[int, float], x):
    """Eq. 6 saturation polynomial: sum over odd orders j of c_j x^j."""
    y = 0.0 * x
    for order, c in coeffs.items():
        y = y + c * x**order
    return y


@dataclass
class MPIParams:
    """Parameters of a modified PI model (forward, Table 1, or direct inverse, Table 2)."""

    thresholds: list
    weights: list
    poly: dict = field(default_factory=lambda: {1: 1.0})

    def validate(self) -> "MPIParams":
        r = np.asarray(self.thresholds, dtype=float)
        w = np.asarray(self.weights, dtype=float)
        if r.ndim != 1 or r.size == 0:
            raise ValueError("mpi: thresholds must be a non-empty list")
        if w.shape != r.shape:
            raise ValueError(f"mpi: {w.size} weights for {r.size} thresholds")
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(w))):
            raise ValueError("mpi: thresholds and weights must be finite")
        if np.any(r < 0):
            raise ValueError("mpi: thresholds must be >= 0")
        poly = {}
        for k, c in dict(self.poly).items():
            order = int(k)
            if order < 1 or order % 2 == 0:
                raise ValueError(f"mpi: polynomial order {k} is not odd (Eq. 6 keeps odd orders only)")
            if not np.isfinite(float(c)):
                raise ValueError(f"mpi: polynomial coefficient c{order} is not finite")
            poly[order] = float(c)
        if not poly:
            raise ValueError("mpi: polynomial needs at least one coefficient")
        return MPIParams(r.tolist(), w.tolist(), dict(sorted(poly.items())))

    def to_dict(self) -> dict:
        return {"thresholds": [float(v) for v in self.thresholds],
                "weights": [float(v) for v in self.weights],
                "poly": {int(k): float(v) for k, v in self.poly.items()}}


class ModifiedPI:
    """Modified PI model d = sat(H_PI(W)) (Eqs. 3–6). Also the direct inverse W = sat^-1(H^-1_PI(d))."""

    def __init__(self, params: MPIParams):
        self.params = params.validate()
        self.bank = PlayOperatorBank(self.params.thresholds)
        self.w = np.asarray(self.params.weights, dtype=float)
        self._wl = self.w.tolist()
        self._poly = list(self.params.poly.items())
        self.reset()

    def reset(self, x0=0.0):
        self.bank.reset(x0)

    def _sat(self, x):
        if is_scalar(x):
            y = 0.0
            for order, c in self._poly:
                y += c * x**order
            return y
        return odd_poly(self.params.poly, x)

    def pi_output(self, h):
        if isinstance(h, list):
            return sum(wi * hi for wi, hi in zip(self._wl, h))
        return h @ self.w

    def step(self, x):
        """One sample: Eq. 4 on every operator, Eq. 3 weighted sum, Eq. 6 polynomial."""
        if is_scalar(x):
            bank = self.bank
            bank._hl = h = bank._advance(float(x))
            p = sum(map(mul, self._wl, h))
            y = 0.0
            for order, c in self._poly:
                y += c * p**order
            return y
        return self._sat(self.pi_output(self.bank.step(x)))

    def run(self, xs) -> np.ndarray:
        """Sequence path: same numbers as calling step() on each sample (state carries over)."""
        xs = np.asarray(xs, dtype=float)
        if xs.ndim == 2:  # (T, B): B scenarios
            return np.stack([self.step(x) for x in xs])
        H = run_play_operators(self.bank, xs)
        return self._sat(H @ self.w)

    def operator_outputs(self, xs) -> np.ndarray:
        """Outputs of every backlash operator for a sequence, shape (T, n) (for least-squares fits)."""
        return run_play_operators(self.bank, np.asarray(xs, dtype=float))


def run_play_operators(bank: PlayOperatorBank, xs: np.ndarray) -> np.ndarray:
    """Advance a bank over a 1-D sequence; returns (T, n) outputs and leaves the bank at the end state.

    The recursion of Eq. 4 is sequential in time, so the loop is over time with numpy across the
    n operators; for long records this is ~1 µs per sample.
    """
    r = bank.r
    h = np.asarray(bank._hl if bank._batch is None else bank._batch[0], dtype=float).copy()
    out = np.empty((xs.size, r.size))
    lo_all = xs[:, None] - r
    hi_all = xs[:, None] + r
    for t in range(xs.size):
        np.minimum(hi_all[t], h, out=h)
        np.maximum(lo_all[t], h, out=h)
        out[t] = h
    bank._hl = h.tolist()
    bank._batch = None
    return out
