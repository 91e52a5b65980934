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
            # Eq. 5 on floats: the scalar path keeps its state as a list (see _advance)
            self._hl = [max(float(w0a) - ri, min(float(w0a) + ri, 0.0)) for ri in self._rl]
        else:
            self._batch = play_step(w0a, self.r, 0.0)

    def _advance(self, w: float) -> list:
        # Eq. 4, h = max(w - r, min(w + r, h_prev)), written with comparisons (cheaper than max/min): the
        # per-sample scalar fast path of step(); sequences go through run_play_operators / play_operators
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
        self._batch = play_step(w, self.r, self._batch)
        return self._batch


def play_step(w, r, h):
    """Eq. 4 for one sample of B independent inputs: ``max(w - r, min(w + r, h))`` with w (B,), the
    thresholds r (n,) or per row (B, n) and the states h (B, n) (or a scalar: Eq. 5 with h = 0).
    Returns the new states (B, n).  Sequences: ``run_play_operators`` / ``play_operators``."""
    w = np.asarray(w, dtype=float)[:, None]
    return np.maximum(w - r, np.minimum(w + r, h))


def polynomial(coeffs, x, factors=None, scale=None):
    """Eq. 6, the saturation polynomial ``sum_j c_j x^j``, on a scalar or an array (elementwise).

    ``coeffs``: a mapping order -> c_j or (order, c_j) pairs, summed in the order given; any orders
    (Eq. 6 keeps the odd ones, ``MPIParams.validate`` checks that, this function does not).
    ``factors``: an optional mapping order -> extra factor f_j, giving ``sum_j (c_j f_j) x^j`` (orders
    it does not hold keep f_j = 1; e.g. the diagnosis' ``cubic`` factor on the orders >= 3).
    ``scale``: the coefficients of a normalised variable, ``sum_j c_j s (x / s)^j`` (= sum_j c_j
    s^(1-j) x^j; the linear term is ``c_1 x``): how the least-squares fits keep their parameters O(1).
    Every caller's sum is this one, term by term in the same floating-point operations.
    """
    items = coeffs.items() if hasattr(coeffs, "items") else coeffs
    y = 0.0 * x
    for order, c in items:
        if factors is not None:
            c = c * factors.get(order, 1.0)
        if scale is None or order == 1:
            y = y + c * x**order
        else:
            y = y + c * (x / scale) ** order * scale
    return y


def odd_poly(coeffs: dict[int, float], x):
    """Eq. 6 saturation polynomial: sum over odd orders j of c_j x^j (``polynomial`` without options)."""
    return polynomial(coeffs, x)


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
            # Eq. 6 inline for one float (the per-sample fast path; the same sum as ``polynomial``)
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
            # Eq. 6 inline, as in _sat: the per-sample hot path of the plant, no function call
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


def play_operators(xs, thresholds, h0=None) -> np.ndarray:
    """Outputs (T, n) of n play operators (Eq. 4) on one input sequence, from the state ``h0`` before
    its first sample (default zeros, which makes the first row Eq. 5): the same numbers as
    ``run_play_operators`` on a bank in that state (each output is one of x_k - r, x_k + r or h0,
    picked by comparisons, so the order of evaluation cannot round differently), much faster on smooth
    inputs.  The diagnosis re-simulates the mpi with it.

    While the input is monotone the recursion has a closed form: rising, h_k = max(h_s, x_k - r);
    falling, h_k = min(h_s, x_k + r), with h_s the state at the start of the run.  The loop is over
    runs (reversals), numpy over samples and operators within each.
    """
    xs = np.asarray(xs, dtype=float)
    r = np.asarray(thresholds, dtype=float)
    T = xs.size
    h = np.zeros(r.size) if h0 is None else np.asarray(h0, dtype=float).copy()
    out = np.empty((T, r.size))
    if T == 0:
        return out
    d = np.diff(np.concatenate([[xs[0]], xs]))
    # the first sample: the generic clip, then monotone runs split at sign changes of the increment
    sgn = np.sign(d)
    # zero increments belong to the current run
    nz = np.flatnonzero(sgn != 0)
    if nz.size:
        fill = np.maximum.accumulate(np.where(sgn != 0, np.arange(T), 0))
        sgn = np.where(sgn != 0, sgn, sgn[fill])
        sgn[: nz[0]] = sgn[nz[0]]
    else:
        sgn[:] = 1.0
    starts = np.flatnonzero(np.diff(sgn) != 0) + 1
    # first sample: the generic clip
    x0 = xs[0]
    h = np.maximum(x0 - r, np.minimum(x0 + r, h))
    out[0] = h
    if T == 1:
        return out
    bounds = np.concatenate([[1], starts[starts > 1], [T]])
    nrun = len(bounds) - 1
    # the state at the start of each run: each run is a clamp of the state (rising: max(h, x_end - r),
    # falling: min(h, x_end + r)); clamps compose into clamps, so all prefix compositions come from a
    # log-depth (Hillis-Steele) scan, and the state after run j is clip(h0, L_j, U_j)
    ends = bounds[1:] - 1
    rising = sgn[bounds[:-1]] > 0
    xe = xs[ends][:, None]
    L = np.where(rising[:, None], xe - r, -np.inf)
    U = np.where(rising[:, None], np.inf, xe + r)
    d = 1
    while d < nrun:
        Ln = np.minimum(np.maximum(L[:-d], L[d:]), U[d:])
        Un = np.minimum(np.maximum(U[:-d], L[d:]), U[d:])
        L[d:], U[d:] = Ln, Un
        d *= 2
    h_end = np.minimum(np.maximum(h, L), U)
    hs = np.vstack([h[None, :], h_end[:-1]])
    # with s = +1 rising, -1 falling both closed forms are one: rising max(h_s, x - r), falling
    # min(h_s, x + r) = -max(-h_s, -x - r), so out = s max(s h_s, s x - r) -- the same numbers (a sign
    # flip is exact), three (T, n) arrays instead of seven (this is memory-bound: ~2x faster)
    s = np.where(rising, 1.0, -1.0)
    lens = np.diff(bounds)
    sk = np.repeat(s, lens)[:, None]
    o = out[1:]
    np.take(hs * s[:, None], np.repeat(np.arange(nrun), lens), axis=0, out=o)
    np.maximum(o, xs[1:, None] * sk - r, out=o)
    o *= sk
    return out
