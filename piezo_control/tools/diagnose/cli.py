"""piezo-diagnose DATA --model MODEL.yaml [--out DIR] [--time COL --input COL --output COL --sample-rate HZ]
piezo-diagnose --mimo U.npy Y.npy [--mimo U2.npy Y2.npy ...] --model LINEAR.yaml --sample-rate HZ [--out DIR]

Replays a recording's input through a plant model, compares with the recorded output, locates the
mismatch, names the physics the model leaves out (the catalog of piezo_control.core.blocks.effects), fits it
and shows the fit improve on held-out data.  Writes DIR/report.json, DIR/report.md, DIR/residual.png,
DIR/spectrum.png, DIR/heldout.png and DIR/augmented.yaml (the model with the missing physics added;
the plant node and piezo-sim load it as they are).  With ``--mimo``: the multi-axis diagnosis of
periodic multisine arrays against a linear MIMO model (piezo_control.tools.diagnose.mimo_report).

Errors (a recording or model that cannot be used, columns that do not exist, NaN, a wrong sample
rate, an input that never moves, a record too short): one line ``piezo-diagnose: error: ...`` on
stderr, exit code 1, nothing written in DIR (everything is written to a temporary directory first
and moved in at the end); a bad argument is one such line too.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from piezo_control.core.blocks.effects import EFFECT_NAMES
from piezo_control.core.modelfile import ModelFileError, dump_model, load_model
from piezo_control.tools.cli_util import ArgumentParser, Interrupt, nonnegative, nonnegative_int, positive, positive_int
from piezo_control.tools.diagnose.engine import DiagnoseError, Options, diagnose
from piezo_control.tools.diagnose.mimo_report import run as run_mimo
from piezo_control.tools.diagnose.report import figures, markdown, write_json
from piezo_control.tools.identification.data import Columns, DataError, load_record
from piezo_control.tools.outputs import check_output_dir, output_dir
from piezo_control.tools.parallel import usable_cores

OUTPUTS = ("report.json", "report.md", "residual.png", "spectrum.png", "heldout.png", "augmented.yaml")


def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog="piezo-diagnose", description=__doc__.split("\n\n")[1].replace("\n", " "))
    ap.add_argument("data", metavar="DATA", nargs="?", help="recording: bag dir/.mcap, .csv, .dat, .npy, .npz")
    ap.add_argument("--model", required=True, metavar="MODEL.yaml", help="the simulation's plant model (preset or identified)")
    ap.add_argument("--out", default="diagnosis", metavar="DIR", help="output directory (default ./diagnosis)")
    g = ap.add_argument_group("columns")
    g.add_argument("--time", metavar="COL", help="time column [s] (name or 1-based number; default 't' if present)")
    g.add_argument("--input", metavar="COL", help="input u [V] (default 'u'; bags: /piezo/u)")
    g.add_argument("--output", metavar="COL", help="output d [µm] (default 'd'; bags: /piezo/displacement)")
    g.add_argument("--sample-rate", metavar="HZ", type=positive, help="sample rate (needed without a time column)")
    g.add_argument("--input-unit", default="V", choices=["V", "mV"])
    g.add_argument("--output-unit", default=None, choices=["um", "nm", "mm", "m"], help="default um; m for --mimo arrays")
    g = ap.add_argument_group("MIMO arrays (issue 16: (samples, channels, realisations, periods), u in V)")
    g.add_argument("--mimo", nargs=2, action="append", metavar=("U.npy", "Y.npy"),
                   help="the diagnosed pair; repeated: the others are held out (default: half the realisations)")
    g.add_argument("--reference", nargs=2, action="append", metavar=("U.npy", "Y.npy"),
                   help="the records the nominal was identified on (the amplitude dependence FRM against FRM)")
    g = ap.add_argument_group("diagnosis")
    g.add_argument("--alpha", type=float, default=0.01, help="family-wise significance level (default 0.01)")
    g.add_argument("--heldout-fraction", type=float, default=0.5, help="last part of the record held out (default 0.5)")
    g.add_argument("--heldout", metavar="FILE",
                   help="a second recording (same columns) held out whole; DATA is then fitted whole")
    g.add_argument("--skip", type=nonnegative, metavar="S", help="seconds skipped at the start (default: automatic)")
    g.add_argument("--max-effects", type=nonnegative_int, default=3, help="most effects added by forward selection (default 3)")
    g.add_argument("--effects", metavar="A,B,..", help="only these catalog effects (default: all of them)")
    g.add_argument("--any-rate", action="store_true",
                   help="simulate the model at the record's rate even if it differs from the model's sample_rate_hz")
    g.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="processes the candidate effects are fitted in (default: the usable cores, "
                        f"{usable_cores()} here); the results do not depend on it")
    g.add_argument("--no-figures", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    return ap


def run(a) -> int:
    if a.mimo:
        return run_mimo(a)
    if a.reference:
        print("piezo-diagnose: error: --reference goes with --mimo", file=sys.stderr)
        return 1
    if a.data is None:
        print("piezo-diagnose: error: give the recording DATA, or --mimo U.npy Y.npy for multi-axis arrays", file=sys.stderr)
        return 1
    if a.output_unit is None:
        a.output_unit = "um"
    out = Path(a.out)
    try:
        if not 0.1 <= a.heldout_fraction <= 0.9:
            raise DiagnoseError("--heldout-fraction must be between 0.1 and 0.9")
        if not 0 < a.alpha < 0.5:
            raise DiagnoseError("--alpha must be between 0 and 0.5")
        effects = tuple(EFFECT_NAMES)
        if a.effects:
            effects = tuple(e.strip() for e in a.effects.split(",") if e.strip())
            bad = [e for e in effects if e not in EFFECT_NAMES]
            if not effects:
                raise DiagnoseError(f"--effects names no effect (known: {', '.join(EFFECT_NAMES)})")
            if bad:
                raise DiagnoseError(f"unknown effect(s) {', '.join(bad)} (known: {', '.join(EFFECT_NAMES)})")
        check_output_dir(out)
        model = load_model(a.model)
        cols = Columns(time=a.time, input=a.input, output=a.output, amplified="none", sample_rate=a.sample_rate,
                       input_unit=a.input_unit, output_unit=a.output_unit)
        rec = load_record(a.data, cols)
        mfs = float(model.get("sample_rate_hz", rec.fs))
        if abs(rec.fs - mfs) > 0.01 * mfs and not a.any_rate:
            raise DiagnoseError(f"{a.data}: sampled at {rec.fs:g} Hz but the model {a.model} is for {mfs:g} Hz "
                                "(check --sample-rate / the time column, or pass --any-rate)")
        held = None
        if a.heldout:
            held = load_record(a.heldout, cols)           # its rate is checked by the diagnosis
        opts = Options(alpha=a.alpha, heldout_fraction=a.heldout_fraction, skip_s=a.skip, max_effects=a.max_effects,
                       effects=effects, jobs=a.jobs or usable_cores())
        rep, aug, dg = diagnose(rec, model, opts, heldout=held)
        rep["data"] = {"source": str(a.data), "samples": rec.n, "fs_hz": rec.fs, "columns": rec.columns}
        if held is not None:
            rep["data"]["heldout"] = {"source": str(a.heldout), "samples": held.n, "fs_hz": held.fs}
        rep["model"] = str(a.model)
        with output_dir(out):         # the directories it makes go again if anything below fails
            tmp = Path(tempfile.mkdtemp(prefix=".piezo-diagnose-", dir=out))
            try:
                dump_model(aug, tmp / "augmented.yaml")
                load_model(tmp / "augmented.yaml")          # loadable as written (raises ModelFileError otherwise)
                write_json(rep, tmp / "report.json")
                (tmp / "report.md").write_text(markdown(rep, str(a.data), str(a.model)))
                if not a.no_figures:
                    figures(dg, rep, tmp)
                for name in OUTPUTS:
                    if (tmp / name).exists():
                        os.replace(tmp / name, out / name)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    except (DataError, ModelFileError, DiagnoseError, ValueError, OSError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"piezo-diagnose: error: {msg}", file=sys.stderr)
        return 1
    if not a.quiet:
        print(summary(rep, out))
    return 0


def summary(rep: dict, out: Path) -> str:
    mm = rep["mismatch"]
    L = [f"verdict: {rep['verdict']} (global test p = {mm['global_test']['p_value']:.3g}); noise floor "
         f"{mm['noise_floor_um'] * 1e3:.3g} nm, nominal RMSE {mm['nominal_rmse_um'] * 1e3:.4g} nm"]
    for f in rep["findings"]:
        amb = f" (ambiguous with {', '.join(f['ambiguous_with'])})" if f["ambiguous_with"] else ""
        L.append(f"  {f['effect']}{amb}: held-out RMSE {f['heldout_rmse_before'] * 1e3:.4g} -> "
                 f"{f['heldout_rmse_after'] * 1e3:.4g} nm, held-out t = {f['evidence']['heldout_t']:.4g} "
                 f"(Holm p = {f['evidence']['p_holm']:.3g}), {100 * f['evidence']['structured_fraction_removed']:.3g} % of the "
                 f"structured error removed")
        L.append(f"    {f['summary']}")
        for g in f.get("also", []):
            L.append(f"    with {g['effect']} in the same model (this record cannot tell {f['effect']} from {g['effect']}): "
                     f"{g['summary']}")
    se = rep.get("nominal_shape_error") or {}
    if se.get("detected"):
        L.append(f"  nominal_shape_error: the nominal's own parameters refitted: held-out {se['heldout_rmse_before'] * 1e3:.4g} -> "
                 f"{se['heldout_rmse_after'] * 1e3:.4g} nm (t = {se['t_statistic']:.4g})")
    for w in rep.get("withdrawn") or []:
        L.append(f"  withdrawn: {w['effect']} (the joint model does not beat the refitted nominal on held-out data)")
    for w in rep.get("unidentifiable") or []:
        L.append(f"  unidentifiable: {w['effect']}: {w['reason'][:160]}")
    pe = rep.get("parameter_error", {})
    if pe.get("detected"):
        p = pe["parameters"]
        L.append(f"  parameter_error: gain x{p['gain_factor']['value']:.4f}, width x{p['hysteresis_width_factor']['value']:.4f}, "
                 f"cubic x{p['cubic_factor']['value']:.4f}")
    u = rep.get("unexplained") or {}
    if u.get("augmented_worse_than_nominal_on_heldout"):
        L.append(f"  warning: the augmented model is worse than the nominal on the held-out data "
                 f"({u['heldout_rmse_um'] * 1e3:.4g} vs {u['heldout_rmse_nominal_um'] * 1e3:.4g} nm): the fitted and held-out "
                 "data disagree (see report.md)")
    L.append(f"wrote {out}/report.json, report.md, figures, augmented.yaml ({rep['timing_s'].get('total_s', 0):.2f} s)")
    return "\n".join(L)


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    # the outputs are moved into DIR only at the very end (and a DIR made here is removed): an interrupted
    # run has written nothing
    return Interrupt("piezo-diagnose: interrupted: nothing written").run(run, a)


if __name__ == "__main__":
    sys.exit(main())
