"""Evidence for a candidate effect: a held-out loss test valid for correlated errors, a materiality
requirement, and the identifiability of the fitted parameters.  numpy/scipy only.

Why (issue 11).  Under a misspecified nominal model the residual is strongly coloured.  A test that
treats the held-out samples as (Bartlett-N_eff-corrected) independent draws and asks only whether the
held-out RSS fell finds every tiny change "significant" with 10^5 samples: an effect that lowered the
held-out RSS by 2 % was accepted.  Significance without materiality is not evidence, and a parameter
the record cannot determine is not evidence either.  This module gives three separate answers, each
with the numbers it decided on:

* :func:`paired_loss_test` -- is the new model's held-out squared error smaller *on average*, with the
  serial correlation of the loss differences accounted for?  Diebold-Mariano with a Newey-West
  (Bartlett) long-run variance and the Newey-West (1994) automatic lag, the Harvey-Leybourne-Newbold
  small-sample correction and Student-t reference; or a circular / stationary block bootstrap of the
  paired differences with the Politis-White (2004) block length.
* :func:`materiality` -- is the improvement a material part of the *structured* held-out error (the
  error above the noise floor)?
* :func:`decide` -- both; ``accepted`` is decided on exactly the (rounded) numbers ``text()`` prints.
* :func:`parameter_intervals` and :func:`identifiable` -- confidence intervals from the Jacobian at a
  ``scipy.optimize.least_squares`` optimum (variance inflated for correlated residuals), and the rules
  that refuse a parameter the record cannot determine.

All squared-error quantities are in the unit of the residuals squared (µm² in the diagnosis).

References
----------
.. [DM95] F. X. Diebold and R. S. Mariano, "Comparing predictive accuracy", J. Business & Economic
   Statistics 13(3), 253-263, 1995.
.. [HLN97] D. Harvey, S. Leybourne and P. Newbold, "Testing the equality of prediction mean squared
   errors", Int. J. Forecasting 13(2), 281-291, 1997.
.. [NW87] W. K. Newey and K. D. West, "A simple, positive semi-definite, heteroskedasticity and
   autocorrelation consistent covariance matrix", Econometrica 55(3), 703-708, 1987.
.. [NW94] W. K. Newey and K. D. West, "Automatic lag selection in covariance matrix estimation",
   Review of Economic Studies 61(4), 631-653, 1994.
.. [PR94] D. N. Politis and J. P. Romano, "The stationary bootstrap", J. American Statistical
   Association 89(428), 1303-1313, 1994.
.. [PW04] D. N. Politis and H. White, "Automatic block-length selection for the dependent bootstrap",
   Econometric Reviews 23(1), 53-70, 2004; with the correction of A. Patton, D. N. Politis and
   H. White, Econometric Reviews 28(4), 372-375, 2009.
.. [AM92] D. W. K. Andrews and J. C. Monahan, "An improved heteroskedasticity and autocorrelation
   consistent covariance matrix estimator", Econometrica 60(4), 953-966, 1992 (prewhitening).
.. [K89] H. R. Künsch, "The jackknife and the bootstrap for general stationary observations",
   Annals of Statistics 17(3), 1217-1241, 1989 (the block bootstrap variance is the Bartlett-kernel
   estimator with lag = block length, so ``block`` means the same length in both methods).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import stats

# --- defaults (justified in the docstrings of materiality and decide) --------------------------------
MIN_FRACTION = 0.10          # share of the structured held-out mean square an effect must remove
MIN_NOISE_RATIO = 0.5        # RMS of what it removes, in noise floors
ALPHA = 0.01                 # the diagnosis' family-wise level (engine.Options.alpha)
TAU_MIN_SAMPLES = 3.0        # a time constant must be >= 3 sampling intervals ...
TAU_MAX_SPANS = 1.0          # ... and <= the fitted span
MAX_UNITS = 2048             # the bootstrap resamples at most this many aggregated units
PREWHITEN_MAX = 0.999        # recolouring: 1 - sum(a) kept >= 1 - this (Andrews-Monahan use 0.97 for AR(1))
AR_MAX_ORDER = 50            # largest prewhitening AR order (AIC chooses below it)


def _sig(x: float, digits: int = 4) -> float:
    """``x`` rounded to the significant digits the reports print (so printed == decided)."""
    x = float(x)
    return float(f"{x:.{digits}g}") if math.isfinite(x) else x


def _as_pair(e_base, e_new) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(e_base, dtype=float).ravel()
    b = np.asarray(e_new, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"e_base and e_new must be paired (same length): {a.size} and {b.size}")
    if a.size < 8:
        raise ValueError(f"need at least 8 paired held-out samples, got {a.size}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("held-out errors must be finite")
    return a, b


# --- long-run variance ------------------------------------------------------------------------------

def autocovariance(x: np.ndarray, nlags: int) -> np.ndarray:
    """Biased sample autocovariances gamma_0..gamma_nlags of ``x`` (demeaned, divided by N), by FFT.

    Parameters
    ----------
    x : array_like
        The series.
    nlags : int
        Largest lag (clipped to N - 1).

    Returns
    -------
    numpy.ndarray
        ``gamma[k] = (1/N) sum_t (x_t - xbar)(x_{t+k} - xbar)``, k = 0..nlags.
    """
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    n = x.size
    nlags = int(min(max(nlags, 0), n - 1))
    nfft = 1 << int(math.ceil(math.log2(max(2, 2 * n))))
    F = np.fft.rfft(x, nfft)
    return np.fft.irfft(F * np.conj(F), nfft)[: nlags + 1] / n


def newey_west_bandwidth(x: np.ndarray) -> int:
    """Newey-West (1994) automatic lag for the Bartlett kernel.

    Preliminary lag n = floor(4 (N/100)^(2/9)); s0 = gamma_0 + 2 sum_{j<=n} gamma_j,
    s1 = 2 sum_{j<=n} j gamma_j; gamma_hat = 1.1447 (s1/s0)^(2/3); lag = floor(gamma_hat N^(1/3)),
    at most N - 1 [NW94]_.

    Parameters
    ----------
    x : array_like
        The series whose long-run variance is wanted (here: the paired loss differences).

    Returns
    -------
    int
        The Bartlett lag truncation L (weights 1 - k/(L+1), k = 1..L).
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    m = max(1, min(n - 1, int(4.0 * (n / 100.0) ** (2.0 / 9.0))))
    g = autocovariance(x, m)
    j = np.arange(1, g.size)
    s0 = g[0] + 2.0 * np.sum(g[1:])
    s1 = 2.0 * np.sum(j * g[1:])
    if not (s0 > 0 and math.isfinite(s0)):
        return m
    gam = 1.1447 * (abs(s1 / s0) ** 2) ** (1.0 / 3.0)
    return int(min(n - 1, max(0, math.floor(gam * n ** (1.0 / 3.0)))))


def long_run_variance(x: np.ndarray, lag: int) -> float:
    """Newey-West (1987) long-run variance with the Bartlett kernel.

    Parameters
    ----------
    x : array_like
        The series.
    lag : int
        Lag truncation L.

    Returns
    -------
    float
        ``gamma_0 + 2 sum_{k=1}^{L} (1 - k/(L+1)) gamma_k`` (>= 0 by construction [NW87]_);
        Var(mean) ~ this / N.
    """
    g = autocovariance(x, lag)
    L = g.size - 1
    w = 1.0 - np.arange(1, L + 1) / (L + 1.0)
    return float(max(0.0, g[0] + 2.0 * np.sum(w * g[1:])))


def _levinson(g: np.ndarray, pmax: int) -> list[tuple[np.ndarray, float]]:
    """Yule-Walker AR(p) fits for p = 0..pmax from autocovariances g (Levinson-Durbin):
    [(a_1..a_p, innovation variance)], x_t = sum_i a_i x_{t-i} + u_t."""
    a = np.zeros(0)
    s2 = float(g[0])
    out = [(a, s2)]
    for p in range(1, pmax + 1):
        if not s2 > 0:
            break
        k = (g[p] - float(a @ g[p - 1:0:-1])) / s2 if p > 1 else g[1] / s2
        if not abs(k) < 1.0:
            break
        a = np.concatenate([a - k * a[::-1], [k]])
        s2 = s2 * (1.0 - k * k)
        out.append((a, s2))
    return out


def hac_long_run_variance(x: np.ndarray, lag: int | None = None,
                          prewhiten: bool | int = True) -> tuple[float, int, int, float]:
    """Bartlett long-run variance, optionally AR(p)-prewhitened (Andrews-Monahan 1992).

    With ``prewhiten``: an AR(p) model of xc = x - mean by Yule-Walker (Levinson-Durbin), p chosen by
    AIC, ln sigma_p^2 + 2 p / N, over 0..min(50, N // 20) (``prewhiten=True``) or given
    (``prewhiten=p``); u = the AR residual (t = p+1..N); LRV(x) = LRV(u) / (1 - sum a_i)^2, the factor
    1 - sum a_i kept >= 1 - ``PREWHITEN_MAX`` [AM92]_.  LRV(u) is the Bartlett estimate [NW87]_ at
    ``lag`` or the Newey-West 1994 lag of u [NW94]_.  AR(1) alone is not enough for losses that are a
    slow component plus white noise (an ARMA(1,1): the structured residual of a misspecified model
    plus the sensor's noise), where its phi is small and the slow part stays in u; the AIC order
    follows it (median p = 23 for AR(1) errors with phi = 0.999 plus white noise of 1/5 their RMS,
    N = 20 000; see :func:`paired_loss_test` for the rejection rates).

    Parameters
    ----------
    x : array_like
        The series.
    lag : int, optional
        Bartlett lag (default automatic).
    prewhiten : bool or int
        True: AR order by AIC; an int p >= 0: that order (0, False: none).

    Returns
    -------
    (float, int, int, float)
        The long-run variance (sum of all autocovariances), the Bartlett lag used, the AR order and
        sum a_i (0, 0.0 without prewhitening).
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    u = x
    order, asum, scale = 0, 0.0, 1.0
    if prewhiten is not False and not (prewhiten is not True and int(prewhiten) == 0):
        xc = x - x.mean()
        pmax = int(min(AR_MAX_ORDER, max(1, n // 20))) if prewhiten is True else int(prewhiten)
        fits = _levinson(autocovariance(xc, pmax), min(pmax, n - 2))
        if prewhiten is True:
            ic = [math.log(s2) + 2.0 * p / n if s2 > 0 else math.inf for p, (_, s2) in enumerate(fits)]
            order = int(np.argmin(ic))
        else:
            order = len(fits) - 1
        a = fits[order][0]
        if order > 0:
            u = xc[order:] - sum(a[i] * xc[order - 1 - i: n - 1 - i] for i in range(order))
            asum = float(a.sum())
            scale = max(1.0 - asum, 1.0 - PREWHITEN_MAX) ** 2
    L = newey_west_bandwidth(u) if lag is None else int(min(max(0, lag), u.size - 1))
    return long_run_variance(u, L) / scale, int(L), int(order), asum


def politis_white_block(x: np.ndarray, scheme: str = "circular") -> float:
    """Politis-White (2004) automatic block length (with the 2009 correction).

    The flat-top lag window's bandwidth M = 2 m_hat, m_hat the first lag after which K_N =
    max(5, sqrt(log10 N)) consecutive autocorrelations are within 2 sqrt(log10 N / N);
    G = sum_{|k|<=M} lambda(k/M) |k| R(k), g = sum_{|k|<=M} lambda(k/M) R(k);
    b = (2 G^2 / D)^(1/3) N^(1/3) with D = 4/3 g^2 (circular) or 2 g^2 (stationary);
    at most min(3 sqrt(N), N/3).

    Parameters
    ----------
    x : array_like
        The series to be resampled.
    scheme : {"circular", "stationary"}
        Bootstrap scheme.

    Returns
    -------
    float
        The optimal (mean) block length in samples, >= 1.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    kn = max(5, int(math.ceil(math.sqrt(math.log10(max(n, 10))))))
    mmax = int(min(n - 1, math.ceil(math.sqrt(n)) + kn))
    g = autocovariance(x, mmax)
    if g[0] <= 0:
        return 1.0
    rho = g[1:] / g[0]
    thr = 2.0 * math.sqrt(math.log10(max(n, 10)) / n)
    small = np.abs(rho) < thr
    m_hat = None
    for m in range(0, max(0, rho.size - kn) + 1):
        if np.all(small[m:m + kn]):
            m_hat = m
            break
    M = mmax if m_hat is None else min(2 * max(m_hat, 1), mmax)
    k = np.arange(1, M + 1)
    s = k / M
    lam = np.where(s <= 0.5, 1.0, 2.0 * (1.0 - s))
    G = 2.0 * np.sum(lam * k * g[1:M + 1])
    gsum = g[0] + 2.0 * np.sum(lam * g[1:M + 1])
    if gsum <= 0 or G == 0:
        return 1.0
    D = (4.0 / 3.0 if scheme == "circular" else 2.0) * gsum ** 2
    b = (2.0 * G ** 2 / D) ** (1.0 / 3.0) * n ** (1.0 / 3.0)
    return float(min(max(1.0, b), max(1.0, math.ceil(min(3.0 * math.sqrt(n), n / 3.0)))))


# --- the paired held-out loss test -------------------------------------------------------------------

@dataclass(frozen=True)
class LossTest:
    """One-sided paired test of held-out squared errors, H0: E[e_base^2 - e_new^2] <= 0, H1: the new
    model is better.  ``statistic`` and ``p_value`` are rounded to the 4 significant digits
    :meth:`text` prints; every decision made on them is made on the printed numbers."""

    method: str               # "dm" or "bootstrap"
    scheme: str               # "" (DM), "circular" or "stationary"
    n: int                    # paired samples used (after aggregation: units)
    aggregate: int            # samples per unit (1: per sample)
    mean_diff: float          # d-bar, mean of e_base^2 - e_new^2 per sample
    se: float                 # its HAC (or bootstrap) standard error
    statistic: float          # d-bar / se (DM: times the HLN factor)
    p_value: float            # one-sided
    df: float                 # Student-t degrees of freedom (DM); nan for the bootstrap
    block: int                # Bartlett lag (DM) or (mean) block length (bootstrap), in samples
    block_rule: str           # how it was chosen
    rss_base: float
    rss_new: float
    n_samples: int            # paired samples the RSS are over
    ar_order: int = 0         # DM: order of the AR prewhitening filter (0: none)
    ar_sum: float = 0.0       # DM: sum of its coefficients (the recolouring is 1 / (1 - ar_sum)^2)
    n_boot: int = 0
    seed: int | None = None
    loss: str = "squared"

    @property
    def rss_reduction(self) -> float:
        """Relative held-out RSS reduction 1 - RSS_new / RSS_base (positive: the new model is better)."""
        return 1.0 - self.rss_new / self.rss_base if self.rss_base > 0 else 0.0

    def significant(self, alpha: float) -> bool:
        """The printed p-value below ``alpha``."""
        return bool(self.p_value < alpha)

    def text(self) -> str:
        """The one line the report prints: the statistic and p-value the decision used."""
        if self.method == "dm":
            how = f"Diebold-Mariano, HAC, HLN, t_{self.df:.0f}"
            blk = f"Bartlett lag {self.block} samples ({self.block_rule})"
        else:
            how = f"{self.scheme} block bootstrap standard error, {self.n_boot} replicates, seed {self.seed}"
            blk = f"block {self.block} samples ({self.block_rule})"
        agg = f", in units of {self.aggregate} samples" if self.aggregate > 1 else ""
        what = "|e0|-|e1|" if self.loss == "absolute" else "e0²-e1²"
        return (f"held-out paired {'absolute' if self.loss == 'absolute' else 'squared'}-error test ({how}): "
                f"t = {self.statistic:.4g}, one-sided p = {self.p_value:.4g}; "
                f"mean {what} = {self.mean_diff:.4g} ± {self.se:.4g} per sample, {blk}{agg}; "
                f"held-out RSS {-100.0 * self.rss_reduction:+.3g} % over {self.n_samples} samples")


def _units(d: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray]:
    """Sums and counts of consecutive runs of ``a`` samples (the last run may be shorter)."""
    n = d.size
    k = -(-n // a)
    pad = np.zeros(k * a)
    pad[:n] = d
    sums = pad.reshape(k, a).sum(axis=1)
    cnt = np.full(k, float(a))
    cnt[-1] = n - (k - 1) * a
    return sums, cnt


def _bootstrap_means(sums, cnt, b_u, scheme, n_boot, rng) -> np.ndarray:
    """Replicate means of a circular or stationary block bootstrap over the units (vectorised: the
    circular block sums come from prefix sums of the doubled series)."""
    n_u = sums.size
    P = np.concatenate([[0.0], np.cumsum(np.concatenate([sums, sums]))])
    C = np.concatenate([[0.0], np.cumsum(np.concatenate([cnt, cnt]))])
    out = np.empty(n_boot)
    if scheme == "circular":
        k = -(-n_u // b_u)
        last = n_u - (k - 1) * b_u
        st = np.arange(n_u)
        bs, bc = P[st + b_u] - P[st], C[st + b_u] - C[st]         # every circular block's sum and count
        ls, lc = P[st + last] - P[st], C[st + last] - C[st]       # the same for the (shorter) last block
        equal = bool(np.all(cnt == cnt[0]))                      # then every replicate has N samples
        chunk = max(1, int(4_000_000 // k))
        for i in range(0, n_boot, chunk):
            r = min(chunk, n_boot - i)
            s = rng.integers(0, n_u, size=(r, k))
            tot = np.take(bs, s[:, :-1]).sum(axis=1) + ls[s[:, -1]]
            if equal:
                out[i:i + r] = tot / (cnt[0] * n_u)
            else:
                out[i:i + r] = tot / (np.take(bc, s[:, :-1]).sum(axis=1) + lc[s[:, -1]])
        return out
    # stationary: geometric block lengths (mean b_u), the last block cut to fill n_u units
    p = 1.0 / b_u
    kexp = n_u / b_u
    K = int(math.ceil(kexp + 6.0 * math.sqrt(kexp) + 8))
    chunk = max(1, int(4_000_000 // K))
    for i in range(0, n_boot, chunk):
        r = min(chunk, n_boot - i)
        L = rng.geometric(p, size=(r, K))
        cum = np.cumsum(L, axis=1)
        short = cum[:, -1] < n_u
        while np.any(short):          # rare: more blocks for the rows not yet covered
            extra = rng.geometric(p, size=(r, K))
            L = np.concatenate([L, extra], axis=1)
            cum = np.cumsum(L, axis=1)
            short = cum[:, -1] < n_u
        prev = cum - L
        Le = np.clip(n_u - prev, 0, L)
        s = rng.integers(0, n_u, size=L.shape)
        e = s + Le
        out[i:i + r] = (P[e] - P[s]).sum(axis=1) / (C[e] - C[s]).sum(axis=1)
    return out


def paired_loss_test(e_base, e_new, *, block: int | None = None, method: str = "dm",
                     scheme: str = "circular", aggregate: int | None = None, n_boot: int = 1000,
                     seed: int | None = 0, horizon: int = 1, prewhiten: bool | int = True,
                     max_units: int = MAX_UNITS, loss: str = "squared", reference: str = "percentile") -> LossTest:
    """Is the new model's held-out error smaller on average?  Valid for correlated errors.

    The loss differential d_t = L(e_base_t) - L(e_new_t) is tested for a positive mean (one-sided), with
    L(e) = e^2 (``loss="squared"``, default) or L(e) = |e| (``loss="absolute"``).  The test is valid for
    any loss [DM95]_; the absolute loss has lighter tails, which matters for a model error concentrated
    in a few events (the spikes of a delayed step: 284 -> 17 nm held-out RMS gave t = 2.5 with the
    squared loss, 19.9 with the absolute one), where the squared differential is dominated by a handful
    of samples and its HAC variance by them.

    * ``method="dm"`` (default): Diebold-Mariano [DM95]_.  Var(d-bar) is the Newey-West long-run
      variance with the Bartlett kernel [NW87]_ divided by N, at the lag ``block`` or, by default, the
      Newey-West (1994) automatic lag [NW94]_.  With ``prewhiten=True`` (default) the differences are
      first prewhitened by an AR(p) filter, p by AIC (:func:`hac_long_run_variance`), and the long-run
      variance recoloured, LRV(d) = LRV(u) / (1 - sum a)^2 [AM92]_.  Without it the Bartlett estimator's
      bias ~ -(sum |k| rho_k) / (L sum rho_k) makes the test over-reject for strongly coloured losses.
      Rejection rates at a nominal 5 % under two models of equal expected loss (independent errors,
      500 seeded replications each, Monte Carlo s.e. ~1 %), for no / AR(1) / AR(p, AIC) prewhitening,
      the circular block bootstrap and an iid test:

      ========================================  =====  =====  =======  =========  =====
      errors e = AR(1) [+ white noise]            none  AR(1)  AR(AIC)  bootstrap  iid
      ========================================  =====  =====  =======  =========  =====
      phi = 0.95, N = 10 000                     5.6    4.8    5.0      5.4        37
      phi = 0.95, N = 20 000                     7.0    5.8    5.8      6.6        37
      phi = 0.99, N = 10 000                     13     5.8    5.8      8.4        44
      phi = 0.95 + white (1/5 rms), N = 10 000   8.6    8.4    6.8      7.8        36
      phi = 0.99 + white (1/5), N = 10 000       16     16     6.4      9.8        43
      phi = 0.999 + white (1/5), N = 20 000      31     32     7.2      19         48
      phi = 0.999 + white (1/5), N = 5 000       36     37     12       28         46
      ========================================  =====  =====  =======  =========  =====

      A slow component plus white noise is the realistic case (the structured residual of a
      misspecified model plus the sensor's noise): AR(1) prewhitening then sees a small phi and leaves
      the slow part in u, the AIC order follows it.  No HAC test keeps its size when the record spans
      only a few correlation times of the loss (last row); there the materiality requirement is the
      protection, and a longer held-out record the remedy.  The
      statistic is multiplied by the Harvey-Leybourne-Newbold factor sqrt((N + 1 - 2h + h(h-1)/N) / N)
      and referred to Student t with N - 1 degrees of freedom [HLN97]_ (h = ``horizon``: 1 for a
      simulated output error; the serial correlation is the kernel's business).  With ``aggregate=a``
      the test runs on the means of consecutive runs of a samples (per-block losses; the last
      incomplete run is dropped).
    * ``method="bootstrap"``: a circular (``scheme="circular"``) or stationary [PR94]_
      (``"stationary"``) block bootstrap of the paired differences, block length ``block`` or the
      Politis-White (2004) automatic one [PW04]_, ``n_boot`` replicates from ``seed``.  The record is
      first aggregated into at most ``max_units`` units (sums of ``aggregate`` consecutive samples,
      default ceil(N / max_units)), and units are resampled in blocks of max(1, round(block/aggregate))
      units, so the cost is n_boot x N / max(block, aggregate) draws (1000 replicates of 250 000 coloured
      samples: 0.03 s circular, 0.1 s stationary, on a shared 2-core machine).  se = the replicates'
      standard deviation, statistic = d-bar / se, p = (1 + #{m* - d-bar >= d-bar}) / (n_boot + 1), so
      never below 1/(n_boot + 1): with Holm over m candidates at level alpha use n_boot >= 20 m / alpha,
      or the DM test.  Its size degrades sooner than prewhitened DM's for very persistent losses (the
      block length is capped at 3 sqrt(N); table above), so DM is the default.  With
      ``reference="normal"`` the p-value is the normal tail of d-bar / se (the block-bootstrap standard
      error; no floor at 1/(n_boot + 1), so it can be Holm-corrected over many candidates).

    Power.  The AR(AIC) prewhitening that keeps DM's size for very persistent losses costs power where a
    true improvement is itself slow: a creep error after steps (tau 0.1 s, 1 s held out, 8.6 -> 4.0 nm
    held-out RMS) gave t = 2.1 (AR(49), sum a = 0.979: the long-run variance recoloured by ~2300), the
    circular block bootstrap's standard error t = 4.9, Bartlett without prewhitening t = 8.9.

    Parameters
    ----------
    e_base, e_new : array_like
        Paired held-out errors of the base and the candidate model (same rows, same units).
    block : int, optional
        Bartlett lag (DM) or bootstrap (mean) block length, in samples.  The two are the same length:
        the block bootstrap variance is the Bartlett estimator with lag = block [K89]_.  Default:
        automatic (Newey-West 1994 for DM, Politis-White 2004 for the bootstrap).
    method : {"dm", "bootstrap"}
    scheme : {"circular", "stationary"}
        Bootstrap scheme (ignored by DM).
    aggregate : int, optional
        Samples per unit (see above).
    n_boot : int
        Bootstrap replicates.
    seed : int or None
        Seed of the bootstrap's ``numpy.random.default_rng``.
    horizon : int
        HLN forecast horizon h (DM).
    prewhiten : bool or int
        AR prewhitening of the differences before the HAC estimate (DM): True, order by AIC; an int,
        that order; False or 0, none.
    max_units : int
        Largest number of units the bootstrap resamples.

    Returns
    -------
    LossTest
        d-bar, its standard error, the statistic, the one-sided p-value, the lag / block length and its
        rule, the RSS of both, and ``text()``.
    """
    a_, b_ = _as_pair(e_base, e_new)
    if loss == "squared":
        d = a_ * a_ - b_ * b_
    elif loss == "absolute":
        d = np.abs(a_) - np.abs(b_)
    else:
        raise ValueError(f"loss must be 'squared' or 'absolute', not {loss!r}")
    rss0, rss1 = float(a_ @ a_), float(b_ @ b_)
    n_all = d.size
    if method == "dm":
        agg = int(aggregate) if aggregate and aggregate > 1 else 1
        x = d[: (n_all // agg) * agg].reshape(-1, agg).mean(axis=1) if agg > 1 else d
        n = x.size
        if n < 8:
            raise ValueError(f"aggregate={agg} leaves {n} units; need at least 8")
        dbar = float(x.mean())
        lrv, L, order, asum = hac_long_run_variance(x, None if block is None else round(block / agg), prewhiten)
        rule = "Newey-West 1994 automatic" if block is None else "given"
        if order:
            rule += f", AR({order})-prewhitened" + (" (AIC)" if prewhiten is True else "") + f", sum a = {asum:.3g}"
        se_u = math.sqrt(lrv / n)
        h = int(horizon)
        hln = math.sqrt(max(0.0, (n + 1 - 2 * h + h * (h - 1) / n) / n))
        df = float(n - 1)
        if se_u > 0:
            stat = dbar / se_u * hln
        else:
            stat = 0.0 if dbar == 0 else math.copysign(math.inf, dbar)
        stat = _sig(stat)
        p = _sig(float(stats.t.sf(stat, df)))
        return LossTest("dm", "", n, agg, dbar, se_u, stat, p, df, int(L * agg), rule, rss0, rss1, n_all, order, asum,
                        loss=loss)
    if method != "bootstrap":
        raise ValueError(f"method must be 'dm' or 'bootstrap', not {method!r}")
    if scheme not in ("circular", "stationary"):
        raise ValueError(f"scheme must be 'circular' or 'stationary', not {scheme!r}")
    if n_boot < 1:
        raise ValueError("n_boot must be >= 1")
    agg = int(aggregate) if aggregate and aggregate >= 1 else max(1, -(-n_all // int(max_units)))
    if block is None:
        b, rule = politis_white_block(d, scheme), "Politis-White 2004 automatic"
    else:
        b, rule = float(block), "given"
    sums, cnt = _units(d, agg)
    n_u = sums.size
    b_u = int(min(max(1, round(b / agg)), max(1, n_u // 2)))
    rng = np.random.default_rng(seed)
    means = _bootstrap_means(sums, cnt, b_u, scheme, int(n_boot), rng)
    dbar = float(d.mean())
    se = float(np.std(means, ddof=1)) if n_boot > 1 else 0.0
    if se > 0:
        stat = dbar / se
    else:
        stat = 0.0 if dbar == 0 else math.copysign(math.inf, dbar)
    if reference == "normal":
        p = float(stats.norm.sf(stat)) if math.isfinite(stat) else (0.0 if stat > 0 else 1.0)
    elif reference == "percentile":
        p = (1.0 + float(np.count_nonzero(means - dbar >= dbar))) / (n_boot + 1.0)
    else:
        raise ValueError(f"reference must be 'percentile' or 'normal', not {reference!r}")
    return LossTest("bootstrap", scheme, n_u, agg, dbar, se, _sig(stat), _sig(p), math.nan,
                    int(b_u * agg), rule, rss0, rss1, n_all, 0, 0.0, int(n_boot), seed, loss)


# --- materiality -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Materiality:
    """How much of the structured held-out error an effect removes, and whether that is material.

    ``fraction`` and ``removed_rms`` are rounded to the 4 significant digits :meth:`text` prints and
    ``material`` is decided on them."""

    rms_base: float
    rms_new: float
    noise_floor: float
    structured_base: float     # sqrt(max(rms_base^2 - sigma^2, 0))
    structured_new: float      # sqrt(max(rms_new^2 - sigma^2, 0))
    fraction: float            # (ms_base - ms_new) / structured_base^2: share of the structured MS removed
    removed_rms: float         # sign * sqrt(|ms_base - ms_new|): RMS of what the effect removes
    min_fraction: float
    min_noise_ratio: float
    material: bool
    reason: str
    unit: str = "µm"

    @property
    def min_removed_rms(self) -> float:
        """Rule 2's threshold, min_noise_ratio x noise floor (rounded as printed)."""
        return _sig(self.min_noise_ratio * self.noise_floor)

    def text(self) -> str:
        """One line: the numbers ``material`` was decided on, against their thresholds."""
        u = self.unit
        head = "material" if self.material else "not material"
        return (f"{head}: held-out RMS {self.rms_base:.4g} → {self.rms_new:.4g} {u} (noise floor {self.noise_floor:.4g} {u}, "
                f"structured {self.structured_base:.4g} {u}); removes {100.0 * self.fraction:.4g} % of the structured "
                f"mean square (needs >= {100.0 * self.min_fraction:.4g} %) and {self.removed_rms:.4g} {u} rms "
                f"(needs >= {self.min_noise_ratio:.4g} x noise floor = {self.min_removed_rms:.4g} {u})")


def materiality_from_rms(rms_base: float, rms_new: float, noise_floor: float, min_fraction: float = MIN_FRACTION,
                         min_noise_ratio: float = MIN_NOISE_RATIO, *, unit: str = "µm") -> Materiality:
    """:func:`materiality` from the two held-out RMS values (the rules and defaults are explained there).

    Parameters
    ----------
    rms_base, rms_new : float
        Held-out RMS errors of the base and the candidate model.
    noise_floor : float
        White-noise RMS sigma, same unit.
    min_fraction, min_noise_ratio : float
        The two thresholds.
    unit : str
        Unit printed.

    Returns
    -------
    Materiality
    """
    rb, rn, s = float(rms_base), float(rms_new), float(noise_floor)
    if not (rb >= 0 and rn >= 0 and s >= 0 and math.isfinite(rb + rn + s)):
        raise ValueError("RMS values and the noise floor must be finite and >= 0")
    msb, msn, s2 = rb * rb, rn * rn, s * s
    struct_b = math.sqrt(max(msb - s2, 0.0))
    struct_n = math.sqrt(max(msn - s2, 0.0))
    dms = msb - msn
    frac = _sig(dms / (msb - s2)) if msb > s2 else 0.0
    removed = _sig(math.copysign(math.sqrt(abs(dms)), dms))
    need_abs = _sig(min_noise_ratio * s)
    why = []
    if msb <= s2:
        why.append(f"the base model's held-out error ({rb:.4g} {unit}) is not above the noise floor ({s:.4g} {unit}): "
                   "no structured error to remove")
    else:
        if not frac >= min_fraction:
            why.append(f"removes {100.0 * frac:.4g} % of the structured held-out mean square (< {100.0 * min_fraction:.4g} %)")
        if not removed >= need_abs:
            why.append(f"removes {removed:.4g} {unit} rms (< {min_noise_ratio:.4g} x noise floor = {need_abs:.4g} {unit})")
        if not removed > 0:
            why.append("does not lower the held-out error")
    ok = not why
    reason = (f"removes {100.0 * frac:.4g} % of the structured held-out mean square and {removed:.4g} {unit} rms"
              if ok else "; ".join(why))
    return Materiality(rb, rn, s, struct_b, struct_n, frac, removed, float(min_fraction), float(min_noise_ratio),
                       ok, reason, unit)


def materiality(e_base, e_new, noise_floor: float, min_fraction: float = MIN_FRACTION,
                min_noise_ratio: float = MIN_NOISE_RATIO, *, unit: str = "µm") -> Materiality:
    """Is the held-out improvement a material part of the structured error?

    The structured held-out error of the base model is what lies above the white noise floor sigma,
    s_base = sqrt(max(rms_base^2 - sigma^2, 0)).  The effect removes ms_base - ms_new of mean square.
    It is **material** when both

    1. ``fraction = (ms_base - ms_new) / s_base^2 >= min_fraction`` (default 10 %): it removes at least a
       tenth of the structured mean square (an effect of RMS >= 0.32 s_base, orthogonal components
       adding in mean square), and
    2. ``removed_rms = sqrt(ms_base - ms_new) >= min_noise_ratio * sigma`` (default 0.5): what it
       removes has an RMS of at least half the noise floor (it raises the residual's RMS by >= 12 %
       when it is missing: visible above the noise, not only in a 10^5-sample average).

    Why these defaults (the issue's examples; ms in nm²):

    * 200 → 195 nm against a 13 nm floor: fraction = (40000 - 38025) / (40000 - 169) = 4.96 % < 10 %:
      **refused** by rule 1 (by a factor 2; 44 nm removed passes rule 2) -- the misspecified case, where
      any flexible candidate absorbs a few % of a large structured error.
    * 7.11 → 7.09 nm: removed_rms = sqrt(7.11² - 7.09²) = 0.533 nm.  Rule 2 refuses it whenever
      sigma > 1.07 nm; rule 1 refuses it whenever sigma < 6.91 nm (fraction = 0.284 / (50.55 - sigma²)
      < 10 %); the ranges overlap, so it is **refused for every noise floor** (at sigma >= 7.11 nm
      there is no structured error at all).  The smallest factor of rule 2 that closes the gap is 0.077;
      0.5 leaves a margin of 6.5 at the critical sigma = 6.91 nm, so an error in the noise-floor estimate
      does not flip the decision.
    * 300 → 20 nm against 13 nm: fraction = 99.7 %, 299 nm removed: **accepted** by a wide margin.
    * Same rule as the engine's own materiality test of a parameter error (``_parameter_error``:
      10 % of the structured mean square), so findings and parameter errors are held to one standard.

    Cost: an effect that removes less than sigma/2 RMS is never a finding, however significant (with
    the benchmark's 4 nm noise: < 2 nm).  Lower ``min_noise_ratio`` (not below 0.08) to trade that.

    Parameters
    ----------
    e_base, e_new : array_like
        Paired held-out errors of the base and the candidate model.
    noise_floor : float
        White-noise RMS sigma (``stats.noise_floor``), same unit.
    min_fraction : float
        Rule 1's threshold (share of the structured mean square).
    min_noise_ratio : float
        Rule 2's threshold (in noise floors).
    unit : str
        Unit printed by ``text()``.

    Returns
    -------
    Materiality
        The RMS values, the structured errors, ``fraction``, ``removed_rms``, ``material``, ``reason``
        and ``text()``.
    """
    a_, b_ = _as_pair(e_base, e_new)
    return materiality_from_rms(math.sqrt(float(np.mean(a_ * a_))), math.sqrt(float(np.mean(b_ * b_))), noise_floor,
                                min_fraction, min_noise_ratio, unit=unit)


# --- the decision ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Decision:
    """Accept a candidate effect on held-out evidence: significant (``test``) and material."""

    accepted: bool
    alpha: float
    test: LossTest
    material: Materiality
    reasons: tuple = ()

    def text(self) -> str:
        """What the report prints: the verdict, the test line and the materiality line -- the numbers
        ``accepted`` was decided on."""
        head = "accepted" if self.accepted else "refused (" + "; ".join(self.reasons) + ")"
        return f"{head}. {self.test.text()} (alpha = {self.alpha:g}). {self.material.text()}."


def decide(e_base, e_new, noise_floor: float, alpha: float = ALPHA, *, method: str = "dm",
           min_fraction: float = MIN_FRACTION, min_noise_ratio: float = MIN_NOISE_RATIO, unit: str = "µm",
           **test_kwargs) -> Decision:
    """Held-out evidence for a candidate: accepted iff the paired loss test's one-sided p-value is
    below ``alpha`` **and** the improvement is material (:func:`materiality`).

    Parameters
    ----------
    e_base, e_new : array_like
        Paired held-out errors of the base and the candidate model.
    noise_floor : float
        White-noise RMS sigma.
    alpha : float
        Level for the p-value (default 0.01, the diagnosis' level; pass the Holm-adjusted comparison,
        i.e. alpha / (m - rank), or adjust ``test.p_value`` over the round's candidates yourself).
    method : {"dm", "bootstrap"}
        See :func:`paired_loss_test`.
    min_fraction, min_noise_ratio : float
        See :func:`materiality`.
    unit : str
        Unit printed.
    **test_kwargs
        Passed to :func:`paired_loss_test` (``block``, ``scheme``, ``n_boot``, ``seed``, ...).

    Returns
    -------
    Decision
        ``accepted``, the reasons, the :class:`LossTest` and :class:`Materiality`, and ``text()``.
    """
    t = paired_loss_test(e_base, e_new, method=method, **test_kwargs)
    m = materiality(e_base, e_new, noise_floor, min_fraction, min_noise_ratio, unit=unit)
    sig = t.significant(alpha)
    reasons = []
    if sig:
        reasons.append(f"significant: t = {t.statistic:.4g}, p = {t.p_value:.4g} < alpha = {alpha:g}")
    else:
        reasons.append(f"not significant: t = {t.statistic:.4g}, p = {t.p_value:.4g} >= alpha = {alpha:g}")
    reasons.append(("material: " if m.material else "not material: ") + m.reason)
    ok = bool(sig and m.material)
    if not ok:
        reasons = [r for r in reasons if r.startswith("not ")]
    return Decision(ok, float(alpha), t, m, tuple(reasons))


# --- identifiability ---------------------------------------------------------------------------------

class Interval(NamedTuple):
    """A parameter's estimate and confidence interval (in the parameter's own unit)."""

    estimate: float
    lo: float
    hi: float

    def text(self, unit: str = "", level: float = 0.95) -> str:
        u = f" {unit}" if unit else ""
        return f"{self.estimate:.4g}{u} ({100 * level:.0f} % CI {self.lo:.4g} to {self.hi:.4g}{u})"


@dataclass(frozen=True)
class ParameterIntervals(Mapping):
    """Confidence intervals of a least-squares fit, a read-only mapping name -> :class:`Interval`."""

    intervals: dict
    se: dict                   # standard errors in the fitted coordinates (z)
    level: float
    n: int                     # residuals
    n_eff: float               # effective number of residuals (N / tau)
    tau: float                 # variance inflation (integrated autocorrelation time of the residual)
    dof: float                 # Student-t degrees of freedom, max(n_eff - p, 1)
    correction: str
    lag: int                   # Bartlett lag used (for tau: of the prewhitened residual; sandwich: of the scores)
    at_bound: dict = field(default_factory=dict)
    rank: int = 0

    def __getitem__(self, k):
        return self.intervals[k]

    def __iter__(self) -> Iterator:
        return iter(self.intervals)

    def __len__(self) -> int:
        return len(self.intervals)


def _dense(J):
    if hasattr(J, "toarray"):
        return np.asarray(J.toarray(), dtype=float)
    if hasattr(J, "matmat") and not isinstance(J, np.ndarray):
        return np.asarray(J.matmat(np.eye(J.shape[1])), dtype=float)
    return np.asarray(J, dtype=float)


def _mapped(f, z: float) -> float:
    """``f(z)``, an overflow (e.g. ``10**z`` at the end of a huge interval) as +-inf."""
    try:
        return float(f(z))
    except OverflowError:
        return math.inf if z > 0 else -math.inf


def parameter_intervals(result, names: Sequence[str], level: float = 0.95, *, correction: str = "neff",
                        from_z: Sequence[Callable[[float], float] | None] | None = None,
                        lag: int | None = None, rcond: float | None = None) -> ParameterIntervals:
    """Confidence intervals from the Jacobian at a ``scipy.optimize.least_squares`` optimum.

    Cov(theta) = s^2 tau (J^T J)^+ with s^2 = RSS / (N - p) and J = ``result.jac`` (for the diagnosis'
    variable projection, J of the projected residual: the covariance of the effect's parameters with
    the nominal ones profiled out).  Correlated residuals are accounted for by an effective-N
    correction: tau = (long-run variance of the residual: AR(p)-prewhitened Bartlett, Newey-West 1994
    lag, :func:`hac_long_run_variance`) / (its variance), clipped to >= 1 -- the residual's integrated
    autocorrelation time -- so that N_eff = N / tau and the variance is inflated by tau; the quantile is
    Student t with max(N_eff - p, 1) degrees of freedom.  This is exact when the Jacobian's columns vary
    slowly against the residual's correlation time (offsets, exponentials, drifts; two seeded runs of
    200: 88.5 and 92.5 % coverage of a 95 % interval with AR(1) phi = 0.9 residuals and N = 300, the
    textbook one 30-32 %), and
    conservative for a positively correlated residual when the columns vary faster; it can be too
    narrow when a column oscillates where the residual's spectrum peaks.  ``correction="sandwich"``
    covers that case: (J^T J)^-1 Omega (J^T J)^-1, Omega the Bartlett long-run covariance of the scores
    J_t r_t (not prewhitened; Newey-West 1994 lag of their sum) times N / (N - p), degrees of freedom as
    for "neff" (less accurate than "neff" for slowly varying columns: 82 % in the test above).
    ``"none"``: tau = 1, the textbook white-noise interval.  Directions the Jacobian does not determine
    (singular values below ``rcond`` times the largest; default sqrt(eps) = 1.5e-8, the accuracy of a
    finite-difference Jacobian) give infinite intervals.  ``result.active_mask`` marks parameters on a
    bound (``at_bound``; their intervals mean little).  Only ``loss="linear"`` fits.

    Parameters
    ----------
    result : scipy.optimize.OptimizeResult
        What ``least_squares`` returned (``x``, ``fun``, ``jac``, ``active_mask``).
    names : sequence of str
        One name per fitted coordinate.
    level : float
        Two-sided confidence level.
    correction : {"neff", "sandwich", "none"}
        Treatment of correlated residuals (see above).
    from_z : sequence of callables, optional
        Per coordinate, the monotone map from the fitted coordinate to the parameter (e.g.
        ``lambda z: 10**z`` for the diagnosis' log-scaled parameters, ``Param.from_z``); ``None``
        entries are the identity.  The interval is mapped end to end (so it is asymmetric for a log
        parameter).
    lag : int, optional
        Bartlett lag; default Newey-West 1994 automatic.
    rcond : float, optional
        Relative singular-value cut-off for the rank (default sqrt(eps)).

    Returns
    -------
    ParameterIntervals
        Mapping name -> Interval(estimate, lo, hi), plus the standard errors, N, N_eff, tau, dof, lag.
    """
    x = np.asarray(result.x, dtype=float)
    r = np.asarray(result.fun, dtype=float).ravel()
    J = _dense(result.jac)
    n, p = J.shape
    names = list(names)
    if len(names) != p or x.size != p:
        raise ValueError(f"{len(names)} names for {p} fitted parameters")
    if n <= p:
        raise ValueError(f"{n} residuals for {p} parameters: no interval")
    if correction not in ("neff", "sandwich", "none"):
        raise ValueError(f"correction must be 'neff', 'sandwich' or 'none', not {correction!r}")
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    tol = (s[0] if s.size else 0.0) * (math.sqrt(np.finfo(float).eps) if rcond is None else float(rcond))
    good = s > tol
    rank = int(np.count_nonzero(good))
    V = Vt.T
    pinv_sq = V[:, good] @ np.diag(1.0 / s[good] ** 2) @ V[:, good].T          # (J^T J)^+
    # a coordinate touching the null space is not determined
    null_part = np.sum(V[:, ~good] ** 2, axis=1) if (~good).any() else np.zeros(p)
    rss = float(r @ r)
    s2 = rss / (n - p)
    g0 = float(np.mean((r - r.mean()) ** 2))
    if correction == "none" or g0 <= 0:
        tau, L = 1.0, 0
    else:
        lrv, L, _, _ = hac_long_run_variance(r, lag, prewhiten=True)
        tau = max(1.0, lrv / g0)
    if correction == "sandwich":
        G = J * r[:, None]
        Om = G.T @ G
        L = newey_west_bandwidth(G.sum(axis=1)) if lag is None else int(min(max(0, lag), n - 1))
        for k in range(1, L + 1):
            w = 1.0 - k / (L + 1.0)
            C = G[k:].T @ G[:-k]
            Om += w * (C + C.T)
        cov = pinv_sq @ Om @ pinv_sq * (n / (n - p))
    else:
        cov = s2 * tau * pinv_sq
    n_eff = n / tau
    dof = max(n_eff - p, 1.0)
    q = float(stats.t.ppf(0.5 + level / 2.0, dof))
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    se = np.where(null_part > 1e-12, np.inf, se)
    maps = list(from_z) if from_z is not None else [None] * p
    if len(maps) != p:
        raise ValueError("from_z must have one entry per parameter")
    out, ses, bound = {}, {}, {}
    am = np.asarray(getattr(result, "active_mask", np.zeros(p)), dtype=int)
    with np.errstate(over="ignore", invalid="ignore"):
        for i, nm in enumerate(names):
            z, lo, hi = float(x[i]), float(x[i] - q * se[i]), float(x[i] + q * se[i])
            f = maps[i]
            if f is not None:
                z, lo, hi = _mapped(f, z), _mapped(f, lo), _mapped(f, hi)
                lo, hi = min(lo, hi), max(lo, hi)
            out[nm] = Interval(z, lo, hi)
            ses[nm] = float(se[i])
            bound[nm] = bool(am[i] != 0) if am.size == p else False
    return ParameterIntervals(out, ses, float(level), int(n), float(n_eff), float(tau), float(dof), correction,
                              int(L), bound, rank)


def identifiable(name: str, value: float, interval, *, kind: str = "other", span_s: float | None = None,
                 fs: float | None = None, stroke: float | None = None, null_value: float | None = None,
                 level: float = 0.95, unit: str = "") -> tuple[bool, str]:
    """Can the record determine this parameter?  A parameter it cannot determine is not evidence.

    Rules (every one that fails is named in the reason):

    * ``kind="time_constant"`` (seconds): the estimate **and the whole interval** must lie in
      [3/fs, span_s] (``TAU_MIN_SAMPLES`` / fs to ``TAU_MAX_SPANS`` x span_s, both inclusive).  Shorter
      than three sampling intervals, an exponential is a lag of a sample or two, which a delay or a
      filter explains as well; longer than the fitted span, the record shows less than 1 - 1/e of its
      settling, a (1 - exp(-t/tau)) ~ a t / tau, and only the ratio a / tau (a drift) is determined.
    * ``kind="amplitude"``: |estimate| and both interval ends within [-stroke, stroke] (the stage
      cannot produce more; an interval beyond the stroke means the data do not bound it).
    * any kind, ``null_value`` given (the parameter value at which the effect vanishes: 0 for a gain or
      a delay, inf for a cut-off frequency): the interval must exclude it.
    * the interval must be finite (except a time constant's or amplitude's, already refused above).

    Parameters
    ----------
    name : str
        Parameter name (for the reason).
    value : float
        Estimate.
    interval : Interval or (lo, hi) or (estimate, lo, hi)
        Its confidence interval (:func:`parameter_intervals`).
    kind : {"time_constant", "amplitude", "other"}
    span_s : float, optional
        The fitted span in seconds (required for a time constant).
    fs : float, optional
        Sample rate in Hz (required for a time constant).
    stroke : float, optional
        The stage's stroke, in the amplitude's unit (required for an amplitude).
    null_value : float, optional
        The no-effect value.
    level : float
        The interval's level (for the reason).
    unit : str
        The parameter's unit (for the reason).

    Returns
    -------
    (bool, str)
        ``(True, "name = ... (95 % CI ...): identified")`` or ``(False, reason)``.
    """
    iv = tuple(float(v) for v in interval)
    lo, hi = (iv[1], iv[2]) if len(iv) == 3 else (iv[0], iv[1])
    lo, hi = min(lo, hi), max(lo, hi)
    v = float(value)
    u = f" {unit}" if unit else ""
    desc = f"{name} = {v:.4g}{u} ({100 * level:.0f} % CI {lo:.4g} to {hi:.4g}{u})"
    why = []
    if kind == "time_constant":
        if span_s is None or fs is None:
            raise ValueError("a time constant needs span_s and fs")
        tmin, tmax = TAU_MIN_SAMPLES / float(fs), TAU_MAX_SPANS * float(span_s)
        if not (v >= tmin and lo >= tmin):
            why.append(f"shorter than {TAU_MIN_SAMPLES:g} samples (3/fs = {tmin:.4g} s) or not bounded below by them: "
                       "a lag of a few samples, not a time constant")
        if not (v <= tmax and hi <= tmax):
            why.append(f"longer than the fitted span ({float(span_s):.4g} s) or not bounded within it: "
                       "the record cannot determine a time constant longer than itself (only a drift rate)")
    elif kind == "amplitude":
        if stroke is None:
            raise ValueError("an amplitude needs the stroke")
        S_ = float(stroke)
        if not (abs(v) <= S_ and max(abs(lo), abs(hi)) <= S_):
            why.append(f"larger than the stroke ({S_:.4g}{u}) or not bounded within it")
    elif kind != "other":
        raise ValueError(f"kind must be 'time_constant', 'amplitude' or 'other', not {kind!r}")
    if null_value is not None:
        nv = float(null_value)
        if lo <= nv <= hi or (math.isinf(nv) and math.isinf(hi if nv > 0 else lo)):
            why.append(f"the interval includes the no-effect value {nv:g}{u}")
    if not why and not (math.isfinite(lo) and math.isfinite(hi) and math.isfinite(v)):
        why.append("the interval is not finite: the record does not determine it")
    if why:
        return False, f"{desc} unidentifiable: " + "; ".join(why)
    return True, f"{desc}: identified"
