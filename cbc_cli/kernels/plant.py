"""Plant: nonlinear restoring force and fixed-step RK4 under a zero-order-hold force.

Packed nonlinearity (built by ``cbc_cli.nonlinearity.pack``):

- ``poly``: dense coefficients ``k_n`` of ``sum_n k_n |x|^n sgn(x)`` for integer ``n >= 1``
  (index = exponent; ``poly[0]`` is 0), evaluated as ``x * sum_n k_n |x|^(n-1)`` by Horner.
- ``terms``: rows ``(code, a, b)`` for everything else:
  ``TERM_POWER`` (exponent a, coefficient b: ``b |x|^a sgn(x)``, non-integer a),
  ``TERM_PIECEWISE`` (stiffness a, clearance b: ``a (|x| - b) sgn(x)`` outside the gap),
  ``TERM_QUADRATIC_DAMPING`` (coefficient a: ``a |v| v``),
  ``TERM_COULOMB`` (force a: ``a sgn(v)``).
"""

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)

from .codes import TERM_PIECEWISE, TERM_POWER, TERM_QUADRATIC_DAMPING


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def nonlinear_force(x, v, poly, terms):
    """f_nl(x, v) [N] of the packed term list (docs: The simulated rig; paper eqs. 24-29)."""
    # sum_n k_n |x|^n sgn(x) = x sum_n k_n |x|^(n-1) for n >= 1 (poly[0] is always 0): Horner
    # from the highest coefficient, and no sign branch, on the RK4 stages' critical path
    ax = abs(x)
    s = poly[poly.size - 1]
    for n in range(poly.size - 2, 0, -1):
        s = s * ax + poly[n]
    f = x * s
    for j in range(terms.shape[0]):
        code = terms[j, 0]
        a = terms[j, 1]
        b = terms[j, 2]
        if code == TERM_POWER:
            if x > 0.0:
                f += b * ax**a
            elif x < 0.0:
                f -= b * ax**a
        elif code == TERM_PIECEWISE:
            if x > b:
                f += a * (x - b)
            elif x < -b:
                f += a * (x + b)
        elif code == TERM_QUADRATIC_DAMPING:
            f += a * abs(v) * v
        else:
            if v > 0.0:
                f += a
            elif v < 0.0:
                f -= a
    return f


@njit(cache=True)
def lone_cubic(poly, terms) -> float:
    """k_3 when the packed nonlinearity is k_3 |x|^3 sgn(x) = k_3 x^3 alone (the paper's beam and
    Duffing systems), else 0 (see :func:`acceleration`'s ``cubic``)."""
    if poly.size == 4 and poly[1] == 0.0 and poly[2] == 0.0 and terms.shape[0] == 0:
        return poly[3]
    return 0.0


@njit(cache=True)
def cubic_force(x, k3):
    """k3 |x|^3 sgn(x) = x ((k3 |x|) |x|) [N], the products of :func:`nonlinear_force`'s Horner
    for a lone cubic term, compiled without fast-math (one product at a time). The sums around
    it may still be grouped otherwise than in the general kernel: the orbits agree to rounding
    (tests/test_rig.py), not to the bit."""
    ax = abs(x)
    return x * ((k3 * ax) * ax)


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def acceleration(x, v, force, inv_mass, damping, stiffness, poly, terms, k3=0.0, cubic=False):
    """x'' = (f - c x' - k x - f_nl(x, x')) / m  [m/s^2]. ``cubic`` (a compile-time constant of
    the caller): the nonlinearity is k3 x^3 alone (:func:`lone_cubic`), evaluated by
    :func:`cubic_force` with no loop and no load."""
    if cubic:
        fnl = cubic_force(x, k3)
    else:
        fnl = nonlinear_force(x, v, poly, terms)
    return (force - damping * v - stiffness * x - fnl) * inv_mass


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def rk4_step(x, v, f_start, f_mid, f_end, h, inv_mass, damping, stiffness, poly, terms, k3=0.0, cubic=False):
    """One classical RK4 step of h [s] with the external force at the step's start, middle
    and end [N] (equal for a held force, samples of f(t) for continuous forcing); k3 as in
    :func:`acceleration`."""
    a1 = acceleration(x, v, f_start, inv_mass, damping, stiffness, poly, terms, k3, cubic)
    x2 = x + 0.5 * h * v
    v2 = v + 0.5 * h * a1
    a2 = acceleration(x2, v2, f_mid, inv_mass, damping, stiffness, poly, terms, k3, cubic)
    x3 = x + 0.5 * h * v2
    v3 = v + 0.5 * h * a2
    a3 = acceleration(x3, v3, f_mid, inv_mass, damping, stiffness, poly, terms, k3, cubic)
    x4 = x + h * v3
    v4 = v + h * a3
    a4 = acceleration(x4, v4, f_end, inv_mass, damping, stiffness, poly, terms, k3, cubic)
    return x + h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4), v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def rk4_hold(x, v, force, h, substeps, inv_mass, damping, stiffness, poly, terms, k3=0.0, cubic=False):
    """Advance (x, v) by ``substeps`` classical RK4 steps of ``h`` [s] with the force held constant.

    The force is the zero-order-hold output of the controller, constant over the sample,
    so the ODE is smooth within a sample and RK4 keeps its fourth order there.
    """
    for _ in range(substeps):
        x, v = rk4_step(x, v, force, force, force, h, inv_mass, damping, stiffness, poly, terms, k3, cubic)
    return x, v


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def rk4_modal(q, qd, force, h, substeps, modal, poly, terms, scratch):
    """RK4 for n modes driven at one point: m_j q_j'' + c_j q_j' + k_j q_j = f - f_nl(x, x'),
    with x = sum_j q_j and x' = sum_j q_j' the drive-point displacement and velocity.

    q, qd (n,) are updated in place; modal (n, 3) holds [m, c, k] per mode; scratch (4, n)
    holds the weighted sums of the stage velocities and accelerations and the stage state.
    Returns the new drive-point (x, v).
    """
    for _ in range(substeps):
        rk4_modal_step(q, qd, force, force, force, h, modal, poly, terms, scratch)
    n = q.size
    x = 0.0
    v = 0.0
    for j in range(n):
        x += q[j]
        v += qd[j]
    return x, v


@njit(cache=True, inline="always", fastmath={"reassoc", "contract"})
def rk4_modal_step(q, qd, f_start, f_mid, f_end, h, modal, poly, terms, scratch):
    """One classical RK4 step of h [s] of the modal plant (see rk4_modal) with the external
    force at the step's start, middle and end [N], as in rk4_step; q, qd updated in place."""
    n = q.size
    dq = scratch[0]
    dv = scratch[1]
    qs = scratch[2]
    vs = scratch[3]
    for j in range(n):
        dq[j] = 0.0
        dv[j] = 0.0
        qs[j] = q[j]
        vs[j] = qd[j]
    for stage in range(4):
        x = 0.0
        v = 0.0
        for j in range(n):
            x += qs[j]
            v += vs[j]
        force = f_start if stage == 0 else (f_end if stage == 3 else f_mid)
        g = force - nonlinear_force(x, v, poly, terms)
        w = 1.0 if (stage == 0 or stage == 3) else 2.0
        nxt = 0.5 * h if stage < 2 else h
        for j in range(n):
            a = (g - modal[j, 1] * vs[j] - modal[j, 2] * qs[j]) / modal[j, 0]
            dq[j] += w * vs[j]
            dv[j] += w * a
            if stage < 3:
                qs[j] = q[j] + nxt * vs[j]
                vs[j] = qd[j] + nxt * a
    for j in range(n):
        q[j] += h / 6.0 * dq[j]
        qd[j] += h / 6.0 * dv[j]


@njit(cache=True)
def nonlinear_force_array(x, v, poly, terms):
    """Vectorised :func:`nonlinear_force` over arrays of x [m] and v [m/s] (tests, cross-checks)."""
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = nonlinear_force(x[i], v[i], poly, terms)
    return out


@njit(cache=True)
def simulate_open_loop(x0, v0, force_samples, dt, substeps, mass, damping, stiffness, poly, terms):
    """Integrate the plant under a sampled (zero-order-hold) force; returns x, v at each sample.

    ``force_samples[i]`` acts on ``[i dt, (i+1) dt)``; row i of the output is the state at ``i dt``.
    """
    n = force_samples.size
    xs = np.empty(n + 1)
    vs = np.empty(n + 1)
    x = x0
    v = v0
    xs[0] = x
    vs[0] = v
    h = dt / substeps
    inv_mass = 1.0 / mass
    for i in range(n):
        x, v = rk4_hold(x, v, force_samples[i], h, substeps, inv_mass, damping, stiffness, poly, terms)
        xs[i + 1] = x
        vs[i + 1] = v
    return xs, vs
