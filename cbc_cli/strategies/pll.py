"""Phase-locked-loop testing with the adaptive filter: phase-controlled FRCs and backbones.

The excitation is a plain sine F sin(theta); LMS filters at the excitation phase (the paper's
Fourier-basis filter, eq. 23) estimate the fundamentals of the response and of the force every
sample, and a PI law on the error of their phase lag moves the frequency, theta' = w (the kernel:
:mod:`cbc_cli.kernels.pll`). Along a single mode's FRC the lag grows monotonically through the
resonance, so every lag, the open-loop-unstable branch included, is a stable lock. ``pll`` holds
the force and steps the lag from phase_start to phase_stop (an FRC); ``backbone`` holds 90 deg
and steps the force (phase resonance). A point is the mean of the last buffer periods once the
Fig. 10 test passes and the phase error stayed within phase_tolerance over them.

PI design (closed form; pll_kp, pll_ki override it). Linearised about a locked orbit near
resonance, the plant's phase answers the frequency as d(dphi)/dt = -delta_s dphi + dw, with
delta_s = c / (2 m) the mode's decay rate, and the LMS is a first-order low-pass of the phase at
w_LP = mu / (2 dt) (the fundamental's weights settle in 2/mu samples). With w = w_I + kp e and
w_I' = ki e the loop's characteristic polynomial, in s/w_LP, is
    s^3 + (1 + d) s^2 + (d + kp/w_LP) s + ki/w_LP^2,      d = delta_s / w_LP.
The sum of its roots, -(1 + d), is fixed by the plant and the filter; the gains place all three at
that mean, the triple root lambda = -(1 + d)/3 (the fastest decay the structure allows, no
overshoot): kp = (3 lambda^2 - d) w_LP, ki = -lambda^3 w_LP^2.

The amplitude is slower than the phase: at a locked lag phi the in-phase balance of the averaged
equations is 2 m w X' = -c w X + F sin(phi) for any conservative stiffness, so X relaxes at
delta_s whatever the loop does (1/delta_s = 45 periods for the beam's mode). Each step is
therefore boosted: for BOOST_PERIODS periods (T) the drive's in-phase part F sin(phi) is set so
that this first-order response reaches the new point's amplitude at T exactly,
    F_b sin(phi_b) - F_1 sin(phi_1) = (F_2 sin(phi_2) - F_1 sin(phi_1)) / (1 - exp(-delta_s T)),
by the force (backbone; at 90 deg the drive is insensitive to the lag's error) or, with the force
held, by the lag (pll, where the boosted lag exists on the same side of 90 deg); the frequency
the last two points extrapolate to is fed forward into the PI law's integral over the boost (the
hardening backbone moves by up to 0.8 Hz per step, faster than the lock would follow); then the
new point's settings hold and the steady-state test decides. The decay rate and the PI gains come
from the config's linear modal damping at the start frequency (the linear test a PLL test starts
from). Measured on the beam (tests/test_pll.py): a backbone point in 26 periods with mu = 0.02,
where plain steps took 60-126 periods at mu = 5e-3.

Stability (pll): from the folds of the measured FRC (the frequency turning back), as arclength.
The lock is lost when the frequency leaves [f/2, 2 f] of the start frequency f, when no lock
is reached within the wait budget, or the response runs away: the run ends as diverged with
its points kept and the point named.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.harmonics import harmonic_phase_lag_deg
from ..analysis.steady_state import AUTO_TOLERANCE_FACTOR, noise_floor
from ..rig import open_pll_rig
from ..rig import status as codes
from .base import stepped_values
from .curves import PHASE_UNIT, CurveStrategy, Diverged, FoldTracker, register_curve

BOOST_PERIODS = 12        # periods of a step's boosted drive
FIRST_BUDGET = 5          # the first point (from rest: the amplitude builds at delta_s) waits this many budgets
CALIBRATION_PERIODS = 100 # tol_convergence: auto: at least this many periods of the locked loop ...
CALIBRATION_DECAYS = 8.0  # ... and this many amplitude time constants, the noise floor from the second half
START_LMS_SETTLE = 4.0    # the PI law starts after this many LMS time constants (2/mu samples)
FREQUENCY_BOUND = 2.0     # the lock is lost outside [f / this, f * this] of the start frequency
FOLD_MOVE = 0.1           # [frequency in half-power bandwidths]: as arclength


def pi_gains(decay_rate: float, mu: float, dt: float) -> tuple[float, float]:
    """(kp [rad/s per rad], ki [rad/s^2 per rad]) placing the linearised lock's three poles at
    their mean, -(w_LP + delta_s)/3 (the module's docstring): decay_rate delta_s [1/s], the LMS
    step mu, the sample interval dt [s]."""
    return pi_gains_for(decay_rate, mu / (2.0 * dt))


def pi_gains_for(decay_rate: float, w_lp: float) -> tuple[float, float]:
    """:func:`pi_gains` for a phase detector that is a first-order low-pass of bandwidth w_lp [rad/s]."""
    d = decay_rate / w_lp
    lam = -(1.0 + d) / 3.0
    return (3.0 * lam * lam - d) * w_lp, -lam ** 3 * w_lp * w_lp


def pll_design(config) -> dict:
    """The lock's design figures for a pll or backbone config (``cbc tune``): the mode's decay
    rate, the LMS low-pass, the closed-form PI gains and their pole, the step boost. A lock on
    harmonic k follows the mode at k times the start frequency, whose lag moves k times as fast
    with the frequency: the gains are the fundamental's over k, and no step is boosted."""
    f0 = config.experiment.frequency_list[0]
    k = config.strategy.harmonic
    m, c, _ = config.system.mode_at(k * f0)
    dt = 1.0 / config.experiment.sample_rate
    mu = config.lms_step
    decay = c / (2.0 * m)
    kp, ki = lock_gains(decay, mu, dt, k)
    w_lp = mu / (2.0 * dt)
    return {"frequency_hz": f0, "harmonic": k, "decay_rate": decay, "amplitude_time_constant_periods": f0 / decay,
            "lms_step": mu, "w_lp": w_lp, "pole": -(w_lp + decay) / 3.0, "kp": kp, "ki": ki,
            "configured": config.strategy.pll_kp is not None or config.strategy.pll_ki is not None,
            "boost_periods": BOOST_PERIODS if k == 1 else 0,
            "boost_factor": boost_factor(decay, BOOST_PERIODS / f0) if k == 1 else 1.0}


def lock_gains(decay_rate: float, mu: float, dt: float, harmonic: int = 1) -> tuple[float, float]:
    """:func:`pi_gains` for a lock on the response's harmonic ``harmonic``: its lag answers the
    frequency ``harmonic`` times as strongly (the plant's gain in the loop), so the gains are
    divided by it to keep the poles where the fundamental's are."""
    kp, ki = pi_gains(decay_rate, mu, dt)
    return kp / harmonic, ki / harmonic


def boost_factor(decay_rate: float, duration: float) -> float:
    """1 / (1 - exp(-delta_s T)): the step of the in-phase drive that a first-order amplitude of
    decay rate delta_s needs to cover its whole step in T."""
    return 1.0 / -math.expm1(-decay_rate * duration)


class _Point:
    """A recorded point: scaled coordinates (for the fold tracker: frequency, the tracked
    harmonic's amplitude and lag), frequency, coefficients."""

    def __init__(self, x, f, frequency_hz, w_scale, x_scale, k=1):
        self.x, self.f, self.frequency_hz = x, f, frequency_hz
        self.at = np.array([2 * math.pi * frequency_hz / w_scale, math.hypot(x[2 * k - 1], x[2 * k]) / x_scale,
                            math.radians(float(harmonic_phase_lag_deg(x, f, k))) / PHASE_UNIT])


class _PhaseLocked(CurveStrategy):
    """Shared by pll and backbone: the targets (lag, force) of the points, and the stepping."""

    def targets(self, s):
        raise NotImplementedError

    def expected_points(self, config):
        s = config.strategy
        if s.subharmonic > 1:
            return min(s.max_points, 1 + int(abs(s.frequency_stop - config.experiment.frequency_list[0]) / s.frequency_step))
        return min(s.max_points, len(self.targets(s)))

    def measure(self, config, points, on_point, save, seed):
        s = config.strategy
        if s.subharmonic > 1:   # a subharmonic branch: transferred onto, then followed (.subharmonic)
            from .subharmonic import measure_subharmonic

            self.rig = None
            return measure_subharmonic(self, config, points, on_point, save)
        f0 = config.experiment.frequency_list[0]
        h = s.harmonic
        m, c, k = config.system.mode_at(h * f0)
        self.decay = c / (2.0 * m)
        dt = 1.0 / config.experiment.sample_rate
        mu = config.lms_step
        kp, ki = lock_gains(self.decay, mu, dt, h)
        kp = s.pll_kp if s.pll_kp is not None else kp
        ki = s.pll_ki if s.pll_ki is not None else ki
        self.rig = rig = open_pll_rig(config, f0, kp, ki, FREQUENCY_BOUND)
        if config.target is not None and s.pll_kp is None and s.pll_ki is None:
            decay = self.decay   # the host's per-period detector, its bandwidth measured as the lock runs
            rig.design = lambda bandwidth: tuple(g / h for g in pi_gains_for(decay, bandwidth))
        rig.seed(seed)
        targets = self.targets(s)[:s.max_points]
        w_scale, x_scale = c / m, targets[0][1] / max(c * math.sqrt(k / m), 1e-300)
        tracker = FoldTracker(1.0, FOLD_MOVE)
        self.extras = {"set_force": s.force_amplitude if s.force_amplitude is not None else math.nan, "harmonic": h}
        if self.kind == "frc":
            self.extras["folds"] = tracker.folds
        accepted = []
        period = 1.0 / f0
        # a harmonic's amplitude is not the first-order answer of the in-phase drive: no boost
        boost = boost_factor(self.decay, BOOST_PERIODS * period) if h == 1 else 1.0
        # acquisition: the LMS settles at the start frequency before the lock closes (a backbone's
        # first force boosted over that time: the start frequency is the linear resonance)
        settle = int(math.ceil(START_LMS_SETTLE * 2.0 / mu * dt / period))
        lag, force = targets[0]
        rig.set(force=force * (boost_factor(self.decay, settle * period) if self.kind == "backbone" and h == 1 else 1.0),
                phase_deg=lag, locked=False)
        rig.drive(settle, steady=False)
        rig.set(force=force, phase_deg=lag)
        if rig.tolerance == 0.0:    # tol_convergence: auto, from the locked loop's noise floor
            # once the amplitude has settled (CALIBRATION_DECAYS of its 1/delta_s); the floor is
            # the median over the second half
            calibration = max(CALIBRATION_PERIODS, int(math.ceil(CALIBRATION_DECAYS / (self.decay * period))))
            code, x, *_ = rig.drive(calibration, steady=False)
            rig.tolerance = AUTO_TOLERANCE_FACTOR * noise_floor(x, s.buffer_periods)
        drive_before = 0.0   # the in-phase drive F sin(lag) of the previous point
        relocked = []        # points whose lock was taken again (a remote rig's)
        for n, (lag, force) in enumerate(targets):
            drive = force * math.sin(math.radians(lag))
            code = codes.NOT_CONVERGED
            if n > 0:
                boosted = drive_before + (drive - drive_before) * boost
                # feed-forward: the frequency the curve's last two points extrapolate to
                ramp = 0.0
                if n > 1:
                    a, b = targets[n - 2], targets[n - 1]
                    along = 0 if self.kind == "frc" else 1
                    share = (targets[n][along] - b[along]) / (b[along] - a[along])
                    w_next = 2 * math.pi * (accepted[-1].frequency_hz
                                            + share * (accepted[-1].frequency_hz - accepted[-2].frequency_hz))
                    ramp = (w_next - rig.omega) / (BOOST_PERIODS * period)
                if self.kind == "backbone":
                    rig.set(force=boosted / math.sin(math.radians(lag)), phase_deg=lag, ramp=ramp)
                else:
                    rig.set(force=force, phase_deg=_boosted_lag(lag, boosted / force), ramp=ramp)
                code, *_ = rig.drive(BOOST_PERIODS, steady=False)
            if code == codes.NOT_CONVERGED:
                rig.set(force=force, phase_deg=lag)
                budget = rig.wait_budget * (FIRST_BUDGET if n == 0 else 1)
                code, x, f, w, e = rig.drive(budget, steady=True)
                if code in (codes.NOT_CONVERGED, codes.LOCK_LOST) and accepted and getattr(rig, "relocks", False):
                    # a host-side lock that rang or slipped: taken again once, from the last point's
                    # frequency (as an experimenter would)
                    rig.hold(accepted[-1].frequency_hz)
                    relocked.append(n + 1)
                    code, x, f, w, e = rig.drive(budget, steady=True)
            where = f"point {n + 1} ({_what(self.kind, lag, force)})"
            if code == codes.LOCK_LOST:
                raise Diverged(f"{where}: the lock was lost, the frequency left "
                               f"[{f0 / FREQUENCY_BOUND:.4g}, {f0 * FREQUENCY_BOUND:.4g}] Hz")
            if code in codes.DIVERGED:
                raise Diverged(f"{where}: {codes.MESSAGES[code]}")
            if code != codes.STEADY:
                raise Diverged(f"{where}: no lock within {budget} periods (phase error "
                               f"{math.degrees(float(e[-1]) if len(e) else math.nan):.2g} deg, tolerance "
                               f"{s.phase_tolerance:g} deg) at {rig.frequency:.4g} Hz")
            b = s.buffer_periods
            xm, fm = x[-b:].mean(axis=0), f[-b:].mean(axis=0)
            p = _Point(xm, fm, float(w[-b:].mean()), w_scale, x_scale, h)
            accepted.append(p)
            points.add(xm, fm, p.frequency_hz, rig.time, points.stable[-1] if len(points) else True,
                       samples=rig.last_period())
            if self.kind == "frc":
                tracker.update(accepted, points)
            drive_before = drive
            if on_point is not None:
                on_point(len(points), len(targets))
            save()
        if len(targets) < len(self.targets(s)):
            raise Diverged(f"point budget of {s.max_points} points spent before the last target")
        return "complete", (f"the lock was taken again at point(s) {', '.join(map(str, relocked))}" if relocked else "")


def _boosted_lag(lag, sine):
    """The lag whose sine is ``sine`` on the same side of 90 deg as ``lag`` [deg]; the lag itself
    where that does not exist (the boost would need more drive than the force has)."""
    if not 0.0 < sine < 1.0:
        return lag
    b = math.degrees(math.asin(sine))
    return b if lag <= 90.0 else 180.0 - b


def _what(kind, lag, force):
    return f"{lag:.4g} deg" if kind == "frc" else f"{force:.4g} N"


def _steps(start, stop, step):
    """start, start + step, ... up to stop, and stop itself where the steps miss it."""
    values = list(stepped_values(start, stop, step))
    return values + ([stop] if abs(values[-1] - stop) > 1e-9 else [])


@register_curve
class Pll(_PhaseLocked):
    """Phase-controlled FRC at strategy.force_amplitude: the lag stepped from phase_start to phase_stop."""

    name = "pll"
    kind = "frc"

    def targets(self, s):
        return [(lag, s.force_amplitude) for lag in _steps(s.phase_start, s.phase_stop, s.phase_step)]


@register_curve
class Backbone(_PhaseLocked):
    """Phase resonance: 90 deg held while the force is stepped from force_start to force_stop."""

    name = "backbone"
    kind = "backbone"

    def targets(self, s):
        return [(90.0, force) for force in _steps(s.force_start, s.force_stop, s.force_step)]
