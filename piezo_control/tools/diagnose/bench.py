"""piezo-bench diagnose: the proof on concealed effects.

Recordings come from a richer simulated stage (the nominal seed-000 model plus effect blocks, 4 nm
white sensor noise), 2 s at 10 kHz: the first second excitation A (fitted), the second excitation B
(held out) -- fit on one excitation, test on another.  The nominal model lacks the effect.

1. Size sweep: each effect's size on a dB grid (20 log10 of its size parameter relative to a
   reference), a few seeds each; the 50 % detection point L50 (detection = any effect reported) is
   interpolated on the grid.
2. Test at L50 - 6, L50 and L50 + 6 dB (other seeds): confusion matrix (true effect x reported effect,
   with ``ambiguous`` and ``none``), attribution among detections (an ambiguous group holding the truth
   counts half), per-effect recall (truth among the findings, at L50 and L50 + 6 dB).
3. Nulls: the nominal itself (null) and the nominal with +-5-10 % errors in gain, hysteresis width and
   cubic coefficient (perturbed null): false-positive rate = any effect reported.
4. Masked variants: a delay under a wider hysteresis (phase lag of the loop), creep under periodic
   excitation only, drift mixed with creep; and two-effect records (all at L50 + 12 dB).
5. Held-out RMSE: nominal vs the augmented model, median reduction on true findings, median change on
   nulls.  Run time of one 10 s record at 25 kHz.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from piezo_control.core.blocks.effects import EFFECT_NAMES
from piezo_control.core.metrics import rmse
from piezo_control.core.modelfile import load_model
from piezo_control.tools.diagnose import bench_independent
from piezo_control.tools.diagnose.bench_common import (attribution_score, commit_hash, l50_from_sweep, lag_unseparable,
                                                         pool_map)
from piezo_control.tools.diagnose.chain import Chain
# imported with this module, so before the worker pools fork: every record of a run uses the same code
from piezo_control.tools.diagnose.engine import Options, diagnose
from piezo_control.tools.diagnose.report import _clean
from piezo_control.tools.diagnose.synth import record, two_part

FS = 10000.0
DURATION = 2.0
NOISE = 0.004
VDOT_REF = None


def _nominal(fs=FS):
    m = load_model("model_seed000_nominal.yaml")
    m["sample_rate_hz"] = float(fs)
    return m


def effect_spec(name: str, s: float, fs: float = FS) -> list:
    """The truth's effect block(s) at size s (s = 1 the reference; the size parameter scales with s)."""
    if name == "amplifier_dynamics":
        return [{"type": "amplifier_dynamics", "natural_freq_hz": 4000.0 / s, "damping": 0.7}]
    if name == "time_delay":
        return [{"type": "time_delay", "delay_s": min(0.05, 1.0 / fs * s)}]
    if name == "sensor_lowpass":
        return [{"type": "sensor_lowpass", "cutoff_hz": 3000.0 / s, "order": 1}]
    if name == "creep":
        return [{"type": "creep", "gains": [0.003 * s, 0.003 * s], "time_constants_s": [0.02, 0.25]}]
    if name == "thermal_drift":
        return [{"type": "thermal_drift", "slope_um_per_s": 0.01 * s, "warmup_um": 0.0, "warmup_time_constant_s": 60.0}]
    if name == "rate_dependent_hysteresis":
        return [{"type": "rate_dependent_hysteresis", "weight": 0.5, "rate_coeff_s": min(0.05, 5e-5 * s), "threshold_um": 0.0}]
    if name == "asymmetric_saturation":
        return [{"type": "asymmetric_saturation", "upper_um": 23.4 - 7.0 * min(s, 1.5), "lower_um": -10.0, "knee_um": 0.5}]
    if name == "electrostriction":
        return [{"type": "electrostriction", "coeff_per_um": min(0.05, 2e-4 * s)}]
    if name == "resonance":
        return [{"type": "resonance", "freq_hz": 900.0, "damping": 0.03, "gain": min(1.0, 0.01 * s)}]
    if name == "gain_drift":
        # the stroke per volt growing by 1 % over the 2 s record at s = 1 (a warming stack)
        return [{"type": "gain_drift", "rate_per_s": min(0.1, 0.005 * s)}]
    if name == "slew_rate_limit":
        vdot = 132.0 * fs            # the fastest the excitations' steps drive the stack voltage (V/s, measured)
        return [{"type": "slew_rate_limit", "max_rate_v_per_s": vdot / (1.0 + s)}]
    raise ValueError(name)


def _size(db):
    return 10.0 ** (db / 20.0)


def run_case(case: dict) -> dict:
    """One record: build it, diagnose it, score it."""
    fs = case.get("fs", FS)
    dur = case.get("duration", DURATION)
    m = _nominal(fs)
    kinds = tuple(case.get("kinds", ("A", "B")))
    u = two_part(fs, dur, case["seed"], kinds)
    effects = []
    for name, db in case["truth"]:
        effects += effect_spec(name, _size(db), fs)
    rec = record(m, effects, u, fs, NOISE, seed=case["seed"] + 7919, perturb=case.get("perturb"))
    t0 = time.perf_counter()
    rep, aug, dg = diagnose(rec, m, Options())
    dt = time.perf_counter() - t0
    # the model error on held-out data, against the noise-free truth (known here, never in a recording):
    # the part of the mismatch the noise does not hide, before (nominal) and after (augmented, as written)
    d_true = Chain(m, fs).simulate(u, case.get("perturb"), effects)
    ho = dg.ho_idx
    d_after = dg.arrays.get("d_final", dg.arrays["d_nom"])
    err_nom = rmse(d_true[ho], dg.arrays["d_nom"][ho])
    err_after = rmse(d_true[ho], d_after[ho])
    found = [f["effect"] for f in rep["findings"]]
    top = rep["findings"][0] if rep["findings"] else None
    amb = [top["effect"]] + top["ambiguous_with"] if (top and top["ambiguous_with"]) else []
    ho_nom = rep["mismatch"]["nominal_rmse_heldout_um"]
    ho_after = rep.get("final", {}).get("heldout_rmse_um", ho_nom)
    return {**case, "found": found, "top": top["effect"] if top else None, "ambiguous": amb,
            "lag_unseparable": lag_unseparable(top),
            "ambiguous_all": rep["ambiguous"], "verdict": rep["verdict"],
            "parameter_error": bool(rep["parameter_error"].get("detected")), "time_s": dt,
            "heldout_nominal_um": ho_nom, "heldout_after_um": ho_after,
            "model_error_nominal_um": err_nom, "model_error_after_um": err_after,
            "p_global": rep["mismatch"]["global_test"]["p_value"]}


def timing_25k(seconds=10.0) -> dict:
    fs = 25000.0
    m = _nominal(fs)
    u = two_part(fs, seconds, 3)
    out = {}
    for label, eff in (("creep", effect_spec("creep", 2.0, fs)), ("null", [])):
        rec = record(m, eff, u, fs, NOISE, seed=11)
        t0 = time.perf_counter()
        rep, _, _ = diagnose(rec, m, Options())
        out[label] = {"time_s": time.perf_counter() - t0, "found": [f["effect"] for f in rep["findings"]]}
    return out


def main(a) -> int:
    if getattr(a, "truth", "catalog") == "independent":
        return bench_independent.main(a)
    t_all = time.perf_counter()
    quick = a.quick
    # the bench's nominal has an mpi: the catalog's hysteresis is for nominals that lack one (test_diagnose)
    effects = [e for e in (a.effects.split(",") if a.effects else EFFECT_NAMES) if a.effects or e != "hysteresis"]
    sweep_db = [float(x) for x in np.arange(-60.0, 12.1, 6.0 if not quick else 12.0)]
    n_sweep = a.sweep_seeds or (4 if not quick else 2)
    n_test = a.test_seeds or (8 if not quick else 3)
    n_null = a.null_seeds or (40 if not quick else 10)
    jobs = a.jobs
    print(f"piezo-bench diagnose: {len(effects)} effects, records {DURATION:g} s at {FS:g} Hz (fit on excitation A, "
          f"test on B), noise {NOISE * 1e3:g} nm; sweep {sweep_db} dB x {n_sweep} seeds, tests x {n_test}, nulls x {n_null}; "
          f"{jobs} process(es)", flush=True)
    # 1. sweep: a coarse grid, then the midpoint of the bracket where detection crosses 50 %
    cases = [{"kind": "sweep", "effect": e, "db": db, "truth": [(e, db)], "seed": 100 + s}
             for e in effects for db in sweep_db for s in range(n_sweep)]
    res_sweep = pool_map(cases, jobs, run_case)
    step = sweep_db[1] - sweep_db[0]

    def rates_of(e):
        lv = sorted({r["db"] for r in res_sweep if r["effect"] == e})
        return lv, [float(np.mean([bool(r["found"]) for r in res_sweep if r["effect"] == e and r["db"] == db])) for db in lv]

    # an effect detected at half the seeds or more at the grid's lowest size: extend the grid downwards
    for _ in range(4):
        lower = []
        for e in effects:
            lv, rt = rates_of(e)
            if rt[0] >= 0.5 and lv[0] > -120.0:
                lower += [{"kind": "sweep", "effect": e, "db": lv[0] - step, "truth": [(e, lv[0] - step)], "seed": 100 + s}
                          for s in range(n_sweep)]
        if not lower:
            break
        res_sweep += pool_map(lower, jobs, run_case)
    refine = []
    for e in effects:
        lv, rt = rates_of(e)
        env = np.maximum.accumulate(rt)
        if env[0] < 0.5 <= env[-1]:
            i = int(np.argmax(env >= 0.5))
            for db in (lv[i - 1] + step / 3, lv[i - 1] + 2 * step / 3):
                refine += [{"kind": "sweep", "effect": e, "db": round(db, 2), "truth": [(e, round(db, 2))], "seed": 200 + s}
                           for s in range(n_sweep)]
    res_sweep += pool_map(refine, jobs, run_case)
    l50 = {}
    for e in effects:
        lv, rt = rates_of(e)
        l50[e] = {"l50_db": l50_from_sweep(lv, rt), "rates": dict(zip(map(str, lv), rt))}
        print(f"  sweep {e:26s} detection " + " ".join(f"{db:+.0f}:{x:.2f}" for db, x in zip(lv, rt))
              + f"  -> L50 {l50[e]['l50_db']:+.1f} dB", flush=True)
    # 2. tests, nulls, masked, pairs
    cases = []
    for e in effects:
        for off in (-6.0, 0.0, 6.0):
            for s in range(n_test):
                cases.append({"kind": "test", "effect": e, "offset_db": off, "truth": [(e, l50[e]["l50_db"] + off)],
                              "seed": 1000 + s})
    rng = np.random.default_rng(5)
    for s in range(n_null):
        cases.append({"kind": "null", "effect": "null", "truth": [], "seed": 5000 + s})
        sg = rng.choice([-1, 1], 3)
        mag = rng.uniform(0.05, 0.10, 3)
        cases.append({"kind": "perturbed_null", "effect": "perturbed_null", "truth": [], "seed": 6000 + s,
                      "perturb": [float(1 + a_ * b_) for a_, b_ in zip(sg, mag)]})
    n_mask = max(2, n_test // 2)
    L = lambda e: l50.get(e, {"l50_db": 0.0})["l50_db"] + 12.0      # masked variants and pairs at L50 + 12 dB
    for s in range(n_mask):
        if "time_delay" in effects:
            cases.append({"kind": "masked", "effect": "delay_under_hysteresis", "truth": [("time_delay", L("time_delay"))],
                          "perturb": [1.0, 1.08, 1.0], "seed": 7000 + s})
        if "creep" in effects:
            cases.append({"kind": "masked", "effect": "creep_periodic", "truth": [("creep", L("creep"))],
                          "kinds": ["P", "P"], "seed": 7100 + s})
        if "creep" in effects and "thermal_drift" in effects:
            cases.append({"kind": "masked", "effect": "drift_with_creep",
                          "truth": [("thermal_drift", L("thermal_drift")), ("creep", L("creep"))], "seed": 7200 + s})
    pairs = [("creep", "time_delay"), ("resonance", "thermal_drift"), ("electrostriction", "sensor_lowpass"),
             ("slew_rate_limit", "creep"), ("asymmetric_saturation", "time_delay")]
    for s in range(n_mask):
        for p in pairs:
            if all(x in effects for x in p):
                cases.append({"kind": "pair", "effect": "+".join(p), "truth": [(x, L(x)) for x in p], "seed": 8000 + s})
    res = pool_map(cases, jobs, run_case)
    out = summarise(res, l50, effects)
    if not a.no_timing:
        out["timing_25k_10s"] = timing_25k(10.0)
    out["bars"] = bars(out)
    out["total_s"] = time.perf_counter() - t_all
    out["config"] = {"fs_hz": FS, "duration_s": DURATION, "noise_um": NOISE, "sweep_db": sweep_db, "sweep_seeds": n_sweep,
                     "test_seeds": n_test, "null_seeds": n_null, "quick": quick}
    text = format_summary(out, effects)
    print(text)
    if a.out:
        d = Path(a.out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "bench_diagnose.json").write_text(json.dumps(_clean({**out, "runs": res, "sweep_runs": res_sweep}), indent=1))
        (d / "bench_diagnose.md").write_text(text)
        (d / "diagnose.json").write_text(json.dumps(_clean(catalog_json(out, res, res_sweep)), indent=1))
        print(f"wrote {d}/bench_diagnose.json, bench_diagnose.md and diagnose.json")
    return 0


def _case_json(r: dict) -> dict:
    """One record in diagnose.json's common form (the keys both truths write first)."""
    truth = r["truth"]
    if not truth:
        score = 0.0 if r["found"] else 1.0          # a null: 1 when nothing is reported
    else:
        score = attribution_score(r)
    head = {"kind": r["kind"], "effect_true": "+".join(n for n, _ in truth) if truth else None,
            "level_db": float(truth[0][1]) if len(truth) == 1 else None, "found": r["found"],
            "ambiguous": r["ambiguous"], "score": score}
    return {**head, **{k: v for k, v in r.items() if k not in head}}


def catalog_json(out: dict, res, res_sweep) -> dict:
    """diagnose.json for --truth catalog: the keys --truth independent writes, then the whole summary."""
    fp = out["false_positives"]
    head = {"truth": "catalog", "cases": [_case_json(r) for r in res],
            "null_false_positive_rate": fp.get("null", {}).get("false_positive_rate"),
            "perturbed_false_positive_rate": fp.get("perturbed_null", {}).get("false_positive_rate"),
            "attribution": out["attribution"]["6.0"]["attribution"], "wall_s": out.get("total_s"), "commit": commit_hash()}
    rest = {("cases_run" if k == "cases" else "attribution_by_offset" if k == "attribution" else k): v
            for k, v in out.items()}
    return {**head, **rest, "sweep_cases": [_case_json(r) for r in res_sweep]}


def summarise(res, l50, effects) -> dict:
    cols = list(effects) + ["ambiguous", "none"]
    rows = list(effects) + ["null", "perturbed_null"]
    conf = {r: {c: 0 for c in cols} for r in rows}
    for r in res:
        if r["kind"] not in ("test", "null", "perturbed_null"):
            continue
        row = r["effect"]
        c = "none" if not r["found"] else ("ambiguous" if r["ambiguous"] else r["top"])
        conf[row][c] += 1
    att = {}
    for off in (-6.0, 0.0, 6.0):
        sc = [attribution_score(r) for r in res if r["kind"] == "test" and r["offset_db"] == off]
        det = [x for x in sc if x is not None]
        att[str(off)] = {"attribution": float(np.mean(det)) if det else float("nan"), "detected": len(det), "runs": len(sc)}
    sc = [attribution_score(r) for r in res if r["kind"] == "test" and r["offset_db"] >= 0]
    det = [x for x in sc if x is not None]
    att["at_and_above_l50"] = {"attribution": float(np.mean(det)) if det else float("nan"), "detected": len(det), "runs": len(sc)}
    recall = {}

    def named(r, e):
        """1 if e is a finding on its own, 0.5 if it is in an ambiguous group (as the attribution counts it)."""
        for g in r["ambiguous_all"]:
            if e in g:
                return 0.5
        return 1.0 if e in r["found"] else 0.0

    def mean(x):
        return float(np.mean(x)) if len(x) else float("nan")
    for e in effects:
        rr = [r for r in res if r["kind"] == "test" and r["effect"] == e]
        hi = [r for r in rr if r["offset_db"] >= 0]
        recall[e] = {"recall_at_and_above_l50": mean([named(r, e) for r in hi]),
                     "recall_plus6": mean([named(r, e) for r in rr if r["offset_db"] == 6.0]),
                     "recall_all_levels": mean([named(r, e) for r in rr]),
                     "named_any_at_and_above_l50": mean([named(r, e) > 0 for r in hi]),
                     "l50_db": l50[e]["l50_db"]}
    fp = {}
    for k in ("null", "perturbed_null"):
        rr = [r for r in res if r["kind"] == k]
        fp[k] = {"false_positive_rate": float(np.mean([bool(r["found"]) for r in rr])) if rr else float("nan"), "runs": len(rr),
                 "verdict_mismatch_rate": float(np.mean([r["verdict"] == "mismatch" for r in rr])) if rr else float("nan"),
                 "parameter_error_rate": float(np.mean([r["parameter_error"] for r in rr])) if rr else float("nan"),
                 "median_heldout_change_pct": float(np.median([100 * (r["heldout_after_um"] / r["heldout_nominal_um"] - 1)
                                                              for r in rr])) if rr else float("nan")}
    tf = [r for r in res if r["kind"] == "test" and r["truth"] and r["truth"][0][0] in r["found"]]
    red = [100 * (1 - r["heldout_after_um"] / r["heldout_nominal_um"]) for r in tf if r["heldout_nominal_um"] > 0]
    red6 = [100 * (1 - r["heldout_after_um"] / r["heldout_nominal_um"]) for r in tf if r["offset_db"] == 6.0]

    def structured(x):
        return math.sqrt(max(x**2 - NOISE**2, 0.0))
    red_s = [100 * (1 - structured(r["heldout_after_um"]) / structured(r["heldout_nominal_um"])) for r in tf
             if structured(r["heldout_nominal_um"]) > 0]
    # the model error against the noise-free truth (the mismatch itself; at L50 it is at the noise by construction)
    red_me = [100 * (1 - r["model_error_after_um"] / r["model_error_nominal_um"]) for r in tf
              if r.get("model_error_nominal_um", 0) > 0]
    red_me_all = [100 * (1 - r["model_error_after_um"] / r["model_error_nominal_um"]) for r in res
                  if r["kind"] in ("test", "masked", "pair") and r["found"] and r.get("model_error_nominal_um", 0) > 0]
    redm = [100 * (1 - r["heldout_after_um"] / r["heldout_nominal_um"]) for r in res
            if r["kind"] in ("masked", "pair") and r["found"] and r["heldout_nominal_um"] > 0]
    masked = {}
    for r in res:
        if r["kind"] in ("masked", "pair"):
            m = masked.setdefault(r["effect"], {"runs": 0, "score": [], "found": []})
            m["runs"] += 1
            s = attribution_score(r)
            m["score"].append(0.0 if s is None else s)
            m["found"].append(r["found"])
    for m in masked.values():
        m["mean_score"] = float(np.mean(m["score"]))
    times = [r["time_s"] for r in res]
    out = {"l50": l50, "confusion": conf, "confusion_columns": cols, "attribution": att, "recall": recall,
            "false_positives": fp, "median_heldout_reduction_true_findings_pct": float(np.median(red)) if red else float("nan"),
            "median_heldout_reduction_true_findings_plus6_pct": float(np.median(red6)) if red6 else float("nan"),
            "median_structured_reduction_true_findings_pct": float(np.median(red_s)) if red_s else float("nan"),
            "median_heldout_reduction_masked_pairs_pct": float(np.median(redm)) if redm else float("nan"),
            "median_model_error_reduction_true_findings_pct": float(np.median(red_me)) if red_me else float("nan"),
            "median_model_error_reduction_any_finding_pct": float(np.median(red_me_all)) if red_me_all else float("nan"),
            "masked_and_pairs": masked, "median_case_time_s": float(np.median(times)), "cases": len(res)}
    return out


def bars(out) -> dict:
    """The issue's bars, each with the measured figure and whether it is met."""
    a = out["attribution"]
    fp = out["false_positives"]
    low = {e: v["recall_at_and_above_l50"] for e, v in out["recall"].items() if not v["recall_at_and_above_l50"] >= 0.6}
    red = out["median_model_error_reduction_true_findings_pct"]
    null_change = fp.get("null", {}).get("median_heldout_change_pct", float("nan"))
    b = {
        ">= 90 % attribution at and above L50": (a["at_and_above_l50"]["attribution"] >= 0.9,
                                                 f"{100 * a['at_and_above_l50']['attribution']:.1f} % of {a['at_and_above_l50']['detected']}"),
        ">= 70 % attribution at L50-6 dB": (a["-6.0"]["attribution"] >= 0.7,
                                            f"{100 * a['-6.0']['attribution']:.1f} % of {a['-6.0']['detected']} detected"),
        "null false positives <= 5 %": (fp.get("null", {}).get("false_positive_rate", 1) <= 0.05,
                                        f"{100 * fp.get('null', {}).get('false_positive_rate', float('nan')):.1f} %"),
        "perturbed-null false positives <= 10 %": (fp.get("perturbed_null", {}).get("false_positive_rate", 1) <= 0.10,
                                                   f"{100 * fp.get('perturbed_null', {}).get('false_positive_rate', float('nan')):.1f} %"),
        "no effect with recall < 60 %": (not low, "below: " + (", ".join(f"{e} {v:.2f}" for e, v in low.items()) or "none")),
        "median held-out reduction >= 30 % on true findings": (red >= 30, f"{red:.1f} % of the model error "
                                                                f"(total RMSE {out['median_heldout_reduction_true_findings_pct']:.1f} %)"),
        "nulls no worse than +1 %": (null_change <= 1.0, f"{null_change:+.2f} %"),
    }
    if "timing_25k_10s" in out:
        t = out["timing_25k_10s"]["creep"]["time_s"]
        b["<= 10 s for 10 s at 25 kHz (issue 11)"] = (t <= 10.0, f"{t:.1f} s")
    return {k: {"met": bool(v[0]), "measured": v[1]} for k, v in b.items()}


def format_summary(out, effects) -> str:
    L = []
    cols = out["confusion_columns"]
    short = {e: e[:8] for e in cols}
    L.append("\nConfusion matrix (tests at L50-6, L50, L50+6 dB; rows true, columns reported top finding):\n")
    L.append("| true \\ reported | " + " | ".join(short[c] for c in cols) + " |")
    L.append("|---|" + "---|" * len(cols))
    for r, row in out["confusion"].items():
        L.append(f"| {r} | " + " | ".join(str(row[c]) for c in cols) + " |")
    L.append("\nAttribution among detections (ambiguous holding the truth = 0.5):")
    for k, v in out["attribution"].items():
        L.append(f"  {k:>18s}: {v['attribution']:.3f} ({v['detected']} detected of {v['runs']})")
    L.append("\nPer effect: L50 (dB re reference size) and recall (the truth a finding = 1, in an ambiguous group = 0.5;"
             " 'named' = either):")
    for e, v in out["recall"].items():
        L.append(f"  {e:26s} L50 {v['l50_db']:+6.1f} dB  recall >=L50 {v['recall_at_and_above_l50']:.2f}  "
                 f"+6 dB {v['recall_plus6']:.2f}  all {v['recall_all_levels']:.2f}  named >=L50 "
                 f"{v['named_any_at_and_above_l50']:.2f}")
    for k, v in out["false_positives"].items():
        L.append(f"{k}: false-positive rate {v['false_positive_rate']:.3f} ({v['runs']} runs; verdict mismatch "
                 f"{v['verdict_mismatch_rate']:.2f}, parameter_error {v['parameter_error_rate']:.2f}; median held-out RMSE change "
                 f"{v['median_heldout_change_pct']:+.2f} %)")
    L.append(f"median held-out RMSE reduction on true findings: {out['median_heldout_reduction_true_findings_pct']:.1f} % "
             f"(at L50+6 dB {out['median_heldout_reduction_true_findings_plus6_pct']:.1f} %; of the part above the noise "
             f"{out['median_structured_reduction_true_findings_pct']:.1f} %; masked/pairs at L50+12 dB "
             f"{out['median_heldout_reduction_masked_pairs_pct']:.1f} %)")
    L.append(f"median held-out model-error reduction (against the noise-free truth) on true findings: "
             f"{out['median_model_error_reduction_true_findings_pct']:.1f} % (every record with a finding, masked and "
             f"pairs included: {out['median_model_error_reduction_any_finding_pct']:.1f} %)")
    L.append("\nBars:")
    for k, v in out["bars"].items():
        L.append(f"  {'met ' if v['met'] else 'NOT '} {k}: {v['measured']}")
    L.append("masked variants and two-effect records (mean score):")
    for k, v in out["masked_and_pairs"].items():
        L.append(f"  {k:28s} {v['mean_score']:.2f} over {v['runs']} runs; found {v['found'][:3]}")
    if "timing_25k_10s" in out:
        for k, v in out["timing_25k_10s"].items():
            L.append(f"10 s record at 25 kHz ({k}): {v['time_s']:.1f} s, found {v['found']}")
    L.append(f"median time per 2 s / 10 kHz record {out['median_case_time_s']:.2f} s; {out['cases']} test records; "
             f"total {out.get('total_s', 0):.0f} s")
    return "\n".join(L)


def add_arguments(ap: argparse.ArgumentParser):
    ap.add_argument("--truth", choices=("catalog", "independent"), default="catalog",
                    help="catalog: records from the engine's own blocks (default); independent: the stages of "
                         "tools/independent.py, identified with piezo-identify first")
    ap.add_argument("--quick", action="store_true", help="a reduced grid (~ minutes)")
    ap.add_argument("--out", metavar="DIR", help="write diagnose.json here (catalog: also bench_diagnose.json / .md; "
                                                 "independent: diagnose.md)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--effects", metavar="A,B", help="only these effects (catalog names, or the independent module's)")
    ap.add_argument("--stages", metavar="A,B", help="--truth independent: only these stages (default all)")
    ap.add_argument("--sweep-seeds", type=int)
    ap.add_argument("--test-seeds", type=int)
    ap.add_argument("--null-seeds", type=int, help="nulls (catalog: of each kind; independent: in all, rotated over the "
                                                   "stages, and half as many perturbed)")
    ap.add_argument("--no-timing", action="store_true", help="skip the 10 s / 25 kHz timing run")
    ap.add_argument("--calibration", choices=("with-effect", "null"),
                    help="--truth independent: identify on the stage with its effect (default) or before it appeared")
    ap.add_argument("--sweep-db", metavar="L1,L2,..", help="--truth independent: the sweep's levels in dB")
    return ap


def cli(argv=None) -> int:
    ap = add_arguments(argparse.ArgumentParser(prog="piezo-bench diagnose"))
    return main(ap.parse_args(argv))


if __name__ == "__main__":
    sys.exit(cli())
