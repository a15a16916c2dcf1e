"""The YAML config (docs/reference/config.md) as strict pydantic models; ``load_config`` is the only way in.

Validation happens once, here: unknown keys, wrong types, non-finite numbers, impossible
values and cross-field conflicts all raise :class:`ConfigError` with one line naming the field.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Literal, Optional, Union

import yaml
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from .errors import InputError
from .nonlinearity import REGISTRY, AnyTerm

SCURVE_STRATEGIES = ("offline", "stepped", "swept", "uncorrected")   # one S-curve per frequency
CURVE_STRATEGIES = ("pll", "backbone", "arclength")                   # one curve across frequencies
FOLD_STRATEGIES = ("folds",)     # the fold curve in (frequency, force), from a seeding S-curve
STRATEGIES = SCURVE_STRATEGIES + CURVE_STRATEGIES + FOLD_STRATEGIES

# Fourier analysis needs harmonic H of the highest frequency sampled at least this many times per cycle
MIN_SAMPLES_PER_HARMONIC_CYCLE = 4.0


class _SafeLoader(yaml.SafeLoader):
    """yaml.SafeLoader that also reads YAML 1.2 floats such as ``3.0e11`` (YAML 1.1 needs ``3.0e+11``)."""


_SafeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def safe_load(text: str):
    """yaml.safe_load with YAML 1.2 exponent floats; constructs plain data only."""
    return yaml.load(text, Loader=_SafeLoader)  # noqa: S506 - a SafeLoader subclass


class ConfigError(InputError):
    """A config problem; str() is one line naming the field and the problem."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Mode(_Model):
    """One mode seen at the drive point: x_drive = sum of the modal displacements."""

    natural_frequency: float = Field(gt=0.0, description="natural frequency [Hz]")
    damping_ratio: float = Field(ge=0.0, description="damping ratio [-]")
    modal_mass: float = Field(gt=0.0, description="modal mass seen at the drive point [kg]")


def _mck(mass, natural_frequency, stiffness, damping_ratio, damping):
    """(m, c, k) from either description; one formula for single-mode and modal configs."""
    k = stiffness if stiffness is not None else mass * (2.0 * math.pi * natural_frequency) ** 2
    c = damping if damping is not None else 2.0 * damping_ratio * math.sqrt(k * mass)
    return mass, c, k


class System(_Model):
    mass: Optional[float] = Field(None, gt=0.0, description="modal mass [kg]")
    natural_frequency: Optional[float] = Field(None, gt=0.0, description="natural frequency [Hz] (or stiffness)")
    stiffness: Optional[float] = Field(None, gt=0.0, description="linear stiffness [N/m] (or natural_frequency)")
    damping_ratio: Optional[float] = Field(None, ge=0.0, description="damping ratio [-] (or damping)")
    damping: Optional[float] = Field(None, ge=0.0, description="viscous damping [N s/m] (or damping_ratio)")
    modes: Optional[list[Mode]] = Field(None, min_length=1, description="alternative: several modes at the drive point")
    nonlinearity: list[AnyTerm] = Field(default_factory=list, description="terms acting at the drive point, summed (their types below)")

    @model_validator(mode="after")
    def _one_of_each(self):
        if self.modes is not None:
            given = [k for k in ("mass", "natural_frequency", "stiffness", "damping_ratio", "damping")
                     if getattr(self, k) is not None]
            if given:
                raise ValueError(f"give either modes or the single-mode keys, not both (found {', '.join(given)})")
            return self
        if self.mass is None:
            raise ValueError("mass: required key missing (or give modes)")
        if (self.natural_frequency is None) == (self.stiffness is None):
            raise ValueError("give exactly one of natural_frequency [Hz] and stiffness [N/m]")
        if (self.damping_ratio is None) == (self.damping is None):
            raise ValueError("give exactly one of damping_ratio and damping [N s/m]")
        return self

    @property
    def modal(self) -> list[tuple[float, float, float]]:
        """(m [kg], c [N s/m], k [N/m]) of each mode at the drive point (one for a single mode)."""
        if self.modes is not None:
            return [_mck(m.modal_mass, m.natural_frequency, None, m.damping_ratio, None) for m in self.modes]
        return [_mck(self.mass, self.natural_frequency, self.stiffness, self.damping_ratio, self.damping)]

    @property
    def target_mode(self) -> tuple[float, float, float]:
        """The mode whose (m, c, k) stand for the system in single-mode formulas: the one with the
        largest drive-point receptance peak 1/(c w_n) (mode 3 of the beam preset)."""
        return max(self.modal, key=lambda mck: 1.0 / max(mck[1] * math.sqrt(mck[2] / mck[0]), 1e-300))

    def mode_at(self, frequency_hz: float) -> tuple[float, float, float]:
        """The mode (m, c, k) with the largest drive-point receptance |1 / (k - m w^2 + i c w)| at
        ``frequency_hz``: the one a test near that frequency locks on or continues along."""
        w = 2.0 * math.pi * float(frequency_hz)
        return max(self.modal, key=lambda mck: 1.0 / max(abs(complex(mck[2] - mck[0] * w * w, mck[1] * w)), 1e-300))

    @property
    def linear_stiffness(self) -> float:
        """k [N/m] (of the target mode for a modal system)."""
        return self.target_mode[2]

    @property
    def linear_damping(self) -> float:
        """c [N s/m] (of the target mode for a modal system)."""
        return self.target_mode[1]

    @property
    def natural_angular_frequency(self) -> float:
        """w_n = sqrt(k/m) [rad/s]."""
        m, c, k = self.target_mode
        return math.sqrt(k / m)


class Controller(_Model):
    kp: float = Field(0.0, description="proportional gain [N/m]")
    kd: float = Field(400.0, description="derivative gain [N s/m]")


class Strategy(_Model):
    type: Literal["offline", "stepped", "swept", "uncorrected", "pll", "backbone", "arclength", "folds"] = Field(
        "stepped", description="offline, stepped, swept, uncorrected: S-curves (the paper); arclength: the FRC at constant force by CBC; pll: a phase-controlled FRC; backbone: phase resonance; folds: the folds of the S-curves followed in frequency and force, through the cusp")
    amplitude_start: Optional[float] = Field(None, gt=0.0, description="reference X*_f at the first point [m] (S-curve strategies)")
    amplitude_stop: Optional[float] = Field(None, gt=0.0, description="reference X*_f at the last point [m] (S-curve strategies)")
    amplitude_step: float = Field(1.0e-5, gt=0.0, description="step h of X*1s between points [m]")
    sweep_rate: float = Field(4.0e-5, gt=0.0, description="eta, the rate the reference X*1s is swept at (swept) [m/s]")
    interval_periods: int = Field(10, ge=1, description="the steady-state test runs every this many periods (Fig. 10) [periods]")
    buffer_periods: int = Field(5, ge=2, description="... over the last this many periods, whose mean is the point [periods]")
    tol_convergence: Union[float, Literal["auto"]] = Field(
        2.0e-7, description="[m]; 'auto': 3x the steady-state indicator's noise floor, measured at the first point")
    tol_invasiveness_abs: float = Field(0.01, gt=0.0, description="offline: stop correcting when max|F_nf| < this [N] ...")
    tol_invasiveness_rel: float = Field(0.01, gt=0.0, description="... or max|F_nf| / F_f < this [-]")
    max_corrections: int = Field(20, ge=0, description="offline: corrections per point at most")
    lms_step: Optional[float] = Field(None, gt=0.0, description="LMS mu [-]; default 10/sample_rate")
    lms_extrapolation: bool = Field(False, description="stepped: start each point's LMS weights on the straight line through the last two points' (a secant along the S-curve), so that the LMS has only the curve's bend to follow")
    first_point_periods: int = Field(0, ge=0, le=100000, description="stepped: the points before the weights can be predicted (the first; the first two with lms_extrapolation) run this many periods before their steady-state test, while the LMS converges from zero [periods]")
    # pll and arclength: the force held; pll: the phase lag stepped; backbone: the force stepped at 90 deg
    force_amplitude: Optional[float] = Field(None, gt=0.0, description="excitation force held [N] (pll, arclength)")
    phase_start: Optional[float] = Field(None, description="phase lag of the response behind the force at the first point [deg] (pll)")
    phase_stop: Optional[float] = Field(None, description="phase lag of the last point [deg] (pll)")
    phase_step: float = Field(2.0, description="[deg] (pll); its sign must lead from phase_start to phase_stop")
    force_start: Optional[float] = Field(None, gt=0.0, description="force of the first backbone point [N] (backbone)")
    force_stop: Optional[float] = Field(None, gt=0.0, description="force of the last backbone point [N] (backbone)")
    force_step: float = Field(0.05, description="[N] (backbone); its sign must lead from force_start to force_stop")
    frequency_start: Optional[float] = Field(None, gt=0.0, description="folds: the seeding S-curve's frequency, where the fold curve starts [Hz]")
    frequency_stop: Optional[float] = Field(None, gt=0.0, description="folds: the far end of the fold curve [Hz]; at a cusp the curve turns onto the other branch")
    harmonic: int = Field(1, ge=1, description="pll, backbone: the response's harmonic k whose lag behind k times the forcing phase the lock holds (3 near a third of a natural frequency: the 3:1 superharmonic resonance) [-]")
    subharmonic: int = Field(1, ge=1, description="pll: nu > 1 measures a 1:nu subharmonic branch: the response's period is nu forcing periods (the phase generator at the forcing frequency over nu, the force on its harmonic nu); the run transfers the structure onto the branch from rest at the start frequency, then steps the forcing frequency to frequency_stop [-]")
    frequency_step: float = Field(0.05, gt=0.0, description="pll with subharmonic: the forcing frequency's step along the branch [Hz]")
    phase_tolerance: float = Field(1.0, gt=0.0, description="a PLL point is taken when the phase error stays within this [deg]")
    pll_kp: Optional[float] = Field(None, ge=0.0, description="PI gain of the phase-locked loop [rad/s per rad]; default: the closed-form design")
    pll_ki: Optional[float] = Field(None, ge=0.0, description="integral gain of the phase-locked loop [rad/s^2 per rad]; default: the closed-form design")
    # arclength: pseudo-arclength in (frequency / half-power bandwidth, X* / linear resonant amplitude)
    arclength_step: float = Field(0.5, gt=0.0, description="first step along the curve [scaled units] (arclength)")
    arclength_step_min: float = Field(0.01, gt=0.0, description="step floor: below it the run ends as diverged [scaled]")
    arclength_step_max: float = Field(1.0, gt=0.0, description="largest step along the curve [scaled]")
    max_points: int = Field(400, ge=2, description="point budget of a pll, backbone or arclength run")
    seed_frequency: Optional[float] = Field(None, gt=0.0, description="arclength: measure the S-curve here first [Hz] (amplitude_start/stop/step) and trace a branch from every crossing of its force with force_amplitude, isolas included")
    corrector_iterations: int = Field(6, ge=1, description="corrector evaluations before a step is retried at half the step")
    corrector_tolerance: float = Field(0.004, gt=0.0, description="|F_f / force_amplitude - 1| accepted by the corrector [-]")
    harmonic_cancellation: Literal["lms", "offline", "host"] = Field(
        "lms", description="arclength: higher harmonics cancelled online by the LMS, or by offline corrections; host (stepped, swept, arclength on a target without an LMS, where it is the default): the host cancels them period by period")

    @model_validator(mode="after")
    def _range(self):
        if self.tol_convergence != "auto" and not self.tol_convergence > 0:
            raise ValueError(f"tol_convergence: must be > 0 m or 'auto', got {self.tol_convergence!r}")
        t = self.type
        need = {"pll": ("force_amplitude",) + (("phase_start", "phase_stop") if self.subharmonic == 1 else
                                               ("frequency_stop",)),
                "backbone": ("force_start", "force_stop"),
                "arclength": ("force_amplitude",),
                "folds": ("amplitude_start", "amplitude_stop", "frequency_start", "frequency_stop")}.get(
                    t, ("amplitude_start", "amplitude_stop"))
        for key in need:
            if getattr(self, key) is None:
                raise ValueError(f"strategy.{key}: required key missing (strategy {t})")
        if self.seed_frequency is not None:
            if t != "arclength":
                raise ValueError(f"strategy.seed_frequency: only arclength starts from an S-curve (strategy {t})")
            for key in ("amplitude_start", "amplitude_stop"):
                if getattr(self, key) is None:
                    raise ValueError(f"strategy.{key}: required key missing (the seeding S-curve of seed_frequency)")
            if self.amplitude_stop <= self.amplitude_start:
                raise ValueError(f"amplitude_stop ({self.amplitude_stop:g} m) must be greater than "
                                 f"amplitude_start ({self.amplitude_start:g} m)")
        if self.subharmonic != 1 and t != "pll":
            raise ValueError(f"strategy.subharmonic: only pll measures a subharmonic branch (strategy {t})")
        if self.subharmonic != 1 and self.harmonic != 1:
            raise ValueError("strategy.subharmonic: a subharmonic run follows the base frequency's own component; "
                             f"harmonic must be 1 (got {self.harmonic})")
        if self.harmonic != 1 and t not in ("pll", "backbone"):
            raise ValueError(f"strategy.harmonic: only a phase-locked loop (pll, backbone) follows a harmonic "
                             f"other than the fundamental (strategy {t})")
        if t == "folds" and self.frequency_start == self.frequency_stop:
            raise ValueError(f"strategy.frequency_stop: must differ from frequency_start ({self.frequency_start:g} Hz)")
        if t in SCURVE_STRATEGIES + FOLD_STRATEGIES and self.amplitude_stop <= self.amplitude_start:
            raise ValueError(
                f"amplitude_stop ({self.amplitude_stop:g} m) must be greater than "
                f"amplitude_start ({self.amplitude_start:g} m)"
            )
        if t == "pll" and self.subharmonic == 1:
            for key in ("phase_start", "phase_stop"):
                v = getattr(self, key)
                if not 0.0 < v < 180.0:
                    raise ValueError(f"strategy.{key}: {v:g} deg is outside (0, 180): a single mode's phase lag "
                                     "behind the force lies between 0 and 180 deg")
            _steps_reach("phase", self.phase_start, self.phase_stop, self.phase_step, "deg")
        if t == "backbone":
            _steps_reach("force", self.force_start, self.force_stop, self.force_step, "N")
        if self.arclength_step_min >= self.arclength_step_max:
            raise ValueError("strategy.arclength_step_min: must be smaller than arclength_step_max")
        return self

    @property
    def continuation(self) -> bool:
        """A curve strategy (pll, backbone, arclength): one curve across frequencies, not S-curves."""
        return self.type in CURVE_STRATEGIES


def _steps_reach(name, start, stop, step, unit):
    """A stepped parameter must reach its stop from its start: a non-zero step of the right sign."""
    if start == stop:
        return
    if step == 0 or (stop - start) * step < 0:
        raise ValueError(f"strategy.{name}_step: {step:g} {unit} cannot reach {name}_stop {stop:g} {unit} from "
                         f"{name}_start {start:g} {unit} (give a step of sign {'+' if stop > start else '-'})")


class FrequencyRange(_Model):
    start: float = Field(gt=0.0, description="first frequency [Hz]")
    stop: float = Field(gt=0.0, description="last frequency [Hz]")
    num: int = Field(ge=1, description="number of frequencies, evenly spaced from start to stop")

    @model_validator(mode="after")
    def _order(self):
        if self.num > 1 and self.stop <= self.start:
            raise ValueError(f"stop ({self.stop:g} Hz) must be greater than start ({self.start:g} Hz)")
        return self


class Experiment(_Model):
    frequencies: Union[list[float], FrequencyRange] = Field(description="[Hz]: one S-curve per frequency; pll/backbone: [f] where the lock starts; arclength: [f_start, f_end]")
    sample_rate: float = Field(10000.0, gt=0.0, description="controller and measurement rate [Hz]")
    harmonics: int = Field(5, ge=1, le=50, description="H: harmonics estimated and cancelled")
    measurement_noise: float = Field(0.0, ge=0.0, description="displacement noise std [m]")
    seed: int = Field(0, ge=0, description="seed of the noise; S-curve i uses a stream derived from (seed, i)")

    @model_validator(mode="after")
    def _positive(self):
        if isinstance(self.frequencies, list):
            if not self.frequencies:
                raise ValueError("frequencies: give at least one frequency")
            for j, f in enumerate(self.frequencies):
                if not f > 0.0:
                    raise ValueError(f"frequencies[{j}]: {f:g} Hz must be positive")
        return self

    @property
    def frequency_list(self) -> list[float]:
        """The excitation frequencies [Hz], in order."""
        fr = self.frequencies
        if isinstance(fr, list):
            return [float(f) for f in fr]
        if fr.num == 1:
            return [fr.start]
        return [fr.start + (fr.stop - fr.start) * j / (fr.num - 1) for j in range(fr.num)]


class Hardware(_Model):
    """Sensor and actuator of the rig (``rig:``); every key optional, the default is ideal."""

    velocity_noise: float = Field(0.0, ge=0.0, description="std of the velocity measurement noise [m/s]")
    displacement_drift: float = Field(
        0.0, ge=0.0, description="stationary std of a slow drift on the displacement channel [m]")
    drift_time: Optional[float] = Field(
        None, gt=0.0, description="time constant of the drift (second-order Gauss-Markov) [s]")
    adc_bits: Optional[int] = Field(None, ge=2, le=32, description="ADC resolution of both channels [bits]")
    displacement_range: Optional[float] = Field(None, gt=0.0, description="ADC full scale, displacement [m]")
    velocity_range: Optional[float] = Field(None, gt=0.0, description="ADC full scale, velocity [m/s]")
    delay_samples: int = Field(0, ge=0, le=1000, description="computation delay [whole samples]")
    amplifier_gain: Optional[float] = Field(None, gt=0.0, description="force per volt of command [N/V]")
    voltage_limit: Optional[float] = Field(None, gt=0.0, description="amplifier output limit [V]")

    @model_validator(mode="after")
    def _pairs(self):
        if self.adc_bits is not None and (self.displacement_range is None or self.velocity_range is None):
            raise ValueError("adc_bits needs displacement_range [m] and velocity_range [m/s]")
        if self.displacement_drift > 0.0 and self.drift_time is None:
            raise ValueError("displacement_drift needs drift_time [s]")
        if (self.amplifier_gain is None) != (self.voltage_limit is None):
            raise ValueError("give amplifier_gain [N/V] and voltage_limit [V] together")
        return self


class Channel(_Model):
    """How one of a helic-standard device's sources reads in SI: SI = scale x (reading - offset)."""

    source: str = Field(min_length=1, max_length=15, description="the device's source (stream channel) name, e.g. laser")
    unit: str = Field(max_length=7, description="the unit the device declares for that source, e.g. mm or V (checked against the device)")
    scale: float = Field(description="SI per device unit: m per unit (displacement), N per unit (force), m/s per unit (velocity)")
    offset: Union[float, Literal["auto"]] = Field(
        0.0, description="the reading at zero [device units]; auto (displacement): the rest reading, measured before arming")

    @model_validator(mode="after")
    def _finite(self):
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise ValueError(f"scale: must be finite and non-zero, got {self.scale!r}")
        if self.offset != "auto" and not math.isfinite(self.offset):
            raise ValueError(f"offset: must be finite or 'auto', got {self.offset!r}")
        return self


class Channels(_Model):
    """A helic-standard device's sources for displacement, force and (optional) velocity."""

    displacement: Channel = Field(description="the feedback input: the displacement sensor (e.g. laser [mm], scale 1e-3 m/mm)")
    force: Channel = Field(description="the force sensor (e.g. an ADC channel [V], scale in N/V)")
    velocity: Optional[Channel] = Field(None, description="a velocity sensor, if the device has one (stability from data needs it)")

    @model_validator(mode="after")
    def _offsets(self):
        for name in ("force", "velocity"):
            ch = getattr(self, name)
            if ch is not None and ch.offset == "auto":
                raise ValueError(f"{name}.offset: auto is for the displacement (its rest reading); give a number")
        return self


DEVICE_STANDARD = "helic-standard"


class Target(_Model):
    """A real-time target to run the strategies on (``target:``); absent: the simulated rig."""

    protocol: Literal["helic-v3"] = Field("helic-v3", description="the target's protocol: helic-daq v3")
    host: str = Field("127.0.0.1", min_length=1, description="the target's address")
    port: int = Field(2350, ge=1, le=65534, description="its control (TCP) port; the stream's is port + 1")
    timeout_s: float = Field(2.0, gt=0.0, le=600.0, description="no answer or no stream for this long: the link is lost [s]")
    trip_displacement: Optional[float] = Field(
        None, gt=0.0, description="the target's latched trip on |x| [m]; default 4 x the largest amplitude of the run")
    guard_displacement: Optional[float] = Field(
        None, gt=0.0, description="the host's displacement guard, tighter than the trip [m]; default 3 x the largest amplitude")
    align_steps: Optional[bool] = Field(
        None, description="send each change of the reference so that it lands at the excitation phase's zero, as the simulated rig's steps do (a step elsewhere kicks the structure's low modes); default: when the system has several modes")
    device: Literal["cbc", "helic-standard"] = Field(
        "cbc", description="the device's dialect: cbc (SI parameters x, v, f, ctrl_kp, ctrl_kd, an optional LMS) or helic-standard (helic-daq's StandardProgram: its PID in device units, no LMS)")
    channels: Optional[Channels] = Field(None, description="helic-standard: how the device's sources read in SI (required there)")
    actuator_gain: Optional[float] = Field(None, gt=0.0, description="helic-standard: the force per output volt of the amplifier and shaker [N/V] (required there)")
    tau_d: float = Field(0.0, ge=0.0, description="helic-standard: the PID's derivative low-pass ctrl_tau_d [s] the host writes (0: the backward difference alone)")

    def limits(self, largest_amplitude: float) -> tuple[float, float]:
        """(host guard, target trip) [m] for a run whose largest amplitude is ``largest_amplitude``."""
        trip = self.trip_displacement or TRIP_FACTOR * largest_amplitude
        guard = self.guard_displacement or min(GUARD_FACTOR * largest_amplitude, 0.9 * trip)
        return guard, trip

    @property
    def standard(self) -> bool:
        return self.device == DEVICE_STANDARD

    @model_validator(mode="after")
    def _dialect(self):
        if self.device == DEVICE_STANDARD:
            for key in ("channels", "actuator_gain"):
                if getattr(self, key) is None:
                    raise ValueError(f"target.{key}: required with device: helic-standard")
        elif self.channels is not None or self.actuator_gain is not None:
            raise ValueError("target.channels and target.actuator_gain: only with device: helic-standard")
        return self

    @model_validator(mode="after")
    def _tighter(self):
        if self.trip_displacement and self.guard_displacement and self.guard_displacement >= self.trip_displacement:
            raise ValueError(f"target.guard_displacement: {self.guard_displacement:g} m must be tighter than "
                             f"trip_displacement {self.trip_displacement:g} m")
        return self


class Stability(_Model):
    """Stability from data (``stability:``): at every converged point the rig is perturbed and the
    open-loop Floquet multipliers of the measured orbit are estimated from the recorded response
    and force, without the model (docs: Stability from data). ``stability: {}`` uses the defaults."""

    perturbation: float = Field(0.02, gt=0.0, le=0.2, description="rms size of the reference's random move each period, relative to the point's X_f [-]")
    periods: int = Field(20, ge=4, le=1000, description="periods recorded per point [periods] (the rig time each estimate adds)")


# Defaults per strategy (the unset keys of a phase-locked loop; measured in tests/test_defaults.py)
PLL_LMS_PERIODS = 0.75       # the PLL's LMS phase detector settles (2/mu samples) in this many periods
PLL_INTERVAL_PERIODS = 2     # its steady-state test every 2 periods (a lock settles in tens, not hundreds)
PLL_TOL_FRACTION = 1.7e-4    # tol_convergence: this fraction of the largest force's linear resonant amplitude


def strategy_defaults(config) -> dict:
    """{key: (value, why)} for the keys a strategy leaves unset whose Table 3 default does not suit
    it: the phase-locked loop's (pll, backbone) LMS step, interval and tolerance, derived from the
    sample rate, the start frequency, the damping and the force. Table 3's values are an S-curve's:
    with mu = 10/fs the lock's phase detector takes 2/mu = 2000 samples (16 periods) to answer, and a
    point waits for it."""
    s = config.strategy
    if s.type not in ("pll", "backbone"):
        return {}
    given = s.model_fields_set
    exp = config.experiment
    f0 = exp.frequency_list[0]
    out = {}
    if "lms_step" not in given:
        mu = min(2.0 * f0 / (PLL_LMS_PERIODS * exp.sample_rate), 0.5 * 2.0 / (1.0 + exp.harmonics))
        out["lms_step"] = (float(f"{mu:.3g}"), f"the LMS phase detector settles in {PLL_LMS_PERIODS:g} periods at "
                           f"{f0:g} Hz (2/mu = {2.0 / mu:.0f} samples at {exp.sample_rate:g} Hz)")
    if "interval_periods" not in given:
        out["interval_periods"] = (PLL_INTERVAL_PERIODS, "the lock's steady-state test every 2 periods")
    if "tol_convergence" not in given and s.subharmonic != 1:
        out["tol_convergence"] = ("auto", "a subharmonic orbit's amplitude is not known before it is found")
    elif "tol_convergence" not in given and s.harmonic != 1:
        # a superharmonic's amplitude grows as the force to the power k (X_3 over 1e-6 to 1e-3 m on
        # a backbone): no one absolute tolerance suits every point; the locked loop's noise floor does
        out["tol_convergence"] = ("auto", f"harmonic {s.harmonic}'s amplitude spans decades along the curve: "
                                  "the tolerance from the locked loop's noise floor")
    elif "tol_convergence" not in given:
        m, c, k = config.system.mode_at(f0)
        force = config.largest_force
        amplitude = force / max(c * math.sqrt(k / m), 1e-300)
        tol = float(f"{PLL_TOL_FRACTION * amplitude:.2g}")
        out["tol_convergence"] = (tol, f"{PLL_TOL_FRACTION:g} of the linear resonant amplitude of {force:g} N "
                                  f"({amplitude:.3g} m)")
    return out


SUBHARMONIC_SCALE = 10.0   # a subharmonic run's amplitude scale: this many times the forced response
TRIP_FACTOR = 4.0    # the target's trip, default: this many times the run's largest amplitude
GUARD_FACTOR = 3.0   # the host's guard, default


class Config(_Model):
    _chosen_defaults: dict = PrivateAttr(default_factory=dict)
    name: Optional[str] = Field(None, min_length=1, description="run name; default the file name")
    system: System = Field(description="the structure: one mode or several, and its nonlinearity")
    controller: Controller = Field(default_factory=Controller, description="the CBC controller's PD gains (eq. 5)")
    strategy: Strategy = Field(description="how the test proceeds: the strategy and its settings")
    experiment: Experiment = Field(description="frequencies, sampling, harmonics, noise")
    rig: Hardware = Field(default_factory=Hardware, description="the rig's hardware beyond the paper's ideal one (optional; omitted: an ideal rig)")
    target: Optional[Target] = Field(None, description="a real-time target (helic-daq protocol v3) to run on; absent: the simulated rig, in-process")
    stability: Optional[Stability] = Field(None, description="estimate each converged point's Floquet multipliers from data (absent: no estimate)")
    output: Optional[str] = Field(None, min_length=1, description="results file; default results/<name>.h5")

    @model_validator(mode="after")
    def _cross(self):
        exp = self.experiment
        # the harmonics are of the base frequency: the forcing's, or its 1/nu for a subharmonic run
        fmax = max(exp.frequency_list) / self.strategy.subharmonic
        need = MIN_SAMPLES_PER_HARMONIC_CYCLE * exp.harmonics * fmax
        if exp.sample_rate < need:
            raise ValueError(
                f"experiment.sample_rate: {exp.sample_rate:g} Hz cannot resolve harmonic {exp.harmonics} "
                f"of {'the base frequency ' if self.strategy.subharmonic > 1 else ''}{fmax:g} Hz (needs >= {MIN_SAMPLES_PER_HARMONIC_CYCLE:g} samples per cycle: "
                f">= {need:g} Hz)"
            )
        mu = self.lms_step
        limit = 2.0 / (1.0 + exp.harmonics)
        if mu >= limit:
            raise ValueError(
                f"strategy.lms_step: {mu:g} makes the LMS filter unstable "
                f"(needs mu < 2/(1+harmonics) = {limit:g})"
            )
        freqs = exp.frequency_list
        t = self.strategy.type
        if t in ("pll", "backbone") and len(freqs) != 1:
            raise ValueError(f"experiment.frequencies: {t} starts its lock at one frequency, got {len(freqs)}")
        nu = self.strategy.subharmonic
        if nu > 1:
            if exp.harmonics < 3 * nu:
                raise ValueError(f"experiment.harmonics: {exp.harmonics} harmonics of the base frequency (the forcing's "
                                 f"over {nu}) cannot hold a 1:{nu} subharmonic orbit: the force sits on harmonic {nu} "
                                 f"and a cubic's products reach {3 * nu} (give >= {3 * nu})")
            stop = self.strategy.frequency_stop
            if stop == freqs[0]:
                raise ValueError(f"strategy.frequency_stop: must differ from the start frequency {freqs[0]:g} Hz")
        if self.strategy.harmonic > exp.harmonics:
            raise ValueError(f"strategy.harmonic: {self.strategy.harmonic} is above experiment.harmonics "
                             f"({exp.harmonics}): the lock's harmonic must be one the filters estimate")
        if t == "arclength" and (len(freqs) != 2 or freqs[0] == freqs[1]):
            raise ValueError("experiment.frequencies: arclength continues across [f_start, f_end], two different "
                             f"frequencies, got {freqs}")
        seed = self.strategy.seed_frequency
        if seed is not None and self.stability is not None:
            raise ValueError("stability: not measured on an arclength run from an S-curve (strategy.seed_frequency): "
                             "remove one of them")
        if seed is not None and not min(freqs) < seed < max(freqs):
            raise ValueError(f"strategy.seed_frequency: {seed:g} Hz is outside the span [{min(freqs):g}, "
                             f"{max(freqs):g}] Hz of experiment.frequencies")
        chosen = strategy_defaults(self)
        if chosen:   # the unset keys of a strategy whose needs differ from Table 3's (frozen: set once, here)
            object.__setattr__(self, "strategy", self.strategy.model_copy(
                update={key: value for key, (value, _) in chosen.items()}))
            self._chosen_defaults.update(chosen)
        return self

    @property
    def chosen_defaults(self) -> dict:
        """{strategy key: (value, why)} of the defaults chosen for this config's strategy (``cbc validate``)."""
        return dict(self._chosen_defaults)

    @property
    def largest_force(self) -> Optional[float]:
        """The largest excitation force of a curve strategy [N] (None for S-curve strategies)."""
        s = self.strategy
        if s.type == "backbone":
            return max(s.force_start, s.force_stop)
        return s.force_amplitude if s.type in CURVE_STRATEGIES else None

    @property
    def amplitude_range(self) -> tuple[float, float]:
        """(smallest, largest) response amplitude the run may see [m]: the reference range of an
        S-curve strategy; for a curve strategy, up to the linear resonant amplitude F/(c w_n) of
        its largest force on the target mode (the model's scale, used for the simulated rig's
        integration step and runaway limit only, and by cbc reference)."""
        s = self.strategy
        if s.type in SCURVE_STRATEGIES + FOLD_STRATEGIES:
            return s.amplitude_start, s.amplitude_stop
        if s.subharmonic > 1:   # the forced response off resonance, a subharmonic orbit a few times it
            f = self.experiment.frequency_list[0]
            m, c, k = self.system.mode_at(f / s.subharmonic)
            top = SUBHARMONIC_SCALE * self.largest_force / max(abs(k - m * (2 * math.pi * f) ** 2), 1e-300)
            return 1e-3 * top, top
        m, c, k = self.system.mode_at(self.experiment.frequency_list[0])
        top = self.largest_force / max(c * math.sqrt(k / m), 1e-300)
        return 1e-3 * top, top

    @property
    def lms_step(self) -> float:
        """LMS step mu, default the paper's 10/fs (Table 3)."""
        mu = self.strategy.lms_step
        return 10.0 / self.experiment.sample_rate if mu is None else mu

    def resolved(self) -> dict:
        """The config with every default filled in (what ``cbc validate`` prints and files store).

        The ``rig`` section appears only when it is not the ideal default, so that a config
        without one resolves to a config without one (tools that check configs from outside
        know the core keys only).
        """
        data = self.model_dump(mode="json", exclude_none=True)
        data["strategy"]["lms_step"] = self.lms_step
        if self.rig == Hardware():
            data.pop("rig", None)
        for term in data["system"]["nonlinearity"]:
            if "coefficients" in term:  # exponents back to numbers, integers written as such
                term["coefficients"] = {
                    (int(float(n)) if float(n).is_integer() else float(n)): k
                    for n, k in term["coefficients"].items()
                }
        return data

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.resolved(), sort_keys=False)

    def with_target(self, address: str) -> "Config":
        """A copy that runs on the target at ``address`` (HOST:PORT; ``cbc run --target``), the
        config's other target settings kept."""
        host, sep, port = address.rpartition(":")
        if not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65534:
            raise ConfigError(f"--target: {address!r} is not HOST:PORT (a port 1-65534)")
        base = self.target.model_dump() if self.target is not None else {}
        return self.model_copy(update={"target": Target(**{**base, "host": host, "port": int(port)})})

    def with_sample_rate(self, rate_hz: float) -> "Config":
        """A copy designed and run at ``rate_hz`` [Hz] (a target's own rate rules)."""
        return self.model_copy(update={"experiment": self.experiment.model_copy(update={"sample_rate": float(rate_hz)})})

    def with_strategy(self, strategy_type: str, **changes) -> "Config":
        """A copy with another strategy type (``cbc compare``) and optional strategy changes."""
        strat = self.strategy.model_copy(update={"type": strategy_type, **changes})
        return self.model_copy(update={"strategy": strat})

    def output_path(self) -> Path:
        return Path(self.output) if self.output else Path("results") / f"{self.name}.h5"


# ----------------------------------------------------------------------------- error text


def _location(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


_MODEL_AT = {
    (): Config,
    ("rig",): Hardware,
    ("system",): System,
    ("controller",): Controller,
    ("strategy",): Strategy,
    ("experiment",): Experiment,
}


def _fields_at(loc, data) -> list[str]:
    """Known keys at the location of an unknown key, for did-you-mean."""
    parent = tuple(p for p in loc[:-1] if not isinstance(p, int))
    if parent in _MODEL_AT:
        return list(_MODEL_AT[parent].model_fields)
    if parent[:2] == ("system", "nonlinearity"):
        term = REGISTRY.get((_node(data, loc[:-1]) or {}).get("type"))
        return list(term.model_fields) if term else []
    if parent == ("experiment", "frequencies"):
        return list(FrequencyRange.model_fields)
    return []


def _node(data, loc):
    """The user's mapping at ``loc`` (None where the path does not lead to one)."""
    node = data
    try:
        for part in loc:
            node = node[part]
    except (KeyError, IndexError, TypeError):
        return None
    return node if isinstance(node, dict) else None


def _clean_loc(loc):
    """Drop pydantic's union-branch names ("list[float]", "FrequencyRange", tag values)."""
    out = []
    for j, part in enumerate(loc):
        if isinstance(part, str) and (part in REGISTRY or part in ("list[float]", "FrequencyRange")):
            continue
        if isinstance(part, str) and "[" in part:
            continue
        out.append(part)
    return tuple(out)


def _describe(err, data) -> str:
    loc = _clean_loc(err["loc"])
    where = _location(loc) or "config"
    kind = err["type"]
    if kind == "extra_forbidden":
        key = str(loc[-1])
        known = _fields_at(loc, data)
        given = set(_node(data, loc[:-1]) or ())
        close = (difflib.get_close_matches(key, [k for k in known if k not in given], n=1, cutoff=0.6)
                 or difflib.get_close_matches(key, known, n=1, cutoff=0.6))
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        return f"{where}: unknown key{hint}"
    if kind == "missing":
        return f"{where}: required key missing"
    if kind == "union_tag_invalid":
        tag = err.get("ctx", {}).get("tag", "?")
        return f"{where}.type: unknown term type {tag!r} (known: {', '.join(REGISTRY)})"
    if kind == "union_tag_not_found":
        return f"{where}: term needs a 'type' (one of {', '.join(REGISTRY)})"
    if kind == "literal_error" and loc == ("strategy", "type"):
        return f"strategy.type: unknown strategy {err.get('input')!r} (known: {', '.join(STRATEGIES)})"
    if kind == "finite_number":
        return f"{where}: must be a finite number, got {err.get('input')!r}"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
        if msg.startswith("experiment.") or msg.startswith("strategy.") or msg.startswith("amplitude_stop"):
            return msg
    inp = err.get("input")
    shown = "" if isinstance(inp, (dict, list)) or inp is None else f" (got {inp!r})"
    return f"{where}: {msg}{shown}"


def _pick(errors):
    """The most telling of pydantic's errors: for a union, the branch the user meant."""
    for err in errors:
        if err["type"] in ("extra_forbidden", "union_tag_invalid", "missing", "finite_number"):
            return err
    return errors[0]


def parse_config(data, name: Optional[str] = None) -> Config:
    """Validate a mapping (already parsed YAML) into a :class:`Config`."""
    if not isinstance(data, dict):
        raise ConfigError(f"config: the top level must be a mapping of keys, got {type(data).__name__}")
    if name is not None and "name" not in data:
        data = {**data, "name": name}
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        freq_errs = [e for e in errors if tuple(e["loc"][:2]) == ("experiment", "frequencies")]
        if freq_errs and len(freq_errs) == len(errors):
            value = data.get("experiment", {}).get("frequencies") if isinstance(data.get("experiment"), dict) else None
            wanted = "FrequencyRange" if isinstance(value, dict) else "list[float]"
            branch = [e for e in freq_errs if wanted in [str(p) for p in e["loc"]]]
            if branch:
                errors = branch
            elif not isinstance(value, (dict, list)):
                raise ConfigError(
                    "experiment.frequencies: give a list of frequencies [Hz] or {start, stop, num}"
                ) from None
        raise ConfigError(_describe(_pick(errors), data)) from None


def load_config(path) -> Config:
    """Read and validate a YAML config file; the config's name defaults to the file stem."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{path}: config file not found")
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory, not a config file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read ({exc.__class__.__name__})") from None
    if not text.strip():
        raise ConfigError(f"{path}: config file is empty")
    try:
        data = safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{path}: malformed YAML{where}: {problem}") from None
    if data is None:
        raise ConfigError(f"{path}: config file is empty")
    try:
        return parse_config(data, name=path.stem)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def config_schema() -> dict:
    """The JSON Schema of a config file (``cbc schema``): the models' own, titled, with the
    schema dialect named so that YAML language servers take it."""
    schema = Config.model_json_schema()
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema, "title": "cbc_cli config"}
