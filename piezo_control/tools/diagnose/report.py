"""report.json, report.md and the figures of piezo-diagnose."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from piezo_control.tools.diagnose.describe import LAG_FAMILY, lag_of


def _clean(x):
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else (None if math.isnan(v) else (1e308 if v > 0 else -1e308))
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_json(rep: dict, path: Path):
    with open(path, "w") as f:
        json.dump(_clean(rep), f, indent=2, ensure_ascii=False)


def _nm(x):
    return f"{x * 1e3:.3g} nm"


def markdown(rep: dict, source: str, model: str) -> str:
    L = []
    mm = rep["mismatch"]
    g = mm["global_test"]
    L.append(f"# piezo-diagnose: {Path(source).name} against {Path(model).name}\n")
    if rep["verdict"] == "consistent":
        L.append(f"**Consistent.** Replaying the recorded input through the model leaves a residual of "
                 f"{_nm(mm['nominal_rmse_um'])} rms against a noise floor of {_nm(mm['noise_floor_um'])}; the residual "
                 f"is white and independent of the input (global test p = {g['p_value']:.3g} >= {g['alpha']:g}). "
                 "Nothing is missing that this record can show.\n")
    else:
        L.append(f"**Mismatch.** Replaying the recorded input through the model leaves a residual of "
                 f"{_nm(mm['nominal_rmse_um'])} rms (held-out part {_nm(mm['nominal_rmse_heldout_um'])}) against a noise "
                 f"floor of {_nm(mm['noise_floor_um'])}; the global test rejects (p = {g['p_value']:.3g}: Ljung-Box "
                 f"p = {g['ljung_box_p']:.3g}, residual-input cross-correlation p = {g['cross_correlation_p']:.3g}).\n")
    fin = rep["findings"]
    if fin:
        L.append("## What the simulation leaves out\n")
        for i, f in enumerate(fin, 1):
            ev = f["evidence"]
            red = 100 * (1 - f["heldout_rmse_after"] / f["heldout_rmse_before"]) if f["heldout_rmse_before"] > 0 else 0
            L.append(f"{i}. **{f['effect']}** — {f['summary']}")
            L.append(f"   Decided on the held-out data: {ev['heldout_test']}; Holm-corrected over the round's candidates "
                     f"p = {ev['p_holm']:.4g}. {ev['materiality'][0].upper() + ev['materiality'][1:]}. Held-out RMSE "
                     f"{_nm(f['heldout_rmse_before'])} → {_nm(f['heldout_rmse_after'])} ({red:.0f} % lower).")
            L.append(f"   On the fitted part: ΔBIC = {ev['delta_bic']:.4g}, ΔAIC = {ev['delta_aic']:.4g} (N_eff = {ev['n_eff']:.4g}, "
                     f"{ev['k']} parameter(s); F = {ev['f_statistic']:.4g}, p = {ev['fit_p_value']:.3g}).")
            for g in f.get("also", []):
                L.append(f"   **With {g['effect']} in the same model:** {g['summary']} It was accepted after "
                         f"{f['effect']} (held-out RMSE {_nm(g['heldout_rmse_before'])} → {_nm(g['heldout_rmse_after'])}; "
                         f"{g['evidence']['decision']}), but under this input the two describe the same slow motion: "
                         "it is reported as part of this finding, not as a finding of its own.")
            if f.get("separating_excitation"):
                L.append(f"   **Creep or drift:** {f['separating_excitation']}.")
            if f["ambiguous_with"]:
                L.append(f"   **Ambiguous:** the data cannot tell it apart from {', '.join(f['ambiguous_with'])} "
                         "(held-out errors not significantly different, or held-out predictions within half the noise "
                         "floor of each other, or the fitted and the held-out data prefer different ones); the model "
                         "file keeps the best one.")
                lg = f.get("lag_group")
                if lg:
                    L.append(f"   All of these are a lag of about {lg['lag_s'] * 1e3:.3g} ms at the frequencies this record "
                             "excites; to first order in the lag they change the output alike (−τ·dd/dt). On this "
                             f"record's motion a delay and a first-order filter of that lag differ by "
                             f"{_nm(lg['member_difference_um'])} rms against a noise floor of {_nm(lg['noise_floor_um'])}: "
                             + ("it cannot tell them apart" if not lg["separable"] else "it could tell them apart, and did not")
                             + f"; a record with content near 1/(2πτ) ≈ {lg['separating_frequency_hz']:.3g} Hz would.")
            ps = ", ".join(_param_text(k, v) for k, v in f["parameters"].items()
                           if not isinstance(v["value"], (list, tuple)))
            L.append(f"   Parameters: {ps}.\n")
    elif rep["verdict"] == "mismatch":
        L.append("No effect of the catalog passes the tests (a significant and material held-out improvement over the "
                 "nominal with its own parameters refitted, a lower BIC, plausible and identifiable parameters).\n")
    for w in rep.get("withdrawn") or []:
        L.append(f"- Withdrawn: **{w['effect']}** — {w['reason']}")
    for w in rep.get("unidentifiable") or []:
        L.append(f"- Unidentifiable: **{w['effect']}** improves the held-out fit, but {w['reason']}.")
    if rep.get("withdrawn") or rep.get("unidentifiable"):
        L.append("")
    se = rep.get("nominal_shape_error") or {}
    if "decision" in se:
        L.append("## The nominal's own parameters (before any effect)\n")
        fac = se.get("equivalent_factors", {})
        dyn = se.get("dynamics", {})
        L.append("Refitting the nominal model's own parameters (every hysteresis weight, the polynomial, the offset"
                 + (", the lead dynamics" if dyn.get("adopted") else "") + f") on the fitted part: held-out "
                 f"{_nm(se['heldout_rmse_before'])} → {_nm(se['heldout_rmse_after'])}; "
                 + ("**a shape or parameter error of the nominal**, not missing physics" if se["detected"] else "not material")
                 + f" ({se['decision']})"
                 + (f" Equivalent factors: gain x{fac['gain']:.4f}, hysteresis width x{fac['hysteresis_width']:.4f}." if fac else "")
                 + " Every effect below was tested against this refitted nominal, with its parameters free.\n")
        for b in dyn.get("blocks", []) if dyn.get("adopted") else []:
            L.append(f"- {b['block']}: natural frequency {b['natural_freq_hz_before']:.4g} → {b['natural_freq_hz_after']:.4g} Hz, "
                     f"damping {b['damping_before']:.3g} → {b['damping_after']:.3g}")
        if dyn.get("adopted"):
            L.append("")
    pe = rep.get("parameter_error", {})
    if pe.get("detected"):
        p = pe["parameters"]
        L.append("## Parameter error\n")
        L.append(f"With the findings in the model, its own parameters refitted still remove part of the mismatch "
                 f"({pe['decision']}; ΔBIC = {pe['delta_bic']:.4g}): gain x{p['gain_factor']['value']:.4f}, hysteresis width "
                 f"x{p['hysteresis_width_factor']['value']:.4f} (equivalent factors of the refitted weights). This is a "
                 "parameter error, not missing physics; the refitted weights and polynomial are in augmented.yaml.\n")
    jt = rep.get("joint_test")
    if jt:
        L.append(f"The findings together against the refitted nominal on held-out data: {jt['decision']}\n")
    if rep["verdict"] == "mismatch":
        L.append("## Where the residual exceeds the noise\n")
        w = mm["time_windows"][:5]
        if w:
            L.append("Time windows: " + "; ".join(f"{x['start_s']:.3g}-{x['end_s']:.3g} s ({_nm(x['rms_um'])} rms)" for x in w) + ".")
        b = mm["frequency_bands"][:5]
        if b:
            L.append("Frequency bands: " + "; ".join(f"{x['lo_hz']:.4g}-{x['hi_hz']:.4g} Hz (peak {x['peak_hz']:.4g} Hz, "
                                                     f"+{x['excess_db']:.0f} dB)" for x in b) + ".")
        r = mm["operating_ranges"][:5]
        if r:
            L.append("Operating ranges: " + "; ".join(f"{x['from_um']:.3g}-{x['to_um']:.3g} µm {x['direction']} "
                                                      f"({_nm(x['rms_um'])} rms)" for x in r) + ".")
        L.append("")
    u = rep.get("unexplained")
    if u:
        L.append("## What remains\n")
        L.append(f"Held-out residual after the findings: {_nm(u['heldout_rmse_um'])} rms, of which "
                 f"{_nm(u['structured_rms_um'])} above the noise ({100 * u['structured_fraction_of_nominal']:.0f} % of the "
                 f"nominal model's structured error); {'white' if u['white'] else 'not white'} "
                 f"(Ljung-Box p = {u['ljung_box_p']:.3g}).\n")
        if u.get("augmented_worse_than_nominal_on_heldout"):
            L.append(f"**Warning:** on the held-out data the augmented model ({_nm(u['heldout_rmse_um'])} rms) is worse than "
                     f"the nominal model as it was ({_nm(u['heldout_rmse_nominal_um'])}).  Each finding improved on the "
                     "model before it, but what the fitted part asks for (refitted nominal parameters above all) does "
                     "not carry over: the fitted and the held-out data disagree, e.g. other amplitudes or operating "
                     "conditions that the catalog does not describe.  Treat the findings as describing the fitted "
                     "record only.\n")
    if rep.get("ambiguous"):
        L.append("Ambiguous groups: " + "; ".join(" / ".join(g) for g in rep["ambiguous"]) + ".\n")
    L.append("## Figures\n")
    L.append("![residual over time](residual.png)\n\n![residual spectrum](spectrum.png)\n\n![held-out fit](heldout.png)\n")
    s = rep["segments"]
    tested = (f"tested on the held-out file {s['heldout_file']} (after a {s['junction_s']:.3g} s junction"
              + (f", its first {s['heldout_file_skipped_s']:.3g} s skipped" if s["heldout_file_skipped_s"] > 0 else "")
              + ", its own sensor offset)") if "heldout_file" in s else \
        f"tested on {s['heldout_s'][0]:.3g}-{s['heldout_s'][1]:.3g} s"
    L.append(f"Fitted on {s['fit_s'][0]:.3g}-{s['fit_s'][1]:.3g} s, {tested}"
             + (f" (first {s['skipped_s']:.3g} s skipped: unknown initial hysteresis state)" if s["skipped_s"] > 0 else "")
             + f"; run time {rep['timing_s'].get('total_s', 0):.2f} s.\n")
    return "\n".join(L)


def _param_text(k, v) -> str:
    u = f" {v['unit']}" if v.get("unit") and v["unit"] != "-" else ""
    ci = v.get("ci95")
    t = f"{k} = {v['value']:.4g}{u}"
    if ci:
        t += f" (95 % CI {ci[0]:.4g} to {ci[1]:.4g}{u})"
    return t


    return None


def figures(dg, rep: dict, outdir: Path):
    # lazy: matplotlib (and scipy.signal: only the figures need them; --no-figures never imports them)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy import signal

    A = dg.arrays
    t = A["t"]
    ev = A["ev"]
    fs = dg.fs
    sigma = A["sigma"]
    # held-out rows that do not count (a held-out file's junction and warm-up): gaps in the plots, zeros
    # in the spectra
    counted = np.ones(len(t), dtype=bool)
    counted[A["ho"]] = dg.ho_valid
    r0w = np.where(counted, A["d"] - A["d_nom"], 0.0)
    r1w = np.where(counted, A["d"] - A.get("d_final", A["d_nom"]), 0.0)
    r0 = np.where(counted, r0w, np.nan)
    r1 = np.where(counted, r1w, np.nan)
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.plot(t[ev], r0[ev] * 1e3, lw=0.5, color="tab:red", label="residual, nominal model")
    if "d_final" in A:
        ax.plot(t[ev], r1[ev] * 1e3, lw=0.5, color="tab:blue", label="residual, augmented model")
    for w in rep["mismatch"]["time_windows"]:
        ax.axvspan(w["start_s"], w["end_s"], color="orange", alpha=0.15)
    ax.axhline(2 * sigma * 1e3, color="k", lw=0.6, ls="--")
    ax.axhline(-2 * sigma * 1e3, color="k", lw=0.6, ls="--", label="±2σ noise")
    ax.axvline(t[A["ho"].start], color="g", lw=1.0, label="held-out from here")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("d - d_sim (nm)")
    ax.set_title("Residual over time (flagged windows shaded)")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(outdir / "residual.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.6))
    nper = int(min(4096, max(64, (ev.stop - ev.start) // 8)))
    f, P0 = signal.welch(r0w[ev] - r0w[ev].mean(), fs=fs, nperseg=nper)
    ax.loglog(f[1:], P0[1:], lw=0.7, color="tab:red", label="nominal model")
    if "d_final" in A:
        _, P1 = signal.welch(r1w[ev] - r1w[ev].mean(), fs=fs, nperseg=nper)
        ax.loglog(f[1:], P1[1:], lw=0.7, color="tab:blue", label="augmented model")
    ax.axhline(sigma**2 * 2 / fs, color="k", ls="--", lw=0.7, label="noise floor")
    for b in rep["mismatch"]["frequency_bands"]:
        ax.axvspan(max(b["lo_hz"], f[1]), b["hi_hz"], color="orange", alpha=0.15)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("PSD (µm²/Hz)")
    ax.set_title("Residual spectrum (flagged bands shaded)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(outdir / "spectrum.png", dpi=110)
    plt.close(fig)

    ho = A["ho"]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    a1.plot(t[ho], A["d"][ho], lw=0.6, color="k", label="recorded")
    a1.plot(t[ho], A["d_nom"][ho], lw=0.6, color="tab:red", label="nominal model")
    if "d_final" in A:
        a1.plot(t[ho], A["d_final"][ho], lw=0.6, color="tab:blue", ls="--", label="augmented model")
    a1.set_ylabel("d (µm)")
    a1.legend(fontsize=7)
    a1.set_title(f"Held-out data: RMSE {rep['mismatch']['nominal_rmse_heldout_um'] * 1e3:.3g} nm -> "
                 f"{rep.get('final', {}).get('heldout_rmse_um', rep['mismatch']['nominal_rmse_heldout_um']) * 1e3:.3g} nm")
    a2.plot(t[ho], r0[ho] * 1e3, lw=0.5, color="tab:red")
    if "d_final" in A:
        a2.plot(t[ho], r1[ho] * 1e3, lw=0.5, color="tab:blue")
    a2.set_ylabel("residual (nm)")
    a2.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(outdir / "heldout.png", dpi=110)
    plt.close(fig)
