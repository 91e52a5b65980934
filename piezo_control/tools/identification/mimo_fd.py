"""MIMO linear identification from periodic multisines in the frequency domain (issue 16, the CubeSpec
fine steering mirror): the frequency response matrix (FRM) from orthogonal realisations, then a discrete
state space by the frequency-domain subspace algorithm.

* ``frm(u, y, lines)``: per excited line k, G(k) = Y U^H (U U^H)^-1 over the R realisations of one period
  (the last: the first may hold a transient), u and y in the benchmark's layout (N, channels, R, P).  With
  R >= nu orthogonal realisations U U^H is well conditioned; with more it is the least-squares FRM.
* ``fd_subspace(G, w, n, q)``: T. McKelvey, H. Akçay, L. Ljung, "Subspace-based multivariable system
  identification from frequency response data", IEEE TAC 41(7), 1996 (Algorithm 1, discrete time):
  the block Hankel-like matrices of z_k^i G_k and z_k^i I, their real parts and imaginary parts side
  by side, an LQ factorisation to remove the input part, the SVD's first n left vectors as the
  extended observability matrix; A by the shift, C its first block row; B and D by linear least squares
  on G_k = D + C (z_k I - A)^-1 B.  An unstable A (possible with noise) is reflected into the unit disc
  (its eigenvalues 1 / conj(λ), the same magnitude response up to an all-pass) before B and D are fitted.

No iterative refinement here (the benchmark's baseline runs BFGS on the simulation error after the same
subspace start): what the subspace step alone gives is measured in the README.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import linalg

from piezo_control.core.models.mimo import DiscreteStateSpace


def excited_lines(N: int, fs: float, f_max: float) -> np.ndarray:
    """The lines 1 .. ceil(f_max / (fs / N)) - 1 (DC excluded), as the benchmark's baseline takes them."""
    return np.arange(1, int(math.ceil(f_max / (fs / N))))


def frm(u, y, lines) -> np.ndarray:
    """(K, ny, nu) frequency response matrix at ``lines`` from the last period of u, y (N, ch, R, P)."""
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.ndim != 4 or y.ndim != 4 or u.shape[0] != y.shape[0] or u.shape[2:] != y.shape[2:]:
        raise ValueError(f"u and y must be (samples, channels, realisations, periods) of one layout, got {u.shape} "
                         f"and {y.shape}")
    nu, R = u.shape[1], u.shape[2]
    if R < nu:
        raise ValueError(f"{R} realisations cannot separate {nu} inputs (need at least {nu})")
    U = np.fft.fft(u[:, :, :, -1], axis=0)[lines]           # (K, nu, R)
    Y = np.fft.fft(y[:, :, :, -1], axis=0)[lines]           # (K, ny, R)
    UH = np.conj(np.swapaxes(U, 1, 2))
    return Y @ UH @ np.linalg.inv(U @ UH)


def fd_subspace(G, w, n: int, q: int | None = None) -> DiscreteStateSpace:
    """A discrete state space of order n fitted to G (K, ny, nu) at normalised frequencies w (rad/sample)."""
    G = np.asarray(G, dtype=complex)
    K, ny, nu = G.shape
    q = n + 1 if q is None else int(q)
    if not (1 <= n < q) or q * ny > 2 * K * nu:
        raise ValueError(f"need 1 <= n < q and q * ny <= 2 K nu (n {n}, q {q}, K {K})")
    z = np.exp(1j * np.asarray(w, dtype=float))
    powers = z[None, :] ** np.arange(q)[:, None]                          # (q, K)
    Gq = np.transpose(powers[:, :, None, None] * G[None, :, :, :], (0, 2, 1, 3)).reshape(q * ny, K * nu)
    Wq = np.transpose(powers[:, :, None, None] * np.eye(nu)[None, None, :, :], (0, 2, 1, 3)).reshape(q * nu, K * nu)
    M = np.vstack([np.hstack([Wq.real, Wq.imag]), np.hstack([Gq.real, Gq.imag])])
    R = linalg.qr(M.T, mode="r")[0].T                                    # M = R Q (LQ)
    R22 = R[q * nu:, q * nu:q * nu + q * ny]
    Us = np.linalg.svd(R22, full_matrices=False)[0][:, :n]
    C = Us[:ny]
    A = np.linalg.lstsq(Us[:-ny], Us[ny:], rcond=None)[0]
    lam, V = np.linalg.eig(A)
    if np.any(np.abs(lam) >= 1.0):                                       # reflect into the unit disc
        lam = np.where(np.abs(lam) >= 1.0, 1.0 / np.conj(lam), lam)
        A = np.real(V @ np.diag(lam) @ np.linalg.inv(V))
    eye = np.eye(n)
    Phi = np.array([C @ np.linalg.solve(zk * eye - A, eye) for zk in z])   # (K, ny, n)
    Amat = np.concatenate([Phi, np.broadcast_to(np.eye(ny), (K, ny, ny))], axis=2).reshape(K * ny, n + ny)
    Areal = np.vstack([Amat.real, Amat.imag])
    b = G.reshape(K * ny, nu)
    X = np.linalg.lstsq(Areal, np.vstack([b.real, b.imag]), rcond=None)[0]
    return DiscreteStateSpace(A, X[:n], C, X[n:])


__all__ = ["excited_lines", "fd_subspace", "frm"]
