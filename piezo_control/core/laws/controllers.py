"""Feedback laws of seed 000 §3.2 as registered controllers: ``none``, ``pid`` (Eq. 21/22), ``pid_ukf``
(Eqs. 16–22: the PID whose integral gain is the state of an unscented Kalman filter).

The equations are here: ``PID`` (Eq. 22) and ``UKFIntegralGain`` (Eqs. 16–20; the choices where the
paper is ambiguous are listed in ``piezo_control.core.feedback``'s docstring).  The controller classes
give them the interface of laws/base.py and a batch path over rows — written on (B,) arrays in the
same operation order as the scalar code, so each row gives the scalar core's numbers (test_table3).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .base import CONTROLLERS, Controller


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



def gains_from(p: dict) -> PIDGains:
    return PIDGains(float(p.get("kp", 0.8)), float(p.get("ki", 500.0)), float(p.get("kd", 0.0))).validate()


def ukf_from(p: dict) -> UKFSettings:
    d = UKFSettings()
    return UKFSettings(sigma=p.get("ukf_sigma", d.sigma), vartheta=p.get("ukf_vartheta", d.vartheta),
                       kappa=p.get("ukf_kappa", d.kappa), q=p.get("ukf_q", d.q), r=p.get("ukf_r", d.r),
                       p0=p.get("ukf_p0", d.p0), ki_min=p.get("ki_min", d.ki_min),
                       ki_max=p.get("ki_max", d.ki_max)).validate()


def _rows(vals) -> np.ndarray:
    return np.asarray(vals, dtype=float)


@CONTROLLERS.register("none")
class NoController(Controller):
    """u_fb = 0 (seed 000's FF mode: the feed-forward alone)."""

    code = 0

    def __init__(self, p: dict, fs: float):
        self.gains = gains_from(p)

    @property
    def ki(self) -> float:
        return self.gains.ki          # what /piezo/integral_gain shows in FF: the configured Ki

    def step(self, e: float) -> float:
        return 0.0

    def set_params(self, p: dict) -> None:
        self.gains = gains_from(p)

    @classmethod
    def batch(cls, rows):
        return _NoneBatch(rows)


class _NoneBatch:
    def __init__(self, rows):
        self.ki = _rows([r.gains.ki for r in rows])
        self.zero = np.zeros(len(rows))

    def step(self, e):
        return self.zero.copy(), self.ki.copy()

    def unwind(self, mask, e):
        pass


@CONTROLLERS.register("pid")
class PIDController(Controller):
    """u_fb = Kp e + Ki ∫e dt + Kd de/dt (seed 000 Eq. 22), conditional integration against wind-up."""

    code = 1
    integrating = True

    def __init__(self, p: dict, fs: float):
        self.gains = gains_from(p)
        self.pid = PID(self.gains, fs)

    def reset(self):
        self.pid.reset()

    @property
    def ki(self) -> float:
        return self.gains.ki

    def _gain(self, e: float) -> float:
        return self.gains.ki

    def step(self, e: float) -> float:
        self.pid.accumulate(e)                    # I_k includes e_k (Eq. 16: sum to k)
        return self.pid.output(e, self._gain(e))  # Eq. 21 / Eq. 22

    def unwind(self, e: float) -> None:
        self.pid.integral -= e * self.pid.T

    def transfer(self, target: float, e: float) -> None:
        """Bumpless: the integral such that the next step(e) returns ``target`` (step adds e T first)."""
        ki = self.ki
        if ki > 0:
            self.pid.integral = (target - self.gains.kp * e) / ki - e * self.pid.T
        self.pid.e_prev = None

    def set_params(self, p: dict) -> None:
        self.gains = gains_from(p)
        self.pid.g = self.gains

    @classmethod
    def batch(cls, rows):
        return PIDBatch(rows)


class PIDBatch:
    """PIDController.step for B rows (per-row gains), fresh controllers."""

    def __init__(self, rows):
        for r in rows:
            if r.pid.e_prev is not None or r.pid.integral != 0.0:
                raise ValueError("feedback core is not fresh (a batch starts from a new controller)")
        self.kp = _rows([r.gains.kp for r in rows])
        self.ki = _rows([r.gains.ki for r in rows])
        self.kd = _rows([r.gains.kd for r in rows])
        self.T = _rows([r.pid.T for r in rows])
        self.integral = np.zeros(len(rows))
        self.e_prev = None

    def _gain(self, e, I):
        return self.ki

    def step(self, e):
        I = self.integral
        I += e * self.T
        ki = self._gain(e, I)
        de = 0.0 if self.e_prev is None else (e - self.e_prev) / self.T
        self.e_prev = e
        return self.kp * e + ki * I + self.kd * de, ki.copy()

    def unwind(self, mask, e):
        self.integral[mask] -= e[mask] * self.T[mask]


@CONTROLLERS.register("pid_ukf")
class PIDUKFController(PIDController):
    """The PID whose integral gain is tuned on line by a scalar UKF (seed 000 Eqs. 16–20)."""

    code = 2

    def __init__(self, p: dict, fs: float):
        super().__init__(p, fs)
        self.ukf = UKFIntegralGain(ukf_from(p), self.gains.ki)
        self._transferred = False

    def reset(self):
        super().reset()
        self.ukf.reset(self.gains.ki)

    @property
    def ki(self) -> float:
        return self.ukf.x

    def _gain(self, e: float) -> float:
        if self._transferred:
            # on the switching sample the transferred integral assumes the initial Ki: bumpless
            self._transferred = False
            return self.ukf.x
        return self.ukf.update(self.gains.kp, e, self.pid.integral)   # Eqs. 17–20

    def transfer(self, target: float, e: float) -> None:
        self.ukf.reset(self.gains.ki)      # the filter restarts from the configured Ki and P0
        super().transfer(target, e)
        self._transferred = True

    @classmethod
    def batch(cls, rows):
        return PIDUKFBatch(rows)


class PIDUKFBatch(PIDBatch):
    """UKFIntegralGain.update (Eqs. 17–20) on (B,) arrays, same operation order as the scalar filter."""

    def __init__(self, rows):
        super().__init__(rows)
        u = [r.ukf for r in rows]
        self.lam1 = _rows([f.l + f.lam for f in u])
        self.wm = [_rows([f.wm[i] for f in u]) for i in range(3)]
        self.wc = [_rows([f.wc[i] for f in u]) for i in range(3)]
        self.q = _rows([f.s.q for f in u])
        self.r = _rows([f.s.r for f in u])
        self.ki_min = _rows([f.s.ki_min for f in u])
        self.ki_max = _rows([f.s.ki_max for f in u])
        self.x = _rows([f.x for f in u])
        self.P = _rows([f.P for f in u])

    def _gain(self, e, I):
        wm0, wm1, wm2 = self.wm
        wc0, wc1, wc2 = self.wc
        x = self.x
        spread = np.sqrt(self.lam1 * self.P)
        c0, c1, c2 = x, x + spread, x - spread
        xp = wm0 * c0 + wm1 * c1 + wm2 * c2
        d0, d1, d2 = c0 - xp, c1 - xp, c2 - xp
        Pp = wc0 * d0 ** 2 + wc1 * d1 ** 2 + wc2 * d2 ** 2 + self.q
        kpe = self.kp * e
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

