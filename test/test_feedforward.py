"""Unit tests for the phase-lead (Eqs. 10, 11 + T/2) and the phase-hysteresis compensator."""
import math

import numpy as np
import pytest

from piezo_control.core.feedforward import LeadCompensator, PhaseHysteresisCompensator, lead_time_shift
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI

FS = 25000.0
EQ8 = (2.0078e14, 1.2899e8, 1.3445e13)
EQ9 = (5.7042e14, 2.9345e8, 5.8060e14)
AMP = SecondOrder.from_polynomial(*EQ8)
PEA = SecondOrder.from_polynomial(*EQ9)


def phi_eq10(omega, a1, a0):
    """Eq. 10 computed from the polynomial coefficients: eta = omega / sqrt(a0), zeta = a1 / (2 sqrt(a0))."""
    wn = math.sqrt(a0)
    z = a1 / (2 * wn)
    eta = omega / wn
    return math.atan2(2 * z * eta, 1 - eta * eta)


@pytest.mark.parametrize("f", [1.0, 100.0, 1500.0, 10000.0])
def test_lead_time_shift_eq11_plus_half_sample(f):
    w = 2 * math.pi * f
    phi = phi_eq10(w, EQ8[1], EQ8[2]) + phi_eq10(w, EQ9[1], EQ9[2])
    assert lead_time_shift(f, AMP, PEA, FS) == pytest.approx(phi / w + 0.5 / FS, rel=1e-12)
    assert lead_time_shift(f, AMP, PEA, FS, include_zoh=False) == pytest.approx(phi / w, rel=1e-12)
    assert lead_time_shift(f, AMP, PEA, None) == pytest.approx(phi / w, rel=1e-12)


def test_lead_time_shift_zero_frequency_is_group_delay_limit():
    # 2 zeta / wn = a1 / a0 for each block
    gd = EQ8[1] / EQ8[2] + EQ9[1] / EQ9[2]
    assert lead_time_shift(0.0, AMP, PEA, FS) == pytest.approx(gd + 0.5 / FS, rel=1e-12)
    assert lead_time_shift(0.0, AMP, PEA, FS, include_zoh=False) == pytest.approx(gd, rel=1e-12)
    # and it is the limit of Eq. 11 as f -> 0
    assert lead_time_shift(1e-3, AMP, PEA, FS, include_zoh=False) == pytest.approx(gd, rel=1e-9)
    # magnitude: about 10 µs, i.e. a quarter of a 25 kHz sample
    assert 9e-6 < gd < 1.1e-5


def _sine(t, A=4.5, off=1.5, f=100.0):
    return A * np.sin(2 * np.pi * f * t - np.pi / 2) + A + off


def _triangle(t, A=4.5, off=1.5, f=100.0):
    c = f * t
    return 4 * A * np.abs(c - np.floor(c + 0.5)) + off


@pytest.mark.parametrize("f", [100.0, 1500.0])
def test_lead_compensator_sine_equals_shifted_sine(f):
    A = 4.5
    shift = lead_time_shift(f, AMP, PEA, FS)
    lead = LeadCompensator(FS, shift, 1.0 / f)
    n_per = FS / f
    k = np.arange(int(4 * n_per))
    t = k / FS
    out = np.array([lead.step(y) for y in _sine(t, f=f)])
    after = k >= int(math.ceil(n_per)) + 4
    err = np.abs(out[after] - _sine(t[after] + shift, f=f))
    assert err.max() < 1e-3 * A
    # the shift does something measurable (it is not the identity)
    assert np.abs(out[after] - _sine(t[after], f=f)).max() > 10 * err.max()


@pytest.mark.parametrize("f", [100.0, 1500.0])
def test_lead_compensator_triangle_away_from_corners(f):
    A = 4.5
    shift = lead_time_shift(f, AMP, PEA, FS)
    lead = LeadCompensator(FS, shift, 1.0 / f)
    n_per = FS / f
    k = np.arange(int(20 * n_per))
    t = k / FS
    out = np.array([lead.step(y) for y in _triangle(t, f=f)])
    # phase of the read point; corners at phase 0 and 1/2
    c = (f * (t + shift)) % 0.5
    dist = np.minimum(c, 0.5 - c) * FS / f          # samples to the nearest corner
    ok = (k >= int(math.ceil(n_per)) + 4) & (dist > 2.0)   # 4-point stencil spans +-2 samples
    assert ok.sum() > 0.2 * len(k)
    err = np.abs(out[ok] - _triangle(t[ok] + shift, f=f))
    assert err.max() < 2e-2 * A


def test_lead_compensator_disabled_and_zero_shift_return_input():
    ys = _sine(np.arange(600) / FS)
    off = LeadCompensator(FS, 3e-5, 0.01, enabled=False)
    np.testing.assert_array_equal([off.step(y) for y in ys], ys)
    zero = LeadCompensator(FS, 0.0, 0.01)
    np.testing.assert_array_equal([zero.step(y) for y in ys], ys)


def test_lead_compensator_extrapolates_linear_ramp_without_period():
    # no period (chirp path): quadratic extrapolation, exact for a ramp after 3 samples
    shift = 2.5e-5
    lead = LeadCompensator(FS, shift, None)
    t = np.arange(50) / FS
    out = np.array([lead.step(y) for y in 3.0 + 1e4 * t])
    np.testing.assert_allclose(out[2:], 3.0 + 1e4 * (t[2:] + shift), rtol=1e-12)


@pytest.mark.parametrize("bad", [-1e-6, float("nan"), float("inf")])
def test_lead_compensator_rejects_bad_shift(bad):
    with pytest.raises(ValueError, match="lead shift"):
        LeadCompensator(FS, bad, 0.01)


def _inverse():
    return MPIParams([0.0, 0.5, 1.5], [15.0, -3.0, -1.0], {1: 1.0, 3: 2e-4})


def test_compensator_without_lead_is_inverse_over_dc_gain():
    comp = PhaseHysteresisCompensator(AMP, PEA, _inverse(), FS, lead=False)
    ys = _sine(np.arange(500) / FS)
    u, ydp = comp.run(ys)
    np.testing.assert_array_equal(ydp, ys)
    k12 = (EQ8[0] / EQ8[2]) * (EQ9[0] / EQ9[2])
    np.testing.assert_allclose(u, ModifiedPI(_inverse()).run(ys) / k12, rtol=1e-12)


def test_compensator_lead_shift_per_shape_and_nonfinite_hold():
    comp = PhaseHysteresisCompensator(AMP, PEA, _inverse(), FS)
    comp.set_trajectory("sine", 1500.0)
    assert comp.shift_s == pytest.approx(lead_time_shift(1500.0, AMP, PEA, FS), rel=1e-12)
    comp.set_trajectory("step", 100.0)
    assert comp.shift_s == 0.0
    comp.set_trajectory("chirp", 100.0)
    assert comp.shift_s == pytest.approx(lead_time_shift(0.0, AMP, PEA, FS), rel=1e-12)
    comp.set_trajectory("sine", 100.0)
    last = None
    for y in _sine(np.arange(300) / FS):
        last = comp.step(y)
    held = comp.step(float("nan"))
    assert held == last
    assert comp.step(float("inf")) == last
    assert comp.nonfinite_count == 2


def test_compensator_rejects_nonpositive_gain():
    with pytest.raises(ValueError, match="gains must be positive"):
        PhaseHysteresisCompensator(SecondOrder(-1.0, 1e6, 1.0), PEA, _inverse(), FS)
