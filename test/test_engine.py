"""The offline engine and scenario handling: seed 000's ordering, determinism, config errors."""
import numpy as np
import pytest

from piezo_control.core.modelfile import ModelFileError
from piezo_control.core.scenario import load_scenario
from piezo_control.core.engine import run_scenario

MODES = ["FB", "FF", "FF+PID", "FF+PID+UKF"]


def rmse_of(mode, *extra, duration=0.2):
    sc = load_scenario([], [f"feedback.mode:={mode}", f"piezo_launch.duration_s:={duration}", *extra])
    rec = run_scenario(sc)
    k0 = rec.n // 2                       # after the start-up transient
    e = rec.signals["reference"][k0:] - rec.signals["displacement"][k0:]
    return float(np.sqrt(np.mean(e**2))), rec


def test_table3_ordering_at_100hz_sine():
    """Seed 000 Table 3, 100 Hz sine: FB > FF > FF+PID > FF+PID+UKF (RMSE)."""
    r = {m: rmse_of(m)[0] for m in MODES}
    assert r["FB"] > r["FF"] > r["FF+PID"] > r["FF+PID+UKF"], r
    # the UKF's gain is worth more than noise: at least 5 % better than the fixed-gain PID
    assert r["FF+PID+UKF"] < 0.95 * r["FF+PID"], r


def test_deterministic_and_seeded():
    a = rmse_of("FF+PID", duration=0.02)[1]
    b = rmse_of("FF+PID", duration=0.02)[1]
    c = rmse_of("FF+PID", "plant.seed:=12345", duration=0.02)[1]
    for t in a.signals:
        np.testing.assert_array_equal(a.signals[t], b.signals[t])
    assert np.max(np.abs(a.signals["displacement"] - c.signals["displacement"])) > 1e-4


def test_voltage_limits_always_enforced():
    # a stroke beyond the stage's reach: the command saturates but never leaves 0..10 V
    _, rec = rmse_of("FF+PID+UKF", "trajectory.amplitude:=12.0", duration=0.02)
    u = rec.signals["u"]
    assert u.min() >= 0.0 and u.max() <= 10.0
    assert np.isclose(u.max(), 10.0)
    assert rec.signals["amplified_voltage"].max() <= 150.0 + 1e-9


def test_schedule_switches_at_exact_samples():
    sc = load_scenario(["config/demo.yaml"], ["piezo_launch.duration_s:=0.04",
                        "piezo_launch.schedule:=['0.01 feedback.mode:=FF', '0.03 feedback.mode:=FF+PID']"])
    rec = run_scenario(sc)
    m = rec.signals["mode"]
    assert list(np.nonzero(np.diff(m))[0] + 1) == [250, 750]
    assert m[0] == 1.0 and m[300] == 0.0 and m[-1] == 2.0


@pytest.mark.parametrize("override, words", [
    ("feedback.mode:=XX", "unknown value 'XX'"),
    ("feedback.kp:=-1", "below the allowed range"),
    ("trajectory.frequency:=20000", "above the allowed range"),
    ("trajectory.frequency:=.nan", "must be finite"),
    ("nosuchnode.x:=1", "unknown node 'nosuchnode'"),
    ("plant.nosuch:=1", "has no parameter 'nosuch'"),
    ("plant.model:=/no/such/file.yaml", None),
])
def test_bad_parameters_are_rejected_with_a_reason(override, words):
    with pytest.raises(ModelFileError) as ei:
        sc = load_scenario([], [override])
        from piezo_control.core.engine import GraphCores
        GraphCores(sc)
    msg = str(ei.value)
    assert "\n" not in msg
    if words:
        assert words in msg


def test_bad_config_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("feedback:\n  ros__parameters:\n    mode: [unclosed\n")
    with pytest.raises(ModelFileError, match="not valid YAML"):
        load_scenario([str(p)])
    p.write_text("feedback:\n  mode: FF\n")
    with pytest.raises(ModelFileError, match="no ros__parameters"):
        load_scenario([str(p)])


def test_defaults_equal_the_shipped_config():
    """config/piezo.yaml says what the defaults are; they must be the parameter specs' defaults."""
    a = load_scenario([])
    b = load_scenario(["config/piezo.yaml"])
    assert a.params == b.params
