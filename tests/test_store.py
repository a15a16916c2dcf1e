"""The HDF5 results layout: round trip, exact names and shapes, the checkers; the journal."""

import h5py
import numpy as np
import pytest

from cbc_cli.config import parse_config, safe_load
from cbc_cli.results import SCurve
from cbc_cli.store import ResultsWriter, read_results
from cbc_cli.strategies import get

from .helpers import assert_layout, beam_config, shared_checker_output


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    cfg = beam_config("offline", frequencies=(80.0, 83.25), amplitude_stop=2e-4, amplitude_step=2e-5)
    path = tmp_path_factory.mktemp("store") / "r.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    curves = {i: get("offline").run(cfg, f) for i, f in enumerate(cfg.experiment.frequency_list)}
    for i, s in curves.items():
        writer.commit(i, s)
    writer.finish()
    return cfg, path, curves


def test_round_trip_is_exact(written):
    cfg, path, curves = written
    back = read_results(path)
    assert parse_config(safe_load(back.config_yaml)).resolved() == cfg.resolved()
    assert sorted(back.scurves) == sorted(curves)
    for i, s in curves.items():
        r = back.scurves[i]
        for name in SCurve.dataset_names():
            a, b = getattr(s, name), getattr(r, name)
            assert (a is None) == (b is None), name
            if a is not None:
                assert np.array_equal(a, b), name
        for name in SCurve.ATTRS:
            assert getattr(s, name) == getattr(r, name), name
        for name in ("time", "reference_amplitude", "response_amplitude", "invasiveness"):
            assert np.array_equal(getattr(s.history, name), getattr(r.history, name))


def test_layout_names_shapes_and_units(written):
    cfg, path, _ = written
    H = cfg.experiment.harmonics
    with h5py.File(path, "r") as f:
        assert {"cbc_version", "config", "created"} <= set(f.attrs)
        assert sorted(f["scurves"]) == ["0", "1"]
        g = f["scurves/1"]
        assert g.attrs["frequency_hz"] == 83.25
        assert g.attrs["strategy"] == "offline"
        assert g.attrs["status"] == "complete"
        assert g.attrs["experiment_time_s"] > 0 and g.attrs["wall_time_s"] > 0
        n = g["response_amplitude"].shape[0]
        for name in ("response_amplitude", "force_amplitude", "reference_amplitude", "invasiveness", "time", "corrections"):
            assert g[name].shape == (n,), name
        for name in ("response_harmonics", "force_harmonics"):
            assert g[name].shape == (n, 2 * H + 1)
        h = g["response_harmonics"][()]
        assert np.allclose(np.hypot(h[:, 1], h[:, 2]), g["response_amplitude"][()], rtol=1e-12)
        assert set(g["history"]) == {"time", "reference_amplitude", "response_amplitude", "invasiveness"}
        rows = g["history/time"].shape[0]
        assert rows >= n * cfg.strategy.interval_periods  # one row per period, >= 10 per point
        assert np.all(np.diff(g["time"][()]) > 0)


def test_cbc_check_accepts_the_file(written):
    _, path, _ = written
    assert_layout(path)


def test_shared_checker_accepts_the_file(written):
    _, path, _ = written
    code, out = shared_checker_output(path)
    assert code == 0 and out.startswith("ok:"), out


def links(path):
    with h5py.File(path, "r") as f:
        return {n: type(f["scurves"].get(n, getlink=True)).__name__ for n in f["scurves"]}


def test_commits_cost_the_scurve_not_the_file(tmp_path, written):
    # while the run lasts the results file holds links: one S-curve more adds a link (well under
    # a kilobyte), whatever the S-curves weigh; each S-curve's data is a journal file of its own
    cfg, _, curves = written
    path = tmp_path / "a.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    sizes = [path.stat().st_size]
    for i in range(12):
        writer.commit(i, curves[i % 2])
        sizes.append(path.stat().st_size)
        assert sorted(read_results(path).scurves) == list(range(i + 1))  # readable at every step
    data = writer.journal.file(0).stat().st_size
    growth = (sizes[-1] - sizes[0]) / 12
    print(f"results file {sizes[0]} -> {sizes[-1]} bytes over 12 commits; one S-curve's journal file {data} bytes")
    assert growth < 0.05 * data and growth < 1024
    assert set(links(path).values()) == {"ExternalLink"}
    # the merge is built as the S-curves come (while workers would simulate), not at the end
    assert sorted(writer._merged["scurves"], key=int) == [str(i) for i in range(12)]
    assert writer.merge_path.exists()
    writer.finish()
    # merged: one self-contained file, no journal, no temporary
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]
    assert set(links(path).values()) == {"HardLink"}
    back = read_results(path).scurves
    for i in range(12):
        assert np.array_equal(back[i].force_harmonics, curves[i % 2].force_harmonics)
    assert_layout(path)


def test_a_partial_file_is_read_through_its_links_from_anywhere(tmp_path, written, monkeypatch):
    cfg, _, curves = written
    path = tmp_path / "run" / "a.h5"
    path.parent.mkdir()
    writer = ResultsWriter(path, cfg.to_yaml())
    writer.commit(0, curves[0])
    monkeypatch.chdir("/")  # HDF5 resolves the links against the file's own folder
    assert np.array_equal(read_results(path).scurves[0].response_harmonics, curves[0].response_harmonics)
    assert_layout(path)


def test_resume_uses_its_own_journal_and_removes_what_is_stale(tmp_path, written):
    cfg, _, curves = written
    path = tmp_path / "a.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    writer.commit(0, curves[0])
    writer.commit(1, curves[1])
    writer.journal.write(3, curves[1])                       # finished, killed before its link
    journal = writer.journal.directory
    (journal / "0badc0de-2.h5").write_bytes(b"another run's")  # leftovers of an earlier run
    (journal / f"{writer.journal.token}-4.h5.tmp").write_bytes(b"half")
    (path.with_name("a.h5.tmp")).write_bytes(b"half-written")
    again = ResultsWriter(path, cfg.to_yaml(), resume=True)
    notes = " | ".join(again.notes)
    assert again.committed() == [0, 1, 3]
    assert "S-curve 3" in notes and "kept" in notes
    assert "a.h5.tmp" in notes and "stale file(s)" in notes
    assert sorted(p.name for p in journal.iterdir()) == sorted(   # and the resumed run's own record
        [f"{writer.journal.token}-{i}.h5" for i in (0, 1, 3)] + [f"{writer.journal.token}.run"])
    assert not path.with_name("a.h5.tmp").exists()
    again.finish()
    assert sorted(read_results(path).scurves) == [0, 1, 3] and not journal.exists()


def test_a_missing_journal_file_is_one_line_and_runs_again_on_resume(tmp_path, written):
    from typer.testing import CliRunner

    from cbc_cli.cli import app
    from cbc_cli.store import ResultsError

    cfg, _, curves = written
    path = tmp_path / "a.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    writer.commit(0, curves[0])
    writer.commit(1, curves[1])
    writer.journal.file(1).unlink()
    with pytest.raises(ResultsError, match=r"/scurves/1 links to a.h5.journal/.*which is missing"):
        read_results(path)
    res = CliRunner().invoke(app, ["check", str(path)])
    assert res.exit_code == 1 and res.output.count("\n") == 1 and "/scurves/1" in res.output, res.output
    again = ResultsWriter(path, cfg.to_yaml(), resume=True)
    assert again.committed() == [0] and any("runs again" in n for n in again.notes)


def test_resuming_a_merged_file_keeps_its_data_without_copying_it(tmp_path, written):
    # a self-contained file (e.g. interrupted S-curves merged at Ctrl-C) is hard-linked into the
    # journal and its S-curves linked from there; the merge at the end rebuilds one file
    cfg, path, curves = written
    target = tmp_path / "m.h5"
    import shutil

    shutil.copyfile(path, target)
    inode = target.stat().st_ino
    writer = ResultsWriter(target, cfg.to_yaml(), resume=True)
    assert writer.committed() == [0, 1]
    base = next(writer.journal.directory.glob("*-base.h5"))
    assert base.stat().st_ino == inode  # the same file, hard-linked: no copy
    writer.commit(2, curves[0])
    writer.finish()
    back = read_results(target).scurves
    assert sorted(back) == [0, 1, 2]
    assert np.array_equal(back[1].force_harmonics, curves[1].force_harmonics)
    assert set(links(target).values()) == {"HardLink"} and not writer.journal.directory.exists()
