"""The commands' MIMO paths (issue 16): ``piezo-identify --mimo U.npy Y.npy ...`` and ``piezo-sim predict
MODEL --mimo U.npy Y.npy``, on arrays in nonlinearbenchmark.org's layout (samples, channels,
realisations, periods).  The model's units are the data's (``--input-unit`` V, ``--output-unit``, default
m for MIMO data as the benchmark stores it); the benchmark figure is printed in µm.

Errors are one line ``PROG: error: ...`` and exit code 1, with nothing written.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from piezo_control.core.mimo_modelfile import MimoModel, dump_mimo_model, load_mimo_model
from piezo_control.core.modelfile import ModelFileError
from piezo_control.tools.identification.data import OUTPUT_UNITS, DataError
from piezo_control.tools.identification.mimo_fit import STRUCTURES, identify_mimo, load_pair, score
from piezo_control.tools.outputs import check_output_files, output_files

DEFAULT_OUTPUT_UNIT = "m"


def add_mimo_options(ap, identify: bool) -> None:
    g = ap.add_argument_group("MIMO arrays (issue 16: (samples, channels, realisations, periods), u in V)")
    g.add_argument("--mimo", nargs=2, action="append", metavar=("U.npy", "Y.npy"),
                   help="a pair of input / output arrays" + (" (repeat for more levels)" if identify else ""))
    if identify:
        g.add_argument("--order", type=int, default=28, help="the linear block's state dimension (default 28)")
        g.add_argument("--thresholds", type=float, nargs="+", metavar="V",
                       help="hysteresis+linear-mimo: the play operators' thresholds in V (default: 7 geometric from "
                            "2 %% to 60 %% of the largest |u|)")
        g.add_argument("--iterations", type=int, default=None,
                       help="hysteresis+linear-mimo: alternations of the weights' and the linear block's fits (default "
                            "3); hysteresis-feedback+linear-mimo: Levenberg-Marquardt steps (default 22)")
    else:
        g.add_argument("--init-samples", type=int, default=100, metavar="N",
                       help="samples at each record's start left out of the RMSE (the benchmark's n_init, default 100)")


def _name(path) -> str:
    return Path(path).stem


def identify_main(a, prog: str = "piezo-identify") -> int:
    """``piezo-identify --mimo ...``: fit, write MODEL.yaml (and --report-json) all or nothing."""
    unit = a.output_unit or DEFAULT_OUTPUT_UNIT
    try:
        if a.data:
            raise DataError("--mimo takes the arrays; give no DATA beside it")
        if a.structure.strip().lower() not in STRUCTURES:
            raise DataError(f"--mimo: unknown structure {a.structure!r} (known: {', '.join(STRUCTURES)})")
        if a.sample_rate is None:
            raise DataError("--mimo: --sample-rate HZ is needed (the arrays hold no time)")
        if a.input_unit != "V":
            raise DataError("--mimo: the arrays' input must be in V (--input-unit V)")
        if a.order < 1:
            raise DataError(f"--order must be a positive integer (got {a.order})")
        if a.iterations is not None and a.iterations < 1:
            raise DataError(f"--iterations must be a positive integer (got {a.iterations})")
        check_output_files(a.out, *([a.report_json] if a.report_json else []))
        records = []
        for up, yp in a.mimo:
            rec = load_pair(up, yp)
            rec.name = _name(yp)
            records.append(rec)
        nu = records[0].u.shape[1]
        pooled = sum(r.u.shape[2] for r in records)
        if pooled < nu:
            raise DataError(f"{pooled} realisations in all cannot separate {nu} inputs")
        fit = identify_mimo(records, a.structure, order=a.order, thresholds=a.thresholds, iterations=a.iterations,
                            fs=a.sample_rate)
    except (DataError, ModelFileError, ValueError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    model = MimoModel(fit.model.blocks, a.sample_rate, {"input": "V", "output": unit})
    rep = dict(fit.report)
    rep["train_rmse_um"] = {k: v * OUTPUT_UNITS[unit] for k, v in rep.pop("train_rmse").items()}
    rep["data"] = [[str(u), str(y)] for u, y in a.mimo]
    name = a.name or f"identified-{fit.structure}"
    try:
        with output_files(a.out, *([a.report_json] if a.report_json else [])) as tmps:
            dump_mimo_model(model, tmps[0], name, identification=rep)
            if a.report_json:
                Path(tmps[1]).write_text(json.dumps(rep, indent=1))
    except (OSError, ValueError) as exc:
        msg = f"cannot write {exc.filename}: {exc.strerror}" if isinstance(exc, OSError) and exc.filename else exc
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 1
    if not a.quiet:
        print(f"{fit.structure}, order {a.order}, lines {rep['lines'][0]}..{rep['lines'][1]} "
              f"({rep['lines'][2]} excited), fit {rep['fit_s']:.1f} s")
        for k, v in rep["train_rmse_um"].items():
            print(f"  training RMSE on {k}: {v:.4f} µm (the benchmark's figure)")
        print(f"wrote {a.out}")
    return 0


def predict_main(a, prog: str = "piezo-sim") -> int:
    """``piezo-sim predict MODEL --mimo U Y``: the benchmark's RMSE per output and the figure; --out PRED.npz
    (``y_pred`` in the arrays' layout and unit, ``--output-unit``, default m)."""
    try:
        if a.data is not None:
            raise DataError("--mimo takes the arrays; give no DATA beside it")
        if len(a.mimo) != 1:
            raise DataError("predict takes one --mimo pair")
        model = load_mimo_model(a.model)
        scale = OUTPUT_UNITS[a.output_unit or DEFAULT_OUTPUT_UNIT] / OUTPUT_UNITS[model.units["output"]]   # data -> model unit
        rec = load_pair(*a.mimo[0], output_scale=scale)
        if rec.u.shape[1] != model.nu or rec.y.shape[1] != model.ny:
            raise DataError(f"the arrays have {rec.u.shape[1]} inputs and {rec.y.shape[1]} outputs, the model "
                            f"{model.nu} and {model.ny}")
        if not 0 <= a.init_samples < rec.u.shape[0]:
            raise DataError(f"--init-samples must be 0..{rec.u.shape[0] - 1} (got {a.init_samples})")
        if a.out:
            check_output_files(a.out)
        s = score(model, rec, n_init=a.init_samples)
        if a.out:
            with output_files(a.out) as (tmp,):
                with open(tmp, "wb") as f:
                    np.savez(f, y_pred=s["y_pred"] / scale, rmse_um=s["rmse"] * OUTPUT_UNITS[model.units["output"]],
                             per_output_um=s["per_output"] * OUTPUT_UNITS[model.units["output"]])
    except (DataError, ModelFileError, ValueError, OSError) as exc:
        msg = f"cannot write {exc.filename}: {exc.strerror}" if isinstance(exc, OSError) and exc.filename else exc
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 1
    k = OUTPUT_UNITS[model.units["output"]]
    for j, v in enumerate(s["per_output"]):
        print(f"output {j + 1}: RMSE {v * k:.4f} µm")
    print(f"benchmark RMSE: {s['rmse'] * k:.4f} µm (per output after the first {a.init_samples} samples, averaged over "
          f"{rec.u.shape[2]} realisations x {rec.u.shape[3]} periods, then over {model.ny} outputs)")
    if a.out:
        print(f"wrote {a.out}")
    return 0


__all__ = ["add_mimo_options", "identify_main", "predict_main"]
