# The nondimensional Duffing oscillator of eq. (1): x'' + x' + x + x^3 = f, under a derivative
# controller kd = 2 at omega = 4 rad/s, the gain that unfolds the S-curve (Fig. 4).
name: duffing-nondimensional
system:
  mass: 1.0
  stiffness: 1.0
  damping: 1.0
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 1.0}}
controller: {kp: 0.0, kd: 2.0}
strategy:
  type: stepped
  amplitude_start: 0.1
  amplitude_stop: 8.0
  amplitude_step: 0.1         # 80 points
  interval_periods: 10
  buffer_periods: 5
  tol_convergence: 1.0e-6   # amplitudes are of order 1 here, not 1e-4 m
  lms_step: 4.0e-4          # LMS time constant 2/mu = 5000 samples = 16 periods, as 10/fs gives at 83 Hz
experiment:
  frequencies: [0.6366197723675814]   # Hz: omega = 4 rad/s
  sample_rate: 200.0
  harmonics: 5
