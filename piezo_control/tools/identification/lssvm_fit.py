"""Seed 002's identification tools: the LS-SVM's KKT system (Eq. 16) and the particle swarm (Eq. 20)
that chooses its hyper-parameters C and σ² (Table 1: population 30, 100 iterations, c₁ = c₂ = 2, inertia
0.9 -> 0.4).

* ``fit_lssvm(Z, y, C, sigma2)``: Eq. 16, ``[[0, 1ᵀ], [1, Ω + I/C]] [b; α] = [0; y]`` with Ω the RBF
  kernel matrix (``core.models.preisach_lssvm.rbf_kernel``), solved by ``scipy.linalg.solve(assume_a=
  'sym')`` (symmetric indefinite: LDLᵀ).
* ``pso(f, bounds, ...)``: Eq. 20, ``v = η v + c₁ r₁ (p_best - p) + c₂ r₂ (g_best - p)``, ``p = p + v``, η
  falling linearly from 0.9 to 0.4 over the iterations (Table 1's "minimum and maximum inertia").  Not
  printed, and ours: r₁, r₂ drawn per particle and dimension from a seeded generator, the velocity
  clamped to the bounds' width per iteration and the position to the bounds (a particle that leaves them
  is put back on the edge, its velocity there zeroed) — the usual guards without which c₁ = c₂ = 2
  diverges.  ``f`` is called on the whole swarm at once ((P, d) -> (P,)).
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy import linalg

from piezo_control.core.models.preisach_lssvm import (LSSVM, PreisachLSSVM, StopOperators, features, rbf_kernel,
                                                      stop_thresholds)


def fit_lssvm(Z, y, C: float, sigma2: float) -> LSSVM:
    """The LS-SVM of Eqs. 10–16 on inputs Z (N, d) and targets y (N,)."""
    Z = np.atleast_2d(np.asarray(Z, dtype=float))
    y = np.asarray(y, dtype=float).ravel()
    if Z.shape[0] != y.size or y.size < 2:
        raise ValueError(f"the LS-SVM needs as many targets as input rows, at least 2 (got {Z.shape[0]} and {y.size})")
    if not (np.all(np.isfinite(Z)) and np.all(np.isfinite(y))):
        raise ValueError("the LS-SVM's data must be finite")
    for name, v in (("C", C), ("sigma2", sigma2)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0 (got {v})")
    n = y.size
    A = np.empty((n + 1, n + 1))
    A[0, 0] = 0.0
    A[0, 1:] = A[1:, 0] = 1.0
    A[1:, 1:] = rbf_kernel(Z, Z, sigma2) + np.eye(n) / C
    sol = linalg.solve(A, np.r_[0.0, y], assume_a="sym")
    return LSSVM(support=Z, alpha=sol[1:], b=float(sol[0]), sigma2=float(sigma2), C=float(C)).validate()


def pso(f, bounds, n_particles: int = 30, iterations: int = 100, c1: float = 2.0, c2: float = 2.0,
        inertia=(0.9, 0.4), seed: int = 0) -> tuple[np.ndarray, float, dict]:
    """Minimise f over the box ``bounds`` [(lo, hi), ...] by Eq. 20's particle swarm.

    Returns (best position, best value, report: ``nfev``, ``history`` (g_best value per iteration),
    ``fit_s``, ``seed``)."""
    lo = np.array([b[0] for b in bounds], dtype=float)
    hi = np.array([b[1] for b in bounds], dtype=float)
    if lo.size == 0 or not np.all(hi > lo):
        raise ValueError("pso needs bounds (lo, hi) with lo < hi in every dimension")
    if n_particles < 2 or iterations < 1:
        raise ValueError("pso needs at least 2 particles and 1 iteration")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    d = lo.size
    span = hi - lo
    p = lo + rng.random((n_particles, d)) * span
    v = (rng.random((n_particles, d)) - 0.5) * span * 0.1
    fp = np.asarray(f(p), dtype=float)
    nfev = n_particles
    fp = np.where(np.isfinite(fp), fp, np.inf)
    pbest, fbest = p.copy(), fp.copy()
    g = int(np.argmin(fbest))
    history = []
    w0, w1 = inertia
    for it in range(iterations):
        eta = w0 + (w1 - w0) * it / max(iterations - 1, 1)
        r1, r2 = rng.random((n_particles, d)), rng.random((n_particles, d))
        v = eta * v + c1 * r1 * (pbest - p) + c2 * r2 * (pbest[g] - p)          # Eq. 20
        v = np.clip(v, -span, span)
        p = p + v
        out = (p < lo) | (p > hi)
        p = np.clip(p, lo, hi)
        v[out] = 0.0
        fp = np.asarray(f(p), dtype=float)
        nfev += n_particles
        fp = np.where(np.isfinite(fp), fp, np.inf)
        better = fp < fbest
        pbest[better], fbest[better] = p[better], fp[better]
        g = int(np.argmin(fbest))
        history.append(float(fbest[g]))
    return pbest[g].copy(), float(fbest[g]), {"nfev": nfev, "history": history, "fit_s": time.perf_counter() - t0,
                                             "seed": int(seed)}





#: PSO's search box for (log10 C, log10 σ²) (Table 1's C = 3.81e3 and σ² = 3.135 lie well inside)
LOG_BOUNDS = ((0.0, 6.0), (-2.0, 3.0))


def preisach_features(x, fs: float, n_ops: int, x_max: float, rate_ref: float):
    """(thresholds, feature scale, Z) for an input record x: the stop outputs of Eq. 6's thresholds and the
    input's rate, the rate scaled by x_max / rate_ref so that its column spans about what a stop does."""
    r = stop_thresholds(n_ops, x_max)
    scale = np.r_[np.ones(n_ops), x_max / rate_ref]
    return r, scale, features(StopOperators(r).run(x), x, fs, scale)


def fit_preisach_lssvm(train, validation, fs: float, n_ops: int = 55, pso_options: dict | None = None,
                       seed: int = 0):
    """Seed 002's modified Preisach model (Fig. 8) from records: ``train`` and ``validation`` are lists of
    (x, y) arrays at ``fs`` (the model's input and output: (u, d) for the forward model, (d, u) for the
    inverse, §4.1).  C and σ² by ``pso`` on the validation records' RMSE (Table 1's population, iterations,
    c₁, c₂ and inertia unless ``pso_options`` says otherwise), searched in log10 over ``LOG_BOUNDS``; each
    record's stop operators start from rest at its first sample.

    Returns (PreisachLSSVM, report: ``C``, ``sigma2``, ``bias``, ``train_rmse``, ``validation_rmse`` (one per
    record), ``n_support``, ``pso`` (the swarm's report), ``fit_s``)."""
    t0 = time.perf_counter()
    if not train or not validation:
        raise ValueError("the Preisach LS-SVM needs at least one training and one validation record")
    recs = [(np.asarray(x, dtype=float), np.asarray(y, dtype=float)) for x, y in list(train) + list(validation)]
    for x, y in recs:
        if x.shape != y.shape or x.ndim != 1 or x.size < 3 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("each record needs finite input and output of one length (at least 3 samples)")
    x_max = max(float(np.max(np.abs(x))) for x, _ in recs)
    rate_ref = max(float(np.max(np.abs(np.diff(x)))) * fs for x, _ in recs)
    if not (x_max > 0 and rate_ref > 0):
        raise ValueError("the input must move")
    feats = [preisach_features(x, fs, n_ops, x_max, rate_ref) for x, _ in recs]
    r, scale = feats[0][0], feats[0][1]
    nt = len(train)
    Zt = np.vstack([f[2] for f in feats[:nt]])
    yt = np.concatenate([y for _, y in recs[:nt]])
    Zv = [f[2] for f in feats[nt:]]
    yv = [y for _, y in recs[nt:]]

    def val_rmse(m):
        return [float(np.sqrt(np.mean((m.predict(Z) - y) ** 2))) for Z, y in zip(Zv, yv)]

    def cost(P):
        out = np.empty(P.shape[0])
        for i, (lc, ls) in enumerate(P):
            try:
                out[i] = float(np.mean(val_rmse(fit_lssvm(Zt, yt, 10.0 ** lc, 10.0 ** ls))))
            except (ValueError, np.linalg.LinAlgError):
                out[i] = np.inf
        return out

    opts = dict(pso_options or {})
    best, _, rep = pso(cost, LOG_BOUNDS, seed=seed, **opts)
    C, s2 = 10.0 ** best[0], 10.0 ** best[1]
    lssvm = fit_lssvm(Zt, yt, C, s2)
    model = PreisachLSSVM(r, lssvm, scale, fs)
    return model, {"C": C, "sigma2": s2, "bias": lssvm.b, "n_support": int(yt.size),
                   "train_rmse": float(np.sqrt(np.mean((lssvm.predict(Zt) - yt) ** 2))),
                   "validation_rmse": val_rmse(lssvm), "pso": {k: v for k, v in rep.items() if k != "history"},
                   "fit_s": time.perf_counter() - t0}

__all__ = ["LOG_BOUNDS", "fit_lssvm", "fit_preisach_lssvm", "preisach_features", "pso"]
