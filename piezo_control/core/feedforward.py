"""The feed-forward: a prefilter, then an inverse (each a registered law, core/laws/), with NaN hold.

Seed 000 §3.1 (Fig. 7) is ``prefilter: lead`` + ``inverse: mpi``: the phase–hysteresis hybrid
compensator, lead shift then the direct inverse MPI.  The equations live with the laws
(``laws/prefilters.py``: Eqs. 10–15; ``laws/inverses.py``: Eqs. 3–6); what follows documents them.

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
* chirp, exp_chirp: quadratic extrapolation by dt evaluated at the low-frequency limit of Eq. 11.
* step, staircase, square: no lead (an edge cannot be anticipated causally); u_ff is the inverse alone.

Inverse hysteresis (Eqs. 3–6 with the Table 2 direct-inverse parameters): the inverse MPI maps the
desired displacement to the intermediate variable W (seed 000 §2.4: "the d -> W relationship").  Eq. 22
writes ``u_ff = sat(H_PI(y_dp))``; since our inverse returns W, the command is W divided by the DC gains
k1 k2 of G_VA and G_PEA (Eqs. 8, 9), whose dynamics are handled by the lead.
"""
from __future__ import annotations

import math

import numpy as np

from .laws import INVERSES, PREFILTERS
from .laws.inverses import MPIInverse, build_inverse
from .laws.prefilters import LeadCompensator, LeadPrefilter, lead_time_shift  # noqa: F401  (re-exported)
from .modelfile import as_spec
from .models.linear import SecondOrder
from .models.prandtl_ishlinskii import MPIParams


class Feedforward:
    """u_ff = inverse(prefilter(y_d)) (seed 000 Fig. 7, the feed-forward part of Eq. 22).

    Parameters
    ----------
    prefilter : laws.Prefilter
    inverse : laws.Inverse
    """

    def __init__(self, prefilter, inverse):
        self.prefilter, self.inverse = prefilter, inverse
        self.last = (0.0, 0.0)
        self.nonfinite_count = 0

    # --- run-time parameters (params.py names these setters) ----------------------------------------
    def set_trajectory(self, shape: str, frequency_hz: float):
        """The trajectory now being tracked (omega of Eq. 10 for the lead)."""
        self.prefilter.set_trajectory(shape, frequency_hz)

    def set_lead(self, enabled: bool):
        self.prefilter.set_enabled(bool(enabled))

    def set_include_zoh(self, include: bool):
        if hasattr(self.prefilter, "set_include_zoh"):
            self.prefilter.set_include_zoh(include)

    @property
    def shift_s(self) -> float:
        return self.prefilter.shift_s

    @property
    def lead(self):
        """The lead compensator of a ``lead`` prefilter (None for other prefilters)."""
        return getattr(self.prefilter, "lead", None)

    def reset(self):
        self.prefilter.reset()
        self.inverse.reset()
        self.last = (0.0, 0.0)

    @property
    def needs_measurement(self) -> bool:
        """True when the prefilter adapts to the loop: ``step`` then needs the sample's measured displacement."""
        return bool(getattr(self.prefilter, "needs_measurement", False))

    def step(self, y_d: float, d: float | None = None):
        """Returns (u_ff [V], y_dp [µm]); a non-finite reference holds the last output.  ``d``: the measured
        displacement of the same sample, for a prefilter that needs it (else ignored)."""
        if not math.isfinite(y_d):
            self.nonfinite_count += 1
            return self.last
        if self.needs_measurement:
            if d is None:
                raise ValueError(f"the {self.prefilter_name} prefilter needs the measured displacement")
            y_dp = self.prefilter.step_measured(y_d, d)
        else:
            y_dp = self.prefilter.step(y_d)
        self.last = (self.inverse.step(y_dp), y_dp)
        return self.last

    @property
    def prefilter_name(self) -> str:
        return getattr(self.prefilter, "type_name", type(self.prefilter).__name__)

    def run(self, ys) -> tuple[np.ndarray, np.ndarray]:
        if self.needs_measurement:
            raise ValueError(f"the {self.prefilter_name} prefilter depends on the loop: run the loop (engine)")
        out = np.array([self.step(y) for y in np.asarray(ys, dtype=float)])
        return out[:, 0], out[:, 1]

    @classmethod
    def from_model(cls, model, sample_rate_hz: float, prefilter: str = "lead", inverse: str | None = None,
                   lead: bool = True, include_zoh: bool = True, prefilter_options: dict | None = None) -> "Feedforward":
        """The laws a parameter names, built from a parsed model (modelfile.ModelSpec or its dict)."""
        spec = as_spec(model)
        inv_type = inverse or spec.inverse_type
        INVERSES.get(inv_type)                 # an unknown name fails here, naming the known ones
        if inv_type != "none" and spec.inverse is None:
            raise ValueError(f"{spec.path}: no 'inverse' section for the '{inv_type}' inverse; identify one "
                             "with piezo-identify")
        try:
            inv = build_inverse(inv_type, spec.inverse, spec.gain_before_hysteresis, spec.gain_after_hysteresis,
                                fs=sample_rate_hz)
        except ValueError as exc:
            if inv_type == spec.inverse_type:
                raise
            raise ValueError(f"{spec.path}: the '{inv_type}' inverse cannot use its inverse section (of type "
                             f"'{spec.inverse_type}'): {exc}; use a model file with a '{inv_type}' inverse "
                             "(piezo-identify) or leave the inverse parameter unset") from None
        pre_cls = PREFILTERS.get(prefilter)
        pre = pre_cls(spec.lead_systems, sample_rate_hz, enabled=lead, include_zoh=include_zoh,
                      **(prefilter_options if getattr(pre_cls, "needs_measurement", False) and prefilter_options else {}))
        if hasattr(pre, "set_output_limits"):
            pre.set_output_limits(*spec.displacement_range)
        return cls(pre, inv)


class PhaseHysteresisCompensator(Feedforward):
    """Seed 000's compensator from its parts: ``lead`` over (G_VA, G_PEA), then ``mpi`` / (k1 k2)."""

    def __init__(self, amplifier: SecondOrder, pea: SecondOrder, inverse: MPIParams, sample_rate_hz: float,
                 lead: bool = True, include_zoh: bool = True):
        dc = amplifier.gain * pea.gain
        if not math.isfinite(dc) or dc <= 0:
            raise ValueError("amplifier and PEA gains must be positive")
        self.amplifier, self.pea = amplifier, pea
        super().__init__(LeadPrefilter([amplifier, pea], sample_rate_hz, enabled=lead, include_zoh=include_zoh),
                         MPIInverse(inverse.to_dict(), g_before=dc))
        self.dc_gain = dc
