# The folds of a Duffing's S-curves followed in frequency and force by the experiment itself
# (docs: Folds and the cusp): seeded by a stepped S-curve at 68 Hz, the upper folds followed down to
# the cusp (~64.67 Hz), the lower ones at the same frequencies; ~38 s of rig time.
name: duffing-folds
system:
  mass: 1.7
  natural_frequency: 64.0
  damping_ratio: 0.006
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 1.2e11}}
strategy:
  type: folds
  frequency_start: 68.0     # Hz: the seeding S-curve's
  frequency_stop: 64.0      # Hz: the far end; the cusp lies between
  amplitude_start: 1.0e-5   # m: the seeding S-curve's range and step (a local S-curve's references: half a step apart)
  amplitude_stop: 6.5e-4
  amplitude_step: 1.0e-5
experiment:
  frequencies: [68.0]
output: results/duffing-folds.h5
