"""piezo-analyze BAG [--out DIR]: metrics.json and figures from a recorded run.

Reads our bags or any rosbag2 MCAP with std_msgs/msg/Float64 reference and displacement topics
(topic names are options).  Metrics (piezo_control.core.metrics: RMSE, MAE, MAXE, RE, M_RE, hysteresis
width) for the whole run and per controller-mode segment (from the mode topic; the first 10 % of
each segment is left out as the switching transient).  Figures: tracking.png, desired_actual.png,
loop_u_d.png (when the bag has the command topic), error_spectrum.png.  Nothing is written unless
the whole analysis succeeds; the outputs are rendered in a temporary directory and then moved into
DIR.  Errors: one line "piezo-analyze: error: ..." on stderr and exit code 1.

Units: the bag's (its metadata's ``piezo.units``; V and µm for a bag that names none), printed after the table;
the table and the figures are in them, metrics.json's ``*_um`` fields in µm (``units`` in metrics.json).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from piezo_control.tools.cli_util import error_line, ArgumentParser
from piezo_control.tools.outputs import check_output_dir, output_dir
from piezo_control.core.modelfile import LENGTH_UM, unit_label
from piezo_control.tools.bag import BagError
from piezo_control.tools.analysis import figures as fig
from piezo_control.tools.analysis.core import DEFAULT_TOPICS, AnalysisError, compute, load_run, segments  # noqa: F401

FIGURES = ("tracking.png", "desired_actual.png", "loop_u_d.png", "error_spectrum.png")
MAX_PLOTTED_SEGMENTS = 12


def analyze(bagdir, out, ref_topic=DEFAULT_TOPICS["reference"],
            meas_topic=DEFAULT_TOPICS["measured"], mode_topic=DEFAULT_TOPICS["mode"],
            settle_fraction=0.1, command_topic=DEFAULT_TOPICS["command"],
            figures: bool = True) -> dict:
    """Analyse one bag and write DIR/metrics.json (+ figures); returns the metrics document.

    Raises BagError / AnalysisError (nothing written) or OSError (outputs could not be written;
    whatever this call created is removed again).
    """
    run = load_run(bagdir, ref_topic, meas_topic, command_topic or None, mode_topic or None)
    doc, segs = compute(run, settle_fraction)
    names = []
    if figures:
        names = ["tracking.png", "desired_actual.png"]
        if run.u is not None:
            names.append("loop_u_d.png")
        else:
            doc["notes"].append("loop_u_d.png not drawn: no command topic")
        names.append("error_spectrum.png")
        if len(segs) > MAX_PLOTTED_SEGMENTS:
            doc["notes"].append(f"{len(segs)} segments: the figures show the first "
                                f"{MAX_PLOTTED_SEGMENTS}")
            segs = segs[:MAX_PLOTTED_SEGMENTS]
    doc["figures"] = names
    _write(Path(out), doc, lambda tmp: _draw(run, segs, doc, names, tmp))
    return doc


def _draw(run, segs, doc, names, tmp: Path):
    widths = [s.get("hysteresis_width_um") for s in doc["segments"]]
    for name in names:
        if name == "tracking.png":
            fig.tracking(run, segs, tmp / name)
        elif name == "desired_actual.png":
            fig.desired_actual(run, segs, widths, tmp / name)
        elif name == "loop_u_d.png":
            fig.loop_u_d(run, segs, tmp / name)
        elif name == "error_spectrum.png":
            fig.error_spectrum(run, segs, tmp / name)


def _write(out: Path, doc: dict, draw):
    with output_dir(out):
        tmp = Path(tempfile.mkdtemp(prefix=".piezo-analyze-", dir=out))
        try:
            draw(tmp)
            (tmp / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n",
                                              encoding="utf-8")
            for name in doc["figures"] + ["metrics.json"]:
                os.replace(tmp / name, out / name)
            # a figure from an earlier analysis that this one did not draw would not match metrics.json
            for name in FIGURES:
                if name not in doc["figures"] and (out / name).is_file():
                    (out / name).unlink()
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


def _fmt(x, spec):
    return format(x, spec) if x is not None else format("-", ">" + spec.split(".")[0])


def main(argv=None) -> int:
    ap = ArgumentParser(prog="piezo-analyze", description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="bag directory (with metadata.yaml) or .mcap file")
    ap.add_argument("--out", help="output directory (default: the directory holding the bag)")
    ap.add_argument("--reference", default=DEFAULT_TOPICS["reference"],
                    help="Float64 topic with the desired trajectory y_d (default %(default)s)")
    ap.add_argument("--measured", "--displacement", dest="measured",
                    default=DEFAULT_TOPICS["measured"],
                    help="Float64 topic with the measured displacement y (default %(default)s)")
    ap.add_argument("--command", default=DEFAULT_TOPICS["command"],
                    help="Float64 topic with the command u, for loop_u_d.png; optional, "
                         "'' for none (default %(default)s)")
    ap.add_argument("--mode-topic", default=DEFAULT_TOPICS["mode"],
                    help="Float64 topic with the controller mode code per sample; optional, "
                         "'' for none: one segment (default %(default)s)")
    ap.add_argument("--skip", type=float, default=0.1, metavar="FRACTION",
                    help="fraction of each segment left out of its metrics (default %(default)s)")
    ap.add_argument("--no-figures", action="store_true", help="write metrics.json only")
    a = ap.parse_args(argv)
    bag = Path(a.bag)
    out = Path(a.out) if a.out else (bag.parent if bag.name else Path.cwd())
    try:
        check_output_dir(out)
        res = analyze(a.bag, out, a.reference, a.measured, a.mode_topic, a.skip, a.command,
                      figures=not a.no_figures)
    except (BagError, AnalysisError, OSError, ValueError) as exc:
        return error_line("piezo-analyze", exc)
    un = res["units"]
    ou = unit_label(un["output"])
    k = LENGTH_UM.get(un["output"], 1.0)           # the table in the bag's unit; metrics.json in µm
    print(f"{'segment':14s} {f'RMSE ({ou})':>10s} {f'MAE ({ou})':>10s} {f'MAXE ({ou})':>10s} "
          f"{'RE (%)':>8s} {'M_RE (%)':>8s} {f'HW ({ou})':>8s}")

    def fmt(v, spec):
        return _fmt(None if v is None else v / k, spec)
    for s in res["segments"] or [dict(res["overall"], mode="overall")]:
        print(f"{s['mode']:14s} {fmt(s['rmse_um'], '10.4f')} {fmt(s['mae_um'], '10.4f')} "
              f"{fmt(s['maxe_um'], '10.4f')} {_fmt(s['re_percent'], '8.3f')} "
              f"{_fmt(s['mre_percent'], '8.3f')} {fmt(s['hysteresis_width_um'], '8.4f')}")
    print(f"units: input {un['input']}, output {ou} ({un['source']})")    # after the table: its lines stay put
    for note in res["notes"]:
        print(f"note: {note}")
    written = ", ".join(res["figures"]) or "no figures"
    print(f"metrics -> {out / 'metrics.json'}; figures ({written}) -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
