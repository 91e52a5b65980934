"""Unit tests for the hysteresis (Eqs. 3-6) and linear (Eqs. 1, 7-10) model cores and the MPI fit.

Expected numbers are computed here from the equations (by hand or with numpy closed forms), never
copied from a run of the code under test.
"""
import math

import numpy as np
import pytest

from piezo_control.tools.identification.mpi_fit import fit_mpi, inverse_thresholds
from piezo_control.core.models.linear import DiscreteCascade, SecondOrder
from piezo_control.core.models.prandtl_ishlinskii import (MPIParams, ModifiedPI, PlayOperatorBank,
                                                     run_play_operators)


def play_reference(xs, r, h0=None):
    """Eq. 4 written out independently: h = max(x - r, min(x + r, h_prev))."""
    r = np.asarray(r, float)
    h = np.zeros_like(r) if h0 is None else np.asarray(h0, float).copy()
    out = []
    for x in xs:
        h = np.array([max(x - ri, min(x + ri, hi)) for ri, hi in zip(r, h)])
        out.append(h.copy())
    return np.array(out)


# --- play operators (Eqs. 4, 5) ---------------------------------------------------------------

INPUTS = [0.0, 1.5, 3.0, 2.0, 0.5, -1.0]
# worked by hand from Eq. 4 with h(0) = 0:
#   r = 0: h = x
#   r = 1: 0, max(.5,min(2.5,0))=.5, max(2,min(4,.5))=2, max(1,min(3,2))=2, max(-.5,min(1.5,2))=1.5, max(-2,min(0,1.5))=0
#   r = 2: 0, max(-.5,min(3.5,0))=0, max(1,min(5,0))=1, max(0,min(4,1))=1, max(-1.5,min(2.5,1))=1, max(-3,min(1,1))=1
HAND = np.array([
    [0.0, 0.0, 0.0],
    [1.5, 0.5, 0.0],
    [3.0, 2.0, 1.0],
    [2.0, 2.0, 1.0],
    [0.5, 1.5, 1.0],
    [-1.0, 0.0, 1.0],
])


def test_play_operator_hand_sequence_step():
    bank = PlayOperatorBank([0.0, 1.0, 2.0])
    bank.reset(0.0)
    out = np.array([list(bank.step(x)) for x in INPUTS])
    np.testing.assert_array_equal(out, HAND)
    np.testing.assert_array_equal(bank.state, HAND[-1])


def test_play_operator_hand_sequence_run_and_reference():
    bank = PlayOperatorBank([0.0, 1.0, 2.0])
    bank.reset(0.0)
    np.testing.assert_array_equal(run_play_operators(bank, np.array(INPUTS)), HAND)
    np.testing.assert_array_equal(play_reference(INPUTS, [0, 1, 2]), HAND)


@pytest.mark.parametrize("w0, expected", [(0.5, 0.0), (3.0, 2.0), (-3.0, -2.0), (0.0, 0.0)])
def test_play_operator_initial_state_eq5(w0, expected):
    # Eq. 5: h(W0) = max(W0 - r, min(W0 + r, 0)), r = 1
    bank = PlayOperatorBank([1.0])
    bank.reset(w0)
    assert bank.state[0] == pytest.approx(expected, abs=0)


def test_play_operator_batch_reset_eq5():
    bank = PlayOperatorBank([1.0])
    bank.reset(np.array([0.5, 3.0]))
    np.testing.assert_array_equal(bank.state[:, 0], [0.0, 2.0])


@pytest.mark.parametrize("bad", [[], [-1.0, 0.0], [0.0, np.nan], [np.inf]])
def test_play_operator_rejects_bad_thresholds(bad):
    with pytest.raises(ValueError, match="thresholds"):
        PlayOperatorBank(bad)


def test_play_operator_step_returns_snapshot():
    """step() documents 'scalar input -> list of n outputs'; collecting them must give the history."""
    bank = PlayOperatorBank([0.0, 1.0, 2.0])
    outs = [bank.step(x) for x in INPUTS]
    np.testing.assert_array_equal(np.array(outs), HAND)


def _params():
    r = [0.0, 2.0, 5.0, 9.0]
    w = [0.6, 0.25, 0.1, 0.05]
    poly = {1: 1.2, 3: -2e-3, 5: 1e-6}
    return MPIParams(r, w, poly)


def test_modified_pi_step_equals_run_random():
    rng = np.random.default_rng(0)
    xs = np.cumsum(rng.normal(0, 1.0, 400))
    a = ModifiedPI(_params())
    b = ModifiedPI(_params())
    ys_step = np.array([a.step(x) for x in xs])
    ys_run = b.run(xs)
    np.testing.assert_allclose(ys_step, ys_run, rtol=1e-13, atol=1e-12)
    # the state carries over identically: continue both
    np.testing.assert_allclose([a.step(x) for x in xs[:50]], b.run(xs[:50]), rtol=1e-13, atol=1e-12)


def test_modified_pi_batch_equals_independent_scalar_models():
    rng = np.random.default_rng(1)
    T, B = 200, 4
    xs = np.cumsum(rng.normal(0, 1.0, (T, B)), axis=0)
    batch = ModifiedPI(_params())
    yb = np.stack([batch.step(x) for x in xs])
    assert yb.shape == (T, B)
    for j in range(B):
        m = ModifiedPI(_params())
        np.testing.assert_allclose(yb[:, j], [m.step(x) for x in xs[:, j]], rtol=1e-13, atol=1e-12)
    # run() with a (T, B) array is the same batch path
    np.testing.assert_allclose(ModifiedPI(_params()).run(xs), yb, rtol=1e-13, atol=1e-12)


def test_modified_pi_output_is_polynomial_of_weighted_operators():
    p = _params()
    xs = 10 * np.sin(np.linspace(0, 6 * np.pi, 300)) + 0.3 * np.linspace(0, 1, 300)
    H = play_reference(xs, p.thresholds)
    x = H @ np.asarray(p.weights)
    expected = sum(c * x**j for j, c in p.poly.items())       # Eqs. 3 and 6
    np.testing.assert_allclose(ModifiedPI(p).run(xs), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ModifiedPI(p).operator_outputs(xs), H, rtol=0, atol=0)


def test_modified_pi_loop_is_counter_clockwise_for_positive_weights():
    p = MPIParams([0.0, 1.0, 2.0, 3.0], [0.4, 0.3, 0.2, 0.1], {1: 1.0, 3: 1e-3})
    up = np.linspace(0, 10, 201)
    down = up[::-1]
    m = ModifiedPI(p)
    m.run(np.concatenate([up, down]))          # one cycle to leave the virgin curve
    y_up = m.run(up)
    y_down = m.run(down)[::-1]                 # back on the same input grid
    inner = slice(1, -1)
    # ascending branch strictly below descending (counter-clockwise in the input-output plane)
    assert np.all(y_up[inner] < y_down[inner])
    # branches meet at the reversal points
    assert y_up[-1] == pytest.approx(y_down[-1])
    assert y_up[0] == pytest.approx(y_down[0])
    # closed form at x = 5 on the 0..10 major loop (Eq. 4): from the bottom (h_i = r_i) rising to 5
    # gives h_i = max(5 - r_i, r_i); from the top (h_i = 10 - r_i) falling to 5 gives min(5 + r_i, 10 - r_i)
    i5 = 100
    x_up = sum(w * max(5 - r, r) for w, r in zip(p.weights, p.thresholds))
    x_dn = sum(w * min(5 + r, 10 - r) for w, r in zip(p.weights, p.thresholds))
    assert x_dn - x_up == pytest.approx(2 * (0.3 * 1 + 0.2 * 2 + 0.1 * 2))   # by hand: 1.8
    assert y_up[i5] == pytest.approx(x_up + 1e-3 * x_up**3)
    assert y_down[i5] == pytest.approx(x_dn + 1e-3 * x_dn**3)


@pytest.mark.parametrize("order", [2, 4, 0])
def test_poly_rejects_even_orders(order):
    with pytest.raises(ValueError, match=rf"polynomial order {order} is not odd"):
        ModifiedPI(MPIParams([0.0], [1.0], {1: 1.0, order: 0.1}))


def test_mpi_params_validation_messages():
    with pytest.raises(ValueError, match="2 weights for 3 thresholds"):
        MPIParams([0, 1, 2], [1, 1]).validate()
    with pytest.raises(ValueError, match=">= 0"):
        MPIParams([-1.0], [1.0]).validate()
    with pytest.raises(ValueError, match="not finite"):
        MPIParams([0.0], [1.0], {1: float("nan")}).validate()
    with pytest.raises(ValueError, match="at least one"):
        MPIParams([0.0], [1.0], {}).validate()


# --- Table 1 as printed diverges (why presets.py replaces it) ------------------------------------

TABLE1_R = [0, 3.7101, 21.1438, 32.1438, 40.5758, 45.1003, 47.1873, 69.81, 81.5687, 90.6485]
TABLE1_W = [8.437e-3, 2.851e-3, 7.517e-4, 1.856e-9, 3.019e-3, -0.0179, 0.0140, 1.695e-3, 2.404e-3, -0.2041]
TABLE1_C = {1: 8.8816, 3: 2.5262, 5: -2.9198, 7: 0.6430, 9: 0.1342}


def test_table1_as_printed_diverges_at_150V():
    """Seed 000 Table 1 (r, w_h, c at odd orders 1..9) is not a usable model of a 17.4 µm stage.

    On a rising ramp from 0 every operator sits on h_i = max(W - r_i, 0) (virgin curve), so at 150 V
    x = sum w_i (150 - r_i) ≈ -10.14 (w_10 = -0.2041 dominates) and c_9 x^9 ≈ -1.5e8 µm (total ≈ -1.6e8).
    That is why piezo_control/tools/presets.py keeps the structure but chooses its own parameters.
    """
    W = 150.0
    x = sum(w * max(W - r, 0.0) for w, r in zip(TABLE1_W, TABLE1_R))
    assert -10.2 < x < -10.1
    d_closed = sum(c * x**j for j, c in TABLE1_C.items())
    assert d_closed < -1e6
    m = ModifiedPI(MPIParams(TABLE1_R, TABLE1_W, TABLE1_C))
    d = m.run(np.linspace(0.0, W, 1501))
    assert abs(d[-1]) > 1e6
    assert d[-1] == pytest.approx(d_closed, rel=1e-9)
    # and it is nowhere near the PZS001 stroke of 17.4 µm already well below 150 V
    assert np.max(np.abs(d)) > 1e3 * 17.4


# --- linear blocks (Eqs. 1, 7-10) -----------------------------------------------------------

EQ8 = (2.0078e14, 1.2899e8, 1.3445e13)
EQ9 = (5.7042e14, 2.9345e8, 5.8060e14)


def test_from_polynomial_eq8():
    g = SecondOrder.from_polynomial(*EQ8)
    wn = math.sqrt(1.3445e13)
    assert g.gain == pytest.approx(2.0078e14 / 1.3445e13, rel=1e-12)
    assert g.gain == pytest.approx(14.93, abs=0.005)
    assert g.natural_freq_rad_s == pytest.approx(wn, rel=1e-12)
    assert g.damping == pytest.approx(1.2899e8 / (2 * wn), rel=1e-12)
    # round trip to the polynomial form
    assert g.num[0] == pytest.approx(2.0078e14, rel=1e-12)
    assert g.den == pytest.approx([1.0, 1.2899e8, 1.3445e13], rel=1e-12)


def test_from_dict_forms_agree():
    a = SecondOrder.from_dict({"num": [EQ9[0]], "den": [1.0, EQ9[1], EQ9[2]]})
    b = SecondOrder.from_polynomial(*EQ9)
    assert a == b
    c = SecondOrder.from_dict({"gain": 2.0, "natural_freq_hz": 100.0, "damping": 0.5})
    assert c.natural_freq_rad_s == pytest.approx(2 * math.pi * 100.0)
    with pytest.raises(ValueError, match=r"den must be \[1, a1, a0\]"):
        SecondOrder.from_dict({"num": [1.0], "den": [2.0, 1.0, 1.0]})


@pytest.mark.parametrize("kw, msg", [({"natural_freq_rad_s": 0.0}, "natural frequency"),
                                     ({"damping": -0.1}, "damping"),
                                     ({"gain": float("nan")}, "gain must be finite")])
def test_second_order_validation(kw, msg):
    args = {"gain": 1.0, "natural_freq_rad_s": 10.0, "damping": 0.5, **kw}
    with pytest.raises(ValueError, match=msg):
        SecondOrder(**args)


@pytest.mark.parametrize("coeffs", [EQ8, EQ9])
@pytest.mark.parametrize("f_hz", [100.0, 1500.0, 1e5])
def test_phase_lag_is_argument_of_frequency_response(coeffs, f_hz):
    g = SecondOrder.from_polynomial(*coeffs)
    w = 2 * math.pi * f_hz
    b0, a1, a0 = coeffs
    H = b0 / ((1j * w) ** 2 + a1 * 1j * w + a0)                 # Eq. 7 evaluated here
    assert g.frequency_response(w) == pytest.approx(H, rel=1e-12)
    assert float(g.phase_lag(w)) == pytest.approx(-np.angle(H), rel=1e-10, abs=1e-15)
    assert float(g.phase_lag(w)) == pytest.approx(-np.angle(g.frequency_response(w)), rel=1e-10, abs=1e-15)


@pytest.mark.parametrize("zeta", [0.05, 0.7, 17.6])
def test_phase_lag_continuous_through_resonance(zeta):
    g = SecondOrder(1.0, 1000.0, zeta)
    w = np.linspace(0.05, 20.0, 4001) * 1000.0                 # eta = 0.05 .. 20, through eta = 1
    lag = g.phase_lag(w)
    ref = -np.unwrap(np.angle(g.frequency_response(w)))
    np.testing.assert_allclose(lag, ref, atol=1e-10)
    assert np.all(np.diff(lag) > 0)                            # monotonic, no pi jump
    assert float(g.phase_lag(1000.0)) == pytest.approx(math.pi / 2)
    assert np.all((lag > 0) & (lag < math.pi))


def _analytic_step(t, k, wn, z):
    """Unit-step response of k wn^2 / (s^2 + 2 z wn s + wn^2), underdamped closed form."""
    wd = wn * math.sqrt(1 - z * z)
    return k * (1 - np.exp(-z * wn * t) * (np.cos(wd * t) + z / math.sqrt(1 - z * z) * np.sin(wd * t)))


def test_discrete_cascade_single_block_matches_analytic_step_and_has_no_feedthrough():
    fs = 25000.0
    k, wn, z = 2.0, 2 * math.pi * 300.0, 0.3
    dc = DiscreteCascade([SecondOrder(k, wn, z)], fs)
    ys = np.array([dc.step(1.0)[0] for _ in range(300)])
    t = np.arange(1, 301) / fs                                  # step(u_k) returns y_{k+1}
    np.testing.assert_allclose(ys, _analytic_step(t, k, wn, z), atol=1e-10)
    # first output after a unit step at sample 0 is far from the input (and from the DC value)
    assert abs(ys[0]) < 0.01 * k
    assert ys[0] != 1.0


def test_discrete_cascade_dc_gain_and_step_settles():
    fs = 25000.0
    blocks = [SecondOrder.from_polynomial(*EQ8), SecondOrder.from_polynomial(*EQ9)]
    dc = DiscreteCascade(blocks, fs)
    k1, k2 = EQ8[0] / EQ8[2], EQ9[0] / EQ9[2]
    assert dc.dc_gain() == pytest.approx(k1 * k2, rel=1e-12)
    y = dc.run(np.ones(400))
    assert y.shape == (400, 2)
    assert y[-1, 0] == pytest.approx(k1, rel=1e-9)
    assert y[-1, 1] == pytest.approx(k1 * k2, rel=1e-9)
    # no direct feedthrough: the first sample is below the settled value
    assert y[0, 0] < k1 and y[0, 1] < k1 * k2


def test_discrete_cascade_step_equals_run_and_reset_steady_state():
    fs = 25000.0
    blocks = [SecondOrder(3.0, 2 * math.pi * 800.0, 0.4), SecondOrder(0.5, 2 * math.pi * 2000.0, 0.2)]
    rng = np.random.default_rng(2)
    us = rng.uniform(0, 10, 500)
    a, b = DiscreteCascade(blocks, fs), DiscreteCascade(blocks, fs)
    ys = np.array([list(a.step(u)) for u in us])
    np.testing.assert_allclose(ys, b.run(us), rtol=1e-9, atol=1e-9)
    # state carries over after run()
    np.testing.assert_allclose([list(a.step(u)) for u in us[:20]], b.run(us[:20]), rtol=1e-9, atol=1e-9)
    # batch path equals scalar path
    c = DiscreteCascade(blocks, fs)
    U = np.stack([us, us[::-1]], axis=1)
    yb = np.stack([np.array(c.step(u)) for u in U])
    d = DiscreteCascade(blocks, fs)
    np.testing.assert_allclose(yb[:, 0, :], d.run(us), rtol=1e-9, atol=1e-9)
    # reset(u0): at rest for a constant input
    e = DiscreteCascade(blocks, fs)
    e.reset(2.0)
    np.testing.assert_allclose(e.step(2.0), [6.0, 3.0], rtol=1e-12)
    with pytest.raises(ValueError, match="sample_rate_hz"):
        DiscreteCascade(blocks, 0.0)


# --- identification (mpi_fit) -----------------------------------------------------------------

def test_inverse_thresholds_closed_form():
    # r'_j = c1 sum_{i<=j} w_i (r_j - r_i):  r = [0, 1, 3], w = [1, .5, .25], c1 = 2 -> 0, 2, 8
    p = MPIParams([0.0, 1.0, 3.0], [1.0, 0.5, 0.25], {1: 2.0})
    assert inverse_thresholds(p) == pytest.approx([0.0, 2.0, 8.0], abs=1e-15)


def test_fit_mpi_linear_round_trip():
    r = [0.0, 10.0, 20.0, 30.0, 40.0]
    w = [0.5, 0.2, 0.15, 0.1, 0.05]
    true = MPIParams(r, w, {1: 1.0})
    t = np.arange(4000) / 2000.0
    x = 50.0 * (1 - np.cos(2 * np.pi * 1.0 * t))               # slow sine 0..100, two cycles
    y = ModifiedPI(true).run(x)
    fit, rep = fit_mpi(x, y, thresholds=r, poly_orders=(1,))
    np.testing.assert_allclose(fit.weights, w, atol=1e-6)
    assert fit.poly == {1: 1.0}
    assert rep["rmse"] < 1e-6
    pred = ModifiedPI(fit).run(x)
    assert np.sqrt(np.mean((pred - y) ** 2)) < 1e-6


def test_fit_mpi_rejects_bad_shapes():
    with pytest.raises(ValueError, match="1-D and of equal length"):
        fit_mpi(np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError, match="does not move"):
        fit_mpi(np.zeros(10), np.zeros(10))
