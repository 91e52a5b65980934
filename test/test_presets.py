"""The seed-000 presets: derivation vs committed config files, physical targets, Plant and blocks."""
import copy
import inspect
import math

import numpy as np
import pytest
import scipy.optimize

from piezo_control.tools.identification import mpi_fit
from piezo_control.core.modelfile import find_block, load_model
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI
from piezo_control.tools import presets
from piezo_control.core.blocks import MPIHysteresis, build_block
from piezo_control.core.plant import Plant

K2 = 5.7042e14 / 5.8060e14
FS = 25000.0


@pytest.fixture(scope="module")
def derived():
    """presets.derive(), watching the inverse's fit: its record (fit_mpi's x, y), the settings and the
    outcome of the least_squares call inside fit_mpi."""
    fit = {}
    real_fit, real_lsq = presets.fit_mpi, mpi_fit.least_squares

    def fit_mpi(x, y, **kw):
        fit.update(x=np.asarray(x, float), y=np.asarray(y, float), kw=kw)
        return real_fit(x, y, **kw)

    def least_squares(fun, x0, **kw):
        res = real_lsq(fun, x0, **kw)
        fit.update(lsq_kw=kw, status=res.status, cost=res.cost, nfev=res.nfev)
        return res

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(presets, "fit_mpi", fit_mpi)
        mp.setattr(mpi_fit, "least_squares", least_squares)
        nominal, stage = presets.derive()
    assert "cost" in fit, "the inverse is no longer fitted by least_squares in fit_mpi: revisit the tolerance below"
    return nominal, stage, fit


@pytest.fixture(scope="module")
def nominal():
    return load_model("config/model_seed000_nominal.yaml")


@pytest.fixture(scope="module")
def stage():
    return load_model("config/stage_seed000.yaml")


def _mpi(d):
    return MPIParams(list(d["thresholds"]), list(d["weights"]), dict(d["poly"]))


def assert_close_tree(a, b, path="", rel=1e-9):
    if isinstance(a, dict):
        assert isinstance(b, dict), path
        assert set(map(str, a)) == set(map(str, b)), f"{path}: keys {sorted(map(str, a))} vs {sorted(map(str, b))}"
        bb = {str(k): v for k, v in b.items()}
        for k, v in a.items():
            assert_close_tree(v, bb[str(k)], f"{path}.{k}", rel)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close_tree(x, y, f"{path}[{i}]", rel)
    elif isinstance(a, (int, float)) and not isinstance(a, bool):
        assert float(b) == pytest.approx(float(a), rel=rel, abs=1e-300), path
    else:
        assert a == b, path


def test_derive_reproduces_committed_configs(derived, nominal, stage):
    """Everything but the inverse's fitted weights and polynomial is closed form, seeded draws and
    rounding to the printed digits: the same on any machine (rel 1e-9 is far below the last printed
    digit).  The fitted part is an optimizer's output: see the next test."""
    nom_d, stage_d, _ = derived
    assert_close_tree(nom_d["blocks"], nominal["blocks"], "nominal.blocks")
    assert_close_tree(stage_d["blocks"], stage["blocks"], "stage.blocks")
    assert_close_tree(nom_d["limits"], nominal["limits"], "nominal.limits")
    assert set(nom_d["inverse"]) == set(nominal["inverse"]) == {"thresholds", "weights", "poly"}
    assert_close_tree(nom_d["inverse"]["thresholds"], nominal["inverse"]["thresholds"], "nominal.inverse.thresholds")
    assert set(map(int, nom_d["inverse"]["poly"])) == set(map(int, nominal["inverse"]["poly"])) == {1, 3, 5}
    assert nom_d["inverse"]["poly"][1] == float(nominal["inverse"]["poly"][1]) == 1.0      # fixed, not fitted
    assert len(nom_d["inverse"]["weights"]) == len(nominal["inverse"]["weights"])
    assert nom_d["sample_rate_hz"] == nominal["sample_rate_hz"] == FS


def _inverse_jacobian(p: MPIParams, x):
    """d(output)/d(w_0..w_n-1, c_3, c_5) of the modified PI p on the input x, in the model file's units."""
    H = mpi_fit.operator_matrix(x, p.thresholds)
    s = H @ np.asarray(p.weights)
    slope = sum(j * c * s ** (j - 1) for j, c in p.poly.items())
    return np.column_stack([H * slope[:, None]] + [s**j for j in sorted(p.poly) if j != 1])


def _fitted(p: MPIParams):
    return np.array([*p.weights, *(p.poly[j] for j in sorted(p.poly) if j != 1)], float)


def test_derived_inverse_equals_committed_to_the_fit_tolerance(derived, nominal):
    """The committed inverse is the source of truth; a re-derivation on another machine (other CPU,
    other BLAS) lands elsewhere inside the optimizer's tolerance, and must agree to that, not further.

    Tolerance: fit_mpi's least_squares stops on its ftol test once a step lowers the cost F = 1/2 |r|^2
    by less than ftol F.  Near the minimum F(p* + dp) - F* = 1/2 |J dp|^2 (J: the Jacobian of the
    inverse's output), so a stopped fit lies in |J dp|^2 <= 2 ftol F around the optimum p*, where a
    fitted value p_j moves at most sqrt(2 ftol F [(J^T J)^-1]_jj) and the output by at most
    sqrt(2 ftol F / N) RMS.  Two stopped fits (committed on one machine, derived on this one) are at
    most twice that apart, plus the file's rounding (weights to 1e-8, polynomial to 9 digits).  With
    ftol 1e-8 (least_squares' default, which fit_mpi keeps) and this problem's F = 37.1 V^2, N = 6000,
    cond(J) ~ 1e3, that is 1e-4 on the small weights and 2e-5 V RMS on the output, against a fit RMSE
    of 0.111 V.  Measured: 20 fits from starts perturbed by 1e-3 spread over <= 2 % of that band, and
    the committed file differs from this machine's derivation by <= 0.6 % of it (w_8: 5.6e-7 of 1e-4);
    the old rel 1e-9 sat far inside the optimizer's own scatter (w_0: 1.1e-7, another CPU's 1e-8)."""
    nom_d, _, fit = derived
    assert fit["status"] >= 1, fit                   # stopped by ftol/xtol/gtol, not by max_nfev (status 0)
    ftol = fit["lsq_kw"].get("ftol", inspect.signature(scipy.optimize.least_squares).parameters["ftol"].default)
    com, der = _mpi(nominal["inverse"]), _mpi(nom_d["inverse"])
    x, y = fit["x"], fit["y"]
    J = _inverse_jacobian(com, x)
    F, N = fit["cost"], len(y)
    col = np.linalg.norm(J, axis=0)                 # column scaling: w ~ 10, c_5 ~ 1e-11
    Jn = J / col
    cov_diag = np.diag(np.linalg.inv(Jn.T @ Jn)) / col**2
    radius = 2 * np.sqrt(2 * ftol * F)              # two stopped fits, each within sqrt(2 ftol F) of p*
    rounding = np.array([5e-9] * len(com.weights) + [5e-9 * abs(com.poly[j]) for j in sorted(com.poly) if j != 1])
    tol = radius * np.sqrt(cov_diag) + 2 * rounding
    pc, pd = _fitted(com), _fitted(der)
    names = [f"weights[{i}]" for i in range(len(com.weights))] + [f"poly[{j}]" for j in sorted(com.poly) if j != 1]
    for name, a, b, t in zip(names, pc, pd, tol):
        assert abs(a - b) <= t, f"nominal.inverse.{name}: derived {b!r}, committed {a!r}, fit tolerance {t:.2e}"
    # the inverse as a function on its record (what the feed-forward uses): the band in output terms
    out_tol = radius / np.sqrt(N) + 2 * np.sqrt(np.mean((np.abs(J) @ rounding) ** 2))
    rms = float(np.sqrt(np.mean((ModifiedPI(der).run(x) - ModifiedPI(com).run(x)) ** 2)))
    assert rms <= out_tol, (rms, out_tol)


def _virgin_peak(params, u_max=150.0, n=3000):
    return float(ModifiedPI(params).run(np.linspace(0.0, u_max * K2, n))[-1])


def test_nominal_mpi_stroke_at_150V(nominal):
    p = _mpi(find_block(nominal, "mpi"))
    assert _virgin_peak(p) == pytest.approx(17.4, abs=0.05)
    # closed form of the virgin curve: h_i = max(W - r_i, 0) at W = 150 k2
    W = 150.0 * K2
    x = sum(w * max(W - r, 0.0) for w, r in zip(p.weights, p.thresholds))
    assert sum(c * x**j for j, c in p.poly.items()) == pytest.approx(17.4, abs=0.05)


def _major_loop_width(params):
    Wm = 150.0 * K2
    up = np.linspace(0.0, Wm, 1501)
    cyc = np.concatenate([up, up[::-1][1:]])
    m = ModifiedPI(params)
    m.run(np.tile(cyc, 2))
    y_up = m.run(up)
    y_dn = m.run(up[::-1])[::-1]
    gap = np.max(y_dn - y_up)
    return gap / (max(y_up.max(), y_dn.max()) - min(y_up.min(), y_dn.min())), y_up, y_dn


def test_nominal_major_loop_width(nominal):
    width, y_up, y_dn = _major_loop_width(_mpi(find_block(nominal, "mpi")))
    assert 0.12 <= width <= 0.15
    assert np.all(y_dn[1:-1] > y_up[1:-1])             # counter-clockwise loop


def test_nominal_inverse_tracks_forward(nominal):
    fwd = ModifiedPI(_mpi(find_block(nominal, "mpi")))
    inv = ModifiedPI(_mpi(nominal["inverse"]))
    t = np.arange(int(0.03 * FS)) / FS
    yd = 4.5 * np.sin(2 * np.pi * 100.0 * t - np.pi / 2) + 4.5 + 1.5
    d = fwd.run(inv.run(yd))
    rmse = float(np.sqrt(np.mean((d - yd) ** 2)))
    assert rmse < 0.03
    # without the inverse (a linear scaling by the stroke) the error is far larger
    d_lin = ModifiedPI(_mpi(find_block(nominal, "mpi"))).run(yd * (150.0 * K2 / 17.4))
    assert np.sqrt(np.mean((d_lin - yd) ** 2)) > 10 * rmse


def test_stage_differs_from_nominal(nominal, stage):
    amp_s = SecondOrder.from_dict(find_block(stage, "amplifier"))
    amp_n = SecondOrder.from_dict(find_block(nominal, "amplifier"))
    assert amp_s.gain == pytest.approx(15.0, rel=1e-12)
    assert amp_n.gain == pytest.approx(2.0078e14 / 1.3445e13, rel=1e-12)
    assert amp_s.natural_freq_rad_s == pytest.approx(amp_n.natural_freq_rad_s, rel=1e-12)
    types_s = [b["type"] for b in stage["blocks"]]
    types_n = [b["type"] for b in nominal["blocks"]]
    assert "creep" in types_s and "sensor" in types_s
    assert "creep" not in types_n and "sensor" not in types_n
    assert find_block(stage, "mpi")["weights"] != find_block(nominal, "mpi")["weights"]
    assert "inverse" not in stage


# --- Plant ------------------------------------------------------------------------------------

def _noise_free(stage):
    m = copy.deepcopy(stage)
    find_block(m, "sensor")["noise_std_um"] = 0.0
    return m


def _commands(n=600, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    return np.clip(5 + 4 * np.sin(2 * np.pi * 200 * t) + 0.3 * rng.standard_normal(n), 0, 10)


def test_plant_step_equals_run_noise_free(stage):
    m = _noise_free(stage)
    us = _commands()
    a, b = Plant(m), Plant(m)
    assert a.initial_output() == (0.0, 0.0)
    out = np.array([a.step(u) for u in us])
    d_run, U_run = b.run(us)
    np.testing.assert_allclose(out[:, 0], d_run, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out[:, 1], U_run, rtol=1e-9, atol=1e-9)
    # U is the amplifier output, at most 15 * 10 V; d reaches a sizeable part of the 17.4 µm stroke
    assert 0 <= U_run.min() and U_run.max() <= 150.0 + 1e-6
    assert d_run.max() > 8.0


def test_plant_noise_is_seeded(stage):
    us = _commands(300)
    d1, _ = Plant(stage, seed=11).run(us)
    d2, _ = Plant(stage, seed=11).run(us)
    d3, _ = Plant(stage, seed=12).run(us)
    np.testing.assert_array_equal(d1, d2)
    assert np.max(np.abs(d1 - d3)) > 1e-3
    # the noise has the configured size: compare with the noise-free plant
    d0, _ = Plant(_noise_free(stage)).run(us)
    assert np.std(d1 - d0) == pytest.approx(0.004, rel=0.25)


def test_plant_nan_command_holds_last_and_stays_finite(stage):
    m = _noise_free(stage)
    a, b = Plant(m), Plant(m)
    for u in _commands(100):
        a.step(u)
        b.step(u)
    last = float(_commands(100)[-1])
    for _ in range(20):
        da, Ua = a.step(float("nan"))
        db, Ub = b.step(last)
        assert math.isfinite(da) and math.isfinite(Ua)
        assert da == pytest.approx(db, abs=1e-12) and Ua == pytest.approx(Ub, abs=1e-12)


def test_plant_run_nan_command_does_not_propagate(stage):
    us = _commands(100)
    us[50] = np.nan
    d, U = Plant(_noise_free(stage)).run(us)
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(U))


def test_plant_clamps_commands_to_amplifier_input(stage):
    m = _noise_free(stage)
    for wild, limit in [(25.0, 10.0), (-5.0, 0.0), (1e9, 10.0)]:
        a, b = Plant(m), Plant(m)
        assert (a.u_min, a.u_max) == (0.0, 10.0)
        for _ in range(50):
            assert a.step(wild) == b.step(limit)
        np.testing.assert_array_equal(Plant(m).run(np.full(50, wild))[0], Plant(m).run(np.full(50, limit))[0])


# --- MPI block temperature ----------------------------------------------------------------------

def test_mpi_temperature_dependence(stage):
    spec = find_block(stage, "mpi")
    gtc, wtc = spec["gain_tc_per_k"], spec["width_tc_per_k"]
    W = np.linspace(0.0, 150.0 * K2, 2000)

    def stroke(temp, **over):
        s = {**copy.deepcopy(spec), "temperature_c": temp, **over}
        return float(build_block(s, FS).run(W)[-1])

    s25, s50 = stroke(25.0), stroke(50.0)
    assert s50 > s25
    # gain only (width coefficient off): exactly 1 + gain_tc * 25
    assert stroke(50.0, width_tc_per_k=0.0) / stroke(25.0, width_tc_per_k=0.0) == pytest.approx(1 + gtc * 25, rel=1e-12)
    # full model, closed form from the block's spec: hysteretic weights x (1 + width_tc 25), r = 0 weight
    # takes the difference, polynomial x (1 + gain_tc 25), virgin curve at the top of W
    r = np.asarray(spec["thresholds"])
    w = np.asarray(spec["weights"])
    w50 = np.where(r > 0, w * (1 + wtc * 25), w)
    w50[r == 0] += w.sum() - w50.sum()
    x = float(np.sum(w50 * np.maximum(W[-1] - r, 0)))
    expected = (1 + gtc * 25) * sum(c * x**j for j, c in {int(k): v for k, v in spec["poly"].items()}.items())
    assert s50 == pytest.approx(expected, rel=1e-9)
    # the gain term alone gives + gain_tc * 25 = 5 %; the wider hysteresis (weight moved from r = 0 to r > 0
    # at constant total weight) lowers the virgin-curve end x = W sum w - sum w r, so the net gain is smaller
    x25 = float(np.sum(w * np.maximum(W[-1] - r, 0)))
    assert x < x25
    assert 0 < s50 / s25 - 1 < gtc * 25
    assert s50 / s25 - 1 == pytest.approx(expected / stroke(25.0) - 1, rel=1e-9)


def test_mpi_block_rejects_bad_temperature(stage):
    spec = {**find_block(stage, "mpi"), "temperature_c": 500.0}
    with pytest.raises(ValueError, match="temperature_c must be <= 150"):
        MPIHysteresis(spec, FS)


def test_plant_step_equals_run_with_noise_in_any_mix(stage):
    """The per-sample path draws sensor noise ahead in chunks; the stream must stay the run() stream,
    also when step() and run() alternate (the chunk boundary of 4096 samples is crossed)."""
    us = _commands(9000)
    d_run, _ = Plant(stage, seed=5).run(us)
    p = Plant(stage, seed=5)
    mixed = [p.step(u)[0] for u in us[:5000]]
    mixed += list(p.run(us[5000:7000])[0])
    mixed += [p.step(u)[0] for u in us[7000:]]
    np.testing.assert_allclose(mixed, d_run, rtol=0, atol=1e-12)


def test_plant_hold_equals_repeated_steps(stage):
    """Plant.hold (the wall-clock tick: closed-form linear part) equals n step() calls, NaN held."""
    a, b = Plant(stage, sample_rate_hz=12500), Plant(stage, sample_rate_hz=12500)
    rng = np.random.default_rng(4)
    for u in np.concatenate([rng.uniform(-1, 11, 150), [np.nan, 3.0]]):
        n = int(rng.integers(1, 30))
        for _ in range(n):
            d1, U1 = a.step(u)
        d2, U2 = b.hold(u, n)
        assert abs(d1 - d2) < 1e-9 and abs(U1 - U2) < 1e-9
    assert a.k == b.k
    with pytest.raises(ValueError):
        b.hold(1.0, 0)
