"""A 1:nu subharmonic branch by the phase-locked loop's rig (pll with strategy.subharmonic: nu).

The phase generator runs at the base frequency, the forcing frequency over nu, and the force is
F sin(nu theta): the response's period is nu forcing periods and its coefficients are harmonics of
the base frequency (the base component, of amplitude X_1, is the subharmonic). From rest the
structure answers the force alone (X_1 = 0: the subharmonic branch is detached from that
response), so the run first **transfers** it onto the branch, then **follows** it.

Transfer, at the start frequency: an added drive G sin(theta - gamma) at the base frequency
builds the base component for INJECT_PERIODS base periods (G such that the linear mode, the
config's modal mass, damping and stiffness, would answer it with INJECT_SCALE times the force's own
response measured before the transfer: the subharmonic orbit is a few times that), then falls
linearly to zero over RAMP_PERIODS while the force stays; once the added drive is gone the run
waits for steady state. It is on the branch when X_1 then stays above LOCK_FRACTION of the
force's own (harmonic nu) response; else the next gamma of TRANSFER_PHASES spread over 360/nu deg
(the orbit's nu copies lie 360/nu apart) is tried. When none lands, the run ends as diverged with
the attempts named: at that frequency and force the branch may not exist, or its basin is not
reached by this drive.

Follow: the forcing frequency is stepped by frequency_step toward frequency_stop with the loop open
(the frequency held: along the stable branch of a Duffing's 1:3 subharmonic the base component's
lag changes by a few degrees over its whole span, 50.5 to 56.9 deg over 1 Hz of base frequency at
2 % damping: the lag is no parameter there, the frequency is; the stable branch attracts). Each
point is steady by the Fig. 10 test. A point whose X_1 has fallen below LOCK_FRACTION of the force's
response left the branch (at its fold): the run ends there, complete, and says between which
frequencies the branch ended.

The lag phi_1 of each point (analysis.harmonics.subharmonic_lag_deg) is defined modulo 360/nu; the
run says which of the nu copies it measured.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.harmonics import harmonic_amplitude, subharmonic_lag_deg
from ..rig import open_pll_rig
from ..rig import status as codes
from .base import stepped_values
from .curves import Diverged

TRANSFER_PHASES = 6     # phases gamma of the transfer's drive tried, spread over 360/nu deg
INJECT_PERIODS = 40     # [base periods] the transfer's drive at full amplitude ...
RAMP_PERIODS = 60       # ... then falling to zero over these
LOCK_FRACTION = 0.2     # on the branch: X_1 above this fraction of the force's own harmonic's response
INJECT_SCALE = 2.0      # the transfer's drive answers with this many times the force's own response
TOL_FRACTION = 5e-4     # tol_convergence auto: this fraction of the force's own response (measured on the
                        # shipped Duffing: X_1/3 within 0.012 % median, 0.37 % max in 476 s of rig time at
                        # 5e-4; 0.003 / 0.22 % in 583 s at 1.7e-4; 0.10 / 3.2 % in 258 s at 4e-3)
TRANSFER_BUDGETS = 5    # the steady state after a transfer: this many wait budgets (the orbit settles)


def measure_subharmonic(strategy, config, points, on_point, save):
    """strategies.pll.Pll.measure for strategy.subharmonic > 1 (the module's docstring)."""
    s = config.strategy
    nu = s.subharmonic
    f0 = config.experiment.frequency_list[0]
    strategy.rig = rig = open_pll_rig(config, f0 / nu, 0.0, 0.0, 2.0 * max(s.frequency_stop / f0, f0 / s.frequency_stop))
    if not hasattr(rig, "inject"):
        raise Diverged("a subharmonic run needs the simulated rig (a target's forcing series is not driven by "
                       "this run yet)")
    rig.judge_lock(False)
    rig.set(force=s.force_amplitude, locked=False)
    strategy.extras = {"set_force": s.force_amplitude, "subharmonic": nu}
    if rig.tolerance == 0.0:   # tol_convergence: auto
        rig.tolerance = _auto_tolerance(config)
    start = rig.time
    code, x, *_ = rig.drive(TRANSFER_BUDGETS * rig.wait_budget, steady=True)   # the force's own response, from rest
    own = harmonic_amplitude(x[-s.buffer_periods:].mean(axis=0), nu) if len(x) else 0.0
    m, c, k = config.system.mode_at(f0 / nu)
    wb = 2 * math.pi * f0 / nu
    drive = INJECT_SCALE * own * abs(complex(k - m * wb * wb, c * wb))
    attempts = []
    landed = None
    for j in range(TRANSFER_PHASES):
        gamma = j * 360.0 / nu / TRANSFER_PHASES
        code, x = _transfer(rig, s.force_amplitude, drive, gamma)
        x1, xnu = harmonic_amplitude(x, 1), harmonic_amplitude(x, nu)
        attempts.append(f"gamma {gamma:.0f} deg: X_1 = {x1:.3g} m ({codes.MESSAGES.get(code, code)})")
        if code == codes.STEADY and x1 > LOCK_FRACTION * xnu:
            landed = (gamma, rig.time - start)
            break
        rig.drive(TRANSFER_BUDGETS * rig.wait_budget, steady=True)   # back at the force's own response
    if landed is None:
        raise Diverged(f"no transfer onto the 1:{nu} subharmonic branch at {f0:g} Hz, {s.force_amplitude:g} N in "
                       f"{TRANSFER_PHASES} attempts ({'; '.join(attempts)}): the branch may not exist there")
    strategy.transfer = {"phase_deg": landed[0], "rig_time_s": landed[1], "attempts": len(attempts),
                         "total_rig_time_s": rig.time}
    frequencies = [f0] + [f for f in stepped_values(f0, s.frequency_stop, math.copysign(s.frequency_step, s.frequency_stop - f0))
                          if abs(f - f0) > 1e-12][:s.max_points - 1]
    ended = ""
    copy = None
    for n, f in enumerate(frequencies):
        if n > 0:
            rig.hold(f / nu)
            rig.frequency_hz = f / nu
        code, x, fc, w, _ = rig.drive(TRANSFER_BUDGETS * rig.wait_budget, steady=True)
        if code in codes.DIVERGED:
            raise Diverged(f"at {f:.5g} Hz: {codes.MESSAGES[code]}")
        if code != codes.STEADY:
            raise Diverged(f"at {f:.5g} Hz: no steady state within {TRANSFER_BUDGETS * rig.wait_budget} base periods")
        b = s.buffer_periods
        xm, fm = x[-b:].mean(axis=0), fc[-b:].mean(axis=0)
        if harmonic_amplitude(xm, 1) <= LOCK_FRACTION * harmonic_amplitude(xm, nu):
            ended = (f"the subharmonic branch ended between {frequencies[n - 1]:.5g} and {f:.5g} Hz (its fold: the "
                     "base component died away)" if n else "")
            break
        _, copy = subharmonic_lag_deg(xm, fm, nu)
        points.add(xm, fm, f, rig.time, True, samples=rig.last_period())
        if on_point is not None:
            on_point(len(points), len(frequencies))
        save()
    transfer = (f"transferred onto the 1:{nu} subharmonic at {f0:g} Hz in {landed[1]:.1f} s of rig time "
                f"(drive at the base frequency, gamma = {landed[0]:.0f} deg, attempt {len(attempts)} of "
                f"{TRANSFER_PHASES}); copy {int(copy) if copy is not None else 0} of {nu} (phi_1 modulo {360 / nu:g} deg)")
    return "complete", "; ".join(m for m in (transfer, ended) if m)


def _transfer(rig, force, drive, gamma):
    """One transfer from wherever the structure is: the base-frequency drive [N] on, ramped off, the
    steady state after. Returns (status, steady coefficients of the last buffer periods' mean)."""
    s = rig.config.strategy
    rig.set(force=force, locked=False)
    rig.inject(drive, gamma)
    rig.drive(INJECT_PERIODS, steady=False)
    steps = 10
    for k in range(steps):
        rig.inject(drive * (1.0 - (k + 1) / steps), gamma)
        rig.drive(max(1, RAMP_PERIODS // steps), steady=False)
    rig.inject(0.0)
    code, x, *_ = rig.drive(TRANSFER_BUDGETS * rig.wait_budget, steady=True)
    b = s.buffer_periods
    return code, x[-b:].mean(axis=0) if len(x) else np.zeros(2 * rig.harmonics + 1)


def _auto_tolerance(config) -> float:
    """tol_convergence auto on a subharmonic run: TOL_FRACTION of the force's own response, F over
    |k - m w^2| at the start frequency (noise-free runs have no noise floor to measure)."""
    f0 = config.experiment.frequency_list[0]
    m, c, k = config.system.mode_at(f0 / config.strategy.subharmonic)
    return TOL_FRACTION * config.strategy.force_amplitude / max(abs(k - m * (2 * math.pi * f0) ** 2), 1e-300)
