"""The simulated stage: a chain of blocks from a model file, u [V] -> (d [µm], U [V]).

Timing: ``step(u_k)`` holds u_k over [kT, (k+1)T] and returns the sensor reading d_{k+1} and the
amplified voltage U_{k+1} at the next sample, so a controller always acts on the previous reading
(one sample of loop delay, as on a real DAQ).  ``initial_output()`` is the reading at k = 0.
"""
from __future__ import annotations

import math

import numpy as np

from piezo_control.core.models.linear import DiscreteCascade
from piezo_control.core.numeric import is_scalar
from piezo_control.core.modelfile import ModelFileError, check_model, load_model

from piezo_control.core.blocks import Amplifier, build_block


class Plant:
    def __init__(self, model: dict, sample_rate_hz: float | None = None, seed: int | None = None):
        check_model(model, model.get("_path", "model"))
        self.model = model
        self.fs = float(sample_rate_hz or model.get("sample_rate_hz", 25000))
        self.seed = int(model.get("seed", 0) if seed is None else seed)
        blocks = [build_block(b, self.fs, seed=self.seed + i) for i, b in enumerate(model["blocks"])]
        lead = []
        while blocks and blocks[0].continuous_input:
            lead.append(blocks.pop(0))
        if any(b.continuous_input for b in blocks):
            raise ModelFileError(f"{model.get('_path', 'model')}: amplifier/pea_dynamics must come first in the chain")
        self.linear = DiscreteCascade([b.tf for b in lead], self.fs) if lead else None
        self.lead_blocks = lead
        self.amp_index = next((i for i, b in enumerate(lead) if isinstance(b, Amplifier)), None)
        amp = lead[self.amp_index] if self.amp_index is not None else None
        self.u_min, self.u_max = (amp.u_min, amp.u_max) if amp else (-math.inf, math.inf)
        self.blocks = blocks
        self.reset()

    @classmethod
    def from_file(cls, path, **kw) -> "Plant":
        return cls(load_model(path), **kw)

    def reset(self):
        if self.linear is not None:
            self.linear.reset(0.0)
        for b in self.blocks:
            b.reset()
        self.k = 0
        self._d0 = None
        self._last_u = 0.0          # held when a command is not finite

    def _tail(self, w):
        for b in self.blocks:
            w = b.step(w)
        return w

    def initial_output(self):
        """(d_0, U_0): the reading before any command (stage at rest, 0 V)."""
        if self._d0 is None:
            self._d0 = self._tail(0.0)
        return self._d0, 0.0

    def step(self, u):
        """Apply u_k (clamped to the amplifier's input range) and return (d_{k+1}, U_{k+1})."""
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
        self.k += 1
        return d, U

    def hold(self, u: float, n: int) -> tuple[float, float]:
        """Apply u for n samples (clamped, NaN held as in step()); returns (d, U) after the last.

        The wall-clock plant node's tick: the linear part in closed form (one small matrix product),
        the later blocks sample by sample (their vectorised paths cost more than that for a dozen
        samples); same numbers as n step() calls up to rounding.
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
        self.k += len(us)
        return w, U
