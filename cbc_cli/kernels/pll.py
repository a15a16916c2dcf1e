"""Phase-locked loop on the simulated rig: a plain sine whose frequency a PI law moves to hold the
phase lag of the response's fundamental behind the force's, measured by LMS filters.

One call runs whole excitation periods (the phase theta wrapping 2 pi) until a stop rule fires and
returns ``(status, periods)``; the stepping of the target phase or of the force is in Python.

Per sample i (dt = 1 / sample rate):
  measure   xm = x + noise + drift (then ADC), as the CBC rig (loop.measure_displacement)
  LMS       e_x = xm - w_x.q, w_x += mu q e_x; the same for the force f: the paper's Fourier-basis
            filter (eq. 23) at the excitation phase, q = [1, sin theta, cos theta, ..., cos H theta]
  phase     lag = arg(Z_xk conj(Z_f1)^k) - k w dt / 2, Z_j = w_js - i w_jc: the lag of the
            response's harmonic k (P_HARMONIC; 1, the fundamental, but for a superharmonic
            resonance) behind k times the force's phase (the force held over a sample acts half a
            sample after its samples); error e = target - lag (wrapped)
  PI        w = w_I + kp e, w_I += (ki e + r) dt (rad/s): the lag grows with the frequency through
            a single mode's resonance, so a lag short of the target raises the frequency; r is a
            feed-forward rate (the frequency change a step is expected to need, spread over it)
  command   f = F sin(nu theta) + G sin(theta - gamma), through the delay line and the amplifier
            (loop.actuate): nu = 1 and G = 0 but for a subharmonic's run (P_SUBHARMONIC: theta the
            base phase, the forcing on its harmonic nu; G, gamma: the drive that transfers the
            structure onto the subharmonic branch)
  plant     RK4 over [t_i, t_i + dt) with f held, then theta += w dt
Per period: least-squares Fourier coefficients of xm and f over the period's samples (at the
period's mean phase increment: exact at a constant frequency; at lock the frequency moves by the
noise only), the mean frequency and the largest |e|; every ``interval`` periods the Fig. 10
indicator over the last ``buffer`` periods and their largest |e| against the tolerances.
"""

import math

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)

from .fourier import fill_basis, period_coefficients
from .loop import (FAST, S_DT, S_MU, S_RUNAWAY, S_TOL, actuate, channels, drift_setup, load_plant,
                   measure_displacement, save_plant, schedule, steady_state_indicator)
from .plant import rk4_hold, rk4_modal
from .status import LOCK_LOST, NON_FINITE, NOT_CONVERGED, RUNAWAY, STEADY

# indices into the ``pll`` float64 array (settings of the lock; P_THETA.. are its state, in/out)
P_FORCE = 0          # excitation amplitude commanded [N]
P_TARGET = 1         # phase lag wanted [rad]
P_KP = 2             # [rad/s per rad]
P_KI = 3             # [rad/s^2 per rad]
P_OMEGA_MIN = 4      # the lock is lost when the frequency leaves [min, max] [rad/s]
P_OMEGA_MAX = 5
P_PHASE_TOL = 6      # a point's periods must keep |e| below this [rad]
P_THETA = 7          # excitation phase in [0, 2 pi) [rad], state
P_OMEGA_I = 8        # the PI law's integral part: the frequency when the error is zero [rad/s], state
P_ERROR = 9          # the latest phase error [rad], out
P_RAMP = 10          # feed-forward: the integral part also moves at this rate [rad/s^2]
P_DECAY = 11         # the mode's decay rate delta_s [1/s]: a point's steady lag, its lag and the lag's
                     # rate over delta_s, must be within the phase tolerance (0: no such test)
P_HARMONIC = 12      # k: the harmonic of the response whose lag is held (1: the fundamental)
P_SUBHARMONIC = 13   # nu: theta is the base phase, the force F sin(nu theta) (1: the forcing's own phase)
P_INJECT = 14        # a subharmonic's transfer: an added drive G sin(theta - gamma) at the base frequency [N]
P_INJECT_PHASE = 15  # ... its phase gamma [rad]
N_PLL = 16


@njit(cache=True, fastmath=FAST)
def advance(plant, poly, terms, settings, options, pll, state, counters, delay_line, drift, wx, wf,
            out_x, out_f, out_time, out_frequency, out_error, out_lowest, out_last):
    """Run the phase-locked loop period by period until the stop rule fires.

    plant, poly, terms, settings, options, state, counters, delay_line, drift: as
    :func:`cbc_cli.kernels.loop.advance` (the CBC gains, reference and S_OMEGA unused).
    pll: see the P_* indices. wx, wf: (2H+1,) LMS weights of the response and of the force, in/out.
    out_*: one row per period: x and f coefficients, end time [s], mean frequency [Hz], largest
    |phase error| [rad]; out_lowest[0]: the lowest Fig. 10 indicator of the call's checks, [2]: the
    samples of its last period, which out_last (2, P) holds (the measured displacement [m] and the
    applied force [N]; each period overwrites it from column 0).
    Stop rule: every ``interval`` periods (once ``buffer`` are done), steady when the indicator is
    below settings[S_TOL], |e| stayed below the phase tolerance over the buffer and so is the steady
    lag the buffer's lags relax to (:func:`steady_lag_error`; tol <= 0: run ``max_periods`` periods).
    LOCK_LOST when the frequency leaves its bounds.
    Returns (status, periods written).
    """
    harmonics, substeps, interval, buffer, max_periods, delay = schedule(options)
    noise, qx, range_x, gain, vlimit = channels(settings)
    dt = settings[S_DT]
    mu = settings[S_MU]
    limit = settings[S_RUNAWAY]
    tol = settings[S_TOL]
    use_drift, a_drift, b_drift = drift_setup(settings, dt)
    du = drift[0]
    dd = drift[1]
    force = pll[P_FORCE]
    target = pll[P_TARGET]
    kp, ki = pll[P_KP], pll[P_KI]
    w_min, w_max = pll[P_OMEGA_MIN], pll[P_OMEGA_MAX]   # the lock's bounds [rad/s]
    phase_tol = pll[P_PHASE_TOL]
    theta = pll[P_THETA]
    w_int = pll[P_OMEGA_I]
    err = pll[P_ERROR]
    ramp_step = pll[P_RAMP] * dt
    decay = pll[P_DECAY]
    k = max(1, int(pll[P_HARMONIC]))
    nu = max(1, int(pll[P_SUBHARMONIC]))
    inject = pll[P_INJECT]
    inject_s, inject_c = math.cos(pll[P_INJECT_PHASE]), -math.sin(pll[P_INJECT_PHASE])

    nb = 2 * harmonics + 1
    n_modes = plant.shape[0]
    qs, qds, scratch, x, v, inv_mass, damping, stiffness = load_plant(plant, state)
    h = dt / substeps
    i = counters[0]
    p = counters[1]
    q = np.empty(nb)
    bx = np.empty(nb)
    bf = np.empty(nb)
    gram = np.empty((nb, nb))
    two_pi = 2.0 * math.pi
    status = NOT_CONVERGED
    written = 0
    out_lowest[0] = math.inf
    room = out_last.shape[1]

    while written < max_periods:
        for b in range(nb):
            bx[b] = 0.0
            bf[b] = 0.0
        theta0 = theta
        n = 0
        w_sum = 0.0
        worst = 0.0
        while True:
            s1 = math.sin(theta)
            c1 = math.cos(theta)
            fill_basis(q, s1, c1, harmonics)
            xm, du, dd = measure_displacement(x, noise, use_drift, a_drift, b_drift, du, dd, qx, range_x)
            command = force * (s1 if nu == 1 else q[2 * nu - 1])
            if inject != 0.0:
                command += inject * (inject_s * s1 + inject_c * c1)
            f, clipped = actuate(command, i, delay, delay_line, gain, vlimit)
            if n < room:
                out_last[0, n] = xm
                out_last[1, n] = f
            ex = xm
            ef = f
            for b in range(nb):
                ex -= wx[b] * q[b]
                ef -= wf[b] * q[b]
            ex *= mu
            ef *= mu
            for b in range(nb):
                qb = q[b]
                wx[b] += ex * qb
                wf[b] += ef * qb
                bx[b] += qb * xm
                bf[b] += qb * f
            # the lag of the response's harmonic k behind k times the force's phase, against the
            # target; the force held over the sample interval (zero-order hold) acts half a sample
            # after its samples
            lag = harmonic_lag(wx, wf, k) - 0.5 * k * (w_int + kp * err) * dt
            err = target - lag
            err -= two_pi * math.floor((err + math.pi) / two_pi)
            if abs(err) > worst:
                worst = abs(err)
            omega = w_int + kp * err
            w_int += ki * err * dt + ramp_step
            w_sum += omega
            if n_modes == 1:
                x, v = rk4_hold(x, v, f, h, substeps, inv_mass, damping, stiffness, poly, terms)
            else:
                x, v = rk4_modal(qs, qds, f, h, substeps, plant, poly, terms, scratch)
            i += 1
            n += 1
            if not (abs(x) <= limit) or v != v:
                _save(pll, state, qs, qds, x, v, drift, du, dd, counters, i, p, theta, w_int, err)
                return (NON_FINITE if (x != x or v != v) else RUNAWAY), written
            if not (w_min <= omega <= w_max):
                _save(pll, state, qs, qds, x, v, drift, du, dd, counters, i, p, theta, w_int, err)
                return LOCK_LOST, written
            theta += omega * dt
            if theta >= two_pi:
                theta -= two_pi
                break
        delta = w_sum * dt / n
        period_coefficients(theta0, delta, n, harmonics, gram, bx, bf, out_x[written], out_f[written])
        out_time[written] = i * dt
        out_frequency[written] = w_sum / n / two_pi
        out_error[written] = worst
        out_lowest[2] = min(n, room)
        p += 1
        written += 1
        if tol > 0.0 and written % interval == 0 and written >= buffer:
            indicator = steady_state_indicator(out_x, written, buffer)
            if indicator < out_lowest[0]:
                out_lowest[0] = indicator
            locked = True
            for r in range(written - buffer, written):
                if out_error[r] > phase_tol:
                    locked = False
            if locked and decay > 0.0:
                locked = steady_lag_error(out_x, out_f, out_frequency, written, buffer, target, decay, k) <= phase_tol
            if indicator < tol and locked:
                status = STEADY
                break
    _save(pll, state, qs, qds, x, v, drift, du, dd, counters, i, p, theta, w_int, err)
    return status, written


@njit(cache=True, inline="always")
def harmonic_lag(x, f, k):
    """arg(Z_xk conj(Z_f1)^k) [rad], Z_j = X_js - i X_jc: the lag of the response's harmonic k
    behind k times the force's fundamental phase (analysis.harmonics.harmonic_phase_lag_deg)."""
    pr = 1.0
    pi = 0.0
    for _ in range(k):   # conj(Z_f1)^k, Z_f1 conj = f_1s + i f_1c
        pr, pi = pr * f[1] - pi * f[2], pr * f[2] + pi * f[1]
    xr = x[2 * k - 1]
    xi = -x[2 * k]
    return math.atan2(xr * pi + xi * pr, xr * pr - xi * pi)


@njit(cache=True)
def steady_lag_error(out_x, out_f, out_frequency, end, buffer, target, decay, k=1):
    """How far from ``target`` [rad] the steady orbit's lag is at the buffer's frequency, judged
    from the ``buffer`` periods before ``end``: the orbit relaxes at ``decay`` delta_s [1/s], so its
    lag phi moving at phi' stands phi' / delta_s short of the steady lag there (rig.base.lock_decay).
    phi is the periods' mean lag of the response's harmonic k behind k times the force's phase,
    phi' their least-squares slope times the last period's frequency."""
    mean_k = 0.5 * (buffer - 1)
    lags = np.empty(buffer)
    for r in range(buffer):
        x = out_x[end - buffer + r]
        f = out_f[end - buffer + r]
        d = harmonic_lag(x, f, k) - target   # about the target: a lag near 180 deg does not wrap
        lags[r] = d - 2.0 * math.pi * math.floor((d + math.pi) / (2.0 * math.pi))
    mean_lag = lags.mean()
    num = 0.0
    den = 0.0
    for r in range(buffer):
        dk = r - mean_k
        num += dk * (lags[r] - mean_lag)
        den += dk * dk
    rate = num / den * out_frequency[end - 1] if den > 0.0 else 0.0
    return abs(mean_lag + rate / decay)


@njit(cache=True, inline="always")
def _save(pll, state, qs, qds, x, v, drift, du, dd, counters, i, p, theta, w_int, err):
    save_plant(state, qs, qds, x, v, drift, du, dd)
    counters[0] = i
    counters[1] = p
    pll[P_THETA] = theta
    pll[P_OMEGA_I] = w_int
    pll[P_ERROR] = err
