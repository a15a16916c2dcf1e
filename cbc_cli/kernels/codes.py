"""Codes of the packed nonlinearity rows (shared by the numba plant and the config packing; no numba here)."""

TERM_POWER = 0.0              # (exponent, coefficient): coefficient |x|^exponent sgn(x)
TERM_PIECEWISE = 1.0          # (stiffness, clearance): dead-zone spring
TERM_QUADRATIC_DAMPING = 2.0  # (coefficient, -): coefficient |v| v
TERM_COULOMB = 3.0            # (force, -): force sgn(v)
