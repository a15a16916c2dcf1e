"""``cbc compare``: the strategies side by side on one config, scored against the model (Table 4).

Each strategy runs on the config's frequencies with the config's other settings; every
S-curve is scored against the harmonic-balance S-curve of the model at its identified X_f.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .progress import mmss
from .reference.harmonic_balance import Model, scurve

# the paper's Table 4: time [s] to identify the S-curve at 83.25 Hz on the rig
PAPER_TABLE4_S = {"swept": 13.0, "uncorrected": 17.0, "stepped": 18.0, "offline": 32.0}
REFERENCE_HARMONICS = 9  # converged to 1e-12 for the cubic (README table)


@dataclass
class StrategyScore:
    strategy: str
    scurves: list
    points: int
    experiment_time_s: float      # total over the frequencies
    wall_time_s: float
    invasiveness_median: float
    invasiveness_max: float
    force_error_median: float     # |F_f / F_model - 1|
    force_error_max: float
    x3_error_median: float        # |X3 / X3_model - 1| where |X3_model| > 1 % X_f (nan if none)
    statuses: list = field(default_factory=list)


DENSE_POINTS = 300  # longer S-curves are scored against a spline through this many model points


def model_at(model: Model, frequency_hz: float, amplitudes):
    """(F_f, |X3|) of the model at the response amplitudes [m]: harmonic balance at each, or for
    long curves a cubic spline through DENSE_POINTS solutions (smooth in X_f; error ~ h^4)."""
    amplitudes = np.asarray(amplitudes, dtype=float)
    if amplitudes.size <= DENSE_POINTS:
        ref = scurve(model, frequency_hz, amplitudes, harmonics=REFERENCE_HARMONICS)
        return ref.force_amplitude, np.hypot(ref.response_harmonics[:, 5], ref.response_harmonics[:, 6])
    from scipy.interpolate import CubicSpline

    grid = np.linspace(amplitudes.min(), amplitudes.max(), DENSE_POINTS)
    ref = scurve(model, frequency_hz, grid, harmonics=REFERENCE_HARMONICS)
    x3 = np.hypot(ref.response_harmonics[:, 5], ref.response_harmonics[:, 6])
    return CubicSpline(grid, ref.force_amplitude)(amplitudes), CubicSpline(grid, x3)(amplitudes)


def score_scurve(model: Model, s):
    """(force errors, 3rd-harmonic errors) of one S-curve against the model at its X_f."""
    force, r3 = model_at(model, s.frequency_hz, s.response_amplitude)
    err = np.abs(s.force_amplitude / force - 1.0)
    x3 = np.hypot(s.response_harmonics[:, 5], s.response_harmonics[:, 6]) if s.response_harmonics.shape[1] > 6 else None
    if x3 is None:
        return err, np.zeros(0)
    sel = r3 > 0.01 * s.response_amplitude
    return err, np.abs(x3[sel] / r3[sel] - 1.0)


def score(model, strategy, curves, wall) -> StrategyScore:
    errs, x3s = [], []
    for s in curves:
        if s.points:
            e, x3 = score_scurve(model, s)
            errs.append(e)
            x3s.append(x3)
    err = np.concatenate(errs) if errs else np.array([np.nan])
    x3 = np.concatenate(x3s) if x3s else np.zeros(0)
    inv = np.concatenate([s.invasiveness for s in curves if s.points]) if errs else np.array([np.nan])
    return StrategyScore(
        strategy=strategy, scurves=curves, points=sum(s.points for s in curves),
        experiment_time_s=sum(s.experiment_time_s for s in curves), wall_time_s=wall,
        invasiveness_median=float(np.median(inv)), invasiveness_max=float(np.max(inv)),
        force_error_median=float(np.median(err)), force_error_max=float(np.max(err)),
        x3_error_median=float(np.median(x3)) if x3.size else float("nan"),
        statuses=[s.status for s in curves],
    )


def run_strategy(config, strategy: str, **changes):
    from .tasks import run_scurve

    cfg = config.with_strategy(strategy, **changes)
    start = time.perf_counter()
    curves = [run_scurve(cfg, i) for i in range(len(cfg.experiment.frequency_list))]
    return curves, time.perf_counter() - start


@dataclass
class SweepRateFinding:
    """The fastest sweep rate at which swept CBC is as accurate as stepped CBC."""

    statistic: str          # "median" or "max" of the force error over the S-curve
    target_error: float     # stepped CBC's
    sweep_rate: float       # [m/s]
    error: float
    experiment_time_s: float
    stepped_time_s: float


def match_sweep_rate(config, stepped_curve, start_rate: float, statistic: str = "median",
                     bisections: int = 6) -> SweepRateFinding:
    """Largest eta with swept's median (or max) force error <= stepped's, at the first frequency.

    The error grows with eta (the transient lag of a ramp); bracket by doubling or halving from
    the paper's rate, then bisect in log(eta).
    """
    model = Model.from_config(config)
    one = config.model_copy(update={"experiment": config.experiment.model_copy(
        update={"frequencies": [config.experiment.frequency_list[0]]})})
    stat = np.median if statistic == "median" else np.max
    target = float(stat(score_scurve(model, stepped_curve)[0]))
    seen = {}

    def trial(rate):
        curves, _ = run_strategy(one, "swept", sweep_rate=rate)
        s = curves[0]
        e = float(stat(score_scurve(model, s)[0])) if s.points else float("inf")
        seen[rate] = (e, s.experiment_time_s)
        return e <= target

    lo = hi = start_rate
    if trial(start_rate):
        for _ in range(10):
            hi *= 2.0
            if not trial(hi):
                break
            lo = hi
    else:
        for _ in range(12):
            lo /= 2.0
            if trial(lo):
                break
            hi = lo
    for _ in range(bisections):
        mid = math.sqrt(lo * hi)
        if trial(mid):
            lo = mid
        else:
            hi = mid
    e, t = seen[lo]
    return SweepRateFinding(statistic, target, lo, e, t, stepped_curve.experiment_time_s)


def markdown_table(scores, n_frequencies: int, findings=()) -> str:
    """The comparison as a Markdown table (Table 4 analogue), with the paper's times beside."""
    lines = [
        "| strategy | points | time per S-curve | total time | paper (Table 4) | max\\|F_nf\\| median [N] | max\\|F_nf\\| max [N] | F_f error median | F_f error max | \\|X3\\| error median | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in scores:
        per = sc.experiment_time_s / max(n_frequencies, 1)
        paper = PAPER_TABLE4_S.get(sc.strategy)
        x3 = "-" if math.isnan(sc.x3_error_median) else f"{sc.x3_error_median:.1%}"
        lines.append(
            f"| {sc.strategy} | {sc.points} | {mmss(per)} ({per:.1f} s) | {mmss(sc.experiment_time_s)} | "
            f"{mmss(paper) if paper else '-'} | {sc.invasiveness_median:.3g} | {sc.invasiveness_max:.3g} | "
            f"{sc.force_error_median:.2%} | {sc.force_error_max:.2%} | {x3} | {sc.wall_time_s:.2f} |"
        )
    for f in findings or ():
        lines.append("")
        lines.append(
            f"Swept CBC matches stepped CBC's {f.statistic} force error ({f.target_error:.2%}) up to a sweep rate of "
            f"{f.sweep_rate:.3g} m/s, where one S-curve takes {f.experiment_time_s:.1f} s against stepped's "
            f"{f.stepped_time_s:.1f} s (ratio {f.experiment_time_s / f.stepped_time_s:.2f})."
        )
    return "\n".join(lines)
