"""Seed 004's cores: the one-sided play operator (Eqs. 2-3), the one-sided MPI with a full polynomial
(Eqs. 1, 4, Table I) and the filtered-x NLMS adaptive inverse controller (Eqs. 6-10) with its safety logic."""
import math

import numpy as np
import pytest
from scipy.signal import lfilter

from piezo_control.core.models.adaptive import FxNLMS
from piezo_control.core.models.one_sided_pi import (OneSidedMPI, OneSidedMPIParams, default_thresholds,
                                                    one_sided_play, table_i)


def _eq3(us, r, h0=0.0):
    """Eq. 3 written out: h = max(U - r, min(U, h_prev)), from Eq. 2's memory 0."""
    out, h = [], h0
    for u in us:
        h = max(u - r, min(u, h))
        out.append(h)
    return np.array(out)


def _zigzag():
    pts = [0.0, 1.0, 0.3, 0.8, 0.5, 0.95, -0.2, 0.6]
    return np.concatenate([np.linspace(a, b, 37, endpoint=False) for a, b in zip(pts[:-1], pts[1:])] + [[pts[-1]]])


# --- the one-sided play operator (Eqs. 2-3) -------------------------------------------------------------

def test_one_sided_play_is_eq3_and_never_above_its_input():
    u = _zigzag()
    r = [0.0, 0.1, 0.25, 0.7]
    H = one_sided_play(u, r)
    for j, rj in enumerate(r):
        np.testing.assert_allclose(H[:, j], _eq3(u, rj), rtol=0, atol=1e-15)
    assert np.all(H <= u[:, None] + 1e-15) and np.all(H >= u[:, None] - np.array(r) - 1e-15)
    np.testing.assert_array_equal(H[:, 0], u)                       # r = 0: the input itself
    # from the maximum 1.0 it holds at 1 - r until the falling input meets it, then follows the input itself
    # (a symmetric play of threshold r would follow u + r)
    k = np.argmax(u)
    assert H[k + 10, 2] == pytest.approx(0.75, abs=1e-15) and u[k + 10] > 0.75
    j = k + np.argmax(u[k:] < 0.75)
    assert H[j, 2] == pytest.approx(u[j], abs=1e-15)


def test_one_sided_play_starts_from_eq2_memory():
    """Eq. 2: H(0) = h_r(y(0), 0) = max(y0 - r, min(y0, 0))."""
    for y0 in (-0.3, 0.0, 0.05, 0.6):
        H = one_sided_play([y0], [0.0, 0.1, 0.4])
        np.testing.assert_allclose(H[0], [max(y0 - r, min(y0, 0.0)) for r in (0.0, 0.1, 0.4)], atol=1e-15)


# --- the one-sided MPI (Eqs. 1, 4, Table I) -------------------------------------------------------------

def test_table_i_spans_minus_0_02_to_1_00_over_the_normalised_stroke():
    """The reading of the normalisation: y in [0, 1] rising from rest gives V from -0.0219 (beta_6) to 1.0033
    (sum beta + sum w (1 - r_i), by hand) -- the issue's check that Table I spans -0.02 .. 1.00."""
    m = OneSidedMPI(table_i())
    y = np.linspace(0.0, 1.0, 201)
    V = m.run(y)
    assert V[0] == pytest.approx(-0.0219, abs=1e-12)
    w = np.array(table_i().weights)
    by_hand = sum(table_i().beta) + float(np.dot(w, 1.0 - np.arange(10) / 10))
    assert V[-1] == pytest.approx(by_hand, abs=1e-12) and by_hand == pytest.approx(1.0033, abs=1e-4)
    # and coming back down it is a loop (one-sided operators lag below the input)
    V2 = m.run(np.concatenate([y, y[::-1]]))
    assert np.max(np.abs(V2[201:][::-1] - V2[:201])) > 0.01


def test_the_polynomial_has_even_orders_and_a_constant():
    """g = sum beta_i y^(6-i) with every order: y^2 and the constant alone, no operators weighted."""
    p = OneSidedMPIParams(weights=[0.0] * 10, beta=[0, 0, 0, 2.0, 0, 0.5]).validate()
    y = np.linspace(-1.0, 1.0, 50)
    np.testing.assert_allclose(OneSidedMPI(p).run(y), 2.0 * y ** 2 + 0.5, rtol=0, atol=1e-14)
    # scales: y in mm with 1.5 mm per unit, V in kV with 3 kV per unit
    q = OneSidedMPIParams(weights=[0.0] * 10, beta=[0, 0, 0, 2.0, 0, 0.5], y_scale=1.5, v_scale=3.0).validate()
    np.testing.assert_allclose(OneSidedMPI(q).run(1.5 * y), 3.0 * (2.0 * y ** 2 + 0.5), atol=1e-13)


def test_step_run_and_rows_agree():
    u = _zigzag()
    m = OneSidedMPI(table_i())
    ref = m.run(u)
    m.reset()
    np.testing.assert_allclose([m.step(x) for x in u], ref, rtol=0, atol=1e-14)
    m.reset()
    rows = np.stack([u, 0.5 * u, u[::-1]], axis=1)
    out = np.array([m.step(row) for row in rows])
    for j in range(3):
        np.testing.assert_allclose(out[:, j], OneSidedMPI(table_i()).run(rows[:, j]), rtol=0, atol=1e-14)


@pytest.mark.parametrize("kw, msg", [
    ({"weights": [], "beta": [1.0]}, "weights must be a non-empty"),
    ({"weights": [1.0, 2.0], "beta": [1.0], "thresholds": [0.0]}, "thresholds must have 2 values"),
    ({"weights": [1.0], "beta": [1.0], "thresholds": [-0.1]}, "thresholds must be >= 0"),
    ({"weights": [1.0], "beta": [float("nan")]}, "finite"),
    ({"weights": [1.0], "beta": [1.0] * 13}, "at most 12"),
    ({"weights": [1.0], "beta": [1.0], "y_scale": 0.0}, "y_scale must be a finite number > 0"),
    ({"weights": [1.0], "beta": [1.0], "v_scale": "x"}, "v_scale must be a number"),
])
def test_bad_parameters_are_refused_with_the_reason(kw, msg):
    with pytest.raises(ValueError, match=msg):
        OneSidedMPIParams(**kw).validate()


def test_default_thresholds_are_table_i():
    assert default_thresholds(10) == pytest.approx(table_i().thresholds)


# --- filtered-x NLMS (Eqs. 6-10) ----------------------------------------------------------------------

G_TRUE = np.array([0.5, 0.3, 0.15, 0.05])        # y(k) = sum_i g_i u(k-1-i): one sample of loop delay


def _run(fx, d, g=G_TRUE, average_from=None):
    """Close the loop around a known FIR plant; returns u, y and the mean weights of C from ``average_from``."""
    n = len(g)
    uh = np.zeros(n)
    y = 0.0
    us, ys, acc, cnt = [], [], 0.0, 0
    for k, dk in enumerate(d):
        u = fx.step(dk, y)
        us.append(u)
        ys.append(y)
        uh = np.roll(uh, 1)
        uh[0] = u
        y = float(np.dot(g, uh))
        if average_from is not None and k >= average_from:
            acc, cnt = acc + fx.w[0], cnt + 1
    return np.array(us), np.array(ys), (acc / cnt if cnt else None)


def _wiener(d, g, n):
    """argmin_w E[(sum_j w_j f(k-j) - d(k))^2], f(k) = sum_i g_i d(k-1-i): the optimum Eq. 8 descends to."""
    T = d.size
    f = np.zeros(T)
    for i, gi in enumerate(g):
        f[1 + i:] += gi * d[:T - 1 - i]
    X = np.column_stack([np.concatenate([np.zeros(j), f[:T - j]]) for j in range(n)])
    return np.linalg.lstsq(X, d, rcond=None)[0]


def test_fxnlms_converges_to_the_wiener_solution_and_learns_the_path():
    rng = np.random.default_rng(3)
    T, N = 40000, 8
    d = 0.3 * lfilter([1.0], [1.0, -0.7], rng.standard_normal(T))     # a predictable (coloured) reference
    w_star = _wiener(d, G_TRUE, N)
    fx = FxNLMS(n_c=N, n_m=6, mu_c=0.01, mu_m=0.01)                   # the path starts as a unit delay
    _, _, w_mean = _run(fx, d, average_from=T // 2)
    np.testing.assert_allclose(fx.v[0], np.r_[G_TRUE, 0.0, 0.0], atol=2e-3)          # Eq. 10 found G
    assert np.linalg.norm(w_mean - w_star) < 0.05 * np.linalg.norm(w_star)            # Eq. 8 found w*


def test_divergence_freezes_adaptation_and_keeps_the_output_in_range():
    """A path estimate of the wrong sign makes filtered-x LMS climb: the detector must freeze it, put C back to
    its start and keep u within its limits, with no NaN anywhere."""
    t = np.arange(20000) / 1000.0
    d = 0.8 + 0.6 * np.sin(2 * np.pi * 2.0 * t)
    fx = FxNLMS(n_c=8, n_m=4, mu_c=0.05, mu_m=0.0, v0=-G_TRUE, u_limits=(0.0, 2.0), divergence_rms=0.5,
                divergence_window=100)
    u, y, _ = _run(fx, d)
    assert fx.frozen[0] and fx.status[0].startswith("diverged at sample")
    np.testing.assert_array_equal(fx.w[0], fx.c0)
    assert np.all(np.isfinite(u)) and np.all((u >= 0.0) & (u <= 2.0))
    k = int(fx.status[0].split()[3].rstrip(":"))
    assert 0 < k < 20000
    # after the freeze C = 1 (the inverse alone): u follows d again
    np.testing.assert_allclose(u[k + 10:], np.clip(d[k + 10:], 0.0, 2.0), atol=1e-12)
    fx.reset()
    assert not fx.frozen[0] and fx.status[0] == "ok"


def test_fxnlms_does_not_learn_from_non_finite_samples_and_rows_equal_scalar_runs():
    fx = FxNLMS(n_c=4, n_m=4, mu_c=0.01, mu_m=0.01)
    fx.step(0.5, 0.0)
    w, v = fx.w.copy(), fx.v.copy()
    u = fx.step(0.6, float("nan"))
    assert math.isfinite(u)
    np.testing.assert_array_equal(fx.w, w)
    np.testing.assert_array_equal(fx.v, v)
    # B rows advanced together = each row alone
    rng = np.random.default_rng(0)
    D, Y = rng.standard_normal((300, 3)), rng.standard_normal((300, 3))
    rows = FxNLMS(n_c=5, n_m=3, mu_c=0.02, mu_m=0.03, rows=3)
    out = np.array([rows.step_rows(D[k], Y[k]) for k in range(300)])
    for j in range(3):
        one = FxNLMS(n_c=5, n_m=3, mu_c=0.02, mu_m=0.03)
        np.testing.assert_allclose(out[:, j], [one.step(D[k, j], Y[k, j]) for k in range(300)], rtol=0, atol=1e-13)


@pytest.mark.parametrize("kw, msg", [
    ({"n_c": 0}, "n_c must be an integer"),
    ({"n_m": 2.5}, "n_m must be an integer"),
    ({"mu_c": -0.1}, "mu_c must be a finite number >= 0"),
    ({"mu_m": 1.0}, "must be < 1"),
    ({"p": 0.0}, "p must be a finite number > 0"),
    ({"u_limits": (1.0, 1.0)}, "low < high"),
    ({"c0": [1.0, 2.0]}, "c0 must be 32 finite numbers"),
    ({"c0": [20.0] + [0.0] * 31}, "beyond w_max"),
    ({"divergence_rms": float("nan")}, "divergence_rms must be a finite number"),
])
def test_fxnlms_bad_parameters_are_refused_with_the_reason(kw, msg):
    with pytest.raises(ValueError, match=msg):
        FxNLMS(**kw)


# --- identification of the one-sided MPI inverse (Eq. 5) -------------------------------------------------

def _quasi_static(fs=100.0, cycles=4, a=(1.0, 0.4)):
    """0.1 Hz loops of decreasing amplitude from rest over [0, 1] (the paper's quasi-static input, with minor
    loops so every operator is exercised)."""
    t = np.arange(int(cycles * 10.0 * fs)) / fs
    amp = np.interp(t, [0.0, t[-1]], list(a))
    return amp * 0.5 * (1.0 - np.cos(2 * np.pi * 0.1 * t))


def test_fit_recovers_table_i_up_to_the_beta5_w1_split():
    from piezo_control.tools.identification.one_sided_pi import TABLE_I_LINEAR_SUM, fit_one_sided_mpi
    y = _quasi_static()
    V = OneSidedMPI(table_i()).run(y)
    p, info = fit_one_sided_mpi(y, V, y_scale=1.0, v_scale=1.0)
    assert info["rank"] == info["width"] and info["rmse"] < 1e-10
    assert info["linear_sum"] == pytest.approx(TABLE_I_LINEAR_SUM, abs=1e-7)
    np.testing.assert_allclose(p.weights[1:], table_i().weights[1:], atol=1e-7)
    np.testing.assert_allclose(np.delete(p.beta, 4), np.delete(table_i().beta, 4), atol=1e-7)
    # in the model's units (mm, kV) the normalisation is the record's and the model is the same map
    p2, _ = fit_one_sided_mpi(1.6 * y, 4.0 * V, y_scale=1.6, v_scale=4.0)
    np.testing.assert_allclose(OneSidedMPI(p2).run(1.6 * y), 4.0 * V, atol=1e-9)
    with pytest.raises(ValueError, match="reach above 0"):
        fit_one_sided_mpi(-y, V)
    with pytest.raises(ValueError, match="at least"):
        fit_one_sided_mpi(y[:20], V[:20])


def test_fit_inverts_a_hysteresis_of_another_family():
    """Truth not written with the model: a Bouc-Wen actuator (tools/independent.py, RK4) driven quasi-statically;
    the one-sided MPI fitted as its inverse (displacement -> voltage) must give the voltage back to within
    1.5 % of its range on a different drive (the paper's identification error: 0.05 kV)."""
    from piezo_control.tools.independent import BoucWen
    from piezo_control.tools.identification.one_sided_pi import fit_one_sided_mpi
    fs = 100.0
    v_fit, v_val = 5.0 * _quasi_static(fs), 5.0 * _quasi_static(fs, cycles=3, a=(0.95, 0.6))
    bw = dict(d_p=0.25, A=0.1, beta=0.5, gamma=0.2, fs=fs)     # a piezo-like loop (0.7 % fit, 0.8 % validation)
    y_fit, y_val = BoucWen(**bw).run(v_fit), BoucWen(**bw).run(v_val)
    p, info = fit_one_sided_mpi(y_fit, v_fit)
    err = OneSidedMPI(p).run(y_val) - v_val
    assert np.sqrt(np.mean(err ** 2)) < 0.015 * np.ptp(v_val)
    assert info["rmse"] < 0.015 * np.ptp(v_fit)


# --- the simulated DEA's hysteresis and the shipped nominal model ------------------------------------------

def test_the_dea_stage_hysteresis_closes_its_loops_at_rest_and_lags_rising():
    from piezo_control.core.blocks import build_block as make_block
    spec = {"type": "one_sided_hysteresis", "thresholds": [0.5, 1.5], "weights": [0.2, 0.1], "linear": 0.3}
    b = make_block(spec, 1000.0)
    x = np.concatenate([np.linspace(0, 4, 401), np.linspace(4, 0, 401)[1:], np.linspace(0, 2.5, 251)[1:],
                        np.linspace(2.5, 0, 251)[1:]])
    y = b.run(x)
    # by hand: y = 0.3 x + 0.2 max(x - 0.5, min(x, z1)) + 0.1 max(x - 1.5, min(x, z2))
    z, want = [0.0, 0.0], []
    for xi in x:
        z = [max(xi - r, min(xi, zi)) for r, zi in zip((0.5, 1.5), z)]
        want.append(0.3 * xi + 0.2 * z[0] + 0.1 * z[1])
    np.testing.assert_allclose(y, want, atol=1e-12)
    assert x[800] == 0.0 and y[800] == pytest.approx(0.0, abs=1e-12) and y[-1] == pytest.approx(0.0, abs=1e-12)   # no remanence
    up, down = y[200], y[600]                       # x = 2.0 rising and falling
    assert x[200] == pytest.approx(x[600], abs=1e-9) and up < down - 0.05
    b.reset()
    np.testing.assert_allclose([b.step(v) for v in x], y, atol=1e-12)
    bb = type(b).batch([make_block(spec, 1000.0), make_block(dict(spec, linear=0.5), 1000.0)])
    rows = np.array([bb.step(np.array([v, v])) for v in x])
    np.testing.assert_allclose(rows[:, 0], y, atol=1e-12)
    np.testing.assert_allclose(rows[:, 1], y + 0.2 * x, atol=1e-12)
    for bad, msg in (({"weights": [0.2]}, "one length"), ({"thresholds": [-1.0, 1.0]}, "finite and >= 0"),
                     ({"weights": ["a", 1]}, "lists of numbers")):
        with pytest.raises(ValueError, match=msg):
            make_block(dict(spec, **bad), 1000.0)


def test_the_shipped_dea_model_is_what_its_command_writes():
    """config/model_seed004_dea.yaml == piezo-bench seed004 --write-model (to the precision the least squares
    determines: the inverse's output within 1e-6 kV, not the coefficients' last digits), and the stage
    file's dynamics are STAGE_MODES."""
    from piezo_control.core.laws.inverses import build_inverse
    from piezo_control.core.modelfile import load_model, load_spec
    from piezo_control.tools.seed004_model import nominal_model, stage_dynamics_match
    shipped = load_model("model_seed004_dea.yaml")
    made, rep = nominal_model()
    assert made["units"] == shipped["units"] == {"input": "kV", "output": "mm"}
    np.testing.assert_allclose(made["output_range"], shipped["output_range"], rtol=1e-9)
    np.testing.assert_allclose(made["blocks"][0]["den"], shipped["blocks"][0]["den"], rtol=1e-9)
    y = 0.9 + 0.8 * np.sin(np.linspace(0, 6 * np.pi, 3000) - np.pi / 2)
    spec = load_spec("model_seed004_dea.yaml")
    a = build_inverse(spec.inverse_type, spec.inverse)
    b = OneSidedMPI(OneSidedMPIParams(**{k: made["inverse"][k] for k in ("weights", "beta", "thresholds", "y_scale",
                                                                          "v_scale")}))
    np.testing.assert_allclose([a.step(v) for v in y], b.run(y), atol=1e-6)
    assert rep["validation"][0]["rmse"] < 0.25          # kV: the family floor on a biased loop (seed004_model.py)
    assert stage_dynamics_match() < 5e-3
