"""The base of the strategies that measure one curve across frequencies (pll, backbone, arclength),
and the bookkeeping of its points. Unlike the S-curve strategies they run as one task."""

from __future__ import annotations

import math
import time
from typing import Callable, ClassVar, Optional

import numpy as np

from ..analysis.harmonics import (fundamental_amplitude, harmonic_amplitude, harmonic_phase_lag_deg, phase_lag_deg,
                                  subharmonic_lag_deg)
from ..config import Config
from ..results import Curve, Samples
from ..rig import LinkLost, RigError
from .base import link_counters, stability_seed
from .stability import probe_for, stability_results

ProgressCallback = Callable[[int, int], None]
CHECKPOINT_POINTS = 10   # a running curve is committed to the journal every this many points ...
CHECKPOINT_S = 0.5       # ... or when a point comes this long [s, wall] after the last commit (the live view)
PHASE_UNIT = math.radians(15.0)   # the phase lag's unit in a curve's scaled coordinates [rad]


class CurvePoints:
    """The points of a curve as they are taken: coefficients of x and f, frequency, time, labels."""

    def __init__(self, harmonics: int, sample_rate_hz: float = math.nan):
        self.nb = 2 * harmonics + 1
        self.sample_rate_hz = sample_rate_hz
        self.x: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.frequency: list[float] = []
        self.time: list[float] = []
        self.stable: list[bool] = []
        self.samples: list = []    # per point: its last steady period (x, f) sample by sample, or None
        # arclength from an S-curve: each point's piece and its place along it (points are taken
        # piece by piece, a piece's second direction after its first), and the closed pieces
        self.piece: list[int] = []
        self.rank: list[float] = []
        self.closed: set = set()

    def add(self, x, f, frequency_hz: float, t: float, stable: bool = True, samples=None) -> None:
        self.x.append(np.asarray(x, dtype=float))
        self.f.append(np.asarray(f, dtype=float))
        self.frequency.append(float(frequency_hz))
        self.time.append(float(t))
        self.stable.append(bool(stable))
        self.samples.append(samples)

    def __len__(self) -> int:
        return len(self.frequency)

    def place(self, piece: int, rank: float) -> None:
        """The last point added lies on piece ``piece`` at ``rank`` along it (ranks sort a piece)."""
        self.piece.append(int(piece))
        self.rank.append(float(rank))

    def pieces(self):
        """(order, branch, closed): the points' indices piece by piece, each piece in rank order
        and a closed one ending with its first point again; the piece of each; closed per piece.
        Piece 0 is the main branch (of the open pieces, the one reaching the smallest amplitude),
        the others follow by their lowest frequency."""
        piece, rank = np.array(self.piece[:len(self)], dtype=int), np.array(self.rank[:len(self)])
        amp = np.array([math.hypot(x[1], x[2]) for x in self.x[:len(piece)]])
        freq = np.array(self.frequency[:len(piece)])
        ids = list(dict.fromkeys(piece.tolist()))
        open_ = [k for k in ids if k not in self.closed] or ids
        main = min(open_, key=lambda k: amp[piece == k].min())
        ids = [main] + sorted((k for k in ids if k != main), key=lambda k: freq[piece == k].min())
        order, branch, closed = [], [], []
        for b, k in enumerate(ids):
            idx = np.nonzero(piece == k)[0]
            idx = list(idx[np.argsort(rank[idx], kind="stable")])
            if k in self.closed:
                idx.append(idx[0])
            order += idx
            branch += [b] * len(idx)
            closed.append(k in self.closed)
        return np.array(order, dtype=int), np.array(branch, dtype=np.int16), np.array(closed, dtype=bool)

    def curve(self, kind, strategy, status, experiment_time, wall, set_force=math.nan, message="",
              folds=None, harmonic=1, subharmonic=1) -> Curve:
        x = np.array(self.x).reshape(-1, self.nb)
        f = np.array(self.f).reshape(-1, self.nb)
        freq, t = np.array(self.frequency, dtype=float), np.array(self.time, dtype=float)
        stable, rows = np.array(self.stable, dtype=bool), self.samples
        pieces = {}
        if self.piece and len(self):
            order, branch, closed = self.pieces()
            x, f, freq, t, stable = x[order], f[order], freq[order], t[order], stable[order]
            rows = [rows[k] for k in order]
            amp = fundamental_amplitude(x)
            peak = [int(np.flatnonzero(branch == b)[np.argmax(amp[branch == b])]) for b in range(closed.size)]
            pieces = dict(branch=branch, branch_closed=closed, isolas=int(closed[1:].sum()),
                          branch_peak_amplitude=amp[peak], branch_peak_frequency_hz=freq[peak])
        force, lag = fundamental_amplitude(f), phase_lag_deg(x, f) if len(self) else np.zeros(0)
        if harmonic != 1:   # the tracked harmonic (a superharmonic resonance's)
            pieces.update(harmonic=int(harmonic), harmonic_amplitude=harmonic_amplitude(x, harmonic),
                          harmonic_phase_lag_deg=harmonic_phase_lag_deg(x, f, harmonic))
        if subharmonic != 1:   # a subharmonic orbit: harmonics of the base, the force on harmonic nu
            lag = subharmonic_lag_deg(x, f, subharmonic)[0] if len(self) else np.zeros(0)
            force = harmonic_amplitude(f, subharmonic)
            pieces.update(subharmonic=int(subharmonic), harmonic_amplitude=fundamental_amplitude(x),
                          harmonic_phase_lag_deg=lag)
        return Curve(kind=kind, strategy=strategy, status=status, experiment_time_s=float(experiment_time),
                     wall_time_s=float(wall), frequency_hz=freq,
                     response_amplitude=fundamental_amplitude(x), force_amplitude=force, phase_lag_deg=lag,
                     time=t, response_harmonics=x, force_harmonics=f,
                     stable=stable if kind == "frc" else None,
                     set_force=float(set_force), message=message, folds=folds,
                     samples=Samples.from_rows(rows, self.sample_rate_hz)
                     if any(r is not None for r in rows) else None, **pieces)


class FoldTracker:
    """The folds of an FRC from the turns of its frequency, and the stability labels they flip.

    A single mode's orbits change stability at the folds of its FRC, where the frequency turns
    back. A turn counts once the frequency has gone back from its extreme by ``move`` (in the
    points' scaled frequency ``at[0]``), so that a wobble at a fold's tip is not two more folds;
    the points after the extreme then take the other label, and the fold is the vertex of the
    parabola through the three points around the extreme (frequency, X_f and F_f in chord length
    of ``at``). Points need ``at``, ``frequency_hz``, ``x`` and ``f``."""

    def __init__(self, sense: float, move: float):
        self.travel = sense      # the sense the frequency goes in since the last fold
        self.move = move
        self.extreme = None      # index of the point farthest along it: the next fold's candidate
        self.folds = {"frequency_hz": [], "response_amplitude": [], "force_amplitude": []}

    def update(self, accepted: list, points: CurvePoints) -> None:
        """After a point is appended to ``accepted`` (and ``points``, index for index from the end)."""
        new = accepted[-1]
        if self.extreme is None or (new.at[0] - accepted[self.extreme].at[0]) * self.travel > 0.0:
            self.extreme = len(accepted) - 1
        elif (accepted[self.extreme].at[0] - new.at[0]) * self.travel > self.move:
            if self.extreme >= 1:   # a curve that turns at its first point has no vertex to fit
                self._vertex(*accepted[self.extreme - 1:self.extreme + 2])
            offset = len(points) - len(accepted)
            for k in range(offset + self.extreme + 1, len(points)):
                points.stable[k] = not points.stable[offset + self.extreme]
            self.travel = -self.travel
            self.extreme = len(accepted) - 1

    def _vertex(self, before, turn, after):
        trio = (before, turn, after)
        s1 = np.linalg.norm(turn.at - before.at)
        knots = np.array([0.0, s1, s1 + np.linalg.norm(after.at - turn.at)])
        fit = np.polyfit(knots, [p.frequency_hz for p in trio], 2)
        top = min(max(-fit[1] / (2 * fit[0]), 0.0), knots[-1]) if fit[0] != 0.0 else s1
        self.folds["frequency_hz"].append(float(np.polyval(fit, top)))
        for key, attr in (("response_amplitude", "x"), ("force_amplitude", "f")):
            amp = [math.hypot(getattr(p, attr)[1], getattr(p, attr)[2]) for p in trio]
            self.folds[key].append(float(np.polyval(np.polyfit(knots, amp, 2), top)))


class Diverged(Exception):
    """The run cannot go on; the message names where and why (the points so far are kept)."""


class CurveStrategy:
    """Base of the curve strategies: measure one curve from rest on a fresh rig."""

    name: ClassVar[str]
    kind: ClassVar[str]   # "frc" or "backbone"
    # why stability from data cannot run on this strategy's rig ("" when it can)
    stability_unavailable: ClassVar[str] = ("the phase-locked loop drives the force directly: there is no "
                                            "controlled reference to perturb (not implemented)")

    def expected_points(self, config: Config) -> int:
        return config.strategy.max_points

    def measure(self, config: Config, points: CurvePoints, on_point, save, seed: int) -> tuple[str, str]:
        """Take the points into ``points`` (calling ``save()`` after each); set ``self.rig`` and
        ``self.extras`` (Curve fields: set_force, folds) as it goes; return (status, message).
        Raise :class:`Diverged` to end early. Subclasses implement."""
        raise NotImplementedError

    def run(self, config: Config, seed: int = 0, on_point: Optional[ProgressCallback] = None,
            checkpoint: Optional[Callable[[Curve], None]] = None) -> Curve:
        """Measure the curve; the points so far are kept whatever ends the run (a Diverged, a
        Ctrl-C), and committed every CHECKPOINT_POINTS points through ``checkpoint``."""
        points = CurvePoints(config.experiment.harmonics, config.experiment.sample_rate)
        start = time.perf_counter()
        self.rig = None
        self.extras = {}
        self.probe = probe_for(config, stability_seed(seed, config.experiment.frequency_list[0]),
                               unavailable=self.stability_unavailable)

        def snapshot(status="interrupted", message="running", final=True):
            rig_time = (self.rig.time if self.rig is not None else 0.0) + getattr(self, "time_offset", 0.0)
            probe = self.probe
            if probe is not None and len(probe.labels) < len(points):
                probe.skip(len(points) - len(probe.labels), probe.unavailable or "not measured")
            message, stability = stability_results(probe, np.array(points.frequency), message, fit=final)
            curve = points.curve(self.kind, self.name, status, rig_time, time.perf_counter() - start,
                                 message=message, **self.extras)
            for name, value in {**link_counters(self.rig), **stability}.items():
                setattr(curve, name, value)
            return curve

        last = [time.perf_counter()]

        def save():
            now = time.perf_counter()
            if checkpoint is not None and len(points) and (len(points) % CHECKPOINT_POINTS == 0
                                                           or now - last[0] >= CHECKPOINT_S):
                checkpoint(snapshot(final=False))   # the fits wait for the end: the target runs on
                last[0] = time.perf_counter()

        try:
            status, message = self.measure(config, points, on_point, save, seed)
        except LinkLost as exc:
            status, message = "interrupted", f"link lost: {exc}"
        except (Diverged, RigError) as exc:
            status, message = "diverged", str(exc)
        except KeyboardInterrupt:
            status, message = "interrupted", "interrupted by the user"
        finally:
            if self.rig is not None:
                self.rig.close()   # leaves the rig safe on every exit path
        return snapshot(status, message)


CURVES: dict[str, type[CurveStrategy]] = {}


def register_curve(cls):
    """Class decorator: register a curve strategy under its YAML ``type`` name."""
    CURVES[cls.name] = cls
    return cls
