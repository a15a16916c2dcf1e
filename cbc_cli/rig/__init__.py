"""The rig seam (:mod:`cbc_cli.rig.base`): the interface the strategies drive, the simulated rig
(numba, in-process: :mod:`cbc_cli.rig.simulated`) and the remote rig (a helic-daq protocol-v3
target: :mod:`cbc_cli.rig.remote`). Importing this package loads neither numba nor sockets; the
implementations load when first asked for."""

from .base import (MODE_FIXED, MODE_LMS, MODE_UNCORRECTED, LinkLost, PeriodHistory, Rig, RigError, Segment,
                   status)

__all__ = ["MODE_FIXED", "MODE_LMS", "MODE_UNCORRECTED", "LinkLost", "PeriodHistory", "Rig", "RigError", "Segment",
           "SimulatedPllRig", "SimulatedRig", "integration_substeps", "open_rig", "open_pll_rig", "status"]

_LAZY = {"SimulatedRig": "simulated", "SimulatedPllRig": "simulated", "integration_substeps": "simulated"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def open_rig(config, frequency_hz: float, substeps=None) -> Rig:
    """The rig a config's strategy drives at ``frequency_hz`` [Hz]: the simulated one, or the
    remote target of ``config.target``."""
    if config.target is not None:
        from .remote import RemoteRig

        return RemoteRig(config, frequency_hz)
    from .simulated import SimulatedRig

    return SimulatedRig(config, frequency_hz, substeps=substeps)


def open_pll_rig(config, frequency_hz: float, kp: float, ki: float, frequency_bound: float):
    """The rig a phase-locked loop drives (simulated, or the remote target of ``config.target``)."""
    if config.target is not None:
        from .remote import RemotePllRig

        return RemotePllRig(config, frequency_hz, kp, ki, frequency_bound)
    from .simulated import SimulatedPllRig

    return SimulatedPllRig(config, frequency_hz, kp, ki, frequency_bound)
