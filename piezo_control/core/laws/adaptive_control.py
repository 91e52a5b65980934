"""Seed 003's model-reference adaptive controllers, placed before the inverse Bouc–Wen (``combine: series``):
``hac`` (the hybrid adaptive controller, Eqs. 8–24) and ``mrac`` (the continuous-time MRAC baseline the
paper compares it with and does not specify).

Both share one structure, the model reference control (MRC) of a plant of relative degree two with the
augmented error (Monopoli 1974; P. A. Ioannou and J. Sun, *Robust Adaptive Control*, Prentice Hall 1996,
ch. 6, "MRAC for plants with relative degree n* = 2" with the augmented error and a normalised gradient
law).  They differ only in the adaptive law, so the comparison is of the laws:

* the auxiliary filters, Eqs. 8–9: ``ω1 = (sI - A)^-1 B u``, ``ω2 = (sI - A)^-1 B y``.  A and B are not
  printed; we take the same pair for both, the controllable form of Λ(s) = (s + λ)^2 with its output
  scaled to unit DC gain, ``ω = [λ s / Λ, λ^2 / Λ]`` applied to u (resp. y) (λ = ``mrc_filter_hz``; a
  stable pair, and unit DC gain keeps ω1, ω2 in µm like u and y, so Φ is unit-free);
* the control law, Eq. 10: ``u = Φ1ᵀ ω1 + Φ2ᵀ ω2 + Φ3 y + y_r`` (Φ has five entries; u is the virtual
  displacement the inverse Bouc–Wen turns into a voltage, Eq. 5);
* the reference model: Theorem 1 names the compensated plant's nominal linear part G_0 as the reference
  model, so ``G_m`` is the model file's linear dynamics after the hysteresis, scaled to unit DC gain
  (seed 003's Eq. 3: 632.6 Hz, ζ 0.40).  With the reference entering with gain one (Eq. 10 has no
  adapted gain on y_r) the closed loop's high-frequency gain is the plant's, and G_m must have it: G_0
  does, a faster model would not (Φ* would not exist).  ``y_m = G_m y_r``, ``e1 = y - y_m``;
* the augmented error, Eqs. 18–19: ``ε1 = e1 + Φᵀ ξ - G_m[Φᵀ ω]``, ``ξ = G_m ω`` (the Φ* terms cancel:
  ``Φ*ᵀ ξ = G_m[Φ*ᵀ ω]``), so that ``ε1 = (Φ - Φ*)ᵀ ξ`` plus the unmodelled part.

All filters are the continuous ones discretised by zero-order hold at the loop's rate (scipy.signal
``cont2discrete``), strictly proper, so each sample's ω, ξ and y_m use inputs up to the sample before,
as the plant's output does.

**HAC** (Eqs. 20–24):

* normalisation, Eq. 20: ``dm/dt = -δ0 m + δ1 (|u| + |y| + 1)``.  The print writes ``δ1 E R^T(t)`` with E
  the 3x3 identity and R = [|u|, |y|, 1]^T, a vector for a scalar m: we read it as the sum of R's
  entries (Ioannou & Sun's form).  δ0, δ1 and m(0) are not printed: ``hac_delta0`` (1/s),
  ``hac_delta1`` (1/(s µm)), ``hac_m0`` with m(0) >= δ1/δ0 (the print's m(0) > δ0/δ1 is the reciprocal
  of the bound that keeps m above δ1/δ0 from the start: m(t) >= min(m(0), δ1/δ0) > 0);
* ``ε = ε1 / m``, ``ψ = ξ / m`` (Eq. 21);
* the hybrid law, Eq. 22: ``Φ_{k+1} = Φ_k - (1/T_k) ∫_{t_k}^{t_{k+1}} σ ε ψ / (1 + ψᵀψ) dt``, Φ constant
  in between (the interval T_k is ``hac_interval_s``; the integral is the rectangle rule over its samples);
* the dead zone, Eqs. 23–24: σ = 0 while |ε| <= v0 (``hac_dead_zone``: the noise in ε must stay below
  it; Eq. 24 bounds it by the unmodelled part, which is not known: chosen above the sensor noise);
* projection (not printed; the issue asks for it): after each update Φ is projected onto the ball
  ``||Φ|| <= hac_phi_max`` (Φ0 = 0, the nominal Φ* for G_m = G_0), so Φ stays bounded.

**MRAC** (the baseline): the same regressor and augmented error with Ioannou & Sun's normalised gradient
law, continuous in time (forward Euler at the loop's rate): ``dΦ/dt = -γ ε1 ξ / (1 + ξᵀξ)``
(``mrac_gamma``, 1/s), no dead zone, static normalisation, and the same projection so that it is bounded
as well.

Run time: the gains are read-only.  Switching to ``hac`` or ``mrac`` while the graph runs starts the law
fresh, Φ = 0 (the adaptive state is not carried: the two laws' Φ are not interchangeable states of one
estimator), with its filters at the steady state of the first sample's u = y and y_m = y_r, so the first
command is u = y_r and no filter starts from zero while the stage is elsewhere.

A sample whose law output is not finite never reaches the inverse (the feedback's NaN hold resets the
law); non-finite inputs are held before they reach it.  While the command is clamped at a voltage limit
and the error pushes further, the sample's adaptation is undone (``unwind``: no adaptation on a command
the stage did not get).
"""
from __future__ import annotations

import math

import numpy as np
from scipy import signal

from .base import CONTROLLERS, Controller, SignalsPerRowBatch

N_PHI = 5          # Φ = [Φ1 (2), Φ2 (2), Φ3]
#: the laws' parameters and defaults (params.py declares the feedback node's parameters from these)
DEFAULTS = {"mrc_filter_hz": 200.0, "mrc_phi_max": 0.5, "mrc_reference_damping": 0.0, "hac_delta0": 10.0,
            "hac_delta1": 5.0, "hac_m0": 1.0, "hac_dead_zone": 1e-3, "hac_interval_s": 1e-3, "mrac_gamma": 5e3}


def _pos(p: dict, name: str, lo_open: float = 0.0) -> float:
    v = p.get(name, DEFAULTS[name])
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (got {v!r})") from None
    if not (math.isfinite(v) and v > lo_open):
        raise ValueError(f"{name} must be finite and > {lo_open:g} (got {v})")
    return v


def filter_pair(lam: float, fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, Bd, C) of Eq. 8's filter, ZOH at fs: states [1/Λ, s/Λ] of the input, Λ = (s + λ)^2, and
    C giving ω = [λ s / Λ, λ^2 / Λ] (unit DC gain on the second entry, λ s/Λ peaks at 1/2)."""
    A = np.array([[0.0, 1.0], [-lam * lam, -2.0 * lam]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.0, lam], [lam * lam, 0.0]])
    Ad, Bd, *_ = signal.cont2discrete((A, B, C, np.zeros((2, 1))), 1.0 / fs, method="zoh")
    return Ad, Bd[:, 0], C


def reference_model(num, den, fs: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Ad, Bd, C) of G_m = num/den scaled to unit DC gain, ZOH at fs; strictly proper required."""
    num = np.trim_zeros(np.atleast_1d(np.asarray(num, dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(den, dtype=float)), "f")
    if num.size == 0 or den.size < 2 or not np.all(np.isfinite(np.r_[num, den])):
        raise ValueError("the reference model needs finite num and den of a proper system")
    if num.size >= den.size:
        raise ValueError("the reference model must be strictly proper (relative degree >= 1; seed 003's G_0 has 2)")
    if np.any(np.roots(den).real >= 0):
        raise ValueError("the reference model must be stable (every pole in the left half plane)")
    dc = num[-1] / den[-1]
    if not (math.isfinite(dc) and dc != 0):
        raise ValueError("the reference model needs a finite, nonzero DC gain")
    A, B, C, D = signal.tf2ss(num / dc, den)
    Ad, Bd, Cd, *_ = signal.cont2discrete((A, B, C, D), 1.0 / fs, method="zoh")
    return Ad, Bd[:, 0], Cd[0]


class ModelReferenceControl(Controller):
    """Eqs. 8–10 and 18–19: the regressor ω, the control law, the reference model and the augmented
    error, with the adaptive law left to a subclass (``adapt``).  ``step_signals(y_r, y)`` -> u."""

    needs_signals = True
    integrating = True            # unwind() undoes the sample's adaptation

    def __init__(self, p: dict, fs: float):
        self.fs = float(fs)
        self.T = 1.0 / self.fs
        rm = p.get("reference_model")
        if rm is None:
            raise ValueError(f"{self.type_name} needs the reference model G_m (the model file's linear dynamics "
                             "after the hysteresis; the feedback builds it from its model file)")
        num, den = rm
        self.lam = 2.0 * math.pi * _pos(p, "mrc_filter_hz")
        if self.lam * self.T > 2.0:
            raise ValueError(f"mrc_filter_hz = {self.lam / (2 * math.pi):g} is too fast for {self.fs:g} Hz "
                             "(λ T must stay below 2)")
        self.phi_max = _pos(p, "mrc_phi_max")
        self.Af, self.Bf, self.Cf = filter_pair(self.lam, self.fs)
        self.Am, self.Bm, self.Cm = reference_model(num, den, self.fs)
        self._dc_f = np.linalg.solve(np.eye(2) - self.Af, self.Bf)          # filter state per unit input
        self._dc_m = np.linalg.solve(np.eye(self.Am.shape[0]) - self.Am, self.Bm)
        self.reset()

    # --- state ------------------------------------------------------------------------------------
    def reset(self):
        self.phi = np.zeros(N_PHI)
        self.x1 = np.zeros(2)                 # ω1's filter state (input u)
        self.x2 = np.zeros(2)                 # ω2's filter state (input y)
        self.X = np.zeros((self.Am.shape[0], N_PHI + 2))   # G_m on [ω (5), Φᵀω, y_r]
        self.started = False
        self.u = 0.0
        self.e1 = self.eps = 0.0
        self._undo = None
        self.reset_law()

    def reset_law(self):
        pass

    def _start(self, y_r: float, y: float):
        """Filters at the steady state of u = y (held), y_m = y_r: a smooth first command u = y_r."""
        self.x1 = self._dc_f * y
        self.x2 = self._dc_f * y
        w = np.array([0.0, y, 0.0, y, y])           # ω at that steady state (λ s/Λ of a constant is 0)
        self.X[:, :N_PHI] = np.outer(self._dc_m, w)
        self.X[:, N_PHI] = self._dc_m * float(self.phi @ w)
        self.X[:, N_PHI + 1] = self._dc_m * y_r
        self.started = True

    @property
    def ki(self) -> float:
        """What /piezo/integral_gain shows for these laws (they have no integral gain): ||Φ||, the size of the
        adaptation (0 at the nominal Φ* of G_m = G_0)."""
        return float(np.linalg.norm(self.phi))

    def step(self, e: float) -> float:
        raise ValueError(f"{self.type_name} needs the reference and the measurement, not only the error")

    def regressor(self, y: float) -> np.ndarray:
        """ω = [ω1; ω2; y] at this sample (Eq. 10's vector)."""
        return np.r_[self.Cf @ self.x1, self.Cf @ self.x2, y]

    def step_signals(self, y_r: float, y: float) -> float:
        if not self.started:
            self._start(y_r, y)
        w = self.regressor(y)
        G = self.Cm @ self.X                      # G_m applied to every channel, up to the last sample
        xi, g_phiw, y_m = G[:N_PHI], G[N_PHI], G[N_PHI + 1]
        e1 = y - y_m
        eps1 = e1 + self.phi @ xi - g_phiw        # Eq. 19 (the Φ* terms cancel)
        self.e1, self.eps1 = e1, eps1
        self.adapt(eps1, xi, y)
        phi_w = float(self.phi @ w)
        u = phi_w + y_r                           # Eq. 10
        self.u = u
        # advance the filters with this sample's inputs (held over the sample)
        self.x1 = self.Af @ self.x1 + self.Bf * u
        self.x2 = self.Af @ self.x2 + self.Bf * y
        self.X = self.Am @ self.X + np.outer(self.Bm, np.r_[w, phi_w, y_r])
        return u

    def project(self):
        n = float(np.linalg.norm(self.phi))
        if n > self.phi_max:
            self.phi *= self.phi_max / n

    def adapt(self, eps1: float, xi: np.ndarray, y: float) -> None:
        raise NotImplementedError

    def unwind(self, e: float) -> None:
        if self._undo is not None:
            self._undo()
            self._undo = None

    @property
    def status(self) -> str:
        return f"Φ = [{', '.join(f'{v:.4g}' for v in self.phi)}]"

    @classmethod
    def batch(cls, rows):
        return SignalsPerRowBatch(rows)


@CONTROLLERS.register("hac")
class HybridAdaptiveControl(ModelReferenceControl):
    """Seed 003's HAC: Eq. 20's normalisation, Eq. 22's interval-averaged update with Eq. 23's dead zone,
    and a projection onto ||Φ|| <= ``mrc_phi_max`` (see the module's note)."""

    type_name = "hac"
    code = 5

    def __init__(self, p: dict, fs: float):
        self.delta0 = _pos(p, "hac_delta0")
        self.delta1 = _pos(p, "hac_delta1")
        self.m0 = _pos(p, "hac_m0")
        if self.m0 < self.delta1 / self.delta0:
            raise ValueError(f"hac_m0 = {self.m0:g} must be >= hac_delta1 / hac_delta0 = "
                             f"{self.delta1 / self.delta0:g} (Eq. 20: m stays above that bound from the start)")
        self.v0 = _pos(p, "hac_dead_zone")
        interval = _pos(p, "hac_interval_s")
        self.n_interval = max(1, int(round(interval * float(fs))))
        super().__init__(p, fs)
        a = math.exp(-self.delta0 * self.T)
        self._m_a, self._m_b = a, self.delta1 * (1.0 - a) / self.delta0      # Eq. 20, exact for held inputs

    def reset_law(self):
        self.m = self.m0
        self.acc = np.zeros(N_PHI)
        self.count = 0
        self.updates = 0

    def adapt(self, eps1, xi, y):
        m = self.m
        eps = eps1 / m                             # Eq. 21
        psi = xi / m
        acc_before, count_before, phi_before = self.acc.copy(), self.count, None
        if abs(eps) > self.v0:                     # Eq. 23: sigma = 1 outside the dead zone
            self.acc += eps * psi / (1.0 + psi @ psi)
        self.count += 1
        if self.count == self.n_interval:          # Eq. 22 at t_{k+1}: the mean over [t_k, t_{k+1})
            phi_before = self.phi.copy()
            self.phi = self.phi - self.acc / self.count
            self.project()
            self.acc[:] = 0.0
            self.count = 0
            self.updates += 1
        # Eq. 20 with this sample's |u| (the last command) and |y|
        self.m = self._m_a * m + self._m_b * (abs(self.u) + abs(y) + 1.0)

        def undo(acc=acc_before, count=count_before, phi=phi_before):
            self.acc, self.count = acc, count
            if phi is not None:
                self.phi = phi
                self.updates -= 1
        self._undo = undo


@CONTROLLERS.register("mrac")
class ModelReferenceAdaptiveControl(ModelReferenceControl):
    """The MRAC baseline: Ioannou & Sun's normalised gradient law on the augmented error,
    dΦ/dt = -γ ε1 ξ / (1 + ξᵀξ), forward Euler, the same projection as ``hac``."""

    type_name = "mrac"
    code = 4

    def __init__(self, p: dict, fs: float):
        self.gamma = _pos(p, "mrac_gamma")
        super().__init__(p, fs)

    def adapt(self, eps1, xi, y):
        before = self.phi.copy()
        self.phi = self.phi - self.gamma * self.T * eps1 * xi / (1.0 + xi @ xi)
        self.project()

        def undo(phi=before):
            self.phi = phi
        self._undo = undo


__all__ = ["HybridAdaptiveControl", "ModelReferenceAdaptiveControl", "ModelReferenceControl", "filter_pair",
           "reference_model"]
