# eq. (25): cubic stiffness k3 = 3e11 N/m^3; swept CBC with Table 3's parameters (generated for make paper)
name: cubic-swept
system:
  mass: 1.0
  natural_frequency: 78.3
  damping_ratio: 0.0035
  nonlinearity:
  - type: polynomial_stiffness
    coefficients:
      3: 300000000000.0
controller:
  kp: 0.0
  kd: 400.0
strategy:
  type: swept
  amplitude_start: 1.0e-05
  amplitude_stop: 0.0006
  sweep_rate: 4.0e-05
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
output: results/paper/cubic-swept.h5
