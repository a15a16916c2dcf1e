"""Running on a real-time target: `cbc target serve` (protocol v3 on loopback), the remote rig,
`cbc run --target`, `cbc target probe`, and the bad input of a target (issue: real-time target).

Every target here is a subprocess on 127.0.0.1 with a free port pair (--port 0), paced at 5x
real time, ended by the fixture; every request has a timeout."""

import json
import math
import socket
import struct
import threading
import time

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import parse_config
from cbc_cli.reference.harmonic_balance import Model, scurve
from cbc_cli.rig import protocol as p
from cbc_cli.rig.base import RigError
from cbc_cli.rig.client import Client as Link, TargetRefused
from cbc_cli.rig.remote import STREAMED
from cbc_cli.strategies import get, get_curve

from .helpers import assert_layout, served_target, shipped

runner = CliRunner()
PACE = 5.0

# a held-out beam (not the shipped one the strategies were tuned on): another frequency, damping,
# cubic and excitation frequency, with a fold in its S-curve (the backbone passes 80 Hz at 4.5e-4 m)
HELD_OUT = {
    "name": "held-out-beam",
    "system": {"mass": 1.0, "natural_frequency": 75.0, "damping_ratio": 0.004,
               "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 2.0e11}}]},
    "controller": {"kp": 0.0, "kd": 400.0},
    "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 5e-4, "amplitude_step": 1e-5},
    "experiment": {"frequencies": [80.0], "sample_rate": 10000.0, "harmonics": 5},
}


def frc_forcing_errors(config, curve):
    """|F_HB(f, X_f) / F0 - 1| at every measured point of an FRC (test_arclength's score)."""
    from cbc_cli.reference.harmonic_balance import scurve_force

    model = Model.from_config(config)
    hb = np.array([scurve_force(model, f, [x])[0] for f, x in zip(curve.frequency_hz, curve.response_amplitude)])
    return np.abs(hb / curve.set_force - 1.0)


def force_errors(config, s):
    """|F_f / F_model - 1| at each identified X_f; the model is harmonic balance."""
    ref = scurve(Model.from_config(config), s.frequency_hz, s.response_amplitude)
    return np.abs(s.force_amplitude / ref.force_amplitude - 1.0)


@pytest.fixture(scope="module")
def held_out(tmp_path_factory):
    path = tmp_path_factory.mktemp("target") / "held-out.yaml"
    path.write_text(yaml.safe_dump(HELD_OUT))
    server = served_target(path, PACE)
    address = server.__enter__()
    yield parse_config(HELD_OUT), path, address, server
    server.__exit__(None, None, None)


def test_serve_prints_its_line_and_probe_lists_the_design_parameters(held_out):
    cfg, _, address, server = held_out
    assert server.line == f"listening on {address} (helic-v3, 10000 Hz, pace 5)"
    res = runner.invoke(app, ["target", "probe", address, "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["status"]["version"] == 3 and info["status"]["sample_rate"] == 10000.0
    params = {q["name"]: (q["type"], q["count"], q["writable"]) for q in info["parameters"]}
    # docs/real-rig.md: the names and types of cbc target serve's parameters
    want = {"freq": ("f", 1), "target_coeffs": ("f", 33), "forcing_coeffs": ("f", 33), "ctrl_kp": ("f", 1),
            "ctrl_kd": ("f", 1), "arm": ("I", 1), "safety": ("I", 1), "diag_reset": ("I", 1), "overruns": ("I", 1),
            "tick_timeouts": ("I", 1), "clock_jitter": ("I", 1), "loop_time_max": ("I", 1),
            "records_dropped": ("I", 1), "trip_displacement": ("f", 1), "lms_mu": ("f", 1), "lms_reset": ("I", 1)}
    for name, (kind, count) in want.items():
        assert params[name][:2] == (kind, count), name
    assert not params["safety"][2] and not params["overruns"][2] and params["freq"][2]
    assert [(s["name"], s["unit"]) for s in info["sources"]] == [
        ("x", "m"), ("v", "m/s"), ("f", "N"), ("target", "m"), ("out", "N"), ("phase", "turns"),
        ("cmd_epoch", "count")]
    text = runner.invoke(app, ["target", "probe", address]).output
    assert "helic-v3 (version 3)" in text and "target_coeffs" in text


def test_parameters_by_name_and_the_protocols_error_codes(held_out):
    link = Link(*held_out[2].split(":"), timeout=2.0)
    try:
        link.set("freq", 79.5)
        assert link.get("freq") == pytest.approx(79.5)       # applied at the next tick
        codes = {}
        for what, call in {"nan": lambda: link.set("freq", math.nan),
                           "freq >= fs/2": lambda: link.set("freq", 5000.0),
                           "gain beyond --max-gain": lambda: link.set("ctrl_kd", 1e7),
                           "read-only": lambda: link.set("safety", 0)}.items():
            with pytest.raises(TargetRefused) as exc:
                call()
            codes[what] = exc.value.code
        assert codes == {"nan": 6, "freq >= fs/2": 6, "gain beyond --max-gain": 6, "read-only": 5}
        with pytest.raises(TargetRefused, match="error 3"):
            link.request(p.GET_PAR, struct.pack("<H", 999))
        with pytest.raises(TargetRefused, match="error 2"):
            link.request(42)
        with pytest.raises(TargetRefused, match="error 4"):
            link.request(p.GET_PARAMS, b"\0\0\0")
        assert link.get("freq") == pytest.approx(79.5)       # refused writes changed nothing
    finally:
        link.close()


def test_open_loop_forced_response_is_the_closed_form(tmp_path):
    """The target's plant and stream against the linear oscillator's steady state: forcing
    F sin(w t) held per sample (zero-order hold: F sinc(w dt/2), half a sample late), controller
    gains zero, so X = F sinc / |k - m w^2 + i c w| (closed form)."""
    m, fn, zeta, f, force = 1.0, 60.0, 0.05, 57.0, 0.3
    data = {**HELD_OUT, "system": {"mass": m, "natural_frequency": fn, "damping_ratio": zeta, "nonlinearity": []}}
    path = tmp_path / "linear.yaml"
    path.write_text(yaml.safe_dump(data))
    with served_target(path, 20.0) as address:
        link = Link(*address.split(":"), timeout=2.0)
        stream = link.stream(STREAMED)
        try:
            link.set("freq", f)
            series = np.zeros(33)
            series[17] = force          # b1: F sin
            link.set("forcing_coeffs", series)
            link.set("arm", 1)
            w, k, c = 2 * math.pi * f, m * (2 * math.pi * fn) ** 2, 2 * zeta * m * 2 * math.pi * fn
            settle = 12.0 / (zeta * 2 * math.pi * fn)       # 12 decay times: e^-12 of the transient left
            t_end = time.monotonic() + settle / 20.0 + 0.2
            blocks = []
            while time.monotonic() < t_end:
                blocks += stream.take(1.0)
        finally:
            stream.close()
            link.close()
    recs = np.concatenate([r for _, r in blocks])
    last = recs[-4000:]                      # the last 0.4 s: ~23 periods at steady state
    theta = 2 * math.pi * last[:, 2]
    basis = np.column_stack([np.sin(theta), np.cos(theta)])
    coef = np.linalg.lstsq(basis, last[:, 0], rcond=None)[0]
    delta = w * 1e-4
    expected = force * math.sin(delta / 2) / (delta / 2) / abs(complex(k - m * w * w, c * w))
    # float32 records and a finite settle: 1e-4 relative (the transient left is e^-12)
    assert math.hypot(*coef) == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("strategy, median, worst", [("stepped", 0.005, 0.02), ("offline", 0.002, 0.01)])
def test_held_out_scurve_through_the_target_within_the_in_process_bars(held_out, strategy, median, worst):
    # the bars against harmonic balance, met by the in-process rig and by the wire alike
    cfg, _, address, _ = held_out
    cfg = cfg.with_strategy(strategy)
    inproc = get(strategy).run(cfg, 80.0)
    wire = get(strategy).run(cfg.with_target(address), 80.0)
    assert wire.status == "complete", wire.message
    assert wire.points == inproc.points == 50
    for s in (inproc, wire):
        err = force_errors(cfg, s)
        assert np.median(err) <= median and err.max() <= worst, (s is wire, np.median(err), err.max())
    assert wire.lost_packets == 0 and wire.recaptured_periods == 0
    # the free-running target costs rig time between a period's end and the next command's landing:
    # 0.3-1 period a point at pace 5 (benchmarks/RESULTS.md); a bound against a stall, not a timing
    assert wire.experiment_time_s <= 1.5 * inproc.experiment_time_s


def test_six_mode_rig_with_vibrometer_noise_through_the_target(tmp_path):
    cfg = shipped("beam-six-modes-rig")
    path = tmp_path / "six.yaml"
    path.write_text(cfg.to_yaml())
    with served_target(path, PACE) as address:
        s = get("stepped").run(cfg.with_target(address), 83.25)
    assert s.status == "complete" and s.points == 50, s.message
    err = force_errors(cfg, s)
    assert np.median(err) <= 0.02 and err.max() <= 0.10     # the bars (the in-process rig's)


def test_cbc_run_target_writes_the_layout_with_the_link_attributes(held_out, tmp_path):
    cfg, path, address, _ = held_out
    short = {**HELD_OUT, "strategy": {**HELD_OUT["strategy"], "amplitude_stop": 1e-4}}
    cpath, out = tmp_path / "short.yaml", tmp_path / "short.h5"
    cpath.write_text(yaml.safe_dump(short))
    res = runner.invoke(app, ["run", str(cpath), "--target", address, "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert_layout(out)
    with h5py.File(out, "r") as f:
        assert f.attrs["rig"] == f"helic-v3://{address}"
        g = f["scurves/0"]
        assert g.attrs["lost_packets"] == 0 and g.attrs["recaptured_periods"] == 0
        assert g["force_amplitude"].shape == (10,)
    # the target was left safe: disarmed, forcing and reference zeroed (read back by a new client)
    link = Link(*address.split(":"), timeout=2.0)
    try:
        assert link.get("arm") == 0 and not any(link.get("forcing_coeffs")) and not any(link.get("target_coeffs"))
        assert link.get("ctrl_kd") == 0.0 and link.get("freq") == 0.0
    finally:
        link.close()


def _through_target(tmp_path, cfg):
    """cfg's curve strategy run through `cbc target serve` of cfg itself."""
    path = tmp_path / "beam.yaml"
    path.write_text(cfg.to_yaml())
    with served_target(path, PACE) as address:
        return get_curve(cfg.strategy.type).run(cfg.with_target(address))


def _scored(cfg, curve):
    """The curve complete and scored as in-process: the model's forcing at each measured (f, X_f)
    against the force held (test_arclength / test_pll's bars: 0.5 % median, 2 % max)."""
    assert curve.status == "complete", curve.message
    err = frc_forcing_errors(cfg, curve)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (curve.strategy, np.median(err), err.max())


@pytest.mark.slow   # 13 s: make bench runs it (make test keeps under 10 minutes on a cold cache)
def test_arclength_frc_through_the_target(tmp_path):
    cfg = shipped("beam-cubic-arclength")
    arc = _through_target(tmp_path, cfg)
    _scored(cfg, arc)
    assert len(arc.folds["frequency_hz"]) == 2


def test_pll_locks_through_the_target_below_the_fold(tmp_path):
    # the host-side lock on its stable lower branch (10-60 deg); the whole FRC is the slow test below
    cfg = shipped("beam-cubic-pll").with_strategy("pll", phase_stop=60.0)
    locked = _through_target(tmp_path, cfg)
    _scored(cfg, locked)
    assert locked.points == 26


@pytest.mark.slow
def test_pll_frc_through_the_target(tmp_path):
    """The shipped PLL FRC, 10 to 170 deg by 2, through both folds. Slow (make bench's machine
    time) and sensitive to the host's timing: the host lock failed about one run in seven here."""
    cfg = shipped("beam-cubic-pll")
    locked = _through_target(tmp_path, cfg)
    _scored(cfg, locked)
    assert locked.points == 81 and (~locked.stable).sum() >= 10   # in-process: 81 points, 37 unstable


# ----------------------------------------------------------------------------- bad input


def test_a_target_that_does_not_answer_is_one_line_and_nothing_is_written(tmp_path):
    with socket.socket() as s:          # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path, out = tmp_path / "c.yaml", tmp_path / "c.h5"
    path.write_text(yaml.safe_dump(HELD_OUT))
    res = runner.invoke(app, ["run", str(path), "--target", f"127.0.0.1:{port}", "-o", str(out)])
    assert res.exit_code == 2 and not out.exists()
    line = res.output.strip()
    assert line.count("\n") == 0 and f"127.0.0.1:{port}" in line and "Traceback" not in line
    res = runner.invoke(app, ["run", str(path), "--target", "nohost", "-o", str(out)])
    assert res.exit_code == 2 and "HOST:PORT" in res.output and not out.exists()


class _FakeServer:
    """A TCP server on 127.0.0.1 answering each connection with fixed bytes, for a with-block."""

    def __init__(self, answer: bytes):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.sock.settimeout(5.0)
        self.answer = answer
        self.address = f"127.0.0.1:{self.sock.getsockname()[1]}"

    def _serve(self):
        try:
            conn, _ = self.sock.accept()
            conn.recv(64)
            conn.sendall(self.answer)
            time.sleep(0.5)
            conn.close()
        except OSError:
            pass

    def __enter__(self):
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()
        return self.address

    def __exit__(self, *exc):
        self.sock.close()
        self.thread.join(timeout=5.0)


@pytest.mark.parametrize("answer, says", [
    (b"HTTP/1.1 400 Bad Request\r\n\r\n", "not a helic-daq target"),
    (p.encode_frame(p.STATUS_MSG, 1, p.Status(2, 0, 0, 8000.0, 5).encode()), "protocol version 2"),
])
def test_another_protocol_or_version_is_named(tmp_path, answer, says):
    path, out = tmp_path / "c.yaml", tmp_path / "c.h5"
    path.write_text(yaml.safe_dump(HELD_OUT))
    with _FakeServer(answer) as address:
        res = runner.invoke(app, ["run", str(path), "--target", address, "-o", str(out)])
    assert res.exit_code == 2 and says in res.output and address in res.output, res.output
    assert not out.exists()


def test_a_plain_device_without_lms_runs_stepped_with_the_hosts_cancellation(tmp_path):
    """A target without lms_mu (helic-daq has no LMS on the target): stepped CBC cancels the
    reference's higher harmonics from the host, period by period (harmonic_cancellation: host, the
    default there). Against harmonic balance: the issue's stepped bars, 0.5 % median / 2 % max."""
    path, out = tmp_path / "c.yaml", tmp_path / "c.h5"
    short = {**HELD_OUT, "strategy": {**HELD_OUT["strategy"], "amplitude_stop": 3e-4, "amplitude_step": 2e-5}}
    path.write_text(yaml.safe_dump(short))
    with served_target(path, PACE, "--no-lms") as address:
        res = runner.invoke(app, ["run", str(path), "--target", address, "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    from cbc_cli.store import read_results

    s = read_results(out).scurves[0]
    err = force_errors(parse_config(short), s)
    # measured: 0.001 % median, 0.19 % max on the whole S-curve to 5e-4 m
    assert s.status == "complete" and np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())


def test_link_errors_are_rig_errors_not_tracebacks():
    with pytest.raises(RigError, match="no target answers"):
        Link("127.0.0.1", 1, timeout=0.5)


def test_superharmonic_pll_through_the_target(tmp_path):
    """The lock on the third harmonic (configs/duffing-superharmonic.yaml, every 16 deg) through
    `cbc target serve`, the host's per-period detector on harmonic 3: X_3 against the model's at
    the same frequency (harmonic balance, 15 harmonics) within the in-process bars, 2 % median and
    5 % max. Measured on the whole curve (81 points, pace 20): 0.59 / 1.53 %."""
    from cbc_cli.reference.scoring import superharmonic_frc_errors

    cfg = shipped("duffing-superharmonic").with_strategy("pll", phase_step=16.0)
    path = tmp_path / "sup.yaml"
    path.write_text(cfg.to_yaml())
    with served_target(path, 20.0) as address:
        curve = get_curve("pll").run(cfg.with_target(address))
    assert curve.status == "complete" and curve.points == 11, curve.message
    err, _, _ = superharmonic_frc_errors(cfg, curve)
    assert np.median(err) <= 0.02 and err.max() <= 0.05, (np.median(err), err.max())


def test_subharmonic_through_the_target(tmp_path):
    """The 1:3 subharmonic (configs/duffing-subharmonic.yaml, the transfer and one step) through `cbc
    target serve`: the forcing series on harmonic 3 of the base frequency, the transfer's drive on
    harmonic 1, the host's per-period projection; the base component within the in-process bars
    of harmonic balance (2 % median, 5 % max). Measured on the whole branch (29 points, pace 20):
    see benchmarks/RESULTS.md, Secondary resonances."""
    from cbc_cli.reference.scoring import subharmonic_errors

    cfg = shipped("duffing-subharmonic").with_strategy("pll", frequency_stop=34.25, frequency_step=0.25)
    path = tmp_path / "sub.yaml"
    path.write_text(cfg.to_yaml())
    with served_target(path, 20.0) as address:
        curve = get_curve("pll").run(cfg.with_target(address))
    assert curve.status == "complete" and curve.points == 2, curve.message
    assert "transferred onto the 1:3 subharmonic" in curve.message
    err, _ = subharmonic_errors(cfg, curve, (33.0, 35.0))
    assert np.median(err) <= 0.02 and err.max() <= 0.05, (np.median(err), err.max())
