"""Offline CBC (paper section 2.3): fixed-point corrections X*_nf := X_nf at steady state (eq. 17)."""

from ..analysis.harmonics import fundamental_amplitude, invasiveness
from ..rig import MODE_FIXED, status
from .base import failed, register
from .stepped import _StepAtSteadyState


@register
class Offline(_StepAtSteadyState):
    """Correct until max|F_nf| < tol_abs or max|F_nf|/F_f < tol_rel, or max_corrections; then step.

    The corrected non-fundamental reference is kept across steps (the next point starts from it).
    ``corrections`` records how many corrections each point took; ``converged`` is 0 where
    max_corrections ran out before the invasiveness tolerance was met.
    """

    name = "offline"
    mode = MODE_FIXED
    records_corrections = True

    def settle(self, rig, recorder):
        s = rig.config.strategy
        corrections = 0
        while True:
            seg = rig.wait_steady(self.mode)
            recorder.add_segment(seg)
            if failed(seg, s.buffer_periods):
                return seg
            x, f, reference = seg.point()
            nf = float(invasiveness(f))
            ff = float(fundamental_amplitude(f))
            met = nf < s.tol_invasiveness_abs or (ff > 0.0 and nf / ff < s.tol_invasiveness_rel)
            if met or corrections >= s.max_corrections:
                recorder.add_point(x, f, reference, rig.time, corrections,
                                   met and seg.status == status.STEADY)
                return seg
            nf_reference = x.copy()
            nf_reference[1:3] = 0.0  # the fundamental reference X*1s, X*1c is never corrected
            rig.reference_nf[:] = nf_reference
            corrections += 1
