"""piezo-bench diagnose --truth independent: the proof on stages the engine did not write (issue 11).

The truth is ``piezo_control.tools.independent``: stages whose hysteresis (Bouc-Wen, stop-operator
Preisach, Coleman-Hodgdon), discretisation (Tustin, exact FOH) and effects share no code with the
engine.  Every case does what a user does:

1. build the stage (``null_stage`` or ``stage(name, effect, level_db)``; the effect acts during the
   calibration too), simulate ``calibration(fs)`` (3 cycles of a 1 Hz sine, a 1-1000 Hz chirp) with noise
   seed s, and identify the nominal in-process exactly as ``piezo-identify calibration.csv --structure
   amplifier+mpi`` does (u and d only; ``identify`` with the CLI's default options);
2. simulate ``diagnosis_excitation(fs, "mixed", seed=s)`` (steps, rising-rate triangles, a multisine)
   with noise seed s + 7919 and diagnose it with ``engine.diagnose(record, model, Options())`` (what
   ``piezo-diagnose mixed.csv --model model.yaml`` runs);
3. score it: the findings, the top finding, its ambiguity group, parameter_error, the held-out RMSE
   before/after and, since the noise-free reading ``d_true`` is known, the held-out model error of the
   nominal and the augmented model; and the identification's own quality, the nominal's RMSE on the
   diagnosis excitation as % of the span.

Effect names: ``independent.CATALOG_NAME`` maps an effect to the catalog's name; an effect it maps to
None (as ``gain_drift`` was before the catalog had that block) is scored under its own name.

Grid (stages rotated over the seeds, so every level of an effect sees the same stages):

* sweep: each effect on a dB grid (re its 0 dB size, ``independent.effect_spec``); detection = the
  truth named (a finding or inside an ambiguity group) -- not "any effect reported", which on a
  misspecified nominal fires on the nulls too; L50 interpolated (``bench_common.l50_from_sweep``) after one
  more level in the middle of the bracket (or one step below the grid if its lowest level is already
  at >= 50 %); an effect never named at 50 % gets the grid's top as L50, marked "not reached";
* tests at L50 and L50 + 6 dB on other seeds (``--quick``: + 6 dB only): confusion, recall, attribution at L50 + 6 dB
  (``bench_common.attribution_score``: 1 right, 0.5 an ambiguity group holding the truth);
* nulls: every stage without an effect; perturbed nulls: the identified model's mpi gain (poly c1) and
  its hysteretic weights (thresholds > 0) multiplied by 1 +- 5-10 % (seeded) before the diagnosis.
  False positive = any entry of ``report["findings"]`` (parameter_error / a nominal-shape refit is not
  a finding of physics).

Output (``--out DIR``): ``DIR/diagnose.json`` (``truth``, ``cases``, ``null_false_positive_rate``,
``perturbed_false_positive_rate``, ``attribution``, ``wall_s`` and the rest of the summary) and
``DIR/diagnose.md`` (the printed summary).
"""
from __future__ import annotations

import copy
import json
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

from piezo_control.core.blocks.effects import EFFECT_NAMES
from piezo_control.core.metrics import rmse
from piezo_control.tools import independent as ind
from piezo_control.tools.diagnose.bench_common import (attribution_score, commit_hash, l50_from_sweep, lag_unseparable,
                                                         pool_map)
# imported with this module, so before the worker pools fork (bench_common.pool_map): every case runs the same code
from piezo_control.tools.diagnose.engine import Options, diagnose
from piezo_control.tools.diagnose.report import _clean
from piezo_control.tools.identification.data import Record
from piezo_control.tools.identification.pipeline import Options as IdentifyOptions, identify

STRUCTURE = "amplifier+mpi"
DIAGNOSIS_KIND = "mixed"
NOISE_SEED_OFFSET = 7919          # the diagnosis record's noise seed = s + this (the calibration's is s)
MID_HISTORY = ("bw_prehistory",)  # stages whose records start mid-history (the rest start virgin)
IDENT_BAR_PCT = 1.0               # issue 11: a different excitation predicted within 1 % of the span RMSE

# The grids: sweep levels [dB], seeds per sweep level and per test level, nulls in all (rotated over the
# stages), perturbed nulls per null, seeds of the refinement level.  Sized from the measured wall time
# of a case with --jobs 2 (simulation + identification + diagnosis of the 3.5 s record at 25 kHz;
# 15 cases, 10 effects at 0 dB and 5 nulls): 8.9 s with the engine of ce7d369, 17 s with that of b4ad83d
# on a machine loaded by other work (per case 11-120 s, the diagnosis 80-95 % of it).  Default: <= 60 + 10
# sweep cases, 40 tests, 60 + 10 nulls, <= 180 cases: 27 min at 8.9 s a case; --quick: 20 + 10 + 5 + 2.
QUICK = {"sweep_db": [-6.0, 6.0], "sweep_seeds": 1, "test_seeds": 1, "null_seeds": 5, "perturbed_per_null": 0.4,
         "refine_seeds": 0, "test_offsets_db": (6.0,)}
DEFAULT = {"sweep_db": [-18.0, -6.0, 6.0], "sweep_seeds": 2, "test_seeds": 2, "null_seeds": 60,
           "perturbed_per_null": 1.0 / 6.0, "refine_seeds": 1, "test_offsets_db": (0.0, 6.0)}
TEST_OFFSETS_DB = (0.0, 6.0)      # the offsets summarised (a quick run tests only +6 dB)


def catalog_name(effect: str) -> str:
    """The name a finding of the independent ``effect`` has (its own name where the catalog has none yet)."""
    return ind.CATALOG_NAME.get(effect) or effect


def _record(sim: dict, source: str) -> Record:
    """What ``load_record`` makes of ``write_record``'s CSV (t, u, d; no U)."""
    return Record(t=np.asarray(sim["t"], dtype=float), u=np.asarray(sim["u"], dtype=float),
                  d=np.asarray(sim["d_meas"], dtype=float), fs=float(sim["fs"]), source=source)


def perturb_model(model: dict, gain: float, hysteresis: float) -> dict:
    """A copy of an identified model with the mpi's c1 times ``gain`` and its hysteretic weights (those of
    thresholds > 0) times ``hysteresis``."""
    m = copy.deepcopy(model)
    for b in m["blocks"]:
        if b.get("type") != "mpi":
            continue
        poly = b["poly"]
        key = next((k for k in poly if int(k) == 1), None)
        if key is None:
            poly[1] = float(gain)
        else:
            poly[key] = float(poly[key]) * float(gain)
        b["weights"] = [float(w) * (float(hysteresis) if float(r) > 0 else 1.0)
                        for w, r in zip(b["weights"], b["thresholds"])]
    return m


def _named(found, ambiguous_all, e) -> float:
    """1 if e is a finding on its own, 0.5 if it is in an ambiguity group, 0 otherwise (as bench.py counts)."""
    for g in ambiguous_all:
        if e in g:
            return 0.5
    return 1.0 if e in found else 0.0


def score_case(r: dict) -> dict:
    """The scores of one case from its findings: ``truth`` (bench.py's form), ``score`` and ``named``.

    An effect case scores ``bench_common.attribution_score`` (None when nothing was found); a null scores 1 when
    nothing was found and 0 otherwise."""
    truth = [(r["effect_true"], r["level_db"])] if r.get("effect_true") else []
    out = {"truth": truth}
    if truth:
        out["score"] = attribution_score({**r, "truth": truth})
        out["named"] = _named(r["found"], r["ambiguous_all"], r["effect_true"])
    else:
        out["score"] = 0.0 if r["found"] else 1.0
        out["named"] = None
    return out


def run_case(case: dict) -> dict:
    """One case, as a user runs it: identify on the calibration record, diagnose another excitation, score."""
    t_all = time.perf_counter()
    times = {"time_sim_s": 0.0, "time_identify_s": 0.0, "time_diagnose_s": 0.0, "phase": "simulation"}
    try:
        out = _run_case(case, times)
    except Exception as exc:        # a case that cannot run is counted, not the end of a 30-minute run
        out = {**case, **times, "error": f"{times['phase']}: {type(exc).__name__}: {' '.join(str(exc).split())}",
               "traceback": traceback.format_exc(limit=-3), "found": [], "top": None, "ambiguous": [],
               "ambiguous_all": [], "score": None, "named": None, "truth": []}
    out.pop("phase", None)
    out["time_s"] = time.perf_counter() - t_all
    return out


#: the calibration record: "with-effect" (the stage as it is, the effect included: identification absorbs what
#: the nominal structure can describe) or "null" (the stage before the effect appeared: identified clean, then
#: changed).  Set by main() before the pools fork.
CALIBRATION = "with-effect"


def _run_case(case: dict, times: dict) -> dict:
    s = int(case["seed"])
    sp = ind.stage(case["stage"], case.get("effect_independent"), case.get("level_db") or 0.0)
    fs = float(sp.fs)
    t0 = time.perf_counter()
    sp_cal = ind.null_stage(case["stage"]) if CALIBRATION == "null" else sp
    cal = ind.simulate(sp_cal, ind.calibration(fs), seed=s)
    u = ind.diagnosis_excitation(fs, DIAGNOSIS_KIND, seed=s)
    sim = ind.simulate(sp, u, seed=s + NOISE_SEED_OFFSET)
    times["time_sim_s"] = time.perf_counter() - t0
    times["phase"] = "identification"
    t0 = time.perf_counter()
    model, irep = identify([_record(cal, "calibration.csv")], IdentifyOptions(structure=STRUCTURE))
    times["time_identify_s"] = time.perf_counter() - t0
    if case.get("perturb"):
        model = perturb_model(model, case["perturb"]["gain"], case["perturb"]["hysteresis"])
    times["phase"] = "diagnosis"
    t0 = time.perf_counter()
    rep, _aug, dg = diagnose(_record(sim, f"{DIAGNOSIS_KIND}.csv"), model, Options())
    times["time_diagnose_s"] = time.perf_counter() - t0
    times["phase"] = "scoring"

    findings = rep.get("findings") or []
    found = [f["effect"] for f in findings]
    top = findings[0] if findings else None
    amb = [top["effect"]] + list(top.get("ambiguous_with") or []) if (top and top.get("ambiguous_with")) else []
    mm = rep["mismatch"]
    ho_nom = mm["nominal_rmse_heldout_um"]
    ho_after = (rep.get("final") or {}).get("heldout_rmse_um", ho_nom)
    # the model error against the noise-free reading (known here, never in a recording)
    d_true = np.asarray(sim["d_true"])
    d_nom = dg.arrays["d_nom"]
    d_after = dg.arrays.get("d_final", d_nom)
    ho, ev = dg.ho_idx, dg.arrays.get("ev", slice(0, len(d_true)))
    d_meas = np.asarray(sim["d_meas"])
    span = float(np.ptp(d_meas))
    pe = rep.get("parameter_error") or {}
    shape = rep.get("nominal_shape_error") or {}
    r = {**case, "found": found, "top": top["effect"] if top else None, "ambiguous": amb,
         "lag_unseparable": lag_unseparable(top),
         "lag_group": top.get("lag_group") if top else None,
         "ambiguous_all": [list(g) for g in rep.get("ambiguous") or []], "verdict": rep.get("verdict"),
         "parameter_error": bool(pe.get("detected")), "nominal_shape_error": bool(shape.get("detected")),
         "findings": [{"effect": f["effect"], "ambiguous_with": list(f.get("ambiguous_with") or []),
                       "parameters": f.get("parameters"), "heldout_rmse_before_um": f.get("heldout_rmse_before"),
                       "heldout_rmse_after_um": f.get("heldout_rmse_after")} for f in findings],
         "heldout_nominal_um": ho_nom, "heldout_after_um": ho_after,
         "model_error_nominal_um": rmse(d_true[ho], d_nom[ho]), "model_error_after_um": rmse(d_true[ho], d_after[ho]),
         "noise_floor_um": mm.get("noise_floor_um"), "p_global": (mm.get("global_test") or {}).get("p_value"),
         # the identification's own quality: the nominal predicting another excitation
         "span_um": span, "ident_rmse_um": mm["nominal_rmse_um"], "ident_rmse_pct": 100.0 * mm["nominal_rmse_um"] / span,
         "ident_model_error_pct": 100.0 * rmse(d_true[ev], d_nom[ev]) / float(np.ptp(d_true)),
         "ident_fit_rmse_um": {k: v.get("rmse_um") for k, v in (irep.get("model_fit") or {}).items()},
         "start": "mid_history" if case["stage"] in MID_HISTORY else "virgin", **times}
    r.update(score_case(r))
    r["coverage"] = coverage_checks(r, fs)
    return r


# --- the grid -------------------------------------------------------------------------------------

def _stage_for(stages, k):
    return stages[k % len(stages)]


def sweep_cases(effects, stages, levels, n_seeds, seed0=100):
    out = []
    for ie, e in enumerate(effects):
        for db in levels:
            for s in range(n_seeds):
                out.append(_effect_case("sweep", e, float(db), _stage_for(stages, ie + s), seed0 + s))
    return out


def _effect_case(kind, e, db, stage, seed, offset=None):
    c = {"kind": kind, "stage": stage, "effect": e, "effect_independent": e, "effect_true": catalog_name(e),
         "level_db": round(float(db), 2), "seed": int(seed)}
    if offset is not None:
        c["offset_db"] = float(offset)
    return c


def evaluation_cases(effects, stages, l50, n_seeds, offsets=TEST_OFFSETS_DB, seed0=1000):
    out = []
    for ie, e in enumerate(effects):
        for off in offsets:
            for s in range(n_seeds):
                out.append(_effect_case("test", e, l50[e]["l50_db"] + off, _stage_for(stages, ie + s), seed0 + s, off))
    return out


def null_cases(stages, n_null, n_perturbed, seed=5):
    out = []
    for k in range(n_null):
        out.append({"kind": "null", "stage": _stage_for(stages, k), "effect": "null", "effect_independent": None,
                    "effect_true": None, "level_db": None, "seed": 5000 + k})
    rng = np.random.default_rng(seed)
    for k in range(n_perturbed):
        sg = rng.choice([-1.0, 1.0], 2)
        mag = rng.uniform(0.05, 0.10, 2)
        out.append({"kind": "perturbed_null", "stage": _stage_for(stages, k), "effect": "perturbed_null",
                    "effect_independent": None, "effect_true": None, "level_db": None, "seed": 6000 + k,
                    "perturb": {"gain": float(1 + sg[0] * mag[0]), "hysteresis": float(1 + sg[1] * mag[1])}})
    return out


def detection_rates(res_sweep, e):
    """The sweep's levels and the fraction of cases naming the truth at each (errors left out)."""
    rr = [r for r in res_sweep if r["effect"] == e and "error" not in r]
    lv = sorted({r["level_db"] for r in rr})
    return lv, [float(np.mean([(r["named"] or 0) > 0 for r in rr if r["level_db"] == db])) for db in lv]


def l50_of(res_sweep, effects) -> dict:
    out = {}
    for e in effects:
        lv, rt = detection_rates(res_sweep, e)
        if not lv:
            out[e] = {"l50_db": 0.0, "rates": {}, "reached": False}
            continue
        env = np.maximum.accumulate(rt)
        out[e] = {"l50_db": l50_from_sweep(lv, rt), "rates": dict(zip(map(str, lv), rt)),
                  "reached": bool(env[-1] >= 0.5), "below_grid": bool(env[0] >= 0.5)}
    return out


def refine_cases(res_sweep, effects, stages, n_seeds, step, seed0=200):
    """The middle of each bracket where detection crosses 50 %; one step below a grid detected at its bottom."""
    out = []
    for ie, e in enumerate(effects):
        lv, rt = detection_rates(res_sweep, e)
        if not lv:
            continue
        env = np.maximum.accumulate(rt)
        if env[0] >= 0.5:
            dbs = [lv[0] - step]
        elif env[-1] >= 0.5:
            i = int(np.argmax(env >= 0.5))
            dbs = [lv[i - 1] + step / 2]
        else:
            dbs = []
        for db in dbs:
            for s in range(n_seeds):
                out.append(_effect_case("sweep", e, db, _stage_for(stages, ie + s), seed0 + s))
    return out


# --- the summary ----------------------------------------------------------------------------------

def _mean(x):
    return float(np.mean(x)) if len(x) else float("nan")


def _median(x):
    return float(np.median(x)) if len(x) else float("nan")


def _pct_change(after, before):
    return 100.0 * (after / before - 1.0) if before and before > 0 else float("nan")


def true_parameters(effect: str, level_db: float, fs: float) -> dict:
    """The catalog parameters whose meaning the independent implementation shares exactly, at its truth
    (``independent.effect_spec``): the delay; the drift's slope and warm-up time constant (its warm-up
    amplitude depends on where the clock starts, which the diagnosis estimates); the gain drift's rate
    (linear); the resonance's pole frequency and damping.  Creep (a logarithmic law against a bank of
    lags), the sensor filter (zeta 0.8 against Butterworth), electrostriction (in V^2 against µm^2), the
    soft limits and the asymmetric slew limit have no catalog parameter of the same meaning: not scored."""
    sp = ind.effect_spec(effect, level_db)
    if effect == "time_delay":
        return {"delay_s": sp["delay_samples"] / fs}
    if effect == "thermal_drift":
        return {"slope_um_per_s": sp["slope_um_per_s"], "warmup_time_constant_s": sp["tau_s"]}
    if effect == "gain_drift" and sp["mode"] == "linear":
        return {"rate_per_s": sp["fraction"] / sp["time_s"]}
    if effect == "resonance":
        return {"freq_hz": sp["freq_hz"], "damping": sp["damping"]}
    return {}


def coverage_checks(r: dict, fs: float) -> list:
    """Each scored parameter of the true effect's finding: its 95 % interval against the truth."""
    e = r.get("effect_true")
    if not e or r.get("level_db") is None:
        return []
    truth = true_parameters(r["effect_independent"] if r.get("effect_independent") else e, r["level_db"], fs)
    out = []
    for f in r.get("findings") or []:
        if f["effect"] != e:
            continue
        for name, tv in truth.items():
            p = (f.get("parameters") or {}).get(name)
            if not p or "ci95" not in p:
                continue
            lo, hi = p["ci95"]
            out.append({"effect": e, "parameter": name, "truth": float(tv), "value": float(p["value"]),
                        "ci95": [float(lo), float(hi)], "covered": bool(lo <= tv <= hi)})
    return out


def coverage_summary(rr) -> dict:
    """The share of scored intervals that hold the truth, over true findings (tests and sweep)."""
    checks = [c for r in rr for c in r.get("coverage") or []]
    by = {}
    for c in checks:
        by.setdefault(f"{c['effect']}.{c['parameter']}", []).append(c["covered"])
    return {"intervals": len(checks), "coverage": _mean([c["covered"] for c in checks]),
            "findings": sum(1 for r in rr if r.get("coverage")),
            "by_parameter": {k: {"coverage": _mean(v), "intervals": len(v)} for k, v in sorted(by.items())}}


def summarise(res, l50, effects, sweep=()) -> dict:
    """Every figure of the run from its case dicts (no simulation: testable on synthetic cases).

    ``res``: the tests and nulls; ``sweep``: the sweep's cases (only in the case times and the failures)."""
    ok = [r for r in res if "error" not in r]
    every = [r for r in list(res) + list(sweep) if "error" not in r]
    truths = [catalog_name(e) for e in effects]
    cols = list(dict.fromkeys(list(EFFECT_NAMES) + truths + [f for r in ok for f in r["found"]])) + ["ambiguous", "none"]
    rows = list(dict.fromkeys(truths)) + ["null", "perturbed_null"]
    conf = {row: {c: 0 for c in cols} for row in rows}
    for r in ok:
        if r["kind"] not in ("test", "null", "perturbed_null"):
            continue
        row = r["effect_true"] if r["kind"] == "test" else r["kind"]
        c = "none" if not r["found"] else ("ambiguous" if r["ambiguous"] else r["top"])
        conf[row][c] += 1
    tests = [r for r in ok if r["kind"] == "test"]
    att = {}
    for off in TEST_OFFSETS_DB:
        sc = [r["score"] for r in tests if r["offset_db"] == off]
        det = [x for x in sc if x is not None]
        att[f"{off:+.0f}"] = {"attribution": _mean(det), "detected": len(det), "runs": len(sc)}
    recall = {}
    for e in effects:
        rr = [r for r in tests if r["effect"] == e]
        recall[e] = {"catalog_name": catalog_name(e), "in_catalog": catalog_name(e) in EFFECT_NAMES,
                     "l50_db": l50[e]["l50_db"], "l50_reached": l50[e].get("reached", True),
                     "recall_l50": _mean([r["named"] for r in rr if r["offset_db"] == 0.0]),
                     "recall_plus6": _mean([r["named"] for r in rr if r["offset_db"] == 6.0]),
                     "named_any_plus6": _mean([r["named"] > 0 for r in rr if r["offset_db"] == 6.0]),
                     "any_finding_plus6": _mean([bool(r["found"]) for r in rr if r["offset_db"] == 6.0]),
                     "attribution_plus6": _mean([r["score"] for r in rr if r["offset_db"] == 6.0 and r["score"] is not None])}
    fp = {}
    for k in ("null", "perturbed_null"):
        rr = [r for r in ok if r["kind"] == k]
        by_stage = {}
        for r in rr:
            by_stage.setdefault(r["stage"], []).append(bool(r["found"]))
        fp[k] = {"false_positive_rate": _mean([bool(r["found"]) for r in rr]), "runs": len(rr),
                 "named": dict(Counter(f for r in rr for f in r["found"]).most_common()),
                 "by_stage": {s: _mean(v) for s, v in by_stage.items()},
                 "verdict_mismatch_rate": _mean([r["verdict"] == "mismatch" for r in rr]),
                 "parameter_error_rate": _mean([r["parameter_error"] for r in rr]),
                 "nominal_shape_error_rate": _mean([r.get("nominal_shape_error", False) for r in rr]),
                 "median_heldout_change_pct": _median([_pct_change(r["heldout_after_um"], r["heldout_nominal_um"]) for r in rr]),
                 "median_model_error_change_pct": _median([_pct_change(r["model_error_after_um"], r["model_error_nominal_um"])
                                                           for r in rr]),
                 "augmented_worse_rate": _mean([r["heldout_after_um"] > r["heldout_nominal_um"] for r in rr])}
    true_found = [r for r in tests if r["effect_true"] in r["found"]]
    red_ho = [-_pct_change(r["heldout_after_um"], r["heldout_nominal_um"]) for r in true_found]
    red_me = [-_pct_change(r["model_error_after_um"], r["model_error_nominal_um"]) for r in true_found]
    red_me6 = [-_pct_change(r["model_error_after_um"], r["model_error_nominal_um"]) for r in true_found if r["offset_db"] == 6.0]
    any_found = [r for r in tests if r["found"]]
    red_any = [-_pct_change(r["model_error_after_um"], r["model_error_nominal_um"]) for r in any_found]

    def ident(rr):
        x = [r["ident_rmse_pct"] for r in rr]
        y = [r["ident_model_error_pct"] for r in rr]
        return {"runs": len(x), "median_pct": _median(x), "max_pct": float(np.max(x)) if x else float("nan"),
                "within_bar": _mean([v <= IDENT_BAR_PCT for v in x]),
                "model_error_median_pct": _median(y), "model_error_max_pct": float(np.max(y)) if y else float("nan")}
    nulls = [r for r in ok if r["kind"] == "null"]
    identification = {
        "bar_pct": IDENT_BAR_PCT,
        "definition": "nominal RMSE on the diagnosis excitation / its measured span (model error: against d_true)",
        "nulls": {"virgin": ident([r for r in nulls if r["start"] == "virgin"]),
                  "mid_history": ident([r for r in nulls if r["start"] == "mid_history"])},
        "all_cases": {"virgin": ident([r for r in ok if r["start"] == "virgin"]),
                      "mid_history": ident([r for r in ok if r["start"] == "mid_history"])},
        "by_stage_nulls": {s: ident([r for r in nulls if r["stage"] == s]) for s in dict.fromkeys(r["stage"] for r in nulls)},
    }
    times = {k: {"median_s": _median([r[k] for r in every]), "mean_s": _mean([r[k] for r in every]),
                 "max_s": float(np.max([r[k] for r in every])) if every else float("nan")}
             for k in ("time_s", "time_sim_s", "time_identify_s", "time_diagnose_s")}
    return {"l50": l50, "confusion": conf, "confusion_columns": cols, "attribution_by_offset": att,
            "attribution": att["+6"]["attribution"], "recall": recall, "false_positives": fp,
            "null_false_positive_rate": fp["null"]["false_positive_rate"],
            "perturbed_false_positive_rate": fp["perturbed_null"]["false_positive_rate"],
            "median_heldout_reduction_true_findings_pct": _median(red_ho),
            "median_model_error_reduction_true_findings_pct": _median(red_me),
            "median_model_error_reduction_true_findings_plus6_pct": _median(red_me6),
            "median_model_error_reduction_any_finding_pct": _median(red_any),
            "identification": identification, "case_time": times, "cases_run": len(res),
            "interval_coverage": coverage_summary(every),
            "sweep_cases_run": len(sweep),
            "errors": [{"kind": r["kind"], "stage": r["stage"], "effect": r["effect"], "seed": r["seed"], "error": r["error"]}
                       for r in list(res) + list(sweep) if "error" in r]}


def bars(out) -> dict:
    """Issue 11's bars on the independent stages, each with the measured figure and whether it is met."""
    fp = out["false_positives"]
    n_null = fp["null"]["runs"]
    a6 = out["attribution_by_offset"]["+6"]
    idv, idm = out["identification"]["nulls"]["virgin"], out["identification"]["nulls"]["mid_history"]
    cov = out.get("interval_coverage") or {"intervals": 0, "coverage": float("nan"), "findings": 0}
    b = {
        "null false positives <= 5 % (>= 60 nulls)": (out["null_false_positive_rate"] <= 0.05 and n_null >= 60,
                                                      f"{100 * out['null_false_positive_rate']:.1f} % of {n_null}"),
        "perturbed-null false positives <= 10 %": (out["perturbed_false_positive_rate"] <= 0.10,
                                                   f"{100 * out['perturbed_false_positive_rate']:.1f} % of "
                                                   f"{fp['perturbed_null']['runs']}"),
        "attribution >= 80 % at L50 + 6 dB": (a6["attribution"] >= 0.8,
                                              f"{100 * a6['attribution']:.1f} % of {a6['detected']} detected ({a6['runs']} runs)"),
        "accepted intervals hold the truth in >= 90 % of true findings": (
            cov["intervals"] > 0 and cov["coverage"] >= 0.9,
            f"{100 * cov['coverage']:.1f} % of {cov['intervals']} intervals ({cov['findings']} findings; delay, drift slope "
            "and time constant, gain-drift rate, resonance frequency and damping)" if cov["intervals"] else
            "no scored interval"),
        "identification <= 1 % of the span, virgin (max over nulls)": (idv["max_pct"] <= IDENT_BAR_PCT,
                                                                       f"median {idv['median_pct']:.2f} %, max {idv['max_pct']:.2f} %"),
        "identification <= 1 % of the span, mid-history (max over nulls)": (idm["max_pct"] <= IDENT_BAR_PCT,
                                                                            f"median {idm['median_pct']:.2f} %, max "
                                                                            f"{idm['max_pct']:.2f} %"),
    }
    return {k: {"met": bool(v[0]), "measured": v[1]} for k, v in b.items()}


def public_case(r: dict) -> dict:
    """A case as diagnose.json lists it: the issue's keys first, then the rest."""
    keep = {k: v for k, v in r.items() if k not in ("traceback", "truth")}
    head = {k: keep.pop(k, None) for k in ("kind", "stage", "effect_true", "level_db", "found", "ambiguous", "score")}
    return {**head, **keep}


def format_summary(out) -> str:
    L = []
    cols = out["confusion_columns"]
    L.append("\nConfusion matrix (tests at L50 and L50+6 dB, and the nulls; rows true, columns reported top finding):\n")
    L.append("| true \\ reported | " + " | ".join(c[:8] for c in cols) + " |")
    L.append("|---|" + "---|" * len(cols))
    for row, v in out["confusion"].items():
        L.append(f"| {row} | " + " | ".join(str(v[c]) for c in cols) + " |")
    L.append("\nAttribution among detections (1 right, 0.5 an ambiguity group holding the truth):")
    for k, v in out["attribution_by_offset"].items():
        L.append(f"  L50 {k} dB: {v['attribution']:.3f} ({v['detected']} detected of {v['runs']})")
    L.append("\nPer effect: L50 (dB re the effect's 0 dB size; detection = the truth named) and recall (a finding 1,"
             " in a group 0.5):")
    for e, v in out["recall"].items():
        tag = "" if v["in_catalog"] else "  (not in the catalog)"
        L.append(f"  {e:26s} L50 {v['l50_db']:+6.1f} dB{'' if v['l50_reached'] else ' (not reached)'}  recall L50 "
                 f"{v['recall_l50']:.2f}  +6 dB {v['recall_plus6']:.2f}  any finding +6 dB {v['any_finding_plus6']:.2f}{tag}")
    for k, v in out["false_positives"].items():
        L.append(f"{k}: false-positive rate {v['false_positive_rate']:.3f} ({v['runs']} runs; named {v['named'] or 'nothing'};"
                 f" verdict mismatch {v['verdict_mismatch_rate']:.2f}, parameter_error {v['parameter_error_rate']:.2f}; "
                 f"median held-out RMSE change {v['median_heldout_change_pct']:+.1f} %, model error "
                 f"{v['median_model_error_change_pct']:+.1f} %; augmented worse {v['augmented_worse_rate']:.2f})")
        L.append("    by stage: " + ", ".join(f"{s} {x:.2f}" for s, x in v["by_stage"].items()))
    L.append(f"median held-out model-error reduction (against the noise-free truth) on true findings: "
             f"{out['median_model_error_reduction_true_findings_pct']:.1f} % (at +6 dB "
             f"{out['median_model_error_reduction_true_findings_plus6_pct']:.1f} %; any finding "
             f"{out['median_model_error_reduction_any_finding_pct']:.1f} %; held-out RMSE "
             f"{out['median_heldout_reduction_true_findings_pct']:.1f} %)")
    cov = out.get("interval_coverage")
    if cov:
        L.append(f"interval coverage (95 % intervals holding the truth, true findings of tests and sweep): "
                 + (f"{100 * cov['coverage']:.1f} % of {cov['intervals']}" if cov["intervals"] else "none scored")
                 + "".join(f"; {k} {100 * v['coverage']:.0f} % of {v['intervals']}" for k, v in cov["by_parameter"].items()))
    idn = out["identification"]
    L.append(f"\nIdentification (piezo-identify --structure {STRUCTURE} on calibration(), predicting the '{DIAGNOSIS_KIND}' "
             f"excitation; RMSE as % of the span, bar {idn['bar_pct']:g} %):")
    for grp in ("nulls", "all_cases"):
        for start, v in idn[grp].items():
            if v["runs"]:
                L.append(f"  {grp:9s} {start:11s} median {v['median_pct']:.2f} %  max {v['max_pct']:.2f} %  within bar "
                         f"{v['within_bar']:.2f}  (model error median {v['model_error_median_pct']:.2f} %, max "
                         f"{v['model_error_max_pct']:.2f} %; {v['runs']} runs)")
    for s, v in idn["by_stage_nulls"].items():
        L.append(f"    null {s:18s} median {v['median_pct']:.2f} %  max {v['max_pct']:.2f} %")
    L.append("\nBars:")
    for k, v in out["bars"].items():
        L.append(f"  {'met ' if v['met'] else 'NOT '} {k}: {v['measured']}")
    t = out["case_time"]
    L.append(f"\nper case: median {t['time_s']['median_s']:.1f} s (simulation {t['time_sim_s']['median_s']:.1f} s, "
             f"identification {t['time_identify_s']['median_s']:.1f} s, diagnosis {t['time_diagnose_s']['median_s']:.1f} s; "
             f"mean {t['time_s']['mean_s']:.1f} s, max {t['time_s']['max_s']:.1f} s); {out['cases_run']} cases "
             f"({out['sweep_cases_run']} sweep); {len(out['errors'])} failed; wall {out.get('wall_s', 0):.0f} s"
             + (f" at {out['commit']}" if out.get("commit") else ""))
    for e in out["errors"][:5]:
        L.append(f"  failed: {e['kind']} {e['stage']} {e['effect']} seed {e['seed']}: {e['error']}")
    return "\n".join(L)


def write_outputs(d, out: dict, text: str) -> None:
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    (d / "diagnose.json").write_text(json.dumps(_clean(out), indent=1))
    (d / "diagnose.md").write_text(text + "\n")


def main(a) -> int:
    global CALIBRATION
    t_all = time.perf_counter()
    grid = dict(QUICK if a.quick else DEFAULT)
    CALIBRATION = getattr(a, "calibration", None) or "with-effect"
    if getattr(a, "sweep_db", None):
        grid["sweep_db"] = [float(x) for x in a.sweep_db.split(",")]
    effects = a.effects.split(",") if a.effects else list(ind.EFFECTS)
    stages = a.stages.split(",") if getattr(a, "stages", None) else list(ind.STAGES)
    n_sweep = a.sweep_seeds or grid["sweep_seeds"]
    n_test = a.test_seeds or grid["test_seeds"]
    n_null = a.null_seeds or grid["null_seeds"]
    n_pert = max(1, int(round(grid["perturbed_per_null"] * n_null))) if grid["perturbed_per_null"] > 0 else 0
    levels = grid["sweep_db"]
    jobs = a.jobs
    print(f"piezo-bench diagnose --truth independent: {len(effects)} effects on {len(stages)} stages "
          f"({', '.join(stages)}); identify ({STRUCTURE}) on calibration(), diagnose '{DIAGNOSIS_KIND}' at "
          f"{ind.FS_DEFAULT:g} Hz; sweep {levels} dB x {n_sweep} seeds, tests at L50 "
          f"{'/'.join(f'{o:+g}' for o in grid['test_offsets_db'])} dB x {n_test}, "
          f"{n_null} nulls + {n_pert} perturbed; calibration {CALIBRATION}; {jobs} process(es)", flush=True)
    res_sweep = pool_map(sweep_cases(effects, stages, levels, n_sweep), jobs, run_case)
    if grid["refine_seeds"] and len(levels) > 1:
        res_sweep += pool_map(refine_cases(res_sweep, effects, stages, min(n_sweep, grid["refine_seeds"]),
                                            levels[1] - levels[0]), jobs, run_case)
    l50 = l50_of(res_sweep, effects)
    for e in effects:
        v = l50[e]
        print(f"  sweep {e:26s} named " + " ".join(f"{float(db):+.0f}:{x:.2f}" for db, x in v["rates"].items())
              + f"  -> L50 {v['l50_db']:+.1f} dB{'' if v['reached'] else ' (not reached)'}", flush=True)
    cases = evaluation_cases(effects, stages, l50, n_test, grid["test_offsets_db"]) + null_cases(stages, n_null, n_pert)
    res = pool_map(cases, jobs, run_case)
    # the figures are over the tests and the nulls; the sweep's cases feed L50, the case times and the failures
    out = {"truth": "independent", **summarise(res, l50, effects, sweep=res_sweep)}
    out["bars"] = bars(out)
    out["wall_s"] = time.perf_counter() - t_all
    out["commit"] = commit_hash()
    out["config"] = {"fs_hz": ind.FS_DEFAULT, "structure": STRUCTURE, "diagnosis_excitation": DIAGNOSIS_KIND,
                     "stages": stages, "effects": effects, "sweep_db": levels, "sweep_seeds": n_sweep,
                     "test_seeds": n_test, "test_offsets_db": list(grid["test_offsets_db"]), "null_seeds": n_null,
                     "calibration": CALIBRATION,
                     "perturbed_seeds": n_pert, "refine_seeds": grid["refine_seeds"], "quick": bool(a.quick),
                     "jobs": jobs,
                     "detection": "the truth named (a finding or in an ambiguity group)",
                     "catalog_names": {e: catalog_name(e) for e in effects}}
    out["cases"] = [public_case(r) for r in res]
    out["sweep_cases"] = [public_case(r) for r in res_sweep]
    text = format_summary(out)
    print(text)
    if a.out:
        write_outputs(a.out, out, text)
        print(f"wrote {a.out}/diagnose.json and diagnose.md")
    return 0
