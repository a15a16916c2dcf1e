"""The model's folds in two parameters (issue 34, its reference): harmonic balance's fold points
and cusp (cbc_cli.reference.folds) against the one-harmonic Duffing's closed form, and the
multi-harmonic cusp against w_n (1 + sqrt(3) zeta)."""

import math

import numpy as np
import pytest

from cbc_cli.config import parse_config
from cbc_cli.reference import folds as F
from cbc_cli.reference.harmonic_balance import Model

# a held-out Duffing (not the beam the strategies were tuned on)
K3 = 1.2e11
CFG = parse_config({"system": {"mass": 1.7, "natural_frequency": 64.0, "damping_ratio": 0.006,
                               "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: K3}}]},
                    "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 6e-4,
                                 "amplitude_step": 1e-5},
                    "experiment": {"frequencies": [66.0]}})
MODEL = Model.from_config(CFG)
RANGE = (1e-5, 1e-3)


def test_one_harmonic_folds_and_cusp_against_the_closed_form():
    """With H = 1 harmonic balance is the closed form's model: the folds' X_f within 1e-7 and
    F_f within 1e-10 relative (the slope's central difference and Brent's tolerances), the cusp
    within 1e-8 relative."""
    m, c, k = MODEL.mass, MODEL.damping, MODEL.stiffness
    for f in (65.0, 66.0, 68.0):
        got, _ = F.folds_at(MODEL, f, RANGE, harmonics=1)
        want = F.duffing_one_harmonic(m, c, k, K3, f)
        assert [g[2] for g in got] == [w[2] for w in want] == [1, -1]
        for (x, force, _), (xw, fw, _) in zip(got, want):
            assert x == pytest.approx(xw, rel=1e-7) and force == pytest.approx(fw, rel=1e-10)
    assert F.folds_at(MODEL, 64.3, RANGE, harmonics=1)[0] == [] == F.duffing_one_harmonic(m, c, k, K3, 64.3)
    fc, xc, forcec = F.cusp(MODEL, (64.0, 66.0), RANGE, harmonics=1)
    assert fc == pytest.approx(F.duffing_cusp_hz(m, c, k), rel=1e-8)
    # at the cusp the two folds meet: the closed form's fold pair just above it is within 1 % of X_c
    pair = F.duffing_one_harmonic(m, c, k, K3, fc * (1 + 1e-6))
    assert all(abs(x / xc - 1) < 0.01 for x, _, _ in pair)


def test_the_cusp_by_harmonic_balance_against_the_duffings_closed_form():
    """15 harmonics move the cusp by the third harmonic only (4e-6 here); the closed form
    w_n (1 + sqrt(3) zeta) holds to O(zeta^2) (5e-5 here): the issue's own check."""
    fc, _, _ = F.cusp(MODEL, (64.0, 66.0), RANGE)
    assert fc == pytest.approx(64.0 * (1 + math.sqrt(3) * 0.006), rel=2e-4)
    assert fc == pytest.approx(F.duffing_cusp_hz(MODEL.mass, MODEL.damping, MODEL.stiffness), rel=2e-5)


def test_fold_curve_has_both_branches_and_the_cusp_between():
    curve = F.fold_curve(MODEL, np.linspace(64.0, 68.0, 9), RANGE, harmonics=1)
    assert 64.5 < curve.cusp_frequency_hz < 64.7
    upper, lower = curve.kind == 1, curve.kind == -1
    assert upper.sum() == lower.sum() == 7          # every frequency above the cusp (65 to 68 Hz): both folds
    assert np.all(curve.force_amplitude[upper] > curve.force_amplitude[lower])
    assert np.all(curve.frequency_hz > curve.cusp_frequency_hz)
