"""Gaussian-process regression of one force component over scaled inputs (frequency, X_f)
each mapped to [0, 1]: the kernel C RBF(l1, l2) + W with its hyperparameters optimised on the
log marginal likelihood (:func:`_optimised_kernel`), the GP with that kernel fixed
(:class:`GaussianProcess`), and local GPs blended where one stationary kernel cannot hold both a
sharp feature and the flat surface beside it (:class:`LocalGaussianProcess`)."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError


class ManifoldError(InputError):
    """The S-curves cannot support a manifold (too few, degenerate), or a slice is empty."""


CONSTANT_BOUNDS = (1e-3, 1e4)
LENGTH_BOUNDS = (1e-2, 1e2)
NOISE_BOUNDS = (1e-9, 1e-1)
JITTERS = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6)   # added to the diagonal until the Cholesky factor exists


class Kernel:
    """C RBF(l1, l2) + W: hyperparameters ``theta = log [C, l1, l2, W]``, and optionally a fifth,
    the angle a [rad] of the RBF's axes against the inputs' (a rotated kernel: its length scales
    along and across a feature that runs diagonally); str() in scikit-learn's notation (stored
    in /manifold's attributes)."""

    def __init__(self, theta):
        self.theta = np.asarray(theta, dtype=float)
        self.constant, l1, l2, self.noise_level = np.exp(self.theta[:4])
        self.length_scale = np.array([l1, l2])
        self.angle = float(self.theta[4]) if self.theta.size > 4 else 0.0

    @staticmethod
    def bounds(rotated=False):
        b = np.log([CONSTANT_BOUNDS, LENGTH_BOUNDS, LENGTH_BOUNDS, NOISE_BOUNDS])
        return np.vstack([b, [[-0.5 * math.pi, 0.5 * math.pi]]]) if rotated else b

    def transform(self, z):
        """The inputs in the kernel's axes, in length scales: u = R(a) z / l."""
        if self.angle == 0.0:
            return z / self.length_scale
        c, s = math.cos(self.angle), math.sin(self.angle)
        return np.column_stack([c * z[:, 0] + s * z[:, 1], -s * z[:, 0] + c * z[:, 1]]) / self.length_scale

    def __str__(self):
        turn = f", angle {math.degrees(self.angle):.3g} deg" if self.angle else ""
        return (f"{math.sqrt(self.constant):.3g}**2 * RBF(length_scale=[{self.length_scale[0]:.3g}, "
                f"{self.length_scale[1]:.3g}]{turn}) + WhiteKernel(noise_level={self.noise_level:.3g})")


class GaussianProcess:
    """GP regression of one force component over the scaled inputs z (n, 2) with a fixed
    :class:`Kernel`, targets normalised (mean 0, std 1) as scikit-learn's normalize_y did: the
    Cholesky factor and weights once (``fit``); the posterior mean at points, with its gradient
    from the same exponentials, and on a tensor grid as one matrix product (the RBF factorises
    over the two inputs); the posterior std (the white noise included) where it is drawn."""

    def __init__(self, kernel: Kernel):
        self.kernel_ = kernel

    def fit(self, z, y):
        self.y_mean_, self.y_std_ = float(y.mean()), float(y.std()) or 1.0
        yn = (y - self.y_mean_) / self.y_std_
        k = self.kernel_
        self.train_ = k.transform(z)                   # (n, 2), in the kernel's axes and length scales
        gram = k.constant * np.exp(-0.5 * _squared_distances(self.train_, self.train_))
        from scipy.linalg import cho_factor, cho_solve

        for jitter in JITTERS:   # dense S-curves can make the matrix singular to round-off
            try:
                self.factor_ = cho_factor(gram + (k.noise_level + jitter) * np.eye(z.shape[0]), lower=True)
                break
            except np.linalg.LinAlgError:
                continue
        else:
            raise ManifoldError("the S-curves are too close to duplicate points for a GP fit")
        self.alpha_ = cho_solve(self.factor_, yn)
        self.weights_ = self.alpha_ * k.constant * self.y_std_
        return self

    def mean(self, z, gradient=False):
        """Posterior mean at scaled points z (m, 2); with ``gradient``, also d/dz (m, 2)."""
        u = self.kernel_.transform(z)
        out = np.empty(z.shape[0])
        grad = np.empty_like(z) if gradient else None
        for a in range(0, z.shape[0], 2048):    # bounded memory: (2048, n) at a time
            d0 = u[a:a + 2048, :1] - self.train_[:, 0]
            d1 = u[a:a + 2048, 1:] - self.train_[:, 1]
            w = np.exp(-0.5 * (d0 * d0 + d1 * d1)) * self.weights_
            out[a:a + 2048] = w.sum(axis=1)
            if gradient:   # d/du, then back to the inputs: du/dz = diag(1/l) R(a)
                grad[a:a + 2048, 0] = -(w * d0).sum(axis=1) / self.kernel_.length_scale[0]
                grad[a:a + 2048, 1] = -(w * d1).sum(axis=1) / self.kernel_.length_scale[1]
        out += self.y_mean_
        if gradient and self.kernel_.angle:
            c, s = math.cos(self.kernel_.angle), math.sin(self.kernel_.angle)
            grad = np.column_stack([c * grad[:, 0] - s * grad[:, 1], s * grad[:, 0] + c * grad[:, 1]])
        return (out, grad) if gradient else out

    def mean_grid(self, z0, z1):
        """Posterior mean on the tensor grid of scaled axes z0 (nf,) x z1 (nx,): (nx, nf)."""
        if self.kernel_.angle:   # a rotated kernel does not factorise over the two axes
            g0, g1 = np.meshgrid(z0, z1)
            return self.mean(np.column_stack([g0.ravel(), g1.ravel()])).reshape(z1.size, z0.size)
        ls = self.kernel_.length_scale
        e0 = np.exp(-0.5 * (z0[:, None] / ls[0] - self.train_[:, 0]) ** 2)
        e1 = np.exp(-0.5 * (z1[:, None] / ls[1] - self.train_[:, 1]) ** 2)
        return (e1 * self.weights_) @ e0.T + self.y_mean_

    def std(self, z):
        """Posterior std at scaled points z (m, 2), the white noise included [target units]."""
        from scipy.linalg import solve_triangular

        k = self.kernel_
        cross = k.constant * np.exp(-0.5 * _squared_distances(k.transform(z), self.train_))
        v = solve_triangular(self.factor_[0], cross.T, lower=True, check_finite=False)
        var = k.constant + k.noise_level - np.einsum("ij,ij->j", v, v)
        return np.sqrt(np.maximum(var, 0.0)) * self.y_std_   # round-off can make it slightly negative


def _squared_distances(a, b):
    """(m, n) squared Euclidean distances of the rows of a (m, 2) and b (n, 2)."""
    return (a[:, :1] - b[:, 0]) ** 2 + (a[:, 1:] - b[:, 1]) ** 2



def _optimised_kernel(initial, z, y, restarts: int, seed: int, jitter: float = JITTERS[0],
                      shortest=None, rotated: bool = False) -> Kernel:
    """The :class:`Kernel` whose hyperparameters maximise the log marginal likelihood of the
    normalised targets y at the scaled inputs z (the objective, bounds and random restarts that
    scikit-learn's regressor used here before), from ``initial`` (theta) and ``restarts`` random
    starts, with the likelihood's gradient written out for this kernel: per evaluation one
    Cholesky factor, K^-1 and four elementwise sums (0.33 s for the two components of make run's
    16 S-curves, where scikit-learn's generic (n, n, 4) gradient tensors took 1.5 s).

    theta = log [C, l1, l2, W]; K = C E + (W + jitter) I, E = exp(-D1 / 2 l1^2 - D2 / 2 l2^2);
    dLML/dtheta_k = tr((a a^T - K^-1) dK/dtheta_k) / 2, a = K^-1 y, with dK/dlog C = C E,
    dK/dlog l_d = C E D_d / l_d^2, dK/dlog W = W I."""
    from scipy.linalg import cho_factor, cho_solve
    from scipy.optimize import minimize

    y = (y - y.mean()) / (y.std() or 1.0)     # normalize_y, as the regressor will
    n = y.size
    dz0 = z[:, :1] - z[:, 0]
    dz1 = z[:, 1:] - z[:, 1]
    d1, d2 = dz0 ** 2, dz1 ** 2
    eye = np.eye(n)

    def objective(theta):
        c, l1, l2, w = np.exp(theta[:4])
        if rotated:   # the rotated axes' differences; dK/da = -C E du0 du1 (1/l1^2 - 1/l2^2)
            ca, sa = math.cos(theta[4]), math.sin(theta[4])
            du0, du1 = ca * dz0 + sa * dz1, -sa * dz0 + ca * dz1
            r1, r2 = du0 ** 2, du1 ** 2
        else:
            r1, r2 = d1, d2
        ce = c * np.exp(-0.5 * (r1 / (l1 * l1) + r2 / (l2 * l2)))
        try:
            factor = cho_factor(ce + (w + jitter) * eye, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return np.inf, np.zeros(4)
        a = cho_solve(factor, y, check_finite=False)
        lml = -0.5 * y @ a - np.log(np.diag(factor[0])).sum() - 0.5 * n * math.log(2 * math.pi)
        m = np.outer(a, a) - cho_solve(factor, eye, check_finite=False)
        mce = m * ce
        grad = 0.5 * np.array([mce.sum(), (mce * r1).sum() / (l1 * l1), (mce * r2).sum() / (l2 * l2),
                               w * np.trace(m)])
        if rotated:
            grad = np.append(grad, -0.5 * (mce * du0 * du1).sum() * (1.0 / (l1 * l1) - 1.0 / (l2 * l2)))
        return -lml, -grad

    bounds = Kernel.bounds(rotated)
    if rotated and initial.size < 5:
        initial = np.append(initial, 0.0)
    if shortest is not None:   # the length scales no shorter than the data can resolve
        bounds[1:3, 0] = np.maximum(bounds[1:3, 0], np.log(shortest))
    rng = np.random.RandomState(seed)
    starts = [np.clip(initial, bounds[:, 0], bounds[:, 1])] + [rng.uniform(bounds[:, 0], bounds[:, 1])
                                                              for _ in range(restarts)]
    best = None
    for theta0 in starts:
        res = minimize(objective, theta0, jac=True, method="L-BFGS-B", bounds=bounds)
        if best is None or res.fun < best.fun:
            best = res
    return Kernel(best.x)




def _bump(t):
    """cos^2(pi t / 2) on |t| < 1, else 0: bumps one half-width apart sum to one (a partition of
    unity), and so do their products over two axes."""
    return np.where(np.abs(t) < 1.0, np.cos(0.5 * math.pi * np.clip(t, -1.0, 1.0)) ** 2, 0.0)


def _dbump(t):
    return np.where(np.abs(t) < 1.0, -0.5 * math.pi * np.sin(math.pi * np.clip(t, -1.0, 1.0)), 0.0)


class LocalGaussianProcess:
    """Local GPs over a lattice of windows in the scaled inputs, blended by a partition of unity.

    A single stationary kernel takes one length scale per input for the whole surface: where two
    modes interact the response surface has a valley a few per cent of X_f wide running across
    the S-curves, beside a flat small-amplitude region, and the one kernel either smooths the
    valley or (its noise level raised) calls it noise. Here each window of the lattice (centres
    ``spacing`` apart, half-width ``spacing`` in each scaled input) has its own GP, its kernel
    optimised on the points within ``MARGIN`` half-widths of its centre; the mean is
    sum_i w_i(z) m_i(z) with w_i = b((z0 - c0) / h0) b((z1 - c1) / h1), b = cos^2 (the weights
    sum to one everywhere), its gradient by the product rule, the std sum_i w_i s_i. The same
    interface as :class:`GaussianProcess`; ``kernel_`` is the kernels' summary."""

    MARGIN = 1.5
    MIN_POINTS = 12   # a window with fewer points takes its neighbours' reach (a wider support)

    def __init__(self, spacing, restarts: int = 1, seed: int = 0, max_points: int = 150, shortest=None,
                 rotated: bool = True):
        self.spacing = np.asarray(spacing, dtype=float)
        self.restarts, self.seed, self.max_points = restarts, seed, max_points
        self.shortest, self.rotated = shortest, rotated

    def fit(self, z, y, initial):
        h = self.spacing
        c0 = np.linspace(0.0, 1.0, int(round(1.0 / h[0])) + 1)
        c1 = np.linspace(0.0, 1.0, int(round(1.0 / h[1])) + 1)
        self.h_ = np.array([c0[1] - c0[0], c1[1] - c1[0]])
        def window(centre):
            a, b = centre
            reach = self.MARGIN
            while True:
                near = np.nonzero((np.abs(z[:, 0] - a) <= reach * self.h_[0])
                                  & (np.abs(z[:, 1] - b) <= reach * self.h_[1]))[0]
                if near.size >= self.MIN_POINTS or reach > 4.0:
                    break
                reach *= 1.5
            if near.size < 3:    # nothing measured here (outside the envelope): the window is empty
                return a, b, None
            pick = near if near.size <= self.max_points else near[
                np.linspace(0, near.size - 1, self.max_points).round().astype(int)]
            kernel = _optimised_kernel(initial, z[pick], y[pick], self.restarts, self.seed, shortest=self.shortest,
                                       rotated=self.rotated)
            return a, b, GaussianProcess(kernel).fit(z[near], y[near])

        self.windows_ = [window((a, b)) for a in c0 for b in c1]
        self.kernels_ = [w[2].kernel_ for w in self.windows_ if w[2] is not None]
        self.kernel_ = _LocalSummary(self.kernels_, self.h_)
        self.y_mean_ = float(y.mean())
        return self

    def _windows_at(self, z):
        """(window's GP, its points' mask, w0, w1, t0, t1) for each window whose weight
        w0 w1 is non-zero at some of the points z (the bumps and their arguments at all z)."""
        for a, b, gp in self.windows_:
            t0, t1 = (z[:, 0] - a) / self.h_[0], (z[:, 1] - b) / self.h_[1]
            w0, w1 = _bump(t0), _bump(t1)
            on = w0 * w1 > 0.0
            if gp is not None and on.any():
                yield gp, on, w0, w1, t0, t1

    def mean(self, z, gradient=False):
        out = np.zeros(z.shape[0])
        grad = np.zeros_like(z) if gradient else None
        total = np.zeros(z.shape[0])
        for gp, on, w0, w1, t0, t1 in self._windows_at(z):
            w = (w0 * w1)[on]
            total[on] += w
            if gradient:
                m, dm = gp.mean(z[on], gradient=True)
                grad[on, 0] += w * dm[:, 0] + _dbump(t0[on]) / self.h_[0] * w1[on] * m
                grad[on, 1] += w * dm[:, 1] + _dbump(t1[on]) / self.h_[1] * w0[on] * m
            else:
                m = gp.mean(z[on])
            out[on] += w * m
        # where an empty window's weight is missing, the others' weights are renormalised
        scale = np.where(total > 0.0, total, 1.0)
        out = np.where(total > 0.0, out / scale, self.y_mean_)
        if gradient:
            grad /= scale[:, None]
            return out, grad
        return out

    def mean_grid(self, z0, z1):
        out = np.zeros((z1.size, z0.size))
        total = np.zeros_like(out)
        for a, b, gp in self.windows_:
            w0, w1 = _bump((z0 - a) / self.h_[0]), _bump((z1 - b) / self.h_[1])
            i0, i1 = np.nonzero(w0 > 0.0)[0], np.nonzero(w1 > 0.0)[0]
            if gp is None or not i0.size or not i1.size:
                continue
            block = np.outer(w1[i1], w0[i0])
            total[np.ix_(i1, i0)] += block
            out[np.ix_(i1, i0)] += block * gp.mean_grid(z0[i0], z1[i1])
        return np.where(total > 0.0, out / np.where(total > 0.0, total, 1.0), self.y_mean_)

    def std(self, z):
        out = np.zeros(z.shape[0])
        total = np.zeros(z.shape[0])
        for gp, on, w0, w1, _, _ in self._windows_at(z):
            w = (w0 * w1)[on]
            total[on] += w
            out[on] += w * gp.std(z[on])
        return out / np.where(total > 0.0, total, 1.0)


class _LocalSummary:
    """str() of local GPs' kernels for /manifold's attributes: the lattice and the range of the
    length scales and noise levels."""

    def __init__(self, kernels, h):
        self.kernels, self.h = kernels, h

    def __str__(self):
        ls = np.array([k.length_scale for k in self.kernels])
        noise = np.array([k.noise_level for k in self.kernels])
        return (f"local: {len(self.kernels)} windows {self.h[0]:.3g} x {self.h[1]:.3g} apart, RBF length_scale "
                f"[{ls[:, 0].min():.3g}-{ls[:, 0].max():.3g}, {ls[:, 1].min():.3g}-{ls[:, 1].max():.3g}], "
                f"WhiteKernel noise_level {noise.min():.3g}-{noise.max():.3g}")
