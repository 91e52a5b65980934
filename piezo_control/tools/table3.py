"""piezo-bench table3: seed 000's Tables 3, 4 and 5 re-run on the simulated stage (offline engine).

The grid (issue 3): sine and triangle x 50, 100, 500, 1000, 1200, 1500 Hz x FF, FF+PID, FF+PID+UKF,
plus FB at 50 and 100 Hz (FB only where the paper has it); Table 4's hysteresis widths come from the
sine runs; Table 5 adds FF+PID+UKF sine runs at 35 and 50 °C for 500 and 1000 Hz (its 25 °C column is
the Table 3 run).  Every run is a separate scenario (fixed mode from sample 0, default parameters:
seed 000 gains Kp 0.8, Ki 500, the simulated stage ``stage_seed000.yaml``, the controller's nominal
model), run for ``duration`` s at 25 kHz; the metrics use the samples after ``skip`` s (whole periods
at every grid frequency with the defaults 0.3 s / 0.1 s: 10 periods at 50 Hz, 300 at 1500 Hz).  The
error is the reference minus the *measured* displacement (the sensor's reading, as on the rig).

All runs go through the batched engine (piezo_control.core.batch_engine), which gives the scalar engine's
samples (tested); ``--engine scalar`` runs them one by one with ``run_scenario`` instead.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezo_control.core import paper_seed000 as paper
from piezo_control.core.batch_engine import run_batch
from piezo_control.core.engine import run_scenario
from piezo_control.core.metrics import hysteresis_width, mae, maxe, rmse
from piezo_control.core.modelfile import ModelFileError
from piezo_control.core.scenario import load_scenario
from piezo_control.tools.outputs import staged_dir

DEFAULT_DURATION_S = 0.3
DEFAULT_SKIP_S = 0.1
REQUIRED_KEYS = ("trajectory", "controller", "frequency_hz", "rmse_um", "mae_um", "paper_rmse_um", "paper_mae_um")


# --- metrics ------------------------------------------------------------------------------------------
def _metrics(rec, skip_s: float) -> dict:
    k0 = int(round(skip_s * rec.fs))
    r = rec.signals["reference"][k0:]
    d = rec.signals["displacement"][k0:]
    out = {"rmse_um": rmse(r, d), "mae_um": mae(r, d), "maxe_um": maxe(r, d), "stroke_um": float(np.ptp(r)),
           "ki_end": float(rec.signals["integral_gain"][-1])}
    if "true_displacement" in rec.signals:
        out["true_rmse_um"] = rmse(r, rec.signals["true_displacement"][k0:])
    w = hysteresis_width(r, d)           # seed 000 Table 4, piezo_control.core.metrics
    span = float(np.ptp(r))
    out["hysteresis_width_um"] = w
    out["hysteresis_width_percent"] = 100.0 * w / span if span > 0 else float("nan")
    return out


# --- the grid -----------------------------------------------------------------------------------------
@dataclass
class Run:
    trajectory: str
    controller: str
    frequency_hz: float
    temperature_c: float = 25.0
    tables: tuple = (3,)
    metrics: dict = field(default_factory=dict)


def grid(frequencies=paper.FREQUENCIES_HZ, trajectories=paper.TRAJECTORIES, temperatures: bool = True) -> list[Run]:
    runs = []
    for traj in trajectories:
        for ctl in paper.CONTROLLERS:
            for f in frequencies:
                if ctl == "FB" and f not in paper.FB_FREQUENCIES_HZ:
                    continue                      # FB only where the paper has it
                t5 = traj == paper.TABLE5_TRAJECTORY and ctl == paper.TABLE5_CONTROLLER and f in paper.TABLE5
                runs.append(Run(traj, ctl, float(f), 25.0, (3, 5) if t5 else (3,)))
    if temperatures and paper.TABLE5_TRAJECTORY in trajectories:
        for f in paper.TABLE5:
            if f not in frequencies:
                continue
            for t in paper.TABLE5_TEMPERATURES_C:
                if t != 25:                       # 25 °C is the Table 3 run
                    runs.append(Run(paper.TABLE5_TRAJECTORY, paper.TABLE5_CONTROLLER, float(f), float(t), (5,)))
    return runs


def scenario_of(run: Run, duration_s: float, items=()):
    files = [x for x in items if ":=" not in x]
    overrides = [x for x in items if ":=" in x] + [
        f"trajectory.shape:={run.trajectory}", f"trajectory.frequency:={run.frequency_hz}",
        f"feedback.mode:={run.controller}", f"plant.temperature_c:={run.temperature_c}",
        f"piezo_launch.duration_s:={duration_s}"]
    return load_scenario(files, overrides)


def _ratio(a, b):
    return None if b in (None, 0) or a is None else a / b


def _ordering(values: dict) -> tuple[bool, list]:
    """values: controller -> number, in the paper's order; True if strictly decreasing, and the failures."""
    names = [c for c in paper.CONTROLLERS if c in values]
    fails = [(a, b) for a, b in zip(names, names[1:]) if not values[a] > values[b]]
    return not fails, fails


@dataclass
class Result:
    runs: list
    duration_s: float
    skip_s: float
    engine: str
    sim_wall_s: float
    total_wall_s: float = 0.0
    fs: float = 25000.0

    def by(self, table, **kw):
        return [r for r in self.runs if table in r.tables and all(getattr(r, k) == v for k, v in kw.items())]

    def records(self) -> list[dict]:
        out = []
        window = [self.skip_s, self.duration_s]
        for r in self.runs:
            m = r.metrics
            if 3 in r.tables:
                p = paper.paper_table3(r.trajectory, r.controller, r.frequency_hz)
                pw = paper.TABLE4.get(r.controller, {}).get(int(r.frequency_hz)) if r.trajectory == "sine" else None
                out.append({
                    "table": 3, "trajectory": r.trajectory, "controller": r.controller,
                    "frequency_hz": r.frequency_hz, "rmse_um": m["rmse_um"], "mae_um": m["mae_um"],
                    "paper_rmse_um": p[0] if p else None, "paper_mae_um": p[1] if p else None,
                    "rmse_ratio": _ratio(m["rmse_um"], p[0] if p else None),
                    "mae_ratio": _ratio(m["mae_um"], p[1] if p else None),
                    "maxe_um": m["maxe_um"], "true_rmse_um": m.get("true_rmse_um"),
                    "hysteresis_width_um": m["hysteresis_width_um"],
                    "hysteresis_width_percent": m["hysteresis_width_percent"],
                    "paper_hysteresis_width_um": pw,
                    "hysteresis_width_ratio": _ratio(m["hysteresis_width_um"], pw),
                    "ki_end": m["ki_end"], "temperature_c": r.temperature_c, "stroke_um": m["stroke_um"],
                    "window_s": window})
            if 5 in r.tables:
                p5 = paper.TABLE5.get(int(r.frequency_hz), {}).get(int(r.temperature_c))
                out.append({
                    "table": 5, "trajectory": r.trajectory, "controller": r.controller,
                    "frequency_hz": r.frequency_hz, "temperature_c": r.temperature_c,
                    "rmse_um": m["rmse_um"], "mae_um": m["mae_um"], "paper_rmse_um": p5, "paper_mae_um": None,
                    "rmse_ratio": _ratio(m["rmse_um"], p5), "maxe_um": m["maxe_um"],
                    "true_rmse_um": m.get("true_rmse_um"), "ki_end": m["ki_end"], "window_s": window})
        return out

    def orderings(self) -> list[dict]:
        """Per trajectory and frequency column: does FB > FF > FF+PID > FF+PID+UKF hold (where present)?"""
        out = []
        for traj in dict.fromkeys(r.trajectory for r in self.by(3)):
            for f in sorted({r.frequency_hz for r in self.by(3, trajectory=traj)}):
                runs = {r.controller: r for r in self.by(3, trajectory=traj, frequency_hz=f)}
                for metric in ("rmse_um", "mae_um"):
                    vals = {c: r.metrics[metric] for c, r in runs.items()}
                    ok, fails = _ordering(vals)
                    pv = {c: v[0 if metric == "rmse_um" else 1] for c in runs
                          if (v := paper.paper_table3(traj, c, f))}
                    pok, _ = _ordering(pv) if len(pv) == len(vals) else (None, [])
                    out.append({"table": 3, "trajectory": traj, "frequency_hz": f, "metric": metric,
                                "controllers": list(vals), "holds": ok, "fails": fails, "paper_holds": pok})
        for f in sorted({r.frequency_hz for r in self.by(3, trajectory="sine")}):
            vals = {r.controller: r.metrics["hysteresis_width_um"] for r in self.by(3, trajectory="sine", frequency_hz=f)
                    if r.controller in paper.TABLE4}
            if int(f) in paper.TABLE4_FREQUENCIES_HZ and vals:
                ok, fails = _ordering(vals)
                out.append({"table": 4, "trajectory": "sine", "frequency_hz": f, "metric": "hysteresis_width_um",
                            "controllers": list(vals), "holds": ok, "fails": fails, "paper_holds": True})
        return out


def run_table3(frequencies=paper.FREQUENCIES_HZ, trajectories=paper.TRAJECTORIES, duration_s=DEFAULT_DURATION_S,
               skip_s=DEFAULT_SKIP_S, engine: str = "batch", items=(), temperatures: bool = True,
               progress: bool = False) -> Result:
    if not 0 <= skip_s < duration_s:
        raise ValueError(f"skip ({skip_s} s) must be in [0, duration = {duration_s} s)")
    t0 = time.perf_counter()
    runs = grid(frequencies, trajectories, temperatures)
    scs = [scenario_of(r, duration_s, items) for r in runs]
    t1 = time.perf_counter()
    if engine == "batch":
        recs = run_batch(scs, progress=progress, true_displacement=True)
    elif engine == "scalar":
        recs = [run_scenario(sc) for sc in scs]
    else:
        raise ValueError(f"unknown engine '{engine}' (batch or scalar)")
    t2 = time.perf_counter()
    for r, rec in zip(runs, recs):
        r.metrics = _metrics(rec, skip_s)
    res = Result(runs, duration_s, skip_s, engine, t2 - t1, fs=scs[0].fs if scs else 25000.0)
    res.total_wall_s = time.perf_counter() - t0
    return res


# --- reports ------------------------------------------------------------------------------------------
def _f(v, nd=4):
    return "—" if v is None else f"{v:.{nd}f}"


def _r(v):
    return "—" if v is None else f"{v:.2f}"


def table3_rows(res: Result):
    """(trajectory, controller, f, ours rmse, paper rmse, ratio, ours mae, paper mae, ratio) in paper order."""
    recs = [x for x in res.records() if x["table"] == 3]
    order = {c: i for i, c in enumerate(paper.CONTROLLERS)}
    recs.sort(key=lambda x: (paper.TRAJECTORIES.index(x["trajectory"]) if x["trajectory"] in paper.TRAJECTORIES else 9,
                             order[x["controller"]], x["frequency_hz"]))
    return recs


def _ordering_text(o) -> str:
    what = {"rmse_um": "RMSE", "mae_um": "MAE", "hysteresis_width_um": "width"}[o["metric"]]
    chain = " > ".join(o["controllers"])
    if o["holds"]:
        return f"{o['trajectory']:8s} {o['frequency_hz']:6.0f} Hz {what:5s}: {chain}  holds"
    bad = ", ".join(f"{a} !> {b}" for a, b in o["fails"])
    return f"{o['trajectory']:8s} {o['frequency_hz']:6.0f} Hz {what:5s}: {chain}  FAILS ({bad})"


def format_text(res: Result) -> str:
    L = []
    L.append(f"seed 000 Table 3 on the simulated stage: {len(res.runs)} runs, {res.duration_s:g} s each at "
             f"{res.fs:g} Hz, metrics over {res.skip_s:g}–{res.duration_s:g} s, engine {res.engine}")
    recs = table3_rows(res)
    for traj in dict.fromkeys(x["trajectory"] for x in recs):
        L.append("")
        L.append(f"Table 3, {traj}: RMSE and MAE (µm), ours / paper / ratio ours:paper")
        L.append(f"  {'controller':11s} {'f (Hz)':>6s} | {'RMSE':>7s} {'paper':>7s} {'ratio':>6s} | "
                 f"{'MAE':>7s} {'paper':>7s} {'ratio':>6s} | {'true RMSE':>9s} {'Ki end':>6s}")
        for x in recs:
            if x["trajectory"] != traj:
                continue
            L.append(f"  {x['controller']:11s} {x['frequency_hz']:6.0f} | {x['rmse_um']:7.4f} {_f(x['paper_rmse_um']):>7s} "
                     f"{_r(x['rmse_ratio']):>6s} | {x['mae_um']:7.4f} {_f(x['paper_mae_um']):>7s} {_r(x['mae_ratio']):>6s} | "
                     f"{_f(x['true_rmse_um']):>9s} {x['ki_end']:6.0f}")
    t4 = [x for x in recs if x["paper_hysteresis_width_um"] is not None]
    if t4:
        L.append("")
        L.append("Table 4, sine: hysteresis width (µm, perpendicular to the 45° line), ours / paper / ratio")
        for x in t4:
            L.append(f"  {x['controller']:11s} {x['frequency_hz']:6.0f} | {x['hysteresis_width_um']:7.4f} "
                     f"({x['hysteresis_width_percent']:5.2f} % of the stroke) {x['paper_hysteresis_width_um']:7.4f} "
                     f"{_r(x['hysteresis_width_ratio']):>6s}")
    t5 = sorted((x for x in res.records() if x["table"] == 5), key=lambda x: (x["frequency_hz"], x["temperature_c"]))
    if t5:
        L.append("")
        L.append(f"Table 5, {paper.TABLE5_TRAJECTORY} {paper.TABLE5_CONTROLLER}: RMSE (µm) by temperature, "
                 "ours / paper / ratio")
        for x in t5:
            L.append(f"  {x['frequency_hz']:6.0f} Hz {x['temperature_c']:4.0f} °C | {x['rmse_um']:7.4f} "
                     f"{_f(x['paper_rmse_um']):>7s} {_r(x['rmse_ratio']):>6s}   (Ki end {x['ki_end']:.0f})")
    L.append("")
    L.append("Orderings (FB > FF > FF+PID > FF+PID+UKF where present, per column):")
    for o in res.orderings():
        L.append("  " + _ordering_text(o))
    L.append("")
    L.append(f"wall time: simulation {res.sim_wall_s:.2f} s, total {res.total_wall_s:.2f} s")
    return "\n".join(L)


def format_markdown(res: Result) -> str:
    recs = table3_rows(res)
    L = [f"# Seed 000 Table 3 on the simulated stage", "",
         f"`piezo-bench table3`: {len(res.runs)} runs, {res.duration_s:g} s each at {res.fs:g} Hz, metrics over "
         f"{res.skip_s:g}–{res.duration_s:g} s (error = reference − measured displacement), engine `{res.engine}`; "
         f"wall time {res.sim_wall_s:.2f} s simulation, {res.total_wall_s:.2f} s total.", ""]
    for traj in dict.fromkeys(x["trajectory"] for x in recs):
        L += [f"## Table 3, {traj}", "",
              "| controller | f (Hz) | RMSE (µm) | paper | ratio | MAE (µm) | paper | ratio | true RMSE | Ki end |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for x in recs:
            if x["trajectory"] == traj:
                L.append(f"| {x['controller']} | {x['frequency_hz']:.0f} | {x['rmse_um']:.4f} | {_f(x['paper_rmse_um'])} | "
                         f"{_r(x['rmse_ratio'])} | {x['mae_um']:.4f} | {_f(x['paper_mae_um'])} | {_r(x['mae_ratio'])} | "
                         f"{_f(x['true_rmse_um'])} | {x['ki_end']:.0f} |")
        L.append("")
    t4 = [x for x in recs if x["paper_hysteresis_width_um"] is not None]
    if t4:
        L += ["## Table 4, sine: hysteresis width", "",
              "| controller | f (Hz) | width (µm) | % of stroke | paper (µm) | ratio |", "|---|---:|---:|---:|---:|---:|"]
        for x in t4:
            L.append(f"| {x['controller']} | {x['frequency_hz']:.0f} | {x['hysteresis_width_um']:.4f} | "
                     f"{x['hysteresis_width_percent']:.2f} | {x['paper_hysteresis_width_um']:.4f} | "
                     f"{_r(x['hysteresis_width_ratio'])} |")
        L.append("")
    t5 = sorted((x for x in res.records() if x["table"] == 5), key=lambda x: (x["frequency_hz"], x["temperature_c"]))
    if t5:
        L += [f"## Table 5, {paper.TABLE5_TRAJECTORY} {paper.TABLE5_CONTROLLER}: RMSE by temperature", "",
              "| f (Hz) | T (°C) | RMSE (µm) | paper | ratio | Ki end |", "|---:|---:|---:|---:|---:|---:|"]
        for x in t5:
            L.append(f"| {x['frequency_hz']:.0f} | {x['temperature_c']:.0f} | {x['rmse_um']:.4f} | "
                     f"{_f(x['paper_rmse_um'])} | {_r(x['rmse_ratio'])} | {x['ki_end']:.0f} |")
        L.append("")
    L += ["## Orderings", ""]
    for o in res.orderings():
        L.append("* " + _ordering_text(o).replace("!>", "≯"))
    L.append("")
    return "\n".join(L)


def plot(res: Result, path):
    import matplotlib       # lazy: matplotlib (only for the figure)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = table3_rows(res)
    trajs = list(dict.fromkeys(x["trajectory"] for x in recs))
    colors = {"FB": "tab:gray", "FF": "tab:blue", "FF+PID": "tab:orange", "FF+PID+UKF": "tab:green"}
    fig, axes = plt.subplots(1, max(len(trajs), 1), figsize=(6 * max(len(trajs), 1), 4.5), squeeze=False)
    for ax, traj in zip(axes[0], trajs):
        for ctl in paper.CONTROLLERS:
            xs = [x for x in recs if x["trajectory"] == traj and x["controller"] == ctl]
            if not xs:
                continue
            f = [x["frequency_hz"] for x in xs]
            ax.plot(f, [x["rmse_um"] for x in xs], "-o", color=colors[ctl], label=f"{ctl} (ours)")
            pf = [(x["frequency_hz"], x["paper_rmse_um"]) for x in xs if x["paper_rmse_um"] is not None]
            if pf:
                ax.plot(*zip(*pf), "--s", color=colors[ctl], mfc="none", label=f"{ctl} (paper)")
        ax.set_yscale("log")
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("RMSE (µm)")
        ax.set_title(f"seed 000 Table 3, {traj}: ours (solid) vs paper (dashed)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(res: Result, out_dir) -> Path:
    """table3.json, table3.md, table3.png into out_dir, all or nothing (``outputs.staged_dir``)."""
    with staged_dir(out_dir) as tmp:
        (tmp / "table3.json").write_text(json.dumps(res.records(), indent=1) + "\n")
        (tmp / "table3.md").write_text(format_markdown(res))
        plot(res, tmp / "table3.png")
    return Path(out_dir)


def add_arguments(ap):
    ap.add_argument("items", nargs="*", help="extra CONFIG.yaml files and node.param:=value overrides for every run")
    ap.add_argument("--out", help="write DIR/table3.json, DIR/table3.md, DIR/table3.png")
    ap.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, help="simulated seconds per run")
    ap.add_argument("--skip", type=float, default=DEFAULT_SKIP_S, help="seconds skipped before the metrics")
    ap.add_argument("--frequencies", type=float, nargs="+", default=list(paper.FREQUENCIES_HZ))
    ap.add_argument("--trajectories", nargs="+", default=list(paper.TRAJECTORIES), choices=paper.TRAJECTORIES)
    ap.add_argument("--no-temperature", action="store_true", help="skip the Table 5 temperature runs")
    ap.add_argument("--engine", choices=("batch", "scalar"), default="batch")


def main(a) -> int:
    try:
        freqs = [int(f) if float(f).is_integer() else f for f in a.frequencies]
        res = run_table3(freqs, a.trajectories, a.duration, a.skip, a.engine, a.items,
                         temperatures=not a.no_temperature, progress=sys.stderr.isatty())
        print(format_text(res))
        if a.out:
            out = write_outputs(res, a.out)
            print(f"wrote {out / 'table3.json'}, {out / 'table3.md'}, {out / 'table3.png'}")
    except (ModelFileError, ValueError, OSError) as exc:
        print(f"piezo-bench table3: error: {exc}", file=sys.stderr)
        return 1
    return 0
