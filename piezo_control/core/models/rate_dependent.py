"""Seed 001's rate-dependent hysteresis inverses: the RAIO, the DBPNN inverse and the MRPI inverse.

Equations (seed 001, "A Hybrid Compensation Scheme for the Input Rate-Dependent Hysteresis of the
Piezoelectric Ceramic Actuators"; ``../shared/seeds/001_*.txt``):

* Eq. 3  the rate-amplitude-independent auxiliary inverse operator (RAIO) ``g(p, Δp)``: an exponential
  branch from the dominant extremum ``(p_e, g(p_e, 0))``, rising for Δp >= 0, falling for Δp < 0, with
  wiping-out of dominated extrema (§2.3.1).  ``RAIO``.
* Eq. 5  the DBPNN inverse ``v = W3 σ(W1 p + W2 g + B1) + b2``: inputs (p, g), m logistic hidden units,
  a linear output, parameters ``c = [W1, W2, W3, B1, b2]`` (4m + 1).  ``DBPNN``; its Levenberg–Marquardt
  training (Eqs. 4, 6–8) is in ``piezo_control.tools.identification.rate_dependent``.
* Eqs. 12–14  the MRPI inverse ``v = b1 p^3 + b2 p + sum_i q_i H_ri[p]`` with rate-dependent play
  operators.  ``MRPI``.

Where the print is wrong or silent, and what is done here instead (each beside its code below):

* Eq. 3 assigns Δp = 0 to the rising branch.  After a descent a flat sample would then switch branch
  without a new extremum; here Δp = 0 keeps the current direction (the branch's own limit, continuous).
* Eq. 14's upper branch lacks r_i: ``min{p + β|Δp|, H(l-1)}`` makes every operator with r_i > 0
  one-sided (it follows p + β|Δp| on the way down, whatever r_i).  Read as the play operator of ref. [21]
  with rate-dependent thresholds: ``H = max{p - α|Δp| - r_i, min{p + β|Δp| + r_i, H(l-1)}}``, continuous in
  p and rate-dependent (its loop widens with |Δp|), and the rate-independent play operator at Δp = 0.
* The thresholds are printed as ``r_i = (i-1)/N1 ||v_d||_∞`` although the operators act on p (µm), not on
  the voltage: here ``r_i = (i-1)/N1 ||p||_∞``, p the identification record's displacement.
* Δp is the increment per sample (Eqs. 3, 14), so a model identified at one rate would see other rates'
  increments scaled (the paper identifies at 5 kHz and controls at 2 kHz).  Every model here stores the
  rate it was identified at (``sample_rate_hz``) and converts: Δp = (p(l) - p(l-1)) fs_model / fs_run.
* Eq. 5 has no input or output scaling; the network sees p and g through fixed affine maps to about
  [-1, 1] (``x_offset``, ``x_scale``) and returns v through one (``v_offset``, ``v_scale``), as MATLAB's
  default ``mapminmax`` does -- part of the model, fitted from the identification data.

Every object is small and stateful: ``reset()``, ``step(p) -> value`` for one sample, ``run(ps) ->
values`` for a whole fresh sequence (the same numbers as the steps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: the paper's experiment values of the RAIO (§3): growth and dilatation factors
D1_PAPER, D2_PAPER = 0.12, 0.18
#: the wiping-out demonstration (§2.3.1, Figs. 6-7)
D1_WIPING, D2_WIPING = 0.7, 1.0


def _finite(name, v, lo=None, hi=None, lo_open=False):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (got {v!r})") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite (got {v})")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo} (got {v})")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi} (got {v})")
    return v


def _rate(name, fs):
    return _finite(name, fs, 0.0, lo_open=True)


# --- Eq. 3: the RAIO --------------------------------------------------------------------------------

class RAIO:
    """The rate-amplitude-independent auxiliary inverse operator (seed 001 Eq. 3).

    ``g(p, Δp) = e^{d1 (p - p_e)} - e^{d2 Δp} (p - p_e) + g(p_e, 0) - 1``   rising (Δp >= 0),
    ``g(p, Δp) = -e^{-d1 (p - p_e)} - e^{d2 Δp} (p - p_e) + g(p_e, 0) + 1``  falling (Δp < 0),

    with ``(p_e, g(p_e, 0))`` the dominant extremum.  At a reversal the last sample becomes an extremum,
    its value the branch it ends evaluated at Δp = 0 (Appendix A, Eq. A1) -- so g is continuous in p
    (Lemma 1) up to the O(Δp) term of the sample it reverses on.  Memory (§2.3.1): the extrema form an
    alternating stack from the initial point; rising past the maximum that bounds the current minimum
    wipes out both, and the branch continues from the extremum before them (falling: the same with
    minima).  The memory starts at the origin (0, 0) -- the rest state, §2.3.1's "(0, 0)" -- on a rising
    branch, with Δp(0) = 0: a sequence that starts away from rest (a reference starting mid-stroke) is
    on the branch from rest, as the identification record was (it started at rest).  Starting the
    memory at (p(0), 0) instead would put such a sequence in a part of the (p, g) plane the network was
    never trained on.

    Parameters
    ----------
    d1 : float
        Growth factor d1 > 0 [1/µm] (p in µm).
    d2 : float
        Dilatation factor d2 > 0 [1/µm per sample at ``sample_rate_hz``].
    sample_rate_hz : float, optional
        The rate Δp is counted at (the model's identification rate).
    run_rate_hz : float, optional
        The rate the operator runs at; Δp = (p(l) - p(l-1)) sample_rate_hz / run_rate_hz.  Default: the
        same (Δp as printed).
    """

    def __init__(self, d1: float = D1_PAPER, d2: float = D2_PAPER, sample_rate_hz: float = 1.0,
                 run_rate_hz: float | None = None):
        self.d1 = _finite("RAIO d1", d1, 0.0, lo_open=True)
        self.d2 = _finite("RAIO d2", d2, 0.0, lo_open=True)
        fs_m = _rate("RAIO sample_rate_hz", sample_rate_hz)
        fs_r = fs_m if run_rate_hz is None else _rate("RAIO run_rate_hz", run_rate_hz)
        self.rate_scale = fs_r / fs_m          # Δp at the model's rate = Δp here * fs_run / fs_model
        self.reset()

    def reset(self):
        self.p_prev = None
        self.rising = True
        # the alternating stack of extrema (p_e, g(p_e, 0)); the last is the dominant one
        self.stack = []

    def _branch(self, p, dp, pe, ge, rising):
        x = p - pe
        if rising:
            return math.exp(self.d1 * x) - math.exp(self.d2 * dp) * x + ge - 1.0
        return -math.exp(-self.d1 * x) - math.exp(self.d2 * dp) * x + ge + 1.0

    def step(self, p: float) -> float:
        """g(p(l), Δp(l)) for the next sample p(l) [µm]."""
        p = float(p)
        if not math.isfinite(p):
            raise ValueError(f"RAIO input must be finite (got {p})")
        if self.p_prev is None:
            self.p_prev = p
            self.stack = [(0.0, 0.0)]
            return self._branch(p, 0.0, 0.0, 0.0, True)
        dp = (p - self.p_prev) * self.rate_scale
        st = self.stack
        if dp != 0.0 and (dp > 0) != self.rising:
            # a reversal at the last sample: it becomes an extremum, valued on the branch it ends at Δp = 0
            pe, ge = st[-1]
            st.append((self.p_prev, self._branch(self.p_prev, 0.0, pe, ge, self.rising)))
            self.rising = dp > 0
        # wiping-out: rising past the maximum below the current minimum (falling: past the minimum above
        # the current maximum) removes that pair; the branch continues from the extremum before them
        while len(st) >= 3 and ((self.rising and p > st[-2][0]) or (not self.rising and p < st[-2][0])):
            del st[-2:]
        pe, ge = st[-1]
        self.p_prev = p
        return self._branch(p, dp, pe, ge, self.rising)

    def run(self, ps) -> np.ndarray:
        """g over a whole sequence from a fresh operator (resets first)."""
        self.reset()
        return np.array([self.step(v) for v in np.asarray(ps, dtype=float)])


# --- Eq. 5: the DBPNN ---------------------------------------------------------------------------------

def sigmoid(x):
    """σ of Eq. 5: the logistic function, written so that it never overflows."""
    x = np.asarray(x, dtype=float)
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


@dataclass
class DBPNNParams:
    """The DBPNN inverse's model-file parameters (``inverse: {type: dbpnn, ...}``).

    ``weights`` is c = [W1 (m), W2 (m), W3 (m), B1 (m), b2] of Eq. 5 (4m + 1 values, m = ``hidden``);
    ``x_offset``/``x_scale`` map (p, g) to the network's inputs ((x - offset) * scale) and
    ``v_offset``/``v_scale`` its output back (v = offset + scale * y); ``d1``, ``d2`` the RAIO's;
    ``sample_rate_hz`` the rate Δp was counted at in the identification."""

    hidden: int
    weights: list
    d1: float = D1_PAPER
    d2: float = D2_PAPER
    x_offset: list = field(default_factory=lambda: [0.0, 0.0])
    x_scale: list = field(default_factory=lambda: [1.0, 1.0])
    v_offset: float = 0.0
    v_scale: float = 1.0
    sample_rate_hz: float = 5000.0

    def validate(self) -> "DBPNNParams":
        if isinstance(self.hidden, bool) or not isinstance(self.hidden, (int, np.integer)) or not 1 <= self.hidden <= 1000:
            raise ValueError(f"hidden must be an integer in 1..1000 (got {self.hidden!r})")
        w = np.asarray(self.weights, dtype=float).ravel() if _numbers(self.weights) else None
        if w is None or w.size != 4 * self.hidden + 1 or not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be 4 * hidden + 1 = {4 * self.hidden + 1} finite numbers "
                             f"(W1, W2, W3, B1, b2 of Eq. 5)")
        for name in ("x_offset", "x_scale"):
            v = getattr(self, name)
            if not _numbers(v) or len(v) != 2 or not all(math.isfinite(float(a)) for a in v):
                raise ValueError(f"{name} must be two finite numbers (for p and g)")
        if any(float(a) == 0 for a in self.x_scale):
            raise ValueError("x_scale must not be 0")
        _finite("v_offset", self.v_offset)
        if _finite("v_scale", self.v_scale) == 0:
            raise ValueError("v_scale must not be 0")
        _finite("d1", self.d1, 0.0, lo_open=True)
        _finite("d2", self.d2, 0.0, lo_open=True)
        _rate("sample_rate_hz", self.sample_rate_hz)
        self.weights = [float(a) for a in w]
        self.hidden = int(self.hidden)
        return self

    def to_dict(self) -> dict:
        return {"hidden": int(self.hidden), "weights": [float(a) for a in self.weights], "d1": float(self.d1),
                "d2": float(self.d2), "x_offset": [float(a) for a in self.x_offset],
                "x_scale": [float(a) for a in self.x_scale], "v_offset": float(self.v_offset),
                "v_scale": float(self.v_scale), "sample_rate_hz": float(self.sample_rate_hz)}


def _numbers(v) -> bool:
    try:
        return len(v) > 0 and all(isinstance(a, (int, float, np.floating, np.integer)) and not isinstance(a, bool)
                                  for a in v)
    except TypeError:
        return False


def unpack(c, m: int):
    """c = [W1, W2, W3, B1, b2] (Eq. 5's C) -> (W1, W2, W3, B1, b2)."""
    c = np.asarray(c, dtype=float)
    return c[:m], c[m:2 * m], c[2 * m:3 * m], c[3 * m:4 * m], float(c[4 * m])


def network(c, m: int, x1, x2):
    """Eq. 5 on scaled inputs x1 (p) and x2 (g), arrays (N,): returns (y (N,), hidden activations (N, m))."""
    W1, W2, W3, B1, b2 = unpack(c, m)
    a = sigmoid(np.outer(x1, W1) + np.outer(x2, W2) + B1)
    return a @ W3 + b2, a


def network_jacobian(c, m: int, x1, x2):
    """dy/dc (N, 4m + 1) of Eq. 5, analytic: [σ' W3 x1, σ' W3 x2, σ, σ' W3, 1] (σ' = σ (1 - σ))."""
    W1, W2, W3, B1, b2 = unpack(c, m)
    _, a = network(c, m, x1, x2)
    ds = a * (1.0 - a) * W3
    return np.hstack([ds * np.asarray(x1)[:, None], ds * np.asarray(x2)[:, None], a, ds,
                      np.ones((len(a), 1))])


class DBPNN:
    """The DBPNN inverse of seed 001 (Eq. 5 on the expanded input space (p, RAIO g)): p [µm] -> v.

    ``step(p)`` runs the RAIO on p and the network on (p, g); ``run(ps)`` the same over a fresh sequence.
    ``run_rate_hz`` converts Δp to the identification rate (module note)."""

    def __init__(self, params: DBPNNParams, run_rate_hz: float | None = None):
        self.p = params.validate()
        self.raio = RAIO(self.p.d1, self.p.d2, self.p.sample_rate_hz, run_rate_hz)
        self._c = np.asarray(self.p.weights, dtype=float)
        self._xo = np.asarray(self.p.x_offset, dtype=float)
        self._xs = np.asarray(self.p.x_scale, dtype=float)

    def reset(self):
        self.raio.reset()

    def _eval(self, p, g):
        x1 = (np.atleast_1d(p) - self._xo[0]) * self._xs[0]
        x2 = (np.atleast_1d(g) - self._xo[1]) * self._xs[1]
        y, _ = network(self._c, self.p.hidden, x1, x2)
        return self.p.v_offset + self.p.v_scale * y

    def step(self, p: float) -> float:
        g = self.raio.step(p)
        return float(self._eval(float(p), g)[0])

    def run(self, ps) -> np.ndarray:
        ps = np.asarray(ps, dtype=float)
        g = self.raio.run(ps)
        return self._eval(ps, g)


# --- Eqs. 12-14: the MRPI inverse -----------------------------------------------------------------------

def mrpi_operators(ps, thresholds, alpha: float, beta: float, rate_scale: float = 1.0) -> np.ndarray:
    """H_ri[p](l) of Eq. 14 as read here (module note), (T, N1):

    ``H(l) = max{p(l) - α|Δp(l)| - r_i, min{p(l) + β|Δp(l)| + r_i, H(l-1)}}``,  Δp(0) = 0 and H(-1) = 0
    (so H(0) is the play operator's initial state, seed 000 Eq. 5).  ``rate_scale`` = fs_model / fs_run
    multiplies Δp (module note)."""
    ps = np.asarray(ps, dtype=float)
    r = np.asarray(thresholds, dtype=float)
    out = np.empty((ps.size, r.size))
    h = np.zeros(r.size)
    prev = ps[0] if ps.size else 0.0
    for l, p in enumerate(ps):
        a = abs(p - prev) * rate_scale
        prev = p
        h = np.maximum(p - alpha * a - r, np.minimum(p + beta * a + r, h))
        out[l] = h
    return out


def mrpi_thresholds(n_ops: int, p_max: float) -> list:
    """r_i = (i - 1) / N1 ||p||_∞, i = 1..N1 (Eq. 14's initialisation, on the operators' input p)."""
    return [float(i) / n_ops * float(p_max) for i in range(n_ops)]


@dataclass
class MRPIParams:
    """The MRPI inverse's model-file parameters (``inverse: {type: mrpi, ...}``): Eq. 13's b = [b1, b2]
    (v = b1 p^3 + b2 p + ...), Eq. 12's q (one per operator), Eq. 14's α, β and thresholds r_i [µm], and
    the rate Δp was counted at."""

    b: list
    q: list
    alpha: float
    beta: float
    thresholds: list
    sample_rate_hz: float = 5000.0

    def validate(self) -> "MRPIParams":
        if not _numbers(self.b) or len(self.b) != 2 or not all(math.isfinite(float(v)) for v in self.b):
            raise ValueError("b must be two finite numbers [b1, b2] (Eq. 13: b1 p^3 + b2 p)")
        if not _numbers(self.q) or not all(math.isfinite(float(v)) for v in self.q):
            raise ValueError("q must be a non-empty list of finite numbers (Eq. 12)")
        if not _numbers(self.thresholds) or len(self.thresholds) != len(self.q):
            raise ValueError(f"thresholds must be as many numbers as q ({len(self.q)})")
        r = [float(v) for v in self.thresholds]
        if not all(math.isfinite(v) and v >= 0 for v in r):
            raise ValueError("thresholds must be finite and >= 0")
        _finite("alpha", self.alpha, 0.0)
        _finite("beta", self.beta, 0.0)
        _rate("sample_rate_hz", self.sample_rate_hz)
        self.b = [float(v) for v in self.b]
        self.q = [float(v) for v in self.q]
        self.thresholds = r
        self.alpha, self.beta = float(self.alpha), float(self.beta)
        return self

    def to_dict(self) -> dict:
        return {"b": list(self.b), "q": list(self.q), "alpha": self.alpha, "beta": self.beta,
                "thresholds": list(self.thresholds), "sample_rate_hz": float(self.sample_rate_hz)}


#: the paper's identified MRPI (§3.1): N1 = 10, b, α, β and q as printed; its thresholds need ||p||_∞
MRPI_PAPER = {"b": [0.0003, 0.6871], "alpha": 2.7295, "beta": 2.1034,
              "q": [-0.0868, 0.0528, -0.1694, -0.0115, -0.0285, 0.0235, -0.1736, 0.0571, 0.0069, -0.0973],
              "sample_rate_hz": 5000.0}


def mrpi_paper(p_max: float = 17.4) -> MRPIParams:
    """The paper's MRPI as a preset, its thresholds on ``p_max`` [µm] (the stage's 17.4 µm by default)."""
    d = dict(MRPI_PAPER)
    return MRPIParams(thresholds=mrpi_thresholds(len(d["q"]), p_max), **d).validate()


class MRPI:
    """The MRPI inverse (Eqs. 12-14): ``v = b1 p^3 + b2 p + sum_i q_i H_ri[p]``, p [µm] -> v."""

    def __init__(self, params: MRPIParams, run_rate_hz: float | None = None):
        self.p = params.validate()
        fs_r = self.p.sample_rate_hz if run_rate_hz is None else _rate("run_rate_hz", run_rate_hz)
        self.rate_scale = self.p.sample_rate_hz / fs_r
        self._r = np.asarray(self.p.thresholds)
        self._q = np.asarray(self.p.q)
        self.reset()

    def reset(self):
        self.h = np.zeros(self._r.size)
        self.prev = None

    def step(self, p: float) -> float:
        p = float(p)
        if not math.isfinite(p):
            raise ValueError(f"MRPI input must be finite (got {p})")
        a = 0.0 if self.prev is None else abs(p - self.prev) * self.rate_scale
        self.prev = p
        self.h = np.maximum(p - self.p.alpha * a - self._r, np.minimum(p + self.p.beta * a + self._r, self.h))
        b1, b2 = self.p.b
        return float(b1 * p ** 3 + b2 * p + self._q @ self.h)

    def run(self, ps) -> np.ndarray:
        self.reset()
        ps = np.asarray(ps, dtype=float)
        H = mrpi_operators(ps, self._r, self.p.alpha, self.p.beta, self.rate_scale)
        b1, b2 = self.p.b
        if ps.size:
            self.h, self.prev = H[-1].copy(), float(ps[-1])
        return b1 * ps ** 3 + b2 * ps + H @ self._q


__all__ = ["DBPNN", "DBPNNParams", "MRPI", "MRPIParams", "MRPI_PAPER", "RAIO", "mrpi_operators", "mrpi_paper",
           "mrpi_thresholds", "network", "network_jacobian", "sigmoid", "unpack"]
