format: piezo-model/1
name: seed004-dea-stage
sample_rate_hz: 1000.0
seed: 41
units: {input: kV, output: mm}
output_range: [0.0, 1.8]
blocks:
- {type: maxwell_stress, v_ref: 5.0}
- type: one_sided_hysteresis
  thresholds: [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5]
  weights: [0.1016, 0.0678, 0.0474, 0.0339, 0.0203, 0.0136, 0.0068, 0.0068, 0.0034]
  linear: 0.1355
- {type: linear, name: dea_dynamics, num: [2394214.8], den: [1.0, 68.577388, 4171.6263, 120951.12, 2394214.8]}
- {type: creep, gains: [0.03, 0.04], time_constants_s: [1.0, 10.0]}
- {type: sensor, noise_std_um: 0.002}
limits:
  input_v: [0.0, 5.0]
provenance: 'Simulated seed-004 dielectric-elastomer actuator (a VHB cone DEA with a load mass, seed 004 §III-IV), written
  for issue 13; the paper prints no plant parameters, only Figs. 4-7 and the text. Units kV -> mm (the limits'' *_v and
  v_ref are kV; sensor noise_std_um is in the output unit, mm). Hammerstein: maxwell_stress (the quadratic electrostatic
  drive V^2 / 5 kV, which makes the loop asymmetric), then a one-sided hysteresis (9 one-sided plays over 0.5-4.5
  kV-equivalent and a linear part, 1.77 mm at 5 kV, loop width 16 % of the stroke at mid-range; its loops meet the
  origin: an elastomer has no remanent strain at 0 V, where a symmetric PI would leave 0.22 mm; written apart from the
  one-sided MPI model fitted to it, core/blocks/effects.py), then linear dynamics peaking near 6 Hz (+2.7 dB) and down 12 dB at 10 Hz (Fig. 7b: 1.20 mm at 6 Hz,
  0.22 mm at 10 Hz against 0.88 mm quasi-static; the text''s "6 dB" contradicts the figure, and no single second order
  gives both, so a resonance at 7.12 Hz, damping 0.225, times a second order at 5.51 Hz, damping 0.7, fitted to the two
  points), creep 3 % at 1 s and 4 % at 10 s (visible in the first cycles of a biased sine, seed 004 §I), 2 um rms noise.'
