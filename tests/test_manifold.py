"""Response manifold and FRCs against the harmonic-balance model (beam cubic, 16 S-curves)."""

import math
import subprocess
import sys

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
    assert man.gp_quadrature_.kernel_.k2.noise_level > 1e-8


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
        assert f["folds/frequency_hz"].shape == f["folds/force_amplitude"].shape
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
