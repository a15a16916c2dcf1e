"""The campaign, one door (issue 42): `run_campaign` from Python gives the same points as `cbc run`
(the same config and seed: the simulated rig is deterministic, so the datasets agree bit for bit),
its Outcome says what happened, and `cbc run` is a face over it (its lines and exit codes are the
Outcome's). The lines are compared with those the CLI printed before the campaign moved out of it
(recorded from that version's `cbc run`, times and paths masked)."""

import re

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli.campaign import Outcome, run_campaign
from cbc_cli.cli import app
from cbc_cli.config import parse_config, safe_load
from cbc_cli.errors import InputError

from .helpers import CONFIGS, assert_layout

runner = CliRunner()


def _small_stepped():
    """The shipped stepped config over a shorter amplitude range (accuracy is not the point)."""
    data = safe_load((CONFIGS / "beam-cubic-stepped.yaml").read_text())
    data["strategy"]["amplitude_stop"] = 2.0e-4
    data["experiment"]["frequencies"] = [80.0, 83.25]
    data.pop("output", None)
    return data


def _datasets(path, group):
    with h5py.File(path, "r") as f:
        g = f[group]
        return {k: g[k][()] for k in g if isinstance(g[k], h5py.Dataset)}


def _same(a, b, skip=("time",)):
    assert set(a) == set(b)
    for k in a:
        if k not in skip:
            assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.fixture(scope="module")
def stepped_pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("stepped")
    data = _small_stepped()
    (d / "c.yaml").write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["run", str(d / "c.yaml"), "-o", str(d / "cli.h5"), "--quiet", "--workers", "1"])
    outcome = run_campaign(parse_config(data), d / "py.h5", workers=1)
    return res, outcome, d


def test_run_campaign_gives_cbc_runs_points_for_scurves(stepped_pair):
    res, outcome, d = stepped_pair
    assert res.exit_code == 0, res.output
    assert isinstance(outcome, Outcome) and outcome.status == "complete" and outcome.exit_code == 0
    assert outcome.kind == "scurves" and outcome.statuses == {0: "complete", 1: "complete"}
    assert_layout(d / "cli.h5", d / "py.h5")
    for i in (0, 1):
        _same(_datasets(d / "cli.h5", f"scurves/{i}"), _datasets(d / "py.h5", f"scurves/{i}"))
    points = sum(len(_datasets(d / "py.h5", f"scurves/{i}")["force_amplitude"]) for i in (0, 1))
    assert outcome.points == points and outcome.rig_time_s > 0


def test_run_campaign_gives_cbc_runs_fold_curve(tmp_path):
    data = safe_load((CONFIGS / "duffing-folds.yaml").read_text())
    data.pop("output", None)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["run", str(tmp_path / "c.yaml"), "-o", str(tmp_path / "cli.h5"), "--quiet"])
    outcome = run_campaign(parse_config(data), tmp_path / "py.h5")
    assert res.exit_code == 0 and outcome.status == "complete" and outcome.kind == "folds"
    cli, py = _datasets(tmp_path / "cli.h5", "folds/0"), _datasets(tmp_path / "py.h5", "folds/0")
    _same(cli, py)
    _same(_datasets(tmp_path / "cli.h5", "scurves/0"), _datasets(tmp_path / "py.h5", "scurves/0"))
    assert outcome.points == len(py["frequency_hz"]) and outcome.statuses == {"folds/0": "complete"}
    # the line cbc run ends with is the Outcome's, and the one the CLI printed before the move:
    # "duffing-folds: fold curve -> FILE: 11 upper and 11 lower fold points, cusp at 64.609 Hz and
    # 0.7957 N; 38.0 s of rig time, wall 1.16 s"
    line = res.output.strip().splitlines()[-1]
    assert re.fullmatch(r"duffing-folds: fold curve -> \S+cli\.h5: 11 upper and 11 lower fold points, cusp at "
                        r"64\.609 Hz and 0\.7957 N; 38\.0 s of rig time, wall \d+\.\d\d s", line), line
    assert abs(outcome.rig_time_s - 38.0) < 0.05


def test_an_existing_file_needs_force_or_resume_and_a_complete_curve_has_nothing_to_resume(stepped_pair, tmp_path):
    _, _, d = stepped_pair
    cfg = parse_config(_small_stepped())
    before = (d / "py.h5").read_bytes()
    with pytest.raises(InputError, match="exists; use --force"):
        run_campaign(cfg, d / "py.h5")
    assert (d / "py.h5").read_bytes() == before                   # nothing written
    resumed = run_campaign(cfg, d / "py.h5", resume=True)
    assert resumed.status == "complete" and sorted(resumed.resumed) == [0, 1] and resumed.scurves == {}
    res = runner.invoke(app, ["run", str(d / "c.yaml"), "-o", str(d / "cli.h5"), "--quiet", "--resume"])
    assert res.exit_code == 0 and res.output.count("resumed") == 2, res.output


def test_the_cli_is_a_face_its_lines_are_the_outcomes(stepped_pair):
    """The summary table cbc run prints lists the Outcome's S-curves, statuses and points; a
    failure's closing lines are the Outcome's messages and its exit code the Outcome's."""
    res, outcome, _ = stepped_pair
    rows = [line for line in res.output.splitlines() if re.match(r"^│ \d ", line)]
    assert len(rows) == 2
    for row, (i, s) in zip(rows, sorted(outcome.all_scurves.items())):
        cells = [c.strip() for c in row.strip("│").split("│")]
        assert int(cells[0]) == i and cells[2] == s.status and int(cells[3]) == s.points
    # a curve campaign that cannot start: an amplifier that cannot deliver the force (160 N/V, 1 mV
    # limit: 0.16 N of the 1 N held), as test_arclength's no-orbit case
    failing = safe_load((CONFIGS / "beam-cubic-arclength.yaml").read_text())
    failing.pop("output", None)
    failing["rig"] = {"amplifier_gain": 160.0, "voltage_limit": 0.001}
    got = run_campaign(parse_config(failing), outcome.path.parent / "fail.h5")
    assert got.status == "failed" and got.exit_code == 1 and got.kind == "curve"
    assert "did not complete" in got.messages[-1] and "no orbit with forcing 1 N" in got.messages[-1]
    assert got.statuses == {"frc/0": "diverged"} and got.points == 0


def test_in_memory_the_same_scurves_without_a_file(stepped_pair):
    """out=None (as cbc compare and the paper's report run): the SCurve objects themselves, the
    same points as the file's, nothing written."""
    _, _, d = stepped_pair
    before = sorted(p.name for p in d.iterdir())
    got = run_campaign(parse_config(_small_stepped()), None, workers=1, warn=False)
    assert got.status == "complete" and got.path is None and sorted(got.scurves) == [0, 1]
    for i in (0, 1):
        stored = _datasets(d / "py.h5", f"scurves/{i}")
        assert np.array_equal(got.scurves[i].force_amplitude, stored["force_amplitude"])
        assert np.array_equal(got.scurves[i].response_harmonics, stored["response_harmonics"])
    assert sorted(p.name for p in d.iterdir()) == before
    with pytest.raises(InputError, match="need a results file"):
        run_campaign(parse_config(_small_stepped()), None, resume=True)
