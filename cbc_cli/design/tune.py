"""``cbc tune``: the CBC controller and the adaptive filter designed from the model, before the test.

For each frequency of a config, over its amplitude range (section 4.1 of the paper left this open):

- **Unfolding.** With the higher harmonics non-invasive the controller's fundamental is the
  forcing, F = G (X* - X) with G = kp + i w kd in the phasor z = X_s + i X_c of each harmonic
  (eq. 9), so the harmonic-balance S-curve F(X) gives the reference amplitude
  X*_f(X) = |X + F(X)/G|; the S-curve is one-to-one in X*_f where X*_f grows with X. The smallest
  kd for which it does over the config's range is ``kd_min_one_to_one`` (Fig. 4).
- **Stability.** The interval of kd (and kp) for which the sampled linear loop is stable
  (design.sampled), and the Floquet multipliers of the sampled loop about the model's orbits
  along the S-curve, open-loop-unstable ones included.
- **The LMS in the loop.** The largest stable step mu (the monodromy of plant + delay line +
  LMS weights over a whole number of samples), at small amplitude and about the orbits along
  the S-curve; the averaged e-folding time of each harmonic's weights, 1/(mu Re S(0)) samples
  for the mean, 2/mu for the fundamental, 2/(mu Re S(k w)) for k >= 2, S = 1 - T (DESIGN.md).
- **Prediction.** The waits per point for stepped and offline CBC, from the loop's decay, the
  LMS lag (each step moves the harmonics the LMS must follow: their error decays as
  exp(-mu S n / 2) and leaves X_k off by T e), the corrections offline needs (each multiplies the
  invasiveness by |T(k w)|) and white noise (the steady-state test's closed-form pass
  probability); the invasiveness left at each accepted point, F_k = G_k S_k e_k, and the force
  error it causes, by the harmonic-balance sensitivity of the fundamental force to the
  non-fundamental forcing at the orbit.
- **Recommendation.** kd, kp, lms_step, interval/buffer that reach the accuracy target in the
  least predicted time within the margins (kd at most half its stable bound and at least twice
  the unfolding bound, mu at most a third of its bound along the whole S-curve).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..analysis.bisect import log_bisect

from .sampled import Loop, Orbit, largest_stable_step, monodromy, stable_interval

# the accuracy targets of the recommendation: offline CBC's (force error against the model)
TARGET_MEDIAN = 0.001
TARGET_MAX = 0.005
# design margins (the issue's): kd <= KD_STABLE_MARGIN x its stable bound, >= KD_UNFOLD_MARGIN x
# its unfolding bound; mu <= MU_MARGIN x its bound along the S-curve
KD_STABLE_MARGIN = 0.5
KD_UNFOLD_MARGIN = 2.0
MU_MARGIN = 1.0 / 3.0
SCURVE_POINTS = 200        # harmonic-balance points of each frequency's S-curve
ORBIT_POINTS = 6           # orbits along the S-curve at which the Floquet and LMS bounds are taken
MODEL_HARMONICS = 7        # at least; the config's H if larger
CALIBRATION_PERIODS = 50   # tol_convergence 'auto' (rig: strategies.base.calibrate_tolerance)
from ..rig.base import MAX_INTERVALS_PER_WAIT as WAIT_INTERVALS  # a wait's budget, in intervals


def phasors(coefficients, harmonics: int) -> np.ndarray:
    """z_k = X_ks + i X_kc for k = 1..H, and z_0 = X_0: (..., H + 1) complex; x_k(t) = Im(z_k e^{i k w t})."""
    c = np.asarray(coefficients, dtype=float)
    z = np.empty(c.shape[:-1] + (harmonics + 1,), dtype=complex)
    z[..., 0] = c[..., 0]
    z[..., 1:] = c[..., 1:2 * harmonics:2] + 1j * c[..., 2:2 * harmonics + 1:2]
    return z


def coefficients_of(z: np.ndarray) -> np.ndarray:
    """The inverse of :func:`phasors` (the mean's imaginary part dropped)."""
    h = z.shape[-1] - 1
    c = np.empty(z.shape[:-1] + (2 * h + 1,))
    c[..., 0] = z[..., 0].real
    c[..., 1::2] = z[..., 1:].real
    c[..., 2::2] = z[..., 1:].imag
    return c


@dataclass
class ModelScurve:
    """The model's S-curve at one frequency on a grid of response amplitudes X_f (the response's
    fundamental as phase reference, X1c = 0): its harmonics, its forcing phasor F (s + i c), and
    the sensitivity of F_f to non-fundamental forcing."""

    frequency_hz: float
    amplitude: np.ndarray          # (n,) X_f [m]
    response: np.ndarray           # (n, 2Hm + 1) response coefficients
    force: np.ndarray              # (n,) complex fundamental forcing [N]
    sensitivity: np.ndarray        # (n, 2Hm + 1): dF_f per unit non-fundamental force coefficient
    terms: tuple
    note: str = ""

    @functools.cached_property
    def incremental_stiffness(self) -> np.ndarray:
        """The mean over each orbit of df_nl/dx [N/m]: the stiffness a small change of the orbit sees."""
        from ..nonlinearity import total_derivatives

        if not self.terms:
            return np.zeros(self.amplitude.size)
        tau = 2.0 * math.pi * np.arange(64) / 64
        c = self.response
        h = (c.shape[1] - 1) // 2
        x = np.tile(c[:, :1], (1, tau.size))
        v = np.zeros_like(x)
        for k in range(1, h + 1):
            x += c[:, 2 * k - 1:2 * k] * np.sin(k * tau) + c[:, 2 * k:2 * k + 1] * np.cos(k * tau)
            v += k * self.omega * (c[:, 2 * k - 1:2 * k] * np.cos(k * tau) - c[:, 2 * k:2 * k + 1] * np.sin(k * tau))
        kx, _ = total_derivatives(self.terms, x, v)
        return kx.mean(axis=1)

    @property
    def omega(self) -> float:
        return 2.0 * math.pi * self.frequency_hz

    def reference_amplitude(self, kp: float, kd: float) -> np.ndarray:
        """X*_f along the S-curve under the PD law (non-invasive higher harmonics)."""
        return np.abs(self.amplitude + self.force / complex(kp, self.omega * kd))

    def rig_rotation(self, kp: float, kd: float) -> np.ndarray:
        """alpha such that z e^{i alpha} puts the reference X* on the sine axis (the rig's phase)."""
        return -np.angle(self.amplitude + self.force / complex(kp, self.omega * kd))


def model_scurve(config, frequency_hz: float, points: int = SCURVE_POINTS) -> ModelScurve:
    """Harmonic balance along [amplitude_start, amplitude_stop] (stopped, with a note, where Newton fails)."""
    from ..reference.harmonic_balance import HarmonicBalance, HarmonicBalanceError, Model

    model = Model.from_config(config)
    harmonics = max(MODEL_HARMONICS, config.experiment.harmonics)
    hb = HarmonicBalance(model, harmonics)
    s = config.strategy
    grid = np.linspace(s.amplitude_start, s.amplitude_stop, points)
    omega = 2.0 * math.pi * frequency_hz
    rows, forces, sens, note = [], [], [], ""
    guess = None
    for j, a in enumerate(grid):
        try:
            if guess is not None:
                guess = guess * (a / grid[j - 1])
            x = hb.solve_point(a, omega, guess)
        except HarmonicBalanceError:
            note = (f"harmonic balance stops converging at X_f = {a:.3g} m; the design covers "
                    f"X_f <= {grid[max(j - 1, 0)]:.3g} m")
            break
        guess = x
        r = hb.residual(x, omega)
        jac, _ = hb.jacobian(x, omega)
        nf = hb.nf
        # R_nf(X) = F_nf: a non-fundamental force dF_nf moves X_nf by J_nf,nf^-1 dF_nf and the
        # fundamental force by J_1,nf dX_nf; F_f = |F1| changes along F1
        dx = np.linalg.solve(jac[np.ix_(nf, nf)].T, jac[np.ix_([1, 2], nf)].T)  # (nf, 2)
        ff = math.hypot(r[1], r[2])
        row = np.zeros(hb.nb)
        row[nf] = dx @ (np.array([r[1], r[2]]) / max(ff, 1e-300))
        rows.append(x)
        forces.append(complex(r[1], r[2]))
        sens.append(row)
    if len(rows) < 2:
        raise ValueError(f"{frequency_hz:g} Hz: harmonic balance fails at the first amplitudes ({note})")
    n = len(rows)
    return ModelScurve(float(frequency_hz), grid[:n], np.array(rows), np.array(forces), np.array(sens),
                       tuple(config.system.nonlinearity), note)


def kd_min_one_to_one(scm: ModelScurve, kp: float, kd_max: float = 1e9) -> float:
    """The smallest kd [N s/m] (kp given) for which X*_f grows with X_f all along the S-curve."""

    def one_to_one(kd):
        return bool(np.all(np.diff(scm.reference_amplitude(kp, kd)) > 0.0))

    lo, hi = 1e-9, kd_max
    if one_to_one(lo):
        return 0.0
    if not one_to_one(hi):
        return math.inf
    return log_bisect(lambda kd: not one_to_one(kd), lo, hi, rel=1e-6)[1]


def orbits(scm: ModelScurve, kp: float, kd: float, count: int = ORBIT_POINTS):
    """``count`` orbits evenly along the S-curve, in the rig's phase (reference on the sine axis)."""
    pick = np.unique(np.linspace(0, scm.amplitude.size - 1, count).round().astype(int))
    alpha = scm.rig_rotation(kp, kd)
    hm = (scm.response.shape[1] - 1) // 2
    out = []
    for j in pick:
        z = phasors(scm.response[j], hm) * np.exp(1j * np.arange(hm + 1) * alpha[j])
        out.append((float(scm.amplitude[j]), Orbit(coefficients_of(z), scm.omega, scm.terms)))
    return out


# ----------------------------------------------------------------------------- predictions


@dataclass(frozen=True)
class Settings:
    """What the design chooses: gains [N/m, N s/m], LMS step, steady-state test [periods]."""

    kd: float
    kp: float
    lms_step: float
    interval_periods: int
    buffer_periods: int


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
    for b in range(0, checks.size, 4):  # a few checks at a time: most points pass at the first
        cs = checks[b:b + 4]
        lo = int(cs[0]) - buffer + 1
        dev = deviation(np.arange(lo, int(cs[-1]) + 1))
        for p in cs:
            window = dev[p - buffer + 1 - lo:p + 1 - lo]
            chance = ctx.noise_pass(tol - float(np.max(np.std(window, axis=0))))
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

    def __init__(self, responses):
        self.responses = responses
        self.settled = np.zeros(responses.shape[2])
        self.times: list[int] = []
        self.sizes: list[float] = []
        self.bins: list[int] = []

    def add(self, time: int, size: float, bin_index: int = 0) -> None:
        last = self.responses.shape[1] - 1
        keep = [j for j, t in enumerate(self.times) if time - t < last]
        for j in range(len(self.times)):
            if j not in keep:
                self.settled += self.sizes[j] * self.responses[self.bins[j], last]
        self.times = [self.times[j] for j in keep] + [time]
        self.sizes = [self.sizes[j] for j in keep] + [size]
        self.bins = [self.bins[j] for j in keep] + [int(bin_index)]

    def at(self, periods) -> np.ndarray:
        """The coefficients at the absolute periods (0 = the first period after the first step; no
        earlier than the last step added)."""
        lags = np.asarray(periods)[:, None] - np.asarray(self.times)[None, :]
        lags = np.clip(lags, 0, self.responses.shape[1] - 1)  # each response holds its last row
        rows = self.responses[np.asarray(self.bins)[None, :], lags]
        return self.settled + np.einsum("k,pkc->pc", np.asarray(self.sizes), rows)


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
    rho = plan.rho_period
    periods = CALIBRATION_PERIODS if cfg.tol_convergence == "auto" else 0
    corrections = 0
    forces = np.zeros((plan.points, plan.harmonics + 1), dtype=complex)
    previous = np.zeros(plan.harmonics + 1, dtype=complex)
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
        lin_x, lin_f, lin_e = _Superposed(rx), _Superposed(rf), _Superposed(re_)
        now = 0
        linear_error = np.zeros(plan.points, dtype=complex)
        for j in range(plan.points):
            if j > 0:
                error -= plan.rig[j] - plan.rig[j - 1]
                error[1] = 0.0
            for sup in (lin_x, lin_f, lin_e):
                sup.add(now, steps[j], bins[j])
            e0 = error.copy()
            target = steps[:j + 1] @ steady[bins[:j + 1]]   # the linear part's coefficients once settled

            def deviation(p, e0=e0, target=target, start=now):
                # the linear loop (superposed steps: the LMS's transients are in it) plus the
                # model's harmonics the LMS still has to follow (averaged decay)
                nonlinear = coefficients_of(T[None, :] * e0[None, :] * decay[None, :] ** p[:, None])
                return lin_x.at(start + p - 1) - target + nonlinear

            wait = _wait(ctx, s, deviation, tol)
            now += wait
            error = e0 * decay ** wait
            forces[j] = G * S * error
            # the linear part's force error: the point is the mean of the last buffer periods
            window = now - 1 - np.arange(min(s.buffer_periods, wait))
            xm = lin_x.at(window).mean(axis=0)
            fm = lin_f.at(window).mean(axis=0)
            em = lin_e.at(window).mean(axis=0)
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


# ----------------------------------------------------------------------------- per frequency


@dataclass
class FrequencyDesign:
    """The design figures at one frequency (the JSON of DESIGN.md, Second round, and more)."""

    frequency_hz: float
    kd_min_one_to_one: float
    kd_stable: tuple
    kp_stable: tuple
    lms_step_max: float                # small amplitude (the linear plant)
    lms_step_max_scurve: float         # the least along the S-curve's orbits
    lms_step_max_at: float             # ... at this response amplitude [m]
    lms_monodromy_exact: bool          # a whole number of samples spans the monodromy's periods
    lms_monodromy_frequency_hz: float  # the frequency the monodromy was taken at
    lms_stable: bool
    re_s: list
    lms_time_constants_periods: list
    floquet_max: float                 # largest multiplier per period of the PD loop along the S-curve
    reference_one_to_one: bool
    predicted: dict = field(default_factory=dict)
    note: str = ""

    def as_json(self) -> dict:
        def num(v):
            return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else round(float(v), 6)

        return {
            "frequency_hz": self.frequency_hz,
            "kd_min_one_to_one": num(self.kd_min_one_to_one),
            "kd_stable": [num(v) for v in self.kd_stable],
            "kp_stable": [num(v) for v in self.kp_stable],
            "lms_step_max": num(min(self.lms_step_max, self.lms_step_max_scurve)),
            "lms_step_max_small_amplitude": num(self.lms_step_max),
            "lms_step_max_along_scurve": num(self.lms_step_max_scurve),
            "lms_step_max_at_response_amplitude": num(self.lms_step_max_at),
            "lms_monodromy_exact": self.lms_monodromy_exact,
            "lms_monodromy_frequency_hz": num(self.lms_monodromy_frequency_hz),
            "lms_stable": self.lms_stable,
            "re_s": [num(v) for v in self.re_s],
            "lms_time_constants_periods": [num(v) for v in self.lms_time_constants_periods],
            "floquet_max_multiplier": num(self.floquet_max),
            "reference_one_to_one": self.reference_one_to_one,
            "predicted_time_s": {k: num(p.experiment_time_s) for k, p in self.predicted.items()},
            "predicted": {k: p.as_dict() for k, p in self.predicted.items()},
            **({"note": self.note} if self.note else {}),
        }


def sensitivity_real_parts(loop: Loop, frequencies_hz) -> np.ndarray:
    """Re S(k w) = Re(1 - T(k w)) for k = 0..H at each frequency [Hz], (n, H+1), in one batched
    solve: the LMS follows harmonic k >= 2 (and the mean) only where it is > 0."""
    ks = np.arange(loop.harmonics + 1)
    return (1.0 - loop.transfer(np.outer(np.atleast_1d(frequencies_hz), ks) * 2.0 * math.pi)).real


def time_constants(loop: Loop, frequency_hz: float, lms_step: float):
    """(Re S(k w) for k = 0..H, averaged e-folding times of each harmonic's LMS weights [periods])."""
    ks = np.arange(loop.harmonics + 1)
    re = sensitivity_real_parts(loop, frequency_hz)[0]
    samples_per_period = 1.0 / (loop.dt * frequency_hz)
    tau = np.empty(ks.size)
    tau[0] = 1.0 / (lms_step * re[0]) if re[0] > 0 else math.inf
    tau[1] = 2.0 / lms_step
    for k in ks[2:]:
        tau[k] = 2.0 / (lms_step * re[k]) if re[k] > 0 else math.inf
    re_out = re.copy()
    re_out[1] = 1.0  # the fundamental weights are not fed back: S = 1 for them
    return re_out, tau / samples_per_period


def lms_bounds(loop: Loop, scm: ModelScurve, max_periods: Optional[int] = None, count: int = ORBIT_POINTS):
    """(mu_max at small amplitude, least mu_max along the S-curve, at which X_f, exact, frequency used)."""
    from .sampled import MAX_PERIODS_PER_MONODROMY, commensurate

    mp = max_periods or MAX_PERIODS_PER_MONODROMY
    f = scm.frequency_hz
    small = largest_stable_step(loop, f, max_periods=mp)
    least, at = math.inf, math.nan
    for amplitude, orbit in orbits(scm, loop.kp, loop.kd, count):
        mu = largest_stable_step(loop, f, orbit=orbit, max_periods=mp, guess=small)
        if mu < least:
            least, at = mu, amplitude
    span = commensurate(f, 1.0 / loop.dt, mp)
    return small, least, at, span.exact, span.frequency_hz


def floquet_along(loop: Loop, scm: ModelScurve, count: int = ORBIT_POINTS) -> float:
    """The largest Floquet multiplier per period of the sampled PD loop about the S-curve's orbits."""
    worst = 0.0
    for _, orbit in orbits(scm, loop.kp, loop.kd, count):
        worst = max(worst, float(np.max(monodromy(loop, scm.frequency_hz, 0.0, orbit)[0])))
    return worst


def settings_of(config) -> Settings:
    s = config.strategy
    return Settings(float(config.controller.kd), float(config.controller.kp), float(config.lms_step),
                    int(s.interval_periods), int(s.buffer_periods))


def design_frequency(config, frequency_hz: float, scm: Optional[ModelScurve] = None) -> FrequencyDesign:
    ctx = context(config, frequency_hz, scm)
    loop = ctx.loop
    scm = ctx.scm
    kd_stable = stable_interval(loop, "kd") or (math.nan, math.nan)
    kp_stable = stable_interval(loop, "kp") or (math.nan, math.nan)
    small, least, at, exact, f_used = lms_bounds(loop, scm)
    re, tau = time_constants(loop, frequency_hz, config.lms_step)
    mu = config.lms_step
    s = settings_of(config)
    design = FrequencyDesign(
        frequency_hz=float(frequency_hz),
        kd_min_one_to_one=kd_min_one_to_one(scm, loop.kp),
        kd_stable=tuple(kd_stable), kp_stable=tuple(kp_stable),
        lms_step_max=small, lms_step_max_scurve=least, lms_step_max_at=at,
        lms_monodromy_exact=exact, lms_monodromy_frequency_hz=f_used,
        lms_stable=bool(mu < min(small, least) and np.all(re > 0)),
        re_s=list(re), lms_time_constants_periods=list(tau),
        floquet_max=floquet_along(loop, scm),
        reference_one_to_one=bool(np.all(np.diff(scm.reference_amplitude(loop.kp, loop.kd)) > 0)),
        note=scm.note,
    )
    if loop.spectral_radius() < 1.0:  # an unstable loop has no S-curve to predict
        design.predicted = {name: predict(ctx, s, name) for name in ("stepped", "offline")}
    else:
        design.note = (design.note + "; " if design.note else "") + "the configured loop is unstable: no prediction"
    return design


# ----------------------------------------------------------------------------- recommendation

SEARCH_FREQUENCIES = 4      # the recommendation searches at most this many of the config's frequencies
SEARCH_KD = 7               # kd values between the margins (log-spaced), with the configured one
SEARCH_MU = (1.0, 0.6, 0.35, 0.15)   # fractions of the capped step mu_max / 3
SEARCH_WAITS = ((10, 5), (10, 2), (15, 2), (20, 2), (30, 2), (40, 2))  # (interval, buffer) [periods]
VERIFY_CANDIDATES = 5       # simulated in order of predicted time until one meets the target (per pass)
BOUND_ORBITS = 3            # orbits per S-curve for the mu bound while searching
BOUND_PERIODS = 8           # and at most this many periods per monodromy


@dataclass
class Candidate:
    settings: Settings
    predicted: dict            # frequency -> Prediction (stepped)
    verified: Optional[dict] = None   # frequency -> {time, median, max, invasiveness}

    @property
    def time_s(self) -> float:
        return sum(p.experiment_time_s for p in self.predicted.values())

    def summary(self, which="predicted") -> dict:
        rows = self.predicted if which == "predicted" else self.verified
        if not rows:
            return {}
        get = (lambda r, k: getattr(r, k)) if which == "predicted" else (lambda r, k: r[k])
        return {"experiment_time_s": round(sum(get(r, "experiment_time_s") for r in rows.values()), 4),
                "force_error_median": round(max(get(r, "force_error_median") for r in rows.values()), 7),
                "force_error_max": round(max(get(r, "force_error_max") for r in rows.values()), 7),
                "invasiveness_max": round(max(get(r, "invasiveness_max") for r in rows.values()), 6)}

    def meets(self, target, which="predicted") -> bool:
        row = self.summary(which)
        return bool(row) and row["force_error_median"] <= target.median and row["force_error_max"] <= target.max \
            and row["invasiveness_max"] <= target.invasiveness


@dataclass(frozen=True, eq=True)
class Target:
    """The accuracy a recommendation must reach: force error against the model (median over each
    S-curve's points, and max) and max|F_nf| [N]."""

    median: float = TARGET_MEDIAN
    max: float = TARGET_MAX
    invasiveness: float = 0.01


# the first pass asks the prediction for this fraction of each target (median, max, invasiveness)
PREDICTION_MARGIN = Target(1.0, 1.0, 1.0 / 3.0)


def search_frequencies(config) -> list[float]:
    freqs = config.experiment.frequency_list
    if len(freqs) <= SEARCH_FREQUENCIES:
        return list(freqs)
    pick = np.unique(np.linspace(0, len(freqs) - 1, SEARCH_FREQUENCIES).round().astype(int))
    return [freqs[j] for j in pick]


def with_settings(config, s: Settings):
    """The config with the design's gains, LMS step and steady-state test."""
    strategy = config.strategy.model_copy(update={"lms_step": s.lms_step, "interval_periods": s.interval_periods,
                                                   "buffer_periods": s.buffer_periods})
    controller = config.controller.model_copy(update={"kd": s.kd, "kp": s.kp})
    return config.model_copy(update={"strategy": strategy, "controller": controller})


def simulate(config, frequency_hz: float, strategy: str) -> dict:
    """One S-curve on the simulated rig, scored against the model (what --verify prints)."""
    from ..compare import score_scurve
    from ..reference.harmonic_balance import Model
    from ..strategies import get

    cfg = config.with_strategy(strategy)
    s = get(strategy).run(cfg, frequency_hz)
    err = score_scurve(Model.from_config(cfg), s)[0] if s.points else np.array([np.inf])
    return {"status": s.status, "points": s.points, "experiment_time_s": s.experiment_time_s,
            "periods_per_point": s.experiment_time_s * frequency_hz / max(s.points, 1),
            "invasiveness_max": float(s.invasiveness.max()) if s.points else math.inf,
            "force_error_median": float(np.median(err)), "force_error_max": float(np.max(err))}


def fastest_waits(contexts: dict, kd: float, kp: float, mu: float, target: Target, waits) -> Optional[Candidate]:
    """The candidate with the shortest (interval, buffer) of ``waits`` whose prediction meets the
    target at (kd, kp, mu), or None."""
    for interval, buffer in sorted(waits, key=lambda w: (w[0], -w[1])):
        s = Settings(float(kd), float(kp), float(mu), int(interval), int(buffer))
        cand = Candidate(s, {f: predict(ctx, s, "stepped") for f, ctx in contexts.items()})
        if cand.meets(target):
            return cand
    return None


def _round(value: float, digits: int, up: bool) -> float:
    """``value`` to ``digits`` significant figures, rounded up or down (a setting a user can type,
    on the safe side of the margin it comes from)."""
    if value <= 0 or not math.isfinite(value):
        return value
    scale = 10.0 ** (math.floor(math.log10(value)) - digits + 1)
    n = (math.ceil if up else math.floor)(value / scale - 1e-9 * (1 if up else -1))
    return float(f"{n * scale:.{digits}g}")


def recommend(config, designs: dict, contexts: dict, target: Target, progress=None, bounds=None) -> tuple:
    """(the recommended Candidate or None, every candidate tried, a note): the least predicted
    time among settings within the margins whose prediction meets the target, confirmed by
    simulating it at the search frequencies (the first confirmed in order of predicted time)."""
    freqs = list(contexts)
    kd_unfold = max(designs[f].kd_min_one_to_one for f in freqs)
    kd_bound = min(designs[f].kd_stable[1] for f in freqs)
    kd_hi = KD_STABLE_MARGIN * kd_bound
    kd_lo = max(KD_UNFOLD_MARGIN * kd_unfold, 1e-3 * kd_hi)
    if not (math.isfinite(kd_hi) and kd_lo < kd_hi):
        return None, [], (f"no kd satisfies both margins: twice the unfolding bound is {KD_UNFOLD_MARGIN * kd_unfold:.4g} "
                          f"N s/m, half the stable bound {kd_hi:.4g} N s/m")
    kds = [_round(v, 3, up=(j == 0)) for j, v in enumerate(np.geomspace(kd_lo, kd_hi, SEARCH_KD))]
    kds[-1] = min(kds[-1], _round(kd_hi, 3, up=False))
    if kd_lo <= config.controller.kd <= kd_hi:
        kds.append(float(config.controller.kd))
    kp = float(config.controller.kp)
    base = Loop.from_config(config)
    s_cfg = config.strategy
    waits = sorted(set(SEARCH_WAITS) | {(s_cfg.interval_periods, min(s_cfg.buffer_periods, s_cfg.interval_periods))})
    candidates = []
    for n, kd in enumerate(sorted(set(kds))):
        loop = base.with_gains(kd=kd)
        bound = min(min(lms_bounds(loop, contexts[f].scm, BOUND_PERIODS, BOUND_ORBITS)[:2]) for f in freqs)
        if bounds is not None:
            bounds[float(kd)] = bound
        if progress is not None:
            progress(f"searching kd = {kd:.4g} N s/m ({n + 1} of {len(set(kds))}): mu bound {bound:.3g}")
        if bound <= 0.0:
            continue
        for fraction in SEARCH_MU:
            mu = _round(MU_MARGIN * bound * fraction, 2, up=False)
            feasible_here = 0
            for interval, buffer in sorted(waits, key=lambda w: (w[0], -w[1])):
                s = Settings(float(kd), kp, float(mu), int(interval), int(buffer))
                cand = Candidate(s, {f: predict(contexts[f], s, "stepped") for f in freqs})
                candidates.append(cand)
                feasible_here += cand.meets(target)
                if feasible_here >= 2:  # the fastest and one fallback: longer waits only cost time
                    break
    # the prediction is exact for the linear loop's part and leaves the nonlinear harmonics' LMS lag
    # up to ~4x low at large mu (README, cbc tune): candidates are first taken with margins on the
    # target, then without, and each is simulated before it is recommended
    tried = []
    for margin in (PREDICTION_MARGIN, Target(1.0, 1.0, 1.0)):
        strict = Target(target.median * margin.median, target.max * margin.max, target.invasiveness * margin.invasiveness)
        feasible = sorted((c for c in candidates if c.meets(strict) and all(c is not t for t in tried)), key=lambda c: c.time_s)
        for cand in feasible[:VERIFY_CANDIDATES]:
            if progress is not None:
                progress(f"simulating kd = {cand.settings.kd:.4g}, mu = {cand.settings.lms_step:.3g}, "
                         f"interval {cand.settings.interval_periods}, buffer {cand.settings.buffer_periods}")
            cfg = with_settings(config, cand.settings)
            cand.verified = {f: simulate(cfg, f, "stepped") for f in freqs}
            tried.append(cand)
            if cand.meets(target, "verified"):
                return cand, candidates, ""
    if not tried:
        return None, candidates, ("no setting within the margins is predicted to reach the target (longest waits "
                                  f"tried: interval {max(w[0] for w in waits)} periods)")
    best = min(tried, key=lambda c: c.summary("verified")["force_error_max"])
    return best, candidates, ("the predicted settings did not reach the target when simulated; the most accurate "
                              "simulated one is shown")


# ----------------------------------------------------------------------------- the whole config


@dataclass
class TuneReport:
    config: object
    designs: dict                        # frequency -> FrequencyDesign
    recommended: Optional[Candidate]
    candidates: list
    target: Target
    warnings: list
    note: str = ""
    verification: dict = field(default_factory=dict)   # strategy -> frequency -> simulate()
    bounds: dict = field(default_factory=dict)         # kd searched -> least mu bound at the search frequencies
    contexts: dict = field(default_factory=dict)       # the search frequencies' prediction contexts
    recommended_bound: float = math.nan                # mu bound at the recommended kd, every frequency, whole S-curve

    def as_json(self) -> dict:
        out = {"frequencies": [self.designs[f].as_json() for f in sorted(self.designs)],
               "configured": {"kd": self.config.controller.kd, "kp": self.config.controller.kp,
                              "lms_step": self.config.lms_step,
                              "interval_periods": self.config.strategy.interval_periods,
                              "buffer_periods": self.config.strategy.buffer_periods},
               "target": {"force_error_median": self.target.median, "force_error_max": self.target.max,
                          "invasiveness_max": self.target.invasiveness},
               "warnings": self.warnings}
        if self.recommended is not None:
            s = self.recommended.settings
            out["recommended"] = {"kd": s.kd, "kp": s.kp, "lms_step": s.lms_step,
                                  "interval_periods": s.interval_periods, "buffer_periods": s.buffer_periods}
            out["recommended_predicted"] = self.recommended.summary("predicted")
            out["recommended_verified"] = self.recommended.summary("verified")
            out["recommended_frequencies_hz"] = sorted(self.recommended.predicted)
            kd_min = max(d.kd_min_one_to_one for d in self.designs.values())
            kd_hi = min(d.kd_stable[1] for d in self.designs.values())
            out["recommended_margins"] = {
                "kd_over_unfolding_bound": round(s.kd / kd_min, 4) if kd_min > 0 else None,
                "kd_over_stable_bound": round(s.kd / kd_hi, 4),
                "lms_step_max": round(self.recommended_bound, 6),
                "lms_step_over_its_bound": round(s.lms_step / self.recommended_bound, 4)
                if self.recommended_bound > 0 else None}
        if self.note:
            out["note"] = self.note
        if self.verification:
            out["verification"] = {k: {str(f): v for f, v in rows.items()} for k, rows in self.verification.items()}
        return out


def scurve_warnings(config, designs: dict) -> list[str]:
    """The LMS step against its bound about the S-curve's orbits (beyond the small-amplitude check
    of :func:`configured_warnings`), and a loop that is stable but barely, along the S-curve."""
    out = []
    if config.strategy.type not in ("stepped", "swept"):
        return out
    for f, d in sorted(designs.items()):
        if 0 < d.lms_step_max_scurve <= config.lms_step < d.lms_step_max:
            out.append(f"{f:g} Hz: strategy.lms_step {config.lms_step:g} is above the LMS's bound along the S-curve, "
                       f"{d.lms_step_max_scurve:.4g} at X_f = {d.lms_step_max_at:.3g} m, by "
                       f"{config.lms_step / d.lms_step_max_scurve - 1:.1%}: the S-curve diverges part way")
    return out


def tune(config, target: Target = Target(), verify: bool = False, progress=None) -> TuneReport:
    """Every figure of ``cbc tune`` for a config (see the module docstring)."""
    designs, contexts = {}, {}
    for f in config.experiment.frequency_list:
        if progress is not None:
            progress(f"{f:g} Hz: harmonic balance, bounds, LMS, predictions")
        ctx = context(config, f)
        designs[f] = design_frequency(config, f, ctx.scm)
        contexts[f] = ctx
    warnings = configured_warnings(config, lms=True) + scurve_warnings(config, designs)
    search = {f: contexts[f] for f in search_frequencies(config)}
    bounds = {}
    rec, candidates, note = recommend(config, designs, search, target, progress, bounds)
    report = TuneReport(config, designs, rec, candidates, target, warnings, note, bounds=bounds, contexts=search)
    if rec is not None:
        loop = Loop.from_config(config).with_gains(kd=rec.settings.kd, kp=rec.settings.kp)
        report.recommended_bound = min(min(lms_bounds(loop, contexts[f].scm)[:2]) for f in designs)
    if verify:
        for strategy in ("stepped", "offline"):
            if progress is not None:
                progress(f"--verify: simulating {strategy} CBC with the configured settings")
            report.verification[strategy] = {f: simulate(config, f, strategy) for f in config.experiment.frequency_list}
    return report


# ----------------------------------------------------------------------------- checks before a run

CHECK_FREQUENCIES = 6   # configured_warnings: the costly checks at most at this many frequencies
CHECK_POINTS = 40     # harmonic-balance points per frequency for the unfolding check of validate/run
CHECK_HARMONICS = 3   # enough for the fundamental forcing of the paper's terms (README convergence table)
CHECK_PERIODS = 4     # the LMS check's monodromy spans at most this many periods


def configured_warnings(config, lms: bool = False) -> list[str]:
    """The configured gains checked the way ``cbc tune`` checks them, cheaply (``cbc validate``
    and ``cbc run`` print these before simulating): the linear loop's stability in kd and kp,
    Re S at the harmonics the LMS follows at every frequency and, at up to CHECK_FREQUENCIES of
    them spread over the list (its ends included), the unfolding of the S-curve and the LMS step
    against its small-amplitude bound (with ``lms``, which needs the compiled kernels, the bound's
    value when the step exceeds it)."""
    from ..reference.harmonic_balance import HarmonicBalance, HarmonicBalanceError, Model

    out = []
    if config.strategy.type in ("pll", "backbone"):
        return out  # no CBC controller: a plain sine whose frequency the phase-locked loop moves
    loop = Loop.from_config(config)
    kd, kp = loop.kd, loop.kp
    if loop.spectral_radius() >= 1.0:
        kd_lo, kd_hi = stable_interval(loop.with_gains(kd=0.0), "kd") or (math.nan, math.nan)
        if not (kd_lo < kd < kd_hi):
            where = (f"above its upper bound {kd_hi:.5g} N s/m by {kd / kd_hi - 1:.1%}" if kd >= kd_hi
                     else f"below its lower bound {kd_lo:.4g} N s/m")
            out.append(f"controller.kd {kd:g} N s/m makes the sampled loop unstable: {where} "
                       f"(fs {1 / loop.dt:g} Hz, delay {loop.delay} sample(s))")
        else:
            kp_lo, kp_hi = stable_interval(loop.with_gains(kp=0.0), "kp") or (math.nan, math.nan)
            out.append(f"controller.kp {kp:g} N/m makes the sampled loop unstable: outside [{kp_lo:.4g}, {kp_hi:.4g}] N/m")
        return out  # nothing else means anything on an unstable loop
    model = Model.from_config(config)
    hb = HarmonicBalance(model, min(CHECK_HARMONICS, config.experiment.harmonics))
    s = config.strategy
    grid = np.linspace(*config.amplitude_range, CHECK_POINTS)
    # arclength: the controller and the LMS at the span's ends (the S-curve folding is no concern:
    # the corrector solves for the reference, it does not sweep it)
    lms_strategy = s.type in ("stepped", "swept") or (s.type == "arclength" and s.harmonic_cancellation == "lms")
    freqs = config.experiment.frequency_list
    # the costly checks (the model's S-curve, the LMS's Floquet multipliers) at most at
    # CHECK_FREQUENCIES of them, the ends included: a campaign of 400 frequencies would otherwise
    # spend 30 ms each before the run starts; Re S, in closed form, at every one
    step = max(1, math.ceil((len(freqs) - 1) / max(CHECK_FREQUENCIES - 1, 1)))
    costly = set(range(0, len(freqs), step)) | {len(freqs) - 1}
    re_s = sensitivity_real_parts(loop, freqs) if lms_strategy else None
    for i, f in enumerate(freqs):
        omega = 2.0 * math.pi * f
        forces, guess, amps = [], None, []
        try:
            for j, a in enumerate(grid if not s.continuation and i in costly else ()):
                x = hb.solve_point(a, omega, None if guess is None else guess * (a / grid[j - 1]))
                guess = x
                r = hb.residual(x, omega)
                forces.append(complex(r[1], r[2]))
                amps.append(a)
        except HarmonicBalanceError:
            pass
        if len(amps) >= 2:
            scm = ModelScurve(f, np.array(amps), np.zeros((len(amps), 1)), np.array(forces), np.zeros((len(amps), 1)), ())
            if not np.all(np.diff(scm.reference_amplitude(kp, kd)) > 0.0):
                need = kd_min_one_to_one(scm, kp)
                out.append(f"{f:g} Hz: controller.kd {kd:g} N s/m does not unfold the S-curve (it needs more than "
                           f"{need:.4g} N s/m, {need / kd:.2g}x): X*_f folds back and the continuation jumps across the "
                           "fold (cbc tune)")
        if lms_strategy:
            bad = [k for k, v in enumerate(re_s[i]) if v <= 0 and k != 1]
            if bad:
                out.append(f"{f:g} Hz: Re S <= 0 at harmonic(s) {', '.join(map(str, bad))}: the LMS diverges there "
                           "whatever strategy.lms_step (a delay near a mode?)")
            elif i in costly:
                from .sampled import _Periodic

                # numpy's monodromy (the jitted one agrees, tests/test_tune.py): a run then loads
                # the design kernels only to give the bound of a step found unstable
                periodic = _Periodic(loop, f, max_periods=CHECK_PERIODS)
                radius = float(np.max(periodic.multipliers_numpy(config.lms_step)))
                if radius >= 1.0:
                    bound = largest_stable_step(loop, f, rel=1e-2) if lms else None
                    by = f" {bound:.4g}, by {config.lms_step / bound - 1:.1%}" if bound else ""
                    out.append(f"{f:g} Hz: strategy.lms_step {config.lms_step:g} makes the LMS in the loop diverge at "
                               f"small amplitude (largest Floquet multiplier {radius:.4g} per period; its bound is{by or ' lower'}; "
                               "cbc tune gives it)")
    return out
