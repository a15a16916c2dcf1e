"""helic-daq devices both ways (issue 33): the v3 base registry and the beacon on every
`cbc target serve` target, the table player, mcu_reboot, the helic-standard dialect (the
StandardProgram's PID in device units, the host's conversions, offset: auto), the target's sample
rate ruling, stepped and swept CBC without an LMS on the target, the loop checked before the first
point. helic-daq's own CLI, Device and simulator against cbc_cli where HELIC_DAQ_SRC names a
checkout (skipped otherwise).

Targets are subprocesses on 127.0.0.1 with free ports (--port 0), paced at 5x real time, ended by
their with-blocks; every request has a timeout."""

import os
import re
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import parse_config
from cbc_cli.kernels import target as kernel
from cbc_cli.reference.harmonic_balance import Model, scurve
from cbc_cli.rig import protocol as p
from cbc_cli.rig.client import Client, TargetRefused, find_targets, probe
from cbc_cli.rig.target import BASE, CBC_PARAMS, STANDARD_PARAMS, SoftwareTarget
from cbc_cli.store import read_results

from .helpers import served_target

runner = CliRunner()
PACE = 5.0

# a held-out Duffing (not the beam the strategies were tuned on), with a fold at 66 Hz
SYSTEM = {"mass": 1.7, "natural_frequency": 64.0, "damping_ratio": 0.006,
          "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.2e11}}]}
CHANNELS = {"displacement": {"source": "laser", "unit": "mm", "scale": 1.0e-3, "offset": "auto"},
            "force": {"source": "force", "unit": "V", "scale": 12.5}}
STANDARD = {"name": "held-standard", "system": SYSTEM, "controller": {"kp": 0.0, "kd": 400.0},
            "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 4e-4, "amplitude_step": 2e-5},
            "experiment": {"frequencies": [66.0], "sample_rate": 10000.0},
            "target": {"device": "helic-standard", "channels": CHANNELS, "actuator_gain": 8.0}}
REST = 25.0     # mm: the laser's standoff


def write(tmp_path, data, name="c.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def with_strategy(data, **strategy):
    return {**data, "strategy": {**data["strategy"], **strategy}}


@pytest.fixture(scope="module")
def standard(tmp_path_factory):
    """A helic-standard target at helic-daq's 8 kHz, the laser's standoff 25 mm."""
    path = write(tmp_path_factory.mktemp("std"), STANDARD)
    with served_target(path, PACE, "--sample-rate", 8000, "--rest-reading", REST) as address:
        yield address


@pytest.fixture(scope="module")
def cbc_target(tmp_path_factory):
    data = {k: v for k, v in STANDARD.items() if k != "target"}
    path = write(tmp_path_factory.mktemp("cbc"), data)
    with served_target(path, PACE) as address:
        yield address


def client(address):
    host, port = address.split(":")
    return Client(host, int(port), 2.0)


def run(tmp_path, data, address, *extra):
    path, out = write(tmp_path, data), tmp_path / "c.h5"
    res = runner.invoke(app, ["run", str(path), "--target", address, "-o", str(out), "--quiet", *extra])
    return res, out


def force_errors(data, s):
    ref = scurve(Model.from_config(parse_config(data)), s.frequency_hz, s.response_amplitude)
    return np.abs(s.force_amplitude / ref.force_amplitude - 1.0)


# ----------------------------------------------------------------------------- the base registry

@pytest.mark.parametrize("which", ["cbc", "standard"])
def test_the_base_registry_in_order_then_the_dialects(request, which):
    """The protocol document's base registry, names, types, counts and access in its order, then
    the dialect's parameters; identity strings; sample_freq = Status's rate; ticks advancing; a
    GetPar of the table (16384 bytes) refused with error 4; diag_reset clearing the diagnostics;
    the beacon answered on port + 2 with the control port and the identity."""
    address = request.getfixturevalue("cbc_target" if which == "cbc" else "standard")
    c = client(address)
    try:
        defs = sorted(c.params.values(), key=lambda v: v[0])
        got = [(d.name, d.type, d.count, d.writable) for _, d in defs]
        dialect = CBC_PARAMS if which == "cbc" else STANDARD_PARAMS
        assert got == [tuple(b) for b in BASE + dialect]
        assert [g[0] for g in got[:4]] == ["firmware", "experiment", "sample_freq", "ticks"]
        firmware, experiment = c.get("firmware"), c.get("experiment")
        assert re.fullmatch(r"\S+ \S{7}", firmware), firmware          # <version> <7-char revision>
        assert experiment == ("cbc-sil" if which == "cbc" else "standard-sil")
        assert c.get("sample_freq") == c.status.sample_rate == (10000.0 if which == "cbc" else 8000.0)
        t0 = c.get("ticks")
        time.sleep(0.05)
        # at pace 5 the ticks advance 5 x fs x 0.05 s (within the loop's 0.2 ms tick and the request)
        advanced = c.get("ticks") - t0
        assert 0.5 * 0.25 * c.status.sample_rate <= advanced <= 2.0 * 0.25 * c.status.sample_rate + 200
        with pytest.raises(TargetRefused) as err:
            c.get("table")
        assert err.value.code == p.BAD_LENGTH
        assert not c.readable("table") and c.readable("target_coeffs")
        c.set("diag_reset", 1)
        assert c.get("cmd_backlog_max") == 0 and c.get("overruns") == 0
        assert c.get("loop_time_max") <= 1000        # [us] per sample since the reset
        port = int(address.split(":")[1])
        found = find_targets(["127.0.0.1"], port + 2, timeout=1.0)
        assert len(found) == 1 and found[0]["control_port"] == port and found[0]["version"] == 3
        assert found[0]["experiment"] == experiment and found[0]["firmware"] == firmware
    finally:
        c.close()


def test_probe_lists_the_table_with_its_size_and_never_reads_it(standard):
    info = probe(*standard.split(":")[:1], int(standard.split(":")[1]))
    table = next(q for q in info["parameters"] if q["name"] == "table")
    assert table["value"] is None and table["size"] == 4 * 4096
    assert [s["name"] for s in info["sources"]] == ["laser", "force", "error", "target", "forcing", "table", "phase",
                                                     "out", "cmd_epoch"]
    assert {s["name"]: s["unit"] for s in info["sources"]}["laser"] == "mm"
    text = runner.invoke(app, ["target", "probe", standard]).output
    assert "16384 bytes: too large for one response, not read" in text


def _stream(c, names, samples):
    """``samples`` consecutive records of ``names`` (raw, the device's units), with their indices."""
    s = c.stream(names)
    try:
        got, start = [], time.monotonic()
        while sum(len(r) for _, r in got) < samples and time.monotonic() - start < 5.0:
            got += s.take(1.0)
    finally:
        s.close()
    idx = np.concatenate([first + np.arange(len(r)) for first, r in got])
    recs = np.concatenate([r for _, r in got])
    return idx[:samples], recs[:samples]


def test_the_table_player_locked_loop_one_shot_gain_and_interpolation(standard):
    """Uploaded by SetBlock in chunks and Commit (helic-daq's own chunk), played as the base
    registry says: locked to the phase at table_mult x freq + table_phase, with table_gain, by
    zero-order hold or linear interpolation (every streamed record against that formula, written
    out here); a free-running loop at table_freq (its period in records); a one-shot plays one
    cycle and stops."""
    c = client(standard)
    try:
        values = np.sin(np.linspace(0.0, 2 * np.pi, 300, endpoint=False)) + np.linspace(0.0, 1.0, 300)
        c.upload_table(values)
        deadline = time.monotonic() + 1.0     # the swap lands at the loop's next sample boundary
        while c.get("table_len") != 300 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert c.get("table_len") == 300
        n = 300
        c.set("freq", 37.3)    # incommensurate with the table: no record sits on an index boundary
        for interp in (0, 1):
            for name, value in (("table_gain", 0.5), ("table_interp", interp), ("table_mult", 3),
                                ("table_phase", 0.25), ("table_mode", 3)):
                c.set(name, value)
            time.sleep(0.05)
            _, recs = _stream(c, ["phase", "table"], 2000)
            pos = (recs[:, 0].astype(float) * 3 + 0.25) % 1.0
            at = pos * n
            k = np.minimum(at.astype(int), n - 1)
            want = values[k] if interp == 0 else values[k] + (at - k) * (values[(k + 1) % n] - values[k])
            err = np.abs(recs[:, 1] - 0.5 * want)
            # the phase streams as f32 (6e-8 turns): a hold's record beside an index boundary may take
            # its neighbour, one table step away; every other record to the f32 value
            step = 0.5 * np.max(np.abs(np.diff(values)))
            assert np.mean(err < 1e-4) > 0.97 and err.max() <= step + 1e-4, (interp, np.mean(err < 1e-4), err.max())
        c.set("table_mode", 1)                       # free-running at 100 Hz: 80 records a cycle at 8 kHz
        c.set("table_freq", 100.0)
        time.sleep(0.05)
        _, recs = _stream(c, ["table"], 1600)
        tv = recs[:, 0].astype(float)
        assert np.max(np.abs(tv[80:] - tv[:-80])) < 2e-3
        c.set("table_mode", 2)                       # one-shot: one cycle of 80 records after the trigger
        time.sleep(0.05)
        c.set("table_trigger", 1)
        time.sleep(0.1)
        _, recs = _stream(c, ["table"], 400)
        assert np.all(recs[:, 0] == 0.0)            # played and stopped
        # locked one-shot: from the phase's next zero, one table cycle, 1 / (table_mult freq)
        c.set("table_mode", 4)
        time.sleep(0.05)
        stream = c.stream(["phase", "table"])
        try:
            c.set("table_trigger", 1)
            got, start = [], time.monotonic()
            while time.monotonic() - start < 0.3:
                got += stream.take(0.1)
        finally:
            stream.close()
        recs = np.concatenate([r for _, r in got])
        playing = np.nonzero(recs[:, 1] != 0.0)[0]
        assert abs(len(playing) - 8000.0 / (3 * 37.3)) <= 2 and np.all(np.diff(playing) == 1)
        assert recs[playing[0], 0] < 2 * 37.3 / 8000.0      # it starts at the phase's zero
        c.set("table_mode", 0)
    finally:
        c.close()


def test_commit_is_busy_while_a_swap_is_pending_and_mcu_reboot_takes_only_its_word(tmp_path):
    """In-process (no loop thread: a swap stays pending): a second Commit before the first reached
    a sample boundary is answered busy (7); mcu_reboot answers 6 to any other word, and its word
    resets the target (disarmed, parameters at their defaults)."""
    target = SoftwareTarget(parse_config(STANDARD), port=0)
    try:
        table = target.index["table"]
        block = struct.pack("<HI", table, 0) + np.arange(8, dtype="<f4").tobytes()

        def ask(msg_type, payload):
            t, _, body = p.decode_frame(target.respond(msg_type, 1, payload, "127.0.0.1"))
            return p.decode_error(body)[0] if t == p.ERROR else 0

        assert ask(p.SET_BLOCK, block) == 0
        assert ask(p.COMMIT, struct.pack("<HI", table, 8)) == 0
        assert ask(p.COMMIT, struct.pack("<HI", table, 8)) == p.BUSY
        assert ask(p.COMMIT, struct.pack("<HI", table, 1)) == p.BAD_VALUE          # 2..4096 values
        assert ask(p.SET_BLOCK, struct.pack("<HI", table, 4095) + bytes(8)) == p.BAD_LENGTH
        reboot = target.index["mcu_reboot"]
        assert ask(p.SET_PAR, struct.pack("<HI", reboot, 1)) == p.BAD_VALUE
        assert ask(p.SET_PAR, struct.pack("<HI", reboot, p.MCU_REBOOT_WORD)) == 0 and target.reboot_due
    finally:
        target.tcp.close()
        target.udp.close()
        target.beacon.close()


# every writable parameter of count 1 and a value its check accepts, unlike its power-on value;
# the momentary actions (diag_reset, lms_reset, table_trigger) act and read 0; arm reads its state
WALK = {"freq": 12.5, "table_freq": 3.0, "table_gain": 0.5, "table_interp": 0, "table_mode": 1, "table_mult": 2,
        "table_phase": 0.25, "table_trigger": 1, "diag_reset": 1, "arm": 1, "ctrl_kp": 1.5, "ctrl_ki": 0.25,
        "ctrl_kd": 3.0, "ctrl_tau_d": 1.0e-4, "trip_displacement": 0.01, "lms_mu": 1.0e-4, "lms_reset": 1}
MOMENTARY = ("diag_reset", "lms_reset", "table_trigger")


def _walk_registry(defs, set_value, get_value):
    """Writes every writable parameter of count 1 (but mcu_reboot, which ends the connection) and
    reads it back on the same connection: the value written, in its declared type (an int for
    I/H/B/b/h/i, a float for f, which holds the value rounded to f32)."""
    walked, found = [], {}
    for d in defs:
        if not d.writable or d.count != 1 or d.name == "mcu_reboot":
            continue
        value = WALK[d.name]
        found[d.name] = get_value(d.name)
        set_value(d.name, value)
        got = get_value(d.name)
        want = 0 if d.name in MOMENTARY else value
        if d.type == "f":
            assert isinstance(got, float) and got == struct.unpack("<f", struct.pack("<f", want))[0], (d.name, got)
        else:
            assert isinstance(got, int) and not isinstance(got, bool) and got == want, (d.name, got)
        walked.append(d.name)
    set_value("arm", 0)
    assert get_value("arm") == 0
    for name, value in reversed(found.items()):      # the module's target left as it was found
        if name not in MOMENTARY and name != "arm":
            set_value(name, value)
    return walked


@pytest.mark.parametrize("which", ["cbc", "standard"])
def test_every_writable_parameter_reads_back_in_its_type_on_one_connection(request, which):
    """The table uploaded first, then each writable parameter of count 1 written and read back
    through the project's client on one connection, which stays up throughout (a written integer
    used to read back as the float it was checked as: struct.error in the target's client thread,
    the connection closed). Then the table's integer parameters written as floats by a host that
    sends them raw, as helic-daq's upload_table does with its hold interpolation."""
    address = request.getfixturevalue("cbc_target" if which == "cbc" else "standard")
    c = client(address)
    try:
        c.upload_table(np.linspace(-1.0, 1.0, 64).astype(np.float32))
        defs = [d for _, d in sorted(c.params.values(), key=lambda v: v[0])]
        walked = _walk_registry(defs, c.set, c.get)
        dialect = CBC_PARAMS if which == "cbc" else STANDARD_PARAMS
        expected = [b[0] for b in BASE + dialect if b[3] and b[2] == 1 and b[0] != "mcu_reboot"]
        assert walked == expected
        assert c.get("table_len") == 64 and c.get("experiment")      # the same connection, still up
    finally:
        c.close()


def test_a_failing_request_handler_answers_an_error_and_keeps_the_connection(tmp_path, capsys):
    """A fault injected into the target's GetPar handler: the request gets error 6 (the code v3
    has for a request the target cannot carry out), one log line on stderr however often it
    recurs, and the next request on the same connection is answered."""
    target = SoftwareTarget(parse_config(STANDARD), port=0)
    server = threading.Thread(target=target.serve_forever, daemon=True)
    server.start()
    real = target._handle

    def faulty(msg_type, payload, peer):
        if msg_type == p.GET_PAR:
            raise RuntimeError("injected")
        return real(msg_type, payload, peer)

    target._handle = faulty
    c = Client("127.0.0.1", target.port, 2.0)
    try:
        for _ in range(3):
            with pytest.raises(TargetRefused) as err:
                c.get("freq")
            assert err.value.code == p.BAD_VALUE
        c.set("freq", 7.0)                                   # the connection is still up
        target._handle = real
        assert c.get("freq") == 7.0
    finally:
        c.close()
        target.stop()
        server.join(timeout=5.0)
    logged = [line for line in capsys.readouterr().err.splitlines() if "injected" in line]
    assert len(logged) == 1 and "GetPar" in logged[0] and "error 6" in logged[0], logged


def test_mcu_reboot_over_the_wire_resets_the_target(standard):
    c = client(standard)
    c.set("freq", 12.0)
    with pytest.raises(TargetRefused) as err:
        c.set("mcu_reboot", 7)
    assert err.value.code == p.BAD_VALUE
    c.set("mcu_reboot", p.MCU_REBOOT_WORD)
    c.close()
    time.sleep(0.3)
    c = client(standard)
    try:
        assert c.status.uptime_ms < 2000 and c.get("freq") == 0.0 and c.get("arm") == 0
    finally:
        c.close()


# ----------------------------------------------------------------------------- the StandardProgram

def test_the_pid_as_helic_daq_computes_it():
    """The kernel's StandardProgram against the recursion written out here from the protocol
    document: d_raw = (e - e_prev)/dt (0 at the first sample), d += alpha (d_raw - d) with
    alpha = dt/(tau_d + dt), u = kp e + I + kd d clamped, I += ki e dt unless that pushes a clamped
    output further; out = u + forcing + table, clamped. Driven hard enough to clamp."""
    from cbc_cli.rig.simulated import SimulatedRig

    cfg = parse_config({**{k: v for k, v in STANDARD.items() if k != "target"},
                        "rig": {"amplifier_gain": 8.0, "voltage_limit": 0.4}})
    rig = SimulatedRig(cfg, 66.0)
    dt = rig.dt
    kp, ki, kd, tau, gain, scale, rest, limit = 0.8, 30.0, 2e-3, 3e-4, 8.0, 1e-3, 25.0, 0.4
    c = np.zeros(kernel.N_CONTROL)
    for key, value in ((kernel.C_FREQ, 66.0), (kernel.C_ARMED, 1.0), (kernel.C_PID, 1.0), (kernel.C_KP, kp),
                       (kernel.C_KI, ki), (kernel.C_KD, kd), (kernel.C_TAU_D, tau), (kernel.C_ACT_GAIN, gain),
                       (kernel.C_X_SCALE, scale), (kernel.C_X_REST, rest), (kernel.C_F_SCALE, 12.5),
                       (kernel.C_OUT_LIMIT, limit), (kernel.C_FRESH, 1.0)):
        c[key] = value
    ref = p.fourier_series(np.array([0.0, 0.6, 0.1]))          # mm
    ref[0] = rest + 0.05
    forcing = p.fourier_series(np.array([0.01, 0.0, 0.02]))    # V
    out = np.zeros((3000, kernel.N_VALUES))
    kernel.run_samples(rig.plant, rig.poly, rig.terms, rig.settings, rig.options, c, np.zeros_like(rig.state), 0,
                       rig.delay_line.copy(), rig.drift.copy(), ref, forcing, np.zeros(11), np.zeros(2), out)
    e = out[:, kernel.R_ERROR]
    assert np.allclose(e, out[:, 3] - out[:, kernel.R_X])      # error = reference - reading [mm]
    alpha = dt / (tau + dt)
    integral = deriv = 0.0
    want = np.empty(len(e))
    clamped = 0
    for j in range(len(e)):
        d_raw = 0.0 if j == 0 else (e[j] - e[j - 1]) / dt
        deriv += alpha * (d_raw - deriv)
        u = kp * e[j] + integral + kd * deriv
        uc = min(max(u, -limit), limit)
        if not (uc != u and ki * e[j] * u > 0.0):
            integral += ki * e[j] * dt
        clamped += uc != u
        want[j] = min(max(uc + out[j, kernel.R_FORCING], -limit), limit)
    assert clamped > 100                                        # the clamp and the anti-windup exercised
    assert np.max(np.abs(out[:, 4] - want)) < 1e-12
    # the force that acts is out x actuator_gain (no delay on this rig), read back in volts by the force channel
    assert np.allclose(out[:, 2], want * gain) and np.allclose(out[:, kernel.R_F], out[:, 2] / 12.5)


def test_the_host_writes_device_units_and_reads_si():
    """helic-standard's conversions against their definitions: kp x scale / actuator_gain, the
    reference in the displacement's unit about the rest reading, the forcing in volts, SI =
    scale x (reading - offset)."""
    from cbc_cli.rig.dialect import dialect_for

    d = dialect_for(parse_config(STANDARD))
    d.measure_rest(np.full(100, REST))
    g = d.gains(2000.0, 400.0)
    assert g == pytest.approx({"ctrl_kp": 2000.0 * 1e-3 / 8.0, "ctrl_ki": 0.0, "ctrl_kd": 400.0 * 1e-3 / 8.0,
                               "ctrl_tau_d": 0.0})
    series = d.reference([1e-6, 2e-4, -1e-4])
    assert series[0] == pytest.approx(REST + 1e-3) and series[1] == pytest.approx(-0.1) \
        and series[17] == pytest.approx(0.2)            # [mean, a1 (cos) .., b1 (sin) ..] in mm
    assert d.forcing(np.r_[0.0, 4.0, np.zeros(31)])[1] == pytest.approx(0.5)
    block = np.array([[REST + 0.2, 0.8, 0.1, 3.0, 0.0]])
    d.to_si(block, None)
    assert block[0, 0] == pytest.approx(2e-4) and block[0, 1] == pytest.approx(10.0)
    assert d.trip(1e-3) == pytest.approx(1.0)


# ----------------------------------------------------------------------------- runs on the device

def _unstable_points(s):
    """Points on the S-curve's branch where F_f falls as X_f grows (between its folds)."""
    return int(np.sum(np.diff(s.force_amplitude) < 0))


def test_stepped_and_offline_on_a_helic_standard_target_at_its_own_rate(tmp_path, standard):
    """The issue's held-out S-curves through a helic-standard target at pace 5 (8 kHz target, 10
    kHz config, no LMS: the host's harmonic cancellation): offline within 0.2 % median / 1 % max
    of harmonic balance, stepped within 0.5 % / 2 % with at least 3 points on the unstable branch;
    the run says it is designed at 8 kHz and stores that rate."""
    res, out = run(tmp_path, STANDARD, standard)
    assert res.exit_code == 0, res.output
    assert "the run is designed and run at 8000 Hz" in res.output
    r = read_results(out)
    s = r.scurves[0]
    err = force_errors(STANDARD, s)
    assert s.status == "complete" and np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())
    assert _unstable_points(s) >= 3
    assert "sample_rate: 8000.0" in r.config_yaml
    offline = with_strategy(STANDARD, type="offline")
    res, out = run(tmp_path, offline, standard, "--force")
    assert res.exit_code == 0, res.output
    s = read_results(out).scurves[0]
    err = force_errors(offline, s)
    assert s.status == "complete" and np.median(err) <= 0.002 and err.max() <= 0.01, (np.median(err), err.max())
    assert _unstable_points(s) >= 3


SHORT = {
    "offline": dict(amplitude_stop=1e-4),
    "stepped": dict(amplitude_stop=1e-4),
    "uncorrected": dict(amplitude_stop=1e-4),
    "swept": dict(amplitude_stop=1e-4),
}
# median |F_f / F_HB - 1| bars: the uncorrected baseline is invasive (its F_f is not the structure's
# alone); the swept S-curve lags the sweep before its correction (cbc manifold's), 1.2 % in-process
BARS = {"offline": 0.02, "stepped": 0.02, "swept": 0.03, "uncorrected": 0.10}


@pytest.mark.parametrize("strategy", sorted(SHORT))
def test_every_scurve_strategy_runs_on_a_helic_standard_target(tmp_path, standard, strategy):
    data = with_strategy(STANDARD, type=strategy, **SHORT[strategy])
    res, out = run(tmp_path, data, standard)
    assert res.exit_code == 0, res.output
    s = read_results(out).scurves[0]
    assert s.status == "complete" and s.points >= 4, s.message
    err = force_errors(data, s)
    assert np.median(err) <= BARS[strategy], np.median(err)


CURVES = {
    "arclength": {"type": "arclength", "force_amplitude": 0.3, "arclength_step": 1.0, "max_points": 12},
    "pll": {"type": "pll", "force_amplitude": 0.3, "phase_start": 60.0, "phase_stop": 120.0, "phase_step": 15.0},
    "backbone": {"type": "backbone", "force_start": 0.1, "force_stop": 0.4, "force_step": 0.1},
}


@pytest.mark.parametrize("strategy", sorted(CURVES))
def test_every_curve_strategy_runs_on_a_helic_standard_target(tmp_path, standard, strategy):
    from cbc_cli.store import read_curves

    freqs = [63.0, 66.0] if strategy == "arclength" else [64.0]
    data = {**STANDARD, "strategy": CURVES[strategy], "experiment": {**STANDARD["experiment"], "frequencies": freqs}}
    res, out = run(tmp_path, data, standard)
    assert res.exit_code in (0, 3), res.output
    curve = next(iter(read_curves(out).values()))
    assert curve.points >= 3, curve.message
    model = Model.from_config(parse_config(data))
    force = np.array([scurve(model, f, [x]).force_amplitude[0]
                      for f, x in zip(curve.frequency_hz, curve.response_amplitude)])
    want = curve.force_amplitude if strategy == "backbone" else curve.set_force
    assert np.median(np.abs(force / want - 1.0)) <= 0.03


# ----------------------------------------------------------------------------- the loop check

def test_a_miswired_displacement_channel_stops_the_run_with_one_line_and_leaves_it_safe(tmp_path, standard):
    """The displacement mapped to `table` (no table playing: it does not move): one line naming
    the channel and what it saw, no file, the target disarmed with both series zeroed."""
    wrong = {**STANDARD, "target": {**STANDARD["target"], "channels": {
        **CHANNELS, "displacement": {"source": "table", "unit": "V", "scale": 1e-3, "offset": "auto"}}}}
    start = time.monotonic()
    res, out = run(tmp_path, wrong, standard)
    assert res.exit_code == 2 and not out.exists(), res.output
    assert time.monotonic() - start < 60.0
    lines = [line for line in res.output.strip().splitlines() if not line.startswith("note:")]
    assert len(lines) == 1 and "'table'" in lines[0] and "loop check" in lines[0], res.output
    assert "Traceback" not in res.output
    c = client(standard)
    try:
        assert c.get("arm") == 0 and not any(c.get("target_coeffs")) and not any(c.get("forcing_coeffs"))
    finally:
        c.close()


def test_units_and_parameters_the_dialect_needs_are_named_before_arming(tmp_path, standard, cbc_target):
    micro = {**STANDARD, "target": {**STANDARD["target"], "channels": {
        **CHANNELS, "displacement": {**CHANNELS["displacement"], "unit": "um"}}}}
    res, out = run(tmp_path, micro, standard)
    assert res.exit_code == 2 and not out.exists()
    assert "laser is in 'mm', the config says 'um'" in res.output, res.output
    res, out = run(tmp_path, STANDARD, cbc_target)     # a cbc target has no StandardProgram PID
    assert res.exit_code == 2 and "'ctrl_ki'" in res.output and "helic-standard" in res.output, res.output


# ----------------------------------------------------------------------------- helic-daq's own tools

HELIC = os.environ.get("HELIC_DAQ_SRC")
needs_helic = pytest.mark.skipif(not HELIC or not (Path(HELIC or ".") / "host-python" / "helic_daq").is_dir(),
                                 reason="HELIC_DAQ_SRC names no helic-daq checkout (its host package is not on the registries)")


def helic(address, *args):
    """helic-daq's own CLI (its host package from HELIC_DAQ_SRC) against ``address``."""
    host, port = address.split(":")
    env = {**os.environ, "PYTHONPATH": str(Path(HELIC) / "host-python")}
    return subprocess.run([sys.executable, "-m", "helic_daq.cli", "--host", host, "--port", port, *args],
                          capture_output=True, text=True, timeout=30, env=env)


@needs_helic
@pytest.mark.parametrize("which", ["cbc", "standard"])
def test_helic_daqs_cli_against_cbc_target_serve(request, tmp_path, which):
    address = request.getfixturevalue("cbc_target" if which == "cbc" else "standard")
    for args, needle in ((["status"], "firmware:"), (["list"], "<block parameter>"), (["get", "sample_freq"], "sample_freq ="),
                         (["set", "freq", "20"], "freq = 20"), (["sources"], "cmd_epoch"), (["sine", "20", "0.001"], "forcing"),
                         (["stop"], "zeroed"), (["diag-reset"], "diagnostics reset")):
        got = helic(address, *args)
        assert got.returncode == 0 and needle in got.stdout, (args, got.stdout, got.stderr)
    np.save(tmp_path / "t.npy", np.linspace(-1, 1, 2000))
    got = helic(address, "upload", str(tmp_path / "t.npy"), "--freq", "10")
    assert got.returncode == 0, got.stderr
    first = "laser" if which == "standard" else "x"
    got = helic(address, "capture", "--sources", f"{first},out", "--samples", "800")
    assert got.returncode == 0 and "captured 800 records" in got.stdout, (got.stdout, got.stderr)
    sys.path.insert(0, str(Path(HELIC) / "host-python"))
    try:
        from helic_daq import Device, find_devices

        host, port = address.split(":")
        with Device(host, int(port)) as dev:
            dev.set_parameter("table_mode", 0)
            assert dev.get_parameter("table_len") == 2000 and dev.get_parameter("firmware").endswith("sil-cbc")
        found = find_devices(1.0, int(port) + 2, ["127.0.0.1"])
        assert [d.control_port for d in found] == [int(port)]
    finally:
        sys.path.remove(str(Path(HELIC) / "host-python"))


@needs_helic
@pytest.mark.parametrize("which", ["cbc", "standard"])
def test_helic_daqs_device_walks_the_registry_on_one_connection(request, which):
    """helic-daq's own Device: upload_table with hold interpolation and gain 0, then every
    writable parameter of count 1 written and read back on one connection."""
    address = request.getfixturevalue("cbc_target" if which == "cbc" else "standard")
    sys.path.insert(0, str(Path(HELIC) / "host-python"))
    try:
        from helic_daq import Device

        host, port = address.split(":")
        with Device(host, int(port)) as dev:
            dev.upload_table([0, 1, 0, -1], duration=0.1, interpolation="hold", gain=0.0)
            assert dev.par.table_mode == 1 and dev.par.table_interp == 0
            defs = [p.Param(q.name, q.type_code, q.count, q.writable)
                    for q in dev.params]
            _walk_registry(defs, dev.set_parameter, dev.get_parameter)
            assert dev.get_parameter("table_len") == 4
    finally:
        sys.path.remove(str(Path(HELIC) / "host-python"))


@needs_helic
def test_probe_reads_and_run_refuses_helic_daqs_simulator(tmp_path):
    """cbc target probe reads helic-daq's simulator (its table listed, not read); cbc run against
    it is refused before arming: the simulator has no ctrl_* parameters."""
    env = {**os.environ, "PYTHONPATH": str(Path(HELIC) / "host-python")}
    code = ("import sys,time; from helic_daq.sim import Simulator\n"
            "s=Simulator('127.0.0.1',0,beacon_port=0); print(s.port, flush=True)\n"
            "time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
    try:
        timer = threading.Timer(20.0, proc.kill)
        timer.start()
        port = int(proc.stdout.readline())
        timer.cancel()
        address = f"127.0.0.1:{port}"
        res = runner.invoke(app, ["target", "probe", address])
        assert res.exit_code == 0 and "table" in res.output and "not read" in res.output, res.output
        laser_only = {**STANDARD, "experiment": {**STANDARD["experiment"], "sample_rate": 8000.0}}
        res, out = run(tmp_path, laser_only, address)
        assert res.exit_code == 2 and not out.exists() and "'ctrl_ki'" in res.output, res.output
    finally:
        proc.kill()
        proc.wait()


def test_the_design_models_the_standard_programs_derivative():
    """design.sampled.Loop for a helic-standard config (the backward difference through the tau_d
    low-pass) against the kernel's StandardProgram run on the linear plant: T(W), the measured x
    over the reference at the samples, within 1e-6 of the simulation's steady state (the fit of
    its last 40 periods), at two tau_d; and the PD's T differs from it by more than that (the
    half-sample lag of the difference: the test can tell the two models apart)."""
    from cbc_cli.design.sampled import Loop
    from cbc_cli.rig.simulated import SimulatedRig

    linear = {**STANDARD, "system": {k: v for k, v in SYSTEM.items() if k != "nonlinearity"},
              "experiment": {**STANDARD["experiment"], "sample_rate": 8000.0}}
    for tau in (0.0, 2e-4):
        data = {**linear, "target": {**STANDARD["target"], "tau_d": tau}}
        cfg = parse_config(data)
        loop = Loop.from_config(cfg)
        assert loop.difference and loop.tau_d == tau
        f = 66.0
        t_model = complex(loop.transfer(2 * np.pi * f))
        rig = SimulatedRig(cfg, f)
        scale, gain, amp = 1e-3, 8.0, 1e-4
        c = np.zeros(kernel.N_CONTROL)
        for key, value in ((kernel.C_FREQ, f), (kernel.C_ARMED, 1.0), (kernel.C_PID, 1.0),
                           (kernel.C_KD, 400.0 * scale / gain), (kernel.C_TAU_D, tau), (kernel.C_ACT_GAIN, gain),
                           (kernel.C_X_SCALE, scale), (kernel.C_F_SCALE, 1.0), (kernel.C_FRESH, 1.0)):
            c[key] = value
        ref = p.fourier_series(np.array([0.0, amp / scale, 0.0]))    # b1: amp sin(theta) [mm]
        n = 8000 * 3
        out = np.zeros((n, kernel.N_VALUES))
        kernel.run_samples(rig.plant, rig.poly, rig.terms, rig.settings, rig.options, c, np.zeros_like(rig.state), 0,
                           rig.delay_line.copy(), rig.drift.copy(), ref, np.zeros(33), np.zeros(11), np.zeros(2), out)
        tail = out[-int(40 * 8000 / f):]
        theta = 2 * np.pi * tail[:, 5]
        (a, b), *_ = np.linalg.lstsq(np.column_stack([np.sin(theta), np.cos(theta)]), tail[:, 0], rcond=None)
        t_sim = complex(a, b) / amp
        assert abs(t_sim - t_model) < 1e-6, (tau, t_sim, t_model)
        pd = Loop.from_config(parse_config({k: v for k, v in linear.items() if k != "target"}))
        assert abs(complex(pd.transfer(2 * np.pi * f)) - t_model) > 1e-5
        assert loop.spectral_radius() < 1.0
