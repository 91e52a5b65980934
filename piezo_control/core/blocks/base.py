"""The plant-block registry and the base class (see piezo_control.core.blocks for the chain)."""
from __future__ import annotations

import copy
import math
import warnings

import numpy as np

from piezo_control.core.registry import Registry

BLOCK_TYPES = Registry("plant block")     # the first of the three registries (core/laws/base.py: the others)


class BatchFallbackWarning(RuntimeWarning):
    """A plant block without a batch path of its own runs its rows one by one (correct, slower)."""


def register(name):
    """Class decorator: the block is built for ``type: name`` in a model file."""
    return BLOCK_TYPES.register(name)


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
    """Base: a sampled-signal block, ``step(x) -> y`` at the same sample, ``run(xs)``, ``reset()``.

    ``continuous_input`` blocks (the linear ones) are discretised by the Plant in runs (ZOH).
    ``batch(rows)`` gives the batch path over B rows of the same type (one block per row, each with its
    own parameters and state); this default runs the rows' scalar ``step`` one by one.
    """

    continuous_input = False
    type_name = "?"

    def reset(self):
        pass

    def step(self, x):
        raise NotImplementedError

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        return np.array([self.step(x) for x in xs])

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        """Batch path over ``rows`` (blocks of this type, one per row).

        Parameters
        ----------
        rows : list of Block
            Their current states are the starting states (copied: the blocks are not changed).
        n_steps : int, optional
            Expected number of steps (a hint for pre-drawn streams).

        Returns
        -------
        object
            With ``step(x: (B,)) -> (B,)``.  Here: a per-row loop over copies of the rows, with a
            ``BatchFallbackWarning`` (once, when built).
        """
        return RowLoop(rows)


class RowLoop:
    """The fallback batch path: each row's own (copied) block, its scalar ``step`` per sample."""

    def __init__(self, rows):
        rows = list(rows)
        name = getattr(rows[0], "type_name", type(rows[0]).__name__) if rows else "?"
        warnings.warn(f"plant block '{name}' has no batch path: its {len(rows)} rows are stepped one by one",
                      BatchFallbackWarning, stacklevel=3)
        self.rows = [copy.deepcopy(b) for b in rows]
        self._steps = [b.step for b in self.rows]

    def step(self, x):
        return np.array([float(f(float(v))) for f, v in zip(self._steps, np.asarray(x, dtype=float))])


class ModelBlock(Block):
    """A block whose work is a core model object ``self.model`` (``reset``, ``step``, ``run``): the
    hysteresis blocks, which wrap the models of ``piezo_control.core.models``."""

    def reset(self):
        self.model.reset()

    def step(self, x):
        return self.model.step(x)

    def run(self, xs):
        return self.model.run(xs)


def build_block(spec: dict, fs: float, seed: int = 0) -> Block:
    cls = BLOCK_TYPES[spec["type"]]
    return cls(spec, fs, seed)
