"""MIMO identification from periodic multisine records (issue 16, the CubeSpec fine steering mirror):
``linear-mimo`` and ``hysteresis+linear-mimo``.

Records are arrays in nonlinearbenchmark.org's layout, (N samples per period, channels, R realisations,
P periods), inputs in V.  Why the frequency domain: the excitation is periodic and orthogonal across
realisations, so the FRM at every excited line is a least-squares estimate with the noise averaged and no
transient (``mimo_fd.frm``); McKelvey's subspace algorithm turns it into a state space in one
non-iterative step (``mimo_fd.fd_subspace``; chosen over ``freq-statespace`` and ``nfoursid``: neither
is installable pinned here with its JAX/pandas stack, and the subspace step alone already lands within
5 % of the baseline's BFGS-refined BLA, see the README).

``hysteresis-feedback+linear-mimo``: hysteresis on the actuators' strokes in the linear model's feedback,
fitted jointly in the time domain (``mimo_lfr``; the structure that holds the CubeSpec's mode softening).

``hysteresis+linear-mimo`` (a Hammerstein model): per-actuator Prandtl–Ishlinskii banks v_j = u_j +
sum_i w_ji F_ri[u_j] (``core.models.mimo.PlayHysteresisBank``) before the linear block G.  For a fixed G
the periodic output is linear in the weights: each regressor is G's column j driven by one operator's
output F_ri[u_j], computed exactly in the periodic steady state by the DFT (Y(k) = G(e^{jω_k}) X(k) at
every line; the play outputs are periodic after one period of warm-up).  The weights are the linear
least squares over the excited lines of all records, bounded below by 0 (a Prandtl–Ishlinskii loop's
density is positive: every loop turns the way a piezo's does, and the weights read as the loop), each level weighted by 1 / std(y) so the small
level is not swamped by the large one; then G is refitted on v = h(u); and again (``iterations``).
This alternation is the joint refinement: each half is an exact least-squares step on its own block.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from piezo_control.core.metrics import benchmark_rmse
from piezo_control.core.models.mimo import DiscreteStateSpace, PlayHysteresisBank, Series, simulate_periodic
from piezo_control.tools.identification.data import DataError
from piezo_control.tools.identification.mimo_fd import fd_subspace, frm
from piezo_control.tools.identification.mimo_lfr import fit_feedback_hysteresis

STRUCTURES = ("linear-mimo", "hysteresis+linear-mimo", "hysteresis-feedback+linear-mimo")
#: the default iterations per structure: alternations (Hammerstein), Levenberg-Marquardt steps (feedback)
ITERATIONS = {"hysteresis+linear-mimo": 3, "hysteresis-feedback+linear-mimo": 22}


@dataclass
class MimoRecord:
    """One set of benchmark arrays (N, channels, R, P): u in V, y in the model's output unit."""
    u: np.ndarray
    y: np.ndarray
    name: str = "record"


def check_pair(u, y, name: str = "record") -> MimoRecord:
    """Arrays in the benchmark's layout, finite, one layout for u and y; one-line DataError otherwise."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim != 4 or y.ndim != 4:
        raise DataError(f"{name}: arrays must be (samples, channels, realisations, periods), got u {u.shape}, "
                        f"y {y.shape}")
    if u.shape[0] != y.shape[0] or u.shape[2:] != y.shape[2:]:
        raise DataError(f"{name}: u {u.shape} and y {y.shape} differ in samples, realisations or periods")
    for what, a in (("u", u), ("y", y)):
        bad = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        if bad:
            raise DataError(f"{name}: {what} holds {bad} NaN/inf values")
    if u.shape[0] < 64:
        raise DataError(f"{name}: {u.shape[0]} samples per period is too few (need at least 64)")
    return MimoRecord(u, y, name)


def load_pair(u_path, y_path, output_scale: float = 1.0) -> MimoRecord:
    """U.npy and Y.npy (``output_scale`` multiplies y: the data's unit to the model's)."""
    arrs = []
    for p in (u_path, y_path):
        try:
            arrs.append(np.load(p, allow_pickle=False))
        except (OSError, ValueError) as exc:
            raise DataError(f"{p}: cannot read as .npy ({getattr(exc, 'strerror', None) or exc})") from None
    return check_pair(arrs[0], arrs[1] * output_scale, name=f"{u_path}")


def excited_lines_of(records, rel: float = 1e-6) -> np.ndarray:
    """The DFT lines 1..N/2 that the inputs excite (power above ``rel`` of the largest line's), all records
    pooled: a multisine's other lines are zero to rounding."""
    N = records[0].u.shape[0]
    if any(r.u.shape[0] != N for r in records):
        raise DataError("the records' periods differ in length: one FRM needs one N")
    power = sum(np.mean(np.abs(np.fft.rfft(r.u[:, :, :, -1], axis=0)) ** 2, axis=(1, 2)) for r in records)
    lines = np.flatnonzero(power[1:] > rel * power.max()) + 1
    if lines.size < 4:
        raise DataError(f"the inputs excite {lines.size} lines: not a multisine a MIMO FRM can be measured from")
    return lines


def _pooled(records, v=None):
    u = np.concatenate([r.u if v is None else vi for r, vi in zip(records, v or [None] * len(records))], axis=2)
    return u, np.concatenate([r.y for r in records], axis=2)


def fit_linear(records, lines, order: int, q: int | None = None, inputs=None) -> DiscreteStateSpace:
    """The order-n state space of the pooled FRM at ``lines`` (inputs: the blocks' inputs per record,
    default the records' u)."""
    N = records[0].u.shape[0]
    u, y = _pooled(records, inputs)
    q = order + 10 if q is None else q
    try:
        return fd_subspace(frm(u, y, lines), 2 * np.pi * lines / N, order, q=q)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DataError(f"the state-space fit of order {order} failed: {exc}") from None


def play_outputs(bank: PlayHysteresisBank, u) -> np.ndarray:
    """F_ri[u_j] (N, nu, R, P, n_r) of periodic inputs u (N, nu, R, P), after one period of warm-up from
    rest (then periodic: every operator has met the period's extremes)."""
    N, nu, R, P = u.shape
    out = np.empty((N, nu, R, P, bank.r.size))
    for m in range(R):
        bank.reset()
        bank.operators(u[:, :, m, 0])
        seq = np.concatenate([u[:, :, m, p] for p in range(P)], axis=0)
        h = bank.operators(seq)
        for p in range(P):
            out[:, :, m, p] = h[p * N:(p + 1) * N]
    return out


def default_thresholds(records, n: int = 7) -> np.ndarray:
    """n thresholds, geometric from 2 % to 60 % of the largest |u| of the records (in V)."""
    umax = max(float(np.max(np.abs(r.u))) for r in records)
    return umax * np.geomspace(0.02, 0.6, n)


def fit_input_weights(G, records, lines, basis, lower=None) -> tuple[np.ndarray, float]:
    """Per-actuator input corrections v_j = u_j + sum_i w_ji b_i(u_j) before a fixed linear block G, by
    linear least squares at the excited lines (the periodic steady state: G's column j times the DFT of
    b_i(u_j)), each record weighted by 1 / std(y).  ``basis(u)`` -> (N, nu, R, P, nb) for inputs u
    (N, nu, R, P), periodic.  ``lower``: a lower bound per basis function (e.g. 0 for play operators, so
    that every loop turns the way a piezo's does, -inf for a free gain): bounded least squares
    (scipy.optimize.lsq_linear) then.  Returns (W (nu, nb), the weighted residual's share left)."""
    N = records[0].u.shape[0]
    Gk = G.frequency_response(2 * np.pi * lines / N)                     # (K, ny, nu)
    cols, rhs = [], []
    for rec in records:
        s = 1.0 / float(np.std(rec.y))
        Yk = np.fft.fft(rec.y[:, :, :, -1], axis=0)[lines]               # (K, ny, R)
        Uk = np.fft.fft(rec.u[:, :, :, -1], axis=0)[lines]
        Bk = np.fft.fft(basis(rec.u)[:, :, :, -1], axis=0)[lines]        # (K, nu, R, nb)
        nu, nb = Bk.shape[1], Bk.shape[3]
        # the steady-state response to basis function i of actuator j alone: G's column j times its DFT
        cols.append(np.stack([(Gk[:, :, j, None] * Bk[:, None, j, :, i] * s).ravel()
                              for j in range(nu) for i in range(nb)], axis=1))
        rhs.append(((Yk - Gk @ Uk) * s).ravel())
    A = np.concatenate(cols)
    b = np.concatenate(rhs)
    Ar = np.vstack([A.real, A.imag])
    br = np.concatenate([b.real, b.imag])
    if lower is None:
        w = np.linalg.lstsq(Ar, br, rcond=None)[0]
    else:
        lo = np.tile(np.asarray(lower, dtype=float), nu)
        w = optimize.lsq_linear(Ar, br, bounds=(lo, np.full(lo.size, np.inf)), method="bvls").x
    return w.reshape(nu, nb), float(np.linalg.norm(Ar @ w - br) / np.linalg.norm(br))


def fit_hammerstein(records, lines, order: int, thresholds=None, iterations: int = 3, q: int | None = None,
                    progress=None):
    """The Hammerstein model (module docstring): returns (Series(bank, G), history of the weighted residual)."""
    r = default_thresholds(records) if thresholds is None else np.asarray(thresholds, dtype=float)
    nu = records[0].u.shape[1]
    bank = PlayHysteresisBank(r, np.zeros((nu, r.size)))
    G = fit_linear(records, lines, order, q=q)
    ops = {id(rec.u): play_outputs(bank, rec.u) for rec in records}
    history = []
    for it in range(iterations):
        W, left = fit_input_weights(G, records, lines, lambda u: ops[id(u)], lower=np.zeros(r.size))
        history.append(left)
        v = [rec.u + np.einsum("ncrpi,ci->ncrp", ops[id(rec.u)], W) for rec in records]
        G = fit_linear(records, lines, order, q=q, inputs=v)
        if progress:
            progress(it + 1, iterations)
    return Series([PlayHysteresisBank(r, W), G]), history


def predict(model, u, warmup: int | None = None) -> np.ndarray:
    """The model's periodic response (N, ny, R, P) to inputs u (N, nu, R, P), after a warm-up of one
    period of the (known, periodic) input (``warmup`` samples if given) from rest."""
    return simulate_periodic(model, u, warmup=u.shape[0] if warmup is None else warmup)


def score(model, rec: MimoRecord, n_init: int = 100, warmup: int | None = None) -> dict:
    """The benchmark's figure of ``model`` on ``rec``: {rmse, per_output, y_pred} in the output's unit."""
    yp = predict(model, rec.u, warmup)
    fig, per = benchmark_rmse(rec.y, yp, n_init=n_init)
    return {"rmse": fig, "per_output": per, "y_pred": yp}


@dataclass
class MimoFit:
    model: Series
    structure: str
    lines: np.ndarray
    report: dict = field(default_factory=dict)


def identify_mimo(records, structure: str, order: int = 28, lines=None, thresholds=None, iterations: int | None = None,
                  n_init: int = 100, progress=None, fs: float = 1.0) -> MimoFit:
    """``structure`` in STRUCTURES from training records; the report holds the training figures."""
    s = structure.strip().lower()
    if s not in STRUCTURES:
        raise DataError(f"unknown MIMO structure {structure!r} (known: {', '.join(STRUCTURES)})")
    t0 = time.perf_counter()
    lines = excited_lines_of(records) if lines is None else np.asarray(lines)
    nu = records[0].u.shape[1]
    if any(r.u.shape[1] != nu or r.y.shape[1] != records[0].y.shape[1] for r in records):
        raise DataError("the records differ in their numbers of inputs or outputs")
    hist, extra = [], {}
    iterations = ITERATIONS.get(s, 0) if iterations is None else int(iterations)
    if s == "linear-mimo":
        model = Series([fit_linear(records, lines, order)])
    elif s == "hysteresis+linear-mimo":
        model, hist = fit_hammerstein(records, lines, order, thresholds, iterations, progress=progress)
    else:
        low = min(records, key=lambda r: float(np.std(r.u)))
        fb, extra = fit_feedback_hysteresis(records, fit_linear([low], lines, order), iterations, fs=fs, progress=progress)
        model = Series([fb])
    fit_s = time.perf_counter() - t0
    train = {rec.name: score(model, rec, n_init)["rmse"] for rec in records}
    rep = {"structure": s, "order": int(order), "lines": [int(lines[0]), int(lines[-1]), int(lines.size)],
           "fit_s": round(fit_s, 2), "train_rmse": train, "weighted_residual": hist,
           **{k: v for k, v in extra.items() if k not in ("structure", "order", "fit_s")}}
    return MimoFit(model, s, lines, rep)


__all__ = ["MimoFit", "MimoRecord", "STRUCTURES", "check_pair", "default_thresholds", "excited_lines_of",
           "fit_hammerstein", "fit_input_weights", "fit_linear", "identify_mimo", "load_pair", "play_outputs", "predict", "score"]
