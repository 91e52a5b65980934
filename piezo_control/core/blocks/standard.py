"""The standard plant blocks (linear, amplifier, pea_dynamics, mpi, creep, sensor) and their batch paths.

See piezo_control.core.blocks for the chain.  Every block type here has ``batch(rows)`` returning an
object with ``step(x: (B,)) -> (B,)`` that advances B rows (one block per row, each with its own
parameters, starting from that block's current state, which is copied) sample for sample as the rows'
scalar ``step`` would.
"""
from __future__ import annotations

import copy
import math
from operator import mul

import numpy as np
from scipy import signal

from piezo_control.core.models.bouc_wen import BoucWen, BoucWenParams, advance as bouc_wen_advance
from piezo_control.core.models.linear import DiscreteCascade, LinearSystem
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI, play_step, polynomial
from piezo_control.core.models.preisach_lssvm import load_sidecar
from piezo_control.core.numeric import is_scalar

from piezo_control.core.blocks.base import Block, ModelBlock, _finite, register


def _stack(vals) -> np.ndarray:
    return np.asarray(vals, dtype=float)


def _same(name: str, vals):
    if any(v != vals[0] for v in vals[1:]):
        raise ValueError(f"{name}: rows of different structure in one batch ({vals[0]} vs another)")


# --- linear blocks ----------------------------------------------------------------------------------
@register("linear")
class Linear(Block):
    """A continuous LTI block of any order, placeable anywhere in the chain.

    Model file: ``{type: linear, num: [...], den: [...]}`` (highest power first; proper, zeros allowed)
    or ``{type: linear, A: [[..]], B: [..], C: [..], D: [..]}`` (SISO; D optional), or the second-order
    form ``gain``/``natural_freq_hz`` (or ``natural_freq_rad_s``)/``damping`` (seed 000 Eq. 1); optional
    ``name`` (used in error messages).  No pole with real part > 0.  See
    piezo_control.core.models.linear.LinearSystem.

    In a Plant, every maximal run of consecutive linear blocks is discretised jointly (one ZOH
    cascade, ``LinearRun``).  Stand-alone (``step``/``run`` of the block itself) the block is its own
    one-block ZOH cascade driven by its input held over the sample, exactly as in a run of one.
    """

    continuous_input = True

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        name = spec.get("name")
        if name is not None and not isinstance(name, str):
            raise ValueError("name must be a string")
        self.name = name
        try:
            self.system = LinearSystem.from_dict(spec)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"'{name}': {exc}" if name else str(exc)) from None
        s = self.system
        self.tf = s.second_order if s.second_order is not None else s   # the seed-000 API: a SecondOrder
        self.fs = float(fs)
        self._own = None

    def _cascade(self) -> DiscreteCascade:
        if self._own is None:
            self._own = DiscreteCascade([self.system], self.fs)
        return self._own

    def reset(self):
        if self._own is not None:
            self._own.reset(0.0)

    def step(self, x):
        ys = self._cascade().step(x)
        return ys[-1] if is_scalar(x) else ys[:, -1]

    def run(self, xs):
        return self._cascade().run(xs)[:, -1]

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return LinearRunBatch([r._cascade() for r in rows])


@register("amplifier")
class Amplifier(Linear):
    """Voltage amplifier G_VA (seed 000 Eqs. 2, 8) with its input range (BPA100: 0–10 V in).

    Any form of the ``linear`` block (the paper's ``num: [b0]``, ``den: [1, a1, a0]`` of Eq. 8, the
    gain/natural frequency/damping of Eq. 2, or any order), plus ``input_limits_v: [min, max]``
    (default [0, 10]), the plant's input range.  Its output is the plant's U.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        super().__init__(spec, fs, seed)
        lim = spec.get("input_limits_v", [0.0, 10.0])
        if not isinstance(lim, (list, tuple)) or len(lim) != 2:
            raise ValueError("input_limits_v must be [min, max] with min < max")
        self.u_min, self.u_max = float(lim[0]), float(lim[1])
        if not self.u_min < self.u_max:
            raise ValueError("input_limits_v must be [min, max] with min < max")


@register("pea_dynamics")
class PEADynamics(Linear):
    """Rate-dependent part of the PEA, G_PEA (seed 000 Eqs. 7, 9), U -> W; any form of ``linear``."""


class LinearRun(Block):
    """Consecutive linear blocks discretised jointly: one ZOH cascade (piezo_control.core.models.linear).

    ``step(x)`` holds x over the sample and returns the last member's output at the end of it (every
    member's output is kept in ``last``); ``run(xs)`` the same over a sequence (``last_run``: (T, m)).
    """

    type_name = "linear_run"
    continuous_input = True

    def __init__(self, members, fs: float):
        self.members = list(members)
        self.cascade = DiscreteCascade([b.system for b in self.members], fs)
        self.last = None
        self.last_run = None

    def reset(self, x0: float = 0.0):
        self.cascade.reset(x0)
        self.last = None
        self.last_run = None

    def step(self, x):
        ys = self.cascade.step(x)
        self.last = ys
        return ys[-1] if is_scalar(x) else ys[:, -1]

    def run(self, xs):
        ys = self.cascade.run(xs)
        self.last_run = ys
        return ys[:, -1]

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return LinearRunBatch([r.cascade for r in rows])


class LinearRunBatch:
    """B discretised cascades of the same shape (shared or per-row matrices), ``x+ = Ad x + Bd u``.

    ``step(u: (B,))`` returns the last block's output (B,); ``output(i)`` any block's at that sample.
    """

    def __init__(self, cascades):
        cs = list(cascades)
        c0 = cs[0]
        _same("linear run", [(c.n, c.n_out, c.state_outputs) for c in cs])
        Ads = np.stack([c.Ad for c in cs])
        Bds = np.stack([c.Bd for c in cs])
        self.shared = bool(np.all(Ads == Ads[0]) and np.all(Bds == Bds[0]))
        self.AdT = Ads[0].T.copy() if self.shared else Ads
        self.Bd = Bds[0] if self.shared else Bds
        Cs = np.stack([c.C for c in cs])
        Ds = np.stack([c.D for c in cs])
        self.shared_out = bool(np.all(Cs == Cs[0]) and np.all(Ds == Ds[0]))
        self.C, self.D = (Cs[0], Ds[0]) if self.shared_out else (Cs, Ds)
        self.sel = c0.state_outputs
        self.n_out = c0.n_out
        self.x = np.array([c._xl for c in cs], dtype=float).reshape(len(cs), c0.n)
        self.u = np.array([c._u for c in cs], dtype=float)

    def step(self, u):
        if self.shared:
            x = self.x @ self.AdT + u[:, None] * self.Bd
        else:
            x = np.einsum("bij,bj->bi", self.AdT, self.x) + u[:, None] * self.Bd
        self.x = x
        self.u = u
        return self.output(self.n_out - 1)

    def output(self, i: int):
        """Block i's output at the current sample, (B,)."""
        if self.sel is not None:
            return self.x[:, self.sel[i]]
        if self.shared_out:
            return self.x @ self.C[i] + self.D[i] * self.u
        return np.einsum("bj,bj->b", self.x, self.C[:, i]) + self.D[:, i] * self.u


# --- hysteresis -------------------------------------------------------------------------------------
@register("mpi")
class MPIHysteresis(ModelBlock):
    """Modified PI hysteresis W -> d (Eqs. 3–6), with an optional temperature dependence.

    Temperature (seed 000 Table 5 reports that tracking degrades a little with temperature): the
    piezoelectric gain scales by ``1 + gain_tc_per_k (T - T_ref)`` and the hysteretic weights (r > 0) by
    ``1 + width_tc_per_k (T - T_ref)``, the r = 0 weight taking up the difference so that the total
    weight (the slope at the branch ends) is kept.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        base = MPIParams(list(spec["thresholds"]), list(spec["weights"]), dict(spec.get("poly", {1: 1.0}))).validate()
        self.temperature_c = _finite("temperature_c", spec.get("temperature_c", 25.0), -50, 150)
        self.reference_c = _finite("reference_temperature_c", spec.get("reference_temperature_c", 25.0), -50, 150)
        self.gain_tc = _finite("gain_tc_per_k", spec.get("gain_tc_per_k", 0.0), -0.05, 0.05)
        self.width_tc = _finite("width_tc_per_k", spec.get("width_tc_per_k", 0.0), -0.05, 0.05)
        dT = self.temperature_c - self.reference_c
        w = np.asarray(base.weights, dtype=float)
        r = np.asarray(base.thresholds, dtype=float)
        hyst = r > 0
        total = w.sum()
        w2 = w.copy()
        w2[hyst] *= 1 + self.width_tc * dT
        if np.any(~hyst):
            w2[np.argmin(r)] += total - w2.sum()
        g = 1 + self.gain_tc * dT
        poly = {k: v * g for k, v in base.poly.items()}
        self.params = MPIParams(r.tolist(), w2.tolist(), poly)
        self.model = ModifiedPI(self.params)

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return MPIBatch(rows)


class MPIBatch:
    """Eqs. 4, 3, 6 for B rows with per-row thresholds, weights and polynomial coefficients."""

    def __init__(self, rows):
        prm = [b.model.params for b in rows]
        _same("mpi", [(len(q.thresholds), tuple(sorted(q.poly))) for q in prm])
        orders = sorted(prm[0].poly)
        self.r = _stack([q.thresholds for q in prm])
        self.w = _stack([q.weights for q in prm])
        self.poly = [(o, _stack([q.poly[o] for q in prm])) for o in orders]
        self.h = _stack([b.model.bank._hl for b in rows])

    def step(self, v):
        self.h = h = play_step(v, self.r, self.h)                         # Eq. 4
        p = (self.w * h).sum(axis=1)                                      # Eq. 3
        return polynomial(self.poly, p)                                   # Eq. 6


@register("bouc_wen")
class BoucWenHysteresis(ModelBlock):
    """Seed 003's Bouc–Wen hysteresis (Eq. 1), exact for an input linear between samples
    (``core/models/bouc_wen.py``).  Spec: ``d``, ``a``, ``b``, ``c`` (b > |c|), in the units of the block's
    input and output (seed 003's stage puts a gain before it: ``config/stage_seed003.yaml``)."""

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        try:
            prm = BoucWenParams(**{k: spec[k] for k in ("d", "a", "b", "c")})
        except KeyError as exc:
            raise ValueError(f"bouc_wen needs d, a, b and c (missing {exc.args[0]})") from None
        self.model = BoucWen(prm)

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return _BoucWenBatch(rows)


class _BoucWenBatch:
    """Eq. 1 for B rows, each with its own d, a, b, c (one ``advance`` for all)."""

    def __init__(self, rows):
        p = [r.model.p for r in rows]
        self.d, self.a, self.b, self.c = (np.array([getattr(q, k) for q in p]) for k in ("d", "a", "b", "c"))
        self.H = np.array([r.model.H for r in rows])
        self.v = np.array([r.model.v for r in rows])

    def step(self, x):
        x = np.asarray(x, dtype=float)
        self.H = bouc_wen_advance(self.H, x - self.v, self.a, self.b, self.c)
        self.v = x
        return self.d * x - self.H


@register("preisach_lssvm")
class PreisachLSSVMHysteresis(ModelBlock):
    """Seed 002's modified Preisach model (stop operators and an LS-SVM, Eqs. 6–19,
    ``core/models/preisach_lssvm.py``) as a forward block: its arrays in a sidecar ``.npz`` the spec names
    (``sidecar``, resolved next to the model file) and checksums (``sha256``).  Its rate feature is the
    input's derivative at the rate the block runs at (``fs``).  The batch path is the per-row fallback."""

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        unknown = sorted(set(spec) - {"type", "name", "sidecar", "sha256", "_sidecar"})
        if unknown:
            raise ValueError(f"unknown key(s) {', '.join(map(str, unknown))} (known: sidecar, sha256)")
        for k in ("sidecar", "sha256"):
            if k not in spec:
                raise ValueError(f"preisach_lssvm needs {k}")
        self.model = load_sidecar(spec.get("_sidecar", spec["sidecar"]), spec["sha256"], fs)


# --- creep ------------------------------------------------------------------------------------------
class FirstOrderBank:
    """y_j[k] = a_j y_j[k-1] + (1 - a_j) x[k]: exact for a sampled input held over a sample."""

    def __init__(self, time_constants_s, fs):
        self.a = [math.exp(-1.0 / (fs * tau)) for tau in time_constants_s]
        self._ab = [(a, 1.0 - a) for a in self.a]
        self.reset()

    def reset(self, x0=0.0):
        self.y = [x0 for _ in self.a]
        self._batch = None

    def step(self, x):
        if is_scalar(x):
            self.y = y = [a * yp + b * x for (a, b), yp in zip(self._ab, self.y)]
            return y
        x = np.asarray(x, dtype=float)
        if self._batch is None or self._batch.shape[0] != x.shape[0]:
            self._batch = np.tile(np.asarray(self.y, dtype=float), (x.shape[0], 1))
        a = np.asarray(self.a)
        self._batch = a * self._batch + (1 - a) * x[:, None]
        return self._batch.T


@register("creep")
class Creep(Block):
    """Linear creep: d = x + sum_j g_j LP_j(x), LP_j first-order lags with time constants tau_j.

    After a step of size X the output keeps moving by ``X sum_j g_j (1 - exp(-t / tau_j))`` — the slow
    logarithmic-looking drift of piezo stacks, written as a few time constants (a standard linear
    creep operator; seed 004 models DEA creep in the same spirit).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        g = [_finite("creep gain", v, 0, 1) for v in spec["gains"]]
        tau = [_finite("creep time constant", v, 0, None, lo_open=True) for v in spec["time_constants_s"]]
        if len(g) != len(tau) or not g:
            raise ValueError("creep needs as many gains as time_constants_s (at least one)")
        self.g, self.tau = g, tau
        self.bank = FirstOrderBank(tau, fs)

    def reset(self):
        self.bank.reset()

    def step(self, x):
        ys = self.bank.step(x)
        if is_scalar(x):
            return x + sum(map(mul, self.g, ys))
        return x + np.tensordot(self.g, ys, axes=1)

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        out = xs.copy()
        for g, a, j in zip(self.g, self.bank.a, range(len(self.g))):
            y, zf = signal.lfilter([1 - a], [1, -a], xs, zi=[a * self.bank.y[j]])
            self.bank.y[j] = float(y[-1]) if len(y) else self.bank.y[j]
            out += g * y
        return out

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return CreepBatch(rows)


class CreepBatch:
    """The first-order bank and the weighted sum of ``Creep`` for B rows (per-row gains and lags)."""

    def __init__(self, rows):
        _same("creep", [len(b.g) for b in rows])
        self.a = _stack([b.bank.a for b in rows])
        self.b = 1.0 - self.a
        self.g = _stack([b.g for b in rows])
        self.y = _stack([b.bank.y for b in rows])

    def step(self, v):
        y = self.a * self.y + self.b * v[:, None]
        self.y = y
        return v + (self.g * y).sum(axis=1)


# --- sensor -----------------------------------------------------------------------------------------
def sos_step(sections, z, x):
    """One sample of a cascade of second-order sections (transposed direct form II) on (B,) rows:
    ``sections`` are (b0, b1, b2, a0, a1, a2) with a0 = 1, each coefficient a scalar (shared) or a (B,)
    array (per row); ``z`` the (n_sections, 2, B) state, updated in place.  Returns the output (B,)."""
    for i, (b0, b1, b2, a0, a1, a2) in enumerate(sections):
        y = b0 * x + z[i, 0]
        z[i, 0] = b1 * x - a1 * y + z[i, 1]
        z[i, 1] = b2 * x - a2 * y
        x = y
    return x


class DigitalFilter:
    """A scipy.signal IIR filter in SOS form with a per-sample path (for the sample loop)."""

    def __init__(self, sos: np.ndarray):
        self.sos = np.atleast_2d(np.asarray(sos, dtype=float))
        self.reset()

    def reset(self, x0=0.0):
        zi = signal.sosfilt_zi(self.sos) * x0
        self.z = zi.tolist()
        self._sosl = self.sos.tolist()
        self._batch = None

    def step(self, x):
        if is_scalar(x):
            for i, (b0, b1, b2, a0, a1, a2) in enumerate(self._sosl):
                z0, z1 = self.z[i]
                y = b0 * x + z0
                self.z[i] = [b1 * x - a1 * y + z1, b2 * x - a2 * y]
                x = y
            return x
        x = np.asarray(x, dtype=float)
        if self._batch is None or self._batch.shape[1] != x.shape[0]:
            self._batch = np.repeat(np.asarray(self.z)[:, :, None], x.shape[0], axis=2)
        return sos_step(self._sosl, self._batch, x)

    def run(self, xs):
        y, zf = signal.sosfilt(self.sos, np.asarray(xs, dtype=float), zi=np.asarray(self.z))
        self.z = zf.tolist()
        return y


@register("sensor")
class Sensor(Block):
    """Displacement sensor: anti-alias low-pass (Butterworth, digital), offset, white noise.

    The strain-gauge bridge of seed 000's rig is read by a 25 kHz DAQ, which must filter below the
    12.5 kHz Nyquist frequency; ``lowpass_hz`` models that filter (None = ideal).  The noise is
    Gaussian with ``noise_std_um``, seeded (``seed`` of the model file) so runs are reproducible.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.noise = _finite("noise_std_um", spec.get("noise_std_um", 0.0), 0, 1.0)
        self.offset = _finite("offset_um", spec.get("offset_um", 0.0))
        lp = spec.get("lowpass_hz")
        self.filter = None
        if lp is not None:
            lp = _finite("lowpass_hz", lp, 0, fs / 2, lo_open=True)
            if lp >= fs / 2:
                raise ValueError(f"lowpass_hz must be below the Nyquist frequency {fs / 2:g} Hz")
            order = int(spec.get("order", 2))
            if not 1 <= order <= 8:
                raise ValueError("sensor order must be 1..8")
            self.filter = DigitalFilter(signal.butter(order, lp, fs=fs, output="sos"))
        self.seed = int(spec.get("seed", seed))
        self.reset()

    NOISE_CHUNK = 4096

    def reset(self):
        self.rng = np.random.default_rng(self.seed)
        self._pending = []          # normals drawn ahead for the per-sample path, in stream order
        if self.filter is not None:
            self.filter.reset()

    def _normals(self, n: int) -> np.ndarray:
        # Drawing ahead in chunks gives the same stream as one draw per sample (numpy Generator), so
        # step() and run() stay sample-for-sample equal whatever mix of them is used.
        # _pending holds the next normals last-first (step() pops from the end)
        k = min(n, len(self._pending))
        take = self._pending[len(self._pending) - k:][::-1]
        del self._pending[len(self._pending) - k:]
        if len(take) < n:
            take = np.concatenate([take, self.rng.standard_normal(n - len(take))])
        return np.asarray(take, dtype=float)

    def step(self, x):
        y = self.filter.step(x) if self.filter is not None else x
        if self.noise > 0:
            if is_scalar(x):
                if not self._pending:
                    self._pending = self.rng.standard_normal(self.NOISE_CHUNK).tolist()
                    self._pending.reverse()
                y = y + self.noise * self._pending.pop()
            else:
                y = y + self.noise * self._normals(int(np.size(x))).reshape(np.shape(x))
        return y + self.offset

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        y = self.filter.run(xs) if self.filter is not None else xs.copy()
        if self.noise > 0:
            y = y + self.noise * self._normals(xs.size).reshape(xs.shape)
        return y + self.offset

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return SensorBatch(rows, n_steps)


class SensorBatch:
    """``Sensor`` for B rows: per-row SOS low-pass, offset and noise level.

    The noise of each row is that row's own scalar stream, continued from where the row's sensor is
    (its pending normals, then a copy of its generator): for a plant after ``initial_output()`` normal
    0 went into d_0 and normals 1, 2, ... go into the steps, as ``Sensor.step`` would draw them.  Rows
    whose streams are in the same state share one draw.  Streams are drawn ahead, ``n_steps`` at first
    (if given), then ``Sensor.NOISE_CHUNK`` at a time.
    """

    def __init__(self, rows, n_steps: int | None = None):
        B = len(rows)
        _same("sensor", [None if b.filter is None else b.filter.sos.shape for b in rows])
        self.noise = _stack([b.noise for b in rows])
        self.offset = _stack([b.offset for b in rows])
        self.sos = None
        if rows[0].filter is not None:
            sos = np.stack([b.filter.sos for b in rows])                       # (B, nsec, 6)
            self.sos = [tuple(sos[:, i, c] for c in range(6)) for i in range(sos.shape[1])]
            self.z = np.transpose(np.array([b.filter.z for b in rows], dtype=float), (1, 2, 0)).copy()
        self._groups = {}
        for i, b in enumerate(rows):
            if b.noise > 0:
                key = (repr(b.rng.bit_generator.state), tuple(b._pending))
                g = self._groups.get(key)
                if g is None:
                    g = self._groups[key] = [copy.deepcopy(b.rng), b._pending[::-1], []]
                g[2].append(i)
        self.any_noise = bool(self._groups)
        self._chunk = int(n_steps) if n_steps else Sensor.NOISE_CHUNK
        self._buf = np.zeros((0, B))
        self._pos = 0

    def _refill(self):
        m = max(self._chunk, 1)
        Z = np.zeros((m, self.noise.size))
        for gen, pend, cols in self._groups.values():
            take = pend[:m]
            del pend[:m]
            vals = np.asarray(take, dtype=float)
            if vals.size < m:
                vals = np.concatenate([vals, gen.standard_normal(m - vals.size)])
            Z[:, cols] = vals[:, None]
        self._buf, self._pos = Z, 0
        self._chunk = Sensor.NOISE_CHUNK

    def step(self, v):
        if self.sos is not None:
            v = sos_step(self.sos, self.z, v)
        if self.any_noise:
            if self._pos >= self._buf.shape[0]:
                self._refill()
            v = v + self.noise * self._buf[self._pos]
            self._pos += 1
        return v + self.offset
