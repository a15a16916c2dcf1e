"""Configs and tools shared by the tests."""

from pathlib import Path

from cbc_cli.config import load_config, parse_config

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
# the layout checker of the repository's neighbour (beside CI's checkout only; tests that use
# it skip where it is absent): the project's own is `cbc check`
SHARED_CHECKER = ROOT.parent / "shared" / "tools" / "check_results.py"

BEAM_SYSTEM = {
    "mass": 1.0,
    "natural_frequency": 78.3,
    "damping_ratio": 0.0035,
    "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 3.0e11}}],
}


def beam_config(strategy="stepped", frequencies=(83.25,), system=None, experiment=None, **strategy_changes):
    """The paper's beam mode 3 with cubic stiffness (eq. 25), kd = 400, Table 3 defaults."""
    strat = {"type": strategy, "amplitude_start": 1e-5, "amplitude_stop": 5e-4, **strategy_changes}
    exp = {"frequencies": list(frequencies), "sample_rate": 10000.0, "harmonics": 5, **(experiment or {})}
    return parse_config({
        "name": f"beam-{strategy}",
        "system": system or BEAM_SYSTEM,
        "controller": {"kp": 0.0, "kd": 400.0},
        "strategy": strat,
        "experiment": exp,
    })


def linear_beam_config(frequency, **strategy_changes):
    system = {k: v for k, v in BEAM_SYSTEM.items() if k != "nonlinearity"}
    return beam_config("uncorrected", frequencies=(frequency,), system=system, **strategy_changes)


def shipped(name):
    return load_config(CONFIGS / f"{name}.yaml")


def assert_layout(*paths):
    """`cbc check` passes on each results file (the results layout, checked by the project)."""
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    res = CliRunner().invoke(app, ["check", *map(str, paths)])
    assert res.exit_code == 0, res.output
    assert all(line.startswith("ok: ") for line in res.output.strip().splitlines()), res.output


def assert_frc_file(path, strategy, curve):
    """A results file of one measured FRC at 1 N: `cbc check` passes, /frc/0 is the curve's
    (strategy, force, one phase lag per point) and /frc/0/folds holds the fold pair."""
    import h5py

    assert_layout(path)
    with h5py.File(path, "r") as f:
        g = f["frc/0"]
        assert g.attrs["strategy"] == strategy and g.attrs["force_amplitude"] == 1.0
        assert g["phase_lag_deg"].shape == (curve.points,) and g["folds/frequency_hz"].shape == (2,)


def assert_plots(results, png, *options):
    """`cbc plot RESULTS -o PNG OPTIONS` exits 0 and writes a PNG of more than 10 kB."""
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    res = CliRunner().invoke(app, ["plot", str(results), "-o", str(png), *options])
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000


def shared_checker_output(path):
    """(returncode, stdout) of the shared layout checker on a file; skips the test without it."""
    import subprocess
    import sys

    import pytest

    if not SHARED_CHECKER.exists():
        pytest.skip(f"the shared layout checker is not beside this clone ({SHARED_CHECKER})")
    out = subprocess.run([sys.executable, str(SHARED_CHECKER), str(path)], capture_output=True, text=True)
    return out.returncode, out.stdout + out.stderr


# the beam cubic under stepped CBC at 83.25 Hz, Table 3 (a config as a user writes it)
BEAM_STEPPED = """\
system:
  mass: 1.0
  natural_frequency: 78.3
  damping_ratio: 0.0035
  nonlinearity:
    - {type: polynomial_stiffness, coefficients: {3: 3.0e11}}
controller: {kp: 0.0, kd: 400.0}
strategy:
  type: stepped
  amplitude_start: 1.0e-5
  amplitude_stop: 1.0e-4
  amplitude_step: 1.0e-5
experiment:
  frequencies: [83.25]
"""


def run_config(tmp_path, data, name="out"):
    """`cbc run` of a config given as a dict (written to tmp_path/NAME.yaml), output NAME.h5:
    (the CliRunner result, the output path)."""
    import yaml
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    path, out = tmp_path / f"{name}.yaml", tmp_path / f"{name}.h5"
    path.write_text(yaml.safe_dump(data))
    return CliRunner().invoke(app, ["run", str(path), "-o", str(out)]), out


class served_target:
    """`cbc target serve CONFIG --port 0` in a subprocess on loopback, for a with-block: yields
    "127.0.0.1:PORT" once it listens, and ends it (SIGTERM, then SIGKILL) on the way out."""

    def __init__(self, config_path, pace=5.0, *extra, timeout=60.0):
        self.args = [str(config_path), "--host", "127.0.0.1", "--port", "0", "--pace", str(pace), *map(str, extra)]
        self.timeout = timeout

    def __enter__(self):
        import re
        import subprocess
        import sys

        cbc = Path(sys.executable).parent / "cbc"
        self.proc = subprocess.Popen([str(cbc), "target", "serve", *self.args], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        import threading

        timer = threading.Timer(self.timeout, self.proc.kill)   # a target that never listens is ended
        timer.start()
        line = self.proc.stdout.readline()
        timer.cancel()
        if not line.startswith("listening on "):
            self.proc.kill()
            raise RuntimeError(f"cbc target serve did not start: {line!r} {self.proc.stderr.read()[-2000:]}")
        self.line = line.strip()
        served_target.last = self
        self.address = re.match(r"listening on (\S+) ", line).group(1)
        return self.address

    def __exit__(self, *exc):
        import subprocess

        self.proc.terminate()
        try:
            self.returncode = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.returncode = self.proc.wait()
