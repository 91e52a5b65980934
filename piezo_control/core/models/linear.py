"""Second-order linear dynamics of the amplifier (G_VA) and of the PEA (G_PEA), seed 000 Eqs. 1, 2, 7–10.

``G(s) = k wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (Eq. 1).  Eq. 8 and Eq. 9 give the identified
amplifier and PEA in polynomial form ``b0 / (s^2 + a1 s + a0)``; ``SecondOrder.from_polynomial``
converts them: ``wn = sqrt(a0)``, ``zeta = a1 / (2 wn)``, ``k = b0 / a0``.

Discrete-time simulation uses the zero-order-hold equivalent (the DAC holds u over a sample), via
``scipy.signal.cont2discrete``; a cascade of such blocks is discretised as one system, because the
second block is driven by the continuous output of the first, not by a held signal.
"""
from __future__ import annotations

from dataclasses import dataclass
from operator import mul

import numpy as np
from scipy import signal

from piezo_control.core.numeric import is_scalar


@dataclass(frozen=True)
class SecondOrder:
    gain: float
    natural_freq_rad_s: float
    damping: float

    def __post_init__(self):
        for name in ("gain", "natural_freq_rad_s", "damping"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"second-order block: {name} must be finite")
        if self.natural_freq_rad_s <= 0:
            raise ValueError("second-order block: natural frequency must be > 0")
        if self.damping <= 0:
            raise ValueError("second-order block: damping must be > 0 (a stable amplifier/PEA)")

    @classmethod
    def from_polynomial(cls, b0: float, a1: float, a0: float) -> "SecondOrder":
        """b0 / (s^2 + a1 s + a0), the form of seed 000 Eqs. 8 and 9."""
        wn = float(np.sqrt(a0))
        return cls(gain=b0 / a0, natural_freq_rad_s=wn, damping=a1 / (2.0 * wn))

    @classmethod
    def from_dict(cls, d: dict) -> "SecondOrder":
        if "den" in d:
            num, den = d["num"], d["den"]
            if len(den) != 3 or float(den[0]) != 1.0:
                raise ValueError("second-order block: den must be [1, a1, a0]")
            b0 = float(num[-1]) if isinstance(num, (list, tuple)) else float(num)
            return cls.from_polynomial(b0, float(den[1]), float(den[2]))
        wn = d.get("natural_freq_rad_s")
        if wn is None:
            wn = 2 * np.pi * float(d["natural_freq_hz"])
        return cls(gain=float(d.get("gain", 1.0)), natural_freq_rad_s=float(wn), damping=float(d["damping"]))

    def to_dict(self) -> dict:
        return {"gain": float(self.gain), "natural_freq_rad_s": float(self.natural_freq_rad_s),
                "damping": float(self.damping)}

    @property
    def num(self):
        return [self.gain * self.natural_freq_rad_s**2]

    @property
    def den(self):
        wn = self.natural_freq_rad_s
        return [1.0, 2 * self.damping * wn, wn**2]

    def phase_lag(self, omega):
        """Eq. 10: phi(omega) = arctan(2 zeta eta / (1 - eta^2)), eta = omega / wn.

        The printed Eq. 10 writes zeta_1 in both phi_1 and phi_2; we read that as a typo and use each
        block's own damping (phi_2 with zeta_2), which is the exact phase of Eq. 7.  ``arctan2`` keeps
        the lag continuous through eta = 1 (the printed arctan would jump by pi there).
        """
        eta = np.asarray(omega, dtype=float) / self.natural_freq_rad_s
        return np.arctan2(2 * self.damping * eta, 1 - eta**2)

    def frequency_response(self, omega):
        s = 1j * np.asarray(omega, dtype=float)
        return self.num[0] / (s**2 + self.den[1] * s + self.den[2])


def cascade_state_space(blocks: list[SecondOrder]):
    """Continuous state space of blocks in series; outputs are every block's output, in order."""
    n = 2 * len(blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    C = np.zeros((len(blocks), n))
    for i, b in enumerate(blocks):
        wn, z, k = b.natural_freq_rad_s, b.damping, b.gain
        j = 2 * i
        # states: y, dy/dt ; y'' = wn^2 (k * input - y) - 2 z wn y'
        A[j, j + 1] = 1.0
        A[j + 1, j] = -wn**2
        A[j + 1, j + 1] = -2 * z * wn
        if i == 0:
            B[j + 1, 0] = k * wn**2
        else:
            A[j + 1, j - 2] = k * wn**2  # driven by the previous block's output
        C[i, j] = 1.0
    return A, B, C


class DiscreteCascade:
    """ZOH-discretised cascade of second-order blocks: x+ = Ad x + Bd u, outputs C x.

    ``step(u_k)`` returns the block outputs at the next sample (k+1): the held input u_k acts over
    [kT, (k+1)T], so nothing of u_k is seen at time kT (no direct feedthrough).
    """

    def __init__(self, blocks: list[SecondOrder], sample_rate_hz: float):
        if sample_rate_hz <= 0 or not np.isfinite(sample_rate_hz):
            raise ValueError("sample_rate_hz must be a positive number")
        self.blocks = list(blocks)
        A, B, C = cascade_state_space(self.blocks)
        Ad, Bd, *_ = signal.cont2discrete((A, B, C, np.zeros((C.shape[0], 1))), 1.0 / sample_rate_hz, method="zoh")
        self.Ad, self.Bd, self.C = Ad, Bd[:, 0], C
        self._rows = [tuple(row) for row in Ad.tolist()]
        self._Bdl = self.Bd.tolist()
        self.n = A.shape[0]
        self.reset()

    def dc_gain(self) -> float:
        return float(np.prod([b.gain for b in self.blocks]))

    def reset(self, u0: float = 0.0):
        """Start at the steady state for a constant input u0."""
        x = np.zeros(self.n)
        y = u0
        for i, b in enumerate(self.blocks):
            y = b.gain * y
            x[2 * i] = y
        self.x = x
        self._xl = x.tolist()
        self._batch = None

    def outputs(self):
        if self._batch is not None:
            return self._batch[:, 0::2]
        return self._xl[0::2]

    def step(self, u):
        if is_scalar(u):
            u = float(u)
            if self.n == 4:     # amplifier + PEA, the usual cascade: unrolled (2 µs instead of 6)
                x0, x1, x2, x3 = self._xl
                self._xl = x = [a0 * x0 + a1 * x1 + a2 * x2 + a3 * x3 + b * u
                                for (a0, a1, a2, a3), b in zip(self._rows, self._Bdl)]
            else:
                xo = self._xl
                self._xl = x = [sum(map(mul, row, xo)) + b * u for row, b in zip(self._rows, self._Bdl)]
            return x[0::2]
        u = np.asarray(u, dtype=float)
        if self._batch is None or self._batch.shape[0] != u.shape[0]:
            self._batch = np.tile(np.asarray(self._xl), (u.shape[0], 1))
        self._batch = self._batch @ self.Ad.T + u[:, None] * self.Bd
        return self._batch[:, 0::2]

    def hold(self, u: float, n: int) -> np.ndarray:
        """Outputs at samples 1..n for the input held at u for n samples, shape (n, n_blocks).

        Closed form x_j = A^j x_0 + (sum_{i<j} A^i) B u with the powers cached, so n samples cost one
        small matrix product (clock: wall plant ticks); equal to n step() calls up to rounding.
        """
        if n <= 0:
            return np.zeros((0, len(self.blocks)))
        cache = getattr(self, "_powers", None)
        if cache is None or len(cache[0]) < n:
            m = max(n, 64)
            P = np.empty((m, self.n, self.n))
            Q = np.empty((m, self.n))
            Ak, Sb = np.eye(self.n), np.zeros(self.n)
            for j in range(m):
                Sb = Ak @ self.Bd + Sb          # sum_{i<=j} A^i B
                Ak = self.Ad @ Ak               # A^(j+1)
                P[j], Q[j] = Ak, Sb
            self._powers = cache = (P, Q)
        P, Q = cache
        xs = P[:n] @ np.asarray(self._xl) + Q[:n] * float(u)
        self._xl = xs[-1].tolist()
        self._batch = None
        return xs[:, 0::2]

    def run(self, us) -> np.ndarray:
        """Outputs at samples 1..T for inputs at samples 0..T-1, shape (T, n_blocks)."""
        us = np.asarray(us, dtype=float)
        x0 = np.asarray(self._xl)
        sys = signal.StateSpace(self.Ad, self.Bd[:, None], np.eye(self.n), np.zeros((self.n, 1)), dt=True)
        _, xs = signal.dlsim(sys, us, x0=x0)[:2]
        # dlsim's "output" is x_k for k = 0..T-1; we want x_{k+1}
        xs = np.asarray(xs)
        x_next = xs @ self.Ad.T + us[:, None] * self.Bd
        self._xl = x_next[-1].tolist() if len(us) else self._xl
        self._batch = None
        return x_next[:, 0::2]
