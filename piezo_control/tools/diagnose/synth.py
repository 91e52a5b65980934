"""Synthetic recordings for the benchmark and the tests: a richer simulated stage than the nominal.

Two excitations, so that a fit on one is tested on the other:

* ``A``: a ramp up from rest, a large sine whose frequency rises (2-40 Hz), held steps, then a
  multisine (50 Hz - 0.2 fs, small) on a slow sine;
* ``B``: held steps in another order, a 25 Hz triangle, a multisine with other lines and phases.

``record(model, effects, u, fs, noise_um, seed, perturb)`` simulates the nominal model with the effect
blocks inserted where they act (``Chain``), optional nominal-parameter errors (gain, hysteresis width,
cubic factor), and white sensor noise.
"""
from __future__ import annotations

import numpy as np

from piezo_control.tools.identification.data import Record

from piezo_control.tools.diagnose.chain import Chain


def _ramp(fs, t_s, to):
    n = max(2, int(t_s * fs))
    return np.linspace(0.0, to, n)


def excitation(kind: str, fs: float, duration: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed + (0 if kind == "A" else 1000))
    n = int(round(duration * fs))
    parts = []
    if kind == "A":
        parts.append(_ramp(fs, 0.02, 5.0))
        n1 = int(0.4 * n)
        t = np.arange(n1) / fs
        f = np.linspace(2.0, 40.0, n1)
        ph = 2 * np.pi * np.cumsum(f) / fs
        parts.append(5.0 + 4.5 * np.sin(ph))
        levels = [2.0, 8.5, 4.0, 9.6, 0.6, 6.0]
    elif kind == "B":
        parts.append(_ramp(fs, 0.02, 7.0))
        levels = [7.0, 1.5, 9.5, 3.0, 6.5, 0.5]
    elif kind == "P":      # periodic only: two sines (creep hidden under periodic excitation)
        t = np.arange(n) / fs
        u = 5.0 - 4.9 * np.cos(2 * np.pi * 5 * t) + 0.3 * np.sin(2 * np.pi * 310 * t)
        return np.clip(u, 0.0, 10.0)
    else:
        raise ValueError(f"unknown excitation {kind}")
    n2 = int(0.3 * n)
    hold = n2 // len(levels)
    parts.append(np.repeat(levels, hold))
    n3 = n - sum(len(p) for p in parts)
    if kind == "B":
        n_tri = n3 // 2
        t = np.arange(n_tri) / fs
        tri = 2 * np.abs(((25.0 * t) % 1.0) - 0.5) * 2 - 1          # -1..1
        parts.append(5.0 - 4.5 * tri)
        n3 -= n_tri
    t = np.arange(n3) / fs
    freqs = np.geomspace(50.0, 0.2 * fs, 12) * (1.0 if kind == "A" else 1.13)
    ms = sum(np.sin(2 * np.pi * fk * t + rng.uniform(0, 2 * np.pi)) for fk in freqs)
    ms = ms / np.max(np.abs(ms)) * 0.8
    parts.append(5.0 + 1.0 * np.sin(2 * np.pi * 4.0 * t) + ms)
    u = np.concatenate(parts)[:n]
    return np.clip(u, 0.0, 10.0)


def two_part(fs: float, duration: float, seed: int = 0, kinds=("A", "B")) -> np.ndarray:
    """Excitation ``kinds[0]`` for the first half (fitted) and ``kinds[1]`` for the second (held out)."""
    a = excitation(kinds[0], fs, duration / 2, seed)
    b = excitation(kinds[1], fs, duration / 2, seed)
    # join at the same level: a short ramp from the end of a to the start of b
    k = int(0.01 * fs)
    b = np.concatenate([np.linspace(a[-1], b[0], k), b[k:]]) if kinds[1] != "P" else b
    return np.concatenate([a, b])


def record(model: dict, effects, u: np.ndarray, fs: float, noise_um: float = 0.004, seed: int = 0,
           perturb=None, source="synthetic") -> Record:
    ch = Chain(model, fs)
    d = ch.simulate(u, perturb, list(effects))
    rng = np.random.default_rng(seed)
    d = d + noise_um * rng.standard_normal(len(d))
    t = np.arange(len(u)) / fs
    return Record(t=t, u=np.asarray(u, dtype=float), d=d, fs=float(fs), source=source)
