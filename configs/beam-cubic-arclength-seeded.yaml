# The beam's FRC at 1 N by arclength from an S-curve: the S-curve at 82 Hz (inside the fold pair,
# where the FRC crosses 82 Hz three times) is measured first (/scurves/0), then a branch is traced
# from each crossing of 1 N not already on a traced one. A single mode's FRC is one piece: the
# three crossings lie on one branch and no isola is reported (docs: Modal interactions and isolas).
name: beam-cubic-arclength-seeded
system:
  mass: 1.0                 # kg, modal mass
  natural_frequency: 78.3   # Hz (Table 2, mode 3)
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}   # k3 x^3, eq. (25)
controller: {kp: 0.0, kd: 400.0}
strategy:
  type: arclength
  force_amplitude: 1.0        # N, held along every branch
  seed_frequency: 82.0        # Hz: the seeding S-curve
  amplitude_start: 1.0e-5     # m: its X*_f from ...
  amplitude_stop: 8.0e-4      # ... to ...
  amplitude_step: 1.0e-5      # ... in steps of
  lms_step: 5.0e-3
  interval_periods: 5
  corrector_tolerance: 4.0e-3 # |F_f / 1 N - 1| accepted by the corrector
experiment:
  frequencies: [76.0, 90.0]   # Hz: every branch is followed to both ends of the span
  sample_rate: 10000.0
  harmonics: 5
output: results/beam-cubic-arclength-seeded.h5
