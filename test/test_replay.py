"""piezo-replay: paced republishing over real DDS, and driving the simulated plant with a recorded /piezo/u.

Every process a test starts is stopped by the test (SIGINT first)."""
import json
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import stop_process
from piezo_control.ros import replay
from piezo_control.tools.bag import CUSTOM_DATA_KEY, BagWriter, bag_info, read_bag
from piezo_control.core.scenario import load_scenario
from piezo_control.core.engine import run_scenario
from piezo_control.tools.bag import write_recording
from piezo_control.core.plant_factory import make_plant

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    """0.02 s of the default graph (FF+PID+UKF, 100 Hz sine) from the offline engine: 500 samples x 10 topics."""
    path = tmp_path_factory.mktemp("rec") / "bag"
    write_recording(run_scenario(load_scenario([], ["piezo_launch.duration_s:=0.02"])), path)
    return path


def write_bag(path, t_ns, **topics):
    with BagWriter(path) as w:
        for name in topics:
            w.add_topic(f"/piezo/{name}", "std_msgs/msg/Float64")
        for name, v in topics.items():
            w.write_many_float64(f"/piezo/{name}", v, t_ns)
    return path


def one_line_error(capsys, argv, *words):
    code = replay.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and err[0].startswith("piezo-replay: error: "), (code, err)
    for w in words:
        assert w in err[0], err
    return err[0]


# --- the stream and the plant grid (no ROS) -------------------------------------------------------

def test_stream_merges_topics_by_stamp_with_clock_first():
    from piezo_control.tools.bag import Series
    series = {"/a": Series(np.array([0, 20, 40], np.int64), np.array([1.0, 2.0, 3.0])),
              "/b": Series(np.array([10, 20, 30], np.int64), np.array([-1.0, -2.0, -3.0]))}
    st = replay.build_stream(series, clock_hz=1e9 / 20)          # /clock every 20 ns of bag time
    assert st.topics == ["/a", "/b"] and st.has_clock
    assert st.times.tolist() == [0, 0, 10, 20, 20, 20, 30, 40, 40]
    assert st.index.tolist() == [2, 0, 1, 2, 0, 1, 1, 2, 0]       # 2 = /clock, first at equal stamps
    assert st.payload() == [0, 1.0, -1.0, 20, 2.0, -2.0, -3.0, 40, 3.0]
    assert st.float64_count == 6
    assert replay.build_stream(series, clock_hz=0).index.tolist() == [0, 1, 0, 1, 1, 0]
    w = replay.window(series, start_s=15e-9, duration_s=15e-9)
    assert w["/a"].t_ns.tolist() == [20] and w["/b"].t_ns.tolist() == [20, 30]
    with pytest.raises(replay.ReplayError, match="no messages"):
        replay.window(series, start_s=1.0)


def test_command_grid_exact_for_uniform_stamps_and_held_otherwise():
    t = np.arange(5) * 40000
    g = replay.command_grid(t)
    assert g.exact and g.fs == 25000.0 and g.hold.tolist() == [0, 1, 2, 3, 4] == g.read.tolist()
    g = replay.command_grid(np.round(np.arange(4) * 1e9 / 3000).astype(np.int64))   # 333333.3 ns
    assert g.exact and g.fs == 3000.0
    g = replay.command_grid(t, sample_rate=50000.0)
    assert not g.exact and g.hold.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4] and g.read.tolist() == [0, 2, 4, 6, 8]
    jit = np.array([0, 41000, 79000, 120000])          # stamped on arrival: not uniform
    g = replay.command_grid(jit, default_fs=25000.0)
    assert not g.exact and g.hold.tolist() == [0, 0, 2, 3] and g.read.tolist() == [0, 1, 1, 3]


# --- drive the plant offline -------------------------------------------------------------------

def test_drive_plant_offline_is_plant_run_and_round_trips_the_engine(small_bag, tmp_path, capsys):
    assert replay.main([str(small_bag), "--drive-plant", "--out", str(tmp_path / "own")]) == 0
    out = capsys.readouterr().out
    assert "RMSE" in out and "sample-exact at 25000 Hz" in out, out
    src, sim = read_bag(small_bag), read_bag(tmp_path / "own" / "bag")
    assert set(sim) == {"/piezo/u", "/piezo/displacement", "/piezo/amplified_voltage", "/piezo/reference",
                        "/piezo/mode", "/piezo/displacement_recorded"}
    for t in sim:
        np.testing.assert_array_equal(sim[t].t_ns, src["/piezo/u"].t_ns)          # stamped like the input
    for t in ("/piezo/u", "/piezo/reference", "/piezo/mode"):
        np.testing.assert_array_equal(sim[t].values, src[t].values)
    np.testing.assert_array_equal(sim["/piezo/displacement_recorded"].values, src["/piezo/displacement"].values)
    # the bag's own stage and seed: the simulated stage answers the recorded command as it did in the run
    np.testing.assert_allclose(sim["/piezo/displacement"].values, src["/piezo/displacement"].values, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sim["/piezo/amplified_voltage"].values, src["/piezo/amplified_voltage"].values,
                               rtol=0, atol=1e-9)
    doc = json.loads((tmp_path / "own" / "drive.json").read_text())
    assert doc["rmse_um"] < 1e-9 and doc["compared_samples"] == 500 and doc["mode"] == "offline"

    # another noise seed: exactly Plant.run of the recorded command (reading d_k before u_k acts)
    assert replay.main([str(small_bag), "--drive-plant", "--seed", "7", "--out", str(tmp_path / "s7")]) == 0
    u = src["/piezo/u"].values
    plant = make_plant({"model": "stage_seed000.yaml", "seed": 7, "temperature_c": 25.0, "sample_rate_hz": 25000.0})
    d0, _ = plant.initial_output()
    d, U = plant.run(u[:-1])
    sim7 = read_bag(tmp_path / "s7" / "bag")
    np.testing.assert_array_equal(sim7["/piezo/displacement"].values, np.r_[d0, d])
    np.testing.assert_array_equal(sim7["/piezo/amplified_voltage"].values, np.r_[0.0, U])
    doc7 = json.loads((tmp_path / "s7" / "drive.json").read_text())
    e = sim7["/piezo/displacement"].values - src["/piezo/displacement"].values
    assert doc7["rmse_um"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert 1e-3 < doc7["rmse_um"] < 0.05          # only the 4 nm sensor noise differs


def test_drive_plant_of_a_kv_mm_stage_reports_um_and_names_the_units(tmp_path, capsys):
    """Seed 004's DEA (kV -> mm): drive.json's *_um are µm (1000 x the mm difference), the bag says kV and mm."""
    sc = load_scenario([REPO / "config" / "seed004_inverse.yaml"], ["piezo_launch.duration_s:=0.5"])
    src_bag = tmp_path / "src"
    write_recording(run_scenario(sc), src_bag, units={"input": "kV", "output": "mm"}, model="model_seed004_dea.yaml")
    assert replay.main([str(src_bag), "--drive-plant", "--model", "stage_seed004_dea.yaml", "--seed", "7",
                        "--out", str(tmp_path / "d")]) == 0
    assert " µm, MAXE" in capsys.readouterr().out
    doc = json.loads((tmp_path / "d" / "drive.json").read_text())
    sim, src = read_bag(tmp_path / "d" / "bag"), read_bag(src_bag)
    e = sim["/piezo/displacement"].values - src["/piezo/displacement"].values
    assert doc["rmse_um"] == pytest.approx(1e3 * np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert 1.0 < doc["rmse_um"] < 10.0             # two draws of the 2 µm sensor noise: ~2.8 µm
    assert doc["units"] == {"input": "kV", "output": "mm", "metrics_in": "um"}
    units = yaml.safe_load(bag_info(tmp_path / "d" / "bag")["custom_data"]["piezo.units"])
    assert (units["input"], units["output"], units["model"]) == ("kV", "mm", "stage_seed004_dea.yaml")


def test_drive_plant_window(small_bag, tmp_path):
    # 10 ms .. 15 ms of the bag: 126 commands, the stage starting at rest at 10 ms
    assert replay.main([str(small_bag), "--drive-plant", "--start", "0.01", "--duration", "0.005",
                        "--out", str(tmp_path / "w")]) == 0
    src, sim = read_bag(small_bag), read_bag(tmp_path / "w" / "bag")
    np.testing.assert_array_equal(sim["/piezo/u"].t_ns, src["/piezo/u"].t_ns[250:376])
    plant = make_plant({"model": "stage_seed000.yaml", "seed": -1, "temperature_c": 25.0, "sample_rate_hz": 25000.0})
    d, _ = replay.simulate(plant, src["/piezo/u"].values[250:376])
    np.testing.assert_array_equal(sim["/piezo/displacement"].values, d)


def test_drive_plant_holds_the_command_on_the_plant_grid(small_bag, tmp_path, capsys):
    # --sample-rate 50 kHz: each recorded command is held for two plant samples
    assert replay.main([str(small_bag), "--drive-plant", "--sample-rate", "50000", "--out", str(tmp_path / "h")]) == 0
    u = read_bag(small_bag)["/piezo/u"].values
    plant = make_plant({"model": "stage_seed000.yaml", "seed": -1, "temperature_c": 25.0, "sample_rate_hz": 50000.0})
    d, U = replay.simulate(plant, np.repeat(u, 2)[:-1])
    sim = read_bag(tmp_path / "h" / "bag")
    np.testing.assert_array_equal(sim["/piezo/displacement"].values, d[0::2])
    assert json.loads((tmp_path / "h" / "drive.json").read_text())["timing"] == "held on the plant grid"

    # stamped on arrival (jittered 1 kHz, as a wall-clock recording): held on the model's 25 kHz grid
    rng = np.random.default_rng(0)
    t = np.arange(40) * 1_000_000 + rng.integers(-50_000, 50_000, 40)
    t[0] = 0
    uu = np.linspace(0.0, 5.0, 40)
    write_bag(tmp_path / "wall", t, u=uu, displacement=np.zeros(40))
    assert replay.main([str(tmp_path / "wall"), "--drive-plant", "--out", str(tmp_path / "hw")]) == 0
    doc = json.loads((tmp_path / "hw" / "drive.json").read_text())
    assert doc["sample_rate_hz"] == 25000.0 and doc["plant_samples"] == (t[-1] - t[0]) * 25000 // 10**9 + 1
    grid_t = np.round(np.arange(doc["plant_samples"]) * 40000).astype(np.int64)
    held = np.array([uu[max(i for i in range(40) if t[i] <= tg)] for tg in grid_t])
    plant = make_plant({"model": "stage_seed000.yaml", "seed": -1, "temperature_c": 25.0, "sample_rate_hz": 25000.0})
    dg, _ = replay.simulate(plant, held)
    read = [max(j for j in range(len(grid_t)) if grid_t[j] <= ti) for ti in t]
    np.testing.assert_array_equal(read_bag(tmp_path / "hw" / "bag")["/piezo/displacement"].values, dg[read])


# --- errors: one line, exit 1, nothing written -----------------------------------------------------

def test_errors_are_one_line_and_write_nothing(small_bag, tmp_path, capsys):
    out = tmp_path / "out"
    write_bag(tmp_path / "no_u", np.arange(10) * 40000, reference=np.zeros(10))
    one_line_error(capsys, [str(tmp_path / "no_u"), "--drive-plant", "--out", str(out)], "no /piezo/u")
    one_line_error(capsys, [str(tmp_path / "nothing"), "--drive-plant", "--out", str(out)], "nothing")
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, bag\n")
    one_line_error(capsys, [str(broken), "--drive-plant", "--out", str(out)], "broken")
    truncated = tmp_path / "truncated"
    write_bag(truncated, np.arange(10) * 40000, u=np.ones(10))
    mcap = truncated / "truncated_0.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-40])
    one_line_error(capsys, [str(truncated), "--drive-plant", "--out", str(out)])
    bad_model = tmp_path / "model.yaml"
    bad_model.write_text("format: piezo-model/1\nblocks: [{type: nonsense}]\n")
    one_line_error(capsys, [str(small_bag), "--drive-plant", "--model", str(bad_model), "--out", str(out)], "model.yaml")
    one_line_error(capsys, [str(small_bag), "--drive-plant", "--model", "/no/such.yaml", "--out", str(out)], "no such file")
    one_line_error(capsys, [str(small_bag), "--drive-plant", "--temperature", "99", "--out", str(out)], "temperature_c")
    one_line_error(capsys, [str(small_bag), "--topics", "/piezo/nope"], "/piezo/nope")
    assert not out.exists()

    # an existing DIR/bag is kept unless --overwrite
    assert replay.main([str(small_bag), "--drive-plant", "--seed", "3", "--out", str(out)]) == 0
    before = read_bag(out / "bag")["/piezo/displacement"].values
    one_line_error(capsys, [str(small_bag), "--drive-plant", "--out", str(out)], "exists", "--overwrite")
    np.testing.assert_array_equal(read_bag(out / "bag")["/piezo/displacement"].values, before)
    assert sorted(p.name for p in out.iterdir()) == ["bag", "drive.json"]
    assert replay.main([str(small_bag), "--drive-plant", "--overwrite", "--out", str(out)]) == 0
    assert not np.array_equal(read_bag(out / "bag")["/piezo/displacement"].values, before)

    with pytest.raises(SystemExit) as ex:          # one error line, exit 1 (cli_util.ArgumentParser)
        replay.main([str(small_bag), "--rate", "-1"])
    assert ex.value.code == 1 and "piezo-replay: error: argument --rate" in capsys.readouterr().err


# --- replay over ROS ---------------------------------------------------------------------------

def test_rate_max_into_a_recorder_gives_back_the_recorded_bag(ros_env, small_bag, tmp_path):
    """Every message of every topic arrives, in order, with its value: the recorder (clock: sim at the
    bag's rate) stamps message j of a topic j / fs, so its bag equals the engine's bag exactly."""
    bagdir = tmp_path / "rec"
    rec = subprocess.Popen([str(BIN / "recorder"), "--ros-args", "-p", f"bag_dir:={bagdir}"], env=ros_env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        p = subprocess.run([str(BIN / "piezo-replay"), str(small_bag), "--rate", "max", "--wait-for-subscribers", "1"],
                           env=ros_env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "5000 messages on 10 topics (+2 /clock)" in p.stdout and "messages/s" in p.stdout, p.stdout
        assert stop_process(rec) == 0
    finally:
        stop_process(rec)
    assert "bag complete" in rec.stdout.read()
    src, got = read_bag(small_bag), read_bag(bagdir)
    # the replay announced what it sent on every topic (the status protocol): the recorder's report is checked
    # against those counts, not only against what it happened to see
    rep = yaml.safe_load(bag_info(bagdir)["custom_data"][CUSTOM_DATA_KEY])
    for topic, s in src.items():
        np.testing.assert_array_equal(got[topic].values, s.values, err_msg=topic)
        np.testing.assert_array_equal(got[topic].t_ns, s.t_ns, err_msg=topic)
        assert rep["topics"][topic]["sent"] == len(s.values) and rep["topics"][topic]["sent_final"], topic


class Listener:
    """Subscribers in the test process (own context, the test's domain), drained by a thread like the
    recorder drains its queues: (receive time stamped by the middleware [s], value) per message, so the
    arrival times do not depend on how fast this process gets to its callbacks."""

    def __init__(self, env, topics):
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64

        from piezo_control.ros.nodes.recorder_node import SINK_QOS
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=int(env["ROS_DOMAIN_ID"]),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("replay_listener", context=self.ctx)
        self.subs = [(t, Float64, self.node.create_subscription(Float64, t, lambda m: None, SINK_QOS, raw=True))
                     for t in topics]
        self.subs.append(("/clock", Clock, self.node.create_subscription(Clock, "/clock", lambda m: None,
                                                                         SINK_QOS, raw=True)))
        self.got = {t: [] for t, _, _ in self.subs}
        self.running = True
        self.thread = threading.Thread(target=self._drain, daemon=True)
        self.thread.start()

    def _drain(self):
        while self.running:
            for topic, msgtype, sub in self.subs:
                while (r := sub.handle.take_message(msgtype, True)) is not None:
                    raw, info = r
                    if msgtype.__name__ == "Clock":
                        sec, nsec = struct.unpack_from("<iI", raw, 4)
                        value = sec * 10**9 + nsec
                    else:
                        value = struct.unpack_from("<d", raw, 4)[0]
                    self.got[topic].append((info["received_timestamp"] / 1e9, value))
            time.sleep(0.005)

    @property
    def clock(self):
        return [v for _, v in self.got["/clock"]]

    def wait_for(self, topic, n, timeout_s=30.0):
        """Until ``n`` messages of ``topic`` are drained (or the timeout: a generous bound, not a
        measurement; the replay has already had them acknowledged, the drain thread may lag under load)."""
        deadline = time.monotonic() + timeout_s
        while len(self.got[topic]) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        return len(self.got[topic])

    def reset(self):
        for v in self.got.values():
            v.clear()

    def close(self):
        self.running = False
        self.thread.join(5)
        self.node.destroy_node()
        self.ctx.shutdown()


def seconds_per_message(arrivals, k=100):
    """The pace seen by a reader: the median over windows of k consecutive messages of their receive-time
    span, per message.  A stall of the reader or the replay (a loaded 2-core machine: 100 ms and more)
    stretches or bunches only the windows it falls in, where the whole span (first to last) or a
    mean takes all of it."""
    t = np.asarray(arrivals, float)
    return float(np.median(t[k:] - t[:-k])) / k


def test_paced_replay_follows_the_rate_and_sigint_stops_a_loop(ros_env, tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    n, fs = 500, 1000.0                                   # 0.5 s at 1 kHz
    t = np.round(np.arange(n) * 1e9 / fs).astype(np.int64)
    bag = write_bag(tmp_path / "bag", t, reference=np.arange(n, dtype=float), displacement=-np.arange(n, dtype=float))
    ref = "/piezo/reference"
    lis = Listener(ros_env, [ref, "/piezo/displacement"])
    loop = None
    try:
        p = subprocess.run([str(BIN / "piezo-replay"), str(bag), "--rate", "1", "--wait-for-subscribers", "1"],
                           env=ros_env, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stdout + p.stderr
        assert "1000 messages on 2 topics (+50 /clock)" in p.stdout and "requested 1x" in p.stdout, p.stdout
        for topic, count in ((ref, n), ("/piezo/displacement", n), ("/clock", 50)):
            lis.wait_for(topic, count)
        a = np.array(lis.got[ref])
        assert len(a) == n and np.array_equal(a[:, 1], np.arange(n)), len(a)       # all, in order
        assert np.array_equal(np.array(lis.got["/piezo/displacement"])[:, 1], -np.arange(n))
        assert lis.clock == list(range(0, 500_000_000, 10_000_000))               # /clock in bag time
        pace_1 = seconds_per_message(a[:, 0])
        # the recorded 1 ms a message; bounds wide for a reader on a loaded machine (timer jitter,
        # delivery in bursts), narrow enough to tell 1x from 2.5x or from no pacing at all
        assert 0.6e-3 < pace_1 < 1.6e-3, pace_1

        lis.reset()
        loop = subprocess.Popen([str(BIN / "piezo-replay"), str(bag), "--rate", "2.5", "--loop",
                                 "--wait-for-subscribers", "1"], env=ros_env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 40
        while len(lis.got[ref]) < 2 * n + 100 and time.monotonic() < deadline and loop.poll() is None:
            time.sleep(0.05)
        assert len(lis.got[ref]) >= 2 * n + 100, (len(lis.got[ref]), loop.poll())
        loop.send_signal(signal.SIGINT)
        assert loop.wait(timeout=20) == 130
        out = loop.stdout.read()
        assert "interrupted" in out and "passes" in out, out
        b = np.array(lis.got[ref])
        assert np.array_equal(b[:2 * n, 1], np.r_[np.arange(n), np.arange(n)])   # pass 2 = pass 1
        pace_25 = seconds_per_message(b[:n, 0])
        # 2.5x faster: the spacing of the arrivals scales with --rate (generous: the machine is shared)
        assert 1.8 < pace_1 / pace_25 < 3.5, (pace_1, pace_25)
    finally:
        if loop is not None:
            stop_process(loop)
        lis.close()


def test_live_drive_in_lock_step_equals_the_offline_drive(ros_env, small_bag, tmp_path):
    p = subprocess.run([str(BIN / "piezo-replay"), str(small_bag), "--drive-plant", "--live", "--seed", "5",
                        "--out", str(tmp_path / "live")], env=ros_env, capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "live: 500 samples" in p.stdout and "RMSE" in p.stdout, p.stdout
    assert replay.main([str(small_bag), "--drive-plant", "--seed", "5", "--out", str(tmp_path / "off")]) == 0
    live, off = read_bag(tmp_path / "live" / "bag"), read_bag(tmp_path / "off" / "bag")
    assert set(live) == set(off)
    for topic in off:
        np.testing.assert_array_equal(live[topic].t_ns, off[topic].t_ns)
        np.testing.assert_allclose(live[topic].values, off[topic].values, rtol=0, atol=1e-9, err_msg=topic)
    assert json.loads((tmp_path / "live" / "drive.json").read_text())["mode"] == "live"
