"""A depth frame to float32 mm for the estimator: :func:`prepare_frame` checks the frame against its
camera (dtype, shape, intrinsics, unit) and gives counts times the unit, with every depth it cannot
use zeroed (non-finite, saturated counts, outside 1 mm - 100 m), in one compiled pass
(:func:`depth_mm`), or the reason it cannot.

:func:`depth_mm` gives what ``prepare_reference`` (the numpy form) gives, bit for bit (a test holds
them equal)."""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from ...camera import CameraIntrinsics
from .plausibility import camera_problem

#: Depths outside these (mm) carry no depth: a wrong unit's or a sensor's sentinel values.
MIN_MM, MAX_MM = 1.0, 1e5
_COMPILED = tuple(np.dtype(t) for t in ("u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8", "f4", "f8"))


def prepare_frame(depth, intrinsics: CameraIntrinsics, depth_unit_mm: float | None) -> tuple[np.ndarray | None, str]:
    """``(depth_mm float32 (H, W), "")`` of ``depth (H, W)`` counts of ``depth_unit_mm`` mm (None: the
    intrinsics' unit), or ``(None, why)`` where the frame cannot be used."""
    if not isinstance(intrinsics, CameraIntrinsics):
        return None, f"intrinsics must be CameraIntrinsics, got {type(intrinsics).__name__}"
    problem = camera_problem(intrinsics, whole_image=False)  # a frame may be a window of the camera's image
    if problem:
        return None, problem
    a = np.asarray(depth)
    if a.dtype.kind not in "uif" or a.dtype == np.bool_:
        return None, f"depth must be a numeric image, got dtype {a.dtype}"
    if a.shape != intrinsics.shape:
        return None, f"depth must have shape {intrinsics.shape}, got {a.shape}"
    unit = intrinsics.depth_unit_mm if depth_unit_mm is None else float(depth_unit_mm)
    if not (np.isfinite(unit) and unit > 0):
        return None, f"depth_unit_mm must be positive, got {depth_unit_mm}"
    mm, had_depth, usable = depth_mm(a, unit)
    if not usable:
        if had_depth:
            return None, f"no depth between 1 mm and 100 m at {unit:g} mm per count: depth unit?"
        return None, "no valid depth in the frame"
    return mm, ""


def prepare_frame_timed(depth, intrinsics, depth_unit_mm) -> tuple[np.ndarray | None, str, float]:
    """:func:`prepare_frame` and the milliseconds it took; never raises (the tracker keeps running)."""
    t0 = time.perf_counter()
    try:
        mm, why = prepare_frame(depth, intrinsics, depth_unit_mm)
    except Exception as exc:  # noqa: BLE001 - an unusable frame is a reason, not a crash
        mm, why = None, f"unusable frame ({type(exc).__name__}: {exc})"
    return mm, why, 1e3 * (time.perf_counter() - t0)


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
