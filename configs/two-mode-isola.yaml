# Two modes near 3:1 (20 and 61 Hz) with a hardening cubic at the drive point: as the first
# mode's backbone bends up, its third harmonic meets the second mode and the force along the
# backbone falls again past the interaction. Between 0.1056 N (a minimum of the response surface
# at 20.73 Hz: an isola is born) and 0.1205 N (a saddle at 20.45 Hz: it joins the main branch)
# the FRC has an isola above the main resonance (docs: Modal interactions and isolas); at 0.11 N it
# spans 20.585-20.955 Hz and 0.88-1.17 mm. The model's side is measured; the S-curve grid below
# (0.15 Hz apart across the interaction) is the campaign for the manifold.
name: two-mode-isola
system:
  modes:
    - {natural_frequency: 20.0, damping_ratio: 0.002, modal_mass: 1.0}
    - {natural_frequency: 61.0, damping_ratio: 0.005, modal_mass: 1.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 1.4e9}}
controller: {kp: 0.0, kd: 60.0}
strategy:
  type: stepped
  amplitude_start: 2.0e-5
  amplitude_stop: 1.6e-3
  amplitude_step: 4.0e-5
experiment:
  frequencies: {start: 19.65, stop: 21.60, num: 14}
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-isola.h5
