"""Open-loop time integration of the plant under continuous harmonic forcing (no controller).

Used for Floquet multipliers of harmonic-balance orbits (monodromy by finite differences),
for the long open-loop simulations that check them, and for sine sweeps.
"""

import math

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)

from .plant import rk4_modal, rk4_modal_step, rk4_step


@njit(cache=True, inline="always")
def _harmonic_force(force, omega, t, harmonics):
    """f(t) = F0 + sum_k Fks sin(k w t) + Fkc cos(k w t) [N]."""
    f = force[0]
    th = omega * t
    for k in range(1, harmonics + 1):
        f += force[2 * k - 1] * math.sin(k * th) + force[2 * k] * math.cos(k * th)
    return f


@njit(cache=True)
def integrate_forced(x, v, t0, duration, steps, force, omega, mass, damping, stiffness, poly, terms):
    """RK4 over ``duration`` [s] in ``steps`` steps from (x, v) at t0 under f(t) of ``force``.

    Returns the final (x, v).
    """
    harmonics = (force.size - 1) // 2
    h = duration / steps
    inv_mass = 1.0 / mass
    t = t0
    for _ in range(steps):
        f1 = _harmonic_force(force, omega, t, harmonics)
        fm = _harmonic_force(force, omega, t + 0.5 * h, harmonics)
        f4 = _harmonic_force(force, omega, t + h, harmonics)
        x, v = rk4_step(x, v, f1, fm, f4, h, inv_mass, damping, stiffness, poly, terms)
        t += h
    return x, v


@njit(cache=True)
def _force_samples(force, omega, duration, steps):
    """f at the RK4 nodes of :func:`integrate_forced` from t0 = 0: [2i] at t_i, [2i + 1] at
    t_i + h/2 (integrate_forced_modal's mid-step values), [2 steps] at t_{steps-1} + h, with t_i
    accumulated as there (the same values to the bit, computed once for every integration over the
    same period)."""
    harmonics = (force.size - 1) // 2
    h = duration / steps
    out = np.empty(2 * steps + 1)
    t = 0.0
    for i in range(steps):
        out[2 * i] = _harmonic_force(force, omega, t, harmonics)
        out[2 * i + 1] = _harmonic_force(force, omega, t + 0.5 * h, harmonics)
        if i == steps - 1:
            out[2 * steps] = _harmonic_force(force, omega, t + h, harmonics)
        t += h
    return out


@njit(cache=True)
def _integrate_samples(x, v, duration, steps, fs, mass, damping, stiffness, poly, terms):
    """:func:`integrate_forced` from t0 = 0 on the force samples of :func:`_force_samples`."""
    h = duration / steps
    inv_mass = 1.0 / mass
    for i in range(steps):
        x, v = rk4_step(x, v, fs[2 * i], fs[2 * i + 1], fs[2 * i + 2], h, inv_mass, damping, stiffness, poly, terms)
    return x, v


@njit(cache=True)
def monodromy(x0, v0, force, omega, steps, eps_x, eps_v, mass, damping, stiffness, poly, terms):
    """Monodromy matrix of one forcing period about (x0, v0) by central differences (2x2)."""
    period = 2.0 * math.pi / omega
    out = np.empty((2, 2))
    fs = _force_samples(force, omega, period, steps)   # the four integrations share the forcing
    for j in range(2):
        dx = eps_x if j == 0 else 0.0
        dv = eps_v if j == 1 else 0.0
        xp, vp = _integrate_samples(x0 + dx, v0 + dv, period, steps, fs, mass, damping, stiffness, poly, terms)
        xm, vm = _integrate_samples(x0 - dx, v0 - dv, period, steps, fs, mass, damping, stiffness, poly, terms)
        scale = 2.0 * (eps_x if j == 0 else eps_v)
        out[0, j] = (xp - xm) / scale
        out[1, j] = (vp - vm) / scale
    return out


@njit(cache=True)
def integrate_forced_modal(q, qd, t0, duration, steps, force, omega, modal, poly, terms):
    """Modal counterpart of integrate_forced (q, qd updated in place). The force is held at its
    mid-step value over each step (second order in h for the forcing, which is smooth and slow
    against the 2000 steps per period used here)."""
    harmonics = (force.size - 1) // 2
    h = duration / steps
    scratch = np.zeros((4, q.size))
    t = t0
    for _ in range(steps):
        f = _harmonic_force(force, omega, t + 0.5 * h, harmonics)
        rk4_modal(q, qd, f, h, 1, modal, poly, terms, scratch)
        t += h


@njit(cache=True)
def monodromy_modal(q0, v0, force, omega, steps, eps_x, eps_v, modal, poly, terms):
    """Monodromy (2n x 2n) of one forcing period about the modal state (q0, v0), central differences."""
    n = q0.size
    period = 2.0 * math.pi / omega
    out = np.empty((2 * n, 2 * n))
    # the 4n integrations share the forcing: integrate_forced_modal's mid-step values are the
    # samples' odd ones (the same to the bit)
    fs = _force_samples(force, omega, period, steps)
    h = period / steps
    scratch = np.zeros((4, n))
    for col in range(2 * n):
        res = np.empty((2, 2 * n))
        for side in range(2):
            sign = 1.0 if side == 0 else -1.0
            q = q0.copy()
            qd = v0.copy()
            if col < n:
                q[col] += sign * eps_x
            else:
                qd[col - n] += sign * eps_v
            for i in range(steps):   # integrate_forced_modal on the shared samples
                rk4_modal(q, qd, fs[2 * i + 1], h, 1, modal, poly, terms, scratch)
            for r in range(n):
                res[side, r] = q[r]
                res[side, n + r] = qd[r]
        scale = 2.0 * (eps_x if col < n else eps_v)
        for r in range(2 * n):
            out[r, col] = (res[0, r] - res[1, r]) / scale
    return out


@njit(cache=True)
def sine_sweep(plant, force_amplitude, f_start, f_stop, rate, dt, substeps, poly, terms,
               out_frequency, out_amplitude):
    """Open-loop sine sweep f(t) = F sin(phi(t)), dphi/dt = 2 pi (f_start + rate t), up or down,
    from rest. plant: (n, 3) rows [m, c, k] of the modes at the drive point (n = 1: one mode).

    One row per excitation cycle: the mean instantaneous frequency over the cycle [Hz] and
    the response's fundamental amplitude X_f = hypot(X1s, X1c) over it [m], X1s and X1c the
    projections of x on sin(phi) and cos(phi) (trapezoidal in phi). Returns rows written.
    """
    n_modes = plant.shape[0]
    inv_mass = 1.0 / plant[0, 0]
    damping = plant[0, 1]
    stiffness = plant[0, 2]
    q = np.zeros(n_modes)
    qd = np.zeros(n_modes)
    scratch = np.zeros((4, n_modes))
    x = 0.0
    v = 0.0
    h = dt / substeps
    direction = 1.0 if f_stop >= f_start else -1.0
    rate = abs(rate) * direction
    two_pi = 2.0 * math.pi
    phi = 0.0
    t = 0.0
    fr = f_start
    rows = 0
    n_max = out_frequency.size
    acc_s = 0.0
    acc_c = 0.0
    acc_f = 0.0
    acc_n = 0
    cycle_end = two_pi
    prev = x * math.sin(phi), x * math.cos(phi)
    while rows < n_max:
        if (direction > 0 and fr >= f_stop) or (direction < 0 and fr <= f_stop):
            break
        wa = two_pi * fr
        f1 = force_amplitude * math.sin(phi)
        phm = phi + 0.5 * h * wa + 0.25 * math.pi * rate * h * h
        fm = force_amplitude * math.sin(phm)
        ph4 = phi + h * wa + math.pi * rate * h * h
        f4 = force_amplitude * math.sin(ph4)
        if n_modes == 1:
            x, v = rk4_step(x, v, f1, fm, f4, h, inv_mass, damping, stiffness, poly, terms)
        else:
            rk4_modal_step(q, qd, f1, fm, f4, h, plant, poly, terms, scratch)
            x = 0.0
            for j in range(n_modes):
                x += q[j]
        dphi = ph4 - phi
        phi = ph4
        t += h
        fr = f_start + rate * t
        cur = x * math.sin(phi), x * math.cos(phi)
        acc_s += 0.5 * (prev[0] + cur[0]) * dphi
        acc_c += 0.5 * (prev[1] + cur[1]) * dphi
        prev = cur
        acc_f += fr
        acc_n += 1
        if phi >= cycle_end:
            out_frequency[rows] = acc_f / acc_n
            out_amplitude[rows] = math.hypot(acc_s, acc_c) / math.pi
            rows += 1
            acc_s = 0.0
            acc_c = 0.0
            acc_f = 0.0
            acc_n = 0
            cycle_end += two_pi
        if not (abs(x) < 1e30):
            break
    return rows
