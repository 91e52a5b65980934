"""Identification of seed 001's rate-dependent inverses (numpy / scipy only).

* ``train_dbpnn``: the DBPNN inverse of Eq. 5 trained by the paper's Levenberg–Marquardt algorithm
  (Eqs. 4, 6–8 and the five steps of §2.3): ``C <- C - (J^T J + μ I)^-1 J^T e`` with the analytic
  Jacobian J = de/dc of Eq. 6, μ0 = 0.001, μ × 0.1 after a step that does not raise E (Eq. 4), × 10
  after one that does, at most γ = 150 iterations, stop when E < ε.
  Written in numpy rather than ``scipy.optimize.least_squares(method='lm')``: MINPACK's LM is a
  trust-region method with its own damping rule and stopping tests, so it would not be the paper's
  algorithm, and "150 iterations" would not mean the same thing.  Where the steps are silent: a step
  that raises E is not taken (Step 4 changes μ either way, but keeping a worse C would contradict
  Eq. 8's test on the next iteration); the loop also stops when μ exceeds 1e10 (MATLAB trainlm's mu_max:
  no step of any length lowers E).  The weights start from a seeded Nguyen–Widrow draw (MATLAB's
  default ``initnw``; the print says "randomly"), so the same data and seed give the same weights.
* ``fit_mrpi``: the MRPI inverse of Eqs. 12–14 by least squares: α, β outer (bounded
  ``least_squares``), b and q linear inner (for fixed α, β; a tiny ridge keeps b2 and q1 from cancelling,
  see ``fit_mrpi``), the thresholds from ||p||_∞.

Both learn the *inverse*: the displacement p [µm] in, the hysteresis block's input v [V] out.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy import optimize
from scipy.spatial import cKDTree

from piezo_control.core.models.rate_dependent import (D1_PAPER, D2_PAPER, DBPNN, DBPNNParams, MRPI, MRPIParams,
                                                       RAIO, mrpi_operators, mrpi_thresholds, network,
                                                       network_jacobian)

MU0 = 1.0e-3          # Step 1
MU_UP, MU_DOWN = 10.0, 0.1   # Eq. 8
MAX_ITER = 150        # Step 1: γ
MU_MAX = 1.0e10       # MATLAB trainlm's mu_max (module note)
MRPI_RIDGE = 1e-8   # fit_mrpi: ridge of the linear inner problem (unit-norm columns)


@dataclass
class LMResult:
    c: np.ndarray
    mse: float            # E of Eq. 4 at the returned C (scaled units)
    iterations: int
    history: list         # E after every iteration (taken or not)
    stop: str


def _minmax(x):
    """mapminmax to [-1, 1]: (offset, scale) with (x - offset) * scale in [-1, 1]."""
    lo, hi = float(np.min(x)), float(np.max(x))
    if not hi > lo:
        return lo, 1.0
    return 0.5 * (lo + hi), 2.0 / (hi - lo)


def nguyen_widrow(m: int, n_in: int, rng) -> np.ndarray:
    """Initial c = [W1, W2, W3, B1, b2] (Eq. 5): input weights of norm β = 0.7 m^(1/n_in) per unit in
    random directions, biases spread over [-β, β], output weights in [-0.5, 0.5], b2 = 0."""
    beta = 0.7 * m ** (1.0 / n_in)
    W = rng.uniform(-1.0, 1.0, size=(m, n_in))
    W *= beta / np.maximum(np.linalg.norm(W, axis=1, keepdims=True), 1e-12)
    B1 = beta * np.linspace(-1.0, 1.0, m) * np.sign(W[:, 0]) if m > 1 else np.zeros(1)
    W3 = rng.uniform(-0.5, 0.5, size=m)
    return np.concatenate([W[:, 0], W[:, 1], W3, B1, [0.0]])


def levenberg_marquardt(x1, x2, v, m: int, c0, mu0: float = MU0, max_iter: int = MAX_ITER, eps: float = 0.0) -> LMResult:
    """The paper's LM (Eqs. 6–8, Steps 1–5) on scaled data: minimise E = mean((v - NN(x1, x2))^2)."""
    c = np.asarray(c0, dtype=float).copy()
    y, _ = network(c, m, x1, x2)
    e = v - y
    E = float(np.mean(e * e))
    mu = float(mu0)
    hist, stop, lam = [], "max_iter", 0
    n = c.size
    for lam in range(1, max_iter + 1):
        if E < eps:                                   # Step 2
            stop = "mse"
            break
        J = -network_jacobian(c, m, x1, x2)           # Eq. 6: de/dc (e = v - v_hat)
        A = J.T @ J
        gvec = J.T @ e
        while True:
            try:
                step = np.linalg.solve(A + mu * np.eye(n), gvec)   # Eq. 7
            except np.linalg.LinAlgError:
                step = None
            if step is not None and np.all(np.isfinite(step)):
                break
            mu *= MU_UP
            if mu > MU_MAX:
                break
        if mu > MU_MAX:
            stop = "mu_max"
            break
        c_new = c - step
        y_new, _ = network(c_new, m, x1, x2)
        e_new = v - y_new
        E_new = float(np.mean(e_new * e_new))
        if E_new <= E:                                # Eq. 8
            c, e, E = c_new, e_new, E_new
            mu *= MU_DOWN
        else:
            mu *= MU_UP
        hist.append(E)
        if mu > MU_MAX:
            stop = "mu_max"
            break
    return LMResult(c, E, lam, hist, stop)


def minpack_lm(x1, x2, v, m: int, c0, max_nfev: int = MAX_ITER) -> LMResult:
    """The comparison the issue asks for: ``scipy.optimize.least_squares(method='lm')`` (MINPACK's
    trust-region LM) with the analytic Jacobian, from the same start, ``max_nfev`` evaluations."""
    res = optimize.least_squares(lambda c: network(c, m, x1, x2)[0] - v, np.asarray(c0, dtype=float),
                                 jac=lambda c: network_jacobian(c, m, x1, x2), method="lm", max_nfev=max_nfev)
    return LMResult(res.x, float(np.mean(res.fun ** 2)), int(res.nfev), [], res.message)


def train_dbpnn(p, v, fs: float, hidden: int = 10, d1: float = D1_PAPER, d2: float = D2_PAPER, seed: int = 0,
                max_iter: int = MAX_ITER, mu0: float = MU0, method: str = "paper") -> tuple[DBPNNParams, LMResult]:
    """The DBPNN inverse (Eq. 5) trained on a record: displacement ``p`` [µm] -> ``v`` [V], at ``fs``.

    ``method``: ``paper`` (Eqs. 6-8 as printed, ``levenberg_marquardt``) or ``minpack`` (``minpack_lm``,
    ``max_iter`` evaluations).  Returns the model-file parameters and the LM result (E in scaled units)."""
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    if p.shape != v.shape or p.ndim != 1 or p.size < 8 * hidden + 2:
        raise ValueError(f"need p and v of the same length, at least {8 * hidden + 2} samples")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("the training data must be finite")
    g = RAIO(d1, d2, fs).run(p)
    (po, ps), (go, gs), (vo, vs) = _minmax(p), _minmax(g), _minmax(v)
    x1, x2, y = (p - po) * ps, (g - go) * gs, (v - vo) * vs
    rng = np.random.default_rng(seed)
    c0 = nguyen_widrow(hidden, 2, rng)
    if method == "paper":
        res = levenberg_marquardt(x1, x2, y, hidden, c0, mu0=mu0, max_iter=max_iter)
    elif method == "minpack":
        res = minpack_lm(x1, x2, y, hidden, c0, max_nfev=max_iter)
    else:
        raise ValueError(f"unknown training method '{method}' (paper or minpack)")
    params = DBPNNParams(hidden=hidden, weights=list(res.c), d1=d1, d2=d2, x_offset=[po, go], x_scale=[ps, gs],
                         v_offset=vo, v_scale=1.0 / vs, sample_rate_hz=float(fs)).validate()
    return params, res


def eis_ambiguity_rmse(p, v, fs: float, d1: float = D1_PAPER, d2: float = D2_PAPER, separation_s: float = 0.01,
                       candidates: int = 64) -> tuple[float, float]:
    """How far the expanded input space (p, g) of §2.4 is from determining v on a record, whatever the network.

    Each sample is paired with its nearest sample in (p, g) (both scaled to [-1, 1] by the record's ranges,
    as ``train_dbpnn`` scales them, ``scipy.spatial.cKDTree``) among those at least ``separation_s`` away in
    time (another pass of the trajectory, not the next sample).  Two samples at one point of (p, g) with
    commands v_i, v_j cost any single-valued function of (p, g) at least (v_i - v_j)^2 / 4 each, so
    ``rms(v_i - v_j) / 2`` estimates the RMSE no DBPNN (any m, any training) goes below on this record --
    an estimate: the pairs are near, not identical (the returned median distance says how near).

    Returns
    -------
    rmse_floor : float
        rms(v_i - v_j) / 2 over the samples that found a partner, in the units of ``v``.
    median_distance : float
        The pairs' median distance in the scaled (p, g) plane (1 = half the record's range).
    """
    p, v = np.asarray(p, dtype=float), np.asarray(v, dtype=float)
    g = RAIO(d1, d2, fs).run(p)
    (_, ps), (_, gs) = _minmax(p), _minmax(g)
    X = np.column_stack([p * ps, g * gs])
    k = min(int(candidates), len(p))
    dist, idx = cKDTree(X).query(X, k=k)
    far = np.abs(idx - np.arange(len(p))[:, None]) >= max(1, int(round(separation_s * fs)))
    has = far.any(axis=1)
    if not np.any(has):
        raise ValueError("no sample has a partner that far apart in time: the record is too short")
    first = np.argmax(far, axis=1)[has]
    rows = np.flatnonzero(has)
    j = idx[rows, first]
    dv = v[rows] - v[j]
    return float(np.sqrt(np.mean(dv * dv)) / 2.0), float(np.median(dist[rows, first]))


def fit_mrpi(p, v, fs: float, n_ops: int = 10, alpha0: float = 1.0, beta0: float = 1.0,
             bounds=((0.0, 50.0), (0.0, 50.0))) -> tuple[MRPIParams, dict]:
    """The MRPI inverse (Eqs. 12–14) fitted to displacement ``p`` [µm] -> ``v`` [V] at ``fs``: α, β by
    bounded least squares outside, [b1, b2, q] by linear least squares inside.  Returns the parameters
    and {rmse, alpha, beta, nfev}."""
    p = np.asarray(p, dtype=float)
    v = np.asarray(v, dtype=float)
    if p.shape != v.shape or p.ndim != 1 or p.size < 3 * n_ops:
        raise ValueError(f"need p and v of the same length, at least {3 * n_ops} samples")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
        raise ValueError("the identification data must be finite")
    r = mrpi_thresholds(n_ops, float(np.max(np.abs(p))))

    def inner(ab):
        # near α = β = 0 the r_1 = 0 operator is p itself, the same column as b2 p (Eq. 13): plain least
        # squares then uses their difference, ~α|Δp|, as a regressor, α drifts to 0 and b2 = -q1 to 1e6, and
        # the numbers depend on the data's last digits.  A ridge of MRPI_RIDGE on unit-norm columns picks a
        # finite point of that valley (reproducible to the data's precision); on data an MRPI with α = 1.5
        # generated it still recovers α, β, q (test_seed001_models)
        H = mrpi_operators(p, r, ab[0], ab[1])
        A = np.column_stack([p ** 3, p, H])
        sc = np.linalg.norm(A, axis=0)
        sc[sc == 0] = 1.0
        As = A / sc
        coef = np.linalg.solve(As.T @ As + MRPI_RIDGE * np.eye(As.shape[1]), As.T @ v) / sc
        return coef, v - A @ coef

    res = optimize.least_squares(lambda ab: inner(ab)[1], [alpha0, beta0],
                                 bounds=([b[0] for b in bounds], [b[1] for b in bounds]), x_scale=1.0,
                                 diff_step=1e-3)
    coef, e = inner(res.x)
    params = MRPIParams(b=[float(coef[0]), float(coef[1])], q=[float(c) for c in coef[2:]], alpha=float(res.x[0]),
                        beta=float(res.x[1]), thresholds=r, sample_rate_hz=float(fs)).validate()
    return params, {"rmse": float(np.sqrt(np.mean(e * e))), "alpha": float(res.x[0]), "beta": float(res.x[1]),
                    "nfev": int(res.nfev)}


# --- the excitations of Eqs. 10 and 11, as the text describes them -----------------------------------------
#: the printed exponents are per sample at 5 kHz: Eq. 10 as printed decays with tau = 0.10 s and its phase
#: l e^{-a l} turns back after 0.1 s (4.5 cycles from 120 Hz in all).  The text says "an input ... with the
#: frequency and amplitude both being attenuated": here every printed exponent is slowed by this common
#: factor, so that Eq. 10's record lasts ``EXCITATION_S`` and ends after three of its time constants,
#: and the phase is the integral of a decaying frequency (f0 e^{-t/tau_f}, never turning back)
EXCITATION_S = 4.0
_SLOW = 1.0 / (1.94e-3 * 5000.0 * EXCITATION_S / 3.0)


def decaying_chirp(fs: float, duration_s: float, amplitude_v: float, f0_hz: float, a_amp: float, a_freq: float):
    """u(t) = A e^{-t/tau_a} (1 - cos(2 pi f0 tau_f (1 - e^{-t/tau_f}))), with tau = 1 / (a 5000 _SLOW) from the
    printed per-sample exponents a; it starts at rest (0 V) where the printed sin(.) + 1 starts at A."""
    t = np.arange(int(round(duration_s * fs))) / fs
    tau_a, tau_f = 1.0 / (a_amp * 5000.0 * _SLOW), 1.0 / (a_freq * 5000.0 * _SLOW)
    ph = 2 * np.pi * f0_hz * tau_f * (1.0 - np.exp(-t / tau_f))
    return amplitude_v * np.exp(-t / tau_a) * (1.0 - np.cos(ph))


def excitation_eq10(fs: float = 5000.0, duration_s: float = EXCITATION_S) -> np.ndarray:
    """The training input (Eq. 10: 3.66 V, 480 pi 1e-4 rad/sample = 120 Hz at 5 kHz, both exponents 1.94e-3)."""
    return decaying_chirp(fs, duration_s, 3.66, 480e-4 / 2 * 5000.0, 1.94e-3, 1.94e-3)


def excitation_eq11(fs: float = 5000.0, duration_s: float = EXCITATION_S) -> np.ndarray:
    """The validation input (Eq. 11: 3.56 V, 400 pi 1e-4 rad/sample = 100 Hz, exponents 1.74e-3 and 1.8e-3)."""
    return decaying_chirp(fs, duration_s, 3.56, 400e-4 / 2 * 5000.0, 1.74e-3, 1.8e-3)


# --- piezo-identify --structure raio+dbpnn | mrpi -----------------------------------------------------------

def identify_inverse(records, structure: str, *, k1: float, k1_assumed: bool, input_limits, pea_limits,
                     n_operators: int = 10, hidden: int = 10, d1: float = D1_PAPER, d2: float = D2_PAPER, seed: int = 0,
                     name: str | None = None, fmt: str = "piezo-model/1") -> tuple[dict, dict]:
    """A model file holding seed 001's inverse identified from records: the first is fitted (Eq. 10's
    role), the others are validation (Eq. 11's).  The inverse maps the displacement d to the hysteresis
    block's input W (the amplified voltage U when recorded, else k1 u, as ``mpi`` does); the model's
    amplifier is the static gain k1 (its dynamics, like every other rate effect, are the inverse's to
    learn).  Returns (model dict, report); the report's errors are in command volts (W / k1) and Eq. 15's
    M_RE."""
    t0 = time.perf_counter()
    fs = records[0].fs
    W = [np.asarray(r.U, dtype=float) if r.U is not None else k1 * np.asarray(r.u, dtype=float) for r in records]
    d = [np.asarray(r.d, dtype=float) for r in records]
    if structure == "raio+dbpnn":
        params, lm = train_dbpnn(d[0], W[0], fs, hidden=hidden, d1=d1, d2=d2, seed=seed)
        inv = {"type": "dbpnn", **params.to_dict()}
        fit_info = {"hidden": hidden, "d1": d1, "d2": d2, "seed": seed, "lm_iterations": lm.iterations,
                    "lm_stop": lm.stop, "lm_mse_scaled": lm.mse}
    elif structure == "mrpi":
        params, info = fit_mrpi(d[0], W[0], fs, n_ops=n_operators)
        inv = {"type": "mrpi", **params.to_dict()}
        fit_info = {"operators": n_operators, "alpha": info["alpha"], "beta": info["beta"], "nfev": info["nfev"]}
    else:
        raise ValueError(f"not a seed-001 structure: {structure}")
    evals = []
    for r, Wk, dk in zip(records, W, d):
        v = predict(params, dk, fs)
        evals.append({"source": r.source, "samples": int(r.n), "rmse_v": rmse(Wk, v) / k1,
                      "mre": max_relative_error(Wk, v)})
    lo, hi = (float(x) for x in input_limits)
    pea = [float(x) for x in pea_limits] if pea_limits is not None else [k1 * lo, k1 * hi]
    rep = {"structure": structure, "fs_hz": float(fs), "U_recorded": all(r.U is not None for r in records),
           "amplifier_gain": float(k1), "amplifier_gain_assumed": bool(k1_assumed), "fit": fit_info,
           "training": evals[0], "validation": evals[1:], "total_s": time.perf_counter() - t0}
    model = {
        "format": fmt, "name": name or f"identified-{structure}", "sample_rate_hz": float(fs),
        "blocks": [{"type": "amplifier", "num": [float(k1)], "den": [1.0], "input_limits_v": [lo, hi]}],
        "inverse": inv, "limits": {"amplifier_input_v": [lo, hi], "pea_v": pea},
        "identification": rep,
        "provenance": (f"Identified by piezo-identify --structure {structure} from "
                       f"{', '.join(r.source for r in records)} ({fs:g} Hz; the first record fitted, the others "
                       f"validation). Seed 001's {'DBPNN (Eq. 5 on the RAIO of Eq. 3, trained by the paper''s LM, Eqs. 6-8)' if structure == 'raio+dbpnn' else 'MRPI (Eqs. 12-14 as read in core/models/rate_dependent.py, least squares)'} "
                       f"from d to W = {'U' if rep['U_recorded'] else f'k1 u with k1 = {k1:g} assumed'}; the amplifier is "
                       f"the static gain k1. Training RMSE {evals[0]['rmse_v']:.4g} V, M_RE {100 * evals[0]['mre']:.3g} %"
                       + "".join(f"; {e['source']}: RMSE {e['rmse_v']:.4g} V, M_RE {100 * e['mre']:.3g} %" for e in evals[1:])
                       + "."),
    }
    return model, rep


def format_inverse_report(rep: dict) -> str:
    L = [f"{rep['structure']}: {rep['fs_hz']:g} Hz, W = {'U' if rep['U_recorded'] else 'k1 u'}, k1 = "
         f"{rep['amplifier_gain']:g}{' (assumed)' if rep['amplifier_gain_assumed'] else ''}; "
         + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in rep["fit"].items())]
    for label, e in [("fitted", rep["training"])] + [("validation", e) for e in rep["validation"]]:
        L.append(f"{label:10s} {e['source']}: RMSE {e['rmse_v']:.4g} V (command), M_RE {100 * e['mre']:.3g} % (Eq. 15)")
    L.append(f"total {rep['total_s']:.2f} s")
    return "\n".join(L)


def rmse(a, b) -> float:
    """Eq. 9."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return float(np.sqrt(np.mean(d * d)))


def max_relative_error(v, v_hat) -> float:
    """Eq. 15: M_RE = max |v - v_hat| / (max v - min v)."""
    v = np.asarray(v, dtype=float)
    return float(np.max(np.abs(v - np.asarray(v_hat, dtype=float))) / (np.max(v) - np.min(v)))


def predict(params, p, fs: float | None = None) -> np.ndarray:
    """The inverse's output over a fresh sequence (DBPNN or MRPI parameters), run at ``fs``."""
    model = DBPNN(params, fs) if isinstance(params, DBPNNParams) else MRPI(params, fs)
    return model.run(p)


__all__ = ["EXCITATION_S", "eis_ambiguity_rmse", "LMResult", "minpack_lm", "decaying_chirp", "excitation_eq10", "excitation_eq11", "fit_mrpi", "levenberg_marquardt", "max_relative_error", "nguyen_widrow", "predict", "rmse",
           "format_inverse_report", "identify_inverse", "train_dbpnn"]
