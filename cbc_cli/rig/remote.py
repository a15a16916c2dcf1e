"""The remote rig: a helic-daq protocol-v3 target driven over the network.

The target runs the sampled loop (PD toward the reference's Fourier series, the feed-forward
forcing series, an optional LMS); the host does the rest from the stream: it cuts the records
into excitation periods by the ``phase`` source (whole cycles), projects ``x`` and ``f`` onto the
harmonics per period (least squares at the recorded phases, the force corrected to the
zero-order-hold staircase: the estimate of :mod:`cbc_cli.kernels.fourier`), runs the Fig. 10
test and the continuation. A command lands when it lands: records until ``cmd_epoch`` shows it
applied are not used, and periods are counted from the first record after it.

Safety: the rig arms only a healthy target (counters reset, then read back), keeps a host-side
displacement guard tighter than the target's trip, and on every exit path (:meth:`close`)
disarms first, then zeroes forcing, reference, frequency and gains and reads them back.
"""

from __future__ import annotations

import math
import sys
import time
from typing import Optional

import numpy as np

from ..kernels.fourier import zoh_correct
from ..kernels.pll import harmonic_lag, steady_lag_error
from . import protocol as p
from .client import Client, Stream, TargetRefused  # noqa: F401  (Stream, TargetRefused: the rig's errors' names)
from .dialect import REST_SAMPLES, check_units, dialect_for
from .base import (MODE_FIXED, MODE_LMS, LinkLost, PeriodHistory, Recording, Rig, RigError, Segment, lock_decay,
                   reference_coefficients, runaway_limit, status, wait_budget)

HEALTH = ("overruns", "tick_timeouts", "clock_jitter")
STREAMED = ("x", "f", "phase", "cmd_epoch", "out")   # the cbc dialect's (rig.dialect: each dialect's own)
X, F, PHASE, EPOCH, OUT, V = range(6)  # columns of the host's records (V when the target streams it)
UNCOUNTED = ("arm", "diag_reset", "mcu_reboot")   # writes a target's cmd_epoch does not count
LOOP_CHECK_PERIODS = 20   # the loop check: periods at the first point's reference, the last 5 projected
LOOP_CHECK_RATIO = 3.0    # ... the displacement's response within this factor of the design's
INDEX = -1                             # ... and the sample index, last
# the interpreter's thread switch while a rig is open [s]: the stream's reader thread is served
# within half a millisecond instead of Python's 5 ms (the wait between a period's end and the
# next command is rig time lost on a free-running target)
SWITCH_INTERVAL_S = 5e-4
UPTIME_SLACK_MS = 500.0   # an uptime this far short of the one due (wall clock since the last Status) is a reset
HEARTBEAT_S = 1.0         # the host asks for Status at least this often while it only listens
QUIET_FRACTION = 0.05     # at rest: |x| below this fraction of the run's smallest amplitude ...
QUIET_SAMPLES = 2000      # ... for this many samples (a fifth of a second at 10 kHz) ...
QUIET_MAX_S = 5.0         # ... or after this much rig time of quieting, whichever comes first
ARM_TRIES = 3             # arming, retried after a latched trip once the structure has come down
ALIGN_WINDOW = 0.05       # a reference command is sent when it lands within this many turns past the phase's zero
WAIT_BUDGET_FACTOR = 2    # the host PLL's wait budget, in the simulated rig's
MAX_LOCK_ERROR = math.radians(10.0)   # the host PLL's error, clipped
# the host PLL's gains scaled within [SCHEDULE_DOWN, SCHEDULE_UP] (RemotePllRig._schedule): down to a
# quarter near a fold; up by 2 at most off resonance, where the envelope beats at the detuning
# delta_s / tan(lag) (9.8 rad/s at 10 deg on the beam) and a faster lock would ring with it
SCHEDULE_DOWN, SCHEDULE_UP = 0.25, 2.0
# the host's lateness behind the stream [periods] is averaged with this weight per period: the lock's
# gains are placed for the detector's delay plus it (RemotePllRig.detector_bandwidth)
LATE_WEIGHT = 0.02


def uses_host_cancellation(link: Client, config) -> bool:
    """Whether the host cancels the reference's higher harmonics (harmonic_cancellation: host, or
    an LMS strategy on a target without lms_mu, where host is the default)."""
    s = config.strategy
    lms = s.type in ("stepped", "swept") or (s.type == "arclength" and s.harmonic_cancellation != "offline")
    return lms and (s.harmonic_cancellation == "host" or not link.has("lms_mu"))


def check_target(link: Client, config) -> None:
    """Before the first point: the parameters the config's dialect and strategy need, the
    config's sample rate and the streamed sources with their units, each named when wrong."""
    dialect = dialect_for(config)
    missing = [name for name in dialect.required if not link.has(name)]
    if missing:
        raise RigError(f"{link.where}: the target has no parameter {', '.join(map(repr, missing))} (target.device "
                       f"{dialect.name} needs {', '.join(dialect.required)})")
    rate = float(link.status.sample_rate)
    if abs(rate - config.experiment.sample_rate) > 1e-6 * rate:
        raise RigError(f"{link.where}: the target samples at {rate:g} Hz, the config at "
                       f"{config.experiment.sample_rate:g} Hz (experiment.sample_rate)")
    names = dialect.sources(config.stability is not None)
    missing = [n for n in names if n not in link.sources]
    if missing:
        raise RigError(f"{link.where}: the target streams no source {missing[0]!r} (it has {', '.join(link.sources)})")
    check_units(link, dialect)


class RemoteRig(Rig):
    """A CBC rig on a protocol-v3 target at one excitation frequency (the module's docstring)."""

    def __init__(self, config, frequency_hz: float, loop_check: bool = False):
        """``loop_check``: run the loop check before the first point (preflight's rig does)."""
        t = config.target
        self.loop_check = loop_check
        self.config = config
        self.frequency_hz = float(frequency_hz)
        self.harmonics = config.experiment.harmonics
        nb = 2 * self.harmonics + 1
        self.reference = np.zeros(2)
        self.reference_nf = np.zeros(nb)
        self.weights = np.zeros(nb)
        self.history = PeriodHistory(nb)
        self.wait_budget = wait_budget(config.strategy)
        s = config.strategy
        self._tolerance = s.tol_convergence if s.tol_convergence != "auto" else 0.0
        self.limit = runaway_limit(config)
        self.guard, self.trip = t.limits(config.amplitude_range[1])
        self.where = f"helic-v3://{t.host}:{t.port}"
        self.lost_packets = 0
        self.recaptured_periods = 0
        self.link = Client(t.host, t.port, t.timeout_s)
        self._uptime_ms, self._uptime_at = self.link.status.uptime_ms, time.monotonic()
        self._seen_epoch = -1.0
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.stream = None
        self._sent: dict = {}
        self._epoch = 0.0
        self.dialect = dialect_for(config)
        self.streamed = self.dialect.sources(config.stability is not None)
        self._pending = np.zeros((0, len(self.streamed) + 1))
        self._last_period = None   # the latest run's last cycle of records (last_period)
        self._origin: Optional[int] = None
        self._used: Optional[int] = None      # sample index of the last record of the last period used
        self.idle_samples = 0
        self.idle_gaps: list = []
        self._si = True           # records converted to SI as they arrive (not while the rest reading is taken)
        self.align = t.align_steps if t.align_steps is not None else len(config.system.modal) > 1
        self._latency = 0.0    # samples from a command's sending to its landing (learned)
        self._last_index = 0
        try:
            check_target(self.link, config)
            self.host_cancel = uses_host_cancellation(self.link, config)
            self.sample_rate = float(self.link.status.sample_rate)
            self.dt = 1.0 / self.sample_rate
            # the projection's first call loads numba's cached zoh_correct and LAPACK (~0.3 s): before
            # the target runs for us, not during the first wait, where the rig would idle through it
            self._project(np.zeros((4, len(self.streamed) + 1)), 0.1, np.empty(2 * self.harmonics + 1),
                          np.empty(2 * self.harmonics + 1))
            self.stream = self.link.stream(self.streamed)
            self._start()
        except BaseException:
            self.close()
            raise

    # -- commands ---------------------------------------------------------------------------------
    def _set(self, name: str, value) -> None:
        """SetPar, counted in the epoch the records will show once it is applied."""
        key = np.asarray(value, dtype=np.float32).tobytes()
        if self._sent.get(name) == key:
            return
        self.link.set(name, value)
        self._sent[name] = key
        if name not in UNCOUNTED:
            self._epoch += 1.0

    def _set_gains(self, kp: float, kd: float) -> None:
        """The controller's gains for the PD kp [N/m], kd [N s/m], in the device's units."""
        for name, value in self.dialect.gains(kp, kd).items():
            self._set(name, value)

    def _start(self) -> None:
        """Disarmed and zeroed, the gains and the frequency set, the counters reset, then armed and
        read back healthy; the S-curve's time starts at the first record after it."""
        link = self.link
        self._epoch = self._latest_epoch()
        if self.dialect.rest_unknown:
            self._measure_rest()   # disarmed since the connection opened (the protocol's discipline)
        for name in ("arm",):
            self._set(name, 0)
        self._set("target_coeffs", np.zeros(2 * 16 + 1))
        self._set("forcing_coeffs", np.zeros(2 * 16 + 1))
        if link.has("lms_mu"):
            self._set("lms_mu", 0.0)
        if link.has("lms_reset"):
            link.set("lms_reset", 1)
            self._epoch += 1.0
        self._wait_applied()
        self._set("target_coeffs", self.dialect.reference(np.zeros(3)))   # at rest: the rest reading
        if link.has("trip_displacement"):
            self._set("trip_displacement", self.dialect.trip(self.trip))
        # quieting: armed with the reference zero and the config's PD (its damping), the structure
        # comes to rest after the last run; the strategy's own gains follow
        self._set_gains(self.config.controller.kp, self.config.controller.kd)
        self._set("freq", self.frequency_hz)
        if link.has("diag_reset"):
            link.set("diag_reset", 1)
        unhealthy = [n for n in HEALTH if link.has(n) and link.get(n)]
        if unhealthy:
            raise RigError(f"{link.where}: the target is not healthy after diag_reset ({', '.join(unhealthy)} non-zero): "
                           "not arming")
        for attempt in range(ARM_TRIES):
            link.set("arm", 1)
            self._sent["arm"] = np.asarray(1, dtype=np.float32).tobytes()
            self._wait_applied()
            safety = int(link.get("safety"))
            if safety & 1:
                break
            if not safety & 2 or attempt == ARM_TRIES - 1:
                raise RigError(f"{link.where}: the target did not arm (safety = {safety})")
            # a latched trip whose cause is still there (|x| beyond the trip: the structure still
            # rings): arming clears it only once the structure has come down, so wait for that
            self._quiet(0.5 * self.trip)
        self._quiet(QUIET_FRACTION * self.config.amplitude_range[0])
        if self.loop_check and (self.config.controller.kp or self.config.controller.kd):
            self._check_loop()
        kp, kd = self.controller_gains()
        self._set_gains(kp, kd)
        self._origin = None
        self._wait_applied()    # the S-curve's time starts here, at rest, as the simulated rig's does

    def _measure_rest(self) -> None:
        """offset: auto -- the displacement's rest reading, from REST_SAMPLES raw records taken
        disarmed (the structure at rest), before anything is armed."""
        self._si = False
        try:
            buf = self._pending[:0]
            while len(buf) < REST_SAMPLES:
                buf = np.concatenate([buf, self._records()])
        finally:
            self._si = True
        self.dialect.measure_rest(buf[-REST_SAMPLES:, X])
        self._pending = buf[-1:, :].copy()
        self._pending[:, X] = 0.0

    def _check_loop(self) -> None:
        """The loop check before the first point: with the config's PD (the quieting gains) the
        reference's fundamental is stepped from zero to the run's first amplitude A; the
        displacement's fundamental over the last 5 of LOOP_CHECK_PERIODS periods must have moved
        by the design's closed-loop |T| A, T = C H / (1 + C H) with C = kp + i w kd and H the
        config's drive-point receptance, within a factor LOOP_CHECK_RATIO. A channel that does not
        follow the output (miswired, a source that does not move, a sensor with a fixed signal) is
        named, with what it saw; the rig then closes safe."""
        kp, kd = self.config.controller.kp, self.config.controller.kd
        w = 2.0 * math.pi * self.frequency_hz
        h = sum(1.0 / complex(k - m * w * w, c * w) for m, c, k in self.config.system.modal)
        ch = kp + 1j * w * kd
        predicted = abs(ch * h / (1.0 + ch * h)) * self.config.amplitude_range[0]
        before = self._fundamentals(5)
        amplitude = self.config.amplitude_range[0]
        self.reference[:] = (amplitude, 0.0)
        self._set("target_coeffs", self._reference_series(MODE_FIXED))
        self._wait_applied()
        after = self._fundamentals(LOOP_CHECK_PERIODS)
        self.reference[:] = 0.0
        self._set("target_coeffs", self._reference_series(MODE_FIXED))
        self._wait_applied()
        moved = abs(after - before)
        if not predicted / LOOP_CHECK_RATIO <= moved <= predicted * LOOP_CHECK_RATIO:
            name = self.streamed[X]
            raise RigError(f"{self.link.where}: the loop check failed: the displacement channel {name!r} moved "
                           f"{moved:.3g} m at the excitation for a reference step of {amplitude:.3g} m where the design "
                           f"predicts {predicted:.3g} m (within {LOOP_CHECK_RATIO:g}x): it does not follow the output; "
                           "check its wiring, source and scale (target.channels.displacement); nothing was measured")
        self._quiet(QUIET_FRACTION * self.config.amplitude_range[0])

    def _fundamentals(self, periods: int) -> complex:
        """The displacement's fundamental (X1s + i X1c) [m], the mean of the last min(5, periods)
        of ``periods`` whole periods from now."""
        nb = 2 * self.harmonics + 1
        out_x, out_f = np.empty((periods, nb)), np.empty((periods, nb))
        delta = 2.0 * math.pi * self.frequency_hz * self.dt
        written = 0
        cycles = self._cycles()
        try:
            for period in cycles:
                self._project(period, delta, out_x[written], out_f[written])
                written += 1
                if written >= periods:
                    break
        finally:
            cycles.close()
        tail = out_x[max(0, written - 5):written]
        return complex(tail[:, 1].mean(), tail[:, 2].mean())

    def _quiet(self, level: float) -> None:
        """Consume records until |x| stayed below ``level`` [m] for QUIET_SAMPLES samples (or
        QUIET_MAX_S of rig time went by)."""
        buf = self._pending
        waited = 0
        while waited < QUIET_MAX_S * self.sample_rate:
            loud = np.nonzero(np.abs(buf[:, X]) > level)[0]
            if len(buf) - (loud[-1] + 1 if loud.size else 0) >= QUIET_SAMPLES:
                break
            block = self._records()
            waited += len(block)
            buf = np.concatenate([buf[-QUIET_SAMPLES:], block])
        self._pending = buf[-1:]

    def _latest_epoch(self) -> float:
        """The cmd_epoch of the newest record (the commands applied before this host's)."""
        deadline = time.monotonic() + self.link.timeout
        latest = None
        while latest is None:
            for first, recs in self.stream.take(max(0.0, deadline - time.monotonic())):
                latest = recs[-1, EPOCH]
                self._last_index = first + len(recs) - 1
            if latest is None and time.monotonic() > deadline:
                raise LinkLost(f"{self.link.where}: no stream within {self.link.timeout:g} s (the link is lost)")
        return float(latest)

    def _wait_applied(self) -> None:
        """Consume records until the commands sent so far show applied; the rest are kept."""
        block = self._pending
        while True:
            applied = np.nonzero(block[:, EPOCH] >= self._epoch - 0.5)[0]
            if applied.size:
                self._pending = block[applied[0]:]
                if self._origin is None:
                    self._origin = int(self._pending[0, INDEX])
                elif self._used is not None:
                    # rig time between the last period used and the command's landing: the link's cost
                    self.idle_samples += max(0, int(self._pending[0, INDEX]) - self._used - 1)
                    self.idle_gaps.append(int(self._pending[0, INDEX]) - self._used - 1)
                self._used = None
                return
            block = self._records()

    def _records(self) -> np.ndarray:
        """The records received since the last call (waiting up to timeout_s for one), with their
        sample index in column INDEX."""
        blocks = self.stream.take(self.link.timeout)
        if time.monotonic() - self.link.last_request > HEARTBEAT_S or not blocks:
            self._heartbeat()
        if not blocks:
            raise LinkLost(f"{self.link.where}: no stream for {self.link.timeout:g} s (the link is lost)")
        out = []
        for first, recs in blocks:
            out.append(np.column_stack([recs, first + np.arange(len(recs), dtype=np.float64)]))
        self.lost_packets = self.stream.lost_packets
        block = np.concatenate(out)
        if self._si:
            self.dialect.to_si(block, V if len(self.streamed) > V else None)
        self._last_index = int(block[-1, INDEX])
        epochs = block[:, EPOCH]
        if epochs.size and float(np.min(epochs)) < self._seen_epoch - 0.5:
            raise RigError(f"{self.link.where}: the target reset (cmd_epoch fell from {self._seen_epoch:.0f} to "
                           f"{float(np.min(epochs)):.0f}); nothing measured after it is kept")
        self._seen_epoch = max(self._seen_epoch, float(np.max(epochs)))
        return block

    def _heartbeat(self) -> None:
        """Status, at least every HEARTBEAT_S while the host only listens: the target knows the host
        is there (its watchdog), and a target that reset (its uptime fell) is caught at once."""
        asked = time.monotonic()
        status_now = p.Status.decode(self.link.request(p.STATUS_MSG))
        expected = self._uptime_ms + (asked - self._uptime_at) * 1000.0
        if status_now.uptime_ms + UPTIME_SLACK_MS < expected:
            raise RigError(f"{self.link.where}: the target reset (uptime {status_now.uptime_ms / 1000:.1f} s where "
                           f"{expected / 1000:.1f} s was due); nothing measured after it is kept")
        self._uptime_ms, self._uptime_at = status_now.uptime_ms, asked

    def controller_gains(self) -> tuple[float, float]:
        """(ctrl_kp [N/m], ctrl_kd [N s/m]) of the target's controller: the config's PD."""
        return self.config.controller.kp, self.config.controller.kd

    # -- the rig interface -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        return 0.0 if self._origin is None else (self._last_index + 1 - self._origin) * self.dt

    def retune(self, frequency_hz: float) -> None:
        self.frequency_hz = float(frequency_hz)
        self._set("freq", self.frequency_hz)

    def _coefficients(self, mode: int) -> np.ndarray:
        """The reference's coefficients [m]: reference_coefficients, with the host's cancellation's
        higher harmonics (and mean) where the host cancels them."""
        c = reference_coefficients(self, mode)
        if mode == MODE_LMS and self.host_cancel:
            c[0] = self.weights[0]
            c[3:] = self.weights[3:]
        return c

    def _reference_series(self, mode: int) -> np.ndarray:
        return self.dialect.reference(self._coefficients(mode))

    def _residual(self, x: np.ndarray) -> float:
        """max |X_nf - x*_nf| [m]: how far the host's cancellation is from the response's mean
        and higher harmonics ``x``."""
        w = self.weights
        return max(abs(float(x[0] - w[0])), float(np.max(np.abs(x[3:] - w[3:]))) if x.size > 3 else 0.0)

    def _cancel(self, x: np.ndarray, samples: int) -> None:
        """The host's harmonic cancellation over ``samples`` samples measured as ``x``: the reference's
        mean and higher harmonics move toward the response's, x*_nf += g (X_nf - x*_nf), with
        g = 1 - (1 - mu/2)^N the per-period gain of the target's LMS it stands for (eq. 23 with
        step mu: its weights relax by 1 - mu/2 a sample; a larger g, fed back a period late,
        rings: 0.5 and 1 were up to 3 x more invasive on the held-out systems). Each update is a
        swap of target_coeffs that lands mid-period; once a period, it left the control force's
        harmonics 2, 4 and 5 at 2-25 x the LMS's (the reference and its derivative stepping at a
        random phase every period), hence the update once an interval in :meth:`run`."""
        g = 1.0 - (1.0 - 0.5 * self.config.lms_step) ** samples
        w = self.weights
        w[0] += g * (x[0] - w[0])
        w[3:] += g * (x[3:] - w[3:])

    def _align(self) -> None:
        """Hold a reference command until, sent, it lands where the excitation's phase is zero
        (the landing latency learned from the commands so far), as the simulated rig's steps
        land at a period's start: there the step of the PD's velocity reference starts at its
        peak and carries no impulse to the structure's low modes. Anywhere else its half-cycle
        kicks them (the six-mode beam's 6.2 Hz mode doubles the waits)."""
        per_sample = self.frequency_hz * self.dt          # turns per sample
        buf = self._pending
        if not len(buf):
            buf = self._records()
        last_index, last_phase = int(buf[-1, INDEX]), float(buf[-1, PHASE])
        landing = (last_phase + self._latency * per_sample) % 1.0
        if landing < ALIGN_WINDOW:
            self._pending = buf
            return
        send_at = last_index + int((1.0 - landing) / per_sample)
        while int(buf[-1, INDEX]) < send_at:
            buf = np.concatenate([buf, self._records()])[-8192:]
        self._pending = buf

    def _cycles(self):
        """The stream's whole excitation cycles, one records array each, from the first record
        after the latest command: cut where the phase comes back to its value there (one whole
        cycle each, as the least-squares projection needs; a wait does not idle until the phase's
        next zero). A gap in the sample indices (datagrams lost) drops the cycle it cuts, counted
        in recaptured_periods, and the cut starts again at the next cycle; the host's guard and the
        target's gate are checked on the way. The records not taken become the pending ones when
        the generator is closed."""
        buf, last = self._pending, 0
        started = True
        phase0 = buf[0, PHASE] if len(buf) else 0.0
        try:
            while True:
                gaps = np.nonzero(np.diff(buf[:, INDEX]) != 1.0)[0]
                if gaps.size:               # datagrams lost: the cycle they cut is measured again
                    if started:
                        self.recaptured_periods += 1
                    buf = buf[gaps[-1] + 1:]
                    started = False
                self._guard(buf[:, X])
                wraps = np.nonzero(np.diff((buf[:, PHASE] - phase0) % 1.0) < -0.5)[0] + 1
                if not started and wraps.size:
                    buf = buf[wraps[0]:]
                    wraps = wraps[1:] - wraps[0]
                    started = True
                for w in wraps:
                    period = buf[last:w]
                    last = w
                    self._used = int(period[-1, INDEX])
                    if not np.any(period[:, OUT]):     # no output over a whole cycle: disarmed, or tripped
                        self._check_safety(expect_armed=True)
                    yield period
                buf, last = buf[last:], 0
                buf = np.concatenate([buf, self._records()])
        finally:
            self._pending = buf[last:]

    def run(self, mode: int, max_periods: int, ramp: float = 0.0) -> Segment:
        s = self.config.strategy
        series = self._reference_series(mode)
        aligned = self.align and self._sent.get("target_coeffs") != np.asarray(series, dtype=np.float32).tobytes()
        if aligned:
            self._align()
            sent_index = int(self._pending[-1, INDEX])
        self._set("target_coeffs", series)
        if self.link.has("lms_mu"):
            self._set("lms_mu", self.config.lms_step if mode == MODE_LMS and not self.host_cancel else 0.0)
        self._wait_applied()
        cancel = mode == MODE_LMS and self.host_cancel
        if aligned:
            landed = int(self._pending[0, INDEX])
            self._latency = 0.7 * self._latency + 0.3 * max(0, landed - sent_index)
        out_x, out_f, out_t, out_r, out_s = self.history.room(max_periods)
        nb = 2 * self.harmonics + 1
        delta = 2.0 * math.pi * self.frequency_hz * self.dt
        written, code, lowest = 0, status.NOT_CONVERGED, math.inf
        stop_amplitude = self.config.amplitude_range[1]
        cycles = self._cycles()
        try:
            for period in cycles:
                self._last_period = period
                self._project(period, delta, out_x[written], out_f[written])
                out_t[written] = (period[-1, INDEX] + 1 - self._origin) * self.dt
                out_r[written] = math.hypot(self.reference[0], self.reference[1])
                out_s[written] = 0
                written += 1
                if ramp > 0.0:
                    self.reference[0] += ramp * len(period) * self.dt
                    if self.reference[0] >= stop_amplitude:
                        code = status.DONE
                        break
                checking = ramp <= 0.0 and written % s.interval_periods == 0
                if checking and written >= s.buffer_periods:
                    ind = float(np.max(out_x[written - s.buffer_periods:written].std(axis=0)))
                    if cancel:
                        # and the host's cancellation converged: the reference's mean and higher
                        # harmonics within the tolerance of the response's (non-invasive)
                        ind = max(ind, self._residual(out_x[written - s.buffer_periods:written].mean(axis=0)))
                    lowest = min(lowest, ind)
                    if ind < self._tolerance:
                        code = status.STEADY
                        break
                send = ramp > 0.0
                if cancel and (ramp > 0.0 or checking):
                    # swept: every period (the ramp's own commands); stepped and the rest: once an
                    # interval, after its test, from its last buffer periods -- the swap lands at
                    # the next interval's start, its transient gone before that interval's buffer
                    tail = out_x[max(0, written - (1 if ramp > 0.0 else s.buffer_periods)):written]
                    self._cancel(tail.mean(axis=0), len(period) * (1 if ramp > 0.0 else s.interval_periods))
                    send = True
                if send:
                    self._set("target_coeffs", self._reference_series(mode))
                if written >= max_periods:
                    break
        finally:
            cycles.close()
        if code not in (status.STEADY, status.DONE):
            self._check_safety()
        start = self.history.n
        self.history.n += written
        point = np.zeros(2 * nb + 1)
        n = min(s.buffer_periods, written)
        if n:
            point[:nb] = out_x[written - n:written].mean(axis=0)
            point[nb:2 * nb] = out_f[written - n:written].mean(axis=0)
            point[2 * nb] = out_r[written - n:written].mean()
        return Segment(int(code), self.history, start, written, lowest, 0, point)

    def last_period(self):
        period = self._last_period
        return None if period is None else (period[:, X].copy(), period[:, F].copy())

    def record(self, mode: int, perturbations: np.ndarray) -> Recording:
        """:meth:`Rig.record` on the target: one reference command per row of ``perturbations``,
        each sent a whole cycle of records after the one before (the landing's latency shifts every
        row alike, so a row costs one cycle of rig time); every record from the first command on is
        kept, as the estimate needs consecutive samples. A gap in the sample indices (datagrams
        lost) starts a new segment (``Recording.segments``): the estimate takes no step across it."""
        pert = np.atleast_2d(np.asarray(perturbations, dtype=float))
        base = self._coefficients(mode)
        cycle = 1.0 / (self.frequency_hz * self.dt)
        buf = self._pending if len(self._pending) else self._records()
        start = int(buf[-1, INDEX])
        kept = []
        for j, row in enumerate(pert):
            c = base.copy()
            c[:row.size] += row
            self._set("target_coeffs", self.dialect.reference(c))
            due = start + (j + 1) * cycle
            while True:
                buf = self._records()
                self._guard(buf[:, X])
                kept.append(buf)
                if int(buf[-1, INDEX]) >= due:
                    break
        self._set("target_coeffs", self._reference_series(mode))
        self._pending = np.zeros((0, len(self.streamed) + 1))
        rec = np.concatenate(kept)
        gaps = np.nonzero(np.diff(rec[:, INDEX]) != 1.0)[0] + 1
        return Recording(2.0 * math.pi * rec[:, PHASE], rec[:, X].copy(), rec[:, V].copy(), rec[:, F].copy(), self.dt,
                         2.0 * math.pi * self.frequency_hz, np.r_[0, gaps, len(rec)])

    def _project(self, period: np.ndarray, delta: float, out_x: np.ndarray, out_f: np.ndarray) -> None:
        """One period's coefficients of x and of the force (least squares at the recorded phases;
        the force's corrected to the zero-order-hold staircase)."""
        theta = 2.0 * math.pi * period[:, PHASE]
        h = self.harmonics
        q = np.empty((theta.size, 2 * h + 1))
        q[:, 0] = 1.0
        k = np.arange(1, h + 1)
        q[:, 1::2] = np.sin(theta[:, None] * k)
        q[:, 2::2] = np.cos(theta[:, None] * k)
        sol = np.linalg.lstsq(q, period[:, [X, F]], rcond=None)[0]
        out_x[:] = sol[:, 0]
        out_f[:] = sol[:, 1]
        zoh_correct(out_f, delta, h)

    def _guard(self, x: np.ndarray) -> None:
        """The host-side guard, tighter than the target's trip: |x| beyond it disarms the target at
        once and ends the run (a trip the target latched first is named as such)."""
        if not x.size or np.all(np.abs(x) <= self.guard):
            return
        peak = float(np.nanmax(np.abs(x))) if np.any(np.isfinite(x)) else math.inf
        try:
            self.link.set("arm", 0)
            self._sent["arm"] = np.asarray(0, dtype=np.float32).tobytes()
        except RigError:
            pass
        self._check_safety()
        raise RigError(f"{self.link.where}: |x| reached {peak:.3g} m, beyond the host's guard "
                       f"{self.guard:.3g} m: the target was disarmed")

    def _check_safety(self, expect_armed: bool = False) -> None:
        """A latched trip (safety bit 1), or (expect_armed) a target that disarmed, ends the run."""
        safety = int(self.link.get("safety"))
        if safety & 2:
            raise RigError(f"{self.link.where}: the target tripped (safety = {safety}: |x| beyond "
                           f"trip_displacement {self.trip:.3g} m)")
        if expect_armed and not safety & 1:
            raise RigError(f"{self.link.where}: the target disarmed during the run (safety = {safety})")

    def close(self) -> None:
        """Disarm first, then zero forcing, reference, frequency and gains; read back."""
        link = getattr(self, "link", None)
        if link is None:
            return
        try:
            link.set("arm", 0)
            for name in ("forcing_coeffs", "target_coeffs"):
                link.set(name, np.zeros(2 * 16 + 1))
            for name in ("freq", "ctrl_kp", "ctrl_kd", "ctrl_ki") + (("lms_mu",) if link.has("lms_mu") else ()):
                if link.has(name):
                    link.set(name, 0.0)
            if self.stream is not None:
                self.stream.close()
            armed = int(link.get("arm"))
            if armed or any(np.any(np.asarray(link.get(n))) for n in ("forcing_coeffs", "target_coeffs")):
                raise RigError(f"{link.where}: the target did not read back safe (arm = {armed})")
        except RigError:
            if self.stream is not None:
                self.stream._running = False
        finally:
            link.close()
            self.link = None
            sys.setswitchinterval(self._switch)


def target_sample_rate(config) -> float:
    """The target's sample rate [Hz] (Status): the rate the run is designed and run at."""
    t = config.target
    link = Client(t.host, t.port, t.timeout_s)
    try:
        return float(link.status.sample_rate)
    finally:
        link.close()


def preflight(config) -> None:
    """Before a run writes anything: the target answers, speaks helic-v3, samples at the config's
    rate and has the parameters, sources and units the dialect and strategy need (each failure
    one RigError line); then the loop check (:meth:`RemoteRig._check_loop`), the target left
    safe either way (the rig checks the target before it arms)."""
    RemoteRig(config, config.experiment.frequency_list[0], loop_check=True).close()


class RemotePllRig(RemoteRig):
    """The phase-locked loop on a protocol-v3 target, the lock closed on the host: the target
    drives the forcing series F sin(theta) with its controller's gains zeroed; each period the
    host projects x and f, takes the lag of the response's fundamental behind the force's, and the
    PI law sets ``freq`` (phase-continuous on the target): w = w_I + kp e, w_I += (ki e + r) T.

    The phase detector is the per-period projection, not the simulated rig's per-sample LMS: a
    moving average of one period T plus the command's landing, modelled as a first-order low-pass
    of bandwidth 1 / (DETECTOR_PERIODS T). ``design`` (set by the strategy: its closed-form
    placement, strategies.pll.pi_gains_for) places the PI gains for that bandwidth; configured
    pll_kp / pll_ki are used as they are. The gains are then scheduled by the plant's measured
    sensitivity (:meth:`_schedule`)."""

    DETECTOR_PERIODS = 2.0

    def __init__(self, config, frequency_hz, kp, ki, frequency_bound: float):
        self._omega_i = 2 * math.pi * frequency_hz
        self.bounds = (self._omega_i / frequency_bound, self._omega_i * frequency_bound)
        self.gains = (kp, ki)
        self.force = 0.0
        self.target = 0.0
        self.ramp = 0.0
        self.locked = False
        self.design = None            # bandwidth [rad/s] -> (kp, ki), from the strategy
        self._locks: list = []        # (lag [rad], w [rad/s]) of the points locked so far
        self.harmonic = config.strategy.harmonic        # the response's harmonic whose lag is held
        self.subharmonic = config.strategy.subharmonic  # nu: freq is the base frequency, the force on harmonic nu
        self.injected = (0.0, 0.0)                      # a subharmonic's transfer: G [N], gamma [rad]
        self.judge = True                               # the steady test also judges the lag (off: frequency held)
        self.decay = lock_decay(config, frequency_hz)   # the mode's delta_s [1/s]: the gains' design point
        self.stale_periods = 0        # periods the PI law did not act on: measured before its last command landed
        self.late = 0.0               # [periods] how far behind the stream the host acts (its running mean)
        super().__init__(config, frequency_hz)
        # rare points of the host's lock take over 100 periods (150 on the beam's FRC)
        self.wait_budget = WAIT_BUDGET_FACTOR * self.wait_budget

    def controller_gains(self):
        return 0.0, 0.0      # no CBC controller: the drive is the forcing series alone

    def detector_bandwidth(self) -> float:
        """The per-period detector's bandwidth [rad/s]: 1 / ((DETECTOR_PERIODS + late) T), late the
        host's running lateness behind the stream in periods (zero on a quiet machine; on a busy
        one, 0.5 median and 2 at the 90th percentile were measured beside one busy core). A host
        that acts late adds that delay to the loop: gains placed for the quiet machine's delay rang
        and missed the lock there. (A bandwidth that shrank with the command's landing latency, which
        is the link's and the same busy or quiet, was tried: it locked less reliably.)"""
        return self.frequency_hz / (self.DETECTOR_PERIODS + self.late)

    def _schedule(self) -> float:
        """The gains' factor for the plant's sensitivity of lag to frequency, dphi/dw: the gains are
        placed where it is 1/delta_s (a single mode at resonance). Measured from the last two
        locked points (along the curve it falls off resonance and grows without bound at a fold,
        where the frequency turns), else sin^2(lag)/delta_s, a single mode's; clipped to
        [SCHEDULE_DOWN, SCHEDULE_UP]."""
        if len(self._locks) >= 2 and self.decay > 0.0:
            (phi1, w1), (phi2, w2) = self._locks[-2:]
            if abs(w2 - w1) > 0.0 and phi2 != phi1:   # a backbone holds one lag: no sensitivity to read
                sensitivity = abs(phi2 - phi1) / abs(w2 - w1)
                factor = 1.0 / (sensitivity * self.decay)
                return min(max(factor, SCHEDULE_DOWN), SCHEDULE_UP)
        return min(1.0 / max(math.sin(self.target) ** 2, 1e-12), SCHEDULE_UP)

    relocks = True    # a lock that did not settle is taken again once (strategies.pll)

    def hold(self, frequency_hz: float) -> None:
        """Restart the lock's integral part at ``frequency_hz`` [Hz] (the last point's)."""
        self._omega_i = 2 * math.pi * float(frequency_hz)
        self._set("freq", float(frequency_hz))
        self.frequency_hz = float(frequency_hz)

    @property
    def omega(self) -> float:
        return self._omega_i

    @property
    def frequency(self) -> float:
        return self._omega_i / (2 * math.pi)

    def inject(self, amplitude: float, phase_deg: float = 0.0) -> None:
        """A subharmonic's transfer: G sin(theta - gamma) [N] added at the base frequency (0: none)."""
        self.injected = (float(amplitude), math.radians(phase_deg))

    def judge_lock(self, on: bool) -> None:
        self.judge = bool(on)

    def set(self, force=None, phase_deg=None, locked=True, ramp=0.0):
        self.ramp = ramp
        if force is not None:
            self.force = float(force)
        if phase_deg is not None:
            self.target = math.radians(phase_deg)
        self.locked = locked

    def drive(self, periods: int, steady: bool):
        """As :meth:`cbc_cli.rig.simulated.SimulatedPllRig.drive`: (status, x, f, frequency [Hz],
        largest |phase error| [rad]) per period."""
        s = self.config.strategy
        series = np.zeros(2 * 16 + 1)
        series[self.subharmonic + 16] = self.force      # b_nu: F sin(nu theta) (nu = 1 but for a subharmonic)
        g, gamma = self.injected
        series[1 + 16] += g * math.cos(gamma)           # + G sin(theta - gamma): a subharmonic's transfer
        series[1] -= g * math.sin(gamma)
        self._set("forcing_coeffs", self.dialect.forcing(series))
        self._wait_applied()
        nb = 2 * self.harmonics + 1
        out_x, out_f = np.empty((periods, nb)), np.empty((periods, nb))
        out_w, out_e = np.empty(periods), np.empty(periods)
        tol = self._tolerance if steady else 0.0
        phase_tol = math.radians(s.phase_tolerance)
        if self.design is not None:
            self.gains = self.design(self.detector_bandwidth())
        kp, ki = self.gains if self.locked else (0.0, 0.0)
        kp, ki = kp * self._schedule(), ki * self._schedule()
        written, code = 0, status.NOT_CONVERGED
        elapsed = 0.0        # [s] since the PI law last acted
        cycles = self._cycles()
        try:
            for period in cycles:
                n = len(period)
                self._last_period = period
                # a period that ended before the last frequency command landed shows the lock as
                # it was before that command: acting on it again would answer the same error twice
                # (a host that reads late -- a loaded machine -- has several such periods queued, and
                # each added an increment: the loop rang and lost its lock). It is measured and
                # tested, and the law acts on the next period that shows the command applied.
                fresh = period[-1, EPOCH] >= self._epoch - 0.5
                behind = (self._last_index - period[-1, INDEX]) / n
                self.late += LATE_WEIGHT * (behind - self.late)
                self._project(period, 2 * math.pi * self.frequency_hz * self.dt, out_x[written], out_f[written])
                x, f = out_x[written], out_f[written]
                lag = harmonic_lag(x, f, self.harmonic)
                err = math.remainder(self.target - lag, 2 * math.pi)
                T = n * self.dt
                # the PI law sees the error clipped: a response still building from rest (its lag
                # tens of degrees off) moves the frequency at a bounded rate instead of throwing it
                law = min(max(err, -MAX_LOCK_ERROR), MAX_LOCK_ERROR)
                # the period's frequency from its phase increments (exact where n samples are not)
                out_w[written] = float(np.mean(np.diff(period[:, PHASE]) % 1.0)) / self.dt
                out_e[written] = abs(err)
                written += 1
                elapsed += T
                if fresh:
                    self._omega_i += (ki * law + self.ramp) * elapsed
                    elapsed = 0.0
                    omega = self._omega_i + kp * law
                    if not self.bounds[0] <= omega <= self.bounds[1]:
                        code = status.LOCK_LOST
                        break
                    self._set("freq", omega / (2 * math.pi))
                    self.frequency_hz = omega / (2 * math.pi)
                else:
                    self.stale_periods += 1
                if tol > 0.0 and written % s.interval_periods == 0 and written >= s.buffer_periods:
                    b = s.buffer_periods
                    ind = float(np.max(out_x[written - b:written].std(axis=0)))
                    if (ind < tol and not self.judge) or (
                            ind < tol and float(np.max(out_e[written - b:written])) < phase_tol
                            and steady_lag_error(out_x, out_f, out_w, written, b, self.target, self.decay,
                                                     self.harmonic) <= phase_tol):
                        code = status.STEADY
                        break
                if written >= periods:
                    break
        finally:
            cycles.close()
        if code != status.STEADY:
            self._check_safety()
        elif steady:
            self._locks.append((self.target, self._omega_i))
        return int(code), out_x[:written], out_f[:written], out_w[:written], out_e[:written]
