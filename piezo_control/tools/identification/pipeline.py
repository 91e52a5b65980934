"""piezo-identify's procedure: recordings -> a plant-model file (seed 000 §2.4, Eqs. 1-9, Tables 1-2).

Structures (``--structure``, parts joined by '+', any order):

* ``mpi``               static modified PI; the amplifier block is a gain only;
* ``amplifier+mpi``     G_VA (Eq. 2) and the MPI; no PEA dynamics (G_PEA = 1);
* ``amplifier+mpi+pea`` the full seed-000 structure: G_VA, G_PEA (Eq. 7), MPI, and the direct inverse.

Steps (U = amplified voltage, recorded or not):

1. split each record into the slow sine and the sweep (segments.py); fs must agree across records.
2. G_VA from the sweep, u -> U (§2.4 (1)), output error through the ZOH model (linear_fit.py).
   Without U: the amplifier gain k1 is not identifiable apart from the MPI (only k1 * MPI is), so it
   is assumed (``amplifier_gain``; default the limits' ratio, 150 V / 10 V = 15) and its dynamics
   are lumped with the PEA's (step 5).
3. MPI (Eqs. 3-6) from the slow sine, U -> d (G_PEA = 1 at 1 Hz, as §2.4 (2) says), with an output
   offset c0 fitted with it: d = sat(H_PI(U)) + c0.  Without U the input is k1 u[k-1].
   Thresholds r_i = i/n x half the input span; weights >= 0; odd polynomial with c1 = 1.
4. The direct inverse (Table 2) from the same slow sine, (d - c0) -> U, thresholds at the images of
   the forward ones.
5. G_PEA from the sweep through the inverse (the Eq. 9 procedure): W = inverse(d - c0), fitted as
   the output of G_VA -> G_PEA driven by u.  Its DC gain is fixed to 1: the MPI was identified with
   G_PEA = 1 at 1 Hz, so any other gain would make the model disagree with itself at low frequency
   (Eq. 9 prints k2 = 0.982).  Without U, this fit carries the whole u -> W dynamics (amplifier,
   PEA and the sensor's lag): into the amplifier block for ``amplifier+mpi``, into pea_dynamics for
   the full structure (the amplifier then being the gain k1).
6. The whole model is simulated on every record from rest, as the plant node would run it, and the
   fit accuracy / RMSE are reported per segment.

The offset c0 is a property of the sensor mount, not of the stage: it is not part of the model (the
model's d is 0 at rest, so the feed-forward's inverse takes displacements from rest).  It is written
to ``identification.output_offset_um`` (and the provenance); a negative u -> d slope is handled by
``output_sign: -1``.  ``piezo-sim predict`` uses both.
"""
from __future__ import annotations

import datetime
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np

from piezo_control.core.metrics import rmse
from piezo_control.core.modelfile import FORMAT, LINEAR_TYPES, check_model, linear_system, load_model
from piezo_control.core.models.bouc_wen import BoucWen
from piezo_control.core.models.linear import SecondOrder
from piezo_control.core.models.one_sided_pi import OneSidedMPI
from piezo_control.core.models.prandtl_ishlinskii import MPIParams, ModifiedPI, odd_poly
from piezo_control.core.prehistory import estimate as estimate_prehistory
from piezo_control.tools.identification.data import INPUT_UNITS, OUTPUT_UNITS, DataError, Record
from piezo_control.tools.identification.one_sided_pi import fit_one_sided_mpi
from piezo_control.tools.identification.lssvm_fit import fit_forward_and_inverse
from piezo_control.tools.identification.bouc_wen_fit import fit_hammerstein, settle_samples
from piezo_control.tools.identification.linear_fit import (b1_of, dominant_pole_hz, fit_percent, fit_second_order, simulate,
                         static_block)
from piezo_control.tools.identification.mpi_fit import fit_mpi_rows, inverse_thresholds, operator_matrix, uniform_loop_thresholds
from piezo_control.tools.identification.rate_dependent import format_inverse_report, identify_inverse
from piezo_control.tools.identification.segments import split_record, settled_start

STRUCTURES = {"mpi": {"mpi"}, "amplifier+mpi": {"amplifier", "mpi"}, "amplifier+mpi+pea": {"amplifier", "mpi", "pea"},
              "raio+dbpnn": {"raio", "dbpnn"}, "mrpi": {"mrpi"},
              "mpi-one-sided-inverse": {"mpi-one-sided-inverse"}, "bouc-wen+linear": {"bouc-wen", "linear"},
              "preisach-lssvm": {"preisach-lssvm"}}
#: seed 001's inverses (tools/identification/rate_dependent.py): the first DATA fitted, the others validation
RATE_DEPENDENT = ("raio+dbpnn", "mrpi")
MIN_SWEEP_HZ = 50.0
ROWS_PER_CYCLE = 2000        # slow-sine rows kept per cycle for the MPI fits (rate-independent model)


class IdentificationError(DataError):
    pass


def parse_structure(text: str) -> set:
    parts = {p.strip().lower() for p in str(text).split("+") if p.strip()}
    for name, want in STRUCTURES.items():
        if parts == want:
            return want
    raise IdentificationError(f"unknown structure '{text}' (known: {', '.join(STRUCTURES)})")


def structure_name(parts: set) -> str:
    return next(k for k, v in STRUCTURES.items() if v == parts)


@dataclass
class Options:
    structure: str = "amplifier+mpi+pea"
    n_operators: int = 10
    poly_order: int = 5
    amplifier_gain: float | None = None          # assumed k1 when U is not recorded
    input_limits: tuple = (0.0, 10.0)
    pea_limits: tuple | None = None
    split_at_s: float | None = None
    slow_max_hz: float = 5.0
    name: str | None = None
    progress: bool = False
    sources: list = field(default_factory=list)
    hidden: int = 10                    # raio+dbpnn: hidden units m (seed 001 Table 1: 10)
    raio_d1: float = 0.12               # raio+dbpnn: the RAIO's growth factor (seed 001 §3)
    raio_d2: float = 0.18               # raio+dbpnn: its dilatation factor
    seed: int = 0                       # raio+dbpnn: the initial weights' seed
    model_units: tuple = ("V", "um")    # mpi-one-sided-inverse: the model's (input, output) units
    output_range: tuple | None = None   # mpi-one-sided-inverse: the model's output_range (default: the record's)
    fit_records: int | None = None      # preisach-lssvm: the first N DATA fitted (default all but the last)
    folds: int | None = None            # preisach-lssvm: cross-validation folds (default one per fitted record)
    pso_particles: int = 30             # preisach-lssvm: seed 002 Table 1's population
    pso_iterations: int = 100           # preisach-lssvm: and iterations
    dynamics: str | None = None         # preisach-lssvm: a model file whose linear blocks follow the hysteresis
    model_rate_hz: float | None = None  # preisach-lssvm: the model file's sample rate (default: the dynamics')


def _so_dict(b: SecondOrder) -> dict:
    return {"num": [float(b.num[0])], "den": [float(v) for v in b.den]}


def _describe_so(label: str, b: SecondOrder, rep: dict | None) -> str:
    s = f"k = {b.gain:.5g}, b1 = 2 zeta/wn = {b1_of(b) * 1e6:.4g} us (slowest pole {dominant_pole_hz(b) / 1e3:.4g} kHz)"
    if rep is None or rep.get("separate"):
        s += f", wn = {b.natural_freq_rad_s / (2 * math.pi) / 1e3:.4g} kHz, zeta = {b.damping:.4g}"
    return f"{label}: {s}"


class _Stages:
    def __init__(self, names, progress):
        self.bar = None
        if progress:
            from tqdm import tqdm       # lazy: tqdm (only with a progress bar)
            self.bar = tqdm(total=len(names), desc="piezo-identify", unit="step", leave=False)
        self.times = {}
        self._t = None
        self._name = None

    def start(self, name):
        self._name, self._t = name, time.perf_counter()
        if self.bar is not None:
            self.bar.set_postfix_str(name)

    def done(self):
        self.times[self._name] = time.perf_counter() - self._t
        if self.bar is not None:
            self.bar.update(1)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def identify(records: list[Record], opts: Options) -> tuple[dict, dict]:
    """Identify a model from records; returns (model dict, report dict).  Raises DataError."""
    t_all = time.perf_counter()
    parts = parse_structure(opts.structure)
    sname = structure_name(parts)
    if not records:
        raise IdentificationError("no data")
    fs = records[0].fs
    for r in records[1:]:
        if abs(r.fs - fs) > 1e-6 * fs:
            raise IdentificationError(f"{r.source}: sample rate {r.fs:g} Hz differs from {records[0].source}'s {fs:g} Hz")
    lo_u, hi_u = (float(v) for v in opts.input_limits)
    if not (math.isfinite(lo_u) and math.isfinite(hi_u) and lo_u < hi_u):
        raise IdentificationError("--input-limits must be LO HI with LO < HI")
    if sname == "mpi-one-sided-inverse":
        return _identify_one_sided(records, opts, t_all)
    if sname == "bouc-wen+linear":
        return _identify_bouc_wen(records, opts, t_all)
    if sname == "preisach-lssvm":
        return _identify_preisach(records, opts, t_all)
    if opts.pea_limits is not None:
        lo_p, hi_p = (float(v) for v in opts.pea_limits)
        if not (math.isfinite(lo_p) and math.isfinite(hi_p) and lo_p < hi_p):
            raise IdentificationError("--pea-limits must be LO HI with LO < HI")
    _check_input_range(records, [r.u for r in records], lo_u, hi_u, "V", "the amplifier input range",
                       " (set --input-limits)")
    if opts.n_operators < 1 or opts.poly_order < 1 or opts.poly_order % 2 == 0:
        raise IdentificationError("--operators must be >= 1 and --poly-order odd >= 1")
    if sname in RATE_DEPENDENT:
        return _identify_rate_dependent(records, sname, opts)
    if not (math.isfinite(opts.slow_max_hz) and opts.slow_max_hz > 0):
        raise IdentificationError("--slow-max-hz must be a positive frequency")
    if opts.split_at_s is not None and not (math.isfinite(opts.split_at_s) and opts.split_at_s > 0):
        raise IdentificationError("--split-at must be a positive time in seconds")
    has_U = all(r.U is not None for r in records)
    notes = []
    if not has_U and any(r.U is not None for r in records):
        notes.append("U is not in every record: identified from u and d alone")
    need_sweep = "amplifier" in parts
    stages = ["segments", "G_VA", "MPI", "inverse MPI", "G_PEA", "check"]
    st = _Stages(stages, opts.progress)
    try:
        # 1. segments
        st.start("segments")
        splits = []
        for r in records:
            sp = split_record(r.u, fs, opts.slow_max_hz, opts.split_at_s)
            splits.append(sp)
        slow_ok = [(r, sp) for r, sp in zip(records, splits) if sp.slow is not None and sp.slow_hz]
        if not slow_ok:
            fmax = max(float(np.nanmin(sp.local_hz)) if np.isfinite(sp.local_hz).any() else float("nan") for sp in splits)
            raise IdentificationError(
                "no slow sine in the data (local frequency <= %g Hz; lowest found %s): the input does not excite "
                "the rate-independent hysteresis; give a 1 Hz sine (or --split-at / --slow-max-hz)"
                % (opts.slow_max_hz, "none" if math.isnan(fmax) else f"{fmax:.3g} Hz"))
        sweeps = [(r, sp) for r, sp in zip(records, splits) if sp.sweep is not None and sp.band_hz]
        band = None
        if sweeps:
            band = (min(sp.band_hz[0] for _, sp in sweeps), max(sp.band_hz[1] for _, sp in sweeps))
        if need_sweep and (band is None or band[1] < MIN_SWEEP_HZ):
            fin = [float(np.nanmax(sp.local_hz)) for sp in splits if np.isfinite(sp.local_hz).any()]
            band = (0.0, max(fin)) if fin else None
            raise IdentificationError(
                f"structure {sname} needs a swept sine (seed 000: 1-1000 Hz) for the dynamics; the input does not "
                f"excite them (highest local frequency {'none' if band is None else f'{band[1]:.3g} Hz'}, need "
                f">= {MIN_SWEEP_HZ:g} Hz); give the sweep as another DATA or use --structure mpi")
        slow_hz = float(np.median([sp.slow_hz for _, sp in slow_ok]))
        st.done()

        # 2. amplifier
        st.start("G_VA")
        rep_va = None
        k1_assumed = False
        if has_U and "amplifier" in parts:
            sig = [(r.u, r.U, _sweep_mask(r, sp)) for r, sp in sweeps]
            g_va, rep_va = fit_second_order(sig, fs, band)
            k1 = g_va.gain
        elif has_U:
            rows = [(np.concatenate([[0.0], r.u[:-1]])[sp.slow.start + 1:sp.slow.stop], r.U[sp.slow.start + 1:sp.slow.stop])
                    for r, sp in slow_ok]
            x = np.concatenate([a for a, _ in rows])
            y = np.concatenate([b for _, b in rows])
            k1 = float(np.sum(x * y) / np.sum(x * x))
            g_va = static_block(k1)
        else:
            k1 = float(opts.amplifier_gain) if opts.amplifier_gain is not None else _default_gain(opts)
            k1_assumed = True
            g_va = static_block(k1)
        if not (math.isfinite(k1) and k1 > 0):
            raise IdentificationError(f"amplifier gain {k1:g}: not a positive number (is U recorded the right way round?)")
        st.done()

        # 3. forward MPI on the slow sine
        st.start("MPI")
        t0 = time.perf_counter()
        xs = {id(r): (r.U if has_U else k1 * np.concatenate([[0.0], r.u[:-1]])) for r in records}
        xcat = np.concatenate([xs[id(r)][sp.slow.start:sp.slow.stop] for r, sp in slow_ok])
        dcat = np.concatenate([r.d[sp.slow.start:sp.slow.stop] for r, sp in slow_ok])
        sign = 1.0 if np.corrcoef(xcat, dcat)[0, 1] >= 0 else -1.0
        if sign < 0:
            notes.append("the output falls as the input rises: fitted to -d (output_sign -1)")
        thr = uniform_loop_thresholds(xcat, opts.n_operators)
        orders = tuple(range(1, opts.poly_order + 1, 2))
        # the MPI is rate-independent: the slow sine is decimated to about ROWS_PER_CYCLE samples a cycle
        # before the operators are run (exact while the input is monotone between kept samples)
        stride = max(1, int(fs / (slow_hz * ROWS_PER_CYCLE)))
        H_rows, y_rows = [], []
        for r, sp in slow_ok:
            a, b = sp.slow.start, sp.slow.stop
            x = xs[id(r)][a:b:stride]
            k0 = settled_start(x)
            if k0 is None or (len(x) - k0) * stride < 0.9 * fs / slow_hz:
                raise IdentificationError(
                    f"{r.source}: the slow sine ({(b - a) / fs:.3g} s at {slow_hz:.3g} Hz) needs at least one full cycle "
                    "after the warm-up (the input's first visit to both ends of its range)")
            H_rows.append(operator_matrix(x, thr)[k0:])
            y_rows.append(sign * r.d[a:b:stride][k0:])
        H = np.concatenate(H_rows)
        y = np.concatenate(y_rows)
        n_par = opts.n_operators + len(orders)
        if len(y) < 5 * n_par:
            raise IdentificationError(f"too few samples in the slow sine for the MPI ({len(y)}; need {5 * n_par})")
        fwd, c0, rep_f = fit_mpi_rows(H, y, thr, orders, nonnegative=True, offset=True)
        yhat = odd_poly(fwd.poly, H @ np.asarray(fwd.weights)) + c0
        rep_mpi = {"accuracy_pct": fit_percent(y, yhat), "rmse_um": rmse(y, yhat), "rows": int(len(y)),
                   "nfev": rep_f["nfev"], "fit_s": time.perf_counter() - t0}
        st.done()

        # 4. direct inverse, (d - c0) -> x, on the same slow sine
        st.start("inverse MPI")
        t0 = time.perf_counter()
        rinv = inverse_thresholds(fwd)
        if not (np.all(np.diff(rinv) > 0) and rinv[0] >= 0):
            dr = np.concatenate([sign * r.d[sp.slow.start:sp.slow.stop] - c0 for r, sp in slow_ok])
            rinv = uniform_loop_thresholds(dr, opts.n_operators)
        Hi_rows, x_rows = [], []
        for r, sp in slow_ok:
            a, b = sp.slow.start, sp.slow.stop
            drel = sign * r.d[a:b:stride] - c0
            k0 = settled_start(drel) or 0
            Hi_rows.append(operator_matrix(drel, rinv)[k0:])
            x_rows.append(xs[id(r)][a:b:stride][k0:])
        Hi = np.concatenate(Hi_rows)
        xt = np.concatenate(x_rows)
        inv, _, rep_i = fit_mpi_rows(Hi, xt, rinv, orders, nonnegative=False, offset=False)
        xhat = odd_poly(inv.poly, Hi @ np.asarray(inv.weights))
        rep_inv = {"accuracy_pct": fit_percent(xt, xhat), "rmse_v": rmse(xt, xhat), "rows": int(len(xt)),
                   "nfev": rep_i["nfev"], "fit_s": time.perf_counter() - t0}
        st.done()

        # 5. dynamics through the inverse (Eq. 9 procedure)
        st.start("G_PEA")
        g_pea, rep_pea, rep_w = None, None, None
        amp_block = g_va
        if need_sweep and (("pea" in parts) or not has_U):
            sig = []
            for r, sp in sweeps:
                a, b = sp.sweep.start, sp.sweep.stop
                drel = sign * r.d[a:b] - c0
                w = np.zeros(r.n)
                w[a:b] = ModifiedPI(inv).run(drel)
                m = np.zeros(r.n, dtype=bool)
                k0 = settled_start(drel) or 0
                m[a + k0:b] = True
                sig.append((r.u, w, m))
            if has_U:                                   # full structure: G_VA known, fit G_PEA (gain 1)
                g_pea, rep_w = fit_second_order(sig, fs, band, before=[g_va], gain=1.0)
            elif "pea" in parts:                        # u, d only: k1 assumed, all dynamics in G_PEA
                g_pea, rep_w = fit_second_order(sig, fs, band, before=[g_va], gain=1.0)
            else:                                       # u, d only, amplifier+mpi: dynamics in G_VA
                amp_block, rep_w = fit_second_order(sig, fs, band, gain=k1)
        st.done()

        # 6. the whole model on every record, as the plant would run it
        st.start("check")
        model = _assemble(parts, amp_block, g_pea, fwd, inv, fs, opts, k1)
        check_model(model, "identified model")
        lin = [amp_block] + ([g_pea] if g_pea is not None else [])
        per = {"slow": ([], []), "sweep": ([], [])}
        initial_states = []
        for r, sp in zip(records, splits):
            def model_out(u_ext, n=None, lin=lin, fwd=fwd):
                u_ext = u_ext if n is None else u_ext[:n]
                return sign * (ModifiedPI(fwd).run(simulate(lin, fs, u_ext)) + c0)

            # the record's initial hysteresis state, estimated as piezo-diagnose and piezo-sim predict do
            ph = estimate_prehistory(model_out, r.u, r.d, fs, lo_u, hi_u)
            initial_states.append(ph.label)
            dh = model_out(np.concatenate([ph.prefix, r.u]))[len(ph.prefix):]
            for key, seg in (("slow", sp.slow), ("sweep", sp.sweep)):
                if seg is None:
                    continue
                a, b = seg.start, seg.stop
                k0 = (settled_start(r.u[a:b]) or 0) if key == "slow" else 0
                per[key][0].append(r.d[a + k0:b])
                per[key][1].append(dh[a + k0:b])
        figures = {}
        for key, (ys, yh) in per.items():
            if ys:
                ys, yh = np.concatenate(ys), np.concatenate(yh)
                figures[key] = {"accuracy_pct": fit_percent(ys, yh), "rmse_um": rmse(ys, yh)}
        st.done()
    finally:
        st.close()
    amp_static = amp_block is g_va and rep_va is None
    amp_rep = rep_va if rep_va is not None else (rep_w if amp_block is not g_va else None)
    total = time.perf_counter() - t_all
    report = {
        "structure": sname,
        "records": [{"source": r.source, "samples": r.n, "fs_hz": r.fs, "columns": r.columns,
                     "slow_s": (sp.slow.n / fs) if sp.slow else 0.0, "sweep_s": (sp.sweep.n / fs) if sp.sweep else 0.0}
                    for r, sp in zip(records, splits)],
        "fs_hz": fs,
        "U_recorded": has_U,
        "slow_hz": slow_hz,
        "sweep_band_hz": list(band) if band else None,
        "amplifier": _so_report(amp_block, amp_rep, assumed=k1_assumed, static=amp_static),
        "amplifier_fit": None if rep_va is None else {"accuracy_pct": rep_va["accuracy_pct"], "rmse_v": rep_va["rmse"],
                                                      "identifiable": rep_va["identifiable"], "fit_s": rep_va["fit_s"]},
        "mpi": rep_mpi,
        "inverse": rep_inv,
        "pea": None if g_pea is None else _so_report(g_pea, rep_w),
        "dynamics_fit": None if rep_w is None else {"on": "W = inverse(d - c0)", "accuracy_pct": rep_w["accuracy_pct"],
                                                    "rmse_v": rep_w["rmse"], "identifiable": rep_w["identifiable"],
                                                    "fit_s": rep_w["fit_s"]},
        "model_fit": figures,
        "initial_states": initial_states,
        "output_offset_um": float(sign * c0),
        "output_sign": int(sign),
        "amplifier_gain_assumed": k1_assumed,
        "notes": notes,
        "stage_times_s": {k: round(v, 4) for k, v in st.times.items()},
        "total_s": total,
    }
    model["identification"] = _ident_section(report)
    model["provenance"] = _provenance(report, opts)
    return model, report


def _identify_rate_dependent(records, sname, opts):
    if not 1 <= opts.hidden <= 1000:
        raise IdentificationError("--hidden must be 1..1000")
    for name in ("raio_d1", "raio_d2"):
        v = getattr(opts, name)
        if not (math.isfinite(v) and v > 0):
            raise IdentificationError(f"--{name.replace('_', '-')} must be a positive number")
    n_min = max(8 * opts.hidden + 2, 3 * opts.n_operators, 100)
    if records[0].n < n_min:
        raise IdentificationError(f"{records[0].source}: {records[0].n} samples; {sname} needs at least {n_min}")
    has_U = all(r.U is not None for r in records)
    k1 = opts.amplifier_gain if opts.amplifier_gain is not None else _default_gain(opts)
    model, rep = identify_inverse(records, sname, k1=k1, k1_assumed=not has_U, input_limits=opts.input_limits,
                                  pea_limits=opts.pea_limits, n_operators=opts.n_operators, hidden=opts.hidden,
                                  d1=opts.raio_d1, d2=opts.raio_d2, seed=opts.seed, name=opts.name, fmt=FORMAT)
    model["identification"] = _r(model["identification"])
    check_model(model)
    rep["rate_dependent"] = True
    return model, rep


def _check_input_range(records, inputs, lo: float, hi: float, unit: str, range_name: str, hint: str = "") -> None:
    """Each record's input within [lo, hi] (to 1e-6 of the span), else one line naming the record."""
    span = hi - lo
    for r, u in zip(records, inputs):
        if u.min() < lo - 1e-6 * span or u.max() > hi + 1e-6 * span:
            raise IdentificationError(f"{r.source}: input spans {u.min():.4g}..{u.max():.4g} {unit}, outside "
                                      f"{range_name} {lo:g}..{hi:g} {unit}{hint}")


def _identify_one_sided(records, opts, t0):
    """Seed 004's direct inverse (one-sided MPI, Eqs. 1-4) from a quasi-static record: the first DATA fitted
    (Eq. 5), the others validation.  Everything in the model's units (``--model-units``, e.g. kV mm);
    ``--input-limits`` are in the model's input unit."""
    iu, ou = opts.model_units
    if iu not in INPUT_UNITS or ou not in OUTPUT_UNITS:
        raise IdentificationError(f"--model-units: input one of {', '.join(INPUT_UNITS)}, output one of "
                                  f"{', '.join(k for k in OUTPUT_UNITS if k != 'µm')} (got {iu} {ou})")
    ki, ko = INPUT_UNITS[iu], OUTPUT_UNITS[ou]
    lo, hi = (float(v) for v in opts.input_limits)
    V = [np.asarray(r.u, dtype=float) / ki for r in records]
    y = [np.asarray(r.d, dtype=float) / ko for r in records]
    _check_input_range(records, V, lo, hi, iu, "--input-limits")
    try:
        params, info = fit_one_sided_mpi(y[0], V[0], n_operators=opts.n_operators)
    except ValueError as exc:
        raise IdentificationError(f"{records[0].source}: {exc}") from None
    evals = []
    for r, yk, vk in zip(records, y, V):
        e = OneSidedMPI(params).run(yk) - vk
        evals.append({"source": r.source, "samples": int(r.n), "rmse": float(np.sqrt(np.mean(e * e))),
                      "max_error": float(np.max(np.abs(e)))})
    rng = list(opts.output_range) if opts.output_range else [float(np.min(y[0])), float(np.max(y[0]))]
    if not rng[0] < rng[1]:
        raise IdentificationError("--output-range must be LO HI with LO < HI")
    rep = {"structure": "mpi-one-sided-inverse", "one_sided": True, "fs_hz": float(records[0].fs),
           "units": {"input": iu, "output": ou}, "operators": opts.n_operators, "rank": info["rank"],
           "width": info["width"], "linear_sum": info["linear_sum"], "training": evals[0],
           "validation": evals[1:], "total_s": time.perf_counter() - t0}
    model = {
        "format": FORMAT, "name": opts.name or "identified-mpi-one-sided-inverse", "sample_rate_hz": float(records[0].fs),
        "units": {"input": iu, "output": ou}, "output_range": rng,
        "blocks": [{"type": "linear", "name": "static", "num": [1.0], "den": [1.0]}],
        "inverse": {"type": "mpi_one_sided", **params.to_dict()},
        "limits": {"input_v": [lo, hi]},
        "identification": _r(rep),
        "provenance": (f"Identified by piezo-identify --structure mpi-one-sided-inverse from "
                       f"{', '.join(r.source for r in records)} ({records[0].fs:g} Hz; the first record fitted, the "
                       f"others validation): seed 004's one-sided MPI (Eqs. 1-4) as the direct inverse {ou} -> {iu}, "
                       f"K = {opts.n_operators}, by linear least squares (Eq. 5); w_H1 folded into beta_5 (r_1 = 0, "
                       f"core/models/one_sided_pi.py). Fitted RMSE {evals[0]['rmse']:.4g} {iu}"
                       + "".join(f"; {e['source']}: RMSE {e['rmse']:.4g} {iu}" for e in evals[1:]) + "."),
    }
    check_model(model)
    return model, rep


def _identify_bouc_wen(records, opts, t0):
    """Seed 003's Hammerstein model: Bouc-Wen (Eq. 1) by differential evolution from the first DATA (a
    quasi-static record from rest, with minor loops if b and c are to be told apart), then the second
    order after it from the second DATA (a sweep) by least squares (``bouc_wen_fit.fit_hammerstein``).  The
    data's units (V, µm): Eq. 1's parameters come out per volt (``in_paper_units`` gives them for an input
    scaling)."""
    if len(records) < 2:
        raise IdentificationError("bouc-wen+linear needs two DATA: a quasi-static record (Bouc-Wen, from rest) "
                                  "and a sweep (the linear part)")
    lo, hi = (float(v) for v in opts.input_limits)
    _check_input_range(records, [r.u for r in records], lo, hi, "V", "--input-limits")
    qs, sw = records[0], records[1]
    try:
        prm, bw_rep, blk, lin = fit_hammerstein(qs.u, qs.d, sw.u, sw.d, sw.fs, seed=opts.seed,
                                                names=(qs.source, sw.source))
    except ValueError as exc:
        raise IdentificationError(str(exc)) from None
    evals = []
    for r in records:
        pred = simulate([blk], r.fs, BoucWen(prm).run(r.u))
        e = (r.d - pred)[settle_samples(r.n, r.fs):]
        evals.append({"source": r.source, "samples": int(r.n), "rmse_um": float(np.sqrt(np.mean(e * e))),
                      "maxae_um": float(np.max(np.abs(e))), "mae_um": float(np.mean(np.abs(e)))})
    rep = {"structure": "bouc-wen+linear", "bouc_wen_fit": True, "fs_hz": float(qs.fs),
           "bouc_wen": {k: getattr(prm, k) for k in ("d", "a", "b", "c")}, "bouc_wen_report": bw_rep,
           "bouc_wen_rows": bw_rep["rows"], "linear": _so_report(blk, lin), "records": evals,
           "total_s": time.perf_counter() - t0}
    model = {
        "format": FORMAT, "name": opts.name or "identified-bouc-wen+linear", "sample_rate_hz": float(qs.fs),
        "blocks": [{"type": "bouc_wen", **rep["bouc_wen"]}, {"type": "linear", "name": "linear", **_so_dict(blk)}],
        "limits": {"input_v": [lo, hi]},
        "identification": _r(rep),
        "provenance": (f"Identified by piezo-identify --structure bouc-wen+linear from {qs.source} (Bouc-Wen, Eq. 1 "
                       f"of seed 003, by differential evolution, seed {opts.seed}: RMSE {bw_rep['rmse']:.4g} um) and "
                       f"{sw.source} (a second order after it by least squares: {lin['identifiable']}); parameters "
                       f"per volt of the data's input."),
    }
    check_model(model)
    return model, rep


def _identify_preisach(records, opts, t0):
    """Seed 002's modified Preisach model, forward and inverse (``lssvm_fit.fit_forward_and_inverse``): the
    first ``fit_records`` DATA fitted (C and σ² by the particle swarm on their cross-validation), the others
    held out and reported.  With ``dynamics`` (a model file), its linear blocks follow the forward block,
    which then maps u to d over their DC gain; the model file's rate is theirs (or ``model_rate_hz``).
    The model returned names its sidecars ``None``: ``lssvm_fit.write_model_with_sidecars`` writes them."""
    n_fit = opts.fit_records if opts.fit_records is not None else max(1, len(records) - 1)
    if not 1 <= n_fit <= len(records):
        raise IdentificationError(f"--fit-records must be 1..{len(records)} (the DATA given), got {n_fit}")
    if opts.n_operators < 1:
        raise IdentificationError("--operators must be >= 1")
    if opts.pso_particles < 2 or opts.pso_iterations < 1:
        raise IdentificationError("--pso-particles must be >= 2 and --pso-iterations >= 1")
    lo, hi = (float(v) for v in opts.input_limits)
    _check_input_range(records, [r.u for r in records], lo, hi, "V", "--input-limits")
    lin_blocks, gain, rate = [], 1.0, float(records[0].fs)
    if opts.dynamics:
        from_file = load_model(opts.dynamics)
        lin_blocks = [dict(b) for b in from_file["blocks"] if b.get("type") in LINEAR_TYPES]
        if not lin_blocks:
            raise IdentificationError(f"{opts.dynamics}: no linear blocks for --dynamics")
        gain = math.prod(linear_system(b).dc_gain() for b in lin_blocks)
        if not (math.isfinite(gain) and gain > 0):
            raise IdentificationError(f"{opts.dynamics}: the linear blocks' DC gain must be positive (got {gain})")
        rate = float(from_file.get("sample_rate_hz", rate))
    if opts.model_rate_hz is not None:
        rate = float(opts.model_rate_hz)
    fit, held = records[:n_fit], records[n_fit:]
    try:
        res = fit_forward_and_inverse([(r.u, r.d) for r in fit], [(r.u, r.d) for r in held], records[0].fs,
                                      n_ops=opts.n_operators, folds=opts.folds, seed=opts.seed, out_gain=gain,
                                      pso_options={"n_particles": opts.pso_particles,
                                                   "iterations": opts.pso_iterations})
    except ValueError as exc:
        raise IdentificationError(str(exc)) from None
    (fwd, frep), (inv, irep) = res["forward"], res["inverse"]
    folds = frep["folds"]
    rep = {"structure": "preisach-lssvm", "preisach_fit": True, "fs_hz": float(records[0].fs), "operators": opts.n_operators,
           "fitted": [r.source for r in fit], "held_out": [r.source for r in held], "folds": folds,
           "pso": dict(res["pso"], seed=opts.seed), "dynamics": opts.dynamics, "dynamics_dc_gain": gain,
           "forward": {k: frep[k] for k in ("C", "sigma2", "bias_um", "cv_rmse_um", "train_rmse_um", "held_out_rmse_um",
                                            "n_support")},
           "inverse": {k: irep[k] for k in ("C", "sigma2", "bias", "cv_rmse", "train_rmse", "held_out_rmse", "n_support")},
           "total_s": time.perf_counter() - t0}
    model = {
        "format": FORMAT, "name": opts.name or "identified-preisach-lssvm", "sample_rate_hz": rate,
        "blocks": [{"type": "preisach_lssvm", "name": "preisach", "sidecar": None, "sha256": None}] + lin_blocks,
        "inverse": {"type": "preisach_lssvm", "sidecar": None, "sha256": None},
        "limits": {"input_v": [lo, hi]},
        "identification": _r(rep),
        "provenance": (f"Identified by piezo-identify --structure preisach-lssvm from {', '.join(rep['fitted'])} "
                       f"({rep['fs_hz']:g} Hz; seed 002: {opts.n_operators} stop operators and an LS-SVM, C and sigma^2 "
                       f"by particle swarm, {opts.pso_particles} x {opts.pso_iterations}, seed {opts.seed}, on a "
                       f"{folds}-fold cross-validation)" + (f", then the linear blocks of {opts.dynamics}" if lin_blocks
                                                           else "") + "."),
        "_sidecar_models": (fwd, inv),
    }
    return model, rep


def _format_preisach(rep: dict) -> str:
    f, i = rep["forward"], rep["inverse"]
    L = [f"preisach-lssvm: {rep['fs_hz']:g} Hz, {rep['operators']} stop operators, fitted on {', '.join(rep['fitted'])} "
         f"({f['n_support']} rows, {rep['folds']}-fold cross-validation); swarm {rep['pso']}",
         f"forward: C {f['C']:.4g}, sigma2 {f['sigma2']:.4g}, bias {f['bias_um']:.4g} um; RMSE training "
         f"{f['train_rmse_um']:.4g} um, cross-validated {f['cv_rmse_um']:.4g} um",
         f"inverse: C {i['C']:.4g}, sigma2 {i['sigma2']:.4g}, bias {i['bias']:.4g} V; RMSE training "
         f"{i['train_rmse']:.4g} V, cross-validated {i['cv_rmse']:.4g} V"]
    for k, src in enumerate(rep["held_out"]):
        L.append(f"held out {src}: forward RMSE {f['held_out_rmse_um'][k]:.4g} um, inverse RMSE "
                 f"{i['held_out_rmse'][k]:.4g} V")
    L.append(f"total {rep['total_s']:.2f} s")
    return "\n".join(L)


def _format_bouc_wen(rep: dict) -> str:
    b, r, lin = rep["bouc_wen"], rep["bouc_wen_report"], rep["linear"]
    L = [f"bouc-wen+linear: {rep['fs_hz']:g} Hz; Bouc-Wen (Eq. 1, per volt) d = {b['d']:.5g}, a = {b['a']:.5g}, "
         f"b = {b['b']:.5g}, c = {b['c']:.5g} by differential evolution ({r['nit']} generations, {r['fit_s']:.1f} s, "
         f"seed {r['seed']}, {rep['bouc_wen_rows']} rows): RMSE {r['rmse']:.4g} um",
         f"linear: {json.dumps(_r(lin))}"]
    for e in rep["records"]:
        L.append(f"{e['source']}: Hammerstein RMSE {e['rmse_um']:.4g} um, MAXAE {e['maxae_um']:.4g}, MAE {e['mae_um']:.4g}")
    L.append(f"total {rep['total_s']:.2f} s")
    return "\n".join(L)


def _format_one_sided(rep: dict) -> str:
    u = rep["units"]["input"]
    L = [f"{rep['structure']}: {rep['fs_hz']:g} Hz, units {rep['units']['input']} <- {rep['units']['output']}, "
         f"K = {rep['operators']}, regressor rank {rep['rank']} of {rep['width']}, beta_5 + w_1 = {rep['linear_sum']:.5g}"]
    for label, e in [("fitted", rep["training"])] + [("validation", e) for e in rep["validation"]]:
        L.append(f"{label:10s} {e['source']}: RMSE {e['rmse']:.4g} {u}, max {e['max_error']:.4g} {u} (Eq. 5)")
    L.append(f"total {rep['total_s']:.2f} s")
    return "\n".join(L)


def _sweep_mask(r: Record, sp) -> np.ndarray:
    m = sp.sweep.mask(r.n)
    m[0] = False
    return m


def _default_gain(opts: Options) -> float:
    if opts.pea_limits is not None:
        if float(opts.input_limits[1]) <= 0:
            raise IdentificationError("the amplifier gain is taken as PEA limit / input limit, which needs an input "
                                      "range ending above 0 V; give --amplifier-gain")
        return float(opts.pea_limits[1]) / float(opts.input_limits[1])
    return 15.0


def _so_report(b: SecondOrder, rep: dict | None, assumed: bool = False, static: bool = False) -> dict:
    out = {"gain": b.gain, "b1_us": b1_of(b) * 1e6, "slowest_pole_khz": dominant_pole_hz(b) / 1e3,
           "natural_freq_khz": b.natural_freq_rad_s / (2 * math.pi) / 1e3, "damping": b.damping}
    if static:
        out["dynamics"] = "none identified (placeholder poles at 1 MHz)"
    if assumed:
        out["gain_assumed"] = True
    if rep is not None:
        out["identifiable"] = rep["identifiable"]
    return out


def _assemble(parts, amp: SecondOrder, pea: SecondOrder | None, fwd: MPIParams, inv: MPIParams, fs, opts, k1):
    lo, hi = (float(v) for v in opts.input_limits)
    pea_lim = list(opts.pea_limits) if opts.pea_limits is not None else [round(k1 * lo, 6), round(k1 * hi, 6)]
    if not pea_lim[0] < pea_lim[1]:
        raise IdentificationError(f"PEA limits {pea_lim}: min must be below max")
    blocks = [{"type": "amplifier", **_so_dict(amp), "input_limits_v": [lo, hi]}]
    if pea is not None:
        blocks.append({"type": "pea_dynamics", **_so_dict(pea)})
    blocks.append({"type": "mpi", **fwd.to_dict()})
    return {
        "format": FORMAT,
        "name": opts.name or f"identified-{structure_name(parts)}",
        "sample_rate_hz": float(fs),
        "blocks": blocks,
        "inverse": inv.to_dict(),
        "limits": {"amplifier_input_v": [lo, hi], "pea_v": [float(v) for v in pea_lim]},
    }


def _r(x, n=6):
    if isinstance(x, dict):
        return {k: _r(v, n) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_r(v, n) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(f"{float(x):.{n}g}")
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _ident_section(rep: dict) -> dict:
    keys = ("structure", "fs_hz", "U_recorded", "slow_hz", "sweep_band_hz", "output_offset_um", "output_sign",
            "amplifier_gain_assumed", "amplifier", "amplifier_fit", "mpi", "inverse", "pea", "dynamics_fit",
            "model_fit", "notes", "stage_times_s", "total_s")
    out = {k: _r(rep[k]) for k in keys if rep.get(k) is not None}
    out["data"] = [_r(x) for x in rep["records"]]
    return out


def _provenance(rep: dict, opts: Options) -> str:
    src = ", ".join(x["source"] for x in rep["records"])
    today = datetime.date.today().isoformat()
    s = [f"Identified by piezo-identify on {today} from {src} ({rep['fs_hz']:g} Hz), structure {rep['structure']}."]
    if rep["U_recorded"] and rep["amplifier_fit"]:
        a = rep["amplifier_fit"]
        s.append(f"G_VA from the {rep['sweep_band_hz'][0]:.3g}-{rep['sweep_band_hz'][1]:.4g} Hz sweep, u -> U "
                 f"(accuracy {a['accuracy_pct']:.2f} %, RMSE {a['rmse_v']:.4g} V; {a['identifiable']}).")
    elif rep["amplifier_gain_assumed"]:
        s.append(f"U not recorded: amplifier gain k1 = {rep['amplifier']['gain']:g} assumed (only k1 x MPI is "
                 "identifiable from u and d).")
    m = rep["mpi"]
    s.append(f"MPI (Eqs. 3-6, {opts.n_operators} operators, odd polynomial to order {opts.poly_order}, c1 = 1) from the "
             f"{rep['slow_hz']:.3g} Hz sine, {'U' if rep['U_recorded'] else 'k1 u'} -> d (accuracy {m['accuracy_pct']:.2f} %, "
             f"RMSE {m['rmse_um'] * 1e3:.4g} nm); direct inverse d -> W (Table 2 form, RMSE {rep['inverse']['rmse_v']:.4g} V).")
    if rep["dynamics_fit"]:
        w = rep["dynamics_fit"]
        where = "G_PEA" if rep["pea"] else "the amplifier block (all u -> W dynamics)"
        s.append(f"{where} from the sweep through the inverse (Eq. 9 procedure, DC gain 1; accuracy on W "
                 f"{w['accuracy_pct']:.2f} %; {w['identifiable']}).")
    if "sweep" in rep["model_fit"]:
        f = rep["model_fit"]["sweep"]
        s.append(f"Whole model on the sweep: accuracy {f['accuracy_pct']:.2f} %, RMSE {f['rmse_um'] * 1e3:.4g} nm.")
    s.append(f"Output offset c0 = {rep['output_offset_um']:.6g} um fitted with the MPI (d = MPI + c0) and left out of the "
             f"model (d = 0 at rest); output sign {rep['output_sign']:+d}. Samples before the input first reached both "
             "ends of its range were not fitted (unknown initial hysteresis state).")
    return " ".join(s)


def format_report(rep: dict) -> str:
    """The report piezo-identify prints."""
    if rep.get("rate_dependent"):
        return format_inverse_report(rep)
    if rep.get("one_sided"):
        return _format_one_sided(rep)
    if rep.get("bouc_wen_fit"):
        return _format_bouc_wen(rep)
    if rep.get("preisach_fit"):
        return _format_preisach(rep)
    L = []
    recs = rep["records"]
    L.append(f"data: {len(recs)} record(s), {sum(r['samples'] for r in recs)} samples at {rep['fs_hz']:g} Hz; "
             f"slow sine {rep['slow_hz']:.3g} Hz ({sum(r['slow_s'] for r in recs):.3g} s)"
             + (f", sweep {rep['sweep_band_hz'][0]:.3g}-{rep['sweep_band_hz'][1]:.4g} Hz ({sum(r['sweep_s'] for r in recs):.3g} s)"
                if rep["sweep_band_hz"] else ", no sweep")
             + ("" if rep["U_recorded"] else "; U not recorded"))
    a = rep["amplifier"]
    if rep["amplifier_fit"]:
        f = rep["amplifier_fit"]
        L.append(f"G_VA   (u -> U, sweep): k1 = {a['gain']:.5g}, b1 = 2 zeta/wn = {a['b1_us']:.4g} us, slowest pole "
                 f"{a['slowest_pole_khz']:.4g} kHz, wn = {a['natural_freq_khz']:.4g} kHz, zeta = {a['damping']:.4g}; "
                 f"accuracy {f['accuracy_pct']:.3f} %, RMSE {f['rmse_v']:.4g} V  [{f['fit_s']:.2f} s]")
        L.append(f"         identifiable: {f['identifiable']}")
    else:
        how = "assumed (U not recorded)" if rep["amplifier_gain_assumed"] else "from U/u on the slow sine"
        L.append(f"amplifier gain k1 = {a['gain']:.5g}, {how}")
    m = rep["mpi"]
    L.append(f"MPI    ({'U' if rep['U_recorded'] else 'k1 u'} -> d, slow sine): accuracy {m['accuracy_pct']:.3f} %, "
             f"RMSE {m['rmse_um'] * 1e3:.4g} nm, output offset {rep['output_offset_um']:.5g} um, sign {rep['output_sign']:+d}  [{m['fit_s']:.2f} s]")
    i = rep["inverse"]
    L.append(f"inverse (d -> W, slow sine): accuracy {i['accuracy_pct']:.3f} %, RMSE {i['rmse_v']:.4g} V  [{i['fit_s']:.2f} s]")
    if rep["dynamics_fit"]:
        w = rep["dynamics_fit"]
        blk = rep["pea"] if rep["pea"] else rep["amplifier"]
        label = "G_PEA " if rep["pea"] else "G_VA*G_PEA"
        L.append(f"{label} (u -> W = inverse(d), sweep): b1 = {blk['b1_us']:.4g} us, slowest pole {blk['slowest_pole_khz']:.4g} kHz, "
                 f"wn = {blk['natural_freq_khz']:.4g} kHz, zeta = {blk['damping']:.4g}; on W: accuracy {w['accuracy_pct']:.3f} %, "
                 f"RMSE {w['rmse_v']:.4g} V  [{w['fit_s']:.2f} s]")
        L.append(f"         identifiable: {w['identifiable']}")
    for key, f in rep["model_fit"].items():
        L.append(f"model u -> d on the {key:5s}: accuracy {f['accuracy_pct']:.3f} %, RMSE {f['rmse_um'] * 1e3:.4g} nm")
    for n in rep["notes"]:
        L.append(f"note: {n}")
    L.append(f"total {rep['total_s']:.2f} s")
    return "\n".join(L)
