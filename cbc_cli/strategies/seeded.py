"""Arclength from an S-curve: every branch of the FRC at F0 that crosses the seed frequency.

``strategy.seed_frequency: f`` (arclength) first measures the S-curve at f by stepped CBC (stored
as /scurves/0), so that what a continuation from low frequency cannot reach — an isola, detached
from the main branch — is met where it crosses f:

1. **The crossings.** Every sign change of F_f - F0 along the S-curve is a branch crossing f. Two
   crossings closer than the S-curve's step hide in a narrow valley (an isola a few per cent of
   X_f thick, as modal interactions grow them): wherever F_f has a local extremum within
   REFINE_BAND of F0 on the far side (a minimum above F0, a maximum below it), or crossings
   meet one, the valley is measured again on the continuation's rig, REFINE_POINTS references
   across the two steps about it, and the crossings are taken from all the points together.
2. **A branch from each crossing not already traced.** From the crossing, corrected onto F0 at
   fixed frequency, the curve is followed (the arclength corrector and step control of
   :mod:`.arclength`) first towards higher frequency. It ends at either end of the span, or
   closed: when it passes f again at the X_f it started from (within half the gap to the next
   crossing), after passing another crossing and going CLOSE_REACH half-power bandwidths away
   (a wobble about f, or a turn back along itself, is not a return). A branch that is not closed
   is then followed from its crossing the other way. Every pass of a traced branch through f
   marks the crossing it passes (an isola's other side is not traced twice).
3. All pieces land in one /frc/0 with ``branch`` (piece 0 the main branch, the open piece that
   reaches the smallest amplitude; a closed piece ends with its first point repeated).

An isola's two sides are a few per cent of X_f apart but tens of degrees apart in phase, so the
branches are followed unlike the run from f_start (``Arclength.secant``): the prediction is along
the last chord reaching back at least SECANT_BASE (the model's tangent turns with a small error in
the slope of D dX_f); the frequency is held along a side and the phase where the frequency turns
back within the step (a tip); of the model's points about the prediction the one whose phase is
nearest the chord's is taken; a point farther than two steps from the last one is a jump and is
rejected. The phase lag is not monotonic round an isola, so it is not used to reject a step, and
a phase lag outside (0, 180) deg ends a branch rather than the run. A branch that fails (the step below its floor) is reported
and the others are still traced: the run is then diverged, with every point kept.
"""

from __future__ import annotations

import math

import numpy as np

from .base import Interrupted
from .curves import Diverged, FoldTracker
from .stepped import Stepped

REFINE_BAND = 0.5     # a local extremum of F_f within this fraction of F0 (beyond it) is measured again
REFINE_POINTS = 9     # ... at this many references across the two S-curve steps about it
FIRST_STEP = 0.1      # [scaled w]: a branch's first step, at fixed frequency
CLOSE_REACH = 1.0     # [scaled w]: a branch closes only once it has gone this far from the seed frequency
MATCH_GAP = 0.5       # a pass of a traced branch matches a crossing within this fraction of the gap to the next


class Crossing:
    """Where the seeding S-curve's force crosses F0: the reference, X_f, and the response's
    coefficients there (interpolated), with the model slope dD/dX_f [scaled] from the points about it."""

    def __init__(self, reference, amplitude, x, slope):
        self.reference, self.amplitude, self.x, self.slope = reference, amplitude, x, slope
        self.traced = False


class _Virtual:
    """A point that only gives the first step its direction (``at``) and harmonics (``x``)."""

    def __init__(self, at, x):
        self.at, self.x = at, x


def trace_every_branch(arc, points, on_point, save, seed):
    """The seeded run of :class:`.arclength.Arclength` (the module's docstring); ``arc`` has its
    scales set and opens its rig after the seeding S-curve's is closed. Returns (status, message)."""
    config = arc.config
    s = config.strategy
    f_seed = s.seed_frequency
    f_lo, f_hi = sorted(config.experiment.frequency_list)
    try:
        scurve = Stepped().run(config.with_strategy("stepped", seed_frequency=None), f_seed, seed=seed)
    except Interrupted as exc:
        arc.seed_scurve = exc.scurve
        _report_seed(arc, exc.scurve)
        raise KeyboardInterrupt from None
    arc.seed_scurve = scurve
    _report_seed(arc, scurve)
    arc.time_offset = scurve.experiment_time_s
    arc.open_rig(f_seed, seed)
    arc.extras = {"set_force": arc.force, "folds": {"frequency_hz": [], "response_amplitude": [],
                                                     "force_amplitude": []}}
    if scurve.status != "complete":
        raise Diverged(f"the seeding S-curve at {f_seed:g} Hz {scurve.status}: {scurve.message}")
    w_seed = 2 * math.pi * f_seed / arc.w_scale
    crossings, refined = _crossings(arc, scurve, w_seed)
    if not crossings:
        f = np.asarray(scurve.force_amplitude)
        raise Diverged(f"the seeding S-curve at {f_seed:g} Hz never crosses force_amplitude {arc.force:g} N "
                       f"(its force runs {f.min():.4g}-{f.max():.4g} N over X*_f {s.amplitude_start:g}-"
                       f"{s.amplitude_stop:g} m)")
    gaps = np.diff([c.amplitude for c in crossings])
    for j, c in enumerate(crossings):
        near = [g for g in (gaps[j - 1] if j > 0 else None, gaps[j] if j < gaps.size else None) if g is not None]
        c.tolerance = MATCH_GAP * min(near) if near else 0.1 * c.amplitude
    total = arc.expected_points(config)
    failures, piece = [], 0
    for c in crossings:
        if c.traced:
            continue
        c.traced = True
        first = arc._evaluate(np.array([w_seed, c.reference / arc.x_scale]), c.x)
        arc.model = arc.local_model(first, np.array([arc._physical_slope(first)[0], c.slope]))
        try:
            p0 = arc._start(first, w_seed)
        except Diverged as exc:
            failures.append(f"from X_f = {c.amplitude:.4g} m: {exc}")
            continue
        # the correction may settle on the crossing beside it (an isola's other side): the branch
        # is the one of the crossing it reached, unless that one is traced already
        reached = min(crossings, key=lambda q: abs(q.amplitude - p0.at[1] * arc.x_scale))
        if reached is not c:
            if reached.traced:
                continue
            reached.traced = True
            c = reached
        # the slopes of D measured about the crossing: near an interaction D moves with the frequency
        # unlike the mode's -2 m w + i c, and the branch's direction depends on both slopes
        arc._refresh(p0)
        slope0 = arc.model.slope.copy()
        stable = arc.model.amplitude_slope() > 0.0
        arc._take(points, p0, stable, on_point, total)
        points.place(piece, 0.0)
        for direction in (1.0, -1.0):
            if direction < 0.0:     # back to the crossing: the orbit measured again, then the other way
                again = arc._evaluate(p0.u, p0.x)
                arc.model = arc.local_model(again, slope0)
                start = again
                arc._take(points, again, stable, on_point, total)
                points.place(piece, -0.5)
            else:
                start = p0
            why = _branch(arc, start, direction, w_seed, f_lo, f_hi, c, crossings, points, piece,
                          on_point, save, total)
            if why == "closed":
                points.closed.add(piece)
                break
            if why.startswith("failed"):
                failures.append(f"from X_f = {c.amplitude:.4g} m towards {'higher' if direction > 0 else 'lower'} "
                                f"frequency: {why[len('failed: '):]}")
        piece += 1
    kept = len(points)
    message = (f"{len(crossings)} crossing(s) of {arc.force:g} N on the seeding S-curve at {f_seed:g} Hz"
               + (f" ({refined} valley point(s) measured again)" if refined else "")
               + f"; {piece} branch(es), {len(points.closed)} closed" + arc._retried())
    if failures:
        raise Diverged("; ".join(failures) + f"; {message}; {kept} point(s) kept")
    return "complete", message


def _report_seed(arc, scurve):
    hook = getattr(arc, "on_seed", None)
    if hook is not None:
        hook(scurve)


def _branch(arc, start, direction, w_seed, f_lo, f_hi, crossing, crossings, points, piece, on_point, save, total):
    """Follow one branch from ``start`` towards ``direction`` (+1: higher frequency) until it ends:
    "end" (the span's end, or the phase lag out of (0, 180) deg), "closed", or "failed: why"."""
    # the first step at fixed frequency, a small step away (the model's tangent is too uncertain
    # in the phase where an interaction turns D fast with X_f); then along the chords
    arc.secant = True
    before = _Virtual(start.at - np.array([direction * FIRST_STEP, 0.0, 0.0]), start.x)
    folds = FoldTracker(direction, arc.fold_move)
    folds.folds = arc.extras["folds"]
    accepted = [start]
    folds.update(accepted, points)
    count, reach, others = [0], [0.0], set()

    def ended(new, accepted):
        count[0] += 1
        reach[0] = max(reach[0], abs(new.at[0] - w_seed))
        points.place(piece, direction * count[0])
        last = accepted[-2]
        f_seed_hz = arc.config.strategy.seed_frequency
        if (new.frequency_hz - f_seed_hz) * (last.frequency_hz - f_seed_hz) <= 0.0 and count[0] > 1:
            # a pass through the seed frequency: the crossing it passes, or the start again
            a = abs(new.frequency_hz - last.frequency_hz)
            u = abs(last.frequency_hz - f_seed_hz) / a if a > 0.0 else 0.0
            amp = (1 - u) * last.at[1] + u * new.at[1]
            amp *= arc.x_scale
            # back at its crossing after passing another one (a closed branch crosses f an even
            # number of times; a wobble about f, or a turn back along itself, passes no other)
            if others and reach[0] > CLOSE_REACH and abs(amp - crossing.amplitude) < crossing.tolerance:
                return "closed"
            for c in crossings:
                if c is not crossing and abs(amp - c.amplitude) < c.tolerance:
                    c.traced = True
                    others.add(id(c))
        if not f_lo <= new.frequency_hz <= f_hi:
            return "end"
        if not 0.0 < math.degrees(new.phase) < 180.0:
            return "end"
        return None

    try:
        return arc._follow(accepted, arc.config.strategy.arclength_step, points, folds, on_point, total, save,
                           ended, before=before)
    except Diverged as exc:
        return f"failed: {exc}"


def _crossings(arc, scurve, w_seed):
    """The crossings of F0 along the seeding S-curve, its valleys near F0 measured again (the
    module's docstring): ([Crossing] by X_f, points measured again)."""
    force = arc.force
    ref = np.asarray(scurve.reference_amplitude, dtype=float)
    xs = [np.asarray(r, dtype=float) for r in scurve.response_harmonics]
    fs = [np.asarray(r, dtype=float) for r in scurve.force_harmonics]
    F = np.array([math.hypot(f[1], f[2]) for f in fs])
    again = set()
    for j in range(1, F.size - 1):
        dip = F[j] < F[j - 1] and F[j] <= F[j + 1] and F[j] < force * (1 + REFINE_BAND)
        hump = F[j] > F[j - 1] and F[j] >= F[j + 1] and F[j] > force * (1 - REFINE_BAND)
        if dip or hump:
            again.add(j)
    refined = 0
    extra = []
    for j in sorted(again):
        for r in np.linspace(ref[j - 1], ref[j + 1], REFINE_POINTS + 2)[1:-1]:
            if np.min(np.abs(ref - r)) < 1e-9 * abs(r):
                continue
            guess = np.array([np.interp(r, ref, [x[k] for x in xs]) for k in range(xs[0].size)])
            ev = arc._evaluate(np.array([w_seed, r / arc.x_scale]), guess)
            extra.append((r, ev.x, ev.f))
            refined += 1
    allref = np.concatenate([ref, [e[0] for e in extra]])
    allx = xs + [e[1] for e in extra]
    allf = fs + [e[2] for e in extra]
    order = np.argsort(allref, kind="stable")
    allref = allref[order]
    allx = [allx[k] for k in order]
    allf = [allf[k] for k in order]
    amp = np.array([math.hypot(x[1], x[2]) for x in allx])
    F = np.array([math.hypot(f[1], f[2]) for f in allf])
    D = np.array([complex(f[1], f[2]) / complex(x[1], x[2]) for x, f in zip(allx, allf)])
    out = []
    for j in np.nonzero(np.sign(F[1:] - force) != np.sign(F[:-1] - force))[0]:
        u = (force - F[j]) / (F[j + 1] - F[j])
        dx = (amp[j + 1] - amp[j]) / arc.x_scale
        slope = (D[j + 1] - D[j]) / dx if dx != 0.0 else 0.0j
        out.append(Crossing((1 - u) * allref[j] + u * allref[j + 1], (1 - u) * amp[j] + u * amp[j + 1],
                            (1 - u) * allx[j] + u * allx[j + 1], slope))
    out.sort(key=lambda c: c.amplitude)
    return out, refined
