"""Numerical infrastructure of the kernels: numba compilation and small allocation-free linear algebra."""
