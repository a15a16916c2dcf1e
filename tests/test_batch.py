"""Parallel and distributed batches with real processes; kill-safety and resume."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli import batch
from cbc_cli.cli import app
from cbc_cli.config import parse_config
from cbc_cli.results import SCurve
from cbc_cli.store import read_results

from .helpers import assert_layout

CBC = os.path.join(os.path.dirname(sys.executable), "cbc")

# nondimensional Duffing, 6 frequencies, noisy: ~0.4 s of wall time per S-curve, so a run
# lasts a few seconds and can be killed between and during S-curves
SLOW = {
    "name": "slow",
    "system": {"mass": 1.0, "stiffness": 1.0, "damping": 1.0,
               "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.0}}]},
    "controller": {"kp": 0.0, "kd": 2.0},
    "strategy": {"type": "stepped", "amplitude_start": 0.1, "amplitude_stop": 6.0, "amplitude_step": 0.1,
                 "tol_convergence": 1e-6, "lms_step": 4e-4},
    "experiment": {"frequencies": [0.60, 0.62, 0.64, 0.66, 0.68, 0.70], "sample_rate": 200.0,
                   "measurement_noise": 1e-7, "seed": 11},
}


def slow_config():
    return parse_config(SLOW)


def write_config(tmp_path):
    import yaml

    path = tmp_path / "slow.yaml"
    path.write_text(yaml.safe_dump(SLOW))
    return path


def assert_same_scurves(a: dict, b: dict):
    assert sorted(a) == sorted(b)
    for i in a:
        for name in SCurve.dataset_names():
            x, y = getattr(a[i], name), getattr(b[i], name)
            assert (x is None) == (y is None), name
            if x is not None:
                assert np.array_equal(x, y), (i, name)
        assert np.array_equal(a[i].history.time, b[i].history.time)
        assert np.array_equal(a[i].history.invasiveness, b[i].history.invasiveness)
        assert a[i].status == b[i].status and a[i].experiment_time_s == b[i].experiment_time_s


@pytest.fixture(scope="module")
def serial():
    cfg = slow_config()
    out = batch.run_batch(cfg, list(range(6)), workers=1)
    assert all(s.status == "complete" for s in out.scurves.values())
    return out.scurves


def test_local_processes_equal_serial(serial):
    out = batch.run_batch(slow_config(), list(range(6)), workers=2)
    assert_same_scurves(out.scurves, serial)


def test_workers_write_their_own_journal_files_and_the_merge_equals_serial(tmp_path, serial):
    from cbc_cli.store import ResultsWriter

    path = tmp_path / "r.h5"
    writer = ResultsWriter(path, slow_config().to_yaml())
    out = batch.run_batch(slow_config(), list(range(6)), writer, workers=2)
    assert all(type(row).__name__ == "Summary" for row in out.scurves.values())  # no arrays came back
    assert writer.committed() == list(range(6))
    writer.finish()
    assert_same_scurves(read_results(path).scurves, serial)
    assert [p.name for p in tmp_path.iterdir()] == ["r.h5"]


def test_dask_local_cluster_equals_serial(serial):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster:
        out = batch.run_batch(slow_config(), list(range(6)), scheduler=cluster.scheduler_address)
    assert_same_scurves(out.scurves, serial)


def test_dask_workers_report_their_points_while_they_run():
    """A worker's S-curve publishes its progress through the scheduler every 0.2 s (no shared
    disk): the client sees each S-curve grow and never past the S-curve it gets back; the
    scheduler keeps nothing of the run afterwards. Two S-curves of SLOW at 16x its sample rate
    on one worker: ~1.4 s of wall each, so several reports each."""
    from dask.distributed import LocalCluster

    cfg = parse_config({**SLOW, "experiment": {**SLOW["experiment"], "frequencies": [0.64, 0.66],
                                               "sample_rate": 3200.0}})
    reports = []
    events = batch.BatchEvents(point=lambda i, done, total: reports.append((i, done, total)))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      host="127.0.0.1") as cluster:
        out = batch.run_batch(cfg, [0, 1], scheduler=cluster.scheduler_address, events=events, keep=True)
        left = cluster.scheduler.get_metadata(["cbc-live"], default={})
    assert [out.scurves[i].status for i in (0, 1)] == ["complete", "complete"]
    assert len(reports) >= 3, reports
    for i in {i for i, _, _ in reports}:
        done = [d for j, d, _ in reports if j == i]
        assert done == sorted(done) and 0 < done[0] and done[-1] <= out.scurves[i].points, (i, reports)
    assert max(len([1 for j, _, _ in reports if j == i]) for i in (0, 1)) >= 2, reports   # one seen growing
    assert all(v is None for v in left.values()), left


def test_unreachable_scheduler_is_one_line(tmp_path):
    res = CliRunner().invoke(app, ["run", str(write_config(tmp_path)), "-o", str(tmp_path / "r.h5"),
                                   "--scheduler", "tcp://127.0.0.1:9"])
    assert res.exit_code == 2 and "cannot connect" in res.output


def wait_for(path, committed, proc, timeout=120):
    """Poll until the results file holds ``committed`` S-curves (or the process ends)."""
    start = time.time()
    while time.time() - start < timeout:
        if proc.poll() is not None:
            return
        try:
            if path.exists() and len(read_results(path, require_scurves=False).scurves) >= committed:
                return
        except Exception:
            pass  # the file is replaced atomically; a read can race the rename
        time.sleep(0.02)


def children(pid):
    try:
        return [int(c) for c in open(f"/proc/{pid}/task/{pid}/children").read().split()]
    except OSError:
        return []


def alive(pid):
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("committed,workers", [(0, 1), (3, 1), (1, 2)])   # none, several, two workers
def test_sigkill_leaves_readable_file_and_resume_completes(tmp_path, serial, committed, workers):
    cfg_path = write_config(tmp_path)
    out = tmp_path / "r.h5"
    proc = subprocess.Popen([CBC, "run", str(cfg_path), "-o", str(out), "--workers", str(workers), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_for(out, committed, proc)
    if committed:
        time.sleep(0.15)  # kill in the middle of the next S-curve, not on a boundary
    pool = children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # the workers do not outlive the parent (they would wait on their task queue forever)
    deadline = time.time() + 5
    while any(alive(c) for c in pool) and time.time() < deadline:
        time.sleep(0.05)
    assert not any(alive(c) for c in pool), pool
    assert_layout(out)
    partial = read_results(out, require_scurves=False).scurves
    assert len(partial) >= committed
    assert len(partial) < 6
    res = subprocess.run([CBC, "run", str(cfg_path), "-o", str(out), "--resume", "--workers", str(workers), "--quiet"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert_same_scurves(read_results(out).scurves, serial)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5", "slow.yaml"]  # merged, journal gone


SLOW_MERGE = """
import sys, time
from cbc_cli.store import ResultsWriter
finish = ResultsWriter.finish
def slow_finish(self):  # the final pass of the merge (every S-curve copied already): make it last
    open({marker!r}, "w").close()
    time.sleep(3.0)
    return finish(self)
ResultsWriter.finish = slow_finish
sys.argv = ["cbc", "run", {config!r}, "-o", {out!r}, "--workers", "1", "--quiet"]
from cbc_cli.cli import app
app()
"""


def test_sigkill_during_the_final_merge_keeps_every_scurve_and_resume_merges(tmp_path, serial):
    cfg_path = write_config(tmp_path)
    out = tmp_path / "r.h5"
    marker = tmp_path / "merging"
    code = SLOW_MERGE.format(marker=str(marker), config=str(cfg_path), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not marker.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)  # every S-curve linked and copied into the merge, not yet renamed over
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert out.with_name("r.h5.merge.tmp").exists()  # the merge, not renamed over
    assert_layout(out)  # still the linked file: every S-curve, through its journal
    assert_same_scurves(read_results(out).scurves, serial)
    res = subprocess.run([CBC, "run", str(cfg_path), "-o", str(out), "--resume", "--workers", "1", "--quiet"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "removed r.h5.merge.tmp" in res.stderr
    assert_same_scurves(read_results(out).scurves, serial)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["merging", "r.h5", "slow.yaml"]


def test_ctrl_c_marks_running_interrupted_and_exits_130(tmp_path, serial):
    cfg_path = write_config(tmp_path)
    out = tmp_path / "r.h5"
    proc = subprocess.Popen([CBC, "run", str(cfg_path), "-o", str(out), "--workers", "1", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(out, 2, proc)
    time.sleep(0.5 * serial[2].wall_time_s)  # half-way through the third S-curve
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    scurves = read_results(out).scurves
    statuses = [scurves[i].status for i in sorted(scurves)]
    assert statuses.count("interrupted") == 1 and statuses[-1] == "interrupted"
    assert statuses.count("complete") >= 2
    interrupted = scurves[max(scurves)]
    assert 0 < interrupted.points < serial[max(scurves)].points  # the partial curve is kept
    res = subprocess.run([CBC, "run", str(cfg_path), "-o", str(out), "--resume", "--workers", "1", "--quiet"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert_same_scurves(read_results(out).scurves, serial)


def test_ctrl_c_with_two_workers_keeps_the_partial_scurves_and_resumes(tmp_path, serial):
    """Ctrl-C while both workers measure: each running S-curve is kept as interrupted, and
    --resume completes the campaign as a serial run measures it. The S-curves at 4x SLOW's
    sample rate (0.8 s of wall each, not 0.2 s: at 0.2 s a loaded machine's Ctrl-C, timed from
    the second commit, once landed after the last S-curve, in the final merge)."""
    import yaml

    slower = {**SLOW, "experiment": {**SLOW["experiment"], "sample_rate": 4 * SLOW["experiment"]["sample_rate"]}}
    cfg_path, out = tmp_path / "slower.yaml", tmp_path / "r.h5"
    cfg_path.write_text(yaml.safe_dump(slower))
    proc = subprocess.Popen([CBC, "run", str(cfg_path), "-o", str(out), "--workers", "2", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(out, 2, proc)
    time.sleep(2.0 * serial[2].wall_time_s)   # about half-way through the two running S-curves
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    scurves = read_results(out).scurves
    interrupted = [s for s in scurves.values() if s.status == "interrupted"]
    assert interrupted and all(s.message == "interrupted by the user" for s in interrupted)
    assert all(0 < s.points < 60 for s in interrupted)   # the partial curves are kept
    res = subprocess.run([CBC, "run", str(cfg_path), "-o", str(out), "--resume", "--quiet"], capture_output=True,
                         text=True)
    assert res.returncode == 0, res.stderr
    resumed = read_results(out).scurves
    assert sorted(resumed) == list(range(6)) and all(s.status == "complete" for s in resumed.values())
    # the same S-curves a serial run measures (the one-worker Ctrl-C test compares every dataset)
    assert [s.points for s in resumed.values()] == [serial[i].points for i in sorted(serial)]


def test_resume_refuses_another_configs_file(tmp_path):
    cfg_path = write_config(tmp_path)
    out = tmp_path / "r.h5"
    other = tmp_path / "other.yaml"
    other.write_text(cfg_path.read_text().replace("seed: 11", "seed: 12"))
    CliRunner().invoke(app, ["validate", str(cfg_path)])
    from cbc_cli.store import ResultsWriter

    ResultsWriter(out, slow_config().to_yaml())
    res = CliRunner().invoke(app, ["run", str(other), "-o", str(out), "--resume"])
    assert res.exit_code == 2 and "different config" in res.output


def test_failed_scurve_does_not_stop_the_others(tmp_path, monkeypatch):
    from cbc_cli import tasks

    real = tasks.run_scurve

    def flaky(config, index, on_point=None):
        if index == 1:
            raise RuntimeError("simulated worker fault")
        return real(config, index, on_point)

    monkeypatch.setattr(tasks, "run_scurve", flaky)
    cfg_path = write_config(tmp_path)
    res = CliRunner().invoke(app, ["run", str(cfg_path), "-o", str(tmp_path / "r.h5"), "--workers", "1"])
    assert res.exit_code == 1
    assert "1 S-curve(s) did not complete: 1 (diverged: failed: RuntimeError: simulated worker fault)" in res.output
    scurves = read_results(tmp_path / "r.h5").scurves
    assert [scurves[i].status for i in range(6)] == ["complete", "diverged"] + ["complete"] * 4


def test_diverged_scurves_reported_in_summary_and_exit_code(tmp_path):
    import yaml

    cfg = dict(SLOW, controller={"kp": 0.0, "kd": -5.0})  # negative damping: the loop runs away
    cfg["experiment"] = dict(SLOW["experiment"], frequencies=[0.6, 0.7])
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    res = CliRunner().invoke(app, ["run", str(path), "-o", str(tmp_path / "r.h5"), "--workers", "1"])
    assert res.exit_code == 1
    assert "2 S-curve(s) did not complete" in res.output and "diverged" in res.output
