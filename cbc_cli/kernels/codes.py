"""Codes shared by the numba kernels and the Python above them (no numba here): the packed
nonlinearity rows, and the CBC loop's modes."""

TERM_POWER = 0.0              # (exponent, coefficient): coefficient |x|^exponent sgn(x)
TERM_PIECEWISE = 1.0          # (stiffness, clearance): dead-zone spring
TERM_QUADRATIC_DAMPING = 2.0  # (coefficient, -): coefficient |v| v
TERM_COULOMB = 3.0            # (force, -): force sgn(v)

# the CBC loop's modes (kernels.loop): how the reference's non-fundamental part x*_nf is made
MODE_UNCORRECTED = 0  # x*_nf = 0
MODE_LMS = 1          # synthesised from the LMS weights (eq. 22)
MODE_FIXED = 2        # fixed, set by fixed-point corrections (eq. 17)
