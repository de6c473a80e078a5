"""The process's memory: freed heap handed back to the operating system.

A long run (an evaluation of many sessions, a soak) frees what one recording needed before it
reads the next, but glibc's allocator keeps most freed pages of its heap for later allocations:
the resident size stays near the largest it has been.  :func:`release_freed_memory` returns them
(``malloc_trim``) once a unit of work is done, so the next one starts from what is still in use.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
from functools import lru_cache


@lru_cache(maxsize=1)
def _malloc_trim():
    """glibc's ``malloc_trim``, or None (another C library: nothing to do)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_memory(collect: bool = True) -> bool:
    """Collect unreachable objects (``collect``; else only what was freed already goes) and hand the
    allocator's free pages back to the system; whether the C library could (glibc). Values in use
    are untouched: only what nothing refers to goes."""
    if collect:
        gc.collect()
    trim = _malloc_trim()
    return bool(trim is not None and trim(0))
