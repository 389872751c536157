"""Compiled kernels: the paper's equations are written once, in plain Python on scalars
and small arrays, and compiled by numba.

The nodes call them per message, the offline simulator and the GA batch call them in
compiled loops over ticks and vehicles; both get the same machine code, which is what
keeps the distributed run and the offline simulator bit-identical. Compiled code is
cached on disk beside the sources, so only the first import after a change compiles.
"""
from __future__ import annotations

from typing import Callable, TypeVar

import numba

F = TypeVar('F', bound=Callable)


def kernel(function: F) -> F:
    """``numba.njit`` with an on-disk cache and strict IEEE arithmetic (no fastmath)."""
    return numba.njit(cache=True, nogil=True)(function)
