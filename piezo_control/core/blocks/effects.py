"""The catalog of physics that ``piezo-diagnose`` can add to a plant model (one block per effect).

Every block here is a sampled-signal block of the chain (see ``piezo_control.core.blocks``): ``step(x)`` one
sample (scalar; also (B,) arrays where cheap), ``run(xs)`` vectorised and equal to ``step`` sample for
sample, ``reset()``; parameters are validated with a one-line reason.  Where a block sits in the chain
matters, and the diagnosis puts it where the physics acts:

* on the voltage, after ``amplifier``/``pea_dynamics`` and before ``mpi`` (signal in V):
  ``amplifier_dynamics``, ``slew_rate_limit``;
* on the displacement, after ``mpi`` (signal in µm): ``time_delay`` (a whole-sample delay commutes with
  the rate-independent mpi, so it is the same anywhere in the chain), ``electrostriction``, ``asymmetric_saturation``,
  ``rate_dependent_hysteresis``, ``creep`` (in ``piezo_control.core.blocks``), ``resonance``, ``thermal_drift``,
  ``gain_drift``;
* last, before the ``sensor`` block: ``sensor_lowpass``.

The effect names are the ``type`` names, and they are the names ``piezo-diagnose`` reports.
``creep`` is the first-order-bank block of ``piezo_control.core.blocks``; the other ten are defined here.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

from piezo_control.core.models.prandtl_ishlinskii import play_operators, play_step
from piezo_control.core.numeric import is_scalar

from piezo_control.core.blocks.base import Block, _finite, register
from piezo_control.core.blocks.standard import DigitalFilter

EFFECT_NAMES = ("amplifier_dynamics", "time_delay", "sensor_lowpass", "creep", "thermal_drift",
                "rate_dependent_hysteresis", "asymmetric_saturation", "electrostriction", "resonance",
                "slew_rate_limit", "gain_drift", "hysteresis")

#: where each effect sits: "voltage" (before the mpi), "displacement" (after it), "sensor" (last)
EFFECT_STAGE = {"amplifier_dynamics": "voltage", "slew_rate_limit": "voltage", "time_delay": "displacement",
                "electrostriction": "displacement", "asymmetric_saturation": "displacement",
                "rate_dependent_hysteresis": "displacement", "creep": "displacement",
                "resonance": "displacement", "thermal_drift": "displacement", "sensor_lowpass": "sensor",
                "gain_drift": "displacement", "hysteresis": "displacement"}


def _nyquist_check(name, f, fs):
    f = _finite(name, f, 0, None, lo_open=True)
    if f >= fs / 2:
        raise ValueError(f"{name} = {f:g} Hz must be below the Nyquist frequency {fs / 2:g} Hz")
    return f


class _LTI(Block):
    """A linear block given as SOS; step/run via DigitalFilter (same numbers either way)."""

    def _set_sos(self, sos):
        self.filter = DigitalFilter(sos)

    def reset(self):
        self.filter.reset()

    def step(self, x):
        return self.filter.step(x)

    def run(self, xs):
        return self.filter.run(xs)


def _tustin_second_order(fn_hz, zeta, fs, g=1.0, prewarp=True):
    """(1 - g) + g wn^2 / (s^2 + 2 zeta wn s + wn^2), bilinear (pre-warped at fn, or not: then any fn,
    also above Nyquist, keeps its low-frequency lag), as one SOS row (written out: scipy's generic
    designers cost ~1 ms, and the diagnosis builds thousands)."""
    w = math.tan(math.pi * fn_hz / fs) if prewarp else math.pi * fn_hz / fs     # wn / (2 fs)
    w2 = w * w
    a0 = 1 + 2 * zeta * w + w2
    a1 = 2 * (w2 - 1)
    a2 = 1 - 2 * zeta * w + w2
    # numerator: g w^2 (1 + z^-1)^2 + (1 - g) (a0 + a1 z^-1 + a2 z^-2)
    b0 = g * w2 + (1 - g) * a0
    b1 = 2 * g * w2 + (1 - g) * a1
    b2 = g * w2 + (1 - g) * a2
    return np.array([[b0 / a0, b1 / a0, b2 / a0, 1.0, a1 / a0, a2 / a0]])


def _foh_sos(num, den, fs):
    """A continuous transfer function discretised with a first-order hold (scipy cont2discrete 'foh')."""
    b, a, _ = signal.cont2discrete((np.atleast_1d(num), np.atleast_1d(den)), 1.0 / fs, method="foh")
    b = np.atleast_1d(np.squeeze(b))
    return signal.tf2sos(b / a[0], a / a[0])


@register("amplifier_dynamics")
class AmplifierDynamics(_LTI):
    """Amplifier bandwidth the nominal model leaves out: a unit-DC-gain second-order low-pass on the voltage.

    ``G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (the form of seed 000 Eqs. 1-2 with k = 1), wn = 2 pi
    ``natural_freq_hz`` [Hz], ``damping`` zeta [-]; discretised by the bilinear transform pre-warped at
    wn (no extra sample of delay).  Placed after ``amplifier``/``pea_dynamics`` and before ``mpi``: the
    hysteresis sees the filtered voltage.  A real amplifier driving the stack's capacitance through
    its output impedance has a bandwidth of a few kHz (PI E-505: 3 kHz small-signal at 1 µF), which a
    nominal model with Eq. 8's 16 kHz pole, or none, leaves out.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.natural_freq_hz = _finite("natural_freq_hz", spec["natural_freq_hz"], 0, 1e3 * fs, lo_open=True)
        self.damping = _finite("damping", spec.get("damping", 0.7), 0.05, 5.0)
        wn = 2 * math.pi * self.natural_freq_hz
        self._set_sos(_foh_sos([wn * wn], [1.0, 2 * self.damping * wn, wn * wn], fs))


@register("sensor_lowpass")
class SensorLowpass(_LTI):
    """The displacement sensor's conditioning filter: Butterworth low-pass, ``cutoff_hz`` [Hz], ``order`` 1-4.

    Capacitive and strain-gauge conditioners filter well below the DAQ's Nyquist frequency (a few
    hundred Hz to a few kHz); the reading then lags the stage.  Digital Butterworth as the ``sensor``
    block's own filter (scipy.signal.butter; above fs/4 the analog filter with a first-order hold, so a
    cutoff above Nyquist keeps its low-frequency lag), placed last in the chain, before ``sensor``.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.cutoff_hz = _finite("cutoff_hz", spec["cutoff_hz"], 0, 1e3 * fs, lo_open=True)
        self.order = int(spec.get("order", 1))
        if not 1 <= self.order <= 4:
            raise ValueError("sensor_lowpass order must be 1..4")
        if self.cutoff_hz < 0.25 * fs:
            self._set_sos(signal.butter(self.order, self.cutoff_hz, fs=fs, output="sos"))
        else:       # a filter above fs/4 (or above Nyquist): the analog Butterworth, first-order hold
            b, a = signal.butter(self.order, 2 * math.pi * self.cutoff_hz, analog=True)
            self._set_sos(_foh_sos(b, a, fs))


@register("resonance")
class Resonance(_LTI):
    """A lightly damped mechanical mode of the stage/load: ``y = (1 - g) x + g M(x)``.

    ``M(s) = wr^2 / (s^2 + 2 zeta wr s + wr^2)``, wr = 2 pi ``freq_hz``, ``damping`` zeta (0.001-0.3,
    lightly damped), ``gain`` g in (0, 1] the share of the motion that goes through the mode (unit DC
    gain either way, so the static calibration is unchanged; the peak is about g / (2 zeta) at f_r).
    A stack with a mass on it resonates at a few hundred Hz to a few kHz (PICMA data sheets: 10-100 kHz
    unloaded, divided by sqrt(1 + m_load/m_stack)).  Bilinear transform pre-warped at f_r.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.freq_hz = _nyquist_check("freq_hz", spec["freq_hz"], fs)
        if self.freq_hz >= 0.45 * fs:
            raise ValueError(f"freq_hz must be below 0.45 fs = {0.45 * fs:g} Hz")
        self.damping = _finite("damping", spec.get("damping", 0.02), 0.001, 0.3)
        self.gain = _finite("gain", spec.get("gain", 1.0), 0, 1, lo_open=True)
        self._set_sos(_tustin_second_order(self.freq_hz, self.damping, fs, self.gain))


@register("time_delay")
class TimeDelay(Block):
    """A pure delay of ``delay_s`` [s] (DAC/DSP latency, sensor read-out), fractional via an all-pass.

    D = delay_s fs samples is split into N whole samples (a FIFO) and a fraction realised by a
    first-order Thiran all-pass ``(eta + z^-1) / (1 + eta z^-1)``, eta = (1 - d) / (1 + d), with
    d in [0.5, 1.5): unit gain at every frequency, group delay d at low frequency.  Below half a
    sample (D < 0.5) linear interpolation (1 - D) x_k + D x_{k-1} (group delay D at low frequency; the
    all-pass would put a ringing pole near z = -1).
    The FIFO starts full of zeros (the stage at rest).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.delay_s = _finite("delay_s", spec["delay_s"], 0, 0.1)
        D = self.delay_s * fs
        self.lin = None
        if D >= 0.5:
            n = int(math.floor(D - 0.5))
            d = D - n
        else:        # below half a sample: linear interpolation (an all-pass would ring near z = -1)
            n, d = 0, D
            self.lin = D if D > 0 else None
        self.n = n
        self.frac = d
        self.eta = (1 - d) / (1 + d) if (d > 1e-9 and self.lin is None and D >= 0.5) else None
        self.reset()

    def reset(self):
        self.buf = [0.0] * self.n
        self.i = 0
        self.xp = 0.0      # all-pass state: previous input and output
        self.yp = 0.0
        self._batch = None

    def step(self, x):
        if not is_scalar(x):
            x = np.asarray(x, dtype=float)
            return np.array([self._step1(float(v)) for v in x]) if x.ndim == 0 else self._step_batch(x)
        return self._step1(float(x))

    def _step_batch(self, x):
        raise NotImplementedError("time_delay: batch step not supported; use run()")

    def _step1(self, x):
        if self.n:
            out = self.buf[self.i]
            self.buf[self.i] = x
            self.i = (self.i + 1) % self.n
            x = out
        if self.lin is not None:
            y = (1 - self.lin) * x + self.lin * self.xp
            self.xp = x
            return y
        if self.eta is None:
            return x
        y = self.eta * x + self.xp - self.eta * self.yp
        self.xp, self.yp = x, y
        return y

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        T = xs.size
        if self.n:
            hist = np.concatenate([self.buf[self.i:] + self.buf[:self.i], xs])   # oldest first
            shifted = hist[:T]
            self.buf = hist[T:].tolist()          # the last n inputs, oldest first
            self.i = 0
        else:
            shifted = xs
        if T == 0:
            return shifted.copy()
        if self.lin is not None:
            prev = np.concatenate([[self.xp], shifted[:-1]])
            self.xp = float(shifted[-1])
            return (1 - self.lin) * shifted + self.lin * prev
        if self.eta is None:
            return shifted.copy()
        e = self.eta
        zi = [self.xp - e * self.yp]
        y, zf = signal.lfilter([e, 1.0], [1.0, e], shifted, zi=zi)
        self.xp, self.yp = float(shifted[-1]), float(y[-1])
        return y


class _Clocked(Block):
    """A block whose output depends on the time since reset: t counts its samples from reset (t = 0 at
    the first sample, the reading before any command); ``step`` and ``run`` advance the same clock.
    Subclasses give ``_apply(x, k)`` for sample index (or index array) k."""

    def reset(self):
        self.k = 0

    def step(self, x):
        y = self._apply(x, self.k)
        self.k += 1
        return float(y) if is_scalar(x) else y

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        k = self.k + np.arange(xs.size)
        self.k += xs.size
        return self._apply(xs, k)


@register("thermal_drift")
class ThermalDrift(_Clocked):
    """Slow drift of the reading with temperature: ``y = x + slope t + A (1 - exp(-t / tau))``.

    ``slope_um_per_s`` [µm/s] (|.| <= 1), ``warmup_um`` A [µm] (|.| <= 20) and
    ``warmup_time_constant_s`` tau [s]: a stage warming up after switch-on (the stack's own dissipation,
    the amplifier's heat) expands steel and ceramic by ~1e-5 /K, i.e. tens of nm/K on a 10 mm path, and a
    sensor drifts with the same temperature.  t counts the block's samples from reset (t = 0 at the
    first sample, the reading before any command).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.slope = _finite("slope_um_per_s", spec.get("slope_um_per_s", 0.0), -1.0, 1.0)
        self.warmup = _finite("warmup_um", spec.get("warmup_um", 0.0), -20.0, 20.0)
        self.tau = _finite("warmup_time_constant_s", spec.get("warmup_time_constant_s", 60.0), 0, 1e5, lo_open=True)
        self.fs = float(fs)
        self.reset()

    def _drift(self, k):
        t = k / self.fs
        return self.slope * t + self.warmup * (-np.expm1(-t / self.tau))

    def _apply(self, x, k):
        return x + self._drift(k)


@register("gain_drift")
class GainDrift(_Clocked):
    """The stack's sensitivity (stroke per volt) drifting as it warms: ``y = x (1 + a t + b (1 - exp(-t / tau)))``.

    ``rate_per_s`` a [1/s] (|.| <= 0.1), the linear part, ``step`` b [-] (|.| <= 0.2), the amplitude of a
    first-order change, and ``time_constant_s`` tau [s] (> 0, default 1): the piezoelectric coefficient
    of PZT changes with temperature (of the order of 0.1 %/K), so a stack warming by its own dissipation
    changes its stroke per volt by 1-2 % over a record.  It multiplies the displacement after ``mpi``
    (0 µm at 0 V), so, unlike ``thermal_drift``, the drift scales with the displacement and is nil at
    rest.  The clock is ``thermal_drift``'s: t counts the block's samples from reset (t = 0 at the first
    sample, the reading before any command), and ``step`` and ``run`` advance the same clock.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.rate = _finite("rate_per_s", spec.get("rate_per_s", 0.0), -0.1, 0.1)
        self.step_amplitude = _finite("step", spec.get("step", 0.0), -0.2, 0.2)
        self.tau = _finite("time_constant_s", spec.get("time_constant_s", 1.0), 0, None, lo_open=True)
        self.fs = float(fs)
        self.reset()

    def _gain(self, k):
        t = k / self.fs
        return 1.0 + self.rate * t + self.step_amplitude * (-np.expm1(-t / self.tau))

    def _apply(self, x, k):
        return x * self._gain(k)


@register("electrostriction")
class Electrostriction(Block):
    """Electrostrictive strain, quadratic in the field: ``y = x + c x^2``.

    Written in the displacement the hysteresis model gives (x [µm] ~ k U), so ``coeff_per_um`` c [1/µm]
    equals c_U / k^2 for a strain c_U U^2 (|c| <= 0.05 /µm; at 17 µm, c = 1e-3 /µm adds 0.29 µm, 1.7 %).
    Piezoceramics show a small even (quadratic) part next to the linear piezoelectric one (PMN-type
    ceramics are dominated by it); a model with an odd polynomial (seed 000 Eq. 6) cannot produce it.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.c = _finite("coeff_per_um", spec["coeff_per_um"], -0.05, 0.05)

    def step(self, x):
        return x + self.c * x * x

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        return xs + self.c * xs * xs


@register("maxwell_stress")
class MaxwellStress(Block):
    """The electrostatic drive of a dielectric elastomer: ``y = x^2 / v_ref``, even in the voltage.

    The Maxwell pressure on the film is ε (V / z)^2 (seed 004 §I: "the quadratic nonlinearity related to
    the DEA transduction principle"); written in voltage units (at x = v_ref, y = v_ref, ``v_ref`` > 0 in
    the model's input unit) so that a hysteresis block after it keeps its thresholds in volts (or kV).
    Before a symmetric hysteresis it makes the voltage-displacement loop asymmetric, as a DEA's is.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.v_ref = _finite("v_ref", spec["v_ref"], 0, 1e9, lo_open=True)

    def step(self, x):
        return x * x / self.v_ref

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        return xs * xs / self.v_ref

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return _MaxwellBatch(np.array([r.v_ref for r in rows], dtype=float))


class _MaxwellBatch:
    def __init__(self, v_ref):
        self.v_ref = v_ref

    def step(self, x):
        return x * x / self.v_ref


def _operator_lists(name: str, spec: dict, r_key: str):
    """A play-operator block's thresholds (``spec[r_key]``) and weights: non-empty lists of one length,
    finite and >= 0; one-line ValueError naming the block otherwise."""
    try:
        r = np.array([float(v) for v in spec[r_key]])
        w = np.array([float(v) for v in spec["weights"]])
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {r_key} and weights must be lists of numbers") from None
    if r.size == 0 or r.shape != w.shape:
        raise ValueError(f"{name}: {r_key} and weights must be non-empty lists of one length")
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(w)) and np.all(r >= 0) and np.all(w >= 0)):
        raise ValueError(f"{name}: {r_key} and weights must be finite and >= 0")
    return r, w


@register("one_sided_hysteresis")
class OneSidedHysteresis(Block):
    """Hysteresis whose loops close where the input comes back to 0: ``y = a x + sum_i w_i z_i`` with
    ``z_i[k] = max(x[k] - r_i, min(x[k], z_i[k-1]))``, ``z_i = 0`` at rest.

    On the way up each z_i lags the input by r_i, on the way down it follows it: the output is lower
    rising than falling (the response lags, as a viscoelastic film's does) and every loop meets the
    origin.  A dielectric elastomer has no remanent strain at 0 V, unlike a ferroelectric stack, whose
    symmetric PI loops (``mpi``) leave a remanence when the voltage returns to 0; seed 004 models its
    DEA with one-sided plays for that reason (Eqs. 2-3).  Written here elementwise, not through the
    models' play operators, so that the simulated DEA does not share code with the one-sided MPI
    inverse fitted to it (``core/models/one_sided_pi.py``, which works on the displacement, with a
    polynomial, and is not this block's exact inverse).

    Spec: ``thresholds`` r_i >= 0 and ``weights`` w_i >= 0 (one per threshold), in the input's unit;
    ``linear`` a >= 0 (default 0).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.r, self.w = _operator_lists("one_sided_hysteresis", spec, "thresholds")
        self.a = _finite("linear", spec.get("linear", 0.0), 0, 1e9)
        self.reset()

    def reset(self):
        self.z = np.zeros_like(self.r)

    def step(self, x):
        self.z = np.maximum(x - self.r, np.minimum(x, self.z))
        return self.a * x + float(self.w @ self.z)

    def run(self, xs):
        return np.array([self.step(float(x)) for x in np.asarray(xs, dtype=float)])

    @classmethod
    def batch(cls, rows, n_steps: int | None = None):
        return _OneSidedBatch(rows)


class _OneSidedBatch:
    def __init__(self, rows):
        if len({b.r.size for b in rows}) > 1:
            raise ValueError("one_sided_hysteresis: the rows of a batch must have the same number of thresholds")
        self.r = np.stack([b.r for b in rows])
        self.w = np.stack([b.w for b in rows])
        self.a = np.array([b.a for b in rows])
        self.z = np.stack([b.z for b in rows])

    def step(self, x):
        x = np.asarray(x, dtype=float)
        self.z = np.maximum(x[:, None] - self.r, np.minimum(x[:, None], self.z))
        return self.a * x + np.einsum("bi,bi->b", self.w, self.z)


def _softplus(z, k):
    return k * np.logaddexp(0.0, z / k)


@register("asymmetric_saturation")
class AsymmetricSaturation(Block):
    """Soft travel limits that differ up and down: ``y = lo + sp(x - lo) - sp(x - hi)``.

    ``sp(z) = knee log(1 + exp(z / knee))`` (a smooth ramp), ``upper_um`` hi and ``lower_um`` lo [µm]
    (lo < hi) and ``knee_um`` [µm] > 0: y = x well inside, y -> hi above, y -> lo below.  Real stages
    stiffen at the ends of travel (flexure preload on one side, the stack's depolarisation limit on
    the other), so the compression is not the odd-symmetric one of an odd polynomial.
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.hi = _finite("upper_um", spec["upper_um"], -1e4, 1e4)
        self.lo = _finite("lower_um", spec.get("lower_um", -1e3), -1e4, 1e4)
        if not self.lo < self.hi:
            raise ValueError("lower_um must be below upper_um")
        self.knee = _finite("knee_um", spec.get("knee_um", 0.5), 0, 1e3, lo_open=True)
        if self.knee > 0.5 * (self.hi - self.lo):
            raise ValueError("knee_um must be at most half of upper_um - lower_um")

    def _f(self, x):
        return self.lo + _softplus(x - self.lo, self.knee) - _softplus(x - self.hi, self.knee)

    def step(self, x):
        y = self._f(np.asarray(x, dtype=float))
        return float(y) if is_scalar(x) else y

    def run(self, xs):
        return self._f(np.asarray(xs, dtype=float))


@register("slew_rate_limit")
class SlewRateLimit(Block):
    """The amplifier's current limit into the stack capacitance: |dU/dt| <= I_max / C.

    ``max_rate_v_per_s`` [V/s], or ``current_limit_a`` [A] with ``capacitance_f`` [F] (a 1.5 µF stack on
    a 100 mA amplifier: 6.7e4 V/s, so a full 100 V step takes 1.5 ms).  Acts on the amplified voltage
    after ``amplifier``/``pea_dynamics`` (both far faster than the slew): y_k = y_{k-1} + clip(x_k - y_{k-1},
    +-S/fs).  Starts at 0 V (the stage at rest).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        if "max_rate_v_per_s" in spec:
            s = _finite("max_rate_v_per_s", spec["max_rate_v_per_s"], 0, 1e9, lo_open=True)
        else:
            i = _finite("current_limit_a", spec["current_limit_a"], 0, 100, lo_open=True)
            c = _finite("capacitance_f", spec["capacitance_f"], 0, 1, lo_open=True)
            s = i / c
        self.rate = s
        self.dmax = s / fs
        self.reset()

    def reset(self):
        self.y = 0.0

    def step(self, x):
        if not is_scalar(x):
            x = np.asarray(x, dtype=float)
            y = np.asarray(self.y, dtype=float) + np.clip(x - self.y, -self.dmax, self.dmax)
            self.y = y
            return y
        y = self.y
        dx = x - y
        dm = self.dmax
        y = y + (dm if dx > dm else (-dm if dx < -dm else dx))
        self.y = y
        return y

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        return slew_limit(xs, self.dmax, self)


def slew_limit(xs: np.ndarray, dmax: float, state=None) -> np.ndarray:
    """Rate limiter y_k = y_{k-1} + clip(x_k - y_{k-1}, +-dmax), vectorised where it tracks.

    While the output tracks (y = x) nothing needs a loop; the loop runs only from a sample where the
    input jumps by more than dmax until the output has caught up again (exactly the same arithmetic as
    the per-sample path).
    """
    y0 = float(state.y) if state is not None else 0.0
    T = xs.size
    out = xs.copy()
    if T == 0:
        return out
    prev = np.concatenate([[y0], xs[:-1]])
    viol = np.flatnonzero(np.abs(xs - prev) > dmax)
    k = 0
    yprev = y0
    tracking_from = 0      # out[tracking_from:k] == xs there
    vi = 0
    xl = xs  # local
    while k < T:
        # next sample where the (tracking) output cannot follow
        while vi < len(viol) and viol[vi] < k:
            vi += 1
        if vi >= len(viol):
            break
        k = int(viol[vi])
        yprev = float(out[k - 1]) if k > 0 else y0
        # sequential part until y catches x
        while k < T:
            x = float(xl[k])
            dx = x - yprev
            if dx > dmax:
                yprev = yprev + dmax
            elif dx < -dmax:
                yprev = yprev - dmax
            else:
                yprev = yprev + dx
                out[k] = yprev
                k += 1
                break
            out[k] = yprev
            k += 1
    if state is not None:
        state.y = float(out[-1])
    return out


@register("rate_dependent_hysteresis")
class RateDependentHysteresis(Block):
    """Hysteresis whose loop widens with the rate (seed 001 Eq. 14, the MRPI operator), on the displacement.

    One extra play operator with a rate-dependent threshold, ``r_k = r0 + beta |v_k|``:
    ``h_k = max(x_k - r_k, min(x_k + r_k, h_{k-1}))`` and ``y = x + w (h - x)``, where v is the rate
    dx/dt [µm/s] (backward difference, smoothed by a first-order lag ``rate_filter_s``).  Parameters:
    ``weight`` w in [0, 1], ``threshold_um`` r0 >= 0 [µm], ``rate_coeff_s`` beta >= 0 [s] (seed 001's
    alpha = beta fs for its per-sample Delta p).  At rest and for slow inputs the operator adds the
    static width w r0; a fast input adds w beta |v|: the loop grows with frequency, as the creep-like
    relaxation of the domains cannot follow (seed 001 Fig. 11).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        self.w = _finite("weight", spec["weight"], 0, 1)
        self.r0 = _finite("threshold_um", spec.get("threshold_um", 0.0), 0, 100)
        self.beta = _finite("rate_coeff_s", spec.get("rate_coeff_s", 0.0), 0, 1.0)
        tf = _finite("rate_filter_s", spec.get("rate_filter_s", 2.0e-4), 0, 1.0)
        self.fs = float(fs)
        self.a = math.exp(-1.0 / (fs * tf)) if tf > 0 else 0.0
        self.reset()

    def reset(self):
        self.xp = 0.0
        self.v = 0.0
        self.h = 0.0

    def step(self, x):
        if not is_scalar(x):
            raise NotImplementedError("rate_dependent_hysteresis: batch step not supported; use run()")
        x = float(x)
        self.v = self.a * self.v + (1 - self.a) * (x - self.xp) * self.fs
        self.xp = x
        r = self.r0 + self.beta * abs(self.v)
        h = self.h
        lo, hi = x - r, x + r
        h = lo if h < lo else (hi if h > hi else h)
        self.h = h
        return x + self.w * (h - x)

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        T = xs.size
        if T == 0:
            return xs.copy()
        dx = np.diff(np.concatenate([[self.xp], xs])) * self.fs
        v, _ = signal.lfilter([1 - self.a], [1.0, -self.a], dx, zi=[self.a * self.v])
        r = self.r0 + self.beta * np.abs(v)
        lo = (xs - r).tolist()
        hi = (xs + r).tolist()
        h = self.h
        out = [0.0] * T
        for k in range(T):
            l_ = lo[k]
            if h < l_:
                h = l_
            else:
                u_ = hi[k]
                if h > u_:
                    h = u_
            out[k] = h
        self.h = h
        self.v = float(v[-1])
        self.xp = float(xs[-1])
        hs = np.asarray(out)
        return xs + self.w * (hs - xs)


# the play operators over a whole sequence (Eq. 4): one implementation, in core/models
play_operators_fast = play_operators


@register("hysteresis")
class Hysteresis(Block):
    """Rate-independent hysteresis on the displacement, for a nominal that has none (a linear model):
    ``y = (1 - sum_i w_i) x + sum_i w_i F_ri[x]`` with the play operators F_r of seed 000 Eq. 4
    (``play_step``), at rest at x = 0.

    After a reversal each operator holds until the input has moved 2 r_i, so the slope drops to
    1 - sum w_i and recovers to 1: a loop as wide as 2 sum_i w_i r_i (an excursion larger than every 2 r_i)
    whose large-signal gain is 1, the nominal's.  The CubeSpec diagnosis (issue 16) names it per actuator;
    this is the single-axis catalog's form.

    Spec: ``thresholds_um`` r_i >= 0 and ``weights`` w_i >= 0 (one per threshold, sum < 1).
    """

    def __init__(self, spec: dict, fs: float, seed: int = 0):
        r, w = _operator_lists("hysteresis", spec, "thresholds_um")
        if w.sum() >= 1.0:
            raise ValueError(f"hysteresis: the weights must sum to less than 1 (got {w.sum():.4g})")
        self.r, self.w = r, w
        self.reset()

    def reset(self):
        self.h = np.zeros((1, self.r.size))

    def step(self, x):
        self.h = play_step(np.array([float(x)]), self.r, self.h)
        return (1.0 - self.w.sum()) * x + float(self.w @ self.h[0])

    def run(self, xs):
        xs = np.asarray(xs, dtype=float)
        if xs.size == 0:
            return xs.copy()
        H = play_operators(xs, self.r, h0=self.h[0])
        self.h = H[-1:].copy()
        return (1.0 - self.w.sum()) * xs + H @ self.w
