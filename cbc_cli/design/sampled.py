"""The sampled CBC loop as linear algebra: zero-order-hold plant, PD law with delay, LMS weights.

The rig of cbc_cli.kernels.loop, linearised: between samples the plant's modes (m_j, c_j, k_j)
driven at the drive point integrate exactly (matrix exponential of the zero-order hold); at
each sample the controller reads x and x' (eq. 5), its command acts ``delay`` samples later.
Three uses:

- the linear loop (time-invariant): its spectral radius, the interval of kd (or kp) that keeps
  it below 1, and its gain T(W) from the reference x* to the measured x at the sample instants;
- the loop linearised about a periodic orbit of the nonlinear plant (stiffness and damping of
  f_nl evaluated along the orbit): one transition per sample, integrated by RK4;
- the loop with the LMS weights (eq. 23) in its state: time-periodic, so its stability is the
  spectral radius of the monodromy over a whole number of samples (kernels.design).

Everything here is numpy only (``cbc validate`` stays light); the monodromy product is jitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from fractions import Fraction
from typing import Optional

import numpy as np

from ..analysis.bisect import log_bisect

# a period of fs/f samples is taken as p/q periods' worth of whole samples with q at most this
MAX_PERIODS_PER_MONODROMY = 20


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring of an 18-term Taylor series
    (relative error ~1e-15 after scaling the norm below 1/2; checked against scipy.linalg.expm)."""
    a = np.asarray(a, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    b = a / 2.0**squarings
    term = np.eye(a.shape[0])
    out = term.copy()
    for j in range(1, 19):
        term = term @ b / j
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


@dataclass(frozen=True)
class Loop:
    """The sampled loop of a config: modes (n, 3) rows [m kg, c N s/m, k N/m] seen at the drive
    point, sample period dt [s], gains kp [N/m] and kd [N s/m], delay [samples], harmonics H.

    ``difference``: the derivative is helic-daq's StandardProgram's (a helic-standard target), the
    backward difference of the displacement through the tau_d low-pass, d_k = (1 - a) d_(k-1) +
    a (x_k - x_(k-1)) / dt with a = dt / (tau_d + dt), instead of a measured velocity. Its two
    states (x_(k-1), d_(k-1)) are appended to the plant's ([s; x_prev; d_prev]: :meth:`augment`)."""

    modal: tuple
    dt: float
    kp: float
    kd: float
    delay: int
    harmonics: int
    difference: bool = False
    tau_d: float = 0.0

    @classmethod
    def from_config(cls, config) -> "Loop":
        t = config.target
        standard = t is not None and t.standard
        return cls(tuple(tuple(float(v) for v in row) for row in config.system.modal),
                   1.0 / config.experiment.sample_rate, float(config.controller.kp),
                   float(config.controller.kd), int(config.rig.delay_samples), int(config.experiment.harmonics),
                   standard, float(t.tau_d) if standard else 0.0)

    # -- the controller's own states (the StandardProgram's derivative) ---------------------
    @property
    def alpha(self) -> float:
        return self.dt / (self.tau_d + self.dt)

    def augment(self, phi: np.ndarray, gamma: np.ndarray):
        """(phi, gamma) of the plant ((m, m) or (N, m, m)) with the derivative's states appended
        when ``difference``: x_prev' = cx.s, d_prev' = a/dt (cx.s - x_prev) + (1 - a) d_prev."""
        if not self.difference:
            return phi, gamma
        m = phi.shape[-1]
        a, cx = self.alpha, self.cx
        out = np.zeros(phi.shape[:-2] + (m + 2, m + 2))
        out[..., :m, :m] = phi
        out[..., m, :m] = cx
        out[..., m + 1, :m] = a / self.dt * cx
        out[..., m + 1, m] = -a / self.dt
        out[..., m + 1, m + 1] = 1.0 - a
        g = np.zeros(gamma.shape[:-1] + (m + 2,))
        g[..., :m] = gamma
        return out, g

    @property
    def law(self) -> np.ndarray:
        """f = -law . state (+ the reference's terms) on the augmented state: the PD (eq. 5) on
        x and x', or on x and the StandardProgram's derivative."""
        if not self.difference:
            return self.kvec
        a = self.alpha
        return np.concatenate([self.kp * self.cx + self.kd * a / self.dt * self.cx,
                               [-self.kd * a / self.dt, self.kd * (1.0 - a)]])

    @property
    def cx_state(self) -> np.ndarray:
        """x = cx_state . state on the augmented state."""
        return np.concatenate([self.cx, np.zeros(2)]) if self.difference else self.cx

    def derivative_gain(self, z):
        """The derivative's response to e^{i W t} at the samples, per unit: i W for a measured
        velocity; a/dt (1 - 1/z) / (1 - (1 - a)/z) for the StandardProgram's (z = e^{i W dt})."""
        if not self.difference:
            return 1j * np.angle(z) / self.dt
        a = self.alpha
        return a / self.dt * (1.0 - 1.0 / z) / (1.0 - (1.0 - a) / z)

    def with_gains(self, kd: Optional[float] = None, kp: Optional[float] = None) -> "Loop":
        return replace(self, kd=self.kd if kd is None else float(kd), kp=self.kp if kp is None else float(kp))

    # -- the plant --------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.modal)

    @property
    def cx(self) -> np.ndarray:
        """x = cx . s: the drive point's displacement from the modal state [q; q']."""
        return np.concatenate([np.ones(self.n), np.zeros(self.n)])

    @property
    def cv(self) -> np.ndarray:
        return np.concatenate([np.zeros(self.n), np.ones(self.n)])

    def continuous(self):
        """(A, B) of s' = A s + B u, s = [q; q'], u the force at the drive point."""
        n = self.n
        m, c, k = (np.array([row[j] for row in self.modal]) for j in range(3))
        a = np.zeros((2 * n, 2 * n))
        a[:n, n:] = np.eye(n)
        a[n:, :n] = np.diag(-k / m)
        a[n:, n:] = np.diag(-c / m)
        b = np.concatenate([np.zeros(n), 1.0 / m])
        return a, b

    def plant(self):
        """(Phi, Gamma): the exact zero-order-hold transition over one sample, s_{k+1} = Phi s_k + Gamma u_k."""
        a, b = self.continuous()
        m = a.shape[0]
        aug = np.zeros((m + 1, m + 1))
        aug[:m, :m] = a
        aug[:m, m] = b
        e = expm(aug * self.dt)
        return e[:m, :m], e[:m, m]

    @property
    def kvec(self) -> np.ndarray:
        """f = -kvec . s (+ the reference's terms): the PD law on the measured x and x' (eq. 5)."""
        return self.kp * self.cx + self.kd * self.cv

    # -- the linear loop ----------------------------------------------------------------------
    def closed_loop(self, phi=None, gamma=None) -> np.ndarray:
        """The time-invariant closed loop's state matrix over one sample, state [s; line] (with the
        derivative's states after s when ``difference``)."""
        if phi is None:
            phi, gamma = self.augment(*self.plant())
        m, d = phi.shape[0], self.delay
        kvec = self.law
        out = np.zeros((m + d, m + d))
        if d == 0:
            out[:m, :m] = phi - np.outer(gamma, kvec)
            return out
        out[:m, :m] = phi
        out[:m, m + d - 1] = gamma
        out[m, :m] = -kvec
        for t in range(1, d):
            out[m + t, m + t - 1] = 1.0
        return out

    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.closed_loop()))))

    def transfer(self, omega) -> np.ndarray:
        """T(W): measured x over reference x* at the sample instants, steady state, for x* =
        Im(e^{i W t}) and its derivative fed to the PD law (the reference's own x*'); any shape
        of W [rad/s], one batched solve."""
        phi, gamma = self.plant()
        w = np.asarray(omega, dtype=float)
        flat = w.reshape(-1)
        z = np.cos(flat * self.dt) + 1j * np.sin(flat * self.dt)
        delay = z ** (-self.delay)
        eye = np.eye(phi.shape[0])
        if self.difference:    # the StandardProgram: its derivative of the error r - x at the samples
            c = self.kp + self.kd * self.derivative_gain(z)
            lhs = z[:, None, None] * eye - phi + (delay * c)[:, None, None] * np.outer(gamma, self.cx)[None]
            rhs = (delay * c)[:, None] * gamma
        else:
            lhs = z[:, None, None] * eye - phi + delay[:, None, None] * np.outer(gamma, self.kvec)
            rhs = (delay * (self.kp + 1j * flat * self.kd))[:, None] * gamma
        s = np.linalg.solve(lhs, rhs[:, :, None])[:, :, 0]
        return (s @ self.cx).reshape(w.shape)


def stable_interval(loop: Loop, gain: str = "kd", start: Optional[float] = None, rel: float = 1e-9):
    """(lower, upper) of the gain ("kd" or "kp", the other as in ``loop``) for which the linear
    sampled loop is asymptotically stable (spectral radius < 1): bracketed by doubling away from
    a stable start (0, where the plant itself is stable), then bisected. None if no stable start."""

    def radius(value):
        return loop.with_gains(**{gain: value}).spectral_radius()

    if start is None:
        start = 0.0
        if radius(start) >= 1.0:  # an undamped plant: some derivative gain first
            start = next((v for v in np.geomspace(1e-6, 1e6, 61) if radius(v) < 1.0), None)
            if start is None:
                return None
    elif radius(start) >= 1.0:
        return None
    ends = []
    for sign in (-1.0, 1.0):
        inside = start
        step = max(1.0, abs(start))
        outside = None
        for _ in range(80):
            trial = start + sign * step
            if radius(trial) >= 1.0:
                outside = trial
                break
            inside = trial
            step *= 2.0
        if outside is None:
            ends.append(sign * math.inf)
            continue
        for _ in range(200):
            mid = 0.5 * (inside + outside)
            if radius(mid) < 1.0:
                inside = mid
            else:
                outside = mid
            if abs(outside - inside) <= rel * max(abs(inside), 1e-300):
                break
        ends.append(inside)
    return ends[0], ends[1]


@dataclass(frozen=True)
class Commensurate:
    """A whole number of samples spanning a whole number of periods: ``samples`` = ``periods``
    x fs/f, exactly when ``exact``, else for the nearest frequency ``frequency_hz`` that allows it."""

    samples: int
    periods: int
    frequency_hz: float
    exact: bool


def commensurate(frequency_hz: float, sample_rate: float, max_periods: int = MAX_PERIODS_PER_MONODROMY):
    spp = Fraction(sample_rate / frequency_hz).limit_denominator(max_periods)
    samples, periods = spp.numerator, spp.denominator
    f_used = sample_rate * periods / samples
    return Commensurate(samples, periods, f_used, abs(f_used / frequency_hz - 1.0) < 1e-12)


def lms_basis(harmonics: int, omega: float, dt: float, samples: int, kp: float, kd: float):
    """(q, g) at samples 0..samples-1: the LMS basis [1, sin wt, cos wt, ...] and the command's
    gain on the weights g = kp q_nf + kd q_nf' (x*_nf = w.q_nf and its derivative, eq. 22)."""
    nb = 2 * harmonics + 1
    theta = omega * dt * np.arange(samples)
    q = np.empty((samples, nb))
    dq = np.zeros((samples, nb))
    q[:, 0] = 1.0
    for k in range(1, harmonics + 1):
        q[:, 2 * k - 1] = np.sin(k * theta)
        q[:, 2 * k] = np.cos(k * theta)
        if k > 1:
            dq[:, 2 * k - 1] = k * omega * np.cos(k * theta)
            dq[:, 2 * k] = -k * omega * np.sin(k * theta)
    qnf = q.copy()
    qnf[:, 1:3] = 0.0
    return q, kp * qnf + kd * dq


class _Periodic:
    """The per-sample pieces of one monodromy, computed once for every LMS step tried: the plant's
    transitions (linear, or along an orbit) and the LMS basis over a commensurate span."""

    def __init__(self, loop: Loop, frequency_hz: float, orbit=None, max_periods: int = MAX_PERIODS_PER_MONODROMY):
        self.loop = loop
        self.span = commensurate(frequency_hz, 1.0 / loop.dt, max_periods)
        omega = 2.0 * math.pi * self.span.frequency_hz
        if orbit is None:
            phi, gamma = loop.plant()
            phi, gamma = phi[None], gamma[None]
        else:
            phi, gamma = orbit.transitions(loop, self.span.samples)
        phi, gamma = loop.augment(phi, gamma)
        self.phi, self.gamma = np.ascontiguousarray(phi), np.ascontiguousarray(gamma)
        q, g = lms_basis(loop.harmonics, omega, loop.dt, self.span.samples, loop.kp, loop.kd)
        self.q, self.g = np.ascontiguousarray(q), np.ascontiguousarray(g)

    def step_matrices(self, lms_step: float) -> np.ndarray:
        """The loop's map over each sample of the span as dense matrices (N, dim, dim), state
        [s; line; w]: the update of kernels.design.loop_monodromy, for numpy-only callers
        (``cbc validate``) and the tests."""
        loop = self.loop
        n = self.span.samples
        m, d = self.phi.shape[1], loop.delay
        q, g = (self.q, self.g) if lms_step > 0.0 else (self.q[:, :0], self.g[:, :0])
        nb = q.shape[1]
        dim = m + d + nb
        pick = np.arange(n) % self.phi.shape[0]
        phi, gamma = self.phi[pick], self.gamma[pick]
        command = np.zeros((n, dim))            # f = -kvec.s + g.w
        command[:, :m] = -loop.law
        command[:, m + d:] = g
        applied = command if d == 0 else np.broadcast_to(np.eye(dim)[m + d - 1], (n, dim))
        out = np.zeros((n, dim, dim))
        out[:, :m, :m] = phi
        out[:, :m, :] += gamma[:, :, None] * applied[:, None, :]
        if d:
            out[:, m, :] = command
            for t in range(1, d):
                out[:, m + t, m + t - 1] = 1.0
        if nb:
            out[:, m + d:, m + d:] = np.eye(nb) - lms_step * q[:, :, None] * q[:, None, :]
            out[:, m + d:, :m] = lms_step * q[:, :, None] * loop.cx_state[None, None, :]
        return out

    def multipliers_numpy(self, lms_step: float) -> np.ndarray:
        """:meth:`multipliers` by dense matrix products in numpy (no compiled kernel)."""
        prod = np.eye(self.phi.shape[1] + self.loop.delay + (self.q.shape[1] if lms_step > 0.0 else 0))
        for mk in self.step_matrices(lms_step):
            prod = mk @ prod
        return np.abs(np.linalg.eigvals(prod)) ** (1.0 / self.span.periods)

    def multipliers(self, lms_step: float) -> np.ndarray:
        """|Floquet multipliers| per period, with the LMS at ``lms_step`` (none at 0)."""
        from ..kernels.design import loop_monodromy

        loop = self.loop
        q, g = (self.q, self.g) if lms_step > 0.0 else (self.q[:, :0], self.g[:, :0])
        dim = self.phi.shape[1] + loop.delay + q.shape[1]
        out = np.empty((dim, dim))
        loop_monodromy(self.phi, self.gamma, loop.law, loop.cx_state, np.ascontiguousarray(q), np.ascontiguousarray(g),
                       float(lms_step), int(loop.delay), out)
        return np.abs(np.linalg.eigvals(out)) ** (1.0 / self.span.periods)


def monodromy(loop: Loop, frequency_hz: float, lms_step: float = 0.0, orbit=None,
              max_periods: int = MAX_PERIODS_PER_MONODROMY):
    """Floquet multipliers per period of the sampled loop (with the LMS when ``lms_step`` > 0)
    over a :func:`commensurate` span of samples; ``orbit`` (an :class:`Orbit`) linearises the
    plant about a periodic orbit instead of using the linear plant. Returns (|multipliers|, span)."""
    periodic = _Periodic(loop, frequency_hz, orbit, max_periods)
    return periodic.multipliers(lms_step), periodic.span


def largest_stable_step(loop: Loop, frequency_hz: float, orbit=None, rel: float = 1e-3,
                        max_periods: int = MAX_PERIODS_PER_MONODROMY, guess: Optional[float] = None):
    """The largest LMS step mu keeping the monodromy's multipliers inside the unit circle (0 when
    even a vanishing step diverges, e.g. where Re S <= 0), by bisection in log(mu) below the LMS's
    own bound 2 / (1 + H) (|q|^2 = 1 + H); ``guess`` (e.g. the small-amplitude bound) brackets it first."""

    periodic = _Periodic(loop, frequency_hz, orbit, max_periods)

    def stable(mu):
        return np.max(periodic.multipliers(mu)) < 1.0

    ceiling = 2.0 / (1.0 + loop.harmonics)
    lo, hi = 1e-6 * ceiling, ceiling
    if not stable(lo):
        return 0.0
    if guess:
        a, b = 0.7 * guess, min(1.2 * guess, ceiling)
        if stable(a):
            lo = a
            hi = b if not stable(b) else hi
        else:
            hi = a
    return log_bisect(stable, lo, hi, rel=rel)[0]


@dataclass(frozen=True)
class Orbit:
    """A periodic orbit of the model, x(t) = sum of its Fourier coefficients (axis convention of
    cbc_cli.kernels.fourier) at angular frequency omega, with the phase the loop sees at sample 0."""

    coefficients: np.ndarray
    omega: float
    terms: tuple
    substeps: int = 4

    def motion(self, t):
        c = self.coefficients
        th = self.omega * np.asarray(t, dtype=float)
        x = np.full(th.shape, c[0])
        v = np.zeros(th.shape)
        for k in range(1, (c.size - 1) // 2 + 1):
            s, co = np.sin(k * th), np.cos(k * th)
            x += c[2 * k - 1] * s + c[2 * k] * co
            v += k * self.omega * (c[2 * k - 1] * co - c[2 * k] * s)
        return x, v

    def transitions(self, loop: Loop, samples: int):
        """(phi (N, m, m), gamma (N, m)): each sample's transition of the plant linearised along
        the orbit, A(t) = A - B (df_nl/dx(t) cx + df_nl/dx'(t) cv), by RK4 (``substeps`` per sample)."""
        from ..nonlinearity import total_derivatives

        a0, b = loop.continuous()
        m = a0.shape[0]
        cx, cv = loop.cx, loop.cv
        h = loop.dt / self.substeps
        starts = loop.dt * np.arange(samples)

        def rate(t, y):  # y (N, m, m + 1): [Psi, gamma]; dy/dt = A(t) y + [0, B]
            x, v = self.motion(t)
            kx, cvv = total_derivatives(self.terms, x, v)
            out = np.einsum("ij,njk->nik", a0, y)
            coupling = kx[:, None] * cx[None, :] + cvv[:, None] * cv[None, :]   # (N, m)
            out -= b[None, :, None] * np.einsum("nj,njk->nk", coupling, y)[:, None, :]
            out[:, :, m] += b
            return out

        y = np.zeros((samples, m, m + 1))
        y[:, :, :m] = np.eye(m)
        for j in range(self.substeps):
            t = starts + j * h
            k1 = rate(t, y)
            k2 = rate(t + 0.5 * h, y + 0.5 * h * k1)
            k3 = rate(t + 0.5 * h, y + 0.5 * h * k2)
            k4 = rate(t + h, y + h * k3)
            y = y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return y[:, :, :m], y[:, :, m]
