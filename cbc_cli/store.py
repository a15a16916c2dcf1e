"""The HDF5 results layout (docs/reference/results.md), read and written.

Every write goes to ``<file>.tmp`` and is renamed over the target (``os.replace`` is atomic
on POSIX), so a process killed at any moment leaves either the previous complete file or the
new one, never a half-written one. A run commits its S-curves one by one through a journal of
per-S-curve files linked from the results file, and merges them into one file at its end
(:class:`ResultsWriter`).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import secrets
import shutil
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Iterator, Optional

import h5py
import numpy as np

from . import __version__
from .errors import InputError
from .results import Curve, History, Samples, SCurve, Summary, summarise

HISTORY_FIELDS = tuple(f.name for f in fields(History))  # `/scurves/<i>/history/` datasets


class ResultsError(InputError):
    """A results file that is missing, unreadable or not in the cbc_cli layout (one line)."""


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _dataset(group: h5py.Group, name: str, value) -> None:
    """A contiguous dataset holding ``value``, through h5py's low-level API: the high-level
    create_dataset costs ~0.1 ms of argument handling per call, a third of an S-curve's commit."""
    arr = np.ascontiguousarray(value)
    dset = h5py.h5d.create(group.id, name.encode(), h5py.h5t.py_create(arr.dtype, logical=True),
                           h5py.h5s.create_simple(arr.shape))
    if arr.size:
        dset.write(h5py.h5s.ALL, h5py.h5s.ALL, arr)


def write_scurve(group: h5py.Group, scurve: SCurve) -> None:
    """Fill `/scurves/<i>/` from an :class:`SCurve` (fields one to one)."""
    for name in SCurve.ATTRS:
        if getattr(scurve, name) is not None:
            group.attrs[name] = getattr(scurve, name)
    for name in SCurve.dataset_names():
        value = getattr(scurve, name)
        if value is not None:
            _dataset(group, name, np.asarray(value))
    if scurve.history is not None:
        hist = group.create_group("history")
        for name in HISTORY_FIELDS:
            _dataset(hist, name, np.asarray(getattr(scurve.history, name), dtype=float))
    if scurve.samples is not None:
        write_samples(group, scurve.samples)


def write_samples(group: h5py.Group, samples: Samples) -> None:
    """`<group>/samples/`: x and f (n, P) float32 and attr sample_rate_hz."""
    g = group.create_group("samples")
    g.attrs["sample_rate_hz"] = float(samples.sample_rate_hz)
    _dataset(g, "x", np.asarray(samples.x, dtype=np.float32))
    _dataset(g, "f", np.asarray(samples.f, dtype=np.float32))


CURVE_ATTRS = ("strategy", "status", "experiment_time_s", "wall_time_s", "message")
STABILITY_DATASETS = ("floquet_multipliers", "stable_from_data")   # written with stability: only
LINK_ATTRS = ("lost_packets", "recaptured_periods")   # written for runs on a remote target only
CURVE_DATASETS = ("frequency_hz", "response_amplitude", "phase_lag_deg", "time", "response_harmonics",
                  "force_harmonics")


def write_curve(group: h5py.Group, curve: Curve) -> None:
    """Fill `/frc/<j>/` or /backbone/ from a :class:`Curve` (docs/reference/results.md)."""
    for name in CURVE_ATTRS:
        group.attrs[name] = getattr(curve, name)
    for name in LINK_ATTRS:
        if getattr(curve, name) is not None:
            group.attrs[name] = int(getattr(curve, name))
    for name in CURVE_DATASETS:
        _dataset(group, name, np.asarray(getattr(curve, name), dtype=float))
    for name in STABILITY_DATASETS:
        if getattr(curve, name) is not None:
            _dataset(group, name, np.asarray(getattr(curve, name)))
    if curve.bifurcations is not None:
        group.attrs["bifurcations"] = curve.bifurcations
    if curve.samples is not None:
        write_samples(group, curve.samples)
    if curve.harmonic != 1 or curve.subharmonic != 1:
        group.attrs["harmonic"] = int(curve.harmonic)
        group.attrs["subharmonic"] = int(curve.subharmonic)
        for name in HARMONIC_DATASETS:
            _dataset(group, name, np.asarray(getattr(curve, name), dtype=float))
    if curve.kind == "backbone":
        _dataset(group, "force_amplitude", np.asarray(curve.force_amplitude, dtype=float))
    else:
        group.attrs["force_amplitude"] = float(curve.set_force)
        _dataset(group, "force_amplitude_measured", np.asarray(curve.force_amplitude, dtype=float))
        _dataset(group, "stable", np.asarray(curve.stable, dtype=bool))
        if curve.branch is not None:
            _dataset(group, "branch", np.asarray(curve.branch, dtype=np.int16))
            group.attrs["branch_closed"] = np.asarray(curve.branch_closed, dtype=bool)
            group.attrs["isolas"] = int(curve.isolas)
            group.attrs["branch_peak_amplitude"] = np.asarray(curve.branch_peak_amplitude, dtype=float)
            group.attrs["branch_peak_frequency_hz"] = np.asarray(curve.branch_peak_frequency_hz, dtype=float)


HARMONIC_DATASETS = ("harmonic_amplitude", "harmonic_phase_lag_deg")   # a lock on a harmonic k > 1
BRANCH_ATTRS = ("branch_closed", "isolas", "branch_peak_amplitude", "branch_peak_frequency_hz")


def read_curve(group: h5py.Group, kind: str) -> Curve:
    a = group.attrs
    data = {n: group[n][()] for n in CURVE_DATASETS if n in group}
    nb = data["response_harmonics"].shape[1] if "response_harmonics" in data else 1
    m = group["frequency_hz"].shape[0]
    if kind == "backbone":
        force, set_force, stable = group["force_amplitude"][()], float("nan"), None
    else:
        force = group["force_amplitude_measured"][()] if "force_amplitude_measured" in group else np.full(m, np.nan)
        set_force, stable = float(a.get("force_amplitude", np.nan)), group["stable"][()].astype(bool)
    return Curve(kind=kind, strategy=_text(a.get("strategy", "")), status=_text(a.get("status", "complete")),
                 experiment_time_s=float(a.get("experiment_time_s", 0.0)), wall_time_s=float(a.get("wall_time_s", 0.0)),
                 frequency_hz=data["frequency_hz"], response_amplitude=data["response_amplitude"], force_amplitude=force,
                 phase_lag_deg=data.get("phase_lag_deg", np.full(m, np.nan)), time=data.get("time", np.zeros(m)),
                 response_harmonics=data.get("response_harmonics", np.zeros((m, nb))),
                 force_harmonics=data.get("force_harmonics", np.zeros((m, nb))), stable=stable, set_force=set_force,
                 message=_text(a.get("message", "")),
                 **{n: group[n][()] for n in STABILITY_DATASETS if n in group},
                 **({"bifurcations": _text(a["bifurcations"])} if "bifurcations" in a else {}),
                 **({"samples": _read_samples(group["samples"])} if "samples" in group else {}),
                 **({"branch": group["branch"][()], **{n: a[n] for n in BRANCH_ATTRS if n in a}}
                    if kind == "frc" and "branch" in group else {}),
                 **({"harmonic": int(a["harmonic"]), "subharmonic": int(a.get("subharmonic", 1)),
                     **{n: group[n][()] for n in HARMONIC_DATASETS if n in group}} if "harmonic" in a else {}),
                 **{n: int(a[n]) for n in LINK_ATTRS if n in a})


def read_curves(path) -> dict:
    """The curves measured directly in a results file: {`"frc/<j>"`: Curve, "backbone": Curve} for
    those written by a pll, backbone or arclength run (a strategy attribute)."""
    out = {}
    with open_results(path) as f:
        if "frc" in f:
            for name in sorted(f["frc"], key=_natural):
                g = f["frc"][name]
                if "strategy" in g.attrs:
                    curve = out[f"frc/{name}"] = read_curve(g, "frc")
                    if "folds" in g:   # a measured FRC's folds (ResultsWriter.commit_curve)
                        curve.folds = {k: g["folds"][k][()] for k in g["folds"]}
        if "backbone" in f:
            out["backbone"] = read_curve(f["backbone"], "backbone")
    return out


def read_fold_curves(path) -> dict:
    """The fold curves of a results file: {"folds/<j>": {...}} (measured, or the model's from
    ``cbc reference --folds``; datasets and the cusp's attributes) and "manifold/fold_curve" (the
    fitted surface's), each a dict of arrays (and cusp_frequency_hz, cusp_force, strategy)."""
    out = {}
    with open_results(path) as f:
        groups = [(f"folds/{n}", f["folds"][n]) for n in sorted(f["folds"], key=_natural)] if "folds" in f else []
        if "manifold" in f and "fold_curve" in f["manifold"]:
            groups.append(("manifold/fold_curve", f["manifold"]["fold_curve"]))
        for name, g in groups:
            item = {k: g[k][()] for k in g if isinstance(g[k], h5py.Dataset)}
            for a in ("cusp_frequency_hz", "cusp_force"):
                item[a] = float(g.attrs.get(a, np.nan))
            item["strategy"] = _text(g.attrs.get("strategy", "manifold"))
            out[name] = item
    return out


def read_frcs(path) -> list:
    """The FRCs a manifold slice wrote to `/frc/<j>/` (not those measured directly), each with
    force_amplitude [N], frequency_hz, response_amplitude, stable and branch (the piece of each point)."""
    from types import SimpleNamespace

    out = []
    with open_results(path) as f:
        for name in sorted(f["frc"], key=_natural) if "frc" in f else ():
            g = f["frc"][name]
            if "strategy" not in g.attrs and "frequency_hz" in g:
                freq = g["frequency_hz"][()]
                out.append(SimpleNamespace(force_amplitude=float(g.attrs.get("force_amplitude", np.nan)),
                                           frequency_hz=freq,
                                           response_amplitude=g["response_amplitude"][()],
                                           stable=g["stable"][()].astype(bool),
                                           branch=g["branch"][()] if "branch" in g else np.zeros(freq.size, int)))
    return out


def read_scurve(group: h5py.Group) -> SCurve:
    kwargs = {}
    for name in SCurve.ATTRS:
        if name in group.attrs:
            v = group.attrs[name]
            kwargs[name] = (_text(v) if name in ("strategy", "status", "message", "bifurcations")
                            else int(v) if name in LINK_ATTRS else float(v))
    kwargs.setdefault("message", "")
    kwargs.setdefault("experiment_time_s", 0.0)
    kwargs.setdefault("wall_time_s", 0.0)
    for name in SCurve.dataset_names():
        kwargs[name] = group[name][()] if name in group else None
    if kwargs.get("reference_amplitude") is None:  # harmonic-balance references have none
        kwargs["reference_amplitude"] = np.full(kwargs["response_amplitude"].shape, np.nan)
    if "history" in group:
        h = group["history"]
        kwargs["history"] = History(*(h[n][()] for n in HISTORY_FIELDS))
    if "samples" in group:
        kwargs["samples"] = _read_samples(group["samples"])
    return SCurve(**kwargs)


def _read_samples(g: h5py.Group) -> Samples:
    return Samples(g["x"][()], g["f"][()], float(g.attrs.get("sample_rate_hz", np.nan)))


@dataclass
class Results:
    """A results file in memory: root attrs and the S-curves by index."""

    config_yaml: str
    scurves: dict[int, SCurve] = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)

    def model_config(self):
        """The simulation config stored in the file, or None (imported or foreign data)."""
        from .config import ConfigError, parse_config, safe_load

        try:
            return parse_config(safe_load(self.config_yaml))
        except (ConfigError, ValueError, TypeError):
            return None


@contextlib.contextmanager
def atomic_file(path: Path, copy_existing: bool = False) -> Iterator[h5py.File]:
    """An h5py.File on ``path.tmp`` that replaces ``path`` when the block ends without error."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    if copy_existing and path.exists():
        shutil.copyfile(path, tmp)
        mode = "r+"
    else:
        mode = "w"
    try:
        with h5py.File(tmp, mode) as f:
            yield f
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_results(path, results: Results) -> None:
    """Write the whole file atomically."""
    with atomic_file(Path(path)) as f:
        f.attrs["cbc_version"] = __version__
        f.attrs["config"] = results.config_yaml
        f.attrs["created"] = results.attrs.get("created") or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        for key, value in results.attrs.items():
            if key != "created":
                f.attrs[key] = value
        grp = f.create_group("scurves")
        for index in sorted(results.scurves):
            write_scurve(grp.create_group(str(index)), results.scurves[index])


JOURNAL_SUFFIX = ".journal"
MERGE_SUFFIX = ".merge.tmp"       # <results>.merge.tmp: the merged file being built (ResultsWriter.finish)
JOURNAL_ATTR = "journal_token"   # root attribute of a results file still being written


def journal_directory(path) -> Path:
    """Where a run keeps the files of its finished S-curves until it merges them."""
    path = Path(path)
    return path.with_name(path.name + JOURNAL_SUFFIX)


@dataclass(frozen=True)
class Journal:
    """The per-S-curve files of one run, ``<results>.journal/<token>-<i>.h5`` (group /scurve).

    Picklable and stateless: a worker process writes its S-curve here itself. A file is written
    as a temporary and renamed into place, so it is complete or absent.
    """

    directory: Path
    token: str

    def file(self, index: int) -> Path:
        return self.directory / f"{self.token}-{index}.h5"

    def link_name(self, name: str) -> str:
        """A journal file's name relative to the results file's folder (what the links hold;
        HDF5 resolves it against that folder wherever the reader runs)."""
        return f"{self.directory.name}/{name}"

    def write(self, index: int, scurve: SCurve) -> None:
        target = self.file(index)
        tmp = target.with_name(target.name + ".tmp")
        self.directory.mkdir(parents=True, exist_ok=True)
        with h5py.File(tmp, "w") as f:
            write_scurve(f.create_group("scurve"), scurve)
        os.replace(tmp, target)


class ResultsWriter:
    """Commits a run's S-curves one by one at the cost of the S-curve, and ends with one
    self-contained file in the results layout.

    While the run lasts, the results file holds the root attributes and, under /scurves, one
    HDF5 external link per finished S-curve into its :class:`Journal` file. A commit writes the
    S-curve's journal file (temporary, renamed) and then rewrites the results file — attributes
    and links, about a hundred bytes per S-curve — as a temporary renamed over it. A kill at any
    moment therefore leaves a results file that any HDF5 reader opens with every committed
    S-curve (the links resolve against the file's own folder). Each linked S-curve is also
    copied into the merge, ``<results>.merge.tmp`` (HDF5 object copy, flat memory), as it comes,
    while the workers simulate; :meth:`finish` adds what is left (root attributes, curves, S-curves
    adopted on resume), renames the merge over the linked file and only then removes the journal.
    A kill before that rename leaves the linked file with its journal, and a temporary that the
    next writer removes.

    ``resume=True`` continues an existing file: its links are kept where their journal files
    open (a missing or unreadable one is dropped, so that S-curve runs again, and said in
    ``notes``), finished journal files of the same run that were never linked are linked, and a
    self-contained file is hard-linked into the journal and its groups linked from there.
    Leftovers of other runs and stale temporaries are removed (also said in ``notes``).
    """

    def __init__(self, path, config_yaml: str, attrs: Optional[dict] = None, resume: bool = False):
        self.path = Path(path)
        self.notes: list[str] = []
        self._links: dict[str, tuple[str, str]] = {}   # top-level path -> (file, object)
        self._merged: Optional[h5py.File] = None       # the merge, filled as S-curves are linked
        self._remove_stale_temporary()
        if resume and self.path.exists():
            self._adopt()
        else:
            created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            self.attrs = {"cbc_version": __version__, "config": config_yaml, "created": created, **(attrs or {})}
            self.journal = Journal(journal_directory(self.path), secrets.token_hex(4))
            self._write_main()
        self._clean_journal()
        from .live import mark_running

        mark_running(self.journal.directory, self.journal.token)   # the live view's test of a run in progress

    # -- committing -------------------------------------------------------------------
    def commit(self, index: int, scurve: SCurve) -> None:
        """Write an S-curve to the journal and link it from the results file."""
        self.journal.write(index, scurve)
        self.link(index)

    def commit_curve(self, curve: Curve, index: int = 0) -> None:
        """Write a directly measured curve (/frc/<index> or /backbone) to the journal and link it;
        called again as the curve grows, each call replaces the last (a killed run keeps its points)."""
        name = "backbone" if curve.kind == "backbone" else f"frc/{index}"
        target = self.journal.directory / f"{self.journal.token}-{name.replace('/', '-')}.h5"
        self.journal.directory.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + ".tmp")
        with h5py.File(tmp, "w") as f:
            g = f.create_group("curve")
            write_curve(g, curve)
            if curve.folds is not None:       # /frc/<j>/folds: where the measured FRC turns
                folds = g.create_group("folds")
                for key, value in curve.folds.items():
                    _dataset(folds, key, np.asarray(value, dtype=float))
        os.replace(tmp, target)
        self._link(name, (self.journal.link_name(target.name), "/curve"))

    def commit_group(self, name: str, attrs: dict, datasets: dict) -> None:
        """Write a group (``folds/<j>``: attributes and datasets) to the journal and link it;
        called again as it grows, each call replaces the last (a killed run keeps its points)."""
        target = self.journal.directory / f"{self.journal.token}-{name.replace('/', '-')}.h5"
        self.journal.directory.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(target.name + ".tmp")
        with h5py.File(tmp, "w") as f:
            g = f.create_group("group")
            for key, value in attrs.items():
                g.attrs[key] = value
            for key, value in datasets.items():
                if isinstance(value, Samples):   # <name>/samples/: each point's last steady period
                    write_samples(g, value)
                elif isinstance(value, dict):     # a subgroup of datasets (folds/<j>/critical_points)
                    sub = g.create_group(key)
                    for k, v in value.items():
                        _dataset(sub, k, np.asarray(v))
                else:
                    _dataset(g, key, np.asarray(value))
        os.replace(tmp, target)
        self._link(name, (self.journal.link_name(target.name), "/group"))

    def link(self, index: int) -> None:
        """Link S-curve ``index``, already written to the journal (by a worker), from the results
        file; then copy it into the merge (see :meth:`finish`)."""
        self._link(f"scurves/{index}", (self.journal.link_name(self.journal.file(index).name), "/scurve"))
        if self._merged is None:
            self._merged = h5py.File(self.merge_path, "w")
            self._merged.create_group("scurves")
        grp = self._merged["scurves"]
        if str(index) in grp:
            del grp[str(index)]
        with h5py.File(self.journal.file(index), "r") as src:
            src.copy(src["scurve"], grp, name=str(index))

    @property
    def merge_path(self) -> Path:
        """The merge's temporary, renamed over the results file by :meth:`finish`."""
        return self.path.with_name(self.path.name + MERGE_SUFFIX)

    def _link(self, name: str, target: tuple) -> None:
        """A copy of the (small) results file with one link more, renamed over it."""
        self._links[name] = target
        tmp = self.path.with_name(self.path.name + ".tmp")
        shutil.copyfile(self.path, tmp)
        with h5py.File(tmp, "r+") as f:
            if name in f:
                del f[name]
            f[name] = h5py.ExternalLink(*target)
        os.replace(tmp, self.path)

    def committed(self) -> list[int]:
        return sorted(int(k.split("/")[1]) for k in self._links if k.startswith("scurves/"))

    def _write_main(self) -> None:
        """The results file from scratch: attributes and every link."""
        tmp = self.path.with_name(self.path.name + ".tmp")
        with h5py.File(tmp, "w") as f:
            for key, value in self.attrs.items():
                f.attrs[key] = value
            f.attrs[JOURNAL_ATTR] = self.journal.token
            f.create_group("scurves")
            for name in sorted(self._links, key=_natural):
                f[name] = h5py.ExternalLink(*self._links[name])
        os.replace(tmp, self.path)

    def finish(self) -> None:
        """Merge into one self-contained file, then remove the journal. The S-curves linked by
        this writer are in the merge already (copied as they came, while the workers ran): what
        is left is the root attributes, the other groups, and S-curves adopted from an earlier run."""
        tmp = self.merge_path
        dst = self._merged if self._merged is not None else h5py.File(tmp, "w")
        self._merged = None
        try:
            with h5py.File(self.path, "r") as src:
                for key, value in src.attrs.items():
                    if key != JOURNAL_ATTR:
                        dst.attrs[key] = value
                for name in src:
                    if name == "scurves":
                        continue
                    item = src.get(name, getlink=True)
                    if isinstance(item, h5py.HardLink) and isinstance(src[name], h5py.Group):
                        grp = dst.create_group(name)  # e.g. /frc holding links: copy each member
                        for attr, value in src[name].attrs.items():
                            grp.attrs[attr] = value
                        for member in src[name]:
                            src.copy(src[name][member], grp, name=member)
                    else:
                        src.copy(src[name], dst, name=name)
                grp = dst.require_group("scurves")
                for name in sorted(src["scurves"], key=_natural):
                    if name not in grp:
                        src.copy(src["scurves"][name], grp, name=name)
            dst.close()
            os.replace(tmp, self.path)
        finally:
            dst.close()
            if tmp.exists():
                tmp.unlink()
        shutil.rmtree(self.journal.directory, ignore_errors=True)

    # -- resuming and cleaning -----------------------------------------------------------
    def _remove_stale_temporary(self) -> None:
        for tmp in (self.path.with_name(self.path.name + ".tmp"), self.merge_path):
            if tmp.exists():
                tmp.unlink()
                self.notes.append(f"removed {tmp.name}, a temporary left by an interrupted write")

    def _adopt(self) -> None:
        directory = journal_directory(self.path)
        hard = []
        with open_results(self.path) as f:
            self.attrs = {k: v for k, v in f.attrs.items() if k != JOURNAL_ATTR}
            token = _text(f.attrs[JOURNAL_ATTR]) if JOURNAL_ATTR in f.attrs else secrets.token_hex(4)
            self.journal = Journal(directory, token)
            for top in f:
                names = ([f"scurves/{n}" for n in f["scurves"]] if top == "scurves" and isinstance(
                    f.get(top, getlink=True), h5py.HardLink) else [top])
                for name in names:
                    link = f.get(name, getlink=True)
                    if isinstance(link, h5py.ExternalLink):
                        if _opens(self.path.parent / link.filename, link.path):
                            self._links[name] = (link.filename, link.path)
                        else:
                            self.notes.append(f"/{name}: its journal file {link.filename} is missing or unreadable; "
                                              "it runs again")
                    else:
                        hard.append(name)
        if hard:  # a self-contained file: keep its data where it is, linked from the journal
            base = directory / f"{self.journal.token}-base.h5"
            directory.mkdir(parents=True, exist_ok=True)
            if base.exists():
                base.unlink()
            try:
                os.link(self.path, base)
            except OSError:  # no hard links on this filesystem: one copy
                shutil.copyfile(self.path, base)
            for name in hard:
                self._links[name] = (self.journal.link_name(base.name), "/" + name)
        for path in sorted(directory.glob(f"{self.journal.token}-*.h5")):
            index = path.stem.split("-", 1)[1]
            name = f"scurves/{index}"
            if index.isdigit() and name not in self._links and _opens(path, "/scurve"):
                self._links[name] = (self.journal.link_name(path.name), "/scurve")
                self.notes.append(f"S-curve {index}: finished before the interruption but not yet linked; kept")
        self._write_main()

    def _clean_journal(self) -> None:
        """Remove what no link of this run points to: temporaries, other runs' files."""
        directory = self.journal.directory
        if not directory.is_dir():
            return
        from .live import LIVE_SUFFIX, RUN_SUFFIX

        used = {Path(target).name for target, _ in self._links.values()}
        token = self.journal.token
        stale = [p for p in directory.iterdir() if p.name not in used]
        for p in stale:
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink()
        # this run's own live files (the view's) go without a note; anything else is a leftover
        stale = [p for p in stale if p.name != token + RUN_SUFFIX and not p.name.endswith(LIVE_SUFFIX)]
        if stale and any(not p.name.startswith(token + "-") or p.name.endswith(".tmp") for p in stale):
            self.notes.append(f"removed {len(stale)} stale file(s) from {directory.name}/ (an earlier interrupted run)")


def _natural(name: str):
    """Sort key: /scurves/<i> by number, everything else by name."""
    last = name.rsplit("/", 1)[-1]
    return (0, int(last), name) if last.isdigit() else (1, 0, name)


def _opens(path: Path, obj: str) -> bool:
    """True when ``path`` is an HDF5 file holding ``obj`` (a journal file's check)."""
    try:
        with h5py.File(path, "r") as f:
            return obj in f
    except OSError:
        return False


def open_results(path) -> h5py.File:
    """Open a results file for reading, or raise ResultsError with one clear line."""
    path = Path(path)
    if not path.exists():
        raise ResultsError(f"{path}: results file not found")
    if path.is_dir():
        raise ResultsError(f"{path}: is a directory, not a results file")
    try:
        return h5py.File(path, "r")
    except OSError:
        raise ResultsError(f"{path}: not a readable HDF5 file (corrupt or another format)") from None


def scurve_groups(f: h5py.File, path) -> Iterator[tuple[int, h5py.Group]]:
    """(index, group) of each /scurves/<i>, in index order; a link into a journal file that is
    gone (a partial run's file moved without its journal) is one clear line."""
    grp = f["scurves"]
    for name in sorted(grp, key=_natural):
        if not name.isdigit():
            raise ResultsError(f"{path}: /scurves/{name}: group names must be 0, 1, 2, ...")
        link = grp.get(name, getlink=True)
        try:
            group = grp[name]
        except KeyError:
            target = link.filename if isinstance(link, h5py.ExternalLink) else "?"
            raise ResultsError(f"{path}: /scurves/{name} links to {target}, which is missing: a run in progress "
                               f"or killed keeps its S-curves in {journal_directory(path).name}/ beside the file "
                               "until it ends (cbc run --resume completes it)") from None
        yield int(name), group


def read_results(path, require_scurves: bool = True) -> Results:
    """Read a results file (the S-curves and root attrs)."""
    with open_results(path) as f:
        if "config" not in f.attrs or "scurves" not in f:
            if require_scurves:
                raise ResultsError(f"{path}: not a cbc_cli results file (no /scurves group or config attribute)")
            if "config" not in f.attrs:
                raise ResultsError(f"{path}: not a cbc_cli results file (no config attribute)")
        scurves = {}
        if "scurves" in f:
            for index, group in scurve_groups(f, path):
                try:
                    scurves[index] = read_scurve(group)
                except (KeyError, TypeError, ValueError) as exc:
                    raise ResultsError(f"{path}: /scurves/{index}: incomplete S-curve ({exc})") from None
        if require_scurves and not scurves:
            raise ResultsError(f"{path}: the results file holds no S-curves")
        attrs = {k: (_text(v) if isinstance(v, (bytes, str)) else v) for k, v in f.attrs.items()
                 if k != JOURNAL_ATTR}
        return Results(_text(f.attrs.get("config", "")), scurves, attrs)


def read_attrs(path) -> dict:
    """The root attributes of a results file (text as str)."""
    with open_results(path) as f:
        return {k: (_text(v) if isinstance(v, (bytes, str)) else v) for k, v in f.attrs.items()}


def read_summaries(path) -> tuple[str, dict[int, Summary]]:
    """The stored config (YAML) and one :class:`Summary` per S-curve, reading only the attributes
    and the four small datasets a summary needs (what ``cbc run --resume`` keeps in memory)."""
    from types import SimpleNamespace

    out = {}
    with open_results(path) as f:
        config = _text(f.attrs.get("config", ""))
        if "scurves" not in f:
            return config, out
        for index, g in scurve_groups(f, path):
            a = g.attrs
            view = SimpleNamespace(
                frequency_hz=float(a.get("frequency_hz", np.nan)), strategy=_text(a.get("strategy", "")),
                status=_text(a.get("status", "")), message=_text(a.get("message", "")),
                experiment_time_s=float(a.get("experiment_time_s", 0.0)), wall_time_s=float(a.get("wall_time_s", 0.0)),
                points=int(g["response_amplitude"].shape[0]) if "response_amplitude" in g else 0,
                **{name: (g[name][()] if name in g else None)
                   for name in ("invasiveness", "converged", "steady_state_indicator", "saturated",
                                "stable_from_data")},
                bifurcations=_text(a["bifurcations"]) if "bifurcations" in a else None)
            out[index] = summarise(view)
    return config, out


def check_writable(path) -> None:
    """Raise ResultsError unless ``path`` can be created (checked before any simulation)."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    probe_dir = parent
    while not probe_dir.exists():
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir() or not os.access(probe_dir, os.W_OK | os.X_OK):
        raise ResultsError(f"{path}: output directory {parent} is not writable")
    if path.exists() and path.is_dir():
        raise ResultsError(f"{path}: is a directory")


def replace_groups(path, groups: dict[str, dict], whole: bool = True) -> None:
    """Atomically (re)write top-level groups of an existing results file.

    ``groups`` maps a group path (e.g. ``frc/0``, ``manifold``) to a dict with optional
    ``attrs`` (dict) and ``datasets`` (name -> array); a top-level name in ``groups`` that
    already exists is replaced whole (``whole=False``: only the groups named).
    """
    path = Path(path)
    with atomic_file(path, copy_existing=True) as f:
        for top in ({name.split("/")[0] for name in groups} if whole else groups):
            if top in f:
                del f[top]
        for name, spec in groups.items():
            g = f.require_group(name)
            for key, value in spec.get("attrs", {}).items():
                g.attrs[key] = value
            for key, value in spec.get("datasets", {}).items():
                g.create_dataset(key, data=np.asarray(value))


def write_frc(path, curves, first: int = 0) -> None:
    """Write `/frc/<j>/` (j from ``first``) from (force_amplitude [N], curve) pairs; a curve has
    frequency_hz, response_amplitude, stable and optionally amplitude_std and response/force harmonics."""
    groups = {}
    for j, (level, curve) in enumerate(curves, start=first):
        data = {
            "frequency_hz": np.asarray(curve.frequency_hz, dtype=float),
            "response_amplitude": np.asarray(curve.response_amplitude, dtype=float),
            "stable": np.asarray(curve.stable, dtype=bool),
        }
        for extra in ("amplitude_std", "response_harmonics", "force_harmonics", "branch"):
            value = getattr(curve, extra, None)
            if value is not None:
                data[extra] = np.asarray(value)
        attrs = {"force_amplitude": float(level)}
        for extra in BRANCH_ATTRS:
            value = getattr(curve, extra, None)
            if value is not None:
                attrs[extra] = value
        if getattr(curve, "harmonic", 1) != 1 or getattr(curve, "subharmonic", 1) != 1:
            # a superharmonic resonance's tracked harmonic, or a subharmonic branch's base component
            attrs.update(harmonic=int(curve.harmonic), subharmonic=int(getattr(curve, "subharmonic", 1)))
            data.update({name: np.asarray(getattr(curve, name), dtype=float) for name in HARMONIC_DATASETS})
        groups[f"frc/{j}"] = {"attrs": attrs, "datasets": data}
    replace_groups(path, groups, whole=first == 0)


def read_group(path, name: str) -> Optional[dict]:
    """A group's attrs and datasets as plain dicts, or None when absent (e.g. ``sweeps/up``)."""
    with open_results(path) as f:
        if name not in f:
            return None
        g = f[name]
        out = {"attrs": dict(g.attrs), "datasets": {}, "groups": [k for k in g if isinstance(g[k], h5py.Group)]}
        for key, value in g.items():
            if isinstance(value, h5py.Dataset):
                out["datasets"][key] = value[()]
        return out
