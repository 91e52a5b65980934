"""Seed 003's compensator and adaptive controllers: the inverse Bouc-Wen law, the MRC structure of Eqs. 8-19
(the reference model is matched exactly when the plant is the model), Eq. 20's normalisation, Eq. 22's
hybrid update and Eq. 23's dead zone, the projection, boundedness, run-time switching, the batch path, the
nominal model file and the bench's contract."""
import json
import math

import numpy as np
import pytest
from scipy import signal

from piezo_control.core.engine import TOPICS, GraphCores, run_scenario
from piezo_control.core.feedback import FeedbackBatch
from piezo_control.core.laws import CONTROLLERS, INVERSES
from piezo_control.core.laws.adaptive_control import (DEFAULTS, HybridAdaptiveControl,
                                                       ModelReferenceAdaptiveControl, filter_pair, reference_model)
from piezo_control.core.modelfile import load_model, load_spec, resolve_config_path
from piezo_control.core.models.bouc_wen import BoucWen, BoucWenParams
from piezo_control.core.scenario import load_scenario

FS = 10000.0
WN, ZETA = 2 * math.pi * 633.0, 0.40
GM = ([WN * WN], [1.0, 2 * ZETA * WN, WN * WN])


def _params(**kw):
    return dict(reference_model=GM, **kw)


class _Plant:
    """A linear plant k * w^2 / (s^2 + 2 z w s + w^2), ZOH at FS, plus an output disturbance: written apart
    from the controllers' own reference-model code (scipy's tf2ss and cont2discrete, state x_k; the reading
    ``y`` = C x_k responds to the commands before tick k)."""

    def __init__(self, k=1.0, wn=WN, zeta=ZETA, disturbance=None):
        A, B, C, D = signal.tf2ss([k * wn * wn], [1.0, 2 * zeta * wn, wn * wn])
        self.A, self.B, self.C, *_ = signal.cont2discrete((A, B, C, D), 1 / FS, method="zoh")
        self.x = np.zeros(2)
        self.dist = disturbance or (lambda k: 0.0)
        self.k = 0

    @property
    def y(self):
        return float(self.C[0] @ self.x) + self.dist(self.k)

    def step(self, u):
        self.x = self.A @ self.x + self.B[:, 0] * u
        self.k += 1


def _loop(ctl, r, plant):
    """The graph's order: the reading d_k (responding to u up to k-1), then u_k."""
    y = np.empty(r.size)
    u = np.empty(r.size)
    for k, rk in enumerate(r):
        y[k] = plant.y
        u[k] = ctl.step_signals(rk, y[k])
        plant.step(u[k])
    return y, u


def _sine(f, seconds, amp=18.0):
    t = np.arange(int(seconds * FS)) / FS
    return amp - amp * np.cos(2 * np.pi * f * t)


# --- the structure -----------------------------------------------------------------------------------------

def test_the_filters_are_eq8s_with_unit_dc_gain_and_the_reference_model_is_unit_dc():
    Ad, Bd, C = filter_pair(2 * math.pi * 200, FS)
    x = np.linalg.solve(np.eye(2) - Ad, Bd)           # steady state for a unit input
    np.testing.assert_allclose(C @ x, [0.0, 1.0], atol=1e-12)
    assert np.all(np.abs(np.linalg.eigvals(Ad)) < 1)
    Am, Bm, Cm = reference_model([3.0 * WN * WN], GM[1], FS)     # scaled to unit DC whatever the gain
    assert Cm @ np.linalg.solve(np.eye(2) - Am, Bm) == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="strictly proper"):
        reference_model([1.0, 0.0, 0.0], GM[1], FS)
    with pytest.raises(ValueError, match="stable"):
        reference_model([1.0], [1.0, -1.0, 4.0], FS)


@pytest.mark.parametrize("cls", [HybridAdaptiveControl, ModelReferenceAdaptiveControl])
def test_a_plant_equal_to_the_reference_model_is_matched_with_phi_zero(cls):
    """Theorem 1 with k_b = 0: the plant is G_m, Φ* = 0, so y = y_m, the augmented error is zero and Φ never
    moves (to rounding); the tracking error against y_r is then G_m's own lag."""
    ctl = cls(_params(), FS)
    r = _sine(10.0, 0.3)
    y, u = _loop(ctl, r, _Plant())
    assert np.max(np.abs(ctl.phi)) < 1e-12
    np.testing.assert_allclose(u, r, atol=1e-9)          # u = Φᵀω + y_r with Φ = 0
    assert abs(ctl.e1) < 1e-9


@pytest.mark.parametrize("cls", [HybridAdaptiveControl, ModelReferenceAdaptiveControl])
def test_the_adaptation_removes_a_gain_error_and_an_offset(cls):
    """A plant 8 % weak with a slow 0.5 µm drift (what an inexact inverse and creep leave): the error against
    the reference model falls to a fraction of the open loop's, Φ bounded by its projection."""
    r = _sine(2.0, 3.0)
    dist = lambda k: 0.5 * (1 - math.exp(-k / FS / 0.3))    # noqa: E731
    y0, _ = _loop(cls(_params(mrc_phi_max=1e-9), FS), r, _Plant(0.92, disturbance=dist))   # Φ held at ~0
    ctl = cls(_params(), FS)
    y, _ = _loop(ctl, r, _Plant(0.92, disturbance=dist))
    ym, _ = _loop(cls(_params(), FS), r, _Plant())      # y_m itself (matched plant)
    last = slice(-int(FS / 2), None)
    e_open = np.abs(y0 - ym)[last].mean()
    e_adapt = np.abs(y - ym)[last].mean()
    assert e_open > 0.8                                   # µm: 8 % of 18 plus the drift
    assert e_adapt < 0.1 * e_open, (e_adapt, e_open)
    assert np.linalg.norm(ctl.phi) <= ctl.phi_max + 1e-12


@pytest.mark.parametrize("cls,extra", [(HybridAdaptiveControl, {}), (ModelReferenceAdaptiveControl, {}),
                                       (ModelReferenceAdaptiveControl, {"mrac_gamma": 1e8})])
def test_bounded_reference_gives_bounded_phi_and_command(cls, extra):
    """A bounded reference (sine, steps) on a mismatched plant with noise: ||Φ|| never exceeds its bound,
    u and y stay bounded and finite — with an adaptation gain far too large as well (the projection)."""
    rng = np.random.default_rng(3)
    noise = rng.normal(0, 0.005, 40001)
    r = _sine(5.0, 2.0) + np.where(np.arange(20000) % 5000 < 2500, 3.0, 0.0)
    ctl = cls(_params(**extra), FS)
    norms = []
    y = np.empty(r.size)
    u = np.empty(r.size)
    plant = _Plant(1.1, WN * 0.9, 0.3, disturbance=lambda k: noise[k])
    for k, rk in enumerate(r):
        y[k] = plant.y
        u[k] = ctl.step_signals(rk, y[k])
        plant.step(u[k])
        norms.append(np.linalg.norm(ctl.phi))
    assert max(norms) <= ctl.phi_max * (1 + 1e-12)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(y))
    assert np.max(np.abs(u)) < 200 and np.max(np.abs(y)) < 200


def test_hac_holds_phi_between_updates_and_the_dead_zone_stops_adaptation():
    ctl = HybridAdaptiveControl(_params(hac_interval_s=1e-3), FS)
    assert ctl.n_interval == 10
    r = _sine(2.0, 0.3)
    plant = _Plant(0.9)
    changes = []
    prev = ctl.phi.copy()
    for k, rk in enumerate(r):
        ctl.step_signals(rk, plant.y)
        plant.step(ctl.u)
        if not np.array_equal(ctl.phi, prev):
            changes.append(k)
        prev = ctl.phi.copy()
    assert changes and all((k + 1) % 10 == 0 for k in changes)        # Eq. 22: updates at t_{k+1} only
    dead = HybridAdaptiveControl(_params(hac_dead_zone=1e3), FS)        # |ε| never exceeds v0: σ = 0
    _loop(dead, r, _Plant(0.9))
    assert np.all(dead.phi == 0.0) and dead.updates > 0


def test_eq20_normalisation_is_exact_for_held_inputs_and_bounded_below():
    ctl = HybridAdaptiveControl(_params(hac_delta0=10.0, hac_delta1=5.0, hac_m0=2.0), FS)
    for _ in range(int(FS)):                     # u = y = 0: m -> delta1/delta0 (|0| + |0| + 1) = 0.5
        ctl.step_signals(0.0, 0.0)
    assert ctl.m == pytest.approx(0.5 + 1.5 * math.exp(-10.0), rel=1e-9)
    for _ in range(int(3 * FS)):
        ctl.step_signals(4.0, 4.0)
    # |u| + |y| + 1 = 9 at rest (u = y_r + Φᵀω ~ 4): m -> 0.5 * 9 within the adaptation's small change of u
    assert ctl.m == pytest.approx(0.5 * (abs(ctl.u) + 4.0 + 1.0), rel=1e-3)
    with pytest.raises(ValueError, match="hac_m0 = 0.1 must be >= hac_delta1 / hac_delta0 = 0.5"):
        HybridAdaptiveControl(_params(hac_delta0=10.0, hac_delta1=5.0, hac_m0=0.1), FS)


def test_parameters_are_checked_with_the_reason():
    for bad, msg in ((dict(mrac_gamma=-1.0), "mrac_gamma must be finite and > 0"),
                     (dict(mrc_filter_hz=float("nan")), "mrc_filter_hz must be finite"),
                     (dict(mrc_filter_hz=5000.0), "too fast"),
                     (dict(mrc_phi_max="x"), "mrc_phi_max must be a number")):
        with pytest.raises(ValueError, match=msg):
            ModelReferenceAdaptiveControl(_params(**bad), FS)
    with pytest.raises(ValueError, match="needs the reference model"):
        HybridAdaptiveControl({}, FS)
    with pytest.raises(ValueError, match="needs the reference and the measurement"):
        HybridAdaptiveControl(_params(), FS).step(0.1)
    assert {"hac", "mrac"} <= set(CONTROLLERS.names())
    from piezo_control.core.params import spec_map
    specs = spec_map("feedback")
    for k, v in DEFAULTS.items():
        assert specs[k].default == v and specs[k].read_only, k


def test_unwind_undoes_the_samples_adaptation():
    for cls in (HybridAdaptiveControl, ModelReferenceAdaptiveControl):
        ctl = cls(_params(hac_interval_s=1e-4), FS)
        plant = _Plant(0.8)
        for rk in _sine(5.0, 0.05):
            ctl.step_signals(rk, plant.y)
            plant.step(ctl.u)
        before = ctl.phi.copy()
        ctl.step_signals(18.0, plant.y + 5.0)          # a reading 5 µm off: a large augmented error
        assert not np.array_equal(ctl.phi, before)
        ctl.unwind(1.0)
        np.testing.assert_array_equal(ctl.phi, before)


# --- the inverse Bouc-Wen law, the feedback, the graph ---------------------------------------------------

def test_the_bouc_wen_inverse_law_inverts_the_model_files_forward_model():
    spec = load_spec("model_seed003.yaml")
    assert spec.inverse_type == "bouc_wen"
    inv = INVERSES.get("bouc_wen")(spec.inverse, spec.gain_before_hysteresis, spec.gain_after_hysteresis)
    y = 18 - 18 * np.cos(2 * np.pi * np.arange(20000) / 10000.0) + 2 * np.sin(2 * np.pi * 7 * np.arange(20000) / 1e4)
    v = np.array([inv.step(x) for x in y])
    back = BoucWen(BoucWenParams(**spec.inverse)).run(v) * spec.gain_after_hysteresis
    assert np.max(np.abs(back - y)) < 1e-9
    for bad, msg in (({"d": 1.0, "a": 0.1, "b": 0.1}, "missing c"), ({"d": 1.0, "a": 0.1, "b": 0.1, "c": 0.2},
                                                                      "b must exceed |c|"),
                     ({"d": 1.0, "a": 0.1, "b": 0.3, "c": 0.0, "e": 1}, "unknown key")):
        with pytest.raises(ValueError, match=msg.replace("|", r"\|")):
            INVERSES.get("bouc_wen").check(bad)


def _scenario(scheme, seconds=0.3, *extra):
    return load_scenario([resolve_config_path(f"seed003_{scheme}.yaml")], [f"piezo_launch.duration_s:={seconds}", *extra])


def test_the_schemes_configs_run_the_law_in_series_and_the_batch_path_agrees():
    """seed003_hac/mrac.yaml: the law before the inverse (series, the feed-forward's inverse off), mode code
    100 + 10*2 + code; ``/piezo/integral_gain`` shows ||Φ||; FeedbackBatch's rows give the scalar numbers."""
    rec = {s: run_scenario(_scenario(s)) for s in ("compensator", "mrac", "hac")}
    assert rec["hac"].signals["mode"][0] == 125.0 and rec["mrac"].signals["mode"][0] == 124.0
    assert np.all(rec["hac"].signals["u_ff"] == 0.0)
    g = GraphCores(_scenario("hac"))
    for _ in range(500):
        g.step()
    assert g.fb.ki == pytest.approx(np.linalg.norm(g.fb.controller.phi)) and g.fb.ki > 0
    # batch: three rows (hac, mrac, hac) stepped together equal three scalar controllers
    fbs = [GraphCores(_scenario(s)).fb for s in ("hac", "mrac", "hac")]
    ref = [GraphCores(_scenario(s)).fb for s in ("hac", "mrac", "hac")]
    batch = FeedbackBatch(fbs)
    r = _sine(10.0, 0.05)
    for k, rk in enumerate(r):
        y = np.full(3, rk * 0.97) + 0.01 * np.sin(k)
        u, *_ = batch.step(np.full(3, rk), np.zeros(3), y)
        u_ref = [f.step(rk, 0.0, y[i])[0] for i, f in enumerate(ref)]
        np.testing.assert_array_equal(u, u_ref)


def test_switching_to_hac_at_run_time_starts_it_fresh_without_a_jump():
    """PID in series -> hac while running: the new law starts with Φ = 0 and its filters at the present
    reading, so its first command is y_r (no jump beyond the reference's own step)."""
    sc = _scenario("hac", 0.3, "feedback.controller:=pid", "feedback.kp:=0.2", "feedback.ki:=200.0")
    g = GraphCores(sc)
    rows = [g.step() for _ in range(1500)]
    g.set_param("feedback", "controller", "hac")
    rows += [g.step() for _ in range(1500)]
    u_fb = np.array([r[TOPICS.index("u_fb")] for r in rows])
    ref = np.array([r[0] for r in rows])
    assert g.fb.controller_name == "hac"
    assert u_fb[1500] == pytest.approx(ref[1500], abs=1e-12)           # u = y_r at the first sample
    d = np.array([r[TOPICS.index("displacement")] for r in rows])
    e = np.abs(d - ref)
    # no transient beyond the step of u the PID's own lag makes (|y_r - u_fb| before the switch), and
    # HAC's own error (0.3 µm at 10 Hz) once its filters and Φ have had 50 ms
    assert e[1500:].max() < max(e[1000:1500].max(), abs(ref[1499] - u_fb[1499]) + 0.5)
    assert e[2000:].max() < 0.5, e[2000:].max()


def test_non_finite_inputs_are_held_and_the_limits_enforced():
    fb = GraphCores(_scenario("hac")).fb
    u0 = fb.step(10.0, 0.0, 0.0)[0]
    assert fb.step(float("nan"), 0.0, 0.0)[0] == u0 and fb.nonfinite_count == 1
    u = fb.step(1e6, 0.0, 0.0)[0]                                       # asks for far beyond 150 V
    assert u == fb.u_max == 150.0 and fb.saturated_count == 1


# --- the nominal model and the bench ------------------------------------------------------------------

def test_the_shipped_nominal_model_is_what_its_command_writes(seed003_nominal):
    """config/model_seed003.yaml == piezo-bench seed003 --write-model, to the precision the identification
    determines (DE's minimum to 1e-4 relative in a, b, c; the model's output to 1 nm on a sine), and its
    dynamics are the stage's to 1 % (632.6 Hz, damping 0.4025)."""
    shipped = load_model("model_seed003.yaml")
    made, m = seed003_nominal
    assert made["inverse"]["type"] == shipped["inverse"]["type"] == "bouc_wen"
    for k in ("d", "a", "b", "c"):
        assert made["inverse"][k] == pytest.approx(shipped["inverse"][k], rel=1e-4), k
    v = 75 - 75 * np.cos(2 * np.pi * np.arange(10000) / 1e4)
    a = BoucWen(BoucWenParams(**{k: shipped["inverse"][k] for k in "dabc"})).run(v)
    b = BoucWen(BoucWenParams(**{k: made["inverse"][k] for k in "dabc"})).run(v)
    assert np.max(np.abs(a - b)) < 1e-3
    np.testing.assert_allclose(made["blocks"][1]["den"], shipped["blocks"][1]["den"], rtol=1e-4)
    lin = m["linear_report"]
    assert lin["natural_freq_hz"] == pytest.approx(632.6, rel=0.01) and lin["damping"] == pytest.approx(0.4025, rel=0.02)


def test_write_model_to_an_unwritable_place_is_refused_before_the_fit(tmp_path, capsys):
    from piezo_control.ros.bench import main
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["seed003", "--write-model", str(blocker / "model.yaml")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"piezo-bench seed003: error: cannot write {blocker / 'model.yaml'}: {blocker} is not a directory"]


def test_quick_bench_writes_the_contract(tmp_path):
    from piezo_control.ros.bench import main
    from piezo_control.tools import seed003 as S
    out = tmp_path / "b"
    assert main(["seed003", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "seed003.json").read_text())
    assert set(res) >= {"records", "orderings", "wall_s"}
    keys = {"table", "trajectory", "frequency_hz", "scheme", "metric", "value", "unit", "paper_value"}
    assert res["records"] and all(set(r) >= keys for r in res["records"])
    t2 = {(r["trajectory"], r["frequency_hz"], r["scheme"], r["metric"]): r for r in res["records"]
          if r["table"] == "table2"}
    for tr in S.TRAJECTORIES:
        for f in S.FREQS:
            for s in S.SCHEMES:
                for mtr in ("maxae", "mae"):
                    assert t2[(tr, f, s, mtr)]["value"] > 0
    assert t2[("sine", 50.0, "hac", "maxae")]["paper_value"] == 0.4150
    assert t2[("sine", 50.0, "hac", "mae_improvement_over_compensator")]["paper_value"] == 74.6
    # what the feedback is for here: at 1 Hz (below the dynamics' lag) both adaptive schemes halve the
    # compensator's error (the electrostrictive part and the creep it leaves)
    for s in ("hac", "mrac"):
        assert t2[("sine", 1.0, s, "mae")]["value"] < 0.6 * t2[("sine", 1.0, "compensator", "mae")]["value"]
    # at 50 Hz every scheme is at the reference model's lag (its floor) within 10 %
    floor = t2[("sine", 50.0, "reference_model", "lag_floor")]["value"]
    for s in S.SCHEMES:
        assert 0.95 * floor < t2[("sine", 50.0, s, "maxae")]["value"] < 1.1 * floor
    names = {o["name"] for o in res["orderings"]}
    assert "Table 2: HAC < MRAC < compensator in all 16 pairs" in names
    fig5 = {(r["scheme"], r["metric"]): r["value"] for r in res["records"] if r["table"] == "fig5"}
    for s in ("hac", "mrac"):
        assert fig5[(s, "steady_state_error_um")] < 0.2 * fig5[("compensator", "steady_state_error_um")]
    # Eq. 20's dynamic normalisation: no drift of HAC's Φ along what a 10 Hz sine does not excite (MRAC's,
    # normalised by 1 + ξᵀξ, steps where the sine passes near zero and reaches its bound)
    drift = {(r["scheme"], r["metric"]): r["value"] for r in res["records"] if r["table"] == "drift"}
    assert drift[("hac", "phi_norm_after_4s")] < 0.1 * drift[("mrac", "phi_norm_after_4s")]
    for name in ("seed003.md", "seed003_fig5_step.png", "seed003_table2.png", "seed003_phi.png"):
        assert (out / name).stat().st_size > 0, name


def test_hac_in_series_through_the_ros_graph_equals_the_offline_engine(graph_equals_offline):
    """piezo-launch config/seed003_hac.yaml --processes: the nodes over DDS give the offline engine's numbers,
    the adaptation included (Φ moved: /piezo/integral_gain carries ||Φ||)."""
    from pathlib import Path
    repo = Path(__file__).resolve().parents[1]
    _, rec = graph_equals_offline(repo / "config" / "seed003_hac.yaml", ["piezo_launch.duration_s:=0.1"],
                                  ("u_fb", "u", "displacement", "integral_gain", "mode"), 1000)
    assert rec.signals["integral_gain"][-1] > 1e-3 and np.all(rec.signals["mode"] == 125.0)
