"""Controllers synthesised offline and loaded from a controller file: ``hinf_2dof``, seed 002's
two-degree-of-freedom H∞ controller (§4.2) as a discrete state-space filter u = K [y_d; y].

The controller file (``piezo-controller/1``, written by ``piezo-synthesize hinf``; the feedback's
``controller_file`` parameter names it)::

    format: piezo-controller/1
    type: hinf_2dof
    sample_rate_hz: 20000.0        # the rate it was discretised at: must be the loop's
    discretisation: tustin
    A: [[...]]   B: [[..., ...]]   C: [[...]]   D: [[..., ...]]     # x+ = A x + B [y_d; y], u = C x + D [y_d; y]

It is refused at load, with one line saying why, when it is not a mapping of that format and type, when a
matrix is missing, not finite or of the wrong dimension (n x n, n x 2, 1 x n, 1 x 2), when its rate is
not the loop's, or when A is not stable (a spectral radius >= 1: an unstable controller file is never
run).  The sign is the paper's: u = K1 y_d + K2 y with K2 the feedback part (S_o = (1 - G K2)^-1).

Limits and anti-windup: the feedback clamps u to the voltage limits (always); while u is clamped and the
error pushes further, the sample's state update is undone (``unwind``: the controller's state does not
integrate a command the stage did not get), as the PID's conditional integration does.  NaN inputs are
held by the feedback before they reach the law; a non-finite output resets it.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from .base import CONTROLLERS, Controller, SignalsPerRowBatch

FORMAT = "piezo-controller/1"


class ControllerFileError(ValueError):
    """A controller file that cannot be run (one line: the file and the reason)."""


def _matrix(doc: dict, name: str, where: str) -> np.ndarray:
    if name not in doc:
        raise ControllerFileError(f"{where}: missing {name}")
    try:
        m = np.atleast_2d(np.asarray(doc[name], dtype=float))
    except (TypeError, ValueError):
        raise ControllerFileError(f"{where}: {name} must be a matrix of numbers") from None
    if m.ndim != 2 or not np.all(np.isfinite(m)):
        raise ControllerFileError(f"{where}: {name} must be a finite matrix")
    return m


def load_controller_file(path, fs: float) -> dict:
    """The checked discrete controller of a ``piezo-controller/1`` file for a loop at ``fs`` Hz."""
    where = str(path)
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ControllerFileError(f"{where}: cannot read ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise ControllerFileError(f"{where}: not YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ControllerFileError(f"{where}: not a {FORMAT} file")
    if doc.get("type") != "hinf_2dof":
        raise ControllerFileError(f"{where}: type {doc.get('type')!r} is not hinf_2dof")
    rate = doc.get("sample_rate_hz")
    if not isinstance(rate, (int, float)) or isinstance(rate, bool) or not math.isfinite(rate):
        raise ControllerFileError(f"{where}: sample_rate_hz must be a number")
    if abs(float(rate) - float(fs)) > 1e-9 * float(fs):
        raise ControllerFileError(f"{where}: discretised at {float(rate):g} Hz, but the loop runs at {float(fs):g} Hz")
    A, B, C, D = (_matrix(doc, k, where) for k in ("A", "B", "C", "D"))
    n = A.shape[0]
    if A.shape != (n, n) or B.shape != (n, 2) or C.shape != (1, n) or D.shape != (1, 2):
        raise ControllerFileError(f"{where}: dimensions A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}; a "
                                  f"2-input (y_d, y), 1-output controller of order n needs n x n, n x 2, 1 x n, 1 x 2")
    rho = float(np.max(np.abs(np.linalg.eigvals(A)))) if n else 0.0
    if not rho < 1.0:
        raise ControllerFileError(f"{where}: the controller is not stable (spectral radius of A {rho:.6g} >= 1)")
    return {"A": A, "B": B, "C": C[0], "D": D[0], "fs": float(rate), "order": n, "path": where,
            "gamma": doc.get("gamma")}


@CONTROLLERS.register("hinf_2dof")
class HInf2DOF(Controller):
    """u = K [y_d; y]: the discrete state-space filter of a ``piezo-controller/1`` file (seed 002 Eq. 22's
    u_h = K1 y_d + K2 y)."""

    type_name = "hinf_2dof"
    code = 3
    needs_signals = True
    integrating = True

    def __init__(self, p: dict, fs: float):
        path = p.get("controller_file") or ""
        if not path:
            raise ValueError("hinf_2dof needs controller_file (a piezo-controller/1 file: piezo-synthesize hinf)")
        self.k = load_controller_file(path, fs)
        self.A, self.B, self.C, self.D = self.k["A"], self.k["B"], self.k["C"], self.k["D"]
        self.reset()

    def reset(self):
        self.x = np.zeros(self.A.shape[0])
        self._prev = None

    @property
    def ki(self) -> float:
        """What /piezo/integral_gain shows for this law (it has no integral gain): the file's γ, or 0."""
        g = self.k.get("gamma")
        return float(g) if isinstance(g, (int, float)) and math.isfinite(g) else 0.0

    def step(self, e: float) -> float:
        raise ValueError("hinf_2dof needs the reference and the measurement, not only the error")

    def step_signals(self, y_r: float, y: float) -> float:
        w = np.array([y_r, y])
        u = float(self.C @ self.x + self.D @ w)
        self._prev = self.x
        self.x = self.A @ self.x + self.B @ w
        return u

    def unwind(self, e: float) -> None:
        if self._prev is not None:
            self.x = self._prev
            self._prev = None

    @classmethod
    def batch(cls, rows):
        return SignalsPerRowBatch(rows)


__all__ = ["FORMAT", "ControllerFileError", "HInf2DOF", "load_controller_file"]
