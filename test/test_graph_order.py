"""The graph started and stopped the way users do it, in orders nobody planned (real processes, real DDS).

Nodes are started one by one as ``ros2 run piezo_control <node>`` starts them (the console scripts with
one parameter file), with the recorder first, a stray subscriber and one node late; two graphs on one
domain; SIGINT and SIGKILL at awkward moments.  Every process a test starts is stopped by the test,
SIGINT first.
"""
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import stop_process
from piezo_control.tools.bag import BagError, bag_info, read_bag, read_bag_rosbags
from piezo_control.ros.nodes.recorder_node import CUSTOM_DATA_KEY
from piezo_control.core.scenario import load_scenario
from piezo_control.core.engine import run_scenario

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

STRAY = """
import sys, time, rclpy
from std_msgs.msg import Float64
rclpy.init(); n = rclpy.create_node('stray_echo')
got = []
n.create_subscription(Float64, sys.argv[1], lambda m: got.append(m.data), 10)   # `ros2 topic echo`'s QoS
print('listening', flush=True)
try:
    while rclpy.ok():
        rclpy.spin_once(n, timeout_sec=0.1)
except KeyboardInterrupt:
    pass
"""


def params_file(tmp_path, n_samples, bagdir, extra=None):
    """One parameter file for every node, as `ros2 run ... --params-file` users write it."""
    p = {"plant": {"ros__parameters": {"max_samples": n_samples, "recorders": 1}},
         "recorder": {"ros__parameters": {"bag_dir": str(bagdir)}}}
    for node, params in (extra or {}).items():
        p.setdefault(node, {"ros__parameters": {}})["ros__parameters"].update(params)
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(p))
    return f


def ros2_run(env, node, pfile, **kw):
    return subprocess.Popen([str(BIN / node), "--ros-args", "--params-file", str(pfile)], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def launch_bg(env, *args):
    """piezo-launch in the background, its log readable line by line."""
    return subprocess.Popen([str(BIN / "piezo-launch"), *args], env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def wait_started(p, timeout_s=180):
    """Read a launcher's output until the plant says the loop started; returns the lines read."""
    lines = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        ln = p.stdout.readline()
        lines.append(ln)
        if "lock-step start" in ln or not ln:
            break
    assert any("lock-step start" in ln for ln in lines), "".join(lines)
    return lines


def kill_child(p, module):
    """SIGKILL the one child process of launcher ``p`` that runs ``module``."""
    import psutil
    kids = [c for c in psutil.Process(p.pid).children(recursive=True) if module in " ".join(c.cmdline())]
    assert len(kids) == 1, kids
    kids[0].send_signal(signal.SIGKILL)


def report(bagdir):
    return yaml.safe_load(bag_info(bagdir)["custom_data"][CUSTOM_DATA_KEY])


def run_one_by_one(env, pfile, stray_topic, early, late):
    """The nodes as `ros2 run` users start them: the recorder first, a stray `ros2 topic echo` on
    ``stray_topic``, the ``early`` nodes 0.5 s apart, the ``late`` one 3 s after them (the plant must still be
    waiting).  Waits for the plant's "done:" (it stops at max_samples; the others run until stopped), stops
    every process SIGINT first, the recorder last (it must exit 0), and returns the plant's log lines."""
    procs = {}
    try:
        procs["recorder"] = ros2_run(env, "recorder", pfile)
        procs["stray"] = subprocess.Popen([sys.executable, "-c", STRAY, stray_topic], env=env,
                                          stdout=subprocess.PIPE, text=True)
        time.sleep(1.0)
        for node in early:
            procs[node] = ros2_run(env, node, pfile)
            time.sleep(0.5)
        time.sleep(3.0)
        assert procs["plant"].poll() is None
        procs[late] = ros2_run(env, late, pfile)
        logs = []
        t0 = time.monotonic()
        plant = procs["plant"]
        while time.monotonic() - t0 < 120:
            line = plant.stdout.readline()
            logs.append(line)
            if "done:" in line or (not line and plant.poll() is not None):
                break
        assert any("done:" in ln for ln in logs), "".join(logs)
        for name in ("trajectory", "feedforward", "feedback", "plant", "stray"):
            stop_process(procs[name])
        assert stop_process(procs["recorder"]) == 0, procs["recorder"].stdout.read()
    finally:
        for p in procs.values():
            stop_process(p)
    return logs


def test_ros2_run_one_by_one_recorder_first_stray_reader_and_a_late_node(ros_env, tmp_path):
    """Recorder first, then a stray `ros2 topic echo` on /piezo/reference, then the plant, feed-forward and
    trajectory, and the feedback 3 s late: nothing goes out before everyone is matched, the run does not
    stall at sample 0, and the bag holds every sample, equal to the offline engine."""
    n = 2500
    bagdir = tmp_path / "bag"
    pfile = params_file(tmp_path, n, bagdir)
    logs = run_one_by_one(ros_env, pfile, "/piezo/reference", ("plant", "feedforward", "trajectory"), "feedback")
    assert any("lock-step start" in ln for ln in logs)
    bag = read_bag(bagdir)
    rec = run_scenario(load_scenario([], [f"piezo_launch.duration_s:={n / 25000}"]))
    for topic, x in rec.signals.items():
        y = bag[f"/piezo/{topic}"]
        assert len(y) == n, topic
        assert np.max(np.abs(y.values - x)) <= 1e-9, topic
    rep = report(bagdir)
    assert rep["complete"], rep
    assert all(t["sent"] == n and t["sent_final"] for name, t in rep["topics"].items()
               if name.startswith("/piezo/")), rep["topics"]


def test_late_subscriber_sees_live_data_not_the_past(ros_env, tmp_path):
    """A reader that joins a running graph (`ros2 topic echo --once`) gets the current sample, not the first
    of a 10 000-sample history."""
    code = """
import sys, time, rclpy
from std_msgs.msg import Float64
from rclpy.qos import QoSProfile
rclpy.init(); n = rclpy.create_node('late_echo')
s = n.create_subscription(Float64, '/piezo/mode', lambda m: None, QoSProfile(depth=10), raw=True)
t0 = time.time()
while time.time() - t0 < 60:
    r = s.handle.take_message(Float64, True)
    if r is not None:
        print('seq', r[1]['publication_sequence_number'], flush=True); break
    time.sleep(0.01)
"""
    out = tmp_path / "run"
    launch = launch_bg(ros_env, "--processes", "piezo_launch.duration_s:=20", "--out", str(out))
    try:
        wait_started(launch)
        time.sleep(2.0)          # the loop has published thousands of samples (fewer than the old 10 000 history)
        c = subprocess.run([sys.executable, "-c", code], env=ros_env, capture_output=True, text=True, timeout=120)
        seq = [int(ln.split()[1]) for ln in c.stdout.splitlines() if ln.startswith("seq")]
        assert seq, c.stdout + c.stderr
        # live: a transient-local history would hand it the run's first sample (sequence number 1)
        assert seq[0] > 1, seq
    finally:
        stop_process(launch)


def test_sigint_stops_a_long_composed_run_at_once_and_the_bag_is_complete(ros_env, tmp_path):
    """SIGINT during a 60 s (simulated) composed run: the loop stops (it used to run to the end, minutes
    later), the launcher exits 130, and the bag holds the same number of samples on every topic, all the
    writers sent, with the completeness report saying so."""
    out = tmp_path / "run"
    p = launch_bg(ros_env, "piezo_launch.duration_s:=60", "--out", str(out))
    lines = []
    try:
        lines = wait_started(p)
        time.sleep(2.0)
        t_int = time.monotonic()
        p.send_signal(signal.SIGINT)
        rest, _ = p.communicate(timeout=60)
        t_exit = time.monotonic() - t_int
    finally:
        stop_process(p)
    log = "".join(lines) + rest
    assert p.returncode == 130 and "interrupted: stopping" in log, log[-3000:]
    assert t_exit < 30.0, t_exit            # the run itself would take minutes of wall time
    bag = read_bag(out / "bag")
    counts = [len(bag[f"/piezo/{s}"]) for s in ("reference", "u_ff", "u", "mode", "displacement")]
    # the stop lands between two samples, or inside one (its reading out, the answer not yet)
    assert max(counts) - min(counts) <= 1 and 0 < min(counts) < 1_500_000, counts
    rep = report(out / "bag")
    assert rep["complete"], rep
    assert all(t["recorded"] == t["sent"] and t["sent_final"] for t in rep["topics"].values()), rep


def test_sigkill_of_a_node_mid_run_is_named_and_the_bag_is_readable(ros_env, tmp_path):
    """SIGKILL of the feedback process mid-run: piezo-launch exits non-zero naming it; the bag that remains
    opens with both readers and holds what was recorded up to the kill."""
    out = tmp_path / "run"
    p = launch_bg(ros_env, "--processes", "piezo_launch.duration_s:=30", "--out", str(out))
    try:
        lines = wait_started(p)
        time.sleep(2.0)
        kill_child(p, "piezo_control.ros.nodes.feedback_node")
        rest, _ = p.communicate(timeout=120)
    finally:
        stop_process(p)
    log = "".join(lines) + rest
    assert p.returncode == 2, log[-3000:]
    assert "feedback exited (code -9)" in log, log[-3000:]
    bag = read_bag(out / "bag")
    d = bag["/piezo/displacement"]
    assert len(d) > 100
    assert len(read_bag_rosbags(out / "bag")["/piezo/displacement"]) == len(d)


def test_a_second_graph_on_the_domain_is_refused_and_the_first_runs_on(ros_env, tmp_path):
    """A second graph started on the same ROS_DOMAIN_ID while the first runs: no silent cross-feed.  The
    newcomer's nodes see the running graph and stop with one clear line (its launcher exits non-zero);
    the running graph is not disturbed: stopped later, its bag is complete and holds no sample of the
    newcomer (no interleaved sequence numbers)."""
    a = launch_bg(ros_env, "--processes", "piezo_launch.duration_s:=30", "--out", str(tmp_path / "a"))
    b = None
    try:
        lines = wait_started(a)
        b = launch_bg(ros_env, "piezo_launch.duration_s:=30", "--out", str(tmp_path / "b"))
        out_b, _ = b.communicate(timeout=180)
        a_ran_on = a.poll() is None
        if a_ran_on:
            a.send_signal(signal.SIGINT)
        out_a, _ = a.communicate(timeout=180)
    finally:
        stop_process(a)
        if b is not None:
            stop_process(b)
    out_a = "".join(lines) + out_a
    assert b.returncode != 0 and "shares ROS_DOMAIN_ID" in out_b, out_b[-3000:]
    assert "Traceback" not in out_a + out_b
    rep = report(tmp_path / "a" / "bag")
    assert not any("interleave" in x for x in rep["problems"]), rep["problems"]
    if a_ran_on:        # the newcomer was refused before it started: the first graph is undisturbed
        assert a.returncode == 130 and rep["complete"], out_a[-3000:]
    else:               # discovery slower than the newcomer's 2 s start-up: both stopped, loudly
        assert a.returncode != 0 and "shares ROS_DOMAIN_ID" in out_a, out_a[-3000:]


def _samples(bagdir) -> int:
    """The displacement samples a (recovered) bag holds, 0 when it has none."""
    try:
        return len(read_bag(bagdir)["/piezo/displacement"])
    except (BagError, KeyError):
        return 0


def test_recorder_killed_mid_run_leaves_a_recoverable_bag(ros_env, tmp_path):
    """SIGKILL of the recorder mid-run: the launcher says so (non-zero exit); the .partial bag is not
    readable as is (one line, no traceback) and piezo-recover gets back every chunk it had written: at least
    what a copy of the partial bag taken just before the kill recovers (how many samples that is depends
    on how fast the loaded machine ran the graph: 638 beside a second suite, against > 1000 idle)."""
    out = tmp_path / "run"
    partial = out / "bag.partial"
    snap = tmp_path / "snap" / "bag.partial"
    p = launch_bg(ros_env, "--processes", "piezo_launch.duration_s:=30", "--out", str(out))
    try:
        lines = wait_started(p)
        time.sleep(2.0)
        deadline = time.monotonic() + 90.0
        while True:                            # a copy of what is on disk that recovers some samples
            shutil.rmtree(snap.parent, ignore_errors=True)
            err = "no partial bag yet"
            if partial.is_dir():
                shutil.copytree(partial, snap)
                r0 = subprocess.run([str(BIN / "piezo-recover"), str(snap)], env=ros_env, capture_output=True,
                                    text=True, timeout=120)
                err = r0.stderr
                if r0.returncode == 0 and _samples(snap.parent / "bag") > 0:
                    break
            assert time.monotonic() < deadline, err
            time.sleep(1.0)
        kill_child(p, "piezo_control.ros.nodes.recorder_node")
        rest, _ = p.communicate(timeout=120)
    finally:
        stop_process(p)
    before = _samples(snap.parent / "bag")
    log = "".join(lines) + rest
    assert p.returncode == 2 and "recorder exited" in log, log[-3000:]
    assert partial.is_dir() and not (out / "bag").exists()
    with pytest.raises(BagError) as e:
        read_bag(partial)
    assert "\n" not in str(e.value)
    r = subprocess.run([str(BIN / "piezo-recover"), str(partial)], env=ros_env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    bag = read_bag(out / "bag")
    d = bag["/piezo/displacement"]
    assert len(d) >= before > 0
    # the recovered part is the run from its first sample on, without holes
    np.testing.assert_array_equal(np.diff(d.t_ns), 40_000)
    assert d.t_ns[0] == 0




def test_a_stop_while_a_child_is_still_starting_is_quiet(ros_env, tmp_path, capfd):
    """The launcher may stop a child at any moment of its start (a refused second graph stops its recorder
    at once): a SIGINT that lands while the interpreter still runs ``site`` (10-30 ms after exec here, with
    Python's KeyboardInterrupt handler and none of our code) or imports rclpy ends the child quietly, with
    no traceback, and leaves no half-written bag.  The delays sweep that window."""
    from piezo_control.ros.launcher import start_node
    bagdir = tmp_path / "bag"
    pfile = params_file(tmp_path, 100, bagdir)
    for delay_s in [0.003 * i for i in range(16)] + [0.3, 1.0]:
        p = start_node("recorder", pfile, dict(ros_env))
        try:
            time.sleep(delay_s)
            p.send_signal(signal.SIGINT)
            p.wait(timeout=60)
        finally:
            stop_process(p)
        out, err = capfd.readouterr()
        assert "Traceback" not in out + err, (delay_s, out + err)
        assert p.returncode in (0, -signal.SIGINT, 130), (delay_s, p.returncode, out + err)
    assert not list(tmp_path.rglob("*.partial")), list(tmp_path.rglob("*"))


def test_the_adaptive_feedforward_started_last_beside_a_stray_displacement_reader(ros_env, tmp_path):
    """Seed 004's fxnlms feed-forward also reads /piezo/displacement: recorder first, a stray reader on that
    topic, the plant, feedback and trajectory, the feed-forward 3 s late.  The plant waits for it (no reading
    goes out before it is matched), the loop does not stall at sample 0, and the bag is the offline engine's."""
    n = 1000
    bagdir = tmp_path / "bag"
    cfg = yaml.safe_load((REPO / "config" / "seed004_adaptive.yaml").read_text())
    cfg["feedforward"]["ros__parameters"].update(adaptive_taps=64, adaptive_path_taps=128)
    cfg.pop("piezo_launch")
    cfg["plant"]["ros__parameters"].update(max_samples=n, recorders=1)
    cfg["recorder"]["ros__parameters"]["bag_dir"] = str(bagdir)        # and its model: the bag's units
    pfile = tmp_path / "params.yaml"
    pfile.write_text(yaml.safe_dump(cfg))
    run_one_by_one(ros_env, pfile, "/piezo/displacement", ("plant", "feedback", "trajectory"), "feedforward")
    units = yaml.safe_load(bag_info(bagdir)["custom_data"]["piezo.units"])
    assert (units["input"], units["output"]) == ("kV", "mm")          # started as ros2 run does, from the file
    bag = read_bag(bagdir)
    sc = load_scenario([REPO / "config" / "seed004_adaptive.yaml"],
                       [f"piezo_launch.duration_s:={n / 1000}", "feedforward.adaptive_taps:=64",
                        "feedforward.adaptive_path_taps:=128"])
    rec = run_scenario(sc)
    for topic in ("reference", "reference_lead", "u_ff", "u", "displacement"):
        y = bag[f"/piezo/{topic}"]
        assert len(y) == n, topic
        assert np.max(np.abs(y.values - rec.signals[topic])) <= 1e-9, topic
    assert np.max(np.abs(rec.signals["reference_lead"] - rec.signals["reference"])) > 1e-4
    assert report(bagdir)["complete"]
