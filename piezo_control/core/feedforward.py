"""Phase–hysteresis hybrid compensator of seed 000 §3.1 (Fig. 7): lead shift, then the direct inverse MPI.

Lead (Eqs. 10, 11, 13, 15): the lags of G_VA and G_PEA at the trajectory frequency omega give a time
shift ``dt = (phi_1 + phi_2) / omega``; the compensated trajectory is ``y_dp(t) = y_d(t + dt)``.
We add half a sample, ``T/2``: the DAC's zero-order hold lags like a delay of T/2 (phase omega T / 2),
exactly as the amplifier does, and the paper's Eq. 11 does not see it because Eqs. 8–9 are
continuous-time.  ``include_zoh=False`` gives the printed Eq. 11 alone.

How ``y_d(t + dt)`` is obtained from the sampled reference stream (the node sees only samples):
* periodic shapes (sine, triangle, multisine; Eqs. 13 and 15 are written for these): one period of
  history is kept and ``y_d(t + dt) = y_d(t + dt - T_period)`` is read from it with 4-point Lagrange
  interpolation — exact for any periodic signal, corners of the triangle included.  During the first
  period (and one period after a frequency change) a quadratic extrapolation is used instead.
* chirp: quadratic extrapolation by dt evaluated at the low-frequency limit of Eq. 11.
* step, staircase: no lead (a step cannot be anticipated causally); u_ff is the inverse model alone.

Inverse hysteresis (Eqs. 3–6 with the Table 2 direct-inverse parameters): the inverse MPI maps the
desired displacement to the intermediate variable W (seed 000 §2.4: "the d -> W relationship").  Eq. 22
writes ``u_ff = sat(H_PI(y_dp))``; since our inverse returns W, the command is W divided by the DC gains
k1 k2 of G_VA and G_PEA (Eqs. 8, 9), whose dynamics are handled by the lead.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI


def lead_time_shift(frequency_hz: float, amplifier: SecondOrder, pea: SecondOrder,
                    sample_rate_hz: float | None = None, include_zoh: bool = True) -> float:
    """Eq. 11 time shift (s) at the trajectory frequency, plus T/2 for the zero-order hold."""
    if frequency_hz <= 0:
        # omega -> 0 limit of Eq. 11: the group delay 2 zeta / wn of each second-order block
        dt = 2 * amplifier.damping / amplifier.natural_freq_rad_s + 2 * pea.damping / pea.natural_freq_rad_s
    else:
        w = 2 * math.pi * frequency_hz
        dt = (float(amplifier.phase_lag(w)) + float(pea.phase_lag(w))) / w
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


class PhaseHysteresisCompensator:
    """u_ff = inverse-MPI(lead(y_d)) / (k1 k2) (seed 000 Fig. 7, Eq. 22 feed-forward part)."""

    def __init__(self, amplifier: SecondOrder, pea: SecondOrder, inverse: MPIParams, sample_rate_hz: float,
                 lead: bool = True, include_zoh: bool = True):
        self.amplifier, self.pea = amplifier, pea
        self.fs = float(sample_rate_hz)
        self.inverse = ModifiedPI(inverse)
        self.dc_gain = amplifier.gain * pea.gain
        if not math.isfinite(self.dc_gain) or self.dc_gain <= 0:
            raise ValueError("amplifier and PEA gains must be positive")
        self.include_zoh = include_zoh
        self.lead = LeadCompensator(self.fs, 0.0, None, enabled=lead)
        self.shape, self.frequency_hz = "sine", 100.0
        self.set_trajectory("sine", 100.0)
        self.last = (0.0, 0.0)
        self.nonfinite_count = 0

    @classmethod
    def from_model(cls, model: dict, sample_rate_hz: float, lead: bool = True, include_zoh: bool = True):
        from piezo_control.core.modelfile import compensator_parts
        amp, pea, inv = compensator_parts(model)
        return cls(amp, pea, inv, sample_rate_hz, lead=lead, include_zoh=include_zoh)

    def set_trajectory(self, shape: str, frequency_hz: float):
        """Recompute the Eq. 11 shift for the trajectory now being tracked."""
        self.shape, self.frequency_hz = shape, float(frequency_hz)
        if shape in ("step", "staircase"):
            shift, period = 0.0, None
        elif shape == "chirp":
            shift, period = lead_time_shift(0.0, self.amplifier, self.pea, self.fs, self.include_zoh), None
        else:
            shift = lead_time_shift(self.frequency_hz, self.amplifier, self.pea, self.fs, self.include_zoh)
            period = 1.0 / self.frequency_hz
        enabled = self.lead.enabled
        self.lead.configure(shift, period)
        self.lead.enabled = enabled
        self.shift_s = shift

    def set_lead(self, enabled: bool):
        self.lead.enabled = bool(enabled)

    def reset(self):
        self.lead.reset()
        self.inverse.reset()
        self.last = (0.0, 0.0)

    def step(self, y_d: float):
        """Returns (u_ff [V], y_dp [µm]); a non-finite reference holds the last output."""
        if not math.isfinite(y_d):
            self.nonfinite_count += 1
            return self.last
        y_dp = self.lead.step(y_d)
        w = self.inverse.step(y_dp)
        self.last = (w / self.dc_gain, y_dp)
        return self.last

    def run(self, ys) -> tuple[np.ndarray, np.ndarray]:
        out = np.array([self.step(y) for y in np.asarray(ys, dtype=float)])
        return out[:, 0], out[:, 1]
