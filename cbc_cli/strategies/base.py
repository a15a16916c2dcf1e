"""The simulated rig (config packed into kernel arrays) and the base of the continuation strategies."""

from __future__ import annotations

import math
import time
from typing import Callable, ClassVar, Optional

import numpy as np

from ..analysis.harmonics import fundamental_amplitude, invasiveness
from ..analysis.steady_state import AUTO_TOLERANCE_FACTOR, noise_floor
from ..config import Config
from ..kernels import loop, status
from ..nonlinearity import pack, total_derivatives
from ..results import History, SCurve

# RK4 phase advance per integration step [rad] at the fastest plant rate (convergence study
# in tests/test_kernels.py: halving the step changes the identified force by < 1e-5)
MAX_PHASE_PER_STEP = 0.1
# a response this many times the largest reference amplitude is a runaway (diverged loop)
RUNAWAY_FACTOR = 100.0
# period budget of one wait for steady state, in intervals of interval_periods
MAX_INTERVALS_PER_WAIT = 100
# a wait that ends without steady state and with the Fig. 10 indicator above this fraction of
# X_f is not a periodic orbit at all (the loop does not stabilise it): the S-curve has diverged.
# Noise-limited waits sit far below (indicator ~ noise / sqrt(samples per period)).
NOT_PERIODIC_FRACTION = 0.1

ProgressCallback = Callable[[int, int], None]


def integration_substeps(config: Config) -> int:
    """RK4 steps per sample so that the fastest rate of the loop moves <= MAX_PHASE_PER_STEP per step.

    Rates considered: the stiffest linearisation up to amplitude_stop, (c + kd)/m, the drive.
    """
    sysc = config.system
    amp = config.amplitude_range[1]
    xs = np.linspace(-amp, amp, 201)
    dfdx, dfdv = total_derivatives(sysc.nonlinearity, xs, np.zeros_like(xs))
    extra = abs(config.controller.kp) + float(np.max(np.abs(dfdx)))
    rates = [2.0 * math.pi * max(config.experiment.frequency_list)]
    for m, c, k in sysc.modal:  # the drive-point force acts on every mode
        rates.append(math.sqrt((k + extra) / m))
        rates.append((c + abs(config.controller.kd)) / m)
    dt = 1.0 / config.experiment.sample_rate
    return max(1, int(math.ceil(dt * max(rates) / MAX_PHASE_PER_STEP)))


def _period_rows(name: str, doc: str) -> property:
    """A Segment's view of one per-period history array, taken when asked for."""
    return property(lambda self: getattr(self._history, name)[self._start:self._start + self.periods], doc=doc)


class Segment:
    """Periods produced by one kernel call. Its per-period arrays are views into the rig's
    history, taken when asked for (a stepped point asks for none of them: its point and its
    clipped samples come from the kernel)."""

    __slots__ = ("status", "periods", "lowest_indicator", "clipped", "_history", "_start", "_point")

    def __init__(self, status: int, history: "_History", start: int, periods: int,
                 lowest_indicator: float, clipped: int, point: np.ndarray):
        self.status = status
        self.periods = periods                    # periods written by the call
        self.lowest_indicator = lowest_indicator  # lowest Fig. 10 indicator of the call's checks [m]
        self.clipped = clipped                    # samples the amplifier clipped in the call
        self._history = history
        self._start = start
        self._point = point                       # the kernel's period_means (the rig's buffer)

    x = _period_rows("x", "(p, 2H+1) response coefficients per period [m]")
    f = _period_rows("f", "(p, 2H+1) force coefficients per period [N]")
    time = _period_rows("time", "(p,) end time of each period [s]")
    reference = _period_rows("reference", "(p,) X*_f of each period [m]")
    saturated = _period_rows("saturated", "(p,) samples clipped by the amplifier in each period")

    @property
    def diverged(self) -> bool:
        return self.status in status.DIVERGED

    def point(self):
        """The identified point: means of the last buffer_periods periods (x, f coefficients,
        X*_f), as the kernel computed them (kernels.loop.period_means)."""
        nb = (self._point.size - 1) // 2
        return self._point[:nb], self._point[nb:2 * nb], float(self._point[2 * nb])

    def not_periodic(self, buffer: int) -> bool:
        """No steady state, and the per-period coefficients scatter by > 10 % of X_f."""
        if self.status != status.NOT_CONVERGED or self.periods < buffer:
            return False
        last = self.x[-buffer:]
        scatter = float(np.max(last.std(axis=0)))
        return scatter > NOT_PERIODIC_FRACTION * float(np.max(fundamental_amplitude(last)))


class _History:
    """Growing per-period arrays of one S-curve, written in place by the kernel (Fig. 12's data)."""

    def __init__(self, nb: int, capacity: int = 4096):
        self.n = 0
        self.x = np.empty((capacity, nb))
        self.f = np.empty((capacity, nb))
        self.time = np.empty(capacity)
        self.reference = np.empty(capacity)
        self.saturated = np.empty(capacity, dtype=np.int64)

    def room(self, periods: int):
        """Views of the next ``periods`` rows (the arrays grow by doubling; old views stay valid)."""
        need = self.n + periods
        if need > self.time.size:
            cap = max(need, 2 * self.time.size)
            for name in ("x", "f", "time", "reference", "saturated"):
                old = getattr(self, name)
                new = np.empty((cap,) + old.shape[1:], dtype=old.dtype)
                new[:self.n] = old[:self.n]
                setattr(self, name, new)
        sl = slice(self.n, need)
        return self.x[sl], self.f[sl], self.time[sl], self.reference[sl], self.saturated[sl]


class Rig:
    """A simulated CBC rig at one excitation frequency: plant, controller, LMS, Fourier analysis."""

    def __init__(self, config: Config, frequency_hz: float, substeps: Optional[int] = None):
        self.config = config
        self.frequency_hz = float(frequency_hz)
        sysc = config.system
        exp = config.experiment
        strat = config.strategy
        self.harmonics = exp.harmonics
        self.dt = 1.0 / exp.sample_rate
        self.plant = np.array(sysc.modal, dtype=np.float64).reshape(-1, 3)
        self.poly, self.terms = pack(sysc.nonlinearity)
        self.substeps = integration_substeps(config) if substeps is None else int(substeps)
        nb = 2 * self.harmonics + 1
        self.settings = np.zeros(loop.N_SETTINGS)
        self.settings[loop.S_KP] = config.controller.kp
        self.settings[loop.S_KD] = config.controller.kd
        self.settings[loop.S_OMEGA] = 2.0 * math.pi * self.frequency_hz
        self.settings[loop.S_DT] = self.dt
        self.settings[loop.S_MU] = config.lms_step
        self.settings[loop.S_NOISE] = exp.measurement_noise
        self.settings[loop.S_RUNAWAY] = RUNAWAY_FACTOR * config.amplitude_range[1]
        self.settings[loop.S_STOP_AMPLITUDE] = config.amplitude_range[1]
        self.settings[loop.S_TOL] = strat.tol_convergence if strat.tol_convergence != "auto" else 0.0
        hw = config.rig
        self.settings[loop.S_VELOCITY_NOISE] = hw.velocity_noise
        if hw.adc_bits is not None:
            self.settings[loop.S_QUANT_X] = 2.0 * hw.displacement_range / 2**hw.adc_bits
            self.settings[loop.S_QUANT_V] = 2.0 * hw.velocity_range / 2**hw.adc_bits
            self.settings[loop.S_RANGE_X] = hw.displacement_range
            self.settings[loop.S_RANGE_V] = hw.velocity_range
        if hw.amplifier_gain is not None:
            self.settings[loop.S_GAIN] = hw.amplifier_gain
            self.settings[loop.S_VOLTAGE_LIMIT] = hw.voltage_limit
        self.options = np.zeros(loop.N_OPTIONS, dtype=np.int64)
        self.options[loop.O_HARMONICS] = self.harmonics
        self.options[loop.O_SUBSTEPS] = self.substeps
        self.options[loop.O_INTERVAL] = strat.interval_periods
        self.options[loop.O_BUFFER] = strat.buffer_periods
        self.options[loop.O_DELAY] = hw.delay_samples
        self.delay_line = np.zeros(hw.delay_samples + 1)
        self.settings[loop.S_DRIFT] = hw.displacement_drift
        self.settings[loop.S_DRIFT_TIME] = hw.drift_time or 0.0
        self.drift = np.zeros(2)
        self.wait_budget = max(MAX_INTERVALS_PER_WAIT * strat.interval_periods, strat.buffer_periods)
        self.state = np.zeros(2 * self.plant.shape[0])
        self.counters = np.zeros(2, dtype=np.int64)
        self.reference = np.zeros(2)
        self.reference_nf = np.zeros(nb)
        self.weights = np.zeros(nb)
        self.history = _History(nb)
        self._stats = np.zeros(2)
        self._point = np.zeros(2 * nb + 1)
        self._advance = loop.kernel_for(self.plant, self.poly, self.terms, self.settings, self.options)

    @property
    def time(self) -> float:
        """Experiment time since the S-curve started [s]."""
        return float(self.counters[0]) * self.dt

    def seed(self, seed: int) -> None:
        """Seed the noise generator; the drift starts from its stationary distribution."""
        loop.seed_noise(int(seed))
        if self.config.rig.displacement_drift > 0.0:
            loop.init_drift(self.drift, *loop.drift_coefficients(
                self.config.rig.displacement_drift, self.config.rig.drift_time, self.dt))

    def run(self, mode: int, max_periods: int, ramp: float = 0.0) -> Segment:
        """Advance the loop (see :func:`cbc_cli.kernels.loop.advance`) and return its periods,
        appended to the S-curve's per-period history."""
        out_x, out_f, out_t, out_r, out_s = self.history.room(max_periods)
        self.settings[loop.S_RAMP] = ramp
        self.options[loop.O_MODE] = mode
        self.options[loop.O_MAX_PERIODS] = max_periods
        code, written = self._advance(
            self.plant, self.poly, self.terms, self.settings, self.options, self.state,
            self.counters, self.reference, self.reference_nf, self.weights, self.delay_line, self.drift,
            out_x, out_f, out_t, out_r, out_s, self._stats, self._point,
        )
        start = self.history.n
        self.history.n += written
        return Segment(int(code), self.history, start, written, float(self._stats[0]), int(self._stats[1]),
                       self._point.copy())

    def retune(self, frequency_hz: float) -> None:
        """Change the excitation frequency between two calls with the phase continuous: the next
        sample's phase w t stays what it was, and the period count restarts from it (the
        plant's state, the reference, the LMS weights and the delay line carry over)."""
        i = float(self.counters[0])
        old = self.settings[loop.S_OMEGA] * self.dt
        phase = ((i - self.settings[loop.S_PHASE_ORIGIN]) * old) % (2.0 * math.pi)
        new = 2.0 * math.pi * float(frequency_hz) * self.dt
        self.frequency_hz = float(frequency_hz)
        self.settings[loop.S_OMEGA] = new / self.dt
        self.settings[loop.S_PHASE_ORIGIN] = i - phase / new
        self.counters[1] = 0

    def wait_steady(self, mode: int) -> Segment:
        """Run until the Fig. 10 steady-state test passes (or the period budget runs out)."""
        return self.run(mode, self.wait_budget)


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
        return SCurve(
            frequency_hz=float(frequency_hz),
            strategy=strategy,
            status=status_text,
            experiment_time_s=float(experiment_time),
            wall_time_s=float(wall),
            response_amplitude=fundamental_amplitude(x),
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
        rig = Rig(config, frequency_hz, substeps=substeps)
        rig.seed(seed)
        recorder = Recorder(config.experiment.harmonics, config.strategy.interval_periods,
                            config.strategy.buffer_periods)
        start = time.perf_counter()
        try:
            if config.strategy.tol_convergence == "auto":
                calibrate_tolerance(rig, recorder)
            status_text, message = self.identify(rig, recorder, on_point)
        except KeyboardInterrupt:
            scurve = recorder.scurve(rig, frequency_hz, self.name, "interrupted", rig.time,
                                     time.perf_counter() - start, self.records_corrections,
                                     "interrupted by the user")
            raise Interrupted(scurve) from None
        return recorder.scurve(rig, frequency_hz, self.name, status_text, rig.time,
                               time.perf_counter() - start, self.records_corrections, message)


def warm(config: Config) -> None:
    """Run a two-point S-curve of ``config``'s strategy at its first frequency and throw it
    away: numba loads each kernel from its on-disk cache (or compiles it) at its first call, and a
    forked worker takes its copy-on-write page faults here rather than in its first S-curve."""
    s = config.strategy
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
    rig.settings[loop.S_TOL] = 0.0  # run the full calibration
    seg = rig.run(loop.MODE_LMS if rig.config.strategy.type in ("stepped", "swept") else loop.MODE_UNCORRECTED,
                  CALIBRATION_PERIODS)
    floor = noise_floor(seg.x, s.buffer_periods)
    tol = AUTO_TOLERANCE_FACTOR * max(floor, 1e-15)
    rig.settings[loop.S_TOL] = tol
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
