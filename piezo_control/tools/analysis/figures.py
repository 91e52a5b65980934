"""piezo-analyze figures (matplotlib, Agg).  Long signals are decimated (a stride) for plotting only;
the metrics always use every sample."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from piezo_control.core.metrics import _turning_points
from piezo_control.core.modelfile import unit_label
from piezo_control.tools.analysis.core import Run, Segment, welch

MAX_POINTS = 4000   # per plotted line


def _plt():
    import matplotlib       # lazy: matplotlib (--no-figures never imports it)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _dec(a: int, b: int, max_points: int = MAX_POINTS) -> slice:
    return slice(a, b, max(1, -(-(b - a) // max_points)))


def _ou(run: Run) -> str:
    """The output unit of the bag, as a label."""
    return unit_label(run.units["output"])


def _tunit(run: Run):
    return (1.0, "t (s)") if run.sample_rate_hz else (1.0, "sample")


def _last_periods(ref: np.ndarray, a: int, b: int, periods: int = 3) -> int:
    """Start index of (about) the last ``periods`` periods of the reference in [a, b)."""
    x = ref[a:b]
    if len(x) < 3 or not np.ptp(x) > 0:
        return a
    turns, _ = _turning_points(x, 0.1 * float(np.ptp(x)))
    if len(turns) > 2 * periods:
        return a + turns[-2 * periods - 1]
    return a


def tracking(run: Run, segs: list[Segment], path: Path):
    """Whole run (reference, displacement, segment boundaries); per segment the last ~3 periods and
    the error over the segment (the settling part that the metrics skip is shaded)."""
    plt = _plt()
    k = len(segs)
    _, xl = _tunit(run)
    fig = plt.figure(figsize=(max(8, 3.6 * k), 8))
    gs = fig.add_gridspec(3, k)
    ax0 = fig.add_subplot(gs[0, :])
    sl = _dec(0, len(run))
    ax0.plot(run.t[sl], run.ref[sl], label="reference", lw=0.8)
    ax0.plot(run.t[sl], run.meas[sl], label="displacement", lw=0.8)
    for s in segs[1:]:
        ax0.axvline(run.t[s.start], color="k", lw=0.6, ls="--")
    for s in segs:
        ax0.text(run.t[s.start], 1.0, f" {s.mode}", transform=ax0.get_xaxis_transform(),
                 va="top", fontsize=8)
    ax0.set_xlabel(xl)
    ax0.set_ylabel(_ou(run))
    ax0.legend(fontsize=8, loc="lower right")
    for j, s in enumerate(segs):
        ax = fig.add_subplot(gs[1, j])
        lo = _last_periods(run.ref, s.eval_start, s.end)
        z = _dec(lo, s.end)
        ax.plot(run.t[z], run.ref[z], label="reference")
        ax.plot(run.t[z], run.meas[z], label="displacement", lw=0.8)
        ax.set_title(s.mode, fontsize=10)
        ax.set_xlabel(xl)
        if j == 0:
            ax.set_ylabel(f"{_ou(run)} (end of segment)")
        ax = fig.add_subplot(gs[2, j])
        z = _dec(s.start, s.end)
        ax.plot(run.t[z], (run.ref - run.meas)[z], lw=0.6, color="C3")
        if s.eval_start > s.start:
            ax.axvspan(run.t[s.start], run.t[s.eval_start], color="0.85", lw=0)
        ax.set_xlabel(xl)
        if j == 0:
            ax.set_ylabel(f"error y_d - y ({_ou(run)})")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def desired_actual(run: Run, segs: list[Segment], widths: list, path: Path):
    """y_d against y per segment with the 45° line (seed 000 Fig. 12), hysteresis width in the title."""
    plt = _plt()
    k = len(segs)
    fig, axes = plt.subplots(1, k, figsize=(max(4, 3.4 * k), 3.8), squeeze=False)
    lo = float(min(run.ref.min(), np.nanmin(run.meas)))
    hi = float(max(run.ref.max(), np.nanmax(run.meas)))
    for j, (s, w) in enumerate(zip(segs, widths)):
        ax = axes[0, j]
        z = _dec(s.eval_start, s.end)
        ax.plot([lo, hi], [lo, hi], color="k", lw=0.7, ls="--", label="45° line")
        ax.plot(run.ref[z], run.meas[z], color=f"C{j % 10}", lw=0.7)
        ax.set_title(f"{s.mode}\nwidth {w * 1e3:.1f} nm" if w is not None else f"{s.mode}\nno loop",
                     fontsize=9)
        ax.set_xlabel(f"desired y_d ({_ou(run)})")
        ax.set_aspect("equal", adjustable="box")
    axes[0, 0].set_ylabel(f"actual y ({_ou(run)})")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def loop_u_d(run: Run, segs: list[Segment], path: Path):
    """The command u against the displacement d, one colour per segment."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    for j, s in enumerate(segs):
        z = _dec(s.eval_start, s.end)
        ax.plot(run.u[z], run.meas[z], color=f"C{j % 10}", lw=0.7, label=s.mode)
    ax.set_xlabel(f"command u ({run.topics['command']}, {run.units['input']})")
    ax.set_ylabel(f"displacement d ({run.topics['measured']}, {_ou(run)})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def error_spectrum(run: Run, segs: list[Segment], path: Path):
    """Welch amplitude spectral density of the error per segment (evaluated part, mean removed)."""
    plt = _plt()
    fs = run.sample_rate_hz or 1.0
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for j, s in enumerate(segs):
        e = (run.ref - run.meas)[s.eval_start:s.end]
        e = e[np.isfinite(e)]
        if len(e) < 16:
            continue
        f, p = welch(e, fs, nperseg=4096)
        ax.loglog(f[1:], np.sqrt(p[1:]), color=f"C{j % 10}", lw=0.8, label=s.mode)
    ax.set_xlabel("frequency (Hz)" if run.sample_rate_hz else "frequency (cycles/sample)")
    ax.set_ylabel(f"error ASD ({_ou(run)}/√Hz)" if run.sample_rate_hz else "error ASD")
    ax.grid(True, which="both", lw=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
