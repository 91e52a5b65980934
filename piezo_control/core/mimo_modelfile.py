"""MIMO model files (issue 16): a ``piezo-model/1`` file with a ``mimo`` section, whose blocks take and
give vectors (the CubeSpec fine steering mirror: three actuator voltages in, three displacements out).

```yaml
format: piezo-model/1
name: fsm-hammerstein
sample_rate_hz: 6400
units: {input: V, output: m}
mimo: {inputs: 3, outputs: 3}
blocks:
  - type: play_hysteresis          # per actuator, before the linear block (optional)
    thresholds: [0.05, 0.1, ...]   # r_i in the input's unit
    weights: [[...], [...], [...]] # w_ji, one row per actuator
  - type: odd_polynomial           # or: v_j = u_j + a3_j u_j^3 + a5_j u_j^5 per actuator (optional)
    a3: [...]
    a5: [...]
  - type: state_space              # x[k+1] = A x + B v, y = C x + D v (discrete, at sample_rate_hz)
    A: [[...]]
    B: [[...]]
    C: [[...]]
    D: [[...]]
  # or, alone: type: state_space_hysteresis_feedback with A, B, C, D, F (the strokes z = F x), thresholds
  # and weights (h_j = sum_i W_ji play_ri(z_j) added to input j): core.models.mimo.FeedbackHysteresisStateSpace
identification: {...}              # what the fit measured (report), free form
```

The SISO loader (``modelfile.load_model``) refuses such a file with one line that names this path; the
blocks are the classes of ``core.models.mimo``.
"""
from __future__ import annotations

import math
import os

import numpy as np

from piezo_control.core.modelfile import FORMAT, KNOWN_UNITS, ModelFileError, dump_model, load_yaml
from piezo_control.core.models.mimo import (DiscreteStateSpace, FeedbackHysteresisStateSpace, OddPolynomialBank,
                                            PlayHysteresisBank, Series)


def _state_space(b: dict):
    ss = DiscreteStateSpace(b["A"], b["B"], b["C"], b["D"])
    if "order" in b and b["order"] != ss.n:
        raise ValueError(f"order is {b['order']} but A is {ss.n} x {ss.n}")
    return ss


def _play(b: dict):
    return PlayHysteresisBank(b["thresholds"], b["weights"])


def _poly(b: dict):
    return OddPolynomialBank(np.column_stack([b["a3"], b["a5"]]))


def _feedback(b: dict):
    if "order" in b and b["order"] != np.asarray(b["A"]).shape[0]:
        raise ValueError(f"order is {b['order']} but A is {np.asarray(b['A']).shape[0]} square")
    return FeedbackHysteresisStateSpace(b["A"], b["B"], b["C"], b["D"], b["F"], b["thresholds"], b["weights"])


MIMO_BLOCKS = {"state_space": _state_space, "play_hysteresis": _play, "odd_polynomial": _poly,
               "state_space_hysteresis_feedback": _feedback}


class MimoModel(Series):
    """A MIMO model file's blocks in series, with its sample rate and units (``reset``/``step``/``run``)."""

    def __init__(self, blocks, fs: float, units: dict, name: str = "", source: dict | None = None):
        super().__init__(blocks)
        self.fs = float(fs)
        self.units = dict(units)
        self.name = name
        self.source = source if source is not None else {}

    def block(self, cls):
        """The first block of class ``cls``, or None."""
        return next((b for b in self.blocks if isinstance(b, cls)), None)


def is_mimo(m: dict) -> bool:
    return isinstance(m, dict) and "mimo" in m


def mimo_from_dict(m: dict, where: str = "model") -> MimoModel:
    """Check a MIMO model dict and build it; one-line ModelFileError for anything wrong."""
    if m.get("format", FORMAT) != FORMAT:
        raise ModelFileError(f"{where}: unknown format '{m.get('format')}' (expected {FORMAT})")
    if not is_mimo(m):
        raise ModelFileError(f"{where}: not a MIMO model (no 'mimo' section); piezo-sim predict DATA runs it")
    io = m["mimo"]
    if not (isinstance(io, dict) and all(isinstance(io.get(k), int) and io.get(k) > 0 for k in ("inputs", "outputs"))):
        raise ModelFileError(f"{where}: mimo must be a mapping with positive integers inputs and outputs")
    fs = m.get("sample_rate_hz")
    if not isinstance(fs, (int, float)) or not math.isfinite(fs) or fs <= 0:
        raise ModelFileError(f"{where}: sample_rate_hz must be a positive number")
    units = m.get("units", {"input": "V", "output": "m"})
    if not isinstance(units, dict) or set(units) != {"input", "output"} or any(
            units[k] not in KNOWN_UNITS[k] for k in units):
        raise ModelFileError(f"{where}: units must be {{input: one of {', '.join(KNOWN_UNITS['input'])}, "
                             f"output: one of {', '.join(KNOWN_UNITS['output'])}}}")
    blocks = m.get("blocks")
    if not isinstance(blocks, list) or not blocks:
        raise ModelFileError(f"{where}: 'blocks' must be a non-empty list")
    built = []
    for i, b in enumerate(blocks):
        t = b.get("type") if isinstance(b, dict) else None
        if t not in MIMO_BLOCKS:
            raise ModelFileError(f"{where}: block {i}: unknown MIMO type {t!r} (known: {', '.join(sorted(MIMO_BLOCKS))})")
        try:
            built.append(MIMO_BLOCKS[t](b))
        except (ValueError, TypeError, KeyError) as exc:
            what = f"missing {exc}" if isinstance(exc, KeyError) else exc
            raise ModelFileError(f"{where}: block {i} ({t}): {what}") from None
    try:
        model = MimoModel(built, fs, units, name=str(m.get("name", "")), source=m)
    except ValueError as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    if (model.nu, model.ny) != (io["inputs"], io["outputs"]):
        raise ModelFileError(f"{where}: the blocks take {model.nu} inputs and give {model.ny} outputs, the mimo "
                             f"section says {io['inputs']} and {io['outputs']}")
    return model


def load_mimo_model(path: str | os.PathLike) -> MimoModel:
    return mimo_from_dict(load_yaml(path), str(path))


def _rows(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def mimo_to_dict(model: MimoModel, name: str, identification: dict | None = None) -> dict:
    """The model file's dict of a MimoModel (matrices as nested lists, repr-exact floats)."""
    blocks = []
    for b in model.blocks:
        if isinstance(b, PlayHysteresisBank):
            blocks.append({"type": "play_hysteresis", "thresholds": _rows(b.r), "weights": _rows(b.W)})
        elif isinstance(b, OddPolynomialBank):
            blocks.append({"type": "odd_polynomial", "a3": _rows(b.c[:, 0]), "a5": _rows(b.c[:, 1])})
        elif isinstance(b, FeedbackHysteresisStateSpace):
            blocks.append({"type": "state_space_hysteresis_feedback", "order": int(b.n), "thresholds": _rows(b.r),
                           "weights": _rows(b.W), "A": _rows(b.A), "B": _rows(b.B), "C": _rows(b.C), "D": _rows(b.D),
                           "F": _rows(b.F)})
        elif isinstance(b, DiscreteStateSpace):
            blocks.append({"type": "state_space", "order": int(b.n), "A": _rows(b.A), "B": _rows(b.B),
                           "C": _rows(b.C), "D": _rows(b.D)})
        else:
            raise ValueError(f"no model-file form for {type(b).__name__}")
    out = {"format": FORMAT, "name": name, "sample_rate_hz": float(model.fs), "units": dict(model.units),
           "mimo": {"inputs": int(model.nu), "outputs": int(model.ny)}, "blocks": blocks}
    if identification is not None:
        out["identification"] = identification
    return out


def dump_mimo_model(model: MimoModel, path, name: str, identification: dict | None = None) -> None:
    dump_model(mimo_to_dict(model, name, identification), path)


__all__ = ["MIMO_BLOCKS", "MimoModel", "dump_mimo_model", "is_mimo", "load_mimo_model", "mimo_from_dict",
           "mimo_to_dict"]
