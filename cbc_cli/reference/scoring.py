"""An identified S-curve scored against the model: the force it needed and its third harmonic,
against harmonic balance at each identified X_f (``cbc compare``, ``cbc tune``'s verification)."""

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
