"""Harmonic-balance reference: closed forms, convergence in H, time simulation, folds and stability."""

import math

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.kernels.fourier import fourier_fit
from cbc_cli.kernels.openloop import integrate_forced
from cbc_cli.nonlinearity import CoulombFriction, PiecewiseLinear, PolynomialStiffness, QuadraticDamping, pack
from cbc_cli.reference.harmonic_balance import HarmonicBalance, Model, frc, scurve, scurve_force

from .helpers import assert_layout, CONFIGS

M = 1.0
K = M * (2 * math.pi * 78.3) ** 2
C = 2 * 0.0035 * math.sqrt(K * M)
CUBIC = PolynomialStiffness(type="polynomial_stiffness", coefficients={3: 3e11})
LINEAR = Model(M, C, K)
BEAM = Model(M, C, K, (CUBIC,))


def first_order_force(amplitude, omega, k3=3e11):
    """Single-harmonic balance of the Duffing: F^2 = ((k - m w^2 + 3/4 k3 A^2) A)^2 + (c w A)^2."""
    return amplitude * np.hypot(K - M * omega**2 + 0.75 * k3 * amplitude**2, C * omega)


def test_linear_scurve_exact():
    amps = np.linspace(1e-6, 1e-3, 7)
    for f in (60.0, 78.3, 95.0):
        w = 2 * math.pi * f
        exact = amps * abs(complex(K - M * w**2, C * w))
        assert np.allclose(scurve_force(LINEAR, f, amps), exact, rtol=1e-10, atol=0)


def test_linear_frc_exact():
    curve = frc(LINEAR, 1.0, (70.0, 86.0), stability=False)
    w = 2 * math.pi * curve.frequency_hz
    exact = 1.0 / np.abs(K - M * w**2 + 1j * C * w)
    assert np.allclose(curve.response_amplitude, exact, rtol=1e-10, atol=0)
    assert curve.frequency_hz.min() == pytest.approx(70.0) and curve.frequency_hz.max() > 85.5


def test_duffing_small_amplitude_matches_first_order():
    # the harmonics a cubic generates scale as (k3 A^2 / k): at A = 3e-5 m that is 1e-3, so the
    # first-order formula is right to ~1e-6 relative; at 5e-4 m visibly less so (~1e-3)
    w = 2 * math.pi * 83.25
    small = np.array([1e-5, 3e-5])
    assert np.allclose(scurve_force(BEAM, 83.25, small), first_order_force(small, w), rtol=1e-5)
    big = scurve_force(BEAM, 83.25, [5e-4])[0]
    assert abs(big / first_order_force(5e-4, w) - 1) > 1e-4


def test_duffing_frc_peak_first_order_at_small_force():
    # first order: the peak lies on the backbone w^2 = wn^2 + 3/4 k3 A^2 / m with A = F/(c w)
    F = 0.05
    curve = frc(BEAM, F, (76.0, 82.0), stability=False)
    a = F / (C * math.sqrt(K / M))
    for _ in range(50):
        w = math.sqrt(K / M + 0.75 * 3e11 * a * a / M)
        a = F / (C * w)
    peak = curve.response_amplitude.max()
    assert peak == pytest.approx(a, rel=1e-3)
    assert curve.frequency_hz[np.argmax(curve.response_amplitude)] == pytest.approx(w / (2 * math.pi), abs=0.01)


def convergence_table(model, frequency, amplitude, harmonics=(1, 3, 5, 7, 9, 11, 15, 21)):
    return {h: scurve_force(model, frequency, [amplitude], harmonics=h)[0] for h in harmonics}


def test_harmonic_convergence_duffing():
    # README table: F_f at X_f = 5e-4 m, 83.25 Hz; the error against H = 21 falls geometrically
    table = convergence_table(BEAM, 83.25, 5e-4)
    ref = table[21]
    errors = [abs(table[h] / ref - 1) for h in (1, 3, 5, 7, 9)]
    assert all(b < a for a, b in zip(errors, errors[1:]))
    assert errors[0] > 1e-5 and errors[-1] < 1e-10
    assert abs(table[15] / ref - 1) < 1e-12


def long_simulation_amplitude(model, curve, j, periods=600, steps=400, perturb=0.01):
    """X_f after a long open-loop RK4 simulation from the HB orbit's state perturbed by 1 %."""
    X = curve.response_harmonics[j]
    w = 2 * math.pi * curve.frequency_hz[j]
    k = np.arange(1, (X.size - 1) // 2 + 1)
    x0 = (X[0] + X[2::2].sum()) * (1 + perturb)
    v0 = w * (k * X[1::2]).sum() * (1 + perturb)
    poly, rows = pack(model.terms)
    T = 2 * math.pi / w
    force = np.ascontiguousarray(curve.force_harmonics[j])
    x, v = integrate_forced(x0, v0, 0.0, periods * T, periods * steps, force, w, model.mass,
                            model.damping, model.stiffness, poly, rows)
    # one more period sampled, Fourier-fitted
    samples = np.empty(steps)
    t = periods * T
    for i in range(steps):
        samples[i] = x
        x, v = integrate_forced(x, v, t, T / steps, 1, force, w, model.mass, model.damping, model.stiffness, poly, rows)
        t += T / steps
    coef = fourier_fit(samples, 0.0, 2 * math.pi / steps, 5)
    return math.hypot(coef[1], coef[2])


@pytest.fixture(scope="module")
def beam_frc():
    return frc(BEAM, 1.0, (76.0, 91.0), harmonics=11)


def test_frc_passes_both_folds_and_flags_middle_branch(beam_frc):
    f = beam_frc.frequency_hz
    df = np.diff(f)
    turns = np.nonzero(np.sign(df[1:]) != np.sign(df[:-1]))[0] + 1
    assert len(turns) == 2
    upper_fold, lower_fold = f[turns[0]], f[turns[1]]
    assert upper_fold == pytest.approx(87.86, abs=0.02) and lower_fold == pytest.approx(80.11, abs=0.02)
    s = beam_frc.stable
    # outer branches stable, middle (between the folds, frequency decreasing) unstable,
    # except the fold points themselves
    assert s[: turns[0] - 1].all() and s[turns[1] + 2:].all()
    assert not s[turns[0] + 2: turns[1] - 1].any()
    assert f[0] == pytest.approx(76.0) and f[-1] > 90.9


def test_stable_orbits_agree_with_long_time_simulation(beam_frc):
    # stable points on the upper and lower branches, within 0.1 % in amplitude; the
    # simulation starts 1 % off the orbit and runs 600 periods (~12 decay times)
    f = beam_frc.frequency_hz
    amp = beam_frc.response_amplitude
    upper = np.nonzero(beam_frc.stable & (f > 85.0) & (amp > 4e-4))[0]
    lower = np.nonzero(beam_frc.stable & (f > 83.0) & (f < 86.0) & (amp < 1e-4))[0]
    for j in (upper[len(upper) // 2], lower[len(lower) // 2], 5):
        got = long_simulation_amplitude(BEAM, beam_frc, j)
        assert got == pytest.approx(amp[j], rel=1e-3)


@pytest.mark.parametrize("term", [
    PiecewiseLinear(type="piecewise_linear", stiffness=3e4, clearance=3e-4),
    QuadraticDamping(type="quadratic_damping", coefficient=20.0),
    CoulombFriction(type="coulomb_friction", force=0.5),
])
def test_nonsmooth_and_damping_terms_against_time_simulation(term):
    # the stable FRC point at 76 Hz, far below resonance, against a long simulation: 0.1 %
    model = Model(M, C, K, (CUBIC, term))
    curve = frc(model, 2.0, (76.0, 76.5), harmonics=11)
    got = long_simulation_amplitude(model, curve, 0, periods=800, steps=800)
    assert got == pytest.approx(curve.response_amplitude[0], rel=1e-3)


def test_friction_coefficients_exact():
    # the crossing-based coefficients of sgn(x') against a fine AFT, whose error is O(1/N),
    # and their Jacobian against central differences
    hb = HarmonicBalance(Model(1.0, 1.0, 1.0, (CoulombFriction(type="coulomb_friction", force=1.0),)), 5)
    X = np.array([0.01, 1.0, 0.2, 0.1, -0.05, 0.3, 0.02, 0.0, 0.0, 0.01, 0.0])
    exact, jac = hb.sign_coefficients(X)
    errs = []
    for n in (4000, 16000, 64000):
        fine = HarmonicBalance(Model(1.0, 1.0, 1.0), 5, n_time=n)
        _, v = fine.motion(X, 1.0)
        errs.append(np.max(np.abs(fine.project @ np.sign(v) - exact)))
    assert errs[2] < errs[0] / 8  # O(1/N) convergence towards the exact values
    fd = np.zeros_like(jac)
    for j in range(X.size):
        e = np.zeros_like(X)
        e[j] = 1e-7
        fd[:, j] = (hb.sign_coefficients(X + e)[0] - hb.sign_coefficients(X - e)[0]) / 2e-7
    assert np.allclose(jac, fd, atol=1e-6 * np.max(np.abs(jac)))


def test_cbc_reference_writes_results_layout(tmp_path):
    out = tmp_path / "ref.h5"
    res = CliRunner().invoke(app, ["reference", str(CONFIGS / "beam-cubic-stepped.yaml"), "-o", str(out),
                                   "--harmonics", "7", "--points", "30", "--force", "1.0"])
    assert res.exit_code == 0, res.output
    assert_layout(out)
    with h5py.File(out) as f:
        g = f["scurves/0"]
        assert g.attrs["strategy"] == "harmonic_balance"
        assert g["response_amplitude"].shape == (30,)
        fr = f["frc/0"]
        assert fr.attrs["force_amplitude"] == 1.0
        assert fr["stable"].dtype == bool and (~fr["stable"][()]).sum() > 10
    # the S-curve is the model's: F_f against the in-test first-order formula at small X_f
    ref = scurve(BEAM, 83.25, [2e-5], harmonics=7)
    assert ref.force_amplitude[0] == pytest.approx(first_order_force(2e-5, 2 * math.pi * 83.25), rel=1e-5)
