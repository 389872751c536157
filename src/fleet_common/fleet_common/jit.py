"""Compiled kernels: the paper's equations are written once, in plain Python on scalars
and small arrays, and compiled by numba.

The nodes call them per message, the offline simulator and the GA batch call them in
compiled loops over ticks and vehicles; both get the same machine code, which is what
keeps the distributed run and the offline simulator bit-identical. Compiled code is
cached on disk in a directory named by a digest of every module that holds kernels
(:func:`kernel_cache_dir`): numba checks only the file of the kernel it loads, so a
compiled caller would otherwise keep the old code of a callee edited in another file.
A kernel compiles in the kernels it calls and module constants, all taken from such
modules.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path
from typing import Callable, TypeVar

KERNEL_PACKAGES = ('fleet_common', 'fsmc_dynamics', 'fsmc_controller', 'formation_planner', 'fleet_bringup')
KERNEL_MARKS = (b'@kernel', b'import numba')  # a module that defines or compiles kernels


def source_digest(packages: tuple[str, ...] = KERNEL_PACKAGES) -> str:
    """A digest of the names and contents of the modules of ``packages`` that hold kernels."""
    digest = hashlib.sha256()
    for package in packages:
        spec = importlib.util.find_spec(package)
        for root in (spec.submodule_search_locations or ()) if spec else ():
            for path in sorted(Path(root).rglob('*.py')):
                text = path.read_bytes()
                if any(mark in text for mark in KERNEL_MARKS):
                    digest.update(f'{package}/{path.relative_to(root)}\0'.encode() + text)
    return digest.hexdigest()[:16]


def kernel_cache_dir() -> Path | None:
    """``<prefix>/var/cache/fleet-kernels/<source digest>`` of this interpreter's
    environment (None where it is not writable: numba's default, beside the sources)."""
    base = Path(sys.prefix) / 'var' / 'cache' / 'fleet-kernels'
    writable = base.is_dir() and os.access(base, os.W_OK) or os.access(sys.prefix, os.W_OK)
    return base / source_digest() if writable else None


if 'NUMBA_CACHE_DIR' not in os.environ and (_cache := kernel_cache_dir()) is not None:
    os.environ['NUMBA_CACHE_DIR'] = str(_cache)  # read when numba is imported

import numba  # noqa: E402

if os.environ.get('NUMBA_CACHE_DIR'):
    numba.config.CACHE_DIR = os.environ['NUMBA_CACHE_DIR']  # numba was imported before this module

F = TypeVar('F', bound=Callable)


def kernel(function: F) -> F:
    """``numba.njit`` with an on-disk cache and strict IEEE arithmetic (no fastmath)."""
    return numba.njit(cache=True, nogil=True)(function)
