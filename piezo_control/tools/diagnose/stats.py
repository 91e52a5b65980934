"""Statistics of the diagnosis: noise floor, the global "anything missing?" test, localisation,
nested-model tests, held-out comparisons and Holm–Bonferroni.  numpy/scipy only.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal, stats


def noise_floor(r: np.ndarray, fs: float, band=(0.3, 0.5)) -> float:
    """White-noise rms [µm] from the residual's spectrum in the top band (fractions of fs).

    The median of the Welch PSD over ``band`` (default 0.3-0.5 fs, above what a positioning input
    excites) is the noise level; sigma^2 = level fs / 2.  The median makes a few spectral lines harmless.
    """
    r = np.asarray(r, dtype=float) - np.mean(r)
    nper = int(min(4096, max(64, len(r) // 8)))
    f, P = signal.welch(r, fs=fs, nperseg=nper)
    m = (f >= band[0] * fs) & (f <= band[1] * fs * 0.999)
    if not m.any():
        return float(np.std(r))
    # Welch averages K segments: a bin is chi2_{2K}/(2K) times the level; correct the median for it
    K = max(1, 2 * (len(r) // nper) - 1)
    med = stats.chi2.median(2 * K) / (2 * K)
    level = float(np.median(P[m])) / med
    s_spec = math.sqrt(max(level, 0.0) * fs / 2.0)
    # sparse broadband spikes (a delayed step) raise the spectrum but not the median of the
    # second difference: take the smaller of the two estimates
    d2 = np.diff(r, 2)
    s_mad = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)
    return min(s_spec, s_mad) if s_mad > 0 else s_spec


def acf(x: np.ndarray, nlags: int) -> np.ndarray:
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    F = np.fft.rfft(x, nfft)
    c = np.fft.irfft(F * np.conj(F), nfft)[: nlags + 1]
    return c / c[0] if c[0] > 0 else np.zeros(nlags + 1)


def ljung_box(r: np.ndarray, lags: int = 20) -> tuple[float, float]:
    n = len(r)
    rho = acf(r, lags)[1:]
    q = n * (n + 2) * np.sum(rho**2 / (n - np.arange(1, lags + 1)))
    return float(q), float(stats.chi2.sf(q, lags))


def ar_fit(x: np.ndarray, p: int = 10, max_rows: int = 60000) -> np.ndarray:
    """AR(p) polynomial [1, a1..ap] by least squares (for prewhitening)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    if len(x) > max_rows + p:
        x = x[:max_rows + p]
    X = np.column_stack([x[p - j - 1: len(x) - j - 1] for j in range(p)])
    y = x[p:]
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    return np.concatenate([[1.0], -coef])


def cross_correlation_test(u: np.ndarray, r: np.ndarray, lags: int = 20, p: int = 10) -> tuple[float, float]:
    """Residual independent of the input?  Both prewhitened by the input's AR(p) filter; then the
    cross-correlations at lags 0..lags are each N(0, 1/N) whatever the residual's colour (Bartlett's
    formula with a white input), and N sum rho^2 ~ chi2(lags + 1)."""
    u = np.asarray(u, dtype=float)
    du = np.diff(u)
    dr = r[1:]
    a = ar_fit(du, p)
    uw = signal.lfilter(a, [1.0], du - du.mean())[p:]
    rw = signal.lfilter(a, [1.0], dr - dr.mean())[p:]
    n = len(uw)
    su, sr = np.sqrt(np.sum(uw**2)), np.sqrt(np.sum(rw**2))
    if su == 0 or sr == 0:
        return 0.0, 1.0
    rho = np.array([np.dot(uw[: n - k], rw[k:]) for k in range(lags + 1)]) / (su * sr)
    s = n * np.sum(rho**2)
    return float(s), float(stats.chi2.sf(s, lags + 1))


def effective_n(e: np.ndarray, lags: int = 50) -> float:
    """N / (1 + 2 sum rho_k) (Bartlett), from a residual's autocorrelation; = N for white residuals."""
    n = len(e)
    rho = acf(e, min(lags, n // 4))[1:]
    s = 1 + 2 * np.sum(np.clip(rho, 0, None) * (1 - np.arange(1, len(rho) + 1) / (len(rho) + 1)))
    return float(max(n / 200.0, n / max(1.0, s)))


def nested_f_test(rss0: float, rss1: float, k_extra: int, n_eff: float, k_total: int) -> tuple[float, float]:
    dof = max(1.0, n_eff - k_total)
    if rss1 <= 0:
        return math.inf, 0.0
    F = ((rss0 - rss1) / max(1, k_extra)) / (rss1 / dof)
    return float(F), float(stats.f.sf(F, max(1, k_extra), dof)) if F > 0 else 1.0


def info_criteria(rss0: float, rss1: float, k_extra: int, n_eff: float) -> tuple[float, float]:
    """(delta AIC, delta BIC) of the larger model against the smaller (negative favours the larger)."""
    ll = n_eff * math.log(max(rss1, 1e-300) / max(rss0, 1e-300))
    return float(ll + 2 * k_extra), float(ll + k_extra * math.log(max(n_eff, 2.0)))


def heldout_lr(e0: np.ndarray, e1: np.ndarray) -> float:
    """Held-out likelihood ratio of model 1 over model 0, N_eff ln(RSS0 / RSS1), N_eff from model 1's
    residual (Bartlett).  The rule before issue 11, kept for the comparison in test_evidence (it rejects
    45 % of the time on AR(1) phi = 0.95 errors at a nominal 1 %); the diagnosis decides with
    ``evidence.paired_loss_test`` and ``evidence.materiality``."""
    r0, r1 = float(np.sum(e0**2)), float(np.sum(e1**2))
    if r1 <= 0 or r0 <= 0:
        return 0.0
    return float(effective_n(e1) * math.log(r0 / r1))


def chi2_threshold(alpha: float, k: int) -> float:
    return float(stats.chi2.ppf(1 - alpha, max(1, k)))


def holm(pvals: list[float]) -> list[float]:
    """Holm–Bonferroni adjusted p-values (same order as given)."""
    m = len(pvals)
    order = np.argsort(pvals)
    adj = np.empty(m)
    run = 0.0
    for rank, i in enumerate(order):
        run = max(run, min(1.0, (m - rank) * pvals[i]))
        adj[i] = run
    return adj.tolist()


# --- localisation ---------------------------------------------------------------------------------

def flagged_windows(r: np.ndarray, t: np.ndarray, sigma: float, alpha: float = 0.01, n_win: int = 40, max_out: int = 12):
    n = len(r)
    n_win = max(1, min(n_win, n // 25))
    edges = np.linspace(0, n, n_win + 1).astype(int)
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        seg = r[a:b]
        m = b - a
        thr = stats.chi2.ppf(1 - alpha / n_win, m) / m * sigma**2
        ms = float(np.mean(seg**2))
        if ms > thr:
            if out and out[-1]["_b"] == a:
                o = out[-1]
                o["_b"] = b
                o["end_s"] = float(t[b - 1])
                o["_ss"] += ms * m
                o["_n"] += m
            else:
                out.append({"start_s": float(t[a]), "end_s": float(t[b - 1]), "_b": b, "_ss": ms * m, "_n": m})
    res = []
    for o in out:
        rms = math.sqrt(o["_ss"] / o["_n"])
        res.append({"start_s": o["start_s"], "end_s": o["end_s"], "rms_um": rms,
                    "excess_db": 10 * math.log10(max(rms**2, 1e-300) / max(sigma**2, 1e-300))})
    res.sort(key=lambda o: -o["rms_um"])
    return res[:max_out]


def flagged_bands(r: np.ndarray, fs: float, sigma: float, alpha: float = 0.01, max_out: int = 8):
    r = r - np.mean(r)
    nper = int(min(4096, max(64, len(r) // 8)))
    f, P = signal.welch(r, fs=fs, nperseg=nper)
    K = max(1, 2 * (len(r) // nper) - 1)
    level = sigma**2 * 2 / fs
    thr = stats.chi2.ppf(1 - alpha / len(f), 2 * K) / (2 * K) * level
    flag = P > thr
    flag[0] = False      # DC: the offset is a nuisance parameter
    bands = []
    i = 0
    while i < len(f):
        if flag[i]:
            j = i
            while j + 1 < len(f) and flag[j + 1]:
                j += 1
            pw = float(np.sum(P[i:j + 1]) * (f[1] - f[0]))
            bands.append({"lo_hz": float(f[i] - (f[1] - f[0]) / 2 if i else 0.0), "hi_hz": float(f[j] + (f[1] - f[0]) / 2),
                          "rms_um": math.sqrt(pw), "peak_hz": float(f[i + int(np.argmax(P[i:j + 1]))]),
                          "excess_db": float(10 * math.log10(np.max(P[i:j + 1]) / level))})
            i = j + 1
        else:
            i += 1
    bands.sort(key=lambda b: -b["rms_um"])
    return bands[:max_out], (f, P, level)


def flagged_ranges(r: np.ndarray, x: np.ndarray, sigma: float, alpha: float = 0.01, n_bins: int = 8):
    """Operating ranges (nominal displacement level x direction) where the residual exceeds the noise."""
    dx = np.diff(np.concatenate([[x[0]], x]))
    out = []
    qs = np.quantile(x, np.linspace(0, 1, n_bins + 1))
    tests = 2 * n_bins
    for direction, mdir in (("rising", dx > 0), ("falling", dx < 0)):
        for lo, hi in zip(qs[:-1], qs[1:]):
            m = mdir & (x >= lo) & (x <= hi)
            n = int(m.sum())
            if n < 20:
                continue
            ms = float(np.mean(r[m] ** 2))
            thr = stats.chi2.ppf(1 - alpha / tests, n) / n * sigma**2
            if ms > thr:
                out.append({"from_um": float(lo), "to_um": float(hi), "direction": direction,
                            "rms_um": math.sqrt(ms), "mean_um": float(np.mean(r[m]))})
    out.sort(key=lambda o: -o["rms_um"])
    return out
