"""The ``cbc`` command line: parses, calls, prints. No physics here.

Heavy modules (numba, h5py, scipy, matplotlib) are imported inside the commands so
that ``cbc --help`` and ``cbc validate`` start fast.
"""

from __future__ import annotations

import contextlib
import functools
import math
import sys
from pathlib import Path
from typing import List, Optional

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
        from .errors import InputError
        from .rig.base import RigError

        try:
            return func(*args, **kwargs)
        except (InputError, RigError) as exc:
            _fail(str(exc))

    return wrapper


def _load(config_path: Path):
    from .config import load_config

    return load_config(config_path)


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
    elif s.type == "pll":
        what = f"phase-locked loop: the FRC at {s.force_amplitude:g} N from {s.phase_start:g} to {s.phase_stop:g} deg"
    elif s.type == "backbone":
        what = f"phase-locked loop: the backbone from {s.force_start:g} to {s.force_stop:g} N"
    elif s.type == "folds":
        what = (f"folds: the fold curve from a stepped S-curve at {s.frequency_start:g} Hz toward "
                f"{s.frequency_stop:g} Hz")
    else:
        what = f"{len(freqs)} S-curve(s), {s.type} CBC"
    typer.echo(f"# {what}, output {cfg.output_path()}")
    for key, (value, why) in cfg.chosen_defaults.items():
        typer.echo(f"# default for {s.type}: strategy.{key} = {value:g} ({why})")
    for warning in _warnings(cfg):
        typer.echo(f"# warning: {warning}")


def _warnings(cfg, lms: bool = False) -> list[str]:
    """Settings that are valid but likely to disappoint (printed by validate and run; ``lms``:
    also the LMS step against its stable bound, which needs the compiled kernels)."""
    from .design.pll import configured_warnings as pll_warnings
    from .design.tune import configured_warnings

    out = configured_warnings(cfg, lms=lms) + pll_warnings(cfg)
    s, exp = cfg.strategy, cfg.experiment
    if exp.measurement_noise > 0 and s.type != "swept" and s.tol_convergence != "auto":
        from .analysis.steady_state import pass_probability, tolerance_for_pass

        # the highest frequency has the fewest samples per period: the noisiest coefficients
        fmax = max(exp.frequency_list)
        p = pass_probability(exp.measurement_noise, s.tol_convergence, fmax, exp.sample_rate, exp.harmonics,
                             s.buffer_periods)
        if p < 0.5:
            wait = (f"about {s.interval_periods / p:.0f} periods (at least {s.interval_periods})" if p > 1e-3
                    else "its whole wait budget")
            tol = tolerance_for_pass(0.9, exp.measurement_noise, fmax, exp.sample_rate, exp.harmonics,
                                     s.buffer_periods)
            out.append(
                f"experiment.measurement_noise {exp.measurement_noise:g} m: at {fmax:g} Hz the steady-state test "
                f"passes with probability {p:.2g} per evaluation once transients have died (closed form), so "
                f"each point waits {wait}; tol_convergence >= {tol:.2g} m "
                "passes 9 times in 10, or set it to 'auto'"
            )
    return out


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
    from .store import ResultsError, check_writable

    out = output or cfg.output_path()
    if workers < 0:
        _fail("--workers: must be >= 0")
    check_writable(out)
    if out.exists() and not (resume or force):
        _fail(f"{out}: exists; use --force to overwrite it or --resume to continue it")
    if cfg.target is not None:
        from .rig.remote import preflight, target_sample_rate

        rate = target_sample_rate(cfg)
        if abs(rate - cfg.experiment.sample_rate) > 1e-6 * rate:
            # the target's rate rules: the waits, the LMS step and the design are the target's
            typer.echo(f"note: the target samples at {rate:g} Hz: the run is designed and run at {rate:g} Hz "
                       f"(the config's experiment.sample_rate is {cfg.experiment.sample_rate:g} Hz)", err=True)
            cfg = cfg.with_sample_rate(rate)
        preflight(cfg)        # before anything is written: the target answers, has what the strategy needs, the loop closes
        workers = 1           # one client at a time
    from .store import read_attrs

    resuming = resume and out.exists()
    if resuming and _without_target(read_attrs(out).get("config", "")) != _without_target(cfg.to_yaml()):
        raise ResultsError(f"{out}: was written by a different config; use --force to overwrite it")
    for warning in _warnings(cfg, lms=True):
        typer.echo(f"warning: {warning}", err=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    viewing = _Viewing(out, view_port) if view else None
    with viewing or contextlib.nullcontext():
        if cfg.strategy.type == "folds":
            return _run_folds(cfg, out, resuming, quiet, viewing)
        if cfg.strategy.continuation:
            return _run_curve(cfg, out, resuming, quiet, viewing)
        return _run_scurves(cfg, out, resuming, quiet, viewing, workers, scheduler)


class _Viewing:
    """cbc run --view: the page served by a process of its own from the moment the results file
    exists (:meth:`start`, called once the writer made it) to the run's end."""

    GRACE_S = 0.6   # an open page's next poll (every 0.4 s) is waited for this long, so that it shows the end

    def __init__(self, out, port):
        self.out, self.port, self.process = out, port, None

    def start(self):
        from .view.server import ViewProcess

        try:
            self.process = ViewProcess(self.out, "127.0.0.1", self.port)
        except OSError as exc:   # the port taken: the run goes on without its page
            typer.echo(f"warning: --view: cannot serve on 127.0.0.1:{self.port} ({exc}); the run goes on without it; "
                       f"cbc view {self.out} shows the file meanwhile", err=True)
            return
        typer.echo(f"serving {self.process.url} ({self.out})")
        sys.stdout.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.process is not None:
            self.process.stop(self.GRACE_S)
        return False


def _started(writer, viewing):
    """The writer, once --view's page (if asked for) serves the file it made."""
    if viewing is not None:
        viewing.start()
    return writer


def _run_scurves(cfg, out, resuming, quiet, viewing, workers, scheduler):
    """cbc run for the S-curve strategies: one S-curve per frequency, committed as each ends."""
    from . import batch
    from .store import ResultsWriter, read_summaries

    freqs = cfg.experiment.frequency_list
    # a valid file from the start (kept when resuming): a kill at any moment leaves one
    writer = _started(ResultsWriter(out, cfg.to_yaml(), attrs={"rig": _rig_name(cfg)}, resume=resuming), viewing)
    for note in writer.notes:
        typer.echo(f"note: {out}: {note}", err=True)
    existing = {}
    if resuming:
        # complete and diverged S-curves are final (a rerun would diverge again); the rest run
        existing = {i: s for i, s in read_summaries(out)[1].items() if s.status in ("complete", "diverged")
                    and not s.message.startswith("failed:")}
    todo = [i for i in range(len(freqs)) if i not in existing]
    n_workers = workers or batch.default_workers()
    from .progress import print_summary, run_with_progress

    outcome = run_with_progress(cfg, todo, writer, n_workers, scheduler, quiet)
    try:
        writer.finish()
    except KeyboardInterrupt:  # a second Ctrl-C during the merge: the linked file stays valid
        typer.echo(f"interrupted while merging: {out} links its S-curves in {writer.journal.directory.name}/; "
                   "run again with --resume to merge", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    all_curves = {**existing, **outcome.scurves}
    print_summary(cfg, all_curves, out, outcome.wall_time_s, resumed=sorted(existing))
    if outcome.interrupted:
        typer.echo("interrupted: finished S-curves are kept; run again with --resume to complete", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    lost = [i for i, s in outcome.scurves.items() if s.status == "interrupted" and s.message.startswith("link lost")]
    if lost:
        done = sum(1 for s in all_curves.values() if s.status == "complete")
        typer.echo(f"error: S-curve {lost[0]}: {all_curves[lost[0]].message}; {done} finished S-curve(s) are kept "
                   f"in {out}: restart the target and run again with --resume", err=True)
        raise typer.Exit(EXIT_FAILED_SCURVES)
    failed = [i for i, s in all_curves.items() if s.status != "complete"]
    if failed:
        typer.echo(f"{len(failed)} S-curve(s) did not complete: " + ", ".join(
            f"{i} ({all_curves[i].status}: {all_curves[i].message})" for i in sorted(failed)), err=True)
        raise typer.Exit(EXIT_FAILED_SCURVES)


def _without_target(config_yaml: str) -> str:
    """A stored config without its target: section (a campaign resumed against a restarted
    target, at another address, is the same campaign)."""
    from .config import safe_load

    data = safe_load(config_yaml) or {}
    if isinstance(data, dict):
        data.pop("target", None)
    return repr(data)


def _rig_name(cfg) -> str:
    """The results file's root attribute ``rig``: helic-v3://HOST:PORT, or simulated."""
    return f"helic-v3://{cfg.target.host}:{cfg.target.port}" if cfg.target is not None else "simulated"


def _run_folds(cfg, out, resuming, quiet, viewing=None):
    """cbc run for folds: the seeding S-curve (/scurves/0), then the fold curve (/folds/0),
    committed after each fold point (measured in one piece: --resume measures it again)."""
    import time as _time

    from .store import ResultsWriter
    from .strategies.folds import folds_group, track_folds

    if resuming:
        typer.echo(f"note: {out}: a fold curve is measured in one piece; --resume measures it again", err=True)
    s = cfg.strategy
    writer = _started(ResultsWriter(out, cfg.to_yaml(), attrs={"rig": _rig_name(cfg)}), viewing)
    start = _time.perf_counter()

    def seed(scurve):
        writer.commit(0, scurve)
        if not quiet:
            typer.echo(f"seeding S-curve at {s.frequency_start:g} Hz: {scurve.points} points, {scurve.status}")

    def point(track):
        writer.commit_group("folds/0", *folds_group(track, _time.perf_counter() - start))
        if not quiet:
            p = track.points[-1]
            typer.echo(f"fold {len(track.points):3d}: {p.frequency_hz:8.4f} Hz  kind {p.kind:+d}  X_f {p.response_amplitude:.4g} m  "
                       f"F_f {p.force_amplitude:.4g} +- {p.force_std:.2g} N  (rig time {track.rig_time_s:.1f} s)")

    from . import live

    with live.publishing(writer.journal, 0, s.frequency_start, "stepped"):   # the seed's points, for the view
        track = track_folds(cfg, s.frequency_start, s.frequency_stop, on_seed=seed, on_point=point)
    attrs, data = folds_group(track, _time.perf_counter() - start)
    writer.commit_group("folds/0", attrs, data)
    writer.finish()
    up, down = int((data["kind"] == 1).sum()), int((data["kind"] == -1).sum())
    cusp = (f"cusp at {attrs['cusp_frequency_hz']:.5g} Hz and {attrs['cusp_force']:.4g} N"
            if math.isfinite(attrs["cusp_frequency_hz"]) else "no cusp met")
    typer.echo(f"{cfg.name}: fold curve -> {out}: {up} upper and {down} lower fold points, {cusp}; "
               f"{attrs['experiment_time_s']:.1f} s of rig time, wall {attrs['wall_time_s']:.2f} s"
               + (f"; {track.message}" if track.message else ""))
    if track.interrupted:
        typer.echo(f"interrupted: the {len(track.points)} fold point(s) measured are kept in {out}", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    if attrs["status"] != "complete":
        typer.echo(f"folds did not complete: {track.message}", err=True)
        raise typer.Exit(EXIT_FAILED_SCURVES)


def _run_curve(cfg, out, resuming, quiet, viewing=None):
    """cbc run for pll, backbone and arclength: one curve, measured in one piece (the rig's
    lock cannot be taken up again from a file, so --resume measures an unfinished one again)."""
    from .progress import print_curve_summary, run_curve_with_progress
    from .store import ResultsWriter, read_curves

    if resuming:
        kept = read_curves(out)
        if kept and all(c.status == "complete" for c in kept.values()):
            typer.echo(f"note: {out}: its {cfg.strategy.type} curve is complete; nothing to resume", err=True)
            for curve in kept.values():
                print_curve_summary(cfg, curve, out)
            return
        typer.echo(f"note: {out}: a {cfg.strategy.type} curve is measured in one piece; --resume measures the "
                   "unfinished one again from the start", err=True)
    writer = _started(ResultsWriter(out, cfg.to_yaml(), attrs={"rig": _rig_name(cfg)}), viewing)
    curve = run_curve_with_progress(cfg, writer, quiet)
    try:
        writer.finish()
    except KeyboardInterrupt:
        typer.echo(f"interrupted while merging: {out} links its curve in {writer.journal.directory.name}/", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    print_curve_summary(cfg, curve, out)
    if curve.status == "interrupted" and curve.message.startswith("link lost"):
        typer.echo(f"error: {curve.message}; the {curve.points} point(s) measured are kept in {out}", err=True)
        raise typer.Exit(EXIT_FAILED_SCURVES)
    if curve.status == "interrupted":
        typer.echo(f"interrupted: the {curve.points} point(s) measured are kept in {out}", err=True)
        raise typer.Exit(EXIT_INTERRUPTED)
    if curve.status != "complete":
        typer.echo(f"{cfg.strategy.type} did not complete ({curve.status}): {curve.message}; the {curve.points} "
                   f"point(s) measured are kept in {out}", err=True)
        raise typer.Exit(EXIT_FAILED_SCURVES)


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
    from .view.server import is_loopback, make_server, serve_until_interrupted, serving_line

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
    from .check import check_file
    from .errors import InputError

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


def _tune_pll(cfg, json_out, output, plot_path):
    """cbc tune for a PLL config: no CBC controller; the PI law's closed-form design, the recommended
    settings, and the periods a point takes, predicted by rehearsing stretches of the curve."""
    from .design.pll import tune_pll

    if plot_path is not None:
        _fail("--plot: the (kd, mu) plane is CBC's; a pll or backbone config has no CBC controller")
    if output is not None:
        from .store import check_writable

        check_writable(output)
    typer.echo("tune: rehearsing stretches of the curve on the model", err=True)
    report = tune_pll(cfg)
    d, rec = report.design, report.recommended
    if json_out:
        import json

        typer.echo(json.dumps(report.as_json(), indent=1))
    else:
        typer.echo(f"phase-locked loop at {d['frequency_hz']:g} Hz (no CBC controller: kd, kp and the unfolding do "
                   "not apply)")
        typer.echo(f"  plant: decay rate delta_s = c/2m = {d['decay_rate']:.4g} 1/s "
                   f"({d['amplitude_time_constant_periods']:.0f} periods: the amplitude's time constant)")
        typer.echo(f"  LMS phase detector: mu = {d['lms_step']:g}, low-pass w_LP = mu/(2 dt) = {d['w_lp']:.4g} rad/s")
        typer.echo(f"  PI gains (triple root at {d['pole']:.4g} 1/s): kp = {d['kp']:.4g} rad/s per rad, "
                   f"ki = {d['ki']:.4g} rad/s^2 per rad" + (" (configured: pll_kp/pll_ki override)"
                                                           if d["configured"] else ""))
        typer.echo(f"  step boost: {d['boost_periods']} periods at {d['boost_factor']:.3g}x the drive's step")
        typer.echo("recommended: " + ", ".join(f"{k} = {v:g}" for k, v in rec.items()))
        where = ", ".join(f"{t:g}: {p:.0f}" for t, p in report.stretches)
        typer.echo(f"predicted: {report.predicted_periods_per_point:.0f} periods a point with the recommendation "
                   f"(stretches rehearsed on the model at {where}); configured settings: "
                   + (f"{report.configured_periods_per_point:.0f}" if report.configured_periods_per_point == report.configured_periods_per_point
                      else "no lock within the wait budget"))
    for line in report.warnings:
        typer.echo(f"warning: {line}", err=True)
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text("# tuned by cbc tune: the phase-locked loop's LMS step, waits, tolerances and PI gains\n"
                          + cfg.with_strategy(cfg.strategy.type, **rec).to_yaml())
        typer.echo(f"wrote {output}", err=True)


# ----------------------------------------------------------------------------- schema


@app.command()
@clean_errors
def schema(
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Write the schema to this file (JSON) instead of printing it."),
):
    """Print the JSON Schema of a config file, generated from the models that validate it.

    Editors with a YAML language server validate and complete configs as they are typed: write the
    schema once (cbc schema -o cbc-config.schema.json) and start a config with the line
    "# yaml-language-server: $schema=cbc-config.schema.json"."""
    import json

    from .config import config_schema

    text = json.dumps(config_schema(), indent=2) + "\n"
    if output is None:
        typer.echo(text, nl=False)
        return
    from .store import check_writable

    check_writable(output)
    output.write_text(text)
    typer.echo(f"wrote {output}")


# ----------------------------------------------------------------------------- tune


@app.command()
@clean_errors
def tune(
    config: Path = typer.Argument(..., help="YAML config file: its system, frequencies, amplitude range, sample rate, harmonics, delay and strategy settings are designed for."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON document on stdout (its keys: docs, Reference, JSON documents) instead of the tables; progress goes to stderr."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Write the config with the recommended kd [N s/m], kp [N/m], lms_step [-], interval_periods and buffer_periods (YAML)."),
    plot_path: Optional[Path] = typer.Option(None, "--plot", help="PNG of the (kd, mu) plane: stable region, unfolding and stable bounds with margins, predicted time and accuracy contours, the recommendation, Table 3's point."),
    verify: bool = typer.Option(False, "--verify", help="Also simulate the config as configured (stepped and offline CBC, every frequency) and print predicted against measured."),
    target_median: float = typer.Option(0.001, "--target-median", help="Accuracy target: median force error against the model [-] (default offline CBC's, 0.1 %)."),
    target_max: float = typer.Option(0.005, "--target-max", help="Accuracy target: largest force error against the model [-] (default 0.5 %)."),
    target_invasiveness: Optional[float] = typer.Option(None, "--target-invasiveness", help="Accuracy target: largest max|F_nf| [N]; default the config's tol_invasiveness_abs."),
):
    """Design the CBC controller and the adaptive filter before the test: unfolding and stability bounds of kd,
    the largest stable LMS step, its time constants, predicted waits and accuracy, and a recommendation."""
    cfg = _load(config)
    if cfg.strategy.type in ("pll", "backbone"):
        return _tune_pll(cfg, json_out, output, plot_path)
    for name, value in (("--target-median", target_median), ("--target-max", target_max),
                        ("--target-invasiveness", target_invasiveness)):
        if value is not None and not value > 0:
            _fail(f"{name}: {value:g} must be positive")
    from .store import check_writable

    for path in (output, plot_path):
        if path is not None:
            check_writable(path)
    from .design.tune import Target, tune as run_tune, with_settings

    target = Target(target_median, target_max,
                    target_invasiveness if target_invasiveness is not None else cfg.strategy.tol_invasiveness_abs)

    def progress(message):
        typer.echo(f"tune: {message}", err=True)

    report = run_tune(cfg, target, verify=verify, progress=progress)
    if json_out:
        import json

        typer.echo(json.dumps(report.as_json(), indent=1))
    else:
        from .progress import print_tune

        print_tune(report)
    if output is not None and report.recommended is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        tuned = with_settings(cfg, report.recommended.settings)
        output.write_text(f"# {config} tuned by cbc tune: kd, kp, lms_step, interval_periods, buffer_periods "
                          "(stepped: lms_extrapolation, first_point_periods)\n"
                          + tuned.to_yaml())
        typer.echo(f"wrote {output}", err=True)
    if plot_path is not None:
        from .plots import plot_tune

        typer.echo(f"wrote {plot_tune(report, plot_path)}", err=True)


# ----------------------------------------------------------------------------- reference


@app.command()
@clean_errors
def reference(
    config: Path = typer.Argument(..., help="YAML config file (its system and frequencies are used)."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Results file; default results/<name>-reference.h5."),
    harmonics: int = typer.Option(15, "--harmonics", help="Harmonics in the harmonic balance (truth model; 15 is converged to 1e-6 for the paper's systems)."),
    points: int = typer.Option(100, "--points", help="Points per S-curve, evenly spaced in response amplitude X_f [m] from amplitude_start to amplitude_stop."),
    force_levels: List[float] = typer.Option([], "--force", help="Forcing amplitude F0 [N] of an FRC to compute (repeatable); writes /frc/<j>/ with stability."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Overwrite an existing output file."),
    frf: Optional[Path] = typer.Option(None, "--frf", help="Also draw the linear drive-point FRF |X/F| [m/N] of the model (PNG)."),
    with_backbone: bool = typer.Option(False, "--backbone", help="Also compute the backbone (phase resonance: the response's fundamental lagging the force by 90 deg) over the config's amplitude range, --points points; writes /backbone/."),
    with_folds: bool = typer.Option(False, "--folds", help="Also compute the model's fold curve in (frequency [Hz], force [N]): the S-curves' folds at 40 frequencies across the config's (its one +-3 %) within its amplitude range [m], and the cusp where they are born; writes /folds/0/."),
    score_path: Optional[Path] = typer.Option(None, "--score", help="Instead, score a results file's stability from data (stability:) against this config's model: the model's Floquet multipliers of each measured orbit (its variational equation over one period); writes nothing."),
):
    """Harmonic balance of the config's model: S-curves at its frequencies, FRCs at --force levels,
    the backbone with --backbone, the fold curve and its cusp with --folds; with --score, the
    model's Floquet multipliers against a run's."""
    cfg = _load(config)
    if score_path is not None:
        return _score_stability(cfg, score_path)
    if harmonics < 1:
        _fail("--harmonics: must be >= 1")
    if points < 2:
        _fail("--points: must be >= 2")
    for F in force_levels:
        if not F > 0:
            _fail(f"--force: {F:g} N must be positive")
    from .store import check_writable

    out = output or Path("results") / f"{cfg.name}-reference.h5"
    check_writable(out)
    if out.exists() and not overwrite:
        _fail(f"{out}: exists; use --overwrite to replace it")
    from .reference.api import write_reference

    out.parent.mkdir(parents=True, exist_ok=True)
    summary = write_reference(cfg, out, harmonics=harmonics, points=points, force_levels=force_levels,
                              with_backbone=with_backbone, with_folds=with_folds)
    typer.echo(summary)
    if frf:
        from .plots import plot_frf

        typer.echo(f"wrote {plot_frf(cfg, frf)}")


def _score_stability(cfg, results: Path) -> None:
    from .compare import score_stability
    from .reference.harmonic_balance import Model
    from .store import ResultsError, read_curves, read_results

    res = read_results(results, require_scurves=False)
    runs = [s for _, s in sorted(res.scurves.items())] + list(read_curves(results).values())
    got = score_stability(Model.from_config(cfg), runs)
    if got is None:
        raise ResultsError(f"{results}: no stability from data to score (run with a stability: section)")
    typer.echo(f"{results}: {got.text()}")


# ----------------------------------------------------------------------------- plot


@app.command()
@clean_errors
def plot(
    results: Path = typer.Argument(..., help="Results file written by cbc run / compare / reference / manifold."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="PNG file; default <results>.png beside the results."),
    reference_overlay: bool = typer.Option(True, "--reference/--no-reference", help="Overlay the harmonic-balance S-curves of the stored config's model."),
):
    """Plot S-curves (F_f against X_f per frequency) and the invasiveness history (and the fold
    curves in the (frequency, force) plane, the cusp marked, where the file has /folds/<j> or a
    manifold's fold curve), or the curves of a pll, backbone or arclength run (amplitude and phase
    against frequency, the model's curve and, for an FRC, the open-loop sweeps' jumps) (PNG)."""
    from .store import read_curves, read_frcs, read_results

    res = read_results(results, require_scurves=False)
    curves = read_curves(results)
    out = output or results.with_suffix(".png")
    from .store import ResultsError, check_writable

    if not curves and not res.scurves:
        raise ResultsError(f"{results}: the results file holds no S-curves and no measured curve")
    check_writable(out)
    from . import plots

    if curves:
        written = [plots.plot_curves(res.model_config(), curves, out, reference=reference_overlay,
                                     manifold_frcs=read_frcs(results))]
    else:
        from .store import read_fold_curves

        written = plots.plot_results(res, out, reference=reference_overlay, fold_curves=read_fold_curves(results))
    for path in written:
        typer.echo(f"wrote {path}")


# ----------------------------------------------------------------------------- manifold


@app.command()
@clean_errors
def manifold(
    results: Path = typer.Argument(..., help="Results file with S-curves at 2 or more frequencies (cbc run or cbc import)."),
    force_levels: List[float] = typer.Option(..., "--force", help="Forcing amplitude F0 [N] of an FRC to slice (repeatable)."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Write a copy of RESULTS with the manifold here; default: add to RESULTS in place."),
    plot_path: Optional[Path] = typer.Option(None, "--plot", help="PNG: the manifold in 3-D with the S-curves, and the FRCs (stable solid, unstable dashed)."),
    csv_dir: Optional[Path] = typer.Option(None, "--csv", help="Directory for one CSV per FRC (frequency_hz, response_amplitude, amplitude_std, stable)."),
    reference_overlay: bool = typer.Option(False, "--reference", help="Also compute the harmonic-balance FRCs of the stored model, overlay and score them."),
    strategy: Optional[str] = typer.Option(None, "--strategy", help="Use only the S-curves of this strategy (needed for files from cbc compare)."),
    sweep_correction: bool = typer.Option(True, "--sweep-correction/--no-sweep-correction", help="Swept S-curves: remove, to first order, the force the growing amplitude itself needs (2 m w dX/dt in quadrature for one mode), using the manifold's own frequency derivatives; --no-sweep-correction fits the points as recorded."),
):
    """Fit the GP response manifold to the S-curves and slice FRCs at constant force, with stability and folds."""
    for F in force_levels:
        if not F > 0:
            _fail(f"--force: {F:g} N must be positive")
    from .store import check_writable, read_results

    res = read_results(results)
    target = output or results
    check_writable(target)
    if plot_path:
        check_writable(plot_path)
    from . import manifold as mf

    report = mf.run_manifold(res, force_levels, reference=reference_overlay, strategy=strategy,
                             sweep_correction=sweep_correction)
    if output:
        import shutil

        output.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(results, output)
    mf.write_manifold(target, report)
    from .progress import print_manifold_summary

    print_manifold_summary(report, target)
    if csv_dir:
        from .csvio import write_frc_csv

        for path in write_frc_csv(csv_dir, report.frcs):
            typer.echo(f"wrote {path}")
    if plot_path:
        from . import plots
        from .store import read_group

        sweeps = {d: read_group(target, f"sweeps/{d}") for d in ("up", "down")}
        plots.plot_manifold(res, report, plot_path, sweeps=sweeps)
        typer.echo(f"wrote {plot_path}")


# ----------------------------------------------------------------------------- identify


@app.command()
@clean_errors
def identify(
    results: Path = typer.Argument(..., help="Results file with measured points: S-curves of any strategy, /frc/<j> and /backbone curves, or a file made by cbc import."),
    terms: List[str] = typer.Option(["auto"], "--terms", help="Nonlinear terms to fit (repeatable or comma-separated): auto (chosen from polynomial_stiffness:2,3,5, quadratic_damping, coulomb_friction, piecewise_linear), linear (none), or TYPE[:ARG] - polynomial_stiffness:N (exponent N), quadratic_damping, coulomb_friction, piecewise_linear[:CLEARANCE in m, else identified]."),
    mass: Optional[float] = typer.Option(None, "--mass", help="The modal mass [kg], when the data cannot separate it from the stiffness (points at one frequency, or at phase resonance only); then not identified."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON document (its keys: docs, Reference, JSON documents): the system, every parameter with its standard error, the terms, the residual."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Write a config (YAML) with the identified system: the file's own config with system: replaced, or a stepped campaign over the measured range for imported data; cbc reference, tune and run accept it."),
    plot_path: Optional[Path] = typer.Option(None, "--plot", help="PNG: the measured points over the identified model's S-curves, FRC or backbone (with the amplitude-dependent natural frequency and damping ratio of a backbone)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Overwrite an existing -o config."),
):
    """Identify the structure's model (mass, natural frequency, damping ratio, nonlinear terms, each
    with a standard error) from the measured points of a results file, by harmonic balance
    run backwards: every point's force is linear in the parameters."""
    from .store import check_writable

    for path in (output, plot_path):
        if path is not None:
            check_writable(path)
    if output is not None and output.exists() and not overwrite:
        _fail(f"{output}: exists; use --overwrite to replace it")
    from . import identify as ident_mod

    ident = ident_mod.identify(results, terms=terms, mass=mass)
    tuned = ident_mod.identified_config(ident) if output is not None or plot_path is not None else None
    if json_out:
        import json

        typer.echo(json.dumps(ident.as_json(), indent=1))
    else:
        from .progress import print_identified

        print_identified(ident, results)
    for line in ident.warnings:
        typer.echo(f"warning: {line}", err=True)
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(f"# the system identified by cbc identify from {results} "
                          f"(residual {100 * ident.residual_rms:.3g} % rms)\n" + tuned.to_yaml())
        typer.echo(f"wrote {output}", err=True)
    if plot_path is not None:
        from .plots import plot_identified

        typer.echo(f"wrote {plot_identified(ident, tuned, plot_path)}", err=True)


# ----------------------------------------------------------------------------- import


@app.command(name="import")
@clean_errors
def import_csv(
    csv_path: Path = typer.Argument(..., metavar="CSV", help="Measured S-curves: columns frequency_hz [Hz], response_amplitude [m], force_amplitude [N], phase_lag_deg [deg] (response behind force), optional invasiveness [N]; one row per point."),
    output: Path = typer.Option(..., "-o", "--output", help="Results file to write (HDF5, the cbc run layout)."),
    overwrite: bool = typer.Option(False, "--force", help="Overwrite an existing output file."),
):
    """Import S-curves measured on a real rig into the results layout (then: cbc manifold)."""
    from .csvio import read_scurves_csv
    from .store import Results, check_writable, write_results

    check_writable(output)
    if output.exists() and not overwrite:
        _fail(f"{output}: exists; use --force to overwrite it")
    curves = read_scurves_csv(csv_path)
    import yaml

    output.parent.mkdir(parents=True, exist_ok=True)
    write_results(output, Results(yaml.safe_dump({"imported_from": str(csv_path)}), dict(enumerate(curves))))
    typer.echo(f"wrote {output}: {len(curves)} S-curve(s), {sum(c.points for c in curves)} points")


# ----------------------------------------------------------------------------- sweep


@app.command()
@clean_errors
def sweep(
    config: Path = typer.Argument(..., help="YAML config file (its system and frequency range are used)."),
    force_level: float = typer.Option(..., "--force", help="Forcing amplitude F [N] of the open-loop sine F sin(phi(t))."),
    rate: float = typer.Option(0.1, "--rate", help="Sweep rate [Hz/s], up and down across the config's frequencies."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Results file to add /sweeps/up and /sweeps/down to; default the config's output (created if missing)."),
):
    """Open-loop sine sweeps up and down (no controller): the jumps at the folds (Fig. 14)."""
    import numpy as np

    cfg = _load(config)
    if not force_level > 0:
        _fail(f"--force: {force_level:g} N must be positive")
    if not rate > 0:
        _fail(f"--rate: {rate:g} Hz/s must be positive")
    from .store import Results, check_writable, read_results, replace_groups, write_results

    out = output or cfg.output_path()
    check_writable(out)
    if out.exists():
        read_results(out, require_scurves=False)  # refuse a corrupt or foreign file before simulating
    from .reference.sweeps import sweeps_up_down

    up, down = sweeps_up_down(cfg, force_level, rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not out.exists():
        write_results(out, Results(cfg.to_yaml(), {}))
    groups = {}
    for sw in (up, down):
        groups[f"sweeps/{sw.direction}"] = {
            "attrs": {"force_amplitude": sw.force_amplitude, "rate_hz_per_s": sw.rate_hz_per_s},
            "datasets": {"frequency_hz": sw.frequency_hz, "response_amplitude": sw.response_amplitude},
        }
    replace_groups(out, groups)
    for sw in (up, down):
        a, f = sw.response_amplitude, sw.frequency_hz
        if a.size < 200:
            typer.echo(f"sweep {sw.direction}: {a.size} cycles")
            continue
        # a jump takes tens of cycles (the decay time): a drop is the first cycle below half
        # the running maximum; a rise the largest growth over 100 cycles
        peak = np.maximum.accumulate(a)
        drops = np.nonzero(a < 0.5 * peak)[0]
        ratio = a[100:] / np.maximum(a[:-100], 1e-300)
        rise = int(np.argmax(ratio))
        text = f"sweep {sw.direction}: {a.size} cycles, peak {a.max():.4g} m at {f[int(np.argmax(a))]:.3f} Hz"
        if sw.direction == "up" and drops.size:
            text += f"; drops below half of {peak[drops[0]]:.4g} m at {f[drops[0]]:.3f} Hz"
        if sw.direction == "down" and ratio[rise] > 1.5:
            text += f"; jumps up {a[rise]:.4g} -> {a[rise + 100]:.4g} m from {f[rise]:.3f} Hz"
        typer.echo(text)
    typer.echo(f"wrote {out}")


# ----------------------------------------------------------------------------- compare


@app.command()
@clean_errors
def compare(
    config: Path = typer.Argument(..., help="YAML config file; each strategy runs on its frequencies with its other settings."),
    strategies_text: str = typer.Option(SCURVE_DEFAULT, "--strategies", help="Comma-separated strategies to compare; for an arclength or pll config the routes to its FRC: arclength, pll, manifold (16 stepped S-curves across the span and the GP slice), default all three."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", help="Results file; default results/<name>-compare.h5 (the table goes beside it as .md)."),
    match: bool = typer.Option(True, "--match-rate/--no-match-rate", help="Find the sweep rate [m/s] at which swept matches stepped's force error (median and max)."),
    overwrite: bool = typer.Option(False, "--force", help="Overwrite an existing output file."),
):
    """Run several strategies on one config and print a Table 4 analogue scored against the model."""
    import numpy as np

    cfg = _load(config)
    from .strategies import REGISTRY

    names = [n.strip() for n in strategies_text.split(",") if n.strip()]
    if cfg.strategy.type in ("arclength", "pll"):
        return _compare_frc(cfg, config, strategies_text, output, overwrite)
    unknown = [n for n in names if n not in REGISTRY]
    if not names or unknown:
        _fail(f"--strategies: unknown strategy {', '.join(unknown) or '(none given)'} (known: {', '.join(REGISTRY)})")
    from .store import check_writable

    out = output or Path("results") / f"{cfg.name}-compare.h5"
    check_writable(out)
    if out.exists() and not overwrite:
        _fail(f"{out}: exists; use --force to overwrite it")
    from . import compare as cmp
    from .reference.harmonic_balance import Model
    from .store import Results, replace_groups, write_results

    model = Model.from_config(cfg)
    scores, curves = [], {}
    for name in names:
        got, wall = cmp.run_strategy(cfg, name)
        scores.append(cmp.score(model, name, got, wall))
        for s in got:
            curves[len(curves)] = s
    findings = []
    by_name = {sc.strategy: sc for sc in scores}
    if match and "stepped" in by_name and "swept" in by_name:
        stepped_curve = by_name["stepped"].scurves[0]
        for statistic in ("median", "max"):
            findings.append(cmp.match_sweep_rate(cfg, stepped_curve, cfg.strategy.sweep_rate, statistic))
    table = cmp.markdown_table(scores, len(cfg.experiment.frequency_list), findings)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_results(out, Results(cfg.to_yaml(), curves))
    groups = {}
    index = 0
    for sc in scores:
        n = len(sc.scurves)
        groups[f"compare/{sc.strategy}"] = {"attrs": {
            "scurves": np.arange(index, index + n), "experiment_time_s": sc.experiment_time_s,
            "force_error_median": sc.force_error_median, "force_error_max": sc.force_error_max,
            "invasiveness_median": sc.invasiveness_median, "invasiveness_max": sc.invasiveness_max}}
        index += n
    groups["compare"] = {"attrs": {"table_markdown": table}}
    replace_groups(out, groups)
    md = out.with_suffix(".md")
    md.write_text(f"# {cfg.name}: strategy comparison\n\n{table}\n")
    typer.echo(table)
    typer.echo(f"wrote {out} and {md}")


def _compare_frc(cfg, config_path, strategies_text, output, overwrite):
    """cbc compare for an FRC config (arclength or pll): the FRC at its force by each route."""
    import numpy as np

    from . import compare as cmp
    from .reference.api import reference_frc
    from .store import ResultsWriter, check_writable, replace_groups, write_frc

    routes = cmp.available_frc_routes() if strategies_text == SCURVE_DEFAULT else \
        [n.strip() for n in strategies_text.split(",") if n.strip()]
    unknown = [n for n in routes if n not in cmp.FRC_ROUTES]
    if not routes or unknown:
        _fail(f"--strategies: unknown route {', '.join(unknown) or '(none given)'} for an FRC config "
              f"(known: {', '.join(cmp.FRC_ROUTES)})")
    out = output or Path("results") / f"{cfg.name}-compare.h5"
    check_writable(out)
    if out.exists() and not overwrite:
        _fail(f"{out}: exists; use --force to overwrite it")
    span = cmp.frc_span(cfg)
    force = cfg.strategy.force_amplitude
    model_curve = reference_frc(cfg, force, span, stability=False)
    scores = []
    for route in routes:
        typer.echo(f"{route}: measuring the FRC at {force:g} N ...", err=True)
        scores.append(cmp.run_frc_route(cfg, route, span, model_curve))
    table = cmp.frc_markdown_table(scores, force, span)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = ResultsWriter(out, cfg.to_yaml())
    measured = [sc for sc in scores if sc.route != "manifold"]
    for j, sc in enumerate(measured):
        writer.commit_curve(sc.curve, j)
    for sc in scores:
        if sc.route == "manifold":
            for i, scurve in sc.scurves.items():
                writer.commit(i, scurve)
    writer.finish()
    manifold = [sc for sc in scores if sc.route == "manifold"]
    if manifold:  # the manifold's slice beside the measured curves, as cbc manifold writes it
        write_frc(out, [(force, manifold[0].curve)], first=len(measured))
    scurve_index = {sc.route: np.array(sorted(sc.scurves), dtype=int) for sc in scores if sc.route == "manifold"}
    groups = {f"compare/{sc.route}": {"attrs": {
        **({"scurves": scurve_index[sc.route]} if sc.route in scurve_index else {}),
        "experiment_time_s": sc.experiment_time_s, "points": sc.points, "unstable_points": sc.unstable,
        "peak_error": sc.peak_error, "fold_error_hz": sc.fold_error_hz,
        "force_error_median": sc.force_error_median, "force_error_max": sc.force_error_max}} for sc in scores}
    groups["compare"] = {"attrs": {"table_markdown": table}}
    replace_groups(out, groups)
    md = out.with_suffix(".md")
    md.write_text(f"# {cfg.name}: routes to the FRC\n\n{table}\n")
    typer.echo(table)
    typer.echo(f"wrote {out} and {md}")


# ----------------------------------------------------------------------------- target

target_app = typer.Typer(no_args_is_help=True, help="Real-time targets (helic-daq protocol v3): a software-in-the-loop target to rehearse on, and a probe of any target.")
app.add_typer(target_app, name="target")


@target_app.command("serve")
@clean_errors
def target_serve(
    config: Path = typer.Argument(..., help="YAML config whose system and rig (modes, sensors, noise, delay, amplifier, drift) the target simulates."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to bind (loopback unless told otherwise: the protocol has no authentication)."),
    port: int = typer.Option(2350, "--port", help="Control (TCP) port; the stream's (UDP) is port + 1. 0 takes a free pair."),
    pace: float = typer.Option(1.0, "--pace", help="Rig seconds per wall-clock second (1 = real time; 5 runs the structure five times faster than real)."),
    drop_packets: float = typer.Option(0.0, "--drop-packets", help="Fraction of stream datagrams to drop, for fault testing (0-1)."),
    max_gain: float = typer.Option(1e6, "--max-gain", help="Largest |ctrl_kp| [N/m] or |ctrl_kd| [N s/m] accepted; beyond it a write gets error 6."),
    no_lms: bool = typer.Option(False, "--no-lms", help="Serve a plain helic-daq device: no LMS on the target (no lms_mu, lms_reset parameters)."),
    watchdog: float = typer.Option(10.0, "--watchdog", help="Seconds without a request after which a client is taken for gone: the target disarms and drops it (the protocol's keep-alive gives up after 10 s)."),
    rest_reading: Optional[float] = typer.Option(None, "--rest-reading", help="helic-standard: the displacement sensor's reading at rest [its unit, e.g. mm]: the standoff (default: the channel's offset, 0 where it is auto)."),
    sample_rate: Optional[float] = typer.Option(None, "--sample-rate", help="The target's sample rate [Hz] (helic-daq's presets: 1000, 2000, 4000, 8000); default: the config's experiment.sample_rate."),
):
    """Serve the config's simulated rig as a protocol-v3 target with helic-daq's base registry
    (identity, timing diagnostics, the table player, arm/safety with a latched trip, mcu_reboot)
    and the discovery beacon on port + 2, free-running at --pace times real time, in the config's
    target.device dialect: cbc (PD toward target_coeffs plus forcing_coeffs in SI, an LMS while
    lms_mu > 0) or helic-standard (helic-daq's StandardProgram: sources in device units, its PID
    in volts, no LMS). Prints 'listening on HOST:PORT (helic-v3, RATE Hz, pace X)'; SIGINT or
    SIGTERM end it (exit 0); SIGHUP resets it (disarmed, parameters at their defaults, uptime from 0)."""
    import signal

    from .rig.target import SoftwareTarget

    cfg = _load(config)
    if not pace > 0:
        _fail("--pace: must be positive (rig seconds per wall-clock second)")
    if not 0.0 <= drop_packets < 1.0:
        _fail("--drop-packets: a fraction in [0, 1)")
    if not 0 <= port <= 65533:
        _fail(f"--port: {port} is not a port (0-65533: the stream takes port + 1, the beacon port + 2)")
    if sample_rate is not None:
        if not sample_rate > 0:
            _fail("--sample-rate: must be positive [Hz]")
        cfg = cfg.with_sample_rate(sample_rate)
    if rest_reading is not None and (cfg.target is None or not cfg.target.standard):
        _fail("--rest-reading: only for a helic-standard target (target.device: helic-standard)")
    try:
        server = SoftwareTarget(cfg, host=host, port=port, pace=pace, drop_packets=drop_packets, max_gain=max_gain,
                                seed=cfg.experiment.seed, lms=not no_lms, watchdog=watchdog, rest_reading=rest_reading)
    except OSError as exc:
        _fail(f"{host}:{port}: cannot listen ({exc.strerror or exc})")
    sys.setswitchinterval(1e-4)   # the control thread answers within 0.1 ms of the loop's
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: server.stop())
    signal.signal(signal.SIGHUP, lambda *_: server.reset())   # a target reset, for fault rehearsal
    typer.echo(f"listening on {server.host}:{server.port} (helic-v3, {server.sample_rate:g} Hz, pace {pace:g})")
    sys.stdout.flush()
    server.serve_forever()


@target_app.command("probe")
@clean_errors
def target_probe(
    address: str = typer.Argument(..., help="HOST:PORT of the target."),
    json_out: bool = typer.Option(False, "--json", help="One JSON document on stdout instead of the tables."),
    timeout: float = typer.Option(2.0, "--timeout", help="Seconds to wait for each answer."),
):
    """Print what a protocol-v3 target offers: its status, parameters (with their values; one too
    large for a response, such as a 4096-value table, is listed with its size and not read) and
    sources with their units. Reads any helic-daq v3 device, its own simulator included."""
    import json

    from .rig.client import probe

    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        _fail(f"{address!r} is not HOST:PORT")
    info = probe(host, int(port), timeout)
    if json_out:
        typer.echo(json.dumps(info, indent=2))
        return
    st = info["status"]
    typer.echo(f"{address}: helic-v3 (version {st['version']}), {st['sample_rate']:g} Hz, up {st['uptime_ms'] / 1000:.1f} s, "
               f"{st['n_params']} parameters, {st['n_sources']} sources")
    for prm in info["parameters"]:
        value = prm["value"]
        if value is None:
            shown = f"[{prm['size']} bytes: too large for one response, not read]"
        elif isinstance(value, list):
            shown = f"[{len(value)} values, |max| {max(abs(v) for v in value):.4g}]"
        else:
            shown = repr(value)
        typer.echo(f"  {prm['index']:3d} {prm['name']:<22} {prm['type']}x{prm['count']:<3} "
                   f"{'rw' if prm['writable'] else 'ro'}  {shown}")
    typer.echo("sources: " + ", ".join(f"{s['name']} [{s['unit']}]" for s in info["sources"]))


def main():  # pragma: no cover - console entry point
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
