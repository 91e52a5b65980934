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
from pathlib import Path

import numpy as np
from scipy import linalg

from piezo_control.core.modelfile import dump_model
from piezo_control.core.models.preisach_lssvm import (LSSVM, PreisachLSSVM, StopOperators, features, rbf_kernel,
                                                      save_sidecar, sq_distances, stop_thresholds)
from piezo_control.tools.outputs import output_files
from piezo_control.tools.parallel import fork_map, usable_cores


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


#: PSO's search box for (log10 C, log10 σ²) (Table 1's C = 3.81e3 and σ² = 3.135 lie well inside; σ² on
#: standardised features, ``standard_scale``)
LOG_BOUNDS = ((0.0, 7.0), (-2.0, 4.0))


def preisach_features(x, fs: float, n_ops: int, x_max: float):
    """(thresholds, Z) for an input record x at ``fs``: the stop outputs of Eq. 6's thresholds and the input's
    rate (the centred difference: ``preisach_lssvm``'s note), unscaled."""
    r = stop_thresholds(n_ops, x_max)
    return r, features(StopOperators(r).run(x), x, fs, np.ones(n_ops + 1), centred=True)


def standard_scale(Z) -> np.ndarray:
    """1 / the standard deviation of each feature over the training rows (LS-SVMlab's default
    'preprocess' standardises the inputs: the kernel is shift-invariant, so only the scale matters; a
    constant column keeps scale 1), so that σ² means what the toolbox's does."""
    sd = np.std(Z, axis=0)
    return np.where(sd > 1e-12 * max(float(np.max(sd)), 1e-300), 1.0 / np.where(sd > 0, sd, 1.0), 1.0)


def record_rmse(model: PreisachLSSVM, x, y, fs: float) -> float:
    """The RMSE of ``model`` on a record (x, y) at ``fs``, its stop operators from rest at the first sample,
    the rate as identification reads it (centred): how a held-out record is scored."""
    x = np.asarray(x, dtype=float)
    Z = features(StopOperators(model.stops.r).run(x), x, fs, model.scale, centred=True)
    return float(np.sqrt(np.mean((model.lssvm.predict(Z) - np.asarray(y, dtype=float)) ** 2)))


def _cholesky_fit(K, y, C):
    """Eq. 16 through the Schur complement of its bordered matrix: with A = Ω + I/C (positive definite)
    factored once, b = 1ᵀA⁻¹y / 1ᵀA⁻¹1 and α = A⁻¹(y - b 1) — the same solution as ``fit_lssvm``'s LDLᵀ
    (a test checks it), in half the time: the swarm's cost."""
    A = K + np.eye(y.size) / C
    f = linalg.cho_factor(A, lower=True, check_finite=False)
    s = linalg.cho_solve(f, np.column_stack([y, np.ones_like(y)]), check_finite=False)
    b = s[:, 0].sum() / s[:, 1].sum()
    return s[:, 0] - b * s[:, 1], float(b)


def cv_rmse(D2, y, folds, C: float, sigma2: float) -> float:
    """The pooled RMSE of ``folds`` (lists of row indices) each predicted by the LS-SVM fitted on the other
    rows, from the rows' squared distances D2 (N, N): the swarm's objective."""
    K = np.exp(D2 * (-1.0 / sigma2))
    sse, n = 0.0, 0
    for test in folds:
        keep = np.ones(y.size, dtype=bool)
        keep[test] = False
        alpha, b = _cholesky_fit(K[np.ix_(keep, keep)], y[keep], C)
        e = K[np.ix_(test, keep)] @ alpha + b - y[test]
        sse += float(e @ e)
        n += len(test)
    return math.sqrt(sse / n)


def fit_preisach_lssvm(train, fs: float, n_ops: int = 55, folds: int = 3, pso_options: dict | None = None,
                       seed: int = 0, held_out=()):
    """Seed 002's modified Preisach model (Fig. 8) from records: ``train`` and ``held_out`` are lists of
    (x, y) arrays at ``fs`` (the model's input and output: (u, d) for the forward model, (d, u) for the
    inverse, §4.1).  C and σ² by ``pso`` (Table 1's population, iterations, c₁, c₂ and inertia unless
    ``pso_options`` says otherwise), searched in log10 over ``LOG_BOUNDS``, on the training rows' ``folds``-
    fold cross-validated RMSE (contiguous folds in time: neighbouring samples are near copies, and a
    random split would reward interpolating between them) — LS-SVMlab's ``tunelssvm`` tunes on a
    cross-validation too; the held-out records are never seen by the fit.  Each record's stop operators
    start from rest at its first sample; the final LS-SVM is fitted on all training rows by ``fit_lssvm``.

    Returns (PreisachLSSVM at ``fs``, report: ``C``, ``sigma2``, ``bias``, ``n_support``, ``train_rmse``,
    ``cv_rmse``, ``held_out_rmse`` (one per held-out record, the model run from rest on it as
    identification reads it: centred rate), ``pso`` (the swarm's report), ``fit_s``)."""
    t0 = time.perf_counter()
    if not train:
        raise ValueError("the Preisach LS-SVM needs at least one training record")
    if not (isinstance(folds, int) and folds >= 2):
        raise ValueError(f"folds must be an integer >= 2 (got {folds})")
    recs = [(np.asarray(x, dtype=float), np.asarray(y, dtype=float)) for x, y in list(train) + list(held_out)]
    for x, y in recs:
        if x.shape != y.shape or x.ndim != 1 or x.size < 5 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("each record needs finite input and output of one length (at least 5 samples)")
    nt = len(train)
    x_max = max(float(np.max(np.abs(x))) for x, _ in recs[:nt])
    if not (x_max > 0 and max(float(np.ptp(x)) for x, _ in recs[:nt]) > 0):
        raise ValueError("the training input must move")
    feats = [preisach_features(x, fs, n_ops, x_max) for x, _ in recs]
    r = feats[0][0]
    scale = standard_scale(np.vstack([f[1] for f in feats[:nt]]))
    feats = [(f[0], f[1] * scale) for f in feats]
    Zt = np.vstack([f[1] for f in feats[:nt]])
    yt = np.concatenate([y for _, y in recs[:nt]])
    if yt.size < 2 * folds:
        raise ValueError(f"{yt.size} training samples are too few for {folds} folds")
    fold_idx = np.array_split(np.arange(yt.size), folds)
    D2 = sq_distances(Zt, Zt)

    def cost(P):
        out = np.empty(P.shape[0])
        for i, (lc, ls) in enumerate(P):
            try:
                out[i] = cv_rmse(D2, yt, fold_idx, 10.0 ** lc, 10.0 ** ls)
            except (ValueError, np.linalg.LinAlgError):
                out[i] = np.inf
        return out

    opts = dict(pso_options or {})
    best, best_cv, rep = pso(cost, LOG_BOUNDS, seed=seed, **opts)
    C, s2 = 10.0 ** best[0], 10.0 ** best[1]
    lssvm = fit_lssvm(Zt, yt, C, s2)
    model = PreisachLSSVM(r, lssvm, scale, fs)
    held = [record_rmse(model, x, y, fs) for x, y in recs[nt:]]
    return model, {"C": C, "sigma2": s2, "bias": lssvm.b, "n_support": int(yt.size), "folds": folds,
                   "train_rmse": float(np.sqrt(np.mean((lssvm.predict(Zt) - yt) ** 2))), "cv_rmse": best_cv,
                   "held_out_rmse": held, "pso": {k: v for k, v in rep.items() if k != "history"},
                   "fit_s": time.perf_counter() - t0}


def fit_forward_and_inverse(train, held_out, fs: float, n_ops: int = 55, folds: int | None = None,
                            pso_options: dict | None = None, seed: int = 0, out_gain: float = 1.0,
                            jobs: int | None = None) -> dict:
    """Both of §3–4.1's models from (u, d) records at ``fs``: the forward one u -> d / ``out_gain`` (the block
    before linear dynamics of DC gain ``out_gain``) and the inverse d -> u (input and output swapped), each by
    ``fit_preisach_lssvm`` (``folds`` default: one per training record, at least 2), in two processes when
    two cores are free.  Returns {"forward": (model, report), "inverse": (model, report), "fit_s", "pso",
    "seed"}; the forward report's ``*_um`` entries are in the data's output unit (times ``out_gain``)."""
    t0 = time.perf_counter()
    folds = max(2, len(train)) if folds is None else int(folds)
    tasks = [([(u, d / out_gain) for u, d in train], [(u, d / out_gain) for u, d in held_out]),
             ([(d, u) for u, d in train], [(d, u) for u, d in held_out])]

    def fit(i):
        tr, ho = tasks[i]
        return fit_preisach_lssvm(tr, fs, n_ops=n_ops, folds=folds, pso_options=pso_options, seed=seed, held_out=ho)

    (fwd, frep), inv = fork_map(fit, 2, usable_cores() if jobs is None else jobs)
    frep = dict(frep, held_out_rmse_um=[out_gain * v for v in frep["held_out_rmse"]], bias_um=out_gain * frep["bias"],
                cv_rmse_um=out_gain * frep["cv_rmse"], train_rmse_um=out_gain * frep["train_rmse"])
    return {"forward": (fwd, frep), "inverse": inv, "fit_s": time.perf_counter() - t0,
            "pso": dict(pso_options or {}), "seed": int(seed)}


def sidecar_names(path) -> tuple:
    """The sidecars' file names of a model file MODEL.yaml: (MODEL.forward.npz, MODEL.inverse.npz)."""
    name = Path(path).name
    stem = name[:-5] if name.endswith(".yaml") else name
    return f"{stem}.forward.npz", f"{stem}.inverse.npz"


def write_model_with_sidecars(model: dict, path, forward: PreisachLSSVM, inverse: PreisachLSSVM,
                              extra: tuple = ()) -> tuple:
    """MODEL.yaml and its sidecars MODEL.forward.npz, MODEL.inverse.npz beside it, all or nothing: the model
    dict's ``preisach_lssvm`` block and inverse section get the sidecars' names and sha256.  ``extra``:
    (path, write(tmp_path)) pairs written in the same all-or-nothing step.  Returns the sidecars' names."""
    p = Path(path)
    names = sidecar_names(p)
    extra = list(extra)
    with output_files(p, p.with_name(names[0]), p.with_name(names[1]), *(e[0] for e in extra)) as tmps:
        tm, tf, ti = tmps[:3]
        for (_, write), t in zip(extra, tmps[3:]):
            write(t)
        m = dict(model, blocks=[dict(b) for b in model["blocks"]], inverse=dict(model["inverse"]))
        blk = next(b for b in m["blocks"] if b.get("type") == "preisach_lssvm")
        blk.update(sidecar=names[0], sha256=save_sidecar(tf, forward))
        m["inverse"].update(sidecar=names[1], sha256=save_sidecar(ti, inverse))
        dump_model(m, tm)
    return names


__all__ = ["LOG_BOUNDS", "cv_rmse", "record_rmse", "fit_lssvm", "fit_preisach_lssvm", "fit_forward_and_inverse", "preisach_features", "pso",
           "sidecar_names", "standard_scale", "write_model_with_sidecars"]
