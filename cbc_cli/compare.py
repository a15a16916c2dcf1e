"""``cbc compare``: the strategies side by side on one config, scored against the model (Table 4).

Each strategy runs on the config's frequencies with the config's other settings; every
S-curve is scored against the harmonic-balance S-curve of the model at its identified X_f.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .analysis.bisect import log_bisect
from .progress import mmss
from .reference.harmonic_balance import Model
from .reference.scoring import REFERENCE_HARMONICS, model_at, score_scurve  # noqa: F401 (re-exported)
from .results import duration_text

# the paper's Table 4: time [s] to identify the S-curve at 83.25 Hz on the rig
PAPER_TABLE4_S = {"swept": 13.0, "uncorrected": 17.0, "stepped": 18.0, "offline": 32.0}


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
    stability: object = None      # a StabilityScore when the runs estimated stability from data


LABEL_MARGIN = 0.01   # points whose model |mu| is within this of 1 are not scored for their label


@dataclass
class StabilityScore:
    """Stability from data against the model's Floquet multipliers of the same measured orbits."""

    points: int
    estimated: int
    scored: int            # points whose model |mu| is more than LABEL_MARGIN from 1
    right: int             # ... labelled as the model labels them
    error_median: float    # | |mu| estimated - |mu| model | of the dominant multiplier, estimated points
    error_p90: float

    def text(self) -> str:
        return (f"stability from data: {self.estimated} of {self.points} points estimated, labels right at "
                f"{self.right} of {self.scored} (model |mu| more than {LABEL_MARGIN:g} from 1), dominant |mu| error "
                f"{self.error_median:.4f} median, {self.error_p90:.4f} 90th percentile")


def score_stability(model: Model, runs) -> "StabilityScore | None":
    """Score the runs' stability_from_data / floquet_multipliers (S-curves or curves) against the
    model's multipliers of each measured orbit (its variational equation over one period,
    harmonic_balance.floquet_multipliers); None when no run has the estimate."""
    from .reference.harmonic_balance import floquet_multipliers

    points = estimated = scored = right = 0
    errors = []
    for run in runs:
        labels = getattr(run, "stable_from_data", None)
        if labels is None:
            continue
        freqs = np.broadcast_to(np.asarray(run.frequency_hz, dtype=float), (len(labels),))
        for j, label in enumerate(labels):
            points += 1
            true = float(np.max(np.abs(floquet_multipliers(model, run.response_harmonics[j], run.force_harmonics[j],
                                                           2.0 * math.pi * freqs[j]))))
            if label >= 0:
                estimated += 1
                errors.append(abs(float(np.nanmax(np.abs(run.floquet_multipliers[j]))) - true))
            if abs(true - 1.0) > LABEL_MARGIN:
                scored += 1
                right += int(label == int(true <= 1.0))
    if not points:
        return None
    e = np.asarray(errors) if errors else np.array([np.nan])
    return StabilityScore(points, estimated, scored, right, float(np.median(e)), float(np.percentile(e, 90)))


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
        stability=score_stability(model, curves),
    )


def run_strategy(config, strategy: str, **changes):
    """The config's S-curves by ``strategy`` (one campaign in memory, in this process), and its wall time."""
    from .campaign import run_campaign

    cfg = config.with_strategy(strategy, **changes)
    start = time.perf_counter()
    outcome = run_campaign(cfg, None, workers=1, warn=False)
    return [s for _, s in sorted(outcome.scurves.items())], time.perf_counter() - start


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
    lo, _ = log_bisect(trial, lo, hi, steps=bisections)
    e, t = seen[lo]
    return SweepRateFinding(statistic, target, lo, e, t, stepped_curve.experiment_time_s)


def markdown_table(scores, n_frequencies: int, findings=()) -> str:
    """The comparison as a Markdown table (Table 4 analogue), with the paper's times beside."""
    lines = [
        "| strategy | points | time per S-curve | total time | paper (Table 4) | max\\|F_nf\\| median [N] | max\\|F_nf\\| max [N] | F_f error median | F_f error max | \\|X3\\| error median | wall |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in scores:
        per = sc.experiment_time_s / max(n_frequencies, 1)
        paper = PAPER_TABLE4_S.get(sc.strategy)
        x3 = "-" if math.isnan(sc.x3_error_median) else f"{sc.x3_error_median:.1%}"
        lines.append(
            f"| {sc.strategy} | {sc.points} | {mmss(per)} ({per:.1f} s) | {mmss(sc.experiment_time_s)} | "
            f"{mmss(paper) if paper else '-'} | {sc.invasiveness_median:.3g} | {sc.invasiveness_max:.3g} | "
            f"{sc.force_error_median:.2%} | {sc.force_error_max:.2%} | {x3} | {duration_text(sc.wall_time_s)} |"
        )
    stab = [sc for sc in scores if sc.stability is not None]
    if stab:
        lines += ["", "| strategy | stability estimated | labels right (model \\|mu\\| > 0.01 from 1) | dominant \\|mu\\| error median | 90th percentile |",
                  "|---|---|---|---|---|"]
        for sc in stab:
            st = sc.stability
            lines.append(f"| {sc.strategy} | {st.estimated} / {st.points} | {st.right} / {st.scored} | "
                         f"{st.error_median:.4f} | {st.error_p90:.4f} |")
    for f in findings or ():
        lines.append("")
        lines.append(
            f"Swept CBC matches stepped CBC's {f.statistic} force error ({f.target_error:.2%}) up to a sweep rate of "
            f"{f.sweep_rate:.3g} m/s, where one S-curve takes {f.experiment_time_s:.1f} s against stepped's "
            f"{f.stepped_time_s:.1f} s (ratio {f.experiment_time_s / f.stepped_time_s:.2f})."
        )
    return "\n".join(lines)


# ----------------------------------------------------------------------------- one FRC, several routes

FRC_ROUTES = ("arclength", "pll", "manifold")


# the settings of the shipped beam configs of each route (configs/beam-cubic-{arclength,pll}.yaml)
ROUTE_SETTINGS = {
    "arclength": {"lms_step": 5.0e-3, "interval_periods": 5, "buffer_periods": 5, "tol_convergence": 2.0e-7},
    "pll": {"lms_step": 0.02, "interval_periods": 2, "buffer_periods": 5, "tol_convergence": 1.0e-7},
}


def available_frc_routes() -> list[str]:
    """The routes of FRC_ROUTES this build can run (a curve strategy registered, or the manifold)."""
    from .strategies import CURVES

    return [r for r in FRC_ROUTES if r == "manifold" or r in CURVES]
MANIFOLD_FREQUENCIES = 16   # the paper's manifolds had 16-17 S-curves across the span
MANIFOLD_POINTS = 50        # ... of about 50 points each (Table 3's h = 1e-5 m on the beam)


@dataclass
class RouteScore:
    """One route to the FRC at constant force, scored against the model."""

    route: str
    status: str
    points: int
    unstable: int
    experiment_time_s: float
    wall_time_s: float
    peak_error: float             # X_f peak against the model's, relative
    fold_error_hz: float          # largest |f_fold - f_fold,model| over the model's folds (nan: none matched)
    force_error_median: float     # |F_HB(f, X_f) / F0 - 1| over the points
    force_error_max: float
    curve: object = None          # Curve (arclength, pll) or the manifold's FRC
    scurves: dict = field(default_factory=dict)


def frc_span(config) -> tuple[float, float]:
    """The frequency span [Hz] of an FRC comparison: arclength's [f_start, f_end]; for a pll
    config, from its lock frequency to where the model's FRC ends (1 % beyond its range)."""
    freqs = config.experiment.frequency_list
    if len(freqs) == 2:
        return min(freqs), max(freqs)
    return 0.95 * freqs[0], 1.15 * freqs[0]


def route_config(config, route: str, span, model_curve):
    """The config a route runs: the strategy's settings carried over where they apply."""
    from .config import parse_config

    d = config.resolved()
    s = {k: v for k, v in d["strategy"].items() if v is not None}
    force = config.strategy.force_amplitude
    common = {k: s[k] for k in ("interval_periods", "buffer_periods", "tol_convergence", "lms_step", "max_points")
              if k in s}
    own = "arclength" if route == "manifold" else route    # the CBC routes share the CBC loop's settings
    if config.strategy.type != own:
        # a route's own settings where the config is another's: the LMS step of a PLL's phase
        # detector (0.02) would make the CBC loop's LMS unstable, and CBC's is slow for a PLL
        common = {**{k: v for k, v in common.items() if k == "max_points"}, **ROUTE_SETTINGS[own]}
        s = {**s, **ROUTE_SETTINGS[own]}
    if route == "arclength":
        d["strategy"] = {**{k: v for k, v in s.items() if not k.startswith("phase_") and k != "pll_kp" and
                            k != "pll_ki"}, "type": "arclength", "force_amplitude": force}
        d["experiment"]["frequencies"] = list(span)
    elif route == "pll":
        d["strategy"] = {**common, "type": "pll", "force_amplitude": force,
                         "phase_start": s.get("phase_start", 10.0), "phase_stop": s.get("phase_stop", 170.0),
                         "phase_step": s.get("phase_step", 2.0)}
        below = model_curve.frequency_hz[np.argmin(np.abs(model_curve.phase_lag_deg - d["strategy"]["phase_start"]))]
        d["experiment"]["frequencies"] = [float(below)]
    else:  # the manifold route: stepped S-curves across the span, up to 10 % above the model's peak
        top = 1.1 * float(model_curve.response_amplitude.max())
        d["strategy"] = {k: v for k, v in common.items() if k != "max_points"}
        d["strategy"].update({"type": "stepped", "amplitude_start": top / MANIFOLD_POINTS, "amplitude_stop": top,
                              "amplitude_step": top / MANIFOLD_POINTS})
        d["experiment"]["frequencies"] = {"start": span[0], "stop": span[1], "num": MANIFOLD_FREQUENCIES}
    d.pop("output", None)
    return parse_config(d)


def _forcing_errors(model, frequency_hz, amplitude, force):
    from .reference.harmonic_balance import scurve_force

    hb = np.array([scurve_force(model, f, [x])[0] for f, x in zip(frequency_hz, amplitude)])
    return np.abs(hb / force - 1.0)


def _fold_error(measured, model_folds) -> float:
    measured = np.sort(np.asarray(measured, dtype=float))
    if not model_folds.size or measured.size != model_folds.size:
        return float("nan")
    return float(np.max(np.abs(measured - np.sort(model_folds))))


def run_frc_route(config, route: str, span, model_curve, workers: int = 1) -> RouteScore:
    """Measure the FRC at the config's force by one route and score it against the model FRC."""
    from .reference.harmonic_balance import turning_points

    model = Model.from_config(config)
    force = config.strategy.force_amplitude
    cfg = route_config(config, route, span, model_curve)
    model_folds = model_curve.frequency_hz[turning_points(model_curve.frequency_hz)]
    peak = float(model_curve.response_amplitude.max())
    start = time.perf_counter()
    scurves = {}
    if route in ("arclength", "pll"):
        from .campaign import run_campaign

        curve = run_campaign(cfg, None, warn=False).curves[0]
        wall = time.perf_counter() - start
        f, x, stable, status, exp = (curve.frequency_hz, curve.response_amplitude, curve.stable, curve.status,
                                     curve.experiment_time_s)
        folds = (curve.folds or {}).get("frequency_hz", [])
        if route == "pll":  # a phase-locked FRC's folds: where its frequency turns back
            folds = f[turning_points(f)] if f.size > 2 else []
    else:
        from .campaign import run_campaign
        from .manifold import run_manifold
        from .store import Results

        scurves = dict(sorted(run_campaign(cfg, None, workers=1, warn=False).scurves.items()))
        report = run_manifold(Results(cfg.to_yaml(), scurves), [force])
        wall = time.perf_counter() - start
        curve = report.frcs[0]
        f, x, stable = curve.frequency_hz, curve.response_amplitude, curve.stable
        status = "complete" if all(s.status == "complete" for s in scurves.values()) else "diverged"
        exp = sum(s.experiment_time_s for s in scurves.values())
        folds = curve.folds()[0]
    err = _forcing_errors(model, f, x, force) if len(f) else np.array([np.nan])
    return RouteScore(route=route, status=status, points=int(len(f)), unstable=int(np.sum(~np.asarray(stable))),
                      experiment_time_s=float(exp), wall_time_s=wall,
                      peak_error=float(np.max(x) / peak - 1.0) if len(x) else float("nan"),
                      fold_error_hz=_fold_error(folds, model_folds), force_error_median=float(np.median(err)),
                      force_error_max=float(np.max(err)), curve=curve, scurves=scurves)


def frc_markdown_table(scores, force: float, span) -> str:
    """The FRC routes side by side (experiment time, accuracy against the model, unstable points)."""
    lines = [
        f"FRC at {force:g} N across [{span[0]:g}, {span[1]:g}] Hz, scored against harmonic balance:",
        "",
        "| route | status | points | unstable points | experiment time | peak error | fold error [Hz] | "
        "forcing error median | forcing error max | wall |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in scores:
        fold = "-" if math.isnan(sc.fold_error_hz) else f"{sc.fold_error_hz:.3f}"
        lines.append(
            f"| {sc.route} | {sc.status} | {sc.points} | {sc.unstable} | {mmss(sc.experiment_time_s)} "
            f"({sc.experiment_time_s:.1f} s) | {sc.peak_error:+.2%} | {fold} | {sc.force_error_median:.2%} | "
            f"{sc.force_error_max:.2%} | {duration_text(sc.wall_time_s)} |")
    lines.append("")
    lines.append("Forcing error: the model's (harmonic balance) forcing at each measured (f, X_f) against the "
                 "force held; the manifold route's points are its GP slice.")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- the comparison's file


def save_comparison(config, out, scores, curves, table: str):
    """cbc compare's results file for S-curve strategies: every strategy's S-curves, /compare/<strategy>
    with its scores, the table as Markdown (also beside the file as .md, whose path is returned)."""
    from .store import Results, replace_groups, write_results

    out.parent.mkdir(parents=True, exist_ok=True)
    write_results(out, Results(config.to_yaml(), curves))
    groups, index = {}, 0
    for sc in scores:
        n = len(sc.scurves)
        groups[f"compare/{sc.strategy}"] = {"attrs": {
            "scurves": np.arange(index, index + n), "experiment_time_s": sc.experiment_time_s,
            "force_error_median": sc.force_error_median, "force_error_max": sc.force_error_max,
            "invasiveness_median": sc.invasiveness_median, "invasiveness_max": sc.invasiveness_max}}
        index += n
    groups["compare"] = {"attrs": {"table_markdown": table}}
    replace_groups(out, groups)
    md = out.with_suffix(".md")
    md.write_text(f"# {config.name}: strategy comparison\n\n{table}\n")
    return md


def save_frc_comparison(config, out, scores, force: float, table: str):
    """cbc compare's results file for an FRC config: each measured route's curve, the manifold route's
    S-curves and slice, /compare/<route> with its scores, the table (also beside it as .md, returned)."""
    from .store import ResultsWriter, replace_groups, write_frc

    out.parent.mkdir(parents=True, exist_ok=True)
    writer = ResultsWriter(out, config.to_yaml())
    measured = [sc for sc in scores if sc.route != "manifold"]
    for j, sc in enumerate(measured):
        writer.commit_curve(sc.curve, j)
    for sc in scores:
        if sc.route == "manifold":
            for i, measured_scurve in sc.scurves.items():
                writer.commit(i, measured_scurve)
    writer.finish()
    manifold = [sc for sc in scores if sc.route == "manifold"]
    if manifold:  # the manifold's slice beside the measured curves, as cbc manifold writes it
        write_frc(out, [(force, manifold[0].curve)], first=len(measured))
    scurve_index = {sc.route: np.array(sorted(sc.scurves), dtype=int) for sc in scores if sc.route == "manifold"}
    groups = {f"compare/{sc.route}": {"attrs": {
        **({"scurves": scurve_index[sc.route]} if sc.route in scurve_index else {}),
        "experiment_time_s": sc.experiment_time_s, "points": sc.points, "unstable_points": sc.unstable,
        "peak_error": sc.peak_error, "fold_error_hz": sc.fold_error_hz,
        "force_error_median": sc.force_error_median, "force_error_max": sc.force_error_max}} for sc in scores}
    groups["compare"] = {"attrs": {"table_markdown": table}}
    replace_groups(out, groups)
    md = out.with_suffix(".md")
    md.write_text(f"# {config.name}: routes to the FRC\n\n{table}\n")
    return md


def score_file_stability(config, results) -> str:
    """cbc reference --score-stability: the file's stability from data against the model's, as text."""
    from .reference.harmonic_balance import Model
    from .store import ResultsError, read_curves, read_results

    res = read_results(results, require_scurves=False)
    runs = [s for _, s in sorted(res.scurves.items())] + list(read_curves(results).values())
    got = score_stability(Model.from_config(config), runs)
    if got is None:
        raise ResultsError(f"{results}: no stability from data to score (run with a stability: section)")
    return got.text()

