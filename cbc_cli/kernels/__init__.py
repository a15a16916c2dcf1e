"""numba kernels: pure functions of arrays and scalars, returning status codes (no I/O)."""
