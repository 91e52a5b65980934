"""piezo-analyze BAG [--out DIR]: metrics.json and figures from a recorded run.

Metrics (piezo_control.metrics) for the whole run and per controller-mode segment (from /piezo/mode;
the first 10 % of each segment is left out as the switching transient).  Figures: reference and
displacement over time, and the error, one panel per segment.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ..bag import BagError, read_bag
from ..feedback import MODES
from ..metrics import tracking_metrics


def segments(mode: np.ndarray) -> list[tuple[int, int, str]]:
    if mode is None or len(mode) == 0:
        return []
    edges = [0] + list(np.nonzero(np.diff(mode))[0] + 1) + [len(mode)]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        code = int(round(mode[a]))
        out.append((a, b, MODES[code] if 0 <= code < len(MODES) else f"mode{code}"))
    return out


def analyze(bagdir, out: Path, ref_topic="/piezo/reference", meas_topic="/piezo/displacement",
            mode_topic="/piezo/mode", settle_fraction=0.1) -> dict:
    topics = [ref_topic, meas_topic]
    data = read_bag(bagdir)
    for t in topics:
        if t not in data:
            raise BagError(f"{bagdir}: no topic {t} (topics: {', '.join(sorted(data))})")
    ref, meas = data[ref_topic], data[meas_topic]
    n = min(len(ref), len(meas))
    r, d = ref.values[:n], meas.values[:n]
    t = (ref.t_ns[:n] - ref.t_ns[0]) * 1e-9
    mode = data[mode_topic].values[:n] if mode_topic in data else None
    result = {"bag": str(bagdir), "samples": int(n), "overall": tracking_metrics(r, d), "segments": []}
    for a, b, name in segments(mode):
        a2 = a + int(settle_fraction * (b - a))
        m = tracking_metrics(r[a2:b], d[a2:b])
        m.update(mode=name, start_s=float(t[a]), end_s=float(t[b - 1]), evaluated_from_s=float(t[a2]))
        result["segments"].append(m)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "metrics.json.tmp"
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out / "metrics.json")
    plot(t, r, d, segments(mode) or [(0, n, "run")], out / "tracking.png")
    return result


def plot(t, r, d, segs, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, len(segs), figsize=(4 * len(segs), 5), squeeze=False, sharey="row")
    for j, (a, b, name) in enumerate(segs):
        # the last 3 periods' worth (or the whole segment when short)
        lo = max(a, b - 300)
        ax = axes[0, j]
        ax.plot(t[lo:b] * 1e3, r[lo:b], label="reference")
        ax.plot(t[lo:b] * 1e3, d[lo:b], label="displacement", lw=0.8)
        ax.set_title(name)
        ax.set_xlabel("t (ms)")
        axes[1, j].plot(t[a:b] * 1e3, (r - d)[a:b], lw=0.6, color="C3")
        axes[1, j].set_xlabel("t (ms)")
    axes[0, 0].set_ylabel("µm")
    axes[1, 0].set_ylabel("error (µm)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="piezo-analyze", description=__doc__.splitlines()[0])
    ap.add_argument("bag")
    ap.add_argument("--out", help="output directory (default: next to the bag)")
    ap.add_argument("--reference", default="/piezo/reference")
    ap.add_argument("--displacement", default="/piezo/displacement")
    a = ap.parse_args(argv)
    out = Path(a.out) if a.out else Path(a.bag).parent
    try:
        res = analyze(a.bag, out, a.reference, a.displacement)
    except BagError as exc:
        print(f"piezo-analyze: error: {exc}", file=sys.stderr)
        return 1
    print(f"{'segment':14s} {'RMSE (µm)':>10s} {'MAE (µm)':>10s} {'MAXE (µm)':>10s}")
    for s in res["segments"] or [dict(res["overall"], mode="overall")]:
        print(f"{s['mode']:14s} {s['rmse_um']:10.4f} {s['mae_um']:10.4f} {s['maxe_um']:10.4f}")
    print(f"metrics -> {out / 'metrics.json'}, figure -> {out / 'tracking.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
