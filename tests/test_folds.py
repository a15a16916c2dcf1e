"""The model's folds in two parameters (issue 34, its reference): harmonic balance's fold points
and cusp (cbc_cli.reference.folds) against the one-harmonic Duffing's closed form, and the
multi-harmonic cusp against w_n (1 + sqrt(3) zeta)."""

import math
from pathlib import Path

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


def test_cbc_reference_writes_the_models_fold_curve(tmp_path):
    """`cbc reference --folds`: /folds/0 in the results layout (cbc check), one continuous curve
    (the upper folds down in frequency to the cusp, then the lower ones back up), its cusp within
    2e-5 of the one-harmonic closed form (the third harmonic's share, as above)."""
    import h5py
    import yaml
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    data = yaml.safe_load(CFG.to_yaml())
    data["experiment"]["frequencies"] = [64.0, 68.0]
    path, out = tmp_path / "c.yaml", tmp_path / "ref.h5"
    path.write_text(yaml.safe_dump(data))
    runner = CliRunner()
    res = runner.invoke(app, ["reference", str(path), "--folds", "--points", "10", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "cusp at" in res.output
    assert runner.invoke(app, ["check", str(out)]).exit_code == 0
    with h5py.File(out) as f:
        g = f["folds/0"]
        kind, freq = g["kind"][()], g["frequency_hz"][()]
        fc = g.attrs["cusp_frequency_hz"]
        assert g.attrs["strategy"] == "harmonic_balance" and g["force_std"][()].max() == 0.0
    assert fc == pytest.approx(F.duffing_cusp_hz(MODEL.mass, MODEL.damping, MODEL.stiffness), rel=2e-5)
    up, down = freq[kind == 1], freq[kind == -1]
    assert list(kind) == [1] * up.size + [-1] * down.size and up.size >= 8 and down.size >= 8
    assert np.all(np.diff(up) < 0) and np.all(np.diff(down) > 0) and up[-1] > fc and down[0] > fc


def test_the_manifolds_fold_curve_against_harmonic_balance(tmp_path):
    """`cbc manifold` writes /manifold/fold_curve from the fitted surface: on a held-out grid of
    stepped S-curves (8, 64.5-68 Hz), every fold point's force against the model's fold of its
    kind at its frequency: the issue's bars 2 % median / 8 % max, amplitude 3 % median (measured on 40
    points along it: 0.22 % / 0.60 %, amplitude 0.04 %)."""
    import h5py
    import yaml
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    data = yaml.safe_load(CFG.to_yaml())
    data["experiment"]["frequencies"] = [float(f) for f in np.linspace(64.5, 68.0, 8)]
    data["strategy"].update({"amplitude_stop": 6.5e-4, "amplitude_step": 3e-5})
    path, out = tmp_path / "grid.yaml", tmp_path / "grid.h5"
    path.write_text(yaml.safe_dump(data))
    runner = CliRunner()
    assert runner.invoke(app, ["run", str(path), "-o", str(out), "--quiet", "--workers", "1"]).exit_code == 0
    res = runner.invoke(app, ["manifold", str(out), "--force", "1.0"])
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["check", str(out)]).exit_code == 0
    with h5py.File(out) as f:
        g = f["manifold/fold_curve"]
        freq, x, force, kind = (g[k][()] for k in ("frequency_hz", "response_amplitude", "force_amplitude", "kind"))
    errs_f, errs_x = [], []
    every = np.unique(np.linspace(0, freq.size - 1, 40).astype(int))   # 40 points along the curve
    for fj, xj, Fj, kj in zip(freq[every], x[every], force[every], kind[every]):
        pts, _ = F.folds_at(MODEL, fj, RANGE)
        match = [p for p in pts if p[2] == kj]
        if not match:          # beside the cusp the model's pair may lie just below it
            continue
        errs_f.append(abs(Fj / match[0][1] - 1))
        errs_x.append(abs(xj / match[0][0] - 1))
    errs_f, errs_x = np.array(errs_f), np.array(errs_x)
    assert errs_f.size >= 0.8 * every.size and set(kind) == {-1, 1}
    assert np.median(errs_f) <= 0.02 and errs_f.max() <= 0.08, (np.median(errs_f), errs_f.max())
    assert np.median(errs_x) <= 0.03, np.median(errs_x)


def test_cbc_plot_draws_the_fold_curves(tmp_path):
    """A file with /folds/0 gets the (frequency, force) panel: a wider figure than S-curves alone."""
    import yaml
    from PIL import Image
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    data = yaml.safe_load(CFG.to_yaml())
    data["experiment"]["frequencies"] = [64.0, 68.0]
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data))
    runner = CliRunner()
    for name, extra in (("plain", []), ("folds", ["--folds"])):
        out = tmp_path / f"{name}.h5"
        assert runner.invoke(app, ["reference", str(path), "--points", "8", "-o", str(out), *extra]).exit_code == 0
        res = runner.invoke(app, ["plot", str(out), "-o", str(tmp_path / f"{name}.png")])
        assert res.exit_code == 0, res.output
    wide = Image.open(tmp_path / "folds.png").size[0] / Image.open(tmp_path / "plain.png").size[0]
    assert wide == pytest.approx(1.5, rel=0.02)


# Duffings for the experiment's fold curve: "held-out" is the issue's (the other tests' too); the
# others were not in the method's design: a heavier slower one, a light fast one (rig times
# scale with the period). (mass kg, f_n Hz, zeta, k3 N/m^3, f_start, f_stop Hz, step, stop m)
FOLD_SYSTEMS = {
    "held-out": (1.7, 64.0, 0.006, 1.2e11, 68.0, 64.0, 1e-5, 6.5e-4),
    "heavier": (2.5, 45.0, 0.005, 5e10, 48.0, 44.0, 2e-5, 1.1e-3),
    "lighter": (0.8, 95.0, 0.004, 4e11, 100.0, 95.0, 1e-5, 6e-4),
    "beam": (1.0, 78.3, 0.0035, 3e11, 84.0, 78.0, 1e-5, 6e-4),     # the shipped beam: sharp lower folds
}


def _fold_config(name, **experiment):
    m, fn, z, k3, f0, f1, step, stop = FOLD_SYSTEMS[name]
    system = {"mass": m, "natural_frequency": fn, "damping_ratio": z,
              "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: k3}}]}
    strategy = {"type": "stepped", "amplitude_start": step, "amplitude_stop": stop, "amplitude_step": step}
    if experiment:
        strategy["tol_convergence"] = "auto"
    cfg = parse_config({"system": system, "controller": {"kp": 0.0, "kd": 400.0}, "strategy": strategy,
                        "experiment": {"frequencies": [f0], **experiment}})
    return cfg, f0, f1, (step, 1.3 * stop)


def _scored(name, **experiment):
    """track_folds on the simulated rig against harmonic balance of the model at each measured
    fold's frequency and kind: (track, force errors, amplitude errors, |error| / force_std, cusp
    error) over the points where the model has a fold of that kind (a point a few mHz past the
    model's cusp has none: it is checked to be that close)."""
    from cbc_cli.strategies.folds import track_folds

    cfg, f0, f1, rng = _fold_config(name, **experiment)
    model = Model.from_config(cfg)
    track = track_folds(cfg, f0, f1)
    fc, _, force_c = F.cusp(model, (min(f0, f1), max(f0, f1)), rng)
    ef, ex, z = [], [], []
    for q in track.points:
        match = [p for p in F.folds_at(model, q.frequency_hz, rng)[0] if p[2] == q.kind]
        if not match:
            assert abs(q.frequency_hz / fc - 1) < 0.003, (q.frequency_hz, fc)
            continue
        ef.append(abs(q.force_amplitude / match[0][1] - 1))
        ex.append(abs(q.response_amplitude / match[0][0] - 1))
        z.append(abs(q.force_amplitude - match[0][1]) / q.force_std)
    track.cusp_force_error = abs(track.cusp_force / force_c - 1)
    return track, np.array(ef), np.array(ex), np.array(z), abs(track.cusp_frequency_hz / fc - 1)


@pytest.mark.parametrize("name, rig_time", [("held-out", 60.0), ("heavier", 60.0), ("lighter", 60.0), ("beam", 60.0)])
def test_the_experiment_follows_the_folds_through_the_cusp(name, rig_time):
    """strategies.folds.track_folds on three Duffings. The issue's bars: force within 0.5 % median /
    2 % max, amplitude 1 % median, at least 8 points on each branch, the cusp's frequency within
    0.3 %, the whole curve in at most 60 s of rig time; and the true fold within 2 force_std at
    every point (force_std holds the points' bias bound and the cubic's truncation,
    strategies.folds.local_extremum). Measured: held-out 11 + 11 points, 0.089 % / 0.25 %,
    amplitude 0.052 %, cusp 0.09 %, 38.0 s; heavier 10 + 10, 0.17 % / 0.69 %, 0.10 %, 0.017 %,
    57.6 s; lighter 11 + 11, 0.14 % / 0.75 %, 0.13 %, 0.019 %, 22.4 s; beam 11 + 11, 0.095 % /
    0.68 %, 0.17 %, 0.04 %, 30.8 s; every point within 2 force_std (|error| / force_std at most
    0.97, 1.78, 0.36, 0.43); the cusp's force within 0.0-0.7 %."""
    track, ef, ex, z, cusp = _scored(name)
    d = track.arrays()
    upper, lower = d["kind"] == 1, d["kind"] == -1
    assert upper.sum() >= 8 and lower.sum() >= 8, track.message
    # ordered along the curve: the upper branch down to the cusp, the lower one back up
    assert np.all(np.diff(d["frequency_hz"][upper]) < 0) and np.all(np.diff(d["frequency_hz"][lower]) > 0)
    assert np.median(ef) <= 0.005 and ef.max() <= 0.02, (np.median(ef), ef.max())
    assert np.median(ex) <= 0.01
    assert cusp <= 0.003, cusp
    assert track.cusp_force_error <= 0.02, track.cusp_force_error   # not an issue bar: measured 0.0-0.7 %
    assert track.rig_time_s <= rig_time, track.rig_time_s
    assert np.all(z <= 2.0), z
    assert np.all(d["force_std"] > 0.0) and np.all(np.isfinite(d["force_std"]))


def test_the_cubics_truncation_is_estimated_by_the_quartic():
    """local_extremum's truncation term against exact numbers: on a pure quartic F = 1 + u^2 +
    0.3 u^3 + 0.4 u^4 (a minimum at u = 0, F* = 1) through 7 points, the quartic is exact, so the
    term equals the cubic's own error to rounding; on a cubic it is zero (to rounding), and
    force_std holds it."""
    from cbc_cli.strategies.folds import local_extremum

    u = np.arange(7) - 3.0
    quartic = 1.0 + u ** 2 + 0.3 * u ** 3 + 0.4 * u ** 4
    x, force, std, _, (se, bound, trunc) = local_extremum(u, quartic, -1, 0.0, 1.0)
    assert abs(trunc - abs(force - 1.0)) <= 1e-9 and abs(force - 1.0) > 0.5   # the cubic is far off
    assert std >= trunc and bound == 0.0
    cubic = 1.0 + u ** 2 + 0.3 * u ** 3
    x, force, std, _, (se, bound, trunc) = local_extremum(u, cubic, -1, 0.0, 1.0)
    assert abs(force - 1.0) <= 1e-12 and abs(x) <= 1e-12 and trunc <= 1e-12


def test_a_sharp_lower_fold_is_located_again_finer():
    """The shipped beam's lower folds are sharp minima (near its backbone, as wide as its light
    damping): a cubic over the default window misses them by up to 3.3 % (harmonic balance's own
    points, tests/test_folds.py's FOLD_SYSTEMS["beam"] at 84 Hz). The folds strategy measures
    those again at half the spacing: every point whose fold it kept at the default spacing has
    its truncation within REFINE_FRACTION of its force, or was refined as often as allowed."""
    from cbc_cli.strategies import folds as FS

    track, ef, *_ = _scored("beam")
    s = 0.5 * 1e-5
    refined = [q for q in track.points if q.spacing < 0.99 * s]
    assert refined and all(q.kind == -1 for q in refined)          # the lower folds, not the upper
    for q in track.points:
        assert q.force_truncation <= FS.REFINE_FRACTION * q.force_amplitude or \
            q.spacing <= s * 0.5 ** FS.REFINEMENTS * 1.01, (q.frequency_hz, q.force_truncation, q.spacing)
    assert ef.max() <= 0.01, ef.max()     # it was 3.0 % with the cubic at one spacing


def test_the_cusp_is_where_the_separation_squared_vanishes_ahead_only():
    """strategies.folds._cusp against exact numbers: branches whose separation squared is linear in
    frequency, (X_l - X_u)^2 = 4e-9 (f - 64.6) on the way down from 66 Hz, give the cusp at
    64.6 Hz to rounding and the force on the lower branch's line there; a separation that grows
    the way the curve goes (branches lost apart, as on a two-mode S-curve's second fold pair) is
    no cusp, nor is a zero beyond frequency_stop."""
    from cbc_cli.strategies.folds import FoldPoint, FoldTrack, _cusp

    def branches(fc, sign=1.0):
        fr = np.array([66.0, 65.5, 65.0])
        d = np.sqrt(4e-9 * sign * (fr - fc))
        up = [FoldPoint(f, 3e-4 - 0.5 * x, 2.0, 0.01, 1, 0.0) for f, x in zip(fr, d)]
        low = [FoldPoint(f, 3e-4 + 0.5 * x, 0.5 + 0.1 * (f - 64.0), 0.01, -1, 0.0) for f, x in zip(fr, d)]
        return up, low

    track = FoldTrack()
    _cusp(track, *branches(64.6), 64.0)
    assert abs(track.cusp_frequency_hz - 64.6) <= 1e-9 and abs(track.cusp_force - 0.56) <= 1e-9
    for fc, stop, sign in [(66.4, 64.0, -1.0), (64.6, 64.8, 1.0)]:
        track = FoldTrack()
        _cusp(track, *branches(fc, sign), stop)
        assert np.isnan(track.cusp_frequency_hz) and np.isnan(track.cusp_force)


def test_the_folds_uncertainty_under_measurement_noise():
    """With measurement noise (1e-7 m on the held-out Duffing, tol_convergence auto) the true fold
    lies within 2 force_std at every point where the model has one (measured 18 of 18; the fit's
    standard error alone covered 1 of 22), and the forces stay within the bars."""
    track, ef, ex, z, cusp = _scored("held-out", measurement_noise=1e-7)
    assert len(z) >= 16 and np.all(z <= 2.0), z
    assert np.median(ef) <= 0.005 and ef.max() <= 0.02
    assert cusp <= 0.003


def test_the_seed_ends_past_its_lower_fold():
    """The seeding S-curve is stepped CBC that ends SEED_MARGIN points after its force's minimum
    along X_f (the heavier Duffing's at 48 Hz: its lower fold at 8.4e-4 m of a 1.1e-3 m range)."""
    from cbc_cli.strategies.folds import SEED_MARGIN, _Seed, seed_folds

    cfg, f0, _, _ = _fold_config("heavier")
    s = _Seed().run(cfg, f0)
    f = s.force_amplitude
    turns = seed_folds(s)
    assert [k for _, k in turns] == [1, -1]
    low = int(np.nonzero(s.response_amplitude == turns[1][0])[0][0])
    assert s.status == "complete" and f.size - 1 - low == SEED_MARGIN
    assert s.response_amplitude[-1] < 0.9 * cfg.strategy.amplitude_stop
    assert np.all(np.diff(f[low:]) > 0)


def test_cbc_run_of_a_folds_config_writes_the_seed_and_the_fold_curve(tmp_path):
    """`cbc run` of the shipped folds config: /scurves/0 the seeding S-curve, /folds/0 the fold
    curve in the results layout (cbc check), one line a fold point and the summary."""
    import h5py
    from typer.testing import CliRunner

    from cbc_cli.cli import app
    from tests.helpers import CONFIGS

    out = tmp_path / "folds.h5"
    res = CliRunner().invoke(app, ["run", str(CONFIGS / "duffing-folds.yaml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "upper and" in res.output and "cusp at" in res.output and res.output.count("fold ") >= 16
    assert CliRunner().invoke(app, ["check", str(out)]).exit_code == 0
    with h5py.File(out) as f:
        g = f["folds/0"]
        assert g.attrs["strategy"] == "folds" and g.attrs["status"] == "complete"
        assert abs(g.attrs["cusp_frequency_hz"] / 64.668 - 1) < 0.003
        assert (g["kind"][()] == 1).sum() >= 8 and (g["kind"][()] == -1).sum() >= 8
        assert f["scurves/0"].attrs["frequency_hz"] == 68.0


def _target_curve(extra_target, *serve_args, rate=None):
    """The shipped folds config's curve through `cbc target serve` at pace 5."""
    import yaml

    from cbc_cli.config import safe_load
    from cbc_cli.strategies.folds import track_folds
    from tests.helpers import CONFIGS, served_target

    data = safe_load((CONFIGS / "duffing-folds.yaml").read_text())
    if extra_target:
        data["target"] = extra_target
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.yaml"
        path.write_text(yaml.safe_dump(data))
        cfg = parse_config(data)
        with served_target(path, 5.0, *serve_args) as address:
            run = cfg.with_target(address)
            track = track_folds(run.with_sample_rate(rate) if rate else run, 68.0, 64.0)
    return track


def _score_target_curve(track):
    """The issue's bars through a target: force within 1 % median / 4 % max, amplitude 2 %
    median, the cusp within 0.5 %."""
    d = track.arrays()
    assert (d["kind"] == 1).sum() >= 8 and (d["kind"] == -1).sum() >= 8, track.message
    ef, ex = [], []
    for f, x, force, k in zip(d["frequency_hz"], d["response_amplitude"], d["force_amplitude"], d["kind"]):
        match = [p for p in F.folds_at(MODEL, f, RANGE)[0] if p[2] == k]
        assert match
        ef.append(abs(force / match[0][1] - 1))
        ex.append(abs(x / match[0][0] - 1))
    assert np.median(ef) <= 0.01 and max(ef) <= 0.04 and np.median(ex) <= 0.02, (np.median(ef), max(ef))
    fc, _, _ = F.cusp(MODEL, (64.0, 66.0), RANGE)
    assert abs(track.cusp_frequency_hz / fc - 1) <= 0.005


@pytest.mark.slow
def test_the_folds_through_a_helic_standard_target():
    """The fold curve through `cbc target serve` in helic-daq's StandardProgram dialect (8 kHz, the
    laser in mm, no LMS: the host's cancellation). Measured: 11 + 11 points, force 0.003 % /
    0.06 %, amplitude 0.007 %, the cusp 0.008 % off, 47.6 s of rig time."""
    from tests.test_helic import CHANNELS

    _score_target_curve(_target_curve({"device": "helic-standard", "channels": CHANNELS, "actuator_gain": 8.0},
                                      "--sample-rate", 8000, "--rest-reading", 25.0, rate=8000.0))


@pytest.mark.slow
def test_the_folds_through_a_cbc_target():
    """The same through a cbc target (the LMS on the target) at pace 5. Measured: 11 + 11
    points, force 0.095 % / 0.24 %, amplitude 0.044 %, the cusp 0.087 % off, 39.3 s of rig time."""
    _score_target_curve(_target_curve(None))
