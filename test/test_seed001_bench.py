"""piezo-bench seed001 (issue 12): its metrics, its output contract, the configurations per scheme, and the same
runs through the ROS graph (one process per node, real DDS) equal to the offline engine."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from piezo_control.core.engine import run_scenario
from piezo_control.core.modelfile import load_model
from piezo_control.core.scenario import load_scenario
from piezo_control.tools import seed001 as S
from piezo_control.tools.bag import read_bag

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def test_table2_gains_are_converted_per_second():
    kp, ki, kd = S.gains("dbpnn", 2000.0)
    assert (kp, ki, kd) == pytest.approx((0.318, 0.323 * 2000, 0.0020 / 2000))


def test_settling_time_of_a_first_order_response():
    """A first-order step response of time constant tau settles into a 2 % band at tau ln 50."""
    fs, tau = 2000.0, 0.004
    t = np.arange(2000) / fs
    r = np.where((t % 0.2) < 0.1, 0.0, 10.0)
    d = np.zeros_like(r)
    for k in range(1, len(r)):
        d[k] = d[k - 1] + (r[k - 1] - d[k - 1]) * (1 - np.exp(-1 / (fs * tau)))
    ts = S.settling_times(r, d, fs)
    assert len(ts) == 5
    # the first sample after the edge still sees the old d (d responds to r one sample late)
    for x in ts:
        assert x == pytest.approx(tau * np.log(50) + 1 / fs, abs=1.0 / fs)
    # a response that never enters the band within a level gives NaN
    assert np.isnan(S.settling_times(r, 0.5 * d, fs)[0])


def test_tracking_mre_is_eq15_after_the_settling_window():
    fs = 2000.0
    r = np.linspace(0.0, 10.0, 2000)
    d = r.copy()
    d[:100] = 0.0                     # the start transient, before SETTLE_S
    d[1000] += 0.3
    assert S.tracking_mre(r, d, fs) == pytest.approx(0.3 / (10.0 - r[200]), rel=1e-9)


def test_the_scheme_configurations_are_the_bench_runs():
    """config/seed001_<scheme>.yaml give exactly the parameters the benchmark runs with."""
    for s in S.SCHEMES:
        model = "model_seed001_mrpi.yaml" if s != "dbpnn" else "model_seed001_dbpnn.yaml"
        a = load_scenario([REPO / "config" / f"seed001_{s}.yaml"], [])
        b = load_scenario([], S.scheme_overrides(s, model) + S.trajectory_overrides(S.EXP_CHIRP)
                          + [f"piezo_launch.duration_s:={S.EXP_CHIRP['chirp_duration_s']}"])
        assert a.params == b.params, s


def test_quick_bench_writes_the_contract(tmp_path):
    from piezo_control.ros.bench import main
    out = tmp_path / "b"
    assert main(["seed001", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "seed001.json").read_text())
    assert set(res) >= {"records", "orderings", "wall_s"}
    keys = {"table", "trajectory", "frequency_hz", "scheme", "metric", "value", "unit", "paper_value"}
    assert res["records"] and all(set(r) >= keys for r in res["records"])
    got = {(r["table"], r["scheme"], r["metric"]) for r in res["records"]}
    for s in S.SCHEMES:
        assert ("3", s, "mre") in got and ("fig13", s, "settling_time") in got
    assert ("1", "dbpnn_m10", "rmse") in got and ("fig11", "mrpi", "mre") in got
    # every paper figure is printed beside ours
    t3 = {r["scheme"]: r for r in res["records"] if r["table"] == "3" and r["metric"] == "mre"}
    assert {s: t3[s]["paper_value"] for s in S.SCHEMES} == S.PAPER["table3"]
    assert all(0 < t3[s]["value"] < 1 for s in S.SCHEMES)
    assert {o["name"] for o in res["orderings"]} >= {"Table 3: M_RE PID > MRPI hybrid > DBPNN hybrid"}
    assert all(set(o) >= {"name", "holds", "values"} for o in res["orderings"])
    for name in ("seed001.md", "seed001_inverse_vs_frequency.png", "seed001_tracking_exp_chirp.png",
                 "seed001_tracking_square.png", "model_seed001_dbpnn.yaml", "model_seed001_mrpi.yaml",
                 "model_seed001_dbpnn_5khz.yaml", "model_seed001_mrpi_5khz.yaml", "model_seed001_dbpnn_2khz.yaml",
                 "model_seed001_mrpi_2khz.yaml", "eq10.csv", "eq11.csv",
                 "eq10_2khz.csv", "eq11_2khz.csv"):
        assert (out / name).stat().st_size > 0, name
    # the loop runs models identified at its own rate; the paper-rate ones are kept and compared
    # the loop runs, per structure, the model (identified at 5 or at 2 kHz) that predicts Eq. 11 at 2 kHz best
    rate = {r["scheme"]: r["value"] for r in res["records"] if r["table"] == "fig11_rate" and r["metric"] == "rmse"}
    assert set(rate) == {f"{m}_{k}khz_model" for m in ("dbpnn", "mrpi") for k in (2, 5)}
    for m in ("dbpnn", "mrpi"):
        k = 5 if rate[f"{m}_5khz_model"] < rate[f"{m}_2khz_model"] else 2
        assert (out / f"model_seed001_{m}.yaml").read_text() == (out / f"model_seed001_{m}_{k}khz.yaml").read_text()
        assert load_model(out / f"model_seed001_{m}_{k}khz.yaml", simulate=False)["inverse"]["sample_rate_hz"] == 1000 * k
    floors = {r["scheme"]: r["value"] for r in res["records"] if r["metric"] == "rmse_floor"}
    assert set(floors) == {"eis_ambiguity", "eis_ambiguity_hysteresis_only"} and all(v > 0 for v in floors.values())
    # wall_s is in the contract; how long it takes is a benchmark figure (README), not a test: with both
    # cores kept busy by other jobs the quick bench took 140 s, 17 s on the idle machine
    assert isinstance(res["wall_s"], float) and 0 < res["wall_s"] < float("inf")


@pytest.mark.parametrize("scheme", S.SCHEMES)
def test_each_scheme_through_the_ros_graph_equals_the_offline_engine(scheme, ros_env, tmp_path):
    cfg = REPO / "config" / f"seed001_{scheme}.yaml"
    ov = ["piezo_launch.duration_s:=0.25"]
    p = subprocess.run([str(BIN / "piezo-launch"), str(cfg), *ov, "--processes", "--out", str(tmp_path)], env=ros_env,
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-1000:] + p.stderr[-2000:]
    bag = read_bag(tmp_path / "bag")
    rec = run_scenario(load_scenario([cfg], ov))
    assert rec.n == 500
    for topic in ("u_ff", "u", "displacement", "error"):
        y = bag[f"/piezo/{topic}"].values
        assert len(y) == rec.n
        assert np.max(np.abs(y - rec.signals[topic])) <= 1e-9, topic
    if scheme != "pid":
        assert np.max(np.abs(rec.signals["u_ff"])) > 0.5         # the inverse runs
