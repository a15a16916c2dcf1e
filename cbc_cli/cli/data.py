"""cbc plot, manifold, identify, import, sweep, compare: what the measured data become."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from .common import SCURVE_DEFAULT, _fail, _load, app, clean_errors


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
    from ..store import read_curves, read_frcs, read_results

    res = read_results(results, require_scurves=False)
    curves = read_curves(results)
    out = output or results.with_suffix(".png")
    from ..store import ResultsError, check_writable

    if not curves and not res.scurves:
        raise ResultsError(f"{results}: the results file holds no S-curves and no measured curve")
    check_writable(out)
    from .. import plots

    if curves:
        written = [plots.plot_curves(res.model_config(), curves, out, reference=reference_overlay,
                                     manifold_frcs=read_frcs(results))]
    else:
        from ..store import read_fold_curves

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
    local: bool = typer.Option(False, "--local", help="Local GPs: one per window of about 6 S-curves and a quarter of the amplitude range, each with its own rotated kernel, blended smoothly; for a surface with sharp features beside flat ones (modes that interact, isolas); slower to fit (seconds per 10 S-curves)."),
    sweep_correction: bool = typer.Option(True, "--sweep-correction/--no-sweep-correction", help="Swept S-curves: remove, to first order, the force the growing amplitude itself needs (2 m w dX/dt in quadrature for one mode), using the manifold's own frequency derivatives; --no-sweep-correction fits the points as recorded."),
):
    """Fit the GP response manifold to the S-curves and slice FRCs at constant force, with stability and folds."""
    for F in force_levels:
        if not F > 0:
            _fail(f"--force: {F:g} N must be positive")
    from ..store import check_writable, read_results

    res = read_results(results)
    target = output or results
    check_writable(target)
    if plot_path:
        check_writable(plot_path)
    from .. import manifold as mf

    report = mf.run_manifold(res, force_levels, reference=reference_overlay, strategy=strategy,
                             sweep_correction=sweep_correction, local=local)
    if output:
        import shutil

        output.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(results, output)
    mf.write_manifold(target, report)
    from ..progress import print_manifold_summary

    print_manifold_summary(report, target)
    if csv_dir:
        from ..csvio import write_frc_csv

        for path in write_frc_csv(csv_dir, report.frcs):
            typer.echo(f"wrote {path}")
    if plot_path:
        from .. import plots
        from ..store import read_group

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
    from ..store import check_writable

    for path in (output, plot_path):
        if path is not None:
            check_writable(path)
    if output is not None and output.exists() and not overwrite:
        _fail(f"{output}: exists; use --overwrite to replace it")
    from .. import identify as ident_mod

    ident = ident_mod.identify(results, terms=terms, mass=mass)
    tuned = ident_mod.identified_config(ident) if output is not None or plot_path is not None else None
    if json_out:
        import json

        typer.echo(json.dumps(ident.as_json(), indent=1))
    else:
        from ..progress import print_identified

        print_identified(ident, results)
    for line in ident.warnings:
        typer.echo(f"warning: {line}", err=True)
    if output is not None:
        output.parent.mkdir(parents=True, exist_ok=True)
        output.write_text(f"# the system identified by cbc identify from {results} "
                          f"(residual {100 * ident.residual_rms:.3g} % rms)\n" + tuned.to_yaml())
        typer.echo(f"wrote {output}", err=True)
    if plot_path is not None:
        from ..plots import plot_identified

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
    from ..csvio import import_scurves_csv
    from ..store import check_writable

    check_writable(output)
    if output.exists() and not overwrite:
        _fail(f"{output}: exists; use --force to overwrite it")
    curves = import_scurves_csv(csv_path, output)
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
    from ..store import check_writable, read_results

    out = output or cfg.output_path()
    check_writable(out)
    if out.exists():
        read_results(out, require_scurves=False)  # refuse a corrupt or foreign file before simulating
    from ..reference.sweeps import sweeps_up_down

    up, down = sweeps_up_down(cfg, force_level, rate)
    from ..reference.sweeps import save_sweeps

    save_sweeps(cfg, out, (up, down))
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

    cfg = _load(config)
    from ..strategies import REGISTRY

    names = [n.strip() for n in strategies_text.split(",") if n.strip()]
    if cfg.strategy.type in ("arclength", "pll"):
        return _compare_frc(cfg, config, strategies_text, output, overwrite)
    unknown = [n for n in names if n not in REGISTRY]
    if not names or unknown:
        _fail(f"--strategies: unknown strategy {', '.join(unknown) or '(none given)'} (known: {', '.join(REGISTRY)})")
    from ..store import check_writable

    out = output or Path("results") / f"{cfg.name}-compare.h5"
    check_writable(out)
    if out.exists() and not overwrite:
        _fail(f"{out}: exists; use --force to overwrite it")
    from .. import compare as cmp
    from ..reference.harmonic_balance import Model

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
    md = cmp.save_comparison(cfg, out, scores, curves, table)
    typer.echo(table)
    typer.echo(f"wrote {out} and {md}")


def _compare_frc(cfg, config_path, strategies_text, output, overwrite):
    """cbc compare for an FRC config (arclength or pll): the FRC at its force by each route."""
    from .. import compare as cmp
    from ..reference.api import reference_frc
    from ..store import check_writable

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
    md = cmp.save_frc_comparison(cfg, out, scores, force, table)
    typer.echo(table)
    typer.echo(f"wrote {out} and {md}")
