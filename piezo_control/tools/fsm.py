"""piezo-bench fsm: the CubeSpec fine steering mirror benchmark (issue 16) under its own rules.

Data: M. Floren et al., "Data-driven state-space identification and nonlinearity assessment of the
CubeSpec Fine Steering Mirror", ISMA-USD 2024, pp. 2042-2052; github.com/merijnfloren/fsm-benchmark-data
(nonlinearbenchmark.org), CC BY 4.0, Copyright (c) 2025 Merijn Floren, KU Leuven.  The 100 mV and 300 mV
sets are copied unchanged into test/data/cubespec_fsm_piezo_mimo (its SOURCE.txt).

The rules: models are fitted on the train sets only; each test record's first 100 samples may
initialise the state and are left out of the RMSE (our models start from one period of the known periodic
input instead and use no measured y); the figure is ``core.metrics.benchmark_rmse`` in µm.  Every figure
is printed beside the published ones (the README of the benchmark's baseline_results):

* BLA (28th order) per level: 0.1142 / 0.2161 / 0.2277 µm at 100 / 200 / 300 mV; one BLA on all levels
  (100, 200 and 300 mV): 0.2523 / 0.1790 / 0.6575; the NL-LFR (all levels): 0.0866 / 0.1309 / 0.1686;
  a linear model trained at 100 mV, at 300 mV: 1.319.

``fsm.json``: ``{"records": [{"model", "trained_on", "tested_on", "rmse_um", "nrmse", "baseline_bla_um",
"baseline_nllfr_um", "baseline"}...], "wall_s", ...}``; nrmse is the figure over the test outputs'
RMS (averaged over outputs); ``baseline`` names which published BLA ``baseline_bla_um`` is.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from piezo_control.core.models.mimo import PlayHysteresisBank
from piezo_control.tools.bench_records import bench_main, fmt
from piezo_control.tools.diagnose.mimo import diagnose_mimo, sine_loop
from piezo_control.tools.identification.mimo_fit import excited_lines_of, identify_mimo, load_pair, score
from piezo_control.tools.parallel import one_blas_thread_here

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "test" / "data" / "cubespec_fsm_piezo_mimo"
FS = 6400.0
LEVELS = ("100mV", "300mV")
ORDER = 28
BLA_PER_LEVEL = {"100mV": 0.1142, "300mV": 0.2277}
BLA_ALL_LEVELS = {"100mV": 0.2523, "300mV": 0.6575}
NLLFR = {"100mV": 0.0866, "300mV": 0.1686}
BLA_100_AT_300 = 1.319
GOAL = {"100mV": 0.1, "300mV": 0.2}
STRUCTURES = ("linear-mimo", "hysteresis+linear-mimo", "hysteresis-feedback+linear-mimo")
QUICK_ITERATIONS = {"hysteresis+linear-mimo": 1, "hysteresis-feedback+linear-mimo": 2}


def load_level(data_dir: Path, level: str, part: str):
    rec = load_pair(data_dir / f"u_{level}_{part}.npy", data_dir / f"y_{level}_{part}.npy", output_scale=1e6)
    rec.name = f"{level} {part}"
    return rec


def _rec(model, trained, tested, fig, yt, bla, nllfr, baseline):
    return {"model": model, "trained_on": trained, "tested_on": tested, "rmse_um": fig,
            "nrmse": fig / float(np.mean(np.sqrt(np.mean(yt ** 2, axis=(0, 2, 3))))),
            "baseline_bla_um": bla, "baseline_nllfr_um": nllfr, "baseline": baseline}


def run_bench(quick: bool = False, data_dir: Path = DEFAULT_DATA) -> dict:
    t0 = time.perf_counter()
    data_dir = Path(data_dir)
    with one_blas_thread_here():
        train = {lv: load_level(data_dir, lv, "train") for lv in LEVELS}
        test = {lv: load_level(data_dir, lv, "test") for lv in LEVELS}
        lines = excited_lines_of(list(train.values()))
        records, preds, models, fit_s = [], {}, {}, {}
        for lv in LEVELS:                                   # the 28th-order BLA per level
            fit = identify_mimo([train[lv]], "linear-mimo", ORDER, lines=lines)
            models[f"linear {lv}"] = fit.model
            s = score(fit.model, test[lv])
            records.append(_rec(f"linear-mimo n={ORDER}", lv, lv, s["rmse"], test[lv].y, BLA_PER_LEVEL[lv], NLLFR[lv],
                                "BLA per level"))
            if lv == "100mV":
                nominal = fit.model.blocks[-1]
                s3 = score(fit.model, test["300mV"])
                records.append(_rec(f"linear-mimo n={ORDER}", "100mV", "300mV", s3["rmse"], test["300mV"].y,
                                    BLA_100_AT_300, None, "BLA trained at 100 mV"))
                preds["linear 100mV on 300mV"] = s3["y_pred"]
        both = [train[lv] for lv in LEVELS]
        for st in STRUCTURES:
            fit = identify_mimo(both, st, ORDER, lines=lines, iterations=(QUICK_ITERATIONS if quick else {}).get(st), fs=FS)
            fit_s[st] = fit.report["fit_s"]
            models[st] = fit.model
            for lv in LEVELS:
                s = score(fit.model, test[lv])
                preds[f"{st} {lv}"] = s["y_pred"]
                records.append(_rec(f"{st} n={ORDER}", "100mV+300mV", lv, s["rmse"], test[lv].y, BLA_ALL_LEVELS[lv],
                                    NLLFR[lv], "BLA all levels (100, 200, 300 mV)"))
        diagnosis = {}
        for lv in LEVELS:          # the nominal: the linear model of the 100 mV records
            rep = diagnose_mimo([train[lv]], nominal, FS, heldout=[test[lv]], reference=[train["100mV"]])
            diagnosis[lv] = _diagnosis_summary(rep)
            if lv == "300mV":
                diag_bank = rep["_augmented"].blocks[0] if rep["finding"] and rep["finding"]["effect"] == "hysteresis" else None
    ham = {r["tested_on"]: r["rmse_um"] for r in records if r["model"].startswith("hysteresis+")}
    fb = {r["tested_on"]: r["rmse_um"] for r in records if r["model"].startswith("hysteresis-feedback")}
    lin_both = {r["tested_on"]: r["rmse_um"] for r in records if r["model"].startswith("linear")
                and r["trained_on"] == "100mV+300mV"}
    per_level = {r["tested_on"]: r["rmse_um"] for r in records if r["baseline"] == "BLA per level"}
    bank = models["hysteresis+linear-mimo"].blocks[0]
    fbm = models["hysteresis-feedback+linear-mimo"].blocks[0]
    checks = {
        "linear within 20 % of the per-level BLA": all(per_level[lv] <= 1.2 * BLA_PER_LEVEL[lv] for lv in LEVELS),
        "hysteresis-feedback below the all-levels BLA at both levels": all(fb[lv] < BLA_ALL_LEVELS[lv] for lv in LEVELS),
        "hysteresis-feedback at the goal (<= 0.1 / 0.2 um)": all(fb[lv] <= GOAL[lv] for lv in LEVELS),
        "hysteresis-feedback better than the linear model trained on both": all(fb[lv] < lin_both[lv] for lv in LEVELS),
        "hammerstein better than the linear model trained on both": all(ham[lv] < lin_both[lv] for lv in LEVELS),
        "diagnosis names actuator hysteresis at 300 mV": (diagnosis["300mV"]["effect"] == "hysteresis"),
        "diagnosis improves the 300 mV test RMSE in its band": diagnosis["300mV"]["inband_after_um"] is not None
        and diagnosis["300mV"]["inband_after_um"] < diagnosis["300mV"]["inband_before_um"],
        "diagnosis improves the 300 mV test RMSE over the full band": diagnosis["300mV"]["full_after_um"] is not None
        and diagnosis["300mV"]["full_after_um"] < diagnosis["300mV"]["full_before_um"],
    }
    return {"records": records, "checks": checks, "quick": bool(quick), "data": str(data_dir),
            "hysteresis": {"thresholds_V": bank.r.tolist(), "weights": bank.W.tolist()},
            "hysteresis_feedback": {"thresholds_V": fbm.r.tolist(), "weights": fbm.W.tolist()},
            "fit_s": fit_s,
            "diagnosis": diagnosis,
            "wall_s": time.perf_counter() - t0,
            "_test": test, "_preds": preds, "_bank": bank, "_diag_bank": diag_bank,
            "_fb_bank": PlayHysteresisBank(fbm.r, fbm.W)}


def _diagnosis_summary(rep: dict) -> dict:
    f = rep["finding"] or {}
    return {"verdict": rep["verdict"], "effect": f.get("effect"), "fit_band_hz": rep["fit_band_hz"],
            "inband_before_um": rep["nominal_heldout_rmse"], "inband_after_um": f.get("heldout_rmse_after"),
            "full_before_um": rep["nominal_heldout_rmse_full_band"], "full_after_um": f.get("heldout_rmse_full_band_after"),
            "hysteresis_beyond_gain": rep["detectability"]["hysteresis"]["improvement_over_gain"],
            "static_beyond_gain": rep["detectability"]["static_nonlinearity"]["improvement_over_gain"],
            "distortion_db_above_noise": rep["noise"][0]["distortion_db_above_noise"],
            "actuators": f.get("actuators"), "named_actuators": f.get("named_actuators"),
            "mode_shifts_percent": [m["shift_percent"] for m in rep["amplitude_dependence"][0]["modes"]],
            "amplitude_dependence": rep["amplitude_dependence"][0]["bands"]}


def format_markdown(res: dict) -> str:
    L = ["# CubeSpec fine steering mirror (nonlinearbenchmark.org), test RMSE", "",
         "Data: M. Floren et al., ISMA-USD 2024; github.com/merijnfloren/fsm-benchmark-data, CC BY 4.0, (c) 2025 "
         "Merijn Floren, KU Leuven.", "",
         "| model | trained on | tested on | ours (um) | NRMSE | published BLA (um) | which BLA | NL-LFR (um) |",
         "|---|---|---|---|---|---|---|---|"]
    for r in res["records"]:
        L.append(f"| {r['model']} | {r['trained_on']} | {r['tested_on']} | {fmt(r['rmse_um'])} | {fmt(r['nrmse'])} | "
                 f"{fmt(r['baseline_bla_um'])} | {r['baseline']} | {fmt(r['baseline_nllfr_um'])} |")
    L += ["", "| check | met |", "|---|---|"] + [f"| {k} | {'yes' if v else 'no'} |" for k, v in res["checks"].items()]
    h = res["hysteresis"]
    L += ["", "Identified play-operator weights per actuator (thresholds " +
          ", ".join(f"{r:.3g}" for r in h["thresholds_V"]) + " V):", ""]
    L += [f"- actuator {j + 1}: " + ", ".join(f"{w:+.4f}" for w in row) for j, row in enumerate(h["weights"])]
    h = res["hysteresis_feedback"]
    L += ["", "Identified stroke-feedback play weights per actuator (thresholds " +
          ", ".join(f"{r:.3g}" for r in h["thresholds_V"]) + " V; the first is a linear feedback):", ""]
    L += [f"- actuator {j + 1}: " + ", ".join(f"{w:+.4f}" for w in row) for j, row in enumerate(h["weights"])]
    L += ["", "Fit times: " + ", ".join(f"{k} {v:.1f} s" for k, v in res["fit_s"].items())]
    L += ["", "## Diagnosis (nominal: the linear model of the 100 mV records; held out: the test set)", "",
          "| records | named | test RMSE in its band, before -> after (um) | full band, before -> after (um) | "
          "hysteresis beyond a gain | static nonlinearity beyond a gain | non-excited lines over noise (dB) |",
          "|---|---|---|---|---|---|---|"]
    for lv, d in res["diagnosis"].items():
        L.append(f"| {lv} | {d['effect'] or 'nothing'} | {d['fit_band_hz'][1]:.0f} Hz: {fmt(d['inband_before_um'])} -> "
                 f"{fmt(d['inband_after_um'])} | {fmt(d['full_before_um'])} -> {fmt(d['full_after_um'])} | "
                 f"{100 * d['hysteresis_beyond_gain']:.1f} % | {100 * d['static_beyond_gain']:.1f} % | "
                 + ", ".join(f"{x:.1f}" for x in d["distortion_db_above_noise"]) + " |")
    L += [""] + [f"- {lv}: {d['verdict']}" for lv, d in res["diagnosis"].items()]
    L += ["", f"wall time {res['wall_s']:.1f} s{' (quick)' if res['quick'] else ''}", ""]
    return "\n".join(L)


def plot(res: dict, out: Path) -> list[str]:
    import matplotlib       # lazy: matplotlib (only for the figures)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    yt = res["_test"]["300mV"].y
    p_lin, p_ham = res["_preds"]["linear-mimo 300mV"], res["_preds"]["hysteresis+linear-mimo 300mV"]
    p_fb = res["_preds"]["hysteresis-feedback+linear-mimo 300mV"]
    t = np.arange(yt.shape[0]) / FS
    w = slice(1000, 1400)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t[w], yt[w, j, 0, 1], "k", lw=1.2, label="measured")
        ax.plot(t[w], p_lin[w, j, 0, 1], "--", lw=0.9, label="linear (100+300 mV)")
        ax.plot(t[w], p_ham[w, j, 0, 1], ":", lw=1.2, label="hysteresis+linear")
        ax.plot(t[w], p_fb[w, j, 0, 1], "-.", lw=1.0, label="hysteresis-feedback+linear")
        ax.set_ylabel(f"y{j + 1} (um)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title("CubeSpec FSM, 300 mV test record 1, period 2: measured and predicted")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "fsm_measured_vs_predicted.png", dpi=110)
    plt.close(fig)
    names.append("fsm_measured_vs_predicted.png")
    f = np.fft.rfftfreq(yt.shape[0], 1 / FS)
    spec = lambda x: np.sqrt(np.mean(np.abs(np.fft.rfft(x[:, :, :, -1], axis=0)) ** 2, axis=2))   # (F, ny)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for j, ax in enumerate(axes):
        ax.semilogy(f, spec(yt)[:, j], "k", lw=0.5, label="measured output")
        ax.semilogy(f, spec(yt - res["_preds"]["linear 100mV on 300mV"])[:, j], lw=0.5, label="error, linear (100 mV)")
        ax.semilogy(f, spec(yt - p_lin)[:, j], lw=0.5, label="error, linear (100+300 mV)")
        ax.semilogy(f, spec(yt - p_ham)[:, j], lw=0.5, label="error, hysteresis+linear")
        ax.semilogy(f, spec(yt - p_fb)[:, j], lw=0.5, label="error, hysteresis-feedback+linear")
        ax.set_ylabel(f"|Y{j + 1}| (um)")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7)
    axes[0].set_title("300 mV test set: error spectra per output (DFT of the last period, RMS over realisations)")
    axes[-1].set_xlabel("frequency (Hz)")
    fig.tight_layout()
    fig.savefig(out / "fsm_error_spectra.png", dpi=110)
    plt.close(fig)
    names.append("fsm_error_spectra.png")
    banks = [("Hammerstein (100+300 mV)", res["_bank"])]
    if res.get("_diag_bank") is not None:
        banks.append(("diagnosis (300 mV vs the 100 mV nominal)", res["_diag_bank"]))
    banks.append(("stroke feedback h(z) (x = z)", res["_fb_bank"]))
    nu = banks[0][1].nu
    fig, axes = plt.subplots(1, nu, figsize=(11, 3.8))
    for j, ax in enumerate(np.atleast_1d(axes)):
        for label, bank in banks:
            for amp in (0.4, 1.2):
                ax.plot(*sine_loop(bank, j, amp), label=f"{label}, {amp:g} V")
        ax.set_xlabel(f"u{j + 1} (V)")
        ax.set_ylabel("h(u) - u (V)")
        ax.set_title(f"actuator {j + 1}")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out / "fsm_hysteresis_loops.png", dpi=110)
    plt.close(fig)
    names.append("fsm_hysteresis_loops.png")
    return names


def add_arguments(ap):
    ap.add_argument("--out", help="write DIR/fsm.json, fsm.md and the figures")
    ap.add_argument("--quick", action="store_true",
                    help="one alternation of the Hammerstein fit (not three), two Levenberg-Marquardt steps of the "
                         "feedback model's (not 22)")
    ap.add_argument("--data", default=str(DEFAULT_DATA), metavar="DIR",
                    help="the benchmark's arrays {u,y}_{100,300}mV_{train,test}.npy (default: the copy in test/data)")


def main(a) -> int:
    return bench_main("fsm", a, lambda quick: run_bench(quick, Path(a.data)), format_markdown, plot)


__all__ = ["add_arguments", "format_markdown", "main", "plot", "run_bench"]
