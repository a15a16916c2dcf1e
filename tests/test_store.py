"""The HDF5 layout of DESIGN.md: round trip, exact names and shapes, the external checker."""

import subprocess
import sys

import h5py
import numpy as np
import pytest

from cbc_cli.config import parse_config, safe_load
from cbc_cli.results import SCurve
from cbc_cli.store import ResultsWriter, read_results
from cbc_cli.strategies import get

from .helpers import CHECK_RESULTS, beam_config


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    cfg = beam_config("offline", frequencies=(80.0, 83.25), amplitude_stop=2e-4, amplitude_step=2e-5)
    path = tmp_path_factory.mktemp("store") / "r.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    curves = {i: get("offline").run(cfg, f) for i, f in enumerate(cfg.experiment.frequency_list)}
    for i, s in curves.items():
        writer.commit(i, s)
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


def test_external_checker_accepts_the_file(written):
    _, path, _ = written
    out = subprocess.run([sys.executable, str(CHECK_RESULTS), str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("ok:")


def test_commits_are_atomic_files(tmp_path, written):
    # each commit leaves a complete file and no temporary beside it
    cfg, _, curves = written
    path = tmp_path / "a.h5"
    writer = ResultsWriter(path, cfg.to_yaml())
    writer.commit(0, curves[0])
    assert sorted(read_results(path).scurves) == [0]
    writer.commit(1, curves[1])
    assert sorted(read_results(path).scurves) == [0, 1]
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]
