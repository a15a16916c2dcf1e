"""The sampled loop of the software-in-the-loop target (``cbc target serve``), sample by sample.

What a helic-daq CBC target runs each tick, on the simulated plant of :mod:`cbc_cli.kernels.loop`
(the same sensors, delay line, amplifier and RK4 under a zero-order hold):
  phase     theta = 2 pi phi, phi in turns, phi += freq dt (phase-continuous when freq changes)
  reference x* = r_0 + sum_k a_k cos k theta + b_k sin k theta (target_coeffs), x*' analytically
  LMS       mu > 0: e = xm - w.q, w += mu q e over harmonics 0..H (eq. 23), and x* gains the
            non-fundamental part of w.q (eq. 22): the reference's higher harmonics cancelled
  output    u = kp (x* - xm) + kd (x*' - vm) + forcing series (forcing_coeffs), 0 when disarmed
  safety    |xm| > trip (trip > 0): the trip latches and the target disarms
Each sample writes one record: x, v, f (the force that acts: after delay and amplifier), target
(x*), out (the command u), phase (turns, at the sample), cmd_epoch.
"""

import math

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)

from .fourier import fill_basis
from .loop import FAST, actuate, channels, drift_setup, load_plant, measure_displacement, save_plant
from .loop import O_DELAY, O_HARMONICS, O_SUBSTEPS, S_DT, S_QUANT_V, S_RANGE_V, S_VELOCITY_NOISE
from .plant import rk4_hold, rk4_modal

SERIES = 16   # harmonics of helic-daq's Fourier series: [mean, a1..a16, b1..b16]

# indices into the target's ``control`` float64 array
C_FREQ = 0        # Hz
C_KP = 1          # N/m
C_KD = 2          # N s/m
C_MU = 3          # LMS step (0: off)
C_TRIP = 4        # |x| trip level [m] (0: off)
C_ARMED = 5       # 1 armed, 0 disarmed (out)
C_TRIPPED = 6     # 1 once the trip latched (out)
C_PHASE = 7       # phase [turns], state
C_EPOCH = 8       # commands applied so far (recorded as cmd_epoch)
C_CLAMPED = 9     # 1 once the amplifier clipped since the last diag_reset (out)
N_CONTROL = 10

N_VALUES = 7      # x, v, f, target, out, phase, cmd_epoch


@njit(cache=True, fastmath=FAST)
def run_samples(plant, poly, terms, settings, options, control, state, sample, delay_line, drift, target_series,
                forcing_series, weights, out):
    """Run ``out.shape[0]`` samples from sample index ``sample``; state, weights, delay line,
    drift and control's state entries in/out. Returns 0, or 1 when the plant became non-finite
    (the records from there on are NaN: the target has broken)."""
    harmonics = options[O_HARMONICS]
    substeps = options[O_SUBSTEPS]
    delay = options[O_DELAY]
    noise, qx, range_x, gain, vlimit = channels(settings)
    vnoise = settings[S_VELOCITY_NOISE]
    qv = settings[S_QUANT_V]
    range_v = settings[S_RANGE_V]
    dt = settings[S_DT]
    use_drift, a_drift, b_drift = drift_setup(settings, dt)
    du = drift[0]
    dd = drift[1]
    qs, qds, scratch, x, v, inv_mass, damping, stiffness = load_plant(plant, state)
    n_modes = plant.shape[0]
    h = dt / substeps
    freq = control[C_FREQ]
    omega = 2.0 * math.pi * freq
    kp = control[C_KP]
    kd = control[C_KD]
    mu = control[C_MU]
    trip = control[C_TRIP]
    armed = control[C_ARMED] > 0.5
    phase = control[C_PHASE]
    epoch = control[C_EPOCH]
    nb = 2 * harmonics + 1
    q = np.empty(nb)
    code = 0
    for j in range(out.shape[0]):
        theta = 2.0 * math.pi * phase
        s1 = math.sin(theta)
        c1 = math.cos(theta)
        xm, du, dd = measure_displacement(x, noise, use_drift, a_drift, b_drift, du, dd, qx, range_x)
        vm = v
        if vnoise > 0.0:
            vm += vnoise * np.random.standard_normal()
        if qv > 0.0:
            vm = min(max(qv * math.floor(vm / qv + 0.5), -range_v), range_v)
        xr = target_series[0]
        vr = 0.0
        fr = forcing_series[0]
        sk, ck = s1, c1
        for k in range(1, SERIES + 1):
            a = target_series[k]
            b = target_series[SERIES + k]
            fa = forcing_series[k]
            fb = forcing_series[SERIES + k]
            if a != 0.0 or b != 0.0 or fa != 0.0 or fb != 0.0:
                xr += a * ck + b * sk
                vr += k * omega * (b * ck - a * sk)
                fr += fa * ck + fb * sk
            sk, ck = sk * c1 + ck * s1, ck * c1 - sk * s1
        if mu > 0.0:
            fill_basis(q, s1, c1, harmonics)
            rq = weights[0]
            dv = 0.0
            for k in range(1, harmonics + 1):
                a = weights[2 * k - 1]
                b = weights[2 * k]
                rq += a * q[2 * k - 1] + b * q[2 * k]
                if k > 1:
                    dv += k * (a * q[2 * k] - b * q[2 * k - 1])
            xr += rq - weights[1] * s1 - weights[2] * c1
            vr += omega * dv
            e = mu * (xm - rq)
            for b in range(nb):
                weights[b] += e * q[b]
        u = 0.0
        if armed:
            u = kp * (xr - xm) + kd * (vr - vm) + fr
        f, clipped = actuate(u, sample + j, delay, delay_line, gain, vlimit)
        if clipped:
            control[C_CLAMPED] = 1.0
        if not armed:
            f = 0.0   # the safety gate: a disarmed target drives nothing
        rec = out[j]
        rec[0] = xm
        rec[1] = vm
        rec[2] = f
        rec[3] = xr
        rec[4] = u
        rec[5] = phase
        rec[6] = epoch
        if trip > 0.0 and abs(xm) > trip and armed:
            armed = False
            control[C_TRIPPED] = 1.0
        if n_modes == 1:
            x, v = rk4_hold(x, v, f, h, substeps, inv_mass, damping, stiffness, poly, terms, 0.0, False)
        else:
            x, v = rk4_modal(qs, qds, f, h, substeps, plant, poly, terms, scratch)
        if x != x or v != v or abs(x) > 1e300:
            code = 1
            for jj in range(j + 1, out.shape[0]):
                for c in range(out.shape[1]):
                    out[jj, c] = math.nan
            break
        phase += freq * dt
        if phase >= 1.0:
            phase -= math.floor(phase)
    save_plant(state, qs, qds, x, v, drift, du, dd)
    control[C_ARMED] = 1.0 if armed else 0.0
    control[C_PHASE] = phase
    return code
