# eq. (25) plus the beam's own eq. (24) softening; stepped CBC with Table 3's parameters (generated for make paper)
name: cubic-eq24-stepped
system:
  mass: 1.0
  natural_frequency: 78.3
  damping_ratio: 0.0035
  nonlinearity:
  - type: polynomial_stiffness
    coefficients:
      3: 300000000000.0
  - type: polynomial_stiffness
    coefficients:
      2: -2700000.0
  - type: quadratic_damping
    coefficient: -1.2
controller:
  kp: 0.0
  kd: 400.0
strategy:
  type: stepped
  amplitude_start: 1.0e-05
  amplitude_stop: 0.0006
  amplitude_step: 1.0e-05
  interval_periods: 10
  buffer_periods: 5
  tol_convergence: 2.0e-07
  lms_step: 0.001
experiment:
  frequencies:
  - 76.0
  - 77.0
  - 78.0
  - 79.0
  - 80.0
  - 81.0
  - 82.0
  - 83.0
  - 83.25
  - 84.0
  - 85.0
  - 86.0
  - 87.0
  - 88.0
  - 89.0
  - 90.0
  - 91.0
  sample_rate: 10000.0
  harmonics: 5
rig:  # the rig's waits: a slow displacement drift calibrated on Table 4 (python -m cbc_cli.report --calibrate)
  displacement_drift: 2.8e-06  # m, stationary std
  drift_time: 0.1              # s, second-order Gauss-Markov time constant
output: results/paper/cubic-eq24-stepped.h5
