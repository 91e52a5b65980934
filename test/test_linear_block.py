"""The general linear block (any order, anywhere in the chain), the one ZOH cascade, the plant's batch path.

References are computed here independently of the code under test: partial fractions written out with
numpy, ``scipy.signal`` (freqresp, lsim), seed 000's second-order matrices written out as they were
built before the general block existed, and the scalar plant for the batch path.
"""
import copy
import math

import numpy as np
import pytest
from scipy import signal

from piezo_control.core.blocks import BatchFallbackWarning, BLOCK_TYPES, Linear, build_block
from piezo_control.core.modelfile import ModelFileError, check_model, load_model
from piezo_control.core.models.linear import (DiscreteCascade, LinearSystem, SecondOrder, cascade_ss,
                                              cascade_state_space)
from piezo_control.core.plant import Plant, PlantBatch
from piezo_control.core.plant_factory import make_plant
from piezo_control.tools.identification.linear_fit import simulate, zoh_filter

FS = 25000.0
T = 1.0 / FS
EQ8 = (2.0078e14, 1.2899e8, 1.3445e13)
EQ9 = (5.7042e14, 2.9345e8, 5.8060e14)


def so_poly(wn, z):
    return np.array([1.0, 2 * z * wn, wn * wn])


def seed002_like():
    """A 4th order with a zero: poles at 818 Hz (zeta 0.60) and 2234 Hz (zeta 0.12), a real zero at
    3 kHz, DC gain 0.894 (the shape of seed 002's identified G(s))."""
    w1, w2, wz = 2 * np.pi * 818.0, 2 * np.pi * 2234.0, 2 * np.pi * 3000.0
    den = np.polymul(so_poly(w1, 0.60), so_poly(w2, 0.12))
    num = 0.894 * den[-1] * np.array([1.0 / wz, 1.0])
    return num, den


def analytic_step(num, den, t):
    """Unit-step response of N/D (distinct poles): G(0) + sum_i N(p_i) / (p_i D'(p_i)) exp(p_i t)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    p = np.roots(den)
    dd = np.polyder(den)
    y = np.full_like(t, np.polyval(num, 0.0) / np.polyval(den, 0.0))
    for pi in p:
        y = y + np.real(np.polyval(num, pi) / (pi * np.polyval(dd, pi)) * np.exp(pi * t))
    return y


def old_cascade_state_space(blocks):
    """The seed-000 construction before the general block (states y, dy/dt per second order)."""
    n = 2 * len(blocks)
    A, B, C = np.zeros((n, n)), np.zeros((n, 1)), np.zeros((len(blocks), n))
    for i, b in enumerate(blocks):
        wn, z, k = b.natural_freq_rad_s, b.damping, b.gain
        j = 2 * i
        A[j, j + 1] = 1.0
        A[j + 1, j] = -wn**2
        A[j + 1, j + 1] = -2 * z * wn
        if i == 0:
            B[j + 1, 0] = k * wn**2
        else:
            A[j + 1, j - 2] = k * wn**2
        C[i, j] = 1.0
    return A, B, C


def seed000_model():
    return copy.deepcopy(load_model("stage_seed000.yaml"))


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(b)))


# --- the general continuous block -------------------------------------------------------------------
def test_fourth_order_with_zero_frequency_response_phase_and_dc():
    num, den = seed002_like()
    g = LinearSystem(num, den)
    assert g.order == 4 and g.second_order is None and not g.has_feedthrough
    assert g.dc_gain() == pytest.approx(0.894, rel=1e-12)
    w = 2 * np.pi * np.geomspace(1.0, 2e5, 3000)
    _, H = signal.freqresp((num, den), w)
    np.testing.assert_allclose(g.frequency_response(w), H, rtol=1e-10)
    lag = g.phase_lag(w)
    np.testing.assert_allclose(lag, -np.unwrap(np.angle(H)), atol=1e-9)
    assert lag[-1] == pytest.approx(3 * np.pi / 2, abs=0.02)      # 4 poles, 1 zero: -270 deg at the top
    # a scalar frequency above the phase wrap: the same continuous value as on the grid
    assert g.phase_lag(float(w[-1])) == pytest.approx(lag[-1], abs=1e-12)
    # group delay at DC: a1/a0 - b1/b0 and the slope of the phase at low frequency
    gd = den[-2] / den[-1] - num[-2] / num[-1]
    assert g.group_delay_dc() == pytest.approx(gd, rel=1e-12)
    w0 = 2 * np.pi * 0.01
    assert g.phase_lag(w0) / w0 == pytest.approx(gd, rel=1e-6)


def test_second_order_converts_and_keeps_eq10():
    so = SecondOrder.from_polynomial(*EQ9)
    g = so.to_linear()
    assert g.second_order is so
    assert g.dc_gain() == so.gain
    assert g.group_delay_dc() == pytest.approx(EQ9[1] / EQ9[2], rel=1e-12)          # 2 zeta / wn
    w = np.array([10.0, 1e4, 1e6, 5e8])
    eta = w / so.natural_freq_rad_s
    np.testing.assert_array_equal(g.phase_lag(w), np.arctan2(2 * so.damping * eta, 1 - eta**2))   # Eq. 10
    # the polynomial form of Eq. 9 gives the same second order
    h = LinearSystem([EQ9[0]], [1.0, EQ9[1], EQ9[2]])
    assert h.second_order == so
    assert h.to_second_order() == so
    with pytest.raises(ValueError, match="not a second order"):
        LinearSystem(*seed002_like()).to_second_order()


def test_state_space_form_equals_transfer_function():
    num, den = seed002_like()
    A, B, C, D = signal.tf2ss(num, den)
    g = LinearSystem.from_state_space(A, B[:, 0].tolist(), C[0].tolist(), float(D[0, 0]))
    w = 2 * np.pi * np.array([1.0, 500.0, 2234.0, 1e4])
    np.testing.assert_allclose(g.frequency_response(w), LinearSystem(num, den).frequency_response(w), rtol=1e-9)
    a = DiscreteCascade([g], FS).run(np.ones(300))[:, 0]
    b = DiscreteCascade([LinearSystem(num, den)], FS).run(np.ones(300))[:, 0]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


# --- ONE ZOH implementation ---------------------------------------------------------------------------
def test_zoh_held_step_is_exact_at_the_sample_instants():
    num, den = seed002_like()
    dc = DiscreteCascade([LinearSystem(num, den)], FS)
    y = np.array([dc.step(1.0)[0] for _ in range(600)])        # u_k = 1 held from k = 0; y_{k+1}
    t = np.arange(1, 601) * T
    ya = analytic_step(num, den, t)
    assert _rel(y, ya) < 1e-9
    _, yl, _ = signal.lsim((num, den), np.ones(601), np.arange(601) * T)
    assert _rel(y, yl[1:]) < 1e-9
    # a random staircase: lsim with zero-order-hold interpolation, sample for sample
    rng = np.random.default_rng(4)
    us = rng.uniform(-2, 2, 800)
    _, yz, _ = signal.lsim((num, den), us, np.arange(800) * T, interp=False)
    y2 = DiscreteCascade([LinearSystem(num, den)], FS).run(us)[:, 0]
    assert _rel(y2[:-1], yz[1:]) < 1e-9


def test_zoh_cascade_with_feedthrough_is_the_continuous_series_connection():
    lead = LinearSystem([2.0, 2.0 * 2 * np.pi * 400.0], [1.0, 2 * np.pi * 1500.0])   # biproper: D = 2
    res = LinearSystem(*seed002_like())
    assert lead.has_feedthrough
    num = np.polymul(lead.num, res.num)
    den = np.polymul(lead.den, res.den)
    dc = DiscreteCascade([lead, res], FS)
    ys = np.array(dc.run(np.ones(500)))
    t = np.arange(1, 501) * T
    assert _rel(ys[:, 1], analytic_step(num, den, t)) < 1e-9
    assert _rel(ys[:, 0], analytic_step(lead.num, lead.den, t)) < 1e-9
    # direct feedthrough uses the held input: after a step at k = 0 the first output already moves
    d = DiscreteCascade([lead], FS)
    assert d.step(1.0)[0] == pytest.approx(analytic_step(lead.num, lead.den, np.array([T]))[0], rel=1e-12)
    # step == run == hold, scalar and (B,) paths, and reset(u0) is the steady state
    rng = np.random.default_rng(5)
    us = rng.uniform(0, 3, 300)
    a, b = DiscreteCascade([lead, res], FS), DiscreteCascade([lead, res], FS)
    np.testing.assert_allclose([a.step(u) for u in us], b.run(us), rtol=0, atol=1e-12)
    c = DiscreteCascade([lead, res], FS)
    yb = np.stack([c.step(np.array([u, 2 * u])) for u in us])
    np.testing.assert_allclose(yb[:, 0, :], DiscreteCascade([lead, res], FS).run(us), atol=1e-12)
    np.testing.assert_allclose(yb[:, 1, :], DiscreteCascade([lead, res], FS).run(2 * us), atol=1e-12)
    h = DiscreteCascade([lead, res], FS)
    np.testing.assert_allclose(h.hold(1.5, 40), DiscreteCascade([lead, res], FS).run(np.full(40, 1.5)), atol=1e-12)
    e = DiscreteCascade([lead, res], FS)
    e.reset(2.0)
    np.testing.assert_allclose(e.step(2.0), [2.0 * lead.dc_gain(), 2.0 * lead.dc_gain() * res.dc_gain()], rtol=1e-12)
    assert e.dc_gain() == pytest.approx(lead.dc_gain() * res.dc_gain(), rel=1e-12)
    with pytest.raises(ValueError, match="feedthrough"):
        cascade_state_space([lead, res])


@pytest.mark.parametrize("blocks", [
    [SecondOrder.from_polynomial(*EQ8), SecondOrder.from_polynomial(*EQ9)],
    [SecondOrder(3.0, 2 * math.pi * 800.0, 0.4), SecondOrder(0.5, 2 * math.pi * 2000.0, 0.2)],
    [SecondOrder(2.0, 2 * math.pi * 300.0, 0.3)],
])
def test_second_order_blocks_give_todays_matrices(blocks):
    A0, B0, C0 = old_cascade_state_space(blocks)
    for form in (blocks, [b.to_linear() for b in blocks], [LinearSystem(b.num, b.den) for b in blocks]):
        A, B, C = cascade_state_space(form)
        np.testing.assert_array_equal(A, A0)
        np.testing.assert_array_equal(B, B0)
        np.testing.assert_array_equal(C, C0)
        dc = DiscreteCascade(form, FS)
        Ad0, Bd0, *_ = signal.cont2discrete((A0, B0, C0, np.zeros((len(blocks), 1))), T, method="zoh")
        np.testing.assert_allclose(dc.Ad, Ad0, rtol=0, atol=1e-12 * np.max(np.abs(Ad0)))
        np.testing.assert_allclose(dc.Bd, Bd0[:, 0], rtol=0, atol=1e-12 * np.max(np.abs(Bd0)))
        assert dc.state_outputs == list(range(0, 2 * len(blocks), 2))


def test_eq8_eq9_as_one_fourth_order_equals_the_cascade():
    """1e27-sized coefficients: tf2ss + balancing keeps the ZOH within ~1e-11 of the cascade's (without
    the balancing: ~1e-10)."""
    num = [EQ8[0] * EQ9[0]]
    den = np.polymul([1.0, EQ8[1], EQ8[2]], [1.0, EQ9[1], EQ9[2]])
    assert den[-1] > 1e27
    us = np.random.default_rng(6).uniform(0, 10, 400)
    one = DiscreteCascade([LinearSystem(num, den)], FS).run(us)[:, 0]
    two = DiscreteCascade([SecondOrder.from_polynomial(*EQ8), SecondOrder.from_polynomial(*EQ9)], FS).run(us)[:, 1]
    assert _rel(one, two) < 3e-11


def test_identification_zoh_filter_is_the_cascade():
    cases = [
        [SecondOrder.from_polynomial(*EQ8), SecondOrder.from_polynomial(*EQ9)],
        [SecondOrder(1.0, 2 * math.pi * 700.0, 1.0), SecondOrder(1.0, 2 * math.pi * 700.0, 1.0)],  # repeated poles
        [LinearSystem([2.0, 2.0 * 2 * np.pi * 400.0], [1.0, 2 * np.pi * 1500.0]), LinearSystem(*seed002_like())],
    ]
    u = np.random.default_rng(7).uniform(0, 10, 2000)
    for blocks in cases:
        ref = np.concatenate([[0.0], DiscreteCascade(blocks, FS).run(u)[:-1, -1]])    # y[k] from u[0..k-1]
        y = simulate(blocks, FS, u)
        assert _rel(y, ref) < 1e-10
        b, a = zoh_filter(blocks, FS)
        assert b[0] == 0.0


# --- the plant block ----------------------------------------------------------------------------------
def _run_plant(model, us, **kw):
    p = Plant(model, sample_rate_hz=FS, **kw)
    d0, U0 = p.initial_output()
    out = [p.step(u) for u in us]
    return d0, np.array([d for d, _ in out]), np.array([U for _, U in out])


def test_amplifier_and_pea_in_general_form_equal_the_old_form():
    us = np.random.default_rng(8).uniform(-1, 11, 1500)
    ref = _run_plant(seed000_model(), us)
    m = seed000_model()
    amp, pea = m["blocks"][0], m["blocks"][1]
    # non-monic den and leading zeros in num: the same second orders, bit for bit
    amp["num"], amp["den"] = [0.0, 0.0, 2 * amp["num"][0]], [2 * c for c in amp["den"]]
    m["blocks"][1] = {"type": "linear", "name": "G_PEA", "num": pea["num"], "den": pea["den"]}
    got = _run_plant(m, us)
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a, b)
    # gain / natural frequency / damping (Eq. 1)
    m = seed000_model()
    so = SecondOrder.from_dict(m["blocks"][1])
    m["blocks"][1] = {"type": "pea_dynamics", **so.to_dict()}
    got = _run_plant(m, us)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    # any order: Eq. 9 times a cancelling pole-zero pair (a third order with a zero, 1e19 coefficients)
    m = seed000_model()
    c = 2 * np.pi * 5e3
    m["blocks"][1] = {"type": "pea_dynamics", "num": np.polymul(pea["num"], [1.0, c]).tolist(),
                      "den": np.polymul(pea["den"], [1.0, c]).tolist()}
    p = Plant(m, sample_rate_hz=FS)
    assert p.lead_blocks[1].system.order == 3 and p.linear.n == 5
    got = _run_plant(m, us)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


MPI = {"type": "mpi", "thresholds": [0.0, 1.0, 2.5], "weights": [0.6, 0.3, 0.1], "poly": {1: 1.1, 3: -2e-3}}
STATIC = {"type": "mpi", "thresholds": [0.0], "weights": [1.0], "poly": {1: 0.7}}      # a static gain


def _g4():
    num, den = seed002_like()
    return {"type": "linear", "name": "G4", "num": num.tolist(), "den": den.tolist()}


def _model(*blocks, **extra):
    return {"format": "piezo-model/1", "sample_rate_hz": FS, "blocks": list(blocks), **extra}


def test_hammerstein_chain_step_equals_run_and_hold():
    m = _model({"type": "amplifier", "gain": 15.0, "natural_freq_hz": 16e3, "damping": 0.9}, MPI, _g4(),
               {"type": "creep", "gains": [0.01], "time_constants_s": [0.05]},
               {"type": "sensor", "noise_std_um": 0.003, "lowpass_hz": 4000.0, "order": 2})
    p = Plant(m, sample_rate_hz=FS)
    assert [type(s).__name__ for s in p.stages] == ["LinearRun", "MPIHysteresis", "LinearRun", "Creep", "Sensor"]
    t = np.arange(2000) / FS
    us = 5 + 4 * np.sin(2 * np.pi * 60 * t) + 0.5 * np.sign(np.sin(2 * np.pi * 700 * t))
    d_step = [p.step(u) for u in us]
    q = Plant(m, sample_rate_hz=FS)
    assert q.initial_output() == p.initial_output() == (pytest.approx(0.0, abs=0.02), 0.0)
    d_run, U_run = q.run(us)
    np.testing.assert_allclose([d for d, _ in d_step], d_run, rtol=0, atol=1e-9)
    np.testing.assert_allclose([U for _, U in d_step], U_run, rtol=0, atol=1e-9)
    # U is the amplifier's output; the chain is the blocks composed in order, G4 driven by the held mpi output
    amp = DiscreteCascade([SecondOrder(15.0, 2 * np.pi * 16e3, 0.9)], FS).run(np.clip(us, 0, 10))[:, 0]
    np.testing.assert_allclose(U_run, amp, rtol=0, atol=1e-12)
    x = build_block(MPI, FS).run(amp)
    x = DiscreteCascade([LinearSystem(*seed002_like())], FS).run(x)[:, 0]
    x = build_block(m["blocks"][3], FS).run(x)
    x = build_block(m["blocks"][4], FS, seed=4).run(np.concatenate([[0.0], x]))[1:]
    np.testing.assert_allclose(d_run, x, rtol=0, atol=1e-9)
    # hold == n steps
    r = Plant(m, sample_rate_hz=FS)
    s = Plant(m, sample_rate_hz=FS)
    assert r.hold(6.0, 25) == pytest.approx([s.step(6.0) for _ in range(25)][-1], abs=1e-9)


def test_linear_after_a_sampled_block_vs_before():
    us = np.random.default_rng(9).uniform(0, 10, 1200)
    # a static block commutes with the linear one: the run after it is driven by its held output
    a = _run_plant(_model(STATIC, _g4()), us)
    b = _run_plant(_model(_g4(), STATIC), us)
    np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a[2], us)                   # no amplifier: U = u, unbounded
    # a hysteretic one does not, and each order is its own composition
    c = _run_plant(_model(MPI, _g4()), us)[1]
    d = _run_plant(_model(_g4(), MPI), us)[1]
    g = LinearSystem(*seed002_like())
    np.testing.assert_allclose(c, DiscreteCascade([g], FS).run(build_block(MPI, FS).run(us))[:, 0], atol=1e-12)
    np.testing.assert_allclose(d, build_block(MPI, FS).run(DiscreteCascade([g], FS).run(us)[:, 0]), atol=1e-12)
    assert np.max(np.abs(c - d)) > 1e-3
    # a sampled block between two linear blocks splits the run: the second is driven by held samples
    ampspec = {"type": "amplifier", "num": [EQ8[0]], "den": [1.0, EQ8[1], EQ8[2]]}
    joint = Plant(_model(ampspec, _g4()), sample_rate_hz=FS)
    split = Plant(_model(ampspec, {"type": "electrostriction", "coeff_per_um": 0.0}, _g4()), sample_rate_hz=FS)
    assert joint.linear.n == 6 and split.linear.n == 2
    dj, _ = joint.run(us)
    ds, Us = split.run(us)
    held = DiscreteCascade([g], FS).run(DiscreteCascade([SecondOrder.from_polynomial(*EQ8)], FS).run(us)[:, 0])[:, 0]
    np.testing.assert_allclose(ds, held, atol=1e-9)
    assert 0 < np.max(np.abs(dj - ds)) < 0.05 * np.max(np.abs(dj))


def test_amplifier_anywhere_gives_U_and_the_limits():
    us = np.random.default_rng(10).uniform(-5, 15, 600)
    amp = {"type": "amplifier", "gain": 15.0, "natural_freq_hz": 16e3, "damping": 0.9, "input_limits_v": [-1.0, 8.0]}
    # amplifier after a static block: a later run; U is its output, u is clamped to its input range
    p = Plant(_model(STATIC, amp, MPI), sample_rate_hz=FS)
    assert p.linear is None and p.amp_index is None and (p.u_min, p.u_max) == (-1.0, 8.0)
    d, U = _run_plant(_model(STATIC, amp, MPI), us)[1:]
    ref = DiscreteCascade([SecondOrder(15.0, 2 * np.pi * 16e3, 0.9)], FS).run(0.7 * np.clip(us, -1, 8))[:, 0]
    np.testing.assert_allclose(U, ref, atol=1e-12)
    d2, U2 = Plant(_model(STATIC, amp, MPI), sample_rate_hz=FS).run(us)
    np.testing.assert_allclose(U2, U, atol=1e-12)
    np.testing.assert_allclose(d2, d, atol=1e-12)
    # amplifier second in the leading run
    q = Plant(_model(_g4(), amp, MPI), sample_rate_hz=FS)
    assert q.amp_index == 1 and len(q.lead_blocks) == 2
    # no amplifier: limits.amplifier_input_v, else limits.input_v, else unbounded
    assert (Plant(_model(_g4(), limits={"input_v": [0, 5]})).u_min,
            Plant(_model(_g4(), limits={"input_v": [0, 5]})).u_max) == (0.0, 5.0)
    assert Plant(_model(_g4(), limits={"amplifier_input_v": [0, 10]})).u_max == 10.0
    assert Plant(_model(_g4(), limits={"amplifier_input_v": [0, 10], "input_v": [0, 5]})).u_max == 10.0
    assert Plant(_model(_g4())).u_max == math.inf
    with pytest.raises(ModelFileError, match="limits.input_v"):
        Plant(_model(_g4(), limits={"input_v": [5, 0]}))


def test_static_gain_integrator_and_rest_of_a_later_run():
    # order 0: a pure gain, seen at the same sample (feedthrough of the held input)
    d = _run_plant(_model({"type": "linear", "num": [2.5], "den": [1.0]}), [1.0, 3.0])[1]
    np.testing.assert_allclose(d, [2.5, 7.5], rtol=1e-15)
    # a pole at s = 0 is accepted (not unstable): a ramp for a held step
    g = LinearSystem([10.0], [1.0, 0.0])
    assert g.dc_gain() == math.inf
    y = DiscreteCascade([g], FS).run(np.ones(5))[:, 0]
    np.testing.assert_allclose(y, 10.0 * T * np.arange(1, 6), rtol=1e-12)
    with pytest.raises(ValueError, match="pole at s = 0"):
        DiscreteCascade([g], FS).reset(1.0)
    # a run after a block with an offset starts at rest for it
    m = _model({"type": "sensor", "offset_um": 1.0}, _g4())
    p = Plant(m, sample_rate_hz=FS)
    d0, _ = p.initial_output()
    assert d0 == pytest.approx(0.894, rel=1e-12)
    assert np.allclose([p.step(0.0)[0] for _ in range(50)], 0.894, rtol=1e-12)


@pytest.mark.parametrize("spec, words", [
    ({"num": [1.0], "den": [1.0, -3.0, 2.0]}, "unstable"),
    ({"A": [[0.0, 1.0], [-4.0, 1.0]], "B": [0, 1], "C": [1, 0]}, "unstable"),
    ({"num": [1.0, 0.0, 0.0], "den": [1.0, 1.0]}, "improper"),
    ({"num": [float("nan")], "den": [1.0, 1.0]}, "num must be finite"),
    ({"num": [1.0], "den": [1.0, float("inf")]}, "den must be finite"),
    ({"num": [1.0], "den": [0.0, 1.0, 1.0]}, "leading coefficient"),
    ({"num": [1.0], "den": []}, "den must be a non-empty list"),
    ({"num": ["x"], "den": [1.0, 1.0]}, "num must be a list of numbers"),
    ({"num": [1.0]}, "'den' is missing"),
    ({"A": [[-1.0, 0.0], [0.0, -2.0]], "B": [1.0, 1.0, 1.0], "C": [1.0, 0.0]}, "B has shape 3"),
    ({"A": [[-1.0, 0.0, 0.0], [0.0, -2.0, 0.0]], "B": [1.0, 1.0], "C": [1.0, 0.0]}, "square"),
    ({"A": [[-1.0]], "B": [1.0], "C": [1.0], "D": [[1.0, 2.0]]}, "D has shape 1x2"),
    ({"A": [[-1.0]], "B": [1.0], "C": [float("nan")]}, "C must be finite"),
    ({"num": [1.0], "den": [1.0, 1.0], "A": [[-1.0]], "B": [1.0], "C": [1.0]}, "not several"),
    ({}, "needs num/den"),
])
def test_bad_specs_give_one_line_reasons(spec, words):
    with pytest.raises(ValueError) as ei:
        build_block({"type": "linear", **spec}, FS)
    assert words in str(ei.value) and "\n" not in str(ei.value)
    # through the model file: a ModelFileError naming the file, the block and its name
    m = _model({"type": "amplifier", "num": [EQ8[0]], "den": [1.0, EQ8[1], EQ8[2]]},
               {"type": "linear", "name": "G_load", **spec}, MPI)
    with pytest.raises(ModelFileError) as ei:
        check_model(m, "stage.yaml")
    msg = str(ei.value)
    assert msg.startswith("stage.yaml: block 1 (linear): 'G_load': ") and words in msg and "\n" not in msg
    # the amplifier and pea_dynamics kinds give the same reasons
    with pytest.raises(ModelFileError, match=r"block 0 \(pea_dynamics\)"):
        check_model(_model({"type": "pea_dynamics", **spec}), "stage.yaml")


def test_registry_and_old_form_errors():
    assert {"linear", "amplifier", "pea_dynamics"} <= set(BLOCK_TYPES)
    assert issubclass(BLOCK_TYPES["amplifier"], Linear) and issubclass(BLOCK_TYPES["pea_dynamics"], Linear)
    with pytest.raises(ValueError, match="damping must be > 0"):
        build_block({"type": "pea_dynamics", "gain": 1.0, "natural_freq_hz": 100.0, "damping": -0.1}, FS)
    with pytest.raises(ValueError, match="input_limits_v"):
        build_block({"type": "amplifier", "num": [1.0], "den": [1.0, 1.0], "input_limits_v": [3, 1]}, FS)
    with pytest.raises(ValueError, match="no zeros"):
        SecondOrder.from_dict({"num": [1.0, 2.0], "den": [1.0, 1.0, 1.0]})


# --- the batch path -----------------------------------------------------------------------------------
def _commands(n, B, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    u = np.stack([5 + 4.8 * np.sin(2 * np.pi * f * t) for f in np.linspace(80.0, 900.0, B)], axis=1)
    u += 0.8 * rng.standard_normal((n, B))                   # leaves 0..10 V now and then (clamped)
    u[rng.integers(0, n, 6), rng.integers(0, B, 6)] = np.nan  # held per row
    return u


def _scalar_rows(make, us):
    out = []
    for b, mk in enumerate(make):
        p = mk()
        p.initial_output()
        out.append(np.array([p.step(u) for u in us[:, b]]))
    return np.stack(out, axis=1)            # (n, B, 2)


def test_batch_plant_equals_scalar_plants_seed000():
    """(It replaced batch_engine's own copy of the plant, which it matched the same way before that went.)"""
    temps = [25.0, 50.0, 25.0, 50.0]
    seeds = [-1, -1, 7, 12]

    def mk(Tc, sd):
        return lambda: make_plant({"model": "stage_seed000.yaml", "sample_rate_hz": FS, "temperature_c": Tc,
                                   "seed": sd})
    makers = [mk(Tc, sd) for Tc, sd in zip(temps, seeds)]
    n = 1500
    us = _commands(n, len(makers), 11)
    plants = [m() for m in makers]
    for p in plants:
        p.initial_output()                  # as GraphCores does
    bat = Plant.batch(plants, n)
    assert isinstance(bat, PlantBatch)
    d0, U0 = bat.initial_output()
    np.testing.assert_array_equal(d0, [p.initial_output()[0] for p in plants])
    ref = _scalar_rows(makers, us)
    bare = []
    for m in makers:                        # the stage without its sensor: v_true
        q = m()
        q.model["blocks"] = [b for b in q.model["blocks"] if b["type"] != "sensor"]
        bare.append(Plant(q.model, sample_rate_hz=FS, seed=q.seed))
    worst = 0.0
    for k in range(n):
        db, Ub = bat.step(us[k])
        worst = max(worst, np.max(np.abs(db - ref[k, :, 0])), np.max(np.abs(Ub - ref[k, :, 1])))
        vt = np.array([q.step(u)[0] for q, u in zip(bare, us[k])])
        worst = max(worst, np.max(np.abs(bat.v_true - vt)))
    assert worst <= 1e-9, worst
    assert bat.k == n
    # rows differ where they should: temperature (mpi weights) and noise seed
    assert np.max(np.abs(ref[:, 0, 0] - ref[:, 2, 0])) > 1e-3
    # the plants themselves were not advanced by the batch
    assert all(p.k == 0 for p in plants)


def test_batch_plant_with_effects_and_a_later_linear_run():
    base = seed000_model()
    blocks = base["blocks"]
    g = _g4()

    def model(Tc, fz, f1):
        m = copy.deepcopy(base)
        b = m["blocks"]
        b[2]["temperature_c"] = Tc
        num, den = seed002_like()
        w1 = 2 * np.pi * f1
        den = np.polymul(so_poly(w1, 0.60), so_poly(2 * np.pi * 2234.0, 0.12))
        num = 0.894 * den[-1] * np.array([1.0 / (2 * np.pi * fz), 1.0])     # per-row zero and pole
        gg = dict(g, num=num.tolist(), den=den.tolist())
        m["blocks"] = (b[:2] + [{"type": "slew_rate_limit", "max_rate_v_per_s": 2.0e5}]
                       + [b[2], {"type": "time_delay", "delay_s": 2.3 / FS}, gg] + b[3:])
        return m
    assert blocks[-1]["type"] == "sensor"
    rows = [(25.0, 3000.0, 818.0, 1), (50.0, 3000.0, 818.0, 1), (35.0, 4500.0, 818.0, 9), (25.0, 3000.0, 900.0, 2)]
    makers = [(lambda Tc=Tc, fz=fz, f1=f1, sd=sd: Plant(model(Tc, fz, f1), sample_rate_hz=FS, seed=sd))
              for Tc, fz, f1, sd in rows]
    n = 1200
    us = _commands(n, len(rows), 12)
    plants = [m() for m in makers]
    assert [type(s).__name__ for s in plants[0].stages] == [
        "LinearRun", "SlewRateLimit", "MPIHysteresis", "TimeDelay", "LinearRun", "Creep", "Sensor"]
    with pytest.warns(BatchFallbackWarning) as rec:
        bat = Plant.batch(plants)           # the plants get their initial_output here
    names = sorted(str(w.message).split("'")[1] for w in rec if issubclass(w.category, BatchFallbackWarning))
    assert names == ["slew_rate_limit", "time_delay"]            # once per block without a batch path
    ref = _scalar_rows(makers, us)
    out = np.array([bat.step(u) for u in us])          # (n, 2, B)
    np.testing.assert_allclose(out[:, 0, :], ref[:, :, 0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(out[:, 1, :], ref[:, :, 1], rtol=0, atol=1e-9)
    assert bat.stages[0].shared and not bat.stages[4].shared         # per-row matrices of the later run
    assert not bat.stages[4].shared_out


def test_batch_continues_from_the_plants_state_and_checks_structure():
    makers = [lambda: make_plant({"model": "stage_seed000.yaml", "sample_rate_hz": FS, "temperature_c": 30.0,
                                  "seed": 3}),
              lambda: make_plant({"model": "stage_seed000.yaml", "sample_rate_hz": FS, "temperature_c": 45.0,
                                  "seed": -1})]
    n0, n = 4500, 600                       # past the scalar sensor's first 4096-normal chunk
    us = _commands(n0 + n, 2, 13)
    plants = [m() for m in makers]
    for b, p in enumerate(plants):
        for u in us[:n0, b]:
            p.step(u)
    bat = Plant.batch(plants, n)
    got = np.array([bat.step(u)[0] for u in us[n0:]])
    for b, p in enumerate(plants):
        want = np.array([p.step(u)[0] for u in us[n0:, b]])
        np.testing.assert_allclose(got[:, b], want, rtol=0, atol=1e-9)
    other = Plant(_model(MPI, _g4()), sample_rate_hz=FS)
    with pytest.raises(ValueError, match="different structure"):
        Plant.batch([plants[0], other])
    with pytest.raises(ValueError, match="shape"):
        bat.step(np.zeros(3))
