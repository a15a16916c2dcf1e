"""Harmonic bookkeeping on coefficient arrays (axis convention: cbc_cli.kernels.fourier).

A coefficient array has the harmonics on its last axis, ``[X0, X1s, X1c, ..., XHs, XHc]``.
"""

import numpy as np


def harmonic_count(coefficients) -> int:
    """H of an array whose last axis has length 2H+1."""
    return (np.shape(coefficients)[-1] - 1) // 2


def harmonic_amplitudes(coefficients):
    """Amplitudes of harmonics 0..H: |X0| and hypot(Xks, Xkc); shape (..., H+1)."""
    c = np.asarray(coefficients, dtype=float)
    out = np.empty(c.shape[:-1] + (harmonic_count(c) + 1,))
    out[..., 0] = np.abs(c[..., 0])
    out[..., 1:] = np.hypot(c[..., 1::2], c[..., 2::2])
    return out


def fundamental_amplitude(coefficients):
    """X_f = hypot(X1s, X1c) (paper eqs. 10-12)."""
    c = np.asarray(coefficients, dtype=float)
    return np.hypot(c[..., 1], c[..., 2])


def invasiveness(force_coefficients):
    """max|F_nf|: the largest amplitude among harmonics 0 and 2..H of the force [N] (Fig. 12)."""
    amps = harmonic_amplitudes(force_coefficients)
    if amps.shape[-1] <= 2:
        return amps[..., 0]
    return np.maximum(amps[..., 0], amps[..., 2:].max(axis=-1))


def force_components(response_coefficients, force_coefficients):
    """Fundamental force in phase and in quadrature with the response (docs: Response manifold and FRCs).

    F_p = (F1s X1s + F1c X1c) / X_f  (stiffness-like),  F_q = (F1c X1s - F1s X1c) / X_f
    (damping-like; positive when the force leads the response, as for a damped oscillator).
    """
    x = np.asarray(response_coefficients, dtype=float)
    f = np.asarray(force_coefficients, dtype=float)
    xf = np.hypot(x[..., 1], x[..., 2])
    fp = (f[..., 1] * x[..., 1] + f[..., 2] * x[..., 2]) / xf
    fq = (f[..., 2] * x[..., 1] - f[..., 1] * x[..., 2]) / xf
    return fp, fq


def phase_lag_deg(response_coefficients, force_coefficients):
    """Phase lag of the response behind the fundamental force [deg], in [0, 180] for a damped plant."""
    fp, fq = force_components(response_coefficients, force_coefficients)
    return np.degrees(np.arctan2(fq, fp))


def harmonic_amplitude(coefficients, k: int = 1):
    """|X_k| = hypot(Xks, Xkc) of harmonic k [m]."""
    c = np.asarray(coefficients, dtype=float)
    return np.hypot(c[..., 2 * k - 1], c[..., 2 * k])


def harmonic_phase_lag_deg(response_coefficients, force_coefficients, k: int = 1):
    """phi_k [deg]: the lag of the response's harmonic k behind k times the force's fundamental
    phase (docs: Secondary resonances). With x_k = A_k sin(k theta - psi_k), psi_k = atan2(-Xkc,
    Xks), and the force's psi_1 likewise, phi_k = psi_k - k psi_1, wrapped to (-180, 180]; for
    k = 1 it is :func:`phase_lag_deg`."""
    x = np.asarray(response_coefficients, dtype=float)
    f = np.asarray(force_coefficients, dtype=float)
    zx = x[..., 2 * k - 1] - 1j * x[..., 2 * k]
    zf = f[..., 1] - 1j * f[..., 2]
    return np.degrees(np.angle(zx * np.conj(zf) ** k))


def subharmonic_lag_deg(response_coefficients, force_coefficients, nu: int):
    """(phi_1, copy) of a 1:nu subharmonic orbit, coefficients in harmonics of the base frequency
    (the forcing's over nu, the force on harmonic nu): phi_full = psi_1 - psi_nu(force) / nu [deg]
    is the base component's lag behind the forcing phase over nu; shifting the orbit by one forcing
    period moves it by 360/nu, so phi_1 is phi_full wrapped into (-180/nu, 180/nu] and ``copy``
    (0 .. nu-1) says which of the nu shifted copies was measured."""
    x = np.asarray(response_coefficients, dtype=float)
    f = np.asarray(force_coefficients, dtype=float)
    full = np.degrees(np.angle(x[..., 1] - 1j * x[..., 2]) - np.angle(f[..., 2 * nu - 1] - 1j * f[..., 2 * nu]) / nu)
    full = np.remainder(full + 180.0, 360.0) - 180.0
    width = 360.0 / nu
    phi = width / 2.0 - np.remainder(width / 2.0 - full, width)
    return phi, np.remainder(np.round((full - phi) / width), nu).astype(int)
