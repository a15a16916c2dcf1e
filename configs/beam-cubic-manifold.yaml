# The paper's Duffing study (section 4.3): stepped CBC S-curves around mode 3 of the beam,
# for the response manifold and the FRCs at 1 N (Figs. 13-14).
name: beam-cubic-manifold
system:
  mass: 1.0
  natural_frequency: 78.3
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}
controller: {kp: 0.0, kd: 400.0}
strategy:
  type: stepped
  amplitude_start: 1.0e-5
  amplitude_stop: 6.0e-4
  amplitude_step: 1.0e-5
experiment:
  frequencies: {start: 76.0, stop: 91.0, num: 16}
  sample_rate: 10000.0
  harmonics: 5
