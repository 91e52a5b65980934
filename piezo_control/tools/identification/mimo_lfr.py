"""``hysteresis-feedback+linear-mimo``: a linear MIMO model with play-operator hysteresis on the actuators'
strokes in its feedback (``core.models.mimo.FeedbackHysteresisStateSpace``), fitted jointly in the time
domain (issue 16, the CubeSpec fine steering mirror).

Why this structure: on the CubeSpec the level dependence is not only a gain at the actuators.  From 100 to
300 mV its lightly damped modes soften by 0.5-1.3 % while the quasi-static gain rises 4-7 % with a small
lag; an input-side (Hammerstein) hysteresis cannot move a mode, a hysteretic stiffness can.  A piezo
stack's hysteresis is in its compliance as well as its drive, so the stroke it makes feeds back on the
force it gives: play operators on the stroke z_j (in volts: z = G(1)^-1 C x), summed into actuator j's
input, make a negative stiffness that grows with the amplitude.

The fit (the exploration in docs/wip/issue16_notes.md chose it among eight):

1. The linear start: the FRM of the lowest level, McKelvey's subspace fit (``mimo_fd``), turned into real
   modal form -- each complex pair a 2 x 2 block, the ZOH of [[0, 1], [-ω², -2ζω]] in samples -- with each
   mode's coordinates scaled to unit RMS on the lowest level's records.
2. The parameters: each mode's relative frequency and damping change (δω clipped to [-0.3, 0.5], δζ to
   [-0.95, 30]), a relative change of every entry of B, and the play weights W_ji (thresholds
   ``THRESHOLDS_FRAC`` of the largest |u|; the first is 0, a linear feedback).  C and D are linear in the
   output: solved by weighted least squares at every evaluation (variable projection).
3. Levenberg-Marquardt on the simulation error (every ``DEC``-th sample after 100, each level weighted by
   1 / std(y)), the Jacobian by forward differences with all perturbed models simulated at once
   (``feedback_hysteresis_run``) and projected off C and D's columns (Kaufman's variable projection).
4. Each training record: its realisations' last period, after ``WARM`` samples of the period before as
   warm-up (the input is periodic).
"""
from __future__ import annotations

import time

import numpy as np
from scipy import linalg

from piezo_control.core.models.mimo import DiscreteStateSpace, FeedbackHysteresisStateSpace, feedback_hysteresis_run
from piezo_control.tools.identification.data import DataError

THRESHOLDS_FRAC = (0.0, 0.04, 0.08, 0.16, 0.32)
WARM = 4096
DEC = 2
SKIP = 100
DW_CLIP = (-0.3, 0.5)
DZ_CLIP = (-0.95, 30.0)


def _zoh_mode(wn: float, ze: float):
    """The ZOH of the mode [[0, 1], [-wn^2, -2 ze wn]] over one sample: (Ad, the input's column)."""
    M = np.zeros((3, 3))
    M[:2, :2] = [[0.0, 1.0], [-wn * wn, -2.0 * ze * wn]]
    M[1, 2] = 1.0
    E = linalg.expm(M)
    return E[:2, :2], E[:2, 2]


def modal_form(G: DiscreteStateSpace):
    """A real block-diagonal realisation of G: (A, B, C, modes) with modes [(index, wn rad/sample, zeta)] of
    the complex pairs (2 x 2 ZOH blocks) and [(index, None, pole)] of the real poles."""
    lam, V = np.linalg.eig(G.A)
    n = G.n
    used, cols, modes = set(), [], []
    Ab = np.zeros((n, n))
    k = 0
    for i in np.argsort(np.abs(np.angle(lam))):
        if i in used:
            continue
        if abs(lam[i].imag) < 1e-12:
            used.add(i)
            cols.append(np.real(V[:, i])[:, None])
            Ab[k, k] = lam[i].real
            modes.append((k, None, float(lam[i].real)))
            k += 1
            continue
        if lam[i].imag < 0:
            continue
        j = [m for m in range(n) if m not in used and m != i and abs(lam[m] - np.conj(lam[i])) < 1e-9 * max(1, abs(lam[i]))]
        if not j:
            raise DataError("the linear start has an unpaired complex pole: no real modal form")
        used.update((i, j[0]))
        lc = np.log(lam[i])
        wn, ze = float(abs(lc)), float(-lc.real / abs(lc))
        Ad, _ = _zoh_mode(wn, ze)
        l2, S = np.linalg.eig(Ad)
        s = S[:, np.argmin(np.abs(l2 - lam[i]))]
        Vb = np.stack([V[:, i].real, V[:, i].imag], axis=1)
        cols.append(Vb @ np.linalg.inv(np.stack([s.real, s.imag], axis=1)))
        Ab[k:k + 2, k:k + 2] = Ad
        modes.append((k, wn, ze))
        k += 2
    T = np.hstack(cols)
    Ti = np.linalg.inv(T)
    return Ab, Ti @ G.B, G.C @ T, modes


class _Problem:
    """The data, the fixed parts and the parameter map of the fit."""

    def __init__(self, records, G0: DiscreteStateSpace, warm: int = WARM, dec: int = DEC):
        A2, B2, C2, modes = modal_form(G0)
        self.n, self.nu, self.ny = G0.n, G0.nu, G0.ny
        self.cm = [m for m in modes if m[1] is not None]
        self.A_real = [(m[0], m[2]) for m in modes if m[1] is None]
        low = min(records, key=lambda r: float(np.std(r.u)))
        U0 = self._sequences([low], warm)[0]
        Xs = _linear_states(A2, B2, U0)
        sc = np.std(Xs[warm:], axis=(0, 1))
        sc = np.where(sc > 0, sc, 1.0)
        for k, _, _ in self.cm:                # one scale per mode: its two coordinates together
            sc[k:k + 2] = sc[k]
        self.B2, self.C2 = B2 / sc[:, None], C2 * sc[None, :]
        Gdc = self.C2 @ np.linalg.solve(np.eye(self.n) - A2, self.B2) + G0.D
        self.F = np.linalg.solve(Gdc, self.C2)
        self.r = max(float(np.max(np.abs(r.u))) for r in records) * np.asarray(THRESHOLDS_FRAC)
        self.U, self.Y, self.wt = self._sequences(records, warm)
        self.N = records[0].u.shape[0]
        self.warm = warm
        self.keep = np.arange(warm + SKIP, warm + self.N, dec)
        self.Yk = self.Y[SKIP::dec]                                       # (Td, R, ny)
        nc = len(self.cm)
        self.sl = {"dw": slice(0, nc), "dz": slice(nc, 2 * nc), "B": slice(2 * nc, 2 * nc + self.n * self.nu),
                   "W": slice(2 * nc + self.n * self.nu, 2 * nc + self.n * self.nu + self.nu * self.r.size)}
        self.npar = self.sl["W"].stop
        self.scale = np.ones(self.npar)
        self.scale[self.sl["dw"]] = 1e-3
        self.scale[self.sl["dz"]] = 0.1
        self.scale[self.sl["B"]] = 0.02 * np.abs(self.B2).ravel() + 1e-12

    @staticmethod
    def _sequences(records, warm):
        """Per realisation of every record: the last ``warm`` samples of the second-last period, then the last
        period; (T, R, nu), the last periods' outputs (N, R, ny) and the weights 1 / std(y) per realisation."""
        U, Y, wt = [], [], []
        for rec in records:
            u, y = rec.u, rec.y
            N, P = u.shape[0], u.shape[3]
            prev = u[:, :, :, P - 2] if P > 1 else u[:, :, :, -1]
            U.append(np.concatenate([prev[N - warm:], u[:, :, :, -1]], axis=0))
            Y.append(y[:, :, :, -1])
            wt.append(np.full(u.shape[2], 1.0 / float(np.std(y))))
        return (np.transpose(np.concatenate(U, axis=2), (0, 2, 1)), np.transpose(np.concatenate(Y, axis=2), (0, 2, 1)),
                np.concatenate(wt))

    def build(self, theta):
        """(A, B, W) of the parameters."""
        A = np.zeros((self.n, self.n))
        dw = np.clip(theta[self.sl["dw"]], *DW_CLIP)
        dz = np.clip(theta[self.sl["dz"]], *DZ_CLIP)
        for i, (k, wn, ze) in enumerate(self.cm):
            A[k:k + 2, k:k + 2] = _zoh_mode(min(wn * (1 + dw[i]), 3.0), ze * (1 + dz[i]))[0]
        for k, pole in self.A_real:
            A[k, k] = pole
        B = self.B2 * (1 + theta[self.sl["B"]].reshape(self.n, self.nu))
        return A, B, theta[self.sl["W"]].reshape(self.nu, self.r.size)

    def simulate(self, thetas, C):
        """C x at the kept samples for several parameter sets: (Td, P, R, ny), or None where one diverges."""
        parts = [self.build(t) for t in thetas]
        A = np.stack([p[0] for p in parts])
        if np.any(np.max(np.abs(np.linalg.eigvals(A)), axis=1) >= 1.0):
            return None
        with np.errstate(all="ignore"):
            out, _ = feedback_hysteresis_run(A, np.stack([p[1] for p in parts]), self.F, self.r,
                                             np.stack([p[2] for p in parts]), self.U, C, keep=self.keep)
        return out

    def states(self, theta):
        """The states at the kept samples (Td, R, n) for one parameter set (C = I)."""
        out = self.simulate([theta], np.eye(self.n))
        return None if out is None or not np.all(np.isfinite(out)) or np.abs(out).max() > 1e6 else out[:, 0]

    def solve_cd(self, X):
        """C, D by weighted least squares on the kept samples; and the regressor matrix (rows: kept samples x R)."""
        Uk = self.U[self.keep]                                             # (Td, R, nu)
        M = np.concatenate([X, Uk], axis=2) * self.wt[None, :, None]
        Yw = self.Yk * self.wt[None, :, None]
        M2 = M.reshape(-1, M.shape[2])
        d = np.sqrt(np.sum(M2 ** 2, axis=0))
        d = np.where(d > 0, d, 1.0)
        sol = np.linalg.lstsq(M2 / d, Yw.reshape(-1, self.ny), rcond=None)[0] / d[:, None]
        return sol[:self.n].T, sol[self.n:].T, M2

    def residual(self, theta):
        X = self.states(theta)
        if X is None:
            return None
        C, D, M2 = self.solve_cd(X)
        Uk = self.U[self.keep]
        r = (X @ C.T + Uk @ D.T - self.Yk) * self.wt[None, :, None]
        return r.reshape(-1, self.ny), C, D, M2


def fit_feedback_hysteresis(records, G0: DiscreteStateSpace, iterations: int = 22, fs: float = 1.0, progress=None):
    """The model (module docstring) from training records; returns (FeedbackHysteresisStateSpace, report).
    ``G0``: the linear start (the lowest level's linear model); ``fs``: the sample rate, for the report's
    mode frequencies."""
    t0 = time.perf_counter()
    pb = _Problem(records, G0, warm=min(WARM, records[0].u.shape[0] // 2))
    theta = np.zeros(pb.npar)
    res = pb.residual(theta)
    if res is None:
        raise DataError("the linear start does not simulate (unstable)")
    r, C, D, M2 = res
    cost = float(np.sum(r ** 2))
    cost0 = cost
    lam = 1e-3
    history = [cost]
    for it in range(iterations):
        # Kaufman's variable projection: the perturbed outputs with the present C, projected off [X U]'s columns
        Q, _ = np.linalg.qr(M2)
        base = pb.simulate([theta], C)[:, 0]
        steps = pb.scale * 1e-3
        J = np.zeros((r.size, pb.npar))
        batch = 32
        for b0 in range(0, pb.npar, batch):
            idx = range(b0, min(b0 + batch, pb.npar))
            thetas = []
            for i in idx:
                t = theta.copy()
                t[i] += steps[i]
                thetas.append(t)
            out = pb.simulate(thetas, C)
            if out is None:
                continue
            for c, i in enumerate(idx):
                dy = ((out[:, c] - base) * pb.wt[None, :, None]).reshape(-1, pb.ny) / steps[i]
                if np.all(np.isfinite(dy)):
                    J[:, i] = (dy - Q @ (Q.T @ dy)).ravel()
        Js = J * pb.scale
        H = Js.T @ Js
        g = Js.T @ r.ravel()
        accepted = False
        while lam <= 1e6:
            dp = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12 * np.trace(H) / pb.npar), g) * pb.scale
            new = pb.residual(theta + dp)
            if new is not None and float(np.sum(new[0] ** 2)) < cost:
                theta = theta + dp
                r, C, D, M2 = new
                cost = float(np.sum(r ** 2))
                lam = max(lam / 5, 1e-7)
                accepted = True
                break
            lam *= 10
        history.append(cost)
        if progress:
            progress(it + 1, iterations)
        if not accepted:
            break
    A, B, W = pb.build(theta)
    model = FeedbackHysteresisStateSpace(A, B, C, D, pb.F, pb.r, W)
    dw = np.clip(theta[pb.sl["dw"]], *DW_CLIP)
    dz = np.clip(theta[pb.sl["dz"]], *DZ_CLIP)
    rep = {"structure": "hysteresis-feedback+linear-mimo", "order": int(G0.n), "iterations": len(history) - 1,
           "cost_start": cost0, "cost_end": cost, "fit_s": round(time.perf_counter() - t0, 2),
           "thresholds_V": pb.r.tolist(), "weights": W.tolist(),
           "modes": [{"linear_start_hz": wn * fs / (2 * np.pi), "frequency_change": float(a), "damping_change": float(b)}
                     for (k, wn, ze), a, b in zip(pb.cm, dw, dz)]}
    return model, rep


def _linear_states(A, B, U):
    """The states (T, R, n) of x[k+1] = A x + B u over U (T, R, nu) from rest (no feedback: F = 0, W = 0)."""
    F = np.zeros((B.shape[1], A.shape[0]))
    out, _ = feedback_hysteresis_run(A[None], B[None], F, np.zeros(1), np.zeros((1, B.shape[1], 1)), U, np.eye(A.shape[0]))
    return out[:, 0]


__all__ = ["fit_feedback_hysteresis", "modal_form"]
