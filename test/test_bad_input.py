"""Bad input, every command: exactly one line on stderr, starting with the command's name, exit code 1,
no traceback, and nothing new on disk.

Each case runs the real console script in a fresh directory holding only the inputs this file wrote
(``_inputs``); afterwards the directory must list exactly as before.  Every case fails on its
arguments or input files before any long computation or any ROS process starts (the piezo-bench graph
case lets piezo-launch fail on a domain id DDS refuses).
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from piezo_control.tools.outputs import OutputError, output_files

BIN = Path(sys.executable).parent
STAGE = str(Path(__file__).resolve().parents[1] / "config" / "stage_seed000.yaml")
REAL = Path(__file__).resolve().parent / "data" / "yan9a_picma_P885_stack"
P885 = str(REAL / "Model_Vi_Do.dat")
P885_COLS = ["--input", "1", "--output", "5", "--sample-rate", "200"]


def _csv(path, t, u, d):
    np.savetxt(path, np.column_stack([t, u, d]), delimiter=",", header="t,u,d", comments="", fmt="%.10g")


def _inputs(d: Path):
    """The bad (and a few good) input files every case may name, relative to its working directory."""
    (d / "nonstr.yaml").write_text("1: {ros__parameters: {mode: FF}}\n")
    (d / "list.yaml").write_text("- feedback\n- plant\n")
    (d / "scalar.yaml").write_text("42\n")
    (d / "syntax.yaml").write_text("feedback: {ros__parameters: {mode: [FF\n")
    (d / "empty.yaml").write_text("")
    (d / "rp_list.yaml").write_text("feedback: {ros__parameters: [1, 2]}\n")
    (d / "schedule.yaml").write_text("piezo_launch: {ros__parameters: {schedule: ['nan feedback.mode:=FB']}}\n")
    (d / "garbage.bin").write_bytes(bytes(range(256)) * 8)
    (d / "empty.csv").write_text("")
    (d / "cols.csv").write_text("a,b\n1,2\n3,4\n")
    (d / "afile").write_text("a regular file\n")
    (d / "adir").mkdir()
    t = np.arange(5000) / 25000.0                      # 0.2 s at the stage model's 25 kHz
    u = 5 + 4 * np.sin(2 * np.pi * 20 * t)
    _csv(d / "ok25.csv", t, u, 1.7 * u)
    step = np.where(t < 0.05, 1.7 * u, 3.0)             # the output moves only in the first 50 ms
    _csv(d / "step.csv", t, u, step)
    dn = 1.7 * u
    dn[17] = np.nan
    _csv(d / "nan.csv", t, u, dn)
    # model files whose seed-001 inverse section is wrong (the rest is the nominal model as it is)
    nominal = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "model_seed000_nominal.yaml").read_text())
    for name, inv in (("bad_dbpnn", {"type": "dbpnn", "hidden": 2, "weights": [0.1, 0.2, 0.3]}),
                      ("bad_mrpi", {"type": "mrpi", "b": [0.0, 1.0], "q": [0.1], "alpha": -1.0, "beta": 1.0,
                                    "thresholds": [0.0]}),
                      ("bad_mrpi_key", {"type": "mrpi", "b": [0.0, 1.0], "q": [0.1], "alpha": 1.0, "beta": 1.0,
                                        "thresholds": [0.0], "r": [1.0]})):
        (d / f"{name}.yaml").write_text(yaml.safe_dump({**nominal, "inverse": inv}))
    # seed 004: a one-sided MPI section and units that are wrong (the rest is the DEA's nominal model)
    dea = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "model_seed004_dea.yaml").read_text())
    (d / "bad_one_sided.yaml").write_text(yaml.safe_dump({**dea, "inverse": {**dea["inverse"], "beta": ["x"]}}))
    (d / "bad_units.yaml").write_text(yaml.safe_dump({**dea, "units": {"input": "kV", "output": "furlong"}}))
    t2 = np.arange(4000) / 2000.0                       # a 1 Hz sine for piezo-identify, u in -10..0 V
    un = -5 - 5 * np.cos(2 * np.pi * t2)
    _csv(d / "negative.csv", t2, un, -1.7 * un + 0.1 * np.sin(2 * np.pi * t2))


@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    from piezo_control.core.scenario import load_scenario
    from piezo_control.core.engine import run_scenario
    from piezo_control.tools.bag import write_recording
    bag = tmp_path_factory.mktemp("bad-input-bag") / "bag"
    write_recording(run_scenario(load_scenario([], ["piezo_launch.duration_s:=0.01"])), bag)
    return str(bag)


IDENT = ["piezo-identify", P885, "--structure", "mpi", *P885_COLS, "--quiet"]
DIAG = ["piezo-diagnose", "ok25.csv", "--model", STAGE, "--no-figures", "--quiet"]
PRED = ["piezo-sim", "predict", STAGE, "ok25.csv"]

CASES = [
    # --- piezo-launch: every case fails before a process starts ---------------------------------------
    ("launch-unknown-option", ["piezo-launch", "--bogus"]),
    ("launch-yaml-int-key", ["piezo-launch", "nonstr.yaml"]),
    ("launch-yaml-list", ["piezo-launch", "list.yaml"]),
    ("launch-yaml-scalar", ["piezo-launch", "scalar.yaml"]),
    ("launch-yaml-syntax", ["piezo-launch", "syntax.yaml"]),
    ("launch-yaml-empty", ["piezo-launch", "empty.yaml"]),
    ("launch-yaml-rp-list", ["piezo-launch", "rp_list.yaml"]),
    ("launch-yaml-schedule-nan", ["piezo-launch", "schedule.yaml"]),
    ("launch-yaml-missing", ["piezo-launch", "missing.yaml"]),
    ("launch-yaml-directory", ["piezo-launch", "adir"]),
    ("launch-yaml-garbage", ["piezo-launch", "garbage.bin"]),
    ("launch-bad-value", ["piezo-launch", "feedback.mode:=NOPE"]),
    ("launch-bad-model", ["piezo-launch", "plant.model:=garbage.bin"]),
    ("launch-duration-0", ["piezo-launch", "--duration", "0"]),
    ("launch-duration-nan", ["piezo-launch", "--duration", "nan"]),
    ("launch-duration-text", ["piezo-launch", "--duration", "abc"]),
    ("launch-start-jitter-negative", ["piezo-launch", "--start-jitter", "-1"]),
    ("launch-out-is-file", ["piezo-launch", "--out", "afile"]),
    ("launch-out-under-file", ["piezo-launch", "--out", "afile/sub"]),
    # --- piezo-sim run ----------------------------------------------------------------------------------
    ("sim-no-command", ["piezo-sim"]),
    ("sim-unknown-command", ["piezo-sim", "nope"]),
    ("sim-run-no-out", ["piezo-sim", "run", "feedback.mode:=FF"]),
    ("sim-run-yaml-int-key", ["piezo-sim", "run", "nonstr.yaml", "--out", "o"]),
    ("sim-run-yaml-list", ["piezo-sim", "run", "list.yaml", "--out", "o"]),
    ("sim-run-yaml-scalar", ["piezo-sim", "run", "scalar.yaml", "--out", "o"]),
    ("sim-run-yaml-syntax", ["piezo-sim", "run", "syntax.yaml", "--out", "o"]),
    ("sim-run-yaml-empty", ["piezo-sim", "run", "empty.yaml", "--out", "o"]),
    ("sim-run-yaml-rp-list", ["piezo-sim", "run", "rp_list.yaml", "--out", "o"]),
    ("sim-run-yaml-missing", ["piezo-sim", "run", "missing.yaml", "--out", "o"]),
    ("sim-run-yaml-directory", ["piezo-sim", "run", "adir", "--out", "o"]),
    ("sim-run-yaml-garbage", ["piezo-sim", "run", "garbage.bin", "--out", "o"]),
    ("sim-run-bad-override", ["piezo-sim", "run", "bogus.x:=1", "--out", "o"]),
    ("sim-run-duration-0", ["piezo-sim", "run", "feedback.mode:=FF", "--duration", "0", "--out", "o"]),
    ("sim-run-duration-inf", ["piezo-sim", "run", "feedback.mode:=FF", "--duration", "inf", "--out", "o"]),
    ("sim-run-out-is-file", ["piezo-sim", "run", "feedback.mode:=FF", "--duration", "0.001", "--out", "afile"]),
    ("sim-run-out-under-file", ["piezo-sim", "run", "feedback.mode:=FF", "--duration", "0.001",
                                "--out", "afile/sub"]),
    ("sim-run-bad-dbpnn-model", ["piezo-sim", "run", "feedforward.model:=bad_dbpnn.yaml", "--duration", "0.001",
                                 "--out", "o"]),
    ("sim-run-bad-mrpi-model", ["piezo-sim", "run", "feedforward.model:=bad_mrpi.yaml", "--duration", "0.001",
                                "--out", "o"]),
    ("launch-bad-mrpi-key", ["piezo-launch", "feedforward.model:=bad_mrpi_key.yaml"]),
    ("sim-run-bad-one-sided-model", ["piezo-sim", "run", "seed004_adaptive.yaml", "feedforward.model:=bad_one_sided.yaml",
                                     "--duration", "0.001", "--out", "o"]),
    ("sim-run-bad-units", ["piezo-sim", "run", "seed004_adaptive.yaml", "feedforward.model:=bad_units.yaml",
                           "--duration", "0.001", "--out", "o"]),
    # --- piezo-sim predict ------------------------------------------------------------------------------
    ("predict-no-args", ["piezo-sim", "predict"]),
    ("predict-skip-negative", PRED + ["--skip", "-1"]),
    ("predict-skip-nan", PRED + ["--skip", "nan"]),
    ("predict-skip-inf", PRED + ["--skip", "inf"]),
    ("predict-skip-past-end", PRED + ["--skip", "5"]),
    ("predict-zero-span-after-skip", ["piezo-sim", "predict", STAGE, "step.csv", "--skip", "0.1"]),
    ("predict-sample-rate-0", PRED + ["--sample-rate", "0"]),
    ("predict-out-under-file", PRED + ["--out", "afile/pred.csv"]),
    ("predict-out-is-dir", PRED + ["--out", "adir"]),
    ("predict-data-missing", ["piezo-sim", "predict", STAGE, "missing.csv"]),
    ("predict-data-empty", ["piezo-sim", "predict", STAGE, "empty.csv"]),
    ("predict-data-garbage", ["piezo-sim", "predict", STAGE, "garbage.bin"]),
    ("predict-data-columns", ["piezo-sim", "predict", STAGE, "cols.csv"]),
    ("predict-data-nan", ["piezo-sim", "predict", STAGE, "nan.csv"]),
    ("predict-model-int-key", ["piezo-sim", "predict", "nonstr.yaml", "ok25.csv"]),
    ("predict-model-missing", ["piezo-sim", "predict", "missing.yaml", "ok25.csv"]),
    ("predict-column-0", PRED + ["--input", "0"]),
    # --- piezo-bench ------------------------------------------------------------------------------------
    ("bench-no-command", ["piezo-bench"]),
    ("bench-graph-duration-0", ["piezo-bench", "graph", "--duration", "0"]),
    ("bench-graph-wall-duration-nan", ["piezo-bench", "graph", "--wall-duration", "nan"]),
    ("bench-table3-yaml-int-key", ["piezo-bench", "table3", "nonstr.yaml"]),
    ("bench-table3-yaml-syntax", ["piezo-bench", "table3", "syntax.yaml"]),
    ("bench-table3-duration-0", ["piezo-bench", "table3", "--duration", "0"]),
    ("bench-table3-frequency-0", ["piezo-bench", "table3", "--frequencies", "0"]),
    ("bench-table3-out-is-file", ["piezo-bench", "table3", "--out", "afile"]),
    ("bench-table3-out-under-file", ["piezo-bench", "table3", "--out", "afile/sub"]),
    ("bench-seed001-out-is-file", ["piezo-bench", "seed001", "--out", "afile"]),
    ("bench-seed001-out-under-file", ["piezo-bench", "seed001", "--out", "afile/sub"]),
    ("identify-raio-dbpnn-hidden-0", IDENT[:2] + ["--structure", "raio+dbpnn", *P885_COLS, "--quiet", "--out", "m.yaml",
                                                  "--hidden", "0"]),
    ("bench-diagnose-unknown-effect", ["piezo-bench", "diagnose", "--effects", "NOPE"]),
    ("bench-diagnose-no-effect", ["piezo-bench", "diagnose", "--effects", ","]),
    ("bench-diagnose-jobs-0", ["piezo-bench", "diagnose", "--jobs", "0"]),
    ("bench-diagnose-seeds-negative", ["piezo-bench", "diagnose", "--null-seeds", "-1"]),
    ("bench-diagnose-out-is-file", ["piezo-bench", "diagnose", "--out", "afile"]),
    ("bench-diagnose-real-missing", ["piezo-bench", "diagnose-real", "--data", "missing"]),
    ("bench-diagnose-real-file", ["piezo-bench", "diagnose-real", "--data", "afile"]),
    ("bench-stress-runs-0", ["piezo-bench", "stress", "--runs", "0"]),
    ("bench-stress-unknown-layout", ["piezo-bench", "stress", "--layouts", "composed,nope"]),
    ("bench-stress-jitter-negative", ["piezo-bench", "stress", "--jitter", "-1"]),
    ("bench-stress-json-under-file", ["piezo-bench", "stress", "--json", "afile/x.json"]),
    ("bench-soak-minutes-0", ["piezo-bench", "soak", "--minutes", "0"]),
    ("bench-soak-json-is-dir", ["piezo-bench", "soak", "--json", "adir"]),
    # --- piezo-identify ---------------------------------------------------------------------------------
    ("identify-no-structure", ["piezo-identify", P885, "--out", "m.yaml"]),
    ("identify-input-limits-hi-0", ["piezo-identify", "negative.csv", "--structure", "mpi", "--out", "m.yaml",
                                    "--input-limits", "-10", "0", "--pea-limits", "0", "150", "--quiet"]),
    ("identify-input-limits-equal", IDENT + ["--out", "m.yaml", "--input-limits", "0", "0"]),
    ("identify-input-limits-inf", IDENT + ["--out", "m.yaml", "--input-limits", "0", "inf"]),
    ("identify-pea-limits-nan", IDENT + ["--out", "m.yaml", "--pea-limits", "0", "nan"]),
    ("identify-pea-limits-reversed", IDENT + ["--out", "m.yaml", "--pea-limits", "150", "0"]),
    ("identify-amplifier-gain-0", IDENT + ["--out", "m.yaml", "--amplifier-gain", "0"]),
    ("identify-amplifier-gain-inf", IDENT + ["--out", "m.yaml", "--amplifier-gain", "inf"]),
    ("identify-operators-0", IDENT + ["--out", "m.yaml", "--operators", "0"]),
    ("identify-poly-order-even", IDENT + ["--out", "m.yaml", "--poly-order", "4"]),
    ("identify-split-at-inf", IDENT + ["--out", "m.yaml", "--split-at", "inf"]),
    ("identify-split-at-negative", IDENT + ["--out", "m.yaml", "--split-at", "-1"]),
    ("identify-slow-max-hz-nan", IDENT + ["--out", "m.yaml", "--slow-max-hz", "nan"]),
    ("identify-sample-rate-inf", ["piezo-identify", P885, "--structure", "mpi", "--input", "1", "--output", "5",
                                  "--sample-rate", "inf", "--out", "m.yaml"]),
    ("identify-report-under-file", IDENT + ["--out", "m.yaml", "--report-json", "afile/report.json"]),
    ("identify-report-is-dir", IDENT + ["--out", "m.yaml", "--report-json", "adir"]),
    ("identify-report-same-as-out", IDENT + ["--out", "m.yaml", "--report-json", "m.yaml"]),
    ("identify-out-under-file", IDENT + ["--out", "afile/m.yaml"]),
    ("identify-out-is-dir", IDENT + ["--out", "adir"]),
    ("identify-data-missing", ["piezo-identify", "missing.csv", "--structure", "mpi", "--out", "m.yaml"]),
    ("identify-data-empty", ["piezo-identify", "empty.csv", "--structure", "mpi", "--out", "m.yaml"]),
    ("identify-data-garbage", ["piezo-identify", "garbage.bin", "--structure", "mpi", "--out", "m.yaml"]),
    ("identify-data-columns", ["piezo-identify", "cols.csv", "--structure", "mpi", "--out", "m.yaml"]),
    ("identify-data-nan", ["piezo-identify", "nan.csv", "--structure", "mpi", "--out", "m.yaml"]),
    ("identify-data-directory", ["piezo-identify", "adir", "--structure", "mpi", "--out", "m.yaml"]),
    ("identify-unknown-structure", IDENT + ["--out", "m.yaml", "--structure", "nope"]),
    # --- piezo-analyze ----------------------------------------------------------------------------------
    ("analyze-no-args", ["piezo-analyze"]),
    ("analyze-bag-missing", ["piezo-analyze", "missing", "--out", "o"]),
    ("analyze-bag-directory", ["piezo-analyze", "adir", "--out", "o"]),
    ("analyze-bag-garbage", ["piezo-analyze", "garbage.bin", "--out", "o"]),
    ("analyze-bag-empty", ["piezo-analyze", "empty.csv", "--out", "o"]),
    ("analyze-out-is-file", ["piezo-analyze", "{bag}", "--out", "afile"]),
    ("analyze-out-under-file", ["piezo-analyze", "{bag}", "--out", "afile/sub"]),
    ("analyze-skip-1", ["piezo-analyze", "{bag}", "--out", "o", "--skip", "1"]),
    ("analyze-skip-nan", ["piezo-analyze", "{bag}", "--out", "o", "--skip", "nan"]),
    ("analyze-missing-topic", ["piezo-analyze", "{bag}", "--out", "o", "--measured", "/nope"]),
    # --- piezo-replay -----------------------------------------------------------------------------------
    ("replay-no-args", ["piezo-replay"]),
    ("replay-bag-missing", ["piezo-replay", "missing"]),
    ("replay-bag-garbage", ["piezo-replay", "garbage.bin"]),
    ("replay-rate-negative", ["piezo-replay", "{bag}", "--rate", "-1"]),
    ("replay-clock-hz-nan", ["piezo-replay", "{bag}", "--clock-hz", "nan"]),
    ("replay-wait-negative", ["piezo-replay", "{bag}", "--wait-for-subscribers", "-1"]),
    ("replay-duration-0", ["piezo-replay", "{bag}", "--duration", "0"]),
    ("replay-start-past-end", ["piezo-replay", "{bag}", "--start", "10"]),
    ("replay-unknown-topic", ["piezo-replay", "{bag}", "--topics", "/nope"]),
    ("replay-live-without-drive", ["piezo-replay", "{bag}", "--live"]),
    ("drive-sample-rate-inf", ["piezo-replay", "{bag}", "--drive-plant", "--out", "o", "--sample-rate", "inf"]),
    ("drive-temperature-nan", ["piezo-replay", "{bag}", "--drive-plant", "--out", "o", "--temperature", "nan"]),
    ("drive-model-missing", ["piezo-replay", "{bag}", "--drive-plant", "--out", "o", "--model", "missing.yaml"]),
    ("drive-model-int-key", ["piezo-replay", "{bag}", "--drive-plant", "--out", "o", "--model", "nonstr.yaml"]),
    ("drive-out-is-file", ["piezo-replay", "{bag}", "--drive-plant", "--out", "afile"]),
    ("drive-out-under-file", ["piezo-replay", "{bag}", "--drive-plant", "--out", "afile/sub"]),
    # --- piezo-diagnose ---------------------------------------------------------------------------------
    ("diagnose-no-args", ["piezo-diagnose"]),
    ("diagnose-no-model", ["piezo-diagnose", "ok25.csv"]),
    ("diagnose-skip-negative", DIAG + ["--skip", "-1"]),
    ("diagnose-skip-inf", DIAG + ["--skip", "inf"]),
    ("diagnose-skip-past-end", DIAG + ["--skip", "1"]),
    ("diagnose-alpha-nan", DIAG + ["--alpha", "nan"]),
    ("diagnose-heldout-fraction-0", DIAG + ["--heldout-fraction", "0"]),
    ("diagnose-max-effects-negative", DIAG + ["--max-effects", "-1"]),
    ("diagnose-unknown-effect", DIAG + ["--effects", "NOPE"]),
    ("diagnose-no-effect", DIAG + ["--effects", ","]),
    ("diagnose-sample-rate-0", DIAG + ["--sample-rate", "0"]),
    ("diagnose-out-is-file", DIAG + ["--out", "afile"]),
    ("diagnose-out-under-file", DIAG + ["--out", "afile/sub"]),
    ("diagnose-data-missing", ["piezo-diagnose", "missing.csv", "--model", STAGE]),
    ("diagnose-data-empty", ["piezo-diagnose", "empty.csv", "--model", STAGE]),
    ("diagnose-data-garbage", ["piezo-diagnose", "garbage.bin", "--model", STAGE]),
    ("diagnose-data-columns", ["piezo-diagnose", "cols.csv", "--model", STAGE]),
    ("diagnose-data-nan", ["piezo-diagnose", "nan.csv", "--model", STAGE]),
    ("diagnose-model-missing", ["piezo-diagnose", "ok25.csv", "--model", "missing.yaml"]),
    ("diagnose-model-int-key", ["piezo-diagnose", "ok25.csv", "--model", "nonstr.yaml"]),
    ("diagnose-model-directory", ["piezo-diagnose", "ok25.csv", "--model", "adir"]),
    ("diagnose-heldout-missing", DIAG + ["--heldout", "missing.csv"]),
    ("diagnose-heldout-garbage", DIAG + ["--heldout", "garbage.bin"]),
    # --- piezo-recover ----------------------------------------------------------------------------------
    ("recover-no-args", ["piezo-recover"]),
    ("recover-missing", ["piezo-recover", "missing"]),
    ("recover-garbage", ["piezo-recover", "garbage.bin"]),
    ("recover-dir-without-mcap", ["piezo-recover", "adir"]),
    ("recover-out-is-file", ["piezo-recover", "{bag}/bag_0.mcap", "--out", "afile"]),
    ("recover-out-under-file", ["piezo-recover", "{bag}/bag_0.mcap", "--out", "afile/sub"]),
]


def _listing(d: Path) -> list:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


@pytest.mark.parametrize("args", [c[1] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_1_and_nothing_written(args, tmp_path, ros_env, request):
    if any("{bag}" in a for a in args):
        bag = request.getfixturevalue("good_bag")
        args = [a.replace("{bag}", bag) for a in args]
    _inputs(tmp_path)
    before = _listing(tmp_path)
    p = subprocess.run([str(BIN / args[0]), *args[1:]], cwd=tmp_path, env=ros_env, capture_output=True, text=True,
                       timeout=120)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith(args[0]) and "error" in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert p.returncode == 1, (p.returncode, p.stderr)
    assert _listing(tmp_path) == before


def test_bench_graph_launch_failure(tmp_path, ros_env):
    """piezo-bench graph when piezo-launch fails (here: a domain id DDS refuses): one line, exit 1."""
    _inputs(tmp_path)
    before = _listing(tmp_path)
    p = subprocess.run([str(BIN / "piezo-bench"), "graph", "--duration", "0.01"], cwd=tmp_path,
                       env=dict(ros_env, ROS_DOMAIN_ID="999"), capture_output=True, text=True, timeout=120)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 1 and len(lines) == 1, p.stderr
    assert lines[0].startswith("piezo-bench graph: error: piezo-launch failed"), p.stderr
    assert _listing(tmp_path) == before


def test_launch_refuses_a_domain_dds_cannot_map(tmp_path, ros_env):
    """piezo-launch with ROS_DOMAIN_ID=999: one line naming it, exit 1, no params.yaml left behind."""
    _inputs(tmp_path)
    before = _listing(tmp_path)
    p = subprocess.run([str(BIN / "piezo-launch"), "--duration", "0.01", "--out", "o"], cwd=tmp_path,
                       env=dict(ros_env, ROS_DOMAIN_ID="999"), capture_output=True, text=True, timeout=120)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert p.returncode == 1 and len(lines) == 1 and lines[0].startswith("piezo-launch: error: ROS_DOMAIN_ID=999")
    assert _listing(tmp_path) == before


# --- the all-or-nothing writer itself -------------------------------------------------------------------

def test_output_files_writes_all_or_nothing(tmp_path):
    a, b = tmp_path / "new" / "a.txt", tmp_path / "b.txt"
    b.write_text("old")
    with pytest.raises(RuntimeError):
        with output_files(a, b) as (ta, tb):
            ta.write_text("A")
            raise RuntimeError("the second output failed")
    assert _listing(tmp_path) == ["b.txt"] and b.read_text() == "old"
    with pytest.raises(OutputError, match="not written"):
        with output_files(a, b) as (ta, tb):
            ta.write_text("A")
    assert _listing(tmp_path) == ["b.txt"] and b.read_text() == "old"
    with output_files(a, b) as (ta, tb):
        ta.write_text("A")
        tb.write_text("B")
    assert a.read_text() == "A" and b.read_text() == "B"
    assert _listing(tmp_path) == ["b.txt", "new", "new/a.txt"]


def test_output_files_checks_every_destination_first(tmp_path):
    (tmp_path / "f").write_text("x")
    for bad in (tmp_path / "f" / "x.txt", tmp_path, tmp_path / "ok.txt"):
        dests = [tmp_path / "ok.txt", bad]
        with pytest.raises(OutputError):
            with output_files(*dests):
                pytest.fail("the block ran although a destination cannot be written")
    assert _listing(tmp_path) == ["f"]
