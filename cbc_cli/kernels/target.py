"""The sampled loop of the software-in-the-loop target (``cbc target serve``), sample by sample.

What a helic-daq CBC target runs each tick, on the simulated plant of :mod:`cbc_cli.kernels.loop`
(the same sensors, delay line, amplifier and RK4 under a zero-order hold):
  phase     theta = 2 pi phi, phi in turns, phi += freq dt (phase-continuous when freq changes)
  reference x* = r_0 + sum_k a_k cos k theta + b_k sin k theta (target_coeffs), x*' analytically
  LMS       mu > 0: e = xm - w.q, w += mu q e over harmonics 0..H (eq. 23), and x* gains the
            non-fundamental part of w.q (eq. 22): the reference's higher harmonics cancelled
  table     the table player's value (helic-daq's base registry: off, loop at table_freq, one-shot,
            locked to the phase at table_mult x freq + table_phase, locked one-shot from the next
            zero of the phase; zero-order hold or linear interpolation; times table_gain)
  output    u = kp (x* - xm) + kd (x*' - vm) + forcing series (forcing_coeffs) + table, 0 when disarmed
  safety    |xm| > trip (trip > 0): the trip latches and the target disarms
The StandardProgram (C_PID = 1, helic-daq's device in its own units): the displacement reads
r = rest + xm / scale [unit]; e = x* - r with x* the series in that unit; its PID, as helic-daq
computes it: d_raw = (e - e_prev) / dt (0 on the first sample after the PID's reset), d += alpha
(d_raw - d) with alpha = dt / (tau_d + dt), u = kp e + I + kd d clamped to the output limit, then
I += ki e dt unless that pushes a clamped output further; out = u + forcing + table [V], clamped;
the force acting is out x actuator_gain [N] (then the delay line and the amplifier's limit). The
PID resets when the output goes from disarmed to armed.
Each sample writes one record: x, v, f (the force that acts: after delay and amplifier), target
(x*), out (the command u), phase (turns, at the sample), cmd_epoch, then error, forcing, table and
the readings of displacement, force and velocity in device units (R_* columns).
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
C_KI = 10         # StandardProgram: V per unit per s
C_TAU_D = 11      # StandardProgram: the derivative's low-pass [s]
C_PID = 12        # 1: the StandardProgram (PID on the displacement's reading, output in V); 0: cbc's PD
C_INTEGRAL = 13   # the PID's integral I [V], state
C_DERIV = 14      # the PID's filtered derivative d [unit/s], state
C_EPREV = 15      # the PID's previous error [unit], state
C_FRESH = 16      # 1: the next sample is the first after the PID's reset (d_raw = 0), state
C_ACT_GAIN = 17   # N per output unit (StandardProgram: the actuator's N/V)
C_X_SCALE = 18    # m per displacement unit
C_X_REST = 19     # the displacement's rest reading [unit]
C_F_SCALE = 20    # N per force unit
C_F_REST = 21     # the force's reading at zero [unit]
C_V_SCALE = 22    # m/s per velocity unit
C_OUT_LIMIT = 23  # |out| clamp [output units] (0: none)
C_TAB_MODE = 24   # 0 off, 1 loop, 2 one-shot, 3 locked loop, 4 locked one-shot
C_TAB_FREQ = 25   # free-running playback frequency [Hz]
C_TAB_GAIN = 26
C_TAB_INTERP = 27 # 0 zero-order hold, 1 linear
C_TAB_MULT = 28   # locked: integer multiple of the phase's frequency
C_TAB_PHASE = 29  # locked: offset [turns]
C_TAB_LEN = 30    # active table length (0: none)
C_TAB_POS = 31    # free-running position [turns], state
C_TAB_SHOT = 32   # one-shot: 1 armed by a trigger (locked: waiting for the phase's zero), 2 playing, 0 done
N_CONTROL = 33

N_VALUES = 13     # x, v, f, target, out, phase, cmd_epoch, error, forcing, table, R_X, R_F, R_V
R_ERROR, R_FORCING, R_TABLE, R_X, R_F, R_V = 7, 8, 9, 10, 11, 12
TABLE_SIZE = 4096


@njit(cache=True, inline="always")
def _table_at(table, n, position, interp):
    """The table's value at ``position`` turns (in [0, 1))."""
    at = position * n
    k = int(at)
    if k >= n:
        k = n - 1
    if interp == 0:
        return table[k]
    nxt = k + 1 if k + 1 < n else 0
    return table[k] + (at - k) * (table[nxt] - table[k])


@njit(cache=True, fastmath=FAST)
def run_samples(plant, poly, terms, settings, options, control, state, sample, delay_line, drift, target_series,
                forcing_series, weights, table, out):
    """Run ``out.shape[0]`` samples from sample index ``sample``; state, weights, delay line,
    drift and control's state entries in/out; ``table`` the table player's values (the first
    control[C_TAB_LEN] used). Returns 0, or 1 when the plant became non-finite (the records from
    there on are NaN: the target has broken)."""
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
    pid = control[C_PID] > 0.5
    ki = control[C_KI]
    alpha = dt / (control[C_TAU_D] + dt)
    integral = control[C_INTEGRAL]
    deriv = control[C_DERIV]
    e_prev = control[C_EPREV]
    fresh = control[C_FRESH] > 0.5
    act_gain = control[C_ACT_GAIN] if control[C_ACT_GAIN] > 0.0 else 1.0
    x_scale = control[C_X_SCALE] if control[C_X_SCALE] != 0.0 else 1.0
    x_rest = control[C_X_REST]
    f_scale = control[C_F_SCALE] if control[C_F_SCALE] != 0.0 else 1.0
    f_rest = control[C_F_REST]
    v_scale = control[C_V_SCALE] if control[C_V_SCALE] != 0.0 else 1.0
    out_limit = control[C_OUT_LIMIT] if control[C_OUT_LIMIT] > 0.0 else math.inf
    tab_mode = int(control[C_TAB_MODE])
    tab_n = int(control[C_TAB_LEN])
    tab_freq = control[C_TAB_FREQ]
    tab_gain = control[C_TAB_GAIN]
    tab_interp = int(control[C_TAB_INTERP])
    tab_mult = control[C_TAB_MULT] if control[C_TAB_MULT] >= 1.0 else 1.0
    tab_phase = control[C_TAB_PHASE]
    tab_pos = control[C_TAB_POS]
    tab_shot = int(control[C_TAB_SHOT])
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
        tv = 0.0
        if tab_n >= 2 and tab_mode > 0:
            if tab_mode == 1:
                tv = _table_at(table, tab_n, tab_pos, tab_interp)
                tab_pos += tab_freq * dt
                tab_pos -= math.floor(tab_pos)
            elif tab_mode == 2:
                if tab_shot >= 1:
                    tv = _table_at(table, tab_n, tab_pos, tab_interp)
                    tab_pos += tab_freq * dt
                    if tab_pos >= 1.0 or tab_freq <= 0.0:
                        tab_shot = 0
                        tab_pos = 0.0
            else:
                lp = phase * tab_mult + tab_phase
                lp -= math.floor(lp)
                if tab_mode == 3:
                    tv = _table_at(table, tab_n, lp, tab_interp)
                elif tab_shot >= 1:
                    # locked one-shot: from the phase's next zero, one table cycle (1 / (mult freq))
                    if tab_shot == 1 and phase < freq * dt:
                        tab_shot = 2
                        tab_pos = 0.0
                    if tab_shot == 2:
                        tv = _table_at(table, tab_n, lp, tab_interp)
                        tab_pos += freq * tab_mult * dt
                        if tab_pos >= 1.0:
                            tab_shot = 0
            tv *= tab_gain
        u = 0.0
        err = 0.0
        if pid:
            reading = x_rest + xm / x_scale
            err = xr - reading
            if armed:
                d_raw = 0.0 if fresh else (err - e_prev) / dt
                fresh = False
                deriv += alpha * (d_raw - deriv)
                law = kp * err + integral + kd * deriv
                clamped_law = min(max(law, -out_limit), out_limit)
                step = ki * err * dt
                # conditional integration: not while the clamp holds the output and I would push it further
                if not (clamped_law != law and step * law > 0.0):
                    integral += step
                u = min(max(clamped_law + fr + tv, -out_limit), out_limit)
            e_prev = err
        elif armed:
            u = kp * (xr - xm) + kd * (vr - vm) + fr + tv
        if not armed:
            fresh = True      # the PID is reset when the output goes from disabled to enabled
            integral = 0.0
            deriv = 0.0
        f, clipped = actuate(u * act_gain if pid else u, sample + j, delay, delay_line, gain, vlimit)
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
        rec[R_ERROR] = err
        rec[R_FORCING] = fr
        rec[R_TABLE] = tv
        rec[R_X] = x_rest + xm / x_scale
        rec[R_F] = f_rest + f / f_scale
        rec[R_V] = vm / v_scale
        if trip > 0.0 and abs(xm / x_scale if pid else xm) > trip and armed:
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
    control[C_INTEGRAL] = integral
    control[C_DERIV] = deriv
    control[C_EPREV] = e_prev
    control[C_FRESH] = 1.0 if fresh else 0.0
    control[C_TAB_POS] = tab_pos
    control[C_TAB_SHOT] = tab_shot
    return code
