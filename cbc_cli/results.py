"""Result types: one per S-curve, whose fields are the HDF5 datasets of docs/reference/results.md one to one."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

STATUSES = ("complete", "diverged", "interrupted")


@dataclass
class History:
    """One row per period (Fig. 12's data): `/scurves/<i>/history/`."""

    time: np.ndarray                 # experiment time at the end of the period [s]
    reference_amplitude: np.ndarray  # X*_f [m]
    response_amplitude: np.ndarray   # X_f [m]
    invasiveness: np.ndarray         # max|F_nf| [N]

    @classmethod
    def empty(cls) -> "History":
        z = np.zeros(0)
        return cls(z, z.copy(), z.copy(), z.copy())


@dataclass
class Samples:
    """Each point's last steady period sample by sample: `/scurves/<i>/samples/` (docs/reference/results.md; *The
    live view*). Rows are points; a row is NaN-padded to the longest period, and all NaN where the
    point has no steady period of its own (a swept ramp's periods, a rig that keeps none)."""

    x: np.ndarray          # (n, P) float32 displacement as measured [m]
    f: np.ndarray          # (n, P) float32 force as applied [N]
    sample_rate_hz: float

    @classmethod
    def from_rows(cls, rows: list, sample_rate_hz: float) -> "Samples":
        """From one (x, f) pair of 1-D arrays (or None) per point."""
        width = max((len(r[0]) for r in rows if r is not None), default=0)
        x = np.full((len(rows), width), np.nan, dtype=np.float32)
        f = np.full((len(rows), width), np.nan, dtype=np.float32)
        for j, r in enumerate(rows):
            if r is not None:
                x[j, :len(r[0])] = r[0]
                f[j, :len(r[1])] = r[1]
        return cls(x, f, float(sample_rate_hz))


@dataclass
class SCurve:
    """One identified S-curve: `/scurves/<i>/` (attrs first, then datasets)."""

    frequency_hz: float
    strategy: str
    status: str
    experiment_time_s: float
    wall_time_s: float
    response_amplitude: np.ndarray   # (n,) X_f [m]
    force_amplitude: np.ndarray      # (n,) F_f [N]
    reference_amplitude: np.ndarray  # (n,) X*_f [m]
    invasiveness: np.ndarray         # (n,) max|F_nf| [N]
    time: np.ndarray                 # (n,) experiment time of each point [s]
    response_harmonics: np.ndarray   # (n, 2H+1)
    force_harmonics: np.ndarray      # (n, 2H+1)
    corrections: Optional[np.ndarray] = None  # (n,) offline only
    converged: Optional[np.ndarray] = None    # (n,) 1 where the steady-state test passed
    saturated: Optional[np.ndarray] = None    # (n,) samples the amplifier clipped while reaching the point
    steady_state_indicator: Optional[np.ndarray] = None  # (n,) lowest Fig. 10 indicator of the point's waits [m]
    floquet_multipliers: Optional[np.ndarray] = None  # (n, d) complex: stability from data, largest |mu| first, NaN-padded
    stable_from_data: Optional[np.ndarray] = None     # (n,) int8: 1 stable, 0 unstable, -1 not estimated
    history: Optional[History] = None
    message: str = ""                # why the S-curve ended, when not complete
    lost_packets: Optional[int] = None        # a remote target: stream datagrams lost
    recaptured_periods: Optional[int] = None  # ... and the periods measured again because of them
    bifurcations: Optional[str] = None        # stability from data: JSON list of the crossings found
    samples: Optional[Samples] = None         # each point's last steady period, sample by sample

    ATTRS = ("frequency_hz", "strategy", "status", "experiment_time_s", "wall_time_s", "message",
             "lost_packets", "recaptured_periods", "bifurcations")

    @property
    def points(self) -> int:
        return int(self.response_amplitude.shape[0])

    @classmethod
    def dataset_names(cls) -> list[str]:
        return [f.name for f in fields(cls) if f.name not in cls.ATTRS and f.name not in ("history", "samples")]


@dataclass
class Summary:
    """What the summary table needs of a finished S-curve (the arrays stay in the file)."""

    frequency_hz: float
    strategy: str
    status: str
    points: int
    experiment_time_s: float
    wall_time_s: float
    max_invasiveness: float
    unconverged: int
    message: str
    noise_floor: float = float("nan")   # median lowest indicator of the points that never converged [m]
    saturated: int = 0                  # amplifier-clipped samples over the S-curve
    stability: str = ""                 # stability from data, in a few words (empty without it)


def summarise(s: SCurve) -> Summary:
    """The :class:`Summary` row of an S-curve."""
    unconverged = int((s.converged == 0).sum()) if s.converged is not None and s.strategy != "swept" else 0
    floor = float("nan")
    if unconverged and s.steady_state_indicator is not None:
        floor = float(np.nanmedian(s.steady_state_indicator[s.converged == 0]))
    saturated = int(s.saturated.sum()) if s.saturated is not None and s.saturated.size else 0
    return Summary(s.frequency_hz, s.strategy, s.status, s.points, s.experiment_time_s, s.wall_time_s,
                   float(s.invasiveness.max()) if s.points else float("nan"), unconverged, s.message,
                   floor, saturated, stability_words(getattr(s, "stable_from_data", None),
                                                     getattr(s, "bifurcations", None)))


def stability_words(labels, bifurcations) -> str:
    """'12 of 40 unstable, 38 estimated; fold at point 26' from stable_from_data and bifurcations."""
    if labels is None:
        return ""
    import json

    labels = np.asarray(labels)
    text = f"{int((labels == 0).sum())} of {labels.size} unstable, {int((labels >= 0).sum())} estimated"
    found = json.loads(bifurcations) if bifurcations else []
    if found:
        text += "; " + ", ".join(f"{b['type'].replace('_', ' ')} at point {b['point']}" for b in found)
    return text


def duration_text(seconds: float) -> str:
    """A wall time with the precision it has: '12.3 s', '1.23 s', '0.26 s', '4.2 ms', '380 us'
    (two or three significant figures; a stepped S-curve's 4 ms is not '0.00 s')."""
    s = float(seconds)
    if not math.isfinite(s):
        return "-"
    if s >= 10.0:
        return f"{s:.1f} s"
    if s >= 0.1:
        return f"{s:.2f} s"
    if s >= 1e-3:
        return f"{s * 1e3:.2g} ms" if s < 0.01 else f"{s * 1e3:.0f} ms"
    return f"{s * 1e6:.0f} us"


def real_time_factor(rows) -> float:
    """Experiment time per second of simulation, from the S-curves' own ``experiment_time_s`` and
    ``wall_time_s`` (per core: each S-curve runs on one): what ``cbc run``'s summary line and
    ``make bench`` report. NaN when nothing was simulated."""
    rows = list(rows)
    wall = sum(r.wall_time_s for r in rows)
    return sum(r.experiment_time_s for r in rows) / wall if wall > 0 else float("nan")


@dataclass
class Curve:
    """A curve measured directly across frequencies: an FRC at constant force (pll, arclength:
    `/frc/<j>/`) or a backbone (backbone: /backbone/). Fields are the HDF5 attributes and datasets."""

    kind: str                        # "frc" or "backbone"
    strategy: str
    status: str
    experiment_time_s: float
    wall_time_s: float
    frequency_hz: np.ndarray         # (m,) [Hz]
    response_amplitude: np.ndarray   # (m,) X_f [m]
    force_amplitude: np.ndarray      # (m,) F_f [N], as measured
    phase_lag_deg: np.ndarray        # (m,) lag of the response's fundamental behind the force's [deg]
    time: np.ndarray                 # (m,) experiment time of each point [s]
    response_harmonics: np.ndarray   # (m, 2H+1)
    force_harmonics: np.ndarray      # (m, 2H+1)
    stable: Optional[np.ndarray] = None   # (m,) FRC only: open-loop stability of each orbit
    set_force: float = float("nan")       # FRC only: the force held [N] (attribute force_amplitude)
    message: str = ""
    folds: Optional[dict] = None          # arclength: frequency_hz, response_amplitude, force_amplitude at the folds
    lost_packets: Optional[int] = None        # a remote target: stream datagrams lost
    recaptured_periods: Optional[int] = None  # ... and the periods measured again because of them
    floquet_multipliers: Optional[np.ndarray] = None  # (m, d) complex: stability from data
    stable_from_data: Optional[np.ndarray] = None     # (m,) int8
    bifurcations: Optional[str] = None                # JSON list of the crossings found
    samples: Optional[Samples] = None                 # each point's last steady period, sample by sample
    branch: Optional[np.ndarray] = None               # (m,) int16: arclength from an S-curve: each point's piece
    branch_closed: Optional[np.ndarray] = None        # (b,) bool: the piece closes on itself
    isolas: Optional[int] = None                      # closed pieces apart from the main branch
    branch_peak_amplitude: Optional[np.ndarray] = None     # (b,) [m]
    branch_peak_frequency_hz: Optional[np.ndarray] = None  # (b,) [Hz]
    harmonic: int = 1                                  # pll, backbone: the response's harmonic the lock held
    subharmonic: int = 1                               # pll: nu of a 1:nu subharmonic branch (harmonics of the base)
    harmonic_amplitude: Optional[np.ndarray] = None    # (m,) [m]: its amplitude (harmonic > 1)
    harmonic_phase_lag_deg: Optional[np.ndarray] = None  # (m,) [deg]: its lag behind harmonic x the force's phase

    @property
    def points(self) -> int:
        return int(self.frequency_hz.shape[0])
