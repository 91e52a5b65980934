"""The MIMO path's foundations (issue 16): the benchmark's metric, the discrete state space, the FRM from
orthogonal multisines and the frequency-domain subspace fit, on a 3 x 3 system written with scipy apart
from the fit."""
import numpy as np
import pytest
from scipy import signal

from piezo_control.core.metrics import benchmark_rmse
from piezo_control.core.models.mimo import DiscreteStateSpace, simulate_periodic
from piezo_control.tools.identification.mimo_fd import excited_lines, fd_subspace, frm


def _true_system(seed=0, n=6):
    """A stable 3 x 3 discrete system from three continuous modes (scipy's ZOH), written apart from the fit."""
    rng = np.random.default_rng(seed)
    fs = 6400.0
    A = np.zeros((n, n))
    for i, (f, z) in enumerate(((300.0, 0.05), (900.0, 0.1), (2100.0, 0.03))):
        wn = 2 * np.pi * f
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0, 1], [-wn * wn, -2 * z * wn]]
    B = rng.standard_normal((n, 3)) * 1e3
    C = rng.standard_normal((3, n)) * 1e3
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, np.zeros((3, 3))), 1 / fs, method="zoh")
    return Ad, Bd, Cd, Dd


def _orthogonal_multisine(N, lines, R=6, P=2, seed=1):
    """R realisations of 3 random-phase multisines, in groups of 3 made orthogonal by the 3-point DFT matrix."""
    rng = np.random.default_rng(seed)
    T = np.exp(-2j * np.pi * np.outer(np.arange(3), np.arange(3)) / 3)
    u = np.zeros((N, 3, R, P))
    for g in range(R // 3):
        spec = np.zeros((N // 2 + 1, 3), complex)
        spec[lines] = np.exp(2j * np.pi * rng.random((lines.size, 3)))
        for j in range(3):
            X = np.zeros((N // 2 + 1, 3), complex)
            X[lines] = spec[lines] * T[:, j][None, :]
            x = np.fft.irfft(X, n=N, axis=0)
            x /= x.std()
            u[:, :, 3 * g + j, :] = x[:, :, None]
    return u


def test_benchmark_rmse_is_nonlinear_benchmarks_rmse_averaged():
    """Per channel np.sqrt(np.mean(e**2, axis=0)) after n_init (the package's RMSE), averaged over
    realisations and periods, then outputs."""
    rng = np.random.default_rng(3)
    y = rng.standard_normal((500, 3, 4, 2))
    p = y + rng.standard_normal(y.shape) * np.array([0.1, 0.2, 0.3])[None, :, None, None]
    fig, per = benchmark_rmse(y, p)
    ref = np.sqrt(np.mean((p[100:] - y[100:]) ** 2, axis=0))            # (3, 4, 2)
    np.testing.assert_allclose(per, ref.mean(axis=(1, 2)), rtol=1e-12)
    assert fig == pytest.approx(ref.mean(axis=(1, 2)).mean(), rel=1e-12)
    assert per[0] < per[1] < per[2]
    with pytest.raises(ValueError, match="one shape"):
        benchmark_rmse(y, p[:, :2])


def test_the_state_space_steps_as_it_runs_and_refuses_an_unstable_one():
    A, B, C, D = _true_system()
    m = DiscreteStateSpace(A, B, C, D)
    U = np.random.default_rng(2).standard_normal((300, 3))
    a = m.run(U)
    m.reset()
    b = np.array([m.step(x) for x in U])
    np.testing.assert_allclose(a, b, atol=1e-9 * np.abs(a).max())
    m.reset()
    c = np.vstack([m.run(U[:120]), m.run(U[120:])])
    np.testing.assert_allclose(c, a, atol=1e-9 * np.abs(a).max())
    with pytest.raises(ValueError, match="not stable"):
        DiscreteStateSpace(1.01 * np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))
    with pytest.raises(ValueError, match="D must be"):
        DiscreteStateSpace(A, B, C, np.zeros((2, 3)))


def test_frm_and_subspace_recover_a_system_they_do_not_share_code_with():
    """Noise-free orthogonal multisines through scipy's dlsim in steady state: the FRM is the true response
    at the excited lines, and the order-6 subspace model reproduces it (and a held-out realisation's time
    response) to the precision the data determines."""
    N, fs = 1024, 6400.0
    lines = excited_lines(N, fs, 3000.0)
    A, B, C, D = _true_system()
    true = DiscreteStateSpace(A, B, C, D)
    u = _orthogonal_multisine(N, lines)
    y = np.empty_like(u)
    for r in range(u.shape[2]):                # three periods from rest, keep the last two (steady state)
        _, yy, _ = signal.dlsim((A, B, C, D, 1.0), np.tile(u[:, :, r, 0], (3, 1)))
        y[:, :, r, 0], y[:, :, r, 1] = yy[N:2 * N], yy[2 * N:]
    w = 2 * np.pi * lines / N
    G = frm(u, y, lines)
    Gt = true.frequency_response(w)
    scale = np.abs(Gt).max()
    assert np.max(np.abs(G - Gt)) < 1e-6 * scale
    model = fd_subspace(G, w, 6, q=10)
    assert np.max(np.abs(model.frequency_response(w) - Gt)) < 1e-6 * scale
    ut = _orthogonal_multisine(N, lines, R=3, seed=7)
    fig, _ = benchmark_rmse(simulate_periodic(true, ut, warmup=N), simulate_periodic(model, ut, warmup=N))
    assert fig < 1e-6 * np.abs(simulate_periodic(true, ut, warmup=N)).max()
    # too low an order cannot: the measured misfit grows by orders of magnitude
    low = fd_subspace(G, w, 2, q=10)
    assert np.max(np.abs(low.frequency_response(w) - Gt)) > 1e-2 * scale
    with pytest.raises(ValueError, match="realisations"):
        frm(u[:, :, :2], y[:, :, :2], lines)


# ---------------------------------------------------------------------------------------------------
# The MIMO blocks, model files, identification, prediction and diagnosis (issue 16)
# ---------------------------------------------------------------------------------------------------
import json
from pathlib import Path

from piezo_control.core.mimo_modelfile import dump_mimo_model, load_mimo_model, MimoModel
from piezo_control.core.modelfile import ModelFileError, load_model
from piezo_control.core.models.mimo import OddPolynomialBank, PlayHysteresisBank
from piezo_control.tools import sim_cli
from piezo_control.tools.diagnose import cli as diagnose_cli
from piezo_control.tools.diagnose.mimo import diagnose_mimo, loop_width
from piezo_control.tools.identification import cli as ident_cli
from piezo_control.tools.identification.mimo_fit import MimoRecord, fit_linear, identify_mimo, score
from piezo_control.tools.independent import BoucWen

REAL = Path(__file__).resolve().parent / "data" / "cubespec_fsm_piezo_mimo"
SYN_N, SYN_FS = 1024, 6400.0


def test_the_hysteresis_bank_steps_as_it_runs_holds_below_its_thresholds_and_turns_as_a_piezo():
    bank = PlayHysteresisBank([0.1, 0.3], [[0.2, 0.1], [0.0, 0.5]])
    U = np.column_stack([0.8 * np.sin(np.linspace(0, 6 * np.pi, 600)), 0.05 * np.cos(np.linspace(0, 9, 600))])
    a = bank.run(U)
    bank.reset()
    np.testing.assert_allclose(np.array([bank.step(x) for x in U]), a, rtol=0, atol=1e-15)
    # channel 2 moves within +-0.05 V about rest: its operators (r >= 0.1) never move, v = u exactly
    np.testing.assert_allclose(a[:, 1], U[:, 1], rtol=0, atol=1e-15)
    # channel 1: rising below falling at u = 0 (a counter-clockwise loop, width 2 sum w_i r_i for 0.8 V > 2 r_i)
    width = loop_width(bank, 0, 0.8)
    assert width == pytest.approx(2 * (0.2 * 0.1 + 0.1 * 0.3), rel=1e-2)
    assert loop_width(bank, 1, 0.05) == pytest.approx(0.0, abs=1e-15)
    p = OddPolynomialBank([[0.1, 0.01], [0.0, 0.0]])
    np.testing.assert_allclose(p.run(U)[:, 0], U[:, 0] + 0.1 * U[:, 0] ** 3 + 0.01 * U[:, 0] ** 5, rtol=1e-14)
    with pytest.raises(ValueError, match="increasing"):
        PlayHysteresisBank([0.3, 0.1], [[1, 1]])
    with pytest.raises(ValueError, match="2 columns"):
        PlayHysteresisBank([0.1, 0.3], [[1, 1, 1]])


def test_a_mimo_model_file_round_trips_and_the_siso_loader_refuses_it_in_one_line(tmp_path):
    A, B, C, D = _true_system()
    m = MimoModel([PlayHysteresisBank([0.05, 0.2], np.full((3, 2), 0.03)), DiscreteStateSpace(A, B, C, D)], 6400.0,
                  {"input": "V", "output": "m"})
    path = tmp_path / "m.yaml"
    dump_mimo_model(m, path, "round-trip")
    back = load_mimo_model(path)
    u = _orthogonal_multisine(256, np.arange(1, 60), R=3)
    np.testing.assert_array_equal(simulate_periodic(back, u), simulate_periodic(m, u))   # repr floats: exact
    assert back.units == {"input": "V", "output": "m"} and back.fs == 6400.0
    with pytest.raises(ModelFileError, match="MIMO model.*piezo-sim predict MODEL --mimo"):
        load_model(path)
    text = path.read_text()
    for bad, words in ((text.replace("order: 6", "order: 5"), "order is 5"),
                       (text.replace("type: play_hysteresis", "type: mpi"), "unknown MIMO type 'mpi'"),
                       (text.replace("inputs: 3", "inputs: 2"), "take 3 inputs")):
        (tmp_path / "bad.yaml").write_text(bad)
        with pytest.raises(ModelFileError, match=words):
            load_mimo_model(tmp_path / "bad.yaml")


def _synthetic_stage(u, kind, seed):
    """Per-actuator truth written apart from the fit (tools.independent's Bouc-Wen, RK4 on sub-steps; or
    a static cubic; or nothing), then the 3 x 3 system through scipy's dlsim; three periods from rest, the
    last P kept; 0.1 % noise.  Actuator 2 stays linear throughout."""
    rng = np.random.default_rng(seed)
    A, B, C, D = _true_system()
    N, nu, R, P = u.shape
    y = np.empty_like(u)
    for r in range(R):
        seq = np.tile(u[:, :, r, 0], (P + 1, 1))
        v = seq.copy()
        for j in (0, 2):
            if kind == "hysteresis":
                v[:, j] = BoucWen(d_p=1.0, A=0.3, beta=3.0, gamma=1.0, fs=SYN_FS).run(seq[:, j])
            elif kind == "cubic":
                v[:, j] = seq[:, j] + 0.3 * seq[:, j] ** 3
        _, yy, _ = signal.dlsim((A, B, C, D, 1.0), v)
        for p in range(P):
            y[:, :, r, p] = yy[(p + 1) * N:(p + 2) * N]
    return y + 1e-3 * np.std(y) * rng.standard_normal(y.shape)


@pytest.fixture(scope="module")
def synthetic():
    """Low (0.1 V) and high (0.3 V) levels, train (6 realisations) and test (3), for each kind of truth."""
    lines = excited_lines(SYN_N, SYN_FS, 1500.0)       # 1.5-3.2 kHz not excited: room for distortion
    out = {}
    for kind in ("hysteresis", "linear", "cubic"):
        for lv, amp in (("low", 0.1), ("high", 0.3)):
            for part, R, sd in (("train", 6, 1), ("test", 3, 7)):
                u = amp * _orthogonal_multisine(SYN_N, lines, R=R, seed=sd + 10 * (lv == "high"))
                out[kind, lv, part] = MimoRecord(u, _synthetic_stage(u, kind, sd), f"{kind} {lv} {part}")
    return out, lines


def _diagnose(synthetic, kind):
    recs, lines = synthetic
    G = fit_linear([recs[kind, "low", "train"]], lines, 6)
    return diagnose_mimo([recs[kind, "high", "train"]], G, SYN_FS, heldout=[recs[kind, "high", "test"]],
                         reference=[recs[kind, "low", "train"]])


def test_the_diagnosis_names_bouc_wen_hysteresis_at_the_actuators_that_have_it(synthetic):
    """Truth: Bouc-Wen (another family than the play operators fitted) at actuators 1 and 3, none at 2."""
    rep = _diagnose(synthetic, "hysteresis")
    f = rep["finding"]
    assert f["effect"] == "hysteresis"
    assert f["named_actuators"] == [1, 3]
    w = {a["actuator"]: a["loop_width_V"] for a in f["actuators"]}
    assert w[2] < 0.05 * min(w[1], w[3])
    assert rep["detectability"]["hysteresis"]["improvement_over_gain"] > 0.1          # measured 0.23
    assert rep["detectability"]["static_nonlinearity"]["improvement_over_gain"] < 0.05   # measured -0.02
    assert f["heldout_rmse_after"] < 0.7 * f["heldout_rmse_before"]                    # measured 0.58
    assert f["heldout_rmse_full_band_after"] < f["heldout_rmse_full_band_before"]
    assert rep["noise"][0]["distortion_detected"] is True
    assert "leaves out hysteresis" in rep["verdict"] and "actuator(s) 1, 3" in rep["verdict"]


def test_the_diagnosis_claims_no_nonlinearity_on_a_linear_stage_and_tells_a_cubic_from_hysteresis(synthetic):
    lin = _diagnose(synthetic, "linear")
    assert lin["finding"] is None or lin["finding"]["effect"] == "gain"
    assert not any(d["detected"] for d in lin["detectability"].values())
    assert lin["noise"][0]["distortion_detected"] is False
    assert "no actuator-side nonlinearity is detected" in lin["verdict"]
    cub = _diagnose(synthetic, "cubic")
    assert cub["finding"]["effect"] == "static_nonlinearity"
    assert cub["detectability"]["hysteresis"]["detected"] is False
    assert "_augmented" in cub


def test_hammerstein_identification_beats_the_linear_one_on_both_levels_of_a_hysteretic_stage(synthetic):
    recs, lines = synthetic
    both = [recs["hysteresis", "low", "train"], recs["hysteresis", "high", "train"]]
    lin = identify_mimo(both, "linear-mimo", 6, lines=lines)
    ham = identify_mimo(both, "hysteresis+linear-mimo", 6, lines=lines)
    for lv in ("low", "high"):
        t = recs["hysteresis", lv, "test"]
        a, b = score(lin.model, t)["rmse"], score(ham.model, t)["rmse"]
        assert b < 0.95 * a, (lv, a, b)            # measured 0.85 and 0.92 of the linear figure
    W = ham.model.blocks[0].W
    assert np.all(W >= -1e-12), W                   # bounded least squares (bvls): 0 to rounding
    assert W[1].sum() < 0.2 * min(W[0].sum(), W[2].sum()), W


def test_identify_predict_and_diagnose_on_a_slice_of_the_real_cubespec_arrays(tmp_path, capsys):
    """The commands end to end on the benchmark's arrays (3 of the 6 training realisations: one orthogonal
    group); the figure is the benchmark's, within 20 % of the published per-level BLA even from half
    the data."""
    u = np.load(REAL / "u_100mV_train.npy")[:, :, :3]
    y = np.load(REAL / "y_100mV_train.npy")[:, :, :3]
    np.save(tmp_path / "u.npy", u)
    np.save(tmp_path / "y.npy", y)
    model = tmp_path / "lin.yaml"
    assert ident_cli.main(["--mimo", str(tmp_path / "u.npy"), str(tmp_path / "y.npy"), "--sample-rate", "6400",
                           "--structure", "linear-mimo", "--out", str(model), "--quiet"]) == 0
    m = load_mimo_model(model)
    assert m.units == {"input": "V", "output": "m"} and m.blocks[-1].n == 28
    pred = tmp_path / "pred.npz"
    assert sim_cli.main(["predict", str(model), "--mimo", str(REAL / "u_100mV_test.npy"), str(REAL / "y_100mV_test.npy"),
                         "--init-samples", "100", "--out", str(pred)]) == 0
    out = capsys.readouterr().out
    fig = float(out.split("benchmark RMSE:")[1].split()[0])
    assert fig < 1.2 * 0.1142, out
    z = np.load(pred)
    yt = np.load(REAL / "y_100mV_test.npy")
    assert z["y_pred"].shape == yt.shape
    assert float(z["rmse_um"]) == pytest.approx(fig, abs=5e-5)
    assert float(z["rmse_um"]) == pytest.approx(1e6 * benchmark_rmse(yt, z["y_pred"])[0], rel=1e-12)
    # the same arrays in um (--output-unit um): the same figure, y_pred in um
    np.save(tmp_path / "yt_um.npy", yt * 1e6)
    assert sim_cli.main(["predict", str(model), "--mimo", str(REAL / "u_100mV_test.npy"), str(tmp_path / "yt_um.npy"),
                         "--output-unit", "um", "--out", str(tmp_path / "pred_um.npz")]) == 0
    assert capsys.readouterr().out.split("benchmark RMSE:")[1].split()[0] == f"{fig:.4f}"
    np.testing.assert_allclose(np.load(tmp_path / "pred_um.npz")["y_pred"], 1e6 * z["y_pred"], rtol=1e-12)
    d = tmp_path / "diag"
    assert diagnose_cli.main(["--mimo", str(REAL / "u_300mV_train.npy"), str(REAL / "y_300mV_train.npy"),
                              "--mimo", str(REAL / "u_300mV_test.npy"), str(REAL / "y_300mV_test.npy"),
                              "--reference", str(tmp_path / "u.npy"), str(tmp_path / "y.npy"),
                              "--model", str(model), "--sample-rate", "6400", "--out", str(d), "--no-figures"]) == 0
    rep = json.loads((d / "report.json").read_text())
    assert rep["finding"]["effect"] == "hysteresis"
    assert rep["noise"][0]["distortion_detected"] is True
    assert rep["finding"]["heldout_rmse_after"] < rep["finding"]["heldout_rmse_before"]
    assert (d / "augmented.yaml").exists() and load_mimo_model(d / "augmented.yaml").blocks[0].W.shape[0] == 3


@pytest.mark.parametrize("argv, words", [
    (["--structure", "linear-mimo", "--out", "{t}/m.yaml"], "give the recording"),
    (["--mimo", "{u}", "{y}", "--structure", "linear-mimo", "--out", "{t}/m.yaml"], "--sample-rate HZ is needed"),
    (["--mimo", "{u}", "{t}/missing.npy", "--sample-rate", "6400", "--structure", "linear-mimo", "--out", "{t}/m.yaml"],
     "cannot read"),
    (["--mimo", "{u}", "{y}", "--sample-rate", "6400", "--structure", "mpi", "--out", "{t}/m.yaml"], "unknown structure"),
    (["--mimo", "{u}", "{ybad}", "--sample-rate", "6400", "--structure", "linear-mimo", "--out", "{t}/m.yaml"], "NaN"),
    (["--mimo", "{u2}", "{y2}", "--sample-rate", "6400", "--structure", "linear-mimo", "--out", "{t}/m.yaml"],
     "cannot separate 3 inputs"),
])
def test_bad_mimo_input_is_one_error_line_and_no_model(tmp_path, capsys, argv, words):
    u = _orthogonal_multisine(256, np.arange(1, 60), R=3)
    np.save(tmp_path / "u.npy", u)
    np.save(tmp_path / "y.npy", u)
    ybad = u.copy()
    ybad[5, 1, 0, 0] = np.nan
    np.save(tmp_path / "ybad.npy", ybad)
    np.save(tmp_path / "u2.npy", u[:, :, :2])
    np.save(tmp_path / "y2.npy", u[:, :, :2])
    sub = {"{t}": str(tmp_path), "{u}": str(tmp_path / "u.npy"), "{y}": str(tmp_path / "y.npy"),
           "{ybad}": str(tmp_path / "ybad.npy"), "{u2}": str(tmp_path / "u2.npy"), "{y2}": str(tmp_path / "y2.npy")}
    args = []
    for a in argv:
        for k, v in sub.items():
            a = a.replace(k, v)
        args.append(a)
    assert ident_cli.main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("piezo-identify: error:") and words in err[0], err
    assert not (tmp_path / "m.yaml").exists()


@pytest.mark.timeout(900)      # a benchmark: 70 s idle, about 3x that with both cores busy
def test_piezo_bench_fsm_writes_its_contract_beside_the_published_baselines(tmp_path, capsys):
    from piezo_control.ros import bench
    out = tmp_path / "fsm"
    assert bench.main(["fsm", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "fsm.json").read_text())
    keys = {"model", "trained_on", "tested_on", "rmse_um", "nrmse", "baseline_bla_um", "baseline_nllfr_um"}
    assert len(res["records"]) == 9 and all(keys <= set(r) for r in res["records"]) and res["wall_s"] > 0
    per_level = {r["tested_on"]: r for r in res["records"] if r["baseline"] == "BLA per level"}
    assert per_level["100mV"]["baseline_bla_um"] == 0.1142 and per_level["300mV"]["baseline_nllfr_um"] == 0.1686
    for r in per_level.values():                      # the linear part as good as the baseline's (measured 1.05, 0.94)
        assert r["rmse_um"] < 1.2 * r["baseline_bla_um"]
    gap = next(r for r in res["records"] if r["baseline"] == "BLA trained at 100 mV")
    assert gap["rmse_um"] == pytest.approx(1.319, rel=0.1)      # the hysteresis gap, measured 1.333
    assert res["checks"]["linear within 20 % of the per-level BLA"] is True
    assert res["diagnosis"]["300mV"]["effect"] == "hysteresis"
    assert res["diagnosis"]["100mV"]["effect"] != "hysteresis"
    for name in ("fsm.md", "fsm_measured_vs_predicted.png", "fsm_error_spectra.png", "fsm_hysteresis_loops.png"):
        assert (out / name).stat().st_size > 1000, name
    assert "0.2523" in (out / "fsm.md").read_text() and "Floren" in (out / "fsm.md").read_text()


def test_the_feedback_hysteresis_block_steps_as_it_runs_is_the_linear_model_without_weights_and_round_trips(tmp_path):
    from piezo_control.core.models.mimo import FeedbackHysteresisStateSpace
    A, B, C, D = _true_system()
    F = np.linalg.solve(C @ np.linalg.solve(np.eye(6) - A, B) + D, C)
    r = [0.0, 0.05, 0.2]
    W = np.array([[0.05, 0.02, 0.01], [0.0, 0.0, 0.0], [0.03, 0.0, 0.04]])
    m = FeedbackHysteresisStateSpace(A, B, C, D, F, r, W)
    U = 0.3 * np.random.default_rng(4).standard_normal((500, 3))
    a = m.run(U)
    m.reset()
    np.testing.assert_allclose(np.array([m.step(x) for x in U]), a, rtol=0, atol=1e-12 * np.abs(a).max())
    m.reset()
    np.testing.assert_allclose(np.vstack([m.run(U[:200]), m.run(U[200:])]), a, rtol=0, atol=1e-12 * np.abs(a).max())
    lin = FeedbackHysteresisStateSpace(A, B, C, D, F, r, np.zeros((3, 3)))
    np.testing.assert_allclose(lin.run(U), DiscreteStateSpace(A, B, C, D).run(U), rtol=0, atol=1e-9 * np.abs(a).max())

    def rest(model, x):
        model.reset()
        return model.run(x)

    # without the linear (r = 0) operators, the loop acts only once the strokes pass the thresholds: nothing at
    # a small input, a quarter of the response at a large one
    W0 = W.copy()
    W0[:, 0] = 0.0
    h = FeedbackHysteresisStateSpace(A, B, C, D, F, r, W0)
    rel = [np.abs(rest(h, k * U) - rest(lin, k * U)).max() / np.abs(rest(lin, k * U)).max() for k in (0.002, 1.0)]
    assert rel[0] < 1e-3 * rel[1] and rel[1] > 0.05, rel
    path = tmp_path / "fb.yaml"
    dump_mimo_model(MimoModel([m], 6400.0, {"input": "V", "output": "m"}), path, "feedback")
    back = load_mimo_model(path)
    u = _orthogonal_multisine(256, np.arange(1, 60), R=3)
    np.testing.assert_array_equal(simulate_periodic(back, u), simulate_periodic(MimoModel([m], 6400.0, {}), u))


def test_the_feedback_hysteresis_fit_on_a_slice_of_the_real_arrays_improves_on_its_linear_start():
    """Two Levenberg-Marquardt steps on half the realisations of each level (the bench runs 22 on all):
    the training cost falls, and the 300 mV test figure improves on the 100 mV linear start's 1.33 um."""
    from piezo_control.tools.identification.mimo_fit import load_pair
    recs = []
    for lv in ("100mV", "300mV"):
        r = load_pair(REAL / f"u_{lv}_train.npy", REAL / f"y_{lv}_train.npy", output_scale=1e6)
        recs.append(MimoRecord(r.u[:, :, :3], r.y[:, :, :3], lv))
    fit = identify_mimo(recs, "hysteresis-feedback+linear-mimo", 28, iterations=2, fs=6400.0)
    rep = fit.report
    assert rep["cost_end"] < 0.7 * rep["cost_start"], rep                 # measured 0.35 with all realisations
    t3 = load_pair(REAL / "u_300mV_test.npy", REAL / "y_300mV_test.npy", output_scale=1e6)
    assert score(fit.model, t3)["rmse"] < 0.8 * 1.333
    assert len(rep["weights"]) == 3 and rep["thresholds_V"][0] == 0.0


def test_ctrl_c_during_a_long_mimo_fit_is_one_line_exit_130_and_no_model(tmp_path):
    import os
    import signal as sig
    import subprocess
    import sys
    import time
    exe = str(Path(sys.executable).parent / "piezo-identify")
    out = tmp_path / "m.yaml"
    p = subprocess.Popen([exe, "--mimo", str(REAL / "u_100mV_train.npy"), str(REAL / "y_100mV_train.npy"),
                          "--mimo", str(REAL / "u_300mV_train.npy"), str(REAL / "y_300mV_train.npy"), "--sample-rate",
                          "6400", "--structure", "hysteresis-feedback+linear-mimo", "--out", str(out), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        time.sleep(6.0)                        # in the fit (it takes minutes)
        assert p.poll() is None
        t0 = time.monotonic()
        p.send_signal(sig.SIGINT)
        _, err = p.communicate(timeout=30)
        assert time.monotonic() - t0 < 10
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 130
    assert err.strip().splitlines() == ["piezo-identify: interrupted: nothing written"], err
    assert not out.exists() and not any(tmp_path.iterdir())
