"""Stepped CBC (paper section 3.2) and the uncorrected baseline: X*1s := X*1s + h at steady state."""

import numpy as np

from ..rig import MODE_LMS, MODE_UNCORRECTED
from .base import ContinuationStrategy, diverged_message, failed, register, step_amplitudes


def extrapolated(at, weights, amplitude):
    """The LMS weights at ``amplitude`` on the polynomial through the last points' (two: the
    secant; three: a parabola), by Lagrange's formula."""
    at = np.asarray(at, dtype=float)
    out = np.zeros_like(weights[0])
    for i, (a, w) in enumerate(zip(at, weights)):
        others = np.delete(at, i)
        out += w * float(np.prod((amplitude - others) / (a - others)))
    return out


def run_for(rig, mode: int, periods: int):
    """``periods`` periods with the steady-state test off (a first point's LMS convergence)."""
    tol = rig.tolerance
    rig.tolerance = 0.0
    try:
        return rig.run(mode, periods)
    finally:
        rig.tolerance = tol


class _StepAtSteadyState(ContinuationStrategy):
    """Sequential continuation on X*_f: wait for steady state (Fig. 10), record, step."""

    mode: int

    def settle(self, rig, recorder):
        """Reach an identified point at the current reference; returns the last segment."""
        seg = rig.wait_steady(self.mode)
        recorder.add_segment(seg)
        if not failed(seg, rig.config.strategy.buffer_periods):
            recorder.add_steady_point(seg, rig.time)
        return seg

    def identify(self, rig, recorder, on_point):
        s = rig.config.strategy
        amplitudes = step_amplitudes(rig.config)
        extrapolate = s.lms_extrapolation and self.mode == MODE_LMS
        converged = []   # the LMS weights at each point
        for j, amplitude in enumerate(amplitudes):
            if extrapolate and len(converged) >= 2:
                rig.weights[:] = extrapolated(amplitudes[j - len(converged[-3:]):j], converged[-3:], amplitude)
            rig.reference[0] = amplitude
            if s.first_point_periods and j < (2 if extrapolate else 1) and self.mode == MODE_LMS:
                first = run_for(rig, self.mode, s.first_point_periods)   # the LMS from zero
                recorder.add_segment(first)
                if failed(first, s.buffer_periods):
                    return "diverged", diverged_message(rig, first)
            seg = self.settle(rig, recorder)
            if extrapolate:
                converged.append(rig.weights.copy())
            if failed(seg, rig.config.strategy.buffer_periods):
                return "diverged", diverged_message(rig, seg)
            if on_point is not None:
                on_point(j + 1, len(amplitudes))
            if self.enough(recorder):
                return "complete", self.enough_message
        return "complete", ""

    enough_message = ""

    def enough(self, recorder) -> bool:
        """True when the S-curve has what its user needs before amplitude_stop (a subclass's
        early end; stepped CBC itself runs to amplitude_stop)."""
        return False


@register
class Stepped(_StepAtSteadyState):
    """LMS online (eq. 23) synthesises x*_nf (eq. 22); step at steady state."""

    name = "stepped"
    mode = MODE_LMS


@register
class Uncorrected(_StepAtSteadyState):
    """The same loop with x*_nf = 0: the controller stays invasive (Fig. 12, no corrections)."""

    name = "uncorrected"
    mode = MODE_UNCORRECTED
