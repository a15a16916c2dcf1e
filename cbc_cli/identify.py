"""``cbc identify``: the structure's model from the measured points of a results file.

Every measured point holds the Fourier coefficients of the response x and of the force f
(harmonics 0..H; the fundamental only for imported CSV). For one mode,

    m x'' + c x' + k x + sum_j theta_j g_j(x, x') = f(t)

holds at every harmonic of every periodic orbit, whatever the controller did to reach it, and
is *linear in the parameters* (m, c, k, theta) once the basis g_j is projected onto the
harmonics of the measured motion: harmonic balance run backwards. Each point gives 2H+1
equations; they are scaled by the point's fundamental force F_f (the errors of measured
amplitudes, forces and phases are relative) and solved by least squares, with the covariance
sigma^2 (A^T A)^-1 for the standard errors (the derived natural frequency and damping ratio by
the delta method). The piecewise-linear spring's clearance enters nonlinearly: a bounded scalar
search over it, the stiffness by least squares inside.

- A simulated or target rig holds each force sample for one sample (zero-order hold): the force
  that acts is the recorded one delayed by half a sample (and scaled by sinc); without this
  correction the damping ratio of the paper's beam 6 % off resonance comes out ~40 % wrong.
- ``terms="auto"``: forward selection among the candidates (polynomial stiffness 2, 3, 5,
  quadratic damping, Coulomb friction, the dead-zone spring): a term is chosen when it divides
  the residual sum of squares by at least GAIN = 10 (the rms residual by 3.2), and dropped
  again when the others make it unnecessary. Information criteria (BIC) assume independent
  errors; a rig's errors are not (a point's slow drift, the steady-state tolerance), and on
  simulated campaigns BIC chose a spurious term in 10 of 12: the true terms divided the sum by
  >= 1,000 there, the best spurious one by <= 8.5.
- The mass needs points at more than one frequency (or harmonics above the fundamental): on one
  S-curve k - m w^2 is one number. At phase resonance (a backbone) the in-phase equations are
  homogeneous and fix only k/m; ``mass=`` then supplies it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .analysis.harmonics import fundamental_amplitude
from .errors import InputError

LINEAR = ("mass", "damping", "stiffness")
CANDIDATES = ("polynomial_stiffness:2", "polynomial_stiffness:3", "polynomial_stiffness:5",
              "quadratic_damping", "coulomb_friction", "piecewise_linear")
SMOOTH_SAMPLES = 256          # time samples per period: exact for polynomial terms of degree d when > (d+1) H
NONSMOOTH_SAMPLES = 2048      # sgn and the dead zone: projection error ~ 1/N of the term's force
ROW_HARMONICS = 1             # equations of harmonics 0..this (the motion's higher harmonics still enter the terms)
COMPLETION_SWEEPS = 3         # fundamental-only data: refits with the motion's harmonics completed from the model
COMPLETED_HARMONICS = 7       # ... up to this harmonic
MAX_TERMS = 4                 # auto: terms chosen at most
GAIN = 10.0                   # auto: a term is chosen when it divides the residual sum of squares by >= this
UNIDENTIFIED = 0.5            # a parameter whose standard error exceeds this fraction of it: warned
MIN_ACTING_POINTS = 5         # a term acting at fewer points than this (or this fraction of them) is warned
MIN_ACTING_FRACTION = 0.1
MASS_UNIDENTIFIED = 0.05      # the mass's: an error asking for --mass


class IdentifyError(InputError):
    """The data cannot give the model asked for (one line: which, and why)."""


# ----------------------------------------------------------------------------- the data

@dataclass
class Points:
    """Every measured point of a file: angular frequency, response and force coefficients (padded
    to the largest H), which rows are measured, and the group each came from."""

    omega: np.ndarray        # (n,) [rad/s]
    X: np.ndarray            # (n, 2H+1) [m]
    F: np.ndarray            # (n, 2H+1) [N], as acting on the structure (zero-order hold removed)
    rows: np.ndarray         # (n, 2H+1) bool: harmonics the group measured
    group: np.ndarray        # (n,) int: index into names
    names: list              # group names: "scurves/0", "frc/0", "backbone"
    kinds: list              # per group: "scurve", "frc", "backbone"

    @property
    def n(self) -> int:
        return int(self.omega.size)

    @property
    def harmonics(self) -> int:
        return (self.X.shape[1] - 1) // 2

    @property
    def response_amplitude(self) -> np.ndarray:
        return fundamental_amplitude(self.X)

    @property
    def force_amplitude(self) -> np.ndarray:
        return fundamental_amplitude(self.F)

    @property
    def frequency_hz(self) -> np.ndarray:
        return self.omega / (2.0 * math.pi)

    def subset(self, mask) -> "Points":
        return Points(self.omega[mask], self.X[mask], self.F[mask], self.rows[mask], self.group[mask],
                      self.names, self.kinds)


def _pad(a, nb):
    a = np.asarray(a, dtype=float)
    if a.ndim != 2:
        a = a.reshape(a.shape[0], -1)
    out = np.zeros((a.shape[0], nb))
    out[:, :min(nb, a.shape[1])] = a[:, :nb]
    return out


def gather(path, fundamental_only: bool = False) -> tuple[Points, object]:
    """The measured points of a results file and its parsed config (None for imported data).
    The force coefficients a rig records are already those of the force acting between samples
    (the zero-order hold corrected by the projection, kernels.fourier.zoh_correct)."""
    from .store import read_curves, read_results

    res = read_results(path, require_scurves=False)
    cfg = res.model_config()
    groups = []   # (name, kind, omega, X, F)
    for i, s in sorted(res.scurves.items()):
        if s.points == 0 or s.response_harmonics is None:
            continue
        keep = np.ones(s.points, dtype=bool)
        if s.converged is not None and s.strategy not in ("swept",):
            keep &= np.asarray(s.converged) != 0
        groups.append((f"scurves/{i}", "scurve", np.full(s.points, 2 * math.pi * s.frequency_hz)[keep],
                       s.response_harmonics[keep], s.force_harmonics[keep]))
    for name, c in read_curves(path).items():
        if c.points:
            groups.append((name, "backbone" if c.kind == "backbone" else "frc",
                           2 * math.pi * np.asarray(c.frequency_hz, dtype=float), c.response_harmonics, c.force_harmonics))
    groups = [g for g in groups if g[2].size]
    if not groups:
        raise IdentifyError(f"{path}: no measured points (no S-curve, /frc/<j> or /backbone curve with points)")
    nb = max(np.shape(g[3])[1] for g in groups)
    nb = 3 if fundamental_only else nb
    omegas, Xs, Fs, rows, gidx, names, kinds = [], [], [], [], [], [], []
    for j, (name, kind, w, X, F) in enumerate(groups):
        r = np.zeros((w.size, nb), dtype=bool)
        r[:, :min(nb, np.shape(X)[1])] = True
        omegas.append(w), Xs.append(_pad(X, nb)), Fs.append(_pad(F, nb)), rows.append(r)
        gidx.append(np.full(w.size, j)), names.append(name), kinds.append(kind)
    pts = Points(np.concatenate(omegas), np.vstack(Xs), np.vstack(Fs), np.vstack(rows), np.concatenate(gidx),
                 names, kinds)
    finite = np.isfinite(pts.X).all(axis=1) & np.isfinite(pts.F).all(axis=1) & (pts.response_amplitude > 0)
    pts = pts.subset(finite)
    if pts.n == 0:
        raise IdentifyError(f"{path}: no measured points with a finite, non-zero response")
    return pts, cfg


# ----------------------------------------------------------------------------- the basis

@dataclass(frozen=True)
class Candidate:
    """One nonlinear term of the registry, as regressors: ``type`` and, for the polynomial, its
    exponent; for the dead zone a fixed clearance [m] (None: identified)."""

    type: str
    arg: Optional[float] = None

    @property
    def smooth(self) -> bool:
        return self.type in ("polynomial_stiffness", "quadratic_damping")

    @property
    def keys(self) -> list[str]:
        if self.type == "polynomial_stiffness":
            return [f"polynomial_stiffness.{_exponent_text(self.arg)}"]
        if self.type == "quadratic_damping":
            return ["quadratic_damping.coefficient"]
        if self.type == "coulomb_friction":
            return ["coulomb_friction.force"]
        return ["piecewise_linear.stiffness"] + (["piecewise_linear.clearance"] if self.arg is None else [])

    @property
    def label(self) -> str:
        return self.type + (f":{_exponent_text(self.arg)}" if self.type == "polynomial_stiffness"
                            else f":{self.arg:g}" if self.arg is not None else "")

    def basis(self, x, v, clearance=None):
        """g(x, v), the term's force per unit coefficient, on time samples."""
        if self.type == "polynomial_stiffness":
            return np.sign(x) * np.abs(x) ** self.arg
        if self.type == "quadratic_damping":
            return np.abs(v) * v
        if self.type == "coulomb_friction":
            return np.sign(v)
        d = self.arg if clearance is None else clearance
        ax = np.abs(x)
        return np.where(ax > d, (ax - d) * np.sign(x), 0.0)


def _exponent_text(n) -> str:
    return str(int(n)) if float(n).is_integer() else f"{float(n):g}"


def parse_terms(specs) -> Optional[list[Candidate]]:
    """``--terms`` values: ["auto"] -> None (choose), ["linear"] -> [], else TYPE[:ARG] each."""
    from .nonlinearity import MAX_EXPONENT, REGISTRY

    specs = [s for spec in specs for s in str(spec).split(",") if s.strip()] or ["auto"]
    if [s.strip() for s in specs] == ["auto"]:
        return None
    if [s.strip() for s in specs] in (["linear"], ["none"]):
        return []
    out = []
    for raw in specs:
        spec = raw.strip()
        kind, sep, arg = spec.partition(":")
        if kind in ("auto", "linear", "none"):
            raise IdentifyError(f"--terms: {kind!r} cannot be combined with other terms")
        if kind not in REGISTRY:
            import difflib

            near = difflib.get_close_matches(kind, list(REGISTRY), n=1)
            hint = f" (did you mean {near[0]}?)" if near else f" (known: {', '.join(REGISTRY)}, auto, linear)"
            raise IdentifyError(f"--terms: unknown term type {kind!r}{hint}")
        value = None
        if sep:
            try:
                value = float(arg)
            except ValueError:
                raise IdentifyError(f"--terms: {spec!r}: {arg!r} is not a number") from None
            if not math.isfinite(value):
                raise IdentifyError(f"--terms: {spec!r}: the argument must be finite")
        if kind == "polynomial_stiffness":
            if value is None:
                raise IdentifyError("--terms: polynomial_stiffness needs its exponent, e.g. polynomial_stiffness:3")
            if not 1.0 < value <= MAX_EXPONENT:
                raise IdentifyError(f"--terms: {spec!r}: the exponent must be above 1 (1 is the linear "
                                    f"stiffness) and at most {MAX_EXPONENT:g}")
        elif kind == "piecewise_linear":
            if value is not None and not value >= 0.0:
                raise IdentifyError(f"--terms: {spec!r}: the clearance [m] must be >= 0")
        elif value is not None:
            raise IdentifyError(f"--terms: {kind} takes no argument, got {spec!r}")
        c = Candidate(kind, value)
        if c in out:
            raise IdentifyError(f"--terms: {spec!r} given twice")
        out.append(c)
    return out


class Regressors:
    """The equations of the points: weighted rows of the linear part and of each term, cached."""

    def __init__(self, pts: Points):
        self.pts = pts
        H = pts.harmonics
        nb = 2 * H + 1
        w = pts.omega[:, None]
        h = np.repeat(np.arange(H + 1), 2)[1:].astype(float)[None, :]      # 0, 1, 1, 2, 2, ...
        X = pts.X
        V = np.zeros_like(X)
        V[:, 1::2] = -(h[:, 1::2] * w) * X[:, 2::2]    # d/dt Xc cos = -h w Xc sin
        V[:, 2::2] = (h[:, 2::2] * w) * X[:, 1::2]     # d/dt Xs sin = h w Xs cos
        Acc = -(h * w) ** 2 * X
        rows = pts.rows.copy()
        rows[:, 2 * ROW_HARMONICS + 1:] = False
        scale = np.maximum(pts.force_amplitude, max(float(np.median(pts.force_amplitude)), 1e-300))
        self.weight = rows / scale[:, None]          # (n, nb): 0 for the equations not used
        self.mask = rows.ravel()
        self.linear = {"mass": Acc, "damping": V, "stiffness": X}
        self.b = pts.F
        self.nb = nb
        self._cache = {}
        self._grid = {}

    def _time(self, n_time):
        from .reference.harmonic_balance import time_grid

        if n_time not in self._grid:
            self._grid[n_time] = time_grid(self.pts.harmonics, n_time)
        return self._grid[n_time]

    def column(self, cand: Candidate, clearance=None) -> np.ndarray:
        """(n, nb) harmonics of the term's basis over each point's measured motion."""
        key = (cand, clearance)
        if key not in self._cache:
            n_time = SMOOTH_SAMPLES if cand.smooth else NONSMOOTH_SAMPLES
            n_time = max(n_time, 8 * self.pts.harmonics + 8)
            q, dq, proj = self._time(n_time)
            out = np.empty((self.pts.n, self.nb))
            step = max(1, 2_000_000 // n_time)
            for a in range(0, self.pts.n, step):
                Xc = self.pts.X[a:a + step]
                x = Xc @ q.T
                v = self.pts.omega[a:a + step, None] * (Xc @ dq.T)
                out[a:a + step] = cand.basis(x, v, clearance) @ proj
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = out
        return self._cache[key]

    def system(self, names, columns, mass=None):
        """(A, b) weighted and flattened to the measured rows; the mass moved to b when given."""
        cols = [self.linear[n] for n in names] + list(columns)
        A = np.stack([(c * self.weight).ravel()[self.mask] for c in cols], axis=1)
        b = self.b
        if mass is not None:
            b = b - mass * self.linear["mass"]
        return A, (b * self.weight).ravel()[self.mask]


@dataclass
class Fit:
    """One least-squares fit: the parameters by key, covariance, residual."""

    keys: list
    values: np.ndarray
    cov: np.ndarray
    rss: float
    rows: int
    terms: list            # the Candidates
    clearance: dict = field(default_factory=dict)   # Candidate -> clearance [m] of a dead zone
    rank_problem: Optional[str] = None

    @property
    def residual_rms(self) -> float:
        return math.sqrt(self.rss / self.rows)

    def value(self, key):
        return float(self.values[self.keys.index(key)])

    def std(self, key):
        return float(math.sqrt(max(self.cov[self.keys.index(key), self.keys.index(key)], 0.0)))


def _lstsq(A, b, keys):
    """Least squares with columns scaled to unit norm; the covariance; a rank problem named."""
    norms = np.linalg.norm(A, axis=0)
    zero = [keys[j] for j in range(len(keys)) if not norms[j] > 0]
    if zero:
        return None, None, None, f"{zero[0]}: never acts on the measured points (its regressor is zero)"
    As = A / norms
    U, s, Vt = np.linalg.svd(As, full_matrices=False)
    problem = None
    if s[-1] < 1e-10 * s[0]:
        worst = keys[int(np.argmax(np.abs(Vt[-1])))]
        problem = f"{worst}: the data cannot separate it from the other parameters"
        s = np.where(s < 1e-10 * s[0], np.inf, s)
    theta_s = Vt.T @ ((U.T @ b) / s)
    r = b - As @ theta_s
    rss = float(r @ r)
    dof = max(A.shape[0] - A.shape[1], 1)
    cov_s = (Vt.T / s**2) @ Vt * (rss / dof)
    theta = theta_s / norms
    cov = cov_s / np.outer(norms, norms)
    return theta, cov, rss, problem


def fit_terms(reg: Regressors, terms, mass=None, refine=True) -> Fit:
    """Least squares for the linear part and ``terms`` (a dead zone's clearance searched)."""
    lin = [n for n in LINEAR if not (n == "mass" and mass is not None)]
    free_dz = [t for t in terms if t.type == "piecewise_linear" and t.arg is None]
    if len(free_dz) > 1:
        raise IdentifyError("--terms: one piecewise_linear term at most")
    rows = int(reg.mask.sum())

    def solve(clearance):
        cols, keys = [], list(lin)
        for t in terms:
            cl = clearance if (t.type == "piecewise_linear" and t.arg is None) else None
            cols.append(reg.column(t, cl))
            keys.append(t.keys[0])
        A, b = reg.system(lin, cols, mass)
        theta, cov, rss, problem = _lstsq(A, b, keys)
        return keys, theta, cov, rss, problem, A

    if not free_dz:
        keys, theta, cov, rss, problem, _ = solve(None)
        if theta is None:
            raise IdentifyError(problem)
        return Fit(keys, theta, cov, rss, rows, list(terms), {}, problem)
    dz = free_dz[0]
    top = float(np.max(np.abs(reg.pts.X[:, 0]) + np.sum(np.abs(reg.pts.X[:, 1:]), axis=1)))
    grid = np.linspace(0.0, 0.97 * top, 25)[:-1]
    scores = []
    for g in grid:
        out = solve(float(g))
        scores.append(out[3] if out[1] is not None else np.inf)
    j = int(np.argmin(scores))
    best = float(grid[j])
    if refine:
        from scipy.optimize import minimize_scalar

        lo, hi = grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)]
        if hi > lo:
            def rss(d):
                out = solve(float(d))
                return out[3] if out[1] is not None else np.inf

            opt = minimize_scalar(rss, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6 * top})
            if opt.fun <= scores[j]:
                best = float(opt.x)
    keys, theta, cov, rss, problem, A = solve(best)
    if theta is None:
        raise IdentifyError(problem)
    # the clearance's standard error: Gauss-Newton, the model's derivative by a central difference
    h = max(1e-4 * top, 1e-12)
    lo, hi = max(best - h, 0.0), min(best + h, top)
    dcol = (solve(hi)[5] @ theta - solve(lo)[5] @ theta) / (hi - lo)
    J = np.column_stack([A, dcol])
    full_keys = keys + ["piecewise_linear.clearance"]
    cov_full = np.linalg.pinv(J.T @ J) * (rss / max(rows - len(full_keys), 1))
    return Fit(full_keys, np.r_[theta, best], cov_full, rss, rows, list(terms), {dz: best}, problem)


def choose_terms(reg: Regressors, mass=None, candidates=CANDIDATES) -> tuple[Fit, list]:
    """Forward selection by the residual: from the linear model, add the candidate that lowers
    the residual sum of squares most while it lowers it by at least GAIN times; then drop any
    term the others make unnecessary (leaving it out raises the sum by less than GAIN). Returns
    the fit and every fit tried, best first."""
    cands = [parse_terms([c])[0] for c in candidates]
    fits = {}

    def rss(subset):
        key = frozenset(subset)
        if key not in fits:
            if sum(t.type == "piecewise_linear" for t in subset) > 1:
                fits[key] = None
            else:
                try:
                    fit = fit_terms(reg, sorted(subset, key=cands.index), mass, refine=False)
                except IdentifyError:
                    fit = None
                fits[key] = fit if fit is not None and not fit.rank_problem else None
        f = fits[key]
        return f.rss if f is not None else math.inf

    chosen: list = []
    while len(chosen) < MAX_TERMS:
        options = [t for t in cands if t not in chosen]
        if not options:
            break
        best = min(options, key=lambda t: rss(chosen + [t]))
        if not rss(chosen) >= GAIN * rss(chosen + [best]):
            break
        chosen.append(best)
    changed = True
    while changed and chosen:
        changed = False
        for t in list(chosen):
            rest = [u for u in chosen if u != t]
            if not rss(rest) >= GAIN * rss(chosen):
                chosen = rest
                changed = True
                break
    final = fit_terms(reg, sorted(chosen, key=cands.index), mass)
    tried = sorted((f for f in fits.values() if f is not None), key=lambda f: f.rss)
    return final, tried


# ----------------------------------------------------------------------------- the result

@dataclass
class Identified:
    """What ``cbc identify`` reports: the system, its parameters with standard errors, warnings."""

    mass: float
    damping: float
    stiffness: float
    parameters: dict          # key -> {"value", "std"}
    terms: list               # term keys ("polynomial_stiffness.3", ...)
    nonlinearity: list        # the config's term list
    points: int
    residual_rms: float
    warnings: list
    mass_given: bool
    pts: Points
    tried: list = field(default_factory=list)   # auto: the term sets tried and their residuals, best first
    backbone: Optional[dict] = None
    model_error: Optional[dict] = None
    source: object = None            # the results file's path
    source_config: object = None     # its parsed config (None for imported data)

    @property
    def natural_frequency(self) -> float:
        return math.sqrt(self.stiffness / self.mass) / (2.0 * math.pi)

    @property
    def damping_ratio(self) -> float:
        return self.damping / (2.0 * math.sqrt(self.stiffness * self.mass))

    def system(self) -> dict:
        return {"mass": _round(self.mass), "natural_frequency": _round(self.natural_frequency),
                "damping_ratio": _round(self.damping_ratio), "nonlinearity": self.nonlinearity}

    def as_json(self) -> dict:
        out = {"system": self.system(), "parameters": self.parameters, "terms": self.terms,
               "points": self.points, "residual_rms": self.residual_rms, "mass_given": self.mass_given,
               "warnings": self.warnings}
        if self.tried:
            out["candidates"] = self.tried
        if self.backbone is not None:
            out["backbone"] = self.backbone
        if self.model_error is not None:
            out["model_force_error"] = self.model_error
        return out


def _round(v: float) -> float:
    return float(f"{v:.10g}")


def _derived(fit: Fit, mass_given):
    """(m, c, k) and the parameter table with the derived natural frequency and damping ratio."""
    m = mass_given if mass_given is not None else fit.value("mass")
    c, k = fit.value("damping"), fit.value("stiffness")
    idx = {key: j for j, key in enumerate(fit.keys)}
    names = ["mass", "damping", "stiffness"]
    cov = np.zeros((3, 3))
    for a, na in enumerate(names):
        for b, nb in enumerate(names):
            if na in idx and nb in idx:
                cov[a, b] = fit.cov[idx[na], idx[nb]]
    if not (m > 0 and k > 0):
        raise IdentifyError(f"the fit gives a non-physical linear part (mass {m:.4g} kg, stiffness {k:.4g} N/m): "
                            "the points do not look like one resonant mode"
                            + ("" if mass_given is not None else "; try --mass"))
    wn = math.sqrt(k / m)
    fn = wn / (2 * math.pi)
    zeta = c / (2.0 * math.sqrt(k * m))
    J = np.array([[-0.5 * fn / m, 0.0, 0.5 * fn / k],            # d fn / d(m, c, k)
                  [-0.5 * zeta / m, zeta / c if c else 1.0 / (2 * math.sqrt(k * m)), -0.5 * zeta / k]])
    dcov = J @ cov @ J.T
    params = {"mass": {"value": m, "std": float(math.sqrt(max(cov[0, 0], 0.0)))},
              "natural_frequency": {"value": fn, "std": float(math.sqrt(max(dcov[0, 0], 0.0)))},
              "damping_ratio": {"value": zeta, "std": float(math.sqrt(max(dcov[1, 1], 0.0)))}}
    return m, c, k, params


def _nonlinearity(fit: Fit) -> list:
    poly = {}
    out = []
    for t in fit.terms:
        if t.type == "polynomial_stiffness":
            n = int(t.arg) if float(t.arg).is_integer() else float(t.arg)
            poly[n] = _round(fit.value(t.keys[0]))
        elif t.type == "quadratic_damping":
            out.append({"type": "quadratic_damping", "coefficient": _round(fit.value(t.keys[0]))})
        elif t.type == "coulomb_friction":
            out.append({"type": "coulomb_friction", "force": _round(max(fit.value(t.keys[0]), 0.0))})
        else:
            cl = t.arg if t.arg is not None else fit.clearance[t]
            out.append({"type": "piecewise_linear", "stiffness": _round(fit.value(t.keys[0])),
                        "clearance": _round(max(cl, 0.0))})
    if poly:
        out.insert(0, {"type": "polynomial_stiffness", "coefficients": dict(sorted(poly.items()))})
    return out


def identify(path, terms=("auto",), mass: Optional[float] = None, fundamental_only: bool = False,
             model_error: bool = True) -> Identified:
    """Fit the model to the measured points of the results file ``path``."""
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise IdentifyError(f"--mass: {mass:g} kg must be positive")
    chosen = parse_terms(terms)
    pts, cfg = gather(path, fundamental_only)
    warnings = []
    freqs = np.unique(np.round(pts.frequency_hz, 9))
    if mass is None and freqs.size == 1:
        raise IdentifyError(f"mass: every point is at {freqs[0]:g} Hz, where the mass and the stiffness act as one "
                            "(k - m w^2); give --mass M [kg] or add S-curves at another frequency")
    if pts.n < 3:
        raise IdentifyError(f"{path}: {pts.n} measured point(s); the linear part alone needs at least 3")
    measured_h = np.array([int(pts.rows[pts.group == g][0].sum() // 2) for g in range(len(pts.names))])
    tried = []
    for sweep in range(COMPLETION_SWEEPS + 1):
        reg = Regressors(pts)
        if chosen is None:
            fit, fits = choose_terms(reg, mass)
            tried = [{"terms": [t.label for t in f.terms], "residual_rms": f.residual_rms} for f in fits[:8]]
        else:
            fit = fit_terms(reg, fit.terms if sweep else chosen, mass)
        if fit.rank_problem or not (measured_h < 2).any() or not fit.terms or sweep == COMPLETION_SWEEPS:
            break
        try:
            pts = complete_harmonics(pts, measured_h, fit, mass)
        except (InputError, np.linalg.LinAlgError, ValueError):
            warnings.append("the points' higher harmonics could not be completed from the model: the terms are "
                            "fitted to their fundamental motion alone")
            break
    if fit.rank_problem:
        key = fit.rank_problem.split(":")[0]
        if key == "mass":
            raise IdentifyError("mass: the data cannot separate the mass from the stiffness (points at phase "
                                "resonance or at one frequency); give --mass M [kg]")
        raise IdentifyError(fit.rank_problem)
    m, c, k, params = _derived(fit, mass)
    if mass is None and params["mass"]["std"] > MASS_UNIDENTIFIED * m:
        raise IdentifyError(f"mass: the data cannot separate the mass from the stiffness (standard error "
                            f"{100 * params['mass']['std'] / m:.0f} % of {m:.4g} kg: points at phase resonance or "
                            "too close in frequency); give --mass M [kg]")
    for t in fit.terms:
        for key in t.keys:
            params[key] = {"value": fit.value(key), "std": fit.std(key)}
    for key, p in params.items():
        if key == "mass" and mass is not None:
            continue
        if p["std"] > UNIDENTIFIED * abs(p["value"]):
            warnings.append(f"{key}: the data hardly identifies it (standard error {100 * p['std'] / max(abs(p['value']), 1e-300):.0f} % "
                            f"of {p['value']:.4g})")
    if c < 0:
        warnings.append(f"damping_ratio: negative ({params['damping_ratio']['value']:.3g}): the points do not "
                        "constrain the damping (no point near resonance?)")
    for t in fit.terms:   # a term acting on a handful of points is fitted to those alone
        col = reg.column(t, fit.clearance.get(t))
        size = np.hypot(col[:, 1], col[:, 2])
        acting = int((size > 1e-3 * size.max()).sum())
        if acting < max(MIN_ACTING_POINTS, MIN_ACTING_FRACTION * pts.n):
            where = (f" (amplitudes above its clearance {t.arg if t.arg is not None else fit.clearance[t]:.4g} m)"
                     if t.type == "piecewise_linear" else "")
            warnings.append(f"{t.keys[0]}: the term acts at {acting} of {pts.n} points only{where}: "
                            "the data hardly sees it")
    if mass is not None:
        warnings.append(f"mass: given ({mass:g} kg), not identified")
    ident = Identified(m, c, k, params, [key for t in fit.terms for key in t.keys], _nonlinearity(fit), pts.n,
                       fit.residual_rms, warnings, mass is not None, pts, tried, source=path, source_config=cfg)
    ident.backbone = _backbone_properties(pts, m)
    if model_error:
        ident.model_error = _model_error(ident, cfg)
    return ident


def complete_harmonics(pts: Points, measured_h, fit: Fit, mass=None, harmonics: int = COMPLETED_HARMONICS) -> Points:
    """The points of the groups that measured the fundamental only (imported CSV), completed with
    the harmonics the fitted model's orbit has for that fundamental under a monoharmonic force
    (harmonic balance in S-curve mode, rotated to the point's phase); the other points padded.
    A cubic's X3 changes the fundamental force by ~3/4 k3 X1^2 X3: leaving it out biased k3 and k5
    of a beam with both by 2-5 % on 0.1 %-noise data."""
    from .reference.harmonic_balance import HarmonicBalance, Model

    m = mass if mass is not None else fit.value("mass")
    model = Model(m, fit.value("damping"), fit.value("stiffness"), tuple(_terms_of(_nonlinearity(fit))))
    nb = max(pts.X.shape[1], 2 * harmonics + 1)
    hb = HarmonicBalance(model, (nb - 1) // 2)
    X = _pad(pts.X, nb)
    F = _pad(pts.F, nb)
    rows = np.zeros((pts.n, nb), dtype=bool)
    rows[:, :pts.rows.shape[1]] = pts.rows
    for g in np.nonzero(np.asarray(measured_h) < 2)[0]:
        idx = np.nonzero(pts.group == g)[0]
        guess = None
        for i in idx[np.argsort(pts.response_amplitude[idx])]:
            A = float(math.hypot(X[i, 1], X[i, 2]))
            phi = math.atan2(X[i, 2], X[i, 1])   # x1 = A sin(wt + phi)
            Z = hb.solve_point(A, float(pts.omega[i]), guess)
            guess = Z
            for h in range(0, (nb - 1) // 2 + 1):
                if h == 0:
                    X[i, 0] = Z[0]
                    continue
                cz, sz = math.cos(h * phi), math.sin(h * phi)
                s_, c_ = Z[2 * h - 1], Z[2 * h]
                X[i, 2 * h - 1] = s_ * cz - c_ * sz   # sin(h(wt+phi)) = sin cos(h phi) + cos sin(h phi)
                X[i, 2 * h] = c_ * cz + s_ * sz
    return Points(pts.omega, X, F, rows, pts.group, pts.names, pts.kinds)


def _backbone_properties(pts: Points, mass: float) -> Optional[dict]:
    """Phase resonance's nonlinear-mode view: at each backbone point the natural frequency is the
    frequency measured, the damping ratio D = F_q / (2 m w^2 X_f) (the quadrature force balances
    the dissipation over a period)."""
    from .analysis.harmonics import force_components

    j = [g for g, kind in enumerate(pts.kinds) if kind == "backbone"]
    if not j:
        return None
    sel = pts.group == j[0]
    w = pts.omega[sel]
    X = pts.response_amplitude[sel]
    _, fq = force_components(pts.X[sel], pts.F[sel])
    order = np.argsort(X)
    return {"response_amplitude": X[order].tolist(), "natural_frequency": (w[order] / (2 * math.pi)).tolist(),
            "damping_ratio": (fq[order] / (2.0 * mass * w[order] ** 2 * X[order])).tolist()}


def identified_config(ident: Identified):
    """The identified config, validated: the results file's own config with ``system:`` replaced
    (a new one around the data when the file has none: stepped CBC over the measured amplitudes at
    the measured frequencies). cbc reference, tune and run accept it."""
    from pathlib import Path

    from .config import parse_config, safe_load

    system = ident.system()
    cfg = ident.source_config
    if cfg is not None:
        data = safe_load(cfg.to_yaml())
        data["system"] = system
        data.pop("target", None)
        data.pop("output", None)
        data["name"] = f"{cfg.name or 'identified'}-identified"
        return parse_config(data)
    pts = ident.pts
    X = pts.response_amplitude
    freqs = sorted({float(f"{f:.6g}") for f in pts.frequency_hz})
    lo, hi = float(np.min(X)), float(np.max(X))
    step = (hi - lo) / 49 if hi > lo else lo
    return parse_config({"name": f"{Path(ident.source).stem}-identified", "system": system,
                         "strategy": {"type": "stepped", "amplitude_start": _round(lo), "amplitude_stop": _round(hi),
                                      "amplitude_step": _round(step)},
                         "experiment": {"frequencies": freqs[:50]}})


def _model_error(ident: Identified, cfg) -> Optional[dict]:
    """The identified model's harmonic-balance force at the measured S-curve points against the
    force measured there: median and largest relative error (S-curves only)."""
    from .reference.harmonic_balance import HarmonicBalanceError, Model, scurve_force

    pts = ident.pts
    model = Model(ident.mass, ident.damping, ident.stiffness, tuple(_terms_of(ident.nonlinearity)))
    errs = []
    for g, kind in enumerate(pts.kinds):
        if kind != "scurve":
            continue
        sel = np.nonzero(pts.group == g)[0]
        if sel.size > 40:
            sel = sel[np.linspace(0, sel.size - 1, 40).round().astype(int)]
        X = pts.response_amplitude[sel]
        try:
            F = scurve_force(model, pts.frequency_hz[sel[0]], X, harmonics=min(max(pts.harmonics, 3), 9))
        except (HarmonicBalanceError, np.linalg.LinAlgError, FloatingPointError):
            continue
        Fm = pts.force_amplitude[sel]
        errs.append(np.abs(F - Fm) / np.maximum(Fm, 1e-300))
    if not errs:
        return None
    e = np.concatenate(errs)
    return {"median": float(np.median(e)), "max": float(np.max(e)), "points": int(e.size)}


def _terms_of(nonlinearity: list):
    from pydantic import TypeAdapter

    from .nonlinearity import AnyTerm

    adapter = TypeAdapter(AnyTerm)
    return [adapter.validate_python(t, strict=False) for t in nonlinearity]
