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
    point is on, not the other one a few per cent of X_f away. The branch is taken as the polyline
    through its points (the nearest point may lie between two of them): near a fold the model's
    points are tens of um apart along X_f, and the nearest one alone would count that spacing as
    error (3.8 % at a lower fold where the polyline is within 0.3 %)."""
    sel = np.asarray(curve.branch) == piece
    rf = np.asarray(ref.frequency_hz, dtype=float)
    rx = np.asarray(ref.response_amplitude, dtype=float)
    out = []
    for f, x in zip(np.asarray(curve.frequency_hz)[sel], np.asarray(curve.response_amplitude)[sel]):
        p = np.column_stack([(rf - f) / 0.01, (rx - x) / (0.003 * x)])   # the point at the origin
        if len(p) == 1:
            out.append(abs(x / rx[0] - 1.0))
            continue
        a0, d = p[:-1], np.diff(p, axis=0)
        t = np.clip(-(a0 * d).sum(axis=1) / np.maximum((d ** 2).sum(axis=1), 1e-300), 0.0, 1.0)
        k = int(np.argmin(np.hypot(*(a0 + t[:, None] * d).T)))
        out.append(abs(x / (rx[k] + t[k] * (rx[k + 1] - rx[k])) - 1.0))
    return np.array(out)


SECONDARY_HARMONICS = 15   # secondary resonances are scored at 15 harmonics of the base frequency


def superharmonic_frc_errors(config, curve):
    """A lock on harmonic k's FRC (strategy.harmonic) against the model's at the curve's force:
    (|X_k| relative errors at each measured frequency, the measured and the model's frequency
    where phi_k = 90 deg [Hz]). The model's FRC is traced finely across the measured span and must
    be single-valued in frequency there (it is below the superharmonic's own fold)."""
    from ..analysis.harmonics import harmonic_amplitude, harmonic_phase_lag_deg
    from .harmonic_balance import frc

    k = curve.harmonic
    ref = frc(Model.from_config(config), curve.set_force,
              (curve.frequency_hz.min() - 0.05, curve.frequency_hz.max() + 0.05),
              harmonics=SECONDARY_HARMONICS, stability=False, max_step=0.01)
    if not np.all(np.diff(ref.frequency_hz) > 0):
        raise ValueError("the model's FRC folds across the measured span: not scored at the same frequency")
    want = np.interp(curve.frequency_hz, ref.frequency_hz, harmonic_amplitude(ref.response_harmonics, k))
    lag_ref = harmonic_phase_lag_deg(ref.response_harmonics, ref.force_harmonics, k)
    return (np.abs(curve.harmonic_amplitude / want - 1.0),
            float(np.interp(90.0, curve.harmonic_phase_lag_deg, curve.frequency_hz)),
            float(np.interp(90.0, lag_ref, ref.frequency_hz)))


def superharmonic_backbone_errors(config, curve):
    """A superharmonic backbone against the model's at each measured force: (|X_k| relative errors,
    frequency relative errors)."""
    from ..analysis.harmonics import harmonic_amplitude
    from .api import reference_harmonic_backbone

    ref = reference_harmonic_backbone(config, curve.force_amplitude, harmonics=SECONDARY_HARMONICS)
    return (np.abs(curve.harmonic_amplitude / harmonic_amplitude(ref.response_harmonics, curve.harmonic) - 1.0),
            np.abs(curve.frequency_hz / ref.frequency_hz - 1.0))


def subharmonic_errors(config, curve, span_hz):
    """A measured 1:nu subharmonic branch against the model's stable side at the same forcing
    frequencies: (the base component's relative errors, the model's branch). ``span_hz`` [Hz]: the
    forcing span the model's branch is traced over (from the run's start frequency)."""
    from .harmonic_balance import subharmonic_branch

    s = config.strategy
    ref = subharmonic_branch(Model.from_config(config), s.force_amplitude, span_hz, s.subharmonic,
                             config.experiment.frequency_list[0], harmonics=SECONDARY_HARMONICS, max_step=0.1,
                             stability="sparse")
    f, a = ref.frequency_hz[ref.stable], ref.response_amplitude[ref.stable]
    order = np.argsort(f)
    return np.abs(curve.harmonic_amplitude / np.interp(curve.frequency_hz, f[order], a[order]) - 1.0), ref
