"""Feed-forward inverses (desired displacement [µm] -> command [V]), one class per hysteresis model.

``mpi``: seed 000's direct-inverse modified Prandtl–Ishlinskii model (Eqs. 3–6 with the Table 2 form,
d -> W; ``piezo_control.core.models.prandtl_ishlinskii``).  The inverse returns the input of the
hysteresis block; the command is that divided by the DC gain of the linear blocks before the hysteresis
(G_VA G_PEA in seed 000, Eqs. 8–9, whose dynamics the lead handles: Eq. 22 ``u_ff = sat(H_PI(y_dp))``
written for our W), and its input is the desired displacement divided by the DC gain of any linear
block after the hysteresis (1 in seed 000; a Hammerstein stage's G(0) otherwise).

``none``: no feed-forward (u_ff = 0): ``combine: feedback_only`` or an inverse placed after the
controller (``combine: series``).

A model file's ``inverse:`` section names its class by ``type:`` (default ``mpi``); each class checks
its own section (``check(spec)`` raises ValueError with the reason).
"""
from __future__ import annotations

import math

import numpy as np

from ..models.prandtl_ishlinskii import MPIParams, ModifiedPI
from .base import INVERSES, Inverse


@INVERSES.register("mpi")
class MPIInverse(Inverse):
    """u = H^-1_MPI(y / g_after) / g_before (seed 000 Eqs. 3–6, Table 2 direct inverse)."""

    def __init__(self, spec: dict, g_before: float = 1.0, g_after: float = 1.0):
        self.params = self.check(spec)
        for name, g in (("gain of the linear blocks before the hysteresis", g_before),
                        ("gain of the linear blocks after the hysteresis", g_after)):
            if not math.isfinite(g) or g <= 0:
                raise ValueError(f"the DC {name} must be positive (got {g})")
        self.g_before, self.g_after = float(g_before), float(g_after)
        self.model = ModifiedPI(self.params)

    @staticmethod
    def check(spec: dict) -> MPIParams:
        if not isinstance(spec, dict):
            raise ValueError("expected a mapping with thresholds, weights, poly")
        try:
            return MPIParams(list(spec["thresholds"]), list(spec["weights"]),
                             dict(spec.get("poly", {1: 1.0}))).validate()
        except KeyError as exc:
            raise ValueError(f"missing {exc.args[0]}") from None
        except TypeError as exc:
            raise ValueError(str(exc)) from None

    def reset(self):
        self.model.reset()

    def step(self, y: float) -> float:
        if self.g_after != 1.0:
            y = y / self.g_after
        return self.model.step(y) / self.g_before

    @classmethod
    def batch(cls, rows):
        return MPIInverseBatch(rows)


class MPIInverseBatch:
    """Rows grouped by identical parameters; each group runs ModifiedPI's own (B,) path."""

    def __init__(self, rows):
        self.groups = {}
        for i, r in enumerate(rows):
            key = (repr(r.params.to_dict()), r.g_before, r.g_after)
            self.groups.setdefault(key, (r, []))[1].append(i)
        self.B = len(rows)
        self.models = []
        for _, (r, idx) in self.groups.items():
            m = ModifiedPI(r.params)                 # fresh state, as a fresh core's
            m.reset()
            self.models.append((m, np.asarray(idx), r.g_before, r.g_after))

    def step(self, y):
        out = np.empty(self.B)
        for m, idx, gb, ga in self.models:
            x = y[idx]
            if ga != 1.0:
                x = x / ga
            out[idx] = m.step(x) / gb
        return out


@INVERSES.register("none")
class NoInverse(Inverse):
    """u_ff = 0."""

    def __init__(self, spec: dict | None = None, g_before: float = 1.0, g_after: float = 1.0):
        pass

    @staticmethod
    def check(spec) -> None:
        return None

    def step(self, y: float) -> float:
        return 0.0

    @classmethod
    def batch(cls, rows):
        return _Zero(len(rows))


class _Zero:
    def __init__(self, B):
        self.B = B

    def step(self, y):
        return np.zeros(self.B)
