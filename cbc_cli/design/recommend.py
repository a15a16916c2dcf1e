"""The recommendation of ``cbc tune``: the search over kd, mu and the waits within the margins,
the least predicted time that meets the target, confirmed by simulating it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .sampled import Loop
from .predict import Settings, predict
from .bounds import lms_bounds, time_constants

# the accuracy targets of the recommendation: offline CBC's (force error against the model)
TARGET_MEDIAN = 0.001
TARGET_MAX = 0.005
# design margins (the issue's): kd <= KD_STABLE_MARGIN x its stable bound, >= KD_UNFOLD_MARGIN x
# its unfolding bound; mu <= MU_MARGIN x its bound along the S-curve
KD_STABLE_MARGIN = 0.5
KD_UNFOLD_MARGIN = 2.0
MU_MARGIN = 1.0 / 3.0


# -- recommendation

SEARCH_FREQUENCIES = 4      # the recommendation searches at most this many of the config's frequencies
SEARCH_KD = 7               # kd values between the margins (log-spaced), with the configured one
SEARCH_MU = (1.0, 0.6, 0.35, 0.15)   # fractions of the capped step mu_max / 3
# stepped with the LMS weights' secant prediction (lms_extrapolation): only the curve's bend is left
# for the LMS, so shorter waits; the first two points wait FIRST_WAIT_TAUS LMS time constants first.
# The prediction models the secant's LMS lag but not how it also spares the loop's transient (it
# put the beam's force error at 0.55 % median with interval 10 where the simulation gave 0.019 %),
# so these candidates are ranked by predicted time and judged by their simulation alone. Interval
# 5 was simulated too: 0.95 % max at the first points after the start (the target is 0.5 %).
SEARCH_WAITS_EXTRAPOLATED = ((10, 2), (10, 3), (15, 2))
FIRST_WAIT_TAUS = 10.0
SEARCH_WAITS = ((10, 5), (10, 2), (15, 2), (20, 2), (30, 2), (40, 2))  # (interval, buffer) [periods]
VERIFY_CANDIDATES = 5       # simulated in order of predicted time until one meets the target (per pass)
BOUND_ORBITS = 3            # orbits per S-curve for the mu bound while searching
BOUND_PERIODS = 8           # and at most this many periods per monodromy


@dataclass
class Candidate:
    settings: Settings
    predicted: dict            # frequency -> Prediction (stepped)
    verified: Optional[dict] = None   # frequency -> {time, median, max, invasiveness}

    @property
    def time_s(self) -> float:
        return sum(p.experiment_time_s for p in self.predicted.values())

    def summary(self, which="predicted") -> dict:
        rows = self.predicted if which == "predicted" else self.verified
        if not rows:
            return {}
        get = (lambda r, k: getattr(r, k)) if which == "predicted" else (lambda r, k: r[k])
        return {"experiment_time_s": round(sum(get(r, "experiment_time_s") for r in rows.values()), 4),
                "force_error_median": round(max(get(r, "force_error_median") for r in rows.values()), 7),
                "force_error_max": round(max(get(r, "force_error_max") for r in rows.values()), 7),
                "invasiveness_max": round(max(get(r, "invasiveness_max") for r in rows.values()), 6)}

    def meets(self, target, which="predicted") -> bool:
        row = self.summary(which)
        return bool(row) and row["force_error_median"] <= target.median and row["force_error_max"] <= target.max \
            and row["invasiveness_max"] <= target.invasiveness


@dataclass(frozen=True, eq=True)
class Target:
    """The accuracy a recommendation must reach: force error against the model (median over each
    S-curve's points, and max) and max|F_nf| [N]."""

    median: float = TARGET_MEDIAN
    max: float = TARGET_MAX
    invasiveness: float = 0.01


# the first pass asks the prediction for this fraction of each target (median, max, invasiveness)
PREDICTION_MARGIN = Target(1.0, 1.0, 1.0 / 3.0)


def search_frequencies(config) -> list[float]:
    freqs = config.experiment.frequency_list
    if len(freqs) <= SEARCH_FREQUENCIES:
        return list(freqs)
    pick = np.unique(np.linspace(0, len(freqs) - 1, SEARCH_FREQUENCIES).round().astype(int))
    return [freqs[j] for j in pick]


def with_settings(config, s: Settings):
    """The config with the design's gains, LMS step and steady-state test."""
    strategy = config.strategy.model_copy(update={"lms_step": s.lms_step, "interval_periods": s.interval_periods,
                                                   "buffer_periods": s.buffer_periods,
                                                   "lms_extrapolation": s.lms_extrapolation,
                                                   "first_point_periods": s.first_point_periods})
    controller = config.controller.model_copy(update={"kd": s.kd, "kp": s.kp})
    return config.model_copy(update={"strategy": strategy, "controller": controller})


def simulate(config, frequency_hz: float, strategy: str) -> dict:
    """One S-curve on the simulated rig, scored against the model (what --verify prints)."""
    from ..reference.scoring import score_scurve
    from ..reference.harmonic_balance import Model
    from ..strategies import get

    # on the simulated rig even where the config names a target (the rehearsal, not the rig)
    cfg = config.with_strategy(strategy).model_copy(update={"target": None})
    s = get(strategy).run(cfg, frequency_hz)
    err = score_scurve(Model.from_config(cfg), s)[0] if s.points else np.array([np.inf])
    return {"status": s.status, "points": s.points, "experiment_time_s": s.experiment_time_s,
            "periods_per_point": s.experiment_time_s * frequency_hz / max(s.points, 1),
            "invasiveness_max": float(s.invasiveness.max()) if s.points else math.inf,
            "force_error_median": float(np.median(err)), "force_error_max": float(np.max(err))}


def fastest_waits(contexts: dict, kd: float, kp: float, mu: float, target: Target, waits) -> Optional[Candidate]:
    """The candidate with the shortest (interval, buffer) of ``waits`` whose prediction meets the
    target at (kd, kp, mu), or None."""
    for interval, buffer in sorted(waits, key=lambda w: (w[0], -w[1])):
        s = Settings(float(kd), float(kp), float(mu), int(interval), int(buffer))
        cand = Candidate(s, {f: predict(ctx, s, "stepped") for f, ctx in contexts.items()})
        if cand.meets(target):
            return cand
    return None


def first_point_wait(loop, frequencies, mu: float) -> int:
    """first_point_periods: FIRST_WAIT_TAUS of the slowest LMS weights' e-folding time (harmonics
    0 and 2..H) at the frequencies, in periods."""
    slowest = 0.0
    for f in frequencies:
        tau = time_constants(loop, f, mu)[1]
        slowest = max(slowest, float(np.max(np.delete(tau, 1)[np.isfinite(np.delete(tau, 1))], initial=0.0)))
    return int(math.ceil(FIRST_WAIT_TAUS * slowest))


def _round(value: float, digits: int, up: bool) -> float:
    """``value`` to ``digits`` significant figures, rounded up or down (a setting a user can type,
    on the safe side of the margin it comes from)."""
    if value <= 0 or not math.isfinite(value):
        return value
    scale = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    n = (math.ceil if up else math.floor)(value / scale - 1e-9 * (1 if up else -1))
    return float(f"{n * scale:.{digits}g}")


def recommend(config, designs: dict, contexts: dict, target: Target, progress=None, bounds=None) -> tuple:
    """(the recommended Candidate or None, every candidate tried, a note): the least predicted
    time among settings within the margins whose prediction meets the target, confirmed by
    simulating it at the search frequencies (the first confirmed in order of predicted time)."""
    freqs = list(contexts)
    kd_unfold = max(designs[f].kd_min_one_to_one for f in freqs)
    kd_bound = min(designs[f].kd_stable[1] for f in freqs)
    kd_hi = KD_STABLE_MARGIN * kd_bound
    kd_lo = max(KD_UNFOLD_MARGIN * kd_unfold, 1e-3 * kd_hi)
    if not (math.isfinite(kd_hi) and kd_lo < kd_hi):
        return None, [], (f"no kd satisfies both margins: twice the unfolding bound is {KD_UNFOLD_MARGIN * kd_unfold:.4g} "
                          f"N s/m, half the stable bound {kd_hi:.4g} N s/m")
    kds = [_round(v, 3, up=(j == 0)) for j, v in enumerate(np.geomspace(kd_lo, kd_hi, SEARCH_KD))]
    kds[-1] = min(kds[-1], _round(kd_hi, 3, up=False))
    if kd_lo <= config.controller.kd <= kd_hi:
        kds.append(float(config.controller.kd))
    kp = float(config.controller.kp)
    base = Loop.from_config(config)
    s_cfg = config.strategy
    waits = sorted(set(SEARCH_WAITS) | {(s_cfg.interval_periods, min(s_cfg.buffer_periods, s_cfg.interval_periods))})
    candidates = []
    secant = []   # lms_extrapolation candidates: their time predicted, their accuracy taken from the simulation
    for n, kd in enumerate(sorted(set(kds))):
        loop = base.with_gains(kd=kd)
        bound = min(min(lms_bounds(loop, contexts[f].scm, BOUND_PERIODS, BOUND_ORBITS)[:2]) for f in freqs)
        if bounds is not None:
            bounds[float(kd)] = bound
        if progress is not None:
            progress(f"searching kd = {kd:.4g} N s/m ({n + 1} of {len(set(kds))}): mu bound {bound:.3g}")
        if bound <= 0.0:
            continue
        for fraction in SEARCH_MU:
            mu = _round(MU_MARGIN * bound * fraction, 2, up=False)
            feasible_here = 0
            for interval, buffer in sorted(waits, key=lambda w: (w[0], -w[1])):
                s = Settings(float(kd), kp, float(mu), int(interval), int(buffer))
                cand = Candidate(s, {f: predict(contexts[f], s, "stepped") for f in freqs})
                candidates.append(cand)
                feasible_here += cand.meets(target)
                if feasible_here >= 2:  # the fastest and one fallback: longer waits only cost time
                    break
            first = first_point_wait(loop, freqs, mu)
            for interval, buffer in SEARCH_WAITS_EXTRAPOLATED:
                s = Settings(float(kd), kp, float(mu), int(interval), int(buffer), True, first)
                cand = Candidate(s, {f: predict(contexts[f], s, "stepped") for f in freqs})
                candidates.append(cand)
                secant.append(cand)
    # the prediction is exact for the linear loop's part and leaves the nonlinear harmonics' LMS lag
    # up to ~4x low at large mu (README, cbc tune): candidates are first taken with margins on the
    # target, then without, and each is simulated before it is recommended
    tried = []

    def verify(cand):
        if progress is not None:
            progress(f"simulating kd = {cand.settings.kd:.4g}, mu = {cand.settings.lms_step:.3g}, "
                     f"interval {cand.settings.interval_periods}, buffer {cand.settings.buffer_periods}"
                     + (f", extrapolated weights, first points {cand.settings.first_point_periods} periods"
                        if cand.settings.lms_extrapolation else ""))
        cand.verified = {f: simulate(with_settings(config, cand.settings), f, "stepped") for f in freqs}
        tried.append(cand)
        return cand.meets(target, "verified")

    plain = None
    for margin in (PREDICTION_MARGIN, Target(1.0, 1.0, 1.0)):
        strict = Target(target.median * margin.median, target.max * margin.max, target.invasiveness * margin.invasiveness)
        feasible = sorted((c for c in candidates if c.meets(strict) and all(c is not t for t in tried)
                           and all(c is not e for e in secant)), key=lambda c: c.time_s)
        for cand in feasible[:VERIFY_CANDIDATES]:
            if verify(cand):
                plain = cand
                break
        if plain is not None:
            break
    # the secant's candidates, shortest waits first while they can still beat the plain one, at two
    # anchors: the plain one's gains and step, and the configured kd at its largest step searched
    anchors = []
    if plain is not None:
        anchors.append((plain.settings.kd, plain.settings.lms_step))
    configured = [c for c in secant if c.settings.kd == float(config.controller.kd)]
    if configured:
        top = max(c.settings.lms_step for c in configured)
        anchors.append((float(config.controller.kd), top))
    if not anchors and secant:
        fastest = min(secant, key=lambda c: c.time_s).settings
        anchors.append((fastest.kd, fastest.lms_step))
    limit = sum(r["experiment_time_s"] for r in plain.verified.values()) if plain is not None else math.inf
    found = None
    for kd0, mu0 in dict.fromkeys(anchors):
        pool = [c for c in secant if c.settings.kd == kd0 and c.settings.lms_step == mu0]
        for cand in sorted(pool, key=lambda c: (c.settings.interval_periods, -c.settings.buffer_periods)):
            if cand.time_s >= limit:
                break
            if verify(cand):
                found, limit = cand, sum(r["experiment_time_s"] for r in cand.verified.values())
                break
    if found is not None:
        return found, candidates, ""
    if plain is not None:
        return plain, candidates, ""
    if not tried:
        return None, candidates, ("no setting within the margins is predicted to reach the target (longest waits "
                                  f"tried: interval {max(w[0] for w in waits)} periods)")
    best = min(tried, key=lambda c: c.summary("verified")["force_error_max"])
    return best, candidates, ("the predicted settings did not reach the target when simulated; the most accurate "
                              "simulated one is shown")
