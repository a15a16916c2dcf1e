"""Closed-loop advance of the simulated CBC rig: plant, sampled PD controller, LMS, Fourier.

One call runs whole periods until a stop rule fires and returns ``(status, periods)``; the
continuation logic (strategies/) lives in Python between calls.

Per sample i (time t_i = i dt, phase theta_i = w t_i):
  measure  xm = x + noise + drift, vm = v + velocity noise (then ADC)
  LMS      e = xm - w.q ; w += mu q e                                  (eq. 23, mode LMS)
  reference x* = X1s sin + X1c cos + r_nf.q_nf                         (eq. 22 / eq. 17)
  control  f = kp (x* - xm) + kd (x*' - vm)                             (eq. 5)
  plant    RK4 over [t_i, t_i + dt) with f held                         (zero-order hold)
Per period: least-squares Fourier coefficients of xm and f (exact for fractional periods),
the force corrected to the staircase that acts on the plant; every ``interval`` periods the
steady-state indicator max_k std(X_k) over the last ``buffer`` periods (Fig. 10).
"""

import math

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)

from .fourier import fill_basis, period_coefficients
from .plant import lone_cubic, rk4_hold, rk4_modal
from .status import DONE, NON_FINITE, NOT_CONVERGED, RUNAWAY, STEADY

# reassociation and contraction only: sums may be reordered (the 11-term LMS prediction is on
# the loop-carried path), but NaN and infinity keep their meaning for the divergence checks
FAST = {"reassoc", "contract"}

from .codes import MODE_FIXED, MODE_LMS, MODE_UNCORRECTED  # noqa: E402,F401  (the loop's modes)

# indices into the ``settings`` float64 array
S_KP = 0
S_KD = 1
S_OMEGA = 2
S_DT = 3
S_MU = 4
S_NOISE = 5
S_RUNAWAY = 6
S_RAMP = 7
S_STOP_AMPLITUDE = 8
S_TOL = 9
S_VELOCITY_NOISE = 10   # std of the velocity measurement noise [m/s]
S_QUANT_X = 11          # ADC step of the displacement channel [m] (0: no quantisation)
S_QUANT_V = 12          # ADC step of the velocity channel [m/s]
S_RANGE_X = 13          # ADC full scale of displacement [m] (inf: none)
S_RANGE_V = 14          # ADC full scale of velocity [m/s]
S_GAIN = 15             # amplifier gain [N/V] (0: ideal actuator)
S_VOLTAGE_LIMIT = 16    # amplifier output limit [V]
S_DRIFT = 17            # stationary std of the displacement channel's drift [m] (0: none)
S_DRIFT_TIME = 18       # its time constant [s]
S_PHASE_ORIGIN = 19     # the (real) sample index at which the excitation phase w t was 0: moved
                        # when the frequency changes, so that the phase stays continuous
N_SETTINGS = 20

# indices into the ``options`` int64 array
O_HARMONICS = 0
O_SUBSTEPS = 1
O_MODE = 2
O_INTERVAL = 3
O_BUFFER = 4
O_MAX_PERIODS = 5
O_DELAY = 6             # computation delay [whole samples]
N_OPTIONS = 7


@njit(cache=True)
def seed_noise(seed):
    """Seed numba's generator (per process) so noisy runs are reproducible."""
    np.random.seed(seed)


@njit(cache=True)
def drift_coefficients(std, time_constant, dt):
    """Discrete drift (two first-order lags of time constant tau in cascade, driven by white
    noise: a second-order Gauss-Markov process), per sample dt:
        u <- a u + b xi,   d <- a d + (1 - a) u,   a = exp(-dt / tau).
    Returns (a, b) with b set so that the stationary std of d is ``std`` exactly:
    var d = var u (1 + a^2) / (1 + a)^2 and var u = b^2 / (1 - a^2)."""
    a = math.exp(-dt / time_constant)
    var_u = std * std * (1.0 + a) ** 2 / (1.0 + a * a)
    return a, math.sqrt(var_u * (1.0 - a * a))


@njit(cache=True)
def init_drift(drift, a, b):
    """Draw the drift state [u, d] from its stationary distribution (the rig has been drifting
    long before the S-curve starts): cov(u, d) = var u / (1 + a), var(d | u) = var u a^2 / (1 + a)^2."""
    sd_u = b / math.sqrt(1.0 - a * a)
    u = sd_u * np.random.standard_normal()
    drift[0] = u
    drift[1] = u / (1.0 + a) + sd_u * a / (1.0 + a) * np.random.standard_normal()


@njit(cache=True)
def steady_state_indicator(history, end, buffer):
    """max over coefficients of the std over rows end-buffer..end-1 of history [m] (Fig. 10)."""
    nb = history.shape[1]
    worst = 0.0
    for b in range(nb):
        mean = 0.0
        for r in range(end - buffer, end):
            mean += history[r, b]
        mean /= buffer
        var = 0.0
        for r in range(end - buffer, end):
            d = history[r, b] - mean
            var += d * d
        sd = math.sqrt(var / buffer)
        if sd > worst:
            worst = sd
    return worst


# Three compiled entry points of one loop (closed_loop), chosen per rig by :func:`kernel_for`;
# the flags are compile-time constants, so each compiles only its own branches.

@njit(cache=True, fastmath=FAST)
def advance(plant, poly, terms, settings, options, state, counters, reference, reference_nf, weights, delay_line,
            drift, out_x, out_f, out_time, out_reference, out_saturated, out_stats, out_point, out_last):
    """Run the closed loop period by period until the stop rule fires: any rig, every sensor,
    actuator, plant and nonlinearity option honoured (see :func:`closed_loop`)."""
    return closed_loop(plant, poly, terms, settings, options, state, counters, reference, reference_nf, weights,
                       delay_line, drift, out_x, out_f, out_time, out_reference, out_saturated, out_stats,
                       out_point, out_last, True, False)


@njit(cache=True, fastmath=FAST)
def advance_ideal(plant, poly, terms, settings, options, state, counters, reference, reference_nf, weights,
                  delay_line, drift, out_x, out_f, out_time, out_reference, out_saturated, out_stats, out_point,
                  out_last):
    """:func:`advance` for the ideal one-mode rig (:func:`is_ideal`): exact sensors, no delay, an
    ideal actuator, the hardware's branches and the modal integrator compiled out (the
    loop-carried values then stay in registers). The same arithmetic in the same order: the
    same results to the bit."""
    return closed_loop(plant, poly, terms, settings, options, state, counters, reference, reference_nf, weights,
                       delay_line, drift, out_x, out_f, out_time, out_reference, out_saturated, out_stats,
                       out_point, out_last, False, False)


@njit(cache=True, fastmath=FAST)
def advance_ideal_cubic(plant, poly, terms, settings, options, state, counters, reference, reference_nf, weights,
                        delay_line, drift, out_x, out_f, out_time, out_reference, out_saturated, out_stats,
                        out_point, out_last):
    """:func:`advance_ideal` for a nonlinearity that is k3 x^3 alone (plant.lone_cubic: the
    paper's beam and Duffing systems), evaluated with no loop and no load, rounded as the general
    evaluation rounds it: the same results to the bit."""
    return closed_loop(plant, poly, terms, settings, options, state, counters, reference, reference_nf, weights,
                       delay_line, drift, out_x, out_f, out_time, out_reference, out_saturated, out_stats,
                       out_point, out_last, False, True)


def is_ideal(plant, settings, options) -> bool:
    """True when :func:`advance_ideal` runs this rig exactly: one mode, no sensor noise, drift or
    ADC, no computation delay, an ideal actuator."""
    return (plant.shape[0] == 1 and options[O_DELAY] == 0 and settings[S_NOISE] == 0.0
            and settings[S_VELOCITY_NOISE] == 0.0 and settings[S_QUANT_X] == 0.0
            and settings[S_QUANT_V] == 0.0 and settings[S_GAIN] == 0.0 and settings[S_DRIFT] == 0.0)


def kernel_for(plant, poly, terms, settings, options):
    """The fastest entry point that runs this rig exactly (advance, advance_ideal or
    advance_ideal_cubic)."""
    if not is_ideal(plant, settings, options):
        return advance
    return advance_ideal_cubic if lone_cubic(poly, terms) != 0.0 else advance_ideal


@njit(cache=True, inline="always", fastmath=FAST)
def closed_loop(plant, poly, terms, settings, options, state, counters, reference,
                reference_nf, weights, delay_line, drift, out_x, out_f, out_time, out_reference, out_saturated,
                out_stats, out_point, out_last, general, cubic):
    """Run the closed loop period by period until the stop rule fires.

    plant: (n, 3) rows [modal mass kg, damping N s/m, stiffness N/m] of the modes seen at the
    drive point (n = 1: the single-mode plant); poly, terms: packed nonlinearity.
    settings/options: see the S_* and O_* indices.
    state: [q_1..q_n m, q_1'..q_n' m/s] in/out (drive point x = sum q, x' = sum q').
    delay_line: (delay + 1,) force commands not yet applied [N], in/out.
    drift: [u, d] state of the displacement drift [m] (see drift_coefficients), in/out.
    out_saturated: per period, the samples whose command the amplifier clipped.
    counters: [sample index, completed periods] since the S-curve start (periods counted from the
    phase origin settings[S_PHASE_ORIGIN]), in/out; a call starts on a period boundary and ends
    on one (except on divergence).
    reference: [X*1s m, X*1c m] in/out (a sweep ramps X*1s at settings[S_RAMP] m/s).
    reference_nf: fixed non-fundamental reference coefficients (MODE_FIXED).
    weights: LMS weights (MODE_LMS), in/out.
    out_*: one row per period of this call: x and f coefficients, end time [s],
    mean reference amplitude X*_f over the period [m].
    out_stats: [the lowest steady-state indicator of this call's checks (inf when none was
    made) m, the samples the amplifier clipped in this call, the samples of its last period].
    out_last: (2, P) the last period's samples as the rig saw them: the measured displacement [m]
    and the applied force [N] (each period overwrites it from column 0; P at least a period's).
    out_point: (2 (2H+1) + 1,) the point the call ends on: the means of x's and f's coefficients
    and of X*_f over its last min(buffer, periods written) periods (see :func:`period_means`;
    not written when the call diverges).
    Stop rule: ramp > 0 -> until X*1s >= stop amplitude; else every ``interval`` periods the
    steady-state indicator against tol. Always at most ``max_periods`` periods.
    general: False compiles the hardware and the modal plant out (:func:`advance_ideal`);
    cubic: the nonlinearity is k3 x^3 alone (:func:`advance_ideal_cubic`).
    Returns (status, periods written).
    """
    harmonics, substeps, interval, buffer, max_periods, delay = schedule(options)
    noise, qx, range_x, gain, vlimit = channels(settings)
    mode = options[O_MODE]
    kp = settings[S_KP]
    kd = settings[S_KD]
    omega = settings[S_OMEGA]
    dt = settings[S_DT]
    mu = settings[S_MU]
    limit = settings[S_RUNAWAY]
    ramp = settings[S_RAMP]
    stop_amplitude = settings[S_STOP_AMPLITUDE]
    tol = settings[S_TOL]

    nb = 2 * harmonics + 1
    n_modes = plant.shape[0]
    vnoise = settings[S_VELOCITY_NOISE]
    qv = settings[S_QUANT_V]
    range_v = settings[S_RANGE_V]
    use_drift, a_drift, b_drift = drift_setup(settings, dt)
    du = drift[0]
    dd = drift[1]
    qs, qds, scratch, x, v, inv_mass, damping, stiffness = load_plant(plant, state)
    k3 = lone_cubic(poly, terms)
    h = dt / substeps
    delta = omega * dt
    samples_per_period = 2.0 * math.pi / delta
    origin = settings[S_PHASE_ORIGIN]
    cd = math.cos(delta)
    sd = math.sin(delta)
    i = counters[0]
    p = counters[1]
    x1s = reference[0]
    x1c = reference[1]

    q = np.empty(nb)
    bx = np.empty(nb)
    bf = np.empty(nb)
    gram = np.empty((nb, nb))
    use_nf = mode != MODE_UNCORRECTED
    rnf = reference_nf if mode == MODE_FIXED else weights
    ramp_step = ramp * dt
    status = NOT_CONVERGED
    written = 0
    out_stats[0] = math.inf
    clipped_total = 0
    last_room = out_last.shape[1]

    while written < max_periods:
        i_end = int(math.ceil(origin + (p + 1) * samples_per_period))
        n = i_end - i
        theta0 = 2.0 * math.pi * ((i - origin) / samples_per_period - p)
        s1 = math.sin(theta0)
        c1 = math.cos(theta0)
        for b in range(nb):
            bx[b] = 0.0
            bf[b] = 0.0
        ref_sum = 0.0
        saturated = 0
        for j in range(n):
            fill_basis(q, s1, c1, harmonics)
            xm = x
            vm = v
            if general:
                xm, du, dd = measure_displacement(x, noise, use_drift, a_drift, b_drift, du, dd, qx, range_x)
                if vnoise > 0.0:
                    vm += vnoise * np.random.standard_normal()
                if qv > 0.0:
                    vm = min(max(qv * math.floor(vm / qv + 0.5), -range_v), range_v)
            xr = x1s * s1 + x1c * c1
            vr = omega * (x1s * c1 - x1c * s1) + ramp * s1
            me = 0.0
            if use_nf:
                # x*_nf = r.q without the fundamental (eq. 22), and its derivative analytically
                rq = rnf[0]
                dv = 0.0
                for k in range(1, harmonics + 1):
                    a = rnf[2 * k - 1]
                    b = rnf[2 * k]
                    sk = q[2 * k - 1]
                    ck = q[2 * k]
                    rq += a * sk + b * ck
                    if k > 1:
                        dv += k * (a * ck - b * sk)
                xr += rq - rnf[1] * s1 - rnf[2] * c1
                vr += omega * dv
                if mode == MODE_LMS:
                    me = mu * (xm - rq)  # e = x - w.q with the same w.q (eq. 23)
            f = kp * (xr - xm) + kd * (vr - vm)
            if general:
                f, clipped = actuate(f, i, delay, delay_line, gain, vlimit)
                saturated += clipped
            if j < last_room:
                out_last[0, j] = xm
                out_last[1, j] = f
            if me != 0.0:  # LMS: w += mu q e (eq. 23), with the period's Fourier sums
                for b in range(nb):
                    qb = q[b]
                    bx[b] += qb * xm
                    bf[b] += qb * f
                    weights[b] += me * qb
            else:
                for b in range(nb):
                    bx[b] += q[b] * xm
                    bf[b] += q[b] * f
            ref_sum += x1s
            if n_modes == 1 or not general:
                x, v = rk4_hold(x, v, f, h, substeps, inv_mass, damping, stiffness, poly, terms, k3, cubic)
            else:
                x, v = rk4_modal(qs, qds, f, h, substeps, plant, poly, terms, scratch)
            i += 1
            if not (abs(x) <= limit) or v != v:
                _save(state, qs, qds, x, v, drift, du, dd, counters, i, p, reference, x1s)
                out_stats[1] = clipped_total
                return (NON_FINITE if (x != x or v != v) else RUNAWAY), written
            sn = s1 * cd + c1 * sd
            c1 = c1 * cd - s1 * sd
            s1 = sn
            x1s += ramp_step
        # period complete: exact least-squares Fourier coefficients of x and f
        period_coefficients(theta0, delta, n, harmonics, gram, bx, bf, out_x[written], out_f[written])
        out_time[written] = i * dt
        out_reference[written] = math.hypot(ref_sum / n, x1c)
        out_saturated[written] = saturated
        out_stats[2] = min(n, last_room)
        clipped_total += saturated
        p += 1
        written += 1
        if ramp > 0.0:
            if x1s >= stop_amplitude:
                status = DONE
                break
        elif written % interval == 0 and written >= buffer:
            indicator = steady_state_indicator(out_x, written, buffer)
            if indicator < out_stats[0]:
                out_stats[0] = indicator
            if indicator < tol:
                status = STEADY
                break
    _save(state, qs, qds, x, v, drift, du, dd, counters, i, p, reference, x1s)
    out_stats[1] = clipped_total
    period_means(out_x, out_f, out_reference, written, buffer, out_point)
    return status, written


@njit(cache=True)
def period_means(out_x, out_f, out_reference, written, buffer, point):
    """point = [mean x coefficients, mean f coefficients, mean X*_f] over rows
    written - n .. written - 1, n = min(buffer, written): the identified point of a wait (paper
    section 3.2). Summed row after row from the first, as numpy's reduction over rows does, and
    compiled without fast-math so that the order is kept (nothing when written is 0)."""
    n = min(buffer, written)
    if n == 0:
        return
    nb = out_x.shape[1]
    first = written - n
    for b in range(nb):
        sx = out_x[first, b]
        sf = out_f[first, b]
        for r in range(first + 1, written):
            sx += out_x[r, b]
            sf += out_f[r, b]
        point[b] = sx / n
        point[nb + b] = sf / n
    sr = out_reference[first]
    for r in range(first + 1, written):
        sr += out_reference[r]
    point[2 * nb] = sr / n


@njit(cache=True, inline="always")
def schedule(options):
    """(harmonics, RK4 substeps per sample, interval, buffer, max periods, delay samples) of a call."""
    return (options[O_HARMONICS], options[O_SUBSTEPS], options[O_INTERVAL], options[O_BUFFER],
            options[O_MAX_PERIODS], options[O_DELAY])


@njit(cache=True, inline="always")
def channels(settings):
    """(displacement noise std, ADC step and full scale of x, amplifier gain and voltage limit)."""
    return settings[S_NOISE], settings[S_QUANT_X], settings[S_RANGE_X], settings[S_GAIN], settings[S_VOLTAGE_LIMIT]


@njit(cache=True, inline="always")
def load_plant(plant, state):
    """A kernel's plant state on entry: (q, q', RK4 scratch, drive-point x and x', and the first
    mode's 1/m, c, k for the one-mode path)."""
    n = plant.shape[0]
    qs = np.empty(n)
    qds = np.empty(n)
    scratch = np.zeros((4, n))
    x = 0.0
    v = 0.0
    for j in range(n):
        qs[j] = state[j]
        qds[j] = state[n + j]
        x += qs[j]
        v += qds[j]
    return qs, qds, scratch, x, v, 1.0 / plant[0, 0], plant[0, 1], plant[0, 2]


@njit(cache=True, inline="always")
def drift_setup(settings, dt):
    """(drift on, a, b) of the displacement channel's drift (see drift_coefficients)."""
    if settings[S_DRIFT] > 0.0:
        a, b = drift_coefficients(settings[S_DRIFT], settings[S_DRIFT_TIME], dt)
        return True, a, b
    return False, 0.0, 0.0


@njit(cache=True, inline="always")
def measure_displacement(x, noise, use_drift, a_drift, b_drift, du, dd, qx, range_x):
    """The displacement channel: x + white noise + drift (state du, dd advanced), then the ADC.
    Returns (xm, du, dd)."""
    xm = x
    if noise > 0.0:
        xm += noise * np.random.standard_normal()
    if use_drift:
        du = a_drift * du + b_drift * np.random.standard_normal()
        dd = a_drift * dd + (1.0 - a_drift) * du
        xm += dd
    if qx > 0.0:
        xm = min(max(qx * math.floor(xm / qx + 0.5), -range_x), range_x)
    return xm, du, dd


@njit(cache=True, inline="always")
def actuate(f, i, delay, delay_line, gain, vlimit):
    """The force that acts for a command computed at sample i: ``delay`` samples later (the delay
    line), clipped by the amplifier. Returns (force, 1 if clipped else 0)."""
    if delay > 0:
        delay_line[i % (delay + 1)] = f
        f = delay_line[(i + 1) % (delay + 1)]
    if gain > 0.0 and abs(f) > gain * vlimit:
        return (gain * vlimit if f > 0.0 else -gain * vlimit), 1
    return f, 0


@njit(cache=True, inline="always")
def save_plant(state, qs, qds, x, v, drift, du, dd):
    """Write the plant's state (the scalar path keeps x, v; the modal one its q, q') and the
    drift's back for the next call."""
    drift[0] = du
    drift[1] = dd
    n = qs.size
    if n == 1:
        state[0] = x
        state[1] = v
    else:
        for j in range(n):
            state[j] = qs[j]
            state[n + j] = qds[j]


@njit(cache=True, inline="always")
def _save(state, qs, qds, x, v, drift, du, dd, counters, i, p, reference, x1s):
    """Write the loop's state back for the next call: the plant's, the drift's, the counters and
    the ramped reference."""
    save_plant(state, qs, qds, x, v, drift, du, dd)
    counters[0] = i
    counters[1] = p
    reference[0] = x1s
