"""The model's S-curve for the design (``cbc tune``): harmonic balance along the amplitude range, the
reference amplitude each response needs, the unfolding bound of kd and the orbits the bounds are taken at."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..analysis.bisect import log_bisect
from .sampled import Orbit

SCURVE_POINTS = 200        # harmonic-balance points of each frequency's S-curve
ORBIT_POINTS = 6           # orbits along the S-curve at which the Floquet and LMS bounds are taken
MODEL_HARMONICS = 7        # at least; the config's H if larger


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
