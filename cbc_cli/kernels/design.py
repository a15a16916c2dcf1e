"""The sampled CBC loop's per-sample linear map, multiplied out over a period (cbc tune).

State of the linearised loop at sample k, ``[s (m), line (d), w (nb)]``:
  s     the plant's state perturbation (modal displacements and velocities, m = 2 n),
  line  the d force commands computed but not yet applied (computation delay),
  w     the LMS weights (nb = 2H + 1; nb = 0 for the PD loop alone).
One sample (as in cbc_cli.kernels.loop.advance, with the reference's fundamental exogenous):
  x = cx.s ;  f = -kvec.s + g_k.w                         (eq. 5 with x*_nf = w.q_nf, eq. 22)
  applied = f (d = 0) or line[d-1] ;  s <- phi_k s + gamma_k applied   (zero-order hold)
  line <- [f, line[0], ..., line[d-2]]
  w <- w + mu q_k (x - q_k.w)                               (eq. 23)
"""

import numpy as np
from numba import njit

from . import _cache  # noqa: F401  (numba's cache directory, before any @njit)


@njit(cache=True)
def loop_monodromy(phi, gamma, kvec, cx, q, g, mu, delay, out):
    """out = M_{N-1} ... M_1 M_0, the product of the per-sample maps over the N rows of q.

    phi (P, m, m), gamma (P, m): the plant's transition over sample k is row k % P (P = 1 for
    a time-invariant plant); q, g (N, nb): the LMS basis at sample k and the command's gain on
    the weights (nb = 0: no LMS); out (m + delay + nb, m + delay + nb).
    """
    m = phi.shape[1]
    nb = q.shape[1]
    dim = m + delay + nb
    n = q.shape[0]
    p = phi.shape[0]
    for i in range(dim):
        for j in range(dim):
            out[i, j] = 1.0 if i == j else 0.0
    s_new = np.empty(m)
    for k in range(n):
        r = k % p
        for j in range(dim):
            x = 0.0
            f = 0.0
            for a in range(m):
                x += cx[a] * out[a, j]
                f -= kvec[a] * out[a, j]
            e = x
            for b in range(nb):
                wb = out[m + delay + b, j]
                f += g[k, b] * wb
                e -= q[k, b] * wb
            applied = f if delay == 0 else out[m + delay - 1, j]
            for a in range(m):
                acc = gamma[r, a] * applied
                for c in range(m):
                    acc += phi[r, a, c] * out[c, j]
                s_new[a] = acc
            for a in range(m):
                out[a, j] = s_new[a]
            for t in range(delay - 1, 0, -1):
                out[m + t, j] = out[m + t - 1, j]
            if delay > 0:
                out[m, j] = f
            me = mu * e
            for b in range(nb):
                out[m + delay + b, j] += me * q[k, b]
