"""piezo-bench seed002: seed 002's Tables 1, 3 and 5 and Figs. 15–19 on the simulated P-752 (offline engine).

What runs (the graph's cores, ``GraphCores``, as ``piezo-launch config/seed002_<scheme>.yaml`` runs them):

* the stage ``config/stage_seed002_p752.yaml`` at 20 kHz and its nominal model ``config/model_seed002.yaml``
  (the forward and inverse Preisach LS-SVMs in sidecars, Eq. 1 as printed: ``seed002_model``);
* Table 1: the shipped model's swarm result (C, σ², bias) beside the paper's, and (full run) the swarm
  again with a tenth of Table 1's budget, to show how flat its optimum is;
* the model's held-out RMSE on the surrogate test signals A and B (Fig. 10; paper 0.01061 / 0.01086 µm),
  against a straight line through the same training data;
* the H∞ design (``synthesis.synthesise``): γ (paper 0.984), the orders and Table 3's constraints
  measured on the synthesised loop, the shipped controller file's frequency response against a fresh
  synthesis, and the Bode plots of S_o, T_o = S_o G K1 and K2 S_o with the templates 1/W_e, 1/W_u (Figs.
  15–16);
* the PI gains of the PID-Preisach scheme (``synthesis.tune_pi``: Table 3's robustness budget, the
  largest integral gain), against the shipped configuration's;
* Table 5 and Figs. 17–19: the RMSE of each scheme on A and B — ``hinf`` (H∞ alone), ``inverse`` (the
  feed-forward alone), ``pid_preisach``, ``hinf_preisach`` (Fig. 12 read in parallel, u = Γ⁻¹(y_d) + K1
  y_d + K2 y) and ``hinf_preisach_series`` (the other reading, u = Γ⁻¹(K1 y_d + K2 y)) — over the run
  after its first ``SETTLE_S`` s (the loop starts from rest, the reference at its minimum), with the
  orderings H∞ alone > inverse alone > PID-Preisach > H∞-Preisach and their factors beside the paper's.

``--quick``: the same on ``QUICK_S`` s of each signal, no swarm re-run.  ``--out DIR`` writes
``seed002.json`` (records, orderings, wall_s), ``seed002.md`` and the PNG figures, all or nothing.
``--write-model FILE`` writes the nominal model (and its sidecars) instead.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from piezo_control.core.engine import TOPICS, GraphCores
from piezo_control.core.modelfile import load_model, load_spec, resolve_config_path
from piezo_control.core.laws.state_space import load_controller_file
from piezo_control.core.scenario import load_scenario
from piezo_control.tools import synthesis
from piezo_control.tools.bench_records import bench_main, ordering_lines, record, record_table
from piezo_control.tools.identification.lssvm_fit import sidecar_names
from piezo_control.tools.seed002_model import (LOOP_FS, PAPER_MODEL_RMSE, PAPER_TABLE1, TABLE1_PSO,
                                               identify, model_rmse_um, records, trajectory_params,
                                               write_nominal_model)
from piezo_control.core.models.preisach_lssvm import load_sidecar

MODEL = "model_seed002.yaml"
CONTROLLER = "seed002_hinf_controller.yaml"
FS = LOOP_FS
SCHEMES = ("hinf", "inverse", "pid_preisach", "hinf_preisach")
VARIANTS = ("hinf_preisach_series",)
ALL_SCHEMES = SCHEMES + VARIANTS
SCHEME_NAMES = {"hinf": "H∞ alone", "inverse": "inverse alone", "pid_preisach": "PID-Preisach",
                "hinf_preisach": "H∞-Preisach", "hinf_preisach_series": "H∞-Preisach, series reading"}
SIGNALS = ("A", "B")
#: the references' span (µm): within what the inverse was trained on (the stage's reach for 0–6 V)
REF_RANGE = (0.3, 4.7)
RUN_S, QUICK_S, SETTLE_S = 10.0, 2.5, 0.5
#: seed 002 Figs. 17–18 and Table 5: RMSE (µm) on A and B
PAPER_RMSE = {"hinf": {"A": 0.1006, "B": 0.1664}, "inverse": {"A": 0.0258, "B": 0.0361},
              "pid_preisach": {"A": 0.0214, "B": 0.0267}, "hinf_preisach": {"A": 0.0190, "B": 0.0233}}
PAPER_GAMMA = synthesis.PAPER_GAMMA
#: Table 3's bounds (dB) and the paper's measured ||S_o||inf and ||K2 S_o||inf (§4.3)
PAPER_TABLE3 = {"So_peak_db": 0.077, "K2So_peak_db": 1.427}
REDUCED_PSO = {"n_particles": 10, "iterations": 30}


def scheme_config(scheme: str) -> Path:
    return resolve_config_path(f"seed002_{scheme.replace('_series', '')}.yaml")


def run(scheme: str, signal: str, seconds: float, extra=()) -> tuple[dict, GraphCores]:
    """One run through the graph's cores on test signal ``signal``: (signals dict, GraphCores with
    ``us_per_sample``)."""
    ov = [f"trajectory.{k}:={v}" for k, v in trajectory_params(signal, *REF_RANGE).items()]
    ov += [f"piezo_launch.duration_s:={seconds}", *extra]
    if scheme.endswith("_series"):
        ov += ["feedback.combine:=series", "feedforward.inverse:=none"]
    sc = load_scenario([scheme_config(scheme)], ov)
    g = GraphCores(sc)
    t0 = time.perf_counter()
    rows = np.empty((sc.n_samples, len(TOPICS)))
    for k in range(sc.n_samples):
        rows[k] = g.step()
    g.us_per_sample = 1e6 * (time.perf_counter() - t0) / sc.n_samples
    return {k: rows[:, i] for i, k in enumerate(TOPICS)}, g


def tracking_rmse(sig: dict) -> float:
    k0 = int(round(SETTLE_S * FS))
    e = sig["displacement"][k0:] - sig["reference"][k0:]
    return float(np.sqrt(np.mean(e * e)))


def line_rmse(train, held) -> dict:
    """A straight line d = k u + c through the training records, on the held-out ones (µm)."""
    x = np.concatenate([u for u, _ in train])
    y = np.concatenate([d for _, d in train])
    k, c = np.polyfit(x, y, 1)
    return {n: float(np.sqrt(np.mean((k * u + c - d) ** 2))) for n, (u, d) in held.items()}


def sensor_noise_um(stage: str = "stage_seed002_p752.yaml") -> float:
    """The stage's sensor noise (rms, µm): the floor of any scheme's RMSE against the reading."""
    return float(next(b for b in load_model(stage)["blocks"] if b["type"] == "sensor")["noise_std_um"])


def shipped_models(model: str = MODEL) -> tuple:
    """(forward, inverse) PreisachLSSVM of the shipped model file (its sidecars, checked), and the file's dict."""
    m = load_model(model)                     # sidecar paths resolved next to the file, as the laws find them
    blk = next(b for b in m["blocks"] if b["type"] == "preisach_lssvm")
    inv = load_spec(model).inverse
    return load_sidecar(blk["_sidecar"], blk["sha256"]), load_sidecar(inv["sidecar"], inv["sha256"]), m


def controller_file_error(res: dict, path=CONTROLLER) -> float:
    """max |K_file(e^{jωT}) - K_fresh(e^{jωT})| / max |K_fresh| over a grid to Nyquist, for K1 and K2: the
    shipped file against the synthesis just run (a response, not the state coordinates, which a
    similarity transform may change between machines)."""
    A, B, C, D = synthesis.discretise(res["K"], FS)
    F = load_controller_file(resolve_config_path(path), FS)
    f = np.geomspace(0.1, 0.49 * FS, 400)
    z = np.exp(2j * np.pi * f / FS)

    def resp(A, B, C, D):
        n = A.shape[0]
        C, D = np.atleast_2d(C), np.atleast_2d(D)
        return np.array([(C @ np.linalg.solve(zi * np.eye(n) - A, B) + D)[0] for zi in z])

    a, b = resp(A, B, C, D), resp(F["A"], F["B"], F["C"], F["D"])
    return float(np.max(np.abs(a - b)) / np.max(np.abs(a)))


def run_bench(quick: bool = False) -> dict:
    t_all = time.perf_counter()
    records_, orderings, runs = [], [], {}

    def rec(*fields):
        records_.append(record(*fields))

    # --- Table 1 and the model's held-out RMSE (Fig. 10) ------------------------------------------------
    fwd, inv, m = shipped_models()
    ident = m["identification"]
    f_id = ident["forward"]
    for k, unit in (("C", "-"), ("sigma2", "-")):
        rec("table1", "training", None, "forward", k, f_id[k], unit, PAPER_TABLE1[k])
        rec("table1", "training", None, "inverse", k, ident["inverse"][k], unit, None)
    rec("table1", "training", None, "forward", "bias", f_id["bias_um"], "um", PAPER_TABLE1["bias"])
    rec("table1", "training", None, "inverse", "bias", ident["inverse"]["bias_v"], "V", None)
    rec("table1", "training", None, "forward", "cv_rmse", f_id["cv_rmse_um"], "um", None)
    rec("table1", "training", None, "forward", "fit_s", ident["fit_s"], "s", None)
    train, held = records()
    model_rmse = model_rmse_um(fwd, held)
    lin = line_rmse(train, held)
    for n in SIGNALS:
        rec("fig10", n, None, "preisach_lssvm", "rmse", model_rmse[n], "um", PAPER_MODEL_RMSE[n])
        rec("fig10", n, None, "straight_line", "rmse", lin[n], "um", None)
    orderings.append({"name": "Fig. 10: the Preisach LS-SVM predicts A and B at least 3x better than a straight line",
                      "holds": all(model_rmse[n] < lin[n] / 3 for n in SIGNALS),
                      "values": {f"{n} {k}": v for n in SIGNALS for k, v in (("model", model_rmse[n]), ("line", lin[n]))}})
    if not quick:
        again = identify(pso_options=REDUCED_PSO)
        fr = again["forward"][1]
        rec("table1", "training", None, "forward_reduced_swarm", "C", fr["C"], "-", PAPER_TABLE1["C"])
        rec("table1", "training", None, "forward_reduced_swarm", "sigma2", fr["sigma2"], "-", PAPER_TABLE1["sigma2"])
        rec("table1", "training", None, "forward_reduced_swarm", "cv_rmse", fr["cv_rmse_um"], "um", None)
        for i, n in enumerate(SIGNALS):
            rec("fig10", n, None, "preisach_lssvm_reduced_swarm", "rmse", fr["held_out_rmse_um"][i], "um", None)
        rec("table1", "training", None, "forward_reduced_swarm", "fit_s", again["fit_s"], "s", None)
    # --- the H∞ design: γ, Table 3, the shipped file ------------------------------------------------------
    res = synthesis.synthesise()
    c = synthesis.constraints(res)
    rec("table3", "design", None, "hinf", "gamma", res["gamma"], "-", PAPER_GAMMA)
    rec("table3", "design", None, "hinf", "controller_order", float(res["order"]), "-", 7.0)
    rec("table3", "design", None, "hinf", "synthesis_s", res["synthesis_s"], "s", None)
    for k, unit in (("So_peak_db", "dB"), ("So_low_db", "dB"), ("SiK1_peak_db", "dB"), ("K2So_peak_db", "dB"),
                    ("So_peak_hz", "Hz"), ("T_low", "-")):
        rec("table3", "design", 1.0 if k in ("So_low_db", "T_low") else None, "hinf", k, c[k], unit,
            PAPER_TABLE3.get(k))
    for name, (label, key) in {"||So||inf < 6 dB": ("‖S_o‖∞ below 6 dB", "So_peak_db"),
                               "|So| < -23 dB at low frequency": ("S_o below -23 dB at 1 Hz", "So_low_db"),
                               "|Si K1| < 20 dB": ("‖S_i K1‖∞ below 20 dB", "SiK1_peak_db"),
                               "|K2 So| < 20 dB": ("‖K2 S_o‖∞ below 20 dB", "K2So_peak_db")}.items():
        orderings.append({"name": f"Table 3: {label}", "holds": bool(c["holds"][name]), "values": {"dB": c[key]}})
    orderings.append({"name": "γ within 1 % of the paper's 0.984", "holds": abs(res["gamma"] / PAPER_GAMMA - 1) < 0.01,
                      "values": {"gamma": res["gamma"]}})
    err = controller_file_error(res)
    rec("table3", "design", None, "hinf", "shipped_file_response_error", err, "-", None)
    pi = synthesis.tune_pi(fs=FS)
    for k in ("kp", "ki", "Ms_db", "KS_db", "S_1hz_db"):
        rec("pid", "design", None, "pid_preisach", k, pi[k], {"kp": "V/um", "ki": "V/(um s)"}.get(k, "dB"), None)
    cfg = load_scenario([scheme_config("pid_preisach")], []).params["feedback"]
    orderings.append({"name": "the shipped PID-Preisach gains are tune_pi's", "holds":
                      abs(cfg["kp"] - pi["kp"]) <= 1e-3 * max(pi["kp"], 1e-9) and abs(cfg["ki"] - pi["ki"]) <= 1e-3 * pi["ki"],
                      "values": {"kp": cfg["kp"], "ki": cfg["ki"]}})
    runs["design"] = res
    # --- Table 5, Figs. 17-19 ---------------------------------------------------------------------------
    seconds = QUICK_S if quick else RUN_S
    t5 = {s: {} for s in ALL_SCHEMES}
    for n in SIGNALS:
        for s in ALL_SCHEMES:
            sig, g = run(s, n, seconds)
            t5[s][n] = tracking_rmse(sig)
            rec("table5", n, None, s, "rmse", t5[s][n], "um", PAPER_RMSE.get(s, {}).get(n))
            if n == "A":
                rec("performance", n, None, s, "us_per_sample", g.us_per_sample, "us", None)
            runs[(s, n)] = sig
    noise = sensor_noise_um()
    for n in SIGNALS:
        rec("table5", n, None, "sensor_noise", "rmse_floor", noise, "um", None)
        v = {s: t5[s][n] for s in SCHEMES}
        for a, b in (("hinf", "inverse"), ("inverse", "pid_preisach"), ("pid_preisach", "hinf_preisach")):
            f_ours, f_paper = v[a] / v[b], PAPER_RMSE[a][n] / PAPER_RMSE[b][n]
            rec("table5", n, None, f"{a}/{b}", "rmse_factor", f_ours, "-", f_paper)
            orderings.append({"name": f"signal {n}: {SCHEME_NAMES[b]} < {SCHEME_NAMES[a]} (paper factor {f_paper:.2f})",
                              "holds": v[b] < v[a], "values": {a: v[a], b: v[b], "factor": f_ours}})
        imp = 100.0 * (1.0 - v["hinf_preisach"] / v["pid_preisach"])
        rec("table5", n, None, "hinf_preisach", "improvement_over_pid_preisach", imp, "%",
            100.0 * (1.0 - PAPER_RMSE["hinf_preisach"][n] / PAPER_RMSE["pid_preisach"][n]))
        orderings.append({"name": f"signal {n}: the parallel reading of Fig. 12 beats the series one",
                          "holds": t5["hinf_preisach"][n] < t5["hinf_preisach_series"][n],
                          "values": {"parallel": t5["hinf_preisach"][n], "series": t5["hinf_preisach_series"][n]}})
    return {"records": records_, "orderings": orderings, "wall_s": time.perf_counter() - t_all, "quick": bool(quick),
            "_runs": runs, "_t5": t5, "_constraints": c, "_pi": pi, "_seconds": seconds}


# --- reports ------------------------------------------------------------------------------------------
def format_markdown(res: dict) -> str:
    L = ["# piezo-bench seed002: seed 002 on the simulated P-752", "",
         f"Stage `config/stage_seed002_p752.yaml`, {FS:g} Hz, nominal model `config/{MODEL}` (sidecars "
         f"{', '.join(sidecar_names(MODEL))}); test signals A and B are surrogates (tools/seed002_model.py), "
         f"references {REF_RANGE[0]:g}–{REF_RANGE[1]:g} µm, {res['_seconds']:g} s each, RMSE after {SETTLE_S:g} s; "
         f"{'quick' if res['quick'] else 'full'} run, {res['wall_s']:.1f} s.", "",
         "Table 5 and Figs. 17–19 (RMSE, µm; paper in brackets):", "",
         "| scheme | A | B |", "|---|---|---|"]
    for s in ALL_SCHEMES:
        cells = [f"{res['_t5'][s][n]:.4f}" + (f" ({PAPER_RMSE[s][n]})" if s in PAPER_RMSE else "") for n in SIGNALS]
        L.append(f"| {SCHEME_NAMES[s]} | " + " | ".join(cells) + " |")
    L += [""] + record_table(res["records"], lambda r: r["table"] == "table5" and r["metric"] == "rmse")
    L += ["", "Orderings:", ""] + ordering_lines(res["orderings"])
    return "\n".join(L) + "\n"


def plot(res: dict, out: Path) -> list[str]:
    import matplotlib       # lazy: matplotlib (only for the figures)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    d = res["_runs"]["design"]
    f = np.geomspace(0.1, 1e5, 1500)
    Lf = synthesis.loop_functions(d, f)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    db = synthesis.db
    axes[0].semilogx(f, db(Lf["So"]), label="S_o")
    axes[0].semilogx(f, db(Lf["T"] - 1.0), label="S_o G K1 - 1")
    axes[0].semilogx(f, -db(Lf["We"]), "k--", label="1/W_e")
    axes[0].set_title("Fig. 15a: S_o and the tracking error against 1/W_e")
    axes[1].semilogx(f, db(Lf["K2So"]), label="K2 S_o")
    axes[1].semilogx(f, db(Lf["SiK1"]), ":", label="S_i K1")
    axes[1].semilogx(f, -db(Lf["Wu"]), "k--", label="1/W_u")
    axes[1].set_title("Fig. 15b: K2 S_o against 1/W_u")
    axes[2].semilogx(f, db(Lf["T"]), label="T_o = S_o G K1")
    axes[2].set_title(f"Fig. 16: complementary sensitivity (γ = {d['gamma']:.4f})")
    for ax in axes:
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("dB")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "seed002_bode.png", dpi=110)
    plt.close(fig)
    names.append("seed002_bode.png")
    fig, axes = plt.subplots(len(SIGNALS), 2, figsize=(12, 7))
    for i, n in enumerate(SIGNALS):
        ref = res["_runs"][("hinf", n)]["reference"]
        t = np.arange(ref.size) / FS
        axes[i, 0].plot(t, ref, "k--", lw=0.8, label="reference")
        for s in ALL_SCHEMES:
            sig = res["_runs"][(s, n)]
            axes[i, 0].plot(t, sig["displacement"], lw=0.7, label=SCHEME_NAMES[s])
            axes[i, 1].plot(t, sig["displacement"] - ref, lw=0.6, label=SCHEME_NAMES[s])
        axes[i, 0].set_title(f"signal {n}: tracking (Figs. 17-19)")
        axes[i, 1].set_title(f"signal {n}: error")
        axes[i, 1].set_ylim(-0.4, 0.4)
        for ax in axes[i]:
            ax.set_xlabel("time (s)")
            ax.set_ylabel("µm")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "seed002_tracking.png", dpi=110)
    plt.close(fig)
    names.append("seed002_tracking.png")
    return names


def add_arguments(ap):
    ap.add_argument("--out", help="write DIR/seed002.json, seed002.md and the figures")
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_S:g} s of each signal, no swarm re-run")
    ap.add_argument("--write-model", metavar="MODEL.yaml",
                    help=f"only write the nominal model config/{MODEL} is, and its sidecars (tools/seed002_model.py; "
                         f"Table 1's swarm, {TABLE1_PSO['n_particles']} x {TABLE1_PSO['iterations']}: minutes)")


def _write_model(path) -> str:
    return write_nominal_model(path, identify())


def main(a) -> int:
    return bench_main("seed002", a, run_bench, format_markdown, plot, write_model=_write_model)


__all__ = ["ALL_SCHEMES", "PAPER_RMSE", "SCHEMES", "SIGNALS", "run", "run_bench", "tracking_rmse"]
