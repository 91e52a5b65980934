"""Batched lock-step engine: B scenarios advanced together along a (B,) axis, sample for sample what
``piezo_control.core.engine.run_scenario`` gives for each of them (|Δ| ≤ 1e-9, tested in test/test_table3.py).

Why: the scalar engine costs 55–90 µs a sample per scenario; seed 000's Table 3 grid (44 runs of
7 500 samples) takes ~18 s there; here the per-sample work is a few dozen numpy operations on (B,)
arrays whatever B is.

This module only gathers rows: every equation is run by the cores' own batch paths, built from the
scalar cores ``GraphCores`` makes for each scenario (so parameters, model files, limits and temperature
are exactly the engine's):

* trajectory: ``TrajectoryGenerator.run`` (vectorised in time for a fresh sine or triangle);
* feed-forward: each prefilter's ``run`` over the whole run (it does not depend on the loop), then each
  inverse class's ``batch`` path sample by sample;
* feedback: ``FeedbackBatch`` (core/feedback.py), each controller class's ``batch`` path;
* plant: ``Plant.batch`` (core/plant.py), each block type's ``batch`` path.

A law or block without a batch path runs its rows' scalar code one by one, with a warning.  A scenario
whose prefilter adapts to the loop (``needs_measurement``, seed 004's ``fxnlms``) has no open-loop
feed-forward: it runs on the scalar engine (``run_scenario``), the others of the call batched as usual.
Not supported (``BatchUnsupported``): run-time schedules (mode switches etc.).  Use ``run_scenario`` for those.
"""
from __future__ import annotations

import time

import numpy as np

from piezo_control.core.feedback import FeedbackBatch

from piezo_control.core.plant import Plant, plant_structure
from piezo_control.core.engine import TOPICS, GraphCores, Recording, run_scenario



class BatchUnsupported(ValueError):
    """The scenario needs something the batched engine does not do (use run_scenario)."""


# --- open-loop part: trajectory and feed-forward ------------------------------------------------------
def _feedforward(cores: list, r: np.ndarray):
    """(u_ff, r_lead), each (n, B): the prefilters over the whole run (they do not depend on the loop),
    then the inverses' batch path sample by sample."""
    n, B = r.shape
    r_lead = np.empty_like(r)
    for b, g in enumerate(cores):
        r_lead[:, b] = g.ff.prefilter.run(r[:, b])
    u_ff = np.empty_like(r)
    groups: dict = {}
    for b, g in enumerate(cores):
        groups.setdefault(type(g.ff.inverse), []).append(b)
    for cls, rows in groups.items():
        inv = cls.batch([cores[b].ff.inverse for b in rows])
        x = r_lead[:, rows]
        out = np.empty_like(x)
        for k in range(n):
            out[k] = inv.step(x[k])
        u_ff[:, rows] = out
    return u_ff, r_lead


# --- the loop -----------------------------------------------------------------------------------------
def _group_key(sc, g: GraphCores):
    """Scenarios that can share a batch: same length, rate and plant structure (with the hysteresis
    blocks' sizes, so that runs of models with different operator counts form separate batches)."""
    sizes = [(type(b).__name__, len(b.model.params.thresholds), tuple(sorted(b.model.params.poly)))
             for b in g.plant.blocks if hasattr(getattr(b, "model", None), "params")]
    return (sc.n_samples, sc.fs, repr(plant_structure(g.plant)), repr(sizes))


def run_batch(scenarios, progress: bool = False, true_displacement: bool = False) -> list[Recording]:
    """Run every scenario; returns their Recordings in order (``wall_s`` is the wall time of the batch
    the scenario ran in, shared by every scenario of that batch).

    ``true_displacement``: also record ``signals["true_displacement"]``, the stage's displacement at
    sample k before the sensor (its low-pass, noise and offset) — not a topic, a diagnostic.
    """
    scenarios = list(scenarios)
    for sc in scenarios:
        if sc.schedule:
            raise BatchUnsupported("the batched engine runs fixed scenarios (no run-time schedule)")
    cores = [GraphCores(sc) for sc in scenarios]
    groups: dict = {}
    out: list = [None] * len(scenarios)
    for i, (sc, g) in enumerate(zip(scenarios, cores)):
        if g.ff.needs_measurement:                 # closed-loop feed-forward: the scalar engine (module note)
            out[i] = run_scenario(sc)
            if true_displacement:
                raise BatchUnsupported("true_displacement is not recorded for a loop-adapting prefilter")
            continue
        groups.setdefault(_group_key(sc, g), []).append(i)
    for (n, fs, *_), idx in groups.items():
        recs = _run_group([cores[i] for i in idx], n, fs, progress, true_displacement)
        for i, rec in zip(idx, recs):
            out[i] = rec
    return out


def _run_group(cores: list, n: int, fs: float, progress: bool, true_d: bool = False) -> list[Recording]:
    t0 = time.perf_counter()
    B = len(cores)
    r = np.stack([g.traj.run(n) for g in cores], axis=1)                    # (n, B)
    if not np.all(np.isfinite(r)):
        raise BatchUnsupported("non-finite reference")
    u_ff, r_lead = _feedforward(cores, r)
    try:
        fb = FeedbackBatch([g.fb for g in cores])
    except ValueError as exc:
        raise BatchUnsupported(str(exc)) from None
    try:
        plant = Plant.batch([g.plant for g in cores], n)
    except ValueError as exc:
        raise BatchUnsupported(str(exc)) from None
    d = np.array([g.d for g in cores], dtype=float)                         # d_0 from initial_output()
    U = np.array([g.U for g in cores], dtype=float)
    sig = {name: np.empty((n, B)) for name in ("u", "u_fb", "error", "integral_gain", "displacement",
                                               "amplified_voltage")}
    su, sfb, se, ski, sd, sU = (sig[k] for k in ("u", "u_fb", "error", "integral_gain", "displacement",
                                                 "amplified_voltage"))
    it = range(n)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="piezo-sim batch", unit="sample", unit_scale=True, mininterval=0.5)
    names = list(TOPICS)
    if true_d:
        sig["true_displacement"] = st = np.empty((n, B))
        names.append("true_displacement")
        st[0] = plant.v_true                  # at rest, before the first step
    for k in it:
        u, ufb, e, ki = fb.step(r[k], u_ff[k], d)
        su[k], sfb[k], se[k], ski[k], sd[k], sU[k] = u, ufb, e, ki, d, U
        d, U = plant.step(u)
        if true_d and k + 1 < n:
            st[k + 1] = plant.v_true
    wall = time.perf_counter() - t0
    sig["reference"], sig["reference_lead"], sig["u_ff"] = r, r_lead, u_ff
    sig["mode"] = np.broadcast_to(fb.mode, (n, B))
    return [Recording(fs, {name: np.ascontiguousarray(sig[name][:, b]) for name in names}, wall)
            for b in range(B)]

