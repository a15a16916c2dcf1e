# The paper's beam mode 3 with cubic stiffness (eq. 25): its FRC at 1 N measured by a phase-locked
# loop, the phase lag stepped from 10 to 170 deg (both folds and the unstable branch between).
name: beam-cubic-pll
system:
  mass: 1.0                 # kg, modal mass
  natural_frequency: 78.3   # Hz (Table 2, mode 3)
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}   # k3 x^3, eq. (25)
strategy:
  type: pll
  force_amplitude: 1.0      # N, held
  phase_start: 10.0         # deg, lag of the response's fundamental behind the force's
  phase_stop: 170.0
  phase_step: 2.0
  lms_step: 0.02
  interval_periods: 2
  buffer_periods: 5
  tol_convergence: 1.0e-7   # m
  phase_tolerance: 1.0      # deg
experiment:
  frequencies: [77.0]       # Hz: where the lock starts (near the 10 deg point)
  sample_rate: 10000.0
  harmonics: 5
output: results/beam-cubic-pll.h5
