"""Linear dynamics of the plant: general continuous LTI blocks, the second orders of seed 000 (the
amplifier G_VA and the PEA G_PEA, Eqs. 1, 2, 7–10) and ONE zero-order-hold discretisation of a cascade
of them, which the plant, its batch path and the identification all use.

Blocks
    ``SecondOrder``: ``G(s) = k wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (Eq. 1).  Eq. 8 and Eq. 9 give the
    identified amplifier and PEA in polynomial form ``b0 / (s^2 + a1 s + a0)``;
    ``SecondOrder.from_polynomial`` converts them: ``wn = sqrt(a0)``, ``zeta = a1 / (2 wn)``, ``k = b0 / a0``.

    ``LinearSystem``: any proper SISO transfer function ``N(s) / D(s)`` (deg N <= deg D, zeros allowed,
    direct feedthrough when deg N = deg D), or a state space ``A, B, C, D``.  No pole may lie in the
    open right half plane (poles on the imaginary axis, e.g. an integrator, are accepted).  A
    ``SecondOrder`` converts to it (``SecondOrder.to_linear``) and a ``LinearSystem`` that is a
    second order without zeros carries its ``SecondOrder`` (``.second_order``), so Eq. 10 and the
    physical realisation below apply to it unchanged.

Discretisation: zero-order hold only (the DAC holds u over a sample; Tustin is not offered here — the
diagnosis catalog's bilinear blocks live in piezo_control.core.blocks.effects).  A cascade of blocks
is discretised as ONE system (``cascade_ss`` + ``scipy.signal.cont2discrete(method="zoh")``), because
block i is driven by the continuous output ``y = C x + D u`` of block i-1, not by a held signal.
Realisations: a second order without zeros keeps the physical states ``(y, dy/dt)`` (seed 000's
matrices, so Table 3's numbers are unchanged); any other block uses ``scipy.signal.tf2ss`` followed by
a diagonal balancing similarity (``scipy.linalg.matrix_balance``, powers of two, so exact) which keeps
blocks with 1e13–1e27-sized coefficients well conditioned; a block given as ``A, B, C, D`` keeps its
realisation, balanced the same way.

Timing (``DiscreteCascade.step``): u_k is held over [kT, (k+1)T] and the outputs returned are those
at (k+1)T; with direct feedthrough the held input is used, ``y_{k+1} = C x_{k+1} + D u_k``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from operator import mul

import numpy as np
from scipy import linalg, signal

from piezo_control.core.numeric import is_scalar

#: relative tolerance on "real part > 0" (roots of a polynomial are computed, not exact)
_UNSTABLE_RTOL = 1e-9


@dataclass(frozen=True)
class SecondOrder:
    """``k wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (seed 000 Eq. 1; Eqs. 2, 8 amplifier, Eqs. 7, 9 PEA).

    Parameters
    ----------
    gain : float
        DC gain k.
    natural_freq_rad_s : float
        Natural frequency wn [rad/s], > 0.
    damping : float
        Damping ratio zeta, > 0.
    """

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
        """b0 / (s^2 + a1 s + a0), the form of seed 000 Eqs. 8 and 9.

        Parameters
        ----------
        b0, a1, a0 : float
            Numerator constant and the denominator's s^1 and s^0 coefficients (leading coefficient 1).

        Returns
        -------
        SecondOrder
            ``wn = sqrt(a0)``, ``zeta = a1 / (2 wn)``, ``k = b0 / a0``.
        """
        wn = float(np.sqrt(a0))
        return cls(gain=b0 / a0, natural_freq_rad_s=wn, damping=a1 / (2.0 * wn))

    @classmethod
    def from_dict(cls, d: dict) -> "SecondOrder":
        """From a model-file block: ``num: [b0]``, ``den: [1, a1, a0]`` (Eqs. 8, 9) or
        ``gain``/``natural_freq_hz`` (or ``natural_freq_rad_s``)/``damping`` (Eq. 1).

        Parameters
        ----------
        d : dict
            The block's mapping.

        Returns
        -------
        SecondOrder
        """
        if "den" in d:
            num, den = d["num"], d["den"]
            if len(den) != 3 or float(den[0]) != 1.0:
                raise ValueError("second-order block: den must be [1, a1, a0]")
            if isinstance(num, (list, tuple)):
                if any(float(c) != 0.0 for c in num[:-1]):
                    raise ValueError("second-order block: num must be [b0] (no zeros)")
                b0 = float(num[-1])
            else:
                b0 = float(num)
            return cls.from_polynomial(b0, float(den[1]), float(den[2]))
        wn = d.get("natural_freq_rad_s")
        if wn is None:
            wn = 2 * np.pi * float(d["natural_freq_hz"])
        return cls(gain=float(d.get("gain", 1.0)), natural_freq_rad_s=float(wn), damping=float(d["damping"]))

    def to_dict(self) -> dict:
        return {"gain": float(self.gain), "natural_freq_rad_s": float(self.natural_freq_rad_s),
                "damping": float(self.damping)}

    def to_linear(self) -> "LinearSystem":
        """The same block as a general ``LinearSystem`` (which keeps this ``SecondOrder``)."""
        return LinearSystem.from_second_order(self)

    @property
    def num(self):
        return [self.gain * self.natural_freq_rad_s**2]

    @property
    def den(self):
        wn = self.natural_freq_rad_s
        return [1.0, 2 * self.damping * wn, wn**2]

    @property
    def order(self) -> int:
        return 2

    def dc_gain(self) -> float:
        """G(0) = k (Eq. 1)."""
        return float(self.gain)

    def group_delay_dc(self) -> float:
        """Low-frequency group delay -dphase/domega at 0: 2 zeta / wn [s] (Eq. 10 for eta -> 0)."""
        return 2.0 * self.damping / self.natural_freq_rad_s

    def phase_lag(self, omega):
        """Eq. 10: phi(omega) = arctan(2 zeta eta / (1 - eta^2)), eta = omega / wn.

        The printed Eq. 10 writes zeta_1 in both phi_1 and phi_2; we read that as a typo and use each
        block's own damping (phi_2 with zeta_2), which is the exact phase of Eq. 7.  ``arctan2`` keeps
        the lag continuous through eta = 1 (the printed arctan would jump by pi there).

        Parameters
        ----------
        omega : float or array
            Angular frequency [rad/s].

        Returns
        -------
        float or array
            The phase lag [rad], in [0, pi).
        """
        eta = np.asarray(omega, dtype=float) / self.natural_freq_rad_s
        return np.arctan2(2 * self.damping * eta, 1 - eta**2)

    def frequency_response(self, omega):
        """G(j omega) of Eq. 7 (one block)."""
        s = 1j * np.asarray(omega, dtype=float)
        return self.num[0] / (s**2 + self.den[1] * s + self.den[2])

    def realisation(self):
        """The physical state space (states y, dy/dt): ``y'' = wn^2 (k u - y) - 2 zeta wn y'``.

        Returns
        -------
        A : (2, 2) array
        B : (2,) array
        C : (2,) array
        D : float
            Zero (no feedthrough).
        """
        wn, z, k = self.natural_freq_rad_s, self.damping, self.gain
        A = np.array([[0.0, 1.0], [-wn**2, -2 * z * wn]])
        B = np.array([0.0, k * wn**2])
        return A, B, np.array([1.0, 0.0]), 0.0


# --- the general block ------------------------------------------------------------------------------
def _vector(name: str, v, allow_scalar: bool = True) -> np.ndarray:
    if allow_scalar and isinstance(v, (int, float, str)) and not isinstance(v, bool):
        v = [v]
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or not v:
        raise ValueError(f"{name} must be a non-empty list of numbers")
    try:
        a = np.array([float(c) for c in v], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a list of numbers") from None
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _matrix(name: str, v, rows: int | None, cols: int | None) -> np.ndarray:
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a matrix of numbers") from None
    given = "x".join(map(str, a.shape)) or "a scalar"
    if a.ndim == 0:
        a = a.reshape(1, 1)
    elif a.ndim == 1:
        if rows == 1:
            a = a[None, :]
        elif cols == 1:
            a = a[:, None]
        elif rows is None and cols is None and a.size == 1:
            a = a.reshape(1, 1)
    if a.ndim != 2 or (rows is not None and a.shape[0] != rows) or (cols is not None and a.shape[1] != cols):
        want = f"{'n' if rows is None else rows}x{'n' if cols is None else cols}"
        raise ValueError(f"{name} has shape {given}, expected {want}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def _balance(A, B, C):
    """Diagonal similarity T^-1 A T (T = diag of powers of two: exact) that balances A's rows/columns."""
    if A.shape[0] == 0:
        return A, B, C
    Ab, (scale, _) = linalg.matrix_balance(A, permute=False, separate=True)
    return Ab, B / scale, C * scale


def _check_poles(poles: np.ndarray):
    for p in poles:
        if p.real > _UNSTABLE_RTOL * max(abs(p), 1e-300):
            raise ValueError(f"unstable: pole at s = {complex(p):.6g} has real part > 0")


class LinearSystem:
    """A continuous SISO LTI system ``G(s) = N(s) / D(s)``, proper (deg N <= deg D), no pole with
    real part > 0.

    Parameters
    ----------
    num, den : sequence of float
        Polynomial coefficients, highest power first (``numpy.polyval`` order).  Leading zeros of
        ``num`` are dropped; ``den[0]`` must be non-zero; both are normalised so that ``den[0] = 1``.

    Notes
    -----
    ``from_state_space(A, B, C, D)`` builds one from a state space (kept, balanced, as its
    realisation); ``from_second_order`` / ``SecondOrder.to_linear`` from seed 000's second order;
    ``from_dict`` from a model-file block.  Every invalid input raises ValueError with a one-line reason.
    """

    def __init__(self, num, den):
        num = _vector("num", num)
        den = _vector("den", den)
        if den[0] == 0.0:
            raise ValueError("den: the leading coefficient must be non-zero")
        nz = np.flatnonzero(num != 0.0)
        num = num[nz[0]:] if nz.size else np.zeros(1)
        if num.size > den.size:
            raise ValueError(f"improper: deg num = {num.size - 1} > deg den = {den.size - 1}")
        lead = den[0]
        if lead != 1.0:
            num, den = num / lead, den / lead
        self.num = num
        self.den = den
        self.poles = np.roots(den) if den.size > 1 else np.zeros(0, dtype=complex)
        _check_poles(self.poles)
        self.second_order = None
        if num.size == 1 and den.size == 3 and den[1] > 0 and den[2] > 0:
            self.second_order = SecondOrder.from_polynomial(float(num[0]), float(den[1]), float(den[2]))
        self._ss = None

    # --- constructors
    @classmethod
    def from_second_order(cls, so: SecondOrder) -> "LinearSystem":
        """The general form of a ``SecondOrder`` (Eq. 1); it keeps ``so`` itself as ``.second_order``."""
        out = cls(so.num, so.den)
        out.second_order = so
        return out

    @classmethod
    def from_state_space(cls, A, B, C, D=0.0) -> "LinearSystem":
        """``x' = A x + B u``, ``y = C x + D u`` (SISO).

        Parameters
        ----------
        A : (n, n) array_like, n >= 1
        B : (n,) or (n, 1) array_like
        C : (n,) or (1, n) array_like
        D : float or (1,) / (1, 1) array_like, default 0

        Returns
        -------
        LinearSystem
            With ``num``/``den`` from ``scipy.signal.ss2tf`` and this realisation (balanced) for the
            discretisation.
        """
        A = _matrix("A", A, None, None)
        n = A.shape[0]
        if A.shape != (n, n) or n == 0:
            raise ValueError(f"A must be a non-empty square matrix (got {A.shape[0]}x{A.shape[1]})")
        B = _matrix("B", B, n, 1)[:, 0]
        C = _matrix("C", C, 1, n)[0]
        D = _matrix("D", D, 1, 1)[0, 0]
        poles = np.linalg.eigvals(A)
        _check_poles(poles)
        num, den = signal.ss2tf(A, B[:, None], C[None, :], np.array([[D]]))
        out = cls(np.atleast_1d(num[0]), den)
        out.second_order = None             # the given states are kept, whatever the shape
        Ab, Bb, Cb = _balance(A, B, C)
        out._ss = (Ab, Bb, Cb, float(D))
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "LinearSystem":
        """From a model-file block: ``num``/``den``, or ``A``/``B``/``C`` (``D`` optional), or the
        second-order form ``gain``/``natural_freq_hz`` (or ``natural_freq_rad_s``)/``damping``.

        Parameters
        ----------
        d : dict
            The block's mapping (other keys are ignored).

        Returns
        -------
        LinearSystem
        """
        has_tf = "num" in d or "den" in d
        has_ss = any(k in d for k in ("A", "B", "C", "D"))
        has_so = any(k in d for k in ("natural_freq_hz", "natural_freq_rad_s", "damping"))
        if sum((has_tf, has_ss, has_so)) > 1:
            raise ValueError("give one of num/den, A/B/C/D or gain/natural_freq/damping, not several")
        if has_tf:
            for k in ("num", "den"):
                if k not in d:
                    raise ValueError(f"'{k}' is missing (num and den go together)")
            return cls(d["num"], d["den"])
        if has_ss:
            for k in ("A", "B", "C"):
                if k not in d:
                    raise ValueError(f"'{k}' is missing (a state space needs A, B, C; D is optional)")
            return cls.from_state_space(d["A"], d["B"], d["C"], d.get("D", 0.0))
        if has_so:
            if "damping" not in d or not ("natural_freq_hz" in d or "natural_freq_rad_s" in d):
                raise ValueError("the second-order form needs natural_freq_hz (or natural_freq_rad_s) and damping")
            return cls.from_second_order(SecondOrder.from_dict(d))
        raise ValueError("needs num/den, or A/B/C (and D), or gain/natural_freq_hz/damping")

    # --- properties
    @property
    def order(self) -> int:
        return int(self.den.size - 1)

    @property
    def zeros(self) -> np.ndarray:
        return np.roots(self.num) if self.num.size > 1 else np.zeros(0, dtype=complex)

    @property
    def has_feedthrough(self) -> bool:
        return self.num.size == self.den.size and self.num[0] != 0.0

    def to_second_order(self) -> SecondOrder:
        if self.second_order is None:
            raise ValueError("not a second order without zeros (num [b0], den [1, a1, a0], a1, a0 > 0)")
        return self.second_order

    def to_dict(self) -> dict:
        return {"num": [float(c) for c in self.num], "den": [float(c) for c in self.den]}

    def __repr__(self) -> str:
        return f"LinearSystem(num={self.num.tolist()}, den={self.den.tolist()})"

    # --- analysis
    def dc_gain(self) -> float:
        """G(0) = b0 / a0 (``inf`` with the numerator's sign for a pole at s = 0).

        Returns
        -------
        float
        """
        if self.second_order is not None:
            return float(self.second_order.gain)
        b0, a0 = float(self.num[-1]), float(self.den[-1])
        if a0 == 0.0:
            return math.copysign(math.inf, b0) if b0 != 0.0 else math.nan
        return b0 / a0

    def frequency_response(self, omega):
        """G(j omega).

        Parameters
        ----------
        omega : float or array
            Angular frequency [rad/s].

        Returns
        -------
        complex or complex array
        """
        if self.second_order is not None:
            return self.second_order.frequency_response(omega)
        s = 1j * np.asarray(omega, dtype=float)
        return np.polyval(self.num, s) / np.polyval(self.den, s)

    def phase_lag(self, omega):
        """Phase lag -arg G(j omega) [rad], continuous in omega.

        A second order without zeros: exactly seed 000's Eq. 10, ``arctan2(2 zeta eta, 1 - eta^2)``.
        Otherwise ``-unwrap(angle(G(j omega)))`` taken from omega = 0 up, computed as the sum of the
        factors' angles (so it is continuous also for a scalar omega or a coarse grid): the lag of each
        pole p is ``arg(j omega - p)``, of each zero minus that, and the total is shifted by a multiple of
        2 pi so that the lag at omega -> 0+ lies in [-pi, pi].

        Parameters
        ----------
        omega : float or array
            Angular frequency [rad/s], >= 0.

        Returns
        -------
        float or array
        """
        if self.second_order is not None:
            return self.second_order.phase_lag(omega)
        w = np.asarray(omega, dtype=float)
        s = 1j * w
        zs, ps = self.zeros, self.poles

        def phase(s_, at_zero):
            ph = np.angle(self.num[0]) + 0.0 * np.real(s_)
            for z in zs:
                ph = ph + (np.pi / 2 if (at_zero and z == 0) else np.angle(s_ - z))
            for p in ps:
                ph = ph - (np.pi / 2 if (at_zero and p == 0) else np.angle(s_ - p))
            return ph

        ph0 = float(phase(0j, True))
        shift = 2 * np.pi * np.round(ph0 / (2 * np.pi))
        lag = -(phase(s, False) - shift)
        return float(lag) if np.ndim(lag) == 0 else lag

    def group_delay_dc(self) -> float:
        """Low-frequency group delay ``a1/a0 - b1/b0`` [s] from the lowest-order coefficients of
        ``N(s) = ... + b1 s + b0`` and ``D(s) = ... + a1 s + a0``; 2 zeta / wn for Eq. 1.

        Returns
        -------
        float

        Raises
        ------
        ValueError
            If a0 or b0 is zero (a pole or a zero at s = 0: no finite DC group delay).
        """
        if self.second_order is not None:
            return self.second_order.group_delay_dc()
        b0, a0 = float(self.num[-1]), float(self.den[-1])
        if a0 == 0.0 or b0 == 0.0:
            raise ValueError("group delay at DC needs G(0) finite and non-zero (a0, b0 != 0)")
        a1 = float(self.den[-2]) if self.den.size > 1 else 0.0
        b1 = float(self.num[-2]) if self.num.size > 1 else 0.0
        return a1 / a0 - b1 / b0

    def realisation(self):
        """The state space used by the discretisation.

        A second order without zeros: the physical one of ``SecondOrder.realisation`` (states y,
        dy/dt).  A system given as A, B, C, D: that one, balanced.  Otherwise ``scipy.signal.tf2ss``
        (controller canonical form), balanced by a diagonal similarity (``scipy.linalg.matrix_balance``).

        Returns
        -------
        A : (n, n) array
        B : (n,) array
        C : (n,) array
        D : float
        """
        if self.second_order is not None:
            return self.second_order.realisation()
        if self._ss is None:
            if self.den.size == 1:
                self._ss = (np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(self.num[0]))
            else:
                A, B, C, D = signal.tf2ss(self.num, self.den)
                Ab, Bb, Cb = _balance(A, B[:, 0], C[0])
                self._ss = (Ab, Bb, Cb, float(D[0, 0]))
        A, B, C, D = self._ss
        return A.copy(), B.copy(), C.copy(), D


def as_system(block) -> LinearSystem:
    """A ``LinearSystem`` for a ``SecondOrder``, a ``LinearSystem`` or a plant block with ``.system``."""
    if isinstance(block, LinearSystem):
        return block
    if isinstance(block, SecondOrder):
        return LinearSystem.from_second_order(block)
    sys_ = getattr(block, "system", None)
    if isinstance(sys_, LinearSystem):
        return sys_
    raise TypeError(f"not a linear block: {block!r}")


# --- the cascade and its ZOH discretisation ----------------------------------------------------------
def cascade_ss(blocks):
    """Continuous state space of blocks in series; the outputs are every block's output, in order.

    Block i (``x_i' = A_i x_i + B_i v_i``, ``y_i = C_i x_i + D_i v_i``) is driven by ``v_i = y_{i-1}``
    (``v_0 = u``); written over the whole state, ``y_i = Cf_i x + Df_i u`` with ``Cf_i = D_i Cf_{i-1}``
    plus ``C_i`` on its own states and ``Df_i = D_i Df_{i-1}``.  Second orders without zeros use the
    physical states (y, dy/dt) of seed 000, so their matrices are those of Eqs. 7–9 written out.

    Parameters
    ----------
    blocks : sequence of SecondOrder or LinearSystem

    Returns
    -------
    A : (n, n) array
    B : (n,) array
    C : (n_blocks, n) array
    D : (n_blocks,) array
    """
    parts = [as_system(b).realisation() for b in blocks]
    n = sum(p[0].shape[0] for p in parts)
    A = np.zeros((n, n))
    B = np.zeros(n)
    C = np.zeros((len(parts), n))
    D = np.zeros(len(parts))
    j = 0
    Cprev, Dprev = np.zeros(n), 1.0            # the input u as "output of block -1"
    for i, (Ai, Bi, Ci, Di) in enumerate(parts):
        m = Ai.shape[0]
        sl = slice(j, j + m)
        A[sl, sl] = Ai
        if i == 0:
            B[sl] = Bi
        else:
            A[sl, :j] += np.outer(Bi, Cprev[:j])         # driven by the previous block's output
            B[sl] = Bi * Dprev
        Cf = Di * Cprev if Di != 0.0 else np.zeros(n)
        Cf[sl] = Ci
        C[i] = Cf
        D[i] = Di * Dprev
        Cprev, Dprev = Cf, D[i]
        j += m
    return A, B, C, D


def cascade_state_space(blocks):
    """Continuous state space (A, B (n, 1), C (n_blocks, n)) of blocks in series without direct
    feedthrough (seed 000's amplifier and PEA); see ``cascade_ss`` for the general form with D.

    Parameters
    ----------
    blocks : sequence of SecondOrder or LinearSystem

    Returns
    -------
    A, B, C : arrays
    """
    A, B, C, D = cascade_ss(blocks)
    if np.any(D != 0.0):
        raise ValueError("cascade_state_space: a block has direct feedthrough; use cascade_ss (A, B, C, D)")
    return A, B[:, None], C


class DiscreteCascade:
    """ZOH-discretised cascade of linear blocks: ``x+ = Ad x + Bd u``, outputs ``C x+ + D u``.

    ``step(u_k)`` returns the block outputs at the next sample (k+1): the held input u_k acts over
    [kT, (k+1)T], so nothing of u_k is seen at time kT; with direct feedthrough the outputs at (k+1)
    see the held u_k (``y_{k+1} = C x_{k+1} + D u_k``).

    Parameters
    ----------
    blocks : sequence of SecondOrder or LinearSystem
        In signal order (seed 000: amplifier Eq. 8, then PEA Eq. 9).
    sample_rate_hz : float
        1 / T.
    """

    def __init__(self, blocks, sample_rate_hz: float):
        if not sample_rate_hz > 0 or not np.isfinite(sample_rate_hz):
            raise ValueError("sample_rate_hz must be a positive number")
        self.blocks = list(blocks)
        if not self.blocks:
            raise ValueError("a cascade needs at least one block")
        self.systems = [as_system(b) for b in self.blocks]
        self.fs = float(sample_rate_hz)
        A, B, C, D = cascade_ss(self.systems)
        self.n = n = A.shape[0]
        self.n_out = C.shape[0]
        if n:
            Ad, Bd, *_ = signal.cont2discrete((A, B[:, None], C, np.zeros((C.shape[0], 1))), 1.0 / sample_rate_hz,
                                              method="zoh")
        else:
            Ad, Bd = np.zeros((0, 0)), np.zeros((0, 1))
        self.Ad, self.Bd, self.C, self.D = Ad, Bd[:, 0], C, D
        self._rows = [tuple(row) for row in Ad.tolist()]
        self._Bdl = self.Bd.tolist()
        self._Cl = [tuple(r) for r in C.tolist()]
        self._Dl = D.tolist()
        # outputs that are states (every block a second order without zeros, as seed 000's)
        sel = []
        for i in range(self.n_out):
            nz = np.flatnonzero(C[i])
            if D[i] != 0.0 or nz.size != 1 or C[i, nz[0]] != 1.0:
                sel = None
                break
            sel.append(int(nz[0]))
        self.state_outputs = sel
        self._even = sel is not None and sel == list(range(0, 2 * self.n_out, 2)) and n == 2 * self.n_out
        self._offsets = np.cumsum([0] + [s.realisation()[0].shape[0] for s in self.systems]).tolist()
        self.reset()

    def dc_gain(self) -> float:
        """Product of the blocks' DC gains (u -> last output)."""
        return float(np.prod([s.dc_gain() for s in self.systems]))

    def reset(self, u0: float = 0.0):
        """Start at the steady state for a constant input u0 (every block at rest, ``x_i' = 0``)."""
        x = np.zeros(self.n)
        y = float(u0)
        for i, s in enumerate(self.systems):
            a, b = self._offsets[i], self._offsets[i + 1]
            if s.second_order is not None:
                y = s.second_order.gain * y
                x[a] = y
                continue
            Ai, Bi, Ci, Di = s.realisation()
            if y != 0.0 and b > a:
                try:
                    xi = np.linalg.solve(Ai, -Bi * y)
                except np.linalg.LinAlgError:
                    raise ValueError("reset: a block with a pole at s = 0 has no steady state for u0 != 0") from None
                x[a:b] = xi
                y = float(Ci @ xi + Di * y)
            else:
                y = Di * y
        self.x = x
        self._xl = x.tolist()
        self._u = float(u0)
        self._batch = None
        self._ub = None

    def _out(self, x, u):
        if self.state_outputs is not None:
            return x[0::2] if self._even else [x[i] for i in self.state_outputs]
        return [sum(map(mul, c, x)) + d * u for c, d in zip(self._Cl, self._Dl)]

    def _out_batch(self, X, u):
        if self.state_outputs is not None:
            return X[:, 0::2] if self._even else X[:, self.state_outputs]
        return X @ self.C.T + np.multiply.outer(u, self.D)

    def outputs(self):
        """The block outputs at the current sample (list; (B, n_blocks) after a batch step)."""
        if self._batch is not None:
            return self._out_batch(self._batch, self._ub)
        return self._out(self._xl, self._u)

    def step(self, u):
        """Advance one sample with u held.

        Parameters
        ----------
        u : float or (B,) array
            The held input u_k (B scenarios advanced together for an array, from the same state).

        Returns
        -------
        list of float, or (B, n_blocks) array
            Every block's output at sample k+1.
        """
        if is_scalar(u):
            u = float(u)
            if self.n == 4:     # amplifier + PEA, the usual cascade: unrolled (2 µs instead of 6)
                x0, x1, x2, x3 = self._xl
                self._xl = x = [a0 * x0 + a1 * x1 + a2 * x2 + a3 * x3 + b * u
                                for (a0, a1, a2, a3), b in zip(self._rows, self._Bdl)]
            else:
                xo = self._xl
                self._xl = x = [sum(map(mul, row, xo)) + b * u for row, b in zip(self._rows, self._Bdl)]
            self._u = u
            return self._out(x, u)
        u = np.asarray(u, dtype=float)
        if self._batch is None or self._batch.shape[0] != u.shape[0]:
            self._batch = np.tile(np.asarray(self._xl, dtype=float), (u.shape[0], 1))
        self._batch = self._batch @ self.Ad.T + u[:, None] * self.Bd
        self._ub = u
        return self._out_batch(self._batch, u)

    def hold(self, u: float, n: int) -> np.ndarray:
        """Outputs at samples 1..n for the input held at u for n samples, shape (n, n_blocks).

        Closed form x_j = A^j x_0 + (sum_{i<j} A^i) B u with the powers cached, so n samples cost one
        small matrix product (clock: wall plant ticks); equal to n step() calls up to rounding.
        """
        if n <= 0:
            return np.zeros((0, self.n_out))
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
        u = float(u)
        xs = P[:n] @ np.asarray(self._xl, dtype=float) + Q[:n] * u
        if self.n:
            self._xl = xs[-1].tolist()
        self._u = u
        self._batch = None
        return self._out_batch(xs, np.full(n, u))

    def run(self, us) -> np.ndarray:
        """Outputs at samples 1..T for inputs at samples 0..T-1, shape (T, n_blocks)."""
        us = np.asarray(us, dtype=float)
        if self.n == 0 or not len(us):
            if len(us):
                self._u = float(us[-1])
            self._batch = None
            return np.multiply.outer(us, self.D)
        x0 = np.asarray(self._xl)
        sys = signal.StateSpace(self.Ad, self.Bd[:, None], np.eye(self.n), np.zeros((self.n, 1)), dt=True)
        _, xs = signal.dlsim(sys, us, x0=x0)[:2]
        # dlsim's "output" is x_k for k = 0..T-1; we want x_{k+1}
        xs = np.asarray(xs)
        x_next = xs @ self.Ad.T + us[:, None] * self.Bd
        self._xl = x_next[-1].tolist()
        self._u = float(us[-1])
        self._batch = None
        return self._out_batch(x_next, us)

    def transfer_function(self, output: int = -1):
        """(b, a) for ``scipy.signal.lfilter`` of u -> block ``output``'s output in the convention
        "y[k] responds to u[0..k-1]" (y[k] = the output at sample k for u held over each sample, from rest).

        ``Y(z) = C (zI - Ad)^-1 Bd U(z) + D z^-1 U(z)``: ``scipy.signal.ss2tf`` of the discretised
        cascade, plus the feedthrough delayed by one sample.

        Parameters
        ----------
        output : int
            Which block's output (default the last).

        Returns
        -------
        b, a : 1-D arrays
            ``b[0] = 0`` (nothing of u_k is seen at sample k).
        """
        c = self.C[output]
        d = float(self.D[output])
        if self.n == 0:
            return np.array([0.0, d]), np.array([1.0, 0.0])
        b, a = signal.ss2tf(self.Ad, self.Bd[:, None], c[None, :], np.zeros((1, 1)))
        b = np.asarray(b[0], dtype=float)
        a = np.asarray(a, dtype=float)
        if d != 0.0:
            b = np.concatenate([b, [0.0]]) + d * np.concatenate([[0.0], a])
            a = np.concatenate([a, [0.0]])
        return b, a
