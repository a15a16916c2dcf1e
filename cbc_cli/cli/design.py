"""cbc schema, tune, reference: the test designed from the model."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import _fail, _load, app, clean_errors


def _tune_pll(cfg, json_out, output, plot_path):
    """cbc tune for a PLL config: no CBC controller; the PI law's closed-form design, the recommended
    settings, and the periods a point takes, predicted by rehearsing stretches of the curve."""
    from ..design.pll import tune_pll

    if plot_path is not None:
        _fail("--plot: the (kd, mu) plane is CBC's; a pll or backbone config has no CBC controller")
    if cfg.strategy.subharmonic != 1:
        _fail(f"strategy.subharmonic: a 1:{cfg.strategy.subharmonic} subharmonic run holds its frequency along the "
              "branch (no lock to design); its settings are the steady-state test's (interval_periods, "
              "buffer_periods, tol_convergence)")
    if output is not None:
        from ..store import check_writable

        check_writable(output)
    typer.echo("tune: rehearsing stretches of the curve on the model", err=True)
    report = tune_pll(cfg)
    d, rec = report.design, report.recommended
    if json_out:
        import json

        typer.echo(json.dumps(report.as_json(), indent=1))
    else:
        on = f" on harmonic {d['harmonic']} (its lag behind {d['harmonic']}x the forcing phase; gains over {d['harmonic']})" \
            if d.get("harmonic", 1) != 1 else ""
        typer.echo(f"phase-locked loop{on} at {d['frequency_hz']:g} Hz (no CBC controller: kd, kp and the unfolding "
                   "do not apply)")
        typer.echo(f"  plant: decay rate delta_s = c/2m = {d['decay_rate']:.4g} 1/s "
                   f"({d['amplitude_time_constant_periods']:.0f} periods: the amplitude's time constant)")
        typer.echo(f"  LMS phase detector: mu = {d['lms_step']:g}, low-pass w_LP = mu/(2 dt) = {d['w_lp']:.4g} rad/s")
        typer.echo(f"  PI gains (triple root at {d['pole']:.4g} 1/s): kp = {d['kp']:.4g} rad/s per rad, "
                   f"ki = {d['ki']:.4g} rad/s^2 per rad" + (" (configured: pll_kp/pll_ki override)"
                                                           if d["configured"] else ""))
        typer.echo(f"  step boost: {d['boost_periods']} periods at {d['boost_factor']:.3g}x the drive's step")
        typer.echo("recommended: " + ", ".join(f"{k} = {v:g}" if not isinstance(v, str) else f"{k} = {v}"
                                               for k, v in rec.items()))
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

    from ..config import config_schema

    text = json.dumps(config_schema(), indent=2) + "\n"
    if output is None:
        typer.echo(text, nl=False)
        return
    from ..store import check_writable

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
    from ..store import check_writable

    for path in (output, plot_path):
        if path is not None:
            check_writable(path)
    from ..design.tune import Target, tune as run_tune, with_settings

    target = Target(target_median, target_max,
                    target_invasiveness if target_invasiveness is not None else cfg.strategy.tol_invasiveness_abs)

    def progress(message):
        typer.echo(f"tune: {message}", err=True)

    report = run_tune(cfg, target, verify=verify, progress=progress)
    if json_out:
        import json

        typer.echo(json.dumps(report.as_json(), indent=1))
    else:
        from ..progress import print_tune

        print_tune(report)
    if output is not None and report.recommended is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        tuned = with_settings(cfg, report.recommended.settings)
        output.write_text(f"# {config} tuned by cbc tune: kd, kp, lms_step, interval_periods, buffer_periods "
                          "(stepped: lms_extrapolation, first_point_periods)\n"
                          + tuned.to_yaml())
        typer.echo(f"wrote {output}", err=True)
    if plot_path is not None:
        from ..plots import plot_tune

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
    from ..store import check_writable

    out = output or Path("results") / f"{cfg.name}-reference.h5"
    check_writable(out)
    if out.exists() and not overwrite:
        _fail(f"{out}: exists; use --overwrite to replace it")
    from ..reference.api import write_reference

    out.parent.mkdir(parents=True, exist_ok=True)
    summary = write_reference(cfg, out, harmonics=harmonics, points=points, force_levels=force_levels,
                              with_backbone=with_backbone, with_folds=with_folds)
    typer.echo(summary)
    if frf:
        from ..plots import plot_frf

        typer.echo(f"wrote {plot_frf(cfg, frf)}")


def _score_stability(cfg, results: Path) -> None:
    from ..compare import score_file_stability

    typer.echo(f"{results}: {score_file_stability(cfg, results)}")
