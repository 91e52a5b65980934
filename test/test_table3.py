"""piezo-bench table3 (issue 3): the batched engine, the paper's tables, the grid and its outputs."""
import copy
import json
import math

import numpy as np
import pytest

from piezo_control.core import paper_seed000 as paper
from piezo_control.tools import table3
from piezo_control.ros.bench import main as bench_main
from piezo_control.core.modelfile import load_model
from piezo_control.core.scenario import load_scenario
from piezo_control.core.batch_engine import BatchUnsupported, run_batch
from piezo_control.core.engine import TOPICS, run_scenario
from piezo_control.core.plant import Plant


def sc(*overrides, duration=0.02):
    return load_scenario([], [*overrides, f"piezo_launch.duration_s:={duration}"])


# --- batched engine == scalar engine ------------------------------------------------------------------
def test_batched_engine_equals_scalar_engine_sample_for_sample():
    scs = [
        sc("feedback.mode:=FB", "trajectory.frequency:=100"),
        sc("feedback.mode:=FF", "trajectory.frequency:=1500", "trajectory.shape:=triangle"),
        sc("feedback.mode:=FF+PID", "trajectory.frequency:=500"),
        sc("feedback.mode:=FF+PID+UKF", "trajectory.frequency:=1200", "trajectory.shape:=triangle"),
        sc("feedback.mode:=FF+PID+UKF", "trajectory.frequency:=50"),
        sc("feedback.mode:=FF+PID+UKF", "trajectory.frequency:=1000", "plant.temperature_c:=50"),   # other MPI weights
        sc("feedback.mode:=FF+PID", "trajectory.amplitude:=12.0"),          # the command saturates at 10 V
        sc("feedback.mode:=FF+PID", "trajectory.shape:=chirp", "plant.seed:=5", "feedback.ki:=800"),
        sc("feedback.mode:=FF", "feedforward.lead:=false", duration=0.012),  # another length: its own batch
    ]
    recs = run_batch(scs, true_displacement=True)
    worst = 0.0
    for s, rb in zip(scs, recs):
        rs = run_scenario(s)
        assert rb.n == rs.n == s.n_samples
        for name in TOPICS:
            worst = max(worst, float(np.max(np.abs(rs.signals[name] - rb.signals[name]))))
    assert worst <= 1e-9, worst
    # the diagnostic: the stage's position before the sensor = the stage without its sensor block, open loop
    for s, rb in zip(scs[:2], recs[:2]):
        model = copy.deepcopy(load_model(s.params["plant"]["model"]))
        model["blocks"] = [b for b in model["blocks"] if b["type"] != "sensor"]
        bare = Plant(model, sample_rate_hz=s.fs)
        d_true = np.array([bare.step(u)[0] for u in rb.signals["u"][:-1]])
        np.testing.assert_allclose(rb.signals["true_displacement"][1:], d_true, atol=1e-9)
        assert rb.signals["true_displacement"][0] == 0.0
    assert recs[6].signals["u"].max() == 10.0                       # the saturation case did saturate
    assert recs[5].signals["integral_gain"][-1] != recs[4].signals["integral_gain"][-1]


def test_batched_engine_refuses_what_it_does_not_do():
    s = load_scenario([], ["piezo_launch.duration_s:=0.01", "piezo_launch.schedule:=['0.005 feedback.mode:=FF']"])
    with pytest.raises(BatchUnsupported, match="schedule"):
        run_batch([s])


# --- the paper's tables ---------------------------------------------------------------------------------
def test_paper_tables_have_every_cell():
    for traj in paper.TRAJECTORIES:
        for ctl in paper.CONTROLLERS:
            want = paper.FB_FREQUENCIES_HZ if ctl == "FB" else paper.FREQUENCIES_HZ
            assert tuple(sorted(paper.TABLE3[(traj, ctl)])) == tuple(want), (traj, ctl)
    cells = list(paper.table3_cells())
    assert len(cells) == 2 * (2 + 3 * 6) == 40
    odd = {(t, c, f) for _, t, c, f, _ in paper.PRINTED_ODDITIES}
    for traj, ctl, f, rmse, mae in cells:
        assert 0 < rmse < 1 and 0 < mae < 1
        assert rmse >= mae or (traj, ctl, f) in odd          # only the misprinted cell breaks RMSE >= MAE
    assert paper.paper_table3("sine", "FB", 500) is None     # "/" in the paper
    assert paper.paper_table3("triangle", "FF+PID+UKF", 1500) == (0.5118, 0.4011)
    assert set(paper.TABLE4) == {"FF", "FF+PID", "FF+PID+UKF"}
    for ctl, row in paper.TABLE4.items():
        assert tuple(row) == paper.TABLE4_FREQUENCIES_HZ
    assert {f: tuple(v) for f, v in paper.TABLE5.items()} == {500: (25, 35, 50), 1000: (25, 35, 50)}
    # Table 5's 25 °C column is Table 3's sine FF+PID+UKF
    for f in paper.TABLE5:
        assert paper.TABLE5[f][25] == paper.TABLE3[("sine", "FF+PID+UKF")][f][0]


def test_hysteresis_width_of_a_phase_lag_ellipse_on_the_grid_rates():
    """metrics.hysteresis_width at the grid's sample counts per period (Table 4): y = y_d delayed by phi
    on a sine of amplitude A is an ellipse of width 2√2 A sin(phi/2)."""
    from piezo_control.core.metrics import hysteresis_width
    A, fs = 4.5, 25000.0
    rng = np.random.default_rng(0)
    for f in (100.0, 1000.0, 1200.0):        # 1000 Hz: 25 samples a period, the branches share no sample
        th = 2 * np.pi * f * np.arange(5000) / fs
        yd = A * np.sin(th - np.pi / 2) + A + 1.5
        for phi in (0.02, 0.3):
            y = A * np.sin(th - np.pi / 2 - phi) + A + 1.5 + 0.004 * rng.standard_normal(th.size)
            w = hysteresis_width(yd, y)
            exact = 2 * math.sqrt(2) * A * math.sin(phi / 2)
            assert w == pytest.approx(exact, rel=0.01, abs=0.002), (f, phi)
    assert hysteresis_width(yd, yd) == pytest.approx(0.0, abs=1e-12)


# --- the grid ---------------------------------------------------------------------------------------------
def test_grid_is_the_papers():
    runs = table3.grid()
    t3 = [r for r in runs if 3 in r.tables]
    assert len(t3) == 40                                                   # every Table 3 cell, once
    assert {(r.trajectory, r.controller, int(r.frequency_hz)) for r in t3} == \
        {(t, c, f) for t, c, f, _, _ in paper.table3_cells()}
    t5 = sorted((int(r.frequency_hz), r.temperature_c) for r in runs if 5 in r.tables)
    assert t5 == [(f, t) for f in (500, 1000) for t in (25.0, 35.0, 50.0)]
    assert len(runs) == 44


def test_reduced_grid_writes_json_md_png(tmp_path, capsys):
    out = tmp_path / "t3"
    rc = bench_main(["table3", "--frequencies", "100", "500", "--duration", "0.08", "--skip", "0.04",
                     "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Table 3, sine" in text and "Table 3, triangle" in text and "wall time" in text
    recs = json.loads((out / "table3.json").read_text())
    assert isinstance(recs, list)
    t3 = [r for r in recs if r["table"] == 3]
    assert len(t3) == 2 * (1 + 3 * 2)                 # FB at 100 Hz only, FF/FF+PID/FF+PID+UKF at 100 and 500
    for r in recs:
        for k in table3.REQUIRED_KEYS:
            assert k in r, k
        assert r["rmse_um"] >= r["mae_um"] > 0
    for r in t3:
        p = paper.paper_table3(r["trajectory"], r["controller"], r["frequency_hz"])
        assert (r["paper_rmse_um"], r["paper_mae_um"]) == p
        assert r["rmse_ratio"] == pytest.approx(r["rmse_um"] / p[0])
    t5 = [r for r in recs if r["table"] == 5]
    assert sorted(r["temperature_c"] for r in t5) == [25.0, 35.0, 50.0]
    # the orderings that hold at 100 Hz on our stage whatever the run length: FB > FF > FF+PID
    for traj in ("sine", "triangle"):
        v = {r["controller"]: r["rmse_um"] for r in t3 if r["trajectory"] == traj and r["frequency_hz"] == 100}
        assert v["FB"] > v["FF"] > v["FF+PID"], v
        m = {r["controller"]: r["mae_um"] for r in t3 if r["trajectory"] == traj and r["frequency_hz"] == 100}
        assert m["FB"] > m["FF"] > m["FF+PID"], m
    md = (out / "table3.md").read_text()
    assert "| FF+PID+UKF | 500 |" in md and "Orderings" in md
    assert (out / "table3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t3"]          # no temporary left behind


def test_outputs_are_all_or_nothing(tmp_path, monkeypatch):
    res = table3.run_table3(frequencies=[100], trajectories=["sine"], duration_s=0.02, skip_s=0.01,
                            temperatures=False)
    out = tmp_path / "out"
    out.mkdir()
    (out / "table3.json").write_text("old")

    def broken(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(table3, "plot", broken)
    with pytest.raises(OSError):
        table3.write_outputs(res, out)
    assert (out / "table3.json").read_text() == "old"                   # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]         # temporary removed
    with pytest.raises(OSError):
        table3.write_outputs(res, tmp_path / "new")
    assert not (tmp_path / "new").exists()


def test_full_grid_orderings():
    """The whole grid (44 runs, 0.3 s each) with the batched engine; the robust orderings.  How long it
    takes is a benchmark figure, not a test: piezo-bench table3 prints it ("wall time: simulation ...,
    total ...") and the README quotes it (3.6 s / 8.7 s on 2 cores)."""
    res = table3.run_table3()
    recs = [r for r in res.records() if r["table"] == 3]
    val = {(r["trajectory"], r["controller"], int(r["frequency_hz"])): r["rmse_um"] for r in recs}
    for traj in paper.TRAJECTORIES:
        for f in paper.FB_FREQUENCIES_HZ:
            assert val[(traj, "FB", f)] > val[(traj, "FF", f)] > val[(traj, "FF+PID", f)]
            # the UKF-tuned Ki is worth more than noise at low frequency
            assert val[(traj, "FF+PID+UKF", f)] < 0.95 * val[(traj, "FF+PID", f)]
        for f in paper.FREQUENCIES_HZ:
            assert val[(traj, "FF", f)] > val[(traj, "FF+PID", f)]
    # FF+PID+UKF at 1500 Hz: below 7 % of the 9 µm stroke (RMSE) on the measured signal
    for traj in paper.TRAJECTORIES:
        assert val[(traj, "FF+PID+UKF", 1500)] < 0.07 * 9.0
