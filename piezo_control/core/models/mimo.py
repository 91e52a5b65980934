"""Multi-input multi-output linear dynamics: a discrete state space x[k+1] = A x[k] + B u[k], y[k] = C x[k]
+ D u[k] (the CubeSpec fine steering mirror's three actuators and three sensors, issue 16).

A small stateful object (``reset``, ``step``, ``run``) and the periodic simulation the benchmark's
records call for: an input that is one period of a multisine repeated, simulated after a warm-up of the
input's own last samples (the baseline's ``offset``), so the record starts near the periodic steady state.
"""
from __future__ import annotations

import numpy as np
from scipy import signal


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


__all__ = ["DiscreteStateSpace", "simulate_periodic"]
