"""Feedback of seed 000 §3.2: PID and the UKF-tuned PID (Eqs. 16–22), and the mode switch.

Modes (seed 000 §4): ``FF`` u = u_ff; ``FB`` u = PID(e); ``FF+PID`` u = u_ff + PID(e);
``FF+PID+UKF`` u = u_ff + PID(e) whose integral gain is the state of an unscented Kalman filter.

Choices where the paper is ambiguous (each is tested in test/test_feedback.py):

* Eq. 16 writes the integral as a plain sum ``x_k sum_i e_i`` while Eq. 22 writes ``x ∫ e dt``.  We use
  the integral, ``I_k = T sum_i e_i`` (rectangle rule), so Ki = 500 is in V/(µm s) as in §4; with the
  raw sum the same Ki would be 25 000 times stronger at 25 kHz.
* Eq. 17 defines ``lambda = sigma^2 (l + kappa)`` (not the usual ``sigma^2 (l + kappa) - l``).  We
  follow the paper: with l = 1 the weights still sum to one and the sigma points sit at
  ``x ± sqrt((l + lambda) P)``.  sigma = 1e-3, vartheta = 2, kappa + n = 3 (so kappa = 2).
* Eq. 20 uses the tracking error ``y_d,k - d_k`` as the innovation (not z - y_hat); we do the same, so the
  integral gain moves by ``K e_k`` with ``K = Psi / S``; since H is linear in x this is
  ``P I_k / (P I_k^2 + R)``: Ki grows while the error and its integral have the same sign.
* The gain is kept in [ki_min, ki_max] (default 100..2000, the range the paper reports in §3.2).
* Anti-windup: the integral stops accumulating while the command is clamped at a voltage limit and
  the error would push it further (conditional integration).

Mode switches happen between samples.  Entering a mode with a PID transfers the state so that the
command is continuous (the integral is back-calculated: bumpless transfer).  Entering FF drops the PID
output, so u jumps by the last u_fb (there is no state in FF to absorb it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


MODES = ("FF", "FB", "FF+PID", "FF+PID+UKF")
MODE_CODES = {m: float(i) for i, m in enumerate(MODES)}


@dataclass
class PIDGains:
    kp: float = 0.8      # V/µm       (seed 000 §4)
    ki: float = 500.0    # V/(µm s)   (seed 000 §4)
    kd: float = 0.0      # V s/µm     (seed 000 §3.2: set to zero)

    def validate(self) -> "PIDGains":
        for n in ("kp", "ki", "kd"):
            v = getattr(self, n)
            if not math.isfinite(v):
                raise ValueError(f"{n} must be finite")
            if v < 0:
                raise ValueError(f"{n} must be >= 0 (negative gains turn the feedback positive)")
        return self


class PID:
    """u_fb = Kp e + Ki ∫e dt + Kd de/dt (Eq. 22), discrete at sample period T."""

    def __init__(self, gains: PIDGains, sample_rate_hz: float):
        self.g = gains.validate()
        self.T = 1.0 / float(sample_rate_hz)
        self.reset()

    def reset(self, integral: float = 0.0):
        self.integral = integral         # I_k = T sum e_i  (µm s)
        self.e_prev = None

    def output(self, e: float, ki: float | None = None) -> float:
        ki = self.g.ki if ki is None else ki
        de = 0.0 if self.e_prev is None else (e - self.e_prev) / self.T
        self.e_prev = e
        return self.g.kp * e + ki * self.integral + self.g.kd * de

    def accumulate(self, e: float):
        self.integral += e * self.T


@dataclass
class UKFSettings:
    sigma: float = 1e-3       # sigma points spread (Eq. 17), 1e-4 <= sigma <= 1
    vartheta: float = 2.0     # Gaussian prior (Eq. 17)
    kappa: float = 2.0        # kappa + n = 3 with n = 1
    q: float = 1.0e-2         # process noise variance of Ki per sample (Ki^2)
    r: float = 1.0e-4         # "measurement" noise variance R (V^2)
    p0: float = 100.0         # initial variance of Ki
    ki_min: float = 100.0
    ki_max: float = 2000.0

    def validate(self) -> "UKFSettings":
        for n in ("sigma", "vartheta", "kappa", "q", "r", "p0", "ki_min", "ki_max"):
            v = getattr(self, n)
            if not math.isfinite(v):
                raise ValueError(f"ukf {n} must be finite")
        if not (1e-4 <= self.sigma <= 1):
            raise ValueError("ukf sigma must be in [1e-4, 1] (seed 000 §3.2)")
        if self.r <= 0 or self.q < 0 or self.p0 <= 0:
            raise ValueError("ukf needs r > 0, q >= 0, p0 > 0")
        if not (0 <= self.ki_min < self.ki_max):
            raise ValueError("ukf needs 0 <= ki_min < ki_max")
        return self


class UKFIntegralGain:
    """Scalar UKF whose state is the integral gain x = Ki (Eqs. 16–20)."""

    l = 1  # state dimension

    def __init__(self, settings: UKFSettings, x0: float):
        self.s = settings.validate()
        lam = self.s.sigma**2 * (self.l + self.s.kappa)          # Eq. 17 as printed
        self.lam = lam
        self.wm = [lam / (self.l + lam), 0.5 / (self.l + lam), 0.5 / (self.l + lam)]
        self.wc = [lam / (self.l + lam) + (1 - self.s.sigma**2 + self.s.vartheta)] + self.wm[1:]
        self.reset(x0)

    def reset(self, x0: float):
        self.x = float(min(max(x0, self.s.ki_min), self.s.ki_max))
        self.P = self.s.p0

    def sigma_points(self):
        spread = math.sqrt((self.l + self.lam) * self.P)
        return [self.x, self.x + spread, self.x - spread]        # Eq. 17

    def update(self, kp: float, e: float, integral: float) -> float:
        """One predict/update cycle (Eqs. 18–20); returns x_{k|k}."""
        wm, wc = self.wm, self.wc
        chi = self.sigma_points()
        chi_pred = chi                                            # Eq. 18: F(x) = x
        x_pred = sum(w * c for w, c in zip(wm, chi_pred))
        P_pred = sum(w * (c - x_pred) ** 2 for w, c in zip(wc, chi_pred)) + self.s.q
        # Eq. 19: the observation function H(x) = Kp e_k + x I_k (Eq. 16) on the predicted points.
        # (Eq. 19 reuses chi_{k|k-1}; we do not redraw sigma points from P_pred, as printed.)
        gam = [kp * e + c * integral for c in chi_pred]
        y_pred = sum(w * g for w, g in zip(wm, gam))
        S = sum(w * (g - y_pred) ** 2 for w, g in zip(wc, gam)) + self.s.r
        psi = sum(w * (c - x_pred) * (g - y_pred) for w, c, g in zip(wc, chi_pred, gam))
        # Eq. 20 with the tracking error as the innovation
        K = psi / S
        x_new = x_pred + K * e
        self.P = max(P_pred - K * psi, 1e-12)
        self.x = min(max(x_new, self.s.ki_min), self.s.ki_max)
        return self.x


@dataclass
class VoltageLimits:
    """Command limits: the amplifier input range and the PEA range referred to the input (/gain)."""

    amplifier_input_v: tuple = (0.0, 10.0)
    pea_v: tuple = (0.0, 150.0)
    amplifier_gain: float = 15.0

    @property
    def u_range(self) -> tuple:
        lo = max(self.amplifier_input_v[0], self.pea_v[0] / self.amplifier_gain)
        hi = min(self.amplifier_input_v[1], self.pea_v[1] / self.amplifier_gain)
        if not lo < hi:
            raise ValueError("voltage limits leave no admissible command range")
        return lo, hi


class FeedbackController:
    """step(y_d, u_ff, d) -> (u, u_fb, e, Ki) with the mode switch, voltage limits and NaN handling."""

    def __init__(self, sample_rate_hz: float, mode: str = "FF+PID+UKF", gains: PIDGains | None = None,
                 ukf: UKFSettings | None = None, limits: VoltageLimits | None = None):
        self.fs = float(sample_rate_hz)
        self.gains = (gains or PIDGains()).validate()
        self.pid = PID(self.gains, self.fs)
        self.ukf_settings = (ukf or UKFSettings()).validate()
        self.ukf = UKFIntegralGain(self.ukf_settings, self.gains.ki)
        self.limits = limits or VoltageLimits()
        self.u_min, self.u_max = self.limits.u_range
        if mode not in MODES:
            raise ValueError(f"unknown mode '{mode}' (one of {', '.join(MODES)})")
        self.mode = mode
        self.u = self.u_min
        self.u_fb = 0.0
        self.e = 0.0
        self.nonfinite_count = 0
        self.saturated_count = 0

    # --- parameters -------------------------------------------------------------------------------
    def set_mode(self, mode: str):
        """Takes effect at the next step(); bumpless into PID modes (integral back-calculated)."""
        if mode not in MODES:
            raise ValueError(f"unknown mode '{mode}' (one of {', '.join(MODES)})")
        if mode == self.mode:
            self.__dict__.pop("_pending_mode", None)     # cancels an earlier request not yet applied
            return
        self._pending_mode = mode

    def set_gains(self, gains: PIDGains):
        gains.validate()
        self.gains = gains
        self.pid.g = gains
        if self.mode != "FF+PID+UKF":
            self.ukf.reset(gains.ki)

    @property
    def ki(self) -> float:
        return self.ukf.x if self.mode == "FF+PID+UKF" else self.gains.ki

    def _apply_pending_mode(self, u_ff: float, e: float):
        mode = self.__dict__.pop("_pending_mode", None)
        if mode is None:
            return False
        old_u = self.u
        self.mode = mode
        if mode == "FF+PID+UKF":
            self.ukf.reset(self.gains.ki)      # the filter restarts from the configured Ki and P0
        if mode != "FF":
            # bumpless transfer: choose the integral so that the first new command equals the last one
            base = 0.0 if mode == "FB" else u_ff
            ki = self.ki
            if ki > 0:
                # step() then adds e T to the integral before forming Kp e + Ki I
                self.pid.integral = (old_u - base - self.gains.kp * e) / ki - e * self.pid.T
            self.pid.e_prev = None
        return True

    def reset(self):
        self.pid.reset()
        self.ukf.reset(self.gains.ki)
        self.u = self.u_min
        self.u_fb = 0.0

    # --- one sample ---------------------------------------------------------------------------
    def step(self, y_d: float, u_ff: float, d: float):
        if not (math.isfinite(d) and math.isfinite(y_d) and math.isfinite(u_ff)):
            # a bad sample is never passed on: hold the last command
            self.nonfinite_count += 1
            return self.u, self.u_fb, self.e, self.ki
        e = y_d - d                                   # e = y_d - d (seed 000 §3.2)
        switched = self._apply_pending_mode(u_ff, e)
        mode = self.mode
        if mode == "FF":
            u_fb = 0.0
            self.pid.e_prev = e
            u = u_ff
        else:
            self.pid.accumulate(e)                    # I_k includes e_k (Eq. 16: sum to k)
            if mode == "FF+PID+UKF" and not switched:
                # (on the switching sample the transferred integral assumes the initial Ki: bumpless)
                ki = self.ukf.update(self.gains.kp, e, self.pid.integral)   # Eqs. 17–20
            elif mode == "FF+PID+UKF":
                ki = self.ukf.x
            else:
                ki = self.gains.ki
            u_fb = self.pid.output(e, ki)             # Eq. 21 / Eq. 22
            u = u_fb if mode == "FB" else u_ff + u_fb
        # voltage limits, always enforced; conditional integration against wind-up
        if u > self.u_max or u < self.u_min:
            self.saturated_count += 1
            if mode != "FF" and ((u > self.u_max and e > 0) or (u < self.u_min and e < 0)):
                self.pid.integral -= e * self.pid.T
            u = self.u_max if u > self.u_max else self.u_min
        self.u, self.u_fb, self.e = u, u_fb, e
        return u, u_fb, e, self.ki


def _rows(vals) -> np.ndarray:
    return np.asarray(vals, dtype=float)


_FB, _PID, _UKF = (MODE_CODES[m] for m in ("FB", "FF+PID", "FF+PID+UKF"))


class FeedbackBatch:
    """The batch path of FeedbackController: ``step`` for B rows at once, each row with its own gains,
    limits and UKF settings and a fixed mode (no switching) — the offline grid of seed 000 Table 3.
    Written out on (B,) arrays in the same operation order as FeedbackController.step and
    UKFIntegralGain.update (Eqs. 16–20), so each row gives the scalar core's numbers (test_table3).

    The rows must come sorted by mode (FF, FB, FF+PID, FF+PID+UKF): each mode's arithmetic then runs on
    its own contiguous slice, with no masks.
    """

    def __init__(self, fbs):
        self.mode = _rows([MODE_CODES[f.mode] for f in fbs])
        if np.any(np.diff(self.mode) < 0):
            raise ValueError("feedback rows must be sorted by mode")
        B = len(fbs)
        self.a = int(np.searchsorted(self.mode, _FB))      # [0, a) FF, [a, b) FB, [b, c) FF+PID, [c, B) UKF
        self.b = int(np.searchsorted(self.mode, _PID))
        self.c = int(np.searchsorted(self.mode, _UKF))
        self.B = B
        self.kp = _rows([f.gains.kp for f in fbs])
        self.ki = _rows([f.gains.ki for f in fbs])
        self.kd = _rows([f.gains.kd for f in fbs])
        self.T = _rows([f.pid.T for f in fbs])
        self.u_min = _rows([f.u_min for f in fbs])
        self.u_max = _rows([f.u_max for f in fbs])
        u = fbs[self.c:]                                    # the UKF rows
        self.lam1 = _rows([f.ukf.l + f.ukf.lam for f in u])
        self.wm = [_rows([f.ukf.wm[i] for f in u]) for i in range(3)]
        self.wc = [_rows([f.ukf.wc[i] for f in u]) for i in range(3)]
        self.q = _rows([f.ukf.s.q for f in u])
        self.r = _rows([f.ukf.s.r for f in u])
        self.ki_min = _rows([f.ukf.s.ki_min for f in u])
        self.ki_max = _rows([f.ukf.s.ki_max for f in u])
        self.x = _rows([f.ukf.x for f in u])
        self.P = _rows([f.ukf.P for f in u])
        self.kp_u = self.kp[self.c:]
        self.integral = _rows([f.pid.integral for f in fbs])
        self.e_prev = None
        self.ki_out = self.ki.copy()
        for f in fbs:
            if "_pending_mode" in f.__dict__ or f.pid.e_prev is not None or f.pid.integral != 0.0:
                raise ValueError("feedback core is not fresh (FeedbackBatch starts from a new controller)")

    def _ukf(self, e, I):
        """UKFIntegralGain.update (Eqs. 17–20), same operation order, on the UKF rows."""
        wm0, wm1, wm2 = self.wm
        wc0, wc1, wc2 = self.wc
        x = self.x
        spread = np.sqrt(self.lam1 * self.P)
        c0, c1, c2 = x, x + spread, x - spread
        xp = wm0 * c0 + wm1 * c1 + wm2 * c2
        d0, d1, d2 = c0 - xp, c1 - xp, c2 - xp
        Pp = wc0 * d0 ** 2 + wc1 * d1 ** 2 + wc2 * d2 ** 2 + self.q
        kpe = self.kp_u * e
        g0, g1, g2 = kpe + c0 * I, kpe + c1 * I, kpe + c2 * I
        yp = wm0 * g0 + wm1 * g1 + wm2 * g2
        h0, h1, h2 = g0 - yp, g1 - yp, g2 - yp
        S = wc0 * h0 ** 2 + wc1 * h1 ** 2 + wc2 * h2 ** 2 + self.r
        psi = wc0 * d0 * h0 + wc1 * d1 * h1 + wc2 * d2 * h2
        K = psi / S
        x_new = xp + K * e
        self.P = np.maximum(Pp - K * psi, 1e-12)
        self.x = np.minimum(np.maximum(x_new, self.ki_min), self.ki_max)
        return self.x

    def step(self, y_d, u_ff, d):
        a, b, c = self.a, self.b, self.c
        e = y_d - d
        T = self.T
        I = self.integral
        I[a:] += e[a:] * T[a:]                              # I_k includes e_k (every mode but FF)
        ki = self.ki_out
        if c < self.B:
            ki[c:] = self._ukf(e[c:], I[c:])
        de = 0.0 if self.e_prev is None else (e[a:] - self.e_prev[a:]) / T[a:]
        self.e_prev = e
        u_fb = np.zeros(self.B)
        u_fb[a:] = self.kp[a:] * e[a:] + ki[a:] * I[a:] + self.kd[a:] * de
        u = u_fb.copy()                                     # FB rows: u = u_fb
        u[:a] = u_ff[:a]                                    # FF rows: u = u_ff
        u[b:] += u_ff[b:]                                   # FF+PID rows: u = u_ff + u_fb
        hi = u > self.u_max
        lo = u < self.u_min
        if np.count_nonzero(hi) or np.count_nonzero(lo):    # limits; conditional integration
            wind = (hi & (e > 0)) | (lo & (e < 0))
            wind[:a] = False
            I[wind] -= e[wind] * T[wind]
            u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        return u, u_fb, e, ki.copy()
