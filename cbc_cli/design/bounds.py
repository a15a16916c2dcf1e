"""The loop's bounds at one frequency (``cbc tune``): the stable intervals of kd and kp, Re S at
the harmonics, the LMS step's bound and time constants, the Floquet multipliers along the S-curve."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .sampled import Loop, largest_stable_step, monodromy, stable_interval
from .scurve import ORBIT_POINTS, ModelScurve, kd_min_one_to_one, orbits
from .predict import Settings, context, predict

# -- per frequency


@dataclass
class FrequencyDesign:
    """The design figures at one frequency (cbc tune --json: docs/reference/json.md)."""

    frequency_hz: float
    kd_min_one_to_one: float
    kd_stable: tuple
    kp_stable: tuple
    lms_step_max: float                # small amplitude (the linear plant)
    lms_step_max_scurve: float         # the least along the S-curve's orbits
    lms_step_max_at: float             # ... at this response amplitude [m]
    lms_monodromy_exact: bool          # a whole number of samples spans the monodromy's periods
    lms_monodromy_frequency_hz: float  # the frequency the monodromy was taken at
    lms_stable: bool
    re_s: list
    lms_time_constants_periods: list
    floquet_max: float                 # largest multiplier per period of the PD loop along the S-curve
    reference_one_to_one: bool
    predicted: dict = field(default_factory=dict)
    note: str = ""

    def as_json(self) -> dict:
        def num(v):
            return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else round(float(v), 6)

        return {
            "frequency_hz": self.frequency_hz,
            "kd_min_one_to_one": num(self.kd_min_one_to_one),
            "kd_stable": [num(v) for v in self.kd_stable],
            "kp_stable": [num(v) for v in self.kp_stable],
            "lms_step_max": num(min(self.lms_step_max, self.lms_step_max_scurve)),
            "lms_step_max_small_amplitude": num(self.lms_step_max),
            "lms_step_max_along_scurve": num(self.lms_step_max_scurve),
            "lms_step_max_at_response_amplitude": num(self.lms_step_max_at),
            "lms_monodromy_exact": self.lms_monodromy_exact,
            "lms_monodromy_frequency_hz": num(self.lms_monodromy_frequency_hz),
            "lms_stable": self.lms_stable,
            "re_s": [num(v) for v in self.re_s],
            "lms_time_constants_periods": [num(v) for v in self.lms_time_constants_periods],
            "floquet_max_multiplier": num(self.floquet_max),
            "reference_one_to_one": self.reference_one_to_one,
            "predicted_time_s": {k: num(p.experiment_time_s) for k, p in self.predicted.items()},
            "predicted": {k: p.as_dict() for k, p in self.predicted.items()},
            **({"note": self.note} if self.note else {}),
        }


def sensitivity_real_parts(loop: Loop, frequencies_hz) -> np.ndarray:
    """Re S(k w) = Re(1 - T(k w)) for k = 0..H at each frequency [Hz], (n, H+1), in one batched
    solve: the LMS follows harmonic k >= 2 (and the mean) only where it is > 0."""
    ks = np.arange(loop.harmonics + 1)
    return (1.0 - loop.transfer(np.outer(np.atleast_1d(frequencies_hz), ks) * 2.0 * math.pi)).real


def time_constants(loop: Loop, frequency_hz: float, lms_step: float):
    """(Re S(k w) for k = 0..H, averaged e-folding times of each harmonic's LMS weights [periods])."""
    ks = np.arange(loop.harmonics + 1)
    re = sensitivity_real_parts(loop, frequency_hz)[0]
    samples_per_period = 1.0 / (loop.dt * frequency_hz)
    tau = np.empty(ks.size)
    tau[0] = 1.0 / (lms_step * re[0]) if re[0] > 0 else math.inf
    tau[1] = 2.0 / lms_step
    for k in ks[2:]:
        tau[k] = 2.0 / (lms_step * re[k]) if re[k] > 0 else math.inf
    re_out = re.copy()
    re_out[1] = 1.0  # the fundamental weights are not fed back: S = 1 for them
    return re_out, tau / samples_per_period


def lms_bounds(loop: Loop, scm: ModelScurve, max_periods: Optional[int] = None, count: int = ORBIT_POINTS):
    """(mu_max at small amplitude, least mu_max along the S-curve, at which X_f, exact, frequency used)."""
    from .sampled import MAX_PERIODS_PER_MONODROMY, commensurate

    mp = max_periods or MAX_PERIODS_PER_MONODROMY
    f = scm.frequency_hz
    small = largest_stable_step(loop, f, max_periods=mp)
    least, at = math.inf, math.nan
    for amplitude, orbit in orbits(scm, loop.kp, loop.kd, count):
        mu = largest_stable_step(loop, f, orbit=orbit, max_periods=mp, guess=small)
        if mu < least:
            least, at = mu, amplitude
    span = commensurate(f, 1.0 / loop.dt, mp)
    return small, least, at, span.exact, span.frequency_hz


def floquet_along(loop: Loop, scm: ModelScurve, count: int = ORBIT_POINTS) -> float:
    """The largest Floquet multiplier per period of the sampled PD loop about the S-curve's orbits."""
    worst = 0.0
    for _, orbit in orbits(scm, loop.kp, loop.kd, count):
        worst = max(worst, float(np.max(monodromy(loop, scm.frequency_hz, 0.0, orbit)[0])))
    return worst


def settings_of(config) -> Settings:
    s = config.strategy
    return Settings(float(config.controller.kd), float(config.controller.kp), float(config.lms_step),
                    int(s.interval_periods), int(s.buffer_periods), bool(s.lms_extrapolation), int(s.first_point_periods))


def design_frequency(config, frequency_hz: float, scm: Optional[ModelScurve] = None) -> FrequencyDesign:
    ctx = context(config, frequency_hz, scm)
    loop = ctx.loop
    scm = ctx.scm
    kd_stable = stable_interval(loop, "kd") or (math.nan, math.nan)
    kp_stable = stable_interval(loop, "kp") or (math.nan, math.nan)
    small, least, at, exact, f_used = lms_bounds(loop, scm)
    re, tau = time_constants(loop, frequency_hz, config.lms_step)
    mu = config.lms_step
    s = settings_of(config)
    design = FrequencyDesign(
        frequency_hz=float(frequency_hz),
        kd_min_one_to_one=kd_min_one_to_one(scm, loop.kp),
        kd_stable=tuple(kd_stable), kp_stable=tuple(kp_stable),
        lms_step_max=small, lms_step_max_scurve=least, lms_step_max_at=at,
        lms_monodromy_exact=exact, lms_monodromy_frequency_hz=f_used,
        lms_stable=bool(mu < min(small, least) and np.all(re > 0)),
        re_s=list(re), lms_time_constants_periods=list(tau),
        floquet_max=floquet_along(loop, scm),
        reference_one_to_one=bool(np.all(np.diff(scm.reference_amplitude(loop.kp, loop.kd)) > 0)),
        note=scm.note,
    )
    if loop.spectral_radius() < 1.0:  # an unstable loop has no S-curve to predict
        design.predicted = {name: predict(ctx, s, name) for name in ("stepped", "offline")}
    else:
        design.note = (design.note + "; " if design.note else "") + "the configured loop is unstable: no prediction"
    return design
