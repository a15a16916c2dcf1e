"""Defaults per strategy (issue: settings nobody has to find): a minimal phase-locked-loop config
works as written, and `cbc validate` says which defaults it chose and why."""

import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import parse_config
from cbc_cli.reference.harmonic_balance import Model, scurve, scurve_force
from cbc_cli.strategies import get_curve

# the minimal configs: the system, the strategy's own keys, one frequency; the beam with k3 2.5e11
SYSTEM = {"mass": 1.0, "natural_frequency": 78.3, "damping_ratio": 0.0035,
          "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 2.5e11}}]}
MINIMAL_PLL = {"system": SYSTEM, "experiment": {"frequencies": [77.0]},
               "strategy": {"type": "pll", "force_amplitude": 1.0, "phase_start": 10.0, "phase_stop": 170.0}}
MINIMAL_BACKBONE = {"system": SYSTEM, "experiment": {"frequencies": [78.3]},
                    "strategy": {"type": "backbone", "force_start": 0.05, "force_stop": 1.5}}


def test_minimal_pll_measures_the_frc_through_both_folds():
    cfg = parse_config(MINIMAL_PLL)
    curve = get_curve("pll").run(cfg)
    assert curve.status == "complete" and curve.points == 81, curve.message
    model = Model.from_config(cfg)
    hb = np.array([scurve_force(model, f, [x])[0] for f, x in zip(curve.frequency_hz, curve.response_amplitude)])
    err = np.abs(hb - 1.0)
    # the bars: 0.5 % median, 2 % max forcing error against harmonic balance (measured 0.35 / 0.59 %)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())
    assert (~curve.stable).sum() >= 10


def test_minimal_backbone_is_quick_and_at_phase_resonance():
    """Every point within 1 deg of phase resonance by the model's harmonic balance at the measured
    (frequency, X_f) -- the lag the structure's steady orbit has there, not the lag the run read
    (issue 36: 93.3 deg at the first point while the run read 89.7 deg: the lock held the lag while
    the frequency was still 0.016 Hz from the orbit's, the structure's phase relaxing at delta_s).
    Measured: the largest 0.92 deg (point 3), 25 periods a point."""
    cfg = parse_config(MINIMAL_BACKBONE)
    curve = get_curve("backbone").run(cfg)
    assert curve.status == "complete" and curve.points == 30, curve.message
    periods = np.diff(np.r_[0.0, curve.time]) * curve.frequency_hz
    assert periods.mean() <= 50.0          # the issue's bar (measured 25; ~350 with Table 3's LMS step)
    assert np.max(np.abs(curve.phase_lag_deg - 90.0)) <= 1.0
    model = Model.from_config(cfg)
    lag = np.array([scurve(model, f, [x]).phase_lag_deg[0] for f, x in zip(curve.frequency_hz, curve.response_amplitude)])
    assert np.max(np.abs(lag - 90.0)) <= 1.0, np.round(lag - 90.0, 2)


def test_the_lock_judges_the_steady_lag_from_the_lag_and_its_rate():
    """kernels.pll.steady_lag_error against the linear mode's relaxation written out: a lag
    phi(t) = phi_s - a exp(-delta_s t) has phi + phi' / delta_s = phi_s at every t, so the estimate
    is the steady lag whatever the buffer catches of the transient (to the slope's fit of an
    exponential over 5 periods: 1e-3 of a here)."""
    from cbc_cli.kernels.pll import steady_lag_error

    f, decay, b = 78.3, 1.72, 5
    t = np.arange(40) / f
    for phi_s, a in ((np.pi / 2, 0.05), (1.2, -0.03), (np.pi / 2, 0.0)):
        lag = phi_s - a * np.exp(-decay * t)
        x = np.zeros((t.size, 3))
        x[:, 1], x[:, 2] = np.cos(lag), -np.sin(lag)        # x = sin(theta - lag)
        force = np.zeros_like(x)
        force[:, 1] = 1.0                                   # f = sin(theta)
        for end in (b, 20, 40):
            err = steady_lag_error(x, force, np.full(t.size, f), end, b, np.pi / 2, decay)
            assert err == pytest.approx(abs(phi_s - np.pi / 2), abs=1e-3 * abs(a) + 1e-12)


def test_validate_names_the_defaults_it_chose(tmp_path):
    import yaml

    path = tmp_path / "pll.yaml"
    path.write_text(yaml.safe_dump(MINIMAL_PLL))
    out = CliRunner().invoke(app, ["validate", str(path)]).output
    chosen = [line for line in out.splitlines() if line.startswith("# default for pll: strategy.")]
    assert {line.split("strategy.")[1].split(" ")[0] for line in chosen} == {"lms_step", "interval_periods",
                                                                             "tol_convergence"}
    # mu from the start frequency: 2 / mu samples = 0.75 periods at 77 Hz and 10 kHz
    assert "lms_step = 0.0205" in out
    # an explicit setting is the user's: no default chosen for it
    explicit = {**MINIMAL_PLL, "strategy": {**MINIMAL_PLL["strategy"], "lms_step": 0.01}}
    assert "lms_step" not in parse_config(explicit).chosen_defaults
    assert parse_config(explicit).lms_step == 0.01


def _tune(tmp_path, data, *args):
    import json

    import yaml

    path = tmp_path / "in.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "tuned.yaml"
    res = CliRunner().invoke(app, ["tune", str(path), "--json", "-o", str(out), *args])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    return doc["pll"], out, res


def test_tune_predicts_the_periods_a_point_of_its_own_recommendation(tmp_path):
    """cbc tune on pll and backbone configs: the periods per point it predicts (rehearsing four
    stretches of three points on the model, the lock from rest of each not counted) against the
    run of the config it writes (its steps: every point but the first, the lock from rest).
    Measured: pll 38.7 predicted against 36.7 run, backbone 31.0 against 26.0; the issue's bar 25 %."""
    from cbc_cli.config import load_config

    for data in (MINIMAL_PLL, MINIMAL_BACKBONE):
        doc, out, _ = _tune(tmp_path, data)
        assert set(doc["recommended"]) == {"lms_step", "interval_periods", "buffer_periods", "tol_convergence",
                                           "phase_tolerance", "pll_kp", "pll_ki"}
        cfg = load_config(out)
        assert cfg.lms_step == doc["recommended"]["lms_step"] and cfg.strategy.pll_kp == doc["recommended"]["pll_kp"]
        curve = get_curve(cfg.strategy.type).run(cfg)
        assert curve.status == "complete", curve.message
        steps = np.diff(np.asarray(curve.time)) * curve.frequency_hz[1:]
        measured = float(np.mean(steps))
        assert abs(doc["predicted_periods_per_point"] / measured - 1.0) <= 0.25, (doc["predicted_periods_per_point"], measured)


def test_a_pll_setting_that_cannot_lock_is_warned_before_the_run(tmp_path):
    """The issue's case: a PLL with the CBC loop's LMS step 1e-3 stops at its second point; tune and
    validate say so before the run, naming the setting and the value that works."""
    import yaml

    slow = {**MINIMAL_PLL, "strategy": {**MINIMAL_PLL["strategy"], "lms_step": 1e-3}}
    doc, _, res = _tune(tmp_path, slow)
    assert doc["configured_periods_per_point"] is None
    assert "warning: strategy.lms_step = 0.001: the rehearsal on the model did not lock" in res.stderr
    assert "lms_step = 0.0205 would" in res.stderr
    path = tmp_path / "slow.yaml"
    path.write_text(yaml.safe_dump(slow))
    out = CliRunner().invoke(app, ["validate", str(path)]).output
    assert "# warning: strategy.lms_step = 0.001" in out
    # and the run goes as configured (and fails where the rehearsal said)
    curve = get_curve("pll").run(parse_config(slow))
    assert curve.status == "diverged" and "no lock within" in curve.message


def test_every_strategy_completes_from_a_minimal_config():
    """The system, the strategy's own keys and the frequencies a user would pick (near the beam's
    resonance and above it), nothing else: every S-curve strategy completes at 80 and 86 Hz and
    arclength CBC across 76-90 Hz at 1 N. Measured (forcing error against harmonic balance, median /
    max): offline 0.002 / 0.010 % at 80 Hz; stepped 0.56 / 2.7 %, uncorrected 0.023 / 0.31 %, swept
    1.0 / 10.6 % there (Table 3's settings; cbc tune designs better ones)."""
    from cbc_cli.compare import score_scurve
    from cbc_cli.strategies import get

    for strategy in ("offline", "stepped", "swept", "uncorrected"):
        for f in (80.0, 86.0):
            cfg = parse_config({"system": SYSTEM, "experiment": {"frequencies": [f]},
                                "strategy": {"type": strategy, "amplitude_start": 1e-5, "amplitude_stop": 5e-4}})
            s = get(strategy).run(cfg, f)
            assert s.status == "complete", (strategy, f, s.message)
            assert s.points == 50 or (strategy == "swept" and s.points > 900), (strategy, s.points)
            if strategy == "offline":
                err = score_scurve(Model.from_config(cfg), s)[0]
                assert np.median(err) < 1e-3 and err.max() < 5e-3
    cfg = parse_config({"system": SYSTEM, "experiment": {"frequencies": [76.0, 90.0]},
                        "strategy": {"type": "arclength", "force_amplitude": 1.0}})
    curve = get_curve("arclength").run(cfg)
    assert curve.status == "complete" and curve.points > 40, curve.message
