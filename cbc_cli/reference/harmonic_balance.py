"""Harmonic balance with alternating frequency-time (AFT) evaluation of the nonlinearity.

Model: m x'' + c x' + k x + f_nl(x, x') = f(t), periodic at angular frequency w.
Unknowns are the Fourier coefficients X of x (axis convention of cbc_cli.kernels.fourier);
the residual R(X, w) = L(w) X + F_nl(X, w) is the force that the motion X needs, so
R_nf = 0 (harmonics 0 and 2..H) makes the forcing monoharmonic, and (R1s, R1c) is that forcing.

- S-curve mode (:func:`scurve`): fix X1s = A, X1c = 0 (the phase reference), solve R_nf = 0
  by Newton; the forcing amplitude is F_f = hypot(R1s, R1c).
- FRC mode (:func:`frc`): fix F_f = F0, continue in (X, w) by pseudo-arclength through the
  folds; stability from Floquet multipliers of one period of the time integration.

AFT uses ``n_time`` uniform samples per period: exact for polynomial nonlinearities of
degree d when n_time > (d+1) H; for the non-smooth terms (dead zone, Coulomb friction) the
aliasing error falls as n_time^-2 (dead zone) and n_time^-1 (friction; the switching instant
is resolved to one sample), so those get 4096 samples by default (0.01 % of F_f, see README).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import InputError
from ..nonlinearity import CoulombFriction, is_smooth, total_derivatives, total_force

DEFAULT_HARMONICS = 15
SMOOTH_TIME_SAMPLES = 256
NONSMOOTH_TIME_SAMPLES = 4096


class HarmonicBalanceError(InputError):
    """Newton or the continuation failed to converge."""


@dataclass(frozen=True)
class Model:
    """The plant of a config, in SI units: m [kg], c [N s/m], k [N/m], nonlinearity terms.

    A modal plant (``system.modes``) also carries ``modes`` = ((m_j, c_j, k_j), ...): the
    drive-point receptance is H(W) = sum_j 1 / (k_j - m_j W^2 + i c_j W), the nonlinear force
    acts at the drive point, so harmonic k obeys X_k = H(k w) (F_k - F_nl,k) exactly; m, c, k
    are then those of the target mode (for scales only).
    """

    mass: float
    damping: float
    stiffness: float
    terms: tuple = ()
    modes: tuple = ()

    @classmethod
    def from_config(cls, config) -> "Model":
        s = config.system
        modal = s.modal
        m, c, k = s.target_mode
        return cls(m, c, k, tuple(s.nonlinearity), tuple(modal) if len(modal) > 1 else ())

    def dynamic_stiffness(self, w: float) -> complex:
        """D(W) = 1 / H(W) at the drive point [N/m]."""
        if not self.modes:
            return complex(self.stiffness - self.mass * w * w, self.damping * w)
        return 1.0 / sum(1.0 / complex(k - m * w * w, c * w) for m, c, k in self.modes)

    def dynamic_stiffness_derivative(self, w: float) -> complex:
        """dD/dW."""
        if not self.modes:
            return complex(-2.0 * self.mass * w, self.damping)
        D = self.dynamic_stiffness(w)
        dH = sum(-complex(-2.0 * m * w, c) / complex(k - m * w * w, c * w) ** 2 for m, c, k in self.modes)
        return -D * D * dH


def time_grid(harmonics: int, n_time: int):
    """The AFT grid of one period: the basis q (n_time, 2H+1) at tau = 2 pi j / n_time, its
    derivative dq/dtau, and the projection (n_time, 2H+1) with samples @ projection = coefficients."""
    nb = 2 * harmonics + 1
    tau = 2.0 * math.pi * np.arange(n_time) / n_time
    q = np.empty((n_time, nb))
    dq = np.empty((n_time, nb))
    q[:, 0], dq[:, 0] = 1.0, 0.0
    for k in range(1, harmonics + 1):
        q[:, 2 * k - 1], q[:, 2 * k] = np.sin(k * tau), np.cos(k * tau)
        dq[:, 2 * k - 1], dq[:, 2 * k] = k * np.cos(k * tau), -k * np.sin(k * tau)
    weights = np.full(nb, 2.0 / n_time)
    weights[0] = 1.0 / n_time
    return q, dq, q * weights


class HarmonicBalance:
    """Residual and Jacobian of harmonic balance for a :class:`Model` with H harmonics."""

    def __init__(self, model: Model, harmonics: int = DEFAULT_HARMONICS, n_time: Optional[int] = None):
        self.model = model
        self.harmonics = int(harmonics)
        # Coulomb friction is integrated exactly between the zero crossings of x' (below);
        # the other terms go through AFT
        self.friction = sum(t.force for t in model.terms if isinstance(t, CoulombFriction))
        self.aft_terms = tuple(t for t in model.terms if not isinstance(t, CoulombFriction))
        if n_time is None:
            n_time = SMOOTH_TIME_SAMPLES if is_smooth(self.aft_terms) else NONSMOOTH_TIME_SAMPLES
        self.n_time = max(int(n_time), 4 * self.harmonics + 4)
        nb = 2 * self.harmonics + 1
        self.nb = nb
        self.q, self.dq, project = time_grid(self.harmonics, self.n_time)
        self.project = project.T  # (nb, n_time): time samples -> coefficients
        self.nf = np.array([0] + list(range(3, nb)), dtype=int)

    # -- pieces -------------------------------------------------------------------------
    def linear(self, omega: float) -> np.ndarray:
        """L(w): the linear dynamic stiffness acting on X [N/m] (read-only: the last frequency's
        is kept, as Newton at one frequency asks for it at every iteration)."""
        return self._kept("_linear_at", omega, self._linear)

    def dlinear(self, omega: float) -> np.ndarray:
        """dL/dw (read-only, the last frequency's kept as :meth:`linear`'s)."""
        return self._kept("_dlinear_at", omega, self._dlinear)

    def _kept(self, name: str, omega: float, compute) -> np.ndarray:
        cached = self.__dict__.get(name)
        if cached is None or cached[0] != omega:
            value = compute(omega)
            value.setflags(write=False)
            cached = (omega, value)
            setattr(self, name, cached)
        return cached[1]

    def _linear(self, omega: float) -> np.ndarray:
        m, c, k = self.model.mass, self.model.damping, self.model.stiffness
        lin = np.zeros((self.nb, self.nb))
        if self.model.modes:
            lin[0, 0] = self.model.dynamic_stiffness(0.0).real
            for h in range(1, self.harmonics + 1):
                s, co = 2 * h - 1, 2 * h
                D = self.model.dynamic_stiffness(h * omega)
                lin[s, s] = lin[co, co] = D.real
                lin[s, co] = -D.imag
                lin[co, s] = D.imag
            return lin
        lin[0, 0] = k
        for h in range(1, self.harmonics + 1):
            s, co = 2 * h - 1, 2 * h
            kk = k - m * (h * omega) ** 2
            lin[s, s] = kk
            lin[co, co] = kk
            lin[s, co] = -c * h * omega
            lin[co, s] = c * h * omega
        return lin

    def _dlinear(self, omega: float) -> np.ndarray:
        m, c = self.model.mass, self.model.damping
        d = np.zeros((self.nb, self.nb))
        if self.model.modes:
            for h in range(1, self.harmonics + 1):
                s, co = 2 * h - 1, 2 * h
                dD = h * self.model.dynamic_stiffness_derivative(h * omega)
                d[s, s] = d[co, co] = dD.real
                d[s, co] = -dD.imag
                d[co, s] = dD.imag
            return d
        for h in range(1, self.harmonics + 1):
            s, co = 2 * h - 1, 2 * h
            d[s, s] = d[co, co] = -2.0 * m * h * h * omega
            d[s, co] = -c * h
            d[co, s] = c * h
        return d

    def motion(self, coefficients: np.ndarray, omega: float):
        """x(tau), v(tau) on the time grid."""
        return self.q @ coefficients, omega * (self.dq @ coefficients)

    def residual(self, coefficients: np.ndarray, omega: float) -> np.ndarray:
        """R(X, w) = L X + F_nl: the force coefficients the motion X needs [N]."""
        x, v = self.motion(coefficients, omega)
        r = self.linear(omega) @ coefficients + self.project @ total_force(self.aft_terms, x, v)
        if self.friction:
            r += self.friction * self.sign_coefficients(coefficients)[0]
        return r

    def jacobian(self, coefficients: np.ndarray, omega: float):
        """(dR/dX, dR/dw)."""
        x, v = self.motion(coefficients, omega)
        dfdx, dfdv = total_derivatives(self.aft_terms, x, v)
        dx = self.project @ (dfdx[:, None] * self.q + omega * dfdv[:, None] * self.dq)
        dw = self.dlinear(omega) @ coefficients + self.project @ (dfdv * (self.dq @ coefficients))
        jac = self.linear(omega) + dx
        if self.friction:
            jac += self.friction * self.sign_coefficients(coefficients)[1]  # sgn(x') ignores w
        return jac, dw

    def sign_coefficients(self, coefficients: np.ndarray):
        """Exact Fourier coefficients of sgn(x'(tau)) and their derivative with respect to X.

        sgn(x') is +-1 between the zero crossings tau_c of x' (found on the grid, refined by
        Newton on the trigonometric polynomial), so its coefficients are sums of exact
        integrals of the basis; moving a crossing by d tau changes them by the jump times the
        basis at tau_c, and d tau_c / dX = -(d x'/dX)(tau_c) / x''(tau_c).
        """
        nb, H = self.nb, self.harmonics
        k = np.arange(1, H + 1)
        dq = self.dq
        vel = dq @ coefficients  # x' / w on the grid
        scale = np.max(np.abs(vel))
        out = np.zeros(nb)
        jac = np.zeros((nb, nb))
        if scale == 0.0:
            return out, jac
        n = self.n_time
        sgn = np.sign(vel)
        change = np.nonzero(sgn != np.roll(sgn, -1))[0]
        if change.size == 0:
            out[0] = sgn[0]
            return out, jac
        step = 2.0 * math.pi / n

        def basis_d(tau):  # d q / d tau at tau
            b = np.zeros(nb)
            b[1::2] = k * np.cos(k * tau)
            b[2::2] = -k * np.sin(k * tau)
            return b

        def basis_dd(tau):
            b = np.zeros(nb)
            b[1::2] = -k * k * np.sin(k * tau)
            b[2::2] = -k * k * np.cos(k * tau)
            return b

        crossings = []
        for j in change:
            tau = (j + 0.5) * step
            if vel[j] != 0.0 and vel[(j + 1) % n] != 0.0:
                tau = j * step + step * vel[j] / (vel[j] - vel[(j + 1) % n])
            for _ in range(30):
                f = basis_d(tau) @ coefficients
                fp = basis_dd(tau) @ coefficients
                if fp == 0.0:
                    break
                d = f / fp
                tau -= d
                if abs(d) < 1e-15:
                    break
            crossings.append((tau % (2.0 * math.pi), basis_dd(tau) @ coefficients, tau))
        crossings.sort()
        taus = np.array([c[0] for c in crossings])
        # sign on each arc [tau_i, tau_{i+1}]: evaluate x' at the arc's middle
        ends = np.append(taus[1:], taus[0] + 2.0 * math.pi)
        mids = 0.5 * (taus + ends)
        signs = np.sign(np.array([basis_d(t) @ coefficients for t in mids]))

        def primitive(tau):  # integral of [1, sin k, cos k] from 0 to tau
            p = np.empty(nb)
            p[0] = tau
            p[1::2] = (1.0 - np.cos(k * tau)) / k
            p[2::2] = np.sin(k * tau) / k
            return p

        weights = np.full(nb, 1.0 / math.pi)
        weights[0] = 1.0 / (2.0 * math.pi)
        for a, b, sg in zip(taus, ends, signs):
            out += sg * (primitive(b) - primitive(a)) * weights
        # derivative: crossing i separates sign signs[i-1] (before) and signs[i] (after)
        q_at = lambda tau: np.concatenate([[1.0], np.ravel(np.column_stack([np.sin(k * tau), np.cos(k * tau)]))])
        for i, (tau, curvature, _) in enumerate(crossings):
            if curvature == 0.0:
                continue
            jump = signs[i - 1] - signs[i]  # d/d tau_c of the integral over the two arcs
            dtau = -basis_d(tau) / curvature  # d tau_c / dX
            jac += np.outer(jump * q_at(tau) * weights, dtau)
        return out, jac

    # -- S-curve mode --------------------------------------------------------------------
    def solve_point(self, amplitude: float, omega: float, guess: Optional[np.ndarray] = None,
                    tol: float = 1e-12, max_iter: int = 60) -> np.ndarray:
        """Coefficients X with X1s = amplitude, X1c = 0 and R_nf(X) = 0 (Newton)."""
        X = np.zeros(self.nb) if guess is None else np.array(guess, dtype=float)
        X[1] = amplitude
        X[2] = 0.0
        nf = self.nf
        scale = max(abs(amplitude), 1e-300)
        for _ in range(max_iter):
            r = self.residual(X, omega)[nf]
            jac, _ = self.jacobian(X, omega)
            step = np.linalg.solve(jac[np.ix_(nf, nf)], -r)
            X[nf] += step
            if np.max(np.abs(step)) <= tol * scale:
                return X
        # non-smooth terms leave the residual piecewise constant on the AFT grid: accept a
        # residual at the level of one sample's switching error
        r = self.residual(X, omega)
        if np.max(np.abs(r[nf])) <= 1e-6 * max(np.max(np.abs(r[1:3])), 1e-300):
            return X
        raise HarmonicBalanceError(f"harmonic balance did not converge at X1s = {amplitude:g} m, w = {omega:g} rad/s")


@dataclass
class ReferenceCurve:
    """Harmonic-balance S-curve or FRC: coefficient arrays with harmonics on the last axis."""

    frequency_hz: np.ndarray          # (n,)
    response_harmonics: np.ndarray    # (n, 2H+1)
    force_harmonics: np.ndarray       # (n, 2H+1)
    stable: Optional[np.ndarray] = None
    failed: int = 0                   # points harmonic balance could not solve (NaN rows)

    @property
    def response_amplitude(self) -> np.ndarray:
        return np.hypot(self.response_harmonics[:, 1], self.response_harmonics[:, 2])

    @property
    def force_amplitude(self) -> np.ndarray:
        return np.hypot(self.force_harmonics[:, 1], self.force_harmonics[:, 2])

    @property
    def phase_lag_deg(self) -> np.ndarray:
        """Lag of the response's fundamental behind the force's [deg]."""
        from ..analysis.harmonics import phase_lag_deg

        return phase_lag_deg(self.response_harmonics, self.force_harmonics)


def turning_points(frequency_hz) -> np.ndarray:
    """Indices where an FRC's frequency reverses: its folds (saddle-nodes of a single mode)."""
    d = np.diff(np.asarray(frequency_hz, dtype=float))
    return np.nonzero(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1


SUBSTEP_FLOOR = 1.0 / 256   # an amplitude step is halved down to this fraction before a point fails


def _guess(path, amplitude):
    """The harmonics at ``amplitude`` from the solutions so far: the secant through the last two,
    else the last one scaled (the harmonics scale with the amplitude at first), else none."""
    if not path:
        return None
    a1, x1 = path[-1]
    if len(path) >= 2:
        a0, x0 = path[-2]
        if a1 != a0:
            return x1 + (amplitude - a1) / (a1 - a0) * (x1 - x0)
    return x1 * (amplitude / a1) if a1 else x1


def _solve_along(hb: "HarmonicBalance", omega: float, amplitude: float, path: list):
    """X at ``amplitude``, warm-started along the amplitude from ``path`` [(amplitude, X), ...]:
    directly, else by sub-steps from the last solution, halved down to SUBSTEP_FLOOR of the step
    where Newton fails (a 3:1 modal interaction's third harmonic grows steeply with the amplitude).
    Appends to ``path``; raises HarmonicBalanceError when even the smallest sub-step fails."""
    try:
        X = hb.solve_point(amplitude, omega, _guess(path, amplitude))
        path.append((amplitude, X))
        return X
    except (HarmonicBalanceError, np.linalg.LinAlgError):
        if not path:
            raise
    start = path[-1][0]
    span = amplitude - start
    a, h = start, 0.5 * span
    while abs(amplitude - a) > 1e-12 * abs(span):
        nxt = a + h if abs(h) < abs(amplitude - a) else amplitude
        try:
            X = hb.solve_point(nxt, omega, _guess(path, nxt))
        except (HarmonicBalanceError, np.linalg.LinAlgError):
            h *= 0.5
            if abs(h) < SUBSTEP_FLOOR * abs(span):
                raise HarmonicBalanceError(f"harmonic balance did not converge at X1s = {nxt:g} m, "
                                           f"w = {omega:g} rad/s (sub-steps of {abs(h):.3g} m failed)") from None
            continue
        path.append((nxt, X))
        a = nxt
        h = 2.0 * h
    return path[-1][1]


def scurve(model: Model, frequency_hz: float, amplitudes, harmonics: int = DEFAULT_HARMONICS,
           n_time: Optional[int] = None, strict: bool = True) -> ReferenceCurve:
    """S-curve at ``frequency_hz`` [Hz]: the monoharmonic forcing that holds each X_f [m].

    Each point is warm-started from the ones below it (sub-stepped where Newton fails).
    ``strict``: a point that still fails raises HarmonicBalanceError; otherwise it is NaN (its
    count in the curve's ``failed``) and the next point starts afresh."""
    hb = HarmonicBalance(model, harmonics, n_time)
    omega = 2.0 * math.pi * float(frequency_hz)
    amplitudes = np.asarray(amplitudes, dtype=float)
    xs = np.full((amplitudes.size, hb.nb), np.nan)
    fs = np.full((amplitudes.size, hb.nb), np.nan)
    path: list = []
    failed = 0
    for j in np.argsort(amplitudes):
        try:
            X = _solve_along(hb, omega, amplitudes[j], path)
        except HarmonicBalanceError:
            if strict:
                raise
            failed += 1
            path = []
            continue
        xs[j] = X
        fs[j] = 0.0
        r = hb.residual(X, omega)
        fs[j, 1:3] = r[1:3]
    out = ReferenceCurve(np.full(amplitudes.size, float(frequency_hz)), xs, fs)
    out.failed = failed
    return out


def scurve_force(model: Model, frequency_hz: float, amplitudes, **kwargs) -> np.ndarray:
    """F_f [N] needed to hold each response amplitude X_f [m] at ``frequency_hz``."""
    return scurve(model, frequency_hz, amplitudes, **kwargs).force_amplitude


# ----------------------------------------------------------------------------- FRC mode

MONODROMY_STEPS = 2000   # RK4 steps per period for the Floquet multipliers
STABILITY_MARGIN = 1e-6  # |multiplier| <= 1 + margin counts as stable (finite-difference noise)


class _FrcSystem:
    """G(y) = [R_nf(X, w); (hypot(R1s, R1c) - F0)/F0] in scaled unknowns y = [X\\X1c / a, w / b].

    a is the linear resonant amplitude F0 / (c wn) and b the half-power bandwidth c / m, so a
    unit step crosses the resonance peak whatever the damping. ``forced`` nu > 1: a subharmonic
    orbit, w the base frequency (the forcing's over nu) and the force on harmonic nu of it
    (R_nu's amplitude F0, every other harmonic's zero); X1c = 0 still fixes the phase.
    """

    def __init__(self, hb: HarmonicBalance, force_amplitude: float, forced: int = 1):
        self.hb = hb
        self.F0 = float(force_amplitude)
        self.fs = (2 * forced - 1, 2 * forced)   # the forced harmonic's coefficients
        m = hb.model
        wn = math.sqrt(m.stiffness / m.mass) if m.stiffness > 0 else 1.0
        damping = max(m.damping, 2e-4 * math.sqrt(max(m.stiffness, 1e-300) * m.mass))
        self.a = self.F0 / (damping * wn)  # linear resonant amplitude: the length scale
        self.wn = damping / m.mass  # named for the role in unpack/pack: the frequency scale
        self.free = np.array([j for j in range(hb.nb) if j != 2], dtype=int)  # X1c = 0 fixes the phase
        self.nf = np.array([j for j in range(hb.nb) if j not in self.fs], dtype=int)

    def unpack(self, y):
        X = np.zeros(self.hb.nb)
        X[self.free] = y[:-1] * self.a
        return X, y[-1] * self.wn

    def pack(self, X, omega):
        return np.concatenate([X[self.free] / self.a, [omega / self.wn]])

    def evaluate(self, y):
        X, omega = self.unpack(y)
        hb = self.hb
        r = hb.residual(X, omega)
        jx, jw = hb.jacobian(X, omega)
        s, c = self.fs
        g = math.hypot(r[s], r[c])
        G = np.empty(hb.nb - 1)
        G[:-1] = r[self.nf] / self.F0
        G[-1] = (g - self.F0) / self.F0
        J = np.empty((hb.nb - 1, hb.nb))
        J[:-1, :-1] = jx[np.ix_(self.nf, self.free)] * self.a / self.F0
        J[:-1, -1] = jw[self.nf] * self.wn / self.F0
        dg_dX = (r[s] * jx[s] + r[c] * jx[c]) / max(g, 1e-300)
        dg_dw = (r[s] * jw[s] + r[c] * jw[c]) / max(g, 1e-300)
        J[-1, :-1] = dg_dX[self.free] * self.a / self.F0
        J[-1, -1] = dg_dw * self.wn / self.F0
        return G, J, r


def _tangent(J, previous):
    """Unit null vector of J, oriented along ``previous``."""
    A = np.vstack([J, previous])
    rhs = np.zeros(A.shape[0])
    rhs[-1] = 1.0
    t = np.linalg.solve(A, rhs)
    t /= np.linalg.norm(t)
    return t if t @ previous >= 0 else -t


def _trace(sysf, y, t, r, w_min, w_max, max_points, max_step, closing: bool = False):
    """Pseudo-arclength continuation of ``sysf`` from ``y`` along ``t`` (r its residual): the
    points and their force coefficients until the frequency leaves [w_min, w_max] [rad/s] (the
    first point beyond is kept), and whether the curve came back to its start (``closing``: an
    isola; its first point is then appended as its last)."""
    ys, forces = [y.copy()], [r.copy()]
    start, far, t0 = y.copy(), 0.0, t.copy()
    step = 0.25 * max_step
    while len(ys) < max_points:
        y_pred = y + step * t
        y_new = y_pred.copy()
        ok = False
        for it in range(12):
            G, J, r = sysf.evaluate(y_new)
            A = np.vstack([J, t])
            rhs = np.concatenate([G, [t @ (y_new - y_pred)]])
            dy = np.linalg.solve(A, -rhs)
            y_new += dy
            if np.max(np.abs(dy)) < 1e-11:
                ok = True
                break
        if not ok or not np.all(np.isfinite(y_new)):
            step *= 0.5
            if step < 1e-9:
                raise HarmonicBalanceError(f"FRC continuation at {sysf.F0:g} N stalled near "
                                           f"{sysf.unpack(y)[1] / (2 * math.pi):.5g} Hz")
            continue
        G, J, r = sysf.evaluate(y_new)
        t_new = _tangent(J, t)
        # guard against branch jumping at folds: the corrector must stay near the predictor
        # and the curve must not turn sharply within one step
        if (np.linalg.norm(y_new - y_pred) > 0.3 * step or t_new @ t < math.cos(0.45)) and step > 1e-6:
            step *= 0.5
            continue
        t = t_new
        y = y_new
        ys.append(y.copy())
        forces.append(r.copy())
        if closing:
            gap = float(np.linalg.norm(y - start))
            far = max(far, gap)
            # back at the start going the way it started: near an isola's tip its other side
            # passes within a step of the start too, going the other way
            if far > 4.0 * max_step and gap < 1.5 * step and t @ t0 > 0.0:
                ys.append(start.copy())
                forces.append(forces[0].copy())
                return ys, forces, True
        step = min(max_step, step * (1.3 if it < 4 else 0.7))
        omega = sysf.unpack(y)[1]
        if omega > w_max or omega < w_min:
            break
    return ys, forces, False


def frc(model: Model, force_amplitude: float, frequency_span_hz, harmonics: int = DEFAULT_HARMONICS,
        n_time: Optional[int] = None, max_points: int = 20000, stability: bool = True,
        max_step: float = 0.1) -> ReferenceCurve:
    """FRC at forcing F0 [N] from the low to the high end of the span [Hz], through the folds.

    Pseudo-arclength continuation with a Newton corrector (scaled unknowns, adaptive step);
    ``stable`` from the Floquet multipliers of each orbit (monodromy of one period).
    """
    hb = HarmonicBalance(model, harmonics, n_time)
    sysf = _FrcSystem(hb, force_amplitude)
    f_lo, f_hi = float(min(frequency_span_hz)), float(max(frequency_span_hz))
    w_lo, w_hi = 2 * math.pi * f_lo, 2 * math.pi * f_hi
    # first point: the linear response amplitude as guess, Newton at fixed w
    amp = force_amplitude / abs(model.dynamic_stiffness(w_lo))
    X = hb.solve_point(amp, w_lo)
    for _ in range(100):
        r = hb.residual(X, w_lo)
        g = math.hypot(r[1], r[2])
        if abs(g - force_amplitude) <= 1e-12 * force_amplitude:
            break
        jx, _ = hb.jacobian(X, w_lo)
        # dg/dA along the S-curve by a secant on the solved S-curve
        dA = 1e-6 * max(amp, 1e-300)
        X2 = hb.solve_point(amp + dA, w_lo, X)
        r2 = hb.residual(X2, w_lo)
        slope = (math.hypot(r2[1], r2[2]) - g) / dA
        amp = max(amp - (g - force_amplitude) / slope, 0.5 * amp)
        X = hb.solve_point(amp, w_lo, X)
    y = sysf.pack(X, w_lo)
    G, J, r = sysf.evaluate(y)
    t = _tangent(J, np.eye(y.size)[-1])
    ys, forces, _ = _trace(sysf, y, t, r, 0.5 * w_lo, w_hi, max_points, max_step)
    Xs = np.array([sysf.unpack(v)[0] for v in ys])
    ws = np.array([sysf.unpack(v)[1] for v in ys])
    inside = ws <= w_hi * (1 + 1e-12)
    Xs, ws, Fs = Xs[inside], ws[inside], np.array(forces)[inside]
    Fs[:, 0] = 0.0
    Fs[:, 3:] = 0.0  # the converged residual's non-fundamental part is zero to tolerance
    if stability == "sparse":
        stable = floquet_stable_sparse(model, Xs, Fs, ws)
    else:
        stable = floquet_stable(model, Xs, Fs, ws) if stability else np.ones(ws.size, dtype=bool)
    return ReferenceCurve(ws / (2 * math.pi), Xs, Fs, stable)


def backbone(model: Model, amplitudes, natural_frequency_hz: float, harmonics: int = DEFAULT_HARMONICS,
             n_time: Optional[int] = None) -> ReferenceCurve:
    """The phase-resonance backbone: for each response amplitude X_f [m], the frequency at which
    the monoharmonic force that holds it leads the response's fundamental by 90 deg (its in-phase
    component zero), by Brent's method in w from the last one's (the first from the natural
    frequency of the mode traced, ``natural_frequency_hz``)."""
    from scipy.optimize import brentq

    hb = HarmonicBalance(model, harmonics, n_time)
    amplitudes = np.sort(np.asarray(amplitudes, dtype=float))
    xs = np.zeros((amplitudes.size, hb.nb))
    fs = np.zeros((amplitudes.size, hb.nb))
    ws = np.zeros(amplitudes.size)
    w_prev = 2.0 * math.pi * float(natural_frequency_hz)
    guess = None
    for j, a in enumerate(amplitudes):
        state = {"X": guess}

        def in_phase(w):
            X = hb.solve_point(a, w, state["X"])
            state["X"] = X
            r = hb.residual(X, w)
            return r[1] / max(math.hypot(r[1], r[2]), 1e-300)

        width = 0.01
        lo, hi = w_prev * (1 - width), w_prev * (1 + width)
        f_lo, f_hi = in_phase(lo), in_phase(hi)
        while f_lo * f_hi > 0.0:
            if width > 0.5:
                raise HarmonicBalanceError(f"no phase resonance found at X_f = {a:g} m within 50 % of "
                                           f"{w_prev / (2 * math.pi):.5g} Hz")
            width *= 2.0
            lo, hi = w_prev * (1 - width), w_prev * (1 + width)
            f_lo, f_hi = in_phase(lo), in_phase(hi)
        w = brentq(in_phase, lo, hi, xtol=1e-12 * w_prev, rtol=1e-13)
        X = hb.solve_point(a, w, state["X"])
        r = hb.residual(X, w)
        xs[j], ws[j] = X, w
        fs[j, 1:3] = r[1:3]
        w_prev, guess = w, X
    return ReferenceCurve(ws / (2 * math.pi), xs, fs)


def harmonic_lag(X, force, k: int) -> float:
    """phi_k [rad]: the lag of harmonic k of X behind k times the phase of the force's fundamental
    (force[1:3]); analysis.harmonics.harmonic_phase_lag_deg for one orbit."""
    z = complex(X[2 * k - 1], -X[2 * k]) * complex(force[1], force[2]) ** k
    return math.atan2(z.imag, z.real)


def harmonic_backbone(model: Model, forces, natural_frequency_hz: float, harmonic: int,
                      harmonics: int = DEFAULT_HARMONICS, n_time: Optional[int] = None,
                      width: float = 0.08) -> ReferenceCurve:
    """The backbone of a k:1 superharmonic resonance (k = ``harmonic``): for each force [N], the
    orbit on its FRC where the response's harmonic k lags k times the force's phase by 90 deg.
    The FRC at that force is traced by arclength across ``width`` about natural_frequency_hz / k
    (folds and all), the crossing of 90 deg is bracketed along it, and the orbit is solved for
    exactly: the FRC's equations at the force with phi_k = 90 deg added, unknowns the orbit and
    the frequency (Newton, the phase condition's row by differences)."""
    from scipy.optimize import root

    hb = HarmonicBalance(model, harmonics, n_time)
    k = int(harmonic)
    f_k = float(natural_frequency_hz) / k
    xs, fs, ws = [], [], []
    for force in np.asarray(forces, dtype=float):
        span = width
        while True:   # the FRC across the span, widened upward until it crosses 90 deg (a bent resonance)
            curve = frc(model, force, (f_k * (1 - width), f_k * (1 + span)), harmonics=harmonics, n_time=n_time,
                        stability=False, max_step=0.05)
            lag = np.array([harmonic_lag(X, F, k) for X, F in zip(curve.response_harmonics, curve.force_harmonics)])
            # the first crossing of 90 deg along the curve (the lag grows through the resonance)
            cross = np.nonzero((lag[:-1] - math.pi / 2) * (lag[1:] - math.pi / 2) <= 0.0)[0]
            if cross.size:
                break
            if span >= 0.5:
                raise HarmonicBalanceError(f"the FRC at {force:g} N does not reach phi_{k} = 90 deg within "
                                           f"{100 * span:g} % of {f_k:.5g} Hz")
            span *= 2.0
        j = int(cross[0])
        share = (math.pi / 2 - lag[j]) / (lag[j + 1] - lag[j])
        sysf = _FrcSystem(hb, force)
        y0 = (1 - share) * sysf.pack(curve.response_harmonics[j], 2 * math.pi * curve.frequency_hz[j]) \
            + share * sysf.pack(curve.response_harmonics[j + 1], 2 * math.pi * curve.frequency_hz[j + 1])

        def equations(y):
            G, _, r = sysf.evaluate(y)
            X, _ = sysf.unpack(y)
            return np.concatenate([G, [math.cos(harmonic_lag(X, r, k))]])

        sol = root(equations, y0, method="hybr", options={"xtol": 1e-13})
        if not sol.success or np.max(np.abs(equations(sol.x))) > 1e-9:
            raise HarmonicBalanceError(f"the superharmonic backbone's orbit at {force:g} N did not converge")
        X, w = sysf.unpack(sol.x)
        r = hb.residual(X, w)
        F = np.zeros(hb.nb)
        F[1:3] = r[1:3]
        xs.append(X), fs.append(F), ws.append(w)
    return ReferenceCurve(np.array(ws) / (2 * math.pi), np.array(xs), np.array(fs))


def subharmonic_branch(model: Model, force_amplitude: float, span_hz, nu: int, start_hz: float,
                       harmonics: int = DEFAULT_HARMONICS, n_time: Optional[int] = None, stability=True,
                       max_step: float = 0.5, max_points: int = 20000) -> ReferenceCurve:
    """The 1:nu subharmonic branch at forcing F0 [N] across the forcing span [Hz]: orbits of nu
    forcing periods, in harmonics of the base frequency (the forcing's over nu) with the force on
    harmonic nu. An orbit at ``start_hz`` (forcing) is found by Newton from base amplitudes of
    0.05 to 20 times the force's own response (the largest found: the branch's upper side), then the
    branch is traced by arclength both ways until it leaves the span (round its fold). The curve's
    frequency_hz is the forcing frequency; ``stable`` from the Floquet multipliers of one base
    period. Raises HarmonicBalanceError when no subharmonic orbit exists at start_hz."""
    hb = HarmonicBalance(model, harmonics, n_time)
    sysf = _FrcSystem(hb, force_amplitude, forced=nu)
    lo, hi = float(min(span_hz)), float(max(span_hz))
    w0 = 2 * math.pi * float(start_hz) / nu
    own = force_amplitude / max(abs(model.dynamic_stiffness(nu * w0)), 1e-300)
    sysf.a = own    # the length scale: the force's own response (the linear resonant amplitude is far off)
    best = None
    for guess in np.geomspace(0.05, 20.0, 30) * own:
        X = np.zeros(hb.nb)
        X[1], X[2 * nu - 1] = guess, -own
        y = sysf.pack(X, w0)
        for _ in range(60):
            G, J, _ = sysf.evaluate(y)
            try:
                dy = np.linalg.solve(J[:, :-1], -G)
            except np.linalg.LinAlgError:
                break
            y[:-1] += dy
            if not np.all(np.isfinite(y)):
                break
            if np.max(np.abs(dy)) < 1e-12:
                amp = math.hypot(*sysf.unpack(y)[0][1:3])
                if amp > 1e-3 * own and (best is None or amp > best[0]):
                    best = (amp, y.copy())
                break
    if best is None:
        raise HarmonicBalanceError(f"no 1:{nu} subharmonic orbit at {start_hz:g} Hz and {force_amplitude:g} N "
                                   "(below the branch's threshold, or outside its span)")
    y = best[1]
    G, J, r = sysf.evaluate(y)
    pieces = []
    for sense in (-1.0, 1.0):
        t = _tangent(J, sense * np.eye(y.size)[-1])
        ys, forces, _ = _trace(sysf, y, t, r, 2 * math.pi * lo / nu, 2 * math.pi * hi / nu, max_points, max_step)
        pieces.append((ys, forces))
    ys = pieces[0][0][::-1] + pieces[1][0][1:]
    forces = pieces[0][1][::-1] + pieces[1][1][1:]
    Xs = np.array([sysf.unpack(v)[0] for v in ys])
    ws = np.array([sysf.unpack(v)[1] for v in ys])
    inside = (ws >= 2 * math.pi * lo / nu * (1 - 1e-12)) & (ws <= 2 * math.pi * hi / nu * (1 + 1e-12))
    Xs, ws = Xs[inside], ws[inside]
    Fs = np.zeros_like(Xs)
    Fs[:, 2 * nu - 1:2 * nu + 1] = np.array(forces)[inside][:, 2 * nu - 1:2 * nu + 1]
    if stability == "sparse":
        stable = floquet_stable_sparse(model, Xs, Fs, ws)
    else:
        stable = floquet_stable(model, Xs, Fs, ws) if stability else np.ones(ws.size, dtype=bool)
    return ReferenceCurve(nu * ws / (2 * math.pi), Xs, Fs, stable)


def floquet_multipliers(model: Model, coefficients, force_coefficients, omega: float,
                        steps: int = MONODROMY_STEPS) -> np.ndarray:
    """Floquet multipliers of the orbit X at w under the forcing F (monodromy of one period)."""
    from ..kernels.openloop import monodromy, monodromy_modal
    from ..nonlinearity import pack

    poly, terms = pack(model.terms)
    X = np.asarray(coefficients, dtype=float)
    H = (X.size - 1) // 2
    k = np.arange(1, H + 1)
    if model.modes:
        # modal state of the orbit: the force on the modes g = D X per harmonic, q_j = g / D_j
        modal = np.array(model.modes, dtype=float)
        q0 = np.zeros(len(model.modes))
        v0 = np.zeros(len(model.modes))
        for j, (m, c, kk) in enumerate(model.modes):
            g0 = model.dynamic_stiffness(0.0).real * X[0]
            q0[j] += g0 / kk
            for h in range(1, H + 1):
                Xh = complex(X[2 * h], -X[2 * h - 1])  # Re(A e^{i h w t}) with A = Xc - i Xs
                Ah = model.dynamic_stiffness(h * omega) * Xh / complex(kk - m * (h * omega) ** 2, c * h * omega)
                q0[j] += Ah.real
                v0[j] += (1j * h * omega * Ah).real
        amp = max(math.hypot(X[1], X[2]), 1e-300)
        # RK4 steps for the fastest mode at <= 0.05 rad per step (and the forcing's harmonics)
        w_max = max(max(math.sqrt(kk / m) for m, c, kk in model.modes), H * omega)
        steps = max(400, int(math.ceil(w_max * 2.0 * math.pi / omega / 0.05)))
        M = monodromy_modal(q0, v0, np.ascontiguousarray(force_coefficients, dtype=float), omega, steps,
                            1e-6 * amp, 1e-6 * amp * omega, modal, poly, terms)
        return np.linalg.eigvals(M)
    x0 = X[0] + X[2::2].sum()
    v0 = omega * (k * X[1::2]).sum()
    amp = max(math.hypot(X[1], X[2]), 1e-300)
    M = monodromy(x0, v0, np.ascontiguousarray(force_coefficients, dtype=float), omega, steps,
                  1e-6 * amp, 1e-6 * amp * omega, model.mass, model.damping, model.stiffness, poly, terms)
    return np.linalg.eigvals(M)


SPARSE_STRIDE = 8  # floquet_stable_sparse: every this many points, bisected where the label changes


def floquet_stable_sparse(model: Model, response_harmonics, force_harmonics, omegas) -> np.ndarray:
    """:func:`floquet_stable` at every SPARSE_STRIDE-th point and at both ends, bisected between two
    samples that differ down to the change; labels between equal samples are theirs (for figures:
    a window of the other label narrower than the stride would be missed)."""
    n = len(omegas)
    known = {}

    def label(j):
        if j not in known:
            known[j] = bool(floquet_stable(model, response_harmonics[j:j + 1], force_harmonics[j:j + 1],
                                           omegas[j:j + 1])[0])
        return known[j]

    samples = sorted(set(range(0, n, SPARSE_STRIDE)) | {n - 1})
    out = np.empty(n, dtype=bool)
    for a, b in zip(samples[:-1], samples[1:]):
        lo, hi = a, b
        while hi - lo > 1 and label(lo) != label(hi):
            mid = (lo + hi) // 2
            if label(mid) == label(lo):
                lo = mid
            else:
                hi = mid
        out[a:lo + 1] = label(a)
        out[lo + 1:b + 1] = label(b)
    if n == 1:
        out[0] = label(0)
    return out


def floquet_stable(model: Model, response_harmonics, force_harmonics, omegas) -> np.ndarray:
    """True where every Floquet multiplier lies inside the unit circle."""
    out = np.empty(len(omegas), dtype=bool)
    for j, w in enumerate(omegas):
        mult = floquet_multipliers(model, response_harmonics[j], force_harmonics[j], w)
        out[j] = np.max(np.abs(mult)) <= 1.0 + STABILITY_MARGIN
        if not out[j]:
            # confirm at 4x the resolution: a finite difference straddling a jump of the
            # force (Coulomb friction) can fake an instability at one step count only
            mult = floquet_multipliers(model, response_harmonics[j], force_harmonics[j], w,
                                       steps=4 * MONODROMY_STEPS + 1)
            out[j] = np.max(np.abs(mult)) <= 1.0 + STABILITY_MARGIN
    return out
