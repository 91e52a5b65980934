"""Seed 002's modified Preisach model: stop operators (Eqs. 6–8) whose outputs, with the input's rate,
feed a least-squares SVM regression (Eqs. 9–19) with an RBF kernel.  This module evaluates a fitted
model; fitting (the KKT system of Eq. 16, the particle swarm of Eq. 20) is in
``piezo_control.tools.identification.lssvm_fit``.

Where the print is wrong or silent, and what we do:

* Eq. 6 prints the thresholds ``r_i = i / ((n + 1) |x|_max)``, which shrink as the input range grows and
  are not in the input's unit; the thresholds of n stop operators spread over the input's range are
  ``r_i = i |x|_max / (n + 1)``, i = 1..n (``stop_thresholds``).
* Eq. 7, the stop operator from rest: ``z_i(0) = E_r[x(0)]``, then per sample ``z_i(k) = E_r[x(k) -
  x(k-1) + z_i(k-1)]`` with ``E_r[.] = min(max(-r, .), r)`` (Eq. 8): the stop operator of r is x minus
  the play operator of r from the same start (a test checks it against ``prandtl_ishlinskii.play_step``).
* Eq. 18 prints the RBF kernel with the norm unsquared, ``exp(-||z - z_k|| / σ^2)``; LS-SVMlab (the
  toolbox the paper used, its ``RBF_kernel``) squares it, ``exp(-||z - z_k||^2 / σ^2)``, and Table 1's
  σ^2 = 3.135 is that toolbox's σ^2: we square it.
* The features are the n stop outputs and the input's rate (§3.2: "we included the derivative of the
  input"), each feature scaled by a fixed factor stored with the model (``feature_scale``: 1 / its standard
  deviation over the training rows, as LS-SVMlab's default preprocessing standardises its inputs), so
  that σ^2 has the toolbox's meaning.  The rate is the input's time derivative in units per second, so
  that a model identified at a DAQ's rate runs at the loop's: stepping (``step``, ``run``) it is the
  backward difference at the rate the model runs at (``fs``: at a 20 kHz loop within 0.05 degrees of the
  derivative of a 5 Hz signal); identifying from records at 50 Hz (§3.3: 0.02 s), where the backward
  difference of a 5 Hz sine lags 18 degrees, it is the centred five-point difference (``rate(...,
  centred=True)``: 0.5 % low at 5 Hz, no lag; offline, it may look ahead).  The rate the model was
  identified at is kept as ``fit_fs``.
* Stepping, the rate is clipped to the largest the training rows had (their support vectors' rate
  column): far from every support vector an RBF model returns its bias (23.8 V for the shipped inverse),
  and a step in the reference is a rate of thousands of µm/s at 20 kHz.  Within the training range
  nothing changes.
"""
from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


def stop_thresholds(n: int, x_max: float) -> np.ndarray:
    """r_i = i |x|_max / (n + 1), i = 1..n (Eq. 6 as it must read)."""
    n = int(n)
    if n < 1:
        raise ValueError(f"the number of stop operators must be >= 1 (got {n})")
    if not (math.isfinite(x_max) and x_max > 0):
        raise ValueError(f"|x|_max must be finite and > 0 (got {x_max})")
    return np.arange(1, n + 1, dtype=float) * float(x_max) / (n + 1)


class StopOperators:
    """n stop operators E_r (Eqs. 7–8) on one input: ``step(x)`` -> z (n,); ``run(xs)`` -> (T, n)."""

    def __init__(self, thresholds):
        self.r = np.asarray(thresholds, dtype=float)
        if self.r.ndim != 1 or self.r.size == 0 or not np.all(np.isfinite(self.r)) or np.any(self.r <= 0):
            raise ValueError("stop thresholds must be a non-empty list of finite positive numbers")
        self.reset()

    def reset(self):
        self.z = None
        self.x = 0.0

    def step(self, x: float) -> np.ndarray:
        x = float(x)
        if self.z is None:
            self.z = np.clip(np.full(self.r.size, x), -self.r, self.r)            # z(0) = E_r[x(0)]
        else:
            self.z = np.clip(x - self.x + self.z, -self.r, self.r)                # Eq. 7
        self.x = x
        return self.z.copy()

    def run(self, xs) -> np.ndarray:
        xs = np.asarray(xs, dtype=float)
        out = np.empty((xs.size, self.r.size))
        for k, x in enumerate(xs):
            out[k] = self.step(x)
        return out


def sq_distances(A, B, b_sq=None) -> np.ndarray:
    """||a_i - b_j||^2 for the rows of A (N, d) and B (M, d) -> (N, M), clamped at 0 (rounding); ``b_sq``:
    B's squared row norms when already known."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    b_sq = np.sum(B * B, axis=1) if b_sq is None else b_sq
    return np.maximum(np.sum(A * A, axis=1)[:, None] + b_sq[None, :] - 2.0 * A @ B.T, 0.0)


def rbf_kernel(A, B, sigma2: float) -> np.ndarray:
    """K_ij = exp(-||a_i - b_j||^2 / σ^2) (Eq. 18 with LS-SVMlab's square), A (N, d), B (M, d) -> (N, M)."""
    return np.exp(-sq_distances(A, B) / float(sigma2))


@dataclass
class LSSVM:
    """A fitted LS-SVM regression (Eq. 19): ``y(z) = sum_k α_k K(z, z_k) + b``."""

    support: np.ndarray          # (N, d) the training inputs z_k
    alpha: np.ndarray            # (N,)
    b: float
    sigma2: float
    C: float = field(default=math.nan)     # the regularisation it was fitted with (a record)
    _sq: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)   # |z_k|^2, for predict

    def validate(self) -> "LSSVM":
        self.support = np.atleast_2d(np.asarray(self.support, dtype=float))
        self.alpha = np.asarray(self.alpha, dtype=float).ravel()
        if self.support.shape[0] != self.alpha.size or self.alpha.size == 0:
            raise ValueError(f"lssvm: {self.support.shape[0]} support vectors but {self.alpha.size} multipliers")
        if not (np.all(np.isfinite(self.support)) and np.all(np.isfinite(self.alpha)) and math.isfinite(self.b)):
            raise ValueError("lssvm: support vectors, multipliers and bias must be finite")
        if not (math.isfinite(self.sigma2) and self.sigma2 > 0):
            raise ValueError(f"lssvm: sigma2 must be finite and > 0 (got {self.sigma2})")
        self._sq = np.sum(self.support * self.support, axis=1)
        self.support = np.ascontiguousarray(self.support)
        # one row's Eq. 19 as exp(c + G f - f.f / σ²) . α + b (``predict_one``): the same kernel, fewer passes
        self._c = -self._sq / self.sigma2
        self._G = np.ascontiguousarray(self.support * (2.0 / self.sigma2))
        return self

    def predict_one(self, f) -> float:
        """Eq. 19 for one feature vector f (d,): ``predict(f[None])[0]`` in one matrix-vector product."""
        arg = self._c + self._G @ f
        arg -= float(f @ f) / self.sigma2
        np.minimum(arg, 0.0, out=arg)          # d² >= 0, as rbf_kernel clamps it
        return float(np.exp(arg, out=arg) @ self.alpha) + self.b

    def predict(self, Z) -> np.ndarray:
        """Eq. 19 for each row of Z (M, d) (the kernel of ``rbf_kernel``, with the support vectors' norms
        computed once)."""
        return np.exp(-sq_distances(Z, self.support, self._sq) / self.sigma2) @ self.alpha + self.b


def rate(x, fs: float, centred: bool = False) -> np.ndarray:
    """dx/dt of a record at ``fs``: the backward difference (the first sample's rate 0), as ``step`` does;
    ``centred``: the five-point centred difference ``(x[k-2] - 8 x[k-1] + 8 x[k+1] - x[k+2]) / 12 T``
    (second order at the two samples of each end), for identifying at a DAQ's low rate (module note)."""
    x = np.asarray(x, dtype=float)
    if not centred or x.size < 5:
        return np.r_[0.0, np.diff(x)] * float(fs) if x.size else x.copy()
    r = np.gradient(x, edge_order=2)
    r[2:-2] = (x[:-4] - 8.0 * x[1:-3] + 8.0 * x[3:-1] - x[4:]) / 12.0
    return r * float(fs)


def features(stops: np.ndarray, x, fs: float, scale, centred: bool = False) -> np.ndarray:
    """The regression's inputs: the stop outputs (T, n) and the input's rate (``rate``), each column times
    ``scale`` (n + 1,)."""
    return np.column_stack([stops, rate(x, fs, centred)]) * np.asarray(scale, dtype=float)


class PreisachLSSVM:
    """The modified Preisach model of Fig. 8 as a small stateful object: x -> y.  ``step(x)``, ``run(xs)``,
    ``reset()``.  Its thresholds and feature scale are the ones it was fitted with; ``fs`` is the rate it
    runs at (the rate's backward difference), ``fit_fs`` the one it was identified at (default ``fs``)."""

    def __init__(self, thresholds, lssvm: LSSVM, feature_scale, fs: float, fit_fs: float | None = None):
        self.stops = StopOperators(thresholds)
        self.lssvm = lssvm.validate()
        self.scale = np.asarray(feature_scale, dtype=float)
        if self.scale.shape != (self.stops.r.size + 1,) or not np.all(np.isfinite(self.scale)):
            raise ValueError(f"feature_scale must hold {self.stops.r.size + 1} finite numbers (the stops and the rate)")
        if self.lssvm.support.shape[1] != self.scale.size:
            raise ValueError(f"the support vectors have {self.lssvm.support.shape[1]} features, the model "
                             f"{self.scale.size} ({self.stops.r.size} stops and the rate)")
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"the model's sample rate must be finite and > 0 (got {fs})")
        self.fs = float(fs)
        self.fit_fs = float(fs if fit_fs is None else fit_fs)
        self._f = np.empty(self.scale.size)
        self.rate_max = float(np.max(np.abs(self.lssvm.support[:, -1])))     # scaled, as the features are
        self.reset()

    def at_rate(self, fs: float) -> "PreisachLSSVM":
        """The same model run at ``fs`` (fresh state)."""
        return PreisachLSSVM(self.stops.r, self.lssvm, self.scale, fs, self.fit_fs)

    def reset(self):
        self.stops.reset()
        self.prev = None

    def step(self, x: float) -> float:
        x = float(x)
        f = self._f
        f[:-1] = self.stops.step(x)
        f[-1] = 0.0 if self.prev is None else (x - self.prev) * self.fs
        self.prev = x
        f *= self.scale
        f[-1] = min(max(f[-1], -self.rate_max), self.rate_max)
        return self.lssvm.predict_one(f)

    def run(self, xs) -> np.ndarray:
        """``step`` over xs, from the present state (vectorised)."""
        xs = np.asarray(xs, dtype=float)
        if xs.size == 0:
            return xs.copy()
        r = np.empty(xs.size)
        r[0] = 0.0 if self.prev is None else (xs[0] - self.prev) * self.fs
        r[1:] = np.diff(xs) * self.fs
        Z = np.column_stack([self.stops.run(xs), r]) * self.scale
        np.clip(Z[:, -1], -self.rate_max, self.rate_max, out=Z[:, -1])
        self.prev = float(xs[-1])
        return self.lssvm.predict(Z)


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_sidecar(path, model: "PreisachLSSVM") -> str:
    """The model's arrays (thresholds, support vectors, multipliers, bias, σ², C, feature scale, and as
    ``fs`` the rate it was identified at) in an ``.npz`` (written through a temporary file and a rename);
    returns its sha256, which the model file records next to the sidecar's name."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp.npz")
    m = model.lssvm
    try:
        np.savez(tmp, thresholds=model.stops.r, support=m.support, alpha=m.alpha, b=np.float64(m.b),
                 sigma2=np.float64(m.sigma2), C=np.float64(m.C), feature_scale=model.scale, fs=np.float64(model.fit_fs))
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
    return file_sha256(p)


def load_sidecar(path, sha256: str, fs: float | None = None) -> "PreisachLSSVM":
    """The model of a sidecar, after checking that it is the file the model file names (its sha256), run
    at ``fs`` (default: the rate it was identified at); ValueError with one line otherwise."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"sidecar {p} is missing")
    got = file_sha256(p)
    if not isinstance(sha256, str) or got != sha256:
        raise ValueError(f"sidecar {p} does not match its model file (sha256 {got[:12]}..., the model file "
                         f"records {str(sha256)[:12]}...)")
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in ("thresholds", "support", "alpha", "b", "sigma2", "C", "feature_scale", "fs")}
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"sidecar {p}: not a Preisach LS-SVM model ({exc})") from None
    lssvm = LSSVM(d["support"], d["alpha"], float(d["b"]), float(d["sigma2"]), float(d["C"]))
    fit_fs = float(d["fs"])
    return PreisachLSSVM(d["thresholds"], lssvm, d["feature_scale"], fit_fs if fs is None else float(fs), fit_fs)


__all__ = ["LSSVM", "PreisachLSSVM", "StopOperators", "features", "file_sha256", "load_sidecar", "rate",
           "rbf_kernel", "save_sidecar", "sq_distances", "stop_thresholds"]
