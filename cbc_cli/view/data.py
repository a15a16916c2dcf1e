"""What the live view shows of one results file, read-only, as JSON-ready dicts.

The file is read as the run leaves it at every moment (:mod:`cbc_cli.store`): the results file
is replaced whole by a rename, its finished S-curves and curves are external links into journal
files (each written whole, then renamed), and the running S-curves' points are in the journal's
live files (:mod:`cbc_cli.live`). A read that meets the file between two of those steps (the
merge at a run's end removing the journal) keeps the last whole reading and says so
(``state: "busy"``); nothing here ever opens a file for writing.
"""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path
from typing import Optional

import h5py
import numpy as np

from ..live import LIVE_SUFFIX, run_alive, run_file
from ..store import JOURNAL_ATTR, ResultsError, _natural, _text, journal_directory, open_results


def _num(v) -> Optional[float]:
    """A JSON number (None for NaN and inf: JSON has neither)."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _latest_of_curve(g, freq) -> Optional[dict]:
    """A curve group's point measured last (the largest ``time``; else its last row): its stored
    last period, or None where the curve stores none."""
    if "samples" not in g or not freq.size:
        return None
    s = g["samples"]
    n = int(s["x"].shape[0])
    if not n:
        return None
    j = n - 1
    if "time" in g and g["time"].shape[0] == n:
        j = int(np.argmax(g["time"][()]))
    x, fr = s["x"][j], s["f"][j]
    keep = np.isfinite(x)
    if not keep.any():
        return None
    return {"frequency_hz": _num(freq[j]), "point": j, "x": _list(x[keep]), "f": _list(fr[keep]),
            "sample_rate_hz": _num(s.attrs.get("sample_rate_hz"))}


def _list(a) -> list:
    """A float array as a JSON list (NaN as None)."""
    a = np.asarray(a, dtype=float).ravel()
    return [v if math.isfinite(v) else None for v in a.tolist()]


def _open(path: Path) -> h5py.File:
    """Read-only, without HDF5's file lock (the writer replaces the file by renames and must never
    wait on a viewer)."""
    try:
        return h5py.File(path, "r", locking=False)
    except TypeError:   # pragma: no cover - h5py < 3.5
        return open_results(path)


class FileView:
    """The view of one results file (thread-safe: the server's threads share one)."""

    def __init__(self, path, model: bool = False):
        self.path = Path(path)
        self.journal = journal_directory(self.path)
        self.model_wanted = model
        self._lock = threading.Lock()
        self._signature = None
        self._state: dict = {}
        self._scurves: dict[int, dict] = {}     # committed S-curves' arrays, by index (with their key)
        self._curves: dict = {}
        self._model: Optional[dict] = None
        self._model_thread: Optional[threading.Thread] = None
        self._scurve_rows: dict[int, dict] = {}   # the latest reading's S-curves (committed)
        self._curve_latest: dict[str, dict] = {}  # each curve's point measured last: its last period
        self._live: dict[int, dict] = {}          # ... and its running ones (live files)
        self._plan: Optional[tuple] = None        # (config text, its S-curve frequencies): _planned
        with open_results(self.path) as f:       # missing, a directory, not HDF5: one line now
            if "config" not in f.attrs and not any(k in f for k in ("scurves", "frc", "folds", "backbone")):
                raise ResultsError(f"{self.path}: not a cbc_cli results file (no config attribute, no /scurves)")

    # -- change detection ----------------------------------------------------------------
    def _signature_now(self):
        try:
            st = self.path.stat()
            main = (st.st_ino, st.st_mtime_ns, st.st_size)
        except OSError:
            main = None
        live = ()
        if self.journal.is_dir():
            try:
                live = tuple(sorted((p.name, p.stat().st_mtime_ns) for p in self.journal.iterdir()
                                    if not p.name.endswith(".tmp")))
            except OSError:   # a file renamed or removed while listed: the next call sees it
                live = ("changing",)
        return main, live

    def refresh(self) -> dict:
        """The summary (``GET /api/summary``), re-read when the file or its journal changed."""
        with self._lock:
            sig = self._signature_now()
            if sig == self._signature and self._state:
                return self._state
            try:
                state = self._read()
            except ResultsError as exc:
                if not self._state:
                    raise
                self._state = {**self._state, "state": "busy", "note": str(exc)}
                return self._state
            except (OSError, KeyError, ValueError, RuntimeError) as exc:
                # between two steps of the writer (the merge removing the journal, a link being
                # replaced): the last whole reading, marked busy; the next poll reads it again
                if not self._state:
                    self._state = {"file": self.path.name, "running": True, "state": "busy", "scurves": [],
                                   "curves": [], "version": 0}
                self._state = {**self._state, "state": "busy", "note": f"{type(exc).__name__}: {exc}"}
                return self._state
            state["version"] = self._state.get("version", 0) + 1
            self._state = state
            self._signature = sig
            return state

    # -- reading ---------------------------------------------------------------------------
    def _read(self) -> dict:
        self._inode = self.path.stat().st_ino
        with _open(self.path) as f:
            attrs = f.attrs
            token = _text(attrs[JOURNAL_ATTR]) if JOURNAL_ATTR in attrs else None
            config_text = _text(attrs.get("config", ""))
            rig = _text(attrs.get("rig", "simulated"))
            scurves = self._read_scurves(f)
            curves = self._read_curves(f, running=token is not None)
        live = self._read_live(token) if token else {}
        if token is None:
            run, running = "finished", False
        elif not run_file(self.journal, token).exists():
            run, running = "unfinished", False    # a killed run's file moved without its journal
        else:
            alive = run_alive(self.journal, token)
            running = alive is not False
            run = "running" if alive else ("interrupted" if alive is False else "in progress (another host)")
        rows = []
        for index in sorted(set(scurves) | set(live)):
            if index in scurves:
                s = scurves[index]
                rows.append({k: s[k] for k in ("index", "frequency_hz", "status", "points", "experiment_time_s",
                                               "wall_time_s", "message", "lost_packets", "recaptured_periods")})
            else:
                lv = live[index]
                rows.append({"index": index, "frequency_hz": _num(lv.get("frequency_hz")),
                             "status": "running" if running else "interrupted", "points": int(lv.get("points", 0)),
                             "experiment_time_s": _num(lv.get("experiment_time_s")), "wall_time_s": None,
                             "message": "" if running else "the run stopped before this S-curve finished",
                             "lost_packets": lv.get("lost_packets"), "recaptured_periods": lv.get("recaptured_periods"),
                             "live": True})
        pending = self._pending(config_text, rows) if running else []
        self._live = live
        link = self._link(rig, rows, curves)
        return {"file": self.path.name, "running": bool(running), "state": run, "rig": rig,
                "scurves": rows + pending,
                "curves": [{"name": name, "points": c["points"], "status": c.get("status"),
                            "frequency_hz": c.get("frequency_span"), "experiment_time_s": c.get("experiment_time_s"),
                            "message": c.get("message", "")} for name, c in curves.items() if c["type"] != "manifold"],
                "link": link, "model": self.model_wanted}

    def _read_scurves(self, f) -> dict:
        out = {}
        if "scurves" not in f:
            return out
        grp = f["scurves"]
        for name in sorted(grp, key=_natural):
            if not name.isdigit():
                continue
            try:
                g = grp[name]
            except KeyError:
                # a link whose journal file is gone: the run's merge replaced the file and removed
                # its journal meanwhile (read again: busy), or a killed run's file was moved
                # without its journal (left out)
                if self.path.stat().st_ino != self._inode:
                    raise OSError("the file was replaced while it was read") from None
                continue
            a = g.attrs
            n = int(g["response_amplitude"].shape[0]) if "response_amplitude" in g else 0
            index = int(name)
            row = {"index": index, "frequency_hz": _num(a.get("frequency_hz")), "status": _text(a.get("status", "")),
                   "points": n, "experiment_time_s": _num(a.get("experiment_time_s")),
                   "wall_time_s": _num(a.get("wall_time_s")), "message": _text(a.get("message", "")),
                   "lost_packets": int(a["lost_packets"]) if "lost_packets" in a else None,
                   "recaptured_periods": int(a["recaptured_periods"]) if "recaptured_periods" in a else None}
            key = (row["status"], n, row["experiment_time_s"], row["wall_time_s"])
            cached = self._scurves.get(index)
            if cached is None or cached["key"] != key:
                data = {"response_amplitude": _list(g["response_amplitude"][()]) if n else [],
                        "force_amplitude": _list(g["force_amplitude"][()]) if n else [],
                        "time": _list(g["time"][()]) if n and "time" in g else [],
                        "stable": (g["stable_from_data"][()].astype(int).tolist() if "stable_from_data" in g else None),
                        "latest": None}
                if "samples" in g and n:
                    s = g["samples"]
                    rate = _num(s.attrs.get("sample_rate_hz"))
                    x, fr = s["x"][n - 1], s["f"][n - 1]
                    keep = np.isfinite(x)
                    if keep.any():
                        data["latest"] = {"x": _list(x[keep]), "f": _list(fr[keep]), "sample_rate_hz": rate}
                self._scurves[index] = cached = {"key": key, "data": data}
            out[index] = {**row, **cached["data"]}
        self._scurve_rows = out
        return out

    def _read_curves(self, f, running: bool = False) -> dict:
        """frc/<j>, backbone, folds/<j>, manifold/fold_curve, and the manifold's grid: each with its
        points and arrays (small: read whole), and each one's point measured last. ``running`` (the
        file has a journal): a listed group that does not resolve is a link being replaced, and the
        reading is retried (KeyError) rather than shown without it."""
        out, lasts = {}, {}
        groups = []
        for top in ("frc", "folds"):
            if top in f:
                groups += [(f"{top}/{n}", top) for n in sorted(f[top], key=_natural)]
        if "backbone" in f:
            groups.append(("backbone", "backbone"))
        if "manifold" in f and "fold_curve" in f["manifold"]:
            groups.append(("manifold/fold_curve", "folds"))
        for name, kind in groups:
            try:
                g = f[name]
            except KeyError:
                if running:
                    raise
                continue
            if not isinstance(g, h5py.Group) or "frequency_hz" not in g:
                if running and isinstance(g, h5py.Group):
                    raise KeyError(f"{name}: being written")
                continue
            a = g.attrs
            freq = g["frequency_hz"][()]
            # "type" the curve's (frc, backbone, folds); a fold curve's own "kind" is its points' (+1, -1)
            c = {"type": kind, "points": int(freq.shape[0]), "frequency_hz": _list(freq),
                 "response_amplitude": _list(g["response_amplitude"][()]) if "response_amplitude" in g else [],
                 "status": _text(a["status"]) if "status" in a else "complete",
                 # cbc manifold's FRC slices and fold curve carry no strategy: the manifold's
                 "strategy": _text(a["strategy"]) if "strategy" in a else (
                     "manifold" if name.startswith("manifold") or kind == "frc" else ""),
                 "message": _text(a.get("message", "")),
                 "experiment_time_s": _num(a.get("experiment_time_s")),
                 "frequency_span": [_num(freq.min()), _num(freq.max())] if freq.size else None}
            for ds in ("force_amplitude", "force_amplitude_measured", "stable", "kind", "force_std",
                       "phase_lag_deg", "branch", "harmonic_amplitude", "harmonic_phase_lag_deg"):
                if ds in g and isinstance(g[ds], h5py.Dataset):
                    c[ds] = _list(g[ds][()])
            if "branch_closed" in a:
                c["branch_closed"] = [bool(v) for v in np.atleast_1d(a["branch_closed"])]
                c["isolas"] = int(a.get("isolas", 0))
            if "harmonic" in a:   # a lock on harmonic k > 1 (its amplitude is the curve's), or a subharmonic
                c["harmonic"] = int(a["harmonic"])
                c["subharmonic"] = int(a.get("subharmonic", 1))
            for at in ("force_amplitude", "cusp_frequency_hz", "cusp_force", "lost_packets", "recaptured_periods"):
                if at in a:
                    c["set_force" if at == "force_amplitude" else at] = _num(a[at])
            latest = _latest_of_curve(g, freq)
            if latest is not None:
                lasts[name] = latest
            out[name] = c
        if "manifold" in f and "force_amplitude" in f["manifold"] and isinstance(f["manifold"]["force_amplitude"],
                                                                                h5py.Dataset):
            m = f["manifold"]
            grid = np.atleast_2d(m["force_amplitude"][()])
            out["manifold"] = {"type": "manifold", "points": int(m.attrs.get("points", 0)), "status": "complete",
                               "frequency_hz": _list(m["frequency_hz"][()]),
                               "response_amplitude": _list(m["response_amplitude"][()]),
                               "force_grid": [_list(row) for row in grid], "frequency_span": None, "message": ""}
        self._curves = out
        self._curve_latest = lasts
        return out

    def _read_live(self, token: str) -> dict:
        out = {}
        if not self.journal.is_dir():
            return out
        for p in self.journal.glob(f"{token}-*{LIVE_SUFFIX}"):
            try:
                data = json.loads(p.read_text())
            except (OSError, ValueError):   # replaced or removed meanwhile
                continue
            out[int(data["index"])] = data
        return out

    def _pending(self, config_text: str, rows: list) -> list:
        """The config's S-curves not started yet (status "pending"), from the stored config."""
        seen = {r["index"] for r in rows}
        return [{"index": i, "frequency_hz": float(fr), "status": "pending", "points": 0, "experiment_time_s": None,
                 "wall_time_s": None, "message": "", "lost_packets": None, "recaptured_periods": None}
                for i, fr in enumerate(self._planned(config_text)) if i not in seen]

    def _planned(self, config_text: str) -> list:
        """The stored config's S-curve frequencies (none for a curve's strategy or a config that does
        not parse), parsed once per config text: a running file is read again every few tenths of
        a second, its config never changes."""
        cached = self._plan
        if cached is not None and cached[0] == config_text:
            return cached[1]
        from ..config import ConfigError, parse_config, safe_load

        try:
            cfg = parse_config(safe_load(config_text))
            freqs = list(cfg.experiment.frequency_list) if cfg.strategy.type in (
                "stepped", "swept", "offline", "uncorrected") else []
        except (ConfigError, ValueError, TypeError):
            freqs = []
        self._plan = (config_text, freqs)
        return freqs

    @staticmethod
    def _link(rig: str, rows: list, curves: dict) -> Optional[dict]:
        """A target run's link health: lost datagrams, recaptured periods, the S-curves and curves
        that ended on a safety trip or a lost link (None for a simulated run)."""
        if rig == "simulated":
            return None
        items = [r for r in rows if r.get("lost_packets") is not None] + \
                [c for c in curves.values() if c.get("lost_packets") is not None]
        trips = [r for r in rows if r["status"] == "diverged" and r.get("message")]
        lost = [r for r in rows if "link lost" in (r.get("message") or "")]
        return {"lost_packets": int(sum(r.get("lost_packets") or 0 for r in items)),
                "recaptured_periods": int(sum(r.get("recaptured_periods") or 0 for r in items)),
                "safety": [f"S-curve {r['index']}: {r['message']}" for r in trips],
                "links_lost": len(lost)}

    # -- the page's data -----------------------------------------------------------------
    def scurve(self, index: int) -> Optional[dict]:
        """One S-curve's points (committed, or running from its live file)."""
        self.refresh()
        with self._lock:
            rows = self._scurve_rows
            if index in rows:
                r = rows[index]
                return {k: r[k] for k in ("index", "frequency_hz", "status", "points", "response_amplitude",
                                          "force_amplitude", "time", "stable", "latest")}
            lv = self._live.get(index)
            if lv is None:
                return None
            return {"index": index, "frequency_hz": _num(lv.get("frequency_hz")), "status": "running",
                    "points": lv.get("points", 0), "response_amplitude": lv.get("response_amplitude", []),
                    "force_amplitude": lv.get("force_amplitude", []), "time": lv.get("time", []), "stable": None,
                    "latest": lv.get("latest")}

    def curves(self) -> dict:
        self.refresh()
        with self._lock:
            return dict(self._curves)

    def latest(self) -> Optional[dict]:
        """The latest point's period: from the running S-curve published last, else the last point
        of the S-curve measured last."""
        self.refresh()
        with self._lock:
            live = [v for v in self._live.values() if v.get("latest")]
            rows = self._scurve_rows
            live = [v for v in live if int(v["index"]) not in rows]
            if live:
                v = max(live, key=lambda d: d.get("published", 0.0))
                return {"index": int(v["index"]), "frequency_hz": v.get("frequency_hz"), "point": v.get("points", 0) - 1,
                        **v["latest"]}
            done = [r for r in rows.values() if r.get("latest")]
            if not done:
                # a curve run's (pll, backbone, arclength, folds): the last curve's point measured last
                if self._curve_latest:
                    name = list(self._curve_latest)[-1]
                    return {"curve": name, **self._curve_latest[name]}
                return None
            r = max(done, key=lambda d: d["index"])
            return {"index": r["index"], "frequency_hz": r["frequency_hz"], "point": r["points"] - 1, **r["latest"]}

    def model(self) -> Optional[dict]:
        """The model's S-curves at the file's frequencies (harmonic balance of the stored config),
        computed once in the background when first asked for (the page's model box; ``--model``
        ticks it from the start); None until ready."""
        with self._lock:
            if self._model is not None:
                return self._model
            if self._model_thread is None:
                self._model_thread = threading.Thread(target=self._compute_model, daemon=True)
                self._model_thread.start()
        return None

    def _compute_model(self) -> None:
        from ..config import ConfigError, parse_config, safe_load
        from ..reference.api import reference_scurve

        out = {"scurves": {}, "message": ""}
        try:
            with _open(self.path) as f:
                cfg = parse_config(safe_load(_text(f.attrs.get("config", ""))))
            lo, hi = cfg.amplitude_range
            amplitudes = np.linspace(lo, hi, 80)
            for i, fr in enumerate(cfg.experiment.frequency_list):
                s = reference_scurve(cfg, fr, amplitudes)
                out["scurves"][str(i)] = {"frequency_hz": float(fr), "response_amplitude": _list(s.response_amplitude),
                                          "force_amplitude": _list(s.force_amplitude)}
        except (ConfigError, ValueError, TypeError, OSError, KeyError) as exc:
            out["message"] = f"no model: {exc}"
        with self._lock:
            self._model = out
