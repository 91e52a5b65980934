"""Desired trajectories y_d, seed 000 Eqs. 12 and 14, plus step, staircase, chirp, multisine and two sines.

All shapes span ``[offset, offset + 2*amplitude]`` (two_sine: plus ``2*second_amplitude``) so that
``amplitude`` means the same thing (half the stroke) for every shape.  The values are in the model's
output unit (µm by default, mm for seed 004's DEA); a generator given ``bounds`` (the model file's
``output_range``, the stage's reach) refuses a trajectory that leaves them (``TrajectorySpec.span``).

* sine (Eq. 12): ``y = A sin(phi - pi/2) + A + offset`` — starts at the minimum.
* triangle (Eq. 14): the printed Eq. 14, ``2A |t/T - floor(t/T + 1/2)|``, spans only [0, A], half the
  stroke of Eq. 12's sine; we use ``4A |.|`` so both span 2A.  The printed curve is amplitude A/2.
* step: ``offset`` until ``step_time_s``, then ``offset + 2A``.
* staircase: ``steps`` levels up from offset to offset + 2A and back down, each held ``1/frequency`` s.
* chirp: the sine of Eq. 12 with a linear frequency sweep from ``chirp_start_hz`` to ``frequency`` over
  ``chirp_duration_s`` (then it holds the end frequency) — the 1–1000 Hz sweep of seed 000 §2.4.
* multisine: ``harmonics`` cosines at k*frequency with Schroeder phases, scaled to the same span and
  starting at its minimum; periodic with period 1/frequency.
* square: ``offset`` for the first half period, ``offset + 2A`` for the second (seed 001 Figs. 13-14).
* two_sine: seed 004's Fig. 11, two sines of Eq. 12's form on one phase, ``y = A sin(phi - pi/2) + A +
  B sin(n phi - pi/2) + B + offset`` with B = ``second_amplitude`` and n = ``second_harmonic`` (an integer,
  so the shape is periodic in 1/frequency and the lead's one-period history is exact).  It lies within
  ``[offset, offset + 2 (A + B)]`` (both start at their minimum; for odd n both peak at half the period,
  reaching the top).  Fig. 11: frequency 1 Hz, n = 3, A = 0.4, B = 0.2, offset 0.2 (biases 0.6 and 0.2 mm).
* exp_chirp: seed 001's dynamic sinusoid (§3.2), ``d_i(l) = 5.9 e^{-1.6e-4 l} [sin(10 pi e^{5.6e-4 l}
  2e-5 l) + 1] + 1.8 e^{2e-5 l}`` at 2 kHz, written in time: ``y = A e^{a t} [sin(2 pi f0 t e^{t/tau}) + 1]
  + offset e^{b t}`` with A = ``amplitude``, f0 = ``chirp_start_hz``, a = ``envelope_rate_per_s``, b =
  ``offset_rate_per_s`` and tau such that the instantaneous frequency f0 e^{t/tau} (1 + t/tau) reaches
  ``frequency`` at ``chirp_duration_s`` (then it holds that frequency).  The paper's: A 5.9 µm, f0 =
  1e-4 x 2000 = 0.2 Hz, a = -1.6e-4 x 2000 = -0.32 /s, b = 2e-5 x 2000 = 0.04 /s, tau = 1 / (5.6e-4 x
  2000) = 0.893 s, i.e. 96.6 Hz at 4 s (``frequency`` 96.6, ``chirp_duration_s`` 4).  It starts mid-way
  (sin 0 + 1), not at its minimum, as printed; it spans [offset, offset + 2A] only at t = 0.

The phase is accumulated sample by sample (phi += 2 pi f T), so a frequency change at run time is
continuous in phase; the generator is a small stateful object with ``step()`` and ``run(n)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

SHAPES = ("sine", "triangle", "step", "staircase", "chirp", "multisine", "square", "exp_chirp", "two_sine")
PERIODIC_SHAPES = ("sine", "triangle", "multisine", "two_sine")


@dataclass(frozen=True)
class TrajectorySpec:
    shape: str = "sine"
    amplitude: float = 4.5          # µm, half the stroke
    offset: float = 1.5             # µm, the minimum
    frequency: float = 100.0        # Hz (sine/triangle/multisine fundamental, chirp end, staircase level rate)
    steps: int = 5                  # staircase levels
    step_time_s: float = 1e-3
    chirp_start_hz: float = 1.0
    chirp_duration_s: float = 1.0
    harmonics: int = 5
    envelope_rate_per_s: float = 0.0   # exp_chirp: the amplitude's exponent a [1/s]
    offset_rate_per_s: float = 0.0     # exp_chirp: the offset's exponent b [1/s]
    second_amplitude: float = 0.0      # two_sine: B, half the second sine's stroke
    second_harmonic: int = 3           # two_sine: n, the second sine at n x frequency

    def validate(self, sample_rate_hz: float) -> "TrajectorySpec":
        if self.shape not in SHAPES:
            raise ValueError(f"unknown shape '{self.shape}' (one of {', '.join(SHAPES)})")
        for name in ("amplitude", "offset", "frequency", "step_time_s", "chirp_start_hz", "chirp_duration_s",
                     "envelope_rate_per_s", "offset_rate_per_s", "second_amplitude"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite")
        if self.amplitude < 0 or self.second_amplitude < 0:
            raise ValueError("amplitude and second_amplitude must be >= 0")
        nyq = sample_rate_hz / 2
        if not (0 < self.frequency < nyq):
            raise ValueError(f"frequency {self.frequency} Hz out of range (0, {nyq:g}) Hz for {sample_rate_hz:g} Hz sampling")
        if self.shape == "multisine" and self.harmonics * self.frequency >= nyq:
            raise ValueError(f"multisine: {self.harmonics} harmonics of {self.frequency} Hz exceed the Nyquist frequency")
        if self.shape == "two_sine" and not 2 <= self.second_harmonic <= 1000:
            raise ValueError("two_sine: second_harmonic must be 2..1000")
        if self.shape == "two_sine" and self.second_harmonic * self.frequency >= nyq:
            raise ValueError(f"two_sine: {self.second_harmonic} x {self.frequency} Hz exceeds the Nyquist frequency")
        if self.steps < 1:
            raise ValueError("steps must be >= 1")
        if self.harmonics < 1:
            raise ValueError("harmonics must be >= 1")
        if not (0 < self.chirp_start_hz < nyq) or self.chirp_duration_s <= 0:
            raise ValueError("chirp needs 0 < chirp_start_hz < Nyquist and chirp_duration_s > 0")
        if self.shape == "exp_chirp" and not self.frequency > self.chirp_start_hz:
            raise ValueError("exp_chirp needs frequency (the end) above chirp_start_hz")
        for name in ("envelope_rate_per_s", "offset_rate_per_s"):
            if abs(getattr(self, name)) > 100.0:
                raise ValueError(f"{name} must be within +-100 /s")
        return self

    @property
    def exp_chirp_tau_s(self) -> float:
        """tau of exp_chirp: f0 e^x (1 + x) = frequency at x = chirp_duration_s / tau."""
        r = self.frequency / self.chirp_start_hz
        lo, hi = 0.0, max(1.0, math.log(r))
        for _ in range(200):                    # bisection: f(x) = e^x (1 + x) is increasing
            mid = 0.5 * (lo + hi)
            if math.exp(mid) * (1 + mid) < r:
                lo = mid
            else:
                hi = mid
        return self.chirp_duration_s / (0.5 * (lo + hi))

    def span(self) -> tuple[float, float]:
        """(lowest, highest) value of the shape: ``[offset, offset + 2 amplitude]`` (two_sine: ``+ 2
        second_amplitude``); exp_chirp's envelope and offset change in time, and its span is the widest
        of t = 0 and t = ``chirp_duration_s`` (where its growth is held: the reach it asks for at the end
        of its sweep)."""
        if self.shape == "exp_chirp":
            T = self.chirp_duration_s
            ends = [(self.offset * math.exp(self.offset_rate_per_s * t),
                     2 * self.amplitude * math.exp(self.envelope_rate_per_s * t)) for t in (0.0, T)]
            return min(o for o, _ in ends), max(o + a for o, a in ends)
        top = 2 * (self.amplitude + (self.second_amplitude if self.shape == "two_sine" else 0.0))
        return self.offset, self.offset + top

    @property
    def periodic(self) -> bool:
        return self.shape in PERIODIC_SHAPES


def schroeder_phases(n: int) -> np.ndarray:
    k = np.arange(1, n + 1)
    return -np.pi * k * (k - 1) / n


class TrajectoryGenerator:
    """y_d(k T) for k = 0, 1, 2, ... ; ``step()`` returns the next sample, ``run(n)`` a block."""

    def __init__(self, spec: TrajectorySpec, sample_rate_hz: float, bounds: tuple | None = None, unit: str = "",
                 bounds_source: str = "the bounds"):
        """``bounds``: (lo, hi) the trajectory must stay within (the stage's reach, the model file's
        ``output_range``), ``unit`` its unit and ``bounds_source`` what they are, for the error message."""
        self.fs = float(sample_rate_hz)
        self.bounds = None if bounds is None else (float(bounds[0]), float(bounds[1]))
        self.unit, self.bounds_source = unit, bounds_source
        self.spec = self._checked(spec)
        self._multisine_norm()
        self.reset()

    def _checked(self, spec: TrajectorySpec) -> TrajectorySpec:
        spec = spec.validate(self.fs)
        if self.bounds is not None:
            lo, hi = spec.span()
            if lo < self.bounds[0] or hi > self.bounds[1]:
                u = f" {self.unit}" if self.unit else ""
                raise ValueError(f"the {spec.shape} spans [{lo:.6g}, {hi:.6g}]{u}, beyond the stage's reach "
                                 f"[{self.bounds[0]:.6g}, {self.bounds[1]:.6g}]{u} ({self.bounds_source}): lower "
                                 f"amplitude or move offset")
        return spec

    def reset(self):
        self.k = 0
        self.phase = 0.0      # cycles of the fundamental (for chirp: accumulated cycles)
        self.t = 0.0

    def update(self, **changes) -> None:
        """Change parameters at run time; the phase carries on (no jump in phase)."""
        self.spec = self._checked(replace(self.spec, **changes))
        self._multisine_norm()

    def _multisine_norm(self):
        s = self.spec
        self._tau = s.exp_chirp_tau_s if s.shape == "exp_chirp" else None
        if s.shape == "multisine":
            ph = schroeder_phases(s.harmonics)
            x = np.linspace(0, 1, 4096, endpoint=False)
            sig = np.cos(2 * np.pi * np.outer(x, np.arange(1, s.harmonics + 1)) + ph).sum(axis=1)
            self._ms = (ph, float(sig.min()), float(sig.max()), float(x[np.argmin(sig)]))
        else:
            self._ms = None

    def value_at_phase(self, cycles):
        """The shape as a function of the phase in cycles (fraction of the period); ``cycles`` may be an
        array (sine, triangle)."""
        s = self.spec
        A, off = s.amplitude, s.offset
        arr = isinstance(cycles, np.ndarray)
        if s.shape in ("sine", "chirp", "two_sine"):
            sin = np.sin if arr else math.sin
            y = A * sin(2 * math.pi * cycles - math.pi / 2) + A + off                  # Eq. 12
            if s.shape == "two_sine":                                                 # seed 004 Fig. 11
                B = s.second_amplitude
                y = y + B * sin(2 * math.pi * s.second_harmonic * cycles - math.pi / 2) + B
            return y
        if s.shape == "triangle":
            if arr:
                return 4 * A * np.abs(cycles - np.floor(cycles + 0.5)) + off
            return 4 * A * abs(cycles - math.floor(cycles + 0.5)) + off                # Eq. 14 (x2, see above)
        if s.shape == "multisine":
            ph, lo, hi, c0 = self._ms
            c = cycles + c0
            v = sum(math.cos(2 * math.pi * (i + 1) * c + p) for i, p in enumerate(ph))
            return off + 2 * A * (v - lo) / (hi - lo)
        raise AssertionError(s.shape)

    def _exp_chirp(self, t: float) -> float:
        """exp_chirp at t (closed-form phase up to chirp_duration_s, then the end frequency held)."""
        s = self.spec
        tau = self._tau
        T = s.chirp_duration_s
        if t <= T:
            cyc = s.chirp_start_hz * t * math.exp(t / tau)
        else:
            cyc = s.chirp_start_hz * T * math.exp(T / tau) + s.frequency * (t - T)
        return (s.amplitude * math.exp(s.envelope_rate_per_s * t) * (math.sin(2 * math.pi * cyc) + 1.0)
                + s.offset * math.exp(s.offset_rate_per_s * t))

    def step(self) -> float:
        s = self.spec
        t = self.k / self.fs
        if s.shape == "exp_chirp":
            self.k += 1
            return self._exp_chirp(t)
        if s.shape == "square":
            y = s.offset + (2 * s.amplitude if (self.phase % 1.0) >= 0.5 else 0.0)
            self.phase += s.frequency / self.fs
            self.k += 1
            return y
        if s.shape == "step":
            y = s.offset + (2 * s.amplitude if t >= s.step_time_s else 0.0)
        elif s.shape == "staircase":
            # index of the level held now: 0..steps-1..0, each for 1/frequency s
            n = s.steps
            j = int(math.floor(self.phase)) % (2 * n) if n > 1 else 0
            level = j if j < n else 2 * n - 1 - j
            y = s.offset + (2 * s.amplitude * level / (n - 1) if n > 1 else 0.0)
        else:
            y = self.value_at_phase(self.phase)
        # advance the phase for the next sample
        if s.shape == "chirp":
            f = s.chirp_start_hz + (s.frequency - s.chirp_start_hz) * min(t / s.chirp_duration_s, 1.0)
        else:
            f = s.frequency
        self.phase += f / self.fs
        self.k += 1
        return y

    def run(self, n: int) -> np.ndarray:
        """The next n samples; a fresh sine or triangle vectorised in time (the phase summed sequentially,
        so the same floats as ``step``)."""
        n = int(n)
        s = self.spec
        if s.shape in ("sine", "triangle") and self.k == 0 and self.phase == 0.0 and n > 0:
            inc = s.frequency / self.fs                  # step(): phase += f / fs
            steps = np.full(n, inc)
            steps[0] = 0.0
            c = np.cumsum(steps)
            self.phase = float(c[-1]) + inc
            self.k = n
            return self.value_at_phase(c)
        return np.array([self.step() for _ in range(n)])

    def check_update(self, **changes) -> None:
        """Raise ValueError (with the reason) if ``update(**changes)`` would; change nothing."""
        self._checked(replace(self.spec, **changes))


def trajectory_from_params(params: dict, sample_rate_hz: float, **bounds) -> TrajectoryGenerator:
    """The generator of the trajectory node's parameters; ``bounds`` as ``TrajectoryGenerator``'s."""
    fields = TrajectorySpec.__dataclass_fields__
    kw = {k: params[k] for k in fields if k in params}
    for name in ("steps", "harmonics", "second_harmonic"):
        if name in kw:
            kw[name] = int(kw[name])
    return TrajectoryGenerator(TrajectorySpec(**kw), sample_rate_hz, **bounds)
