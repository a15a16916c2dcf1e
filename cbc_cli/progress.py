"""Terminal output of ``cbc run``: a rich progress bar across workers and the summary table."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from .results import duration_text, real_time_factor, stability_words


def mmss(seconds: float) -> str:
    """Seconds as mm:ss (the paper's Tables 4-5 format)."""
    seconds = int(round(seconds))
    return f"{seconds // 60:02d}:{seconds % 60:02d}"


def run_with_progress(cfg, indices, writer, workers, scheduler, quiet):
    """Run the batch with a progress bar of points and a line of S-curves done/running/failed.

    The display starts once the workers exist (batch.BatchEvents.begin) and stops before the
    summary is printed."""
    from .tasks import expected_points

    console = Console(stderr=True)
    totals = {i: expected_points(cfg, i) for i in indices}
    done_points = {i: 0 for i in indices}
    state = {"done": 0, "failed": 0, "running": set()}
    show = not quiet and console.is_terminal
    progress = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("points"),
        TextColumn("[dim]{task.fields[curves]}"), TimeElapsedColumn(), console=console,
        disable=not show, transient=False,
    )

    def curves_text():
        return (f"S-curves {state['done']}/{len(indices)} done, {len(state['running'])} running, "
                f"{state['failed']} failed")

    task = progress.add_task(cfg.name, total=sum(totals.values()) or 1, curves=curves_text())

    def started(i):
        state["running"].add(i)
        progress.update(task, curves=curves_text())

    def point(i, done, total):
        if total != totals[i]:
            progress.update(task, total=progress.tasks[0].total + total - totals[i])
            totals[i] = total
        progress.advance(task, done - done_points[i])
        done_points[i] = done

    def finished(i, scurve):
        state["running"].discard(i)
        state["done"] += 1
        if scurve.status != "complete":
            state["failed"] += 1
        progress.advance(task, max(0, totals[i] - done_points[i]))
        done_points[i] = totals[i]
        progress.update(task, curves=curves_text())

    from . import batch   # here: cbc manifold, plot and compare's summaries need no process pool

    events = batch.BatchEvents(begin=progress.start, started=started, point=point, finished=finished)
    try:
        return batch.run_batch(cfg, indices, writer, workers=workers, events=events, scheduler=scheduler)
    finally:
        progress.stop()


def _console() -> Console:
    """stdout console; tables keep their columns when piped (rich would squeeze them to 80)."""
    console = Console()
    if not console.is_terminal:
        console = Console(width=140)
    return console


# a campaign with more S-curves than this shows its first and last few, and every one with a
# note, in the table (a terminal of 400 identical rows hides the one that matters)
SUMMARY_ROWS = 40
SUMMARY_ENDS = 3


def print_summary(cfg, scurves, out, wall_time_s, resumed=()):
    """The table at the end of a run: one row per S-curve (or, for a long campaign, the first and
    last few and every S-curve with a note), then the totals."""
    console = _console()
    table = Table(title=f"{cfg.name}: {cfg.strategy.type} CBC -> {out}")
    for col in ("#", "f [Hz]", "status", "points", "exp. time", "wall", "max|F_nf| [N]", "note"):
        table.add_column(col, justify="right" if col not in ("status", "note") else "left")
    rows = []
    for i in sorted(scurves):
        s = scurves[i]
        inv = f"{s.max_invasiveness:.3g}" if s.points else "-"
        note = "resumed" if i in resumed else (s.message or "")
        if s.unconverged:
            floor = f", indicator floor {s.noise_floor:.2g} m" if s.noise_floor == s.noise_floor else ""
            note = (note + "; " if note else "") + f"{s.unconverged} point(s) without steady state{floor}"
        if s.saturated:
            note = (note + "; " if note else "") + f"amplifier saturated on {s.saturated} sample(s)"
        if s.stability:
            note = (note + "; " if note else "") + f"stability from data: {s.stability}"
        rows.append((i, [str(i), f"{s.frequency_hz:.4g}", s.status, str(s.points), mmss(s.experiment_time_s),
                         duration_text(s.wall_time_s), inv, note], s.status != "complete" or (note and note != "resumed")))
    shown = rows
    if len(rows) > SUMMARY_ROWS:
        ends = {r[0] for r in rows[:SUMMARY_ENDS] + rows[-SUMMARY_ENDS:]}
        shown = [r for r in rows if r[0] in ends or r[2]][:SUMMARY_ROWS]
    previous = None
    for i, cells, _ in shown:
        if previous is not None and i != previous + 1:
            table.add_row("...", "", "", "", "", "", "", "")
        table.add_row(*cells)
        previous = i
    exp_total = sum(s.experiment_time_s for s in scurves.values())
    if len(shown) < len(rows):
        quiet = sum(1 for r in rows if not r[2])
        table.caption = (f"{len(rows) - len(shown)} of {len(rows)} S-curves not shown ({quiet} complete with no "
                         f"note in all); cbc plot {out} draws them")
    console.print(table)
    floors = [s.noise_floor for s in scurves.values() if s.unconverged and s.noise_floor == s.noise_floor]
    tol = cfg.strategy.tol_convergence
    if floors and tol != "auto":
        floor = float(sorted(floors)[len(floors) // 2])
        Console(stderr=True).print(
            f"warning: tol_convergence {tol:g} m is below the noise floor {floor:.3g} m of the steady-state "
            f"indicator: {sum(s.unconverged for s in scurves.values())} point(s) waited the whole budget. Set "
            f"strategy.tol_convergence to 'auto' or about {3 * floor:.2g} m.", highlight=False)
    sim = sum(s.wall_time_s for s in scurves.values())
    factor = real_time_factor(scurves.values())
    ratio = f", {factor:.0f}x real time per core" if factor == factor else ""
    console.print(f"experiment time {mmss(exp_total)} ({exp_total:.1f} s of rig time); wall "
                  f"{duration_text(wall_time_s)} in all, {duration_text(sim)} simulating{ratio}")


def print_manifold_summary(report, out):
    """One row per FRC: peak, folds, unstable points; model errors with --reference."""

    console = _console()
    man = report.manifold
    table = Table(title=f"manifold of {man.n_points_} points -> {out}")
    cols = ["F0 [N]", "points", "peak X_f [m]", "at [Hz]", "folds [Hz]", "unstable", "isolas"]
    if report.reference:
        cols += ["model peak [m]", "peak err", "model folds [Hz]"]
    for col in cols:
        table.add_column(col, justify="right")
    isolas = []
    for c in report.frcs:
        peak_x, peak_f = c.branch_peaks()        # the main branch's peak (piece 0)
        ff, _ = c.folds()
        row = [f"{c.force_amplitude:g}", str(c.frequency_hz.size), f"{peak_x[0]:.4g}",
               f"{peak_f[0]:.4g}", ", ".join(f"{v:.3f}" for v in ff) or "-", str(int((~c.stable).sum())),
               str(c.isolas)]
        for b, (f0, f1, x0, x1, closed) in enumerate(c.spans()):
            if b and closed:
                isolas.append(f"{c.force_amplitude:g} N: isola {f0:.3f}-{f1:.3f} Hz, {x0 * 1e3:.4g}-{x1 * 1e3:.4g} mm "
                              f"(closed), peak {peak_x[b]:.4g} m at {peak_f[b]:.4g} Hz")
        from .manifold import WIGGLE_SIGMAS

        for f0, f1, x0, x1 in c.unsure or ():
            isolas.append(f"{c.force_amplitude:g} N: unsure at {f0:.3f}-{f1:.3f} Hz, {x0 * 1e3:.4g}-{x1 * 1e3:.4g} mm: a "
                          f"closed contour within {WIGGLE_SIGMAS:g} sigma of F0 (an isola or a ripple of the GP between "
                          "S-curves), not kept: S-curves there would tell")
        pieces = c.branches - 1 - c.isolas
        if pieces:
            isolas.append(f"{c.force_amplitude:g} N: {pieces} more open piece(s) of the level set, where it leaves and "
                          "re-enters the measured S-curves (kept apart in the file's branch dataset)")
        if report.reference:
            ref = report.reference[c.force_amplitude]
            rp = float(ref.response_amplitude.max())
            from .reference.harmonic_balance import turning_points

            turns = turning_points(ref.frequency_hz)
            row += [f"{rp:.4g}", f"{peak_x[0] / rp - 1:+.2%}",
                    ", ".join(f"{ref.frequency_hz[t]:.3f}" for t in turns) or "-"]
        table.add_row(*row)
    console.print(table)
    for line in isolas:
        console.print(line)
    for line in critical_point_lines(report.critical_points):
        console.print(line)
    console.print(f"fit {duration_text(report.fit_time_s)}, slicing {duration_text(report.slice_time_s)}; kernels: "
                  f"F_p {man.gp_in_phase_.kernel_}, F_q {man.gp_quadrature_.kernel_}")
    if man.sweep_corrected_:
        console.print("swept points corrected for the sweep's own force (first order; --no-sweep-correction "
                      "to fit them as recorded)")



def critical_point_lines(points) -> list:
    """The surface's critical points, one line each, and the force range over which each isola
    exists (born at a minimum, joining at the lowest saddle above it)."""
    if points is None or not len(points):
        return []
    words = {1: "isola born at", 0: "branches join at", -1: "isola vanishes at"}
    out = [f"{words[int(k)]} {f:.2f} Hz, {F:.4g} N (X_f {x * 1e3:.4g} mm)" for f, x, F, k in
           zip(points.frequency_hz, points.response_amplitude, points.force_amplitude, points.kind)]
    for k, j in points.isola_ranges():
        top = f"{points.force_amplitude[j]:.4g} N" if j is not None else "beyond the data"
        out.append(f"an isola exists from {points.force_amplitude[k]:.4g} N to {top} (born at "
                   f"{points.frequency_hz[k]:.2f} Hz)")
    return out


def _pct(v) -> str:
    return "-" if v is None or v != v else f"{100 * v:.3g} %"


def print_tune(report):
    """``cbc tune``'s tables: the design figures per frequency, warnings, the recommendation and,
    with --verify, predicted against simulated."""
    console = _console()
    cfg = report.config
    t = report.target
    table = Table(title=f"{cfg.name}: design figures (kd {cfg.controller.kd:g} N s/m, kp {cfg.controller.kp:g} N/m, "
                        f"mu {cfg.lms_step:.3g}, delay {cfg.rig.delay_samples} sample(s))")
    for col in ("f [Hz]", "kd unfolds above [N s/m]", "kd stable [N s/m]", "mu max: small / S-curve",
                "LMS tau [periods] 0,1,..H", "min Re S", "Floquet max", "stepped [s]", "offline [s]",
                "stepped max|F_nf| [N]", "stepped error med / max"):
        table.add_column(col, justify="right")
    for f in sorted(report.designs):
        d = report.designs[f]
        exact = "" if d.lms_monodromy_exact else "*"
        cells = [f"{f:g}", f"{d.kd_min_one_to_one:.4g}", f"[{d.kd_stable[0]:.3g}, {d.kd_stable[1]:.5g}]",
                 f"{d.lms_step_max:.4g} / {d.lms_step_max_scurve:.4g}{exact}",
                 " ".join(f"{v:.3g}" for v in d.lms_time_constants_periods),
                 f"{min(d.re_s):.3g}", f"{d.floquet_max:.3g}"]
        if d.predicted:
            st, off = d.predicted["stepped"], d.predicted["offline"]
            cells += [f"{st.experiment_time_s:.2f}", f"{off.experiment_time_s:.2f}", f"{st.invasiveness_max:.3g}",
                      f"{_pct(st.force_error_median)} / {_pct(st.force_error_max)}"]
        else:
            cells += ["unstable"] + ["-"] * 3
        table.add_row(*cells)
    console.print(table)
    if any(not d.lms_monodromy_exact for d in report.designs.values()):
        console.print("* the period is not a whole number of samples: the LMS bound is exact for the nearest frequency "
                      "whose 20 periods or fewer hold a whole number of samples (within 0.1 % of it)")
    for w in report.warnings:
        Console(stderr=True).print(f"warning: {w}", highlight=False)
    console.print(f"target: force error <= {_pct(t.median)} median and {_pct(t.max)} max against the model, "
                  f"max|F_nf| <= {t.invasiveness:g} N; margins: kd in [2 x unfolding, 0.5 x stable], "
                  "mu <= a third of its bound along the S-curves")
    rec = report.recommended
    if rec is None:
        console.print(f"no recommendation: {report.note}")
        return
    s = rec.settings
    p, v = rec.summary("predicted"), rec.summary("verified")
    console.print(f"recommended: kd {s.kd:.4g} N s/m, kp {s.kp:g} N/m, lms_step {s.lms_step:.4g}, interval_periods "
                  f"{s.interval_periods}, buffer_periods {s.buffer_periods}"
                  + (f", lms_extrapolation true, first_point_periods {s.first_point_periods}"
                     if s.lms_extrapolation else ""))
    freqs = ", ".join(f"{f:g}" for f in sorted(rec.predicted))
    console.print(f"  predicted at {freqs} Hz: {p['experiment_time_s']:.1f} s, force error {_pct(p['force_error_median'])} "
                  f"median / {_pct(p['force_error_max'])} max, max|F_nf| {p['invasiveness_max']:.3g} N")
    if v:
        console.print(f"  simulated:  {v['experiment_time_s']:.1f} s, force error {_pct(v['force_error_median'])} "
                      f"median / {_pct(v['force_error_max'])} max, max|F_nf| {v['invasiveness_max']:.3g} N")
    if report.note:
        console.print(f"  note: {report.note}")
    if report.verification:
        vt = Table(title="--verify: the configured settings, predicted / simulated")
        for col in ("strategy", "f [Hz]", "time [s]", "periods per point", "max|F_nf| [N]", "error median", "error max"):
            vt.add_column(col, justify="right")
        for strategy, rows in report.verification.items():
            for f, m in sorted(rows.items()):
                pr = report.designs[f].predicted.get(strategy)
                if pr is None:
                    continue
                vt.add_row(strategy, f"{f:g}", f"{pr.experiment_time_s:.2f} / {m['experiment_time_s']:.2f}",
                           f"{pr.periods_per_point:.1f} / {m['periods_per_point']:.1f}",
                           f"{pr.invasiveness_max:.3g} / {m['invasiveness_max']:.3g}",
                           f"{_pct(pr.force_error_median)} / {_pct(m['force_error_median'])}",
                           f"{_pct(pr.force_error_max)} / {_pct(m['force_error_max'])}")
        console.print(vt)


def run_curve_with_progress(cfg, writer, quiet):
    """Measure a pll, backbone or arclength curve with a progress bar of its points, committing
    it to the results file (``writer``; None: none) every few points and at the end; returns the
    :class:`Curve`."""
    from .strategies import get_curve

    console = Console(stderr=True)
    strategy = get_curve(cfg.strategy.type)
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("points"),
                        TimeElapsedColumn(), console=console, disable=quiet or not console.is_terminal,
                        transient=False)
    task = progress.add_task(f"{cfg.name}: {cfg.strategy.type}", total=strategy.expected_points(cfg))

    def point(done, total):
        progress.update(task, completed=done, total=max(total, done))

    def checkpoint(curve):
        if writer is not None:
            writer.commit_curve(curve)

    def seeded(scurve):   # arclength from an S-curve: the seeding S-curve is /scurves/0
        if writer is not None:
            writer.commit(0, scurve)

    strategy.on_seed = seeded

    progress.start()
    try:
        curve = strategy.run(cfg, seed=cfg.experiment.seed, on_point=point, checkpoint=checkpoint)
    finally:
        progress.stop()
    if writer is not None:
        writer.commit_curve(curve)
    return curve


def print_curve_summary(cfg, curve, out):
    """One row for a directly measured curve: points, the unstable ones, folds, times."""
    console = _console()
    what = {"pll": "phase-locked FRC", "backbone": "phase-resonance backbone", "arclength": "arclength CBC FRC"}
    table = Table(title=f"{cfg.name}: {what.get(curve.strategy, curve.strategy)} -> {out}")
    k, nu = curve.harmonic, curve.subharmonic
    columns = ["status", "points", "f [Hz]", "X_f [m]" if k == 1 else f"X_{k} [m]", "phase [deg]" if k == 1 else f"phi_{k} [deg]"]
    if k != 1:
        table.title = f"{cfg.name}: {what.get(curve.strategy, curve.strategy)} on harmonic {k} -> {out}"
    if nu != 1:
        columns[3:5] = [f"X_1/{nu} [m]", f"phi_1/{nu} [deg]"]
        table.title = f"{cfg.name}: 1:{nu} subharmonic branch -> {out}"
    if curve.kind == "frc":
        columns += ["force [N]", "unstable", "folds [Hz]"]
    else:
        columns += ["force [N]"]
    columns += ["exp. time", "wall"]
    for col in columns:
        table.add_column(col, justify="left" if col == "status" else "right")

    def span(values, fmt):
        values = np.asarray(values, dtype=float)
        return f"{fmt.format(values.min())}-{fmt.format(values.max())}" if values.size else "-"

    amplitude, lag = ((curve.response_amplitude, curve.phase_lag_deg) if k == 1 and nu == 1 else
                      (curve.harmonic_amplitude, curve.harmonic_phase_lag_deg))
    cells = [curve.status, str(curve.points), span(curve.frequency_hz, "{:.4g}"), span(amplitude, "{:.3g}"),
             span(lag, "{:.1f}")]
    if curve.kind == "frc":
        folds = curve.folds["frequency_hz"] if curve.folds else []
        cells += [f"{curve.set_force:g}", str(int(np.sum(~curve.stable))) if curve.points else "0",
                  ", ".join(f"{f:.4g}" for f in folds) or "-"]
    else:
        cells += [span(curve.force_amplitude, "{:.3g}")]
    cells += [mmss(curve.experiment_time_s), duration_text(curve.wall_time_s)]
    table.add_row(*cells)
    words = stability_words(curve.stable_from_data, curve.bifurcations)
    caption = "; ".join(m for m in (curve.message, f"stability from data: {words}" if words else "") if m)
    if caption:
        table.caption = caption
    console.print(table)
    factor = curve.experiment_time_s / curve.wall_time_s if curve.wall_time_s > 0 else float("nan")
    per_point = curve.experiment_time_s / curve.points if curve.points else float("nan")
    console.print(f"experiment time {mmss(curve.experiment_time_s)} ({curve.experiment_time_s:.1f} s of rig time, "
                  f"{per_point:.2f} s per point); wall {duration_text(curve.wall_time_s)}, {factor:.0f}x real time")
    for line in curve_branch_lines(curve) + harmonic_lines(curve):
        console.print(line)


def harmonic_lines(curve) -> list:
    """A lock on harmonic k > 1: where its lag crossed 90 deg (the superharmonic's phase resonance),
    and the largest amplitude."""
    if curve.subharmonic != 1 and curve.points:
        a, f = curve.harmonic_amplitude, curve.frequency_hz
        return [f"1:{curve.subharmonic} subharmonic: X_1/{curve.subharmonic} {a.min():.4g} to {a.max():.4g} m over "
                f"{f.min():.5g}-{f.max():.5g} Hz"]
    if curve.harmonic == 1 or not curve.points:
        return []
    a, lag, f = curve.harmonic_amplitude, curve.harmonic_phase_lag_deg, curve.frequency_hz
    j = int(np.argmax(a))
    out = [f"harmonic {curve.harmonic}: peak X_{curve.harmonic} = {a[j]:.4g} m at {f[j]:.5g} Hz"]
    cross = np.nonzero((lag[:-1] - 90.0) * (lag[1:] - 90.0) <= 0.0)[0]
    if curve.kind == "frc" and cross.size:
        i = int(cross[0])
        share = (90.0 - lag[i]) / (lag[i + 1] - lag[i]) if lag[i + 1] != lag[i] else 0.0
        out.append(f"phase resonance (phi_{curve.harmonic} = 90 deg) at {f[i] + share * (f[i + 1] - f[i]):.5g} Hz")
    return out


def curve_branch_lines(curve) -> list:
    """An FRC traced by branches (arclength from an S-curve): the main branch's peak and each
    other piece's span, closed or not; none for a curve traced in one piece."""
    if curve.branch is None or curve.branch_closed is None:
        return []
    out = [f"main branch: peak X_f = {curve.branch_peak_amplitude[0]:.4g} m at {curve.branch_peak_frequency_hz[0]:.4g} Hz"]
    for b in range(1, len(curve.branch_closed)):
        sel = curve.branch == b
        f, x = curve.frequency_hz[sel], curve.response_amplitude[sel]
        kind = "isola" if curve.branch_closed[b] else "branch (not closed)"
        out.append(f"{kind} {b}: {f.min():.3f}-{f.max():.3f} Hz, {x.min() * 1e3:.4g}-{x.max() * 1e3:.4g} mm, "
                   f"{int(sel.sum())} points, {int(np.sum(~curve.stable[sel]))} unstable")
    return out


def print_identified(ident, source):
    """``cbc identify``'s table: each parameter with its standard error, the terms, the residual."""
    from rich.markup import escape

    console = _console()
    table = Table(title=f"{source}: the identified model ({ident.points} points, "
                        f"residual {100 * ident.residual_rms:.3g} % rms of each point's force)")
    for col in ("parameter", "value", "std", "std [%]"):
        table.add_column(col, justify="right" if col != "parameter" else "left")
    units = {"mass": "kg", "natural_frequency": "Hz", "damping_ratio": "-"}
    for key, p in ident.parameters.items():
        v, s = p["value"], p["std"]
        unit = units.get(key, _term_unit(key))
        given = " (given)" if key == "mass" and ident.mass_given else ""
        table.add_row(escape(f"{key} [{unit}]{given}"), f"{v:.6g}", f"{s:.2g}", f"{100 * s / abs(v):.2g}" if v else "-")
    console.print(table)
    console.print("terms: " + (", ".join(ident.terms) if ident.terms else "none (a linear structure)"))
    if ident.model_error is not None:
        e = ident.model_error
        console.print(f"the identified model's S-curves against the measured force at {e['points']} points: "
                      f"{_pct(e['median'])} median, {_pct(e['max'])} max")
    if ident.backbone is not None:
        b = ident.backbone
        console.print(f"backbone: natural frequency {b['natural_frequency'][0]:.5g} -> {b['natural_frequency'][-1]:.5g} Hz, "
                      f"damping ratio {b['damping_ratio'][0]:.4g} -> {b['damping_ratio'][-1]:.4g} over X_f "
                      f"{b['response_amplitude'][0]:.3g} -> {b['response_amplitude'][-1]:.3g} m")


def _term_unit(key: str) -> str:
    kind, _, field = key.partition(".")
    if kind == "polynomial_stiffness":
        return f"N/m^{field}"
    return {"quadratic_damping": "N s^2/m^2", "coulomb_friction": "N"}.get(
        kind, "N/m" if field == "stiffness" else "m")
