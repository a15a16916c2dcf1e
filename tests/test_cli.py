"""The command line: cbc run writes a valid file; bad input gets one line, exit != 0, no output."""

import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.store import read_results

from .helpers import BEAM_STEPPED, CONFIGS, assert_layout, assert_plots

runner = CliRunner()

GOOD = BEAM_STEPPED


def write(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_run_writes_checked_results(tmp_path):
    cfg = write(tmp_path, GOOD)
    out = tmp_path / "out" / "r.h5"
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "complete" in res.output and "points" in res.output
    assert_layout(out)
    s = read_results(out).scurves[0]
    assert s.points == 10 and s.strategy == "stepped"


def test_run_refuses_to_overwrite_without_force(tmp_path):
    cfg = write(tmp_path, GOOD)
    out = tmp_path / "r.h5"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "--workers", "1"]).exit_code == 0
    stamp = out.stat().st_mtime_ns
    res = runner.invoke(app, ["run", str(cfg), "-o", str(out), "--workers", "1"])
    assert res.exit_code == 2 and "--force" in res.output
    assert out.stat().st_mtime_ns == stamp
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "--workers", "1", "--force"]).exit_code == 0


def test_validate_prints_resolved_defaults(tmp_path):
    res = runner.invoke(app, ["validate", str(write(tmp_path, GOOD))])
    assert res.exit_code == 0
    assert "lms_step: 0.001" in res.output  # the paper's 10/fs
    assert "tol_convergence: 2.0e-07" in res.output  # Table 3


BAD = {
    "unknown key": (GOOD.replace("amplitude_step:", "amplitude_stpe:"), "strategy.amplitude_stpe: unknown key (did you mean 'amplitude_step'?)"),
    "wrong type": (GOOD.replace("mass: 1.0", "mass: heavy"), "system.mass"),
    "zero mass": (GOOD.replace("mass: 1.0", "mass: 0.0"), "system.mass"),
    "negative stiffness": (GOOD.replace("natural_frequency: 78.3", "stiffness: -5.0"), "system.stiffness"),
    "nan": (GOOD.replace("damping_ratio: 0.0035", "damping_ratio: .nan"), "system.damping_ratio: must be a finite number"),
    "inf": (GOOD.replace("kd: 400.0", "kd: .inf"), "controller.kd: must be a finite number"),
    "unknown strategy": (GOOD.replace("type: stepped", "type: bisection"), "strategy.type: unknown strategy 'bisection'"),
    "unknown term": (GOOD.replace("polynomial_stiffness", "cubic_spring"), "system.nonlinearity[0].type: unknown term type 'cubic_spring'"),
    "stop below start": (GOOD.replace("amplitude_stop: 1.0e-4", "amplitude_stop: 1.0e-6"), "amplitude_stop (1e-06 m) must be greater than amplitude_start"),
    "sample rate": (GOOD.replace("frequencies: [83.25]", "frequencies: [83.25]\n  sample_rate: 1000.0"), "experiment.sample_rate: 1000 Hz cannot resolve harmonic 5 of 83.25 Hz"),
    "both stiffness forms": (GOOD.replace("natural_frequency: 78.3", "natural_frequency: 78.3\n  stiffness: 2.0e5"), "exactly one of natural_frequency"),
    "malformed yaml": ("system:\n  mass: [1.0\nstrategy: {}\n", "malformed YAML at line"),
    "python tag": ("!!python/object/apply:os.system ['echo hacked > HACKED']\n", "malformed YAML"),
    "empty": ("", "config file is empty"),
    "not a mapping": ("- 1\n- 2\n", "top level must be a mapping"),
}


@pytest.mark.parametrize("case", sorted(BAD))
@pytest.mark.parametrize("command", ["run", "validate"])
def test_bad_config_one_line_no_output(tmp_path, case, command):
    text, expected = BAD[case]
    cfg = write(tmp_path, text)
    out = tmp_path / "never.h5"
    args = [command, str(cfg)] + (["-o", str(out)] if command == "run" else [])
    os.chdir(tmp_path)
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("error: ") and expected in lines[0], lines[0]
    assert "Traceback" not in res.output
    assert not out.exists()
    assert not (tmp_path / "HACKED").exists()
    assert not (tmp_path / "results").exists()


def test_missing_config_file(tmp_path):
    res = runner.invoke(app, ["run", str(tmp_path / "nope.yaml")])
    assert res.exit_code == 2 and "config file not found" in res.output


def test_unwritable_output_reported_before_simulation(tmp_path):
    cfg = write(tmp_path, GOOD)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = runner.invoke(app, ["run", str(cfg), "-o", str(blocker / "sub" / "r.h5")])
    assert res.exit_code == 2 and "not writable" in res.output


@pytest.mark.parametrize("content", [b"", b"not hdf5 at all", None])
def test_plot_rejects_missing_or_corrupt_results(tmp_path, content):
    path = tmp_path / "r.h5"
    if content is not None:
        path.write_bytes(content)
    res = runner.invoke(app, ["plot", str(path), "-o", str(tmp_path / "p.png")])
    assert res.exit_code == 2
    assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "p.png").exists()


def test_plot_writes_png(tmp_path):
    cfg = write(tmp_path, GOOD)
    out = tmp_path / "r.h5"
    assert runner.invoke(app, ["run", str(cfg), "-o", str(out), "--workers", "1"]).exit_code == 0
    assert_plots(out, tmp_path / "p.png")


def test_console_script_and_shipped_configs_validate():
    # the console script once (its start-up is benchmarked); every shipped config through the same
    # command in-process (a process each cost 0.5 s)
    exe = os.path.join(os.path.dirname(sys.executable), "cbc")
    out = subprocess.run([exe, "validate", str(CONFIGS / "beam-cubic-stepped.yaml")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    for cfg in sorted(CONFIGS.glob("*.yaml")):
        res = runner.invoke(app, ["validate", str(cfg)])
        assert res.exit_code == 0 and ": valid" in res.output, (cfg, res.output)


@pytest.mark.parametrize("args", [["--help"], ["validate", str(CONFIGS / "beam-cubic-stepped.yaml")]])
def test_fast_commands_do_not_import_heavy_modules(args):
    # start-up speed is a property of what gets imported; timing itself is benchmarked
    code = ("import sys\nfrom cbc_cli.cli import app\ntry:\n    app(%r)\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numba', 'sklearn', 'h5py', 'matplotlib', 'dask', 'scipy') if m in sys.modules]\n"
            "print('HEAVY', heavy)\n") % (args,)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "HEAVY []" in out.stdout, out.stdout + out.stderr


def test_timings_are_printed_with_the_precision_they_have():
    from cbc_cli.results import duration_text

    assert [duration_text(s) for s in (25.34, 1.234, 0.26, 0.0042, 0.0213, 0.00038)] == [
        "25.3 s", "1.23 s", "0.26 s", "4.2 ms", "21 ms", "380 us"]
    assert duration_text(float("nan")) == "-"
