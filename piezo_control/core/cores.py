"""Build the numerical core of each node from its parameters (the same for the ROS node and the engine)."""
from __future__ import annotations

from piezo_control.core.feedback import FeedbackController, PIDGains, UKFSettings, VoltageLimits
from piezo_control.core.feedforward import PhaseHysteresisCompensator
from piezo_control.core.modelfile import ModelFileError, find_block, limits_of, load_model
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.trajectories import trajectory_from_params


def make_trajectory(p: dict):
    return trajectory_from_params(p, p["sample_rate_hz"])


def make_feedforward(p: dict) -> PhaseHysteresisCompensator:
    model = load_model(p["model"])
    ff = PhaseHysteresisCompensator.from_model(model, p["sample_rate_hz"], lead=p["lead"],
                                               include_zoh=p["lead_include_zoh"])
    ff.set_trajectory(p["trajectory_shape"], p["trajectory_frequency"])
    return ff


def gains_of(p: dict) -> PIDGains:
    return PIDGains(p["kp"], p["ki"], p["kd"])


def ukf_of(p: dict) -> UKFSettings:
    return UKFSettings(sigma=p["ukf_sigma"], vartheta=p["ukf_vartheta"], kappa=p["ukf_kappa"], q=p["ukf_q"],
                       r=p["ukf_r"], p0=p["ukf_p0"], ki_min=p["ki_min"], ki_max=p["ki_max"])


def feedback_limits(p: dict) -> tuple[VoltageLimits, dict]:
    """Voltage limits from the model file (amplifier input range, PEA range / amplifier gain)."""
    model = load_model(p["model"])
    lim = limits_of(model)
    amp = find_block(model, "amplifier")
    if amp is None:
        raise ModelFileError(f"{model['_path']}: no amplifier block to refer the PEA limits to the input")
    gain = SecondOrder.from_dict(amp).gain
    return VoltageLimits(tuple(lim["amplifier_input_v"]), tuple(lim["pea_v"]), gain), lim


def make_feedback(p: dict) -> FeedbackController:
    """The limits are the model file's, narrowed by the node's limit parameters (never widened)."""
    limits, lim = feedback_limits(p)
    for key, name in (("amplifier_input_v", "amplifier_input_limits_v"), ("pea_v", "pea_voltage_limits_v")):
        given = p.get(name)
        if given is None:
            continue
        lo, hi = float(given[0]), float(given[1])
        if len(given) != 2 or not lo < hi:
            raise ValueError(f"{name} must be [min, max] with min < max")
        if lo < lim[key][0] or hi > lim[key][1]:
            raise ValueError(f"{name} {list(given)} is wider than the model file's {lim[key]}")
        setattr(limits, key, (lo, hi))
    return FeedbackController(p["sample_rate_hz"], p["mode"], gains_of(p), ukf_of(p), limits)
