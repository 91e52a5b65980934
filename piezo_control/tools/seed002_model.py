"""Seed 002's models on the simulated P-752 stage: the modified Preisach model (stop operators + LS-SVM,
hyper-parameters by particle swarm) identified forward and inverse from the stage's records, and the
nominal model file the feed-forward and the H∞ synthesis use (``piezo-bench seed002 --write-model``).

* The stage ``config/stage_seed002_p752.yaml`` (a Bouc–Wen loop, then Eq. 1, creep and noise: not the
  family of the model fitted to it) driven open loop at the loop's 20 kHz and read as §3.3's DAQ does:
  500 samples per signal at 0.02 s (``DAQ_FS`` = 50 Hz, 10 s).  Table 1 prints "Samples/second 500"
  beside the text's "500 samples (with a sample time of 0.02 s)": we read the table's line as samples
  per signal.
* Three training signals, 0–6 V "selected to involve different values of amplitudes and frequencies"
  (Fig. 9, not printed; ours, ``training_inputs``): a 1 Hz cosine whose amplitude decays (nested minor
  loops), a 0.2–5 Hz chirp over the full range, and two tones (0.5 and 3.3 Hz).
* The two test signals A and B exist only as figures (Fig. 10, 17–19): our surrogates
  (``TEST_SIGNALS``) are trajectory shapes the graph also runs, of the range and frequency content the
  paper describes (0–6 V before amplification; B's errors are the larger in every scheme, so B has
  more high-frequency content): A two sines (1 Hz and 3 Hz, ``two_sine``), B a Schroeder multisine
  (0.5 Hz and its harmonics to 4 Hz).  As stage inputs (the model's held-out records) they span 0–6 V;
  as references (the tracking runs) the displacement the stage gives for 0.25–5.75 V.
* The forward model maps u to the displacement divided by Eq. 1's DC gain (0.894 µm/V): it is the block
  before Eq. 1's G(s) in the model file, which is Eq. 1 as printed (the paper identified G apart, with a
  1 V chirp); the inverse maps the displacement (µm) to u (V) directly, trained with input and output
  swapped (§4.1).  The swarm's objective is the training rows' 3-fold cross-validated RMSE, the folds
  the three signals (``lssvm_fit.fit_preisach_lssvm``).

Paper: Table 1 C = 3.81e3, σ² = 3.135, bias 1.831; held-out RMSE A 0.01061, B 0.01086 µm.
"""
from __future__ import annotations

import numpy as np
from scipy import signal

from piezo_control.core.modelfile import load_model
from piezo_control.core.models.preisach_lssvm import PreisachLSSVM
from piezo_control.core.plant import Plant
from piezo_control.core.trajectories import TrajectoryGenerator, TrajectorySpec
from piezo_control.tools.identification.lssvm_fit import fit_forward_and_inverse, record_rmse, write_model_with_sidecars

STAGE = "stage_seed002_p752.yaml"
LOOP_FS = 20000.0
DAQ_FS = 50.0
RECORD_S = 10.0
N_OPS = 55
U_RANGE = (0.0, 6.0)
#: Eq. 1 as printed: G(s) = (5095 s^3 + 1.2e8 s^2 + 7e11 s + 4.65e15) / (s^4 + 9501 s^3 + 2.44e8 s^2 +
#: 1.3e12 s + 5.2e15), µm/V
EQ1 = {"num": [5095.0, 1.2e8, 7.0e11, 4.65e15], "den": [1.0, 9501.0, 2.44e8, 1.3e12, 5.2e15]}
EQ1_DC = EQ1["num"][-1] / EQ1["den"][-1]
#: Table 1's swarm (population 30, 100 iterations; c1 = c2 = 2 and the inertia 0.9 -> 0.4 are pso's defaults)
TABLE1_PSO = {"n_particles": 30, "iterations": 100}
PAPER_TABLE1 = {"C": 3.81e3, "sigma2": 3.135, "bias": 1.831}
PAPER_MODEL_RMSE = {"A": 0.01061, "B": 0.01086}
#: the surrogate test signals A and B (module note): trajectory shapes spanning [0, 1] (scaled per use)
TEST_SIGNALS = {
    "A": {"shape": "two_sine", "frequency": 1.0, "second_harmonic": 3, "amplitude": 1.0 / 3.0,
          "second_amplitude": 1.0 / 6.0, "offset": 0.0},
    "B": {"shape": "multisine", "frequency": 0.5, "harmonics": 8, "amplitude": 0.5, "offset": 0.0},
}


def test_signal(name: str, fs: float, seconds: float = RECORD_S, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """Surrogate test signal A or B at ``fs`` for ``seconds``, spanning [lo, hi] (the trajectory node's
    shapes: the same samples the graph's trajectory gives with ``trajectory_params``)."""
    spec = TrajectorySpec(**TEST_SIGNALS[name])
    unit = TrajectoryGenerator(spec, fs).run(int(round(seconds * fs)))
    return lo + (hi - lo) * unit


def trajectory_params(name: str, lo: float, hi: float) -> dict:
    """The trajectory node's parameters for test signal ``name`` spanning [lo, hi]."""
    p = dict(TEST_SIGNALS[name])
    k = hi - lo
    for key in ("amplitude", "second_amplitude"):
        if key in p:
            p[key] = p[key] * k
    p["offset"] = lo
    return p


def training_inputs(fs: float = LOOP_FS) -> list:
    """The three training commands (V, 0–6 V) at ``fs``: decaying 1 Hz cosine, 0.2–5 Hz chirp, two tones."""
    t = np.arange(int(round(RECORD_S * fs))) / fs
    lo, hi = U_RANGE
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    decay = mid - half * np.cos(2 * np.pi * 1.0 * t) * np.exp(-0.25 * t)
    decay = lo + (decay - lo) * np.minimum(1.0, t / 0.5)          # from rest (0 V) over the first half second
    chirp = mid - half * signal.chirp(t, 0.2, t[-1], 5.0, method="linear", phi=0)
    tones = lo + 0.6 * half * (1 - np.cos(2 * np.pi * 0.5 * t)) + 0.4 * half * (1 - np.cos(2 * np.pi * 3.3 * t))
    return [np.clip(u, lo, hi) for u in (decay, chirp, tones)]


def daq_record(u_fast, seed: int, stage: str = STAGE) -> tuple[np.ndarray, np.ndarray]:
    """The stage driven by ``u_fast`` at LOOP_FS, both read at DAQ_FS (every 400th sample): (u, d)."""
    plant = Plant(load_model(stage), sample_rate_hz=LOOP_FS, seed=seed)
    d, _ = plant.run(np.asarray(u_fast, dtype=float))
    step = int(round(LOOP_FS / DAQ_FS))
    return np.asarray(u_fast)[::step].copy(), d[::step].copy()


def records(seed: int = 0) -> tuple[list, dict]:
    """(training records [(u, d)] at DAQ_FS, held-out {"A": (u, d), "B": (u, d)}), the stage's noise seeded."""
    train = [daq_record(u, seed + i) for i, u in enumerate(training_inputs())]
    held = {n: daq_record(test_signal(n, LOOP_FS, lo=U_RANGE[0], hi=U_RANGE[1]), seed + 10 + i)
            for i, n in enumerate(("A", "B"))}
    return train, held


def identify(seed: int = 0, pso_options: dict | None = None, jobs: int | None = None) -> dict:
    """The forward and inverse Preisach LS-SVMs from the stage's records (``lssvm_fit.fit_forward_and_inverse``:
    in two processes when two cores are free), the held-out records A and B; the forward model in Eq. 1's
    DC-gain units."""
    train, held = records(seed)
    opts = dict(TABLE1_PSO if pso_options is None else pso_options)
    return fit_forward_and_inverse(train, list(held.values()), DAQ_FS, n_ops=N_OPS, pso_options=opts, seed=seed,
                                   out_gain=EQ1_DC, jobs=jobs)


def _r(x, n=6):
    return float(f"{float(x):.{n}g}")


def nominal_model(ident: dict) -> dict:
    """The nominal model file's dict: the forward Preisach block, Eq. 1 as printed, the inverse section, the
    limits and the identification record (the sidecars' names and checksums are filled in by
    ``lssvm_fit.write_model_with_sidecars``)."""
    (_, frep), (_, irep) = ident["forward"], ident["inverse"]
    return {
        "format": "piezo-model/1",
        "name": "seed002-p752-nominal",
        "sample_rate_hz": LOOP_FS,
        "blocks": [{"type": "preisach_lssvm", "name": "preisach", "sidecar": None, "sha256": None},
                   {"type": "linear", "name": "g_eq1", "num": list(EQ1["num"]), "den": list(EQ1["den"])}],
        "inverse": {"type": "preisach_lssvm", "sidecar": None, "sha256": None},
        "limits": {"input_v": [-2.0, 12.0]},
        "output_range": [0.0, _r(EQ1_DC * 6.5, 4)],
        "identification": {
            "structure": "preisach-lssvm", "daq_rate_hz": DAQ_FS, "operators": N_OPS,
            "pso": dict(ident["pso"], seed=ident["seed"]), "fit_s": _r(ident["fit_s"], 4),
            "forward": _report_section(frep, um=True), "inverse": _report_section(irep, um=False)},
        "provenance": ("Written by piezo-bench seed002 --write-model (piezo_control/tools/seed002_model.py): seed 002's "
                       "modified Preisach model (55 stop operators and an LS-SVM, C and sigma^2 by Table 1's particle "
                       "swarm on a 3-fold cross-validation) identified from the simulated P-752 stage "
                       "(config/stage_seed002_p752.yaml) read at 50 Hz; the forward block in Eq. 1's DC-gain units "
                       "(um / 0.894), then Eq. 1 as printed; the inverse (um -> V) trained with input and output "
                       "swapped. Held-out records: the surrogate test signals A and B."),
    }


def _report_section(rep: dict, um: bool) -> dict:
    s = {"C": _r(rep["C"]), "sigma2": _r(rep["sigma2"]), "n_support": rep["n_support"], "folds": rep["folds"],
         "nfev": rep["pso"]["nfev"]}
    if um:
        s.update(bias_um=_r(rep["bias_um"]), cv_rmse_um=_r(rep["cv_rmse_um"]),
                 held_out_rmse_um={"A": _r(rep["held_out_rmse_um"][0]), "B": _r(rep["held_out_rmse_um"][1])})
    else:
        s.update(bias_v=_r(rep["bias"]), cv_rmse_v=_r(rep["cv_rmse"]),
                 held_out_rmse_v={"A": _r(rep["held_out_rmse"][0]), "B": _r(rep["held_out_rmse"][1])})
    return s


def write_nominal_model(path, ident: dict) -> str:
    """MODEL.yaml with its sidecars MODEL.forward.npz and MODEL.inverse.npz beside it, all or nothing;
    returns a summary line."""
    names = write_model_with_sidecars(nominal_model(ident), path, ident["forward"][0], ident["inverse"][0])
    f = ident["forward"][1]
    return (f"C {f['C']:.4g}, sigma2 {f['sigma2']:.4g}, held-out RMSE A {f['held_out_rmse_um'][0]:.4f} um, "
            f"B {f['held_out_rmse_um'][1]:.4f} um ({ident['fit_s']:.0f} s); sidecars {names[0]}, {names[1]}")


def model_rmse_um(forward: PreisachLSSVM, held: dict) -> dict:
    """The forward model's RMSE (µm) on the held-out records as identification scores them
    (``lssvm_fit.record_rmse``), its output in Eq. 1's DC-gain units scaled back."""
    return {n: EQ1_DC * record_rmse(forward, u, d / EQ1_DC, DAQ_FS) for n, (u, d) in held.items()}


__all__ = ["DAQ_FS", "EQ1", "EQ1_DC", "LOOP_FS", "PAPER_MODEL_RMSE", "PAPER_TABLE1", "TABLE1_PSO", "TEST_SIGNALS",
           "identify", "model_rmse_um", "nominal_model", "records", "test_signal", "trajectory_params",
           "training_inputs", "write_nominal_model"]
