# The beam's first six modes (Table 2) seen at the drive point, with the cubic stiffness of
# eq. (25) at the drive point (collocated excitation and measurement), stepped CBC at 83.25 Hz.
# Mode 3 is the single-mode preset (1 kg, 78.3 Hz, 0.35 %); the other drive-point modal
# masses are our choice, not measured: a cantilever driven at 30 % of its length moves little
# in mode 1 (large drive-point mass) and more in modes 2-6 (README, "Six-mode beam").
name: beam-six-modes-stepped
system:
  modes:
    - {natural_frequency: 6.2,   damping_ratio: 0.0082, modal_mass: 10.0}
    - {natural_frequency: 31.8,  damping_ratio: 0.0066, modal_mass: 2.0}
    - {natural_frequency: 78.3,  damping_ratio: 0.0035, modal_mass: 1.0}
    - {natural_frequency: 170.9, damping_ratio: 0.0013, modal_mass: 1.5}
    - {natural_frequency: 254.6, damping_ratio: 0.0124, modal_mass: 3.0}
    - {natural_frequency: 303.5, damping_ratio: 0.0056, modal_mass: 2.0}
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}
controller: {kp: 0.0, kd: 400.0}
strategy:
  type: stepped
  amplitude_start: 1.0e-5
  amplitude_stop: 5.0e-4
  amplitude_step: 1.0e-5
experiment:
  frequencies: [83.25]
  sample_rate: 10000.0
  harmonics: 5
