"""piezo-sim: the offline engine.

    piezo-sim run CONFIG.yaml [...] [node.param:=value ...] [--duration S] --out DIR

runs the same scenario as ``piezo-launch`` without ROS and writes the same topics to DIR/bag/
(stamped k / sample_rate_hz), sample for sample what the lock-step graph records.

    piezo-sim predict MODEL.yaml DATA [--out PRED.csv] [--time COL --input COL --output COL --sample-rate HZ]

simulates a model file (any ``piezo-model/1``: a preset, or what ``piezo-identify`` wrote) on a
recording's input u, open loop from rest, and prints the prediction RMSE against the recorded d;
``--out`` writes ``t,u,d,d_pred``.  DATA and the column options are those of piezo-identify.  The
sensor offset: ``--offset fit`` (default) adds the least-squares constant (a sensor's offset is not a
property of the model), ``model`` the offset identified with the model
(``identification.output_offset_um``), ``none`` nothing; a model identified with ``output_sign -1``
is negated.  The hysteresis state at the start of a real record is unknown: ``--initial-state estimate``
(default) prepends the pre-history that fits the first samples best (``core.prehistory``, the estimate
piezo-diagnose uses), ``rest`` simulates from rest; ``--skip S`` leaves the first S seconds out of the
RMSE as well.

    piezo-sim predict MODEL.yaml --mimo U.npy Y.npy [--init-samples 100] [--out PRED.npz]

runs a MIMO model file (issue 16) on benchmark arrays (samples, channels, realisations, periods), each
realisation's periods in a row after one period of the known periodic input as warm-up, and prints
nonlinearbenchmark.org's RMSE per output and the figure to submit (µm); ``--out`` writes ``y_pred`` in the
arrays' own layout and unit.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from piezo_control.core.engine import run_scenario
from piezo_control.core.metrics import rmse
from piezo_control.core.cores import graph_units
from piezo_control.core.modelfile import ModelFileError, load_model
from piezo_control.core.plant import Plant
from piezo_control.core.prehistory import estimate as estimate_prehistory
from piezo_control.core.scenario import scenario_from_cli
from piezo_control.tools.bag import BagError, write_recording
from piezo_control.tools.cli_util import error_line, ArgumentParser, nonnegative, positive
from piezo_control.tools.identification.cli import add_column_options, columns_of
from piezo_control.tools.mimo_cli import add_mimo_options, predict_main
from piezo_control.tools.identification.data import DataError, load_record
from piezo_control.tools.outputs import check_output_dir, check_output_file, output_dir, output_files


def cmd_run(a) -> int:
    try:
        sc = scenario_from_cli(a.items, a.duration)
        out = check_output_dir(a.out)
        bag = out / "bag"
        if os.path.lexists(bag) and not a.overwrite:
            raise ModelFileError(f"{bag} exists (use --overwrite or another --out)")
        check_output_dir(bag)
        rec = run_scenario(sc, progress=sys.stderr.isatty())
        with output_dir(out):
            units, model = graph_units(sc.params)
            write_recording(rec, bag, overwrite=a.overwrite, units=units, model=model)   # replaced when complete
    except (ModelFileError, BagError, ValueError, OSError) as exc:
        return _error(exc)
    print(f"piezo-sim: {rec.n} samples in {rec.wall_s:.2f} s ({rec.n / rec.wall_s:.0f} samples/s), bag -> {bag}")
    return 0


def _error(exc) -> int:
    return error_line("piezo-sim", exc)


def cmd_predict(a) -> int:
    try:
        if a.out:
            check_output_file(a.out)
        model = load_model(a.model)
        rec = load_record(a.data, columns_of(a))
        plant = Plant(model, sample_rate_hz=rec.fs)
        ident = model.get("identification") or {}
        sign = float(ident.get("output_sign", 1))
        if sign not in (1.0, -1.0):
            raise ModelFileError(f"{a.model}: identification.output_sign must be 1 or -1")
        k0 = int(round(a.skip * rec.fs))
        if k0 >= rec.n - 1:
            raise DataError(f"--skip {a.skip:g} s leaves no samples of the {rec.duration_s:.3g} s record")
        span = float(np.ptp(rec.d[k0:]))
        if span == 0.0:
            raise DataError(f"{a.data}: the output is constant after --skip {a.skip:g} s: nothing to compare")
        def simulate(u_ext, n=None):
            pl = Plant(model, sample_rate_hz=rec.fs)
            d0, _ = pl.initial_output()
            n = len(u_ext) if n is None else int(n)
            d_model, _ = pl.run(u_ext[:n - 1])
            return sign * np.concatenate([[d0], d_model])

        prefix = np.zeros(0)
        state = "from rest"
        if a.initial_state == "estimate":
            lo, hi = float(plant.u_min), float(plant.u_max)
            ph = estimate_prehistory(simulate, rec.u, rec.d, rec.fs, lo if np.isfinite(lo) else 0.0,
                                     hi if np.isfinite(hi) else float(np.max(rec.u)), start=k0)
            prefix = ph.prefix
            state = f"initial state estimated: {ph.label}"
        d_pred = simulate(np.concatenate([prefix, rec.u]))[len(prefix):]
        if a.offset == "fit":
            offset = float(np.mean(rec.d[k0:] - d_pred[k0:]))
        elif a.offset == "model":
            offset = float(ident.get("output_offset_um", 0.0))
        else:
            offset = 0.0
        d_pred = d_pred + offset
        err = rmse(rec.d[k0:], d_pred[k0:])
        clamped = int(np.sum((rec.u < plant.u_min) | (rec.u > plant.u_max)))
        if a.out:
            with output_files(a.out) as (tmp,):
                np.savetxt(tmp, np.column_stack([rec.t, rec.u, rec.d, d_pred]), delimiter=",",
                           header="t,u,d,d_pred", comments="", fmt="%.10g")
    except (ModelFileError, DataError, ValueError, OSError) as exc:
        return _error(exc)
    how = {"fit": f"offset {offset:+.5g} µm fitted", "model": f"model's offset {offset:+.5g} µm", "none": "no offset"}[a.offset]
    print(f"prediction RMSE: {err:.6g} µm ({100 * err / span:.3g} % of the {span:.4g} µm span; {rec.n - k0} samples"
          f"{f' from {a.skip:g} s' if k0 else ''}; {how}; {state})")
    if clamped:
        print(f"note: {clamped} input samples outside the model's input range were clamped", file=sys.stderr)
    if a.out:
        print(f"wrote {a.out}")
    return 0


def main(argv=None) -> int:
    ap = ArgumentParser(prog="piezo-sim", description="Offline engine for the piezo control graph")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scenario without ROS and write a bag")
    r.add_argument("items", nargs="+", help="CONFIG.yaml files and node.param:=value overrides")
    r.add_argument("--out", required=True, help="output directory (bag in OUT/bag)")
    r.add_argument("--duration", type=positive, help="simulated seconds (overrides piezo_launch.duration_s)")
    r.add_argument("--overwrite", action="store_true")
    p = sub.add_parser("predict", help="simulate a model file on a recording's input and compare with its output")
    p.add_argument("model", metavar="MODEL.yaml")
    p.add_argument("data", metavar="DATA", nargs="?", help="bag dir/.mcap, .csv, .dat, .npy, .npz (as piezo-identify)")
    p.add_argument("--out", metavar="PRED.csv", help="write t,u,d,d_pred")
    p.add_argument("--offset", choices=["fit", "model", "none"], default="fit",
                   help="sensor offset added to the prediction (default: least-squares fit)")
    p.add_argument("--skip", type=nonnegative, default=0.0, metavar="S", help="seconds left out of the RMSE")
    p.add_argument("--initial-state", choices=["estimate", "rest"], default="estimate",
                   help="the hysteresis state at the record's start: estimated from its first samples (default), or rest")
    add_column_options(p)
    add_mimo_options(p, identify=False)
    a = ap.parse_args(argv)
    if a.cmd == "predict" and a.mimo:
        return predict_main(a)
    if a.cmd == "predict" and a.data is None:
        ap.error("predict needs DATA, or --mimo U.npy Y.npy")
    if a.cmd == "predict":
        if a.amplified is None:
            a.amplified = "none"
        return cmd_predict(a)
    return cmd_run(a)


if __name__ == "__main__":
    raise SystemExit(main())
