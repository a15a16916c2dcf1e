"""The HDF5 results layout of DESIGN.md, read and written.

Every write goes to ``<file>.tmp`` and is renamed over the target (``os.replace`` is atomic
on POSIX), so a run killed at any moment leaves either the previous complete file or the new
one, never a half-written one; finished S-curves are committed one by one as they finish.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import shutil
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Iterator, Optional

import h5py
import numpy as np

from . import __version__
from .errors import InputError
from .results import History, SCurve

HISTORY_FIELDS = tuple(f.name for f in fields(History))  # /scurves/<i>/history/ datasets


class ResultsError(InputError):
    """A results file that is missing, unreadable or not in the cbc_cli layout (one line)."""


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def write_scurve(group: h5py.Group, scurve: SCurve) -> None:
    """Fill /scurves/<i>/ from an :class:`SCurve` (fields one to one)."""
    for name in SCurve.ATTRS:
        group.attrs[name] = getattr(scurve, name)
    for name in SCurve.dataset_names():
        value = getattr(scurve, name)
        if value is not None:
            group.create_dataset(name, data=np.asarray(value))
    if scurve.history is not None:
        hist = group.create_group("history")
        for name in HISTORY_FIELDS:
            hist.create_dataset(name, data=np.asarray(getattr(scurve.history, name), dtype=float))


def read_scurve(group: h5py.Group) -> SCurve:
    kwargs = {}
    for name in SCurve.ATTRS:
        if name in group.attrs:
            v = group.attrs[name]
            kwargs[name] = _text(v) if name in ("strategy", "status", "message") else float(v)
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
    return SCurve(**kwargs)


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


class ResultsWriter:
    """Commits S-curves to a results file one at a time, each commit a complete file.

    Nothing is held in memory: a commit copies the file, adds (or replaces) one group in the
    copy and renames it over the original, so memory stays flat however long the campaign.
    """

    def __init__(self, path, config_yaml: str, attrs: Optional[dict] = None, keep_existing: bool = False):
        self.path = Path(path)
        if not (keep_existing and self.path.exists()):
            created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            write_results(self.path, Results(config_yaml, {}, {"created": created, **(attrs or {})}))

    def commit(self, index: int, scurve: SCurve) -> None:
        with atomic_file(self.path, copy_existing=True) as f:
            grp = f.require_group("scurves")
            if str(index) in grp:
                del grp[str(index)]
            write_scurve(grp.create_group(str(index)), scurve)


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


def read_results(path, require_scurves: bool = True) -> Results:
    """Read a results file (the S-curves and root attrs)."""
    with open_results(path) as f:
        if "config" not in f.attrs or "scurves" not in f:
            if require_scurves:
                raise ResultsError(f"{path}: not a cbc_cli results file (no /scurves group or config attribute)")
        scurves = {}
        if "scurves" in f:
            for name, group in f["scurves"].items():
                if not name.isdigit():
                    raise ResultsError(f"{path}: /scurves/{name}: group names must be 0, 1, 2, ...")
                try:
                    scurves[int(name)] = read_scurve(group)
                except (KeyError, TypeError, ValueError) as exc:
                    raise ResultsError(f"{path}: /scurves/{name}: incomplete S-curve ({exc})") from None
        if require_scurves and not scurves:
            raise ResultsError(f"{path}: the results file holds no S-curves")
        attrs = {k: (_text(v) if isinstance(v, (bytes, str)) else v) for k, v in f.attrs.items()}
        return Results(_text(f.attrs.get("config", "")), scurves, attrs)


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


def replace_groups(path, groups: dict[str, dict]) -> None:
    """Atomically (re)write top-level groups of an existing results file.

    ``groups`` maps a group path (e.g. ``frc/0``, ``manifold``) to a dict with optional
    ``attrs`` (dict) and ``datasets`` (name -> array); a top-level name in ``groups`` that
    already exists is replaced whole.
    """
    path = Path(path)
    with atomic_file(path, copy_existing=True) as f:
        for top in {name.split("/")[0] for name in groups}:
            if top in f:
                del f[top]
        for name, spec in groups.items():
            g = f.require_group(name)
            for key, value in spec.get("attrs", {}).items():
                g.attrs[key] = value
            for key, value in spec.get("datasets", {}).items():
                g.create_dataset(key, data=np.asarray(value))


def write_frc(path, curves) -> None:
    """Write /frc/<j>/ from (force_amplitude [N], curve) pairs; a curve has frequency_hz,
    response_amplitude, stable and optionally amplitude_std and response/force harmonics."""
    groups = {}
    for j, (level, curve) in enumerate(curves):
        data = {
            "frequency_hz": np.asarray(curve.frequency_hz, dtype=float),
            "response_amplitude": np.asarray(curve.response_amplitude, dtype=float),
            "stable": np.asarray(curve.stable, dtype=bool),
        }
        for extra in ("amplitude_std", "response_harmonics", "force_harmonics"):
            value = getattr(curve, extra, None)
            if value is not None:
                data[extra] = np.asarray(value)
        groups[f"frc/{j}"] = {"attrs": {"force_amplitude": float(level)}, "datasets": data}
    replace_groups(path, groups)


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
