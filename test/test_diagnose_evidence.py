"""Issue 11: no physics claimed on a misspecified nominal, parameters the record cannot determine refused,
the initial state estimated; on stages the engine did not write (tools/independent.py) as well as its own.
"""
from __future__ import annotations

import numpy as np
import pytest

from piezo_control.core.modelfile import load_model
from piezo_control.tools import independent as ind
from piezo_control.tools.diagnose import engine as EN
from piezo_control.tools.diagnose import evidence as E
from piezo_control.tools.diagnose.chain import Chain, Shape
from piezo_control.tools.diagnose.engine import diagnose
from piezo_control.tools.diagnose.synth import record, two_part
from piezo_control.tools.identification.data import Record
from piezo_control.tools.identification.pipeline import Options as IdOptions, identify

FS = 10000.0


@pytest.fixture(scope="module")
def nominal():
    m = load_model("model_seed000_nominal.yaml")
    m["sample_rate_hz"] = FS
    return m


def _record(sim: dict, source: str) -> Record:
    return Record(t=sim["t"], u=sim["u"], d=sim["d_meas"], fs=float(sim["fs"]), source=source)


@pytest.fixture(scope="module")
def independent_null():
    """The bw_tustin stage (Bouc-Wen hysteresis, Tustin dynamics: not the project's model family), no effect:
    identified as a user does (amplifier+mpi on the calibration record), diagnosed on another excitation."""
    spec = ind.null_stage("bw_tustin")
    cal = ind.simulate(spec, ind.calibration(), seed=1)
    model, _ = identify([_record(cal, "calibration")], IdOptions(structure="amplifier+mpi"))
    mixed = ind.simulate(spec, ind.diagnosis_excitation(kind="mixed", seed=0), seed=2)
    rep, aug, dg = diagnose(_record(mixed, "mixed"), model)
    return model, rep, aug


def test_misspecified_nominal_null_has_no_finding(independent_null):
    """The nominal's hysteresis family is wrong (its residual is 40x the noise), nothing is missing: the
    report claims no physics; what a refit of the nominal's own parameters removes is reported as such."""
    model, rep, aug = independent_null
    mm = rep["mismatch"]
    assert rep["verdict"] == "mismatch" and mm["nominal_rmse_heldout_um"] > 20 * mm["noise_floor_um"]
    assert rep["findings"] == [], [f["effect"] for f in rep["findings"]]
    # every candidate was decided on printed numbers: the held-out test and materiality
    for rd in rep["candidates"]:
        for c in rd["candidates"]:
            assert c["decision"].startswith("refused:")
            assert "t = " in c["heldout_test"] and "structured mean square" in c["materiality"]
    se = rep["nominal_shape_error"]
    assert se["heldout_rmse_after"] <= se["heldout_rmse_before"]
    assert not rep["unexplained"]["augmented_worse_than_nominal_on_heldout"]


def test_immaterial_improvement_is_refused():
    """The issue's numbers: 200 -> 195 nm held out against a 13 nm floor is not material; 300 -> 20 nm is."""
    m = E.materiality_from_rms(0.200, 0.195, 0.013)
    assert not m.material and m.fraction < 0.1
    assert E.materiality_from_rms(0.300, 0.020, 0.013).material


def test_unidentifiable_time_constant_is_refused(nominal):
    """A warm-up far slower than the record (tau = 40 s on 2 s): its time constant is not determined (only a
    rate is), so the warm-up variant is refused as unidentifiable and the drift is reported linear."""
    u = two_part(FS, 2.0, 0)
    eff = [{"type": "thermal_drift", "slope_um_per_s": 0.0, "warmup_um": 2.0, "warmup_time_constant_s": 40.0}]
    rec = record(nominal, eff, u, FS, 0.004, seed=11)
    dg = EN.Diagnosis(rec, nominal)
    dg._Hcache = {}
    st = dg.fit_m0()
    m0 = st.base_fit()
    warm = next(v for v in dg.variants(m0) if v.effect == "thermal_drift" and v.label == "warm-up")
    fit = dg.fit_variant(st, warm, [0.5, 5.0])
    ok, why, iv = dg._identify(fit)
    assert not ok and "warmup_time_constant_s" in why
    rep, _, _ = diagnose(rec, nominal)
    found = {f["effect"]: f for f in rep["findings"]}
    assert "thermal_drift" in found, [f["effect"] for f in rep["findings"]]
    f = found["thermal_drift"]
    assert f["variant"] == "linear"
    # 2 um / 40 s = 50 nm/s at the start, a little less by 2 s: the interval holds the mean slope
    lo, hi = f["parameters"]["slope_um_per_s"]["ci95"]
    assert lo < 0.0494 < hi and hi - lo < 0.01


def test_non_rest_start_state_is_estimated(nominal):
    """A record that starts mid-history (the input came down from 9 V to its first value before the recording began):
    the pre-history is estimated (not skipped), and the nominal then matches from the first sample."""
    u = two_part(FS, 2.0, 0)
    pre = np.concatenate([np.linspace(0, 9.0, 500), np.full(500, 9.0), np.linspace(9.0, u[0], 500)])
    rec_all = record(nominal, [], np.concatenate([pre, u]), FS, 0.004, seed=12)
    k = len(pre)
    rec = Record(t=rec_all.t[k:] - rec_all.t[k], u=rec_all.u[k:], d=rec_all.d[k:], fs=FS, source="mid-history")
    rep, _, dg = diagnose(rec, nominal)
    st = rep["initial_state"]
    assert st["estimated"] and st["prehistory"].startswith("down from")
    assert st["rss_um2"] < 0.2 * st["rss_rest_um2"]
    assert rep["segments"]["skipped_s"] == 0.0
    assert rep["findings"] == []
    # from the first sample on, the residual is at the noise
    e = rec.d - dg.arrays["d_nom"]
    assert np.sqrt(np.mean(e[:1000] ** 2)) < 0.006


def test_gain_drift_told_from_an_additive_drift(nominal):
    """A stroke per volt that grows 1 % over the record multiplies the displacement: gain_drift, with the
    rate inside its interval; not thermal_drift (the input's mean and amplitude change)."""
    u = two_part(FS, 2.0, 0)
    rec = record(nominal, [{"type": "gain_drift", "rate_per_s": 0.005}], u, FS, 0.004, seed=13)
    rep, _, _ = diagnose(rec, nominal)
    assert rep["findings"] and rep["findings"][0]["effect"] == "gain_drift", [f["effect"] for f in rep["findings"]]
    f = rep["findings"][0]
    lo, hi = f["parameters"]["rate_per_s"]["ci95"]
    assert lo < 0.005 < hi


def test_shape_moves_and_is_written_into_the_model(nominal):
    """A refitted Shape written into augmented.yaml simulates exactly as the chain does with it."""
    ch = Chain(nominal, FS)
    s0 = Shape.of(ch.mpi)
    s1 = s0.moved([0.01 * (i + 1) for i in range(len(s0.weights))], {3: 1e-7})
    u = two_part(FS, 0.5, 3)
    aug = ch.augmented(nominal, s1, [])
    np.testing.assert_allclose(Chain(aug, FS).simulate(u), ch.simulate(u, s1), atol=1e-12)
    assert dict(s1.poly)[3] == pytest.approx(dict(s0.poly)[3] + 1e-7)


def test_independent_columns_drops_what_the_rows_cannot_determine():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((200, 3))
    A = np.column_stack([np.ones(200), a, np.full(200, 2.0), a[:, 0] + a[:, 1], np.zeros(200)])
    keep = EN._independent_columns(A)
    assert keep[0] == 0 and len(keep) == 4
    assert 4 not in keep and 7 not in keep          # constant (the offset again) and zero columns go
    assert np.linalg.matrix_rank(A[:, keep]) == 4


def test_absolute_loss_and_normal_reference():
    """The engine's held-out test: absolute errors, block-bootstrap standard error, normal reference; its
    p-value is not floored at 1/(n_boot + 1) (it can be Holm-corrected over a dozen candidates)."""
    rng = np.random.default_rng(1)
    e1 = 0.004 * rng.standard_normal(20000)
    e0 = e1 + 0.02 * np.sin(np.arange(20000) / 300.0)
    t = E.paired_loss_test(e0, e1, loss="absolute", method="bootstrap", reference="normal", n_boot=300)
    assert t.loss == "absolute" and t.p_value < 1e-6 and "absolute-error" in t.text()
    t_sq = E.paired_loss_test(e0, e1, loss="squared", method="bootstrap", n_boot=300)
    assert t_sq.p_value == pytest.approx(1 / 301, rel=1e-3)        # the percentile reference's floor
    with pytest.raises(ValueError):
        E.paired_loss_test(e0, e1, loss="huber")
    # no difference: not significant (and the statistic is the same for swapped signs of both errors)
    t0 = E.paired_loss_test(e1, -e1, loss="absolute", method="bootstrap", reference="normal")
    assert t0.p_value >= 0.4
