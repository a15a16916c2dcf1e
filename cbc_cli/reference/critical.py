"""The model's critical points: where the response surface F_f(f, X_f) of harmonic balance has
both slopes zero (an isola born at a minimum, branches joining at a saddle, an isola vanishing at
a maximum).

Found along the S-curves' folds rather than from the gradient's contours on a grid: near an
interaction the valley of F_f along X_f is a few grid cells wide, and a surface interpolated
through the grid moves it (a spline through the two-mode structure's grid missed the saddle).

1. On each S-curve of the model's grid, every interior local minimum (and maximum) of F_f along
   X_f is refined by Brent's method on harmonic balance itself: F_min(f), the valley's floor
   (F_max(f), the ridge's top), exact to the solver's tolerance.
2. The floors (tops) of neighbouring S-curves are chained by amplitude (within CHAIN_CELLS cells).
3. Where a chain's force has a local extremum in frequency, it is refined by Brent's method in f,
   each evaluation a refined floor: a minimum of a floor is the surface's minimum (+1), a maximum
   of a floor a saddle (0); a maximum of a top is the surface's maximum (-1), a minimum of a top
   a saddle. An extremum at a chain's end (the grid's edge) is not one.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar

from ..analysis.critical import MAXIMUM, MINIMUM, SADDLE, CriticalPoints
from .harmonic_balance import DEFAULT_HARMONICS, HarmonicBalance, HarmonicBalanceError, Model

CHAIN_CELLS = 4       # the floors of neighbouring S-curves within this many amplitude cells are one valley
XTOL = 1e-10          # Brent's relative tolerance on X_f and f


class _Surface:
    """F_f(f, X_f) by harmonic balance, warm-started from the nearest solution seen."""

    def __init__(self, model, harmonics, guesses):
        self.hb = HarmonicBalance(model, harmonics)
        self.guesses = guesses          # callable (f, x) -> coefficients to start from

    def force(self, f, x, guess=None):
        omega = 2.0 * math.pi * f
        X = self.hb.solve_point(x, omega, self.guesses(f, x) if guess is None else guess)
        r = self.hb.residual(X, omega)
        return math.hypot(r[1], r[2]), X


def _extremum_along_x(surface, f, a0, a1, sign, guess):
    """(X_f, F_f) of the local minimum (sign +1) or maximum (-1) of F_f along X_f in [a0, a1]."""
    state = {"guess": guess}

    def fun(x):
        F, X = surface.force(f, x, state["guess"])
        state["guess"] = X
        return sign * F

    res = minimize_scalar(fun, bounds=(a0, a1), method="bounded", options={"xatol": XTOL * a1})
    return float(res.x), float(sign * res.fun)


def _chains(freqs, amps, F, sign):
    """Chains of (i, j): the grid's interior local minima (sign +1) or maxima (-1) along X_f on
    each S-curve, linked across neighbouring S-curves by amplitude."""
    chains, open_ = [], []
    for i in range(len(freqs)):
        s = sign * F[i]
        js = [j for j in range(1, len(amps) - 1)
              if np.isfinite(s[j - 1:j + 2]).all() and s[j] < s[j - 1] and s[j] <= s[j + 1]]
        now = []
        for j in js:
            best = min(open_, key=lambda c: abs(c[-1][1] - j), default=None)
            if best is not None and best[-1][0] == i - 1 and abs(best[-1][1] - j) <= CHAIN_CELLS:
                best.append((i, j))
                open_.remove(best)
                now.append(best)
            else:
                chain = [(i, j)]
                chains.append(chain)
                now.append(chain)
        open_ = now
    return chains


def _grid_surface(model, freqs, amps, X, harmonics):
    """F_f by harmonic balance, warm-started from the grid's solution nearest the point."""
    def nearest(f, x):
        i = int(np.clip(np.searchsorted(freqs, f), 0, len(freqs) - 1))
        j = int(np.clip(np.searchsorted(amps, x), 0, len(amps) - 1))
        return X[i, j] if np.isfinite(X[i, j]).all() else None

    return _Surface(model, harmonics, nearest)


def refined_valleys(model: Model, freqs, amps, F, X, harmonics: int = DEFAULT_HARMONICS) -> list:
    """[(sign, chain, floors)]: the chains of the grid's S-curve minima (sign +1) and maxima (-1)
    and, for each point of a chain, (X_f, F_f) of its extremum along X_f refined by Brent's method
    on harmonic balance (F_f NaN where it failed): what the fold points and the critical points
    are both made of."""
    freqs, amps = np.asarray(freqs, float), np.asarray(amps, float)
    surface = _grid_surface(model, freqs, amps, X, harmonics)
    out = []
    for sign in (1, -1):
        for chain in _chains(freqs, amps, F, sign):
            floors = []
            for i, j in chain:
                try:
                    floors.append(_extremum_along_x(surface, freqs[i], amps[j - 1], amps[j + 1], sign, X[i, j]))
                except (HarmonicBalanceError, np.linalg.LinAlgError):
                    floors.append((amps[j], math.nan))
            out.append((sign, chain, floors))
    return out


def model_fold_points(model: Model, freqs, amps, F, X, harmonics: int = DEFAULT_HARMONICS, valleys=None) -> dict:
    """Every fold of the model's S-curves on the grid (several modes: an S-curve may have more than
    one pair): each interior local maximum (kind +1) and minimum (-1) of F_f along X_f refined by
    Brent's method on harmonic balance (``valleys``: :func:`refined_valleys` of the same grid, if
    already made). Returns frequency_hz, response_amplitude, force_amplitude, kind (arrays, by
    frequency then amplitude)."""
    if valleys is None:
        valleys = refined_valleys(model, freqs, amps, F, X, harmonics)
    rows = [(freqs[i], x, v, -sign) for sign, chain, floors in valleys
            for (i, _), (x, v) in zip(chain, floors) if math.isfinite(v)]
    rows.sort()
    arr = np.array(rows, dtype=float).reshape(-1, 4)
    return {"frequency_hz": arr[:, 0], "response_amplitude": arr[:, 1], "force_amplitude": arr[:, 2],
            "kind": arr[:, 3].astype(np.int8)}


def model_critical_points(model: Model, freqs, amps, F, X, harmonics: int = DEFAULT_HARMONICS,
                          valleys=None) -> CriticalPoints:
    """The surface's critical points from the model's S-curve grid ``F`` (nf, na) [N] with its
    response harmonics ``X`` (nf, na, 2H+1) at ``freqs`` (nf,) [Hz] x ``amps`` (na,) [m]
    (``valleys``: :func:`refined_valleys` of the same grid, if already made)."""
    freqs, amps = np.asarray(freqs, float), np.asarray(amps, float)
    if valleys is None:
        valleys = refined_valleys(model, freqs, amps, F, X, harmonics)
    surface = _grid_surface(model, freqs, amps, X, harmonics)
    found = []
    for sign, chain, floors in valleys:
        if len(chain) < 3:
            continue
        value = np.array([v for _, v in floors])
        for k in range(1, len(chain) - 1):
            v = value[k - 1:k + 2]
            if not np.isfinite(v).all():
                continue
            low, high = v[1] < v[0] and v[1] <= v[2], v[1] > v[0] and v[1] >= v[2]
            if not (low or high):
                continue
            point = _refine_in_f(surface, chain, floors, k, freqs, amps, sign, 1 if low else -1)
            if point is None:
                continue
            kind = (MINIMUM if low else SADDLE) if sign > 0 else (SADDLE if low else MAXIMUM)
            found.append((*point, kind))
    found.sort()
    arr = np.array(found, dtype=float).reshape(-1, 4)
    return CriticalPoints(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(np.int8))


def _refine_in_f(surface, chain, floors, k, freqs, amps, sign, along):
    """(f, X_f, F_f) of the extremum in frequency (``along`` +1 a minimum, -1 a maximum) of the
    chain's refined floor (``sign`` +1) or top (-1) about its k-th S-curve; None if it fails."""
    i = chain[k][0]
    f0, f1 = freqs[i - 1], freqs[i + 1]
    x_lo = min(floors[k - 1][0], floors[k + 1][0]) - 2 * (amps[1] - amps[0])
    x_hi = max(floors[k - 1][0], floors[k + 1][0]) + 2 * (amps[1] - amps[0])
    last = {}

    def fun(f):
        x, v = _extremum_along_x(surface, f, x_lo, x_hi, sign, None)
        last[f] = (x, v)
        return along * v

    try:
        res = minimize_scalar(fun, bounds=(f0, f1), method="bounded", options={"xatol": XTOL * f1})
    except (HarmonicBalanceError, np.linalg.LinAlgError):
        return None
    f = float(res.x)
    x, v = last[f] if f in last else _extremum_along_x(surface, f, x_lo, x_hi, sign, None)
    if not (x_lo < x < x_hi) or not (f0 < f < f1):
        return None
    return f, x, v
