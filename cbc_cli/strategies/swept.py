"""Swept CBC (paper section 3.2): X*1s(t) = amplitude_start + sweep_rate t with the LMS online."""

import math

from ..rig import MODE_LMS, status
from .base import ContinuationStrategy, diverged_message, failed, register


@register
class Swept(ContinuationStrategy):
    """One point per period while the reference ramps; no steady-state waits during the ramp.

    Before the ramp the loop settles once at amplitude_start (as on a rig, where the controller
    is switched on at the first amplitude): that wait is part of the experiment time.
    """

    name = "swept"

    def expected_points(self, config, frequency_hz):
        s = config.strategy
        return int(math.ceil((s.amplitude_stop - s.amplitude_start) / s.sweep_rate * frequency_hz))

    def identify(self, rig, recorder, on_point):
        s = rig.config.strategy
        rig.reference[0] = s.amplitude_start
        seg = rig.wait_steady(MODE_LMS)
        recorder.add_segment(seg)
        if failed(seg, s.buffer_periods):
            return "diverged", diverged_message(rig, seg)
        total = self.expected_points(rig.config, rig.frequency_hz)
        chunk = max(1, min(total, 2000))
        done = 0
        while True:
            seg = rig.run(MODE_LMS, chunk, ramp=s.sweep_rate)
            if len(seg.time):
                recorder.add_periods(seg)
            done += len(seg.time)
            if on_point is not None:
                on_point(min(done, total), total)
            if seg.diverged:
                return "diverged", diverged_message(rig, seg)
            if seg.status == status.DONE:
                return "complete", ""
