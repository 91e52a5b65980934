"""Seed 001's cores: the RAIO (Eq. 3, Lemmas 1-2, wiping-out), the DBPNN (Eq. 5) and its Levenberg-Marquardt
training (Eqs. 4, 6-8), the MRPI inverse (Eqs. 12-14 as read), against the equations."""
import math

import numpy as np
import pytest

from piezo_control.core.models.prandtl_ishlinskii import run_play_operators, PlayOperatorBank
from piezo_control.core.models.rate_dependent import (DBPNN, DBPNNParams, MRPI, MRPIParams, RAIO, mrpi_operators,
                                                       mrpi_paper, mrpi_thresholds, network, network_jacobian)
from piezo_control.tools.identification.rate_dependent import (eis_ambiguity_rmse, fit_mrpi, levenberg_marquardt,
                                                               max_relative_error,
                                                               nguyen_widrow, predict, rmse, train_dbpnn)


def _ramp(points, n=200):
    return np.concatenate([np.linspace(a, b, n, endpoint=False) for a, b in zip(points[:-1], points[1:])] + [[points[-1]]])


# --- RAIO (Eq. 3) ---------------------------------------------------------------------------------

def test_raio_is_eq3_on_a_rising_then_falling_sweep():
    d1, d2 = 0.12, 0.18
    p = np.array([0.0, 0.5, 1.5, 3.0, 2.0, 0.5])
    g = RAIO(d1, d2).run(p)
    # rising from the initial point (0, 0): e^{d1 x} - e^{d2 dp} x + 0 - 1
    for k in (1, 2, 3):
        x, dp = p[k], p[k] - p[k - 1]
        assert g[k] == pytest.approx(math.exp(d1 * x) - math.exp(d2 * dp) * x - 1)
    # the reversal at p = 3: g(p_e, 0) is the rising branch at dp = 0 (Appendix A, Eq. A1)
    ge = math.exp(d1 * 3.0) - 3.0 - 1
    for k in (4, 5):
        x, dp = p[k] - 3.0, p[k] - p[k - 1]
        assert g[k] == pytest.approx(-math.exp(-d1 * x) - math.exp(d2 * dp) * x + ge + 1)


def test_raio_is_continuous_lemma_1():
    """The largest step of g over a sine shrinks with the sampling step (no jump at the extrema)."""
    jumps = []
    for n in (500, 5000):
        t = np.linspace(0, 2, n)
        p = 5 + 4 * np.sin(2 * np.pi * t)
        jumps.append(np.max(np.abs(np.diff(RAIO(0.12, 0.18).run(p)))))
    assert jumps[1] < jumps[0] / 5


def test_raio_separates_rising_and_falling_lemma_2():
    """On a periodic sine, the same p (not an extremum) on the way up and down gives different g: rising
    lower than falling (Appendix B, F(p) < 0)."""
    t = np.arange(4000) / 1000.0
    p = 5 + 4 * np.sin(2 * np.pi * t)
    g = RAIO(0.12, 0.18).run(p)
    last = slice(3000, 4000)          # the last period, past the first rise
    pp, gg, dp = p[last], g[last], np.gradient(p)[last]
    for level in (2.0, 4.0, 6.0, 8.0):
        up = np.argmin(np.where(dp > 0, np.abs(pp - level), np.inf))
        dn = np.argmin(np.where(dp < 0, np.abs(pp - level), np.inf))
        assert gg[up] < gg[dn] - 0.05


def test_raio_wipes_out_dominated_extrema():
    """§2.3.1: rising past the maximum above the current minimum removes both; the branch is then the one
    from the older extremum -- the same numbers as a sequence that never made the minor loop."""
    d1, d2 = 0.7, 1.0
    tail = np.linspace(3.2, 4.0, 9)
    with_loop = np.concatenate([_ramp([0.0, 3.0, 1.0], 100), np.linspace(1.0, 3.0, 101)[:-1], tail])
    direct = np.concatenate([np.linspace(0.0, 3.0, 301)[:-1], tail])
    ga, gb = RAIO(d1, d2).run(with_loop), RAIO(d1, d2).run(direct)
    # the first samples past 3 differ only by their own increment (the previous sample); from the second on, equal
    np.testing.assert_allclose(ga[-8:], gb[-8:], rtol=0, atol=1e-12)
    # and before the maximum is passed, the minor loop's branch is not the direct one
    assert abs(ga[-len(tail) - 20] - gb[-len(tail) - 20]) > 0.1


def test_raio_loop_widens_with_frequency():
    """§2.3.2 / Fig. 8: the (p, g) loop's width at mid-range grows with the input frequency.  With d2 = 1
    (the wiping-out demonstration's); at the experiment's d2 = 0.18 the widening at 5 kHz stays within the
    sampling's own few per cent below ~200 Hz (measured: 0.380 / 0.388 / 0.410 at 1 / 50 / 100 Hz)."""
    fs = 5000.0
    widths = []
    for f in (10.0, 50.0, 100.0):
        t = np.arange(int(3 * fs / f)) / fs
        p = 5 + 4 * np.sin(2 * np.pi * f * t)
        g = RAIO(0.12, 1.0, fs).run(p)
        k = int(fs / f)
        pp, gg, dp = p[-k:], g[-k:], np.gradient(p)[-k:]
        up = np.argmin(np.where(dp > 0, np.abs(pp - 5), np.inf))
        dn = np.argmin(np.where(dp < 0, np.abs(pp - 5), np.inf))
        widths.append(gg[dn] - gg[up])
    assert 0 < widths[0] < 0.8 * widths[1] and widths[1] < 0.8 * widths[2]


def test_raio_counts_the_increment_at_its_identification_rate():
    """A model identified at 5 kHz and run at 2 kHz sees the same Δp per 5 kHz sample as at 5 kHz."""
    f = 40.0

    def at(fs_run):
        t = np.arange(int(fs_run / f)) / fs_run
        return t, RAIO(0.12, 5.0, 5000.0, fs_run).run(5 + 4 * np.sin(2 * np.pi * f * t))

    t5, g5 = at(5000.0)
    t2, g2 = at(2000.0)
    ref = np.interp(t2[5:-5], t5, g5)
    err = np.max(np.abs(ref - g2[5:-5]))
    # without the conversion the rate term is 2.5x larger
    g_raw = RAIO(0.12, 5.0).run(5 + 4 * np.sin(2 * np.pi * f * t2))
    err_raw = np.max(np.abs(ref - g_raw[5:-5]))
    assert err < 0.25 * err_raw, (err, err_raw)


def test_raio_step_equals_run_and_rejects_bad_values():
    p = _ramp([0, 2, 1, 3, 0.5], 30)
    r = RAIO(0.3, 0.4)
    steps = [r.step(v) for v in p]
    np.testing.assert_array_equal(steps, RAIO(0.3, 0.4).run(p))
    for bad in ({"d1": 0.0}, {"d2": -1.0}, {"d1": float("nan")}, {"sample_rate_hz": 0.0}):
        with pytest.raises(ValueError):
            RAIO(**{"d1": 0.1, "d2": 0.1, **bad})
    with pytest.raises(ValueError, match="finite"):
        RAIO().step(float("inf"))


# --- DBPNN (Eq. 5) and LM (Eqs. 6-8) --------------------------------------------------------------------

def test_network_is_eq5_and_its_jacobian_is_eq6():
    m = 4
    rng = np.random.default_rng(3)
    c = rng.normal(size=4 * m + 1)
    x1, x2 = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
    y, _ = network(c, m, x1, x2)
    W1, W2, W3, B1, b2 = c[:m], c[m:2 * m], c[2 * m:3 * m], c[3 * m:4 * m], c[4 * m]
    ref = np.array([sum(W3[j] / (1 + math.exp(-(W1[j] * a + W2[j] * b + B1[j]))) for j in range(m)) + b2
                    for a, b in zip(x1, x2)])
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))
    J = network_jacobian(c, m, x1, x2)
    h = 1e-6
    Jfd = np.column_stack([(network(c + h * np.eye(c.size)[i], m, x1, x2)[0] - network(c - h * np.eye(c.size)[i], m, x1, x2)[0]) / (2 * h)
                           for i in range(c.size)])
    np.testing.assert_allclose(J, Jfd, rtol=1e-6, atol=1e-8)


def test_lm_follows_the_paper_schedule_and_recovers_a_network():
    """Data from a known 3-unit network: E (Eq. 4) never rises over the taken steps and falls by orders of
    magnitude; from the same seed the same weights."""
    m = 3
    rng = np.random.default_rng(0)
    c_true = rng.normal(size=4 * m + 1)
    x1, x2 = rng.uniform(-1, 1, 400), rng.uniform(-1, 1, 400)
    v, _ = network(c_true, m, x1, x2)
    c0 = nguyen_widrow(m, 2, np.random.default_rng(5))
    res = levenberg_marquardt(x1, x2, v, m, c0)
    assert all(b <= a for a, b in zip(res.history, res.history[1:]))
    E0 = float(np.mean((v - network(c0, m, x1, x2)[0]) ** 2))
    assert res.mse < 1e-6 * E0
    again = levenberg_marquardt(x1, x2, v, m, c0)
    np.testing.assert_array_equal(res.c, again.c)
    assert res.iterations <= 150


def _rate_dependent_pair(fs=5000.0, seconds=2.0):
    """A rate-dependent stage not written with these models: play operators (seed 000's), then a 300 Hz
    first-order lag; the inverse maps its displacement p back to the drive v."""
    from scipy import signal
    t = np.arange(int(seconds * fs)) / fs
    f = 80 * np.exp(-t / 0.6) + 1
    v = 3.66 * np.exp(-t / 3.0) * (np.sin(2 * np.pi * np.cumsum(f) / fs - np.pi / 2) + 1)
    bank = PlayOperatorBank(np.linspace(0, 6, 8))
    x = run_play_operators(bank, v) @ np.array([0.9, .3, .2, .15, .1, .08, .05, .03])
    b, a = signal.butter(1, 300, fs=fs)
    return 2.2 * signal.lfilter(b, a, x), v


def test_train_dbpnn_learns_an_inverse_and_is_seeded():
    p, v = _rate_dependent_pair()
    par, res = train_dbpnn(p, v, 5000.0, hidden=6, seed=2, max_iter=60)
    assert len(par.weights) == 4 * 6 + 1
    vh = predict(par, p, 5000.0)
    assert rmse(v, vh) < 0.04 * np.ptp(v)          # a 4 % of span inverse on its own data
    assert rmse(v, vh) < 0.3 * np.std(v)
    par2, _ = train_dbpnn(p, v, 5000.0, hidden=6, seed=2, max_iter=60)
    assert par2.weights == par.weights
    par3, _ = train_dbpnn(p, v, 5000.0, hidden=6, seed=3, max_iter=60)
    assert par3.weights != par.weights
    # step == run, and the model round-trips through its dict
    m = DBPNN(DBPNNParams(**par.to_dict()), 5000.0)
    # to the precision the sums determine: 1e-12 of the output's scale (an element near zero differs in its
    # last digits between the scalar and the vector paths: 2.7e-15 at -3e-4, seen once on a loaded machine)
    np.testing.assert_allclose([m.step(x) for x in p[:300]], vh[:300], rtol=0, atol=1e-12 * np.max(np.abs(vh)))


def test_dbpnn_params_are_validated_with_a_reason():
    good = {"hidden": 2, "weights": [0.1] * 9}
    DBPNNParams(**good).validate()
    for bad, why in (({"weights": [0.1] * 8}, "4 \\* hidden \\+ 1"), ({"hidden": 0}, "hidden"),
                     ({"weights": [0.1] * 8 + [float("nan")]}, "finite"), ({"x_scale": [1.0, 0.0]}, "x_scale"),
                     ({"d1": -1}, "d1"), ({"sample_rate_hz": 0}, "sample_rate_hz"), ({"hidden": True}, "hidden")):
        with pytest.raises(ValueError, match=why):
            DBPNNParams(**{**good, **bad}).validate()


# --- MRPI (Eqs. 12-14) -----------------------------------------------------------------------------------

def test_mrpi_operator_is_the_play_operator_at_zero_rate_and_widens_with_rate():
    r = [0.0, 1.0, 2.5]
    p = _ramp([0, 4, 1, 3, 0], 400)          # slow: |Δp| ~ 0.01
    H0 = mrpi_operators(p, r, 0.0, 0.0)
    ref = run_play_operators(PlayOperatorBank(r), p)
    np.testing.assert_allclose(H0, ref, atol=1e-12)
    # the same path fast (few samples per segment): the operators lag further behind (rate-widened loop)
    fast = _ramp([0, 4, 1, 3, 0], 8)
    Hs, Hf = mrpi_operators(fast, r, 0.0, 0.0), mrpi_operators(fast, r, 2.0, 2.0)
    assert np.max(np.abs(Hf - Hs)) > 0.5
    # with r_i in both branches (the reading of Eq. 14): the operator of r = 2.5 stays within x +- (r + rate)
    a = np.abs(np.diff(np.concatenate([[fast[0]], fast])))
    assert np.all(Hf[:, 2] <= fast + 2.0 * a + 2.5 + 1e-12) and np.all(Hf[:, 2] >= fast - 2.0 * a - 2.5 - 1e-12)


def test_mrpi_thresholds_scale_with_the_displacement_and_the_paper_preset_runs():
    assert mrpi_thresholds(10, 17.4) == pytest.approx([i * 1.74 for i in range(10)])
    m = MRPI(mrpi_paper(17.4), 5000.0)
    p = 8.7 + 8.7 * np.sin(2 * np.pi * 5 * np.arange(2000) / 5000.0 - np.pi / 2)
    v = m.run(p)
    assert np.all(np.isfinite(v))
    # the printed b dominates: v ~ b1 p^3 + b2 p plus a loop of the q's scale
    assert 0.5 * (0.0003 * 17.4 ** 3 + 0.6871 * 17.4) < np.max(v) < 1.5 * (0.0003 * 17.4 ** 3 + 0.6871 * 17.4)
    m.reset()
    np.testing.assert_allclose([m.step(x) for x in p], v, rtol=1e-12, atol=1e-12 * np.max(np.abs(v)))   # v starts at 0


def test_fit_mrpi_recovers_a_known_mrpi():
    fs = 5000.0
    p, _ = _rate_dependent_pair(fs, 1.0)
    true = MRPIParams(b=[0.002, 0.55], q=list(np.linspace(0.2, 0.02, 6)), alpha=1.5, beta=0.8,
                      thresholds=mrpi_thresholds(6, float(np.max(np.abs(p)))), sample_rate_hz=fs).validate()
    v = MRPI(true, fs).run(p)
    got, info = fit_mrpi(p, v, fs, n_ops=6)
    assert info["rmse"] < 1e-6 * np.ptp(v)
    assert got.alpha == pytest.approx(1.5, rel=1e-3) and got.beta == pytest.approx(0.8, rel=1e-3)
    np.testing.assert_allclose(got.q, true.q, rtol=1e-3, atol=1e-5)


def test_mrpi_params_are_validated_with_a_reason():
    good = {"b": [0.0, 1.0], "q": [0.1, 0.2], "alpha": 1.0, "beta": 1.0, "thresholds": [0.0, 1.0]}
    MRPIParams(**good).validate()
    for bad, why in (({"b": [1.0]}, "b must be two"), ({"thresholds": [0.0]}, "as many"), ({"alpha": -1}, "alpha"),
                     ({"thresholds": [0.0, -1.0]}, ">= 0"), ({"q": []}, "q must")):
        with pytest.raises(ValueError, match=why):
            MRPIParams(**{**good, **bad}).validate()


def test_max_relative_error_is_eq15():
    v = np.array([0.0, 1.0, 4.0, 2.0])
    assert max_relative_error(v, v + np.array([0, 0.2, -0.4, 0])) == pytest.approx(0.4 / 4.0)


def test_fit_mrpi_is_finite_and_reproducible_where_alpha_and_q1_trade_off():
    """On a stage without Eq. 14's rate form, α -> 0 makes the r_1 = 0 operator p itself (b2 p's column):
    the fit must stay finite and give the same model from data rounded to 10 digits (a CSV)."""
    p, v = _rate_dependent_pair(5000.0, 1.0)
    a, _ = fit_mrpi(p, v, 5000.0)
    b, _ = fit_mrpi(np.array([float(f"{x:.10g}") for x in p]), np.array([float(f"{x:.10g}") for x in v]), 5000.0)
    assert max(abs(x) for x in a.q + a.b) < 1e4
    np.testing.assert_allclose(a.q, b.q, rtol=1e-4, atol=1e-4 * max(abs(x) for x in a.q))
    assert a.alpha == pytest.approx(b.alpha, rel=1e-3, abs=1e-6)


def test_minpack_training_is_the_comparison_and_a_bad_method_is_refused():
    p, v = _rate_dependent_pair(5000.0, 1.0)
    par, res = train_dbpnn(p, v, 5000.0, hidden=4, seed=1, max_iter=40, method="minpack")
    assert len(par.weights) == 17 and res.iterations <= 41
    assert rmse(v, predict(par, p, 5000.0)) < 0.1 * np.ptp(v)
    with pytest.raises(ValueError, match="unknown training method"):
        train_dbpnn(p, v, 5000.0, hidden=4, method="adam")


def test_eis_ambiguity_is_half_the_command_gap_between_passes_at_one_point():
    """Two identical passes of a loop (the same p, so the same (p, g) after the first) whose commands differ by
    c: no function of (p, g) fits both, and the floor is c / 2; with no gap the floor is ~0."""
    fs = 5000.0
    t = np.arange(int(0.2 * fs)) / fs
    p = np.tile(5.0 * (1.0 - np.cos(2 * np.pi * 10.0 * t)), 2)      # two passes of two 10 Hz loops, from rest
    v = 3.0 * p
    floor0, dist = eis_ambiguity_rmse(p, v, fs)
    assert floor0 < 1e-3 * np.ptp(v) and dist < 1e-6
    c = 0.8
    v2 = v + np.where(np.arange(p.size) >= t.size, c, 0.0)
    floor, _ = eis_ambiguity_rmse(p, v2, fs, separation_s=0.15)      # partners from the other pass only
    assert floor == pytest.approx(c / 2.0, rel=0.02)
    with pytest.raises(ValueError, match="too short"):
        eis_ambiguity_rmse(p[:100], v[:100], fs, separation_s=1.0)
