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


def coefficient_std(noise: float, frequency_hz: float, sample_rate: float, harmonics: int) -> np.ndarray:
    """Std of each per-period least-squares Fourier coefficient [X0, X1s, X1c, ...] of white
    displacement noise of std ``noise`` [m]: sqrt(diag(noise^2 (A^T A)^-1)) over one period's
    samples (about 2/N per coefficient, 1/N for X0)."""
    n = int(round(sample_rate / frequency_hz))
    theta = 2.0 * np.pi * frequency_hz * np.arange(n) / sample_rate
    cols = [np.ones(n)]
    for k in range(1, harmonics + 1):
        cols += [np.sin(k * theta), np.cos(k * theta)]
    a = np.array(cols).T
    return noise * np.sqrt(np.diag(np.linalg.inv(a.T @ a)))


def _pass_at_ratio(ratio, unit_std, buffer: int) -> float:
    """Pass probability at tol / noise = ``ratio``, ``unit_std`` the coefficient stds of unit noise."""
    from scipy.stats import chi2

    return float(np.prod(chi2.cdf(buffer * ratio**2 / unit_std**2, buffer - 1)))


def _ratio_for_pass(probability: float, unit_std, buffer: int) -> float:
    """The tol / noise at which the test passes with ``probability`` (it depends on nothing else)."""
    from scipy.optimize import brentq

    return float(brentq(lambda r: _pass_at_ratio(r, unit_std, buffer) - probability, 1e-3, 1e3, xtol=1e-9))


def pass_probability(noise: float, tol: float, frequency_hz: float, sample_rate: float,
                     harmonics: int, buffer: int) -> float:
    """Probability that the steady-state test passes at one evaluation once transients have
    died, under white displacement noise: each coefficient's std over ``buffer`` independent
    periods (ddof 0) satisfies buffer s^2 / sigma^2 ~ chi^2(buffer - 1); the test needs all of
    them below ``tol``. Evaluations ``interval`` periods apart are independent, so the wait per
    point is geometric: interval / P periods on average."""
    return _pass_at_ratio(tol / noise, coefficient_std(1.0, frequency_hz, sample_rate, harmonics), buffer)


def noise_for_wait(periods_per_point: float, tol: float, frequency_hz: float, sample_rate: float,
                   harmonics: int, interval: int, buffer: int) -> float:
    """The white displacement noise [m] at which the mean wait is ``periods_per_point``."""
    unit = coefficient_std(1.0, frequency_hz, sample_rate, harmonics)
    return tol / _ratio_for_pass(interval / periods_per_point, unit, buffer)


def tolerance_for_pass(probability: float, noise: float, frequency_hz: float, sample_rate: float,
                       harmonics: int, buffer: int) -> float:
    """The tol_convergence [m] that white displacement noise ``noise`` [m] passes with
    ``probability`` per evaluation."""
    return noise * _ratio_for_pass(probability, coefficient_std(1.0, frequency_hz, sample_rate, harmonics), buffer)
