"""The three law interfaces and their registries.

* **Inverse** (``feedforward.inverse``; the model file's ``inverse: {type: ...}``): desired displacement
  [µm] -> command [V].  ``step(y)``; ``reset()``; ``batch(rows)``.
* **Prefilter** (``feedforward.prefilter``): reference [µm] -> the reference the inverse sees [µm] (seed
  000's lead).  ``step(y)``; ``reset()``; ``set_trajectory(shape, f)``; ``run(ys)`` over a fresh run.  A
  prefilter that adapts to the loop (``needs_measurement = True``: seed 004's ``fxnlms``) is stepped with
  ``step_measured(y, d)``, d the measured displacement of the same sample (the feedback's d_k); it has no
  ``run`` (its output depends on the loop), so the batch engine runs such a scenario on the scalar engine.
* **Controller** (``feedback.controller``): tracking error e [µm] -> u_fb (V, or µm of virtual
  displacement when ``combine: series`` puts the inverse after it).  ``step(e)``; ``reset()``; ``ki``
  (what ``/piezo/integral_gain`` shows); ``unwind(e)`` (anti-windup: undo this sample's integration);
  ``transfer(target, e)`` (bumpless: make the next ``step(e)`` return ``target``); ``set_params(p)``.
  A law that needs the reference and the measurement apart (``needs_signals = True``: seed 003's model
  reference adaptive controllers) is stepped with ``step_signals(y_r, y)`` instead of ``step(e)``.

``batch(rows)`` (a classmethod) advances B independent instances of one class together along a (B,)
axis, sample for sample what each row's scalar ``step`` gives; a class without one gets ``PerRowBatch``,
which runs the rows' scalar code one by one and says so once.
"""
from __future__ import annotations

import warnings

import numpy as np

from ..registry import Registry

INVERSES = Registry("inverse")
PREFILTERS = Registry("prefilter")
CONTROLLERS = Registry("controller")


class PerRowBatch:
    """The honest fallback batch path: each row's own scalar ``step``, one after the other."""

    _warned: set = set()

    def __init__(self, rows):
        self.rows = list(rows)
        name = type(self.rows[0]).__name__ if self.rows else "?"
        if name not in PerRowBatch._warned:
            PerRowBatch._warned.add(name)
            warnings.warn(f"{name} has no batch path: its {len(self.rows)} rows run one by one", stacklevel=3)

    def step(self, x):
        return np.array([r.step(float(v)) for r, v in zip(self.rows, x)], dtype=float)


class Inverse:
    """Base of the feed-forward inverses: desired displacement [µm] -> command [V]."""

    type_name = "?"

    def reset(self):
        pass

    def step(self, y: float) -> float:
        raise NotImplementedError

    @classmethod
    def batch(cls, rows):
        return PerRowBatch(rows)


class Prefilter:
    """Base of the feed-forward prefilters: reference [µm] -> reference seen by the inverse [µm]."""

    type_name = "?"
    shift_s = 0.0
    needs_measurement = False   # True: step_measured(y, d) with the sample's measured displacement

    def reset(self):
        pass

    def step(self, y: float) -> float:
        raise NotImplementedError

    def step_measured(self, y: float, d: float) -> float:
        """One sample with the measured displacement d (a prefilter that does not need it ignores it)."""
        return self.step(y)

    @property
    def status(self) -> str:
        """One line on the law's own state ("ok" unless it has something to say, e.g. a frozen adaptation)."""
        return "ok"

    def set_trajectory(self, shape: str, frequency_hz: float) -> None:
        pass

    def set_enabled(self, enabled: bool) -> None:
        pass

    def run(self, ys) -> np.ndarray:
        """A whole fresh run at once (the reference does not depend on the loop)."""
        return np.array([self.step(float(y)) for y in np.asarray(ys, dtype=float)])


class Controller:
    """Base of the feedback laws: tracking error e [µm] -> u_fb."""

    type_name = "?"
    code = -1              # its part of the /piezo/mode code (see feedback.mode_code)
    integrating = False    # True: unwind() undoes something (anti-windup applies)
    needs_signals = False  # True: step_signals(y_r, y) instead of step(e)

    def reset(self):
        pass

    def step(self, e: float) -> float:
        raise NotImplementedError

    def step_signals(self, y_r: float, y: float) -> float:
        """One sample from the reference and the (filtered) measurement; a law of the error alone: step(e)."""
        return self.step(y_r - y)

    @property
    def ki(self) -> float:
        return float("nan")

    def unwind(self, e: float) -> None:
        pass

    def transfer(self, target: float, e: float) -> None:
        pass

    def set_params(self, p: dict) -> None:
        pass

    @classmethod
    def batch(cls, rows):
        return PerRowControllerBatch(rows)


class PerRowControllerBatch(PerRowBatch):
    """Per-row fallback for controllers: ``step(e) -> (u_fb, ki)``, ``unwind(mask, e)``."""

    def step(self, e):
        u = np.array([r.step(float(v)) for r, v in zip(self.rows, e)], dtype=float)
        return u, np.array([r.ki for r in self.rows], dtype=float)

    def unwind(self, mask, e):
        for r, m, v in zip(self.rows, mask, e):
            if m:
                r.unwind(float(v))


class SignalsPerRowBatch(PerRowControllerBatch):
    """The per-row batch path of a controller that needs the reference and the measurement apart:
    ``step_signals(y_r, y) -> (u_fb, ki)``."""

    needs_signals = True

    def step_signals(self, y_r, y):
        u = np.array([r.step_signals(float(a), float(b)) for r, a, b in zip(self.rows, y_r, y)], dtype=float)
        return u, np.array([r.ki for r in self.rows], dtype=float)
