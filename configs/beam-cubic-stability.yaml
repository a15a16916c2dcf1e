# The paper's beam mode 3 with the cubic stiffness of eq. (25), stepped CBC at 83.25 Hz (Table 3 (b)),
# and stability from data at every point: the Floquet multipliers of each measured orbit, estimated
# from the recorded response and force without the model (docs: Stability from data).
name: beam-cubic-stability
system:
  mass: 1.0                 # kg
  natural_frequency: 78.3   # Hz
  damping_ratio: 0.0035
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
stability:
  perturbation: 0.02        # the reference's fundamental moved by 2 % of X_f (rms) each period
  periods: 20               # periods recorded per point
