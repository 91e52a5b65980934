"""A law added from outside the package: a toy inverse and a toy controller registered here, chosen by
parameter, run in the offline engine, the batch engine and the ROS graph (this file is loaded into the
node processes through PIEZO_PLUGINS), with the same samples everywhere.  And the run-time parameter
table: every run-time parameter applies through the same setter in the engine and in a node's core.

This module must import without the test helpers (conftest is not on a node's path)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from piezo_control.core.laws import CONTROLLERS, INVERSES, Controller, Inverse
from piezo_control.core.laws.base import PerRowBatch

HERE = Path(__file__).resolve()
REPO = HERE.parents[1]
BIN = Path(sys.executable).parent


@INVERSES.register("toy_linear")
class ToyLinearInverse(Inverse):
    """u = 0.9 y / (k1 k2): the stage taken for linear, no hysteresis model at all."""

    def __init__(self, spec=None, g_before: float = 1.0, g_after: float = 1.0):
        self.k = 1.0 / g_before

    @staticmethod
    def check(spec):
        return None

    def step(self, y: float) -> float:
        return 0.9 * y * self.k


@CONTROLLERS.register("toy_pi")
class ToyPI(Controller):
    """u_fb = kp e + ki T sum(e), with a leak, written without the package's PID (no batch path)."""

    code = 7
    integrating = True

    def __init__(self, p: dict, fs: float):
        self.kp, self.ki, self.T = float(p["kp"]), float(p["ki"]), 1.0 / fs
        self.s = 0.0

    def reset(self):
        self.s = 0.0

    @property
    def ki(self):
        return self._ki

    @ki.setter
    def ki(self, v):
        self._ki = v

    def step(self, e: float) -> float:
        self.s = 0.9999 * self.s + e * self.T
        return self.kp * e + self._ki * self.s

    def unwind(self, e: float) -> None:
        self.s -= e * self.T

    def set_params(self, p: dict) -> None:
        self.kp, self._ki = float(p["kp"]), float(p["ki"])


OV = ["piezo_launch.duration_s:=0.04", "feedback.controller:=toy_pi", "feedback.combine:=sum",
      "feedback.kp:=0.3", "feedforward.inverse:=toy_linear"]


def _scenario(extra=()):
    from piezo_control.core.scenario import load_scenario
    return load_scenario([], OV + list(extra))


def test_toy_laws_run_in_the_offline_and_batch_engines_alike():
    from piezo_control.core.batch_engine import run_batch
    from piezo_control.core.engine import GraphCores, run_scenario
    g = GraphCores(_scenario())
    assert type(g.fb.controller) is ToyPI and type(g.ff.inverse) is ToyLinearInverse
    assert g.fb.mode == "sum+toy_pi" and g.fb.mode_code == 100 + 7
    rec = run_scenario(_scenario())
    u_ff = rec.signals["u_ff"]
    r_lead = rec.signals["reference_lead"]
    # the toy inverse really ran: u_ff = 0.9 y_lead / (k1 k2) of the nominal model
    assert np.allclose(u_ff, 0.9 * r_lead * g.ff.inverse.k, rtol=1e-12, atol=0)
    assert np.all(rec.signals["mode"] == 107.0)
    with pytest.warns(UserWarning, match="no batch path"):
        PerRowBatch._warned.discard("ToyPI")
        [brec] = run_batch([_scenario()])
    for name, x in rec.signals.items():
        assert np.max(np.abs(brec.signals[name] - x)) <= 1e-9, name
    # and the loop closes: the toy PI tracks the 9 µm stroke, worse than seed 000's FF+PID+UKF
    seed = run_scenario(_scenario(["feedback.controller:=pid_ukf", "feedforward.inverse:=mpi"]))
    e_toy = rec.signals["reference"][500:] - rec.signals["displacement"][500:]
    e_seed = seed.signals["reference"][500:] - seed.signals["displacement"][500:]
    assert np.sqrt(np.mean(e_seed ** 2)) < np.sqrt(np.mean(e_toy ** 2)) < 9.0


def test_toy_laws_in_the_ros_graph_equal_the_engine(ros_env, tmp_path):
    """Each node its own process, the toy laws loaded from this file: the bag equals the engine."""
    from piezo_control.core.engine import run_scenario
    from piezo_control.tools.bag import read_bag
    env = dict(ros_env, PIEZO_PLUGINS=str(HERE))
    p = subprocess.run([str(BIN / "piezo-launch"), "--processes", *OV, "--out", str(tmp_path)], env=env,
                       cwd=REPO, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    bag = read_bag(tmp_path / "bag")
    rec = run_scenario(_scenario())
    for name, x in rec.signals.items():
        y = bag[f"/piezo/{name}"].values
        assert len(y) == rec.n and np.max(np.abs(y - x)) <= 1e-9, name
    assert np.all(bag["/piezo/mode"].values == 107.0)


def test_an_unknown_law_is_one_line_and_a_broken_plugin_names_itself(ros_env, tmp_path):
    from piezo_control.core.scenario import ConfigError, load_scenario
    with pytest.raises(ConfigError, match="unknown controller 'nope' \\(known: .*pid_ukf"):
        load_scenario([], ["feedback.controller:=nope"])
    bad = tmp_path / "broken_plugin.py"
    bad.write_text("raise RuntimeError('boom')\n")
    env = dict(ros_env, PIEZO_PLUGINS=str(bad))
    p = subprocess.run([str(BIN / "piezo-sim"), "run", "feedback.controller:=toy_pi", "--out", str(tmp_path / "o")],
                       env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0 and "Traceback" not in p.stderr, p.stderr
    assert "PIEZO_PLUGINS" in p.stderr and "boom" in p.stderr and p.stderr.strip().count("\n") == 0, p.stderr


def test_every_runtime_parameter_applies_alike_in_the_engine_and_the_node_core():
    """Walk the spec table: each run-time parameter, set to a second valid value, reaches the engine's
    core and a node's core (built by the same factory) through the same setter, with the same effect on
    the next samples."""
    from piezo_control.core.cores import apply_runtime, make_feedback, make_feedforward, make_trajectory
    from piezo_control.core.engine import GraphCores
    from piezo_control.core.params import NODE_PARAMS
    from piezo_control.core.scenario import load_scenario
    second = {"shape": "triangle", "amplitude": 3.0, "offset": 2.0, "frequency": 150.0, "steps": 3,
              "step_time_s": 2e-4, "chirp_start_hz": 5.0, "chirp_duration_s": 0.5, "harmonics": 3,
              "lead": False, "lead_include_zoh": False, "trajectory_shape": "triangle",
              "trajectory_frequency": 150.0, "mode": "FF+PID", "controller": "pid", "combine": "feedback_only",
              "kp": 0.5, "ki": 300.0, "kd": 1e-5, "measurement_filter_alpha": 0.9, "max_samples": 10,
              "envelope_rate_per_s": -0.32, "offset_rate_per_s": 0.04, "second_amplitude": 0.5, "second_harmonic": 4,
              "watchdog_s": 3.0}
    make = {"trajectory": make_trajectory, "feedforward": make_feedforward, "feedback": make_feedback}
    walked = []
    for node, specs in NODE_PARAMS.items():
        for spec in specs:
            if not spec.runtime:
                continue
            assert spec.name in second, f"{node}.{spec.name} is run-time: give it a second value here"
            walked.append(f"{node}.{spec.name}")
            if node not in make:
                continue                                  # read by the node itself (plant)
            value = spec.check(second[spec.name])
            g = GraphCores(load_scenario([], ["piezo_launch.duration_s:=0.01"]))
            p = dict(g.p[node], sample_rate_hz=g.p[node]["sample_rate_hz"])
            core = make[node](p)
            for _ in range(20):
                g.step()
            ref = []
            # the node's core sees the same inputs as the engine's (replayed from the engine's samples)
            g2 = GraphCores(load_scenario([], ["piezo_launch.duration_s:=0.01"]))
            ins = [_inputs(g2, node) for _ in range(20)]
            for x in ins:
                _feed(core, node, x)
            g.set_param(node, spec.name, value)
            implied = apply_runtime(node, core, p, {spec.name: value})
            assert g.p[node][spec.name] == value and implied[spec.name] == value
            for _ in range(30):
                x = _inputs(g, node)
                ref.append((_feed(core, node, x), x[-1]))
            for got, want in ref:
                assert np.allclose(np.asarray(got, dtype=float), np.asarray(want, dtype=float), rtol=0,
                                   atol=1e-12), (node, spec.name)
    assert len(walked) >= 20, walked


def _inputs(g, node):
    """One engine sample: this node's inputs and the engine core's own output for them."""
    out = g.step()
    r, r_lead, u_ff, u, u_fb, e, ki, mode, d, U = out
    if node == "trajectory":
        return ((), r)
    if node == "feedforward":
        return ((r,), (u_ff, r_lead))
    return ((r, u_ff, d), (u, u_fb, e, ki))


def _feed(core, node, x):
    args = x[0]
    if node == "trajectory":
        return core.step()
    return core.step(*args)


def test_law_switches_through_the_parameter_services_mirror_mode(ros_env, tmp_path):
    """`ros2 param set feedback controller ...` on a running graph: the law switches at a sample
    boundary, and mode / controller / combine always describe what runs."""
    import json
    import signal
    import time
    from piezo_control.tools.bag import read_bag
    out = tmp_path / "rt"
    proc = subprocess.Popen([str(BIN / "piezo-launch"), "--processes", "piezo_launch.duration_s:=0.6",
                             "feedback.mode:=FF+PID", "--out", str(out)], env=ros_env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    code = """
import json, time, rclpy
from std_msgs.msg import Float64
from piezo_control.ros.nodes.base import LOOP_QOS
from piezo_control.ros.paramclient import ParamClient
rclpy.init()
n = rclpy.create_node('law_tester')
fb = ParamClient(n, 'feedback')
assert fb.wait(30), 'services not found'
seen = []
n.create_subscription(Float64, '/piezo/displacement', lambda m: seen.append(1), LOOP_QOS, raw=True)
def settle(k):
    t0 = time.time()
    goal = len(seen) + k
    while len(seen) < goal and time.time() - t0 < 30:
        rclpy.spin_once(n, timeout_sec=0.02)
settle(300)
names = ['mode', 'controller', 'combine']
out = {}
out['ukf'] = (fb.set({'controller': 'pid_ukf'}), fb.get(names)); settle(300)
out['fbonly'] = (fb.set({'combine': 'feedback_only'}), fb.get(names)); settle(300)
out['ff'] = (fb.set({'mode': 'FF'}), fb.get(names)); settle(300)
out['fb'] = (fb.set({'mode': 'FB'}), fb.get(names)); settle(300)
out['bad'] = (fb.set({'controller': 'nope'}), fb.get(names))
print('JSON', json.dumps(out))
"""
    try:
        c = subprocess.run([sys.executable, "-c", code], env=ros_env, cwd=REPO, capture_output=True, text=True,
                           timeout=120)
        assert c.returncode == 0, c.stdout + c.stderr
        res = json.loads(c.stdout.split("JSON ", 1)[1])
        outp, _ = proc.communicate(timeout=240)
        assert proc.returncode == 0, outp[-3000:]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    assert res["ukf"][0] == [[True, ""]] and res["ukf"][1] == {"mode": "FF+PID+UKF", "controller": "pid_ukf",
                                                               "combine": "sum"}
    assert res["fbonly"][0] == [[True, ""]] and res["fbonly"][1] == {"mode": "", "controller": "pid_ukf",
                                                                     "combine": "feedback_only"}
    assert res["ff"][0] == [[True, ""]] and res["ff"][1] == {"mode": "FF", "controller": "none", "combine": "sum"}
    assert res["fb"][1] == {"mode": "FB", "controller": "pid", "combine": "feedback_only"}
    assert res["bad"][0][0][0] is False and "unknown controller 'nope'" in res["bad"][0][0][1]
    assert res["bad"][1] == res["fb"][1]                                           # refused, nothing changed
    mode = read_bag(out / "bag")["/piezo/mode"].values
    runs = [mode[0]] + [m for a, m in zip(mode[:-1], mode[1:]) if m != a]
    assert runs == [2.0, 3.0, 112.0, 0.0, 1.0], runs   # FF+PID, FF+PID+UKF, feedback_only+pid_ukf, FF, FB


def test_series_puts_the_inverse_after_the_controller():
    """combine: series, u = H^-1(PID(e)) (seeds 002–004's arrangement): the model's inverse linearises the
    stage for the PID, which then tracks a 50 Hz sine several times better than the PID alone on the
    voltage (seed 000's FB); a feed-forward inverse as well, or series without a controller, is refused."""
    from piezo_control.core.engine import run_scenario
    from piezo_control.core.scenario import ConfigError, load_scenario
    base = ["piezo_launch.duration_s:=0.1", "trajectory.frequency:=50.0"]

    def rmse(*ov):
        rec = run_scenario(load_scenario([], base + list(ov)))
        e = rec.signals["reference"][1250:] - rec.signals["displacement"][1250:]
        return float(np.sqrt(np.mean(e ** 2))), rec

    series, rec = rmse("feedforward.inverse:=none", "feedback.combine:=series", "feedback.controller:=pid",
                       "feedback.kp:=0.8", "feedback.ki:=10000.0")
    fb, _ = rmse("feedback.mode:=FB")
    assert series < fb / 5, (series, fb)                      # measured 0.097 vs 0.997 µm
    assert np.all(rec.signals["u_ff"] == 0.0) and np.all(rec.signals["mode"] == 121.0)
    with pytest.raises(ConfigError, match="feedforward.inverse: none"):
        load_scenario([], base + ["feedback.combine:=series", "feedback.controller:=pid"])
    with pytest.raises(ConfigError, match="series needs a controller"):
        load_scenario([], base + ["feedforward.inverse:=none", "feedback.combine:=series",
                                  "feedback.controller:=none"])


def test_the_controller_side_reads_a_typed_model_and_builds_no_simulator_block(monkeypatch, tmp_path):
    """modelfile.load_spec: the parts the controller uses (linear blocks for the lead, the DC gains
    around the hysteresis, limits, the inverse by type), checked by their own classes; the plant's
    blocks are not built (a broken hysteresis block is the plant's error, a broken amplifier is both's)."""
    import yaml
    from piezo_control.core import modelfile
    from piezo_control.core.modelfile import ModelFileError, load_model, load_spec, resolve_config_path

    def no_build(*a, **k):
        raise AssertionError("the controller side built a simulator block")
    monkeypatch.setattr(modelfile, "build_block", no_build)
    m = yaml.safe_load(open(resolve_config_path("model_seed000_nominal.yaml")))
    m["blocks"][2]["weights"] = m["blocks"][2]["weights"][:-1]          # mpi: 9 weights, 10 thresholds
    f = tmp_path / "m.yaml"
    f.write_text(yaml.safe_dump(m))
    spec = load_spec(f)
    assert spec.inverse_type == "mpi" and len(spec.lead_systems) == 2
    amp, pea = spec.lead_systems
    assert spec.gain_before_hysteresis == amp.gain * pea.gain and spec.gain_after_hysteresis == 1.0
    assert spec.limits["amplifier_input_v"] == [0, 10] and spec.amplifier_gain == amp.gain
    monkeypatch.undo()
    with pytest.raises(ModelFileError, match=r"block 2 \(mpi\): mpi: 9 weights for 10 thresholds"):
        load_model(f)
    m["blocks"][0]["den"] = [1, -5.0, 3.0]
    f2 = tmp_path / "m2.yaml"
    f2.write_text(yaml.safe_dump(m))
    with pytest.raises(ModelFileError, match=r"block 0 \(amplifier\): .*real part > 0"):
        load_spec(f2)
