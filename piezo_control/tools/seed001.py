"""piezo-bench seed001: seed 001's Tables 1-3 and Figs. 11-14 on the simulated stage (offline engine).

What runs, as a user would (nothing is copied from the simulated truth):

1. Identification data: ``config/stage_seed001.yaml`` driven at 5 kHz (the paper's identification
   rate) by the training input (Eq. 10) and the validation input (Eq. 11), as read in
   ``tools/identification/rate_dependent.py`` (the printed exponents slowed to a 4 s record).
2. ``piezo-identify --structure raio+dbpnn`` for m = 4, 7, 10, 13, 16 hidden units (Table 1: RMSE,
   Eq. 9, on the validation record, in command volts) and ``--structure mrpi`` (N1 = 10).  Model
   accuracy: Eq. 15's M_RE on the validation record, DBPNN (m = 10, the paper's) against MRPI.  Beside
   Table 1, ``eis_ambiguity`` on
   Eq. 10: the RMSE no function of the DBPNN's two inputs (p, g) goes below on that record
   (``eis_ambiguity_rmse``: samples of other passes at nearly the same (p, g) with different commands).
3. Tracking at 2 kHz (the paper's control rate) through the graph's cores (``run_scenario``): the
   dynamic sinusoid (``exp_chirp``, 0.2 -> 96.6 Hz over 4 s) with plain PID, MRPI hybrid and DBPNN
   hybrid (u = inverse(y_d) + PID), Table 2's gains converted from per sample (Ki x fs, Kd / fs), the
   measurement filter of Eq. 2 with α = 0.9.  Table 3's M_RE (Eq. 15 applied to the tracking error:
   max |y_d - d| over the reference's span) is taken after ``SETTLE_S``: the printed d_i starts
   mid-stroke (sin 0 + 1), a step from the stage's rest that no controller follows in one sample.
   Each structure is identified twice, from Eqs. 10/11 sampled at 5 kHz and at the loop's 2 kHz (m = 10,
   N1 = 10), and the loop runs the one whose prediction of Eq. 11 *at 2 kHz* has the lower RMSE (a
   choice on validation data at the rate the model will run, not on the tracking).  Eqs. 3 and 14 count Δp per sample; the models convert it when run at another rate (Δp x
   fs_model / fs_run), which is exact for a smooth derivative but not for Eq. 14's per-sample play
   update at 20 samples per period: the MRPI's least squares lets b2 p and q1 H_0[p] cancel (±360),
   leaving 360 (p - H_0[p]) ~ α|Δp|, a per-sample velocity term that the conversion does not preserve.
   Measured (``fig11_rate``): the 5 kHz MRPI run at 2 kHz on Eq. 11 has an RMSE ~14x its own at 5 kHz,
   and its hybrid tracks worse than PID (``mrpi_5khz_model`` in Table 3), so the MRPI identified at 2 kHz
   is chosen; the RAIO's smooth e^{d2 Δp} converts, and the DBPNN identified at 5 kHz (4x more samples)
   predicts the 2 kHz record better than the one identified there, so it is chosen.
4. The square wave (Figs. 13-14): settling time t_s at each rising edge, the time after the edge from
   which |y_d - d| stays within 2 % of the step (the median over the edges after the first).

The outputs (``--out DIR``): ``seed001.json`` (the contract: records, orderings, wall_s), ``seed001.md``,
PNG figures, the identified model files (the loop-rate ``model_seed001_{dbpnn,mrpi}.yaml`` are
``config/model_seed001_*.yaml``, at seed 0, used by ``config/seed001_<scheme>.yaml``; ``*_5khz.yaml`` the
paper-rate ones) and the identification records ``eq10.csv``, ``eq11.csv`` (5 kHz) and ``eq10_2khz.csv``,
``eq11_2khz.csv`` (t, u, d).
"""
from __future__ import annotations

import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from piezo_control.core.engine import run_scenario
from piezo_control.core.laws import INVERSES
from piezo_control.core.modelfile import ModelFileError, dump_model, load_model
from piezo_control.core.plant import Plant
from piezo_control.core.scenario import load_scenario
from piezo_control.tools.identification.data import Record
from piezo_control.tools.bench_records import fmt, ordering_lines, public, record
from piezo_control.tools.outputs import staged_dir
from piezo_control.tools.parallel import one_blas_thread_here
from piezo_control.tools.identification.pipeline import Options as IdentifyOptions, identify
from piezo_control.tools.identification.rate_dependent import (excitation_eq10, excitation_eq11,
                                                               eis_ambiguity_rmse, max_relative_error, predict, rmse,
                                                               train_dbpnn)

STAGE = "stage_seed001.yaml"
ID_FS = 5000.0              # §3: identification sampled at 5 kHz
LOOP_FS = 2000.0            # §3.2: control at 2 kHz
K1 = 10.0                   # the stage's amplifier gain, assumed by the identification (U not recorded)
ALPHA = 0.9                 # §3.2: the filter of Eq. 2
HIDDEN = (4, 7, 10, 13, 16)  # Table 1
HIDDEN_QUICK = (4, 10, 16)
SCHEMES = ("pid", "mrpi", "dbpnn")
SCHEME_NAMES = {"pid": "PID control", "mrpi": "Hybrid control with MRPI model", "dbpnn": "Proposed hybrid control"}
#: Table 2, per sample (Eq. 1: Ki sum e, Kd (e - e_prev)); converted with ``gains``
TABLE2 = {"pid": (0.278, 0.197, 0.0025), "mrpi": (0.115, 0.165, 0.0020), "dbpnn": (0.318, 0.323, 0.0020)}
PAPER = {"table1": {4: 0.0757, 7: 0.0654, 10: 0.0579, 13: 0.0603, 16: 0.0614},
         "model_mre": {"dbpnn": 0.0205, "mrpi": 0.0682},
         "table3": {"pid": 0.076, "mrpi": 0.027, "dbpnn": 0.022},
         "settling_ms": {"pid": 11.0, "mrpi": 9.5, "dbpnn": 7.5}}
#: the dynamic sinusoid d_i(l) of §3.2 (trajectories.py ``exp_chirp``)
EXP_CHIRP = {"shape": "exp_chirp", "amplitude": 5.9, "offset": 1.8, "chirp_start_hz": 0.2, "frequency": 96.6,
             "chirp_duration_s": 4.0, "envelope_rate_per_s": -0.32, "offset_rate_per_s": 0.04}
#: the square wave of Figs. 13-14 (not printed: 2 -> 12 µm at 10 Hz, 50 ms per level)
SQUARE = {"shape": "square", "amplitude": 5.0, "offset": 2.0, "frequency": 10.0}
SQUARE_S = 0.5
SETTLE_S = 0.1
BAND = 0.02
FREQS_HZ = (1.0, 5.0, 10.0, 20.0, 50.0, 100.0)   # the inverse-error figure


def gains(scheme: str, fs: float = LOOP_FS) -> tuple[float, float, float]:
    """Table 2's per-sample gains as ours: Kp; Ki x fs (V/(µm s)); Kd / fs (V s/µm)."""
    kp, ki, kd = TABLE2[scheme]
    return kp, ki * fs, kd / fs


# --- identification ---------------------------------------------------------------------------------
def _record(u, d, fs, source):
    t = np.arange(len(u)) / fs
    return Record(t=t, u=np.asarray(u, dtype=float), d=np.asarray(d, dtype=float), fs=fs, source=source)


def stage_records(seed: int = 0, fs: float = ID_FS, duration_s: float | None = None) -> tuple[Record, Record]:
    """The stage driven by Eq. 10 (training) and Eq. 11 (validation), each from rest, sensor noise seeded."""
    m = load_model(STAGE)
    out = []
    for k, (name, ex) in enumerate((("eq10", excitation_eq10), ("eq11", excitation_eq11))):
        u = ex(fs) if duration_s is None else ex(fs, duration_s)
        pl = Plant(m, sample_rate_hz=fs, seed=1000 * seed + k + 1)
        d, _ = pl.run(u)
        out.append(_record(u, d, fs, f"{name}.csv" if fs == ID_FS else f"{name}_{fs / 1000:g}khz.csv"))
    return out[0], out[1]


def hysteresis_only_record(seed: int = 0, fs: float = ID_FS) -> Record:
    """Eq. 10 through the stage's rate-independent hysteresis alone (the static amplifier gain, then its
    ``mpi`` block; no dynamics, rate block, creep, sensor lag or noise): where the floor of
    ``eis_ambiguity_rmse`` comes from the RAIO's memory rather than from the rate effects."""
    m = load_model(STAGE)
    m["blocks"] = [{"type": "amplifier", "num": [K1], "den": [1.0], "input_limits_v": [0.0, 10.0]}] + [
        b for b in m["blocks"] if b["type"] == "mpi"]
    u = excitation_eq10(fs)
    d, _ = Plant(m, sample_rate_hz=fs, seed=1000 * seed + 9).run(u)
    return _record(u, d, fs, "eq10_hysteresis_only")


def identify_models(train: Record, val: Record, hidden=HIDDEN, seed: int = 0) -> dict:
    """piezo-identify's two seed-001 structures on the records: {"dbpnn": {m: (model, report)}, "mrpi": ...}."""
    out = {"dbpnn": {}}
    for m in hidden:
        out["dbpnn"][m] = identify([train, val], IdentifyOptions(structure="raio+dbpnn", hidden=m, seed=seed,
                                                                amplifier_gain=K1, pea_limits=(0.0, 100.0)))
    out["mrpi"] = identify([train, val], IdentifyOptions(structure="mrpi", n_operators=10, amplifier_gain=K1,
                                                         pea_limits=(0.0, 100.0)))
    return out


# --- control ------------------------------------------------------------------------------------------
def scheme_overrides(scheme: str, model_path, fs: float = LOOP_FS) -> list[str]:
    """The graph's parameters for one scheme (the same as ``config/seed001_<scheme>.yaml``)."""
    kp, ki, kd = gains(scheme, fs)
    return [f"*.sample_rate_hz:={fs}", f"plant.model:={STAGE}", f"feedforward.model:={model_path}",
            "feedforward.prefilter:=none", f"feedforward.inverse:={'none' if scheme == 'pid' else scheme}",
            f"feedback.model:={model_path}", "feedback.pea_voltage_limits_v:=[0.0, 100.0]", "feedback.controller:=pid",
            f"feedback.combine:={'feedback_only' if scheme == 'pid' else 'sum'}", f"feedback.kp:={kp}",
            f"feedback.ki:={ki}", f"feedback.kd:={kd}", f"feedback.measurement_filter_alpha:={ALPHA}"]


def trajectory_overrides(traj: dict) -> list[str]:
    return [f"trajectory.{k}:={v}" for k, v in traj.items()] + [
        f"feedforward.trajectory_shape:={traj['shape']}", f"feedforward.trajectory_frequency:={traj['frequency']}"]


def run_scheme(scheme: str, model_path, traj: dict, duration_s: float):
    sc = load_scenario([], scheme_overrides(scheme, model_path) + trajectory_overrides(traj)
                       + [f"piezo_launch.duration_s:={duration_s}"])
    return run_scenario(sc)


def tracking_mre(r, d, fs: float, skip_s: float = SETTLE_S) -> float:
    """Eq. 15 on the tracking error, after ``skip_s``: max |r - d| / (max r - min r)."""
    k0 = int(round(skip_s * fs))
    return max_relative_error(np.asarray(r)[k0:], np.asarray(d)[k0:])


def settling_times(r, d, fs: float, band: float = BAND) -> list[float]:
    """At each rising edge of the reference: the time [s] after the edge from which |r - d| stays within
    ``band`` of the step until the next edge (NaN if it never settles)."""
    r, d = np.asarray(r, dtype=float), np.asarray(d, dtype=float)
    edges = np.flatnonzero(np.diff(r) != 0) + 1
    out = []
    for i, k in enumerate(edges):
        step = r[k] - r[k - 1]
        if step <= 0:
            continue
        end = edges[i + 1] if i + 1 < len(edges) else len(r)
        bad = np.flatnonzero(np.abs(r[k:end] - d[k:end]) > band * abs(step))
        out.append(float("nan") if bad.size and bad[-1] == end - k - 1 else ((bad[-1] + 1) / fs if bad.size else 0.0))
    return out


def inverse_error_vs_frequency(models: dict, seed: int = 0, freqs=FREQS_HZ, fs: float = ID_FS) -> dict:
    """Each inverse's error on the stage's own response to sines: the stage driven by u = 3.6 - 3.6 cos(2 pi f t),
    the inverse fed its displacement, the RMSE against the drive [command V] (Fig. 11 across frequency)."""
    m = load_model(STAGE)
    out = {name: [] for name in models}
    for j, f in enumerate(freqs):
        n = int(round(max(3.0 / f, 0.3) * fs))
        u = 3.6 - 3.6 * np.cos(2 * np.pi * f * np.arange(n) / fs)          # the training range, 0-7.2 V
        d, _ = Plant(m, sample_rate_hz=fs, seed=5000 + 1000 * seed + j).run(u)
        k0 = n // 3
        for name, model in models.items():
            v = predict(_inverse_params(model), d, fs) / K1
            out[name].append(rmse(u[k0:], v[k0:]))
    return {"frequency_hz": list(freqs), **out}


def _rate_errors(path, val: Record) -> tuple[float, float]:
    """A model file's inverse on a validation record at that record's rate: (RMSE [command V], M_RE)."""
    v = predict(_inverse_params(load_model(path, simulate=False)), val.d, val.fs)
    return rmse(K1 * val.u, v) / K1, max_relative_error(K1 * val.u, v)


def _inverse_params(model: dict):
    inv = dict(model["inverse"])
    return INVERSES.get(inv.pop("type")).check(inv)


# --- the whole benchmark ---------------------------------------------------------------------------------
def run_bench(quick: bool = False, seed: int = 0, workdir=None) -> dict:
    t_all = time.perf_counter()
    hidden = HIDDEN_QUICK if quick else HIDDEN
    train, val = stage_records(seed)                       # the paper's identification rate: Table 1, Fig. 11
    ident = identify_models(train, val, hidden, seed)
    # the same excitations sampled at the loop's rate, for models identified at the rate they run at:
    # Eqs. 3 and 14 count Δp per sample, and converting a 5 kHz model to 2 kHz need not predict as it did
    # (the module docstring); each structure's loop model is the one that predicts Eq. 11 at the loop rate best
    train_l, val_l = stage_records(seed, fs=LOOP_FS)
    ident_l = identify_models(train_l, val_l, (10,), seed)
    work = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="piezo-seed001-"))
    work.mkdir(parents=True, exist_ok=True)
    cands = {s: {5: work / f"model_seed001_{s}_5khz.yaml", 2: work / f"model_seed001_{s}_2khz.yaml"}
             for s in ("dbpnn", "mrpi")}
    dump_model(ident["dbpnn"][10][0] if 10 in ident["dbpnn"] else ident["dbpnn"][hidden[len(hidden) // 2]][0],
               cands["dbpnn"][5])
    dump_model(ident["mrpi"][0], cands["mrpi"][5])
    dump_model(ident_l["dbpnn"][10][0], cands["dbpnn"][2])
    dump_model(ident_l["mrpi"][0], cands["mrpi"][2])
    rate_err = {s: {k: _rate_errors(path, val_l) for k, path in c.items()} for s, c in cands.items()}
    chosen = {s: min(e, key=lambda k: e[k][0]) for s, e in rate_err.items()}
    paths = {s: work / f"model_seed001_{s}.yaml" for s in ("dbpnn", "mrpi")}
    for s, k in chosen.items():
        shutil.copy(cands[s][k], paths[s])
    paths["pid"] = paths["mrpi"]                       # its limits only: no inverse runs
    records, orderings = [], []

    def rec(*fields):
        records.append(record(*fields))

    # Table 1
    t1 = {}
    for m, (model, rep) in ident["dbpnn"].items():
        t1[m] = rep["validation"][0]["rmse_v"]
        rec("1", "eq11", None, f"dbpnn_m{m}", "rmse", t1[m], "V", PAPER["table1"].get(m))
        rec("1", "eq10", None, f"dbpnn_m{m}", "rmse_training", rep["training"]["rmse_v"], "V", None)
    # the comparison: MINPACK's LM (scipy least_squares 'lm') from the same start and as many
    # evaluations as the paper's iterations, m = 10
    mp_par, mp_res = train_dbpnn(train.d, K1 * train.u, train.fs, hidden=10, seed=seed, method="minpack")
    rec("1", "eq11", None, "dbpnn_m10_minpack", "rmse", rmse(K1 * val.u, predict(mp_par, val.d, val.fs)) / K1, "V",
        PAPER["table1"][10])
    # the floor of any function of the DBPNN's inputs (p, g) on the training record (no network)
    floor, dist = eis_ambiguity_rmse(train.d, train.u, train.fs)
    rec("1", "eq10", None, "eis_ambiguity", "rmse_floor", floor, "V", None)
    rec("1", "eq10", None, "eis_ambiguity", "pair_distance", dist, "-", None)
    h = hysteresis_only_record(seed)
    rec("1", "eq10", None, "eis_ambiguity_hysteresis_only", "rmse_floor", eis_ambiguity_rmse(h.d, h.u, h.fs)[0], "V",
        None)
    best = min(t1, key=t1.get)
    orderings.append({"name": "Table 1: the RMSE is lowest near 10 hidden units (7-13)", "holds": best in (7, 10, 13),
                      "values": {str(k): v for k, v in t1.items()}})
    # model accuracy (Fig. 11)
    mre_m = {"dbpnn": ident["dbpnn"][10 if 10 in ident["dbpnn"] else best][1]["validation"][0]["mre"],
             "mrpi": ident["mrpi"][1]["validation"][0]["mre"]}
    for s, v in mre_m.items():
        rec("fig11", "eq11", None, s, "mre", v, "-", PAPER["model_mre"][s])
    rec("fig11", "eq11", None, "mrpi", "alpha", ident["mrpi"][1]["fit"]["alpha"], "-", 2.7295)
    rec("fig11", "eq11", None, "mrpi", "beta", ident["mrpi"][1]["fit"]["beta"], "-", 2.1034)
    orderings.append({"name": "model accuracy (Eq. 11): M_RE DBPNN < MRPI", "holds": mre_m["dbpnn"] < mre_m["mrpi"],
                      "values": mre_m})
    # the same validation input at the loop rate: each structure identified at 5 kHz (converted) and at 2 kHz
    for s, e in rate_err.items():
        for k, (rm, mre) in e.items():
            rec("fig11_rate", "eq11", LOOP_FS, f"{s}_{k}khz_model", "rmse", rm, "V", None)
            rec("fig11_rate", "eq11", LOOP_FS, f"{s}_{k}khz_model", "mre", mre, "-", None)
        rec("fig11_rate", "eq11", LOOP_FS, s, "loop_model_identified_at_hz", 1000.0 * chosen[s], "Hz", None)
    # Table 3 (dynamic sinusoid) and Figs. 13-14 (square)
    runs, mre_t, ts = {}, {}, {}
    for s in SCHEMES:
        r = run_scheme(s, paths[s], EXP_CHIRP, EXP_CHIRP["chirp_duration_s"])
        runs[s] = r
        mre_t[s] = tracking_mre(r.signals["reference"], r.signals["displacement"], LOOP_FS)
        rec("3", "exp_chirp", None, s, "mre", mre_t[s], "-", PAPER["table3"][s])
        e = r.signals["reference"] - r.signals["displacement"]
        k0 = int(SETTLE_S * LOOP_FS)
        rec("3", "exp_chirp", None, s, "rmse", float(np.sqrt(np.mean(e[k0:] ** 2))), "um", None)
        q = run_scheme(s, paths[s], SQUARE, SQUARE_S)
        runs[s + "_square"] = q
        st = settling_times(q.signals["reference"], q.signals["displacement"], LOOP_FS)[1:]
        ts[s] = 1e3 * float(np.median(st)) if st and not any(math.isnan(x) for x in st) else float("nan")
        rec("fig13", "square", SQUARE["frequency"], s, "settling_time", ts[s], "ms", PAPER["settling_ms"][s])
        if s != "pid":                                 # the same hybrid with the model not chosen
            k = 7 - chosen[s]
            r5 = run_scheme(s, cands[s][k], EXP_CHIRP, EXP_CHIRP["chirp_duration_s"])
            rec("3", "exp_chirp", None, f"{s}_{k}khz_model", "mre",
                tracking_mre(r5.signals["reference"], r5.signals["displacement"], LOOP_FS), "-", None)
    orderings.append({"name": "Table 3: M_RE PID > MRPI hybrid > DBPNN hybrid",
                      "holds": mre_t["pid"] > mre_t["mrpi"] > mre_t["dbpnn"], "values": mre_t})
    orderings.append({"name": "Figs. 13-14: settling PID > MRPI hybrid > DBPNN hybrid",
                      "holds": ts["pid"] > ts["mrpi"] > ts["dbpnn"], "values": ts})
    freq = inverse_error_vs_frequency({"dbpnn": load_model(cands["dbpnn"][5], simulate=False),
                                       "mrpi": load_model(cands["mrpi"][5], simulate=False)}, seed)
    for name in ("dbpnn", "mrpi"):
        for f, v in zip(freq["frequency_hz"], freq[name]):
            rec("fig11_frequency", "sine", f, name, "rmse", v, "V", None)
    return {"records": records, "orderings": orderings, "wall_s": time.perf_counter() - t_all, "quick": bool(quick),
            "seed": int(seed), "_runs": runs, "_freq": freq, "_paths": {**paths, **{f"{s}_{k}khz": v for s, c in cands.items() for k, v in c.items()}}, "_work": work,
            "_models": {"dbpnn": ident["dbpnn"], "mrpi": ident["mrpi"]}, "_records": (train, val, train_l, val_l)}


# --- reports ------------------------------------------------------------------------------------------
def format_markdown(res: dict) -> str:
    R = res["records"]
    L = ["# piezo-bench seed001: seed 001 on the simulated stage", "",
         f"Stage `config/{STAGE}`; identification at {ID_FS:g} Hz on Eqs. 10/11 (as read), control at {LOOP_FS:g} Hz; "
         f"{'quick' if res['quick'] else 'full'} run, {res['wall_s']:.1f} s.", "",
         "| table | trajectory | scheme | metric | ours | paper | unit |", "|---|---|---|---|---|---|---|"]
    for r in R:
        if r["table"] == "fig11_frequency":
            continue
        L.append(f"| {r['table']} | {r['trajectory']} | {r['scheme']} | {r['metric']} | {fmt(r['value'])} | "
                 f"{fmt(r['paper_value'])} | {r['unit']} |")
    L += ["", "Inverse error against frequency (RMSE of the command reconstructed from the stage's response, V):", "",
          "| f (Hz) | " + " | ".join(f"{f:g}" for f in res["_freq"]["frequency_hz"]) + " |",
          "|---|" + "---|" * len(res["_freq"]["frequency_hz"])]
    for name in ("dbpnn", "mrpi"):
        L.append(f"| {name} | " + " | ".join(f"{v:.4g}" for v in res["_freq"][name]) + " |")
    L += ["", "Orderings:", ""] + ordering_lines(res["orderings"])
    return "\n".join(L) + "\n"


def format_text(res: dict) -> str:
    return format_markdown(res).replace("| ", " ").replace(" |", "")


def plot(res: dict, out: Path) -> list[str]:
    import matplotlib       # lazy: matplotlib (only for the figures)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fr = res["_freq"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, style in (("dbpnn", "-o"), ("mrpi", "-s")):
        ax.plot(fr["frequency_hz"], fr[name], style, label=name.upper())
    ax.set_xscale("log")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("inverse error, RMSE (V)")
    ax.set_title("seed 001: DBPNN vs MRPI inverse error against frequency")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "seed001_inverse_vs_frequency.png", dpi=110)
    plt.close(fig)
    names.append("seed001_inverse_vs_frequency.png")
    for kind, key in (("exp_chirp", ""), ("square", "_square")):
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for s in SCHEMES:
            r = res["_runs"][s + key]
            t = np.arange(len(r.signals["reference"])) / LOOP_FS
            axes[0].plot(t, r.signals["displacement"], lw=0.8, label=SCHEME_NAMES[s])
            axes[1].plot(t, r.signals["reference"] - r.signals["displacement"], lw=0.8, label=SCHEME_NAMES[s])
        axes[0].plot(t, res["_runs"]["pid" + key].signals["reference"], "k--", lw=0.6, label="reference")
        if kind == "exp_chirp":     # the start step (before SETTLE_S, not scored) would set the error's scale
            k0 = int(SETTLE_S * LOOP_FS)
            lim = 1.1 * max(np.max(np.abs(res["_runs"][s].signals["reference"][k0:]
                                          - res["_runs"][s].signals["displacement"][k0:])) for s in SCHEMES)
            axes[1].set_ylim(-lim, lim)
            axes[1].axvspan(0.0, SETTLE_S, color="0.85", label=f"first {SETTLE_S:g} s: not scored")
        axes[0].set_ylabel("displacement (µm)")
        axes[1].set_ylabel("error (µm)")
        axes[1].set_xlabel("time (s)")
        axes[0].legend(fontsize=7)
        axes[1].legend(fontsize=7)
        axes[0].set_title(f"seed 001: tracking, {kind} ({'Fig. 12' if kind == 'exp_chirp' else 'Figs. 13-14'})")
        for a in axes:
            a.grid(True, alpha=0.3)
        fig.tight_layout()
        name = f"seed001_tracking_{kind}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        names.append(name)
    return names


def write_outputs(res: dict, out_dir) -> Path:
    """seed001.json, seed001.md, the figures, the two model files and the identification records into
    out_dir, all or nothing (``outputs.staged_dir``)."""
    with staged_dir(out_dir) as tmp:
        (tmp / "seed001.json").write_text(json.dumps(public(res), indent=1) + "\n")
        (tmp / "seed001.md").write_text(format_markdown(res))
        plot(res, tmp)
        for s in ("dbpnn", "mrpi", "dbpnn_5khz", "mrpi_5khz", "dbpnn_2khz", "mrpi_2khz"):
            shutil.copy(res["_paths"][s], tmp / res["_paths"][s].name)
        for rec in res["_records"]:              # the identification data, for piezo-identify by hand
            np.savetxt(tmp / rec.source, np.column_stack([rec.t, rec.u, rec.d]), delimiter=",", header="t,u,d",
                       comments="", fmt="%.10g")
    return Path(out_dir)


def add_arguments(ap):
    ap.add_argument("--out", help="write DIR/seed001.json, seed001.md, the figures and the identified model files")
    ap.add_argument("--quick", action="store_true", help="Table 1 with 4, 10, 16 hidden units only (~20 s)")
    ap.add_argument("--seed", type=int, default=0, help="noise and initial-weight seed (default 0)")


def main(a) -> int:
    from piezo_control.tools.outputs import OutputError, check_output_dir
    try:
        if a.out:
            check_output_dir(a.out)
        with tempfile.TemporaryDirectory(prefix="piezo-seed001-") as work, one_blas_thread_here():
            res = run_bench(a.quick, a.seed, work)
            print(format_text(res))
            if a.out:
                out = write_outputs(res, a.out)
                print(f"wrote {out}/seed001.json, seed001.md, figures and model files ({res['wall_s']:.1f} s)")
    except (ModelFileError, ValueError, OSError, OutputError) as exc:
        print(f"piezo-bench seed001: error: {exc}", file=sys.stderr)
        return 1
    return 0
