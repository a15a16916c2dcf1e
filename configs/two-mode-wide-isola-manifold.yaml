# The second two-mode structure (30 and 92 Hz, a cubic at the drive point) on a uniform grid of
# 40 stepped S-curves 0.15 Hz apart over 27.6-33.45 Hz: a manifold fitted with local GPs holds its
# isola at 0.47 N (the model's 31.02-31.99 Hz) as one closed branch, and its critical points:
#   cbc manifold results/two-mode-wide-isola-manifold.h5 --force 0.47 --local --reference
# (docs: Modal interactions and isolas). The isola's valley is about 30 um wide across X_f:
# amplitude steps of 20 um and 15 periods averaged per point read its floor within 1.3 %.
name: two-mode-wide-isola-manifold
system:
  modes:
    - {natural_frequency: 30.0, damping_ratio: 0.003, modal_mass: 1.0}
    - {natural_frequency: 92.0, damping_ratio: 0.004, modal_mass: 1.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 2.2e9}}
controller: {kp: 0.0, kd: 60.0}
strategy:
  type: stepped
  amplitude_start: 2.0e-5     # m: X*_f from ...
  amplitude_stop: 2.0e-3      # ... past the isola ...
  amplitude_step: 2.0e-5      # ... in steps of
  buffer_periods: 15          # periods averaged per point
experiment:
  frequencies: {start: 27.6, stop: 33.45, num: 40}   # Hz: 0.15 Hz apart
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-wide-isola-manifold.h5
