"""The documentation (issue 18): generated pages against the code they are generated from, the
site built strictly, the README's size, the config schema, and the package's import graph."""

import importlib.util
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli import docgen
from cbc_cli.cli import app

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()


def test_every_command_has_its_page_with_every_option():
    """One page per command of the Typer app, listing every argument and option flag; the
    index links them all."""
    pages = docgen.command_pages()
    names = docgen.command_names()
    assert {"run", "tune", "check", "schema", "reference", "plot", "compare", "target serve", "target probe"} <= set(names)
    for name in names:
        page = pages[f"commands/{docgen.page_slug(name)}.md"]
        for flag in docgen.parameter_names(name):
            shown = flag.upper() if not flag.startswith("-") else flag
            assert f"`{shown}`" in page, (name, flag)
        assert f"({docgen.page_slug(name)}.md)" in pages["commands/index.md"]
    # and the page says what --help says, option for option
    help_text = runner.invoke(app, ["reference", "--help"], terminal_width=200).output
    assert "--backbone" in help_text and "`--backbone`" in pages["commands/reference.md"]


def test_every_config_key_is_on_the_config_page_with_its_meaning():
    page = docgen.config_page()
    count = 0
    for section, model in docgen.config_models():
        assert f"## {section} " in page
        for key, info in model.model_fields.items():
            assert re.search(rf"^\| `{re.escape(key)}` \|", page, re.M), (section, key)
            assert info.description, f"{section}.{key} has no description for the reference page"
            count += 1
    assert count >= 60


def test_schema_covers_every_key_and_rejects_unknown_ones(tmp_path):
    out = tmp_path / "schema.json"
    res = runner.invoke(app, ["schema", "-o", str(out)])
    assert res.exit_code == 0, res.output
    schema = json.loads(out.read_text())
    defs = schema["$defs"]
    assert schema["additionalProperties"] is False and set(schema["properties"]) == {
        "name", "system", "controller", "strategy", "experiment", "rig", "target", "stability", "output"}
    for _, model in docgen.config_models():
        d = schema if model.__name__ == "Config" else defs[model.__name__]
        assert set(d["properties"]) == set(model.model_fields), model.__name__
        assert d.get("additionalProperties") is False, model.__name__
    # every shipped config uses only keys the schema knows (a walk of the YAML against it)
    for path in sorted((ROOT / "configs").rglob("*.yaml")):
        data = yaml.safe_load(path.read_text())
        for section, value in data.items():
            assert section in schema["properties"], (path, section)
            if isinstance(value, dict):
                prop = schema["properties"][section]   # a $ref, or (an optional section) inside allOf / anyOf
                ref = prop.get("$ref") or next(p["$ref"] for p in prop.get("allOf", []) + prop.get("anyOf", [])
                                                if "$ref" in p)
                known = defs[ref.rsplit("/", 1)[1]]["properties"]
                assert set(value) <= set(known), (path, section, set(value) - set(known))
    printed = runner.invoke(app, ["schema"]).output
    assert json.loads(printed) == schema


def test_readme_is_short_and_gives_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.encode()) <= 15_000
    assert "make run" in text and "make test" in text


def test_no_file_refers_a_user_outside_the_repository():
    """The results layout, the config keys and the JSON documents are stated by the repository's
    own pages (docs/reference/); no file of the repository names a document it does not carry."""
    outside = "DESIGN" + ".md"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    paths = [ROOT / f for f in files.stdout.splitlines()] if files.returncode == 0 else \
        [q for q in ROOT.rglob("*") if q.is_file() and not {".git", ".venv", "site", "results"} & set(q.parts)]
    named = [str(q.relative_to(ROOT)) for q in paths if q.is_file() and outside in q.read_text(errors="replace")]
    assert named == []
    assert (ROOT / "docs" / "reference" / "results.md").exists() and (ROOT / "docs" / "reference" / "json.md").exists()
    help_text = runner.invoke(app, ["check", "--help"], terminal_width=200).output
    assert "Results file" in help_text


def test_package_import_graph_has_no_cycle():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "tools" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    edges = mod.graph()
    assert "cbc_cli.batch" in edges and "cbc_cli.distributed" in edges["cbc_cli.batch"]
    assert "cbc_cli.batch" not in edges["cbc_cli.distributed"]
    assert mod.cycles(edges) == []
    # the detector itself finds a planted circle
    planted = {**edges, "cbc_cli.distributed": edges["cbc_cli.distributed"] | {"cbc_cli.batch"}}
    assert ["cbc_cli.batch", "cbc_cli.distributed"] in mod.cycles(planted)


def test_strategies_drive_a_rig_and_never_a_kernel():
    """The rig seam (docs: The simulated rig): strategies/ import cbc_cli.rig, not cbc_cli.kernels;
    kernels/ import no other part of cbc_cli; reference/ does not reach into strategies/."""
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "tools" / "import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    edges = mod.graph()
    strategies = [m for m in edges if m.startswith("cbc_cli.strategies")]
    assert len(strategies) >= 7
    for m in strategies:
        assert not any(t.startswith("cbc_cli.kernels") for t in edges[m]), (m, edges[m])
    assert any("cbc_cli.rig" in edges[m] for m in strategies)
    for m in (m for m in edges if m.startswith("cbc_cli.kernels")):
        assert all(t.startswith("cbc_cli.kernels") for t in edges[m]), (m, edges[m])
    for m in (m for m in edges if m.startswith("cbc_cli.reference")):
        assert not any(t.startswith("cbc_cli.strategies") for t in edges[m]), (m, edges[m])


@pytest.mark.skipif(shutil.which("mkdocs", path=str(Path(sys.executable).parent)) is None,
                    reason="mkdocs not installed (make docs installs it; .ci/run builds the site)")
def test_site_builds_strictly(tmp_path):
    """mkdocs build --strict: a broken internal link, a missing image or anchor, a page not
    generated is an error."""
    mkdocs = Path(sys.executable).parent / "mkdocs"
    res = subprocess.run([str(mkdocs), "build", "--strict", "-q", "-d", str(tmp_path / "site")], cwd=ROOT,
                         capture_output=True, text=True, env={"NO_MKDOCS_2_WARNING": "1", "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr[-3000:]
    for name in docgen.command_names():
        assert (tmp_path / "site" / "commands" / docgen.page_slug(name) / "index.html").exists()
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert "read_results" in api
    # a docstring's /scurves/<i>/ must not become an HTML <i> element (it italicised the rest of the page)
    for page in (tmp_path / "site").rglob("*.html"):
        html = page.read_text()
        assert "<i>" not in html and "<j>" not in html and "<name>" not in html, page
