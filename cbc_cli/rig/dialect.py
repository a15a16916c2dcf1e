"""Device dialects: what a strategy's SI quantities are on a target (``target.device``).

``cbc`` (the default): the third round's target; parameters and sources in SI (``x`` [m], ``v``
[m/s], ``f`` [N], ``ctrl_kp`` [N/m], ``ctrl_kd`` [N s/m], forcing in N), an optional LMS.

``helic-standard``: helic-daq's StandardProgram in its own units. The displacement, force and
velocity are channels, SI = scale x (reading - offset); the PID acts on error = reference -
reading in the displacement's unit and outputs volts, the structure driven by out x
actuator_gain [N]. So the host writes ctrl_kp = kp x scale / actuator_gain [V per unit] (and
ctrl_kd the same, ctrl_ki 0, ctrl_tau_d as the config says), the reference in the displacement's
unit with the rest reading as its mean, the forcing in volts; and it reads the channels back in
SI. Where ``offset: auto`` the rest reading is measured with the target disarmed before arming.
"""

from __future__ import annotations

import numpy as np

from ..config import Config
from . import protocol as p
from .base import RigError

CBC_REQUIRED = ("freq", "target_coeffs", "forcing_coeffs", "ctrl_kp", "ctrl_kd", "arm", "safety")
STANDARD_REQUIRED = ("freq", "target_coeffs", "forcing_coeffs", "ctrl_kp", "ctrl_ki", "ctrl_kd", "ctrl_tau_d",
                     "arm", "safety")
REST_SAMPLES = 2000   # offset: auto -- the rest reading is the median of this many records, disarmed


class Dialect:
    """SI to device and back for one target (the cbc dialect: the identity)."""

    name = "cbc"
    required = CBC_REQUIRED

    rest_unknown = False   # offset: auto, not measured yet (the host takes it before arming)

    def __init__(self, config: Config):
        self.config = config

    # -- what to stream and how it reads --------------------------------------------------------
    def sources(self, velocity: bool) -> tuple:
        """The stream's sources: displacement, force, phase, cmd_epoch, out (then velocity)."""
        return ("x", "f", "phase", "cmd_epoch", "out") + (("v",) if velocity else ())

    def expected_units(self) -> dict:
        """The source units the config counts on (checked against the device's)."""
        return {"x": "m", "f": "N", "v": "m/s"}

    def to_si(self, block: np.ndarray, velocity_column: int | None) -> None:
        """Convert a block's displacement (column 0), force (1) and velocity columns in place."""

    # -- what to write ---------------------------------------------------------------------------
    def gains(self, kp: float, kd: float) -> dict:
        """The controller's parameters for the PD gains kp [N/m], kd [N s/m]."""
        return {"ctrl_kp": kp, "ctrl_kd": kd}

    def reference(self, coefficients) -> np.ndarray:
        """target_coeffs for the reference's coefficients [m] ([X0, X1s, X1c, ...])."""
        return p.fourier_series(coefficients)

    def forcing(self, series_n: np.ndarray) -> np.ndarray:
        """forcing_coeffs for a forcing series in N."""
        return series_n

    def trip(self, metres: float) -> float:
        """trip_displacement for a trip of ``metres`` [m]."""
        return metres


class Standard(Dialect):
    """helic-daq's StandardProgram (the module's docstring)."""

    name = "helic-standard"
    required = STANDARD_REQUIRED

    def __init__(self, config: Config):
        super().__init__(config)
        t = config.target
        self.channels = t.channels
        self.gain = float(t.actuator_gain)
        self.tau_d = float(t.tau_d)
        d = self.channels.displacement
        self.x_scale = float(d.scale)
        self.x_offset = None if d.offset == "auto" else float(d.offset)
        self.f_scale, self.f_offset = float(self.channels.force.scale), float(self.channels.force.offset)
        v = self.channels.velocity
        self.v_scale, self.v_offset = (float(v.scale), float(v.offset)) if v is not None else (1.0, 0.0)

    def sources(self, velocity: bool) -> tuple:
        ch = self.channels
        if velocity and ch.velocity is None:
            raise RigError("target.channels.velocity: stability: needs the velocity, and the config maps no "
                           "velocity channel")
        return ((ch.displacement.source, ch.force.source, "phase", "cmd_epoch", "out")
                + ((ch.velocity.source,) if velocity else ()))

    def expected_units(self) -> dict:
        ch = self.channels
        out = {ch.displacement.source: ch.displacement.unit, ch.force.source: ch.force.unit}
        if ch.velocity is not None:
            out[ch.velocity.source] = ch.velocity.unit
        return out

    @property
    def rest_unknown(self) -> bool:
        return self.x_offset is None

    @property
    def rest(self) -> float:
        if self.x_offset is None:
            raise RigError("target.channels.displacement.offset: auto, and the rest reading was not measured")
        return self.x_offset

    def measure_rest(self, readings: np.ndarray) -> float:
        """offset: auto -- the displacement's rest reading from raw records taken disarmed."""
        if not readings.size or not np.all(np.isfinite(readings)):
            raise RigError(f"target.channels.displacement ({self.channels.displacement.source}): no finite reading "
                           "at rest to take the offset from")
        self.x_offset = float(np.median(readings))
        return self.x_offset

    def to_si(self, block: np.ndarray, velocity_column: int | None) -> None:
        block[:, 0] = self.x_scale * (block[:, 0] - self.rest)
        block[:, 1] = self.f_scale * (block[:, 1] - self.f_offset)
        if velocity_column is not None:
            block[:, velocity_column] = self.v_scale * (block[:, velocity_column] - self.v_offset)

    def gains(self, kp: float, kd: float) -> dict:
        per = self.x_scale / self.gain     # (V per unit) per (N per m)
        return {"ctrl_kp": kp * per, "ctrl_ki": 0.0, "ctrl_kd": kd * per, "ctrl_tau_d": self.tau_d}

    def reference(self, coefficients) -> np.ndarray:
        series = p.fourier_series(np.asarray(coefficients, dtype=float) / self.x_scale)
        series[0] += self.rest
        return series

    def forcing(self, series_n: np.ndarray) -> np.ndarray:
        return np.asarray(series_n, dtype=float) / self.gain

    def trip(self, metres: float) -> float:
        return metres / abs(self.x_scale)


def dialect_for(config: Config) -> Dialect:
    t = config.target
    return Standard(config) if t is not None and t.standard else Dialect(config)


def check_units(link, dialect: Dialect) -> None:
    """The device's units for the sources the config maps, each as the config says (one line)."""
    wrong = [f"{name} is in {link.units[name]!r}, the config says {unit!r}"
             for name, unit in dialect.expected_units().items() if name in link.units and link.units[name] != unit]
    if wrong:
        raise RigError(f"{link.where}: source units differ from the config's ({'; '.join(wrong)}): "
                       "fix target.channels (unit and scale)")
