# The paper's beam mode 3 with cubic stiffness (eq. 25): its FRC at 1 N measured directly by
# arclength CBC across 76-90 Hz, through both folds, with no S-curve grid and no manifold.
name: beam-cubic-arclength
system:
  mass: 1.0                 # kg, modal mass
  natural_frequency: 78.3   # Hz (Table 2, mode 3)
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}   # k3 x^3, eq. (25)
controller: {kp: 0.0, kd: 400.0}
strategy:
  type: arclength
  force_amplitude: 1.0        # N, held along the curve
  lms_step: 5.0e-3            # the LMS settles the harmonics within ~20 periods (cbc tune: stable below ~0.02)
  interval_periods: 5         # each evaluation checks for steady state every 5 periods
  corrector_tolerance: 4.0e-3 # |F_f / 1 N - 1| accepted by the corrector
experiment:
  frequencies: [76.0, 90.0]   # Hz: continue from 76 Hz until the curve passes 90 Hz
  sample_rate: 10000.0
  harmonics: 5
output: results/beam-cubic-arclength.h5
