"""The simulated stage: a chain of blocks from a model file, u [V] -> (d [µm], U [V]).

Timing: ``step(u_k)`` holds u_k over [kT, (k+1)T] and returns the sensor reading d_{k+1} and the
amplified voltage U_{k+1} at the next sample, so a controller always acts on the previous reading
(one sample of loop delay, as on a real DAQ).  ``initial_output()`` is the reading at k = 0.

The chain: every maximal run of consecutive linear blocks (``linear``, ``amplifier``,
``pea_dynamics``, any order; piezo_control.core.blocks.Linear) is discretised jointly as ONE ZOH cascade
(``LinearRun``; piezo_control.core.models.linear.DiscreteCascade), every other block acts on sampled
signals at the sample.  A run at the start of the chain is driven by the DAC's held u_k.  A run after
a sampled block (a Hammerstein stage ``mpi -> linear``, a filter after the sensor, ...) is driven by
that block's sampled output x_{k+1}, treated as held over the sample that produced it, [kT, (k+1)T]:
``s_{k+1} = Ad s_k + Bd x_{k+1}``, output ``C s_{k+1} + D x_{k+1}`` at the same sample k+1 (no extra
sample of delay; with a static block in front, ``static -> linear`` and ``linear -> static`` give
the same numbers).  Such a run starts at rest for the signal it sees at rest (``initial_output``).

``U`` is the ``amplifier`` block's output if the chain has one (the first), else u.  Voltage limits
(u is clamped to them): the amplifier's ``input_limits_v`` if there is an amplifier, else the model
file's ``limits.amplifier_input_v`` or ``limits.input_v`` (in that order, as
piezo_control.core.modelfile.limits_of), else unbounded.

Batch path: ``Plant.batch(plants, n_steps)`` -> ``PlantBatch``, B plants of the same structure with
per-row parameters advanced together (each block type's own ``batch`` path).
"""
from __future__ import annotations

import math

import numpy as np

from piezo_control.core.numeric import is_scalar
from piezo_control.core.modelfile import ModelFileError, check_model, load_model

from piezo_control.core.blocks import Amplifier, Linear, LinearRun, Sensor, build_block


def _limits(amp, model: dict, where: str):
    if amp is not None:
        return amp.u_min, amp.u_max
    lim = model.get("limits") or {}
    if not isinstance(lim, dict):
        raise ModelFileError(f"{where}: limits must be a mapping")
    for key in ("amplifier_input_v", "input_v"):          # the order of modelfile.limits_of
        if key in lim:
            v = lim[key]
            ok = (isinstance(v, (list, tuple)) and len(v) == 2
                  and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                  and not any(math.isnan(x) for x in v) and v[0] < v[1])
            if not ok:
                raise ModelFileError(f"{where}: limits.{key} must be [min, max] with min < max")
            return float(v[0]), float(v[1])
    return -math.inf, math.inf


class Plant:
    """The stage of a model file (see the module docstring for the chain and its timing).

    Parameters
    ----------
    model : dict
        A model file's content (piezo_control.core.modelfile).
    sample_rate_hz : float, optional
        Default: the model's ``sample_rate_hz`` (25 kHz).
    seed : int, optional
        Default: the model's ``seed``; block i gets ``seed + i``.

    Attributes
    ----------
    stages : list
        The chain as run: ``LinearRun`` objects and sampled blocks, in signal order.
    linear, lead_blocks, blocks, amp_index
        The seed-000 view: the cascade of the leading linear run (or None), its blocks, the stages
        after it, the amplifier's index in the leading run (or None).
    u_min, u_max : float
        The input range.
    """

    def __init__(self, model: dict, sample_rate_hz: float | None = None, seed: int | None = None):
        where = model.get("_path", "model")
        check_model(model, where)
        self.model = model
        self.fs = float(sample_rate_hz or model.get("sample_rate_hz", 25000))
        self.seed = int(model.get("seed", 0) if seed is None else seed)
        built = [build_block(b, self.fs, seed=self.seed + i) for i, b in enumerate(model["blocks"])]
        self.chain = built
        stages = []
        i = 0
        while i < len(built):
            if isinstance(built[i], Linear):
                j = i
                while j < len(built) and isinstance(built[j], Linear):
                    j += 1
                stages.append(LinearRun(built[i:j], self.fs))
                i = j
            else:
                stages.append(built[i])
                i += 1
        self.stages = stages
        amp = next((b for b in built if isinstance(b, Amplifier)), None)
        self._amp = None                  # (stage index, member index) of the amplifier
        if amp is not None:
            for si, st in enumerate(stages):
                if isinstance(st, LinearRun):
                    for mi, m in enumerate(st.members):
                        if m is amp:
                            self._amp = (si, mi)
        lead = stages[0] if isinstance(stages[0], LinearRun) else None
        self.lead_run = lead
        self.linear = lead.cascade if lead is not None else None
        self.lead_blocks = list(lead.members) if lead is not None else []
        self.blocks = stages[1:] if lead is not None else list(stages)
        self.amp_index = self._amp[1] if (self._amp is not None and lead is not None and self._amp[0] == 0) else None
        self._amp_tail = None             # (index in self.blocks, member index) if the amplifier is later
        if self._amp is not None and self.amp_index is None:
            self._amp_tail = (self._amp[0] - (1 if lead is not None else 0), self._amp[1])
        sensors = [si for si, st in enumerate(stages) if isinstance(st, Sensor)]
        self._i_sensor = sensors[-1] if sensors else None
        self.u_min, self.u_max = _limits(amp, model, where)
        self.reset()

    @classmethod
    def from_file(cls, path, **kw) -> "Plant":
        return cls(load_model(path), **kw)

    @classmethod
    def batch(cls, plants, n_steps: int | None = None) -> "PlantBatch":
        """B plants of the same structure advanced together; see ``PlantBatch``."""
        return PlantBatch(plants, n_steps)

    def reset(self):
        for st in self.stages:
            st.reset()
        self.k = 0
        self._d0 = None
        self._v0 = None
        self._last_u = 0.0          # held when a command is not finite

    def _tail(self, w):
        for b in self.blocks:
            w = b.step(w)
        return w

    def _tail_U(self, scalar: bool):
        st, i = self._amp_tail
        ys = self.blocks[st].last
        return ys[i] if scalar else ys[:, i]

    def initial_output(self):
        """(d_0, U_0): the reading before any command (stage at rest, 0 V).

        Returns
        -------
        d_0 : float
        U_0 : float
            0.0.
        """
        if self._d0 is None:
            w = 0.0
            off = 1 if self.lead_run is not None else 0
            v0 = None
            for j, b in enumerate(self.blocks):
                if j + off == self._i_sensor:
                    v0 = w
                if isinstance(b, LinearRun) and w != 0.0:
                    try:
                        b.reset(w)           # a later run starts at rest for what it sees at rest
                    except ValueError:       # (an integrator has no rest for w != 0: start at 0)
                        b.reset(0.0)
                w = b.step(w)
            self._d0 = w
            self._v0 = w if v0 is None else v0
        return self._d0, 0.0

    def step(self, u):
        """Apply u_k (clamped to the input range) and return (d_{k+1}, U_{k+1}).

        Parameters
        ----------
        u : float or (B,) array
            A non-finite scalar command holds the last good one (an array's NaN becomes 0).

        Returns
        -------
        d, U : float or (B,) array
        """
        scalar = is_scalar(u)
        if scalar:
            u = float(u)
            if not math.isfinite(u):
                u = self._last_u
            u = self.u_min if u < self.u_min else (self.u_max if u > self.u_max else u)
            self._last_u = u
        else:
            u = np.clip(np.nan_to_num(np.asarray(u, dtype=float), nan=0.0), self.u_min, self.u_max)
        if self._d0 is None:
            self.initial_output()
        if self.linear is not None:
            ys = self.linear.step(u)
            if scalar:
                U = ys[self.amp_index] if self.amp_index is not None else u
                w = ys[-1]
            else:
                U = ys[:, self.amp_index] if self.amp_index is not None else u
                w = ys[:, -1]
        else:
            U, w = u, u
        d = self._tail(w)
        if self._amp_tail is not None:
            U = self._tail_U(scalar)
        self.k += 1
        return d, U

    def hold(self, u: float, n: int) -> tuple[float, float]:
        """Apply u for n samples (clamped, NaN held as in step()); returns (d, U) after the last.

        The wall-clock plant node's tick: the leading linear run in closed form (one small matrix
        product), the later stages sample by sample (their vectorised paths cost more than that for a
        dozen samples); same numbers as n step() calls up to rounding.
        """
        u = float(u)
        if not math.isfinite(u):
            u = self._last_u
        u = min(max(u, self.u_min), self.u_max)
        self._last_u = u
        if self._d0 is None:
            self.initial_output()
        if n <= 0:
            raise ValueError("hold needs n >= 1 samples")
        if self.linear is not None:
            ys = self.linear.hold(u, n)
            U = float(ys[-1, self.amp_index]) if self.amp_index is not None else u
            ws = ys[:, -1].tolist()
        else:
            U, ws = u, [u] * n
        tail = [b.step for b in self.blocks]
        d = u
        for w in ws:
            for step in tail:
                w = step(w)
            d = w
        if self._amp_tail is not None:
            U = float(self._tail_U(True))
        self.k += n
        return float(d), U

    def run(self, us) -> tuple[np.ndarray, np.ndarray]:
        """Open-loop: d_1..d_T and U_1..U_T for u_0..u_{T-1} (vectorised where the blocks allow)."""
        us = np.asarray(us, dtype=float).copy()
        bad = ~np.isfinite(us)
        if bad.any():   # hold the last good command, as step() does
            idx = np.where(bad, 0, np.arange(len(us)))
            np.maximum.accumulate(idx, out=idx)
            us = np.where(bad & (np.cumsum(~bad) == 0), self._last_u, us[idx])
        us = np.clip(us, self.u_min, self.u_max)
        if self._d0 is None:
            self.initial_output()
        if self.linear is not None:
            ys = self.linear.run(us)
            U = ys[:, self.amp_index] if self.amp_index is not None else us
            w = ys[:, -1]
        else:
            U, w = us, us
        for b in self.blocks:
            w = b.run(w)
        if self._amp_tail is not None:
            st, i = self._amp_tail
            U = self.blocks[st].last_run[:, i]
        self.k += len(us)
        return w, U


def plant_structure(p: Plant):
    out = [p._amp, p._i_sensor]
    for st in p.stages:
        if isinstance(st, LinearRun):
            out.append(("linear_run", tuple(type(m).__name__ for m in st.members), st.cascade.n))
        else:
            out.append((type(st).__name__,))
    return out


class PlantBatch:
    """B plants of the same structure (block types in the same order) with per-row parameters,
    advanced together: row b equals ``plants[b].step`` sample for sample.

    Each stage runs its block type's batch path (``LinearRun.batch``: shared or per-row ZOH matrices;
    ``MPIHysteresis.batch``, ``Creep.batch``, ``Sensor.batch``: per-row parameters; any other block
    type: a per-row loop of its scalar ``step`` with a ``BatchFallbackWarning``).  The rows start from
    the plants' current states, which are copied (the plants are not changed, except that
    ``initial_output()`` is called on a plant that has not produced d_0 yet, as its first step would).
    The sensor noise of each row continues that plant's own stream: normal 0 went into d_0, normals
    1, 2, ... go into the steps.

    Parameters
    ----------
    plants : sequence of Plant
    n_steps : int, optional
        The number of steps expected (noise streams are drawn ahead for that many; more steps work).

    Attributes
    ----------
    v_true : (B,) array or None
        After a step: the displacement before the last ``sensor`` block (its low-pass, noise and
        offset), the plant's output if it has none.  Before any step: its value at rest.
    k : int
        Steps taken.
    """

    def __init__(self, plants, n_steps: int | None = None):
        plants = list(plants)
        if not plants:
            raise ValueError("a plant batch needs at least one plant")
        sig = [plant_structure(p) for p in plants]
        for b, s in enumerate(sig):
            if s != sig[0]:
                raise ValueError(f"plants of different structure in one batch (row 0 vs row {b})")
        for p in plants:
            if p._d0 is None:
                p.initial_output()
        p0 = plants[0]
        self.n_rows = B = len(plants)
        self.stages = [type(st).batch([p.stages[j] for p in plants], n_steps) for j, st in enumerate(p0.stages)]
        self._amp = p0._amp
        self._i_sensor = p0._i_sensor
        self.u_min = np.array([p.u_min for p in plants], dtype=float)
        self.u_max = np.array([p.u_max for p in plants], dtype=float)
        self.last_u = np.array([p._last_u for p in plants], dtype=float)
        self.d0 = np.array([p._d0 for p in plants], dtype=float)
        self.v_true = np.array([p._v0 for p in plants], dtype=float)
        self.k = 0
        self._B = B

    def initial_output(self):
        """(d_0, U_0), each (B,): the rows' readings at rest (``Plant.initial_output``)."""
        return self.d0.copy(), np.zeros(self._B)

    def step(self, u):
        """Apply u_k (B,) (clamped per row; a non-finite entry holds that row's last good command).

        Returns
        -------
        d, U : (B,) arrays
            The readings d_{k+1} and the amplified voltages U_{k+1}.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (self._B,):
            raise ValueError(f"expected u of shape ({self._B},), got {u.shape}")
        if not np.isfinite(u).all():
            u = np.where(np.isfinite(u), u, self.last_u)
        u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        self.last_u = u
        x = U = u
        v_true = None
        amp_stage, amp_i = self._amp if self._amp is not None else (-1, 0)
        for j, st in enumerate(self.stages):
            if j == self._i_sensor:
                v_true = x
            x = st.step(x)
            if j == amp_stage:
                U = st.output(amp_i)
        self.v_true = x if v_true is None else v_true
        self.k += 1
        return x, U
