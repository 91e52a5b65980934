"""Multi-input multi-output blocks (the CubeSpec fine steering mirror's three actuators and three sensors,
issue 16): a discrete state space x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]; per-actuator
Prandtl–Ishlinskii hysteresis before it (the Hammerstein structure of a piezo-driven stage); a static odd
polynomial per actuator (memoryless amplitude dependence); a state space with hysteresis on the
actuators' strokes in its feedback (an LFR); a series.

Small stateful objects (``reset``, ``step``, ``run``) and the periodic simulation the benchmark's
records call for: an input that is one period of a multisine repeated, simulated after a warm-up of the
input's own last samples (the baseline's ``offset``), so the record starts near the periodic steady state.
"""
from __future__ import annotations

import numpy as np
from scipy import signal

from piezo_control.core.models.prandtl_ishlinskii import play_operators, play_step


def _thresholds(v) -> np.ndarray:
    r = np.asarray(v, dtype=float).ravel()
    if r.size == 0 or not np.all(np.isfinite(r)) or np.any(r < 0) or np.any(np.diff(r) <= 0):
        raise ValueError("thresholds must be a non-empty increasing list of numbers >= 0")
    return r


def _matrix(name, v, shape=None) -> np.ndarray:
    a = np.atleast_2d(np.asarray(v, dtype=float))
    if a.ndim != 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite matrix")
    if shape is not None and a.shape != shape:
        raise ValueError(f"{name} must be {shape[0]} x {shape[1]} (got {a.shape[0]} x {a.shape[1]})")
    return a


class DiscreteStateSpace:
    """x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]; ``step(u (nu,)) -> y (ny,)``, ``run(U (T, nu)) -> (T, ny)``.

    Parameters
    ----------
    A, B, C, D : array_like
        n x n, n x nu, ny x n, ny x nu; A must be stable (spectral radius < 1).
    """

    def __init__(self, A, B, C, D):
        A = _matrix("A", A)
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square (got {A.shape[0]} x {A.shape[1]})")
        B = _matrix("B", B)
        if B.shape[0] != n:
            raise ValueError(f"B must have {n} rows (got {B.shape[0]})")
        C = _matrix("C", C)
        if C.shape[1] != n:
            raise ValueError(f"C must have {n} columns (got {C.shape[1]})")
        D = _matrix("D", D, (C.shape[0], B.shape[1]))
        rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if n else 0.0
        if not rho < 1.0:
            raise ValueError(f"the state space is not stable (spectral radius {rho:.6g} >= 1)")
        self.A, self.B, self.C, self.D = A, B, C, D
        self.n, self.nu, self.ny = n, B.shape[1], C.shape[0]
        self.reset()

    def reset(self, x0=None):
        self.x = np.zeros(self.n) if x0 is None else np.asarray(x0, dtype=float).copy()

    def step(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float).reshape(self.nu)
        y = self.C @ self.x + self.D @ u
        self.x = self.A @ self.x + self.B @ u
        return y

    def run(self, U) -> np.ndarray:
        """``step`` over the rows of U (T, nu), from the present state (scipy.signal.dlsim)."""
        U = np.asarray(U, dtype=float).reshape(-1, self.nu)
        if U.shape[0] == 0:
            return np.zeros((0, self.ny))
        _, Y, X = signal.dlsim((self.A, self.B, self.C, self.D, 1.0), U, x0=self.x)
        self.x = self.A @ X[-1] + self.B @ U[-1]
        return np.asarray(Y).reshape(-1, self.ny)

    def frequency_response(self, w) -> np.ndarray:
        """G(e^{jω}) at the normalised frequencies w (rad/sample): (K, ny, nu)."""
        z = np.exp(1j * np.asarray(w, dtype=float))
        eye = np.eye(self.n)
        return np.array([self.C @ np.linalg.solve(zk * eye - self.A, self.B) + self.D for zk in z])


class PlayHysteresisBank:
    """Per-actuator Prandtl–Ishlinskii hysteresis, the Hammerstein part before the linear MIMO block:
    ``v_j = u_j + sum_i w_ji F_ri[u_j]`` with the play operator F_r of seed 000 Eq. 4 (``play_operators``), one
    set of thresholds r (in the input's unit, V) shared by the channels and a weight row per channel.

    A play operator of threshold r follows its input once the input has moved more than 2 r since its
    last reversal, and holds otherwise: at small amplitude the bank is the identity, at larger
    amplitude its gain rises by up to ``sum_i w_ji`` and the loop it draws is as wide as the thresholds
    that are active (the amplitude dependence and the lag of a piezo stack's hysteresis).

    Parameters
    ----------
    thresholds : array_like, (n_r,)
        r_i >= 0, increasing.
    weights : array_like, (nu, n_r)
        w_ji, finite.
    """

    def __init__(self, thresholds, weights):
        r = _thresholds(thresholds)
        W = _matrix("weights", weights)
        if W.shape[1] != r.size:
            raise ValueError(f"weights must have {r.size} columns, one per threshold (got {W.shape[1]})")
        self.r, self.W = r, W
        self.nu = self.ny = W.shape[0]
        self.reset()

    def reset(self, u0=None):
        """The operators at rest at u0 (default 0): h_i = u0."""
        u0 = np.zeros(self.nu) if u0 is None else np.asarray(u0, dtype=float).reshape(self.nu)
        self.h = np.repeat(u0[:, None], self.r.size, axis=1)

    def step(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float).reshape(self.nu)
        self.h = play_step(u, self.r, self.h)
        return u + np.sum(self.W * self.h, axis=1)

    def run(self, U) -> np.ndarray:
        """``step`` over the rows of U (T, nu), by monotone runs (``play_operators``, the same numbers)."""
        U = np.asarray(U, dtype=float).reshape(-1, self.nu)
        return U + np.einsum("tji,ji->tj", self.operators(U), self.W)

    def operators(self, U) -> np.ndarray:
        """The play outputs F_ri[u_j] (T, nu, n_r) along U (T, nu) from the present state (the
        regressors of the weights: v is linear in them)."""
        U = np.asarray(U, dtype=float).reshape(-1, self.nu)
        out = np.stack([play_operators(U[:, j], self.r, h0=self.h[j]) for j in range(self.nu)], axis=1)
        if len(U):
            self.h = out[-1].copy()
        return out


def feedback_hysteresis_run(A, B, F, r, W, U, C, x0=None, p0=None, keep=None):
    """The batched path of ``FeedbackHysteresisStateSpace``: P parameter sets x R input sequences at once.

    ``x[k+1] = A x[k] + B (u[k] + h[k])``, ``z[k] = F x[k]``, ``h_j[k] = sum_i W_ji F_ri[z_j][k]`` (the play
    operators of seed 000 Eq. 4 on the stroke z_j, started at z_j[0]); returns ``C x[k]`` (without D u)
    at the samples ``keep`` (default all): A (P, n, n), B (P, n, nu), F (nu, n), r (n_r,), W (P, nu, n_r),
    U (T, R, nu), C (ny, n) -> (len(keep), P, R, ny); and the final (x, play states)."""
    A, B, W = np.asarray(A, float), np.asarray(B, float), np.asarray(W, float)
    U = np.asarray(U, float)
    P, n = A.shape[0], A.shape[1]
    T, R = U.shape[0], U.shape[1]
    keep = np.arange(T) if keep is None else np.asarray(keep)
    out = np.empty((keep.size, P, R, C.shape[0]))
    x = np.zeros((P, R, n)) if x0 is None else np.array(x0, dtype=float)
    p = None if p0 is None else np.array(p0, dtype=float)
    At, Bt, Ft, Ct = np.swapaxes(A, 1, 2), np.swapaxes(B, 1, 2), F.T, C.T
    Wb = W[:, None]                                              # (P, 1, nu, n_r)
    slot = np.full(T, -1)
    slot[keep] = np.arange(keep.size)
    for k in range(T):
        z = (x @ Ft)[..., None]                                  # (P, R, nu, 1)
        p = np.repeat(z, r.size, axis=-1) if p is None else np.clip(p, z - r, z + r)
        if slot[k] >= 0:
            out[slot[k]] = x @ Ct
        x = x @ At + (U[k][None] + np.sum(Wb * p, axis=-1)) @ Bt
    return out, (x, p)


class FeedbackHysteresisStateSpace:
    """A linear MIMO state space with play-operator hysteresis on the actuators' strokes fed back into
    their inputs (a linear fractional representation; issue 16, the CubeSpec fine steering mirror):

        x[k+1] = A x[k] + B (u[k] + h[k]),  y[k] = C x[k] + D u[k],
        z[k] = F x[k],  h_j[k] = sum_i W_ji F_ri[z_j][k]

    z_j is actuator j's stroke in volts (F = G(1)^-1 C of the linear part: the voltage that would hold
    that displacement statically); F_r is seed 000 Eq. 4's play operator.  With W >= 0 the feedback is a
    Prandtl–Ishlinskii hysteretic negative stiffness of the actuator that grows with the stroke: the
    modes soften and the gain rises with the level, and the loops add damping -- what a piezo stack's
    hysteresis does inside a structure (its compliance, not only its drive, is hysteretic).  The r = 0
    operator is z itself: a linear feedback.

    Parameters
    ----------
    A, B, C, D : array_like
        The linear part (n x n, n x nu, ny x n, ny x nu); A need not be stable alone, the loop must be.
    F : array_like, (nu, n)
        The strokes.
    thresholds : array_like, (n_r,)
        r_i >= 0, increasing, in V.
    weights : array_like, (nu, n_r)
        W_ji.
    """

    def __init__(self, A, B, C, D, F, thresholds, weights):
        self.A, self.B, self.C = _matrix("A", A), _matrix("B", B), _matrix("C", C)
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.shape[0] != n or self.C.shape[1] != n:
            raise ValueError("A must be n x n, B n x nu, C ny x n")
        self.nu, self.ny, self.n = self.B.shape[1], self.C.shape[0], n
        self.D = _matrix("D", D, (self.ny, self.nu))
        self.F = _matrix("F", F, (self.nu, n))
        self.r = _thresholds(thresholds)
        self.W = _matrix("weights", weights, (self.nu, self.r.size))
        self.reset()

    def reset(self):
        self.x = np.zeros(self.n)
        self.p = None

    def step(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float).reshape(self.nu)
        y = self.C @ self.x + self.D @ u
        z = (self.F @ self.x)[:, None]
        self.p = np.repeat(z, self.r.size, axis=1) if self.p is None else np.clip(self.p, z - self.r, z + self.r)
        self.x = self.A @ self.x + self.B @ (u + np.sum(self.W * self.p, axis=1))
        return y

    def run(self, U) -> np.ndarray:
        """``step`` over the rows of U (T, nu), by the batched path (one parameter set, one sequence)."""
        U = np.asarray(U, dtype=float).reshape(-1, self.nu)
        Cx, (x, p) = feedback_hysteresis_run(self.A[None], self.B[None], self.F, self.r, self.W[None], U[:, None],
                                             self.C, x0=self.x[None, None],
                                             p0=None if self.p is None else self.p[None, None])
        self.x, self.p = x[0, 0], p[0, 0]
        return Cx[:, 0, 0] + U @ self.D.T


class OddPolynomialBank:
    """A static odd polynomial per channel, ``v_j = u_j + a3_j u_j^3 + a5_j u_j^5``: amplitude dependence
    without memory (the diagnosis' alternative to the hysteresis bank).

    Parameters
    ----------
    coeffs : array_like, (nu, 2)
        [a3_j, a5_j] per channel, in V^-2 and V^-4.
    """

    def __init__(self, coeffs):
        c = _matrix("coeffs", coeffs)
        if c.shape[1] != 2:
            raise ValueError(f"coeffs must have 2 columns, a3 and a5 (got {c.shape[1]})")
        self.c = c
        self.nu = self.ny = c.shape[0]

    def reset(self):
        pass

    def step(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float).reshape(self.nu)
        return u + self.c[:, 0] * u ** 3 + self.c[:, 1] * u ** 5

    def run(self, U) -> np.ndarray:
        U = np.asarray(U, dtype=float).reshape(-1, self.nu)
        return U + self.c[:, 0] * U ** 3 + self.c[:, 1] * U ** 5


class Series:
    """MIMO blocks in a row (u -> block 0 -> block 1 -> ... -> y), each with reset/step/run."""

    def __init__(self, blocks):
        self.blocks = list(blocks)
        if not self.blocks:
            raise ValueError("a series needs at least one block")
        for a, b in zip(self.blocks, self.blocks[1:]):
            if a.ny != b.nu:
                raise ValueError(f"a block with {a.ny} outputs cannot feed one with {b.nu} inputs")
        self.nu, self.ny = self.blocks[0].nu, self.blocks[-1].ny

    def reset(self):
        for b in self.blocks:
            b.reset()

    def step(self, u) -> np.ndarray:
        for b in self.blocks:
            u = b.step(u)
        return u

    def run(self, U) -> np.ndarray:
        for b in self.blocks:
            U = b.run(U)
        return U


def simulate_periodic(model, u, warmup: int = 1000) -> np.ndarray:
    """The response to benchmark-layout inputs u (N, nu, R, P): each realisation's P periods in a row, after
    a warm-up on the last ``warmup`` samples of its first period (the input is periodic), from rest.  Returns
    y (N, ny, R, P).  ``model``: reset(), run((T, nu)) -> (T, ny)."""
    u = np.asarray(u, dtype=float)
    if u.ndim != 4:
        raise ValueError(f"inputs must be (samples, channels, realisations, periods), got shape {u.shape}")
    N, nu, R, P = u.shape
    warmup = int(min(max(warmup, 0), N))
    out = None
    for r in range(R):
        seq = np.concatenate([u[N - warmup:, :, r, 0]] + [u[:, :, r, p] for p in range(P)], axis=0)
        model.reset()
        y = model.run(seq)[warmup:]
        if out is None:
            out = np.empty((N, y.shape[1], R, P))
        for p in range(P):
            out[:, :, r, p] = y[p * N:(p + 1) * N]
    return out


__all__ = ["DiscreteStateSpace", "FeedbackHysteresisStateSpace", "OddPolynomialBank", "feedback_hysteresis_run", "PlayHysteresisBank", "Series", "simulate_periodic"]
