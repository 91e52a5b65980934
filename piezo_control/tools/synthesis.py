"""Seed 002's two-degree-of-freedom H∞ controller (§4.2–4.3): the generalised plant of Eq. 25, its
synthesis by python-control's ``hinfsyn`` (slycot), and the closed loop's norms against Table 3.

The generalised plant (Eq. 25), built with ``control.interconnect`` from its blocks::

    z1 = W_e (y - y_d),  z2 = W_u u_h,  e1 = y_d,  e2 = y,  y = G u_h + d

with inputs [y_d, d] (exogenous) and u_h (control), and the controller u_h = K [e1; e2] = K1 y_d + K2 y
(the paper's sign convention: positive feedback, S_o = (1 - G K2)^-1, S_i = (1 - K2 G)^-1).  The closed
loop is Eq. 26's T_l(P, K); ``hinfsyn`` returns the controller, the closed loop and γ = ||T_l||∞.
``mixsyn``/``augw`` build one-degree-of-freedom problems only, hence the hand-built P.

Table 3's constraints (measured on a frequency grid, ``constraints``): ||S_o||∞ < 6 dB; |S_o| below
-23 dB at low frequency (we take 1 Hz: the paper's reference signals are 0–25 Hz and its W_e's DC gain
is 23 dB); |S_i K1| and |K2 S_o| below 20 dB.  Table 4's coefficients are garbled (as printed they make
K2 ≡ 1): γ, the orders and the constraints are compared instead.

Measured (``test_seed002_models``): γ = 0.9815 (paper 0.984), controller order 6 (G 4, W_e 1, W_u 1; the
paper's K1, K2 are 7th order), ||S_o||∞ = 0.37 dB at 2.35 kHz (paper 0.077 dB), |S_o| = -25.7 dB at 1 Hz,
|S_i K1| and |K2 S_o| peak at 0.54 dB (paper 1.427 dB for K2 S_o).  The synthesised K1 is exactly -K2:
in Eq. 25, y_d and d enter z1 only as W_e (d - y_d) and the measurements are y_d and y = G u + d, so
nothing separates a reference from a disturbance and this P's H∞ optimum is the error feedback u = K2 (y
- y_d).  Its tracking |S_o G K1| is 0.951 at 1 Hz: W_e's DC gain (23 dB) allows a 7 % error there.

References: seed 002 Eqs. 21–30, Tables 2–3; S. Skogestad and I. Postlethwaite, *Multivariable Feedback
Control* (2005), §3.8 (the generalised plant, the LFT).
"""
from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import control as ct
import numpy as np
import yaml
from scipy import signal

from piezo_control.core.modelfile import ModelFileError, cascade_tf, load_spec

#: seed 002 Eq. 1 (the P-752 stage's linear dynamics, V -> µm) and Eqs. 29–30 (the weights)
G_NUM, G_DEN = [5095.0, 1.2e8, 7e11, 4.65e15], [1.0, 9501.0, 2.44e8, 1.3e12, 5.2e15]
WE_NUM, WE_DEN = [0.505, 248.4], [1.0, 17.59]
WU_NUM, WU_DEN = [50.0, 3936.0], [1.0, 42800.0]
PAPER_GAMMA = 0.984


def generalised_plant(G, We, Wu):
    """P of Eq. 25 (inputs y_d, d, u_h; outputs z1, z2, e1, e2) from the three SISO systems."""
    g = ct.ss(G, inputs="u", outputs="yg", name="G")
    we = ct.ss(We, inputs="ev", outputs="z1", name="We")
    wu = ct.ss(Wu, inputs="u", outputs="z2", name="Wu")
    blocks = [g, we, wu,
              ct.summing_junction(inputs=["yg", "d"], output="y", name="plus_d"),
              ct.summing_junction(inputs=["y", "-yd"], output="ev", name="error"),
              ct.summing_junction(inputs=["yd"], output="e1", name="reference")]
    return ct.interconnect(blocks, inplist=["yd", "d", "u"], outlist=["z1", "z2", "e1", "y"], name="P")


def synthesise(G=None, We=None, Wu=None) -> dict:
    """The 2-DOF H∞ controller for G with weights We, Wu (default: seed 002's).  Returns ``K`` (ss, 1 x 2:
    [K1, K2]), ``K1``, ``K2`` (ss), ``gamma``, ``closed_loop``, ``order``, ``synthesis_s``."""
    G = ct.tf(G_NUM, G_DEN) if G is None else G
    We = ct.tf(WE_NUM, WE_DEN) if We is None else We
    Wu = ct.tf(WU_NUM, WU_DEN) if Wu is None else Wu
    P = generalised_plant(G, We, Wu)
    t0 = time.perf_counter()
    K, CL, gamma, _ = ct.hinfsyn(P, 2, 1)
    dt = time.perf_counter() - t0
    if not np.all(np.real(CL.poles()) < 0):
        raise ValueError("hinfsyn returned a closed loop that is not stable")
    K = ct.ss(K.A, K.B, K.C, K.D)
    return {"K": K, "K1": K[0, 0], "K2": K[0, 1], "gamma": float(gamma), "closed_loop": CL, "order": int(K.nstates),
            "synthesis_s": dt, "G": G, "We": We, "Wu": Wu}


def loop_functions(res: dict, f_hz) -> dict:
    """S_o, T (= S_o G K1, the reference -> output), S_i K1, K2 S_o, K1 and K2 at the frequencies f_hz."""
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    fr = lambda sys: np.atleast_1d(np.squeeze(sys(s)))       # noqa: E731
    g, k1, k2 = fr(res["G"]), fr(res["K1"]), fr(res["K2"])
    So = 1.0 / (1.0 - g * k2)
    Si = 1.0 / (1.0 - k2 * g)
    return {"So": So, "T": So * g * k1, "SiK1": Si * k1, "K2So": k2 * So, "K1": k1, "K2": k2,
            "We": fr(res["We"]), "Wu": fr(res["Wu"])}


def db(x) -> np.ndarray:
    return 20.0 * np.log10(np.abs(x))


def constraints(res: dict, f_lo: float = 1.0, f_hi: float = 1e5, n: int = 4000) -> dict:
    """Table 3 measured on a log grid f_lo..f_hi (plus the peaks' frequencies): values in dB and whether
    each holds; and Eq. 28's per-function bounds |S_o G K1 - 1| < 1/|W_e|, |S_o| < 1/|W_e|, |S_i K1| <
    1/|W_u|, |K2 S_o| < 1/|W_u| (their worst margin in dB, negative: below the template)."""
    f = np.logspace(math.log10(f_lo), math.log10(f_hi), n)
    L = loop_functions(res, f)
    so_peak = float(db(L["So"]).max())
    out = {"So_peak_db": so_peak, "So_peak_hz": float(f[int(np.argmax(np.abs(L["So"])))]),
           "So_low_db": float(db(L["So"])[0]), "SiK1_peak_db": float(db(L["SiK1"]).max()),
           "K2So_peak_db": float(db(L["K2So"]).max()), "T_low": float(abs(L["T"][0]))}
    out["holds"] = {"||So||inf < 6 dB": so_peak < 6.0, "|So| < -23 dB at low frequency": out["So_low_db"] < -23.0,
                    "|Si K1| < 20 dB": out["SiK1_peak_db"] < 20.0, "|K2 So| < 20 dB": out["K2So_peak_db"] < 20.0}
    we, wu = np.abs(L["We"]), np.abs(L["Wu"])
    out["template_margin_db"] = {
        "So G K1 - 1 vs 1/We": float(db((L["T"] - 1.0) * we).max()), "So vs 1/We": float(db(L["So"] * we).max()),
        "Si K1 vs 1/Wu": float(db(L["SiK1"] * wu).max()), "K2 So vs 1/Wu": float(db(L["K2So"] * wu).max())}
    return out


def discretise(K, fs: float) -> tuple:
    """(A, B, C, D) of the controller K (ss) by Tustin at fs (scipy.signal.cont2discrete, 'bilinear'):
    the discrete response at f is the continuous one at (2 fs / 2 pi) tan(pi f / fs) (a test)."""
    A, B, C, D, _ = signal.cont2discrete((K.A, K.B, K.C, K.D), 1.0 / float(fs), method="bilinear")
    return A, B, C, D


def model_dynamics(model) -> "ct.TransferFunction":
    """The model file's linear dynamics (every linear block, in order) as one transfer function."""
    spec = load_spec(model)
    num, den = cascade_tf(tuple(spec.lead_systems) + tuple(spec.after_systems))
    if den.size < 2:
        raise ValueError(f"{spec.path}: no linear dynamics to design for")
    return ct.tf(num, den)


def controller_document(res: dict, fs: float, source: str) -> dict:
    """The ``piezo-controller/1`` document of a synthesis, discretised at fs."""
    A, B, C, D = discretise(res["K"], fs)
    c = constraints(res)
    lst = lambda m: [[float(v) for v in row] for row in np.atleast_2d(m)]    # noqa: E731
    return {"format": "piezo-controller/1", "type": "hinf_2dof", "sample_rate_hz": float(fs),
            "discretisation": "tustin", "A": lst(A), "B": lst(B), "C": lst(C), "D": lst(D),
            "gamma": float(res["gamma"]), "order": int(res["order"]),
            "continuous": {"A": lst(res["K"].A), "B": lst(res["K"].B), "C": lst(res["K"].C), "D": lst(res["K"].D)},
            "table3": {k: (float(v) if isinstance(v, float) else v) for k, v in c.items()},
            "provenance": (f"piezo-synthesize hinf (piezo_control/tools/synthesis.py): seed 002's 2-DOF H-infinity "
                           f"controller for {source}, weights W_e = (0.505 s + 248.4)/(s + 17.59), W_u = (50 s + "
                           f"3936)/(s + 42800) (Eqs. 29-30), hinfsyn: gamma {res['gamma']:.4g}; u = K1 y_d + K2 y, "
                           f"Tustin at {fs:g} Hz.")}


def tune_pi(G=None, fs: float = 20000.0, ms_max_db: float = 6.0, ks_max_db: float = 20.0,
            kp_grid=None, ki_grid=None) -> dict:
    """The PI gains of the PID-Preisach scheme, by a stated rule: Table 3's robustness budget (‖S‖∞ <
    ``ms_max_db``, ‖K S‖∞ < ``ks_max_db``), the same the H∞ design is held to, and within it the largest
    integral gain (which sets |S| at the references' low frequencies, |S| ≈ ω / (ki G(0))).  The loop is
    the graph's: the PID law of ``core/laws/controllers.py`` (u = kp e + ki T Σ_{i<k} e_i) on G's ZOH
    discretisation at ``fs`` (a reading responds to the commands before it).  No derivative: G's
    2.2 kHz mode is +6.7 dB, and a D term's gain there only spends the budget.  The paper's PID ([31],
    incremental, tuned by trial) is not printed.

    Returns ``kp``, ``ki``, ``kd`` (0), ``Ms_db``, ``KS_db``, ``S_1hz_db``."""
    G = ct.tf(G_NUM, G_DEN) if G is None else G
    T = 1.0 / float(fs)
    f = np.r_[1.0, np.logspace(0, math.log10(0.499 * fs), 3000)]
    z = np.exp(2j * np.pi * f * T)
    Gd = ct.sample_system(G, T, method="zoh")
    g = np.atleast_1d(np.squeeze(Gd(z)))
    kp_grid = np.linspace(0.0, 2.0, 81) if kp_grid is None else np.asarray(kp_grid, dtype=float)
    ki_grid = np.geomspace(10.0, 1e5, 161) if ki_grid is None else np.asarray(ki_grid, dtype=float)
    integ = T / (z - 1.0)                              # T z^-1 / (1 - z^-1)
    bn, an = (np.atleast_1d(np.squeeze(v)) for v in ct.tfdata(Gd))

    def stable(kp, ki):                                # (z - 1) A(z) + (kp (z - 1) + ki T) B(z) = 0
        char = np.polyadd(np.polymul([1.0, -1.0], an), np.polymul([kp, ki * T - kp], bn))
        return bool(np.all(np.abs(np.roots(char)) < 1.0))

    best = None
    for kp in kp_grid:
        C = kp + ki_grid[:, None] * integ[None, :]
        S = 1.0 / (1.0 + C * g[None, :])
        ms, ks = db(S).max(axis=1), db(C * S).max(axis=1)
        ok = [i for i in np.nonzero((ms < ms_max_db) & (ks < ks_max_db))[0] if stable(kp, ki_grid[i])]
        ok = np.array(ok, dtype=int)
        if ok.size:
            i = int(ok[-1])
            cand = (float(ki_grid[i]), -float(ms[i]), float(kp), float(ms[i]), float(ks[i]), float(db(S[i, 0])))
            if best is None or cand[:2] > best[:2]:
                best = cand
    if best is None:
        raise ValueError("no PI gains on the grid meet the robustness budget")
    ki, _, kp, ms, ks, s1 = best
    return {"kp": kp, "ki": ki, "kd": 0.0, "Ms_db": ms, "KS_db": ks, "S_1hz_db": s1, "fs": float(fs)}


def main(argv=None) -> int:
    """``piezo-synthesize hinf [--model MODEL.yaml] --fs HZ --out CONTROLLER.yaml``."""
    import argparse
    ap = argparse.ArgumentParser(prog="piezo-synthesize", description="Synthesise a controller offline and write "
                                 "the piezo-controller/1 file the feedback node loads (controller_file)")
    sub = ap.add_subparsers(dest="what", required=True)
    h = sub.add_parser("hinf", help="seed 002's 2-DOF H-infinity controller (Eqs. 25-30)")
    h.add_argument("--model", help="design for this model file's linear dynamics (default: seed 002's Eq. 1)")
    h.add_argument("--fs", type=float, required=True, help="the loop's sample rate (Hz) to discretise at (Tustin)")
    h.add_argument("--out", required=True, help="the controller file to write")
    a = ap.parse_args(argv)
    try:
        if not (math.isfinite(a.fs) and a.fs > 0):
            raise ValueError(f"--fs must be a positive number (got {a.fs})")
        G = model_dynamics(a.model) if a.model else None
        res = synthesise(G)
        doc = controller_document(res, a.fs, a.model or "seed 002's Eq. 1")
        write_yaml_atomic(doc, a.out)
    except (ModelFileError, ValueError, OSError, np.linalg.LinAlgError) as exc:
        print(f"piezo-synthesize: error: {exc}", file=sys.stderr)
        return 1
    c = doc["table3"]
    print(f"wrote {a.out}: gamma {res['gamma']:.4g} (paper {PAPER_GAMMA}), order {res['order']}, ||So|| "
          f"{c['So_peak_db']:.3g} dB, So(1 Hz) {c['So_low_db']:.3g} dB, |Si K1| {c['SiK1_peak_db']:.3g} dB, "
          f"|K2 So| {c['K2So_peak_db']:.3g} dB; Table 3 {'met' if all(c['holds'].values()) else 'NOT met'}")
    return 0


def write_yaml_atomic(doc: dict, path) -> None:
    """Write YAML through a temporary file and a rename: nothing half-written."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a directory")
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    try:
        tmp.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120))
        os.replace(tmp, p)
    finally:
        if tmp.exists():
            tmp.unlink()


__all__ = ["PAPER_GAMMA", "constraints", "controller_document", "db", "discretise", "generalised_plant",
           "loop_functions", "main", "model_dynamics", "synthesise", "tune_pi"]


if __name__ == "__main__":
    raise SystemExit(main())
