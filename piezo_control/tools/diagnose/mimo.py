"""The diagnosis on multi-axis periodic records (issue 16): what a linear MIMO simulation leaves out.

Given a nominal MIMO model (a linear state space, e.g. the BLA identified at one level) and benchmark
arrays (samples, channels, realisations, periods) of orthogonal random-phase multisines, it

1. **locates the mismatch** against the measurement noise.  The noise is what differs between the periods
   of one realisation (a periodic excitation repeats everything else): sigma_n = |Y_2 - Y_1| / sqrt 2 at
   every DFT line.  The nominal's residual at the excited lines is compared with it, band by band.
2. **looks for nonlinear distortion where a linear system puts nothing**: the lines the multisine does not
   excite (here 3.0-3.2 kHz, above the excitation's band) carry only noise if the stage is linear; what
   stands above sigma_n there is nonlinear distortion (the classic nonlinearity assessment of periodic
   excitations: R. Pintelon, J. Schoukens, *System Identification: A Frequency Domain Approach*, 2nd ed.,
   Wiley-IEEE 2012, ch. 3-4).  Its level in dB above the noise, per output.
3. **measures the amplitude dependence**: the record's own FRM against the nominal's: per band the
   input-side factor M with G_rec = G_nom M (least squares over the band), its diagonal (per actuator:
   gain and phase) and largest off-diagonal, and the relative change of the FRM; and the record's
   own BLA modes against the nominal's (frequency and damping shifts).
4. **fits the catalog of actuator-side effects** the nominal lacks, each with the nominal's linear block
   fixed and linear in its parameters (``mimo_fit.fit_input_weights``): ``gain`` (a static gain per
   actuator: a level change without memory or amplitude dependence), ``static_nonlinearity`` (u + a3 u^3
   + a5 u^5 per actuator: amplitude dependence without memory) and ``hysteresis`` (a gain and play
   operators of positive weight per actuator, Prandtl–Ishlinskii: amplitude dependence with memory, a
   loop).  They are fitted and judged in the band where an actuator-side description holds: below half
   the nominal's lowest lightly damped mode, where the stage is quasi-static (``_fit_band``; above it a
   mode that moves with the level dominates the residual, and an input-side fit spent on it returns
   parameters that mean nothing).  Each is scored on held-out records (or, with none, on the
   realisations it was not fitted on) by the RMSE of the error in that band; the one named must improve
   it materially (``MATERIAL`` of the nominal's), on every held-out realisation, and beat the others by
   ``MARGIN``; else the record does not tell them apart, and the report says so.  The benchmark's
   full-band figure is reported beside it.
5. **names the actuators** (the held-out RMSE lost when one actuator's bank is removed) and the loop's
   width in V at the record's amplitude, and writes the augmented model (the bank before the nominal).

What an input-side effect cannot hold (a mode whose frequency moves with the level) is reported as what
remains, with the modes' shifts.
"""
from __future__ import annotations

import numpy as np

from piezo_control.core.models.mimo import DiscreteStateSpace, OddPolynomialBank, PlayHysteresisBank, Series
from piezo_control.tools.identification.data import DataError
from piezo_control.tools.identification.mimo_fd import frm
from piezo_control.tools.identification.mimo_fit import (MimoRecord, default_thresholds, excited_lines_of,
                                                          fit_input_weights, fit_linear, play_outputs, score)

EFFECTS = ("gain", "static_nonlinearity", "hysteresis")
#: the held-out RMSE the gain correction must remove (share of the nominal's) to be reported as a misfit
MATERIAL = 0.02
#: the held-out RMSE a nonlinear effect must remove beyond the gain-corrected nominal (share of its RMSE)
MATERIAL_NONLINEAR = 0.05
#: and by how much it must beat the other nonlinear effect (share of the gain-corrected RMSE)
MARGIN = 0.02
#: nonlinear distortion is detected when the non-excited lines stand this far above the noise on an output
DISTORTION_DB = 6.0
BANDS_HZ = ((0.0, 50.0), (50.0, 300.0), (300.0, 1000.0), (1000.0, 3000.0))


def _gain_model(G: DiscreteStateSpace, g) -> DiscreteStateSpace:
    g = np.asarray(g, dtype=float)
    return DiscreteStateSpace(G.A, G.B * g[None, :], G.C, G.D * g[None, :])


def spectra(rec: MimoRecord):
    """The outputs' DFT (F, ny, R, P) and the noise's power per line and output (F, ny): what differs between
    the last two periods, |Y_P - Y_(P-1)|^2 / 2 averaged over realisations (None with one period)."""
    Y = np.fft.rfft(rec.y, axis=0)                                  # (F, ny, R, P)
    noise = np.mean(np.abs(Y[..., -1] - Y[..., -2]) ** 2 / 2, axis=2) if rec.y.shape[3] > 1 else None
    return Y, noise


def noise_and_distortion(rec: MimoRecord, fs: float, lines) -> dict:
    """Steps 1-2 (the nominal aside): the noise per output and the non-excited lines' level over it."""
    if rec.y.shape[3] < 2:
        raise DataError("the noise is measured between periods: the records need at least 2 periods")
    N = rec.y.shape[0]
    Y, noise = spectra(rec)
    sig = np.mean(np.abs(Y[..., -1]) ** 2, axis=2)                  # (F, ny)
    f = np.fft.rfftfreq(N, 1.0 / fs)
    non = np.ones(f.size, dtype=bool)
    non[0] = False
    non[np.asarray(lines)] = False
    if N % 2 == 0:
        non[-1] = False                                             # Nyquist: a real line of its own
    out = {"noise_rms_per_output": (np.sqrt(2 * noise[1:].sum(0)) / N).tolist(),
           "non_excited_lines": int(non.sum()),
           "non_excited_band_hz": [float(f[non].min()), float(f[non].max())] if non.any() else None}
    if non.sum() >= 8:
        db = 10 * np.log10(sig[non].mean(0) / noise[non].mean(0))
        out["distortion_db_above_noise"] = db.tolist()
        out["distortion_detected"] = bool(np.max(db) > DISTORTION_DB)
    else:
        out["distortion_db_above_noise"] = None
        out["distortion_detected"] = None
    out["excited_db_above_noise"] = (10 * np.log10(sig[lines].mean(0) / noise[lines].mean(0))).tolist()
    return out


def residual_bands(G, rec: MimoRecord, fs: float, lines) -> list:
    """The nominal's residual power over the noise at the excited lines, per band (dB, per output)."""
    N = rec.y.shape[0]
    Gk = G.frequency_response(2 * np.pi * np.asarray(lines) / N)
    Y = np.fft.fft(rec.y[:, :, :, -1], axis=0)[lines]
    U = np.fft.fft(rec.u[:, :, :, -1], axis=0)[lines]
    E = np.mean(np.abs(Y - Gk @ U) ** 2, axis=2)                    # (K, ny)
    _, noise = spectra(rec)
    f = np.asarray(lines) * fs / N
    out = []
    for a, b in BANDS_HZ:
        s = (f >= a) & (f < b)
        if s.any():
            out.append({"band_hz": [a, b], "residual_db_above_noise": (10 * np.log10(E[s].mean(0) / noise[lines][s].mean(0))).tolist(),
                        "share_of_residual": (E[s].sum(0) / E.sum(0)).tolist()})
    return out


def amplitude_dependence(G, rec: MimoRecord, fs: float, lines, order: int, reference=None) -> dict:
    """Step 3: per band, the one input-side matrix M that takes the reference FRM to the record's, in the
    least-squares sense over the band's lines (M = (sum G^H G)^-1 sum G^H G_rec: pooled, so a line where
    G is near-singular does not dominate); the reference is the FRM measured on ``reference`` (the records
    the nominal was identified on: measurement against measurement) or else the nominal's response (which
    then carries the nominal's own misfit too); and the record's own BLA modes against the nominal's."""
    N = rec.u.shape[0]
    w = 2 * np.pi * np.asarray(lines) / N
    Gr = frm(rec.u, rec.y, lines)
    if reference:
        u, y = np.concatenate([r.u for r in reference], axis=2), np.concatenate([r.y for r in reference], axis=2)
        Gn = frm(u, y, lines)
    else:
        Gn = G.frequency_response(w)
    f = np.asarray(lines) * fs / N
    bands = []
    for a, b in BANDS_HZ:
        s = (f >= a) & (f < b)
        if not s.any():
            continue
        GH = np.conj(np.swapaxes(Gn[s], 1, 2))
        M = np.linalg.solve(np.sum(GH @ Gn[s], axis=0), np.sum(GH @ Gr[s], axis=0))
        off = M - np.diag(np.diag(M))
        rel = float(np.linalg.norm(Gr[s] - Gn[s]) / np.linalg.norm(Gn[s]))
        bands.append({"band_hz": [a, b], "diagonal_gain": np.abs(np.diag(M)).tolist(),
                      "diagonal_phase_rad": np.angle(np.diag(M)).tolist(),
                      "largest_off_diagonal": float(np.abs(off).max()), "frm_change": rel})
    modes = []
    try:
        own = fit_linear([rec], lines, order)
        mn, mr = _modes(G, fs), _modes(own, fs)
        for fn, z in mn:
            if fn < 1.0 or fn > f.max() or not mr:
                continue
            k = int(np.argmin([abs(x[0] - fn) for x in mr]))
            if abs(mr[k][0] - fn) < 0.03 * fn:
                modes.append({"nominal_hz": fn, "record_hz": mr[k][0], "shift_percent": 100 * (mr[k][0] / fn - 1),
                              "nominal_damping": z, "record_damping": mr[k][1]})
    except DataError:
        pass
    return {"against": "measured reference FRM" if reference else "nominal model's response", "bands": bands,
            "modes": modes}


def _modes(G, fs) -> list:
    lam = np.linalg.eigvals(G.A)
    lam = lam[(np.imag(lam) > 1e-9) & (np.abs(lam) > 1e-12)]
    s = np.log(lam) * fs
    return sorted((float(abs(x) / (2 * np.pi)), float(-x.real / abs(x))) for x in s)


def _split(rec: MimoRecord, nu: int):
    R = rec.u.shape[2]
    if R < 2 * nu:
        raise DataError(f"with no held-out records the {R} realisations are split in two, which needs at least {2 * nu}")
    h = (R // nu // 2) * nu
    return (MimoRecord(rec.u[:, :, :h], rec.y[:, :, :h], rec.name + " (fitted realisations)"),
            MimoRecord(rec.u[:, :, h:], rec.y[:, :, h:], rec.name + " (held-out realisations)"))


def _per_realisation(model, recs, fs: float, f_band: float, n_init: int = 100):
    """Per held-out realisation: the benchmark's figure (its mean over realisations is the figure), and the
    RMSE of the error's part below ``f_band`` (the last period's DFT lines below it, periodic steady
    state), outputs averaged."""
    full, band = [], []
    for r in recs:
        e = score(model, r)["y_pred"] - r.y
        full += list(np.sqrt(np.mean(e[n_init:] ** 2, axis=0)).mean(axis=(0, 2)))       # (ny, R, P) -> per R
        E = np.fft.rfft(e[:, :, :, -1], axis=0)
        E[np.fft.rfftfreq(e.shape[0], 1.0 / fs) >= f_band] = 0
        band += list(np.sqrt(np.mean(np.fft.irfft(E, n=e.shape[0], axis=0) ** 2, axis=0)).mean(axis=0))
    return np.array(full), np.array(band)


def _fit_band(G, fs: float, lines, N: int) -> float:
    """Where an actuator-side description holds: below half the nominal's lowest lightly damped mode (the
    stage is quasi-static there and its FRM follows the actuators' strokes), at most the excitation's band."""
    top = float(lines[-1] * fs / N)
    light = [fn for fn, z in _modes(G, fs) if z < 0.3 and fn > 0]
    return min(0.5 * min(light), top) if light else top


def sine_loop(bank: PlayHysteresisBank, j: int, amplitude: float, n: int = 400):
    """Actuator j's loop: (u_j, h_j(u) - u_j) over the second of two periods (n samples each) of a sine of
    ``amplitude`` V from rest, starting at u = 0 rising."""
    u = np.zeros((2 * n, bank.nu))
    u[:, j] = amplitude * np.sin(2 * np.pi * np.arange(2 * n) / n)
    bank.reset()
    v = bank.run(u)
    return u[n:, j], v[n:, j] - u[n:, j]


def loop_width(bank: PlayHysteresisBank, j: int, amplitude: float, n: int = 400) -> float:
    """The width (V, at u = 0) of actuator j's loop h_j(u) - u for a sine of ``amplitude`` V."""
    _, h = sine_loop(bank, j, amplitude, n)
    return float(abs(h[0] - h[n // 2]))                         # rising through 0 and falling through 0


def diagnose_mimo(records, nominal, fs: float, heldout=None, thresholds=None, order: int | None = None,
                  reference=None, um_per_unit: float = 1.0, fit_band_hz: float | None = None) -> dict:
    """Steps 1-5 (module docstring) on ``records`` (fitted) against ``nominal`` (a DiscreteStateSpace, or a
    series whose last block is one); ``heldout``: records for the scores (default: a split of the fitted
    realisations); ``reference``: the records the nominal was identified on (for step 3); ``fit_band_hz``:
    the band the effects are fitted and judged in (default ``_fit_band``).  Returns the
    report dict (RMSE in the records' unit; the verdict's text in µm, ``um_per_unit`` of it); ``report["_augmented"]`` is the model with the named effect."""
    G = nominal.blocks[-1] if isinstance(nominal, Series) else nominal
    if not isinstance(G, DiscreteStateSpace):
        raise DataError("the nominal must be a linear MIMO model (its last block a state_space)")
    if isinstance(nominal, Series) and any(isinstance(b, PlayHysteresisBank) for b in nominal.blocks):
        raise DataError("the nominal already has actuator hysteresis: this catalog is for nominals that lack one")
    records = list(records)
    nu = G.nu
    for r in records + list(heldout or []):
        if r.u.shape[1] != nu or r.y.shape[1] != G.ny:
            raise DataError(f"{r.name}: {r.u.shape[1]} inputs and {r.y.shape[1]} outputs, the nominal {nu} and {G.ny}")
    lines = excited_lines_of(records)
    order = G.n if order is None else order
    rep = {"effects_tried": list(EFFECTS), "fs_hz": fs, "lines": [int(lines[0]), int(lines[-1]), int(lines.size)]}
    rep["noise"] = [noise_and_distortion(r, fs, lines) for r in records]
    rep["residual_bands"] = [residual_bands(G, r, fs, lines) for r in records]
    for r in reference or []:
        if r.u.shape[0] != records[0].u.shape[0]:
            raise DataError(f"{r.name}: the reference's period ({r.u.shape[0]}) differs from the records' ({records[0].u.shape[0]})")
    rep["amplitude_dependence"] = [amplitude_dependence(G, r, fs, lines, order, reference) for r in records]
    if heldout:
        fit_recs, ho = records, list(heldout)
        rep["heldout"] = "records"
    else:
        pairs = [_split(r, nu) for r in records]
        fit_recs, ho = [p[0] for p in pairs], [p[1] for p in pairs]
        rep["heldout"] = "realisations"
    f_band = _fit_band(G, fs, lines, records[0].u.shape[0]) if fit_band_hz is None else float(fit_band_hz)
    N = records[0].u.shape[0]
    fit_lines = lines[lines * fs / N < f_band]
    if fit_lines.size < 8:
        raise DataError(f"{fit_lines.size} excited lines below {f_band:g} Hz: too few to fit an actuator-side effect")
    rep["fit_band_hz"] = [0.0, f_band]
    r_th = default_thresholds(fit_recs) if thresholds is None else np.asarray(thresholds, dtype=float)
    bank0 = PlayHysteresisBank(r_th, np.zeros((nu, r_th.size)))
    ops = {}

    def plays(u):
        if id(u) not in ops:
            ops[id(u)] = play_outputs(bank0, u)
        return ops[id(u)]

    # each nonlinear effect carries the gain too (so it is judged beyond the gain-corrected nominal); the
    # hysteresis' play operators have positive weights (loops that turn as a piezo's do)
    basis = {"gain": lambda u: u[..., None], "static_nonlinearity": lambda u: np.stack([u, u ** 3, u ** 5], axis=-1),
             "hysteresis": lambda u: np.concatenate([u[..., None], plays(u)], axis=-1)}
    lower = {"hysteresis": np.r_[-np.inf, np.zeros(r_th.size)]}
    base_full, base_ho = _per_realisation(G, ho, fs, f_band)
    base = float(base_ho.mean())
    cands = {}
    for name in EFFECTS:
        W, left = fit_input_weights(G, fit_recs, fit_lines, basis[name], lower=lower.get(name))
        if name == "gain":
            model, params = _gain_model(G, 1 + W[:, 0]), {"gain_factor": (1 + W[:, 0]).tolist()}
        elif name == "static_nonlinearity":
            g = 1 + W[:, 0]
            c = W[:, 1:] / g[:, None]
            model = Series([OddPolynomialBank(c), _gain_model(G, g)])
            params = {"a3_per_V2": c[:, 0].tolist(), "a5_per_V4": c[:, 1].tolist(), "gain_factor": g.tolist()}
        else:
            # v = g u + sum w F[u] = g (u + sum (w / g) F[u]): the gain g goes into the linear block
            g = 1 + W[:, 0]
            model = Series([PlayHysteresisBank(r_th, W[:, 1:] / g[:, None]), _gain_model(G, g)])
            params = {"thresholds_V": r_th.tolist(), "weights": (W[:, 1:] / g[:, None]).tolist(), "gain_factor": g.tolist()}
        full, per = _per_realisation(model, ho, fs, f_band)
        cands[name] = {"_per_ho": per, "effect": name, "heldout_rmse": float(per.mean()), "improvement": 1 - float(per.mean()) / base,
                       "heldout_rmse_full_band": float(full.mean()),
                       "improvement_full_band": 1 - float(full.mean()) / float(base_full.mean()),
                       "improves_every_realisation": bool(np.all(per < base_ho)), "fitted_residual_left": left,
                       "params": params, "_model": model}
    gain = cands["gain"]
    for c in cands.values():                 # beyond the gain-corrected nominal
        c["improvement_over_gain"] = 1 - c["heldout_rmse"] / gain["heldout_rmse"]
        c["_per"] = c.pop("_per_ho")
    nl = sorted((cands[n] for n in EFFECTS if n != "gain"), key=lambda c: c["heldout_rmse"])
    best, second = nl[0], nl[1]
    nonlinear = (best["improvement_over_gain"] > MATERIAL_NONLINEAR and bool(np.all(best["_per"] < gain["_per"]))
                 and (second["heldout_rmse"] - best["heldout_rmse"]) / gain["heldout_rmse"] > MARGIN)
    misfit = gain["improvement"] > MATERIAL and gain["improves_every_realisation"]
    named = best if nonlinear else (gain if misfit else None)
    rep["nominal_heldout_rmse"] = base
    rep["nominal_heldout_rmse_full_band"] = float(base_full.mean())
    rep["candidates"] = [{k: v for k, v in c.items() if not k.startswith("_")}
                         for c in sorted(cands.values(), key=lambda c: c["heldout_rmse"])]
    rep["detectability"] = {c["effect"]: {"improvement_over_gain": c["improvement_over_gain"],
                                          "material": MATERIAL_NONLINEAR,
                                          "detected": bool(c is best and nonlinear)} for c in nl}
    finding = None
    if named is not None:
        finding = {"effect": named["effect"], "heldout_rmse_before": base, "heldout_rmse_after": named["heldout_rmse"],
                   "improvement": named["improvement"], "heldout_rmse_full_band_before": float(base_full.mean()),
                   "heldout_rmse_full_band_after": named["heldout_rmse_full_band"], "params": named["params"]}
        if named["effect"] == "hysteresis":
            bank = named["_model"].blocks[0]
            acts = []
            for j in range(nu):
                Wj = bank.W.copy()
                Wj[j] = 0
                without = float(_per_realisation(Series([PlayHysteresisBank(r_th, Wj), named["_model"].blocks[1]]), ho,
                                                 fs, f_band)[1].mean())
                amp = float(max(np.max(np.abs(r.u[:, j])) for r in fit_recs))
                acts.append({"actuator": j + 1, "loop_width_V": loop_width(bank, j, amp), "at_amplitude_V": amp,
                             "heldout_loss_without": without - named["heldout_rmse"],
                             "heldout_share": (without - named["heldout_rmse"]) / max(base - named["heldout_rmse"], 1e-300)})
            finding["actuators"] = acts
            finding["named_actuators"] = [a["actuator"] for a in acts if a["heldout_share"] > 0.1]
        if named["effect"] != "gain":       # a gain misfit is the nominal's own: re-identify it, add nothing
            rep["_augmented"] = named["_model"]
    rep["finding"] = finding
    rep["verdict"] = _verdict(rep, nl, gain, base, um_per_unit)
    return rep


def _verdict(rep, nl, gain, base, k) -> str:
    dist = [n.get("distortion_db_above_noise") for n in rep["noise"]]
    dist_txt = "; ".join(f"{max(d):.1f} dB above the noise at the non-excited lines" for d in dist if d is not None)
    f = rep["finding"]
    band = f"below {rep['fit_band_hz'][1]:.4g} Hz"
    beyond = ", ".join(f"{c['effect']} {100 * c['improvement_over_gain']:.2g} %" for c in nl)
    if f is None or f["effect"] == "gain":
        s = ("no actuator-side nonlinearity is detected: beyond a gain correction the held-out RMSE " + band
             + f" falls by {beyond} (detection needs {100 * MATERIAL_NONLINEAR:.0f} %)")
        if f is not None:
            s += ("; the nominal's actuator gains are off by " + ", ".join(f"{100 * (g - 1):+.2g} %" for g in f["params"]["gain_factor"])
                  + f" in that band (held-out {base * k:.4g} -> {f['heldout_rmse_after'] * k:.4g} um), a linear misfit of "
                  "the nominal's own (re-identify it; no effect is added)")
    else:
        s = (f"the nominal leaves out {f['effect']}: held-out RMSE {band} {base * k:.4g} -> {f['heldout_rmse_after'] * k:.4g} "
             f"um ({100 * f['improvement']:.2g} % less; beyond the gain correction alone: {beyond})")
        if f["effect"] == "hysteresis":
            s += "; at actuator(s) " + ", ".join(str(a) for a in f["named_actuators"]) + " (loop widths " + ", ".join(
                f"{a['loop_width_V']:.3g} V at {a['at_amplitude_V']:.2g} V" for a in f["actuators"]) + ")"
    if f is not None:
        s += (f"; the benchmark's full-band figure {f['heldout_rmse_full_band_before'] * k:.4g} -> "
              f"{f['heldout_rmse_full_band_after'] * k:.4g} um")
    if dist_txt:
        s += f"; nonlinear distortion: {dist_txt}"
    shifts = [m["shift_percent"] for a in rep["amplitude_dependence"] for m in a["modes"]]
    if shifts and max(abs(x) for x in shifts) > 0.3:
        s += (f"; what remains: the modes move with the level ({min(shifts):+.2g} .. {max(shifts):+.2g} %), which no "
              "actuator-side effect holds")
    return s


__all__ = ["EFFECTS", "amplitude_dependence", "diagnose_mimo", "loop_width", "noise_and_distortion",
           "residual_bands", "sine_loop", "spectra"]
