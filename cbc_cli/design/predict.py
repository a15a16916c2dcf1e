"""Predictions of ``cbc tune``: the waits, invasiveness and force error of a stepped or offline
S-curve under given settings, from the loop's step responses, the LMS lag and the noise."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..rig.base import MAX_INTERVALS_PER_WAIT as WAIT_INTERVALS  # a wait's budget, in intervals
from .sampled import Loop
from .scurve import ModelScurve, coefficients_of, model_scurve, phasors

CALIBRATION_PERIODS = 50   # tol_convergence 'auto' (rig: strategies.base.calibrate_tolerance)


# -- predictions


@dataclass(frozen=True)
class Settings:
    """What the design chooses: gains [N/m, N s/m], LMS step, steady-state test [periods], and for
    stepped CBC the LMS weights' secant prediction and the first points' wait [periods]."""

    kd: float
    kp: float
    lms_step: float
    interval_periods: int
    buffer_periods: int
    lms_extrapolation: bool = False
    first_point_periods: int = 0

    def as_dict(self) -> dict:
        out = {"kd": self.kd, "kp": self.kp, "lms_step": self.lms_step, "interval_periods": self.interval_periods,
               "buffer_periods": self.buffer_periods}
        if self.lms_extrapolation or self.first_point_periods:
            out.update(lms_extrapolation=self.lms_extrapolation, first_point_periods=self.first_point_periods)
        return out


@dataclass
class Prediction:
    """One strategy's S-curve at one frequency, predicted."""

    strategy: str
    points: int
    experiment_time_s: float
    periods_per_point: float
    corrections_per_point: float
    invasiveness_max: float         # max|F_nf| at the accepted points [N]
    force_error_median: float       # |dF_f| / F_f from the invasiveness left [-]
    force_error_max: float

    def as_dict(self) -> dict:
        return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


@dataclass
class Context:
    """Everything a prediction at one frequency needs that does not depend on the settings."""

    config: object
    scm: ModelScurve
    loop: Loop
    noise_pass: object  # tol -> pass probability per check under the config's sensor noise
    responses: dict = field(default_factory=dict)  # (kd, kp, mu, mode) -> step response (shared by every wait)

    @property
    def harmonics(self) -> int:
        return self.loop.harmonics

    @property
    def samples_per_period(self) -> float:
        return 1.0 / (self.loop.dt * self.scm.frequency_hz)


def _noise_pass(config, frequency_hz):
    """The steady-state test's pass probability per check once transients are gone, as a
    function of the margin left below tol_convergence by the deterministic transient: white
    displacement noise by the closed form (analysis.steady_state); none without noise."""
    noise = config.experiment.measurement_noise
    e = config.experiment
    buffer = config.strategy.buffer_periods
    if noise <= 0.0:
        return lambda margin: 1.0 if margin > 0.0 else 0.0
    from ..analysis.steady_state import pass_probability

    return lambda margin: (pass_probability(noise, margin, frequency_hz, e.sample_rate, e.harmonics, buffer)
                           if margin > 0.0 else 0.0)


def context(config, frequency_hz: float, scm: Optional[ModelScurve] = None) -> Context:
    return Context(config, scm or model_scurve(config, frequency_hz), Loop.from_config(config),
                   _noise_pass(config, frequency_hz))


def tolerance(config, frequency_hz) -> float:
    """tol_convergence [m]; for 'auto', 3x the indicator's median under the white noise (its floor)."""
    tol = config.strategy.tol_convergence
    if tol != "auto":
        return float(tol)
    e = config.experiment
    if e.measurement_noise <= 0.0:
        return 1e-15
    from ..analysis.steady_state import tolerance_for_pass

    return 3.0 * tolerance_for_pass(0.5, e.measurement_noise, frequency_hz, e.sample_rate, e.harmonics,
                                    config.strategy.buffer_periods)


def _window_std(values: np.ndarray) -> float:
    """The Fig. 10 indicator of one complex coefficient series: the larger std of its two parts."""
    return float(max(np.std(values.real), np.std(values.imag)))


class _Plan:
    """The points of one S-curve in the rig's frame: reference amplitudes, harmonics, sensitivity."""

    def __init__(self, ctx: Context, s: Settings):
        cfg = ctx.config.strategy
        scm = ctx.scm
        loop = ctx.loop.with_gains(kd=s.kd, kp=s.kp)
        h = loop.harmonics
        self.loop = loop
        self.harmonics = h
        ks = np.arange(h + 1)
        w = scm.omega
        self.T = loop.transfer(ks * w)
        self.S = 1.0 - self.T
        self.G = s.kp + 1j * ks * w * s.kd
        self.rho_period = loop.spectral_radius() ** ctx.samples_per_period
        xstar_curve = scm.reference_amplitude(s.kp, s.kd)
        order = np.argsort(xstar_curve)
        n = int(math.floor((cfg.amplitude_stop - cfg.amplitude_start) / cfg.amplitude_step + 1e-9)) + 1
        xstar = cfg.amplitude_start + cfg.amplitude_step * np.arange(n)
        xstar = xstar[xstar <= xstar_curve.max()]  # the model's S-curve ends where harmonic balance did
        self.points = xstar.size
        self.reference = xstar
        from ..reference.harmonic_balance import Model

        self.stiffness = Model.from_config(ctx.config).dynamic_stiffness(w)   # the linear part, D(w)
        # response amplitude at each reference step (monotone part of X*(X): a folded S-curve jumps)
        xf = np.interp(xstar, xstar_curve[order], scm.amplitude[order])
        alpha = np.interp(xf, scm.amplitude, np.unwrap(scm.rig_rotation(s.kp, s.kd)))
        hm = (scm.response.shape[1] - 1) // 2
        resp = np.array([np.interp(xf, scm.amplitude, scm.response[:, c]) for c in range(scm.response.shape[1])]).T
        z = phasors(resp, hm)[:, :h + 1]
        self.alpha = alpha
        self.rig = z * np.exp(1j * ks[None, :] * alpha[:, None])      # (points, H + 1)
        force = np.interp(xf, scm.amplitude, scm.force.real) + 1j * np.interp(xf, scm.amplitude, scm.force.imag)
        self.force = np.abs(force)
        self.force_rig = force * np.exp(1j * alpha)
        # the nonlinearity's incremental stiffness, averaged over each point's orbit, in bins
        k_inc = np.interp(xf, scm.amplitude, scm.incremental_stiffness)
        edges = np.quantile(k_inc, np.linspace(0, 1, STEP_BINS + 1)) if k_inc.size else np.zeros(2)
        centers = 0.5 * (edges[1:] + edges[:-1])
        self.bin_stiffness = np.unique(np.round(centers, 6))
        self.bins = np.argmin(np.abs(k_inc[:, None] - self.bin_stiffness[None, :]), axis=1)
        self.sens = np.array([np.interp(xf, scm.amplitude, scm.sensitivity[:, c])
                              for c in range(scm.sensitivity.shape[1])]).T  # (points, 2Hm + 1)

    def force_error(self, invasive_rig: np.ndarray) -> np.ndarray:
        """|dF_f| / F_f at each point from the non-fundamental force phasors F_k (rig frame),
        through the model's sensitivity (response frame)."""
        h = self.harmonics
        ks = np.arange(h + 1)
        resp = invasive_rig * np.exp(-1j * ks[None, :] * self.alpha[:, None])
        resp[:, 1] = 0.0
        coeffs = coefficients_of(resp)
        d = np.einsum("pc,pc->p", coeffs, self.sens[:, :2 * h + 1])
        return np.abs(d) / np.maximum(self.force, 1e-300)

    def invasiveness(self, forces: np.ndarray) -> np.ndarray:
        a = np.abs(forces).copy()
        a[:, 1] = 0.0
        return a.max(axis=1)


def _wait(ctx: Context, s: Settings, deviation, tol: float) -> int:
    """Periods until the steady-state test passes (expected, with the noise's pass probability).

    ``deviation(p)`` gives, for the periods p = 1, 2, ... after the change (an array), the
    deterministic deviation of every Fourier coefficient of x from its settled value, (len(p), 2H+1);
    the test looks every interval periods at the largest std over the last buffer (Fig. 10)."""
    interval, buffer = s.interval_periods, s.buffer_periods
    budget = max(WAIT_INTERVALS * interval, buffer)
    checks = np.arange(interval, budget + 1, interval)
    checks = checks[checks >= buffer]
    expected, survive = 0.0, 1.0
    back = np.arange(1 - buffer, 1)
    for b in range(0, checks.size, 4):  # a few checks at a time: most points pass at the first
        cs = checks[b:b + 4]
        lo = int(cs[0]) - buffer + 1
        dev = deviation(np.arange(lo, int(cs[-1]) + 1))
        # each check's window of the last buffer periods, all at once: its largest std
        spread = np.std(dev[(cs - lo)[:, None] + back[None, :]], axis=1).max(axis=1)
        for p, sd in zip(cs.tolist(), spread.tolist()):
            chance = ctx.noise_pass(tol - sd)
            expected += survive * chance * p
            survive *= 1.0 - chance
        if survive < 1e-6:
            break
    return int(round(expected + survive * budget))


STEP_BINS = 4               # step responses per S-curve, one per range of the incremental stiffness
STEP_RESPONSE_PERIODS = 200  # a unit step's response is followed this long, then held at its last value


def _linear_rig(ctx: Context, s: Settings, stiffness: float = 0.0):
    """The rig with the plant's linear part (ideal sensors, the config's delay), plus a linear
    spring ``stiffness`` [N/m] at the drive point: the nonlinearity's incremental stiffness."""
    from ..config import Hardware
    from ..nonlinearity import PolynomialStiffness
    from ..rig import SimulatedRig

    cfg = ctx.config
    terms = [PolynomialStiffness(type="polynomial_stiffness", coefficients={1.0: float(stiffness)})] if stiffness else []
    system = cfg.system.model_copy(update={"nonlinearity": terms})
    experiment = cfg.experiment.model_copy(update={"measurement_noise": 0.0, "frequencies": [ctx.scm.frequency_hz]})
    strategy = cfg.strategy.model_copy(update={"lms_step": s.lms_step})
    linear = cfg.model_copy(update={"system": system, "experiment": experiment, "strategy": strategy,
                                    "rig": Hardware(delay_samples=cfg.rig.delay_samples),
                                    "controller": cfg.controller.model_copy(update={"kd": s.kd, "kp": s.kp})})
    rig = SimulatedRig(linear, ctx.scm.frequency_hz)
    rig.runaway_limit = math.inf
    rig.tolerance = 0.0
    return rig


def step_response(ctx: Context, s: Settings, mode: int, periods: int, stiffness: float = 0.0):
    """Per-period Fourier coefficients of x and f after a unit step of the reference X*1s from
    rest, for the loop with the plant's linear part (and ``stiffness`` at the drive point): the
    rig's own kernel, so the LMS's full (not averaged) dynamics are in it. The loop is linear in
    the reference, so an S-curve's linear part is a sum of these, shifted to each step."""
    rig = _linear_rig(ctx, s, stiffness)
    rig.reference[0] = 1.0
    seg = rig.run(mode, periods)
    return seg.x.copy(), seg.f.copy()


def harmonic_transients(ctx: Context, s: Settings, periods: int = 60) -> np.ndarray:
    """(H + 1, periods, 2H + 1): the linear loop's transient after a unit step of its (fixed,
    offline) reference at harmonic k — the fundamental X*1s for k = 1 — as the deviation of every
    coefficient of x from its settled value, per unit of the settled change of X_k."""
    from ..rig import MODE_FIXED

    h = ctx.harmonics
    out = np.zeros((h + 1, periods, 2 * h + 1))
    for k in range(h + 1):
        rig = _linear_rig(ctx, s)
        if k == 1:
            rig.reference[0] = 1.0
        else:
            rig.reference_nf[max(2 * k - 1, 0)] = 1.0
        x = rig.run(MODE_FIXED, periods).x
        settled = x[-1]
        size = abs(settled[0]) if k == 0 else math.hypot(settled[2 * k - 1], settled[2 * k])
        out[k] = (x - settled) / max(size, 1e-300)
    return out


class _Superposed:
    """The linear part of an S-curve: period-shifted unit-step responses, one per step taken,
    each from the response (B, periods, 2H+1) of its amplitude bin. Steps whose response has
    settled (older than its length) are folded into a constant."""

    def __init__(self, responses, capacity: int = 64):
        self.responses = responses
        self.settled = np.zeros(responses.shape[2])
        self._times = np.zeros(capacity, dtype=np.int64)
        self._sizes = np.zeros(capacity)
        self._bins = np.zeros(capacity, dtype=np.int64)
        self._first = self._end = 0   # the live steps: [first, end), oldest first

    def add(self, time: int, size: float, bin_index: int = 0) -> None:
        last = self.responses.shape[1] - 1
        first = self._first
        while first < self._end and time - self._times[first] >= last:   # steps are added in time order
            self.settled += self._sizes[first] * self.responses[self._bins[first], last]
            first += 1
        if self._end == self._times.size:   # full: move the live steps to the front, or grow
            n = self._end - first
            grow = 2 if n > self._times.size // 2 else 1
            for name in ("_times", "_sizes", "_bins"):
                old = getattr(self, name)
                new = np.zeros(grow * old.size, dtype=old.dtype)
                new[:n] = old[first:self._end]
                setattr(self, name, new)
            first, self._end = 0, n
        self._first = first
        self._times[self._end], self._sizes[self._end], self._bins[self._end] = time, size, int(bin_index)
        self._end += 1

    def at(self, periods) -> np.ndarray:
        """The coefficients at the absolute periods (0 = the first period after the first step; no
        earlier than the last step added)."""
        live = slice(self._first, self._end)
        lags = np.asarray(periods)[:, None] - self._times[None, live]
        np.minimum(lags, self.responses.shape[1] - 1, out=lags)  # each response holds its last row
        rows = self.responses[self._bins[None, live], lags]
        return self.settled + np.einsum("k,pkc->pc", self._sizes[live], rows)


def predict(ctx: Context, s: Settings, strategy: str) -> Prediction:
    """Waits, invasiveness and force error of one S-curve, stepped or offline CBC."""
    cfg = ctx.config.strategy
    plan = _Plan(ctx, s)
    n_per = ctx.samples_per_period
    tol = tolerance(ctx.config, ctx.scm.frequency_hz)
    T, S, G = plan.T, plan.S, plan.G
    mu = s.lms_step
    decay = np.exp(-0.5 * mu * S * n_per)   # averaged LMS weight error per period (eq. 23)
    decay[0] = np.exp(-mu * S[0] * n_per)
    decay[1] = 0.0                           # the fundamental is the reference, not the LMS's
    periods = CALIBRATION_PERIODS if cfg.tol_convergence == "auto" else 0
    corrections = 0
    forces = np.zeros((plan.points, plan.harmonics + 1), dtype=complex)
    if strategy == "stepped":
        from ..rig import MODE_LMS

        # the loop's transient after a step depends on where on the S-curve it is taken: the
        # nonlinearity's incremental stiffness there, averaged over the orbit, joins the plant of
        # the linear loop, one step response per amplitude bin (STEP_BINS along the points)
        bins = plan.bins
        responses_x, responses_f = [], []
        periods_needed = int(np.clip(12 * 2.0 / (s.lms_step * n_per), 40, STEP_RESPONSE_PERIODS))
        for stiffness in plan.bin_stiffness:
            key = (s.kd, s.kp, s.lms_step, MODE_LMS, float(stiffness))
            if key not in ctx.responses:
                ctx.responses[key] = step_response(ctx, s, MODE_LMS, periods_needed, stiffness)
            responses_x.append(ctx.responses[key][0])
            responses_f.append(ctx.responses[key][1])
        length = min(r.shape[0] for r in responses_x)
        rx = np.array([r[:length] for r in responses_x])
        rf = np.array([r[:length] for r in responses_f])
        # the transient's own fundamental force error per unit step: f1 - (D + k_inc) x1, zero once settled
        d_bin = plan.stiffness + plan.bin_stiffness
        err1 = (rf[:, :, 1] + 1j * rf[:, :, 2]) - d_bin[:, None] * (rx[:, :, 1] + 1j * rx[:, :, 2])
        re_ = np.stack([err1.real, err1.imag], axis=-1)
        steady = rx[:, -1]                                     # per unit step, settled
        gain = np.hypot(steady[:, 1], steady[:, 2])            # |T(w)| of each bin's loop
        error = -plan.rig[0].copy()   # the LMS starts from zero weights
        error[1] = 0.0
        # each step as the loop sees it: the LMS's transient is driven by the change of the
        # response's fundamental along the model's S-curve
        moved = np.abs(np.diff(np.concatenate([[0.0], plan.rig[:, 1]])))
        steps = moved / np.maximum(gain[bins], 1e-300)
        # x alone for the steady test; x, f and the force error side by side for each point's mean
        lin_x, lin_all = _Superposed(rx), _Superposed(np.concatenate([rx, rf, re_], axis=2))
        cx, cf = rx.shape[2], rf.shape[2]
        now = 0
        linear_error = np.zeros(plan.points, dtype=complex)
        weights = []   # the LMS weights at each point's end, as phasors: the response's plus the error left
        unpredicted = 2 if s.lms_extrapolation else 1
        for j in range(plan.points):
            if j > 0:
                if s.lms_extrapolation and j >= 2:
                    # the weights start on the secant through the last two points' (strategies.stepped)
                    share = (plan.reference[j] - plan.reference[j - 1]) / (plan.reference[j - 1] - plan.reference[j - 2])
                    error = weights[-1] + share * (weights[-1] - weights[-2]) - plan.rig[j]
                else:
                    error -= plan.rig[j] - plan.rig[j - 1]
                error[1] = 0.0
            for sup in (lin_x, lin_all):
                sup.add(now, steps[j], bins[j])
            e0 = error.copy()
            target = steps[:j + 1] @ steady[bins[:j + 1]]   # the linear part's coefficients once settled

            def deviation(p, e0=e0, target=target, start=now):
                # the linear loop (superposed steps: the LMS's transients are in it) plus the
                # model's harmonics the LMS still has to follow (averaged decay)
                nonlinear = coefficients_of(T[None, :] * e0[None, :] * decay[None, :] ** p[:, None])
                return lin_x.at(start + p - 1) - target + nonlinear

            first = s.first_point_periods if j < unpredicted else 0
            if first:   # the LMS converges from zero with the test off, then the test runs
                wait = first + _wait(ctx, s, lambda p, f=first, dev=deviation: dev(p + f), tol)
            else:
                wait = _wait(ctx, s, deviation, tol)
            now += wait
            error = e0 * decay ** wait
            weights.append(plan.rig[j] + error)
            forces[j] = G * S * error
            # the linear part's force error: the point is the mean of the last buffer periods
            window = now - 1 - np.arange(min(s.buffer_periods, wait))
            mean = lin_all.at(window).mean(axis=0)
            xm, fm, em = mean[:cx], mean[cx:cx + cf], mean[cx + cf:]
            x1 = complex(xm[1], xm[2])
            linear_error[j] = complex(em[0], em[1]) / x1 if abs(x1) > 0 else 0.0
            lin_forces = phasors(fm, plan.harmonics)
            lin_forces[1] = 0.0
            forces[j] += lin_forces
        periods += now
    else:
        key = (s.kd, s.kp, "harmonic transients")
        if key not in ctx.responses:
            ctx.responses[key] = harmonic_transients(ctx, s)
        transients = ctx.responses[key]
        reference = np.zeros(plan.harmonics + 1, dtype=complex)   # X*_nf, kept across points
        settled = np.zeros(plan.harmonics + 1, dtype=complex)     # the response's coefficients
        for j in range(plan.points):
            error = reference - plan.rig[j]
            error[1] = 0.0
            done = 0
            while True:
                target = plan.rig[j] + T * error   # X_k = Y_k + T e_k (the fundamental: the point's)
                target[1] = plan.rig[j][1]
                change = np.abs(target - settled)

                def deviation(p, change=change):
                    # the loop's own transient after the change of each harmonic (linear loop)
                    rows = np.clip(p - 1, 0, transients.shape[1] - 1)
                    return np.einsum("k,kpc->pc", change, transients[:, rows])

                periods += _wait(ctx, s, deviation, tol)
                settled = target
                invasive = G * S * error
                nf = float(np.max(np.abs(np.delete(invasive, 1))))
                if nf < cfg.tol_invasiveness_abs or nf < cfg.tol_invasiveness_rel * plan.force[j] \
                        or done >= cfg.max_corrections:
                    break
                # X*_nf := X_nf = Y + T e: the error is multiplied by T(k w)
                reference = target.copy()
                reference[1] = 0.0
                error = T * error
                error[1] = 0.0
                done += 1
            corrections += done
            forces[j] = G * S * error
    err = plan.force_error(forces)
    if strategy == "stepped":
        # the linear transient's force error, per unit response, carried to the model's point
        extra = linear_error * plan.rig[:, 1]
        f_nl = plan.force_rig
        err = err + np.abs((extra * np.conj(f_nl)).real) / np.maximum(np.abs(f_nl) ** 2, 1e-300)
    period = 1.0 / ctx.scm.frequency_hz
    return Prediction(strategy, plan.points, periods * period, periods / max(plan.points, 1),
                      corrections / max(plan.points, 1), float(plan.invasiveness(forces).max()),
                      float(np.median(err)), float(np.max(err)))
