"""cbc validate, run, view, check: a campaign and its file."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from .common import EXIT_BAD_INPUT, _fail, _load, app, clean_errors


# ----------------------------------------------------------------------------- validate


@app.command()
@clean_errors
def validate(config: Path = typer.Argument(..., help="YAML config file (schema: README, Config reference).")):
    """Check a config and print it resolved, every default filled in (no simulation, no output)."""
    cfg = _load(config)
    typer.echo(f"# {config}: valid")
    typer.echo(cfg.to_yaml().rstrip())
    freqs = cfg.experiment.frequency_list
    s = cfg.strategy
    if s.type == "arclength":
        what = f"arclength CBC: the FRC at {s.force_amplitude:g} N across {freqs[0]:g}-{freqs[-1]:g} Hz"
    elif s.type == "pll" and s.subharmonic > 1:
        what = (f"1:{s.subharmonic} subharmonic branch at {s.force_amplitude:g} N: transferred onto at {freqs[0]:g} Hz, "
                f"followed to {s.frequency_stop:g} Hz in steps of {s.frequency_step:g} Hz")
    elif s.type == "pll":
        on = f" on harmonic {s.harmonic}" if s.harmonic != 1 else ""
        what = (f"phase-locked loop{on}: the FRC at {s.force_amplitude:g} N from {s.phase_start:g} to "
                f"{s.phase_stop:g} deg")
    elif s.type == "backbone":
        on = f" on harmonic {s.harmonic}" if s.harmonic != 1 else ""
        what = f"phase-locked loop{on}: the backbone from {s.force_start:g} to {s.force_stop:g} N"
    elif s.type == "folds":
        what = (f"folds: the fold curve from a stepped S-curve at {s.frequency_start:g} Hz toward "
                f"{s.frequency_stop:g} Hz")
    else:
        what = f"{len(freqs)} S-curve(s), {s.type} CBC"
    typer.echo(f"# {what}, output {cfg.output_path()}")
    for key, (value, why) in cfg.chosen_defaults.items():
        typer.echo(f"# default for {s.type}: strategy.{key} = {value if isinstance(value, str) else format(value, 'g')} ({why})")
    from ..design.warnings import run_warnings

    for warning in run_warnings(cfg):
        typer.echo(f"# warning: {warning}")


# ----------------------------------------------------------------------------- run


@app.command()
@clean_errors
def run(
    config: Path = typer.Argument(..., help="YAML config file."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Results file (HDF5); default: the config's output, else results/<name>.h5."),
    workers: int = typer.Option(0, "--workers", help="Local worker processes running S-curves in parallel; 0 = one per available core, 1 = serial."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Address of a Dask distributed scheduler (tcp://host:port) to run the S-curves on instead of local processes."),
    resume: bool = typer.Option(False, "--resume", help="Continue a partial results file: keep its complete (and diverged) S-curves, run the interrupted and missing ones."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing results file."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar (the summary table is still printed)."),
    target: Optional[str] = typer.Option(None, "--target", help="HOST:PORT of a real-time target (helic-daq protocol v3) to run on instead of the simulated rig; overrides the config's target: host and port. Runs one S-curve at a time."),
    view: bool = typer.Option(False, "--view", help="Serve the live page of the results file (as cbc view does) on 127.0.0.1 while the run lasts; prints 'serving http://127.0.0.1:PORT/ (FILE)' before the first point."),
    view_port: int = typer.Option(8050, "--view-port", help="TCP port of --view's page; 0 = a free port."),
):
    """Identify the S-curves (or the curve) of a config on the simulated rig, or on a real-time
    target, and store them in HDF5."""
    if not 0 <= view_port <= 65535:
        _fail(f"--view-port: {view_port} is not a TCP port (0-65535)")
    cfg = _load(config)
    if target is not None:
        cfg = cfg.with_target(target)
    from ..campaign import fold_critical_lines, folds_summary_line, run_campaign

    def summary(outcome):
        """The summary and the closing lines, printed while --view's page still serves."""
        if outcome.summary:
            from ..progress import print_curve_summary, print_summary

            if outcome.kind == "scurves":
                print_summary(cfg, outcome.all_scurves, outcome.path, outcome.wall_time_s,
                              resumed=sorted(outcome.resumed))
            elif outcome.kind == "folds":
                typer.echo(folds_summary_line(cfg, outcome))
                for line in fold_critical_lines(outcome):
                    typer.echo(line)
            else:
                for curve in outcome.curves:
                    print_curve_summary(cfg, curve, outcome.path)
        for line in outcome.messages:
            typer.echo(line, err=True)

    outcome = run_campaign(cfg, output or cfg.output_path(), resume=resume, force=force, workers=workers,
                           scheduler=scheduler, view=view_port if view else None, quiet=quiet,
                           report=lambda line, err: typer.echo(line, err=err), on_end=summary)
    if outcome.exit_code:
        raise typer.Exit(outcome.exit_code)


# ----------------------------------------------------------------------------- view


@app.command()
@clean_errors
def view(
    results: Path = typer.Argument(..., help="Results file (HDF5) to show: finished, interrupted, or being written by a run."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to serve on. The default, loopback, is reachable from this machine only; any other address serves the page, which has no authentication, to the network."),
    port: int = typer.Option(8050, "--port", help="TCP port; 0 = a free port (the serving line names it)."),
    no_browser: bool = typer.Option(False, "--no-browser", help="Do not open the page in the default web browser."),
    model: bool = typer.Option(False, "--model", help="Draw the model's S-curves (harmonic balance of the file's stored config) beneath the measured ones."),
):
    """Serve a live page of a results file: the status table, the S-curves as they grow (coloured
    by stability where it is estimated), the latest point's period, FRCs, fold curves, the
    manifold, and a target run's link health. Follows the file while a run writes it; read-only.
    Ctrl-C stops it."""
    if not 0 <= port <= 65535:
        _fail(f"--port: {port} is not a TCP port (0-65535)")
    from ..view.server import is_loopback, make_server, serve_until_interrupted, serving_line

    try:
        server = make_server(results, host, port, model=model)
    except OSError as exc:
        _fail(f"--host {host} --port {port}: cannot serve there ({exc.strerror or exc})")
    if not is_loopback(host):
        typer.echo(f"warning: --host {host}: the page is served to the network and has no authentication; anyone "
                   "who reaches this address sees the results", err=True)
    typer.echo(serving_line(server, results))
    sys.stdout.flush()
    if not no_browser:
        import webbrowser

        webbrowser.open(server.url)
    serve_until_interrupted(server)


# ----------------------------------------------------------------------------- check


@app.command()
def check(
    results: List[Path] = typer.Argument(..., help="Results files (HDF5) to check against the results layout (docs: Reference, Results file)."),
):
    """Check results files against the layout: every departure one line (exit 1), else 'ok' (exit 0).

    A missing file, one that is not HDF5, or an HDF5 file that is not a cbc_cli results file
    gets one line and exit 2."""
    from ..check import check_file
    from ..errors import InputError

    code = 0
    for path in results:
        try:
            problems, summary = check_file(path)
        except InputError as exc:
            typer.echo(f"error: {exc}", err=True)
            code = max(code, EXIT_BAD_INPUT)
            continue
        for line in problems:
            typer.echo(line)
        if problems:
            code = max(code, 1)
        else:
            typer.echo(f"ok: {path}" + (f" ({summary})" if summary else ""))
    if code:
        raise typer.Exit(code)
