"""Seed 003's models on the simulated P-AS: the Hammerstein model (Bouc–Wen, then linear dynamics)
identified from the stage, Table 1 (against the Bouc–Wen model alone), and the nominal model file the
compensator and the adaptive controllers use (``nominal_model``; ``piezo-bench seed003 --write-model``).

* The stage ``config/stage_seed003.yaml`` (10 kHz), driven open loop (``Plant.run``), its noise seeded.
* Bouc–Wen by differential evolution (``identification.bouc_wen_fit``) from a 1 Hz record, 0–120 V
  (the paper's 18 sin(2 pi t - pi/2) + 18 in its units: 0.3 µm-equivalent per volt) with a decaying
  3 Hz term: its minor loops determine b and c apart (the plain sine does not: a test).
* The linear part from a 1–100 Hz sweep (0–120 V, 10 s) by least squares on the identified Bouc–Wen's
  output (output error, unit DC gain), then the Bouc–Wen again through it: as ``piezo-identify
  --structure bouc-wen+linear`` does (``bouc_wen_fit.fit_hammerstein``).
* Table 1: 90 V sines (0–90 V) at 1, 10 and 50 Hz, MAXAE and MAE (Eq. 31) of each model's prediction
  against the stage's displacement over the last two of three periods.

Paper (Table 1, MAXAE / MAE µm): Bouc–Wen 0.6349/0.3016, 0.9114/0.5173, 2.0004/1.2085; Hammerstein
0.5896/0.2847, 0.8455/0.4469, 0.9517/0.4669 at 1 / 10 / 50 Hz.
"""
from __future__ import annotations

import time

import numpy as np
from scipy import signal

from piezo_control.core.modelfile import check_model, load_model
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


def nominal_model(seed: int = 0) -> tuple[dict, dict]:
    """The nominal model ``config/model_seed003.yaml`` (a ``piezo-model/1`` dict) and the identification
    (``identify``): the identified Bouc–Wen (in V: ``d`` µm/V) then the identified unit-DC second order,
    the exact inverse Bouc–Wen of the same parameters as the compensator (``inverse: {type: bouc_wen}``),
    0–150 V, and ``output_range`` from rest to the model's displacement at 150 V."""
    m = identify(seed=seed)
    p, lin, rep = m["bouc_wen"], m["linear"], m["linear_report"]
    bw = {"d": float(p.d), "a": float(p.a), "b": float(p.b), "c": float(p.c)}
    top = float(BoucWen(p).run(np.linspace(0.0, 150.0, 1501))[-1])
    wn, z = float(lin.natural_freq_rad_s), float(lin.damping)
    table = table1(m, seed=seed)
    model = {
        "format": "piezo-model/1", "name": "seed003-nominal", "sample_rate_hz": FS,
        "output_range": [0.0, top],
        "blocks": [dict(type="bouc_wen", **bw),
                   {"type": "linear", "name": "g_0", "num": [wn * wn], "den": [1.0, 2.0 * z * wn, wn * wn]}],
        "inverse": dict(type="bouc_wen", **bw),
        "limits": {"input_v": [0.0, 150.0]},
        "identification": {
            "structure": "bouc-wen+linear", "fs_hz": FS, "stage": STAGE,
            "bouc_wen": {"rmse_um": float(m["bouc_wen_report"]["rmse"]), "rows": int(m["bouc_wen_report"]["rows"]),
                         "passes": int(m["bouc_wen_report"]["passes"]),
                         "paper_units": {k: float(v) for k, v in m["paper_units"].items()}},
            "linear": {"natural_freq_hz": float(rep["natural_freq_hz"]), "damping": z, "b1_s": float(rep["b1_s"]),
                       "accuracy_pct": float(rep["accuracy_pct"])},
            "table1": {s: {f"{f:g} Hz": [float(v) for v in vals] for f, vals in rows.items()}
                       for s, rows in table.items()},
        },
        "provenance": (
            "Written by piezo-bench seed003 --write-model (piezo_control/tools/seed003_model.py): seed 003's Hammerstein "
            f"model identified from the simulated stage {STAGE} as piezo-identify --structure bouc-wen+linear does "
            "(bouc_wen_fit.fit_hammerstein): Bouc-Wen (Eq. 1) by differential evolution from a 1 Hz record with a "
            "decaying 3 Hz term (0-120 V), the second order (unit DC, Eq. 3's form) by least squares from a 1-100 Hz "
            "sweep, then the Bouc-Wen again through the identified dynamics. The compensator (Eq. 5) is the exact "
            "inverse of this Bouc-Wen (core/models/bouc_wen.py InverseBoucWen), not Eq. 4's printed parameters. "
            f"Bouc-Wen rmse {m['bouc_wen_report']['rmse']:.4g} um; dynamics {rep['natural_freq_hz']:.1f} Hz, "
            f"damping {z:.4f} (the stage: 632.6 Hz, 0.4025)."),
    }
    check_model(model)
    return model, m


__all__ = ["FS", "PAPER_TABLE1", "STAGE", "TABLE1_FREQS", "drive", "identification_inputs", "identify",
           "nominal_model", "table1"]

