"""The base of the S-curve strategies: the recorder of an S-curve's points, the run on a rig
(:mod:`cbc_cli.rig`), the strategies' registry."""

from __future__ import annotations

import math
import time
from typing import Callable, ClassVar, Optional

import numpy as np

from ..analysis.harmonics import fundamental_amplitude, invasiveness
from ..analysis.steady_state import AUTO_TOLERANCE_FACTOR, noise_floor
from .. import live
from ..config import Config
from ..results import History, Samples, SCurve
from ..rig import MODE_LMS, MODE_UNCORRECTED, LinkLost, Rig, RigError, Segment, open_rig, status
from .stability import probe_for, stability_results

ProgressCallback = Callable[[int, int], None]


class Interrupted(Exception):
    """Ctrl-C during an S-curve; carries the partial S-curve (status 'interrupted')."""

    def __init__(self, scurve: SCurve):
        super().__init__("interrupted")
        self.scurve = scurve


class _Column:
    """One per-point field: scalars appended one by one (stepped points) and whole arrays (a
    ramp's periods), joined once at the end."""

    def __init__(self):
        self.parts: list = []
        self.pending: list = []

    def append(self, value) -> None:
        self.pending.append(value)

    def extend(self, values: np.ndarray) -> None:
        self._flush()
        self.parts.append(values)

    def _flush(self) -> None:
        if self.pending:
            self.parts.append(np.array(self.pending))
            self.pending = []

    def array(self, dtype) -> np.ndarray:
        self._flush()
        return np.concatenate(self.parts).astype(dtype, copy=False) if self.parts else np.zeros(0, dtype=dtype)


class Recorder:
    """Collects the identified points of one S-curve (its per-period history is the rig's)."""

    def __init__(self, harmonics: int, interval: int, buffer: int):
        self.nb = 2 * harmonics + 1
        self.interval = interval
        self.buffer = buffer
        self.x: list[np.ndarray] = []          # (k, 2H+1) blocks: one row per stepped point, a ramp's rows
        self.f: list[np.ndarray] = []
        self.columns = {name: _Column() for name in
                        ("reference", "time", "corrections", "converged", "saturated", "indicator")}
        self._saturated = 0
        self._indicator = math.inf
        self.probe = None     # a StabilityProbe (stability:), measuring each point on ``rig`` after it is recorded
        self.rig = None
        self.samples: list = []   # per point: the rig's last period (x, f) sample by sample, or None
        live.attach(self)         # the live view's publisher, when one runs in this process

    def add_segment(self, seg: Segment) -> None:
        """A wait (or ramp) on the way to the next point: its clipped samples and lowest check."""
        self._saturated += seg.clipped
        if seg.lowest_indicator < self._indicator:
            self._indicator = seg.lowest_indicator

    def add_point(self, x, f, reference, t, corrections=0, converged=True) -> None:
        c = self.columns
        self.x.append(np.asarray(x, dtype=float).reshape(1, -1))
        self.f.append(np.asarray(f, dtype=float).reshape(1, -1))
        c["reference"].append(float(reference))
        c["time"].append(float(t))
        c["corrections"].append(int(corrections))
        c["converged"].append(1 if converged else 0)
        c["saturated"].append(self._saturated)
        c["indicator"].append(self._indicator if self._indicator < math.inf else math.nan)
        self._saturated = 0
        self._indicator = math.inf
        self.samples.append(self.rig.last_period() if self.rig is not None else None)
        if self.probe is not None:
            self.probe.measure(self.rig, x, converged)

    def add_periods(self, seg: Segment) -> None:
        """Every period of a ramp as a point (swept CBC), with its own clipped samples; points
        during a ramp had no wait, so no indicator (the first carries the waits before it)."""
        n = len(seg.time)
        c = self.columns
        self.x.append(seg.x)
        self.f.append(seg.f)
        c["reference"].extend(seg.reference)
        c["time"].extend(seg.time)
        c["corrections"].extend(np.zeros(n))
        c["converged"].extend(np.ones(n, dtype=np.int8))
        saturated = seg.saturated.astype(np.int64)
        saturated[0] += self._saturated
        c["saturated"].extend(saturated)
        indicator = np.full(n, math.nan)
        indicator[0] = self._indicator if self._indicator < math.inf else math.nan
        c["indicator"].extend(indicator)
        self._saturated = 0
        self._indicator = math.inf
        self.samples.extend([None] * n)   # a ramp's periods are no steady periods
        if self.probe is not None:
            self.probe.skip(n, "swept CBC records its points during the ramp, with no steady point to perturb")

    def add_steady_point(self, seg: Segment, t: float, corrections=0) -> None:
        """The point of a steady segment: the means of its last buffer_periods periods."""
        x, f, reference = seg.point()
        self.add_point(x, f, reference, t, corrections, seg.status == status.STEADY)

    @staticmethod
    def history(rig: Rig) -> History:
        h = rig.history
        n = h.n
        return History(
            time=h.time[:n].copy(),
            reference_amplitude=h.reference[:n].copy(),
            response_amplitude=fundamental_amplitude(h.x[:n]),
            invasiveness=invasiveness(h.f[:n]),
        )

    def scurve(self, rig, frequency_hz, strategy, status_text, experiment_time, wall, with_corrections,
               message="") -> SCurve:
        x = np.concatenate(self.x) if self.x else np.zeros((0, self.nb))
        f = np.concatenate(self.f) if self.f else np.zeros((0, self.nb))
        c = self.columns
        amplitude = fundamental_amplitude(x)
        message, stability = stability_results(self.probe, amplitude, message)
        return SCurve(
            frequency_hz=float(frequency_hz),
            strategy=strategy,
            status=status_text,
            experiment_time_s=float(experiment_time),
            wall_time_s=float(wall),
            response_amplitude=amplitude,
            force_amplitude=fundamental_amplitude(f),
            reference_amplitude=c["reference"].array(float),
            invasiveness=invasiveness(f),
            time=c["time"].array(float),
            response_harmonics=x,
            force_harmonics=f,
            corrections=c["corrections"].array(float) if with_corrections else None,
            converged=c["converged"].array(np.int8),
            saturated=c["saturated"].array(np.int64),
            steady_state_indicator=c["indicator"].array(float),
            history=self.history(rig),
            message=message,
            **link_counters(rig),
            **stability,
            samples=Samples.from_rows(self.samples, 1.0 / rig.dt) if rig is not None else None,
        )


class ContinuationStrategy:
    """Base of the strategies: identify one S-curve at one frequency on a fresh rig."""

    name: ClassVar[str]
    records_corrections: ClassVar[bool] = False

    def identify(self, rig: Rig, recorder: Recorder, on_point: Optional[ProgressCallback]) -> tuple[str, str]:
        """Run the continuation; return (status, message). Subclasses implement."""
        raise NotImplementedError

    def expected_points(self, config: Config, frequency_hz: float) -> int:
        return len(step_amplitudes(config))

    def run(self, config: Config, frequency_hz: float, seed: int = 0,
            on_point: Optional[ProgressCallback] = None, substeps: Optional[int] = None) -> SCurve:
        """Identify the S-curve at ``frequency_hz`` [Hz] from rest; returns the SCurve."""
        rig = open_rig(config, frequency_hz, substeps=substeps)
        rig.seed(seed)
        recorder = Recorder(config.experiment.harmonics, config.strategy.interval_periods,
                            config.strategy.buffer_periods)
        recorder.rig = rig
        recorder.probe = probe_for(config, stability_seed(seed, frequency_hz), getattr(self, "mode", None))
        start = time.perf_counter()
        try:
            if config.strategy.tol_convergence == "auto":
                calibrate_tolerance(rig, recorder)
            status_text, message = self.identify(rig, recorder, on_point)
        except LinkLost as exc:   # the points so far are kept; --resume measures the S-curve again
            status_text, message = "interrupted", f"link lost: {exc}"
        except RigError as exc:   # a trip, a reset target: the points so far are kept
            status_text, message = "diverged", str(exc)
        except KeyboardInterrupt:
            scurve = recorder.scurve(rig, frequency_hz, self.name, "interrupted", rig.time,
                                     time.perf_counter() - start, self.records_corrections,
                                     "interrupted by the user")
            raise Interrupted(scurve) from None
        finally:
            rig.close()   # leaves the rig safe on every exit path (a target disarmed and zeroed)
        if recorder.probe is not None:
            recorder.probe.fit()   # the multipliers, from the recordings (after the rig is left safe)
        return recorder.scurve(rig, frequency_hz, self.name, status_text, rig.time,
                               time.perf_counter() - start, self.records_corrections, message)


def stability_seed(seed: int, frequency_hz: float) -> int:
    """The perturbations' seed of an S-curve or curve: from the rig's seed and the frequency."""
    return int(np.random.SeedSequence([int(seed), int(round(1e3 * float(frequency_hz)))]).generate_state(1)[0])


def link_counters(rig) -> dict:
    """The stream's lost datagrams and recaptured periods of a remote rig (none for the simulated one)."""
    return {} if rig is None else rig.link_counters()


def warm(config: Config) -> None:
    """Run a two-point S-curve of ``config``'s strategy at its first frequency and throw it
    away: numba loads each kernel from its on-disk cache (or compiles it) at its first call, and a
    forked worker takes its copy-on-write page faults here rather than in its first S-curve."""
    s = config.strategy
    if config.target is not None:
        return   # a remote target runs its own loop: nothing to load here
    short = config.with_strategy(s.type, amplitude_stop=1.5 * s.amplitude_start, amplitude_step=0.5 * s.amplitude_start,
                                 sweep_rate=0.5 * s.amplitude_start * config.experiment.frequency_list[0])
    REGISTRY[s.type]().run(short, config.experiment.frequency_list[0])


CALIBRATION_PERIODS = 50


def calibrate_tolerance(rig: Rig, recorder: Recorder) -> float:
    """tol_convergence: auto. Hold the loop at amplitude_start for CALIBRATION_PERIODS periods
    (counted in the experiment time, as on a rig), measure the indicator's noise floor over the
    second half, and use AUTO_TOLERANCE_FACTOR times it."""
    s = rig.config.strategy
    rig.reference[0] = s.amplitude_start
    rig.tolerance = 0.0  # run the full calibration
    seg = rig.run(MODE_LMS if rig.config.strategy.type in ("stepped", "swept") else MODE_UNCORRECTED,
                  CALIBRATION_PERIODS)
    floor = noise_floor(seg.x, s.buffer_periods)
    tol = AUTO_TOLERANCE_FACTOR * max(floor, 1e-15)
    rig.tolerance = tol
    return tol


def step_amplitudes(config: Config) -> np.ndarray:
    """Reference amplitudes X*_f of a stepped continuation: start, start + h, ..., <= stop [m]."""
    s = config.strategy
    return stepped_values(s.amplitude_start, s.amplitude_stop, s.amplitude_step)


def stepped_values(start: float, stop: float, step: float) -> np.ndarray:
    """start, start + step, ... as far as stop (not beyond; a step of either sign)."""
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return start + step * np.arange(n)


def diverged_message(rig: Rig, seg: Segment) -> str:
    what = status.MESSAGES[seg.status] if seg.diverged else "no periodic steady state (the loop does not stabilise the orbit)"
    return f"{what} at t = {rig.time:.4f} s (reference X*_f = {rig.reference[0]:.4g} m)"


def failed(seg: Segment, buffer: int) -> bool:
    """The S-curve cannot go on: the state ran away, or the loop settled on no periodic orbit."""
    return seg.diverged or seg.not_periodic(buffer)


REGISTRY: dict[str, type[ContinuationStrategy]] = {}


def register(cls):
    """Class decorator: register a strategy under its YAML ``type`` name."""
    REGISTRY[cls.name] = cls
    return cls
