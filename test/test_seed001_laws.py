"""Seed 001 in the laws: the measurement filter of Eq. 2 (feedback), and the ``dbpnn`` / ``mrpi`` inverses
built from a model file's ``inverse:`` section through the same factory as ``mpi``."""
import numpy as np
import pytest
import yaml

from piezo_control.core.feedback import FeedbackBatch, FeedbackController, VoltageLimits
from piezo_control.core.feedforward import Feedforward
from piezo_control.core.laws import INVERSES
from piezo_control.core.laws.inverses import build_inverse
from piezo_control.core.modelfile import ModelFileError, load_model, parse_model
from piezo_control.core.models.rate_dependent import DBPNN, MRPI, mrpi_paper
from piezo_control.core.params import spec_map
from piezo_control.tools.identification.rate_dependent import train_dbpnn

FS = 2000.0
LIM = VoltageLimits((-100.0, 100.0), (-1500.0, 1500.0), 15.0)


def _pid(alpha=None, **kw):
    p = {"kp": 0.278, "ki": 0.197 * FS, "kd": 0.0025 / FS, **({"measurement_filter_alpha": alpha} if alpha else {}), **kw}
    return FeedbackController(FS, controller="pid", combine="feedback_only", params=p, limits=LIM)


def test_measurement_filter_is_eq2_before_the_error():
    rng = np.random.default_rng(1)
    d = rng.normal(size=50)
    yd = np.linspace(0, 1, 50)
    fb, ref = _pid(0.9), _pid()
    d_f = None
    for k in range(50):
        d_f = d[k] if d_f is None else 0.9 * d[k] + 0.1 * d_f      # Eq. 2, d_f(0) = d(0)
        _, _, e, _ = fb.step(yd[k], 0.0, d[k])
        assert e == pytest.approx(yd[k] - d_f, abs=1e-15)
        # the PID itself is the unfiltered controller fed with d_f
        u_ref = ref.step(yd[k], 0.0, d_f)[0]
        assert fb.u == pytest.approx(u_ref, abs=1e-12)
    fb.reset()
    assert fb.step(1.0, 0.0, 0.25)[2] == pytest.approx(0.75)    # restarts at the first measurement
    fb.set_params({"measurement_filter_alpha": 1.0})
    assert fb.step(1.0, 0.0, 0.5)[2] == pytest.approx(0.5)      # off: the raw measurement
    fb.set_params({"measurement_filter_alpha": 0.9})
    assert fb.step(1.0, 0.0, 0.1)[2] == pytest.approx(0.9)      # on again: restarts at this measurement


def test_measurement_filter_default_is_off_and_the_batch_path_agrees():
    rng = np.random.default_rng(2)
    d, yd = rng.normal(size=(60, 3)), rng.normal(size=(60, 3))
    rows = [_pid(0.9), _pid(), _pid(0.5)]
    scal = [_pid(0.9), _pid(), _pid(0.5)]
    batch = FeedbackBatch(rows)
    for k in range(60):
        u, _, e, _ = batch.step(yd[k], np.zeros(3), d[k])
        for i, f in enumerate(scal):
            ui, _, ei, _ = f.step(yd[k, i], 0.0, d[k, i])
            assert u[i] == pytest.approx(ui, abs=1e-12) and e[i] == pytest.approx(ei, abs=1e-15)
    assert _pid().alpha == 1.0 and spec_map("feedback")["measurement_filter_alpha"].default == 1.0


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan")])
def test_measurement_filter_alpha_is_refused_with_a_reason(bad):
    with pytest.raises(ValueError, match="measurement_filter_alpha"):
        _pid(bad) if bad != 0.0 else FeedbackController(FS, controller="pid", params={"measurement_filter_alpha": 0.0},
                                                         limits=LIM)
    with pytest.raises(ValueError):
        spec_map("feedback")["measurement_filter_alpha"].check(bad)
    fb = _pid(0.9)
    with pytest.raises(ValueError, match="measurement_filter_alpha"):
        fb.set_params({"measurement_filter_alpha": bad})
    assert fb.alpha == 0.9                              # nothing changed


def test_table2_gains_converted_per_second():
    """Seed 001 Table 2's gains are per sample (Eq. 1): Ki Σe and Kd (e - e_prev); ours are per second."""
    fb = _pid()
    e = [0.5, 0.2, -0.1]
    s, prev = 0.0, None
    for k, ek in enumerate(e):
        s += ek
        u_paper = 0.278 * ek + 0.197 * s + 0.0025 * (0.0 if prev is None else ek - prev)
        prev = ek
        assert fb.step(ek, 0.0, 0.0)[0] == pytest.approx(u_paper, rel=1e-12)


def _model_with(inv: dict, tmp_path):
    m = load_model("model_seed000_nominal.yaml", simulate=False)
    m = {k: v for k, v in m.items() if not k.startswith("_")}
    m["inverse"] = inv
    p = tmp_path / f"m_{inv['type']}.yaml"
    p.write_text(yaml.safe_dump(m))
    return p


def test_mrpi_and_dbpnn_inverses_run_from_a_model_file(tmp_path):
    mp = mrpi_paper(17.4).to_dict()
    spec = parse_model(load_model(_model_with({"type": "mrpi", **mp}, tmp_path), simulate=False))
    assert spec.inverse_type == "mrpi"
    ff = Feedforward.from_model(spec, FS, prefilter="none")
    y = 8.7 + 8.7 * np.sin(2 * np.pi * 20 * np.arange(400) / FS)
    u, _ = ff.run(y)
    ref = MRPI(mrpi_paper(17.4), FS).run(y / spec.gain_after_hysteresis) / spec.gain_before_hysteresis
    np.testing.assert_allclose(u, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))   # near-zero samples: to the scale
    # dbpnn: a small trained network, through the model file's YAML and back
    t = np.arange(2000) / 5000.0
    v = 50 + 50 * np.sin(2 * np.pi * 5 * t)
    par, _ = train_dbpnn(0.12 * v + 0.5 * np.sin(2 * np.pi * 5 * t - 0.3), v, 5000.0, hidden=3, max_iter=20)
    spec = parse_model(load_model(_model_with({"type": "dbpnn", **par.to_dict()}, tmp_path), simulate=False))
    ff = Feedforward.from_model(spec, FS, prefilter="none")
    u, _ = ff.run(y)
    ref = DBPNN(par, FS).run(y / spec.gain_after_hysteresis) / spec.gain_before_hysteresis
    np.testing.assert_allclose(u, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))   # near-zero samples: to the scale


def test_an_inverse_parameter_that_cannot_use_the_section_says_so(tmp_path):
    spec = parse_model(load_model(_model_with({"type": "mrpi", **mrpi_paper().to_dict()}, tmp_path), simulate=False))
    with pytest.raises(ValueError, match="'dbpnn' inverse cannot use its inverse section \\(of type 'mrpi'\\)"):
        Feedforward.from_model(spec, FS, prefilter="none", inverse="dbpnn")


def test_build_inverse_passes_the_rate_only_to_classes_that_take_it():
    class Old:                                 # a plugin written before seed 001
        def __init__(self, spec, g_before=1.0, g_after=1.0):
            self.g = g_before
    INVERSES.register("_old_style_test")(Old)
    try:
        assert build_inverse("_old_style_test", None, 2.0, 1.0, fs=FS).g == 2.0
    finally:
        INVERSES.unregister("_old_style_test")
    inv = build_inverse("mrpi", mrpi_paper().to_dict(), 15.0, 1.0, fs=FS)
    assert inv.model.rate_scale == pytest.approx(5000.0 / FS)


def test_bad_sections_are_refused_with_the_reason(tmp_path):
    for inv, why in (({"type": "dbpnn", "hidden": 2, "weights": [0.1]}, "4 \\* hidden \\+ 1"),
                     ({"type": "mrpi", "b": [0, 1], "q": [0.1], "alpha": 1, "beta": 1}, "missing thresholds"),
                     ({"type": "mrpi", **mrpi_paper().to_dict(), "gamma": 1}, "unknown key")):
        with pytest.raises(ModelFileError, match=f"inverse \\({inv['type']}\\): .*{why}"):
            load_model(_model_with(inv, tmp_path), simulate=False)
