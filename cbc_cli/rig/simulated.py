"""The simulated rig, in-process: the config packed into kernel arrays and the numba loop
(:mod:`cbc_cli.kernels.loop`; the phase-locked loop's :mod:`cbc_cli.kernels.pll`)."""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from ..config import Config
from ..kernels import loop
from ..kernels import pll as pll_kernel
from ..nonlinearity import pack, total_derivatives
from .base import (MODE_LMS, PeriodHistory, Recording, Rig, Segment, lock_decay, reference_coefficients,
                   runaway_limit, wait_budget)
from .protocol import fourier_series

NO_TABLE = np.zeros(2)   # the table player's values when none plays (kernels.target)

# RK4 phase advance per integration step [rad] at the fastest plant rate (convergence study
# in tests/test_kernels.py: halving the step changes the identified force by < 1e-5)
MAX_PHASE_PER_STEP = 0.1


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


class SimulatedRig(Rig):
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
        self.settings[loop.S_RUNAWAY] = runaway_limit(config)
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
        self.wait_budget = wait_budget(strat)
        self.state = np.zeros(2 * self.plant.shape[0])
        self.counters = np.zeros(2, dtype=np.int64)
        self.reference = np.zeros(2)
        self.reference_nf = np.zeros(nb)
        self.weights = np.zeros(nb)
        self.history = PeriodHistory(nb)
        self._stats = np.zeros(3)
        self._point = np.zeros(2 * nb + 1)
        self._last = np.zeros((2, 0))     # the last period's samples (x m, f N), sized in run()
        self._advance = loop.kernel_for(self.plant, self.poly, self.terms, self.settings, self.options)

    @property
    def time(self) -> float:
        """Experiment time since the S-curve started [s]."""
        return float(self.counters[0]) * self.dt

    @property
    def tolerance(self) -> float:
        return float(self.settings[loop.S_TOL])

    @tolerance.setter
    def tolerance(self, value: float) -> None:
        self.settings[loop.S_TOL] = value

    @property
    def runaway_limit(self) -> float:
        """|x| beyond which a call ends as RUNAWAY [m] (inf: never)."""
        return float(self.settings[loop.S_RUNAWAY])

    @runaway_limit.setter
    def runaway_limit(self, value: float) -> None:
        self.settings[loop.S_RUNAWAY] = value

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
        self._make_room(self.settings[loop.S_OMEGA])
        code, written = self._advance(
            self.plant, self.poly, self.terms, self.settings, self.options, self.state,
            self.counters, self.reference, self.reference_nf, self.weights, self.delay_line, self.drift,
            out_x, out_f, out_t, out_r, out_s, self._stats, self._point, self._last,
        )
        start = self.history.n
        self.history.n += written
        return Segment(int(code), self.history, start, written, float(self._stats[0]), int(self._stats[1]),
                       self._point.copy())

    def _make_room(self, omega: float) -> None:
        """``_last`` wide enough for a period at ``omega`` [rad/s], and emptied (before a run)."""
        room = int(math.ceil(2.0 * math.pi / (omega * self.dt))) + 1
        if self._last.shape[1] < room:
            self._last = np.zeros((2, room))
        self._stats[2] = 0

    def last_period(self):
        """The last whole period of the latest :meth:`run`, sample by sample: (x [m] as measured,
        f [N] as applied), or None before any."""
        n = int(self._stats[2])
        return (self._last[0, :n].copy(), self._last[1, :n].copy()) if n else None

    def record(self, mode: int, perturbations: np.ndarray) -> Recording:
        """:meth:`Rig.record` on the simulated plant: the target's per-sample loop
        (:func:`cbc_cli.kernels.target.run_samples`, the same sensors, delay, amplifier and RK4) from
        this rig's state, one call per period with the reference's Fourier series plus that
        period's perturbation, the LMS running on (as on a target); the periods are the loop's own
        (its counters carry on after)."""
        from ..kernels import target as tk

        pert = np.atleast_2d(np.asarray(perturbations, dtype=float))
        omega, dt = self.settings[loop.S_OMEGA], self.dt
        spp = 2.0 * math.pi / (omega * dt)
        origin = self.settings[loop.S_PHASE_ORIGIN]
        i0, p0 = int(self.counters[0]), int(self.counters[1])
        bounds = [i0] + [int(math.ceil(origin + (p0 + j) * spp)) for j in range(1, pert.shape[0] + 1)]
        base = reference_coefficients(self, mode)
        control = np.zeros(tk.N_CONTROL)
        control[tk.C_FREQ] = omega / (2.0 * math.pi)
        control[tk.C_KP], control[tk.C_KD] = self.settings[loop.S_KP], self.settings[loop.S_KD]
        control[tk.C_MU] = self.settings[loop.S_MU] if mode == MODE_LMS else 0.0
        control[tk.C_ARMED] = 1.0
        weights = self.weights if mode == MODE_LMS else np.zeros(2 * self.harmonics + 1)
        forcing = np.zeros(2 * tk.SERIES + 1)
        out = np.empty((bounds[-1] - i0, tk.N_VALUES))
        for j in range(pert.shape[0]):
            coeffs = base.copy()
            coeffs[:pert.shape[1]] += pert[j]
            control[tk.C_PHASE] = (((bounds[j] - origin) * omega * dt) / (2.0 * math.pi)) % 1.0
            tk.run_samples(self.plant, self.poly, self.terms, self.settings, self.options, control, self.state,
                           bounds[j], self.delay_line, self.drift, fourier_series(coeffs, tk.SERIES), forcing,
                           weights, NO_TABLE, out[bounds[j] - i0:bounds[j + 1] - i0])
        self.counters[0] = bounds[-1]
        self.counters[1] = p0 + pert.shape[0]
        return Recording(2.0 * math.pi * out[:, 5], out[:, 0].copy(), out[:, 1].copy(), out[:, 2].copy(), dt, omega,
                         [0, out.shape[0]])

    def retune(self, frequency_hz: float) -> None:
        """Change the excitation frequency between two calls with the phase continuous: the next
        sample's phase w t stays what it was, and the period count restarts from it (the
        plant's state, the reference, the LMS weights and the delay line carry over)."""
        i = float(self.counters[0])
        old = self.settings[loop.S_OMEGA] * self.dt
        phase = ((i - self.settings[loop.S_PHASE_ORIGIN]) * old) % (2.0 * math.pi)
        new = 2.0 * math.pi * float(frequency_hz) * self.dt
        if phase > 2.0 * math.pi - new:
            # within a sample of the phase's zero: the period that would end there would hold no
            # sample (a zero-length period); the next one starts the count instead
            phase -= 2.0 * math.pi
        self.frequency_hz = float(frequency_hz)
        self.settings[loop.S_OMEGA] = new / self.dt
        self.settings[loop.S_PHASE_ORIGIN] = i - phase / new
        self.counters[1] = 0


class SimulatedPllRig(SimulatedRig):
    """The simulated rig driven by the phase-locked loop: the CBC rig's plant, sensors, delay and
    amplifier (no CBC controller), with the PLL's LMS filters and PI state
    (:mod:`cbc_cli.kernels.pll`)."""

    def __init__(self, config, frequency_hz, kp, ki, frequency_bound: float):
        super().__init__(config, frequency_hz)
        nb = 2 * self.harmonics + 1
        self.wx = np.zeros(nb)
        self.wf = np.zeros(nb)
        self.pll = np.zeros(pll_kernel.N_PLL)
        w0 = 2 * math.pi * frequency_hz
        self.gains = (kp, ki)
        self.pll[pll_kernel.P_OMEGA_MIN] = w0 / frequency_bound
        self.pll[pll_kernel.P_OMEGA_MAX] = w0 * frequency_bound
        self.pll[pll_kernel.P_OMEGA_I] = w0
        self.pll[pll_kernel.P_PHASE_TOL] = math.radians(config.strategy.phase_tolerance)
        self.pll[pll_kernel.P_DECAY] = lock_decay(config, frequency_hz)
        self.pll[pll_kernel.P_HARMONIC] = config.strategy.harmonic
        self.pll[pll_kernel.P_SUBHARMONIC] = config.strategy.subharmonic
        self._tolerance = self.settings[loop.S_TOL]

    # the lock's steady-state tolerance [m] is the base's _tolerance; the loop's own is set per drive()
    tolerance = Rig.tolerance

    def set(self, force=None, phase_deg=None, locked=True, ramp=0.0):
        """The drive's amplitude [N], the lag held [deg], the PI law on or off, and a feed-forward
        rate of the frequency [rad/s^2]."""
        self.pll[pll_kernel.P_RAMP] = ramp
        if force is not None:
            self.pll[pll_kernel.P_FORCE] = force
        if phase_deg is not None:
            self.pll[pll_kernel.P_TARGET] = math.radians(phase_deg)
        self.pll[pll_kernel.P_KP], self.pll[pll_kernel.P_KI] = self.gains if locked else (0.0, 0.0)

    def inject(self, amplitude: float, phase_deg: float = 0.0) -> None:
        """A subharmonic's transfer: add G sin(theta - gamma) [N] at the base frequency (0: none)."""
        self.pll[pll_kernel.P_INJECT] = float(amplitude)
        self.pll[pll_kernel.P_INJECT_PHASE] = math.radians(phase_deg)

    def hold(self, frequency_hz: float) -> None:
        """Hold the phase generator at ``frequency_hz`` [Hz] (the loop open: set(locked=False))."""
        self.pll[pll_kernel.P_OMEGA_I] = 2 * math.pi * float(frequency_hz)

    def judge_lock(self, on: bool) -> None:
        """Whether the steady-state test also asks the lag to be locked (off: the frequency is held)."""
        if on:
            self.pll[pll_kernel.P_PHASE_TOL] = math.radians(self.config.strategy.phase_tolerance)
            self.pll[pll_kernel.P_DECAY] = lock_decay(self.config, self.frequency_hz)
        else:
            self.pll[pll_kernel.P_PHASE_TOL] = math.inf
            self.pll[pll_kernel.P_DECAY] = 0.0

    def drive(self, periods: int, steady: bool):
        """Run ``periods`` periods (steady: stop at the first passed test). Returns (status, x, f,
        frequency [Hz], largest |phase error| [rad]) per period."""
        nb = 2 * self.harmonics + 1
        out_x, out_f = np.empty((periods, nb)), np.empty((periods, nb))
        out_t, out_w, out_e = np.empty(periods), np.empty(periods), np.empty(periods)
        self.settings[loop.S_TOL] = self._tolerance if steady else 0.0
        self.options[loop.O_MAX_PERIODS] = periods
        self._make_room(self.pll[pll_kernel.P_OMEGA_MIN])   # a period at the lock's lowest frequency fits
        code, n = pll_kernel.advance(self.plant, self.poly, self.terms, self.settings, self.options, self.pll,
                                     self.state, self.counters, self.delay_line, self.drift, self.wx, self.wf,
                                     out_x, out_f, out_t, out_w, out_e, self._stats, self._last)
        return int(code), out_x[:n], out_f[:n], out_w[:n], out_e[:n]

    @property
    def omega(self) -> float:
        """The frequency the PI law holds now (its integral part) [rad/s]."""
        return float(self.pll[pll_kernel.P_OMEGA_I])

    @property
    def frequency(self) -> float:
        """The frequency the PI law holds now [Hz]."""
        return self.pll[pll_kernel.P_OMEGA_I] / (2 * math.pi)
