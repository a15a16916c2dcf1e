"""Phase-locked-loop testing (issue 16): phase-controlled FRCs and backbones with the LMS as phase
detector, scored against the harmonic-balance model at the measured points.

Tolerances are the issue's: forcing by harmonic balance at the measured (f, X_f) within 0.5 %
median / 2 % max of the set force (a point is taken when the Fig. 10 test passes at 1e-7 m, and
an amplitude still relaxing at the mode's decay rate gives a residual of that order), the peak
within 2 %, the backbone's lag within 1 deg, its forcing within 1 % and its frequency within
0.5 % of `cbc reference --backbone`; other nonlinearities 2 %, the six-mode rig 5 %."""

import math

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import load_config, parse_config
from cbc_cli.reference.api import reference_frc
from cbc_cli.reference.harmonic_balance import Model, frc, scurve_force, turning_points
from cbc_cli.report import SYSTEMS
from cbc_cli.store import read_curves
from cbc_cli.strategies import get_curve
from cbc_cli.strategies.pll import pi_gains

from .helpers import CONFIGS, assert_frc_file, assert_layout, assert_plots, run_config, shared_checker_output, shipped

runner = CliRunner()


def model_forcing(config, curve):
    """F_HB(f, X_f): the model's forcing for each measured orbit [N]."""
    model = Model.from_config(config)
    return np.array([scurve_force(model, f, [x])[0] for f, x in zip(curve.frequency_hz, curve.response_amplitude)])


def periods_per_point(curve):
    return np.diff(np.r_[0.0, curve.time]) * curve.frequency_hz


def pll_config(base, force, phases=(10.0, 170.0), keep_rig=False, **strategy):
    """A pll config on ``base``'s system, started where the model's lag is the first phase."""
    d = base.resolved()
    freqs = base.experiment.frequency_list
    ref = reference_frc(base, force, (min(freqs), max(freqs)), stability=False)
    d["strategy"] = {"type": "pll", "force_amplitude": force, "phase_start": phases[0], "phase_stop": phases[1],
                     "lms_step": 0.02, "interval_periods": 2, "tol_convergence": 1e-7, **strategy}
    d["experiment"]["frequencies"] = [float(ref.frequency_hz[np.argmin(np.abs(ref.phase_lag_deg - phases[0]))])]
    for key in ("output",) if keep_rig else ("rig", "output"):
        d.pop(key, None)
    return parse_config(d)


@pytest.fixture(scope="module")
def frc_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pll") / "pll.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-pll.yaml"), "-o", str(out)])
    return res, out, read_curves(out)["frc/0"]


@pytest.fixture(scope="module")
def backbone_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bb")
    out, ref = tmp / "bb.h5", tmp / "ref.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-backbone.yaml"), "-o", str(out)])
    made = runner.invoke(app, ["reference", str(CONFIGS / "beam-cubic-backbone.yaml"), "-o", str(ref), "--backbone",
                               "--points", "80"])
    assert made.exit_code == 0, made.output
    return res, out, read_curves(out)["backbone"], ref


def test_beam_phase_controlled_frc(frc_run):
    res, out, curve = frc_run
    cfg = shipped("beam-cubic-pll")
    assert res.exit_code == 0, res.output
    assert curve.status == "complete" and curve.strategy == "pll" and curve.points == 81
    err = np.abs(model_forcing(cfg, curve) / 1.0 - 1.0)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())
    assert int(np.sum(~curve.stable)) >= 10
    ref = frc(Model.from_config(cfg), 1.0, (76.0, 90.0), stability=False)
    assert abs(curve.response_amplitude.max() / ref.response_amplitude.max() - 1.0) <= 0.02
    # the lags asked for, 10 to 170 deg by 2, each within the phase tolerance
    assert np.max(np.abs(curve.phase_lag_deg - np.arange(10.0, 170.1, 2.0))) <= 1.0
    # through both folds: the measured turns within 0.2 Hz of the model's
    model_folds = np.sort(ref.frequency_hz[turning_points(ref.frequency_hz)])
    assert np.max(np.abs(np.sort(curve.folds["frequency_hz"]) - model_folds)) <= 0.2


def test_beam_frc_labels_agree_with_floquet(frc_run):
    """Fold-crossing labels against the model's Floquet stability at the same lag; only points
    next to a fold may differ."""
    _, _, curve = frc_run
    ref = frc(Model.from_config(shipped("beam-cubic-pll")), 1.0, (76.0, 90.0), stability="sparse")  # Floquet, bisected
    near = np.array([np.argmin(np.abs(ref.phase_lag_deg - p)) for p in curve.phase_lag_deg])
    assert np.sum(curve.stable != ref.stable[near]) <= 2


def test_frc_file_layout_and_plot(frc_run, tmp_path):
    _, out, curve = frc_run
    assert_frc_file(out, "pll", curve)
    assert_plots(out, tmp_path / "pll.png")


def test_frc_file_passes_the_shared_checker(frc_run):
    """The layout's checker from outside the repository, where it is beside this clone."""
    _, out, _ = frc_run
    code, text = shared_checker_output(out)
    assert code == 0, text


def test_beam_backbone(backbone_run):
    res, out, curve, ref_path = backbone_run
    cfg = shipped("beam-cubic-backbone")
    assert res.exit_code == 0, res.output
    assert curve.status == "complete" and curve.points == 30
    assert np.allclose(curve.force_amplitude, np.arange(0.05, 1.5001, 0.05), rtol=2e-3)
    assert np.max(np.abs(curve.phase_lag_deg - 90.0)) <= 1.0
    err = np.abs(model_forcing(cfg, curve) / curve.force_amplitude - 1.0)
    assert err.max() <= 0.01, err.max()
    ref = read_curves(ref_path)["backbone"]
    f_ref = np.interp(curve.response_amplitude, ref.response_amplitude, ref.frequency_hz)
    assert np.max(np.abs(curve.frequency_hz / f_ref - 1.0)) <= 0.005
    # at most 50 periods per point (the published tracker's ~100), the first one's from rest included
    assert periods_per_point(curve).max() <= 50.0, periods_per_point(curve)
    assert_layout(out, ref_path)


def test_reference_backbone_against_the_duffing_closed_form(backbone_run):
    """With one harmonic, harmonic balance of m x'' + c x' + k x + k3 x^3 at 90 deg is the closed
    form w^2 = w_n^2 + 3 k3 X^2 / (4 m) exactly (to the solver's 1e-12); the 15 harmonics of
    `cbc reference --backbone` move it by the third harmonic only, below 0.5 % over the range."""
    from cbc_cli.reference.api import reference_backbone

    *_, ref_path = backbone_run
    cfg = shipped("beam-cubic-backbone")
    first = reference_backbone(cfg, cfg.amplitude_range, 40, harmonics=1)
    wn = 2 * math.pi * 78.3
    closed = np.sqrt(wn ** 2 + 0.75 * 3.0e11 * first.response_amplitude ** 2) / (2 * math.pi)
    assert np.max(np.abs(first.frequency_hz / closed - 1.0)) <= 1e-9
    ref = read_curves(ref_path)["backbone"]
    closed = np.sqrt(wn ** 2 + 0.75 * 3.0e11 * ref.response_amplitude ** 2) / (2 * math.pi)
    assert np.max(np.abs(ref.frequency_hz / closed - 1.0)) <= 0.005
    assert np.max(np.abs(ref.phase_lag_deg - 90.0)) <= 1e-6


def test_pi_gains_place_the_linearised_lock_at_a_triple_root():
    """The closed-form design: s^3 + (1 + d) s^2 + (d + kp/w) s + ki/w^2 with the gains has the
    triple root -(1 + d)/3 (w = mu / (2 dt), d = delta_s / w)."""
    delta, mu, dt = 1.72, 0.02, 1e-4
    kp, ki = pi_gains(delta, mu, dt)
    w = mu / (2 * dt)
    d = delta / w
    roots = np.roots([1.0, 1.0 + d, d + kp / w, ki / w ** 2])
    assert np.allclose(roots, -(1.0 + d) / 3.0, atol=1e-4)


@pytest.mark.parametrize("system,phases", [("hsh", (10.0, 170.0)), ("pwl", (10.0, 170.0)), ("qd", (10.0, 170.0)),
                                           ("friction", (25.0, 155.0))])
def test_other_nonlinearities(system, phases):
    """Eqs. 26-29 at each figure's main force. With Coulomb friction the lag is at least
    asin(4 F_c / (pi F)) = 18.5 deg at 2 N: the FRC is measured from 25 deg."""
    base = load_config(CONFIGS / "paper" / f"{system}-stepped.yaml")
    force = SYSTEMS[system][2][0]
    cfg = pll_config(base, force, phases)
    curve = get_curve("pll").run(cfg)
    assert curve.status == "complete", curve.message
    err = np.abs(model_forcing(cfg, curve) / force - 1.0)
    assert err.max() <= 0.02, (system, np.median(err), err.max())
    freqs = base.experiment.frequency_list
    ref = frc(Model.from_config(cfg), force, (min(freqs), max(freqs)), stability=False)
    assert abs(curve.response_amplitude.max() / ref.response_amplitude.max() - 1.0) <= 0.02


def test_six_mode_rig_with_vibrometer_noise():
    """The six-mode beam with vibrometer noise, a 16-bit ADC, a sample of delay and the amplifier."""
    base = load_config(CONFIGS / "beam-six-modes-rig.yaml")
    d = base.resolved()
    d["experiment"]["frequencies"] = [76.0, 90.0]
    cfg = pll_config(parse_config({**d, "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 5e-4}}),
                     1.0, keep_rig=True)
    curve = get_curve("pll").run(cfg, seed=cfg.experiment.seed)
    assert curve.status == "complete", curve.message
    err = np.abs(model_forcing(cfg, curve) - 1.0)
    assert err.max() <= 0.05, (np.median(err), err.max())
    ref = frc(Model.from_config(cfg), 1.0, (76.0, 90.0), stability=False)
    assert abs(curve.response_amplitude.max() / ref.response_amplitude.max() - 1.0) <= 0.05
    assert len(curve.folds["frequency_hz"]) == 2


@pytest.mark.parametrize("key,value,message", [
    ("phase_stop", 180.0, "strategy.phase_stop: 180 deg is outside (0, 180)"),
    ("phase_start", 0.0, "strategy.phase_start: 0 deg is outside (0, 180)"),
    ("phase_step", -2.0, "phase"),
])
def test_bad_phase_range_is_one_line(tmp_path, key, value, message):
    d = shipped("beam-cubic-pll").resolved()
    d["strategy"][key] = value
    res, out = run_config(tmp_path, d, "bad")
    assert res.exit_code != 0 and message in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1 and not out.exists()


def test_lost_lock_ends_as_diverged_with_the_points_kept(tmp_path):
    """A PI gain far above the design (x400) makes the lock oscillate and the frequency leave
    [f/2, 2f]: one line naming the point, status diverged, the points before it kept."""
    d = shipped("beam-cubic-pll").resolved()
    kp, ki = pi_gains(2 * math.pi * 78.3 * 0.0035, 0.02, 1e-4)
    d["strategy"].update(pll_kp=400 * kp)
    res, out = run_config(tmp_path, d, "lost")
    assert res.exit_code == 1, res.output
    assert "point 1 (10 deg): the lock was lost" in res.output and "Traceback" not in res.output
    curve = read_curves(out)["frc/0"]
    assert curve.status == "diverged"
    assert_layout(out)


def test_compare_row_pll_against_the_manifold_route(tmp_path):
    """`cbc compare` on the pll config: the same FRC by PLL and by the CBC manifold route, each
    scored against harmonic balance (experiment time, peak error, points on the unstable branch)."""
    out = tmp_path / "cmp.h5"
    res = runner.invoke(app, ["compare", str(CONFIGS / "beam-cubic-pll.yaml"), "--strategies", "pll,manifold",
                              "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert_layout(out)
    with h5py.File(out, "r") as h5:
        pll, man = dict(h5["compare/pll"].attrs), dict(h5["compare/manifold"].attrs)
    assert pll["force_error_median"] <= 0.005 and pll["force_error_max"] <= 0.02
    for row in (pll, man):
        assert abs(row["peak_error"]) <= 0.02 and row["fold_error_hz"] <= 0.2 and row["unstable_points"] >= 10
    assert pll["experiment_time_s"] < man["experiment_time_s"]
    table = out.with_suffix(".md").read_text()
    assert "| pll | complete |" in table and "| manifold | complete |" in table


def test_tune_gives_the_lock_design_and_writes_it(tmp_path):
    """cbc tune on a PLL config: no CBC controller to design, the closed-form PI gains (the same
    as the run uses) and the amplitude's time constant 1/delta_s = 2m/c in periods."""
    import json

    res = runner.invoke(app, ["tune", str(CONFIGS / "beam-cubic-pll.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)["pll"]
    delta = 0.0035 * 2 * math.pi * 78.3
    assert (d["kp"], d["ki"]) == pytest.approx(pi_gains(delta, 0.02, 1e-4), rel=1e-12)
    assert d["amplitude_time_constant_periods"] == pytest.approx(77.0 / delta, rel=1e-9)
    out = tmp_path / "tuned.yaml"
    assert runner.invoke(app, ["tune", str(CONFIGS / "beam-cubic-pll.yaml"), "-o", str(out)]).exit_code == 0
    # -o writes the recommendation: the defaults' LMS step (0.0205 here, the config has 0.02) and
    # the closed-form gains for it
    tuned = load_config(out)
    rec = d["recommended"]
    assert tuned.lms_step == rec["lms_step"] == pytest.approx(0.0205)
    kp, ki = pi_gains(delta, rec["lms_step"], 1e-4)
    assert tuned.strategy.pll_kp == pytest.approx(kp, rel=1e-3) and tuned.strategy.pll_ki == pytest.approx(ki, rel=1e-3)
    bad = runner.invoke(app, ["tune", str(CONFIGS / "beam-cubic-pll.yaml"), "--plot", str(tmp_path / "p.png")])
    assert bad.exit_code == 2 and "no CBC controller" in bad.output and not (tmp_path / "p.png").exists()
