# The paper's beam mode 3 with the cubic stiffness of eq. (25), no invasiveness correction.
name: beam-cubic-uncorrected
system:
  mass: 1.0                 # kg, modal mass (chosen so amplitudes and forces match the paper)
  natural_frequency: 78.3   # Hz (Table 2, mode 3)
  damping_ratio: 0.0035     # 0.35 % (Table 2)
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}   # k3 x^3, eq. (25)
controller: {kp: 0.0, kd: 400.0}
strategy:
  type: uncorrected
  amplitude_start: 1.0e-5
  amplitude_stop: 5.0e-4
  amplitude_step: 1.0e-5
  interval_periods: 10
  buffer_periods: 5
  tol_convergence: 2.0e-7
  lms_step: 1.0e-3          # 10 / fs
experiment:
  frequencies: [83.25]
  sample_rate: 10000.0
  harmonics: 5
