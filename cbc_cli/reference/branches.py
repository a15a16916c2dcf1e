"""Every branch of the model's FRC at one force, isolas included.

A continuation from the span's low end follows the main branch only: a closed branch (an isola,
grown where two modes interact) is not connected to it. The model's own S-curve grid finds
them: every crossing of F_f = F0 along each S-curve of the grid is a point of some branch;
a crossing not on a branch already traced seeds a continuation (pseudo-arclength, through the
folds) in both directions, to the span's ends or back to its start (closed). Each branch's
stability comes from its Floquet multipliers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .harmonic_balance import (DEFAULT_HARMONICS, HarmonicBalance, HarmonicBalanceError, Model, ReferenceCurve,
                               _FrcSystem, _tangent, _trace, floquet_stable_sparse, frc, scurve)

GRID_FREQUENCIES = 61     # S-curves of the seeding grid across the span
GRID_AMPLITUDES = 121     # points of each, up to the largest amplitude asked for
SEED_CELLS = 1.5          # a crossing within this many grid cells of a traced branch is on it
MAX_POINTS = 4000         # per branch
DUPLICATE_SHARE = 0.2     # a new branch with more of its points than this on a traced one is that one


def _distance(curve, f, a, cell) -> np.ndarray:
    """Distance [grid cells] of each point (f, a) to the polyline of ``curve`` in (frequency, X_f)."""
    p = np.column_stack([curve.frequency_hz / cell[0], curve.response_amplitude / cell[1]])
    q = np.column_stack([np.asarray(f, dtype=float) / cell[0], np.asarray(a, dtype=float) / cell[1]])
    if len(p) == 1:
        return np.hypot(*(q - p[0]).T)
    a0, d = p[:-1], np.diff(p, axis=0)
    length2 = np.maximum((d ** 2).sum(axis=1), 1e-300)
    out = np.empty(len(q))
    for k, point in enumerate(q):
        t = np.clip(((point - a0) * d).sum(axis=1) / length2, 0.0, 1.0)
        out[k] = np.min(np.hypot(*(a0 + t[:, None] * d - point).T))
    return out


@dataclass
class Branches:
    """The FRC at ``force_amplitude`` [N]: its pieces, the main branch first, then by frequency."""

    force_amplitude: float
    curves: list = field(default_factory=list)     # ReferenceCurve per piece
    closed: list = field(default_factory=list)     # bool per piece
    failed: int = 0                                # grid points harmonic balance could not solve
    seeds: int = 0                                 # crossings found on the grid
    duplicates: int = 0                            # continuations that ran onto a branch traced before
    wall_time_s: float = 0.0
    grid: tuple = ()                               # (frequency [Hz], amplitude [m], F_f [N] (nf, na))

    @property
    def isolas(self) -> int:
        return int(sum(self.closed[1:]))

    def joined(self):
        """(frequency, response_harmonics, force_harmonics, stable, branch) concatenated piece by piece."""
        f = np.concatenate([c.frequency_hz for c in self.curves])
        x = np.concatenate([c.response_harmonics for c in self.curves])
        fh = np.concatenate([c.force_harmonics for c in self.curves])
        st = np.concatenate([c.stable for c in self.curves])
        b = np.concatenate([np.full(c.frequency_hz.size, j, dtype=np.int16) for j, c in enumerate(self.curves)])
        return f, x, fh, st, b


def surface(model: Model, frequencies, amplitudes, harmonics: int = DEFAULT_HARMONICS):
    """The model's S-curves on a grid: (F_f (nf, na) [N], response harmonics (nf, na, 2H+1),
    points that failed). Each S-curve warm-starts along the amplitude; a point that fails there is
    tried again from the same amplitude's solution at the neighbouring frequency."""
    hb = HarmonicBalance(model, harmonics)
    F = np.full((len(frequencies), len(amplitudes)), np.nan)
    X = np.full((len(frequencies), len(amplitudes), hb.nb), np.nan)
    for i, f in enumerate(frequencies):
        ref = scurve(model, f, amplitudes, harmonics=harmonics, strict=False)
        F[i], X[i] = ref.force_amplitude, ref.response_harmonics
        if ref.failed and i:
            omega = 2.0 * math.pi * float(f)
            for j in np.nonzero(~np.isfinite(F[i]))[0]:
                if not np.isfinite(F[i - 1, j]):
                    continue
                try:
                    Xj = hb.solve_point(amplitudes[j], omega, X[i - 1, j])
                except (HarmonicBalanceError, np.linalg.LinAlgError):
                    continue
                r = hb.residual(Xj, omega)
                F[i, j], X[i, j] = math.hypot(r[1], r[2]), Xj
    return F, X, int((~np.isfinite(F)).sum())


def surface_grid(model: Model, span_hz, amplitude_max: float, harmonics: int = DEFAULT_HARMONICS,
                 shape=(GRID_FREQUENCIES, GRID_AMPLITUDES)):
    """(frequencies, amplitudes, F_f, harmonics, failed): :func:`surface` on ``shape`` S-curves
    evenly across ``span_hz`` [Hz], each of points evenly up to ``amplitude_max`` [m]; the force
    does not enter, so every FRC, the critical points and the folds of one model share it."""
    freqs = np.linspace(float(min(span_hz)), float(max(span_hz)), shape[0])
    amps = np.linspace(amplitude_max / shape[1], amplitude_max, shape[1])
    return (freqs, amps, *surface(model, freqs, amps, harmonics))


def _seed(hb, omega, a0, a1, x0, force_amplitude):
    """The orbit with X_f in [a0, a1] whose force is F0 at ``omega``: secant on the amplitude."""
    def force(a, guess):
        X = hb.solve_point(a, omega, guess)
        r = hb.residual(X, omega)
        return math.hypot(r[1], r[2]) - force_amplitude, X

    g0, X0 = force(a0, x0)
    g1, X1 = force(a1, X0)
    for _ in range(30):
        if g1 == g0:
            break
        a2 = a1 - g1 * (a1 - a0) / (g1 - g0)
        a0, g0, X0 = a1, g1, X1
        g1, X1 = force(a2, X1)
        a1 = a2
        if abs(g1) <= 1e-10 * force_amplitude:
            return X1
    if abs(g1) <= 1e-7 * force_amplitude:
        return X1
    raise HarmonicBalanceError(f"no orbit at {force_amplitude:g} N between X_f = {a0:g} and {a1:g} m")


def frc_branches(model: Model, force_amplitude: float, span_hz, amplitude_max: float,
                 harmonics: int = DEFAULT_HARMONICS, frequencies: int = GRID_FREQUENCIES,
                 amplitudes: int = GRID_AMPLITUDES, stability: bool = True, max_step: float = 0.1,
                 grid=None) -> Branches:
    """Every piece of the model's FRC at ``force_amplitude`` [N] across ``span_hz`` [Hz] with
    X_f up to ``amplitude_max`` [m]: the main branch (continued from the span's low end), then
    each branch seeded by a crossing of the S-curve grid that is on none traced yet. ``grid``:
    :func:`surface_grid` of the same span and amplitudes, where several forces share it."""
    start = time.perf_counter()
    f_lo, f_hi = float(min(span_hz)), float(max(span_hz))
    w_min, w_max = 2 * math.pi * f_lo, 2 * math.pi * f_hi
    freqs, amps, F, X, failed = grid or surface_grid(model, (f_lo, f_hi), amplitude_max, harmonics,
                                                     (frequencies, amplitudes))
    out = Branches(float(force_amplitude), failed=failed, grid=(freqs, amps, F))
    cell = np.array([freqs[1] - freqs[0], amps[1] - amps[0]])
    try:
        main = frc(model, force_amplitude, (f_lo, f_hi), harmonics=harmonics, stability=False, max_step=max_step)
        out.curves.append(main)
        out.closed.append(False)
    except HarmonicBalanceError:
        pass     # a main branch that stalls: the seeds below trace what they find
    hb = HarmonicBalance(model, harmonics)
    sysf = _FrcSystem(hb, force_amplitude)
    crossings = []
    for i, f in enumerate(freqs):
        d = F[i] - force_amplitude
        for j in np.nonzero(np.isfinite(d[:-1]) & np.isfinite(d[1:]) & (np.sign(d[:-1]) != np.sign(d[1:])))[0]:
            crossings.append((i, j))
    out.seeds = len(crossings)

    def on_traced(f, a):
        return any(_distance(c, np.atleast_1d(f), np.atleast_1d(a), cell)[0] < SEED_CELLS for c in out.curves)

    for i, j in crossings:
        f = freqs[i]
        a = amps[j] + (amps[j + 1] - amps[j]) * (force_amplitude - F[i, j]) / (F[i, j + 1] - F[i, j])
        if on_traced(f, a):
            continue
        omega = 2 * math.pi * f
        try:
            Xs = _seed(hb, omega, amps[j], amps[j + 1], X[i, j], force_amplitude)
            y0 = sysf.pack(Xs, omega)
            G, J, r = sysf.evaluate(y0)
            t0 = _tangent(J, np.eye(y0.size)[-1])
            fwd, ffw, closed = _trace(sysf, y0, t0, r, w_min, w_max, MAX_POINTS, max_step, closing=True)
            if closed:
                ys, rs = fwd, ffw
            else:
                bwd, fbw, _ = _trace(sysf, y0, -t0, r, w_min, w_max, MAX_POINTS, max_step)
                ys, rs = bwd[::-1] + fwd[1:], fbw[::-1] + ffw[1:]
        except (HarmonicBalanceError, np.linalg.LinAlgError):
            continue
        Xa = np.array([sysf.unpack(v)[0] for v in ys])
        wa = np.array([sysf.unpack(v)[1] for v in ys])
        Fa = np.array(rs)
        Fa[:, 0] = 0.0
        Fa[:, 3:] = 0.0
        keep = (wa >= w_min * (1 - 1e-12)) & (wa <= w_max * (1 + 1e-12))
        curve = ReferenceCurve(wa[keep] / (2 * math.pi), Xa[keep], Fa[keep], np.ones(int(keep.sum()), dtype=bool))
        if curve.frequency_hz.size < 2:
            continue
        # a continuation that ran onto a branch already traced is that branch again, not a new one
        if any(np.mean(_distance(c, curve.frequency_hz, curve.response_amplitude, cell) < SEED_CELLS) > DUPLICATE_SHARE
               for c in out.curves):
            out.duplicates += 1
            continue
        out.curves.append(curve)
        out.closed.append(bool(closed))
    # the main branch first (the open piece spanning the widest band), the others by frequency
    order = sorted(range(len(out.curves)), key=lambda k: (out.closed[k], -np.ptp(out.curves[k].frequency_hz)))
    main = order[0] if order else None
    rest = sorted((k for k in range(len(out.curves)) if k != main), key=lambda k: out.curves[k].frequency_hz.min())
    ranked = ([main] if main is not None else []) + rest
    out.curves, out.closed = [out.curves[k] for k in ranked], [out.closed[k] for k in ranked]
    if stability:
        for c in out.curves:
            c.stable = floquet_stable_sparse(model, c.response_harmonics, c.force_harmonics,
                                             2 * math.pi * c.frequency_hz)
    out.wall_time_s = time.perf_counter() - start
    return out
