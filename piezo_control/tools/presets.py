"""Derivation of the seed-000 presets: the simulated stage and the controller's nominal model.

Run ``python -m piezo_control.tools.presets`` to rewrite ``config/stage_seed000.yaml`` and
``config/model_seed000_nominal.yaml``; test/test_presets.py checks the committed files against this
derivation and against the physical targets.

Why not Table 1 as printed: its weights (w_10 = -0.2041 at r_10 = 90.6) and polynomial (c_1 = 8.88,
c_3 = 2.53, c_5 = -2.92, ...) make the model diverge above about 90 V (the output runs to -6e8 µm at
150 V) — the published digits are not the model that ran.  We keep the structure (10 backlash
operators, Eqs. 3–6, odd polynomial) and choose parameters that meet the rig's published facts:

* PZS001: 17.4 µm at 150 V (seed 000 §2.1), BPA100 amplifier gain 15 (0–10 V in, 0–150 V out);
* a major loop 12–15 % wide (typical of PZT stacks, and of seed 000 Fig. 5);
* G_VA and G_PEA as identified (Eqs. 8, 9).

Forward MPI: thresholds spread over the 0–150 V range, weights w_0 = 0.5 for r = 0 and an
exponential density exp(-r / 20 V) for the rest (normalised to sum to one), polynomial c_1 x + c_3 x^3
with 6 % compression at the top of the stroke, scaled so that the virgin curve reaches 17.4 µm at 150 V.

Nominal model (what the controller knows): Eq. 8 and Eq. 9 as printed (k1 = 14.93), this MPI, and its
direct inverse identified from a simulated 1 Hz, 0–150 V sine as in §2.4 (2) (d -> W, Table 2 form).

Stage (the "real" simulated rig) differs the way a real one does: amplifier gain 15.0 (not 14.93),
hysteresis weights perturbed by a few per cent (seeded), creep (three time constants), a
temperature dependence, a 10 kHz anti-alias filter and 4 nm rms noise on the sensor.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from piezo_control.tools.identification.mpi_fit import fit_mpi, inverse_thresholds
from piezo_control.core.modelfile import FORMAT, dump_model, package_share
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI

FS = 25000.0
G_VA = {"num": [2.0078e14], "den": [1.0, 1.2899e8, 1.3445e13]}    # seed 000 Eq. 8
G_PEA = {"num": [5.7042e14], "den": [1.0, 2.9345e8, 5.8060e14]}   # seed 000 Eq. 9
K2 = 5.7042e14 / 5.8060e14
THRESHOLDS_V = [0.0, 8.0, 16.0, 26.0, 38.0, 52.0, 68.0, 86.0, 106.0, 128.0]
STROKE_UM, U_MAX_V = 17.4, 150.0
LIMITS = {"amplifier_input_v": [0.0, 10.0], "pea_v": [0.0, 150.0]}


def forward_mpi() -> MPIParams:
    r = np.asarray(THRESHOLDS_V)
    w = np.exp(-r / 20.0)
    w[0] = 0.0
    w = w / w.sum() * 0.5
    w[0] = 0.5
    m = ModifiedPI(MPIParams(r.tolist(), w.tolist(), {1: 1.0}))
    x_peak = float(m.run(np.linspace(0.0, U_MAX_V * K2, 2000))[-1])
    compression = 0.06
    c1 = STROKE_UM / (x_peak * (1 - compression))
    c3 = -compression * c1 / x_peak**2
    return MPIParams(r.tolist(), [round(float(v), 6) for v in w], {1: round(c1, 8), 3: float(f"{c3:.6e}")})


def slow_sine(amplitude_v=U_MAX_V * K2 / 2, f=1.0, cycles=3, fs=2000.0):
    """W for a 1 Hz sine from 0 V (seed 000 Eq. 12 form), sampled at fs (static model: rate free)."""
    t = np.arange(int(cycles * fs / f)) / fs
    return amplitude_v * (1 - np.cos(2 * np.pi * f * t))


def identify_inverse(fwd: MPIParams) -> tuple[MPIParams, float]:
    W = slow_sine()
    d = ModifiedPI(fwd).run(W)
    # thresholds at the images of the forward ones; weights and polynomial fitted directly on d -> W
    # (the inverse's hysteretic weights are negative: its loop turns the other way)
    inv, rep = fit_mpi(d, W, thresholds=inverse_thresholds(fwd), poly_orders=(1, 3, 5), nonnegative=False)
    inv = MPIParams([round(v, 6) for v in inv.thresholds], [round(v, 8) for v in inv.weights],
                    {k: float(f"{v:.8e}") for k, v in inv.poly.items()})
    return inv, rep["rmse"]


def stage_mpi(fwd: MPIParams, seed: int = 7) -> MPIParams:
    rng = np.random.default_rng(seed)
    w = np.asarray(fwd.weights) * (1 + 0.04 * rng.standard_normal(len(fwd.weights)))
    poly = {k: v * (1.02 if k == 1 else 1.0) for k, v in fwd.poly.items()}
    return MPIParams(fwd.thresholds, [round(float(v), 6) for v in w], {k: float(f"{v:.8e}") for k, v in poly.items()})


def derive(out_dir: Path | None = None) -> tuple[dict, dict]:
    fwd = forward_mpi()
    inv, inv_rmse = identify_inverse(fwd)
    nominal = {
        "format": FORMAT,
        "name": "seed000-nominal",
        "sample_rate_hz": FS,
        "blocks": [
            {"type": "amplifier", **G_VA, "input_limits_v": list(LIMITS["amplifier_input_v"])},
            {"type": "pea_dynamics", **G_PEA},
            {"type": "mpi", **fwd.to_dict()},
        ],
        "inverse": inv.to_dict(),
        "limits": {k: list(v) for k, v in LIMITS.items()},
        "provenance": (
            "Controller's nominal model, derived by piezo_control/tools/presets.py (python -m piezo_control.tools.presets). "
            "amplifier: seed 000 Eq. 8 as printed; pea_dynamics: Eq. 9 as printed; mpi: Eqs. 3-6 with "
            "parameters chosen for 17.4 um at 150 V (PZS001) and a 12.8 % wide major loop, because Table 1's "
            "printed weights diverge above ~90 V; inverse: direct inverse (d -> W, Table 2 form) identified by "
            f"least squares (thresholds at the images of the forward thresholds) from a simulated 1 Hz 0-150 V sine of this mpi (fit RMSE {inv_rmse:.4f} V)."),
    }
    stage = {
        "format": FORMAT,
        "name": "seed000-stage",
        "sample_rate_hz": FS,
        "seed": 1,
        "blocks": [
            {"type": "amplifier", "num": [15.0 * 1.3445e13], "den": G_VA["den"], "input_limits_v": list(LIMITS["amplifier_input_v"])},
            {"type": "pea_dynamics", **G_PEA},
            {"type": "mpi", **stage_mpi(fwd).to_dict(), "temperature_c": 25.0, "reference_temperature_c": 25.0,
             "gain_tc_per_k": 0.002, "width_tc_per_k": 0.01},
            {"type": "creep", "gains": [0.006, 0.006, 0.01], "time_constants_s": [0.02, 0.5, 10.0]},
            {"type": "sensor", "lowpass_hz": 5000.0, "order": 1, "noise_std_um": 0.004},
        ],
        "limits": {k: list(v) for k, v in LIMITS.items()},
        "provenance": (
            "Simulated seed-000 rig (PZS001 stack, BPA100 amplifier, strain-gauge sensor on a 25 kHz DAQ), "
            "derived by piezo_control/tools/presets.py. Differs from the nominal model as a real stage does: amplifier "
            "gain 15.0 V/V (nominal Eq. 8: 14.93) with Eq. 8's poles; hysteresis weights perturbed 4 % rms "
            "(seed 7) and c1 +2 %; creep 0.6 %/0.6 %/1.0 % at 20 ms/0.5 s/10 s (about 2.2 % of a step in 10 s); "
            "temperature dependence +0.2 %/K gain and +1 %/K hysteretic weight (assumed; seed 000 Table 5 only "
            "reports that RMSE grows with temperature), reference 25 C; a 5 kHz first-order strain-gauge conditioner "
            "(its bandwidth also keeps the paper gains Kp 0.8, Ki 500 clear of a limit cycle) and 4 nm rms noise on the sensor (assumed; the paper gives neither)."),
    }
    if out_dir is not None:
        dump_model(nominal, Path(out_dir) / "model_seed000_nominal.yaml")
        dump_model(stage, Path(out_dir) / "stage_seed000.yaml")
    return nominal, stage


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(package_share() / "config"))
    a = ap.parse_args(argv)
    nominal, _ = derive(Path(a.out))
    print(f"wrote {a.out}/model_seed000_nominal.yaml and stage_seed000.yaml")


if __name__ == "__main__":
    main()
