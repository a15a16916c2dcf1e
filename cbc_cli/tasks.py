"""One S-curve of a config as a task: its seed, its strategy, its failure record.

Shared by the local batch (batch.py) and the Dask path (distributed.py), which both import
this module and not each other. Each S-curve's random stream is derived from the config's
seed and its index, so a result does not depend on which process or machine ran it.
"""

from __future__ import annotations

import numpy as np

from .config import Config
from .results import History, SCurve


def scurve_seed(seed: int, index: int) -> int:
    """The seed of S-curve ``index``: independent streams from one config seed."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def run_scurve(config: Config, index: int, on_point=None) -> SCurve:
    """Identify S-curve ``index`` of the config (its frequency, its strategy, its seed)."""
    from . import strategies

    frequency = config.experiment.frequency_list[index]
    strategy = strategies.get(config.strategy.type)
    return strategy.run(config, frequency, seed=scurve_seed(config.experiment.seed, index), on_point=on_point)


def empty_scurve(config: Config, index: int, status: str, message: str) -> SCurve:
    """An S-curve without points: an unexpected error (status 'diverged', the layout's failure)
    or a Ctrl-C before its first point ('interrupted')."""
    nb = 2 * config.experiment.harmonics + 1
    z = np.zeros(0)
    return SCurve(frequency_hz=config.experiment.frequency_list[index], strategy=config.strategy.type,
                  status=status, experiment_time_s=0.0, wall_time_s=0.0, response_amplitude=z,
                  force_amplitude=z, reference_amplitude=z, invasiveness=z, time=z,
                  response_harmonics=np.zeros((0, nb)), force_harmonics=np.zeros((0, nb)),
                  converged=np.zeros(0, dtype=np.int8), history=History.empty(), message=message)


def failed_scurve(config: Config, index: int, exc: BaseException) -> SCurve:
    """An empty S-curve recording an unexpected error."""
    return empty_scurve(config, index, "diverged", f"failed: {type(exc).__name__}: {exc}")


def guarded_scurve(config: Config, index: int, on_point=None) -> SCurve:
    """run_scurve, with an unexpected error turned into that S-curve's failure (others go on);
    Ctrl-C comes back as the partial S-curve, status 'interrupted' (empty if it came before the
    strategy started)."""
    from .strategies import Interrupted

    try:
        return run_scurve(config, index, on_point)
    except Interrupted as exc:
        return exc.scurve
    except KeyboardInterrupt:
        return empty_scurve(config, index, "interrupted", "interrupted by the user")
    except Exception as exc:  # a bug or an impossible state: record it, keep the batch going
        return failed_scurve(config, index, exc)


def expected_points(config: Config, index: int) -> int:
    from . import strategies

    return strategies.get(config.strategy.type).expected_points(config, config.experiment.frequency_list[index])


def warm_kernels(config: Config) -> None:
    """Load the config's numba kernels from the on-disk cache (or compile them) now, so that the
    first S-curve's ``wall_time_s`` measures the S-curve and not the process start-up."""
    from .strategies.base import warm

    warm(config)
