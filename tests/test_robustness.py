"""Robustness: fuzzed configs, term properties, determinism, bad results files, flat memory."""

import copy
import math
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import Config, ConfigError, load_config, parse_config
from cbc_cli.nonlinearity import REGISTRY
from cbc_cli.results import SCurve
from cbc_cli.strategies import get

from .helpers import CONFIGS, beam_config

runner = CliRunner()

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
documents = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=12), inner, max_size=5)), max_leaves=20)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=documents)
def test_any_yaml_document_is_a_config_or_a_config_error(tmp_path, doc):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(doc))
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc)
    else:
        assert isinstance(cfg, Config)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_any_text_is_a_config_or_a_config_error(tmp_path, text):
    path = tmp_path / "c.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        load_config(path)
    except ConfigError as exc:
        assert "\n" not in str(exc)


BASE = yaml.safe_load((CONFIGS / "beam-cubic-stepped.yaml").read_text().replace("3.0e11", "3.0e+11"))


def paths(node, prefix=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from paths(v, prefix + (k,))
    elif isinstance(node, list):
        for j, v in enumerate(node):
            yield prefix + (j,)
            yield from paths(v, prefix + (j,))


ALL_PATHS = list(paths(BASE))


@settings(max_examples=400, deadline=None)
@given(where=st.sampled_from(ALL_PATHS), value=scalars, drop=st.booleans())
def test_mutated_valid_config_is_a_config_or_a_config_error(where, value, drop):
    doc = copy.deepcopy(BASE)
    node = doc
    for part in where[:-1]:
        node = node[part]
    if drop and isinstance(node, dict):
        del node[where[-1]]
    else:
        node[where[-1]] = value
    try:
        cfg = parse_config(doc)
    except ConfigError as exc:
        assert "\n" not in str(exc)
    else:
        assert cfg.system.mass > 0 and all(math.isfinite(f) for f in cfg.experiment.frequency_list)


TERM_EXAMPLES = {
    "polynomial_stiffness": st.dictionaries(st.sampled_from([1, 2, 3, 4, 5, 1.5, 2.5]),
                                            st.floats(-1e12, 1e12), min_size=1, max_size=4).map(
        lambda c: {"type": "polynomial_stiffness", "coefficients": c}),
    "piecewise_linear": st.tuples(st.floats(-1e5, 1e5), st.floats(0, 1e-3)).map(
        lambda p: {"type": "piecewise_linear", "stiffness": p[0], "clearance": p[1]}),
    "quadratic_damping": st.floats(-100, 100).map(lambda c: {"type": "quadratic_damping", "coefficient": c}),
    "coulomb_friction": st.floats(0, 10).map(lambda f: {"type": "coulomb_friction", "force": f}),
}


def term_from(spec):
    return REGISTRY[spec["type"]].model_validate(spec)


def test_registry_is_covered():
    assert set(TERM_EXAMPLES) == set(REGISTRY)


@pytest.mark.parametrize("name", sorted(REGISTRY))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_term_is_odd(name, data):
    term = term_from(data.draw(TERM_EXAMPLES[name]))
    x = np.array(data.draw(st.lists(st.floats(-2e-3, 2e-3), min_size=1, max_size=20)))
    v = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=x.size, max_size=x.size)))
    assert np.allclose(term.evaluate(-x, -v), -term.evaluate(x, v), rtol=1e-12, atol=0)


@pytest.mark.parametrize("name", sorted(REGISTRY))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_terms_are_continuous_where_the_papers_are(name, data):
    # all are continuous in x; all but Coulomb friction (a jump at x' = 0, eq. 29) in x'
    term = term_from(data.draw(TERM_EXAMPLES[name]))
    x = data.draw(st.floats(-2e-3, 2e-3))
    v = data.draw(st.floats(-1.0, 1.0))
    eps = 1e-9
    scale = max(1.0, float(abs(term.evaluate(np.array([2e-3]), np.array([1.0]))[0])))
    dx = abs(term.evaluate(np.array([x + eps]), np.array([v]))[0] - term.evaluate(np.array([x]), np.array([v]))[0])
    assert dx <= 1e-4 * scale
    if name != "coulomb_friction":
        dv = abs(term.evaluate(np.array([x]), np.array([v + eps]))[0] - term.evaluate(np.array([x]), np.array([v]))[0])
        assert dv <= 1e-4 * scale
    else:
        jump = term.evaluate(np.array([x]), np.array([1e-12]))[0] - term.evaluate(np.array([x]), np.array([-1e-12]))[0]
        assert jump == pytest.approx(2 * term.force)


def test_same_config_gives_bit_identical_datasets():
    cfg = beam_config("stepped", frequencies=(81.0,), amplitude_stop=2e-4,
                      experiment={"measurement_noise": 1e-8, "seed": 5})
    a = get("stepped").run(cfg, 81.0, seed=17)
    b = get("stepped").run(cfg, 81.0, seed=17)
    c = get("stepped").run(cfg, 81.0, seed=18)
    for name in SCurve.dataset_names():
        x, y = getattr(a, name), getattr(b, name)
        if x is not None:
            assert np.array_equal(x, y), name
    assert not np.array_equal(a.force_amplitude, c.force_amplitude)  # the noise is really there


def foreign_hdf5(path):
    with h5py.File(path, "w") as f:
        f.create_dataset("data", data=np.arange(3))


def no_scurves(path):
    with h5py.File(path, "w") as f:
        f.attrs["config"] = "name: x"
        f.attrs["cbc_version"] = "0"
        f.attrs["created"] = "now"
        f.create_group("scurves")


BAD_FILES = {
    "missing": (None, "results file not found"),
    "empty": (lambda p: p.write_bytes(b""), "not a readable HDF5 file"),
    "corrupt": (lambda p: p.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 64), "not a readable HDF5 file"),
    "text": (lambda p: p.write_text("frequency_hz\n1\n"), "not a readable HDF5 file"),
    "foreign": (foreign_hdf5, "not a cbc_cli results file"),
    "no S-curves": (no_scurves, "holds no S-curves"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
@pytest.mark.parametrize("command", ["manifold", "plot"])
def test_bad_results_file_one_line_no_output(tmp_path, case, command):
    make, expected = BAD_FILES[case]
    path = tmp_path / "r.h5"
    if make:
        make(path)
    before = path.read_bytes() if path.exists() else None
    args = [command, str(path)] + (["--force", "1.0", "--plot", str(tmp_path / "p.png")] if command == "manifold"
                                   else ["-o", str(tmp_path / "p.png")])
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert len(res.output.strip().splitlines()) == 1 and expected in res.output, res.output
    assert not (tmp_path / "p.png").exists()
    assert (path.read_bytes() if path.exists() else None) == before


def test_manifold_unwritable_output_reported_before_fitting(tmp_path):
    cfg = beam_config("stepped", frequencies=(80.0, 82.0), amplitude_stop=1e-4)
    from cbc_cli.store import ResultsWriter

    path = tmp_path / "r.h5"
    w = ResultsWriter(path, cfg.to_yaml())
    for i, f in enumerate((80.0, 82.0)):
        w.commit(i, get("stepped").run(cfg, f))
    blocker = tmp_path / "file"
    blocker.write_text("x")
    res = runner.invoke(app, ["manifold", str(path), "--force", "1.0", "-o", str(blocker / "x" / "m.h5")])
    assert res.exit_code == 2 and "not writable" in res.output


def peak_rss_kib(config_path, out):
    code = ("import resource, subprocess, sys\n"
            f"subprocess.run([{os.path.join(os.path.dirname(sys.executable), 'cbc')!r}, 'run', {str(config_path)!r}, "
            f"'-o', {str(out)!r}, '--workers', '1', '--quiet', '--force'], check=True, capture_output=True)\n"
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n")
    return int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def test_memory_flat_from_16_to_64_frequencies(tmp_path):
    # the results stay on disk: 4x the S-curves may not grow the peak RSS by more than 10 %
    rss = {}
    for n in (16, 64):
        cfg = beam_config("stepped", frequencies=tuple(np.linspace(76.0, 91.0, n)), amplitude_stop=3e-4,
                          amplitude_step=2e-5)
        path = tmp_path / f"c{n}.yaml"
        path.write_text(cfg.to_yaml())
        rss[n] = peak_rss_kib(path, tmp_path / f"r{n}.h5")
    print(f"peak RSS: 16 frequencies {rss[16] / 1024:.1f} MiB, 64 frequencies {rss[64] / 1024:.1f} MiB")
    assert rss[64] <= 1.10 * rss[16]
