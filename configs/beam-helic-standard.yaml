# The paper's beam mode 3 (eq. 25) on a helic-daq rig running its StandardProgram: a laser
# displacement sensor in mm with its standoff, a force sensor on an ADC channel in volts, an
# amplifier and shaker of 8 N/V, no LMS on the device (the host cancels the higher harmonics).
# Rehearse it against `cbc target serve` (docs: Running on a helic-daq rig):
#   cbc target serve configs/beam-helic-standard.yaml --port 0 --pace 5 --sample-rate 8000 --rest-reading 25 &
#   cbc run configs/beam-helic-standard.yaml --target 127.0.0.1:PORT
name: beam-helic-standard
system:
  mass: 1.0                 # kg, modal mass
  natural_frequency: 78.3   # Hz
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}
controller: {kp: 0.0, kd: 400.0}   # SI: the host writes them in the device's units (V per mm)
strategy:
  type: stepped
  amplitude_start: 1.0e-5   # m
  amplitude_stop: 5.0e-4
  amplitude_step: 1.0e-5
experiment:
  frequencies: [82.0]       # Hz
  sample_rate: 10000.0      # the design's; a target at another rate rules (8 kHz here)
target:
  protocol: helic-v3
  host: 127.0.0.1
  port: 2350
  device: helic-standard
  channels:
    displacement: {source: laser, unit: mm, scale: 1.0e-3, offset: auto}   # m per mm; the rest reading measured before arming
    force: {source: force, unit: V, scale: 12.5}                           # N per V
  actuator_gain: 8.0        # N per output volt
output: results/beam-helic-standard.h5
