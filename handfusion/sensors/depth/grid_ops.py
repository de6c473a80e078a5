"""The localiser's small pieces on its search grid, each giving what the plain numpy form gives, bit
for bit, in fewer passes: the 3x3 dilation, per-label statistics and the settled centre of a point set.

Used by :mod:`.crop`; ``tests/test_localisation.py`` holds each equal to its numpy or scipy form.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def dilate8(mask: np.ndarray) -> np.ndarray:
    """``ndimage.binary_dilation(mask, structure=np.ones((3, 3)))`` of a 2D bool ``mask`` (outside
    the grid counts as False), as two shifted ORs per axis (the square structure is separable)."""
    rows = mask.copy()
    rows[1:] |= mask[:-1]
    rows[:-1] |= mask[1:]
    out = rows.copy()
    out[:, 1:] |= rows[:, :-1]
    out[:, :-1] |= rows[:, 1:]
    return out


def label_stats(d: np.ndarray, labels: np.ndarray, n: int, px_area: float):
    """``(pixel counts, areas mm^2, mean depths)``, each ``(n,)`` float, of labels ``1..n`` of
    ``labels`` over depths ``d`` (mm; a grid pixel's area is ``px_area z^2``): what
    ``ndimage.sum_labels`` and ``ndimage.mean`` give, one ``bincount`` each instead of theirs."""
    flat = labels.ravel()
    counts = np.bincount(flat, minlength=n + 1)[1:].astype(float)
    areas = np.bincount(flat, weights=(d * d * px_area).ravel(), minlength=n + 1)[1:]
    means = np.bincount(flat, weights=d.ravel(), minlength=n + 1)[1:] / counts
    return counts, areas, means


def settle(p: np.ndarray, radius_mm: float, push_mm: float = 10.0) -> np.ndarray | None:
    """``(3,)`` mm: the mean of ``p (n, 3)``, moved three times to the mean of the points within
    ``radius_mm`` of it (stopping where fewer than 5 are), then ``push_mm`` deeper; None for fewer
    than 5 points.  The numpy form's arithmetic in its order (see :func:`settle_reference`)."""
    if len(p) < 5:
        return None
    return _settle_kernel(np.ascontiguousarray(p, np.float64), float(radius_mm), float(push_mm))


def settle_reference(p: np.ndarray, radius_mm: float, push_mm: float = 10.0) -> np.ndarray | None:
    """:func:`settle` in numpy (what the tests hold it to)."""
    if len(p) < 5:
        return None
    centre = p.mean(0)
    for _ in range(3):
        near = np.linalg.norm(p - centre, axis=1) < radius_mm
        if near.sum() < 5:
            break
        centre = p[near].mean(0)
    centre = centre.copy()
    centre[2] += push_mm
    return centre


@njit(cache=True)
def _settle_kernel(p, radius, push):
    # numpy's order: a mean over rows sums them one after the other, a row's norm is
    # sqrt((x^2 + y^2) + z^2); the sum starts from the first row, as numpy's reduction does.
    n = p.shape[0]
    c = np.empty(3)
    for k in range(3):
        s = p[0, k]
        for i in range(1, n):
            s += p[i, k]
        c[k] = s / n
    for _ in range(3):
        m = 0
        sx = sy = sz = 0.0
        for i in range(n):
            dx = p[i, 0] - c[0]
            dy = p[i, 1] - c[1]
            dz = p[i, 2] - c[2]
            if np.sqrt((dx * dx + dy * dy) + dz * dz) < radius:
                if m == 0:
                    sx, sy, sz = p[i, 0], p[i, 1], p[i, 2]
                else:
                    sx += p[i, 0]
                    sy += p[i, 1]
                    sz += p[i, 2]
                m += 1
        if m < 5:
            break
        c[0], c[1], c[2] = sx / m, sy / m, sz / m
    c[2] += push
    return c
