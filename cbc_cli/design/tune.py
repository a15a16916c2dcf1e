"""``cbc tune``: the CBC controller and the adaptive filter designed from the model, before the test.

For each frequency of a config, over its amplitude range (section 4.1 of the paper left this open):

- **Unfolding.** With the higher harmonics non-invasive the controller's fundamental is the
  forcing, F = G (X* - X) with G = kp + i w kd in the phasor z = X_s + i X_c of each harmonic
  (eq. 9), so the harmonic-balance S-curve F(X) gives the reference amplitude
  X*_f(X) = |X + F(X)/G|; the S-curve is one-to-one in X*_f where X*_f grows with X. The smallest
  kd for which it does over the config's range is ``kd_min_one_to_one`` (Fig. 4).
- **Stability.** The interval of kd (and kp) for which the sampled linear loop is stable
  (design.sampled), and the Floquet multipliers of the sampled loop about the model's orbits
  along the S-curve, open-loop-unstable ones included.
- **The LMS in the loop.** The largest stable step mu (the monodromy of plant + delay line +
  LMS weights over a whole number of samples), at small amplitude and about the orbits along
  the S-curve; the averaged e-folding time of each harmonic's weights, 1/(mu Re S(0)) samples
  for the mean, 2/mu for the fundamental, 2/(mu Re S(k w)) for k >= 2, S = 1 - T (docs/reference/json.md).
- **Prediction.** The waits per point for stepped and offline CBC, from the loop's decay, the
  LMS lag (each step moves the harmonics the LMS must follow: their error decays as
  exp(-mu S n / 2) and leaves X_k off by T e), the corrections offline needs (each multiplies the
  invasiveness by |T(k w)|) and white noise (the steady-state test's closed-form pass
  probability); the invasiveness left at each accepted point, F_k = G_k S_k e_k, and the force
  error it causes, by the harmonic-balance sensitivity of the fundamental force to the
  non-fundamental forcing at the orbit.
- **Recommendation.** kd, kp, lms_step, interval/buffer that reach the accuracy target in the
  least predicted time within the margins (kd at most half its stable bound and at least twice
  the unfolding bound, mu at most a third of its bound along the whole S-curve).

The concerns have modules of their own: ``scurve`` (the model's S-curve), ``bounds`` (the loop's
bounds per frequency), ``predict`` (waits and accuracy), ``recommend`` (the search), ``checks``
(before a run); this module is the report and the entry point, and names them all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional


from .bounds import FrequencyDesign, design_frequency, lms_bounds, sensitivity_real_parts, settings_of, time_constants
from .checks import configured_warnings
from .predict import Settings, context, predict
from .recommend import (KD_STABLE_MARGIN, KD_UNFOLD_MARGIN, MU_MARGIN, SEARCH_MU, Candidate, Target, recommend,
                        search_frequencies, simulate, with_settings)
from .sampled import Loop
from .scurve import kd_min_one_to_one, model_scurve

__all__ = ["KD_STABLE_MARGIN", "KD_UNFOLD_MARGIN", "MU_MARGIN", "SEARCH_MU", "Candidate", "FrequencyDesign", "Settings",
           "Target", "TuneReport", "configured_warnings", "context", "design_frequency", "kd_min_one_to_one",
           "model_scurve", "predict", "sensitivity_real_parts", "settings_of", "simulate", "time_constants", "tune",
           "with_settings"]


# ----------------------------------------------------------------------------- the whole config


@dataclass
class TuneReport:
    config: object
    designs: dict                        # frequency -> FrequencyDesign
    recommended: Optional[Candidate]
    candidates: list
    target: Target
    warnings: list
    note: str = ""
    verification: dict = field(default_factory=dict)   # strategy -> frequency -> simulate()
    bounds: dict = field(default_factory=dict)         # kd searched -> least mu bound at the search frequencies
    contexts: dict = field(default_factory=dict)       # the search frequencies' prediction contexts
    recommended_bound: float = math.nan                # mu bound at the recommended kd, every frequency, whole S-curve

    def as_json(self) -> dict:
        out = {"frequencies": [self.designs[f].as_json() for f in sorted(self.designs)],
               "configured": {"kd": self.config.controller.kd, "kp": self.config.controller.kp,
                              "lms_step": self.config.lms_step,
                              "interval_periods": self.config.strategy.interval_periods,
                              "buffer_periods": self.config.strategy.buffer_periods,
                              "lms_extrapolation": self.config.strategy.lms_extrapolation,
                              "first_point_periods": self.config.strategy.first_point_periods},
               "target": {"force_error_median": self.target.median, "force_error_max": self.target.max,
                          "invasiveness_max": self.target.invasiveness},
               "warnings": self.warnings}
        if self.recommended is not None:
            s = self.recommended.settings
            out["recommended"] = s.as_dict()
            out["recommended_predicted"] = self.recommended.summary("predicted")
            out["recommended_verified"] = self.recommended.summary("verified")
            out["recommended_frequencies_hz"] = sorted(self.recommended.predicted)
            kd_min = max(d.kd_min_one_to_one for d in self.designs.values())
            kd_hi = min(d.kd_stable[1] for d in self.designs.values())
            out["recommended_margins"] = {
                "kd_over_unfolding_bound": round(s.kd / kd_min, 4) if kd_min > 0 else None,
                "kd_over_stable_bound": round(s.kd / kd_hi, 4),
                "lms_step_max": round(self.recommended_bound, 6),
                "lms_step_over_its_bound": round(s.lms_step / self.recommended_bound, 4)
                if self.recommended_bound > 0 else None}
        if self.note:
            out["note"] = self.note
        if self.verification:
            out["verification"] = {k: {str(f): v for f, v in rows.items()} for k, rows in self.verification.items()}
        return out


def scurve_warnings(config, designs: dict) -> list[str]:
    """The LMS step against its bound about the S-curve's orbits (beyond the small-amplitude check
    of :func:`configured_warnings`), and a loop that is stable but barely, along the S-curve."""
    out = []
    if config.strategy.type not in ("stepped", "swept"):
        return out
    for f, d in sorted(designs.items()):
        if 0 < d.lms_step_max_scurve <= config.lms_step < d.lms_step_max:
            out.append(f"{f:g} Hz: strategy.lms_step {config.lms_step:g} is above the LMS's bound along the S-curve, "
                       f"{d.lms_step_max_scurve:.4g} at X_f = {d.lms_step_max_at:.3g} m, by "
                       f"{config.lms_step / d.lms_step_max_scurve - 1:.1%}: the S-curve diverges part way")
    return out


def tune(config, target: Target = Target(), verify: bool = False, progress=None) -> TuneReport:
    """Every figure of ``cbc tune`` for a config (see the module docstring)."""
    designs, contexts = {}, {}
    for f in config.experiment.frequency_list:
        if progress is not None:
            progress(f"{f:g} Hz: harmonic balance, bounds, LMS, predictions")
        ctx = context(config, f)
        designs[f] = design_frequency(config, f, ctx.scm)
        contexts[f] = ctx
    warnings = configured_warnings(config, lms=True) + scurve_warnings(config, designs)
    search = {f: contexts[f] for f in search_frequencies(config)}
    bounds = {}
    rec, candidates, note = recommend(config, designs, search, target, progress, bounds)
    report = TuneReport(config, designs, rec, candidates, target, warnings, note, bounds=bounds, contexts=search)
    if rec is not None:
        loop = Loop.from_config(config).with_gains(kd=rec.settings.kd, kp=rec.settings.kp)
        report.recommended_bound = min(min(lms_bounds(loop, contexts[f].scm)[:2]) for f in designs)
    if verify:
        for strategy in ("stepped", "offline"):
            if progress is not None:
                progress(f"--verify: simulating {strategy} CBC with the configured settings")
            report.verification[strategy] = {f: simulate(config, f, strategy) for f in config.experiment.frequency_list}
    return report
