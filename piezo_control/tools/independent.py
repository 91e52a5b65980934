"""Independent simulated piezo stages: truth data from code that shares no model code with the project.

``piezo-diagnose`` and ``piezo-identify`` have so far only been tried on records made by the project's own
blocks, so the nominal model was exactly right except for one effect.  This module writes the stage
again from scratch -- other hysteresis families, another operator grid, another discretisation, other
effect implementations -- so that a benchmark can see what the diagnosis does when the nominal model
is *structurally* wrong, as it is on a real stage.  Its models import numpy and scipy only, its command
line the package's argument parser (the rule is tested with ``ast``: nothing from ``piezo_control.core.blocks``, ``.core.models``, ``.core.plant*``,
``.tools.diagnose`` or ``.tools.identification``).

Units: input u [V] (amplifier input, 0-10 V), stack voltage v [V] (0-100 V through the amplifier's
gain of 10), displacement [µm] (about 15 µm of stroke), time [s].

Sampling (the project's recording convention, written here as a physical model): the DAC moves its
output linearly from u[k-1] to u[k] during [t_k, t_{k+1}] (a converter with first-order
reconstruction), the stage is integrated in continuous time on that piecewise-linear drive, and the
sensor reads the stage at t_k, before u[k] has had any effect.  So d[k] responds to u[0..k-1], and
every block below is run on the drive sequence w[k] = u[k-1] (w[0] = the rest voltage, 0 V).

Chain of a stage (``simulate``)::

    linear_hysteresis (seed 000 style):  u -> delay -> k_a * amplifier section -> slew -> stack section
                                           -> H(v) + electrostriction -> gain drift -> log creep
                                           -> saturation -> resonance -> sensor low-pass -> + drift + noise
    hammerstein:                          u -> delay -> k_a -> slew -> H(v) + electrostriction -> gain drift
                                           -> log creep -> saturation -> linear dynamics (unit DC gain)
                                           -> resonance -> sensor low-pass -> + drift + noise

Hysteresis families (each a class with ``reset(prehistory=None)``, ``step(v)`` and ``run(v)``):
``BoucWen`` (RK4 on sub-steps), ``StopPreisach`` (elastic-plastic stop operators on a quadratic grid),
``ColemanHodgdon`` (a Duhem model).  Linear dynamics: ``bilinear_tf`` (Tustin, optionally pre-warped)
and ``foh_ss`` (exact discretisation for a piecewise-linear input, direct feed-through).  Effects:
``EFFECTS`` (see ``effect_spec`` for the size of each at 0 dB).  Stages: ``STAGES``, ``stage(name,
effect, level_db)``.  Excitations: ``calibration``, ``diagnosis_excitation``.  Files: ``write_record``.

Command line::

    python -m piezo_control.tools.independent --stage bw_tustin [--effect creep --level-db 0] --out DIR
"""
from __future__ import annotations

import copy
import json
import math
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy import linalg, signal

from piezo_control.tools.cli_util import ArgumentParser, finite, nonnegative

__all__ = [
    "BoucWen", "StopPreisach", "ColemanHodgdon", "quadratic_thresholds",
    "bilinear_tf", "foh_ss", "LinearPart", "DiscreteFilter",
    "log_creep", "fractional_delay", "slew_limit", "asymmetric_soft_clip", "thermal_drift", "gain_drift",
    "resonance_tf", "sensor_tf",
    "StageSpec", "STAGES", "EFFECTS", "CATALOG_NAME", "stage", "null_stage", "variants", "effect_spec",
    "simulate", "calibration", "diagnosis_excitation", "write_record", "main",
]

FS_DEFAULT = 25000.0
INPUT_RANGE = (0.0, 10.0)
AMPLIFIER_GAIN = 10.0          # V/V: 0-10 V in, 0-100 V on the stack
NOMINAL_STROKE_UM = 15.0
#: the sensor filter is pre-warped at one fixed frequency whatever its cut-off, so a sweep of levels is smooth
SENSOR_PREWARP_HZ = 1000.0


# ================================================================================================
# Hysteresis
# ================================================================================================

def _rk4(f, t, y, h, m):
    """m classical Runge-Kutta steps of size h for dy/dt = f(t, y) from (t, y); returns y."""
    for _ in range(m):
        k1 = f(t, y)
        k2 = f(t + 0.5 * h, y + 0.5 * h * k1)
        k3 = f(t + 0.5 * h, y + 0.5 * h * k2)
        k4 = f(t + h, y + h * k3)
        y += h * (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
        t += h
    return y


class _Hysteresis:
    """Common part: rate of the drive, prehistory, run = step over the samples."""

    fs: float = FS_DEFAULT
    rate_coeff: float = 0.0
    rate_ref: float = 2.0e4

    def _setup(self, fs, rate_coeff, rate_ref, sub_steps=1, max_dv=math.inf):
        """The settings every family shares: sample rate, rate dependence, RK4 sub-steps."""
        self.fs = float(fs)
        self.rate_coeff, self.rate_ref = float(rate_coeff), float(rate_ref)
        self.sub_steps = max(1, int(sub_steps))
        self.max_dv = float(max_dv)

    def _n_sub(self, dv: float) -> int:
        """RK4 sub-steps for a drive change dv over one sample: at least sub_steps, at most max_dv each."""
        return max(self.sub_steps, int(math.ceil(abs(dv) / self.max_dv)))

    def _rate_factor(self, vdot: float) -> float:
        """1 + a tanh(|dv/dt| / rate_ref): 1 for a rate-independent model (a = 0)."""
        if self.rate_coeff == 0.0:
            return 1.0
        return 1.0 + self.rate_coeff * math.tanh(abs(vdot) / self.rate_ref)

    def reset(self, prehistory=None):
        """Back to the virgin state; then run ``prehistory`` (a voltage sequence) and discard its output.

        Parameters
        ----------
        prehistory : array_like or None
            Drive samples [V] run from the virgin state before the record; its last sample is where the
            next ``step`` starts from.  None: the virgin (demagnetised, zero) state at v = 0.
        """
        self._virgin()
        if prehistory is not None:
            self.run(np.asarray(prehistory, dtype=float))

    def run(self, v):
        """Outputs for a sequence of drive samples (equal to ``step`` sample by sample).

        Parameters
        ----------
        v : array_like
            Drive [V], one value a sample; linearly interpolated between samples.

        Returns
        -------
        numpy.ndarray
            Displacement [µm], one value a sample.
        """
        v = np.asarray(v, dtype=float).ravel()
        out = np.empty(v.size)
        step = self.step
        for k, vk in enumerate(v.tolist()):
            out[k] = step(vk)
        return out


class BoucWen(_Hysteresis):
    """Bouc-Wen hysteresis in the common piezo form, integrated with RK4 on sub-steps of a sample.

    ``y = d_p v - z``, ``dz/dt = A v' - beta |v'| |z|^(n-1) z - gamma v' |z|^n`` (Bouc 1971, Wen 1976;
    F. Ikhouane and J. Rodellar, *Systems with Hysteresis: Analysis, Identification and Control using the
    Bouc-Wen Model*, Wiley 2007, with the piezo output of C.-J. Low, W. Guo, "Modeling of a
    three-layer piezoelectric bimorph beam with hysteresis", J. MEMS 4(4), 1995).  Within a sample the
    drive is the straight line from the previous sample to this one, so v' is constant and the ODE is
    integrated over the sample by the classical fourth-order Runge-Kutta method on ``sub_steps`` equal
    steps (more when the drive moves by more than ``max_dv`` V in one sample: a step input).  With
    beta + gamma > 0 and beta >= gamma (Ikhouane & Rodellar's class I/II) z stays bounded by
    (A / (beta + gamma))^(1/n) for a bounded-rate drive.

    Rate dependence (the rate-dependent Bouc-Wen variants of the piezo literature make A a function of
    the drive rate): A_eff = A (1 + a tanh(|v'| / rate_ref)); a = ``rate_coeff`` = 0 is the classical,
    rate-independent model.

    Parameters
    ----------
    d_p : float
        Piezoelectric coefficient [µm/V] (slope of the anhysteretic part).
    A : float
        Hysteretic gain [µm/V].
    beta, gamma : float
        Shape parameters [V^-1 µm^(1-n)].
    n : float
        Exponent (>= 1; n = 1 for the usual piezo model).
    fs : float
        Sample rate [Hz] (the duration of a sample, for v' and the rate dependence).
    sub_steps : int
        RK4 steps per sample at least.
    max_dv : float
        Largest drive change [V] per RK4 step.
    rate_coeff, rate_ref : float
        Rate dependence a [-] and reference rate [V/s].
    prehistory : array_like or None
        Drive run first from the virgin state and discarded (see ``reset``).
    """

    def __init__(self, d_p, A, beta, gamma, n=1.0, fs=FS_DEFAULT, sub_steps=4, max_dv=0.25,
                 rate_coeff=0.0, rate_ref=2.0e4, prehistory=None):
        self.d_p, self.A, self.beta, self.gamma, self.n = float(d_p), float(A), float(beta), float(gamma), float(n)
        if self.n < 1.0:
            raise ValueError("Bouc-Wen exponent n must be >= 1")
        if not (self.beta + self.gamma > 0 and self.beta >= self.gamma):
            raise ValueError("Bouc-Wen needs beta + gamma > 0 and beta >= gamma (bounded, class I/II)")
        self._setup(fs, rate_coeff, rate_ref, sub_steps, max_dv)
        self.reset(prehistory)

    def _virgin(self):
        self.z = 0.0
        self.v = 0.0

    def rhs(self, z, vdot, A):
        """dz/dt of the Bouc-Wen ODE.

        Parameters
        ----------
        z : float
            Hysteretic variable [µm].
        vdot : float
            Drive rate [V/s].
        A : float
            Hysteretic gain in effect [µm/V].

        Returns
        -------
        float
            dz/dt [µm/s].
        """
        az = abs(z)
        n = self.n
        if n == 1.0:
            return A * vdot - self.beta * abs(vdot) * z - self.gamma * vdot * az
        p = az ** (n - 1.0)
        return A * vdot - self.beta * abs(vdot) * p * z - self.gamma * vdot * p * az

    def step(self, v):
        """Advance one sample to drive ``v`` [V]; returns the displacement [µm] at the end of the sample."""
        v = float(v)
        dv = v - self.v
        z = self.z
        if dv != 0.0:
            T = 1.0 / self.fs
            vdot = dv / T
            A = self.A * self._rate_factor(vdot)
            rhs, m = self.rhs, self._n_sub(dv)
            z = _rk4(lambda t, z: rhs(z, vdot, A), 0.0, z, T / m, m)
        self.z = z
        self.v = v
        return self.d_p * v - z


def quadratic_thresholds(n_ops: int, r_max: float) -> np.ndarray:
    """Stop-operator yield limits r_i = r_max (i / n)^2, i = 1..n (dense at small r, where loops bend).

    Parameters
    ----------
    n_ops : int
        Number of operators.
    r_max : float
        Largest yield limit [V].

    Returns
    -------
    numpy.ndarray
        The n yield limits [V], increasing.
    """
    i = np.arange(1, int(n_ops) + 1, dtype=float)
    return float(r_max) * (i / float(n_ops)) ** 2


class StopPreisach(_Hysteresis):
    """Prandtl-Ishlinskii model of stop type (elastic-plastic elements), a Preisach-type model.

    Stop operator (M. Brokate, J. Sprekels, *Hysteresis and Phase Transitions*, Springer 1996;
    A. Visintin, *Differential Models of Hysteresis*, Springer 1994): for a piecewise-monotone drive,
    ``e_r(k) = min(r, max(-r, e_r(k-1) + v(k) - v(k-1)))`` -- an elastic element that yields at +-r
    (Ishlinskii's spring in series with a Coulomb slider).  The displacement is the elastic strain
    minus what the yielded elements hold back:

        ``y = k_e v - sum_i w_i e_{r_i}(v)``

    With r_i on a quadratic grid (``quadratic_thresholds``, 23 operators by default) and weights from an
    exponential density w_i = w0 exp(-r_i / r_c) (r_i - r_{i-1}).  Every operator starts at e = 0
    (virgin state) at v = 0.  The model has return-point memory and the wiping-out property
    (Mayergoyz, *Mathematical Models of Hysteresis*, Springer 1991, ch. 1): a minor loop closes exactly
    and is forgotten once the drive leaves it.  Note p_r = v - e_r is the play operator, so the model
    equals a play-type Prandtl-Ishlinskii model with slope k_e - sum w at reversal; what differs from the
    project's MPI is the grid, the density and the absence of an output polynomial.

    Rate dependence: the yield limits become r_i (1 + a tanh(|v'| / rate_ref)) (a = ``rate_coeff``).

    Parameters
    ----------
    k_e : float
        Elastic slope [µm/V].
    thresholds : array_like
        Yield limits r_i [V] (> 0).
    weights : array_like
        Weights w_i [µm/V] (>= 0), sum below k_e.
    fs : float
        Sample rate [Hz] (only for the rate dependence).
    rate_coeff, rate_ref : float
        Rate dependence a [-], reference rate [V/s].
    prehistory : array_like or None
        Drive run first and discarded.
    """

    def __init__(self, k_e, thresholds, weights, fs=FS_DEFAULT, rate_coeff=0.0, rate_ref=2.0e4, prehistory=None):
        self.k_e = float(k_e)
        self.r = np.asarray(thresholds, dtype=float).ravel()
        self.w = np.asarray(weights, dtype=float).ravel()
        if self.r.shape != self.w.shape or np.any(self.r <= 0) or np.any(self.w < 0):
            raise ValueError("stop operators need thresholds > 0 and weights >= 0 of equal length")
        if self.w.sum() >= self.k_e:
            raise ValueError("the stop weights must sum below k_e (positive slope at reversal)")
        self._setup(fs, rate_coeff, rate_ref)
        self._rl = self.r.tolist()
        self._wl = self.w.tolist()
        self.reset(prehistory)

    @classmethod
    def from_density(cls, k_e, n_ops=23, r_max=48.0, r_c=15.0, w_total=0.05, **kw):
        """Operators on the quadratic grid with weights from an exponential density.

        Parameters
        ----------
        k_e : float
            Elastic slope [µm/V].
        n_ops : int
            Number of operators (23).
        r_max : float
            Largest yield limit [V]; below half the drive span, a full-range cycle wipes out all memory.
        r_c : float
            Decay of the density [V].
        w_total : float
            Sum of the weights [µm/V].
        **kw
            Passed to the constructor.

        Returns
        -------
        StopPreisach
        """
        r = quadratic_thresholds(n_ops, r_max)
        dr = np.diff(np.concatenate([[0.0], r]))
        w = np.exp(-r / r_c) * dr
        w = w * (w_total / w.sum())
        return cls(k_e, r, w, **kw)

    def _virgin(self):
        self.e = [0.0] * len(self._rl)
        self.v = 0.0

    def step(self, v):
        """Advance one sample to drive ``v`` [V]; returns the displacement [µm]."""
        v = float(v)
        dv = v - self.v
        f = self._rate_factor(dv * self.fs) if self.rate_coeff else 1.0
        s = 0.0
        e = self.e
        for i, (r, w) in enumerate(zip(self._rl, self._wl)):
            r = r * f
            x = e[i] + dv
            x = r if x > r else (-r if x < -r else x)
            e[i] = x
            s += w * x
        self.v = v
        return self.k_e * v - s

    def run(self, v):
        """Outputs for a sequence of drive samples (each operator over the whole sequence; equal to ``step``).

        Parameters
        ----------
        v : array_like
            Drive [V].

        Returns
        -------
        numpy.ndarray
            Displacement [µm].
        """
        v = np.asarray(v, dtype=float).ravel()
        if self.rate_coeff:
            return super().run(v)
        if v.size == 0:
            return v.copy()
        dv = np.diff(np.concatenate([[self.v], v])).tolist()
        total = np.zeros(v.size)
        for i, (r, w) in enumerate(zip(self._rl, self._wl)):
            x = self.e[i]
            ei = [0.0] * v.size
            for k, d in enumerate(dv):
                x += d
                if x > r:
                    x = r
                elif x < -r:
                    x = -r
                ei[k] = x
            self.e[i] = x
            total += w * np.asarray(ei)
        self.v = float(v[-1])
        return self.k_e * v - total


class ColemanHodgdon(_Hysteresis):
    """Coleman-Hodgdon (Duhem-type) hysteresis with a non-odd anhysteretic curve.

    ``dy/dt = alpha |v'| (f(v) - y) + g(v) v'`` (B. D. Coleman, M. L. Hodgdon, "A constitutive relation
    for rate-independent hysteresis in ferromagnetically soft materials", Int. J. Eng. Sci. 24(6),
    1986; J. Oh, D. S. Bernstein, "Semilinear Duhem model for rate-independent and rate-dependent
    hysteresis", IEEE TAC 50(5), 2005), with f(v) = a1 v + a2 v^2 (an
    asymmetric anhysteretic curve, the stack stiffening with the field) and g(v) = g0 + g1 v the slope
    just after a reversal.  On an ascending branch y tends to f(v) - (f'(v) - g(v)) / alpha: the loop's
    half-width.  Rate-independent: with v' constant within a sample, dy/dv = alpha sgn(v') (f - y) + g,
    integrated by RK4 in v on sub-steps of at most ``max_dv``.  Starts at y = 0, v = 0 (virgin).

    Rate dependence: alpha_eff = alpha / (1 + a tanh(|v'| / rate_ref)) (a slower relaxation: wider loops).

    Parameters
    ----------
    alpha : float
        Relaxation rate [1/V].
    a1, a2 : float
        Anhysteretic curve f(v) = a1 v + a2 v^2 [µm/V, µm/V^2].
    g0, g1 : float
        Slope after a reversal g(v) = g0 + g1 v [µm/V, µm/V^2].
    fs : float
        Sample rate [Hz].
    sub_steps : int
        RK4 steps per sample at least.
    max_dv : float
        Largest drive change per RK4 step [V].
    rate_coeff, rate_ref : float
        Rate dependence a [-], reference rate [V/s].
    prehistory : array_like or None
        Drive run first and discarded.
    """

    def __init__(self, alpha, a1, a2=0.0, g0=0.0, g1=0.0, fs=FS_DEFAULT, sub_steps=2, max_dv=0.25,
                 rate_coeff=0.0, rate_ref=2.0e4, prehistory=None):
        self.alpha, self.a1, self.a2, self.g0, self.g1 = (float(x) for x in (alpha, a1, a2, g0, g1))
        if self.alpha <= 0:
            raise ValueError("Coleman-Hodgdon alpha must be > 0")
        self._setup(fs, rate_coeff, rate_ref, sub_steps, max_dv)
        self.reset(prehistory)

    def _virgin(self):
        self.y = 0.0
        self.v = 0.0

    def step(self, v):
        """Advance one sample to drive ``v`` [V]; returns the displacement [µm]."""
        v = float(v)
        dv = v - self.v
        y = self.y
        if dv != 0.0:
            sg = 1.0 if dv > 0 else -1.0
            al = self.alpha / self._rate_factor(dv * self.fs)
            a1, a2, g0, g1 = self.a1, self.a2, self.g0, self.g1
            m = self._n_sub(dv)

            def f(x, y):
                return al * sg * (a1 * x + a2 * x * x - y) + g0 + g1 * x

            y = _rk4(f, self.v, y, dv / m, m)
        self.y = y
        self.v = v
        return y


HYSTERESIS_FAMILIES = {"bouc_wen": BoucWen, "stop_preisach": StopPreisach, "coleman_hodgdon": ColemanHodgdon}


def make_hysteresis(spec: dict, fs: float, rate_coeff: float = 0.0, rate_ref: float = 2.0e4):
    """The hysteresis object of a stage's ``hysteresis`` dict (``family`` + the class's parameters).

    Parameters
    ----------
    spec : dict
        ``{"family": "bouc_wen" | "stop_preisach" | "coleman_hodgdon", ...parameters}``; a stop model may
        give ``n_ops``, ``r_max``, ``r_c``, ``w_total`` instead of thresholds and weights.
    fs : float
        Sample rate [Hz].
    rate_coeff, rate_ref : float
        Rate dependence (the ``rate_dependent_hysteresis`` effect).

    Returns
    -------
    BoucWen or StopPreisach or ColemanHodgdon
    """
    p = dict(spec)
    fam = p.pop("family")
    if fam not in HYSTERESIS_FAMILIES:
        raise ValueError(f"unknown hysteresis family '{fam}' (known: {', '.join(HYSTERESIS_FAMILIES)})")
    kw = dict(fs=fs, rate_coeff=rate_coeff, rate_ref=rate_ref)
    if fam == "stop_preisach" and "thresholds" not in p:
        return StopPreisach.from_density(**p, **kw)
    return HYSTERESIS_FAMILIES[fam](**p, **kw)


# ================================================================================================
# Linear dynamics
# ================================================================================================

def bilinear_tf(num, den, fs, prewarp_hz=None):
    """Bilinear (Tustin) transform of H(s) = num(s) / den(s), optionally pre-warped.

    s = c (z - 1) / (z + 1) with c = 2 fs, or, pre-warped at f_p, c = w_p / tan(w_p / (2 fs)) so that the
    discrete response at f_p equals the continuous one exactly (G. F. Franklin, J. D. Powell,
    M. Workman, *Digital Control of Dynamic Systems*, 3rd ed., ch. 6 "Discrete equivalents";
    A. V. Oppenheim, R. W. Schafer, *Discrete-Time Signal Processing*, the bilinear transformation).  Multiplying by (z + 1)^N:
    sum_i b_i s^(N-i) -> sum_i b_i c^(N-i) (z - 1)^(N-i) (z + 1)^i.  Equal to scipy's
    ``cont2discrete(..., dt=2/c, method='bilinear')``.

    Parameters
    ----------
    num, den : array_like
        Polynomial coefficients in s, highest power first; deg num <= deg den.
    fs : float
        Sample rate [Hz].
    prewarp_hz : float or None
        Pre-warping frequency [Hz] (below fs / 2), or None for c = 2 fs.

    Returns
    -------
    b, a : numpy.ndarray
        Coefficients in z^-1 (a[0] = 1).
    """
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    N = den.size - 1
    if num.size > den.size:
        raise ValueError("improper transfer function")
    num = np.concatenate([np.zeros(den.size - num.size), num])
    if prewarp_hz is None:
        c = 2.0 * fs
    else:
        if not 0 < prewarp_hz < 0.5 * fs:
            raise ValueError(f"pre-warping frequency {prewarp_hz:g} Hz must be in (0, fs/2)")
        wp = 2 * math.pi * prewarp_hz
        c = wp / math.tan(wp / (2.0 * fs))

    def poly(coef):
        out = np.zeros(N + 1)
        for i, bi in enumerate(coef):          # bi multiplies s^(N-i)
            p = np.array([1.0])
            for _ in range(N - i):
                p = np.polymul(p, [1.0, -1.0])
            for _ in range(i):
                p = np.polymul(p, [1.0, 1.0])
            out += bi * c ** (N - i) * p
        return out

    b, a = poly(num), poly(den)
    return b / a[0], a / a[0]


def foh_ss(A, B, C, D, fs):
    """Exact discretisation for a piecewise-linear input (first-order, "triangle" hold), with feed-through.

    With u(t_k + tau) = u_k + (u_{k+1} - u_k) tau / T the state obeys x_{k+1} = Phi x_k + (G1 - G2) u_k
    + G2 u_{k+1}, where Phi = e^{AT}, G1 = int_0^T e^{A s} ds B and G2 = (1/T) int_0^T e^{A(T-s)} B s ds,
    all read off one matrix exponential exp([[A, B, 0], [0, 0, I], [0, 0, 0]] T) (blocks (1,1), (1,2) and
    (1,3) / T; the triangle-hold equivalent of Franklin, Powell & Workman ch. 6, C. Van Loan, "Computing integrals involving the matrix
    exponential", IEEE TAC 23(3), 1978).  With xi_k = x_k - G2 u_k the recursion is causal:
    xi_{k+1} = Phi xi_k + (Phi G2 + G1 - G2) u_k, y_k = C xi_k + (C G2 + D) u_k -- the output at t_k
    depends on u_k itself (direct feed-through).

    Parameters
    ----------
    A, B, C, D : array_like
        Continuous state space (n x n, n x 1, 1 x n, 1 x 1).
    fs : float
        Sample rate [Hz].

    Returns
    -------
    Ad, Bd, Cd, Dd : numpy.ndarray
        Discrete state space.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    C = np.asarray(C, dtype=float).reshape(-1, A.shape[0])
    D = np.asarray(D, dtype=float).reshape(C.shape[0], B.shape[1])
    n, m = B.shape
    T = 1.0 / fs
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A
    M[:n, n:n + m] = B
    M[n:n + m, n + m:] = np.eye(m)
    E = linalg.expm(M * T)
    Phi = E[:n, :n]
    G1 = E[:n, n:n + m]
    G2 = E[:n, n + m:] / T
    return Phi, Phi @ G2 + G1 - G2, C, C @ G2 + D


def _second_order(freq_hz, damping, gain=1.0):
    w = 2 * math.pi * freq_hz
    return np.array([gain * w * w]), np.array([1.0, 2 * damping * w, w * w])


class DiscreteFilter:
    """A discrete transfer function b(z^-1) / a(z^-1) with its state kept between calls.

    Parameters
    ----------
    b, a : array_like
        Coefficients in z^-1.
    """

    def __init__(self, b, a):
        a = np.asarray(a, dtype=float)
        self.b = np.asarray(b, dtype=float) / a[0]
        self.a = a / a[0]
        n = max(self.a.size, self.b.size)
        self.b = np.concatenate([self.b, np.zeros(n - self.b.size)])
        self.a = np.concatenate([self.a, np.zeros(n - self.a.size)])
        self.reset()

    def reset(self):
        """Zero state (at rest with a zero input)."""
        self.zi = np.zeros(self.a.size - 1)

    def run(self, x):
        """Filter a sequence from the current state.

        Parameters
        ----------
        x : array_like
            Input samples.

        Returns
        -------
        numpy.ndarray
            Output samples.
        """
        x = np.asarray(x, dtype=float).ravel()
        if self.zi.size == 0:
            return self.b[0] * x
        y, self.zi = signal.lfilter(self.b, self.a, x, zi=self.zi)
        return y

    def step(self, x):
        """One sample."""
        return float(self.run([x])[0])

    def freqresp(self, f_hz, fs):
        """Complex response at frequencies ``f_hz`` [Hz]."""
        _, h = signal.freqz(self.b, self.a, worN=np.atleast_1d(f_hz), fs=fs)
        return h


def _discretise(num, den, fs, method, prewarp_hz):
    if method == "tustin":
        b, a = bilinear_tf(num, den, fs, prewarp_hz)
        return DiscreteFilter(b, a)
    if method == "foh":
        A, B, C, D = signal.tf2ss(num, den)
        Ad, Bd, Cd, Dd = foh_ss(A, B, C, D, fs)
        b, a = signal.ss2tf(Ad, Bd, Cd, Dd)
        return DiscreteFilter(np.atleast_1d(np.squeeze(b)), a)
    raise ValueError(f"unknown discretisation '{method}' (tustin, foh)")


def _auto_prewarp(freq_hz, fs):
    """Pre-warp at the section's own frequency when it is well inside the band, else plain bilinear."""
    return freq_hz if freq_hz < 0.45 * fs else None


class LinearPart:
    """Amplifier + stack dynamics: a gain and second-order sections, discretised by Tustin or FOH.

    H(s) = k prod_j w_j^2 / (s^2 + 2 zeta_j w_j s + w_j^2).  ``method='tustin'``: each section by the
    bilinear transform pre-warped at its own natural frequency (``prewarp='each'``; a section above
    0.45 fs gets the plain bilinear transform), or the whole product as one 4th-order transfer function
    pre-warped at one frequency (``prewarp=f_hz``) or not at all (``prewarp=None``).  ``method='foh'``:
    each section exactly for a piecewise-linear input (``foh_ss``).  Sections are separate blocks, so a
    slew limit can sit between the amplifier section and the stack section.

    Parameters
    ----------
    gain : float
        DC gain k [V/V or -].
    sections : list of (freq_hz, damping)
        Second-order sections, the amplifier's first.
    fs : float
        Sample rate [Hz].
    method : str
        ``tustin`` or ``foh``.
    prewarp : "each", float or None
        Pre-warping for ``tustin``.
    """

    def __init__(self, gain, sections, fs, method="tustin", prewarp="each"):
        self.gain = float(gain)
        self.sections = [(float(f), float(z)) for f, z in sections]
        self.fs = float(fs)
        self.method = method
        self.prewarp = prewarp
        if method == "tustin" and prewarp != "each":
            num, den = np.array([1.0]), np.array([1.0])
            for f, z in self.sections:
                n_, d_ = _second_order(f, z)
                num, den = np.polymul(num, n_), np.polymul(den, d_)
            pw = None if prewarp is None else float(prewarp)
            self.blocks = [_discretise(num, den, fs, "tustin", pw)]
        else:
            self.blocks = [_discretise(*_second_order(f, z), fs, method,
                                       _auto_prewarp(f, fs) if method == "tustin" else None)
                           for f, z in self.sections]

    def reset(self):
        """Zero state."""
        for b in self.blocks:
            b.reset()

    def run(self, x, between=None):
        """Filter ``x``; ``between(y)`` (if given) acts on the signal after the first block.

        Parameters
        ----------
        x : array_like
            Input.
        between : callable or None
            A nonlinearity between the first and the second block (the amplifier's slew limit).

        Returns
        -------
        y : numpy.ndarray
            Output.
        after_first : numpy.ndarray
            The signal after the first block (and ``between``): the amplifier output for a stage.
        """
        y = self.gain * np.asarray(x, dtype=float)
        first = None
        for i, b in enumerate(self.blocks):
            y = b.run(y)
            if i == 0:
                if between is not None:
                    y = between(y)
                first = y
        return y, first

    def freqresp(self, f_hz):
        """Complex discrete response at ``f_hz`` [Hz], gain included."""
        h = self.gain * np.ones(np.atleast_1d(f_hz).size, dtype=complex)
        for b in self.blocks:
            h = h * b.freqresp(f_hz, self.fs)
        return h


# ================================================================================================
# Effects
# ================================================================================================

def log_creep(x, fs, gamma, t0=0.01):
    """Logarithmic creep after every change of the displacement (Jung & Gweon), by superposition.

    H. Jung, D.-G. Gweon, "Creep characteristics of piezoelectric actuators", Rev. Sci. Instrum. 71(4),
    2000: after a step the displacement grows as d(t) = d_0 [1 + gamma log10(t / t_0)].  Written regular
    at t = 0 as d_0 [1 + gamma log10(1 + t / t_0)] (the same for t >> t_0) and applied to every increment
    of the hysteresis output (linear superposition, as D. Croft, G. Shed, S. Devasia, "Creep, hysteresis,
    and vibration compensation for piezoactuators", J. Dyn. Syst. Meas. Control 123, 2001):
    y_k = x_k + gamma sum_j (x_j - x_{j-1}) log10(1 + (k - j) / (fs t_0)), by FFT convolution.
    Unbounded (a decade of time adds gamma of the step): unlike a bank of first-order lags it never settles.

    Parameters
    ----------
    x : array_like
        Displacement without creep [µm] (x_{-1} = 0: the stage at rest before the record).
    fs : float
        Sample rate [Hz].
    gamma : float
        Creep per decade of time [-] (Jung & Gweon: 0.01-0.02).
    t0 : float
        Time [s] after which the logarithm takes over.

    Returns
    -------
    numpy.ndarray
        Displacement with creep [µm].
    """
    x = np.asarray(x, dtype=float)
    if gamma == 0 or x.size == 0:
        return x.copy()
    dx = np.diff(np.concatenate([[0.0], x]))
    kern = gamma * np.log10(1.0 + np.arange(x.size) / (fs * t0))
    return x + signal.fftconvolve(dx, kern)[:x.size]


def fractional_delay(x, delay_samples, x_rest=0.0):
    """A delay of D samples: whole samples by shifting, the fraction by linear interpolation.

    y_k = (1 - d) x_{k-N} + d x_{k-N-1}, N = floor(D), d = D - N (first-order Lagrange interpolation,
    T. I. Laakso, V. Valimaki, M. Karjalainen, U. K. Laine, "Splitting the unit delay", IEEE Signal
    Processing Magazine 13(1), 1996): exact for a whole number of samples, a low-pass of the fraction
    otherwise (not the all-pass of a Thiran filter).  Samples before the record are ``x_rest``.

    Parameters
    ----------
    x : array_like
        Signal.
    delay_samples : float
        D >= 0 [samples].
    x_rest : float
        The value before the first sample.

    Returns
    -------
    numpy.ndarray
        Delayed signal, same length.
    """
    x = np.asarray(x, dtype=float)
    if delay_samples < 0:
        raise ValueError("delay must be >= 0")
    N = int(math.floor(delay_samples))
    d = delay_samples - N
    pad = np.concatenate([np.full(N + 1, x_rest), x])
    a = pad[1:1 + x.size]          # x_{k-N}
    b = pad[:x.size]               # x_{k-N-1}
    return (1.0 - d) * a + d * b if d > 0 else a.copy()


def slew_limit(v, fs, rise_v_per_s, fall_v_per_s=None, v0=0.0):
    """The amplifier output limited in rate, rising and falling limits apart (source/sink current).

    In continuous time dV/dt follows the command c(t) when |c'| allows and is held at +S_rise / -S_fall
    otherwise.  The command is piecewise linear (the DAC ramp), monotone within a sample, so the
    limited output at the end of a sample is V_k = V_{k-1} + clip(c_k - V_{k-1}, -S_fall T, S_rise T):
    catching up with a monotone command happens within the sample iff the end value can be reached.
    A stack of capacitance C on an amplifier sourcing I+ and sinking I- has S = I / C (a PI E-505 class
    amplifier: 0.1 A into 1.5 µF, 6.7e4 V/s), and the two often differ.

    Parameters
    ----------
    v : array_like
        Command (amplifier output without the limit) [V].
    fs : float
        Sample rate [Hz].
    rise_v_per_s, fall_v_per_s : float
        Largest rising and falling rates [V/s] (fall = rise when None).
    v0 : float
        The output before the first sample.

    Returns
    -------
    numpy.ndarray
        Limited output [V].
    """
    v = np.asarray(v, dtype=float)
    up = rise_v_per_s / fs
    dn = (rise_v_per_s if fall_v_per_s is None else fall_v_per_s) / fs
    out = np.empty(v.size)
    y = float(v0)
    for k, c in enumerate(v.tolist()):
        dc = c - y
        if dc > up:
            y += up
        elif dc < -dn:
            y -= dn
        else:
            y = c
        out[k] = y
    return out


def asymmetric_soft_clip(x, upper_knee, upper_soft, lower_knee, lower_soft):
    """Travel limits of different hardness up and down: identity between the knees, tanh beyond.

    y = x on [lower_knee, upper_knee]; above, y = upper_knee + s_u tanh((x - upper_knee) / s_u) (tends to
    upper_knee + s_u); below, y = lower_knee - s_l tanh((lower_knee - x) / s_l).  Continuous with its
    first two derivatives at the knees; the result is shifted so that y(0) = 0 (the rest position).

    Parameters
    ----------
    x : array_like
        Displacement [µm].
    upper_knee, upper_soft, lower_knee, lower_soft : float
        Knees [µm] (lower < upper) and soft widths [µm] (> 0).

    Returns
    -------
    numpy.ndarray
        Limited displacement [µm].
    """
    x = np.asarray(x, dtype=float)
    if not (lower_knee < upper_knee and upper_soft > 0 and lower_soft > 0):
        raise ValueError("asymmetric saturation needs lower_knee < upper_knee and soft widths > 0")

    def f(x):
        y = np.array(x, dtype=float, copy=True)
        hi = x > upper_knee
        lo = x < lower_knee
        y[hi] = upper_knee + upper_soft * np.tanh((x[hi] - upper_knee) / upper_soft)
        y[lo] = lower_knee - lower_soft * np.tanh((lower_knee - x[lo]) / lower_soft)
        return y

    return f(x) - f(np.zeros(1))[0]


def thermal_drift(n, fs, slope_um_per_s=0.0, warmup_um=0.0, tau_s=1.0, on_since_s=0.0):
    """Input-independent drift: ambient temperature ramp plus the warm-up of a first-order thermal mass.

    The stage's temperature rise theta obeys tau dtheta/dt = theta_inf - theta from switch-on; its
    expansion (with the sensor's own) is proportional to theta, so the reading moves by
    W (1 - exp(-(t + t_on) / tau)) - W (1 - exp(-t_on / tau)) from the record's start (t_on: how long the
    stage had been on before), plus a linear ambient drift r t.  Computed as the exact recursion of the
    first-order lag, theta_{k+1} = theta_inf + (theta_k - theta_inf) exp(-T / tau).

    Parameters
    ----------
    n : int
        Number of samples.
    fs : float
        Sample rate [Hz].
    slope_um_per_s : float
        Linear drift r [µm/s].
    warmup_um : float
        Full warm-up W [µm].
    tau_s : float
        Thermal time constant [s].
    on_since_s : float
        Time the stage had been on before the first sample [s].

    Returns
    -------
    numpy.ndarray
        Drift [µm], zero at the first sample.
    """
    k = np.arange(n)
    t = k / fs
    q = math.exp(-1.0 / (fs * tau_s))
    theta0 = -math.expm1(-on_since_s / tau_s)          # fraction of the warm-up done at the record start
    # theta_k = 1 + (theta0 - 1) q^k (the recursion's closed form)
    theta = 1.0 + (theta0 - 1.0) * q ** k
    return slope_um_per_s * t + warmup_um * (theta - theta0)


def gain_drift(n, fs, fraction, time_s, mode="linear"):
    """Multiplier of the stroke that drifts with time: the stroke per volt changes (d33 with temperature).

    ``linear``: m(t) = 1 + fraction t / time_s; ``first_order``: m(t) = 1 + fraction (1 - exp(-t / time_s)).
    In ``linear`` mode the stroke is multiplied by 1 + fraction at t = time_s.

    Parameters
    ----------
    n : int
        Number of samples.
    fs : float
        Sample rate [Hz].
    fraction : float
        Relative change [-] at ``time_s`` (linear) or finally (first order).
    time_s : float
        Time scale [s].
    mode : str
        ``linear`` or ``first_order``.

    Returns
    -------
    numpy.ndarray
        m(t_k).
    """
    t = np.arange(n) / fs
    if mode == "linear":
        return 1.0 + fraction * t / time_s
    if mode == "first_order":
        return 1.0 - fraction * np.expm1(-t / time_s)
    raise ValueError("gain drift mode must be linear or first_order")


def resonance_tf(freq_hz, damping, zero_ratio, zero_damping):
    """A lightly damped mode with its anti-resonance: the collocated pole/zero pair of a loaded stage.

    H(s) = (w_p / w_z)^2 (s^2 + 2 zeta_z w_z s + w_z^2) / (s^2 + 2 zeta_p w_p s + w_p^2), unit DC gain;
    w_z = zero_ratio w_p (> 1: the mode adds motion above it; the peak is about
    (zero_ratio^2 - 1) / (2 zeta_p) above 1 at f_p for small zero_ratio - 1).

    Parameters
    ----------
    freq_hz, damping : float
        The mode's frequency [Hz] and damping [-].
    zero_ratio, zero_damping : float
        w_z / w_p and the zeros' damping.

    Returns
    -------
    num, den : numpy.ndarray
        Continuous transfer function.
    """
    wp = 2 * math.pi * freq_hz
    wz = zero_ratio * wp
    g = (wp / wz) ** 2
    return g * np.array([1.0, 2 * zero_damping * wz, wz * wz]), np.array([1.0, 2 * damping * wp, wp * wp])


def sensor_tf(cutoff_hz, damping=0.8):
    """Second-order sensor conditioner w_c^2 / (s^2 + 2 zeta w_c s + w_c^2) (zeta 0.8: no overshoot to speak of).

    ``simulate`` discretises it by the bilinear transform pre-warped at ``SENSOR_PREWARP_HZ`` (1 kHz) for
    every cut-off (also above Nyquist), so that the response changes smoothly with the level.

    Parameters
    ----------
    cutoff_hz : float
        Natural frequency [Hz].
    damping : float
        Damping [-].

    Returns
    -------
    num, den : numpy.ndarray
        Continuous transfer function.
    """
    return _second_order(cutoff_hz, damping)


#: the one-effect variants; where a catalog effect of ``piezo-diagnose`` covers the same physics, its name
EFFECTS = ("creep", "time_delay", "sensor_lowpass", "thermal_drift", "gain_drift", "rate_dependent_hysteresis",
           "asymmetric_saturation", "electrostriction", "resonance", "slew_rate_limit")
CATALOG_NAME = {e: e for e in EFFECTS}   # every one is in the catalog (gain_drift since issue 11)


def effect_spec(effect: str, level_db: float = 0.0) -> dict:
    """The parameters of ``effect`` at ``level_db`` dB relative to its nominal size (0 dB).

    Size s = 10^(level_db / 20) multiplies the nominal size: creep gamma 0.01 per decade (t0 10 ms);
    delay 1 sample; sensor cut-off 3 kHz / s (second order, zeta 0.8); drift 10 nm/s and a 20 nm warm-up
    (tau 1 s); gain drift +1 % at 3.5 s; rate dependence a = 0.3 at 2e4 V/s; saturation: upper knee at
    17 - 3.5 s µm (not below 7.5 µm; 13.5 µm at 0 dB, above the stroke as s -> 0) with a soft width of
    2 s µm, lower knee at -1 + 1.3 s µm with 0.6 s µm; electrostriction 7.5e-6 s µm/V^2 (0.5 % of the
    stroke at 100 V and 0 dB); resonance 900 Hz, zeta 0.02, zeros at (1 + 0.005 s) f_p with damping
    0.02 (1 + s/2) (peak x1.5 at 0 dB); slew limit 2e5 V/s up, 1.6e5 V/s down, divided by s.  Every
    effect tends to nothing as the level goes to -inf dB.

    Parameters
    ----------
    effect : str
        One of ``EFFECTS``.
    level_db : float
        Level [dB] relative to the nominal size.

    Returns
    -------
    dict
        ``{"type": effect, ...parameters}``.
    """
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect '{effect}' (known: {', '.join(EFFECTS)})")
    if not math.isfinite(level_db):
        raise ValueError("level must be a finite number of dB")
    s = 10.0 ** (level_db / 20.0)
    top = NOMINAL_STROKE_UM
    table = {
        "creep": {"gamma": 0.01 * s, "t0_s": 0.01},
        "time_delay": {"delay_samples": 1.0 * s},
        "sensor_lowpass": {"cutoff_hz": 3000.0 / s, "damping": 0.8},
        "thermal_drift": {"slope_um_per_s": 0.01 * s, "warmup_um": 0.02 * s, "tau_s": 1.0, "on_since_s": 0.0},
        "gain_drift": {"fraction": 0.01 * s, "time_s": 3.5, "mode": "linear"},
        "rate_dependent_hysteresis": {"rate_coeff": 0.3 * s, "rate_ref_v_per_s": 2.0e4},
        "asymmetric_saturation": {"upper_knee_um": max(top + 2.0 - 3.5 * s, 0.5 * top), "upper_soft_um": 2.0 * s,
                                  "lower_knee_um": -1.0 + 1.3 * s, "lower_soft_um": 0.6 * s},
        "electrostriction": {"coeff_um_per_v2": 7.5e-6 * s},
        "resonance": {"freq_hz": 900.0, "damping": 0.02, "zero_ratio": 1.0 + 0.005 * s,
                      "zero_damping": 0.02 * (1.0 + 0.5 * s)},
        "slew_rate_limit": {"rise_v_per_s": 2.0e5 / s, "fall_v_per_s": 1.6e5 / s},
    }
    return {"type": effect, **table[effect]}


# ================================================================================================
# Stages
# ================================================================================================

@dataclass
class StageSpec:
    """One simulated stage.

    Parameters
    ----------
    name : str
        Catalogue name.
    hysteresis : dict
        ``{"family": ..., parameters}`` (see ``make_hysteresis``); acts on the stack voltage [V].
    linear : dict
        ``{"gain": k_a, "sections": [[f_hz, zeta], ...], "method": "tustin" | "foh", "prewarp": "each" |
        f_hz | None}`` (see ``LinearPart``).
    order : str
        ``linear_hysteresis`` (dynamics, then hysteresis: seed 000) or ``hammerstein`` (hysteresis first).
    effects : list of dict
        ``effect_spec`` dicts.
    noise_um : float
        Gaussian sensor noise [µm rms].
    fs : float
        Sample rate [Hz].
    input_range : tuple
        Amplifier input range [V].
    prehistory : str or None
        None: the virgin state; ``"decaying"``: a decaying 5 Hz sine run first and discarded.
    description : str
        One line.
    """

    name: str
    hysteresis: dict
    linear: dict
    order: str = "linear_hysteresis"
    effects: list = field(default_factory=list)
    noise_um: float = 0.004
    fs: float = FS_DEFAULT
    input_range: tuple = INPUT_RANGE
    prehistory: str | None = None
    description: str = ""

    def to_dict(self) -> dict:
        """A JSON-ready copy."""
        return json.loads(json.dumps(asdict(self)))


_BW_TUSTIN = StageSpec(
    name="bw_tustin",
    hysteresis={"family": "bouc_wen", "d_p": 0.175, "A": 0.05, "beta": 0.03, "gamma": 0.01, "n": 1.0},
    linear={"gain": AMPLIFIER_GAIN, "sections": [[2000.0, 0.7], [11000.0, 0.25]], "method": "tustin",
            "prewarp": "each"},
    order="linear_hysteresis",
    description="Bouc-Wen (n = 1) after a 2 kHz amplifier and an 11 kHz stack mode, Tustin pre-warped per section",
)

STAGES = {
    "bw_tustin": _BW_TUSTIN,
    "stop_preisach_foh": StageSpec(
        name="stop_preisach_foh",
        hysteresis={"family": "stop_preisach", "k_e": 0.173, "n_ops": 23, "r_max": 48.0, "r_c": 15.0,
                    "w_total": 0.085},
        linear={"gain": AMPLIFIER_GAIN, "sections": [[1800.0, 0.6], [16000.0, 0.2]], "method": "foh",
                "prewarp": None},
        order="linear_hysteresis",
        description="23 stop operators on a quadratic grid after a 1.8 kHz amplifier and a 16 kHz stack mode, exact FOH",
    ),
    "hammerstein_bw": StageSpec(
        name="hammerstein_bw",
        hysteresis={"family": "bouc_wen", "d_p": 0.175, "A": 0.04, "beta": 0.0165, "gamma": 0.0055, "n": 1.5},
        linear={"gain": AMPLIFIER_GAIN, "sections": [[2200.0, 0.75], [12000.0, 0.3]], "method": "tustin",
                "prewarp": 2200.0},
        order="hammerstein",
        description="Bouc-Wen (n = 1.5) first, then one 4th-order Tustin block pre-warped at 2.2 kHz (Hammerstein)",
    ),
    "duhem_foh": StageSpec(
        name="duhem_foh",
        hysteresis={"family": "coleman_hodgdon", "alpha": 0.13, "a1": 0.135, "a2": 3.0e-4, "g0": 0.04, "g1": 2.0e-4},
        linear={"gain": AMPLIFIER_GAIN, "sections": [[2500.0, 0.65], [14000.0, 0.3]], "method": "foh",
                "prewarp": None},
        order="linear_hysteresis",
        description="Coleman-Hodgdon (Duhem) with a quadratic anhysteretic curve after 2.5 kHz + 14 kHz, exact FOH",
    ),
    "bw_prehistory": StageSpec(
        name="bw_prehistory",
        hysteresis=dict(_BW_TUSTIN.hysteresis),
        linear=copy.deepcopy(_BW_TUSTIN.linear),
        order="linear_hysteresis",
        prehistory="decaying",
        description="bw_tustin started mid-history (a decaying 5 Hz sine run first and discarded)",
    ),
}


def null_stage(name: str) -> StageSpec:
    """The stage ``name`` without any effect (a copy).

    Parameters
    ----------
    name : str
        A key of ``STAGES``.

    Returns
    -------
    StageSpec
    """
    if name not in STAGES:
        raise ValueError(f"unknown stage '{name}' (known: {', '.join(STAGES)})")
    return copy.deepcopy(STAGES[name])


def stage(name: str, effect: str | None = None, level_db: float = 0.0) -> StageSpec:
    """The stage ``name`` with one effect at ``level_db`` (or the null stage: ``effect`` None / "null").

    Parameters
    ----------
    name : str
        A key of ``STAGES``.
    effect : str or None
        One of ``EFFECTS``, or None / ``"null"``.
    level_db : float
        Level [dB] relative to the effect's nominal size (``effect_spec``).

    Returns
    -------
    StageSpec
    """
    sp = null_stage(name)
    if effect in (None, "null", "none"):
        return sp
    sp.effects = [effect_spec(effect, level_db)]
    sp.name = f"{name}+{effect}@{level_db:+g}dB"
    return sp


def variants(name: str, level_db: float = 0.0) -> dict:
    """The null stage and every one-effect variant at one level.

    Parameters
    ----------
    name : str
        A key of ``STAGES``.
    level_db : float
        Level [dB].

    Returns
    -------
    dict
        ``{"null": StageSpec, effect: StageSpec, ...}``.
    """
    out = {"null": null_stage(name)}
    for e in EFFECTS:
        out[e] = stage(name, e, level_db)
    return out


def _prehistory_signal(kind, fs):
    """The drive [V, amplifier input] run before the record: 1 s of a 5 Hz sine decaying from full range, 0 V at both ends."""
    if kind is None:
        return None
    if isinstance(kind, str):
        if kind != "decaying":
            raise ValueError(f"unknown prehistory '{kind}' (decaying)")
        t = np.arange(int(round(1.0 * fs))) / fs
        half = 0.5 * (INPUT_RANGE[1] - INPUT_RANGE[0])
        u = INPUT_RANGE[0] + half * np.exp(-t / 0.4) * (1.0 - np.cos(2 * np.pi * 5.0 * t))   # 0 V at both ends
        return np.clip(u, *INPUT_RANGE)
    return np.asarray(kind, dtype=float)


def simulate(spec: StageSpec, u, seed: int = 0, prehistory=None) -> dict:
    """Simulate a stage on the amplifier input ``u`` (recording convention: d[k] responds to u[0..k-1]).

    Parameters
    ----------
    spec : StageSpec
        The stage.
    u : array_like
        Amplifier input [V], one value a sample.
    seed : int
        Seed of the sensor noise.
    prehistory : array_like or None
        A drive [V] run first and discarded (overrides ``spec.prehistory``); the record then starts
        where it ended, with the effects' clocks (drift, gain drift, creep) running since its start.

    Returns
    -------
    dict
        ``t`` [s], ``u`` [V], ``U`` [V] (amplifier output, sampled like d), ``d_true`` (noise-free
        reading) and ``d_meas`` (with noise) [µm], ``fs`` [Hz], ``stage`` (name).
    """
    fs = float(spec.fs)
    u = np.asarray(u, dtype=float).ravel()
    if u.size < 2:
        raise ValueError("need at least two input samples")
    if not np.all(np.isfinite(u)):
        raise ValueError("input has NaN/inf")
    pre = _prehistory_signal(spec.prehistory, fs) if prehistory is None else np.asarray(prehistory, dtype=float)
    n_pre = 0 if pre is None else pre.size
    full = u if pre is None else np.concatenate([pre, u])
    w = np.concatenate([[0.0], full[:-1]])           # the drive at tick k: u[k-1] (the DAC ramp)
    eff = {e["type"]: e for e in spec.effects}
    for e in spec.effects:
        if e["type"] not in EFFECTS:
            raise ValueError(f"unknown effect '{e['type']}'")
    n = w.size

    if "time_delay" in eff:
        w = fractional_delay(w, eff["time_delay"]["delay_samples"], 0.0)

    lin = spec.linear
    k_a = float(lin["gain"])
    # unit DC gain: the amplifier's gain k_a is applied in front (or inside the first section, below)
    lp = LinearPart(1.0, lin["sections"], fs, lin.get("method", "tustin"), lin.get("prewarp", "each"))
    slew = None
    if "slew_rate_limit" in eff:
        e = eff["slew_rate_limit"]
        slew = lambda y: slew_limit(y, fs, e["rise_v_per_s"], e.get("fall_v_per_s"))   # noqa: E731
    rd = eff.get("rate_dependent_hysteresis")
    hyst = make_hysteresis(spec.hysteresis, fs, rd["rate_coeff"] if rd else 0.0,
                           rd["rate_ref_v_per_s"] if rd else 2.0e4)

    if spec.order == "linear_hysteresis":
        if len(lp.blocks) > 1:          # amplifier section -> slew limit -> stack section
            v, U = lp.run(k_a * w, between=slew)
        else:                           # one 4th-order block: the slew limit acts on k_a u in front of it
            U = slew(k_a * w) if slew else k_a * w
            v, _ = lp.run(U)
    elif spec.order == "hammerstein":
        U = slew(k_a * w) if slew else k_a * w
        v = U
    else:
        raise ValueError(f"unknown order '{spec.order}' (linear_hysteresis, hammerstein)")

    x = hyst.run(v)
    if "electrostriction" in eff:
        x = x + eff["electrostriction"]["coeff_um_per_v2"] * v * v
    if "gain_drift" in eff:
        e = eff["gain_drift"]
        x = x * gain_drift(n, fs, e["fraction"], e["time_s"], e.get("mode", "linear"))
    if "creep" in eff:
        x = log_creep(x, fs, eff["creep"]["gamma"], eff["creep"].get("t0_s", 0.01))
    if "asymmetric_saturation" in eff:
        e = eff["asymmetric_saturation"]
        x = asymmetric_soft_clip(x, e["upper_knee_um"], e["upper_soft_um"], e["lower_knee_um"], e["lower_soft_um"])
    if spec.order == "hammerstein":
        x, _ = lp.run(x)
    if "resonance" in eff:
        e = eff["resonance"]
        num, den = resonance_tf(e["freq_hz"], e["damping"], e["zero_ratio"], e["zero_damping"])
        x = DiscreteFilter(*bilinear_tf(num, den, fs, _auto_prewarp(e["freq_hz"], fs))).run(x)
    if "sensor_lowpass" in eff:
        e = eff["sensor_lowpass"]
        fc = e["cutoff_hz"]
        x = DiscreteFilter(*bilinear_tf(*sensor_tf(fc, e.get("damping", 0.8)), fs, SENSOR_PREWARP_HZ)).run(x)
    if "thermal_drift" in eff:
        e = eff["thermal_drift"]
        x = x + thermal_drift(n, fs, e["slope_um_per_s"], e["warmup_um"], e.get("tau_s", 1.0),
                              e.get("on_since_s", 0.0))
    d_true = x[n_pre:]
    U = np.asarray(U)[n_pre:]
    rng = np.random.default_rng(seed)
    d_meas = d_true + float(spec.noise_um) * rng.standard_normal(d_true.size)
    return {"t": np.arange(u.size) / fs, "u": u.copy(), "U": U.copy(), "d_true": d_true.copy(),
            "d_meas": d_meas, "fs": fs, "stage": spec.name}


# ================================================================================================
# Excitations
# ================================================================================================

def _ramp_join(parts, fs, ramp_s=0.005):
    """Concatenate segments with a short straight ramp wherever one ends away from where the next starts."""
    out = [np.asarray(parts[0], dtype=float)]
    k = max(2, int(round(ramp_s * fs)))
    for p in parts[1:]:
        p = np.asarray(p, dtype=float)
        a, b = out[-1][-1], p[0]
        if abs(a - b) > 1e-9:
            out.append(np.linspace(a, b, k + 2)[1:-1])
        out.append(p)
    return np.concatenate(out)


def calibration(fs: float = FS_DEFAULT, cycles: int = 3, chirp_s: float = 1.0, f0: float = 1.0,
                f1: float = 1000.0, u_range=INPUT_RANGE) -> np.ndarray:
    """What a user identifies with: a 1 Hz full-range sine, then a 1-1000 Hz linear chirp over the range.

    u = lo + (hi - lo)/2 (1 - cos phi), phi = 2 pi t (sine, ``cycles`` periods) and then
    phi = 2 pi (f0 t + (f1 - f0) t^2 / (2 T)) (chirp); both start and end at lo.

    Parameters
    ----------
    fs : float
        Sample rate [Hz].
    cycles : int
        Periods of the 1 Hz sine.
    chirp_s : float
        Chirp duration [s].
    f0, f1 : float
        Chirp start and end frequency [Hz].
    u_range : tuple
        Input range [V].

    Returns
    -------
    numpy.ndarray
        u [V].
    """
    lo, hi = u_range
    a = 0.5 * (hi - lo)
    t1 = np.arange(int(round(cycles * fs))) / fs
    s = lo + a * (1 - np.cos(2 * np.pi * t1))
    t2 = np.arange(int(round(chirp_s * fs))) / fs
    c = lo + a * (1 - np.cos(2 * np.pi * (f0 * t2 + 0.5 * (f1 - f0) / chirp_s * t2 ** 2)))
    return np.concatenate([s, c])


def _steps(fs, duration, u_range, seed):
    lo, hi = u_range
    levels = np.array([0.6, 0.15, 0.9, 0.35, 0.75, 0.05, 0.5, 0.95, 0.25])
    if seed:
        levels = np.random.default_rng(seed).permutation(levels)
    levels = lo + (hi - lo) * levels
    n = int(round(duration * fs))
    hold = n // levels.size
    u = np.repeat(levels, hold)
    return np.concatenate([u, np.full(n - u.size, levels[-1])])


def _triangles(fs, duration, u_range, f_lo=2.0, f_hi=200.0):
    lo, hi = u_range
    lo, hi = lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo)
    n = int(round(duration * fs))
    t = np.arange(n) / fs
    # frequency rising geometrically: f(t) = f_lo (f_hi/f_lo)^(t/T); phase = integral of f
    k = math.log(f_hi / f_lo) / duration
    cyc = f_lo * np.expm1(k * t) / k
    frac = cyc % 1.0
    return lo + (hi - lo) * (1.0 - np.abs(1.0 - 2.0 * frac))


def _multisine(fs, duration, u_range, seed, f_lo=5.0, f_hi=2000.0, lines=20):
    lo, hi = u_range
    n = int(round(duration * fs))
    t = np.arange(n) / fs
    df = 1.0 / duration
    f = np.unique(np.round(np.geomspace(f_lo, f_hi, lines) / df) * df)
    k = np.arange(1, f.size + 1)
    ph = -np.pi * k * (k - 1) / f.size                      # Schroeder phases: a low crest factor
    if seed:
        ph = ph + np.random.default_rng(seed).uniform(0, 2 * np.pi, f.size)
    x = np.sum(np.sin(2 * np.pi * f[:, None] * t[None, :] + ph[:, None]), axis=0)
    x = x / np.max(np.abs(x))
    mid = 0.5 * (lo + hi)
    return mid + 0.38 * (hi - lo) * x


def diagnosis_excitation(fs: float = FS_DEFAULT, kind: str = "mixed", seed: int = 0, u_range=INPUT_RANGE) -> np.ndarray:
    """Records for ``piezo-diagnose``: held steps, triangles at a rising rate, a multisine, or all three.

    ``steps``: 9 held levels (5-95 % of the range, 1 s); ``triangles``: 5-95 % triangles whose frequency
    rises geometrically from 2 to 200 Hz (1.25 s; the rate from 360 to 36 000 V/s on the stack);
    ``multisine``: 20 log-spaced lines 5 Hz - 2 kHz on the period (Schroeder phases, 12-88 % of the range,
    1.2 s); ``mixed``: 20 ms at rest, steps, triangles and multisine joined by 5 ms ramps (3.5 s).
    Every kind starts at rest (0 V for 20 ms) and stays within ``u_range``.

    Parameters
    ----------
    fs : float
        Sample rate [Hz].
    kind : str
        ``steps``, ``triangles``, ``multisine`` or ``mixed``.
    seed : int
        0: the fixed design; another value permutes the step levels and randomises the multisine phases.
    u_range : tuple
        Input range [V].

    Returns
    -------
    numpy.ndarray
        u [V].
    """
    rest = np.full(int(round(0.02 * fs)), float(u_range[0]))
    if kind == "steps":
        parts = [rest, _steps(fs, 1.0, u_range, seed)]
    elif kind == "triangles":
        parts = [rest, _triangles(fs, 1.25, u_range)]
    elif kind == "multisine":
        parts = [rest, _multisine(fs, 1.2, u_range, seed)]
    elif kind == "mixed":
        parts = [rest, _steps(fs, 1.0, u_range, seed), _triangles(fs, 1.25, u_range), _multisine(fs, 1.2, u_range, seed)]
    else:
        raise ValueError(f"unknown excitation '{kind}' (steps, triangles, multisine, mixed)")
    u = _ramp_join(parts, fs) if kind != "steps" else np.concatenate(parts)
    return np.clip(u, *u_range)


# ================================================================================================
# Files
# ================================================================================================

def write_record(path, rec: dict, with_U: bool = False) -> Path:
    """Write a simulated record as CSV with the header ``t,u,d`` (``t,u,U,d`` with ``with_U``).

    The columns are the defaults of ``piezo-identify`` and ``piezo-diagnose`` (t [s], u [V], d [µm],
    U [V]), so both read the file without column options; d is the noisy reading ``d_meas``.  Written to a
    temporary file and renamed.

    Parameters
    ----------
    path : str or Path
        Output file.
    rec : dict
        A ``simulate`` result.
    with_U : bool
        Also write the amplifier output U (then ``piezo-identify`` fits the amplifier from u -> U).

    Returns
    -------
    Path
        The file written.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    cols = ["t", "u", "U", "d"] if with_U else ["t", "u", "d"]
    src = {"t": rec["t"], "u": rec["u"], "U": rec["U"], "d": rec["d_meas"]}
    data = np.column_stack([np.asarray(src[c], dtype=float) for c in cols])
    tmp = p.with_name(p.name + ".tmp")
    np.savetxt(tmp, data, delimiter=",", header=",".join(cols), comments="", fmt="%.10g")
    os.replace(tmp, p)
    return p


# ================================================================================================
# Command line
# ================================================================================================

KINDS = ("calibration", "steps", "triangles", "multisine", "mixed")


def main(argv=None) -> int:
    """``python -m piezo_control.tools.independent``: write records of one stage (variant) as CSV.

    Parameters
    ----------
    argv : list of str or None
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code (0; 1 with a one-line error on bad input).
    """
    prog = "python -m piezo_control.tools.independent"
    ap = ArgumentParser(prog=prog, description="Write records of an independent simulated piezo stage (CSV t,u,d) "
                                        "and the stage's description (stage.json).")
    ap.add_argument("--stage", help=f"stage: {', '.join(STAGES)}")
    ap.add_argument("--effect", default="null", help=f"null or one of: {', '.join(EFFECTS)}")
    ap.add_argument("--level-db", type=finite, default=0.0, help="effect level, dB relative to its nominal size")
    ap.add_argument("--excitation", default="calibration,mixed",
                    help=f"comma-separated kinds ({', '.join(KINDS)}); default calibration,mixed")
    ap.add_argument("--out", help="output directory")
    ap.add_argument("--seed", type=int, default=0, help="noise seed (each excitation adds its index)")
    ap.add_argument("--noise-um", type=nonnegative, help="sensor noise rms [µm] (default the stage's, 0.004)")
    ap.add_argument("--with-U", action="store_true", help="also write the amplifier output U")
    ap.add_argument("--list", action="store_true", help="list stages and effects and exit")
    a = ap.parse_args(argv)
    if a.list:
        for k, s in STAGES.items():
            print(f"{k:20s} {s.description}")
        print("effects: " + ", ".join(EFFECTS))
        return 0
    if not a.stage:
        ap.error("--stage is required (or --list)")
    if a.stage not in STAGES:
        ap.error(f"unknown stage '{a.stage}' (known: {', '.join(STAGES)})")
    if a.effect not in ("null",) + EFFECTS:
        ap.error(f"unknown effect '{a.effect}' (null or one of: {', '.join(EFFECTS)})")
    if not a.out:
        ap.error("--out DIR is required")
    kinds = [k.strip() for k in a.excitation.split(",") if k.strip()]
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        ap.error(f"unknown excitation '{','.join(bad) or a.excitation}' (known: {', '.join(KINDS)})")
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        ap.error(f"--out {out}: exists and is not a directory")
    sp = stage(a.stage, a.effect, a.level_db)
    if a.noise_um is not None:
        sp.noise_um = a.noise_um
    try:
        out.mkdir(parents=True, exist_ok=True)
        for i, kind in enumerate(kinds):
            u = calibration(sp.fs) if kind == "calibration" else diagnosis_excitation(sp.fs, kind)
            rec = simulate(sp, u, seed=a.seed + i)
            p = write_record(out / f"{kind}.csv", rec, with_U=a.with_U)
            print(f"{p}: {u.size} samples, {u.size / sp.fs:.2f} s, stroke {np.ptp(rec['d_true']):.3f} µm")
        info = {"stage": sp.to_dict(), "effect": a.effect, "level_db": a.level_db, "seed": a.seed,
                "excitations": kinds}
        (out / "stage.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    except (OSError, ValueError) as exc:
        print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
