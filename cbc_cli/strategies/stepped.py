"""Stepped CBC (paper section 3.2) and the uncorrected baseline: X*1s := X*1s + h at steady state."""

from ..rig import MODE_LMS, MODE_UNCORRECTED
from .base import ContinuationStrategy, diverged_message, failed, register, step_amplitudes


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
        amplitudes = step_amplitudes(rig.config)
        for j, amplitude in enumerate(amplitudes):
            rig.reference[0] = amplitude
            seg = self.settle(rig, recorder)
            if failed(seg, rig.config.strategy.buffer_periods):
                return "diverged", diverged_message(rig, seg)
            if on_point is not None:
                on_point(j + 1, len(amplitudes))
        return "complete", ""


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
