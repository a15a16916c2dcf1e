# The six-mode beam (configs/beam-six-modes-stepped.yaml) on a realistic rig: vibrometer noise
# on displacement and velocity, a 16-bit ADC, one sample of computation delay and the paper's
# 160 N/V amplifier with a 10 V limit. For `cbc compare` against the paper's Table 4.
name: beam-six-modes-rig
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
  measurement_noise: 1.0e-8      # m, laser vibrometer
  seed: 1
rig:
  velocity_noise: 1.0e-5         # m/s
  adc_bits: 16
  displacement_range: 1.0e-3     # m
  velocity_range: 1.0            # m/s
  delay_samples: 1
  amplifier_gain: 160.0          # N/V (the paper's shaker)
  voltage_limit: 10.0            # V
