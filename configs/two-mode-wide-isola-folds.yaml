# The second two-mode structure's fold curves followed by the experiment from a seeding S-curve
# at 31.8 Hz down to 30.5 Hz (docs: Modal interactions and isolas). Along the S-curves' minima the
# force falls to a minimum near 31.34 Hz (an isola is born, 0.422 N) and rises to a sharp maximum
# near 30.81 Hz (it joins the main branch, 0.583 N). The minimum is flat: the force along the
# fold curve changes by 0.6 % over +-0.1 Hz about it, so its frequency is the loosest figure here.
name: two-mode-wide-isola-folds
system:
  modes:
    - {natural_frequency: 30.0, damping_ratio: 0.003, modal_mass: 1.0}
    - {natural_frequency: 92.0, damping_ratio: 0.004, modal_mass: 1.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 2.2e9}}
controller: {kp: 0.0, kd: 60.0}
strategy:
  type: folds
  frequency_start: 31.8       # Hz: the seeding S-curve, above the isola's birth
  frequency_stop: 30.5        # Hz: below the saddle where it joins the main branch
  amplitude_start: 2.0e-5     # m: the seeding S-curve's X*_f from ...
  amplitude_stop: 2.0e-3
  amplitude_step: 4.0e-5
  buffer_periods: 15
experiment:
  frequencies: [31.8]
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-wide-isola-folds.h5
