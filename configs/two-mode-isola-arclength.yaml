# The two-mode structure's FRC at 0.114 N by arclength from an S-curve: the S-curve at 20.9 Hz,
# inside the isola's span, crosses 0.114 N three times - the main branch far below, and the
# isola's unstable and stable sides 25 um apart in a narrow valley (measured again). The main
# branch is followed to both ends of the span and the isola round both tips until it closes
# (docs: Modal interactions and isolas). The model's isola at 0.114 N: 20.54-21.07 Hz.
name: two-mode-isola-arclength
system:
  modes:
    - {natural_frequency: 20.0, damping_ratio: 0.002, modal_mass: 1.0}
    - {natural_frequency: 61.0, damping_ratio: 0.005, modal_mass: 1.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 1.4e9}}
controller: {kp: 0.0, kd: 60.0}
strategy:
  type: arclength
  force_amplitude: 0.114      # N, held along every branch
  seed_frequency: 20.9        # Hz: the seeding S-curve, inside the isola's span
  amplitude_start: 2.0e-5     # m: the seeding S-curve's X*_f from ...
  amplitude_stop: 1.4e-3      # ... past the isola ...
  amplitude_step: 8.0e-5      # ... in steps three times the isola's thickness (its valley is measured again)
  buffer_periods: 15          # periods averaged per point: F_f is the small difference X* - X_f times the
                              # controller's gain, and scatters by ~1 % over 5 periods
  interval_periods: 5
  corrector_tolerance: 0.01   # |F_f / 0.114 N - 1| accepted: on the isola's sides 1 % of force is 0.01 % of X_f
experiment:
  frequencies: [19.65, 21.6]  # Hz: every branch to both ends, or closed
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-isola-arclength.h5
