"""Arclength CBC: the FRC at constant forcing continued point by point through both folds.

The classical route of the field (Sieber & Krauskopf 2008; Barton & Sieber 2013): the unknowns
are the excitation frequency and the reference X*1s (X*1c = 0: the phase floats); the residual is
the measured fundamental force amplitude against the force wanted, r = F_f / F0 - 1, and each
evaluation is a wait for steady state on the rig. The higher harmonics are cancelled online by
the LMS (eq. 23) or, selectable, by offline corrections (eq. 17), so the fundamental is all the
corrector solves for.

Coordinates. The curve is followed in scaled coordinates z = (w / (c/m), X_f / (F0 / (c w_n)),
phi / 15 deg): the frequency by the half-power bandwidth and the response amplitude by the linear
resonant amplitude (so that a unit step crosses the resonance peak whatever the damping) and the
phase lag phi of the response's fundamental behind the force's, measured at every evaluation.
A single mode's FRC is single-valued in phi (0 below resonance, 90 deg at the peak, 180 deg
above: the premise of phase-locked testing), so phi is the coordinate that never folds.

Predictor: a step along the model's FRC (below) through the last point, traced in sub-steps in
the sense the curve was going and stopped at the model's fold if one comes first, so that every
fold gets a point near its tip; the harmonics of the response are extrapolated along the last
chord and start the LMS weights (or the offline reference), so that the wait is for a small change.

Corrector (a local parametrisation): the coordinate held at its predicted value is the frequency
where the curve runs along it (tangent component >= HOLD_FREQUENCY), elsewhere the faster of the
amplitude and the phase: near the hardening fold's tip, where the upper and unstable branches
run 0.8 % of X_f apart for a bandwidth, only the phase is a regular parameter (at fixed frequency
or fixed amplitude F_f has a minimum there). The other coordinate is solved for with no analytic
Jacobian of the rig: what is modelled is the measured apparent dynamic stiffness D = F_f / X_f
(complex; |D| X_f = F_f and arg D = phi), as linear in (w, X_f) around the latest evaluation,
with dD/dw started from the mode at the first frequency (-2 m w + i c) and both slopes fitted by
least squares to the last MODEL_MEMORY evaluations (a multi-secant update that noise does not
throw about; refreshed by finite differences after a failure). The point the model solves
for is mapped to the reference through the controller's transfer function G = F_f / (X* - X_f),
measured at the latest evaluation: |X*| = |X_f| |1 + D / G|. Working in D rather than in
(w, X*) takes the fold's geometry out of the Jacobian: near the tip F_f(w, X*) bends sharply,
but D stays nearly linear over a bandwidth.

Step control (as dawbarton/cbc): the step grows by 1.5 after easy points (<= 2 evaluations, the
chords turning by < 15 deg) and shrinks by 0.6 after hard ones (>= 4 evaluations, or turning by
> 30 deg). A failed correction (no convergence, a point far from the prediction, the phase taken
back: a jump onto the branch already measured) is retried from the last point at half the step
and reported; the run ends as diverged with its points kept when the step falls below
arclength_step_min, the point budget max_points is spent, or the curve leaves the span.

Stability: a single mode's orbits change stability at the folds of its FRC, where the frequency
turns back; the first label is the sign of dF_f/dX_f at fixed frequency at the first point
(stable where F_f grows with the amplitude). A turn counts as a fold once the frequency has gone
back by FOLD_MOVE (noise does not flip the labels); each fold is the vertex of the parabola through
the three points around the turn.
"""

from __future__ import annotations

import math

import numpy as np

from ..analysis.harmonics import fundamental_amplitude, invasiveness
from ..rig import MODE_FIXED, MODE_LMS, open_rig
from .base import failed
from .curves import PHASE_UNIT, CurveStrategy, Diverged, FoldTracker, register_curve
from .seeded import trace_every_branch

START_FRACTION = 0.05     # the first evaluation's X*: this fraction of the linear resonant amplitude
START_ITERATIONS = 12     # corrector evaluations at the first two frequencies
PHASE_MIN, PHASE_MAX = 0.5, 179.5    # [deg]: a single mode's FRC lies between
HOLD_FREQUENCY = 0.95     # the frequency is held where the tangent's component along it is >= this
MAX_CORRECTION = 0.75     # a corrected point farther than this many steps from its prediction is a jump
EASY, HARD = 2, 4         # corrector evaluations for a growing / shrinking step
GROW, SHRINK = 1.5, 0.6
ANGLE_MAX = math.radians(30.0)       # consecutive chords turning by more than this shrink the step
NOISE_MOVE = 0.25         # [scaled units]: chords and corrections below this are not judged by angle
PHASE_NOISE_RAD = math.radians(2.0)  # a step back in phase beyond this is a jump to the branch behind
TRACE_STEP = 0.05         # [scaled]: the model's FRC is traced in sub-steps of at most this
MODEL_MEMORY = 8          # evaluations the model's slopes are fitted to
MODEL_PRIOR = (0.1, 0.002)  # [scaled w, scaled X_f]: the previous slopes weigh as one evaluation this far off
FOLD_MOVE = 0.1          # [scaled w]: a turn of the frequency counts as a fold once it has gone back this far
SECANT_HOLD_FREQUENCY = 0.5   # a seeded run holds the frequency where the chord's component along it is >= this
ROOT_SPREAD = 0.005       # [scaled X_f]: a seeded run's model is solved from starts this far about the prediction
SECANT_BASE = 0.3         # [scaled]: a seeded run's chord reaches back at least this far along the curve
FD_STEPS = (0.02, 0.005)  # finite-difference steps of the model's refresh [scaled w, scaled X*]
FORCE_STEADINESS = 0.2    # an evaluation waits until F_f's drift between buffers < this x tolerance x F0
FORCE_WAIT_INTERVALS = 30 # ... for at most this many more intervals


@register_curve
class Arclength(CurveStrategy):
    """Pseudo-arclength continuation of the FRC at strategy.force_amplitude across [f_start, f_end]."""

    name = "arclength"
    kind = "frc"
    stability_unavailable = ""

    def expected_points(self, config):
        s = config.strategy
        f0, f1 = config.experiment.frequency_list
        m, c, k = config.system.mode_at(f0)
        # the FRC's frequency travel is about twice the span near a fold pair: a guess for the bar
        return min(s.max_points, int(3 * abs(f1 - f0) * 2 * math.pi / (c / m) / s.arclength_step_max) + 20)

    def measure(self, config, points, on_point, save, seed):
        s = config.strategy
        f_start, f_end = config.experiment.frequency_list
        sense = 1.0 if f_end > f_start else -1.0
        # a seeded run opens its rig after the seeding S-curve's (a target serves one client at a time)
        self._open(config, f_start if s.seed_frequency is None else s.seed_frequency, seed,
                   rig=s.seed_frequency is None)
        if s.seed_frequency is not None:
            return trace_every_branch(self, points, on_point, save, seed)
        folds = FoldTracker(sense, FOLD_MOVE)
        self.extras = {"set_force": self.force, "folds": folds.folds}
        total = self.expected_points(config)

        # the first two points: at f_start from a small X*, and one step on, the frequency held
        w0 = 2 * math.pi * f_start / self.w_scale
        first = self._evaluate(np.array([w0, START_FRACTION]))
        self.model = _Model(first, self._physical_slope(first))
        p0 = self._start(first, w0)
        stable = self.model.amplitude_slope() > 0.0
        self._take(points, p0, stable, on_point, total)
        step = s.arclength_step
        p1 = self._start(p0, w0 + sense * step)
        self._take(points, p1, stable, on_point, total)
        # the phase lag grows monotonically along a single mode's FRC: the sense it goes
        self.phase_sense = 1.0 if p1.phase >= p0.phase else -1.0
        accepted = [p0, p1]
        folds.update(accepted[:1], points)
        folds.update(accepted, points)

        def ended(new, accepted):
            if (new.frequency_hz - f_end) * sense >= 0.0:
                return "complete"
            if (new.frequency_hz - f_start) * sense < -0.02 * abs(f_end - f_start):
                raise Diverged(f"the curve left the span [{min(f_start, f_end):g}, {max(f_start, f_end):g}] Hz at "
                               f"{new.frequency_hz:.4g} Hz: it turns back past f_start" + self._retried())
            if not PHASE_MIN < math.degrees(new.phase) < PHASE_MAX:
                raise Diverged(f"the phase lag reached {math.degrees(new.phase):.1f} deg at {new.frequency_hz:.4g} Hz "
                               "before f_end: the FRC ends there for a single mode" + self._retried())
            return None

        self._follow(accepted, step, points, folds, on_point, total, save, ended)
        return "complete", self._retried().lstrip("; ")

    fold_move = FOLD_MOVE

    @staticmethod
    def local_model(evaluation, slope):
        """The corrector's local model of D through ``evaluation`` with slopes ``slope``."""
        return _Model(evaluation, slope)

    def _open(self, config, frequency_hz, seed, rig=True):
        """The scales of the curve's coordinates (the mode nearest ``frequency_hz``) and the rig
        there (``rig=False``: later, by :meth:`open_rig`)."""
        s = config.strategy
        m, c, k = config.system.mode_at(frequency_hz)
        self.force = force = s.force_amplitude
        self.w_scale = c / m                                      # half-power bandwidth [rad/s]
        self.x_scale = force / max(c * math.sqrt(k / m), 1e-300)  # linear resonant amplitude [m]
        self.target = (m, c)
        self.controller = (config.controller.kp, config.controller.kd)
        self.config = config
        self.phase_sense = None
        self.secant = False      # predict along the last chord instead of the model's FRC
        self.why = ""            # why the last correction failed
        self.time_offset = 0.0   # rig time before this rig opened (a seeding S-curve's) [s]
        self.rig = None
        if rig:
            self.open_rig(frequency_hz, seed)
        self.mode = MODE_LMS if s.harmonic_cancellation == "lms" else MODE_FIXED
        self.retries = []

    def open_rig(self, frequency_hz, seed):
        self.rig = open_rig(self.config, frequency_hz)
        self.rig.seed(seed)

    def _follow(self, accepted, step, points, folds, on_point, total, save, ended, before=None):
        """Step along the curve from ``accepted[-1]`` (the chord from ``accepted[-2]``, or from
        ``before`` for the first step: a point that only gives the direction) until ``ended(new,
        accepted)`` says why it ends (returned). The step is controlled as the module says; a
        failed correction is retried at half the step, down to arclength_step_min (Diverged)."""
        s = self.config.strategy
        while True:
            last = accepted[-1]
            prior = accepted[-2] if len(accepted) >= 2 else before
            if self.secant:   # a chord long enough that the points' scatter does not turn it
                prior = next((q for q in reversed(accepted[:-1]) if np.linalg.norm(last.at - q.at) >= SECANT_BASE),
                             before if before is not None else accepted[0])
            if len(points) >= s.max_points:
                raise Diverged(f"point budget of {s.max_points} points spent at {last.frequency_hz:.4g} Hz"
                               + self._retried())
            result = self._correct(last, prior, step)
            if result is None:
                step *= 0.5
                self.retries.append(f"{last.frequency_hz:.4g} Hz")
                if step < s.arclength_step_min:
                    why = f" ({self.why})" if self.why else ""
                    raise Diverged(f"the step fell below arclength_step_min {s.arclength_step_min:g} after a failed "
                                   f"correction at {last.frequency_hz:.4g} Hz{why}" + self._retried())
                self._refresh(last)
                continue
            new, used = result
            accepted.append(new)
            self._take(points, new, points.stable[-1], on_point, total)
            folds.update(accepted, points)
            save()
            a, b = last.at - prior.at, new.at - last.at
            turn = math.acos(min(1.0, max(-1.0, a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))))
            resolved = min(np.linalg.norm(a), np.linalg.norm(b)) > NOISE_MOVE  # chords above the scatter
            if used >= HARD or (turn > ANGLE_MAX and resolved):
                step = max(step * SHRINK, s.arclength_step_min)
            elif used <= EASY and (turn < 0.5 * ANGLE_MAX or not resolved):
                step = min(s.arclength_step_max, step * GROW)
            why = ended(new, accepted)
            if why is not None:
                return why

    # -- evaluations ---------------------------------------------------------------------------
    def _evaluate(self, u, harmonics=None):
        """Hold u = (w, X*) (scaled), wait for steady state (and, offline, correct): an _Eval.
        ``harmonics``: the response's coefficients predicted there, to start the LMS weights (or
        the offline reference's higher harmonics) from, instead of the last point's."""
        rig = self.rig
        s = self.config.strategy
        f = u[0] * self.w_scale / (2 * math.pi)
        if not u[1] > 0.0 or not f > 0.0:
            raise Diverged(f"the continuation reached X* = {u[1] * self.x_scale:.3g} m at {f:.4g} Hz")
        if abs(f - rig.frequency_hz) > 1e-12 * f:
            rig.retune(f)
        rig.reference[0] = u[1] * self.x_scale
        if harmonics is not None:
            if self.mode == MODE_LMS:
                rig.weights[:] = harmonics
            else:
                rig.reference_nf[:] = harmonics
                rig.reference_nf[1:3] = 0.0
        corrections = 0
        while True:
            seg = rig.wait_steady(self.mode)
            if failed(seg, s.buffer_periods):
                raise Diverged(f"the loop lost the orbit at {f:.4g} Hz, X* = {rig.reference[0]:.4g} m "
                               f"(status {seg.status})")
            seg = self._settle_force(seg)
            x, fc, _ = seg.point()
            if self.mode == MODE_LMS:
                break
            nf, ff = float(invasiveness(fc)), float(fundamental_amplitude(fc))
            if nf < s.tol_invasiveness_abs or nf < s.tol_invasiveness_rel * ff or corrections >= s.max_corrections:
                break
            correction = x.copy()
            correction[1:3] = 0.0
            rig.reference_nf[:] = correction  # offline: X*_nf := X_nf (eq. 17)
            corrections += 1
        ev = _Eval(np.array(u, dtype=float), x, fc, f, rig.time, self.force, self.x_scale)
        ev.samples = rig.last_period()
        return ev

    def _settle_force(self, seg):
        """Wait on, an interval at a time, until the residual itself has settled: F_f's mean over the
        last buffer periods within FORCE_STEADINESS x corrector_tolerance x F0 of its mean over the
        buffer before (a drift, not only a scatter). Near resonance F = G (X* - X) is the small
        difference of two large amplitudes (X* - X = F/(w kd), 4.5 um against 0.5 mm on the beam at
        1 N), so x passing Fig. 10's test can leave F_f drifting by per cents while the LMS settles."""
        s = self.config.strategy
        limit = FORCE_STEADINESS * s.corrector_tolerance * self.force
        b = s.buffer_periods
        rows = seg.f
        for _ in range(FORCE_WAIT_INTERVALS):
            amp = np.hypot(rows[:, 1], rows[:, 2])
            if amp.size >= 2 * b and abs(amp[-b:].mean() - amp[-2 * b:-b].mean()) < limit:
                return seg
            more = self.rig.run(self.mode, max(s.interval_periods, b))
            if failed(more, b):
                raise Diverged(f"the loop lost the orbit at {self.rig.frequency_hz:.4g} Hz (status {more.status})")
            seg = more
            rows = np.concatenate([rows, more.f])[-2 * b:]
        return seg

    # -- the model of D and the corrector --------------------------------------------------------
    def _physical_slope(self, p):
        """dD/d(scaled w) of the target mode, -2 m w + i c (times the frequency scale); dD/dX_f
        unknown (zero) until measured."""
        m, c = self.target
        w = p.u[0] * self.w_scale
        return np.array([complex(-2.0 * m * w, c) * self.w_scale, 0.0j])

    def _reference_for(self, w, amplitude, D):
        """X* [scaled] that gives response amplitude X_f [scaled] where the plant's D is ``D``:
        X* = X_f |1 + D / G(w)|, G measured at the latest evaluation and carried to w as a PD's."""
        ref = self.model.ref
        kp, kd = self.controller
        G = ref.G * complex(kp, w * self.w_scale * kd) / complex(kp, ref.u[0] * self.w_scale * kd)
        return amplitude * abs(1.0 + D / G)

    def _solve(self, target, held):
        """The model's point: (w, X_f) [scaled] with |D| X_f = F0 and coordinate ``held`` of z at
        ``target[held]``; returns the setting u = (w, X*) [scaled], or None if the model has none."""
        model = self.model
        x_scale, force = self.x_scale, self.force

        def equations(v):
            D = model.D(v[0], v[1])
            held_value = (v[0], v[1], math.atan2(D.imag, D.real) / PHASE_UNIT)[held]
            return [abs(D) * v[1] * x_scale / force - 1.0, held_value - target[held]]

        from scipy.optimize import root  # here: a campaign of other strategies does not pay its import

        # a seeded run's model may have two points near the prediction, an isola's two sides a few
        # per cent of X_f apart at one frequency: of the points from starts about the prediction,
        # the one whose phase lag is nearest the prediction's (the sides differ by tens of degrees)
        starts = [0.0] + ([-ROOT_SPREAD, ROOT_SPREAD, -3 * ROOT_SPREAD, 3 * ROOT_SPREAD] if self.secant else [])
        best = None
        for dx in starts:
            sol = root(equations, np.array([target[0], target[1] + dx]), method="hybr")
            w, amplitude = sol.x
            if not sol.success or not amplitude > 0.0 or not w > 0.0 or max(abs(v) for v in sol.fun) > 1e-6:
                continue
            D = model.D(w, amplitude)
            miss = abs(math.atan2(D.imag, D.real) / PHASE_UNIT - target[2])
            if best is None or miss < best[0] - 1e-9:
                best = (miss, w, amplitude, D)
        if best is None:
            return None
        _, w, amplitude, D = best
        self._amplitude = amplitude
        return np.array([w, self._reference_for(w, amplitude, D)])

    def _start(self, p, w):
        """A point at frequency w (scaled) by the model's corrections from evaluation ``p``."""
        tol = self.config.strategy.corrector_tolerance
        target = np.array([w, p.at[1], 0.0])
        for _ in range(START_ITERATIONS):
            u = self._solve(target, 0)
            if u is None:
                break
            p = self._evaluate(u)
            self.model.update(p)
            if abs(p.r) <= tol:
                return p
            target[1] = p.at[1]
        raise Diverged(f"no orbit with forcing {self.force:g} N found at {w * self.w_scale / (2 * math.pi):.4g} Hz: "
                       f"the force is {(p.r + 1) * self.force:.4g} N at X* = {p.u[1] * self.x_scale:.3g} m after "
                       f"{START_ITERATIONS} corrections")

    def _correct(self, last, before, step):
        """One step along the curve from ``last``: predict on the model's FRC, then correct with one
        coordinate held (the module's docstring). Returns (point, evaluations), or None on failure
        (``self.why`` says which)."""
        if self.secant:   # the chord's direction (a seeded run's branches: see .seeded)
            tangent = last.at - before.at
            tangent /= max(np.linalg.norm(tangent), 1e-300)
            traced = last.at + step * tangent
        else:
            traced, tangent = self._trace(last, before, step)
        if self.secant:   # X_f is all but slaved to the frequency along a valley: the frequency, or the phase
            held = 0 if abs(tangent[0]) >= SECANT_HOLD_FREQUENCY else 2
        else:
            held = 0 if abs(tangent[0]) >= HOLD_FREQUENCY else 1 + int(np.argmax(np.abs(tangent[1:])))
        got = self._attempt(last, before, step, traced, held)
        if got is None and self.secant and held == 0 and abs(tangent[2]) > 0.0:
            # a tip ahead (the frequency turns back within the step): hold the phase instead,
            # a step on the way it was going (round an isola's tip the phase runs, not the frequency)
            turn = last.at + step * np.array([0.0, 0.0, math.copysign(1.0, tangent[2])])
            got = self._attempt(last, before, step, turn, 2)
        return got

    def _attempt(self, last, before, step, traced, held):
        """The correction from the prediction ``traced`` with coordinate ``held`` kept."""
        s = self.config.strategy
        # onto the model's FRC at F0 with the held coordinate kept: the prediction
        u = self._solve(traced, held)
        if u is None:
            self.why = "the model has no point at the prediction"
            return None
        D = self.model.D(u[0], self._amplitude)
        predicted = np.array([u[0], self._amplitude, math.atan2(D.imag, D.real) / PHASE_UNIT])
        # the harmonics, extrapolated along the chord by the step
        reach = min(step / max(np.linalg.norm(last.at - before.at), 1e-300), 2.0)
        harmonics = last.x + reach * (last.x - before.x)
        for used in range(1, s.corrector_iterations + 1):
            p = self._evaluate(u, harmonics)
            harmonics = None
            self.model.update(p)
            if abs(p.r) <= s.corrector_tolerance:
                # (a seeded run: from the chord's prediction, which the model's may miss by a side)
                far = np.linalg.norm(p.at - (traced if self.secant else predicted)) > max(MAX_CORRECTION * step,
                                                                                          NOISE_MOVE)
                back = self.phase_sense is not None and (p.phase - last.phase) * self.phase_sense < -PHASE_NOISE_RAD
                # a seeded run's point more than two steps from the last one jumped (to an isola's other side)
                jump = self.secant and np.linalg.norm(p.at - last.at) > 2.0 * step + NOISE_MOVE
                self.why = ("the point landed far from its prediction" if far else
                            "the phase lag went back" if back else "the point jumped away from the curve" if jump else "")
                return None if (far or back or jump) else (p, used)
            u = self._solve(predicted, held)
            if u is None:
                self.why = "the model lost the curve during the correction"
                return None
        self.why = f"no convergence in {s.corrector_iterations} evaluations"
        return None

    def _trace(self, last, before, step):
        """(z, unit tangent) a length ``step`` (scaled) along the model's FRC through the last point
        (at its force: near a fold's tip, where r within tolerance moves the phase by tens of
        degrees, projecting first onto F0 would), in the sense of growing phase lag; stopped at the
        model's fold if one comes first, so that every fold gets a point at its tip. Sub-steps of
        at most TRACE_STEP, each projected back onto the level set."""
        model = self.model
        v = np.array(last.at[:2], dtype=float)
        level = self._model_residual(v)
        chord = last.at - before.at
        chord /= max(np.linalg.norm(chord), 1e-300)
        n = max(4, int(math.ceil(step / TRACE_STEP)))
        h = step / n
        direction = None
        for _ in range(n):
            g, dphase = self._gradients(v)
            t = np.array([-g[1], g[0]])
            dz = np.array([t[0], t[1], dphase @ t])
            dz /= max(np.linalg.norm(dz), 1e-300)
            # along the way it went (the last chord), the phase's sense where that is ambiguous
            along = dz @ chord if direction is None else dz @ direction
            if (along if abs(along) > 0.2 or self.phase_sense is None else dz[2] * self.phase_sense) < 0.0:
                dz = -dz
            if direction is not None and dz[0] * direction[0] < 0.0:  # the model's fold: stop at it
                break
            direction = dz
            v = v + h * dz[:2]
            for _ in range(3):  # back onto the model's curve, along its gradient
                g, _ = self._gradients(v)
                v = v - (self._model_residual(v) - level) * g / max(g @ g, 1e-300)
        D = model.D(v[0], v[1])
        return np.array([v[0], v[1], math.atan2(D.imag, D.real) / PHASE_UNIT]), direction

    def _model_residual(self, v):
        return abs(self.model.D(v[0], v[1])) * v[1] * self.x_scale / self.force - 1.0

    def _gradients(self, v):
        """Gradients in (w, X_f) [scaled] of the model's residual |D| X_f / F0 - 1 and of its phase
        arg D [phase units]: d|D| = Re(conj(D) dD) / |D|, d arg D = Im(dD / D)."""
        D = self.model.D(v[0], v[1])
        slope = self.model.slope
        dabs = np.array([(D.conjugate() * sl).real for sl in slope]) / abs(D)
        scale = self.x_scale / self.force
        g = np.array([v[1] * scale * dabs[0], scale * (abs(D) + v[1] * dabs[1])])
        dphase = np.array([(sl / D).imag for sl in slope]) / PHASE_UNIT
        return g, dphase

    def _refresh(self, last):
        """The model's slopes by finite differences at the last point: two evaluations, steps
        FD_STEPS in (w, X*) (above the residual's scatter, inside the curve's curvature)."""
        evals = [self._evaluate(last.u + h * np.eye(2)[j], last.x) for j, h in enumerate(FD_STEPS)]
        dv = np.array([[q.at[0] - last.at[0], q.at[1] - last.at[1]] for q in evals])
        dD = np.array([q.D - last.D for q in evals])
        try:
            slope = np.linalg.solve(dv.astype(complex), dD)
        except np.linalg.LinAlgError:
            slope = self.model.slope
        self.model = _Model(evals[-1], slope)

    # -- bookkeeping ---------------------------------------------------------------------------
    def _take(self, points, p, stable, on_point, total):
        points.add(p.x, p.f, p.frequency_hz, p.time + self.time_offset, stable, samples=p.samples)
        if self.probe is not None:
            self.probe.measure(self.rig, p.x, True, self.mode)
        if on_point is not None:
            on_point(len(points), max(total, len(points)))

    def _retried(self) -> str:
        if not self.retries:
            return ""
        where = ", ".join(self.retries[:6]) + (" ..." if len(self.retries) > 6 else "")
        return f"; {len(self.retries)} correction(s) failed and were retried at half the step (at {where})"


class _Model:
    """D(w, X_f) ~ D_ref + slope . ((w, X_f) - ref) in scaled units, complex: the local linear model
    of the apparent dynamic stiffness through the latest evaluation. The slopes are the least-
    squares fit to the last MODEL_MEMORY evaluations (a multi-secant update: with noisy
    evaluations one secant of a small step would make them noise), held towards the previous
    slopes by a prior worth one evaluation displaced by MODEL_PRIOR in each coordinate."""

    def __init__(self, ref, slope):
        self.ref = ref
        self.slope = np.asarray(slope, dtype=complex)
        self.recent = [ref]

    def D(self, w, amplitude):
        return self.ref.D + self.slope[0] * (w - self.ref.at[0]) + self.slope[1] * (amplitude - self.ref.at[1])

    def amplitude_slope(self):
        """d(|D| X_f)/dX_f at fixed frequency at the reference, in scaled units."""
        D = self.ref.D
        return abs(D) + self.ref.at[1] * (D.real * self.slope[1].real + D.imag * self.slope[1].imag) / abs(D)

    def update(self, new):
        self.recent = (self.recent + [new])[-MODEL_MEMORY:]
        self.ref = new
        dv = np.array([[p.at[0] - new.at[0], p.at[1] - new.at[1]] for p in self.recent[:-1]]).reshape(-1, 2)
        dD = np.array([p.D - new.D for p in self.recent[:-1]], dtype=complex)
        prior = np.diag(np.square(MODEL_PRIOR))
        self.slope = np.linalg.solve(dv.T @ dv + prior, dv.T @ dD + prior @ self.slope)


class _Eval:
    """One residual evaluation at u = (scaled w, scaled X*): the steady point's coefficients, r =
    F_f / F0 - 1, the phasors X_f, F_f (x = Im(X e^{i w t})), D = F_f / X_f, the phase lag phi =
    arg D [rad], the controller's G = F_f / (X* - X_f), and the curve coordinate z."""

    def __init__(self, u, x, f, frequency_hz, time, force, x_scale):
        self.u, self.x, self.f = u, x, f
        self.frequency_hz, self.time = frequency_hz, time
        self.samples = None   # its last steady period (x, f) sample by sample (for /frc/<j>/samples/)
        X, F = complex(x[1], x[2]), complex(f[1], f[2])
        self.r = abs(F) / force - 1.0
        self.D = F / X if X != 0 else complex(math.inf, 0.0)
        self.phase = math.atan2(self.D.imag, self.D.real)
        self.G = F / (u[1] * x_scale - X)
        self.at = np.array([u[0], abs(X) / x_scale, self.phase / PHASE_UNIT])
