"""The compiled and exact pieces of :mod:`.crop`, each giving what the plain numpy or scipy form
gives, bit for bit, in fewer passes: on the localiser's search grid the 3x3 dilation, the
8-connected labelling, per-label statistics, the depth-jump edges, percentiles and medians and the
settled centre of a point set; the crop's sampling of the network input and the output grid's points.

``tests/test_crop_kernels.py`` and ``tests/test_depth_crop.py`` hold each equal to its numpy or scipy form.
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


def label8(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """``ndimage.label(mask, structure=np.ones((3, 3)))`` of a 2D bool ``mask``: int32 labels
    ``1..n`` of its 8-connected components, numbered in the raster order of their first pixel (as
    scipy numbers them), 0 elsewhere; and ``n``."""
    labels = np.zeros(mask.shape, np.int32)
    n = _label8_kernel(np.ascontiguousarray(mask, np.bool_), labels)
    return labels, int(n)


@njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@njit(cache=True)
def _label8_kernel(mask, labels):
    h, w = mask.shape
    parent = np.empty(h * w + 1, np.int64)
    nxt = 1
    for r in range(h):
        for c in range(w):
            if not mask[r, c]:
                continue
            # With the pixel above labelled the other earlier neighbours touch it too, so they
            # are joined already; else the left (or upper left) and the upper right may need it.
            up = labels[r - 1, c] if r > 0 else 0
            if up:
                labels[r, c] = up
                continue
            a = labels[r, c - 1] if c > 0 else 0
            if a == 0 and r > 0 and c > 0:
                a = labels[r - 1, c - 1]
            b = labels[r - 1, c + 1] if r > 0 and c + 1 < w else 0
            if a and b:
                ra, rb = _find(parent, a), _find(parent, b)
                if ra != rb:  # the earlier provisional label stays the root
                    if ra < rb:
                        parent[rb] = ra
                    else:
                        parent[ra] = rb
                labels[r, c] = a
            elif a or b:
                labels[r, c] = a if a else b
            else:
                parent[nxt] = nxt
                labels[r, c] = nxt
                nxt += 1
    # Final labels: consecutive in the order of each component's first pixel (its smallest
    # provisional label is its root, and provisional labels grow in raster order).
    final = np.zeros(nxt, np.int32)
    n = 0
    for i in range(1, nxt):
        q = _find(parent, i)
        if q == i:
            n += 1
            final[i] = n
        else:
            final[i] = final[q]  # q < i: already numbered
    for r in range(h):
        for c in range(w):
            labels[r, c] = final[labels[r, c]]
    return n


def label_stats(d: np.ndarray, labels: np.ndarray, n: int, px_area: float):
    """``(pixel counts, areas mm^2, mean depths)``, each ``(n,)`` float, of labels ``1..n`` of
    ``labels`` over float32 depths ``d`` (mm; a grid pixel's area is ``px_area z^2``): what
    ``ndimage.sum_labels`` and ``ndimage.mean`` give (their ``bincount``: each label's float32
    values summed in float64 in raster order), in one pass."""
    counts, areas, sums = np.zeros(n + 1), np.zeros(n + 1), np.zeros(n + 1)
    _label_stats_kernel(
        np.ascontiguousarray(d, np.float32).ravel(),
        np.ascontiguousarray(labels).ravel(),
        np.float32(px_area),
        counts,
        areas,
        sums,
    )
    return counts[1:], areas[1:], sums[1:] / counts[1:]


@njit(cache=True)
def _label_stats_kernel(d, labels, px_area, counts, areas, sums):
    for i in range(d.shape[0]):
        k = labels[i]
        z = d[i]
        counts[k] += 1.0
        areas[k] += float(z * z * px_area)  # the float32 product, as numpy forms it
        sums[k] += float(z)


def percentile(x: np.ndarray, q) -> float | np.ndarray:
    """``np.percentile(x, q)`` of a 1D float64 ``x`` (not empty) and ``q`` a number or a list of
    them (the 'linear' method): the same order statistics and numpy's interpolation arithmetic,
    without its generic machinery."""
    n = len(x)
    qs = [q] if np.ndim(q) == 0 else list(q)
    virtual = [(n - 1) * (v / 100) for v in qs]  # numpy: (n - 1) * (q / 100), in float64
    lo = [int(np.floor(v)) if v < n - 1 else n - 1 for v in virtual]
    hi = [min(k + 1, n - 1) if v < n - 1 else n - 1 for k, v in zip(lo, virtual)]
    part = np.partition(x, sorted(set(lo + hi)))
    out = []
    for v, a_i, b_i in zip(virtual, lo, hi):
        a, b = float(part[a_i]), float(part[b_i])
        g = v - a_i if v < n - 1 else v - np.floor(v)
        diff = b - a
        out.append(b - diff * (1 - g) if g >= 0.5 else a + diff * g)  # numpy's _lerp
    return out[0] if np.ndim(q) == 0 else np.array(out)


def median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a 1D float ``x`` (not empty): the middle order statistic, or the
    mean of the middle two in ``x``'s dtype; NaN when ``x`` holds one."""
    n = len(x)
    h = n // 2
    kth = [h - 1, h, n - 1] if n % 2 == 0 else [h, n - 1]
    part = np.partition(x, sorted(set(kth)))
    if np.isnan(part[-1]):
        return float("nan")
    if n % 2:
        return float(part[h])
    pair = part[h - 1 : h + 1]
    return float(pair.dtype.type(pair[0] + pair[1]) / pair.dtype.type(2))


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


@njit(cache=True)
def jumps_kernel(d, ok, step, per_mm, edge):
    # numpy's float32 arithmetic: the threshold max(step, per_mm * min(za, zb)), |za - zb| > it.
    h, w = d.shape
    for r in range(h):
        for c in range(w):
            if not ok[r, c]:
                continue
            za = d[r, c]
            for rb, cb in ((r - 1, c), (r, c - 1)):  # the pixel above, the pixel to the left
                if rb < 0 or cb < 0 or not ok[rb, cb]:
                    continue
                zb = d[rb, cb]
                thr = max(step, per_mm * min(za, zb))
                if abs(za - zb) > thr:
                    if za > zb:
                        edge[r, c] = True
                    else:
                        edge[rb, cb] = True


@njit(cache=True)
def _grid(centre_px, scale_px, n, limit, idx, inside):
    """The nearest image index ``idx`` and in-image flag of ``n`` crop pixel centres along one axis
    (numpy's float64 arithmetic: ``floor(centre + a * scale + 0.5)``, ``a`` the centre in [-1, 1])."""
    for k in range(n):
        a = (k + 0.5) * (2.0 / n) - 1.0
        f = np.floor(centre_px + a * scale_px + 0.5)
        inside[k] = 0 <= f < limit
        idx[k] = int(f) if inside[k] else 0


@njit(cache=True)
def crop_kernel(depth, centre_px, scale_px, c, half, camera, image, points, valid):
    """The network input (depth at the nearest pixels, 0 outside the image, as float32 normalised
    across the cube: ``(z - c_z) / half`` clipped to [-1, 1], 1 without depth) and the output grid's
    points relative to ``c`` (float64 arithmetic, stored float32) where the depth lies inside the
    cube (zero elsewhere): numpy's arithmetic in its order.  ``camera``: fx, fy, cx, cy, width, height."""
    fx, fy, cx, cy, width, height = camera[0], camera[1], camera[2], camera[3], camera[4], camera[5]
    one = np.float32(1.0)
    cz, hz = np.float32(c[2]), np.float32(half)
    for n, out in ((image.shape[0], 0), (valid.shape[0], 1)):
        ui, iu = np.empty(n, np.int64), np.empty(n, np.bool_)
        vi, iv = np.empty(n, np.int64), np.empty(n, np.bool_)
        _grid(centre_px[0], scale_px[0], n, width, ui, iu)
        _grid(centre_px[1], scale_px[1], n, height, vi, iv)
        for r in range(n):
            for k in range(n):
                z = np.float32(depth[vi[r], ui[k]]) if iv[r] and iu[k] else np.float32(0.0)
                if out == 0:
                    if z > 0:
                        x = (z - cz) / hz
                        image[r, k] = -one if x < -one else one if x > one else x
                    else:
                        image[r, k] = one
                    continue
                zd = float(z)
                ok = z > 0 and abs(zd - c[2]) <= half
                valid[r, k] = ok
                if ok:
                    points[r, k, 0] = zd * ((ui[k] - cx) / fx) - c[0]
                    points[r, k, 1] = zd * ((vi[r] - cy) / fy) - c[1]
                    points[r, k, 2] = zd - c[2]
                else:
                    points[r, k, 0] = points[r, k, 1] = points[r, k, 2] = 0.0
