"""Seed 000's measured results (Yuan et al., Micromachines 2023, 14, 2009, §4), transcribed as printed.

Source: /work/shared/seeds/000_ded1629d9334cce2.txt (the seed text), section 4 "Experimental
Verifications":

* Table 3 "Statistics on the hysteresis compensation and trajectory tracking performances": RMSE (µm)
  / MAE (µm) per trajectory (sinusoidal, triangular), controller and frequency.  FB only where the paper
  has it (50 and 100 Hz; "it is very difficult to tune the gains of the PID in FB. As a result, FB is
  not included in Figure 10" — the cells above 100 Hz are printed as "/").
* Table 4 "The hysteresis width using different control methods (Unit: µm)": the width of the
  desired–actual curve perpendicular to the 45° line, sinusoidal trajectories (Fig. 12), 100–1500 Hz.
* Table 5 "Root mean square errors at different temperatures (Unit: µm)": FF+PID+UKF, 500 and 1000 Hz
  sinusoidal trajectories at 25, 35 and 50 °C (Fig. 13).

Oddities of the printed tables, kept as printed (not "corrected"):

* Table 3, sinusoidal, FF+PID, 50 Hz: RMSE 0.0582 < MAE 0.0663, which no error signal can give
  (RMSE >= MAE always); one of the two is misprinted.  ``PRINTED_ODDITIES`` lists it.
* Table 3, sinusoidal, FF+PID and FF+PID+UKF are lower at 1200 Hz than at 1000 Hz (0.2124 < 0.2452,
  0.1813 < 0.1893) — as printed.
* Table 5's 25 °C column repeats Table 3's sinusoidal FF+PID+UKF cells at 500 and 1000 Hz
  (0.0909, 0.1893), i.e. Table 3 was measured at 25 °C.
"""
from __future__ import annotations

TRAJECTORIES = ("sine", "triangle")               # "Sinusoidal", "Triangular" in the paper
CONTROLLERS = ("FB", "FF", "FF+PID", "FF+PID+UKF")
FREQUENCIES_HZ = (50, 100, 500, 1000, 1200, 1500)
FB_FREQUENCIES_HZ = (50, 100)                    # FB only where the paper has it

# Table 3: (trajectory, controller) -> {frequency_hz: (rmse_um, mae_um)}
TABLE3 = {
    ("sine", "FB"): {50: (0.2311, 0.2042), 100: (0.3466, 0.3062)},
    ("sine", "FF"): {50: (0.2255, 0.1972), 100: (0.2605, 0.2308), 500: (0.3783, 0.3268),
                     1000: (0.5178, 0.4405), 1200: (0.5630, 0.4912), 1500: (0.6391, 0.5339)},
    ("sine", "FF+PID"): {50: (0.0582, 0.0663), 100: (0.0880, 0.0694), 500: (0.1691, 0.1414),
                         1000: (0.2452, 0.2064), 1200: (0.2124, 0.1785), 1500: (0.3446, 0.2699)},
    ("sine", "FF+PID+UKF"): {50: (0.0096, 0.0078), 100: (0.0172, 0.0141), 500: (0.0909, 0.0764),
                             1000: (0.1893, 0.1583), 1200: (0.1813, 0.1473), 1500: (0.2914, 0.2420)},
    ("triangle", "FB"): {50: (0.3312, 0.3059), 100: (0.4497, 0.4030)},
    ("triangle", "FF"): {50: (0.2846, 0.2260), 100: (0.2890, 0.2423), 500: (0.4313, 0.3665),
                         1000: (0.5957, 0.4910), 1200: (0.5981, 0.5025), 1500: (0.6980, 0.5713)},
    ("triangle", "FF+PID"): {50: (0.0587, 0.0485), 100: (0.0884, 0.0755), 500: (0.2035, 0.1761),
                             1000: (0.3932, 0.3136), 1200: (0.4393, 0.3464), 1500: (0.6596, 0.5356)},
    ("triangle", "FF+PID+UKF"): {50: (0.0113, 0.0087), 100: (0.0196, 0.0146), 500: (0.1842, 0.1548),
                                 1000: (0.3539, 0.2816), 1200: (0.3821, 0.3189), 1500: (0.5118, 0.4011)},
}

# Table 4: controller -> {frequency_hz: hysteresis width (µm)}, sinusoidal trajectories
TABLE4_FREQUENCIES_HZ = (100, 500, 1000, 1200, 1500)
TABLE4 = {
    "FF": {100: 0.5400, 500: 0.8852, 1000: 1.1889, 1200: 1.2198, 1500: 1.2992},
    "FF+PID": {100: 0.2488, 500: 0.4396, 1000: 0.6982, 1200: 0.7096, 1500: 1.2121},
    "FF+PID+UKF": {100: 0.0644, 500: 0.2492, 1000: 0.6124, 1200: 0.6264, 1500: 0.8146},
}

# Table 5: frequency_hz -> {temperature_c: RMSE (µm)}, FF+PID+UKF, sinusoidal trajectories
TABLE5_CONTROLLER = "FF+PID+UKF"
TABLE5_TRAJECTORY = "sine"
TABLE5_TEMPERATURES_C = (25, 35, 50)
TABLE5 = {
    500: {25: 0.0909, 35: 0.1172, 50: 0.1361},
    1000: {25: 0.1893, 35: 0.1968, 50: 0.2034},
}

PRINTED_ODDITIES = [
    ("table3", "sine", "FF+PID", 50, "RMSE 0.0582 < MAE 0.0663 as printed (impossible: RMSE >= MAE)"),
]


def table3_cells():
    """Every printed Table 3 cell: (trajectory, controller, frequency_hz, rmse_um, mae_um)."""
    for traj in TRAJECTORIES:
        for ctl in CONTROLLERS:
            for f, (rmse, mae) in TABLE3[(traj, ctl)].items():
                yield traj, ctl, f, rmse, mae


def paper_table3(trajectory: str, controller: str, frequency_hz: float):
    """(rmse_um, mae_um) as printed, or None where the paper has no cell (FB above 100 Hz)."""
    return TABLE3.get((trajectory, controller), {}).get(int(frequency_hz)) if float(frequency_hz).is_integer() else None
