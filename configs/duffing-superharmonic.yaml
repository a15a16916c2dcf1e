# A Duffing (30 Hz, 0.5 % damping, hardening cubic) forced near a third of its natural frequency:
# the cubic turns the response's fundamental into a force on its third harmonic, which resonates
# near 10.1 Hz (the 3:1 superharmonic resonance). A phase-locked loop on the third harmonic steps
# its lag phi_3 behind three times the forcing phase from 10 to 170 deg at 14 N, through the
# resonance (phi_3 = 90 deg at 10.101 Hz, X_3 = 0.141 mm; docs: Secondary resonances).
name: duffing-superharmonic
system:
  mass: 1.0                 # kg
  natural_frequency: 30.0   # Hz
  damping_ratio: 0.005
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 2.4e9}}   # k3 x^3 [N/m^3]
strategy:
  type: pll
  harmonic: 3               # the lock holds the third harmonic's lag
  force_amplitude: 14.0     # N, held
  phase_start: 10.0         # deg, phi_3 at the first point
  phase_stop: 170.0
  phase_step: 2.0
experiment:
  frequencies: [9.95]       # Hz: where the lock starts (near phi_3 = 10 deg)
  sample_rate: 5000.0
  harmonics: 7
output: results/duffing-superharmonic.h5
