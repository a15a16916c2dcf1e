"""Harmonic basis, per-period Fourier estimation and the zero-order-hold correction.

Axis convention (used everywhere in cbc_cli): a coefficient vector of harmonics 0..H has
length ``2H+1`` and order ``[X0, X1s, X1c, X2s, X2c, ..., XHs, XHc]``, so that
``x(t) = X0 + sum_k Xks sin(k w t) + Xkc cos(k w t)``; index of ``Xks`` is ``2k-1``.

Per-period estimate: a period of ``fs/f`` samples is rarely a whole number of samples, so a
plain DFT over the samples of one period leaks. Instead the coefficients are the least-squares
fit of the basis to the samples that fall in the period, ``G a = Q^T x``; the Gram matrix
``G = Q^T Q`` is built in closed form from geometric sums of ``exp(i m theta_j)``, so the
estimate is exact (to rounding) for any signal band-limited to harmonic H, whatever the
fractional sample count, at O(H^2) cost per period instead of O(H^2) per sample.
"""

import math

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)


@njit(cache=True, inline="always")
def fill_basis(q, s1, c1, harmonics):
    """q = [1, sin wt, cos wt, ..., sin Hwt, cos Hwt] from (sin wt, cos wt) by angle addition."""
    q[0] = 1.0
    q[1] = s1
    q[2] = c1
    for k in range(2, harmonics + 1):
        sp = q[2 * k - 3]
        cp = q[2 * k - 2]
        q[2 * k - 1] = sp * c1 + cp * s1
        q[2 * k] = cp * c1 - sp * s1


@njit(cache=True)
def gram_matrix(theta0, delta, n, harmonics, gram):
    """Gram matrix of the harmonic basis at the n samples theta_j = theta0 + j delta, in place.

    Uses sum_j exp(i m theta_j) = exp(i m theta0) (1 - exp(i m n delta)) / (1 - exp(i m delta)).
    """
    mmax = 2 * harmonics
    cs = np.empty(mmax + 1)
    sn = np.empty(mmax + 1)
    cs[0] = n
    sn[0] = 0.0
    # sum = sin(m n delta/2) / sin(m delta/2) * exp(i m (theta0 + (n-1) delta/2)); the powers of
    # exp(i delta/2), exp(i n delta/2) and exp(i phi) come from three sincos and recurrences
    half = 0.5 * delta
    phi = theta0 + (n - 1) * half
    ch, sh = math.cos(half), math.sin(half)
    cn, snn = math.cos(n * half), math.sin(n * half)
    cp, sp = math.cos(phi), math.sin(phi)
    ch_m, sh_m = 1.0, 0.0
    cn_m, sn_m = 1.0, 0.0
    cp_m, sp_m = 1.0, 0.0
    for m in range(1, mmax + 1):
        ch_m, sh_m = ch_m * ch - sh_m * sh, sh_m * ch + ch_m * sh
        cn_m, sn_m = cn_m * cn - sn_m * snn, sn_m * cn + cn_m * snn
        cp_m, sp_m = cp_m * cp - sp_m * sp, sp_m * cp + cp_m * sp
        if abs(sh_m) < 1e-9:
            # m delta is a multiple of 2 pi: every sample has the same phase
            cs[m] = n * math.cos(m * theta0)
            sn[m] = n * math.sin(m * theta0)
        else:
            ratio = sn_m / sh_m
            cs[m] = ratio * cp_m
            sn[m] = ratio * sp_m
    gram[0, 0] = n
    for k in range(1, harmonics + 1):
        gram[0, 2 * k - 1] = sn[k]
        gram[0, 2 * k] = cs[k]
        gram[2 * k - 1, 0] = sn[k]
        gram[2 * k, 0] = cs[k]
        for j in range(1, harmonics + 1):
            d = abs(j - k)
            sgn_d = 1.0 if j >= k else -1.0
            # sin j sin k = (cos(j-k) - cos(j+k))/2, cos j cos k = (cos(j-k) + cos(j+k))/2,
            # sin j cos k = (sin(j+k) + sin(j-k))/2
            gram[2 * j - 1, 2 * k - 1] = 0.5 * (cs[d] - cs[j + k])
            gram[2 * j, 2 * k] = 0.5 * (cs[d] + cs[j + k])
            gram[2 * j - 1, 2 * k] = 0.5 * (sn[j + k] + sgn_d * sn[d])
            gram[2 * k, 2 * j - 1] = gram[2 * j - 1, 2 * k]


@njit(cache=True)
def cholesky_inplace(a):
    """Lower Cholesky factor of the SPD matrix a, in place (upper part left untouched)."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= a[j, k] * a[j, k]
        d = math.sqrt(s)
        a[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s / d


@njit(cache=True)
def cholesky_solve(lower, b, out):
    """Solve (L L^T) out = b with the factor from :func:`cholesky_inplace`."""
    n = b.size
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= lower[i, k] * out[k]
        out[i] = s / lower[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= lower[k, i] * out[k]
        out[i] = s / lower[i, i]


@njit(cache=True)
def zoh_correct(coefficients, delta, harmonics):
    """Fourier coefficients of the zero-order-hold staircase from those of its samples, in place.

    A sample sequence Re(A exp(i k w t_j)) held for dt has, at harmonic k, the complex amplitude
    A exp(-i k delta / 2) sinc(k delta / 2) with delta = w dt: half a sample of delay and a
    slight droop. This is the force that actually acts on the plant.
    """
    for k in range(1, harmonics + 1):
        y = 0.5 * k * delta
        gain = math.sin(y) / y
        cr = math.cos(y) * gain
        ci = -math.sin(y) * gain
        fs = coefficients[2 * k - 1]
        fc = coefficients[2 * k]
        # A = fc - i fs ; A' = A (cr + i ci)
        ar = fc * cr + fs * ci
        ai = fc * ci - fs * cr
        coefficients[2 * k] = ar
        coefficients[2 * k - 1] = -ai


@njit(cache=True, inline="always")
def period_coefficients(theta0, delta, n, harmonics, gram, bx, bf, out_x, out_f):
    """One period's x and force coefficients from its basis sums bx = Q^T x and bf = Q^T f over
    the n samples at theta0 + j delta (the kernels' per-period solve): the least-squares fit
    through the closed-form Gram matrix (scratch ``gram``), the force's corrected to the
    zero-order-hold staircase that acts on the plant."""
    gram_matrix(theta0, delta, n, harmonics, gram)
    cholesky_inplace(gram)
    cholesky_solve(gram, bx, out_x)
    cholesky_solve(gram, bf, out_f)
    zoh_correct(out_f, delta, harmonics)


@njit(cache=True)
def fourier_fit(samples, theta0, delta, harmonics):
    """Least-squares Fourier coefficients of samples taken at theta0 + j delta (j = 0..n-1).

    Exact for a signal band-limited to harmonic ``harmonics`` whatever n; equal to the DFT
    coefficients when n delta is a whole period.
    """
    nb = 2 * harmonics + 1
    n = samples.size
    gram = np.zeros((nb, nb))
    gram_matrix(theta0, delta, n, harmonics, gram)
    cholesky_inplace(gram)
    rhs = np.zeros(nb)
    q = np.empty(nb)
    for j in range(n):
        th = theta0 + j * delta
        fill_basis(q, math.sin(th), math.cos(th), harmonics)
        for b in range(nb):
            rhs[b] += q[b] * samples[j]
    out = np.empty(nb)
    cholesky_solve(gram, rhs, out)
    return out


@njit(cache=True)
def lms_filter(samples, theta0, delta, harmonics, mu, weights):
    """Run the LMS filter (paper eq. 23) over samples; returns the weight history (n, 2H+1).

    e = x - w.q ; w := w + mu q e, with q the harmonic basis at theta0 + j delta.
    ``weights`` holds the initial weights and is updated in place.
    """
    nb = 2 * harmonics + 1
    n = samples.size
    history = np.empty((n, nb))
    q = np.empty(nb)
    for j in range(n):
        th = theta0 + j * delta
        fill_basis(q, math.sin(th), math.cos(th), harmonics)
        e = samples[j]
        for b in range(nb):
            e -= weights[b] * q[b]
        for b in range(nb):
            weights[b] += mu * q[b] * e
            history[j, b] = weights[b]
    return history
