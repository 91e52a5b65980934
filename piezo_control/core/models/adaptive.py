"""Seed 004's adaptive inverse controller: an FIR filter C(z) updated by filtered-x NLMS, with an on-line
FIR estimate of the secondary path (Eqs. 6–10).

Equations (seed 004, Zhao & Wen; ``../shared/seeds/004_*.txt``), with k the sample:

* Eq. 6   ``Ĝ(z) = sum_{i=0}^{N-1} v_i(k) z^-i``, ``C(z) = sum_{j=0}^{N-1} w_j(k) z^-j``.
* Eq. 9   the filtered reference ``f(k) = sum_i v_i d(k - i)`` (d through the path estimate).
* Eq. 8   ``w(k+1) = w(k) - 2 μ_c e_a(k) f(k) / (p + ||f(k)||^2)``, f(k) = [f(k), ..., f(k-N+1)].
* Eq. 10  ``v(k+1) = v(k) + 2 μ_m e_m(k) u(k) / (p + ||u(k)||^2)``, e_m = y_a - Ĝ u.
* Eq. 7   the criterion: E[e_a^2], e_a = y_a - d.

Where the print is wrong or silent, and what is done here instead:

* Eq. 7 defines e_a = y_a - d, so the "+" of Eq. 8 climbs the squared error (d e_a^2 / d w = +2 e_a f):
  here the update descends (the minus above).  Eq. 10 has no definition of e_m; with e_m = y_a - Ĝ u
  its "+" descends, as printed.
* ``||f(k) + p||^2`` in Eqs. 8 and 10 is read as ``p + ||f(k)||^2``, the regularised normalisation of
  NLMS (p "prevents the coefficients from being infinity").
* The loop has one sample of delay from a command to the displacement that answers it (the command of
  sample k acts from k + 1; ``core/engine.py``): the path estimate regresses y_a(k) on u(k-1..k-N)
  and the filtered reference uses d(k-1..k-N) the same way, i.e. Eq. 6's Ĝ times that one delay.  C
  still sees d(k), d(k-1), ...; on periodic references it learns the lead the delay needs.
* The paper has no safety logic.  Here: the weights of C are clipped to ``|w_j| <= w_max``; the output
  u is clipped to ``u_limits`` (the actuator's displacement range, before the inverse); non-finite
  inputs are not learned from (the sample passes with the last output); and a divergence detector
  freezes both updates, puts C back to its initial weights (the inverse-only behaviour) and says why
  in ``status`` when, over ``divergence_window`` samples (exponentially weighted), the rms of e_a
  exceeds ``divergence_rms``, or the output was clipped at a limit more than half of the time (the
  output bound keeps a diverged filter's error small, so the error alone would not show it; checked
  once a window has passed).  ``reset()`` clears it.
* Nor does it say when the updates start.  Here after n_m + n_c samples, when the path estimate's input
  and the filtered reference are full: before that, ||f||^2 holds mostly the zeros the histories start
  from, the normalisation divides by ~p, and on the seed-004 stage C's first weight reached 9 in 50
  samples at μ_c = 0.004.

Orders and steps are the model file's/parameters' (the paper: μ_c = μ_m = 0.004, N "chosen
experimentally" and not printed).

``FxNLMS`` keeps B independent rows (B = 1 for the scalar ``step``): the batch engine's path is the
same arithmetic on (B, N) arrays.
"""
from __future__ import annotations

import math

import numpy as np

MU_PAPER = 0.004           # §IV: μ_c = μ_m = 0.004
P_DEFAULT = 1e-6           # p of Eqs. 8/10 [displacement^2]


def _pos(name, v, allow_zero=False):
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number (got {v!r})") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0 (got {v})")
    return v


def _taps(name, n):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= int(n) <= 4096:
        raise ValueError(f"{name} must be an integer in 1..4096 (got {n!r})")
    return int(n)


class FxNLMS:
    """The adaptive FIR inverse controller of seed 004 (Eqs. 6–10) with its safety logic.

    Parameters
    ----------
    n_c, n_m : int
        Orders N of C(z) and of the path estimate Ĝ(z) (the paper uses one N for both).
    mu_c, mu_m : float
        Step sizes of Eqs. 8 and 10 (0 freezes that update).
    p : float
        The regulariser of the normalisations.
    c0, v0 : array_like, optional
        Initial weights (default: C = 1, i.e. [1, 0, ...], the inverse alone; Ĝ = [1, 0, ...], a unit
        path after the loop's delay).
    w_max : float
        Bound on each weight of C.
    u_limits : (float, float)
        The output's range (the displacement range the inverse accepts).
    divergence_rms, divergence_window : float, int
        The detector: freeze when the exponentially weighted rms of e_a (time constant
        ``divergence_window`` samples) exceeds ``divergence_rms`` (displacement units).
    rows : int
        B independent rows.
    """

    def __init__(self, n_c: int = 32, n_m: int = 32, mu_c: float = MU_PAPER, mu_m: float = MU_PAPER,
                 p: float = P_DEFAULT, c0=None, v0=None, w_max: float = 10.0, u_limits=(-math.inf, math.inf),
                 divergence_rms: float = math.inf, divergence_window: int = 200, rows: int = 1):
        self.n_c, self.n_m = _taps("n_c", n_c), _taps("n_m", n_m)
        self.mu_c, self.mu_m = _pos("mu_c", mu_c, True), _pos("mu_m", mu_m, True)
        if self.mu_c >= 1.0 or self.mu_m >= 1.0:
            raise ValueError("mu_c and mu_m must be < 1 (NLMS is stable for 0 < 2 mu < 2)")
        self.p = _pos("p", p)
        self.w_max = _pos("w_max", w_max)
        lo, hi = (float(x) for x in u_limits)
        if not lo < hi or math.isnan(lo) or math.isnan(hi):
            raise ValueError(f"u_limits must be (low, high) with low < high (got {u_limits!r})")
        self.u_lo, self.u_hi = lo, hi
        self.div_rms = float(divergence_rms) if divergence_rms == math.inf else _pos("divergence_rms", divergence_rms)
        if isinstance(divergence_window, bool) or not isinstance(divergence_window, (int, np.integer)) \
                or not 1 <= int(divergence_window) <= 10**7:
            raise ValueError(f"divergence_window must be an integer in 1..10000000 (got {divergence_window!r})")
        self.div_win = int(divergence_window)
        self.c0 = self._initial("c0", c0, self.n_c)
        self.v0 = self._initial("v0", v0, self.n_m)
        if np.any(np.abs(self.c0) > self.w_max):
            raise ValueError(f"c0 has a weight beyond w_max = {self.w_max}")
        self.B = _taps("rows", rows)
        self.reset()

    @staticmethod
    def _initial(name, w, n):
        if w is None:
            out = np.zeros(n)
            out[0] = 1.0
            return out
        try:
            out = np.asarray(w, dtype=float).ravel()
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a list of numbers") from None
        if out.size != n or not np.all(np.isfinite(out)):
            raise ValueError(f"{name} must be {n} finite numbers (got {out.size})")
        return out

    def reset(self):
        B = self.B
        self.w = np.tile(self.c0, (B, 1))
        self.v = np.tile(self.v0, (B, 1))
        # histories, newest first, as views into rings of twice their length (each value written twice,
        # so the last n values are always one contiguous slice: no copy per sample)
        self._nd = max(self.n_c, self.n_m + 1)
        self._d = np.zeros((B, 2 * self._nd))      # d(k), d(k-1), ...
        self._u = np.zeros((B, 2 * self.n_m))      # u(k-1), ..., u(k-N)
        self._f = np.zeros((B, 2 * self.n_c))      # f(k), ..., f(k-N+1)
        self._jd = self._ju = self._jf = 0
        self.e2 = np.zeros(B)                      # the detector's mean square
        self.clipped = np.zeros(B)                 # ... and its fraction of clipped outputs
        self.frozen = np.zeros(B, dtype=bool)
        self.status = ["ok"] * B
        self.e_a = np.zeros(B)
        self.e_m = np.zeros(B)
        self.k = 0

    @staticmethod
    def _push(buf, j, n, x):
        j = (j - 1) % n
        buf[:, j] = x
        buf[:, j + n] = x
        return j

    @property
    def d_hist(self):
        return self._d[:, self._jd:self._jd + self._nd]

    @property
    def u_hist(self):
        return self._u[:, self._ju:self._ju + self.n_m]

    @property
    def f_hist(self):
        return self._f[:, self._jf:self._jf + self.n_c]

    # --- one sample --------------------------------------------------------------------------------
    def step_rows(self, d, y):
        """Sample k for the B rows: reference d(k) (B,), measured displacement y_a(k) (B,) -> u(k) (B,)."""
        d = np.asarray(d, dtype=float).reshape(self.B)
        y = np.asarray(y, dtype=float).reshape(self.B)
        fin_d, fin_y = np.isfinite(d), np.isfinite(y)
        ok = fin_d & fin_y
        all_ok = bool(ok.all())
        if not fin_d.all():
            d = np.where(fin_d, d, self.d_hist[:, 0])
        if not fin_y.all():
            y = np.where(fin_y, y, 0.0)
        uh = self.u_hist
        # the path estimate's error: e_m(k) = y_a(k) - v . [u(k-1) .. u(k-N)]   (Eq. 10)
        self.e_m = y - np.einsum("bi,bi->b", self.v, uh)
        # the tracking error (Eq. 7): y_a(k) answers the commands up to k-1; none before the first sample
        self.e_a = y - d if self.k > 0 else np.zeros(self.B)
        if not all_ok:
            self.e_m = np.where(ok, self.e_m, 0.0)
            self.e_a = np.where(ok, self.e_a, 0.0)
        # no update before the regressors are full (k >= n_m + n_c): with f(k) still mostly the zeros it
        # starts from, ||f||^2 ~ 0 and the normalised step e f / (p + ||f||^2) is huge (module note)
        learn = ok & ~self.frozen & (self.k >= self.n_m + self.n_c)
        # detector (before learning from this sample)
        a = 1.0 / self.div_win
        e2 = (1.0 - a) * self.e2 + a * self.e_a ** 2
        self.e2 = e2 if all_ok else np.where(ok, e2, self.e2)
        pinned = self.clipped > 0.5 if self.k >= self.div_win else np.zeros(self.B, dtype=bool)
        bad = learn & ((np.sqrt(self.e2) > self.div_rms) | ~np.isfinite(self.e2) | pinned)
        if bad.any():
            for b in np.flatnonzero(bad):
                why = (f"the output was at its limit {100 * self.clipped[b]:.0f} % of the last {self.div_win} samples"
                       if pinned[b] else f"rms tracking error {math.sqrt(self.e2[b]):.4g} > {self.div_rms:.4g}")
                self.status[b] = f"diverged at sample {self.k}: {why}; adaptation frozen, C back to its initial weights"
            self.frozen |= bad
            self.w[bad] = self.c0
            learn &= ~bad
        any_learn = bool(learn.any())
        lm = None if learn.all() else learn[:, None]
        self._jd = self._push(self._d, self._jd, self._nd, d)
        dh = self.d_hist
        # Eq. 10: the path estimate (uh = u(k-1..k-N) is what y_a(k) answers)
        if self.mu_m > 0 and any_learn:
            dv = (2.0 * self.mu_m * self.e_m / (self.p + np.einsum("bi,bi->b", uh, uh)))[:, None] * uh
            self.v = self.v + (dv if lm is None else np.where(lm, dv, 0.0))
        # Eq. 9: f(k) = v . [d(k-1) .. d(k-N)] (the loop's one-sample delay, module note)
        self._jf = self._push(self._f, self._jf, self.n_c, np.einsum("bi,bi->b", self.v, dh[:, 1:self.n_m + 1]))
        # Eq. 8, descending (module note)
        if self.mu_c > 0 and any_learn:
            fh = self.f_hist
            dw = (2.0 * self.mu_c * self.e_a / (self.p + np.einsum("bi,bi->b", fh, fh)))[:, None] * fh
            w = np.clip(self.w - dw, -self.w_max, self.w_max)
            self.w = w if lm is None else np.where(lm, w, self.w)
        # the output u(k) = C(z) d(k), within the range
        u = np.einsum("bi,bi->b", self.w, dh[:, :self.n_c])
        if not np.isfinite(u).all():
            u = np.where(np.isfinite(u), u, d)
        uc = np.clip(u, self.u_lo, self.u_hi)
        self.clipped = (1.0 - a) * self.clipped + a * (uc != u)
        u = uc
        self._ju = self._push(self._u, self._ju, self.n_m, u)
        self.k += 1
        return u

    def step(self, d: float, y: float) -> float:
        """The scalar path (B = 1): u(k) from d(k) and y_a(k)."""
        return float(self.step_rows(np.array([d]), np.array([y]))[0])


__all__ = ["FxNLMS", "MU_PAPER", "P_DEFAULT"]
