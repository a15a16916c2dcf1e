"""The configured gains checked before a run (``cbc validate``, ``cbc run``), cheaply, the way
``cbc tune`` checks them."""

from __future__ import annotations

import math

import numpy as np

from .sampled import Loop, largest_stable_step, stable_interval
from .scurve import ModelScurve, kd_min_one_to_one
from .bounds import sensitivity_real_parts

# -- checks before a run

CHECK_FREQUENCIES = 6   # configured_warnings: the costly checks at most at this many frequencies
CHECK_POINTS = 40     # harmonic-balance points per frequency for the unfolding check of validate/run
CHECK_HARMONICS = 3   # enough for the fundamental forcing of the paper's terms (README convergence table)
CHECK_PERIODS = 4     # the LMS check's monodromy spans at most this many periods


def configured_warnings(config, lms: bool = False) -> list[str]:
    """The configured gains checked the way ``cbc tune`` checks them, cheaply (``cbc validate``
    and ``cbc run`` print these before simulating): the linear loop's stability in kd and kp,
    Re S at the harmonics the LMS follows at every frequency and, at up to CHECK_FREQUENCIES of
    them spread over the list (its ends included), the unfolding of the S-curve and the LMS step
    against its small-amplitude bound (with ``lms``, which needs the compiled kernels, the bound's
    value when the step exceeds it)."""
    from ..reference.harmonic_balance import HarmonicBalance, HarmonicBalanceError, Model

    out = []
    if config.strategy.type in ("pll", "backbone"):
        return out  # no CBC controller: a plain sine whose frequency the phase-locked loop moves
    loop = Loop.from_config(config)
    kd, kp = loop.kd, loop.kp
    if loop.spectral_radius() >= 1.0:
        kd_lo, kd_hi = stable_interval(loop.with_gains(kd=0.0), "kd") or (math.nan, math.nan)
        if not (kd_lo < kd < kd_hi):
            where = (f"above its upper bound {kd_hi:.5g} N s/m by {kd / kd_hi - 1:.1%}" if kd >= kd_hi
                     else f"below its lower bound {kd_lo:.4g} N s/m")
            out.append(f"controller.kd {kd:g} N s/m makes the sampled loop unstable: {where} "
                       f"(fs {1 / loop.dt:g} Hz, delay {loop.delay} sample(s))")
        else:
            kp_lo, kp_hi = stable_interval(loop.with_gains(kp=0.0), "kp") or (math.nan, math.nan)
            out.append(f"controller.kp {kp:g} N/m makes the sampled loop unstable: outside [{kp_lo:.4g}, {kp_hi:.4g}] N/m")
        return out  # nothing else means anything on an unstable loop
    model = Model.from_config(config)
    hb = HarmonicBalance(model, min(CHECK_HARMONICS, config.experiment.harmonics))
    s = config.strategy
    grid = np.linspace(*config.amplitude_range, CHECK_POINTS)
    # arclength: the controller and the LMS at the span's ends (the S-curve folding is no concern:
    # the corrector solves for the reference, it does not sweep it)
    lms_strategy = s.type in ("stepped", "swept") or (s.type == "arclength" and s.harmonic_cancellation == "lms")
    freqs = config.experiment.frequency_list
    # the costly checks (the model's S-curve, the LMS's Floquet multipliers) at most at
    # CHECK_FREQUENCIES of them, the ends included: a campaign of 400 frequencies would otherwise
    # spend 30 ms each before the run starts; Re S, in closed form, at every one
    step = max(1, math.ceil((len(freqs) - 1) / max(CHECK_FREQUENCIES - 1, 1)))
    costly = set(range(0, len(freqs), step)) | {len(freqs) - 1}
    re_s = sensitivity_real_parts(loop, freqs) if lms_strategy else None
    for i, f in enumerate(freqs):
        omega = 2.0 * math.pi * f
        forces, guess, amps = [], None, []
        try:
            for j, a in enumerate(grid if not s.continuation and i in costly else ()):
                x = hb.solve_point(a, omega, None if guess is None else guess * (a / grid[j - 1]))
                guess = x
                r = hb.residual(x, omega)
                forces.append(complex(r[1], r[2]))
                amps.append(a)
        except HarmonicBalanceError:
            pass
        if len(amps) >= 2:
            scm = ModelScurve(f, np.array(amps), np.zeros((len(amps), 1)), np.array(forces), np.zeros((len(amps), 1)), ())
            if not np.all(np.diff(scm.reference_amplitude(kp, kd)) > 0.0):
                need = kd_min_one_to_one(scm, kp)
                out.append(f"{f:g} Hz: controller.kd {kd:g} N s/m does not unfold the S-curve (it needs more than "
                           f"{need:.4g} N s/m, {need / kd:.2g}x): X*_f folds back and the continuation jumps across the "
                           "fold (cbc tune)")
        if lms_strategy:
            bad = [k for k, v in enumerate(re_s[i]) if v <= 0 and k != 1]
            if bad:
                out.append(f"{f:g} Hz: Re S <= 0 at harmonic(s) {', '.join(map(str, bad))}: the LMS diverges there "
                           "whatever strategy.lms_step (a delay near a mode?)")
            elif i in costly:
                from .sampled import _Periodic

                # numpy's monodromy (the jitted one agrees, tests/test_tune.py): a run then loads
                # the design kernels only to give the bound of a step found unstable
                periodic = _Periodic(loop, f, max_periods=CHECK_PERIODS)
                radius = float(np.max(periodic.multipliers_numpy(config.lms_step)))
                if radius >= 1.0:
                    bound = largest_stable_step(loop, f, rel=1e-2) if lms else None
                    by = f" {bound:.4g}, by {config.lms_step / bound - 1:.1%}" if bound else ""
                    out.append(f"{f:g} Hz: strategy.lms_step {config.lms_step:g} makes the LMS in the loop diverge at "
                               f"small amplitude (largest Floquet multiplier {radius:.4g} per period; its bound is{by or ' lower'}; "
                               "cbc tune gives it)")
    return out
