"""piezo-replay: republish a recorded bag live, or drive the simulated plant with its recorded command.

    piezo-replay BAG [--rate R|max] [--topics T ...] [--loop] [--start S] [--duration S]
                     [--clock-hz HZ] [--wait-for-subscribers N] [--ros-args ...]
    piezo-replay BAG --drive-plant [--live] [--model FILE] [--seed N] [--temperature C]
                     [--sample-rate HZ] [--out DIR] [--overwrite] [--start S] [--duration S]

Replay: a node ``/replay`` publishes every recorded std_msgs/Float64 topic (all of them, or --topics)
at the recorded pace scaled by R (``--rate 0`` or ``max``: as fast as possible), merged across topics
in stamp order, plus ``/clock`` from the bag time every 1/HZ of bag time (so ``use_sim_time`` tools
follow).  QoS: the loop's (reliable), with a history as deep as the replay of a topic, so a recorder
gets every message at any rate (nodes/replay_node.py).  At the end (or on SIGINT: exit 130) it reports
how many messages went out and the pace achieved.

Drive the plant: the recorded /piezo/u goes into the simulated stage (the same Plant core, built by
the same piezo_control.core.plant_factory.make_plant as the ``plant`` node) and a new bag DIR/bag is written with
/piezo/u, the simulated /piezo/displacement and /piezo/amplified_voltage, the recorded
/piezo/reference and /piezo/mode copied, and the recorded displacement as
/piezo/displacement_recorded, all stamped like the input.  It prints the RMSE between the recorded and
the simulated displacement (µm) and writes it to DIR/drive.json.  Offline by default (Plant.run on the
whole command: sample-exact, deterministic); ``--live`` runs a real ``plant`` process in lock-step
over ROS instead (it publishes d_k, /replay answers with u_k) and gives the same samples.

Timing of the drive: sample k of the recorded command is held for one period, and the reading stamped
with u_k is the one before it (d_0 at rest), exactly as in the graph.  A bag whose /piezo/u stamps are
uniform is driven at its own rate, sample for sample.  Otherwise (a clock: wall recording, a real rig
stamped on arrival), or with --sample-rate, the command is held on the plant's own sample grid
(--sample-rate, else the model's sample_rate_hz) and each stamp gets the latest reading at or before it.

Errors (bad bag, unknown topic, no /piezo/u, bad model file, DIR/bag exists without --overwrite): one
line ``piezo-replay: error: ...`` on stderr and exit code 1; nothing is written.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from piezo_control.core.modelfile import (LENGTH_UM, ModelFileError, load_model, load_spec, metrics_unit,
                                         resolve_config_path, unit_label)
from piezo_control.core.params import spec_map
from piezo_control.core.plant_factory import make_plant
from piezo_control.ros.launcher import child_env, spawn_module, stop_process
from piezo_control.core.metrics import rms
from piezo_control.tools.bag import FLOAT64, UNITS_KEY, BagError, BagWriter, bag_info, read_bag, units_custom_data
from piezo_control.tools.cli_util import error_line, ArgumentParser, finite, nonnegative, nonnegative_int, positive
from piezo_control.tools.outputs import check_output_dir, output_dir

# rclpy and the nodes (which import it) are imported where the replay runs over ROS: the offline
# drive (--model without --live) and the argument checks need no ROS.

PROG = "piezo-replay"
COMMAND = "/piezo/u"
DISPLACEMENT = "/piezo/displacement"
VOLTAGE = "/piezo/amplified_voltage"
COPIED = ("/piezo/reference", "/piezo/mode")
RECORDED_DISPLACEMENT = "/piezo/displacement_recorded"
INTERRUPTED = 130


class ReplayError(Exception):
    """A one-line reason why the replay cannot run."""


class Interrupted(Exception):
    pass


# ---------------------------------------------------------------------------------------------
# Reading the bag
# ---------------------------------------------------------------------------------------------

def load_topics(bag, topics=None):
    """({topic: Series} of the Float64 topics wanted, [(topic, type) not replayed])."""
    info = bag_info(bag)
    types = {t: v["type"] for t, v in info["topics"].items()}
    if topics:
        missing = [t for t in topics if t not in types]
        if missing:
            raise ReplayError(f"{bag}: topic{'s' if len(missing) > 1 else ''} not in bag: {', '.join(missing)} "
                              f"(bag has: {', '.join(sorted(types)) or 'none'})")
        other = [t for t in topics if types[t] != FLOAT64]
        if other:
            raise ReplayError(f"{bag}: {', '.join(f'{t} is {types[t]}' for t in other)}; "
                              f"only {FLOAT64} topics are replayed")
        wanted = list(dict.fromkeys(topics))
    else:
        wanted = [t for t, ty in types.items() if ty == FLOAT64]
    skipped = [(t, ty) for t, ty in types.items() if t not in wanted and ty != FLOAT64]
    if not wanted:
        raise ReplayError(f"{bag}: no {FLOAT64} topics to replay")
    return read_bag(bag, wanted), skipped


def window(series: dict, start_s: float = 0.0, duration_s: float | None = None) -> dict:
    """The messages in [t_first + start, t_first + start + duration] (t_first over all topics)."""
    firsts = [s.t_ns[0] for s in series.values() if len(s.t_ns)]
    if not firsts:
        raise ReplayError("the bag has no messages on the selected topics")
    if start_s == 0 and duration_s is None:
        return dict(series)
    lo = int(min(firsts)) + int(round(start_s * 1e9))
    hi = lo + int(round(duration_s * 1e9)) if duration_s is not None else None
    out = {}
    for t, s in series.items():
        keep = s.t_ns >= lo
        if hi is not None:
            keep &= s.t_ns <= hi
        out[t] = type(s)(s.t_ns[keep], s.values[keep])
    if not any(len(s.t_ns) for s in out.values()):
        raise ReplayError(f"no messages between {start_s:g} s and "
                          f"{'the end' if duration_s is None else f'{start_s + duration_s:g} s'} of the bag")
    return out


@dataclass
class Stream:
    """Every message to publish, merged by stamp: index i < len(topics) is a topic, len(topics) is /clock."""
    topics: list
    times: np.ndarray        # int64 ns, non-decreasing
    index: np.ndarray        # int64
    values: np.ndarray       # float64 (unused for /clock)
    t0: int
    pass_s: float            # bag seconds per pass (--loop period)
    has_clock: bool

    def payload(self) -> list:
        """Per message: the float to publish, or the int stamp for /clock."""
        vals = self.values.tolist()
        if self.has_clock:
            clk = np.flatnonzero(self.index == len(self.topics))
            for j, t in zip(clk.tolist(), self.times[clk].tolist()):
                vals[j] = t
        return vals

    @property
    def float64_count(self) -> int:
        return int(np.count_nonzero(self.index < len(self.topics)))


def build_stream(series: dict, clock_hz: float = 100.0) -> Stream:
    """Merge the topics by stamp (equal stamps: /clock first, then the bag's topic order)."""
    topics = list(series)
    times = [series[t].t_ns for t in topics]
    prio = [np.full(len(x), i + 1, np.int64) for i, x in enumerate(times)]
    vals = [np.asarray(series[t].values, np.float64) for t in topics]
    t_all = np.concatenate(times)
    t0, t_end = int(t_all.min()), int(t_all.max())
    has_clock = clock_hz > 0
    if has_clock:
        period = 1e9 / clock_hz
        n_clk = int(math.floor((t_end - t0) / period + 1e-9)) + 1
        times.append(t0 + np.round(np.arange(n_clk) * period).astype(np.int64))
        prio.append(np.zeros(n_clk, np.int64))
        vals.append(np.zeros(n_clk))
    t_all = np.concatenate(times)
    p_all = np.concatenate(prio)
    order = np.lexsort((p_all, t_all))
    index = p_all[order] - 1
    if has_clock:
        index[index < 0] = len(topics)
    # one typical sample spacing after the last message before the next pass starts
    spacings = [np.median(np.diff(x)) for x in times[:len(topics)] if len(x) > 1]
    gap = float(min(spacings)) if spacings else 1e6
    return Stream(topics, t_all[order], index, np.concatenate(vals)[order], t0,
                  max((t_end - t0 + gap) / 1e9, 1e-3), has_clock)


# ---------------------------------------------------------------------------------------------
# Replay over ROS
# ---------------------------------------------------------------------------------------------

def run_replay(stream: Stream, rate: float, loop: bool, wait_for_subscribers: int, ros_args, log=print) -> int:
    # lazy: rclpy (the nodes import it too)
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from piezo_control.ros.nodes.base import install_stop_handlers, spin
    from piezo_control.ros.nodes.replay_node import ReplayNode

    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    node = None
    try:
        node = ReplayNode(stream, rate=rate, loop=loop, wait_for_subscribers=wait_for_subscribers)
        node.done.add_done_callback(lambda f: None if stop.done() else stop.set_result(0))
        spin([node], stop)
        interrupted = not node.done.done()
        if interrupted and node.published:
            node.wait_acked(2.0)     # what went out reaches its readers before we go
        s = node.summary()
        log(replay_report(s, interrupted))
        return INTERRUPTED if interrupted else 0
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def replay_report(s: dict, interrupted: bool = False) -> str:
    head = f"{PROG}: {'interrupted: ' if interrupted else ''}{s['messages']} messages on {s['topics']} topics"
    if s["clock_messages"]:
        head += f" (+{s['clock_messages']} /clock)"
    if s["passes"] > 1 or (interrupted and s["passes"]):
        head += f", {s['passes']} complete passes"
    if not s["wall_s"]:
        return head + " (nothing published)" if not s["messages"] else head
    head += f" in {s['wall_s']:.3f} s wall, {s['bag_s']:.4f} s of bag time"
    if s["rate"] > 0:
        err = (s["pace"] / s["rate"] - 1.0) * 100.0 if s["pace"] else float("nan")
        head += (f": pace {s['pace']:.4f}x (requested {s['rate']:g}x, error {err:+.2f} %); "
                 f"{s['messages_per_s']:.0f} messages/s; lateness p50 {s['late_p50_ms']:.2f} ms, "
                 f"p99 {s['late_p99_ms']:.2f} ms, max {s['late_max_ms']:.2f} ms")
        if s["pace"] and s["pace"] < 0.95 * s["rate"]:
            head += ("; fell behind: that is as fast as it publishes here (--topics replays fewer topics, "
                     "--rate a slower pace)")
    else:
        head += f": rate max, {s['messages_per_s']:.0f} messages/s, pace {s['pace']:.3f}x"
    if s["ack_timeouts"]:
        head += "; not every reader acknowledged everything within 5 s (a reader fell behind or went away)"
    return head


# ---------------------------------------------------------------------------------------------
# Driving the plant
# ---------------------------------------------------------------------------------------------

@dataclass
class Grid:
    """How the recorded command maps onto the plant's samples."""
    fs: float
    exact: bool              # one plant sample per recorded command
    hold: np.ndarray         # per plant sample: index of the recorded command held
    read: np.ndarray         # per recorded stamp: index of the plant sample read

    @property
    def n(self) -> int:
        return len(self.hold)


def _nice(fs: float) -> float:
    r = round(fs)
    return float(r) if abs(fs - r) <= 1e-6 * fs else float(fs)


def command_grid(t_u: np.ndarray, sample_rate: float | None = None, default_fs: float = 25000.0) -> Grid:
    n = len(t_u)
    if n < 2:
        raise ReplayError(f"{COMMAND} has {n} message{'s' if n != 1 else ''}: at least 2 are needed")
    span = int(t_u[-1] - t_u[0])
    if span <= 0:
        raise ReplayError(f"{COMMAND}: all {n} messages have the same stamp")
    period = span / (n - 1)
    k = np.arange(n)
    resid = t_u - (int(t_u[0]) + np.round(k * period).astype(np.int64))
    uniform = float(np.abs(resid).max()) <= max(2.0, 1e-4 * period)
    fs_bag = _nice(1e9 / period)
    if uniform and (sample_rate is None or math.isclose(sample_rate, fs_bag, rel_tol=1e-9)):
        return Grid(fs_bag, True, k, k)
    fs = float(sample_rate or default_fs)
    ng = int(math.floor(span * fs / 1e9 + 1e-9)) + 1
    tg = int(t_u[0]) + np.round(np.arange(ng) * (1e9 / fs)).astype(np.int64)
    hold = np.searchsorted(t_u, tg, side="right") - 1
    read = np.searchsorted(tg, t_u, side="right") - 1
    return Grid(fs, False, hold, read)


def simulate(plant, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Readings d_0..d_{N-1} and U_0..U_{N-1} for commands u_0..u_{N-1} (u_k acts after d_k is read)."""
    d0, U0 = plant.initial_output()
    d, U = plant.run(np.asarray(u, float)[:-1])
    return np.concatenate([[d0], d]), np.concatenate([[U0], U])


def plant_params(model, seed, temperature, fs) -> dict:
    """The plant node's parameters, checked by its own specs (same reasons as the node gives)."""
    specs = spec_map("plant")
    p = {"model": str(model), "seed": seed, "temperature_c": temperature, "sample_rate_hz": fs}
    return {k: specs[k].check(v) for k, v in p.items()}


def compare(t_u, d_sim, rec, um_per_unit: float = 1.0) -> dict:
    """RMSE/MAXE of the recorded displacement against the simulated one at the recorded stamps, in µm
    (``um_per_unit``: µm per unit of the model's output, 1e3 for mm)."""
    if rec is None or not len(rec.t_ns):
        return {"compared_samples": 0, "rmse_um": None, "maxe_um": None}
    if np.array_equal(rec.t_ns, t_u):
        a, b = rec.values, d_sim
    else:                       # the simulated reading at or before each recorded stamp
        pos = np.searchsorted(t_u, rec.t_ns, side="right") - 1
        ok = pos >= 0
        a, b = rec.values[ok], d_sim[pos[ok]]
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return {"compared_samples": 0, "rmse_um": None, "maxe_um": None}
    e = (a[ok] - b[ok]) * um_per_unit
    return {"compared_samples": int(ok.sum()), "rmse_um": rms(e), "maxe_um": float(np.abs(e).max())}


def drive_plant(bag, out, model="stage_seed000.yaml", seed=-1, temperature=25.0, sample_rate=None,
                start_s=0.0, duration_s=None, overwrite=False, live=False, log=print) -> dict:
    out = Path(out)
    bagdir = out / "bag"
    if (bagdir.exists() or bagdir.is_symlink()) and not overwrite:
        raise ReplayError(f"{bagdir} exists (use --overwrite or another --out)")
    info = bag_info(bag)
    types = {t: v["type"] for t, v in info["topics"].items()}
    if COMMAND not in types:
        raise ReplayError(f"{bag}: no {COMMAND} in the bag (it has: {', '.join(sorted(types)) or 'none'})")
    if types[COMMAND] != FLOAT64:
        raise ReplayError(f"{bag}: {COMMAND} is {types[COMMAND]}, not {FLOAT64}")
    wanted = [COMMAND] + [t for t in (DISPLACEMENT,) + COPIED if types.get(t) == FLOAT64]
    series = window(read_bag(bag, wanted), start_s, duration_s)
    u = series[COMMAND]
    model_fs = float(load_model(model).get("sample_rate_hz", 25000.0))
    grid = command_grid(u.t_ns, sample_rate, model_fs)
    p = plant_params(model, seed, temperature, grid.fs)
    plant = make_plant(p)             # the plant node's own factory: bad model files fail here
    u_grid = u.values[grid.hold]
    t_run = time.perf_counter()
    if live:
        d_grid, U_grid = drive_live(u_grid, dict(p, model=str(resolve_config_path(model).resolve())), log)
    else:
        d_grid, U_grid = simulate(plant, u_grid)
    t_run = time.perf_counter() - t_run
    d_sim, U_sim = d_grid[grid.read], U_grid[grid.read]
    units = load_spec(model).units
    cmp = compare(u.t_ns, d_sim, series.get(DISPLACEMENT), LENGTH_UM.get(units["output"], 1.0))
    doc = {
        "input_bag": str(bag), "bag": str(bagdir), "mode": "live" if live else "offline",
        "model": str(model), "seed": plant.seed, "temperature_c": p["temperature_c"],
        "sample_rate_hz": grid.fs, "timing": "sample-exact" if grid.exact else "held on the plant grid",
        "commands": int(len(u.t_ns)), "plant_samples": int(grid.n), "run_s": t_run, **cmp,
        "units": {**units, "metrics_in": metrics_unit(units["output"])},
    }
    _write_outputs(out, bagdir, overwrite, doc, series, u, d_sim, U_sim, units_custom_data(units, model))
    return doc


def _write_outputs(out: Path, bagdir: Path, overwrite: bool, doc: dict, series, u, d_sim, U_sim, units_doc: str):
    with output_dir(out):
        fd, tmp_json = tempfile.mkstemp(prefix=".drive-", suffix=".json", dir=out)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")
            with BagWriter(bagdir, overwrite=overwrite) as w:
                w.set_custom_data(UNITS_KEY, units_doc)
                layout = [(COMMAND, u.values, u.t_ns), (DISPLACEMENT, d_sim, u.t_ns), (VOLTAGE, U_sim, u.t_ns)]
                layout += [(t, series[t].values, series[t].t_ns) for t in COPIED if t in series]
                if DISPLACEMENT in series:
                    layout.append((RECORDED_DISPLACEMENT, series[DISPLACEMENT].values, series[DISPLACEMENT].t_ns))
                for topic, _, _ in layout:
                    w.add_topic(topic, FLOAT64)
                for topic, v, t in layout:
                    w.write_many_float64(topic, v, t)
            os.replace(tmp_json, out / "drive.json")
        except BaseException:
            Path(tmp_json).unlink(missing_ok=True)
            raise


def drive_live(u_grid, p: dict, log=print, start_timeout_s: float = 60.0, stall_s: float = 10.0):
    """Lock-step over ROS: a real ``plant`` process (clock: sim) answered by LiveDriveNode."""
    # lazy: rclpy (the nodes import it too)
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from piezo_control.ros.nodes.base import Waker, install_stop_handlers
    from piezo_control.ros.nodes.replay_node import LiveDriveNode

    n = len(u_grid)
    ros_args = ["-r", "__node:=replay_plant",
                "-p", "clock:=sim", "-p", f"sample_rate_hz:={float(p['sample_rate_hz'])!r}",
                "-p", f"model:={p['model']}", "-p", f"seed:={int(p['seed'])}",
                "-p", f"temperature_c:={float(p['temperature_c'])!r}", "-p", f"max_samples:={n}"]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    node = proc = None
    logf = tempfile.TemporaryFile(mode="w+")
    try:
        from rclpy.experimental import EventsExecutor      # lazy: rclpy
        node = LiveDriveNode(u_grid)
        ex = EventsExecutor()
        ex.add_node(node)
        proc = spawn_module("piezo_control.ros.nodes.plant_node", ros_args, child_env(), stdout=logf,
                            stderr=subprocess.STDOUT)
        log(f"[{PROG}] live: plant process {proc.pid} in lock-step, {n} samples at {p['sample_rate_hz']:g} Hz")
        t0 = last_t = time.monotonic()
        last_k = 0
        with Waker(0.1, node.done, stop, node.link.failure) as waker:   # back in time whatever the load
            while not node.done.done():
                if stop.done():
                    raise Interrupted()
                if node.link.failure.done():     # e.g. a graph already runs on this ROS domain
                    raise ReplayError(node.link.failure.result())
                waker.wait(ex, 0.2)
                if node.done.done():
                    break
                if proc.poll() is not None:
                    raise ReplayError(f"the plant process exited (code {proc.returncode}) after "
                                      f"{len(node.d)} of {n} samples: {_last_line(logf)}")
                now, k = time.monotonic(), len(node.d)
                if k != last_k:
                    last_k, last_t = k, now
                elif k == 0 and now - t0 > start_timeout_s:
                    raise ReplayError(f"the plant process did not start within {start_timeout_s:g} s")
                elif k and now - last_t > stall_s:
                    raise ReplayError(f"lock-step stalled at sample {k} of {n} for {stall_s:g} s")
        wall = node.t_last - node.t_first if node.t_first is not None else 0.0
        log(f"[{PROG}] live: {n} samples in {wall:.2f} s wall ({n / max(wall, 1e-9):.0f} samples/s)")
        return np.asarray(node.d, float), np.asarray(node.U, float)
    finally:
        if proc is not None:
            stop_process(proc)
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        logf.close()


def _last_line(f) -> str:
    f.seek(0)
    lines = [x.strip() for x in f.read().splitlines() if x.strip()]
    return lines[-1] if lines else "no output"


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------

def _rate(text: str) -> float:
    if text.strip().lower() == "max":
        return 0.0
    try:
        r = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rate must be a number or 'max', got '{text}'") from None
    if not math.isfinite(r) or r < 0:
        raise argparse.ArgumentTypeError(f"--rate must be >= 0 (0 or 'max': as fast as possible), got {text}")
    return r


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got '{text}'") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text}")
    return v


def parse_args(argv):
    ap = ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                        epilog="Everything after --ros-args goes to rclpy (remaps, node name).")
    ap.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    ap.add_argument("--rate", type=_rate, default=1.0, metavar="R",
                    help="pace factor: 1 recorded pace, 2 twice as fast, 0 or 'max' as fast as possible")
    ap.add_argument("--topics", nargs="+", metavar="T", help="Float64 topics to replay (default: all)")
    ap.add_argument("--loop", action="store_true", help="replay again and again until Ctrl-C")
    ap.add_argument("--start", type=_nonneg, default=0.0, metavar="S", help="skip the first S s of the bag")
    ap.add_argument("--duration", type=positive, metavar="S", help="replay (or drive) only S s from --start")
    ap.add_argument("--clock-hz", type=nonnegative, default=100.0, metavar="HZ",
                    help="publish /clock every 1/HZ s of bag time (0: no /clock; default %(default)g)")
    ap.add_argument("--wait-for-subscribers", type=nonnegative_int, default=0, metavar="N",
                    help="start once every replayed topic has N subscribers (default 0: at once)")
    g = ap.add_argument_group("drive the simulated plant")
    g.add_argument("--drive-plant", action="store_true",
                   help="feed the recorded /piezo/u into the simulated plant and write DIR/bag")
    g.add_argument("--live", action="store_true",
                   help="run a plant process in lock-step over ROS instead of offline")
    g.add_argument("--model", default="stage_seed000.yaml", help="stage model file (default %(default)s)")
    g.add_argument("--seed", type=int, default=-1, help="noise seed (-1: the model file's; default %(default)s)")
    g.add_argument("--temperature", type=finite, default=25.0, metavar="C", help="stage temperature (°C)")
    g.add_argument("--sample-rate", type=positive, metavar="HZ",
                   help="plant sample rate (default: the bag's, when its /piezo/u is uniformly stamped)")
    g.add_argument("--out", metavar="DIR", help="output directory (default: drive/ next to the bag)")
    g.add_argument("--overwrite", action="store_true", help="replace an existing DIR/bag")
    return ap


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = None
    if "--ros-args" in argv:
        cut = argv.index("--ros-args")
        ros_args = [PROG] + argv[cut:]
        argv = argv[:cut]
    ap = parse_args(argv)
    a = ap.parse_args(argv)
    if not a.drive_plant:
        for flag, value in (("--live", a.live), ("--out", a.out), ("--overwrite", a.overwrite),
                            ("--sample-rate", a.sample_rate)):
            if value:
                ap.error(f"{flag} needs --drive-plant")
    elif a.rate != 1.0 or a.loop or a.topics:
        ap.error("--rate, --loop and --topics are for replay, not --drive-plant")
    try:
        if a.drive_plant:
            return _main_drive(a)
        series, skipped = load_topics(a.bag, a.topics)
        stream = build_stream(window(series, a.start, a.duration), a.clock_hz)
    except (ReplayError, BagError, ModelFileError, ValueError, OSError) as exc:
        return _error(exc)
    except KeyboardInterrupt:
        return INTERRUPTED
    span = (stream.times[-1] - stream.t0) / 1e9
    pace = "as fast as possible" if a.rate == 0 else f"at {a.rate:g}x"
    print(f"[{PROG}] {a.bag}: {stream.float64_count} messages on {len(stream.topics)} topics, {span:.4f} s, "
          f"{pace}{', looped' if a.loop else ''}" + (f"; not replayed: {', '.join(t for t, _ in skipped)}"
                                                     if skipped else ""), flush=True)
    return run_replay(stream, a.rate, a.loop, a.wait_for_subscribers, ros_args)


def _main_drive(a) -> int:
    bag = Path(a.bag)
    out = Path(a.out) if a.out else bag.parent / "drive"
    try:
        check_output_dir(out)
        doc = drive_plant(a.bag, out, model=a.model, seed=a.seed, temperature=a.temperature,
                          sample_rate=a.sample_rate, start_s=a.start, duration_s=a.duration,
                          overwrite=a.overwrite, live=a.live)
    except (Interrupted, KeyboardInterrupt):
        print(f"{PROG}: interrupted: nothing written", file=sys.stderr)
        return INTERRUPTED
    except (ReplayError, BagError, ModelFileError, ValueError, OSError) as exc:
        return _error(exc)
    print(f"[{PROG}] drove the {doc['mode']} plant ({doc['model']}, seed {doc['seed']}) with {doc['commands']} "
          f"recorded commands, {doc['timing']} at {doc['sample_rate_hz']:g} Hz, in {doc['run_s']:.2f} s")
    if doc["rmse_um"] is None:
        print(f"[{PROG}] no recorded {DISPLACEMENT} to compare with")
    else:
        mu = unit_label(doc["units"]["metrics_in"])
        print(f"[{PROG}] recorded vs simulated displacement: RMSE {doc['rmse_um']:.4f} {mu}, MAXE "
              f"{doc['maxe_um']:.4f} {mu} over {doc['compared_samples']} samples")
    print(f"[{PROG}] bag -> {doc['bag']}; summary -> {out / 'drive.json'}")
    return 0


def _error(exc) -> int:
    return error_line(PROG, exc)


if __name__ == "__main__":
    raise SystemExit(main())
