"""The diagnosis catalog's plant blocks (piezo_control/core/blocks/effects.py): step == run, rejection, physics."""
import math

import numpy as np
import pytest
from scipy import signal

from piezo_control.core.blocks import BLOCK_TYPES, build_block
from piezo_control.core.blocks.effects import EFFECT_NAMES, EFFECT_STAGE, play_operators_fast, slew_limit
from piezo_control.core.modelfile import dump_model, load_model
from piezo_control.core.plant import Plant
from piezo_control.tools.diagnose.describe import describe
from piezo_control.core.models.prandtl_ishlinskii import PlayOperatorBank, run_play_operators

FS = 25000.0

SPECS = {
    "amplifier_dynamics": {"natural_freq_hz": 2000.0, "damping": 0.6},
    "time_delay": {"delay_s": 3.3 / FS},
    "time_delay_small": {"delay_s": 0.3 / FS},
    "sensor_lowpass": {"cutoff_hz": 800.0, "order": 2},
    "creep": {"gains": [0.01, 0.02], "time_constants_s": [0.01, 0.2]},
    "thermal_drift": {"slope_um_per_s": 0.05, "warmup_um": 0.2, "warmup_time_constant_s": 0.3},
    "rate_dependent_hysteresis": {"weight": 0.3, "threshold_um": 0.1, "rate_coeff_s": 2e-4},
    "asymmetric_saturation": {"upper_um": 12.0, "lower_um": -1.0, "knee_um": 0.8},
    "electrostriction": {"coeff_per_um": 2e-3},
    "resonance": {"freq_hz": 1500.0, "damping": 0.03, "gain": 0.5},
    "slew_rate_limit": {"max_rate_v_per_s": 2.0e4},
    "gain_drift": {"rate_per_s": 0.02, "step": 0.05, "time_constant_s": 0.05},
    "hysteresis": {"thresholds_um": [0.2, 0.5], "weights": [0.1, 0.05]},
}


def _signal(n=6000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    x = 8 + 6 * np.sin(2 * np.pi * 20 * t) + 0.5 * np.sin(2 * np.pi * 900 * t)
    x[n // 3:n // 3 + 200] += 3.0          # a step up and back
    return x + 0.05 * np.cumsum(rng.standard_normal(n)) / np.sqrt(n)


def test_catalog_complete():
    assert set(EFFECT_NAMES) <= set(BLOCK_TYPES)
    assert set(SPECS) - {"time_delay_small"} == set(EFFECT_NAMES)


@pytest.mark.parametrize("key", sorted(SPECS))
def test_step_equals_run(key):
    name = key.replace("_small", "")
    x = _signal()
    a = build_block({"type": name, **SPECS[key]}, FS)
    ys = np.array([a.step(float(v)) for v in x])
    b = build_block({"type": name, **SPECS[key]}, FS)
    yr = b.run(x)
    np.testing.assert_allclose(yr, ys, rtol=0, atol=1e-10)
    # a mix: run a part, step some, run the rest (state carries over)
    c = build_block({"type": name, **SPECS[key]}, FS)
    y1 = c.run(x[:1000])
    y2 = np.array([c.step(float(v)) for v in x[1000:1500]])
    y3 = c.run(x[1500:])
    np.testing.assert_allclose(np.concatenate([y1, y2, y3]), ys, rtol=0, atol=1e-10)
    c.reset()
    np.testing.assert_allclose(c.run(x), ys, rtol=0, atol=1e-10)


BAD = [
    ("amplifier_dynamics", {"natural_freq_hz": -5}, "natural_freq_hz"),
    ("amplifier_dynamics", {"natural_freq_hz": 1e9}, "natural_freq_hz"),
    ("amplifier_dynamics", {"natural_freq_hz": 1000, "damping": 0.0}, "damping"),
    ("time_delay", {"delay_s": -1e-3}, "delay_s"),
    ("time_delay", {"delay_s": float("nan")}, "finite"),
    ("sensor_lowpass", {"cutoff_hz": -20000}, "cutoff_hz"),
    ("sensor_lowpass", {"cutoff_hz": 100, "order": 9}, "order"),
    ("thermal_drift", {"slope_um_per_s": 5}, "slope_um_per_s"),
    ("thermal_drift", {"warmup_time_constant_s": 0}, "warmup_time_constant_s"),
    ("rate_dependent_hysteresis", {"weight": 1.5}, "weight"),
    ("rate_dependent_hysteresis", {"weight": 0.2, "rate_coeff_s": -1}, "rate_coeff_s"),
    ("asymmetric_saturation", {"upper_um": 1.0, "lower_um": 2.0}, "lower_um"),
    ("asymmetric_saturation", {"upper_um": 1.0, "lower_um": 0.0, "knee_um": 2.0}, "knee_um"),
    ("electrostriction", {"coeff_per_um": 0.5}, "coeff_per_um"),
    ("resonance", {"freq_hz": 1000, "damping": 0.9}, "damping"),
    ("resonance", {"freq_hz": 1000, "gain": 0}, "gain"),
    ("slew_rate_limit", {"max_rate_v_per_s": 0}, "max_rate_v_per_s"),
    ("slew_rate_limit", {"current_limit_a": 0.1, "capacitance_f": -1}, "capacitance_f"),
    ("gain_drift", {"rate_per_s": 0.5}, "rate_per_s"),
    ("gain_drift", {"rate_per_s": -0.11}, "rate_per_s"),
    ("gain_drift", {"rate_per_s": float("inf")}, "rate_per_s must be finite"),
    ("gain_drift", {"step": 0.3}, "step"),
    ("gain_drift", {"step": float("nan")}, "step must be finite"),
    ("gain_drift", {"time_constant_s": 0}, "time_constant_s"),
    ("gain_drift", {"time_constant_s": -1.0}, "time_constant_s"),
    ("gain_drift", {"time_constant_s": float("inf")}, "time_constant_s must be finite"),
]


@pytest.mark.parametrize("name,spec,word", BAD)
def test_rejects_with_reason(name, spec, word):
    with pytest.raises(ValueError, match=word):
        build_block({"type": name, **spec}, FS)


def test_delay_shifts_exactly():
    x = _signal()
    for n in (1, 4, 17):
        y = build_block({"type": "time_delay", "delay_s": n / FS}, FS).run(x)
        # n whole samples: N = n - 1 in the FIFO and a one-sample all-pass (eta = 0: z^-1)
        np.testing.assert_allclose(y[n:], x[:-n], atol=1e-12)
        assert np.all(y[:n] == 0.0)
    # fractional: group delay of a slow sine within 1 %
    t = np.arange(20000) / FS
    s = np.sin(2 * np.pi * 50 * t)
    y = build_block({"type": "time_delay", "delay_s": 2.4 / FS}, FS).run(s)
    lag = np.angle(np.sum(s[5000:] * np.exp(-2j * np.pi * 50 * t[5000:]))) - \
        np.angle(np.sum(y[5000:] * np.exp(-2j * np.pi * 50 * t[5000:])))
    assert abs(lag / (2 * np.pi * 50) * FS - 2.4) < 0.024


def test_slew_bounds_rate():
    x = np.zeros(3000)
    x[100:] = 100.0           # a 100 V step
    x[2000:] = 20.0
    b = build_block({"type": "slew_rate_limit", "current_limit_a": 0.1, "capacitance_f": 1.5e-6}, FS)
    y = b.run(x)
    S = 0.1 / 1.5e-6
    assert np.max(np.abs(np.diff(y))) <= S / FS * (1 + 1e-12)
    k = int(np.argmax(y >= 100.0))
    assert abs((k - 100) / FS - 100.0 / S) < 2 / FS       # 1.5 ms to slew 100 V
    assert y[-1] == 20.0


def test_resonance_peaks_at_fr():
    b = build_block({"type": "resonance", "freq_hz": 1500.0, "damping": 0.02, "gain": 1.0}, FS)
    sos = b.filter.sos
    f, h = signal.sosfreqz(sos, worN=200000, fs=FS)
    fpk = f[np.argmax(np.abs(h))]
    assert abs(fpk - 1500.0) < 3.0
    assert abs(np.abs(h[np.argmax(np.abs(h))]) - 1 / (2 * 0.02)) < 0.5
    assert abs(np.abs(h[1]) - 1.0) < 1e-3              # unit DC gain


def test_amplifier_dynamics_and_sensor_lowpass_bandwidth():
    b = build_block({"type": "amplifier_dynamics", "natural_freq_hz": 2000.0, "damping": 0.7071}, FS)
    f, h = signal.sosfreqz(b.filter.sos, worN=[10.0, 2000.0], fs=FS)
    assert abs(abs(h[0]) - 1) < 1e-4 and abs(abs(h[1]) - 0.7071) < 0.02      # bilinear, not pre-warped
    # above Nyquist: still the continuous lag 2 zeta / wn at low frequency
    b = build_block({"type": "amplifier_dynamics", "natural_freq_hz": 50000.0, "damping": 0.7}, FS)
    f, h = signal.sosfreqz(b.filter.sos, worN=[100.0], fs=FS)
    assert abs(-np.angle(h[0]) / (2 * np.pi * 100.0) - 1.4 / (2 * np.pi * 50000.0)) < 1e-7
    s = build_block({"type": "sensor_lowpass", "cutoff_hz": 800.0, "order": 1}, FS)
    f, h = signal.sosfreqz(s.filter.sos, worN=[800.0], fs=FS)
    assert abs(abs(h[0]) - 1 / math.sqrt(2)) < 1e-3


def test_creep_thermal_electro_saturation_properties():
    x = np.zeros(25000)
    x[100:] = 10.0
    y = build_block({"type": "creep", "gains": [0.02], "time_constants_s": [0.1]}, FS).run(x)
    assert abs(y[-1] - 10.2) < 1e-3 and abs(y[101] - 10.0) < 0.01       # keeps moving 2 % after the step
    d = build_block({"type": "thermal_drift", "slope_um_per_s": 0.1}, FS).run(np.zeros(25001))
    assert abs(d[-1] - 0.1) < 1e-12
    e = build_block({"type": "electrostriction", "coeff_per_um": 1e-3}, FS).run(np.array([10.0, -10.0]))
    assert np.allclose(e, [10.1, -9.9])                                   # even part
    s = build_block({"type": "asymmetric_saturation", "upper_um": 10.0, "lower_um": -2.0, "knee_um": 0.3}, FS)
    v = s.run(np.array([-20.0, 0.0, 5.0, 30.0]))
    assert abs(v[0] + 2.0) < 1e-6 and abs(v[1]) < 1e-2 and abs(v[2] - 5) < 1e-6 and abs(v[3] - 10.0) < 1e-6


def test_rate_dependent_hysteresis_widens_with_rate():
    def width(freq):
        t = np.arange(int(3 * FS / freq)) / FS
        x = 5 + 5 * np.sin(2 * np.pi * freq * t)
        y = build_block({"type": "rate_dependent_hysteresis", "weight": 0.5, "threshold_um": 0.05,
                         "rate_coeff_s": 1e-4}, FS).run(x)
        k = len(t) // 3
        e = (y - x)[k:]
        return np.ptp(e)
    assert width(200.0) > 3 * width(5.0)


def test_play_operators_fast_matches_reference():
    rng = np.random.default_rng(3)
    for x in (np.cumsum(rng.standard_normal(5000)), np.repeat(rng.standard_normal(300), 7), _signal()):
        r = [0.0, 0.3, 1.0, 4.0]
        a = play_operators_fast(x, r)
        b = run_play_operators(PlayOperatorBank(r), x)
        assert np.array_equal(a, b)


def test_slew_limit_function_matches_loop():
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.standard_normal(4000)) * 0.3
    y = slew_limit(x, 0.4)
    yp, ref = 0.0, []
    for v in x:
        yp = yp + min(max(v - yp, -0.4), 0.4)
        ref.append(yp)
    np.testing.assert_allclose(y, ref, atol=1e-12)


# --- gain_drift: the stroke per volt drifting over the record (issue 11) ----------------------------

def _gain_formula(k, rate=0.0, step=0.0, tau=1.0, fs=FS):
    t = np.asarray(k, dtype=float) / fs
    return 1.0 + rate * t + step * (1.0 - np.exp(-t / tau))


def test_gain_drift_registered_after_the_mpi():
    assert "gain_drift" in EFFECT_NAMES and "gain_drift" in BLOCK_TYPES
    assert EFFECT_STAGE["gain_drift"] == "displacement"
    b = build_block({"type": "gain_drift"}, FS)          # every parameter has a default
    assert (b.rate, b.step_amplitude, b.tau) == (0.0, 0.0, 1.0)


def test_gain_drift_step_equals_run_relative():
    spec = {"type": "gain_drift", "rate_per_s": -0.07, "step": 0.15, "time_constant_s": 0.02}
    x = _signal(8000) - 8.0                              # both signs, and through zero
    a = build_block(spec, FS)
    ys = np.array([a.step(float(v)) for v in x])
    yr = build_block(spec, FS).run(x)
    np.testing.assert_allclose(yr, ys, rtol=1e-12, atol=0)
    # run after step continues the clock (and step after run), and reset restarts it
    c = build_block(spec, FS)
    y1 = np.array([c.step(float(v)) for v in x[:700]])
    y2 = c.run(x[700:5000])
    y3 = np.array([c.step(float(v)) for v in x[5000:5300]])
    y4 = c.run(x[5300:])
    assert c.k == x.size
    np.testing.assert_allclose(np.concatenate([y1, y2, y3, y4]), ys, rtol=1e-12, atol=0)
    c.reset()
    assert c.k == 0
    np.testing.assert_allclose(c.run(x), ys, rtol=1e-12, atol=0)
    # (B,) scenarios advanced together share the clock, as thermal_drift's
    d = build_block(spec, FS)
    yb = np.array([d.step(np.array([v, 2 * v])) for v in x[:300]])
    np.testing.assert_allclose(yb, np.stack([ys[:300], 2 * ys[:300]], axis=1), rtol=1e-12, atol=0)


def test_gain_drift_multiplies_the_displacement():
    n = 2 * int(FS) + 1                                  # 2 s
    k = np.arange(n)
    # the linear part: a constant level x0 reads x0 (1 + rate t), t = k / fs from the first sample
    for x0 in (0.0, 5.0, 12.0, -3.0):
        y = build_block({"type": "gain_drift", "rate_per_s": 0.01}, FS).run(np.full(n, x0))
        np.testing.assert_allclose(y, x0 * (1 + 0.01 * k / FS), rtol=1e-13, atol=0)
    z = build_block({"type": "gain_drift", "rate_per_s": 0.1, "step": -0.2, "time_constant_s": 0.3}, FS)
    assert np.all(z.run(np.zeros(n)) == 0.0)             # 0 µm at 0 V stays 0: no drift at rest
    y = build_block({"type": "gain_drift", "rate_per_s": 0.01}, FS).run(np.full(n, 10.0))
    assert y[0] == 10.0 and abs(y[-1] - 10.2) < 1e-12    # +1 %/s of the level: 0.2 µm over 2 s at 10 µm
    # the first-order part, with the linear one
    spec = {"type": "gain_drift", "rate_per_s": -0.004, "step": 0.015, "time_constant_s": 0.4}
    y = build_block(spec, FS).run(np.full(n, 7.0))
    np.testing.assert_allclose(y, 7.0 * _gain_formula(k, -0.004, 0.015, 0.4), rtol=1e-13, atol=0)
    t_end = (n - 1) / FS
    assert abs(y[-1] / 7.0 - 1 - (-0.004 * t_end + 0.015 * (1 - math.exp(-t_end / 0.4)))) < 1e-13
    # on any signal: exactly x times the formula's gain
    x = _signal()
    yx = build_block(spec, FS).run(x)
    np.testing.assert_allclose(yx, x * _gain_formula(np.arange(x.size), -0.004, 0.015, 0.4), rtol=1e-13, atol=0)


def test_gain_drift_is_not_additive():
    """Unlike thermal_drift (an offset whatever the input), the drift is proportional to the level."""
    n = int(FS)
    spec = {"type": "gain_drift", "rate_per_s": 0.02, "step": 0.01, "time_constant_s": 0.1}
    d_lo = build_block(spec, FS).run(np.full(n, 2.0)) - 2.0
    d_hi = build_block(spec, FS).run(np.full(n, 10.0)) - 10.0
    np.testing.assert_allclose(d_hi, 5.0 * d_lo, rtol=1e-12, atol=1e-15)
    assert d_hi[-1] > 0.2 and abs(d_hi[-1] - d_lo[-1]) > 0.1  # not the same offset for both levels
    # thermal_drift, for contrast: the same offset at either level
    th = {"type": "thermal_drift", "slope_um_per_s": 0.02}
    t_lo = build_block(th, FS).run(np.full(n, 2.0)) - 2.0
    t_hi = build_block(th, FS).run(np.full(n, 10.0)) - 10.0
    np.testing.assert_allclose(t_hi, t_lo, atol=1e-12)


def test_gain_drift_zero_is_identity():
    x = _signal()
    for spec in ({}, {"rate_per_s": 0.0, "step": 0.0}, {"rate_per_s": 0.0, "step": 0.0, "time_constant_s": 1e-6}):
        b = build_block({"type": "gain_drift", **spec}, FS)
        assert np.array_equal(b.run(x), x)
        assert all(b.step(float(v)) == float(v) for v in x[:500])


def test_gain_drift_non_finite_input():
    """Like the other catalog blocks: a NaN/inf sample passes through as it is (the Plant sanitises its
    commands); it does not touch the other samples, and the clock keeps counting."""
    spec = {"type": "gain_drift", "rate_per_s": 0.05}
    x = np.full(10, 4.0)
    x[3], x[6] = np.nan, np.inf
    y = build_block(spec, FS).run(x)
    assert np.isnan(y[3]) and y[6] == np.inf
    ok = np.isfinite(x)
    np.testing.assert_allclose(y[ok], 4.0 * _gain_formula(np.arange(10), 0.05)[ok], rtol=1e-14)
    b = build_block(spec, FS)
    ys = [b.step(float(v)) for v in x]
    assert math.isnan(ys[3]) and ys[6] == math.inf and b.k == 10
    np.testing.assert_allclose(np.array(ys)[ok], y[ok], rtol=1e-14)


def _with_gain_drift(model, spec):
    m = dict(model)
    blocks = list(m["blocks"])
    i = next(i for i, b in enumerate(blocks) if b["type"] == "mpi")
    m["blocks"] = blocks[:i + 1] + [dict(spec)] + blocks[i + 1:]
    return m


def test_gain_drift_in_a_model_file_simulates_through_the_plant(tmp_path):
    nominal = load_model("model_seed000_nominal.yaml")
    spec = {"type": "gain_drift", "rate_per_s": 0.01}
    m = _with_gain_drift(nominal, spec)
    assert [b["type"] for b in m["blocks"]][:4] == ["amplifier", "pea_dynamics", "mpi", "gain_drift"]
    # a model file with the block loads (and every block is built by its class on load)
    dump_model(m, tmp_path / "gd.yaml")
    loaded = load_model(tmp_path / "gd.yaml")
    assert loaded["blocks"][3] == spec
    n = int(FS)                                          # 1 s of a constant 6 V command
    u = np.full(n, 6.0)
    d_nom, _ = Plant(nominal).run(u)
    for model in (m, loaded):
        p = Plant(model)
        d, U = p.run(u)
        # d_1..d_n: the block's clock counted d_0 (initial_output) as its sample 0, so d_j is at k = j
        np.testing.assert_allclose(d, d_nom * (1 + 0.01 * np.arange(1, n + 1) / FS), rtol=1e-12, atol=1e-15)
        ss = n // 10                                     # the stage settled long before 0.1 s
        assert d[ss] > 5.0
        rel = (d[-1] - d[ss]) / d[ss]
        assert abs(rel - 0.01 * (n - 1 - ss) / FS / (1 + 0.01 * (ss + 1) / FS)) < 1e-9    # 1 %/s relative
        assert 0.0089 < rel < 0.0091
        # step() gives the same readings as run()
        q = Plant(model)
        ds = np.array([q.step(float(v))[0] for v in u[:2000]])
        np.testing.assert_allclose(ds, d[:2000], rtol=1e-12, atol=1e-15)


def test_gain_drift_described():
    class Dg:                                            # what describe() reads of the diagnosis: fs, n
        fs, n = 10000.0, 35000
    s = describe("gain_drift", {"type": "gain_drift", "rate_per_s": 0.0034}, Dg())
    assert "stroke per volt changes by +1.2 % over the 3.5 s record (linear +0.34 %/s)" in s
    s = describe("gain_drift", {"type": "gain_drift", "rate_per_s": 0.0034, "step": -0.005, "time_constant_s": 1.2}, Dg())
    pct = 100 * (0.0034 * 3.5 - 0.005 * (1 - math.exp(-3.5 / 1.2)))
    assert f"changes by {pct:+.2g} %" in s and "first-order -0.5 % with a 1.2 s time constant" in s
    assert "drifting gain" in describe("gain_drift", {"step": 0.01}, None)
    assert describe("gain_drift", {}, Dg()) == "The simulation leaves out gain drift."


def test_hysteresis_is_a_loop_of_width_two_w_r_with_the_nominal_large_signal_gain():
    """The catalog's hysteresis (for nominals without one): y = (1 - w) x + w F_r[x]; on a sine larger than
    2 r, rising below falling by 2 w r at mid-stroke, and y = x wherever the operator slides."""
    b = build_block({"type": "hysteresis", "thresholds_um": [0.5], "weights": [0.2]}, FS)
    t = np.arange(4000) / FS
    x = 5.0 * np.sin(2 * np.pi * 25 * t)
    y = b.run(x)
    b.reset()
    np.testing.assert_allclose(np.array([b.step(v) for v in x]), y, rtol=0, atol=1e-12)
    k_up, k_dn = 2000, 2500                  # 1000 samples a period: rising through 0, then falling through 0
    assert y[k_dn] - y[k_up] == pytest.approx(2 * 0.2 * 0.5, rel=0.02)
    for bad, words in (({"thresholds_um": [0.5], "weights": [1.2]}, "sum to less than 1"),
                       ({"thresholds_um": [-0.5], "weights": [0.2]}, ">= 0"),
                       ({"thresholds_um": [0.5, 1.0], "weights": [0.2]}, "one length")):
        with pytest.raises(ValueError, match=words):
            build_block({"type": "hysteresis", **bad}, FS)
