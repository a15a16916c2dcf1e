"""Floquet multipliers of a controlled orbit from measured data, without the model.

A converged CBC point is perturbed (the reference's fundamental moved by a random amount each
period) and ``periods`` periods of samples are recorded: the displacement x,
the velocity v (a vibrometer measures both) and the force f that acted over each sample. For a
structure with one mode at the drive point, (x, v) is its whole state and the force is held
over a sample (zero-order hold), so the sampled plant is exactly

    s[n+1] = G(s[n], f[n], theta_n),   s = (x, v)

whatever the controller does; linearised about the periodic orbit it is a *periodic* linear
map of the deviations, ds[n+1] = Phi(theta_n) ds[n] + Gamma(theta_n) df[n], whose coefficients
are smooth periodic functions of the phase theta. The controller enters only through the
measured df: the fit is of the open-loop plant (Barton 2017's idea, applied at the sample rate).
Each coefficient is a Fourier series in theta of order ``order`` (the linearised stiffness
k + 3 k3 x0(theta)^2 of a cubic has harmonics 0 and 2 of a near-sinusoidal orbit); the orbit
itself (x0, v0, f0 as Fourier series of harmonic ORBIT_HARMONICS, fitted to the same samples)
is subtracted first. The monodromy is the product of Phi over one period (the last, fractional
sample by a fractional matrix power), its eigenvalues the multipliers.

Where (x, v) is not the state — several modes at the drive point, found by the check that the
fitted model follows the response over a period — :func:`estimate_structure` takes over: the
linear structure's receptance (identified once per curve from its smallest-amplitude points by
:func:`receptance`, vector fitting) with the nonlinearity's periodic stiffness, fitted at each
point, as feedback at the drive point.

Why at the sample rate and with the state measured: a fit of per-period Fourier coefficients
(the slow flow) averages over the period and is biased by ~0.01 in |mu| on the stable branch;
an ARX of x alone (two lags) is an equation-error fit whose regressors are the noisy outputs,
biased at a signal-to-noise ratio of ~10. Here the regressors are the state itself; the
perturbation moves the reference (which the loop follows), not the force (which the loop
rejects: a force perturbation of a few per cent moves x by ~1e-8 m under kd = 400 N s/m), so
the deviations stay ~100x above a vibrometer's noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

PERTURBED_HARMONICS = 1     # the reference's fundamental is moved, each period at random (not its mean)
ORBIT_HARMONICS = 10        # the orbit subtracted: Fourier series of this harmonic
DEFAULT_ORDER = 4           # Fourier order of the periodic coefficients
FIT_RESIDUAL_LIMIT = 0.95   # one-step residual / deviation step above this: nothing but noise is fitted
SIMULATION_LIMIT = 0.3      # the fitted model run over a period misses the deviation by more: not one mode
SNR_LIMIT = 5.0             # the deviation's rms under this many times the fit's residual: too small for the noise
INSTRUMENT_LAG = 2          # instruments: the regressors this many samples earlier (white sensor noise: no bias)
UNIT_MARGIN = 0.0           # |mu| <= 1 + margin: stable


@dataclass
class Estimate:
    """The multipliers of one point (largest modulus first) or why there are none."""

    multipliers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=complex))
    reason: str = ""
    residual: float = math.nan      # one-step residual relative to the deviations' increments
    simulation: float = math.nan    # the model run freely over a period: rms error / rms deviation
    deviation: float = math.nan     # rms displacement deviation / X_f
    several_modes: bool = False     # declined because (x, v) is not the state: the structure's model may serve

    @property
    def ok(self) -> bool:
        return self.multipliers.size > 0

    @property
    def label(self) -> int:
        """1 stable, 0 unstable, -1 not estimated."""
        if not self.ok:
            return -1
        return int(np.max(np.abs(self.multipliers)) <= 1.0 + UNIT_MARGIN)


def perturbations(rng: np.random.Generator, periods: int, amplitude: float,
                  harmonics: int = PERTURBED_HARMONICS, direction=None, across: float = 1.0) -> np.ndarray:
    """(periods, 2 harmonics + 1) reference offsets [m]: Gaussian sine and cosine coefficients of
    harmonics 1..``harmonics`` (the mean untouched), new each period, with an rms of ``amplitude``
    [m] over the period. Each harmonic moves by independent Gaussian numbers along ``direction``
    (a unit (sine, cosine) pair; (1, 0) without one) and across it, the move across ``across``
    times the std of the one along (1: independent sine and cosine, each std amplitude /
    sqrt(H)). :func:`quiet_direction` makes ``direction`` a move of the controller's force in
    cosine alone."""
    nb = 2 * harmonics + 1
    if across == 1.0:     # independent sine and cosine: the same in every direction
        out = rng.standard_normal((periods, nb)) * (amplitude / math.sqrt(harmonics))
        out[:, 0] = 0.0
        return out
    a, b = (1.0, 0.0) if direction is None else direction
    std = amplitude * math.sqrt(2.0 / (harmonics * (1.0 + across * across)))
    along = rng.standard_normal((periods, harmonics)) * std
    other = rng.standard_normal((periods, harmonics)) * (std * across)
    out = np.zeros((periods, nb))
    out[:, 1::2] = along * a - other * b
    out[:, 2::2] = along * b + other * a
    return out


def quiet_direction(kp: float, kd: float, omega: float) -> tuple[float, float]:
    """The (sine, cosine) direction of the reference's fundamental whose move drives the PD
    controller's force (kp x* + kd v*) in cos(theta) alone: (kd w, kp), normalised.

    Each period's move is a step at the period's start, theta = 0. The content a stepped carrier
    leaks at a low frequency nu << w -- which rings a lightly damped low mode of the controlled
    structure for tens of periods after the recording (the six-mode beam pinned by kd = 400 N s/m
    at its drive point rings at ~10 Hz) -- is first order in nu / w for a force step in
    sin(theta) (integral of t sin(w t) over a period: -T / w) and second order for one in
    cos(theta) (integral of t cos(w t): 0). Measured on the six-mode rig: the ringing 4 periods
    after a recording 1.2e-7 m against 1.2e-6 m with independent sine and cosine."""
    a, b = kd * omega, kp
    norm = math.hypot(a, b)
    return (a / norm, b / norm) if norm > 0.0 else (1.0, 0.0)


def _basis(theta: np.ndarray, order: int) -> np.ndarray:
    """(n, 2 order + 1): 1, cos k theta, sin k theta."""
    cols = [np.ones_like(theta)]
    for k in range(1, order + 1):
        cols.append(np.cos(k * theta))
        cols.append(np.sin(k * theta))
    return np.stack(cols, axis=1)


def _orbit(theta, signals, harmonics):
    """The periodic part of each signal (least-squares Fourier series in theta)."""
    B = _basis(theta, harmonics)
    coef, *_ = np.linalg.lstsq(B, np.column_stack(signals), rcond=None)
    return B @ coef


def _regressors(theta, dx, dv, df, rows, order: int) -> np.ndarray:
    """The rows' regressors: each of dx, dv, df at the row times the Fourier basis in the phase
    (the coefficient functions of Phi and Gamma), and the basis itself (the orbit's remainder)."""
    B = _basis(theta[rows], order)
    return np.concatenate([B * dx[rows, None], B * dv[rows, None], B * df[rows, None], B], axis=1)


def estimate(phase, x, v, f, dt: float, omega: float, order: int = DEFAULT_ORDER,
             amplitude: Optional[float] = None, segments=None) -> Estimate:
    """Multipliers of the open-loop orbit from samples (phase [rad], x [m], v [m/s], f [N]) at dt
    [s] and angular frequency omega [rad/s]; ``segments``: where runs of consecutive samples start
    (no step is taken across a gap); ``amplitude``: X_f [m], for the relative deviation reported."""
    theta = np.asarray(phase, dtype=float)
    x, v, f = (np.asarray(a, dtype=float) for a in (x, v, f))
    n = theta.size
    nb = 2 * order + 1
    if not np.isfinite(np.column_stack([x, v, f])).all():
        return Estimate(reason="the recording holds non-finite samples")
    params = 4 * nb
    if n - 1 < 10 * params:
        return Estimate(reason=f"{n - 1} samples fitted, too few for {params} coefficients per state (order {order})")
    orbit = _orbit(theta, (x, v, f), ORBIT_HARMONICS)
    dx, dv, df = x - orbit[:, 0], v - orbit[:, 1], f - orbit[:, 2]
    rows = np.arange(INSTRUMENT_LAG, n - 1)
    if segments is not None:   # no step across a gap in the samples, nor an instrument
        seg = np.zeros(n, dtype=np.int64)
        for b in np.asarray(segments)[1:-1]:
            seg[int(b):] += 1
        rows = rows[(seg[rows + 1] == seg[rows]) & (seg[rows - INSTRUMENT_LAG] == seg[rows])]
    regressors = _regressors(theta, dx, dv, df, rows, order)
    targets = np.column_stack([dx[rows + 1], dv[rows + 1]])
    scale = np.linalg.norm(regressors, axis=0)
    scale[scale == 0] = 1.0
    # instrumental variables: the same regressors INSTRUMENT_LAG samples earlier, whose measurement
    # noise is independent of this step's (white noise): no errors-in-variables bias
    Z = _regressors(theta, dx, dv, df, rows - INSTRUMENT_LAG, order)
    Z[:, 3 * nb:] = regressors[:, 3 * nb:]   # the orbit's remainder is its own instrument
    Z /= scale
    coef = np.linalg.lstsq(Z.T @ (regressors / scale), Z.T @ targets, rcond=None)[0] / scale[:, None]
    resid = targets - regressors @ coef
    step = targets - np.column_stack([dx[rows], dv[rows]])
    rel = float(np.sqrt((resid[:, 0] ** 2).sum() / max((step[:, 0] ** 2).sum(), 1e-300)))
    deviation = float(np.sqrt(np.mean(dx[rows] ** 2)))
    noise = float(np.sqrt(np.mean(resid[:, 0] ** 2)))
    est = Estimate(residual=rel, deviation=deviation / amplitude if amplitude else math.nan)
    if rel > FIT_RESIDUAL_LIMIT or deviation < SNR_LIMIT * noise:
        est.reason = (f"the perturbation is too small for the noise (deviation rms {deviation:.3g} m, one-step "
                      f"residual {noise:.3g} m, {100 * rel:.0f} % of the deviations' steps)")
        return est
    B = _basis(theta[rows], order)
    est.simulation = _simulation_error(coef, B, regressors, rows, dx, dv, nb, int(round(2.0 * math.pi / (omega * dt))))
    if est.simulation > SIMULATION_LIMIT:
        est.reason = (f"the fitted one-mode model does not follow the response over a period (simulation error "
                      f"{100 * est.simulation:.0f} % of the deviation): more than one mode at the drive point, or "
                      "the perturbation too large for a linear model")
        est.several_modes = True
        return est
    # the free dynamics: Phi(theta) = [[a_xx, a_xv], [a_vx, a_vv]] over one period
    spp = 2.0 * math.pi / (omega * dt)
    whole = int(math.floor(spp))
    Bt = _basis(omega * dt * np.arange(whole + 1), order)
    est.multipliers = _period_multipliers(np.stack([Bt @ coef[0:nb], Bt @ coef[nb:2 * nb]], axis=2), spp)
    return est


def _period_multipliers(steps, spp: float) -> np.ndarray:
    """Eigenvalues of the product of the sample steps over one period of ``spp`` samples
    (``steps``: floor(spp) + 1 matrices, the last taken to the fractional power spp - floor(spp)
    by its eigenvalues, principal branch), largest modulus first."""
    whole = int(math.floor(spp))
    eye = np.eye(steps[0].shape[0])
    M = eye
    for k in range(whole):
        M = steps[k] @ M
    frac = spp - whole
    if frac > 1e-9:
        lam, vec = np.linalg.eig(steps[whole])
        if abs(np.linalg.det(vec)) > 1e-12:
            M = np.real_if_close((vec * lam.astype(complex) ** frac) @ np.linalg.inv(vec)) @ M
        else:   # defective: first order in (step - I), which is O(w dt)
            M = (eye + frac * (steps[whole] - eye)) @ M
    mult = np.linalg.eigvals(M)
    return mult[np.argsort(-np.abs(mult))].astype(complex)


def _simulation_error(coef, B, regressors, rows, dx, dv, nb, period):
    """The fitted model run freely over windows of one period, from the measured deviation at each
    window's start and driven by the measured force: rms error of x against the measured
    deviation's rms. A one-step fit can be good while the state is not (x, v) (a second mode at the
    drive point); over a period the error shows."""
    Axx, Axv = B @ coef[0:nb, 0], B @ coef[nb:2 * nb, 0]
    Avx, Avv = B @ coef[0:nb, 1], B @ coef[nb:2 * nb, 1]
    drive = regressors[:, 2 * nb:] @ coef[2 * nb:]          # (rows, 2): force and offset terms
    starts = np.arange(0, rows.size - period, period)
    starts = starts[rows[starts + period - 1] - rows[starts] == period - 1]   # windows across a gap left out
    if not starts.size:
        return math.inf
    x, v = dx[rows[starts]], dv[rows[starts]]
    err = ref = 0.0
    for k in range(period):   # every window at once
        i = starts + k
        x, v = Axx[i] * x + Axv[i] * v + drive[i, 0], Avx[i] * x + Avv[i] * v + drive[i, 1]
        meas = dx[rows[i] + 1]
        err += float(np.sum((x - meas) ** 2))
        ref += float(np.sum(meas ** 2))
    return math.sqrt(err / ref) if ref > 0 else math.inf


# ----------------------------------------------------------------------------- several modes

STRUCTURE_POINTS = 5        # the structure's receptance from this many of the smallest-amplitude points
STRUCTURE_POLES = 10        # vector fitting starts from this many pole pairs, log-spaced over the band
STRUCTURE_BAND = (0.05, 5.0)  # ... from this to this many times the excitation frequency
STRUCTURE_ITERATIONS = 8    # vector fitting's pole relocations
STRUCTURE_RESIDUAL_LIMIT = 0.3   # the point's fit misses more than this share of the deviation: declined


@dataclass
class Receptance:
    """The linear structure seen at the drive point, at the sample rate: x[n] = sum_j Re/Im parts of
    w_j[n] weighted by ``residues``, w_j[n+1] = p_j w_j[n] + u[n] (one complex pole p_j per pair,
    upper half plane), identified by :func:`receptance`; ``residual``: the fit's rms error relative
    to the deviations'."""

    poles: np.ndarray
    residues: np.ndarray      # (2 pairs,): the weights of Re w_j and Im w_j
    dt: float
    residual: float = math.nan

    def modes(self) -> list[tuple[float, float]]:
        """(natural frequency [Hz], damping ratio) of each pole pair."""
        s = np.log(self.poles.astype(complex)) / self.dt
        return [(float(abs(v) / (2.0 * math.pi)), float(-v.real / abs(v))) for v in s]

    def filter(self, y: np.ndarray) -> np.ndarray:
        """The structure's displacement response [m] to the force y [N] held over each sample, from rest."""
        out = np.zeros(y.size)
        for j, w in enumerate(_pole_responses(self.poles, y)):
            out += self.residues[2 * j] * w.real + self.residues[2 * j + 1] * w.imag
        return out


def _deviations(rec):
    """(dx, df, theta) of each run of consecutive samples of a recording: the orbit (a Fourier
    series of harmonic ORBIT_HARMONICS fitted to the whole recording) subtracted."""
    orbit = _orbit(rec.phase, (rec.x, rec.f), ORBIT_HARMONICS)
    dx, df = np.asarray(rec.x) - orbit[:, 0], np.asarray(rec.f) - orbit[:, 1]
    b = rec.segments
    return [(dx[i:j], df[i:j], np.asarray(rec.phase)[i:j]) for i, j in zip(b[:-1], b[1:]) if j - i > 1]


def _pole_responses(poles, y):
    """w_j[n] = p_j w_j[n-1] + y[n-1], w_j[0] = 0, for each pole (complex arrays)."""
    from scipy.signal import lfilter

    yc = np.asarray(y, dtype=complex)
    return [lfilter([0.0, 1.0], [1.0, -p], yc) for p in poles]


def _pole_state(poles):
    """(A, b) of the poles' real state [Re w_j, Im w_j]: s[n+1] = A s[n] + b u[n]."""
    A = np.zeros((2 * poles.size, 2 * poles.size))
    b = np.zeros(2 * poles.size)
    for j, p in enumerate(poles):
        A[2 * j:2 * j + 2, 2 * j:2 * j + 2] = [[p.real, -p.imag], [p.imag, p.real]]
        b[2 * j] = 1.0
    return A, b


def _split(ws):
    return [c for w in ws for c in (w.real, w.imag)]


def _nuisance(poles, theta):
    """Columns every run fits for itself: each pole's free response from the run's start (the
    state the run begins in) and a Fourier series in the phase (what of the orbit the whole
    recording's series left: it drifts as the LMS adapts)."""
    n = theta.size
    k = np.arange(n)
    cols = _split([p ** k for p in poles])
    cols += list(_basis(theta, ORBIT_HARMONICS).T)
    return cols


def _solve(M, y):
    scale = np.linalg.norm(M, axis=0)
    scale[scale == 0] = 1.0
    return np.linalg.lstsq(M / scale, y, rcond=None)[0] / scale


def receptance(recordings, omega: float) -> Receptance:
    """The drive point's receptance from recordings at small amplitude (where the structure is
    linear: u = f), by vector fitting in the time domain (Gustavsen's pole relocation, discrete
    form): x = sum_j r_j w_j(f) - sum_j c_j w_j(x) is linear in r and c; the zeros of
    1 + sum_j c_j w_j are the next poles (unstable ones reflected into the unit circle). The last
    poles' residues by least squares alone (an output-error fit: the measurement noise on x is not
    in the regressors)."""
    runs = [r for rec in recordings for r in _deviations(rec)]
    dt = recordings[0].dt
    lo, hi = STRUCTURE_BAND
    f0 = omega / (2.0 * math.pi)
    w = 2.0 * math.pi * np.geomspace(lo * f0, min(hi * f0, 0.4 / dt), STRUCTURE_POLES)
    poles = np.exp((-0.01 * w + 1j * w) * dt)
    y = np.concatenate([dx for dx, df, th in runs])
    for _ in range(STRUCTURE_ITERATIONS):
        npl = poles.size
        blocks, nuis = [], []
        for dx, df, th in runs:
            blocks.append(np.column_stack(_split(_pole_responses(poles, df)) +
                                          [-c for c in _split(_pole_responses(poles, dx))]))
            nuis.append(np.column_stack(_nuisance(poles, th)))
        coef = _solve(_stack(blocks, nuis), y)
        A, b = _pole_state(poles)
        z = np.linalg.eigvals(A - np.outer(b, coef[2 * npl:4 * npl]))
        z = np.where(np.abs(z) >= 1.0, 1.0 / np.conj(z), z)
        z = z[z.imag > 1e-12]
        if not z.size:
            break
        poles = np.array(sorted(z, key=np.angle))
    blocks = [np.column_stack(_split(_pole_responses(poles, df))) for dx, df, th in runs]
    nuis = [np.column_stack(_nuisance(poles, th)) for dx, df, th in runs]
    M = _stack(blocks, nuis)
    coef = _solve(M, y)
    residual = float(np.sqrt(np.mean((y - M @ coef) ** 2) / max(np.mean(y ** 2), 1e-300)))
    return Receptance(poles, coef[:2 * poles.size], dt, residual)


def _stack(shared, own):
    """Rows of every run: the shared columns side by side, each run's own columns in a block of their own."""
    n = sum(b.shape[0] for b in shared)
    ns = shared[0].shape[1]
    no = sum(o.shape[1] for o in own)
    M = np.zeros((n, ns + no))
    i = j = 0
    for b, o in zip(shared, own):
        M[i:i + b.shape[0], :ns] = b
        M[i:i + b.shape[0], ns + j:ns + j + o.shape[1]] = o
        i += b.shape[0]
        j += o.shape[1]
    return M


def _midpoints(theta, dx):
    """The phase half a sample on and the displacement averaged over each sample (the stiffness acts
    on x all through the sample, not on its value at the start: the held value would act like a
    half-sample delay, a negative damping of k dt / 2)."""
    d = np.diff(theta)
    d = np.where(d < -math.pi, d + 2.0 * math.pi, d)
    d = np.append(d, d[-1] if d.size else 0.0)
    xm = np.append(0.5 * (dx[:-1] + dx[1:]), dx[-1])
    return theta + 0.5 * d, xm


def estimate_structure(rec, structure: Receptance, order: int = DEFAULT_ORDER,
                       amplitude: Optional[float] = None) -> Estimate:
    """Multipliers of the open-loop orbit on a structure with several modes at the drive point:
    the linear structure (``structure``, the same at every point) with the nonlinearity's periodic
    stiffness k(theta) as feedback at the drive point, x = H[f - k(theta) x]. k's Fourier
    coefficients (order ``order``) by least squares at this point; the monodromy of the sampled
    model, the structure's state over one period with u = -k x, its eigenvalues the multipliers."""
    runs = _deviations(rec)
    nb = 2 * order + 1
    n = sum(r[0].size for r in runs)
    if n < 10 * (nb + 2 * structure.poles.size + 2 * ORBIT_HARMONICS + 1):
        return Estimate(reason=f"{n} samples, too few for the periodic stiffness and the structure's {structure.poles.size} modes")
    shared, own, ys, dev = [], [], [], []
    for dx, df, th in runs:
        tm, xm = _midpoints(th, dx)
        B = _basis(tm, order)
        shared.append(np.column_stack([-structure.filter(B[:, c] * xm) for c in range(nb)]))
        own.append(np.column_stack(_nuisance(structure.poles, th)))
        ys.append(dx - structure.filter(df))
        dev.append(dx)
    M = _stack(shared, own)
    y = np.concatenate(ys)
    coef = _solve(M, y)
    kappa = coef[:nb]
    dev = np.concatenate(dev)
    rel = float(np.sqrt(np.mean((y - M @ coef) ** 2) / max(np.mean(dev ** 2), 1e-300)))
    est = Estimate(residual=rel,
                   deviation=float(np.sqrt(np.mean(dev ** 2))) / amplitude if amplitude else math.nan)
    if rel > STRUCTURE_RESIDUAL_LIMIT:
        est.reason = (f"the structure's model with a periodic stiffness misses {100 * rel:.0f} % of the deviation "
                      "(a nonlinearity away from the drive point, or the perturbation too large for a linear model)")
        return est
    est.multipliers = _monodromy_structure(structure, kappa, rec.omega, rec.dt, order)
    return est


def _monodromy_structure(structure: Receptance, kappa, omega: float, dt: float, order: int) -> np.ndarray:
    """Eigenvalues of the sampled structure's state over one period with u = -k(theta) x, x
    averaged over each sample (the implicit step (I + k b c / 2) s[n+1] = (A - k b c / 2) s[n]),
    largest modulus first."""
    A, b = _pole_state(structure.poles)
    bc = np.outer(b, structure.residues)
    eye = np.eye(A.shape[0])
    spp = 2.0 * math.pi / (omega * dt)
    whole = int(math.floor(spp))
    k = _basis(omega * dt * (np.arange(whole + 1) + 0.5), order) @ kappa
    return _period_multipliers([np.linalg.solve(eye + 0.5 * ki * bc, A - 0.5 * ki * bc) for ki in k], spp)


# ----------------------------------------------------------------------------- bifurcations

def bifurcations(multipliers, labels, values) -> list[dict]:
    """Where the dominant multiplier leaves the unit circle between two estimated neighbours:
    through +1 (a fold: real, positive), through -1 (period doubling: real, negative) or as a
    complex pair (Neimark-Sacker). ``values``: the continuation parameter at each point (X_f of
    an S-curve, the frequency of a curve); each crossing reported at the point where the
    dominant |mu| comes closest to 1 of the two, and interpolated between them."""
    mult = np.asarray(multipliers)
    labels = np.asarray(labels)
    values = np.asarray(values, dtype=float)
    ok = np.nonzero(labels >= 0)[0]
    out = []
    for a, b in zip(ok[:-1], ok[1:]):
        if labels[a] == labels[b]:
            continue
        unstable = a if labels[a] == 0 else b
        row = mult[unstable]
        row = row[np.isfinite(row)]
        mu = row[np.argmax(np.abs(row))]
        if abs(mu.imag) > 1e-3 * abs(mu) and np.sum(np.abs(row) > 1.0) >= 2:
            kind = "neimark_sacker"
        else:
            kind = "fold" if mu.real > 0 else "period_doubling"
        ra = float(np.max(np.abs(mult[a][np.isfinite(mult[a])]))) - 1.0
        rb = float(np.max(np.abs(mult[b][np.isfinite(mult[b])]))) - 1.0
        t = ra / (ra - rb) if ra != rb else 0.5
        out.append({"type": kind, "point": int(a if abs(ra) <= abs(rb) else b), "between": [int(a), int(b)],
                    "value": float(values[a] + t * (values[b] - values[a]))})
    return out
