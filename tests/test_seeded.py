"""Arclength from an S-curve (strategy.seed_frequency): the seeding S-curve, every crossing of
F0 on it, a branch from each not already traced, all in one /frc/0 by branch.

Tolerances: as tests/test_arclength.py (the same corrector): the model's forcing at each measured
(f, X_f) within 0.5 % median / 2 % max of F0 (the corrector accepts 0.4 %); the folds within 0.2 Hz
(0.4 % of force moves the beam's fold by 0.07 Hz)."""

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.reference.harmonic_balance import turning_points
from cbc_cli.reference.scoring import branch_amplitude_errors
from cbc_cli.store import read_curves
from cbc_cli.strategies.curves import CurvePoints

from .helpers import CONFIGS, assert_layout, run_config, shipped
from .test_arclength import forcing_errors, model_frc

runner = CliRunner()


@pytest.fixture(scope="module")
def seeded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("seeded") / "seeded.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-arclength-seeded.yaml"), "-o", str(out)])
    return res, out


def test_single_mode_three_crossings_one_branch_no_isola(seeded_run):
    res, out = seeded_run
    cfg = shipped("beam-cubic-arclength-seeded")
    assert res.exit_code == 0, res.output
    curve = read_curves(out)["frc/0"]
    assert curve.status == "complete", curve.message
    # the beam's FRC at 1 N crosses 82 Hz three times (lower, unstable, upper): one piece holds all
    assert "3 crossing(s)" in curve.message and "1 branch(es), 0 closed" in curve.message, curve.message
    assert curve.branch is not None and set(curve.branch.tolist()) == {0}
    assert list(curve.branch_closed) == [False] and curve.isolas == 0
    err = forcing_errors(cfg, curve)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())
    lo, hi = cfg.experiment.frequency_list
    assert curve.frequency_hz.min() <= lo and curve.frequency_hz.max() >= hi
    # in order along the branch: the frequency runs from one end to the other through both folds
    ref = model_frc(cfg)
    model_folds = np.sort(ref.frequency_hz[turning_points(ref.frequency_hz)])
    f = curve.frequency_hz[np.r_[True, np.diff(curve.frequency_hz) != 0.0]]   # the crossing measured twice
    assert turning_points(f).size == 2
    measured = np.sort(curve.folds["frequency_hz"])
    assert measured.size == 2 and np.max(np.abs(measured - model_folds)) <= 0.2, (measured, model_folds)
    assert abs(curve.branch_peak_amplitude[0] / ref.response_amplitude.max() - 1.0) <= 0.02
    # the seeding S-curve is kept, and the curve's rig time counts it
    with h5py.File(out, "r") as f:
        seed = f["scurves/0"]
        assert seed.attrs["frequency_hz"] == 82.0 and seed["response_amplitude"].shape[0] >= 40
        assert f["frc/0"].attrs["experiment_time_s"] > seed.attrs["experiment_time_s"] > 0.0
        assert f["frc/0/branch"].dtype == np.int16
    assert "main branch: peak X_f" in res.output
    assert_layout(out)


def test_seed_frequency_outside_the_span_is_one_line(tmp_path):
    data = shipped("beam-cubic-arclength-seeded").resolved()
    data["strategy"]["seed_frequency"] = 95.0
    data.pop("output", None)
    res, out = run_config(tmp_path, data)
    assert res.exit_code != 0 and not out.exists()
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and "strategy.seed_frequency" in lines[0] and "outside the span" in lines[0], res.output


def test_a_force_with_no_crossing_keeps_the_seeding_scurve(tmp_path):
    """F0 above every force the seeding S-curve reaches: diverged, one clear message, the S-curve kept."""
    data = shipped("beam-cubic-arclength-seeded").resolved()
    data["strategy"].update(force_amplitude=50.0, amplitude_stop=2.0e-4)
    data.pop("output", None)
    res, out = run_config(tmp_path, data)
    assert res.exit_code == 1, res.output
    curve = read_curves(out)["frc/0"]
    assert curve.status == "diverged" and "never crosses force_amplitude 50 N" in curve.message, curve.message
    with h5py.File(out, "r") as f:
        assert f["scurves/0/force_amplitude"].shape[0] >= 15
        assert f["scurves/0/force_amplitude"][()].max() < 50.0
    assert_layout(out)


def test_pieces_are_ordered_apart_and_a_closed_one_ends_where_it_starts():
    """CurvePoints.pieces: points taken piece by piece, a piece's second direction after its first
    (negative ranks), come out contiguous, each in rank order; the main branch is the open piece;
    a closed piece ends with its first point again; nothing joins two pieces."""
    pts = CurvePoints(harmonics=1)
    # piece 7: an isola taken first (closed), its points round the ring
    ring = [(20.0 + np.cos(a), 1e-3 * (1.0 + 0.1 * np.sin(a))) for a in np.linspace(0.0, 5.5, 8)]
    for k, (f, x) in enumerate(ring):
        pts.add([0.0, x, 0.0], [0.0, 1.0, 0.0], f, float(k))
        pts.place(7, float(k))
    pts.closed.add(7)
    # piece 8: the main branch, low amplitude, its +f half first, then its -f half
    for k, f in enumerate((20.0, 20.5, 21.0)):
        pts.add([0.0, 1e-4, 0.0], [0.0, 1.0, 0.0], f, 10.0 + k)
        pts.place(8, float(k))
    for k, f in enumerate((20.0, 19.5, 19.0)):
        pts.add([0.0, 1e-4, 0.0], [0.0, 1.0, 0.0], f, 20.0 + k)
        pts.place(8, -k - 0.5)
    c = pts.curve("frc", "arclength", "complete", 1.0, 1.0, set_force=1.0)
    assert list(c.branch_closed) == [False, True] and c.isolas == 1
    main = c.frequency_hz[c.branch == 0]
    assert list(main) == [19.0, 19.5, 20.0, 20.0, 20.5, 21.0]
    iso = c.branch == 1
    assert iso.sum() == len(ring) + 1
    assert c.frequency_hz[iso][0] == c.frequency_hz[iso][-1] == ring[0][0]
    assert np.all(np.diff(c.branch.astype(int)) >= 0)   # contiguous pieces
    assert c.branch_peak_amplitude[1] == pytest.approx(max(x for _, x in ring))


@pytest.mark.parametrize("name", ["two-mode-isola-arclength", "two-mode-wide-isola-arclength"])
def test_two_mode_isola_by_arclength_from_an_s_curve(tmp_path, name):
    """Two structures of two modes near 3:1, each seeded inside its isola's span
    (two-mode-isola-arclength: 20.9 Hz at 0.114 N; two-mode-wide-isola-arclength: 31.5 Hz at
    0.47 N). The main branch to both ends of the span and the isola closed, each against the
    model's own branches (harmonic balance at 9 harmonics, within 1e-6 of 15 on this structure:
    tests/test_isolas.py): amplitudes within 3 % (the issue's bar) and 1 % median; the isola's span
    within 0.05 Hz of the model's; a stable side and an unstable one; no piece joined to another."""
    from cbc_cli.reference.branches import frc_branches
    from cbc_cli.reference.harmonic_balance import Model

    out = tmp_path / "isola.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / f"{name}.yaml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    cfg = shipped(name)
    curve = read_curves(out)["frc/0"]
    assert curve.status == "complete", curve.message
    assert list(curve.branch_closed) == [False, True] and curve.isolas == 1, curve.message
    model = Model.from_config(cfg)
    lo, hi = cfg.experiment.frequency_list
    got = frc_branches(model, cfg.strategy.force_amplitude, (lo - 0.1, hi + 0.1), 1.3 * curve.response_amplitude.max(),
                       harmonics=9, frequencies=41, amplitudes=61, stability=False)
    assert got.closed == [False, True]
    for piece in (0, 1):
        err = branch_amplitude_errors(curve, piece, got.curves[piece])
        assert np.median(err) <= 0.01 and err.max() <= 0.03, (piece, np.median(err), err.max())
    iso = curve.branch == 1
    model_iso = got.curves[1].frequency_hz
    assert abs(curve.frequency_hz[iso].min() - model_iso.min()) <= 0.05
    assert abs(curve.frequency_hz[iso].max() - model_iso.max()) <= 0.05
    assert curve.stable[iso].any() and not curve.stable[iso].all()
    assert curve.frequency_hz[iso][0] == curve.frequency_hz[iso][-1]           # closed on itself
    main = curve.branch == 0
    assert curve.frequency_hz[main].min() <= lo and curve.frequency_hz[main].max() >= hi
    assert f"isola 1: {curve.frequency_hz[iso].min():.3f}" in res.output
    assert_layout(out)


def _assert_main_branch_and_closed_isola(cfg, curve):
    """A run through a target: complete, the main branch and the closed isola each within the
    in-process bars (1 % median, 3 % max) of the model's branches (9 harmonics); the branches."""
    from cbc_cli.reference.branches import frc_branches
    from cbc_cli.reference.harmonic_balance import Model

    assert curve.status == "complete", curve.message
    assert list(curve.branch_closed) == [False, True]
    lo, hi = cfg.experiment.frequency_list
    got = frc_branches(Model.from_config(cfg), cfg.strategy.force_amplitude, (lo - 0.1, hi + 0.1),
                       1.3 * curve.response_amplitude.max(), harmonics=9, frequencies=41, amplitudes=61, stability=False)
    for piece in (0, 1):
        err = branch_amplitude_errors(curve, piece, got.curves[piece])
        assert np.median(err) <= 0.01 and err.max() <= 0.03, (piece, np.median(err), err.max())
    return got


@pytest.mark.slow   # 80 s at pace 20: make bench runs it
def test_the_isola_by_arclength_through_a_cbc_target(tmp_path):
    """configs/two-mode-isola-arclength.yaml through `cbc target serve` (cbc dialect, the LMS on
    the target, pace 20): complete, the isola closed, both pieces within the in-process bars
    against the model's branches. Measured: 95 points, 1,539 s of rig time (857 s in process: the
    host's waits for the stream). Through a helic-daq StandardProgram target (the host's
    cancellation) this thinner isola does not close (docs: isolas); the wide one does (below)."""
    from cbc_cli.strategies import get_curve

    from .helpers import served_target

    cfg = shipped("two-mode-isola-arclength")
    path = tmp_path / "isola.yaml"
    path.write_text(cfg.to_yaml())
    with served_target(path, 20.0) as address:
        curve = get_curve("arclength").run(cfg.with_target(address))
    _assert_main_branch_and_closed_isola(cfg, curve)


@pytest.mark.slow   # 62 s at pace 20: make bench runs it
def test_the_wide_isola_by_arclength_through_a_helic_standard_target(tmp_path):
    """configs/two-mode-wide-isola-arclength.yaml through `cbc target serve` in helic-daq's
    StandardProgram dialect (device units, no LMS on the target: the host cancels the harmonics
    period by period) at 8 kHz: complete, the isola closed, both pieces within the in-process bars
    against the model's branches, its span within 0.05 Hz of the model's. Measured: 79 points,
    1,204 s of rig time; the main branch 0.01 / 2.26 %, the isola 0.02 / 0.15 %. (The first
    structure's thinner isola does not close this way: docs, isolas, Not yet.)"""
    import yaml

    from cbc_cli.config import parse_config
    from cbc_cli.strategies import get_curve

    from .helpers import served_target
    from .test_helic import CHANNELS, REST

    d = shipped("two-mode-wide-isola-arclength").resolved()
    d["target"] = {"device": "helic-standard", "channels": CHANNELS, "actuator_gain": 8.0}
    d["experiment"]["sample_rate"] = 8000.0
    cfg = parse_config(d)
    path = tmp_path / "wide.yaml"
    path.write_text(yaml.safe_dump(d))
    with served_target(path, 20.0, "--sample-rate", 8000, "--rest-reading", REST) as address:
        curve = get_curve("arclength").run(cfg.with_target(address).with_sample_rate(8000.0))
    got = _assert_main_branch_and_closed_isola(cfg, curve)
    iso = curve.frequency_hz[curve.branch == 1]
    assert abs(iso.min() - got.curves[1].frequency_hz.min()) <= 0.05
    assert abs(iso.max() - got.curves[1].frequency_hz.max()) <= 0.05
