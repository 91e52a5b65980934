"""A fast, exact re-simulation of a plant-model chain for the diagnosis (no sensor noise).

``Chain(model, fs)`` splits the model into the leading linear cascade (amplifier, pea_dynamics: ZOH,
as ``Plant``), the sampled blocks before the ``mpi`` (voltage), the ``mpi`` and the blocks after it,
and simulates a recorded input in the recording's sample convention (``d[k]`` responds to
``u[0..k-1]``; ``d[0]`` is the reading at rest, as ``Plant.initial_output``).  The result equals
``Plant.run`` with the sensor noise switched off (tested), but the play operators run by monotone
segments (``prandtl_ishlinskii.play_operators``), ~200x faster on smooth inputs, and the intermediate
signals are kept so that a fit can change one part and re-run only what follows.

The nominal model's own parameters that a fit may change (the "parameter error" of the diagnosis):
``gain`` (multiplies the mpi output), ``width`` (multiplies the hysteretic weights, r > 0) and
``cubic`` (multiplies the mpi polynomial's coefficients of order >= 3).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from scipy import signal

from piezo_control.core.blocks import MPIHysteresis, build_block
from piezo_control.core.blocks.effects import EFFECT_NAMES, EFFECT_STAGE
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, play_operators, polynomial
from piezo_control.core.plant import Plant

SENSOR_TYPES = ("sensor", "sensor_lowpass")
#: block types that hold a hysteresis: a nominal with none of them may be offered the catalog's ``hysteresis``
HYSTERESIS_TYPES = frozenset({"mpi", "bouc_wen", "preisach_lssvm", "one_sided_hysteresis", "rate_dependent_hysteresis",
                              "hysteresis"})
NOMINAL_PARAMS = ("gain", "width", "cubic")
#: order of the effect blocks within a stage (creep is also a nominal block type)
STAGE_ORDER = {n: i for i, n in enumerate(("amplifier_dynamics", "slew_rate_limit", "time_delay", "hysteresis",
                                           "electrostriction", "gain_drift", "asymmetric_saturation", "rate_dependent_hysteresis", "creep",
                                           "resonance", "thermal_drift", "sensor_lowpass"))}


@dataclass(frozen=True)
class Shape:
    """The mpi's own parameters, free in the diagnosis (issue 11: misspecification before physics): every
    weight w_i and the polynomial coefficients c_j (Eqs. 3-6, x = sum_j c_j (H w)^j).  Hashable (tuples),
    so a simulation can be cached on it.  ``theta`` arguments below take a Shape or the three factors."""

    weights: tuple
    poly: tuple            # ((order, c_j), ...) in the model's order

    @classmethod
    def of(cls, mpi) -> "Shape":
        return cls(tuple(float(w) for w in mpi.weights), tuple((int(k), float(v)) for k, v in mpi.poly.items()))

    def moved(self, dw, dpoly: dict) -> "Shape":
        """This shape plus weight changes ``dw`` and polynomial changes {order: dc}."""
        return Shape(tuple(float(a + b) for a, b in zip(self.weights, dw)),
                     tuple((k, float(c + dpoly.get(k, 0.0))) for k, c in self.poly))


def noiseless(model: dict) -> dict:
    m = copy.deepcopy(model)
    for b in m["blocks"]:
        if b.get("type") == "sensor":
            b["noise_std_um"] = 0.0
    return m


class Chain:
    """The nominal model, split for re-simulation; effects are inserted by name and spec."""

    def __init__(self, model: dict, fs: float):
        self.model = noiseless(model)
        self.fs = float(fs)
        self.plant = Plant(self.model, sample_rate_hz=self.fs)
        blocks = self.model["blocks"]
        n_lead = len(self.plant.lead_blocks)
        tail = blocks[n_lead:]
        i_mpi = next((i for i, b in enumerate(tail) if b["type"] == "mpi"), None)
        self.pre = tail[:i_mpi] if i_mpi is not None else []
        self.mpi_spec = tail[i_mpi] if i_mpi is not None else None
        post = tail[i_mpi + 1:] if i_mpi is not None else tail
        self.post = [b for b in post if b["type"] not in SENSOR_TYPES]
        self.sensor = [b for b in post if b["type"] in SENSOR_TYPES]
        if self.mpi_spec is not None:
            mb = MPIHysteresis(self.mpi_spec, self.fs)
            self.mpi = mb.params
        else:
            self.mpi = None
        ident = model.get("identification") or {}
        self.sign = float(ident.get("output_sign", 1.0) or 1.0)
        self._cache = {}
        self._blocks = {}
        self._xkey = None
        self.lacks_hysteresis = not any(b.get("type") in HYSTERESIS_TYPES for b in self.model["blocks"])

    # --- the pieces -----------------------------------------------------------------------------
    def voltage(self, u: np.ndarray) -> np.ndarray:
        """The lead cascade's output in the record's convention: [0, W_1 .. W_{T-1}] (W after u_{k-1})."""
        key = ("W", id(u), len(u))
        hit = self._cache.get(key)
        if hit is not None and hit[0] is u:        # the same array (the entry keeps it alive: its id is not reused)
            return hit[1]
        p = self.plant
        us = np.clip(np.asarray(u, dtype=float)[:-1], p.u_min, p.u_max)
        if p.linear is not None:
            W = signal.sosfilt(self._lead_sos(), us)
        else:
            W = us
        W = np.concatenate([[0.0], W])
        self._cache = {key: (u, W)}
        return W

    def _lead_sos(self):
        """The lead cascade u_k -> W_{k+1} (last block's output at the next sample) as SOS (scipy's
        dlsim is a Python loop, ~20 µs a sample): x+ = Ad x + Bd u, W_{k+1} = C Ad x_k + C Bd u_k, x_0 = 0."""
        if getattr(self, "_sos", None) is None:
            lin = self.plant.linear
            c = lin.C[-1:, :]
            b, a = signal.ss2tf(lin.Ad, lin.Bd[:, None], c @ lin.Ad, c @ lin.Bd[:, None])
            self._sos = signal.tf2sos(np.atleast_1d(b[0]), a)
        return self._sos

    _blocks: dict = {}

    def _run_specs(self, specs, x, fs):
        """The blocks of ``specs`` in turn on ``x``, each from its reset state.  The outputs of the last call
        on each input are kept: when ``x`` is the same array and the specs begin alike (a fit that changes
        only a later block: a sensor filter after an accepted creep), that prefix is not run again -- the
        same numbers, as every block runs from reset on its whole input."""
        cache = self._blocks
        keys = [(repr(sorted(s.items())), fs) for s in specs]
        start, outs = 0, []
        prefixes = self.__dict__.setdefault("_prefix", {})
        memo = prefixes.get(id(x))
        if memo is not None and memo[0] is x:
            _, pk, po = memo
            while start < min(len(keys), len(pk)) and keys[start] == pk[start]:
                start += 1
            outs = po[:start]
        y = outs[-1] if outs else x
        for s, key in zip(specs[start:], keys[start:]):
            blk = cache.get(key)
            if blk is None:
                if len(cache) > 256:
                    cache.clear()
                blk = cache[key] = build_block(s, fs)
            blk.reset()
            y = blk.run(y)
            outs.append(y)
        if len(prefixes) >= 4 and id(x) not in prefixes:
            prefixes.clear()
        prefixes[id(x)] = (x, keys, outs)    # holds x: its id is not reused while it is compared
        return y

    def operators(self, V: np.ndarray) -> np.ndarray:
        return play_operators(V, self.mpi.thresholds)

    def mpi_out(self, H: np.ndarray, theta=None) -> np.ndarray:
        """mpi output from operator outputs H with (gain, width, cubic) factors, or with a :class:`Shape`."""
        if isinstance(theta, Shape):
            return polynomial(theta.poly, H @ np.asarray(theta.weights))
        g, sw, s3 = (1.0, 1.0, 1.0) if theta is None else theta
        r = np.asarray(self.mpi.thresholds)
        w = np.asarray(self.mpi.weights, dtype=float).copy()
        w[r > 0] *= sw
        p = H @ w
        y = polynomial(self.mpi.poly, p, factors={order: s3 for order in self.mpi.poly if order >= 3})
        return g * y

    def split_effects(self, effects):
        v = sorted([e for e in effects if EFFECT_STAGE[e["type"]] == "voltage"], key=lambda e: STAGE_ORDER[e["type"]])
        dsp = sorted([e for e in effects if EFFECT_STAGE[e["type"]] == "displacement"], key=lambda e: STAGE_ORDER[e["type"]])
        s = [e for e in effects if EFFECT_STAGE[e["type"]] == "sensor"]
        return v, dsp, s

    def simulate(self, u, theta=None, effects=(), n=None, H=None) -> np.ndarray:
        """d_sim for the record's input u (first n samples), with nominal factors theta and effect specs."""
        W = self.voltage(u)
        if n is not None:
            W = W[:n]
        veff, deff, seff = self.split_effects(list(effects))
        V = self._run_specs(self.pre + veff, W, self.fs)
        if self.mpi is not None:
            if H is None:
                H = self.operators(V)
            key = (id(H), None if theta is None else (theta if isinstance(theta, Shape) else tuple(theta)), len(V))
            if self._xkey == key:
                x = self._x
            else:
                x = self.mpi_out(H[:len(V)], theta)
                self._xkey, self._x, self._xH = key, x, H      # _xH keeps H alive (id stays unique)
        else:
            x = V * (1.0 if theta is None or isinstance(theta, Shape) else theta[0])
        x = self._run_specs(deff + self.post + seff + self.sensor, x, self.fs)
        return self.sign * x

    def after_mpi(self, x: np.ndarray, effects=()) -> np.ndarray:
        """The blocks after the mpi (the displacement and sensor effects, the model's own) on an mpi output x."""
        _, deff, seff = self.split_effects(list(effects))
        return self.sign * self._run_specs(deff + self.post + seff + self.sensor, x, self.fs)

    def base_operators(self, u, veff=()):
        W = self.voltage(u)
        V = self._run_specs(self.pre + list(veff), W, self.fs)
        return self.operators(V) if self.mpi is not None else None

    # --- the model file ---------------------------------------------------------------------------
    def augmented(self, original: dict, theta=None, effects=(), note: str = "") -> dict:
        """The original model with the nominal factors folded into the mpi and the effect blocks inserted."""
        m = copy.deepcopy(original)
        m.pop("_path", None)
        blocks = m["blocks"]
        if isinstance(theta, Shape) and self.mpi is not None:
            i = next(i for i, b in enumerate(blocks) if b["type"] == "mpi")
            keep = {k: v for k, v in blocks[i].items() if k not in ("thresholds", "weights", "poly")}
            blocks[i] = {"type": "mpi", **keep,
                         **MPIParams(list(self.mpi.thresholds), list(theta.weights), dict(theta.poly)).to_dict()}
        elif theta is not None and self.mpi is not None and any(abs(t - 1) > 0 for t in theta):
            g, sw, s3 = theta
            r = np.asarray(self.mpi.thresholds)
            w = np.asarray(self.mpi.weights, dtype=float).copy()
            w[r > 0] *= sw
            poly = {int(k): float(c * g * (s3 if k >= 3 else 1.0)) for k, c in self.mpi.poly.items()}
            i = next(i for i, b in enumerate(blocks) if b["type"] == "mpi")
            nb = {"type": "mpi", **MPIParams(list(self.mpi.thresholds), w.tolist(), poly).to_dict()}
            blocks[i] = nb
        veff, deff, seff = self.split_effects([dict(e) for e in effects])
        n_lead = len(self.plant.lead_blocks)
        i_mpi = next((i for i, b in enumerate(blocks) if b["type"] == "mpi"), None)
        if i_mpi is None:
            i_mpi = n_lead + len(self.pre) - 1
        # voltage effects just before the mpi; displacement effects just after it; sensor ones before 'sensor'
        out = blocks[:i_mpi] + veff + ([blocks[i_mpi]] if blocks[i_mpi]["type"] == "mpi" else [])
        rest = blocks[i_mpi + 1:] if blocks[i_mpi]["type"] == "mpi" else blocks[i_mpi:]
        out += deff
        rest_ns = [b for b in rest if b["type"] not in SENSOR_TYPES]
        rest_s = [b for b in rest if b["type"] in SENSOR_TYPES]
        out += rest_ns + seff + rest_s
        m["blocks"] = [_plain(b) for b in out]
        if note:
            m["provenance"] = (str(m.get("provenance", "")) + " " + note).strip()
        return m


def _plain(b):
    out = {}
    for k, v in b.items():
        if isinstance(v, (np.floating,)):
            v = float(v)
        elif isinstance(v, np.integer):
            v = int(v)
        elif isinstance(v, (list, tuple)):
            v = [float(x) if isinstance(x, (np.floating, float)) else x for x in v]
        out[k] = v
    return out


__all__ = ["Chain", "EFFECT_NAMES", "NOMINAL_PARAMS", "Shape", "noiseless"]
