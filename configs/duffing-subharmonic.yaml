# A Duffing (10 Hz, 0.5 % damping, hardening cubic) forced near three times its natural frequency:
# besides the response at the forcing frequency, a branch of orbits of three forcing periods exists
# above 31.60 Hz (a 1:3 subharmonic, its base component at a third of the forcing frequency),
# detached from that response: no sweep from rest meets it. The run transfers the structure onto it
# at 34.5 Hz (a drive at the base frequency, ramped off), then steps the forcing frequency down
# along its stable side to its fold, where the subharmonic dies away (docs: Secondary resonances).
name: duffing-subharmonic
system:
  mass: 1.0                 # kg
  natural_frequency: 10.0   # Hz
  damping_ratio: 0.005
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 4.0e7}}   # k3 x^3 [N/m^3]
strategy:
  type: pll
  subharmonic: 3            # orbits of three forcing periods
  force_amplitude: 100.0    # N, on the third harmonic of the base frequency
  frequency_stop: 31.0      # Hz (forcing): past the branch's fold at 31.60 Hz
  frequency_step: 0.1       # Hz (forcing)
experiment:
  frequencies: [34.5]       # Hz (forcing): where the transfer is made
  sample_rate: 5000.0
  harmonics: 9              # of the base frequency (11.5 Hz): the force on the 3rd, the cubic's products to the 9th
output: results/duffing-subharmonic.h5
