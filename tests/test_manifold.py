"""Response manifold and FRCs against the harmonic-balance model (beam cubic, 16 S-curves)."""


import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli import tasks
from cbc_cli.cli import app
from cbc_cli.csvio import read_scurves_csv, write_scurves_csv
from cbc_cli.manifold import ManifoldError, fit_scurves, training_data
from cbc_cli.reference.harmonic_balance import Model, frc, scurve_force
from cbc_cli.store import ResultsWriter

from .helpers import assert_layout, beam_config

FREQS = tuple(np.linspace(76.0, 91.0, 16))


def run_all(cfg):
    return [tasks.run_scurve(cfg, i) for i in range(len(cfg.experiment.frequency_list))]


@pytest.fixture(scope="module")
def campaign():
    cfg = beam_config("stepped", frequencies=FREQS, amplitude_stop=6e-4)
    curves = run_all(cfg)
    model = Model.from_config(cfg)
    return cfg, curves, model, fit_scurves(curves), frc(model, 1.0, (76.0, 91.0), harmonics=7)


def turning_points(frequency):
    d = np.diff(frequency)
    return frequency[np.nonzero(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1]


def test_frc_peak_within_two_percent(campaign):
    cfg, curves, model, man, ref = campaign
    c = man.frc(1.0)
    assert c.response_amplitude.max() == pytest.approx(ref.response_amplitude.max(), rel=0.02)


@pytest.mark.parametrize("level", [0.3, 0.5, 1.0, 1.5])
def test_a_single_mode_beams_frcs_report_no_isola(campaign, level):
    """The beam's mode alone (simulated S-curves, the real GP): one open main branch at every
    force, never an isola; closed contours of the GP's mean within 2 sigma of the level (wiggles)
    are counted apart."""
    cfg, curves, model, man, ref = campaign
    c = man.frc(level)
    assert c.isolas == 0 and not c.branch_closed.any(), (level, c.spans())
    assert c.frequency_hz.size == c.branch.size and c.branch[0] == 0
    assert len(man.critical_points()) == 0          # a single mode's surface has none


def test_every_frc_point_is_a_model_orbit_at_the_force(campaign):
    # the model's S-curve force at each (f, X_f) of the FRC within 3 % of 1 N
    cfg, curves, model, man, ref = campaign
    c = man.frc(1.0)
    forces = np.array([scurve_force(model, f, [x], harmonics=7)[0] for f, x in zip(c.frequency_hz, c.response_amplitude)])
    assert np.max(np.abs(forces - 1.0)) < 0.03


def test_folds_within_two_percent_in_frequency(campaign):
    cfg, curves, model, man, ref = campaign
    ff, fx = man.frc(1.0).folds()
    model_folds = np.sort(turning_points(ref.frequency_hz))
    assert len(ff) == len(model_folds) == 2
    assert np.allclose(np.sort(ff), model_folds, rtol=0.02)


def test_stability_labels_agree_with_model_except_near_folds(campaign):
    # the model's label at (f, X_f): the sign of dF/dX_f along its S-curve
    cfg, curves, model, man, ref = campaign
    c = man.frc(1.0)
    eps = 1e-3
    up = np.array([scurve_force(model, f, [x * (1 + eps)], harmonics=7)[0] for f, x in zip(c.frequency_hz, c.response_amplitude)])
    down = np.array([scurve_force(model, f, [x * (1 - eps)], harmonics=7)[0] for f, x in zip(c.frequency_hz, c.response_amplitude)])
    model_stable = up > down
    cell_f = (91.0 - 76.0) / 160
    cell_x = (man.amplitude_range_[1] - man.amplitude_range_[0]) / 160
    ff, fx = c.folds()
    near = np.zeros(c.frequency_hz.size, dtype=bool)
    for f0, x0 in zip(ff, fx):
        near |= (np.abs(c.frequency_hz - f0) <= cell_f) & (np.abs(c.response_amplitude - x0) <= 2 * cell_x)
    assert np.all(model_stable[~near] == c.stable[~near])
    assert (~c.stable).sum() > 20  # the unstable middle branch is there


def test_fold_locus_is_where_scurves_turn(campaign):
    # at each locus frequency the model's S-curve turns (dF/dX changes sign) at the locus X_f,
    # to 1 % (a few cells of the 161-point grid); near the cusp, where the model's two
    # turning points merge, the locus lies between them
    cfg, curves, model, man, ref = campaign
    f, x, F = man.fold_locus()
    assert f.size > 50
    checked = 0
    for j in np.linspace(0, f.size - 1, 12).round().astype(int):
        xs = x[j] * np.linspace(0.8, 1.2, 161)
        d = np.diff(scurve_force(model, f[j], xs, harmonics=7))
        turns = xs[np.nonzero(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1]
        assert turns.size >= 1
        if turns.size == 1:
            assert x[j] == pytest.approx(turns[0], rel=0.01)
            checked += 1
        else:
            assert turns.min() <= x[j] <= turns.max()
    assert checked >= 8


def test_noisy_scurves_keep_the_peak_within_five_percent():
    # displacement noise 1 % of the typical amplitude (2.5e-4 m); tol_convergence above the
    # indicator's noise floor (noise * sqrt(2 / samples per period) ~ 3e-7 m)
    cfg = beam_config("stepped", frequencies=FREQS, amplitude_stop=6e-4, tol_convergence=1e-6,
                      experiment={"measurement_noise": 2.5e-6, "seed": 3})
    curves = run_all(cfg)
    man = fit_scurves(curves)
    ref = frc(Model.from_config(cfg), 1.0, (76.0, 91.0), harmonics=7, stability=False)
    c = man.frc(1.0)
    assert c.response_amplitude.max() == pytest.approx(ref.response_amplitude.max(), rel=0.05)
    assert np.all(c.amplitude_std >= 0) and np.median(c.amplitude_std) > 0
    # the fitted white noise reflects the noise in the data
    assert man.gp_quadrature_.kernel_.noise_level > 1e-8


def test_manifold_needs_two_frequencies(campaign):
    cfg, curves, *_ = campaign
    with pytest.raises(ManifoldError, match="2 or more frequencies"):
        fit_scurves(curves[:1])


def test_import_round_trips_scurves_exactly(tmp_path, campaign):
    cfg, curves, *_ = campaign
    path = tmp_path / "rig.csv"
    write_scurves_csv(path, curves)
    back = read_scurves_csv(path)
    assert len(back) == len(curves)
    a = training_data(curves)
    b = training_data(back)
    for u, v in zip(a, b):
        assert np.allclose(u, v, rtol=1e-12, atol=1e-15)


def test_cli_import_then_manifold(tmp_path, campaign):
    cfg, curves, *_ = campaign
    csv_path = tmp_path / "rig.csv"
    write_scurves_csv(csv_path, curves)
    h5 = tmp_path / "rig.h5"
    runner = CliRunner()
    res = runner.invoke(app, ["import", str(csv_path), "-o", str(h5)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["manifold", str(h5), "--force", "1.0", "--csv", str(tmp_path / "frc"),
                              "--plot", str(tmp_path / "m.png")])
    assert res.exit_code == 0, res.output
    assert_layout(h5)
    with h5py.File(h5) as f:
        assert f["frc/0"].attrs["force_amplitude"] == 1.0
        n = f["frc/0/frequency_hz"].shape[0]
        for name in ("response_amplitude", "stable", "amplitude_std"):
            assert f[f"frc/0/{name}"].shape == (n,)
        g = f["manifold"]
        assert g["force_amplitude"].shape == (g["response_amplitude"].shape[0], g["frequency_hz"].shape[0])
        assert g["force_std"].shape == g["force_amplitude"].shape
        fold = f["manifold/fold_curve"]
        assert fold["frequency_hz"].shape == fold["force_amplitude"].shape == fold["kind"].shape
    assert (tmp_path / "frc" / "frc_0_1N.csv").exists()
    assert (tmp_path / "m.png").stat().st_size > 20_000


BAD_ROWS = {
    "not a number": ("83.0,1e-4,abc,90.0\n", "rig.csv:3: force_amplitude: 'abc' is not a number"),
    "short row": ("83.0,1e-4,1.0\n", "rig.csv:3: 3 fields, the header has 4"),
    "negative amplitude": ("83.0,-1e-4,1.0,90.0\n", "rig.csv:3: response_amplitude: must be positive"),
}


@pytest.mark.parametrize("case", sorted(BAD_ROWS))
def test_import_bad_row_names_the_line(tmp_path, case):
    row, expected = BAD_ROWS[case]
    path = tmp_path / "rig.csv"
    path.write_text("frequency_hz,response_amplitude,force_amplitude,phase_lag_deg\n82.0,1e-4,1.0,90.0\n" + row)
    out = tmp_path / "rig.h5"
    res = CliRunner().invoke(app, ["import", str(path), "-o", str(out)])
    assert res.exit_code == 2
    assert expected in res.output and len(res.output.strip().splitlines()) == 1
    assert not out.exists()


def test_manifold_refuses_to_mix_strategies(tmp_path, campaign):
    cfg, curves, *_ = campaign
    from cbc_cli.store import ResultsWriter

    path = tmp_path / "mixed.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    other = [get_swept(cfg, f) for f in (76.0, 77.0)]
    for i, s in enumerate(curves[:3] + other):
        writer.commit(i, s)
    res = CliRunner().invoke(app, ["manifold", str(path), "--force", "1.0"])
    assert res.exit_code == 2 and "several strategies (stepped, swept)" in res.output
    res = CliRunner().invoke(app, ["manifold", str(path), "--force", "9.0", "--strategy", "stepped"])
    assert "several strategies" not in res.output


def get_swept(cfg, frequency):
    from cbc_cli.strategies import get

    return get("swept").run(cfg.with_strategy("swept", amplitude_stop=2e-4), frequency)


# ----------------------------------------------------------------------------- the GP itself


def _toy(n=80, seed=3):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.0, 1.0, (n, 2))
    y = np.sin(3 * z[:, 0]) + z[:, 1] ** 2 + 1e-3 * rng.standard_normal(n)
    return z, y


def test_gaussian_process_is_scikit_learns_regression_with_the_same_kernel():
    """Two implementations of one GP: cbc_cli's (mean at points, on a tensor grid, gradient, std)
    against scikit-learn's GaussianProcessRegressor with the same fixed kernel and normalize_y."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    from cbc_cli.manifold import GaussianProcess, Kernel

    z, y = _toy()
    kernel = Kernel(np.log([2.0, 0.4, 0.7, 1e-5]))
    ours = GaussianProcess(kernel).fit(z, y)
    ref_kernel = ConstantKernel(2.0) * RBF([0.4, 0.7]) + WhiteKernel(1e-5)
    ref = GaussianProcessRegressor(ref_kernel, optimizer=None, normalize_y=True, alpha=1e-10).fit(z, y)
    q = np.random.default_rng(4).uniform(0.0, 1.0, (200, 2))
    mean, std = ref.predict(q, return_std=True)
    # both solve the same system: agreement to the rounding of a 1e10-conditioned solve
    assert np.allclose(ours.mean(q), mean, rtol=1e-7, atol=1e-7)
    assert np.allclose(ours.std(q), std, rtol=1e-5, atol=1e-7)
    a, b = np.linspace(0, 1, 7), np.linspace(0, 1, 5)
    A, B = np.meshgrid(a, b)
    assert np.allclose(ours.mean_grid(a, b), ours.mean(np.column_stack([A.ravel(), B.ravel()])).reshape(5, 7),
                       rtol=1e-10, atol=1e-10)
    _, grad = ours.mean(q, gradient=True)
    h = 1e-4   # central differences: error O(h^2) ~ 1e-8 of the gradient's scale
    for d in (0, 1):
        step = np.zeros(2)
        step[d] = h
        fd = (ours.mean(q + step) - ours.mean(q - step)) / (2 * h)
        assert np.allclose(grad[:, d], fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


def test_optimised_kernel_reaches_scikit_learns_likelihood_optimum():
    """The hand-written likelihood gradient reaches (or beats) the optimum scikit-learn's optimiser
    finds on the same data from the same start, bounds and restarts."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    from cbc_cli.manifold import _optimised_kernel

    z, y = _toy(120)
    ref_kernel = ConstantKernel(1.0, (1e-3, 1e4)) * RBF([0.5, 0.5], (1e-2, 1e2)) + WhiteKernel(1e-6, (1e-9, 1e-1))
    ref = GaussianProcessRegressor(ref_kernel, normalize_y=True, n_restarts_optimizer=1, random_state=0).fit(z, y)
    ours = _optimised_kernel(np.log([1.0, 0.5, 0.5, 1e-6]), z, y, restarts=1, seed=0)
    lml_ours = ref.log_marginal_likelihood(ours.theta)
    assert lml_ours >= ref.log_marginal_likelihood_value_ - 1e-3 * abs(ref.log_marginal_likelihood_value_)


def test_a_force_outside_the_measured_range_is_one_line(tmp_path, campaign):
    cfg, curves, *_ = campaign
    out = tmp_path / "m.h5"
    writer = ResultsWriter(out, cfg.to_yaml())
    for i, s in enumerate(curves):
        writer.commit(i, s)
    writer.finish()
    res = CliRunner().invoke(app, ["manifold", str(out), "--force", "50"])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1
    assert "no FRC at this level inside the measured S-curves" in res.output and "50 N" in res.output
