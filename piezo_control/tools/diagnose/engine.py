"""The diagnosis: where the simulation and a recording differ, which physics is missing, and its fit.

Procedure (docs/diagnose.md "How it decides" has the reasons and numbers; statistics in
``tools.diagnose.stats`` and ``tools.diagnose.evidence``):

1. Replay the recorded input through the nominal model (``Chain``, the plant's own blocks, no noise)
   after the record's estimated pre-history (``core.prehistory``: its initial hysteresis state);
   residual r = d - d_sim (output offset a nuisance parameter); noise floor sigma.
2. Global test ("anything missing?"): Ljung-Box and the input cross-correlation, prewhitened;
   not rejected at ``alpha`` -> "consistent".
3. Localisation: time windows, frequency bands, operating ranges above the noise.
4. Split: the first part fitted, the rest (or a second file) held out.
5. Misspecification before physics: M0 = the nominal's own parameters refitted (every mpi weight and
   the polynomial -- a chain ``Shape`` projected out of every model compared -- or the three factors,
   or none, whichever does not lose on held-out data; second-order lead dynamics by
   ``shape.refit_dynamics``); M0 against the nominal is ``nominal_shape_error``.
6. Forward selection over the catalog against M0: a candidate (its best variant) is accepted only on
   a Holm-corrected held-out paired test of absolute errors (block-bootstrap standard error), a
   material improvement, a lower BIC, plausible and identifiable parameters (Jacobian intervals);
   ambiguous when the held-out data cannot tell it from another; slow effects refitted together.
7. The joint model of the accepted effects must beat M0 on held-out data, or the findings are withdrawn.
8. Parameter error: the final model with the nominal's parameters free vs fixed.
9. Unexplained: the structured residual that remains on held-out data, its whiteness.
"""
from __future__ import annotations

import itertools
import math
import time
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg, signal
from scipy.optimize import least_squares

from piezo_control.core.blocks.effects import EFFECT_NAMES, EFFECT_STAGE, _tustin_second_order
from piezo_control.core.metrics import rms

from piezo_control.tools.diagnose import evidence as E
from piezo_control.tools.diagnose import stats as S
from piezo_control.core.models.prandtl_ishlinskii import polynomial
from piezo_control.core.prehistory import estimate as estimate_prehistory
from piezo_control.tools.diagnose.chain import Chain, Shape
from piezo_control.tools.diagnose.describe import LAG_FAMILY, describe, lag_of
from piezo_control.tools.diagnose.shape import refit_dynamics
from piezo_control.tools.parallel import fork_map_follow


class DiagnoseError(ValueError):
    """A recording or model the diagnosis cannot use; the message is one line."""


@dataclass
class Options:
    alpha: float = 0.01
    max_effects: int = 3
    heldout_fraction: float = 0.5
    skip_s: float | None = None          # None: automatic (only when the record does not start at rest)
    effects: tuple = EFFECT_NAMES
    z_heldout: float = 2.0
    z_ambiguous: float = 2.0
    slow_fit_samples: int = 40000        # fit window of the per-sample-loop candidates
    max_nfev: int = 40
    min_samples: int = 400
    max_fit_rows: int = 25000            # a candidate's least squares sees every s-th fitted row beyond this
    jobs: int = 1                        # processes the candidates of a round are fitted in (tools.parallel)


@dataclass
class Param:
    name: str
    unit: str
    x0: float
    lo: float
    hi: float
    log: bool = False
    scale: float = 1.0
    kind: str = "other"           # identifiability rule: "time_constant", "amplitude" or "other"
    null: float | None = None     # the value at which the effect vanishes (its interval must exclude it)

    def to_z(self, v):
        return math.log10(v) if self.log else v / self.scale

    def from_z(self, z):
        return 10.0**z if self.log else z * self.scale

    def zbounds(self):
        return (self.to_z(self.lo), self.to_z(self.hi))


@dataclass
class Variant:
    effect: str
    params: list
    build: callable          # values -> block spec
    plausible: callable = None
    label: str = ""
    slow: bool = False
    fixed: dict = field(default_factory=dict)

    def __post_init__(self):
        self._id = next(_VARIANT_IDS)
        _VARIANTS[self._id] = self

    def __reduce__(self):
        # a variant holds closures (build, plausible): it travels between the processes of one diagnosis
        # (forked after the variants were made, ``fork_map_follow``) as its id, a joint one as its parts
        if "_parts" in self.fixed:
            return (_joint, (list(self.fixed["_parts"]),))
        return (_variant, (self._id,))

    @property
    def k(self):
        return len(self.params)


#: the live variants by id (their pickled form, see Variant.__reduce__)
_VARIANTS: "weakref.WeakValueDictionary[int, Variant]" = weakref.WeakValueDictionary()
_VARIANT_IDS = itertools.count()


def _variant(i: int) -> "Variant":
    return _VARIANTS[i]


@dataclass
class Fit:
    theta: tuple
    effects: list              # block specs
    k: int                     # free parameters besides the offset
    e_fit: np.ndarray
    e_ho: np.ndarray
    d_sim: np.ndarray
    offset: float
    variant: Variant | None = None
    values: list | None = None
    lsq: object = None            # the least_squares result (x, fun, jac) for the intervals
    joint: tuple | None = None    # (joint Variant, values): a candidate fitted together with the accepted effects

    @property
    def rss_fit(self):
        return float(np.sum(self.e_fit**2))

    @property
    def rss_ho(self):
        return float(np.sum(self.e_ho**2))

    @property
    def rmse_ho(self):
        return rms(self.e_ho)


#: the held-out paired test's loss (evidence.paired_loss_test): absolute errors, lighter-tailed than squared ones
#: where a model error sits in a few events; materiality is judged on mean squares (evidence.materiality)
LOSS = "absolute"
#: effects on slow time scales: they stand in for one another (a creep tail or a warm-up), so a new one is fitted
#: with the accepted ones free again, on the whole fitted span; the others are fitted on the first
#: ``Options.slow_fit_samples`` fitted rows
SLOW_EFFECTS = frozenset({"creep", "thermal_drift", "gain_drift"})
#: the pair a record whose input mean never changes cannot separate
CREEP_OR_DRIFT = frozenset({"creep", "thermal_drift"})
#: the three factors' bounds, when they (not the whole shape) are the nominal's free parameters
THETA_BOUNDS = ((0.7, 1.3), (0.5, 1.5), (-1.0, 3.0))
#: and its variance: a circular block bootstrap (Politis-White block length) of the paired differences, the
#: p-value the normal tail of d-bar / se (evidence.paired_loss_test documents size and power)
TEST = {"loss": LOSS, "method": "bootstrap", "scheme": "circular", "n_boot": 500, "seed": 0, "reference": "normal"}


class State:
    """A model (the nominal's free parameters theta, effect blocks) with its simulation y and the Jacobian
    J of those parameters and the offset; residuals are profiled over J on the fitted rows.

    Columns the fitted rows do not determine (an operator whose threshold the input never reaches is
    constant there, the same as the offset; two operators that move alike) are dropped by a pivoted QR
    (relative diagonal below 1e-9 after the offset); their coefficients are 0."""

    def __init__(self, dg, theta, effects, y, J):
        self.dg, self.theta, self.effects, self.y, self.J = dg, theta, effects, y, J
        self._proj = {}
        f = dg.fit_idx
        self.keep = _independent_columns(J[dg._rows(f.start, f.stop)])
        self.Q, self.R = linalg.qr(J[f, self.keep], mode="economic", overwrite_a=True, check_finite=False)

    def projector(self, sl):
        key = (sl.start, sl.stop, sl.step)
        if key not in self._proj:
            keep = _independent_columns(self.J[slice(sl.start, sl.stop, max(sl.step or 1, -(-(sl.stop - sl.start) // 25000)))])
            Q, _ = np.linalg.qr(self.J[sl][:, keep])
            self._proj[key] = Q
        Q = self._proj[key]
        return lambda e: e - Q @ (Q.T @ e)

    def coef(self, e_full):
        """The least-squares coefficients of J on the fitted rows, full length (0 for a dropped column)."""
        f = self.dg.fit_idx
        c = np.zeros(self.J.shape[1])
        c[self.keep] = np.linalg.solve(self.R, self.Q.T @ e_full[f])
        return c

    def fit_of(self, y, effects, variant=None, values=None) -> "Fit":
        dg = self.dg
        e = dg.d - y
        c = self.coef(e)
        e_lin = e - self.J @ c
        th = self.dg.moved(self.theta, c[1:]) if self.J.shape[1] > 1 else self.theta
        k = (len(self.keep) - 1) + (variant.k if variant is not None else 0)
        return Fit(th, list(effects), k, e_lin[dg.fit_idx], dg.ho_rows(e_lin), y + (self.J[:, 1:] @ c[1:] if self.J.shape[1] > 1 else 0),
                   float(c[0]), variant, values)

    def base_fit(self) -> "Fit":
        return self.fit_of(self.y, self.effects)


def _predicted_gain(rss, e_lin) -> float:
    """The relative gain a Gauss-Newton step predicts: (rss - |e_lin|^2) / rss, e_lin the linearised residual
    on the fitted rows (the offset is a column of J: e_lin has zero mean)."""
    return (rss - float(np.dot(e_lin, e_lin))) / rss if rss > 0 else 0.0


def _independent_columns(A: np.ndarray, tol: float = 1e-9) -> list:
    """Indices of columns of A that are linearly independent: column 0 (the offset) always, then those a
    pivoted QR of the rest (projected off column 0, each normalised) finds above ``tol`` relative."""
    if A.shape[1] <= 1:
        return list(range(A.shape[1]))
    a0 = A[:, :1]
    q0 = a0 / (np.linalg.norm(a0) or 1.0)
    B = A[:, 1:] - q0 @ (q0.T @ A[:, 1:])
    nb = np.linalg.norm(B, axis=0)
    na = np.linalg.norm(A[:, 1:], axis=0)
    ok = nb > tol * np.maximum(na, 1e-300)
    idx = np.nonzero(ok)[0]
    if idx.size == 0:
        return [0]
    Bn = B[:, idx] / nb[idx]
    _, R, piv = linalg.qr(Bn, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    r = int(np.count_nonzero(d > tol * d[0])) if d.size else 0
    return [0] + sorted(int(1 + idx[i]) for i in piv[:r])


class Diagnosis:
    def __init__(self, record, model: dict, opts: Options | None = None, heldout=None):
        self.opts = opts or Options()
        self.rec = record
        self.heldout_rec = heldout
        self.model = model
        self.fs = float(record.fs)
        try:
            self.chain = Chain(model, self.fs)
        except Exception as exc:      # a block that cannot run at this rate
            raise DiagnoseError(f"the model cannot run at the record's sample rate {self.fs:g} Hz ({exc})") from None
        # the nominal's own parameters: the mpi's weights and polynomial (a model without an mpi: its gain only)
        self.shape0 = Shape.of(self.chain.mpi) if self.chain.mpi is not None else (1.0, 1.0, 1.0)
        # which of them are free in the models compared: the whole shape, or (when the whole shape does not
        # carry over to the held-out data) the three factors, or none -- chosen in _shape_error
        self.theta0 = self.shape0
        self.free = True
        self.u = np.asarray(record.u, dtype=float)
        self.d = np.asarray(record.d, dtype=float)
        n = len(self.u)
        if n < self.opts.min_samples:
            raise DiagnoseError(f"{record.source}: {n} samples; the diagnosis needs at least {self.opts.min_samples} "
                                f"(a fitted and a held-out part)")
        self._check_moves(self.u, f"{record.source}: the input")
        self.k0 = self._skip()
        if n - self.k0 < self.opts.min_samples:
            raise DiagnoseError(f"{record.source}: only {n - self.k0} samples after the warm-up; need {self.opts.min_samples}")
        self.junction = 0
        # the input pieces each simulated from the model's initial state: the record, and a held-out file
        # (the same array objects every call: the chain caches the lead filter's output per array)
        self._u_pieces = (self.u,)
        if heldout is None:
            m = self.k0 + int(round((1 - self.opts.heldout_fraction) * (n - self.k0)))
            valid = np.ones(n - m, dtype=bool)
        else:
            m, n, valid = self._append_heldout(heldout)
        self.fit_idx = slice(self.k0, m)
        self.ho_idx = slice(m, n)
        # the pieces as simulated: the first after its pre-history (none until _prehistory estimates one)
        self._ext = self._u_pieces
        self._npre = 0
        self.prehistory = {"estimated": False}
        self.ho_valid = valid
        self.n = n
        self.timing = {}
        self._st_fast = {}
        self._Hcache = {}

    def _append_heldout(self, rec):
        """A second recording as the held-out data: the whole first record is fitted; the second follows
        it after a junction (a 50 ms ramp from the last input to its first), and its rows count only after
        its own warm-up.  Its sensor offset is its own (a re-zeroed sensor), removed from every model's
        held-out residual alike."""
        fs = self.fs
        if abs(float(rec.fs) - fs) > 0.01 * fs:
            raise DiagnoseError(f"{rec.source}: sampled at {rec.fs:g} Hz, the recording at {fs:g} Hz: the held-out "
                                "file must have the same rate")
        u2 = np.asarray(rec.u, dtype=float)
        d2 = np.asarray(rec.d, dtype=float)
        self._check_moves(u2, f"{rec.source}: the held-out input")
        m = len(self.u)
        nj = max(20, int(round(0.05 * fs)))
        uj = np.linspace(self.u[-1], u2[0], nj + 2)[1:-1]
        dj = np.linspace(self.d[-1], d2[0], nj + 2)[1:-1]          # never compared (masked)
        k2 = self._skip_of(u2)
        valid = np.concatenate([np.zeros(nj + k2, dtype=bool), np.ones(len(u2) - k2, dtype=bool)])
        if int(valid.sum()) < self.opts.min_samples // 2:
            raise DiagnoseError(f"{rec.source}: only {int(valid.sum())} held-out samples after its warm-up; "
                                f"need {self.opts.min_samples // 2}")
        self._u_pieces = (self.u, u2)
        self.u = np.concatenate([self.u, uj, u2])
        self.d = np.concatenate([self.d, dj, d2])
        self.junction = nj
        self.k0_heldout = k2
        return m, len(self.u), valid

    def _check_moves(self, u, what):
        p = self.chain.plant
        if np.ptp(np.clip(u, p.u_min, p.u_max)) <= 1e-9 * max(1.0, float(np.max(np.abs(u)))):
            raise DiagnoseError(f"{what} never moves within the model's input range "
                                f"({p.u_min:g}..{p.u_max:g} V): nothing to compare")

    def _aligned(self, d_model) -> np.ndarray:
        """A model output for the figures: on a held-out file, shifted by that file's own offset."""
        if self.heldout_rec is None:
            return d_model
        out = d_model.copy()
        e = (self.d - d_model)[self.ho_idx][self.ho_valid]
        out[self.ho_idx] += e.mean()
        return out

    def ho_rows(self, e_full) -> np.ndarray:
        """The held-out residual: the held-out rows that count, less their own offset for a held-out file."""
        e = e_full[self.ho_idx][self.ho_valid]
        return e - e.mean() if self.heldout_rec is not None and e.size else e

    def heldout_padded(self, e_ho) -> np.ndarray:
        """A held-out residual back on every held-out row (zeros where the rows do not count)."""
        out = np.zeros(self.ho_idx.stop - self.ho_idx.start)
        out[self.ho_valid] = e_ho
        return out

    def _prehistory(self) -> dict:
        """Estimate the record's initial hysteresis state by a documented pre-history
        (``core.prehistory``: virgin, came down from a maximum, came up from a minimum), prepended to the
        input and simulated, then dropped -- instead of skipping a warm-up (issue 11).  The nominal is
        compared over the first fitted rows; the clocks of the time-dependent blocks (drift, gain drift)
        start at the pre-history's start."""
        if self.chain.mpi is None:
            return {"estimated": False, "reason": "no hysteresis block: nothing to estimate"}
        p = self.chain.plant
        u = self._u_pieces[0]
        lo, hi = float(p.u_min), float(p.u_max)
        u_rest = lo if np.isfinite(lo) else 0.0
        u_top = hi if np.isfinite(hi) else float(np.max(u))
        ph = estimate_prehistory(lambda ue, n: self.chain.simulate(ue, self.theta0, [], n=n), u, self.d, self.fs,
                                 u_rest, u_top, start=self.fit_idx.start, stop=self.fit_idx.stop)
        self._ext = (np.concatenate([ph.prefix, u]),) + tuple(self._u_pieces[1:])
        self._npre = len(ph.prefix)
        self._Hcache = {}
        return ph.as_dict()

    def _skip(self) -> int:
        o = self.opts
        if o.skip_s is not None:
            if not (math.isfinite(o.skip_s) and o.skip_s >= 0):
                raise DiagnoseError(f"--skip must be a time in seconds >= 0 (got {o.skip_s})")
            if o.skip_s * self.fs >= len(self.u):
                raise DiagnoseError(f"{self.rec.source}: --skip {o.skip_s:g} s is past the end of the "
                                    f"{len(self.u) / self.fs:.4g} s record")
            return int(round(o.skip_s * self.fs))
        return 0          # the initial state is estimated instead (_prehistory)

    def _skip_of(self, u) -> int:
        span = float(np.ptp(u))
        if abs(u[0] - 0.0) <= 0.05 * span or abs(u[0] - self.chain.plant.u_min) <= 0.05 * span:
            return 0       # starts at rest: the model's initial state is right
        # unknown initial hysteresis state: skip until the input has come near both ends of its range
        # (at most 10 % of the record)
        hi = np.nonzero(u >= u.max() - 0.1 * span)[0]
        lo = np.nonzero(u <= u.min() + 0.1 * span)[0]
        return int(min(max(hi[0], lo[0]), 0.1 * len(u)))

    # --- fitting ------------------------------------------------------------------------------------
    # The nominal factors (gain, width, cubic) and the output offset are free in every model compared.
    # They enter almost linearly, so around the current model they are profiled out by a projection:
    # J = [1, dy/dgain, dy/dwidth, dy/dcubic] (finite differences of the current model, full length),
    # and every residual is taken orthogonal to J on the fitted rows (variable projection; the held-out
    # rows get the same coefficients).  A candidate's least_squares then runs over its own parameters only.

    def _H_for(self, effects):
        """Operator outputs per simulated piece (the first with its estimated pre-history, full length)."""
        veff = [e for e in effects if EFFECT_STAGE.get(e["type"]) == "voltage"]
        key = repr(veff)
        if key not in self._Hcache:
            if len(self._Hcache) > 4:
                self._Hcache.clear()
            self._Hcache[key] = tuple(self.chain.base_operators(u, veff) for u in self._ext)
        return self._Hcache[key]

    def _sim(self, theta, effects, n=None, voltage_changes=False, chain=None):
        """The model's output for the input; the record is simulated after its estimated pre-history
        (``_prehistory``; its samples dropped); a held-out file is simulated from rest, as its own run (the
        junction rows, never compared, are interpolated)."""
        chain = chain or self.chain
        Hs = None if (voltage_changes or chain is not self.chain) else self._H_for(effects)
        pieces = self._ext
        k = self._npre
        if len(pieces) == 1:
            y = chain.simulate(pieces[0], theta, effects, n=None if n is None else n + k, H=Hs[0] if Hs else None)
            return y[k:]
        u1, u2 = pieces
        if n is not None and n <= len(u1) - k:
            return chain.simulate(u1, theta, effects, n=n + k, H=Hs[0] if Hs else None)[k:]
        y1 = chain.simulate(u1, theta, effects, H=Hs[0] if Hs else None)[k:]
        y2 = chain.simulate(u2, theta, effects, H=Hs[1] if Hs else None)
        y = np.concatenate([y1, self._junction_rows(y1[-1], y2[0]), y2])
        return y if n is None else y[:n]

    def state(self, theta, effects, free_theta=True):
        """The model at ``theta`` (a chain ``Shape``, or the three factors for a model without an mpi) with
        its Jacobian J = [1, dy/dw_1 .. dy/dw_n, dy/dc_j (j >= 3)]: the offset and the mpi's own weights and
        polynomial, free in every model compared (the blocks after the mpi applied to dx/dw_i = P'(p) H_i
        and dx/dc_j = p^j; a finite difference through them, exact where they are linear)."""
        y = self._sim(theta, effects)
        free_theta = free_theta and self.free
        if free_theta and self.chain.mpi is not None and isinstance(theta, Shape):
            J = self._shape_columns(theta, effects)
        else:
            cols = [np.ones(self.n)]
            if free_theta and self.chain.mpi is not None:
                # the three factors (gain, hysteresis width, cubic): finite differences of the whole model
                for i, h in enumerate((1e-3, 1e-3, 1e-2)):
                    th = list(theta)
                    th[i] += h
                    cols.append((self._sim(tuple(th), effects) - y) / h)
            J = np.column_stack(cols)
        return State(self, theta, list(effects), y, J)

    def _shape_columns(self, shape, effects) -> np.ndarray:
        """J = [1, dy/dw_i, dy/dc_j] (Fortran order, full length).  With no block after the mpi (no
        displacement or sensor effect, no post block of the model's own) dy/dx is the chain's sign and the
        columns are exact; otherwise a forward difference through the blocks after the mpi."""
        Hs = self._H_for(effects)
        w = np.asarray(shape.weights)
        poly = dict(shape.poly)
        hi = [o for o in poly if o >= 3]
        _, deff, seff = self.chain.split_effects(list(effects))
        direct = not (deff or seff or self.chain.post or self.chain.sensor)
        m = 1 + len(w) + len(hi)
        J = np.empty((self.n, m), order="F")
        J[:, 0] = 1.0
        pos = 0                                   # first row of the current piece in J
        for j, H in enumerate(Hs):
            p = H @ w
            dp = sum(o * c * p ** (o - 1) for o, c in poly.items())
            k = self._npre if j == 0 else 0          # the pre-history's samples are dropped
            rows = slice(pos, pos + len(p) - k)
            if not direct:
                x = polynomial(shape.poly, p)
                base = self.chain.after_mpi(x, effects)
            for i in range(m - 1):
                dx = dp * H[:, i] if i < len(w) else p ** hi[i - len(w)]
                if direct:
                    J[rows, 1 + i] = self.chain.sign * dx[k:]
                else:
                    h = 1e-3 / (float(np.max(np.abs(dx))) or 1.0)
                    J[rows, 1 + i] = ((self.chain.after_mpi(x + h * dx, effects) - base) / h)[k:]
            pos = rows.stop + self.junction           # a held-out file's rows follow the junction
        if len(Hs) > 1:                             # the junction rows, as ``_sim`` makes them
            a = len(Hs[0]) - self._npre
            b = a + self.junction
            J[a:b, 1:] = self._junction_rows(J[a - 1, 1:], J[b, 1:])
        return J

    def moved(self, theta, dc):
        """``theta`` moved by the projection's coefficients (weights, then the polynomial's orders >= 3)."""
        if not isinstance(theta, Shape):
            if self.chain.mpi is None or len(dc) != 3:
                return theta
            return tuple(float(np.clip(t + d, lo, hi)) for t, d, (lo, hi) in zip(theta, dc, THETA_BOUNDS))
        nw = len(theta.weights)
        hi = [k for k, _ in theta.poly if k >= 3]
        return theta.moved(dc[:nw], {k: float(v) for k, v in zip(hi, dc[nw:])})

    def _lsq(self, fun, z0, bounds, max_nfev=None):
        lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
        z0 = np.clip(np.asarray(z0, dtype=float), lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo))
        try:
            return least_squares(fun, z0, bounds=(lo, hi), method="trf", x_scale=1.0, diff_step=1e-3,
                                 max_nfev=max_nfev or self.opts.max_nfev)
        except (ValueError, np.linalg.LinAlgError, FloatingPointError):
            return None

    def fit_m0(self) -> "State":
        """The nominal with its own parameters refitted: Gauss-Newton on the projection (3 steps)."""
        return self.refine_theta(self.theta0, [])

    def refine_theta(self, theta, effects, steps=3) -> "State":
        """Gauss-Newton on the nominal's own parameters with the effects fixed; the state at the best one."""
        st = self.state(theta, effects)
        best = st
        best_rss = self._rss_fit(st.y)
        f = self.fit_idx
        for _ in range(steps):
            e = self.d - st.y
            c = st.coef(e)
            th = self.moved(st.theta, c[1:])
            if len(c) < 2 or max(abs(a - b) for a, b in zip(_flat(th), _flat(st.theta))) < 1e-12:
                break
            # the step's predicted gain (the linearised residual's): below 1e-4 of the rss, the step is not
            # worth a new state (the same rule as for a taken step below)
            e_lin = e[f] - st.J[f] @ c
            if _predicted_gain(best_rss, e_lin) < 1e-4:
                break
            st = self.state(th, effects)
            rss = self._rss_fit(st.y)
            if rss < best_rss * (1 - 1e-6):
                gain = (best_rss - rss) / best_rss
                best, best_rss = st, rss
                if gain < 1e-4:
                    break
            else:
                break
        return best

    def _rows(self, a: int, b: int) -> slice:
        """The fitted rows a candidate's least squares sees: all of [a, b), or every s-th of them when there
        are more than ``max_fit_rows`` (the simulation still runs on every sample; the held-out evidence and
        the final fit use every row)."""
        s = max(1, -(-(b - a) // max(1, int(self.opts.max_fit_rows))))
        return slice(a, b, s)

    def _rss_fit(self, y) -> float:
        e = (self.d - y)[self.fit_idx]
        return float(np.sum((e - e.mean()) ** 2))

    def fit_variant(self, st: "State", variant: "Variant", vals0) -> Fit:
        o = self.opts
        a, b = self.fit_idx.start, self.fit_idx.stop
        parts = variant.fixed.get("_parts", [variant])
        voltage = any(EFFECT_STAGE.get(v.effect) == "voltage" for v in parts)
        if any(v.slow for v in parts) or voltage or not any(v.effect in SLOW_EFFECTS for v in parts):
            b = min(b, a + o.slow_fit_samples)
        rows = self._rows(a, b)
        proj = st.projector(rows)
        pv = variant.params
        z0 = [p.to_z(v) for p, v in zip(pv, vals0)]
        bounds = [p.zbounds() for p in pv]
        dd = self.d[rows]
        m_rows = len(dd)

        def fun(z):
            vals = [p.from_z(zz) for p, zz in zip(pv, z)]
            try:
                ds = self._sim(st.theta, st.effects + _as_list(variant.build(vals)), n=b, voltage_changes=voltage)
            except (ValueError, FloatingPointError):
                return np.full(m_rows, 1e3)
            e = dd - ds[rows]
            if not np.all(np.isfinite(e)):
                return np.full(m_rows, 1e3)
            return proj(e)

        res = self._lsq(fun, z0, bounds)
        z = res.x if res is not None else np.clip(z0, [b_[0] for b_ in bounds], [b_[1] for b_ in bounds])
        vals = [p.from_z(zz) for p, zz in zip(pv, z)]
        eff = st.effects + _as_list(variant.build(vals))
        y = self._sim(st.theta, eff, voltage_changes=voltage)
        fit = st.fit_of(y, eff, variant, vals)
        fit.lsq = res
        return fit

    # --- candidates ---------------------------------------------------------------------------------
    def _features(self, base: Fit):
        fs = self.fs
        x = base.d_sim * self.chain.sign
        sl = self.fit_idx
        r = np.concatenate([base.e_fit, base.e_ho])
        rf = base.e_fit
        xd = np.gradient(x) * fs
        xf = x[sl]
        xdf = xd[sl]
        tau0 = -float(np.dot(rf, xdf - xdf.mean()) * self.chain.sign) / max(float(np.dot(xdf - xdf.mean(), xdf - xdf.mean())), 1e-300)
        tau0 = float(np.clip(tau0, 0.002 / fs, 0.02))
        return {"x": x, "xf": xf, "tau0": tau0, "rf": rf, "r": r,
                "span": float(np.ptp(xf)) or 1.0, "xmin": float(np.min(xf)), "xmax": float(np.max(xf)),
                "Tf": (sl.stop - sl.start) / fs, "T": self.n / fs}

    def variants(self, base: Fit, exclude=()) -> list:
        fs = self.fs
        F = self._features(base)
        tau0, Tf, T = F["tau0"], F["Tf"], F["T"]
        span = F["span"]
        out = []
        names = [e for e in self.opts.effects if e not in exclude]
        fmax = 0.44 * fs
        flag = 900.0 * fs         # lag-type filters may sit above Nyquist (their lag is what is seen)
        fmin = max(0.5, 2.0 / Tf)

        def ok_bounds(p, v, frac=0.01):
            lo, hi = p.zbounds()
            z = p.to_z(v)
            return (z - lo) > frac * (hi - lo) and (hi - z) > frac * (hi - lo)

        if "time_delay" in names:
            p = Param("delay_s", "s", tau0, 1e-4 / fs, min(0.05, 0.2 * Tf), log=True, null=0.0)
            out.append(Variant("time_delay", [p], lambda v: {"type": "time_delay", "delay_s": float(v[0])},
                               lambda v, p=p: (ok_bounds(p, v[0]) and v[0] <= max(0.02, 10.0 / fs),
                                               "delay at a bound or above max(20 ms, 10 samples)")))
        if "sensor_lowpass" in names:
            for order in (1, 2):
                f0 = (1.0 if order == 1 else math.sqrt(2)) / (2 * math.pi * tau0)
                p = Param("cutoff_hz", "Hz", float(np.clip(f0, fmin * 1.1, flag * 0.9)), fmin, flag, log=True,
                          null=math.inf)
                out.append(Variant("sensor_lowpass", [p],
                                   lambda v, order=order: {"type": "sensor_lowpass", "cutoff_hz": float(v[0]), "order": order},
                                   lambda v, p=p: (ok_bounds(p, v[0]), "cutoff at a bound"), label=f"order {order}",
                                   fixed={"order": order}))
        if "amplifier_dynamics" in names:
            f0 = 1.4 / (2 * math.pi * tau0)
            p1 = Param("natural_freq_hz", "Hz", float(np.clip(f0, fmin * 1.1, flag * 0.9)), fmin, flag, log=True,
                       null=math.inf)
            p2 = Param("damping", "-", 0.7, 0.2, 3.0)
            out.append(Variant("amplifier_dynamics", [p1, p2],
                               lambda v: {"type": "amplifier_dynamics", "natural_freq_hz": float(v[0]), "damping": float(v[1])},
                               lambda v, p1=p1, p2=p2: (ok_bounds(p1, v[0]) and ok_bounds(p2, v[1]), "bandwidth or damping at a bound")))
        # creep is the slow part of the response: below ~10 ms a first-order bank is a lag (it would stand in
        # for a delay or a filter), which the stage's dynamics and the lag effects describe
        tau_lo = max(0.01, 5.0 / fs, Tf / 2000)
        if "creep" in names and Tf / 6 > 3 * tau_lo:
            p_tau1 = Param("time_constant_1_s", "s", float(np.clip(Tf / 50, 2 * tau_lo, Tf / 12)), tau_lo, Tf / 6, log=True,
                           kind="time_constant")
            # a time constant beyond half the fitted span is not identifiable as creep (drift-like)
            p_tau2 = Param("time_constant_2_s", "s", Tf / 5, Tf / 40, Tf / 2, log=True, kind="time_constant")
            ps = [Param("gain_1", "-", 0.003, 0.0, 0.2, scale=0.01, null=0.0), p_tau1,
                  Param("gain_2", "-", 0.003, 0.0, 0.2, scale=0.01, null=0.0), p_tau2]

            def build_creep(v):
                return {"type": "creep", "gains": [max(0.0, float(v[0])), max(0.0, float(v[2]))],
                        "time_constants_s": [float(v[1]), float(v[3])]}

            def creep_plausible(v, p=p_tau1, p2=p_tau2):
                if not (0 < v[0] + v[2] <= 0.15 and max(v[0], v[2]) > 1e-5):
                    return False, "creep gains zero or above 15 %"
                if v[0] > 1e-5 and not ok_bounds(p, v[1]):
                    return False, f"creep time constant at a bound ({p.lo * 1e3:.0f}-{p.hi * 1e3:.0f} ms): a lag, not creep"
                if v[2] > 1e-5 and not ok_bounds(p2, v[3]):
                    return False, (f"slow creep time constant at a bound ({p2.lo * 1e3:.0f}-{p2.hi * 1e3:.0f} ms): "
                                   "longer than half the fitted span, a drift as much as creep")
                return True, ""

            out.append(Variant("creep", ps, build_creep, creep_plausible, label="two time constants"))
            p_tau = Param("time_constant_s", "s", float(np.clip(Tf / 20, 2 * tau_lo, Tf / 3)), tau_lo, Tf / 2, log=True,
                          kind="time_constant")
            out.append(Variant("creep", [Param("gain", "-", 0.003, 0.0, 0.2, scale=0.01, null=0.0), p_tau],
                               lambda v: {"type": "creep", "gains": [max(0.0, float(v[0]))], "time_constants_s": [float(v[1])]},
                               lambda v, p=p_tau: ((0 < v[0] <= 0.15 and ok_bounds(p, v[1])),
                                                   "creep gain zero or above 15 %, or its time constant at a bound"),
                               label="one time constant"))
            # the creep law of piezo stacks, logarithmic in time (Jung & Gweon 2000): a gain gamma per decade,
            # as a bank of first-order lags one decade apart (equal gains) from tau_lo to the record's span
            taus = [float(tau_lo * 10.0 ** j) for j in range(int(math.floor(math.log10(T / tau_lo))) + 1)]
            if len(taus) >= 2:
                out.append(Variant("creep", [Param("gain_per_decade", "-", 0.003, 0.0, 0.05, scale=0.01, null=0.0)],
                                   lambda v, taus=taus: {"type": "creep", "gains": [max(0.0, float(v[0]))] * len(taus),
                                                         "time_constants_s": taus},
                                   lambda v, n=len(taus): (0 < v[0] * n <= 0.15, "creep gain zero or above 15 % in all"),
                                   label="logarithmic", fixed={"time_constants_s": taus}))
        if "thermal_drift" in names:
            slope = lambda: Param("slope_um_per_s", "µm/s", 0.0, -1.0, 1.0, scale=1e-3, null=0.0)
            warm = lambda: Param("warmup_um", "µm", 0.0, -20.0, 20.0, scale=1e-2, kind="amplitude", null=0.0)
            # a thermal mass warms up in seconds or more (stack, sensor, mount): a faster "warm-up" would
            # stand in for creep after the first rise of the input
            tau_w = lambda: Param("warmup_time_constant_s", "s", max(T / 3, 1.0), max(Tf / 20, 0.5), 100 * T, log=True,
                                  kind="time_constant")

            out += _drift_variants("thermal_drift", (("linear", [slope()]), ("warm-up", [warm(), tau_w()]),
                                                     ("linear and warm-up", [slope(), warm(), tau_w()])),
                                   {"slope_um_per_s": 0.0, "warmup_um": 0.0, "warmup_time_constant_s": 60.0 * T},
                                   {"slope_um_per_s": 1.0, "warmup_um": 20.0}, "drift at a bound", ok_bounds)
        if "gain_drift" in names:
            rate = lambda: Param("rate_per_s", "1/s", 0.0, -0.1, 0.1, scale=1e-3, null=0.0)
            stp = lambda: Param("step", "-", 0.0, -0.2, 0.2, scale=1e-2, null=0.0)
            # a thermal change of the stack's sensitivity is slow (seconds and more): a first-order change faster
            # than half a second, or a tenth of the fitted span, would stand in for creep
            tau_g = lambda: Param("time_constant_s", "s", max(T / 3, 1.0), max(Tf / 10, 0.5), 100 * T, log=True,
                                  kind="time_constant")

            out += _drift_variants("gain_drift", (("linear", [rate()]), ("first-order", [stp(), tau_g()])),
                                   {"rate_per_s": 0.0, "step": 0.0, "time_constant_s": 1.0},
                                   {"rate_per_s": 0.1, "step": 0.2}, "gain drift at a bound", ok_bounds)
        if "rate_dependent_hysteresis" in names:
            pw = Param("weight", "-", 0.5, 0.01, 1.0, null=0.0)
            # at a small rate coefficient the operator is a lag of w*beta (h = x - beta v while it slides): the
            # bound reaches as low as the delay's, so that the lag family is compared on equal terms
            pb = Param("rate_coeff_s", "s", min(2 * tau0, 0.02), 1e-4 / fs, 0.05, log=True, null=0.0)
            out.append(Variant("rate_dependent_hysteresis", [pw, pb],
                               lambda v: {"type": "rate_dependent_hysteresis", "weight": float(v[0]), "rate_coeff_s": float(v[1]),
                                          "threshold_um": 0.0},
                               lambda v, pb=pb: (ok_bounds(pb, v[1]) and v[0] > 0.011, "rate coefficient at a bound"),
                               slow=True))
        if "asymmetric_saturation" in names:
            knee = 0.03 * span
            xmin, xmax = F["xmin"], F["xmax"]
            pu = Param("upper_um", "µm", xmax + 2 * knee, xmin + 0.5 * span, xmax + 0.3 * span)
            pl = Param("lower_um", "µm", xmin - 2 * knee, xmin - 0.3 * span, xmin + 0.45 * span)
            pk = Param("knee_um", "µm", knee, 0.005 * span, 0.2 * span, log=True)
            out.append(Variant("asymmetric_saturation", [pu, pl, pk],
                               lambda v: {"type": "asymmetric_saturation", "upper_um": float(v[0]),
                                          "lower_um": float(v[1]), "knee_um": float(min(v[2], 0.5 * (v[0] - v[1])))},
                               # a limit acts on the operating range while it is within a few knees of it
                               # (at 8 knees the softplus bends the edge by 3e-4 knee): farther, it does nothing
                               lambda v, xmin=xmin, xmax=xmax, pu=pu, pl=pl, pk=pk: (
                                   ((v[0] < xmax + 8.0 * v[2] and ok_bounds(pu, v[0]))
                                    or (v[1] > xmin - 8.0 * v[2] and ok_bounds(pl, v[1])))
                                   and ok_bounds(pk, v[2]) and v[0] - v[1] > 0.5 * (xmax - xmin),
                                   "limits outside the operating range, or at a bound"),
                               fixed={"_xrange": (xmin, xmax)}))
        if "electrostriction" in names:
            p = Param("coeff_per_um", "1/µm", 0.0, -0.05, 0.05, scale=1e-4, null=0.0)
            out.append(Variant("electrostriction", [p], lambda v: {"type": "electrostriction", "coeff_per_um": float(v[0])},
                               lambda v: (abs(v[0]) < 0.049 and abs(v[0]) * max(abs(F["xmax"]), abs(F["xmin"])) < 0.1,
                                          "more than 10 % of the stroke: implausibly large")))
        if "hysteresis" in names and self.chain.lacks_hysteresis:
            # play operators on the displacement, for a nominal without hysteresis (a linear model): five
            # thresholds r_i = rho x (0.25, 0.5, 1, 2, 4) of equal weight w / 5, so two parameters (the
            # weights one by one are not identifiable, their sum is); a loop 2 w mean(r) wide on a large
            # excursion, rho from 0.2 % to 20 % of the span
            mult = (0.25, 0.5, 1.0, 2.0, 4.0)
            pw = Param("weight", "-", 0.1, 1e-3, 0.8, log=True, null=0.0)
            pr = Param("threshold_um", "µm", 0.02 * span, 2e-3 * span, 0.2 * span, log=True)
            out.append(Variant("hysteresis", [pw, pr],
                               lambda v, mult=mult: {"type": "hysteresis", "thresholds_um": [float(v[1]) * m for m in mult],
                                                     "weights": [float(v[0]) / len(mult)] * len(mult)},
                               lambda v, pw=pw, pr=pr: (ok_bounds(pw, v[0]) and ok_bounds(pr, v[1]),
                                                        "weight or threshold at a bound")))
        if "resonance" in names:
            for fr in self._resonance_guesses(F):
                pf = Param("freq_hz", "Hz", fr, max(fmin, 5.0), fmax, log=True)
                # a mechanical resonance the stage rings with is lightly damped (zeta ~ 0.005-0.05): a "mode" at
                # zeta >= 0.1 is a broad misfit of the nominal's dynamics (on the independent stop-Preisach null,
                # whose two sections the identified single one cannot follow: 3.9 kHz, zeta 0.12, 31 % of the
                # motion), so the search stops there and a fit at the bound is refused as implausible
                pz = Param("damping", "-", 0.03, 1e-3, 0.1, log=True)
                pg = Param("gain", "-", 0.1, 1e-4, 1.0, log=True, null=0.0)
                out.append(Variant("resonance", [pf, pz, pg],
                                   lambda v: {"type": "resonance", "freq_hz": float(v[0]), "damping": float(v[1]), "gain": float(v[2])},
                                   lambda v, pf=pf, pz=pz: (ok_bounds(pf, v[0]) and ok_bounds(pz, v[1]), "mode at a bound"),
                                   label=f"start {fr:.0f} Hz"))
        if "slew_rate_limit" in names:
            V = self._voltage(base)
            vmax = float(np.max(np.abs(np.diff(V)))) * fs
            if vmax > 0:
                p = Param("max_rate_v_per_s", "V/s", 0.7 * vmax, 0.02 * vmax, 1.05 * vmax, log=True, null=vmax)
                out.append(Variant("slew_rate_limit", [p], lambda v: {"type": "slew_rate_limit", "max_rate_v_per_s": float(v[0])},
                                   lambda v, vmax=vmax: (v[0] < 0.98 * vmax and v[0] > 0.021 * vmax, "limit never reached or at a bound"),
                                   fixed={"input_max_rate_v_per_s": vmax}))
        return out

    def _voltage(self, base):
        W = self.chain.voltage(self.u)
        veff = [e for e in base.effects if EFFECT_STAGE.get(e["type"]) == "voltage"]
        return self.chain._run_specs(self.chain.pre + veff, W, self.fs)

    def _resonance_guesses(self, F):
        """Starting frequencies: a log grid scanned with the mode's gain fitted linearly (r ~ g (M(x) - x))."""
        fs = self.fs
        r = F["rf"]
        x = F["x"]
        sl = self.fit_idx
        lo = max(5.0, 4.0 / F["Tf"])
        freqs = np.geomspace(lo, 0.43 * fs, 36)
        scores = []
        for fr in freqs:
            sos = _tustin_second_order(fr, 0.03, fs)
            m = signal.sosfilt(sos, x)[sl] - x[sl]
            m = m - m.mean()
            den = float(np.dot(m, m))
            scores.append(float(np.dot(m, r)) ** 2 / den if den > 0 else 0.0)
        order = np.argsort(scores)[::-1]
        out = []
        for i in order:
            if all(abs(math.log(freqs[i] / g)) > 0.25 for g in out):
                out.append(float(freqs[i]))
            if len(out) >= 2:
                break
        return out or [fs / 10]

    def _initial_values(self, var: Variant, st: "State"):
        """A few cheap evaluations to start from the best of a small grid (1-D, for the main parameter)."""
        p0 = [p.x0 for p in var.params]
        grid = []
        if var.effect in ("slew_rate_limit",):
            vmax = var.fixed["input_max_rate_v_per_s"]
            grid = [[q * vmax] for q in (0.15, 0.3, 0.5, 0.7, 0.9)]
        elif var.effect == "asymmetric_saturation":
            xmin, xmax = var.fixed["_xrange"]
            sp = xmax - xmin
            k0 = var.params[2].x0
            grid = [[xmax - a * sp, xmin + b * sp, k0] for a in (-0.06, 0.05, 0.15) for b in (-0.06, 0.05, 0.15)]
        elif var.effect in ("time_delay", "sensor_lowpass", "amplifier_dynamics"):
            grid = [[var.params[0].x0 * q] + p0[1:] for q in (0.5, 1.0, 2.0)]
        elif var.effect == "rate_dependent_hysteresis":
            tau = var.params[1].x0 / 2                    # the lag read off the residual
            grid = [[w, tau / w] for w in (0.2, 0.6, 1.0)]
        if not grid:
            return p0
        best, bv = None, math.inf
        a, b = self.fit_idx.start, self.fit_idx.stop
        voltage = EFFECT_STAGE[var.effect] == "voltage"
        if var.slow or voltage or var.effect not in SLOW_EFFECTS:
            b = min(b, a + self.opts.slow_fit_samples)
        rows = self._rows(a, b)
        proj = st.projector(rows)
        for vals in grid:
            vals = [float(np.clip(v, p.lo * (1 + 1e-6) if p.lo > 0 else p.lo + 1e-9, p.hi * (1 - 1e-6))) for v, p in zip(vals, var.params)]
            try:
                ds = self._sim(st.theta, st.effects + [var.build(vals)], n=b, voltage_changes=voltage)
            except ValueError:
                continue
            e = proj(self.d[rows] - ds[rows])
            v = float(np.mean(e**2))
            if v < bv:
                best, bv = vals, v
        return best or p0

    # --- the whole procedure ------------------------------------------------------------------------
    def run(self) -> dict:
        t_start = time.perf_counter()
        o = self.opts
        self._Hcache = {}
        fs = self.fs
        if self.opts.skip_s is None:
            self.prehistory = self._prehistory()
        nominal_st = self.state(self.theta0, [], free_theta=False)
        nominal = nominal_st.base_fit()
        ev = slice(self.k0, self.n)
        r_nom = np.concatenate([nominal.e_fit, self.heldout_padded(nominal.e_ho)])
        sigma = S.noise_floor(r_nom, fs)
        q, p_lb = S.ljung_box(r_nom, 20)
        s_cc, p_cc = S.cross_correlation_test(self.u[ev], r_nom, 20, 10)
        p_global = min(1.0, 2 * min(p_lb, p_cc))
        t = np.arange(self.n) / fs
        windows = S.flagged_windows(r_nom, t[ev], sigma, o.alpha)
        bands, spec = S.flagged_bands(r_nom, fs, sigma, o.alpha)
        ranges = S.flagged_ranges(r_nom, nominal.d_sim[ev] * self.chain.sign, sigma, o.alpha)
        self.timing["nominal_and_tests_s"] = time.perf_counter() - t_start
        mismatch = {
            "noise_floor_um": sigma, "nominal_rmse_um": rms(r_nom),
            "nominal_rmse_fit_um": rms(nominal.e_fit), "nominal_rmse_heldout_um": nominal.rmse_ho,
            "global_test": {"ljung_box_q": q, "ljung_box_lags": 20, "ljung_box_p": p_lb, "cross_correlation_s": s_cc,
                            "cross_correlation_lags": 21, "cross_correlation_p": p_cc, "p_value": p_global,
                            "alpha": o.alpha, "rejected": bool(p_global < o.alpha)},
            "time_windows": windows, "frequency_bands": bands, "operating_ranges": ranges,
        }
        self.arrays = {"t": t, "ev": ev, "fit": self.fit_idx, "ho": self.ho_idx, "d": self.d,
                       "d_nom": self._aligned(nominal.d_sim + nominal.offset),
                       "r_nom": np.concatenate([np.zeros(self.k0), r_nom]), "spec": spec, "sigma": sigma}
        report = {"verdict": "mismatch" if p_global < o.alpha else "consistent", "mismatch": mismatch,
                  "findings": [], "ambiguous": [], "parameter_error": {"detected": False}, "unexplained": None,
                  "initial_state": self.prehistory,
                  "segments": {"fit_s": [self.fit_idx.start / fs, self.fit_idx.stop / fs],
                               "heldout_s": [self.ho_idx.start / fs, self.ho_idx.stop / fs], "skipped_s": self.k0 / fs,
                               **({"heldout_file": str(self.heldout_rec.source),
                                   "heldout_file_s": [0.0, (self.ho_idx.stop - self.ho_idx.start - self.junction) / fs],
                                   "heldout_file_skipped_s": self.k0_heldout / fs,
                                   "junction_s": self.junction / fs} if self.heldout_rec is not None else {})},
                  "candidates": []}
        final = nominal
        if p_global >= o.alpha:
            report["unexplained"] = self._unexplained(nominal, nominal, sigma)
            self.final = final
            self.augmented = self.chain.augmented(self.model, None, [], "")
            self.timing["total_s"] = time.perf_counter() - t_start
            report["timing_s"] = self.timing
            return report

        # misspecification before physics: the nominal's own full parameter set refitted and judged on the
        # held-out rows; when it is material the refitted nominal is the base every effect must beat
        t0 = time.perf_counter()
        st, report["nominal_shape_error"] = self._shape_error(nominal, sigma)
        m0 = st.base_fit()
        self.timing["refit_s"] = time.perf_counter() - t0
        current = m0
        accepted = []           # (Fit, stats dict)
        rounds = []
        unidentifiable = {}
        steady = self._steady_mean()
        t_sel = time.perf_counter()
        for rnd in range(o.max_effects):
            t0 = time.perf_counter()
            evals_all = []
            st0 = self.state(current.theta, []) if accepted else None
            self._st_fast = {}
            cands = self.variants(current, exclude=[a[1]["effect"] for a in accepted])

            def one(i, st=st, st0=st0, current=current, accepted=accepted):
                var = cands[i]
                return self._evidence(current, self._fit_candidate(st, st0, var, self._initial_values(var, st), accepted), sigma)

            def polish(fit, current=current):
                # the nominal's parameters re-linearised at the candidate's own fit (once: the weights enter
                # linearly, so the projection's linearisation is close already)
                f2 = self._refit_candidate(fit)
                return self._evidence(current, f2, sigma) if f2.rss_fit < fit.rss_fit else None

            variants_of = {}
            for i, v in enumerate(cands):
                variants_of.setdefault(v.effect, []).append(i)

            def to_polish(done, variants_of=variants_of):
                # an effect's candidate, once all its variants are fitted, when it may be accepted (every rule
                # but Holm's holds unadjusted): polished in a process of its own beside the other fits; only
                # an accepted one's polish is read (decided after Holm)
                out = []
                for e, idx in variants_of.items():
                    if all(i in done for i in idx):
                        x = _best_variant([done[i] for i in idx], o.alpha)
                        if (x["heldout_p"] < o.alpha and x["material"] and x["delta_bic"] < 0 and x["plausible"]
                                and x["identifiable"]):
                            out.append((e, x["_fit"]))
                return out

            evals_all, polished = fork_map_follow(one, len(cands), polish, to_polish, self.opts.jobs)
            # one candidate per effect (``_best_variant``); Holm runs over effects
            evals = [_best_variant([evals_all[i] for i in idx], o.alpha) for idx in variants_of.values()]
            if not evals:
                break
            adj = S.holm([x["heldout_p"] for x in evals])
            for x, pa in zip(evals, adj):
                self._decide(x, pa)
                if not x["identifiable"] and x["plausible"] and x["significant"] and x["material"]:
                    unidentifiable.setdefault(x["effect"], x["identifiable_because"])
            rounds.append({"round": rnd + 1, "candidates": [_public(x) for x in evals], "time_s": time.perf_counter() - t0})
            ok = [x for x in evals if x["accepted"]]
            if not ok:
                break

            # the accepted ones as polished, when the polished fit is accepted on the same Holm p
            for i, x in enumerate(ok):
                x2 = polished.get(x["effect"])
                if x2 is not None:
                    self._decide(x2, ok[i]["p_holm"])
                    if x2["accepted"]:
                        ok[i] = x2
            rounds[-1]["time_s"] = time.perf_counter() - t0
            ok.sort(key=lambda x: x["_fit"].rss_ho)
            best = ok[0]
            amb = []
            for x in ok[1:]:
                lt = E.paired_loss_test(x["_fit"].e_ho, best["_fit"].e_ho, **TEST)
                # the two models' held-out predictions differ by less than half the noise floor (rms): with
                # 10^5 samples even that is "significant", but no record of this noise could tell them apart
                diff = rms(x["_fit"].e_ho - best["_fit"].e_ho)
                same = diff < E.MIN_NOISE_RATIO * sigma
                # not told apart: the held-out data do not prefer the best significantly, or the two predict
                # the same, or the fitted data prefer the other one strongly (BIC lower by > 10) -- the two
                # sources of evidence disagree; creep and drift under an excitation whose mean never changes
                # look alike whatever the numbers
                pair = {x["effect"], best["effect"]} <= {"creep", "thermal_drift"}
                if (not lt.significant(o.alpha) or same or x["delta_bic"] < best["delta_bic"] - 10.0
                        or (pair and steady)):
                    amb.append((x["effect"], lt, diff))
            best["ambiguous_with"] = [a for a, _, _ in amb]
            best["ambiguity_test"] = {a: f"{lt.text()}; held-out predictions differ by {diff * 1e3:.3g} nm rms "
                                         f"(noise floor {sigma * 1e3:.3g} nm)" for a, lt, diff in amb}
            if steady and any(a[0] in ("creep", "thermal_drift") for a in amb) and best["effect"] in ("creep", "thermal_drift"):
                best["separating_excitation"] = ("the input's mean never changes after the start, so creep (which follows "
                                                 "the input's history) and drift (which does not) look alike: a step of the "
                                                 "mean, or a rest period at another level, would separate them")
            best["round"] = rnd + 1
            if best["_fit"].joint is not None:
                # the earlier slow effects were refitted with the new one: their values are the joint fit's
                jv, jvals = best["_fit"].joint
                k = 0
                for fa, xa in [(f, x) for f, x in accepted if f.variant.effect in SLOW_EFFECTS]:
                    fa.values = list(jvals[k:k + fa.variant.k])
                    k += fa.variant.k
                    xa["parameters"] = _params(fa)
            accepted.append((best["_fit"], best))
            st = self.refine_theta(best["_fit"].theta, best["_fit"].effects)
            current = st.base_fit()
        self.timing["selection_s"] = time.perf_counter() - t_sel     # the rounds and the refits between them
        if len(accepted) >= 2:
            # a last joint refit of every accepted effect (the greedy rounds kept the earlier ones fixed)
            t0 = time.perf_counter()
            vs = [f.variant for f, _ in accepted]
            vals = []
            for f, _ in accepted:
                vals += list(f.values)
            joint = _joint(vs)
            jf = self.fit_variant(self.state(current.theta, []), joint, vals)
            names = [str(i) for i in range(joint.k)]
            ok_j, why_j, ivj = self._identify(jf, names)
            report["joint_refit"] = {"adopted": bool(jf.rss_fit < current.rss_fit and ok_j),
                                     "reason": "" if ok_j else why_j}
            if jf.rss_fit < current.rss_fit and ok_j:
                # adopted only while every parameter stays determined (a joint fit can trade a slow creep for
                # a drift's time constant beyond the record)
                st = self.refine_theta(jf.theta, jf.effects)
                current = st.base_fit()
                k = 0
                for (f, x), v in zip(accepted, vs):
                    f.values = jf.values[k:k + v.k]
                    ivs = {p.name: ivj[str(k + j)] for j, p in enumerate(v.params)} if ivj else None
                    k += v.k
                    x["parameters"] = _params(f, ivs)
            self.timing["joint_refit_s"] = time.perf_counter() - t0
        # the whole model must win: the effects together against the refitted nominal, on held-out data
        report["joint_test"] = None
        if accepted:
            jd = E.decide(m0.e_ho, current.e_ho, sigma, o.alpha, **TEST)
            report["joint_test"] = {"accepted": jd.accepted, "decision": jd.text(), "t_statistic": jd.test.statistic,
                                    "p_value": jd.test.p_value, "heldout_rmse_before": m0.rmse_ho,
                                    "heldout_rmse_after": current.rmse_ho}
            if not jd.accepted:
                report["withdrawn"] = [{"effect": x["effect"], "reason": "the joint model of the effects does not beat the "
                                        "refitted nominal on held-out data: " + jd.text()} for _, x in accepted]
                accepted = []
                current = m0
        report["unidentifiable"] = [{"effect": e, "reason": r} for e, r in unidentifiable.items()
                                    if e not in [x["effect"] for _, x in accepted]]
        report["candidates"] = rounds
        # parameter error: the final model's nominal factors free vs fixed at 1
        t0 = time.perf_counter()
        pe = self._parameter_error(current, accepted, nominal, sigma)
        self.timing["parameter_error_s"] = time.perf_counter() - t0
        report["parameter_error"] = pe
        final = current
        theta_out = final.theta if pe["detected"] else None
        if not pe["detected"] and accepted:
            final = pe.pop("_fixed_fit", final) or final
            theta_out = None
        pe.pop("_fixed_fit", None)
        findings = []
        for fit, x in accepted:
            findings.append(self._finding(fit, x, final))
        findings = _merge_findings(findings, steady)
        self._lag_groups(findings, nominal, sigma)
        # evidence ranking: by the likelihood-ratio evidence (delta BIC, most negative first)
        findings.sort(key=lambda f: f["evidence"]["delta_bic"])
        report["findings"] = findings
        report["ambiguous"] = [[f["effect"]] + f["ambiguous_with"] for f in findings if f["ambiguous_with"]]
        self.final = final
        eff_out = final.effects
        names = ", ".join(f["effect"] for f in findings) or "no effect"
        note = (f"Augmented by piezo-diagnose from {self.rec.source}: {names}"
                + (" and refitted nominal parameters" if pe["detected"] else "") + ".")
        self.augmented = self.chain.augmented(self.model, theta_out, eff_out, note)
        # the augmented model exactly as written, simulated (what the plant node will do)
        exact = self._sim(None, [], chain=Chain(self.augmented, fs))
        e = self.d - exact
        off = float(np.mean(e[self.fit_idx]))
        e = e - off
        ex = Fit(final.theta, eff_out, final.k, e[self.fit_idx], self.ho_rows(e), exact, off)
        report["final"] = {"fit_rmse_um": rms(ex.e_fit), "heldout_rmse_um": ex.rmse_ho,
                           "heldout_rmse_nominal_um": nominal.rmse_ho, "output_offset_um": off,
                           "effects": [e_["type"] for e_ in eff_out], "nominal_parameters_refitted": bool(theta_out)}
        report["unexplained"] = self._unexplained(ex, nominal, sigma)
        self.arrays["d_final"] = self._aligned(exact + off)
        self.timing["total_s"] = time.perf_counter() - t_start
        report["timing_s"] = self.timing
        return report

    def _fit_candidate(self, st, st0, var, v0, accepted) -> Fit:
        """A candidate effect: alone on the current model (first round), or fitted together with the effects
        accepted so far (their parameters free again: a greedy round must not keep an earlier effect that
        stood in for this one), starting from their values."""
        slow = [(f, x) for f, x in accepted if f.variant.effect in SLOW_EFFECTS]
        if not accepted or var.effect not in SLOW_EFFECTS or not slow:
            return self.fit_variant(st, var, v0)
        # the slow effects (creep, drift, gain drift) stand in for one another: a slow candidate is fitted
        # with the slow ones accepted so far free again; the fast ones stay as accepted
        fast = [e for f, x in accepted if f.variant.effect not in SLOW_EFFECTS for e in _as_list(f.variant.build(f.values))]
        key = repr(fast)
        if key not in self._st_fast:              # the same for every slow candidate of the round
            self._st_fast[key] = self.state(st.theta, fast) if fast else st0
        st_fast = self._st_fast[key]
        vs = [f.variant for f, _ in slow] + [var]
        vals = [v for f, _ in slow for v in f.values] + list(v0)
        return self._as_candidate(self.fit_variant(st_fast, _joint(vs), vals), var)

    def _as_candidate(self, fj: Fit, var) -> Fit:
        jv = fj.variant
        return Fit(fj.theta, fj.effects, fj.k, fj.e_fit, fj.e_ho, fj.d_sim, fj.offset, var,
                   list(fj.values[len(fj.values) - var.k:]), fj.lsq, (jv, list(fj.values)))

    def _refit_candidate(self, f: Fit) -> Fit:
        """The candidate refitted after re-linearising the nominal's parameters at its own fit."""
        if f.joint is None:
            return self.fit_variant(self.state(f.theta, f.effects[:-1]), f.variant, f.values)
        jv, vals = f.joint
        fixed = f.effects[:len(f.effects) - len(_as_list(jv.build(vals)))]
        return self._as_candidate(self.fit_variant(self.state(f.theta, fixed), jv, vals), f.variant)

    def _evidence(self, base: Fit, f: Fit, sigma) -> dict:
        """Everything a candidate is decided on: the fitted part's F-test and BIC (effective N), the held-out
        paired loss test (Diebold-Mariano, HAC) and materiality, plausibility and identifiability."""
        k_extra = f.variant.k
        n_eff = S.effective_n(f.e_fit)
        k_total = 3 + 1 + sum(1 for _ in base.effects) + k_extra
        F, p = S.nested_f_test(base.rss_fit, f.rss_fit, k_extra, n_eff, k_total)
        daic, dbic = S.info_criteria(base.rss_fit, f.rss_fit, k_extra, n_eff)
        lt = E.paired_loss_test(base.e_ho, f.e_ho, **TEST)
        mat = E.materiality(base.e_ho, f.e_ho, sigma)
        ok, why = f.variant.plausible(f.values) if f.variant.plausible else (True, "")
        ident, ident_why, iv = self._identify(f)
        if f.joint is not None and iv:
            off = f.joint[0].k - f.variant.k
            iv = {p.name: iv[str(off + j)] for j, p in enumerate(f.variant.params)}
        return {"effect": f.variant.effect, "variant": f.variant.label, "f_statistic": F, "fit_p_value": p,
                "delta_aic": daic, "delta_bic": dbic, "n_eff": n_eff, "k": k_extra,
                "heldout_t": lt.statistic, "heldout_p": lt.p_value, "heldout_test": lt.text(),
                "material": mat.material, "materiality": mat.text(), "structured_fraction_removed": mat.fraction,
                "fit_rmse_before": rms(base.e_fit), "fit_rmse_after": rms(f.e_fit),
                "heldout_rmse_before": base.rmse_ho, "heldout_rmse_after": f.rmse_ho,
                "plausible": bool(ok), "implausible_because": "" if ok else why,
                "identifiable": ident, "identifiable_because": ident_why,
                "parameters": _params(f, iv), "_fit": f, "_intervals": iv}

    def _decide(self, x: dict, p_holm: float) -> None:
        """Accept on exactly the printed numbers: the held-out test's Holm-adjusted p below alpha, the
        improvement material, BIC lower on the fitted part, the parameters plausible and identified."""
        a = self.opts.alpha
        x["p_holm"] = float(E._sig(p_holm))
        x["significant"] = bool(x["p_holm"] < a)
        why = []
        if not x["significant"]:
            why.append(f"held-out test not significant (t = {x['heldout_t']:.4g}, Holm p = {x['p_holm']:.4g} >= {a:g})")
        if not x["material"]:
            why.append("not material (" + x["materiality"] + ")")
        if not x["delta_bic"] < 0:
            why.append(f"BIC does not fall on the fitted part (ΔBIC = {x['delta_bic']:.4g})")
        if not x["plausible"]:
            why.append("implausible: " + x["implausible_because"])
        if not x["identifiable"]:
            why.append(x["identifiable_because"])
        x["accepted"] = not why
        x["decision"] = ((f"accepted: held-out t = {x['heldout_t']:.4g}, Holm p = {x['p_holm']:.4g} < {a:g}; "
                          f"{x['materiality']}; ΔBIC = {x['delta_bic']:.4g}; parameters identified") if not why
                         else "refused: " + "; ".join(why))

    def _identify(self, f: Fit, names=None):
        """Confidence intervals from the least-squares Jacobian (effective-N corrected) and the rules of
        ``evidence.identifiable``: time constants within [3/fs, the fitted span], amplitudes within the
        stroke, and every interval excluding the effect's no-effect value.  ``names``: the intervals' keys
        (default the parameters' names; a joint fit passes unique ones)."""
        v, values = (f.joint[0], f.joint[1]) if f.joint is not None else (f.variant, f.values)
        res = f.lsq
        names = list(names) if names is not None else ([str(i) for i in range(v.k)] if f.joint is not None
                                                        else [p.name for p in v.params])
        if res is None or getattr(res, "jac", None) is None:
            return False, "the fit failed: no interval", {}
        try:
            iv = E.parameter_intervals(res, names, from_z=[p.from_z for p in v.params])
        except ValueError as exc:
            return False, f"no interval ({exc})", {}
        parts = v.fixed.get("_parts", [v])
        voltage = any(EFFECT_STAGE.get(q.effect) == "voltage" for q in parts)
        n_rows = self.fit_idx.stop - self.fit_idx.start
        if any(q.slow for q in parts) or voltage or not any(q.effect in SLOW_EFFECTS for q in parts):
            n_rows = min(n_rows, self.opts.slow_fit_samples)
        span = n_rows / self.fs
        stroke = float(np.ptp(f.d_sim[self.fit_idx])) or 1.0
        reasons = []
        for nm, p, val in zip(names, v.params, values):
            null = p.null
            if null is not None and p.log:
                # a log-scaled parameter never reaches 0 or inf: "not bounded away from the no-effect value"
                # is an interval that reaches the end of the search range on that side
                null = p.lo if null == 0.0 else (p.hi if math.isinf(null) else null)
            ok, why = E.identifiable(p.name, val, iv[nm], kind=p.kind, span_s=span, fs=self.fs, stroke=stroke,
                                     null_value=null, unit=p.unit)
            if not ok:
                reasons.append(why)
        return (not reasons), "; ".join(reasons), iv

    def _shape_error(self, nominal: Fit, sigma):
        """M0, the nominal with its own parameters refitted on the fitted rows: the mpi's weights and
        polynomial (Gauss-Newton on the projection) and, where the lead blocks are second orders, their
        natural frequencies and dampings (``shape.refit_dynamics``; adopted only when the held-out test
        accepts them over M0 without them).  Judged against the untouched nominal on held-out data:
        ``nominal_shape_error``.  Returns (M0's state, the report entry).

        The whole shape free can overfit the fitted part (a record whose fitted part does not cover the
        held-out part's amplitudes: every weight is then extrapolated); a base worse on held-out data than
        the nominal would make any effect look good.  So the parametrisation that stays free in every model
        compared is the whole shape only if its M0 is not worse on the held-out rows than the three-factor
        M0 (gain, hysteresis width, cubic coefficient), else the three factors (``parametrisation``)."""
        # independent fits (in two processes when jobs > 1): the shape, and the three factors, refitted with
        # the dynamics as they are; the dynamics refitted (``shape.refit_dynamics``) and, once that is done,
        # the shape and the factors refitted on them, beside the rest.  Each returns parameters and a fit
        # (no state: a state is rebuilt here, from the same parameters, for the one kept)
        has_shape = isinstance(self.theta0, Shape)
        dyn_possible = self.chain.mpi is not None and self.heldout_rec is None
        kinds = ["shape"] + (["factors"] if has_shape else [])

        def refit_m0(kind):
            theta0 = self.theta0
            if kind == "factors":
                self.theta0 = (1.0, 1.0, 1.0)
            try:
                st_ = self.fit_m0()
            finally:
                self.theta0 = theta0
            return st_.theta, st_.base_fit()

        def item(i):
            if i < len(kinds):
                return refit_m0(kinds[i])
            k = self._npre
            return refit_dynamics(self.model, self.fs, self._ext[0], np.concatenate([np.zeros(k), self.d]),
                                  slice(self.fit_idx.start + k, self.fit_idx.stop + k),
                                  window=min(20000, self.opts.slow_fit_samples))

        def on_dynamics(arg):
            kind, rd = arg
            old = (self.chain, self._Hcache)
            try:
                self.chain, self._Hcache = Chain(rd[0], self.fs), {}
                return refit_m0(kind)
            except (ValueError, KeyError):
                return None
            finally:
                self.chain, self._Hcache = old

        def want(done):
            rd = done.get(len(kinds))
            return [(kind, (kind, rd)) for kind in kinds] if rd is not None else []

        res, on_d = fork_map_follow(item, len(kinds) + dyn_possible, on_dynamics, want, self.opts.jobs)
        base = dict(zip(kinds, res))
        rd = res[len(kinds)] if dyn_possible else None
        dyn_res = None
        if rd is not None:
            dyn_res = (rd, None if any(on_d[k] is None for k in kinds) else {k: on_d[k] for k in kinds})
        param = "shape"
        if "factors" in base and base["factors"][1].rmse_ho < base["shape"][1].rmse_ho:
            param = "factors"
            self.theta0 = (1.0, 1.0, 1.0)
        theta_m0, m0 = base[param]
        dyn_out = {"adopted": False}
        original = (self.model, self.chain, self._Hcache)
        refit_ho = None
        if dyn_res is not None:
            (model_d, dyn), fits_d = dyn_res
            m0_d = fits_d[param][1] if fits_d is not None else None
            dd = E.decide(m0.e_ho, m0_d.e_ho, sigma, self.opts.alpha, **TEST) if m0_d is not None else None
            if dd is not None and dd.accepted and m0_d.rss_fit < m0.rss_fit:
                self.model, self.chain, self._Hcache = model_d, Chain(model_d, self.fs), {}
                theta_m0, m0 = fits_d[param]
                dyn_out = {"adopted": True, "decision": dd.text(), "blocks": dyn}
            else:
                dyn_out = {"adopted": False, "blocks": dyn,
                           "decision": dd.text() if dd is not None else "refused: the refitted dynamics do not run"}
        st = self.state(theta_m0, [])
        m0 = st.base_fit()
        if m0.rmse_ho > nominal.rmse_ho:
            # nothing refitted carries over to the held-out rows: the nominal's parameters (and dynamics) stay
            # as they are in every model compared
            if dyn_out.get("adopted"):
                self.model, self.chain, self._Hcache = original
                dyn_out = {**dyn_out, "adopted": False, "decision": "not adopted: the refitted nominal is worse on the "
                           "held-out data than the nominal as it is"}
            self.free = False
            self.theta0 = (1.0, 1.0, 1.0) if self.chain.mpi is not None else self.theta0
            refit_ho = m0.rmse_ho
            st = self.state(self.theta0, [])
            m0, param = st.base_fit(), "fixed"
        dec = E.decide(nominal.e_ho, m0.e_ho, sigma, self.opts.alpha, **TEST)
        det = bool(dec.accepted and m0.rss_fit < nominal.rss_fit)
        out = {"detected": det, "decision": dec.text(), "t_statistic": dec.test.statistic, "p_value": dec.test.p_value,
               "fit_rmse_before": rms(nominal.e_fit), "fit_rmse_after": rms(m0.e_fit),
               "heldout_rmse_before": nominal.rmse_ho, "heldout_rmse_after": m0.rmse_ho,
               "parametrisation": param, "dynamics": dyn_out, **self._shape_summary(m0.theta),
               **({"refit_heldout_rmse_um": refit_ho} if refit_ho is not None else {})}
        return st, out

    def _shape_summary(self, th) -> dict:
        """A refitted shape against the nominal's: every weight's ratio, the polynomial, and the equivalent
        (gain, hysteresis width, cubic) factors of the nominal parametrisation w = g [w_0, s w_(r>0)],
        c_3' = s_3 c_3 / g^2 (least squares over the weights)."""
        if not isinstance(self.shape0, Shape):
            return {}
        if not isinstance(th, Shape):
            return {"equivalent_factors": {"gain": float(th[0]), "hysteresis_width": float(th[1]), "cubic": float(th[2])}}
        w0, w = np.asarray(self.shape0.weights), np.asarray(th.weights)
        r = np.asarray(self.chain.mpi.thresholds)
        z = r == 0
        g = float(np.dot(w[z], w0[z]) / np.dot(w0[z], w0[z])) if np.any(z) and np.dot(w0[z], w0[z]) > 0 else \
            float(np.dot(w, w0) / np.dot(w0, w0))
        nz = ~z
        sw = float(np.dot(w[nz], w0[nz]) / (g * np.dot(w0[nz], w0[nz]))) if np.any(nz) and np.dot(w0[nz], w0[nz]) > 0 and g else 1.0
        p0, p1 = dict(self.shape0.poly), dict(th.poly)
        s3 = float(p1[3] * g * g / p0[3]) if 3 in p0 and p0[3] != 0 else 1.0
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(w0 != 0, w / np.where(w0 == 0, 1.0, w0), np.nan)
        return {"equivalent_factors": {"gain": g, "hysteresis_width": sw, "cubic": s3},
                "weights_ratio": [float(round(v, 4)) for v in ratio],
                "poly_before": {int(k): float(v) for k, v in p0.items()}, "poly_after": {int(k): float(v) for k, v in p1.items()}}

    def _junction_rows(self, last, first):
        """The junction between the record and a held-out file (never compared): straight from the
        record's last output row to the file's first (scalars, or rows of J: one column each)."""
        return np.linspace(last, first, self.junction + 2)[1:-1]

    def _steady_mean(self) -> bool:
        """Does the input's mean stay put after the start?  (Then creep and drift look alike.)  The mean over
        each tenth of the record after the first, within 5 % of the input's span."""
        u = self.u[self.k0:]
        span = float(np.ptp(u))
        if span <= 0 or len(u) < 20:
            return True
        m = np.array([c.mean() for c in np.array_split(u, 10)[1:]])
        return bool(np.ptp(m) <= 0.05 * span)

    def _parameter_error(self, current: Fit, accepted, nominal: Fit, sigma) -> dict:
        o = self.opts
        if accepted:
            # the accepted effects refitted (jointly) with the nominal factors fixed at 1
            vs = [f.variant for f, _ in accepted]
            vals = [v for f, _ in accepted for v in f.values]
            fst = self.state(self.theta0, [], free_theta=False)
            fixed = self.fit_variant(fst, vs[0] if len(vs) == 1 else _joint(vs), vals)
        else:
            fixed = self.state(self.theta0, [], free_theta=False).base_fit()
        big = current
        n_eff = S.effective_n(big.e_fit)
        F, p = S.nested_f_test(fixed.rss_fit, big.rss_fit, 3, n_eff, 4 + big.k)
        daic, dbic = S.info_criteria(fixed.rss_fit, big.rss_fit, 3, n_eff)
        dec = E.decide(fixed.e_ho, big.e_ho, sigma, o.alpha, **TEST)
        summ = self._shape_summary(big.theta)
        fac = summ.get("equivalent_factors", {"gain": 1.0, "hysteresis_width": 1.0, "cubic": 1.0})
        th = (fac["gain"], fac["hysteresis_width"], fac["cubic"])
        plausible = 0.71 <= th[0] <= 1.29 and 0.51 <= th[1] <= 1.49     # a gain or width error, not another model
        det = bool(p < o.alpha and dbic < 0 and dec.accepted and plausible)
        out = {"detected": det, "f_statistic": F, "fit_p_value": p, "delta_aic": daic, "delta_bic": dbic,
               "heldout_t": dec.test.statistic, "heldout_p": dec.test.p_value, "decision": dec.text(),
               "plausible": plausible,
               "heldout_rmse_before": fixed.rmse_ho, "heldout_rmse_after": big.rmse_ho,
               "parameters": {"gain_factor": {"value": th[0], "unit": "-"},
                              "hysteresis_width_factor": {"value": th[1], "unit": "-"},
                              "cubic_factor": {"value": th[2], "unit": "-"}},
               **{k: v for k, v in summ.items() if k != "equivalent_factors"},
               "_fixed_fit": fixed if accepted else None}
        return out

    def lag_member_difference(self, d_sim, tau: float) -> float:
        """RMS [µm] over the compared rows of the difference between two members of the lag family with the
        same first-order lag tau acting on the model's motion: a delay tau against a first-order filter of
        time constant tau (e^(-i w tau) - 1 / (1 + i w tau) = (w tau)^2 / 2 + O((w tau)^3): the part no
        refit of the lag can take up), computed in the frequency domain."""
        d = np.asarray(d_sim, dtype=float)[self.k0:self.n]
        if d.size < 4:
            return 0.0
        D = np.fft.rfft(d - d.mean())
        w = 2 * math.pi * np.fft.rfftfreq(d.size, 1.0 / self.fs)
        return rms(np.fft.irfft(D * (np.exp(-1j * w * tau) - 1.0 / (1.0 + 1j * w * tau)), n=d.size))

    def _lag_groups(self, findings, nominal: Fit, sigma) -> None:
        """A finding ambiguous only with lag-family members gets ``lag_group``: its lag tau, the frequency
        1/(2 pi tau) near which the members differ, and whether this record could separate them: the
        members agree to first order in omega tau (-tau dd/dt); their difference on this record's motion
        (``lag_member_difference``) must reach half the noise floor, the rule by which two predictions
        count as the same (``evidence.MIN_NOISE_RATIO``)."""
        for f in findings:
            grp = {f["effect"], *f["ambiguous_with"]}
            if len(grp) < 2 or not grp <= LAG_FAMILY:
                continue
            tau = lag_of(f)
            if not tau or not math.isfinite(tau) or tau <= 0:
                continue
            diff = self.lag_member_difference(nominal.d_sim, tau)
            f["lag_group"] = {"lag_s": tau, "separating_frequency_hz": 1.0 / (2 * math.pi * tau),
                              "member_difference_um": diff, "noise_floor_um": sigma,
                              "separable": bool(diff >= E.MIN_NOISE_RATIO * sigma)}

    def _finding(self, fit: Fit, x: dict, final: Fit) -> dict:
        f = {"effect": x["effect"], "parameters": x["parameters"],
             "evidence": {k: x[k] for k in ("heldout_t", "heldout_p", "p_holm", "heldout_test", "materiality",
                                             "structured_fraction_removed", "f_statistic", "fit_p_value", "delta_aic",
                                             "delta_bic", "n_eff", "k", "decision")},
             "separating_excitation": x.get("separating_excitation", ""), "ambiguity_test": x.get("ambiguity_test", {}),
             "heldout_rmse_before": x["heldout_rmse_before"], "heldout_rmse_after": x["heldout_rmse_after"],
             "fit_rmse_before": x["fit_rmse_before"], "fit_rmse_after": x["fit_rmse_after"],
             "ambiguous_with": x.get("ambiguous_with", []), "round": x.get("round", 1), "variant": x["variant"]}
        # the effect's parameters as they are in the final model (the last refit)
        spec = next((e for e in final.effects if e["type"] == x["effect"]), None)
        if spec is not None:
            f["block"] = dict(spec)
        f["summary"] = describe(x["effect"], f.get("block", {}), self)
        return f

    def _unexplained(self, final: Fit, nominal: Fit, sigma) -> dict:
        e = final.e_ho
        # mean squares (the structured part is ms - sigma^2); their roots below are the RMSE of metrics.rms
        ms = float(np.mean(e**2))
        ms0 = float(np.mean(nominal.e_ho**2))
        struct = max(0.0, ms - sigma**2)
        struct0 = max(0.0, ms0 - sigma**2)
        q, p = S.ljung_box(e, 20) if len(e) > 40 else (0.0, 1.0)
        # each finding was tested against the model before it (with the nominal parameters refitted); the
        # augmented model as a whole must also beat the untouched nominal on held-out data, or the fitted
        # and the held-out data disagree (other operating conditions) and the report says so
        worse = bool(final is not nominal and ms > ms0 * (1 + 1e-6))      # not a rounding difference
        return {"heldout_rmse_um": math.sqrt(ms), "heldout_rmse_nominal_um": math.sqrt(ms0), "noise_floor_um": sigma,
                "structured_rms_um": math.sqrt(struct),
                "structured_fraction_of_nominal": (struct / struct0) if struct0 > 0 else 0.0,
                "ljung_box_p": p, "white": bool(p >= self.opts.alpha),
                "augmented_worse_than_nominal_on_heldout": worse}


def _drift_variants(effect: str, choices, defaults: dict, limits: dict, why: str, ok_bounds) -> list:
    """The variants of a drift-like effect: each a subset of its parameters free (the others at
    ``defaults``); plausible while every amplitude stays below 99 % of its ``limits`` entry and every time
    constant off its search bounds."""
    out = []
    for label, ps in choices:
        parts = [p.name for p in ps]

        def build(v, parts=parts):
            return {"type": effect, **{k: float(x) for k, x in {**defaults, **dict(zip(parts, v))}.items()}}

        def plausible(v, parts=parts, ps=ps):
            return (all(abs(x) < 0.99 * limits.get(n, math.inf) for x, n in zip(v, parts))
                    and all(ok_bounds(p, x) for p, x in zip(ps, v) if p.kind == "time_constant"), why)

        out.append(Variant(effect, ps, build, plausible, label=label))
    return out


def _flat(theta) -> tuple:
    return tuple(theta.weights) + tuple(c for _, c in theta.poly) if isinstance(theta, Shape) else tuple(theta)


def _params(f: Fit, intervals=None) -> dict:
    """The fitted parameters with their units and, where known, 95 % intervals (from the fit they were decided on)."""
    out = {}
    for p, v in zip(f.variant.params, f.values):
        out[p.name] = {"value": float(v), "unit": p.unit}
        if intervals and p.name in intervals:
            iv = intervals[p.name]
            out[p.name]["ci95"] = [float(iv.lo), float(iv.hi)]
    for k, v in f.variant.fixed.items():
        if k.startswith("_") or k == "input_max_rate_v_per_s":
            continue
        out[k] = {"value": v, "unit": {"order": "-", "time_constants_s": "s", "knee_um": "µm"}.get(k, ""), "fixed": True}
    return out


def _as_list(spec):
    return list(spec) if isinstance(spec, list) else [spec]


def _joint(variants) -> "Variant":
    """One variant made of several (their parameters concatenated), for a joint refit."""
    params = [p for v in variants for p in v.params]

    def build(vals):
        out, k = [], 0
        for v in variants:
            out.append(v.build(vals[k:k + v.k]))
            k += v.k
        return out

    return Variant("+".join(v.effect for v in variants), params, build, None, fixed={"_parts": list(variants)},
                   slow=any(v.slow for v in variants))


def _merge_findings(findings: list, steady: bool) -> list:
    """The findings as reported, in the order accepted.

    - Under an input whose mean never changes, creep and drift cannot be told apart (``_steady_mean``):
      when both were accepted (in different rounds), the later one is not a finding of its own but part of
      the earlier one's (``also``: the model keeps both blocks; the earlier finding is ambiguous with it).
    - An ambiguity with an effect of another family (slow: creep, drift, gain drift; lag: delay, filters,
      rate-dependent hysteresis) that was itself accepted later is not an alternative any more but an
      addition: it is dropped from ``ambiguous_with`` (an ambiguity within a family stays)."""
    out = []
    for f in findings:
        host = next((g for g in out if steady and {f["effect"], g["effect"]} == set(CREEP_OR_DRIFT)), None)
        if host is not None:
            host.setdefault("also", []).append(
                {k: f[k] for k in ("effect", "summary", "parameters", "variant", "round", "heldout_rmse_before",
                                   "heldout_rmse_after", "evidence", "block") if k in f})
            if f["effect"] not in host["ambiguous_with"]:
                host["ambiguous_with"] = host["ambiguous_with"] + [f["effect"]]
            continue
        out.append(f)
    names = {f["effect"] for f in out}

    def family(e):
        return "slow" if e in SLOW_EFFECTS else ("lag" if e in LAG_FAMILY else e)

    for f in out:
        f["ambiguous_with"] = [a for a in f["ambiguous_with"]
                               if not (a in names and family(a) != family(f["effect"]))]
    return out


def _best_variant(xs: list, alpha: float) -> dict:
    """An effect's candidate among its variants' evidence: of those whose parameters are plausible and
    determined, the lowest-BIC one that the held-out test (unadjusted) and materiality support, else the
    lowest-BIC one; else its best fit (which then carries the reason it is refused).  Ties: the first."""
    best = None
    for x in xs:
        held = x["heldout_p"] < alpha and x["material"]
        key = (not (x["plausible"] and x["identifiable"]), not held, x["delta_bic"])
        if best is None or key < best[0]:
            best = (key, x)
    return best[1]


def _public(x: dict) -> dict:
    return {k: v for k, v in x.items() if not k.startswith("_")}


def diagnose(record, model: dict, opts: Options | None = None, heldout=None):
    """Run the whole diagnosis; returns (report dict, augmented model dict, Diagnosis object).

    ``heldout``: a second recording held out whole (the first is then fitted whole)."""
    dg = Diagnosis(record, model, opts, heldout)
    rep = dg.run()
    return rep, dg.augmented, dg
