"""Settings that are valid but likely to disappoint, said before a run (``cbc validate``, ``cbc run``)."""

from __future__ import annotations


def run_warnings(cfg, lms: bool = False) -> list[str]:
    """Settings that are valid but likely to disappoint (printed by validate and run; ``lms``:
    also the LMS step against its stable bound, which needs the compiled kernels)."""
    from .pll import configured_warnings as pll_warnings
    from .tune import configured_warnings

    out = configured_warnings(cfg, lms=lms) + pll_warnings(cfg)
    s, exp = cfg.strategy, cfg.experiment
    if exp.measurement_noise > 0 and s.type != "swept" and s.tol_convergence != "auto":
        from ..analysis.steady_state import pass_probability, tolerance_for_pass

        # the highest frequency has the fewest samples per period: the noisiest coefficients
        fmax = max(exp.frequency_list)
        p = pass_probability(exp.measurement_noise, s.tol_convergence, fmax, exp.sample_rate, exp.harmonics,
                             s.buffer_periods)
        if p < 0.5:
            wait = (f"about {s.interval_periods / p:.0f} periods (at least {s.interval_periods})" if p > 1e-3
                    else "its whole wait budget")
            tol = tolerance_for_pass(0.9, exp.measurement_noise, fmax, exp.sample_rate, exp.harmonics,
                                     s.buffer_periods)
            out.append(
                f"experiment.measurement_noise {exp.measurement_noise:g} m: at {fmax:g} Hz the steady-state test "
                f"passes with probability {p:.2g} per evaluation once transients have died (closed form), so "
                f"each point waits {wait}; tol_convergence >= {tol:.2g} m "
                "passes 9 times in 10, or set it to 'auto'"
            )
    return out
