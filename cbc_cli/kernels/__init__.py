"""numba kernels: pure functions of arrays and scalars, returning status codes (no I/O).

``codes`` and ``status`` import nothing heavy (config and the CLI use them); the jitted
modules first import ``_cache``, which points numba's cache at a directory keyed by a hash
of every kernel source (see there).
"""
