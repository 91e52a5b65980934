"""piezo-bench stress and piezo-bench soak: the graph under conditions nobody planned.

stress — runs the graph N times per layout with both cores kept busy by a background load that this
command starts and stops itself; in the multi-process layout every node starts after its own random
delay (0..jitter s, in random order).  Each run is checked: exit code, every topic of the bag holds
every sample, and the samples equal the offline engine's.  Failures are printed by kind (stall, dead
node, incomplete recording, short bag, wrong samples, timeout).

soak — one long clock: wall run (config/wall.yaml) with the recorder on: RSS of every process of the
run sampled every few seconds (growth after the first minute), the period error of every timer, the
recorder's completeness report.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import yaml

from piezo_control.core.engine import run_scenario
from piezo_control.core.modelfile import resolve_config_path
from piezo_control.core.scenario import load_scenario
from piezo_control.tools.bag import CUSTOM_DATA_KEY, BagError, bag_info, read_bag
from piezo_control.tools.cli_util import nonnegative, nonnegative_int, positive, positive_int
from piezo_control.tools.outputs import OutputError, check_output_file, output_files

BIN = Path(sys.executable).parent
# piezo-launch's exit codes (launcher.py): 2 a node died or failed, 3 stall / no start, 4 recording incomplete
EXIT_KINDS = {2: "node died or failed", 3: "stall (or no start)", 4: "recording incomplete", 130: "interrupted"}


class BackgroundLoad:
    """``n`` busy-looping processes (one per core by default), stopped on exit whatever happens."""

    def __init__(self, n: int):
        self.n = n
        self.procs = []

    def __enter__(self):
        for _ in range(self.n):
            self.procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait()
        return False


def _run_launch(args, timeout_s):
    t0 = time.monotonic()
    p = subprocess.Popen([str(BIN / "piezo-launch"), *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True)
    try:
        out, _ = p.communicate(timeout=timeout_s)
        code = p.returncode
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGINT)
        try:
            out, _ = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            out, _ = p.communicate()
        code = None
    return code, out, time.monotonic() - t0


def check_run(code, out, bagdir: Path, expect: dict, n: int) -> tuple[str, dict]:
    """(failure kind or '', samples per topic) of one run."""
    if code is None:
        return "timeout", {}
    if code != 0:
        return EXIT_KINDS.get(code, f"exit code {code}"), {}
    try:
        bag = read_bag(bagdir)
    except BagError as exc:
        return f"unreadable bag ({exc})", {}
    counts = {t: len(s) for t, s in bag.items() if t.startswith("/piezo/")}
    if any(counts.get(t, 0) != n for t in expect):
        return "short bag (exit 0)", counts
    for t, x in expect.items():
        if np.max(np.abs(bag[t].values - x)) > 1e-9:
            return "wrong samples", counts
    return "", counts


def stress(runs: int, layouts, duration: float, jitter: float, load: int, timeout_s: float, log=print) -> dict:
    overrides = [f"piezo_launch.duration_s:={duration}"]
    rec = run_scenario(load_scenario([], overrides))
    expect = {f"/piezo/{k}": v for k, v in rec.signals.items()}
    result = {}
    with BackgroundLoad(load), tempfile.TemporaryDirectory() as tmp:
        log(f"[piezo-bench] stress: {runs} runs per layout ({', '.join(layouts)}), {rec.n} samples each, "
            f"{load} busy processes in the background" + (f", start jitter 0-{jitter:g} s per node" if jitter else ""))
        for layout in layouts:
            kinds, times, per_topic = Counter(), [], Counter()
            for i in range(runs):
                out_dir = Path(tmp) / f"{layout}_{i}"
                args = overrides + ["--out", str(out_dir)]
                if layout == "processes":
                    args += ["--processes", "--start-jitter", str(jitter), "--seed", str(i)]
                code, out, dt = _run_launch(args, timeout_s)
                kind, counts = check_run(code, out, out_dir / "bag", expect, rec.n)
                times.append(dt)
                if kind:
                    kinds[kind] += 1
                    tail = " | ".join([ln for ln in out.splitlines() if "error" in ln.lower()][-2:])
                    log(f"  {layout} run {i + 1}/{runs}: FAIL {kind} ({dt:.1f} s) {tail}")
                else:
                    log(f"  {layout} run {i + 1}/{runs}: ok ({dt:.1f} s)")
                for t, c in counts.items():
                    per_topic[(t, c)] += 1
            t = np.asarray(times)
            result[layout] = {"runs": runs, "failures": sum(kinds.values()), "by_kind": dict(kinds),
                              "samples_per_topic": sorted({c for (_, c) in per_topic}),
                              "run_s_median": float(np.median(t)), "run_s_max": float(t.max())}
    for layout, r in result.items():
        by = ", ".join(f"{k}: {v}" for k, v in r["by_kind"].items()) or "none"
        log(f"[piezo-bench] stress {layout}: {r['failures']}/{r['runs']} failures ({by}); samples per topic "
            f"{r['samples_per_topic']} (expected {rec.n}); run time median {r['run_s_median']:.1f} s, "
            f"max {r['run_s_max']:.1f} s")
    return result


_PERIODS = re.compile(r"(trajectory|feedforward|feedback|plant)\]?:? .*?after the first [0-9.]+ s: (\d+) periods, "
                      r"(\d+) missed, period error p50 ([0-9.]+) %, p99 ([0-9.]+) %, max ([0-9.]+) %")


def parse_period_reports(text: str) -> dict:
    """Each wall timer's report (nodes.base.period_report), as the nodes or the launcher print it."""
    return {m.group(1): {"periods": int(m.group(2)), "missed": int(m.group(3)), "p50": float(m.group(4)),
                         "p99": float(m.group(5)), "max": float(m.group(6))} for m in _PERIODS.finditer(text)}


def _tree_rss(pid: int) -> dict:
    import psutil       # lazy: psutil (only the soak measures memory)
    out = {}
    try:
        root = psutil.Process(pid)
        for p in [root] + root.children(recursive=True):
            try:
                name = " ".join(p.cmdline()[-3:]) if p.pid != pid else "piezo-launch"
                out[f"{p.pid} {name}"] = p.memory_info().rss
            except psutil.Error:
                pass
    except psutil.Error:
        pass
    return out


def soak(minutes: float, processes: bool, every_s: float = 5.0, log=print) -> dict:
    """A clock: wall run of ``minutes`` with the recorder on: RSS growth, periods, completeness."""
    with tempfile.TemporaryDirectory() as tmp:
        args = [str(resolve_config_path("wall.yaml")), "--duration", str(minutes * 60.0), "--out", tmp]
        if processes:
            args.append("--processes")
        # the run's log goes to a file: a pipe read only at the end fills up (64 kB) with the timers'
        # "periods missed" warnings and then blocks the launcher in its own logging call
        log_path = Path(tmp) / "launch.log"
        with open(log_path, "w") as logf:
            p = subprocess.Popen([str(BIN / "piezo-launch"), *args], stdout=logf, stderr=subprocess.STDOUT,
                                 text=True, start_new_session=True)
            samples = []          # (t, {proc: rss})
            t0 = time.monotonic()
            try:
                while p.poll() is None:
                    samples.append((time.monotonic() - t0, _tree_rss(p.pid)))
                    time.sleep(every_s)
            finally:
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGINT)
                    p.wait(60)
        out = log_path.read_text()
        code = p.returncode
        try:
            rep = yaml.safe_load(bag_info(Path(tmp) / "bag")["custom_data"][CUSTOM_DATA_KEY])
        except Exception as exc:      # a bag that is not there or not ours: reported, not hidden
            rep = {"complete": False, "problems": [f"no recording report: {exc}"], "topics": {}}
    growth = {}
    t_settle = 60.0 if minutes * 60 > 120 else minutes * 60 / 4
    for name in {k for _, d in samples for k in d}:
        series = [(t, d[name]) for t, d in samples if name in d]
        after = [r for t, r in series if t >= t_settle]
        if len(after) >= 2:
            growth[name] = {"rss_mb_start": after[0] / 2**20, "rss_mb_end": after[-1] / 2**20,
                            "growth_percent": 100.0 * (after[-1] - after[0]) / after[0]}
    periods = parse_period_reports(out)
    lost = sum(int(t.get("lost", 0)) for t in rep.get("topics", {}).values())
    recorded = {t: int(v.get("recorded", 0)) for t, v in rep.get("topics", {}).items()}
    sent = {t: v.get("sent") for t, v in rep.get("topics", {}).items()}
    res = {"minutes": minutes, "layout": "processes" if processes else "composed", "exit_code": code,
           "complete": bool(rep.get("complete")), "problems": rep.get("problems", []), "lost": lost,
           "recorded": recorded, "sent": sent, "rss": growth, "periods": periods}
    log(f"[piezo-bench] soak: {minutes:g} min, clock wall, {res['layout']}, exit code {code}")
    for name, g in sorted(growth.items()):
        log(f"  RSS {name}: {g['rss_mb_start']:.1f} -> {g['rss_mb_end']:.1f} MB after the first "
            f"{t_settle:g} s ({g['growth_percent']:+.2f} %)")
    for node, st in periods.items():
        log(f"  {node}: {st['periods']} periods, {st['missed']} missed, period error p50 {st['p50']:.1f} %, "
            f"p99 {st['p99']:.1f} %, max {st['max']:.1f} %")
    log(f"  recording: {'complete' if res['complete'] else 'INCOMPLETE'}, {sum(recorded.values())} samples, "
        f"{lost} lost" + ("; " + "; ".join(res["problems"]) if res["problems"] else ""))
    return res


def add_arguments(sub):
    st = sub.add_parser("stress", help="the graph N times per layout under load, random start order and delays")
    st.add_argument("--runs", type=positive_int, default=30, help="runs per layout (default 30)")
    st.add_argument("--layouts", default="processes,composed", help="comma-separated: processes, composed")
    st.add_argument("--duration", type=positive, default=0.1, help="simulated seconds per run")
    st.add_argument("--jitter", type=nonnegative, default=2.0, help="processes: random start delay per node, 0..S s")
    st.add_argument("--load", type=nonnegative_int, default=2, help="busy background processes (default 2: both cores)")
    st.add_argument("--timeout", type=positive, default=240.0, help="seconds before a run counts as hung")
    st.add_argument("--json", help="also write the figures to this file")
    so = sub.add_parser("soak", help="a long clock: wall run: RSS growth, periods, completeness")
    so.add_argument("--minutes", type=positive, default=10.0)
    so.add_argument("--processes", action="store_true", help="one process per node (default: composed)")
    so.add_argument("--json", help="also write the figures to this file")


def run(a, ap) -> int:
    if a.json:
        try:
            check_output_file(a.json)      # before the runs, not after them
        except OutputError as exc:
            ap.error(str(exc))
    if a.what == "stress":
        layouts = [x.strip() for x in a.layouts.split(",") if x.strip()]
        bad = [x for x in layouts if x not in ("processes", "composed")]
        if bad or not layouts:
            ap.error(f"--layouts: unknown layout(s) {', '.join(bad) or '(none)'} (known: processes, composed)")
        res = stress(a.runs, layouts, a.duration, a.jitter, a.load, a.timeout)
        ok = all(r["failures"] == 0 for r in res.values())
    else:
        res = soak(a.minutes, a.processes)
        ok = res["exit_code"] == 0 and res["complete"]
    if a.json:
        with output_files(a.json) as (tmp,):
            Path(tmp).write_text(json.dumps(res, indent=2))
    return 0 if ok else 1
