"""The plant-model file: one YAML format for the simulated stage, the controller's nominal model,
what ``piezo-identify`` writes and what ``piezo-diagnose`` augments.

```yaml
format: piezo-model/1
name: seed000-stage
sample_rate_hz: 25000
blocks:                      # u [V] -> d [µm], in signal order
  - {type: amplifier, num: [2.0078e14], den: [1, 1.2899e8, 1.3445e13]}    # seed 000 Eq. 8
  - {type: pea_dynamics, num: [5.7042e14], den: [1, 2.9345e8, 5.8060e14]} # Eq. 9
  - {type: mpi, thresholds: [...], weights: [...], poly: {1: ..., 3: ...}}  # Eqs. 3-6
  - {type: sensor, noise_std_um: 0.004, lowpass_hz: 10000, order: 2}
inverse: {type: mpi, thresholds: [...], weights: [...], poly: {...}}        # Table 2 form, d -> W
limits: {amplifier_input_v: [0, 10], pea_v: [0, 150]}   # without an amplifier block: {input_v: [lo, hi]}
units: {input: V, output: um}   # optional; the default (seed 004's stage: kV and mm)
output_range: [0, 17.4]         # optional: the displacement the stage reaches, in the output unit
seed: 1
provenance: "how these numbers were obtained"
```
Second-order blocks take either ``num``/``den`` (the paper's polynomial form) or
``gain``/``natural_freq_hz`` (or ``natural_freq_rad_s``)/``damping``.

The ``inverse:`` section names its class by ``type:`` (default ``mpi``; core/laws/inverses.py), which
checks the rest of the section.  The amplifier block is optional: the command limits are the
amplifier's input range and the PEA range over its gain, or ``limits: input_v`` without one.
``parse_model`` gives the typed view (``ModelSpec``) the controller side uses: it reads the linear
blocks' parameters, it never builds simulator blocks.

``units`` names what the numbers are: the command (``input``, and the ``limits`` ``*_v`` ranges) and the
displacement (``output``).  The topics stay std_msgs/Float64 in these units; the bag's metadata names
them (``custom_data: piezo.units``) and ``piezo-analyze`` prints them.  ``output_range`` is the stage's
reach: it bounds the trajectory (``trajectory.model``) and what an adaptive prefilter may ask of the
inverse.

Loading never half-succeeds: any problem raises ``ModelFileError`` with one line naming the file and
the field.  Block-specific checks live with the blocks (piezo_control.core.blocks); this module checks the
frame and the parts the controller needs.
"""
from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np
import yaml

# libyaml's loader where installed (same YAML 1.1 rules as yaml.SafeLoader, ~10x faster)
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

from dataclasses import dataclass, field

from piezo_control.core.blocks import BLOCK_TYPES, build_block
from piezo_control.core.laws import INVERSES
from piezo_control.core.laws.inverses import MPIInverse
from piezo_control.core.models import linear as _linear
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.models.prandtl_ishlinskii import MPIParams

FORMAT = "piezo-model/1"
DEFAULT_UNITS = {"input": "V", "output": "um"}
#: micrometres per unit of the length units a model's output may be in (angles have none)
LENGTH_UM = {"nm": 1e-3, "um": 1.0, "mm": 1e3, "m": 1e6}


def unit_label(unit: str) -> str:
    """A unit as people write it (``um`` -> ``µm``)."""
    return "µm" if unit == "um" else unit


def metrics_unit(output: str) -> str:
    """The unit of the ``*_um`` metrics for a model output: µm for any length (converted with
    ``LENGTH_UM``), the output's own unit otherwise (an angle)."""
    return "um" if output in LENGTH_UM else output

#: units a model file may name (the command's, the displacement's)
KNOWN_UNITS = {"input": ("mV", "V", "kV"), "output": ("nm", "um", "mm", "m", "mrad", "urad", "rad")}


class ModelFileError(ValueError):
    """A model or config file that cannot be used; the message is one line for the user."""


def package_share() -> Path:
    """share/piezo_control on a ROS install, else the source tree (editable install / checkout).

    The lookup ament_index_python's get_package_share_directory does (the first prefix in
    AMENT_PREFIX_PATH holding the package's marker), written out so that core/ needs no ROS package."""
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        if (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / "piezo_control").is_file():
            return Path(prefix) / "share" / "piezo_control"
    return Path(__file__).resolve().parents[2]


def resolve_config_path(name: str | os.PathLike) -> Path:
    """A path as given, or a bare name found in the package's config/ directory."""
    p = Path(name)
    if p.exists():
        return p
    for cand in (package_share() / "config" / p.name, package_share() / "config" / f"{p.name}.yaml"):
        if cand.exists():
            return cand
    raise ModelFileError(f"{name}: no such file (looked here and in {package_share() / 'config'})")


def load_yaml(path: str | os.PathLike) -> dict:
    p = resolve_config_path(path)
    try:
        with open(p) as f:
            data = yaml.load(f, Loader=_YAML_LOADER)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise ModelFileError(f"{p}:{where} is not valid YAML ({getattr(exc, 'problem', exc)})") from None
    except OSError as exc:
        raise ModelFileError(f"{p}: cannot read ({exc.strerror})") from None
    if not isinstance(data, dict):
        raise ModelFileError(f"{p}: expected a mapping at the top level")
    return data


_MODEL_CACHE: dict = {}


def load_model(path: str | os.PathLike, simulate: bool = True) -> dict:
    """Load and check a model file; returns a fresh dict (the caller may change it) with ``_path`` set.

    ``simulate=False`` (the controller side, ``load_spec``): every block's type is checked and the
    linear blocks are parsed, but no simulator block is built; the plant, the diagnosis and the
    identification load with ``simulate=True`` (each block checked by building it with its class).
    Files are parsed and checked once per (path, mtime, size, simulate): building one graph reads the
    same model three times (feed-forward, feedback, plant) and a results grid builds dozens of graphs.
    """
    p = resolve_config_path(path)
    try:
        st = p.stat()
        key = (str(p.resolve()), st.st_mtime_ns, st.st_size, bool(simulate))
    except OSError as exc:
        raise ModelFileError(f"{p}: cannot read ({exc.strerror})") from None
    if key not in _MODEL_CACHE:
        m = load_yaml(p)
        _resolve_block_sidecars(m, p)
        check_model(m, str(p), simulate=simulate)
        m["_path"] = str(p)
        _MODEL_CACHE[key] = m
    m = copy.deepcopy(_MODEL_CACHE[key])
    m["_path"] = str(p)
    return m


def check_model(m: dict, where: str = "model", simulate: bool = True) -> None:
    """One-line ModelFileError for anything wrong; ``simulate=False`` builds no simulator block (see
    ``load_model``)."""
    fmt = m.get("format", FORMAT)
    if fmt != FORMAT:
        raise ModelFileError(f"{where}: unknown format '{fmt}' (expected {FORMAT})")
    if "mimo" in m:
        raise ModelFileError(f"{where}: a MIMO model ({m['mimo']}); the single-axis plant cannot run it, "
                             f"piezo-sim predict MODEL --mimo U.npy Y.npy does")
    fs = m.get("sample_rate_hz", 25000)
    if not isinstance(fs, (int, float)) or not math.isfinite(fs) or fs <= 0:
        raise ModelFileError(f"{where}: sample_rate_hz must be a positive number")
    blocks = m.get("blocks")
    if not isinstance(blocks, list) or not blocks:
        raise ModelFileError(f"{where}: 'blocks' must be a non-empty list")
    for i, b in enumerate(blocks):
        if not isinstance(b, dict) or "type" not in b:
            raise ModelFileError(f"{where}: block {i} has no 'type'")
        if b["type"] not in BLOCK_TYPES:
            raise ModelFileError(f"{where}: block {i}: unknown type '{b['type']}' (known: {', '.join(sorted(BLOCK_TYPES))})")
        try:
            if simulate:
                build_block(b, float(fs), seed=0)
            elif b["type"] in LINEAR_TYPES:
                linear_system(b)
        except (ValueError, TypeError, KeyError) as exc:
            raise ModelFileError(f"{where}: block {i} ({b['type']}): {exc}") from None
    if "inverse" in m:
        inv = m["inverse"]
        if not isinstance(inv, dict):
            raise ModelFileError(f"{where}: inverse: expected a mapping (type: ..., and its parameters)")
        t = inv.get("type", "mpi")
        try:
            INVERSES.get(t).check(_inverse_params(m, where))
        except (ValueError, TypeError, KeyError) as exc:
            raise ModelFileError(f"{where}: inverse ({t}): {exc}") from None
    units = m.get("units", DEFAULT_UNITS)
    if not isinstance(units, dict) or set(units) - set(KNOWN_UNITS):
        raise ModelFileError(f"{where}: units must be a mapping with input and/or output (e.g. {{input: kV, output: mm}})")
    for k, v in units.items():
        if v not in KNOWN_UNITS[k]:
            raise ModelFileError(f"{where}: units.{k} must be one of {', '.join(KNOWN_UNITS[k])} (got {v!r})")
    if "output_range" in m:
        v = m["output_range"]
        if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) and math.isfinite(x)
                                                                     for x in v) and v[0] < v[1]):
            raise ModelFileError(f"{where}: output_range must be [min, max] with min < max")
    lim = m.get("limits", {})
    if not isinstance(lim, dict):
        raise ModelFileError(f"{where}: limits must be a mapping")
    for key in ("amplifier_input_v", "pea_v", "input_v"):
        if key in lim:
            v = lim[key]
            if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and v[0] < v[1]):
                raise ModelFileError(f"{where}: limits.{key} must be [min, max] with min < max")


def _mpi(d: dict) -> MPIParams:
    return MPIInverse.check({k: v for k, v in d.items() if k != "type"} if isinstance(d, dict) else d)


def find_block(m: dict, type_: str) -> dict | None:
    for b in m.get("blocks", []):
        if b.get("type") == type_:
            return b
    return None


def compensator_parts(m: dict):
    """(G_VA, G_PEA, inverse MPI) for the feed-forward compensator; G_PEA = 1 if absent."""
    where = m.get("_path", "model")
    amp = find_block(m, "amplifier")
    if amp is None:
        raise ModelFileError(f"{where}: the compensator needs an 'amplifier' block (G_VA, Eq. 8)")
    pea = find_block(m, "pea_dynamics")
    if "inverse" not in m:
        raise ModelFileError(f"{where}: no 'inverse' section (direct-inverse MPI, seed 000 Table 2); "
                             "identify one with piezo-identify")
    try:
        g_va = SecondOrder.from_dict(amp)
        g_pea = SecondOrder.from_dict(pea) if pea else SecondOrder(1.0, 1e12, 1.0)
        inv = _mpi(m["inverse"])
    except (ValueError, TypeError, KeyError) as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    return g_va, g_pea, inv


def limits_of(m: dict) -> dict:
    """The command limits: ``amplifier_input_v`` and ``pea_v`` (seed 000's defaults 0–10 V, 0–150 V with
    an amplifier block); without one, ``input_v`` (or ``amplifier_input_v``) must be given."""
    lim = dict(m.get("limits", {}))
    if find_block(m, "amplifier") is None and "amplifier_input_v" not in lim:
        if "input_v" not in lim:
            raise ModelFileError(f"{m.get('_path', 'model')}: no amplifier block and no limits.input_v: the "
                                 "command range must be given")
        lim["amplifier_input_v"] = list(lim["input_v"])
        lim.setdefault("pea_v", [-math.inf, math.inf])
    lim.setdefault("amplifier_input_v", [0.0, 10.0])
    lim.setdefault("pea_v", [0.0, 150.0])
    return lim


LINEAR_TYPES = ("amplifier", "pea_dynamics", "linear")


def _resolve_block_sidecars(m: dict, path: Path) -> None:
    """A block's relative ``sidecar`` (seed 002's forward Preisach arrays) found next to the model file: the
    resolved path is kept as ``_sidecar`` (not written back by ``dump_model``)."""
    for b in m.get("blocks") or []:
        if isinstance(b, dict) and isinstance(b.get("sidecar"), str):
            sc = b["sidecar"]
            b["_sidecar"] = sc if os.path.isabs(sc) else str(Path(path).parent / sc)


def _inverse_params(m: dict, path: str | None = None) -> dict:
    """The inverse section's parameters (without ``type``), a relative ``sidecar`` path resolved next to the
    model file (``_path``, or ``path`` while it is being checked; seed 002's LS-SVM arrays)."""
    out = {k: v for k, v in m["inverse"].items() if k != "type"}
    sc = out.get("sidecar")
    base = m.get("_path") or path
    if isinstance(sc, str) and not os.path.isabs(sc) and base and base != "model":
        out["sidecar"] = str(Path(base).parent / sc)
    return out


def cascade_tf(systems) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of linear systems in series (each with ``num``/``den``): the products of their polynomials."""
    num, den = np.array([1.0]), np.array([1.0])
    for sysm in systems:
        num = np.polymul(num, np.asarray(sysm.num, dtype=float))
        den = np.polymul(den, np.asarray(sysm.den, dtype=float))
    return num, den


def linear_system(b: dict):
    """The continuous LTI system of a linear block spec (a SecondOrder where it is one)."""
    try:
        return SecondOrder.from_dict(b)
    except (ValueError, KeyError, TypeError):
        general = getattr(_linear, "LinearSystem", None)
        if general is None:
            raise
        return general.from_dict(b)


@dataclass(frozen=True)
class ModelSpec:
    """The parts of a model file the controller side uses, parsed once (``parse_model``).

    ``lead_systems``: the linear blocks before the first nonlinear block (G_VA, G_PEA in seed 000), whose
    phase the lead compensates; ``gain_before_hysteresis`` / ``gain_after_hysteresis``: the DC gains of
    the linear blocks before / after that block, by which the inverse's output / input are scaled;
    ``after_systems``: the linear blocks after it (a Hammerstein model's dynamics: seed 003's G_0, the
    adaptive controllers' reference model)."""

    path: str
    fs: float
    blocks: tuple
    inverse: dict | None
    inverse_type: str
    limits: dict
    lead_systems: tuple = ()
    gain_before_hysteresis: float = 1.0
    gain_after_hysteresis: float = 1.0
    amplifier_gain: float = 1.0
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    units: dict = field(default_factory=lambda: dict(DEFAULT_UNITS))
    output_range: tuple | None = None
    after_systems: tuple = ()

    @property
    def displacement_range(self) -> tuple:
        """(lo, hi) the stage's displacement spans (``output_range``), else (-inf, inf)."""
        return tuple(self.output_range) if self.output_range is not None else (-math.inf, math.inf)


def parse_model(m: dict) -> ModelSpec:
    """A checked model dict (``load_model``) as a ModelSpec; ModelFileError with one line otherwise."""
    where = m.get("_path", "model")
    blocks = list(m.get("blocks", []))
    try:
        first_nl = next((i for i, b in enumerate(blocks) if b.get("type") not in LINEAR_TYPES), len(blocks))
        before = [linear_system(b) for b in blocks[:first_nl] if b.get("type") in LINEAR_TYPES]
        after = [linear_system(b) for b in blocks[first_nl:] if b.get("type") in LINEAR_TYPES]
        amp = find_block(m, "amplifier")
        amp_gain = linear_system(amp).dc_gain() if amp is not None else 1.0
    except (ValueError, KeyError, TypeError) as exc:
        raise ModelFileError(f"{where}: {exc}") from None
    g_before = math.prod(g.dc_gain() for g in before)
    g_after = math.prod(g.dc_gain() for g in after)
    inv = m.get("inverse")
    inv_type = inv.get("type", "mpi") if isinstance(inv, dict) else "mpi"
    inv_params = None if inv is None else _inverse_params(m)
    units = dict(DEFAULT_UNITS, **(m.get("units") or {}))
    rng = m.get("output_range")
    return ModelSpec(str(where), float(m.get("sample_rate_hz", 25000)), tuple(blocks), inv_params, inv_type,
                     limits_of(m), tuple(before), g_before, g_after, amp_gain, m, units,
                     None if rng is None else (float(rng[0]), float(rng[1])), tuple(after))


def as_spec(model) -> ModelSpec:
    """A ModelSpec from a ModelSpec, a model dict or a path/preset name."""
    if isinstance(model, ModelSpec):
        return model
    if isinstance(model, dict):
        return parse_model(model)
    return load_spec(model)


_SPEC_CACHE: dict = {}


def load_spec(path) -> ModelSpec:
    """``parse_model(load_model(path))``, once per file version."""
    m = load_model(path, simulate=False)
    p = Path(m["_path"])
    st = p.stat()
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _SPEC_CACHE:
        _SPEC_CACHE[key] = parse_model(m)
    return _SPEC_CACHE[key]


def dump_model(m: dict, path: str | os.PathLike) -> None:
    """Write atomically (temp file + rename): a failed write leaves no half-written model."""
    p = Path(path)
    out = {k: v for k, v in m.items() if not k.startswith("_")}
    if isinstance(out.get("blocks"), list):
        out["blocks"] = [{k: v for k, v in b.items() if not str(k).startswith("_")} if isinstance(b, dict) else b
                         for b in out["blocks"]]
    tmp = p.with_name(p.name + ".tmp")
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(tmp, "w") as f:
            yaml.safe_dump(out, f, sort_keys=False, default_flow_style=None, width=120)
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()
