"""The paper-benchmark output contract shared by ``piezo-bench seed001`` and ``seed004``.

``DIR/<bench>.json`` is ``{"records": [...], "orderings": [...], "wall_s"}``; a record is ``{"table",
"trajectory", "frequency_hz", "scheme", "metric", "value", "unit", "paper_value"}`` (``value`` null when
not finite, ``paper_value`` null where the paper has none); an ordering is ``{"name", "holds", "values"}``.
"""
from __future__ import annotations

import math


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


def public(res: dict) -> dict:
    """The result without its private (``_``-prefixed) entries: what the JSON holds."""
    return {k: v for k, v in res.items() if not k.startswith("_")}
