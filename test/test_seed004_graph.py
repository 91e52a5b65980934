"""Seed 004 in the graph: the fxnlms prefilter reads the measured displacement (engine, batch fallback, ROS
graph), the model file's units and output range, the feedback's limits from a kV model, piezo-identify's
mpi-one-sided-inverse structure."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from piezo_control.core.batch_engine import run_batch
from piezo_control.core.engine import GraphCores, run_scenario
from piezo_control.core.modelfile import ModelFileError, load_model, load_spec
from piezo_control.core.models.one_sided_pi import OneSidedMPI, table_i
from piezo_control.core.scenario import load_scenario
from piezo_control.tools.bag import UNITS_KEY, bag_info, read_bag

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
ADAPTIVE = REPO / "config" / "seed004_adaptive.yaml"


def _scenario(cfg=ADAPTIVE, seconds=1.0, *extra):
    return load_scenario([cfg], [f"piezo_launch.duration_s:={seconds}", *extra])


def test_the_prefilter_is_stepped_with_the_displacement_of_its_sample():
    """Sample k: the feed-forward gets d_k, the reading the feedback also uses (the plant's output before
    command k); C adapts (its output leaves the reference) and the recording says the law's state."""
    sc = _scenario(seconds=2.0)
    g = GraphCores(sc)
    seen = []
    step = g.ff.prefilter.step_measured
    g.ff.prefilter.step_measured = lambda y, d: (seen.append(d), step(y, d))[1]
    rows = [g.step() for _ in range(sc.n_samples)]
    d_topic = np.array([r[8] for r in rows])
    np.testing.assert_array_equal(np.array(seen), d_topic)
    rec = run_scenario(sc)
    assert np.max(np.abs(rec.signals["reference_lead"] - rec.signals["reference"])) > 1e-3
    assert rec.status["prefilter"] == "ok"


def test_the_batch_engine_runs_an_adaptive_scenario_on_the_scalar_engine():
    a, b = _scenario(seconds=0.5), _scenario(REPO / "config" / "seed004_inverse.yaml", 0.5)
    ra, rb = run_batch([a, b])
    for sc, r in ((a, ra), (b, rb)):
        ref = run_scenario(sc)
        for k in ("reference_lead", "u_ff", "u", "displacement"):
            np.testing.assert_allclose(r.signals[k], ref.signals[k], rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="depends on the loop"):
        GraphCores(a).ff.run(np.zeros(3))


def test_a_diverging_adaptation_is_frozen_and_reported():
    """A step size far too large: the detector freezes C (back to 1, the inverse alone) and says so."""
    sc = _scenario(ADAPTIVE, 3.0, "feedforward.adaptive_mu_c:=0.9", "feedforward.adaptive_divergence_rms:=0.05")
    rec = run_scenario(sc)
    assert rec.status["prefilter"].startswith("diverged at sample")
    lo, hi = load_spec("model_seed004_dea.yaml").displacement_range
    assert np.all(rec.signals["reference_lead"] >= lo) and np.all(rec.signals["reference_lead"] <= hi)
    assert np.all(np.isfinite(rec.signals["u"])) and np.all(rec.signals["u"] <= 5.0)


def test_units_and_output_range_are_read_and_checked(tmp_path):
    spec = load_spec("model_seed004_dea.yaml")
    assert spec.units == {"input": "kV", "output": "mm"} and spec.displacement_range[0] == 0.0
    assert load_spec("model_seed000_nominal.yaml").units == {"input": "V", "output": "um"}
    m = yaml.safe_load((REPO / "config" / "model_seed004_dea.yaml").read_text())
    for bad, msg in (({"units": {"input": "kilovolt"}}, "units.input must be one of"),
                     ({"units": {"voltage": "kV"}}, "units must be a mapping with input and/or output"),
                     ({"output_range": [1.0, 0.0]}, "output_range must be")):
        p = tmp_path / "m.yaml"
        p.write_text(yaml.safe_dump({**m, **bad}))
        with pytest.raises(ModelFileError, match=msg):
            load_model(p)


def test_the_feedback_limits_default_to_a_kv_model_and_a_wider_one_is_refused():
    sc = _scenario(seconds=0.1)
    assert sc.params["feedback"]["amplifier_input_limits_v"] == [0.0, 5.0]
    with pytest.raises(ValueError, match="wider than the model file"):
        run_scenario(_scenario(ADAPTIVE, 0.1, "feedback.amplifier_input_limits_v:=[0.0, 10.0]"))


def test_piezo_identify_mpi_one_sided_inverse_in_kv_and_mm(tmp_path):
    """Table I's inverse as the truth, written in V and µm as a DAQ would: the model comes back in kV and mm."""
    fs = 100.0
    t = np.arange(int(40 * fs)) / fs
    y = np.interp(t, [0, 40], [1.0, 0.5]) * 0.5 * (1 - np.cos(2 * np.pi * 0.1 * t))
    y /= y.max()                      # normalised 0..1, so the record's normalisation is Table I's
    V = OneSidedMPI(table_i()).run(y)
    y_mm, v_kv = 1.6 * y, 4.0 * (V - V.min()) / np.ptp(V)          # shifted into a 0-4 kV range
    csv = tmp_path / "qs.csv"
    np.savetxt(csv, np.column_stack([t, 1000.0 * v_kv, 1000.0 * y_mm]), delimiter=",", header="t,u,d", comments="")
    out = tmp_path / "m.yaml"
    p = subprocess.run([str(BIN / "piezo-identify"), str(csv), "--structure", "mpi-one-sided-inverse",
                        "--output-unit", "um", "--model-units", "kV", "mm", "--input-limits", "0", "5", "--out",
                        str(out)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    m = load_model(out)
    assert m["units"] == {"input": "kV", "output": "mm"} and m["inverse"]["type"] == "mpi_one_sided"
    assert "RMSE" in p.stdout
    spec = load_spec(out)
    from piezo_control.core.laws.inverses import build_inverse
    inv = build_inverse(spec.inverse_type, spec.inverse)
    np.testing.assert_allclose([inv.step(x) for x in y_mm], v_kv, atol=1e-6)
    bad = subprocess.run([str(BIN / "piezo-identify"), str(csv), "--structure", "mpi-one-sided-inverse",
                          "--model-units", "kV", "mm", "--input-limits", "0", "2", "--out", str(tmp_path / "b.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "outside --input-limits" in bad.stderr
    assert not (tmp_path / "b.yaml").exists()


def test_the_adaptive_prefilter_through_the_ros_graph_equals_the_offline_engine(ros_env, tmp_path):
    ov = ["piezo_launch.duration_s:=0.8", "feedforward.adaptive_taps:=64", "feedforward.adaptive_path_taps:=128"]
    p = subprocess.run([str(BIN / "piezo-launch"), str(ADAPTIVE), *ov, "--processes", "--out", str(tmp_path)],
                       env=ros_env, cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-1000:] + p.stderr[-2000:]
    bag = read_bag(tmp_path / "bag")
    rec = run_scenario(load_scenario([ADAPTIVE], ov))
    assert rec.n == 800
    for topic in ("reference_lead", "u_ff", "u", "displacement"):
        y = bag[f"/piezo/{topic}"].values
        assert len(y) == rec.n
        assert np.max(np.abs(y - rec.signals[topic])) <= 1e-9, topic
    assert np.max(np.abs(rec.signals["reference_lead"] - rec.signals["reference"])) > 1e-4   # C adapted
    # the recorder names the topics' units in the bag's metadata, from the nominal model
    units = yaml.safe_load(bag_info(tmp_path / "bag")["custom_data"][UNITS_KEY])
    assert (units["input"], units["output"]) == ("kV", "mm") and units["model"] == "model_seed004_dea.yaml"
    assert units["topics"]["/piezo/u"] == "kV" and units["topics"]["/piezo/displacement"] == "mm"


def test_the_trajectory_is_bounded_by_the_models_reach_and_the_units_must_agree():
    sc = _scenario(seconds=0.1)
    assert sc.params["trajectory"]["model"] == sc.params["feedforward"]["model"] == "model_seed004_dea.yaml"
    hi = load_spec("model_seed004_dea.yaml").displacement_range[1]
    with pytest.raises(ValueError, match=r"the sine spans \[0.2, 2\] mm, beyond the stage's reach \[0, "):
        GraphCores(_scenario(ADAPTIVE, 0.1, "trajectory.amplitude:=0.9"))
    g = GraphCores(_scenario(ADAPTIVE, 0.1, f"trajectory.amplitude:={(hi - 0.2) / 2}"))   # at the edge: runs
    with pytest.raises(ValueError, match="beyond the stage's reach"):
        g.set_param("trajectory", "offset", 0.5)
    # a seed-000 model has no output_range: no bound, in µm as before
    assert GraphCores(load_scenario([], ["piezo_launch.duration_s:=0.001", "trajectory.amplitude:=30.0"]))
    with pytest.raises(ValueError, match=r"plant.model stage_seed000.yaml is in V -> um, but feedforward.model "
                                         r"model_seed004_dea.yaml is in kV -> mm"):
        _scenario(ADAPTIVE, 0.1, "plant.model:=stage_seed000.yaml")


def test_piezo_sim_bags_name_their_units_and_piezo_analyze_prints_them(tmp_path):
    p = subprocess.run([str(BIN / "piezo-sim"), "run", str(ADAPTIVE), "piezo_launch.duration_s:=2", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    a = subprocess.run([str(BIN / "piezo-analyze"), str(tmp_path / "bag"), "--out", str(tmp_path / "an"),
                        "--no-figures"], capture_output=True, text=True, timeout=120)
    assert a.returncode == 0, a.stderr
    assert "units: input kV, output mm (bag metadata (piezo.units))" in a.stdout
    assert "RMSE (mm)" in a.stdout and "HW (mm)" in a.stdout
    doc = yaml.safe_load((tmp_path / "an" / "metrics.json").read_text())
    assert doc["units"] == {"input": "kV", "output": "mm", "source": "bag metadata (piezo.units)", "metrics_in": "um"}
    # metrics.json's *_um are µm: 1000 x the RMSE in mm of the recorded topics
    bag = read_bag(tmp_path / "bag")
    e = bag["/piezo/reference"].values - bag["/piezo/displacement"].values
    assert doc["overall"]["rmse_um"] == pytest.approx(1e3 * np.sqrt(np.mean(e * e)), rel=1e-9)
    row = next(line for line in a.stdout.splitlines() if line.startswith("FF"))
    seg = doc["segments"][0]["rmse_um"]
    assert float(row.split()[1]) == pytest.approx(seg / 1e3, abs=1e-4)       # the table in mm
