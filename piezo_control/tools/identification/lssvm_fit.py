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

from piezo_control.core.models.preisach_lssvm import LSSVM, rbf_kernel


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


__all__ = ["fit_lssvm", "pso"]
