"""What every command group of the ``cbc`` app shares: the app, the exit codes, the one-line errors."""

from __future__ import annotations

import functools
from pathlib import Path

import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    help="Control-based continuation (CBC) on a simulated rig: S-curves, manifolds and FRCs. "
    "All quantities in SI units (m, N, s, Hz).",
)

EXIT_BAD_INPUT = 2
EXIT_FAILED_SCURVES = 1
EXIT_INTERRUPTED = 130
SCURVE_DEFAULT = "offline,stepped,swept,uncorrected"


def _fail(message: str, code: int = EXIT_BAD_INPUT):
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def clean_errors(func):
    """Turn the project's input errors into one line on stderr and exit code 2 (no traceback)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from ..errors import InputError
        from ..rig.base import RigError

        try:
            return func(*args, **kwargs)
        except (InputError, RigError) as exc:
            _fail(str(exc))

    return wrapper


def _load(config_path: Path):
    from ..config import load_config

    return load_config(config_path)
