"""piezo-bench seed004: the output contract, the figures, and what the numbers must show on the simulated DEA."""
import json

import numpy as np
import pytest

from piezo_control.tools import seed004 as S


def test_metrics_are_eq11():
    r = np.array([1.0, 2.0, 3.0, 2.0])
    d = r + np.array([0.1, -0.1, 0.2, 0.0])
    m = S.metrics(r, d)
    assert m["rmse"] == pytest.approx(np.sqrt((0.01 + 0.01 + 0.04) / 4))
    assert m["maxe"] == pytest.approx(0.2)
    assert m["re"] == pytest.approx(100 * np.sqrt(0.06 / (1 + 4 + 9 + 4)))


def test_the_sine_is_fig8s_where_the_stage_can_give_it():
    """0.6 mm around 0.8 mm at and below the 6 Hz peak; less where the stage's gain (Fig. 7b) cannot."""
    for f in (0.5, 2.0, 6.0):
        assert S.sine_at(f) == {"shape": "sine", "amplitude": 0.6, "offset": pytest.approx(0.2), "frequency": f}
    a10 = S.sine_at(10.0)["amplitude"]
    assert a10 < 0.6 * 0.5 and a10 == pytest.approx(S.REACH * S.stage_reach(10.0))
    # the nominal model's dynamics: the stage's -12 dB at 10 Hz with its 5 % frequency error (-10.2 dB)
    assert 10 ** (-13 / 20) < S.stage_reach(10.0) / S.stage_reach(0.1) < 10 ** (-9 / 20)


def test_quick_bench_writes_the_contract(tmp_path):
    from piezo_control.ros.bench import main
    out = tmp_path / "b"
    assert main(["seed004", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "seed004.json").read_text())
    assert set(res) >= {"records", "orderings", "wall_s"}
    keys = {"table", "trajectory", "frequency_hz", "scheme", "metric", "value", "unit", "paper_value"}
    assert res["records"] and all(set(r) >= keys for r in res["records"])
    re = {(r["scheme"], r["frequency_hz"]): r for r in res["records"] if r["table"] == "fig10" and r["metric"] == "re"}
    for s in S.SCHEMES:
        for f in S.FREQS_QUICK:
            assert (s, f) in re and re[(s, f)]["value"] > 0
    assert re[("adaptive", 2.0)]["paper_value"] == 4.37 and re[("inverse", 10.0)]["paper_value"] == 66.81
    # what the adaptive controller is for: it beats the inverse alone at the stage's resonance by far
    assert re[("adaptive", 6.0)]["value"] < 0.1 * re[("inverse", 6.0)]["value"]
    names = {o["name"] for o in res["orderings"]}
    assert "the adaptive control tracks better than the inverse alone at every frequency" in names
    for name in ("seed004.md", "seed004_re_vs_frequency.png", "seed004_convergence.png", "seed004_fig6_fig12.png",
                 "seed004_fig11.png", "seed004_fig13.png"):
        assert (out / name).stat().st_size > 0, name
    by = {(r["table"], r["scheme"], r["metric"]): r for r in res["records"]}
    assert by[("fig13", "adaptive", "re")]["paper_value"] == 1.40
    assert by[("fig13", "adaptive", "re")]["value"] == re[("adaptive", 6.0)]["value"]      # the same run (--quick: 6 Hz)
    assert by[("fig11", "adaptive", "re")]["trajectory"] == "two_sine"
    # the path estimate converges to what the sine can identify: the path's response at its frequency
    assert by[("convergence", "adaptive", "path_error_at_f_end")]["value"] < \
        by[("convergence", "adaptive", "path_error_at_f_start")]["value"]
    assert "no adaptive run froze (divergence detector)" in names
