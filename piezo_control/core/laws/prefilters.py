"""Feed-forward prefilters (reference [µm] -> the reference the inverse sees [µm]).

``lead``: seed 000's lead (Eqs. 10–15): the reference advanced by the phase lag of the stage's linear
dynamics at the trajectory frequency (``piezo_control.core.feedforward``, where the equations live).
``fxnlms``: seed 004's adaptive inverse controller C(z), an FIR filter updated by filtered-x NLMS with an
on-line estimate of the secondary path (Eqs. 6–10; ``piezo_control.core.models.adaptive``, where the
equations live).  The first law that reads the measured displacement (``needs_measurement``).
``none``: pass-through.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..models.adaptive import MU_PAPER, P_DEFAULT, FxNLMS
from ..models.linear import DiscreteCascade
from .base import PREFILTERS, Prefilter


def lead_time_shift(frequency_hz: float, systems, *rest, include_zoh: bool = True) -> float:
    """Eq. 11 time shift (s) at the trajectory frequency, plus T/2 for the zero-order hold.

    Parameters
    ----------
    frequency_hz : float
        The trajectory frequency (omega of Eq. 10 / 2 pi); 0 gives the omega -> 0 limit (chirp).
    systems : sequence
        The stage's linear blocks (G_VA, G_PEA in seed 000), each with ``phase_lag(omega)`` (Eq. 10)
        and ``group_delay_dc()`` (its omega -> 0 limit; models.linear's SecondOrder and LinearSystem).
    sample_rate_hz, include_zoh
        Add half a sample for the DAC's zero-order hold (see feedforward's docstring).

    Returns
    -------
    float
        dt = sum_i phi_i(omega) / omega (s).

    ``lead_time_shift(f, amplifier, pea, sample_rate_hz[, include_zoh])`` (seed 000's two blocks) is
    accepted too.
    """
    rest = list(rest)
    if hasattr(systems, "phase_lag"):            # the seed-000 form: amplifier, pea, ...
        systems = [systems, rest.pop(0)]
    sample_rate_hz = rest.pop(0) if rest else None
    if rest:
        include_zoh = rest.pop(0)
    if frequency_hz <= 0:
        # omega -> 0 limit of Eq. 11: the group delay of each block (2 zeta / wn for a second order)
        dt = sum(g.group_delay_dc() for g in systems)
    else:
        w = 2 * math.pi * frequency_hz
        dt = sum(float(g.phase_lag(w)) for g in systems) / w
    if include_zoh and sample_rate_hz:
        dt += 0.5 / sample_rate_hz
    return dt


def _lagrange_weights(x: float, nodes) -> list:
    w = []
    for j, xj in enumerate(nodes):
        p = 1.0
        for m, xm in enumerate(nodes):
            if m != j:
                p *= (x - xm) / (xj - xm)
        w.append(p)
    return w


class LeadCompensator:
    """y_dp[k] = y_d(kT + dt) from the samples y_d[0..k] (see module docstring for the method)."""

    def __init__(self, sample_rate_hz: float, shift_s: float, period_s: float | None = None, enabled: bool = True):
        self.fs = float(sample_rate_hz)
        self.enabled = enabled
        self.configure(shift_s, period_s)

    def configure(self, shift_s: float, period_s: float | None):
        if not math.isfinite(shift_s) or shift_s < 0:
            raise ValueError("lead shift must be a finite time >= 0")
        self.shift = shift_s * self.fs                       # samples
        self.period = None if period_s is None else period_s * self.fs
        n = int(math.ceil(self.period)) + 4 if self.period else 3
        self.hist = deque(maxlen=max(n, 3))
        self._extrap_w = _lagrange_weights(self.shift, [0.0, -1.0, -2.0])
        if self.period:
            # read at fractional lag D = period - shift samples back (shift reduced modulo the period)
            D = self.period - (self.shift % self.period)
            if D < 1.0:
                D += self.period
            i0 = int(math.floor(D))
            # nodes at lags i0-1, i0, i0+1, i0+2 (lag = samples back), evaluate at lag D
            self._lags = [i0 - 1, i0, i0 + 1, i0 + 2]
            self._interp_w = _lagrange_weights(-D, [-float(L) for L in self._lags])
            self._need = i0 + 3
        else:
            self._lags = None

    def reset(self):
        self.hist.clear()

    def step(self, y: float) -> float:
        h = self.hist
        h.appendleft(float(y))
        if not self.enabled or self.shift == 0.0:
            return float(y)
        if self._lags is not None and len(h) >= self._need:
            return sum(w * h[L] for w, L in zip(self._interp_w, self._lags))
        if len(h) >= 3:
            w = self._extrap_w
            return w[0] * h[0] + w[1] * h[1] + w[2] * h[2]
        return float(y)

    def run_fresh(self, y: np.ndarray) -> np.ndarray:
        """``step`` over a whole run from the empty history, vectorised in time (same weights, same three
        cases: one-period-back interpolation, quadratic extrapolation during the first period,
        pass-through); the batch engine's path, equal to the sample loop (test_table3)."""
        y = np.asarray(y, dtype=float)
        if len(self.hist):
            return np.array([self.step(v) for v in y])
        if not self.enabled or self.shift == 0.0:
            return y.copy()
        n = y.size
        k = np.arange(n)
        have = np.minimum(k + 1, self.hist.maxlen)  # samples in the history at sample k
        out = y.copy()
        w = self._extrap_w
        ex = have >= 3
        ke = k[ex]
        out[ex] = w[0] * y[ke] + w[1] * y[ke - 1] + w[2] * y[ke - 2]
        if self._lags is not None:
            per = have >= self._need
            kp = k[per]
            acc = 0.0
            for wj, L in zip(self._interp_w, self._lags):
                acc = acc + wj * y[kp - L]
            out[per] = acc
        return out


@PREFILTERS.register("lead")
class LeadPrefilter(Prefilter):
    """y_dp(t) = y_d(t + dt), dt from Eq. 11 over ``systems`` (each with ``phase_lag(omega)``)."""

    def __init__(self, systems, sample_rate_hz: float, enabled: bool = True, include_zoh: bool = True):
        self.systems = list(systems)
        self.fs = float(sample_rate_hz)
        self.include_zoh = bool(include_zoh)
        self.lead = LeadCompensator(self.fs, 0.0, None, enabled=enabled)
        self.shape, self.frequency_hz = "sine", 100.0
        self.set_trajectory("sine", 100.0)

    def set_trajectory(self, shape: str, frequency_hz: float) -> None:
        """Recompute the Eq. 11 shift for the trajectory now being tracked."""
        self.shape, self.frequency_hz = shape, float(frequency_hz)
        if shape in ("step", "staircase", "square"):
            shift, period = 0.0, None           # an edge cannot be anticipated causally
        elif shape in ("chirp", "exp_chirp"):
            shift, period = lead_time_shift(0.0, self.systems, self.fs, self.include_zoh), None
        else:
            shift = lead_time_shift(self.frequency_hz, self.systems, self.fs, self.include_zoh)
            period = 1.0 / self.frequency_hz
        enabled = self.lead.enabled
        self.lead.configure(shift, period)
        self.lead.enabled = enabled
        self.shift_s = shift

    def set_include_zoh(self, include: bool) -> None:
        self.include_zoh = bool(include)
        self.set_trajectory(self.shape, self.frequency_hz)

    def set_enabled(self, enabled: bool) -> None:
        self.lead.enabled = bool(enabled)

    @property
    def enabled(self) -> bool:
        return self.lead.enabled

    def reset(self):
        self.lead.reset()

    def step(self, y: float) -> float:
        return self.lead.step(y)

    def run(self, ys) -> np.ndarray:
        return self.lead.run_fresh(np.asarray(ys, dtype=float))


@PREFILTERS.register("none")
class NoPrefilter(Prefilter):
    """y_dp = y_d."""

    def __init__(self, systems=(), sample_rate_hz: float = 1.0, enabled: bool = True, include_zoh: bool = True):
        pass

    def step(self, y: float) -> float:
        return float(y)

    def run(self, ys) -> np.ndarray:
        return np.asarray(ys, dtype=float).copy()


def path_start(systems, sample_rate_hz: float, n: int) -> np.ndarray:
    """v0 for ``FxNLMS``: h(1..n), the response of the cascade of ``systems`` to a unit pulse, through the
    plant's own zero-order-hold discretisation (``models.linear.DiscreteCascade``, whose ``step(u_k)`` is the
    output at k + 1): y(k) = sum_i v_i u(k-1-i)."""
    pulse = np.zeros(n)
    pulse[0] = 1.0
    return DiscreteCascade(list(systems), sample_rate_hz).run(pulse)[:, -1].copy()


#: the fxnlms prefilter's options (feedforward.adaptive_* parameters, params.py) and their defaults
FXNLMS_OPTIONS = {"taps": 32, "path_taps": 32, "mu_c": MU_PAPER, "mu_m": MU_PAPER, "regularisation": P_DEFAULT,
                  "weight_max": 10.0, "output_limits": None, "divergence_rms": math.inf, "divergence_window": 200}


@PREFILTERS.register("fxnlms")
class FxNLMSPrefilter(Prefilter):
    """u = C(z) y_d with C adapted by filtered-x NLMS from the measured displacement (seed 004 Eqs. 6–10).

    ``options`` (the feedforward's ``adaptive_*`` parameters): taps (N of C), path_taps (N of the path
    estimate), mu_c, mu_m, regularisation (p), weight_max, output_limits ([lo, hi] of the displacement the
    inverse accepts; default: the inverse's range, ``set_output_limits``), divergence_rms,
    divergence_window.  Disabled (``feedforward.lead`` false), it passes the reference through and neither
    adapts nor advances.  ``reset()`` restarts C and the path estimate from their initial weights."""

    needs_measurement = True

    def __init__(self, systems=(), sample_rate_hz: float = 1.0, enabled: bool = True, include_zoh: bool = True,
                 **options):
        unknown = sorted(set(options) - set(FXNLMS_OPTIONS))
        if unknown:
            raise ValueError(f"fxnlms: unknown option(s) {', '.join(unknown)} (known: {', '.join(FXNLMS_OPTIONS)})")
        o = dict(FXNLMS_OPTIONS, **options)
        lim = (-math.inf, math.inf) if o["output_limits"] is None else tuple(o["output_limits"])
        v0 = path_start(systems, sample_rate_hz, int(o["path_taps"])) if systems else None
        self.core = FxNLMS(n_c=o["taps"], n_m=o["path_taps"], mu_c=o["mu_c"], mu_m=o["mu_m"], p=o["regularisation"],
                           v0=v0, w_max=o["weight_max"], u_limits=lim, divergence_rms=o["divergence_rms"],
                           divergence_window=o["divergence_window"])
        self.enabled = bool(enabled)

    def set_output_limits(self, lo: float, hi: float) -> None:
        """The displacement range the inverse accepts (the model's), unless the options gave one."""
        if self.core.u_lo == -math.inf and self.core.u_hi == math.inf:
            if not lo < hi:
                raise ValueError(f"fxnlms: output limits need low < high (got {lo}, {hi})")
            self.core.u_lo, self.core.u_hi = float(lo), float(hi)

    def set_enabled(self, enabled: bool) -> None:
        self.enabled = bool(enabled)

    def reset(self):
        self.core.reset()

    def step(self, y: float) -> float:
        raise ValueError("the fxnlms prefilter adapts to the measured displacement: step it with step_measured")

    def step_measured(self, y: float, d: float) -> float:
        if not self.enabled:
            return float(y)
        return self.core.step(y, d)

    def run(self, ys) -> np.ndarray:
        raise ValueError("the fxnlms prefilter's output depends on the loop: it has no open-loop run")

    @property
    def status(self) -> str:
        return self.core.status[0]
