"""Seed 003's cores: the Bouc-Wen hysteresis of Eq. 1 (exact integration for an input linear between
samples) and the stage file built on it with Eq. 3's G_m."""
import math

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

from piezo_control.core.blocks import build_block
from piezo_control.core.modelfile import load_model
from piezo_control.core.models.bouc_wen import PRINTED, BoucWen, BoucWenParams, advance
from piezo_control.core.plant import Plant

P = BoucWenParams(**PRINTED)


def _v(t):
    return 18 * np.sin(2 * np.pi * t - 0.5 * np.pi) + 18 + 6 * np.sin(6 * np.pi * t)


def _dv(t):
    return 36 * np.pi * np.cos(2 * np.pi * t - 0.5 * np.pi) + 36 * np.pi * np.cos(6 * np.pi * t)


def _eq1_in_time(dv, t_eval, **kw):
    """H of Eq. 1 integrated in time by scipy from rest, written here on its own (not through our steps)."""
    def rhs(t, h):
        x = dv(t)
        return [P.a * x - P.b * abs(x) * h[0] - P.c * x * abs(h[0])]
    return solve_ivp(rhs, (0, t_eval[-1]), [0.0], t_eval=t_eval, **kw).y[0]


def test_bouc_wen_equals_a_fine_step_integration_of_eq1_in_time():
    """Eq. 1 as an ODE in time (scipy's DOP853, 1e-12) against the exact per-sample steps at 10 kHz: equal to
    the integrator's tolerance, with minor loops (the 3 Hz term reverses the input inside each cycle)."""
    T = np.linspace(0, 2, 201)
    ref = _eq1_in_time(_dv, T, rtol=1e-12, atol=1e-14, max_step=1e-4, method="DOP853")
    fs = 10000
    t = np.arange(int(2 * fs) + 1) / fs
    y = BoucWen(P).run(_v(t))
    h = P.d * _v(t) - y
    np.testing.assert_allclose(h[np.round(T * fs).astype(int)], ref, atol=1e-9)
    assert np.ptp(ref) > 0.8                           # the loop is there: H spans about +-0.43


def test_bouc_wen_is_rate_independent_exactly():
    """A piecewise-linear path whose corners are samples: 1 kHz and 64 kHz give the same H at the common
    samples (no step-size error), and so does the path traversed ten times as fast."""
    corners = [0.0, 36.0, 10.0, 30.0, 5.0, 20.0, 0.0]
    def path(n):
        return np.concatenate([np.linspace(a, b, n, endpoint=False) for a, b in zip(corners[:-1], corners[1:])]
                              + [[corners[-1]]])
    coarse, fine = BoucWen(P).run(path(10)), BoucWen(P).run(path(640))
    np.testing.assert_allclose(fine[::64], coarse, atol=1e-12)
    # the branches saturate at H = -+a / (b + |c|) (k = b - c sign H s > 0 on the saturating branch)
    h = P.d * path(640) - fine
    h_sat = abs(P.a) / (P.b - P.c)
    assert h.min() == pytest.approx(-h_sat, abs=1e-3) and h.max() == pytest.approx(h_sat, abs=1e-3)


def test_advance_is_exact_across_a_zero_crossing_and_for_rows():
    # from H > 0 rising, H heads for -0.428 and crosses 0: two pieces; halving the step twice gives the same H
    h0, dv = 0.3, 4.0
    one = advance(h0, dv, P.a, P.b, P.c)
    two = advance(advance(h0, dv / 2, P.a, P.b, P.c), dv / 2, P.a, P.b, P.c)
    assert one < 0 and one == pytest.approx(two, abs=1e-14)
    # rows with their own parameters: the same numbers as each row alone
    a = np.array([P.a, 0.4, 0.0]); b = np.array([P.b, 2.0, 1.0]); c = np.array([P.c, 0.5, 0.1])
    H = np.array([0.1, -0.2, 0.3]); d = np.array([1.5, -0.7, 2.0])
    rows = advance(H, d, a, b, c)
    for i in range(3):
        assert rows[i] == pytest.approx(advance(H[i], d[i], a[i], b[i], c[i]), abs=1e-15)
    assert advance(0.25, 0.0, P.a, P.b, P.c) == 0.25
    # the scalar path (Python floats, math) is the array path's numbers, crossings included
    rng = np.random.default_rng(3)
    Hs, dVs = rng.uniform(-0.6, 0.6, 2000), rng.uniform(-8, 8, 2000)
    arr = advance(Hs, dVs, P.a, P.b, P.c)
    sca = [advance(float(h), float(x), P.a, P.b, P.c) for h, x in zip(Hs, dVs)]
    np.testing.assert_allclose(sca, arr, rtol=0, atol=1e-15)
    assert np.sum(np.sign(arr) != np.sign(Hs)) > 100            # many of them cross H = 0


def test_step_run_and_the_batch_path_agree_and_bad_parameters_are_refused():
    spec = {"type": "bouc_wen", **PRINTED}
    blk = build_block(spec, 10000.0)
    v = _v(np.arange(5000) / 5000.0)
    y = blk.run(v)
    blk.reset()
    np.testing.assert_allclose([blk.step(x) for x in v], y, atol=0)
    other = build_block(dict(spec, d=1.2, a=-0.3), 10000.0)
    bb = type(blk).batch([build_block(spec, 10000.0), other])
    rows = np.array([bb.step(np.array([x, x])) for x in v])
    np.testing.assert_allclose(rows[:, 0], y, atol=1e-12)
    np.testing.assert_allclose(rows[:, 1], other.run(v), atol=1e-12)
    for bad, msg in (({"b": 0.1, "c": -0.2}, "b must exceed |c|"), ({"a": float("nan")}, "a must be a finite"),
                     ({"d": "x"}, "d must be a finite")):
        with pytest.raises(ValueError, match=msg):
            build_block(dict(spec, **bad), 10000.0)
    with pytest.raises(ValueError, match="needs d, a, b and c"):
        build_block({"type": "bouc_wen", "d": 1.0}, 10000.0)


def test_the_seed003_stage_is_eq3s_second_order_at_633_hz_and_strokes_50_um():
    m = load_model("stage_seed003.yaml")
    g = next(b for b in m["blocks"] if b.get("name") == "g_m")
    poles, zeros = np.roots(g["den"]), np.roots(g["num"])
    slow = poles[np.argmin(np.abs(poles))]
    assert abs(slow - zeros[0]) < 1e-9                 # the pole at -6.33e-4 cancels the zero
    osc = poles[np.argmax(np.abs(poles.imag))]
    assert abs(osc) / (2 * math.pi) == pytest.approx(632.6, abs=0.1)
    assert -osc.real / abs(osc) == pytest.approx(0.4025, abs=1e-4)
    w, h = signal.freqs(g["num"], g["den"], [1e-3, 2 * math.pi * 632.6])
    assert abs(h[0]) == pytest.approx(1.0, abs=1e-3)   # unit DC
    t = np.arange(10000) / 1e4
    d, _ = Plant(m, sample_rate_hz=1e4, seed=1).run(75 - 75 * np.cos(2 * np.pi * t))
    assert 49.0 < d.max() < 51.0                       # about 50 µm at 150 V (0.3 µm/V into Eq. 1's d = 1.099)


# --- identification by differential evolution ------------------------------------------------------------

def _truth_record(fs=1000.0, seconds=2.0):
    """Eq. 1 with the printed parameters integrated in time by scipy (not our exact steps): a 1 Hz sine of
    0-36 with a decaying 3 Hz term, whose minor loops determine b and c separately."""
    def v(t):
        return 18 * np.sin(2 * np.pi * t - 0.5 * np.pi) + 18 + 6 * np.sin(6 * np.pi * t) * np.exp(-0.3 * t)

    def dv(t):
        return 36 * np.pi * np.cos(2 * np.pi * t - 0.5 * np.pi) + np.exp(-0.3 * t) * (
            36 * np.pi * np.cos(6 * np.pi * t) - 1.8 * np.sin(6 * np.pi * t))
    t = np.arange(0, seconds, 1 / fs)
    h = _eq1_in_time(dv, t, rtol=1e-10, atol=1e-12, max_step=2e-4)
    return v(t), P.d * v(t) - h


def test_differential_evolution_recovers_the_printed_bouc_wen_from_an_independent_integration():
    from piezo_control.tools.identification.bouc_wen_fit import fit_bouc_wen, in_paper_units
    v, y = _truth_record()
    p, rep = fit_bouc_wen(v, y, seed=0)
    for k, want in PRINTED.items():                  # noise-free: to the integrator's and the sampling's precision
        assert getattr(p, k) == pytest.approx(want, rel=1e-3), k
    assert rep["rmse"] < 1e-4
    # 5 nm of sensor noise (seed 003's stage): d and a within 0.5 %, b and c within 5 %
    noisy = y + np.random.default_rng(0).normal(0, 0.005, y.size)
    q, rep = fit_bouc_wen(v, noisy, seed=1)
    for k, tol in (("d", 0.005), ("a", 0.005), ("b", 0.05), ("c", 0.05)):
        assert getattr(q, k) == pytest.approx(PRINTED[k], rel=tol), k
    assert rep["rmse"] == pytest.approx(0.005, rel=0.1)        # down to the noise, not below it
    # the input in volts (0.3 µm-equivalent per volt): parameters scaled by k give the same loop, and
    # in_paper_units takes them back
    volts = BoucWenParams(**{k: 0.3 * x for k, x in PRINTED.items()})
    np.testing.assert_allclose(BoucWen(volts).run(v / 0.3), BoucWen(P).run(v), atol=1e-9)
    assert in_paper_units(volts, 0.3) == pytest.approx(PRINTED)
    with pytest.raises(ValueError, match="input must move"):
        fit_bouc_wen(np.ones(100), np.ones(100))


def test_table1_the_hammerstein_model_wins_increasingly_with_frequency(seed003_nominal):
    """Seed 003 Table 1's claim on our stage: identified from the stage (Bouc-Wen by DE, then the second
    order from a 1-100 Hz sweep), the Hammerstein prediction beats the Bouc-Wen alone in MAE at 1, 10 and
    50 Hz, by a growing factor; the sweep determines the dynamics' low-frequency lag b1 = 2 zeta / wn."""
    from piezo_control.tools.seed003_model import TABLE1_FREQS, table1
    m = seed003_nominal[1]
    # the second pass (the Bouc-Wen fitted through the dynamics) takes b1 to 0.6 %; one pass leaves 2.3 %
    assert m["linear_report"]["b1_s"] == pytest.approx(2 * 0.4025 / (2 * math.pi * 632.6), rel=0.015)
    assert m["linear_report"]["gain"] == pytest.approx(1.0, abs=0.01)
    t = table1(m)
    ratio = [t["bouc_wen"][f][1] / t["hammerstein"][f][1] for f in TABLE1_FREQS]
    assert all(r > 1.0 for r in ratio) and ratio[0] < ratio[1] < ratio[2], ratio
    assert t["bouc_wen"][50.0][0] > 5 * t["hammerstein"][50.0][0]      # MAXAE at 50 Hz: the lag is the error
    assert t["hammerstein"][50.0][1] < 0.1     # µm: what is left is the electrostriction, creep and noise


# --- the inverse --------------------------------------------------------------------------------------------

def test_the_exact_inverse_composes_to_the_identity_and_eq4_as_printed_does_not():
    from piezo_control.core.models.bouc_wen import PRINTED_INVERSE, InverseBoucWen, eq4_inverse
    t = np.arange(20000) / 10000.0
    y = 18 - 18 * np.cos(2 * np.pi * t) + 3 * np.sin(14 * np.pi * t)          # minor loops at 7 Hz
    v = InverseBoucWen(P).run(y)
    np.testing.assert_allclose(BoucWen(P).run(v), y, atol=1e-10)
    assert np.all(np.isfinite(v)) and np.ptp(v) > 30
    # Eq. 4 with its printed d', a', b', c' composed with the printed forward model on 0-36 µm: the
    # issue's reading (gain 1.22, 7.8 µm), measured
    y2 = 18 - 18 * np.cos(2 * np.pi * t)
    out = BoucWen(P).run(eq4_inverse(BoucWenParams(**PRINTED_INVERSE), y2))
    gain = np.polyfit(y2, out, 1)[0]
    assert gain == pytest.approx(1.22, abs=0.01) and np.max(np.abs(out - y2)) == pytest.approx(7.8, abs=0.1)
    # NaN: the last command held; a model whose d V - H(V) is not monotone is refused with the reason
    inv = InverseBoucWen(P)
    a = inv.step(5.0)
    assert inv.step(float("nan")) == a
    with pytest.raises(ValueError, match="must exceed the largest dH/dV"):
        InverseBoucWen(BoucWenParams(d=0.2, a=0.9, b=1.0, c=0.1))


def test_piezo_identify_bouc_wen_plus_linear_from_the_stage(tmp_path):
    """The CLI on two CSV records of the stage (quasi-static with minor loops, then a sweep): a model file
    that loads, runs as a plant and predicts a 10 Hz sine of the stage to within its creep and noise."""
    import subprocess
    import sys
    from pathlib import Path
    from piezo_control.tools.seed003_model import drive, identification_inputs
    fs = 10000.0
    files = []
    for i, u in enumerate(identification_inputs()):
        d = drive(u, seed=i + 1)
        f = tmp_path / f"r{i}.csv"
        np.savetxt(f, np.column_stack([np.arange(u.size) / fs, u, d]), delimiter=",", header="t,u,d", comments="")
        files.append(str(f))
    out = tmp_path / "m.yaml"
    p = subprocess.run([str(Path(sys.executable).parent / "piezo-identify"), *files, "--structure", "bouc-wen+linear",
                        "--input-limits", "0", "150", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "Bouc-Wen (Eq. 1, per volt)" in p.stdout and "Hammerstein RMSE" in p.stdout
    m = load_model(out)
    assert [b["type"] for b in m["blocks"]] == ["bouc_wen", "linear"]
    assert m["blocks"][0]["d"] == pytest.approx(1.099 * 0.3, rel=0.01)       # per volt: d x the 0.3 um/V scaling
    t = np.arange(3000) / fs
    u = 45 - 45 * np.cos(2 * np.pi * 10 * t)
    pred, _ = Plant(m, sample_rate_hz=fs, seed=5).run(u)
    true, _ = Plant(load_model("stage_seed003.yaml"), sample_rate_hz=fs, seed=5).run(u)
    assert np.mean(np.abs(pred[1000:] - true[1000:])) < 0.1                  # µm
    one = subprocess.run([str(Path(sys.executable).parent / "piezo-identify"), files[0], "--structure",
                          "bouc-wen+linear", "--input-limits", "0", "150", "--out", str(tmp_path / "x.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert one.returncode == 1 and "needs two DATA" in one.stderr and not (tmp_path / "x.yaml").exists()
