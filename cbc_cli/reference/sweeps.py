"""Open-loop sine sweeps of the model, up and down (paper Fig. 14): the jumps CBC avoids."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..nonlinearity import pack

DEFAULT_RATE_HZ_PER_S = 0.1
LEAD_CYCLES = 300  # cycles of lead-in before f_start: ~5 decay times 1/(zeta w) of the beam mode


@dataclass
class Sweep:
    direction: str                # "up" | "down"
    force_amplitude: float        # [N]
    rate_hz_per_s: float
    frequency_hz: np.ndarray      # (n,) one row per excitation cycle
    response_amplitude: np.ndarray


def sine_sweep(config, force_amplitude: float, f_start: float, f_stop: float,
               rate_hz_per_s: float = DEFAULT_RATE_HZ_PER_S) -> Sweep:
    """Sweep the uncontrolled plant under F sin(phi(t)) from f_start to f_stop [Hz].

    The sweep starts from rest LEAD_CYCLES cycles before f_start (a lead-in from just outside
    the range, so the start transient has decayed), and only cycles from f_start on are kept.
    Integration as in the rig: RK4 at the sample rate with the same substeps.
    """
    from ..kernels.openloop import sine_sweep as kernel
    from ..rig.simulated import integration_substeps

    s = config.system
    plant = np.array(s.modal, dtype=np.float64).reshape(-1, 3)
    poly, terms = pack(s.nonlinearity)
    dt = 1.0 / config.experiment.sample_rate
    direction = 1.0 if f_stop >= f_start else -1.0
    lead = rate_hz_per_s * LEAD_CYCLES / max(f_start, 1e-12)
    begin = f_start - direction * lead
    rows = int(math.ceil(abs(f_stop - begin) / rate_hz_per_s * max(f_start, f_stop, begin))) + 10
    freq = np.zeros(rows)
    amp = np.zeros(rows)
    written = kernel(plant, float(force_amplitude), begin, f_stop, rate_hz_per_s, dt,
                     integration_substeps(config), poly, terms, freq, amp)
    keep = (freq[:written] - f_start) * direction >= 0
    return Sweep("up" if direction > 0 else "down", float(force_amplitude), float(rate_hz_per_s),
                 freq[:written][keep], amp[:written][keep])


def sweeps_up_down(config, force_amplitude: float, rate_hz_per_s: float = DEFAULT_RATE_HZ_PER_S,
                   span=None) -> tuple[Sweep, Sweep]:
    """Up and down sweeps across the config's frequency range (or ``span`` [Hz])."""
    freqs = config.experiment.frequency_list
    lo, hi = span if span else ((min(freqs), max(freqs)) if len(freqs) > 1 else (0.9 * freqs[0], 1.1 * freqs[0]))
    return (sine_sweep(config, force_amplitude, lo, hi, rate_hz_per_s),
            sine_sweep(config, force_amplitude, hi, lo, rate_hz_per_s))


def save_sweeps(config, out, sweeps) -> None:
    """/sweeps/up and /sweeps/down into the results file ``out`` (created with the config if missing)."""
    from ..store import Results, replace_groups, write_results

    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.exists():
        write_results(out, Results(config.to_yaml(), {}))
    groups = {}
    for sw in sweeps:
        groups[f"sweeps/{sw.direction}"] = {
            "attrs": {"force_amplitude": sw.force_amplitude, "rate_hz_per_s": sw.rate_hz_per_s},
            "datasets": {"frequency_hz": sw.frequency_hz, "response_amplitude": sw.response_amplitude},
        }
    replace_groups(out, groups)

