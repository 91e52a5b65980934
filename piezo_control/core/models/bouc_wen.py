"""Seed 003's Bouc–Wen hysteresis (Eq. 1), integrated exactly for a piecewise-linear input.

Equation (seed 003, "Hybrid adaptive control of a piezoelectric actuation system with Hammerstein
Bouc–Wen hysteresis"; ``../shared/seeds/003_*.txt``), Eq. 1::

    y_b(t) = d V(t) - H(t)
    dH/dt  = a dV/dt - b |dV/dt| H - c dV/dt |H|

Its right-hand side is proportional to dV/dt: dividing by it, H is a function of the input's path, not of
time (the model is rate independent).  Along a stretch where V moves one way, s = sign(dV), and H keeps
its sign, ``dH/dV = a - (b s + c sign H) H``: a linear ODE in V, whose solution over a step ΔV is
``H = H_inf + (H - H_inf) exp(-k |ΔV|)`` with ``k = b + s c sign(H)`` and ``H_inf = s a / k`` (in x = s V).
A sample step from V_{k-1} to V_k (the input linear in between, i.e. any input sampled fast enough, and
exactly so for piecewise-linear inputs whose corners are samples) is integrated in at most two such
pieces: up to H = 0, if the solution crosses it, and after.  No step size, no truncation error: the
same input path sampled at 1 kHz or 1 MHz gives the same H at the common samples (a test), and a
fine-step ``scipy.integrate.solve_ivp`` of Eq. 1 in time agrees with it (a test).

Stability: ``k > 0`` on every branch, i.e. ``b > |c|``, keeps H bounded (|H| below max |a| / (b ± c));
parameters with ``b <= |c|`` are refused.  The printed identification (d = 1.099, a = -0.5257,
b = 1.019, c = -0.208) has b > |c|.

Every object is small and stateful: ``reset()``, ``step(V)``, ``run(Vs)`` (the same numbers as the steps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: seed 003 §2.1: identified on y = 18 sin(2 pi t - pi/2) + 18 (the model's input unit; see the stage file)
PRINTED = {"d": 1.099, "a": -0.5257, "b": 1.019, "c": -0.208}
#: seed 003 §3.1, Eq. 4's inverse parameters as printed (not the inverse of PRINTED: issue 14)
PRINTED_INVERSE = {"d": 1.105, "a": -0.445, "b": 1.081, "c": -0.153}


@dataclass(frozen=True)
class BoucWenParams:
    """d (the actuator factor), a, b, c of Eq. 1."""

    d: float
    a: float
    b: float
    c: float

    def validate(self) -> "BoucWenParams":
        for k in ("d", "a", "b", "c"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"bouc_wen: {k} must be a finite number (got {v!r})")
        if not self.b > abs(self.c):
            raise ValueError(f"bouc_wen: b must exceed |c| (b = {self.b:g}, c = {self.c:g}): otherwise H grows "
                             f"without bound on one branch")
        return self

    def h_bound(self) -> float:
        """A bound on |H| from rest: |a| / (b - |c|)."""
        return abs(self.a) / (self.b - abs(self.c))

    def dh_dv(self, s: float, h: float) -> float:
        """Eq. 1's right side over dV/dt, moving in the direction s = sign(dV): a - b s H - c |H|."""
        return self.a - self.b * s * h - self.c * abs(h)

    def abc(self) -> tuple[float, float, float]:
        """(a, b, c) as floats: ``advance``'s scalar path."""
        return float(self.a), float(self.b), float(self.c)


def _advance_scalar(H: float, dV: float, a: float, b: float, c: float) -> float:
    """``advance`` for Python floats (the same steps in ``math``; ~50x faster than numpy on scalars, and
    tested equal to the array path)."""
    if dV == 0.0:
        return H
    s = 1.0 if dV > 0 else -1.0
    alpha = s * a
    left = abs(dV)
    sg = math.copysign(1.0, H) if H != 0.0 else (math.copysign(1.0, alpha) if alpha != 0.0 else 0.0)
    if sg == 0.0:
        return 0.0
    k = b + s * c * sg
    h_inf = alpha / k
    h_new = h_inf + (H - h_inf) * math.exp(-k * left)
    if H == 0.0 or h_new == 0.0 or math.copysign(1.0, h_new) == sg:
        return h_new
    x_star = -math.log(-h_inf / (H - h_inf)) / k           # crosses H = 0 there, then goes on from 0
    sg2 = math.copysign(1.0, alpha) if alpha != 0.0 else 0.0
    if sg2 == 0.0:
        return 0.0
    k2 = b + s * c * sg2
    return (alpha / k2) * (1.0 - math.exp(-k2 * max(left - x_star, 0.0)))


def advance(H, dV, a, b, c):
    """H after the input moves by ``dV`` (linearly), from H: Eq. 1 integrated exactly (module docstring).

    Scalars or arrays of one shape (B independent rows, each with its own parameters); Python floats
    take ``_advance_scalar`` (the same steps)."""
    if all(type(x) is float for x in (H, dV, a, b, c)):
        return _advance_scalar(H, dV, a, b, c)
    H = np.asarray(H, dtype=float)
    dV = np.asarray(dV, dtype=float)
    s = np.where(dV >= 0, 1.0, -1.0)
    alpha = s * a                                   # dH/dx at H = 0, in x = s V (increasing)
    left = np.abs(dV)
    sg = np.where(H != 0, np.sign(H), np.sign(alpha))
    k = b + s * c * sg                              # > 0: b > |c|
    with np.errstate(divide="ignore", invalid="ignore"):
        h_inf = np.where(sg != 0, alpha / k, 0.0)
        h_new = h_inf + (H - h_inf) * np.exp(-k * left)
        # a solution heading for the other sign crosses H = 0 at x*, then goes on from 0 (once: from 0
        # it moves monotonically towards sign(alpha))
        cross = (H != 0) & (np.sign(h_new) != sg) & (h_new != 0)
        x_star = np.where(cross, -np.log(np.where(cross, -h_inf / (H - h_inf), 1.0)) / k, 0.0)
        sg2 = np.sign(alpha)
        k2 = b + s * c * sg2
        h_inf2 = np.where(sg2 != 0, alpha / k2, 0.0)
        h2 = h_inf2 * (1.0 - np.exp(-k2 * np.maximum(left - x_star, 0.0)))
    out = np.where(cross, h2, h_new)
    out = np.where(dV == 0, H, out)
    return out[()] if out.ndim == 0 else out


class BoucWen:
    """Eq. 1 from rest (H = 0, V = 0): ``step(V)`` returns y_b at the new sample."""

    def __init__(self, params: BoucWenParams):
        self.p = params.validate()
        self._abc = self.p.abc()
        self.reset()

    def reset(self, v0: float = 0.0):
        self.H = 0.0
        self.v = float(v0)

    def step(self, v: float) -> float:
        p = self.p
        v = float(v)
        self.H = _advance_scalar(self.H, v - self.v, *self._abc)
        self.v = v
        return p.d * v - self.H

    def run(self, vs) -> np.ndarray:
        return np.array([self.step(v) for v in np.asarray(vs, dtype=float)])


class InverseBoucWen:
    """The exact inverse of Eq. 1: ``step(y_r)`` returns the V at which the forward model (from its state)
    gives y_r, so that ``BoucWen(p).run(InverseBoucWen(p).run(y))`` is y (to 1e-12: a test).

    Per sample, ``f(V) = d V - H(V) - y_r`` with H(V) = ``advance`` from the last state; f is increasing
    where ``d > dH/dV = a - b s H - c |H|`` on the loop (checked at construction: d above its largest
    value over |H| <= h_bound, linear in H, so at the corners), so the root is unique and Newton's
    method with the exact derivative ``f'(V) = d - dH/dV(H(V))`` (the ODE's right side at the end point,
    ``BoucWenParams.dh_dv``) converges in a few iterations; the direction s is that of y_r - y_prev.

    Seed 003's Eq. 4 is a different model (a Bouc–Wen driven by y_r, V = d'(y_r + H_I), with its own
    identified d', a', b', c'): an approximate inverse.  ``eq4_inverse`` runs it, as a documented
    reference (its printed numbers do not invert the printed forward model: a test measures how far).
    """

    def __init__(self, params: BoucWenParams, tol: float = 1e-12, max_iter: int = 50):
        self.p = params.validate()
        p = self.p
        hb = p.h_bound()
        slope = max(p.dh_dv(sd, h) for sd in (1.0, -1.0) for h in (-hb, 0.0, hb))
        if not p.d > slope:
            raise ValueError(f"bouc_wen inverse: d = {p.d:g} must exceed the largest dH/dV on the loop ({slope:.4g}), "
                             f"so that d V - H(V) is increasing and the inverse unique")
        self.tol, self.max_iter = float(tol), int(max_iter)
        self._abc = p.abc()
        self.reset()

    def reset(self):
        self.H, self.v, self.y = 0.0, 0.0, 0.0

    def step(self, y_r: float) -> float:
        p = self.p
        y_r = float(y_r)
        if not math.isfinite(y_r):
            return self.v                               # hold the last command
        if y_r == self.y:
            return self.v
        s = 1.0 if y_r > self.y else -1.0
        v = self.v + (y_r - self.y) / p.d               # start: no hysteresis change
        for _ in range(self.max_iter):
            h = _advance_scalar(self.H, v - self.v, *self._abc)
            f = p.d * v - h - y_r
            fp = p.d - p.dh_dv(s, h)
            step = f / fp
            v -= step
            if s * (v - self.v) < 0:                    # stay on the branch the target moves along
                v = self.v
            if abs(step) <= self.tol * (1.0 + abs(v)):
                break
        self.H = _advance_scalar(self.H, v - self.v, *self._abc)
        self.v, self.y = v, p.d * v - self.H
        return v

    def run(self, ys) -> np.ndarray:
        return np.array([self.step(y) for y in np.asarray(ys, dtype=float)])


def eq4_inverse(params: BoucWenParams, ys) -> np.ndarray:
    """Seed 003's Eq. 4 as printed: V = d' (y_r + H_I), dH_I = a' dy_r - b' |dy_r| H_I - c' dy_r |H_I|."""
    p = params.validate()
    ys = np.asarray(ys, dtype=float)
    out, h, prev = np.empty(ys.size), 0.0, 0.0
    abc = p.abc()
    for k, y in enumerate(ys):
        h = _advance_scalar(h, float(y - prev), *abc)
        prev = y
        out[k] = p.d * (y + h)
    return out


__all__ = ["PRINTED", "PRINTED_INVERSE", "BoucWen", "BoucWenParams", "InverseBoucWen", "advance", "eq4_inverse"]
