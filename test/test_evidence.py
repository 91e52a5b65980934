"""piezo_control.tools.diagnose.evidence: the held-out loss test under correlated errors (size, power,
a hand computation), materiality (issue 11's examples), parameter intervals and identifiability, the
printed evidence equal to the decided one, and speed.

Simulation sizes are fixed and seeded, so every number here is deterministic; the bounds are set so
that the failure each test guards against (an iid variance under coloured errors, a variance too
large, a wrong sign, a decision on other numbers than the printed ones) falls clearly outside them.
Run with ``-s`` to see the measured rates and times.
"""
import math
import re
import time

import numpy as np
import pytest
from scipy import signal, stats
from scipy.optimize import least_squares

from piezo_control.tools.diagnose import evidence as E
from piezo_control.tools.diagnose import stats as S

PHI = 0.95           # AR(1) coefficient of the errors: strongly coloured, as under misspecification
N_SIZE = 10_000      # held-out samples per replication
R_SIZE = 400         # replications
ALPHA = 0.05
Z = stats.norm.ppf(1 - ALPHA)


def ar1(rng, n, phi, burn=500):
    """Unit-variance AR(1)."""
    w = rng.standard_normal(n + burn)
    return signal.lfilter([math.sqrt(1 - phi**2)], [1.0, -phi], w)[burn:]


def naive_iid_rejects(e0, e1):
    """The paired test that treats the held-out samples as independent."""
    d = e0**2 - e1**2
    return d.mean() / (d.std(ddof=1) / math.sqrt(d.size)) > Z


@pytest.fixture(scope="module")
def null_rates():
    """Two models with equal expected loss: independent AR(1) errors of equal variance."""
    rej = {"dm": 0, "circular": 0, "stationary": 0, "naive": 0, "current_lr": 0}
    for i in range(R_SIZE):
        rng = np.random.default_rng(10_000 + i)
        e0, e1 = ar1(rng, N_SIZE, PHI), ar1(rng, N_SIZE, PHI)
        rej["dm"] += E.paired_loss_test(e0, e1).p_value < ALPHA
        rej["circular"] += E.paired_loss_test(e0, e1, method="bootstrap", seed=i).p_value < ALPHA
        rej["stationary"] += E.paired_loss_test(e0, e1, method="bootstrap", scheme="stationary", seed=i).p_value < ALPHA
        rej["naive"] += bool(naive_iid_rejects(e0, e1))
        # the engine's current held-out rule (Bartlett N_eff likelihood ratio), for the record only
        rej["current_lr"] += S.heldout_lr(e0, e1) >= S.chi2_threshold(ALPHA, 1)
    rates = {k: v / R_SIZE for k, v in rej.items()}
    print(f"\nsize at alpha = {ALPHA} (AR(1) phi = {PHI}, N = {N_SIZE}, {R_SIZE} replications): {rates}")
    return rates


def test_dm_size_under_coloured_null(null_rates):
    assert 0.03 <= null_rates["dm"] <= 0.08, null_rates


def test_naive_iid_test_over_rejects_on_the_same_data(null_rates):
    # the failure: with coloured errors an iid variance makes noise "significant"
    assert null_rates["naive"] > 0.30, null_rates
    assert null_rates["naive"] > 4 * null_rates["dm"]


@pytest.mark.parametrize("scheme", ["circular", "stationary"])
def test_bootstrap_size_under_coloured_null(null_rates, scheme):
    assert 0.02 <= null_rates[scheme] <= 0.09, null_rates


def test_dm_size_when_the_loss_is_a_slow_part_plus_white_noise():
    """The realistic null: a slow structured error (AR(1), phi = 0.99) plus white sensor noise of 1/5
    its RMS in both models.  AR(1) prewhitening sees a small phi and leaves the slow part in the
    residual (it rejects ~16 %); the AIC-chosen AR order keeps the size."""
    R, N = 400, N_SIZE
    rej = {"aic": 0, "ar1": 0}
    for i in range(R):
        rng = np.random.default_rng(40_000 + i)
        e0 = ar1(rng, N, 0.99) + 0.2 * rng.standard_normal(N)
        e1 = ar1(rng, N, 0.99) + 0.2 * rng.standard_normal(N)
        rej["aic"] += E.paired_loss_test(e0, e1).p_value < ALPHA
        rej["ar1"] += E.paired_loss_test(e0, e1, prewhiten=1).p_value < ALPHA
    rates = {k: v / R for k, v in rej.items()}
    print(f"\nsize, slow (phi = 0.99) + white errors, N = {N}, {R} replications: {rates}")
    assert 0.03 <= rates["aic"] <= 0.09 and rates["ar1"] > 0.11, rates


def test_power_on_a_real_improvement():
    """The new model removes 60 % of the structured part s of the base error (s AR(1), white noise
    beside it).  sigma_s is chosen so that the ideal test has z ~ 4 (power ~ 99 %): a variance twice
    too large (z ~ 2.9, power ~ 89 %) or a two-sided / wrong-signed test fails the bound."""
    R, N, sig_s = 400, N_SIZE, 0.06
    hits = {"dm": 0, "circular": 0}
    for i in range(R):
        rng = np.random.default_rng(20_000 + i)
        s = sig_s * ar1(rng, N, PHI)
        e0 = s + rng.standard_normal(N)
        e1 = e0 - 0.6 * s
        hits["dm"] += E.paired_loss_test(e0, e1).p_value < ALPHA
        hits["circular"] += E.paired_loss_test(e0, e1, method="bootstrap", seed=i).p_value < ALPHA
    power = {k: v / R for k, v in hits.items()}
    print(f"\npower at alpha = {ALPHA} ({R} replications): {power}")
    assert power["dm"] > 0.95 and power["circular"] > 0.95, power


def test_a_worse_model_is_never_better():
    rng = np.random.default_rng(3)
    s = ar1(rng, 5000, PHI)
    e0 = 0.1 * s + rng.standard_normal(5000)
    t = E.paired_loss_test(e0, e0 + 0.5 * s)
    assert t.mean_diff < 0 and t.p_value > 0.99 and t.rss_reduction < 0


# --- the DM statistic by hand ---------------------------------------------------------------------------

E_BASE = np.array([0.9, -1.3, 1.7, 0.4, -2.1, 1.1, 0.3, -0.8, 1.9, -0.2, 0.7, -1.5])
E_NEW = np.array([0.5, -0.9, 1.8, 0.1, -1.2, 0.6, 0.4, -0.7, 1.0, 0.3, 0.2, -1.1])


def bartlett_by_hand(x, L):
    """gamma_0 + 2 sum_{k=1}^{L} (1 - k/(L+1)) gamma_k, each gamma_k summed explicitly."""
    n = len(x)
    m = sum(x) / n
    tot = 0.0
    for k in range(L + 1):
        g = sum((x[t] - m) * (x[t + k] - m) for t in range(n - k)) / n
        tot += g if k == 0 else 2 * (1 - k / (L + 1)) * g
    return tot


@pytest.mark.parametrize("prewhiten", [False, 1])
def test_dm_statistic_equals_a_direct_computation(prewhiten):
    n, L = len(E_BASE), 2
    d = [a * a - b * b for a, b in zip(E_BASE, E_NEW)]
    dbar = sum(d) / n
    if prewhiten:
        xc = [v - dbar for v in d]
        phi = sum(xc[t] * xc[t - 1] for t in range(1, n)) / sum(v * v for v in xc)
        u = [xc[t] - phi * xc[t - 1] for t in range(1, n)]
        lrv = bartlett_by_hand(u, L) / (1 - phi) ** 2
    else:
        lrv = bartlett_by_hand(d, L)
    dm = dbar / math.sqrt(lrv / n)
    hln = math.sqrt((n + 1 - 2 * 1 + 1 * 0 / n) / n)          # h = 1
    stat = dm * hln
    p = stats.t.sf(stat, n - 1)
    t = E.paired_loss_test(E_BASE, E_NEW, block=L, prewhiten=prewhiten)
    assert t.mean_diff == pytest.approx(dbar, rel=1e-12)
    assert t.se == pytest.approx(math.sqrt(lrv / n), rel=1e-10)
    assert t.statistic == pytest.approx(stat, rel=6e-4)        # rounded to the 4 digits printed
    assert t.p_value == pytest.approx(p, rel=2e-3)
    assert t.df == n - 1 and t.block == L and t.block_rule.startswith("given")


def test_newey_west_1994_bandwidth_by_hand():
    rng = np.random.default_rng(7)
    x = ar1(rng, 2000, 0.6)
    n = len(x)
    m = int(4 * (n / 100) ** (2 / 9))
    xc = x - x.mean()
    g = [float(np.dot(xc[: n - k], xc[k:])) / n for k in range(m + 1)]
    s0 = g[0] + 2 * sum(g[1:])
    s1 = 2 * sum(j * g[j] for j in range(1, m + 1))
    L = int(1.1447 * ((s1 / s0) ** 2) ** (1 / 3) * n ** (1 / 3))
    assert E.newey_west_bandwidth(x) == L
    t = E.paired_loss_test(x, 0.9 * x, prewhiten=False)
    assert t.block == E.newey_west_bandwidth(x**2 - 0.81 * x**2)


# --- materiality: the examples -------------------------------------------------------------------

def test_materiality_200_to_195_nm_against_13_nm_is_refused():
    m = E.materiality_from_rms(0.200, 0.195, 0.013)
    assert not m.material
    assert m.fraction == pytest.approx(1975 / 39831, rel=1e-3)          # 4.96 % of the structured mean square
    assert "structured" in m.reason and "%" in m.reason
    assert m.removed_rms == pytest.approx(math.sqrt(0.2**2 - 0.195**2), rel=1e-3)   # 44 nm: rule 2 alone passes


@pytest.mark.parametrize("sigma_nm", [0.0, 0.5, 1.0, 2.0, 4.0, 6.0, 6.9, 6.95, 7.0, 7.05, 7.1, 7.2, 13.0])
def test_materiality_7_11_to_7_09_nm_is_refused_at_every_noise_floor(sigma_nm):
    m = E.materiality_from_rms(7.11e-3, 7.09e-3, sigma_nm * 1e-3)
    assert not m.material, m.text()


def test_materiality_300_to_20_nm_against_13_nm_passes():
    m = E.materiality_from_rms(0.300, 0.020, 0.013)
    assert m.material, m.text()
    assert m.fraction > 0.99 and m.removed_rms > 0.29


def test_materiality_from_arrays_matches_from_rms():
    rng = np.random.default_rng(1)
    for rb, rn, s in ((0.200, 0.195, 0.013), (0.300, 0.020, 0.013)):
        a, b = rng.standard_normal(4000), rng.standard_normal(4000)
        a *= rb / math.sqrt(np.mean(a**2))
        b *= rn / math.sqrt(np.mean(b**2))
        m1, m2 = E.materiality(a, b, s), E.materiality_from_rms(rb, rn, s)
        assert m1.material == m2.material and m1.fraction == pytest.approx(m2.fraction, rel=1e-3)


def test_significant_but_immaterial_is_refused():
    """The issue's case: a strongly coloured structured error of 200 nm, a candidate that removes 1 % of
    it (RSS -2 %) on 250 000 held-out samples.  Overwhelmingly 'significant', not material."""
    rng = np.random.default_rng(11)
    n = 250_000
    s = 0.2 * ar1(rng, n, 0.999)
    w = 0.013 * rng.standard_normal(n)
    e0, e1 = s + w, 0.99 * s + w
    dec = E.decide(e0, e1, 0.013)
    assert dec.test.p_value < 1e-6 and dec.test.rss_reduction == pytest.approx(0.02, abs=0.002)
    assert not dec.accepted
    assert any("structured" in r for r in dec.reasons) and not any("not significant" in r for r in dec.reasons)
    g = S.heldout_lr(e0, e1)
    print(f"\nissue case: DM t = {dec.test.statistic}, p = {dec.test.p_value}; current rule held-out LR = {g:.4g} "
          f"vs threshold {S.chi2_threshold(0.01, 1):.4g}; decision: {dec.text()}")


# --- the printed evidence is the decided evidence ---------------------------------------------------------

NUM = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|inf|nan)"


def parse(text):
    t = float(re.search(r"\bt = " + NUM, text).group(1))
    p = float(re.search(r"\bp = " + NUM, text).group(1))
    frac = float(re.search(r"removes " + NUM + r" % of the structured mean square", text).group(1))
    rem = float(re.search(r"and " + NUM + r" µm rms", text).group(1))
    need = float(re.search(r"noise floor = " + NUM + " µm", text).group(1))
    return t, p, frac, rem, need


@pytest.mark.parametrize("method", ["dm", "bootstrap"])
@pytest.mark.parametrize("case", ["accepted", "immaterial", "insignificant"])
def test_text_holds_the_numbers_the_decision_used(method, case):
    rng = np.random.default_rng(5)
    n, sig = 20_000, 0.004
    s = 0.02 * ar1(rng, n, PHI)
    w = sig * rng.standard_normal(n)
    e0 = s + w
    e1 = {"accepted": 0.3 * s + w, "immaterial": 0.99 * s + w,
          "insignificant": s + sig * rng.standard_normal(n)}[case]
    alpha = 0.01
    dec = E.decide(e0, e1, sig, alpha=alpha, method=method)
    txt = dec.text()
    t, p, frac, rem, need = parse(txt)
    assert t == dec.test.statistic and p == dec.test.p_value
    assert frac == pytest.approx(100 * dec.material.fraction, rel=1e-9) and rem == dec.material.removed_rms
    # the decision re-made from the printed numbers alone
    assert dec.accepted == (p < alpha and frac >= 100 * E.MIN_FRACTION and rem >= need)
    assert dec.accepted == (case == "accepted"), txt
    assert txt.startswith("accepted") == dec.accepted
    assert (dec.test.text() in txt) and (dec.material.text() in txt)


# --- parameter intervals and identifiability ---------------------------------------------------------------

def _fit_exponential(t, y, tau0, log=False):
    if log:
        res = least_squares(lambda z: z[0] * (1 - np.exp(-t / 10 ** z[1])) - y, [0.8, math.log10(tau0)])
        return E.parameter_intervals(res, ["a", "tau"], from_z=[None, lambda z: 10**z])
    res = least_squares(lambda z: z[0] * (1 - np.exp(-t / z[1])) - y, [0.8, tau0])
    return E.parameter_intervals(res, ["a", "tau"])


def _coverage(R, phi, correction, log=False):
    fs, T, tau, sig = 100.0, 3.0, 0.5, 0.05
    t = np.arange(int(T * fs)) / fs
    cov = 0
    for i in range(R):
        rng = np.random.default_rng(30_000 + i)
        noise = ar1(rng, t.size, phi) if phi else rng.standard_normal(t.size)
        y = 1 - np.exp(-t / tau) + sig * noise
        if correction == "neff":
            iv = _fit_exponential(t, y, 0.75, log)
        else:
            res = least_squares(lambda z: z[0] * (1 - np.exp(-t / z[1])) - y, [0.8, 0.75])
            iv = E.parameter_intervals(res, ["a", "tau"], correction=correction)
        cov += iv["tau"].lo <= tau <= iv["tau"].hi
    return cov / R


def test_interval_covers_the_true_time_constant_with_white_noise():
    c, c_log = _coverage(200, 0.0, "neff"), _coverage(200, 0.0, "neff", log=True)
    print(f"\n95 % interval coverage of tau, white noise, 200 replications: {c} (log-parameterised {c_log})")
    assert 0.90 <= c <= 0.99 and 0.90 <= c_log <= 0.99


def test_effective_n_correction_restores_coverage_with_coloured_residuals():
    c_none, c_neff = _coverage(200, 0.9, "none"), _coverage(200, 0.9, "neff")
    print(f"\n95 % interval coverage of tau, AR(1) phi = 0.9 residual: textbook {c_none}, effective-N {c_neff}")
    assert c_none < 0.6 and 0.85 <= c_neff <= 0.99


def test_a_record_ten_times_shorter_than_tau_does_not_determine_it():
    tau, fs = 0.5, 2000.0
    span = tau / 10
    t = np.arange(int(span * fs)) / fs
    y = 1 - np.exp(-t / tau) + 0.02 * np.random.default_rng(2).standard_normal(t.size)
    for log in (False, True):
        iv = _fit_exponential(t, y, 0.75, log)
        I = iv["tau"]
        assert I.hi - I.lo > 5 * span, I                      # wide: many spans
        ok, why = E.identifiable("tau", I.estimate, I, kind="time_constant", span_s=span, fs=fs, unit="s")
        assert not ok and "span" in why, why
    # the same system on a record six time constants long is identified, and its interval is reported
    t = np.arange(300) / 100.0
    y = 1 - np.exp(-t / tau) + 0.05 * np.random.default_rng(2).standard_normal(t.size)
    iv = _fit_exponential(t, y, 0.75)
    ok, why = E.identifiable("tau", iv["tau"].estimate, iv["tau"], kind="time_constant", span_s=3.0, fs=100.0, unit="s")
    assert ok and "identified" in why and f"{iv['tau'].lo:.4g}" in why, why
    assert iv["tau"].lo < tau < iv["tau"].hi and iv["tau"].hi - iv["tau"].lo < 0.1


def test_identifiability_rules():
    fs, span = 1000.0, 2.0
    tc = dict(kind="time_constant", span_s=span, fs=fs)
    # bounds inclusive: [3/fs, span]
    assert E.identifiable("tau", 3 / fs, (3 / fs, 3 / fs), **tc)[0]
    assert E.identifiable("tau", span, (span, span), **tc)[0]
    ok, why = E.identifiable("tau", 2 / fs, (1.5 / fs, 2.5 / fs), **tc)
    assert not ok and "3 samples" in why
    ok, why = E.identifiable("tau", 0.5, (0.001, 0.9), **tc)       # lower end below 3 samples
    assert not ok and "3 samples" in why
    ok, why = E.identifiable("tau", 1.5, (0.9, 2.5), **tc)         # upper end beyond the span
    assert not ok and "span" in why
    ok, why = E.identifiable("gain", 0.2, (-0.1, 0.5), null_value=0.0)
    assert not ok and "no-effect" in why
    assert E.identifiable("gain", 0.2, (0.1, 0.3), null_value=0.0)[0]
    ok, why = E.identifiable("cutoff_hz", 500.0, (200.0, math.inf), null_value=math.inf)
    assert not ok and "no-effect" in why
    ok, why = E.identifiable("warmup_um", 40.0, E.Interval(40.0, 30.0, 50.0), kind="amplitude", stroke=15.0, unit="µm")
    assert not ok and "stroke" in why
    ok, why = E.identifiable("warmup_um", 4.0, (3.0, 20.0), kind="amplitude", stroke=15.0)
    assert not ok and "stroke" in why
    ok, why = E.identifiable("x", 1.0, (-math.inf, math.inf))
    assert not ok and "not finite" in why


def test_rank_deficient_jacobian_gives_an_infinite_interval():
    t = np.linspace(0, 1, 50)
    y = 2 * t + 0.01 * np.random.default_rng(0).standard_normal(50)
    res = least_squares(lambda z: (z[0] + z[1]) * t - y, [0.5, 0.5])     # only a + b is determined
    iv = E.parameter_intervals(res, ["a", "b"])
    assert iv.rank == 1 and math.isinf(iv["a"].hi) and math.isinf(iv["b"].lo)
    assert not E.identifiable("a", iv["a"].estimate, iv["a"], null_value=0.0)[0]


# --- reproducibility, input checks, speed ---------------------------------------------------------------

def test_bootstrap_is_seeded():
    rng = np.random.default_rng(4)
    e0, e1 = ar1(rng, 30_000, PHI), ar1(rng, 30_000, PHI)
    for scheme in ("circular", "stationary"):
        a = E.paired_loss_test(e0, e1, method="bootstrap", scheme=scheme, seed=1)
        b = E.paired_loss_test(e0, e1, method="bootstrap", scheme=scheme, seed=1)
        c = E.paired_loss_test(e0, e1, method="bootstrap", scheme=scheme, seed=2)
        key = lambda x: (x.statistic, x.p_value, x.se, x.mean_diff, x.block, x.aggregate)  # noqa: E731
        assert key(a) == key(b) and a.se != c.se
        assert a.n_boot == 1000 and a.block_rule.startswith("Politis-White")


def test_bad_input():
    with pytest.raises(ValueError):
        E.paired_loss_test(np.ones(100), np.ones(99))
    with pytest.raises(ValueError):
        E.paired_loss_test(np.ones(100), np.full(100, np.nan))
    with pytest.raises(ValueError):
        E.paired_loss_test(np.ones(100), np.ones(100), method="iid")
    t = E.paired_loss_test(np.ones(100), np.ones(100))
    assert t.statistic == 0.0 and t.p_value == 0.5          # identical models: no evidence either way


def test_bootstrap_speed_on_250000_samples():
    rng = np.random.default_rng(6)
    n = 250_000
    s = ar1(rng, n, PHI)
    e0 = s + 0.3 * rng.standard_normal(n)
    e1 = e0 - 0.01 * s
    times = {}
    for scheme in ("circular", "stationary"):
        t0 = time.perf_counter()
        r = E.paired_loss_test(e0, e1, method="bootstrap", scheme=scheme, n_boot=1000, seed=0)
        times[scheme] = time.perf_counter() - t0
        assert r.n_samples == n and r.n_boot == 1000
    t0 = time.perf_counter()
    E.paired_loss_test(e0[:100_000], e1[:100_000], method="bootstrap", n_boot=1000, seed=0)
    times["circular, 100 000 samples"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    E.paired_loss_test(e0, e1)
    times["dm"] = time.perf_counter() - t0
    print("\n1000-replicate bootstrap / DM on 250 000 samples [s]: " + ", ".join(f"{k} {v:.3f}" for k, v in times.items()))
    assert max(times.values()) < 2.0, times
