"""The independent simulated stages (piezo_control/tools/independent.py): behaviour, not smoke.

Each model is checked against an independent computation (scipy's ODE solver, cont2discrete, lsim) or a
property it must have (closed loops, return-point memory, wiping out), and each effect for the direction
and size of what it does.  The module's imports are checked with ast: it must share no model code with
the project.
"""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate, signal

from piezo_control.tools import independent as ind

ROOT = Path(__file__).resolve().parents[1]
MODULE = ROOT / "piezo_control" / "tools" / "independent.py"
FS = 25000.0
FORBIDDEN = ("piezo_control.core.blocks", "piezo_control.core.models", "piezo_control.core.plant",
             "piezo_control.tools.diagnose", "piezo_control.tools.identification")
ALLOWED_PROJECT = ("piezo_control.core.metrics", "piezo_control.tools.cli_util")   # metrics; argument parsing (stdlib only)


# --- the rule: no model code shared ----------------------------------------------------------------

def _imports(path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in independent.py"
            out.append(node.module)
            out += [f"{node.module}.{a.name}" for a in node.names]
    return out


def test_imports_share_no_model_code():
    names = _imports(MODULE)
    assert "numpy" in names and "scipy" in {n.split(".")[0] for n in names}
    bad = [n for n in names if any(n == f or n.startswith(f) for f in FORBIDDEN)]
    assert not bad, f"independent.py imports project model code: {bad}"
    project = [n for n in names if n.split(".")[0] == "piezo_control"]
    assert all(any(n == a or n.startswith(a + ".") for a in ALLOWED_PROJECT) for n in project), project
    third = {n.split(".")[0] for n in names} - {"piezo_control", "numpy", "scipy", "__future__"}
    import sys
    assert third <= set(sys.stdlib_module_names), third


# --- Bouc-Wen --------------------------------------------------------------------------------------

def _bw_reference(bw_params, v, fs):
    """The same ODE by scipy's DOP853 (rtol 1e-12), sample by sample on the piecewise-linear drive."""
    d_p, A, beta, gamma, n = (bw_params[k] for k in ("d_p", "A", "beta", "gamma", "n"))

    z = 0.0
    vp = 0.0
    out = np.empty(v.size)
    T = 1.0 / fs
    for k, vk in enumerate(v):
        vdot = (vk - vp) / T
        if vdot != 0.0:
            def f(t, zz):
                a = abs(zz[0])
                return [A * vdot - beta * abs(vdot) * a ** (n - 1) * zz[0] - gamma * vdot * a ** n]
            sol = integrate.solve_ivp(f, (0.0, T), [z], method="DOP853", rtol=1e-12, atol=1e-14)
            z = float(sol.y[0, -1])
        vp = vk
        out[k] = d_p * vk - z
    return out


@pytest.mark.parametrize("stage_name", ["bw_tustin", "hammerstein_bw"])
def test_bouc_wen_matches_solve_ivp(stage_name):
    p = dict(ind.STAGES[stage_name].hysteresis)
    p.pop("family")
    fs = 2000.0
    t = np.arange(int(1.5 * fs)) / fs
    v = 50.0 * (1 - np.cos(2 * np.pi * 2.0 * t))
    v[2000:2010] = 30.0                          # a jump down and back: large steps in one sample
    bw = ind.BoucWen(**p, fs=fs)
    y = bw.run(v)
    ref = _bw_reference(p, v, fs)
    stroke = np.ptp(ref)
    assert stroke > 10.0
    assert np.max(np.abs(y - ref)) < 1e-6 * stroke
    # step equals run
    bw.reset()
    ys = np.array([bw.step(x) for x in v[:300]])
    assert np.array_equal(ys, y[:300])


def _loop_area(x, y):
    """Signed area (shoelace) of a closed curve; > 0 counter-clockwise (the output lags)."""
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def test_bouc_wen_loop_closes_and_area_grows_with_amplitude():
    p = dict(ind.STAGES["bw_tustin"].hysteresis)
    p.pop("family")
    fs = 1000.0
    n = int(fs)                                   # 1 Hz: one period
    t = np.arange(16 * n) / fs                    # Bouc-Wen has no return-point memory: its loop
    areas = []                                    # converges geometrically to a closed orbit
    for amp in (10.0, 25.0, 50.0):
        v = 50.0 - amp * np.cos(2 * np.pi * t)
        v = np.concatenate([np.linspace(0, 50 - amp, 200), v])
        y = ind.BoucWen(**p, fs=fs).run(v)[200:]
        last, prev = y[-n:], y[-2 * n:-n]
        stroke = np.ptp(last)
        assert np.max(np.abs(last - prev)) < 1e-6 * max(stroke, 1.0), "the loop does not close"
        areas.append(_loop_area(v[200:][-n:], last))
    assert areas[0] > 0, "a piezo loop lags (counter-clockwise)"
    assert areas[0] < areas[1] < areas[2]
    assert areas[2] > 3 * areas[1] > 9 * areas[0] * 0.5


def test_bouc_wen_rate_dependence_widens_fast_loops_only():
    p = dict(ind.STAGES["bw_tustin"].hysteresis)
    p.pop("family")

    def area(freq, rate_coeff):
        n = int(round(FS / freq))
        ph = (np.arange(4 * n) / n) % 1.0
        v = 5.0 + 90.0 * (1 - np.abs(1 - 2 * ph))          # 5-95 V triangle
        y = ind.BoucWen(**p, fs=FS, rate_coeff=rate_coeff, rate_ref=2e4).run(v)
        return _loop_area(v[-n:], y[-n:])

    slow = area(1.0, 0.3) / area(1.0, 0.0)
    fast = area(100.0, 0.3) / area(100.0, 0.0)
    assert abs(slow - 1) < 0.01
    assert fast > 1.1


# --- stop-operator Preisach ------------------------------------------------------------------------

def _path(*corners, dv=0.5):
    out = [np.array([corners[0]])]
    for a, b in zip(corners[:-1], corners[1:]):
        m = max(1, int(round(abs(b - a) / dv)))
        out.append(np.linspace(a, b, m + 1)[1:])
    return np.concatenate(out)


def test_stop_preisach_return_point_memory_and_wiping_out():
    h = ind.make_hysteresis(ind.STAGES["stop_preisach_foh"].hysteresis, FS)
    assert isinstance(h, ind.StopPreisach)
    assert h.r.size == 23
    assert np.allclose(h.r, 48.0 * (np.arange(1, 24) / 23.0) ** 2)   # quadratic, non-uniform grid
    a = _path(0, 80, 20, 60, 40, 60, 90)          # corners every 0.5 V: 160, 120, 80, 40, 40, 60 steps
    b = _path(0, 80, 20, 90)
    ia = np.cumsum([0, 160, 120, 80, 40, 40, 60])   # sample index of each corner of a
    ib = np.cumsum([0, 160, 120, 140])
    assert a[ia[3]] == a[ia[5]] == 60.0 and a[ia[4]] == 40.0 and b[ib[2]] == 20.0
    ya = h.run(a)
    h.reset()
    yb = h.run(b)
    # the minor loop 60 -> 40 -> 60 closes exactly (return-point memory)
    assert ya[ia[5]] == pytest.approx(ya[ia[3]], abs=1e-12)
    assert abs(ya[ia[4]] - ya[ia[3]]) > 1.0
    # ... and is wiped out: from 60 up to 90 the branch is the one without the minor loop
    kb = ib[2] + 80                                  # 20 V + 80 x 0.5 V = 60 V on b's rise
    assert b[kb] == 60.0
    assert np.allclose(ya[ia[5]:], yb[kb:], rtol=0, atol=1e-12)
    # and the minor loop itself is a different curve (the descending part lies above the rise)
    assert np.min(ya[ia[3]:ia[4]] - yb[ib[2] + 40:kb][::-1][:40]) > -1e-12
    assert np.max(ya[ia[3]:ia[4]] - yb[ib[2] + 40:kb][::-1][:40]) > 0.3
    # step equals run
    h.reset()
    ys = np.array([h.step(x) for x in a])
    assert np.allclose(ys, ya, rtol=0, atol=1e-12)


def test_stop_preisach_a_full_cycle_wipes_out_any_prehistory():
    spec = ind.STAGES["stop_preisach_foh"].hysteresis
    v = _path(0, 100, 0, 100, 30)
    h0 = ind.make_hysteresis(spec, FS)
    y0 = h0.run(v)
    h1 = ind.make_hysteresis(spec, FS)
    h1.reset(prehistory=_path(0, 70, 10, 55, 0))
    y1 = h1.run(v)
    assert abs(y1[5] - y0[5]) > 0.05                     # different at the start
    k = np.flatnonzero(v == 100.0)[0]                     # after the first full rise: the same
    assert np.allclose(y1[k:], y0[k:], rtol=0, atol=1e-12)


def test_coleman_hodgdon_branches_follow_the_analytic_solution():
    """Far from a reversal dy/dv = +-alpha (f - y) + g has the polynomial solution y = f + q0 + q1 v."""
    p = dict(ind.STAGES["duhem_foh"].hysteresis)
    p.pop("family")
    h = ind.ColemanHodgdon(**p, fs=FS)
    al, a1, a2, g0, g1 = (p[k] for k in ("alpha", "a1", "a2", "g0", "g1"))
    n = 2000
    v = 50 - 50 * np.cos(2 * np.pi * np.arange(6 * n) / n)
    y = h.run(v)
    assert np.max(np.abs(y[-n:] - y[-2 * n:-n])) < 1e-6 * np.ptp(y)       # a closed loop
    assert _loop_area(v[-n:], y[-n:]) > 0                                    # that lags
    f = a1 * v + a2 * v ** 2
    q1u = (g1 - 2 * a2) / al                        # ascending: q' = -alpha q + g - f'
    q0u = (g0 - a1 - q1u) / al
    q1d = -(g1 - 2 * a2) / al                       # descending: q' = +alpha q + g - f'
    q0d = (q1d - g0 + a1) / al
    up = np.flatnonzero((np.diff(v, prepend=v[0]) > 0) & (v > 95))[-5:]
    dn = np.flatnonzero((np.diff(v, prepend=v[0]) < 0) & (v < 5))[-5:]
    assert np.allclose(y[up], f[up] + q0u + q1u * v[up], atol=1e-4)
    assert np.allclose(y[dn], f[dn] + q0d + q1d * v[dn], atol=1e-4)
    # the anhysteretic curve is not odd: the loop is wider at the top (f' - g grows with v)
    assert (f[up] - y[up]).mean() > 1.2 * abs(q0u + q1u * 5.0)


def test_virgin_and_prehistory_differ_first_then_share_the_periodic_orbit():
    p = dict(ind.STAGES["bw_tustin"].hysteresis)
    p.pop("family")
    fs = 2000.0
    n = int(fs)
    v = 50 - 50 * np.cos(2 * np.pi * np.arange(6 * n) / fs)
    pre = 30 + 20 * np.sin(2 * np.pi * 3 * np.arange(n) / fs)
    pre = np.concatenate([pre, np.linspace(pre[-1], 0, 200)])
    yv = ind.BoucWen(**p, fs=fs).run(v)
    yp = ind.BoucWen(**p, fs=fs, prehistory=pre).run(v)
    stroke = np.ptp(yv[-n:])
    assert np.max(np.abs(yv[: n // 4] - yp[: n // 4])) > 0.1
    assert np.max(np.abs(yv[-n:] - yp[-n:])) < 1e-6 * stroke
    # the stage catalogue's prehistory stage: the same through simulate
    u = ind.calibration(FS)[: int(3 * FS)]
    a = ind.simulate(ind.null_stage("bw_tustin"), u)["d_true"]
    b = ind.simulate(ind.null_stage("bw_prehistory"), u)["d_true"]
    assert abs(a[0] - b[0]) > 0.1 and a[0] == 0.0
    assert np.max(np.abs(a[-int(FS):] - b[-int(FS):])) < 1e-6 * np.ptp(a)


# --- linear dynamics -------------------------------------------------------------------------------

def _c_of(fs, fp):
    wp = 2 * np.pi * fp
    return wp / np.tan(wp / (2 * fs))


@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")      # scipy's own, on Hz-scale polynomials
@pytest.mark.parametrize("prewarp", [None, 2000.0, 9000.0])
def test_tustin_matches_cont2discrete_and_the_continuous_response_at_the_prewarp(prewarp):
    w1, w2 = 2 * np.pi * 2000.0, 2 * np.pi * 11000.0
    num = [10 * w1 ** 2 * w2 ** 2]
    den = np.polymul([1, 2 * 0.7 * w1, w1 ** 2], [1, 2 * 0.25 * w2, w2 ** 2])
    b, a = ind.bilinear_tf(num, den, FS, prewarp)
    dt = 1 / FS if prewarp is None else 2.0 / _c_of(FS, prewarp)
    bs, as_, _ = signal.cont2discrete((num, den), dt, method="bilinear")
    bs = np.squeeze(bs)
    assert np.allclose(b, bs / as_[0], rtol=1e-9, atol=1e-12)
    assert np.allclose(a, as_ / as_[0], rtol=1e-9, atol=1e-12)
    if prewarp is not None:
        _, hd = signal.freqz(b, a, worN=[prewarp], fs=FS)
        _, hc = signal.freqs(num, den, worN=[2 * np.pi * prewarp])
        assert abs(hd[0] - hc[0]) < 1e-9 * abs(hc[0])
    # DC gain exact either way
    assert np.sum(b) / np.sum(a) == pytest.approx(10.0, rel=1e-12)


def test_linear_part_sections_are_exact_at_their_own_frequency():
    lp = ind.LinearPart(10.0, [(2000.0, 0.7), (11000.0, 0.25)], FS, "tustin", "each")
    for blk, (f, z) in zip(lp.blocks, lp.sections):
        w = 2 * np.pi * f
        _, hc = signal.freqs([w * w], [1, 2 * z * w, w * w], worN=[w])
        assert abs(blk.freqresp([f], FS)[0] - hc[0]) < 1e-9
    assert abs(lp.freqresp([0.0])[0] - 10.0) < 1e-9


def test_foh_is_exact_for_a_piecewise_linear_input():
    w1 = 2 * np.pi * 1800.0
    w2 = 2 * np.pi * 16000.0                        # above Nyquist: FOH is still exact at the samples
    num = [w1 ** 2 * w2 ** 2]
    den = np.polymul([1, 2 * 0.6 * w1, w1 ** 2], [1, 2 * 0.2 * w2, w2 ** 2])
    A, B, C, D = signal.tf2ss(num, den)
    Ad, Bd, Cd, Dd = ind.foh_ss(A, B, C, D, FS)
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.standard_normal(600))
    u -= u[0]                                        # from rest (the stage's convention: w[0] = 0)
    x = np.zeros(A.shape[0])
    y = np.empty(u.size)
    for k, uk in enumerate(u):
        y[k] = (Cd @ x + Dd[:, 0] * uk)[0]
        x = Ad @ x + Bd[:, 0] * uk
    t = np.arange(u.size) / FS
    _, ylsim, _ = signal.lsim((A, B, C, D), u, t)         # linear interpolation between samples
    assert np.max(np.abs(y - ylsim)) < 1e-8 * np.max(np.abs(ylsim))
    # same as scipy's own foh discretisation (as transfer functions)
    sysd = signal.cont2discrete((A, B, C, D), 1 / FS, method="foh")
    _, h1 = signal.dfreqresp((Ad, Bd, Cd, Dd, 1 / FS), w=np.linspace(0.01, 3.1, 50))
    _, h2 = signal.dfreqresp((*sysd[:4], 1 / FS), w=np.linspace(0.01, 3.1, 50))
    assert np.allclose(h1, h2, rtol=1e-8, atol=1e-10)
    assert abs(Dd[0, 0]) > 1e-4                             # direct feed-through


def test_null_stages_look_like_the_seed000_stage():
    u = ind.calibration(FS)[: int(3 * FS)]
    assert len(ind.STAGES) >= 4
    for name, sp in ind.STAGES.items():
        r = ind.simulate(sp, u)
        d = r["d_true"][-int(FS):]
        assert 13.0 < np.ptp(d) < 17.0, name
        assert np.all(np.isfinite(r["d_meas"]))
        assert r["d_true"][0] == pytest.approx(0.0, abs=1e-12) or sp.prehistory
        assert r["U"].max() == pytest.approx(100.0, rel=0.02)   # 0-10 V -> 0-100 V on the stack


# --- effects ---------------------------------------------------------------------------------------

def _sim(name, u, effect=None, level_db=0.0, **params):
    sp = ind.stage(name, effect, level_db)
    if effect is not None and params:
        sp.effects[0].update(params)
    sp.noise_um = 0.0
    return ind.simulate(sp, u)


def _steps(levels, hold_s):
    return np.concatenate([np.full(int(0.01 * FS), 0.0)] + [np.full(int(hold_s * FS), v) for v in levels])


def test_delay_shifts_by_the_right_number_of_samples():
    u = _steps([6.0, 2.0, 8.0], 0.05)
    null = _sim("bw_tustin", u)["d_true"]
    d3 = _sim("bw_tustin", u, "time_delay", delay_samples=3.0)["d_true"]
    assert np.allclose(d3[3:], null[:-3], rtol=0, atol=1e-12)
    assert np.all(d3[:3] == 0.0)
    # fractional: a smooth input, between the two whole-sample shifts
    t = np.arange(int(0.2 * FS)) / FS
    us = 5 - 5 * np.cos(2 * np.pi * 20 * t)
    n0 = _sim("bw_tustin", us)["d_true"]
    d25 = _sim("bw_tustin", us, "time_delay", delay_samples=2.5)["d_true"]
    mid = 0.5 * (n0[1:-2] + n0[:-3])
    assert np.max(np.abs(d25[3:] - mid)) < 1e-3 * np.ptp(n0)
    # level: 0 dB is one sample, +6 dB two
    assert ind.effect_spec("time_delay", 20 * math.log10(2))["delay_samples"] == pytest.approx(2.0)


def test_log_creep_grows_as_log_t_after_a_step():
    u = np.concatenate([np.zeros(50), np.full(int(2.0 * FS), 6.0)])
    null = _sim("bw_tustin", u)["d_true"]
    g, t0 = 0.01, 0.01
    cr = _sim("bw_tustin", u, "creep", gamma=g, t0_s=t0)["d_true"]
    step = null[-1]
    diff = cr - null
    k0 = 51                                       # first sample that responds to the step
    for tau in (0.05, 0.2, 1.0, 1.9):
        k = k0 + int(tau * FS)
        assert diff[k] == pytest.approx(g * step * math.log10(1 + (k - k0) / (FS * t0)), rel=0.01)
    # one decade of time adds gamma of the step (t >> t0)
    dec = diff[k0 + int(1.9 * FS)] - diff[k0 + int(0.19 * FS)]
    assert dec == pytest.approx(g * step, rel=0.02)
    assert np.all(np.diff(diff[k0 + 100:]) > 0)      # never settles


def test_gain_drift_multiplies_the_stroke_by_the_stated_fraction_at_the_end():
    u = _steps([7.0, 3.0, 9.0], 0.1)
    t_end = (u.size - 1) / FS
    null = _sim("bw_tustin", u)["d_true"]
    gd = _sim("bw_tustin", u, "gain_drift", fraction=0.02, time_s=t_end)["d_true"]
    assert gd[-1] / null[-1] == pytest.approx(1.02, rel=1e-12)
    k = u.size // 2
    assert gd[k] / null[k] == pytest.approx(1 + 0.02 * k / FS / t_end, rel=1e-12)


def test_thermal_drift_is_additive_and_input_independent():
    u1 = _steps([7.0, 3.0], 0.1)
    u2 = 5 - 5 * np.cos(2 * np.pi * 30 * np.arange(u1.size) / FS)
    diffs = []
    for u in (u1, u2):
        diffs.append(_sim("stop_preisach_foh", u, "thermal_drift")["d_true"] - _sim("stop_preisach_foh", u)["d_true"])
    assert np.allclose(diffs[0], diffs[1], rtol=0, atol=1e-12)
    e = ind.effect_spec("thermal_drift")
    t = np.arange(u1.size) / FS
    expect = e["slope_um_per_s"] * t + e["warmup_um"] * (1 - np.exp(-t / e["tau_s"]))
    assert np.allclose(diffs[0], expect, rtol=1e-9, atol=1e-12)
    assert diffs[0][0] == 0.0


def test_electrostriction_adds_c_v_squared():
    u = _steps([8.0], 0.05)
    null = _sim("bw_tustin", u)
    el = _sim("bw_tustin", u, "electrostriction", coeff_um_per_v2=2e-5)
    v_end = 80.0                                    # the stack voltage, settled
    assert el["d_true"][-1] - null["d_true"][-1] == pytest.approx(2e-5 * v_end ** 2, rel=1e-6)


def test_asymmetric_saturation_compresses_the_top_more_than_the_bottom():
    u = _steps([9.5, 5.0, 0.5], 0.05)
    null = _sim("bw_tustin", u)["d_true"]
    sat = _sim("bw_tustin", u, "asymmetric_saturation")["d_true"]
    k_top, k_mid = int(0.01 * FS) + int(0.049 * FS), int(0.01 * FS) + int(0.099 * FS)
    top_loss = null[k_top] - sat[k_top]
    assert top_loss > 0.1
    assert abs(null[k_mid] - sat[k_mid]) < 0.1 * top_loss
    y = ind.asymmetric_soft_clip(np.array([-3.0, 0.0, 5.0, 30.0]), 13.5, 2.0, 0.3, 0.6)
    assert y[1] == 0.0 and y[3] < 13.5 + 2.0 - (ind.asymmetric_soft_clip(np.zeros(1), 13.5, 2, 0.3, 0.6)[0] - 0)
    assert y[0] > -3.0 + 0.3


def test_sensor_lowpass_slows_the_reading_not_its_level():
    u = _steps([6.0], 0.05)
    null = _sim("bw_tustin", u)["d_true"]
    sl = _sim("bw_tustin", u, "sensor_lowpass", cutoff_hz=500.0)["d_true"]
    assert sl[-1] == pytest.approx(null[-1], rel=1e-4)
    k0 = int(0.01 * FS)

    def t90(x):
        return np.flatnonzero(x[k0:] >= 0.9 * x[-1])[0]

    # a second-order 500 Hz (zeta 0.8) conditioner adds about 0.6 ms to the 90 % time
    assert 8 < t90(sl) - t90(null) < 30


def test_resonance_rings_at_its_frequency_with_unit_dc_gain():
    u = _steps([6.0], 0.2)
    null = _sim("bw_tustin", u)["d_true"]
    rs = _sim("bw_tustin", u, "resonance", level_db=12.0)["d_true"]
    assert rs[-1] == pytest.approx(null[-1], rel=1e-4)
    diff = (rs - null)[int(0.01 * FS):]
    f, p = signal.periodogram(diff, FS)
    assert f[np.argmax(p)] == pytest.approx(900.0, rel=0.03)
    num, den = ind.resonance_tf(900.0, 0.02, 1.02, 0.03)
    b, a = ind.bilinear_tf(num, den, FS, 900.0)
    _, hd = signal.freqz(b, a, worN=[0.0, 900.0], fs=FS)
    _, hc = signal.freqs(num, den, worN=[0.0, 2 * np.pi * 900.0])
    assert np.allclose(hd, hc, rtol=1e-9)
    assert abs(hd[1]) > 1.5


def test_slew_limit_ramps_at_the_rising_and_falling_rates():
    u = _steps([9.0, 1.0], 0.01)
    r = _sim("bw_tustin", u, "slew_rate_limit", rise_v_per_s=2e5, fall_v_per_s=1e5)
    null = _sim("bw_tustin", u)
    U = r["U"]
    dU = np.diff(U) * FS
    assert dU.max() == pytest.approx(2e5, rel=1e-9)
    assert dU.min() == pytest.approx(-1e5, rel=1e-9)
    assert np.max(np.diff(null["U"]) * FS) > 5e5
    # a 90 V rise takes 11.25 samples at 8 V a sample (the amplifier's first sample is below the limit),
    # an 80 V fall 20 samples at 4 V a sample
    assert np.sum(np.abs(dU - 2e5) < 1e-6) >= 10
    assert np.sum(np.abs(dU + 1e5) < 1e-6) >= 19
    # the displacement lags the null's during each ramp
    k0 = int(0.01 * FS)
    assert r["d_true"][k0 + 5] < null["d_true"][k0 + 5] - 1.0
    k1 = k0 + int(0.01 * FS)
    assert r["d_true"][k1 + 5] > null["d_true"][k1 + 5] + 1.0


def test_rate_dependent_effect_widens_the_fast_triangles():
    u = ind.diagnosis_excitation(FS, "triangles")
    null = _sim("hammerstein_bw", u)["d_true"]
    rd = _sim("hammerstein_bw", u, "rate_dependent_hysteresis")["d_true"]
    n = u.size
    slow = np.sqrt(np.mean((rd - null)[: n // 5] ** 2))
    fast = np.sqrt(np.mean((rd - null)[-n // 5:] ** 2))
    assert fast > 5 * slow


def test_every_effect_vanishes_at_low_level_and_grows_with_it():
    u = ind.diagnosis_excitation(FS, "mixed")[: int(1.2 * FS)]
    null = _sim("bw_tustin", u)["d_true"]
    for e in ind.EFFECTS:
        lo = np.sqrt(np.mean((_sim("bw_tustin", u, e, -120.0)["d_true"] - null) ** 2))
        mid = np.sqrt(np.mean((_sim("bw_tustin", u, e, -6.0)["d_true"] - null) ** 2))
        hi = np.sqrt(np.mean((_sim("bw_tustin", u, e, 0.0)["d_true"] - null) ** 2))
        assert lo < 1e-5, e
        assert 0 < mid < hi, e
    v = ind.variants("duhem_foh", -3.0)
    assert set(v) == {"null", *ind.EFFECTS}
    assert v["creep"].effects[0]["gamma"] == pytest.approx(0.01 * 10 ** (-3 / 20))


def test_noise_is_gaussian_and_seeded():
    u = _steps([5.0], 0.2)
    sp = ind.null_stage("bw_tustin")
    a = ind.simulate(sp, u, seed=4)
    b = ind.simulate(sp, u, seed=4)
    c = ind.simulate(sp, u, seed=5)
    assert np.array_equal(a["d_meas"], b["d_meas"])
    assert not np.array_equal(a["d_meas"], c["d_meas"])
    e = a["d_meas"] - a["d_true"]
    assert np.std(e) == pytest.approx(0.004, rel=0.05)
    assert abs(np.mean(e)) < 4 * 0.004 / np.sqrt(e.size)


def test_recording_convention_d_responds_to_earlier_inputs_only():
    u = np.zeros(200)
    u[100] = 5.0
    d = _sim("bw_tustin", u)["d_true"]
    assert np.all(d[:101] == 0.0) and d[101] != 0.0


# --- excitations and files -------------------------------------------------------------------------

def test_excitations_stay_in_range_and_have_the_stated_shape():
    cal = ind.calibration(FS)
    assert cal.size == int(4 * FS) and cal.min() >= 0 and cal.max() <= 10
    assert cal[0] == 0.0 and cal.max() == pytest.approx(10.0, abs=1e-6)
    # the chirp ends near 1000 Hz: count mid-level crossings in its last 10 ms
    last = cal[-int(0.01 * FS):] - 5
    assert 17 <= np.sum(np.diff(np.sign(last)) != 0) <= 21
    for kind in ("steps", "triangles", "multisine", "mixed"):
        u = ind.diagnosis_excitation(FS, kind)
        assert u.min() >= 0 and u.max() <= 10, kind
        assert np.all(u[: int(0.02 * FS)] == 0.0), kind
    mix = ind.diagnosis_excitation(FS, "mixed")
    assert 3.4 < mix.size / FS < 3.6
    tri = ind.diagnosis_excitation(FS, "triangles")
    rate = np.abs(np.diff(tri)) * FS
    assert rate[-2000:].max() > 50 * np.median(rate[1000:3000])
    with pytest.raises(ValueError, match="unknown excitation"):
        ind.diagnosis_excitation(FS, "chirp")


def test_written_csv_round_trips_through_load_record(tmp_path):
    from piezo_control.tools.identification.data import load_record
    u = ind.diagnosis_excitation(FS, "steps")
    rec = ind.simulate(ind.stage("bw_tustin", "creep"), u, seed=1)
    p = ind.write_record(tmp_path / "r.csv", rec)
    assert p.read_text().splitlines()[0] == "t,u,d"
    r = load_record(p)
    assert r.fs == FS and r.U is None
    assert np.allclose(r.u, rec["u"], rtol=1e-9, atol=1e-12)
    assert np.allclose(r.d, rec["d_meas"], rtol=1e-9, atol=1e-12)
    assert np.allclose(r.t, rec["t"], rtol=1e-9, atol=1e-12)
    r2 = load_record(ind.write_record(tmp_path / "rU.csv", rec, with_U=True))
    assert np.allclose(r2.U, rec["U"], rtol=1e-9, atol=1e-9)


def test_command_line(tmp_path, capsys):
    assert ind.main(["--stage", "duhem_foh", "--effect", "creep", "--level-db", "-6", "--excitation", "steps",
                     "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "steps.csv").exists() and (tmp_path / "o" / "stage.json").exists()
    for argv, msg in ((["--stage", "nope", "--out", str(tmp_path)], "unknown stage"),
                      (["--stage", "bw_tustin", "--effect", "magic", "--out", str(tmp_path)], "unknown effect"),
                      (["--stage", "bw_tustin", "--level-db", "inf", "--out", str(tmp_path)], "finite"),
                      (["--stage", "bw_tustin", "--excitation", "chirp", "--out", str(tmp_path)], "unknown excitation"),
                      (["--stage", "bw_tustin"], "--out")):
        with pytest.raises(SystemExit) as ex:
            ind.main(argv)
        assert ex.value.code == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and msg in err and "error:" in err
