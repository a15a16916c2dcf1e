# The two-mode structure's S-curve grid for a manifold that holds its isola: 0.15 Hz apart, and
# 0.05 Hz apart across the interaction (20.45-21.05 Hz), where the response surface's valley is a
# few per cent of X_f wide and climbs 0.77 mm/Hz across the S-curves. Fit it with local GPs:
#   cbc manifold results/two-mode-isola-manifold.h5 --force 0.114 --local --reference
# (docs: Modal interactions and isolas). 15 periods averaged per point: near the valley F_f
# scatters by several per cent over 5.
name: two-mode-isola-manifold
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
  buffer_periods: 15
experiment:
  frequencies: [19.65, 19.8, 19.95, 20.1, 20.25, 20.4, 20.45, 20.5, 20.55, 20.6, 20.65, 20.7, 20.75, 20.8,
                20.85, 20.9, 20.95, 21.0, 21.05, 21.15, 21.3, 21.45, 21.6]
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-isola-manifold.h5
