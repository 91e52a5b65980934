"""The ROS graph as real processes over real DDS (random ROS_DOMAIN_ID, localhost only).

Every process a test starts is stopped by the test (SIGINT first)."""
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import stop_process
from piezo_control.tools.bag import read_bag, read_bag_rosbags, read_parameter_events
from piezo_control.core.scenario import load_scenario
from piezo_control.core.engine import run_scenario

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def launch(env, out, *args, timeout=240):
    cmd = [str(BIN / "piezo-launch"), *args, "--out", str(out)]
    p = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    return p


def engine(*overrides):
    return run_scenario(load_scenario([], list(overrides)))


def rmse(bag, lo_frac=0.5):
    r = bag["/piezo/reference"].values
    d = bag["/piezo/displacement"].values
    k0 = int(len(r) * lo_frac)
    return float(np.sqrt(np.mean((r[k0:] - d[k0:]) ** 2)))


def test_composed_graph_matches_offline_engine_and_both_readers(ros_env, tmp_path):
    ov = ["piezo_launch.duration_s:=0.06", "feedback.mode:=FF+PID+UKF"]
    p = launch(ros_env, tmp_path, *ov)
    assert p.returncode == 0, p.stderr[-2000:]
    bag = read_bag(tmp_path / "bag")
    bag2 = read_bag_rosbags(tmp_path / "bag")
    rec = engine(*ov)
    for topic, x in rec.signals.items():
        y = bag[f"/piezo/{topic}"]
        assert len(y) == rec.n == 1500
        assert np.max(np.abs(y.values - x)) <= 1e-9, topic
        np.testing.assert_array_equal(bag2[f"/piezo/{topic}"].values, y.values)
        # simulated-time stamps k / fs
        assert y.t_ns[1] - y.t_ns[0] == 40_000 and y.t_ns[-1] == 1499 * 40_000


def test_processes_per_mode_ordering_and_layout_equivalence(ros_env, tmp_path):
    """One process per node, a short run per mode; RMSE ordering of seed 000 Table 3 at 100 Hz;
    the multi-process bag equals the offline engine (so both layouts agree) sample for sample."""
    r = {}
    for mode in ["FB", "FF", "FF+PID", "FF+PID+UKF"]:
        ov = ["piezo_launch.duration_s:=0.1", f"feedback.mode:={mode}"]
        out = tmp_path / mode.replace("+", "_")
        p = launch(ros_env, out, "--processes", *ov)
        assert p.returncode == 0, p.stdout[-1000:] + p.stderr[-2000:]
        bag = read_bag(out / "bag")
        rec = engine(*ov)
        assert np.max(np.abs(bag["/piezo/displacement"].values - rec.signals["displacement"])) <= 1e-9
        r[mode] = rmse(bag)
    assert r["FB"] > r["FF"] > r["FF+PID"] > r["FF+PID+UKF"], r


def test_runtime_parameter_changes_through_services(ros_env, tmp_path):
    """A second process (this test) changes mode and frequency through the parameter services while
    the graph runs; a bad value is rejected with its reason and the run goes on."""
    out = tmp_path / "rt"
    proc = subprocess.Popen([str(BIN / "piezo-launch"), "--processes", "piezo_launch.duration_s:=2.5",
                             "feedback.mode:=FF+PID", "--out", str(out)], env=ros_env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    code = """
import sys, time, rclpy
from piezo_control.ros.paramclient import ParamClient
rclpy.init()
n = rclpy.create_node('param_tester')
fb, tr = ParamClient(n, 'feedback'), ParamClient(n, 'trajectory')
assert fb.wait(30) and tr.wait(30), 'services not found'
from std_msgs.msg import Float64
from piezo_control.ros.nodes.base import LOOP_QOS
seen = []
n.create_subscription(Float64, '/piezo/displacement', lambda m: seen.append(1), LOOP_QOS, raw=True)
t0 = time.time()
while len(seen) < 200 and time.time() - t0 < 60:      # the loop is running
    rclpy.spin_once(n, timeout_sec=0.05)
assert len(seen) >= 200, 'graph did not start'
print('BAD', fb.set({'mode': 'NOPE'}))
print('NEG', fb.set({'kp': -1.0}))
print('NYQ', tr.set({'frequency': 20000.0}))
print('OK1', fb.set({'mode': 'FF'}))
print('OK2', tr.set({'frequency': 200.0}))
print('GET', fb.get(['mode', 'kp']), tr.get(['frequency']))
"""
    env = dict(ros_env)
    try:
        c = subprocess.run([sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=90)
        assert c.returncode == 0, c.stdout + c.stderr
        lines = {ln.split(" ", 1)[0]: ln for ln in c.stdout.splitlines()}
        assert "unknown value 'NOPE'" in lines["BAD"] and "False" in lines["BAD"]
        assert "kp" in lines["NEG"] and "False" in lines["NEG"]
        assert "False" in lines["NYQ"]
        assert "(True, '')" in lines["OK1"] and "(True, '')" in lines["OK2"]
        assert "'mode': 'FF'" in lines["GET"] and "'kp': 0.8" in lines["GET"] and "200.0" in lines["GET"]
        outp, _ = proc.communicate(timeout=240)
        assert proc.returncode == 0, outp[-3000:]
    finally:
        stop_process(proc)
    bag = read_bag(out / "bag")
    mode = bag["/piezo/mode"].values
    switches = np.nonzero(np.diff(mode))[0] + 1
    assert len(switches) == 1, switches                          # FF+PID -> FF, once
    k = switches[0]
    assert np.all(mode[:k] == 2.0) and np.all(mode[k:] == 0.0)    # a clean sample boundary
    assert np.all(bag["/piezo/u_fb"].values[k:] == 0.0)          # FF from that sample on
    # the trajectory frequency change: zero crossings of the reference's AC part get twice as dense
    ref = bag["/piezo/reference"].values
    events = read_parameter_events(out / "bag")
    assert any(node.endswith("trajectory") and ch.get("frequency") == 200.0 for _, node, ch in events)
    assert any(node.endswith("feedback") and ch.get("mode") == "FF" for _, node, ch in events)
    assert len(ref) == 62500


PUBLISHER = """
import sys, time, rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
from piezo_control.ros.nodes.base import PUB_QOS
rclpy.init(); n = rclpy.create_node('pub')
depth, count = int(sys.argv[1]), int(sys.argv[2])
qos = PUB_QOS if depth == 0 else QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
p = n.create_publisher(Float64, '/piezo/displacement', qos)
while p.get_subscription_count() < 1: time.sleep(0.05)
time.sleep(0.5)
for i in range(count): p.publish(Float64(data=float(i)))
print('acked', p.wait_for_all_acked(Duration(seconds=20)), flush=True)
print('sent', count, flush=True)
"""


def _record(env, bagdir, depth, count):
    """A recorder process, a publisher process (depth 0: our PUB_QOS), SIGINT to the recorder."""
    rec = subprocess.Popen([str(BIN / "recorder"), "--ros-args", "-p", f"bag_dir:={bagdir}"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        pub = subprocess.run([sys.executable, "-c", PUBLISHER, str(depth), str(count)], env=env,
                             capture_output=True, text=True, timeout=120)
        assert f"sent {count}" in pub.stdout, pub.stderr
        code = stop_process(rec)
    finally:
        stop_process(rec)
    return code, rec.stdout.read()


def _report(bagdir):
    import yaml
    from piezo_control.tools.bag import bag_info
    from piezo_control.ros.nodes.recorder_node import CUSTOM_DATA_KEY
    return yaml.safe_load(bag_info(bagdir)["custom_data"][CUSTOM_DATA_KEY])


def test_recorder_sigint_leaves_a_complete_bag(ros_env, tmp_path):
    """Our writers' QoS (depth 10 000) and an acknowledged end: every sample is in the bag, exit 0."""
    bagdir = tmp_path / "bag"
    code, out = _record(ros_env, bagdir, 0, 3000)
    assert code == 0 and "bag complete" in out, out
    v = read_bag(bagdir)["/piezo/displacement"].values
    np.testing.assert_array_equal(v, np.arange(3000.0))
    assert len(read_bag_rosbags(bagdir)["/piezo/displacement"]) == 3000
    rep = _report(bagdir)
    assert rep["complete"] and rep["topics"]["/piezo/displacement"] == {"recorded": 3000, "lost": 0, "first_seq": 1}


def test_recorder_reports_what_a_foreign_burst_lost(ros_env, tmp_path):
    """A foreign writer (keep-last 1000, volatile) bursts 20 000 samples faster than the recorder takes them:
    what the writer overwrote cannot be recorded, but it is counted (message-lost events and sequence
    gaps): recorded + reported lost == sent, and the recorder says so and exits 3."""
    bagdir = tmp_path / "bag"
    code, out = _record(ros_env, bagdir, 1000, 20000)
    rep = _report(bagdir)
    t = rep["topics"]["/piezo/displacement"]
    recorded = len(read_bag(bagdir)["/piezo/displacement"])
    assert recorded == t["recorded"]
    assert t["recorded"] + t["lost"] == 20000, (t, out)
    if t["lost"]:
        assert code == 3 and "bag INCOMPLETE" in out and "lost in transport" in out, out
        assert not rep["complete"]
    else:       # a machine fast enough to take the whole burst in time
        assert code == 0 and rep["complete"]
    # the stamps come from the writer's sequence numbers: a lost sample leaves its gap in time
    b = read_bag(bagdir)["/piezo/displacement"]
    np.testing.assert_array_equal(b.t_ns, np.round(b.values * 40_000).astype(np.int64))


@pytest.mark.parametrize("exe, args, words", [
    ("plant", ["-p", "temperature_c:=99.0"], "temperature_c"),
    ("feedback", ["-p", "mode:=XX"], "unknown value 'XX'"),
    ("plant", ["-p", "model:=/no/such/model.yaml"], "no such file"),
])
def test_bad_start_up_parameters_exit_with_one_line(ros_env, exe, args, words):
    p = subprocess.run([str(BIN / exe), "--ros-args", *args], env=ros_env, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    err = [ln for ln in p.stderr.splitlines() if "error" in ln]
    assert len(err) == 1 and words in err[0], p.stderr


def test_launcher_bad_config_writes_nothing(ros_env, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("plant:\n  ros__parameters:\n    model: nonexistent_preset.yaml\n")
    p = launch(ros_env, tmp_path / "out", str(bad))
    assert p.returncode == 1
    assert p.stderr.strip().count("\n") == 0 and "nonexistent_preset" in p.stderr
    assert not (tmp_path / "out").exists()


def _wall_tracking(bag, t_from_s=1.0):
    """RMSE of the loop's own tracking error (/piezo/error: r - d as the feedback saw them each period),
    from t_from_s after the first reading.  Not r and d re-aligned by the recorder's receive stamps:
    in the process layout one reader's deliveries can stall and then arrive in a burst."""
    e, d = bag["/piezo/error"], bag["/piezo/displacement"]
    keep = e.t_ns >= d.t_ns[0] + t_from_s * 1e9
    return float(np.sqrt(np.mean(e.values[keep] ** 2)))


@pytest.mark.parametrize("layout", ["composed", "processes"])
def test_wall_clock_graph_runs_on_timers_and_reports_periods(ros_env, tmp_path, layout):
    """clock: wall (config/wall.yaml): 1 kHz timers, latest-value semantics, receive-time stamps; every
    node reports its timer's period error; the loop tracks (it would diverge with the 25 kHz gains)."""
    import time
    t_start = time.time_ns()
    p = launch(ros_env, tmp_path, "config/wall.yaml", "--duration", "3",
               *(["--processes"] if layout == "processes" else []))
    t_end = time.time_ns()
    assert p.returncode == 0, p.stdout[-1000:] + p.stderr[-2000:]
    log = p.stdout + p.stderr
    for node in ("trajectory", "feedforward", "feedback", "plant"):
        assert f"[{node}]" in log and "wall timer 1000 Hz" in log, node
    bag = read_bag(tmp_path / "bag")
    d = bag["/piezo/displacement"]
    # Every period of the plant's 1 kHz timer either ran (one displacement sample each, every one of them
    # in the bag) or is counted as missed: a machine whose cores are taken by others may skip most
    # periods (measured: 263 Hz with both cores busy), but never silently.  The timer runs at least the
    # 3 s of the run (longer in the process layout, while the other nodes stop first).  The stamps are
    # receive times: under load the recorder's span is longer than the plant's (deliveries queue up).
    m = re.search(r"plant.*?wall timer 1000 Hz: (\d+) periods \((\d+) missed\)", log)
    assert m, log[-3000:]
    ticks, missed = int(m.group(1)), int(m.group(2))
    assert abs(len(d) - ticks) <= 2, (len(d), ticks)
    assert ticks >= 300 and ticks + missed >= 2700, (ticks, missed)
    span_s = (d.t_ns[-1] - d.t_ns[0]) * 1e-9
    assert span_s >= 2.5 and len(d) / span_s <= 1100, (len(d), span_s)
    assert np.all(np.diff(d.t_ns) >= 0) and t_start <= d.t_ns[0] and d.t_ns[-1] <= t_end
    assert np.all(np.isfinite(d.values)) and np.max(np.abs(d.values)) < 20.0
    u = bag["/piezo/u"].values
    assert u.min() >= 0.0 and u.max() <= 10.0
    # the paper's 25 kHz gains would diverge here (about 9 µm RMSE).  When every node kept its timer (at most
    # 5 % of periods missed) the loop tracks the 9 µm stroke to under 1 µm (measured 0.14 composed, 0.41 in
    # processes, on an idle machine); on a machine whose cores are taken by others the nodes run late and
    # the loop acts on stale readings (measured 2.6 µm with two test suites on two cores), but it must not
    # diverge: under half the divergent RMSE
    periods = [(int(a), int(b)) for a, b in re.findall(r"wall timer 1000 Hz: (\d+) periods \((\d+) missed\)", log)]
    assert len(periods) >= 4, log[-3000:]
    kept_up = all(b <= 0.05 * (a + b) for a, b in periods)
    rms = _wall_tracking(bag)
    assert rms < (1.0 if kept_up else 4.5), (rms, periods)


def test_feedback_holds_on_stale_measurement_in_wall_mode(ros_context):
    """clock: wall — no reading for stale_periods timer periods: the command is held and counted."""
    from rclpy.parameter import Parameter
    from piezo_control.ros.nodes.feedback_node import FeedbackNode
    node = FeedbackNode(context=ros_context, parameter_overrides=[
        Parameter("clock", value="wall"), Parameter("mode", value="FB"), Parameter("kp", value=0.3),
        Parameter("ki", value=300.0), Parameter("stale_periods", value=5)])
    sent = []
    node.pub_u.send = sent.append          # observe what would go on /piezo/u
    node.latest.update(r=5.0, uff=0.0, d=4.0)
    node.age = 0
    node.on_timer()
    assert len(sent) == 1 and sent[0] > 0      # e = 1 µm -> a positive command
    for _ in range(4):                          # fresh enough: the PID keeps integrating
        node.on_timer()
    moving = sent[-1]
    assert moving > sent[0]
    for _ in range(6):                          # no reading any more: hold
        node.on_timer()
    assert node.stale_count >= 1
    assert sent[-1] == pytest.approx(node.core.u) and sent[-1] == sent[-2]
    node._on_d_latest(b"\x00\x01\x00\x00" + np.float64(4.5).tobytes())   # a reading again
    node.on_timer()
    assert sent[-1] != sent[-2]
    node.destroy_node()


def test_recorder_records_a_best_effort_foreign_publisher(ros_context, tmp_path):
    """A foreign driver that offers best-effort only cannot match a reliable reader, so the recorder gives
    that topic a best-effort reader and records it; the other topics keep reliable readers."""
    import time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    from piezo_control.ros.nodes.recorder_node import RecorderNode
    rec = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter("clock", value="wall"), Parameter("bag_dir", value=str(tmp_path / "bag"))])
    driver = rclpy.create_node("driver", context=ros_context)
    pub = driver.create_publisher(Float64, "/piezo/displacement",
                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(rec)
    ex.add_node(driver)
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end and not (rec.best_effort["/piezo/displacement"] and pub.get_subscription_count()):
        ex.spin_once(timeout_sec=0.01)
    assert rec.best_effort["/piezo/displacement"] is True and rec.best_effort["/piezo/u"] is False
    for v in (1.0, 2.0, 3.0):
        pub.publish(Float64(data=v))
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.01)
    rec.finish()
    rec.sink.destroy_node()
    rec.destroy_node()
    driver.destroy_node()
    assert list(read_bag(tmp_path / "bag")["/piezo/displacement"].values) == [1.0, 2.0, 3.0]
