"""Stability from data at each converged point (``stability:``): perturb, record, estimate.

After a point is recorded the rig runs ``periods`` periods more with the reference's fundamental
moved at random each period (``perturbation`` x X_f rms, :func:`cbc_cli.analysis.floquet.perturbations`:
mostly along the direction that moves the controller's force in cosine alone, which leaks the
least into a structure's low modes; ACROSS below)
and returns the samples (:meth:`cbc_cli.rig.base.Rig.record`, so a remote target serves too); the
open-loop multipliers come from :func:`cbc_cli.analysis.floquet.estimate`. The reference is put
back and the strategy goes on; the rig time is the run's.
"""

from __future__ import annotations

import json
from typing import Optional

import numpy as np

from ..analysis import floquet
from ..analysis.harmonics import fundamental_amplitude

DIMENSION = 2   # multipliers stored per point at least: the one-mode state (x, v); the structure's model stores its own
# the reference's move across the quiet direction (floquet.quiet_direction), relative to its move
# along it: the across move rings a structure's lightly damped low modes (the six-mode rig's wait
# after a recording), the along move alone leaves the one-mode fit short of its second direction
# (ideal one-mode rig: 102 of 116 labels right with none; 116 of 116 at 0.2, 0.3 and 1). Measured
# on the six-mode rig at 82-86 Hz: 1 -> 37.2 extra periods a point, 93 of 94 right; 0.3 -> 28.0,
# 92 of 94; 0.2 -> 25.8, 90 of 95. The first floquet.STRUCTURE_POINTS points recorded (a curve's
# smallest, where the ringing is below the steady-state tolerance) move both ways alike: the
# structure's receptance is identified from them and needs its low modes excited (mode 1 of the
# six-mode beam 2.8 % off without).
ACROSS = 0.2


class StabilityProbe:
    """Collects the multipliers, labels and reasons of one S-curve's or curve's points."""

    def __init__(self, settings, seed: int, mode: Optional[int] = None, unavailable: str = ""):
        self.settings = settings
        self.mode = mode
        self.rng = np.random.default_rng(seed)
        self.unavailable = unavailable      # why no point can be estimated on this rig (one line)
        self.multipliers: list[np.ndarray] = []
        self.labels: list[int] = []
        self.reasons: list[str] = []
        self.periods = 0.0
        self._pending: dict = {}            # point index -> (Recording, X_f): recorded, not yet fitted

    def measure(self, rig, x, converged: bool = True, mode: Optional[int] = None) -> None:
        """The point just recorded (its response coefficients ``x``): perturb and record. The fit
        waits until the results are asked for (:meth:`arrays`): a free-running target does not wait
        for the host, and a fit between two points would cost it rig time."""
        mode = self.mode if mode is None else mode
        if self.unavailable:
            return self._skip(self.unavailable)
        if not converged:
            return self._skip("the point did not converge")
        amplitude = float(fundamental_amplitude(np.asarray(x)))
        gains = rig.config.controller
        direction = floquet.quiet_direction(gains.kp, gains.kd, 2.0 * np.pi * rig.frequency_hz)
        pert = floquet.perturbations(self.rng, self.settings.periods, self.settings.perturbation * amplitude,
                                     direction=direction,
                                     across=1.0 if len(self._pending) < floquet.STRUCTURE_POINTS else ACROSS)
        rec = rig.record(mode, pert)   # leaves the reference as it was (Rig.record)
        self.periods += rec.periods
        self._pending[len(self.labels)] = (rec, amplitude)
        self._skip("")

    def fit(self) -> None:
        """Estimate every point recorded and not yet fitted (their label -1 until then): by the
        one-mode model where (x, v) is the state; where it is not (several modes at the drive
        point), by the structure's receptance, identified once from the smallest-amplitude points
        recorded, with each point's periodic stiffness (:func:`floquet.estimate_structure`)."""
        several = []
        for j, (rec, amplitude) in sorted(self._pending.items()):
            est = floquet.estimate(rec.phase, rec.x, rec.v, rec.f, rec.dt, rec.omega, amplitude=amplitude,
                                   segments=rec.segments)
            if est.several_modes:
                several.append(j)
            self._keep(j, est)
        if several:
            ranked = sorted(self._pending, key=lambda j: self._pending[j][1])[:floquet.STRUCTURE_POINTS]
            rec0 = self._pending[ranked[0]][0]
            structure = floquet.receptance([self._pending[j][0] for j in ranked], rec0.omega)
            for j in several:
                rec, amplitude = self._pending[j]
                self._keep(j, floquet.estimate_structure(rec, structure, amplitude=amplitude))
        self._pending.clear()

    def _keep(self, j: int, est) -> None:
        if est.ok:
            self.multipliers[j], self.labels[j], self.reasons[j] = est.multipliers, est.label, ""
        else:
            self.reasons[j] = est.reason

    def _skip(self, reason: str) -> None:
        self.multipliers.append(np.full(DIMENSION, np.nan + 0j))
        self.labels.append(-1)
        self.reasons.append(reason)

    def skip(self, count: int, reason: str) -> None:
        """``count`` points that cannot be estimated (a ramp's periods: swept CBC)."""
        for _ in range(count):
            self._skip(reason)

    # -- results ---------------------------------------------------------------------------------
    def arrays(self):
        """(floquet_multipliers (n, d) complex, stable_from_data (n,) int8) of the points so far."""
        d = max([DIMENSION] + [m.size for m in self.multipliers])
        mult = np.full((len(self.multipliers), d), np.nan + 0j)
        for j, m in enumerate(self.multipliers):
            mult[j, :m.size] = m
        return mult, np.array(self.labels, dtype=np.int8)

    def message(self) -> str:
        """The points not estimated and why, grouped (the S-curve's message)."""
        reasons = [r for r in self.reasons if r]
        if not reasons:
            return ""
        counts: dict[str, int] = {}
        for r in reasons:
            counts[r] = counts.get(r, 0) + 1
        parts = [f"{c} point(s): {r}" for r, c in sorted(counts.items(), key=lambda kv: -kv[1])]
        return f"stability from data: {len(reasons)} of {len(self.labels)} point(s) not estimated ({'; '.join(parts)})"


def probe_for(config, seed: int, mode: Optional[int] = None, unavailable: str = "") -> Optional[StabilityProbe]:
    """A probe when the config asks for stability from data, else None."""
    if config.stability is None:
        return None
    return StabilityProbe(config.stability, seed, mode, unavailable)


def stability_results(probe: Optional[StabilityProbe], values, message: str, fit: bool = True):
    """(the run's message with the points not estimated added, the S-curve's or curve's stability
    fields) — fitting what is still pending unless ``fit`` is False (a checkpoint mid-run: a fit
    there would cost a free-running target rig time); ``values``: the continuation parameter of
    each point, for the bifurcations. Without a probe: the message as it is and no fields."""
    if probe is None:
        return message, {}
    if fit:
        probe.fit()
    mult, labels = probe.arrays()
    message = "; ".join(m for m in (message, probe.message()) if m)
    return message, {"floquet_multipliers": mult, "stable_from_data": labels,
                     "bifurcations": json.dumps(floquet.bifurcations(mult, labels, values))}
