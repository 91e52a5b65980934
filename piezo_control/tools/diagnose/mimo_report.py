"""``piezo-diagnose --mimo U.npy Y.npy [--mimo HELDOUT_U HELDOUT_Y ...] --model LINEAR.yaml --out DIR``: the
MIMO diagnosis (``tools.diagnose.mimo``) as a command.  The first pair is diagnosed (fitted), the others
are held out; with one pair, half its realisations are held out.  ``--reference U Y``: the records the
nominal was identified on (the amplitude dependence is then measured FRM against FRM).

Writes DIR/report.json, DIR/report.md, DIR/residual_spectrum.png, DIR/hysteresis_loops.png (when
hysteresis is named) and DIR/augmented.yaml (when an effect is named: the nominal with it, a MIMO model
file ``piezo-sim predict --mimo`` runs), all or nothing.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from piezo_control.core.mimo_modelfile import MimoModel, dump_mimo_model, load_mimo_model
from piezo_control.core.modelfile import ModelFileError
from piezo_control.core.models.mimo import PlayHysteresisBank
from piezo_control.tools.diagnose.mimo import diagnose_mimo, loop_width, sine_loop, spectra
from piezo_control.tools.identification.data import OUTPUT_UNITS, DataError
from piezo_control.tools.identification.mimo_fit import load_pair, score
from piezo_control.tools.outputs import OutputError, check_output_dir, staged_dir


def markdown(rep: dict) -> str:
    k = rep["um_per_unit"]
    L = ["# MIMO diagnosis", "", f"Records: {rep['data']['diagnosed']}; held out: {rep['data']['heldout'] or 'half the realisations'}; "
         f"nominal: {rep['data']['model']}", "", f"**Verdict**: {rep['verdict']}", "",
         "## Noise and nonlinear distortion", "",
         "| output | noise RMS (um) | excited lines over noise (dB) | non-excited lines over noise (dB) |", "|---|---|---|---|"]
    n = rep["noise"][0]
    for j, v in enumerate(n["noise_rms_per_output"]):
        d = n["distortion_db_above_noise"]
        L.append(f"| {j + 1} | {v * k:.4g} | {n['excited_db_above_noise'][j]:.1f} | {'—' if d is None else f'{d[j]:.1f}'} |")
    L += ["", f"Non-excited lines: {n['non_excited_lines']} ({n['non_excited_band_hz']} Hz); distortion detected "
          f"(> 6 dB on an output): {n['distortion_detected']}.", "", "## Where the nominal's residual is", "",
          "| band (Hz) | residual over noise (dB), per output | share of the residual |", "|---|---|---|"]
    for b in rep["residual_bands"][0]:
        L.append(f"| {b['band_hz'][0]:g}-{b['band_hz'][1]:g} | " + ", ".join(f"{x:.1f}" for x in b["residual_db_above_noise"])
                 + " | " + ", ".join(f"{x:.2f}" for x in b["share_of_residual"]) + " |")
    a = rep["amplitude_dependence"][0]
    L += ["", f"## Amplitude dependence (against the {a['against']})", "",
          "| band (Hz) | diagonal gain per actuator | diagonal phase (rad) | largest off-diagonal | FRM change |",
          "|---|---|---|---|---|"]
    for b in a["bands"]:
        L.append(f"| {b['band_hz'][0]:g}-{b['band_hz'][1]:g} | " + ", ".join(f"{x:.4f}" for x in b["diagonal_gain"]) + " | "
                 + ", ".join(f"{x:+.4f}" for x in b["diagonal_phase_rad"]) + f" | {b['largest_off_diagonal']:.4f} | "
                 f"{b['frm_change']:.3f} |")
    if a["modes"]:
        L += ["", "| nominal mode (Hz) | record's BLA (Hz) | shift (%) | damping nominal / record |", "|---|---|---|---|"]
        L += [f"| {m['nominal_hz']:.1f} | {m['record_hz']:.1f} | {m['shift_percent']:+.2f} | {m['nominal_damping']:.4f} / "
              f"{m['record_damping']:.4f} |" for m in a["modes"]]
    L += ["", "## The catalog's effects (held-out RMSE, the benchmark's metric)", "",
          f"Nominal: {rep['nominal_heldout_rmse'] * k:.4f} um.", "",
          "| effect | held-out RMSE (um) | improvement | on every held-out realisation |", "|---|---|---|---|"]
    for c in rep["candidates"]:
        L.append(f"| {c['effect']} | {c['heldout_rmse'] * k:.4f} | {100 * c['improvement']:.2f} % | {c['improves_every_realisation']} |")
    f = rep["finding"]
    if f and f["effect"] == "hysteresis":
        L += ["", "| actuator | loop width (V) | at amplitude (V) | share of the held-out gain |", "|---|---|---|---|"]
        L += [f"| {x['actuator']} | {x['loop_width_V']:.4f} | {x['at_amplitude_V']:.3f} | {x['heldout_share']:.2f} |"
              for x in f["actuators"]]
    L += ["", f"Wall time {rep['wall_s']:.1f} s.", ""]
    return "\n".join(L)


def figures(rep: dict, rec, model, out: Path) -> None:
    import matplotlib       # lazy: matplotlib (only for the figures)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = rep["um_per_unit"]
    N = rec.y.shape[0]
    fs = rep["fs_hz"]
    f = np.fft.rfftfreq(N, 1 / fs)
    e = rec.y - score(model, rec)["y_pred"]
    E = np.sqrt(np.mean(np.abs(np.fft.rfft(e[:, :, :, -1], axis=0)) ** 2, axis=2)) * k
    Y, noise = spectra(rec)
    noise = np.sqrt(noise) * k
    out_ = np.sqrt(np.mean(np.abs(Y[..., -1]) ** 2, axis=2)) * k
    fig, axes = plt.subplots(rec.y.shape[1], 1, figsize=(9, 8), sharex=True)
    for j, ax in enumerate(np.atleast_1d(axes)):
        ax.semilogy(f, out_[:, j], "k", lw=0.4, label="measured output")
        ax.semilogy(f, E[:, j], lw=0.4, label="nominal's residual")
        ax.semilogy(f, noise[:, j], lw=0.4, label="noise (between periods)")
        nb = rep["noise"][0]["non_excited_band_hz"]
        if nb:
            ax.axvspan(nb[0], nb[1], color="0.85", zorder=0, label="non-excited lines")
        ax.set_ylabel(f"output {j + 1} (um)")
        ax.grid(alpha=0.3, which="both")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    np.atleast_1d(axes)[0].set_title("MIMO diagnosis: residual spectrum against the noise (last period, RMS over realisations)")
    np.atleast_1d(axes)[-1].set_xlabel("frequency (Hz)")
    fig.tight_layout()
    fig.savefig(out / "residual_spectrum.png", dpi=110)
    plt.close(fig)
    fnd = rep["finding"]
    if fnd and fnd["effect"] == "hysteresis":
        bank: PlayHysteresisBank = rep["_augmented"].blocks[0]
        fig, axes = plt.subplots(1, bank.nu, figsize=(11, 3.6))
        for j, ax in enumerate(np.atleast_1d(axes)):
            amp = fnd["actuators"][j]["at_amplitude_V"]
            ax.plot(*sine_loop(bank, j, amp))
            ax.set_title(f"actuator {j + 1}: width {loop_width(bank, j, amp):.3g} V")
            ax.set_xlabel(f"u{j + 1} (V)")
            ax.set_ylabel("h(u) - u (V)")
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "hysteresis_loops.png", dpi=110)
        plt.close(fig)


def _public(x):
    if isinstance(x, dict):
        return {k: _public(v) for k, v in x.items() if not str(k).startswith("_")}
    if isinstance(x, list):
        return [_public(v) for v in x]
    return x


def run(a, prog: str = "piezo-diagnose") -> int:
    t0 = time.perf_counter()
    try:
        if a.data is not None:
            raise DataError("--mimo takes the arrays; give no DATA beside it")
        if a.sample_rate is None:
            raise DataError("--mimo: --sample-rate HZ is needed (the arrays hold no time)")
        out = check_output_dir(Path(a.out))
        nominal = load_mimo_model(a.model)
        if abs(nominal.fs - a.sample_rate) > 1e-9 * a.sample_rate:
            raise DataError(f"the records are sampled at {a.sample_rate:g} Hz, the model {a.model} is for {nominal.fs:g} Hz")
        unit = nominal.units["output"]
        scale = OUTPUT_UNITS[a.output_unit or "m"] / OUTPUT_UNITS[unit]          # the data's unit to the model's
        recs = [load_pair(u, y, output_scale=scale) for u, y in a.mimo]
        for r, (u, y) in zip(recs, a.mimo):
            r.name = Path(y).stem
        ref = [load_pair(u, y, output_scale=scale) for u, y in (a.reference or [])]
        rep = diagnose_mimo(recs[:1], nominal, a.sample_rate, heldout=recs[1:] or None, reference=ref or None,
                            um_per_unit=OUTPUT_UNITS[unit])
        rep["um_per_unit"] = OUTPUT_UNITS[unit]
        rep["data"] = {"diagnosed": str(a.mimo[0]), "heldout": [str(p) for p in a.mimo[1:]],
                       "reference": [str(p) for p in (a.reference or [])], "model": str(a.model)}
        rep["wall_s"] = time.perf_counter() - t0
        with staged_dir(out) as tmp:
            (tmp / "report.json").write_text(json.dumps(_public(rep), indent=1) + "\n")
            (tmp / "report.md").write_text(markdown(rep))
            if not a.no_figures:
                figures(rep, recs[0], nominal, tmp)
            if rep.get("_augmented") is not None:
                aug = MimoModel(rep["_augmented"].blocks, nominal.fs, nominal.units)
                dump_mimo_model(aug, tmp / "augmented.yaml", f"{nominal.name or 'nominal'}+{rep['finding']['effect']}",
                                identification={"diagnosis": rep["verdict"]})
                load_mimo_model(tmp / "augmented.yaml")             # loadable as written
    except (DataError, ModelFileError, OutputError, ValueError, OSError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 1
    if not a.quiet:
        k = rep["um_per_unit"]
        print(f"verdict: {rep['verdict']}")
        for c in rep["candidates"]:
            print(f"  {c['effect']}: held-out RMSE {rep['nominal_heldout_rmse'] * k:.4f} -> {c['heldout_rmse'] * k:.4f} um "
                  f"({100 * c['improvement']:.2f} %)")
        print(f"wrote {out}/report.json, report.md, figures{', augmented.yaml' if rep.get('_augmented') is not None else ''} "
              f"({rep['wall_s']:.1f} s)")
    return 0


__all__ = ["figures", "markdown", "run"]
