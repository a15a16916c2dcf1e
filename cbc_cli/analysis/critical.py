"""Critical points of a response surface F_f(f, X_f): where both of its slopes vanish.

At a **minimum** an isola is born as the force rises past it (kind +1), at a **saddle** two
branches join (kind 0), at a **maximum** an isola vanishes (kind -1). Candidates are the
crossings of the two zero contours of the gradient on a grid; each is refined by Newton on the
gradient of the surface itself and classified by its Hessian (central differences of the
gradient, in coordinates scaled to the grid's cells)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MINIMUM, SADDLE, MAXIMUM = 1, 0, -1
NEWTON_STEPS = 40
MAX_STEP_CELLS = 1.0      # a Newton step longer than this many cells is cut to it ...
REACH_CELLS = 6.0         # ... and a point this far from its candidate is not the candidate's
SAME_CELLS = 0.5          # two refined points closer than this many cells are one


@dataclass
class CriticalPoints:
    frequency_hz: np.ndarray
    response_amplitude: np.ndarray
    force_amplitude: np.ndarray
    kind: np.ndarray          # int8: +1 minimum, 0 saddle, -1 maximum

    def __len__(self):
        return int(self.kind.size)

    def as_datasets(self) -> dict:
        return {"frequency_hz": self.frequency_hz, "response_amplitude": self.response_amplitude,
                "force_amplitude": self.force_amplitude, "kind": self.kind.astype(np.int8)}

    def isola_ranges(self):
        """(born at, joins at) pairs of critical points: each minimum with the lowest saddle above
        its force, the force range [N] over which the isola born there exists (its end NaN when no
        saddle or maximum bounds it)."""
        out = []
        for k in np.nonzero(self.kind == MINIMUM)[0]:
            above = [j for j in np.nonzero(self.kind != MINIMUM)[0] if self.force_amplitude[j] > self.force_amplitude[k]]
            j = min(above, key=lambda j: self.force_amplitude[j]) if above else None
            out.append((int(k), j))
        return out


def _segments(lines):
    out = []
    for ln in lines:
        ln = np.asarray(ln)
        if len(ln) >= 2:
            out.append(np.stack([ln[:-1], ln[1:]], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 2, 2))


def _crossings(a, b):
    """Intersections of two sets of segments (n, 2, 2) and (m, 2, 2)."""
    if not len(a) or not len(b):
        return np.zeros((0, 2))
    p, r = a[:, None, 0], (a[:, 1] - a[:, 0])[:, None]
    q, s = b[None, :, 0], (b[:, 1] - b[:, 0])[None]
    cross = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / cross
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / cross
    hit = (np.abs(cross) > 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    i, j = np.nonzero(hit)
    return (p[i, 0] + t[i, j, None] * r[i, 0])


def critical_points(frequency_hz, response_amplitude, force, gradient, inside=None) -> CriticalPoints:
    """Critical points of F over the grid ``frequency_hz`` (nf,) x ``response_amplitude`` (nx,) with
    values ``force`` (nx, nf) (NaN outside the data). ``gradient(f, x)`` -> (F, dF/df, dF/dX) at
    arrays of points, the surface's own; ``inside(f, x)`` -> bool, where it may be trusted."""
    import contourpy

    fg, xg = np.asarray(frequency_hz, float), np.asarray(response_amplitude, float)
    z = np.asarray(force, float)
    cell = np.array([fg[1] - fg[0], xg[1] - xg[0]])
    gx, gf = np.gradient(z, xg, fg)               # z is (nx, nf): axis 0 is X_f
    mask = ~np.isfinite(z)
    zf, zx = np.ma.masked_array(np.nan_to_num(gf), mask=mask), np.ma.masked_array(np.nan_to_num(gx), mask=mask)
    lf = contourpy.contour_generator(fg, xg, zf, line_type="Separate").lines(0.0)
    lx = contourpy.contour_generator(fg, xg, zx, line_type="Separate").lines(0.0)
    candidates = _crossings(_segments(lf), _segments(lx))
    found = []
    lo, hi = np.array([fg[0], xg[0]]), np.array([fg[-1], xg[-1]])
    for c in candidates:
        p = c.astype(float).copy()
        ok = False
        for _ in range(NEWTON_STEPS):
            g, H = _grad_hessian(gradient, p, cell)
            try:
                step = np.linalg.solve(H, -g)
            except np.linalg.LinAlgError:
                break
            size = np.hypot(*step)
            if size > MAX_STEP_CELLS:          # a long, flat valley: Newton's step runs along it, damped
                step *= MAX_STEP_CELLS / size
            p = p + step * cell
            if np.hypot(*((p - c) / cell)) > REACH_CELLS:   # it left the candidate's neighbourhood
                break
            if size < 1e-4:                    # [cells]: the GP gradient's own noise is ~1e-6
                ok = True
                break
        if not ok or np.any(p < lo) or np.any(p > hi) or (inside is not None and not inside(p[:1], p[1:])[0]):
            continue
        if any(np.hypot(*((p - q[:2]) / cell)) < SAME_CELLS for q in found):
            continue
        g, H = _grad_hessian(gradient, p, cell)
        eig = np.linalg.eigvalsh(0.5 * (H + H.T))
        kind = SADDLE if eig[0] * eig[1] < 0 else (MINIMUM if eig[0] > 0 else MAXIMUM)
        F = float(gradient(p[:1], p[1:])[0][0])
        found.append((p[0], p[1], F, kind))
    found.sort()
    arr = np.array(found, dtype=float).reshape(-1, 4)
    return CriticalPoints(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3].astype(np.int8))


def _grad_hessian(gradient, p, cell, h=1e-3):
    """The gradient at p and its Jacobian (the Hessian) by central differences, per grid cell."""
    def g(q):
        _, gf, gx = gradient(np.array([q[0]]), np.array([q[1]]))
        return np.array([gf[0] * cell[0], gx[0] * cell[1]])

    g0 = g(p)
    H = np.empty((2, 2))
    for k in range(2):
        d = np.zeros(2)
        d[k] = h * cell[k]
        H[:, k] = (g(p + d) - g(p - d)) / (2 * h)
    return g0, H
