"""Build the numerical core of each node from its parameters (the same for the ROS node and the engine),
and apply run-time parameter changes to it from the spec table (params.py ``runtime``/``setter``).

``apply_runtime(node, core, p, changes)`` is the one place a change reaches a core: the ROS nodes call
it with ``dry_run=True`` in their on-set callback (validation, nothing changes) and again in the
post-set callback; the offline engine's ``GraphCores.set_param`` calls it too.
"""
from __future__ import annotations

import math

import numpy as np

from piezo_control.core.feedback import (FeedbackController, LEGACY_MODES, VoltageLimits,
                                         law_of, measurement_filter_alpha, mode_name)
from piezo_control.core.feedforward import Feedforward
from piezo_control.core.laws.inverses import build_inverse
from piezo_control.core.laws.adaptive_control import DEFAULTS as MRC_DEFAULTS
from piezo_control.core.laws.controllers import gains_from
from piezo_control.core.modelfile import DEFAULT_UNITS, ModelFileError, cascade_tf, load_spec, resolve_config_path
from piezo_control.core.params import spec_map
from piezo_control.core.trajectories import trajectory_from_params


def make_trajectory(p: dict):
    """The trajectory generator; with ``model`` set, bounded by the model file's ``output_range`` (the
    stage's reach) in its output unit."""
    if not p.get("model"):
        return trajectory_from_params(p, p["sample_rate_hz"])
    spec = load_spec(p["model"])
    return trajectory_from_params(p, p["sample_rate_hz"], bounds=spec.output_range, unit=spec.units["output"],
                                  bounds_source=f"output_range of {spec.path}")


def make_feedforward(p: dict) -> Feedforward:
    spec = load_spec(p["model"])
    try:
        ff = Feedforward.from_model(spec, p["sample_rate_hz"], prefilter=p.get("prefilter", "lead"),
                                    inverse=p.get("inverse") or None, lead=p["lead"],
                                    include_zoh=p["lead_include_zoh"], prefilter_options=adaptive_options(p))
    except ValueError as exc:
        raise ModelFileError(str(exc)) from None
    ff.set_trajectory(p["trajectory_shape"], p["trajectory_frequency"])
    return ff


def adaptive_options(p: dict) -> dict:
    """The fxnlms prefilter's options from the feedforward's ``adaptive_*`` parameters (params.py)."""
    get = lambda k: p.get(k, spec_map("feedforward")[k].default)   # noqa: E731
    lim = [float(x) for x in get("adaptive_output_limits")]
    if len(lim) != 2 or (lim[0] != lim[1] and not lim[0] < lim[1]):
        raise ModelFileError(f"adaptive_output_limits must be [lo, hi] with lo < hi, or [0, 0] for the model's "
                             f"output_range (got {lim})")
    rms = float(get("adaptive_divergence_rms"))
    return {"taps": int(get("adaptive_taps")), "path_taps": int(get("adaptive_path_taps")),
            "mu_c": float(get("adaptive_mu_c")), "mu_m": float(get("adaptive_mu_m")),
            "regularisation": float(get("adaptive_regularisation")), "weight_max": float(get("adaptive_weight_max")),
            "output_limits": None if lim[0] == lim[1] else lim, "divergence_rms": rms if rms > 0 else math.inf,
            "divergence_window": int(get("adaptive_divergence_window"))}


def resolve_law(p: dict) -> tuple[str, str]:
    """(combine, controller) from the feedback parameters: ``mode`` where set (a controller or combine
    other than the defaults must then agree with it), else ``controller`` and ``combine``."""
    specs = spec_map("feedback")
    d_ctl, d_comb = specs["controller"].default, specs["combine"].default
    mode, ctl, comb = p.get("mode", ""), p.get("controller", d_ctl), p.get("combine", d_comb)
    if mode:
        comb_m, ctl_m = LEGACY_MODES[mode]
        if (ctl != d_ctl and ctl != ctl_m) or (comb != d_comb and comb != comb_m):
            raise ValueError(f"mode {mode} is combine {comb_m} + controller {ctl_m}, but controller/combine say "
                             f"{ctl or ctl_m}/{comb or comb_m}: set mode or controller/combine, not both")
        return comb_m, ctl_m
    return law_of(controller=ctl, combine=comb)


def _limits_of(spec) -> tuple[VoltageLimits, dict]:
    lim = spec.limits
    return VoltageLimits(tuple(lim["amplifier_input_v"]), tuple(lim["pea_v"]), spec.amplifier_gain), lim


def feedback_limits(p: dict) -> tuple[VoltageLimits, dict]:
    """Voltage limits from the model file: the amplifier input range and the PEA range over the
    amplifier's gain, or ``limits: input_v`` for a model without an amplifier block."""
    return _limits_of(load_spec(p["model"]))


#: the feedback's limit parameters and the model file's ``limits`` entries they narrow
LIMIT_PARAMS = {"amplifier_input_limits_v": "amplifier_input_v", "pea_voltage_limits_v": "pea_v"}


def model_limit_defaults(model) -> dict:
    """The limit parameters' defaults from a model file: its limits, as the feedback node declares them."""
    _, lim = feedback_limits({"model": model})
    return {name: [float(v) for v in lim[key]] for name, key in LIMIT_PARAMS.items()}


#: the adaptive controllers' parameters (core/laws/adaptive_control.py), passed to the law as given
MRC_PARAMS = tuple(k for k in MRC_DEFAULTS if k != "mrc_reference_damping")


def reference_model_of(spec, damping: float = 0.0) -> tuple[list, list]:
    """(num, den) of the adaptive controllers' reference model G_m from the model file: its linear dynamics
    after the hysteresis (seed 003's G_0); with ``damping`` > 0 a second order of the same natural frequency
    (the same high-frequency gain, so that Eq. 10's unit gain on y_r still matches) and that damping."""
    num, den = cascade_tf(spec.after_systems)
    if damping > 0:
        den = np.trim_zeros(den, "f")
        if den.size != 3:
            raise ModelFileError(f"{spec.path}: mrc_reference_damping needs second-order dynamics after the "
                                 f"hysteresis (they are of order {den.size - 1})")
        wn = math.sqrt(den[2] / den[0])
        num, den = np.array([wn * wn]), np.array([1.0, 2.0 * damping * wn, wn * wn])
    return [float(v) for v in num], [float(v) for v in den]


def make_feedback(p: dict) -> FeedbackController:
    """The limits are the model file's, narrowed by the node's limit parameters (never widened)."""
    spec = load_spec(p["model"])
    limits, lim = _limits_of(spec)
    for name, key in LIMIT_PARAMS.items():
        given = p.get(name)
        if given is None:
            continue
        lo, hi = float(given[0]), float(given[1])
        if len(given) != 2 or not lo < hi:
            raise ValueError(f"{name} must be [min, max] with min < max")
        if lo < lim[key][0] or hi > lim[key][1]:
            raise ValueError(f"{name} {list(given)} is wider than the model file's {lim[key]}")
        setattr(limits, key, (lo, hi))
    combine, controller = resolve_law(p)
    inverse = None
    if spec.inverse is not None:
        # the inverse the model file gives, for combine: series (now or after a run-time switch)
        inverse = build_inverse(spec.inverse_type, spec.inverse, spec.gain_before_hysteresis,
                                spec.gain_after_hysteresis, fs=p["sample_rate_hz"])
    elif combine == "series":
        raise ModelFileError(f"{spec.path}: combine: series needs an 'inverse' section in the model file")
    params = {k: p[k] for k in ("kp", "ki", "kd", "ukf_sigma", "ukf_vartheta", "ukf_kappa", "ukf_q", "ukf_r",
                                "ukf_p0", "ki_min", "ki_max", "measurement_filter_alpha", "controller_file")
              + MRC_PARAMS if k in p}
    if spec.after_systems:
        params["reference_model"] = reference_model_of(spec, p.get("mrc_reference_damping", 0.0))
    if params.get("controller_file"):
        # a path as given, or a bare name in the package's config/ (as model files are found)
        params["controller_file"] = str(resolve_config_path(params["controller_file"]))
    return FeedbackController(p["sample_rate_hz"], controller=controller, combine=combine, params=params,
                              limits=limits, inverse=inverse)


#: the nodes whose ``model`` parameter names a model file, and so the units of the topics they write
MODEL_NODES = ("feedforward", "feedback", "plant", "trajectory", "recorder")


def graph_units(params: dict) -> tuple[dict, str]:
    """(units, model file) of a graph: the feed-forward model's ``units`` (the nominal model every node
    works in).  Every other node's model file must name the same units: a kV/mm stage behind a V/µm
    compensator is refused with the reason.  Model files that do not load are left to the node that
    loads them to report."""
    seen = {}
    for node in MODEL_NODES:
        model = params.get(node, {}).get("model") or ""
        if not model:
            continue
        try:
            seen[node] = (load_spec(model).units, model)
        except (ModelFileError, ValueError, OSError):
            continue
    ref = seen.get("feedforward") or next(iter(seen.values()), (DEFAULT_UNITS, ""))
    for node, (units, model) in seen.items():
        if units != ref[0]:
            raise ValueError(f"{node}.model {model} is in {units['input']} -> {units['output']}, but "
                             f"feedforward.model {ref[1]} is in {ref[0]['input']} -> {ref[0]['output']}: the "
                             f"graph's topics carry one set of units")
    return dict(ref[0]), ref[1]


def check_graph(params: dict) -> None:
    """Cross-node checks of a whole graph's parameters (launcher, engine); ValueError with the reason."""
    fb, ff = params.get("feedback", {}), params.get("feedforward", {})
    combine, _ = resolve_law(fb)
    if combine == "series" and (ff.get("inverse") or "") != "none":
        raise ValueError("feedback.combine: series puts the model's inverse after the controller: set "
                         "feedforward.inverse: none (a feed-forward inverse as well would apply it twice)")
    graph_units(params)


# --- run-time changes ---------------------------------------------------------------------------------
def _set_law(core, p, changes, dry):
    if "mode" in changes and ({"controller", "combine"} & set(changes)):
        raise ValueError("set mode or controller/combine, not both at once")
    if "mode" in changes and not changes["mode"]:
        return {}                         # unset: controller and combine say (nothing changes)
    if "mode" in changes:
        combine, controller = LEGACY_MODES[changes["mode"]]
    else:
        combine, controller = law_of(controller=p.get("controller") or core.controller_name,
                                     combine=p.get("combine") or core.combine)
    if combine == "series" and core.series_inverse is None:
        raise ValueError("combine: series needs an 'inverse' section in the model file")
    if dry and controller != core.controller_name:
        core.check_controller(controller)          # refused now, with the reason (set_law checks when applying)
    if not dry:
        core.set_law(combine, controller)
    # the parameters mirror what now runs: mode is seed 000's name of the law, or unset
    name = mode_name(combine, controller)
    return {"mode": name if name in LEGACY_MODES else "", "controller": controller, "combine": combine}


def _set_params(core, p, changes, dry):
    gains_from(p)
    measurement_filter_alpha(p)
    if not dry:
        core.set_params({k: p[k] for k in ("kp", "ki", "kd", "measurement_filter_alpha") if k in p})
    return {}


def _update(core, p, changes, dry):
    (core.check_update if dry else core.update)(**changes)
    return {}


def _set_lead(core, p, changes, dry):
    if not dry:
        core.set_lead(p["lead"])
    return {}


def _set_include_zoh(core, p, changes, dry):
    if not dry:
        core.set_include_zoh(p["lead_include_zoh"])
    return {}


def _set_trajectory(core, p, changes, dry):
    if not dry:
        core.set_trajectory(p["trajectory_shape"], p["trajectory_frequency"])
    return {}


def _node(core, p, changes, dry):
    return {}                             # read by the node itself from its parameters (plant: max_samples)


SETTERS = {"node": _node, "set_law": _set_law, "set_params": _set_params, "update": _update, "set_lead": _set_lead,
           "set_include_zoh": _set_include_zoh, "set_trajectory": _set_trajectory}


def apply_runtime(node: str, core, p: dict, changes: dict, dry_run: bool = False) -> dict:
    """Validate (``dry_run``) or apply checked run-time ``changes`` to ``core``; ``p`` are the node's
    current parameters.  Returns the parameters to record afterwards (changes plus what they imply,
    e.g. ``mode`` sets ``controller`` and ``combine``).  ValueError with the reason; on a dry run, or
    when a check fails, nothing changes."""
    specs = spec_map(node)
    bad = sorted(n for n in changes if not specs[n].runtime)
    if bad:
        raise ValueError(f"{', '.join(bad)} cannot change at run time")
    new = dict(p, **changes)
    implied = {}
    for setter in dict.fromkeys(specs[n].setter for n in changes):     # each setter once, in table order
        mine = {n: v for n, v in changes.items() if specs[n].setter == setter}
        implied.update(SETTERS[setter](core, new, mine, dry_run))
    implied.update(changes)
    return implied
