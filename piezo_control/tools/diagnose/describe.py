"""One sentence per effect, in the words of a control engineer, with the fitted numbers."""
from __future__ import annotations

import math


def _creep_pct(spec, t):
    return 100 * sum(g * (1 - math.exp(-t / tau)) for g, tau in zip(spec["gains"], spec["time_constants_s"]))


def _record_s(dg):
    """The simulated span [s] the effects' clocks run over (the record, and a held-out file if appended)."""
    if dg is None:
        return None
    n = getattr(dg, "n", None)
    if n is None and getattr(dg, "u", None) is not None:
        n = len(dg.u)
    return n / dg.fs if n else None


def describe(effect: str, spec: dict, dg=None) -> str:
    s = spec
    try:
        if effect == "creep":
            T = 10.0
            pct = _creep_pct(s, T)
            short = _creep_pct(s, 0.1)
            return (f"The simulation leaves out creep: after each step the stage keeps moving by {pct:.2g} % of the step "
                    f"over the next {T:g} s ({short:.2g} % within 0.1 s; time constants "
                    f"{', '.join(f'{t:.3g}' for t in s['time_constants_s'])} s).")
        if effect == "time_delay":
            n = s["delay_s"] * (dg.fs if dg else 0)
            return (f"The simulation leaves out a delay: the measured displacement lags the model by "
                    f"{s['delay_s'] * 1e6:.3g} µs ({n:.2f} samples) at every frequency (latency of the DAC/DSP or the sensor read-out).")
        if effect == "sensor_lowpass":
            return (f"The simulation leaves out the sensor's filter: the reading is low-pass filtered at "
                    f"{s['cutoff_hz']:.4g} Hz (Butterworth, order {s.get('order', 1)}); fast motion is seen smaller and late.")
        if effect == "amplifier_dynamics":
            return (f"The simulation leaves out amplifier dynamics: the voltage on the stack follows the command through "
                    f"a second-order low-pass at {s['natural_freq_hz']:.4g} Hz (damping {s['damping']:.2f}), "
                    "i.e. the amplifier's bandwidth into the stack capacitance.")
        if effect == "thermal_drift":
            a, b = float(s.get("slope_um_per_s", 0.0)), float(s.get("warmup_um", 0.0))
            parts = [f"by {a * 1e3:.3g} nm/s"] if a or not b else []
            if b:          # the linear variant has no warm-up: it is not printed as one of 0 nm
                parts.append(f"a warm-up of {b * 1e3:.3g} nm with a {float(s.get('warmup_time_constant_s', 0.0)):.3g} s "
                             "time constant")
            return f"The simulation leaves out thermal drift: the reading drifts {' plus '.join(parts)}, whatever the input does."
        if effect == "rate_dependent_hysteresis":
            return (f"The simulation leaves out rate-dependent hysteresis: the loop widens with speed, by "
                    f"{s['weight'] * s['rate_coeff_s'] * 1e3:.3g} µm per mm/s of motion (weight {s['weight']:.2f}, "
                    f"rate coefficient {s['rate_coeff_s'] * 1e6:.3g} µs; seed 001 Eq. 14).")
        if effect == "asymmetric_saturation":
            return (f"The simulation leaves out soft travel limits that differ up and down: the stage stiffens towards "
                    f"{s['upper_um']:.4g} µm at the top and {s['lower_um']:.4g} µm at the bottom (knee {s['knee_um']:.2g} µm).")
        if effect == "hysteresis":
            w, r = [float(x) for x in s["weights"]], [float(x) for x in s["thresholds_um"]]
            return (f"The simulation leaves out hysteresis: the displacement lags each reversal of the motion, a loop "
                    f"{2 * sum(a * b for a, b in zip(w, r)) * 1e3:.3g} nm wide on a large excursion (play operators of thresholds "
                    f"{', '.join(f'{x:.3g}' for x in r)} µm, weights {', '.join(f'{x:.3g}' for x in w)}); the nominal "
                    "has no hysteresis of its own.")
        if effect == "electrostriction":
            x = dg.arrays["d"].max() - dg.arrays["d"].min() if dg is not None else 10.0
            return (f"The simulation leaves out electrostriction, a displacement quadratic in the voltage: "
                    f"c = {s['coeff_per_um']:.3g} /µm, {abs(s['coeff_per_um']) * x * x * 1e3:.3g} nm "
                    f"({100 * abs(s['coeff_per_um']) * x:.2g} %) at the top of the {x:.3g} µm stroke.")
        if effect == "resonance":
            peak = s["gain"] / (2 * s["damping"])
            return (f"The simulation leaves out a mechanical resonance at {s['freq_hz']:.4g} Hz (damping {s['damping']:.3g}, "
                    f"{100 * s['gain']:.2g} % of the motion through the mode, peak x{peak:.3g}): the stage rings after fast moves.")
        if effect == "slew_rate_limit":
            r = s["max_rate_v_per_s"]
            return (f"The simulation leaves out the amplifier's slew-rate limit: the stack voltage cannot change faster than "
                    f"{r:.4g} V/s (current limit / stack capacitance; e.g. {r * 1e-6 * 1e3:.3g} mA into 1 µF), so fast "
                    "commands arrive late and rounded.")
        if effect == "gain_drift":
            a, b = float(s.get("rate_per_s", 0.0)), float(s.get("step", 0.0))
            tau = float(s.get("time_constant_s", 1.0))
            parts = [f"linear {100 * a:+.2g} %/s"] if a else []
            if b:
                parts.append(f"first-order {100 * b:+.2g} % with a {tau:.3g} s time constant")
            if not parts:          # no block (or a null one): the generic sentence below
                raise KeyError("rate_per_s")
            detail = f" ({', '.join(parts)})"
            T = _record_s(dg)
            if T is None:
                return (f"The simulation leaves out a drifting gain: the stroke per volt changes over time{detail}, "
                        "so the error grows with the displacement.")
            pct = 100 * (a * T + (b * -math.expm1(-T / tau) if b else 0.0))
            return (f"The simulation leaves out a drifting gain: the stroke per volt changes by {pct:+.2g} % over the "
                    f"{T:.3g} s record{detail} as the stack warms, so the error grows with the displacement.")
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        pass
    return f"The simulation leaves out {effect.replace('_', ' ')}."


#: effects that are, at the frequencies most records excite, one lag (-tau dd/dt to first order)
LAG_FAMILY = frozenset({"time_delay", "sensor_lowpass", "amplifier_dynamics", "rate_dependent_hysteresis"})


def lag_of(f: dict):
    """The first-order lag [s] of a lag-type finding (delay; 1/(2π fc) per order-1 section; 2ζ/ωn; w β)."""
    p = {k: v["value"] for k, v in f["parameters"].items()}
    e = f["effect"]
    try:
        if e == "time_delay":
            return float(p["delay_s"])
        if e == "sensor_lowpass":
            n = int(p.get("order", 1))
            # Butterworth of order n: the low-frequency lag (group delay at DC) is 1/(wc sin(pi/2n))
            return 1.0 / (2 * math.pi * float(p["cutoff_hz"]) * math.sin(math.pi / (2 * n)))
        if e == "amplifier_dynamics":
            return 2 * float(p["damping"]) / (2 * math.pi * float(p["natural_freq_hz"]))
        if e == "rate_dependent_hysteresis":
            return float(p["weight"]) * float(p["rate_coeff_s"])
    except (KeyError, ValueError, ZeroDivisionError):
        return None
