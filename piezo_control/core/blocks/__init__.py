"""Plant blocks, each registered by its ``type`` name in a model file (see piezo_control.core.modelfile).

Signal chain, u [V] -> d [µm]:

    amplifier (G_VA, Eq. 8) -> pea_dynamics (G_PEA, Eq. 9) -> mpi (Eqs. 3–6) -> creep -> ... -> sensor

The leading linear blocks (amplifier, pea_dynamics) are driven by the held DAC output and are
discretised together (ZOH, see piezo_control.core.models.linear); every later block acts on sampled signals
and has ``step(x) -> y`` at the same sample, a vectorised ``run(xs)`` and ``reset()``.  ``step`` also
takes arrays of shape (B,) for B scenarios advanced together.
"""
from __future__ import annotations

import math
from operator import mul

import numpy as np
from scipy import signal

from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.numeric import is_scalar
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI

BLOCK_TYPES: dict[str, type] = {}


def register(name):
    def deco(cls):
        BLOCK_TYPES[name] = cls
        cls.type_name = name
        return cls
    return deco


def _finite(name, v, lo=None, hi=None, lo_open=False):
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ValueError(f"{name} must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and v > hi:
        raise ValueError(f"{name} must be <= {hi}")
    return v


class Block:
    """Base: a sampled-signal block; ``continuous_input`` blocks are handled by the Plant."""

    continuous_input = False
    type_name = "?"

    def reset(self):
        pass

    def step(self, x):
        raise NotImplementedError

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        return np.array([self.step(x) for x in xs])


@register("amplifier")
class Amplifier(Block):
    """Voltage amplifier G_VA (seed 000 Eqs. 2, 8) with its input range (BPA100: 0–10 V in)."""

    continuous_input = True

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.tf = SecondOrder.from_dict(spec)
        lim = spec.get("input_limits_v", [0.0, 10.0])
        self.u_min, self.u_max = float(lim[0]), float(lim[1])
        if not self.u_min < self.u_max:
            raise ValueError("input_limits_v must be [min, max] with min < max")


@register("pea_dynamics")
class PEADynamics(Block):
    """Rate-dependent part of the PEA, G_PEA (seed 000 Eqs. 7, 9), U -> W."""

    continuous_input = True

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.tf = SecondOrder.from_dict(spec)


@register("mpi")
class MPIHysteresis(Block):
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

    def reset(self):
        self.model.reset()

    def step(self, x):
        return self.model.step(x)

    def run(self, xs):
        return self.model.run(xs)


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
        z = self._batch
        for i, (b0, b1, b2, a0, a1, a2) in enumerate(self._sosl):
            y = b0 * x + z[i, 0]
            z[i, 0] = b1 * x - a1 * y + z[i, 1]
            z[i, 1] = b2 * x - a2 * y
            x = y
        return x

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


def build_block(spec: dict, fs: float, seed: int = 0) -> Block:
    cls = BLOCK_TYPES[spec["type"]]
    return cls(spec, fs, seed)


from piezo_control.core.blocks import effects as _effects  # noqa: E402,F401  (registers the diagnosis catalog: piezo_control/core/blocks/effects.py)
