# A second two-mode structure near 3:1 (30 and 92 Hz, a cubic at the drive point), whose isola
# lives over a wide band of force: its model's response surface has a minimum at 31.34 Hz,
# 0.422 N (an isola is born) and a saddle at 30.81 Hz, 0.583 N (it joins the main branch). At
# 0.47 N the isola spans 31.02-31.99 Hz and 1.10-1.65 mm. Its FRC by arclength from the S-curve at
# 31.5 Hz, inside the isola's span (docs: Modal interactions and isolas).
name: two-mode-wide-isola-arclength
system:
  modes:
    - {natural_frequency: 30.0, damping_ratio: 0.003, modal_mass: 1.0}
    - {natural_frequency: 92.0, damping_ratio: 0.004, modal_mass: 1.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 2.2e9}}
controller: {kp: 0.0, kd: 60.0}
strategy:
  type: arclength
  force_amplitude: 0.47       # N, held along every branch
  seed_frequency: 31.5        # Hz: the seeding S-curve, inside the isola's span
  amplitude_start: 2.0e-5     # m: the seeding S-curve's X*_f from ...
  amplitude_stop: 2.0e-3      # ... past the isola ...
  amplitude_step: 8.0e-5      # ... in steps of
  buffer_periods: 15          # periods averaged per point (F_f = kd (X* - X_f) scatters over fewer)
  interval_periods: 5
  corrector_tolerance: 0.01   # |F_f / 0.47 N - 1| accepted
experiment:
  frequencies: [29.5, 33.0]   # Hz: every branch to both ends, or closed
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-wide-isola-arclength.h5
