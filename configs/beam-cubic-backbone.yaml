# The paper's beam mode 3 with cubic stiffness (eq. 25): its backbone (phase resonance) traced by a
# phase-locked loop with the LMS as phase detector, 90 deg held while the force is stepped.
name: beam-cubic-backbone
system:
  mass: 1.0                 # kg, modal mass
  natural_frequency: 78.3   # Hz (Table 2, mode 3)
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}   # k3 x^3, eq. (25)
strategy:
  type: backbone
  force_start: 0.05         # N
  force_stop: 1.5
  force_step: 0.05
  lms_step: 0.02            # the LMS phase detector settles in 2/mu = 100 samples (< 1 period)
  interval_periods: 2       # the steady-state test every 2 periods over the last 5
  buffer_periods: 5
  tol_convergence: 1.0e-7   # m
  phase_tolerance: 1.0      # deg
experiment:
  frequencies: [78.3]       # Hz: the lock starts at the linear natural frequency
  sample_rate: 10000.0
  harmonics: 5
output: results/beam-cubic-backbone.h5
