"""An identified S-curve scored against the model: the force it needed and its third harmonic,
against harmonic balance at each identified X_f (``cbc compare``, ``cbc tune``'s verification);
an FRC's piece against the model's branch."""

from __future__ import annotations

import numpy as np

from .harmonic_balance import Model, scurve

REFERENCE_HARMONICS = 9  # converged to 1e-12 for the cubic (README table)


DENSE_POINTS = 300  # longer S-curves are scored against a spline through this many model points


def model_at(model: Model, frequency_hz: float, amplitudes):
    """(F_f, |X3|) of the model at the response amplitudes [m]: harmonic balance at each, or for
    long curves a cubic spline through DENSE_POINTS solutions (smooth in X_f; error ~ h^4)."""
    amplitudes = np.asarray(amplitudes, dtype=float)
    if amplitudes.size <= DENSE_POINTS:
        ref = scurve(model, frequency_hz, amplitudes, harmonics=REFERENCE_HARMONICS)
        return ref.force_amplitude, np.hypot(ref.response_harmonics[:, 5], ref.response_harmonics[:, 6])
    from scipy.interpolate import CubicSpline

    grid = np.linspace(amplitudes.min(), amplitudes.max(), DENSE_POINTS)
    ref = scurve(model, frequency_hz, grid, harmonics=REFERENCE_HARMONICS)
    x3 = np.hypot(ref.response_harmonics[:, 5], ref.response_harmonics[:, 6])
    return CubicSpline(grid, ref.force_amplitude)(amplitudes), CubicSpline(grid, x3)(amplitudes)


def score_scurve(model: Model, s):
    """(force errors, 3rd-harmonic errors) of one S-curve against the model at its X_f."""
    force, r3 = model_at(model, s.frequency_hz, s.response_amplitude)
    err = np.abs(s.force_amplitude / force - 1.0)
    x3 = np.hypot(s.response_harmonics[:, 5], s.response_harmonics[:, 6]) if s.response_harmonics.shape[1] > 6 else None
    if x3 is None:
        return err, np.zeros(0)
    sel = r3 > 0.01 * s.response_amplitude
    return err, np.abs(x3[sel] / r3[sel] - 1.0)


def branch_amplitude_errors(curve, piece: int, ref) -> np.ndarray:
    """|X_f / X_model - 1| at each point of ``curve``'s piece ``piece`` (``branch``,
    ``frequency_hz``, ``response_amplitude``) against the nearest point of the model's branch
    ``ref`` in frequency over 0.01 Hz and amplitude over 0.3 % of X_f: the side of an isola the
    point is on, not the other one a few per cent of X_f away."""
    sel = np.asarray(curve.branch) == piece
    out = []
    for f, x in zip(np.asarray(curve.frequency_hz)[sel], np.asarray(curve.response_amplitude)[sel]):
        k = int(np.argmin(np.hypot((ref.frequency_hz - f) / 0.01, (ref.response_amplitude - x) / (0.003 * x))))
        out.append(abs(x / ref.response_amplitude[k] - 1.0))
    return np.array(out)
