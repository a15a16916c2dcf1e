"""Bisection in log scale of a boolean predicate: the boundary of a gain, a step or a rate."""

from __future__ import annotations

import math
from typing import Callable, Optional


def log_bisect(inside: Callable[[float], bool], lo: float, hi: float, rel: Optional[float] = None,
               steps: Optional[int] = None) -> tuple[float, float]:
    """Narrow a bracket (lo, hi) with ``inside(lo)`` true and ``inside(hi)`` false to the
    boundary, at geometric midpoints: until hi - lo <= rel lo, or for ``steps`` halvings.
    Returns the final (lo, hi); the predicate is never called at the ends."""
    count = 0
    while (steps is None or count < steps) and (rel is None or hi - lo > rel * lo):
        mid = math.sqrt(lo * hi)
        if inside(mid):
            lo = mid
        else:
            hi = mid
        count += 1
    return lo, hi
