"""piezo-bench seed004: seed 004's tracking figures on the simulated dielectric-elastomer stage (offline engine).

What runs (the graph's cores, ``GraphCores``, as ``piezo-launch config/seed004_<scheme>.yaml`` runs them):

* the stage ``config/stage_seed004_dea.yaml`` (kV -> mm, 1 kHz) and its nominal model
  ``config/model_seed004_dea.yaml`` (the one-sided MPI inverse identified from a 0.1 Hz record, the
  dynamics with a 5 % error);
* two schemes, no feedback controller (u = u_ff): ``inverse`` (the one-sided MPI inverse alone: the
  feed-forward baseline, seed 004 Fig. 13 and the role of its ref. [22]) and ``adaptive`` (the FIR
  controller C(z) by filtered-x NLMS before the inverse, Eqs. 6-10, μ_c = μ_m = 0.004 as printed; the
  paper does not print the orders: 256 taps for the path estimate (at 1 kHz, 99.7 % of the stage's
  impulse response) and 512 for C(z), whose frequency resolution fs/N must part the reference's
  frequencies (Fig. 11's DC, 1 Hz and 3 Hz: 256 taps, 3.9 Hz, leave it at 17.6 % RE; 512 taps 5.4 %));
* Eq. 11's RMSE, MAXE and RE on sines of 0.5-10 Hz (Fig. 8's shape: 0.6 mm amplitude, 0.8 mm bias, the
  amplitude reduced where the stage cannot give it, ``sine_at``) over
  the last ``SCORE_S`` seconds of a ``RUN_S`` second run (steady state: the paper's figures are after
  convergence; RE per cycle over the whole run is in the convergence figure), and Figs. 6, 8, 11, 12 and 13
  (Fig. 13's frequency is not printed: Fig. 8's 5 Hz; Fig. 11 on the ``two_sine`` trajectory shape).

Paper values (seed 004 §IV): RE 1.37 % (6 Hz) to 4.37 % (2 Hz), RMSE at most 0.040 mm, MAXE at most 0.094 mm;
its ref. [22]'s feed-forward: 9.80 % (2 Hz) to 66.81 % (10 Hz); Fig. 13: adaptive 1.40 %.  Figures the paper
prints only as plots have no paper value.

``--out DIR`` writes ``seed004.json`` (records, orderings, wall_s), ``seed004.md`` and the PNG figures,
all or nothing.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy import signal

from piezo_control.core.engine import TOPICS, GraphCores
from piezo_control.core.laws.prefilters import path_start
from piezo_control.core.modelfile import (LINEAR_TYPES, linear_system, load_model,
                                         load_spec, resolve_config_path)
from piezo_control.core.scenario import load_scenario
from piezo_control.tools.bench_records import bench_main, fmt, ordering_lines, record, record_table
from piezo_control.tools.seed004_model import nominal_model

FS = 1000.0
SCHEMES = ("inverse", "adaptive")
SCHEME_NAMES = {"inverse": "inverse only (feed-forward)", "adaptive": "adaptive (Fx-NLMS + inverse)"}
FREQS = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0)
FREQS_QUICK = (1.0, 2.0, 6.0, 10.0)
RUN_S, RUN_S_QUICK = 40.0, 20.0
SCORE_S = 5.0
LONG_S = 160.0      # the 10 Hz run's length for its converged RE (full bench only)
#: seed 004 §IV (RE in %, mm)
PAPER_RE = {"adaptive": {6.0: 1.37, 2.0: 4.37}, "inverse": {2.0: 9.80, 10.0: 66.81}}
PAPER_MAX = {"rmse": 0.040, "maxe": 0.094}
SINE = {"shape": "sine", "amplitude": 0.6, "offset": 0.2}          # Fig. 8: 0.6 mm amplitude, 0.8 mm bias
#: Fig. 11: 0.6 + 0.4 sin(2 pi t) + 0.2 + 0.2 sin(6 pi t) mm (the two_sine shape: both start at their minimum)
FIG11 = {"shape": "two_sine", "amplitude": 0.4, "second_amplitude": 0.2, "second_harmonic": 3, "offset": 0.2,
         "frequency": 1.0}
RUN_S_FIG11, RUN_S_FIG11_QUICK = 80.0, 20.0
BIAS = 0.8
REACH = 0.8         # the share of the stage's reach a sine may ask for (sine_at)


def stage_reach(f: float, model: str = "model_seed004_dea.yaml") -> float:
    """The largest sine amplitude [mm] the stage can give at f around its mid-range: half its quasi-static
    range (the model's output_range) times |G(j 2 pi f)| of the model's dynamics (scipy.signal.freqs)."""
    spec = load_spec(model)
    lo, hi = spec.displacement_range
    g = 1.0
    for sysm in spec.lead_systems:
        _, h = signal.freqs(np.asarray(sysm.num, dtype=float), np.asarray(sysm.den, dtype=float), [2 * np.pi * f])
        g *= abs(h[0])
    return float(0.5 * (hi - lo) * min(g, 1.0))


def sine_at(f: float) -> dict:
    """Fig. 8's sine (0.6 mm amplitude, 0.8 mm bias) where the stage can follow it; above ~8 Hz its gain
    (-12 dB at 10 Hz, Fig. 7b) leaves less than 0.6 mm of reach, and the amplitude is ``REACH`` of what
    the stage can give there (the paper does not print its amplitudes per frequency; a DEA of Fig. 7b
    gives 0.22 mm at 10 Hz, so its Fig. 10 cannot have used 0.6 mm there either)."""
    a = float(min(0.6, REACH * stage_reach(f)))
    return {"shape": "sine", "amplitude": a, "offset": BIAS - a, "frequency": f}


def scheme_config(scheme: str) -> Path:
    return resolve_config_path(f"seed004_{scheme}.yaml")


def metrics(r, d) -> dict:
    """Eq. 11 on e_a = y_a - d: RMSE, MAXE [mm] and RE [%] (relative to the rms of d)."""
    r, d = np.asarray(r, dtype=float), np.asarray(d, dtype=float)
    e = d - r
    return {"rmse": float(np.sqrt(np.mean(e * e))), "maxe": float(np.max(np.abs(e))),
            "re": float(100.0 * np.sqrt(np.sum(e * e) / np.sum(r * r)))}


def true_dynamics(stage: str = "stage_seed004_dea.yaml") -> list:
    """The simulated stage's linear blocks (after its hysteresis: the secondary path the estimate learns)."""
    m = load_model(stage)
    return [linear_system(b) for b in m["blocks"] if b["type"] in LINEAR_TYPES]


def run(scheme: str, traj: dict, seconds: float, extra=()):
    """One run through the graph's cores; returns (signals dict, the GraphCores at the end)."""
    ov = [f"trajectory.{k}:={v}" for k, v in traj.items()]
    if "frequency" in traj:
        ov.append(f"feedforward.trajectory_frequency:={traj['frequency']}")
    ov += [f"feedforward.trajectory_shape:={traj['shape']}", f"piezo_launch.duration_s:={seconds}", *extra]
    sc = load_scenario([scheme_config(scheme)], ov)
    g = GraphCores(sc)
    t0 = time.perf_counter()
    rows = np.array([g.step() for _ in range(sc.n_samples)])
    g.us_per_sample = 1e6 * (time.perf_counter() - t0) / sc.n_samples
    return {k: rows[:, i] for i, k in enumerate(TOPICS)}, g


def fourier_at(x, f: float, fs: float = FS) -> complex:
    """The Fourier coefficient of x (mean removed) at f: sum (x - mean) e^(-j 2 pi f n / fs)."""
    x = np.asarray(x, dtype=float)
    return complex(np.sum((x - x.mean()) * np.exp(-2j * np.pi * f / fs * np.arange(x.size))))


def fir_at(v, f: float, fs: float = FS) -> complex:
    """The frequency response at f of a path FIR whose taps are lags 1..N (the fxnlms path estimate)."""
    v = np.asarray(v, dtype=float)
    return complex(np.sum(v * np.exp(-2j * np.pi * f / fs * np.arange(1, v.size + 1))))


def re_per_cycle(r, d, f: float, fs: float = FS) -> tuple[np.ndarray, np.ndarray]:
    """RE [%] of each whole period of a periodic run: (times at the periods' ends, RE)."""
    n = int(round(fs / f))
    k = len(r) // n
    t = (np.arange(k) + 1) * n / fs
    return t, np.array([metrics(r[i * n:(i + 1) * n], d[i * n:(i + 1) * n])["re"] for i in range(k)])


def run_bench(quick: bool = False) -> dict:
    t_all = time.perf_counter()
    freqs, seconds = (FREQS_QUICK, RUN_S_QUICK) if quick else (FREQS, RUN_S)
    records, orderings, runs = [], [], {}

    def rec(*fields):
        records.append(record(*fields))

    re = {s: {} for s in SCHEMES}
    status = {}
    k_score = int(SCORE_S * FS)
    for f in freqs:
        for s in SCHEMES:
            sig, g = run(s, sine_at(f), seconds)
            m = metrics(sig["reference"][-k_score:], sig["displacement"][-k_score:])
            re[s][f] = m["re"]
            rec("fig10", "sine", f, s, "re", m["re"], "%", PAPER_RE[s].get(f))
            rec("fig10", "sine", f, s, "rmse", m["rmse"], "mm", None)
            rec("fig10", "sine", f, s, "maxe", m["maxe"], "mm", None)
            if s == "adaptive":
                rec("fig10", "sine", f, s, "amplitude", sine_at(f)["amplitude"], "mm", None)
            if s == "adaptive":
                status[f] = g.ff.prefilter.status
            if f == freqs[0]:                # the cost of one sample of the four cores (offline engine)
                rec("performance", "sine", f, s, "us_per_sample", g.us_per_sample, "us", None)
            if f in (5.0, 6.0) or (quick and f == 6.0):
                runs[(s, f)] = (sig, g)
    # the secondary-path estimate against the stage's true path (5 Hz, or 6 Hz in --quick)
    fk = 5.0 if ("adaptive", 5.0) in runs else 6.0
    core = runs[("adaptive", fk)][1].ff.prefilter.core
    h = path_start(true_dynamics(), FS, core.n_m)
    # what a sine can identify of the path is its response at the sine's frequency; the path is C's output ->
    # the displacement (inverse, hysteresis, dynamics, creep), whose describing function differs from the
    # linear dynamics alone (the inverse is not exact): measured over the scored seconds
    sig_k = runs[("adaptive", fk)][0]
    h_f = (fourier_at(sig_k["displacement"][-k_score:], fk) / fourier_at(sig_k["reference_lead"][-k_score:], fk))
    for tag, v in (("start", core.v0), ("end", core.v[0])):
        rec("convergence", "sine", fk, "adaptive", f"path_error_{tag}", float(np.linalg.norm(v - h) / np.linalg.norm(h)),
            "-", None)
        rec("convergence", "sine", fk, "adaptive", f"path_error_at_f_{tag}", float(abs(fir_at(v, fk) - h_f) / abs(h_f)),
            "-", None)
    rec("convergence", "sine", fk, "adaptive", "path_gain_at_f_measured", float(abs(h_f)), "-", None)
    rec("convergence", "sine", fk, "adaptive", "path_gain_at_f_linear", float(abs(fir_at(h, fk))), "-", None)
    if not quick:
        # the highest frequency converges slowly (the filtered reference is small there: |M| ~ 0.25 at 10 Hz,
        # and Eq. 10's normalisation is dominated by the bias): RE after LONG_S seconds as well
        sig_l, _ = run("adaptive", sine_at(FREQS[-1]), LONG_S)
        rec("fig10", "sine", FREQS[-1], "adaptive", f"re_after_{LONG_S:g}s",
            metrics(sig_l["reference"][-k_score:], sig_l["displacement"][-k_score:])["re"], "%", None)
    worst = {k: max(r["value"] for r in records if r["scheme"] == "adaptive" and r["metric"] == k)
             for k in ("rmse", "maxe")}
    for k, v in worst.items():
        rec("fig10", "sine", None, "adaptive", f"max_{k}", v, "mm", PAPER_MAX[k])
    rec("fig10", "sine", None, "adaptive", "re_min", min(re["adaptive"].values()), "%", 1.37)
    rec("fig10", "sine", None, "adaptive", "re_max", max(re["adaptive"].values()), "%", 4.37)
    orderings.append({"name": "the adaptive control tracks better than the inverse alone at every frequency",
                      "holds": all(re["adaptive"][f] < re["inverse"][f] for f in freqs),
                      "values": {f"{f:g} Hz": [re["adaptive"][f], re["inverse"][f]] for f in freqs}})
    # RE is relative to the rms of d (bias included): only runs of one amplitude compare
    hi = [f for f in freqs if f >= 2.0 and sine_at(f)["amplitude"] == SINE["amplitude"]]
    orderings.append({"name": "the inverse alone degrades with frequency: RE at the highest frequency with the full "
                              "0.6 mm > RE at 2 Hz (ref. [22]: 66.81 % at 10 Hz > 9.80 % at 2 Hz)",
                      "holds": re["inverse"][max(hi)] > re["inverse"][min(hi)],
                      "values": {f"{f:g} Hz": re["inverse"][f] for f in hi}})
    # Fig. 6: the inverse alone, quasi-static (0.1 Hz, 0.8 mm amplitude, 0.9 mm bias)
    f6 = dict(shape="sine", amplitude=0.8, offset=0.1, frequency=0.1)
    sig6, _ = run("inverse", f6, 10.0 if quick else 20.0)
    m6 = metrics(sig6["reference"][-10000:], sig6["displacement"][-10000:])
    rec("fig6", "sine", 0.1, "inverse", "re", m6["re"], "%", None)
    runs["fig6"] = sig6
    # Fig. 13: adaptive against the inverse alone on Fig. 8's sine (the paper prints 1.40 % for the adaptive
    # run and no frequency: we take Fig. 8's 5 Hz, 6 Hz in --quick)
    for s in SCHEMES:
        rec("fig13", "sine", fk, s, "re", re[s][fk], "%", 1.40 if s == "adaptive" else None)
    # Fig. 11: two sines (1 Hz + 3 Hz, biases 0.6 / 0.2 mm, amplitudes 0.4 / 0.2 mm), adaptive, and how slowly
    # it converges with mu = 0.004 (RE over the first and the last SCORE_S seconds)
    sig11, g11 = run("adaptive", FIG11, RUN_S_FIG11_QUICK if quick else RUN_S_FIG11)
    first = metrics(sig11["reference"][:k_score], sig11["displacement"][:k_score])
    last = metrics(sig11["reference"][-k_score:], sig11["displacement"][-k_score:])
    rec("fig11", "two_sine", 1.0, "adaptive", "re_first", first["re"], "%", None)
    rec("fig11", "two_sine", 1.0, "adaptive", "re", last["re"], "%", None)
    rec("fig11", "two_sine", 1.0, "adaptive", "rmse", last["rmse"], "mm", None)
    orderings.append({"name": f"Fig. 11: the two-sine error falls as C(z) adapts (RE over the last {SCORE_S:g} s "
                              f"< over the first {SCORE_S:g} s)", "holds": last["re"] < first["re"],
                      "values": {"first": first["re"], "last": last["re"]}})
    runs["fig11"] = sig11
    status["Fig. 11"] = g11.ff.prefilter.status
    # Fig. 12: a staircase to 1.4 mm, adaptive
    st = dict(shape="staircase", amplitude=0.6, offset=0.2, frequency=0.5, steps=4)
    sig12, g12 = run("adaptive", st, seconds)
    status["Fig. 12"] = g12.ff.prefilter.status
    rec("fig12", "staircase", None, "adaptive", "re", metrics(sig12["reference"][-k_score:],
                                                              sig12["displacement"][-k_score:])["re"], "%", None)
    runs["fig12"] = sig12
    orderings.append({"name": "no adaptive run froze (divergence detector)", "holds": all(v == "ok" for v in status.values()),
                      "values": {(f"{f:g} Hz" if isinstance(f, float) else f): v for f, v in status.items()}})
    return {"records": records, "orderings": orderings, "wall_s": time.perf_counter() - t_all, "quick": bool(quick),
            "_runs": runs, "_freqs": freqs, "_re": re}


# --- reports ------------------------------------------------------------------------------------------
def format_markdown(res: dict) -> str:
    freqs = res["_freqs"]
    L = ["# piezo-bench seed004: seed 004 on the simulated dielectric-elastomer stage", "",
         f"Stage `config/stage_seed004_dea.yaml` (kV -> mm), {FS:g} Hz; sines of 0.6 mm amplitude, 0.8 mm bias; "
         f"metrics (Eq. 11) over the last {SCORE_S:g} s of {RUN_S_QUICK if res['quick'] else RUN_S:g} s runs; "
         f"{'quick' if res['quick'] else 'full'} run, {res['wall_s']:.1f} s.", "",
         "| f (Hz) | RE adaptive (%) | paper | RE inverse only (%) | ref. [22] |", "|---|---|---|---|---|"]
    for f in freqs:
        L.append(f"| {f:g} | {res['_re']['adaptive'][f]:.3g} | {fmt(PAPER_RE['adaptive'].get(f))} | "
                 f"{res['_re']['inverse'][f]:.3g} | {fmt(PAPER_RE['inverse'].get(f))} |")
    L += [""] + record_table(res["records"], lambda r: r["table"] == "fig10" and r["metric"] == "re"
                             and r["frequency_hz"] is not None)
    L += ["", "Orderings:", ""] + ordering_lines(res["orderings"])
    return "\n".join(L) + "\n"


def plot(res: dict, out: Path) -> list[str]:
    import matplotlib       # lazy: matplotlib (only for the figures)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    freqs = res["_freqs"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for s, style in (("adaptive", "-o"), ("inverse", "-s")):
        ax.plot(freqs, [res["_re"][s][f] for f in freqs], style, label=SCHEME_NAMES[s])
    for s, mk in (("adaptive", "x"), ("inverse", "+")):
        pts = PAPER_RE[s]
        ax.plot(list(pts), list(pts.values()), mk, ms=10, color="k", label=f"paper ({s})")
    ax.set_yscale("log")
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("RE (%), Eq. 11")
    ax.set_title("seed 004 Fig. 10: relative tracking error against frequency")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "seed004_re_vs_frequency.png", dpi=110)
    plt.close(fig)
    names.append("seed004_re_vs_frequency.png")
    key = ("adaptive", 5.0) if ("adaptive", 5.0) in res["_runs"] else ("adaptive", 6.0)
    f = key[1]
    sig, g = res["_runs"][key]
    sig_i, _ = res["_runs"][("inverse", f)]
    t = np.arange(len(sig["reference"])) / FS
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    w = slice(len(t) - int(2 * FS / f), len(t))
    axes[0, 0].plot(t[w], sig["reference"][w], "k--", lw=0.8, label="reference")
    axes[0, 0].plot(t[w], sig["displacement"][w], lw=0.8, label=SCHEME_NAMES["adaptive"])
    axes[0, 0].plot(t[w], sig_i["displacement"][w], lw=0.8, label=SCHEME_NAMES["inverse"])
    axes[0, 0].set_title(f"Figs. 8, 13: {f:g} Hz, steady state")
    axes[0, 0].set_xlabel("time (s)")
    axes[0, 0].set_ylabel("displacement (mm)")
    axes[0, 0].legend(fontsize=7)
    tc, rc = re_per_cycle(sig["reference"], sig["displacement"], f)
    axes[0, 1].semilogy(tc, rc)
    axes[0, 1].set_title("convergence: RE per cycle")
    axes[0, 1].set_xlabel("time (s)")
    axes[0, 1].set_ylabel("RE (%)")
    core = g.ff.prefilter.core
    axes[1, 0].plot(np.arange(core.n_c) / FS * 1e3, core.w[0])
    axes[1, 0].set_title("FIR controller C(z): weights at the end")
    axes[1, 0].set_xlabel("lag (ms)")
    true = path_start(true_dynamics(), FS, core.n_m)
    axes[1, 1].plot(np.arange(1, core.n_m + 1) / FS * 1e3, true, "k--", label="true path (stage)")
    axes[1, 1].plot(np.arange(1, core.n_m + 1) / FS * 1e3, core.v0, ":", label="start (nominal model)")
    axes[1, 1].plot(np.arange(1, core.n_m + 1) / FS * 1e3, core.v[0], label="estimate at the end")
    axes[1, 1].set_title("secondary path: impulse response")
    axes[1, 1].set_xlabel("lag (ms)")
    axes[1, 1].legend(fontsize=7)
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "seed004_convergence.png", dpi=110)
    plt.close(fig)
    names.append("seed004_convergence.png")
    fig, axes = plt.subplots(2, 1, figsize=(9, 6))
    for a, key, title in ((axes[0], "fig6", "Fig. 6: inverse alone, 0.1 Hz"), (axes[1], "fig12", "Fig. 12: staircase, adaptive")):
        s = res["_runs"][key]
        tt = np.arange(len(s["reference"])) / FS
        a.plot(tt, s["reference"], "k--", lw=0.8, label="reference")
        a.plot(tt, s["displacement"], lw=0.8, label="displacement")
        a.set_title(title)
        a.set_ylabel("mm")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "seed004_fig6_fig12.png", dpi=110)
    plt.close(fig)
    names.append("seed004_fig6_fig12.png")
    # Fig. 13: displacement and control voltage, adaptive against the inverse alone
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    w = slice(len(t) - int(3 * FS / f), len(t))
    axes[0].plot(t[w], sig["reference"][w], "k--", lw=0.8, label="reference")
    for sg, sc in ((sig, "adaptive"), (sig_i, "inverse")):
        axes[0].plot(t[w], sg["displacement"][w], lw=0.8, label=SCHEME_NAMES[sc])
        axes[1].plot(t[w], sg["u"][w], lw=0.8, label=SCHEME_NAMES[sc])
    axes[0].set_title(f"Fig. 13: {f:g} Hz, RE {res['_re']['adaptive'][f]:.3g} % adaptive, "
                      f"{res['_re']['inverse'][f]:.3g} % inverse alone (paper: adaptive 1.40 %)")
    axes[0].set_ylabel("displacement (mm)")
    axes[1].set_ylabel("control voltage u (kV)")
    axes[1].set_xlabel("time (s)")
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "seed004_fig13.png", dpi=110)
    plt.close(fig)
    names.append("seed004_fig13.png")
    # Fig. 11: the two-sine run, its voltage, the steady state in time and in frequency
    s11 = res["_runs"]["fig11"]
    tt = np.arange(len(s11["reference"])) / FS
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    axes[0, 0].plot(tt, s11["reference"], "k--", lw=0.6, label="reference")
    axes[0, 0].plot(tt, s11["displacement"], lw=0.6, label="displacement")
    axes[0, 0].set_title("Fig. 11a: two sines (1 + 3 Hz), adaptive")
    axes[0, 0].set_ylabel("mm")
    axes[0, 1].plot(tt, s11["u"], lw=0.6)
    axes[0, 1].set_title("Fig. 11b: control voltage")
    axes[0, 1].set_ylabel("kV")
    k3 = int(3 * FS)
    axes[1, 0].plot(tt[-k3:], s11["reference"][-k3:], "k--", lw=0.8, label="reference")
    axes[1, 0].plot(tt[-k3:], s11["displacement"][-k3:], lw=0.8, label="displacement")
    axes[1, 0].set_title("Fig. 11c: steady state")
    axes[1, 0].set_ylabel("mm")
    k5 = int(SCORE_S * FS)
    fr = np.fft.rfftfreq(k5, 1 / FS)
    for key, style in (("reference", "k--"), ("displacement", "-")):
        x = s11[key][-k5:]
        axes[1, 1].plot(fr, 2 * np.abs(np.fft.rfft(x - x.mean())) / k5, style, lw=0.8, label=key)
    axes[1, 1].set_xlim(0, 10)
    axes[1, 1].set_title("Fig. 11d: steady state, amplitude spectrum")
    axes[1, 1].set_xlabel("frequency (Hz)")
    axes[1, 1].set_ylabel("mm")
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
    for a in (axes[0, 0], axes[1, 0], axes[1, 1]):
        a.legend(fontsize=7)
    for a in (axes[0, 0], axes[0, 1], axes[1, 0]):
        a.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(out / "seed004_fig11.png", dpi=110)
    plt.close(fig)
    names.append("seed004_fig11.png")
    return names


def add_arguments(ap):
    ap.add_argument("--out", help="write DIR/seed004.json, seed004.md and the figures")
    ap.add_argument("--quick", action="store_true", help=f"{len(FREQS_QUICK)} frequencies, {RUN_S_QUICK:g} s runs")
    ap.add_argument("--write-model", metavar="MODEL.yaml",
                    help="only write the nominal model config/model_seed004_dea.yaml is (tools/seed004_model.py)")


def _nominal_model():
    model, rep = nominal_model()
    return model, (f"fitted RMSE {rep['training']['rmse']:.4g} kV, validation {rep['validation'][0]['rmse']:.4g} kV, "
                   f"output_range {model['output_range']}")


def main(a) -> int:
    return bench_main("seed004", a, run_bench, format_markdown, plot, _nominal_model)
