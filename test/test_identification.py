"""piezo-identify and piezo-sim predict: round trips on simulated stages, bad input, real data.

Round trips (tolerances stated in each test):
* a strict stage (identifiable amplifier 2.5 kHz / 0.8 and PEA 4 kHz / 0.3, the nominal MPI, no creep,
  no sensor, no noise): G_VA's k, wn, zeta within 0.5 %, G_PEA's wn, zeta within 3 %, the model's
  displacement within 10 nm (slow sine) / 20 nm (sweep) and 25 nm on an input it was not fitted on;
* the seed-000 stage (config/stage_seed000.yaml: creep, temperature law, 5 kHz sensor, 4 nm noise,
  plus 0.05 V noise on U): k1 within 0.5 %, MPI within 30 nm, the whole model within 80 nm on the
  sweep; the identified inverse, loaded by the feedforward node's core, tracks better than the nominal.
"""
import copy
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from piezo_control.tools.identification import cli as ident_cli
from piezo_control.tools.identification.data import Columns, DataError, Record, load_record
from piezo_control.tools.identification.linear_fit import b1_of
from piezo_control.tools.identification.mpi_fit import fit_mpi_rows, operator_matrix
from piezo_control.tools.identification.pipeline import Options, identify
from piezo_control.tools.identification.segments import split_record
from piezo_control.tools.identification.synth import identification_records, simulate_record, slow_sine, write_csv
from piezo_control.core.modelfile import check_model, compensator_parts, find_block, load_model
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI
from piezo_control.tools import sim_cli as sim_cli
from piezo_control.core.plant import Plant

FS = 25000.0
# a copy of ../shared/data/real/yan9a_picma_P885_stack (MIT; SOURCE.txt kept beside it) so CI has it
REAL = Path(__file__).resolve().parent / "data" / "yan9a_picma_P885_stack"


def strict_stage() -> dict:
    nominal = load_model("config/model_seed000_nominal.yaml")
    mpi = {k: v for k, v in find_block(nominal, "mpi").items()}
    return {"format": "piezo-model/1", "sample_rate_hz": FS, "blocks": [
        {"type": "amplifier", "gain": 15.0, "natural_freq_hz": 2500.0, "damping": 0.8, "input_limits_v": [0.0, 10.0]},
        {"type": "pea_dynamics", "gain": 1.0, "natural_freq_hz": 4000.0, "damping": 0.3},
        mpi], "limits": {"amplifier_input_v": [0.0, 10.0], "pea_v": [0.0, 150.0]}}


def as_record(r: dict, with_U=True, source="sim") -> Record:
    return Record(t=r["t"], u=r["u"], d=r["d"], U=r["U"] if with_U else None, fs=FS, source=source)


def predict(model: dict, u: np.ndarray, fs=FS) -> np.ndarray:
    """The model's d[k] for u[0..k-1] (recorder sampling), via the plant, from rest."""
    p = Plant(copy.deepcopy(model), sample_rate_hz=fs)
    d0, _ = p.initial_output()
    d, _ = p.run(u[:-1])
    return np.concatenate([[d0], d])


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def strict():
    model = strict_stage()
    recs = identification_records(model, slow_cycles=2.0)
    ident, rep = identify([as_record(r) for r in recs], Options(structure="amplifier+mpi+pea"))
    return model, recs, ident, rep


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    """The seed-000 stage through the command line: CSV files -> piezo-identify -> MODEL.yaml."""
    d = tmp_path_factory.mktemp("stage")
    model = load_model("config/stage_seed000.yaml")
    recs = identification_records(model, slow_cycles=2.0, U_noise_std=0.05)
    write_csv(d / "slow.csv", recs[0])
    write_csv(d / "sweep.csv", recs[1])
    out = d / "model.yaml"
    rc = ident_cli.main([str(d / "slow.csv"), str(d / "sweep.csv"), "--structure", "amplifier+mpi+pea",
                         "--out", str(out), "--quiet", "--report-json", str(d / "report.json")])
    assert rc == 0
    return model, recs, load_model(out), d


# --- round trips ------------------------------------------------------------------------------

def test_strict_round_trip_recovers_the_preset(strict):
    model, recs, ident, rep = strict
    check_model(ident)
    amp = SecondOrder.from_dict(find_block(ident, "amplifier"))
    pea = SecondOrder.from_dict(find_block(ident, "pea_dynamics"))
    assert amp.gain == pytest.approx(15.0, rel=5e-3)
    assert amp.natural_freq_rad_s / (2 * math.pi) == pytest.approx(2500.0, rel=5e-3)
    assert amp.damping == pytest.approx(0.8, rel=5e-3)
    assert rep["amplifier_fit"]["accuracy_pct"] > 99.9
    assert pea.gain == 1.0                              # by construction (MPI identified with G_PEA = 1)
    assert pea.natural_freq_rad_s / (2 * math.pi) == pytest.approx(4000.0, rel=0.03)
    assert pea.damping == pytest.approx(0.3, rel=0.03)
    # the MPI as a function (its thresholds are not the preset's, so compare outputs)
    assert rep["mpi"]["rmse_um"] < 0.010 and rep["mpi"]["accuracy_pct"] > 99.8
    assert rep["model_fit"]["slow"]["rmse_um"] < 0.010
    assert rep["model_fit"]["sweep"]["rmse_um"] < 0.020 and rep["model_fit"]["sweep"]["accuracy_pct"] > 99.5
    # an input it was not fitted on: 7 Hz + 40 Hz inside 1..9 V, through the plant node's core
    t = np.arange(int(0.5 * FS)) / FS
    u = 5 + 2.5 * np.sin(2 * np.pi * 7 * t) + 1.5 * np.sin(2 * np.pi * 40 * t)
    d_true, d_id = predict(model, u), predict(ident, u)
    k0 = len(u) // 4
    e = d_true[k0:] - d_id[k0:]
    assert rms(e - e.mean()) < 0.025, rms(e - e.mean())
    assert abs(e.mean() - ident["identification"]["output_offset_um"]) < 0.02   # the offset left out of the model


def test_seed000_stage_round_trip_through_the_cli(stage):
    model, recs, ident, d = stage
    rep = ident["identification"]
    assert rep["structure"] == "amplifier+mpi+pea" and rep["U_recorded"]
    amp = SecondOrder.from_dict(find_block(ident, "amplifier"))
    true_amp = SecondOrder.from_dict(find_block(model, "amplifier"))
    assert amp.gain == pytest.approx(true_amp.gain, rel=5e-3)
    # Eq. 8's poles (16.6 kHz, 20 MHz) are beyond what a 25 kHz record shows: reported, not claimed
    assert "wn, zeta" in rep["amplifier_fit"]["identifiable"] or "gain only" in rep["amplifier_fit"]["identifiable"]
    assert rep["amplifier_fit"]["rmse_v"] < 0.06                      # ~ the 0.05 V noise added to U
    assert rep["mpi"]["rmse_um"] < 0.030 and rep["mpi"]["accuracy_pct"] > 99.5
    assert rep["model_fit"]["sweep"]["rmse_um"] < 0.080 and rep["model_fit"]["sweep"]["accuracy_pct"] > 99.0
    # the run time is reported (piezo-identify prints it per stage and in total; README: 1.5-3 s), not
    # bounded here: a wall-clock limit is a benchmark that a loaded 2-core machine fails
    assert rep["total_s"] > 0
    assert (d / "report.json").exists()
    # the file is what the plant node and the feedforward node load
    Plant(ident)
    g_va, g_pea, inv = compensator_parts(ident)
    assert g_va.gain * g_pea.gain == pytest.approx(true_amp.gain, rel=5e-3)
    assert ident["limits"]["amplifier_input_v"] == [0.0, 10.0]
    assert ident["limits"]["pea_v"][1] == pytest.approx(150.0, rel=5e-3)
    assert "piezo-identify" in ident["provenance"] and "offset" in ident["provenance"]


def ff_rmse(model_path, f=20.0):
    from piezo_control.core.scenario import load_scenario
    from piezo_control.core.engine import run_scenario
    sc = load_scenario([], ["feedback.mode:=FF", f"feedforward.model:={model_path}", f"trajectory.frequency:={f}",
                            f"feedforward.trajectory_frequency:={f}", "piezo_launch.duration_s:=0.2"])
    rec = run_scenario(sc)
    k0 = rec.n // 2
    return rms(rec.signals["reference"][k0:] - rec.signals["displacement"][k0:])


def test_identified_inverse_tracks_at_least_as_well_as_the_nominal(stage):
    _, _, _, d = stage
    for f in (20.0, 100.0):
        nominal, identified = ff_rmse("model_seed000_nominal.yaml", f), ff_rmse(str(d / "model.yaml"), f)
        print(f"FF at {f:g} Hz: nominal {nominal:.4f} um, identified {identified:.4f} um")
        assert identified <= nominal, (f, nominal, identified)


def test_from_u_and_d_alone(stage):
    """Most rigs record u and d only: k1 assumed, all dynamics through the inverse (seed 000 notes)."""
    model, recs, _, _ = stage
    ident, rep = identify([as_record(r, with_U=False) for r in recs], Options(structure="amplifier+mpi+pea"))
    assert rep["amplifier_gain_assumed"] and not rep["U_recorded"]
    assert find_block(ident, "amplifier")["num"][0] / find_block(ident, "amplifier")["den"][2] == pytest.approx(15.0)
    assert rep["mpi"]["rmse_um"] < 0.030
    assert rep["model_fit"]["sweep"]["rmse_um"] < 0.080
    # the lumped dynamics' low-frequency delay = amplifier + PEA + sensor lag of the stage (~48 us)
    pea = SecondOrder.from_dict(find_block(ident, "pea_dynamics"))
    assert 30e-6 < b1_of(pea) < 70e-6


def test_one_file_and_bag(strict, tmp_path):
    """Slow sine then sweep in one record, read back from a bag: the same model as from the record."""
    from piezo_control.tools.bag import BagWriter
    model, _, two_file, _ = strict
    rec = identification_records(model, slow_cycles=2.0, one_file=True)[0]
    sp = split_record(rec["u"], FS)
    assert sp.slow.n / FS == pytest.approx(2.0, abs=0.05) and sp.sweep.n / FS == pytest.approx(1.0, abs=0.05)
    assert sp.slow_hz == pytest.approx(1.0, rel=0.02) and sp.band_hz[1] > 900
    t_ns = np.round(np.arange(len(rec["u"])) * 1e9 / FS).astype(np.int64)
    with BagWriter(tmp_path / "bag") as w:
        for topic, key in (("/piezo/u", "u"), ("/piezo/displacement", "d"), ("/piezo/amplified_voltage", "U")):
            w.add_topic(topic, "std_msgs/msg/Float64")
            w.write_many_float64(topic, rec[key], t_ns)
    back = load_record(tmp_path / "bag")
    for key in ("u", "d", "U"):
        np.testing.assert_array_equal(getattr(back, key), rec[key])
    assert back.fs == FS and back.columns["input"] == "/piezo/u"
    out = tmp_path / "m.yaml"
    assert ident_cli.main([str(tmp_path / "bag"), "--structure", "amplifier+mpi+pea", "--out", str(out), "--quiet"]) == 0
    rep = load_model(out)["identification"]
    assert rep["model_fit"]["sweep"]["rmse_um"] < 0.020
    for key in ("amplifier", "pea"):
        a, b = rep[key], two_file["identification"][key]
        assert a["natural_freq_khz"] == pytest.approx(b["natural_freq_khz"], rel=0.03)


# --- piezo-sim predict ------------------------------------------------------------------------

def test_predict_writes_t_u_d_dpred(stage, tmp_path, capsys):
    model, _, ident, d = stage
    t = np.arange(int(0.3 * FS)) / FS
    u = 5 + 3 * np.sin(2 * np.pi * 10 * t)
    val = simulate_record(model, u)
    write_csv(tmp_path / "val.csv", val)
    out = tmp_path / "pred.csv"
    assert sim_cli.main(["predict", str(d / "model.yaml"), str(tmp_path / "val.csv"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "prediction RMSE:" in text
    got = float(text.split("prediction RMSE:")[1].split()[0])
    with open(out) as f:
        assert f.readline().strip() == "t,u,d,d_pred"
    a = np.loadtxt(out, delimiter=",", skiprows=1)
    np.testing.assert_allclose(a[:, 2], val["d"], atol=1e-8)
    assert rms(a[:, 3] - a[:, 2]) == pytest.approx(got, rel=1e-5)
    assert got < 0.08
    # bad data: an error line and no output file
    bad = tmp_path / "bad.csv"
    bad.write_text("t,u,x\n" + "".join(f"{k / FS},{k % 7},{k}\n" for k in range(100)))
    out2 = tmp_path / "pred2.csv"
    assert sim_cli.main(["predict", str(d / "model.yaml"), str(bad), "--out", str(out2)]) == 1
    err = capsys.readouterr().err
    assert "piezo-sim: error:" in err and "no output column 'd'" in err and not out2.exists()


# --- bad input: a clear error naming the problem, no model written ------------------------------

def _csv(path, header, rows):
    path.write_text((header + "\n" if header else "") + "".join(",".join(f"{v:.9g}" for v in r) + "\n" for r in rows))
    return path


def _good_rows(n=4000, fs=2000.0, f=1.0):
    t = np.arange(n) / fs
    u = 5 - 5 * np.cos(2 * np.pi * f * t)
    d = 1.7 * u + 0.1 * np.sin(2 * np.pi * f * t)
    return np.column_stack([t, u, d])


@pytest.mark.parametrize("case, words", [
    ("missing_column", ["no output column 'd'", "columns: t, u, x"]),
    ("nan", ["'d'", "1 NaN/inf", "first at sample 17"]),
    ("too_few", ["too few samples (10"]),
    ("constant", ["constant", "does not excite the model"]),
    ("nonuniform", ["not uniformly sampled"]),
    ("rate", ["--sample-rate 1000 Hz does not match"]),
    ("no_header", ["no header row"]),
    ("no_sweep", ["needs a swept sine", "does not excite"]),
    ("no_slow", ["no slow sine"]),
    ("short_slow", ["at least one full cycle"]),
    ("structure", ["unknown structure 'pea'"]),
    ("limits", ["outside the amplifier input range"]),
    ("missing_file", ["no such file"]),
])
def test_bad_input_is_one_clear_error_and_no_file(tmp_path, capsys, case, words):
    rows = _good_rows()
    p = tmp_path / "data.csv"
    args, structure = [], "mpi"
    if case == "missing_column":
        _csv(p, "t,u,x", rows)
    elif case == "nan":
        rows[17, 2] = np.nan
        _csv(p, "t,u,d", rows)
    elif case == "too_few":
        _csv(p, "t,u,d", rows[:10])
    elif case == "constant":
        rows[:, 1] = 5.0
        _csv(p, "t,u,d", rows)
    elif case == "nonuniform":
        rows[100:, 0] += 0.01
        _csv(p, "t,u,d", rows)
    elif case == "rate":
        _csv(p, "t,u,d", rows)
        args = ["--sample-rate", "1000"]
    elif case == "no_header":
        _csv(p, None, rows)
    elif case == "no_sweep":
        _csv(p, "t,u,d", rows)
        structure = "amplifier+mpi+pea"
    elif case == "no_slow":
        _csv(p, "t,u,d", _good_rows(f=50.0))
    elif case == "short_slow":
        _csv(p, "t,u,d", rows[:2400])            # 1.2 cycles: warm-up (0.5) + less than one cycle
    elif case == "structure":
        _csv(p, "t,u,d", rows)
        structure = "pea"
    elif case == "limits":
        rows[:, 1] *= 2
        _csv(p, "t,u,d", rows)
    elif case == "missing_file":
        p = tmp_path / "nothere.csv"
    out = tmp_path / "model.yaml"
    rc = ident_cli.main([str(p), "--structure", structure, "--out", str(out), "--quiet", *args])
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith("piezo-identify: error:") and err.count("\n") == 1, err
    for w in words:
        assert w in err, err
    assert not out.exists() and not list(tmp_path.glob("model.yaml*"))


def test_usage_error_exit_code_1(tmp_path):
    with pytest.raises(SystemExit) as e:
        ident_cli.main([str(tmp_path / "x.csv"), "--out", str(tmp_path / "m.yaml")])     # no --structure
    assert e.value.code == 1


def test_console_script_runs(tmp_path):
    exe = Path(sys.executable).with_name("piezo-identify")
    if not exe.exists():
        pytest.skip("console script not installed")
    p = _csv(tmp_path / "d.csv", "t,u,d", _good_rows())
    r = subprocess.run([str(exe), str(p), "--structure", "mpi", "--out", str(tmp_path / "m.yaml")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "MPI" in r.stdout and "RMSE" in r.stdout and (tmp_path / "m.yaml").exists()


# --- formats and pieces -----------------------------------------------------------------------

def test_formats_headerless_numbers_npz_npy(tmp_path):
    rows = _good_rows(n=600)
    dat = tmp_path / "x.dat"
    dat.write_text("".join("\t".join(f"{v:.9g}" for v in (r[1], 0.0, 0.0, r[2] - 100.0)) + "\n" for r in rows))
    r = load_record(dat, Columns(input="1", output="4", sample_rate=2000.0))
    np.testing.assert_allclose(r.d, rows[:, 2] - 100.0, atol=1e-6)
    assert r.fs == 2000.0 and r.U is None
    with pytest.raises(DataError, match="no time column and no --sample-rate"):
        load_record(dat, Columns(input="1", output="4"))
    np.savez(tmp_path / "x.npz", time=rows[:, 0], volts=rows[:, 1], um=rows[:, 2])
    r = load_record(tmp_path / "x.npz", Columns(time="time", input="volts", output="um"))
    assert r.fs == pytest.approx(2000.0)
    np.save(tmp_path / "x.npy", rows)
    r = load_record(tmp_path / "x.npy", Columns(time="1", input="2", output="3", output_unit="nm"))
    np.testing.assert_allclose(r.d, rows[:, 2] * 1e-3)
    # a header row, a column by number
    _csv(tmp_path / "h.csv", "time,volts,disp", rows)
    r = load_record(tmp_path / "h.csv", Columns(time="time", input="2", output="disp"))
    assert r.columns == {"time": "time", "input": "volts", "output": "disp"}


def test_fit_mpi_rows_exact_on_its_own_structure():
    r = [0.0, 10.0, 20.0, 30.0]
    true = MPIParams(r, [0.5, 0.2, 0.1, 0.05], {1: 1.0, 3: -2e-4})
    x = slow_sine(2000.0, cycles=2, u_range=(0.0, 80.0))
    y = ModifiedPI(true).run(x) + 3.0
    p, c0, rep = fit_mpi_rows(operator_matrix(x, r), y, r, (1, 3), offset=True)
    assert c0 == pytest.approx(3.0, abs=1e-6) and rep["rmse"] < 1e-6
    np.testing.assert_allclose(p.weights, true.weights, rtol=1e-5)
    assert p.poly[3] == pytest.approx(-2e-4, rel=1e-4)


def test_negative_sensor_sign_and_offset():
    """A sensor that reads -d + 40 um: identified on -d, with output_sign -1 and the offset recorded."""
    model = strict_stage()
    model["blocks"] = [b for b in model["blocks"] if b["type"] == "mpi"]
    fs = 2000.0
    rec = simulate_record(model, slow_sine(fs, cycles=3), fs)
    r = Record(t=rec["t"], u=rec["u"], d=40.0 - rec["d"], fs=fs)
    ident, rep = identify([r], Options(structure="mpi"))
    assert rep["output_sign"] == -1 and rep["output_offset_um"] == pytest.approx(40.0, abs=0.1)
    assert rep["model_fit"]["slow"]["rmse_um"] < 0.01


# --- real data ----------------------------------------------------------------------------------

def test_real_data_picma_p885(tmp_path, capsys):
    """yan9a/DiscreteBacklashOperator (SOURCE.txt): 200 Hz, col 1 = u [V], col 5 = capacitive sensor [µm]."""
    out = tmp_path / "p885.yaml"
    rc = ident_cli.main([str(REAL / "Model_Vi_Do.dat"), "--structure", "mpi", "--input", "1", "--output", "5",
                         "--sample-rate", "200", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    m = load_model(out)
    rep = m["identification"]
    print(text)
    assert rep["mpi"]["rmse_um"] < 0.30 and rep["mpi"]["accuracy_pct"] > 98.0     # ~45 um p-p; measured 0.236
    assert rep["amplifier_gain_assumed"] and rep["output_sign"] == 1
    assert -135 < rep["output_offset_um"] < -120                                  # the sensor's raw offset
    Plant(m)
    compensator_parts(m)
    # the model on the other recording (growing 1 Hz sine, sent with and without compensation)
    assert sim_cli.main(["predict", str(out), str(REAL / "Test_Vi_Do_Di.dat"), "--input", "1", "--output", "5",
                         "--sample-rate", "200", "--skip", "1"]) == 0
    text = capsys.readouterr().out
    got = float(text.split("prediction RMSE:")[1].split()[0])
    print(text)
    assert got < 0.6                                                               # measured 0.409
