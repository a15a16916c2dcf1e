"""The campaign, one door: :func:`run_campaign` runs any config as ``cbc run`` does.

S-curves (one per frequency, in parallel on local processes or a Dask cluster), a measured
curve (pll, backbone, arclength) or a fold curve (folds): the results writer, its journal (a
killed run leaves a readable file), the resume rules, the live page, progress, and on a
real-time target its sample rate and preflight. It returns an :class:`Outcome` saying what
happened; the command line only prints it and maps it to an exit code.

    from cbc_cli.campaign import run_campaign
    from cbc_cli.config import load_config

    outcome = run_campaign(load_config("configs/duffing-folds.yaml"), "results/folds.h5", force=True)
    print(outcome.status, outcome.points, outcome.rig_time_s)

Lines a run says while it lasts (notes, warnings, the live page's address, a folds run's points)
go to ``report(line, err)`` when given, and are kept in ``Outcome.log`` either way.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from .errors import InputError

# exit codes of `cbc run` (the Outcome's exit_code)
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


@dataclass
class Outcome:
    """What a campaign did.

    ``status``: "complete" (everything measured), "failed" (an S-curve, curve or fold curve did
    not complete: diverged, or the link was lost) or "interrupted" (Ctrl-C; what was measured is
    kept). ``kind``: "scurves", "curve" or "folds". ``scurves``: by index, the S-curves this run
    measured (Summary rows, or SCurve objects with ``keep``), ``resumed`` those kept from the
    file; ``curves`` the measured curves (one; several only for a complete file resumed);
    ``folds`` the fold curve's (attrs, datasets). ``messages``: the closing lines (why it did
    not complete, what to do next), ``log`` every line the run said. ``summary``: whether the
    file was merged and its summary can be printed (not when a second Ctrl-C stopped the merge).
    """

    kind: str
    path: Optional[Path]          # None: a campaign run in memory
    status: str = "complete"
    scurves: dict = field(default_factory=dict)
    resumed: dict = field(default_factory=dict)
    curves: list = field(default_factory=list)
    folds: Optional[tuple] = None
    messages: list = field(default_factory=list)
    log: list = field(default_factory=list)
    wall_time_s: float = 0.0
    summary: bool = True
    nothing_to_do: bool = False
    message: str = ""         # a fold curve's own message (why it ended where it did)

    @property
    def exit_code(self) -> int:
        return {"complete": EXIT_OK, "failed": EXIT_FAILED, "interrupted": EXIT_INTERRUPTED}[self.status]

    @property
    def all_scurves(self) -> dict:
        return {**self.resumed, **self.scurves}

    @property
    def statuses(self) -> dict:
        """Status per S-curve index, per curve ("frc/0", "backbone") or of "folds/0"."""
        if self.kind == "scurves":
            return {i: s.status for i, s in sorted(self.all_scurves.items())}
        if self.kind == "folds":
            return {"folds/0": self.folds[0]["status"]} if self.folds else {}
        return {("backbone" if c.kind == "backbone" else "frc/0"): c.status for c in self.curves}

    @property
    def points(self) -> int:
        """Points measured (S-curve points, curve points, or fold points)."""
        if self.kind == "scurves":
            return int(sum(s.points for s in self.all_scurves.values()))
        if self.kind == "folds":
            return int(len(self.folds[1]["frequency_hz"])) if self.folds else 0
        return int(sum(c.points for c in self.curves))

    @property
    def rig_time_s(self) -> float:
        if self.kind == "scurves":
            return float(sum(s.experiment_time_s for s in self.all_scurves.values()))
        if self.kind == "folds":
            return float(self.folds[0]["experiment_time_s"]) if self.folds else 0.0
        return float(sum(c.experiment_time_s for c in self.curves))


class LivePage:
    """The live page of a results file, served by a process of its own from the moment the file
    exists (:meth:`start`, called once the writer made it) to the run's end."""

    GRACE_S = 0.6   # an open page's next poll (every 0.4 s) is waited for this long, so that it shows the end

    def __init__(self, out, port: int, say):
        self.out, self.port, self.say, self.process = out, port, say, None

    def start(self):
        from .view.server import ViewProcess

        try:
            self.process = ViewProcess(self.out, "127.0.0.1", self.port)
        except OSError as exc:   # the port taken: the run goes on without its page
            self.say(f"warning: --view: cannot serve on 127.0.0.1:{self.port} ({exc}); the run goes on without it; "
                     f"cbc view {self.out} shows the file meanwhile", True)
            return
        self.say(f"serving {self.process.url} ({self.out})", False)
        sys.stdout.flush()

    def stop(self):
        if self.process is not None:
            self.process.stop(self.GRACE_S)


def run_campaign(cfg, out, *, resume: bool = False, force: bool = False, workers: int = 0,
                 scheduler: Optional[str] = None, view: Optional[int] = None, quiet: bool = True,
                 report: Optional[Callable[[str, bool], None]] = None, warn: bool = True,
                 on_end: Optional[Callable[["Outcome"], None]] = None) -> Outcome:
    """Run the campaign of ``cfg`` into the results file ``out``, as ``cbc run`` does.

    ``out`` None: in memory, no file (no journal, resume or live page): the Outcome holds the
    SCurve and Curve objects themselves (``cbc compare`` and the paper's report run so).
    ``warn``: check the settings first and say what is likely to disappoint (as ``cbc run``).

    ``resume``: continue a partial file (its complete and diverged S-curves kept, the rest run;
    a curve or fold curve is measured again in one piece); ``force``: overwrite an existing file
    (without either, an existing file is an error). ``workers``: local processes (0: one per
    available core), or ``scheduler``: a Dask scheduler's address. ``view``: serve the live page
    on this port of 127.0.0.1 while the run lasts (0: a free port). ``quiet``: no progress bar.
    ``report(line, err)``: called with each line the run says as it says it. ``on_end(outcome)``:
    called once the campaign has ended and before the live page stops (``cbc run`` prints its
    summary there, so that an open page shows the end).

    Bad input (an unwritable or foreign file, an unreachable target) raises
    :class:`cbc_cli.errors.InputError` or :class:`cbc_cli.rig.base.RigError` before anything is
    written."""
    from .store import ResultsError, check_writable, read_attrs

    log: list = []

    def say(line: str, err: bool = True) -> None:
        log.append(line)
        if report is not None:
            report(line, err)

    if workers < 0:
        raise InputError("--workers: must be >= 0")
    if out is None:
        if resume or view is not None:
            raise InputError("resume and the live page need a results file (out)")
    else:
        out = Path(out)
        check_writable(out)
        if out.exists() and not (resume or force):
            raise InputError(f"{out}: exists; use --force to overwrite it or --resume to continue it")
    if cfg.target is not None:
        from .rig.remote import preflight, target_sample_rate

        rate = target_sample_rate(cfg)
        if abs(rate - cfg.experiment.sample_rate) > 1e-6 * rate:
            # the target's rate rules: the waits, the LMS step and the design are the target's
            say(f"note: the target samples at {rate:g} Hz: the run is designed and run at {rate:g} Hz "
                f"(the config's experiment.sample_rate is {cfg.experiment.sample_rate:g} Hz)")
            cfg = cfg.with_sample_rate(rate)
        preflight(cfg)        # before anything is written: the target answers, has what the strategy needs, the loop closes
        workers = 1           # one client at a time
    resuming = resume and out is not None and out.exists()
    if resuming and without_target(read_attrs(out).get("config", "")) != without_target(cfg.to_yaml()):
        raise ResultsError(f"{out}: was written by a different config; use --force to overwrite it")
    _warn(cfg, say, warn)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
    page = LivePage(out, view, say) if view is not None else None
    try:
        if cfg.strategy.type == "folds":
            outcome = _folds(cfg, out, resuming, quiet, page, say)
        elif cfg.strategy.continuation:
            outcome = _curve(cfg, out, resuming, quiet, page, say)
        else:
            outcome = _scurves(cfg, out, resuming, quiet, page, say, workers, scheduler)
        outcome.log = log
        if on_end is not None:
            on_end(outcome)
    finally:
        if page is not None:
            page.stop()
    return outcome


def _warn(cfg, say, warn: bool) -> None:
    if warn:
        from .design.warnings import run_warnings

        for warning in run_warnings(cfg, lms=True):
            say(f"warning: {warning}")


def _kept(out) -> str:
    """Where what was measured is kept: " in FILE", or nothing for a campaign in memory."""
    return f" in {out}" if out is not None else ""


def _writer(cfg, out, page, resume=False):
    """The results writer (a valid file from the start), once the live page serves the file;
    None for a campaign in memory."""
    from .store import ResultsWriter

    if out is None:
        return None
    writer = ResultsWriter(out, cfg.to_yaml(), attrs={"rig": rig_name(cfg)}, resume=resume)
    if page is not None:
        page.start()
    return writer


def _scurves(cfg, out, resuming, quiet, page, say, workers, scheduler) -> Outcome:
    """One S-curve per frequency, committed as each ends."""
    from . import batch
    from .progress import run_with_progress
    from .store import read_summaries

    freqs = cfg.experiment.frequency_list
    # a valid file from the start (kept when resuming): a kill at any moment leaves one
    writer = _writer(cfg, out, page, resume=resuming)
    for note in writer.notes if writer is not None else ():
        say(f"note: {out}: {note}")
    existing = {}
    if resuming:
        # complete and diverged S-curves are final (a rerun would diverge again); the rest run
        existing = {i: s for i, s in read_summaries(out)[1].items() if s.status in ("complete", "diverged")
                    and not s.message.startswith("failed:")}
    todo = [i for i in range(len(freqs)) if i not in existing]
    n_workers = workers or batch.default_workers()
    ran = run_with_progress(cfg, todo, writer, n_workers, scheduler, quiet)
    outcome = Outcome("scurves", out, scurves=ran.scurves, resumed=existing, wall_time_s=ran.wall_time_s)
    try:
        if writer is not None:
            writer.finish()
    except KeyboardInterrupt:  # a second Ctrl-C during the merge: the linked file stays valid
        outcome.status, outcome.summary = "interrupted", False
        outcome.messages.append(f"interrupted while merging: {out} links its S-curves in "
                                f"{writer.journal.directory.name}/; run again with --resume to merge")
        return outcome
    all_curves = outcome.all_scurves
    if ran.interrupted:
        outcome.status = "interrupted"
        outcome.messages.append("interrupted: finished S-curves are kept; run again with --resume to complete")
        return outcome
    lost = [i for i, s in ran.scurves.items() if s.status == "interrupted" and s.message.startswith("link lost")]
    if lost:
        done = sum(1 for s in all_curves.values() if s.status == "complete")
        outcome.status = "failed"
        outcome.messages.append(f"error: S-curve {lost[0]}: {all_curves[lost[0]].message}; {done} finished S-curve(s) "
                                f"are kept{_kept(out)}: restart the target and run again with --resume")
        return outcome
    failed = [i for i, s in all_curves.items() if s.status != "complete"]
    if failed:
        outcome.status = "failed"
        outcome.messages.append(f"{len(failed)} S-curve(s) did not complete: " + ", ".join(
            f"{i} ({all_curves[i].status}: {all_curves[i].message})" for i in sorted(failed)))
    return outcome


def _folds(cfg, out, resuming, quiet, page, say) -> Outcome:
    """The seeding S-curve (/scurves/0), then the fold curve (/folds/0), committed after each fold
    point (measured in one piece: resume measures it again)."""
    from . import live
    from .strategies.folds import folds_group, track_folds

    if resuming:
        say(f"note: {out}: a fold curve is measured in one piece; --resume measures it again")
    s = cfg.strategy
    writer = _writer(cfg, out, page)
    start = time.perf_counter()
    outcome = Outcome("folds", out)

    def seed(scurve):
        if writer is not None:
            writer.commit(0, scurve)
        outcome.scurves[0] = scurve
        if not quiet:
            say(f"seeding S-curve at {s.frequency_start:g} Hz: {scurve.points} points, {scurve.status}", False)

    def point(track):
        if writer is not None:
            writer.commit_group("folds/0", *folds_group(track, time.perf_counter() - start))
        if not quiet:
            p = track.points[-1]
            say(f"fold {len(track.points):3d}: {p.frequency_hz:8.4f} Hz  kind {p.kind:+d}  X_f {p.response_amplitude:.4g} m  "
                f"F_f {p.force_amplitude:.4g} +- {p.force_std:.2g} N  (rig time {track.rig_time_s:.1f} s)", False)

    journal = writer.journal if writer is not None else None
    with live.publishing(journal, 0, s.frequency_start, "stepped"):   # the seed's points, for the view
        track = track_folds(cfg, s.frequency_start, s.frequency_stop, on_seed=seed, on_point=point)
    attrs, data = folds_group(track, time.perf_counter() - start)
    if writer is not None:
        writer.commit_group("folds/0", attrs, data)
        writer.finish()
    outcome.folds, outcome.wall_time_s = (attrs, data), float(attrs["wall_time_s"])
    outcome.message = track.message
    if track.interrupted:
        outcome.status = "interrupted"
        outcome.messages.append(f"interrupted: the {len(track.points)} fold point(s) measured are kept{_kept(out)}")
    elif attrs["status"] != "complete":
        outcome.status = "failed"
        outcome.messages.append(f"folds did not complete: {track.message}")
    return outcome


def _curve(cfg, out, resuming, quiet, page, say) -> Outcome:
    """pll, backbone and arclength: one curve, measured in one piece (the rig's lock cannot be
    taken up again from a file, so resume measures an unfinished one again)."""
    from .progress import run_curve_with_progress
    from .store import read_curves

    if resuming:
        kept = read_curves(out)
        if kept and all(c.status == "complete" for c in kept.values()):
            say(f"note: {out}: its {cfg.strategy.type} curve is complete; nothing to resume")
            return Outcome("curve", out, curves=list(kept.values()), nothing_to_do=True)
        say(f"note: {out}: a {cfg.strategy.type} curve is measured in one piece; --resume measures the "
            "unfinished one again from the start")
    writer = _writer(cfg, out, page)
    curve = run_curve_with_progress(cfg, writer, quiet)
    outcome = Outcome("curve", out, curves=[curve], wall_time_s=curve.wall_time_s)
    try:
        if writer is not None:
            writer.finish()
    except KeyboardInterrupt:
        outcome.status, outcome.summary = "interrupted", False
        outcome.messages.append(f"interrupted while merging: {out} links its curve in {writer.journal.directory.name}/")
        return outcome
    if curve.status == "interrupted" and curve.message.startswith("link lost"):
        outcome.status = "failed"
        outcome.messages.append(f"error: {curve.message}; the {curve.points} point(s) measured are kept{_kept(out)}")
    elif curve.status == "interrupted":
        outcome.status = "interrupted"
        outcome.messages.append(f"interrupted: the {curve.points} point(s) measured are kept{_kept(out)}")
    elif curve.status != "complete":
        outcome.status = "failed"
        outcome.messages.append(f"{cfg.strategy.type} did not complete ({curve.status}): {curve.message}; the "
                                f"{curve.points} point(s) measured are kept{_kept(out)}")
    return outcome


def fold_critical_lines(outcome: Outcome) -> list:
    """The response surface's critical points the fold curves met (``isola born at 42.80 Hz,
    1.023 N``), each with its force's standard error, and each isola's force range."""
    from .analysis.critical import CriticalPoints
    from .progress import critical_point_lines

    crit = outcome.folds[1].get("critical_points") if outcome.folds else None
    if crit is None or not len(crit["kind"]):
        return []
    points = CriticalPoints(crit["frequency_hz"], crit["response_amplitude"], crit["force_amplitude"], crit["kind"])
    lines = critical_point_lines(points)
    for k, std in enumerate(crit["force_std"]):
        lines[k] += f" +- {std:.2g} N"
    return lines


def folds_summary_line(cfg, outcome: Outcome) -> str:
    """The one line that ends a folds run: the fold points by kind, the cusp, the times."""
    attrs, data = outcome.folds
    up, down = int((data["kind"] == 1).sum()), int((data["kind"] == -1).sum())
    cusp = (f"cusp at {attrs['cusp_frequency_hz']:.5g} Hz and {attrs['cusp_force']:.4g} N"
            if math.isfinite(attrs["cusp_frequency_hz"]) else "no cusp met")
    message = outcome.message
    return (f"{cfg.name}: fold curve -> {outcome.path}: {up} upper and {down} lower fold points, {cusp}; "
            f"{attrs['experiment_time_s']:.1f} s of rig time, wall {attrs['wall_time_s']:.2f} s"
            + (f"; {message}" if message else ""))


def without_target(config_yaml: str) -> str:
    """A stored config without its target: section (a campaign resumed against a restarted
    target, at another address, is the same campaign)."""
    from .config import safe_load

    data = safe_load(config_yaml) or {}
    if isinstance(data, dict):
        data.pop("target", None)
    return repr(data)


def rig_name(cfg) -> str:
    """The results file's root attribute ``rig``: helic-v3://HOST:PORT, or simulated."""
    return f"helic-v3://{cfg.target.host}:{cfg.target.port}" if cfg.target is not None else "simulated"
