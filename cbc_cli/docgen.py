"""Reference pages of the documentation, generated from the code so that they cannot drift from it:
one page per command from the Typer app (arguments, options, types, defaults, help with units) and
the config reference from the pydantic models (every key, type, default, constraint, meaning).

Used by the site's build hook (``docs/hooks.py``) and by the tests, which compare the pages with
the app and the models; importing this module needs neither mkdocs nor anything heavy.
"""

from __future__ import annotations

import inspect
import typing
from typing import Any, Iterator

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

COMMANDS_DIR = "commands"
CONFIG_NOTES = """Cross-field checks: the sample rate must give harmonic H of the highest frequency at least 4
samples per cycle; `amplitude_stop > amplitude_start`; `lms_step < 2/(1+H)` (the LMS's own
stability); the keys each strategy needs (S-curve strategies: `amplitude_start`, `amplitude_stop`;
arclength: `force_amplitude` and two frequencies; pll: `force_amplitude`, `phase_start`,
`phase_stop` in (0, 180) deg and one frequency; backbone: `force_start`, `force_stop`), and steps
whose sign leads from start to stop. `3.0e11` is read as a number (YAML 1.2 style), as the paper's
coefficients are written. The `rig:` section is optional (every key optional, the default an
ideal rig); a config without it resolves, and is stored, without a `rig:` section."""
CONFIG_PAGE = "reference/config.md"


# ----------------------------------------------------------------------------- commands


def _group():
    """(the app's command group, a context for it): Typer's own click."""
    import typer
    from typer import _click

    from .cli import app

    group = typer.main.get_command(app)
    return group, _click.Context(group)


def command_names() -> list[str]:
    """The commands of the ``cbc`` app, in the order ``cbc --help`` lists them; a command group's
    as "GROUP SUB" (``target serve``)."""
    group, ctx = _group()
    out = []
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        subs = cmd.list_commands(ctx) if hasattr(cmd, "list_commands") else None
        out += [f"{name} {sub}" for sub in subs] if subs else [name]
    return out


def page_slug(name: str) -> str:
    """The page name of command ``name`` ("target serve" -> "target-serve")."""
    return name.replace(" ", "-")


def _command(name: str):
    group, ctx = _group()
    cmd = group
    for part in name.split():
        cmd = cmd.get_command(ctx, part)
    return cmd


def parameter_names(name: str) -> list[str]:
    """Every option flag (``--resume``, ``--no-reference``) and argument name of ``cbc NAME``."""
    out = []
    for p in _command(name).params:
        out += list(p.opts) + list(p.secondary_opts) if p.param_type_name == "option" else [p.name]
    return [n for n in out if n != "--help"]


def _param_row(p, ctx) -> tuple[str, str, str, str]:
    if p.param_type_name == "argument":
        name = f"`{p.name.upper()}`"
    else:
        name = ", ".join(f"`{n}`" for n in list(p.opts) + list(p.secondary_opts))
    kind = "flag" if getattr(p, "is_flag", False) else p.display_type(ctx).strip("<>")
    if p.multiple:
        kind += ", repeatable"
    default = p.default
    if p.required:
        shown = "required"
    elif default is None or default == () or default == [] or (getattr(p, "is_flag", False) and default is False):
        shown = "—"
    else:
        shown = f"`{default}`"
    help_text = _escape((p.help or "").replace("|", "\\|").replace("\n", " "))
    return name, kind.replace("|", "\\|"), shown, help_text


def _escape(text: str) -> str:
    """Help text as Markdown that renders as written: an HDF5 path's ``/frc/<j>/`` is not an HTML tag."""
    return text.replace("<", "&lt;").replace(">", "&gt;")


def command_page(name: str) -> str:
    """The markdown page of ``cbc NAME``: usage, the docstring, a table of every parameter."""
    from typer import _click

    cmd = _command(name)
    ctx = _click.Context(cmd, info_name=f"cbc {name}")
    usage = " ".join(cmd.collect_usage_pieces(ctx))
    lines = [f"# cbc {name}", "", "```", f"cbc {name} {usage}", "```", "",
             _escape(inspect.cleandoc(cmd.help or "")), "", "| parameter | type | default | meaning |", "|---|---|---|---|"]
    for p in cmd.params:
        if p.name == "help":
            continue
        lines.append("| " + " | ".join(_param_row(p, ctx)) + " |")
    lines += ["", f"Generated from the Typer app (`cbc {name} --help` prints the same).", ""]
    return "\n".join(lines)


def command_pages() -> dict[str, str]:
    """{docs path: markdown} of every command page and of their index."""
    index = ["# Commands", "", "Every command, its options and their units, generated from the Typer app. "
             "`cbc COMMAND --help` prints the same on the terminal.", "", "| command | what it does |", "|---|---|"]
    pages = {}
    for name in command_names():
        first = _escape(inspect.cleandoc(_command(name).help or "").split("\n\n")[0].replace("\n", " "))
        index.append(f"| [`cbc {name}`]({page_slug(name)}.md) | {first} |")
        pages[f"{COMMANDS_DIR}/{page_slug(name)}.md"] = command_page(name)
    pages[f"{COMMANDS_DIR}/index.md"] = "\n".join(index) + "\n"
    return pages


# ----------------------------------------------------------------------------- config


def _type_text(annotation: Any) -> str:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Union:
        parts = [a for a in args if a is not type(None)]
        return " or ".join(_type_text(a) for a in parts)
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin in (list, tuple):
        return f"list of {_type_text(args[0])}" if args else "list"
    if origin is typing.Annotated:
        return _type_text(args[0])
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return f"[{annotation.__name__}](#{annotation.__name__.lower()})"
    return getattr(annotation, "__name__", str(annotation)).replace("NoneType", "none")


def _constraints(info) -> str:
    out = []
    for m in info.metadata:
        for attr, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"), ("min_length", "length ≥")):
            v = getattr(m, attr, None)
            if v is not None:
                out.append(f"{sym} {v:g}" if isinstance(v, (int, float)) else f"{sym} {v}")
    return ", ".join(out)


def _default(info) -> str:
    if info.default is PydanticUndefined and info.default_factory is None:
        return "required"
    if info.default_factory is not None:
        value = info.default_factory()
        return "`[]`" if value == [] else "defaults"
    if info.default is None:
        return "—"
    if isinstance(info.default, str):
        return f"`{info.default!r}`"
    if isinstance(info.default, float):
        return f"`{info.default:g}`"
    return f"`{info.default}`"


def config_models() -> list[tuple[str, type[BaseModel]]]:
    """(section, model) of the config file, top level first, then each nested model once."""
    from . import config as cfg
    from .nonlinearity import REGISTRY as TERMS

    models = [("(top level)", cfg.Config), ("system", cfg.System), ("system.modes[]", cfg.Mode),
              ("controller", cfg.Controller), ("strategy", cfg.Strategy), ("experiment", cfg.Experiment),
              ("experiment.frequencies (range form)", cfg.FrequencyRange), ("rig", cfg.Hardware),
              ("target", cfg.Target), ("stability", cfg.Stability)]
    for name, term in TERMS.items():
        models.append((f"system.nonlinearity[] (type: {name})", term))
    return models


def config_keys() -> Iterator[tuple[str, str]]:
    """(section, key) of every key of the config's models."""
    for section, model in config_models():
        for key in model.model_fields:
            yield section, key


def config_page() -> str:
    """The config reference: one table per section, every key with its type, default,
    constraint and meaning (units in brackets), generated from the pydantic models."""
    lines = ["# Config reference", "",
             "Every key of a config file, generated from the pydantic models that validate it (so it "
             "cannot drift from them). Units are SI and given in brackets. Unknown keys are rejected with a "
             "did-you-mean; keys a strategy does not use may be omitted. `cbc schema` prints the same as JSON "
             "Schema for an editor's YAML language server ([how](../commands/schema.md)).", "",
             CONFIG_NOTES, ""]
    for section, model in config_models():
        anchor = model.__name__.lower()
        lines += [f"## {section} {{#{anchor}}}", ""]
        doc = inspect.cleandoc(model.__doc__ or "")
        if doc and not doc.startswith(("Usage docs", "!!! abstract")):
            lines += [doc.split("\n\n")[0].replace("\n", " "), ""]
        lines += ["| key | type | default | constraint | meaning |", "|---|---|---|---|---|"]
        for key, info in model.model_fields.items():
            meaning = _escape((info.description or "").replace("|", "\\|"))
            lines.append(f"| `{key}` | {_type_text(info.annotation)} | {_default(info)} | {_constraints(info)} | "
                         f"{meaning} |")
        lines.append("")
    return "\n".join(lines)


def generated_pages() -> dict[str, str]:
    """{docs path: markdown} of every generated page."""
    return {**command_pages(), CONFIG_PAGE: config_page()}
