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

import ctypes
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from piezo_control.core.engine import GraphCores
from piezo_control.core.modelfile import ModelFileError
from piezo_control.core.scenario import GRAPH_NODES, LAUNCHER, Scenario, scenario_from_cli
from piezo_control.ros import graph
from piezo_control.tools.cli_util import ArgumentParser, nonnegative, positive     # one-line usage errors, exit code 1
from piezo_control.tools.outputs import check_output_dir, output_dir

# rclpy, the ROS messages and the nodes (which import rclpy) are imported in the functions that run the
# graph: parsing the arguments and checking the scenario need no ROS, and nor does importing this module.

MODULES = {
    "trajectory": "piezo_control.ros.nodes.trajectory_node",
    "feedforward": "piezo_control.ros.nodes.feedforward_node",
    "feedback": "piezo_control.ros.nodes.feedback_node",
    "plant": "piezo_control.ros.nodes.plant_node",
    "recorder": "piezo_control.ros.nodes.recorder_node",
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
    from rclpy.parameter import Parameter       # lazy: rclpy
    return [Parameter(k, value=v) for k, v in params.items()]


def child_env() -> dict:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE", None)
    return env


def _child_setup():
    """In the child, before exec: SIGINT blocked, so a stop that lands while the interpreter is still
    starting (``site`` imports run before any of our code, with Python's KeyboardInterrupt handler) stays
    pending instead of printing a traceback; the bootstrap unblocks it once SIGINT has its default action.
    And SIGTERM when the launcher dies (even by SIGKILL), so no node is left running."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):   # pragma: no cover - not Linux
        pass


def spawn_module(module: str, ros_args: list[str], env: dict, **popen_kw) -> subprocess.Popen:
    """``python -m module --ros-args ...`` as a child that a stop at any moment of its start ends quietly.

    SIGINT is blocked from the fork (_child_setup) and keeps its default action (end quietly) until the
    node installs its own handler: a stop that lands while the child still starts or imports numpy and
    rclpy must not print a KeyboardInterrupt traceback."""
    boot = ("import runpy, signal; signal.signal(signal.SIGINT, signal.SIG_DFL); "
            "signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT}); "
            f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)")
    return subprocess.Popen([sys.executable, "-c", boot, "--ros-args", *ros_args], env=env,
                            preexec_fn=_child_setup, **popen_kw)


def start_node(name: str, params_file: Path, env: dict) -> subprocess.Popen:
    """One node as its own process.  Its own session: a Ctrl-C in the terminal reaches the launcher only,
    which stops the nodes in order (the loop, then the recorder, so that it gets everything)."""
    return spawn_module(MODULES[name], ["-r", f"__node:={name}", "--params-file", str(params_file)], env,
                        start_new_session=True)


RECORDER_INCOMPLETE = 3   # the recorder's exit code for a bag it knows is incomplete


def stop_recorder(rec: subprocess.Popen | None, log) -> int:
    """Stop the recorder last; 0 if its bag is complete, else the launcher's exit code for it."""
    if rec is None:
        return 0
    rc = stop_process(rec, timeout=30.0)
    if rc == RECORDER_INCOMPLETE:
        log("[piezo-launch] error: the recording is incomplete (the recorder's report above says what is missing)")
        return 4
    if rc not in (0, -signal.SIGINT, 130):
        log(f"[piezo-launch] error: recorder exited with code {rc}: the bag may be incomplete "
            "(piezo-recover BAG.partial gets back what was written)")
        return 2
    return 0


class _Watch:
    """Start/stall/death checks shared by both layouts (steady clock)."""

    def __init__(self, start_s: float, stall_s: float):
        self.t0 = time.monotonic()
        self.start_s, self.stall_s = start_s, stall_s
        self.last_k, self.last_t = -1, self.t0

    def check(self, started: bool, k: int, procs: dict) -> tuple[int, str] | None:
        dead = [n for n, p in procs.items() if p.poll() is not None]
        if dead:
            return 2, f"{dead[0]} exited (code {procs[dead[0]].returncode}) during the run"
        now = time.monotonic()
        if not started:
            if now - self.t0 > self.start_s:
                return 3, (f"the graph did not start within {self.start_s:g} s (the plant's 'waiting to start' "
                           "lines say which pair never matched)")
            return None
        if k != self.last_k:
            self.last_k, self.last_t = k, now
        elif now - self.last_t > self.stall_s:
            return 3, f"graph stalled at sample {k} for {self.stall_s:.0f} s"
        return None


def run_composed(sc: Scenario, params: dict, params_file: Path, record: bool, log=print,
                 start_s: float = 120.0, stall_s: float = 30.0) -> int:
    """The loop's four nodes in this process on one executor; the recorder in its own process, so that
    its drains never delay the loop (in clock: wall they would push the timers' period error up)."""
    # lazy: rclpy (the nodes import it too)
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from piezo_control.ros.nodes.base import install_stop_handlers
    from piezo_control.ros.nodes.feedback_node import FeedbackNode
    from piezo_control.ros.nodes.feedforward_node import FeedforwardNode
    from piezo_control.ros.nodes.trajectory_node import TrajectoryNode
    from piezo_control.ros.nodes.plant_node import PlantNode

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    nodes = {}
    rec = None
    code = 0
    try:
        if record:
            rec = start_node("recorder", params_file, child_env())
        classes = {"trajectory": TrajectoryNode, "feedforward": FeedforwardNode, "feedback": FeedbackNode,
                   "plant": PlantNode}
        for name, cls in classes.items():
            nodes[name] = cls(parameter_overrides=_overrides(params[name]["ros__parameters"]))
        from rclpy.experimental import EventsExecutor      # lazy: rclpy
        ex = EventsExecutor()
        for n in nodes.values():
            ex.add_node(n)
        watch = _Watch(start_s, stall_s)
        procs = {"recorder": rec} if rec is not None else {}
        if wall_clock(sc):
            code = _spin_wall(sc, nodes, ex, list(sc.schedule), stop, watch, procs, log)
        else:
            code = _spin_sim(sc, nodes, ex, list(sc.schedule), stop, watch, procs, log)
    finally:
        # the loop first: each node waits for the recorder's acknowledgements and announces its final
        # counts; then the recorder, which checks its bag against them
        for n in nodes.values():
            n.shutdown()
            n.destroy_node()
        code_rec = stop_recorder(rec, log)
        if rclpy.ok():
            rclpy.shutdown()
    return code or code_rec


def _failures(nodes: dict):
    return [n.link.failure for n in nodes.values()]


def _stopped_early(stop, nodes: dict, log) -> int | None:
    """130 after a stop request, 2 after a node's failure (both said in one line), None otherwise."""
    if stop.done():
        log("[piezo-launch] interrupted: stopping")
        return 130
    failed = [f.result() for f in _failures(nodes) if f.done()]
    if failed:
        log(f"[piezo-launch] error: {failed[0]}")
        return 2
    return None


def _apply(nodes: dict, c, where: str, log):
    """A scheduled change through the node's own parameter callback (the same checks as a service call)."""
    from rclpy.parameter import Parameter       # lazy: rclpy
    res = nodes[c.node].set_parameters([Parameter(c.param, value=c.value)])[0]
    log(f"[piezo-launch] {where}: {c.node}.{c.param} := {c.value}" + ("" if res.successful else f" rejected: {res.reason}"))


def _spin_sim(sc: Scenario, nodes: dict, ex, pending: list, stop, watch, procs, log) -> int:
    """clock: sim, composed: lock-step until the plant's max_samples; scheduled changes exactly at their
    sample (the plant pauses, the change goes through the node's own callback, the plant resumes)."""
    from piezo_control.ros.nodes.base import Waker      # lazy: rclpy (nodes.base imports it)
    plant = nodes["plant"]
    failures = _failures(nodes)
    if pending:
        plant.pause_at = pending[0].sample(sc.fs)
    # every reason to look up ends the spin (see base.Waker); the checks below run at least twice a second
    with Waker(0.5, plant.done, plant.paused, stop, *failures) as waker:
        while not plant.done.done():
            waker.wait(ex, 1.0)
            if stop.done() or any(f.done() for f in failures):
                break
            bad = watch.check(plant.running, plant.k, procs)
            if bad:
                log(f"[piezo-launch] error: {bad[1]}")
                return bad[0]
            if plant.paused.done():
                k = plant.paused.result()
                while pending and pending[0].sample(sc.fs) <= k:
                    _apply(nodes, pending.pop(0), f"sample {k}", log)
                plant.pause_at = pending[0].sample(sc.fs) if pending else None
                plant.resume()
                waker.watch(plant.paused)
    early = _stopped_early(stop, nodes, log)
    if early is not None:
        return early
    wall = time.perf_counter() - plant.t_start
    log(f"[piezo-launch] {plant.k} samples in {wall:.2f} s wall: {plant.k / wall:.0f} samples/s, "
        f"real-time factor {plant.k / sc.fs / wall:.3f}")
    return 0




def wall_clock(sc: Scenario) -> bool:
    return sc.params["plant"]["clock"] == "wall"


def _spin_wall(sc: Scenario, nodes: dict, ex, pending: list, stop, watch, procs, log) -> int:
    """clock: wall, composed: spin for duration_s of wall time after the start; scheduled changes at their
    wall time."""
    from piezo_control.ros.nodes.base import Waker, period_report      # lazy: rclpy (nodes.base imports it)
    plant = nodes["plant"]
    failures = _failures(nodes)
    with Waker(0.1, stop, *failures) as waker:        # the duration and the schedule to 0.1 s
        while not stop.done() and not any(f.done() for f in failures):
            started = plant.running
            elapsed = time.perf_counter() - plant.t_start if started else 0.0
            if started and elapsed >= sc.duration_s:
                break
            bad = watch.check(started, plant.k, procs)
            if bad:
                log(f"[piezo-launch] error: {bad[1]}")
                return bad[0]
            while started and pending and pending[0].at_s <= elapsed:
                _apply(nodes, pending.pop(0), f"t = {elapsed:.3f} s", log)
            waker.wait(ex, 0.1)
    for n in nodes.values():           # the timers stop here: the shutdowns that follow take seconds
        if getattr(n, "missed", None) is not None:
            n.missed.stop()
    early = _stopped_early(stop, nodes, log)
    if early is not None:
        return early
    wall = time.perf_counter() - plant.t_start
    log(f"[piezo-launch] wall clock: {plant.k} plant periods in {wall:.2f} s")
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


def run_processes(sc: Scenario, params_file: Path, record: bool, log=print, start_s: float = 120.0,
                  stall_s: float = 30.0, start_jitter_s: float = 0.0, seed: int | None = None) -> int:
    """One process per node, started in order (recorder first) or, with ``start_jitter_s``, each after its
    own random delay: the start barrier makes the order irrelevant (piezo-bench stress checks it)."""
    # lazy: rclpy (and the messages; the nodes' modules and the parameter client import rclpy too)
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import Float64, String

    from piezo_control.ros.nodes.base import STATUS_READER_QOS, install_stop_handlers
    from piezo_control.ros.nodes.recorder_node import SINK_QOS
    from piezo_control.ros.paramclient import ParamClient

    env = child_env()
    names = [n for n in GRAPH_NODES if record or n != "recorder"]
    procs = {}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = install_stop_handlers()
    monitor = rclpy.create_node(LAUNCHER)
    peers = graph.PeerTable()
    monitor.create_subscription(String, graph.STATUS_TOPIC,
                                lambda m: _note(peers, m.data), STATUS_READER_QOS)
    # progress (the sample of the latest reading, from its sequence number) for the schedule, taken in
    # batches from a deep queue (one callback per message could not keep up with the loop)
    sink = rclpy.create_node("_piezo_launch_sink", enable_rosout=False, start_parameter_services=False)
    progress = sink.create_subscription(Float64, "/piezo/displacement", lambda m: None, SINK_QOS, raw=True)
    latest = [0]

    def take_progress():
        while (r := progress.handle.take_message(Float64, True)) is not None:
            latest[0] = max(latest[0], r[1].get("publication_sequence_number", latest[0] + 1))
    clients = {}
    code = 0
    rng = random.Random(seed)
    order = (["recorder"] if record else []) + [n for n in names if n != "recorder"]
    if start_jitter_s > 0:
        rng.shuffle(order)
    delays = {n: (rng.uniform(0.0, start_jitter_s) if start_jitter_s > 0 else 0.0) for n in order}
    t_launch = time.monotonic()
    try:
        pending = list(sc.schedule)
        for c in pending:
            clients.setdefault(c.node, ParamClient(monitor, c.node))
        futures = []
        watch = _Watch(start_s + start_jitter_s, stall_s)
        wall = wall_clock(sc)
        t_run = None
        while not stop.done():
            now = time.monotonic()
            for n in order:
                if n not in procs and now - t_launch >= delays[n]:
                    procs[n] = start_node(n, params_file, env)
            rclpy.spin_once(monitor, timeout_sec=0.01)
            take_progress()
            # only our own nodes' statuses count (another graph's on the domain are theirs to report)
            ours = {q.pid for q in procs.values()}
            mine = [p for p in peers.by_nonce.values() if p.pid in ours]
            plant = [p for p in mine if "plant" in p.roles]
            plant_state = plant[-1].state if plant else "absent"
            failed = [p for p in mine if p.state == "error"]
            if failed:
                log(f"[piezo-launch] error: {failed[0].node}: {failed[0].error}")
                code = 2
                break
            started = plant_state in ("running", "done", "stopped")
            if started and t_run is None:
                t_run = time.perf_counter()
            k = latest[0]
            if wall:    # progress in wall seconds, counted from the start
                k = int(round((time.perf_counter() - t_run) * sc.fs)) if t_run else 0
            # stalls: the plant's own count (its status beats) in clock: wall, the readings in clock: sim
            bad = watch.check(started, plant[-1].k if wall and plant else k, procs)
            if bad:
                log(f"[piezo-launch] error: {bad[1]}")
                code = bad[0]
                break
            while started and pending and pending[0].sample(sc.fs) <= k:
                c = pending.pop(0)
                futures.append((c, k, clients[c.node].set_async({c.param: c.value})))
            if plant_state == "done" or (wall and started and k >= sc.n_samples):
                break
        elapsed = time.perf_counter() - t_run if t_run else 0.0
        for c, k, fut in futures:
            rclpy.spin_until_future_complete(monitor, fut, timeout_sec=5.0)
            res = fut.result().results[0] if fut.done() else None
            log(f"[piezo-launch] ~sample {k}: {c.node}.{c.param} := {c.value}"
                + ("" if res is None or res.successful else f" rejected: {res.reason}")
                + (" (no answer)" if res is None else ""))
        if stop.done():
            code = 130
            log("[piezo-launch] interrupted: stopping")
        elif code == 0 and wall:
            log(f"[piezo-launch] wall clock: {elapsed:.2f} s from the start "
                "(each node reports its timer's period error when it stops)")
        elif code == 0:
            n = sc.n_samples
            log(f"[piezo-launch] {n} samples in {elapsed:.2f} s wall: {n / max(elapsed, 1e-9):.0f} samples/s, "
                f"real-time factor {n / sc.fs / max(elapsed, 1e-9):.3f}")
    finally:
        # the loop first, the recorder last, so that it has every final count before closing the bag
        for name in [n for n in procs if n != "recorder"]:
            rc = stop_process(procs[name])
            if rc not in (0, -signal.SIGINT, 130) and code == 0:
                log(f"[piezo-launch] error: {name} exited with code {rc}")
                code = 2
        code_rec = stop_recorder(procs.get("recorder"), log)
        code = code or code_rec
        monitor.destroy_node()
        sink.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return code


def _note(peers, text):
    p = graph.parse_status(text, time.monotonic())
    if p is not None:
        peers.update(p)


def parse_args(argv):
    ap = ArgumentParser(prog="piezo-launch", description=__doc__.split("\n\n")[0])
    ap.add_argument("items", nargs="*", help="CONFIG.yaml files (later ones win) and node.param:=value overrides")
    ap.add_argument("--processes", action="store_true", help="one process per node (default: composed)")
    ap.add_argument("--duration", type=positive, help="simulated duration in seconds (overrides piezo_launch.duration_s)")
    ap.add_argument("--out", default="runs/launch", help="output directory (bag in OUT/bag)")
    ap.add_argument("--no-record", action="store_true", help="run without the recorder")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing OUT/bag")
    ap.add_argument("--start-jitter", type=nonnegative, default=0.0, metavar="S",
                    help="--processes: start the nodes in random order, each after a random delay in [0, S] s "
                         "(the start barrier makes the order irrelevant; piezo-bench stress uses it)")
    ap.add_argument("--seed", type=int, default=None, help="seed of --start-jitter's order and delays")
    return ap.parse_args(argv)


def check_domain(text: str | None) -> None:
    """ROS_DOMAIN_ID must be what Fast DDS maps to ports: an integer 0..232 (unset: 0)."""
    if text is None or text.strip() == "":
        return
    try:
        d = int(text)
    except ValueError:
        d = -1
    if not 0 <= d <= 232:
        raise ValueError(f"ROS_DOMAIN_ID={text}: must be an integer from 0 to 232 (Fast DDS's port mapping)")


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    record = not a.no_record
    try:
        sc = scenario_from_cli(a.items, a.duration)
        # fail fast on model files, cores and the output directory before starting any process
        GraphCores(sc)
        check_domain(os.environ.get("ROS_DOMAIN_ID"))
        out = check_output_dir(a.out)
        bag = out / "bag"
        if record and os.path.lexists(bag) and not a.overwrite:
            raise ModelFileError(f"{bag} exists (use --overwrite or another --out)")
        if record:
            check_output_dir(bag)
        params_file = out / "params.yaml"
        with output_dir(out):         # the directories it makes go again if this fails
            if record and bag.exists():
                shutil.rmtree(bag)
            params = write_params(sc, params_file, bag, record)
    except (ModelFileError, ValueError, OSError) as exc:
        print(f"piezo-launch: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    if wall_clock(sc):
        print(f"[piezo-launch] {'processes' if a.processes else 'composed'}, clock wall: {sc.duration_s:g} s of wall "
              f"time, timers at {sc.params['plant']['wall_rate_hz']:g} Hz, stage simulated at {sc.fs:g} Hz, bag -> {bag if record else '(none)'}", flush=True)
    else:
        print(f"[piezo-launch] {'processes' if a.processes else 'composed'}: {sc.n_samples} samples "
              f"({sc.duration_s:g} s at {sc.fs:g} Hz), bag -> {bag if record else '(none)'}", flush=True)
    if a.processes:
        return run_processes(sc, params_file, record, start_jitter_s=a.start_jitter, seed=a.seed)
    return run_composed(sc, params, params_file, record)


if __name__ == "__main__":
    raise SystemExit(main())
