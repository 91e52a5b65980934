"""piezo-bench diagnose --truth independent (piezo_control/tools/diagnose/bench_independent.py).

The scoring and the aggregation on synthetic case dicts (no simulation); one real null and one perturbed
null on one stage through the command, checking diagnose.json's keys, types and labels; the command's
one-line errors.  What the diagnosis finds is not asserted (the engine is being changed): only the
structure and that the truth and the labels are right.
"""
from __future__ import annotations

import json
import math

import pytest

from piezo_control.ros import bench as ros_bench
from piezo_control.tools import independent as ind
from piezo_control.tools.diagnose import bench as catalog_bench
from piezo_control.tools.diagnose import bench_independent as bi


def _case(kind, effect=None, level=None, found=(), amb_with=(), stage="bw_tustin", offset=None, ident=0.5,
          ho=(0.2, 0.1), me=(0.15, 0.05)):
    """A case dict as run_case returns it, scored by score_case."""
    found = list(found)
    amb = [found[0]] + list(amb_with) if found and amb_with else []
    r = {"kind": kind, "stage": stage, "effect": effect or kind, "effect_independent": effect,
         "effect_true": bi.catalog_name(effect) if effect else None, "level_db": level, "seed": 1,
         "found": found, "top": found[0] if found else None, "ambiguous": amb, "ambiguous_all": [amb] if amb else [],
         "verdict": "mismatch" if found else "consistent", "parameter_error": False,
         "heldout_nominal_um": ho[0], "heldout_after_um": ho[1] if found else ho[0],
         "model_error_nominal_um": me[0], "model_error_after_um": me[1] if found else me[0],
         "ident_rmse_pct": ident, "ident_model_error_pct": ident * 0.9,
         "start": "mid_history" if stage in bi.MID_HISTORY else "virgin",
         "time_s": 10.0, "time_sim_s": 2.0, "time_identify_s": 1.0, "time_diagnose_s": 7.0}
    if offset is not None:
        r["offset_db"] = offset
    r.update(bi.score_case(r))
    return r


def test_names_scores_and_summary_on_synthetic_cases():
    assert bi.catalog_name("creep") == "creep"
    assert bi.catalog_name("gain_drift") == "gain_drift"          # scorable whether the catalog maps it or not
    assert set(bi.STRUCTURE.split("+")) == {"amplifier", "mpi"}
    # scores: right 1, an ambiguity group holding the truth 0.5, wrong 0, nothing found None; nulls 1 / 0
    right = _case("test", "creep", 3.0, ["creep"], offset=6.0)
    group = _case("test", "creep", 3.0, ["thermal_drift"], ["creep"], offset=6.0)
    wrong = _case("test", "creep", 3.0, ["resonance", "creep"], offset=6.0)
    missed = _case("test", "creep", -3.0, [], offset=0.0)
    gd = _case("test", "gain_drift", 0.0, ["gain_drift"], offset=6.0, stage="bw_prehistory", ident=1.5)
    assert (right["score"], group["score"], wrong["score"], missed["score"], gd["score"]) == (1.0, 0.5, 0.0, None, 1.0)
    assert (right["named"], group["named"], wrong["named"], missed["named"]) == (1.0, 0.5, 1.0, 0.0)
    assert right["truth"] == [("creep", 3.0)]
    nulls = [_case("null", found=["thermal_drift"] if k < 2 else [], stage=s, ident=0.4 + 0.1 * k)
             for k, s in enumerate(["bw_tustin", "duhem_foh", "bw_tustin", "bw_prehistory", "hammerstein_bw"])]
    assert [n["score"] for n in nulls] == [0.0, 0.0, 1.0, 1.0, 1.0] and nulls[0]["named"] is None
    pert = [_case("perturbed_null", found=[]), _case("perturbed_null", found=["electrostriction"])]
    failed = {**_case("test", "creep", 3.0, offset=6.0), "error": "diagnosis: OverflowError: x"}
    res = [right, group, wrong, missed, gd, failed] + nulls + pert
    l50 = {"creep": {"l50_db": -3.0, "rates": {}, "reached": True},
           "gain_drift": {"l50_db": -6.0, "rates": {}, "reached": False}}
    out = bi.summarise(res, l50, ["creep", "gain_drift"], sweep=[_case("sweep", "creep", 0.0, ["creep"])])
    assert out["null_false_positive_rate"] == pytest.approx(0.4)
    assert out["perturbed_false_positive_rate"] == pytest.approx(0.5)
    assert out["false_positives"]["null"]["named"] == {"thermal_drift": 2}
    assert out["false_positives"]["null"]["by_stage"]["bw_tustin"] == pytest.approx(0.5)
    # attribution at +6 dB over the detections: creep 1, 0.5, 0 and gain_drift 1
    assert out["attribution"] == pytest.approx(2.5 / 4)
    assert out["attribution_by_offset"]["+6"]["detected"] == 4 and out["attribution_by_offset"]["+0"]["runs"] == 1
    assert out["recall"]["creep"]["recall_plus6"] == pytest.approx(2.5 / 3)
    assert out["recall"]["creep"]["recall_l50"] == 0.0
    assert out["recall"]["gain_drift"]["l50_reached"] is False
    conf = out["confusion"]
    assert conf["creep"]["creep"] == 1 and conf["creep"]["ambiguous"] == 1 and conf["creep"]["resonance"] == 1
    assert conf["creep"]["none"] == 1 and conf["gain_drift"]["gain_drift"] == 1
    assert conf["null"]["thermal_drift"] == 2 and conf["null"]["none"] == 3 and conf["perturbed_null"]["electrostriction"] == 1
    assert "gain_drift" in out["confusion_columns"] and out["confusion_columns"][-2:] == ["ambiguous", "none"]
    idn = out["identification"]["nulls"]
    assert idn["virgin"]["runs"] == 4 and idn["mid_history"]["runs"] == 1
    assert idn["mid_history"]["median_pct"] == pytest.approx(0.7)
    assert idn["virgin"]["max_pct"] == pytest.approx(0.8)
    assert out["identification"]["all_cases"]["mid_history"]["max_pct"] == pytest.approx(1.5)
    assert out["median_model_error_reduction_true_findings_pct"] == pytest.approx(100 * (1 - 0.05 / 0.15))
    assert len(out["errors"]) == 1 and out["errors"][0]["error"].startswith("diagnosis:")
    assert out["cases_run"] == len(res) and out["sweep_cases_run"] == 1
    assert out["case_time"]["time_diagnose_s"]["median_s"] == 7.0
    out["bars"] = bi.bars(out)
    assert not out["bars"]["null false positives <= 5 % (>= 60 nulls)"]["met"]
    out["wall_s"] = 1.0
    text = bi.format_summary(out)
    assert "Confusion matrix" in text and "Bars:" in text and "mid_history" in text
    case = bi.public_case(group)
    assert list(case)[:7] == ["kind", "stage", "effect_true", "level_db", "found", "ambiguous", "score"]
    assert case["ambiguous"] == ["thermal_drift", "creep"] and "truth" not in case


def test_l50_grid_and_perturbation():
    sw = [_case("sweep", "creep", db, ["creep"] if db >= 0 else []) for db in (-24.0, -12.0, 0.0, 12.0) for _ in range(2)]
    sw += [_case("sweep", "resonance", db, []) for db in (-12.0, 0.0)]
    l50 = bi.l50_of(sw, ["creep", "resonance"])
    assert l50["creep"]["reached"] and -12.0 < l50["creep"]["l50_db"] <= 0.0
    assert not l50["resonance"]["reached"] and l50["resonance"]["l50_db"] == 0.0
    ref = bi.refine_cases(sw, ["creep", "resonance"], ["bw_tustin", "duhem_foh"], 2, 12.0)
    assert [c["level_db"] for c in ref] == [-6.0, -6.0] and {c["effect_true"] for c in ref} == {"creep"}
    stages = list(ind.STAGES)
    cases = bi.sweep_cases(["creep", "gain_drift"], stages, [-6.0, 6.0], 2)
    # every level of an effect sees the same stages; the truth is the catalog's name
    st = {(c["effect"], c["level_db"]): sorted(x["stage"] for x in cases if x["effect"] == c["effect"]
                                              and x["level_db"] == c["level_db"]) for c in cases}
    assert st[("creep", -6.0)] == st[("creep", 6.0)] and len(cases) == 8
    assert all(c["effect_true"] == c["effect"] and c["kind"] == "sweep" for c in cases)
    nulls = bi.null_cases(stages, 10, 5)
    assert [c["kind"] for c in nulls].count("null") == 10 and {c["stage"] for c in nulls[:10]} == set(stages)
    for c in nulls[10:]:
        for k in ("gain", "hysteresis"):
            assert 0.05 <= abs(c["perturb"][k] - 1.0) <= 0.10
    m = {"blocks": [{"type": "amplifier"}, {"type": "mpi", "thresholds": [0.0, 1.0, 2.0], "weights": [1.0, 0.5, 0.25],
                                             "poly": {1: 1.0, 3: -0.01}}]}
    p = bi.perturb_model(m, 1.07, 0.92)
    assert p["blocks"][1]["poly"] == {1: pytest.approx(1.07), 3: -0.01}
    assert p["blocks"][1]["weights"] == [1.0, pytest.approx(0.46), pytest.approx(0.23)]
    assert m["blocks"][1]["weights"] == [1.0, 0.5, 0.25]           # a copy


def test_catalog_case_json_has_the_common_keys():
    r = {"kind": "test", "effect": "creep", "offset_db": 6.0, "truth": [("creep", -23.0)], "seed": 1000,
         "found": ["creep"], "top": "creep", "ambiguous": [], "ambiguous_all": []}
    c = catalog_bench._case_json(r)
    assert (c["effect_true"], c["level_db"], c["score"]) == ("creep", -23.0, 1.0)
    n = catalog_bench._case_json({"kind": "null", "effect": "null", "truth": [], "seed": 5000, "found": ["creep"],
                                  "top": "creep", "ambiguous": [], "ambiguous_all": []})
    assert (n["effect_true"], n["level_db"], n["score"]) == (None, None, 0.0)
    out = {"false_positives": {"null": {"false_positive_rate": 0.0}, "perturbed_null": {"false_positive_rate": 0.25}},
           "attribution": {"6.0": {"attribution": 0.9}}, "total_s": 3.0, "cases": 2}
    d = catalog_bench.catalog_json(out, [r], [])
    assert list(d)[:6] == ["truth", "cases", "null_false_positive_rate", "perturbed_false_positive_rate", "attribution",
                           "wall_s"]
    assert d["truth"] == "catalog" and d["cases"][0]["effect_true"] == "creep" and d["cases_run"] == 2
    assert (d["null_false_positive_rate"], d["perturbed_false_positive_rate"], d["attribution"], d["wall_s"]) == \
        (0.0, 0.25, 0.9, 3.0)
    assert d["attribution_by_offset"] == out["attribution"] and d["sweep_cases"] == []


def test_one_real_null_through_the_command(tmp_path, monkeypatch, capsys):
    """bw_tustin: one null, identified on calibration() and diagnosed on the 1 s 'steps' excitation for real."""
    monkeypatch.setitem(bi.QUICK, "sweep_db", [])
    monkeypatch.setitem(bi.QUICK, "test_offsets_db", ())
    monkeypatch.setitem(bi.QUICK, "perturbed_per_null", 0.0)
    monkeypatch.setattr(bi, "DIAGNOSIS_KIND", "steps")         # short (the benchmark's 'mixed' is 3.5 s)
    out = tmp_path / "o"
    rc = ros_bench.main(["diagnose", "--truth", "independent", "--quick", "--effects", "creep", "--stages", "bw_tustin",
                         "--null-seeds", "1", "--jobs", "1", "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "Bars:" in printed and "wrote" in printed
    d = json.loads((out / "diagnose.json").read_text())
    assert (out / "diagnose.md").exists()
    assert d["truth"] == "independent"
    for k in ("null_false_positive_rate", "wall_s"):
        assert isinstance(d[k], float) and (0.0 <= d[k] <= 1.0 or k == "wall_s")
    # no perturbed null and no effect tested here: both undefined, written as null
    assert "perturbed_false_positive_rate" in d and d["perturbed_false_positive_rate"] is None
    assert "attribution" in d and d["attribution"] is None
    assert d["errors"] == [] and len(d["cases"]) == 1 and d["sweep_cases"] == []
    for c in d["cases"]:
        assert c["kind"] == "null" and c["stage"] == "bw_tustin" and c["effect_true"] is None and c["level_db"] is None
        assert isinstance(c["found"], list) and all(isinstance(x, str) for x in c["found"])
        assert isinstance(c["ambiguous"], list) and c["score"] == (0.0 if c["found"] else 1.0)
        assert c["start"] == "virgin" and 0.0 < c["ident_rmse_pct"] < 100.0 and c["span_um"] > 5.0
        for k in ("heldout_nominal_um", "heldout_after_um", "model_error_nominal_um", "model_error_after_um",
                  "time_identify_s", "time_diagnose_s"):
            assert isinstance(c[k], float) and c[k] >= 0.0 and math.isfinite(c[k])
    assert "perturb" not in d["cases"][0] and d["cases"][0]["effect"] == "null"
    assert d["false_positives"]["null"]["runs"] == 1 and d["identification"]["nulls"]["virgin"]["runs"] == 1
    assert d["config"]["catalog_names"] == {"creep": "creep"} and d["config"]["stages"] == ["bw_tustin"]


@pytest.mark.parametrize("args, says", [
    (["--truth", "independent", "--effects", "amplifier_dynamics"], "unknown independent-stage effect"),
    (["--truth", "independent", "--stages", "nope"], "unknown stage"),
    (["--truth", "independent", "--stages", "bw_tustin,"], "empty stage name"),
    (["--stages", "bw_tustin"], "--stages is for --truth independent"),
    (["--truth", "nope"], "invalid choice"),
    (["--truth", "independent", "--null-seeds", "0"], "--null-seeds must be >= 1"),
    (["--calibration", "null"], "--calibration is for --truth independent"),
    (["--truth", "independent", "--sweep-db", "6,-6"], "--sweep-db must be increasing"),
    (["--truth", "independent", "--sweep-db", "0,nan"], "--sweep-db must be increasing"),
])
def test_bad_arguments_are_one_line(args, says, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        ros_bench.main(["diagnose", *args, "--out", str(tmp_path / "o")])
    assert e.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("piezo-bench diagnose: error: ") and says in err[0]
    assert not (tmp_path / "o").exists()


def test_interval_coverage_against_the_independent_truth():
    fs = ind.FS_DEFAULT
    tp = bi.true_parameters("time_delay", 6.0, fs)
    assert tp == {"delay_s": pytest.approx(10 ** (6 / 20) / fs)}
    assert bi.true_parameters("thermal_drift", 0.0, fs) == {"slope_um_per_s": 0.01, "warmup_time_constant_s": 1.0}
    assert bi.true_parameters("gain_drift", 0.0, fs) == {"rate_per_s": pytest.approx(0.01 / 3.5)}
    assert bi.true_parameters("creep", 0.0, fs) == {}          # no catalog parameter of the same meaning
    d = tp["delay_s"]

    def case(lo, hi, effect="time_delay", found="time_delay"):
        r = _case("test", effect, 6.0, [found], offset=6.0)
        r["findings"] = [{"effect": found, "parameters": {"delay_s": {"value": (lo + hi) / 2, "ci95": [lo, hi]}}}]
        r["coverage"] = bi.coverage_checks(r, fs)
        return r

    hit, miss = case(0.9 * d, 1.1 * d), case(1.2 * d, 1.4 * d)
    assert [c["covered"] for c in hit["coverage"]] == [True] and [c["covered"] for c in miss["coverage"]] == [False]
    # a finding of another effect is not scored against this truth
    assert case(0.9 * d, 1.1 * d, found="sensor_lowpass")["coverage"] == []
    cov = bi.coverage_summary([hit, miss, hit])
    assert cov["intervals"] == 3 and cov["coverage"] == pytest.approx(2 / 3) and cov["findings"] == 3
    out = {"false_positives": {"null": {"runs": 60}, "perturbed_null": {"runs": 10}}, "null_false_positive_rate": 0.0,
           "perturbed_false_positive_rate": 0.0, "attribution_by_offset": {"+6": {"attribution": 1.0, "detected": 1, "runs": 1}},
           "identification": {"nulls": {"virgin": {"max_pct": 0.5, "median_pct": 0.5},
                                        "mid_history": {"max_pct": 0.5, "median_pct": 0.5}}},
           "interval_coverage": cov}
    b = bi.bars(out)["accepted intervals hold the truth in >= 90 % of true findings"]
    assert not b["met"] and b["measured"].startswith("66.7 % of 3 intervals")


def test_an_unseparable_lag_group_scores_as_right():
    from piezo_control.tools.diagnose.bench_common import attribution_score
    r = _case("test", "time_delay", 6.0, ["sensor_lowpass"], ["time_delay"], offset=6.0)
    assert r["score"] == 0.5
    assert attribution_score({**r, "lag_unseparable": True}) == 1.0
    # a group without the truth stays wrong, whatever the record could separate
    r2 = _case("test", "time_delay", 6.0, ["sensor_lowpass"], ["amplifier_dynamics"], offset=6.0)
    assert attribution_score({**r2, "lag_unseparable": True}) == 0.0
