"""Every node parameter in one table: name, default, type, range, description, read-only flag, and
whether it may change at run time and which core setter applies it (``runtime``/``setter``: the nodes
validate a change in their on-set callback and apply it in the post-set callback through
``cores.apply_runtime``, and the offline engine's ``GraphCores.set_param`` dispatches from the same
table, so the two cannot diverge).

The ROS nodes build their ParameterDescriptors and their set-parameters validation from these specs;
the offline engine and the launcher validate config files with the same specs, so a value the node
would reject is rejected before anything starts, with the same reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from piezo_control.core.feedback import COMBINES, MODES
from piezo_control.core.laws import CONTROLLERS, INVERSES, PREFILTERS
from piezo_control.core.laws.adaptive_control import DEFAULTS as MRC_DEFAULTS
from piezo_control.core.trajectories import SHAPES


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    read_only: bool = False
    integer: bool = False
    lo_open: bool = False
    extra: str = field(default="", compare=False)
    runtime: bool = False          # may change while the graph runs
    setter: str = ""               # the core setter that applies it (cores.SETTERS)
    validate: Callable | None = field(default=None, compare=False)   # extra check: raises ValueError

    @property
    def kind(self) -> type:
        return type(self.default)

    def check(self, value):
        """Return the value coerced to the spec's type, or raise ValueError with the reason."""
        k = self.kind
        if k is bool:
            if not isinstance(value, bool):
                raise ValueError(f"{self.name} must be true or false")
            return value
        if k is str:
            if not isinstance(value, str):
                raise ValueError(f"{self.name} must be a string")
            if self.choices and value not in self.choices:
                shown = [c for c in self.choices if c]
                raise ValueError(f"{self.name}: unknown value '{value}' (one of {', '.join(shown)})")
            if self.validate is not None and value:
                try:
                    self.validate(value)
                except ValueError as exc:
                    raise ValueError(f"{self.name}: {exc}") from None
            return value
        if k in (int, float):
            if isinstance(value, str):
                # YAML 1.1 reads 1e-5 (no dot) as a string: accept numeric text for numeric parameters
                try:
                    value = float(value)
                except ValueError:
                    raise ValueError(f"{self.name} must be a number (got '{value}')") from None
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{self.name} must be a number")
            if k is int and int(value) != value:
                raise ValueError(f"{self.name} must be an integer")
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"{self.name} must be finite (got {value})")
            if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
                raise ValueError(f"{self.name} = {value} is below the allowed range "
                                 f"({'>' if self.lo_open else '>='} {self.lo:g}){self.extra}")
            if self.hi is not None and v > self.hi:
                raise ValueError(f"{self.name} = {value} is above the allowed range (<= {self.hi:g}){self.extra}")
            return int(v) if k is int else v
        if k is list:
            if not isinstance(value, (list, tuple)) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
                raise ValueError(f"{self.name} must be a list of numbers")
            return [float(x) for x in value]
        raise TypeError(k)


# Every signal of the graph (std_msgs/Float64, under /piezo/), in the order the engine and bags list them.
SIGNALS = ("reference", "reference_lead", "u_ff", "u", "u_fb", "error", "integral_gain", "mode",
           "displacement", "amplified_voltage")
#: which of the model file's units each signal is in (``units: {input, output}``; None: no unit)
SIGNAL_UNIT = {"reference": "output", "reference_lead": "output", "u_ff": "input", "u": "input", "u_fb": "input",
               "error": "output", "integral_gain": None, "mode": None, "displacement": "output",
               "amplified_voltage": "input"}
TOPICS = tuple(f"/piezo/{name}" for name in SIGNALS)


def _common():
    return [
        ParamSpec("sample_rate_hz", 25000.0, "Fixed sample rate of the loop (Hz); seed 000's rig runs at 25 kHz",
                  lo=100.0, hi=1.0e6, read_only=True),
        ParamSpec("clock", "sim", "sim: lock-step by sample number (deterministic); wall: fixed-rate wall timers",
                  choices=("sim", "wall"), read_only=True),
        ParamSpec("wall_rate_hz", 1000.0, "Timer rate in clock: wall (Hz)", lo=1.0, hi=25000.0, read_only=True),
    ]


TRAJECTORY = _common() + [
    ParamSpec("shape", "sine", "Trajectory shape", choices=SHAPES, runtime=True, setter="update"),
    ParamSpec("amplitude", 4.5, "Half the stroke (the model's output unit, µm by default); the trajectory spans "
              "[offset, offset + 2 amplitude], within the model's output_range when model is set", lo=0.0,
              runtime=True, setter="update"),
    ParamSpec("offset", 1.5, "Lowest point of the trajectory (the model's output unit)", runtime=True, setter="update"),
    ParamSpec("frequency", 100.0, "Frequency (Hz): fundamental (sine, triangle, multisine), chirp end, staircase level rate",
              lo=0.0, hi=12500.0, lo_open=True, extra=" (must be below the Nyquist frequency)", runtime=True, setter="update"),
    ParamSpec("steps", 5, "Staircase levels", lo=1, hi=1000, integer=True, runtime=True, setter="update"),
    ParamSpec("step_time_s", 1e-3, "Time of the step (s)", lo=0.0, hi=1e6, runtime=True, setter="update"),
    ParamSpec("chirp_start_hz", 1.0, "Chirp start frequency (Hz)", lo=0.0, hi=12500.0, lo_open=True, runtime=True, setter="update"),
    ParamSpec("chirp_duration_s", 1.0, "Chirp sweep duration (s)", lo=0.0, hi=1e6, lo_open=True, runtime=True, setter="update"),
    ParamSpec("harmonics", 5, "Multisine harmonics", lo=1, hi=1000, integer=True, runtime=True, setter="update"),
    ParamSpec("envelope_rate_per_s", 0.0, "exp_chirp: exponent of the amplitude (1/s; seed 001: -0.32)", lo=-100.0,
              hi=100.0, runtime=True, setter="update"),
    ParamSpec("offset_rate_per_s", 0.0, "exp_chirp: exponent of the offset (1/s; seed 001: 0.04)", lo=-100.0,
              hi=100.0, runtime=True, setter="update"),
    ParamSpec("second_amplitude", 0.0, "two_sine: half the stroke of the second sine (seed 004 Fig. 11: 0.2 mm)",
              lo=0.0, runtime=True, setter="update"),
    ParamSpec("second_harmonic", 3, "two_sine: the second sine's frequency over frequency (seed 004 Fig. 11: 3)",
              lo=2, hi=1000, integer=True, runtime=True, setter="update"),
    ParamSpec("model", "", "Model file whose output_range (the stage's reach) bounds the trajectory and whose units "
              "it is in; unset: no bound (piezo-launch sets it to feedforward.model)", read_only=True),
]

FEEDFORWARD = _common() + [
    ParamSpec("model", "model_seed000_nominal.yaml", "Compensator model file (G_VA, G_PEA, direct-inverse MPI)",
              read_only=True),
    ParamSpec("inverse", "", "Feed-forward inverse (registered: mpi, none, ...); unset: the model file's "
              "inverse type", validate=INVERSES.get, read_only=True),
    ParamSpec("prefilter", "lead", "Feed-forward prefilter (registered: lead, none, ...)", validate=PREFILTERS.get,
              read_only=True),
    ParamSpec("lead", True, "Lead compensation (Eqs. 10-13, 15) on or off", runtime=True, setter="set_lead"),
    ParamSpec("lead_include_zoh", True, "Add T/2 to the Eq. 11 shift for the DAC's zero-order hold", runtime=True, setter="set_include_zoh"),
    ParamSpec("trajectory_shape", "sine", "Shape being tracked (sets the lead method); follows /trajectory",
              choices=SHAPES, runtime=True, setter="set_trajectory"),
    ParamSpec("trajectory_frequency", 100.0, "Frequency being tracked (Hz), omega of Eq. 10; follows /trajectory",
              lo=0.0, hi=12500.0, lo_open=True, runtime=True, setter="set_trajectory"),
    ParamSpec("trajectory_node", "trajectory", "Node whose shape/frequency parameter events the lead follows"),
    # prefilter fxnlms (seed 004 Eqs. 6-10): read at start
    ParamSpec("adaptive_taps", 32, "fxnlms: order N of the FIR controller C(z)", lo=1, hi=4096, integer=True,
              read_only=True),
    ParamSpec("adaptive_path_taps", 32, "fxnlms: order N of the secondary-path estimate", lo=1, hi=4096,
              integer=True, read_only=True),
    ParamSpec("adaptive_mu_c", 0.004, "fxnlms: step size of C (Eq. 8; seed 004: 0.004; 0 freezes C)", lo=0.0,
              hi=0.999, read_only=True),
    ParamSpec("adaptive_mu_m", 0.004, "fxnlms: step size of the path estimate (Eq. 10; seed 004: 0.004)", lo=0.0,
              hi=0.999, read_only=True),
    ParamSpec("adaptive_regularisation", 1e-6, "fxnlms: p of the normalisation p + ||f||^2 (displacement^2)",
              lo=0.0, hi=1e6, lo_open=True, read_only=True),
    ParamSpec("adaptive_weight_max", 10.0, "fxnlms: bound on each weight of C", lo=0.0, hi=1e6, lo_open=True,
              read_only=True),
    ParamSpec("adaptive_output_limits", [0.0, 0.0], "fxnlms: [lo, hi] of the displacement C may ask of the inverse; "
              "[0, 0]: the model file's output_range", read_only=True),
    ParamSpec("adaptive_divergence_rms", 0.0, "fxnlms: freeze adaptation (C back to 1) when the rms tracking "
              "error exceeds this (displacement units); 0: off", lo=0.0, hi=1e9, read_only=True),
    ParamSpec("adaptive_divergence_window", 200, "fxnlms: the detector's averaging time (samples)", lo=1, hi=10**7,
              integer=True, read_only=True),
]

FEEDBACK = _common() + [
    ParamSpec("mode", "", "Seed 000's name for a law: FF = sum+none, FB = feedback_only+pid, FF+PID = sum+pid, "
              "FF+PID+UKF = sum+pid_ukf (the default controller and combine); setting it sets both; "
              "unset: controller and combine say", choices=("",) + MODES, runtime=True, setter="set_law"),
    ParamSpec("controller", "pid_ukf", "Feedback law (registered: none, pid, pid_ukf, ...)",
              validate=CONTROLLERS.get, runtime=True, setter="set_law"),
    ParamSpec("combine", "sum", "sum: u = u_ff + u_fb; feedback_only: u = u_fb; series: u = H^-1(u_fb), the model "
              "file's inverse after the controller", choices=COMBINES,
              runtime=True, setter="set_law"),
    ParamSpec("kp", 0.8, "Proportional gain (V/µm), seed 000 §4", lo=0.0, hi=100.0, runtime=True, setter="set_params"),
    ParamSpec("ki", 500.0, "Integral gain (V/(µm s)), seed 000 §4; the UKF's initial state", lo=0.0, hi=1e6, runtime=True, setter="set_params"),
    ParamSpec("kd", 0.0, "Derivative gain (V s/µm), zero in seed 000", lo=0.0, hi=1.0, runtime=True, setter="set_params"),
    ParamSpec("measurement_filter_alpha", 1.0, "Seed 001 Eq. 2: first-order filter of the measurement before the "
              "error, d_f = alpha d + (1 - alpha) d_f; 1: off", lo=0.0, hi=1.0, lo_open=True, runtime=True,
              setter="set_params"),
    ParamSpec("ukf_sigma", 1e-3, "UKF sigma (Eq. 17)", lo=1e-4, hi=1.0),
    ParamSpec("ukf_vartheta", 2.0, "UKF vartheta (Eq. 17)", lo=0.0, hi=10.0),
    ParamSpec("ukf_kappa", 2.0, "UKF kappa (kappa + n = 3)", lo=0.0, hi=10.0),
    ParamSpec("ukf_q", 1.0e-2, "UKF process noise variance of Ki per sample", lo=0.0, hi=1e12),
    ParamSpec("ukf_r", 1.0e-4, "UKF measurement noise variance R (V^2)", lo=0.0, hi=1e6, lo_open=True),
    ParamSpec("ukf_p0", 100.0, "UKF initial variance of Ki", lo=0.0, hi=1e12, lo_open=True),
    ParamSpec("ki_min", 100.0, "Lower bound of the tuned integral gain", lo=0.0, hi=1e6),
    ParamSpec("ki_max", 2000.0, "Upper bound of the tuned integral gain", lo=0.0, hi=1e6),
    ParamSpec("controller_file", "", "hinf_2dof: the piezo-controller/1 file (piezo-synthesize hinf) whose discrete "
              "state-space K [y_d; y] runs; checked at load (format, rate, dimensions, stability)", read_only=True),
    # hac / mrac (seed 003 Eqs. 8-24; core/laws/adaptive_control.py): read at start
    ParamSpec("mrc_filter_hz", MRC_DEFAULTS["mrc_filter_hz"], "hac/mrac: lambda of the auxiliary filters' Lambda(s) = (s + lambda)^2 (Hz; Eq. 8's "
              "A, B are not printed)", lo=0.1, hi=1e5, read_only=True),
    ParamSpec("mrc_phi_max", MRC_DEFAULTS["mrc_phi_max"], "hac/mrac: projection radius, ||Phi|| <= this (Phi is unit-free)", lo=0.0, hi=1e3,
              lo_open=True, read_only=True),
    ParamSpec("mrc_reference_damping", MRC_DEFAULTS["mrc_reference_damping"], "hac/mrac: damping of the reference model G_m (a second order at the model "
              "file's natural frequency); 0: the model file's own dynamics (seed 003's G_0)", lo=0.0, hi=5.0,
              read_only=True),
    ParamSpec("hac_delta0", MRC_DEFAULTS["hac_delta0"], "hac: delta_0 of Eq. 20's normalisation (1/s)", lo=0.0, hi=1e6, lo_open=True,
              read_only=True),
    ParamSpec("hac_delta1", MRC_DEFAULTS["hac_delta1"], "hac: delta_1 of Eq. 20 (1/(s um)); m(0) >= delta_1/delta_0", lo=0.0, hi=1e6,
              lo_open=True, read_only=True),
    ParamSpec("hac_m0", MRC_DEFAULTS["hac_m0"], "hac: m(0) of Eq. 20", lo=0.0, hi=1e6, lo_open=True, read_only=True),
    ParamSpec("hac_dead_zone", MRC_DEFAULTS["hac_dead_zone"], "hac: v_0 of Eq. 23 (no adaptation while |epsilon| <= v_0; epsilon = "
              "epsilon_1 / m)", lo=0.0, hi=1e3, lo_open=True, read_only=True),
    ParamSpec("hac_interval_s", MRC_DEFAULTS["hac_interval_s"], "hac: T_k of Eq. 22, the interval Phi is held over and averaged on (s)",
              lo=0.0, hi=10.0, lo_open=True, read_only=True),
    ParamSpec("mrac_gamma", MRC_DEFAULTS["mrac_gamma"], "mrac: adaptation gain gamma of the normalised gradient law (1/s)", lo=0.0, hi=1e9,
              lo_open=True, read_only=True),
    ParamSpec("model", "model_seed000_nominal.yaml", "Model file whose limits and amplifier gain bound u", read_only=True),
    ParamSpec("amplifier_input_limits_v", [0.0, 10.0], "Amplifier input range (V), enforced on /piezo/u (from the model file)",
              read_only=True),
    ParamSpec("pea_voltage_limits_v", [0.0, 150.0], "PEA voltage range (V), enforced on /piezo/u via the amplifier gain",
              read_only=True),
    ParamSpec("stale_periods", 10, "clock: wall — hold the command after this many periods without a measurement",
              lo=1, hi=100000, integer=True),
]

PLANT = _common() + [
    ParamSpec("model", "stage_seed000.yaml", "Simulated stage model file (preset name or path)", read_only=True),
    ParamSpec("seed", -1, "Noise seed (-1: the model file's seed)", lo=-1, hi=2**31 - 1, integer=True, read_only=True),
    ParamSpec("temperature_c", 25.0, "Stage temperature (°C); 25 °C is the identification temperature",
              lo=-25.0, hi=85.0, read_only=True, extra=" (PZS001 operating range -25..85 °C)"),
    ParamSpec("max_samples", 0, "Stop after this many samples (0: run until stopped)", lo=0, hi=2**62, integer=True, runtime=True, setter="node"),
    ParamSpec("watchdog_s", 2.0, "Steady-clock watchdog: report a stalled lock-step graph after this many seconds",
              lo=0.1, hi=3600.0, runtime=True, setter="node"),
    ParamSpec("recorders", 0, "Lock-step start: number of recorders that must be listening before sample 0",
              lo=0, hi=10, integer=True, read_only=True),
    ParamSpec("listeners", 0, "Lock-step start: extra subscribers of /piezo/displacement to wait for (e.g. a monitor)",
              lo=0, hi=10, integer=True, read_only=True),
]

RECORDER = _common() + [
    ParamSpec("bag_dir", "runs/bag", "Output bag directory (rosbag2 layout, MCAP)", read_only=True),
    ParamSpec("overwrite", False, "Replace an existing bag directory", read_only=True),
    ParamSpec("model", "", "Model file whose units the bag's metadata names (piezo.units); unset: V and µm "
              "(piezo-launch sets it to feedforward.model)", read_only=True),
]

NODE_PARAMS = {"trajectory": TRAJECTORY, "feedforward": FEEDFORWARD, "feedback": FEEDBACK,
               "plant": PLANT, "recorder": RECORDER}


def spec_map(node: str) -> dict[str, ParamSpec]:
    return {p.name: p for p in NODE_PARAMS[node]}


def defaults(node: str) -> dict:
    return {p.name: p.default for p in NODE_PARAMS[node]}
