"""The steady-state test's waits under sensor noise and drift (what sets a rig's test time)."""

import math

import numpy as np
import pytest
import yaml

from cbc_cli.analysis.steady_state import coefficient_std, noise_for_wait, pass_probability
from cbc_cli.config import ConfigError, load_config, parse_config
from cbc_cli.kernels import loop
from cbc_cli.reference.harmonic_balance import Model, scurve
from cbc_cli.strategies import get
from cbc_cli.rig import SimulatedRig

from .helpers import CONFIGS, linear_beam_config

F = 83.25
TOL = 2e-7


def rig_at_rest(noise=0.0, drift=0.0, drift_time=None, seed=3):
    """A rig whose plant stays at rest (zero reference, kp = 0, clean velocity): its measured
    displacement coefficients are those of the sensor errors alone."""
    data = yaml.safe_load(linear_beam_config(F, tol_convergence=TOL).to_yaml())
    data["experiment"]["measurement_noise"] = noise
    if drift:
        data["rig"] = {"displacement_drift": drift, "drift_time": drift_time}
    rig = SimulatedRig(parse_config(data), F)
    rig.seed(seed)
    rig.settings[loop.S_TOL] = 0.0  # run the whole budget
    return rig


def test_white_noise_coefficients_have_the_least_squares_covariance():
    sigma = 1.25e-6
    seg = rig_at_rest(noise=sigma).run(loop.MODE_UNCORRECTED, 20000)
    ratio = seg.x.std(axis=0) / coefficient_std(sigma, F, 1e4, 5)
    # 20000 independent periods: the sample std is within 1/sqrt(2 n) = 0.5 % (1 sigma) of the true
    assert np.all(np.abs(ratio - 1) < 0.025), ratio


@pytest.mark.parametrize("periods_per_point", [15.0, 30.0])
def test_mean_wait_per_point_is_geometric_in_the_chi_square_pass_probability(periods_per_point):
    # the noise that makes the closed form wait `periods_per_point`; the simulated S-curve
    # (linear beam, 1000 small steps so that neither transients nor sampling-phase effects
    # matter) must wait that long on average
    sigma = noise_for_wait(periods_per_point, TOL, F, 1e4, 5, 10, 5)
    p = pass_probability(sigma, TOL, F, 1e4, 5, 5)
    assert 10 / p == pytest.approx(periods_per_point, rel=1e-6)
    data = yaml.safe_load(linear_beam_config(F, amplitude_start=1e-5, amplitude_stop=1e-5 + 999 * 1e-7,
                                             amplitude_step=1e-7, tol_convergence=TOL).to_yaml())
    data["experiment"]["measurement_noise"] = sigma
    c = get("uncorrected").run(parse_config(data), F, seed=1)
    got = c.experiment_time_s * F / c.points
    # geometric number of evaluations: std of the mean over n points = 10 sqrt(1 - p) / p / sqrt(n)
    sd = 10 * math.sqrt(1 - p) / p / math.sqrt(c.points)
    print(f"sigma {sigma:.3e} m: {got:.2f} periods per point, closed form {periods_per_point}, sd {sd:.2f}")
    assert c.points == 1000
    assert abs(got - periods_per_point) < 4 * sd


def test_drift_is_stationary_with_its_std_and_second_order_correlation():
    sigma, tau = 2.8e-6, 0.1
    seg = rig_at_rest(drift=sigma, drift_time=tau).run(loop.MODE_UNCORRECTED, 50000)  # 600 s
    d = seg.x[:, 0]  # per-period mean of the drift: the plant is at rest
    # variance of the sample variance over L = 600 s of a process with integral scale
    # int rho^2 = 1.25 tau: 2 (2 * 1.25 tau) / L -> 1.4 % on the std; 4 sigma
    assert d.std() / sigma == pytest.approx(1.0, abs=0.06)
    lag = 8  # periods = 0.0961 s; rho(s) = (1 + s/tau) exp(-s/tau) for two lags in cascade
    s = lag / F / tau
    rho = np.corrcoef(d[:-lag], d[lag:])[0, 1]
    assert rho == pytest.approx((1 + s) * math.exp(-s), abs=0.03)
    # the harmonics see only its slope: over a period d ~ d0 + d' t, and t projects on sin(k w t)
    # as -T/(pi k); with var d' = sigma^2 / tau^2 the std of X_ks is sigma T / (pi k tau)
    # (first order in T/tau = 0.12: 8 %); the cosines see only the curvature
    period = 1 / F
    for k in range(1, 6):
        assert seg.x[:, 2 * k - 1].std() == pytest.approx(sigma * period / (math.pi * k * tau), rel=0.08), k
        assert seg.x[:, 2 * k].std() < 0.01 * sigma


def test_drift_starts_stationary_and_is_reproducible():
    first = [rig_at_rest(drift=1e-6, drift_time=0.1, seed=s).run(loop.MODE_UNCORRECTED, 1).x[0, 0]
             for s in range(400)]
    assert np.std(first) == pytest.approx(1e-6, rel=0.15)  # 400 draws: 3.5 % (1 sigma)
    a = rig_at_rest(drift=1e-6, drift_time=0.1, seed=7).run(loop.MODE_UNCORRECTED, 50).x
    b = rig_at_rest(drift=1e-6, drift_time=0.1, seed=7).run(loop.MODE_UNCORRECTED, 50).x
    assert np.array_equal(a, b)


def test_drift_lengthens_the_waits_but_leaves_the_identified_forces():
    # the paper's cubic beam at 83.25 Hz, 1e-5 to 6e-4 m, with and without a drift of 2.8 um, 0.1 s
    base = load_config(CONFIGS / "paper" / "cubic-stepped.yaml")
    base = base.model_copy(update={"experiment": base.experiment.model_copy(update={"frequencies": [F]})})
    ideal = base.model_copy(update={"rig": base.rig.model_copy(update={"displacement_drift": 0.0})})
    cfg = base.model_copy(update={"rig": base.rig.model_copy(update={"displacement_drift": 2.8e-6, "drift_time": 0.1})})
    with_drift = get("stepped").run(cfg, F, seed=2)
    without = get("stepped").run(ideal, F, seed=2)
    assert without.experiment_time_s * F / without.points == pytest.approx(10.0, abs=0.2)
    assert with_drift.experiment_time_s * F / with_drift.points > 20.0
    ref = scurve(Model.from_config(cfg), F, with_drift.response_amplitude, harmonics=9)
    err = np.abs(with_drift.force_amplitude / ref.force_amplitude - 1)
    ref0 = scurve(Model.from_config(cfg), F, without.response_amplitude, harmonics=9)
    err0 = np.abs(without.force_amplitude / ref0.force_amplitude - 1)
    print(f"force error median {np.median(err):.2e} (no drift {np.median(err0):.2e})")
    # the drift moves X_0, which no force depends on (kp = 0); the longer waits let the LMS
    # converge further, so the error is no larger than without it
    assert np.median(err) <= np.median(err0) * 1.2


def test_drift_needs_its_time_constant():
    data = yaml.safe_load(linear_beam_config(F).to_yaml())
    data["rig"] = {"displacement_drift": 1e-6}
    with pytest.raises(ConfigError, match="displacement_drift needs drift_time"):
        parse_config(data)


def test_drift_calibration_hits_the_rigs_wait():
    from cbc_cli.report import TARGET_PERIODS_PER_POINT, calibrate_drift

    (row,) = calibrate_drift(CONFIGS / "paper" / "cubic-stepped.yaml", drift_times=(0.1,))
    # Table 4: 18 s for ~50 points at 83.25 Hz = 30 periods per point. The bisection's end
    # value is re-measured on the same 8 seeds, rounded to 2 digits: the 2-digit rounding of
    # a steep wait curve moves it by up to ~10 %
    assert TARGET_PERIODS_PER_POINT == pytest.approx(29.97, abs=0.01)
    assert row["stepped"] == pytest.approx(TARGET_PERIODS_PER_POINT, rel=0.1)
    assert 1.0e-6 < row["drift"] < 1.0e-5


def test_validate_predicts_the_wait_that_noise_causes(tmp_path):
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    sigma = noise_for_wait(30.0, TOL, F, 1e4, 5, 10, 5)
    for noise, expect in ((sigma, "each point waits about 30 periods"), (5e-6, "its whole wait budget"), (1e-7, None)):
        data = yaml.safe_load(linear_beam_config(F, tol_convergence=TOL).to_yaml())
        data["experiment"]["measurement_noise"] = noise
        path = tmp_path / "noisy.yaml"
        path.write_text(yaml.safe_dump(data))
        out = CliRunner().invoke(app, ["validate", str(path)]).output
        if expect is None:  # 1e-7 m passes at the first chance: no warning
            assert "steady-state test passes with probability" not in out, out
        else:
            assert expect in out, out
