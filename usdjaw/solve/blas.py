"""Results that do not depend on the machine's core count: BLAS on one thread inside the fits.

OpenBLAS splits the reductions of large products and factorizations across
its threads, and the split changes the order of the additions: the same
corpus fitted with OMP_NUM_THREADS=1 and 2 gave envelope nodes 6e-9 mm apart
and RBF weights differing in the 12th digit, so layers written on machines
with other core counts disagreed byte for byte and layer diffs showed noise.
Every public fit runs under :func:`deterministic_blas`, which holds BLAS to
one thread while it runs (the fits' matrices are small enough that the
second thread bought nothing measurable on 2 cores).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TypeVar

from threadpoolctl import threadpool_limits

__all__ = ["deterministic_blas"]

F = TypeVar("F", bound=Callable)


def deterministic_blas(function: F) -> F:
    """Decorate a fit so that BLAS and OpenMP run single-threaded inside it (nesting is harmless)."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1):
            return function(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
