"""Second-order linear dynamics from a swept sine (seed 000 §2.4 (1) G_VA, and the Eq. 9 step G_PEA).

Model: the block ``G(s) = k / (1 + b1 s + b2 s^2)`` (Eq. 1 with ``wn = 1/sqrt(b2)``,
``zeta = b1 wn / 2``), possibly in series with known blocks before it, driven by the held DAC output
u and simulated exactly as the plant does (the cascade's zero-order-hold equivalent,
piezo_control.core.models.linear.DiscreteCascade.transfer_function, run with ``scipy.signal.lfilter``).  Output error on the
recorded signal (U for G_VA; W, the inverse-MPI image of d, for G_PEA), sample convention of
piezo_control.tools.identification.data (the output at tick k responds to u[0..k-1]).

Solver: ``scipy.optimize.least_squares`` with bounds over ``(log b1, log q)``, ``q = b2 / b1^2 =
1 / (4 zeta^2)``, from a few starts across the band; the gain, when free, is solved in closed form at
every step (variable projection: the output is linear in k).

Identifiability: b1 = 2 zeta / wn is the low-frequency group delay and is what a band-limited sweep
determines; wn and zeta separately need response near or above wn.  The Jacobian's standard errors
say which is the case (``report["identifiable"]``): seed 000's amplifier (Eq. 8, poles at 16.6 kHz and
20 MHz) and PEA (Eq. 9, 315 kHz and 47 MHz) are far above a 1-1000 Hz sweep, so only their gains and
b1 can be recovered; the written wn/zeta pair is then one of many that fit equally well.
"""
from __future__ import annotations

import math
import time

import numpy as np
from scipy import signal
from scipy.optimize import least_squares

from piezo_control.core.metrics import rms
from piezo_control.core.models.linear import DiscreteCascade, SecondOrder

Q_BOUNDS = (1e-6, 25.0)          # zeta from 0.1 to 500


def fit_percent(y, yhat) -> float:
    """Fit accuracy (%) = 100 (1 - ||y - yhat|| / ||y - mean(y)||) (the usual NRMSE fit)."""
    y = np.asarray(y, dtype=float)
    den = float(np.linalg.norm(y - y.mean()))
    if den == 0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - np.asarray(yhat))) / den)


def rmse(y, yhat) -> float:
    """core.metrics.rms of y - yhat (broadcasting, unlike core.metrics.rmse, which checks the shapes)."""
    return rms(np.asarray(y, dtype=float) - np.asarray(yhat, dtype=float))


def zoh_filter(blocks: list[SecondOrder], fs: float):
    """(b, a) of the cascade's ZOH equivalent, input u -> last block's output, y[k] from u[0..k-1].

    The plant's own discretisation: ``DiscreteCascade(blocks, fs).transfer_function()``
    (piezo_control.core.models.linear, the one ZOH implementation; any order, repeated poles too).
    """
    return DiscreteCascade(list(blocks), fs).transfer_function()


def _zoh_filter_expm(blocks, fs):
    """Kept for callers of the former fallback: the same as ``zoh_filter``."""
    return zoh_filter(blocks, fs)


def simulate(blocks: list[SecondOrder], fs: float, u) -> np.ndarray:
    """Output of the cascade at ticks 0..N-1 for the held inputs u[0..N-1], from rest at 0."""
    u = np.asarray(u, dtype=float)
    if not blocks:
        return np.concatenate([[0.0], u[:-1]])
    b, a = zoh_filter(blocks, fs)
    return signal.lfilter(b, a, u)


def block_from(b1: float, q: float, gain: float = 1.0) -> SecondOrder:
    b2 = q * b1 * b1
    wn = 1.0 / math.sqrt(b2)
    return SecondOrder(gain=float(gain), natural_freq_rad_s=float(wn), damping=float(0.5 / math.sqrt(q)))


def b1_of(block: SecondOrder) -> float:
    return 2.0 * block.damping / block.natural_freq_rad_s


def static_block(gain: float) -> SecondOrder:
    """A gain with no identified dynamics: poles placed at 1 MHz, critically damped (0.32 µs delay)."""
    return SecondOrder(gain=float(gain), natural_freq_rad_s=2 * math.pi * 1e6, damping=1.0)


def fit_second_order(signals, fs: float, band_hz: tuple[float, float], before: list[SecondOrder] = (),
                     gain: float | None = None, max_nfev: int = 30) -> tuple[SecondOrder, dict]:
    """Fit one second-order block from ``signals`` = [(u, y, mask), ...] (one per record).

    ``before``: known blocks in series ahead of the fitted one (G_VA when fitting G_PEA).
    ``gain``: fixed DC gain, or None to fit it.  Returns (block, report).
    """
    t0 = time.perf_counter()
    before = list(before)
    f_lo, f_hi = band_hz
    T = 1.0 / fs
    lo = np.log([1e-3 * T / (2 * math.pi), Q_BOUNDS[0]])
    hi = np.log([100.0 / (2 * math.pi * max(f_lo, 1e-3)), Q_BOUNDS[1]])
    ys = np.concatenate([np.asarray(y, dtype=float)[m] for _, y, m in signals])
    if ys.size < 10:
        raise ValueError("too few samples in the sweep to fit dynamics")
    n_eval = [0]

    def unit_response(p):
        blk = block_from(math.exp(p[0]), math.exp(p[1]), 1.0)
        out = []
        for u, _, m in signals:
            out.append(simulate(before + [blk], fs, u)[m])
        n_eval[0] += 1
        return np.concatenate(out)

    def k_of(s):
        if gain is not None:
            return gain
        ss = float(np.sum(s * s))           # not BLAS: threads contend on a busy machine
        return float(np.sum(s * ys)) / ss if ss > 0 else 0.0

    def resid(p):
        s = unit_response(p)
        return k_of(s) * s - ys

    b1_0 = max(_arx_time_constant(signals, fs) - sum(b1_of(b) for b in before), 0.01 / (2 * math.pi * f_hi))
    # start: the ARX time constant, and the damping of the best of a coarse grid (one evaluation each)
    grid = []
    for c in (0.3, 1.0, 3.0):
        for q0 in (1e-4, 1e-3, 1e-2, 0.1, 0.25, 1.0, 4.0):
            p0 = np.clip(np.log([c * b1_0, q0]), lo + 1e-9, hi - 1e-9)
            rr = resid(p0)
            grid.append((float(np.sum(rr * rr)), tuple(p0)))
    grid.sort()
    best = None
    for _, p0 in grid[:2]:
        r = least_squares(resid, np.array(p0), bounds=(lo, hi), x_scale=1.0, max_nfev=max_nfev, diff_step=1e-4,
                          ftol=1e-7, xtol=1e-6)
        if best is None or r.cost < best.cost:
            best = r
    p = best.x
    s = unit_response(p)
    k = k_of(s)
    blk = block_from(math.exp(p[0]), math.exp(p[1]), k)
    yhat = k * s
    # standard errors of log b1, log q from the Jacobian (Gauss-Newton covariance)
    J = best.jac
    dof = max(len(ys) - len(p) - (gain is None), 1)
    sigma2 = 2.0 * best.cost / dof
    try:
        cov = sigma2 * np.linalg.pinv(J.T @ J)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se = np.array([np.inf, np.inf])
    at_lo = p <= lo + 1e-3
    at_hi = p >= hi - 1e-3
    b1 = math.exp(p[0])
    visible = not at_lo[0] and se[0] < 0.2
    separate = visible and not (at_lo[1] or at_hi[1]) and se[1] < 0.3
    if separate:
        ident = "gain, wn and zeta"
    elif visible:
        ident = "gain and b1 = 2 zeta/wn only (wn, zeta not separately identifiable from this band)"
    else:
        ident = "gain only (the dynamics are faster than this data resolves)"
    rep = {
        "accuracy_pct": fit_percent(ys, yhat),
        "rmse": rmse(ys, yhat),
        "gain": k,
        "b1_s": b1,
        "natural_freq_hz": blk.natural_freq_rad_s / (2 * math.pi),
        "damping": blk.damping,
        "se_log_b1": float(se[0]),
        "se_log_q": float(se[1]),
        "identifiable": ident,
        "separate": bool(separate),
        "visible": bool(visible),
        "nfev": n_eval[0],
        "fit_s": time.perf_counter() - t0,
    }
    return blk, rep


def _arx_time_constant(signals, fs: float) -> float:
    """Start value for b1: the first-order ARX fit y[k] = a y[k-1] + b u[k-1], tau = -T / ln a."""
    rows, rhs = [], []
    for u, y, m in signals:
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        mm = np.asarray(m)[2:]
        rows.append(np.column_stack([y[1:-1], u[1:-1]])[mm])
        rhs.append(y[2:][mm])
    X = np.concatenate(rows)
    z = np.concatenate(rhs)
    try:
        (a, _), *_ = np.linalg.lstsq(X, z, rcond=None)
    except np.linalg.LinAlgError:
        a = 0.5
    a = float(np.clip(a, 1e-6, 1 - 1e-9))
    return -1.0 / (fs * math.log(a))


def dominant_pole_hz(block: SecondOrder) -> float:
    """The slowest pole's frequency (Hz): real part magnitude for real poles, wn for complex ones."""
    if block.damping >= 1.0:
        wn, z = block.natural_freq_rad_s, block.damping
        return wn * (z - math.sqrt(z * z - 1.0)) / (2 * math.pi)
    return block.natural_freq_rad_s / (2 * math.pi)
