"""A depth frame to float32 mm for the estimator: counts times the unit, with every depth it cannot
use zeroed (non-finite, saturated counts, outside 1 mm - 100 m), in one compiled pass.

:func:`depth_mm` gives what ``prepare_reference`` (the numpy form) gives, bit for bit (a test holds
them equal)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: Depths outside these (mm) carry no depth: a wrong unit's or a sensor's sentinel values.
MIN_MM, MAX_MM = 1.0, 1e5
_COMPILED = tuple(np.dtype(t) for t in ("u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8", "f4", "f8"))


def depth_mm(a: np.ndarray, unit_mm: float) -> tuple[np.ndarray, bool, bool]:
    """``(mm float32 (H, W), had depth, has usable depth)`` of a numeric 2D array ``a`` of counts of
    ``unit_mm`` mm: ``a * unit`` in float32, zero where not finite, where an unsigned count is
    saturated (its dtype's maximum) and outside ``MIN_MM..MAX_MM``; ``had depth``: any positive
    depth before that range cut."""
    if a.dtype not in _COMPILED or not a.dtype.isnative:  # float16, a swapped byte order: numpy does it
        return prepare_reference(a, unit_mm)
    a = np.ascontiguousarray(a)
    saturated = np.iinfo(a.dtype).max if a.dtype.kind == "u" else -1
    out = np.empty(a.shape, np.float32)
    flags = _prepare_kernel(a.reshape(-1), np.float32(unit_mm), saturated, out.reshape(-1))
    return out, bool(flags[0]), bool(flags[1])


def prepare_reference(a: np.ndarray, unit_mm: float) -> tuple[np.ndarray, bool, bool]:
    """:func:`depth_mm` in numpy."""
    mm = a.astype(np.float32) * np.float32(unit_mm)
    mm[~np.isfinite(mm)] = 0.0
    if a.dtype.kind == "u":
        mm[a == np.iinfo(a.dtype).max] = 0.0  # saturated counts carry no depth
    had_depth = bool((mm > 0).any())
    mm[(mm < MIN_MM) | (mm > MAX_MM)] = 0.0
    return mm, had_depth, bool((mm > 0).any())


@njit(cache=True)
def _prepare_kernel(a, unit, saturated, out):
    had = usable = False
    lo, hi = np.float32(MIN_MM), np.float32(MAX_MM)
    for i in range(a.shape[0]):
        v = np.float32(a[i]) * unit
        if not np.isfinite(v) or (saturated >= 0 and a[i] == saturated):
            v = np.float32(0.0)
        if v > 0:
            had = True
        if v < lo or v > hi:
            v = np.float32(0.0)
        if v > 0:
            usable = True
        out[i] = v
    return had, usable
