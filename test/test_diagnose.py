"""piezo-diagnose: the engine on concealed effects, the command line, bad input, and real data (yan9a)."""
import json
from pathlib import Path

import numpy as np
import pytest

from piezo_control.core.modelfile import load_model
from piezo_control.tools.diagnose.chain import Chain, noiseless
from piezo_control.tools.diagnose.cli import main as diagnose_main
from piezo_control.tools.diagnose.engine import Options, diagnose
from piezo_control.tools.diagnose.realdata import inject_block, inject_delay, load as load_real
from piezo_control.tools.diagnose.synth import record, two_part
from piezo_control.core.plant import Plant

FS = 10000.0
# the copy of ../shared/data/real/yan9a_picma_P885_stack kept in the repo (MIT, SOURCE.txt beside it)
REAL = Path(__file__).resolve().parent / "data" / "yan9a_picma_P885_stack"


@pytest.fixture(scope="module")
def nominal():
    m = load_model("model_seed000_nominal.yaml")
    m["sample_rate_hz"] = FS
    return m


@pytest.fixture(scope="module")
def u():
    return two_part(FS, 2.0, 0)


def _found(rep):
    return [f["effect"] for f in rep["findings"]]


def test_chain_equals_plant():
    m = load_model("stage_seed000.yaml")
    fs = 25000.0
    t = np.arange(20000) / fs
    uu = 5 + 4 * np.sin(2 * np.pi * 30 * t) + 0.3 * np.sin(2 * np.pi * 700 * t)
    uu[5000:6000] = 9.5
    eff = [{"type": "time_delay", "delay_s": 2.5 / fs}, {"type": "slew_rate_limit", "max_rate_v_per_s": 3e4},
           {"type": "sensor_lowpass", "cutoff_hz": 900.0}, {"type": "resonance", "freq_hz": 1200.0, "damping": 0.05, "gain": 0.2}]
    ch = Chain(m, fs)
    aug = ch.augmented(m, (1.01, 0.98, 1.1), eff)
    p = Plant(noiseless(aug))
    d0, _ = p.initial_output()
    d, _ = p.run(uu[:-1])
    np.testing.assert_allclose(ch.simulate(uu, (1.01, 0.98, 1.1), eff), np.concatenate([[d0], d]), atol=1e-9)


def test_null_is_consistent(nominal, u):
    rec = record(nominal, [], u, FS, 0.004, seed=3)
    rep, aug, _ = diagnose(rec, nominal)
    assert rep["verdict"] == "consistent" and rep["findings"] == []
    assert abs(rep["mismatch"]["noise_floor_um"] - 0.004) < 0.0005


@pytest.mark.parametrize("effects,expect", [
    ([{"type": "creep", "gains": [0.01, 0.01], "time_constants_s": [0.02, 0.3]}], {"creep"}),
    ([{"type": "time_delay", "delay_s": 1.5 / FS}], {"time_delay"}),
    ([{"type": "resonance", "freq_hz": 700.0, "damping": 0.03, "gain": 0.05}], {"resonance"}),
    ([{"type": "slew_rate_limit", "max_rate_v_per_s": 3e5}], {"slew_rate_limit"}),
    # 100 nm of drift over the 2 s record: at 40 nm (0.02 µm/s) the logarithmic creep of round 1 takes the drift in, and
    # the held-out data do not support a drift on top of it
    ([{"type": "thermal_drift", "slope_um_per_s": 0.05}, {"type": "creep", "gains": [0.008], "time_constants_s": [0.1]}],
     {"thermal_drift", "creep"}),
])
def test_finds_concealed_effects(nominal, u, effects, expect):
    rec = record(nominal, effects, u, FS, 0.004, seed=4)
    rep, aug, _ = diagnose(rec, nominal)
    assert rep["verdict"] == "mismatch"
    assert set(_found(rep)) == expect
    for f in rep["findings"]:
        assert f["heldout_rmse_after"] < f["heldout_rmse_before"]
        assert f["evidence"]["p_holm"] < 0.01 and f["evidence"]["delta_bic"] < 0
        assert f["evidence"]["structured_fraction_removed"] >= 0.1
        assert "accepted:" in f["evidence"]["decision"] and "t = " in f["evidence"]["heldout_test"]
        assert all("unit" in v for v in f["parameters"].values())
    assert rep["final"]["heldout_rmse_um"] < 0.5 * rep["mismatch"]["nominal_rmse_heldout_um"]
    # what remains above the noise is under 2 % of the nominal's structured error
    assert rep["unexplained"]["structured_fraction_of_nominal"] < 0.02
    if "creep" in expect and len(expect) == 1:
        assert "% of the step over the next 10 s" in rep["findings"][0]["summary"]


def test_parameter_error_is_not_missing_physics(nominal, u):
    rec = record(nominal, [], u, FS, 0.004, seed=5, perturb=(1.07, 0.93, 1.08))
    rep, aug, _ = diagnose(rec, nominal)
    assert rep["verdict"] == "mismatch"
    assert rep["findings"] == []
    pe = rep["parameter_error"]
    assert pe["detected"]
    assert abs(pe["parameters"]["gain_factor"]["value"] - 1.07) < 0.01
    assert abs(pe["parameters"]["hysteresis_width_factor"]["value"] - 0.93) < 0.03
    # the refitted parameters are written into the model: it simulates the perturbed stage
    sim = Chain(aug, FS).simulate(u)
    truth = Chain(nominal, FS).simulate(u, (1.07, 0.93, 1.08))
    assert np.sqrt(np.mean((sim - truth) ** 2)) < 0.002           # the augmented model is the perturbed stage


def _csv(path, rec):
    np.savetxt(path, np.column_stack([rec.t, rec.u, rec.d]), delimiter=",", header="t,u,d", comments="")


def test_cli_outputs_and_augmented_model_loads(tmp_path, nominal, u):
    model_path = tmp_path / "nominal10k.yaml"
    from piezo_control.core.modelfile import dump_model
    dump_model(nominal, model_path)
    rec = record(nominal, [{"type": "time_delay", "delay_s": 2.0 / FS}], u, FS, 0.004, seed=6)
    _csv(tmp_path / "rec.csv", rec)
    out = tmp_path / "out"
    rc = diagnose_main([str(tmp_path / "rec.csv"), "--model", str(model_path), "--out", str(out), "--quiet"])
    assert rc == 0
    for name in ("report.json", "report.md", "residual.png", "spectrum.png", "heldout.png", "augmented.yaml"):
        assert (out / name).exists(), name
    rep = json.loads((out / "report.json").read_text())
    for key in ("verdict", "mismatch", "findings", "ambiguous", "unexplained", "parameter_error"):
        assert key in rep
    for key in ("noise_floor_um", "nominal_rmse_um", "time_windows", "frequency_bands", "operating_ranges"):
        assert key in rep["mismatch"]
    assert rep["findings"][0]["effect"] == "time_delay"
    assert "lags the model by" in (out / "report.md").read_text()
    # the augmented model: loadable by Plant, and simulating it reproduces the after-fit
    p = Plant.from_file(out / "augmented.yaml")
    assert any(b.type_name == "time_delay" for b in p.blocks)
    p2 = Plant(noiseless(load_model(out / "augmented.yaml")))
    d0, _ = p2.initial_output()
    d, _ = p2.run(rec.u[:-1])
    sim = np.concatenate([[d0], d])
    e = rec.d - sim
    n = len(e)
    e = e - e[: n // 2].mean()
    assert abs(np.sqrt(np.mean(e[n // 2:] ** 2)) - rep["final"]["heldout_rmse_um"]) < 1e-6
    # the plant node's own factory and piezo-sim predict take it as it is
    from piezo_control.tools.sim_cli import main as sim_main
    from piezo_control.core.plant_factory import make_plant
    assert any(b.type_name == "time_delay" for b in make_plant({"model": str(out / "augmented.yaml"),
                                                                 "sample_rate_hz": FS, "seed": 1}).blocks)
    preds = []
    for m in (model_path, out / "augmented.yaml"):
        assert sim_main(["predict", str(m), str(tmp_path / "rec.csv"), "--out", str(tmp_path / "pred.csv")]) == 0
        pr = np.genfromtxt(tmp_path / "pred.csv", delimiter=",", names=True)
        preds.append(np.sqrt(np.mean((pr["d"] - pr["d_pred"]) ** 2)))
    assert preds[1] < 0.5 * preds[0]


def test_bag_recording_diagnosed_like_csv(tmp_path, nominal, u):
    """DATA as a bag (the recorder's topics, stamps at the sample times): the same report as the CSV."""
    from piezo_control.tools.bag import BagWriter
    from piezo_control.core.modelfile import dump_model
    model_path = tmp_path / "nominal10k.yaml"
    dump_model(nominal, model_path)
    rec = record(nominal, [{"type": "creep", "gains": [0.01, 0.01], "time_constants_s": [0.02, 0.25]}], u, FS, 0.004, seed=8)
    t_ns = np.round(np.arange(len(rec.u)) * 1e9 / FS).astype(np.int64)
    with BagWriter(tmp_path / "bag") as w:
        for topic, x in (("/piezo/u", rec.u), ("/piezo/displacement", rec.d)):
            w.add_topic(topic, "std_msgs/msg/Float64")
            w.write_many_float64(topic, x, t_ns)
    _csv(tmp_path / "rec.csv", rec)
    reps = []
    for data, out in ((tmp_path / "bag", tmp_path / "out_bag"), (tmp_path / "rec.csv", tmp_path / "out_csv")):
        assert diagnose_main([str(data), "--model", str(model_path), "--out", str(out), "--quiet", "--no-figures"]) == 0
        reps.append(json.loads((out / "report.json").read_text()))
    bag, csv = reps
    assert bag["data"]["columns"]["input"] == "/piezo/u" and bag["data"]["fs_hz"] == pytest.approx(FS)
    assert _found(bag) == _found(csv) and _found(bag)[0] == "creep"
    assert bag["final"]["heldout_rmse_um"] == pytest.approx(csv["final"]["heldout_rmse_um"], rel=1e-6)
    assert bag["final"]["heldout_rmse_um"] < 0.9 * bag["mismatch"]["nominal_rmse_heldout_um"]


def test_heldout_file(tmp_path, nominal, capsys):
    """--heldout FILE: DATA fitted whole, the other file (other excitation, re-zeroed sensor) held out whole."""
    from piezo_control.core.modelfile import dump_model
    from piezo_control.tools.diagnose.synth import excitation
    model_path = tmp_path / "nominal10k.yaml"
    dump_model(nominal, model_path)
    creep = [{"type": "creep", "gains": [0.01, 0.01], "time_constants_s": [0.02, 0.25]}]
    fit = record(nominal, creep, excitation("A", FS, 1.0, 3), FS, 0.004, seed=21)
    held = record(nominal, creep, excitation("B", FS, 1.0, 3), FS, 0.004, seed=22)
    held.d = held.d + 0.35                                  # the sensor re-zeroed between the runs
    _csv(tmp_path / "a.csv", fit)
    _csv(tmp_path / "b.csv", held)
    out = tmp_path / "out"
    assert diagnose_main([str(tmp_path / "a.csv"), "--heldout", str(tmp_path / "b.csv"), "--model", str(model_path),
                          "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    seg = rep["segments"]
    assert seg["fit_s"] == pytest.approx([0.0, 1.0]) and seg["heldout_file"].endswith("b.csv")
    assert _found(rep) == ["creep"]
    f = rep["findings"][0]
    assert f["heldout_rmse_after"] < 0.6 * f["heldout_rmse_before"]
    # the held-out file's own offset is removed: its held-out error is not the 0.35 µm step
    assert rep["mismatch"]["nominal_rmse_heldout_um"] < 0.1
    assert rep["final"]["heldout_rmse_um"] < 0.006
    assert "held-out file" in (out / "report.md").read_text()
    # a held-out file at another rate: one error line, nothing written
    np.savetxt(tmp_path / "c.csv", np.column_stack([held.t * 2, held.u, held.d]), delimiter=",", header="t,u,d", comments="")
    _bad(tmp_path, capsys, [str(tmp_path / "a.csv"), "--heldout", str(tmp_path / "c.csv"), "--model", str(model_path)],
         "Hz")


def _bad(tmp_path, capsys, argv, word):
    out = tmp_path / "out_bad"
    rc = diagnose_main(argv + ["--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 1
    assert len(err.splitlines()) == 1 and err.startswith("piezo-diagnose: error:"), err
    assert word in err, err
    assert not out.exists() or not any(out.iterdir())
    assert not list(tmp_path.glob(".out_bad.*"))


def test_bad_inputs(tmp_path, capsys, nominal):
    from piezo_control.core.modelfile import dump_model
    mp = tmp_path / "m.yaml"
    dump_model(nominal, mp)
    n = 2000
    t = np.arange(n) / FS
    good_u = 5 + 4 * np.sin(2 * np.pi * 5 * t)

    def write(name, u, d, tcol=t):
        p = tmp_path / name
        np.savetxt(p, np.column_stack([tcol, u, d]), delimiter=",", header="t,u,d", comments="")
        return str(p)

    _bad(tmp_path, capsys, [write("flat.csv", np.full(n, 3.0), np.sin(t)), "--model", str(mp)], "constant")
    _bad(tmp_path, capsys, [write("short.csv", good_u[:300], np.sin(t[:300]), t[:300]), "--model", str(mp)], "at least")
    d = np.sin(t)
    d[700] = np.nan
    _bad(tmp_path, capsys, [write("nan.csv", good_u, d), "--model", str(mp)], "NaN")
    _bad(tmp_path, capsys, [write("ok.csv", good_u, np.sin(t)), "--model", str(mp), "--sample-rate", "2000"], "sample-rate")
    p = tmp_path / "norate.csv"
    np.savetxt(p, np.column_stack([good_u, np.sin(t)]), delimiter=",", header="u,d", comments="")
    _bad(tmp_path, capsys, [str(p), "--model", str(mp), "--sample-rate", "2000"], "2000 Hz")
    bad_model = tmp_path / "bad.yaml"
    bad_model.write_text("format: piezo-model/1\nblocks:\n  - {type: warp_drive}\n")
    _bad(tmp_path, capsys, [write("ok2.csv", good_u, np.sin(t)), "--model", str(bad_model)], "unknown type")
    _bad(tmp_path, capsys, [write("ok3.csv", good_u, np.sin(t)), "--model", str(tmp_path / "missing.yaml")], "no such file")
    _bad(tmp_path, capsys, [write("ok4.csv", good_u, np.sin(t)), "--model", str(mp), "--output", "z"], "no output column")


# --- real data: yan9a's PICMA P-885 stack (see test/data/yan9a_picma_P885_stack/SOURCE.txt) -----------

@pytest.fixture(scope="module")
def yan9a_files():
    """(the model identified on Model_Vi_Do.dat, the test record, the identification record)."""
    return load_real(REAL)


@pytest.fixture(scope="module")
def yan9a(yan9a_files):
    model, test, _ = yan9a_files
    rep, aug, _ = diagnose(test, model)
    return model, test, rep, aug


def test_real_record_diagnosed(yan9a):
    """The static model identified on the 1 Hz file, on the other file: its own parameters refitted (gain,
    width: the test file's amplitudes differ) carry over to the held-out part; no catalog effect is
    claimed unless its joint model beats that refitted nominal on held-out data (issue 11)."""
    model, test, rep, aug = yan9a
    assert rep["verdict"] == "mismatch"
    se = rep["nominal_shape_error"]
    assert se["detected"] and se["heldout_rmse_after"] < 0.85 * se["heldout_rmse_before"]
    assert rep["parameter_error"]["detected"]
    if rep["findings"]:
        assert rep["joint_test"]["accepted"]
    assert rep["final"]["heldout_rmse_um"] < rep["mismatch"]["nominal_rmse_heldout_um"]
    assert not rep["unexplained"]["augmented_worse_than_nominal_on_heldout"]
    Plant(aug)                                   # the augmented model runs


@pytest.mark.parametrize("n", [2, 3])
def test_real_record_injected_delay_is_named(yan9a, n):
    """A delay of n samples added to the measured displacement, on top of what the real record already
    shows (diagnosed against the model augmented from the untouched record): real noise, real hysteresis."""
    model, test, rep0, aug = yan9a
    rep, _, _ = diagnose(inject_delay(test, n), aug)
    f = rep["findings"][0]
    names = {f["effect"], *f["ambiguous_with"]}
    assert "time_delay" in names, (f["effect"], f["ambiguous_with"])
    if f["effect"] == "time_delay":
        # the injected delay plus the record's own lag of 1-2 samples, which the untouched record's diagnosis
        # does not claim (not significant there on its own)
        assert n - 0.6 < f["parameters"]["delay_s"]["value"] * 200.0 < n + 2.5


def test_real_record_injected_drift_is_named(yan9a):
    model, test, rep0, aug = yan9a
    rep, _, _ = diagnose(inject_block(test, {"type": "thermal_drift", "slope_um_per_s": 0.02}, on_displacement=False), aug)
    assert "thermal_drift" in _found(rep)
    f = next(f for f in rep["findings"] if f["effect"] == "thermal_drift")
    # the injection plus the record's own slow drift (about +5 nm/s, not claimed on the untouched record)
    assert 0.018 < f["parameters"]["slope_um_per_s"]["value"] < 0.03
    lo, hi = f["parameters"]["slope_um_per_s"]["ci95"]
    assert lo < f["parameters"]["slope_um_per_s"]["value"] < hi and hi - lo < 0.02


def test_real_files_disagree_and_no_losing_effect_is_reported(yan9a, yan9a_files):
    """Fitted on the test file, the identification file held out whole: what the test file asks for (other
    gains and widths) makes the identification file worse, so the nominal's parameters stay as they are
    (parametrisation "fixed"), and whatever is reported beats the nominal on the held-out file."""
    model, test, train = yan9a_files
    rep, _, _ = diagnose(test, model, heldout=train)
    assert rep["segments"]["heldout_file"].endswith("Model_Vi_Do.dat")
    u = rep["unexplained"]
    # the nominal was identified on the held-out file: there it is within 10 % of its identification RMSE
    assert abs(u["heldout_rmse_nominal_um"] - model["identification"]["mpi"]["rmse_um"]) < 0.1 * model["identification"]["mpi"]["rmse_um"]
    se = rep["nominal_shape_error"]
    assert se["parametrisation"] == "fixed" and not se["detected"]
    assert se["refit_heldout_rmse_um"] > 1.5 * se["heldout_rmse_before"]      # the refit does not carry over
    assert not rep["parameter_error"]["detected"]
    if rep["findings"]:
        assert rep["joint_test"]["accepted"]
    assert not u["augmented_worse_than_nominal_on_heldout"]
    assert u["heldout_rmse_um"] <= u["heldout_rmse_nominal_um"]


def _f(effect, amb=(), rnd=1):
    return {"effect": effect, "ambiguous_with": list(amb), "round": rnd, "summary": effect, "parameters": {},
            "variant": "", "heldout_rmse_before": 2.0, "heldout_rmse_after": 1.0, "evidence": {"decision": "accepted"}}


def test_merge_findings_creep_and_drift_under_a_steady_mean():
    from piezo_control.tools.diagnose.engine import _merge_findings
    fs = [_f("creep", ["thermal_drift"]), _f("sensor_lowpass", rnd=2), _f("thermal_drift", ["sensor_lowpass", "time_delay"], 3)]
    out = _merge_findings([dict(f) for f in fs], steady=True)
    # the drift is part of the creep finding (the record cannot separate them), not a finding of its own
    assert [f["effect"] for f in out] == ["creep", "sensor_lowpass"]
    assert out[0]["ambiguous_with"] == ["thermal_drift"] and [g["effect"] for g in out[0]["also"]] == ["thermal_drift"]
    # with a change of the input's mean the two are separable: both stay findings; the drift's ambiguity with the
    # lag family goes where a lag was itself accepted (an addition, not an alternative), not within the family
    out = _merge_findings([dict(f) for f in fs], steady=False)
    assert [f["effect"] for f in out] == ["creep", "sensor_lowpass", "thermal_drift"]
    assert out[2]["ambiguous_with"] == ["time_delay"] and "also" not in out[0]
    lag = _merge_findings([_f("time_delay", ["sensor_lowpass"]), _f("sensor_lowpass", rnd=2)], steady=False)
    assert lag[0]["ambiguous_with"] == ["sensor_lowpass"]


def test_describe_linear_drift_has_no_warm_up():
    from piezo_control.tools.diagnose.describe import describe
    s = describe("thermal_drift", {"type": "thermal_drift", "slope_um_per_s": 0.00105, "warmup_um": 0.0,
                                   "warmup_time_constant_s": 600.0}, None)
    assert "1.05 nm/s" in s and "warm-up" not in s
    s = describe("thermal_drift", {"type": "thermal_drift", "slope_um_per_s": 0.0, "warmup_um": 0.04,
                                   "warmup_time_constant_s": 2.0}, None)
    assert "warm-up of 40 nm with a 2 s time constant" in s and "nm/s" not in s


@pytest.mark.parametrize("effects", [[], [{"type": "creep", "gains": [0.003], "time_constants_s": [0.1]},
                                          {"type": "sensor_lowpass", "cutoff_hz": 3000.0, "order": 1}]])
def test_shape_jacobian_against_central_differences(nominal, u, effects):
    """J's weight and polynomial columns (exact with nothing after the mpi, forward differences otherwise)
    against central differences of the whole simulation, on a record with a held-out file (junction rows)."""
    from piezo_control.tools.diagnose.engine import Diagnosis
    rec = record(nominal, [], u, FS, 0.004, seed=3)
    half = record(nominal, [], u[: len(u) // 2], FS, 0.004, seed=5)
    dg = Diagnosis(rec, nominal, Options(), heldout=half)
    th = dg.theta0
    st = dg.state(th, effects)
    nw = len(th.weights)
    for i in (0, nw // 2, nw - 1):
        h = 1e-4 * max(abs(th.weights[i]), 1e-3)
        dw = np.zeros(nw)
        dw[i] = h
        col = (dg._sim(th.moved(dw, {}), effects) - dg._sim(th.moved(-dw, {}), effects)) / (2 * h)
        np.testing.assert_allclose(st.J[:, 1 + i], col, rtol=0, atol=1e-5 * np.max(np.abs(col)))


def test_lag_member_difference_is_the_second_order_term(nominal, u):
    """A delay against a first-order filter of the same lag, on a sine: A/sqrt(2) |e^(-iwt) - 1/(1+iwt)|."""
    from piezo_control.tools.diagnose.engine import Diagnosis
    rec = record(nominal, [], u, FS, 0.004, seed=3)
    dg = Diagnosis(rec, nominal, Options())
    n = dg.n
    f0 = 50 * FS / n                                   # a whole number of periods: no leakage
    d = 2.0 * np.sin(2 * np.pi * f0 * np.arange(n) / FS)
    for tau in (2e-5, 2e-4):
        w = 2 * np.pi * f0
        want = 2.0 / np.sqrt(2) * abs(np.exp(-1j * w * tau) - 1 / (1 + 1j * w * tau))
        assert dg.lag_member_difference(d, tau) == pytest.approx(want, rel=1e-6)
    # small omega tau: the difference is the second-order term (w tau)^2 / 2 of the amplitude
    tau = 2e-5
    assert dg.lag_member_difference(d, tau) == pytest.approx(2.0 / np.sqrt(2) * (w * tau) ** 2 / 2, rel=1e-3)


def test_chain_reuses_a_prefix_of_blocks_with_the_same_numbers():
    """Chain._run_specs keeps the last call's block outputs: a second simulation that changes only the last
    block (a sensor filter after a creep) starts from the kept creep output.  The result must be exactly a
    fresh chain's, and changing an earlier block must not reuse anything after it."""
    fs = 10000.0
    m = load_model("model_seed000_nominal.yaml")
    u = two_part(fs, 1.0, 0)
    creep = {"type": "creep", "gains": [0.01, 0.02], "time_constants_s": [0.02, 0.3]}
    lp = lambda f: {"type": "sensor_lowpass", "cutoff_hz": f, "order": 1}
    c = Chain(m, fs)
    H = c.base_operators(u)             # as the diagnosis passes them: the mpi output is then kept too
    c.simulate(u, None, [creep, lp(2000.0)], H=H)
    for effects in ([creep, lp(900.0)], [{**creep, "gains": [0.02, 0.02]}, lp(900.0)], [lp(900.0)]):
        np.testing.assert_array_equal(c.simulate(u, None, effects, H=H), Chain(m, fs).simulate(u, None, effects))


def _linear_nominal(fs=10000.0):
    """The seed-000 nominal with its mpi replaced by the mpi's large-signal gain: a model with no hysteresis."""
    import copy
    m = load_model("model_seed000_nominal.yaml")
    m["sample_rate_hz"] = fs
    lin = copy.deepcopy(m)
    i = [b["type"] for b in lin["blocks"]].index("mpi")
    mpi = lin["blocks"][i]
    lin["blocks"][i] = {"type": "linear", "num": [float(np.sum(mpi["weights"])) * mpi["poly"][1]], "den": [1.0]}
    return m, lin


def test_hysteresis_is_named_for_a_linear_nominal_on_bouc_wen_truth_and_offered_only_to_nominals_without_one():
    """The catalog's ``hysteresis`` (issue 16) on a record whose loop comes from tools.independent's Bouc-Wen
    (RK4; another family than the play operators fitted) after the linear nominal; a null record on the
    same nominal stays consistent; and an mpi nominal is never offered the effect."""
    from piezo_control.tools.identification.data import Record
    from piezo_control.tools.independent import BoucWen
    fs = 10000.0
    m, lin = _linear_nominal(fs)
    u = two_part(fs, 2.0, 3)
    d = BoucWen(d_p=1.0, A=0.2, beta=0.15, gamma=0.05, fs=fs).run(Chain(lin, fs).simulate(u))
    rec = Record(t=np.arange(len(u)) / fs, u=u, d=d + 0.004 * np.random.default_rng(5).standard_normal(len(u)), fs=fs)
    rep, aug, _ = diagnose(rec, lin, Options())
    f = rep["findings"][0]
    assert f["effect"] == "hysteresis"
    assert f["heldout_rmse_after"] < 0.4 * f["heldout_rmse_before"]          # measured 0.165 / 0.603
    assert "hysteresis" in [b["type"] for b in aug["blocks"]]
    null, _, _ = diagnose(record(lin, [], u, fs, 0.004, seed=5), lin, Options())
    assert null["verdict"] == "consistent" and not null["findings"]
    rep_mpi, _, _ = diagnose(record(m, [{"type": "electrostriction", "coeff_per_um": 4e-4}], u, fs, 0.004, seed=5), m,
                             Options())
    offered = {c["effect"] for r in rep_mpi["candidates"] for c in r["candidates"]}
    assert "hysteresis" not in offered and "electrostriction" in offered
