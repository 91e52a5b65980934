"""Unit tests for PID, the UKF-tuned integral gain (Eqs. 16-20) and the mode switch."""
import math

import pytest

from piezo_control.core.feedback import (MODES, PID, FeedbackController, PIDGains, UKFIntegralGain,
                                    UKFSettings, VoltageLimits)

FS = 25000.0
T = 1.0 / FS


def test_pid_hand_computation_five_samples():
    # fs = 1 kHz (T = 1 ms), Kp 0.8, Ki 500, Kd 0.01; u_k = Kp e_k + Ki T sum_{i<=k} e_i + Kd (e_k - e_{k-1}) / T
    pid = PID(PIDGains(kp=0.8, ki=500.0, kd=0.01), 1000.0)
    es = [1.0, 0.5, -0.2, 0.3, 0.0]
    # by hand:
    # k0: 0.8*1   + 500*1e-3*1.0 + 0              =  1.3
    # k1: 0.8*.5  + 500*1e-3*1.5 + 0.01*(-0.5/1e-3) = 0.4 + 0.75 - 5 = -3.85
    # k2: 0.8*-.2 + 500*1e-3*1.3 + 0.01*(-0.7/1e-3) = -0.16 + 0.65 - 7 = -6.51
    # k3: 0.8*.3  + 500*1e-3*1.6 + 0.01*(0.5/1e-3)  = 0.24 + 0.8 + 5 = 6.04
    # k4: 0       + 500*1e-3*1.6 + 0.01*(-0.3/1e-3) = 0.8 - 3 = -2.2
    expected = [1.3, -3.85, -6.51, 6.04, -2.2]
    got = []
    for e in es:
        pid.accumulate(e)
        got.append(pid.output(e))
    assert got == pytest.approx(expected, abs=1e-12)
    assert pid.integral == pytest.approx(1.6e-3, abs=1e-15)


def test_ukf_weights_eq17():
    u = UKFIntegralGain(UKFSettings(sigma=1e-3, kappa=2.0, vartheta=2.0), 500.0)
    lam = (1e-3) ** 2 * (1 + 2.0)                  # lambda = sigma^2 (l + kappa), l = 1
    assert u.lam == pytest.approx(3e-6, rel=1e-12)
    assert u.wm == pytest.approx([lam / (1 + lam), 0.5 / (1 + lam), 0.5 / (1 + lam)], rel=1e-12)
    assert sum(u.wm) == pytest.approx(1.0, abs=1e-15)
    assert u.wc[0] == pytest.approx(lam / (1 + lam) + 1 - 1e-6 + 2.0, rel=1e-12)
    assert u.wc[1:] == u.wm[1:]
    s = math.sqrt((1 + lam) * 100.0)
    assert u.sigma_points() == pytest.approx([500.0, 500.0 + s, 500.0 - s], rel=1e-12)


def test_ukf_update_closed_form_linear_observation():
    """H(x) = Kp e + x I is linear in x, so Eqs. 17-20 reduce to closed forms.

    sigma points x, x +- s with s^2 = (1 + lambda) P; wm/wc outer weights 1/(2(1 + lambda)):
      x_pred = x, P_pred = 2 * s^2 / (2 (1 + lambda)) + q = P + q,
      S = P I^2 + R, Psi = P I (the points are not redrawn from P_pred, as the module documents),
      K = Psi / S, x_new = x + K e (tracking error as innovation), P_new = P_pred - K Psi.
    With x = 500, P = 100, I = 1e-3, e = 0.05, R = 1e-4, q = 0.01:
      K = 0.1 / 2e-4 = 500, x_new = 525, P_new = 100.01 - 500 * 0.1 = 50.01.
    """
    u = UKFIntegralGain(UKFSettings(q=0.01, r=1e-4, p0=100.0), 500.0)
    x_new = u.update(kp=0.8, e=0.05, integral=1e-3)
    assert x_new == pytest.approx(525.0, rel=1e-9)
    assert u.P == pytest.approx(50.01, rel=1e-9)
    # a second update from the new state, same closed form
    P, x, I, e = 50.01, 525.0, -2e-3, 0.01
    K = P * I / (P * I * I + 1e-4)
    x2 = u.update(kp=0.8, e=e, integral=I)
    assert x2 == pytest.approx(x + K * e, rel=1e-9)
    assert u.P == pytest.approx(P + 0.01 - K * P * I, rel=1e-9)


def test_ukf_gain_is_clamped():
    s = UKFSettings(ki_min=100.0, ki_max=2000.0)
    u = UKFIntegralGain(s, 500.0)
    for _ in range(5):
        u.update(0.8, 10.0, 1e-3)          # K e = 1e3 * 10 per step -> far above ki_max
    assert u.x == 2000.0
    for _ in range(5):
        u.update(0.8, -10.0, 1e-3)
    assert u.x == 100.0
    assert UKFIntegralGain(s, 1e6).x == 2000.0
    assert UKFIntegralGain(s, -5.0).x == 100.0


@pytest.mark.parametrize("kw, msg", [({"sigma": 2.0}, "sigma"), ({"r": 0.0}, "r > 0"),
                                     ({"ki_min": 10.0, "ki_max": 5.0}, "ki_min < ki_max")])
def test_ukf_settings_validation(kw, msg):
    with pytest.raises(ValueError, match=msg):
        UKFSettings(**kw).validate()


def test_voltage_limits_range():
    assert VoltageLimits().u_range == (0.0, 10.0)
    assert VoltageLimits(pea_v=(0.0, 120.0), amplifier_gain=15.0).u_range == pytest.approx((0.0, 8.0))
    with pytest.raises(ValueError, match="no admissible"):
        VoltageLimits(amplifier_input_v=(5.0, 10.0), pea_v=(0.0, 60.0)).u_range


def test_ff_mode_returns_u_ff_exactly():
    c = FeedbackController(FS, mode="FF")
    for y_d, u_ff, d in [(5.0, 3.21, 4.0), (2.0, 0.1234567, 9.0), (7.0, 9.999, 7.0)]:
        u, u_fb, e, _ = c.step(y_d, u_ff, d)
        assert u == u_ff
        assert u_fb == 0.0
        assert e == y_d - d


def test_fb_mode_is_the_pid():
    g = PIDGains(kp=0.8, ki=500.0, kd=0.0)
    c = FeedbackController(FS, mode="FB", gains=g)
    es = [1.0, 2.0, 1.5, 3.0]
    integ = 0.0
    for e in es:
        integ += e * T
        u, u_fb, e_out, ki = c.step(5.0 + e, 7.0, 5.0)   # u_ff is ignored in FB
        assert e_out == pytest.approx(e)
        assert u_fb == pytest.approx(0.8 * e + 500.0 * integ, rel=1e-12)
        assert u == u_fb
        assert ki == 500.0


def test_ff_pid_adds_the_pid():
    c = FeedbackController(FS, mode="FF+PID")
    u, u_fb, e, _ = c.step(5.0, 2.0, 4.5)
    assert u_fb == pytest.approx(0.8 * 0.5 + 500.0 * 0.5 * T, rel=1e-12)
    assert u == pytest.approx(2.0 + u_fb, rel=1e-12)


def _run_fb(c, n=50, e=1.0):
    u = None
    for _ in range(n):
        u = c.step(5.0, 0.0, 5.0 - e)[0]
    return u


def test_switch_fb_to_ff_pid_is_bumpless():
    c = FeedbackController(FS, mode="FB")
    u_before = _run_fb(c)                                      # 0.8 + 500 * 50 T = 1.8
    assert u_before == pytest.approx(0.8 + 500 * 50 * T, rel=1e-12)
    u_ff = 3.0
    c.set_mode("FF+PID")
    assert c.mode == "FB"                                      # takes effect at the next step
    u_after = c.step(5.0, u_ff, 4.0)[0]
    assert c.mode == "FF+PID"
    # what a reset PID would give: u_ff + Kp e + Ki T e
    u_reset = u_ff + 0.8 * 1.0 + 500 * T * 1.0
    reset_jump = abs(u_reset - u_before)
    assert reset_jump > 1.0
    assert abs(u_after - u_before) < 1e-9
    assert abs(u_after - u_before) < 1e-6 * reset_jump
    # and the integral carries on normally afterwards: + Ki T e per sample
    u_next = c.step(5.0, u_ff, 4.0)[0]
    assert u_next - u_after == pytest.approx(500 * T * 1.0, rel=1e-9)


def test_switch_fb_to_ff_pid_ukf_is_bumpless():
    c = FeedbackController(FS, mode="FB")
    u_before = _run_fb(c)
    u_ff = 3.0
    c.set_mode("FF+PID+UKF")
    u_after = c.step(5.0, u_ff, 4.0)[0]
    u_reset = u_ff + 0.8 * 1.0 + 500 * T * 1.0
    assert abs(u_after - u_before) < 0.05 * abs(u_reset - u_before)


def test_set_mode_back_to_current_cancels_pending_switch():
    c = FeedbackController(FS, mode="FB")
    _run_fb(c, 5)
    c.set_mode("FF")
    c.set_mode("FB")
    c.step(5.0, 3.0, 4.0)
    assert c.mode == "FB"


def test_switch_into_ff_drops_pid():
    c = FeedbackController(FS, mode="FF+PID")
    _run_fb(c, 10)
    c.set_mode("FF")
    u, u_fb, _, _ = c.step(5.0, 2.5, 4.0)
    assert u == 2.5 and u_fb == 0.0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("where", [0, 1, 2])
def test_nonfinite_input_holds_last_command(bad, where):
    c = FeedbackController(FS, mode="FF+PID")
    last = None
    for _ in range(5):
        last = c.step(5.0, 2.0, 4.9)
    args = [5.0, 2.0, 4.9]
    args[where] = bad
    assert c.step(*args) == last
    assert c.nonfinite_count == 1
    integ = c.pid.integral
    assert c.step(*args)[0] == last[0]
    assert c.nonfinite_count == 2
    assert c.pid.integral == integ                             # nothing accumulated from bad samples


@pytest.mark.parametrize("mode", MODES)
def test_command_stays_within_limits_for_wild_inputs(mode):
    c = FeedbackController(FS, mode=mode)
    seq = [(1e6, 1e6, -1e6), (-1e6, -1e6, 1e6), (1e6, -1e6, 0.0), (0.0, 1e6, 1e6), (5.0, 2.0, 5.0)] * 20
    for y_d, u_ff, d in seq:
        u = c.step(y_d, u_ff, d)[0]
        assert c.u_min <= u <= c.u_max
    assert (c.u_min, c.u_max) == (0.0, 10.0)
    assert c.saturated_count > 0


def test_anti_windup_stops_integration_at_the_limit():
    c = FeedbackController(FS, mode="FB")
    for _ in range(2000):
        u = c.step(1e3, 0.0, 0.0)[0]
    assert u == 10.0
    # with conditional integration the integral never grew past the first saturated sample
    assert c.pid.integral <= 1e3 * T + 1e-12


@pytest.mark.parametrize("field", ["kp", "ki", "kd"])
def test_negative_gain_raises(field):
    with pytest.raises(ValueError, match=rf"{field} must be >= 0"):
        FeedbackController(FS, mode="FB", gains=PIDGains(**{field: -1.0}))
    c = FeedbackController(FS)
    with pytest.raises(ValueError, match=rf"{field} must be >= 0"):
        c.set_gains(PIDGains(**{field: -0.1}))


def test_unknown_mode_raises():
    with pytest.raises(ValueError, match="unknown mode 'PI'"):
        FeedbackController(FS, mode="PI")
    c = FeedbackController(FS)
    with pytest.raises(ValueError, match="unknown mode 'ff'"):
        c.set_mode("ff")
