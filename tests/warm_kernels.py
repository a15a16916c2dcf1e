"""Compile the numba kernels the suite uses into the on-disk cache, in parallel with the suite.

``python -m tests.warm_kernels PART`` runs the tiny calls of group PART (0 or 1) and exits; the
suite's conftest starts both groups beside the first tests, so that a cold cache (a fresh clone)
is filled on both cores at once instead of kernel by kernel inside the tests that first need
each (numba compiles a kernel once per cache; every later process loads it). The groups are
balanced by compile time, measured on a cold cache (``--time`` prints each call's)."""

from __future__ import annotations

import sys
import time


def _beam(strategy="stepped", **changes):
    from cbc_cli.config import parse_config

    strat = {"type": strategy, "amplitude_start": 1e-5, "amplitude_stop": 2e-5, "amplitude_step": 1e-5, **changes}
    return parse_config({"name": "warm", "system": {"mass": 1.0, "natural_frequency": 78.3, "damping_ratio": 0.0035,
                                                     "nonlinearity": [{"type": "polynomial_stiffness",
                                                                       "coefficients": {3: 3.0e11}}]},
                         "controller": {"kp": 0.0, "kd": 400.0}, "strategy": strat,
                         "experiment": {"frequencies": [83.25], "sample_rate": 10000.0, "harmonics": 5}})


def _scurve(strategy, **changes):
    from cbc_cli.strategies import get

    cfg = _beam(strategy, **changes)
    get(strategy).run(cfg, 83.25)


def _rig_scurve():
    """The general loop (a rig with noise, drift, delay: not the ideal fast paths)."""
    from tests.helpers import shipped

    from cbc_cli.strategies import get

    cfg = shipped("beam-six-modes-rig").with_strategy("stepped", amplitude_stop=2e-5, amplitude_step=1e-5)
    get("stepped").run(cfg, cfg.experiment.frequency_list[0])


def _pll():
    from tests.helpers import shipped

    from cbc_cli.strategies import get_curve

    cfg = shipped("beam-cubic-backbone").with_strategy("backbone", force_stop=0.1)
    get_curve("backbone").run(cfg)


def _target():
    from cbc_cli.rig.target import SoftwareTarget

    t = SoftwareTarget(_beam(), port=0)
    t.tcp.close(), t.udp.close(), t.beacon.close()


def _open_loop():
    from cbc_cli.reference.harmonic_balance import Model, frc
    from cbc_cli.reference.sweeps import sweeps_up_down
    from tests.helpers import shipped

    cfg = _beam()
    sweeps_up_down(cfg, 0.2, 100.0, span=(83.0, 83.5))
    frc(Model.from_config(cfg), 0.2, (80.0, 81.0), harmonics=5)              # monodromy: Floquet stability
    six = shipped("beam-six-modes-stepped")
    frc(Model.from_config(six), 0.2, (80.0, 80.5), harmonics=3)              # monodromy_modal


def _design():
    """The sampled loop's monodromy with the LMS (cbc tune's bound, run's check near it)."""
    from cbc_cli.design.sampled import Loop, largest_stable_step

    largest_stable_step(Loop.from_config(_beam()), 83.25, rel=0.5)


def _other_plants():
    """The ideal loop of a non-cubic plant (the drifting rig's is the general loop: _rig_scurve's;
    compiled here too, the two groups compiled it side by side, 12 s twice)."""
    from cbc_cli.config import parse_config
    from cbc_cli.strategies import get

    data = _beam().resolved()
    data["system"]["nonlinearity"] = [{"type": "quadratic_damping", "coefficient": 20.0}]
    get("stepped").run(parse_config(data), 83.25)


GROUPS = (
    (_scurve, "stepped"), (_scurve, "offline"), (_pll,), (_design,), (_other_plants,), (_target,),
), (
    (_scurve, "swept"), (_scurve, "uncorrected"), (_rig_scurve,), (_open_loop,),
)


def main(argv) -> int:
    part = int(argv[1])
    show = "--time" in argv
    for call, *args in GROUPS[part]:
        t = time.perf_counter()
        try:
            call(*args)
        except Exception as exc:   # a warm-up that fails costs nothing: the test compiles it itself
            print(f"warm {call.__name__}{args}: {type(exc).__name__}: {exc}", file=sys.stderr)
        if show:
            print(f"{call.__name__}{tuple(args)}: {time.perf_counter() - t:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
