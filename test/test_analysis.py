"""piezo-analyze and piezo_control.core.metrics: hand-computed metrics on synthetic bags, the hysteresis
width (seed 000 Table 4) on ellipses with a known width, per-mode segments, foreign bags, errors."""

import json
import math

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from piezo_control.core import metrics
from piezo_control.tools.analysis import cli, core
from piezo_control.tools.analysis import figures as figs
from piezo_control.tools.bag import FLOAT64, STRING, BagWriter

FS = 10_000          # Hz
F = 50               # Hz: 200 samples per period, the sine's peaks fall on samples
NS = 1_000_000_000 // FS


def write_bag(path, topics: dict, times=None):
    """A bag of Float64 topics; ``times`` maps a topic to its own ns stamps (default k/FS)."""
    times = times or {}
    with BagWriter(path) as w:
        for name, values in topics.items():
            w.add_topic(name, FLOAT64)
            t = times.get(name, np.arange(len(values), dtype=np.int64) * NS)
            w.write_many_float64(name, np.asarray(values, float), np.asarray(t, np.int64))
    return path


def sine(n, amp=4.0, offset=5.0):
    return offset + amp * np.sin(2 * np.pi * F * np.arange(n) / FS)


def run_cli(args, capsys):
    rc = cli.main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def load(out):
    return json.loads((out / "metrics.json").read_text())


# --------------------------------------------------------------------------------------------
# metrics against hand-computed values
# --------------------------------------------------------------------------------------------

def test_metric_functions_hand_computed():
    ref = [1.0, 2.0, 3.0, 4.0]
    meas = [1.5, 2.0, 2.0, 4.5]            # e = y_d - y = [-0.5, 0, 1, -0.5]
    assert metrics.rmse(ref, meas) == pytest.approx(math.sqrt(1.5 / 4))
    assert metrics.mae(ref, meas) == pytest.approx(0.5)
    assert metrics.maxe(ref, meas) == pytest.approx(1.0)
    # seed 004 Eq. 11: sqrt(Σe² / Σd²) with d the desired trajectory: sqrt(1.5 / 30)
    assert metrics.relative_error(ref, meas) == pytest.approx(100 * math.sqrt(1.5 / 30))
    # seed 001 Eq. 15: max|e| / (max - min) of the desired trajectory
    assert metrics.max_relative_error(ref, meas) == pytest.approx(100 / 3)
    m = metrics.tracking_metrics(ref, meas)
    assert m["samples"] == 4 and m["rmse_um"] == pytest.approx(math.sqrt(0.375))
    assert math.isnan(metrics.relative_error([0, 0], [1, 1]))
    assert math.isnan(metrics.max_relative_error([2, 2], [1, 1]))
    with pytest.raises(ValueError):
        metrics.tracking_metrics([1, 2], [1])


def test_cli_metrics_on_synthetic_bag(tmp_path, capsys):
    # 0.2 s = 10 periods; e = +0.2 µm in the first half of every period, -0.1 µm in the second
    n = 2000
    ref = sine(n)
    e = np.where((np.arange(n) % 200) < 100, 0.2, -0.1)
    bag = write_bag(tmp_path / "bag", {"/piezo/reference": ref, "/piezo/displacement": ref - e,
                                       "/piezo/u": ref / 2})
    out = tmp_path / "out"
    rc, stdout, err = run_cli([bag, "--out", out, "--no-figures"], capsys)
    assert rc == 0, err
    doc = load(out)
    o = doc["overall"]
    assert o["samples"] == n
    assert o["rmse_um"] == pytest.approx(math.sqrt((0.2**2 + 0.1**2) / 2), rel=1e-12)
    assert o["mae_um"] == pytest.approx(0.15, rel=1e-12)
    assert o["maxe_um"] == pytest.approx(0.2, rel=1e-12)
    # Σ y_d² / N = 5² + 4²/2 = 33 over whole periods
    assert o["re_percent"] == pytest.approx(100 * math.sqrt(0.025 / 33), rel=1e-12)
    assert o["mre_percent"] == pytest.approx(100 * 0.2 / 8, rel=1e-12)
    assert o["hysteresis_width_um"] == pytest.approx(metrics.hysteresis_width(ref, ref - e))
    assert doc["sample_rate_hz"] == pytest.approx(FS)
    assert doc["samples"] == n and doc["bag"] == str(bag)
    assert doc["topics"] == {"reference": "/piezo/reference", "measured": "/piezo/displacement",
                             "command": "/piezo/u", "mode": None}
    assert doc["alignment"]["reference"] == "index"
    # no mode topic: one segment, its first 10 % skipped
    (s,) = doc["segments"]
    assert (s["mode"], s["start_sample"], s["end_sample"], s["evaluated_from_sample"]) == \
        ("run", 0, n, 200)
    assert s["samples"] == 1800 and s["rmse_um"] == pytest.approx(o["rmse_um"], rel=1e-12)
    assert "RMSE (µm)" in stdout and "no mode topic /piezo/mode" in stdout
    # a bag that names no units (another tool's, or one recorded before piezo.units): V and µm, said so
    assert "units: input V, output µm (default (the bag names no units))" in stdout
    assert doc["units"] == {"input": "V", "output": "um", "source": "default (the bag names no units)",
                            "metrics_in": "um"}
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]


def test_per_segment_metrics_when_the_mode_switches(tmp_path, capsys):
    # FB for 1000 samples (e = 0.5), FF+PID for 600 (e = -0.2), FF+PID+UKF for 400 (e = 0.05),
    # with a 10-sample switching transient (e = 3) at the start of each segment
    codes, errs, lens = [1, 2, 3], [0.5, -0.2, 0.05], [1000, 600, 400]
    mode = np.concatenate([np.full(k, c, float) for c, k in zip(codes, lens)])
    e = np.concatenate([np.r_[np.full(10, 3.0), np.full(k - 10, v)] for v, k in zip(errs, lens)])
    ref = sine(len(mode))
    bag = write_bag(tmp_path / "bag", {"/piezo/reference": ref, "/piezo/displacement": ref - e,
                                       "/piezo/mode": mode})
    out = tmp_path / "out"
    rc, stdout, err = run_cli([bag, "--out", out, "--no-figures"], capsys)
    assert rc == 0, err
    doc = load(out)
    segs = doc["segments"]
    assert [s["mode"] for s in segs] == ["FB", "FF+PID", "FF+PID+UKF"]
    assert [s["mode_code"] for s in segs] == codes
    assert [(s["start_sample"], s["end_sample"]) for s in segs] == [(0, 1000), (1000, 1600),
                                                                    (1600, 2000)]
    assert [s["evaluated_from_sample"] for s in segs] == [100, 1060, 1640]
    assert segs[1]["start_s"] == pytest.approx(0.1) and segs[2]["end_s"] == pytest.approx(0.1999)
    for s, v, k in zip(segs, errs, lens):
        assert s["samples"] == k - k // 10
        for key in ("rmse_um", "mae_um", "maxe_um"):   # the transient is skipped: |e| constant
            assert s[key] == pytest.approx(abs(v), rel=1e-12)
        assert s["mre_percent"] == pytest.approx(100 * abs(v) / 8, rel=1e-9)
        # y = y_d - c is a line parallel to the 45° line: no hysteresis
        assert s["hysteresis_width_um"] == pytest.approx(0, abs=1e-9)
        assert s["hysteresis_width_percent"] == pytest.approx(0, abs=1e-7)
    assert doc["overall"]["maxe_um"] == pytest.approx(3.0)
    lines = stdout.splitlines()
    assert lines[1].split()[:2] == ["FB", "0.5000"] and lines[3].split()[0] == "FF+PID+UKF"
    # --skip 0: the transient counts
    rc, _, _ = run_cli([bag, "--out", out, "--no-figures", "--skip", "0"], capsys)
    assert rc == 0 and load(out)["segments"][0]["maxe_um"] == pytest.approx(3.0)


def test_foreign_rosbag2_mcap_other_names_and_rates(tmp_path, capsys):
    """A bag written by rosbags: /ref at 1 kHz, /y at 2 kHz stamped 0.1 ms late, big-endian CDR."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    msg = ts.types[FLOAT64]
    t0 = 1_700_000_000_000_000_000
    ref = sine(100, amp=2.0, offset=0.0)                    # values only; 1 kHz stamps below
    t_ref = t0 + np.arange(100) * 1_000_000
    t_y = t0 - 400_000 + np.arange(201) * 500_000 + 100_000  # the first one precedes /ref
    with RosbagsWriter(tmp_path / "rb", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        a = w.add_connection("/ref", FLOAT64, typestore=ts)
        b = w.add_connection("/y", FLOAT64, typestore=ts)
        for t, v in zip(t_ref, ref):
            w.write(a, int(t), ts.serialize_cdr(msg(data=float(v)), FLOAT64))
        for k, t in enumerate(t_y):
            w.write(b, int(t), ts.serialize_cdr(msg(data=0.01 * k), FLOAT64, little_endian=False))
    out = tmp_path / "out"
    rc, stdout, err = run_cli([tmp_path / "rb", "--out", out, "--reference", "/ref",
                               "--displacement", "/y", "--no-figures"], capsys)
    assert rc == 0, err
    doc = load(out)
    assert doc["sample_rate_hz"] == pytest.approx(2000)
    assert doc["alignment"]["reference"] == "previous-sample"
    assert doc["samples"] == 200                             # /y sample 0 is before any /ref
    y = 0.01 * np.arange(1, 201)
    r = np.repeat(ref, 2)                                   # each /ref sample holds for two /y
    assert doc["overall"]["rmse_um"] == pytest.approx(np.sqrt(np.mean((r - y) ** 2)), rel=1e-12)
    assert doc["overall"]["maxe_um"] == pytest.approx(np.max(np.abs(r - y)), rel=1e-12)
    assert doc["start_time_ns"] == int(t_y[1])
    assert doc["topics"]["command"] is None and doc["topics"]["mode"] is None


def test_figures_and_stale_outputs(tmp_path, capsys):
    n = 2000
    ref = sine(n)
    meas = 5 + 3.9 * np.sin(2 * np.pi * F * np.arange(n) / FS - 0.05)
    mode = np.r_[np.zeros(n // 2), np.full(n // 2, 2.0)]
    out = tmp_path / "out"
    bag = write_bag(tmp_path / "bag", {"/piezo/reference": ref, "/piezo/displacement": meas,
                                       "/piezo/u": meas / 1.7, "/piezo/mode": mode})
    rc, stdout, err = run_cli([bag, "--out", out], capsys)
    assert rc == 0, err
    want = ["desired_actual.png", "error_spectrum.png", "loop_u_d.png", "metrics.json",
            "tracking.png"]
    assert sorted(p.name for p in out.iterdir()) == want     # no temporary directory left
    for name in want[:-1]:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(load(out)["figures"]) == sorted(w for w in want if w.endswith(".png"))
    # the same DIR for a bag without the command topic: no stale loop_u_d.png, and a note
    bag2 = write_bag(tmp_path / "bag2", {"/piezo/reference": ref, "/piezo/displacement": meas})
    rc, stdout, err = run_cli([bag2, "--out", out], capsys)
    assert rc == 0, err
    assert not (out / "loop_u_d.png").exists()
    assert "loop_u_d.png not drawn: no command topic" in load(out)["notes"]
    assert "no command topic /piezo/u" in stdout


# --------------------------------------------------------------------------------------------
# hysteresis width (seed 000 Table 4: the width of the desired-actual curve perpendicular to
# the 45° line)
# --------------------------------------------------------------------------------------------

def _ellipse_sn(S, W, c, cycles=5, n=20_000, phase=0.3):
    """Points (y_d, y) whose rotated coordinates are s = S sin ψ (along the 45° line) and
    n = c s - (W/2) cos ψ (perpendicular): at level s the branches are W sqrt(1 - (s/S)²) apart,
    whatever the shear c, so the width is W (at s = 0)."""
    psi = phase + np.linspace(0, 2 * np.pi * cycles, n, endpoint=False)
    s = S * np.sin(psi)
    nn = c * s - W / 2 * np.cos(psi)
    return (s - nn) / np.sqrt(2), (s + nn) / np.sqrt(2), s


@pytest.mark.parametrize("S, W, c", [(7.0, 0.5, 0.0), (7.0, 0.5, 0.2), (3.0, 1.2, -0.35),
                                     (10.0, 0.01, 0.05)])
def test_hysteresis_width_of_a_known_ellipse(S, W, c):
    yd, y, _ = _ellipse_sn(S, W, c)
    assert metrics.hysteresis_width(yd, y) == pytest.approx(W, rel=1e-3)
    # shifted off the 45° line: the same loop, the same width
    assert metrics.hysteresis_width(yd + 2.0, y + 2.5) == pytest.approx(W, rel=1e-3)
    levels, w = metrics.hysteresis_width_profile(yd, y, levels=100)
    expect = W * np.sqrt(np.clip(1 - (levels / S) ** 2, 0, None))
    np.testing.assert_allclose(w, expect, rtol=0, atol=2e-3 * W)


def test_hysteresis_width_of_a_lagging_sine():
    # y_d = A sin θ, y = A sin(θ - φ): s = √2 A cos(φ/2) sin(θ - φ/2), n = -√2 A sin(φ/2) cos(..),
    # an ellipse with its axes along and across the 45° line, width 2√2 A sin(φ/2)
    A, phi = 4.0, 0.2
    th = np.linspace(0, 2 * np.pi * 8, 16_000, endpoint=False)
    yd, y = 5 + A * np.sin(th), 5 + A * np.sin(th - phi)
    want = 2 * np.sqrt(2) * A * np.sin(phi / 2)
    assert metrics.hysteresis_width(yd, y) == pytest.approx(want, rel=1e-3)
    # a lead gives the same width (the signed profile changes sign)
    assert metrics.hysteresis_width(yd, 5 + A * np.sin(th + phi)) == pytest.approx(want, rel=1e-3)
    _, w = metrics.hysteresis_width_profile(yd, y)
    assert np.nanmax(w) > 0 > np.nanmin(metrics.hysteresis_width_profile(
        yd, 5 + A * np.sin(th + phi))[1])
    # sensor noise (4 nm) does not split branches and barely moves the width
    rng = np.random.default_rng(0)
    noisy = y + rng.normal(0, 0.004, y.size)
    assert metrics.hysteresis_width(yd, noisy) == pytest.approx(want, rel=1e-2)
    # the percentage is of the desired trajectory's range (2A)
    m = metrics.tracking_metrics(yd, y)
    assert m["hysteresis_width_percent"] == pytest.approx(100 * m["hysteresis_width_um"] / (2 * A))


def test_hysteresis_width_without_a_loop():
    th = np.linspace(0, 2 * np.pi * 4, 4000, endpoint=False)
    yd = 5 + 4 * np.sin(th)
    # a gain and offset error is a straight line: zero width (it is not hysteresis)
    assert metrics.hysteresis_width(yd, 0.9 * yd + 0.3) == pytest.approx(0, abs=1e-12)
    # a single ramp (no reversal) or a constant has no loop at all
    ramp = np.linspace(0, 10, 500)
    assert math.isnan(metrics.hysteresis_width(ramp, ramp ** 1.1))
    assert math.isnan(metrics.hysteresis_width(np.ones(10), np.ones(10)))


# --------------------------------------------------------------------------------------------
# errors: one line, exit code 1, nothing written
# --------------------------------------------------------------------------------------------

@pytest.fixture
def good_bag(tmp_path):
    n = 4000
    ref = sine(n)
    return write_bag(tmp_path / "good", {"/piezo/reference": ref,
                                         "/piezo/displacement": ref * 0.99,
                                         "/piezo/mode": np.zeros(n)})


def assert_clean_error(rc, stdout, err, out, *fragments):
    assert rc == 1
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("piezo-analyze: error: "), err
    for f in fragments:
        assert f in lines[0], lines[0]
    assert stdout == ""
    assert not out.exists() or list(out.iterdir()) == []


def test_missing_topic(good_bag, tmp_path, capsys):
    out = tmp_path / "out"
    rc, stdout, err = run_cli([good_bag, "--out", out, "--measured", "/sensor/z"], capsys)
    assert_clean_error(rc, stdout, err, out, "/sensor/z", "--measured", "/piezo/displacement",
                       "/piezo/mode", "/piezo/reference")
    assert not out.exists()


def test_topic_of_another_type(tmp_path, capsys):
    ts = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / "bag"
    with BagWriter(bag) as w:
        w.add_topic("/piezo/reference", FLOAT64)
        w.add_topic("/piezo/displacement", STRING)
        w.write_float64("/piezo/reference", 1.0, 0)
        w.write("/piezo/displacement", ts.serialize_cdr(ts.types[STRING](data="x"), STRING), 0)
    out = tmp_path / "out"
    rc, stdout, err = run_cli([bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "/piezo/displacement", "is not std_msgs/msg/Float64")


def test_empty_topic(tmp_path, capsys):
    bag = write_bag(tmp_path / "bag", {"/piezo/reference": [1.0, 2.0], "/piezo/displacement": []})
    out = tmp_path / "out"
    rc, stdout, err = run_cli([bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "/piezo/displacement has no messages")


def test_truncated_bag(good_bag, tmp_path, capsys):
    (mcap,) = good_bag.glob("*.mcap")
    raw = mcap.read_bytes()
    mcap.write_bytes(raw[:len(raw) // 2])
    out = tmp_path / "out"
    out.mkdir()                       # an existing, empty DIR stays empty
    rc, stdout, err = run_cli([good_bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "truncated or corrupt")


def test_corrupt_bags(good_bag, tmp_path, capsys):
    (mcap,) = good_bag.glob("*.mcap")
    raw = bytearray(mcap.read_bytes())
    # damage inside a chunk: the chunk's CRC catches it
    raw[len(raw) // 3:len(raw) // 3 + 64] = bytes(64)
    mcap.write_bytes(bytes(raw))
    out = tmp_path / "out"
    rc, stdout, err = run_cli([good_bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, str(mcap), "corrupt")
    # random bytes
    mcap.write_bytes(np.random.default_rng(0).bytes(len(raw)))
    rc, stdout, err = run_cli([good_bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "not an MCAP file")
    # a metadata.yaml that is not YAML
    (good_bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    rc, stdout, err = run_cli([good_bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "metadata.yaml")


def test_nonexistent_bag(tmp_path, capsys):
    out = tmp_path / "out"
    rc, stdout, err = run_cli([tmp_path / "nope", "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "nope", "no such bag")


def test_failure_while_writing_leaves_nothing(good_bag, tmp_path, capsys, monkeypatch):
    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(figs, "error_spectrum", boom)
    out = tmp_path / "a" / "b"
    rc, stdout, err = run_cli([good_bag, "--out", out], capsys)
    assert_clean_error(rc, stdout, err, out, "disk full")
    assert not (tmp_path / "a").exists()
    # an existing DIR keeps its earlier outputs untouched
    out.mkdir(parents=True)
    (out / "metrics.json").write_text("{}")
    rc, stdout, err = run_cli([good_bag, "--out", out], capsys)
    assert rc == 1 and sorted(p.name for p in out.iterdir()) == ["metrics.json"]
    assert (out / "metrics.json").read_text() == "{}"


def test_many_segments_are_all_measured_but_not_all_plotted(tmp_path, capsys, monkeypatch):
    seen = {}
    for name in ("tracking", "desired_actual", "loop_u_d", "error_spectrum"):
        def fake(run, segs, *rest, _name=name):
            seen[_name] = len(segs)
            rest[-1].write_bytes(b"png")
        monkeypatch.setattr(figs, name, fake)
    n = 3000
    mode = ((np.arange(n) // 100) % 2).astype(float)          # 30 segments, FF / FB
    bag = write_bag(tmp_path / "bag", {"/piezo/reference": sine(n),
                                       "/piezo/displacement": sine(n) - 0.1, "/piezo/mode": mode})
    out = tmp_path / "out"
    rc, stdout, err = run_cli([bag, "--out", out, "--command", ""], capsys)
    assert rc == 0, err
    doc = load(out)
    assert len(doc["segments"]) == 30 and doc["segments"][1]["mode"] == "FB"
    assert seen == {"tracking": 12, "desired_actual": 12, "error_spectrum": 12}
    assert "30 segments: the figures show the first 12" in doc["notes"]
    assert doc["topics"]["command"] is None and not (out / "loop_u_d.png").exists()
