"""Feed-forward inverses (desired displacement [µm] -> command [V]), one class per hysteresis model.

``mpi``: seed 000's direct-inverse modified Prandtl–Ishlinskii model (Eqs. 3–6 with the Table 2 form,
d -> W; ``piezo_control.core.models.prandtl_ishlinskii``).  The inverse returns the input of the
hysteresis block; the command is that divided by the DC gain of the linear blocks before the hysteresis
(G_VA G_PEA in seed 000, Eqs. 8–9, whose dynamics the lead handles: Eq. 22 ``u_ff = sat(H_PI(y_dp))``
written for our W), and its input is the desired displacement divided by the DC gain of any linear
block after the hysteresis (1 in seed 000; a Hammerstein stage's G(0) otherwise).

``dbpnn``: seed 001's rate-dependent inverse, the DBPNN of Eq. 5 on (p, RAIO g(p, Δp)) (Eq. 3;
``piezo_control.core.models.rate_dependent``); ``mrpi``: seed 001's MRPI inverse (Eqs. 12–14 as read
there).  Both map the displacement to the hysteresis block's input as ``mpi`` does (identified on
W = g_before u), and count Δp at the rate they were identified at (``sample_rate_hz`` in their
section; ``fs``, the rate they run at, converts).

``mpi_one_sided``: seed 004's direct inverse, the one-sided modified PI of Eqs. 1–4 with a full
fifth-order polynomial (``piezo_control.core.models.one_sided_pi``), displacement -> the hysteresis
block's input like ``mpi``, in the model's units (its ``y_scale``/``v_scale``).

``bouc_wen``: seed 003's compensator, the exact inverse of the identified forward Bouc–Wen (Eq. 1, section
keys ``d``, ``a``, ``b``, ``c`` of the forward model; ``piezo_control.core.models.bouc_wen.InverseBoucWen``)
in the place of Eq. 4, whose printed parameters do not invert the printed forward model (that module's
note); displacement -> the hysteresis block's input like ``mpi``.  Placed after the controller
(``combine: series``, Eq. 5) or as the feed-forward (seed 003's "compensator only").

``none``: no feed-forward (u_ff = 0): ``combine: feedback_only`` or an inverse placed after the
controller (``combine: series``).

Every class is built as ``cls(spec, g_before, g_after, fs=None)``; ``fs`` is the rate ``step`` is
called at (the rate-independent ones ignore it).  ``build_inverse`` is the one place that builds them;
it passes ``fs`` only to a class whose constructor takes it (a plugin written before seed 001 works on).

A model file's ``inverse:`` section names its class by ``type:`` (default ``mpi``); each class checks
its own section (``check(spec)`` raises ValueError with the reason).
"""
from __future__ import annotations

import inspect
import math

import numpy as np

from ..models.bouc_wen import BoucWenParams, InverseBoucWen
from ..models.preisach_lssvm import load_sidecar
from ..models.prandtl_ishlinskii import MPIParams, ModifiedPI
from ..models.one_sided_pi import OneSidedMPI, OneSidedMPIParams
from ..models.rate_dependent import DBPNN, DBPNNParams, MRPI, MRPIParams
from .base import INVERSES, Inverse


def _dc_gains(g_before: float, g_after: float) -> tuple[float, float]:
    for name, g in (("gain of the linear blocks before the hysteresis", g_before),
                    ("gain of the linear blocks after the hysteresis", g_after)):
        if not math.isfinite(g) or g <= 0:
            raise ValueError(f"the DC {name} must be positive (got {g})")
    return float(g_before), float(g_after)


def _fields(spec, cls, required):
    """The section's keys as the dataclass's fields: a mapping, every required key, no unknown one."""
    if not isinstance(spec, dict):
        raise ValueError(f"expected a mapping with {', '.join(required)}")
    known = set(cls.__dataclass_fields__)
    unknown = sorted(set(spec) - known)
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(sorted(known))})")
    missing = [k for k in required if k not in spec]
    if missing:
        raise ValueError(f"missing {', '.join(missing)}")
    return dict(spec)


class _ScaledInverse(Inverse):
    """u = model(y / g_after) / g_before: ``model`` maps the displacement the hysteresis block must give to
    that block's input (``self.model``: reset(), step())."""

    def reset(self):
        self.model.reset()

    def step(self, y: float) -> float:
        if self.g_after != 1.0:
            y = y / self.g_after
        return self.model.step(y) / self.g_before


class _GroupedBatch:
    """Rows grouped by identical parameters; each group runs its model's own (B,) ``step`` from a fresh
    state (``model_cls(params)``, as a fresh core's)."""

    def __init__(self, rows, model_cls):
        groups = {}
        for i, r in enumerate(rows):
            key = (repr(r.params.to_dict()), r.g_before, r.g_after)
            groups.setdefault(key, (r, []))[1].append(i)
        self.B = len(rows)
        self.models = [(model_cls(r.params), np.asarray(idx), r.g_before, r.g_after) for r, idx in groups.values()]

    def step(self, y):
        out = np.empty(self.B)
        for m, idx, gb, ga in self.models:
            x = y[idx]
            if ga != 1.0:
                x = x / ga
            out[idx] = m.step(x) / gb
        return out


@INVERSES.register("mpi")
class MPIInverse(_ScaledInverse):
    """u = H^-1_MPI(y / g_after) / g_before (seed 000 Eqs. 3–6, Table 2 direct inverse)."""

    def __init__(self, spec: dict, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
        self.params = self.check(spec)
        self.g_before, self.g_after = _dc_gains(g_before, g_after)
        self.model = ModifiedPI(self.params)

    @staticmethod
    def check(spec: dict) -> MPIParams:
        if not isinstance(spec, dict):
            raise ValueError("expected a mapping with thresholds, weights, poly")
        try:
            return MPIParams(list(spec["thresholds"]), list(spec["weights"]),
                             dict(spec.get("poly", {1: 1.0}))).validate()
        except KeyError as exc:
            raise ValueError(f"missing {exc.args[0]}") from None
        except TypeError as exc:
            raise ValueError(str(exc)) from None

    @classmethod
    def batch(cls, rows):
        return _GroupedBatch(rows, ModifiedPI)


class _RateDependentInverse(_ScaledInverse):
    """u = model(y / g_after) / g_before for a seed-001 model (``model_cls`` on ``params_cls``)."""

    params_cls = model_cls = None
    required: tuple = ()

    def __init__(self, spec: dict, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
        self.params = self.check(spec)
        self.g_before, self.g_after = _dc_gains(g_before, g_after)
        self.model = self.model_cls(self.params, fs)

    @classmethod
    def check(cls, spec: dict):
        try:
            return cls.params_cls(**_fields(spec, cls.params_cls, cls.required)).validate()
        except TypeError as exc:
            raise ValueError(str(exc)) from None


@INVERSES.register("dbpnn")
class DBPNNInverse(_RateDependentInverse):
    """u = DBPNN(y / g_after, RAIO g) / g_before (seed 001 Eqs. 3 and 5); rows run one by one in a batch
    (each RAIO keeps its own extremum stack)."""

    params_cls, model_cls = DBPNNParams, DBPNN
    required = ("hidden", "weights")


@INVERSES.register("mrpi")
class MRPIInverse(_RateDependentInverse):
    """u = MRPI(y / g_after) / g_before (seed 001 Eqs. 12–14 as read in models/rate_dependent.py)."""

    params_cls, model_cls = MRPIParams, MRPI
    required = ("b", "q", "alpha", "beta", "thresholds")


@INVERSES.register("mpi_one_sided")
class OneSidedMPIInverse(_ScaledInverse):
    """u = MPI_one_sided(y / g_after) / g_before (seed 004 Eqs. 1–4); a batch runs the model's (B,) path
    per group of identical parameters."""

    required = ("weights", "beta")

    def __init__(self, spec: dict, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
        self.params = self.check(spec)
        self.g_before, self.g_after = _dc_gains(g_before, g_after)
        self.model = OneSidedMPI(self.params)

    @classmethod
    def check(cls, spec: dict) -> OneSidedMPIParams:
        try:
            return OneSidedMPIParams(**_fields(spec, OneSidedMPIParams, cls.required)).validate()
        except TypeError as exc:
            raise ValueError(str(exc)) from None

    @classmethod
    def batch(cls, rows):
        return _GroupedBatch(rows, OneSidedMPI)


@INVERSES.register("bouc_wen")
class BoucWenInverse(_ScaledInverse):
    """u = BW^-1(y / g_after) / g_before: the exact inverse of seed 003's Eq. 1 (the forward model's d, a, b,
    c); rows of a batch run one by one (Newton per sample)."""

    required = ("d", "a", "b", "c")

    def __init__(self, spec: dict, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
        self.params = self.check(spec)
        self.g_before, self.g_after = _dc_gains(g_before, g_after)
        self.model = InverseBoucWen(self.params)

    @classmethod
    def check(cls, spec: dict) -> BoucWenParams:
        try:
            prm = BoucWenParams(**_fields(spec, BoucWenParams, cls.required)).validate()
            InverseBoucWen(prm)                     # validates, and checks that the inverse is unique
            return prm
        except TypeError as exc:
            raise ValueError(str(exc)) from None


@INVERSES.register("preisach_lssvm")
class PreisachLSSVMInverse(Inverse):
    """Seed 002's inverse: the modified Preisach model (stop operators + LS-SVM, Eqs. 6–19) trained with
    input and output swapped (§4.1), so it maps the desired displacement to the command directly; its
    arrays are in a sidecar ``.npz`` the section names (``sidecar``, resolved next to the model file) and
    checksums (``sha256``).  Trained on the stage's own records, it holds the DC gains already: g_before
    and g_after are not applied."""

    required = ("sidecar", "sha256")

    def __init__(self, spec: dict, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
        self.model = self.check(spec, fs)

    @classmethod
    def check(cls, spec: dict, fs: float | None = None):
        if not isinstance(spec, dict):
            raise ValueError("expected a mapping with sidecar and sha256")
        unknown = sorted(set(spec) - set(cls.required))
        if unknown:
            raise ValueError(f"unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(cls.required)})")
        missing = [k for k in cls.required if k not in spec]
        if missing:
            raise ValueError(f"missing {', '.join(missing)}")
        return load_sidecar(spec["sidecar"], spec["sha256"], fs)       # the rate is a derivative: run at fs

    def reset(self):
        self.model.reset()

    def step(self, y: float) -> float:
        return self.model.step(y)


@INVERSES.register("none")
class NoInverse(Inverse):
    """u_ff = 0."""

    def __init__(self, spec: dict | None = None, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
        pass

    @staticmethod
    def check(spec) -> None:
        return None

    def step(self, y: float) -> float:
        return 0.0

    @classmethod
    def batch(cls, rows):
        return _Zero(len(rows))


class _Zero:
    def __init__(self, B):
        self.B = B

    def step(self, y):
        return np.zeros(self.B)


def build_inverse(inv_type: str, spec, g_before: float = 1.0, g_after: float = 1.0, fs: float | None = None):
    """The registered inverse ``inv_type`` built from its model-file section (see the module's note)."""
    cls = INVERSES.get(inv_type)
    kw = {"g_before": g_before, "g_after": g_after}
    params = inspect.signature(cls).parameters
    if "fs" in params or any(p.kind is p.VAR_KEYWORD for p in params.values()):
        kw["fs"] = fs
    return cls(spec, **kw)

