"""Unit tests for the desired trajectories (Eq. 12 sine, Eq. 14 triangle x2, step, staircase, chirp, multisine)."""
import math

import numpy as np
import pytest

from piezo_control.core.trajectories import TrajectoryGenerator, TrajectorySpec, trajectory_from_params

FS = 25000.0
A, OFF = 4.5, 1.5


def gen(**kw):
    base = dict(amplitude=A, offset=OFF, frequency=100.0)
    base.update(kw)
    return TrajectoryGenerator(TrajectorySpec(**base), FS)


def test_sine_starts_at_minimum_and_peaks_at_half_period():
    y = gen(shape="sine").run(500)               # 100 Hz at 25 kHz: 250 samples per period
    assert y[0] == pytest.approx(OFF, abs=1e-12)
    assert y[125] == pytest.approx(OFF + 2 * A, abs=1e-9)
    assert y[250] == pytest.approx(OFF, abs=1e-9)
    assert y.min() >= OFF - 1e-12 and y.max() <= OFF + 2 * A + 1e-12
    k = np.arange(500)
    np.testing.assert_allclose(y, A * np.sin(2 * np.pi * 100.0 * k / FS - np.pi / 2) + A + OFF, atol=1e-9)


def test_triangle_spans_full_stroke_and_is_linear():
    y = gen(shape="triangle").run(750)
    k = np.arange(750)
    c = k / 250.0
    np.testing.assert_allclose(y, OFF + 4 * A * np.abs(c - np.floor(c + 0.5)), atol=1e-9)
    assert y[0] == pytest.approx(OFF, abs=1e-12)
    assert y[125] == pytest.approx(OFF + 2 * A, abs=1e-9)
    assert y.min() == pytest.approx(OFF, abs=1e-9) and y.max() == pytest.approx(OFF + 2 * A, abs=1e-9)
    # linear between corners: constant slope +-4 A f / fs per sample, second differences zero off the corners
    slope = 4 * A * 100.0 / FS
    d = np.diff(y)
    np.testing.assert_allclose(np.abs(d), slope, rtol=1e-6)
    dd = np.diff(y, 2)
    corner = np.zeros(len(dd), bool)
    for kc in range(0, 750, 125):
        corner[max(kc - 2, 0):kc + 1] = True
    np.testing.assert_allclose(dd[~corner], 0.0, atol=1e-9)


def test_step_shape():
    g = gen(shape="step", step_time_s=1e-3)
    y = g.run(60)
    k = np.arange(60)
    expected = np.where(k / FS >= 1e-3, OFF + 2 * A, OFF)
    np.testing.assert_allclose(y, expected, atol=1e-12)


def test_staircase_levels_up_and_down():
    g = gen(shape="staircase", steps=3, frequency=1000.0)     # each level 25 samples
    y = g.run(25 * 6)
    levels = y[::25]
    # 3 levels 0, A, 2A (above offset), up then down: j = 0,1,2,3,4,5 -> 0,1,2,2,1,0
    np.testing.assert_allclose(levels, OFF + np.array([0, 1, 2, 2, 1, 0]) * A, atol=1e-12)
    for j in range(6):
        assert np.all(y[25 * j:25 * (j + 1)] == levels[j])


def test_chirp_starts_slow_and_ends_at_target_frequency():
    g = gen(shape="chirp", frequency=1000.0, chirp_start_hz=10.0, chirp_duration_s=0.02)
    y = g.run(1000)
    assert y[0] == pytest.approx(OFF)
    assert np.all((y >= OFF - 1e-12) & (y <= OFF + 2 * A + 1e-12))
    # after the sweep the phase advances at 1000 Hz: period 25 samples
    tail = g.run(100)
    np.testing.assert_allclose(tail[25:], tail[:-25], atol=1e-6)


def test_runtime_frequency_change_is_continuous():
    g = gen(shape="sine", frequency=100.0)
    y1 = g.run(62)            # near mid-stroke, rising fastest
    g.update(frequency=1000.0)
    y2 = g.run(200)
    y = np.concatenate([y1, y2])
    max_step_new = A * 2 * math.pi * 1000.0 / FS               # max |dy| per sample at 1 kHz
    assert np.max(np.abs(np.diff(y))) <= max_step_new * (1 + 1e-9)
    # a phase-restart would jump back to the minimum: show that is much larger than what happened
    jump = abs(y2[0] - y1[-1])
    assert abs(y1[-1] - OFF) > 3 * max_step_new
    assert jump <= max_step_new


def test_runtime_amplitude_update_is_validated():
    g = gen(shape="sine")
    with pytest.raises(ValueError, match="amplitude must be >= 0"):
        g.update(amplitude=-1.0)
    assert g.spec.amplitude == A


@pytest.mark.parametrize("f", [0.0, -10.0, 12500.0, 20000.0, float("nan")])
def test_invalid_frequency_raises(f):
    msg = "frequency must be finite" if math.isnan(f) else "out of range"
    with pytest.raises(ValueError, match=msg):
        gen(shape="sine", frequency=f)
    g = gen(shape="sine")
    with pytest.raises(ValueError, match=msg):
        g.update(frequency=f)


def test_unknown_shape_raises():
    with pytest.raises(ValueError, match="unknown shape 'sawtooth'"):
        gen(shape="sawtooth")


def test_multisine_harmonics_above_nyquist_raise():
    with pytest.raises(ValueError, match="Nyquist"):
        gen(shape="multisine", frequency=3000.0, harmonics=5)


def test_multisine_bounded_periodic_and_starts_at_minimum():
    y = gen(shape="multisine").run(1000)
    assert y.min() >= OFF - 1e-9 and y.max() <= OFF + 2 * A + 1e-9
    assert y.max() - y.min() > 0.99 * 2 * A
    assert y[0] == pytest.approx(OFF, abs=1e-9)
    np.testing.assert_allclose(y[250:], y[:-250], atol=1e-8)      # period 1/f = 250 samples


def test_reset_restarts_and_from_params():
    g = trajectory_from_params({"shape": "triangle", "amplitude": 2.0, "offset": 0.0, "frequency": 50.0,
                                "steps": 4.0, "ignored": 1}, FS)
    a = g.run(100)
    g.reset()
    np.testing.assert_array_equal(g.run(100), a)
    assert g.spec.steps == 4 and isinstance(g.spec.steps, int)


def test_square_starts_low_and_holds_each_level_half_a_period():
    fs = 2000.0
    g = TrajectoryGenerator(TrajectorySpec(shape="square", amplitude=2.0, offset=1.0, frequency=10.0), fs)
    y = g.run(400)
    assert set(np.round(y, 12)) == {1.0, 5.0}
    np.testing.assert_array_equal(y[:100], 1.0)
    np.testing.assert_array_equal(y[100:200], 5.0)
    np.testing.assert_array_equal(y[200:300], 1.0)


def test_exp_chirp_is_seed001_dynamic_sinusoid():
    """The paper's d_i(l) at 2 kHz, term by term, from the time-domain parameters."""
    fs = 2000.0
    spec = TrajectorySpec(shape="exp_chirp", amplitude=5.9, offset=1.8, chirp_start_hz=0.2,
                          frequency=0.2 * math.exp(4.48) * (1 + 4.48), chirp_duration_s=4.0,
                          envelope_rate_per_s=-0.32, offset_rate_per_s=0.04)
    assert spec.exp_chirp_tau_s == pytest.approx(1 / (5.6e-4 * fs), rel=1e-9)
    y = TrajectoryGenerator(spec, fs).run(8000)
    l = np.arange(8000)
    paper = 5.9 * np.exp(-1.6e-4 * l) * (np.sin(10 * np.pi * np.exp(5.6e-4 * l) * 2 * l * 1e-5) + 1) + 1.8 * np.exp(2e-5 * l)
    np.testing.assert_allclose(y, paper, rtol=0, atol=1e-9)
    # its instantaneous frequency at 4 s: ~97 Hz (issue 12)
    assert spec.frequency == pytest.approx(96.6, abs=0.5)


def test_exp_chirp_refuses_an_end_below_its_start():
    with pytest.raises(ValueError, match="exp_chirp needs frequency"):
        TrajectorySpec(shape="exp_chirp", frequency=0.1, chirp_start_hz=0.2).validate(2000.0)


def test_two_sine_is_seed004_fig11_and_spans_its_stroke():
    """Fig. 11: 0.6 + 0.4 sin + 0.2 + 0.2 sin(3x), both sines starting at their minimum (Eq. 12's form)."""
    fs = 1000.0
    g = TrajectoryGenerator(TrajectorySpec(shape="two_sine", amplitude=0.4, second_amplitude=0.2, second_harmonic=3,
                                           offset=0.2, frequency=1.0), fs)
    y = np.array([g.step() for _ in range(2000)])
    t = np.arange(2000) / fs
    want = 0.4 * np.sin(2 * np.pi * t - np.pi / 2) + 0.4 + 0.2 * np.sin(6 * np.pi * t - np.pi / 2) + 0.2 + 0.2
    np.testing.assert_allclose(y, want, atol=1e-9)
    assert y[0] == pytest.approx(0.2, abs=1e-12) and y[500] == pytest.approx(1.4, abs=1e-9)
    assert g.spec.span() == (0.2, pytest.approx(1.4)) and g.spec.periodic
    assert np.mean(y) == pytest.approx(0.8, abs=1e-9)          # the biases 0.6 + 0.2
    np.testing.assert_allclose(y[:1000], y[1000:], atol=1e-9)  # periodic in 1/frequency
    with pytest.raises(ValueError, match="second_harmonic must be 2..1000"):
        gen(shape="two_sine", second_harmonic=1)
    with pytest.raises(ValueError, match="exceeds the Nyquist"):
        gen(shape="two_sine", frequency=5000.0, second_harmonic=3)


def test_bounds_refuse_a_trajectory_beyond_the_stage_reach_at_start_and_at_run_time():
    kw = dict(bounds=(0.0, 1.8), unit="mm", bounds_source="output_range of m.yaml")
    spec = TrajectorySpec(shape="sine", amplitude=0.6, offset=0.2, frequency=5.0)
    g = TrajectoryGenerator(spec, 1000.0, **kw)
    with pytest.raises(ValueError, match=r"the sine spans \[0.2, 2\] mm, beyond the stage's reach \[0, 1.8\] mm "
                                         r"\(output_range of m.yaml\)"):
        g.update(amplitude=0.9)
    with pytest.raises(ValueError, match="beyond the stage's reach"):
        g.check_update(offset=-0.1)
    assert g.spec.amplitude == 0.6 and g.spec.offset == 0.2          # nothing changed
    g.update(amplitude=0.8)                                          # [0.2, 1.8]: at the edge, allowed
    with pytest.raises(ValueError, match="the two_sine spans"):
        TrajectoryGenerator(replace_spec(spec, shape="two_sine", amplitude=0.6, second_amplitude=0.25), 1000.0, **kw)
    # exp_chirp: the widest of t = 0 and the end of its sweep (its offset grows 4 %/s for 4 s)
    e = TrajectorySpec(shape="exp_chirp", amplitude=0.5, offset=0.5, offset_rate_per_s=0.04,
                       envelope_rate_per_s=-0.32, chirp_start_hz=0.2, frequency=96.6, chirp_duration_s=4.0)
    lo, hi = e.span()
    assert lo == 0.5 and hi == pytest.approx(max(1.5, 0.5 * math.exp(0.16) + 1.0 * math.exp(-1.28)))
    # no bounds: any finite amplitude (the 20 µm ceiling of the piezo is gone; the model's reach decides)
    assert TrajectoryGenerator(replace_spec(spec, amplitude=50.0), 1000.0).spec.amplitude == 50.0


def replace_spec(spec, **kw):
    from dataclasses import replace
    return replace(spec, **kw)
