# The two-mode structure's fold curves followed by the experiment from a seeding S-curve at
# 21.1 Hz down to 20.2 Hz (docs: Modal interactions and isolas). Along the S-curves' minima the
# force falls to a minimum near 20.73 Hz (an isola is born) and rises to a maximum near 20.45 Hz
# (it joins the main branch): the run measures fold points halfway about each, locates both and
# prints them with their force's standard error (measured: within 0.02 Hz and 1 % of the model's).
name: two-mode-isola-folds
system:
  modes:
    - {natural_frequency: 20.0, damping_ratio: 0.002, modal_mass: 1.0}
    - {natural_frequency: 61.0, damping_ratio: 0.005, modal_mass: 1.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 1.4e9}}
controller: {kp: 0.0, kd: 60.0}
strategy:
  type: folds
  frequency_start: 21.1
  frequency_stop: 20.2
  amplitude_start: 2.0e-5
  amplitude_stop: 1.4e-3
  amplitude_step: 4.0e-5
  buffer_periods: 15
experiment:
  frequencies: [21.1]
  sample_rate: 5000.0
  harmonics: 7
output: results/two-mode-isola-folds.h5
