"""piezo-bench graph: throughput of the lock-step graph and per-sample compute of each core.

Prints, for the composed and the multi-process layout (recorder on), simulated samples per wall second
and the real-time factor at the configured rate, and the µs per sample of each node's core (measured
on the offline engine's objects, the same code the nodes run).
"""
from __future__ import annotations

import math

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from piezo_control.core.engine import GraphCores
from piezo_control.core.modelfile import resolve_config_path
from piezo_control.core.scenario import load_scenario
from piezo_control.ros.stress import add_arguments as stress_arguments, parse_period_reports, run as stress_run
from piezo_control.tools.cli_util import ArgumentParser, Interrupt, positive
from piezo_control.tools.diagnose.bench import EFFECT_NAMES, add_arguments as diagnose_arguments, main as diagnose_main
from piezo_control.tools.independent import EFFECTS as INDEPENDENT_EFFECTS, STAGES as INDEPENDENT_STAGES
from piezo_control.tools.diagnose.realdata import add_arguments as real_arguments, main as real_main
from piezo_control.tools.outputs import OutputError, check_output_dir
from piezo_control.tools.seed001 import add_arguments as seed001_arguments, main as seed001_main
from piezo_control.tools.seed002 import add_arguments as seed002_arguments, main as seed002_main
from piezo_control.tools.seed003 import add_arguments as seed003_arguments, main as seed003_main
from piezo_control.tools.seed004 import add_arguments as seed004_arguments, main as seed004_main
from piezo_control.tools.fsm import add_arguments as fsm_arguments, main as fsm_main
from piezo_control.tools.table3 import add_arguments as table3_arguments, main as table3_main


def core_costs(n: int = 20000) -> dict:
    out = {}
    for mode in ("FF", "FB", "FF+PID", "FF+PID+UKF"):
        g = GraphCores(load_scenario([], [f"feedback.mode:={mode}"]))
        t0 = time.perf_counter(); r = [g.traj.step() for _ in range(n)]; t_tr = time.perf_counter() - t0
        t0 = time.perf_counter(); ff = [g.ff.step(x) for x in r]; t_ff = time.perf_counter() - t0
        d = g.d
        t_fb = t_pl = 0.0
        for x, (uff, _) in zip(r, ff):
            t0 = time.perf_counter(); u = g.fb.step(x, uff, d)[0]; t1 = time.perf_counter()
            d, _ = g.plant.step(u); t_pl += time.perf_counter() - t1; t_fb += t1 - t0
        out[mode] = {"trajectory": t_tr / n * 1e6, "feedforward": t_ff / n * 1e6, "feedback": t_fb / n * 1e6,
                     "plant": t_pl / n * 1e6}
    return out


def graph_rate(processes: bool, duration: float) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(Path(sys.executable).parent / "piezo-launch"), f"piezo_launch.duration_s:={duration}",
               "--out", tmp] + (["--processes"] if processes else [])
        p = subprocess.run(cmd, capture_output=True, text=True)
        m = re.search(r"(\d+) samples/s, real-time factor ([0-9.]+)", p.stdout + p.stderr)
        if p.returncode != 0 or not m:
            raise RuntimeError(f"piezo-launch failed (exit code {p.returncode}): {_last_line(p.stderr)}")
        return float(m.group(1)), float(m.group(2))


def wall_periods(processes: bool, duration: float) -> dict:
    """clock: wall at 1 kHz (config/wall.yaml): each node's timer report after the first second."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(Path(sys.executable).parent / "piezo-launch"), str(resolve_config_path("wall.yaml")),
               "--duration", str(duration), "--out", tmp] + (["--processes"] if processes else [])
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"piezo-launch (wall) failed (exit code {p.returncode}): {_last_line(p.stderr)}")
        return parse_period_reports(p.stdout + p.stderr)


def _last_line(text: str) -> str:
    lines = [x.strip() for x in text.splitlines() if x.strip()]
    return lines[-1] if lines else "no output"


def _check_names(ap, flag, text, known, what):
    bad = [e for e in text.split(",") if e not in known]
    if "" in bad:
        ap.error(f"{flag} '{text}': an empty {what} name (give A,B with no spaces)")
    if bad:
        ap.error(f"{flag}: unknown {what}(s) {', '.join(map(repr, bad))} (known: {', '.join(known)})")


def _check_diagnose_args(ap, a):
    """piezo-bench diagnose's arguments, before its pools start (a bad one was a worker's traceback)."""
    independent = a.truth == "independent"
    if a.effects is not None:
        # the independent stages have their own effects (tools/independent.py), named as the catalog names them
        _check_names(ap, "--effects", a.effects, INDEPENDENT_EFFECTS if independent else EFFECT_NAMES,
                     "independent-stage effect" if independent else "effect")
    if a.stages is not None:
        if not independent:
            ap.error("--stages is for --truth independent (the catalog grid has one stage)")
        _check_names(ap, "--stages", a.stages, tuple(INDEPENDENT_STAGES), "stage")
    for flag in ("--calibration", "--sweep-db"):
        if getattr(a, flag[2:].replace("-", "_"), None) is not None and not independent:
            ap.error(f"{flag} is for --truth independent")
    if getattr(a, "sweep_db", None) is not None:
        try:
            lv = [float(x) for x in a.sweep_db.split(",")]
        except ValueError:
            lv = []
        if not lv or not all(math.isfinite(x) for x in lv) or lv != sorted(set(lv)):
            ap.error(f"--sweep-db must be increasing finite levels in dB separated by commas, got {a.sweep_db!r}")
    for flag, v in (("--jobs", a.jobs), ("--sweep-seeds", a.sweep_seeds), ("--test-seeds", a.test_seeds),
                    ("--null-seeds", a.null_seeds)):
        if v is not None and v < 1:
            ap.error(f"{flag} must be >= 1, got {v}")
    if a.out:
        try:
            check_output_dir(a.out)
        except OutputError as exc:
            ap.error(str(exc))


def main(argv=None) -> int:
    return Interrupt("piezo-bench: interrupted").run(_main, argv)


def _main(argv=None) -> int:
    ap = ArgumentParser(prog="piezo-bench", description="benchmarks")
    sub = ap.add_subparsers(dest="what", required=True)
    g = sub.add_parser("graph", help="lock-step graph throughput and per-node compute")
    g.add_argument("--duration", type=positive, default=0.4, help="simulated seconds per layout")
    g.add_argument("--wall-duration", type=positive, default=5.0, help="wall seconds of the clock: wall runs")
    t3 = sub.add_parser("table3", help="seed 000 Tables 3-5 on the simulated stage (offline engine)")
    table3_arguments(t3)
    seed001_arguments(sub.add_parser("seed001", help="seed 001 Tables 1-3 and Figs. 11-14 on the simulated stage"))
    seed002_arguments(sub.add_parser("seed002", help="seed 002 Tables 1, 3, 5 and Figs. 15-19 on the simulated P-752"))
    seed003_arguments(sub.add_parser("seed003", help="seed 003 Tables 1-2 and Fig. 5 on the simulated P-AS"))
    seed004_arguments(sub.add_parser("seed004", help="seed 004's RE over frequency and Figs. 6-13 on the simulated DEA"))
    fsm_arguments(sub.add_parser("fsm", help="the CubeSpec fine steering mirror benchmark (real data) beside its baselines"))
    dg = diagnose_arguments(sub.add_parser("diagnose", help="piezo-diagnose on concealed effects (confusion matrix, FP rates)"))
    real_arguments(sub.add_parser("diagnose-real", help="piezo-diagnose on the real PICMA record, with injected effects"))
    stress_arguments(sub)
    a = ap.parse_args(argv)
    if a.what in ("stress", "soak"):
        return stress_run(a, ap)
    if a.what == "seed001":
        return seed001_main(a)
    if a.what == "seed002":
        return seed002_main(a)
    if a.what == "seed003":
        return seed003_main(a)
    if a.what == "seed004":
        return seed004_main(a)
    if a.what == "fsm":
        return fsm_main(a)
    if a.what == "table3":
        try:
            if a.out:
                check_output_dir(a.out)         # before the runs, not after them
        except OutputError as exc:
            t3.error(str(exc))
        return table3_main(a)
    if a.what == "diagnose":
        _check_diagnose_args(dg, a)
        return diagnose_main(a)
    if a.what == "diagnose-real":
        return real_main(a)
    costs = core_costs()
    print("per-sample compute of each core (µs), by feedback mode:")
    print(f"  {'mode':12s} {'trajectory':>10s} {'feedforward':>11s} {'feedback':>9s} {'plant':>7s}")
    for mode, c in costs.items():
        print(f"  {mode:12s} {c['trajectory']:10.1f} {c['feedforward']:11.1f} {c['feedback']:9.1f} {c['plant']:7.1f}")
    try:
        for processes in (False, True):
            rate, rtf = graph_rate(processes, a.duration)
            print(f"{'multi-process' if processes else 'composed':14s} graph + recorder: {rate:7.0f} samples/s, "
                  f"real-time factor {rtf:.3f} at 25 kHz")
        print(f"clock: wall at 1 kHz (config/wall.yaml, {a.wall_duration:g} s, recorder on; the first second left out):")
        for processes in (False, True):
            for node, st in wall_periods(processes, a.wall_duration).items():
                print(f"  {'multi-process' if processes else 'composed':13s} {node:11s} period error p50 {st['p50']:5.1f} %  "
                      f"p99 {st['p99']:6.1f} %  max {st['max']:6.1f} %  missed {st['missed']} of {st['periods']}")
    except RuntimeError as exc:
        print(f"piezo-bench graph: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
