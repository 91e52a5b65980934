"""piezo-bench diagnose-real: the diagnosis on the real PICMA P-885 record (yan9a, MIT; SOURCE.txt beside it).

1. Nominal model: ``piezo-identify Model_Vi_Do.dat --structure mpi`` (columns 1 and 5, 200 Hz).
2. The other file, ``Test_Vi_Do_Di.dat``, diagnosed against it.
3. Known effects injected into that measured displacement (real noise, real hysteresis) and diagnosed
   against the model augmented from the untouched record, so that only the injection is new: a delay
   of 2, 3 and 5 samples, a drift of 20 nm/s, a creep of 3 % at 1 s.
4. The identification file held out whole (``--heldout``) while the test file is fitted.

The injections are the ones the tests use (``test/test_diagnose.py``).
"""
from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np

from piezo_control.core.blocks import build_block
from piezo_control.tools.diagnose.engine import diagnose
from piezo_control.tools.identification.data import Columns, DataError, load_record
from piezo_control.tools.identification.pipeline import Options as IdOptions, identify

#: the copy kept in the repository (``../shared/data/real/yan9a_picma_P885_stack`` is the original)
DEFAULT_DATA = Path(__file__).resolve().parents[3] / "test" / "data" / "yan9a_picma_P885_stack"


def inject_delay(rec, n: int):
    """The record with its displacement delayed by n samples (the first value held)."""
    r = copy.deepcopy(rec)
    r.d = np.concatenate([np.full(n, rec.d[0]), rec.d[:-n]])
    return r


def inject_block(rec, spec: dict, on_displacement: bool = True):
    """The record with an effect block applied to its displacement (about its mean), or, for an
    input-independent block, added to it (``on_displacement=False``: the block runs on zeros)."""
    r = copy.deepcopy(rec)
    b = build_block(spec, rec.fs)
    if on_displacement:
        x = rec.d - rec.d.mean()
        r.d = rec.d + (b.run(x) - x)
    else:
        r.d = rec.d + b.run(np.zeros(len(rec.d)))
    return r


def load(data_dir: Path = DEFAULT_DATA):
    """(nominal model, test record, identification record)."""
    cols = Columns(input="1", output="5", sample_rate=200.0)
    train = load_record(Path(data_dir) / "Model_Vi_Do.dat", cols)
    test = load_record(Path(data_dir) / "Test_Vi_Do_Di.dat", cols)
    model, _ = identify([train], IdOptions(structure="mpi"))
    model["sample_rate_hz"] = 200.0
    return model, test, train


def _line(label, rep) -> str:
    mm = rep["mismatch"]
    fin = rep.get("final", {})
    L = [f"{label}: {rep['verdict']}, noise floor {mm['noise_floor_um'] * 1e3:.1f} nm, held-out RMSE "
         f"{mm['nominal_rmse_heldout_um'] * 1e3:.0f} -> {fin.get('heldout_rmse_um', mm['nominal_rmse_heldout_um']) * 1e3:.0f} nm"]
    for f in rep["findings"]:
        ps = ", ".join(f"{k} {v['value']:.4g} {v['unit'] if v['unit'] != '-' else ''}".strip() for k, v in f["parameters"].items()
                       if not isinstance(v["value"], (list, tuple)))
        amb = f" (ambiguous with {', '.join(f['ambiguous_with'])})" if f["ambiguous_with"] else ""
        L.append(f"    {f['effect']}{amb}: {ps}")
    pe = rep["parameter_error"]
    if pe.get("detected"):
        L.append("    parameter_error: " + ", ".join(f"{k} x{v['value']:.3f}" for k, v in pe["parameters"].items()))
    if (rep.get("unexplained") or {}).get("augmented_worse_than_nominal_on_heldout"):
        u = rep["unexplained"]
        L.append(f"    warning: augmented worse than the nominal on held-out data ({u['heldout_rmse_um'] * 1e3:.0f} vs "
                 f"{u['heldout_rmse_nominal_um'] * 1e3:.0f} nm)")
    return "\n".join(L)


def main(a) -> int:
    try:
        model, test, train = load(a.data)
    except (DataError, OSError) as exc:
        print(f"piezo-bench diagnose-real: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    print(f"real data: {a.data} (yan9a PICMA P-885; see SOURCE.txt there)")
    rep0, aug, _ = diagnose(test, model)
    print(_line("test file vs the model identified on Model_Vi_Do.dat", rep0))
    print("injected into the measured displacement, against the model augmented from the untouched record:")
    for n in (2, 3, 5):
        print(_line(f"  delay {n} samples", diagnose(inject_delay(test, n), aug)[0]))
    drift = {"type": "thermal_drift", "slope_um_per_s": 0.02}
    print(_line("  drift 20 nm/s", diagnose(inject_block(test, drift, on_displacement=False), aug)[0]))
    creep = {"type": "creep", "gains": [0.03], "time_constants_s": [1.0]}
    print(_line("  creep 3 % at 1 s", diagnose(inject_block(test, creep), aug)[0]))
    print(_line("test file fitted, Model_Vi_Do.dat held out whole", diagnose(test, model, heldout=train)[0]))
    return 0


def add_arguments(ap: argparse.ArgumentParser):
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, metavar="DIR",
                    help="the yan9a_picma_P885_stack folder (default: the copy in test/data)")
