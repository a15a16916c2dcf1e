"""``cbc tune`` for the phase-locked loop (pll, backbone): the lock's design, the recommended
settings, and the periods a point will take, predicted by rehearsing stretches of the curve.

The recommendation is what the strategy's defaults give a config that sets nothing
(config.strategy_defaults: the LMS phase detector settling in 0.75 periods, the steady-state
test every 2 periods, the tolerance from the largest force's linear resonant amplitude) with the
closed-form PI gains for that LMS step (strategies.pll.pi_gains).

The prediction: REHEARSED stretches of STRETCH_POINTS points spread along the curve are run on
the model (the simulated rig), each from a lock taken at the frequency the model's curve has
there (its harmonic balance: the FRC's lag, or the backbone); the first point of a stretch is
that lock from rest and is not counted, the others are steps like the run's. The periods per
point of the steps, averaged, are the prediction. A stretch that cannot lock within the wait
budget says the settings cannot work there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

REHEARSED = 4        # stretches of the curve rehearsed
STRETCH_POINTS = 3   # points per stretch (the first, a lock from rest, not counted)
PRE_RUN_FACTOR = 2.0  # before a run, settings within this factor of the recommendation are not rehearsed
TUNED_KEYS = ("lms_step", "interval_periods", "buffer_periods", "tol_convergence", "phase_tolerance",
              "pll_kp", "pll_ki")


@dataclass
class PllTune:
    design: dict                       # strategies.pll.pll_design of the configured settings
    recommended: dict                  # TUNED_KEYS -> value
    predicted_periods_per_point: float  # with the recommended settings
    configured_periods_per_point: float  # with the configured ones (nan where they cannot lock)
    stretches: list = field(default_factory=list)   # (start target, periods per point) rehearsed, recommended
    warnings: list = field(default_factory=list)

    def as_json(self) -> dict:
        def number(v):
            return None if v != v else v

        return {"pll": {**self.design, "predicted_periods_per_point": number(self.predicted_periods_per_point),
                        "configured_periods_per_point": number(self.configured_periods_per_point),
                        "recommended": self.recommended, "rehearsed": self.stretches, "warnings": self.warnings}}


def recommended_settings(config) -> dict:
    """The strategy's defaults as if none of TUNED_KEYS were set, and the PI gains for them."""
    from ..config import parse_config
    from ..strategies.pll import lock_gains

    data = config.resolved()
    for key in TUNED_KEYS:
        data["strategy"].pop(key, None)
    data["strategy"].pop("tol_convergence", None)
    bare = parse_config(data)
    s = bare.strategy
    h = s.harmonic
    m, c, _ = bare.system.mode_at(h * bare.experiment.frequency_list[0])
    kp, ki = lock_gains(c / (2.0 * m), bare.lms_step, 1.0 / bare.experiment.sample_rate, h)
    return {"lms_step": bare.lms_step, "interval_periods": s.interval_periods, "buffer_periods": s.buffer_periods,
            "tol_convergence": s.tol_convergence, "phase_tolerance": s.phase_tolerance,
            "pll_kp": float(f"{kp:.4g}"), "pll_ki": float(f"{ki:.4g}")}


def _model_frequencies(config, targets) -> list[float]:
    """The frequency [Hz] at which the model's curve reaches each target (lag of the FRC at its
    force, or the backbone's force at 90 deg): harmonic balance, interpolated."""
    from ..reference.api import reference_backbone, reference_frc, reference_harmonic_backbone

    from ..analysis.harmonics import harmonic_phase_lag_deg

    s = config.strategy
    h = s.harmonic
    f0 = config.experiment.frequency_list[0]
    m, c, k = config.system.mode_at(h * f0)
    fn = math.sqrt(k / m) / (2 * math.pi) / h
    harmonics = max(5, 2 * h + 1)
    if s.type == "pll":
        curve = reference_frc(config, s.force_amplitude, (0.7 * fn, 1.4 * fn), harmonics=harmonics, stability=False)
        lag = harmonic_phase_lag_deg(curve.response_harmonics, curve.force_harmonics, h)
        order = np.argsort(lag)
        return [float(np.interp(t[0], lag[order], curve.frequency_hz[order])) for t in targets]
    if h != 1:
        bb = reference_harmonic_backbone(config, [t[1] for t in targets], harmonics=harmonics)
        return [float(v) for v in bb.frequency_hz]
    top = s.force_amplitude if s.force_amplitude else max(s.force_start, s.force_stop)
    amp_hi = 1.5 * top / max(c * math.sqrt(k / m), 1e-300)
    bb = reference_backbone(config, (1e-3 * amp_hi, amp_hi), points=40, harmonics=harmonics)
    return [float(np.interp(t[1], bb.force_amplitude, bb.frequency_hz)) for t in targets]


def rehearse(config, stretches: int = REHEARSED):
    """[(start target, periods per point or nan)] of the stretches, and the lines of those that
    failed (one each)."""
    from ..config import parse_config
    from ..strategies import get_curve

    strategy = get_curve(config.strategy.type)
    targets = strategy.targets(config.strategy)
    n = len(targets)
    starts = sorted({int(round(v)) for v in np.linspace(0, max(n - STRETCH_POINTS, 0), stretches)})
    freqs = _model_frequencies(config, [targets[i] for i in starts])
    out, failed = [], []
    for i, f in zip(starts, freqs):
        a, b = targets[i], targets[min(i + STRETCH_POINTS - 1, n - 1)]
        if config.strategy.type == "pll":
            change = {"phase_start": a[0], "phase_stop": b[0]}
        else:
            change = {"force_start": a[1], "force_stop": b[1]}
        data = config.resolved()
        data["strategy"].update(change)
        data["experiment"]["frequencies"] = [f]
        data.pop("stability", None)
        data.pop("target", None)          # rehearsed on the simulated rig
        stretch = parse_config(data)
        curve = get_curve(config.strategy.type).run(stretch, seed=i)
        label = a[0] if config.strategy.type == "pll" else a[1]
        if curve.status != "complete" or curve.points < 2:
            out.append((label, math.nan))
            failed.append(f"at {label:g} {'deg' if config.strategy.type == 'pll' else 'N'}: {curve.message}")
            continue
        t = np.asarray(curve.time)
        out.append((label, float((t[-1] - t[0]) * curve.frequency_hz.mean() / (curve.points - 1))))
    return out, failed


def _explicit(config, rec, factor: float = 1.0) -> list:
    """The tuned keys the user set (not the strategy's chosen defaults) to values other than the
    recommendation's (by more than ``factor`` either way)."""
    s = config.strategy

    def off(k):
        v = config.lms_step if k == "lms_step" else getattr(s, k)
        if v is None or rec[k] is None:
            return False
        if isinstance(v, str) or isinstance(rec[k], str):   # tol_convergence: auto
            return v != rec[k]
        if factor > 1.0 and v > 0 and rec[k] > 0:
            return not (1.0 / factor <= v / rec[k] <= factor)
        return v != rec[k]

    return sorted(k for k in s.model_fields_set & set(TUNED_KEYS) - set(config.chosen_defaults) if off(k))


def _cannot_lock(config, rec, failure: str, predicted: float) -> str:
    keys = _explicit(config, rec)
    value = {k: config.lms_step if k == "lms_step" else getattr(config.strategy, k) for k in keys}
    which = ", ".join(f"strategy.{k} = {value[k]:g}" for k in keys)
    better = ", ".join(f"{k} = {rec[k]:g}" for k in keys)
    return (f"{which}: the rehearsal on the model did not lock within the wait budget ({failure}); {better} "
            f"would" + (f", in about {predicted:.0f} periods a point" if predicted == predicted else ""))


def configured_warnings(config) -> list[str]:
    """Before a run (cbc validate, cbc run): explicit settings of a phase-locked loop that cannot
    lock, by rehearsing two stretches of the curve on the model (only when some are set)."""
    if config.strategy.type not in ("pll", "backbone") or config.strategy.subharmonic != 1:
        return []   # (a subharmonic run holds its frequency: no lock to rehearse)
    rec = recommended_settings(config)
    if not _explicit(config, rec, PRE_RUN_FACTOR):
        return []
    _, failed = rehearse(config, stretches=2)
    return [_cannot_lock(config, rec, failed[0], math.nan)] if failed else []


def tune_pll(config) -> PllTune:
    """The design, the recommendation, its predicted periods per point and the configured ones'."""
    from ..strategies.pll import pll_design

    design = pll_design(config)
    rec = recommended_settings(config)
    recommended = config.with_strategy(config.strategy.type, **rec)
    rec_stretches, rec_failed = rehearse(recommended)
    predicted = float(np.nanmean([p for _, p in rec_stretches])) if rec_stretches else math.nan
    warnings = [f"the recommended settings did not lock {line}" for line in rec_failed]
    configured = predicted
    if _explicit(config, rec):
        conf_stretches, conf_failed = rehearse(config)
        values = [p for _, p in conf_stretches if p == p]
        configured = float(np.mean(values)) if values and not conf_failed else math.nan
        if conf_failed:
            warnings.append(_cannot_lock(config, rec, conf_failed[0], predicted))
    return PllTune(design, rec, predicted, configured, [list(p) for p in rec_stretches], warnings)
