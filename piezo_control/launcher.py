"""piezo-launch: start the graph and the recorder, run for a simulated duration, stop everything cleanly.

    piezo-launch [CONFIG.yaml ...] [node.param:=value ...] [--processes] [--duration S] [--out DIR]

Composed (default): every node in this process on one EventsExecutor.  Scheduled parameter changes
(``piezo_launch.schedule``) are exact: the plant pauses before the scheduled sample, the change goes
through the node's own parameter callback, and the loop resumes — so the run is deterministic.
``--processes``: one process per node (``python -m <node module> --ros-args --params-file ...``),
scheduled changes go through the parameter services while the loop runs, and the bag records at
which sample each took effect (/piezo/mode, /parameter_events).

clock: wall (``/**: clock: wall``, see config/wall.yaml): the nodes run on their wall timers for duration_s
seconds of wall time, schedules apply at their wall time, and the period error of every timer is
reported (composed: by the launcher; processes: by each node as it stops).

The bag is left in DIR/bag/, the resolved parameters in DIR/params.yaml.  The same parameter file
works for ``ros2 launch piezo_control piezo.launch.py config:=DIR/params.yaml`` on a full install.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from .modelfile import ModelFileError
from .scenario import GRAPH_NODES, LAUNCHER, Scenario, scenario_from_cli

MODULES = {
    "trajectory": "piezo_control.nodes.trajectory_node",
    "feedforward": "piezo_control.nodes.feedforward_node",
    "feedback": "piezo_control.nodes.feedback_node",
    "plant": "piezo_sim.nodes.plant_node",
    "recorder": "piezo_control.nodes.recorder_node",
}


def write_params(sc: Scenario, path: Path, bag_dir: Path, record: bool, listeners: int = 0):
    out = {}
    for node in GRAPH_NODES:
        if node == "recorder" and not record:
            continue
        p = dict(sc.params[node])
        if node == "plant":
            p["max_samples"] = 0 if p["clock"] == "wall" else sc.n_samples
            p["recorders"] = 1 if record else 0
            p["listeners"] = listeners          # the launcher's progress monitor (process layout)
        if node == "recorder":
            p["bag_dir"] = str(bag_dir)
        out[node] = {"ros__parameters": p}
    out[LAUNCHER] = {"ros__parameters": {"duration_s": sc.duration_s,
                                         "schedule": [f"{c.at_s} {c.node}.{c.param}:={c.value}" for c in sc.schedule]
                                         or [""]}}
    path.write_text(yaml.safe_dump(out, sort_keys=False))
    return out


def _overrides(params: dict):
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in params.items()]


def run_composed(sc: Scenario, params: dict, record: bool, log=print) -> int:
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from .nodes.base import install_stop_handlers
    from .nodes.feedback_node import FeedbackNode
    from .nodes.feedforward_node import FeedforwardNode
    from .nodes.trajectory_node import TrajectoryNode
    from piezo_sim.nodes.plant_node import PlantNode

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    nodes = {}
    try:
        classes = {"trajectory": TrajectoryNode, "feedforward": FeedforwardNode, "feedback": FeedbackNode,
                   "plant": PlantNode}
        if record:
            from .nodes.recorder_node import RecorderNode
            classes["recorder"] = RecorderNode
        for name, cls in classes.items():
            nodes[name] = cls(parameter_overrides=_overrides(params[name]["ros__parameters"]))
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()
        for n in nodes.values():
            ex.add_node(n)
        plant = nodes["plant"]
        pending = list(sc.schedule)
        if wall_clock(sc):
            return _spin_wall(sc, nodes, ex, pending, stop, log)
        if pending:
            plant.pause_at = pending[0].sample(sc.fs)
        t0 = time.perf_counter()
        while not plant.done.done() and not stop.done():
            ex.spin_until_future_complete(plant.done, timeout_sec=0.05)
            if plant.paused.done():
                k = plant.paused.result()
                while pending and pending[0].sample(sc.fs) <= k:
                    c = pending.pop(0)
                    res = nodes[c.node].set_parameters([Parameter(c.param, value=c.value)])[0]
                    log(f"[piezo-launch] sample {k}: {c.node}.{c.param} := {c.value}"
                        + ("" if res.successful else f" rejected: {res.reason}"))
                plant.pause_at = pending[0].sample(sc.fs) if pending else None
                plant.resume()
        wall = time.perf_counter() - t0
        if stop.done():
            log("[piezo-launch] interrupted: stopping")
        else:
            log(f"[piezo-launch] {plant.k} samples in {wall:.2f} s wall: {plant.k / wall:.0f} samples/s, "
                f"real-time factor {plant.k / sc.fs / wall:.3f}")
        return 0 if not stop.done() else 130
    finally:
        if "recorder" in nodes:
            nodes["recorder"].finish()
        for n in nodes.values():
            n.shutdown()
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


def wall_clock(sc: Scenario) -> bool:
    return sc.params["plant"]["clock"] == "wall"


def _spin_wall(sc: Scenario, nodes: dict, ex, pending: list, stop, log) -> int:
    """clock: wall, composed: spin for duration_s of wall time; scheduled changes at their wall time."""
    from rclpy.parameter import Parameter

    from .nodes.base import period_report
    t0 = time.perf_counter()
    while not stop.done():
        elapsed = time.perf_counter() - t0
        if elapsed >= sc.duration_s:
            break
        while pending and pending[0].at_s <= elapsed:
            c = pending.pop(0)
            res = nodes[c.node].set_parameters([Parameter(c.param, value=c.value)])[0]
            log(f"[piezo-launch] t = {elapsed:.3f} s: {c.node}.{c.param} := {c.value}"
                + ("" if res.successful else f" rejected: {res.reason}"))
        ex.spin_until_future_complete(stop, timeout_sec=min(0.05, sc.duration_s - elapsed))
    wall = time.perf_counter() - t0
    if stop.done():
        log("[piezo-launch] interrupted: stopping")
        return 130
    log(f"[piezo-launch] wall clock: {nodes['plant'].k} plant periods in {wall:.2f} s")
    for name, n in nodes.items():
        if getattr(n, "missed", None) is not None and n.missed.ticks:
            log(f"[piezo-launch] {name}: {period_report(n.fs, n.missed.summary())}")
    return 0


def stop_process(p: subprocess.Popen, timeout: float = 10.0) -> int:
    """SIGINT first (Fast DDS leaves shared memory behind on a hard kill), then TERM, then KILL."""
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if p.poll() is not None:
            break
        p.send_signal(sig)
        try:
            p.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
    return p.returncode


def run_processes(sc: Scenario, params_file: Path, record: bool, log=print, stall_s: float = 30.0) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from .nodes.base import install_stop_handlers
    from .paramclient import ParamClient
    from std_msgs.msg import Float64

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    names = [n for n in GRAPH_NODES if record or n != "recorder"]
    procs = {}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    monitor = rclpy.create_node(LAUNCHER)
    # progress is counted by taking /piezo/displacement in batches from a deep queue (one callback
    # per message could not keep up with the loop and would drop samples)
    from .nodes.recorder_node import SINK_QOS
    sink = rclpy.create_node("_piezo_launch_sink", enable_rosout=False, start_parameter_services=False)
    progress = sink.create_subscription(Float64, "/piezo/displacement", lambda m: None, SINK_QOS, raw=True)
    count = [0]

    def take_progress():
        while progress.handle.take_message(Float64, True) is not None:
            count[0] += 1
    clients = {}
    code = 0
    try:
        # the recorder first so that it is listening when the plant looks for it
        for name in (["recorder"] if record else []) + [n for n in names if n != "recorder"]:
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", MODULES[name], "--ros-args", "-r", f"__node:={name}",
                 "--params-file", str(params_file)], env=env)
        pending = list(sc.schedule)
        for c in pending:
            clients.setdefault(c.node, ParamClient(monitor, c.node))
        futures = []
        last, last_t, t0 = -1, time.monotonic(), None
        n_target = sc.n_samples
        wall = wall_clock(sc)
        while not stop.done():
            rclpy.spin_once(monitor, timeout_sec=0.01)
            take_progress()
            k = count[0]
            if k and t0 is None:
                t0 = time.perf_counter()
            if wall:    # progress in wall seconds, counted from the first reading
                k = int(round((time.perf_counter() - t0) * sc.fs)) if t0 else 0
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                log(f"[piezo-launch] error: {', '.join(dead)} exited (code {procs[dead[0]].returncode})")
                code = 2
                break
            while pending and pending[0].sample(sc.fs) <= k:
                c = pending.pop(0)
                futures.append((c, k, clients[c.node].set_async({c.param: c.value})))
            if k >= n_target:
                break
            if k != last:
                last, last_t = k, time.monotonic()
            elif time.monotonic() - last_t > stall_s:
                log(f"[piezo-launch] error: graph stalled at sample {k} for {stall_s:.0f} s")
                code = 3
                break
        elapsed = time.perf_counter() - t0 if t0 else 0.0
        for c, k, fut in futures:
            rclpy.spin_until_future_complete(monitor, fut, timeout_sec=5.0)
            res = fut.result().results[0] if fut.done() else None
            log(f"[piezo-launch] ~sample {k}: {c.node}.{c.param} := {c.value}"
                + ("" if res is None or res.successful else f" rejected: {res.reason}")
                + (" (no answer)" if res is None else ""))
        if code == 0 and not stop.done() and wall:
            log(f"[piezo-launch] wall clock: {count[0]} readings in {elapsed:.2f} s "
                "(each node reports its timer's period error when it stops)")
        elif code == 0 and not stop.done():
            log(f"[piezo-launch] {count[0]} samples in {elapsed:.2f} s wall: {count[0] / max(elapsed, 1e-9):.0f} samples/s, "
                f"real-time factor {count[0] / sc.fs / max(elapsed, 1e-9):.3f}")
        elif stop.done():
            code = 130
    finally:
        # the loop first, the recorder last, so that it drains everything before closing the bag
        for name in [n for n in procs if n != "recorder"] + (["recorder"] if "recorder" in procs else []):
            rc = stop_process(procs[name])
            if rc not in (0, -signal.SIGINT, 130) and code == 0:
                log(f"[piezo-launch] error: {name} exited with code {rc}")
                code = 2
        monitor.destroy_node()
        sink.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="piezo-launch", description=__doc__.split("\n\n")[0])
    ap.add_argument("items", nargs="*", help="CONFIG.yaml files (later ones win) and node.param:=value overrides")
    ap.add_argument("--processes", action="store_true", help="one process per node (default: composed)")
    ap.add_argument("--duration", type=float, help="simulated duration in seconds (overrides piezo_launch.duration_s)")
    ap.add_argument("--out", default="runs/launch", help="output directory (bag in OUT/bag)")
    ap.add_argument("--no-record", action="store_true", help="run without the recorder")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing OUT/bag")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        sc = scenario_from_cli(a.items, a.duration)
        # fail fast on model files and cores before starting any process
        from piezo_sim.engine import GraphCores
        GraphCores(sc)
    except (ModelFileError, ValueError) as exc:
        print(f"piezo-launch: error: {exc}", file=sys.stderr)
        return 1
    out = Path(a.out)
    bag = out / "bag"
    record = not a.no_record
    if record and bag.exists():
        if not a.overwrite:
            print(f"piezo-launch: error: {bag} exists (use --overwrite or another --out)", file=sys.stderr)
            return 1
        shutil.rmtree(bag)
    out.mkdir(parents=True, exist_ok=True)
    params_file = out / "params.yaml"
    params = write_params(sc, params_file, bag, record, listeners=1 if a.processes else 0)
    if wall_clock(sc):
        print(f"[piezo-launch] {'processes' if a.processes else 'composed'}, clock wall: {sc.duration_s:g} s of wall "
              f"time, timers at {sc.params['plant']['wall_rate_hz']:g} Hz, stage simulated at {sc.fs:g} Hz, bag -> {bag if record else '(none)'}", flush=True)
    else:
        print(f"[piezo-launch] {'processes' if a.processes else 'composed'}: {sc.n_samples} samples "
              f"({sc.duration_s:g} s at {sc.fs:g} Hz), bag -> {bag if record else '(none)'}", flush=True)
    if a.processes:
        return run_processes(sc, params_file, record)
    return run_composed(sc, params, record)


if __name__ == "__main__":
    raise SystemExit(main())
