"""The model's folds in two parameters: where its S-curves turn, in (frequency, force), and the
cusp where the pair of folds is born (harmonic balance, :mod:`.harmonic_balance`).

At a fixed frequency the S-curve F_f(X_f) of a hardening mode above its cusp rises to a local
maximum (the upper fold, kind +1), falls to a local minimum (the lower fold, kind -1) and rises
again. Both are roots of dF_f/dX_f on either side of the S-curve's steepest descent, X_s, the
minimum of the slope; below the cusp that minimum slope is positive and there is no fold. So:

- the slope s(X) = dF_f/dX_f by central differences of harmonic balance (relative step 1e-4:
  its truncation error ~1e-8 of the slope, Newton's residual far below it);
- X_s by a bounded scalar minimisation of s; the folds by Brent's method on s in [X_lo, X_s]
  and [X_s, X_hi];
- the cusp where min s = 0, by Brent's method in frequency.

The one-harmonic Duffing has all of this in closed form (:func:`duffing_one_harmonic`): with
u = X^2, a = k - m w^2, b = 3 k3 / 4, d = c w, F^2 = u ((a + b u)^2 + d^2) and dF/dX = 0 where
3 b^2 u^2 + 4 a b u + a^2 + d^2 = 0; real roots need a^2 >= 3 d^2, so the cusp is at
m w^2 - sqrt(3) c w - k = 0, w_c = (sqrt(3) c + sqrt(3 c^2 + 4 m k)) / (2 m) ~ w_n (1 + sqrt(3) zeta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from .harmonic_balance import DEFAULT_HARMONICS, HarmonicBalance, Model

SLOPE_STEP = 1e-4      # relative step of the slope's central difference


@dataclass
class FoldCurve:
    """Fold points (frequency_hz, response_amplitude [m], force_amplitude [N], kind +1 / -1) and
    the cusp (frequency [Hz], response amplitude [m], force [N]; NaN where none was met)."""

    frequency_hz: np.ndarray
    response_amplitude: np.ndarray
    force_amplitude: np.ndarray
    kind: np.ndarray
    cusp_frequency_hz: float
    cusp_amplitude: float
    cusp_force: float


class _Slope:
    """F_f(X_f) and its slope at one frequency, by harmonic balance with warm starts."""

    def __init__(self, hb: HarmonicBalance, frequency_hz: float):
        self.hb = hb
        self.omega = 2.0 * math.pi * float(frequency_hz)
        self.guess = None
        self.at = None

    def force(self, amplitude: float) -> float:
        guess = None
        if self.guess is not None and self.at:
            guess = self.guess * (amplitude / self.at)
        x = self.hb.solve_point(amplitude, self.omega, guess)
        self.guess, self.at = x, amplitude
        r = self.hb.residual(x, self.omega)
        return math.hypot(r[1], r[2])

    def slope(self, amplitude: float) -> float:
        h = SLOPE_STEP * amplitude
        return (self.force(amplitude + h) - self.force(amplitude - h)) / (2.0 * h)


def folds_at(model: Model, frequency_hz: float, amplitude_range, harmonics: int = DEFAULT_HARMONICS):
    """The S-curve's folds at ``frequency_hz`` within ``amplitude_range`` [m]: a list of
    (X_f, F_f, kind), empty where the S-curve has no fold there; and (X_s, min slope)."""
    lo, hi = map(float, amplitude_range)
    s = _Slope(HarmonicBalance(model, harmonics), frequency_hz)
    grid = np.geomspace(lo, hi, 24)
    slopes = np.array([s.slope(x) for x in grid])
    j = int(np.argmin(slopes))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
    best = minimize_scalar(s.slope, bounds=(a, b), method="bounded", options={"xatol": 1e-6 * a})
    xs, smin = float(best.x), float(best.fun)
    out = []
    if smin < 0.0:
        if s.slope(lo) > 0.0:
            x = brentq(s.slope, lo, xs, xtol=1e-12 * xs, rtol=1e-12)
            out.append((x, s.force(x), 1))
        if s.slope(hi) > 0.0:
            x = brentq(s.slope, xs, hi, xtol=1e-12 * xs, rtol=1e-12)
            out.append((x, s.force(x), -1))
    return out, (xs, smin)


def cusp(model: Model, frequency_range, amplitude_range, harmonics: int = DEFAULT_HARMONICS):
    """(frequency [Hz], X_f [m], F_f [N]) of the cusp in ``frequency_range``: where the S-curve's
    least slope is zero (the folds' pair is born). NaNs where the least slope keeps one sign."""
    def least(f):
        return folds_at(model, f, amplitude_range, harmonics)[1][1]

    lo, hi = map(float, frequency_range)
    g_lo, g_hi = least(lo), least(hi)
    if g_lo * g_hi > 0.0:
        return math.nan, math.nan, math.nan
    fc = brentq(least, lo, hi, xtol=1e-9 * hi, rtol=1e-12)
    xs, _ = folds_at(model, fc, amplitude_range, harmonics)[1]
    force = _Slope(HarmonicBalance(model, harmonics), fc).force(xs)
    return fc, xs, force


def fold_curve(model: Model, frequencies, amplitude_range, harmonics: int = DEFAULT_HARMONICS) -> FoldCurve:
    """The model's fold curve: the folds at each of ``frequencies`` [Hz] (those with any) and the
    cusp between the frequencies with folds and without."""
    freqs = np.sort(np.asarray(frequencies, dtype=float))
    rows, has = [], []
    for f in freqs:
        pts, _ = folds_at(model, f, amplitude_range, harmonics)
        has.append(bool(pts))
        rows += [(f, x, force, kind) for x, force, kind in pts]
    fc = xc = forcec = math.nan
    change = [i for i in range(len(has) - 1) if has[i] != has[i + 1]]
    if change:
        i = change[0]
        fc, xc, forcec = cusp(model, (freqs[i], freqs[i + 1]), amplitude_range, harmonics)
    arr = np.array(rows, dtype=float).reshape(-1, 4)
    return FoldCurve(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(np.int8), fc, xc, forcec)


def duffing_one_harmonic(m: float, c: float, k: float, k3: float, frequency_hz: float):
    """The one-harmonic Duffing's folds at ``frequency_hz`` in closed form (the module's
    docstring): [(X_f, F_f, kind)], the upper fold (+1) first; [] below the cusp."""
    w = 2.0 * math.pi * frequency_hz
    a, b, d = k - m * w * w, 0.75 * k3, c * w
    disc = 16.0 * a * a * b * b - 12.0 * b * b * (a * a + d * d)
    if disc < 0.0:
        return []
    out = []
    for sign, kind in ((-1.0, 1), (1.0, -1)):
        u = (-4.0 * a * b + sign * math.sqrt(disc)) / (6.0 * b * b)
        if u > 0.0:
            out.append((math.sqrt(u), math.sqrt(u * ((a + b * u) ** 2 + d * d)), kind))
    return sorted(out, key=lambda r: r[0])


def duffing_cusp_hz(m: float, c: float, k: float) -> float:
    """The one-harmonic Duffing's cusp frequency [Hz]: m w^2 - sqrt(3) c w - k = 0."""
    return (math.sqrt(3.0) * c + math.sqrt(3.0 * c * c + 4.0 * m * k)) / (2.0 * m) / (2.0 * math.pi)
