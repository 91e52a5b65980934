"""Seed 004's nominal model ``config/model_seed004_dea.yaml``, made by a command instead of by hand.

``piezo-bench seed004 --write-model MODEL.yaml`` runs what this module describes:

* **Records.** Two quasi-static (0.1 Hz, 1 kHz) open-loop records of the simulated stage
  ``config/stage_seed004_dea.yaml`` (``Plant``, its noise seeded), in the units a DAQ gives (V, µm), as
  ``piezo-identify`` reads them:

  - the fitted record (120 s): 40 s of loops from 0 kV whose top falls from 5 to 2.5 kV (the major
    loop and its nested loops, as seed 004's 0.1 Hz identification), then 80 s of biased loops (the
    bias rising 2.5 -> 3.8 kV, the amplitude falling 2.5 -> 0.6 kV) that never return to 0;
  - the validation record (60 s): from-0 loops falling 4.5 -> 3.0 kV, then a biased loop 3.2 +- 1.5 kV.

  Why the biased loops: the stage's hysteresis is not of the model's family (a PI after the Maxwell
  stress V^2 / v_ref, i.e. the square root of a PI inverse, which no polynomial in y plus one-sided
  plays represents exactly).  Fitted on from-0 loops alone, the inverse is 0.24 kV rms wrong on a
  biased loop (a 0.2 mm bias in the tracking); fitted on both, 0.12 kV (measured, issue 13).  A
  tracking run asks for biased loops, so the record must contain them.

* **The inverse**: ``piezo-identify --structure mpi-one-sided-inverse --model-units kV mm
  --input-limits 0 5`` (``pipeline.identify``, linear least squares of Eq. 5); ``output_range`` is 0
  (rest) to the fitted record's largest displacement.

* **The dynamics**: the stage's two modes (``STAGE_MODES``) with a 5 % error in both natural
  frequencies and damping 0.25 for 0.225 (``NOMINAL_MODES``): the nominal/true mismatch a sweep
  identification of Fig. 7 would leave; the fxnlms prefilter starts its path estimate from it.
"""
from __future__ import annotations

import math

import numpy as np

from piezo_control.core.modelfile import check_model, load_model, resolve_config_path
from piezo_control.core.plant import Plant
from piezo_control.tools.identification.data import Record
from piezo_control.tools.identification.pipeline import Options, identify

STAGE = "stage_seed004_dea.yaml"
FS = 1000.0
#: the stage's linear dynamics: (natural frequency [Hz], damping) of its two second orders (Fig. 7b fitted)
STAGE_MODES = ((7.12, 0.225), (5.51, 0.7))
#: the nominal model's: both frequencies 5 % high, the resonance's damping 0.25
NOMINAL_MODES = ((7.12 * 1.05, 0.25), (5.51 * 1.05, 0.7))
INPUT_LIMITS_KV = (0.0, 5.0)


def modes_tf(modes) -> tuple[list, list]:
    """(num, den) of the unit-DC product of second orders w^2 / (s^2 + 2 zeta w s + w^2)."""
    den, gain = np.array([1.0]), 1.0
    for f, z in modes:
        w = 2 * math.pi * f
        den = np.polymul(den, [1.0, 2 * z * w, w * w])
        gain *= w * w
    return [float(gain)], [float(c) for c in den]


def _from_zero(t, top_start, top_end):
    """0.1 Hz loops from 0 kV whose top falls linearly from ``top_start`` to ``top_end`` kV."""
    return np.interp(t, [t[0], t[-1]], [top_start, top_end]) * 0.5 * (1 - np.cos(2 * np.pi * 0.1 * t))


def identification_inputs() -> tuple[np.ndarray, np.ndarray]:
    """(fitted, validation) command records in kV at ``FS``."""
    t1 = np.arange(int(40 * FS)) / FS
    t2 = np.arange(int(80 * FS)) / FS
    amp = np.interp(t2, [0, 80], [2.5, 0.6])
    bias = np.minimum(np.interp(t2, [0, 80], [2.5, 3.8]), INPUT_LIMITS_KV[1] - amp)
    biased = bias - amp * np.cos(2 * np.pi * 0.1 * t2)
    biased = np.minimum(biased, np.interp(t2, [0, 5], [0.0, 5.0]))   # no jump from the first part's 0 kV
    fitted = np.concatenate([_from_zero(t1, 5.0, 2.5), biased])
    t3 = np.arange(int(30 * FS)) / FS
    val_b = 3.2 - 1.5 * np.cos(2 * np.pi * 0.1 * t3)
    val_b = np.minimum(val_b, np.interp(t3, [0, 5], [0.0, 5.0]))
    return fitted, np.concatenate([_from_zero(t3, 4.5, 3.0), val_b])


def identification_records(stage: str = STAGE) -> list[Record]:
    """The stage driven by ``identification_inputs`` (noise seeds 1 and 2), as V and µm records."""
    out = []
    for i, u in enumerate(identification_inputs()):
        d, _ = Plant(load_model(stage), sample_rate_hz=FS, seed=i + 1).run(u)
        t = np.arange(u.size) / FS
        out.append(Record(t=t, u=1e3 * u, d=1e3 * np.asarray(d), fs=FS,
                          source=f"{stage} 0.1 Hz {'fitted' if i == 0 else 'validation'} record"))
    return out


def nominal_model(stage: str = STAGE) -> tuple[dict, dict]:
    """The nominal model (a ``piezo-model/1`` dict) and the identification report."""
    opts = Options(structure="mpi-one-sided-inverse", model_units=("kV", "mm"), input_limits=INPUT_LIMITS_KV,
                   name="seed004-dea-nominal")
    model, rep = identify(identification_records(stage), opts)
    # the DEA does not go below rest: the record's minimum (-6 µm) is the sensor's noise
    model["output_range"] = [0.0, model["output_range"][1]]
    num, den = modes_tf(NOMINAL_MODES)
    model["blocks"] = [{"type": "linear", "name": "dea_dynamics", "num": num, "den": den}]
    model["provenance"] = (
        "Written by piezo-bench seed004 --write-model (piezo_control/tools/seed004_model.py): the one-sided MPI "
        f"inverse identified from the simulated stage {stage} (0.1 Hz records of from-0 and biased loops, 1 kHz) "
        f"as piezo-identify --structure mpi-one-sided-inverse --model-units kV mm does: fitted RMSE "
        f"{rep['training']['rmse']:.4g} kV, validation {rep['validation'][0]['rmse']:.4g} kV. "
        + model["provenance"].split(": ", 1)[1]
        + " The dynamics are the stage's two modes with a 5 % error in both natural frequencies and damping "
        "0.25 for 0.225 (the nominal/true mismatch a sweep identification of seed 004 Fig. 7 would leave): the "
        "fxnlms prefilter starts its path estimate from it.")
    check_model(model)
    return model, rep


def stage_dynamics_match(stage: str = STAGE) -> float:
    """Largest relative difference between the stage file's linear block and ``STAGE_MODES`` (a check)."""
    blk = next(b for b in load_model(resolve_config_path(stage))["blocks"] if b["type"] == "linear")
    num, den = modes_tf(STAGE_MODES)
    a = np.concatenate([num, den])
    b = np.concatenate([blk["num"], blk["den"]])
    return float(np.max(np.abs(a - b) / np.abs(a)))


__all__ = ["FS", "NOMINAL_MODES", "STAGE_MODES", "identification_inputs", "identification_records", "modes_tf",
           "nominal_model", "stage_dynamics_match"]
