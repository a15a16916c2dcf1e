"""The live view (issue: the campaign seen while it runs): `/scurves/<i>/samples/`, `cbc view`'s
HTTP endpoints against the file, its safety, a file caught mid-write, `cbc run --view` on a
target, and the page in headless Chromium (skipped where none is installed).

Every server here binds 127.0.0.1 on a free port (port 0) and is shut down by its test; every
request has a timeout."""

import contextlib
import hashlib
import http.client
import json
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli import live
from cbc_cli.cli import app
from cbc_cli.store import ResultsWriter, read_results
from cbc_cli.strategies import get
from cbc_cli.view.data import FileView
from cbc_cli.view.server import make_server

from .helpers import beam_config, served_target

runner = CliRunner()
CBC = str(Path(sys.executable).parent / "cbc")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished two-S-curve stepped run of the beam, with the model's FRC and fold curve added."""
    d = tmp_path_factory.mktemp("view")
    cfg = beam_config(frequencies=(82.0, 84.0), amplitude_stop=3e-4)
    path, out = d / "beam.yaml", d / "beam.h5"
    path.write_text(cfg.to_yaml())
    res = runner.invoke(app, ["run", str(path), "-o", str(out), "--quiet", "--workers", "1"])
    assert res.exit_code == 0, res.output
    return cfg, out


class served:
    """make_server on 127.0.0.1:0 in a thread, for a with-block: yields (host, port)."""

    def __init__(self, path, **kw):
        self.server = make_server(path, "127.0.0.1", 0, **kw)

    def __enter__(self):
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self.thread.start()
        return self.server.server_address[:2]

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(5)


def request(address, path, method="GET", host=None, body=None):
    """(status, headers, body bytes) of one raw request (the path sent as written, not normalised)."""
    conn = http.client.HTTPConnection(*address, timeout=10)
    try:
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        conn.putheader("Host", host or f"{address[0]}:{address[1]}")
        if body is not None:
            conn.putheader("Content-Length", str(len(body)))
        conn.endheaders(body)
        r = conn.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        conn.close()


def get_json(address, path):
    status, _, body = request(address, path)
    assert status == 200, (path, status, body[:200])
    return json.loads(body)


def test_samples_are_each_points_last_period():
    """/scurves/<i>/samples/: the least-squares fundamental of each stored period equals the
    fundamental the rig computed for the period that ended at the point (its per-period history):
    two independent projections of the same samples. Tolerance 2e-6 relative: float32 storage
    (6e-8) summed over a period's 120 samples."""
    cfg = beam_config(amplitude_stop=2e-4)
    s = get("stepped").run(cfg, 83.25)
    smp = s.samples
    assert smp.x.shape[0] == s.points and smp.x.dtype == np.float32 and smp.sample_rate_hz == 10000.0
    spp = cfg.experiment.sample_rate / 83.25
    h = s.history
    for j in range(s.points):
        x = smp.x[j][np.isfinite(smp.x[j])].astype(float)
        f = smp.f[j][np.isfinite(smp.f[j])].astype(float)
        assert len(x) in (math.floor(spp), math.ceil(spp)) and len(f) == len(x)
        theta = 2 * np.pi * np.arange(len(x)) / spp       # the period's phase, up to its start: the
        k = np.arange(1, cfg.experiment.harmonics + 1)    # harmonics' spans do not depend on it
        q = np.column_stack([np.ones_like(theta), *[fn(kk * theta) for kk in k for fn in (np.sin, np.cos)]])
        cx = np.linalg.lstsq(q, x, rcond=None)[0]
        row = int(np.argmin(np.abs(h.time - s.time[j])))
        assert abs(h.time[row] - s.time[j]) < 1e-9
        assert abs(math.hypot(cx[1], cx[2]) / h.response_amplitude[row] - 1) < 2e-6, j
        # and the force: its fundamental within the steady tolerance of the point's mean
        cf = np.linalg.lstsq(q, f, rcond=None)[0]
        assert abs(math.hypot(cf[1], cf[2]) - s.force_amplitude[j]) < 1e-3 * s.force_amplitude[j] + 1e-6


def _fundamental(row, rate, frequency_hz, harmonics):
    """The least-squares fundamental amplitude of one stored period (its NaN padding dropped)."""
    x = row[np.isfinite(row)].astype(float)
    theta = 2 * np.pi * frequency_hz * np.arange(x.size) / rate
    q = np.column_stack([np.ones_like(theta), *[fn(k * theta) for k in range(1, harmonics + 1)
                                                for fn in (np.sin, np.cos)]])
    c = np.linalg.lstsq(q, x, rcond=None)[0]
    return math.hypot(c[1], c[2])


def test_curve_and_fold_curve_samples(tmp_path):
    """/backbone/samples/ (the PLL's kernel) and /folds/0/samples/: each point's last steady period
    has the point's fundamental within 3 tol_convergence (the steady test bounds each coefficient's
    spread over the buffer by tol: one period is within 2 tol of their mean, per coefficient); a
    fold point's period is its local S-curve's point nearest the fold, within half the spacing."""
    from cbc_cli.config import load_config
    from cbc_cli.store import read_curves, read_fold_curves
    from cbc_cli.strategies.folds import folds_group, track_folds

    from .helpers import CONFIGS

    cfg = load_config(CONFIGS / "beam-cubic-backbone.yaml")
    out = tmp_path / "bb.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "beam-cubic-backbone.yaml"), "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["check", str(out)]).exit_code == 0
    bb = read_curves(out)["backbone"]
    assert bb.samples.x.shape[0] == bb.points and bb.samples.sample_rate_hz == cfg.experiment.sample_rate
    tol = cfg.strategy.tol_convergence
    for j in range(bb.points):
        a = _fundamental(bb.samples.x[j], bb.samples.sample_rate_hz, bb.frequency_hz[j], cfg.experiment.harmonics)
        assert abs(a - bb.response_amplitude[j]) <= 3 * tol, j
    # a curve run's file on the page: its latest period is the curve's point measured last
    with served(out) as address:
        latest = get_json(address, "/api/latest")
        assert get_json(address, "/api/summary")["scurves"] == []
    j = int(np.argmax(bb.time))
    row = bb.samples.x[j][np.isfinite(bb.samples.x[j])]
    assert (latest["curve"], latest["point"]) == ("backbone", j)
    assert latest["frequency_hz"] == pytest.approx(bb.frequency_hz[j], rel=1e-12)
    np.testing.assert_array_equal(np.float32(latest["x"]), row)
    # the fold curve's
    fcfg = load_config(CONFIGS / "duffing-folds.yaml")
    track = track_folds(fcfg, 68.0, 64.0)
    attrs, data = folds_group(track, 0.0)
    smp = data["samples"]
    assert smp.x.shape[0] == len(track.points)
    tol = fcfg.strategy.tol_convergence
    for j, q in enumerate(track.points):
        a = _fundamental(smp.x[j], smp.sample_rate_hz, q.frequency_hz, fcfg.experiment.harmonics)
        assert abs(a - q.response_amplitude) <= 0.5 * q.spacing + 3 * tol, (j, a, q.response_amplitude)
    w = ResultsWriter(tmp_path / "f.h5", fcfg.to_yaml(), attrs={"rig": "simulated"})
    w.commit_group("folds/0", attrs, data)
    w.finish()
    assert runner.invoke(app, ["check", str(tmp_path / "f.h5")]).exit_code == 0
    with h5py.File(tmp_path / "f.h5", "r") as f:
        assert f["folds/0/samples/x"].shape == smp.x.shape
    assert "samples" not in read_fold_curves(tmp_path / "f.h5")["folds/0"]


def test_samples_are_in_the_file_and_checked(finished):
    cfg, out = finished
    res = runner.invoke(app, ["check", str(out)])
    assert res.exit_code == 0, res.output
    r = read_results(out)
    for s in r.scurves.values():
        assert s.samples.x.shape == s.samples.f.shape == (s.points, s.samples.x.shape[1])
    with h5py.File(out, "r") as f:
        assert f["scurves/0/samples"].attrs["sample_rate_hz"] == cfg.experiment.sample_rate


def test_summary_and_endpoints_against_the_file(finished):
    cfg, out = finished
    with h5py.File(out, "r") as f:
        truth = {int(k): (float(g.attrs["frequency_hz"]), g.attrs["status"], g["response_amplitude"].shape[0],
                          float(g.attrs["experiment_time_s"]), g["response_amplitude"][()], g["force_amplitude"][()],
                          g["samples/x"][-1], g["samples/f"][-1]) for k, g in f["scurves"].items()}
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    with served(out) as address:
        s = get_json(address, "/api/summary")
        assert s["file"] == out.name and s["running"] is False and s["state"] == "finished"
        assert [r["index"] for r in s["scurves"]] == sorted(truth)
        for r in s["scurves"]:
            fr, status, n, t, X, F, sx, sf = truth[r["index"]]
            assert (r["frequency_hz"], r["status"], r["points"]) == (fr, status, n)
            assert r["experiment_time_s"] == pytest.approx(t, rel=1e-12)
            d = get_json(address, f"/api/scurve/{r['index']}")
            np.testing.assert_array_equal(d["response_amplitude"], X)
            np.testing.assert_array_equal(d["force_amplitude"], F)
        latest = get_json(address, "/api/latest")
        last = max(truth)
        assert latest["index"] == last and latest["point"] == truth[last][2] - 1
        keep = np.isfinite(truth[last][6])
        np.testing.assert_array_equal(np.float32(latest["x"]), truth[last][6][keep])
        np.testing.assert_array_equal(np.float32(latest["f"]), truth[last][7][keep])
        assert latest["sample_rate_hz"] == cfg.experiment.sample_rate
        assert request(address, "/api/scurve/7")[0] == 404
        # the page and its assets: plotly.js exactly as its wheel ships it, and no address elsewhere
        from plotly.offline import get_plotlyjs

        status, headers, body = request(address, "/assets/plotly.min.js")
        assert status == 200 and body == get_plotlyjs().encode()
        for path in ("/", "/assets/view.js"):
            status, _, page = request(address, path)
            assert status == 200 and not re.search(rb"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}/", page), path
    assert hashlib.sha256(out.read_bytes()).hexdigest() == digest   # never changed by the view


def test_the_models_scurves_on_demand(finished):
    """/api/model: null until the server has computed it, then the harmonic-balance S-curves of the
    file's stored config at its frequencies, as cbc_cli.reference computes them."""
    from cbc_cli.reference.api import reference_scurve

    cfg, out = finished
    with served(out) as address:
        deadline = time.time() + 60
        m = get_json(address, "/api/model")
        while m is None and time.time() < deadline:
            time.sleep(0.2)
            m = get_json(address, "/api/model")
    assert m is not None and m["message"] == ""
    lo, hi = cfg.amplitude_range
    for i, f in enumerate(cfg.experiment.frequency_list):
        ref = reference_scurve(cfg, f, np.linspace(lo, hi, 80))
        np.testing.assert_allclose(m["scurves"][str(i)]["force_amplitude"], ref.force_amplitude, rtol=1e-12)


def test_curves_of_a_reference_file(tmp_path):
    """/api/curves lists the FRC and the fold curve (with its cusp) of `cbc reference`'s file, each
    with its type, and the fold curve's points' kinds as the file holds them."""
    out = _reference_file(tmp_path)
    with h5py.File(out, "r") as f:
        frc_n, folds_n = f["frc/0/frequency_hz"].shape[0], f["folds/0/frequency_hz"].shape[0]
        cusp = float(f["folds/0"].attrs["cusp_frequency_hz"])
        kinds = f["folds/0/kind"][()].tolist()
    with served(out) as address:
        s = get_json(address, "/api/summary")
        assert {c["name"]: c["points"] for c in s["curves"]} == {"frc/0": frc_n, "folds/0": folds_n}
        c = get_json(address, "/api/curves")
        assert math.isfinite(cusp) and c["folds/0"]["cusp_frequency_hz"] == pytest.approx(cusp, rel=1e-12)
        assert len(c["frc/0"]["stable"]) == frc_n
        assert (c["frc/0"]["type"], c["folds/0"]["type"]) == ("frc", "folds")   # what the page draws them by
        assert c["folds/0"]["kind"] == kinds and set(kinds) == {1, -1}


def _reference_file(tmp_path):
    """`cbc reference --folds --force 1.0` of the beam over 77-86 Hz (the cusp near 78.8 Hz within)."""
    cfg = beam_config(frequencies=(77.0, 86.0), amplitude_stop=5e-4)
    path, out = tmp_path / "beam.yaml", tmp_path / "ref.h5"
    path.write_text(cfg.to_yaml())
    res = runner.invoke(app, ["reference", str(path), "-o", str(out), "--harmonics", "3", "--points", "20",
                              "--force", "1.0", "--folds"])
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.parametrize("path", [
    "/assets/../../etc/passwd", "/../../../../etc/passwd", "/assets/%2e%2e/%2e%2e/etc/passwd",
    "/assets/..%2f..%2fetc%2fpasswd", "/assets/%252e%252e/etc/passwd", "/%2e%2e/beam.h5", "/beam.h5",
    "/beam.h5.journal/", "//etc/passwd", "/assets/plotly.min.js/../../beam.h5", "/api/scurve/../../beam.h5",
    "/api/scurve/-1", "/api/scurve/0x1",
])
def test_nothing_outside_the_views_is_served(finished, path):
    _, out = finished
    with served(out) as address:
        status, _, body = request(address, path)
        assert status == 404 and b"root:" not in body and b"HDF" not in body


def test_writes_are_refused_and_a_foreign_host_is_forbidden(finished):
    _, out = finished
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    with served(out) as address:
        for method in ("POST", "PUT", "DELETE", "PATCH"):
            status, headers, _ = request(address, "/api/summary", method, body=b"{}")
            assert status == 405 and headers["Allow"] == "GET, HEAD"
        assert request(address, "/api/summary", host="evil.example:80")[0] == 403   # DNS rebinding
        assert request(address, "/api/summary", host=f"localhost:{address[1]}")[0] == 200
        status, headers, body = request(address, "/api/summary", "HEAD")
        assert status == 200 and body == b"" and int(headers["Content-Length"]) > 0
    assert hashlib.sha256(out.read_bytes()).hexdigest() == digest


def test_bad_files_are_one_line(tmp_path):
    missing = runner.invoke(app, ["view", str(tmp_path / "none.h5"), "--no-browser"])
    assert missing.exit_code == 2 and "results file not found" in missing.output
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    junk = runner.invoke(app, ["view", str(tmp_path / "junk.h5"), "--no-browser"])
    assert junk.exit_code == 2 and "not a readable HDF5 file" in junk.output
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = [1.0]
    other = runner.invoke(app, ["view", str(tmp_path / "other.h5"), "--no-browser"])
    assert other.exit_code == 2 and "not a cbc_cli results file" in other.output
    assert runner.invoke(app, ["view", str(tmp_path / "junk.h5"), "--port", "70000"]).exit_code == 2
    for res in (missing, junk, other):
        assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1


def test_another_host_is_warned_about(finished):
    """--host other than loopback: the warning that the page has no authentication (192.0.2.1,
    TEST-NET-1, is nowhere on this machine: the bind fails and nothing is served)."""
    _, out = finished
    res = runner.invoke(app, ["view", str(out), "--host", "192.0.2.1", "--port", "0", "--no-browser"])
    assert res.exit_code == 2 and "cannot serve there" in res.output
    from cbc_cli.view.server import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("localhost") and not is_loopback("192.0.2.1")
    assert not is_loopback("198.51.100.7")    # TEST-NET-2: any address not loopback's is warned about


def _scurve(cfg, f0=82.0):
    return get("stepped").run(cfg, f0)


def test_a_file_mid_run_and_a_killed_runs_file(finished, tmp_path):
    """The states a reader meets: a run in progress (its process alive: 'running', the live
    S-curve's points, the config's S-curves not started 'pending'), the same file after the
    process died ('interrupted'), and the file moved without its journal ('unfinished', the
    S-curve it cannot reach left out)."""
    cfg, _ = finished
    cfg3 = beam_config(frequencies=(82.0, 83.0, 84.0), amplitude_stop=2e-4)
    out = tmp_path / "mid.h5"
    writer = ResultsWriter(out, cfg3.to_yaml(), attrs={"rig": "simulated"})
    done = _scurve(cfg3)
    writer.commit(0, done)
    # S-curve 1 running in this process: its live file as the publisher writes it
    rec_points = 7
    live.write_json(live.live_file(writer.journal.directory, writer.journal.token, 1),
                    {"index": 1, "frequency_hz": 83.0, "strategy": "stepped", "points": rec_points,
                     "response_amplitude": list(np.linspace(1e-5, 7e-5, rec_points)),
                     "force_amplitude": list(np.linspace(0.1, 0.7, rec_points)), "time": [], "experiment_time_s": 1.5,
                     "latest": {"x": [0.0, 1e-5], "f": [0.0, 0.1], "sample_rate_hz": 1e4}, "published": time.time()})
    v = FileView(out)
    s = v.refresh()
    assert s["running"] is True and s["state"] == "running"
    assert [(r["index"], r["status"], r["points"]) for r in s["scurves"]] == [
        (0, "complete", done.points), (1, "running", rec_points), (2, "pending", 0)]
    assert v.scurve(1)["force_amplitude"][-1] == pytest.approx(0.7)
    assert v.latest()["index"] == 1
    # the same file after its process died: the run file names a pid that is gone
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    info = json.loads(live.run_file(writer.journal.directory, writer.journal.token).read_text())
    live.write_json(live.run_file(writer.journal.directory, writer.journal.token), {**info, "pid": int(dead.stdout)})
    s = FileView(out).refresh()
    assert s["running"] is False and s["state"] == "interrupted"
    assert [(r["index"], r["status"]) for r in s["scurves"]] == [(0, "complete"), (1, "interrupted")]
    # the results file moved without its journal: the linked S-curve is missing, the rest shows
    moved = tmp_path / "moved"
    moved.mkdir()
    shutil.copy(out, moved / out.name)
    s = FileView(moved / out.name).refresh()
    assert s["scurves"] == [] and s["state"] == "unfinished" and s["running"] is False
    writer.finish()
    s = FileView(out).refresh()
    assert s["state"] == "finished" and [r["status"] for r in s["scurves"]] == ["complete"]


def test_the_view_keeps_its_last_reading_while_the_writer_replaces_the_file(finished, tmp_path):
    """A reader polling a file that is replaced 200 times under it (the writer's rename) never
    fails: every reading is a whole file (one of the two versions), or the last one marked busy."""
    cfg, src = finished
    out = tmp_path / "swap.h5"
    shutil.copy(src, out)
    small = tmp_path / "small.h5"
    with h5py.File(src, "r") as a, h5py.File(small, "w") as b:
        for k, val in a.attrs.items():
            b.attrs[k] = val
        b.create_group("scurves")
        a.copy(a["scurves/0"], b["scurves"], name="0")
    v = FileView(out)
    stop = threading.Event()

    def swap():
        for j in range(200):
            tmp = out.with_name("swap.h5.tmp")
            shutil.copy(small if j % 2 else src, tmp)
            os.replace(tmp, out)
        stop.set()

    t = threading.Thread(target=swap)
    t.start()
    seen = set()
    while not stop.is_set():
        s = v.refresh()
        seen.add((s["state"], len(s["scurves"])))
    t.join()
    assert seen <= {("finished", 1), ("finished", 2), ("busy", 1), ("busy", 2)}, seen


def test_the_merge_at_a_runs_end_never_hides_an_s_curve(tmp_path):
    """A reader polling as fast as it can while the writer merges the journal into one file (the
    file replaced, then its journal removed) sees every committed S-curve at every reading, 15
    merges over: a reading that meets a link into a journal already gone is busy, not shorter."""
    cfg = beam_config(frequencies=(82.0, 83.0, 84.0), amplitude_stop=1e-4)
    curves = [_scurve(cfg, f) for f in (82.0, 83.0, 84.0)]
    for j in range(15):
        out = tmp_path / f"m{j}.h5"
        writer = ResultsWriter(out, cfg.to_yaml(), attrs={"rig": "simulated"})
        for i, c in enumerate(curves):
            writer.commit(i, c)
        v = FileView(out)
        assert [r["points"] for r in v.refresh()["scurves"]] == [c.points for c in curves]
        stop = threading.Event()
        counts = []

        def poll():
            while not stop.is_set():
                s = v.refresh()
                counts.append(sum(r["points"] for r in s["scurves"] if r["status"] != "pending"))

        t = threading.Thread(target=poll)
        t.start()
        writer.finish()
        time.sleep(0.01)
        stop.set()
        t.join()
        assert set(counts) == {sum(c.points for c in curves)}, counts
        assert v.refresh()["state"] == "finished"


# the Dask case (13 s: a cluster started) runs in make bench; make test checks the view in the run's
# process here and the workers' points through the scheduler in test_batch
@pytest.mark.parametrize("dask", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["local", "dask"])
def test_run_with_view_grows_while_it_runs(tmp_path, dask):
    """cbc run --view on `cbc target serve` at pace 5 (2), in the run's process and on a Dask
    cluster's worker (whose points come through the scheduler, not a shared disk): the serving
    line comes first, the summary shows a running S-curve's points one by one (points seen
    between 0 and the S-curve's last), each running S-curve shown is a prefix of the S-curve the
    file ends with, the summary grows and ends as the file; the page stops with the run. The
    target drops 2 % of its datagrams: the link's lost datagrams show while an S-curve runs,
    never fall, and end as the file's."""
    data = {"name": "held-out-beam",
            "system": {"mass": 1.0, "natural_frequency": 75.0, "damping_ratio": 0.004,
                       "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 2.0e11}}]},
            "controller": {"kp": 0.0, "kd": 400.0},
            "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 1.5e-4, "amplitude_step": 1e-5},
            "experiment": {"frequencies": [80.0, 81.0], "sample_rate": 10000.0, "harmonics": 5}}
    path, out = tmp_path / "beam.yaml", tmp_path / "beam.h5"
    path.write_text(yaml.safe_dump(data))
    with contextlib.ExitStack() as stack:
        # pace 5 (2 on Dask: a worker's points take one more 0.2 s hop, and a 0.4 s S-curve would
        # leave them a single chance to be seen running)
        address = stack.enter_context(served_target(path, 2.0 if dask else 5.0, "--drop-packets", "0.02"))
        extra = []
        if dask:
            from dask.distributed import LocalCluster

            cluster = stack.enter_context(LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                                       dashboard_address=None, host="127.0.0.1"))
            extra = ["--scheduler", cluster.scheduler_address]
        proc = subprocess.Popen([CBC, "run", str(path), "--target", address, "-o", str(out), "--view",
                                 "--view-port", "0", "--quiet", *extra], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        timer = threading.Timer(120, proc.kill)
        timer.start()
        try:
            line = proc.stdout.readline()
            m = re.match(r"serving http://127\.0\.0\.1:(\d+)/ \((.*)\)$", line.strip())
            assert m and m.group(2) == str(out), line
            address_view = ("127.0.0.1", int(m.group(1)))
            seen, shown, lost, lost_running = [], [], [], []
            while proc.poll() is None:
                try:
                    s = get_json(address_view, "/api/summary")
                    seen.append([(r["status"], r["points"]) for r in s["scurves"]])
                    lost.append(s["link"]["lost_packets"])
                    lost_running += [r["lost_packets"] for r in s["scurves"] if r["status"] == "running"]
                    for r in s["scurves"]:
                        if r["status"] == "running" and r["points"] > 0:
                            shown.append(get_json(address_view, f"/api/scurve/{r['index']}"))
                except (OSError, http.client.HTTPException, AssertionError, ValueError):
                    pass    # the page stops with the run: the last request may be cut
                time.sleep(0.05)
            rest = proc.stdout.read()
        finally:
            timer.cancel()
    assert proc.returncode == 0, proc.stderr.read()
    assert "held-out-beam: stepped CBC" in rest
    running = {p for rows in seen for st, p in rows if st == "running"}
    assert any(0 < p < 15 for p in running), running        # points shown before the S-curve ended
    totals = [sum(p for _, p in rows) for rows in seen]
    assert totals == sorted(totals) and len(set(totals)) >= 4 and totals[-1] == 30, (totals, seen)
    with pytest.raises(OSError):   # the page stopped with the run
        request(address_view, "/api/summary")
    final = read_results(out).scurves
    shown = [v for v in shown if v["status"] == "running"]
    assert shown
    for v in shown:   # what was shown running is what the file holds, point for point
        n = len(v["response_amplitude"])
        ref = final[v["index"]]
        assert 0 < n <= ref.points
        np.testing.assert_allclose(v["response_amplitude"], ref.response_amplitude[:n], rtol=1e-12)
        np.testing.assert_allclose(v["force_amplitude"], ref.force_amplitude[:n], rtol=1e-12)
    # the link's health, as the file holds it, and shown while the S-curves ran
    with h5py.File(out, "r") as f:
        lost_file = sum(int(g.attrs["lost_packets"]) for g in f["scurves"].values())
        recaptured = sum(int(g.attrs["recaptured_periods"]) for g in f["scurves"].values())
    link = FileView(out).refresh()["link"]
    assert (link["lost_packets"], link["recaptured_periods"], link["safety"]) == (lost_file, recaptured, [])
    assert lost_file > 0 and any(n for n in lost_running), (lost_file, lost_running)   # not only at a commit
    assert lost == sorted(lost) and lost[-1] <= lost_file, lost


def test_a_folds_run_with_view_shows_the_fold_curve_growing(tmp_path):
    """cbc run of the shipped folds config with --view through `cbc target serve` at pace 10: the
    seeding S-curve's points while it runs, then the fold curve point by point (each fold point
    is committed as it is found), never shrinking, ending as the file's /folds/0."""
    from cbc_cli.config import safe_load

    from .helpers import CONFIGS

    data = safe_load((CONFIGS / "duffing-folds.yaml").read_text())
    path, out = tmp_path / "folds.yaml", tmp_path / "folds.h5"
    path.write_text(yaml.safe_dump(data))
    with served_target(path, 10.0) as address:
        proc = subprocess.Popen([CBC, "run", str(path), "--target", address, "-o", str(out), "--view",
                                 "--view-port", "0", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        timer = threading.Timer(120, proc.kill)
        timer.start()
        try:
            m = re.match(r"serving http://127\.0\.0\.1:(\d+)/", proc.stdout.readline().strip())
            assert m
            address_view = ("127.0.0.1", int(m.group(1)))
            seed_running, folds = [], []
            while proc.poll() is None:
                try:
                    s = get_json(address_view, "/api/summary")
                    seed_running += [r["points"] for r in s["scurves"] if r["status"] == "running"]
                    folds.append(sum(c["points"] for c in s["curves"] if c["name"].startswith("folds/")))
                except (OSError, http.client.HTTPException, AssertionError, ValueError):
                    pass
                time.sleep(0.05)
        finally:
            timer.cancel()
    assert proc.returncode == 0, proc.stderr.read()
    with h5py.File(out, "r") as f:
        n_file = len(f["folds/0/force_amplitude"])
        n_seed = len(f["scurves/0/response_amplitude"])
    assert any(0 < n < n_seed for n in seed_running), seed_running       # the seed while it ran
    assert folds == sorted(folds) and len(set(folds)) >= 5 and folds[-1] == n_file >= 16, folds


def test_stability_labels_reach_the_page(tmp_path):
    """An S-curve's stable_from_data goes to /api/scurve/<i> point for point (here the one-mode
    rule, stable where dF_f/dX_f > 0, as labels)."""
    from cbc_cli.store import ResultsWriter

    cfg = beam_config(amplitude_stop=4e-4)
    s = _scurve(cfg, 83.25)
    s.stable_from_data = (np.gradient(s.force_amplitude, s.response_amplitude) > 0).astype(np.int8)
    assert 0 < s.stable_from_data.sum() < s.points    # both kinds present (the S-curve folds)
    out = tmp_path / "labels.h5"
    w = ResultsWriter(out, cfg.to_yaml(), attrs={"rig": "simulated"})
    w.commit(0, s)
    w.finish()
    with served(out) as address:
        assert get_json(address, "/api/scurve/0")["stable"] == s.stable_from_data.tolist()


def test_a_taken_view_port_is_a_warning_and_the_run_goes_on(tmp_path):
    """cbc run --view on a port another program holds: one warning naming it, and the run, not
    its page, is what counts (exit 0, the file written)."""
    import socket

    cfg = beam_config(amplitude_stop=5e-5)
    path, out = tmp_path / "b.yaml", tmp_path / "b.h5"
    path.write_text(cfg.to_yaml())
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    port = holder.getsockname()[1]
    try:
        proc = subprocess.run([CBC, "run", str(path), "-o", str(out), "--view", "--view-port", str(port), "--quiet"],
                              capture_output=True, text=True, timeout=120)
    finally:
        holder.close()
    assert proc.returncode == 0, proc.stderr
    assert f"--view: cannot serve on 127.0.0.1:{port}" in proc.stderr and "Traceback" not in proc.stderr
    assert "serving" not in proc.stdout and out.exists()


def test_the_page_in_chromium(finished, tmp_path):
    """The page as a browser shows it: headless Chromium renders it (its scripts run) and the
    status table holds the file's S-curves as text."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if chromium is None:
        pytest.skip("no Chromium installed (the endpoints it reads are tested above)")
    _, out = finished
    with h5py.File(out, "r") as f:
        truth = [(k, float(g.attrs["frequency_hz"]), g.attrs["status"], g["response_amplitude"].shape[0])
                 for k, g in sorted(f["scurves"].items(), key=lambda kv: int(kv[0]))]
    with served(out) as (host, port):
        dom = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path}",
                              "--virtual-time-budget=6000", "--dump-dom", f"http://{host}:{port}/"],
                             capture_output=True, text=True, timeout=120).stdout
    body = dom[dom.find('<table id="status"'):]
    body = body[:body.find("</table>")]
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", body[body.find("<tbody"):], re.S)
    cells = [[re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", r, re.S)] for r in rows]
    assert [(c[0], float(c[1]), c[2], int(c[3])) for c in cells] == truth
    assert 'class="main-svg"' in dom    # plotly drew
    # a file with curves: the FRC and the fold curve drawn in their own sections, the fold curve's
    # 2 force_std bars and its cusp among them
    (tmp_path / "ref").mkdir()
    ref = _reference_file(tmp_path / "ref")
    with served(ref) as (host, port):
        dom = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu",
                              f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=6000", "--dump-dom",
                              f"http://{host}:{port}/"], capture_output=True, text=True, timeout=120).stdout
    for box in ("frc-box", "folds-box"):
        start = dom.find(f'<section id="{box}"')
        section = dom[start:dom.find("</section>", start)]
        assert start >= 0 and "hidden" not in section[:section.find(">")] and 'class="main-svg"' in section, box
    assert "folds/0 cusp" in dom     # the cusp's trace, by its legend
