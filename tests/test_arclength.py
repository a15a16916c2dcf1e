"""Arclength CBC (issue 17): the FRC at constant force measured directly through both folds,
scored against the harmonic-balance model at the measured points.

Tolerances: the forcing by harmonic balance at each measured (f, X_f) is the model's own verdict
on the point; the corrector accepts |F_f / F0 - 1| <= 0.4 %, so 0.5 % median / 2 % max leaves
room for the rig's residual transients only. Folds within 0.2 Hz and the peak within 2 % are the
issue's figures; the fold's sensitivity to the forcing (0.21 f dF/F on the beam) makes 0.4 %
of force worth 0.07 Hz."""


import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import load_config, parse_config
from cbc_cli.reference.harmonic_balance import Model, frc, scurve_force, turning_points
from cbc_cli.report import SYSTEMS
from cbc_cli.store import read_curves
from cbc_cli.strategies import get_curve

from .helpers import CONFIGS, assert_frc_file, assert_layout, assert_plots, run_config, shared_checker_output, shipped

runner = CliRunner()


def forcing_errors(config, curve):
    """|F_HB(f, X_f) / F0 - 1| at every measured point: the model's forcing for the measured orbit."""
    model = Model.from_config(config)
    hb = np.array([scurve_force(model, f, [x])[0] for f, x in zip(curve.frequency_hz, curve.response_amplitude)])
    return np.abs(hb / curve.set_force - 1.0)


def model_frc(config, span=None):
    span = span or sorted(config.experiment.frequency_list)
    return frc(Model.from_config(config), config.strategy.force_amplitude, span, stability=False)


def arclength_config(base, force, span, **strategy):
    d = base.resolved()
    d["strategy"] = {"type": "arclength", "force_amplitude": force, "lms_step": 5e-3, "interval_periods": 5,
                     **strategy}
    d["experiment"]["frequencies"] = list(span)
    for key in ("rig", "output"):   # the ideal rig: no drift (the six-mode test adds the hardware)
        d.pop(key, None)
    return parse_config(d)


@pytest.fixture(scope="module")
def beam_run(tmp_path_factory):
    """`cbc run` of the shipped beam config, read back from the file."""
    tmp = tmp_path_factory.mktemp("arc")
    out = tmp / "arc.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-arclength.yaml"), "-o", str(out)])
    return res, out, read_curves(out)["frc/0"]


def test_beam_frc_through_both_folds(beam_run):
    res, out, curve = beam_run
    cfg = shipped("beam-cubic-arclength")
    assert res.exit_code == 0, res.output
    assert curve.status == "complete" and curve.strategy == "arclength"
    err = forcing_errors(cfg, curve)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())
    assert int(np.sum(~curve.stable)) >= 10
    ref = model_frc(cfg)
    assert abs(curve.response_amplitude.max() / ref.response_amplitude.max() - 1.0) <= 0.02
    model_folds = np.sort(ref.frequency_hz[turning_points(ref.frequency_hz)])
    measured = np.sort(curve.folds["frequency_hz"])
    assert model_folds.size == 2 and measured.size == 2, measured
    assert np.max(np.abs(measured - model_folds)) <= 0.2, (measured, model_folds)
    # the budget of rig time for this FRC (the 16-S-curve manifold route takes 70-115 s)
    assert curve.experiment_time_s <= 60.0
    # the frequency passes f_end and every point is a later time than the one before
    assert curve.frequency_hz[-1] >= 90.0 and np.all(np.diff(curve.time) > 0)


def test_beam_labels_agree_with_floquet(beam_run):
    """The fold-crossing labels against the model's Floquet stability at the same phase lag (the
    phase is single-valued along a single mode's FRC); only a point at a fold itself may differ."""
    _, _, curve = beam_run
    cfg = shipped("beam-cubic-arclength")
    ref = frc(Model.from_config(cfg), 1.0, (76.0, 90.0), stability="sparse")  # Floquet on every 8th point, bisected at changes
    near = np.array([np.argmin(np.abs(ref.phase_lag_deg - p)) for p in curve.phase_lag_deg])
    differ = np.nonzero(curve.stable != ref.stable[near])[0]
    folds = curve.folds["frequency_hz"]
    for i in differ:
        assert min(abs(curve.frequency_hz[i] - f) for f in folds) <= 0.1, (i, curve.frequency_hz[i])
    assert differ.size <= 2


def test_beam_results_layout_and_plot(beam_run, tmp_path):
    res, out, curve = beam_run
    assert_frc_file(out, "arclength", curve)
    with h5py.File(out, "r") as f:
        g = f["frc/0"]
        for name in ("frequency_hz", "response_amplitude", "stable", "time"):
            assert g[name].shape == (curve.points,)
        assert g["response_harmonics"].shape == (curve.points, 11)
        assert "scurves" not in f or len(f["scurves"]) == 0
    assert_plots(out, tmp_path / "arc.png", "--no-reference")


def test_beam_results_pass_the_shared_checker(beam_run):
    _, out, _ = beam_run
    code, text = shared_checker_output(out)
    assert code == 0, text


@pytest.mark.parametrize("system", ["hsh", "pwl", "qd", "friction"])
def test_other_nonlinearities_at_the_papers_force(system):
    """Eqs. 26-29 at the main forcing level of each paper figure, across the paper's span."""
    base = load_config(CONFIGS / "paper" / f"{system}-stepped.yaml")
    force = SYSTEMS[system][2][0]
    freqs = base.experiment.frequency_list
    cfg = arclength_config(base, force, (min(freqs), max(freqs)))
    curve = get_curve("arclength").run(cfg)
    assert curve.status == "complete", curve.message
    err = forcing_errors(cfg, curve)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (system, np.median(err), err.max())
    ref = model_frc(cfg)
    assert abs(curve.response_amplitude.max() / ref.response_amplitude.max() - 1.0) <= 0.02
    model_folds = np.sort(ref.frequency_hz[turning_points(ref.frequency_hz)])
    measured = np.sort(curve.folds["frequency_hz"])
    assert measured.size == model_folds.size
    if model_folds.size:
        assert np.max(np.abs(measured - model_folds)) <= 0.2, (system, measured, model_folds)


def test_six_mode_rig_with_vibrometer_noise():
    """The six-mode beam with vibrometer noise, a 16-bit ADC, a sample of delay and the amplifier:
    within 5 % of the model (forcing and peak) and both folds found. The LMS step is the paper's
    1e-3: on this rig mode 4 (170.9 Hz) sits near the second harmonic, and cbc tune bounds mu at
    0.0015 at 88 Hz (the 5e-3 of the single mode diverges there)."""
    d = load_config(CONFIGS / "beam-six-modes-rig.yaml").resolved()
    d["strategy"] = {"type": "arclength", "force_amplitude": 1.0, "lms_step": 1e-3, "interval_periods": 5}
    d["experiment"]["frequencies"] = [76.0, 90.0]
    cfg = parse_config(d)
    curve = get_curve("arclength").run(cfg, seed=cfg.experiment.seed)
    assert curve.status == "complete", curve.message
    err = forcing_errors(cfg, curve)
    assert np.median(err) <= 0.05 and err.max() <= 0.05, (np.median(err), err.max())
    ref = model_frc(cfg)
    assert abs(curve.response_amplitude.max() / ref.response_amplitude.max() - 1.0) <= 0.05
    assert len(curve.folds["frequency_hz"]) == 2


def test_offline_harmonic_cancellation():
    cfg = arclength_config(shipped("beam-cubic-arclength"), 1.0, (76.0, 90.0), harmonic_cancellation="offline")
    curve = get_curve("arclength").run(cfg)
    assert curve.status == "complete", curve.message
    err = forcing_errors(cfg, curve)
    assert np.median(err) <= 0.005 and err.max() <= 0.02
    assert len(curve.folds["frequency_hz"]) == 2


def test_point_budget_ends_as_diverged_with_the_points_kept():
    cfg = arclength_config(shipped("beam-cubic-arclength"), 1.0, (76.0, 90.0), max_points=12)
    curve = get_curve("arclength").run(cfg)
    assert curve.status == "diverged" and "point budget of 12" in curve.message
    assert curve.points == 12


def test_failed_corrections_are_retried_at_half_the_step_and_the_floor_ends_the_run():
    """One corrector evaluation only: every point that needs a second fails, is retried at half
    the step (said in the message), and the floor at 0.2 ends the run with its points."""
    cfg = arclength_config(shipped("beam-cubic-arclength"), 1.0, (76.0, 90.0), corrector_iterations=1,
                           arclength_step_min=0.2)
    curve = get_curve("arclength").run(cfg)
    assert curve.status == "diverged"
    assert "fell below arclength_step_min 0.2" in curve.message and "retried at half the step" in curve.message
    assert curve.points >= 2
    np.testing.assert_array_less(forcing_errors(cfg, curve), 0.02)


def test_span_the_curve_leaves(tmp_path):
    """Down from 87 Hz: the lower branch turns back at the lower fold (80.1 Hz) and climbs the
    unstable branch past 87 Hz again: the run stops there, says so, and keeps its points."""
    cfg = arclength_config(shipped("beam-cubic-arclength"), 1.0, (87.0, 76.0))
    res, out = run_config(tmp_path, cfg.resolved(), "left")
    assert res.exit_code == 1, res.output
    assert "left the span [76, 87] Hz" in res.output and "Traceback" not in res.output
    curve = read_curves(out)["frc/0"]
    assert curve.status == "diverged" and curve.points > 10
    assert_layout(out)
    assert abs(curve.folds["frequency_hz"][0] - 80.107) <= 0.2


def test_no_orbit_at_the_first_frequency(tmp_path):
    """An amplifier that cannot deliver the force (160 N/V, 1 mV limit: 0.16 N at most): one
    clear line, exit 1, and a readable file with no points."""
    d = shipped("beam-cubic-arclength").resolved()
    d["rig"] = {"amplifier_gain": 160.0, "voltage_limit": 0.001}
    res, out = run_config(tmp_path, d, "none")
    assert res.exit_code == 1, res.output
    assert "no orbit with forcing 1 N found at 76 Hz" in res.output and "Traceback" not in res.output
    curve = read_curves(out)["frc/0"]
    assert curve.status == "diverged" and curve.points == 0
    assert_layout(out)


def test_interrupted_run_keeps_its_points_and_resume_measures_again(tmp_path, monkeypatch):
    import cbc_cli.strategies.arclength as arc

    original = arc.Arclength._take
    calls = {"n": 0}

    def take(self, points, *args):
        original(self, points, *args)
        calls["n"] += 1
        if calls["n"] == 25:
            raise KeyboardInterrupt

    monkeypatch.setattr(arc.Arclength, "_take", take)
    out = tmp_path / "int.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-arclength.yaml"), "-o", str(out)])
    assert res.exit_code == 130, res.output
    curve = read_curves(out)["frc/0"]
    assert curve.status == "interrupted" and curve.points == 25
    assert_layout(out)
    monkeypatch.setattr(arc.Arclength, "_take", original)
    again = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-arclength.yaml"), "-o", str(out), "--resume"])
    assert again.exit_code == 0, again.output
    assert "measures the unfinished one again" in again.output
    assert read_curves(out)["frc/0"].status == "complete"
    done = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-arclength.yaml"), "-o", str(out), "--resume"])
    assert done.exit_code == 0 and "nothing to resume" in done.output


def test_compare_table_arclength_against_the_manifold_route(tmp_path):
    """`cbc compare` on the arclength config: both routes to the same FRC in one table, each scored
    against harmonic balance. The issue's figure: arclength at most 60 s of rig time, below the
    manifold route's 16 stepped S-curves (whose time is the sum of theirs)."""
    out = tmp_path / "cmp.h5"
    res = runner.invoke(app, ["compare", str(CONFIGS / "beam-cubic-arclength.yaml"),
                              "--strategies", "arclength,manifold", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert_layout(out)
    with h5py.File(out, "r") as h5:
        arc, man = dict(h5["compare/arclength"].attrs), dict(h5["compare/manifold"].attrs)
        scurve_time = sum(float(h5[f"scurves/{i}"].attrs["experiment_time_s"]) for i in man["scurves"])
    assert arc["experiment_time_s"] <= 60.0
    assert man["experiment_time_s"] == pytest.approx(scurve_time, rel=1e-9)
    assert arc["experiment_time_s"] < man["experiment_time_s"]
    assert arc["force_error_median"] <= 0.005 and arc["force_error_max"] <= 0.02
    for row in (arc, man):    # both routes find the model's peak and folds (the limits)
        assert abs(row["peak_error"]) <= 0.02 and row["fold_error_hz"] <= 0.2
    assert arc["unstable_points"] >= 10
    table = out.with_suffix(".md").read_text()
    assert "| arclength | complete |" in table and "| manifold | complete |" in table
