"""Folds followed in frequency and force by the experiment itself (``strategy.type: folds``).

From a seeding S-curve at ``frequency_start`` (stepped CBC from amplitude_start, ended past its
first fold pair: :class:`_Seed`), each fold is located from a few measured points of a *local*
S-curve: ``POINTS`` references ``spacing`` apart around the predicted X_f, each stepped to at
steady state as stepped CBC does (the LMS on), and a cubic F_f(X_f) least-squares fitted through
them. The fold is the cubic's extremum of the fold's kind (+1 a local maximum of F_f along X_f,
the upper fold; -1 a local minimum); its force's standard error holds the fit's and a bound on
the points' common bias (:func:`local_extremum`).

The next frequency is predicted along the branch (the secant of its last two points), the step
grown by STEP_GROWTH where the fold landed within the window's middle half and halved where it
did not. Near the cusp the two folds of the local S-curve merge and the window rises with no
extremum: the fold has vanished. From the first vanished fold on, the cusp is bracketed, and
each local S-curve halves the bracket until it is 2 STEP_MIN_FRACTION of the span. The cusp is
where the two branches' separation squared, linear in frequency, vanishes (:func:`_cusp`). The
lower branch is followed at the upper one's frequencies.

``cbc run`` of a ``strategy.type: folds`` config runs :func:`track_folds` and writes the seeding
S-curve to /scurves/0/ and the fold curve to /folds/0/ (:func:`folds_group`), committed after each
fold point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..analysis.harmonics import fundamental_amplitude, invasiveness
from ..results import Samples
from ..rig import MODE_LMS, open_rig
from .base import calibrate_tolerance, failed
from .stepped import Stepped

POINTS = 7            # references of a local S-curve
STEP_GROWTH = 1.4     # the frequency step's growth after a fold found where predicted
STEP_MAX_FRACTION = 0.12   # the step at most this fraction of the span
STEP_MIN_FRACTION = 0.01   # below this fraction of the span a branch has ended (the cusp)
SHIFTS = 2            # a fold found near its window's edge is measured again about itself this often
BIAS_SHARE = 0.5      # of a fold's bias bound counted as one standard error (local_extremum)
REFINE_FRACTION = 0.005   # a fold whose cubic and quartic disagree by more than this fraction of its
REFINEMENTS = 2           # force is measured again at half the spacing, this often at most
EXTREMUM_REFINEMENTS = 1  # about a local extremum of the force along a branch, fold points halfway, this often


@dataclass
class FoldPoint:
    frequency_hz: float
    response_amplitude: float
    force_amplitude: float
    force_std: float
    kind: int
    time: float
    coefficients: tuple = ()     # the local cubic in u = (X - centre) / spacing
    centre: float = 0.0
    spacing: float = 0.0
    force_se: float = 0.0        # the cubic fit's standard error of the force [N]
    force_bound: float = 0.0     # the bound on its bias from the points' invasiveness [N]
    force_truncation: float = 0.0    # the cubic's truncation error, estimated by a quartic [N]
    samples: object = None       # the last steady period (x, f) of the local point nearest the fold


@dataclass
class FoldTrack:
    points: list = field(default_factory=list)
    cusp_frequency_hz: float = math.nan
    cusp_force: float = math.nan
    message: str = ""
    seed: object = None          # the seeding S-curve (an SCurve)
    interrupted: bool = False
    rig_time_s: float = 0.0
    dt: float = math.nan         # the rig's sample interval [s]

    def arrays(self) -> dict:
        p = self.points
        return {"frequency_hz": np.array([q.frequency_hz for q in p]),
                "response_amplitude": np.array([q.response_amplitude for q in p]),
                "force_amplitude": np.array([q.force_amplitude for q in p]),
                "force_std": np.array([q.force_std for q in p]),
                "kind": np.array([q.kind for q in p], dtype=np.int8),
                "time": np.array([q.time for q in p])}


def local_extremum_coefficients(amplitudes, forces, centre: float, spacing: float):
    """The local cubic's coefficients [c3, c2, c1, c0] in u = (X - centre) / spacing."""
    u = (np.asarray(amplitudes) - centre) / spacing
    return tuple(np.linalg.lstsq(np.vander(u, 4), forces, rcond=None)[0])


def local_extremum(amplitudes, forces, kind: int, centre: float, spacing: float, invasiveness=None):
    """(X*, F*, std F*, coefficients, (fit's standard error, bias bound, truncation)) of the cubic
    through (amplitudes, forces) at its extremum of ``kind`` within the points' span, or None where
    it has none there.

    F* is linear in the forces at the extremum (its position's own error does not enter to first
    order, dF/dX = 0 there): F* = w . forces with w = g (A'A)^-1 A'. The fit's standard error
    comes from the residuals; the points' common bias does not show in them, so each point's error
    is bounded by its control force's non-fundamental part (``invasiveness``, max|F_nf| [N]: the
    forcing the structure feels beyond the fundamental, what makes a CBC point depart from the
    structure's own orbit), giving the bound B = sum |w_j| F_nf,j. Nor does the cubic's own
    truncation: a lower fold is a sharp minimum (near the backbone, as wide as the damping makes
    it) whose quartic and higher terms move a cubic's extremum by percent over a window a few
    points wide. The quartic through the same points estimates it, T = |F*_quartic - F*|
    (:func:`_truncation`). std F* = sqrt(se^2 + (BIAS_SHARE B)^2 + T^2)."""
    u = (np.asarray(amplitudes) - centre) / spacing
    a = np.vander(u, 4)
    coef = np.array(local_extremum_coefficients(amplitudes, forces, centre, spacing))
    best = _extremum_u(coef, kind)      # a cubic has one extremum of each kind at most
    if best is None or not u.min() <= best <= u.max():
        return None
    g = np.array([best ** 3, best ** 2, best, 1.0])
    dof = max(len(u) - 4, 1)
    resid = forces - a @ coef
    inv_normal = np.linalg.pinv(a.T @ a)
    cov = float(resid @ resid) / dof * inv_normal
    se = math.sqrt(max(float(g @ cov @ g), 0.0))
    weights = g @ inv_normal @ a.T
    bound = float(np.abs(weights) @ np.asarray(invasiveness, dtype=float)) if invasiveness is not None else 0.0
    force = float(g @ coef)
    trunc = _truncation(u, np.asarray(forces, dtype=float), kind, best, force)
    std = math.sqrt(se ** 2 + (BIAS_SHARE * bound) ** 2 + trunc ** 2)
    return centre + best * spacing, force, std, tuple(coef), (se, bound, trunc)


def _truncation(u, forces, kind: int, near: float, force: float) -> float:
    """|F*_quartic - F*_cubic|: the quartic through the same points (5 of them at least) at its
    extremum of ``kind`` nearest the cubic's, within the points' span; the cubic's truncation error
    to leading order (the quartic's own is an order smaller). 0 with too few points; where the
    quartic has no such extremum there, its value at the cubic's extremum."""
    if len(u) < 6:
        return 0.0
    c = np.polyfit(u, forces, 4)
    d1, d2 = np.polyder(c), np.polyder(c, 2)
    best = None
    for r in np.roots(d1):
        if abs(np.imag(r)) > 1e-9:
            continue
        r = float(np.real(r))
        if (np.polyval(d2, r) < 0.0) == (kind == 1) and u.min() <= r <= u.max() and (
                best is None or abs(r - near) < abs(best - near)):
            best = r
    return abs(float(np.polyval(c, near if best is None else best)) - force)


SEED_MARGIN = 3      # the seeding S-curve ends this many points past its lower fold


class _Seed(Stepped):
    """The seeding S-curve: stepped CBC that ends SEED_MARGIN points after its force has passed a
    maximum and then a minimum along X_f (both folds bracketed; the rest of the range would be
    rig time spent for nothing)."""

    enough_message = "ended past the lower fold (the folds strategy's seed)"

    def enough(self, recorder) -> bool:
        if len(recorder.f) < SEED_MARGIN + 3:
            return False
        d = np.sign(np.diff(fundamental_amplitude(np.concatenate(recorder.f))))
        turns = list(np.nonzero(d[1:] != d[:-1])[0] + 1)        # where F_f turns along X_f
        kinds = [1 if d[j - 1] > 0 else -1 for j in turns]
        if 1 not in kinds or -1 not in kinds[kinds.index(1):]:
            return False
        first = kinds.index(1)
        low = turns[first + kinds[first:].index(-1)]
        return len(d) - low >= SEED_MARGIN and bool(np.all(d[low:] > 0))


def seed_folds(scurve):
    """[(X_f, kind)] where a seeding S-curve's F_f turns along X_f (+1 a local maximum)."""
    x, f = np.asarray(scurve.response_amplitude), np.asarray(scurve.force_amplitude)
    d = np.sign(np.diff(f))
    out = []
    for j in np.nonzero(d[1:] != d[:-1])[0] + 1:
        out.append((float(x[j]), 1 if d[j - 1] > 0 else -1))
    return out


class _Local:
    """Local S-curves on one rig, retuned from frequency to frequency."""

    def __init__(self, config, frequency_hz: float):
        self.config = config
        self.rig = open_rig(config, frequency_hz)
        self.frequency = frequency_hz
        self.ascending = True
        if config.strategy.tol_convergence == "auto":    # the noise floor, as the seed's S-curve took it
            calibrate_tolerance(self.rig, None)

    def measure(self, frequency_hz: float, centre: float, spacing: float, refs=None):
        """(amplitudes [m], forces [N], invasiveness max|F_nf| [N], samples) of the local S-curve
        at ``frequency_hz`` (None where a point failed): POINTS references ``spacing`` apart about
        ``centre``, or the references ``refs`` [m]. ``samples``: each point's last period."""
        if frequency_hz != self.frequency:
            self.rig.retune(frequency_hz)
            self.frequency = frequency_hz
        if refs is None:
            refs = centre + spacing * (np.arange(POINTS) - 0.5 * (POINTS - 1))
        refs = np.sort(np.asarray(refs, dtype=float))
        refs = refs[refs > 0.0]
        if not self.ascending:      # a snake: no long jump of the reference between frequencies
            refs = refs[::-1]
        self.ascending = not self.ascending
        xs, fs, inv, samples = [], [], [], []
        for a in refs:
            self.rig.reference[:] = (a, 0.0)
            seg = self.rig.wait_steady(MODE_LMS)
            if failed(seg, self.config.strategy.buffer_periods):
                return None
            x, f, _ = seg.point()
            xs.append(float(fundamental_amplitude(x)))
            fs.append(float(fundamental_amplitude(f)))
            inv.append(float(invasiveness(f[None, :])[0]))
            samples.append(self.rig.last_period())
        return np.array(xs), np.array(fs), np.array(inv), samples

    def close(self):
        self.rig.close()


def track_folds(config, frequency_start: float, frequency_stop: float, spacing: float | None = None,
                on_seed=None, on_point=None) -> FoldTrack:
    """Follow the fold curve from ``frequency_start`` toward ``frequency_stop`` (the module's
    docstring): the seeding S-curve there; the upper fold's branch with an adaptive step until it
    ends at the cusp (or reaches ``frequency_stop``); the lower fold's branch from the seed at the
    same frequencies, as far as it is found; the cusp where the two branches' separation squared,
    linear in frequency near it, vanishes. ``points`` are ordered along the curve: the upper
    branch toward the cusp, then the lower one back (``time`` is when each was measured).
    ``spacing`` [m]: of a local S-curve's references (default half the config's amplitude_step).
    ``on_seed(scurve)`` after the seeding S-curve, ``on_point(track)`` after each fold point (the
    run's commits); a Ctrl-C ends the curve with the points so far (``interrupted``)."""

    track = FoldTrack()
    seed = _Seed().run(config.with_strategy("stepped"), frequency_start)
    track.seed = seed
    track.rig_time_s = seed.experiment_time_s
    if on_seed is not None:
        on_seed(seed)
    if seed.status == "interrupted":
        track.interrupted, track.message = True, "interrupted during the seeding S-curve"
        return track
    # the first fold pair along X_f (the first maximum and the first minimum after it): an S-curve
    # with more than one pair (an internal resonance) is followed along its first
    folds = {}
    for x, k in seed_folds(seed):
        if k == 1 and 1 not in folds:
            folds[1] = x
        elif k == -1 and 1 in folds and -1 not in folds:
            folds[-1] = x
    if 1 not in folds:
        track.message = f"the seeding S-curve at {frequency_start:g} Hz has no fold"
        return track
    s = spacing or 0.5 * config.strategy.amplitude_step
    span = abs(frequency_stop - frequency_start)
    direction = 1.0 if frequency_stop > frequency_start else -1.0
    step_max, step_min = STEP_MAX_FRACTION * span, STEP_MIN_FRACTION * span
    lo, hi = sorted((frequency_start, frequency_stop))
    half = 0.5 * s * (POINTS - 1)
    local = _Local(config.with_strategy("stepped"), frequency_start)
    track.dt = local.rig.dt
    rig_time0 = seed.experiment_time_s

    def locate(f, centre, kind, shifts=SHIFTS, search=False):
        """The fold of ``kind`` at ``f`` from a local S-curve about ``centre``; one found near the
        window's edge is measured again about itself (at most ``shifts`` times): a branch that
        moves faster than its secant predicts. ``search`` (a fold known to exist: the seed's): a
        window with no extremum is moved uphill (a maximum) or downhill (a minimum) by its half
        width and measured again, within the same ``shifts``."""
        point, inside, got = None, False, None
        for _ in range(shifts + 1):
            got = local.measure(f, centre, s)
            found = None if got is None else local_extremum(got[0], got[1], kind, centre, s, got[2])
            if found is None and got is not None:
                # none within the window: the cubic's own extremum of the kind beyond its edge (the
                # branch moved faster than predicted) is gone to; else uphill for a maximum,
                # downhill for a minimum, by the window's half width, where the fold is sure to
                # exist: a falling window lies between the pair (past the cusp the S-curve only
                # rises), and the seed's fold (``search``) exists; a rising one is the fold vanished
                ahead = _extremum_u(local_extremum_coefficients(got[0], got[1], centre, s), kind)
                if ahead is not None and abs(ahead) <= 3.0 * (POINTS - 1):
                    centre += float(np.clip(ahead, -(POINTS - 1), POINTS - 1)) * s
                    continue
                slope = np.polyfit(got[0], got[1], 1)[0]
                if slope < 0.0 or search:
                    centre += half * (1.0 if (slope > 0) == (kind == 1) else -1.0)
                    continue
            if found is None:
                return None, False
            point = found_point(f, kind, found, centre, s, got)
            inside = abs(point.response_amplitude - centre) <= 0.75 * half
            if inside:
                break
            centre = point.response_amplitude
        if inside:
            point = refine(point, got)
        return point, inside

    def refine(point, got):
        """A fold whose cubic its quartic disagrees with by over REFINE_FRACTION of its force (a
        sharp minimum) located again at half the spacing, REFINEMENTS times at most: the window's
        points within the finer window's span kept, the rest of its POINTS references measured
        between them; the finer fold kept where it lies well inside its window."""
        for _ in range(REFINEMENTS):
            if point.force_truncation <= REFINE_FRACTION * abs(point.force_amplitude):
                break
            sp, x0 = 0.5 * point.spacing, point.response_amplitude
            wanted = x0 + sp * (np.arange(POINTS) - 0.5 * (POINTS - 1))
            reach = 0.5 * sp * (POINTS - 1) + 0.25 * sp
            keep_old = np.abs(got[0] - x0) <= reach
            have = got[0][keep_old]
            refs = [a for a in wanted if not np.any(np.abs(have - a) < 0.5 * sp)]
            new = local.measure(point.frequency_hz, x0, sp, refs=refs)
            if new is None:
                break
            old_samples = [q for q, k in zip(got[3], keep_old) if k]
            got = (np.r_[have, new[0]], np.r_[got[1][keep_old], new[1]], np.r_[got[2][keep_old], new[2]],
                   old_samples + new[3])
            found = local_extremum(got[0], got[1], point.kind, x0, sp, got[2])
            if found is None or abs(found[0] - x0) > 0.75 * 0.5 * sp * (POINTS - 1):
                break
            point = found_point(point.frequency_hz, point.kind, found, x0, sp, got)
        return point

    def found_point(f, kind, found, centre, spacing, got):
        """The FoldPoint of local_extremum's ``found`` on the window ``got`` about ``centre``."""
        x, force, std, coef, (se, bound, trunc) = found
        return FoldPoint(f, x, force, std, kind, rig_time0 + local.rig.time, coef, centre, spacing, se, bound,
                         trunc, _nearest(got, x))

    def keep(point):
        track.points.append(point)
        track.rig_time_s = rig_time0 + local.rig.time
        if on_point is not None:
            on_point(track)

    def predicted(branch, f):
        if len(branch) >= 2:      # the secant of the branch's last two points
            a, b = branch[-2], branch[-1]
            return b.response_amplitude + (b.response_amplitude - a.response_amplitude) / (
                b.frequency_hz - a.frequency_hz) * (f - b.frequency_hz)
        return branch[-1].response_amplitude

    try:
        upper, f, centre, step = [], frequency_start, folds[1], 0.25 * step_max
        beyond = None     # the nearest frequency where the fold was lost: the cusp lies before it
        while True:
            point, inside = locate(f, centre, 1, search=not upper)
            if point is not None and (inside or not upper):
                upper.append(point)
                keep(point)
                if inside and beyond is None:
                    step = min(step * STEP_GROWTH, step_max)
            elif not upper:
                track.message = f"no upper fold near {centre:.3g} m at {f:g} Hz"
                break
            elif point is None:
                beyond = f            # no maximum at all: the fold has vanished, the cusp is before f
            else:
                step *= 0.5           # found, but away from where the secant said: a shorter step
                if step < step_min:
                    break
            if beyond is not None:
                # bisect between the last fold found and the nearest lost: each local S-curve
                # halves the bracket that holds the cusp, until it is STEP_MIN wide
                gap = abs(beyond - upper[-1].frequency_hz)
                if gap < 2.0 * step_min:
                    break             # the branch has met the cusp
                step = 0.5 * gap
            nxt = upper[-1].frequency_hz + direction * step
            if not lo <= nxt <= hi:
                track.message = f"the upper branch reached {frequency_stop:g} Hz with no cusp"
                break
            f, centre = nxt, predicted(upper, nxt)
        lower = []
        if -1 in folds:
            for p in upper:
                # where the upper fold's own cubic has its minimum too (near the cusp both are in
                # its window), else along the lower branch
                other = _extremum_u(p.coefficients, -1)
                guesses = [predicted(lower, p.frequency_hz) if lower else folds[-1]]
                if other is not None and abs(other) <= POINTS - 1:
                    guesses.insert(0 if len(lower) >= 2 and abs(other) <= 0.5 * (POINTS - 1) else 1,
                                   p.centre + other * p.spacing)
                for centre in guesses:
                    point, inside = locate(p.frequency_hz, centre, -1, search=not lower)
                    if point is not None and (inside or not lower):
                        break
                    point = None
                if point is None:
                    break
                lower.append(point)
                keep(point)
        # a local extremum of the force along a branch is a critical point of the surface: fold
        # points are measured halfway to its neighbours, so that the parabola through it and them
        # spans half the frequency step (a saddle's peak is sharp in frequency)
        for branch, kind in ((upper, 1), (lower, -1)):
            for _ in range(EXTREMUM_REFINEMENTS):
                extra = []
                for a, b in _about_extrema(branch):
                    point, inside = locate(0.5 * (a.frequency_hz + b.frequency_hz),
                                           0.5 * (a.response_amplitude + b.response_amplitude), kind)
                    if point is not None and inside:
                        extra.append(point)
                        keep(point)
                if not extra:
                    break
                branch += extra
                branch.sort(key=lambda q: q.frequency_hz * direction)
        _cusp(track, upper, lower, frequency_stop)
        track.points = upper + lower[::-1]
        if not track.message and not np.isfinite(track.cusp_frequency_hz):
            track.message = "the branches ended before they met: no cusp estimated"
    except KeyboardInterrupt:
        track.interrupted, track.message = True, "interrupted by the user"
    finally:
        local.close()
    track.rig_time_s = rig_time0 + local.rig.time
    return track


def _about_extrema(branch) -> list:
    """The (point, neighbour) pairs about each interior local extremum of the force along a
    branch (by frequency): where fold points halfway would locate it (fold_critical_points)."""
    order = sorted(branch, key=lambda q: q.frequency_hz)
    F = [q.force_amplitude for q in order]
    pairs = []
    for j in range(1, len(order) - 1):
        if (F[j] - F[j - 1]) * (F[j + 1] - F[j]) < 0.0:
            pairs += [(order[j - 1], order[j]), (order[j], order[j + 1])]
    return pairs


def _cusp(track: FoldTrack, upper: list, lower: list, frequency_stop: float) -> None:
    """The cusp from the two branches' last common frequencies: their separation squared
    (X_lower - X_upper)^2 vanishes linearly in frequency at a cusp (the fold pair of a cubic normal
    form); the force there on the lower branch's line. (Not held within the
    bracket of the last fold found and the first lost: near the cusp a shallow fold is lost in
    the points' own errors before it vanishes, and the line is the better estimate.) A line whose
    zero lies behind the branches' last common frequency, or beyond ``frequency_stop``, is no
    cusp (the separation growing, or the branches lost apart): none is estimated."""
    n = min(len(upper), len(lower))
    if n < 2:
        return
    k = min(n, 3)
    fr = np.array([p.frequency_hz for p in lower[n - k:n]])
    d2 = np.array([(q.response_amplitude - p.response_amplitude) ** 2 for p, q in zip(upper[n - k:n], lower[n - k:n])])
    slope, icpt = np.polyfit(fr, d2, 1)
    if slope == 0.0:
        return
    fc = -icpt / slope
    last = lower[n - 1].frequency_hz
    room = 0.5 * abs(last - lower[n - 2].frequency_hz)     # the points' own errors: half a step behind
    ahead = (fc - last) * np.sign(frequency_stop - last)
    if not -room <= ahead <= abs(frequency_stop - last):
        return
    track.cusp_frequency_hz = float(fc)
    # its force on the lower branch's line: of the two branches' forces the lower one's varies the
    # least with frequency near a cusp, so its line extrapolates the best (on four Duffings within
    # 0.7 % of the model's cusp force; the pair's mean force within 2-10 %: it curves)
    low = np.array([q.force_amplitude for q in lower[n - k:n]])
    track.cusp_force = float(np.polyval(np.polyfit(fr, low, 1), fc))


def _nearest(got, x: float):
    """The last period's samples of a local S-curve's point nearest ``x`` [m]."""
    samples = got[3]
    return samples[int(np.argmin(np.abs(np.asarray(got[0]) - x)))] if samples else None


def _extremum_u(coefficients, kind: int):
    """The local cubic's extremum of ``kind`` in its own u, or None."""
    c3, c2, c1, _ = coefficients
    for r in np.atleast_1d(np.roots([3.0 * c3, 2.0 * c2, c1])):
        if abs(np.imag(r)) < 1e-12 and ((6.0 * c3 * np.real(r) + 2.0 * c2) < 0.0) == (kind == 1):
            return float(np.real(r))
    return None


def fold_critical_points(d) -> dict:
    """The response surface's critical points where the force along a fold curve has a local
    extremum in frequency (DESIGN: along the S-curves' minima, a minimum is an isola born (+1), a
    maximum a saddle where it joins (0); along their maxima, a maximum is the surface's maximum
    (-1), a minimum a saddle). A saddle is located by the parabola through the extreme fold point
    and its two neighbours on the curve (in frequency; X_f on the parabola through the same
    points), a minimum or maximum by the weighted least-squares parabola through two neighbours
    each side; its force's standard error from the points' force_std by linear propagation. None
    is a one-sided extremum at a curve's end, nor one the curve does not rise (fall) away from, on
    each side, by more than the points' combined standard error; a neighbouring minimum and
    maximum within their combined standard error of each other are the scatter (dropped).
    Returns the /folds/<j>/critical_points datasets (empty arrays if none)."""
    out = {k: [] for k in ("frequency_hz", "response_amplitude", "force_amplitude", "force_std", "kind")}
    for fold_kind in (-1, 1):
        found = []
        sel = np.nonzero(d["kind"] == fold_kind)[0]
        sel = sel[np.argsort(d["frequency_hz"][sel], kind="stable")]
        f, x, F, sd = (d[k][sel] for k in ("frequency_hz", "response_amplitude", "force_amplitude", "force_std"))
        for j in range(1, f.size - 1):
            low, high = F[j] < F[j - 1] and F[j] < F[j + 1], F[j] > F[j - 1] and F[j] > F[j + 1]
            if not (low or high) or len({f[j - 1], f[j], f[j + 1]}) < 3:
                continue
            kind = (1 if low else 0) if fold_kind == -1 else (0 if low else -1)
            # a saddle's peak is sharp in frequency: the parabola through the extreme point and its
            # two neighbours. The surface's minimum or maximum is flat along the curve (0.6 % over
            # +-0.1 Hz on the wide two-mode structure, less than the points' 1 % errors): the
            # least-squares parabola through two neighbours each side, weighted by 1/force_std^2
            wide = kind != 0 and j >= 2 and j + 2 < f.size and len(set(f[j - 2:j + 3])) == 5
            pick = slice(j - 2, j + 3) if wide else slice(j - 1, j + 2)
            fk = f[pick] - f[j]
            w = 1.0 / sd[pick] if np.all(sd[pick] > 0.0) else np.ones(fk.size)
            c = np.polyfit(fk, F[pick], 2, w=w)
            top = float(np.clip(-c[1] / (2 * c[0]), fk[0], fk[-1]))
            # the vertex's force is linear in the forces: the weighted fit's hat row at the vertex
            A = np.vander(fk, 3) * w[:, None]
            weights = np.vander([top], 3)[0] @ np.linalg.pinv(A) * w
            found.append((f[j] + top, float(np.polyval(np.polyfit(fk, x[pick], 2), top)), float(np.polyval(c, top)),
                          float(np.sqrt(np.sum((weights * sd[pick]) ** 2))), kind, j, 1.0 if low else -1.0))
        # a neighbouring minimum and maximum of the force whose forces differ by less than their
        # combined standard error are the points' scatter, not the surface's: both are dropped
        changed = True
        while changed:
            changed = False
            for j in range(len(found) - 1):
                a, b = found[j], found[j + 1]
                if a[4] != b[4] and abs(a[2] - b[2]) < math.hypot(a[3], b[3]):
                    del found[j:j + 2]
                    changed = True
                    break
        # what is left must rise (fall) away from its extreme point beyond the points' scatter on
        # both sides: near a curve's end one point a little off makes an extremum the surface lacks
        found = [row for row in found
                 if all(np.any(row[6] * (F[side] - F[row[5]]) > np.hypot(sd[side], sd[row[5]]))
                        for side in (slice(0, row[5]), slice(row[5] + 1, None)))]
        for row in found:
            for key, value in zip(("frequency_hz", "response_amplitude", "force_amplitude", "force_std", "kind"), row):
                out[key].append(value)
    order = np.argsort(out["frequency_hz"], kind="stable")
    return {k: (np.asarray(v, dtype=np.int8 if k == "kind" else float)[order] if v else
                np.zeros(0, dtype=np.int8 if k == "kind" else float)) for k, v in out.items()}


def folds_group(track: FoldTrack, wall_time_s: float):
    """(attrs, datasets) of /folds/0/ (docs/reference/results.md) for the curve so far."""
    d = track.arrays()
    crit = fold_critical_points(d)
    if any(q.samples is not None for q in track.points):
        d["samples"] = Samples.from_rows([q.samples for q in track.points], 1.0 / track.dt)
    both = bool(np.any(d["kind"] == 1)) and bool(np.any(d["kind"] == -1))
    status = "interrupted" if track.interrupted else ("complete" if both else "diverged")
    attrs = {"strategy": "folds", "status": status, "experiment_time_s": float(track.rig_time_s),
             "wall_time_s": float(wall_time_s), "message": track.message,
             "cusp_frequency_hz": float(track.cusp_frequency_hz), "cusp_force": float(track.cusp_force)}
    if crit["kind"].size:
        d["critical_points"] = crit
    return attrs, d
