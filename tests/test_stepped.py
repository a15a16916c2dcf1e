"""Stepped CBC end to end against the harmonic-balance model (issue: simulated rig and stepped CBC)."""

import numpy as np
import pytest

from cbc_cli.reference.harmonic_balance import Model, scurve
from cbc_cli.strategies import REGISTRY, get

from .helpers import beam_config, shipped


def force_errors(config, s):
    """|F_f / F_model - 1| at each identified X_f; the model is harmonic balance with 15 harmonics."""
    ref = scurve(Model.from_config(config), s.frequency_hz, s.response_amplitude)
    return np.abs(s.force_amplitude / ref.force_amplitude - 1.0), ref


def unstable_points(config, s):
    """Identified points where the model's S-curve has dF/dX < 0: open-loop unstable (between folds)."""
    amps = s.response_amplitude
    eps = 1e-4 * amps
    model = Model.from_config(config)
    up = scurve(model, s.frequency_hz, amps + eps).force_amplitude
    down = scurve(model, s.frequency_hz, amps - eps).force_amplitude
    return np.nonzero(up < down)[0]


@pytest.fixture(scope="module")
def beam_runs():
    cfg = shipped("beam-cubic-stepped")
    return cfg, get("stepped").run(cfg, 83.25), get("uncorrected").run(cfg.with_strategy("uncorrected"), 83.25)


def test_beam_stepped_covers_the_scurve_through_the_unstable_branch(beam_runs):
    cfg, stepped, _ = beam_runs
    assert stepped.status == "complete"
    assert stepped.points >= 40
    assert stepped.reference_amplitude[0] == pytest.approx(1e-5)
    assert stepped.reference_amplitude[-1] == pytest.approx(5e-4, rel=0.03)
    assert np.all(np.diff(stepped.response_amplitude) > 0)  # S-curves are monotonic in X_f
    assert len(unstable_points(cfg, stepped)) >= 5


def test_beam_stepped_force_matches_model(beam_runs):
    # the bounds: 1 % median, 5 % max
    cfg, stepped, _ = beam_runs
    err, _ = force_errors(cfg, stepped)
    assert np.median(err) < 0.01
    assert np.max(err) < 0.05


def test_beam_stepped_cancels_invasiveness_tenfold(beam_runs):
    # paper Fig. 12: without cancellation max|F_nf| rises above 1 N, with it more than 10x lower
    _, stepped, uncorrected = beam_runs
    assert uncorrected.invasiveness.max() > 1.0
    assert stepped.invasiveness.max() * 10 <= uncorrected.invasiveness.max()


def test_uncorrected_controller_is_invasive_near_resonance(beam_runs):
    # invasiveness distorts the orbit: the uncorrected S-curve is off the model where F_nf is large
    cfg, stepped, uncorrected = beam_runs
    err_u, _ = force_errors(cfg, uncorrected)
    err_s, _ = force_errors(cfg, stepped)
    worst = np.argmax(uncorrected.invasiveness)
    assert err_u[worst] > 3 * np.interp(uncorrected.response_amplitude[worst], stepped.response_amplitude, err_s)


@pytest.fixture(scope="module")
def duffing_runs():
    cfg = shipped("duffing-nondimensional")
    f = cfg.experiment.frequency_list[0]
    return cfg, get("stepped").run(cfg, f), get("uncorrected").run(cfg.with_strategy("uncorrected"), f)


def test_duffing_kd2_unfolds_and_matches_model(duffing_runs):
    # eq. (1) with kd = 2 at omega = 4 (Fig. 4): a one-to-one X(X*) through the unstable part
    cfg, stepped, uncorrected = duffing_runs
    assert stepped.status == "complete" and stepped.points >= 40
    assert np.all(np.diff(stepped.response_amplitude) > 0)
    assert len(unstable_points(cfg, stepped)) >= 5
    assert stepped.response_amplitude.max() > 3.5  # past the paper's unstable orbit x = 3.5
    err, _ = force_errors(cfg, stepped)
    assert np.median(err) < 0.01 and np.max(err) < 0.05
    assert stepped.invasiveness.max() * 10 <= uncorrected.invasiveness.max()


def test_registry_holds_the_four_strategies():
    assert set(REGISTRY) == {"offline", "stepped", "swept", "uncorrected"}
    for name, cls in REGISTRY.items():
        assert cls.name == name


@pytest.mark.parametrize("kd", [-50.0, 2.5e4])
def test_unstable_loop_ends_scurve_as_diverged(kd):
    # negative damping, or a derivative gain whose sampled loop is unstable (kd dt / m > 2)
    cfg = beam_config("stepped")
    cfg = cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"kd": kd})})
    s = get("stepped").run(cfg, 83.25)
    assert s.status == "diverged"
    assert "t =" in s.message
    assert s.points < 50


def test_weights_extrapolation_is_exact_for_polynomials_and_off_by_default():
    """stepped's lms_extrapolation: Lagrange's polynomial through the last weights (two: the
    secant, exact for a straight line; three: exact for a parabola); and off (the default) the
    S-curve is the same to the bit as before the option existed (a config that says false)."""
    import numpy as np

    from cbc_cli.strategies import get
    from cbc_cli.strategies.stepped import extrapolated

    a = np.array([1.0, 2.0, 4.0])
    line = [np.array([3.0 * x + 1.0, -x]) for x in a[:2]]
    assert np.allclose(extrapolated(a[:2], line, 7.0), [22.0, -7.0], rtol=0, atol=1e-12)
    parabola = [np.array([x * x - 2.0 * x]) for x in a]
    assert np.allclose(extrapolated(a, parabola, 5.5), [5.5 ** 2 - 11.0], rtol=0, atol=1e-12)
    base = beam_config("stepped", amplitude_stop=1e-4)
    plain = get("stepped").run(base, 83.25)
    off = get("stepped").run(base.with_strategy("stepped", lms_extrapolation=False, first_point_periods=0), 83.25)
    assert np.array_equal(plain.force_harmonics, off.force_harmonics) and plain.experiment_time_s == off.experiment_time_s
    on = get("stepped").run(base.with_strategy("stepped", lms_extrapolation=True, first_point_periods=30), 83.25)
    assert on.status == "complete" and on.points == plain.points
    assert not np.array_equal(on.force_harmonics, plain.force_harmonics)