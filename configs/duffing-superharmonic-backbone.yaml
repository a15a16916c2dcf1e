# The backbone of the Duffing's 3:1 superharmonic resonance (configs/duffing-superharmonic.yaml):
# the third harmonic's lag held at 90 deg while the force is stepped from 4 to 30 N. Its third
# harmonic grows from 3 um to 1 mm, past the fundamental's, and the resonance bends from 10.008
# to 10.596 Hz (5.9 %; docs: Secondary resonances).
name: duffing-superharmonic-backbone
system:
  mass: 1.0                 # kg
  natural_frequency: 30.0   # Hz
  damping_ratio: 0.005
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 2.4e9}}   # k3 x^3 [N/m^3]
strategy:
  type: backbone
  harmonic: 3               # phi_3 = 90 deg held
  force_start: 4.0          # N
  force_stop: 30.0
  force_step: 1.0
experiment:
  frequencies: [10.0]       # Hz: the lock starts at a third of the natural frequency
  sample_rate: 5000.0
  harmonics: 7
output: results/duffing-superharmonic-backbone.h5
