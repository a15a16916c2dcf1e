"""`cbc check`: the project's own layout checker. Every departure from the results layout is
one line naming the group or dataset; clean files pass; missing and foreign files exit 2."""

import shutil

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app

from .helpers import assert_layout, beam_config, shared_checker_output

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A run with sweeps, a manifold and its FRCs; a harmonic-balance reference with an FRC."""
    tmp = tmp_path_factory.mktemp("check")
    cfg = beam_config("offline", frequencies=(80.0, 82.0, 84.0), amplitude_stop=3e-4, amplitude_step=3e-5)
    path = tmp / "c.yaml"
    path.write_text(cfg.to_yaml())
    run = tmp / "run.h5"
    for args in (["run", str(path), "-o", str(run), "--workers", "1", "--quiet"],
                 ["sweep", str(path), "--force", "0.5", "--rate", "1.0", "-o", str(run)],
                 ["manifold", str(run), "--force", "0.5"],
                 ["reference", str(path), "-o", str(tmp / "ref.h5"), "--points", "20", "--force", "0.5",
                  "--harmonics", "5"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
    return {"run": run, "reference": tmp / "ref.h5"}


def test_clean_files_pass(files):
    assert_layout(files["run"], files["reference"])
    res = runner.invoke(app, ["check", str(files["run"])])
    assert "3 S-curve(s)" in res.output and "sweeps down+up" in res.output and "1 FRC(s)" in res.output


def add_backbone(f):
    g = f.create_group("backbone")
    for k, v in dict(strategy="backbone", status="complete", experiment_time_s=1.0, wall_time_s=0.1).items():
        g.attrs[k] = v
    x = np.zeros((4, 11))
    x[:, 1] = [1e-4, 2e-4, 3e-4, 4e-4]
    for name in ("frequency_hz", "force_amplitude", "phase_lag_deg", "time"):
        g[name] = np.arange(1.0, 5.0)
    g["response_amplitude"] = x[:, 1]
    g["response_harmonics"] = x
    return g


def replace(f, name, value):
    del f[name]
    f[name] = value


# (mutation, the line expected to name it[, departures]); one departure unless said
DEPARTURES = {
    "root attribute": (lambda f: f.attrs.__delitem__("created"), "/: attribute 'created' missing"),
    "stored config": (lambda f: f.attrs.__setitem__("config", "system: {mass: -1}"),
                      "/: attribute 'config' is not a valid config"),
    "top-level name": (lambda f: f.create_group("stuff"), "/: 'stuff' is not part of the layout"),
    "status": (lambda f: f["scurves/0"].attrs.__setitem__("status", "done"),
               "/scurves/0: attribute 'status' is 'done'"),
    "frequency": (lambda f: f["scurves/1"].attrs.__delitem__("frequency_hz"),
                  "/scurves/1: attribute 'frequency_hz' missing"),
    "group name": (lambda f: f["scurves"].move("2", "two"), "/scurves/two: group names are 0, 1, 2"),
    "time order": (lambda f: replace(f, "scurves/0/time", f["scurves/0/time"][()][::-1]),
                   "/scurves/0/time: not non-decreasing"),
    "rows": (lambda f: replace(f, "scurves/0/reference_amplitude", f["scurves/0/reference_amplitude"][()][:-1]),
             "/scurves/0/reference_amplitude: "),
    "harmonics width": (lambda f: (replace(f, "scurves/0/response_harmonics", f["scurves/0/response_harmonics"][()][:, :9]),
                                   replace(f, "scurves/0/force_harmonics", f["scurves/0/force_harmonics"][()][:, :9]),
                                   replace(f, "scurves/0/invasiveness",
                                           np.maximum(np.abs(f["scurves/0/force_harmonics"][()][:, 0]),
                                                      np.hypot(f["scurves/0/force_harmonics"][()][:, 3:9:2],
                                                               f["scurves/0/force_harmonics"][()][:, 4:9:2]).max(axis=1)))),
                        "/scurves/0/response_harmonics: 9 columns, want 2H+1 = 11", 2),  # and force_harmonics
    "amplitude": (lambda f: replace(f, "scurves/1/response_amplitude", 1.01 * f["scurves/1/response_amplitude"][()]),
                  "/scurves/1: response_amplitude is not hypot"),
    "invasiveness": (lambda f: replace(f, "scurves/1/invasiveness", 2 * f["scurves/1/invasiveness"][()]),
                     "/scurves/1: invasiveness is not max|F_nf|"),
    "unknown dataset": (lambda f: f["scurves/0"].create_dataset("foo", data=[1.0]),
                        "/scurves/0: 'foo' is not part of the layout"),
    "offline corrections": (lambda f: f["scurves/2"].__delitem__("corrections"),
                            "/scurves/2: dataset 'corrections' missing"),
    "history": (lambda f: f["scurves/0/history"].__delitem__("time"), "/scurves/0/history: dataset 'time' missing"),
    "sweep direction": (lambda f: replace(f, "sweeps/up/frequency_hz", f["sweeps/up/frequency_hz"][()][::-1]),
                        "/sweeps/up/frequency_hz: does not sweep up"),
    "sweep attribute": (lambda f: f["sweeps/down"].attrs.__delitem__("rate_hz_per_s"),
                        "/sweeps/down: attribute 'rate_hz_per_s' missing"),
    "frc dataset": (lambda f: f["frc/0"].__delitem__("stable"), "/frc/0: dataset 'stable' missing"),
    "frc force": (lambda f: f["frc/0"].attrs.__setitem__("force_amplitude", -1.0),
                  "/frc/0: attribute 'force_amplitude' = -1 must be finite and > 0"),
    "manifold shape": (lambda f: replace(f, "manifold/force_std", f["manifold/force_std"][()][:-1]),
                       "/manifold/force_std: shape"),
    "fold curve": (lambda f: replace(f, "manifold/fold_curve/force_amplitude",
                                     f["manifold/fold_curve/force_amplitude"][()][:-1]),
                   "/manifold/fold_curve/force_amplitude: "),
    "fold kind": (lambda f: replace(f, "manifold/fold_curve/kind", np.full(f["manifold/fold_curve/kind"].shape, 2)),
                  "/manifold/fold_curve/kind: values other than +1 and -1"),
    "backbone dataset": (lambda f: add_backbone(f).__delitem__("phase_lag_deg"),
                         "/backbone: dataset 'phase_lag_deg' missing"),
    "backbone attribute": (lambda f: add_backbone(f).attrs.__delitem__("strategy"),
                           "/backbone: attribute 'strategy' missing"),
}


def mutated(files, tmp_path, case):
    path = tmp_path / f"{case.replace(' ', '_')}.h5"
    shutil.copyfile(files["run"], path)
    with h5py.File(path, "r+") as f:
        DEPARTURES[case][0](f)
    return path


@pytest.mark.parametrize("case", sorted(DEPARTURES))
def test_each_departure_is_one_line_naming_it(files, tmp_path, case):
    path = mutated(files, tmp_path, case)
    res = runner.invoke(app, ["check", str(path)])
    lines = res.output.strip().splitlines()
    expected = DEPARTURES[case][1]
    count = DEPARTURES[case][2] if len(DEPARTURES[case]) > 2 else 1
    assert res.exit_code == 1, res.output
    assert len(lines) == count and all(line.startswith(f"{path}: ") for line in lines), res.output
    assert any(expected in line for line in lines), res.output


@pytest.mark.parametrize("case", sorted(DEPARTURES))
def test_cbc_check_finds_whatever_the_shared_checker_finds(files, tmp_path, case):
    path = mutated(files, tmp_path, case)
    code, out = shared_checker_output(path)
    if code != 0:
        assert runner.invoke(app, ["check", str(path)]).exit_code == 1, out


def test_shared_checker_accepts_the_clean_files(files):
    for path in files.values():
        code, out = shared_checker_output(path)
        assert code == 0, out


def foreign(path):
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)


@pytest.mark.parametrize("make,expected", [
    (None, "results file not found"),
    (lambda p: p.write_text("frequency_hz\n1\n"), "not a readable HDF5 file"),
    (foreign, "not a cbc_cli results file"),
])
def test_missing_non_hdf5_and_foreign_files_are_one_line_exit_2(tmp_path, make, expected):
    path = tmp_path / "x.h5"
    if make:
        make(path)
    res = runner.invoke(app, ["check", str(path)])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1 and expected in res.output, res.output


def test_several_files_exit_with_the_worst(files, tmp_path):
    bad = mutated(files, tmp_path, "status")
    res = runner.invoke(app, ["check", str(files["run"]), str(bad)])
    assert res.exit_code == 1 and res.output.startswith("ok: ")
