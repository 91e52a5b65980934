"""Seed 003's Table 1 on the simulated P-AS: the Hammerstein model (Bouc–Wen, then linear dynamics)
against the Bouc–Wen model alone (issue 14; the bench command and the controllers are to come).

* The stage ``config/stage_seed003.yaml`` (10 kHz), driven open loop (``Plant.run``), its noise seeded.
* Bouc–Wen by differential evolution (``identification.bouc_wen_fit``) from a 1 Hz record, 0–120 V
  (the paper's 18 sin(2 pi t - pi/2) + 18 in its units: 0.3 µm-equivalent per volt) with a decaying
  3 Hz term: its minor loops determine b and c apart (the plain sine does not: a test).
* The linear part from a 1–100 Hz sweep (0–120 V, 10 s) by least squares on the identified Bouc–Wen's
  output (output error): both as ``piezo-identify --structure bouc-wen+linear`` does
  (``bouc_wen_fit.fit_hammerstein``).
* Table 1: 90 V sines (0–90 V) at 1, 10 and 50 Hz, MAXAE and MAE (Eq. 31) of each model's prediction
  against the stage's displacement over the last two of three periods.

Paper (Table 1, MAXAE / MAE µm): Bouc–Wen 0.6349/0.3016, 0.9114/0.5173, 2.0004/1.2085; Hammerstein
0.5896/0.2847, 0.8455/0.4469, 0.9517/0.4669 at 1 / 10 / 50 Hz.
"""
from __future__ import annotations

import time

import numpy as np
from scipy import signal

from piezo_control.core.modelfile import load_model
from piezo_control.core.models.bouc_wen import BoucWen
from piezo_control.core.plant import Plant
from piezo_control.tools.identification.bouc_wen_fit import fit_hammerstein, in_paper_units
from piezo_control.tools.identification.linear_fit import simulate

STAGE = "stage_seed003.yaml"
FS = 10000.0
K_UM_PER_V = 0.3           # the stage's input scaling (the paper's Bouc–Wen units)
TABLE1_FREQS = (1.0, 10.0, 50.0)
#: seed 003 Table 1: (MAXAE, MAE) µm
PAPER_TABLE1 = {"bouc_wen": {1.0: (0.6349, 0.3016), 10.0: (0.9114, 0.5173), 50.0: (2.0004, 1.2085)},
                "hammerstein": {1.0: (0.5896, 0.2847), 10.0: (0.8455, 0.4469), 50.0: (0.9517, 0.4669)}}


def drive(u, seed: int, stage: str = STAGE) -> np.ndarray:
    """The stage's displacement at ticks 0..N-1 for the held commands u[0..N-1] (the tick-k reading
    responds to u[0..k-1], the convention of ``linear_fit.simulate``)."""
    plant = Plant(load_model(stage), sample_rate_hz=FS, seed=seed)
    d0, _ = plant.initial_output()
    d, _ = plant.run(np.asarray(u, dtype=float)[:-1])
    return np.r_[d0, d]


def identification_inputs() -> tuple[np.ndarray, np.ndarray]:
    """(Bouc–Wen record, sweep) commands in V at FS."""
    t = np.arange(int(2.0 * FS)) / FS
    bw = 60 - 60 * np.cos(2 * np.pi * t) + 20 * np.sin(6 * np.pi * t) * np.exp(-0.3 * t)
    ts = np.arange(int(10.0 * FS)) / FS
    sweep = 60 + 60 * signal.chirp(ts, 1.0, ts[-1], 100.0, method="logarithmic", phi=-90)
    return np.clip(bw, 0, 150), np.clip(sweep, 0, 150)


def identify(seed: int = 0) -> dict:
    """The Hammerstein model from the stage: Bouc–Wen (in V units), the second order, and reports."""
    t0 = time.perf_counter()
    u_bw, u_sw = identification_inputs()
    # as piezo-identify --structure bouc-wen+linear does (bouc_wen_fit.fit_hammerstein)
    prm, rep, blk, lin = fit_hammerstein(u_bw, drive(u_bw, seed=seed + 1), u_sw, drive(u_sw, seed=seed + 2), FS,
                                         seed=seed)
    return {"bouc_wen": prm, "bouc_wen_report": rep, "paper_units": in_paper_units(prm, K_UM_PER_V),
            "linear": blk, "linear_report": lin, "fit_s": time.perf_counter() - t0}


def table1(model: dict, seed: int = 0) -> dict:
    """{scheme: {f: (MAXAE, MAE)}} of the Bouc–Wen alone and the Hammerstein prediction on 90 V sines."""
    out = {"bouc_wen": {}, "hammerstein": {}}
    for f in TABLE1_FREQS:
        n = int(round(3 * FS / f))
        t = np.arange(n) / FS
        u = 45 - 45 * np.cos(2 * np.pi * f * t)
        y = drive(u, seed=seed + 10)
        w = BoucWen(model["bouc_wen"]).run(u)
        pred = {"bouc_wen": np.r_[0.0, w[:-1]], "hammerstein": simulate([model["linear"]], FS, w)}
        k = n // 3
        for s, p in pred.items():
            e = np.abs(y[k:] - p[k:])
            out[s][f] = (float(e.max()), float(e.mean()))
    return out


__all__ = ["FS", "PAPER_TABLE1", "TABLE1_FREQS", "drive", "identification_inputs", "identify", "table1"]


def main() -> int:
    """``python -m piezo_control.tools.seed003``: Table 1 beside the paper's (until ``piezo-bench seed003``)."""
    model = identify()
    t = table1(model)
    print("Bouc-Wen (paper units, 0.3 um/V): " + ", ".join(f"{k} = {v:.4g}" for k, v in model["paper_units"].items())
          + f"; linear: gain {model['linear_report']['gain']:.4g}, b1 {model['linear_report']['b1_s'] * 1e6:.4g} us; "
          f"{model['fit_s']:.1f} s")
    print(f"{'model':12s} {'f (Hz)':>6s} {'MAXAE':>8s} {'MAE':>8s} {'paper':>16s}   (um)")
    for s, rows in t.items():
        for f, (mx, mae) in rows.items():
            px, pm = PAPER_TABLE1[s][f]
            print(f"{s:12s} {f:6g} {mx:8.4f} {mae:8.4f} {px:8.4f}/{pm:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
