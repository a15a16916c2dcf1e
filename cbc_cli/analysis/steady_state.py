"""The steady-state indicator of Fig. 10 in numpy, and the noise floor it reveals."""

import numpy as np

# a tolerance this many times the indicator's noise floor passes reliably: the indicator is
# the largest of 2H+1 standard deviations, each estimated from buffer_periods samples
AUTO_TOLERANCE_FACTOR = 3.0


def indicator_series(coefficients, interval: int, buffer: int) -> np.ndarray:
    """max_k std(X_k) over the last ``buffer`` periods, at every ``interval``-th period [m]."""
    c = np.asarray(coefficients, dtype=float)
    ends = [e for e in range(interval, c.shape[0] + 1, interval) if e >= buffer]
    return np.array([c[e - buffer:e].std(axis=0).max() for e in ends])


def noise_floor(coefficients, buffer: int) -> float:
    """The indicator's floor once transients have died: the median over the second half of a
    run of the indicator evaluated every period [m]."""
    series = indicator_series(coefficients, 1, buffer)
    if series.size == 0:
        return float("nan")
    return float(np.median(series[series.size // 2:]))
