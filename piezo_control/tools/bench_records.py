"""The paper-benchmark output contract shared by ``piezo-bench seed001`` and ``seed004``.

``DIR/<bench>.json`` is ``{"records": [...], "orderings": [...], "wall_s"}``; a record is ``{"table",
"trajectory", "frequency_hz", "scheme", "metric", "value", "unit", "paper_value"}`` (``value`` null when
not finite, ``paper_value`` null where the paper has none); an ordering is ``{"name", "holds", "values"}``.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from piezo_control.core.modelfile import ModelFileError, dump_model
from piezo_control.tools.outputs import OutputError, check_output_dir, check_output_file, staged_dir


def record(table, trajectory, frequency_hz, scheme, metric, value, unit, paper_value) -> dict:
    """One record of the contract (a non-finite value is written as null)."""
    return {"table": table, "trajectory": trajectory, "frequency_hz": frequency_hz, "scheme": scheme,
            "metric": metric, "value": None if value is None or not math.isfinite(value) else float(value),
            "unit": unit, "paper_value": paper_value}


def fmt(x, nd: int = 4) -> str:
    """A value for the Markdown tables: a dash for none, ``nd`` significant digits for a float, a list joined by /."""
    if x is None:
        return "—"
    if isinstance(x, (list, tuple)):
        return "/".join(fmt(v, 3) for v in x)
    return f"{x:.{nd}g}" if isinstance(x, float) else str(x)


def ordering_lines(orderings) -> list[str]:
    """The orderings as Markdown bullets."""
    return [f"* {'holds' if o['holds'] else 'does NOT hold'}: {o['name']} "
            f"({', '.join(f'{k} {fmt(v)}' for k, v in o['values'].items())})" for o in orderings]


def record_table(records, skip=lambda r: False) -> list[str]:
    """The records as a markdown table (every field, the paper's beside ours), leaving out those ``skip``
    names (a table the report prints in its own form)."""
    L = ["| table | trajectory | f (Hz) | scheme | metric | ours | paper | unit |", "|---|---|---|---|---|---|---|---|"]
    for r in records:
        if not skip(r):
            L.append(f"| {r['table']} | {r['trajectory']} | {fmt(r['frequency_hz'])} | {r['scheme']} | {r['metric']} | "
                     f"{fmt(r['value'])} | {fmt(r['paper_value'])} | {r['unit']} |")
    return L


def public(res: dict) -> dict:
    """The result without its private (``_``-prefixed) entries: what the JSON holds."""
    return {k: v for k, v in res.items() if not k.startswith("_")}


def write_bench_outputs(name: str, res: dict, out_dir, format_markdown, plot) -> Path:
    """DIR/<name>.json (the contract), DIR/<name>.md and the figures (``plot(res, dir)``), all or nothing."""
    with staged_dir(out_dir) as tmp:
        (tmp / f"{name}.json").write_text(json.dumps(public(res), indent=1) + "\n")
        (tmp / f"{name}.md").write_text(format_markdown(res))
        plot(res, tmp)
    return Path(out_dir)


def bench_main(name: str, a, run_bench, format_markdown, plot, nominal_model=None, write_model=None) -> int:
    """The command body of ``piezo-bench <name>`` (seed002, seed003, seed004): with ``--write-model FILE``
    only the nominal model (``nominal_model()`` -> (model dict, summary line), or ``write_model(FILE)`` ->
    summary line for a model that writes more than its file); else the bench, its tables on stdout and,
    with ``--out DIR``, the outputs (``write_bench_outputs``).  Bad input: one error line, exit 1."""
    try:
        if getattr(a, "write_model", None):
            check_output_file(a.write_model)       # before the fit, not after it
            if write_model is not None:
                line = write_model(a.write_model)
            else:
                model, line = nominal_model()
                dump_model(model, a.write_model)
            print(f"wrote {a.write_model}: {line}")
            return 0
        if a.out:
            check_output_dir(a.out)
        res = run_bench(a.quick)
        print(format_markdown(res).replace("| ", " ").replace(" |", ""))
        if a.out:
            out = write_bench_outputs(name, res, a.out, format_markdown, plot)
            print(f"wrote {out}/{name}.json, {name}.md and figures ({res['wall_s']:.1f} s)")
    except (ModelFileError, ValueError, OSError, OutputError) as exc:
        print(f"piezo-bench {name}: error: {exc}", file=sys.stderr)
        return 1
    return 0
