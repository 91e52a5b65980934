"""Identification data from a simulated stage: seed 000's two experiments through ``Plant``.

* slow sine: u = A (1 - cos 2 pi f t) + u_min, 1 Hz, 3 cycles, 0-10 V (seed 000 §2.4 (2));
* swept sine: the same range, frequency rising linearly from 1 to 1000 Hz in 1 s (§2.4 (1)).

Columns t [s], u [V], U [V] (amplified voltage), d [µm], sampled like the recorder (d[k], U[k] read
before u[k] is applied).  ``python -m piezo_control.tools.identification.synth --model stage_seed000.yaml
--out DIR`` writes DIR/slow.csv and DIR/sweep.csv (``--one-file``: DIR/ident.csv, sweep after the
slow sine).
"""
from __future__ import annotations

import argparse
import copy
import os
from pathlib import Path

import numpy as np

from piezo_control.core.modelfile import load_model
from piezo_control.core.plant import Plant


def slow_sine(fs: float, freq_hz: float = 1.0, cycles: float = 3.0, u_range=(0.0, 10.0)) -> np.ndarray:
    t = np.arange(int(round(cycles * fs / freq_hz))) / fs
    a = 0.5 * (u_range[1] - u_range[0])
    return u_range[0] + a * (1 - np.cos(2 * np.pi * freq_hz * t))


def swept_sine(fs: float, f0: float = 1.0, f1: float = 1000.0, duration_s: float = 1.0,
               u_range=(0.0, 10.0)) -> np.ndarray:
    t = np.arange(int(round(duration_s * fs))) / fs
    phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) / duration_s * t**2)
    a = 0.5 * (u_range[1] - u_range[0])
    return u_range[0] + a * (1 - np.cos(phase))


def simulate_record(model: dict, u: np.ndarray, fs: float | None = None, seed: int | None = None,
                    U_noise_std: float = 0.0) -> dict:
    """Run ``u`` through ``Plant(model)`` from rest; returns {t, u, U, d} (recorder's sampling)."""
    fs = float(fs or model.get("sample_rate_hz", 25000))
    plant = Plant(copy.deepcopy(model), sample_rate_hz=fs, seed=seed)
    d0, U0 = plant.initial_output()
    d, U = plant.run(np.asarray(u, dtype=float)[:-1])
    d = np.concatenate([[d0], d])
    U = np.concatenate([[U0], U])
    if U_noise_std > 0:
        U = U + U_noise_std * np.random.default_rng(12345 if seed is None else seed + 1).standard_normal(U.size)
    return {"t": np.arange(len(u)) / fs, "u": np.asarray(u, dtype=float), "U": U, "d": d}


def identification_records(model: dict, fs: float | None = None, one_file: bool = False, seed: int | None = None,
                           U_noise_std: float = 0.0, slow_cycles: float = 3.0, sweep_s: float = 1.0) -> list[dict]:
    fs = float(fs or model.get("sample_rate_hz", 25000))
    us, uw = slow_sine(fs, cycles=slow_cycles), swept_sine(fs, duration_s=sweep_s)
    if one_file:
        return [simulate_record(model, np.concatenate([us, uw]), fs, seed, U_noise_std)]
    return [simulate_record(model, us, fs, seed, U_noise_std),
            simulate_record(model, uw, fs, None if seed is None else seed + 100, U_noise_std)]


def write_csv(path, rec: dict, columns=("t", "u", "U", "d")) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    data = np.column_stack([rec[c] for c in columns])
    np.savetxt(tmp, data, delimiter=",", header=",".join(columns), comments="", fmt="%.10g")
    os.replace(tmp, p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Write seed-000 identification data from a simulated stage")
    ap.add_argument("--model", default="stage_seed000.yaml")
    ap.add_argument("--out", required=True)
    ap.add_argument("--one-file", action="store_true")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--U-noise", type=float, default=0.0, help="rms noise added to U (V)")
    a = ap.parse_args(argv)
    recs = identification_records(load_model(a.model), one_file=a.one_file, seed=a.seed, U_noise_std=a.U_noise)
    names = ["ident.csv"] if a.one_file else ["slow.csv", "sweep.csv"]
    for name, rec in zip(names, recs):
        write_csv(Path(a.out) / name, rec)
        print(Path(a.out) / name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
