"""The link to a target under faults and bad input (issue: killed targets, lost datagrams, trips,
malformed frames). Every target is `cbc target serve` on 127.0.0.1 with a free port pair; every
loop below is bounded in count and time."""

import math
import random
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from cbc_cli.config import parse_config
from cbc_cli.rig import MODE_LMS, open_rig
from cbc_cli.rig import protocol as p
from cbc_cli.rig.base import RigError
from cbc_cli.rig.client import Client as Link
from cbc_cli.strategies import get

from .helpers import assert_layout, served_target
from .test_target import HELD_OUT, force_errors

CBC = str(Path(sys.executable).parent / "cbc")
PACE = 5.0


def write(tmp_path, data, name="c"):
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def assert_safe(address):
    """The target reads back disarmed, forcing and reference zeroed (a new client's view)."""
    link = Link(*address.split(":"), timeout=2.0)
    try:
        assert link.get("arm") == 0 and not int(link.get("safety")) & 1
        assert not any(link.get("forcing_coeffs")) and not any(link.get("target_coeffs"))
    finally:
        link.close()


def test_killed_target_keeps_the_finished_scurves_and_resume_completes(tmp_path):
    campaign = {**HELD_OUT, "strategy": {**HELD_OUT["strategy"], "amplitude_stop": 2e-4},
                "experiment": {**HELD_OUT["experiment"], "frequencies": [79.0, 80.0, 81.0]}}
    path, out = write(tmp_path, campaign), tmp_path / "campaign.h5"
    timeout_s = parse_config(campaign).with_target("127.0.0.1:1").target.timeout_s
    server = served_target(path, PACE)
    address = server.__enter__()
    run = subprocess.Popen([CBC, "run", str(path), "--target", address, "-o", str(out), "--quiet"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:      # until the first S-curve is committed
            try:
                with h5py.File(out, "r") as f:
                    if "scurves/0" in f:
                        break
            except (OSError, KeyError):
                pass
            time.sleep(0.05)
        time.sleep(0.2)                        # the second S-curve is running
        server.proc.kill()
        killed = time.monotonic()
        stdout, stderr = run.communicate(timeout=timeout_s + 30)
        took = time.monotonic() - killed
    finally:
        run.kill()
        server.__exit__(None, None, None)
    assert run.returncode == 1, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "link lost" in errors[0] and "--resume" in errors[0], stderr
    assert "Traceback" not in stderr
    assert took <= timeout_s + 2.0, took          # the bound: timeout_s + 2 s
    assert_layout(out)
    with h5py.File(out, "r") as f:
        assert f["scurves/0"].attrs["status"] == "complete"
        kept = {k: f[f"scurves/{k}"].attrs["status"] for k in f["scurves"]}
    assert list(kept.values()).count("interrupted") == 1 and len(kept) <= 3, kept
    # a restarted target starts disarmed, and --resume completes the campaign on it
    with served_target(path, PACE) as address:
        assert_safe(address)
        res = subprocess.run([CBC, "run", str(path), "--target", address, "-o", str(out), "--resume", "--quiet"],
                             capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        assert_safe(address)
    with h5py.File(out, "r") as f:
        assert [f[f"scurves/{i}"].attrs["status"] for i in range(3)] == ["complete"] * 3
        assert all(f[f"scurves/{i}/force_amplitude"].shape == (20,) for i in range(3))


def test_lost_datagrams_are_recaptured_and_the_scurve_as_accurate(tmp_path):
    cfg = parse_config(HELD_OUT)
    with served_target(write(tmp_path, HELD_OUT), PACE, "--drop-packets", "0.02") as address:
        s = get("stepped").run(cfg.with_target(address), 80.0)
        assert_safe(address)
    assert s.status == "complete" and s.points == 50, s.message
    assert s.lost_packets > 0 and s.recaptured_periods > 0
    # a lost datagram spoils at most the period it falls in (~40 records of ~120 a period)
    assert s.recaptured_periods <= s.lost_packets
    err = force_errors(cfg, s)
    assert np.median(err) <= 0.005 and err.max() <= 0.02, (np.median(err), err.max())   # as without loss


def test_a_trip_on_the_target_ends_the_run_with_the_trip_named(tmp_path):
    data = {**HELD_OUT, "target": {"trip_displacement": 1.2e-4}}
    cfg = parse_config(data)
    with served_target(write(tmp_path, data), PACE) as address:
        rig = open_rig(cfg.with_target(address), 80.0)
        try:
            rig.guard = math.inf            # the host's guard off: the target's own trip acts
            rig.reference[0] = 3e-4
            with pytest.raises(RigError, match="tripped"):
                rig.wait_steady(MODE_LMS)
        finally:
            rig.close()
        assert_safe(address)
        # with the host's guard (0.9 of the trip by default) the S-curve ends at the guard, named,
        # its points kept
        s = get("stepped").run(cfg.with_target(address), 80.0)
        assert s.status == "diverged" and "host's guard" in s.message, s.message
        assert 0 < s.points < 50 and s.response_amplitude.max() < 1.2e-4
        assert_safe(address)


def test_a_vanished_host_is_disarmed_by_the_watchdog(tmp_path):
    with served_target(write(tmp_path, HELD_OUT), PACE, "--watchdog", "1") as address:
        host, port = address.split(":")
        link = Link(host, port, timeout=2.0)
        link.set("ctrl_kd", 400.0)
        link.set("arm", 1)
        time.sleep(0.05)
        assert int(link.get("safety")) & 1
        silent = time.monotonic()            # the host goes silent, its connection left open
        while True:
            try:
                probe = Link(host, port, timeout=2.0)   # busy while the silent client is held
                break
            except RigError:
                assert time.monotonic() - silent < 5.0
        took = time.monotonic() - silent
        try:
            assert probe.get("arm") == 0
        finally:
            probe.close()
            link.close()
        assert 1.0 <= took <= 1.0 + 2.5, took          # the watchdog, plus the busy retry's steps


def test_a_target_that_resets_mid_run_ends_the_scurve_and_keeps_nothing_after(tmp_path):
    path, out = write(tmp_path, HELD_OUT), tmp_path / "reset.h5"
    with served_target(path, 1.0) as address:   # real time: the S-curve's 6 s of points come after a start-up of ~1-2 s
        run = subprocess.Popen([CBC, "run", str(path), "--target", address, "-o", str(out), "--quiet"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(4.0)                          # start-up and part of the S-curve
        served_target.last.proc.send_signal(signal.SIGHUP)
        reset_at = time.monotonic()
        stdout, stderr = run.communicate(timeout=60)
        assert time.monotonic() - reset_at <= 4.0
        assert_safe(address)
    assert run.returncode == 1 and "Traceback" not in stderr
    with h5py.File(out, "r") as f:
        g = f["scurves/0"]
        assert g.attrs["status"] == "diverged" and "reset" in g.attrs["message"], dict(g.attrs)
        assert 0 < g["force_amplitude"].shape[0] < 50


def test_one_client_at_a_time(tmp_path):
    with served_target(write(tmp_path, HELD_OUT), PACE) as address:
        first = Link(*address.split(":"), timeout=2.0)
        try:
            t0 = time.monotonic()
            with pytest.raises(RigError, match="busy"):
                Link(*address.split(":"), timeout=2.0)
            assert time.monotonic() - t0 <= 4.0
            assert first.get("arm") == 0           # the first client is still served
        finally:
            first.close()


def _exchange(address, data: bytes, timeout=2.0):
    """Send raw bytes on a new connection and half-close it; returns 'error N' for an error frame,
    'response' for another well-formed frame, 'dropped' when the target closed without a frame."""
    host, port = address.split(":")
    for _ in range(50):
        buf = b""
        with socket.create_connection((host, int(port)), timeout=timeout) as s:
            try:
                s.sendall(data)
                s.shutdown(socket.SHUT_WR)
                while True:
                    chunk = s.recv(4096)
                    if not chunk:
                        break
                    buf += chunk
            except OSError:        # reset, broken pipe, not connected: the target dropped the connection
                pass
        if len(buf) < 8:
            return "dropped"
        length = struct.unpack_from("<H", buf, 4)[0]
        msg_type, _, payload = p.decode_frame(buf[:8 + length])
        if msg_type == p.ERROR and payload[0] == p.BUSY:
            time.sleep(0.02)                 # the previous connection not yet seen closed: again
            continue
        return f"error {payload[0]}" if msg_type == p.ERROR else "response"
    raise AssertionError("busy for 50 tries")


def test_fuzz_of_malformed_frames_never_crashes_or_hangs_the_target(tmp_path):
    rng = random.Random(7)
    frames = []
    for _ in range(250):    # random bytes
        frames.append(("random", bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))))
    for _ in range(250):    # a good frame with its CRC broken
        f = bytearray(p.encode_frame(rng.choice([1, 3, 4, 10]), rng.randrange(256), bytes(rng.randrange(4))))
        f[-1] ^= 1 + rng.randrange(255)
        frames.append(("bad crc", bytes(f)))
    for _ in range(150):    # a length beyond 1024
        frames.append(("oversize", struct.pack("<HBBH", p.MAGIC, 3, 1, 1025 + rng.randrange(60000)) + bytes(8)))
    for _ in range(200):    # unknown types, well framed
        t = rng.choice([0, 11, 12, 99, 128, 200, 254])
        frames.append(("unknown type", p.encode_frame(t, rng.randrange(256), bytes(rng.randrange(8)))))
    for _ in range(150):    # short payloads of known requests
        t, payload = rng.choice([(p.GET_PARAMS, b"\x00"), (p.SET_PAR, b"\x00"), (p.SET_PAR, b"\x00\x00\x01"),
                                 (p.GET_PAR, b"\x01"), (p.STREAM_SETUP, b"\x01\x00"), (p.STATUS_MSG, b"\x01")])
        frames.append(("short payload", p.encode_frame(t, 1, payload)))
    outcomes = {}
    with served_target(write(tmp_path, HELD_OUT), PACE) as address:
        server = served_target.last
        for kind, data in frames:
            got = _exchange(address, data)
            outcomes.setdefault(kind, {}).setdefault(got, 0)
            outcomes[kind][got] += 1
        assert server.proc.poll() is None            # still running
        link = Link(*address.split(":"), timeout=2.0)   # and still answering
        try:
            assert link.status.version == 3 and link.get("arm") == 0
        finally:
            link.close()
    assert sum(sum(v.values()) for v in outcomes.values()) == len(frames) == 1000
    for kind in ("bad crc", "oversize"):
        assert outcomes[kind] == {"dropped": len([f for f in frames if f[0] == kind])}, outcomes[kind]
    assert outcomes["unknown type"] == {"error 2": 200}
    # a short SetPar of parameter 0 (firmware, read-only in the base registry) is error 5 before its
    # length is looked at, as helic-daq's own target answers; every other short payload error 4
    assert set(outcomes["short payload"]) <= {"error 4", "error 5"}
    assert set(outcomes["random"]) <= {"dropped", "error 2", "error 4", "error 3", "response"}
