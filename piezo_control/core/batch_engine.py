"""Batched lock-step engine: B scenarios advanced together along a (B,) axis, sample for sample what
``piezo_control.core.engine.run_scenario`` gives for each of them (|Δ| ≤ 1e-9, tested in test/test_table3.py).

Why: the scalar engine costs 55–90 µs a sample per scenario; seed 000's Table 3 grid (44 runs of
7 500 samples) takes ~18 s there.  Here the per-sample work is a few dozen numpy operations on (B,)
arrays whatever B is (~0.2 ms a sample for 44 rows), ~2.5 s for the grid.

How (each part reads its parameters from the scalar cores that ``GraphCores`` builds for the scenario,
so parameter handling, model files, limits and temperature are exactly the engine's):

* trajectory and feed-forward do not depend on the loop: they are computed before the loop, over the
  whole run — the phase accumulated as in ``TrajectoryGenerator.step`` (sequential sum, so the same
  floats), the lead read from the configured ``LeadCompensator`` (same weights, same three cases:
  one-period-back interpolation, quadratic extrapolation during the first period, pass-through), the
  inverse MPI advanced with the core's own (B,) batch path (``ModifiedPI.step`` on arrays).
  Shapes other than sine/triangle use the scalar trajectory generator; a lead compensator without
  the attributes read here falls back to its scalar ``step``.
* feedback: ``piezo_control.core.feedback.FeedbackBatch``, the feedback core's batch path (a fixed mode per
  row, per-row gains and limits).
* plant: the stage's blocks (ZOH amplifier+PEA cascade, MPI hysteresis, creep, sensor) with per-row
  parameters, so runs at different temperatures (different MPI weights) share one batch.  The sensor
  noise of each row is the scalar sensor's stream (``default_rng(sensor.seed)``, one normal a sample).

Not supported (``BatchUnsupported``): run-time schedules (mode switches etc.), plant blocks other than
amplifier/pea_dynamics/mpi/creep/sensor.  Use ``run_scenario`` for those.
"""
from __future__ import annotations

import time

import numpy as np

from piezo_control.core.feedback import FeedbackBatch

from piezo_control.core.blocks import Creep, MPIHysteresis, Sensor
from piezo_control.core.engine import TOPICS, GraphCores, Recording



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


# --- per-row parameters -------------------------------------------------------------------------------
def _stack(vals) -> np.ndarray:
    return np.asarray(vals, dtype=float)


class _Plant:
    """Plant.step for B rows with per-row parameters (same block chain in every row)."""

    def __init__(self, plants, n_steps: int):
        p0 = plants[0]
        sig = [self._signature(p) for p in plants]
        if any(s != sig[0] for s in sig):
            raise BatchUnsupported("plants of different structure in one batch")
        B = len(plants)
        if p0.linear is None:
            raise BatchUnsupported("plant without amplifier/pea_dynamics")
        Ads = np.stack([p.linear.Ad for p in plants])
        Bds = np.stack([p.linear.Bd for p in plants])
        self.shared = bool(np.all(Ads == Ads[0]) and np.all(Bds == Bds[0]))
        self.AdT = Ads[0].T.copy() if self.shared else Ads
        self.Bd = Bds[0] if self.shared else Bds
        self.x = np.zeros((B, p0.linear.n))
        self.iU = 2 * p0.amp_index if p0.amp_index is not None else None
        self.iw = 2 * (len(p0.lead_blocks) - 1)
        self.u_min = _stack([p.u_min for p in plants])
        self.u_max = _stack([p.u_max for p in plants])
        self.last_u = np.zeros(B)
        self.tail = []
        for j, blk in enumerate(p0.blocks):
            rows = [p.blocks[j] for p in plants]
            if isinstance(blk, MPIHysteresis):
                prm = [b.model.params for b in rows]
                orders = [o for o, _ in sorted(prm[0].poly.items())]
                self.tail.append(("mpi", {
                    "r": _stack([q.thresholds for q in prm]),
                    "w": _stack([q.weights for q in prm]),
                    "poly": [(o, _stack([q.poly[o] for q in prm])) for o in orders],
                    "h": np.zeros((B, len(prm[0].thresholds)))}))
            elif isinstance(blk, Creep):
                a = _stack([b.bank.a for b in rows])
                self.tail.append(("creep", {"a": a, "b": 1.0 - a, "g": _stack([b.g for b in rows]),
                                            "y": np.zeros(a.shape)}))
            elif isinstance(blk, Sensor):
                st = {"noise": _stack([b.noise for b in rows]), "offset": _stack([b.offset for b in rows]),
                      "sos": None}
                if blk.filter is not None:
                    sos = np.stack([b.filter.sos for b in rows])        # (B, nsec, 6)
                    st["sos"] = [tuple(sos[:, i, c] for c in range(6)) for i in range(sos.shape[1])]
                    st["z"] = np.zeros((sos.shape[1], 2, B))
                # the scalar sensor's stream: normal 0 went into d_0 (initial_output), 1.. into the steps
                z = np.zeros((n_steps, B))
                cache = {}
                for i, b in enumerate(rows):
                    if b.noise > 0:
                        if b.seed not in cache:
                            cache[b.seed] = np.random.default_rng(b.seed).standard_normal(n_steps + 1)[1:]
                        z[:, i] = cache[b.seed]
                st["normals"] = z
                self.tail.append(("sensor", st))
            else:
                raise BatchUnsupported(f"plant block '{blk.type_name}' has no batched path here")
        self.k = 0
        self.v_true = None                # the stage's displacement before the (last) sensor block

    @staticmethod
    def _signature(p):
        out = [len(p.lead_blocks), p.amp_index]
        for b in p.blocks:
            if isinstance(b, MPIHysteresis):
                out.append(("mpi", len(b.model.params.thresholds), tuple(sorted(b.model.params.poly))))
            elif isinstance(b, Creep):
                out.append(("creep", len(b.g)))
            elif isinstance(b, Sensor):
                out.append(("sensor", None if b.filter is None else b.filter.sos.shape))
            else:
                out.append((type(b).__name__,))
        return out

    def step(self, u):
        if not np.isfinite(u).all():                        # hold the last good command
            u = np.where(np.isfinite(u), u, self.last_u)
        u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        self.last_u = u
        if self.shared:
            x = self.x @ self.AdT + u[:, None] * self.Bd
        else:
            x = np.einsum("bij,bj->bi", self.AdT, self.x) + u[:, None] * self.Bd
        self.x = x
        U = x[:, self.iU] if self.iU is not None else u
        v = x[:, self.iw]
        k = self.k
        self.v_true = None
        for kind, st in self.tail:
            if kind == "mpi":                     # Eqs. 4, 3, 6
                vv = v[:, None]
                h = np.maximum(vv - st["r"], np.minimum(vv + st["r"], st["h"]))
                st["h"] = h
                p = (st["w"] * h).sum(axis=1)
                v = 0.0
                for order, c in st["poly"]:
                    v = v + c * p ** order
            elif kind == "creep":
                y = st["a"] * st["y"] + st["b"] * v[:, None]
                st["y"] = y
                v = v + (st["g"] * y).sum(axis=1)
            else:                                 # sensor: SOS low-pass, noise, offset
                self.v_true = v
                if st["sos"] is not None:
                    z = st["z"]
                    for i, (b0, b1, b2, a0, a1, a2) in enumerate(st["sos"]):
                        y = b0 * v + z[i, 0]
                        z[i, 0] = b1 * v - a1 * y + z[i, 1]
                        z[i, 1] = b2 * v - a2 * y
                        v = y
                v = v + st["noise"] * st["normals"][k]
                v = v + st["offset"]
        if self.v_true is None:
            self.v_true = v
        self.k += 1
        return v, U


# --- the loop -----------------------------------------------------------------------------------------
def _group_key(sc, g: GraphCores):
    return (sc.n_samples, sc.fs, repr(_Plant._signature(g.plant)))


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
    for i, (sc, g) in enumerate(zip(scenarios, cores)):
        groups.setdefault(_group_key(sc, g), []).append(i)
    out: list = [None] * len(scenarios)
    for (n, fs, _), idx in groups.items():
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
    plant = _Plant([g.plant for g in cores], n)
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
        st[0] = np.array([_true_d0(g.plant) for g in cores])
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


def _true_d0(plant) -> float:
    """The displacement at rest before the last sensor block (0 V in; the blocks start at rest)."""
    has_sensor = any(isinstance(b, Sensor) for b in plant.blocks)
    return 0.0 if has_sensor else float(plant.initial_output()[0])
