"""The feedback: a registered controller (core/laws/controllers.py) combined with the feed-forward, with
the voltage limits, anti-windup, bumpless switching and the NaN hold — seed 000 §3.2 (Eqs. 16–22).

``feedback.controller`` (none | pid | pid_ukf | a registered law) and ``feedback.combine``:
``sum`` u = u_ff + u_fb; ``feedback_only`` u = u_fb; ``series`` u = H^-1(u_fb), the model file's inverse
after the controller (whose output is then a virtual displacement in µm; seeds 002–004).
Seed 000's modes are names for combinations (``LEGACY_MODES``): FF = sum + none, FB = feedback_only +
pid, FF+PID = sum + pid, FF+PID+UKF = sum + pid_ukf; ``/piezo/mode`` carries their codes 0–3, and
``100 + 10 i_combine + controller.code`` for any other combination (``mode_code``).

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

from .laws import CONTROLLERS
from .laws.controllers import (PID, PIDGains, UKFIntegralGain, UKFSettings,  # noqa: F401  (re-exported)
                               gains_from, ukf_from)

MODES = ("FF", "FB", "FF+PID", "FF+PID+UKF")
MODE_CODES = {m: float(i) for i, m in enumerate(MODES)}
COMBINES = ("sum", "feedback_only", "series")
LEGACY_MODES = {"FF": ("sum", "none"), "FB": ("feedback_only", "pid"), "FF+PID": ("sum", "pid"),
                "FF+PID+UKF": ("sum", "pid_ukf")}
_LEGACY_BY_LAW = {v: k for k, v in LEGACY_MODES.items()}


def mode_name(combine: str, controller: str) -> str:
    """Seed 000's name of a combination where it has one, else 'combine+controller'."""
    return _LEGACY_BY_LAW.get((combine, controller), f"{combine}+{controller}")


def mode_code(combine: str, controller: str) -> float:
    """The /piezo/mode value: 0–3 for seed 000's modes, else 100 + 10 i_combine + the controller's code
    (0–8; 9 for a controller whose code is outside 0–8)."""
    name = _LEGACY_BY_LAW.get((combine, controller))
    if name is not None:
        return MODE_CODES[name]
    c = CONTROLLERS.get(controller).code
    return float(100 + 10 * COMBINES.index(combine) + (c if 0 <= c <= 8 else 9))


def describe_mode_code(code: float) -> str:
    """The law a /piezo/mode value names: seed 000's mode, 'combine+controller', or 'mode<code>'."""
    c = int(round(code))
    if 0 <= c < len(MODES):
        return MODES[c]
    if 100 <= c < 100 + 10 * len(COMBINES):
        combine, digit = COMBINES[(c - 100) // 10], (c - 100) % 10
        names = [n for n in CONTROLLERS.names() if CONTROLLERS.get(n).code == digit]
        if len(names) == 1:
            return f"{combine}+{names[0]}"
        return f"{combine}+controller{digit}"
    return f"mode{c}"


def law_of(mode: str | None = None, controller: str | None = None, combine: str | None = None) -> tuple:
    """(combine, controller) from a legacy mode or the two law parameters; ValueError with the reason."""
    if mode is not None:
        if mode not in LEGACY_MODES:
            raise ValueError(f"unknown mode '{mode}' (one of {', '.join(MODES)})")
        return LEGACY_MODES[mode]
    if combine not in COMBINES:
        raise ValueError(f"unknown combine '{combine}' (one of {', '.join(COMBINES)})")
    CONTROLLERS.get(controller)
    if combine == "series" and controller == "none":
        raise ValueError("combine: series needs a controller (the inverse acts on its output)")
    return combine, controller


def params_from(gains: PIDGains | None = None, ukf: UKFSettings | None = None) -> dict:
    g = (gains or PIDGains()).validate()
    u = (ukf or UKFSettings()).validate()
    return {"kp": g.kp, "ki": g.ki, "kd": g.kd, "ukf_sigma": u.sigma, "ukf_vartheta": u.vartheta,
            "ukf_kappa": u.kappa, "ukf_q": u.q, "ukf_r": u.r, "ukf_p0": u.p0, "ki_min": u.ki_min,
            "ki_max": u.ki_max}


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


def measurement_filter_alpha(p: dict) -> float:
    """Seed 001 Eq. 2's α from the parameters: 0 < α <= 1, 1 (the default) = no filter."""
    a = p.get("measurement_filter_alpha", 1.0)
    try:
        a = float(a)
    except (TypeError, ValueError):
        raise ValueError(f"measurement_filter_alpha must be a number in (0, 1] (got {a!r})") from None
    if not (math.isfinite(a) and 0.0 < a <= 1.0):
        raise ValueError(f"measurement_filter_alpha must be in (0, 1] (1: no filter; got {a})")
    return a


class FeedbackController:
    """step(y_d, u_ff, d) -> (u, u_fb, e, Ki): the controller law, the combination, the voltage limits
    (always enforced), conditional integration against wind-up, bumpless switching and the NaN hold.

    The measurement may pass through seed 001's first-order filter (Eq. 2) before the error is formed:
    ``d_f(l) = α d(l) + (1 - α) d_f(l - 1)``, ``e = y_d - d_f`` (``measurement_filter_alpha``; 1, the
    default, is no filter, so seed 000 is unchanged).  It starts at the first measurement (d_f(0) = d(0))
    and restarts on ``reset`` and when it is switched on at run time (from α = 1); ``e`` as returned (and
    published) is the error the controller sees.

    Parameters
    ----------
    sample_rate_hz : float
    mode : str, optional
        Seed 000's name of a (combine, controller) pair; ignored when ``controller`` is given.
    gains, ukf : PIDGains, UKFSettings, optional
        Seed 000's gains (the defaults of §4); or ``params``, the feedback node's parameter dict.
    limits : VoltageLimits
    controller, combine : str, optional
        The law by name (core/laws) and how it meets the feed-forward.
    inverse : laws.Inverse, optional
        The inverse placed after the controller, for ``combine: series``.
    """

    def __init__(self, sample_rate_hz: float, mode: str = "FF+PID+UKF", gains: PIDGains | None = None,
                 ukf: UKFSettings | None = None, limits: VoltageLimits | None = None,
                 controller: str | None = None, combine: str | None = None, params: dict | None = None,
                 inverse=None):
        self.fs = float(sample_rate_hz)
        self.params = dict(params) if params is not None else params_from(gains, ukf)
        self.gains = gains_from(self.params)
        ukf_from(self.params)                    # every law parameter is checked, whichever law runs now
        self.alpha = measurement_filter_alpha(self.params)
        self.d_f = None
        if controller is not None:
            combine, controller = law_of(controller=controller, combine=combine or "sum")
        else:
            combine, controller = law_of(mode=mode)
        if combine == "series" and inverse is None:
            raise ValueError("combine: series needs the model file's inverse (none given)")
        self.series_inverse = inverse
        self.combine, self.controller_name = combine, controller
        self.controller = CONTROLLERS.get(controller)(self.params, self.fs)
        self.limits = limits or VoltageLimits()
        self.u_min, self.u_max = self.limits.u_range
        self.u = self.u_min
        self.u_fb = 0.0
        self.e = 0.0
        self.nonfinite_count = 0
        self.saturated_count = 0
        self._pending = None

    @property
    def mode(self) -> str:
        return mode_name(self.combine, self.controller_name)

    @property
    def mode_code(self) -> float:
        return mode_code(self.combine, self.controller_name)

    # --- run-time parameters (params.py names these setters) ----------------------------------------
    def set_mode(self, mode: str):
        """Takes effect at the next step(); bumpless into modes with a controller (integral back-calculated)."""
        self.set_law(*law_of(mode=mode))

    def set_law(self, combine: str, controller: str):
        combine, controller = law_of(controller=controller, combine=combine)
        if combine == "series" and self.series_inverse is None:
            raise ValueError("combine: series needs the model file's inverse (this controller was built without)")
        law, current = (combine, controller), (self.combine, self.controller_name)
        if law == (self._pending or current):
            return                        # already running or already requested
        if controller != self.controller_name:
            self.check_controller(controller)
        self._pending = None if law == current else law   # back to the running law cancels a request

    def check_controller(self, controller: str) -> None:
        """ValueError with the reason if ``controller`` cannot be built from this feedback's parameters (a
        law that needs a file or a reference model it lacks): a run-time switch to it is refused in the
        parameter callback, before anything changes, instead of failing at the next sample."""
        CONTROLLERS.get(controller)(self.params, self.fs)

    def set_params(self, p: dict):
        """New gains (and the other law parameters) for the running controller."""
        new = dict(self.params, **p)
        self.gains = gains_from(new)              # raises before anything changes
        alpha = measurement_filter_alpha(new)
        self.params = new
        if alpha == 1.0:
            self.d_f = None                       # off: switched on again later, it restarts at that measurement
        self.alpha = alpha
        self.controller.set_params(new)

    def set_gains(self, gains: PIDGains):
        gains.validate()
        self.set_params({"kp": gains.kp, "ki": gains.ki, "kd": gains.kd})

    @property
    def ki(self) -> float:
        return self.controller.ki

    @property
    def pid(self):
        """The running law's PID state (seed 000's controllers), None for a law without one."""
        return getattr(self.controller, "pid", None)

    def _apply_pending(self, u_ff: float, e: float) -> bool:
        law, self._pending = self._pending, None
        if law is None:
            return False
        old_u, old_combine = self.u, self.combine
        combine, controller = law
        if controller != self.controller_name:
            self.controller = CONTROLLERS.get(controller)(self.params, self.fs)
        self.combine, self.controller_name = combine, controller
        if controller != "none" and "series" not in (combine, old_combine):
            # bumpless transfer: the state such that the first new command equals the last one
            # (into or out of series the command is not a sum: the controller restarts from rest)
            base = 0.0 if combine == "feedback_only" else u_ff
            self.controller.transfer(old_u - base, e)
        return True

    def reset(self):
        self.controller.reset()
        self.u = self.u_min
        self.u_fb = 0.0
        self.d_f = None

    # --- one sample ---------------------------------------------------------------------------
    def step(self, y_d: float, u_ff: float, d: float):
        if not (math.isfinite(d) and math.isfinite(y_d) and math.isfinite(u_ff)):
            # a bad sample is never passed on: hold the last command
            self.nonfinite_count += 1
            return self.u, self.u_fb, self.e, self.ki
        if self.alpha != 1.0:                         # seed 001 Eq. 2
            d = d if self.d_f is None else self.alpha * d + (1.0 - self.alpha) * self.d_f
            self.d_f = d
        e = y_d - d                                   # e = y_d - d (seed 000 §3.2)
        self._apply_pending(u_ff, e)
        ctl = self.controller
        # a law that needs the reference and the measurement apart (seed 003's hac, mrac) gets them
        u_fb = ctl.step_signals(y_d, d) if ctl.needs_signals else ctl.step(e)
        if not math.isfinite(u_fb):                   # a law that fails never reaches the amplifier
            self.nonfinite_count += 1
            ctl.reset()
            return self.u, self.u_fb, self.e, self.ki
        combine = self.combine
        if combine == "sum":
            u = u_ff + u_fb
        elif combine == "feedback_only":
            u = u_fb
        else:
            u = self.series_inverse.step(u_fb)
        # voltage limits, always enforced; conditional integration against wind-up
        if u > self.u_max or u < self.u_min:
            self.saturated_count += 1
            if ctl.integrating and ((u > self.u_max and e > 0) or (u < self.u_min and e < 0)):
                ctl.unwind(e)
            u = self.u_max if u > self.u_max else self.u_min
        self.u, self.u_fb, self.e = u, u_fb, e
        return u, u_fb, e, self.ki


class FeedbackBatch:
    """The batch path of FeedbackController: ``step`` for B rows at once, each row with its own law,
    gains and limits, fixed from sample 0 (no switching) — the offline grid of seed 000 Table 3.  Rows of
    one (controller, combine) run that controller's own batch path; the combination, the limits and the
    anti-windup are the scalar step's, in the same operation order, so each row gives its numbers."""

    def __init__(self, fbs):
        self.B = len(fbs)
        for f in fbs:
            if f._pending is not None:
                raise ValueError("feedback core is not fresh (FeedbackBatch starts from a new controller)")
        groups: dict = {}
        for i, f in enumerate(fbs):
            groups.setdefault((f.controller_name, f.combine), []).append(i)
        self.groups = []
        for (name, combine), idx in groups.items():
            rows = [fbs[i].controller for i in idx]
            inv = None
            if combine == "series":
                inv = type(fbs[idx[0]].series_inverse).batch([fbs[i].series_inverse for i in idx])
            self.groups.append((np.asarray(idx), combine, type(rows[0]).batch(rows),
                                type(rows[0]).integrating, inv))
        self.mode = np.asarray([f.mode_code for f in fbs], dtype=float)
        self.u_min = np.asarray([f.u_min for f in fbs], dtype=float)
        self.u_max = np.asarray([f.u_max for f in fbs], dtype=float)
        self.alpha = np.asarray([f.alpha for f in fbs], dtype=float)
        self.filtered = bool(np.any(self.alpha != 1.0))
        self.d_f = None

    def step(self, y_d, u_ff, d):
        if self.filtered:                             # seed 001 Eq. 2, rows with alpha = 1 unchanged
            a = self.alpha
            d = d if self.d_f is None else np.where(a != 1.0, a * d + (1.0 - a) * self.d_f, d)
            self.d_f = d
        e = y_d - d
        u_fb = np.empty(self.B)
        u = np.empty(self.B)
        ki = np.empty(self.B)
        for idx, combine, ctl, _, inv in self.groups:
            if getattr(ctl, "needs_signals", False):
                ufb_g, ki_g = ctl.step_signals(y_d[idx], d[idx])
            else:
                ufb_g, ki_g = ctl.step(e[idx])
            u_fb[idx] = ufb_g
            ki[idx] = ki_g
            if combine == "sum":
                u[idx] = u_ff[idx] + ufb_g
            elif combine == "feedback_only":
                u[idx] = ufb_g
            else:
                u[idx] = inv.step(ufb_g)
        hi = u > self.u_max
        lo = u < self.u_min
        if np.count_nonzero(hi) or np.count_nonzero(lo):    # limits; conditional integration
            wind = (hi & (e > 0)) | (lo & (e < 0))
            for idx, _, ctl, integrating, _ in self.groups:
                if integrating:
                    m = wind[idx]
                    if m.any():
                        ctl.unwind(m, e[idx])
            u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        return u, u_fb, e, ki
