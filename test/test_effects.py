"""The diagnosis catalog's plant blocks (piezo_control/core/blocks/effects.py): step == run, rejection, physics."""
import math

import numpy as np
import pytest
from scipy import signal

from piezo_control.core.blocks import BLOCK_TYPES, build_block
from piezo_control.core.blocks.effects import EFFECT_NAMES, play_operators_fast, slew_limit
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
