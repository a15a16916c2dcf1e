# eq. (26): hardening-softening-hardening stiffness; offline CBC with Table 3's parameters (generated for make paper)
name: hsh-offline
system:
  mass: 1.0
  natural_frequency: 78.3
  damping_ratio: 0.0035
  nonlinearity:
  - type: polynomial_stiffness
    coefficients:
      2: 100000000.0
      3: -200000000000.0
      4: 100000000000000.0
controller:
  kp: 0.0
  kd: 400.0
strategy:
  type: offline
  amplitude_start: 1.0e-05
  amplitude_stop: 0.00045
  amplitude_step: 1.0e-05
  interval_periods: 10
  buffer_periods: 5
  tol_invasiveness_abs: 0.01
  tol_invasiveness_rel: 0.01
  tol_convergence: 2.0e-07
experiment:
  frequencies:
    start: 74.0
    stop: 86.0
    num: 16
  sample_rate: 10000.0
  harmonics: 5
rig:  # the rig's waits: a slow displacement drift calibrated on Table 4 (python -m cbc_cli.report --calibrate)
  displacement_drift: 2.8e-06  # m, stationary std
  drift_time: 0.1              # s, second-order Gauss-Markov time constant
output: results/paper/hsh-offline.h5
