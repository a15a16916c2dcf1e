"""The rig seam: what a continuation strategy may ask of a CBC rig, whatever runs the loop.

A strategy sets the reference and calls :meth:`Rig.run`; the rig runs the sampled loop (plant,
PD controller toward the reference, the non-fundamental reference of the mode) for whole
excitation periods until a stop rule fires, and returns the periods as a :class:`Segment`: the
Fourier coefficients of the measured response and force per period, and the identified point.
Two implementations: :class:`cbc_cli.rig.simulated.SimulatedRig` (the numba loop, in-process) and
:class:`cbc_cli.rig.remote.RemoteRig` (a helic-daq protocol-v3 target over the network).

The reference a strategy writes between two calls (read by the next call):
  ``reference``     (2,)    [X*1s, X*1c] [m]; a ramp (swept CBC) moves X*1s and writes it back.
  ``reference_nf``  (2H+1,) the fixed non-fundamental reference X*_nf (MODE_FIXED, eq. 17): its
                            fundamental entries are ignored.
  ``weights``       (2H+1,) the LMS weights (MODE_LMS, eq. 23), in/out; a strategy may seed them.
Modes: MODE_UNCORRECTED (x*_nf = 0), MODE_LMS (x*_nf synthesised from the weights, eq. 22),
MODE_FIXED (x*_nf from reference_nf).
Stop rules of a call: with ``ramp`` > 0, until X*1s reaches the stop amplitude (status DONE);
else every interval_periods periods the Fig. 10 indicator over the last buffer_periods periods
against the tolerance (STEADY). Always at most ``max_periods`` periods (NOT_CONVERGED), and a
response beyond the runaway limit (RUNAWAY) or non-finite (NON_FINITE) ends the call.
"""

from __future__ import annotations


import numpy as np

from ..analysis.harmonics import fundamental_amplitude
from ..kernels import status
from ..kernels.codes import MODE_FIXED, MODE_LMS, MODE_UNCORRECTED

__all__ = ["MODE_FIXED", "MODE_LMS", "MODE_UNCORRECTED", "LinkLost", "PeriodHistory", "Recording", "Rig", "RigError",
           "Segment", "status"]

# period budget of one wait for steady state, in intervals of interval_periods
MAX_INTERVALS_PER_WAIT = 100
# a wait that ends without steady state and with the Fig. 10 indicator above this fraction of
# X_f is not a periodic orbit at all (the loop does not stabilise it): the S-curve has diverged.
# Noise-limited waits sit far below (indicator ~ noise / sqrt(samples per period)).
NOT_PERIODIC_FRACTION = 0.1


class RigError(Exception):
    """The rig cannot go on (a lost link, a trip, a target that reset): one line saying what."""


class LinkLost(RigError):
    """The link to a remote rig is gone (no answer, no stream, a closed connection): the S-curve
    running is interrupted, not diverged, so that ``--resume`` measures it again."""


def _period_rows(name: str, doc: str) -> property:
    """A Segment's view of one per-period history array, taken when asked for."""
    return property(lambda self: getattr(self._history, name)[self._start:self._start + self.periods], doc=doc)


class Segment:
    """Periods produced by one call of :meth:`Rig.run`. Its per-period arrays are views into the
    rig's history, taken when asked for (a stepped point asks for none of them: its point and its
    clipped samples come with the call)."""

    __slots__ = ("status", "periods", "lowest_indicator", "clipped", "_history", "_start", "_point")

    def __init__(self, status: int, history: "PeriodHistory", start: int, periods: int,
                 lowest_indicator: float, clipped: int, point: np.ndarray):
        self.status = status
        self.periods = periods                    # periods written by the call
        self.lowest_indicator = lowest_indicator  # lowest Fig. 10 indicator of the call's checks [m]
        self.clipped = clipped                    # samples the amplifier clipped in the call
        self._history = history
        self._start = start
        self._point = point                       # period means of the last buffer periods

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
        X*_f), as the rig computed them (kernels.loop.period_means)."""
        nb = (self._point.size - 1) // 2
        return self._point[:nb], self._point[nb:2 * nb], float(self._point[2 * nb])

    def not_periodic(self, buffer: int) -> bool:
        """No steady state, and the per-period coefficients scatter by > 10 % of X_f."""
        if self.status != status.NOT_CONVERGED or self.periods < buffer:
            return False
        last = self.x[-buffer:]
        scatter = float(np.max(last.std(axis=0)))
        return scatter > NOT_PERIODIC_FRACTION * float(np.max(fundamental_amplitude(last)))


class Recording:
    """Samples recorded by :meth:`Rig.record`: the phase of each sample [rad] (w t of the loop's
    reference), the measured displacement [m] and velocity [m/s], and the force that acted over
    the sample [N]; ``dt`` [s] and ``omega`` [rad/s]; ``segments`` the indices where runs of
    consecutive samples start, and the end (``[0, n]`` without a gap; a remote target's lost
    datagrams start a new run)."""

    __slots__ = ("phase", "x", "v", "f", "dt", "omega", "segments")

    def __init__(self, phase, x, v, f, dt, omega, segments):
        self.phase, self.x, self.v, self.f = phase, x, v, f
        self.dt, self.omega = float(dt), float(omega)
        self.segments = np.asarray(segments, dtype=np.int64)

    @property
    def periods(self) -> float:
        """The rig time recorded, in excitation periods."""
        return self.x.size * self.dt * self.omega / (2.0 * np.pi)


class PeriodHistory:
    """Growing per-period arrays of one S-curve, written in place by the rig (Fig. 12's data)."""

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
    """A CBC rig at one excitation frequency, driven period by period (the module's docstring).

    Implementations set ``config``, ``frequency_hz``, ``harmonics``, ``reference``,
    ``reference_nf``, ``weights``, ``history`` and ``wait_budget``, and implement :meth:`run`,
    :meth:`retune`, :attr:`time` and :attr:`tolerance`. ``where`` names the rig in results files
    (root attribute ``rig``). A rig is a context manager: leaving it leaves the rig safe (a remote
    target disarmed, forcing, reference and gains zeroed)."""

    where = "simulated"
    lost_packets = 0           # stream datagrams lost (a remote rig), per S-curve or curve
    recaptured_periods = 0     # periods measured again because of them

    def link_counters(self) -> dict:
        """The stream's lost datagrams and recaptured periods so far ({} for the simulated rig)."""
        if self.where == "simulated":
            return {}
        return {"lost_packets": int(self.lost_packets), "recaptured_periods": int(self.recaptured_periods)}

    def run(self, mode: int, max_periods: int, ramp: float = 0.0) -> Segment:
        """Run whole periods until the stop rule fires (ramp: X*1s rate [m/s])."""
        raise NotImplementedError

    def record(self, mode: int, perturbations: np.ndarray) -> Recording:
        """Run one period per row of ``perturbations`` ((P, 2K+1) coefficients [m], added to the
        reference for that period; the LMS held still) and return the samples (a
        :class:`Recording`). The reference is left as it was."""
        raise NotImplementedError

    def last_period(self):
        """The last whole period of the latest :meth:`run`, sample by sample: (x [m], f [N]) as the
        rig measured and applied them, or None (none yet, or a rig that keeps none)."""
        return None

    def wait_steady(self, mode: int) -> Segment:
        """Run until the Fig. 10 steady-state test passes (or the period budget runs out)."""
        return self.run(mode, self.wait_budget)

    def retune(self, frequency_hz: float) -> None:
        """Change the excitation frequency between two calls, the phase continuous."""
        raise NotImplementedError

    def seed(self, seed: int) -> None:
        """Seed the rig's noise (a simulated rig); a real one has its own."""

    @property
    def time(self) -> float:
        """Rig time since the S-curve started [s]."""
        raise NotImplementedError

    @property
    def tolerance(self) -> float:
        """The steady-state test's tol_convergence [m] (0: every check fails); kept in
        ``_tolerance`` unless an implementation keeps it elsewhere (the simulated rig's kernel
        settings)."""
        return self._tolerance

    @tolerance.setter
    def tolerance(self, value: float) -> None:
        self._tolerance = value

    def close(self) -> None:
        """Leave the rig safe and release it."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def reference_coefficients(rig, mode: int) -> np.ndarray:
    """The reference a target follows, as coefficients [X0, X1s, X1c, ...]: the fundamental from
    ``reference`` and, in MODE_FIXED, the other harmonics from ``reference_nf`` (in MODE_LMS the
    target's LMS synthesises them, eq. 22)."""
    c = np.zeros(2 * rig.harmonics + 1)
    if mode == MODE_FIXED:
        c[:] = rig.reference_nf
    c[1], c[2] = rig.reference[0], rig.reference[1]
    return c


def wait_budget(strategy) -> int:
    """Periods one wait for steady state may take: MAX_INTERVALS_PER_WAIT intervals."""
    return max(MAX_INTERVALS_PER_WAIT * strategy.interval_periods, strategy.buffer_periods)


def runaway_limit(config) -> float:
    """|x| beyond which the loop has run away: RUNAWAY_FACTOR times the largest reference [m]."""
    return RUNAWAY_FACTOR * config.amplitude_range[1]


# a response this many times the largest reference amplitude is a runaway (diverged loop)
RUNAWAY_FACTOR = 100.0


def lock_decay(config, frequency_hz: float) -> float:
    """The decay rate delta_s = c / (2 m) [1/s] of the mode at ``frequency_hz`` that judges a
    phase-locked point steady. The lock holds the lag while the orbit relaxes at delta_s
    (1/delta_s = 45 periods on the beam's mode): near phase resonance the lag moves at
    phi' = w_r(X) - w, so a lag still moving at phi' has the frequency phi' away from the steady
    orbit's at that amplitude and the steady lag at that frequency phi' / delta_s (dphi/dw =
    1/delta_s) from the lag measured. A point is steady when phi + phi' / delta_s is within the
    phase tolerance of the target (kernels.pll.steady_lag_error). A lock on the response's
    harmonic k (a k:1 superharmonic resonance) follows the mode at k times the forcing frequency:
    the harmonic relaxes at its delta_s, and its lag moves k times as fast with the frequency."""
    m, c, _ = config.system.mode_at(config.strategy.harmonic * frequency_hz)
    return c / (2.0 * m)
