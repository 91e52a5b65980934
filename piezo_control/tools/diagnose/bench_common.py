"""What the two diagnosis benchmarks share (``bench`` for the catalog truth, ``bench_independent`` for
the independent stages): the attribution score, the 50 % point of a sweep, the process pool and the
commit the figures ran at."""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from piezo_control.tools.parallel import fork_map


def attribution_score(r: dict) -> float | None:
    """Among detections: 1 right, 0.5 an ambiguous group that holds the truth, 0 wrong; None if nothing found.

    A lag-family group that holds the truth scores 1 when the report shows that the record cannot separate
    its members (``lag_unseparable``: a delay and a first-order filter of the finding's lag differ on the
    record's motion by less than half the noise floor, ``engine._lag_groups``) -- issue 11's rule."""
    truth = [n for n, _ in r["truth"]]
    if not r["found"]:
        return None
    if len(truth) == 1:
        t = truth[0]
        if r["ambiguous"]:
            if t not in r["ambiguous"]:
                return 0.0
            return 1.0 if r.get("lag_unseparable") else 0.5
        return 1.0 if r["top"] == t else 0.0
    # several effects: share of the truth found, minus wrong extras (Jaccard)
    f = set(r["found"])
    for g in r["ambiguous_all"]:
        f |= set(g)
    tt = set(truth)
    return len(f & tt) / len(f | tt)


def lag_unseparable(top: dict | None) -> bool:
    """Does the top finding's report show that the record cannot separate its lag-family group?"""
    return bool(top and top.get("lag_group") and not top["lag_group"]["separable"])


def pool_map(cases, jobs, fn):
    """``fn`` over the cases, in ``jobs`` forked processes (forked after the engine's import, so that every
    case runs the same code; ``tools.parallel.fork_map``: one BLAS thread per child, Ctrl-C stops the pool
    from the parent)."""
    cases = list(cases)
    return fork_map(lambda i: fn(cases[i]), len(cases), jobs)


def l50_from_sweep(levels, rates):
    """dB where detection first reaches 50 % (linear interpolation on the monotone envelope)."""
    r = np.maximum.accumulate(np.asarray(rates, dtype=float))
    lv = np.asarray(levels, dtype=float)
    if r[0] >= 0.5:
        return float(lv[0])
    if r[-1] < 0.5:
        return float(lv[-1])
    i = int(np.argmax(r >= 0.5))
    a, b = r[i - 1], r[i]
    return float(lv[i - 1] + (0.5 - a) / max(b - a, 1e-9) * (lv[i] - lv[i - 1]))


def commit_hash() -> str | None:
    """``git rev-parse --short HEAD`` of the package's checkout, or None outside one."""
    try:
        p = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10,
                           cwd=Path(__file__).resolve().parent)
        return (p.stdout.strip() or None) if p.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None
