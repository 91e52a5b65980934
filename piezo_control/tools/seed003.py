"""piezo-bench seed003: seed 003's Tables 1–2 and Fig. 5 on the simulated P-AS (offline engine).

What runs (the graph's cores, ``GraphCores``, as ``piezo-launch config/seed003_<scheme>.yaml`` runs them):

* the stage ``config/stage_seed003.yaml`` (the printed Hammerstein model, 0.3 µm-equivalent per volt,
  with what the paper's model does not have: an electrostrictive part, creep and sensor noise) at 10 kHz,
  and its nominal model ``config/model_seed003.yaml`` (identified from it: ``seed003_model``);
* three schemes: ``compensator`` (the exact inverse Bouc–Wen alone, the feed-forward), ``mrac`` and ``hac``
  (``core/laws/adaptive_control.py``, before the inverse: ``combine: series``, Eq. 5), one reference model
  for both (the nominal dynamics G_0, Theorem 1);
* Table 1 (``seed003_model.table1``: the Bouc–Wen alone against the Hammerstein model on 90 V sines);
  with ``--quick`` of the shipped nominal model, else of a model identified again from the stage (and
  its distance to the shipped one is reported);
* Table 2: sines and triangles of 0–36 µm (amplitude 18 µm) at 1, 10, 20, 50 Hz, MAXAE and MAE (Eqs.
  31–32) over the last period of a run of ``max(RUN_MIN_S, PERIODS / f)``; the orderings HAC < MRAC <
  compensator in each of the 16 (trajectory, frequency, metric) pairs, and the 50 Hz sine's MAE
  improvements, which the paper's text (66.5 % / 12.5 %) and its Table 2 (74.6 % / 27.3 %) give
  differently: we compare with the table's;
* Fig. 5: a step 0 -> 18 µm at 0.5 s: rise time (10–90 %), overshoot, 2 % settling time and the
  steady-state error (mean |e| over the last ``SS_S`` s);
* the adaptive parameters Φ over time (the 10 Hz sine) in a figure, and their drift: ``DRIFT_S`` s of a
  10 Hz sine, then the reference changes to 50 Hz (``drift_then_change``): MRAC's Φ wanders along what the
  sine does not excite, in steps where the sine passes near zero and its static normalisation 1 + ξᵀξ
  leaves the gain large (to its projection bound); HAC's does not, because Eq. 20's m remembers the
  signals' size (without the dead zone it does not drift either: ‖Φ‖ 0.022 against 0.019, measured),
  and the change of reference shows what the drift costs.

Where the paper cannot be reached, and why (the README's seed-003 section): with G_m = G_0 and Eq. 10's
unit gain on y_r, the closed loop's high-frequency gain is the plant's; the adaptive laws make y follow
y_m = G_0 y_r, whose own lag against y_r, ``A |1 - G_0(j 2 pi f)|``, is the floor of every scheme's error
(reported per frequency as ``lag_floor``).

``--out DIR`` writes ``seed003.json`` (records, orderings, wall_s), ``seed003.md`` and the PNG figures,
all or nothing.  ``--write-model FILE`` writes the nominal model instead.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from piezo_control.core.cores import reference_model_of
from piezo_control.core.engine import TOPICS, GraphCores
from piezo_control.core.laws import adaptive_control
from piezo_control.core.modelfile import load_model, load_spec, resolve_config_path
from piezo_control.core.models.bouc_wen import BoucWenParams
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.scenario import load_scenario
from piezo_control.tools.bench_records import bench_main, ordering_lines, record, record_table
from piezo_control.tools.seed003_model import PAPER_TABLE1, TABLE1_FREQS, identify, nominal_model, table1

FS = 10000.0
MODEL = "model_seed003.yaml"
SCHEMES = ("compensator", "mrac", "hac")
#: the same two laws with a lightly damped reference model (the only one of Eq. 10's family with less lag
#: than G_0 at 10-50 Hz: the same natural frequency, damping LIGHT_DAMPING): what the paper's figures at
#: 10-50 Hz would take, and what it costs on the step
LIGHT_DAMPING = 0.2
LIGHT = ("mrac_light", "hac_light")
ALL_SCHEMES = SCHEMES + LIGHT
SCHEME_NAMES = {"compensator": "compensator (inverse Bouc-Wen)", "mrac": "MRAC + inverse", "hac": "HAC + inverse",
                "mrac_light": f"MRAC, G_m damping {LIGHT_DAMPING:g}", "hac_light": f"HAC, G_m damping {LIGHT_DAMPING:g}"}
TRAJECTORIES = ("sine", "triangle")
FREQS = (1.0, 10.0, 20.0, 50.0)
AMPLITUDE = 18.0           # µm: 36 µm peak to peak
PERIODS, RUN_MIN_S = 3, 0.5
STEP_AT_S, STEP_RUN_S, SS_S = 0.5, 0.6, 0.05
DRIFT_S = 4.0              # s of a 10 Hz sine before the reference changes (drift_then_change)
#: seed 003 Table 2: (MAXAE, MAE) µm
PAPER_TABLE2 = {
    "sine": {"compensator": {1.0: (0.9522, 0.4930), 10.0: (0.8934, 0.4968), 20.0: (1.1772, 0.5604), 50.0: (1.6635, 0.8371)},
             "mrac": {1.0: (0.2976, 0.0523), 10.0: (0.3078, 0.1400), 20.0: (0.3949, 0.1336), 50.0: (0.8603, 0.2919)},
             "hac": {1.0: (0.1748, 0.0357), 10.0: (0.1509, 0.0803), 20.0: (0.2607, 0.1318), 50.0: (0.4150, 0.2122)}},
    "triangle": {"compensator": {1.0: (0.7741, 0.2678), 10.0: (1.1250, 0.5689), 20.0: (1.3742, 0.7145), 50.0: (1.9488, 0.9441)},
                 "mrac": {1.0: (0.1603, 0.0141), 10.0: (0.3862, 0.1129), 20.0: (0.6140, 0.2792), 50.0: (0.9414, 0.3617)},
                 "hac": {1.0: (0.0659, 0.0088), 10.0: (0.1707, 0.0939), 20.0: (0.3488, 0.2250), 50.0: (0.4296, 0.3165)}}}
#: the 50 Hz sine's MAE improvement of HAC over the compensator and over MRAC, from Table 2 (%)
PAPER_IMPROVEMENT = {"compensator": 74.6, "mrac": 27.3}
PAPER_IMPROVEMENT_TEXT = {"compensator": 66.5, "mrac": 12.5}


def scheme_config(scheme: str) -> Path:
    return resolve_config_path(f"seed003_{scheme}.yaml")


def run(scheme: str, traj: dict, seconds: float, extra=(), trace_phi: bool = False):
    """One run through the graph's cores: (signals dict, GraphCores, Φ every 10th sample or None); a
    ``*_light`` scheme is its law with ``feedback.mrc_reference_damping`` = LIGHT_DAMPING."""
    if scheme in LIGHT:
        scheme, extra = scheme[:-len("_light")], [f"feedback.mrc_reference_damping:={LIGHT_DAMPING}", *extra]
    ov = [f"trajectory.{k}:={v}" for k, v in traj.items()]
    if "frequency" in traj:
        ov.append(f"feedforward.trajectory_frequency:={traj['frequency']}")
    ov += [f"feedforward.trajectory_shape:={traj['shape']}", f"piezo_launch.duration_s:={seconds}", *extra]
    sc = load_scenario([scheme_config(scheme)], ov)
    g = GraphCores(sc)
    phi = []
    t0 = time.perf_counter()
    rows = np.empty((sc.n_samples, len(TOPICS)))
    ctl = g.fb.controller
    for k in range(sc.n_samples):
        rows[k] = g.step()
        if trace_phi and k % 10 == 0:
            phi.append(ctl.phi.copy())
    g.us_per_sample = 1e6 * (time.perf_counter() - t0) / sc.n_samples
    return {k: rows[:, i] for i, k in enumerate(TOPICS)}, g, (np.array(phi) if trace_phi else None)


def drift_then_change(scheme: str, before_s: float = DRIFT_S, after_s: float = 0.1) -> dict:
    """A 10 Hz sine for ``before_s`` seconds, then the trajectory changes to a 50 Hz sine (run time, as
    ``ros2 param set`` would): ||Φ|| before the change, and MAXAE / MAE over the first ``after_s`` seconds
    after it — what a law's parameter drift on a poorly exciting reference costs when the reference changes."""
    sc = load_scenario([scheme_config(scheme)], [f"piezo_launch.duration_s:={before_s + after_s}",
                                                  f"trajectory.amplitude:={AMPLITUDE}", "trajectory.offset:=0.0",
                                                  "trajectory.frequency:=10.0"])
    g = GraphCores(sc)
    n0 = int(round(before_s * FS))
    for _ in range(n0):
        g.step()
    phi = float(np.linalg.norm(getattr(g.fb.controller, "phi", np.zeros(1))))
    g.set_param("trajectory", "frequency", 50.0)
    rows = np.array([g.step() for _ in range(int(round(after_s * FS)))])
    mx, mae = errors(rows[:, 0], rows[:, TOPICS.index("displacement")])
    return {"phi_norm": phi, "maxae": mx, "mae": mae}


def errors(r, d) -> tuple[float, float]:
    """(MAXAE, MAE) of Eqs. 31–32 (the maximum of |e|: Eq. 31 prints max(y - y_m), whose sign would hide
    errors below the reference)."""
    e = np.abs(np.asarray(d, dtype=float) - np.asarray(r, dtype=float))
    return float(e.max()), float(e.mean())


def run_seconds(f: float) -> float:
    return max(RUN_MIN_S, PERIODS / f)


def lag_floor(f: float, model: str = MODEL, damping: float = 0.0) -> float:
    """A |1 - G_m(e^{j 2 pi f T})|: the amplitude of y_m - y_r for a sine of amplitude A, G_m the adaptive
    schemes' reference model as they run it (``cores.reference_model_of``, ZOH at FS: the continuous G_0's
    lag plus the hold's half sample; a sample of the reading's own delay is the plant's as well)."""
    num, den = reference_model_of(load_spec(model), damping)
    Ad, Bd, C = adaptive_control.reference_model(num, den, FS)
    z = np.exp(1j * 2 * np.pi * f / FS)
    h = complex(C @ np.linalg.solve(z * np.eye(Ad.shape[0]) - Ad, Bd))
    return float(AMPLITUDE * abs(1.0 - h))


def step_metrics(t, r, d, at: float = STEP_AT_S) -> dict:
    """Rise time (10–90 %), overshoot (%), 2 % settling time (ms, after the step) and the steady-state error
    (µm, mean |e| over the last SS_S s) of a step to r's final value."""
    k0 = int(round(at * FS))
    top = float(r[-1])
    y = np.asarray(d[k0:], dtype=float)
    tt = np.asarray(t[k0:], dtype=float) - at
    i10 = int(np.argmax(y >= 0.1 * top))
    i90 = int(np.argmax(y >= 0.9 * top))
    outside = np.nonzero(np.abs(y - top) > 0.02 * top)[0]
    settle = tt[outside[-1] + 1] if outside.size and outside[-1] + 1 < y.size else (np.nan if outside.size else 0.0)
    return {"rise_ms": 1e3 * float(tt[i90] - tt[i10]), "overshoot_pct": 100.0 * float(y.max() - top) / top,
            "settling_ms": 1e3 * float(settle), "steady_state_error_um": float(np.mean(np.abs(y[-int(SS_S * FS):] - top)))}


def shipped_hammerstein(model: str = MODEL) -> dict:
    """The nominal model file's Bouc–Wen and dynamics in ``seed003_model.table1``'s form."""
    m = load_model(model)
    bw = next(b for b in m["blocks"] if b["type"] == "bouc_wen")
    lin = next(b for b in m["blocks"] if b["type"] == "linear")
    num, den = lin["num"], lin["den"]
    wn = float(np.sqrt(den[2] / den[0]))
    return {"bouc_wen": BoucWenParams(*(float(bw[k]) for k in ("d", "a", "b", "c"))),
            "linear": SecondOrder(gain=float(num[-1] / den[2]), natural_freq_rad_s=wn,
                                  damping=float(den[1] / (2 * wn * den[0])))}


def run_bench(quick: bool = False) -> dict:
    t_all = time.perf_counter()
    records, orderings, runs = [], [], {}

    def rec(*fields):
        records.append(record(*fields))

    # --- Table 1 ---------------------------------------------------------------------------------------
    if quick:
        model, source = shipped_hammerstein(), f"the shipped {MODEL}"
    else:
        ident = identify()
        model, source = ident, "identified again from the stage"
        ship = shipped_hammerstein()
        rel = max(abs(getattr(ident["bouc_wen"], k) - getattr(ship["bouc_wen"], k)) / abs(getattr(ship["bouc_wen"], k))
                  for k in ("d", "a", "b", "c"))
        rec("table1", "sine", None, "hammerstein", "fit_s", ident["fit_s"], "s", None)
        rec("table1", "sine", None, "hammerstein", "max_rel_diff_to_shipped_bouc_wen", rel, "-", None)
    t1 = table1(model)
    for s, rows in t1.items():
        for f, (mx, mae) in rows.items():
            rec("table1", "sine", f, s, "maxae", mx, "um", PAPER_TABLE1[s][f][0])
            rec("table1", "sine", f, s, "mae", mae, "um", PAPER_TABLE1[s][f][1])
    ratio = {f: t1["bouc_wen"][f][1] / t1["hammerstein"][f][1] for f in TABLE1_FREQS}
    orderings.append({"name": "Table 1: the Hammerstein model beats the Bouc-Wen alone (MAE) at every frequency, "
                              "by a factor growing with frequency", "holds": all(r > 1 for r in ratio.values())
                      and all(ratio[a] < ratio[b] for a, b in zip(TABLE1_FREQS, TABLE1_FREQS[1:])),
                      "values": {f"{f:g} Hz": v for f, v in ratio.items()}})
    # --- Table 2 ---------------------------------------------------------------------------------------
    t2 = {tr: {s: {} for s in ALL_SCHEMES} for tr in TRAJECTORIES}
    for tr in TRAJECTORIES:
        for f in FREQS:
            traj = {"shape": tr, "amplitude": AMPLITUDE, "offset": 0.0, "frequency": f}
            for s in ALL_SCHEMES:
                trace = s != "compensator" and tr == "sine" and f == 10.0
                sig, g, phi = run(s, traj, run_seconds(f), trace_phi=trace)
                k = int(round(FS / f))
                mx, mae = errors(sig["reference"][-k:], sig["displacement"][-k:])
                t2[tr][s][f] = (mx, mae)
                paper = PAPER_TABLE2[tr][s.replace("_light", "")][f]
                rec("table2", tr, f, s, "maxae", mx, "um", paper[0])
                rec("table2", tr, f, s, "mae", mae, "um", paper[1])
                if tr == "sine" and f == FREQS[0]:
                    rec("performance", tr, f, s, "us_per_sample", g.us_per_sample, "us", None)
                if trace:
                    runs[("phi", s)] = phi
                if tr == "sine" and f == 10.0:
                    runs[(s, f)] = sig
            if tr == "sine":
                rec("table2", tr, f, "reference_model", "lag_floor", lag_floor(f), "um", None)
                rec("table2", tr, f, "reference_model_light", "lag_floor", lag_floor(f, damping=LIGHT_DAMPING), "um",
                    None)
    for tag, (hac, mrac) in (("", ("hac", "mrac")), (f" (G_m damping {LIGHT_DAMPING:g})", LIGHT[::-1])):
        pairs = []
        for tr in TRAJECTORIES:
            for f in FREQS:
                for i, metric in enumerate(("maxae", "mae")):
                    v = {s: t2[tr][s][f][i] for s in ("compensator", mrac, hac)}
                    pairs.append(v[hac] < v[mrac] < v["compensator"])
                    if not tag:
                        orderings.append({"name": f"Table 2, {tr} {f:g} Hz, {metric.upper()}: HAC < MRAC < "
                                                  "compensator", "holds": pairs[-1], "values": v})
        orderings.append({"name": f"Table 2{tag}: HAC < MRAC < compensator in all 16 pairs", "holds": all(pairs),
                          "values": {"pairs holding": float(sum(pairs)), "pairs": float(len(pairs))}})
        for base in ("compensator", mrac):
            imp = 100.0 * (1.0 - t2["sine"][hac][50.0][1] / t2["sine"][base][50.0][1])
            rec("table2", "sine", 50.0, hac, f"mae_improvement_over_{base.replace('_light', '')}", imp, "%",
                PAPER_IMPROVEMENT[base.replace("_light", "")])
    # --- Fig. 5 ---------------------------------------------------------------------------------------
    step = {"shape": "step", "amplitude": AMPLITUDE / 2, "offset": 0.0, "step_time_s": STEP_AT_S}
    fig5 = {}
    for s in ALL_SCHEMES:
        sig, _, _ = run(s, step, STEP_RUN_S)
        t = np.arange(len(sig["reference"])) / FS
        m = step_metrics(t, sig["reference"], sig["displacement"])
        fig5[s] = m
        for k, v in m.items():
            rec("fig5", "step", None, s, k, v, k.rsplit("_", 1)[-1].replace("pct", "%"), None)
        runs[("step", s)] = sig
    orderings.append({"name": "Fig. 5: the adaptive schemes remove the compensator's steady-state error (HAC and "
                              "MRAC below a fifth of it)",
                      "holds": all(fig5[s]["steady_state_error_um"] < 0.2 * fig5["compensator"]["steady_state_error_um"]
                                   for s in ("hac", "mrac")),
                      "values": {s: fig5[s]["steady_state_error_um"] for s in SCHEMES}})
    orderings.append({"name": "Fig. 5: HAC settles fastest (2 % band)",
                      "holds": fig5["hac"]["settling_ms"] < min(fig5["mrac"]["settling_ms"],
                                                                 fig5["compensator"]["settling_ms"]),
                      "values": {s: fig5[s]["settling_ms"] for s in SCHEMES}})
    # --- parameter drift, and what it costs when the reference changes ------------------------------------
    drift = {s: drift_then_change(s) for s in SCHEMES}
    for s, m in drift.items():
        if s != "compensator":
            rec("drift", "sine", 10.0, s, f"phi_norm_after_{DRIFT_S:g}s", m["phi_norm"], "-", None)
        rec("drift", "sine", 50.0, s, "maxae_first_0.1s_after_change", m["maxae"], "um", None)
        rec("drift", "sine", 50.0, s, "mae_first_0.1s_after_change", m["mae"], "um", None)
    orderings.append({"name": f"no parameter drift in HAC (Eq. 20's dynamic normalisation): its ‖Φ‖ after {DRIFT_S:g} s of a "
                              "10 Hz sine below a tenth of MRAC's", "holds": drift["hac"]["phi_norm"] <
                      0.1 * drift["mrac"]["phi_norm"], "values": {s: drift[s]["phi_norm"] for s in ("hac", "mrac")}})
    orderings.append({"name": "after the reference changes to 50 Hz: HAC < compensator < MRAC (MAXAE over the first "
                              "0.1 s: MRAC's drifted Phi costs more than no feedback)",
                      "holds": drift["hac"]["maxae"] < drift["compensator"]["maxae"] < drift["mrac"]["maxae"],
                      "values": {s: drift[s]["maxae"] for s in SCHEMES}})
    return {"records": records, "orderings": orderings, "wall_s": time.perf_counter() - t_all, "quick": bool(quick),
            "_runs": runs, "_t1": t1, "_t2": t2, "_fig5": fig5, "_drift": drift, "_table1_source": source}


# --- reports ------------------------------------------------------------------------------------------
def format_markdown(res: dict) -> str:
    L = ["# piezo-bench seed003: seed 003 on the simulated P-AS", "",
         f"Stage `config/stage_seed003.yaml`, {FS:g} Hz, nominal model `config/{MODEL}`; "
         f"{'quick' if res['quick'] else 'full'} run, {res['wall_s']:.1f} s.", "",
         f"Table 1 (90 V sines; MAXAE / MAE, µm; {res['_table1_source']}):", "",
         "| f (Hz) | Bouc-Wen | paper | Hammerstein | paper |", "|---|---|---|---|---|"]
    for f in TABLE1_FREQS:
        a, b = res["_t1"]["bouc_wen"][f], res["_t1"]["hammerstein"][f]
        L.append(f"| {f:g} | {a[0]:.4f}/{a[1]:.4f} | {PAPER_TABLE1['bouc_wen'][f][0]}/{PAPER_TABLE1['bouc_wen'][f][1]} | "
                 f"{b[0]:.4f}/{b[1]:.4f} | {PAPER_TABLE1['hammerstein'][f][0]}/{PAPER_TABLE1['hammerstein'][f][1]} |")
    L += ["", "Table 2 (0–36 µm; MAXAE / MAE over the last period, µm; paper in brackets):", "",
          "| trajectory | f (Hz) | " + " | ".join(SCHEME_NAMES[s] for s in ALL_SCHEMES) + " |",
          "|---|---|" + "---|" * len(ALL_SCHEMES)]
    for tr in TRAJECTORIES:
        for f in FREQS:
            cells = []
            for s in ALL_SCHEMES:
                p = PAPER_TABLE2[tr][s.replace("_light", "")][f]
                cells.append(f"{res['_t2'][tr][s][f][0]:.4f}/{res['_t2'][tr][s][f][1]:.4f}"
                             + (f" ({p[0]}/{p[1]})" if s in SCHEMES else ""))
            L.append(f"| {tr} | {f:g} | " + " | ".join(cells) + " |")
    L += ["", "Fig. 5 (step 0 -> 18 µm at 0.5 s):", "",
          "| scheme | rise (ms) | overshoot (%) | 2 % settling (ms) | steady-state error (µm) |", "|---|---|---|---|---|"]
    for s in ALL_SCHEMES:
        m = res["_fig5"][s]
        L.append(f"| {SCHEME_NAMES[s]} | {m['rise_ms']:.3g} | {m['overshoot_pct']:.3g} | {m['settling_ms']:.3g} | "
                 f"{m['steady_state_error_um']:.3g} |")
    L += ["", f"Parameter drift: {DRIFT_S:g} s of a 10 Hz sine, then the reference changes to 50 Hz:", "",
          "| scheme | ‖Φ‖ before the change | MAXAE / MAE over the first 0.1 s after it (µm) |", "|---|---|---|"]
    for s in SCHEMES:
        m = res["_drift"][s]
        L.append(f"| {SCHEME_NAMES[s]} | {'—' if s == 'compensator' else format(m['phi_norm'], '.3g')} | "
                 f"{m['maxae']:.4f}/{m['mae']:.4f} |")
    L += [""] + record_table(res["records"], lambda r: r["table"] in ("table1", "table2", "fig5", "drift") and r["metric"]
                             not in ("fit_s", "max_rel_diff_to_shipped_bouc_wen", "lag_floor")
                             and not r["metric"].startswith("mae_impr"))
    L += ["", f"The paper's text gives the 50 Hz sine's improvements as {PAPER_IMPROVEMENT_TEXT['compensator']} % and "
              f"{PAPER_IMPROVEMENT_TEXT['mrac']} %; its Table 2 gives {PAPER_IMPROVEMENT['compensator']} % and "
              f"{PAPER_IMPROVEMENT['mrac']} % (compared above).", "", "Orderings:", ""] + ordering_lines(res["orderings"])
    return "\n".join(L) + "\n"


def plot(res: dict, out: Path) -> list[str]:
    import matplotlib       # lazy: matplotlib (only for the figures)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    runs = res["_runs"]
    # Fig. 5
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for s in ALL_SCHEMES:
        sig = runs[("step", s)]
        t = np.arange(len(sig["reference"])) / FS
        w = t >= STEP_AT_S - 0.002
        axes[0].plot(1e3 * (t[w] - STEP_AT_S), sig["displacement"][w], lw=0.9, label=SCHEME_NAMES[s])
        axes[1].plot(1e3 * (t[w] - STEP_AT_S), sig["displacement"][w] - sig["reference"][w], lw=0.9)
    axes[0].plot(1e3 * (t[w] - STEP_AT_S), runs[("step", "hac")]["reference"][w], "k--", lw=0.8, label="reference")
    axes[0].set_ylabel("displacement (µm)")
    axes[0].set_title("seed 003 Fig. 5: step 0 -> 18 µm at 0.5 s")
    axes[0].legend(fontsize=7)
    axes[1].set_ylabel("error (µm)")
    axes[1].set_xlabel("time after the step (ms)")
    axes[1].set_ylim(-2, 2)
    fig.tight_layout()
    fig.savefig(out / "seed003_fig5_step.png", dpi=110)
    plt.close(fig)
    names.append("seed003_fig5_step.png")
    # Table 2 against the paper
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, tr in zip(axes, TRAJECTORIES):
        for s, mk in zip(SCHEMES, ("o", "s", "^")):
            ax.plot(FREQS, [res["_t2"][tr][s][f][1] for f in FREQS], "-" + mk, label=f"{SCHEME_NAMES[s]} (ours)")
            ax.plot(FREQS, [PAPER_TABLE2[tr][s][f][1] for f in FREQS], ":" + mk, color=ax.lines[-1].get_color(),
                    label=f"{s} (paper)")
        for s in LIGHT:
            ax.plot(FREQS, [res["_t2"][tr][s][f][1] for f in FREQS], "-x", lw=0.8, label=f"{SCHEME_NAMES[s]} (ours)")
        ax.plot(FREQS, [2 / np.pi * lag_floor(f) for f in FREQS], "k--", lw=0.8, label="G_0's lag (sine MAE)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("MAE (µm)")
        ax.set_title(f"Table 2, {tr}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "seed003_table2.png", dpi=110)
    plt.close(fig)
    names.append("seed003_table2.png")
    # Φ over time and the 10 Hz tracking
    fig, axes = plt.subplots(3, 1, figsize=(8, 8))
    for ax, s in zip(axes[:2], ("hac", "mrac")):
        phi = runs[("phi", s)]
        tp = np.arange(phi.shape[0]) * 10 / FS
        for i, lab in enumerate(("Φ1,1", "Φ1,2", "Φ2,1", "Φ2,2", "Φ3")):
            ax.plot(tp, phi[:, i], lw=0.9, label=lab)
        ax.set_title(f"{SCHEME_NAMES[s]}: adaptive parameters, 10 Hz sine")
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=7, ncol=5)
    sig = runs[("hac", 10.0)]
    t = np.arange(len(sig["reference"])) / FS
    for s in ALL_SCHEMES:
        axes[2].plot(t, runs[(s, 10.0)]["displacement"] - sig["reference"], lw=0.7, label=SCHEME_NAMES[s])
    axes[2].set_title("tracking error, 10 Hz sine")
    axes[2].set_xlabel("time (s)")
    axes[2].set_ylabel("error (µm)")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "seed003_phi.png", dpi=110)
    plt.close(fig)
    names.append("seed003_phi.png")
    return names


def add_arguments(ap):
    ap.add_argument("--out", help="write DIR/seed003.json, seed003.md and the figures")
    ap.add_argument("--quick", action="store_true", help="Table 1 of the shipped model (no identification)")
    ap.add_argument("--write-model", metavar="MODEL.yaml",
                    help=f"only write the nominal model config/{MODEL} is (tools/seed003_model.py)")


def _nominal_model():
    model, m = nominal_model()
    return model, (f"Bouc-Wen rmse {m['bouc_wen_report']['rmse']:.4g} um, dynamics "
                   f"{m['linear_report']['natural_freq_hz']:.1f} Hz, damping {m['linear'].damping:.4f}")


def main(a) -> int:
    return bench_main("seed003", a, run_bench, format_markdown, plot, _nominal_model)


__all__ = ["ALL_SCHEMES", "FREQS", "LIGHT", "LIGHT_DAMPING", "PAPER_TABLE2", "SCHEMES", "errors", "lag_floor", "run", "run_bench", "step_metrics"]
