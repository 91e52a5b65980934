"""Seed 002 in the graph (issue 15): the nominal model and its sidecars, piezo-identify --structure
preisach-lssvm, the schemes' configurations, the bench's contract, and hinf_2dof with the Preisach
inverse through the ROS graph equal to the offline engine."""
import json
from pathlib import Path

import numpy as np
import pytest

from piezo_control.core.modelfile import load_model, load_spec, resolve_config_path
from piezo_control.core.plant import Plant
from piezo_control.core.scenario import load_scenario
from piezo_control.tools import seed002 as B
from piezo_control.tools import seed002_model as M

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stage_records():
    return M.records()


def test_the_shipped_model_is_reproducible_from_its_record(stage_records):
    """config/model_seed002.yaml (piezo-bench seed002 --write-model, Table 1's swarm: minutes, not re-run
    here): its sidecars are the files it checksums, it records Table 1's swarm, and its held-out RMSE on
    freshly simulated A and B is the recorded one to the precision the records determine (the stage's
    noise is seeded)."""
    fwd, inv, m = B.shipped_models()
    ident = m["identification"]
    assert ident["pso"]["n_particles"] == 30 and ident["pso"]["iterations"] == 100
    assert ident["operators"] == 55 and ident["daq_rate_hz"] == 50.0
    assert fwd.lssvm.support.shape == (1500, 56) and inv.lssvm.support.shape == (1500, 56)
    got = M.model_rmse_um(fwd, stage_records[1])
    for n in ("A", "B"):
        assert got[n] == pytest.approx(ident["forward"]["held_out_rmse_um"][n], rel=1e-4), n
    # the forward block then Eq. 1: the model file simulates the stage's loops (not the straight line's error)
    u = M.test_signal("A", M.LOOP_FS, 4.0, 0.0, 6.0)
    d_model = Plant(load_model("model_seed002.yaml"), sample_rate_hz=M.LOOP_FS).run(u)[0]
    d_stage = Plant(load_model("stage_seed002_p752.yaml"), sample_rate_hz=M.LOOP_FS, seed=3).run(u)[0]
    k0 = int(M.LOOP_FS)
    e = np.sqrt(np.mean((d_model[k0:] - d_stage[k0:]) ** 2))
    assert e < 0.05, e          # measured 0.027 µm (the creep the model lacks); a straight line is 0.167


def test_write_model_writes_the_model_and_its_sidecars_all_or_nothing(tmp_path, monkeypatch):
    """The --write-model path with a tiny swarm (the shipped file used Table 1's): three files, loadable,
    the inverse law and the forward block run; an unwritable destination is refused before the fit."""
    from piezo_control.ros.bench import main
    monkeypatch.setattr(M, "TABLE1_PSO", {"n_particles": 3, "iterations": 1})
    out = tmp_path / "m" / "nominal.yaml"
    assert main(["seed002", "--write-model", str(out)]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["nominal.forward.npz", "nominal.inverse.npz",
                                                            "nominal.yaml"]
    spec = load_spec(out)
    assert spec.inverse_type == "preisach_lssvm" and len(spec.after_systems) == 1
    Plant(load_model(out), sample_rate_hz=M.LOOP_FS).run(np.full(100, 3.0))
    (tmp_path / "f").write_text("")
    assert main(["seed002", "--write-model", str(tmp_path / "f" / "x.yaml")]) == 1


def test_piezo_identify_preisach_lssvm_fits_forward_and_inverse_and_reports_held_out(tmp_path, stage_records, capsys):
    """piezo-identify T1 T2 T3 A B --structure preisach-lssvm --fit-records 3: the model, its two sidecars and
    the report; the forward model predicts the held-out A and B far better than a line; bad arguments are
    one error line and write nothing."""
    from piezo_control.tools.identification.cli import main
    train, held = stage_records
    paths = []
    for i, (u, d) in enumerate(train + list(held.values())):
        p = tmp_path / f"r{i}.csv"
        np.savetxt(p, np.column_stack([np.arange(u.size) / M.DAQ_FS, u, d]), delimiter=",", header="t,u,d",
                   comments="")
        paths.append(str(p))
    out = tmp_path / "out" / "p.yaml"
    args = [*paths, "--structure", "preisach-lssvm", "--fit-records", "3", "--pso-particles", "4",
            "--pso-iterations", "2", "--dynamics", "stage_seed002_p752.yaml", "--input-limits", "-2", "12",
            "--out", str(out), "--report-json", str(tmp_path / "out" / "rep.json")]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "held out" in text and "forward: C" in text
    rep = json.loads((tmp_path / "out" / "rep.json").read_text())
    lines = B.line_rmse(train, held)
    for i, n in enumerate(("A", "B")):
        assert rep["forward"]["held_out_rmse_um"][i] < lines[n] / 3
    m = load_model(out)
    assert m["sample_rate_hz"] == 20000.0 and [b["type"] for b in m["blocks"]] == ["preisach_lssvm", "linear"]
    assert (out.parent / "p.forward.npz").is_file() and (out.parent / "p.inverse.npz").is_file()
    # errors: one line, exit 1, nothing written
    bad = tmp_path / "bad"
    for extra, msg in ((["--fit-records", "6"], "--fit-records must be 1..5"),
                       (["--input-limits", "0", "5"], "outside")):
        a = [x for x in args if x not in ("--report-json", str(tmp_path / "out" / "rep.json"))]
        a[a.index("--out") + 1] = str(bad / "q.yaml")
        a = _override(a, extra)
        assert main(a) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("piezo-identify: error:") and msg in err[0], err
        assert not bad.exists()


def _override(args, extra):
    a = list(args)
    flag = extra[0]
    if flag in a:
        i = a.index(flag)
        n = 2 if flag == "--input-limits" else 1
        a[i + 1:i + 1 + n] = extra[1:]
    else:
        a += extra
    return a


def test_the_configurations_run_the_schemes_on_the_surrogate_signal():
    """config/seed002_<scheme>.yaml: signal A's trajectory as the bench builds it, the laws each scheme
    names, the PI gains of tune_pi, and the H∞ controller file equal in response to a fresh synthesis."""
    from piezo_control.tools import synthesis
    want = M.trajectory_params("A", *B.REF_RANGE)
    for s in B.SCHEMES:
        p = load_scenario([B.scheme_config(s)], []).params
        for k, v in want.items():
            assert p["trajectory"][k] == (v if isinstance(v, str) else pytest.approx(v, rel=1e-12)), (s, k)
        assert p["feedforward"]["inverse"] == ("none" if s == "hinf" else "preisach_lssvm")
        assert p["feedback"]["controller"] == {"hinf": "hinf_2dof", "inverse": "none", "pid_preisach": "pid",
                                               "hinf_preisach": "hinf_2dof"}[s]
    pi = synthesis.tune_pi(fs=B.FS)
    fb = load_scenario([B.scheme_config("pid_preisach")], []).params["feedback"]
    assert fb["kp"] == pytest.approx(pi["kp"], rel=1e-3) and fb["ki"] == pytest.approx(pi["ki"], rel=1e-3)
    assert pi["Ms_db"] < 6.0 and pi["KS_db"] < 20.0
    assert B.controller_file_error(synthesis.synthesise()) < 1e-6


def test_quick_bench_writes_the_contract(tmp_path):
    from piezo_control.ros.bench import main
    out = tmp_path / "b"
    assert main(["seed002", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "seed002.json").read_text())
    assert set(res) >= {"records", "orderings", "wall_s"}
    keys = {"table", "trajectory", "frequency_hz", "scheme", "metric", "value", "unit", "paper_value"}
    assert res["records"] and all(set(r) >= keys for r in res["records"])
    t5 = {(r["trajectory"], r["scheme"]): r for r in res["records"] if r["table"] == "table5" and r["metric"] == "rmse"}
    for n in B.SIGNALS:
        for s in B.ALL_SCHEMES:
            assert t5[(n, s)]["value"] > 0
        assert t5[(n, "hinf_preisach")]["paper_value"] == B.PAPER_RMSE["hinf_preisach"][n]
        # what holds on this stage: feedback with the inverse removes most of the inverse's residual, the
        # inverse alone beats the H∞ alone, and the series reading (the inverse after a controller without
        # integral action) loses the feed-forward
        assert t5[(n, "hinf_preisach")]["value"] < 0.5 * t5[(n, "inverse")]["value"]
        assert t5[(n, "pid_preisach")]["value"] < 0.5 * t5[(n, "inverse")]["value"]
        assert t5[(n, "inverse")]["value"] < 0.5 * t5[(n, "hinf")]["value"]
        assert t5[(n, "hinf_preisach_series")]["value"] > 3 * t5[(n, "hinf_preisach")]["value"]
    t3 = {r["metric"]: r for r in res["records"] if r["table"] == "table3"}
    assert t3["gamma"]["value"] == pytest.approx(0.9815, abs=2e-3) and t3["gamma"]["paper_value"] == 0.984
    names = {o["name"]: o["holds"] for o in res["orderings"]}
    assert all(v for k, v in names.items() if k.startswith("Table 3"))
    for name in ("seed002.md", "seed002_bode.png", "seed002_tracking.png"):
        assert (out / name).stat().st_size > 0, name


def test_hinf_2dof_with_the_preisach_inverse_through_the_ros_graph_equals_the_offline_engine(graph_equals_offline):
    """piezo-launch config/seed002_hinf_preisach.yaml --processes: the nodes over DDS (the Preisach inverse in
    the feed-forward node, hinf_2dof in the feedback node) give the offline engine's numbers."""
    _, rec = graph_equals_offline(REPO / "config" / "seed002_hinf_preisach.yaml", ["piezo_launch.duration_s:=0.05"],
                                  ("u_ff", "u_fb", "u", "displacement", "mode"), 1000)
    assert np.max(np.abs(rec.signals["u_ff"])) > 0.1 and np.max(np.abs(rec.signals["u_fb"])) > 1e-4
    assert resolve_config_path("model_seed002.inverse.npz").is_file()
