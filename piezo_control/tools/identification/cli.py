"""piezo-identify DATA [DATA ...] --structure STRUCT --out MODEL.yaml [--time COL --input COL --output COL
                  --sample-rate HZ]
piezo-identify --mimo U.npy Y.npy [--mimo U2.npy Y2.npy ...] --sample-rate HZ
               --structure linear-mimo|hysteresis+linear-mimo --out MODEL.yaml [--order 28]

Identifies a plant model (seed 000 §2.4) from recordings and writes a ``piezo-model/1`` file that the
``plant`` node, ``piezo-sim`` and the ``feedforward`` node load as they are.  DATA: a bag directory (or
.mcap) from the recorder, a CSV with a header row (default columns t [s], u [V], d [µm], and U [V]
when present), a headerless numeric table (.dat; columns by 1-based number), .npy (2-D) or .npz.
The slow sine and the sweep may be two DATA or one after the other in one file.  STRUCT: ``mpi``,
``amplifier+mpi`` or ``amplifier+mpi+pea`` (see piezo_control.tools.identification.pipeline), or seed
001's inverses ``raio+dbpnn`` and ``mrpi`` (the first DATA fitted, the others validation; see
piezo_control.tools.identification.rate_dependent), seed 004's ``mpi-one-sided-inverse``, seed 003's
Hammerstein ``bouc-wen+linear`` (the first DATA a quasi-static record from rest, the second a sweep; see
piezo_control.tools.identification.bouc_wen_fit), or seed 002's ``preisach-lssvm`` (forward and inverse;
the first ``--fit-records`` DATA fitted, the others held out; the sidecars MODEL.forward.npz and
MODEL.inverse.npz are written beside MODEL.yaml; see piezo_control.tools.identification.lssvm_fit).
With ``--mimo``, arrays in nonlinearbenchmark.org's layout (samples, channels, realisations, periods) of
periodic multisines give a multi-axis model (see piezo_control.tools.identification.mimo_fit).

Errors (missing column, NaN, too few samples, non-uniform time, an input that does not excite the
model, ...): one line ``piezo-identify: error: ...`` on stderr, exit code 1, and no model file
(the outputs are checked first and written all or nothing, at the end); a bad argument is one
such line too.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from piezo_control.tools.cli_util import ArgumentParser, Interrupt, finite, positive, positive_int
from piezo_control.core.modelfile import ModelFileError, dump_model
from piezo_control.tools.outputs import check_output_files, output_files
from piezo_control.tools.identification.data import Columns, DataError, load_record
from piezo_control.tools.identification.lssvm_fit import sidecar_names, write_model_with_sidecars
from piezo_control.tools.identification.mimo_fit import STRUCTURES as MIMO_STRUCTURES
from piezo_control.tools.identification.pipeline import STRUCTURES, Options, format_report, identify
from piezo_control.tools.mimo_cli import add_mimo_options, identify_main


def add_column_options(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("columns and units")
    g.add_argument("--time", metavar="COL", help="time column [s] (name or 1-based number; default 't' if present)")
    g.add_argument("--input", metavar="COL", help="input u [V] (default 'u'; bags: /piezo/u)")
    g.add_argument("--output", metavar="COL", help="output d [µm] (default 'd'; bags: /piezo/displacement)")
    g.add_argument("--amplified", metavar="COL",
                   help="amplified voltage U [V] (default 'U' / /piezo/amplified_voltage when present; 'none' to ignore)")
    g.add_argument("--sample-rate", metavar="HZ", type=positive, help="sample rate (needed without a time column)")
    g.add_argument("--input-unit", default="V", choices=["V", "mV", "kV"], help="the data's input unit (default V)")
    g.add_argument("--output-unit", default=None, choices=["um", "nm", "mm", "m"],
                   help="the data's output unit (default um; m for --mimo arrays)")


def columns_of(a) -> Columns:
    return Columns(time=a.time, input=a.input, output=a.output, amplified=a.amplified, sample_rate=a.sample_rate,
                   input_unit=a.input_unit, output_unit=a.output_unit or "um")


def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog="piezo-identify", description=__doc__.split("\n\n")[1].replace("\n", " "))
    ap.add_argument("data", nargs="*", metavar="DATA", help="recording(s): bag dir/.mcap, .csv, .dat, .npy, .npz")
    ap.add_argument("--structure", required=True, metavar="STRUCT",
                    help=f"model family: {', '.join(STRUCTURES)}; with --mimo: {', '.join(MIMO_STRUCTURES)}")
    ap.add_argument("--out", required=True, metavar="MODEL.yaml")
    add_column_options(ap)
    add_mimo_options(ap, identify=True)
    g = ap.add_argument_group("model")
    g.add_argument("--operators", type=positive_int, default=None,
                   help="backlash operators (default 10, as seed 000); preisach-lssvm: stop operators (default 55)")
    g.add_argument("--poly-order", type=positive_int, default=5, help="highest odd polynomial order (default 5)")
    g.add_argument("--amplifier-gain", type=positive,
                   help="amplifier gain k1 to assume when U is not recorded (default: PEA limit / input limit, 15)")
    g.add_argument("--input-limits", type=finite, nargs=2, metavar=("LO", "HI"), default=[0.0, 10.0],
                   help="amplifier input range written to the model (V, default 0 10)")
    g.add_argument("--pea-limits", type=finite, nargs=2, metavar=("LO", "HI"),
                   help="PEA voltage range (V, default k1 x the input range)")
    g.add_argument("--name", help="model name (default identified-STRUCT)")
    g.add_argument("--model-units", nargs=2, metavar=("IN", "OUT"), default=None,
                   help="mpi-one-sided-inverse: the model's units, e.g. kV mm (default: the data's units)")
    g = ap.add_argument_group("seed 004 (mpi-one-sided-inverse: the first DATA fitted, the others validation)")
    g.add_argument("--output-range", type=finite, nargs=2, metavar=("LO", "HI"),
                   help="mpi-one-sided-inverse: the displacement range written to the model (model units; "
                        "default: the fitted record's)")
    g = ap.add_argument_group("seed 001 (raio+dbpnn, mrpi: the first DATA fitted, the others validation)")
    g.add_argument("--hidden", type=positive_int, default=10, help="raio+dbpnn: hidden units (default 10, Table 1)")
    g.add_argument("--raio-d1", type=positive, default=0.12, help="raio+dbpnn: RAIO growth factor d1 (default 0.12)")
    g.add_argument("--raio-d2", type=positive, default=0.18, help="raio+dbpnn: RAIO dilatation factor d2 (default 0.18)")
    g.add_argument("--seed", type=int, default=0, help="raio+dbpnn: seed of the initial weights; bouc-wen+linear: "
                   "of the differential evolution (default 0)")
    g = ap.add_argument_group("seed 002 (preisach-lssvm)")
    g.add_argument("--fit-records", type=positive_int, metavar="N",
                   help="the first N DATA are fitted, the others held out (default: all but the last)")
    g.add_argument("--folds", type=positive_int, help="cross-validation folds of the swarm's objective (default: one per "
                   "fitted record, at least 2)")
    g.add_argument("--pso-particles", type=positive_int, default=30, help="swarm population (default 30, Table 1)")
    g.add_argument("--pso-iterations", type=positive_int, default=100, help="swarm iterations (default 100, Table 1)")
    g.add_argument("--dynamics", metavar="MODEL.yaml", help="a model file whose linear blocks follow the hysteresis "
                   "(e.g. the stage's identified dynamics; seed 002 identifies G apart, with a 1 V chirp)")
    g.add_argument("--model-rate", type=positive, metavar="HZ",
                   help="the model file's sample rate (default: the --dynamics file's, else the data's)")
    g = ap.add_argument_group("segments")
    g.add_argument("--split-at", type=positive, metavar="S", help="one-file data: the sweep starts at S seconds")
    g.add_argument("--slow-max-hz", type=positive, default=5.0, help="local frequency up to which the input is the slow sine")
    ap.add_argument("--report-json", metavar="PATH", help="also write the report as JSON")
    ap.add_argument("--quiet", action="store_true", help="no report, no progress bar")
    return ap


def _sidecar_paths(a) -> list:
    if a.structure.strip().lower() != "preisach-lssvm":
        return []
    return [str(Path(a.out).with_name(n)) for n in sidecar_names(a.out)]


def run(a) -> int:
    if a.mimo:
        return identify_main(a)
    if a.output_unit is None:
        a.output_unit = "um"
    try:
        if not a.data:
            raise DataError("give the recording(s) DATA, or --mimo U.npy Y.npy for multi-axis arrays")
        # before the fit, not after it
        check_output_files(a.out, *_sidecar_paths(a), *([a.report_json] if a.report_json else []))
        cols = columns_of(a)
        records = [load_record(p, cols) for p in a.data]
        n_ops = a.operators if a.operators is not None else (55 if a.structure.strip().lower() == "preisach-lssvm" else 10)
        opts = Options(structure=a.structure, n_operators=n_ops, poly_order=a.poly_order,
                       amplifier_gain=a.amplifier_gain, input_limits=tuple(a.input_limits),
                       pea_limits=tuple(a.pea_limits) if a.pea_limits else None, split_at_s=a.split_at,
                       slow_max_hz=a.slow_max_hz, name=a.name, progress=(not a.quiet) and sys.stderr.isatty(),
                       hidden=a.hidden, raio_d1=a.raio_d1, raio_d2=a.raio_d2, seed=a.seed,
                       output_range=tuple(a.output_range) if a.output_range else None,
                       model_units=tuple(a.model_units) if a.model_units else (a.input_unit, a.output_unit),
                       fit_records=a.fit_records, folds=a.folds, pso_particles=a.pso_particles,
                       pso_iterations=a.pso_iterations, dynamics=a.dynamics, model_rate_hz=a.model_rate)
        model, rep = identify(records, opts)
    except (DataError, ModelFileError, ValueError) as exc:
        print(f"piezo-identify: error: {exc}", file=sys.stderr)
        return 1
    def write_report(path):
        with open(path, "w") as f:
            json.dump(model["identification"], f, indent=1)

    try:
        sidecars = model.get("_sidecar_models")
        if sidecars:                           # the model, its sidecars and the report, all or nothing
            write_model_with_sidecars(model, a.out, *sidecars,
                                      extra=[(a.report_json, write_report)] if a.report_json else [])
        else:
            with output_files(a.out, *([a.report_json] if a.report_json else [])) as tmps:
                dump_model(model, tmps[0])
                if a.report_json:
                    write_report(tmps[1])
    except (OSError, ValueError) as exc:
        msg = f"cannot write {exc.filename}: {exc.strerror}" if isinstance(exc, OSError) and exc.filename else exc
        print(f"piezo-identify: error: {msg}", file=sys.stderr)
        return 1
    if not a.quiet:
        print(format_report(rep))
        print(f"wrote {a.out}")
    return 0


def main(argv=None) -> int:
    ap = build_parser()
    a = ap.parse_intermixed_args(argv)
    # the outputs are written all or nothing at the end: Ctrl-C during a fit (minutes for some structures)
    # leaves nothing, and says so in one line
    return Interrupt("piezo-identify: interrupted: nothing written").run(run, a)


if __name__ == "__main__":
    raise SystemExit(main())
