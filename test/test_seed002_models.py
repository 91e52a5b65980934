"""Seed 002's model parts (issue 15, in progress): the stop operator (Eqs. 6-8), the LS-SVM's KKT solution
(Eq. 16) against an independent dense solve, and the particle swarm (Eq. 20) on known functions."""
import math

import numpy as np
import pytest

from piezo_control.core.models.preisach_lssvm import (LSSVM, PreisachLSSVM, StopOperators, features, rbf_kernel,
                                                      stop_thresholds)
from piezo_control.core.models.prandtl_ishlinskii import play_step
from piezo_control.tools.identification.lssvm_fit import fit_lssvm, pso


def test_thresholds_spread_over_the_input_range_as_eq6_must_read():
    r = stop_thresholds(55, 6.0)
    assert r.size == 55 and r[0] == pytest.approx(6.0 / 56) and r[-1] == pytest.approx(55 * 6.0 / 56)
    with pytest.raises(ValueError, match=">= 1"):
        stop_thresholds(0, 6.0)
    with pytest.raises(ValueError, match="> 0"):
        stop_thresholds(5, 0.0)


def test_the_stop_operator_is_the_input_minus_the_play_operator():
    """E_r[x] = x - F_r[x] for stop and play operators started together (z(0) = E_r[x(0)], the play's
    h(0) = x(0) - z(0)): the play written apart, in prandtl_ishlinskii.play_step."""
    rng = np.random.default_rng(1)
    t = np.arange(3000) / 500.0
    x = 3 + 3 * np.sin(2 * np.pi * 0.7 * t) * np.exp(-0.2 * t) + 0.3 * rng.standard_normal(t.size).cumsum() / 30
    r = stop_thresholds(12, 6.0)
    z = StopOperators(r).run(x)
    h = (x[0] - np.clip(x[0], -r, r))[None, :]
    for k, xk in enumerate(x):
        if k:
            h = play_step(np.array([xk]), r, h)
        np.testing.assert_allclose(z[k], xk - h[0], atol=1e-12)
    assert np.all(np.abs(z) <= r + 1e-15)
    # from rest: a rise then a fall by 2 r saturates at +r, then moves back by the fall
    op = StopOperators([0.5])
    assert [float(op.step(v)[0]) for v in (0.0, 0.3, 2.0, 1.8, 0.0)] == pytest.approx([0.0, 0.3, 0.5, 0.3, -0.5])


def test_lssvm_solves_eq16_as_an_independent_dense_solve_does():
    """Eq. 16 by scipy's symmetric solve against the closed form through (Ω + I/C)⁻¹ with numpy's
    general solver: b = 1ᵀA⁻¹y / 1ᵀA⁻¹1, α = A⁻¹(y - b 1); they agree to the conditioning's precision,
    Σα = 0 (Eq. 14), and the fit interpolates as C grows."""
    rng = np.random.default_rng(2)
    Z = rng.uniform(-2, 2, (80, 3))
    y = np.sin(Z[:, 0]) + 0.5 * Z[:, 1] ** 2 - Z[:, 2] + 0.01 * rng.standard_normal(80)
    C, s2 = 50.0, 1.7
    m = fit_lssvm(Z, y, C, s2)
    A = np.exp(-((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1) / s2) + np.eye(80) / C
    Ai_1 = np.linalg.solve(A, np.ones(80))
    b = Ai_1 @ y / Ai_1.sum()
    alpha = np.linalg.solve(A, y - b)
    cond = np.linalg.cond(A)
    assert m.b == pytest.approx(b, abs=1e-12 * cond)
    np.testing.assert_allclose(m.alpha, alpha, atol=1e-12 * cond * np.abs(alpha).max())
    assert abs(m.alpha.sum()) < 1e-9 * np.abs(m.alpha).sum()
    # Eq. 13: α_k = C e_k, the training residual
    np.testing.assert_allclose(y - m.predict(Z), m.alpha / C, atol=1e-9)
    assert np.sqrt(np.mean((fit_lssvm(Z, y, 1e6, s2).predict(Z) - y) ** 2)) < 1e-3
    with pytest.raises(ValueError, match="C must be finite and > 0"):
        fit_lssvm(Z, y, 0.0, s2)
    with pytest.raises(ValueError, match="as many targets"):
        fit_lssvm(Z, y[:-1], C, s2)


def test_the_centred_rate_is_the_derivative_without_the_backward_differences_lag():
    """rate(centred=True) at 50 Hz on a 5 Hz sine: within 0.6 % of the derivative's amplitude and in phase;
    the backward difference lags half a sample (18 degrees) — what made a 50 Hz fit misread at 20 kHz."""
    from piezo_control.core.models.preisach_lssvm import rate
    fs, f = 50.0, 5.0
    t = np.arange(200) / fs
    x = np.sin(2 * np.pi * f * t)
    true = 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    c = rate(x, fs, centred=True)
    assert np.max(np.abs(c[2:-2] - true[2:-2])) < 0.006 * 2 * np.pi * f
    b = rate(x, fs)
    assert np.max(np.abs(b[1:] - true[1:])) > 0.25 * 2 * np.pi * f
    np.testing.assert_allclose(rate(x[:4], fs, centred=True), rate(x[:4], fs))       # too short: backward


def test_the_kernel_is_the_squared_distance_rbf():
    a, b = np.array([[0.0, 0.0]]), np.array([[3.0, 4.0]])
    assert rbf_kernel(a, b, 2.0)[0, 0] == pytest.approx(math.exp(-25.0 / 2.0))


def test_pso_finds_the_minimum_of_known_functions_and_is_seeded():
    """Eq. 20 with Table 1's settings: a shifted sphere to 1e-6 and Rosenbrock's valley to 1e-2; the same
    seed gives the same swarm."""
    sphere = lambda P: np.sum((P - np.array([1.5, -2.0])) ** 2, axis=1)            # noqa: E731
    x, fx, rep = pso(sphere, [(-5, 5), (-5, 5)], seed=3)
    np.testing.assert_allclose(x, [1.5, -2.0], atol=1e-3)
    assert fx < 1e-6 and rep["nfev"] == 30 * 101
    assert all(a >= b for a, b in zip(rep["history"], rep["history"][1:]))       # g_best never worsens
    rosen = lambda P: (1 - P[:, 0]) ** 2 + 100 * (P[:, 1] - P[:, 0] ** 2) ** 2     # noqa: E731
    x, fx, _ = pso(rosen, [(-2, 2), (-1, 3)], iterations=300, seed=0)
    assert fx < 1e-2 and np.allclose(x, [1.0, 1.0], atol=0.1)
    again = pso(sphere, [(-5, 5), (-5, 5)], seed=3)
    np.testing.assert_array_equal(again[0], pso(sphere, [(-5, 5), (-5, 5)], seed=3)[0])
    with pytest.raises(ValueError, match="lo < hi"):
        pso(sphere, [(1, 1)])


def test_the_preisach_lssvm_model_steps_as_it_runs():
    """The stop outputs and the input's rate as features: step() one sample at a time equals run()."""
    rng = np.random.default_rng(4)
    t = np.arange(400) / 50.0
    x = 3 - 3 * np.cos(2 * np.pi * 0.5 * t)
    r = stop_thresholds(8, 6.0)
    scale = np.r_[np.ones(8), 0.1]
    Z = features(StopOperators(r).run(x), x, 50.0, scale)
    y = 0.8 * x + 0.2 * Z[:, 3] + 0.01 * rng.standard_normal(x.size)
    model = PreisachLSSVM(r, fit_lssvm(Z, y, 100.0, 3.0), scale, 50.0)
    a = model.run(x)
    b = np.array([model.step(v) for v in (model.reset() or x)])
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert np.sqrt(np.mean((a - y) ** 2)) < 0.05
    # run() carries on from the present state, as step() does
    model.reset()
    c = np.r_[model.run(x[:137]), [model.step(v) for v in x[137:250]], model.run(x[250:])]
    np.testing.assert_allclose(c, a, atol=1e-12)
    # a jump (a rate ten times the training's) is read at the training's largest rate, not far from every
    # support vector (where an RBF gives its bias), in step() and run() alike
    model.reset()
    jump = [model.step(v) for v in (3.0, 5.0)][1]
    z = StopOperators(r).run([3.0, 5.0])[-1]
    want = model.lssvm.predict(np.r_[z * scale[:-1], model.rate_max][None, :])[0]
    assert model.rate_max == pytest.approx(np.abs(Z[:, -1]).max()) and jump == pytest.approx(want, abs=1e-12)
    model.reset()
    assert model.run([3.0, 5.0])[1] == pytest.approx(want, abs=1e-12)
    with pytest.raises(ValueError, match="features"):
        PreisachLSSVM(r[:-1], model.lssvm, scale[1:], 50.0)
    with pytest.raises(ValueError, match="support vectors but"):
        LSSVM(np.zeros((3, 2)), np.zeros(2), 0.0, 1.0).validate()


def test_the_2dof_hinf_synthesis_reaches_the_papers_gamma_and_table3():
    """Eq. 25's generalised plant through hinfsyn: γ within 2 % of the paper's 0.984; Eq. 26's T_l formed
    from the loop functions (S_o, S_i, K1, K2: the paper's positive-feedback convention) has the closed
    loop's H∞ norm, which is γ (to the grid's resolution, never above it); every Table 3 constraint holds."""
    from piezo_control.tools import synthesis as H
    res = H.synthesise()
    assert res["gamma"] == pytest.approx(H.PAPER_GAMMA, rel=0.02)
    assert res["order"] == 6                      # G (4) + W_e (1) + W_u (1)
    f = np.logspace(0, 5, 3000)
    L = H.loop_functions(res, f)
    we, wu = L["We"], L["Wu"]
    sv = []
    for i in range(f.size):
        Tl = np.array([[we[i] * (L["T"][i] - 1.0), we[i] * L["So"][i]],
                       [wu[i] * L["SiK1"][i], wu[i] * L["K2So"][i]]])                # Eq. 26
        sv.append(np.linalg.svd(Tl, compute_uv=False)[0])
    peak = max(sv)
    assert peak <= res["gamma"] * (1 + 1e-6) and peak > 0.97 * res["gamma"]
    cl = np.max([np.linalg.svd(np.squeeze(res["closed_loop"](2j * np.pi * fi)), compute_uv=False)[0] for fi in f[::10]])
    assert cl == pytest.approx(peak, rel=2e-2)
    c = H.constraints(res)
    assert all(c["holds"].values()), c
    # y_d and d enter Eq. 25 only through W_e (d - y_d): the optimum is the error feedback, K1 = -K2
    np.testing.assert_allclose(L["K1"], -L["K2"], rtol=1e-9)
    assert c["So_low_db"] < -23.0 and c["So_peak_db"] < 6.0


@pytest.fixture(scope="module")
def hinf_file(tmp_path_factory):
    from piezo_control.tools import synthesis as H
    p = tmp_path_factory.mktemp("k") / "k.yaml"
    assert H.main(["hinf", "--fs", "20000", "--out", str(p)]) == 0
    return p


def test_the_tustin_controller_is_the_continuous_one_at_the_warped_frequency(hinf_file):
    import control as ct
    from piezo_control.core.laws.state_space import load_controller_file
    from piezo_control.tools import synthesis as H
    k = load_controller_file(hinf_file, 20000.0)
    cont = H.synthesise()["K"]
    fs = 20000.0
    for f in (1.0, 100.0, 1000.0, 2200.0, 5000.0):
        z = np.exp(2j * np.pi * f / fs)
        hd = k["C"] @ np.linalg.solve(z * np.eye(k["order"]) - k["A"], k["B"]) + k["D"]
        fw = fs / np.pi * np.tan(np.pi * f / fs)                    # Tustin's warping
        hc = np.squeeze(cont(2j * np.pi * fw))
        np.testing.assert_allclose(hd, hc, rtol=1e-7, atol=1e-9 * np.abs(hc).max())
    assert isinstance(ct.ss(cont), ct.StateSpace)


def test_a_controller_file_that_cannot_run_is_refused_with_the_reason(hinf_file, tmp_path):
    import yaml
    from piezo_control.core.laws.state_space import ControllerFileError, load_controller_file
    doc = yaml.safe_load(hinf_file.read_text())
    with pytest.raises(ControllerFileError, match="discretised at 20000 Hz, but the loop runs at 25000 Hz"):
        load_controller_file(hinf_file, 25000.0)
    cases = [({"format": "x"}, "not a piezo-controller/1 file"), ({"type": "pid"}, "is not hinf_2dof"),
             ({"B": doc["B"][:-1]}, "dimensions"), ({"A": [[1.5] + r[1:] for r in doc["A"]]}, "not stable"),
             ({"D": [[float("nan"), 0.0]]}, "finite"), ({"C": None}, "")]
    for i, (change, msg) in enumerate(cases):
        bad = dict(doc, **change)
        if change.get("C", 1) is None:
            del bad["C"]
            msg = "missing C"
        p = tmp_path / f"bad{i}.yaml"
        p.write_text(yaml.safe_dump(bad))
        with pytest.raises(ControllerFileError, match=msg):
            load_controller_file(p, 20000.0)
    (tmp_path / "nope.yaml").write_text(": : :")
    with pytest.raises(ControllerFileError, match="not YAML"):
        load_controller_file(tmp_path / "nope.yaml", 20000.0)


def test_hinf_2dof_in_the_loop_gives_the_synthesised_closed_loop(hinf_file):
    """The registered law on G of Eq. 1 (ZOH at 20 kHz, written apart from the law): a 1 µm step of y_d
    gives T = S_o G K1's step response (continuous, from python-control) to 2 % of the step, and the
    state update is undone by unwind (anti-windup)."""
    import control as ct
    from scipy import signal as sg
    from piezo_control.core.laws import CONTROLLERS
    from piezo_control.tools import synthesis as H
    fs = 20000.0
    law = CONTROLLERS.get("hinf_2dof")({"controller_file": str(hinf_file)}, fs)
    A, B, C, D = sg.tf2ss(H.G_NUM, H.G_DEN)
    Ad, Bd, Cd, Dd, _ = sg.cont2discrete((A, B, C, D), 1 / fs, method="zoh")
    x = np.zeros(4)
    n = 400
    y = np.empty(n)
    for k in range(n):
        y[k] = float(Cd[0] @ x)
        u = law.step_signals(1.0, y[k])
        x = Ad @ x + Bd[:, 0] * u
    res = H.synthesise()
    g = ct.ss(res["G"], inputs="u", outputs="y")
    K = ct.ss(res["K"].A, res["K"].B, res["K"].C, res["K"].D, inputs=["yd", "y"], outputs="u")
    T = ct.interconnect([g, K], inplist="yd", outlist="y")                # S_o G K1, in state space
    t = np.arange(n) / fs
    yc = np.squeeze(ct.step_response(T, t).outputs)
    assert np.max(np.abs(y[1:] - yc[:-1])) < 0.02 and abs(y[-1] - yc[-1]) < 0.01
    before = law.x.copy()
    law.step_signals(1.0, y[-1])
    law.unwind(0.1)
    np.testing.assert_array_equal(law.x, before)


def test_a_run_time_switch_to_a_law_that_cannot_be_built_is_refused_before_anything_changes():
    """hinf_2dof without a controller file, hac on a model without dynamics after the hysteresis: the
    parameter change is refused with the reason (the node's on-set callback), and the running law goes on."""
    from piezo_control.core.engine import GraphCores
    from piezo_control.core.scenario import load_scenario
    g = GraphCores(load_scenario([], ["piezo_launch.duration_s:=0.01"]))
    for law, msg in (("hinf_2dof", "needs controller_file"), ("hac", "needs the reference model")):
        with pytest.raises(ValueError, match=msg):
            g.set_param("feedback", "controller", law)
        assert g.fb.controller_name == "pid_ukf"
        g.step()


def test_the_p752_stage_has_eq1s_dynamics_and_a_loop_of_another_family():
    """config/stage_seed002_p752.yaml: Eq. 1 as printed (poles 818 Hz / 0.60 and 2234 Hz / 0.12, DC 0.894,
    +6.7 dB at 2.2 kHz, checked from the file's coefficients), a Bouc-Wen loop about 9 % of the stroke."""
    from scipy import signal as sg
    from piezo_control.core.modelfile import load_model
    from piezo_control.core.plant import Plant
    m = load_model("stage_seed002_p752.yaml")
    lin = next(b for b in m["blocks"] if b["type"] == "linear")
    p = np.roots(lin["den"])
    f = np.sort(np.abs(p)) / (2 * np.pi)
    z = -np.real(p[np.argsort(np.abs(p))]) / np.sort(np.abs(p))
    np.testing.assert_allclose(f[::2], [817.7, 2233.8], rtol=1e-3)
    np.testing.assert_allclose(z[::2], [0.5985, 0.1194], rtol=1e-3)
    assert lin["num"][-1] / lin["den"][-1] == pytest.approx(0.894, rel=1e-3)
    _, h = sg.freqs(lin["num"], lin["den"], [2 * np.pi * 2200.0])
    assert 20 * np.log10(abs(h[0])) == pytest.approx(6.7, abs=0.05)
    assert m["limits"]["input_v"] == [-2.0, 12.0] and m["sample_rate_hz"] == 20000.0
    n = 20000
    u = 3 - 3 * np.cos(2 * np.pi * np.arange(2 * n) / n)             # 1 Hz, 0-6 V, two periods
    plant = Plant(m, sample_rate_hz=20000.0, seed=0)
    d, _ = plant.run(u)
    up, down = d[n:n + n // 2], d[n + n // 2:][::-1]
    width = np.max(np.abs(np.interp(np.linspace(0.5, 5.5, 40), u[n:n + n // 2], up)
                          - np.interp(np.linspace(0.5, 5.5, 40), u[n + n // 2:][::-1], down)))
    assert 0.06 < width / np.ptp(d[n:]) < 0.12


def test_the_preisach_lssvm_inverse_loads_its_checksummed_sidecar(tmp_path):
    """A model file's ``inverse: {type: preisach_lssvm, sidecar, sha256}``: the sidecar is found next to the
    model file, the law steps as the saved model does; a missing or altered sidecar is one error line."""
    import yaml
    from piezo_control.core.laws.inverses import build_inverse
    from piezo_control.core.modelfile import ModelFileError, load_spec
    from piezo_control.core.models.preisach_lssvm import load_sidecar, save_sidecar
    x = 3 - 3 * np.cos(2 * np.pi * np.arange(300) / 100.0)
    r = stop_thresholds(6, 6.0)
    scale = np.r_[np.ones(6), 0.01]
    Z = features(StopOperators(r).run(x), x, 100.0, scale)
    model = PreisachLSSVM(r, fit_lssvm(Z, 1.1 * x + 0.3 * Z[:, 2], 100.0, 3.0), scale, 100.0)
    d = tmp_path / "m"
    d.mkdir()
    sha = save_sidecar(d / "inv.npz", model)
    doc = {"format": "piezo-model/1", "name": "t", "sample_rate_hz": 100.0,
           "blocks": [{"type": "linear", "num": [1.0], "den": [1e-3, 1.0]}],
           "inverse": {"type": "preisach_lssvm", "sidecar": "inv.npz", "sha256": sha}, "limits": {"input_v": [0, 10]}}
    (d / "model.yaml").write_text(yaml.safe_dump(doc))
    spec = load_spec(d / "model.yaml")
    inv = build_inverse(spec.inverse_type, spec.inverse, spec.gain_before_hysteresis, spec.gain_after_hysteresis)
    want = model.run(x)
    np.testing.assert_allclose([inv.step(v) for v in x], want, atol=1e-12)
    np.testing.assert_allclose(load_sidecar(d / "inv.npz", sha).run(x), want, atol=0)
    # the rate is a derivative: the law built for a 4x faster loop is the model run at that rate
    inv4 = build_inverse(spec.inverse_type, spec.inverse, fs=400.0)
    x4 = np.interp(np.arange(1200) / 4.0, np.arange(300), x)
    model.reset()
    np.testing.assert_allclose([inv4.step(v) for v in x4], model.at_rate(400.0).run(x4), atol=1e-12)
    assert inv4.model.fit_fs == 100.0 and inv4.model.fs == 400.0
    doc["inverse"]["sha256"] = "0" * 64
    (d / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(ModelFileError, match="does not match its model file") as e:
        load_spec(d / "bad.yaml")
    assert "\n" not in str(e.value)
    doc["inverse"].update(sidecar="gone.npz", sha256=sha)
    (d / "gone.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(ModelFileError, match="gone.npz is missing"):
        load_spec(d / "gone.yaml")


def _p752_records(fs_out=25.0, seconds=10.0):
    """Input/output records of the simulated P-752 stage (a Bouc-Wen loop then Eq. 1: not the model's
    family), driven at 20 kHz and read at fs_out as a DAQ would, 0-6 V: three training signals and one
    for validation."""
    from piezo_control.core.modelfile import load_model
    from piezo_control.core.plant import Plant
    fs = 20000.0
    t = np.arange(int(seconds * fs)) / fs
    sigs = [3 - 3 * np.cos(2 * np.pi * 0.5 * t) * np.exp(-0.1 * t),
            3 + 1.8 * np.sin(2 * np.pi * 0.3 * t - np.pi / 2) + 1.0 * np.sin(2 * np.pi * 1.1 * t),
            3 - 3 * np.cos(2 * np.pi * (0.2 * t + 0.09 * t * t)),
            3 - 2.5 * np.cos(2 * np.pi * 0.7 * t) + 0.4 * np.sin(2 * np.pi * 1.9 * t)]
    out = []
    step = int(fs / fs_out)
    for i, u in enumerate(sigs):
        u = np.clip(u, 0.0, 6.0)
        d, _ = Plant(load_model("stage_seed002_p752.yaml"), sample_rate_hz=fs, seed=i).run(u)
        out.append((u[::step], d[::step]))
    return out[:3], out[3:]


def test_the_preisach_lssvm_fits_another_familys_loops_and_its_swapped_inverse_compensates():
    """On the P-752 stage's records (a Bouc-Wen loop, written apart from the stop-operator model): the PSO
    LS-SVM predicts the held-out record far better than a straight line can, and the inverse trained by
    swapping input and output (§4.1) drives the stage along a reference closer than a linear inverse does."""
    from piezo_control.core.modelfile import load_model
    from piezo_control.core.plant import Plant
    from piezo_control.tools.identification.lssvm_fit import fit_preisach_lssvm
    train, val = _p752_records()
    opts = {"n_particles": 8, "iterations": 12}
    fwd, rep = fit_preisach_lssvm(train, 25.0, n_ops=20, pso_options=opts, seed=0, held_out=val)
    x = np.concatenate([u for u, _ in train])
    y = np.concatenate([d for _, d in train])
    k, c = np.polyfit(x, y, 1)
    lin = np.sqrt(np.mean((k * val[0][0] + c - val[0][1]) ** 2))
    # measured 0.046 against 0.178 µm: what is left is mostly the stage's 1 % creep (0.05 µm on 5 µm),
    # which no hysteresis model holds
    assert rep["held_out_rmse"][0] < 0.35 * lin, (rep["held_out_rmse"], lin)
    assert rep["cv_rmse"] < 0.7 * lin          # each fold a record unlike the others: 0.10 measured
    inv, irep = fit_preisach_lssvm([(d, u) for u, d in train], 25.0, n_ops=20, pso_options=opts, seed=0)
    # identified at the DAQ's 25 Hz, run at a 2 kHz loop (its rate feature is a derivative)
    fs = 2000.0
    ref = np.interp(np.arange(int(10 * fs)) / fs, np.arange(val[0][1].size) / 25.0, val[0][1])
    plant = Plant(load_model("stage_seed002_p752.yaml"), sample_rate_hz=fs, seed=9)
    got = plant.run(inv.at_rate(fs).run(ref))[0]
    plant_l = Plant(load_model("stage_seed002_p752.yaml"), sample_rate_hz=fs, seed=9)
    got_l = plant_l.run((ref - c) / k)[0]
    k0 = int(fs)
    e, e_l = np.sqrt(np.mean((got[k0:] - ref[k0:]) ** 2)), np.sqrt(np.mean((got_l[k0:] - ref[k0:]) ** 2))
    assert e < 0.5 * e_l, (e, e_l)
