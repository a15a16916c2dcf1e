"""Response manifold over (frequency, X_f) from S-curves, FRCs at constant force, folds.

Not the force magnitude: along the backbone |F| has a valley about 2 zeta f wide, narrower
than any practical S-curve spacing, and a GP over |F| misses it (docs: Response manifold and FRCs). The
fundamental force relative to the response phase is fitted instead, one GP each:
  F_p = (F1s X1s + F1c X1c) / X_f   (in phase, stiffness-like)
  F_q = (F1c X1s - F1s X1c) / X_f   (in quadrature, damping-like)
Both are smooth, nearly polynomial in (f, X_f). The FRC at F0 is the level set
hypot(F_p, F_q) = F0, traced by contourpy on a fine grid and refined by Newton along the
gradient; an orbit is open-loop stable where dF/dX_f > 0 (single-mode orbits lose stability
at the folds, where dF/dX_f = 0), and the fold locus is the contour dF/dX_f = 0.

Swept S-curves are not steady: an amplitude growing at dX/dt needs, beyond the steady force
D(w) X, the force D'(iw) dX/dt (D the dynamic stiffness, ' = d/ds); for one mode that is
2 m w dX/dt in quadrature, which reads the FRC peak low. ``sweep_correction`` removes it to
first order with the manifold's own frequency derivatives (model-free):
  F_p0 = F_p - (dF_q/dw) (dX/dt) / X,   F_q0 = F_q + (dF_p/dw) (dX/dt) / X,
derivatives at fixed X from a first fit to the raw points, then the manifold is refitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .analysis.harmonics import force_components
from .gp import (CONSTANT_BOUNDS, JITTERS, NOISE_BOUNDS, GaussianProcess, Kernel,  # noqa: F401
                 LocalGaussianProcess, ManifoldError, _optimised_kernel, _squared_distances)

GRID_FREQUENCIES = 161      # fine grid for the level sets (mean only; points are then refined)
GRID_AMPLITUDES = 161
HYPERPARAMETER_POINTS = 150  # the kernel is optimised on at most this many points, then fixed
LOCAL_SCURVES = 3.0         # local GPs: windows this many S-curve spacings apart in frequency ...
LOCAL_AMPLITUDE = 0.25      # ... and this fraction of the amplitude range apart
LOCAL_RESTARTS = 1          # ... from the whole surface's kernel and this many random starts
LOCAL_POINTS = 150          # ... each window's kernel optimised on at most this many of its points
EDGE_CELLS = 2              # critical points this close (in slicing-grid cells) to the data's edge are not kept
WIGGLE_SIGMAS = 2.0         # a closed contour is an isola when the surface inside it departs from F0 by
#                             more than this many of the GP's standard deviations there; else a GP wiggle
MAX_POINTS_PER_SCURVE = 60  # swept S-curves (one point per period) are thinned evenly to this
SWEEP_RATE_WINDOW = 21      # points (periods) of the local line fit giving a swept point's dX_f/dt
STD_GRID = 41               # coarser grid for the GP standard deviation stored in /manifold (n^2 a node)
NEWTON_STEPS = 6
DENSE_FACTOR = 16           # the slicing grid's values interpolated from a grid this much finer in frequency


@dataclass
class FRC:
    """One frequency response curve sliced from the manifold at ``force_amplitude`` [N]."""

    force_amplitude: float
    frequency_hz: np.ndarray        # (m,) ordered along the curve
    response_amplitude: np.ndarray  # (m,) X_f [m]
    stable: np.ndarray              # (m,) bool, dF/dX_f > 0
    amplitude_std: np.ndarray       # (m,) [m], sigma_F / |dF/dX_f|, capped (see ResponseManifold.frc)
    force_error: np.ndarray         # (m,) |F(f, X) - F0| / F0 after refinement
    branch: np.ndarray = None       # (m,) int16: the piece each point lies on (0: the main branch)
    branch_closed: np.ndarray = None  # (b,) bool: the piece closes on itself
    wiggles: int = 0                # closed contours dropped as GP wiggles (within WIGGLE_SIGMAS of F0)
    unsure: list = None             # their (f min, f max [Hz], X_f min, max [m]): an isola or a ripple, unsure

    def __post_init__(self):
        if self.branch is None:
            self.branch = np.zeros(self.frequency_hz.size, dtype=np.int16)
        if self.branch_closed is None:
            self.branch_closed = np.zeros(int(self.branch.max()) + 1 if self.branch.size else 1, dtype=bool)

    @property
    def branches(self) -> int:
        return int(self.branch_closed.size)

    @property
    def isolas(self) -> int:
        """Closed pieces apart from the main branch."""
        return int(self.branch_closed[1:].sum())

    def piece(self, b: int) -> slice:
        """The points of piece ``b`` (contiguous)."""
        idx = np.nonzero(self.branch == b)[0]
        return slice(int(idx[0]), int(idx[-1]) + 1) if idx.size else slice(0, 0)

    def branch_peaks(self):
        """(amplitude [m], frequency [Hz]) of each piece's largest X_f, (b,) each."""
        amp, freq = np.full(self.branches, np.nan), np.full(self.branches, np.nan)
        for b in range(self.branches):
            sl = self.piece(b)
            if sl.stop > sl.start:
                k = sl.start + int(np.argmax(self.response_amplitude[sl]))
                amp[b], freq[b] = self.response_amplitude[k], self.frequency_hz[k]
        return amp, freq

    def spans(self):
        """Per piece: (frequency min, max [Hz], amplitude min, max [m], closed)."""
        out = []
        for b in range(self.branches):
            sl = self.piece(b)
            f, x = self.frequency_hz[sl], self.response_amplitude[sl]
            out.append((float(f.min()), float(f.max()), float(x.min()), float(x.max()), bool(self.branch_closed[b])))
        return out

    def folds(self):
        """(frequency_hz, response_amplitude) where the stability label changes along a piece."""
        change = np.nonzero((self.stable[1:] != self.stable[:-1]) & (self.branch[1:] == self.branch[:-1]))[0]
        f = 0.5 * (self.frequency_hz[change] + self.frequency_hz[change + 1])
        x = 0.5 * (self.response_amplitude[change] + self.response_amplitude[change + 1])
        return f, x


@dataclass
class ManifoldGrid:
    frequency_hz: np.ndarray        # (nf,)
    response_amplitude: np.ndarray  # (nx,)
    force_amplitude: np.ndarray     # (nx, nf), NaN outside the measured envelope
    force_std: np.ndarray           # (nx, nf)


def amplitude_rate(scurve) -> np.ndarray:
    """dX_f/dt at each point of a swept S-curve [m/s] (zeros for the other strategies, whose
    points are steady): slope of a least-squares line through SWEEP_RATE_WINDOW neighbouring
    points (Savitzky-Golay, first derivative; swept points are one period apart)."""
    n = scurve.points
    if scurve.strategy != "swept" or n < 3:
        return np.zeros(n)
    from scipy.signal import savgol_filter

    window = min(SWEEP_RATE_WINDOW, n if n % 2 else n - 1)
    spacing = float(np.median(np.diff(scurve.time)))
    return savgol_filter(scurve.response_amplitude, window, 1, deriv=1, delta=spacing, mode="interp")


def training_data(scurves, max_points_per_scurve: int = MAX_POINTS_PER_SCURVE, with_rate: bool = False):
    """(frequency [Hz], X_f [m], F_p [N], F_q [N]) of the S-curves' points, and dX_f/dt [m/s]
    (see amplitude_rate) as a fifth array if ``with_rate``.

    An S-curve with more points (swept CBC records one per period, ~1000) is thinned to
    ``max_points_per_scurve`` evenly spaced ones, its first and last kept: the GP's cost is
    cubic in the points, and adjacent swept points are a period apart, nearly duplicates.
    """
    fs, xs, fp, fq, rate = [], [], [], [], []
    for s in scurves:
        if not s.points:
            continue
        p, q = force_components(s.response_harmonics, s.force_harmonics)
        pick = np.arange(s.points)
        if s.points > max_points_per_scurve:
            pick = np.unique(np.linspace(0, s.points - 1, max_points_per_scurve).round().astype(int))
        fs.append(np.full(pick.size, s.frequency_hz))
        xs.append(s.response_amplitude[pick])
        fp.append(p[pick])
        fq.append(q[pick])
        if with_rate:
            rate.append(amplitude_rate(s)[pick])
    if not fs:
        raise ManifoldError("no S-curve points to fit a manifold to")
    return tuple(np.concatenate(a) for a in (fs, xs, fp, fq) + ((rate,) if with_rate else ()))


# bounds of the kernel's hyperparameters, as scikit-learn's ConstantKernel * RBF + WhiteKernel had them
def sweep_corrected(manifold, frequency_hz, response_amplitude, in_phase, quadrature, rate):
    """F_p, F_q [N] of points recorded while X_f grew at ``rate`` [m/s], less the force the
    growth itself needs, to first order (module docstring); derivatives of ``manifold``."""
    f0, f1 = manifold.frequency_range_
    h = 1e-3 * (f1 - f0)
    p_up, q_up = manifold.predict(frequency_hz + h, response_amplitude)
    p_dn, q_dn = manifold.predict(frequency_hz - h, response_amplitude)
    dw = 2.0 * 2.0 * math.pi * h
    ratio = rate / response_amplitude
    return in_phase - (q_up - q_dn) / dw * ratio, quadrature + (p_up - p_dn) / dw * ratio


class ResponseManifold:
    """GP response manifold (scikit-learn's conventions: __init__ stores, fit computes, ``_`` =
    fitted; the GP itself is :class:`GaussianProcess`, for its one kernel).

    Parameters
    ----------
    length_scale : initial length scales of the anisotropic RBF in scaled inputs
        (frequency and X_f each mapped to [0, 1]).
    noise_level : initial white-noise variance in normalised target units.
    n_restarts_optimizer : restarts of the hyperparameter optimiser.
    random_state : seed of the restarts.
    local : local GPs (:class:`cbc_cli.gp.LocalGaussianProcess`) on windows LOCAL_SCURVES S-curve
        spacings and LOCAL_AMPLITUDE of the amplitude range apart, instead of one stationary GP:
        for a surface with sharp features beside flat ones (modal interactions, isolas).
    """

    def __init__(self, length_scale=(0.5, 0.5), noise_level=1e-6, n_restarts_optimizer=1, random_state=0,
                 local=False):
        self.length_scale = length_scale
        self.noise_level = noise_level
        self.n_restarts_optimizer = n_restarts_optimizer
        self.random_state = random_state
        self.local = local

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, frequency_hz, response_amplitude, in_phase, quadrature, start=None):
        """Fit F_p and F_q [N] over (frequency [Hz], X_f [m]); ``start``: a manifold fitted to
        nearly the same data (the sweep correction's first fit), whose kernels start the
        hyperparameters' optimisation."""
        f = np.asarray(frequency_hz, dtype=float)
        x = np.asarray(response_amplitude, dtype=float)
        freqs = np.unique(f)
        if freqs.size < 2:
            raise ManifoldError(f"a manifold needs S-curves at 2 or more frequencies, got {freqs.size}")
        if f.size < 10:
            raise ManifoldError(f"a manifold needs at least 10 points, got {f.size}")
        self.frequency_range_ = (float(f.min()), float(f.max()))
        self.amplitude_range_ = (float(x.min()), float(x.max()))
        # the measured envelope: X_f range of each S-curve, interpolated between frequencies
        lo = np.array([x[f == g].min() for g in freqs])
        hi = np.array([x[f == g].max() for g in freqs])
        self.envelope_ = (freqs, lo, hi)
        z = self._scale(f, x)
        self._fine_cache = None  # derived grids belong to one fit
        self._grid_cache = None
        self._dense_cache = (None,)
        self._n_freqs = freqs.size
        starts = ((start.gp_in_phase_.kernel_, start.gp_quadrature_.kernel_) if start is not None and not self.local
                  else (None, None))
        self.gp_in_phase_ = self._fit_one(z, np.asarray(in_phase, dtype=float), starts[0])
        self.gp_quadrature_ = self._fit_one(z, np.asarray(quadrature, dtype=float), starts[1])
        self._gps = (self.gp_in_phase_, self.gp_quadrature_)
        self.n_points_ = f.size
        self.sweep_corrected_ = False  # fit_scurves sets these after a sweep correction
        self.as_recorded_ = None
        return self

    def _fit_one(self, z, y, start=None):
        """Optimise the kernel on an even subsample, then condition on every point with it fixed.

        The likelihood's cost is cubic in the points; 150 evenly spread points pin the four
        hyperparameters as well as 300 or 1000 do (the 1 N FRC's peak identical to 0.001 % on
        12, 16 and 21 stepped and swept S-curves), and the final fit uses all the data.
        """
        pick = np.arange(z.shape[0])
        if z.shape[0] > HYPERPARAMETER_POINTS:
            pick = np.linspace(0, z.shape[0] - 1, HYPERPARAMETER_POINTS).round().astype(int)
        if self.local:
            # each window's kernel starts from the whole surface's (one optimisation with restarts)
            overall = _optimised_kernel(np.log([1.0, *self.length_scale, self.noise_level]), z[pick], y[pick],
                                        self.n_restarts_optimizer, self.random_state)
            cell = 1.0 / max(self._n_freqs - 1, 1)       # the S-curves' spacing, scaled
            spacing = (min(0.5, LOCAL_SCURVES * cell), LOCAL_AMPLITUDE)
            # no length scale shorter than the S-curves' spacing in frequency and twice the points'
            # median step along X_f: a local GP would wiggle between the data
            order = np.lexsort((z[:, 1], z[:, 0]))
            steps = np.diff(z[order, 1])[np.diff(z[order, 0]) == 0.0]
            shortest = (cell, 2.0 * float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.01)
            start_theta = np.maximum(overall.theta, np.log([CONSTANT_BOUNDS[0], *shortest, NOISE_BOUNDS[0]]))
            return LocalGaussianProcess(spacing, LOCAL_RESTARTS, self.random_state, LOCAL_POINTS,
                                        shortest).fit(z, y, start_theta)
        if start is not None:   # warm start: the optimiser from a fitted kernel, no restarts
            initial, restarts = start.theta, 0
        else:
            initial = np.log([1.0, *self.length_scale, self.noise_level])
            restarts = self.n_restarts_optimizer
        kernel = _optimised_kernel(initial, z[pick], y[pick], restarts, self.random_state)
        return GaussianProcess(kernel).fit(z, y)

    def _scale(self, f, x):
        f0, f1 = self.frequency_range_
        x0, x1 = self.amplitude_range_
        return np.column_stack([(np.ravel(f) - f0) / (f1 - f0), (np.ravel(x) - x0) / (x1 - x0)])

    # -- prediction ------------------------------------------------------------------------
    def predict(self, frequency_hz, response_amplitude, return_std=False):
        """F_p, F_q [N] at (frequency [Hz], X_f [m]) (same shapes), and their std if asked."""
        f = np.asarray(frequency_hz, dtype=float)
        x = np.asarray(response_amplitude, dtype=float)
        shape = np.broadcast(f, x).shape
        z = self._scale(np.broadcast_to(f, shape), np.broadcast_to(x, shape))
        means = tuple(gp.mean(z).reshape(shape) for gp in self._gps)
        if return_std:
            return means + tuple(gp.std(z).reshape(shape) for gp in self._gps)
        return means

    def predict_grid(self, frequency_hz, response_amplitude):
        """F_p, F_q [N] on the tensor grid of the axes frequency_hz (nf,) x response_amplitude
        (nx,): (nx, nf) arrays, by one matrix product each (:meth:`GaussianProcess.mean_grid`)."""
        f0, f1 = self.frequency_range_
        x0, x1 = self.amplitude_range_
        z0 = (np.asarray(frequency_hz, dtype=float) - f0) / (f1 - f0)
        z1 = (np.asarray(response_amplitude, dtype=float) - x0) / (x1 - x0)
        return tuple(gp.mean_grid(z0, z1) for gp in self._gps)

    def force(self, frequency_hz, response_amplitude, return_std=False):
        """F = hypot(F_p, F_q) [N], and its std by linearisation if asked."""
        if return_std:
            p, q, sp, sq = self.predict(frequency_hz, response_amplitude, return_std=True)
            F = np.hypot(p, q)
            return F, np.sqrt((p * sp) ** 2 + (q * sq) ** 2) / np.maximum(F, 1e-300)
        return np.hypot(*self.predict(frequency_hz, response_amplitude))

    def phase_lag_deg(self, frequency_hz, response_amplitude):
        """Phase lag of the response behind the force [deg]."""
        p, q = self.predict(frequency_hz, response_amplitude)
        return np.degrees(np.arctan2(q, p))

    def inside(self, frequency_hz, response_amplitude):
        """True inside the measured envelope (no extrapolation beyond the S-curves)."""
        freqs, lo, hi = self.envelope_
        f = np.asarray(frequency_hz, dtype=float)
        x = np.asarray(response_amplitude, dtype=float)
        return ((f >= freqs[0]) & (f <= freqs[-1]) & (x >= np.interp(f, freqs, lo) * (1 - 1e-9))
                & (x <= np.interp(f, freqs, hi) * (1 + 1e-9)))

    def _grid_axes(self, nf, nx):
        f0, f1 = self.frequency_range_
        x0, x1 = self.amplitude_range_
        return np.linspace(f0, f1, nf), np.linspace(x0, x1, nx)

    def grid(self, nf=STD_GRID, nx=STD_GRID) -> ManifoldGrid:
        """F and its std on a regular grid, NaN outside the envelope ((nx, nf) arrays).

        The default grid is computed once per fit (the posterior std is the costly part) and
        serves /manifold, the plots and every force level's band.
        """
        if (nf, nx) == (STD_GRID, STD_GRID) and getattr(self, "_grid_cache", None) is not None:
            return self._grid_cache
        fg, xg = self._grid_axes(nf, nx)
        F, G = np.meshgrid(fg, xg)
        inside = self.inside(F, G)
        force = np.full(F.shape, np.nan)
        std = np.full(F.shape, np.nan)
        force[inside], std[inside] = self.force(F[inside], G[inside], return_std=True)   # std: where drawn
        grid = ManifoldGrid(fg, xg, force, std)
        if (nf, nx) == (STD_GRID, STD_GRID):
            self._grid_cache = grid
        return grid

    def _fine(self):
        if getattr(self, "_fine_cache", None) is None:
            fg, xg = self._grid_axes(GRID_FREQUENCIES, GRID_AMPLITUDES)
            F, G = np.meshgrid(fg, xg)
            force = np.hypot(*self.predict_grid(fg, xg))
            # dF/dX by central differences along the amplitude axis
            dfdx = np.gradient(force, xg, axis=0)
            mask = ~self.inside(F, G)
            self._fine_cache = (fg, xg, force, dfdx, mask)
        return self._fine_cache

    def _gradient(self, f, x):
        """(F, dF/df, dF/dX) at points: the GP means' own derivatives (the same exponentials as
        their values), through F = hypot(F_p, F_q)."""
        f0, f1 = self.frequency_range_
        x0, x1 = self.amplitude_range_
        z = self._scale(f, x)
        (p, dp), (q, dq) = (gp.mean(z, gradient=True) for gp in self._gps)
        F = np.hypot(p, q)
        inv = 1.0 / np.maximum(F, 1e-300)
        dz = (p[:, None] * dp + q[:, None] * dq) * inv[:, None]
        return F, dz[:, 0] / (f1 - f0), dz[:, 1] / (x1 - x0)

    # -- slicing ---------------------------------------------------------------------------
    def _valley_grid(self, force_amplitude: float):
        """A curvilinear grid whose frequency nodes crowd around the backbone of each X_f row.

        Near the FRC's peak the region F < F0 narrows to zero width along the backbone
        (F_p = 0): a uniform grid cuts that tip off. Each row of constant X_f gets nodes with
        density 1 + 30 exp(-((f - f_b)/w)^2) about the row's backbone frequency f_b, with
        w = F0 / |dF_p/df| the width of the valley at this force level.
        """
        fg, xg = self._grid_axes(GRID_FREQUENCIES, GRID_AMPLITUDES)
        F, G = np.meshgrid(fg, xg)
        fp, _ = self.predict_grid(fg, xg)
        dense = np.linspace(fg[0], fg[-1], 8 * fg.size)
        rows = np.empty_like(F)
        for j in range(xg.size):
            row = fp[j]
            cross = np.nonzero(np.sign(row[1:]) != np.sign(row[:-1]))[0]
            if cross.size == 0:
                rows[j] = fg
                continue
            c = cross[0]
            fb = fg[c] + (fg[c + 1] - fg[c]) * row[c] / (row[c] - row[c + 1])
            slope = abs(row[c + 1] - row[c]) / (fg[c + 1] - fg[c])
            width = max(force_amplitude / max(slope, 1e-300), 0.5 * (fg[1] - fg[0]))
            density = 1.0 + 30.0 * np.exp(-(((dense - fb) / width) ** 2))
            cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(dense))])
            rows[j] = np.interp(np.linspace(0.0, cdf[-1], fg.size), cdf, dense)
        return rows, G

    def _force_on_rows(self, fgrid, xrow):
        """F on a grid whose row j (constant X_f = xrow[j]) has its own frequency nodes fgrid[j]:
        F_p and F_q on a regular grid DENSE_FACTOR times finer in frequency (one matrix product
        each), then interpolated along each row (the nodes are then refined by Newton on the
        exact mean)."""
        f0, f1 = self.frequency_range_
        dense = np.linspace(f0, f1, DENSE_FACTOR * GRID_FREQUENCIES)
        key = xrow.tobytes()
        if getattr(self, "_dense_cache", (None,))[0] != key:   # the same rows at every force level
            self._dense_cache = (key, self.predict_grid(dense, xrow))
        p, q = self._dense_cache[1]
        out = np.empty_like(fgrid)
        for j in range(fgrid.shape[0]):
            out[j] = np.hypot(np.interp(fgrid[j], dense, p[j]), np.interp(fgrid[j], dense, q[j]))
        return out

    def frc(self, force_amplitude: float) -> FRC:
        """The FRC at F0 [N]: level set of F, ordered along the curve, refined, labelled."""
        import contourpy

        fgrid, xgrid = self._valley_grid(float(force_amplitude))
        force = self._force_on_rows(fgrid, xgrid[:, 0])
        mask = ~self.inside(fgrid, xgrid)
        z = np.ma.masked_array(force, mask=mask)
        lines = contourpy.contour_generator(fgrid, xgrid, z, line_type="Separate").lines(float(force_amplitude))
        fg, xg = self._grid_axes(GRID_FREQUENCIES, GRID_AMPLITUDES)
        cell = np.array([fg[1] - fg[0], xg[1] - xg[0]])
        lines = [np.asarray(ln) for ln in lines if len(ln) >= 2]
        kept = [ln for ln in lines if not _is_closed(ln) or self._significant(ln, fgrid, xgrid, force, mask,
                                                                            float(force_amplitude))]
        wiggles = len(lines) - len(kept)
        # where the topology is unsure: the dropped contours' boxes (frequency, X_f spans)
        unsure = [(float(ln[:, 0].min()), float(ln[:, 0].max()), float(ln[:, 1].min()), float(ln[:, 1].max()))
                  for ln in lines if not any(ln is k for k in kept)]
        if not kept:
            raise ManifoldError(f"--force {force_amplitude:g} N: no FRC at this level inside the measured "
                                f"S-curves (their forces span {np.nanmin(force):.3g} to {np.nanmax(force):.3g} N)")
        pieces = _order_pieces(kept)
        f = np.concatenate([p[:, 0] for p in pieces])
        x = np.concatenate([p[:, 1] for p in pieces])
        branch = np.concatenate([np.full(len(p), b, dtype=np.int16) for b, p in enumerate(pieces)])
        closed = np.array([_is_closed(p) for p in pieces], dtype=bool)
        # Newton along the scaled gradient: move each point onto F = F0
        f0, f1 = self.frequency_range_
        x0, x1 = self.amplitude_range_
        sf, sx = f1 - f0, x1 - x0
        for _ in range(NEWTON_STEPS):
            val, gf, gx = self._gradient(f, x)
            gfs, gxs = gf * sf, gx * sx
            norm2 = gfs**2 + gxs**2
            step = (val - force_amplitude) / np.maximum(norm2, 1e-300)
            f = np.clip(f - step * gfs * sf, f0, f1)
            x = np.clip(x - step * gxs * sx, x0, x1)
        val, gf, gx = self._gradient(f, x)
        _, std = self.force(f, x, return_std=True)
        stable = np.empty(f.size, dtype=bool)
        for b in range(len(pieces)):
            sel = branch == b
            stable[sel] = _debounce(gx[sel] > 0, f[sel], x[sel], cell)
        # amplitude uncertainty sigma_F / |dF/dX|, capped at 10 % of X where dF/dX -> 0 (folds)
        amplitude_std = np.minimum(std / np.maximum(np.abs(gx), 1e-300), 0.1 * x)
        return FRC(float(force_amplitude), f, x, stable, amplitude_std, np.abs(val / force_amplitude - 1),
                   branch=branch, branch_closed=closed, wiggles=wiggles, unsure=unsure)

    def _significant(self, line, fgrid, xgrid, force, mask, level: float) -> bool:
        """Whether a closed contour at ``level`` encloses a real feature: the surface inside it
        (the slicing grid's nodes within it, or its centroid) departs from the level by more
        than WIGGLE_SIGMAS of the GP's standard deviation there. A GP wiggle -- a ripple of the
        mean between S-curves -- stays within its own uncertainty."""
        from matplotlib.path import Path as _Path

        inside = _Path(line).contains_points(np.column_stack([fgrid.ravel(), xgrid.ravel()]))
        inside &= ~np.asarray(mask).ravel()
        if inside.any():
            values = force.ravel()[inside]
            k = int(np.argmax(np.abs(values - level)))
            fe, xe = fgrid.ravel()[inside][k], xgrid.ravel()[inside][k]
        else:
            fe, xe = line[:, 0].mean(), line[:, 1].mean()
        value, std = self.force(np.atleast_1d(fe), np.atleast_1d(xe), return_std=True)
        return bool(abs(float(value[0]) - level) > WIGGLE_SIGMAS * float(std[0]))

    def band(self, force_amplitude: float, sigmas: float = 2.0):
        """Contours of F -+ sigmas*std = F0: the (lower, upper) curves of the uncertainty band."""
        import contourpy

        g = self.grid()
        z_mask = np.isnan(g.force_amplitude)
        out = []
        for sign in (-1.0, 1.0):
            z = np.ma.masked_array(np.nan_to_num(g.force_amplitude + sign * sigmas * g.force_std), mask=z_mask)
            lines = contourpy.contour_generator(g.frequency_hz, g.response_amplitude, z,
                                                line_type="Separate").lines(float(force_amplitude))
            out.append([ln for ln in lines if len(ln) >= 2])
        return out

    def critical_points(self):
        """The fitted surface's critical points (analysis.critical): minima (an isola is born),
        saddles (branches join), maxima (an isola vanishes), inside the measured envelope."""
        from .analysis.critical import critical_points

        fg, xg, force, _, mask = self._fine()
        cell = np.array([fg[1] - fg[0], xg[1] - xg[0]])

        freqs = self.envelope_[0]

        def well_inside(f, x):
            """Between the second and the second-to-last S-curve in frequency, and inside the
            envelope by EDGE_CELLS grid cells every way: at the data's edge the GP's mean bends
            back to its prior, and its slopes vanish there without a feature."""
            between = (f >= freqs[min(1, len(freqs) - 1)]) & (f <= freqs[max(len(freqs) - 2, 0)])
            return between & np.all([self.inside(f + a * EDGE_CELLS * cell[0], x + b * EDGE_CELLS * cell[1])
                                     for a in (-1, 0, 1) for b in (-1, 0, 1)], axis=0)

        cp = critical_points(fg, xg, np.where(mask, np.nan, force), self._gradient, inside=well_inside)
        return _without_ripples(cp, self.force(cp.frequency_hz, cp.response_amplitude, return_std=True)[1], cell)

    def fold_locus(self):
        """The saddle-node locus dF/dX_f = 0: (frequency [Hz], X_f [m], F [N]) along it."""
        import contourpy

        fg, xg, force, dfdx, mask = self._fine()
        z = np.ma.masked_array(dfdx, mask=mask)
        lines = contourpy.contour_generator(fg, xg, z, line_type="Separate").lines(0.0)
        lines = [ln for ln in lines if len(ln) >= 2]
        if not lines:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        pts = np.concatenate(sorted(lines, key=len, reverse=True)[:2])
        order = np.argsort(pts[:, 0])
        pts = pts[order]
        return pts[:, 0], pts[:, 1], self.force(pts[:, 0], pts[:, 1])

    def fold_kinds(self, frequency_hz, response_amplitude, relative_step: float = 0.02):
        """+1 where the surface's F along X_f has a local maximum at the points (the upper fold),
        -1 a local minimum: the sign of the second difference across +-``relative_step`` X_f."""
        f = np.asarray(frequency_hz, dtype=float)
        x = np.asarray(response_amplitude, dtype=float)
        h = relative_step * x
        curvature = self.force(f, x + h) + self.force(f, x - h) - 2.0 * self.force(f, x)
        return np.where(curvature < 0.0, 1, -1).astype(np.int8)


def _without_ripples(cp, std, cell):
    """``cp`` less each saddle and extremum (the nearest pair first) whose forces differ by less than
    WIGGLE_SIGMAS of their combined standard deviation: a ripple of the GP's mean makes them in
    pairs, and the force range of an isola between them would be within the surface's own
    uncertainty."""
    keep = np.ones(len(cp), dtype=bool)
    pairs = sorted((np.hypot(*((np.array([cp.frequency_hz[i] - cp.frequency_hz[j],
                                          cp.response_amplitude[i] - cp.response_amplitude[j]])) / cell)), i, j)
                   for i in range(len(cp)) for j in range(i + 1, len(cp)) if (cp.kind[i] == 0) != (cp.kind[j] == 0))
    for _, i, j in pairs:
        apart = abs(cp.force_amplitude[i] - cp.force_amplitude[j])
        if keep[i] and keep[j] and apart < WIGGLE_SIGMAS * np.hypot(std[i], std[j]):
            keep[[i, j]] = False
    return type(cp)(cp.frequency_hz[keep], cp.response_amplitude[keep], cp.force_amplitude[keep], cp.kind[keep])


def _debounce(stable, f, x, cell):
    """Drop stability flips confined to one grid cell: near a fold dF/dX is ~0 and its sign
    there is the GP's noise, so a run of labels spanning less than a cell both ways takes the
    label of the run before it. Genuine branches span many cells."""
    stable = np.asarray(stable, dtype=bool).copy()
    changed = True
    while changed:
        changed = False
        edges = np.nonzero(stable[1:] != stable[:-1])[0] + 1
        bounds = np.concatenate([[0], edges, [stable.size]])
        for a, b in zip(bounds[1:-2], bounds[2:-1]):  # inner runs only
            if np.ptp(f[a:b]) < cell[0] and np.ptp(x[a:b]) < cell[1]:
                stable[a:b] = stable[a - 1]
                changed = True
                break
    return stable


def _is_closed(line) -> bool:
    return len(line) > 3 and bool(np.allclose(line[0], line[-1]))


def _order_pieces(lines) -> list:
    """The level set's pieces, never joined: the main branch first (the open piece spanning the
    widest band of frequency, from the span's ends or the FRC's low-amplitude tails; a fragment
    of a tail where the level set re-enters the measured S-curves is not it), then the others by
    their lowest frequency. An open piece runs from its lower-frequency end; a closed one starts
    at its lowest frequency and goes round with X_f rising first (its last point is its first)."""
    pieces = []
    for ln in lines:
        p = np.asarray(ln, dtype=float)
        if _is_closed(p):
            ring = p[:-1]
            k = int(np.argmin(ring[:, 0]))
            ring = np.roll(ring, -k, axis=0)
            if len(ring) > 2 and ring[1, 1] < ring[-1, 1]:
                ring = np.concatenate([ring[:1], ring[1:][::-1]])
            p = np.concatenate([ring, ring[:1]])
        elif p[-1, 0] < p[0, 0]:
            p = p[::-1]
        pieces.append(p)
    main = min(range(len(pieces)), key=lambda j: (_is_closed(pieces[j]), -np.ptp(pieces[j][:, 0]),
                                                  pieces[j][:, 1].min()))
    rest = sorted((p for j, p in enumerate(pieces) if j != main), key=lambda p: p[:, 0].min())
    return [pieces[main]] + rest


def fit_scurves(scurves, sweep_correction: bool = True, **kwargs) -> ResponseManifold:
    """Fit a :class:`ResponseManifold` to S-curves (any iterable of SCurve). Points of swept
    S-curves are first freed of the sweep's own force (``sweep_corrected``) unless
    ``sweep_correction`` is False; ``sweep_corrected_`` on the result says whether it was done,
    and ``as_recorded_`` then holds the first fit, to the points as recorded."""
    f, x, p, q, rate = training_data(list(scurves), with_rate=True)
    man = ResponseManifold(**kwargs).fit(f, x, p, q)
    if sweep_correction and np.any(rate != 0.0):
        p, q = sweep_corrected(man, f, x, p, q, rate)
        raw, man = man, ResponseManifold(**kwargs).fit(f, x, p, q, start=man)
        man.sweep_corrected_ = True
        man.as_recorded_ = raw
    return man


@dataclass
class ManifoldReport:
    """What ``cbc manifold`` computed: the fitted manifold, FRCs, folds, optional model FRCs."""

    manifold: ResponseManifold
    frcs: list
    fold_locus: tuple
    reference: dict          # force level -> harmonic-balance ReferenceCurve (with --reference)
    fit_time_s: float
    slice_time_s: float
    critical_points: object = None   # analysis.critical.CriticalPoints of the fitted surface

    def __post_init__(self):
        if self.critical_points is None:
            self.critical_points = self.manifold.critical_points()


def run_manifold(results, force_levels, reference: bool = False, strategy=None,
                 sweep_correction: bool = True, local: bool = False) -> ManifoldReport:
    """Fit the manifold to a results file's S-curves and slice FRCs at ``force_levels`` [N].

    A file holding several strategies (``cbc compare``) needs ``strategy``: S-curves of
    different strategies are different measurements of the manifold and are not mixed.
    Swept S-curves are corrected for the sweep's own force unless ``sweep_correction`` is False;
    ``local``: local GPs (ResponseManifold's ``local``).
    """
    import time

    curves = [s for s in results.scurves.values() if s.points and s.strategy != "harmonic_balance"]
    if not curves:
        curves = [s for s in results.scurves.values() if s.points]
    kinds = sorted({s.strategy for s in curves})
    if strategy is not None:
        curves = [s for s in curves if s.strategy == strategy]
        if not curves:
            raise ManifoldError(f"--strategy {strategy}: no S-curves of it in the file (it holds {', '.join(kinds)})")
    elif len(kinds) > 1:
        raise ManifoldError(f"the file holds S-curves of several strategies ({', '.join(kinds)}); "
                            "choose one with --strategy")
    start = time.perf_counter()
    man = fit_scurves(curves, sweep_correction=sweep_correction, local=local)
    fit_time = time.perf_counter() - start
    start = time.perf_counter()
    frcs = [man.frc(level) for level in force_levels]
    locus = man.fold_locus()
    slice_time = time.perf_counter() - start
    refs = {}
    if reference:
        cfg = results.model_config()
        if cfg is None:
            raise ManifoldError("--reference: the results file holds no simulation config (imported data has no model)")
        from .reference.harmonic_balance import Model, frc as model_frc

        model = Model.from_config(cfg)
        span = man.frequency_range_
        for level in force_levels:
            refs[level] = model_frc(model, level, span, harmonics=max(7, cfg.experiment.harmonics))
    return ManifoldReport(man, frcs, locus, refs, fit_time, slice_time)


def write_manifold(path, report: ManifoldReport) -> None:
    """`/frc/<j>/`, /manifold/ and /manifold/fold_curve/ into the results file (atomic)."""
    from .store import replace_groups

    man = report.manifold
    g = man.grid()
    groups = {
        "manifold": {
            "attrs": {"in_phase_kernel": str(man.gp_in_phase_.kernel_),
                      "quadrature_kernel": str(man.gp_quadrature_.kernel_), "points": man.n_points_,
                      "sweep_corrected": bool(man.sweep_corrected_)},
            "datasets": {"frequency_hz": g.frequency_hz, "response_amplitude": g.response_amplitude,
                         "force_amplitude": g.force_amplitude, "force_std": g.force_std},
        },
    }
    locus = dict(zip(("frequency_hz", "response_amplitude", "force_amplitude"), report.fold_locus))
    locus["kind"] = man.fold_kinds(locus["frequency_hz"], locus["response_amplitude"])
    groups["manifold/fold_curve"] = {"datasets": locus}    # the surface's folds
    groups["manifold/critical_points"] = {"datasets": report.critical_points.as_datasets()}
    for j, c in enumerate(report.frcs):
        ff, fx = c.folds()
        peak_x, peak_f = c.branch_peaks()
        groups[f"frc/{j}"] = {
            "attrs": {"force_amplitude": c.force_amplitude, "fold_frequency_hz": ff, "fold_response_amplitude": fx,
                      "branch_closed": c.branch_closed, "isolas": c.isolas, "branch_peak_amplitude": peak_x,
                      "branch_peak_frequency_hz": peak_f, "wiggles": c.wiggles},
            "datasets": {"frequency_hz": c.frequency_hz, "response_amplitude": c.response_amplitude,
                         "stable": c.stable, "amplitude_std": c.amplitude_std, "branch": c.branch},
        }
    replace_groups(path, groups)
